"""Metric measurements of the vibrating folds from their surfaces (vocal-fold frame, mm, s).

Every measurement is geometric, computed from vertices alone, so the same function measures a fitted BM5
and a true dense mesh (that is how the evaluation compares them):

- at each **point of interest** (an A–P position ``y`` along the midline) and fold, from the vertices in a
  slab ``|y − y_k| ≤ slab_mm``:

  - ``vertical_mm`` — height of the fold's top (max ``z``): the superior surface near the medial margin;
  - ``lateral_mm`` — distance from the midline of its medial-most point (min ``side·x``) above the
    inferior-margin height (the medial surface, not the inferior surface below it);
  - ``superior_margin_mm`` / ``inferior_margin_mm`` — distance from the midline of the medial surface at
    fixed heights below the fold's rest top (the upper and lower ends of the M5 medial surface by default:
    ``R_ψ`` and ``T`` below it); the inferior margin is rarely seen from above, so it is mostly the
    model's extrapolation;
  - displacements are these minus their median over the fitted frames; ``velocity_mm_per_s`` is the time
    derivative of ``vertical_mm``.
- ``glottal_area_mm2`` — the gap between the folds' medial edges integrated along A–P over the given range
  (on the glottal plane).
- Summary per fold: amplitudes (half the peak-to-peak range over the fitted frames), peak vertical velocity,
  the fundamental frequency (from the glottal area) and the phase of the fundamental of each signal; phase
  differences left − right and superior − inferior margin (rad, wrapped to (−π, π]).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .fitting import SurfaceReconstruction

__all__ = [
    "Measurements",
    "PointsOfInterest",
    "default_points_of_interest",
    "fold_measurements",
    "fundamental",
    "glottal_area_mm2",
    "measure",
    "measure_blocks",
    "section_tops",
]


@dataclass(frozen=True)
class PointsOfInterest:
    """Where to measure (vocal-fold frame, mm).

    Parameters
    ----------
    ap_y_mm : tuple of float
        A–P positions of the points of interest along the midline.
    area_range_mm : tuple of float
        ``(y0, y1)`` over which the glottal area is integrated.
    superior_depth_mm, inferior_depth_mm : float
        Heights below the rest top at which the superior / inferior margins are measured.
    slab_mm : float
        Half-width of the A–P slab of vertices taken for a section.
    band_mm : float
        Half-height of the height band for the margins.
    """

    ap_y_mm: tuple[float, ...]
    area_range_mm: tuple[float, float]
    superior_depth_mm: float = 1.0
    inferior_depth_mm: float = 3.0
    slab_mm: float = 0.4
    band_mm: float = 0.25

    def __post_init__(self) -> None:
        if not self.ap_y_mm or not all(math.isfinite(y) for y in self.ap_y_mm):
            raise ValueError(f"PointsOfInterest.ap_y_mm must be finite positions, got {self.ap_y_mm!r}")
        y0, y1 = self.area_range_mm
        if not (math.isfinite(y0) and math.isfinite(y1) and y1 > y0):
            raise ValueError(
                f"PointsOfInterest.area_range_mm must be (y0, y1) with y1 > y0, got {self.area_range_mm!r}"
            )
        for name in ("slab_mm", "band_mm", "superior_depth_mm", "inferior_depth_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PointsOfInterest.{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def names(self) -> list[str]:
        """Labels of the points of interest: ``ap25`` etc. by their position in the area range (percent)."""
        y0, y1 = self.area_range_mm
        return [f"ap{round(100 * (y - y0) / (y1 - y0)):02d}" for y in self.ap_y_mm]


def _nanmedian_columns(values: np.ndarray) -> np.ndarray:
    """Median over axis 0 ignoring NaN; NaN for all-NaN columns (without numpy's warning)."""
    out = np.full(values.shape[1:], np.nan)
    finite = np.isfinite(values).any(axis=0)
    if finite.any():
        out[finite] = np.nanmedian(values[:, finite], axis=0)
    return out


def _masked_extreme(values: np.ndarray, mask: np.ndarray, kind: str) -> np.ndarray:
    fill = -np.inf if kind == "max" else np.inf
    data = np.where(mask, values, fill)
    out = data.max(axis=-1) if kind == "max" else data.min(axis=-1)
    out[~np.isfinite(out)] = np.nan
    return out


def fold_measurements(
    vertices_vf_mm: np.ndarray, side: int, points: PointsOfInterest, *, rest_top_mm: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Section measurements of one fold at each point of interest.

    Parameters
    ----------
    vertices_vf_mm : ndarray of shape (F, V, 3)
        The fold's surface per frame, vocal-fold frame (mm); NaN frames stay NaN.
    side : {+1, −1}
        The fold's side (``+1``: ``x > 0``).
    points : PointsOfInterest
    rest_top_mm : ndarray of shape (P,), optional
        The fold's rest top at each point (the median over frames of ``vertical_mm``), when ``vertices_vf_mm``
        is only a part of the sequence (:func:`measure_blocks`); default: from these frames.

    Returns
    -------
    dict of str to ndarray of shape (F, P)
        ``vertical_mm``, ``lateral_mm``, ``superior_margin_mm``, ``inferior_margin_mm`` (absolute
        positions; see the module docstring).
    """
    v = np.asarray(vertices_vf_mm, dtype=float)
    lateral = side * v[..., 0]
    y = v[..., 1]
    z = v[..., 2]
    ap = np.asarray(points.ap_y_mm, dtype=float)
    with np.errstate(invalid="ignore"):
        slab = np.abs(y[:, None, :] - ap[None, :, None]) <= points.slab_mm  # (F, P, V)
    top = _masked_extreme(z[:, None, :], slab, "max")
    rest_top = _nanmedian_columns(top) if rest_top_mm is None else np.asarray(rest_top_mm, dtype=float)
    with np.errstate(invalid="ignore"):
        upper = slab & (
            z[:, None, :] >= (rest_top - points.inferior_depth_mm - points.band_mm)[None, :, None]
        )
    medial = _masked_extreme(lateral[:, None, :], upper, "min")
    out = {"vertical_mm": top, "lateral_mm": medial}
    for name, depth in (
        ("superior_margin_mm", points.superior_depth_mm),
        ("inferior_margin_mm", points.inferior_depth_mm),
    ):
        with np.errstate(invalid="ignore"):
            band = slab & (np.abs(z[:, None, :] - (rest_top - depth)[None, :, None]) <= points.band_mm)
        out[name] = _masked_extreme(lateral[:, None, :], band, "min")
    return out


def section_tops(vertices_vf_mm: np.ndarray, points: PointsOfInterest) -> np.ndarray:
    """``vertical_mm`` of :func:`fold_measurements` alone (F, P): the fold's top in each A–P slab.

    Parameters
    ----------
    vertices_vf_mm : ndarray of shape (F, V, 3)
        The fold's surface per frame, vocal-fold frame (mm); NaN frames stay NaN.
    points : PointsOfInterest
        The A–P positions ``ap_y_mm`` (P of them) and the slab half-width ``slab_mm``.

    Returns
    -------
    ndarray of shape (F, P)
        Largest ``z`` (mm, vocal-fold frame) of the vertices within ``±slab_mm`` of each position; NaN where
        the slab holds none.
    """
    v = np.asarray(vertices_vf_mm, dtype=float)
    ap = np.asarray(points.ap_y_mm, dtype=float)
    with np.errstate(invalid="ignore"):
        slab = np.abs(v[..., 1][:, None, :] - ap[None, :, None]) <= points.slab_mm
    return _masked_extreme(v[..., 2][:, None, :], slab, "max")


def _area_points(
    area_range_mm: tuple[float, float], samples: int, slab_mm: float, inferior_depth_mm: float
) -> PointsOfInterest:
    ys = np.linspace(area_range_mm[0], area_range_mm[1], samples)
    return PointsOfInterest(
        ap_y_mm=tuple(ys), area_range_mm=area_range_mm, slab_mm=slab_mm, inferior_depth_mm=inferior_depth_mm
    )


def _area_from_edges(left: np.ndarray, right: np.ndarray, ys: np.ndarray) -> np.ndarray:
    gap = np.clip(left + right, 0.0, None)
    # A–P positions where neither fold has vertices are left out of the integral; a NaN frame stays NaN.
    frame_nan = ~np.any(np.isfinite(gap), axis=1)
    gap = np.nan_to_num(gap, nan=0.0)
    area = np.sum(0.5 * (gap[:, 1:] + gap[:, :-1]) * np.diff(ys), axis=1)
    area[frame_nan] = np.nan
    return area


def glottal_area_mm2(
    left_vf_mm: np.ndarray,
    right_vf_mm: np.ndarray,
    area_range_mm: tuple[float, float],
    *,
    samples: int = 48,
    slab_mm: float = 0.2,
    inferior_depth_mm: float = 3.0,
) -> np.ndarray:
    """Glottal area (mm², on the glottal plane) between the folds' medial edges over an A–P range, shape (F,).

    The gap at ``samples`` A–P positions is ``max(0, ℓ_left + ℓ_right)`` with ``ℓ`` the medial-most lateral
    distance of each fold in a slab of ``±slab_mm``; the area is its trapezoidal integral.

    Parameters
    ----------
    left_vf_mm, right_vf_mm : ndarray of shape (F, V, 3)
        Surfaces of the left (side +1, ``x > 0``) and right fold per frame, vocal-fold frame (mm); NaN where
        missing.
    area_range_mm : (y0, y1)
        A–P range (``y``, mm) of the integral.
    samples : int
        A–P positions across the range (both ends included) at which the gap is measured.
    slab_mm : float
        Half-width (mm) of the A–P slab of vertices at each position.
    inferior_depth_mm : float
        The medial edge is taken only from vertices above this depth below the fold's rest top (the median
        top over these frames), less 0.25 mm: the medial surface, not the inferior surface under it.

    Returns
    -------
    ndarray of shape (F,)
        Glottal area per frame (mm²); positions where neither fold has vertices are left out, and a frame
        with no gap measured anywhere is NaN.
    """
    poi = _area_points(area_range_mm, samples, slab_mm, inferior_depth_mm)
    left = fold_measurements(left_vf_mm, +1, poi)["lateral_mm"]
    right = fold_measurements(right_vf_mm, -1, poi)["lateral_mm"]
    return _area_from_edges(left, right, np.asarray(poi.ap_y_mm))


def fundamental(signal: np.ndarray, fps: float, *, f0_hz: float | None = None) -> tuple[float, float, float]:
    """Frequency (Hz), amplitude and phase (rad) of a signal's fundamental, NaN samples ignored.

    ``f0_hz`` given: only the least-squares sinusoid at that frequency; otherwise the strongest periodogram
    peak above two cycles per record first. Phase convention: ``signal ≈ A·cos(2π·f0·t + phase)``.

    Parameters
    ----------
    signal : ndarray of shape (F,)
        One sample per frame (any unit; NaN samples are ignored). Fewer than 8 finite samples give NaN.
    fps : float
        Frame rate (Hz); sample ``i`` is at ``t = i / fps`` s.
    f0_hz : float, optional
        The frequency to fit (Hz); by default searched between two cycles per record and ``fps / 2``.

    Returns
    -------
    f0_hz : float
        The fundamental's frequency (Hz).
    amplitude : float
        ``A``, in the signal's unit.
    phase : float
        The phase at ``t = 0`` (rad, in [−π, π]).
    """
    x = np.asarray(signal, dtype=float)
    t = np.arange(len(x)) / fps
    ok = np.isfinite(x)
    if ok.sum() < 8:
        return float("nan"), float("nan"), float("nan")
    t, x = t[ok], x[ok]
    if f0_hz is None:
        duration = t[-1] - t[0]
        if duration <= 0:
            return float("nan"), float("nan"), float("nan")
        coarse = np.linspace(2.0 / duration, fps / 2, 2000)
        f0_hz = float(coarse[np.argmax(_sinusoid_energy(x, t, coarse))])
        step = coarse[1] - coarse[0]
        for _ in range(3):  # zoom in on the least-squares sinusoid's best frequency
            fine = np.linspace(f0_hz - 2 * step, f0_hz + 2 * step, 41)
            f0_hz = float(fine[np.argmax(_sinusoid_energy(x, t, fine))])
            step = fine[1] - fine[0]
    design = np.stack([np.ones_like(t), np.cos(2 * np.pi * f0_hz * t), np.sin(2 * np.pi * f0_hz * t)], axis=1)
    (_, a, b), *_ = np.linalg.lstsq(design, x, rcond=None)
    return f0_hz, float(np.hypot(a, b)), float(np.arctan2(-b, a))


#: Frequencies × samples of :func:`_sinusoid_energy`'s design matrices held at once (about 60 MB with the
#: temporaries): a long record is scanned a block of frequencies at a time, so memory does not grow with
#: its length (the 2000-frequency scan of a 16,000-frame record would otherwise hold ~1.8 GB).
_ENERGY_BLOCK_ELEMENTS = 2**20


def _sinusoid_energy(x: np.ndarray, t: np.ndarray, frequencies_hz: np.ndarray) -> np.ndarray:
    """Explained energy of the least-squares fit ``c + a·cos + b·sin`` at each frequency (exact for short
    records).

    Each frequency's energy depends on that frequency alone, so the frequencies are taken in blocks of at most
    :data:`_ENERGY_BLOCK_ELEMENTS` ``// len(t)`` (the same arithmetic per frequency as all at once)."""
    frequencies_hz = np.asarray(frequencies_hz, dtype=float)
    step = max(1, _ENERGY_BLOCK_ELEMENTS // max(1, len(t)))
    out = np.empty(len(frequencies_hz))
    for k in range(0, len(frequencies_hz), step):
        phase = 2 * np.pi * frequencies_hz[k : k + step, None] * t[None, :]
        design = np.stack([np.ones_like(phase), np.cos(phase), np.sin(phase)], axis=-1)  # (K, T, 3)
        del phase
        normal = np.einsum("kti,ktj->kij", design, design) + 1e-12 * np.eye(3)
        rhs = np.einsum("kti,t->ki", design, x)
        del design
        coefficients = np.linalg.solve(normal, rhs[..., None])[..., 0]
        out[k : k + step] = np.einsum("ki,ki->k", coefficients, rhs)
    return out


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True, eq=False)
class Measurements:
    """Measurement series (one value per video frame) and their summary.

    Attributes
    ----------
    series : dict of str to ndarray of shape (F,)
        ``<fold>_<poi>_<quantity>`` (e.g. ``left_ap50_vertical_displacement_mm``) and ``glottal_area_mm2``;
        NaN where a fold is not fitted.
    summary : dict of str to float
        Amplitudes (mm), peak velocities (mm/s), ``f0_hz``, phases and phase differences (rad).
    """

    series: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict[str, float] = field(default_factory=dict)


def measure(folds_vf_mm: dict[str, np.ndarray], points: PointsOfInterest, fps: float) -> Measurements:
    """All measurements of a sequence.

    Parameters
    ----------
    folds_vf_mm : dict of str to ndarray of shape (F, V, 3)
        ``"left"`` (side +1) and ``"right"`` (side −1) surfaces, vocal-fold frame (mm), NaN where missing.
    points : PointsOfInterest
        Where to measure.
    fps : float
        Frame rate (Hz).

    Returns
    -------
    Measurements
    """
    n_frames = len(folds_vf_mm["left"])
    return measure_blocks(
        lambda a, b: {fold: v[a:b] for fold, v in folds_vf_mm.items()},
        n_frames,
        points,
        fps,
        chunk_frames=max(n_frames, 1),
    )


def measure_blocks(
    folds_vf_mm: Callable[[int, int], dict[str, np.ndarray]],
    n_frames: int,
    points: PointsOfInterest,
    fps: float,
    *,
    chunk_frames: int = 32,
) -> Measurements:
    """:func:`measure` with the surfaces given a block of frames at a time: ``folds_vf_mm(a, b)`` → the
    ``"left"`` / ``"right"`` vertices (b − a, V, 3) of frames ``a … b − 1`` (evaluated from the control nets).

    Two passes: the folds' tops at every section (whose medians over the sequence are the rest tops the
    margins are measured from), then the margins and the glottal area; each block's memory is
    ``chunk_frames × sections × V``, never the whole sequence's vertices. Same results as :func:`measure`.

    Parameters
    ----------
    folds_vf_mm : callable ``(a, b) -> dict``
        Gives the ``"left"`` and ``"right"`` vertices of frames ``a … b − 1`` (vocal-fold frame, mm, shape
        (b − a, V, 3); NaN where missing); called twice per block.
    n_frames : int
        Frames F of the sequence.
    points : PointsOfInterest
        Where to measure.
    fps : float
        Frame rate (Hz).
    chunk_frames : int
        Frames per block.

    Returns
    -------
    Measurements
        As :func:`measure`: series of F values each and their summary.
    """
    sides = {"left": +1, "right": -1}
    area_poi = _area_points(points.area_range_mm, 48, 0.2, points.inferior_depth_mm)
    blocks = [(a, min(a + chunk_frames, n_frames)) for a in range(0, n_frames, chunk_frames)]
    tops: dict[str, list] = {fold: [] for fold in sides}
    area_tops: dict[str, list] = {fold: [] for fold in sides}
    for a, b in blocks:
        part = folds_vf_mm(a, b)
        for fold in sides:
            tops[fold].append(section_tops(part[fold], points))
            area_tops[fold].append(section_tops(part[fold], area_poi))
    rest = {
        fold: _nanmedian_columns(np.concatenate(tops[fold]) if blocks else np.zeros((0, len(points.ap_y_mm))))
        for fold in sides
    }
    area_rest = {
        fold: _nanmedian_columns(
            np.concatenate(area_tops[fold]) if blocks else np.zeros((0, len(area_poi.ap_y_mm)))
        )
        for fold in sides
    }
    values: dict[str, dict[str, list]] = {fold: {} for fold in sides}
    edges: dict[str, list] = {fold: [] for fold in sides}
    for a, b in blocks:
        part = folds_vf_mm(a, b)
        for fold, side in sides.items():
            for quantity, value in fold_measurements(
                part[fold], side, points, rest_top_mm=rest[fold]
            ).items():
                values[fold].setdefault(quantity, []).append(value)
            edges[fold].append(
                fold_measurements(part[fold], side, area_poi, rest_top_mm=area_rest[fold])["lateral_mm"]
            )
    joined = {fold: {q: np.concatenate(v) for q, v in values[fold].items()} for fold in sides}
    if not blocks:
        empty = np.zeros((0, len(points.ap_y_mm)))
        joined = {
            fold: {
                q: empty for q in ("vertical_mm", "lateral_mm", "superior_margin_mm", "inferior_margin_mm")
            }
            for fold in sides
        }
        edges = {fold: [np.zeros((0, len(area_poi.ap_y_mm)))] for fold in sides}
    area = _area_from_edges(
        np.concatenate(edges["left"]), np.concatenate(edges["right"]), np.asarray(area_poi.ap_y_mm)
    )
    return _summarise(joined, area, points, fps)


def _summarise(
    per_fold: dict[str, dict[str, np.ndarray]], area: np.ndarray, points: PointsOfInterest, fps: float
) -> Measurements:
    series: dict[str, np.ndarray] = {}
    summary: dict[str, float] = {}
    series["glottal_area_mm2"] = area
    f0, _, _ = fundamental(area, fps)
    summary["f0_hz"] = f0
    mid = points.names[len(points.names) // 2]
    phases: dict[str, float] = {}
    for fold, values in per_fold.items():
        for k, poi in enumerate(points.names):
            for quantity, absolute in values.items():
                column = absolute[:, k]
                base = quantity.removesuffix("_mm")
                displacement = column - np.nanmedian(column) if np.isfinite(column).any() else column
                series[f"{fold}_{poi}_{base}_mm"] = column
                series[f"{fold}_{poi}_{base}_displacement_mm"] = displacement
                finite = displacement[np.isfinite(displacement)]
                amplitude = 0.5 * float(finite.max() - finite.min()) if finite.size else float("nan")
                summary[f"{fold}_{poi}_{base}_amplitude_mm"] = amplitude
                _, _, phase = fundamental(column, fps, f0_hz=f0) if np.isfinite(f0) else (0, 0, float("nan"))
                phases[f"{fold}_{poi}_{base}"] = phase
                summary[f"{fold}_{poi}_{base}_phase_rad"] = phase
            velocity = (
                np.gradient(values["vertical_mm"][:, k]) * fps
                if len(values["vertical_mm"]) > 1
                else np.full(len(values["vertical_mm"]), np.nan)
            )
            series[f"{fold}_{poi}_vertical_velocity_mm_per_s"] = velocity
            summary[f"{fold}_{poi}_peak_vertical_velocity_mm_per_s"] = (
                float(np.nanmax(np.abs(velocity))) if np.isfinite(velocity).any() else float("nan")
            )
        summary[f"{fold}_superior_minus_inferior_phase_rad"] = _wrap(
            phases[f"{fold}_{mid}_superior_margin"] - phases[f"{fold}_{mid}_inferior_margin"]
        )
    summary["left_minus_right_lateral_phase_rad"] = _wrap(
        phases[f"left_{mid}_lateral"] - phases[f"right_{mid}_lateral"]
    )
    summary["left_minus_right_vertical_phase_rad"] = _wrap(
        phases[f"left_{mid}_vertical"] - phases[f"right_{mid}_vertical"]
    )
    return Measurements(series=series, summary=summary)


def default_points_of_interest(reconstruction: SurfaceReconstruction) -> PointsOfInterest:
    """Points of interest at 25 / 50 / 75 % of the A–P range both folds cover, with the template's margins.

    Parameters
    ----------
    reconstruction : SurfaceReconstruction
        The fitted folds; their BM5 templates give the A–P ranges and the M5 profile.

    Returns
    -------
    PointsOfInterest
        ``ap_y_mm`` at 25, 50 and 75 % of the folds' common A–P range (vocal-fold frame, mm; of their union
        when they do not overlap), the glottal area over that range, and the superior / inferior margin
        depths (mm below the rest top) at the M5 profile's exit and entrance tangent points.
    """
    ranges = [fit.model.ap_range_mm for fit in reconstruction.folds.values()]
    y0 = max(r[0] for r in ranges)
    y1 = min(r[1] for r in ranges)
    if y1 <= y0:
        y0, y1 = min(r[0] for r in ranges), max(r[1] for r in ranges)
    profile = next(iter(reconstruction.folds.values())).model.profile
    marks = profile.landmarks()
    return PointsOfInterest(
        ap_y_mm=tuple(float(y) for y in y0 + (y1 - y0) * np.array([0.25, 0.5, 0.75])),
        area_range_mm=(float(y0), float(y1)),
        superior_depth_mm=float(-marks.exit_tangent.xz_mm[1]),
        inferior_depth_mm=float(-marks.entrance_tangent.xz_mm[1]),
    )
