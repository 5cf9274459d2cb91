"""Issue 13: grid index without a visible end (nominal rig), joint refinement and its covariance, the
uncertainty report, detector fallback and conditioning warnings (numpy-projected views and OpenCV's
samples)."""

import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).parent))
from calibration_synth import board_pose_facing, project_view  # noqa: E402

from vocalgrid.toolkit.calibration import (  # noqa: E402
    BoardSpec,
    BoardView,
    CalibrationError,
    DotView,
    calibrate_camera,
    calibrate_lpu_from_observations,
    detect_board,
    observe_points,
    refine_jointly,
    rig_uncertainty,
)
from vocalgrid.toolkit.evaluation.calibration import calibration_errors  # noqa: E402
from vocalgrid.toolkit.geometry import Rig, hle_rig  # noqa: E402

DATA = Path(__file__).parents[1] / "data" / "opencv"
SMALL = BoardSpec(kind="charuco", squares=(5, 8), square_mm=2.0, marker_mm=1.5)


def _small_board_views(rig, noise_px, n=14, seed=1):
    """Laser views of a board narrower than the grid: dots only on the printed pattern, no x end visible."""
    rng = np.random.default_rng(seed)
    obs, truth = [], []
    for k, depth in enumerate(np.linspace(45, 85, n)):
        R, t = board_pose_facing(rig, depth, tuple(rng.uniform(-25, 25, 2)), SMALL)
        cu, cx, du, beams = project_view(rig, SMALL, R, t, board_margin_mm=0.0, noise_px=noise_px, rng=k)
        obs.append(observe_points(f"v{k:02d}", cu, cx, du, rig.camera))
        truth.append(beams)
    return obs, truth


def _correct(result, obs, truth):
    names = [o.name for o in obs]
    return all(
        np.all(b[b >= 0] == truth[names.index(v.name)][b >= 0])
        for v, b in zip(result.views, result.beam_index)
    )


def test_no_visible_end_is_resolved_by_a_nominal_rig_and_refused_without():
    rig = hle_rig()
    obs, truth = _small_board_views(rig, 0.3)
    with pytest.raises(
        CalibrationError, match=r"no view shows an end of the dot pattern along x.*margin.*nominal rig"
    ):
        calibrate_lpu_from_observations(obs, rig.camera, rig.grid_shape)
    # a nominal rig whose LPU is mounted 0.15° and 0.5 mm off still decides, with a margin; one turned by
    # about half a beam spacing cannot
    p = rig.projector
    turn = Rotation.from_euler("xy", [0.3, -0.3], degrees=True).as_matrix()
    far = dataclasses.replace(p, R_cam_from_lpu=turn @ p.R_cam_from_lpu)
    with pytest.raises(CalibrationError, match=r"nominal rig cannot tell the offsets apart"):
        calibrate_lpu_from_observations(obs, rig.camera, rig.grid_shape, nominal=far)
    turn = Rotation.from_euler("xy", [0.15, -0.1], degrees=True).as_matrix()
    nominal = dataclasses.replace(
        p, R_cam_from_lpu=turn @ p.R_cam_from_lpu, origin_mm=p.origin_mm + [0.5, 0.0, 0.0]
    )
    result = calibrate_lpu_from_observations(obs, rig.camera, rig.grid_shape, nominal=nominal)
    assert result.index.sources[0] == "nominal" and result.index.margin > 0.3
    assert _correct(result, obs, truth)
    assert "margin" in result.index.detail and result.summary()["grid_index"]["sources"]["x"] == "nominal"


def test_noise_free_views_are_resolved_by_the_centring_convention():
    rig = hle_rig()
    obs, truth = _small_board_views(rig, 0.0, n=10)
    result = calibrate_lpu_from_observations(obs, rig.camera, rig.grid_shape)
    assert result.index.sources[0] == "centring" and _correct(result, obs, truth)


