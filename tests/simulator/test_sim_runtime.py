"""The Mitsuba / Dr.Jit runtime: libLLVM discovery without loading, and a clear error instead of an abort.

Everything that imports drjit runs in a fresh subprocess, so an abort (LLVM 15's "Cannot select fminimum")
cannot take pytest down and each case starts from an unconfigured process.
"""

from __future__ import annotations

import ast
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from vocalgrid.simulator import runtime
from vocalgrid.simulator.runtime import (
    MIN_LLVM_MAJOR,
    find_llvm_libraries,
    inspect_llvm_library,
    threads_per_worker,
)

ROOT = Path(__file__).resolve().parents[2]
PACKAGED_LLVM = sorted((Path(sys.prefix) / "lib").glob("libLLVM.so.*"))


def fake_elf_with_soname(path: Path, soname: str) -> Path:
    """Write a minimal 64-bit little-endian ELF shared object whose only content is a DT_SONAME."""
    strtab_offset, dynamic_offset = 176, 200
    strtab = b"\0" + soname.encode() + b"\0"
    dynamic = struct.pack("<qQqQqQ", 5, strtab_offset, 14, 1, 0, 0)  # DT_STRTAB, DT_SONAME, DT_NULL
    size = dynamic_offset + len(dynamic)
    header = b"\x7fELF" + bytes([2, 1, 1]) + bytes(9)
    header += struct.pack("<HHIQQQIHHHHHH", 3, 62, 1, 0, 64, 0, 0, 64, 56, 2, 64, 0, 0)
    load = struct.pack("<IIQQQQQQ", 1, 4, 0, 0, 0, size, size, 0x1000)
    dyn = struct.pack(
        "<IIQQQQQQ", 2, 6, dynamic_offset, dynamic_offset, dynamic_offset, len(dynamic), len(dynamic), 8
    )
    body = header + load + dyn
    body += strtab + bytes(dynamic_offset - len(body) - len(strtab)) + dynamic
    path.write_bytes(body)
    return path


def run_python(
    code: str, *, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=timeout, check=False
    )


def clean_env(tmp_path: Path) -> dict[str, str]:
    """The default environment: no Dr.Jit variables set by the user, HOME not creatable, TMPDIR private."""
    env = {k: v for k, v in os.environ.items() if k not in ("DRJIT_LIBLLVM_PATH", "DRJIT_CACHE_DIR")}
    env["HOME"] = str(tmp_path / "missing" / "home")
    (tmp_path / "tmp").mkdir()
    env["TMPDIR"] = str(tmp_path / "tmp")
    return env


# ------------------------------------------------------------------------------------------ version reading


def test_soname_gives_version_of_a_file_with_an_unversioned_name(tmp_path):
    lib = inspect_llvm_library(fake_elf_with_soname(tmp_path / "libLLVM.so", "libLLVM.so.21.1"), probe=False)
    assert (lib.major, lib.version_source, lib.usable) == (21, "soname", True)
    old = inspect_llvm_library(
        fake_elf_with_soname(tmp_path / "libLLVM-x.so", "libLLVM-15.so.1"), probe=False
    )
    assert (old.major, old.version_source, old.usable) == (15, "soname", False)


@pytest.mark.parametrize(
    ("name", "major"),
    [
        ("libLLVM.so.23.1", 23),
        ("libLLVM-19.so", 19),
        ("libLLVM-15.so.1", 15),
        ("libLLVM-14.0.6.so.1", 14),
        ("libLLVM-17git.so", 17),
        ("libLLVM.so.1", None),
        ("libLLVM.so", None),
        ("libLLVM.dylib", None),
    ],
)
def test_version_from_file_name_when_there_is_no_soname(tmp_path, name, major):
    path = tmp_path / name
    path.write_bytes(b"not an ELF file")
    lib = inspect_llvm_library(path, probe=False)
    assert lib.major == major
    assert lib.version_source == ("filename" if major else "unknown")


def test_version_from_the_resolved_symlink_name(tmp_path):
    (tmp_path / "libLLVM-20.so.1").write_bytes(b"x")
    (tmp_path / "libLLVM.so").symlink_to("libLLVM-20.so.1")
    assert inspect_llvm_library(tmp_path / "libLLVM.so", probe=False).major == 20


def test_probe_reports_an_unloadable_file_as_unknown(tmp_path):
    path = tmp_path / "libLLVM.so"
    path.write_bytes(b"garbage")
    lib = inspect_llvm_library(path)
    assert lib.major is None and not lib.usable
    assert lib.version_source.startswith("probe: cannot be loaded")


@pytest.mark.skipif(not PACKAGED_LLVM, reason="no libLLVM in sys.prefix/lib")
def test_probe_reads_llvm_get_version_in_a_subprocess():
    major, source = runtime._probe_version(PACKAGED_LLVM[0])
    assert source == "probe"
    assert major == inspect_llvm_library(PACKAGED_LLVM[0]).major >= MIN_LLVM_MAJOR


