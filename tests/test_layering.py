"""The layers point one way: toolkit imports without Mitsuba, Dr.Jit or h5py, and never imports the others."""

import ast
import subprocess
import sys
from pathlib import Path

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


def test_dependencies_point_one_way():
    forbidden = {
        "toolkit": ("vocalgrid.datasets", "vocalgrid.simulator", "vocalgrid.cli", "mitsuba", "drjit", "h5py"),
        "datasets": ("vocalgrid.simulator", "vocalgrid.cli", "mitsuba", "drjit"),
        "simulator": ("vocalgrid.cli",),
    }
    offences = [
        f"{path.relative_to(ROOT)} imports {module}"
        for folder, banned in forbidden.items()
        for path, module in imported_modules(ROOT / folder)
        if any(module == b or module.startswith(b + ".") for b in banned)
    ]
    assert not offences, offences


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