def _joint_inputs(rig, noise_px, seed=0):
    rng = np.random.default_rng(seed)
    board = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)
    corners = board.corner_xyz_mm()
    w, h = board.size_mm
    cam = rig.camera
    intr, dets = [], []
    while len(intr) < 12:
        R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        ray = cam.unproject(rng.uniform((0, 0), (cam.width_px, cam.height_px)))
        t = ray * rng.uniform(38, 60) / ray[2] - R @ np.array([w / 2, h / 2, 0.0])
        uv = cam.project(corners @ R.T + t)
        ok = cam.contains(uv)
        if ok.sum() < 12:
            continue
        from vocalgrid.toolkit.calibration import BoardDetection

        dets.append(
            BoardDetection(
                uv_px=uv[ok] + noise_px * rng.standard_normal((int(ok.sum()), 2)),
                xyz_board_mm=corners[ok],
                ids=np.nonzero(ok)[0],
            )
        )
        intr.append(None)
    camera_fit = calibrate_camera(dets, cam.image_size_px)
    obs, truth = [], []
    for k, depth in enumerate(np.linspace(40, 90, 10)):
        R, t = board_pose_facing(rig, depth, tuple(rng.uniform(-30, 30, 2)), board)
        cu, cx, du, beams = project_view(
            rig, board, R, t, board_margin_mm=30.0, noise_px=noise_px, rng=100 + k
        )
        obs.append(observe_points(f"view-{k:02d}", cu, cx, du, camera_fit.camera))
        truth.append(beams)
    lpu = calibrate_lpu_from_observations(obs, camera_fit.camera, rig.grid_shape)
    boards = [
        BoardView(
            f"cam-{i}", d.uv_px, d.xyz_board_mm, cv2.Rodrigues(camera_fit.rvecs[i])[0], camera_fit.tvecs[i]
        )
        for i, d in enumerate(dets)
    ]
    dots = [DotView(BoardView(v.name, v.corners_uv_px, v.corners_xyz_board_mm, v.R_cam_from_board,
                              v.t_cam_from_board_mm), v.dots_uv_px, b)
            for v, b in zip(lpu.views, lpu.beam_index)]  # fmt: skip
    return camera_fit, lpu, boards, dots


def test_joint_refinement_recovers_a_noise_free_rig_exactly():
    rig = hle_rig()
    camera_fit, lpu, boards, dots = _joint_inputs(rig, 0.0)
    # start from a disturbed camera and LPU: the joint problem must pull both back
    cam = dataclasses.replace(
        camera_fit.camera, cx_px=camera_fit.camera.cx_px + 1.0, fx_px=camera_fit.camera.fx_px * 1.002
    )
    start = dataclasses.replace(lpu.rig.projector, origin_mm=lpu.rig.projector.origin_mm + [0.2, -0.1, 0.3])
    joint = refine_jointly(cam, start, boards, dots, rounds=1)
    e = calibration_errors(joint.rig, rig)
    assert abs(e.fx_px) < 1e-3 and abs(e.cx_px) < 1e-3 and e.origin_mm < 1e-3 and e.beam_angle_deg_max < 1e-4
    assert e.triangulation_rms_mm < 1e-3 and joint.corner_rms_px < 1e-3


def test_joint_covariance_predicts_the_error_and_the_rigid_part():
    rig = hle_rig()
    camera_fit, lpu, boards, dots = _joint_inputs(rig, 0.2, seed=3)
    joint = refine_jointly(camera_fit.camera, lpu.rig.projector, boards, dots)
    e = calibration_errors(joint.rig, rig)
    s = joint.std_intrinsics
    assert abs(e.fx_px) < 4 * s[0] and abs(e.cx_px) < 4 * s[2] and abs(e.cy_px) < 4 * s[3]
    assert 0.1 < joint.sigma_corner_px < 0.3 and 0.1 < joint.sigma_dot_px < 0.3
    u = rig_uncertainty(joint.rig, joint.frame_covariance, [e.held_out_depth_mm])
    assert e.triangulation_rms_mm < 4 * u.triangulation_mm[0]
    assert u.triangulation_rigid_mm[0] < 0.3 * u.triangulation_mm[0]
    assert e.triangulation_rigid_rms_mm < 0.3 * e.triangulation_rms_mm + 1e-3
    assert (
        np.all(u.beam_direction_std_deg > 0)
        and u.as_dict()["expected_triangulation_rms_mm"][0] == u.triangulation_mm[0]
    )


