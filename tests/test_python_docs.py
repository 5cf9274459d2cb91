"""docs/python.md: its Python blocks run, in order, in one namespace, in a temporary working folder."""

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "python.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_page_has_code_for_each_task():
    blocks = python_blocks(DOC.read_text())
    code = "\n".join(blocks)
    assert len(blocks) >= 4
    for call in (
        "vg.load_rig",
        "vg.simulate",
        "vg.label_video",
        "vg.reconstruct",
        "vg.calibrate_rig",
        "vg.calibrate_camera",
        "vg.calibrate_lpu",
    ):
        assert call in code, call


@pytest.mark.slow
def test_python_docs_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, block in enumerate(python_blocks(DOC.read_text())):
        exec(compile(block, f"docs/python.md block {i + 1}", "exec"), namespace)  # noqa: S102 - our own docs
