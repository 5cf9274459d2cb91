"""``vocalgrid evaluate labelling`` on a benchmark of the paper's setup: ``--as paper|code`` and the Table-1
layout."""

import json

import pytest

from test_labelling_runner import write_tiny_benchmark

from vocalgrid.cli.main import main
from vocalgrid.workflows.evaluate_labelling import PAPER_TABLE1, evaluate_labelling


def test_the_modes_change_the_baselines_only(tmp_path):
    paths = write_tiny_benchmark(tmp_path, name="silicone-real")
    runs = {
        mode: evaluate_labelling(
            paths,
            benchmark="silicone-real",
            methods=["ms", "ours"],
            inputs=["gt-noisy"],
            seed=1,
            baselines_as=mode,
        )
        for mode in ("paper", "code")
    }
    assert (
        runs["paper"].settings["baselines_as"] == "paper" and runs["code"].settings["baselines_as"] == "code"
    )
    ms = {mode: evaluation.cell("gt-noisy", "ms", None)[0] for mode, evaluation in runs.items()}
    assert (
        ms["paper"] < ms["code"]
    )  # the planes lie at 52 mm: the text's sweep starts there, the code's far in front
    ours = {
        mode: [r.l1_roi for r in evaluation.runs if r.method == "ours"] for mode, evaluation in runs.items()
    }
    assert ours["paper"] == ours["code"]


def test_cli_writes_the_paper_layout_beside_the_papers_figures(tmp_path, capsys):
    data = tmp_path / "data"
    write_tiny_benchmark(data, name="silicone-real")
    out = tmp_path / "out"
    status = main(
        [
            "evaluate",
            "labelling",
            "--benchmark",
            "silicone-real",
            "--data",
            str(data),
            "--out",
            str(out),
            "--methods",
            "ms",
            "ga",
            "rhc",
            "ours",
            "--input",
            "gt-noisy",
            "--as",
            "code",
        ]
    )
    assert status == 0
    printed = capsys.readouterr().out
    table = (out / "table1-gt-noisy.md").read_text()
    assert table.strip() in printed
    assert "| method | source | -5° | +5° | average |" in table
    mean, std = PAPER_TABLE1["average"]["ms"]
    assert f"| MS | paper (real silicone) | – | – | {mean:.2f} ± {std:.2f} |" in table
    assert "| ours | vocalgrid: silicone-real, gt-noisy, baselines as code |" in table
    assert "angle columns" in table and "Within the paper's mean ± 1 std: MS" in table
    assert (out / "table1-gt-noisy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    settings = json.loads((out / "labelling-runs.json").read_text())["provenance"]["settings"]
    assert settings["baselines_as"] == "code"


def test_other_benchmarks_get_no_paper_layout(tmp_path, capsys):
    data = tmp_path / "data"
    write_tiny_benchmark(data)
    out = tmp_path / "out"
    assert (
        main(
            [
                "evaluate",
                "labelling",
                "--benchmark",
                "tiny",
                "--data",
                str(data),
                "--out",
                str(out),
                "--methods",
                "ours",
                "--input",
                "gt-noisy",
            ]
        )
        == 0
    )
    assert not list(out.glob("table1-*")) and "paper (real silicone)" not in capsys.readouterr().out
    with pytest.raises(SystemExit):  # argparse refuses an unknown mode
        main(["evaluate", "labelling", "--benchmark", "tiny", "--data", str(data), "--as", "voronoi"])
    with pytest.raises(ValueError, match="baselines_as"):
        evaluate_labelling(
            sorted(data.glob("*.h5")), methods=["ms"], inputs=["gt-noisy"], baselines_as="voronoi"
        )
