"""Segmentation metrics: IoU and Dice of predicted masks against true masks (e.g. ``gt/labels == 1``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SegmentationScore", "score_segmentation", "mask_iou", "mask_dice"]


def _masks(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(predicted)
    t = np.asarray(truth)
    if p.shape != t.shape:
        raise ValueError(f"predicted and true masks must have the same shape, got {p.shape} and {t.shape}")
    if p.ndim < 2:
        raise ValueError(f"masks must be (H, W) or (F, H, W), got shape {p.shape}")
    return p.astype(bool), t.astype(bool)


def mask_iou(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two masks of the same shape (1.0 when both are empty).

    Parameters
    ----------
    predicted, truth : (H, W) or (F, H, W) array
        Masks ``mask[row, col]`` (or ``mask[f, row, col]``) of the same shape, at least 2-D; any non-zero
        value counts as inside. A video's pixels are pooled.

    Returns
    -------
    float
        ``|P∩T| / |P∪T|`` in 0–1.

    Raises
    ------
    ValueError
        When the shapes differ or the masks are not at least 2-D.
    """
    p, t = _masks(predicted, truth)
    union = np.count_nonzero(p | t)
    return 1.0 if union == 0 else np.count_nonzero(p & t) / union


def mask_dice(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Dice coefficient ``2|P∩T| / (|P| + |T|)`` (1.0 when both are empty).

    Parameters
    ----------
    predicted, truth : (H, W) or (F, H, W) array
        Masks ``mask[row, col]`` (or ``mask[f, row, col]``) of the same shape, at least 2-D; any non-zero
        value counts as inside. A video's pixels are pooled.

    Returns
    -------
    float
        The coefficient in 0–1.

    Raises
    ------
    ValueError
        When the shapes differ or the masks are not at least 2-D.
    """
    p, t = _masks(predicted, truth)
    total = np.count_nonzero(p) + np.count_nonzero(t)
    return 1.0 if total == 0 else 2.0 * np.count_nonzero(p & t) / total


@dataclass(frozen=True)
class SegmentationScore:
    """Segmentation quality over a video.

    Attributes
    ----------
    iou, dice : float
        Pooled over all frames (all pixels of the video counted together).
    mean_frame_iou, mean_frame_dice : float
        Means of the per-frame values over frames where the truth or the prediction is non-empty
        (NaN when there are none).
    frame_iou, frame_dice : (F,) float arrays
        Per-frame values (1.0 where both masks are empty).
    area_error_px : (F,) float array
        Predicted minus true area per frame (px).
    """

    iou: float
    dice: float
    mean_frame_iou: float
    mean_frame_dice: float
    frame_iou: np.ndarray
    frame_dice: np.ndarray
    area_error_px: np.ndarray

    def as_dict(self) -> dict[str, float]:
        return {
            "iou": self.iou,
            "dice": self.dice,
            "mean_frame_iou": self.mean_frame_iou,
            "mean_frame_dice": self.mean_frame_dice,
            "mean_abs_area_error_px": float(np.mean(np.abs(self.area_error_px)))
            if self.area_error_px.size
            else float("nan"),
        }


def score_segmentation(predicted: np.ndarray, truth: np.ndarray) -> SegmentationScore:
    """IoU and Dice of predicted glottis masks against the truth.

    Parameters
    ----------
    predicted, truth : (F, H, W) or (H, W) bool arrays
        Masks (e.g. :attr:`GlottisSegmentation.masks` and ``gt/labels == LABEL_CODES["glottis"]``).

    Returns
    -------
    SegmentationScore
        ``iou`` and ``dice`` pooled over all frames, their per-frame values ``frame_iou`` / ``frame_dice``
        (F,) and means, and ``area_error_px`` (F,): predicted minus true area (px).

    Raises
    ------
    ValueError
        When the masks' shapes differ or are not 2-D / 3-D.

    Examples
    --------
    >>> import numpy as np
    >>> import vocalgrid as vg
    >>> truth = np.zeros((2, 8, 8), bool)
    >>> truth[:, 2:6, 3:5] = True  # 8 px per frame
    >>> predicted = truth.copy()
    >>> predicted[1, 2, 3] = False  # one pixel missed in frame 1
    >>> score = vg.score_segmentation(predicted, truth)
    >>> float(score.iou), score.frame_iou.tolist(), score.area_error_px.tolist()
    (0.9375, [1.0, 0.875], [0.0, -1.0])
    >>> float(vg.score_segmentation(truth, truth).dice)  # the truth scores perfectly
    1.0
    """
    p, t = _masks(predicted, truth)
    if p.ndim == 2:
        p, t = p[None], t[None]
    p = p.reshape(p.shape[0], -1)
    t = t.reshape(t.shape[0], -1)
    inter = np.count_nonzero(p & t, axis=1).astype(float)
    union = np.count_nonzero(p | t, axis=1).astype(float)
    sizes = np.count_nonzero(p, axis=1) + np.count_nonzero(t, axis=1).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        frame_iou = np.where(union > 0, inter / np.where(union > 0, union, 1), 1.0)
        frame_dice = np.where(sizes > 0, 2 * inter / np.where(sizes > 0, sizes, 1), 1.0)
    nonempty = union > 0
    total_union, total_sizes = union.sum(), sizes.sum()
    return SegmentationScore(
        iou=float(inter.sum() / total_union) if total_union else 1.0,
        dice=float(2 * inter.sum() / total_sizes) if total_sizes else 1.0,
        mean_frame_iou=float(frame_iou[nonempty].mean()) if nonempty.any() else float("nan"),
        mean_frame_dice=float(frame_dice[nonempty].mean()) if nonempty.any() else float("nan"),
        frame_iou=frame_iou,
        frame_dice=frame_dice,
        area_error_px=(np.count_nonzero(p, axis=1) - np.count_nonzero(t, axis=1)).astype(float),
    )
