"""Shared pieces of the labellers: the result type, input checks and the epipolar geometry of a rig.

Everything here works for any :class:`~vocalgrid.toolkit.geometry.Rig` (parametric or per-beam-line LPU, any
grid size); no constant of a particular rig or simulator is assumed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..geometry import Plane, Rig
from ..geometry.projector import BeamLineLaserProjector, ParametricLaserProjector
from ..geometry.triangulation import Triangulation, closest_points_between_lines

__all__ = [
    "Correspondence",
    "EpipolarGeometry",
    "MAX_LPU_CORRECTION_RAD",
    "as_dots",
    "corrected_rig",
    "finish",
    "fit_lpu_correction",
]


@dataclass(frozen=True)
class Correspondence:
    """Beam labels of the laser dots of one frame.

    Attributes
    ----------
    beam_index : (M,) int64 array
        Flat beam index ``n = x·Y + y`` of each input dot; ``-1`` = unlabelled.
    xyz_mm : (M, 3) float array
        Triangulated point of each labelled dot (on the beam line, camera frame, mm); NaN when unlabelled.
    residual_px : (M,) float array
        Reprojection error of the triangulated point (px, distorted image); NaN when unlabelled.
    method : str
        The labeller that produced it (``"ours"``, ``"rhc"``, ``"ga"``, ``"ms"``).
    grid_shape : tuple of int
        ``(X, Y)`` of the laser grid.
    n_hypotheses : int
        How many global hypotheses (seeds, offsets) the labeller scored (a diagnostic).
    offset : (int, int) or None
        The global grid offset ``ours`` chose for the frame's largest lattice patch (None for the baselines).
    offset_margin : float
        Runner-up offset's cost minus the winner's, in dot equivalents (NaN when not scored).
    offset_confidence : float
        The winner's share of the offsets' likelihoods (1 = unambiguous, 0.5 = a tie; NaN when not scored).
    ambiguous : bool
        The labeller found no clear global offset and left the frame unlabelled instead of guessing.
    shape_confidence : float
        ``ours`` on a frame that misfits its calibration: the share of the offsets' likelihoods held by the
        offsets that give the winner's 3-D points (a step of the grid index there trades against a turn
        of the LPU by one beam angle; the surface is the same). The frame is labelled when this is clear
        even if the index is not (NaN when not scored).
    equivalent_offsets : tuple of (int, int)
        Those other offsets (the grid index may be any of them; the points are the same).
    offset_candidates : tuple of (dx, dy, share, median depth mm)
        ``ours``, where offsets were decided over the whole frame: each, as its step from the chosen one, with
        its likelihood share and the median depth its labels triangulate to (:class:`~.offsets.OffsetChoice`).
    lpu_correction_rad : (float, float, float)
        The small LPU rotation (rotation vector, rad, camera frame) the labeller fitted because the frame
        misfits the calibration (:func:`fit_lpu_correction`); ``xyz_mm`` and ``residual_px`` are then those of
        :func:`corrected_rig`. Zeros when none was needed.
    residual_gate_px : float
        The reprojection limit (px) the labels were kept within (:func:`corrected_residual_gate` where an LPU
        correction was fitted); NaN when none was applied. Whoever carries the labels on (the tracker) keeps
        them within it too.
    """

    beam_index: np.ndarray
    xyz_mm: np.ndarray
    residual_px: np.ndarray
    method: str
    grid_shape: tuple[int, int]
    n_hypotheses: int = 0
    offset: tuple[int, int] | None = None
    offset_margin: float = math.nan
    offset_confidence: float = math.nan
    ambiguous: bool = False
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_confidence: float = math.nan
    equivalent_offsets: tuple[tuple[int, int], ...] = ()
    offset_candidates: tuple[tuple[int, int, float, float], ...] = ()
    residual_gate_px: float = math.nan

    @property
    def decisive_confidence(self) -> float:
        """What decides whether the labels stand: the offset's confidence, or the shape's where the offsets it
        cannot tell apart give the same points (:func:`decisive_confidence`)."""
        return decisive_confidence(self.offset_confidence, self.shape_confidence)

    def __post_init__(self) -> None:
        index = np.asarray(self.beam_index)
        if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
            raise ValueError(
                f"Correspondence.beam_index must be a 1-D integer array, got {index.dtype} {index.shape}"
            )
        m = len(index)
        if np.shape(self.xyz_mm) != (m, 3):
            raise ValueError(f"Correspondence.xyz_mm must have shape ({m}, 3), got {np.shape(self.xyz_mm)}")
        if np.shape(self.residual_px) != (m,):
            raise ValueError(
                f"Correspondence.residual_px must have shape ({m},), got {np.shape(self.residual_px)}"
            )
        n_beams = self.grid_shape[0] * self.grid_shape[1]
        if m and (index.min() < -1 or index.max() >= n_beams):
            raise ValueError(
                f"Correspondence.beam_index must lie in [-1, {n_beams}), got {index.min()}..{index.max()}"
            )
        labelled = index[index >= 0]
        if len(np.unique(labelled)) != len(labelled):
            raise ValueError("Correspondence.beam_index must label each beam at most once")

    @property
    def labelled(self) -> np.ndarray:
        """(M,) bool: the dot received a label."""
        return self.beam_index >= 0

    @property
    def n_labelled(self) -> int:
        return int(self.labelled.sum())

    @property
    def grid_xy(self) -> np.ndarray:
        """(M, 2) int64 grid indices ``(x, y)`` of each dot; ``(-1, -1)`` when unlabelled."""
        xy = np.stack(np.divmod(self.beam_index, self.grid_shape[1]), axis=-1).astype(np.int64)
        xy[~self.labelled] = -1
        return xy


def as_dots(uv_px: object) -> np.ndarray:
    """Validate dot positions: a finite (M, 2) float array (M may be 0)."""
    try:
        uv = np.asarray(uv_px, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"uv_px must be a numeric (M, 2) array: {error}") from None
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv_px must have shape (M, 2), got {uv.shape}")
    if not np.all(np.isfinite(uv)):
        raise ValueError("uv_px must be finite (drop undetected dots instead of passing NaN)")
    return uv


def check_depth_range(depth_range_mm: object) -> tuple[float, float] | None:
    if depth_range_mm is None:
        return None
    try:
        near, far = (float(v) for v in depth_range_mm)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"depth_range_mm must be (near, far) in mm, got {depth_range_mm!r}") from None
    if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
        raise ValueError(f"depth_range_mm must satisfy 0 < near < far, got {depth_range_mm!r}")
    return near, far


@dataclass(frozen=True, eq=False)
class EpipolarGeometry:
    """Per-rig quantities the labellers share (computed once per call).

    Each beam line and the camera centre span an *epipolar plane*; a dot can only come from beams whose
    plane contains (nearly) its viewing ray. The perpendicular distance of a dot to a beam's projected line
    is measured in the undistorted image and converted to pixels with the mean focal length.
    """

    rig: Rig
    origins_mm: np.ndarray = field(init=False)
    directions: np.ndarray = field(init=False)
    plane_normals: np.ndarray = field(init=False)  # (N, 3) o × d, scaled so that ‖(n_x, n_y)‖ = 1
    grid_xy: np.ndarray = field(init=False)  # (N, 2) int
    focal_px: float = field(init=False)

    def __post_init__(self) -> None:
        origins, directions = self.rig.beams()
        normals = np.cross(origins, directions)
        scale = np.linalg.norm(normals[:, :2], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            normals = normals / np.where(scale > 1e-12, scale, np.nan)[:, None]
        camera = self.rig.camera
        object.__setattr__(self, "origins_mm", origins)
        object.__setattr__(self, "directions", directions)
        object.__setattr__(self, "plane_normals", normals)
        object.__setattr__(self, "grid_xy", self.rig.projector.grid_xy())
        object.__setattr__(self, "focal_px", 0.5 * (camera.fx_px + camera.fy_px))

    @property
    def grid_shape(self) -> tuple[int, int]:
        return self.rig.grid_shape

    @cached_property
    def _scaled_normals_t(self) -> np.ndarray:
        """(3, N) plane normals times the focal length, contiguous for the matrix product."""
        return np.ascontiguousarray((self.plane_normals * self.focal_px).T)

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(M, 3) unit viewing rays of distorted pixels."""
        return self.rig.camera.unproject(uv_px)

    def label_residual_px(self, uv_px: np.ndarray, beam_index: np.ndarray) -> np.ndarray:
        """(M,) distance (undistorted px) of each labelled dot from its beam's epipolar line; NaN
        unlabelled."""
        index = np.asarray(beam_index, dtype=np.int64)
        result = np.full(len(index), np.nan)
        labelled = np.flatnonzero(index >= 0)
        if labelled.size:
            rays = self.rays(np.asarray(uv_px, float)[labelled])
            with np.errstate(invalid="ignore", divide="ignore"):
                normalised = rays / rays[:, 2:3]
                result[labelled] = (
                    np.abs(np.sum(normalised * self.plane_normals[index[labelled]], axis=1)) * self.focal_px
                )
        return result

    def residual_matrix_px(self, rays: np.ndarray) -> np.ndarray:
        """(M, N) distance (undistorted px) from each dot to each beam's projected line."""
        normalised = rays / rays[:, 2:3]
        with np.errstate(invalid="ignore"):
            residual = normalised @ self._scaled_normals_t
            return np.abs(residual, out=residual)

    def beam_depth_mm(self, rays: np.ndarray, dots: np.ndarray, beams: np.ndarray) -> np.ndarray:
        """Camera depth (z, mm) of the beam point closest to each (dot, beam) ray pair; NaN behind either."""
        s_cam, s_beam, _, on_beam = closest_points_between_lines(
            np.zeros((len(dots), 3)), rays[dots], self.origins_mm[beams], self.directions[beams]
        )
        z = on_beam[:, 2]
        with np.errstate(invalid="ignore"):
            return np.where((s_cam > 0) & (s_beam > 0) & (z > 0), z, np.nan)

    def beam_uv_at_depth(self, depth_mm: np.ndarray, beams: np.ndarray | None = None) -> np.ndarray:
        """(K, 2) distorted pixel of beams (all when ``beams`` is None) at camera depths ``depth_mm`` (K,)."""
        origins = self.origins_mm if beams is None else self.origins_mm[beams]
        directions = self.directions if beams is None else self.directions[beams]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (np.asarray(depth_mm, dtype=float) - origins[:, 2]) / directions[:, 2]
            s = np.where(s > 0, s, np.nan)
        return self.rig.camera.project(origins + s[:, None] * directions)

    def epipolar_direction(self, depth_mm: np.ndarray, beams: np.ndarray, step_mm: float = 0.5) -> np.ndarray:
        """(K, 2) unit image direction in which beam ``beams`` moves as depth grows, at ``depth_mm``."""
        near = self.beam_uv_at_depth(np.asarray(depth_mm) - step_mm, beams)
        far = self.beam_uv_at_depth(np.asarray(depth_mm) + step_mm, beams)
        delta = far - near
        with np.errstate(invalid="ignore", divide="ignore"):
            return delta / np.linalg.norm(delta, axis=1, keepdims=True)

    def grid_steps_px(self, depth_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted dot positions on the plane ``z = depth_mm`` and their image step per grid index.

        Returns ``uv_px`` (N, 2) and the image displacement for ``x + 1`` and ``y + 1`` (N, 2 each, central
        differences in grid space; NaN where a beam misses the plane or the image model).
        """
        nx, ny = self.grid_shape
        hits = self.rig.beam_hits(Plane.at_depth(depth_mm))
        uv = np.where(hits.in_front[:, None], hits.uv_px, np.nan).reshape(nx, ny, 2)
        step_x = _grid_gradient(uv, 0).reshape(-1, 2)
        step_y = _grid_gradient(uv, 1).reshape(-1, 2)
        return uv.reshape(-1, 2), step_x, step_y

    def nominal_spacing_px(self, depth_mm: float) -> float:
        """Median image distance between grid neighbours on the plane ``z = depth_mm``."""
        _, step_x, step_y = self.grid_steps_px(depth_mm)
        lengths = np.concatenate([np.linalg.norm(step_x, axis=1), np.linalg.norm(step_y, axis=1)])
        lengths = lengths[np.isfinite(lengths)]
        if not lengths.size:
            raise ValueError(f"the rig's grid does not project into the camera at depth {depth_mm} mm")
        return float(np.median(lengths))

    def candidate_pairs(
        self, rays: np.ndarray, max_residual_px: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All (dot, beam) pairs within ``max_residual_px`` of the beam's line and in front of camera and LPU.

        Returns ``dots, beams`` (K,) int, ``residual_px`` (K,) and ``depth_mm`` (K,).
        """
        residual = self.residual_matrix_px(rays)
        with np.errstate(invalid="ignore"):
            dots, beams = np.nonzero(residual < max_residual_px)
        depth = self.beam_depth_mm(rays, dots, beams)
        keep = np.isfinite(depth)
        return dots[keep], beams[keep], residual[dots[keep], beams[keep]], depth[keep]

    def typical_depth_mm(self, rays: np.ndarray) -> float:
        """A data-derived working depth: the median depth of the dots' candidate pairs (NaN if none).

        Used only to predict image step vectors and spacing, which depend weakly on depth.
        """
        # A generous gate: the angle between neighbouring beams, in pixels, halved.
        spread = self._beam_spread_px()
        _, _, _, depth = self.candidate_pairs(rays, 0.5 * spread)
        return float(np.median(depth)) if depth.size else math.nan

    def _beam_spread_px(self) -> float:
        """Median angle between grid-neighbouring beam directions, times the focal length (px)."""
        nx, ny = self.grid_shape
        d = self.directions.reshape(nx, ny, 3)
        angles = []
        if nx > 1:
            angles.append(np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=-1), -1, 1)).ravel())
        if ny > 1:
            angles.append(np.arccos(np.clip(np.sum(d[:, 1:] * d[:, :-1], axis=-1), -1, 1)).ravel())
        if not angles:
            raise ValueError("a 1×1 laser grid has no neighbouring beams to label against")
        return float(np.median(np.concatenate(angles))) * self.focal_px


