"""Sub-pixel laser-dot detection without learned weights.

(The dots of a calibration board's view have their own detector, :mod:`vocalgrid.toolkit.calibration.dots`:
a flat print's squares and albedo, not tissue, are what must be taken off there.)

A laser dot is a small bright blob whose size is tied to the grid: neighbouring dots are ``spacing_px``
apart, so every scale below is a fraction of the spacing. This module is always given it: from the rig (e.g.
``rig.footprint(z).spacing_x_px``) or from the estimator :mod:`.spacing`, which itself detects dots here at
trial spacings (so this module never imports it); :func:`~vocalgrid.toolkit.detection.detect_dots`
(:mod:`.detect`) estimates a spacing it is not given, then calls :func:`detect_dots_at_spacing`. The detector

1. band-passes the frame with a difference of Gaussians (the dot's scale minus about twice it, a quarter
   of the spacing), which removes the tissue shading and keeps blobs of about one dot's size;
2. keeps the local maxima of the band-passed image within a window of about a third of the spacing;
3. keeps the maxima that stand out from the frame's noise (a robust estimate of the band-passed noise
   level) and from the population of weak maxima (Otsu's threshold on the log response), and the weak
   maxima that sit on the lattice of those (faint real dots among texture);
4. refines each centre to sub-pixel precision by an iterated intensity centroid of the background-
   subtracted, lightly smoothed frame, and measures the blob's second moments;
5. rejects blobs that are much larger or more elongated than a dot (specular highlights, bright fold
   edges) and maxima inside ``exclude_mask`` (e.g. the glottis) or outside ``roi_mask``.

Pixels follow ``docs/conventions.md``: ``uv_px = (column, row)``, (0, 0) the centre of the top-left pixel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree  # at import: a forked worker process then has it loaded

from vocalgrid.toolkit._numerics import MAD_TO_SIGMA, odd_size, otsu_threshold

from ._common import as_frame, as_mask, check_iterations, check_spacing_px, coarse_blur
from .lattice import lattice_supported

__all__ = [
    "Dots",
    "FollowedDots",
    "detect_dots_at_spacing",
    "detect_dots_to_follow",
    "follow_dots",
    "follow_dots_batch",
    "with_dots_gone_since",
    "dot_snr_map",
    "dots_in_mask",
]

#: The band-pass's scales in dot spacings: a dot's Gaussian σ (real HLE dots: 1.05–1.15 px at 8.5–9.5 px
#: spacing) and the background blur (about two dot σ). A background at half a spacing let the neighbouring
#: dots and the tissue texture into the band; at a quarter, 16 realistic renders gave recall 0.52 → 0.72 and
#: precision 0.67 → 0.78 (BENCHMARKS.md, session 6).
DOT_SIGMA_SHARE = 0.12
BACKGROUND_SHARE = 0.25
#: The sub-pixel centroid's Gaussian weight, in spacings (0.7 of the dot σ the detector was first built for,
#: 0.15 spacings): narrower weights converge more slowly and scatter more.
_CENTROID_SIGMA_SHARE = 0.105


def _centroid_sigma(spacing_px: float, dot_sigma_px: float | None) -> float:
    """The centroid weight's σ (px): :data:`_CENTROID_SIGMA_SHARE` spacings, or 0.7 of a given dot σ."""
    return _CENTROID_SIGMA_SHARE * spacing_px if dot_sigma_px is None else 0.7 * float(dot_sigma_px)


_SQUARE_3x3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Dots:
    """Laser dots detected in one frame.

    Attributes
    ----------
    uv_px : (M, 2) float64 array
        Sub-pixel dot centres ``(u, v) = (column, row)`` in distorted pixel coordinates.
    peak : (M,) float64 array
        Smoothed intensity at the dot's maximum (the frame's units, e.g. 0–255 grey levels).
    score : (M,) float64 array
        Detection strength: band-passed response divided by the frame's band-passed noise level (a
        signal-to-noise ratio; larger is surer).
    """

    uv_px: np.ndarray
    peak: np.ndarray
    score: np.ndarray

    def __post_init__(self) -> None:
        uv = (
            np.asarray(self.uv_px, dtype=np.float64).reshape(-1, 2)
            if np.size(self.uv_px) == 0
            else np.asarray(self.uv_px, dtype=np.float64)
        )
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"Dots.uv_px must have shape (M, 2), got {uv.shape}")
        peak = np.asarray(self.peak, dtype=np.float64).reshape(-1)
        score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        if not (len(peak) == len(score) == len(uv)):
            raise ValueError(
                f"Dots fields must have the same length, got uv_px {len(uv)}, peak {len(peak)}, score "
                f"{len(score)}"
            )
        object.__setattr__(self, "uv_px", uv)
        object.__setattr__(self, "peak", peak)
        object.__setattr__(self, "score", score)

    def __len__(self) -> int:
        return len(self.uv_px)

    def subset(self, keep: np.ndarray) -> Dots:
        """The dots selected by a boolean mask or index array."""
        return Dots(uv_px=self.uv_px[keep], peak=self.peak[keep], score=self.score[keep])

    @classmethod
    def empty(cls) -> Dots:
        return cls(uv_px=np.zeros((0, 2)), peak=np.zeros(0), score=np.zeros(0))


