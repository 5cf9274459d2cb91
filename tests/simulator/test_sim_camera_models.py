"""The simulator renders through every camera distortion model: a tiny laser frame through a fisheye camera
puts each dot where ``Camera.project`` of the beam's hit says (the ground truth the simulator writes)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from vocalgrid.simulator.camera import RayCamera, perspective_sensor_dict
from vocalgrid.simulator.laser import build_laser_emitter, render_laser_image
from vocalgrid.simulator.runtime import import_mitsuba
from vocalgrid.toolkit.geometry import Camera, ParametricLaserProjector, Plane, Rig

#: A tiny, wide fisheye camera (about 110° across 96 px): far from any pinhole.
FISHEYE = Camera(fx_px=50.0, fy_px=50.0, cx_px=47.3, cy_px=48.6, width_px=96, height_px=96,
                 distortion=(0.05, -0.02, 0.004, -0.001), distortion_model="fisheye")  # fmt: skip
#: A 5 × 5 grid, 13° between beams, from beside the lens: dots ≈ 10 px apart reaching 30° off axis (wide
#: beams, ≈ 1.7 px across, so that a centroid finds the centre of each to a few hundredths of a pixel).
PROJECTOR = ParametricLaserProjector(
    grid_shape=(5, 5),
    origin_mm=np.array([4.0, -3.0, 0.0]),
    R_cam_from_lpu=np.eye(3),
    beam_spacing_rad=np.radians(13.0),
    centring="symmetric",
)


@pytest.fixture(scope="module")
def mi():
    return import_mitsuba()


def plane_shape(mi, depth_mm, half_size_mm=200.0):
    matrix = np.diag([half_size_mm, half_size_mm, 1.0, 1.0])
    matrix[2, 3] = depth_mm
    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f(matrix.tolist()),
        "bsdf": {
            "type": "twosided",
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.5}},
        },
    }


def refined_centroid(image, start_uv_px, *, sigma_px=1.2, radius_px=4, iterations=30):
    """Iterated Gaussian-weighted intensity centroid from ``start_uv_px`` (it walks to the spot's centre)."""
    c = np.asarray(start_uv_px, dtype=float)
    for _ in range(iterations):
        u0, v0 = int(round(c[0])), int(round(c[1]))
        vv, uu = np.mgrid[v0 - radius_px : v0 + radius_px + 1, u0 - radius_px : u0 + radius_px + 1]
        weight = image[vv, uu] * np.exp(-((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / (2 * sigma_px**2))
        c = np.array([(weight * uu).sum(), (weight * vv).sum()]) / weight.sum()
    return c


def test_the_pinhole_sensor_refuses_a_fisheye_camera_even_without_coefficients(mi):
    with pytest.raises(ValueError, match="fisheye"):
        perspective_sensor_dict(
            Camera(
                fx_px=50.0,
                fy_px=50.0,
                cx_px=47.5,
                cy_px=47.5,
                width_px=96,
                height_px=96,
                distortion_model="fisheye",
            )
        )


@pytest.mark.slow
def test_a_fisheye_frame_puts_every_dot_at_the_cameras_projection_of_its_hit(mi):
    rig = Rig(camera=FISHEYE, projector=PROJECTOR)
    plane = Plane.at_depth(40.0)
    truth = rig.beam_hits(plane).uv_px.reshape(-1, 2)  # what the simulator writes as gt/beam_uv_px
    assert np.all(FISHEYE.contains(truth, margin_px=4.0))
    scene = mi.load_dict(
        {
            "type": "scene",
            "laser": build_laser_emitter(PROJECTOR, beam_fwhm_mm=1.4),
            "plane": plane_shape(mi, 40.0),
        }
    )
    image = np.asarray(render_laser_image(scene, RayCamera(FISHEYE, spp=16)), dtype=float)
    peaks = (image == ndimage.maximum_filter(image, size=3)) & (image > 0.2 * image.max())
    assert peaks.sum() == len(truth)  # one spot per beam, none elsewhere
    start = np.argwhere(peaks)[:, ::-1].astype(float)  # (u, v) of each peak pixel
    found = np.array([refined_centroid(image, uv) for uv in start])
    distance = np.linalg.norm(truth[:, None] - found[None], axis=-1).min(axis=1)
    assert distance.max() < 0.08, distance.max()
    # the same dots through the pinhole part of the camera would lie pixels away off axis: the test sees the
    # model
    pinhole = Camera(fx_px=50.0, fy_px=50.0, cx_px=47.3, cy_px=48.6, width_px=96, height_px=96)
    off = np.linalg.norm(pinhole.project(rig.beam_hits(plane).xyz_mm.reshape(-1, 3)) - truth, axis=-1)
    assert off.max() > 3.0
