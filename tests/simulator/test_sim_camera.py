"""Our Camera in Mitsuba: the pinhole sensor and exact distorted rays, checked against Camera.project.

Mitsuba is imported in-process through ``import_mitsuba`` (which refuses an LLVM that would abort).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vocalgrid.simulator.camera import RayCamera, perspective_sensor_dict, subpixel_offsets_px
from vocalgrid.simulator.runtime import import_mitsuba
from vocalgrid.toolkit.geometry import Camera, hle_rig

#: A small square-pixel camera with the principal point well off the image centre (non-integer too).
SMALL = Camera(fx_px=40.0, fy_px=40.0, cx_px=13.3, cy_px=27.8, width_px=32, height_px=48)


@pytest.fixture(scope="module")
def mi():
    return import_mitsuba()


def glowing_ball(mi, centre_mm, radius_mm):
    return mi.load_dict(
        {
            "type": "scene",
            "ball": {
                "type": "sphere",
                "center": [float(c) for c in centre_mm],
                "radius": float(radius_mm),
                "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}},
            },
        }
    )


def centroid_uv_px(image, col0=0, row0=0):
    rows, cols = np.mgrid[row0 : row0 + image.shape[0], col0 : col0 + image.shape[1]]
    return np.array([(image * cols).sum(), (image * rows).sum()]) / image.sum()


def sphere_image_centre_uv_px(camera, centre_mm, radius_mm):
    """Where the centre of a sphere's image lies: the image of a sphere is an ellipse that is not centred
    on the projected sphere centre off-axis (by ≈ f·tanθ·ρ², 0.07 px for the small camera's test ball).

    The cone of rays tangent to the sphere, ``(x·a)² = cos²ρ |x|²`` with ``x = (X, Y, 1)``, cuts the plane
    z = 1 in a conic; its centre solves ``Q[:2, :2] (X, Y) = −Q[:2, 2]``. Distortion is applied to that
    centre, which is exact to ≈ 0.005 px for spots of a few pixels.
    """
    centre = np.asarray(centre_mm, dtype=float)
    axis = centre / np.linalg.norm(centre)
    cos2 = 1.0 - (radius_mm / np.linalg.norm(centre)) ** 2
    q = np.outer(axis, axis) - cos2 * np.eye(3)
    xy = np.linalg.solve(q[:2, :2], -q[:2, 2])
    return camera.project(np.array([xy[0], xy[1], 1.0]))


def point_at(camera, uv_px, depth_mm):
    ray = camera.unproject(np.asarray(uv_px, dtype=float))
    return ray / ray[..., 2:3] * depth_mm


# ------------------------------------------------------------------------------------------ pinhole sensor


def test_sensor_dict_golden_values(mi):
    centred = Camera(fx_px=128.0, fy_px=128.0, cx_px=127.5, cy_px=255.5, width_px=256, height_px=512)
    sensor = perspective_sensor_dict(centred, spp=4, seed=7)
    assert sensor["fov"] == pytest.approx(90.0) and sensor["fov_axis"] == "x"
    # OpenCV's image centre (W-1)/2 is Mitsuba's film centre W/2: zero offset.
    assert sensor["principal_point_offset_x"] == 0.0 and sensor["principal_point_offset_y"] == 0.0
    assert (sensor["film"]["width"], sensor["film"]["height"]) == (256, 512)
    assert sensor["film"]["rfilter"] == {"type": "box"}
    assert sensor["sampler"] == {"type": "independent", "sample_count": 4, "seed": 7}
    small = perspective_sensor_dict(SMALL)
    assert small["principal_point_offset_x"] == pytest.approx(-(13.3 + 0.5 - 16) / 32)
    assert small["principal_point_offset_y"] == pytest.approx(-(27.8 + 0.5 - 24) / 48)


def test_sensor_axes_are_opencv_after_to_world(mi):
    to_world = np.array(perspective_sensor_dict(SMALL)["to_world"].matrix)
    # Mitsuba's sensor +X (left), +Y (up), +Z (forward) in the OpenCV frame.
    np.testing.assert_allclose(to_world[:3, :3], [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-7)
    np.testing.assert_allclose(to_world[:3, 3], 0.0, atol=1e-7)


def test_mitsuba_projects_points_where_camera_project_does(mi):
    sensor = mi.load_dict(perspective_sensor_dict(SMALL))
    rng = np.random.default_rng(3)
    uv_true = rng.uniform([-0.5, -0.5], [31.5, 47.5], size=(200, 2))
    xyz = point_at(SMALL, uv_true, 1.0) * rng.uniform(5.0, 500.0, size=(200, 1))
    np.testing.assert_allclose(SMALL.project(xyz), uv_true, atol=1e-9)
    interaction = mi.Interaction3f()
    interaction.p = mi.Point3f(*(mi.Float(xyz[:, k].astype(np.float32)) for k in range(3)))
    ds, _ = sensor.sample_direction(interaction, mi.Point2f(0.5, 0.5))
    film_xy = np.asarray(ds.uv).T  # continuous film coordinates: pixel (c, r) covers [c, c+1] x [r, r+1]
    np.testing.assert_allclose(film_xy - 0.5, uv_true, atol=1e-3)


def test_mitsuba_rays_through_pixel_centres_unproject_like_camera(mi):
    sensor = mi.load_dict(perspective_sensor_dict(SMALL))
    rows, cols = np.mgrid[0:48, 0:32].astype(float)
    uv = np.stack([cols.ravel(), rows.ravel()], axis=-1)
    film = mi.Point2f(
        mi.Float(((uv[:, 0] + 0.5) / 32).astype(np.float32)),
        mi.Float(((uv[:, 1] + 0.5) / 48).astype(np.float32)),
    )
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    directions = np.asarray(ray.d, dtype=float).T
    assert np.max(np.abs(SMALL.project(directions) - uv)) <= 1e-3
    # ... and they are the pixel-centre rays of RayCamera(spp=1), to float32 precision.
    ours = RayCamera(SMALL, spp=1).directions_cam.reshape(-1, 3)
    assert np.max(np.linalg.norm(directions - ours, axis=-1)) < 1e-6


@pytest.mark.slow
def test_render_with_the_sensor_puts_a_glowing_ball_at_camera_project(mi):
    centre = point_at(SMALL, (20.6, 12.3), 40.0)
    scene = glowing_ball(mi, centre, 2.5)  # ≈ 2.5 px radius
    sensor = mi.load_dict(perspective_sensor_dict(SMALL, spp=256, sampler="stratified"))
    image = np.asarray(
        mi.render(scene, sensor=sensor, integrator=mi.load_dict({"type": "path", "max_depth": 1}), seed=1)
    )[..., 0]
    assert image.shape == (48, 32)
    expected = sphere_image_centre_uv_px(SMALL, centre, 2.5)
    assert np.linalg.norm(expected - SMALL.project(centre)) > 0.05  # the off-axis ellipse shift is real
    np.testing.assert_allclose(centroid_uv_px(image), expected, atol=0.02)


def test_sensor_refuses_what_it_cannot_represent(mi):
    with pytest.raises(ValueError, match="square pixels"):
        perspective_sensor_dict(dataclasses.replace(SMALL, fy_px=40.1))
    distorted = dataclasses.replace(SMALL, distortion=(-0.2, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="RayCamera"):
        perspective_sensor_dict(distorted)
    assert perspective_sensor_dict(distorted, ignore_distortion=True)["type"] == "perspective"
    with pytest.raises(ValueError, match="spp"):
        perspective_sensor_dict(SMALL, spp=0)


# ------------------------------------------------------------------------------------------ distorted rays


def test_subpixel_offsets():
    np.testing.assert_array_equal(subpixel_offsets_px(1), [[0.0, 0.0]])
    np.testing.assert_allclose(
        subpixel_offsets_px(4), [[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]]
    )
    for spp in (2, 3, 5, 16, 24):
        offsets = subpixel_offsets_px(spp)
        assert offsets.shape == (spp, 2) and np.all(np.abs(offsets) < 0.5)
        assert len(np.unique(offsets, axis=0)) == spp
        np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=1e-12)
        for axis in (0, 1) if spp != 16 else ():  # lattices: each coordinate is a 1-D stratification
            np.testing.assert_allclose(
                np.sort(offsets[:, axis]), (np.arange(spp) + 0.5) / spp - 0.5, atol=1e-12
            )


def test_ray_camera_rays_reproject_exactly():
    camera = hle_rig().camera
    rays = RayCamera(camera, spp=4, window_px=(200, 440, 40, 50))
    assert rays.shape == (50, 40) and rays.uv_px.shape == (50, 40, 4, 2) and rays.valid.all()
    np.testing.assert_allclose(camera.project(rays.directions_cam), rays.uv_px, atol=1e-9)
    np.testing.assert_allclose(rays.uv_px[0, 0, 0], (200 - 0.25, 440 - 0.25))


@pytest.mark.slow
@pytest.mark.parametrize("uv_px", [(228.3, 470.6), (20.7, 15.2), (160.0, 290.4)])
def test_distorted_render_puts_a_glowing_ball_at_camera_project(mi, uv_px):
    camera = hle_rig().camera  # the real calibration: strong distortion, fx != fy
    centre = point_at(camera, uv_px, 50.0)
    scene = glowing_ball(mi, centre, 0.25)  # ≈ 3 px radius
    col0, row0 = int(round(uv_px[0])) - 10, int(round(uv_px[1])) - 10
    rays = RayCamera(camera, spp=64, window_px=(col0, row0, 21, 21))
    image = rays.render(scene, mi.load_dict({"type": "path", "max_depth": 1}), seed=0)
    assert image.shape == (21, 21) and image.dtype == np.float32
    found = centroid_uv_px(image, col0, row0)
    np.testing.assert_allclose(found, sphere_image_centre_uv_px(camera, centre, 0.25), atol=0.1)
    np.testing.assert_allclose(found, camera.project(centre), atol=0.1)
    if uv_px[1] > 400:  # near the corner the pinhole model would miss by pixels: the test is sensitive
        pinhole = dataclasses.replace(camera, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
        assert np.linalg.norm(pinhole.project(centre) - found) > 5.0


@pytest.mark.slow
def test_ray_camera_matches_the_pinhole_sensor_without_distortion(mi):
    centre = point_at(SMALL, (9.2, 30.7), 30.0)
    scene = glowing_ball(mi, centre, 2.0)
    ours = RayCamera(SMALL, spp=16).render(scene, mi.load_dict({"type": "path", "max_depth": 1}), seed=0)
    sensor = mi.load_dict(perspective_sensor_dict(SMALL, spp=16, sampler="stratified"))
    theirs = np.asarray(
        mi.render(scene, sensor=sensor, integrator=mi.load_dict({"type": "path", "max_depth": 1}), seed=0)
    )[..., 0]
    np.testing.assert_allclose(centroid_uv_px(ours), centroid_uv_px(theirs), atol=0.05)
    np.testing.assert_allclose(ours.sum(), theirs.sum(), rtol=0.05)


@pytest.mark.slow
def test_window_is_a_crop_of_the_full_render_and_seeds_are_reproducible(mi):
    scene = mi.load_dict(
        {
            "type": "scene",
            "light": {
                "type": "point",
                "position": [0.0, 0.0, 0.0],
                "intensity": {"type": "uniform", "value": 2e3},
            },
            "ball": {
                "type": "sphere",
                "center": [0.0, 0.0, 40.0],
                "radius": 12.0,
                "bsdf": {"type": "diffuse"},
            },
        }
    )
    integrator = mi.load_dict({"type": "path", "max_depth": 3})
    camera = dataclasses.replace(SMALL, distortion=(-0.3, 0.1, 0.001, -0.002, 0.0))
    full = RayCamera(camera, spp=4).render(scene, integrator, seed=5)
    again = RayCamera(camera, spp=4).render(scene, integrator, seed=5)
    assert full.tobytes() == again.tobytes()
    # Direct lighting from a point light is noise-free, so a window equals the crop of the full image.
    direct = mi.load_dict({"type": "direct"})
    full_direct = RayCamera(camera, spp=4).render(scene, direct, seed=1)
    window = RayCamera(camera, spp=4, window_px=(5, 10, 12, 20)).render(scene, direct, seed=2)
    np.testing.assert_allclose(window, full_direct[10:30, 5:17], rtol=1e-5, atol=1e-7)
    assert full_direct.mean() > 0


@pytest.mark.slow
def test_samples_outside_the_invertible_field_are_not_traced(mi):
    # k1 < 0 folds the distortion over: beyond the fold no ideal ray maps to the pixel.
    wide = Camera(
        fx_px=8.0,
        fy_px=8.0,
        cx_px=15.5,
        cy_px=15.5,
        width_px=32,
        height_px=32,
        distortion=(-0.5, 0.0, 0.0, 0.0, 0.0),
    )
    rays = RayCamera(wide, spp=1)
    assert 0 < (~rays.valid).sum() < rays.valid.size
    assert not rays.valid[0, 0, 0] and rays.valid[15, 15, 0]
    scene = mi.load_dict(
        {"type": "scene", "sky": {"type": "constant", "radiance": {"type": "uniform", "value": 1.0}}}
    )
    image = rays.render(scene, mi.load_dict({"type": "path", "max_depth": 1}), seed=0)
    np.testing.assert_array_equal(image, np.where(rays.valid[..., 0], 1.0, 0.0))


def test_ray_camera_rejects_bad_arguments():
    with pytest.raises(ValueError, match="window_px"):
        RayCamera(SMALL, window_px=(30, 0, 5, 5))
    with pytest.raises(ValueError, match="spp"):
        RayCamera(SMALL, spp=0)
    with pytest.raises(ValueError, match="camera"):
        RayCamera("not a camera")  # type: ignore[arg-type]


def test_render_rejects_a_bad_seed(mi):
    rays = RayCamera(SMALL, spp=1, window_px=(0, 0, 2, 2))
    with pytest.raises(ValueError, match="seed"):
        rays.render(None, None, seed=-1)
