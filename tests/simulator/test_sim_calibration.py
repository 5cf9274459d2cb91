"""A rendered calibration view: the board is detected where its pose says, the dots land where the
geometry says (slow: renders with Mitsuba)."""

import dataclasses
import json

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from vocalgrid.simulator.calibration import calibration_preset, load_calibration_spec, simulate_calibration
from vocalgrid.toolkit.calibration import LaserView, detect_board, detect_laser_dots, observe_view
from vocalgrid.toolkit.geometry import hle_rig


def test_spec_validation_and_toml(tmp_path):
    with pytest.raises(ValueError, match="laser_depth_mm"):
        dataclasses.replace(calibration_preset("calib-hle"), laser_depth_mm=(90.0, 40.0))
    path = tmp_path / "small.toml"
    path.write_text("laser_views = 2\ncamera_views = 1\n")
    spec = load_calibration_spec(str(path))
    assert spec.laser_views == 2 and spec.camera_views == 1 and spec.square_mm == calibration_preset("calib-hle").square_mm
    path.write_text("laser_veiws = 2\n")
    with pytest.raises(ValueError, match="laser_veiws"):
        load_calibration_spec(str(path))


@pytest.mark.slow
def test_rendered_view_is_detected_where_the_geometry_says(tmp_path):
    spec = dataclasses.replace(calibration_preset("calib-hle"), laser_views=1, camera_views=1, laser_depth_mm=(60.0, 60.0), spp=2)
    result = simulate_calibration(spec, tmp_path)
    truth = json.loads(result.truth.read_text())
    view = truth["views"][0]
    rig = hle_rig()
    board_image = cv2.imread(str(tmp_path / "views" / "view-000_board.png"), cv2.IMREAD_GRAYSCALE)
    laser_image = cv2.imread(str(tmp_path / "views" / "view-000_laser.png"), cv2.IMREAD_GRAYSCALE)
    board = spec.board()
    detection = detect_board(board_image, board)
    R, t = np.array(view["R_cam_from_board"]), np.array(view["t_cam_from_board_mm"])
    expected = rig.camera.project(detection.xyz_board_mm @ R.T + t)
    assert detection.n_corners > 20
    assert np.median(np.linalg.norm(detection.uv_px - expected, axis=1)) < 0.3
    dots = detect_laser_dots(laser_image, background=board_image)
    true_uv = np.array(view["dots_uv_px"])
    true_uv = true_uv[rig.camera.contains(true_uv)]
    distance, _ = cKDTree(true_uv).query(dots.uv_px)
    assert len(dots.uv_px) > 0.9 * len(true_uv)
    assert np.mean(distance < 1.5) > 0.97 and np.median(distance) < 0.6
    obs = observe_view(LaserView("view-000", board_image, laser_image), rig.camera, board)
    assert obs.reprojection_rms_px < 0.4 and abs(obs.depth_mm - 60.0) < 3.0


def test_small_board_preset():
    spec = calibration_preset("calib-hle-small")
    assert spec.squares == (5, 8) and spec.margin_mm < 1 and spec.laser_depth_mm == (45.0, 85.0) and spec.camera_depth_mm == (40.0, 65.0)
    assert "--squares" in spec.board_options() and "5x8" in spec.board_options()