def _grid_gradient(uv: np.ndarray, axis: int) -> np.ndarray:
    """Central (one-sided at the ends) differences of an (X, Y, 2) array along grid ``axis``."""
    n = uv.shape[axis]
    if n < 2:
        return np.full_like(uv, np.nan)
    return np.gradient(uv, axis=axis)


#: Least reprojection limit (px) for labels triangulated with a fitted LPU correction (the tracker's
#: default gate). Where the corrected rig leaves larger residuals on most dots (a real frame: its dots at
#: the edge of a dark fold or crack are biased by a pixel or two), the limit follows them
#: (:func:`corrected_residual_gate`).
CORRECTED_MAX_RESIDUAL_PX = 2.0
#: ... and the most, as a share of the dot spacing: the labeller's own candidate gate (``candidate_gate`` of
#: :func:`.ours.label_ours`). The nearest other beam's epipolar line lies about 0.45 spacings away.
CORRECTED_GATE_SHARE = 0.3


def corrected_residual_gate(rig: Rig, uv_px: np.ndarray, beam_index: np.ndarray) -> float:
    """The reprojection limit (px) for the labels ``beam_index`` of the dots ``uv_px`` under a rig whose LPU
    correction was fitted to them.

    Four robust standard deviations of their residuals (σ = median / 0.6745, the re-assignment's rule
    for its across-line tolerance), at least :data:`CORRECTED_MAX_RESIDUAL_PX` and at most
    :data:`CORRECTED_GATE_SHARE` of the dot spacing at their median depth. On renders the residuals are
    about a tenth of a pixel, so the limit is the least one. On the real HLE frames their median is
    0.35–0.9 px and the limit 2.1–2.9 px: on DD it keeps 12–13 labels that a 2 px limit dropped, each on
    the lattice of its neighbours.

    Parameters
    ----------
    rig : Rig
        The corrected rig.
    uv_px : (M, 2) float array
        Dot centres (distorted pixels).
    beam_index : (M,) int array
        Flat beam index per dot, -1 = unlabelled.

    Returns
    -------
    float
        The limit (px); :data:`CORRECTED_MAX_RESIDUAL_PX` with fewer than 10 labels.
    """
    labelled = np.flatnonzero(np.asarray(beam_index) >= 0)
    if labelled.size < 10:
        return CORRECTED_MAX_RESIDUAL_PX
    return _residual_gate_of(rig, rig.triangulate(uv_px[labelled], np.asarray(beam_index)[labelled]))