def _quantisation_variance(frame: np.ndarray) -> float:
    """The variance (grey levels²) that rounding to whole levels adds to every pixel of an integer frame,
    1/12; 0 for a float frame. The median absolute residual of a dim integer frame collapses onto the few
    levels it takes (the dark mucosa of a real recording varies by a level or two), so the noise levels are
    never taken below it: the detector then finds the same dots in a frame and in a darker copy of it."""
    return 1.0 / 12.0 if np.issubdtype(np.asarray(frame).dtype, np.integer) else 0.0


def _frame_noise(frame: np.ndarray, sample: np.ndarray) -> tuple[float, float]:
    """The frame's pixel noise σ (grey levels) from a sample of its pixel-to-pixel residual (robust: the
    median absolute deviation), and the quantisation variance (:func:`_quantisation_variance`) it includes."""
    quantisation = _quantisation_variance(frame)
    mad = float(np.median(np.abs(sample - np.median(sample))))
    return math.sqrt((MAD_TO_SIGMA * mad) ** 2 + quantisation), quantisation


def _local_sd(mean_abs_residual: np.ndarray, quantisation: float) -> np.ndarray:
    """The local pixel noise σ from the mean absolute residual around a place (√(π/2) turns it into a standard
    deviation), never below the quantisation."""
    return np.sqrt((mean_abs_residual * math.sqrt(math.pi / 2.0)) ** 2 + quantisation)


#: The defaults of :func:`~vocalgrid.toolkit.detection.detect_dots`' options that :func:`_detect` takes.
_DETECT_DEFAULTS: dict[str, Any] = {
    "dot_sigma_px": None,
    "min_snr": 4.0,
    "adaptive_threshold": True,
    "max_ring_ratio": 0.5,
    "max_elongation": 2.0,
    "centroid_iterations": 3,
    "max_brightness_ratio": 6.0,
    "lattice_support": True,
}

#: What :func:`_detect` returns for a frame without dots.
_NOTHING: tuple[Dots, np.ndarray, float] = (Dots.empty(), np.zeros(0), 0.0)


def _clip_index(index: np.ndarray, size: int) -> np.ndarray:
    """Integer indices limited to ``0 … size − 1`` (as ``np.clip``, without its Python-level overhead)."""
    return np.minimum(np.maximum(index, 0), size - 1)


def detect_dots_at_spacing(frame: np.ndarray, *, spacing_px: float, roi_mask: np.ndarray | None = None,
                           exclude_mask: np.ndarray | None = None, **options: Any) -> Dots:
    """The detector at a given dot spacing (px): :func:`vocalgrid.toolkit.detection.detect_dots` with
    ``spacing_px`` required, which never estimates it (the spacing estimator detects dots with this at its
    trial spacings). ``options`` are :func:`~vocalgrid.toolkit.detection.detect_dots`' (``dot_sigma_px``,
    ``min_snr``, …, the same defaults); the masks as there.

    Parameters
    ----------
    frame : (H, W) array
        Monochrome frame (any numeric type, finite), ``frame[row, col]``.
    spacing_px : float
        Distance between neighbouring dots (px), in :data:`~vocalgrid.toolkit.detection.DOT_SPACING_RANGE_PX`.
    roi_mask : (H, W) bool array, optional
        Keep only dots whose maximum lies inside this region.
    exclude_mask : (H, W) bool array, optional
        Reject dots whose maximum lies inside this region.
    **options
        ``dot_sigma_px``, ``min_snr``, ``adaptive_threshold``, ``max_ring_ratio``, ``max_elongation``,
        ``centroid_iterations``, ``max_brightness_ratio``, ``lattice_support``: see
        :func:`~vocalgrid.toolkit.detection.detect_dots`.

    Returns
    -------
    Dots
        Dot centres ``uv_px`` (M, 2; px, distorted image coordinates), ``peak`` and ``score`` (M,).

    Raises
    ------
    ValueError
        For a frame, mask, spacing or option out of range (before any work), as
        :func:`~vocalgrid.toolkit.detection.detect_dots`.
    """
    return _detect(
        frame,
        roi_mask=roi_mask,
        exclude_mask=exclude_mask,
        spacing_px=spacing_px,
        **{**_DETECT_DEFAULTS, **options},
    )[0]