def test_missing_file_is_unknown(tmp_path):
    lib = inspect_llvm_library(tmp_path / "libLLVM.so.19.1")
    assert lib.major is None and "no such file" in lib.version_source


# ------------------------------------------------------------------------------------------ searching


def test_search_keeps_llvm_libraries_only_best_first_and_deduplicated(tmp_path):
    for name in ("libLLVM-15.so.1", "libLLVM.so.19.1", "libLLVMCore.a", "libLTO.so.19", "libLLVM-19.txt"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "libLLVM.so").symlink_to("libLLVM.so.19.1")
    found = find_llvm_libraries([tmp_path], probe=False)
    assert [(lib.path.name, lib.major, lib.origin) for lib in found] == [
        ("libLLVM.so.19.1", 19, "search_dirs"),
        ("libLLVM-15.so.1", 15, "search_dirs"),
    ]


def test_search_of_missing_or_empty_folders_finds_nothing(tmp_path):
    assert find_llvm_libraries([tmp_path, tmp_path / "nope"]) == []


@pytest.mark.skipif(not PACKAGED_LLVM, reason="no libLLVM in sys.prefix/lib")
def test_default_search_prefers_this_environment():
    found = find_llvm_libraries()
    assert found[0].origin == "environment" and found[0].usable


def test_threads_per_worker():
    assert threads_per_worker(2, n_cores=16) == 8
    assert threads_per_worker(3, n_cores=16) == 5
    assert threads_per_worker(32, n_cores=16) == 1
    assert threads_per_worker(1) >= 1
    with pytest.raises(ValueError, match="n_workers"):
        threads_per_worker(0)


def test_only_the_runtime_imports_mitsuba_or_drjit():
    offences = []
    for path in (ROOT / "simulator").rglob("*.py"):
        if path.name == "runtime.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else (
                    [node.module]
                    if isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                    else []
                )
            )
            offences += [f"{path.name}: {n}" for n in names if n.split(".")[0] in ("mitsuba", "drjit")]
    assert not offences, offences


# ------------------------------------------------------------------------------------------ subprocesses

FIND_NOTHING = """
import json, sys, tempfile
from vocalgrid.simulator import runtime
empty = tempfile.mkdtemp()
runtime._environment_dirs = lambda: []
runtime._distribution_files = lambda: []
runtime._system_dirs = lambda: [runtime.Path(empty)]
try:
    runtime.import_mitsuba()
except runtime.RendererUnavailable as error:
    print(json.dumps({"error": str(error), "drjit_imported": "drjit" in sys.modules,
                      "is_runtime_error": isinstance(error, RuntimeError)}))
"""


def test_no_usable_llvm_gives_a_clear_error_and_never_imports_drjit(tmp_path):
    done = run_python(FIND_NOTHING, env=clean_env(tmp_path))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["is_runtime_error"] and not report["drjit_imported"]
    assert f"version {MIN_LLVM_MAJOR} or newer" in report["error"]
    assert "karellen-llvm-core" in report["error"] and "DRJIT_LIBLLVM_PATH" in report["error"]


def test_only_old_llvm_in_search_dirs_is_refused(tmp_path):
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"x")
    code = f"""
from vocalgrid.simulator import runtime
try:
    runtime.ensure_llvm(search_dirs=[{str(tmp_path)!r}])
except runtime.RendererUnavailable as error:
    print("refused:", error)
"""
    done = run_python(code, env=clean_env(tmp_path))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("refused:") and "LLVM 15" in done.stdout


