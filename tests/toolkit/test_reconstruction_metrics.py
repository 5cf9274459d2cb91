"""Surface metrics: the truth scores 0 mm, a known offset scores the known distance."""

import numpy as np
import pytest
from vocalgrid.toolkit.evaluation.reconstruction import (
    measurement_errors,
    point_to_mesh_distance,
    point_triangle_distance,
    supported,
    surface_errors,
    triangulation_errors_by_depth,
    visible_vertices,
)
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import grid_faces


def _sheet(n=30, z=50.0):
    x, y = np.meshgrid(np.linspace(-3, 3, n), np.linspace(-4, 4, n), indexing="ij")
    vertices = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=-1)
    return vertices, grid_faces(n, n, side=1, wrap_u=False)


def test_point_triangle_distance_regions():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    points = np.array([[0.2, 0.2, 0.5], [-1.0, -1.0, 0.0], [0.5, -2.0, 0.0], [1.0, 1.0, 0.0]])
    expected = [0.5, np.sqrt(2), 2.0, np.sqrt(2) / 2]
    np.testing.assert_allclose(point_triangle_distance(points, a, b, c), expected, atol=1e-12)


def test_ground_truth_as_prediction_scores_zero():
    vertices, faces = _sheet()
    errors = surface_errors(vertices, faces, vertices, faces)
    summary = errors.summary()
    for key in ("mean_mm", "median_mm", "p95_mm", "hausdorff_mm", "chamfer_mm"):
        assert summary[key] == pytest.approx(0.0, abs=1e-12)


def test_known_offset_gives_known_distance():
    vertices, faces = _sheet()
    moved = vertices + np.array([0.0, 0.0, 0.2])
    inner = (np.abs(vertices[:, 0]) < 2.5) & (np.abs(vertices[:, 1]) < 3.5)  # away from the sheet's rim
    errors = surface_errors(moved, faces, vertices, faces, pred_mask=inner, gt_mask=inner)
    assert errors.mean_mm == pytest.approx(0.2, abs=1e-9)
    assert errors.hausdorff_mm == pytest.approx(0.2, abs=1e-9)
    assert errors.chamfer_mm == pytest.approx(0.4, abs=1e-9)  # the sum of both one-sided means


def test_point_to_mesh_between_vertices_is_exact():
    vertices, faces = _sheet(n=5)
    points = np.array([[0.1, 0.3, 50.7], [0.77, -1.3, 49.9]])
    np.testing.assert_allclose(point_to_mesh_distance(points, vertices, faces), [0.7, 0.1], atol=1e-12)


def test_visibility_and_support():
    camera = hle_rig().camera
    vertices, _ = _sheet(n=10)
    depth = np.full(camera.image_shape, 50.0)
    assert visible_vertices(vertices, camera.project, depth).all()
    assert not visible_vertices(vertices + [0, 0, 1.0], camera.project, depth).any()  # hidden behind
    dots = vertices[:3]
    inside = supported(vertices, dots, 0.01)
    assert inside.sum() == 3


def test_triangulation_errors_by_depth_bins():
    truth = np.array([[0, 0, 42.0], [0, 0, 47.0], [0, 0, 51.0], [np.nan, 0, 0]])
    pred = truth + np.array([[0, 0, 0.1], [0, 0.2, 0], [0.3, 0, 0], [0, 0, 0]])
    rows = triangulation_errors_by_depth(pred, truth, bin_mm=5.0)
    assert [r["n"] for r in rows] == [1, 1, 1, 3]
    np.testing.assert_allclose([r["mean_mm"] for r in rows[:3]], [0.1, 0.2, 0.3])
    assert rows[-1]["max_mm"] == pytest.approx(0.3)
    assert triangulation_errors_by_depth(truth, truth)[-1]["max_mm"] == 0.0


def test_measurement_errors_wrap_phases():
    errors = measurement_errors({"a_mm": 1.0, "p_rad": 3.1, "only_pred": 2.0}, {"a_mm": 0.75, "p_rad": -3.1})
    assert errors["a_mm"] == pytest.approx(0.25)
    assert errors["p_rad"] == pytest.approx(2 * np.pi - 6.2)
    assert "only_pred" not in errors


def test_visible_surface_errors_of_a_plane_offset_by_a_known_distance():
    from vocalgrid.toolkit.evaluation.reconstruction import visible_surface_errors

    camera = hle_rig().camera
    height, width = camera.image_shape
    rows, cols = np.mgrid[0:height, 0:width]
    rays = camera.unproject(np.stack([cols.ravel(), rows.ravel()], axis=-1).astype(float))
    xyz = rays * (50.0 / rays[:, 2:3])
    fold = ((np.abs(xyz[:, 0]) < 2.0) & (np.abs(xyz[:, 1]) < 3.0)).reshape(height, width)
    gap = ((np.abs(xyz[:, 0] - 2.1) < 0.1) & (np.abs(xyz[:, 1]) < 3.0)).reshape(height, width)
    labels = np.where(fold, 2, np.where(gap, 1, 0))
    depth = np.where(fold, 50.0, np.nan)
    vertices, faces = _sheet(n=40, z=50.2)
    dots = camera.project(np.array([[0.0, 0.0, 50.0], [0.5, 0.5, 50.0]]))
    errors = visible_surface_errors(
        vertices, faces, depth, labels, 2, camera.unproject, glottis_code=1, dots_uv_px=dots
    )
    assert errors.distance_mm.size == fold.sum()
    np.testing.assert_allclose(errors.distance_mm, 0.2, atol=1e-9)
    summary = errors.summary()
    assert summary["mean_mm"] == pytest.approx(0.2) and summary["medial_band"]["n"] > 0
    # the band is the strip next to the gap; far pixels are most of the plane
    assert errors.medial_band.sum() < 0.2 * fold.sum()
    assert 0.5 < summary["far_from_dots"]["fraction"] < 1.0
