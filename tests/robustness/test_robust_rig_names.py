"""The rule that tells a rig preset from a file: ``preset:NAME`` is the preset, a value with a separator or a
suffix is a path, a bare preset name is the preset unless a file or folder of that name is here
(ambiguous)."""

from __future__ import annotations

import pytest
from robust_helpers import one_line_error, write_rig
from vocalgrid.datasets import FileFormatError, load_rig
from vocalgrid.datasets.rig_files import resolve_rig_argument
from vocalgrid.toolkit.geometry import hle_rig


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_rule(here):
    assert resolve_rig_argument("hle") == ("preset", "hle")
    assert resolve_rig_argument("preset:hle") == ("preset", "hle")
    assert resolve_rig_argument("./hle")[0] == "file"
    assert resolve_rig_argument("rig.json")[0] == "file"
    assert resolve_rig_argument("rigs/hle")[0] == "file"
    assert resolve_rig_argument(here / "hle")[0] == "file"  # a path object is always a path
    with pytest.raises(ValueError, match="unknown rig preset 'nope'"):
        resolve_rig_argument("preset:nope")
    with pytest.raises(ValueError, match="neither a file nor a rig preset"):
        resolve_rig_argument("nope")


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_a_bare_preset_name_that_is_also_here_is_ambiguous(here, cli, kind):
    (here / "hle").mkdir() if kind == "folder" else (here / "hle").write_text("{}")
    with pytest.raises(ValueError, match=rf"both the rig preset and a {kind}.*preset:hle.*\./hle"):
        load_rig("hle")
    status, out, err = cli("rig", "show", "--rig", "hle")
    assert status == 2 and out == ""
    one_line_error(err, "preset:hle", "./hle", kind)
    status, out, err = cli("rig", "show", "--rig", "preset:hle")
    assert status == 0 and out.startswith("rig from preset 'hle'")
    status, out, err = cli("rig", "show", "--rig", "./hle")
    assert status == 2
    one_line_error(err, "hle")
    assert "preset" not in err  # read as the path it is, never as the preset


def test_export_hle_out_hle_then_rig_hle(here, cli):
    """The reported case: after `export hle --out hle`, `--rig hle` must not silently read the folder."""
    (here / "hle").mkdir()
    status, _, err = cli("rig", "project", "--rig", "hle", "--depth-mm", "60")
    assert status == 2
    one_line_error(err, "preset:hle")


def test_a_file_path_is_read_and_described_as_that_file(here, cli):
    path = write_rig(here / "my.rig.json")
    status, out, _err = cli("rig", "show", "--rig", "my.rig.json")
    assert status == 0 and out.startswith("rig from my.rig.json")
    assert load_rig("./my.rig.json").grid_shape == hle_rig().grid_shape
    (here / "myrig").write_text(path.read_text())  # a bare name that is no preset: a file without a suffix
    assert load_rig("myrig").grid_shape == hle_rig().grid_shape
    (here / "folder.json").mkdir()
    with pytest.raises(FileFormatError, match="is a folder"):
        load_rig("folder.json")


def test_a_preset_with_an_image_size_is_refused(here):
    with pytest.raises(ValueError, match="a preset has its own"):
        load_rig("hle", image_size_px=(100, 100))


def test_rig_help_states_the_rule(cli, capsys):
    with pytest.raises(SystemExit):
        cli("rig", "show", "--help")
    text = " ".join(capsys.readouterr().out.split())
    assert "preset:NAME is always the preset" in text and "./hle" in text