def _residual_gate_of(rig: Rig, result: Triangulation) -> float:
    """:func:`corrected_residual_gate` of labels triangulated already (``result``, with no residual limit)."""
    valid = result.valid & np.isfinite(result.residual_px)
    if valid.sum() < 10:
        return CORRECTED_MAX_RESIDUAL_PX
    sigma = float(np.median(result.residual_px[valid])) / 0.6745
    spacing = EpipolarGeometry(rig).nominal_spacing_px(float(np.median(result.xyz_mm[valid, 2])))
    ceiling = max(CORRECTED_MAX_RESIDUAL_PX, CORRECTED_GATE_SHARE * spacing)
    return float(np.clip(4.0 * sigma, CORRECTED_MAX_RESIDUAL_PX, ceiling))


def compose_rotations(
    after: tuple[float, float, float] | np.ndarray, before: tuple[float, float, float] | np.ndarray
) -> tuple[float, float, float]:
    """The rotation vector of turning by ``before``, then by ``after`` (as :func:`corrected_rig` applies them:
    ``corrected_rig(corrected_rig(rig, before), after) == corrected_rig(rig, compose_rotations(after,
    before))``).

    Parameters
    ----------
    after, before : (3,) float
        Rotation vectors (camera frame, rad): ``before`` is applied first.

    Returns
    -------
    (float, float, float)
        The rotation vector (camera frame, rad) of the composed turn ``R(after) · R(before)``.
    """
    turn = Rotation.from_rotvec(np.asarray(after, float)) * Rotation.from_rotvec(np.asarray(before, float))
    return tuple(float(v) for v in turn.as_rotvec())  # type: ignore[return-value]


