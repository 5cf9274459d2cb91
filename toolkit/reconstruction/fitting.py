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
   are held at the template ("inferior part constrained"), so only the others are unknowns; solved by Jacobi sweeps that reuse the
   neighbouring frames' previous estimate. ``w_i`` are robust (Huber) weights; points farther than
   ``outlier_distance_mm`` from the current surface get weight 0.
4. **Frames.** A fold is *fitted* in a frame when its frame is valid and at least ``min_points`` of its
   points take part; other frames keep their place in every output (NaN surfaces, ``fitted = False``).

All weights are per point (mm⁻² · mm²): the data term sums over points, the regularisers over control
points, so the balance depends on the dot density per control point, not on the image.
"""

from __future__ import annotations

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

__all__ = ["SIDES", "FitOptions", "FoldFit", "SurfaceReconstruction", "build_template", "fit_fold", "fit_sequence", "glottal_edges"]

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
        Template cross-section (its ``depth_mm`` is replaced by the data's lateral extent); None: Scherer's M5.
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
            raise ValueError(f"FitOptions.profile must be an M5Profile or None, got {type(self.profile).__name__}")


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

    def vertices_vf_mm(self, name: str) -> np.ndarray:
        """Mesh vertices of fold ``name``, vocal-fold frame, shape (F, V, 3) (mm); NaN where not fitted."""
        fit = self.folds[name]
        return fit.model.evaluate(fit.control_net_vf_mm)

    def vertices_mm(self, name: str) -> np.ndarray:
        """Mesh vertices of fold ``name``, camera frame, shape (F, V, 3) (mm); NaN where not fitted."""
        return self.frames.to_cam(self.vertices_vf_mm(name))

    def control_net_mm(self, name: str) -> np.ndarray:
        """Control nets of fold ``name``, camera frame, shape (F, n_v, n_u, 3) (mm); NaN where not fitted."""
        return self.frames.to_cam(self.folds[name].control_net_vf_mm)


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
    lateral = side * pts[:, 0]
    lateral_all = np.where(finite, side * points_vf_mm[..., 0], np.inf)
    per_frame_min = lateral_all.min(axis=1)[finite.sum(axis=1) >= 3]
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
    if outline_rays_vf is not None and len(outline_rays_vf[0]):
        centre, ray = outline_rays_vf
        with np.errstate(invalid="ignore", divide="ignore"):
            hit = centre + ((height - centre[:, 2]) / ray[:, 2])[:, None] * ray
        hit = hit[np.all(np.isfinite(hit), axis=1) & (side * hit[:, 0] > offset)]
        if len(hit) >= 20:
            o0, o1 = np.percentile(hit[:, 1], [_OUTLINE_PERCENTILE, 100 - _OUTLINE_PERCENTILE])
            y0, y1 = min(y0, float(o0)), max(y1, float(o1))
            seen_extent = float(np.percentile(side * hit[:, 0], 100 - _OUTLINE_PERCENTILE)) - offset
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
    """Initial ``u`` of points (profile coordinates relative to the template): closest template profile point."""
    samples_u = np.linspace(0.0, 1.0, 2048, endpoint=False)
    row = model.control_net_mm[0]
    curve = basis_matrix(samples_u, model.knots_u) @ np.stack([model.side * row[:, 0], row[:, 2]], axis=-1)
    _, nearest = cKDTree(curve).query(np.stack([lateral, height], axis=-1))
    return samples_u[nearest]


def _pack(points_vf_mm: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move each frame's present points to the front; returns (F, N', 3) points, (F, N') presence and order."""
    counts = present.sum(axis=1)
    width = max(int(counts.max()) if counts.size else 0, 1)
    order = np.argsort(~present, axis=1, kind="stable")[:, :width]
    packed = np.take_along_axis(points_vf_mm, order[..., None], axis=1)
    mask = np.take_along_axis(present, order, axis=1)
    return np.where(mask[..., None], packed, 0.0), mask, order


