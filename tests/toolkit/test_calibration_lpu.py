"""Camera–LPU calibration from numpy-projected views (no rendering): recovery, indexing, errors."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from calibration_synth import board_pose_facing, project_view, standard_poses  # noqa: E402

from vocalgrid.toolkit.calibration import (  # noqa: E402
    BoardSpec,
    CalibrationError,
    IndexHint,
    calibrate_lpu_from_observations,
    index_lattice,
    observe_points,
)
from vocalgrid.toolkit.geometry import Rig, hle_rig  # noqa: E402

BOARD = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)


def _observations(rig, poses, *, noise_px=0.0, margin_mm=30.0, partial=()):
    observations, truth = [], []
    for k, (depth, tilt) in enumerate(poses):
        R, t = board_pose_facing(rig, depth, tilt, BOARD)
        corner_uv, corner_xyz, dot_uv, beams = project_view(
            rig, BOARD, R, t, board_margin_mm=(-3.0 if k in partial else margin_mm), noise_px=noise_px, rng=k
        )
        observations.append(observe_points(f"view-{k:03d}", corner_uv, corner_xyz, dot_uv, rig.camera))
        truth.append(beams)
    return observations, truth


def _labels_correct(result, observations, truth):
    names = [o.name for o in observations]
    right = total = 0
    for obs, index in zip(result.views, result.beam_index):
        expected = truth[names.index(obs.name)]
        ok = index >= 0
        right += int(np.sum(index[ok] == expected[ok]))
        total += int(ok.sum())
    return right, total


@pytest.fixture(scope="module")
def noise_free():
    rig = hle_rig()
    observations, truth = _observations(rig, standard_poses(12))
    return rig, observations, truth, calibrate_lpu_from_observations(observations, rig.camera, rig.grid_shape)


def test_known_rig_is_recovered_from_noise_free_views(noise_free):
    rig, observations, truth, result = noise_free
    right, total = _labels_correct(result, observations, truth)
    assert right == total and total > 2000
    p, q = result.rig.projector, rig.projector
    np.testing.assert_allclose(p.origin_mm, q.origin_mm, atol=1e-6)
    assert abs(p.beam_spacing_rad - q.beam_spacing_rad) < 1e-9
    assert p.centring == "hle" and p.mirrored
    _, d_est = result.rig.beams()
    _, d_true = rig.beams()
    assert np.max(np.linalg.norm(d_est - d_true, axis=1)) < 1e-7
    assert result.parametric.rms_mm < 1e-6
    fitted = result.lines.fitted
    assert fitted.sum() > 150
    _, d_lines = result.rig_beam_lines.beams()
    assert np.max(np.linalg.norm(d_lines[fitted] - d_true[fitted], axis=1)) < 1e-6
    assert np.nanmax(result.origin_spread_mm) < 1e-5


def test_noise_gives_errors_of_the_predicted_size():
    rig = hle_rig()
    observations, truth = _observations(rig, standard_poses(16, rng=3), noise_px=0.2)
    result = calibrate_lpu_from_observations(observations, rig.camera, rig.grid_shape)
    right, total = _labels_correct(result, observations, truth)
    assert right == total
    p = result.parametric
    err = np.abs(p.projector.origin_mm - rig.projector.origin_mm)
    assert np.all(err < 5 * p.std_origin_mm + 1e-4), (err, p.std_origin_mm)
    assert abs(p.projector.beam_spacing_rad - rig.projector.beam_spacing_rad) < 5 * p.std_beam_spacing_rad
    _, d_est = result.rig.beams()
    _, d_true = rig.beams()
    angle = np.degrees(np.arccos(np.clip(np.sum(d_est * d_true, axis=1), -1, 1)))
    assert np.median(angle) < 0.01


def test_symmetric_centring_and_other_orientation_are_found():
    hle = hle_rig()
    rotated = dataclasses.replace(hle.projector, centring="symmetric", mirrored=False)
    rig = Rig(camera=hle.camera, projector=rotated)
    observations, truth = _observations(rig, standard_poses(10, rng=5))
    # with mirrored=False the +x index moves dots right and +y down: say so with axes
    observations = [
        observe_points(o.name, *_corners(rig, k), o.dots_uv_px, rig.camera, axes=("+u", "+v"))
        for k, o in enumerate(observations)
    ]
    result = calibrate_lpu_from_observations(observations, rig.camera, rig.grid_shape)
    assert result.rig.projector.centring == "symmetric"
    _, d_est = result.rig.beams()
    _, d_true = rig.beams()
    assert np.max(np.linalg.norm(d_est - d_true, axis=1)) < 1e-7


def _corners(rig, k):
    depth, tilt = standard_poses(10, rng=5)[k]
    R, t = board_pose_facing(rig, depth, tilt, BOARD)
    corner_uv, corner_xyz, _, _ = project_view(rig, BOARD, R, t, board_margin_mm=30.0)
    return corner_uv, corner_xyz


def test_grid_indexing_with_boards_that_show_part_of_the_grid():
    rig = hle_rig()
    # views 1, 4 and 7 show only the dots on the printed pattern (the board is smaller than the grid there)
    observations, truth = _observations(rig, standard_poses(10, rng=7), partial=(1, 4, 7))
    partial_dots = [int(o.lattice.assigned.sum()) for o in observations]
    assert min(partial_dots[i] for i in (1, 4, 7)) < 0.8 * max(partial_dots)
    result = calibrate_lpu_from_observations(observations, rig.camera, rig.grid_shape)
    right, total = _labels_correct(result, observations, truth)
    assert right == total
    assert len(result.views) == 10


def test_lattice_indices_are_relative_and_oriented():
    rig = hle_rig()
    R, t = board_pose_facing(rig, 60.0, (10.0, -15.0), BOARD)
    _, _, dot_uv, beams = project_view(rig, BOARD, R, t, board_margin_mm=30.0)
    rays = rig.camera.unproject(dot_uv)
    lattice = index_lattice(rays[:, :2] / rays[:, 2:3])
    x, y = rig.projector.grid_index(beams)
    assert lattice.assigned.all()
    offset = np.stack([x, y], axis=1) - lattice.ij
    assert np.all(offset == offset[0])  # +i = +x (left), +j = +y (up) in the HLE rig
    assert np.nanmax(lattice.residual) < 0.1


def test_hint_fixes_the_absolute_index(noise_free):
    rig, observations, truth, _ = noise_free
    first = observations[0]
    uv = first.dots_uv_px[5]
    beam = int(truth[0][5])
    x, y = rig.projector.grid_index(beam)
    result = calibrate_lpu_from_observations(
        observations, rig.camera, rig.grid_shape, hint=IndexHint(first.name, tuple(uv), (int(x), int(y)))
    )
    right, total = _labels_correct(result, observations, truth)
    assert right == total
    # a hint one beam off shifts every label by one
    off = calibrate_lpu_from_observations(
        observations, rig.camera, rig.grid_shape, hint=IndexHint(first.name, tuple(uv), (int(x) - 1, int(y)))
    )
    right, total = _labels_correct(off, observations, truth)
    assert right == 0


def test_too_few_views_is_a_clear_error(noise_free):
    rig, observations, _, _ = noise_free
    with pytest.raises(CalibrationError, match="at least 3 views"):
        calibrate_lpu_from_observations(observations[:2], rig.camera, rig.grid_shape)


def test_grid_not_found_names_the_view(noise_free):
    rig, observations, _, _ = noise_free
    first = observations[0]
    corners_uv = rig.camera.project(
        BOARD.corner_xyz_mm() @ first.R_cam_from_board.T + first.t_cam_from_board_mm
    )
    with pytest.raises(CalibrationError, match="view-x: laser grid not found"):
        observe_points("view-x", corners_uv, BOARD.corner_xyz_mm(), first.dots_uv_px[:5], rig.camera)
    scattered = np.random.default_rng(0).uniform((0, 0), (256, 512), (40, 2))
    with pytest.raises(CalibrationError, match="view-y: laser grid not found"):
        observe_points("view-y", corners_uv, BOARD.corner_xyz_mm(), scattered, rig.camera)


def test_wrong_grid_size_is_reported(noise_free):
    rig, observations, _, _ = noise_free
    with pytest.raises(CalibrationError, match="more than the grid's"):
        calibrate_lpu_from_observations(observations, rig.camera, (12, 12))


def test_a_view_with_dots_in_the_next_row_shows_no_end_there(noise_free):
    # _absolute_offset leaves out rows with fewer than 5 % of the fullest one's dots; the row it then takes as
    # the pattern's last is not the end in a view that holds dots beyond it (calib-hle: column x = 1 was seen
    # in one view only, 16 dots, and with the board's corners up to the image edge that view counted as
    # showing the end at x = 2, against the other end: 'both ends seen ... wrong grid size?')
    from vocalgrid.toolkit.calibration.grid_index import _edge_evidence

    rig, observations, _, _ = noise_free
    for obs in observations:
        labels = obs.lattice.ij[obs.lattice.assigned]
        for axis in (0, 1):
            for end in (-1, 1):
                last = labels[:, axis].min() if end < 0 else labels[:, axis].max()
                inner = last - end  # the row before this view's last one: dots lie beyond it
                assert np.sum(labels[:, axis] == last) >= 3
                assert not _edge_evidence(obs, np.zeros(2, np.int64), rig.camera, axis, end, int(inner))
