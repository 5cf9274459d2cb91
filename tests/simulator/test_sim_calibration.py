"""A rendered calibration view: the board is detected where its pose says, the dots land where the
geometry says (slow: renders with Mitsuba)."""

import dataclasses
import json

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from vocalgrid.simulator.calibration import (
    calibration_preset,
    load_calibration_spec,
    simulate_calibration,
    view_poses,
)
from vocalgrid.toolkit.calibration import (
    CalibrationError,
    LaserView,
    calibrate_lpu,
    detect_board,
    detect_laser_dots,
    observe_view,
)
from vocalgrid.toolkit.geometry import Plane, hle_rig
from vocalgrid.workflows.calibrate import read_views


def test_spec_validation_and_toml(tmp_path):
    with pytest.raises(ValueError, match="laser_depth_mm"):
        dataclasses.replace(calibration_preset("calib-hle"), laser_depth_mm=(90.0, 40.0))
    path = tmp_path / "small.toml"
    path.write_text("laser_views = 2\ncamera_views = 1\n")
    spec = load_calibration_spec(str(path))
    assert (
        spec.laser_views == 2
        and spec.camera_views == 1
        and spec.square_mm == calibration_preset("calib-hle").square_mm
    )
    path.write_text("laser_veiws = 2\n")
    with pytest.raises(ValueError, match="laser_veiws"):
        load_calibration_spec(str(path))


@pytest.mark.slow
def test_rendered_view_is_detected_where_the_geometry_says(tmp_path):
    spec = dataclasses.replace(
        calibration_preset("calib-hle"), laser_views=1, camera_views=1, laser_depth_mm=(60.0, 60.0), spp=2
    )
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
    assert (
        spec.squares == (5, 8)
        and spec.margin_mm < 1
        and spec.laser_depth_mm == (45.0, 85.0)
        and spec.camera_depth_mm == (40.0, 65.0)
    )
    assert "--squares" in spec.board_options() and "5x8" in spec.board_options()


def _x_ends(spec):
    """Per laser view of ``spec``: the lowest and highest grid column x whose dots land on the board inside
    the image, and how far (mm) outside the board (incl. its margin) the nearest in-image place of a column
    beyond the grid (x = -1 or x = X, extrapolated) lies; negative = such a place is on the board: the view
    shows an end."""
    rig = hle_rig()
    pose_rng = np.random.default_rng(
        np.random.SeedSequence(spec.seed).spawn(4)[0]
    )  # the simulator's pose stream
    poses = view_poses(spec, rig, pose_rng)["laser"]
    nx, ny = rig.grid_shape
    w, h = spec.board().size_mm
    m = spec.margin_mm
    o, d = (a.reshape(nx, ny, 3) for a in rig.beams())
    o = np.concatenate([2 * o[:1] - o[1:2], o, 2 * o[-1:] - o[-2:-1]])
    d = np.concatenate([2 * d[:1] - d[1:2], d, 2 * d[-1:] - d[-2:-1]])
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    out = []
    for R, t in poses:
        _, hits = Plane(point_mm=t, normal=R[:, 2]).intersect(o.reshape(-1, 3), d.reshape(-1, 3))
        in_image = rig.camera.contains(rig.camera.project(hits)).reshape(nx + 2, ny)
        local = ((hits - t) @ R).reshape(nx + 2, ny, 3)
        outside = np.maximum.reduce(
            [-m - local[..., 0], local[..., 0] - (w + m), -m - local[..., 1], local[..., 1] - (h + m)]
        )
        seen = np.flatnonzero((in_image & (outside <= 0))[1:-1].any(axis=1))
        beyond = np.concatenate([outside[0][in_image[0]], outside[-1][in_image[-1]], [np.inf]])
        out.append((int(seen.min()), int(seen.max()), float(beyond.min())))
    return out


def test_noend_preset_shows_no_end_of_the_pattern_along_x():
    spec = calibration_preset("calib-hle-noend")
    assert spec.squares == (4, 8) and spec.laser_depth_mm == (55.0, 75.0) and "4x8" in spec.board_options()
    ends = _x_ends(spec)
    assert len(ends) == spec.laser_views
    assert min(lo for lo, _, _ in ends) >= 4  # columns 0-3 never enter the image
    assert max(hi for _, hi, _ in ends) == 17  # column 17 is seen ...
    assert (
        min(gap for _, _, gap in ends) > 0.5
    )  # ... but no view has the place of a column beyond the grid on its board


@pytest.mark.slow
def test_rendered_noend_views_are_indexed_by_a_nominal_rig_and_never_wrongly_without(tmp_path):
    """End to end on rendered views in which no view shows an x end: the centring convention may refuse,
    but must not give a wrong index; the nominal rig gives the right one, with a margin."""
    spec = dataclasses.replace(calibration_preset("calib-hle-noend"), laser_views=6, camera_views=0, spp=2)
    assert min(gap for _, _, gap in _x_ends(spec)) > 0.2
    simulate_calibration(spec, tmp_path)
    views = read_views(tmp_path / "views")
    rig = hle_rig()
    board = spec.board()

    def beam_error_deg(result):
        _, d_true = rig.projector.beams()
        _, d_fit = result.rig.projector.beams()
        fitted = result.lines.fitted
        cos = np.clip(np.sum(d_true[fitted] * d_fit[fitted], axis=1), -1, 1)
        return float(np.median(np.degrees(np.arccos(cos))))

    try:
        plain = calibrate_lpu(views, rig.camera, board, rig.grid_shape)
    except CalibrationError as error:
        assert "no view shows an end of the dot pattern along x" in str(error) and "nominal rig" in str(error)
    else:
        assert plain.index.sources == ("centring", "extent") and beam_error_deg(plain) < 0.1
    result = calibrate_lpu(views, rig.camera, board, rig.grid_shape, nominal=rig.projector)
    assert result.index.sources == ("nominal", "extent") and result.index.margin >= 0.3
    assert beam_error_deg(result) < 0.1  # a one-beam shift would be ≈ 0.75°
