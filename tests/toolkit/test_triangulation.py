"""Triangulation of (pixel, beam) pairs."""

import numpy as np
import pytest

from vocalgrid.toolkit.geometry import Camera, Plane, closest_points_between_lines, hle_rig, triangulate


def random_surface_hits(rig, rng, count=2000):
    """Beam hits on random tilted planes at 40–90 mm: (xyz_mm, beam index)."""
    beams = rng.integers(0, rig.projector.n_beams, count)
    origins, directions = rig.beams()
    depth = rng.uniform(40, 90, count)
    s = (depth - origins[beams, 2]) / directions[beams, 2]
    return origins[beams] + s[:, None] * directions[beams], beams


@pytest.mark.parametrize("point", ["beam", "midpoint"])
def test_noise_free_pairs_triangulate_back_to_the_hit(point):
    rig = hle_rig()
    xyz, beams = random_surface_hits(rig, np.random.default_rng(3))
    result = rig.triangulate(rig.camera.project(xyz), beams, point=point)
    assert result.valid.all()
    np.testing.assert_allclose(result.xyz_mm, xyz, atol=1e-9, rtol=0)
    assert result.gap_mm.max() < 1e-9
    assert result.residual_px.max() < 1e-8


def test_pixel_noise_moves_the_point_along_the_beam_and_opens_a_gap():
    rig = hle_rig()
    xyz = rig.beam_hits(Plane.at_depth(60.0)).xyz_mm
    beams = np.arange(rig.projector.n_beams)
    uv = rig.camera.project(xyz) + np.array([1.0, 0.0])
    on_beam = rig.triangulate(uv, beams, point="beam")
    midpoint = rig.triangulate(uv, beams, point="midpoint")
    origins, directions = rig.beams()
    offsets = on_beam.xyz_mm - origins
    np.testing.assert_allclose(np.cross(offsets, directions), 0.0, atol=1e-9)  # still on the beam
    assert np.all(on_beam.gap_mm > 0.005) and np.all(on_beam.gap_mm < 0.2)
    np.testing.assert_allclose(
        np.linalg.norm(midpoint.xyz_mm - on_beam.xyz_mm, axis=-1), on_beam.gap_mm / 2, rtol=1e-9
    )
    # one pixel is about 0.3–1.1 mm of depth at 60 mm
    depth_error = np.abs(on_beam.xyz_mm[:, 2] - 60.0)
    assert 0.2 < np.median(depth_error) < 1.2


def test_limits_mark_pairs_invalid_but_keep_their_values():
    rig = hle_rig()
    xyz = rig.beam_hits(Plane.at_depth(60.0)).xyz_mm[:10]
    uv = rig.camera.project(xyz)
    uv[5] += 3.0
    result = rig.triangulate(uv, np.arange(10), max_gap_mm=0.05, max_residual_px=10.0)
    assert result.valid.tolist() == [True] * 5 + [False] + [True] * 4
    assert np.isfinite(result.xyz_mm[5]).all() and result.gap_mm[5] > 0.05


def test_degenerate_pairs_are_invalid():
    camera = Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0)
    uv = np.array([[128.0, 256.0], [128.0, 256.0], [np.nan, 3.0], [200.0, 256.0]])
    origins = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [50.0, 0.0, 0.0]])
    directions = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    result = triangulate(camera, uv, origins, directions)
    # parallel lines (0 and 1), NaN pixel (2), intersection behind the beam origin (3)
    assert result.valid.tolist() == [False, False, False, False]


def test_closest_points_of_skew_lines():
    s_a, s_b, pa, pb = closest_points_between_lines(
        np.array([[0.0, 0.0, 0.0]]),
        np.array([[1.0, 0.0, 0.0]]),
        np.array([[0.0, 1.0, 2.0]]),
        np.array([[0.0, 0.0, 1.0]]),
    )
    np.testing.assert_allclose(pa, [[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(pb, [[0.0, 1.0, 0.0]])
    np.testing.assert_allclose([s_a[0], s_b[0]], [0.0, -2.0])


def test_mismatched_inputs_and_labels_are_rejected():
    rig = hle_rig()
    with pytest.raises(ValueError, match="same length"):
        triangulate(rig.camera, np.zeros((3, 2)), np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="beam_index"):
        rig.triangulate(np.zeros((1, 2)), np.array([324]))
    with pytest.raises(ValueError, match="beam_index"):
        rig.triangulate(np.zeros((1, 2)), np.array([1.5]))
