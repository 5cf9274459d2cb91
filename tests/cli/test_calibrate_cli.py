"""``vocalgrid calibrate`` and ``vocalgrid evaluate calibration`` on small synthetic inputs."""

import json

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vocalgrid.cli.main import main
from vocalgrid.datasets import read_camera
from vocalgrid.toolkit.calibration import BoardSpec

BOARD = BoardSpec(kind="charuco", squares=(6, 8), square_mm=4.0, marker_mm=3.0)
BOARD_FLAGS = ["--board", "charuco", "--squares", "6x8", "--square-mm", "4", "--marker-mm", "3"]


def _pinhole_views(folder, n=8):
    """Board images warped into a 256 × 512 pinhole camera (fx = fy = 600, centre 128, 256)."""
    K = np.array([[600.0, 0, 128.0], [0, 600.0, 256.0], [0, 0, 1]])
    scale = 20.0
    texture = np.pad(BOARD.render(scale), 60, constant_values=255)
    rng = np.random.default_rng(0)
    paths = []
    for k in range(n):
        R = Rotation.from_euler(
            "xyz", [*rng.uniform(-25, 25, 2), rng.uniform(-10, 10)], degrees=True
        ).as_matrix()
        t = np.array([-12.0, -16.0, rng.uniform(55, 75)]) + np.append(rng.uniform(-3, 3, 2), 0)
        # texture pixel (c, r) ↔ board point ((c + 0.5)/scale − 3, (r + 0.5)/scale − 3) mm
        board_from_texture = np.array(
            [[1 / scale, 0, 0.5 / scale - 3.0], [0, 1 / scale, 0.5 / scale - 3.0], [0, 0, 1]]
        )
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ board_from_texture
        image = cv2.warpPerspective(texture, H, (256, 512), flags=cv2.INTER_AREA, borderValue=200)
        path = folder / f"img-{k}.png"
        cv2.imwrite(str(path), cv2.GaussianBlur(image, (0, 0), 0.7))
        paths.append(path)
    return paths


