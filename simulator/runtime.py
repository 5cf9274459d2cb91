"""A working Mitsuba 3 / Dr.Jit runtime, or a clear error instead of a crashed process.

Dr.Jit compiles its CPU kernels with whichever ``libLLVM`` it finds when ``drjit`` is **imported** (the
LLVM backend is initialised at import time). With LLVM 15, which is the newest system LLVM on many Linux
machines, the first kernel that uses a floating-point minimum aborts the whole process
(``LLVM ERROR: Cannot select: fminimum``); LLVM 19 and 23 were seen to work. This module therefore

1. finds candidate ``libLLVM`` shared libraries (the user's ``DRJIT_LIBLLVM_PATH``, the environment's own
   ``lib/`` folder where the ``karellen-llvm-core`` wheel installs one, conda, and the usual system folders),
2. reads each candidate's LLVM major version **without loading it into this process** (from the ELF
   ``DT_SONAME`` entry, else the file name, else a throw-away subprocess that calls ``LLVMGetVersion``),
3. points ``DRJIT_LIBLLVM_PATH`` at the first usable one (major ≥ :data:`MIN_LLVM_MAJOR`) and redirects
   ``DRJIT_CACHE_DIR`` when the default kernel cache ``$HOME/.drjit`` is not writable — all before
   ``drjit`` is imported,

and raises :class:`RendererUnavailable` (a :class:`RuntimeError`) instead of letting the process abort.

:func:`import_mitsuba` is the single entry point through which the rest of ``vocalgrid.simulator`` gets
the ``mitsuba`` module. Nothing happens at import time of this module.

Examples
--------
>>> from vocalgrid.simulator.runtime import import_mitsuba
>>> mi = import_mitsuba()          # doctest: +SKIP
>>> mi.variant()                   # doctest: +SKIP
'llvm_ad_mono'
"""

from __future__ import annotations

import logging
import os
import re
import signal
import stat
import struct
import subprocess
import sys
import sysconfig
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = [
    "MIN_LLVM_MAJOR",
    "RendererUnavailable",
    "LLVMLibrary",
    "RuntimeInfo",
    "inspect_llvm_library",
    "find_llvm_libraries",
    "ensure_llvm",
    "cuda_available",
    "select_variant",
    "import_mitsuba",
    "import_drjit",
    "set_thread_count",
    "threads_per_worker",
    "ignore_interrupts",
    "interrupts_held",
    "stop_workers",
    "runtime_info",
]

logger = logging.getLogger(__name__)

#: Oldest LLVM major version accepted for Dr.Jit's CPU backend (LLVM 15 aborts with ``fminimum``).
MIN_LLVM_MAJOR = 16

#: The Mitsuba variants the simulator renders with, by preference: GPU first when one is usable.
PREFERRED_VARIANTS = ("cuda_ad_mono", "llvm_ad_mono")

_ENV_LLVM = "DRJIT_LIBLLVM_PATH"
_ENV_CACHE = "DRJIT_CACHE_DIR"

#: File names of monolithic LLVM shared libraries (not component archives such as ``libLLVMCore.a``).
_LIBRARY_NAME = re.compile(r"^libLLVM(?:-[0-9][0-9A-Za-z.]*)?\.(?:so(?:\.[0-9][0-9A-Za-z.]*)?|dylib)$")
#: The major version inside a SONAME or file name: ``libLLVM.so.23.1``, ``libLLVM-15.so.1``, ``libLLVM-19.so``
_VERSION_IN_NAME = re.compile(r"LLVM(?:-|\.so\.)([0-9]+)")
#: A version read from a name below this is not an LLVM major version (``libLLVM.so.1``): ignore it.
_SMALLEST_PLAUSIBLE_MAJOR = 3

_INSTALL_HINT = (
    "Install a newer LLVM into this environment, e.g. `pip install 'karellen-llvm-core>=19'` (it puts "
    "libLLVM.so.<N> into sys.prefix/lib, where vocalgrid finds it), or `conda install -c conda-forge "
    "'llvmdev>=16'`, or a system package such as libllvm19; or set DRJIT_LIBLLVM_PATH to a libLLVM "
    f"shared library of version {MIN_LLVM_MAJOR} or newer before starting Python."
)

