"""File plumbing shared by every format: the error type, atomic writes, output-path checks, strict JSON,
HDF5 attribute reading, provenance. (Public: the workflows, the commands and the simulator write through it;
``vocalgrid.datasets._files`` is the old name of this module, kept for one release.)"""

from __future__ import annotations

import datetime as _dt
import errno
import fnmatch
import json
import math
import os
import re
import shlex
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Collection, Iterable, Iterator
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

__all__ = [
    "FileFormatError",
    "OutputPathError",
    "StagedFile",
    "check_output_file",
    "check_output_folder",
    "refuse_input_as_output",
    "refuse_links_out_of",
    "StagedFolder",
    "StagedWriter",
    "remove_stale_temporaries",
    "describe_os_error",
    "damaged_file_error",
    "unreadable_file_error",
    "text_attr",
    "number_attr",
    "atomic_write",
    "atomic_path",
    "read_json_object",
    "provenance",
    "vocalgrid_version",
    "parse_format_version",
    "jsonable",
    "dumps_json",
    "write_json",
    "resolve_name_or_path",
    "TEMP_PREFIX",
]


class FileFormatError(ValueError):
    """A file that cannot be read as what it claims to be; names the file and, where known, the field.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    field : str or None
        The offending key (dotted for nested keys, e.g. ``"camera.K"``).
    """

    def __init__(self, path: os.PathLike[str] | str, field: str | None, message: str) -> None:
        self.path = Path(path)
        self.field = field
        self.reason = message
        where = f"{self.path}" + (f": field '{field}'" if field else "")
        super().__init__(f"{where}: {message}")


def vocalgrid_version() -> str:
    """The installed vocalgrid version (``"unknown"`` when running from an uninstalled tree).

    Returns
    -------
    str
        The version of the installed ``vocalgrid`` distribution, e.g. ``"0.4.0"``, or ``"unknown"``.
    """
    try:
        return metadata.version("vocalgrid")
    except metadata.PackageNotFoundError:
        return "unknown"


def provenance(
    *, seed: int | None = None, spec: Any = None, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """What made a file: vocalgrid version, command line, UTC time, and optionally the seed and resolved spec.

    Parameters
    ----------
    seed : int, optional
        Keyword-only: the seed that made the file, stored as ``"seed"`` (omitted when ``None``).
    spec : any, optional
        Keyword-only: the resolved spec (JSON-able), stored as ``"spec"`` (omitted when ``None``).
    extra : dict, optional
        Keyword-only: further entries, merged in last (they replace entries of the same name).

    Returns
    -------
    dict
        ``{"vocalgrid_version": str, "command_line": str, "created_utc": ISO 8601 str, ...}``; the command
        line is the program's base name and its arguments, shell-quoted (empty when there is no ``sys.argv``).
    """
    record: dict[str, Any] = {
        "vocalgrid_version": vocalgrid_version(),
        "command_line": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])
        if sys.argv and sys.argv[0]
        else "",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if seed is not None:
        record["seed"] = int(seed)
    if spec is not None:
        record["spec"] = spec
    if extra:
        record.update(extra)
    return record


class OutputPathError(ValueError):
    """An output path that cannot be written (a folder where a file is wanted, a file where a folder is
    wanted, a path under a file, a folder that is not writable); raised before anything is written.

    Attributes
    ----------
    path : pathlib.Path
        The path that was asked for.
    """

    def __init__(self, path: os.PathLike[str] | str, message: str) -> None:
        self.path = Path(path)
        self.reason = message
        super().__init__(f"{self.path}: {message}")


#: Prefix of the hidden staging folders that atomic writes use beside their target.
TEMP_PREFIX = ".vocalgrid-tmp-"
#: A staging folder untouched this long is stale whoever made it (seconds).
STALE_AFTER_S = 24 * 3600.0
#: Temporaries of older vocalgrid versions (``.NAME.<random>.part[.ext]``) untouched this long are removed
#: (seconds).
LEGACY_STALE_AFTER_S = 3600.0
_LEGACY_TEMPORARY = re.compile(r"\..+\.part(\.[A-Za-z0-9]+)?")


