"""Camera–LPU calibration from views of a planar board with the laser grid on it.

Per view: the board pose (``solvePnP`` with the calibrated camera) gives the plane; the laser dots are
detected, indexed as a lattice (:func:`~vocalgrid.toolkit.calibration.grid.index_lattice`) and
back-projected onto the plane (3-D hits, camera frame, mm). Over all views: the per-view index offsets are
fixed by the consistency of the beam lines (:func:`align_views`), the absolute index by the pattern's
edges (or a hint); then one 3-D line per beam (SVD), the common origin (least squares) and a nonlinear
least-squares fit of the parametric model (origin, rotation, α, centring) with point-to-ray residuals.
The mirroring is a convention, not a measurable property (a mirrored grid equals a non-mirrored one
turned by 180°, see ``docs/conventions.md``): the result is mirrored, as the HLE files are.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.geometry import BeamLineLaserProjector, Camera, LaserProjector, ParametricLaserProjector, Plane, Rig

from .boards import BoardNotFound, BoardSpec, detect_board
from .dots import detect_laser_dots
from .grid import LatticeIndices, index_lattice
from .intrinsics import CalibrationError

__all__ = [
    "LaserView",
    "IndexHint",
    "ViewObservation",
    "BeamLines",
    "ParametricFit",
    "LaserCalibration",
    "IndexResolution",
    "observe_view",
    "observe_points",
    "calibrate_lpu_from_observations",
    "board_pose",
    "align_views",
    "fit_beam_lines",
    "common_origin",
    "fit_parametric",
    "calibrate_lpu",
]

log = logging.getLogger(__name__)

#: ``centring="auto"`` takes the symmetric centring only when its RMS is lower by more than this fraction.
_CENTRING_MARGIN = 0.01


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
class IndexHint:
    """Which beam made the dot nearest ``uv_px`` in view ``view``: fixes the absolute grid index."""

    view: str
    uv_px: tuple[float, float]
    beam_xy: tuple[int, int]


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


@dataclass(frozen=True)
class BeamLines:
    """Free 3-D lines fitted per beam (flat order; NaN for beams seen in fewer than two views).

    Attributes
    ----------
    points_mm : (N, 3) array
        Centroid of each beam's hits.
    directions : (N, 3) array
        Unit direction (into the scene).
    rms_mm : (N,) array
        RMS point-to-line distance of each beam's hits.
    n_views : (N,) int array
        Views in which each beam was seen.
    """

    points_mm: np.ndarray
    directions: np.ndarray
    rms_mm: np.ndarray
    n_views: np.ndarray

    @property
    def fitted(self) -> np.ndarray:
        return np.isfinite(self.directions[:, 0])


@dataclass(frozen=True)
class ParametricFit:
    """The fitted parametric LPU and its statistics.

    Attributes
    ----------
    projector : ParametricLaserProjector
    rms_mm : float
        RMS point-to-ray distance over the hits used.
    beam_rms_mm : (N,) array
        Per-beam RMS point-to-ray distance (NaN for beams without hits).
    std_origin_mm : (3,) array
    std_rotation_rad : (3,) array
        Standard deviation of small rotations about the camera axes.
    std_beam_spacing_rad : float
    cost_by_centring : dict
        Final RMS (mm) of each centring tried.
    n_points, n_outliers : int
    """

    projector: ParametricLaserProjector
    rms_mm: float
    beam_rms_mm: np.ndarray
    std_origin_mm: np.ndarray
    std_rotation_rad: np.ndarray
    std_beam_spacing_rad: float
    cost_by_centring: dict[str, float]
    n_points: int
    n_outliers: int


@dataclass(frozen=True)
class LaserCalibration:
    """Result of :func:`calibrate_lpu`.

    Attributes
    ----------
    rig : Rig
        Camera with the parametric LPU (the main result).
    rig_beam_lines : Rig
        Camera with the free per-beam lines (beams never seen take the parametric model's line).
    parametric : ParametricFit
    lines : BeamLines
    origin_mm : (3,) array
        Least-squares common point of the free lines.
    origin_spread_mm : (N,) array
        Distance of each free line from ``origin_mm`` (NaN where not fitted).
    views : tuple of ViewObservation
        The views used.
    beam_index : tuple of (M_v,) int arrays
        Flat beam index of each dot per used view (−1: not a lattice dot or rejected).
    rejected_views : dict
        Views not used, with the reason.
    offsets : tuple of (int, int)
        Grid index of each used view's lattice origin.
    index : IndexResolution
        How the absolute grid index was fixed (sources, margin).
    """

    rig: Rig
    rig_beam_lines: Rig
    parametric: ParametricFit
    lines: BeamLines
    origin_mm: np.ndarray
    origin_spread_mm: np.ndarray
    views: tuple[ViewObservation, ...]
    beam_index: tuple[np.ndarray, ...]
    rejected_views: dict[str, str] = field(default_factory=dict)
    offsets: tuple[tuple[int, int], ...] = ()
    index: IndexResolution | None = None

    def summary(self) -> dict[str, object]:
        p = self.parametric.projector
        spread = self.origin_spread_mm[np.isfinite(self.origin_spread_mm)]
        return {
            "views_used": len(self.views),
            "views_rejected": dict(self.rejected_views),
            "beams_fitted": int(self.lines.fitted.sum()),
            "beams": p.n_beams,
            "origin_mm": p.origin_mm.tolist(),
            "central_axis": p.central_axis.tolist(),
            "beam_spacing_rad": p.beam_spacing_rad,
            "beam_spacing_deg": math.degrees(p.beam_spacing_rad),
            "centring": p.centring,
            "mirrored": p.mirrored,
            "point_to_ray_rms_mm": self.parametric.rms_mm,
            "beam_rms_mm_median": float(np.nanmedian(self.parametric.beam_rms_mm)),
            "beam_rms_mm_max": float(np.nanmax(self.parametric.beam_rms_mm)),
            "free_line_rms_mm_median": float(np.nanmedian(self.lines.rms_mm)),
            "origin_spread_mm_rms": float(np.sqrt(np.mean(spread**2))) if spread.size else math.nan,
            "origin_spread_mm_max": float(spread.max()) if spread.size else math.nan,
            "std_origin_mm": self.parametric.std_origin_mm.tolist(),
            "std_rotation_rad": self.parametric.std_rotation_rad.tolist(),
            "std_beam_spacing_rad": self.parametric.std_beam_spacing_rad,
            "view_reprojection_rms_px": {v.name: v.reprojection_rms_px for v in self.views},
            "dots_per_view": {v.name: int((b >= 0).sum()) for v, b in zip(self.views, self.beam_index)},
            "cost_by_centring_mm": dict(self.parametric.cost_by_centring),
            "grid_index": self.index.as_dict() if self.index is not None else None,
        }


# ----------------------------------------------------------------------------------------------- per view


def board_pose(uv_px: np.ndarray, xyz_board_mm: np.ndarray, camera: Camera, *, name: str = "view") -> tuple[np.ndarray, np.ndarray, float]:
    """Pose of a planar board from its corners: ``(R_cam_from_board, t_cam_from_board_mm, rms_px)``.

    Raises ``CalibrationError`` naming ``name`` when the corners cannot fix a pose (fewer than 4, or all on
    one line)."""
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
            f"{name}: board pose ambiguous ({len(obj)} corners fit two tilts with {errors[order[0]]:.2f} and {errors[order[1]]:.2f} px)"
        )
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, D, rvec, tvec, (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-12))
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

    Raises
    ------
    BoardNotFound
        No board in the board image (the message names the view).
    CalibrationError
        No laser grid found (fewer than ``min_dots`` dots or no lattice; the message names the view).
    """
    board_image = np.asarray(view.board_image)
    if board_image.shape[:2] != camera.image_shape:
        raise ValueError(f"{view.name}: image shape {board_image.shape[:2]} differs from the camera's {camera.image_shape}")
    detection = detect_board(board_image, board, name=view.name, camera=camera if complete_corners else None)
    laser_image = board_image if view.laser_image is None else np.asarray(view.laser_image)
    if laser_image.shape[:2] != camera.image_shape:
        raise ValueError(f"{view.name}: laser image shape {laser_image.shape[:2]} differs from the camera's {camera.image_shape}")
    if laser_image.ndim == 3:
        laser_image = cv2.cvtColor(laser_image[..., :3].astype(np.uint8), cv2.COLOR_BGR2GRAY)
    background = None
    if view.laser_image is not None:
        background = board_image if board_image.ndim == 2 else cv2.cvtColor(board_image[..., :3].astype(np.uint8), cv2.COLOR_BGR2GRAY)
    # texture left over from the print (markers) is dimmer than the dots; dots on the black print keep ≥ 0.2–0.4
    # of the median peak on the rendered and real boards we tried
    dots = detect_laser_dots(laser_image, background=background, min_relative_peak=min_relative_peak)
    return observe_points(view.name, detection.uv_px, detection.xyz_board_mm, dots.uv_px, camera, axes=axes, min_dots=min_dots)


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
    """:func:`observe_view` from already detected board corners (M, 2) / (M, 3) and dots (D, 2) (px, mm)."""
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
        raise CalibrationError(f"{name}: laser grid not found (only {int(lattice.assigned.sum())} dots on a lattice, need ≥ {min_dots})")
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
        extent = np.concatenate([corners_xyz[:, :2].min(axis=0) - step, corners_xyz[:, :2].max(axis=0) + step])
    return ViewObservation(
        name=name, R_cam_from_board=R, t_cam_from_board_mm=t, reprojection_rms_px=rms,
        n_board_corners=len(corners_uv_px), dots_uv_px=dots_uv_px, lattice=lattice, hits_xyz_mm=hits,
        spacing_mm=float(np.median(distance[:, 1])),
        corners_uv_px=np.asarray(corners_uv_px, dtype=float).reshape(-1, 2), corners_xyz_board_mm=corners_xyz, board_extent_mm=extent,
    )


# ----------------------------------------------------------------------------------------------- alignment

_KEY = 1 << 20


def _encode(ij: np.ndarray) -> np.ndarray:
    ij = np.asarray(ij, dtype=np.int64)
    return (ij[..., 0] + _KEY // 2) * _KEY + (ij[..., 1] + _KEY // 2)


def _decode(key: np.ndarray) -> np.ndarray:
    key = np.asarray(key, dtype=np.int64)
    return np.stack([key // _KEY - _KEY // 2, key % _KEY - _KEY // 2], axis=-1)


def _view_data(obs: ViewObservation) -> tuple[np.ndarray, np.ndarray]:
    ok = obs.lattice.assigned & np.all(np.isfinite(obs.hits_xyz_mm), axis=1)
    return obs.lattice.ij[ok], obs.hits_xyz_mm[ok]


def _lines_from(labelled: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lines (keys, points, directions) through points with the same label key over ≥ 2 views."""
    keys = np.concatenate([k for k, _ in labelled])
    xyz = np.concatenate([p for _, p in labelled])
    order = np.argsort(keys, kind="stable")
    keys, xyz = keys[order], xyz[order]
    unique, start, count = np.unique(keys, return_index=True, return_counts=True)
    many = count >= 2
    out_keys, points, directions = [], [], []
    for key, s, c in zip(unique[many], start[many], count[many]):
        pts = xyz[s : s + c]
        centre = pts.mean(axis=0)
        if c == 2:
            d = pts[1] - pts[0]
        else:
            d = np.linalg.svd(pts - centre, full_matrices=False)[2][0]
        norm = np.linalg.norm(d)
        if norm < 1e-9:
            continue
        d = d / norm
        if d[2] < 0:
            d = -d
        out_keys.append(key)
        points.append(centre)
        directions.append(d)
    if not out_keys:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    return np.array(out_keys), np.array(points), np.array(directions)


def _match_view(obs: ViewObservation, keys: np.ndarray, points: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Best integer offset of a view's lattice given lines: (offset (2,), inliers, matches)."""
    ij, xyz = _view_data(obs)
    if len(keys) == 0 or len(ij) == 0:
        return np.zeros(2, np.int64), 0, 0
    _, predicted = obs.plane.intersect(points, directions)
    good = np.all(np.isfinite(predicted), axis=1)
    if not good.any():
        return np.zeros(2, np.int64), 0, 0
    distance, nearest = cKDTree(xyz).query(predicted[good])
    close = distance < 0.3 * obs.spacing_mm
    if not close.any():
        return np.zeros(2, np.int64), 0, 0
    offsets = _decode(keys[good][close]) - ij[nearest[close]]
    values, counts = np.unique(_encode(offsets), return_counts=True)
    best = int(np.argmax(counts))
    return _decode(values[best]), int(counts[best]), int(close.sum())


def align_views(observations: Sequence[ViewObservation], *, progress: Callable[[int, int], None] | None = None) -> tuple[list[np.ndarray | None], dict[str, str]]:
    """Integer index offsets that make every view's lattice agree with one common labelling.

    A dot of view ``v`` with lattice index ``ij`` gets the common label ``ij + offset_v``. The view with the
    most dots is the reference (offset 0). Two further views at well separated depths are aligned by
    searching all offsets of the second and keeping the one whose beam lines, intersected with the third
    view's plane, land on its dots; every other view is then matched against the lines of the aligned ones,
    and all offsets are re-checked against the lines of all views.

    Returns
    -------
    offsets : list of (2,) int arrays or None
        Per view; None for views that could not be aligned.
    problems : dict
        View name → reason, for views that could not be aligned.
    """
    n = len(observations)
    if n < 3:
        raise CalibrationError(f"LPU calibration needs at least 3 views with a laser grid, got {n}")
    data = [_view_data(o) for o in observations]
    depth = np.array([o.depth_mm for o in observations])
    ref = int(np.argmax([len(d[0]) for d in data]))
    others = [i for i in range(n) if i != ref]
    b = max(others, key=lambda i: abs(depth[i] - depth[ref]))
    rest = [i for i in others if i != b]
    c = max(rest, key=lambda i: min(abs(depth[i] - depth[ref]), abs(depth[i] - depth[b])))
    offsets: list[np.ndarray | None] = [None] * n
    offsets[ref] = np.zeros(2, np.int64)
    ref_keys = _encode(data[ref][0])
    ref_order = np.argsort(ref_keys)
    ref_keys_sorted = ref_keys[ref_order]

    def lines_for(kb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _lines_from([(ref_keys, data[ref][1]), (_encode(data[b][0] + kb), data[b][1])])

    # candidate offsets of b: those that overlap the reference labels substantially
    ij_ref, ij_b = data[ref][0], data[b][0]
    lo = ij_ref.min(axis=0) - ij_b.max(axis=0)
    hi = ij_ref.max(axis=0) - ij_b.min(axis=0)
    min_overlap = max(6, int(0.3 * min(len(ij_ref), len(ij_b))))
    scored = []
    for dx in range(int(lo[0]), int(hi[0]) + 1):
        for dy in range(int(lo[1]), int(hi[1]) + 1):
            kb = np.array([dx, dy])
            keys = _encode(ij_b + kb)
            pos = np.searchsorted(ref_keys_sorted, keys)
            overlap = int(np.sum(ref_keys_sorted[np.minimum(pos, len(ref_keys_sorted) - 1)] == keys))
            if overlap < min_overlap:
                continue
            _, inliers, _ = _match_view(observations[c], *lines_for(kb))
            scored.append((inliers, overlap, dx, dy))
    if not scored:
        raise CalibrationError(f"views {observations[ref].name} and {observations[b].name} share too few beams to be aligned")
    scored.sort(reverse=True)
    best_total, best_kb = -1, None
    for inliers, _, dx, dy in scored[:12]:
        kb = np.array([dx, dy])
        keys, points, directions = lines_for(kb)
        total = sum(_match_view(observations[i], keys, points, directions)[1] for i in rest)
        if total > best_total:
            best_total, best_kb = total, kb
    offsets[b] = best_kb
    kc, inliers, _ = _match_view(observations[c], *lines_for(best_kb))
    offsets[c] = kc

    def aligned_lines(exclude: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _lines_from([(_encode(data[i][0] + offsets[i]), data[i][1]) for i in range(n) if offsets[i] is not None and i != exclude])

    problems: dict[str, str] = {}
    pending = sorted((i for i in rest if i != c), key=lambda i: abs(depth[i] - depth[ref]))
    for done, i in enumerate(pending):
        k, inliers, matches = _match_view(observations[i], *aligned_lines())
        if inliers < max(6, 0.5 * len(data[i][0])):
            problems[observations[i].name] = f"its dots do not fit the beam lines of the other views ({inliers} of {len(data[i][0])} dots)"
            continue
        offsets[i] = k
        if progress is not None:
            progress(done + 1, len(pending))
    for _ in range(3):  # re-check every view against the lines of all the others
        changed = False
        for i in range(n):
            if offsets[i] is None or i == ref:
                continue
            k, inliers, _ = _match_view(observations[i], *aligned_lines(exclude=i))
            if inliers < max(6, 0.5 * len(data[i][0])):
                problems[observations[i].name] = f"its dots do not fit the beam lines of the other views ({inliers} of {len(data[i][0])} dots)"
                offsets[i] = None
                changed = True
            elif not np.array_equal(k, offsets[i]):
                offsets[i] = k
                changed = True
        if not changed:
            break
    return offsets, problems


def _edge_evidence(obs: ViewObservation, offset: np.ndarray, camera: Camera, axis: int, end: int, label_end: int) -> bool:
    """Whether a view shows the pattern end ``label_end`` (common labels) along ``axis`` on side ``end``
    (+1 high, −1 low): the next lattice row lies inside the image but holds no dot."""
    ij = obs.lattice.ij[obs.lattice.assigned]
    labels = ij + offset
    row = labels[labels[:, axis] == label_end]
    if len(row) < 3 or np.sum(labels[:, axis] == label_end + end) >= 3:
        # a view that holds dots in the next row (one that the 5 % rule of _absolute_offset left out as too
        # sparse over all views) shows no end there
        return False
    beyond = row.copy()
    beyond[:, axis] += end
    xy = obs.lattice.predict(beyond - offset)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    uv = camera.project(rays)
    margin = 0.5 * obs.lattice.step * camera.fx_px
    inside = camera.contains(uv, margin_px=margin)
    if obs.board_extent_mm is not None:
        # where the board is not, a missing dot says nothing about the pattern
        normal = obs.R_cam_from_board[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (obs.t_cam_from_board_mm @ normal) / (rays @ normal)
        local = (rays * s[:, None] - obs.t_cam_from_board_mm) @ obs.R_cam_from_board
        x0, y0, x1, y1 = obs.board_extent_mm
        inside &= (local[:, 0] >= x0) & (local[:, 0] <= x1) & (local[:, 1] >= y0) & (local[:, 1] <= y1)
    return bool(inside.sum() >= max(3, 0.5 * len(row)))


#: A nominal rig decides an axis when the second-best offset's beams are off by this many beam spacings
#: more than the best one's (median angle to the nominal beams).
NOMINAL_MARGIN_BEAMS = 0.3
#: The centring convention decides when the second-best offset's point-to-ray RMS exceeds the best one's
#: by this fraction.
CENTRING_MARGIN = 0.03


@dataclass(frozen=True)
class IndexResolution:
    """How the absolute grid index was fixed.

    Attributes
    ----------
    shift : (int, int)
        Beam index (x, y) of common label (0, 0).
    sources : (str, str)
        Per axis: ``"hint"``, ``"extent"`` (every beam seen), ``"edge"`` (a view shows an end of the
        pattern), ``"nominal"`` (beams nearest a nominal rig's) or ``"centring"`` (the parametric model's
        centring convention fits best).
    margin : float or None
        For ``"nominal"``: how much farther (in beam spacings, median angle) the second-best offset's beams
        are from the nominal ones than the best offset's; for ``"centring"``: the second-best offset's
        point-to-ray RMS over the best one's, minus 1.
    candidates : tuple of ((int, int), float)
        Every offset tried with its score (nominal: median angle in degrees; centring: RMS in mm).
    detail : str
        One sentence for reports.
    """

    shift: tuple[int, int]
    sources: tuple[str, str]
    margin: float | None = None
    candidates: tuple[tuple[tuple[int, int], float], ...] = ()
    detail: str = ""

    def as_dict(self) -> dict[str, object]:
        return {"shift": list(self.shift), "sources": {"x": self.sources[0], "y": self.sources[1]}, "margin": self.margin,
                "candidates": [{"shift": list(s), "score": v} for s, v in self.candidates], "detail": self.detail}  # fmt: skip


def _labelled_hits(observations: Sequence[ViewObservation], offsets: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    labels, hits = [], []
    for o, k in zip(observations, offsets):
        ij, xyz = _view_data(o)
        labels.append(ij + k)
        hits.append(xyz)
    return np.concatenate(labels), np.concatenate(hits)


def _score_nominal(labels: np.ndarray, hits: np.ndarray, candidates: list[np.ndarray], nominal: LaserProjector) -> list[float]:
    keys, _, directions = _lines_from([(_encode(labels), hits)])
    label_ij = _decode(keys)
    _, nominal_dirs = nominal.beams()
    nx, ny = nominal.grid_shape
    scores = []
    for s in candidates:
        xy = label_ij + s
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny)
        d = nominal_dirs[xy[inside, 0] * ny + xy[inside, 1]]
        angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(directions[inside], d), axis=1), np.sum(directions[inside] * d, axis=1)))
        scores.append(float(np.median(angle)) if angle.size else math.inf)
    return scores


def _score_centring(labels: np.ndarray, hits: np.ndarray, candidates: list[np.ndarray], grid_shape: tuple[int, int], centring: str) -> list[float]:
    nx, ny = grid_shape
    rng = np.random.default_rng(0)
    pick = rng.choice(len(labels), size=min(len(labels), 3000), replace=False) if len(labels) > 3000 else np.arange(len(labels))
    scores = []
    for s in candidates:
        xy = labels + s
        index = np.where((xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny), xy[:, 0] * ny + xy[:, 1], -1)
        lines = fit_beam_lines([index], [hits], nx * ny)
        try:
            origin, _ = common_origin(lines.points_mm, lines.directions)
            fit = fit_parametric(index[pick], hits[pick], grid_shape, lines=lines, origin_mm=origin, centring=centring)
            scores.append(min(fit.cost_by_centring.values()))
        except CalibrationError:
            scores.append(math.inf)
    return scores


def _absolute_offset(
    observations: Sequence[ViewObservation],
    offsets: Sequence[np.ndarray],
    camera: Camera,
    grid_shape: tuple[int, int],
    hint: IndexHint | None,
    *,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
) -> IndexResolution:
    """The beam index (x, y) of common label (0, 0), and how it was found.

    Per axis, in this order: a hint; every beam seen; a view that shows an end of the pattern (the next
    lattice row lies on the board, inside the image, and holds no dot). Axes still open are resolved together:
    by the nominal rig if one is given (the offset whose fitted beam lines are nearest the nominal beams), else
    by the parametric model's centring convention (the offset whose point-to-ray RMS is lowest). The decision
    is refused only when the best and second-best offsets are too close to tell apart.
    """
    if hint is not None:
        for obs, k in zip(observations, offsets):
            if obs.name == hint.view:
                ok = obs.lattice.assigned
                d = np.linalg.norm(obs.dots_uv_px[ok] - np.asarray(hint.uv_px, float), axis=1)
                label = obs.lattice.ij[ok][int(np.argmin(d))] + k
                shift = np.asarray(hint.beam_xy, np.int64) - label
                return IndexResolution(shift=(int(shift[0]), int(shift[1])), sources=("hint", "hint"), detail=f"from the index hint in {hint.view}")
        raise ValueError(f"IndexHint.view {hint.view!r} is not among the views used: {', '.join(o.name for o in observations)}")
    if nominal is not None and tuple(nominal.grid_shape) != tuple(grid_shape):
        raise CalibrationError(f"the nominal rig's grid is {nominal.grid_shape[0]}×{nominal.grid_shape[1]}, the calibration's {grid_shape[0]}×{grid_shape[1]}")
    labels_all = np.concatenate([o.lattice.ij[o.lattice.assigned] + k for o, k in zip(observations, offsets)])
    # a few stray detections adopted into a lattice beyond the grid's end must not widen the pattern: rows and
    # columns with fewer than 5 % of the fullest one's dots do not count (their dots get no beam)
    lo, hi = np.zeros(2, np.int64), np.zeros(2, np.int64)
    for axis in (0, 1):
        values, counts = np.unique(labels_all[:, axis], return_counts=True)
        kept = values[counts >= max(3, 0.05 * counts.max())]
        lo[axis], hi[axis] = kept.min(), kept.max()
    shift = np.zeros(2, np.int64)
    sources = ["", ""]
    open_axes: list[int] = []
    seen = []
    for axis, name in ((0, "x"), (1, "y")):
        extent = int(hi[axis] - lo[axis] + 1)
        size = grid_shape[axis]
        seen.append(f"{extent} of {size} beams along {name}")
        if extent > size:
            raise CalibrationError(
                f"the dots span {extent} beams along {name}, more than the grid's {size}: wrong grid size, or views mislabelled"
            )
        low_edge = any(_edge_evidence(o, k, camera, axis, -1, int(lo[axis])) for o, k in zip(observations, offsets))
        high_edge = any(_edge_evidence(o, k, camera, axis, +1, int(hi[axis])) for o, k in zip(observations, offsets))
        if extent == size:
            shift[axis], sources[axis] = -lo[axis], "extent"
        elif low_edge and not high_edge:
            shift[axis], sources[axis] = -lo[axis], "edge"
        elif high_edge and not low_edge:
            shift[axis], sources[axis] = size - 1 - hi[axis], "edge"
        elif low_edge and high_edge:
            raise CalibrationError(
                f"the pattern's both ends along {name} are seen, {extent} beams apart, but the grid has {size}: wrong grid size?"
            )
        else:
            open_axes.append(axis)
    if not open_axes:
        return IndexResolution(shift=(int(shift[0]), int(shift[1])), sources=(sources[0], sources[1]),
                               detail="; ".join(f"{n}: {s}" for n, s in zip("xy", sources)))  # fmt: skip
    ranges = []
    for axis in (0, 1):
        if axis in open_axes:
            ranges.append(range(int(-lo[axis]), int(grid_shape[axis] - 1 - hi[axis]) + 1))
        else:
            ranges.append(range(int(shift[axis]), int(shift[axis]) + 1))
    candidates = [np.array([a, b], np.int64) for a in ranges[0] for b in ranges[1]]
    labels, hits = _labelled_hits(observations, offsets)
    names = " and ".join("xy"[a] for a in open_axes)
    if nominal is not None:
        scores = _score_nominal(labels, hits, candidates, nominal)
        unit = math.degrees(nominal.beam_spacing_rad) if isinstance(nominal, ParametricLaserProjector) else _median_spacing_deg(nominal)
        source = "nominal"
    else:
        scores = _score_centring(labels, hits, candidates, (int(grid_shape[0]), int(grid_shape[1])), centring)
        source = "centring"
    order = np.argsort(scores)
    best = candidates[int(order[0])]
    table = tuple(((int(c[0]), int(c[1])), float(v)) for c, v in zip(candidates, scores))
    if len(candidates) == 1:
        margin = math.inf
    elif source == "nominal":
        margin = (scores[int(order[1])] - scores[int(order[0])]) / unit
    else:
        margin = scores[int(order[1])] / max(scores[int(order[0])], 1e-12) - 1.0
    threshold = NOMINAL_MARGIN_BEAMS if source == "nominal" else CENTRING_MARGIN
    second = candidates[int(order[1])] if len(candidates) > 1 else best
    if source == "nominal":
        detail = (f"{names} from the nominal rig: offset {tuple(int(v) for v in best)} puts the beams {scores[int(order[0])]:.3f}° (median) from the "
                  f"nominal ones, the next best {tuple(int(v) for v in second)} {scores[int(order[1])] if len(candidates) > 1 else math.nan:.3f}°; "
                  f"margin {margin:.2f} beam spacings (needs ≥ {threshold:g})")  # fmt: skip
    else:
        detail = (f"{names} from the centring convention: offset {tuple(int(v) for v in best)} fits the parametric model with point-to-ray RMS "
                  f"{scores[int(order[0])]:.4f} mm, the next best {tuple(int(v) for v in second)} "
                  f"{scores[int(order[1])] if len(candidates) > 1 else math.nan:.4f} mm; margin {100 * margin:.1f} % (needs ≥ {100 * threshold:g} %)")  # fmt: skip
    if not margin >= threshold:
        raise CalibrationError(
            f"no view shows an end of the dot pattern along {names} (seen: {', '.join(seen[a] for a in open_axes)}), and the "
            f"{'nominal rig' if source == 'nominal' else 'centring convention'} cannot tell the offsets apart ({detail}); give an "
            "index hint (a dot's pixel in one view and its beam)" + ("" if nominal is not None else " or a nominal rig")
        )
    for axis in open_axes:
        sources[axis] = source
    return IndexResolution(shift=(int(best[0]), int(best[1])), sources=(sources[0], sources[1]), margin=float(margin), candidates=table, detail=detail)


def _median_spacing_deg(projector: LaserProjector) -> float:
    nx, ny = projector.grid_shape
    _, d = projector.beams()
    d = d.reshape(nx, ny, 3)
    cos = np.sum(d[1:] * d[:-1], axis=-1)
    return float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))


# ----------------------------------------------------------------------------------------------- fitting


def fit_beam_lines(
    beam_index: Sequence[np.ndarray],
    hits_xyz_mm: Sequence[np.ndarray],
    n_beams: int,
    *,
    min_points: int = 3,
    min_span_fraction: float = 0.25,
) -> BeamLines:
    """A 3-D line per beam through its hits over all views (centroid + first right singular vector).

    A beam gets a line only with at least ``min_points`` hits spread along it over at least
    ``min_span_fraction`` of the largest spread of any beam (short, few-point lines are poorly determined);
    the others stay NaN."""
    index = np.concatenate([np.asarray(b) for b in beam_index])
    xyz = np.concatenate([np.asarray(h) for h in hits_xyz_mm])
    ok = (index >= 0) & np.all(np.isfinite(xyz), axis=1)
    index, xyz = index[ok], xyz[ok]
    points = np.full((n_beams, 3), np.nan)
    directions = np.full((n_beams, 3), np.nan)
    rms = np.full(n_beams, np.nan)
    n_views = np.bincount(index, minlength=n_beams)
    order = np.argsort(index, kind="stable")
    index, xyz = index[order], xyz[order]
    unique, start, count = np.unique(index, return_index=True, return_counts=True)
    span = np.zeros(n_beams)
    for n, s, c in zip(unique, start, count):
        if c < max(2, min_points):
            continue
        pts = xyz[s : s + c]
        centre = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
        d = vt[0] if vt[0, 2] > 0 else -vt[0]
        along = (pts - centre) @ d
        off = (pts - centre) - np.outer(along, d)
        points[n], directions[n] = centre, d
        rms[n] = float(np.sqrt(np.mean(np.sum(off**2, axis=1))))
        span[n] = float(along.max() - along.min())
    short = span < min_span_fraction * span.max()
    points[short], directions[short], rms[short] = np.nan, np.nan, np.nan
    return BeamLines(points_mm=points, directions=directions, rms_mm=rms, n_views=n_views)


def common_origin(points_mm: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares common point of lines (``Σ(I − ddᵀ) o = Σ(I − ddᵀ) p``) and each line's distance from it."""
    ok = np.all(np.isfinite(directions), axis=1)
    if ok.sum() < 2:
        raise CalibrationError(f"a common origin needs at least 2 beam lines, got {int(ok.sum())}")
    p, d = points_mm[ok], directions[ok]
    projector = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    origin = np.linalg.solve(projector.sum(axis=0), np.einsum("nij,nj->i", projector, p))
    distance = np.full(len(directions), np.nan)
    off = (origin - p) - np.sum((origin - p) * d, axis=1, keepdims=True) * d
    distance[ok] = np.linalg.norm(off, axis=1)
    return origin, distance


def _model_directions_lpu(grid_shape: tuple[int, int], alpha: float, centring: str, mirrored: bool) -> np.ndarray:
    probe = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=np.zeros(3), R_cam_from_lpu=np.eye(3),
                                     beam_spacing_rad=alpha, centring=centring, mirrored=mirrored)  # fmt: skip
    m = probe.directions_lpu()
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def _initial_alpha(lines: BeamLines, grid_shape: tuple[int, int]) -> float:
    nx, ny = grid_shape
    d = lines.directions.reshape(nx, ny, 3)
    angles = []
    for a, b in ((d[1:, :], d[:-1, :]), (d[:, 1:], d[:, :-1])):
        cos = np.sum(a * b, axis=-1)
        angles.append(np.arccos(np.clip(cos[np.isfinite(cos)], -1, 1)))
    values = np.concatenate(angles)
    if values.size == 0:
        raise CalibrationError("no two neighbouring beams were fitted: cannot estimate the beam spacing")
    return float(np.median(values))


def _kabsch(model: np.ndarray, measured: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(measured.T @ model)
    sign = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, sign]) @ vt


def fit_parametric(
    beam_index: np.ndarray,
    hits_xyz_mm: np.ndarray,
    grid_shape: tuple[int, int],
    *,
    lines: BeamLines,
    origin_mm: np.ndarray,
    centring: str = "auto",
    mirrored: bool = True,
    outlier_sigma: float = 5.0,
) -> ParametricFit:
    """Fit origin, rotation and α of the parametric LPU to 3-D hits with point-to-ray residuals.

    Parameters
    ----------
    beam_index : (P,) int array
        Beam of each hit (flat order).
    hits_xyz_mm : (P, 3) array
        The hits, camera frame.
    grid_shape : (X, Y)
    lines, origin_mm
        Free lines and common origin (the starting point).
    centring : {"auto", "hle", "symmetric"}
        ``"auto"`` fits both and keeps ``"hle"`` unless ``"symmetric"`` has a point-to-ray RMS lower by more
        than 1 %: on real and simulated data the two are nearly indistinguishable (on ``calib-hle`` they
        differ by 0.06 %, within what camera-model errors produce), and the HLE centring is the one the HLE
        files can hold.
    mirrored : bool
        The convention of the result (both describe the same beams).
    outlier_sigma : float
        Hits farther than this many robust standard deviations from their ray are dropped, once.
    """
    beam_index = np.asarray(beam_index, dtype=np.int64)
    xyz = np.asarray(hits_xyz_mm, dtype=float)
    ok = (beam_index >= 0) & np.all(np.isfinite(xyz), axis=1)
    beam_index, xyz = beam_index[ok], xyz[ok]
    if len(xyz) < 10:
        raise CalibrationError(f"the parametric fit needs hits, got {len(xyz)}")
    centrings = ("hle", "symmetric") if centring == "auto" else (centring,)
    alpha0 = _initial_alpha(lines, grid_shape)
    fitted = lines.fitted
    results = {}
    for cent in centrings:
        model0 = _model_directions_lpu(grid_shape, alpha0, cent, mirrored)
        R0 = _kabsch(model0[fitted], lines.directions[fitted])
        i_x, i_y = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=np.zeros(3), R_cam_from_lpu=np.eye(3),
                                            beam_spacing_rad=alpha0, centring=cent).centred_indices()  # fmt: skip
        sign = -1.0 if mirrored else 1.0

        def directions(params: np.ndarray) -> np.ndarray:
            R = R0 @ Rotation.from_rotvec(params[3:6]).as_matrix()
            alpha = math.exp(params[6])
            m = np.stack([sign * np.tan(i_x * alpha), sign * np.tan(i_y * alpha), np.ones_like(i_x)], axis=-1)
            d = m @ R.T
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        def residuals(params: np.ndarray, index: np.ndarray, points: np.ndarray) -> np.ndarray:
            d = directions(params)[index]
            rel = points - params[:3]
            return (rel - np.sum(rel * d, axis=1, keepdims=True) * d).ravel()

        x0 = np.concatenate([origin_mm, np.zeros(3), [math.log(alpha0)]])
        index, points = beam_index, xyz
        n_outliers = 0
        for attempt in range(2):
            solution = least_squares(residuals, x0, args=(index, points), method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12)
            dist = np.linalg.norm(solution.fun.reshape(-1, 3), axis=1)
            robust = float(np.median(dist)) / 1.1774  # σ of a 2-D Gaussian from the median distance
            keep = dist <= outlier_sigma * max(robust, 1e-9)
            if attempt == 0 and not keep.all():
                n_outliers = int((~keep).sum())
                index, points, x0 = index[keep], points[keep], solution.x
                continue
            break
        dist = np.linalg.norm(solution.fun.reshape(-1, 3), axis=1)
        rms = float(np.sqrt(np.mean(dist**2)))
        results[cent] = (rms, solution, R0, directions, index, dist, n_outliers)
    best = centrings[0]
    if len(centrings) == 2 and results["symmetric"][0] < (1.0 - _CENTRING_MARGIN) * results["hle"][0]:
        # the two centrings differ only through tan(i·α) ≠ i·tan(α), which small systematic errors (an
        # imperfect camera model) can mimic: keep the HLE centring (writable as the HLE pair) unless the
        # symmetric one fits clearly better
        best = "symmetric"
    rms, solution, R0, _, index, dist, n_outliers = results[best]
    params = solution.x
    R = R0 @ Rotation.from_rotvec(params[3:6]).as_matrix()
    alpha = math.exp(params[6])
    projector = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=params[:3], R_cam_from_lpu=R,
                                         beam_spacing_rad=alpha, centring=best, mirrored=mirrored)  # fmt: skip
    J = solution.jac
    dof = max(1, J.shape[0] - J.shape[1])
    sigma2 = float(np.sum(solution.fun**2)) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        std = np.full(7, np.nan)
    n_beams = grid_shape[0] * grid_shape[1]
    sums = np.bincount(index, weights=dist**2, minlength=n_beams)
    counts = np.bincount(index, minlength=n_beams)
    with np.errstate(invalid="ignore", divide="ignore"):
        beam_rms = np.where(counts > 0, np.sqrt(sums / np.maximum(counts, 1)), np.nan)
    # rotation std: body-frame perturbation → camera-frame small angles have the same magnitudes
    return ParametricFit(
        projector=projector, rms_mm=rms, beam_rms_mm=beam_rms, std_origin_mm=std[:3],
        std_rotation_rad=np.abs(R0 @ std[3:6]), std_beam_spacing_rad=float(alpha * std[6]),
        cost_by_centring={k: v[0] for k, v in results.items()}, n_points=int(len(index)), n_outliers=n_outliers,
    )


