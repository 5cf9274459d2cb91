"""``import vocalgrid``: its names are ``__all__``, ``__init__.pyi`` types every one of them (the lazily
imported ones as re-exports of where ``_LAZY`` imports them from, the functions of ``__init__.py`` with their
parameters), the old names are aliases of the new ones, the stub is package data, and no module imports a
private module of another package."""

import ast
import inspect
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import vocalgrid as vg

ROOT = Path(__file__).resolve().parents[1]
STUB = ROOT / "api" / "__init__.pyi"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_layering import import_graph  # noqa: E402  (the project's import graph, read with ast)


def stub_tree() -> ast.Module:
    return ast.parse(STUB.read_text(), filename=str(STUB))


def stub_all(tree: ast.Module) -> list[str]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["__all__"]:
            return ast.literal_eval(node.value)
    raise AssertionError("__init__.pyi has no __all__ list")


def stub_reexports(tree: ast.Module) -> dict[str, tuple[str, str]]:
    """Name → (module, attribute) of each ``from module import attribute as name`` from a vocalgrid module."""
    return {
        alias.asname or alias.name: (node.module, alias.name)
        for node in tree.body
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("vocalgrid.")
        for alias in node.names
    }


def test_dir_is_all_plus_dunders():
    names = dir(vg)
    assert set(names) >= set(vg.__all__)
    extra = set(names) - set(vg.__all__)
    assert all(name.startswith("__") and name.endswith("__") for name in extra), sorted(extra)
    for helper in ("Any", "TYPE_CHECKING", "annotations", "importlib", "_metadata", "_LAZY", "_as_rig"):
        assert helper not in names


def test_the_stub_lists_every_public_name():
    tree = stub_tree()
    assert sorted(stub_all(tree)) == vg.__all__  # the same names, and __all__ is sorted
    bound = set(stub_reexports(tree)) | {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    bound |= {node.target.id for node in tree.body if isinstance(node, ast.AnnAssign)}
    assert set(vg.__all__) <= bound, sorted(set(vg.__all__) - bound)
    assert not {name for name in bound - set(vg.__all__) if not name.startswith("_")}, (
        "stub names outside __all__"
    )


def test_the_stub_reexports_what_is_imported_lazily():
    reexports = stub_reexports(stub_tree())
    assert reexports == vg._LAZY  # each lazy name from the module and attribute it is imported from


def test_the_stub_gives_the_functions_of_init_their_parameters():
    functions = {node.name: node for node in stub_tree().body if isinstance(node, ast.FunctionDef)}
    assert set(functions) == set(vg._FUNCTIONS)
    for name, node in functions.items():
        a = node.args
        stub = [(p.arg, "positional") for p in a.posonlyargs + a.args] + (
            [("*" + a.vararg.arg, "var")] if a.vararg else []
        )
        stub += [(p.arg, "keyword") for p in a.kwonlyargs] + (
            [("**" + a.kwarg.arg, "var")] if a.kwarg else []
        )
        kinds = {
            inspect.Parameter.POSITIONAL_ONLY: "positional",
            inspect.Parameter.POSITIONAL_OR_KEYWORD: "positional",
            inspect.Parameter.KEYWORD_ONLY: "keyword",
        }
        real = [
            (
                ("*" if p.kind is p.VAR_POSITIONAL else "**" if p.kind is p.VAR_KEYWORD else "") + p.name,
                kinds.get(p.kind, "var"),
            )
            for p in inspect.signature(getattr(vg, name)).parameters.values()
        ]
        assert stub == real, name
        assert node.returns is not None, f"{name}: no return type in the stub"


def test_every_lazy_name_resolves_to_its_target():
    import importlib

    for name, (module, attribute) in vg._LAZY.items():
        assert getattr(vg, name) is getattr(importlib.import_module(module), attribute), name


@pytest.mark.parametrize("old, new", sorted(vg._ALIASES.items()))
def test_old_names_are_aliases_of_the_new(old, new):
    assert getattr(vg, old) is getattr(vg, new)
    assert old in vg.__all__ and new in vg.__all__


def test_old_names_in_the_modules_are_aliases_too():
    from vocalgrid.datasets import _files, files
    from vocalgrid.toolkit.evaluation import labelling
    from vocalgrid.workflows import calibrate, segment

    assert labelling.score_labelling is labelling.score_labelling_frame
    assert labelling.labelling_scores is labelling.score_labelling_video
    assert calibrate.read_gray is vg.read_grey_image
    assert segment.read_image is segment.read_segmentation_image and segment.read_image is not vg.read_image
    assert _files is files  # the old module name is the module itself (monkeypatches reach it)


def test_the_return_types_of_the_functions_are_exported():
    for name in vg._FUNCTIONS:
        returns = inspect.signature(getattr(vg, name)).return_annotation
        assert returns in vg.__all__ or returns == "Any", (name, returns)


def test_the_stub_and_the_marker_are_package_data():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"]["vocalgrid"] == "api"
    assert {"py.typed", "__init__.pyi"} <= set(config["package-data"]["vocalgrid"])
    assert (ROOT / "api" / "py.typed").is_file()


# --- private modules ----------------------------------------------------------------------------------------
#: Imports of another package's private module that remain, each with where it is removed. The test fails on
#: any new one; an entry that is gone may be removed from here.
KNOWN_PRIVATE_IMPORTS: dict[tuple[str, str], str] = {}


def private_imports() -> dict[tuple[str, str], list[str]]:
    """(importer, private module) for each import of a ``_private`` module from outside the package that owns
    it."""
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    found = {}
    for (importer, imported), where in import_graph(ROOT, package_dir).items():
        parts = imported.split(".")
        private = next(
            (i for i, part in enumerate(parts) if part.startswith("_") and not part.startswith("__")), None
        )
        if private is None:
            continue
        owner = ".".join(parts[:private])
        if importer != owner and not importer.startswith(owner + "."):
            found[importer, imported] = where
    return found


def test_no_module_imports_a_private_module_of_another_package():
    found = private_imports()
    new = sorted(set(found) - set(KNOWN_PRIVATE_IMPORTS))
    assert not new, "; ".join(f"{a} imports {b} ({', '.join(found[a, b])})" for a, b in new)


def test_reconstruct_takes_an_array_of_dots_with_the_glottis_it_needs():
    from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video

    rig = vg.load_rig("hle")
    video = synthetic_laser_video(rig, 4, rng=0)
    with pytest.raises(ValueError, match="midline"):
        vg.reconstruct(video.beam_uv_px, rig, fps=video.fps)
    recon = vg.reconstruct(video.beam_uv_px, rig, fps=video.fps, glottis_mask=video.glottis)
    assert recon.surfaces.n_frames == 4
    assert np.isfinite(recon.beam_xyz_mm).any()
