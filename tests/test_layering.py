"""The layers point one way — cli → workflows → simulator → datasets → toolkit, with the review page (review)
a front end beside cli — toolkit imports without Mitsuba, Dr.Jit or h5py, ``import vocalgrid`` loads none of
them, only the simulator uses Mitsuba, and only the review page uses the web library."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_toolkit_imports_with_mitsuba_drjit_and_h5py_blocked():
    code = """
import sys, pkgutil, importlib
for name in ("mitsuba", "drjit", "h5py"):
    sys.modules[name] = None  # any import of these now raises ImportError
import vocalgrid.toolkit as toolkit
for info in pkgutil.walk_packages(toolkit.__path__, "vocalgrid.toolkit."):
    importlib.import_module(info.name)
loaded = sorted(m for m in sys.modules if m.startswith("vocalgrid.toolkit"))
print(len(loaded))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout) >= 5


def imported_modules(folder: Path):
    for path in folder.rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield path, alias.name
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                yield path, node.module


#: The layers from the bottom up; each may import only the ones before it.
LAYERS = ("toolkit", "datasets", "simulator", "workflows", "cli")
#: Front ends beside cli: they may import the layers below cli (not cli, not each other); only cli and the
#: public API (``api/``) import them.
FRONT_ENDS = ("web",)
RENDERER = ("mitsuba", "drjit")
PICTURES = ("matplotlib", "pyvista")
WEB = ("starlette", "uvicorn", "httpx", "httpx2")


def _offences(folder: str, banned: tuple[str, ...]) -> list[str]:
    return [
        f"{path.relative_to(ROOT)} imports {module}"
        for path, module in imported_modules(ROOT / folder)
        if any(module == b or module.startswith(b + ".") for b in banned)
    ]


@pytest.mark.parametrize("layer", LAYERS + FRONT_ENDS)
def test_dependencies_point_one_way(layer):
    if layer in FRONT_ENDS:  # beside cli: below it everything, cli itself not, nor the other front ends
        above = ("vocalgrid.cli",) + tuple(f"vocalgrid.{name}" for name in FRONT_ENDS if name != layer)
    else:
        above = tuple(f"vocalgrid.{name}" for name in LAYERS[LAYERS.index(layer) + 1:])
        if layer != "cli":
            above += tuple(f"vocalgrid.{name}" for name in FRONT_ENDS)
    banned = above + (() if layer == "simulator" else RENDERER)
    if layer not in FRONT_ENDS:
        banned += WEB  # the web library is the review page's only (optional) extra
    if layer == "toolkit":
        banned += ("h5py",)
    if layer in ("toolkit", "datasets"):
        banned += PICTURES  # pictures and reports are the workflows' (and the simulator's previews')
    assert not _offences(layer, banned)


def test_only_the_command_and_the_public_api_import_the_review_page():
    importers = {
        path.relative_to(ROOT).parts[0]
        for folder in (*LAYERS, "api")
        for path, module in imported_modules(ROOT / folder)
        if module == "vocalgrid.web" or module.startswith("vocalgrid.web.")
    }
    assert importers <= {"cli", "api"}, importers


def test_the_public_package_imports_lazily(tmp_path):
    code = """
import sys
import vocalgrid as vg
assert vg.__version__ and "load_rig" in dir(vg)
heavy = sorted(m for m in sys.modules
               if m.split(".")[0] in ("mitsuba", "drjit", "h5py", "matplotlib", "pyvista", "cv2", \
"starlette", "uvicorn"))
loaded = sorted(m for m in sys.modules if m.startswith("vocalgrid."))
print(heavy, loaded)
assert not heavy and not loaded, (heavy, loaded)
rig = vg.load_rig("hle")
assert rig.grid_shape == (18, 18) and "h5py" not in sys.modules
"""
    # an empty folder: whatever lies beside the clone (a folder called "hle", say) must not decide what "hle"
    # means
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr + result.stdout


def test_every_public_name_resolves():
    import vocalgrid as vg

    for name in vg.__all__:
        assert getattr(vg, name) is not None, name


def test_every_package_folder_is_listed_in_pyproject():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    mapping = config["package-dir"]
    found = set()
    for package, folder in mapping.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            relative = init.parent.relative_to(ROOT / folder)
            found.add(".".join([package, *relative.parts]) if relative.parts else package)
    assert found == listed, f"add to / remove from pyproject packages: {sorted(found ^ listed)}"


# --- import cycles ------------------------------------------------------------------------------------------
# The module graph of the whole project (api/, toolkit/, datasets/, simulator/, workflows/, cli/, web/, named
# by pyproject's package-dir), read with ``ast``: every import statement counts, at module level or inside a
# function (a function-level import is still a cycle, only a hidden one), with relative imports resolved
# against the importing module's package. Imports under ``if TYPE_CHECKING:`` never run and are left out.
# ``from package import name`` points at ``package.name`` where that is a module, else at the package's
# ``__init__``; the implicit imports of the parent packages are not edges (every package would be a cycle).


