"""The whole rig in one call: camera intrinsics from board images, the LPU from laser views, and their joint
refinement with its uncertainty (what ``vocalgrid calibrate rig`` and :func:`vocalgrid.calibrate_rig` run).

:func:`refine_rig` is the second half on its own, for a camera that is already calibrated (``vocalgrid
calibrate laser``): with intrinsics views the camera, every board pose and the LPU are refined together;
without them only the camera parameters that the laser views fix better than the given camera are freed
(:func:`~vocalgrid.toolkit.calibration.joint.choose_free_intrinsics`), so the default never trades a good
camera for one fitted to the laser views' boards alone.

Frames and units follow ``docs/conventions.md``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from vocalgrid.toolkit.geometry import Camera, LaserProjector, Rig

from .boards import BoardSpec
from .intrinsics import (
    CalibrationError,
    CameraCalibration,
    calibrate_camera_from_images,
    conditioning_warnings,
)
from .joint import (
    CAMERA_GROUPS,
    BoardView,
    CameraChoice,
    DotView,
    JointCalibration,
    beam_lines_from,
    choose_free_intrinsics,
    refine_jointly,
)
from .lpu import IndexHint, LaserCalibration, LaserView, calibrate_lpu
from .uncertainty import RigUncertainty, rig_uncertainty

__all__ = [
    "CAMERA_REFINEMENTS",
    "RigCalibration",
    "refine_rig",
    "calibrate_rig",
    "intrinsics_board_views",
    "LPU_CAMERA_MODELS",
    "require_lpu_camera",
]

log = logging.getLogger(__name__)

#: What :func:`refine_rig` does with the camera when no intrinsics views are given: ``"auto"`` frees only the
#: groups (focal lengths, principal point) that lower the held-out error of the laser views; ``"keep"`` holds
#: the camera as given; ``"all"`` frees fx, fy, cx, cy (the distortion is always held without intrinsics
#: views).
CAMERA_REFINEMENTS = ("auto", "keep", "all")
#: The camera distortion models the LPU calibration takes (its board poses use OpenCV's pinhole functions,
#: which cannot take the fisheye model's coefficients); the joint refinement models ``opencv5`` only.
LPU_CAMERA_MODELS = ("opencv5", "opencv8")


def require_lpu_camera(camera: Camera) -> None:
    """Raise :class:`CalibrationError` unless the LPU calibration can use ``camera``
    (:data:`LPU_CAMERA_MODELS`).

    Parameters
    ----------
    camera : Camera
        The camera the laser views are to be observed with.

    Raises
    ------
    CalibrationError
        When its distortion model is not one of :data:`LPU_CAMERA_MODELS` (e.g. ``fisheye``).
    """
    _require_lpu_model(camera.distortion_model)


def _require_lpu_model(model: str) -> None:
    if model not in LPU_CAMERA_MODELS:
        raise CalibrationError(
            f"the LPU calibration takes cameras of the {' or '.join(LPU_CAMERA_MODELS)} distortion model, "
            f"not {model} (its board poses use OpenCV's pinhole functions): calibrate the camera with "
            "opencv5 or opencv8 for the laser views"
        )


@dataclass(frozen=True)
class RigCalibration:
    """Result of :func:`calibrate_rig` and :func:`refine_rig`.

    Attributes
    ----------
    rig : Rig
        The calibrated camera with the parametric LPU (refined, unless ``joint`` was off).
    rig_beam_lines : Rig
        The same camera with one free line per beam.
    laser : LaserCalibration
        The sequential LPU calibration (grid index, per-view observations, free lines) the refinement
        started from.
    camera_calibration : CameraCalibration or None
        The intrinsics calibration (:func:`calibrate_rig`; None when a camera was given).
    joint : JointCalibration or None
        The joint refinement (None without it).
    camera_choice : CameraChoice or None
        Which camera parameters the laser views refined, and why (only without intrinsics views and with
        ``camera_refinement="auto"``).
    uncertainty : RigUncertainty or None
        Beam, origin and triangulation uncertainty over the laser views' depth range, from the joint
        covariance (the given camera's own uncertainty is not in it where the camera was held).
    warnings : tuple of str
    """

    rig: Rig
    rig_beam_lines: Rig
    laser: LaserCalibration
    camera_calibration: CameraCalibration | None
    joint: JointCalibration | None
    camera_choice: CameraChoice | None
    uncertainty: RigUncertainty | None
    warnings: tuple[str, ...] = ()

    @property
    def free_intrinsics(self) -> tuple[str, ...]:
        """The camera parameters the refinement moved (``()``: the camera is the one given)."""
        return self.joint.free_intrinsics if self.joint is not None else ()

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = self.laser.summary()
        if self.camera_calibration is not None:
            out["camera_calibration"] = self.camera_calibration.summary()
        if self.joint is not None:
            out["joint"] = self.joint.summary()
        if self.camera_choice is not None:
            out["camera_choice"] = self.camera_choice.summary()
        out["free_intrinsics"] = list(self.free_intrinsics)
        if self.uncertainty is not None:
            out["uncertainty"] = self.uncertainty.as_dict()
        out["warnings"] = list(self.warnings)
        return out


def intrinsics_board_views(calibration: CameraCalibration) -> list[BoardView]:
    """The views a camera calibration kept, with their corners and board poses, for :func:`refine_rig`.

    Parameters
    ----------
    calibration : CameraCalibration
        A camera calibration (:func:`calibrate_camera`) that holds its detections.

    Returns
    -------
    list of BoardView
        One per kept view with a detection, in input order: its corners (px), their board-frame positions
        (mm) and the calibration's board pose (``R_cam_from_board``, ``t_cam_from_board_mm``). Empty when the
        calibration holds no detections.
    """
    views = []
    for name, keep, detection, rvec, tvec in zip(calibration.view_names, calibration.kept,
                                                 calibration.detections or (), calibration.rvecs,
                                                 calibration.tvecs):  # fmt: skip
        if keep and detection is not None:
            R = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]
            views.append(
                BoardView(name, detection.uv_px, detection.xyz_board_mm, R, np.asarray(tvec, dtype=float))
            )
    return views


def refine_rig(
    laser: LaserCalibration,
    camera: Camera,
    board_views: Sequence[BoardView] = (),
    *,
    joint: bool = True,
    camera_refinement: str = "auto",
    fix_k3: bool = False,
) -> RigCalibration:
    """Refine a sequential LPU calibration (:func:`calibrate_lpu`, made with ``camera``) into the final rig.

    With intrinsics views (``board_views``) the camera (with its distortion), every board pose and the LPU
    are refined together (:func:`refine_jointly`). Without them ``camera_refinement`` (see
    :data:`CAMERA_REFINEMENTS`) says which of fx, fy, cx, cy the laser views may move; ``"auto"`` decides from
    held-out laser views and keeps the given camera unless freeing a group lowers their error by a margin.
    ``joint=False`` keeps the sequential result (camera as given).

    Parameters
    ----------
    laser : LaserCalibration
        The sequential LPU calibration, with its views and each dot's flat beam index.
    camera : Camera
        The camera ``laser`` was made with. The joint refinement models only ``opencv5``; with another model
        the sequential result is kept (as with ``joint=False``) and a warning says so.
    board_views : sequence of BoardView
        Intrinsics views (corners, board points and starting poses, e.g. :func:`intrinsics_board_views`);
        empty: the laser views alone refine the rig.
    joint : bool
        Run the joint refinement (otherwise the sequential result is returned, without uncertainty).
    camera_refinement : {"auto", "keep", "all"}
        Without ``board_views``: which of fx, fy, cx, cy the laser views may move
        (:data:`CAMERA_REFINEMENTS`). Ignored with ``board_views``.
    fix_k3 : bool
        Hold k3 at the camera's value (with ``board_views``; without them all distortion is held).

    Returns
    -------
    RigCalibration
        The refined rig (camera, parametric LPU in the camera frame, mm), the rig with free per-beam lines,
        the joint refinement, the camera choice (``"auto"`` without intrinsics views), the uncertainty over
        five depths across the laser views' range, and the warnings.

    Raises
    ------
    ValueError
        For an unknown ``camera_refinement``.
    CalibrationError
        When the joint refinement fails (see :func:`refine_jointly`, :func:`choose_free_intrinsics`).
    """
    if camera_refinement not in CAMERA_REFINEMENTS:
        raise ValueError(
            f"camera_refinement must be one of {', '.join(CAMERA_REFINEMENTS)}, got {camera_refinement!r}"
        )
    warnings: list[str] = []
    if joint and camera.distortion_model != "opencv5":
        warnings.append("the joint refinement models only the opencv5 distortion; with the "
                        f"{camera.distortion_model} camera the rig keeps the camera as calibrated and the "
                        "LPU of the sequential calibration (no uncertainty table)")  # fmt: skip
        joint = False
    if not joint:
        return RigCalibration(rig=laser.rig, rig_beam_lines=laser.rig_beam_lines, laser=laser,
                              camera_calibration=None, joint=None, camera_choice=None, uncertainty=None,
                              warnings=tuple(warnings))  # fmt: skip
    dot_views = [DotView(BoardView(v.name, v.corners_uv_px, v.corners_xyz_board_mm, v.R_cam_from_board,
                                   v.t_cam_from_board_mm), v.dots_uv_px, b)
                 for v, b in zip(laser.views, laser.beam_index)]  # fmt: skip
    board_views = list(board_views)
    choice = None
    projector = laser.rig.projector
    if board_views:
        free = None
    elif camera_refinement == "keep":
        free = ()
    elif camera_refinement == "all":
        free = CAMERA_GROUPS["focal"] + CAMERA_GROUPS["centre"]
        warnings.append("no intrinsics views were given: fx, fy, cx, cy were refined from the laser views' "
                        "boards alone (camera refinement 'all'); the distortion stays the "
                        "camera's")  # fmt: skip
    else:
        choice = choose_free_intrinsics(camera, projector, dot_views, fix_k3=fix_k3)
        free = choice.free_intrinsics
    result = refine_jointly(
        camera,
        projector,
        board_views,
        dot_views,
        fix_k3=fix_k3,
        fix_distortion=not board_views,
        free_intrinsics=free,
    )
    if result.free_intrinsics:
        rvecs = np.array([np.ravel(cv2.Rodrigues(b.R_cam_from_board)[0]) for b in result.board_views])
        warnings += list(
            conditioning_warnings(
                result.camera, result.std_intrinsics, rvecs, [b.uv_px for b in result.board_views]
            )
        )
    if not board_views and set(result.free_intrinsics) != set(
        CAMERA_GROUPS["focal"] + CAMERA_GROUPS["centre"]
    ):
        kept = [
            n for n in CAMERA_GROUPS["focal"] + CAMERA_GROUPS["centre"] if n not in result.free_intrinsics
        ]
        warnings.append(f"no intrinsics views were given: {', '.join(kept)} and the distortion are the given "
                        "camera's, and the uncertainty table leaves out the given camera's own; give the "
                        "intrinsics views for the joint refinement")  # fmt: skip
    depths = [v.depth_mm for v in laser.views]
    uncertainty = rig_uncertainty(
        result.rig, result.frame_covariance, np.linspace(min(depths), max(depths), 5)
    )
    lines = Rig(camera=result.camera, projector=beam_lines_from(result, dot_views))
    return RigCalibration(rig=result.rig, rig_beam_lines=lines, laser=laser, camera_calibration=None,
                          joint=result, camera_choice=choice, uncertainty=uncertainty,
                          warnings=tuple(warnings))  # fmt: skip


def calibrate_rig(
    camera_images: Sequence[np.ndarray],
    laser_views: Sequence[LaserView],
    board: BoardSpec,
    grid_shape: tuple[int, int],
    *,
    camera_names: Sequence[str] | None = None,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    fix_k3: bool = False,
    complete_corners: bool = True,
    joint: bool = True,
    progress: Callable[[int, int], None] | None = None,
    model: str = "opencv5",
) -> RigCalibration:
    """Calibrate the whole rig: the camera from ``camera_images`` (the intrinsics views;
    :func:`calibrate_camera_from_images`), the LPU from ``laser_views`` with that camera
    (:func:`calibrate_lpu`), then both jointly with every board pose (:func:`refine_rig`).

    Parameters
    ----------
    camera_images : sequence of (H, W) uint8 arrays
        Grey board images for the intrinsics, all of the same size.
    laser_views : sequence of LaserView
        Board image + laser image of each pose (:func:`vocalgrid.read_views`); at least 3.
    board : BoardSpec
        The calibration board.
    grid_shape : (X, Y)
        Beams of the LPU per axis.
    camera_names : sequence of str, optional
        Names of the intrinsics views, for reports and errors.
    axes, hint, nominal, centring
        How the grid index is fixed, as in :func:`calibrate_lpu`.
    fix_k3 : bool
        Hold the camera's k3 distortion coefficient at 0.
    complete_corners : bool
        ChArUco boards: add the corners OpenCV's interpolation leaves out
        (:func:`calibrate_camera_from_images`).
    joint : bool
        Refine camera and LPU jointly over all board poses (False: the sequential result).
    progress : callable, optional
        ``progress(done, total)`` over the intrinsics views' detection.
    model : {"opencv5", "opencv8", "auto"}
        The camera's distortion model (:func:`calibrate_camera_from_images`); ``auto`` chooses between the two
        (:data:`LPU_CAMERA_MODELS`: the LPU calibration cannot take a fisheye camera, which is refused). The
        joint refinement models ``opencv5`` only: with ``opencv8`` the rig keeps the camera as calibrated and
        the sequential LPU, with a warning.

    Returns
    -------
    RigCalibration
        ``rig`` (camera + parametric LPU), ``rig_beam_lines`` (one free line per beam), the sequential
        ``laser`` calibration, the ``camera_calibration``, the ``joint`` refinement, the ``uncertainty`` over
        the views' depth range and ``warnings``.

    Raises
    ------
    CalibrationError
        When the camera or the LPU cannot be calibrated (the message names the views).

    Examples
    --------
    Three rendered laser views of the ``calib-hle`` board (Mitsuba; a few seconds), their board images also
    serving as the intrinsics views:

    >>> import vocalgrid as vg
    >>> from vocalgrid.toolkit.calibration import BoardSpec
    >>> sim = vg.simulate_calibration("calib", camera_views=0, laser_views=3, spp=1)
    >>> views = vg.read_views("calib/views")
    >>> board = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)
    >>> result = vg.calibrate_rig([view.board_image for view in views], views, board, (18, 18))
    >>> result.rig.grid_shape, result.rig.camera.image_shape
    ((18, 18), (512, 256))
    >>> truth = vg.load_rig(sim.truth_rig).camera
    >>> bool(abs(result.rig.camera.fx_px - truth.fx_px) < 0.05 * truth.fx_px)
    True
    """
    if not camera_images:
        raise CalibrationError("the rig calibration needs intrinsics views (board images), got none")
    if model != "auto":
        _require_lpu_model(model)  # refused before any work
    camera_fit = calibrate_camera_from_images(list(camera_images), board, names=camera_names, fix_k3=fix_k3,
                                              complete_corners=complete_corners, progress=progress,
                                              model=model, auto_models=LPU_CAMERA_MODELS)  # fmt: skip
    camera = camera_fit.camera
    require_lpu_camera(camera)
    laser = calibrate_lpu(list(laser_views), camera, board, tuple(grid_shape), axes=axes, hint=hint,
                          nominal=nominal, centring=centring, complete_corners=complete_corners)  # fmt: skip
    refined = refine_rig(laser, camera, intrinsics_board_views(camera_fit), joint=joint, fix_k3=fix_k3)
    return RigCalibration(rig=refined.rig, rig_beam_lines=refined.rig_beam_lines, laser=laser,
                          camera_calibration=camera_fit, joint=refined.joint, camera_choice=None,
                          uncertainty=refined.uncertainty,
                          warnings=tuple(camera_fit.warnings) + refined.warnings)  # fmt: skip
