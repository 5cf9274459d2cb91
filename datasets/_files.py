"""File plumbing shared by every format: the error type, atomic writes, JSON reading, provenance."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shlex
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["FileFormatError", "atomic_write", "read_json_object", "provenance", "vocalgrid_version", "parse_format_version"]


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
    """The installed vocalgrid version (``"unknown"`` when running from an uninstalled tree)."""
    try:
        return metadata.version("vocalgrid")
    except metadata.PackageNotFoundError:
        return "unknown"


def provenance(*, seed: int | None = None, spec: Any = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """What made a file: vocalgrid version, command line, UTC time, and optionally the seed and resolved spec."""
    record: dict[str, Any] = {
        "vocalgrid_version": vocalgrid_version(),
        "command_line": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else "",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if seed is not None:
        record["seed"] = int(seed)
    if spec is not None:
        record["spec"] = spec
    if extra:
        record.update(extra)
    return record


def _default_file_mode() -> int:
    """The mode a plain ``open(..., "w")`` would give a new file (0o666 minus the umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextmanager
def atomic_write(path: os.PathLike[str] | str, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success rename it over ``path``, on error remove it.

    A reader never sees a half-written file under the final name, and a failed write leaves any existing
    file untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle = tempfile.NamedTemporaryFile(
        mode=mode, dir=target.parent, prefix=f".{target.name}.", suffix=".part", delete=False,
        **({"encoding": "utf-8"} if "b" not in mode else {}),
    )
    try:
        with handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(handle.name, _default_file_mode())  # temporary files are private (0600); the result is not
        os.replace(handle.name, target)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise


def atomic_path(path: os.PathLike[str] | str, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_path)`` for a temporary path beside ``path``, then rename it into place.

    For writers that want a file name rather than a handle (h5py, cv2).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part" + target.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, _default_file_mode())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json_object(path: os.PathLike[str] | str) -> dict[str, Any]:
    """Read a JSON file whose top level is an object; every failure is a :class:`FileFormatError`.

    ``NaN`` and ``Infinity`` (which Python's json would accept) are rejected: calibration values must be finite.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(path, None, "no such file") from None
    except IsADirectoryError:
        raise FileFormatError(path, None, "is a folder, not a file") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, None, "not JSON (not UTF-8 text)") from None
    except OSError as error:
        raise FileFormatError(path, None, f"cannot be read ({error.strerror})") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as error:
        raise FileFormatError(path, None, f"not JSON ({error.msg} at line {error.lineno}, column {error.colno})") from None
    except (ValueError, RecursionError) as error:
        raise FileFormatError(path, None, f"not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise FileFormatError(path, None, f"expected a JSON object at the top level, got {type(data).__name__}")
    return data


def jsonable(value: Any) -> Any:
    """``value`` in plain JSON types: numpy scalars and arrays become numbers and lists, paths strings, and
    NaN / infinity ``null`` (the one NaN rule of every JSON file we write, except the HLE layout's)."""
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
    """Strict JSON text of ``data`` (see :func:`jsonable`; anything else that JSON cannot hold is an error)."""
    return json.dumps(jsonable(data), indent=indent, allow_nan=False)


def write_json(path: os.PathLike[str] | str, data: Any, *, indent: int | None = 2) -> Path:
    """Write ``data`` as strict JSON (NaN → ``null``, see :func:`jsonable`), atomically; returns the path."""
    text = dumps_json(data, indent=indent)
    with atomic_write(path) as handle:
        handle.write(text)
        handle.write("\n")
    return Path(path)


def parse_format_version(path: Path, value: Any, *, supported_major: int) -> tuple[int, int, int]:
    """Parse a semver ``format_version`` and reject an unknown major version with a clear error."""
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
