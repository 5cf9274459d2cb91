"""Every public function of ``vocalgrid`` (the API), ``vocalgrid.datasets`` and ``vocalgrid.toolkit`` has a
numpydoc ``Parameters`` section (when it takes any) and a ``Returns`` (or ``Yields``) section (unless it
returns None).

Public: listed in a public module's ``__all__`` (or, without one, not named with a leading underscore),
defined in a public module of those packages (no ``_private`` part in its module path).
"""

import importlib
import inspect
import pkgutil

import pytest

import vocalgrid

PACKAGES = ("vocalgrid.datasets", "vocalgrid.toolkit")


def _public_modules(package: str) -> list[str]:
    root = importlib.import_module(package)
    names = [package] + [info.name for info in pkgutil.walk_packages(root.__path__, package + ".")]
    return [name for name in names if not any(part.startswith("_") for part in name.split("."))]


def _public_functions() -> dict[str, object]:
    found: dict[str, object] = {}
    for package in PACKAGES:
        for module_name in _public_modules(package):
            module = importlib.import_module(module_name)
            names = getattr(module, "__all__", None) or [n for n in vars(module) if not n.startswith("_")]
            for name in names:
                obj = getattr(module, name, None)
                if not inspect.isfunction(obj) or obj.__name__.startswith("_"):
                    continue
                home = obj.__module__
                if home.split(".")[:2] == module_name.split(".")[:2] and not any(
                    p.startswith("_") for p in home.split(".")
                ):
                    found[f"{home}.{obj.__qualname__}"] = obj
    for name in vocalgrid.__all__:
        obj = getattr(vocalgrid, name)
        if inspect.isfunction(obj):
            found[f"vocalgrid.{name}"] = obj
    return found


FUNCTIONS = _public_functions()


def test_the_public_functions_are_found():
    assert len(FUNCTIONS) >= 250
    assert "vocalgrid.label_video" in FUNCTIONS and "vocalgrid.toolkit.checks.as_grey_frame" in FUNCTIONS


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_public_function_has_numpydoc_parameters_and_returns(name):
    function = FUNCTIONS[name]
    doc = inspect.getdoc(function) or ""
    signature = inspect.signature(function)
    parameters = [p for p in signature.parameters if p not in ("self", "cls")]
    if parameters:
        assert "Parameters\n----------" in doc, f"{name}: no numpydoc Parameters section"
    if signature.return_annotation not in (None, "None"):
        assert "Returns\n-------" in doc or "Yields\n------" in doc, f"{name}: no numpydoc Returns section"
