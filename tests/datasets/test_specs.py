"""The strict spec reader: TOML into frozen dataclasses, degrees at the edge, sweeps, clear errors."""

import math
from dataclasses import dataclass, field
from typing import Literal

import pytest

from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.specs import build_dataclass, expand_sweep, find_spec, list_specs, read_spec_file


@dataclass(frozen=True)
class Inner:
    f0_hz: float = 150.0
    phase_lag_rad: float = 0.0

    def __post_init__(self):
        if self.f0_hz <= 0:
            raise ValueError(f"Inner.f0_hz must be positive, got {self.f0_hz}")


@dataclass(frozen=True)
class Outer:
    frames: int = 10
    grid: tuple[int, int] = (18, 18)
    preset: Literal["tissue", "silicone"] = "tissue"
    noise: bool = True
    inner: Inner = field(default_factory=Inner)
    weights: tuple[float, ...] = ()
    label: str | None = None


HEADER = 'format = "vocalgrid.benchmark"\nformat_version = "1.0.0"\nname = "tiny"\nseed = 7\n'


def write(tmp_path, text):
    path = tmp_path / "spec.toml"
    path.write_text(HEADER + text)
    return path


def test_sections_become_typed_dataclasses(tmp_path):
    path = write(
        tmp_path,
        '[video]\nframes = 3\ngrid = [31, 31]\npreset = "silicone"\nweights = [1, 2.5]\n[video.inner]\nf0_hz '
        '= 200\nphase_lag_deg = 90\n',
    )
    spec = read_spec_file(path)
    assert spec.name == "tiny" and spec.seed == 7
    video = build_dataclass(Outer, spec.sections["video"], path=path, where="video")
    assert video == Outer(
        frames=3, grid=(31, 31), preset="silicone", weights=(1.0, 2.5), inner=Inner(200.0, math.pi / 2)
    )
    assert isinstance(video.inner.f0_hz, float)


@pytest.mark.parametrize(
    "text, field, message",
    [
        ("[video]\nframez = 3\n", "video.framez", "unknown key"),
        ("[video]\nframes = 3.5\n", "video.frames", "integer"),
        ("[video]\nframes = true\n", "video.frames", "integer"),
        ("[video]\ngrid = [18]\n", "video.grid", "2 values"),
        ('[video]\npreset = "glass"\n', "video.preset", "one of"),
        ('[video]\nnoise = "yes"\n', "video.noise", "true or false"),
        ("[video.inner]\nf0_hz = -1\n", "video.inner", "positive"),
        ("[video.inner]\nphase_lag_deg = 1\nphase_lag_rad = 1\n", "video.inner.phase_lag_rad", "twice"),
        ("[video.inner]\nf0_hz = nan\n", "video.inner.f0_hz", "finite"),
    ],
)
def test_bad_values_name_the_key(tmp_path, text, field, message):
    path = write(tmp_path, text)
    spec = read_spec_file(path)
    with pytest.raises(FileFormatError, match=message) as info:
        build_dataclass(Outer, spec.sections["video"], path=path, where="video")
    assert info.value.field == field and info.value.path == path


@pytest.mark.parametrize(
    "text, field",
    [
        ('format = "vocalgrid.benchmark"\nformat_version = "2.0.0"\nname = "x"\n', "format_version"),
        ('format = "other"\nformat_version = "1.0.0"\nname = "x"\n', "format"),
        ('format = "vocalgrid.benchmark"\nformat_version = "1.0.0"\n', "name"),
        (HEADER + "stray = 3\n", "stray"),
        (HEADER + '[sweep]\n"video.frames" = []\n', "sweep.video.frames"),
    ],
)
def test_bad_headers(tmp_path, text, field):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    with pytest.raises(FileFormatError) as info:
        read_spec_file(path)
    assert info.value.field == field


def test_not_toml(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text("this is = = not toml")
    with pytest.raises(FileFormatError, match="not TOML"):
        read_spec_file(path)


def test_sweep_expands_row_major(tmp_path):
    path = write(
        tmp_path,
        '[video]\nframes = 3\n[sweep]\n"video.inner.f0_hz" = [100, 200]\n"video.frames" = [1, 2, 3]\n',
    )
    expanded = expand_sweep(read_spec_file(path))
    assert [swept for swept, _ in expanded] == [
        {"video.inner.f0_hz": f, "video.frames": n} for f in (100, 200) for n in (1, 2, 3)
    ]
    built = [build_dataclass(Outer, sections["video"], path=path, where="video") for _, sections in expanded]
    assert built[4] == Outer(frames=2, inner=Inner(f0_hz=200.0))


def test_sweep_of_a_nested_table_gives_each_combination_its_own_value(tmp_path):
    path = write(
        tmp_path,
        '[video]\nframes = 3\n[video.inner]\nf0_hz = 50\n[sweep]\n"video.inner.f0_hz" = [100, 200]\n',
    )
    spec = read_spec_file(path)
    expanded = expand_sweep(spec)
    built = [build_dataclass(Outer, sections["video"], path=path, where="video") for _, sections in expanded]
    assert [b.inner.f0_hz for b in built] == [100.0, 200.0]
    assert spec.sections["video"]["inner"]["f0_hz"] == 50


def test_shipped_specs_are_found_by_name():
    names = list_specs()
    for name in names:
        assert find_spec(name).is_file()
        read_spec_file(find_spec(name))
    with pytest.raises(ValueError, match="unknown benchmark spec"):
        find_spec("no-such-spec")