def test_calibrate_camera_writes_a_camera_file(tmp_path, capsys):
    paths = _pinhole_views(tmp_path)
    out = tmp_path / "camera.json"
    assert (
        main(["calibrate", "camera", *map(str, paths), *BOARD_FLAGS, "--out", str(out), "--fix-k3", "--json"])
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["rms_px"] < 0.3 and summary["views_kept"] == 8
    camera = read_camera(out)
    assert abs(camera.fx_px - 600) < 3 and abs(camera.cx_px - 128) < 3 and abs(camera.cy_px - 256) < 3
    assert camera.image_size_px == (256, 512)
    assert (tmp_path / "camera-report" / "report.md").exists() and (
        tmp_path / "camera-report" / "camera.png"
    ).exists()


def test_calibrate_laser_reports_too_few_views(tmp_path, capsys):
    views = tmp_path / "views"
    views.mkdir()
    cv2.imwrite(str(views / "a_board.png"), np.zeros((512, 256), np.uint8))
    cv2.imwrite(str(views / "a_laser.png"), np.zeros((512, 256), np.uint8))
    code = main(
        [
            "calibrate",
            "laser",
            str(views),
            "--rig",
            "hle",
            *BOARD_FLAGS,
            "--grid",
            "18x18",
            "--out",
            str(tmp_path / "rig.json"),
        ]
    )
    assert code == 2
    assert "at least 3 views, got 1" in capsys.readouterr().err


def test_calibrate_laser_names_a_view_without_a_board(tmp_path, capsys):
    views = tmp_path / "views"
    views.mkdir()
    for name in ("a", "b", "c"):
        cv2.imwrite(str(views / f"{name}.png"), np.full((512, 256), 90, np.uint8))
    code = main(
        [
            "calibrate",
            "laser",
            str(views),
            "--rig",
            "hle",
            *BOARD_FLAGS,
            "--grid",
            "18x18",
            "--out",
            str(tmp_path / "rig.json"),
        ]
    )
    assert code == 2
    assert "a: ChArUco board not found" in capsys.readouterr().err


def test_evaluate_calibration_of_the_truth_is_perfect(capsys):
    assert main(["evaluate", "calibration", "--estimated", "hle", "--truth", "hle", "--json"]) == 0
    errors = json.loads(capsys.readouterr().out)
    assert (
        errors["origin_mm"] == 0
        and errors["triangulation_rms_mm"] < 1e-9
        and errors["n_beams_triangulated"] > 200
    )
    assert main(["evaluate", "calibration", "--estimated", "hle", "--truth", "hle"]) == 0
    assert "beam direction error median" in capsys.readouterr().out


def test_calibrate_camera_prints_the_conditioning_warning(tmp_path, capsys):
    from pathlib import Path

    images = sorted((Path(__file__).parents[1] / "data" / "opencv" / "charuco").glob("*.jpg"))
    out = tmp_path / "camera.json"
    flags = [
        "--board",
        "charuco",
        "--squares",
        "5x7",
        "--square-mm",
        "40",
        "--marker-mm",
        "20",
        "--dictionary",
        "DICT_6X6_250",
    ]
    assert main(["calibrate", "camera", *map(str, images), *flags, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "warning: the views do not fix the focal length" in captured.err
    assert "do not fix the focal length" in (tmp_path / "camera-report" / "report.md").read_text()


def test_evaluate_calibration_reports_the_rigid_fit(capsys):
    assert (
        main(
            [
                "evaluate",
                "calibration",
                "--estimated",
                "hle",
                "--truth",
                "hle",
                "--held-out-tilt-deg",
                "20",
                "--json",
            ]
        )
        == 0
    )
    errors = json.loads(capsys.readouterr().out)
    assert errors["triangulation_rigid_rms_mm"] < 1e-9 and errors["held_out_tilt_deg"] == 20


# ------------------------------------------------------------------------------------ issue 24: calibrate rig

import dataclasses  # noqa: E402

import pytest  # noqa: E402

CALIB_FLAGS = [
    "--board",
    "charuco",
    "--squares",
    "8x12",
    "--square-mm",
    "3",
    "--marker-mm",
    "2.25",
    "--dictionary",
    "DICT_4X4_50",
]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A small rendered calibration recording (calib-hle: 14 intrinsics views, 6 laser views at 45–85 mm)."""
    from vocalgrid.simulator.calibration import calibration_preset, simulate_calibration

    folder = tmp_path_factory.mktemp("calib")
    spec = dataclasses.replace(
        calibration_preset("calib-hle"), camera_views=14, laser_views=6, laser_depth_mm=(45.0, 85.0), seed=77
    )
    simulate_calibration(spec, folder)
    return folder


def _errors(capsys, rig, truth):
    assert main(["evaluate", "calibration", "--estimated", str(rig), "--truth", str(truth), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_calibrate_rig_writes_one_rig_file_and_one_report(rendered, tmp_path, capsys):
    out = tmp_path / "rig.json"
    code = main(["calibrate", "rig", "--camera-views", str(rendered / "camera"), "--laser-views",
                 str(rendered / "views"), *CALIB_FLAGS, "--grid", "18x18", "--out", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "camera: 14 of 14 intrinsics views" in captured.out and "uncertainty (1 σ)" in captured.out
    document = json.loads(out.read_text())
    assert document["uncertainty"]["expected_triangulation_rms_mm"] and document["calibration"][
        "free_intrinsics"
    ][:4] == ["fx_px", "fy_px", "cx_px", "cy_px"]
    assert (tmp_path / "rig-beam-lines.json").exists()
    folder = tmp_path / "rig-report"
    report = (folder / "report.md").read_text()
    for heading in (
        "# Rig calibration",
        "## Camera calibration",
        "## Camera–LPU calibration",
        "### Joint refinement",
        "### Uncertainty",
    ):
        assert heading in report, heading
    assert "| depth mm | dots | expected triangulation RMS mm | after a rigid fit mm |" in report
    assert all((folder / name).exists() for name in ("camera.png", "laser.png", "summary.json"))
    e = _errors(capsys, out, rendered / "rig-truth.json")
    assert (
        e["beam_angle_deg_median"] < 0.035
        and e["triangulation_rms_mm"] < 0.05
        and e["triangulation_rigid_rms_mm"] < 0.02
    )
    assert abs(e["fx_px"]) < 0.001 * 613.35


@pytest.mark.slow
def test_calibrate_laser_without_intrinsics_views_reports_its_choice_and_is_no_worse_than_no_joint(
    rendered, tmp_path, capsys
):
    camera = tmp_path / "camera.json"
    assert (
        main(
            [
                "calibrate",
                "camera",
                *map(str, sorted((rendered / "camera").glob("*.png"))),
                *CALIB_FLAGS,
                "--out",
                str(camera),
            ]
        )
        == 0
    )
    capsys.readouterr()
    common = [
        "calibrate",
        "laser",
        str(rendered / "views"),
        "--camera",
        str(camera),
        *CALIB_FLAGS,
        "--grid",
        "18x18",
    ]
    assert main([*common, "--out", str(tmp_path / "rig.json")]) == 0
    captured = capsys.readouterr()
    assert "camera parameters from the laser views: camera kept as given" in captured.out
    assert "joint refinement (refined: none, camera as given)" in captured.out
    document = json.loads((tmp_path / "rig.json").read_text())
    choice = document["calibration"]["camera_choice"]
    assert (
        document["calibration"]["free_intrinsics"] == []
        and choice["groups"] == []
        and set(choice["held_out"]) == {"none", "focal", "centre", "focal+centre"}
    )
    assert "Camera parameters from the laser views" in (tmp_path / "rig-report" / "report.md").read_text()
    assert main([*common, "--no-joint", "--out", str(tmp_path / "sequential.json")]) == 0
    capsys.readouterr()
    e, sequential = (
        _errors(capsys, tmp_path / "rig.json", rendered / "rig-truth.json"),
        _errors(capsys, tmp_path / "sequential.json", rendered / "rig-truth.json"),
    )
    assert e["fx_px"] == sequential["fx_px"] and e["cx_px"] == sequential["cx_px"]  # the camera file's
    assert e["triangulation_rms_mm"] <= sequential["triangulation_rms_mm"] + 0.002
    assert e["beam_angle_deg_median"] <= sequential["beam_angle_deg_median"] + 0.002


@pytest.mark.slow
def test_calibrate_rig_with_the_rational_model_keeps_it_and_refuses_only_the_hle_pair(
    rendered, tmp_path, capsys
):
    out = tmp_path / "rig.json"
    code = main(["calibrate", "rig", "--camera-views", str(rendered / "camera"), "--laser-views",
                 str(rendered / "views"), *CALIB_FLAGS, "--grid", "18x18", "--out", str(out), "--model",
                 "opencv8", "--hle", str(tmp_path / "hle")])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 2  # the rig is written; the HLE pair cannot hold the model
    assert (
        "HLE pair not written: the HLE camera file holds only OpenCV's 5-coefficient distortion model"
        in captured.err
    )
    assert "the joint refinement models only the opencv5 distortion" in captured.err
    document = json.loads(out.read_text())
    assert document["camera"]["model"] == "opencv8" and len(document["camera"]["distortion"]) == 8
    assert not (tmp_path / "hle").exists() or not list((tmp_path / "hle").iterdir())
    assert _errors(capsys, out, rendered / "rig-truth.json")["fx_px"] == pytest.approx(0.0, abs=1.0)