def _surface_and_jacobian(nets: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray):
    """Points and ∂/∂u, ∂/∂v of surfaces (F, n_v, n_u, 3) at points with dense bases (F, N, 2, n_u), (F, N, 2, n_v)."""
    n_frames, n_v, n_u, _ = nets.shape
    flat = nets.reshape(n_frames, n_v, n_u * 3)
    n_points = basis_v.shape[1]
    rows = np.matmul(basis_v.reshape(n_frames, n_points * 2, n_v), flat).reshape(n_frames, n_points, 2, n_u, 3)  # A–P contraction
    both = np.matmul(basis_u, rows[:, :, 0])  # (F, N, 2, 3): the point and ∂/∂u
    d_v = np.matmul(basis_u[..., :1, :], rows[:, :, 1])[..., 0, :]
    return both[..., 0, :], both[..., 1, :], d_v


def _template_surface(template: np.ndarray, basis_u: np.ndarray, basis_v: np.ndarray) -> np.ndarray:
    """Points (F, N, 3) of the one template net (n_v, n_u, 3) at points with dense bases."""
    n_v, n_u, _ = template.shape
    rows = (basis_v[..., 0, :].reshape(-1, n_v) @ template.reshape(n_v, n_u * 3)).reshape(basis_u.shape[:2] + (n_u, 3))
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
    new_u = np.clip(u + np.clip(np.where(ok, (c * gu - b * gv) / safe, 0.0), -_MAX_STEP_U, _MAX_STEP_U), 0.0, 1.0)
    new_v = np.clip(v + np.clip(np.where(ok, (a * gv - b * gu) / safe, 0.0), -_MAX_STEP_V, _MAX_STEP_V), 0.0, 1.0)
    predicted = residual - (new_u - u)[..., None] * d_u - (new_v - v)[..., None] * d_v
    return new_u, new_v, np.linalg.norm(predicted, axis=-1)


