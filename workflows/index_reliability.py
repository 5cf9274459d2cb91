"""How often the labeller's grid index is right, and whether its confidence says so: moved-rig renders
labelled with their published rig, scored against the truth.

:func:`score_sequence` labels one sequence file (a simulated recording with truth, e.g. of the
``invivo-moved`` spec, whose rig moved against the one it gives the user) as ``vocalgrid label`` does and
records whether the grid index came out exact, how sure the labeller said it was, the grid error (L1) and
the coverage. :func:`summarise` turns such records into the figures of issue 23: the share of videos with
the exact index, refused, and confidently wrong; L1 and coverage of the labelled ones; the reliability
diagram of the index confidence and its expected calibration error (ECE); :func:`reliability_diagram_data`
writes that diagram as the package's data file, :func:`shipped_reliability_diagram` reads it back (the
label report draws it). :func:`fit_platt` fits the
map from the labeller's raw confidence to the share of exact indices that
:mod:`vocalgrid.toolkit.labelling.confidence` ships (:func:`fit_isotonic`, a step function, for comparison).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "score_sequence",
    "summarise",
    "confidence_bin",
    "reliability_bins",
    "expected_calibration_error",
    "fit_isotonic",
    "fit_platt",
    "EXACT_SHARE",
    "SURE",
    "ReliabilityDiagram",
    "reliability_diagram_data",
    "shipped_reliability_diagram",
]

#: A video's index is exact when at least this share of its labelled dots carry their true beam.
EXACT_SHARE = 0.99
#: "Confidently wrong": an index that is not exact although its confidence is at least this.
SURE = 0.9


def score_sequence(path: os.PathLike[str] | str, *, workers: int | None = 1) -> dict[str, Any]:
    """Label the sequence at ``path`` with its (published) rig and score the start frame's grid index and
    every frame's coverage against the truth. Returns a JSON-ready record (``refused`` True with the reason
    when the labeller refused)."""
    from scipy.spatial import cKDTree

    from vocalgrid.datasets.sequence import SequenceFile
    from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence
    from vocalgrid.toolkit.tracking import label_video

    with SequenceFile(path) as stored:
        frames = stored.frames(0, stored.n_frames)
        rig, change = stored.rig, stored.rig_perturbation
        true_uv, visible = stored.truth("beam_uv_px"), stored.truth("beam_visible")
    record: dict[str, Any] = {
        "file": str(path),
        "perturbation": change.to_dict() if change is not None else None,
    }
    try:
        result = label_video(frames, rig, workers=workers)
    except ValueError as error:
        return {**record, "refused": True, "reason": str(error)}
    start = result.tracks.start_frame
    ny = rig.grid_shape[1]
    uv = true_uv[start].reshape(-1, 2)
    beams = np.flatnonzero(visible[start].ravel() & np.isfinite(uv[:, 0]))
    distance, nearest = cKDTree(uv[beams]).query(result.dots[start].uv_px, distance_upper_bound=1.5)
    truth = np.where(np.isfinite(distance), beams[np.minimum(nearest, len(beams) - 1)], -1)
    matched = (result.start_beam_index >= 0) & (truth >= 0)
    label, true = result.start_beam_index[matched], truth[matched]
    l1 = np.abs(label // ny - true // ny) + np.abs(label % ny - true % ny)
    exact_share = float(np.mean(label == true)) if matched.any() else 0.0
    return {
        **record,
        "refused": False,
        "exact": exact_share >= EXACT_SHARE,
        "exact_share": exact_share,
        "l1": float(l1.mean()) if matched.any() else math.nan,
        "coverage": float((result.tracks.valid & visible).sum() / max(int(visible.sum()), 1)),
        "raw_confidence": float(result.offset_confidence),
        "shape_confidence": float(result.shape_confidence),
        "confidence": calibrated_index_confidence(result.offset_confidence),
        "lpu_correction_deg": math.degrees(float(np.linalg.norm(result.lpu_correction_rad))),
    }


def confidence_bin(confidence: np.ndarray | float, n_bins: int = 10) -> np.ndarray:
    """The bin (0 … ``n_bins`` − 1, equal width on [0, 1]) of each confidence: ``low ≤ c < high``, and 1.0 in
    the last bin."""
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    return np.clip(np.digitize(confidence, edges[1:-1]), 0, n_bins - 1)


def reliability_bins(confidence: np.ndarray, correct: np.ndarray, n_bins: int = 10) -> list[dict[str, float]]:
    """The reliability diagram: per confidence bin (:func:`confidence_bin`) its count, mean confidence and
    share correct (NaN for an empty bin)."""
    confidence, correct = np.asarray(confidence, float), np.asarray(correct, bool)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = confidence_bin(confidence, n_bins)
    bins = []
    for b in range(n_bins):
        inside = which == b
        bins.append({"low": float(edges[b]), "high": float(edges[b + 1]), "count": float(inside.sum()),
                     "mean_confidence": float(confidence[inside].mean()) if inside.any() else math.nan,
                     "share_exact": float(correct[inside].mean()) if inside.any() else math.nan})
    return bins


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, n_bins: int = 10) -> float:
    """Σ_bins (n_b / n) · |share correct − mean confidence| over the bins of :func:`reliability_bins`."""
    bins = [b for b in reliability_bins(confidence, correct, n_bins) if b["count"]]
    total = sum(b["count"] for b in bins)
    return (
        float(sum(b["count"] / total * abs(b["share_exact"] - b["mean_confidence"]) for b in bins))
        if total
        else math.nan
    )


def summarise(records: Iterable[dict[str, Any]], *, key: str = "confidence") -> dict[str, float]:
    """Issue 23's figures over scored videos (:func:`score_sequence`); ``key`` picks the confidence scored
    (``"confidence"``, the calibrated one, or ``"raw_confidence"``)."""
    records = list(records)
    labelled = [r for r in records if not r["refused"]]
    n = len(records)
    confidence = np.array([r[key] for r in labelled], float)
    exact = np.array([r["exact"] for r in labelled], bool)
    figures = {
        "videos": float(n),
        "exact_index_share": float(exact.sum() / n) if n else math.nan,
        "refused_share": float((n - len(labelled)) / n) if n else math.nan,
        "confidently_wrong_share": float(np.sum(~exact & (confidence >= SURE)) / n) if n else math.nan,
        "l1_labelled_mean": float(np.nanmean([r["l1"] for r in labelled])) if labelled else math.nan,
        "coverage_labelled_mean": float(np.mean([r["coverage"] for r in labelled])) if labelled else math.nan,
        "expected_calibration_error": expected_calibration_error(confidence, exact) if labelled else math.nan,
    }
    for b, row in enumerate(reliability_bins(confidence, exact)):
        figures[f"bin{b}_count"] = row["count"]
        figures[f"bin{b}_mean_confidence"] = row["mean_confidence"]
        figures[f"bin{b}_share_exact"] = row["share_exact"]
    return figures


def fit_isotonic(
    raw: np.ndarray, correct: np.ndarray, *, prior: float = 0.0, min_count: int = 1
) -> list[tuple[float, float, int]]:
    """The non-decreasing step function of ``raw`` confidence that fits ``correct`` best in least squares
    (pool-adjacent-violators), as ``(raw_from, share_correct, count)`` steps sorted by ``raw_from``; the first
    step starts at 0. A step of fewer than ``min_count`` videos joins the step before it (the first joins the
    next). With ``prior`` > 0 each step's share is ``(right + prior) / (count + 2·prior)``, which keeps a step
    of few videos off 0 and 1 (kept non-decreasing)."""
    order = np.argsort(np.asarray(raw, float), kind="stable")
    x, y = np.asarray(raw, float)[order], np.asarray(correct, float)[order]
    blocks: list[list[float]] = []  # [sum, count, first x]
    for xi, yi in zip(x, y):
        blocks.append([yi, 1.0, xi])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] >= blocks[-1][0] / blocks[-1][1]:
            total, count, _ = blocks.pop()
            blocks[-1][0] += total
            blocks[-1][1] += count
    k = 0
    while len(blocks) > 1 and k < len(blocks):
        if blocks[k][1] < min_count:
            into = k - 1 if k > 0 else 1
            blocks[into][0] += blocks[k][0]
            blocks[into][1] += blocks[k][1]
            blocks[into][2] = min(blocks[into][2], blocks[k][2])
            del blocks[k]
            k = max(k - 1, 0)
        else:
            k += 1
    steps, floor = [], 0.0
    for k, (total, count, first) in enumerate(blocks):
        floor = max(floor, (total + prior) / (count + 2.0 * prior))
        steps.append((0.0 if k == 0 else float(first), float(floor), int(count)))
    return steps


def fit_platt(raw: np.ndarray, correct: np.ndarray) -> tuple[float, float]:
    """``(a, b)`` of the logistic ``p = σ(a · logit(raw) + b)`` that fits ``correct`` best (maximum
    likelihood;
    :func:`vocalgrid.toolkit.labelling.confidence.calibrated_index_confidence` applies it)."""
    from scipy.optimize import minimize

    x = np.clip(np.asarray(raw, float), 1e-3, 1.0 - 1e-3)
    z, y = np.log(x / (1.0 - x)), np.asarray(correct, float)

    def loss(params: np.ndarray) -> float:
        logit = params[0] * z + params[1]
        return float(np.sum(np.logaddexp(0.0, logit) - y * logit))  # −log-likelihood

    a, b = minimize(loss, np.array([1.0, 0.0]), method="Nelder-Mead").x
    return float(a), float(b)


def write_records(records: list[dict[str, Any]], path: os.PathLike[str] | str) -> Path:
    """The records as JSON (for :func:`fit_isotonic` and the figures in BENCHMARKS.md)."""
    from vocalgrid.datasets.files import write_json

    return write_json(path, records)


#: The shipped reliability diagram of the calibrated index confidence (package data of
#: ``vocalgrid.workflows``).
RELIABILITY_DATA = "index_reliability.json"
_RELIABILITY_FORMAT = "1.0.0"


@dataclass(frozen=True)
class ReliabilityDiagram:
    """The reliability diagram of the calibrated index confidence on scored renders (:func:`summarise`).

    Attributes
    ----------
    source : str
        Which videos, labelled by which labeller, scored by which command.
    videos : int
        Scored videos (refused ones included; they have no confidence and sit in no bin).
    bins : list of dict
        Per confidence bin (equal width on [0, 1]): ``low``, ``high``, ``count`` (videos), ``mean_confidence``
        and ``share_exact`` (NaN for an empty bin).
    figures : dict
        The other figures of :func:`summarise` (``exact_index_share``, ``expected_calibration_error``, ...).
    calibration : (float, float)
        The ``(a, b)`` of the calibration the confidences were computed with.
    """

    source: str
    videos: int
    bins: list[dict[str, float]]
    figures: dict[str, float]
    calibration: tuple[float, float]


def reliability_diagram_data(
    records: Iterable[dict[str, Any]], *, source: str, command: str = ""
) -> dict[str, Any]:
    """The JSON-ready reliability diagram of scored videos (:func:`score_sequence` records, their calibrated
    ``confidence`` against ``exact``): what ``scripts/index_reliability.py summary --write-diagram-data``
    writes and :func:`shipped_reliability_diagram` reads. ``source`` says which videos and labeller,
    ``command`` what scored them."""
    from vocalgrid.toolkit.labelling.confidence import INDEX_CALIBRATION

    records = list(records)
    labelled = [r for r in records if not r["refused"]]
    bins = reliability_bins(
        np.array([r["confidence"] for r in labelled], float), np.array([r["exact"] for r in labelled], bool)
    )
    bins = [
        {**row, "low": round(row["low"], 6), "high": round(row["high"], 6), "count": int(row["count"])}
        for row in bins
    ]
    figures = {k: v for k, v in summarise(records).items() if not k.startswith("bin")}
    return {
        "format": "vocalgrid-index-reliability",
        "format_version": _RELIABILITY_FORMAT,
        "source": source,
        "command": command,
        "calibration": list(INDEX_CALIBRATION),
        "videos": len(records),
        "bins": bins,
        "figures": figures,
    }


def shipped_reliability_diagram() -> ReliabilityDiagram:
    """The reliability diagram shipped with the package (:data:`RELIABILITY_DATA`), as a
    :class:`ReliabilityDiagram`; it belongs to the calibration of
    :func:`vocalgrid.toolkit.labelling.confidence.calibrated_index_confidence`.

    Returns
    -------
    ReliabilityDiagram
        Source, video count, bins (``null`` in the file becomes NaN) and the other figures.
    """
    import json
    from importlib import resources

    data = json.loads((resources.files("vocalgrid.workflows") / RELIABILITY_DATA).read_text(encoding="utf-8"))

    def number(value: Any) -> float:
        return math.nan if value is None else float(value)

    bins = [{k: number(v) for k, v in row.items()} for row in data["bins"]]
    return ReliabilityDiagram(source=str(data["source"]), videos=int(data["videos"]), bins=bins,
                              figures={k: number(v) for k, v in data["figures"].items()},
                              calibration=(float(data["calibration"][0]), float(data["calibration"][1])))