def test_joint_weights_each_corner_group_by_its_own_noise():
    """The laser views' boards are farther and lit differently: on the rendered recordings their corners
    scatter 1.5x as much as the intrinsics views' (0.10-0.11 vs 0.065-0.07 px against the truth). Each
    group gets its own noise level; one level for both would weight the laser views' corners too much."""
    rig = hle_rig()
    camera_fit, lpu, boards, dots = _joint_inputs(rig, 0.05, seed=5)
    rng = np.random.default_rng(7)
    noisy = [DotView(dataclasses.replace(d.board, uv_px=d.board.uv_px
                                         + 0.2 * rng.standard_normal(d.board.uv_px.shape)),
                     d.dots_uv_px, d.beam_index)
             for d in dots]  # fmt: skip
    joint = refine_jointly(camera_fit.camera, lpu.rig.projector, boards, noisy)
    assert 0.04 < joint.sigma_corner_px < 0.065 and 0.17 < joint.sigma_laser_corner_px < 0.24
    assert joint.summary()["sigma_laser_corner_px"] == joint.sigma_laser_corner_px
    e = calibration_errors(joint.rig, rig)
    s = joint.std_intrinsics
    assert abs(e.fx_px) < 4 * s[0] and abs(e.cx_px) < 4 * s[2] and abs(e.cy_px) < 4 * s[3]
    pooled = refine_jointly(camera_fit.camera, lpu.rig.projector, boards, noisy, corner_groups=False)
    assert pooled.sigma_corner_px == pooled.sigma_laser_corner_px


def test_rigid_fit_forgives_a_shifted_frame():
    rig = hle_rig()
    shifted = Rig(
        camera=dataclasses.replace(rig.camera, cx_px=rig.camera.cx_px + 1.0), projector=rig.projector
    )
    e = calibration_errors(shifted, rig, held_out_tilt_deg=20.0)
    assert e.triangulation_rms_mm > 0.1 and e.triangulation_rigid_rms_mm < 0.2 * e.triangulation_rms_mm
    assert calibration_errors(rig, rig, held_out_tilt_deg=20.0).triangulation_rigid_rms_mm < 1e-9


def test_opencv_chessboard_samples_use_every_view():
    files = sorted((DATA / "chessboard").glob("*.jpg"))
    board = BoardSpec(kind="checkerboard", squares=(10, 7), square_mm=25.0)
    detections = [detect_board(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board, name=f.name) for f in files]
    assert len(files) == 13 and "classic" in {
        d.method for d in detections
    }  # left05: the sector-based detector fails
    result = calibrate_camera(detections, (640, 480), flags=cv2.CALIB_FIX_ASPECT_RATIO)
    assert result.kept.all() and result.rms_px < 0.25
    # OpenCV's 535.916 comes from a 23 × 23 px refinement window that moves 16 corners of left02/09/13 by
    # 1–5 px
    assert abs(result.camera.fx_px / 535.916 - 1) < 0.007
    assert not result.warnings


def test_opencv_charuco_tutorial_warns_that_four_views_do_not_fix_the_focal_length():
    files = sorted((DATA / "charuco").glob("*.jpg"))
    board = BoardSpec(
        kind="charuco", squares=(5, 7), square_mm=40.0, marker_mm=20.0, dictionary="DICT_6X6_250"
    )
    detections = [detect_board(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board, name=f.name) for f in files]
    result = calibrate_camera(detections, (640, 480))
    assert any("do not fix the focal length" in w and "add at least 8 views" in w for w in result.warnings)
    assert "warnings" in result.summary()


# ---------------------------------------------------------------------------------------------- issue 24


def _laser_observations(rig, camera, seed, n=10, corner_px=0.03, dot_px=0.3):
    """Laser views of the calib-hle board (precise corners, noisy dots), observed with ``camera``."""
    board = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)
    rng = np.random.default_rng(seed)
    obs = []
    for k, depth in enumerate(np.linspace(45, 85, n)):
        R, t = board_pose_facing(rig, depth, tuple(rng.uniform(-25, 25, 2)), board)
        cu, cx, du, _ = project_view(rig, board, R, t, board_margin_mm=30.0, rng=seed * 100 + k)
        obs.append(observe_points(f"view-{k:02d}", cu + corner_px * rng.standard_normal(cu.shape), cx,
                                  du + dot_px * rng.standard_normal(du.shape), camera))  # fmt: skip
    return obs


