"""Camera: projection against OpenCV, exact unprojection, validation."""

import cv2
import numpy as np
import pytest

from vocalgrid.toolkit.geometry import (
    Camera,
    distort_normalized,
    hle_camera,
    max_valid_radius,
    undistort_normalized,
)


def pixel_grid(camera: Camera, step: int = 8) -> np.ndarray:
    u, v = np.meshgrid(np.arange(-0.5, camera.width_px, step), np.arange(-0.5, camera.height_px, step))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def test_project_matches_opencv_with_hle_distortion():
    camera = hle_camera()
    rng = np.random.default_rng(0)
    xyz = np.column_stack([rng.uniform(-12, 12, 500), rng.uniform(-20, 20, 500), rng.uniform(35, 95, 500)])
    expected, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), camera.K, camera.distortion_coefficients)
    np.testing.assert_allclose(camera.project(xyz), expected[:, 0], atol=1e-9)


def test_unproject_is_exact_inverse_of_project_over_the_whole_image():
    camera = hle_camera()
    uv = pixel_grid(camera)
    rays = camera.unproject(uv)
    assert np.all(np.isfinite(rays))
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(camera.project(rays * 60.0), uv, atol=1e-9)


def test_project_then_unproject_recovers_the_direction():
    camera = hle_camera()
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(-10, 10, 200), rng.uniform(-15, 15, 200), rng.uniform(30, 90, 200)])
    rays = camera.unproject(camera.project(xyz))
    np.testing.assert_allclose(rays, xyz / np.linalg.norm(xyz, axis=-1, keepdims=True), atol=1e-13)


def test_undistort_inverts_tangential_and_k3_terms():
    distortion = np.array([-0.3, 0.5, 0.004, -0.006, -0.2])
    xy = np.random.default_rng(2).uniform(-0.35, 0.35, (300, 2))
    np.testing.assert_allclose(
        undistort_normalized(distort_normalized(xy, distortion), distortion), xy, atol=1e-14
    )


def test_points_behind_the_camera_project_to_nan():
    uv = hle_camera().project(np.array([[1.0, 2.0, -5.0], [0.0, 0.0, 0.0], [1.0, 1.0, 50.0]]))
    assert np.all(np.isnan(uv[:2])) and np.all(np.isfinite(uv[2]))


def test_non_invertible_distortion_reports_nan_not_garbage():
    # k1 so strongly negative that the radial map folds back: far points have no inverse.
    camera = Camera(fx_px=100.0, fy_px=100.0, cx_px=0.0, cy_px=0.0, distortion=(-2.0, 0.0, 0.0, 0.0, 0.0))
    rays = camera.unproject(np.array([[500.0, 0.0], [10.0, 0.0]]))
    assert np.all(np.isnan(rays[0])) and np.all(np.isfinite(rays[1]))
    r_max = max_valid_radius(camera.distortion_coefficients)
    np.testing.assert_allclose(r_max, 1 / np.sqrt(6), atol=1e-3)  # where 1 − 6 r² turns negative
    # beyond the fold a point would land on the image a second time: it is not imaged at all
    uv = camera.project(np.array([[0.6, 0.0, 1.0], [0.3, 0.0, 1.0]]))
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))
    assert max_valid_radius(hle_camera().distortion_coefficients) == np.inf


def test_pinhole_centre_and_image_properties():
    camera = Camera(fx_px=600.0, fy_px=610.0, cx_px=127.5, cy_px=255.5)
    np.testing.assert_allclose(camera.project(np.array([0.0, 0.0, 10.0])), [127.5, 255.5])
    assert camera.image_shape == (512, 256) and camera.image_size_px == (256, 512)
    assert camera.contains(np.array([[-0.5, -0.5], [255.5, 511.5]])).all()
    assert not camera.contains(np.array([[-0.6, 0.0], [0.0, 511.6]])).any()
    fov_h, fov_v = camera.field_of_view_rad()
    np.testing.assert_allclose(fov_h, 2 * np.arctan(128 / 600.0), rtol=1e-12)
    np.testing.assert_allclose(fov_v, 2 * np.arctan(256 / 610.0), rtol=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(fx_px=-600.0), "fx_px"),
        (dict(fy_px=0.0), "fy_px"),
        (dict(cx_px=float("nan")), "cx_px"),
        (dict(width_px=0), "width_px"),
        (dict(height_px=12.5), "height_px"),
        (dict(distortion=(0.1, 0.2)), "distortion"),
        (dict(distortion=(0.1, np.inf, 0, 0, 0)), "distortion"),
    ],
)
def test_invalid_cameras_name_the_field(kwargs, field):
    base = dict(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0)
    with pytest.raises(ValueError, match=field):
        Camera(**(base | kwargs))


def test_from_matrix_rejects_skew():
    with pytest.raises(ValueError, match="skew"):
        Camera.from_matrix(np.array([[600.0, 3.0, 128.0], [0.0, 600.0, 256.0], [0.0, 0.0, 1.0]]))
