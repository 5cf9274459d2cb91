"""One calibration view, observed: the board's pose, the laser dots, their lattice and their 3-D hits.

Per view, on its own (no other view is needed): the board pose (``solvePnP`` with the calibrated camera,
:func:`board_pose`) gives the board plane; the laser dots are detected
(:func:`~vocalgrid.toolkit.calibration.dots.detect_laser_dots`), indexed as a lattice relative to a seed dot
(:func:`~vocalgrid.toolkit.calibration.grid.index_lattice`) and back-projected onto the plane (3-D hits,
camera frame, mm). The result is a :class:`ViewObservation`; fixing one grid index over all views is
:mod:`~vocalgrid.toolkit.calibration.grid_index`'s job, fitting the beams
:mod:`~vocalgrid.toolkit.calibration.beams`'.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from vocalgrid.toolkit.geometry import Camera, Plane

from .boards import BoardSpec, detect_board
from .dots import detect_laser_dots
from .grid import LatticeIndices, index_lattice
from .intrinsics import CalibrationError

__all__ = ["LaserView", "ViewObservation", "board_pose", "observe_view", "observe_points"]


@dataclass(frozen=True)
class LaserView:
    """One calibration view: the board image, and optionally a separate laser image of the same pose.

    Parameters
    ----------
    name : str
    board_image : (H, W) array
        The board (for its pose); also the laser dots when ``laser_image`` is None.
    laser_image : (H, W) array, optional
        The laser dots on the board at the same pose (the ``NAME_laser.png`` of a pair).
    """

    name: str
    board_image: np.ndarray
    laser_image: np.ndarray | None = None


@dataclass(frozen=True)
class ViewObservation:
    """What one view contributes (camera frame, mm).

    Attributes
    ----------
    name : str
    R_cam_from_board : (3, 3) array
    t_cam_from_board_mm : (3,) array
    reprojection_rms_px : float
        RMS of the board corners' reprojection with the fitted pose.
    n_board_corners : int
    dots_uv_px : (M, 2) array
        All detected dots.
    lattice : LatticeIndices
        Relative lattice indices of the dots (in this view's own frame).
    hits_xyz_mm : (M, 3) array
        Each dot's camera ray intersected with the board plane.
    spacing_mm : float
        Median distance between neighbouring hits on the plane.
    corners_uv_px, corners_xyz_board_mm : (C, 2), (C, 3) arrays, optional
        The board corners the pose came from (kept for the joint refinement).
    board_extent_mm : (4,) array, optional
        ``(x_min, y_min, x_max, y_max)`` of the board frame where the board surely is (the detected corners'
        bounding box grown by one corner spacing: the outer squares); a missing dot counts as evidence of
        the pattern's end only there.
    """

    name: str
    R_cam_from_board: np.ndarray
    t_cam_from_board_mm: np.ndarray
    reprojection_rms_px: float
    n_board_corners: int
    dots_uv_px: np.ndarray
    lattice: LatticeIndices
    hits_xyz_mm: np.ndarray
    spacing_mm: float
    corners_uv_px: np.ndarray | None = None
    corners_xyz_board_mm: np.ndarray | None = None
    board_extent_mm: np.ndarray | None = None

    @property
    def plane(self) -> Plane:
        return Plane(point_mm=self.t_cam_from_board_mm, normal=self.R_cam_from_board[:, 2])

    @property
    def depth_mm(self) -> float:
        return float(np.median(self.hits_xyz_mm[self.lattice.assigned, 2]))


def board_pose(
    uv_px: np.ndarray, xyz_board_mm: np.ndarray, camera: Camera, *, name: str = "view"
) -> tuple[np.ndarray, np.ndarray, float]:
    """Pose of a planar board from its corners: ``(R_cam_from_board, t_cam_from_board_mm, rms_px)``.

    Raises ``CalibrationError`` naming ``name`` when the corners cannot fix a pose (fewer than 4, or all on
    one line), when no pose is found, or when two mirrored tilts fit the corners almost equally well
    (within 20 % of the reprojection error: the board plane would be ambiguous).

    Parameters
    ----------
    uv_px : (M, 2) float array
        The detected corners (px, OpenCV pixel centres).
    xyz_board_mm : (M, 3) float array
        The same corners on the board (board frame, mm; z = 0).
    camera : Camera
        The calibrated camera (K and distortion).
    name : str
        What to call the view in error messages.

    Returns
    -------
    R_cam_from_board : (3, 3) float array
        Rotation from board to camera coordinates (its third column is the board normal, camera frame).
    t_cam_from_board_mm : (3,) float array
        Board origin in the camera frame (mm).
    rms_px : float
        Reprojection RMS of the corners with that pose (px).
    """
    obj = np.asarray(xyz_board_mm, dtype=np.float64).reshape(-1, 1, 3)
    img = np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    K, D = camera.K, camera.distortion_coefficients
    flat = obj.reshape(-1, 3)[:, :2]
    spread = np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False) if len(flat) >= 3 else np.zeros(2)
    if len(obj) < 4 or spread[-1] < 1e-6 * max(spread[0], 1e-12):
        raise CalibrationError(f"{name}: board pose needs ≥ 4 corners not all on one line, got {len(obj)}")
    n_solutions, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, img, K, D, flags=cv2.SOLVEPNP_IPPE)
    if n_solutions == 0:
        raise CalibrationError(f"{name}: board pose not found (solvePnP failed with {len(obj)} corners)")
    errors = np.asarray(errors, dtype=float).ravel()
    order = np.argsort(errors)
    rvec, tvec = rvecs[int(order[0])], tvecs[int(order[0])]
    if n_solutions > 1 and errors[order[1]] < 1.2 * errors[order[0]]:
        # a small or nearly fronto-parallel board seen from afar: two poses (mirrored tilts) fit the corners
        # about as well; a wrong plane would mislabel the dots, so the view is not used
        raise CalibrationError(
            f"{name}: board pose ambiguous ({len(obj)} corners fit two tilts with {errors[order[0]]:.2f} and "
            f"{errors[order[1]]:.2f} px)"
        )
    rvec, tvec = cv2.solvePnPRefineLM(
        obj, img, K, D, rvec, tvec, (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-12)
    )
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, D)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.ravel(), rms


def observe_view(
    view: LaserView,
    camera: Camera,
    board: BoardSpec,
    *,
    axes: tuple[str, str] = ("-u", "-v"),
    min_dots: int = 12,
    min_relative_peak: float = 0.3,
    complete_corners: bool = True,
) -> ViewObservation:
    """Board pose, laser dots, their lattice indices and 3-D hits of one view.

    ``min_relative_peak``: dots dimmer than this fraction of the median dot are ignored (remnants of the
    printed pattern that would otherwise extend the lattice beyond the grid's end). ``complete_corners``: a
    ChArUco board also gets the corners next to markers cut by the image edge, from the board pose
    (``detect_board(..., camera=camera)``).

    Parameters
    ----------
    view : LaserView
        The view's board image and, optionally, its separate laser image (then the board image is subtracted
        from it as the background); images of the camera's size.
    camera : Camera
        The calibrated camera (intrinsics and distortion).
    board : BoardSpec
        The calibration board.
    axes : (str, str)
        Image directions that the lattice's +i and +j point closest to (see
        :func:`~vocalgrid.toolkit.calibration.grid.index_lattice`); default ``("-u", "-v")``, the HLE
        convention for +x, +y.
    min_dots : int
        Fewest dots, and fewest dots on the lattice, for the view to count.
    min_relative_peak : float
        Dots dimmer than this fraction of the median dot are ignored (see above).
    complete_corners : bool
        Add the ChArUco corners next to cut markers from the board pose (see above).

    Returns
    -------
    ViewObservation
        The board pose (``R_cam_from_board``, ``t_cam_from_board_mm``) and its corner RMS (px), the dots (px),
        their lattice indices (the view's own frame) and their rays' hits on the board plane (camera frame,
        mm; NaN where a dot cannot be unprojected), the median hit spacing (mm), the corners and the board's
        extent (board frame, mm).

    Raises
    ------
    BoardNotFound
        No board in the board image (the message names the view).
    CalibrationError
        No laser grid found (fewer than ``min_dots`` dots or no lattice; the message names the view), or the
        corners fix no unambiguous board pose (:func:`board_pose`).
    ValueError
        When an image's shape differs from the camera's.
    """
    board_image = np.asarray(view.board_image)
    if board_image.shape[:2] != camera.image_shape:
        raise ValueError(
            f"{view.name}: image shape {board_image.shape[:2]} differs from the camera's {camera.image_shape}"
        )
    detection = detect_board(board_image, board, name=view.name, camera=camera if complete_corners else None)
    laser_image = board_image if view.laser_image is None else np.asarray(view.laser_image)
    if laser_image.shape[:2] != camera.image_shape:
        raise ValueError(
            f"{view.name}: laser image shape {laser_image.shape[:2]} differs from the camera's "
            f"{camera.image_shape}"
        )
    if laser_image.ndim == 3:
        laser_image = cv2.cvtColor(laser_image[..., :3].astype(np.uint8), cv2.COLOR_BGR2GRAY)
    background = None
    if view.laser_image is not None:
        background = (
            board_image
            if board_image.ndim == 2
            else cv2.cvtColor(board_image[..., :3].astype(np.uint8), cv2.COLOR_BGR2GRAY)
        )
    # texture left over from the print (markers) is dimmer than the dots; dots on the black print keep ≥
    # 0.2–0.4 of the median peak on the rendered and real boards we tried
    dots = detect_laser_dots(laser_image, background=background, min_relative_peak=min_relative_peak)
    return observe_points(
        view.name, detection.uv_px, detection.xyz_board_mm, dots.uv_px, camera, axes=axes, min_dots=min_dots
    )


def observe_points(
    name: str,
    corners_uv_px: np.ndarray,
    corners_xyz_board_mm: np.ndarray,
    dots_uv_px: np.ndarray,
    camera: Camera,
    *,
    axes: tuple[str, str] = ("-u", "-v"),
    min_dots: int = 12,
) -> ViewObservation:
    """:func:`observe_view` from already detected board corners (M, 2) / (M, 3) and dots (D, 2) (px, mm).

    Parameters
    ----------
    name : str
        The view's name (for the result and error messages).
    corners_uv_px : (M, 2) float array
        The board corners in the image (px).
    corners_xyz_board_mm : (M, 3) float array
        The same corners on the board (board frame, mm).
    dots_uv_px : (D, 2) float array
        The laser dots in the image (px).
    camera : Camera
        The calibrated camera.
    axes : (str, str)
        Image directions of the lattice's +i and +j (see :func:`observe_view`).
    min_dots : int
        Fewest dots, and fewest dots on the lattice, for the view to count.

    Returns
    -------
    ViewObservation
        As :func:`observe_view`.

    Raises
    ------
    CalibrationError
        As :func:`observe_view` (no unambiguous board pose, too few dots, no lattice).
    """
    R, t, rms = board_pose(corners_uv_px, corners_xyz_board_mm, camera, name=name)
    dots_uv_px = np.asarray(dots_uv_px, dtype=float).reshape(-1, 2)
    if len(dots_uv_px) < min_dots:
        raise CalibrationError(f"{name}: laser grid not found ({len(dots_uv_px)} dots, need ≥ {min_dots})")
    rays = camera.unproject(dots_uv_px)
    finite = np.all(np.isfinite(rays), axis=1)
    rays = np.where(finite[:, None], rays, (0.0, 0.0, 1.0))
    xy = rays[:, :2] / rays[:, 2:3]
    try:
        lattice = index_lattice(xy, axes=axes)
    except ValueError as error:
        raise CalibrationError(f"{name}: laser grid not found ({error})") from None
    if lattice.assigned.sum() < min_dots:
        raise CalibrationError(
            f"{name}: laser grid not found (only {int(lattice.assigned.sum())} dots on a lattice, need ≥ "
            f"{min_dots})"
        )
    normal = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (t @ normal) / (rays @ normal)
    hits = rays * s[:, None]
    hits[~finite] = np.nan
    ok = lattice.assigned & finite
    distance, _ = cKDTree(hits[ok]).query(hits[ok], k=2)
    corners_xyz = np.asarray(corners_xyz_board_mm, dtype=float).reshape(-1, 3)
    extent = None
    if len(corners_xyz) >= 2:
        gap, _ = cKDTree(corners_xyz[:, :2]).query(corners_xyz[:, :2], k=2)
        step = float(np.median(gap[:, 1]))
        extent = np.concatenate(
            [corners_xyz[:, :2].min(axis=0) - step, corners_xyz[:, :2].max(axis=0) + step]
        )
    return ViewObservation(
        name=name,
        R_cam_from_board=R,
        t_cam_from_board_mm=t,
        reprojection_rms_px=rms,
        n_board_corners=len(corners_uv_px),
        dots_uv_px=dots_uv_px,
        lattice=lattice,
        hits_xyz_mm=hits,
        spacing_mm=float(np.median(distance[:, 1])),
        corners_uv_px=np.asarray(corners_uv_px, dtype=float).reshape(-1, 2),
        corners_xyz_board_mm=corners_xyz,
        board_extent_mm=extent,
    )