def glottal_edges(
    glottis_mask: np.ndarray,
    frames: FoldFrames,
    camera: Camera,
    *,
    bin_mm: float,
    with_slopes: bool = False,
) -> tuple[np.ndarray, ...]:
    """Lateral positions of both folds' medial edges from the glottis outline, per A–P bin and frame.

    Each outline pixel centre of the glottis is back-projected onto the frame's glottal plane (``z = 0`` of the
    vocal-fold frame); in every A–P bin of width ``bin_mm`` that holds glottis pixels, the left fold's
    edge is at the largest ``x`` (plus half a pixel's footprint) and the right fold's at the smallest.

    Returns
    -------
    bin_y_mm : ndarray of shape (B,)
        Bin centres (A–P, vocal-fold frame).
    left_x_mm, right_x_mm : ndarray of shape (F, B)
        Edge ``x`` of each fold (NaN where the bin has no glottis pixel).
    left_slope, right_slope : ndarray of shape (F, B)
        Only with ``with_slopes``: ``dx/dz`` of the viewing ray through that edge pixel (vocal-fold frame).
        The ray is the line ``x = x_edge + slope·z``: the fold's silhouette, wherever its height, lies on it.
    """
    masks = np.asarray(glottis_mask, dtype=bool)
    if masks.ndim != 3 or masks.shape[0] != frames.n_frames:
        raise ValueError(f"glottis_mask must have shape ({frames.n_frames}, H, W), got {masks.shape}")
    kernel = np.ones((3, 3), np.uint8)
    outline = np.zeros_like(masks)
    for f in np.flatnonzero(masks.any(axis=(1, 2))):  # the outline is enough
        outline[f] = masks[f] & ~cv2.erode(masks[f].view(np.uint8), kernel).astype(bool)
    masks = outline
    masks &= frames.valid[:, None, None]
    n_frames = masks.shape[0]
    frame, rows, cols = np.nonzero(masks)
    if len(frame) == 0:
        empty = np.full((n_frames, 0), np.nan)
        return (np.zeros(0), empty, empty.copy()) + ((empty.copy(), empty.copy()) if with_slopes else ())
    rays = camera.unproject(np.stack([cols, rows], axis=-1).astype(float))
    R = frames.R_cam_from_vf[frame]  # (P, 3, 3)
    origin = frames.origin_mm[frame]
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
        empty = np.full((n_frames, 0), np.nan)
        return (np.zeros(0), empty, empty.copy()) + ((empty.copy(), empty.copy()) if with_slopes else ())
    edges_y = np.arange(np.floor(y.min() / bin_mm), np.ceil(y.max() / bin_mm) + 1) * bin_mm
    n_bins = max(len(edges_y) - 1, 1)
    index = frame * n_bins + np.clip(np.searchsorted(edges_y, y, side="right") - 1, 0, n_bins - 1)
    hi = np.full(n_frames * n_bins, -np.inf)
    lo = np.full(n_frames * n_bins, np.inf)
    np.maximum.at(hi, index, x + half_pixel)
    np.minimum.at(lo, index, x - half_pixel)
    left = np.where(np.isfinite(hi), hi, np.nan).reshape(n_frames, n_bins)
    right = np.where(np.isfinite(lo), lo, np.nan).reshape(n_frames, n_bins)
    if len(edges_y) < 2:
        edges_y = np.array([edges_y[0], edges_y[0] + bin_mm])
    centres = 0.5 * (edges_y[:-1] + edges_y[1:])
    if not with_slopes:
        return centres, left, right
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
    return centres, left, right, slope_left.reshape(n_frames, n_bins), slope_right.reshape(n_frames, n_bins)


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
    """``z`` (F, K) of the surfaces (F, n_v, n_u, 3) at the edges' dense bases (F, K, 2, n_u), (F, K, 2, n_v)."""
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
        u = _closest_template_u(model, model.side * points[..., 0] - model.medial_offset_mm, points[..., 2] - model.superior_height_mm)
    weight = present.astype(float)
    template = np.asarray(model.control_net_mm)
    free_u = _free_profile_columns(model)
    n_free = model.n_v * len(free_u)
    regulariser = _regulariser(model, options, (np.arange(model.n_v)[:, None] * model.n_u + free_u[None, :]).reshape(-1))
    displacement = np.zeros((n_frames, n_free, 3))
    neighbours = np.zeros(n_frames)
    neighbours[1:] += 1
    neighbours[:-1] += 1
    template_nets = np.broadcast_to(template, (n_frames,) + template.shape)
    nets = np.array(template_nets)
    use_edges = edge_y_mm is not None and edge_x_mm is not None and options.edge_weight > 0 and np.size(edge_y_mm) > 0
    if use_edges:
        edge_y = np.asarray(edge_y_mm, dtype=float)
        edge_target = np.asarray(edge_x_mm, dtype=float)
        edge_vv = model.v_from_y(edge_y)
        inside = (edge_vv >= 0) & (edge_vv <= 1)
        edge_present = (np.isfinite(edge_target) & inside[None, :] & usable_frames[:, None]).astype(float)
        use_edges = bool(edge_present.any())
        edge_v = np.broadcast_to(np.clip(edge_vv, 0.0, 1.0), edge_target.shape)
        _, eb_v = model.dense_bases(np.zeros(edge_v.shape), edge_v)
        medial_u_grid = np.linspace(model.landmark_u["superior_medial"], model.landmark_u["entrance_tangent"], _MEDIAL_SAMPLES)
        medial_basis_u = basis_matrix(medial_u_grid, model.knots_u)
        edge_basis_v = np.ascontiguousarray(eb_v[..., 0, :])
        slope = None if edge_slope is None else np.nan_to_num(np.asarray(edge_slope, dtype=float))
    for round_index in range(options.iterations):
        basis_u, basis_v = model.dense_bases(u, v)
        target = points - _template_surface(template, basis_u, basis_v)
        rows = (basis_v[..., 0, :, None] * basis_u[..., 0, :][..., None, free_u]).reshape(points.shape[:2] + (n_free,))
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
            erows = (eb_v[..., 0, :, None] * eb_u[..., 0, :][..., None, free_u]).reshape(edge_u.shape + (n_free,))
            template_x = _template_surface(template, eb_u, eb_v)[..., 0]
            goal = edge_target
            if slope is not None:  # the silhouette point's current height fixes where on the ray it must be
                height = _edge_height(nets, eb_u, eb_v)
                goal = edge_target + slope * height
            ew = options.edge_weight * edge_present
            matrix_x = matrix + np.einsum("fki,fkj->fij", erows * ew[..., None], erows, optimize=True)
            rhs_x = rhs[..., 0] + np.einsum("fki,fk->fi", erows * ew[..., None], np.nan_to_num(goal - template_x))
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
            logger.debug("round %d: median residual %.4f mm", round_index, float(np.median(distance[inlier])) if inlier.any() else float("nan"))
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


