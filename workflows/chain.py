"""The whole chain on one simulated sequence — label → track → triangulate → reconstruct — scored at every
step against the sequence's ground truth. What ``vocalgrid demo`` runs and reports."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.datasets.labels import write_labels
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.toolkit.evaluation.detection import score_detections_video
from vocalgrid.toolkit.evaluation.labelling import score_labelling_video
from vocalgrid.toolkit.evaluation.segmentation import score_segmentation
from vocalgrid.toolkit.tracking import LabelledVideo, label_video

from .evaluate_reconstruction import evaluate_reconstruction
from .reconstruct import ReconstructResult, reconstruct

__all__ = ["CHAIN_STAGES", "ChainResult", "run_chain"]

#: The steps of :func:`run_chain`, in order (what its ``progress`` reports).
CHAIN_STAGES = ("label", "score labels", "reconstruct", "score surfaces")


@dataclass
class ChainResult:
    """Outputs, scores and stage timings (s) of :func:`run_chain`."""

    labelled: LabelledVideo
    reconstruction: ReconstructResult
    scores: dict[str, Any]
    seconds: dict[str, float] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)


def run_chain(
    sequence_path: os.PathLike[str] | str,
    out_dir: os.PathLike[str] | str,
    *,
    method: str = "ours",
    render_frames: list[int] | None = None,
    progress: Callable[[str], None] | None = None,
) -> ChainResult:
    """Label, track, triangulate and reconstruct a simulated sequence; score every step against its truth.

    Writes ``out_dir/labels.h5`` and ``out_dir/reconstruction/`` (surfaces, measurements, pictures).
    ``progress(stage)`` is called as each stage starts.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}

    def stage(name: str) -> float:
        if progress is not None:
            progress(name)
        return time.perf_counter()

    with SequenceFile(sequence_path) as seq:
        rig, fps = seq.rig, seq.fps
        frames = seq.frames()
        gt_uv = seq.truth("beam_uv_px")
        gt_glottis = seq.truth("labels") == LABEL_CODES["glottis"]

    tick = stage("label")
    labelled = label_video(frames, rig, method=method, rng=0)
    seconds.update({f"label/{k}": v for k, v in labelled.seconds.items()})
    labels_path = write_labels(
        out / "labels.h5",
        rig=rig,
        tracks=labelled.tracks,
        segmentation=labelled.segmentation,
        method=method,
        fps=fps,
    )
    seconds["label"] = time.perf_counter() - tick

    tick = stage("score labels")
    scores: dict[str, Any] = {
        "detection": {
            f"{tol:g}px": s.as_dict()
            for tol, s in score_detections_video([d.uv_px for d in labelled.dots], gt_uv).items()
        },
        "segmentation": score_segmentation(labelled.segmentation.masks, gt_glottis).as_dict(),
        "labelling": score_labelling_video(labelled, gt_uv),
    }
    valid = labelled.tracks.valid
    scores["triangulation"] = {
        "mean_residual_px": float(np.nanmean(np.where(valid, labelled.tracks.residual_px, np.nan))),
        "triangulated_per_frame": float(valid.sum(axis=(1, 2)).mean()),
    }
    seconds["score labels"] = time.perf_counter() - tick

    tick = stage("reconstruct")
    recon_dir = out / "reconstruction"
    result = reconstruct(sequence_path, recon_dir, labels=str(labels_path), render_frames=render_frames)
    seconds["reconstruct"] = time.perf_counter() - tick
    seconds["reconstruct/fit"] = result.fit_seconds

    tick = stage("score surfaces")
    scores["reconstruction"] = evaluate_reconstruction(recon_dir, sequence_path)
    seconds["score surfaces"] = time.perf_counter() - tick
    return ChainResult(
        labelled=labelled, reconstruction=result, scores=scores, seconds=seconds,
        paths={"labels": labels_path, "reconstruction": recon_dir},
    )
