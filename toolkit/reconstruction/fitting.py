"""Fit the BM5 control nets of both folds to the triangulated points of every frame.

Method (per fold, all frames at once; vocal-fold frame, see :mod:`.alignment`)
---------------------------------------------------------------------------
1. **Template.** The M5 profile (``FitOptions.profile``; Scherer's defaults) is placed per fold from the
   whole sequence's points: superior surface at the median point height, medial tip at the median over
   frames of the smallest lateral distance, lateral extent half a dot spacing past the 98th percentile of
   the lateral distances, A–P range from the points' A–P extent (plus half the median dot spacing), so no
   frame-0 sizing. With a glottis outline, the medial edge's lateral position per A–P bin is a constraint.
2. **Parameters.** Each point gets surface parameters ``(u, v)``: first the closest point on the template's
   profile (``u``) and its A–P position (``v``), then Gauss–Newton closest-point updates on the current fit.
3. **Control points** by linear least squares on the displacement ``D = C − C_template`` of the control
   net (the three coordinates share one system per frame):

   ``Σ_i w_i ‖B_i·(C_template + D) − p_i‖² + λ_s‖L·D‖² + λ_r‖D‖² + λ_t Σ_{f'=f±1}‖D_f − D_f'‖²``

   with ``L`` the second differences of the net along ``u`` and ``v`` (a smooth, as-rigid-as-possible-like
   deformation), ``λ_r`` a weak pull to the template and ``λ_t`` the temporal coherence. The control
   points of the unseen inferior and lateral segments (and the seam column where the profile's ends meet)
   are held at the template ("inferior part constrained"), so only the others are unknowns; solved by Jacobi
   sweeps that reuse the neighbouring frames' previous estimate. ``w_i`` are robust (Huber) weights; points
   farther than ``outlier_distance_mm`` from the current surface get weight 0.
4. **Frames.** A fold is *fitted* in a frame when its frame is valid and at least ``min_points`` of its
   points take part; other frames keep their place in every output (NaN surfaces, ``fitted = False``).

All weights are per point (mm⁻² · mm²): the data term sums over points, the regularisers over control
points, so the balance depends on the dot density per control point, not on the image.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits
from vocalgrid.toolkit.geometry import Camera
from vocalgrid.toolkit.vocalfold import M5Profile

from .alignment import FoldFrames, align_sequence, midlines_from_masks
from .bm5 import BM5Model
from .bspline import basis_matrix

__all__ = [
    "SIDES",
    "FitOptions",
    "FoldFit",
    "SurfaceReconstruction",
    "build_template",
    "fit_fold",
    "fit_sequence",
    "glottal_edges",
]

logger = logging.getLogger(__name__)

#: Largest Gauss–Newton parameter steps per round (of the [0, 1] ranges of u and v).
_MAX_STEP_U = 0.05
_MAX_STEP_V = 0.1
#: Points up to this fraction of the A–P range beyond its ends still take part (clamped to the end).
_V_SLACK = 0.02

#: How far (in dot spacings) the template reaches laterally past the data (its unseen lateral wall lies
#: beyond the outermost dots).
_LATERAL_PAD_SPACINGS = 0.5

#: Percentile (and 100 − it) of the outline points that bounds the surface's A–P range and lateral extent.
_OUTLINE_PERCENTILE = 1.0

#: Profile samples searched for a fold's medial-most point (glottal-edge constraints).
_MEDIAL_SAMPLES = 24

#: Fold names and their side in the vocal-fold frame (``left`` at x > 0).
SIDES: dict[str, int] = {"left": +1, "right": -1}


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`fit_sequence` (mm, s; weights dimensionless, relative to one point's data term).

    Parameters
    ----------
    n_u, n_v : int
        Control-net size per fold (around the profile, along A–P).
    eval_u, eval_v : int
        Vertices of the output mesh per fold (around the profile, along A–P).
    medial_density : float
        Relative knot density in the medial region.
    profile : M5Profile or None
        Template cross-section (its ``depth_mm`` is replaced by the data's lateral extent); None: Scherer's
        M5.
    smoothness : float
        ``λ_s``, weight of the second differences of the displacement.
    template_weight : float
        ``λ_r``, pull of every control point towards the template.
    temporal_weight : float
        ``λ_t``, coupling of a frame's displacement to its neighbours' (0 = frames independent).
    iterations : int
        Parameter-update / least-squares rounds (≥ 1).
    huber_mm : float
        Residual (mm) above which a point's weight falls as ``huber_mm / residual``.
    outlier_distance_mm : float
        Points farther than this from the current surface are left out of the next round.
    min_points : int
        Fewest points a fold needs in a frame to count as fitted.
    frame_window_s : float
        Averaging window of the vocal-fold frame (s); see :mod:`.alignment`.
    threads : int
        Fit the two folds in this many threads at once (1 = one after the other).
    edge_weight : float
        Weight of each glottal-edge constraint (one per A–P bin of the glottis outline, see
        :func:`glottal_edges`) on the lateral position of the fold's medial edge; 0 = ignore the outline.
    edge_silhouette : bool
        The glottal edge constrains the fold's silhouette (its medial-most point as seen along the edge
        pixel's viewing ray lies on that ray); False: the outline is taken on the glottal plane ``z = 0``.
    """

    n_u: int = 16
    n_v: int = 8
    eval_u: int = 96
    eval_v: int = 48
    medial_density: float = 3.0
    profile: M5Profile | None = None
    smoothness: float = 0.1
    template_weight: float = 0.01
    temporal_weight: float = 0.05
    iterations: int = 3
    huber_mm: float = 0.3
    outlier_distance_mm: float = 1.5
    min_points: int = 12
    frame_window_s: float = 0.01
    threads: int = 2
    edge_weight: float = 1.0
    edge_silhouette: bool = True

    def __post_init__(self) -> None:
        for name in ("smoothness", "template_weight", "temporal_weight", "edge_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"FitOptions.{name} must be a finite number ≥ 0, got {value!r}")
        for name in ("huber_mm", "outlier_distance_mm", "frame_window_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FitOptions.{name} must be a finite number > 0, got {value!r}")
        for name, low in (("iterations", 1), ("min_points", 1), ("threads", 1)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"FitOptions.{name} must be an integer ≥ {low}, got {value!r}")
        if self.profile is not None and not isinstance(self.profile, M5Profile):
            raise ValueError(
                f"FitOptions.profile must be an M5Profile or None, got {type(self.profile).__name__}"
            )


@dataclass(frozen=True, eq=False)
class FoldFit:
    """The fit of one fold over the sequence (vocal-fold frame).

    Attributes
    ----------
    model : BM5Model
        The template (knots, bases, faces, template control net).
    control_net_vf_mm : ndarray of shape (F, n_v, n_u, 3)
        Fitted control nets, vocal-fold frame (mm); NaN where not fitted.
    fitted : ndarray of bool, shape (F,)
    n_points : ndarray of int, shape (F,)
        Points that took part in the last round.
    rms_residual_mm : ndarray of shape (F,)
        RMS distance of those points to the fitted surface (mm); NaN where not fitted.
    """

    model: BM5Model
    control_net_vf_mm: np.ndarray
    fitted: np.ndarray
    n_points: np.ndarray
    rms_residual_mm: np.ndarray


@dataclass(frozen=True, eq=False)
class SurfaceReconstruction:
    """Both folds' BM5 fits and the vocal-fold frames, one entry per video frame.

    Attributes
    ----------
    frames : FoldFrames
    folds : dict of str to FoldFit
        ``"left"`` (x > 0 in the vocal-fold frame) and ``"right"``.
    """

    frames: FoldFrames
    folds: dict[str, FoldFit] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.frames.n_frames

    @property
    def fitted(self) -> np.ndarray:
        """(F,) bool: both folds fitted."""
        return np.logical_and.reduce([fit.fitted for fit in self.folds.values()])

    def vertices_vf_mm(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Mesh vertices of fold ``name``, vocal-fold frame, shape (F, V, 3) (mm); NaN where not fitted.

        ``start``, ``stop``: only the frames ``start … stop − 1`` (evaluated from their control nets)."""
        fit = self.folds[name]
        return fit.model.evaluate(fit.control_net_vf_mm[start:stop])

    def vertices_mm(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Mesh vertices of fold ``name``, camera frame, shape (F, V, 3) (mm); NaN where not fitted
        (``start``, ``stop`` as in :meth:`vertices_vf_mm`)."""
        stop = self.n_frames if stop is None else stop
        return self.frames.part(start, stop).to_cam(self.vertices_vf_mm(name, start, stop))

    def control_net_mm(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Control nets of fold ``name``, camera frame, shape (F, n_v, n_u, 3) (mm); NaN where not fitted."""
        stop = self.n_frames if stop is None else stop
        return self.frames.part(start, stop).to_cam(self.folds[name].control_net_vf_mm[start:stop])


# ------------------------------------------------------------------------------------------ template


def _median_spacing_mm(points_vf: np.ndarray) -> float:
    """Median nearest-neighbour distance of the points in the plane (mm), over a few frames."""
    spacings = []
    for f in np.linspace(0, len(points_vf) - 1, min(5, len(points_vf))).astype(int):
        finite = points_vf[f][np.all(np.isfinite(points_vf[f]), axis=1)][:, :2]
        if len(finite) >= 2:
            distance, _ = cKDTree(finite).query(finite, k=2)
            spacings.append(np.median(distance[:, 1]))
    return float(np.median(spacings)) if spacings else 0.5


def build_template(
    points_vf_mm: np.ndarray,
    side: int,
    options: FitOptions,
    *,
    spacing_mm: float,
    outline_rays_vf: tuple[np.ndarray, np.ndarray] | None = None,
) -> BM5Model | None:
    """The BM5 template of the fold ``side`` from its points of the whole sequence (vocal-fold frame).

    Parameters
    ----------
    points_vf_mm : ndarray of shape (F, N, 3)
        This fold's points (NaN = missing), vocal-fold frame.
    side : {+1, −1}
    options : FitOptions
    spacing_mm : float
        Typical dot spacing (mm), pads the A–P range by half of it.
    outline_rays_vf : tuple of ndarray of shape (P, 3), optional
        Camera centres and viewing rays (vocal-fold frame) of the folds' visible outline pixels over the
        sequence (:func:`.outline.fold_regions`). Where given, the surface reaches at least as far along A–P
        and laterally as this fold's outline, placed on the plane of its superior surface: the fold is
        seen there, so the surface must cover it.

    Returns
    -------
    BM5Model or None
        None when the sequence holds fewer than ``options.min_points`` points of this fold.
    """
    finite = np.all(np.isfinite(points_vf_mm), axis=-1)
    pts = points_vf_mm[finite]
    if len(pts) < options.min_points:
        return None
    lateral_all = np.where(finite, side * points_vf_mm[..., 0], np.inf)
    per_frame_min = lateral_all.min(axis=1)[finite.sum(axis=1) >= 3]
    hits = None
    if outline_rays_vf is not None and len(outline_rays_vf[0]):
        centre, ray = outline_rays_vf
        hits = lambda height, offset: _outline_hits(centre, ray, height, side, offset)  # noqa: E731
    return _template_from(pts, per_frame_min, side, options, spacing_mm=spacing_mm, outline_hits=hits)


def _outline_hits(
    centre: np.ndarray, ray: np.ndarray, height: float, side: int, offset: float
) -> tuple[np.ndarray, np.ndarray]:
    """A–P position and lateral distance of the outline rays' hits on the plane ``z = height`` beyond
    ``offset``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        hit = centre + ((height - centre[:, 2]) / ray[:, 2])[:, None] * ray
    hit = hit[np.all(np.isfinite(hit), axis=1) & (side * hit[:, 0] > offset)]
    return hit[:, 1], side * hit[:, 0]


def _template_from(
    pts: np.ndarray,
    per_frame_min: np.ndarray,
    side: int,
    options: FitOptions,
    *,
    spacing_mm: float,
    outline_hits: Callable[[float, float], tuple[np.ndarray, np.ndarray]] | None = None,
) -> BM5Model | None:
    """:func:`build_template` from its summaries of the sequence: the fold's finite points (P, 3), each
    frame's (with ≥ 3 points) smallest lateral distance, and ``outline_hits(height, offset)`` → (A–P, lateral)
    of the outline's hits (see :func:`_outline_hits`), gathered however the caller keeps the outline."""
    if len(pts) < options.min_points:
        return None
    lateral = side * pts[:, 0]
    offset = max(0.0, float(np.median(per_frame_min)))
    height = float(np.median(pts[:, 2]))
    base = options.profile or M5Profile()
    extent = float(np.percentile(lateral, 98)) - offset + _LATERAL_PAD_SPACINGS * spacing_mm
    marks = M5Profile(
        thickness_mm=base.thickness_mm,
        exit_radius_mm=base.exit_radius_mm,
        glottal_angle_rad=base.glottal_angle_rad,
        depth_mm=max(base.thickness_mm * 4, 20.0),
        inferior_slope_rad=base.inferior_slope_rad,
    ).landmarks()
    least_depth = max(marks.superior_medial.xz_mm[0], marks.inferior_medial.xz_mm[0]) + 1.0
    profile = M5Profile(
        thickness_mm=base.thickness_mm,
        exit_radius_mm=base.exit_radius_mm,
        glottal_angle_rad=base.glottal_angle_rad,
        depth_mm=max(extent, least_depth),
        inferior_slope_rad=base.inferior_slope_rad,
    )
    y = pts[:, 1]
    y0, y1 = np.percentile(y, [0.5, 99.5])
    pad = 0.5 * spacing_mm
    y0, y1 = y0 - pad, y1 + pad
    if outline_hits is not None:
        hit_y, hit_lateral = outline_hits(height, offset)
        if len(hit_y) >= 20:
            o0, o1 = np.percentile(hit_y, [_OUTLINE_PERCENTILE, 100 - _OUTLINE_PERCENTILE])
            y0, y1 = min(y0, float(o0)), max(y1, float(o1))
            seen_extent = float(np.percentile(hit_lateral, 100 - _OUTLINE_PERCENTILE)) - offset
            if seen_extent > extent:
                profile = dataclasses.replace(profile, depth_mm=max(seen_extent, least_depth))
    return BM5Model(
        profile,
        side=side,
        ap_range_mm=(float(y0), float(y1)),
        medial_offset_mm=offset,
        superior_height_mm=height,
        n_u=options.n_u,
        n_v=options.n_v,
        eval_u=options.eval_u,
        eval_v=options.eval_v,
        medial_density=options.medial_density,
    )


# ------------------------------------------------------------------------------------------ fitting


def _second_differences(n: int) -> np.ndarray:
    """(n − 2, n) second-difference matrix."""
    out = np.zeros((max(n - 2, 0), n))
    for i in range(n - 2):
        out[i, i : i + 3] = (1.0, -2.0, 1.0)
    return out


def _free_profile_columns(model: BM5Model) -> np.ndarray:
    """Profile columns ``b`` of the control net the fit moves (all A–P rows of each).

    The inferior and lateral columns and column 0 (the superior-lateral corner, where the profile's two
    ends meet) stay at the template.
    """
    fixed = model.constrained[0].copy()
    fixed[0] = True
    return np.flatnonzero(~fixed)


def _regulariser(model: BM5Model, options: FitOptions, free: np.ndarray) -> np.ndarray:
    """The frame-independent part of the normal matrix for the free control points, (n_free, n_free)."""
    du = _second_differences(model.n_u)
    dv = _second_differences(model.n_v)
    laplace = np.kron(np.eye(model.n_v), du.T @ du) + np.kron(dv.T @ dv, np.eye(model.n_u))
    full = options.smoothness * laplace + options.template_weight * np.eye(model.n_control)
    # Displacements of fixed control points are zero, so only the free block of the quadratic form remains.
    return full[np.ix_(free, free)]


def _closest_template_u(model: BM5Model, lateral: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Initial ``u`` of points (profile coordinates relative to the template): closest template profile
    point."""
    samples_u = np.linspace(0.0, 1.0, 2048, endpoint=False)
    row = model.control_net_mm[0]
    curve = basis_matrix(samples_u, model.knots_u) @ np.stack([model.side * row[:, 0], row[:, 2]], axis=-1)
    _, nearest = cKDTree(curve).query(np.stack([lateral, height], axis=-1))
    return samples_u[nearest]


def _pack(points_vf_mm: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move each frame's present points to the front; returns (F, N', 3) points, (F, N') presence and
    order."""
    counts = present.sum(axis=1)
    width = max(int(counts.max()) if counts.size else 0, 1)
    order = np.argsort(~present, axis=1, kind="stable")[:, :width]
    packed = np.take_along_axis(points_vf_mm, order[..., None], axis=1)
    mask = np.take_along_axis(present, order, axis=1)
    return np.where(mask[..., None], packed, 0.0), mask, order


def _surface_and_jacobian(nets: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray):
    """Points and ∂/∂u, ∂/∂v of surfaces (F, n_v, n_u, 3) at points with dense bases (F, N, 2, n_u), (F, N, 2,
    n_v)."""
    n_frames, n_v, n_u, _ = nets.shape
    flat = nets.reshape(n_frames, n_v, n_u * 3)
    n_points = basis_v.shape[1]
    rows = np.matmul(basis_v.reshape(n_frames, n_points * 2, n_v), flat).reshape(
        n_frames, n_points, 2, n_u, 3
    )  # A–P contraction
    both = np.matmul(basis_u, rows[:, :, 0])  # (F, N, 2, 3): the point and ∂/∂u
    d_v = np.matmul(basis_u[..., :1, :], rows[:, :, 1])[..., 0, :]
    return both[..., 0, :], both[..., 1, :], d_v


def _template_surface(template: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray) -> np.ndarray:
    """Points (F, N, 3) of the one template net (n_v, n_u, 3) at points with dense bases."""
    n_v, n_u, _ = template.shape
    rows = (basis_v[..., 0, :].reshape(-1, n_v) @ template.reshape(n_v, n_u * 3)).reshape(
        basis_u.shape[:2] + (n_u, 3)
    )
    return np.matmul(basis_u[..., :1, :], rows)[..., 0, :]


def _gauss_newton_step(points, surface, d_u, d_v, u, v):
    """One Gauss–Newton closest-point update of (u, v) (F, N).

    Returns the new parameters and the predicted (linearised) residual distance after the step (F, N).
    """
    residual = points - surface
    a = np.einsum("fnc,fnc->fn", d_u, d_u)
    b = np.einsum("fnc,fnc->fn", d_u, d_v)
    c = np.einsum("fnc,fnc->fn", d_v, d_v)
    gu = np.einsum("fnc,fnc->fn", d_u, residual)
    gv = np.einsum("fnc,fnc->fn", d_v, residual)
    det = a * c - b * b
    ok = det > 1e-12
    safe = np.where(ok, det, 1.0)
    new_u = np.clip(
        u + np.clip(np.where(ok, (c * gu - b * gv) / safe, 0.0), -_MAX_STEP_U, _MAX_STEP_U), 0.0, 1.0
    )
    new_v = np.clip(
        v + np.clip(np.where(ok, (a * gv - b * gu) / safe, 0.0), -_MAX_STEP_V, _MAX_STEP_V), 0.0, 1.0
    )
    predicted = residual - (new_u - u)[..., None] * d_u - (new_v - v)[..., None] * d_v
    return new_u, new_v, np.linalg.norm(predicted, axis=-1)


def glottal_edges(
    glottis_mask,
    frames: FoldFrames,
    camera: Camera,
    *,
    bin_mm: float,
    with_slopes: bool = False,
    chunk_frames: int = 256,
) -> tuple[np.ndarray, ...]:
    """Lateral positions of both folds' medial edges from the glottis outline, per A–P bin and frame.

    Each outline pixel centre of the glottis is back-projected onto the frame's glottal plane (``z = 0`` of
    the vocal-fold frame); in every A–P bin of width ``bin_mm`` that holds glottis pixels, the left fold's
    edge is at the largest ``x`` (plus half a pixel's footprint) and the right fold's at the smallest (minus
    half a pixel's footprint).
    ``glottis_mask`` (F, H, W) may be any array-like that slices (``mask[a:b]``: an HDF5 dataset, a lazy
    reader); it is read ``chunk_frames`` frames at a time. The bins lie on the grid of multiples of
    ``bin_mm``, so each chunk's bins are found alone and placed on the sequence's grid.

    Parameters
    ----------
    glottis_mask : array-like of bool, shape (F, H, W)
        Glottis mask of each frame (image pixels).
    frames : FoldFrames
        The vocal-fold frame of each of the F frames
        (:func:`~vocalgrid.toolkit.reconstruction.align_sequence`); frames without a valid one give no edges.
    camera : Camera
        The camera that took the frames (to back-project the outline pixels).
    bin_mm : float
        Width of the A–P bins along ``y`` of the vocal-fold frame (mm).
    with_slopes : bool
        Also return the slopes of the viewing rays through the edges.
    chunk_frames : int
        Frames of ``glottis_mask`` read at a time.

    Returns
    -------
    bin_y_mm : ndarray of shape (B,)
        Bin centres (A–P ``y``, vocal-fold frame, mm), on the grid of multiples of ``bin_mm``; empty (with
        (F, 0) edges) when no frame has glottis pixels.
    left_x_mm, right_x_mm : ndarray of shape (F, B)
        Edge ``x`` of each fold (vocal-fold frame, mm; NaN where the bin has no glottis pixel).
    left_slope, right_slope : ndarray of shape (F, B)
        Only with ``with_slopes``: ``dx/dz`` of the viewing ray through that edge pixel (vocal-fold frame).
        The ray is the line ``x = x_edge + slope·z``: the fold's silhouette, wherever its height, lies on it.

    Raises
    ------
    ValueError
        When ``glottis_mask`` does not hold one (H, W) mask per frame of ``frames``.
    """
    n_frames = frames.n_frames
    shape = getattr(glottis_mask, "shape", None)
    if shape is None or len(shape) != 3 or shape[0] != n_frames:
        shape = np.shape(glottis_mask)
    if len(shape) != 3 or shape[0] != n_frames:
        raise ValueError(f"glottis_mask must have shape ({n_frames}, H, W), got {tuple(shape)}")
    blocks = []
    for a in range(0, n_frames, max(1, int(chunk_frames))):
        b = min(a + max(1, int(chunk_frames)), n_frames)
        found = _edge_bins(np.asarray(glottis_mask[a:b], dtype=bool), frames, a, camera, bin_mm)
        if found is not None:
            blocks.append((a, b) + found)
    if not blocks:
        empty = np.full((n_frames, 0), np.nan)
        return (np.zeros(0), empty, empty.copy()) + ((empty.copy(), empty.copy()) if with_slopes else ())
    k_first = min(block[2] for block in blocks)
    k_last = max(block[3] for block in blocks)  # the grid index of the last bin edge
    edges_y = np.arange(k_first, k_last + 1) * bin_mm
    n_bins = max(len(edges_y) - 1, 1)
    out = [np.full((n_frames, n_bins), np.nan) for _ in range(4)]
    for a, b, k0, _, values in blocks:
        shift = int(k0 - k_first)
        for target, value in zip(out, values):
            target[a:b, shift : shift + value.shape[1]] = value
    if len(edges_y) < 2:
        edges_y = np.array([edges_y[0], edges_y[0] + bin_mm])
    centres = 0.5 * (edges_y[:-1] + edges_y[1:])
    left, right, slope_left, slope_right = out
    if not with_slopes:
        return centres, left, right
    return centres, left, right, slope_left, slope_right


def _edge_bins(masks: np.ndarray, frames: FoldFrames, start: int, camera: Camera, bin_mm: float):
    """:func:`glottal_edges` of the frames ``start … start + len(masks) − 1``: None without outline pixels,
    else the grid indices (of multiples of ``bin_mm``) of the first and last bin edge and the (n, B) left /
    right edges and slopes of its bins."""
    n_frames = masks.shape[0]
    valid = frames.valid[start : start + n_frames]
    kernel = np.ones((3, 3), np.uint8)
    outline = np.zeros_like(masks)
    for f in np.flatnonzero(masks.any(axis=(1, 2)) & valid):  # the outline is enough
        outline[f] = masks[f] & ~cv2.erode(masks[f].view(np.uint8), kernel).astype(bool)
    frame, rows, cols = np.nonzero(outline)
    if len(frame) == 0:
        return None
    rays = camera.unproject(np.stack([cols, rows], axis=-1).astype(float))
    R = frames.R_cam_from_vf[start + frame]  # (P, 3, 3)
    origin = frames.origin_mm[start + frame]
    normal = R[:, :, 2]
    scale = np.einsum("pk,pk->p", origin, normal) / np.einsum("pk,pk->p", rays, normal)
    xyz_vf = np.einsum("pk,pkj->pj", rays * scale[:, None] - origin, R)
    half_pixel = 0.5 * scale * rays[:, 2] / camera.fx_px  # half a pixel at the hit depth (mm)
    ray_vf = np.einsum("pk,pkj->pj", rays, R)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = ray_vf[:, 0] / ray_vf[:, 2]
    x, y = xyz_vf[:, 0], xyz_vf[:, 1]
    good = np.isfinite(x) & np.isfinite(y) & np.isfinite(slope)
    frame, x, y, half_pixel, slope = frame[good], x[good], y[good], half_pixel[good], slope[good]
    if len(frame) == 0:
        return None
    k0, k1 = np.floor(y.min() / bin_mm), np.ceil(y.max() / bin_mm)
    edges_y = np.arange(k0, k1 + 1) * bin_mm
    n_bins = max(len(edges_y) - 1, 1)
    index = frame * n_bins + np.clip(np.searchsorted(edges_y, y, side="right") - 1, 0, n_bins - 1)
    hi = np.full(n_frames * n_bins, -np.inf)
    lo = np.full(n_frames * n_bins, np.inf)
    np.maximum.at(hi, index, x + half_pixel)
    np.minimum.at(lo, index, x - half_pixel)
    left = np.where(np.isfinite(hi), hi, np.nan).reshape(n_frames, n_bins)
    right = np.where(np.isfinite(lo), lo, np.nan).reshape(n_frames, n_bins)
    # The slope of the ray of each bin's extreme pixel (the one that set the edge).
    order = np.lexsort((x, index))
    sorted_index = index[order]
    first = np.searchsorted(sorted_index, np.arange(n_frames * n_bins), side="left")
    last = np.searchsorted(sorted_index, np.arange(n_frames * n_bins), side="right") - 1
    has = last >= first
    slope_left = np.full(n_frames * n_bins, np.nan)
    slope_right = np.full(n_frames * n_bins, np.nan)
    slope_left[has] = slope[order[last[has]]]
    slope_right[has] = slope[order[first[has]]]
    values = (left, right, slope_left.reshape(n_frames, n_bins), slope_right.reshape(n_frames, n_bins))
    return int(k0), int(k0) + n_bins, values


def _medial_u(
    model: BM5Model,
    nets: np.ndarray,
    edge_basis_v: np.ndarray,
    u_grid: np.ndarray,
    grid_basis_u: np.ndarray,
    slope: np.ndarray | None = None,
) -> np.ndarray:
    """Per (frame, edge) the profile parameter (of ``u_grid``) of the surface's medial-most point, (F, K).

    ``edge_basis_v`` (F, K, n_v) is the A–P basis at the edges, ``grid_basis_u`` (S, n_u) the profile basis at
    ``u_grid``. With ``slope`` (F, K) the point is the medial-most as seen along each edge's viewing ray
    (smallest ``side·(x − slope·z)``: the silhouette), else the smallest ``side·x``.
    """
    x = np.matmul(edge_basis_v, nets[..., 0]) @ grid_basis_u.T  # (F, K, S)
    if slope is not None:
        x = x - slope[..., None] * (np.matmul(edge_basis_v, nets[..., 2]) @ grid_basis_u.T)
    return u_grid[np.argmin(model.side * x, axis=-1)]


def _edge_height(nets: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray) -> np.ndarray:
    """``z`` (F, K) of the surfaces (F, n_v, n_u, 3) at the edges' dense bases (F, K, 2, n_u), (F, K, 2,
    n_v)."""
    rows = np.matmul(basis_v[..., 0, :], nets[..., 2])  # (F, K, n_u)
    return np.einsum("fku,fku->fk", rows, basis_u[..., 0, :])


def fit_fold(
    model: BM5Model,
    points_vf_mm: np.ndarray,
    usable_frames: np.ndarray,
    options: FitOptions,
    *,
    parameters_uv: np.ndarray | None = None,
    update_parameters: bool = True,
    edge_y_mm: np.ndarray | None = None,
    edge_x_mm: np.ndarray | None = None,
    edge_slope: np.ndarray | None = None,
) -> FoldFit:
    """Fit one fold's control nets to its points in every frame (see the module docstring).

    Parameters
    ----------
    model : BM5Model
        The fold's template.
    points_vf_mm : ndarray of shape (F, N, 3)
        This fold's points per frame, vocal-fold frame (mm); NaN rows are missing.
    usable_frames : ndarray of bool, shape (F,)
        Frames whose vocal-fold frame is valid.
    options : FitOptions
    parameters_uv : ndarray of shape (F, N, 2), optional
        Known surface parameters ``(u, v)`` of the points (default: closest template point, then
        closest-point updates).
    update_parameters : bool
        Refine the parameters by closest-point (Gauss–Newton) updates after each round; with known
        parameters and ``False`` the fit is one linear least-squares problem per frame.
    edge_y_mm, edge_x_mm : ndarray of shape (B,) and (F, B), optional
        Glottal-edge constraints (from :func:`glottal_edges`): the fold's medial-most point (between its
        superior margin and its inferior margin) at A–P position ``edge_y_mm[b]`` has ``x = edge_x_mm[f, b]``
        (NaN = no constraint), weighted by ``options.edge_weight``.
    edge_slope : ndarray of shape (F, B), optional
        ``dx/dz`` of each edge pixel's viewing ray (from :func:`glottal_edges` ``with_slopes``). With it the
        constraint is the silhouette's: the fold's point that reaches farthest medially *as seen along the
        ray* (smallest ``side·(x − slope·z)``) lies on the ray, ``x = edge_x + slope·z`` at its current
        height; without it the medial-most point has ``x = edge_x`` (the outline taken on ``z = 0``).

    Returns
    -------
    FoldFit
    """
    points_vf_mm = np.asarray(points_vf_mm, dtype=float)
    usable_frames = np.asarray(usable_frames, dtype=bool)
    n_frames = points_vf_mm.shape[0]
    present = np.all(np.isfinite(points_vf_mm), axis=-1) & usable_frames[:, None]
    v_all = model.v_from_y(np.where(present, points_vf_mm[..., 1], np.nan))
    with np.errstate(invalid="ignore"):
        present &= (v_all >= -_V_SLACK) & (v_all <= 1 + _V_SLACK)
    points, present, order = _pack(points_vf_mm, present)
    if parameters_uv is not None:
        uv = np.asarray(parameters_uv, dtype=float)
        if uv.shape != points_vf_mm.shape[:2] + (2,):
            raise ValueError(f"parameters_uv must have shape {points_vf_mm.shape[:2] + (2,)}, got {uv.shape}")
        uv = np.take_along_axis(np.nan_to_num(uv), order[..., None], axis=1)
        u, v = np.clip(uv[..., 0], 0.0, 1.0), np.clip(uv[..., 1], 0.0, 1.0)
    else:
        v = np.clip(model.v_from_y(points[..., 1]), 0.0, 1.0)
        u = _closest_template_u(
            model,
            model.side * points[..., 0] - model.medial_offset_mm,
            points[..., 2] - model.superior_height_mm,
        )
    weight = present.astype(float)
    template = np.asarray(model.control_net_mm)
    free_u = _free_profile_columns(model)
    n_free = model.n_v * len(free_u)
    regulariser = _regulariser(
        model, options, (np.arange(model.n_v)[:, None] * model.n_u + free_u[None, :]).reshape(-1)
    )
    displacement = np.zeros((n_frames, n_free, 3))
    neighbours = np.zeros(n_frames)
    neighbours[1:] += 1
    neighbours[:-1] += 1
    template_nets = np.broadcast_to(template, (n_frames,) + template.shape)
    nets = np.array(template_nets)
    use_edges = (
        edge_y_mm is not None and edge_x_mm is not None and options.edge_weight > 0 and np.size(edge_y_mm) > 0
    )
    if use_edges:
        edge_y = np.asarray(edge_y_mm, dtype=float)
        edge_target = np.asarray(edge_x_mm, dtype=float)
        edge_vv = model.v_from_y(edge_y)
        inside = (edge_vv >= 0) & (edge_vv <= 1)
        edge_present = (np.isfinite(edge_target) & inside[None, :] & usable_frames[:, None]).astype(float)
        use_edges = bool(edge_present.any())
        edge_v = np.broadcast_to(np.clip(edge_vv, 0.0, 1.0), edge_target.shape)
        _, eb_v = model.dense_bases(np.zeros(edge_v.shape), edge_v)
        medial_u_grid = np.linspace(
            model.landmark_u["superior_medial"], model.landmark_u["entrance_tangent"], _MEDIAL_SAMPLES
        )
        medial_basis_u = basis_matrix(medial_u_grid, model.knots_u)
        edge_basis_v = np.ascontiguousarray(eb_v[..., 0, :])
        slope = None if edge_slope is None else np.nan_to_num(np.asarray(edge_slope, dtype=float))
    for round_index in range(options.iterations):
        basis_u, basis_v = model.dense_bases(u, v)
        target = points - _template_surface(template, basis_u, basis_v)
        rows = (basis_v[..., 0, :, None] * basis_u[..., 0, :][..., None, free_u]).reshape(
            points.shape[:2] + (n_free,)
        )
        weighted = rows * weight[..., None]
        normal = np.einsum("fni,fnj->fij", weighted, rows, optimize=True)  # (F, n_free, n_free)
        rhs = np.einsum("fni,fnc->fic", weighted, target, optimize=True)  # (F, n_free, 3)
        matrix = normal + regulariser
        if options.temporal_weight > 0 and n_frames > 1:
            matrix = matrix + (options.temporal_weight * neighbours)[:, None, None] * np.eye(n_free)
            coupled = np.zeros_like(displacement)
            coupled[1:] += displacement[:-1]
            coupled[:-1] += displacement[1:]
            rhs = rhs + options.temporal_weight * coupled
        if use_edges:
            # The edge constrains x only: the x system gets its own rows.
            edge_u = _medial_u(model, nets, edge_basis_v, medial_u_grid, medial_basis_u, slope)
            eb_u, _ = model.dense_bases(edge_u, edge_v)
            erows = (eb_v[..., 0, :, None] * eb_u[..., 0, :][..., None, free_u]).reshape(
                edge_u.shape + (n_free,)
            )
            template_x = _template_surface(template, eb_u, eb_v)[..., 0]
            goal = edge_target
            if slope is not None:  # the silhouette point's current height fixes where on the ray it must be
                height = _edge_height(nets, eb_u, eb_v)
                goal = edge_target + slope * height
            ew = options.edge_weight * edge_present
            matrix_x = matrix + np.einsum("fki,fkj->fij", erows * ew[..., None], erows, optimize=True)
            rhs_x = rhs[..., 0] + np.einsum(
                "fki,fk->fi", erows * ew[..., None], np.nan_to_num(goal - template_x)
            )
            solved = np.linalg.solve(matrix, rhs[..., 1:])
            solved_x = np.linalg.solve(matrix_x, rhs_x[..., None])
            displacement = np.concatenate([solved_x, solved], axis=-1)
        else:
            displacement = np.linalg.solve(matrix, rhs)
        nets = np.array(template_nets)
        nets[:, :, free_u] += displacement.reshape(n_frames, model.n_v, len(free_u), 3)
        surface, d_u, d_v = _surface_and_jacobian(nets, basis_u, basis_v)
        new_u, new_v, distance = _gauss_newton_step(points, surface, d_u, d_v, u, v)
        if update_parameters:
            u, v = new_u, new_v
        else:
            distance = np.linalg.norm(points - surface, axis=-1)
        inlier = present & (distance <= options.outlier_distance_mm)
        weight = np.where(inlier, np.minimum(1.0, options.huber_mm / np.maximum(distance, 1e-12)), 0.0)
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug(
                "round %d: median residual %.4f mm",
                round_index,
                float(np.median(distance[inlier])) if inlier.any() else float("nan"),
            )
    # Exact distances at the final parameters (the rounds used the linearised ones).
    basis_u, basis_v = model.dense_bases(u, v)
    surface, _, _ = _surface_and_jacobian(nets, basis_u, basis_v)
    distance = np.linalg.norm(points - surface, axis=-1)
    weight = np.where(present & (distance <= options.outlier_distance_mm), 1.0, 0.0)
    n_used = np.count_nonzero(weight > 0, axis=1)
    fitted = usable_frames & (n_used >= options.min_points)
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.sum(np.where(weight > 0, distance**2, 0.0), axis=1) / np.maximum(n_used, 1))
    rms[~fitted] = np.nan
    nets = nets.copy()
    nets[~fitted] = np.nan
    return FoldFit(model=model, control_net_vf_mm=nets, fitted=fitted, n_points=n_used, rms_residual_mm=rms)


#: Frames fitted at a time by :func:`fit_sequence` (with a halo of neighbours, see :func:`_halo_frames`); also
#: the block of :func:`.pipeline.reconstruct_labels`' other stages. Both folds' fits of a block (two threads)
#: held about twice as much at 256 frames (traced peak 240 vs 130 MB on 600 synthetic frames), no faster.
DEFAULT_CHUNK_FRAMES = 128


def _halo_frames(options: FitOptions) -> int:
    """Neighbours on each side a block of frames needs for a fit identical to the whole sequence's.

    The temporal coupling is a Jacobi sweep: round ``r`` of frame ``f`` uses round ``r − 1`` of ``f ± 1``, so
    after ``iterations`` rounds a frame depends on frames at most ``iterations − 1`` away (one more for
    safety).
    """
    return options.iterations + 1 if options.temporal_weight > 0 else 0


def _outline_pixels(fold_mask, frames: FoldFrames, chunk_frames: int) -> np.ndarray:
    """(P, 3) int32 ``(frame, row, col)`` of the outline pixels of ``fold_mask`` (F, H, W), read
    chunk-wise."""
    shape = getattr(fold_mask, "shape", None) or np.shape(fold_mask)
    if len(shape) != 3 or shape[0] != frames.n_frames:
        raise ValueError(f"fold_mask must have shape ({frames.n_frames}, H, W), got {tuple(shape)}")
    kernel = np.ones((3, 3), np.uint8)
    found = []
    for a in range(0, frames.n_frames, chunk_frames):
        masks = np.asarray(fold_mask[a : a + chunk_frames], dtype=bool)
        for k in np.flatnonzero(masks.any(axis=(1, 2)) & frames.valid[a : a + len(masks)]):
            rows, cols = np.nonzero(masks[k] & ~cv2.erode(masks[k].view(np.uint8), kernel).astype(bool))
            found.append(np.stack([np.full(len(rows), a + k), rows, cols], axis=1).astype(np.int32))
    return np.concatenate(found) if found else np.zeros((0, 3), np.int32)


def _outline_rays(fold_mask: np.ndarray, frames: FoldFrames, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres and viewing rays, vocal-fold frame, of the outline pixels of ``fold_mask`` (F, H, W)."""
    return _pixel_rays(_outline_pixels(fold_mask, frames, DEFAULT_CHUNK_FRAMES), frames, camera)


def _pixel_rays(pixels: np.ndarray, frames: FoldFrames, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres and viewing rays, vocal-fold frame, of ``(frame, row, col)`` pixels (P, 3)."""
    if not len(pixels):
        return np.zeros((0, 3)), np.zeros((0, 3))
    frame, rows, cols = pixels[:, 0], pixels[:, 1], pixels[:, 2]
    rays = camera.unproject(np.stack([cols, rows], axis=-1).astype(float))
    R = frames.R_cam_from_vf[frame]
    centre = np.einsum("pk,pkj->pj", -frames.origin_mm[frame], R)
    return centre, np.einsum("pk,pkj->pj", rays, R)


def _to_vf(points: np.ndarray, frames: FoldFrames, a: int, b: int) -> np.ndarray:
    """Camera-frame points of frames ``a … b − 1`` in their vocal-fold frames (NaN where a frame is not
    valid)."""
    valid = frames.valid[a:b]
    safe = np.where(valid[:, None, None], points[a:b], np.nan)
    R = np.where(valid[:, None, None], frames.R_cam_from_vf[a:b], np.eye(3))
    origin = np.where(valid[:, None], frames.origin_mm[a:b], 0.0)
    return np.einsum("fji,fnj->fni", R, safe - origin[:, None, :])


def _side_points(points_vf: np.ndarray, side: int) -> np.ndarray:
    return np.where((side * points_vf[..., 0] > 0)[..., None], points_vf, np.nan)


def fit_sequence(
    points_xyz_mm: np.ndarray,
    camera: Camera,
    *,
    fps: float,
    midline_uv_px: np.ndarray | None = None,
    glottis_mask: np.ndarray | None = None,
    midline_weight: np.ndarray | None = None,
    fold_mask: np.ndarray | None = None,
    options: FitOptions | None = None,
    progress: Callable[[str, float], None] | None = None,
    chunk_frames: int | None = DEFAULT_CHUNK_FRAMES,
) -> SurfaceReconstruction:
    """Reconstruct both folds' BM5 surfaces in every frame of a sequence.

    Parameters
    ----------
    points_xyz_mm : ndarray of shape (F, N, 3)
        Triangulated points per frame, camera frame (mm); NaN rows are missing (e.g. ``N = X·Y`` beams).
    camera : Camera
        The camera (to back-project the midline).
    fps : float
        Frame rate (Hz), for the vocal-fold frame's averaging window.
    midline_uv_px : ndarray of shape (F, 2, 2), optional
        Glottal midline end points per frame (px); NaN where unknown.
    glottis_mask : ndarray of bool, shape (F, H, W), optional
        Glottis segmentation, used when ``midline_uv_px`` is not given (its least-squares midline).
    midline_weight : ndarray of shape (F,), optional
        Confidence per frame of ``midline_uv_px`` (default: the glottis pixel count with masks, else 1).
    fold_mask : ndarray of bool, shape (F, H, W), optional
        Where the camera sees fold tissue (:func:`.outline.fold_regions`); its outline sizes each fold's
        surface (A–P ends, lateral border) so that the surface covers all of the fold that is seen.
    options : FitOptions, optional
    progress : callable, optional
        ``progress(stage, fraction)`` after each stage (``"align"``, ``"left"``, ``"right"``).
    chunk_frames : int or None
        Fit this many frames at a time, each block with ``iterations + 1`` neighbouring frames on either side
        (the temporal coupling reaches ``iterations − 1`` frames), so the result equals the whole sequence's
        fit (to rounding) while memory is bounded by the block; None: all frames at once.
        ``glottis_mask`` and ``fold_mask`` may be any array-likes that slice (read a block at a time).

    Returns
    -------
    SurfaceReconstruction
        One entry per input frame (none is dropped); ``folds[name].fitted`` marks the fitted ones.
    """
    options = options or FitOptions()
    points = np.asarray(points_xyz_mm, dtype=float)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points_xyz_mm must have shape (F, N, 3), got {points.shape}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    chunk = max(1, int(chunk_frames or len(points) or 1))
    n_frames = len(points)
    if midline_uv_px is None:
        if glottis_mask is None:
            raise ValueError("give midline_uv_px or glottis_mask: the glottal midline defines the fold frame")
        if len(glottis_mask) != n_frames:
            raise ValueError(f"glottis_mask has {len(glottis_mask)} frames, points_xyz_mm {n_frames}")
        parts = [
            midlines_from_masks(np.asarray(glottis_mask[a : a + chunk], dtype=bool))
            for a in range(0, n_frames, chunk)
        ]
        midline_uv_px = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 2, 2))
        if midline_weight is None:
            midline_weight = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0)
    window = max(1, int(round(options.frame_window_s * fps)) | 1)
    frames = align_sequence(
        points, midline_uv_px, camera, window_frames=window, midline_weight=midline_weight
    )
    if progress:
        progress("align", 1.0)
    picks = np.linspace(0, n_frames - 1, min(5, n_frames)).astype(int)
    spacing = (
        _median_spacing_mm(np.concatenate([_to_vf(points, frames, int(f), int(f) + 1) for f in picks]))
        if n_frames
        else 0.5
    )

    edges = None
    if glottis_mask is not None and options.edge_weight > 0:
        edges = glottal_edges(
            glottis_mask, frames, camera, bin_mm=0.5 * spacing, with_slopes=True, chunk_frames=chunk
        )
    pixels = None if fold_mask is None else _outline_pixels(fold_mask, frames, chunk)

    # The templates need only summaries of the whole sequence: each fold's finite points and per-frame minima.
    gathered: dict[str, tuple[list, list]] = {name: ([], []) for name in SIDES}
    for a in range(0, n_frames, chunk):
        points_vf = _to_vf(points, frames, a, min(a + chunk, n_frames))
        for name, side in SIDES.items():
            mine = _side_points(points_vf, side)
            finite = np.all(np.isfinite(mine), axis=-1)
            gathered[name][0].append(mine[finite])
            lateral_all = np.where(finite, side * mine[..., 0], np.inf)
            gathered[name][1].append(lateral_all.min(axis=1)[finite.sum(axis=1) >= 3])

    def hits_of(side: int):
        if pixels is None or not len(pixels):
            return None

        def hits(height: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
            found = [
                _outline_hits(*_pixel_rays(pixels[p : p + 2**20], frames, camera), height, side, offset)
                for p in range(0, len(pixels), 2**20)
            ]
            return np.concatenate([h[0] for h in found]), np.concatenate([h[1] for h in found])

        return hits

    models: dict[str, BM5Model | None] = {}
    for name, side in SIDES.items():
        pts, minima = gathered.pop(name)
        pts = np.concatenate(pts) if pts else np.zeros((0, 3))
        minima = np.concatenate(minima) if minima else np.zeros(0)
        models[name] = _template_from(
            pts, minima, side, options, spacing_mm=spacing, outline_hits=hits_of(side)
        )
        del pts, minima

    folds: dict[str, FoldFit] = {}
    for name, side in SIDES.items():
        if models[name] is None:
            logger.warning(
                "fold %s: fewer than %d points in the whole sequence; not fitted", name, options.min_points
            )
            model = BM5Model(
                options.profile or M5Profile(),
                side=side,
                ap_range_mm=(0.0, 1.0),
                n_u=options.n_u,
                n_v=options.n_v,
                eval_u=options.eval_u,
                eval_v=options.eval_v,
                medial_density=options.medial_density,
            )
            nan_nets = np.full((n_frames, model.n_v, model.n_u, 3), np.nan)
            folds[name] = FoldFit(
                model, nan_nets, np.zeros(n_frames, bool), np.zeros(n_frames, int), np.full(n_frames, np.nan)
            )
    todo = {name: side for name, side in SIDES.items() if name not in folds}
    halo = _halo_frames(options)
    nets = {name: np.full((n_frames, options.n_v, options.n_u, 3), np.nan) for name in todo}
    fitted = {name: np.zeros(n_frames, bool) for name in todo}
    used = {name: np.zeros(n_frames, int) for name in todo}
    rms = {name: np.full(n_frames, np.nan) for name in todo}

    def one_block(name: str, side: int, a0: int, b0: int, points_vf: np.ndarray) -> FoldFit:
        model = models[name]
        mine = _side_points(points_vf, side)
        if edges is None:
            return fit_fold(model, mine, frames.valid[a0:b0], options)
        bin_y, left_x, right_x, left_slope, right_slope = edges
        slope = (left_slope if side > 0 else right_slope) if options.edge_silhouette else None
        return fit_fold(
            model,
            mine,
            frames.valid[a0:b0],
            options,
            edge_y_mm=bin_y,
            edge_x_mm=(left_x if side > 0 else right_x)[a0:b0],
            edge_slope=None if slope is None else slope[a0:b0],
        )

    def store(name: str, fit: FoldFit, a: int, b: int, a0: int) -> None:
        keep = slice(a - a0, b - a0)
        nets[name][a:b] = fit.control_net_vf_mm[keep]
        fitted[name][a:b] = fit.fitted[keep]
        used[name][a:b] = fit.n_points[keep]
        rms[name][a:b] = fit.rms_residual_mm[keep]

    blocks = [(a, min(a + chunk, n_frames)) for a in range(0, n_frames, chunk)] if todo else []
    threads = min(options.threads, len(todo))
    # one BLAS thread per fold thread: BLAS's own threads on top would oversubscribe the cores
    with contextlib.ExitStack() as stack:
        pool = None
        if threads > 1:  # the folds are independent; numpy releases the GIL in the heavy parts
            stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
            pool = stack.enter_context(
                ThreadPoolExecutor(max_workers=threads, thread_name_prefix="vocalgrid-fit")
            )
        for a, b in blocks:
            a0, b0 = max(0, a - halo), min(n_frames, b + halo)
            points_vf = _to_vf(points, frames, a0, b0)
            if pool is not None:
                futures = {
                    name: pool.submit(one_block, name, side, a0, b0, points_vf) for name, side in todo.items()
                }
                results = {name: future.result() for name, future in futures.items()}
            else:
                results = {name: one_block(name, side, a0, b0, points_vf) for name, side in todo.items()}
            for name, fit in results.items():
                store(name, fit, a, b, a0)
    for name in todo:
        folds[name] = FoldFit(models[name], nets[name], fitted[name], used[name], rms[name])
    folds = {name: folds[name] for name in SIDES}
    if progress:
        for name in SIDES:
            progress(name, 1.0)
    return SurfaceReconstruction(frames=frames, folds=folds)