def _detect(
    frame: np.ndarray,
    *,
    roi_mask: np.ndarray | None,
    exclude_mask: np.ndarray | None,
    spacing_px: float,
    dot_sigma_px: float | None,
    min_snr: float,
    adaptive_threshold: bool,
    max_ring_ratio: float,
    max_elongation: float,
    centroid_iterations: int,
    max_brightness_ratio: float,
    lattice_support: bool = True,
) -> tuple[Dots, np.ndarray, float]:
    """:func:`detect_dots_at_spacing`, also returning each dot's local noise level and the frame's strength
    floor (what :func:`follow_dots` needs to go on judging the dots in the frames after)."""
    spacing_px = check_spacing_px(spacing_px)  # before any work on the frame
    check_iterations(centroid_iterations, "centroid_iterations")
    image = as_frame(frame)
    roi = as_mask(roi_mask, image.shape, "roi_mask")
    exclude = as_mask(exclude_mask, image.shape, "exclude_mask")
    sigma = DOT_SIGMA_SHARE * spacing_px if dot_sigma_px is None else float(dot_sigma_px)
    if not (math.isfinite(sigma) and 0.3 <= sigma <= spacing_px):
        raise ValueError(f"dot_sigma_px must lie in [0.3, spacing_px], got {dot_sigma_px!r}")
    if min_snr <= 0 or not 0 < max_ring_ratio <= 1 or max_elongation < 1 or centroid_iterations < 1:
        raise ValueError(
            "need min_snr > 0, 0 < max_ring_ratio <= 1, max_elongation >= 1 and centroid_iterations >= 1, "
            f"got {min_snr!r}, {max_ring_ratio!r}, {max_elongation!r}, {centroid_iterations!r}"
        )
    height, width = image.shape
    smooth = cv2.GaussianBlur(image, (0, 0), sigma)
    background = cv2.GaussianBlur(image, (0, 0), BACKGROUND_SHARE * spacing_px)
    response = smooth - background
    # noise of the band-passed image: from the pixel-to-pixel residual, scaled by the filter's noise gain
    residual = image - cv2.GaussianBlur(image, (0, 0), 0.7)
    sample = residual[roi] if roi is not None and roi.any() else residual
    sample = sample.ravel()[:: max(1, sample.size // 20000)]  # a subsample suffices for a robust scale
    noise_pixel, quantisation = _frame_noise(frame, sample)
    gain = 1.0 / (2.0 * math.sqrt(math.pi) * sigma)  # std of Gaussian-smoothed unit white noise
    noise = max(noise_pixel * gain, 1e-6 * max(float(np.abs(image).max()), 1.0))
    # the noise varies over a real frame (bright wet mucosa vs dark periphery): a local robust scale from
    # the mean absolute residual over a few spacings (√(π/2) turns it into a standard deviation), never
    # below half the frame's
    span = odd_size(4.0 * spacing_px)
    local_pixel = cv2.blur(np.abs(residual), (span, span))

    window = odd_size(0.66 * spacing_px)  # radius ≈ a third of the spacing
    dilated = cv2.dilate(response, np.ones((window, window), np.uint8))
    # local maxima above the least possible threshold (half the frame's noise) first; the local noise is
    # then needed at those few pixels only (the same float32 arithmetic as over the whole frame)
    # (OpenCV's compare / and / findNonZero: the same exact float32 comparisons as numpy's, in scan order,
    # without holding the GIL)
    threshold = float(np.float32(min_snr * 0.5 * noise) * np.float32(1 - 1e-6))
    candidates = cv2.compare(response, dilated, cv2.CMP_GE)
    cv2.bitwise_and(candidates, cv2.compare(response, threshold, cv2.CMP_GT), dst=candidates)
    if roi is not None:
        cv2.bitwise_and(candidates, roi.view(np.uint8), dst=candidates)
    if exclude is not None:
        cv2.bitwise_and(candidates, cv2.compare(exclude.view(np.uint8), 0, cv2.CMP_EQ), dst=candidates)
    found = cv2.findNonZero(candidates)
    if found is None:
        return _NOTHING
    cols, rows = found[:, 0, 0].astype(np.intp), found[:, 0, 1].astype(np.intp)
    local_noise = np.maximum(_local_sd(local_pixel[rows, cols], quantisation) * gain, 0.5 * noise)
    strength = response[rows, cols]
    strong_enough = strength > min_snr * local_noise
    rows, cols, strength, local_noise = (
        rows[strong_enough],
        cols[strong_enough],
        strength[strong_enough],
        local_noise[strong_enough],
    )
    if rows.size == 0:
        return _NOTHING
    # plateaus (saturated dots) give several equal maxima: keep one per plateau, the first in scan order
    keep = _suppress_close(rows, cols, strength, radius=0.5 * window)
    rows, cols, strength, local_noise = rows[keep], cols[keep], strength[keep], local_noise[keep]
    floor = 0.0  # the least strength a dot of this frame needs (Otsu's split, when it applies)
    weak = np.zeros(rows.size, bool)  # below Otsu's split: kept only where the strong dots' lattice has them
    if adaptive_threshold and rows.size >= 8:
        threshold = otsu_threshold(np.log(strength))
        if threshold is not None:
            strong = np.log(strength) >= threshold
            # only trust Otsu when it separates two clearly different populations
            if strong.any() and (~strong).any():
                ratio = np.median(strength[strong]) / np.median(strength[~strong])
                if ratio > 2.0:
                    floor = float(math.exp(threshold))
                    weak = ~strong
                    if not lattice_support:
                        rows, cols, strength, local_noise = (
                            rows[strong],
                            cols[strong],
                            strength[strong],
                            local_noise[strong],
                        )
                        weak = weak[strong]

    # iterated centroid on the background-subtracted, lightly smoothed frame
    radius = max(1, int(round(0.3 * spacing_px)))
    light = cv2.GaussianBlur(image, (0, 0), max(0.5, 0.5 * sigma)) - background
    du, dv = np.meshgrid(np.arange(-radius, radius + 1), np.arange(-radius, radius + 1))
    disc = (du**2 + dv**2) <= (radius + 0.5) ** 2
    du, dv = du[disc].astype(float), dv[disc].astype(float)
    centre_u, centre_v = cols.astype(float), rows.astype(float)
    padded = cv2.copyMakeBorder(light, radius + 1, radius + 1, radius + 1, radius + 1, cv2.BORDER_REPLICATE)
    du_int, dv_int = du.astype(int), dv.astype(int)
    total = np.zeros(rows.size, np.float32)
    # a centroid's next step depends only on its rounded centre: a dot whose rounded centre did not change
    # has converged (its later iterations repeat the last one exactly), so only the others are iterated
    active = np.arange(rows.size)
    iu, iv = cols, rows
    for _ in range(centroid_iterations):
        pu = iu[:, None] + du_int + radius + 1
        pv = iv[:, None] + dv_int + radius + 1
        weights = padded[pv, pu]
        weights = np.maximum(weights - np.maximum(weights.min(axis=1, keepdims=True), 0.0), 0.0)
        part = weights.sum(axis=1)
        total[active] = part
        ok = part > 0
        offset_u = np.where(ok, (weights * du).sum(axis=1) / np.where(ok, part, 1.0), 0.0)
        offset_v = np.where(ok, (weights * dv).sum(axis=1) / np.where(ok, part, 1.0), 0.0)
        new_u, new_v = iu + offset_u, iv + offset_v
        # a centroid may not wander off its maximum by more than the window
        moved = np.hypot(new_u - cols[active], new_v - rows[active]) <= radius
        centre_u[active] = np.where(moved, new_u, centre_u[active])
        centre_v[active] = np.where(moved, new_v, centre_v[active])
        next_u = _clip_index(np.round(centre_u[active]).astype(int), width)
        next_v = _clip_index(np.round(centre_v[active]).astype(int), height)
        changed = (next_u != iu) | (next_v != iv)
        if not changed.any():
            break
        active, iu, iv = active[changed], next_u[changed], next_v[changed]
    centre_u, centre_v = _gaussian_centroid(
        image,
        background,
        centre_u,
        centre_v,
        cols,
        rows,
        sigma_px=_centroid_sigma(spacing_px, dot_sigma_px),
        radius=radius,
    )
    # elongation from the Hessian of the smoothed frame at the maximum: a dot curves down in every
    # direction, a bright line (a highlight along a fold edge) hardly along itself
    step = max(1, int(round(sigma)))
    r0, c0 = rows, cols
    rm, rp = _clip_index(r0 - step, height), _clip_index(r0 + step, height)
    cm, cp = _clip_index(c0 - step, width), _clip_index(c0 + step, width)
    centre = smooth[r0, c0]
    d_uu = smooth[r0, cp] + smooth[r0, cm] - 2 * centre
    d_vv = smooth[rp, c0] + smooth[rm, c0] - 2 * centre
    d_uv = 0.25 * (smooth[rp, cp] + smooth[rm, cm] - smooth[rp, cm] - smooth[rm, cp])
    half_trace = 0.5 * (d_uu + d_vv)
    spread = np.sqrt(0.25 * (d_uu - d_vv) ** 2 + d_uv**2)
    strongest_curvature = half_trace - spread  # most negative eigenvalue
    weakest_curvature = half_trace + spread
    shape_ok = (
        (total > 0)
        & (strongest_curvature < 0)
        & (-weakest_curvature * max_elongation**2 >= -strongest_curvature)
    )
    # size: a laser dot has faded to the background a little under half a spacing from its centre; a
    # specular highlight (or a glare patch) is still bright there
    ring_radius = 0.4 * spacing_px
    angles = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring_u = _clip_index(np.round(centre_u[:, None] + ring_radius * np.cos(angles)).astype(int), width)
    ring_v = _clip_index(np.round(centre_v[:, None] + ring_radius * np.sin(angles)).astype(int), height)
    centre_value = light[rows, cols]
    ring_value = light[ring_v, ring_u].mean(axis=1)
    shape_ok &= ring_value <= max_ring_ratio * np.maximum(centre_value, 1e-12)
    # specular highlights: saturated blobs where the dots themselves are not, and maxima far brighter
    # than the dot population (wet mucosa reflects the light source, not the laser)
    raw_peak = cv2.dilate(image, _SQUARE_3x3)[rows, cols]  # the 3 × 3 maximum (in-image neighbours)
    saturation = _saturation_level(np.asarray(frame).dtype)
    population = shape_ok & ~weak  # the dot population's statistics come from the dots above Otsu's split
    if saturation is not None and population.sum() >= 8:
        if np.median(raw_peak[population]) < 0.6 * saturation:
            shape_ok &= raw_peak < saturation - 1.5
    population &= shape_ok
    if population.sum() >= 20:
        # the typical *dot*: the upper half of the maxima (faint texture maxima would pull a plain median
        # down and turn bright real dots into "highlights")
        typical = float(np.percentile(strength[population], 75))
        shape_ok &= strength <= max_brightness_ratio * typical
    if weak.any():
        # faint real dots fall below Otsu's split with the texture: a weak maximum is a dot where it sits on
        # the lattice of the strong ones, and is followed in the frames after like them
        supported = lattice_supported(
            np.stack([centre_u, centre_v], axis=-1), shape_ok & ~weak, shape_ok & weak, spacing_px
        )
        if supported.any():
            floor = min(floor, _FOLLOW_FLOOR_MARGIN * float(strength[supported].min()))
        shape_ok &= ~weak | supported
    uv = np.stack([centre_u, centre_v], axis=-1)[shape_ok]
    peak = smooth[rows, cols][shape_ok].astype(np.float64)
    score = (strength / local_noise)[shape_ok].astype(np.float64)
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= height - 0.5)
    return (
        Dots(uv_px=uv[inside], peak=peak[inside], score=score[inside]),
        local_noise[shape_ok][inside].astype(np.float64),
        floor,
    )


#: A weak dot accepted by the lattice is followed while its response stays above this share of the weakest
#: such.
_FOLLOW_FLOOR_MARGIN = 0.8

def _gaussian_centroid(
    image: np.ndarray,
    background: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    cols: np.ndarray,
    rows: np.ndarray,
    *,
    sigma_px: float,
    radius: int,
    iterations: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Final sub-pixel centre: the centroid weighted by a Gaussian of ``sigma_px`` around the current centre.

    On the unsmoothed, background-subtracted frame, above the window's median (the local background left
    by the broad background filter). The Gaussian weight keeps texture and the neighbouring dots' tails
    out of the estimate, which halves the scatter of faint real dots against the plain disc centroid; a
    centre may not move more than ``radius`` from its maximum.
    """
    height, width = image.shape
    offsets = np.arange(-radius, radius + 1)
    size = offsets.size
    du, dv = (a.ravel() for a in np.meshgrid(offsets, offsets))
    middle = du.size // 2  # an odd window: the median is one order statistic
    flat_image, flat_background = image.ravel(), background.ravel()
    two_sigma_sq = 2.0 * sigma_px**2
    count = u.size
    iu = np.zeros(count, int)
    iv = np.zeros(count, int)
    values = np.zeros((count, size, size))  # window above its median, rows × columns (float64)
    stale = np.ones(count, bool)
    for _ in range(iterations):
        next_u = _clip_index(np.round(u).astype(int), width)
        next_v = _clip_index(np.round(v).astype(int), height)
        # the window above its median depends only on the rounded centre: gathered again (with edge
        # replication, at the dots only) for the dots whose rounded centre moved
        stale |= (next_u != iu) | (next_v != iv)
        iu, iv = next_u, next_v
        if stale.any():
            redo = np.flatnonzero(stale)
            where = _clip_index(iv[redo, None] + dv, height) * width + _clip_index(iu[redo, None] + du, width)
            window = flat_image[where] - flat_background[where]
            median = np.partition(window, middle, axis=1)[:, middle : middle + 1]
            values[redo] = np.maximum(window - median, 0.0).reshape(-1, size, size)
            stale[:] = False
        # the Gaussian weight is separable: exp(−Δu²/2σ²) · exp(−Δv²/2σ²) per column and row of the window,
        # so the weighted sums are two small matrix products per dot (equal to the full 2-D weighting to
        # rounding, ~1e-15 px)
        column_u = (iu[:, None] + offsets).astype(float)  # pixel columns of the window
        row_v = (iv[:, None] + offsets).astype(float)
        weight_u = np.exp(-((column_u - u[:, None]) ** 2) / two_sigma_sq)
        weight_v = np.exp(-((row_v - v[:, None]) ** 2) / two_sigma_sq)
        along_u = np.matmul(weight_v[:, None, :], values)[:, 0, :] * weight_u  # (n, columns)
        along_v = np.matmul(values, weight_u[:, :, None])[:, :, 0] * weight_v  # (n, rows)
        total = along_u.sum(axis=1)
        ok = total > 0
        new_u = np.where(ok, (along_u * column_u).sum(axis=1) / np.where(ok, total, 1.0), u)
        new_v = np.where(ok, (along_v * row_v).sum(axis=1) / np.where(ok, total, 1.0), v)
        moved = ok & (np.hypot(new_u - cols, new_v - rows) <= radius)
        u, v = np.where(moved, new_u, u), np.where(moved, new_v, v)
    return u, v


@dataclass(frozen=True)
class FollowedDots:
    """The dots of a video frame, with what :func:`follow_dots` needs to find them again in the next frame.

    Every dot of the last key frame stays an entry: ``uv_px`` (N, 2) where it was last seen, ``noise`` (N,)
    the local noise level where it was found, ``seen`` (N,) whether it is visible in this frame, ``peak`` and
    ``score`` (N,) as in :class:`Dots` (from the frame it was last seen in); ``floor``: the least band-passed
    response a dot of this video needs (the key frame's split between dots and texture, 0 when none). A dot
    that vanished (into the opening glottis, behind a fold) is looked for again where it was last seen.
    """

    uv_px: np.ndarray
    noise: np.ndarray
    seen: np.ndarray
    peak: np.ndarray
    score: np.ndarray
    floor: float

    @property
    def dots(self) -> Dots:
        """The dots seen in this frame."""
        return Dots(uv_px=self.uv_px[self.seen], peak=self.peak[self.seen], score=self.score[self.seen])


#: Over-relaxation of the follower's centroid steps: a Gaussian-weighted centroid of a Gaussian dot moves a
#: fraction σ_w² / (σ_w² + σ_dot²) ≈ 1/3 of the way to the centre per step; doubling each step converges in
#: two (to the fixed point of plain steps).
_FOLLOW_RELAX = 2.0


def _window_centroid(
    window: np.ndarray,
    cols: np.ndarray,
    rows: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    offsets: np.ndarray,
    *,
    sigma_px: float,
    radius: int,
    iterations: int,
    relax: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian-weighted centroid of :func:`_gaussian_centroid` in fixed windows (n, k, k) centred on
    pixels ``(cols, rows)``, started at ``(u, v)``; a centre may not move more than ``radius`` from its
    window's centre."""
    two_sigma_sq = 2.0 * sigma_px**2
    column_u = cols[:, None] + offsets  # (n, k) pixel columns / rows of each window
    row_v = rows[:, None] + offsets
    for _ in range(iterations):
        weight_u = np.exp(-((column_u - u[:, None]) ** 2) / two_sigma_sq)
        weight_v = np.exp(-((row_v - v[:, None]) ** 2) / two_sigma_sq)
        along_u = np.einsum("nj,njk->nk", weight_v, window) * weight_u
        along_v = np.einsum("njk,nk->nj", window, weight_u) * weight_v
        total = along_u.sum(axis=1)
        ok = total > 0
        safe = np.where(ok, total, 1.0)
        new_u = u + relax * (np.einsum("nk,nk->n", along_u, column_u) / safe - u)
        new_v = v + relax * (np.einsum("nj,nj->n", along_v, row_v) / safe - v)
        moved = ok & ((new_u - cols) ** 2 + (new_v - rows) ** 2 <= radius**2)
        u, v = np.where(moved, new_u, u), np.where(moved, new_v, v)
    return u, v


def detect_dots_to_follow(
    frame: np.ndarray, *, spacing_px: float, earlier: FollowedDots | None = None, **options: Any
) -> FollowedDots:
    """A full :func:`~vocalgrid.toolkit.detection.detect_dots` of a key frame, in the form :func:`follow_dots`
    continues from.

    ``earlier``: the key frame before (its :func:`detect_dots_to_follow`); its dots that this frame does not
    show (more than half a spacing from every dot found here: gone into the open glottis, say) are kept as
    unseen entries, looked for where they were, so a dot that comes back between two key frames is found.
    ``options`` are :func:`~vocalgrid.toolkit.detection.detect_dots`' (not the masks).

    Parameters
    ----------
    frame : (H, W) array
        The key frame (monochrome, any numeric type).
    spacing_px : float
        Distance between neighbouring dots (px).
    earlier : FollowedDots, optional
        The previous key frame's result, whose vanished dots are carried on (see above).
    **options
        Detector options of :func:`~vocalgrid.toolkit.detection.detect_dots` (``dot_sigma_px``,
        ``min_snr``, …).

    Returns
    -------
    FollowedDots
        The dots found (``seen`` True; centres ``uv_px`` in px), with their local noise levels and the frame's
        strength floor, followed by the unseen entries carried on from ``earlier``.
    """
    dots, noise, floor = _detect(
        frame, roi_mask=None, exclude_mask=None, spacing_px=spacing_px, **{**_DETECT_DEFAULTS, **options}
    )
    key = FollowedDots(
        uv_px=dots.uv_px,
        noise=noise,
        seen=np.ones(len(dots), bool),
        peak=dots.peak,
        score=dots.score,
        floor=floor,
    )
    return key if earlier is None else with_dots_gone_since(key, earlier, spacing_px=spacing_px)


def with_dots_gone_since(key: FollowedDots, earlier: FollowedDots, *, spacing_px: float) -> FollowedDots:
    """``key`` (a key frame's :func:`detect_dots_to_follow`) with the dots seen in ``earlier`` (the key frame
    before) that ``key`` does not show — more than half a spacing from each of its dots — added as unseen
    entries, for :func:`follow_dots` to look for where they were.

    Parameters
    ----------
    key : FollowedDots
        The key frame's dots.
    earlier : FollowedDots
        The previous key frame's dots; only its seen ones are considered.
    spacing_px : float
        Distance between neighbouring dots (px); a dot of ``earlier`` within half of it of a dot of ``key``
        counts as shown.

    Returns
    -------
    FollowedDots
        ``key``'s entries first, then those added (unseen, with the position, noise, peak and score they
        had in ``earlier``); ``key``'s floor. ``key`` itself when nothing is added.
    """
    old = earlier.uv_px[earlier.seen]
    if not len(old):
        return key
    if len(key.uv_px):
        distance, _ = cKDTree(key.uv_px).query(old, distance_upper_bound=0.5 * float(spacing_px))
        gone = ~np.isfinite(distance)
    else:
        gone = np.ones(len(old), bool)
    if not gone.any():
        return key
    pick = np.flatnonzero(earlier.seen)[gone]
    return FollowedDots(
        uv_px=np.concatenate([key.uv_px, earlier.uv_px[pick]]),
        noise=np.concatenate([key.noise, earlier.noise[pick]]),
        seen=np.concatenate([key.seen, np.zeros(pick.size, bool)]),
        peak=np.concatenate([key.peak, earlier.peak[pick]]),
        score=np.concatenate([key.score, earlier.score[pick]]),
        floor=key.floor,
    )


def follow_dots(
    frame: np.ndarray,
    previous: FollowedDots,
    *,
    spacing_px: float,
    dot_sigma_px: float | None = None,
    min_snr: float = 4.0,
    iterations: int = 2,
) -> FollowedDots:
    """The dots of ``previous`` found again in the next ``frame`` of a video, by a local search.

    At 4000 frames/s a dot moves well under a pixel from one frame to the next, so each one is re-centred
    where it was last seen: the same Gaussian-weighted centroid
    as :func:`~vocalgrid.toolkit.detection.detect_dots` (on the frame minus its smooth background, above the
    window's median), started from there and kept within a third of a spacing of it. A dot is seen while its
    band-passed response stays above ``min_snr`` times its noise level and above the video's strength floor;
    one that is not keeps its last place and is looked for there in the next frames (a dot that went into the
    opening glottis comes back where it left); of two dots that run into each other the weaker is dropped. New
    dots are not searched for: a full detection of a later key frame finds them. About a sixth of the work of
    a full detection (less in :func:`follow_dots_batch`).

    Parameters
    ----------
    frame : (H, W) array
        The next frame (monochrome, any numeric type), the size of the frames ``previous`` came from.
    previous : FollowedDots
        The dots of the frame before (:func:`detect_dots_to_follow` or an earlier :func:`follow_dots`).
    spacing_px : float
        Distance between neighbouring dots (px); sets the window (radius ≈ 0.3 spacings) and the scales.
    dot_sigma_px : float, optional
        Gaussian scale of one dot (px); default ``0.12 · spacing_px``, as in the detection.
    min_snr : float
        Least band-passed response, in units of each dot's noise level, for it to count as seen.
    iterations : int
        Steps of the (over-relaxed) centroid (1 … 100).

    Returns
    -------
    FollowedDots
        The same entries in the same order, less those dropped for running into a stronger dot: the new
        centres (px) of the dots seen, the last place of the others, and ``seen``; noise levels and floor
        carried on.

    Raises
    ------
    ValueError
        For a spacing or ``iterations`` out of range, or a frame that is not a finite monochrome 2-D array.
    """
    return follow_dots_batch(
        [frame],
        [previous],
        spacing_px=spacing_px,
        dot_sigma_px=dot_sigma_px,
        min_snr=min_snr,
        iterations=iterations,
    )[0]


def follow_dots_batch(
    frames: Sequence[np.ndarray],
    previous: Sequence[FollowedDots],
    *,
    spacing_px: float,
    dot_sigma_px: float | None = None,
    min_snr: float = 4.0,
    iterations: int = 2,
) -> list[FollowedDots]:
    """:func:`follow_dots` of several independent (frame, dots) pairs at once (e.g. the next frame of several
    runs of a video): the same results, with the per-dot arithmetic done once for all of them.

    Parameters
    ----------
    frames : sequence of (H, W) arrays
        The next frame of each pair, all of the same size.
    previous : sequence of FollowedDots
        The dots to follow into each frame, one per frame.
    spacing_px, dot_sigma_px, min_snr, iterations
        As for :func:`follow_dots`.

    Returns
    -------
    list of FollowedDots
        One per frame, as :func:`follow_dots` returns it.

    Raises
    ------
    ValueError
        When ``frames`` and ``previous`` differ in length, the frames differ in size, or as
        :func:`follow_dots`.
    """
    if len(frames) != len(previous):
        raise ValueError(f"need one FollowedDots per frame, got {len(previous)} for {len(frames)} frames")
    spacing_px = check_spacing_px(spacing_px)
    check_iterations(iterations, "iterations")
    images = [as_frame(frame) for frame in frames]
    if len({image.shape for image in images}) > 1:
        raise ValueError("the frames must have the same size")
    sigma = DOT_SIGMA_SHARE * spacing_px if dot_sigma_px is None else float(dot_sigma_px)
    counts = np.array([len(p.uv_px) for p in previous])
    if not counts.sum():
        return list(previous)
    height, width = images[0].shape
    radius = max(1, int(round(0.3 * spacing_px)))
    offsets = np.arange(-radius, radius + 1)
    last = np.concatenate([p.uv_px for p in previous])
    cols = _clip_index(np.round(last[:, 0]).astype(int), width)
    rows = _clip_index(np.round(last[:, 1]).astype(int), height)
    # one window per dot around where it was, minus the background, above its median (as the key frame's
    # centroid); the dot moves well under a pixel per frame, so the window is not moved with it
    where = (
        _clip_index(rows[:, None] + offsets, height)[:, :, None] * width
        + _clip_index(cols[:, None] + offsets, width)[:, None, :]
    )
    bounds = np.concatenate([[0], np.cumsum(counts)])
    raw = np.empty(where.shape, np.float32)
    behind = np.empty(where.shape, np.float32)
    for k, image in enumerate(images):
        if counts[k]:
            part = slice(bounds[k], bounds[k + 1])
            raw[part] = image.ravel()[where[part]]
            behind[part] = _coarse_background(image, BACKGROUND_SHARE * spacing_px).ravel()[where[part]]
    window = raw - behind
    flat_window = window.reshape(len(window), -1)
    middle = flat_window.shape[1] // 2
    # float64 once here, not inside each of the centroid's products with its float64 weights (the same sums)
    window = np.maximum(
        window - np.partition(flat_window, middle, axis=1)[:, middle, None, None], 0.0
    ).astype(np.float64)
    u, v = _window_centroid(
        window,
        cols,
        rows,
        last[:, 0],
        last[:, 1],
        offsets,
        sigma_px=_centroid_sigma(spacing_px, dot_sigma_px),
        radius=radius,
        iterations=iterations,
        relax=_FOLLOW_RELAX,
    )
    # the band-passed response at the dot: the frame smoothed at the dot scale (a separable Gaussian over the
    # window) minus the background there
    weight = np.exp(-(offsets.astype(float) ** 2) / (2.0 * sigma**2))
    weight /= weight.sum()
    smooth = (raw @ weight) @ weight
    strength = smooth - behind[:, radius, radius]
    noise = np.concatenate([p.noise for p in previous])
    floor = np.repeat([p.floor for p in previous], counts)
    inside = (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
    seen = (strength > min_snr * noise) & (strength >= floor) & inside
    uv = np.where(seen[:, None], np.stack([u, v], axis=-1), last)
    peak = np.where(seen, smooth, np.concatenate([p.peak for p in previous]))
    score = np.where(seen, strength / noise, np.concatenate([p.score for p in previous]))
    # a dot that ran into a stronger one would be the same dot twice from now on: dropped (two entries on
    # one dot converge to the same centre, so the test is needed only when two share a pixel of a frame)
    keep = np.ones(len(u), bool)
    frame_of = np.repeat(np.arange(len(images)), counts)
    pixel = _clip_index(np.round(v).astype(int), height) * width + _clip_index(np.round(u).astype(int), width)
    key = (frame_of * (height * width) + pixel)[seen]
    if np.unique(key).size < key.size:
        for k in range(len(images)):
            found = np.flatnonzero(seen & (frame_of == k))
            if found.size > 1 and np.unique(pixel[found]).size < found.size:
                keep[found] = False
                keep[found[_suppress_close(pixel[found] // width, pixel[found] % width, strength[found],
                                           radius=0.5 * odd_size(0.66 * spacing_px))]] = True
    out = []
    for k, p in enumerate(previous):
        part = slice(bounds[k], bounds[k + 1])
        kept = keep[part]
        out.append(
            FollowedDots(
                uv_px=uv[part][kept],
                noise=p.noise[kept],
                seen=seen[part][kept],
                peak=peak[part][kept],
                score=score[part][kept],
                floor=p.floor,
            )
        )
    return out


def _coarse_background(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """``image`` blurred by a Gaussian of ``sigma_px`` at a reduced resolution (:func:`coarse_blur`; half
    from σ 1.5 px, a quarter from 3 px): the detector's smooth background for a fraction of the work."""
    factor = 4 if sigma_px >= 3.0 else 2 if sigma_px >= 1.5 else 1
    return coarse_blur(image, sigma_px, factor if min(image.shape) >= 32 else 1)


def _saturation_level(dtype: np.dtype) -> float | None:
    if dtype == np.uint8:
        return 255.0
    if dtype == np.uint16:
        return 65535.0
    return None


def dot_snr_map(
    frame: np.ndarray, spacing_px: float, *, dot_sigma_px: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The detector's band-passed response in units of the local noise, and the smooth background.

    ``snr`` (H, W): what :func:`~vocalgrid.toolkit.detection.detect_dots` thresholds (a dot of this frame
    scores about its ``score`` there); ``background`` (H, W): the frame blurred at the detector's background
    scale (a quarter of a spacing: the tissue brightness a dot sits on). Used to ask whether a dot *would*
    have been seen at a place where none was found.

    Parameters
    ----------
    frame : (H, W) array
        Monochrome frame (any numeric type, finite).
    spacing_px : float
        Distance between neighbouring dots (px), in :data:`~vocalgrid.toolkit.detection.DOT_SPACING_RANGE_PX`.
    dot_sigma_px : float, optional
        Gaussian scale of one dot (px); default ``0.12 · spacing_px``.

    Returns
    -------
    snr : (H, W) float32 array
        Band-passed response over the local band-passed noise level (unitless).
    background : (H, W) float32 array
        The frame blurred by a Gaussian of a quarter spacing (the frame's grey levels).

    Raises
    ------
    ValueError
        For a spacing out of range or a frame that is not a finite monochrome 2-D array.
    """
    spacing_px = check_spacing_px(spacing_px)
    image = as_frame(frame)
    sigma = DOT_SIGMA_SHARE * spacing_px if dot_sigma_px is None else float(dot_sigma_px)
    smooth = cv2.GaussianBlur(image, (0, 0), sigma)
    background = cv2.GaussianBlur(image, (0, 0), BACKGROUND_SHARE * spacing_px)
    residual = image - cv2.GaussianBlur(image, (0, 0), 0.7)
    sample = residual.ravel()[:: max(1, residual.size // 20000)]
    gain = 1.0 / (2.0 * math.sqrt(math.pi) * sigma)
    noise_pixel, quantisation = _frame_noise(frame, sample)
    noise = max(noise_pixel * gain, 1e-6 * max(float(np.abs(image).max()), 1.0))
    span = odd_size(4.0 * spacing_px)
    local = np.maximum(_local_sd(cv2.blur(np.abs(residual), (span, span)), quantisation) * gain, 0.5 * noise)
    return (smooth - background) / local, background


def _suppress_close(rows: np.ndarray, cols: np.ndarray, strength: np.ndarray, *, radius: float) -> np.ndarray:
    """Indices of maxima kept after dropping any maximum within ``radius`` of a stronger (or equal, earlier)
    one."""
    if rows.size < 2:
        return np.arange(rows.size)
    points = np.stack([cols, rows], axis=-1).astype(float)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return np.arange(rows.size)
    a, b = pairs[:, 0], pairs[:, 1]
    # the weaker of each pair loses; ties go to the earlier index (scan order)
    loser = np.where((strength[a] > strength[b]) | ((strength[a] == strength[b]) & (a < b)), b, a)
    keep = np.ones(rows.size, bool)
    keep[loser] = False
    return np.flatnonzero(keep)


def dots_in_mask(dots: Dots, mask: np.ndarray) -> np.ndarray:
    """(M,) bool: whether each dot's rounded centre (clipped to the frame) lies in the (H, W) ``mask``.

    Parameters
    ----------
    dots : Dots
        M dots with centres ``uv_px`` (px, ``(column, row)``).
    mask : (H, W) bool array
        The region, in the frame's pixels.

    Returns
    -------
    (M,) bool array
        True for the dots whose nearest pixel (clipped to the mask's bounds) is in ``mask``.
    """
    mask = np.asarray(mask, bool)
    height, width = mask.shape
    iu = _clip_index(np.round(dots.uv_px[:, 0]).astype(int), width)
    iv = _clip_index(np.round(dots.uv_px[:, 1]).astype(int), height)
    return mask[iv, iu]