def test_users_too_old_drjit_libllvm_path_is_refused(tmp_path):
    env = clean_env(tmp_path)
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"x")
    env["DRJIT_LIBLLVM_PATH"] = str(old)
    code = """
import sys
from vocalgrid.simulator import runtime
try:
    runtime.import_mitsuba()
except runtime.RendererUnavailable as error:
    print("refused", "drjit" in sys.modules, error)
"""
    done = run_python(code, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("refused False") and "DRJIT_LIBLLVM_PATH" in done.stdout


def test_drjit_imported_first_without_usable_llvm_is_detected(tmp_path):
    env = clean_env(tmp_path)
    env["DRJIT_LIBLLVM_PATH"] = str(tmp_path / "missing-libLLVM.so")  # drjit then runs without LLVM
    code = """
import drjit
from vocalgrid.simulator import runtime
try:
    runtime.ensure_llvm()
except runtime.RendererUnavailable as error:
    print("refused:", error)
"""
    done = run_python(code, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("refused: drjit was imported before vocalgrid configured it")


@pytest.mark.skipif(not PACKAGED_LLVM, reason="no libLLVM in sys.prefix/lib")
def test_drjit_imported_first_with_good_llvm_is_accepted(tmp_path):
    env = clean_env(tmp_path)
    env["DRJIT_LIBLLVM_PATH"] = str(PACKAGED_LLVM[0])
    code = """
import drjit
from vocalgrid.simulator import runtime
lib = runtime.ensure_llvm()
print(lib.origin, lib.major)
"""
    done = run_python(code, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[0] == "already-loaded" and int(done.stdout.split()[1]) >= MIN_LLVM_MAJOR


RENDER_TINY = """
import json, math, os, sys, time
start = time.perf_counter()
import numpy as np
from vocalgrid.simulator.runtime import ensure_llvm, import_mitsuba, runtime_info, set_thread_count
from vocalgrid.simulator.camera import perspective_sensor_dict
from vocalgrid.toolkit.geometry import Camera
library = ensure_llvm()
mi = import_mitsuba()
imported = time.perf_counter()
set_thread_count(1)
camera = Camera(fx_px=20.0, fy_px=20.0, cx_px=7.5, cy_px=7.5, width_px=16, height_px=16)
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "path", "max_depth": 2},
    "sensor": perspective_sensor_dict(camera, spp=1),
    "light": {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": {"type": "uniform", "value": 1e4}},
    "ball": {"type": "sphere", "center": [0.0, 0.0, 50.0], "radius": 15.0, "bsdf": {"type": "diffuse"}},
})
loaded = time.perf_counter()
image = np.asarray(mi.render(scene, seed=0))
rendered = time.perf_counter()
info = runtime_info()
print(json.dumps({
    "variant": mi.variant(), "library": str(library.path), "origin": library.origin,
    "llvm_version": list(info.llvm_version), "cache_dir": info.cache_dir, "threads": info.thread_count,
    "shape": list(image.shape), "mean": float(image.mean()), "finite": bool(np.isfinite(image).all()),
    "import_s": imported - start, "scene_s": loaded - imported, "render_s": rendered - loaded,
}))
"""


@pytest.mark.slow
def test_fresh_process_with_default_environment_renders_without_aborting(tmp_path):
    env = clean_env(tmp_path)
    done = run_python(RENDER_TINY, env=env)
    assert done.returncode == 0, f"exit {done.returncode}\n{done.stderr[-3000:]}"
    report = json.loads(done.stdout)
    assert report["variant"] in ("llvm_ad_mono", "cuda_ad_mono")
    assert report["llvm_version"][0] >= MIN_LLVM_MAJOR
    assert report["origin"] in ("environment", "system")
    assert report["shape"][:2] == [16, 16] and report["finite"] and report["mean"] > 0
    assert report["threads"] == 1
    # HOME cannot be created, so the kernel cache went to a private folder under TMPDIR, and was used.
    cache = Path(report["cache_dir"])
    assert cache.parent == tmp_path / "tmp" and any(cache.iterdir())


@pytest.mark.slow
def test_a_child_process_inherits_the_configuration(tmp_path):
    env = clean_env(tmp_path)
    code = f"""
import os, subprocess, sys
from vocalgrid.simulator.runtime import import_mitsuba
import_mitsuba()
child = subprocess.run([sys.executable, "-c", {RENDER_TINY!r}], capture_output=True, text=True)
print(child.returncode, os.environ["DRJIT_LIBLLVM_PATH"])
print(child.stdout)
"""
    done = run_python(code, env=env)
    assert done.returncode == 0, done.stderr
    first, second = done.stdout.split("\n", 1)
    assert first.split()[0] == "0"
    report = json.loads(second)
    assert report["origin"] == "DRJIT_LIBLLVM_PATH" and report["library"] == first.split()[1]


SELECT_VARIANTS = """
import json
from vocalgrid.simulator import runtime
report = {"cuda": runtime.cuda_available(), "default": runtime.select_variant()}
try:
    runtime.select_variant("no_such_variant")
except ValueError as error:
    report["bad"] = str(error)
try:
    report["cuda_preferred"] = runtime.select_variant("cuda_ad_mono")
except runtime.RendererUnavailable:
    report["cuda_preferred"] = "refused"
report["switched"] = runtime.import_mitsuba("scalar_rgb").variant()
report["kept"] = runtime.import_mitsuba().variant()
report["back"] = runtime.import_mitsuba("llvm_ad_mono").variant()
print(json.dumps(report))
"""


def test_variant_selection(tmp_path):
    done = run_python(SELECT_VARIANTS, env=clean_env(tmp_path))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["default"] == ("cuda_ad_mono" if report["cuda"] else "llvm_ad_mono")
    assert "no_such_variant" in report["bad"]
    assert report["cuda_preferred"] == ("cuda_ad_mono" if report["cuda"] else "refused")
    switches = (report["switched"], report["kept"], report["back"])
    assert switches == ("scalar_rgb", "scalar_rgb", "llvm_ad_mono")
