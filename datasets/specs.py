"""Benchmark specs: versioned TOML files read strictly into frozen dataclasses.

A spec file has a header and sections; each section fills one frozen dataclass (the schema is the dataclass,
so the documentation of every key is the dataclass's docstring and there is nothing to drift)::

    format = "vocalgrid.benchmark"
    format_version = "1.0.0"
    name = "invivo-hle"
    description = "..."
    seed = 20221

    [camera]
    distance_mm = 65.0
    viewing_angle_deg = 0.0          # a *_deg key fills the field *_rad (degrees only at this user edge)

    [sweep]                          # optional: one sequence per combination, in row-major order
    "camera.viewing_angle_deg" = [-15, -10, -5, 0, 5, 10, 15]
    "camera.distance_mm" = [50, 65, 80]

Unknown keys, wrong types and bad values are :class:`FileFormatError` naming the file and the key.
Shipped specs live in ``vocalgrid/datasets/benchmarks/*.toml``; :func:`find_spec` resolves a name or a path.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from ._files import FileFormatError, parse_format_version

__all__ = [
    "SPEC_FORMAT",
    "SPEC_FORMAT_VERSION",
    "SpecFile",
    "find_spec",
    "list_specs",
    "read_spec_file",
    "build_dataclass",
    "expand_sweep",
]

SPEC_FORMAT = "vocalgrid.benchmark"
SPEC_FORMAT_VERSION = "1.0.0"

T = TypeVar("T")


@dataclass(frozen=True)
class SpecFile:
    """A parsed spec file: header fields, the section tables (not yet typed) and the sweep."""

    path: Path
    name: str
    description: str
    seed: int
    sections: dict[str, dict[str, Any]]
    sweep: dict[str, list[Any]]


def list_specs() -> list[str]:
    """Names of the shipped benchmark specs."""
    folder = resources.files("vocalgrid.datasets") / "benchmarks"
    return sorted(entry.name[: -len(".toml")] for entry in folder.iterdir() if entry.name.endswith(".toml"))


def find_spec(name_or_path: str | os.PathLike[str]) -> Path:
    """The file of a shipped spec name (``"invivo-hle"``) or an existing path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise FileFormatError(path, None, "no such file")
        return path
    shipped = resources.files("vocalgrid.datasets") / "benchmarks" / f"{name_or_path}.toml"
    if not shipped.is_file():
        raise ValueError(f"unknown benchmark spec {str(name_or_path)!r}; shipped specs: {', '.join(list_specs())}")
    return Path(str(shipped))


def read_spec_file(path: os.PathLike[str] | str) -> SpecFile:
    """Parse and check a spec file's header; the sections stay plain tables until :func:`build_dataclass`."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(path, None, "no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise FileFormatError(path, None, f"not TOML ({error})") from None
    fmt = data.pop("format", None)
    if fmt != SPEC_FORMAT:
        raise FileFormatError(path, "format", f"expected {SPEC_FORMAT!r}, got {fmt!r}")
    parse_format_version(path, data.pop("format_version", None), supported_major=1)
    name = data.pop("name", None)
    if not isinstance(name, str) or not name:
        raise FileFormatError(path, "name", f"must be a non-empty string, got {name!r}")
    description = data.pop("description", "")
    if not isinstance(description, str):
        raise FileFormatError(path, "description", "must be a string")
    seed = data.pop("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FileFormatError(path, "seed", f"must be a non-negative integer, got {seed!r}")
    sweep = data.pop("sweep", {})
    if not isinstance(sweep, dict):
        raise FileFormatError(path, "sweep", "must be a table of 'section.key' = [values]")
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise FileFormatError(path, f"sweep.{key}", "must be a non-empty list of values")
        if key.count(".") < 1:
            raise FileFormatError(path, f"sweep.{key}", "must name 'section.key'")
    sections: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        if not isinstance(value, dict):
            raise FileFormatError(path, key, f"unknown top-level key (sections are tables); got {value!r}")
        sections[key] = value
    return SpecFile(path=path, name=name, description=description, seed=seed, sections=sections, sweep=sweep)


def expand_sweep(spec: SpecFile) -> list[tuple[dict[str, Any], dict[str, dict[str, Any]]]]:
    """One ``(swept values, sections)`` pair per combination of the sweep (one pair when there is none)."""
    keys = list(spec.sweep)
    combinations = itertools.product(*(spec.sweep[k] for k in keys)) if keys else [()]
    expanded = []
    for values in combinations:
        sections = {name: dict(table) for name, table in spec.sections.items()}
        swept = dict(zip(keys, values))
        for key, value in swept.items():
            *section_path, leaf = key.split(".")
            table = sections
            for part in section_path:
                table = table.setdefault(part, {})
                if not isinstance(table, dict):
                    raise FileFormatError(spec.path, f"sweep.{key}", f"'{part}' is not a section")
            table[leaf] = value
        expanded.append((swept, sections))
    return expanded


def build_dataclass(cls: type[T], table: Any, *, path: Path, where: str, base: T | None = None) -> T:
    """Build the frozen dataclass ``cls`` from a TOML table, strictly.

    Every key must be a field (or ``<stem>_deg`` for a field ``<stem>_rad``, converted to radians); values are
    checked against the field's type (float, int, bool, str, Literal, tuple, nested dataclass, ``X | None``);
    missing keys take the field's default, or the value in ``base`` when one is given (a preset). The
    dataclass's own ``__post_init__`` validation then runs, and any ``ValueError`` it raises becomes a
    :class:`FileFormatError` naming the section.
    """
    if not isinstance(table, dict):
        raise FileFormatError(path, where, f"must be a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    values: dict[str, Any] = {}
    for key, raw in table.items():
        name, value = key, raw
        if key not in fields and key.endswith("_deg") and f"{key[:-4]}_rad" in fields:
            name = f"{key[:-4]}_rad"
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                raise FileFormatError(path, f"{where}.{key}", f"must be a number (degrees), got {raw!r}")
            value = math.radians(raw)
        if name not in fields:
            known = sorted(fields) + [f"{n[:-4]}_deg" for n in fields if n.endswith("_rad")]
            raise FileFormatError(path, f"{where}.{key}", f"unknown key; known keys: {', '.join(known)}")
        if name in values:
            raise FileFormatError(path, f"{where}.{key}", f"given twice (as {name} and in degrees)")
        values[name] = _coerce(hints[name], value, path=path, where=f"{where}.{key}")
    try:
        return dataclasses.replace(base, **values) if base is not None else cls(**values)
    except (ValueError, TypeError) as error:
        raise FileFormatError(path, where, str(error)) from None


def _coerce(kind: Any, value: Any, *, path: Path, where: str) -> Any:
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _coerce(option, value, path=path, where=where)
            except FileFormatError as error:
                errors.append(error.reason)
        raise FileFormatError(path, where, "; ".join(errors))
    if origin is typing.Literal:
        if value not in args:
            raise FileFormatError(path, where, f"must be one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(kind):
        return build_dataclass(kind, value, path=path, where=where)
    if origin is tuple:
        if not isinstance(value, list):
            raise FileFormatError(path, where, f"must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, path=path, where=f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise FileFormatError(path, where, f"must be a list of {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, path=path, where=f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if kind is bool:
        if not isinstance(value, bool):
            raise FileFormatError(path, where, f"must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FileFormatError(path, where, f"must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FileFormatError(path, where, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise FileFormatError(path, where, f"must be finite, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise FileFormatError(path, where, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"{where}: fields of type {kind!r} cannot be read from a spec")  # a schema bug, not user input