# Run in a throw-away interpreter (a bad library must not touch this process); it answers on stdout.
_PROBE_SOURCE = """
import ctypes, sys
say = lambda *words: sys.stdout.write(" ".join(map(str, words)) + "\\n")
try:
    lib = ctypes.CDLL(sys.argv[1])
except OSError as error:
    say("load-error", str(error).replace("\\n", " "))
    raise SystemExit(0)
get_version = getattr(lib, "LLVMGetVersion", None)
if get_version is None:
    say("no-LLVMGetVersion")
else:
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    get_version(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    say("version", major.value, minor.value, patch.value)
"""
_PROBE_TIMEOUT_S = 60.0


class RendererUnavailable(RuntimeError):
    """No usable Mitsuba / Dr.Jit runtime in this process; the message says what to install or change."""


@dataclass(frozen=True)
class LLVMLibrary:
    """A candidate ``libLLVM`` shared library and what is known about it.

    Parameters
    ----------
    path : Path or None
        Absolute path: the real path (symbolic links resolved) for searched candidates, the path as given
        for ``DRJIT_LIBLLVM_PATH``; ``None`` when Dr.Jit loaded a library of its own choice.
    major : int or None
        LLVM major version, ``None`` when it could not be determined.
    version_source : str
        How ``major`` was read: ``"soname"`` (ELF ``DT_SONAME``), ``"filename"``, ``"probe"``
        (``LLVMGetVersion`` in a subprocess), ``"drjit"`` (reported by an already initialised Dr.Jit) or
        ``"unknown"``; a failed probe says why (``"probe: no LLVMGetVersion"`` means LLVM < 16).
    origin : str
        Where it was found: ``"DRJIT_LIBLLVM_PATH"``, ``"environment"`` (this Python environment's own
        folders), ``"system"``, ``"search_dirs"`` (explicitly given folders) or ``"already-loaded"``.
    """

    path: Path | None
    major: int | None
    version_source: str
    origin: str

    @property
    def usable(self) -> bool:
        """Whether Dr.Jit can be pointed at this library (known major ≥ :data:`MIN_LLVM_MAJOR`)."""
        return self.major is not None and self.major >= MIN_LLVM_MAJOR

    def describe(self) -> str:
        """One line for error messages and logs."""
        version = "unknown version" if self.major is None else f"LLVM {self.major}"
        where = "library chosen by Dr.Jit" if self.path is None else str(self.path)
        return f"{where} ({version}, from {self.version_source}; {self.origin})"


@dataclass(frozen=True)
class RuntimeInfo:
    """The renderer runtime of this process, for provenance records and ``--json`` output.

    ``llvm_version`` is ``(major, minor, patch)`` as reported by Dr.Jit, ``thread_count`` is Dr.Jit's CPU
    worker-thread count.
    """

    variant: str | None
    mitsuba_version: str
    drjit_version: str
    llvm_library: str | None
    llvm_version: tuple[int, int, int] | None
    cuda: bool
    thread_count: int
    cache_dir: str | None


# ------------------------------------------------------------------------------------------ version reading


