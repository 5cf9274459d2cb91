"""Every public function of ``vocalgrid`` (the functions in ``vocalgrid.__all__``) has a numpydoc docstring
with ``Parameters``, ``Returns`` (unless it returns None) and ``Examples``, and its examples run as doctests.

The examples are run with ``vg`` (``vocalgrid``) and ``np`` (``numpy``) defined, in a fresh empty folder
(they may write files there). Examples marked ``# doctest: +SKIP`` are shown but not run; every function
keeps at least one that runs.
"""

import doctest
import inspect
import re

import numpy as np
import pytest

import vocalgrid as vg

#: The functions whose only runnable examples render with Mitsuba several times (a few seconds each).
SLOW = {"calibrate_lpu", "calibrate_rig"}

FUNCTIONS = [name for name in vg.__all__ if inspect.isfunction(getattr(vg, name))]


def sections(doc: str) -> set[str]:
    """The numpydoc section titles of ``doc`` (a title line underlined with dashes)."""
    lines = inspect.cleandoc(doc).splitlines()
    return {lines[i].strip() for i in range(len(lines) - 1)
            if lines[i].strip() and re.fullmatch(r"-{3,}", lines[i + 1].strip())}


def returns_none(function) -> bool:
    return inspect.signature(function).return_annotation in (None, "None")


def test_the_public_functions_are_found():
    assert len(FUNCTIONS) >= 29
    assert {"load_rig", "label_video", "reconstruct", "review"} <= set(FUNCTIONS)


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in FUNCTIONS]
)
def test_docstring_and_examples(name, tmp_path, monkeypatch):
    function = getattr(vg, name)
    doc = function.__doc__ or ""
    found = sections(doc)
    assert "Parameters" in found or not inspect.signature(function).parameters, (
        f"{name}: no Parameters section"
    )
    assert "Returns" in found or returns_none(function), f"{name}: no Returns section"
    assert "Examples" in found, f"{name}: no Examples section"
    tests = doctest.DocTestFinder(recurse=False).find(function, name, globs={"vg": vg, "np": np})
    examples = [e for t in tests for e in t.examples if not e.options.get(doctest.SKIP)]
    assert examples, f"{name}: no example that runs (all are skipped or there are none)"
    monkeypatch.chdir(tmp_path)
    report: list[str] = []
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in tests:
        runner.run(test, out=report.append, clear_globs=True)
    assert runner.failures == 0, f"{name}: {runner.failures} example(s) failed\n" + "".join(report)