def corrected_rig(rig: Rig, rotation_rad: tuple[float, float, float]) -> Rig:
    """``rig`` with its LPU turned about its own origin by the rotation vector ``rotation_rad`` (camera
    frame).

    A real recording can miss the published calibration's epipolar lines by a pixel to a few spacings: the
    LPU sits a little differently on the endoscope than when it was calibrated. Turning the beams by a
    small angle puts them back through their dots. A zero vector returns ``rig`` itself.

    Parameters
    ----------
    rig : Rig
        Camera and LPU.
    rotation_rad : (3,) float
        Rotation vector (camera frame, rad; its length is the angle). A parametric LPU turns about its
        origin (``R_cam_from_lpu`` is premultiplied); a beam-line LPU about the mean of its beams' origins.

    Returns
    -------
    Rig
        A new rig with the turned projector and the same camera (``rig`` itself for a zero vector).
    """
    rotvec = np.asarray(rotation_rad, dtype=float).reshape(3)
    if not np.any(rotvec):
        return rig
    turn = Rotation.from_rotvec(rotvec).as_matrix()
    projector = rig.projector
    if isinstance(projector, ParametricLaserProjector):
        turned = dataclasses.replace(projector, R_cam_from_lpu=turn @ projector.R_cam_from_lpu)
    else:
        origins, directions = projector.beams()
        centre = origins.mean(axis=0)
        turned = BeamLineLaserProjector(
            grid_shape=projector.grid_shape,
            origins_mm=centre + (origins - centre) @ turn.T,
            directions=directions @ turn.T,
        )
    return dataclasses.replace(rig, projector=turned)


