"""The general rule of the command line: one line naming the problem, exit 2 for bad input and 1 for runtime
failures, no traceback unless --debug."""

from __future__ import annotations

import subprocess
import sys

import pytest
from robust_helpers import damage_global_heap, make_sequence, one_line_error
from vocalgrid.cli import rig as rig_cli
from vocalgrid.datasets import FileFormatError


def test_an_unforeseen_exception_is_one_line_exit_1_and_debug_shows_it(cli, monkeypatch):
    def broken(args):
        raise TypeError("unsupported operand")

    monkeypatch.setattr(rig_cli, "run_show", broken)
    status, _out, err = cli("rig", "show", "--rig", "hle")
    assert status == 1
    one_line_error(err, "internal error", "TypeError", "unsupported operand", "--debug")
    with pytest.raises(TypeError):
        cli("--debug", "rig", "show", "--rig", "hle")
    with pytest.raises(TypeError):  # also after the command
        cli("rig", "show", "--rig", "hle", "--debug")


def test_debug_re_raises_input_errors_too(tmp_path, cli):
    path = damage_global_heap(make_sequence(tmp_path / "clip.h5"))
    status, _, err = cli("dataset", "preview", path, "--out", tmp_path / "p.png")
    assert status == 2
    one_line_error(err, str(path))
    with pytest.raises(FileFormatError):
        cli("dataset", "preview", path, "--out", tmp_path / "p.png", "--debug")


def test_the_installed_command_prints_no_traceback(tmp_path):
    path = tmp_path / "clip.h5"
    make_sequence(path)
    damage_global_heap(path)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "vocalgrid.cli",
            "dataset",
            "preview",
            str(path),
            "--out",
            str(tmp_path / "p.png"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 2
    one_line_error(result.stderr, str(path), "damaged")


def test_main_help_lists_debug(cli, capsys):
    with pytest.raises(SystemExit):
        cli("--help")
    assert "--debug" in capsys.readouterr().out
