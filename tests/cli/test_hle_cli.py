"""The CLI on the HLE layout: ``label`` finds the shared calibration, ``evaluate labelling --hle`` scores
against the manual labels, ``dataset convert-hle`` writes valid sequence files."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "datasets"))
from hle_synth import write_hle_dataset
from vocalgrid.cli.main import main
from vocalgrid.datasets import validate_sequence
from vocalgrid.datasets.hle_dataset import read_manual_group

N_FRAMES = 8


@pytest.fixture(scope="module")
def hle(tmp_path_factory):
    root = tmp_path_factory.mktemp("hle")
    # TT: manual labels = the truth (with a non-zero Offset, flattened); SH: Offset shifted by one column of
    # beams
    truths = write_hle_dataset(root, {
        "TT": {"frames": N_FRAMES, "offset": (1, -2), "flat": True},
        "SH": {"frames": N_FRAMES, "label_shift": (1, 0)},
    })
    return root, truths


def test_label_finds_the_shared_calibration(hle, tmp_path, capsys):
    root, truths = hle
    out = tmp_path / "TT.json"
    assert main(["label", str(root / "TT" / "TT.avi"), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "camera_calibration.json + laser_calibration.json (found beside TT.avi)" in err
    uv = np.array(json.loads(out.read_text())["2DPoints"], dtype=float)
    truth = truths["TT"]
    labelled = np.isfinite(uv[..., 0])
    assert labelled.sum() >= 0.9 * np.isfinite(truth[..., 0]).sum()
    assert np.nanmax(np.linalg.norm(uv - truth, axis=-1)[labelled]) < 1.0  # every label is its true beam


def test_reconstruct_runs_directly_on_the_hle_layout(hle, tmp_path, capsys):
    """No rig options: the shared calibration is found beside the video; the labeller provides the dots."""
    root, _ = hle
    out = tmp_path / "recon"
    assert (
        main(["reconstruct", str(root / "TT" / "TT.avi"), "--out", str(out), "--no-pictures", "--json"]) == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] > 0 and report["fitted"] > 0
    assert (out / "surfaces.h5").is_file() and (out / "measurements.csv").is_file()


def test_label_without_any_calibration_says_what_to_give(hle, tmp_path, capsys):
    root, _ = hle
    lonely = tmp_path / "a" / "b" / "c"
    lonely.mkdir(parents=True)
    shutil.copy(root / "TT" / "TT.avi", lonely / "TT.avi")
    assert main(["label", str(lonely / "TT.avi"), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert (
        "carries no calibration and no camera_calibration.json + laser_calibration.json" in err
        and "--rig" in err
    )


def test_evaluate_labelling_against_manual_labels(hle, tmp_path, capsys):
    root, _ = hle
    out = tmp_path / "eval"
    code = main(
        ["evaluate", "labelling", "--hle", str(root), "--methods", "ours", "--out", str(out), "--json"]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    per_subject = report["per_subject"]["manual"]["ours"]
    assert set(per_subject) == {"SH", "TT"}
    # the manual labels are the truth: perfect score
    assert per_subject["TT"]["l1_mean"] == 0.0 and per_subject["TT"]["l1_roi"] == 0.0
    assert per_subject["TT"]["coverage"] == 1.0
    # the Offset is off by one column of beams: every label is wrong by exactly L1 = 1
    assert per_subject["SH"]["l1_mean"] == 1.0 and per_subject["SH"]["l1_roi"] == 1.0
    assert per_subject["SH"]["exact_rate"] == 0.0 and per_subject["SH"]["coverage"] == 1.0
    table = (out / "labelling-manual.md").read_text()
    assert "| method | SH | TT | average |" in table
    runs = json.loads((out / "labelling-runs.json").read_text())["runs"]
    assert {(r["sequence"], r["input"]) for r in runs} == {("SH", "manual"), ("TT", "manual")}
    assert all(r["n_visible"] > 100 for r in runs)


def test_evaluate_hle_options(hle, tmp_path, capsys):
    root, _ = hle
    out = tmp_path / "eval"
    assert (
        main(
            [
                "evaluate",
                "labelling",
                "--hle",
                str(root),
                "--subjects",
                "TT",
                "--methods",
                "ours",
                "ms",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "| method | TT | average |" in printed and "| MS |" in printed
    assert main(["evaluate", "labelling", "--hle", str(root), "--subjects", "XX", "--out", str(out)]) == 2
    assert "'XX' is not in" in capsys.readouterr().err
    assert main(["evaluate", "labelling", "--hle", str(root), "--input", "gt-noisy", "--out", str(out)]) == 2
    assert "gt-noisy not available here" in capsys.readouterr().err
    assert main(["evaluate", "labelling", "--benchmark", "x", "--subjects", "TT", "--out", str(out)]) == 2
    assert "only apply with --hle" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: --benchmark and --hle exclude each other
        main(["evaluate", "labelling", "--benchmark", "x", "--hle", str(root)])


def test_convert_hle_and_the_other_dataset_actions(hle, tmp_path, capsys):
    root, truths = hle
    out = tmp_path / "converted"
    assert main(["dataset", "convert-hle", str(root), "--out", str(out), "--subjects", "TT"]) == 0
    assert "wrote 1 file(s)" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["TT.h5"]
    assert validate_sequence(out / "TT.h5") == []
    manual = read_manual_group(out / "TT.h5")
    assert manual.offset == (1, -2)
    labelled = manual.beam_visible
    assert labelled.any() and np.array_equal(manual.beam_uv_px[labelled], truths["TT"][labelled])
    # validate and preview still work, on the converted file too
    assert main(["dataset", "validate", str(out)]) == 0
    assert "1 of 1 file(s) valid" in capsys.readouterr().out
    assert main(["dataset", "preview", str(out / "TT.h5"), "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 0
    # and the labeller reads the converted file with its stored rig
    assert main(["label", str(out / "TT.h5"), "--out", str(tmp_path / "l.h5"), "--json"]) == 0


def test_convert_hle_reports_a_corrupt_subject(hle, tmp_path, capsys):
    root, _ = hle
    copy = tmp_path / "hle"
    shutil.copytree(root, copy)
    (copy / "SH" / "SH.json").write_text('{"2DPoints": ')
    assert main(["dataset", "convert-hle", str(copy), "--out", str(tmp_path / "o"), "--subjects", "SH"]) == 2
    assert "SH.json: not valid JSON" in capsys.readouterr().err