# ----------------------------------------------------------------------------------------------- driver


def calibrate_lpu(
    views: Sequence[LaserView],
    camera: Camera,
    board: BoardSpec,
    grid_shape: tuple[int, int],
    *,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    min_views: int = 3,
    progress: Callable[[str, int, int], None] | None = None,
    complete_corners: bool = True,
) -> LaserCalibration:
    """Calibrate the LPU from board views with the laser grid on.

    Parameters
    ----------
    views : sequence of LaserView
    camera : Camera
        The calibrated camera (intrinsics and distortion).
    board : BoardSpec
    grid_shape : (X, Y)
        Beams of the LPU per axis.
    axes : (str, str)
        Image directions that +x and +y beam indices point towards (see
        :func:`~vocalgrid.toolkit.calibration.grid.index_lattice`); default: +x left, +y up (HLE).
    hint : IndexHint, optional
        Fixes the absolute grid index; by default it comes from the pattern's edges, else from ``nominal``,
        else from the centring convention (see :class:`IndexResolution`).
    nominal : LaserProjector, optional
        A nominal LPU (e.g. the ``hle`` preset's) for the absolute index when no view shows an end of the
        pattern: the offset whose beams are nearest the nominal ones.
    centring : {"auto", "hle", "symmetric"}
    min_views : int
        Fewest usable views (≥ 3).
    progress : callable, optional
        ``progress(stage, done, total)``.
    complete_corners : bool
        ChArUco boards: add the corners that OpenCV's interpolation leaves out from each board's pose (see
        :func:`observe_view`).

    Raises
    ------
    CalibrationError
        Too few views, or a view whose laser grid is not found (the message names the view).
    BoardNotFound
        A view without a board (the message names the view).
    """
    min_views = max(3, int(min_views))
    if len(views) < min_views:
        raise CalibrationError(f"LPU calibration needs at least {min_views} views, got {len(views)}")
    observations = []
    failed: dict[str, str] = {}
    for k, view in enumerate(views):
        try:
            observations.append(observe_view(view, camera, board, axes=axes, complete_corners=complete_corners))
        except (BoardNotFound, CalibrationError) as error:  # a view without a usable board or grid is left out
            failed[view.name] = str(error)
            log.warning("%s", error)
        if progress is not None:
            progress("views", k + 1, len(views))
    if len(observations) < min_views:
        raise CalibrationError(
            f"LPU calibration needs at least {min_views} views with a board and a laser grid, got {len(observations)} of {len(views)}: "
            + "; ".join(failed.values())
        )
    result = calibrate_lpu_from_observations(observations, camera, grid_shape, hint=hint, nominal=nominal, centring=centring, min_views=min_views)
    if failed:
        result = dataclasses.replace(result, rejected_views={**failed, **result.rejected_views})
    return result


