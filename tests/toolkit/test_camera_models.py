"""The camera's distortion models (opencv5, opencv8, fisheye): projection against OpenCV's own functions, an
exact inverse, validation, and the code that uses the camera (triangulation, the ray table) working with
each."""

import cv2
import numpy as np
import pytest

from vocalgrid.toolkit.geometry import (
    DISTORTION_MODELS,
    Camera,
    distort_normalized,
    hle_rig,
    max_valid_radius,
    triangulate,
    undistort_normalized,
)
from vocalgrid.toolkit.tracking.rays import RayTable

WIDE = dict(fx_px=300.0, fy_px=303.0, cx_px=322.4, cy_px=236.9, width_px=640, height_px=480)
CAMERAS = {
    "opencv5": Camera(**WIDE, distortion=(-0.18, 0.03, 6e-4, -4e-4, -0.002)),
    "opencv8": Camera(
        **WIDE, distortion=(0.35, -0.04, 1.1e-3, -7e-4, 0.008, 0.66, 0.07, 0.002), distortion_model="opencv8"
    ),
    "fisheye": Camera(**WIDE, distortion=(0.041, -0.012, 0.0035, -0.0007), distortion_model="fisheye"),
}


def opencv_project(camera: Camera, xyz: np.ndarray) -> np.ndarray:
    if camera.is_fisheye:
        uv, _ = cv2.fisheye.projectPoints(
            xyz.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.distortion_coefficients
        )
    else:
        uv, _ = cv2.projectPoints(
            xyz.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.distortion_coefficients
        )
    return uv.reshape(-1, 2)


def whole_image(camera: Camera, step: float = 4.0) -> np.ndarray:
    u, v = np.meshgrid(np.arange(-0.5, camera.width_px, step), np.arange(-0.5, camera.height_px, step))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_projection_matches_opencv(model):
    camera = CAMERAS[model]
    rays = camera.unproject(whole_image(camera, 16.0))
    depth = np.random.default_rng(3).uniform(20.0, 90.0, len(rays))[:, None]
    xyz = rays / rays[:, 2:3] * depth  # every part of the image, corners included
    np.testing.assert_allclose(camera.project(xyz), opencv_project(camera, xyz), atol=1e-9, rtol=0)


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_unprojection_inverts_projection_to_1e9_px_over_the_whole_image(model):
    camera = CAMERAS[model]
    uv = whole_image(camera)
    rays = camera.unproject(uv)
    assert np.all(np.isfinite(rays)) and np.all(rays[:, 2] > 0)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-15)
    assert np.abs(camera.project(rays * 55.0) - uv).max() <= 1e-9


@pytest.mark.parametrize("model", ["opencv5", "opencv8"])
def test_unprojection_is_more_precise_than_opencvs_iterative_inverse(model):
    """OpenCV's undistortPoints (its default iterations) is visibly off at the edge of these wide lenses; ours
    is not."""
    camera = CAMERAS[model]
    uv = whole_image(camera, 32.0)
    ours = camera.unproject(uv)
    ours_xy = ours[:, :2] / ours[:, 2:3]
    theirs = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.distortion_coefficients).reshape(
        -1, 2
    )
    theirs_px = camera.project(np.c_[theirs, np.ones(len(theirs))])
    ours_px = camera.project(np.c_[ours_xy, np.ones(len(ours_xy))])
    assert np.nanmax(np.abs(ours_px - uv)) <= 1e-9
    assert np.nanmax(np.abs(theirs_px - uv)) > 1e-6  # the reason for our own Newton inverse


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_triangulation_works_unchanged_with_each_model(model):
    camera = CAMERAS[model]
    origins, directions = hle_rig().beams()
    s = np.random.default_rng(5).uniform(45.0, 85.0, len(origins))
    xyz = origins + s[:, None] * directions
    uv = camera.project(xyz)
    seen = camera.contains(uv)
    assert seen.sum() > 200
    result = triangulate(camera, uv[seen], origins[seen], directions[seen])
    assert result.valid.all()
    assert np.abs(result.xyz_mm - xyz[seen]).max() <= 1e-9


