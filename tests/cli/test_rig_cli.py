"""`vocalgrid rig show | project | convert` and `vocalgrid demo`, on presets, HLE pairs and our rig files."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import load_rig, write_hle_pair, write_rig_json
from vocalgrid.toolkit.geometry import Plane, hle_rig


@pytest.fixture
def hle_pair(tmp_path):
    camera, laser = tmp_path / "camera_calibration.json", tmp_path / "laser_calibration.json"
    write_hle_pair(hle_rig(), camera, laser)
    return ["--camera", str(camera), "--laser", str(laser)]


@pytest.fixture
def rig_file(tmp_path):
    path = tmp_path / "rig.json"
    write_rig_json(hle_rig(), path)
    return ["--rig", str(path)]


def run(capsys, *argv):
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.parametrize("source", ["preset", "hle_pair", "rig_file"])
def test_rig_show_json_lists_every_beam_in_flat_order(capsys, request, source):
    args = ["--rig", "hle"] if source == "preset" else request.getfixturevalue(source)
    status, out, _ = run(capsys, "rig", "show", *args, "--json")
    assert status == 0
    data = json.loads(out)
    assert data["grid_shape"] == [18, 18] and len(data["beams"]) == 324
    assert [(b["x"], b["y"]) for b in data["beams"][:3]] == [(0, 0), (0, 1), (0, 2)]
    assert data["beams"][19]["n"] == 19 and (data["beams"][19]["x"], data["beams"][19]["y"]) == (1, 1)
    origins, directions = hle_rig().beams()
    np.testing.assert_allclose([b["direction"] for b in data["beams"]], directions, atol=1e-15)
    np.testing.assert_allclose([b["origin_mm"] for b in data["beams"]], origins, atol=1e-15)
    assert abs(data["beam_spacing_deg"] - 0.751) < 1e-3
    assert [f["depth_mm"] for f in data["footprints"]] == [50.0, 80.0]


def test_rig_show_human_summary(capsys, hle_pair, tmp_path):
    status, out, _ = run(capsys, "rig", "show", *hle_pair, "--plot", str(tmp_path / "grid.png"))
    assert status == 0
    for text in (
        "18 × 18 beams",
        "0.7511°",
        "baseline 12.01 mm",
        "12.1° off the optical axis",
        "50.0 mm",
        "80.0 mm",
        "of 324",
    ):
        assert text in out
    image = cv2.imread(str(tmp_path / "grid.png"))
    assert image.shape == (1024, 512, 3) and image.max() > 100


@pytest.mark.parametrize("source", ["hle_pair", "rig_file"])
def test_rig_project_json(capsys, request, source):
    status, out, _ = run(
        capsys, "rig", "project", *request.getfixturevalue(source), "--depth-mm", "65", "--json"
    )
    assert status == 0
    data = json.loads(out)
    hits = hle_rig().beam_hits(Plane.at_depth(65.0))
    np.testing.assert_allclose([b["uv_px"] for b in data["beams"]], hits.uv_px, atol=1e-12)
    assert [b["inside"] for b in data["beams"]] == hits.inside.tolist()
    assert data["beams"][5]["x"] == 0 and data["beams"][5]["y"] == 5


def test_rig_project_table(capsys):
    status, out, _ = run(capsys, "rig", "project", "--rig", "hle", "--depth-mm", "50")
    assert status == 0 and "dots inside the image" in out and len(out.splitlines()) == 324 + 2


def test_rig_convert_both_ways(capsys, tmp_path, hle_pair):
    status, out, _ = run(
        capsys, "rig", "convert", *hle_pair, "--to", "rig", "--out", str(tmp_path / "out" / "rig.json")
    )
    assert status == 0 and "rig.json" in out
    converted = load_rig(tmp_path / "out" / "rig.json")
    np.testing.assert_allclose(converted.beams()[1], hle_rig().beams()[1], atol=1e-15)
    assert "converted_from" in json.loads((tmp_path / "out" / "rig.json").read_text())["provenance"]
    status, _, _ = run(
        capsys,
        "rig",
        "convert",
        "--rig",
        str(tmp_path / "out" / "rig.json"),
        "--to",
        "hle",
        "--out",
        str(tmp_path / "hle"),
    )
    assert status == 0
    back = load_rig(
        camera=tmp_path / "hle" / "camera_calibration.json", laser=tmp_path / "hle" / "laser_calibration.json"
    )
    np.testing.assert_allclose(back.beams()[1], hle_rig().beams()[1], atol=1e-15)


def test_bad_input_exits_2_with_one_clear_line(capsys, tmp_path):
    broken = tmp_path / "laser.json"
    broken.write_text('{"Rotation": [[1, 0, 0], [0, 1, 0]]}')
    status, out, err = run(
        capsys, "rig", "show", "--camera", str(tmp_path / "absent.json"), "--laser", str(broken)
    )
    assert status == 2 and out == ""
    assert "absent.json" in err and "no such file" in err and "Traceback" not in err
    write_hle_pair(hle_rig(), tmp_path / "c.json", tmp_path / "l.json")
    status, _, err = run(capsys, "rig", "show", "--camera", str(tmp_path / "c.json"), "--laser", str(broken))
    assert status == 2 and "field 'Rotation'" in err and "shape" in err
    status, _, err = run(capsys, "rig", "show", "--camera", str(tmp_path / "c.json"))
    assert status == 2 and "--laser" in err
    status, _, err = run(capsys, "rig", "project", "--rig", "hle", "--depth-mm", "-5")
    assert status == 2 and "--depth-mm" in err


def test_convert_refuses_an_hle_export_it_cannot_write_exactly(capsys, tmp_path):
    rig = hle_rig()
    lines = type(rig)(camera=rig.camera, projector=rig.projector.to_beam_lines())
    write_rig_json(lines, tmp_path / "lines.json")
    status, _, err = run(
        capsys,
        "rig",
        "convert",
        "--rig",
        str(tmp_path / "lines.json"),
        "--to",
        "hle",
        "--out",
        str(tmp_path / "hle"),
    )
    assert status == 2 and "beam lines" in err and not (tmp_path / "hle" / "laser_calibration.json").exists()


@pytest.mark.slow
def test_demo_writes_its_files(capsys, tmp_path):
    status, out, _ = run(capsys, "demo", "--out", str(tmp_path / "demo"), "--frames", "24")
    assert status == 0 and "report:" in out and "surface error mean" in out
    demo = tmp_path / "demo"
    for name in (
        "rig.json",
        "camera_calibration.json",
        "grid_overlay.png",
        "simulated_frames.png",
        "labelled_frames.png",
        "labelled_cycle.gif",
        "labels.h5",
        "reconstruction/surfaces.h5",
        "reconstruction/measurements.png",
    ):
        assert (demo / name).stat().st_size > 0, name
    page = (demo / "report.html").read_text()
    assert page.count("<img src=\"data:image/") >= 6 and "L1 grid error" in page and "surface error" in page
    image = cv2.imread(str(demo / "labelled_frames.png"))
    assert image.shape == (1024, 1024, 3) and image.std() > 10


def test_bench_geometry_json(capsys):
    status, out, _ = run(capsys, "bench", "geometry", "--repeats", "1", "--json")
    report = json.loads(out)
    figures = report["figures"]
    assert status == 0 and figures["triangulate_pairs_per_s"] > 0 and figures["peak_rss_mb"] > 0
    assert (
        len(report["reference_loop_s"]) == 2 and min(report["reference_loop_s"]) > 0
    )  # the machine's speed then


def test_console_script_help():
    result = subprocess.run(
        [sys.executable, "-m", "vocalgrid.cli", "rig", "show", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--rig" in result.stdout and "--camera" in result.stdout and "--json" in result.stdout


def test_rig_fit_finds_what_moved_and_the_fitted_rig_labels_without_a_correction(tmp_path, capsys):
    # a recording through a rig whose LPU rolled by 7° and whose sensor is read out 12 px off: rig fit
    # measures the roll, writes a rig that puts the dots on their epipolar lines, and label with it needs no
    # turn
    from vocalgrid.datasets.labels import read_labels
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import moved_rig

    rig = hle_rig()
    moved = moved_rig(rig, roll_rad=np.radians(7.0), principal_offset_px=(12.0, 0.0))
    hits = moved.beam_hits(Plane.at_depth(60.0))
    frame = tmp_path / "moved.png"
    cv2.imwrite(str(frame), faint_dot_frame(hits.uv_px[hits.inside], rng=2))
    fitted = tmp_path / "fitted.json"
    status, out, _ = run(capsys, "rig", "fit", str(frame), "--rig", "hle", "--out", str(fitted), "--json")
    assert status == 0
    fit = json.loads(out)
    assert (
        abs(fit["lpu_roll_deg"] - 7.0) < 1.0
        and fit["residual_before_px"] > 1.0 > 5 * fit["residual_after_px"]
    )
    assert fit["dots"] > 150 and fit["index_confidence"] > 0.9
    assert abs(fit["median_depth_mm"] - 60.0) < 1.0  # the plane's depth, through the fitted rig
    assert json.loads(fitted.read_text())["provenance"]["fitted_to"] == str(frame)
    labels = tmp_path / "labels.h5"
    status, out, _ = run(capsys, "label", str(frame), "--rig", str(fitted), "--out", str(labels))
    assert status == 0 and "turned" not in out
    stored = read_labels(labels)
    assert not np.any(stored.lpu_correction_rad)
    start = stored.tracks.start_frame
    true_uv = hits.uv_px.reshape(*rig.grid_shape, 2)
    valid = stored.tracks.valid[start]
    assert (
        valid.sum() > 150
        and np.nanmax(np.linalg.norm(stored.tracks.uv_px[start][valid] - true_uv[valid], axis=1)) < 1.0
    )


def test_rig_fit_refuses_what_it_cannot_fit_and_says_what_it_searched(tmp_path, capsys):
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import moved_rig

    hits = moved_rig(hle_rig(), roll_rad=np.radians(25.0)).beam_hits(Plane.at_depth(60.0))
    frame = tmp_path / "far.png"
    cv2.imwrite(str(frame), faint_dot_frame(hits.uv_px[hits.inside], rng=2))
    fitted = tmp_path / "fitted.json"
    status, out, err = run(capsys, "rig", "fit", str(frame), "--rig", "hle", "--out", str(fitted))
    assert status == 2 and not fitted.exists()
    assert "no rig within the range searched" in err and "roll up to ±12°" in err
    status, _, err = run(capsys, "rig", "fit", str(frame), "--rig", "hle", "--out", str(frame))
    assert status == 2 and "--out must be our rig JSON" in err
    published = tmp_path / "published.json"
    write_rig_json(hle_rig(), published)
    before = published.read_bytes()
    status, _, err = run(capsys, "rig", "fit", str(frame), "--rig", str(published), "--out", str(published))
    assert status == 2 and "is the --rig file" in err and published.read_bytes() == before


def test_rig_fit_warns_when_the_fitted_rig_puts_the_dots_beyond_laryngoscopic_depths(tmp_path, capsys):
    # a frame of the plane at 60 mm shrunk by a tenth (a camera whose focal length is 10 % off): a turned
    # LPU fits its dots, but only far beyond the depths at which laryngoscopes film
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame

    hits = hle_rig().beam_hits(Plane.at_depth(60.0))
    image = faint_dot_frame(hits.uv_px[hits.inside], rng=2)
    height, width = image.shape
    shrink = cv2.getRotationMatrix2D((width / 2, height / 2), 0.0, 0.9)
    frame = tmp_path / "shrunk.png"
    cv2.imwrite(str(frame), cv2.warpAffine(image, shrink, (width, height), borderMode=cv2.BORDER_REFLECT))
    fitted = tmp_path / "fitted.json"
    status, out, err = run(capsys, "rig", "fit", str(frame), "--rig", "hle", "--out", str(fitted))
    assert status == 0
    depth = float(out.split("median depth ")[1].split(" mm")[0])
    assert depth > 110.0
    assert f"warning: the labels lie at a median depth of {depth:.1f} mm" in err and "the video's?" in err