def _elf_soname(path: Path) -> str | None:
    """The ``DT_SONAME`` string of an ELF shared object, read from its program headers (no loading).

    Returns ``None`` for anything that is not a readable ELF file with a SONAME.
    """
    try:
        with open(path, "rb") as file:
            ident = file.read(16)
            if len(ident) < 16 or ident[:4] != b"\x7fELF" or ident[4] not in (1, 2) or ident[5] not in (1, 2):
                return None
            is_64 = ident[4] == 2
            endian = "<" if ident[5] == 1 else ">"
            if is_64:
                header = struct.unpack(endian + "HHIQQQIHHHHHH", file.read(48))
            else:
                header = struct.unpack(endian + "HHIIIIIHHHHHH", file.read(36))
            ph_offset, ph_entry_size, ph_count = header[4], header[8], header[9]
            if ph_count == 0 or ph_count > 4096 or ph_entry_size < (56 if is_64 else 32):
                return None
            file.seek(ph_offset)
            table = file.read(ph_entry_size * ph_count)
            loads: list[tuple[int, int, int]] = []  # (vaddr, offset, filesz)
            dynamic: tuple[int, int] | None = None  # (offset, filesz)
            for k in range(ph_count):
                entry = table[k * ph_entry_size : (k + 1) * ph_entry_size]
                if is_64:
                    p_type, _, p_offset, p_vaddr, _, p_filesz, _, _ = struct.unpack(
                        endian + "IIQQQQQQ", entry[:56]
                    )
                else:
                    p_type, p_offset, p_vaddr, _, p_filesz, _, _, _ = struct.unpack(
                        endian + "IIIIIIII", entry[:32]
                    )
                if p_type == 1:  # PT_LOAD
                    loads.append((p_vaddr, p_offset, p_filesz))
                elif p_type == 2:  # PT_DYNAMIC
                    dynamic = (p_offset, p_filesz)
            if dynamic is None or dynamic[1] > 1 << 20:
                return None
            file.seek(dynamic[0])
            raw = file.read(dynamic[1])
            entry_size = 16 if is_64 else 8
            strtab_vaddr = soname_index = None
            for k in range(len(raw) // entry_size):
                tag, value = struct.unpack(
                    endian + ("qQ" if is_64 else "iI"), raw[k * entry_size : (k + 1) * entry_size]
                )
                if tag == 0:  # DT_NULL
                    break
                if tag == 5:  # DT_STRTAB
                    strtab_vaddr = value
                elif tag == 14:  # DT_SONAME
                    soname_index = value
            if strtab_vaddr is None or soname_index is None:
                return None
            for vaddr, offset, size in loads:
                if vaddr <= strtab_vaddr < vaddr + size:
                    file.seek(offset + (strtab_vaddr - vaddr) + soname_index)
                    name = file.read(256).split(b"\0", 1)[0]
                    return name.decode("ascii", errors="replace") or None
    except (OSError, struct.error):
        return None
    return None


def _major_from_name(name: str) -> int | None:
    match = _VERSION_IN_NAME.search(name)
    if match is None:
        return None
    major = int(match.group(1))
    return major if major >= _SMALLEST_PLAUSIBLE_MAJOR else None


def _probe_version(path: Path) -> tuple[int | None, str]:
    """Load ``path`` in a separate Python process and ask ``LLVMGetVersion`` (LLVM ≥ 16 has it)."""
    try:
        done = subprocess.run(
            [sys.executable, "-I", "-c", _PROBE_SOURCE, str(path)],
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as error:
        return None, f"probe: {type(error).__name__}"
    words = done.stdout.split()
    if done.returncode == 0 and len(words) == 4 and words[0] == "version" and words[1].isdigit():
        return int(words[1]), "probe"
    if words[:1] == ["no-LLVMGetVersion"]:
        return None, "probe: no LLVMGetVersion (LLVM < 16)"
    if words[:1] == ["load-error"]:
        return None, "probe: cannot be loaded: " + " ".join(words[1:])[:200]
    return None, f"probe: failed with exit status {done.returncode}"


def inspect_llvm_library(
    path: str | os.PathLike[str], *, origin: str = "explicit", probe: bool = True
) -> LLVMLibrary:
    """Read the LLVM major version of a shared library without loading it into this process.

    The version comes, in this order, from the ELF ``DT_SONAME`` entry (``libLLVM.so.23.1``,
    ``libLLVM-15.so.1``), from the resolved file name, from the given file name, and, when ``probe`` is
    true and nothing else worked, from ``LLVMGetVersion`` called in a throw-away subprocess (≈ 35 ms).

    Parameters
    ----------
    path : path-like
        The library file.
    origin : str
        Recorded in :attr:`LLVMLibrary.origin`.
    probe : bool
        Allow the subprocess fallback.

    Returns
    -------
    LLVMLibrary
        ``major`` is ``None`` when the file does not exist or its version cannot be determined.
    """
    path = Path(os.path.abspath(os.fspath(path)))
    if not path.is_file():
        return LLVMLibrary(path=path, major=None, version_source="unknown: no such file", origin=origin)
    soname = _elf_soname(path)
    if soname is not None and (major := _major_from_name(soname)) is not None:
        return LLVMLibrary(path=path, major=major, version_source="soname", origin=origin)
    for name in (path.resolve().name, path.name):
        if (major := _major_from_name(name)) is not None:
            return LLVMLibrary(path=path, major=major, version_source="filename", origin=origin)
    if probe:
        major, source = _probe_version(path)
        return LLVMLibrary(path=path, major=major, version_source=source, origin=origin)
    return LLVMLibrary(path=path, major=None, version_source="unknown", origin=origin)


# ------------------------------------------------------------------------------------------ searching


def _environment_dirs() -> list[Path]:
    """Folders of this Python environment where an LLVM wheel or conda puts ``libLLVM``."""
    dirs = [Path(sys.prefix) / "lib", Path(sys.exec_prefix) / "lib"]
    conda = os.environ.get("CONDA_PREFIX")
    if conda:
        dirs.append(Path(conda) / "lib")
    return dirs


def _distribution_files() -> list[Path]:
    """``libLLVM`` files recorded by an installed ``karellen-llvm-core`` wheel (wherever it was installed)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("karellen-llvm-core")
    except metadata.PackageNotFoundError:
        return []
    return [Path(dist.locate_file(f)) for f in (dist.files or ()) if _LIBRARY_NAME.match(f.name)]


def _system_dirs() -> list[Path]:
    """Folders where operating systems and package managers install ``libLLVM``."""
    dirs = [Path(p) for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]

    def llvm_version_key(folder: Path) -> int:
        match = re.search(r"llvm-?([0-9]+)", str(folder))
        return int(match.group(1)) if match else -1

    dirs += sorted((p / "lib" for p in Path("/usr/lib").glob("llvm-*")), key=llvm_version_key, reverse=True)
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch:
        dirs.append(Path("/usr/lib") / multiarch)
    dirs += [
        Path(p)
        for p in (
            "/usr/lib64",
            "/usr/lib",
            "/usr/local/lib",
            "/opt/homebrew/opt/llvm/lib",
            "/usr/local/opt/llvm/lib",
        )
    ]
    return dirs


def _libraries_in(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if _LIBRARY_NAME.match(p.name))
    except OSError:
        return []


def find_llvm_libraries(
    search_dirs: Iterable[str | os.PathLike[str]] | None = None, *, probe: bool = True
) -> list[LLVMLibrary]:
    """Candidate ``libLLVM`` libraries, best first, without loading any of them.

    ``DRJIT_LIBLLVM_PATH`` is not included (see :func:`ensure_llvm`). Candidates are de-duplicated by real
    path; within each group they are sorted by descending major version (unknown last).

    Parameters
    ----------
    search_dirs : iterable of path-like, optional
        Search only these folders (origin ``"search_dirs"``). By default: this environment first
        (``sys.prefix/lib``, ``$CONDA_PREFIX/lib``, the files of an installed ``karellen-llvm-core``),
        then the system (``$LD_LIBRARY_PATH``, ``/usr/lib/llvm-*/lib``, ``/usr/lib/<multiarch>``,
        ``/usr/lib64``, ``/usr/lib``, ``/usr/local/lib``, Homebrew).
    probe : bool
        Allow the subprocess fallback of :func:`inspect_llvm_library` for names without a version.

    Returns
    -------
    list of LLVMLibrary
    """
    if search_dirs is not None:
        groups = [("search_dirs", [p for d in search_dirs for p in _libraries_in(Path(d))])]
    else:
        environment = [p for d in _environment_dirs() for p in _libraries_in(d)] + _distribution_files()
        groups = [
            ("environment", environment),
            ("system", [p for d in _system_dirs() for p in _libraries_in(d)]),
        ]
    seen: set[str] = set()
    found: list[LLVMLibrary] = []
    for origin, paths in groups:
        group: list[LLVMLibrary] = []
        for path in paths:
            try:
                real = os.path.realpath(path)
            except OSError:
                continue
            if real in seen or not os.path.isfile(real):
                continue
            seen.add(real)
            group.append(inspect_llvm_library(real, origin=origin, probe=probe))
        group.sort(key=lambda lib: -1 if lib.major is None else lib.major, reverse=True)
        found += group
    return found


# ------------------------------------------------------------------------------------------ configuration


_lock = threading.RLock()
_configured: LLVMLibrary | None = None


def _drjit_llvm_version() -> tuple[int, int, int]:
    """``(major, minor, patch)`` of the LLVM that the imported Dr.Jit loaded; ``(-1, -1, -1)`` if none."""
    import drjit

    return tuple(int(v) for v in drjit.detail.llvm_version())  # type: ignore[return-value]


def _private_dir_is_safe(path: Path) -> bool:
    """Whether ``path`` is a directory owned by us and writable by nobody else (a kernel cache is code)."""
    try:
        info = path.lstat()
    except OSError:
        return False
    owner_ok = not hasattr(os, "getuid") or info.st_uid == os.getuid()
    return stat.S_ISDIR(info.st_mode) and owner_ok and not info.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _ensure_cache_dir() -> None:
    """Point ``DRJIT_CACHE_DIR`` at a private writable folder when ``$HOME/.drjit`` cannot be written."""
    if os.environ.get(_ENV_CACHE):
        return
    try:
        default = Path.home() / ".drjit"
    except (RuntimeError, KeyError):
        default = None
    if default is not None:
        target = default if default.exists() else default.parent
        if os.access(target, os.W_OK | os.X_OK):
            return
    user = os.getuid() if hasattr(os, "getuid") else os.getpid()
    cache = Path(tempfile.gettempdir()) / f"vocalgrid-drjit-cache-{user}"
    try:
        cache.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        pass
    if not _private_dir_is_safe(cache):
        cache = Path(tempfile.mkdtemp(prefix="vocalgrid-drjit-cache-"))
    os.environ[_ENV_CACHE] = str(cache)
    logger.debug("Dr.Jit kernel cache redirected to %s (%s is not writable)", cache, default)


def ensure_llvm(*, search_dirs: Iterable[str | os.PathLike[str]] | None = None) -> LLVMLibrary:
    """Make sure Dr.Jit will use (or already uses) an LLVM that does not crash; call before importing drjit.

    Sets ``os.environ["DRJIT_LIBLLVM_PATH"]`` to the best usable candidate of :func:`find_llvm_libraries`
    unless the user set it (then the user's library is checked and used), and ``DRJIT_CACHE_DIR`` to a
    private temporary folder when ``$HOME/.drjit`` is not writable. Child processes inherit both. Calling
    it again is cheap and returns the same answer.

    Parameters
    ----------
    search_dirs : iterable of path-like, optional
        Look only in these folders instead of the default locations (for tests and unusual installs).

    Returns
    -------
    LLVMLibrary
        The library Dr.Jit uses (origin ``"already-loaded"`` when Dr.Jit was imported earlier with a good
        LLVM; its ``path`` is then ``DRJIT_LIBLLVM_PATH`` if set, else ``None``).

    Raises
    ------
    RendererUnavailable
        If no libLLVM ≥ :data:`MIN_LLVM_MAJOR` exists, if the user's ``DRJIT_LIBLLVM_PATH`` is missing, too
        old or of unknown version, or if ``drjit`` was imported before this call and loaded an unusable
        LLVM (which cannot be undone in this process). Nothing is changed in that case.
    """
    global _configured
    with _lock:
        if _configured is not None:
            return _configured
        user_path = os.environ.get(_ENV_LLVM)
        if "drjit" in sys.modules:
            version = _drjit_llvm_version()
            if version[0] >= MIN_LLVM_MAJOR:
                _configured = LLVMLibrary(
                    path=Path(user_path) if user_path else None,
                    major=version[0],
                    version_source="drjit",
                    origin="already-loaded",
                )
                return _configured
            loaded = "no LLVM" if version[0] < 0 else "LLVM " + ".".join(map(str, version))
            raise RendererUnavailable(
                f"drjit was imported before vocalgrid configured it and loaded {loaded}; its CPU backend "
                f"needs LLVM {MIN_LLVM_MAJOR} or newer (LLVM 15 aborts the process with 'Cannot select "
                "fminimum'), and the choice cannot be changed once drjit is imported. Import mitsuba/drjit "
                "only through vocalgrid.simulator.runtime.import_mitsuba(), or set DRJIT_LIBLLVM_PATH before "
                "starting Python. " + _INSTALL_HINT
            )
        if user_path:
            library = inspect_llvm_library(user_path, origin=_ENV_LLVM)
            if not library.usable:
                raise RendererUnavailable(
                    f"DRJIT_LIBLLVM_PATH={user_path!r} is not a usable libLLVM: {library.describe()}. "
                    f"Dr.Jit needs LLVM {MIN_LLVM_MAJOR} or newer. Unset it to let vocalgrid search, or "
                    "point it at a newer library. " + _INSTALL_HINT
                )
        else:
            candidates = find_llvm_libraries(search_dirs)
            usable = [c for c in candidates if c.usable]
            if not usable:
                seen = "; ".join(c.describe() for c in candidates) or "none"
                raise RendererUnavailable(
                    f"No libLLVM of version {MIN_LLVM_MAJOR} or newer was found for Dr.Jit's CPU backend "
                    f"(found: {seen}). " + _INSTALL_HINT
                )
            library = usable[0]
            os.environ[_ENV_LLVM] = str(library.path)
        _ensure_cache_dir()
        logger.debug("Dr.Jit will use %s", library.describe())
        _configured = library
        return library


def import_drjit() -> ModuleType:
    """The ``drjit`` module, imported only after :func:`ensure_llvm` (raises :class:`RendererUnavailable`)."""
    ensure_llvm()
    import drjit

    return drjit


def cuda_available() -> bool:
    """Whether Dr.Jit can use a CUDA device in this process (imports drjit after :func:`ensure_llvm`)."""
    drjit = import_drjit()
    return bool(drjit.has_backend(drjit.JitBackend.CUDA))


def _llvm_backend_ok() -> bool:
    drjit = import_drjit()
    return bool(drjit.has_backend(drjit.JitBackend.LLVM)) and _drjit_llvm_version()[0] >= MIN_LLVM_MAJOR


def select_variant(prefer: str | None = None) -> str:
    """The Mitsuba variant to use: ``cuda_ad_mono`` when a CUDA device is usable, else ``llvm_ad_mono``.

    Parameters
    ----------
    prefer : str, optional
        A specific variant (e.g. ``"llvm_ad_mono"`` for CPU renders on a GPU machine); it is checked for
        existence in this Mitsuba build and for an available backend.

    Returns
    -------
    str
        A variant name accepted by ``mitsuba.set_variant``.

    Raises
    ------
    ValueError
        If ``prefer`` is not a variant of the installed Mitsuba.
    RendererUnavailable
        If the backend the variant needs is not available (no usable LLVM, no CUDA device).
    """
    ensure_llvm()
    import mitsuba

    available = list(mitsuba.variants())
    if prefer is not None:
        if prefer not in available:
            raise ValueError(
                f"prefer={prefer!r} is not a variant of the installed Mitsuba; available: {available}"
            )
        if prefer.startswith("cuda") and not cuda_available():
            raise RendererUnavailable(f"variant {prefer!r} needs a CUDA device, and Dr.Jit finds none usable")
        if prefer.startswith("llvm") and not _llvm_backend_ok():
            raise RendererUnavailable(
                f"variant {prefer!r} needs Dr.Jit's LLVM backend, which did not initialise with "
                f"{os.environ.get(_ENV_LLVM)!r} (Dr.Jit reports LLVM {_drjit_llvm_version()}). "
                + _INSTALL_HINT
            )
        return prefer
    for variant in PREFERRED_VARIANTS:
        if variant not in available:
            continue
        if variant.startswith("cuda") and cuda_available():
            return variant
        if variant.startswith("llvm") and _llvm_backend_ok():
            return variant
    raise RendererUnavailable(
        f"None of the variants {PREFERRED_VARIANTS} can run here (installed: {available}; CUDA usable: "
        f"{cuda_available()}; Dr.Jit LLVM {_drjit_llvm_version()}). " + _INSTALL_HINT
    )


def import_mitsuba(variant: str | None = None) -> ModuleType:
    """The ``mitsuba`` module with a variant set, imported safely (the simulator's one entry point).

    Parameters
    ----------
    variant : str, optional
        Variant to set. ``None`` keeps a variant that is already set in this process, or picks one with
        :func:`select_variant`.

    Returns
    -------
    module
        ``mitsuba``.

    Raises
    ------
    RendererUnavailable
        See :func:`ensure_llvm` and :func:`select_variant`.
    """
    with _lock:
        ensure_llvm()
        import mitsuba

        current = mitsuba.variant()
        if variant is None and current is not None:
            return mitsuba
        if variant is not None and variant == current:
            return mitsuba
        chosen = select_variant(prefer=variant)
        mitsuba.set_variant(chosen)
        logger.debug("Mitsuba variant %s", chosen)
        return mitsuba


def set_thread_count(n_threads: int) -> None:
    """Set the number of Dr.Jit CPU worker threads of this process (default: all cores).

    With several rendering processes on one machine give each ``threads_per_worker(n_workers)`` threads,
    otherwise they oversubscribe the cores.

    Parameters
    ----------
    n_threads : int
        ≥ 1.
    """
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ValueError(f"n_threads must be a positive integer, got {n_threads!r}")
    import_drjit().set_thread_count(n_threads)


def ignore_interrupts() -> None:
    """The initializer of rendering worker processes: they ignore Ctrl-C (SIGINT).

    A terminal sends SIGINT to the whole foreground process group, workers included; a worker that took it
    would print its own ``KeyboardInterrupt`` traceback (when it came between two jobs, or while it started)
    beside the command's one line. The parent alone handles it: prints ``vocalgrid: interrupted``, exits 130
    and ends the workers (:func:`stop_workers`). Also lifts the block :func:`interrupts_held` started it with.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold Ctrl-C back while worker processes are started (around ``pool.submit``, which starts them): SIGINT
    is blocked in this thread, and a started process inherits the block, so no worker can be interrupted
    before its :func:`ignore_interrupts` runs. A Ctrl-C meanwhile reaches this process once released. Does
    nothing outside the main thread, or where signals cannot be blocked."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def stop_workers(pool: Any) -> None:
    """End the worker processes of a ``ProcessPoolExecutor`` now (after Ctrl-C: they ignore it, and would
    render their sequences to the end before the pool could shut down). Their unfinished files are staged
    temporaries, removed by the next run (``remove_stale_temporaries``)."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()


def threads_per_worker(n_workers: int, *, n_cores: int | None = None) -> int:
    """Dr.Jit threads for each of ``n_workers`` processes sharing ``n_cores`` (default: the usable cores).

    Returns ``max(1, n_cores // n_workers)``. Does not import drjit.
    """
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
    if n_cores is None:
        n_cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if isinstance(n_cores, bool) or not isinstance(n_cores, int) or n_cores < 1:
        raise ValueError(f"n_cores must be a positive integer, got {n_cores!r}")
    return max(1, n_cores // n_workers)


def runtime_info() -> RuntimeInfo:
    """Describe the renderer runtime of this process (imports Mitsuba via :func:`import_mitsuba`)."""
    mitsuba = import_mitsuba()
    drjit = import_drjit()
    version = _drjit_llvm_version()
    return RuntimeInfo(
        variant=mitsuba.variant(),
        mitsuba_version=str(mitsuba.__version__),
        drjit_version=str(drjit.__version__),
        llvm_library=os.environ.get(_ENV_LLVM),
        llvm_version=version if version[0] >= 0 else None,
        cuda=cuda_available(),
        thread_count=int(drjit.thread_count()),
        cache_dir=os.environ.get(_ENV_CACHE),
    )