def test_the_default_and_the_coefficient_counts():
    assert Camera(fx_px=500.0, fy_px=500.0, cx_px=128.0, cy_px=256.0).distortion == (0.0,) * 5
    assert (
        Camera(fx_px=500.0, fy_px=500.0, cx_px=128.0, cy_px=256.0, distortion_model="fisheye").distortion
        == (0.0,) * 4
    )
    for model, camera in CAMERAS.items():
        assert camera.distortion_model == model and camera.distortion_names == DISTORTION_MODELS[model]
        assert camera.distortion_coefficients.shape == (len(DISTORTION_MODELS[model]),)
    assert (
        Camera.from_matrix(CAMERAS["opencv8"].K, CAMERAS["opencv8"].distortion, image_size_px=(640, 480))
        == CAMERAS["opencv8"]
    )
    with pytest.raises(ValueError, match="opencv5 model has 5 coefficients.*got 8.*opencv8"):
        Camera(**WIDE, distortion=CAMERAS["opencv8"].distortion)
    with pytest.raises(ValueError, match="fisheye model has 4"):
        Camera(**WIDE, distortion=(0.1, 0.0, 0.0, 0.0, 0.0), distortion_model="fisheye")
    with pytest.raises(ValueError, match="distortion_model must be one of"):
        Camera(**WIDE, distortion_model="kannala-brandt")
    with pytest.raises(ValueError, match="k6 = 2e"):
        Camera(**WIDE, distortion=(0, 0, 0, 0, 0, 0, 0, 2e7), distortion_model="opencv8")


def test_a_pure_equidistant_fisheye_is_not_a_pinhole():
    camera = Camera(**WIDE, distortion_model="fisheye")  # zero coefficients: r = f·θ
    xyz = np.array([[1.0, 0.0, 1.0]])  # 45° off axis
    np.testing.assert_allclose(
        camera.project(xyz), [[WIDE["cx_px"] + WIDE["fx_px"] * np.pi / 4, WIDE["cy_px"]]], atol=1e-12
    )
    np.testing.assert_allclose(camera.unproject(camera.project(xyz)), xyz / np.sqrt(2.0), atol=1e-15)


def test_a_fisheye_that_folds_back_reports_nan_beyond_the_fold():
    camera = Camera(**WIDE, distortion=(-0.3, 0.0, 0.0, 0.0), distortion_model="fisheye")
    theta_max = np.sqrt(1 / 0.9)  # dθd/dθ = 1 − 0.9 θ² turns negative
    r_max = max_valid_radius(camera.distortion_coefficients, model="fisheye")
    np.testing.assert_allclose(r_max, np.tan(theta_max), rtol=2e-3)
    inside, beyond = np.tan(theta_max - 0.05), np.tan(theta_max + 0.05)
    uv = camera.project(np.array([[inside, 0.0, 1.0], [beyond, 0.0, 1.0]]))
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1]))
    far = camera.normalized_to_pixels(np.array([[1.2 * theta_max, 0.0]]))  # past the largest θd: no inverse
    assert np.all(np.isnan(camera.unproject(far)))


def test_the_module_functions_take_the_model():
    xy = np.random.default_rng(2).uniform(-0.9, 0.9, (300, 2))
    for model, camera in CAMERAS.items():
        d = camera.distortion_coefficients
        np.testing.assert_allclose(
            undistort_normalized(distort_normalized(xy, d, model=model), d, model=model), xy, atol=1e-13
        )
    with pytest.raises(ValueError, match="give model="):
        distort_normalized(xy, CAMERAS["fisheye"].distortion_coefficients)  # four numbers are ambiguous


@pytest.mark.parametrize("model", ["opencv8", "fisheye"])
def test_the_ray_table_projects_and_unprojects_through_the_model(model):
    camera = CAMERAS[model]
    table = RayTable(camera)
    uv = np.random.default_rng(4).uniform(
        (0.0, 0.0), (camera.width_px - 1.0, camera.height_px - 1.0), (200, 2)
    )
    rays = camera.unproject(uv)
    xyz = rays * 40.0
    pu, pv = table.project_xy(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    np.testing.assert_allclose(np.c_[pu, pv], uv, atol=1e-9)
    table_xy = table.normalized(
        uv
    )  # bilinear between the pixels' exact inverses: a few thousandths of a pixel on so wide a lens
    assert np.abs(camera.project(np.c_[table_xy, np.ones(len(uv))]) - uv).max() <= 0.02
