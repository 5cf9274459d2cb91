"""Dot-detection metrics: precision, recall and F1 at pixel tolerances, and localisation error.

Detections are matched one-to-one to the true dots (``gt/beam_uv_px``, NaN where not visible) by an
optimal assignment that minimises the total distance among pairs closer than the tolerance, so a
detection never counts for two true dots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from vocalgrid.toolkit.checks import finite_points

__all__ = ["DetectionScore", "match_detections", "score_detections", "score_detections_video"]


@dataclass(frozen=True)
class DetectionScore:
    """Detection quality at one tolerance.

    Attributes
    ----------
    tolerance_px : float
        Largest distance (px) at which a detection counts as finding a true dot.
    n_true, n_detected, n_matched : int
        True dots, detections, and one-to-one matches within the tolerance.
    precision, recall, f1 : float
        ``matched / detected``, ``matched / true`` and their harmonic mean (NaN when undefined: no
        detections / no true dots).
    mean_error_px, median_error_px, rms_error_px : float
        Localisation error of the matched detections (px); NaN without matches.
    """

    tolerance_px: float
    n_true: int
    n_detected: int
    n_matched: int
    precision: float
    recall: float
    f1: float
    mean_error_px: float
    median_error_px: float
    rms_error_px: float

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def match_detections(
    detected_uv_px: np.ndarray, true_uv_px: np.ndarray, *, tolerance_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-to-one matches between detections and true dots within ``tolerance_px``.

    Parameters
    ----------
    detected_uv_px : (M, 2) array
        Detected centres (rows with NaN are ignored).
    true_uv_px : (..., 2) array
        True dot positions, e.g. one frame of ``gt/beam_uv_px`` (X, Y, 2); NaN rows are not visible.
    tolerance_px : float
        Largest matching distance (px, > 0).

    Returns
    -------
    detected_index, true_index : (K,) int arrays
        Indices into the finite rows of each input (in their original order).
    distance_px : (K,) float array
        Distance of each match.
    """
    if not tolerance_px > 0:
        raise ValueError(f"tolerance_px must be positive, got {tolerance_px!r}")
    det = finite_points(detected_uv_px, "detected_uv_px")
    true = finite_points(true_uv_px, "true_uv_px")
    empty = (np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    if len(det) == 0 or len(true) == 0:
        return empty
    pairs = cKDTree(det).sparse_distance_matrix(cKDTree(true), tolerance_px, output_type="coo_matrix")
    if pairs.nnz == 0:
        return empty
    # assignment restricted to candidate pairs: solve per connected block via a dense matrix of the candidates
    rows_u, row_inv = np.unique(pairs.row, return_inverse=True)
    cols_u, col_inv = np.unique(pairs.col, return_inverse=True)
    big = tolerance_px * 1e3 + 1.0
    cost = np.full((len(rows_u), len(cols_u)), big)
    cost[row_inv, col_inv] = pairs.data
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] < big
    return rows_u[r[ok]], cols_u[c[ok]], cost[r[ok], c[ok]]


def _score(n_true: int, n_detected: int, distances: np.ndarray, tolerance_px: float) -> DetectionScore:
    matched = len(distances)
    precision = matched / n_detected if n_detected else float("nan")
    recall = matched / n_true if n_true else float("nan")
    f1 = (
        2 * precision * recall / (precision + recall)
        if n_detected and n_true and (precision + recall) > 0
        else (0.0 if n_detected and n_true else float("nan"))
    )
    has = matched > 0
    return DetectionScore(
        tolerance_px=float(tolerance_px),
        n_true=int(n_true),
        n_detected=int(n_detected),
        n_matched=int(matched),
        precision=float(precision),
        recall=float(recall),
        f1=float(f1),
        mean_error_px=float(distances.mean()) if has else float("nan"),
        median_error_px=float(np.median(distances)) if has else float("nan"),
        rms_error_px=float(np.sqrt(np.mean(distances**2))) if has else float("nan"),
    )


def score_detections(
    detected_uv_px: np.ndarray, true_uv_px: np.ndarray, *, tolerance_px: float = 2.0
) -> DetectionScore:
    """Precision, recall, F1 and localisation error of one frame's detections.

    Parameters
    ----------
    detected_uv_px : (M, 2) array
        Detected dot centres (px).
    true_uv_px : (..., 2) array
        True dot positions (px), NaN where not visible (e.g. ``gt/beam_uv_px[f]`` of shape (X, Y, 2)).
    tolerance_px : float
        Matching tolerance (px).

    Returns
    -------
    DetectionScore
    """
    det = finite_points(detected_uv_px, "detected_uv_px")
    true = finite_points(true_uv_px, "true_uv_px")
    _, _, distance = match_detections(det, true, tolerance_px=tolerance_px)
    return _score(len(true), len(det), distance, tolerance_px)


def score_detections_video(
    detected_uv_px: Sequence[np.ndarray],
    true_uv_px: np.ndarray,
    *,
    tolerances_px: Sequence[float] = (1.0, 2.0),
) -> dict[float, DetectionScore]:
    """Scores pooled over all frames (micro-averaged: counts and errors summed over frames).

    Parameters
    ----------
    detected_uv_px : sequence of F (M_f, 2) arrays
        Detections per frame.
    true_uv_px : (F, ..., 2) array
        True dot positions per frame (NaN where not visible).
    tolerances_px : sequence of float
        Tolerances to score at.

    Returns
    -------
    dict mapping each tolerance to its DetectionScore
    """
    true_uv_px = np.asarray(true_uv_px, dtype=float)
    if len(detected_uv_px) != len(true_uv_px):
        raise ValueError(
            f"need one detection array per frame: {len(detected_uv_px)} vs {len(true_uv_px)} frames of truth"
        )
    result = {}
    for tolerance in tolerances_px:
        n_true = n_det = 0
        distances = []
        for det, true in zip(detected_uv_px, true_uv_px):
            det, true = finite_points(det, "detected_uv_px"), finite_points(true, "true_uv_px")
            n_true += len(true)
            n_det += len(det)
            distances.append(match_detections(det, true, tolerance_px=tolerance)[2])
        result[float(tolerance)] = _score(
            n_true, n_det, np.concatenate(distances) if distances else np.zeros(0), tolerance
        )
    return result
