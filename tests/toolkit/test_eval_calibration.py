"""Calibration metrics: the truth scores perfectly, known perturbations give known errors."""

import dataclasses
import math

import pytest
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.evaluation.calibration import calibration_errors, distortion_difference_px
from vocalgrid.toolkit.geometry import Rig, hle_rig


def test_truth_scores_perfectly():
    rig = hle_rig()
    e = calibration_errors(rig, rig)
    assert e.fx_px == e.fy_px == e.cx_px == e.cy_px == 0.0
    assert e.distortion_px == 0.0 and e.origin_mm == 0.0 and e.beam_spacing_rad == 0.0
    assert e.beam_angle_deg_max < 1e-9 and e.triangulation_rms_mm < 1e-9
    assert e.n_beams_triangulated > 200
    beam_lines = Rig(camera=rig.camera, projector=rig.projector.to_beam_lines())
    e = calibration_errors(beam_lines, rig)
    assert e.origin_mm < 1e-9 and math.isnan(e.beam_spacing_rad) and e.triangulation_rms_mm < 1e-9


def test_known_perturbations_give_known_errors():
    rig = hle_rig()
    moved = Rig(
        camera=rig.camera,
        projector=dataclasses.replace(rig.projector, origin_mm=rig.projector.origin_mm + [0.1, 0, 0]),
    )
    e = calibration_errors(moved, rig)
    assert e.origin_mm == pytest.approx(0.1) and e.beam_angle_deg_max < 1e-9
    assert (
        0.3 < e.triangulation_rms_mm < 1.5
    )  # a lateral origin shift moves the hit along the camera ray (depth gain ≈ 7)
    turn = Rotation.from_rotvec([0, 0, math.radians(0.05)]).as_matrix()
    axis = rig.projector.R_cam_from_lpu[:, 2]
    spin = Rotation.from_rotvec(axis * math.radians(0.05)).as_matrix()
    turned = Rig(
        camera=rig.camera,
        projector=dataclasses.replace(rig.projector, R_cam_from_lpu=spin @ rig.projector.R_cam_from_lpu),
    )
    e = calibration_errors(turned, rig)
    assert (
        e.beam_angle_deg_max < 0.05 * 0.2
    )  # a spin about the central axis moves the outer beams by ≤ sin(α·9·√2)·0.05°
    del turn
    wider = Rig(
        camera=rig.camera,
        projector=dataclasses.replace(rig.projector, beam_spacing_rad=rig.projector.beam_spacing_rad * 1.01),
    )
    assert calibration_errors(wider, rig).beam_spacing_rad == pytest.approx(
        0.01 * rig.projector.beam_spacing_rad
    )
    shifted = Rig(
        camera=dataclasses.replace(rig.camera, cx_px=rig.camera.cx_px + 1.0), projector=rig.projector
    )
    e = calibration_errors(shifted, rig)
    assert e.cx_px == pytest.approx(1.0) and e.distortion_px > 0


def test_distortion_difference():
    rig = hle_rig()
    cam = rig.camera
    pinhole = dataclasses.replace(cam, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    assert distortion_difference_px(cam, cam) == 0.0
    big = distortion_difference_px(pinhole, cam)
    small = distortion_difference_px(
        dataclasses.replace(cam, distortion=(cam.distortion[0] * 1.001, *cam.distortion[1:])), cam
    )
    assert big > 10 and 0 < small < 0.01 * big
    # a focal-length change alone moves no displacement difference beyond the distortion's scaling
    with pytest.raises(ValueError, match="grid shapes differ"):
        calibration_errors(
            Rig(camera=cam, projector=dataclasses.replace(rig.projector, grid_shape=(10, 10))), rig
        )