def calibrate_lpu_from_observations(
    observations: Sequence[ViewObservation],
    camera: Camera,
    grid_shape: tuple[int, int],
    *,
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    min_views: int = 3,
) -> LaserCalibration:
    """The multi-view part of :func:`calibrate_lpu`, from :func:`observe_view` / :func:`observe_points` results."""
    min_views = max(3, int(min_views))
    if len(observations) < min_views:
        raise CalibrationError(f"LPU calibration needs at least {min_views} views with a laser grid, got {len(observations)}")
    nx, ny = (int(v) for v in grid_shape)
    offsets, problems = align_views(observations)
    used = [i for i, k in enumerate(offsets) if k is not None]
    if len(used) < min_views:
        raise CalibrationError(
            f"only {len(used)} views could be aligned (need {min_views}): " + "; ".join(f"{k}: {v}" for k, v in problems.items())
        )
    obs_used = [observations[i] for i in used]
    off_used = [offsets[i] for i in used]
    index_resolution = _absolute_offset(obs_used, off_used, camera, (nx, ny), hint, nominal=nominal, centring=centring)
    shift = np.asarray(index_resolution.shift, np.int64)
    beam_index, hits = [], []
    for obs, k in zip(obs_used, off_used):
        xy = obs.lattice.ij + k + shift
        inside = obs.lattice.assigned & (xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny)
        index = np.where(inside, xy[:, 0] * ny + xy[:, 1], -1)
        beam_index.append(index)
        hits.append(obs.hits_xyz_mm)
    lines = fit_beam_lines(beam_index, hits, nx * ny)
    origin, _ = common_origin(lines.points_mm, lines.directions)
    parametric = fit_parametric(np.concatenate(beam_index), np.concatenate(hits), (nx, ny), lines=lines, origin_mm=origin, centring=centring)
    # free lines: beams never fitted take the parametric line
    p_origins, p_dirs = parametric.projector.beams()
    fitted = lines.fitted
    origins = np.where(fitted[:, None], lines.points_mm, p_origins)
    dirs = np.where(fitted[:, None], lines.directions, p_dirs)
    beam_lines = BeamLineLaserProjector(grid_shape=(nx, ny), origins_mm=origins, directions=dirs)
    _, spread = common_origin(lines.points_mm, lines.directions)
    rejected = dict(problems)
    return LaserCalibration(
        rig=Rig(camera=camera, projector=parametric.projector),
        rig_beam_lines=Rig(camera=camera, projector=beam_lines),
        parametric=parametric, lines=lines, origin_mm=origin, origin_spread_mm=spread,
        views=tuple(obs_used), beam_index=tuple(beam_index), rejected_views=rejected,
        offsets=tuple((int(a), int(b)) for a, b in (k + shift for k in off_used)), index=index_resolution,
    )
