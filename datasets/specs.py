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

    [randomize]                      # optional domain randomisation: `sequences` draws per combination
    sequences = 12
    "camera.distance_mm" = [45.0, 65.0]           # [low, high]: uniform (integers: inclusive integer draw)
    "appearance.preset" = { choice = ["a", "b"] } # one of the values, equally likely

Randomised values are drawn per sequence from its own ``SeedSequence([seed, index, …])`` stream, so each
sequence of a spec is reproducible on its own.

Unknown keys, wrong types and bad values are :class:`FileFormatError` naming the file and the key.
Shipped specs live in ``vocalgrid/datasets/benchmarks/*.toml``; :func:`find_spec` resolves a name or a path
(``spec:NAME`` is always the shipped spec; a value with a separator or a suffix is always a path).
"""

from __future__ import annotations

import copy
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

from .files import FileFormatError, parse_format_version, resolve_name_or_path, unreadable_file_error

__all__ = [
    "SPEC_FORMAT",
    "SPEC_FORMAT_VERSION",
    "SpecFile",
    "SPEC_PREFIX",
    "find_spec",
    "list_specs",
    "read_spec_file",
    "build_dataclass",
    "expand_sweep",
    "draw_randomized",
    "set_section_value",
]

SPEC_FORMAT = "vocalgrid.benchmark"
SPEC_FORMAT_VERSION = "1.1.0"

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
    randomize: dict[str, Any] = dataclasses.field(default_factory=dict)
    randomize_count: int = 1


def list_specs() -> list[str]:
    """Names of the shipped benchmark specs.

    Returns
    -------
    list of str
        The stems of ``vocalgrid/datasets/benchmarks/*.toml``, sorted (``"invivo-hle"``, ...).
    """
    folder = resources.files("vocalgrid.datasets") / "benchmarks"
    return sorted(entry.name[: -len(".toml")] for entry in folder.iterdir() if entry.name.endswith(".toml"))


#: Prefix that always names a shipped spec, whatever lies in the current folder (``spec:invivo-hle``).
SPEC_PREFIX = "spec:"


def _spec_path(path: Path) -> Path:
    if path.is_dir():
        raise FileFormatError(path, None, "is a folder, not a spec file (give a .toml file)")
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    return path


def find_spec(name_or_path: str | os.PathLike[str]) -> Path:
    """The file of a shipped spec or of a spec path, by one explicit rule.

    - ``spec:NAME`` is always the shipped spec NAME (an unknown name is an error listing the shipped ones);
    - a path object, or text with a path separator or a suffix (``./invivo-hle``, ``specs/a``, ``a.toml``),
      is a path;
    - a bare shipped name (``invivo-hle``) is the shipped spec, unless a file or folder of that name exists
      in the current folder: then it is ambiguous and refused, saying how to choose;
    - any other bare name is a path if it exists, else an unknown spec.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        ``spec:NAME``, a bare shipped name, or the path of a ``.toml`` spec file.

    Returns
    -------
    pathlib.Path
        The spec file (a shipped one lies inside the installed package).

    Raises
    ------
    ValueError
        For an unknown spec name or an ambiguous bare name.
    FileFormatError
        For a path that does not exist or is a folder.
    """
    shipped = list_specs()
    kind, what = resolve_name_or_path(
        name_or_path, shipped, prefix=SPEC_PREFIX, label="a shipped spec", unknown="benchmark spec"
    )
    if kind == "name":
        return _shipped_spec(what)
    if kind == "path":
        return _spec_path(what)
    raise ValueError(
        f"unknown benchmark spec {str(name_or_path)!r}; shipped specs: {', '.join(shipped)} (a spec file is "
        f"named by a path such as ./{name_or_path} or {name_or_path}.toml)"
    )


def _shipped_spec(name: str) -> Path:
    return Path(str(resources.files("vocalgrid.datasets") / "benchmarks" / f"{name}.toml"))


def file_name_problem(name: str) -> str | None:
    """Why ``name`` cannot start the name of a file written into an output folder (None: it can): a path
    separator or a leading dot would put the file elsewhere (``../x``, ``/tmp/x``) or hide it."""
    separators = {"/", "\\", os.sep} | ({os.altsep} if os.altsep else set())
    if any(sep in name for sep in separators):
        return "it holds a path separator"
    if name.startswith("."):
        return "it starts with '.'"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "it holds a control character"
    return None


def read_spec_file(path: os.PathLike[str] | str) -> SpecFile:
    """Parse and check a spec file's header; the sections stay plain tables until :func:`build_dataclass`.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.toml`` spec file (UTF-8).

    Returns
    -------
    SpecFile
        The header (``name``, ``description``, ``seed`` ≥ 0, default 0), the section tables as parsed, the
        ``[sweep]`` table and the ``[randomize]`` rules (without their ``sequences`` count, which is
        ``randomize_count``, default 1).

    Raises
    ------
    FileFormatError
        The file is missing, a folder, not UTF-8 TOML, has another ``format`` or an unsupported major
        ``format_version``, or a header, sweep or randomize entry of the wrong type; the error names the key.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise FileFormatError(path, None, f"not TOML ({error})") from None
    except OSError as error:
        raise unreadable_file_error(
            path, error, folder="is a folder, not a spec file (give a .toml file)"
        ) from None
    fmt = data.pop("format", None)
    if fmt != SPEC_FORMAT:
        raise FileFormatError(path, "format", f"expected {SPEC_FORMAT!r}, got {fmt!r}")
    parse_format_version(path, data.pop("format_version", None), supported_major=1)
    name = data.pop("name", None)
    if not isinstance(name, str) or not name:
        raise FileFormatError(path, "name", f"must be a non-empty string, got {name!r}")
    problem = file_name_problem(name)
    if problem:
        raise FileFormatError(
            path,
            "name",
            f"names the sequence files (NAME-000.h5, ...), so it must be a plain file name: {problem}, got "
            f"{name!r}",
        )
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
    randomize = data.pop("randomize", {})
    if not isinstance(randomize, dict):
        raise FileFormatError(
            path, "randomize", "must be a table of 'section.key' = [low, high] or {choice = [...]}"
        )
    randomize = dict(randomize)
    count = randomize.pop("sequences", 1)
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise FileFormatError(path, "randomize.sequences", f"must be a positive integer, got {count!r}")
    for key, rule in randomize.items():
        where = f"randomize.{key}"
        if key.count(".") < 1:
            raise FileFormatError(path, where, "must name 'section.key'")
        if isinstance(rule, dict):
            if set(rule) != {"choice"} or not isinstance(rule["choice"], list) or not rule["choice"]:
                raise FileFormatError(path, where, "a table must be {choice = [values...]}")
        elif not (
            isinstance(rule, list)
            and len(rule) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rule)
        ):
            raise FileFormatError(
                path, where, f"must be [low, high] (numbers) or {{choice = [...]}}, got {rule!r}"
            )
        elif not rule[0] <= rule[1]:
            raise FileFormatError(path, where, f"low must not exceed high, got {rule!r}")
    sections: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        if not isinstance(value, dict):
            raise FileFormatError(path, key, f"unknown top-level key (sections are tables); got {value!r}")
        sections[key] = value
    return SpecFile(path=path, name=name, description=description, seed=seed, sections=sections, sweep=sweep,
                    randomize=randomize, randomize_count=count)  # fmt: skip


def set_section_value(sections: dict[str, Any], key: str, value: Any, *, path: Path, where: str) -> None:
    """Set ``"section.sub.key"`` in a nested table (in place), creating sub-tables as needed.

    Parameters
    ----------
    sections : dict
        Nested tables, changed in place.
    key : str
        Dotted key, ``"section.key"`` or deeper (``"section.sub.key"``).
    value : any
        The value to set.
    path : pathlib.Path
        Keyword-only: the spec file, for the error message.
    where : str
        Keyword-only: the spec key being applied (``"sweep.camera.distance_mm"``), for the error message.

    Raises
    ------
    FileFormatError
        A part of ``key`` before the last names a value that is not a table.
    """
    *section_path, leaf = key.split(".")
    table = sections
    for part in section_path:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise FileFormatError(path, where, f"'{part}' is not a section")
    table[leaf] = value


def draw_randomized(spec: SpecFile, seed_words: list[int]) -> dict[str, Any]:
    """One draw of every ``[randomize]`` rule, from ``np.random.SeedSequence(seed_words)`` (in file order).

    Parameters
    ----------
    spec : SpecFile
        The spec whose ``randomize`` rules are drawn.
    seed_words : list of int
        Entropy of the ``SeedSequence`` (the callers give ``[seed, index, ...]``, one stream per sequence).

    Returns
    -------
    dict
        ``{"section.key": value}`` per rule: one of the ``choice`` values (equally likely), an int drawn
        uniformly from ``[low, high]`` inclusive when both bounds are ints, else a float drawn uniformly from
        ``[low, high)``.
    """
    import numpy as np

    rng = np.random.default_rng(np.random.SeedSequence(seed_words))
    values: dict[str, Any] = {}
    for key, rule in spec.randomize.items():
        if isinstance(rule, dict):
            values[key] = rule["choice"][int(rng.integers(0, len(rule["choice"])))]
        elif all(isinstance(v, int) for v in rule):
            values[key] = int(rng.integers(rule[0], rule[1] + 1))
        else:
            values[key] = float(rng.uniform(float(rule[0]), float(rule[1])))
    return values


def expand_sweep(spec: SpecFile) -> list[tuple[dict[str, Any], dict[str, dict[str, Any]]]]:
    """One ``(swept values, sections)`` pair per combination of the sweep (one pair when there is none).

    Parameters
    ----------
    spec : SpecFile
        The spec whose ``sweep`` is expanded.

    Returns
    -------
    list of (dict, dict)
        Per combination, in row-major order of the sweep keys (the last key varies fastest): the swept values
        ``{"section.key": value}`` and a deep copy of ``spec.sections`` with them set (``spec`` itself is
        left as it was, nested tables included).
    """
    keys = list(spec.sweep)
    combinations = itertools.product(*(spec.sweep[k] for k in keys)) if keys else [()]
    expanded = []
    for values in combinations:
        sections = copy.deepcopy(spec.sections)
        swept = dict(zip(keys, values))
        for key, value in swept.items():
            set_section_value(sections, key, value, path=spec.path, where=f"sweep.{key}")
        expanded.append((swept, sections))
    return expanded


def build_dataclass(cls: type[T], table: Any, *, path: Path, where: str, base: T | None = None) -> T:
    """Build the frozen dataclass ``cls`` from a TOML table, strictly.

    Every key must be a field (or ``<stem>_deg`` for a field ``<stem>_rad``, converted to radians); values are
    checked against the field's type (float, int, bool, str, Literal, tuple, nested dataclass, ``X | None``);
    missing keys take the field's default, or the value in ``base`` when one is given (a preset). The
    dataclass's own ``__post_init__`` validation then runs, and any ``ValueError`` it raises becomes a
    :class:`FileFormatError` naming the section.

    Parameters
    ----------
    cls : type
        The frozen dataclass to build.
    table : dict
        The TOML table (a section).
    path : pathlib.Path
        Keyword-only: the spec file, for the error messages.
    where : str
        Keyword-only: the table's dotted name in the file (``"camera"``), for the error messages.
    base : instance of cls, optional
        Keyword-only: the values that keys missing from ``table`` keep (``dataclasses.replace``); default: the
        fields' defaults.

    Returns
    -------
    instance of cls
        The validated dataclass.

    Raises
    ------
    FileFormatError
        ``table`` is not a table, a key is unknown or given twice (as ``_rad`` and ``_deg``), a value has the
        wrong type, or the dataclass refuses a value.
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
        return tuple(
            _coerce(a, v, path=path, where=f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))
        )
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
    raise TypeError(
        f"{where}: fields of type {kind!r} cannot be read from a spec"
    )  # a schema bug, not user input
