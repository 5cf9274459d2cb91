"""The BM5 surface: the M5 profile as a cubic tensor-product B-spline surface, one per fold.

Fold frame
----------
The BM5 lives in the *vocal-fold frame* (mm, right-handed, see :mod:`.alignment`): ``z`` is the normal
of the glottal plane pointing up (superior, towards the camera), ``y`` runs along the glottal midline
(from its first to its second end point; posterior in the usual view), ``x = y × z`` is lateral, and the
midline is the line ``x = z = 0``. The fold with ``side = +1`` lies at ``x > 0`` (called ``left``: the
patient's left fold when the midline points posteriorly, as in :mod:`vocalgrid.simulator.anatomy`'s
larynx frame); ``side = −1`` is its mirror image (``right``).

Parameters and control net
--------------------------
``u ∈ [0, 1]`` runs once around the M5 profile in its own order (superior surface from the lateral corner
medially, the medial surface down, the inferior surface, up the lateral wall); it is arclength warped so
that the medial region (where the folds vibrate and the profile bends) gets ``medial_density`` times more
knots per mm. ``v ∈ [0, 1]`` runs along the A–P range ``ap_range_mm`` of ``y``. Both directions are clamped
uniform cubic B-splines; the control net has shape ``(n_v, n_u, 3)`` (A–P slice major). The profile's
control points are the least-squares B-spline fit of the densely sampled profile, so the template surface
deviates from the exact M5 on its superior and medial surfaces by :attr:`BM5Model.profile_error_mm` at
most (the inferior and lateral segments, which no camera sees, weigh less, and their corners are rounded).
Evaluation at fixed parameters is a matrix product with precomputed bases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from vocalgrid.toolkit.vocalfold import M5Profile

from .bspline import SpanPolynomials, basis_matrix, clamped_uniform_knots, greville_abscissae

__all__ = ["BM5Model", "grid_faces"]

#: Profile segments whose control points are held to the template ("inferior part constrained").
CONSTRAINED_SEGMENTS: tuple[str, ...] = ("inferior", "lateral")
#: Relative weight (square root) of the unseen inferior and lateral segments when the profile is fitted.
_UNSEEN_FIT_WEIGHT = 0.1
#: Length (mm) of the smooth ramps between the normal and the medial knot density.
_DENSITY_RAMP_MM = 1.0
#: Closest-point re-parametrisations when the profile's control points are fitted.
_PARAMETER_CORRECTIONS = 3


def grid_faces(n_v: int, n_u: int, *, side: int, wrap_u: bool = True) -> np.ndarray:
    """Triangles of an ``(n_v, n_u)`` vertex grid (vertex ``i_v·n_u + i_u``), outward for the BM5 of ``side``.

    Parameters
    ----------
    n_v : int
        Vertex rows (samples of ``v``, along the A–P direction).
    n_u : int
        Vertices per row (samples of ``u``, around the M5 profile).
    side : {+1, −1}
        The fold (``+1``: at ``x > 0`` of the vocal-fold frame); the other side's triangles wind the other
        way, so both face outward.
    wrap_u : bool
        Close each row: connect its last vertex back to its first.

    Returns
    -------
    ndarray of int32, shape (T, 3)
        Vertex indices, two triangles per grid quad (``T = 2 (n_v − 1) n_u`` with ``wrap_u``, else
        ``2 (n_v − 1)(n_u − 1)``); with ``wrap_u`` the last column connects back to the first (the profile's
        seam at the superior-lateral corner).
    """
    cols = n_u if wrap_u else n_u - 1
    iv, iu = np.meshgrid(np.arange(n_v - 1), np.arange(cols), indexing="ij")
    a = iv * n_u + iu
    b = iv * n_u + (iu + 1) % n_u
    c = (iv + 1) * n_u + iu
    d = (iv + 1) * n_u + (iu + 1) % n_u
    if side > 0:
        tris = np.stack([np.stack([a, c, b], -1), np.stack([b, c, d], -1)], axis=2)
    else:
        tris = np.stack([np.stack([a, b, c], -1), np.stack([b, d, c], -1)], axis=2)
    return tris.reshape(-1, 3).astype(np.int32)


@dataclass(frozen=True, eq=False)
class BM5Model:
    """The BM5 template of one fold and its precomputed bases (vocal-fold frame, mm).

    Parameters
    ----------
    profile : M5Profile
        Cross-section of the template (its ``depth_mm`` is the lateral extent of the surface).
    side : {+1, −1}
        ``+1`` for the fold at ``x > 0`` (``left``), ``−1`` for its mirror image (``right``).
    ap_range_mm : tuple of float
        ``(y0, y1)``, A–P extent of the surface along the midline (mm), ``y0 < y1``.
    medial_offset_mm : float
        Lateral distance of the template's medial tip from the midline (mm, ≥ 0).
    superior_height_mm : float
        Height ``z`` of the template's flat superior surface (mm).
    n_u, n_v : int
        Control-net size: control points around the profile (≥ 8) and along A–P (≥ 4).
    eval_u, eval_v : int
        Vertices of the evaluation grid around the profile and along A–P.

    Attributes
    ----------
    profile_error_mm : float
        Largest distance (mm) from the exact M5 superior and medial surfaces to the template curve.
    medial_density : float
        Knot density in the medial region relative to the rest of the profile (≥ 1).

    Examples
    --------
    >>> model = BM5Model(M5Profile(depth_mm=6.0), side=+1, ap_range_mm=(0.0, 12.0))
    >>> vertices_mm = model.evaluate(model.control_net_mm)      # (eval_v · eval_u, 3)
    """

    profile: M5Profile
    side: int
    ap_range_mm: tuple[float, float]
    medial_offset_mm: float = 0.0
    superior_height_mm: float = 0.0
    n_u: int = 16
    n_v: int = 8
    eval_u: int = 96
    eval_v: int = 48
    medial_density: float = 3.0
    knots_u: np.ndarray = field(init=False, repr=False)
    knots_v: np.ndarray = field(init=False, repr=False)
    control_net_mm: np.ndarray = field(init=False, repr=False)
    basis_u: np.ndarray = field(init=False, repr=False)
    basis_v: np.ndarray = field(init=False, repr=False)
    faces: np.ndarray = field(init=False, repr=False)
    constrained: np.ndarray = field(init=False, repr=False)
    landmark_u: dict = field(init=False, repr=False)
    profile_error_mm: float = field(init=False)
    _s_of_u: tuple = field(init=False, repr=False)
    _poly_u: SpanPolynomials = field(init=False, repr=False)
    _poly_v: SpanPolynomials = field(init=False, repr=False)
    _offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.profile, M5Profile):
            raise ValueError(f"BM5Model.profile must be an M5Profile, got {type(self.profile).__name__}")
        if self.side not in (1, -1):
            raise ValueError(f"BM5Model.side must be +1 or -1, got {self.side!r}")
        y0, y1 = (float(v) for v in self.ap_range_mm)
        if not (math.isfinite(y0) and math.isfinite(y1) and y1 > y0):
            raise ValueError(
                f"BM5Model.ap_range_mm must be finite (y0, y1) with y1 > y0, got {self.ap_range_mm!r}"
            )
        object.__setattr__(self, "ap_range_mm", (y0, y1))
        for name, low in (("n_u", 8), ("n_v", 4), ("eval_u", 8), ("eval_v", 2)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"BM5Model.{name} must be an integer ≥ {low}, got {value!r}")
        for name in ("medial_offset_mm", "superior_height_mm", "medial_density"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"BM5Model.{name} must be finite, got {getattr(self, name)!r}")
        if self.medial_offset_mm < 0:
            raise ValueError(f"BM5Model.medial_offset_mm must be ≥ 0, got {self.medial_offset_mm!r}")
        if self.medial_density < 1:
            raise ValueError(f"BM5Model.medial_density must be ≥ 1, got {self.medial_density!r}")

        profile = self.profile
        marks = profile.landmarks()
        # Arclength warp: u is the normalised integral of a density that is `medial_density` in the medial
        # band. (raised-cosine ramps of _DENSITY_RAMP_MM keep the parametrisation smooth).
        band = (marks.superior_medial.s_mm - 1.0, marks.inferior_medial.s_mm + 1.0)
        s_dense = np.linspace(0.0, profile.length_mm, 4001)
        rise = np.clip((s_dense - band[0] + _DENSITY_RAMP_MM) / _DENSITY_RAMP_MM, 0.0, 1.0)
        fall = np.clip((band[1] + _DENSITY_RAMP_MM - s_dense) / _DENSITY_RAMP_MM, 0.0, 1.0)
        bump = 0.5 * (1 - np.cos(np.pi * np.minimum(rise, fall)))
        density = 1.0 + (self.medial_density - 1.0) * bump
        cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(s_dense))])
        u_dense = cumulative / cumulative[-1]
        object.__setattr__(self, "_s_of_u", (u_dense, s_dense))

        knots_u = clamped_uniform_knots(self.n_u)
        knots_v = clamped_uniform_knots(self.n_v)
        samples_s = profile.sample_s_mm(0.02, line_chord_mm=0.05)
        samples_s = np.append(samples_s, profile.length_mm)
        samples_xz = profile.point_at(samples_s)
        samples_u = np.interp(samples_s, s_dense, u_dense)
        design = basis_matrix(samples_u, knots_u)
        # The unseen lateral corners cannot be followed by a smooth spline: weight them down so that the
        # superior and medial surfaces (what a camera sees) are reproduced closely.
        names = [seg.name for seg in profile.segments]
        sample_segment = np.clip(
            np.searchsorted(profile.segment_start_s_mm, samples_s, side="right") - 1, 0, 5
        )
        seen = ~np.isin(np.array(names)[sample_segment], CONSTRAINED_SEGMENTS)
        sqrt_w = np.where(seen, 1.0, _UNSEEN_FIT_WEIGHT)[:, None]
        profile_cp, *_ = np.linalg.lstsq(sqrt_w * design, sqrt_w * samples_xz, rcond=None)
        curve_u = np.linspace(0.0, 1.0, 2001)
        curve_design = basis_matrix(curve_u, knots_u)
        for _ in range(_PARAMETER_CORRECTIONS):  # re-parametrise the samples by their closest curve points
            curve = curve_design @ profile_cp
            _, nearest = cKDTree(curve).query(samples_xz)
            design = curve_design[nearest]
            profile_cp, *_ = np.linalg.lstsq(sqrt_w * design, sqrt_w * samples_xz, rcond=None)
        curve = curve_design @ profile_cp
        distance, _ = cKDTree(curve).query(samples_xz)
        error = float(np.max(distance[seen]))
        greville_v = greville_abscissae(knots_v)
        ap_y = y0 + (y1 - y0) * greville_v
        net = np.empty((self.n_v, self.n_u, 3))
        net[..., 0] = self.side * (profile_cp[None, :, 0] + self.medial_offset_mm)
        net[..., 1] = ap_y[:, None]
        net[..., 2] = profile_cp[None, :, 1] + self.superior_height_mm
        net.flags.writeable = False

        greville_u = greville_abscissae(knots_u)
        greville_s = np.interp(greville_u, u_dense, s_dense)
        segment_index = np.clip(
            np.searchsorted(profile.segment_start_s_mm, greville_s, side="right") - 1, 0, 5
        )
        constrained_u = np.isin(np.array(names)[segment_index], CONSTRAINED_SEGMENTS)
        constrained = np.broadcast_to(constrained_u, (self.n_v, self.n_u)).copy()
        constrained.flags.writeable = False

        eval_u_param = np.linspace(0.0, 1.0, self.eval_u, endpoint=False)  # u = 1 repeats u = 0 (the seam)
        eval_v_param = np.linspace(0.0, 1.0, self.eval_v)
        for name, value in (
            ("knots_u", knots_u),
            ("knots_v", knots_v),
            ("control_net_mm", net),
            ("basis_u", basis_matrix(eval_u_param, knots_u)),
            ("basis_v", basis_matrix(eval_v_param, knots_v)),
            ("faces", grid_faces(self.eval_v, self.eval_u, side=self.side)),
            ("constrained", constrained),
        ):
            if value.flags.writeable:
                value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "profile_error_mm", error)
        object.__setattr__(self, "_poly_u", SpanPolynomials(knots_u))
        object.__setattr__(self, "_poly_v", SpanPolynomials(knots_v))
        object.__setattr__(
            self, "_offsets", (np.arange(4)[:, None] * self.n_u + np.arange(4)[None, :]).reshape(16)
        )
        object.__setattr__(
            self,
            "landmark_u",
            {name: float(np.interp(mark.s_mm, s_dense, u_dense)) for name, mark in marks.as_dict().items()},
        )

    # ------------------------------------------------------------------ parameters

    @property
    def n_control(self) -> int:
        """Number of control points, ``n_v · n_u``."""
        return self.n_v * self.n_u

    @property
    def n_vertices(self) -> int:
        """Vertices of the evaluation grid, ``eval_v · eval_u``."""
        return self.eval_v * self.eval_u

    def u_from_s(self, s_mm: np.ndarray) -> np.ndarray:
        """Profile parameter ``u`` of the template's arclength ``s_mm`` (same shape)."""
        u_dense, s_dense = self._s_of_u
        return np.interp(s_mm, s_dense, u_dense)

    def v_from_y(self, y_mm: np.ndarray) -> np.ndarray:
        """A–P parameter ``v = (y − y0)/(y1 − y0)`` (not clipped) of fold-frame ``y_mm``."""
        y0, y1 = self.ap_range_mm
        return (np.asarray(y_mm, dtype=float) - y0) / (y1 - y0)

    # ------------------------------------------------------------------ evaluation

    def evaluate(self, control_net_mm: np.ndarray) -> np.ndarray:
        """Evaluation-grid vertices of control net(s).

        Parameters
        ----------
        control_net_mm : ndarray of shape (..., n_v, n_u, 3)
            Control nets (any frame: the surface is affine-invariant).

        Returns
        -------
        ndarray of shape (..., eval_v · eval_u, 3)
            Vertex ``i_v · eval_u + i_u`` at ``(u, v) = (i_u / eval_u, i_v / (eval_v − 1))``; triangles in
            :attr:`faces`.
        """
        net = np.asarray(control_net_mm, dtype=float)
        if net.shape[-3:] != (self.n_v, self.n_u, 3):
            raise ValueError(
                f"control_net_mm must have shape (..., {self.n_v}, {self.n_u}, 3), got {net.shape}"
            )
        rows = np.einsum("va,...abk->...vbk", self.basis_v, net)
        grid = np.einsum("ub,...vbk->...vuk", self.basis_u, rows)
        return grid.reshape(net.shape[:-3] + (self.n_vertices, 3))

    def basis_at(self, u: np.ndarray, v: np.ndarray, *, derivatives: bool = False):
        """Compact tensor basis at parameters ``(u, v)`` (shape ``(...)``, clipped to ``[0, 1]``).

        Returns
        -------
        index : ndarray of int, shape (..., 16)
            Flat control-point indices ``a · n_u + b`` of the 4 × 4 non-zero basis functions.
        weight : ndarray of shape (..., 16)
            Their values (sum 1).
        weight_du, weight_dv : ndarray of shape (..., 16)
            Partial derivatives by ``u`` and ``v`` (only with ``derivatives``).
        """
        fu, bu, du = self._poly_u(u, derivative=True)
        fv, bv, dv = self._poly_v(v, derivative=True)
        index = (fv * self.n_u + fu)[..., None] + self._offsets
        shape = index.shape
        weight = (bv[..., :, None] * bu[..., None, :]).reshape(shape)
        if not derivatives:
            return index, weight
        weight_du = (bv[..., :, None] * du[..., None, :]).reshape(shape)
        weight_dv = (dv[..., :, None] * bu[..., None, :]).reshape(shape)
        return index, weight, weight_du, weight_dv

    def dense_bases(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dense one-dimensional bases and their derivatives at parameters ``(u, v)`` (shape ``(...)``).

        Returns
        -------
        basis_u : ndarray of shape (..., 2, n_u)
            ``[..., 0, b]`` the profile basis functions at ``u``, ``[..., 1, b]`` their ``u`` derivatives.
        basis_v : ndarray of shape (..., 2, n_v)
            The same along A–P at ``v``. The surface is ``S = Σ_a Σ_b basis_v[0, a]·basis_u[0, b]·C[a, b]``.
        """
        out = []
        for poly, x, n in ((self._poly_u, u, self.n_u), (self._poly_v, v, self.n_v)):
            first, values, derivs = poly(x, derivative=True)
            dense = np.zeros(first.shape + (2, n))
            rows = np.indices(first.shape)
            for k in range(4):
                dense[(*rows, 0, first + k)] = values[..., k]
                dense[(*rows, 1, first + k)] = derivs[..., k]
            out.append(dense)
        return out[0], out[1]

    def point_at(self, control_net_mm: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Surface points at ``(u, v)`` (shape ``(...)``) of one control net ``(n_v, n_u, 3)``; shape ``(...,
        3)``."""
        index, weight = self.basis_at(u, v)
        flat = np.asarray(control_net_mm, dtype=float).reshape(-1, 3)
        return np.einsum("...k,...kc->...c", weight, flat[index])
