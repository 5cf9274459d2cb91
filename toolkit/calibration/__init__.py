"""Calibration: camera intrinsics from board views, and the camera–LPU geometry from board views with the
laser grid on (parametric model and free per-beam lines).

Typical use::

    cam = calibrate_camera_from_images(images, board).camera
    result = calibrate_lpu(views, cam, board, grid_shape=(18, 18))
    result.rig                # Rig with the parametric LPU
    result.rig_beam_lines     # Rig with one free line per beam

Conventions (frames, pixels, beam indexing) are in ``docs/conventions.md``.
"""

from .boards import (
    BOARD_KINDS,
    BoardDetection,
    BoardNotFound,
    BoardSpec,
    complete_charuco_corners,
    detect_board,
    refine_corners_along_edges,
)
from .dots import DotDetection, detect_laser_dots
from .grid import AXES, LatticeIndices, index_lattice
from .intrinsics import (
    INTRINSIC_NAMES,
    CalibrationError,
    CameraCalibration,
    calibrate_camera,
    calibrate_camera_from_images,
    conditioning_warnings,
    coverage_map,
)
from .joint import BoardView, DotView, JointCalibration, refine_jointly
from .uncertainty import RigUncertainty, rig_uncertainty
from .laser_views import LaserView, ViewObservation, board_pose, observe_points, observe_view
from .grid_index import IndexHint, IndexResolution, align_views
from .beams import BeamLines, ParametricFit, common_origin, fit_beam_lines, fit_parametric
from .lpu import LaserCalibration, calibrate_lpu, calibrate_lpu_from_observations

__all__ = [
    "BOARD_KINDS",
    "BoardSpec",
    "BoardDetection",
    "BoardNotFound",
    "detect_board",
    "complete_charuco_corners",
    "refine_corners_along_edges",
    "DotDetection",
    "detect_laser_dots",
    "AXES",
    "LatticeIndices",
    "index_lattice",
    "INTRINSIC_NAMES",
    "CalibrationError",
    "CameraCalibration",
    "calibrate_camera",
    "calibrate_camera_from_images",
    "coverage_map",
    "conditioning_warnings",
    "BoardView",
    "DotView",
    "JointCalibration",
    "refine_jointly",
    "RigUncertainty",
    "rig_uncertainty",
    "LaserView",
    "IndexHint",
    "IndexResolution",
    "ViewObservation",
    "BeamLines",
    "ParametricFit",
    "LaserCalibration",
    "observe_view",
    "observe_points",
    "board_pose",
    "align_views",
    "fit_beam_lines",
    "common_origin",
    "fit_parametric",
    "calibrate_lpu",
    "calibrate_lpu_from_observations",
]