#: The largest LPU turn (rad) :func:`fit_lpu_correction` fits by default (8.6°, about each axis). The HLE
#: frames need 1.5–4.5° on top of the roll measured from the lattice; a crop moved by 20 px more needs about
#: 7° (DD shifted so: 70 labels with a 5.7° box, 95 with this one; the moved-rig renders are unchanged).
MAX_LPU_CORRECTION_RAD = 0.15


def fit_lpu_correction(rig: Rig, uv_px: np.ndarray, beam_index: np.ndarray, *,
                       max_angle_rad: float = MAX_LPU_CORRECTION_RAD,
                       start_rad: tuple[float, float, float] | None = None) -> tuple[float, float, float]:
    """The small LPU rotation (rad, camera frame) that puts labelled dots on their beams' epipolar lines.

    Robust least squares (soft-L1, 1 px scale) of the dots' signed epipolar residuals over the rotation
    vector, from zero. The rotation about the camera–LPU baseline leaves every epipolar plane in place; a
    weak pull towards zero fixes it. Returns zeros with fewer than 6 labelled dots or when the fit leaves
    the ±``max_angle_rad`` box.

    With ``start_rad`` (a larger turn already found, e.g. the LPU's roll from the lattice's orientation) the
    small rotation is fitted on top of it and the two are returned composed; ``start_rad`` itself where the
    fit fails.

    Parameters
    ----------
    rig : Rig
        Camera and LPU.
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row).
    beam_index : (M,) int array
        Flat beam index ``n = x·Y + y`` per dot, -1 = unlabelled (left out).
    max_angle_rad : float
        Largest component (rad) of the fitted rotation vector; a fit beyond it returns zeros.
    start_rad : (3,) float, optional
        A turn (rotation vector, camera frame, rad) already found; the fit starts from the rig turned by it.

    Returns
    -------
    (float, float, float)
        The rotation vector (camera frame, rad) for :func:`corrected_rig`; zeros when nothing was fitted.
    """
    from scipy.optimize import least_squares

    if start_rad is not None and any(start_rad):
        extra = fit_lpu_correction(
            corrected_rig(rig, start_rad), uv_px, beam_index, max_angle_rad=max_angle_rad
        )
        return compose_rotations(extra,
                                 start_rad) if any(extra) else tuple(float(v) for v in start_rad)  # type: ignore[return-value]
    labelled = np.flatnonzero(np.asarray(beam_index) >= 0)
    if labelled.size < 6:
        return (0.0, 0.0, 0.0)
    rays = rig.camera.unproject(uv_px[labelled])
    keep = np.all(np.isfinite(rays), axis=1)
    labelled, rays = labelled[keep], rays[keep]
    if labelled.size < 6:
        return (0.0, 0.0, 0.0)
    normalised = rays / rays[:, 2:3]
    beams = np.asarray(beam_index)[labelled]
    focal = 0.5 * (rig.camera.fx_px + rig.camera.fy_px)

    def residual(rotvec: np.ndarray) -> np.ndarray:
        origins, directions = corrected_rig(rig, tuple(rotvec)).beams()
        normals = np.cross(origins[beams], directions[beams])
        normals /= np.linalg.norm(normals[:, :2], axis=1, keepdims=True)
        return np.concatenate([focal * np.sum(normalised * normals, axis=1), 1e-3 * focal * rotvec])

    solution = least_squares(residual, np.zeros(3), loss="soft_l1", f_scale=1.0, x_scale=1e-3)
    if not solution.success or np.max(np.abs(solution.x)) > max_angle_rad:
        return (0.0, 0.0, 0.0)
    return tuple(float(v) for v in solution.x)  # type: ignore[return-value]