def test_without_intrinsics_views_a_good_camera_is_kept_and_the_default_is_no_worse_than_no_joint():
    """Issue 24: refining fx, fy, cx, cy from the laser views' boards alone made a good camera worse (here
    0.04 mm on the held-out plane against 0.004 mm with the camera kept); the default now keeps it."""
    from vocalgrid.toolkit.calibration.rig import refine_rig

    rig = hle_rig()
    lpu = calibrate_lpu_from_observations(
        _laser_observations(rig, rig.camera, seed=1), rig.camera, rig.grid_shape
    )
    sequential = calibration_errors(lpu.rig, rig)  # --no-joint
    default = refine_rig(lpu, rig.camera, [])
    everything = refine_rig(lpu, rig.camera, [], camera_refinement="all")  # the old default
    e, old = calibration_errors(default.rig, rig), calibration_errors(everything.rig, rig)
    assert default.free_intrinsics == () and default.camera_choice.groups == ()
    assert default.rig.camera == rig.camera  # kept as given, exactly
    assert (
        e.triangulation_rms_mm <= sequential.triangulation_rms_mm + 0.002
        and e.beam_angle_deg_median <= sequential.beam_angle_deg_median + 0.002
    )
    # the scenario is one where freeing the camera hurts
    assert old.triangulation_rms_mm > 5 * sequential.triangulation_rms_mm
    # the choice is reported: every candidate's held-out score, in the summary too
    choice = default.camera_choice
    assert choice.candidates == ("none", "focal", "centre", "focal+centre") and all(
        np.isfinite(choice.held_out)
    )
    assert "camera kept as given" in choice.detail
    summary = default.summary()
    assert (
        summary["free_intrinsics"] == []
        and summary["camera_choice"]["held_out"]["none"]["score"] == choice.held_out[0]
    )
    assert any("uncertainty table leaves out the given camera's own" in w for w in default.warnings)


def test_without_intrinsics_views_a_wrong_principal_point_is_freed_from_the_held_out_views():
    from vocalgrid.toolkit.calibration.rig import refine_rig

    rig = hle_rig()
    wrong = dataclasses.replace(rig.camera, cx_px=rig.camera.cx_px + 2.0)
    lpu = calibrate_lpu_from_observations(_laser_observations(rig, wrong, seed=1), wrong, rig.grid_shape)
    default = refine_rig(lpu, wrong, [])
    assert default.camera_choice.groups == ("centre",) and default.free_intrinsics == ("cx_px", "cy_px")
    scores = dict(zip(default.camera_choice.candidates, default.camera_choice.held_out))
    assert scores["centre"] < 0.98 * scores["none"]
    e, kept = calibration_errors(default.rig, rig), calibration_errors(lpu.rig, rig)
    assert abs(e.cx_px) < 0.5 and e.beam_angle_deg_median < 0.2 * kept.beam_angle_deg_median


def test_free_intrinsics_holds_the_rest_and_rejects_unknown_names():
    rig = hle_rig()
    camera_fit, lpu, boards, dots = _joint_inputs(rig, 0.1, seed=2)
    start = dataclasses.replace(camera_fit.camera, fx_px=camera_fit.camera.fx_px + 1.0)
    joint = refine_jointly(
        start, lpu.rig.projector, boards, dots, free_intrinsics=("cx_px", "cy_px"), rounds=1
    )
    assert (
        joint.free_intrinsics == ("cx_px", "cy_px")
        and joint.camera.fx_px == start.fx_px
        and joint.camera.distortion == start.distortion
    )
    assert joint.std_intrinsics[0] == 0 and joint.std_intrinsics[2] > 0
    with pytest.raises(ValueError, match=r"free_intrinsics: \['f_px'\] are not intrinsics"):
        refine_jointly(start, lpu.rig.projector, boards, dots, free_intrinsics=("f_px",))
