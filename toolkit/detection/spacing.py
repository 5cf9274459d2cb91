"""The laser grid's period in the image: one estimator for detection, tracking and evaluation.

:func:`estimate_dot_spacing_px` finds the distance between neighbouring laser dots from the frame's power
spectrum. A regular dot grid puts four sharp peaks (two perpendicular reciprocal lattice vectors and their
negatives) at radius ``1 / spacing``; tissue shading, vessels, fold edges and specular highlights spread
their power over all directions of a radius (or along one line through the origin). So the spectrum is
*whitened* by its median over each ring, and the strongest peak that has a partner of similar strength a
quarter turn away (the second lattice axis) is taken. Bright highlights are clipped before the transform,
so they cannot dominate it.

With a rig the search is limited to the spacings its grid can have over the working depth range
(``rig.footprint(z)``), which makes the estimate safe on frames where the grid covers a small part.

Without a rig any period from 4 px up to a quarter of the frame is possible, and on realistic frames the
spectrum alone is often wrong there: tissue texture, noise and highlights put peaks at 4 px or at several
spacings. So the frame's dots decide first (:func:`_lattice_scale_scan`): dots are detected at a ladder of
trial spacings (by the detector at a given spacing, :mod:`.dots`), and at each the dots with three of their
four lattice neighbours (:mod:`.lattice`) where the lattice's two steps put them are counted. A laser grid
gives the most such dots over a band of trial spacings around its own. The spectrum is searched inside that
band, and its answer is refined to the mean length of the two lattice steps of the dots detected at it
(:func:`_lattice_refined`). Measured on 24 realistic renders (``BENCHMARKS.md``): right on all 24, where the
spectrum alone was right on 8.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import cv2
import numpy as np
from vocalgrid.toolkit._numerics import MAD_TO_SIGMA

from ._common import check_frame_size, check_spacing_px, coarse_blur
from .dots import detect_dots_at_spacing
from .lattice import lattice_basis, lattice_neighbour_counts

if TYPE_CHECKING:  # pragma: no cover
    from vocalgrid.toolkit.geometry import Rig

__all__ = [
    "estimate_dot_spacing_px",
    "estimate_video_spacing_px",
    "rig_spacing_range_px",
    "DEFAULT_DEPTH_RANGE_MM",
]


#: Camera depths (mm) over which a rig's grid spacing is considered when none is given: from a close
#: endoscope (20 mm) to a far one (150 mm); wide on purpose, the frame picks the spacing inside it.
DEFAULT_DEPTH_RANGE_MM = (20.0, 150.0)

#: Least power (share of the winning peak's) at both fundamentals before the winner counts as a diagonal
#: harmonic.
_FUNDAMENTAL_SHARE = 0.5


def rig_spacing_range_px(rig: Rig, depth_range_mm: tuple[float, float] | None = None) -> tuple[float, float]:
    """Smallest and largest neighbour spacing (px) of the rig's grid over ``depth_range_mm``.

    From :meth:`Rig.footprint` at a few depths across the range (the spacing changes monotonically with
    depth for a rig whose LPU sits near the camera); NaN-free or ``ValueError`` if the grid never lands
    in the image.

    Parameters
    ----------
    rig : Rig
        The calibrated camera and LPU.
    depth_range_mm : (near, far), optional
        Camera depths (z, mm) to consider; default :data:`DEFAULT_DEPTH_RANGE_MM` (20 … 150 mm). Seven depths
        spaced geometrically across it are sampled.

    Returns
    -------
    low_px, high_px : float
        The smallest and largest finite spacing along either grid axis (px) at the sampled depths.

    Raises
    ------
    ValueError
        When the grid lands in the image at none of the sampled depths.
    """
    near, far = (
        DEFAULT_DEPTH_RANGE_MM
        if depth_range_mm is None
        else (float(depth_range_mm[0]), float(depth_range_mm[1]))
    )
    values = []
    for z in np.geomspace(near, far, 7):
        footprint = rig.footprint(float(z))
        values += [v for v in (footprint.spacing_x_px, footprint.spacing_y_px) if math.isfinite(v) and v > 0]
    if not values:
        raise ValueError(f"the rig's grid does not land in the camera between {near} and {far} mm")
    return float(min(values)), float(max(values))


def _as_image(frame: np.ndarray) -> np.ndarray:
    image = np.asarray(frame)
    if image.ndim != 2 or min(image.shape) < 8:
        raise ValueError(f"frame must have shape (H, W) with H, W >= 8, got {image.shape}")
    check_frame_size(image.shape)
    image = image.astype(np.float32)
    if not np.all(np.isfinite(image)):
        raise ValueError("frame must be finite (no NaN or infinity)")
    return image


def estimate_dot_spacing_px(
    frame: np.ndarray,
    *,
    roi_mask: np.ndarray | None = None,
    rig: Rig | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    spacing_range_px: tuple[float, float] | None = None,
) -> float:
    """Distance between neighbouring laser dots (px) from the whitened power spectrum of the frame.

    Parameters
    ----------
    frame : (H, W) array
        A monochrome frame (any numeric type).
    roi_mask : (H, W) bool array, optional
        Only these pixels are used.
    rig : Rig, optional
        Limits the search to the spacings this rig's grid has over ``depth_range_mm`` (±15 % for tilted
        tissue and calibration error). Without one, the frame's own dots first pick the band to search
        and then refine the answer to their lattice's mean step (see the module notes; about 0.2 s).
    depth_range_mm : (near, far), optional
        Working depth range for ``rig`` (default :data:`DEFAULT_DEPTH_RANGE_MM`).
    spacing_range_px : (low, high), optional
        Explicit search range (px), inside :data:`~vocalgrid.toolkit.detection.DOT_SPACING_RANGE_PX`;
        overrides the rig's.

    Returns
    -------
    float
        The spacing in px; NaN when the frame shows no periodic two-axis pattern (e.g. a uniform frame).

    Raises
    ------
    ValueError
        For a frame that is not a finite 2-D image or is over the size limit
        (:data:`vocalgrid.toolkit.geometry.FRAME_PIXELS_MAX`), a ``spacing_range_px`` outside
        :data:`~vocalgrid.toolkit.detection.DOT_SPACING_RANGE_PX`, or a rig and depth range at which the dots
        would be too far apart for the frame to show a pattern.
    """
    if spacing_range_px is not None:
        if len(spacing_range_px) != 2:
            raise ValueError(f"spacing_range_px must be (low, high) px, got {spacing_range_px!r}")
        spacing_range_px = (
            check_spacing_px(spacing_range_px[0], "spacing_range_px[0]"),
            check_spacing_px(spacing_range_px[1], "spacing_range_px[1]"),
        )
    image = _as_image(frame)
    height, width = image.shape
    if spacing_range_px is None:
        if rig is None:
            low, high = _search_range((height, width), None, None)
            return _estimate_without_rig(image, _as_roi(roi_mask, image.shape), low, high)
        spacing_range_px = _search_range((height, width), rig, depth_range_mm)
    return _estimate(image, roi_mask, float(spacing_range_px[0]), float(spacing_range_px[1]))


def estimate_video_spacing_px(
    frames: Sequence[np.ndarray],
    *,
    rig: Rig | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    roi_mask: np.ndarray | None = None,
    samples: int = 5,
    workers: int = 1,
) -> float:
    """The median of :func:`estimate_dot_spacing_px` over up to ``samples`` frames spread evenly over a
    video (``frames``: an array or anything with ``len()`` and indexing; NaN when none shows a dot pattern).
    The rig's search range is worked out once, and the frames run on ``workers`` threads (the transforms and
    filters release the GIL).

    Parameters
    ----------
    frames : (F, H, W) array or sequence of (H, W) arrays
        The video (monochrome, finite, all frames of the same size).
    rig : Rig, optional
        Limits the search to the spacings of the rig's grid over ``depth_range_mm`` (see
        :func:`estimate_dot_spacing_px`).
    depth_range_mm : (near, far), optional
        Working depth range for ``rig`` (default :data:`DEFAULT_DEPTH_RANGE_MM`).
    roi_mask : (H, W) bool array, optional
        Only these pixels are used, in every sampled frame.
    samples : int
        Most frames sampled (evenly from the first to the last).
    workers : int
        Threads for the sampled frames (1: in turn).

    Returns
    -------
    float
        The median spacing (px) of the sampled frames that show a dot pattern; NaN when none does.

    Raises
    ------
    ValueError
        Without frames, for sampled frames of different sizes, or as :func:`estimate_dot_spacing_px`.
    """
    n_frames = len(frames)
    if n_frames < 1:
        raise ValueError("need at least one frame")
    picks = np.unique(np.linspace(0, n_frames - 1, min(n_frames, samples)).astype(int))
    images = [_as_image(frames[int(i)]) for i in picks]
    if len({image.shape for image in images}) > 1:
        raise ValueError("the frames must have the same size")
    low, high = _search_range(images[0].shape, rig, depth_range_mm)
    roi = _as_roi(roi_mask, images[0].shape)

    def one(image: np.ndarray) -> float:
        return (
            _estimate(image, roi, low, high)
            if rig is not None
            else _estimate_without_rig(image, roi, low, high)
        )

    if workers > 1 and len(images) > 1:
        with ThreadPoolExecutor(min(workers, len(images)), thread_name_prefix="vocalgrid-spacing") as pool:
            estimates = list(pool.map(one, images))
    else:
        estimates = [one(image) for image in images]
    finite = [e for e in estimates if math.isfinite(e)]
    return float(np.median(finite)) if finite else math.nan


def _search_range(
    shape: tuple[int, int], rig: Rig | None, depth_range_mm: tuple[float, float] | None
) -> tuple[float, float]:
    """The spacings (px) to search: the rig's over the working depths (±15 %), up to a quarter of the frame;
    without a rig 4 px to a quarter of the frame."""
    height, width = shape
    if rig is not None:
        low, high = rig_spacing_range_px(rig, depth_range_mm)
        low, high = 0.85 * low, 1.15 * high
        reach = min(height, width) / 4.0  # a period needs a few repeats inside the frame to be measured
        if low > reach:
            near, far = DEFAULT_DEPTH_RANGE_MM if depth_range_mm is None else depth_range_mm
            raise ValueError(
                f"over the working depths {near:g}–{far:g} mm the rig's dots would be at least "
                f"{low / 0.85:.0f} px apart, too far for a {width}x{height} frame to show a dot pattern; "
                "check the depth range"
            )
        return low, min(high, reach)
    return 4.0, max(6.0, min(height, width) / 4.0)


def _as_roi(roi_mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    if roi_mask is None:
        return None
    roi = np.asarray(roi_mask, dtype=bool)
    if roi.shape != shape:
        raise ValueError(f"roi_mask must have the frame's shape {shape}, got {roi.shape}")
    return roi


#: Ratio between neighbouring trial spacings of the scan without a rig.
_SCAN_RATIO = 1.15
#: Trial spacings whose count of lattice dots reaches this share of the best count form the band searched.
_SCAN_BAND_SHARE = 0.7
#: Fewest lattice dots at the best trial spacing for the scan to decide (fewer: the spectrum alone).
_SCAN_MIN_DOTS = 8
#: Rounds of the lattice-step refinement at most, and the relative change that ends it.
_REFINE_ROUNDS = 3
_REFINE_TOLERANCE = 0.005


def _lattice_dots(image: np.ndarray, roi: np.ndarray | None, spacing_px: float) -> tuple[int, float]:
    """Dots detected at trial spacing ``spacing_px`` that have three of their four lattice neighbours (±
    each step of their lattice, within a fifth of a spacing), and the mean length of the two steps (NaN
    when the dots show no lattice with steps of 0.7–1.3 trial spacings)."""
    uv = detect_dots_at_spacing(image, spacing_px=spacing_px, roi_mask=roi, lattice_support=False).uv_px
    basis = lattice_basis(uv, spacing_px)
    if basis is None:
        return 0, math.nan
    lengths = np.hypot(basis[:, 0], basis[:, 1])
    if lengths.min() < 0.7 * spacing_px or lengths.max() > 1.3 * spacing_px:
        return 0, math.nan
    found = lattice_neighbour_counts(uv, basis, tolerance_px=0.2 * spacing_px)
    return int(np.count_nonzero(found >= 3)), float(lengths.mean())


def _lattice_scale_scan(
    image: np.ndarray, roi: np.ndarray | None, low: float, high: float
) -> tuple[float, float] | None:
    """The band of trial spacings (px) at which the frame's dots form a lattice (see the module notes), or
    None when no trial spacing shows one."""
    trials = np.exp(np.arange(math.log(low), math.log(high) + 1e-9, math.log(_SCAN_RATIO)))
    counts = np.array([_lattice_dots(image, roi, float(s))[0] for s in trials])
    if counts.max() < _SCAN_MIN_DOTS:
        return None
    band = trials[counts >= _SCAN_BAND_SHARE * counts.max()]
    return float(band.min()), float(band.max())


def _lattice_refined(
    image: np.ndarray, roi: np.ndarray | None, spacing_px: float, low: float, high: float
) -> float:
    """``spacing_px`` replaced by the mean step length of the lattice of the dots detected at it, until it
    settles (a spectral estimate can sit 10–25 % off on textured frames; the steps of the dots cannot),
    never outside the search range ``low`` … ``high``."""
    for _ in range(_REFINE_ROUNDS):
        _, steps = _lattice_dots(image, roi, spacing_px)
        if not (math.isfinite(steps) and low <= steps <= high):
            break
        settled = abs(steps / spacing_px - 1.0) < _REFINE_TOLERANCE
        spacing_px = steps
        if settled:
            break
    return spacing_px


def _estimate_without_rig(image: np.ndarray, roi: np.ndarray | None, low: float, high: float) -> float:
    """:func:`estimate_dot_spacing_px` without a rig: the lattice scan's band, the spectrum inside it, the
    lattice steps at the spectrum's answer (the spectrum alone when no trial spacing shows a lattice: random
    texture can show one too, so the scan cannot tell that a frame holds no dots)."""
    band = _lattice_scale_scan(image, roi, low, high)
    if band is None:
        return _estimate(image, roi, low, high)
    near, far = max(low, band[0] / _SCAN_RATIO), min(high, band[1] * _SCAN_RATIO)
    spacing = _estimate(image, roi, near, far) if near < far else math.nan
    if not math.isfinite(spacing):
        spacing = math.sqrt(band[0] * band[1])
    return _lattice_refined(image, roi, spacing, low, high)


@functools.lru_cache(maxsize=8)
def _spectral_geometry(height: int, width: int, size: int) -> tuple[np.ndarray, ...]:
    """The Hann window (H, W) and, over the shifted ``size`` × ``size`` spectrum, the rows' and columns'
    frequencies, each bin's radius and its rounded ring (read-only: shared between calls)."""
    window = np.outer(np.hanning(height), np.hanning(width)).astype(np.float32)
    centre = size // 2
    ky, kx = np.mgrid[-centre : size - centre, -centre : size - centre]
    radius = np.hypot(kx, ky)
    bins = np.round(radius).astype(int)
    for array in (window, ky, kx, radius, bins):
        array.flags.writeable = False
    return window, ky, kx, radius, bins