def decisive_confidence(offset_confidence: float, shape_confidence: float) -> float:
    """The confidence of the offset, or of the shape when the offsets it cannot tell apart all give the same
    3-D points (``shape_confidence``, NaN when not scored; a frame that misfits its calibration, where a step
    of the grid index trades against a turn of the LPU by one beam angle)."""
    return max(offset_confidence, shape_confidence) if math.isfinite(shape_confidence) else offset_confidence


def finish(
    rig: Rig,
    uv_px: np.ndarray,
    beam_index: np.ndarray,
    method: str,
    *,
    max_gap_mm: float | None = None,
    max_residual_px: float | None = None,
    n_hypotheses: int = 0,
    offset: tuple[int, int] | None = None,
    offset_margin: float = math.nan,
    offset_confidence: float = math.nan,
    ambiguous: bool = False,
    correct_lpu: bool = False,
    shape_confidence: float = math.nan,
    equivalent_offsets: tuple[tuple[int, int], ...] = (),
    offset_candidates: tuple[tuple[int, int, float, float], ...] = (),
    lpu_start_rad: tuple[float, float, float] | None = None,
) -> Correspondence:
    """Triangulate the labelled dots and build the :class:`Correspondence`.

    Labels whose triangulation is invalid (behind the camera or LPU, or beyond the optional gap /
    reprojection limits) are removed: the filter is applied, not only computed. With ``correct_lpu`` a
    small LPU rotation is first fitted to the labels (:func:`fit_lpu_correction`) and the points are
    triangulated with :func:`corrected_rig` (fitted on top of ``lpu_start_rad`` when given).
    """
    correction = (
        fit_lpu_correction(rig, uv_px, beam_index, start_rad=lpu_start_rad)
        if correct_lpu
        else (0.0, 0.0, 0.0)
    )
    rig = corrected_rig(rig, correction)
    # a fitted correction explains the labels as well as the dots' centres allow: one it leaves off by more
    # than their spread is doubtful (the limit is measured on the same triangulation)
    gate_measured = any(correction) and max_residual_px is None
    index = np.asarray(beam_index, dtype=np.int64).copy()
    m = len(uv_px)
    xyz = np.full((m, 3), np.nan)
    residual = np.full(m, np.nan)
    labelled = np.flatnonzero(index >= 0)
    if gate_measured:
        max_residual_px = CORRECTED_MAX_RESIDUAL_PX
    if labelled.size:
        result = rig.triangulate(
            uv_px[labelled], index[labelled], max_gap_mm=max_gap_mm,
            max_residual_px=None if gate_measured else max_residual_px,
        )
        if gate_measured:
            if labelled.size >= 10:
                max_residual_px = _residual_gate_of(rig, result)
            with np.errstate(invalid="ignore"):
                kept = result.valid & (result.residual_px <= max_residual_px)
                result = dataclasses.replace(result, valid=kept)
        good = result.valid
        index[labelled[~good]] = -1
        xyz[labelled[good]] = result.xyz_mm[good]
        residual[labelled[good]] = result.residual_px[good]
    return Correspondence(
        beam_index=index,
        xyz_mm=xyz,
        residual_px=residual,
        method=method,
        grid_shape=rig.grid_shape,
        n_hypotheses=n_hypotheses,
        offset=offset,
        offset_margin=offset_margin,
        offset_confidence=offset_confidence,
        ambiguous=ambiguous,
        lpu_correction_rad=correction,
        shape_confidence=shape_confidence,
        equivalent_offsets=tuple(equivalent_offsets),
        offset_candidates=tuple(offset_candidates),
        residual_gate_px=math.nan if max_residual_px is None else float(max_residual_px),
    )


def nearest_free(tree: cKDTree, point: np.ndarray, free: np.ndarray, radius: float, k: int = 6) -> int:
    """Index of the nearest dot to ``point`` within ``radius`` that is still ``free``; -1 if none."""
    distances, indices = tree.query(point, k=min(k, tree.n), distance_upper_bound=radius)
    for distance, index in zip(np.atleast_1d(distances), np.atleast_1d(indices)):
        if not np.isfinite(distance):
            break
        if free[index]:
            return int(index)
    return -1