def _blocking_file(path: Path) -> Path | None:
    """The first existing ancestor of ``path`` (or ``path`` itself) that is not a folder, if any."""
    for ancestor in [*reversed(path.parents), path]:
        if ancestor.exists() and not ancestor.is_dir():
            return ancestor
        if not ancestor.exists():
            return None
    return None


def _make_folder(folder: Path, what: Path) -> None:
    blocker = _blocking_file(folder)
    if blocker is not None:
        raise OutputPathError(
            what, f"{blocker} is a file, not a folder: choose an output path that does not lie under a file"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except PermissionError:
        raise OutputPathError(
            what, f"cannot create the folder {folder} (permission denied): choose a folder you can write to"
        ) from None
    except OSError as error:
        if error.errno == errno.EROFS:
            raise OutputPathError(what, f"cannot create the folder {folder} ({_READ_ONLY})") from None
        raise OutputPathError(
            what, f"cannot create the folder {folder} ({error.strerror}): choose another output path"
        ) from None
    if not os.access(folder, os.W_OK | os.X_OK):
        if _read_only(folder):
            raise OutputPathError(what, f"the folder {folder} is not writable ({_READ_ONLY})")
        raise OutputPathError(
            what, f"the folder {folder} is not writable (permission denied): choose a folder you can write to"
        )


#: What to do about a read-only file system (as about a folder without write permission).
_READ_ONLY = "read-only file system: choose a folder on a file system you can write to"


def _read_only(folder: Path) -> bool:
    """Whether ``folder`` lies on a file system mounted read-only."""
    try:
        return bool(os.statvfs(folder).f_flag & getattr(os, "ST_RDONLY", 1))
    except (OSError, AttributeError):
        return False


def check_output_file(path: os.PathLike[str] | str) -> Path:
    """Check, before any work, that ``path`` can be written as a file; creates its folder. Returns the path.

    Raises :class:`OutputPathError` for an existing folder under that name, a path under a file, or a folder
    that cannot be created or written. An existing file is fine (it is replaced atomically on success).

    Parameters
    ----------
    path : str or os.PathLike
        The file that will be written.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path`` (not resolved).
    """
    target = Path(path)
    if target.is_dir():
        raise OutputPathError(target, "is a folder: give a file name (e.g. inside it)")
    _make_folder(target.parent, target)
    return target


def check_output_folder(path: os.PathLike[str] | str) -> Path:
    """Check, before any work, that ``path`` is or can become a writable folder; creates it. Returns it.

    Raises :class:`OutputPathError` for an existing file under that name (left untouched), a path under a
    file, or a folder that cannot be created or written.

    Parameters
    ----------
    path : str or os.PathLike
        The output folder.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path`` (not resolved); the folder exists afterwards.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputPathError(
            folder, "is a file, not a folder: give a folder name (the file is left as it is)"
        )
    _make_folder(folder, folder)
    return folder


def _real(path: os.PathLike[str] | str) -> Path:
    """``path`` absolute with every symbolic link followed (``..`` after a link goes up from its target)."""
    return Path(os.path.realpath(os.path.abspath(path)))


def _same(a: os.PathLike[str] | str, b: os.PathLike[str] | str) -> bool:
    """Whether two paths name the same file or folder: :func:`os.path.samefile` where both exist (hard links
    and case-insensitive file systems too), else the paths with their links followed."""
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
    except OSError:
        pass
    return _real(a) == _real(b)


def _within(path: Path, folder: Path) -> tuple[str, ...] | None:
    """The parts of ``path`` below ``folder`` (both absolute), or None when it does not lie in it."""
    try:
        return path.relative_to(folder).parts
    except ValueError:
        return None


def _matches(parts: tuple[str, ...], pattern: str) -> bool:
    """A relative path (its parts) against a glob pattern, one path component against one pattern
    component."""
    wanted = Path(pattern).parts
    return len(parts) == len(wanted) and all(
        fnmatch.fnmatchcase(part, want) for part, want in zip(parts, wanted)
    )


def refuse_input_as_output(
    out: os.PathLike[str] | str,
    inputs: Iterable[tuple[str, os.PathLike[str] | str | None]],
    *,
    option: str = "--out",
    writes: Iterable[str] = (),
) -> None:
    """Refuse, before anything is written, an output that would replace one of the command's inputs.

    ``inputs`` are ``(what, path)`` pairs, e.g. ``("the input sequence", "in.h5")`` (a ``None`` path is
    skipped). ``out`` is refused when it is one of them (compared with symbolic links followed, and with
    :func:`os.path.samefile` where both exist: ``./io/../io/in.h5`` is ``io/in.h5``). For an output folder,
    ``writes`` are the glob patterns (relative to it, e.g. ``"summary.json"``, ``"render_*.png"``,
    ``"meshes/[0-9]*.obj"``) of the files the writer writes or replaces in it: an input that lies there is
    refused too. ``option`` names the output option in the message.

    Raises :class:`OutputPathError` naming the path and the input; nothing is touched.

    Parameters
    ----------
    out : str or os.PathLike
        The output file or folder.
    inputs : iterable of (str, path or None)
        ``(what, path)`` of each input; ``what`` is the phrase used in the message.
    option : str
        Keyword-only: the command-line option of the output, for the message.
    writes : iterable of str
        Keyword-only: glob patterns, relative to ``out``, of the files written there (empty: ``out`` is only
        compared with the inputs themselves).

    Raises
    ------
    OutputPathError
        ``out`` is one of the inputs, or an input matches one of ``writes`` inside ``out``.
    """
    patterns = list(writes)
    out_forms = {Path(os.path.abspath(out)), _real(out)}
    for what, given in inputs:
        if given is None:
            continue
        given = Path(given)
        if _same(out, given):
            same = "" if os.path.normpath(out) == os.path.normpath(given) else f" ({given})"
            raise OutputPathError(out, f"is {what}{same}: choose another {option} (nothing was written)")
        if not patterns:
            continue
        for input_form in {Path(os.path.abspath(given)), _real(given)}:
            for folder in out_forms:
                parts = _within(input_form, folder)
                if parts and any(_matches(parts, pattern) for pattern in patterns):
                    raise OutputPathError(
                        given,
                        f"is {what}, and writing {option} {out} would replace it: choose another {option} "
                        "(nothing was written)",
                    )


def refuse_links_out_of(
    folder: os.PathLike[str] | str, entries: Iterable[str], *, option: str = "--out"
) -> None:
    """Refuse the sub-entries of an output folder that a writer writes into or clears (``entries``, relative
    paths such as ``"meshes"``) when a symbolic link takes them outside the folder: the files there are not
    the writer's to replace or remove. A link that stays inside the folder is fine.

    Raises :class:`OutputPathError` naming the entry and where it leads; nothing is touched.

    Parameters
    ----------
    folder : str or os.PathLike
        The output folder.
    entries : iterable of str
        Paths relative to ``folder`` that the writer writes into or clears; entries that do not exist are
        checked by where they would resolve.
    option : str
        Keyword-only: the command-line option of the output, for the message.

    Raises
    ------
    OutputPathError
        An entry resolves (links followed) outside ``folder``.
    """
    folder = Path(folder)
    root = _real(folder)
    for name in entries:
        entry = folder / name
        lands = _real(entry)
        if _within(lands, root) is None:
            raise OutputPathError(
                entry,
                f"is a symbolic link to {lands}, outside {option} {folder}: vocalgrid writes and removes "
                f"files in it, so it is refused; remove the link or choose another {option} (nothing was "
                "written)",
            )


def _host_tag() -> str:
    return "".join(c for c in socket.gethostname() if c.isalnum())[:24] or "host"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # someone else's process (or an odd number): assume alive
    return True


def _newest_mtime(folder: Path) -> float:
    newest = folder.stat().st_mtime
    for entry in folder.iterdir():
        try:
            newest = max(newest, entry.stat().st_mtime)
        except OSError:
            pass
    return newest


def _is_stale(folder: Path, now: float) -> bool:
    """A staging folder is stale when its writer (same host) is no longer running, or it is a day old."""
    host, _, rest = folder.name[len(TEMP_PREFIX):].partition("-")
    pid_text = rest.partition("-")[0]
    if (
        host == _host_tag()
        and pid_text.isdigit()
        and not _pid_alive(int(pid_text))
        and int(pid_text) != os.getpid()
    ):
        return True
    try:
        return now - _newest_mtime(folder) > STALE_AFTER_S
    except OSError:
        return False


def remove_stale_temporaries(folder: os.PathLike[str] | str) -> list[Path]:
    """Remove the staging folders (``.vocalgrid-tmp-*``) that killed writers left in ``folder``; returns them.

    Folders of running writers are kept. Never raises: cleaning up is a courtesy, not part of a write.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder to clean (not searched recursively).

    Returns
    -------
    list of pathlib.Path
        The entries removed: staging folders whose writer on this host is no longer running or that are
        untouched for :data:`STALE_AFTER_S` (a day), and old-style ``.NAME.part`` temporaries older than
        :data:`LEGACY_STALE_AFTER_S` (an hour). Empty when ``folder`` cannot be listed.
    """
    removed: list[Path] = []
    now = time.time()
    try:
        entries = [p for p in Path(folder).iterdir() if p.name.startswith(".")]
    except OSError:
        return removed
    for entry in entries:
        try:
            if entry.name.startswith(TEMP_PREFIX) and entry.is_dir():
                if _is_stale(entry, now):
                    shutil.rmtree(entry, ignore_errors=True)
                    if not entry.exists():
                        removed.append(entry)
            elif (
                _LEGACY_TEMPORARY.fullmatch(entry.name)
                and entry.is_file()
                and now - entry.stat().st_mtime > LEGACY_STALE_AFTER_S
            ):
                entry.unlink()
                removed.append(entry)
        except OSError:
            continue
    return removed


#: Folders this process has already cleaned of stale staging folders: a folder is swept once per process,
#: not before every write (a video exported frame by frame writes thousands of files into one folder).
_SWEPT: set[Path] = set()


class StagedFile:
    """A temporary file for ``target``: ``folder/.vocalgrid-tmp-<host>-<pid>-<random>/<target name>``.

    The temporary keeps the target's own name (writers that pick the format from the suffix work), yet no
    glob of the folder (``*.h5``, ``*.png``) sees it, because it lies in a hidden sub-folder. :meth:`commit`
    renames it over the target (atomic: same folder, same file system) and removes the staging folder;
    :meth:`discard` removes everything. Stale staging folders of killed writers are removed by the first write
    into a folder in each process.
    """

    def __init__(self, target: os.PathLike[str] | str) -> None:
        self.target = check_output_file(target)
        parent = self.target.parent.resolve()
        if parent not in _SWEPT:
            remove_stale_temporaries(parent)
            _SWEPT.add(parent)
        try:
            self.folder = Path(
                tempfile.mkdtemp(dir=self.target.parent, prefix=f"{TEMP_PREFIX}{_host_tag()}-{os.getpid()}-")
            )
        except OSError as error:
            raise OutputPathError(
                self.target, f"cannot write in {self.target.parent} ({error.strerror})"
            ) from None
        self.path = self.folder / self.target.name

    def commit(self) -> Path:
        """Move the finished temporary over the target and remove the staging folder."""
        if not self.path.is_file():
            self.discard()
            raise OutputPathError(self.target, "the writer produced no file (nothing was written)")
        try:
            os.replace(self.path, self.target)
        except BaseException:
            self.discard()
            raise
        shutil.rmtree(self.folder, ignore_errors=True)
        return self.target

    def discard(self) -> None:
        """Remove the temporary and its staging folder; the target is untouched."""
        shutil.rmtree(self.folder, ignore_errors=True)


class StagedWriter:
    """How every chunk-by-chunk writer ends (:class:`~vocalgrid.datasets.SequenceWriter`,
    :class:`~vocalgrid.datasets.labels.LabelsWriter`): it builds its file in a :class:`StagedFile`
    (``self._staged``) through the open file ``self._file``, and no half-written file ever appears under the
    final name.

    - :meth:`abort` closes and drops the temporary (idempotent; a committed file stays).
    - :meth:`_commit` (the writer's ``close`` calls it once all is written) closes the file and renames it
      into place; a failure there aborts and raises.
    - ``close()`` after a commit returns the path again; after an abort it raises :class:`OutputPathError`
      (nothing was written: a path would say otherwise).
    - As a context manager: an exception in the block aborts (and goes on); a clean exit of a writer still
      open calls :meth:`_close_on_exit` (the writer's ``close()``, or an error where ``close`` needs fields
      only the caller has).
    """

    _staged: StagedFile
    _file: Any = None
    _state: str = "open"  # "open", "committed" or "aborted"

    @property
    def finished(self) -> bool:
        """Whether the writer was committed or aborted (it takes nothing more)."""
        return self._state != "open"

    def abort(self) -> None:
        """Drop the temporary file; nothing appears under the final name."""
        if self._state == "committed":
            return
        self._state = "aborted"
        file, self._file = self._file, None
        try:
            if file is not None:
                file.close()
        finally:
            self._staged.discard()

    def _commit(self) -> Path:
        """Close the file and move it into place; returns the final path."""
        try:
            file, self._file = self._file, None
            if file is not None:
                file.close()
            path = self._staged.commit()
        except BaseException:
            self.abort()
            raise
        self._state = "committed"
        return path

    def _finished_path(self) -> Path:
        """What ``close()`` of a finished writer returns: the path once committed; ``OutputPathError`` once
        aborted."""
        if self._state == "aborted":
            raise OutputPathError(self._staged.target, "the writer was aborted: nothing was written")
        return self.path  # type: ignore[attr-defined]

    def _close_on_exit(self) -> None:
        """A clean exit of the ``with`` block while the writer is open: ``close()`` without arguments."""
        self.close()  # type: ignore[attr-defined]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: Any, value: Any, traceback: Any) -> None:
        if kind is not None:
            self.abort()
        elif self._state == "open":
            self._close_on_exit()


class StagedFolder:
    """A staging folder ``folder/.vocalgrid-tmp-<host>-<pid>-<random>/`` for a writer of several files.

    The writer writes its files under :attr:`path` (sub-folders allowed); :meth:`commit` moves each of them
    over its namesake in ``folder`` (one atomic rename per file) and removes the staging folder, and
    :meth:`discard` removes everything. Until :meth:`commit`, the previous results in ``folder`` stay as they
    were, whatever interrupts the writer; a killed writer's staging folder is removed as a stale temporary.
    """

    def __init__(self, folder: os.PathLike[str] | str) -> None:
        self.target = check_output_folder(folder)
        remove_stale_temporaries(self.target)
        try:
            self.path = Path(
                tempfile.mkdtemp(dir=self.target, prefix=f"{TEMP_PREFIX}{_host_tag()}-{os.getpid()}-")
            )
        except OSError as error:
            raise OutputPathError(self.target, f"cannot write in it ({error.strerror})") from None

    def files(self) -> list[Path]:
        """The staged files, relative to the staging folder (sorted)."""
        return sorted(
            p.relative_to(self.path) for p in self.path.rglob("*") if p.is_file() and not p.is_symlink()
        )

    def check_targets(self) -> None:
        """Refuse, before anything is moved, a staged file whose name in ``folder`` is a folder, or whose
        sub-folder there is a file (:class:`OutputPathError`; ``folder`` is untouched)."""
        for relative in self.files():
            final = self.target / relative
            for depth in range(1, len(relative.parts)):  # the sub-folders below folder
                sub = self.target.joinpath(*relative.parts[:depth])
                if (sub.exists() or sub.is_symlink()) and not sub.is_dir():
                    raise OutputPathError(
                        sub,
                        "is a file, where a folder of results is to be written: remove it or choose another "
                        "--out (nothing was written)",
                    )
            if final.is_dir() and not final.is_symlink():
                raise OutputPathError(
                    final,
                    "is a folder, where a file is to be written: remove it or choose another --out (nothing "
                    "was written)",
                )

    def commit(self) -> list[Path]:
        """Move every staged file into ``folder`` (replacing its namesake) and remove the staging folder;
        returns the final paths. Every target is checked first (:meth:`check_targets`): a staged file whose
        name is already a folder there (or whose sub-folder is a file) is an :class:`OutputPathError`, and
        nothing is moved."""
        self.check_targets()
        moved = []
        for relative in self.files():
            final = self.target / relative
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.path / relative, final)
            moved.append(final)
        shutil.rmtree(self.path, ignore_errors=True)
        return moved

    def discard(self) -> None:
        """Remove the staging folder and what it holds; ``folder`` is untouched."""
        shutil.rmtree(self.path, ignore_errors=True)


@contextmanager
def _staged_path(path: os.PathLike[str] | str) -> Iterator[Path]:
    """The temporary path of a :class:`StagedFile` for ``path``: committed after the block, discarded if it
    raises."""
    staged = StagedFile(path)
    try:
        yield staged.path
    except BaseException:
        staged.discard()
        raise
    staged.commit()


@contextmanager
def atomic_write(path: os.PathLike[str] | str, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for ``path`` (see :class:`StagedFile`); on success rename it over ``path``, on
    error remove it.

    A reader never sees a half-written file under the final name, a failed write leaves any existing file
    untouched, and no temporary ever carries a data suffix in the target's folder. A path that cannot be
    written is refused up front with an :class:`OutputPathError`.

    Parameters
    ----------
    path : str or os.PathLike
        The target file.
    mode : str
        The ``open`` mode (``"w"``, ``"wb"``, ...); text modes write UTF-8.

    Yields
    ------
    file object
        The open temporary file; it is flushed and synced before the rename.

    Raises
    ------
    OutputPathError
        ``path`` cannot be written (see :func:`check_output_file`).
    """
    with (
        _staged_path(path) as temporary,
        open(temporary, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as handle,
    ):
        yield handle
        handle.flush()
        os.fsync(handle.fileno())


def atomic_path(path: os.PathLike[str] | str, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_path)`` for a temporary path with the target's name and suffix (see
    :class:`StagedFile`), then rename it into place; on error remove it.

    For writers that want a file name rather than a handle (h5py, cv2, trimesh).

    Parameters
    ----------
    path : str or os.PathLike
        The target file.
    write : callable
        ``write(tmp_path)`` writes the whole file at ``tmp_path`` (a ``Path`` with the target's name); what it
        raises is passed on after the temporary is removed.

    Raises
    ------
    OutputPathError
        ``path`` cannot be written (see :func:`check_output_file`).
    """
    with _staged_path(path) as temporary:
        write(temporary)


def describe_os_error(error: OSError) -> str:
    """One line for an ``OSError`` that names the path and says what to do.

    Parameters
    ----------
    error : OSError
        The error, ideally with its ``filename``.

    Returns
    -------
    str
        ``"PATH: reason"`` (just the reason when the error has no file name); the reason is a hint for the
        common kinds (permission, not a folder, is a folder, exists, not found, no space, read-only file
        system), else the error's own text.
    """
    where = error.filename if error.filename is not None else None
    reason = error.strerror or str(error)
    hints = {
        PermissionError: "permission denied: choose a path you can write to (or read)",
        NotADirectoryError: "a part of this path is a file, not a folder",
        IsADirectoryError: "is a folder, not a file: give a file name",
        FileExistsError: "already exists: choose another name or remove it",
        FileNotFoundError: "no such file or folder",
    }
    for kind, hint in hints.items():
        if isinstance(error, kind):
            reason = hint
            break
    if getattr(error, "errno", None) == errno.ENOSPC:
        reason = "no space left on the device: free some space or choose another folder"
    if getattr(error, "errno", None) == errno.EROFS:
        reason = _READ_ONLY
    return f"{where}: {reason}" if where else reason


def damaged_file_error(
    path: os.PathLike[str] | str, error: BaseException, field: str | None = None
) -> FileFormatError:
    """The :class:`FileFormatError` for a file whose bytes the HDF5 library cannot read (damaged metadata or
    data, e.g. "bad global heap collection signature"): names the file, what failed and what to do.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    error : BaseException
        What the HDF5 library raised; its text goes into the message.
    field : str, optional
        The dataset or attribute being read, where known.

    Returns
    -------
    FileFormatError
        The error to raise (it is returned, not raised).
    """
    detail = str(error).strip() or type(error).__name__
    return FileFormatError(
        path,
        field,
        f"cannot be read: the file is damaged or truncated ({detail}); re-create it or restore a copy",
    )


def unreadable_file_error(
    path: os.PathLike[str] | str, error: OSError, *, folder: str = "is a folder, not a file"
) -> FileFormatError:
    """The :class:`FileFormatError` for an ``OSError`` raised while opening or reading ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The file being read.
    error : OSError
        What opening or reading it raised.
    folder : str, optional
        The message for a folder where a file was expected (e.g. ``"is a folder, not an image file"``).

    Returns
    -------
    FileFormatError
        ``"no such file"``, ``folder``, or ``"cannot be read (<reason>)"`` (it is returned, not raised).
    """
    if isinstance(error, FileNotFoundError):
        return FileFormatError(path, None, "no such file")
    if isinstance(error, IsADirectoryError):
        return FileFormatError(path, None, folder)
    return FileFormatError(path, None, f"cannot be read ({error.strerror or error})")


def text_attr(value: Any) -> Any:
    """An HDF5 string attribute as ``str`` (h5py returns ``bytes`` for fixed-length strings); other values as
    they are.

    Parameters
    ----------
    value : any
        An attribute value as h5py returns it.

    Returns
    -------
    any
        ``str`` for UTF-8 ``bytes`` and numpy strings; bytes that are not UTF-8, and all other values,
        unchanged.
    """
    if isinstance(value, (bytes, np.bytes_)):
        try:
            return bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            return value
    if isinstance(value, np.str_):
        return str(value)
    return value


def number_attr(value: Any) -> float | None:
    """A scalar numeric HDF5 attribute as ``float``; ``None`` if it is not one number (a string, an
    array, ...).

    Parameters
    ----------
    value : any
        An attribute value as h5py returns it.

    Returns
    -------
    float or None
        The value of an integer or float scalar (or one-element array); ``None`` for a bool, a string, an
        array of another size, or ``None``.
    """
    if isinstance(value, (bool, np.bool_)):
        return None
    array = np.asarray(value) if value is not None else None
    if array is None or array.dtype.kind not in "iuf" or array.size != 1:
        return None
    return float(array.reshape(()))


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json_object(path: os.PathLike[str] | str) -> dict[str, Any]:
    """Read a JSON file whose top level is an object; every failure is a :class:`FileFormatError`.

    ``NaN`` and ``Infinity`` (which Python's json would accept) are rejected: calibration values must be
    finite.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file (UTF-8).

    Returns
    -------
    dict
        The top-level object.

    Raises
    ------
    FileFormatError
        The file is missing, a folder, unreadable, not UTF-8, not JSON, holds ``NaN``/``Infinity``, or its top
        level is not an object.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FileFormatError(path, None, "not JSON (not UTF-8 text)") from None
    except OSError as error:
        raise unreadable_file_error(path, error) from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as error:
        raise FileFormatError(
            path, None, f"not JSON ({error.msg} at line {error.lineno}, column {error.colno})"
        ) from None
    except (ValueError, RecursionError) as error:
        raise FileFormatError(path, None, f"not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise FileFormatError(
            path, None, f"expected a JSON object at the top level, got {type(data).__name__}"
        )
    return data


def jsonable(value: Any) -> Any:
    """``value`` in plain JSON types: numpy scalars and arrays become numbers and lists, paths strings, and
    NaN / infinity ``null`` (the one NaN rule of every JSON file we write, except the HLE layout's).

    Parameters
    ----------
    value : any
        Nested dicts, lists, tuples, numpy arrays and scalars, paths and plain values.

    Returns
    -------
    any
        A copy in JSON types: dict keys become ``str``, tuples and arrays lists, numpy bools and integers
        Python ones, non-finite floats ``None``; other values are returned unchanged (so ``json`` may still
        refuse them).
    """
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def dumps_json(data: Any, *, indent: int | None = 2) -> str:
    """Strict JSON text of ``data`` (see :func:`jsonable`; anything else that JSON cannot hold is an error).

    Parameters
    ----------
    data : any
        What to encode (converted with :func:`jsonable`).
    indent : int or None
        Keyword-only: indentation of ``json.dumps``; ``None``: one line.

    Returns
    -------
    str
        The JSON text, without a trailing newline.

    Raises
    ------
    TypeError
        ``data`` holds a value JSON cannot represent.
    """
    return json.dumps(jsonable(data), indent=indent, allow_nan=False)


def write_json(path: os.PathLike[str] | str, data: Any, *, indent: int | None = 2) -> Path:
    """Write ``data`` as strict JSON (NaN → ``null``, see :func:`jsonable`), atomically; returns the path.

    Parameters
    ----------
    path : str or os.PathLike
        The target file.
    data : any
        What to write (see :func:`dumps_json`).
    indent : int or None
        Keyword-only: indentation; ``None``: one line.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``; the file ends with a newline.
    """
    text = dumps_json(data, indent=indent)
    with atomic_write(path) as handle:
        handle.write(text)
        handle.write("\n")
    return Path(path)


def parse_format_version(path: Path, value: Any, *, supported_major: int) -> tuple[int, int, int]:
    """Parse a semver ``format_version`` and reject an unknown major version with a clear error.

    Parameters
    ----------
    path : pathlib.Path
        The file, for the error message.
    value : any
        The file's ``format_version`` value: ``"MAJOR[.MINOR[.PATCH]]"``, missing parts read as 0.
    supported_major : int
        Keyword-only: the major version this reader understands.

    Returns
    -------
    (int, int, int)
        ``(major, minor, patch)``.

    Raises
    ------
    FileFormatError
        ``value`` is not such a string, or its major version differs from ``supported_major``.
    """
    if not isinstance(value, str):
        raise FileFormatError(path, "format_version", f"must be a string like '1.0.0', got {value!r}")
    parts = value.split(".")
    if not (1 <= len(parts) <= 3) or not all(p.isdigit() for p in parts):
        raise FileFormatError(path, "format_version", f"must look like '1.0.0', got {value!r}")
    major, minor, patch = (int(p) for p in (parts + ["0", "0"])[:3])
    if major != supported_major:
        raise FileFormatError(
            path,
            "format_version",
            f"version {value} is not supported by this vocalgrid (reads major version {supported_major}); "
            "upgrade vocalgrid or convert the file",
        )
    return major, minor, patch


def resolve_name_or_path(
    value: os.PathLike[str] | str, names: Collection[str], *, prefix: str, label: str, unknown: str
) -> tuple[str, str | Path]:
    """What a "shipped name or a path" argument (a rig preset, a benchmark spec, a calibration preset) names,
    by the one rule all of them follow:

    - ``PREFIX:NAME`` (e.g. ``preset:hle``, ``spec:invivo-hle``) is always the shipped NAME (an unknown name
      is an error listing the shipped ones);
    - a path object, or text with a path separator or a suffix (``./hle``, ``rig.json``), is a path;
    - a bare shipped name is the shipped one, unless a file or folder of that name exists in the current
      folder: then it is ambiguous and refused, saying how to choose;
    - any other bare name is a path if it exists.

    Returns ``("name", NAME)``, ``("path", path)`` or ``("missing", path)`` (a bare name that is neither: the
    caller says what a path looks like). ``label`` names a shipped one in messages ("the rig preset", "a
    shipped spec"), ``unknown`` the kind in "unknown … 'x'" ("rig preset", "benchmark spec").

    Parameters
    ----------
    value : str or os.PathLike
        The argument as given.
    names : collection of str
        The shipped names.
    prefix : str
        Keyword-only: the prefix that forces a shipped name, with its colon (``"preset:"``, ``"spec:"``).
    label : str
        Keyword-only: how a shipped one is called in messages, with its article (``"the rig preset"``).
    unknown : str
        Keyword-only: the kind, for "unknown …" messages (``"rig preset"``).

    Returns
    -------
    (str, str or pathlib.Path)
        ``("name", NAME)``, ``("path", Path)`` or ``("missing", Path)``.

    Raises
    ------
    ValueError
        An unknown name after ``prefix``, or a bare shipped name that is also a file or folder here.
    """
    listing = ", ".join(sorted(names))
    if not isinstance(value, str):
        return "path", Path(value)
    if value.startswith(prefix):
        name = value[len(prefix):]
        if name not in names:
            raise ValueError(
                f"unknown {unknown} {name!r} in {value!r}; shipped {unknown.split()[-1]}s: {listing}"
            )
        return "name", name
    path = Path(value)
    separators = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    if any(sep in value for sep in separators) or path.suffix:
        return "path", path
    if value in names:
        if path.exists():
            kind = "folder" if path.is_dir() else "file"
            raise ValueError(
                f"{value!r} is both {label} and a {kind} here; write {prefix}{value} for the "
                f"{label.split(' ', 1)[1]} or ./{value} for the {kind}"
            )
        return "name", value
    return ("path" if path.exists() else "missing"), path
