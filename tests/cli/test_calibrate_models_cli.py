"""``vocalgrid calibrate camera --model`` and ``calibrate rig --model``: the distortion model given or chosen
by held-out error, printed, and written where it can be held."""

import json

import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import read_camera
from vocalgrid.toolkit.evaluation.synthetic_boards import wide_angle_checkerboard_views

FLAGS = ["--board", "checkerboard", "--squares", "11x8", "--square-mm", "2"]


@pytest.fixture(scope="module")
def fisheye_images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fisheye")
    views = wide_angle_checkerboard_views(
        12, rng=2, image_size_px=(640, 480), model="fisheye", board_fraction=(0.3, 0.5), blur_px=(0.6, 1.0)
    )
    paths = []
    for k, data in enumerate(views.jpeg):
        path = folder / f"view-{k:02d}.jpg"
        path.write_bytes(data)
        paths.append(path)
    return paths, views.camera


def test_help_says_what_auto_does(capsys):
    with pytest.raises(SystemExit):
        main(["calibrate", "camera", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--model {opencv5,opencv8,fisheye,auto}" in text
    assert "scored by the reprojection RMS of the views left out" in text and "by at least 5 %" in text


def test_calibrate_rig_refuses_a_fisheye_model_by_its_choices(capsys, tmp_path):
    with pytest.raises(SystemExit):
        main(["calibrate", "rig", "--camera-views", str(tmp_path), "--laser-views", str(tmp_path), *FLAGS,
              "--grid", "18x18", "--out", str(tmp_path / "rig.json"), "--model", "fisheye"])  # fmt: skip
    assert "invalid choice: 'fisheye'" in capsys.readouterr().err


@pytest.mark.slow
def test_auto_prints_every_held_out_error_and_writes_a_fisheye_camera_file(fisheye_images, tmp_path, capsys):
    paths, truth = fisheye_images
    out = tmp_path / "camera.json"
    assert main(["calibrate", "camera", *map(str, paths), *FLAGS, "--model", "auto", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "model fisheye (held-out RMS over 5 folds: opencv5 " in printed and "opencv8 " in printed
    assert "distortion fisheye k1 k2 k3 k4:" in printed
    data = json.loads(out.read_text())
    assert data["format"] == "vocalgrid.camera" and "Intrinsic" not in data  # the HLE layout cannot hold it
    assert data["calibration"]["model_choice"]["model"] == "fisheye"
    camera = read_camera(out)
    assert camera.distortion_model == "fisheye" and abs(camera.fx_px / truth.fx_px - 1) < 0.005
    report = (tmp_path / "camera-report" / "report.md").read_text()
    assert "Distortion model fisheye: fisheye (held-out RMS" in report and "| k4 |" in report
    # --json carries the choice; opencv5 given explicitly still writes the HLE camera layout
    assert (
        main(
            [
                "calibrate",
                "camera",
                *map(str, paths),
                *FLAGS,
                "--model",
                "opencv5",
                "--out",
                str(tmp_path / "c5.json"),
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["distortion_model"] == "opencv5" and "model_choice" not in summary
    assert set(json.loads((tmp_path / "c5.json").read_text())) == {
        "Intrinsic",
        "DistortionCoefficients",
        "ImageSize",
    }
