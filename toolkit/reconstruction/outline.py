"""The folds' visible outline in the image: where the camera sees fold tissue, from the video and the dots.

The folds are the bright plateau the laser dots land on, framed by the darker larynx wall (which covers the
folds' lateral walls and their ends) and split by the dark glottis. Per frame: the laser dots are removed by
a grey-level opening (a disc wider than a dot), the image is smoothed, a threshold between the fold and
its surroundings is chosen (half-way between the folds' level at the dots and the median of a ring just
outside the dots' hull, its 10th percentile: the ring may lie partly on the folds), and the bright connected
regions that hold triangulated dots are the folds' visible region. A frame where this fails (too little
contrast, the region leaks far past the dots) has no region (all False), so the fit falls back to the dots
alone.

The outline only says *where* the fold is seen, not how deep: the fit uses it to size the surface (its
A–P ends and lateral border reach as far as the fold is seen) and to mark which vertices the camera sees.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..segmentation.frame import to_grey

__all__ = ["fold_regions"]

#: Opening disc (px): wider than a laser dot, narrower than a fold.
_OPENING_PX = 9
#: Width of the ring outside the dots' hull whose dark end (10th percentile) is the surroundings' level (dot
#: spacings).
_RING_SPACINGS = 3.0
#: Least difference (grey levels, 0–255) between the folds (dots' 10th percentile) and the surroundings.
_MIN_CONTRAST = 8.0
#: A region more than this many times the dots' hull area is taken as a leak (no region in that frame).
_MAX_AREA_RATIO = 4.0


def _spacing_px(uv: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    if len(uv) < 3:
        return 10.0
    distance, _ = cKDTree(uv).query(uv, k=2)
    return float(np.median(distance[:, 1]))


def fold_regions(frames: np.ndarray, dots_uv_px: np.ndarray) -> np.ndarray:
    """Visible fold region (both folds) of every frame.

    Parameters
    ----------
    frames : ndarray of shape (F, H, W) or (F, H, W, 3)
        The video (grey or RGB, any numeric type; see :func:`vocalgrid.toolkit.segmentation.frame.to_grey`).
    dots_uv_px : ndarray of shape (F, N, 2)
        Pixel positions (column, row) of the dots that were triangulated on the folds; NaN = none.

    Returns
    -------
    ndarray of bool, shape (F, H, W)
        Fold pixels; a frame without a trustworthy region is all False.
    """
    frames = np.asarray(frames)
    dots = np.asarray(dots_uv_px, dtype=float)
    n_frames = frames.shape[0]
    if dots.shape[0] != n_frames or dots.shape[-1] != 2:
        raise ValueError(f"dots_uv_px must have shape ({n_frames}, N, 2), got {dots.shape}")
    height, width = frames.shape[1:3]
    out = np.zeros((n_frames, height, width), bool)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_OPENING_PX, _OPENING_PX))
    for f in range(n_frames):
        uv = dots[f].reshape(-1, 2)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)]
        if len(uv) < 6:
            continue
        grey = to_grey(frames[f])
        base = cv2.GaussianBlur(cv2.morphologyEx(grey, cv2.MORPH_OPEN, disc), (5, 5), 0)
        spacing = _spacing_px(uv)
        hull = cv2.convexHull(uv.astype(np.float32)).astype(np.int32)
        inside = np.zeros((height, width), np.uint8)
        cv2.fillConvexPoly(inside, hull, 1)
        ring_px = int(round(_RING_SPACINGS * spacing)) | 1
        grown = cv2.dilate(
            inside, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
        )
        ring = (grown > 0) & (inside == 0)
        if not ring.any():
            continue
        fold_level = float(
            np.percentile(base[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)], 10)
        )
        wall_level = float(np.percentile(base[ring], 10))
        if fold_level - wall_level < _MIN_CONTRAST:
            continue
        threshold = 0.5 * (fold_level + wall_level)
        bright = (base > threshold).astype(np.uint8)
        count, components = cv2.connectedComponents(bright, connectivity=4)
        if count < 2:
            continue
        seeds = components[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        labels, hits = np.unique(seeds[seeds > 0], return_counts=True)
        keep = labels[hits >= max(3, 0.05 * len(uv))]
        if not len(keep):
            continue
        region = np.isin(components, keep)
        if region.sum() > _MAX_AREA_RATIO * max(int(inside.sum()), 1):
            continue
        out[f] = region
    return out
