"""The labelling benchmark runner and ``vocalgrid evaluate labelling`` on tiny synthetic sequence files."""

import csv
import json

import numpy as np
import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import Sequence
from vocalgrid.workflows.evaluate_labelling import benchmark_files, evaluate_labelling
from vocalgrid.datasets.sequence import write_sequence
from vocalgrid.toolkit.geometry import Plane, hle_rig


def write_tiny_benchmark(folder, name="tiny"):
    """Two 2-frame sequences of the HLE grid on tilted planes, swept viewing angles −5° and +5°."""
    rig = hle_rig()
    nx, ny = rig.grid_shape
    h, w = rig.camera.image_shape
    paths = []
    for index, (angle, tilt) in enumerate([(-5.0, -0.1), (5.0, 0.1)]):
        hits = rig.beam_hits(Plane(np.array([0.0, 0.0, 52.0]), np.array([tilt, 0.0, 1.0])))
        visible = np.broadcast_to(hits.inside.reshape(nx, ny), (2, nx, ny)).copy()
        uv = np.where(visible[..., None], hits.uv_px.reshape(nx, ny, 2), np.nan)
        gt = {
            "beam_uv_px": uv,
            "beam_xyz_mm": np.broadcast_to(hits.xyz_mm.reshape(nx, ny, 3), (2, nx, ny, 3)).copy(),
            "beam_visible": visible,
            "depth_mm": np.full((2, h, w), 52.0, np.float32),
            "labels": np.zeros((2, h, w), np.uint8),
            "glottal_area_px": np.array([30.0, 2.0]),  # frame 1 is the most closed
            "glottal_area_mm2": np.array([1.0, 0.1]),
        }
        seq = Sequence(frames=np.zeros((2, h, w), np.uint8), fps=4000.0, rig=rig, gt=gt,
                       provenance={"swept": {"camera.viewing_angle_deg": angle}})
        paths.append(write_sequence(folder / f"{name}-{index:03d}.h5", seq))
    return paths


def test_runner_scores_every_method_on_the_most_closed_frame(tmp_path):
    paths = write_tiny_benchmark(tmp_path)
    # the code's sweep (40–80 mm along the beam) errs on these 52 mm planes; the paper's (50–80 mm depth)
    # would not
    evaluation = evaluate_labelling(
        paths,
        benchmark="tiny",
        methods=["ms", "rhc", "ours"],
        inputs=["gt-noisy"],
        seed=3,
        baselines_as="code",
    )
    assert evaluation.columns() == ["-5", "5"]
    assert {run.frame for run in evaluation.runs} == {1}
    assert len(evaluation.runs) == 2 * 3
    mean, std, n = evaluation.cell("gt-noisy", "ours", None)
    assert mean == 0.0 and n == 40  # 20 ROIs × 2 videos
    coverage, _, _ = evaluation.cell("gt-noisy", "ours", None, "coverage")
    assert coverage > 0.9
    ms_l1, _, _ = evaluation.cell("gt-noisy", "ms", None)
    assert ms_l1 > mean
    header, rows = evaluation.table_rows("gt-noisy")
    assert header == ["method", "-5°", "+5°", "average"]
    assert [r[0] for r in rows] == ["MS", "RHC", "ours"]
    again = evaluate_labelling(
        paths,
        benchmark="tiny",
        methods=["ms", "rhc", "ours"],
        inputs=["gt-noisy"],
        seed=3,
        baselines_as="code",
    )
    assert [r.l1_roi for r in again.runs] == [r.l1_roi for r in evaluation.runs]


def test_runner_rejects_unknown_names(tmp_path):
    paths = write_tiny_benchmark(tmp_path)
    with pytest.raises(ValueError, match="method"):
        evaluate_labelling(paths, methods=["voronoi"], inputs=["gt-noisy"])
    with pytest.raises(ValueError, match="input"):
        evaluate_labelling(paths, methods=["ours"], inputs=["oracle"])
    with pytest.raises(ValueError, match="no sequence files"):
        benchmark_files(tmp_path, "other")


def test_cli_writes_the_table_csv_plot_and_runs(tmp_path, capsys):
    data = tmp_path / "data"
    write_tiny_benchmark(data)
    out = tmp_path / "out"
    status = main(["evaluate", "labelling", "--benchmark", "tiny", "--data", str(data), "--out", str(out),
                   "--methods", "ms", "ours", "--input", "gt-noisy"])
    assert status == 0
    printed = capsys.readouterr().out
    assert "| ours | 0.00 ± 0.00 | 0.00 ± 0.00 | 0.00 ± 0.00 |" in printed
    for suffix in (".md", ".csv", ".png"):
        assert (out / f"labelling-gt-noisy{suffix}").stat().st_size > 0
    rows = list(csv.DictReader((out / "labelling-gt-noisy.csv").open()))
    assert {"l1_roi", "coverage"} <= {r["metric"] for r in rows}
    runs = json.loads((out / "labelling-runs.json").read_text())
    assert len(runs["runs"]) == 4 and "provenance" in runs


def test_cli_reports_a_missing_folder_in_one_line(tmp_path, capsys):
    status = main(
        [
            "evaluate",
            "labelling",
            "--benchmark",
            "tiny",
            "--data",
            str(tmp_path / "none"),
            "--input",
            "gt-noisy",
        ]
    )
    assert status == 2
    assert "no such folder" in capsys.readouterr().err


def test_the_glottis_length_is_the_most_open_frames_midline():
    from vocalgrid.workflows.label import _glottis_length_px

    area = np.array([10.0, 300.0, 120.0])
    midline = np.array([[[0, 0], [0, 5]], [[100, 200], [100, 280]], [[0, 0], [0, 40]]], float)
    assert _glottis_length_px(area, midline) == 80.0
    midline[1, 0, 0] = np.nan  # no midline in the most open frame: no length, not another frame's
    assert np.isnan(_glottis_length_px(area, midline))