def _estimate(image: np.ndarray, roi_mask: np.ndarray | None, low: float, high: float) -> float:
    """:func:`estimate_dot_spacing_px` of a float32 frame over the search range ``low`` … ``high`` px."""
    height, width = image.shape
    if not (math.isfinite(low) and math.isfinite(high) and 2.0 <= low < high):
        raise ValueError(f"the spacing search range must satisfy 2 <= low < high, got ({low}, {high})")
    # the tissue shading: far coarser than the lattice, so blurred at up to an eighth of the resolution
    shading_sigma = max(2.0, 1.5 * high)
    coarse = coarse_blur(
        image, shading_sigma, 1 if min(height, width) < 64 else max(1, min(8, int(shading_sigma // 4.0)))
    )
    detail = image - coarse
    roi = None
    if roi_mask is not None:
        roi = np.asarray(roi_mask, dtype=bool)
        if roi.shape != image.shape:
            raise ValueError(f"roi_mask must have the frame's shape {image.shape}, got {roi.shape}")
        detail[~roi] = 0.0
    sample = detail[roi] if roi is not None and roi.any() else detail
    sample = sample.ravel()[:: max(1, sample.size // 50000)]
    noise = MAD_TO_SIGMA * float(np.median(np.abs(sample - np.median(sample))))
    if not noise > 0:
        noise = float(np.std(sample))
    if not noise > 0:
        return math.nan
    # specular highlights: clip far beyond the dots' amplitude so they cannot own the spectrum
    np.clip(detail, -12.0 * noise, 12.0 * noise, out=detail)
    detail -= detail.mean() if roi is None else 0.0
    size = 1 << int(math.ceil(math.log2(max(height, width, 4 * high))))
    window, ky, kx, radius, bins = _spectral_geometry(height, width, size)
    padded = np.zeros((size, size), np.float32)
    padded[:height, :width] = detail * window
    transform = cv2.dft(padded, flags=cv2.DFT_COMPLEX_OUTPUT)  # float32, without holding the GIL
    spectrum = np.fft.fftshift(cv2.magnitude(transform[..., 0], transform[..., 1]).astype(np.float64) ** 2)
    centre = size // 2
    r_low, r_high = size / high, size / low
    ring = (bins >= max(2, int(math.floor(r_low)) - 1)) & (bins <= int(math.ceil(r_high)) + 1)
    if not ring.any():
        return math.nan
    # the median power of each ring (the broadband part), for whitening
    ring_bins = bins[ring]
    order = np.argsort(ring_bins, kind="stable")
    sorted_bins, sorted_power = ring_bins[order], spectrum[ring][order]
    starts = np.flatnonzero(np.r_[True, np.diff(sorted_bins) > 0])
    stops = np.r_[starts[1:], len(sorted_bins)]
    medians = np.zeros(bins.max() + 2)
    for a, b in zip(starts, stops):
        medians[sorted_bins[a]] = np.percentile(sorted_power[a:b], 25.0)
    whitened = np.zeros_like(spectrum)
    with np.errstate(divide="ignore", invalid="ignore"):
        whitened[ring] = spectrum[ring] / np.maximum(medians[bins[ring]], 1e-30)
    whitened = cv2.blur(whitened.astype(np.float32), (3, 3)).astype(np.float64)
    search = ring & (radius >= r_low) & (radius <= r_high) & (ky >= 0)
    peaks = search & (whitened >= cv2.dilate(whitened.astype(np.float32), np.ones((5, 5), np.uint8)))
    rows, cols = np.nonzero(peaks)
    if rows.size == 0:
        return math.nan
    strength = whitened[rows, cols]
    best_score, best_radius, best_vector = 0.0, math.nan, (0, 0)
    for index in np.argsort(-strength)[:12]:
        r, c = rows[index], cols[index]
        vy, vx = r - centre, c - centre
        # the other lattice axis, a quarter turn away (the grid is square up to perspective)
        py, px = centre + vx, centre - vy
        if not (2 <= py < size - 2 and 2 <= px < size - 2):
            continue
        partner_patch = whitened[py - 2 : py + 3, px - 2 : px + 3]
        j = np.unravel_index(int(np.argmax(partner_patch)), partner_patch.shape)
        partner = float(partner_patch[j])
        score = min(float(strength[index]), partner)
        if score > best_score:
            pr, pc = py - 2 + j[0], px - 2 + j[1]
            best_score = score
            best_vector = (vy, vx)
            best_radius = 0.5 * (
                _refined_radius(whitened, r, c, centre) + _refined_radius(whitened, pr, pc, centre)
            )
    if best_score < 3.0 or not math.isfinite(best_radius) or best_radius <= 0:
        return math.nan
    # the winner may be a diagonal harmonic (a + b); the fundamentals a, b then sit at (v ± R90·v) / 2, and
    # both must be there, as strong as a lattice's fundamentals are (a textured frame puts some power
    # everywhere: one weak bump at a half-diagonal place is not a lattice a √2 coarser)
    vy, vx = best_vector
    fundamentals = []
    for fy, fx in (((vy + vx) / 2.0, (vx - vy) / 2.0), ((vy - vx) / 2.0, (vx + vy) / 2.0)):
        fr, fc = int(round(centre + fy)), int(round(centre + fx))
        if math.hypot(fy, fx) * 1.0 < size / (4.0 * high) or not (1 <= fr < size - 1 and 1 <= fc < size - 1):
            break
        fundamentals.append(float(whitened[fr - 1 : fr + 2, fc - 1 : fc + 2].max()))
    if len(fundamentals) == 2 and min(fundamentals) >= max(3.0, _FUNDAMENTAL_SHARE * best_score):
        return float(size / (best_radius / math.sqrt(2.0)))
    return float(size / best_radius)


def _refined_radius(whitened: np.ndarray, row: int, col: int, centre: int) -> float:
    """Power-weighted centroid radius of a spectral peak (3 × 3 neighbourhood)."""
    patch = whitened[row - 1 : row + 2, col - 1 : col + 2]
    dy, dx = np.mgrid[-1:2, -1:2]
    weights = np.maximum(patch - np.median(patch), 0.0)
    if weights.sum() <= 0:
        return float(math.hypot(row - centre, col - centre))
    y = row - centre + float((weights * dy).sum() / weights.sum())
    x = col - centre + float((weights * dx).sum() / weights.sum())
    return float(math.hypot(x, y))