def project_modules(root: Path, package_dir: dict[str, str]) -> dict[str, tuple[Path, bool]]:
    """Dotted module name → (file, whether it is a package's ``__init__``) for every ``.py`` under the mapped
    folders."""
    modules = {}
    for package, folder in package_dir.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            name = ".".join([package, *(parts[:-1] if is_package else parts)])
            modules.setdefault(name, (path, is_package))
    return modules


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the nodes inside ``if TYPE_CHECKING:`` bodies."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        test = getattr(node, "test", None)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in (
            getattr(test, "id", None),
            getattr(test, "attr", None),
        ):
            skipped.update(id(inner) for statement in node.body for inner in ast.walk(statement))
    return skipped


def import_graph(root: Path, package_dir: dict[str, str]) -> dict[tuple[str, str], list[str]]:
    """(importer, imported) project modules → where (``path:line``) the importer imports it."""
    modules = project_modules(root, package_dir)

    def known(name: str) -> str | None:  # the module itself, or the nearest enclosing package we have
        while name not in modules and "." in name:
            name = name.rpartition(".")[0]
        return name if name in modules else None

    edges: dict[tuple[str, str], list[str]] = {}
    for name, (path, is_package) in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        skipped = _type_checking_only(tree)
        package = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(tree):
            if id(node) in skipped:
                continue
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                targets = [
                    f"{source}.{alias.name}" if f"{source}.{alias.name}" in modules else source
                    for alias in node.names
                ]
            else:
                continue
            for target in filter(None, map(known, targets)):
                where = f"{path.relative_to(root)}:{node.lineno}"
                if target != name and where not in edges.setdefault((name, target), []):
                    edges[name, target].append(where)
    return edges


def edges_on_cycles(edges) -> set[tuple[str, str]]:
    """The edges that lie on an import cycle: those inside a strongly connected component (Tarjan's
    algorithm)."""
    graph: dict[str, list[str]] = {}
    for a, b in sorted(edges):
        graph.setdefault(a, []).append(b)
        graph.setdefault(b, [])
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    component: dict[str, int] = {}
    stack: list[str] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        while (
            work
        ):  # iterative: the graph is a few hundred modules deep at most, but recursion limits are not ours
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    while True:
                        member = stack.pop()
                        component[member] = index[node]
                        if member == node:
                            break
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                work.append((child, iter(graph[child])))
            elif child not in component:
                low[node] = min(low[node], index[child])
    return {(a, b) for a, b in edges if component[a] == component[b]}


#: The import cycles that remain, as the edges on them, each with the issue that removes it. The test fails on
#: any edge that closes a new cycle (or joins an old one), and on an entry here that no longer is on a cycle
#: (remove it).
KNOWN_CYCLES: dict[tuple[str, str], str] = {}


def test_no_new_import_cycles():
    import tomllib

    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    edges = import_graph(ROOT, package_dir)
    assert len(edges) > 100  # the graph was read (a broken mapping would give none and pass)
    cyclic = edges_on_cycles(edges)
    new = sorted(cyclic - KNOWN_CYCLES.keys())
    assert not new, "import cycle(s): " + "; ".join(f"{a} -> {b} ({', '.join(edges[a, b])})" for a, b in new)
    gone = sorted(KNOWN_CYCLES.keys() - cyclic)
    assert not gone, f"no longer on an import cycle, remove from KNOWN_CYCLES: {gone}"


def test_the_import_graph_sees_relative_function_level_and_package_imports(tmp_path):
    package = tmp_path / "src" / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("from .a import f\n")
    (package / "a.py").write_text("def f():\n    from .sub import b  # function level, relative: pkg.sub.b\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "b.py").write_text(
        "from typing import TYPE_CHECKING\nfrom .. import a\nif TYPE_CHECKING:\n"
        "    from ..c import C  # never runs\n"
    )
    (package / "c.py").write_text("import pkg.sub.b\nfrom pkg import f\n")
    edges = import_graph(tmp_path, {"pkg": "src/pkg"})
    assert set(edges) == {
        ("pkg", "pkg.a"),
        ("pkg.a", "pkg.sub.b"),
        ("pkg.sub.b", "pkg.a"),
        ("pkg.c", "pkg.sub.b"),
        ("pkg.c", "pkg"),
    }
    assert edges["pkg.a", "pkg.sub.b"] == ["src/pkg/a.py:2"]
    assert edges_on_cycles(edges) == {("pkg.a", "pkg.sub.b"), ("pkg.sub.b", "pkg.a")}
