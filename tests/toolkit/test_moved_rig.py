"""moved_rig: LPU roll and tilt, principal-point (crop) offset and baseline change of a rig."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.geometry import (
    Camera,
    ParametricLaserProjector,
    Plane,
    Rig,
    RigPerturbation,
    hle_rig,
    moved_rig,
)


def straight_rig(origin=(6.0, -2.0, 0.0)):
    """An ideal pinhole (fx = fy, no distortion) with an LPU looking along the optical axis."""
    camera = Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0, width_px=256, height_px=512)
    projector = ParametricLaserProjector(
        grid_shape=(9, 9),
        origin_mm=np.array(origin),
        R_cam_from_lpu=np.eye(3),
        beam_spacing_rad=0.01,
        centring="symmetric",
    )
    return Rig(camera=camera, projector=projector)


def fitted_turn(before, after):
    """Angle (rad, from u towards v) and centre of the 2-D rotation that best maps ``before`` onto
    ``after``."""
    ok = np.all(np.isfinite(before), axis=1) & np.all(np.isfinite(after), axis=1)
    a, b = before[ok], after[ok]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    cross = np.sum((a - ca)[:, 0] * (b - cb)[:, 1] - (a - ca)[:, 1] * (b - cb)[:, 0])
    dot = np.sum((a - ca) * (b - cb))
    return math.atan2(cross, dot), cb


def central_axis(rig):
    return rig.projector.central_axis


def test_zero_change_is_the_same_rig():
    rig = hle_rig()
    assert moved_rig(rig) is rig
    assert RigPerturbation().apply(rig) is rig and RigPerturbation().is_zero


@pytest.mark.parametrize("roll_deg", [7.0, -3.0])
def test_roll_turns_the_projected_lattice_about_its_centre(roll_deg):
    rig = straight_rig()
    plane = Plane.at_depth(60.0)
    before = rig.beam_hits(plane).uv_px
    moved = moved_rig(rig, roll_rad=math.radians(roll_deg))
    after = moved.beam_hits(plane).uv_px
    angle, centre = fitted_turn(before, after)
    assert math.degrees(angle) == pytest.approx(roll_deg, abs=1e-9)
    # the centre of the turn is the central beam's dot (beam (4, 4) of the symmetric 9 × 9 grid), which stays
    middle = rig.projector.flat_index(4, 4)
    np.testing.assert_allclose(after[middle], before[middle], atol=1e-9)
    np.testing.assert_allclose(centre, before[middle], atol=1e-9)
    # every dot keeps its distance from the centre: a pure turn
    np.testing.assert_allclose(
        np.linalg.norm(after - centre, axis=1), np.linalg.norm(before - centre, axis=1), atol=1e-9
    )
    np.testing.assert_allclose(central_axis(moved), central_axis(rig), atol=1e-12)
    np.testing.assert_array_equal(moved.projector.origin_mm, rig.projector.origin_mm)


def test_roll_of_the_hle_rig_turns_its_lattice_by_about_that_angle():
    rig = hle_rig()
    plane = Plane.at_depth(60.0)
    before = rig.beam_hits(plane).uv_px
    after = moved_rig(rig, roll_rad=math.radians(5.0)).beam_hits(plane).uv_px
    angle, _ = fitted_turn(before, after)  # the HLE LPU is 12° off the optical axis and the lens distorts
    assert math.degrees(angle) == pytest.approx(5.0, abs=0.5)


def test_tilt_turns_the_central_axis_by_the_tilt_about_the_given_axis():
    rig = hle_rig()
    phi = math.radians(30.0)
    moved = moved_rig(rig, tilt_rad=math.radians(2.0), tilt_axis_rad=phi)
    before, after = central_axis(rig), central_axis(moved)
    assert math.degrees(math.acos(np.clip(before @ after, -1, 1))) == pytest.approx(2.0, abs=1e-9)
    R = rig.projector.R_cam_from_lpu
    axis = math.cos(phi) * R[:, 0] + math.sin(phi) * R[:, 1]
    assert np.cross(before, after) / np.linalg.norm(np.cross(before, after)) @ axis == pytest.approx(
        1.0, abs=1e-9
    )
    assert np.linalg.det(moved.projector.R_cam_from_lpu) == pytest.approx(1.0, abs=1e-12)


def test_principal_offset_shifts_every_dot_by_that_many_pixels():
    rig = hle_rig()  # with its strong distortion: the shift is still exact
    moved = moved_rig(rig, principal_offset_px=(-21.5, 17.0))
    xyz = rig.beam_hits(Plane.at_depth(55.0)).xyz_mm
    shift = moved.camera.project(xyz) - rig.camera.project(xyz)
    np.testing.assert_allclose(shift, np.broadcast_to([-21.5, 17.0], shift.shape), atol=1e-9)
    for mine, theirs in zip(moved.beams(), rig.beams()):
        np.testing.assert_array_equal(mine, theirs)
    assert moved.camera.distortion == rig.camera.distortion and moved.camera.fx_px == rig.camera.fx_px


def test_baseline_change_moves_the_lpu_along_the_baseline():
    rig = hle_rig()
    moved = moved_rig(rig, baseline_change_mm=-0.8)
    assert moved.baseline_mm() == pytest.approx(rig.baseline_mm() - 0.8, abs=1e-12)
    before, after = rig.projector.origin_mm, moved.projector.origin_mm
    np.testing.assert_allclose(after / np.linalg.norm(after), before / np.linalg.norm(before), atol=1e-12)
    np.testing.assert_array_equal(moved.beams()[1], rig.beams()[1])
    with pytest.raises(ValueError, match="no baseline"):
        moved_rig(straight_rig(origin=(0.0, 0.0, 0.0)), baseline_change_mm=1.0)


def test_beam_line_lpus_move_like_parametric_ones():
    rig = hle_rig()
    lines = Rig(camera=rig.camera, projector=rig.projector.to_beam_lines())
    change = RigPerturbation(
        roll_rad=0.1,
        tilt_rad=-0.03,
        tilt_axis_rad=1.0,
        principal_offset_px=(3.0, 4.0),
        baseline_change_mm=0.5,
    )
    # the beam-line model takes its frame from the mean beam, not from R: compare where the dots land
    plane = Plane.at_depth(60.0)
    parametric = change.apply(rig).beam_hits(plane).uv_px
    free = change.apply(lines).beam_hits(plane).uv_px
    angle, _ = fitted_turn(parametric, free)
    assert abs(math.degrees(angle)) < 0.2
    assert np.nanmedian(np.linalg.norm(parametric - free, axis=1)) < 2.0
    np.testing.assert_allclose(np.linalg.norm(change.apply(lines).beams()[1], axis=1), 1.0, atol=1e-12)


def test_perturbation_round_trips_and_refuses_bad_values():
    change = RigPerturbation(
        roll_rad=0.1,
        tilt_rad=-0.02,
        tilt_axis_rad=2.0,
        principal_offset_px=(12.0, -3.5),
        baseline_change_mm=0.7,
    )
    assert RigPerturbation.from_dict(change.to_dict()) == change
    assert change.describe()["roll_deg"] == pytest.approx(math.degrees(0.1))
    assert not change.is_zero
    with pytest.raises(ValueError, match="unknown"):
        RigPerturbation.from_dict({"yaw_rad": 0.1})
    with pytest.raises(ValueError, match="finite"):
        RigPerturbation(roll_rad=float("nan"))
    with pytest.raises(ValueError, match="principal_offset_px"):
        RigPerturbation.from_dict({"principal_offset_px": [1.0]})
    with pytest.raises(ValueError, match="number"):
        RigPerturbation.from_dict({"roll_rad": "0.1"})
