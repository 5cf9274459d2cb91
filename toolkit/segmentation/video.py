"""Glottis segmentation of an endoscopic high-speed video without laser dots (OpenHSV-like), without learned
weights: the single-frame method finds where the glottis is, the video says how dark tissue is there when the
folds are closed.

1. Every frame is segmented alone (:func:`~vocalgrid.toolkit.segmentation.frame.segment_glottis_frame`).
2. **Region of interest.** The per-frame masks vote; the connected region of pixels found in at least one
   frame that collects most votes is the glottis' place, widened by ``margin_px``. Detections elsewhere
   (a dark sinus seen in one frame) drop out.
3. **Tissue level.** Each pixel's 90th-percentile grey level over the video (after the same dot / glint
   opening) is the tissue covering it while the glottis is closed, so ``rel_f = (tissue − I_f) / tissue`` is
   each pixel's darkness in frame f against itself, free of the spatial fold estimate.
4. **One threshold for the video.** The per-frame boundaries are turned into this relative scale (the median
   of ``(tissue − threshold_f) / tissue`` over the masks' pixels); every frame's mask is the ROI pixels
   darker than it, in regions that reach the per-frame dark core or that many frames agree on. One threshold
   for all frames keeps the glottal area waveform consistent from frame to frame.

Frames must show the same view (a high-speed clip of a few hundred frames); a video whose camera moves a lot
is better segmented frame by frame (``mode="frame"``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from .frame import SPECK_PX, _disc, check_size_px, segment_glottis_frame, to_grey

__all__ = ["segment_glottis_video", "video_to_grey"]


def video_to_grey(frames: np.ndarray) -> np.ndarray:
    """``(F, H, W)`` grey or ``(F, H, W, 3)`` RGB frames as float32 grey levels on a 0–255 scale.

    Parameters
    ----------
    frames : (F, H, W), (F, H, W, 1), (F, H, W, 3) or (F, H, W, 4) array
        ``frames[f, row, col]`` grey or ``frames[f, row, col, :]`` RGB(A); F ≥ 1, H, W ≥ 8; each frame
        is converted by :func:`~vocalgrid.toolkit.segmentation.frame.to_grey` on its own.

    Returns
    -------
    (F, H, W) float32 array
        Grey levels on a 0–255 scale.

    Raises
    ------
    ValueError
        For other shapes, or a frame :func:`~vocalgrid.toolkit.segmentation.frame.to_grey` refuses.
    """
    video = np.asarray(frames)
    if (
        video.ndim not in (3, 4)
        or video.shape[0] < 1
        or (video.ndim == 4 and video.shape[3] not in (1, 3, 4))
    ):
        raise ValueError(f"frames must have shape (F, H, W) or (F, H, W, 3) with F >= 1, got {video.shape}")
    return np.stack([to_grey(frame) for frame in video])


def segment_glottis_video(
    frames: np.ndarray,
    *,
    margin_px: float = 15.0,
    tissue_percentile: float = 90.0,
    min_area_px: int = 4,
    progress: Callable[[int, int], None] | None = None,
    **frame_options: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Glottis masks of every frame of a video, using the frames together.

    Parameters
    ----------
    frames : (F, H, W) or (F, H, W, 3) array
        Grey or RGB frames (see :func:`~vocalgrid.toolkit.segmentation.frame.to_grey`).
    margin_px : float
        The region of interest is the voted glottis region dilated by this (px; 0
        … :data:`~.frame.DISC_PX_MAX`).
    tissue_percentile : float
        Per-pixel temporal percentile taken as the tissue level (the folds closed over the pixel).
    min_area_px : int
        Mask components smaller than this are dropped.
    progress : callable, optional
        ``progress(done, total)`` over the frames.
    **frame_options
        Passed to :func:`segment_glottis_frame` (e.g. ``expected_angle_deg``).

    Returns
    -------
    masks : (F, H, W) bool array
    roi : (H, W) bool array
    relative_threshold : float
        The video's threshold on ``(tissue − I) / tissue`` (NaN when no frame showed a glottis).
    """
    margin_px = check_size_px("margin_px", margin_px, 0.0)
    if "closing_px" in frame_options:
        check_size_px("closing_px", frame_options["closing_px"], 3.0)
    grey = video_to_grey(frames)
    n_frames, height, width = grey.shape
    speck = _disc(SPECK_PX)
    clean = np.empty_like(grey)
    single = []
    for f in range(n_frames):
        result = segment_glottis_frame(grey[f], **frame_options)
        single.append(result)
        clean[f] = cv2.medianBlur(cv2.morphologyEx(grey[f], cv2.MORPH_OPEN, speck), 3)
        if progress is not None:
            progress(f + 1, n_frames)
    found = [r for r in single if r.found]
    if not found:
        return np.zeros(grey.shape, bool), np.zeros((height, width), bool), math.nan
    votes = np.sum([r.mask for r in single], axis=0)
    count, labels = cv2.connectedComponents((votes > 0).astype(np.uint8), connectivity=8)
    totals = np.bincount(labels.ravel(), weights=votes.ravel(), minlength=count)
    totals[0] = 0
    place = labels == int(np.argmax(totals))
    roi = cv2.dilate(place.astype(np.uint8), _disc(2 * margin_px + 1)).astype(bool)
    if n_frames < 3:
        masks = np.stack([r.mask & roi for r in single])
        return masks, roi, math.nan
    # Tissue level: the pixel's brightest (percentile) state, closed like the single-frame fold level so a
    # contact line that stays dark when the folds touch still gets the folds' level.
    closing_px = float(frame_options.get("closing_px", 21.0))
    tissue = np.percentile(clean, tissue_percentile, axis=0).astype(np.float32)
    tissue = cv2.GaussianBlur(cv2.morphologyEx(tissue, cv2.MORPH_CLOSE, _disc(closing_px)), (0, 0), 2)
    tissue = np.maximum(tissue, 10.0)
    ratios = []
    for r in found:
        inside = r.mask & place
        if inside.any():
            ratios.append((tissue[inside] - r.threshold) / tissue[inside])
    relative = float(np.median(np.concatenate(ratios))) if ratios else 0.5
    relative = min(max(relative, 0.2), 0.9)
    core = votes >= max(2, int(round(0.1 * len(found))))
    masks = np.zeros(grey.shape, bool)
    for f in range(n_frames):
        dark = ((tissue - clean[f]) / tissue > relative) & roi
        if not dark.any():
            continue
        n, lab, stats, _ = cv2.connectedComponentsWithStats(dark.astype(np.uint8), connectivity=8)
        anchor = single[f].mask | core
        keep = np.unique(lab[anchor & dark])
        keep = keep[(keep > 0)]
        keep = keep[stats[keep, cv2.CC_STAT_AREA] >= min_area_px]
        masks[f] = np.isin(lab, keep)
    return masks, roi, relative
