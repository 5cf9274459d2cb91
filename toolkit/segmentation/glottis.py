"""Glottis segmentation of a video: one entry point, :func:`segment_glottis`, with three methods.

- ``mode="frame"``: every frame alone (:mod:`.frame`: dark elongated gap between the folds, shape priors,
  per-image adaptive boundary); for single frames and BAGLS-like images, laser dots or not.
- ``mode="video"``: frames together (:mod:`.video`): the single-frame detections vote for the glottis'
  place, and one threshold against each pixel's tissue level serves the whole video (OpenHSV-like
  high-speed clips without laser).
- ``mode="laser"``: the laser-grid method below (temporal variation of dot-free frames and one dark
  threshold), which the labelling pipeline has used on simulated laser videos from the start.
- ``mode="auto"`` (default): ``frame`` for a single frame; ``laser`` when ``spacing_px``, ``threshold`` or
  ``roi_mask`` is given (the laser callers give the dot spacing); otherwise ``video``.

The laser method, in the spirit of Koç et al.: temporal variation finds the region where the glottis
opens and closes; a dark threshold inside it gives the glottis in every frame.

The laser dots would dominate a plain temporal-variation map (their speckle changes every frame), so every
frame is first *opened* (grey-scale erosion then dilation) with a disc about one dot spacing wide: bright
features smaller than the disc (the dots) disappear, dark ones (the glottis, however narrow) keep their
shape. On the opened video:

1. **Region of interest.** The mean absolute frame-to-frame change, box-blurred over about two dot
   spacings, is thresholded (Otsu); the connected region holding the strongest change is the vibrating
   glottis, and its bounding box, widened by a margin, is the ROI.
2. **Dark threshold.** Pixels that are ever glottis sit near the sensor's black level in their darkest
   frame, tissue does not: Otsu's threshold on the log of the ROI's per-pixel temporal minimum isolates
   the dark population, and the threshold is its median plus three robust standard deviations (one
   threshold for the whole video, so the glottal area waveform is consistent across frames).
3. **Per-frame masks**: ROI pixels of the 3 × 3 median-filtered frame darker than the threshold, without
   components smaller than ``min_area_px``.

Unlike the reference implementation (digest §6) this does not take the second-largest component, does not
confuse intensity with row in an illumination model, and uses every frame, not the first 50.

Pixels follow ``docs/conventions.md``: masks are ``mask[row, col]``; points are ``(x, y) = (u, v) =
(column, row)`` px.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass

import cv2
import numpy as np
from vocalgrid.toolkit.checks import check_grey_levels
from vocalgrid.toolkit._numerics import odd_size, otsu_threshold

__all__ = [
    "GlottisSegmentation",
    "segment_glottis",
    "glottis_roi",
    "glottal_midline",
    "dark_threshold",
    "SEGMENTATION_MODES",
    "LaserGlottisStatistics",
    "laser_glottis_masks",
]

#: Values of ``segment_glottis(mode=...)``.
SEGMENTATION_MODES = ("auto", "frame", "video", "laser")

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GlottisSegmentation:
    """Glottis segmentation of a video of F frames of H × W pixels.

    Attributes
    ----------
    masks : (F, H, W) bool array
        Glottis pixels per frame.
    roi_mask : (H, W) bool array
        Region searched for the glottis (where the folds vibrate).
    area_px : (F,) float64 array
        Glottal area waveform: glottis pixels per frame.
    midline_px : (F, 2, 2) float64 array
        Per frame the two endpoints ``[[x_top, y_top], [x_bottom, y_bottom]]`` (px, (column, row)) of the
        least-squares line ``x = m·y + c`` through the glottis pixels, at their smallest and largest row;
        NaN where the glottis is closed (fewer than two rows of glottis pixels).
    closed_frame : int
        Index of the frame with the smallest glottal area (the first of equals).
    threshold : float
        ``laser`` mode: grey level below which ROI pixels count as glottis (in the frames' units);
        ``video`` mode: the threshold on the relative darkness ``(tissue − I) / tissue``; ``frame`` mode:
        the median of the found frames' boundary grey levels (0–255 scale). NaN when none applies.
    mode : str
        The method that made it: ``"laser"``, ``"frame"`` or ``"video"``.
    """

    masks: np.ndarray
    roi_mask: np.ndarray
    area_px: np.ndarray
    midline_px: np.ndarray
    closed_frame: int
    threshold: float
    mode: str = "laser"

    def __post_init__(self) -> None:
        masks = np.asarray(self.masks, dtype=bool)
        if masks.ndim != 3:
            raise ValueError(f"GlottisSegmentation.masks must have shape (F, H, W), got {masks.shape}")
        n_frames, height, width = masks.shape
        roi = np.asarray(self.roi_mask, dtype=bool)
        if roi.shape != (height, width):
            raise ValueError(
                f"GlottisSegmentation.roi_mask must have shape {(height, width)}, got {roi.shape}"
            )
        area = np.asarray(self.area_px, dtype=np.float64)
        midline = np.asarray(self.midline_px, dtype=np.float64)
        if area.shape != (n_frames,) or midline.shape != (n_frames, 2, 2):
            raise ValueError(
                f"area_px must be ({n_frames},) and midline_px ({n_frames}, 2, 2), got {area.shape}, "
                f"{midline.shape}"
            )
        if not 0 <= int(self.closed_frame) < max(n_frames, 1):
            raise ValueError(f"closed_frame must index a frame, got {self.closed_frame}")
        for name, value in (("masks", masks), ("roi_mask", roi), ("area_px", area), ("midline_px", midline)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "closed_frame", int(self.closed_frame))
        object.__setattr__(self, "threshold", float(self.threshold))
        if self.mode not in SEGMENTATION_MODES[1:]:
            raise ValueError(
                f"GlottisSegmentation.mode must be one of {SEGMENTATION_MODES[1:]}, got {self.mode!r}"
            )

    @property
    def n_frames(self) -> int:
        return int(self.masks.shape[0])


def _as_video(frames: np.ndarray) -> np.ndarray:
    video = np.asarray(frames)
    if video.ndim != 3 or video.shape[0] < 1 or min(video.shape[1:]) < 8:
        raise ValueError(f"frames must have shape (F, H, W) with F >= 1 and H, W >= 8, got {video.shape}")
    if not np.issubdtype(video.dtype, np.number) or video.dtype == np.bool_:
        raise ValueError(f"frames must hold numbers, got dtype {video.dtype}")
    if video.dtype != np.uint8:
        if not np.all(np.isfinite(video)):
            raise ValueError("frames must be finite (no NaN or infinity)")
    return video


def _two_class_gmm_threshold(values: np.ndarray, *, iterations: int = 50) -> float | None:
    """Decision boundary of a two-component 1-D Gaussian mixture fitted by EM (initialised by Otsu's split):
    the value between the two means where both weighted densities are equal. None without two classes."""
    x = np.asarray(values, dtype=np.float64).ravel()
    split = otsu_threshold(x)
    if split is None:  # one value: no two classes
        return None
    low, high = x[x < split], x[x >= split]
    if low.size < 2 or high.size < 2:
        return None
    weight = np.array([low.size, high.size], float) / x.size
    mean = np.array([low.mean(), high.mean()])
    var = np.maximum(np.array([low.var(), high.var()]), 0.25)
    for _ in range(iterations):
        log_density = -0.5 * (x[:, None] - mean) ** 2 / var - 0.5 * np.log(2 * np.pi * var) + np.log(weight)
        log_density -= log_density.max(axis=1, keepdims=True)
        resp = np.exp(log_density)
        resp /= resp.sum(axis=1, keepdims=True)
        total = resp.sum(axis=0)
        if np.any(total < 1e-9 * x.size):
            return None
        weight = total / x.size
        mean = (resp * x[:, None]).sum(axis=0) / total
        var = np.maximum((resp * (x[:, None] - mean) ** 2).sum(axis=0) / total, 0.25)
    order = np.argsort(mean)
    mean, var, weight = mean[order], var[order], weight[order]
    grid = np.linspace(mean[0], mean[1], 2048)
    log_a = -0.5 * (grid - mean[0]) ** 2 / var[0] - 0.5 * np.log(var[0]) + np.log(weight[0])
    log_b = -0.5 * (grid - mean[1]) ** 2 / var[1] - 0.5 * np.log(var[1]) + np.log(weight[1])
    crossing = np.flatnonzero(log_b >= log_a)
    return float(grid[crossing[0]]) if crossing.size else None


def _opening_kernel(spacing_px: float) -> np.ndarray:
    size = odd_size(spacing_px)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _working(frame: np.ndarray) -> np.ndarray:
    return frame if frame.dtype in (np.uint8, np.float32) else frame.astype(np.float32)


#: Consecutive parts a chunk of frames is split into for :meth:`LaserGlottisStatistics.update` on a pool.
_UPDATE_PIECES = 4


def _map(executor: Executor | None, work: Callable[[int], object], n: int) -> list:
    return [work(i) for i in range(n)] if executor is None or n < 2 else list(executor.map(work, range(n)))


class LaserGlottisStatistics:
    """Pass 1 of the laser method, chunk by chunk: the video-wide statistics its masks need.

    Feed the frames in order (:meth:`update`, any chunk sizes); :meth:`finish` gives the region of interest
    and the dark threshold. Only three (H, W) images and the last opened frame are kept, so any length
    fits in bounded memory, and the result equals that of the whole video at once (the frame-to-frame
    changes of 8-bit frames are whole numbers, summed exactly in any grouping; float frames' sums agree to
    rounding; the temporal minimum does not depend on the order).

    Parameters
    ----------
    frame_shape : (H, W)
        Frame size.
    spacing_px : float
        Dot spacing (px): the opening that removes the dots.
    """

    def __init__(self, frame_shape: tuple[int, int], spacing_px: float) -> None:
        self.spacing_px = float(spacing_px)
        self._kernel = _opening_kernel(self.spacing_px)
        self._variation = np.zeros(frame_shape, np.float32)
        self._darkest: np.ndarray | None = None
        self._previous: np.ndarray | None = None
        self._differences = 0
        self.n_frames = 0
        self.any_contrast = False

    def update(self, chunk: np.ndarray, *, executor: Executor | None = None, follows: bool = True) -> None:
        """Add the frames ``chunk`` (n, H, W) (the next ones of the video); ``executor`` runs the per-frame
        filters in parallel. ``follows=False``: the chunk does not follow the last one in the video (a sample
        of runs of frames), so no frame-to-frame change is counted across."""
        chunk = _as_video(chunk)
        if not follows:
            self._previous = None
        n = len(chunk)
        if n == 0:
            return
        # consecutive parts of the chunk, each summed on its own with OpenCV (which releases the GIL), then
        # joined in frame order with the changes across the parts' borders; for 8-bit frames the opened
        # frames are whole numbers, so the float32 sums are exact and equal the frame-by-frame ones
        pieces = 1 if executor is None or n < 2 * _UPDATE_PIECES else _UPDATE_PIECES
        bounds = np.linspace(0, n, pieces + 1).round().astype(int)
        parts = _map(executor, lambda k: self._summarise(chunk[bounds[k] : bounds[k + 1]]), pieces)
        for k, (first, last, variation, darkest, contrast) in enumerate(parts):
            if self._previous is not None:
                cv2.accumulate(cv2.absdiff(first, self._previous), self._variation)
                self._differences += 1
            self._variation += variation
            self._differences += int(bounds[k + 1] - bounds[k]) - 1
            self._previous = last
            self._darkest = darkest if self._darkest is None else cv2.min(self._darkest, darkest)
            self.any_contrast = self.any_contrast or contrast
        self.n_frames += n

    def _summarise(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """Of consecutive frames: the first and last opened frame, the sum of the absolute changes between
        consecutive opened frames (float32), the pixel-wise minimum of the median-filtered frames, and
        whether any frame has contrast."""
        variation = np.zeros(frames.shape[1:], np.float32)
        first = previous = darkest = None
        contrast = False
        for frame in frames:
            image = _working(frame)
            opened = cv2.morphologyEx(image, cv2.MORPH_OPEN, self._kernel)
            filtered = cv2.medianBlur(image, 3)
            if previous is None:
                first = opened
            else:
                cv2.accumulate(cv2.absdiff(opened, previous), variation)
            previous = opened
            darkest = filtered if darkest is None else cv2.min(darkest, filtered)
            if not contrast:
                low, high, _, _ = cv2.minMaxLoc(image)
                contrast = high > low
        return first, previous, variation, darkest, contrast

    @property
    def variation(self) -> np.ndarray:
        """Mean absolute frame-to-frame change of the opened frames (H, W)."""
        return self._variation / self._differences if self._differences else self._variation.copy()

    def finish(
        self, *, roi_mask: np.ndarray | None = None, threshold: float | None = None
    ) -> tuple[np.ndarray, float]:
        """Region of interest (H, W) bool and the dark threshold (``roi_mask`` / ``threshold`` override)."""
        if self.n_frames == 0 or self._darkest is None:
            raise ValueError("no frames were given")
        variation = self.variation
        height, width = variation.shape
        if roi_mask is None:
            roi = glottis_roi(variation, spacing_px=self.spacing_px)
        else:
            roi = np.asarray(roi_mask, dtype=bool)
            if roi.shape != (height, width):
                raise ValueError(f"roi_mask must have shape {(height, width)}, got {roi.shape}")
        if threshold is None:
            # Estimate the glottis grey level where the video varies most: pixels that open and close. Static
            # dark tissue inside the region of interest would otherwise pull the threshold up (silicone rigs).
            split = otsu_threshold(variation[roi]) if roi.any() else None
            varying = (
                roi & (variation >= split) if split is not None else roi
            )  # constant variation: all of it
            darkest = self._darkest
            if varying.sum() >= 50:
                threshold = dark_threshold(darkest[varying], tissue_level=float(np.median(darkest[roi])))
            else:
                threshold = dark_threshold(darkest[roi])
            if threshold == 0.0:
                logger.info(
                    "no dark glottis population found in the region of interest; the glottis is closed "
                    "throughout"
                )
        return roi, float(threshold)


def roi_box(roi: np.ndarray) -> tuple[slice, slice]:
    """The rows and columns :func:`laser_glottis_mask` needs to look at for this region of interest: its
    bounding box widened by the median filter's one pixel (the whole frame for an empty region)."""
    rows, cols = np.flatnonzero(roi.any(axis=1)), np.flatnonzero(roi.any(axis=0))
    if not rows.size:
        return slice(0, roi.shape[0]), slice(0, roi.shape[1])
    return slice(max(rows[0] - 1, 0), rows[-1] + 2), slice(max(cols[0] - 1, 0), cols[-1] + 2)


def laser_glottis_mask(frame: np.ndarray, roi: np.ndarray, threshold: float, *, min_area_px: int = 4,
                       box: tuple[slice, slice] | None = None) -> np.ndarray:
    """Pass 2 of the laser method for one frame: ROI pixels of the 3 × 3 median-filtered frame darker than
    ``threshold``, without connected components smaller than ``min_area_px`` (H, W) bool.

    ``box``: :func:`roi_box` of ``roi``, to filter only that part of the frame (the same mask, for a
    fraction of the work when the region is small)."""
    if box is not None:
        mask = np.zeros(np.shape(frame), bool)
        mask[box] = laser_glottis_mask(np.asarray(frame)[box], roi[box], threshold, min_area_px=min_area_px)
        return mask
    mask = (cv2.medianBlur(_working(frame), 3) < threshold) & roi
    if min_area_px > 1 and mask.any():
        count, components, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area_px)
        small = small[small > 0]
        if small.size:
            mask &= ~np.isin(components, small)
    return mask


def laser_glottis_masks(
    chunk: np.ndarray,
    roi: np.ndarray,
    threshold: float,
    *,
    min_area_px: int = 4,
    executor: Executor | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pass 2 of the laser method for a chunk of frames (n, H, W): masks (n, H, W) bool, area (n,) and
    midline (n, 2, 2); frames are independent, so chunks may come in any order.

    Parameters
    ----------
    chunk : (n, H, W) array
        Grey frames ``chunk[f, row, col]`` (uint8 or float), n ≥ 1, H and W ≥ 8.
    roi : (H, W) bool array
        Region of interest, e.g. from :meth:`LaserGlottisStatistics.finish`; pixels outside are never glottis.
    threshold : float
        Grey level (frames' units) below which a ROI pixel of the 3 × 3 median-filtered frame is glottis.
    min_area_px : int
        Connected components (8-connected) smaller than this many pixels are dropped from each mask.
    executor : concurrent.futures.Executor, optional
        Runs the frames' masks in parallel; serial when omitted.

    Returns
    -------
    masks : (n, H, W) bool array
        Glottis pixels per frame, ``masks[f, row, col]``.
    area : (n,) float64 array
        Glottis pixels per frame (px²).
    midline : (n, 2, 2) float64 array
        Per frame :func:`glottal_midline`: ``[[x_top, y_top], [x_bottom, y_bottom]]`` px, (column, row);
        NaN where the glottis is closed.
    """
    chunk = _as_video(chunk)

    box = roi_box(roi)

    def work(f: int) -> np.ndarray:
        return laser_glottis_mask(chunk[f], roi, threshold, min_area_px=min_area_px, box=box)

    masks = np.stack(_map(executor, work, len(chunk)))
    area = masks.sum(axis=(1, 2)).astype(np.float64)
    midline = np.stack([glottal_midline(m, box=box) for m in masks])
    return masks, area, midline


def glottis_roi(variation: np.ndarray, *, spacing_px: float, margin_fraction: float = 0.25) -> np.ndarray:
    """Region of interest around the vibrating glottis, from the temporal variation of dot-free frames.

    Parameters
    ----------
    variation : (H, W) float array
        Mean absolute frame-to-frame change of the frames after a grey-scale opening that removes the
        laser dots (all zero for a single frame).
    spacing_px : float
        Dot spacing (px); the variation map is box-blurred over twice this.
    margin_fraction : float
        The bounding box of the strongest-varying region is widened by this fraction of its size on each
        side (plus one spacing).

    Returns
    -------
    (H, W) bool array
        The ROI (all True when the video does not vary).
    """
    variation = np.asarray(variation, dtype=np.float32)
    height, width = variation.shape
    box = odd_size(2.0 * spacing_px)
    variation = cv2.blur(variation, (box, box))
    if not variation.max() > variation.min():
        return np.ones((height, width), bool)
    threshold = otsu_threshold(variation)  # not None: the variation is not constant (above)
    binary = (variation >= threshold).astype(np.uint8)
    _, components = cv2.connectedComponents(binary, connectivity=4)
    strongest = np.unravel_index(int(np.argmax(variation)), variation.shape)
    rows, cols = np.nonzero(components == components[strongest])
    top, bottom, left, right = rows.min(), rows.max(), cols.min(), cols.max()
    grow_v = margin_fraction * (bottom - top + 1) + spacing_px
    grow_u = margin_fraction * (right - left + 1) + spacing_px
    roi = np.zeros((height, width), bool)
    roi[
        max(0, int(top - grow_v)) : min(height, int(bottom + grow_v) + 1),
        max(0, int(left - grow_u)) : min(width, int(right + grow_u) + 1),
    ] = True
    return roi


def dark_threshold(
    darkest: np.ndarray, *, noise_sigmas: float = 3.0, tissue_level: float | None = None
) -> float:
    """Grey level separating the glottis (sensor black level) from tissue, from pixels' darkest values.

    Otsu's threshold on ``log(1 + value)`` isolates the dark population (log compresses the several bright
    tissue modes); the threshold is that population's median plus ``noise_sigmas`` robust standard
    deviations (at least one grey level). ``tissue_level`` (e.g. the median darkest value of the whole
    region of interest) is the reference the dark population must lie well below; when given, a sample that
    is dark throughout (only glottis pixels) counts as one dark population. Returns 0 (nothing is glottis)
    when there is no dark population clearly below the tissue, e.g. a glottis that never opens.

    Parameters
    ----------
    darkest : array of any shape
        Per-pixel darkest grey levels (e.g. the temporal minimum of median-filtered frames over the region
        of interest), in the frames' units; flattened, and non-finite values are ignored.
    noise_sigmas : float
        Robust standard deviations (1.4826 × median absolute deviation, at least one grey level) added to
        the dark population's median.
    tissue_level : float, optional
        Grey level of the tissue (frames' units). Without it the reference is the median of the values
        above Otsu's split.

    Returns
    -------
    float
        The threshold (frames' units): pixels darker than it are glottis. 0.0 when fewer than two finite
        values are given, when there is no dark population, or when the threshold would not lie below half
        the reference (tissue) level.
    """
    values = np.asarray(darkest, dtype=np.float64).ravel()
    values = values[np.isfinite(values)]
    if values.size < 2:
        return 0.0
    shift = min(0.0, float(values.min()))
    logs = np.log1p(values - shift)
    log_split = otsu_threshold(logs)
    split = (
        float(np.expm1(logs.max() if log_split is None else log_split)) + shift
    )  # a constant sample: its value
    dark, bright = values[values < split], values[values >= split]
    reference = float(np.median(bright)) if bright.size else -np.inf
    if tissue_level is not None:
        if dark.size == 0 or not float(np.median(bright)) > 2.0 * max(float(np.median(dark)), 1.0):
            dark = values  # no second population in the sample: all of it is the dark one
        reference = float(tissue_level)
    if dark.size == 0 or not np.isfinite(reference):
        return 0.0
    centre = float(np.median(dark))
    spread = 1.4826 * float(np.median(np.abs(dark - centre)))
    threshold = centre + noise_sigmas * max(spread, 1.0)
    if not threshold < 0.5 * reference:
        return 0.0
    return threshold


def glottal_midline(
    mask: np.ndarray, *, min_pixels: int = 2, box: tuple[slice, slice] | None = None
) -> np.ndarray:
    """Least-squares midline ``x = m·y + c`` of a glottis mask, between its smallest and largest row.

    Parameters
    ----------
    mask : (H, W) bool array
        Glottis pixels of one frame.
    min_pixels : int
        Fewer glottis pixels than this (or a single row) give no midline.
    box : (slice, slice), optional
        Rows and columns outside which the mask is known to be empty (e.g. :func:`roi_box`): only they are
        searched (the same result).

    Returns
    -------
    (2, 2) float array
        ``[[x_top, y_top], [x_bottom, y_bottom]]`` px; NaN without a midline.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be a 2-D (H, W) array, got shape {mask.shape}")
    if box is not None:
        rows, cols = np.nonzero(mask[box])
        rows, cols = rows + (box[0].start or 0), cols + (box[1].start or 0)
    else:
        rows, cols = np.nonzero(mask)
    if rows.size < max(min_pixels, 2) or rows.min() == rows.max():
        return np.full((2, 2), np.nan)
    y = rows.astype(float)
    x = cols.astype(float)
    y_mean, x_mean = y.mean(), x.mean()
    slope = float(((y - y_mean) * (x - x_mean)).sum() / ((y - y_mean) ** 2).sum())
    top, bottom = float(rows.min()), float(rows.max())
    return np.array([[x_mean + slope * (top - y_mean), top], [x_mean + slope * (bottom - y_mean), bottom]])


def _from_masks(masks: np.ndarray, roi: np.ndarray, threshold: float, mode: str) -> GlottisSegmentation:
    area = masks.sum(axis=(1, 2)).astype(np.float64)
    midline = np.stack([glottal_midline(m) for m in masks])
    return GlottisSegmentation(
        masks=masks,
        roi_mask=roi,
        area_px=area,
        midline_px=midline,
        closed_frame=int(np.argmin(area)),
        threshold=threshold,
        mode=mode,
    )


def segment_glottis(
    frames: np.ndarray,
    *,
    mode: str = "auto",
    spacing_px: float | None = None,
    threshold: float | None = None,
    min_area_px: int = 4,
    roi_mask: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> GlottisSegmentation:
    """Segment the glottis in every frame of a video (or a single frame as ``(1, H, W)``).

    Parameters
    ----------
    frames : (F, H, W) or, for ``frame`` / ``video`` mode, (F, H, W, 3) array
        The video, ``frames[f, row, col]`` grey (e.g. uint8) or ``frames[f, row, col, :]`` RGB.
    mode : {"auto", "frame", "video", "laser"}
        Method (module docstring); ``auto`` picks ``frame`` for one frame, ``laser`` when ``spacing_px``,
        ``threshold`` or ``roi_mask`` is given, else ``video``. ``spacing_px``, ``threshold``,
        ``min_area_px`` and ``roi_mask`` are the laser method's; ``roi_mask`` also limits ``frame`` mode.
    spacing_px : float, optional
        Laser-dot spacing (px, at most :data:`~vocalgrid.toolkit.segmentation.frame.DISC_PX_MAX`), e.g.
        ``rig.footprint(z).spacing_x_px``; sets the opening that removes the dots. Estimated from the middle
        frame when omitted (3 px when no dot pattern is found).
    threshold : float, optional
        Grey level below which ROI pixels are glottis; :func:`dark_threshold` of the ROI's per-pixel
        temporal minimum when omitted.
    min_area_px : int
        Connected components smaller than this are dropped from each frame's mask.
    roi_mask : (H, W) bool array, optional
        Use this region of interest instead of the temporal-variation one.
    progress : callable, optional
        ``progress(done, total)`` over the frames.

    Returns
    -------
    GlottisSegmentation
        ``masks`` (F, H, W) bool, the glottal area waveform ``area_px`` (F,), the glottal ``midline_px``
        (F, 2, 2) per frame, the ``closed_frame``, the ``roi_mask`` searched and the ``mode`` used.

    Raises
    ------
    ValueError
        For a malformed video, frames over the size limit
        (:data:`vocalgrid.toolkit.geometry.FRAME_PIXELS_MAX`), a mask of the wrong shape or options out of
        range (refused before any work).

    Examples
    --------
    A synthetic video whose dark glottis slit opens and closes (its true masks known):

    >>> import vocalgrid as vg
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> video = synthetic_laser_video(vg.load_rig("hle"), 6, rng=0)
    >>> segmentation = vg.segment_glottis(video.frames)
    >>> segmentation.masks.shape, segmentation.mode, segmentation.closed_frame
    ((6, 512, 256), 'video', 0)
    >>> bool(vg.score_segmentation(segmentation.masks, video.glottis).iou > 0.9)
    True
    """
    if mode not in SEGMENTATION_MODES:
        raise ValueError(f"mode must be one of {', '.join(SEGMENTATION_MODES)}, got {mode!r}")
    from .frame import DISC_PX_MAX, check_frame_size

    if len(np.shape(frames)) in (3, 4):
        check_frame_size(np.shape(frames)[1:], "frames")  # before any work on them
    check_grey_levels(
        frames.dtype if hasattr(frames, "dtype") else np.asarray(frames).dtype
    )  # int8 grey levels wrap
    if spacing_px is not None:
        spacing_px = float(spacing_px)
        if not (math.isfinite(spacing_px) and 0 < spacing_px <= DISC_PX_MAX):
            raise ValueError(
                f"spacing_px = {spacing_px!r} is outside the sane range above 0 … {DISC_PX_MAX:g} px"
            )
    if mode == "auto":
        shape = np.shape(frames)
        if len(shape) >= 3 and shape[0] == 1:
            mode = "frame"
        elif spacing_px is not None or threshold is not None or roi_mask is not None:
            mode = "laser"
        else:
            mode = "video"
    if mode in ("frame", "video"):
        from .frame import segment_glottis_frame
        from .video import segment_glottis_video, video_to_grey

        grey = video_to_grey(frames)
        if mode == "video":
            masks, roi, relative = segment_glottis_video(grey, progress=progress)
            return _from_masks(masks, roi, relative, "video")
        results = []
        for f, image in enumerate(grey):
            results.append(segment_glottis_frame(image, roi_mask=roi_mask))
            if progress is not None:
                progress(f + 1, len(grey))
        masks = np.stack([r.mask for r in results])
        found = [r.threshold for r in results if r.found]
        roi = (
            np.any([r.field_of_view for r in results], axis=0)
            if roi_mask is None
            else np.asarray(roi_mask, bool)
        )
        return _from_masks(masks, roi, float(np.median(found)) if found else math.nan, "frame")
    video = _as_video(frames)
    n_frames, height, width = video.shape
    if min_area_px < 1:
        raise ValueError(f"min_area_px must be at least 1, got {min_area_px!r}")
    if spacing_px is None:
        from vocalgrid.toolkit.detection import estimate_dot_spacing_px

        spacing_px = estimate_dot_spacing_px(video[n_frames // 2])
        if not math.isfinite(spacing_px):
            spacing_px = 3.0
    spacing_px = float(spacing_px)
    if not (math.isfinite(spacing_px) and spacing_px > 0):
        raise ValueError(f"spacing_px must be positive, got {spacing_px!r}")
    statistics = LaserGlottisStatistics((height, width), spacing_px)
    step = 64
    for a in range(0, n_frames, step):
        statistics.update(video[a : a + step])
        if progress is not None:
            progress(min(a + step, n_frames), n_frames)
    roi, threshold = statistics.finish(roi_mask=roi_mask, threshold=threshold)
    masks, area, midline = laser_glottis_masks(video, roi, threshold, min_area_px=min_area_px)
    closed = int(np.argmin(area))
    return GlottisSegmentation(
        masks=masks, roi_mask=roi, area_px=area, midline_px=midline, closed_frame=closed, threshold=threshold
    )
