"""Fixtures of the robustness tests (the shared helpers are in robust_helpers.py)."""

from __future__ import annotations

import pytest
from vocalgrid.cli.main import main


@pytest.fixture
def cli(capsys):
    """``cli(*args)`` → (exit status, stdout, stderr) of ``vocalgrid ARGS`` run in this process."""

    def run(*args: object) -> tuple[int, str, str]:
        status = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return status, out, err

    return run
