"""Rig geometry: plane hits on any plane, epipolar segments, the HLE grid facts."""

import numpy as np
import pytest

from vocalgrid.toolkit.geometry import Plane, Rig, hle_rig


def test_hits_on_a_tilted_plane_lie_on_the_plane_and_on_their_beams():
    rig = hle_rig()
    normal = np.array([0.3, -0.2, 1.0])
    plane = Plane(point_mm=np.array([1.0, 2.0, 60.0]), normal=normal)
    hits = rig.beam_hits(plane)
    origins, directions = rig.beams()
    np.testing.assert_allclose((hits.xyz_mm - plane.point_mm) @ plane.normal, 0.0, atol=1e-10)
    offsets = hits.xyz_mm - origins
    np.testing.assert_allclose(np.cross(offsets, directions), 0.0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("ij,ij->i", offsets, directions), hits.range_mm, atol=1e-10)
    assert hits.in_front.all()
    np.testing.assert_allclose(hits.uv_px, rig.camera.project(hits.xyz_mm), atol=0)


def test_a_plane_behind_the_lpu_is_not_hit():
    hits = hle_rig().beam_hits(Plane.at_depth(-20.0))
    assert not hits.in_front.any() and not hits.inside.any()
    assert np.isnan(hits.uv_px).all()


def test_hle_grid_facts_at_50_and_80_mm():
    rig = hle_rig()
    at50, at80 = rig.footprint(50.0), rig.footprint(80.0)
    assert 240 <= at50.n_inside <= 260  # "about 250 of 324 dots fall inside the frame"
    assert 185 <= at80.n_inside <= 205
    assert 9.0 < at50.spacing_x_px < 10.0 and 9.0 < at50.spacing_y_px < 10.0
    assert at50.u_range_px[1] > 255.0  # clipped at the right image border
    assert 0.7 < at50.spacing_mm < 0.85 and 1.1 < at80.spacing_mm < 1.3


def test_dots_move_1_5_to_3_px_per_mm_of_depth():
    rig = hle_rig()
    near = rig.beam_hits(Plane.at_depth(50.0))
    far = rig.beam_hits(Plane.at_depth(51.0))
    shift = np.linalg.norm(far.uv_px - near.uv_px, axis=-1)[near.inside & far.inside]
    assert 1.4 < shift.min() and shift.max() < 3.0


def test_epipolar_segments_pass_through_the_dots_at_their_depths():
    rig = hle_rig()
    segments = rig.epipolar_segments((40.0, 90.0), samples=11)
    np.testing.assert_allclose(
        segments.xyz_mm[..., 2], np.broadcast_to(segments.depth_mm, (324, 11)), atol=1e-12
    )
    for k in (0, 5, 10):
        hits = rig.beam_hits(Plane.at_depth(segments.depth_mm[k]))
        np.testing.assert_allclose(segments.uv_px[:, k], hits.uv_px, atol=1e-9)
    lengths = segments.length_px()
    assert np.all(lengths > 40) and np.all(lengths < 150)


def test_epipolar_segments_of_neighbouring_beams_overlap():
    # Labelling needs global reasoning: a mid-depth dot lies near the segments of several other beams.
    rig = hle_rig()
    segments = rig.epipolar_segments((40.0, 80.0), samples=81)
    dots = rig.beam_hits(Plane.at_depth(60.0))
    inside = np.flatnonzero(dots.inside)
    distances = np.linalg.norm(
        segments.uv_px[None, :, :, :] - dots.uv_px[inside, None, None, :], axis=-1
    ).min(axis=-1)
    ambiguity = (distances < 5.0).sum(axis=1) - 1
    assert 4 <= np.median(ambiguity) <= 14


def test_epipolar_range_is_validated():
    with pytest.raises(ValueError, match="depth_range_mm"):
        hle_rig().epipolar_segments((90.0, 40.0))
    with pytest.raises(ValueError, match="samples"):
        hle_rig().epipolar_segments((40.0, 90.0), samples=1)


def test_rig_requires_camera_and_projector_objects():
    rig = hle_rig()
    with pytest.raises(ValueError, match="Rig.camera"):
        Rig(camera="camera.json", projector=rig.projector)
    with pytest.raises(ValueError, match="Rig.projector"):
        Rig(camera=rig.camera, projector=None)