def _outline_rays(fold_mask: np.ndarray, frames: FoldFrames, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres and viewing rays, vocal-fold frame, of the outline pixels of ``fold_mask`` (F, H, W)."""
    masks = np.asarray(fold_mask, dtype=bool)
    if masks.ndim != 3 or masks.shape[0] != frames.n_frames:
        raise ValueError(f"fold_mask must have shape ({frames.n_frames}, H, W), got {masks.shape}")
    kernel = np.ones((3, 3), np.uint8)
    outline = np.zeros_like(masks)
    for f in np.flatnonzero(masks.any(axis=(1, 2)) & frames.valid):
        outline[f] = masks[f] & ~cv2.erode(masks[f].view(np.uint8), kernel).astype(bool)
    frame, rows, cols = np.nonzero(outline)
    if not len(frame):
        return np.zeros((0, 3)), np.zeros((0, 3))
    rays = camera.unproject(np.stack([cols, rows], axis=-1).astype(float))
    R = frames.R_cam_from_vf[frame]
    centre = np.einsum("pk,pkj->pj", -frames.origin_mm[frame], R)
    return centre, np.einsum("pk,pkj->pj", rays, R)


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
    if midline_uv_px is None:
        if glottis_mask is None:
            raise ValueError("give midline_uv_px or glottis_mask: the glottal midline defines the fold frame")
        midline_uv_px, counts = midlines_from_masks(glottis_mask)
        if midline_weight is None:
            midline_weight = counts
    window = max(1, int(round(options.frame_window_s * fps)) | 1)
    frames = align_sequence(points, midline_uv_px, camera, window_frames=window, midline_weight=midline_weight)
    if progress:
        progress("align", 1.0)
    safe = np.where(frames.valid[:, None, None], points, np.nan)
    R = np.where(frames.valid[:, None, None], frames.R_cam_from_vf, np.eye(3))
    origin = np.where(frames.valid[:, None], frames.origin_mm, 0.0)
    points_vf = np.einsum("fji,fnj->fni", R, safe - origin[:, None, :])
    spacing = _median_spacing_mm(points_vf)
    n_frames = len(points)

    edges = None
    if glottis_mask is not None and options.edge_weight > 0:
        edges = glottal_edges(glottis_mask, frames, camera, bin_mm=0.5 * spacing, with_slopes=True)
    outline = None if fold_mask is None else _outline_rays(fold_mask, frames, camera)

    def one_fold(name: str, side: int) -> FoldFit:
        mine = np.where((side * points_vf[..., 0] > 0)[..., None], points_vf, np.nan)
        model = build_template(mine, side, options, spacing_mm=spacing, outline_rays_vf=outline)
        if model is None:
            logger.warning("fold %s: fewer than %d points in the whole sequence; not fitted", name, options.min_points)
            model = BM5Model(options.profile or M5Profile(), side=side, ap_range_mm=(0.0, 1.0), n_u=options.n_u,
                             n_v=options.n_v, eval_u=options.eval_u, eval_v=options.eval_v, medial_density=options.medial_density)
            nan_nets = np.full((n_frames, model.n_v, model.n_u, 3), np.nan)
            return FoldFit(model, nan_nets, np.zeros(n_frames, bool), np.zeros(n_frames, int), np.full(n_frames, np.nan))
        if edges is None:
            return fit_fold(model, mine, frames.valid, options)
        bin_y, left_x, right_x, left_slope, right_slope = edges
        slope = (left_slope if side > 0 else right_slope) if options.edge_silhouette else None
        return fit_fold(model, mine, frames.valid, options, edge_y_mm=bin_y, edge_x_mm=left_x if side > 0 else right_x, edge_slope=slope)

    folds: dict[str, FoldFit] = {}
    if options.threads > 1:  # the folds are independent; numpy releases the GIL in the heavy parts
        # one BLAS thread per fold thread: BLAS's own threads on top would oversubscribe the cores
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(
            max_workers=min(options.threads, len(SIDES)), thread_name_prefix="vocalgrid-fit"
        ) as pool:
            futures = {name: pool.submit(one_fold, name, side) for name, side in SIDES.items()}
            for name, future in futures.items():
                folds[name] = future.result()
                if progress:
                    progress(name, 1.0)
    else:
        for name, side in SIDES.items():
            folds[name] = one_fold(name, side)
            if progress:
                progress(name, 1.0)
    return SurfaceReconstruction(frames=frames, folds=folds)
