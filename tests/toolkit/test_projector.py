"""LPU models: the HLE golden values, both centrings, mirroring, per-beam lines."""

import numpy as np
import pytest

from vocalgrid.toolkit.geometry import (
    BeamLineLaserProjector,
    ParametricLaserProjector,
    Plane,
    hle_projector,
    hle_rig,
)

# HLE calibration figures (Henningson et al., MICCAI 2022; HLEDataset laser_calibration.json), typed in.
HLE_R = np.array(
    [
        [0.9763344428320264, 0.0803377387163797, 0.2007906956953314],
        [-0.0692992469357763, 0.9957031433372232, -0.06142364953751381],
        [-0.20486256396426059, 0.046055380644521096, 0.9777066184698134],
    ]
)
HLE_T = np.array([-8.314211139008027, 4.3974514523539225, -7.471011472269958])
HLE_ALPHA = 0.013108375945105851


def vocal3d_beams(rotation, alpha, nx, ny):
    """The HLE/Vocal3D rule written out independently: x outer, y inner, direction = −R·[tan, tan, −1]."""
    directions = []
    for x in range(nx):
        for y in range(ny):
            d = -rotation @ np.array([np.tan((x - nx / 2) * alpha), np.tan((y - ny / 2) * alpha), -1.0])
            directions.append(d / np.linalg.norm(d))
    return np.array(directions)


def test_hle_beams_reproduce_the_vocal3d_rule():
    origins, directions = hle_projector().beams()
    np.testing.assert_allclose(directions, vocal3d_beams(HLE_R, HLE_ALPHA, 18, 18), atol=1e-12, rtol=0)
    np.testing.assert_allclose(origins, np.broadcast_to(HLE_T, (324, 3)), atol=0)


def test_hle_golden_central_axis_and_origin():
    projector = hle_projector()
    np.testing.assert_allclose(projector.central_axis, [0.2008, -0.0614, 0.9777], atol=1e-4)
    angle_deg = np.degrees(np.arccos(projector.central_axis[2]))
    assert 12.0 < angle_deg < 12.2
    assert -7.5 < projector.origin_mm[2] < -7.4  # ≈ 7.5 mm behind the camera
    assert abs(np.linalg.norm(projector.origin_mm) - 12.0) < 0.05


def test_hle_centring_puts_beam_half_way_to_the_axis():
    # x − X/2: beam (9, 9) of an 18×18 grid lies exactly on the central axis.
    projector = hle_projector()
    _, directions = projector.beams()
    np.testing.assert_allclose(directions[projector.flat_index(9, 9)], projector.central_axis, atol=1e-15)


def test_symmetric_centring_is_symmetric_about_the_axis():
    for n in (18, 31):
        projector = ParametricLaserProjector(
            grid_shape=(n, n),
            origin_mm=np.zeros(3),
            R_cam_from_lpu=np.eye(3),
            beam_spacing_rad=0.01,
            centring="symmetric",
        )
        _, d = projector.beams()
        grid = d.reshape(n, n, 3)
        # Mirror symmetry: beam (x, y) and (X−1−x, Y−1−y) are reflections through the z axis.
        np.testing.assert_allclose(grid[:, :, :2], -grid[::-1, ::-1, :2], atol=1e-15)
        np.testing.assert_allclose(d.mean(axis=0)[:2], 0.0, atol=1e-15)
        if n % 2:
            np.testing.assert_allclose(grid[n // 2, n // 2], [0.0, 0.0, 1.0], atol=1e-15)


def test_the_two_centrings_differ_by_half_a_beam():
    kwargs = dict(
        grid_shape=(18, 18),
        origin_mm=np.zeros(3),
        R_cam_from_lpu=np.eye(3),
        beam_spacing_rad=0.01,
        mirrored=False,
    )
    hle = ParametricLaserProjector(centring="hle", **kwargs).directions_lpu()
    sym = ParametricLaserProjector(centring="symmetric", **kwargs).directions_lpu()
    np.testing.assert_allclose(np.arctan(sym[:, :2]) - np.arctan(hle[:, :2]), 0.005, atol=1e-15)


def test_hle_mirroring_moves_dots_left_and_up_with_the_index():
    rig = hle_rig()
    uv = rig.beam_hits(Plane.at_depth(50.0)).uv_px.reshape(18, 18, 2)
    assert np.all(np.diff(uv[:, :, 0], axis=0) < 0)  # +x index → dot moves left
    assert np.all(np.diff(uv[:, :, 1], axis=1) < 0)  # +y index → dot moves up


def test_non_mirrored_grid_equals_mirrored_grid_turned_half_a_turn():
    flipped = ParametricLaserProjector(
        grid_shape=(18, 18), origin_mm=HLE_T, R_cam_from_lpu=HLE_R @ np.diag([-1.0, -1.0, 1.0]),
        beam_spacing_rad=HLE_ALPHA, mirrored=False,
    )
    np.testing.assert_allclose(flipped.beams()[1], hle_projector().beams()[1], atol=1e-15)


def test_flat_index_order_and_inverse():
    projector = ParametricLaserProjector(
        grid_shape=(4, 3), origin_mm=np.zeros(3), R_cam_from_lpu=np.eye(3), beam_spacing_rad=0.01
    )
    xy = projector.grid_xy()
    assert xy.tolist()[:4] == [[0, 0], [0, 1], [0, 2], [1, 0]]
    assert np.all(projector.flat_index(xy[:, 0], xy[:, 1]) == np.arange(12))
    x, y = projector.grid_index(np.arange(12))
    assert np.all(x * 3 + y == np.arange(12))


def test_beam_line_model_round_trip():
    lines = hle_projector().to_beam_lines()
    np.testing.assert_allclose(lines.beams()[1], hle_projector().beams()[1], atol=0)
    assert lines.origins_mm.flags.writeable is False
    with pytest.raises(ValueError):
        lines.origins_mm[0, 0] = 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(R_cam_from_lpu=np.diag([1.0, 1.0, 1.01])), "orthonormal"),
        (dict(R_cam_from_lpu=np.diag([1.0, 1.0, -1.0])), "reflection"),
        (dict(beam_spacing_rad=-0.01), "beam_spacing_rad"),
        (dict(beam_spacing_rad=float("nan")), "beam_spacing_rad"),
        (dict(origin_mm=[0.0, np.nan, 0.0]), "origin_mm"),
        (dict(origin_mm=[0.0, 0.0]), "origin_mm"),
        (dict(centring="middle"), "centring"),
        (dict(grid_shape=(18, 0)), "grid_shape"),
        (dict(grid_shape=(18.5, 18)), "grid_shape"),
    ],
)
def test_invalid_parametric_projectors_name_the_field(kwargs, match):
    base = dict(grid_shape=(18, 18), origin_mm=np.zeros(3), R_cam_from_lpu=np.eye(3), beam_spacing_rad=0.01)
    with pytest.raises(ValueError, match=match):
        ParametricLaserProjector(**(base | kwargs))


def test_beam_lines_reject_non_unit_directions_and_wrong_counts():
    origins, directions = hle_projector().beams()
    with pytest.raises(ValueError, match=r"directions\[3\]"):
        bad = directions.copy()
        bad[3] *= 2
        BeamLineLaserProjector(grid_shape=(18, 18), origins_mm=origins, directions=bad)
    with pytest.raises(ValueError, match="origins_mm"):
        BeamLineLaserProjector(grid_shape=(18, 17), origins_mm=origins, directions=directions)
