"""Score glottis segmentation and laser-dot detection on simulated sequences (the runner; metrics are in
:mod:`vocalgrid.toolkit.evaluation.detection` and :mod:`~vocalgrid.toolkit.evaluation.segmentation`)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.toolkit.detection import detect_dots, estimate_dot_spacing_px
from vocalgrid.toolkit.evaluation.detection import DetectionScore, score_detections_video
from vocalgrid.toolkit.evaluation.segmentation import SegmentationScore, score_segmentation
from vocalgrid.toolkit.segmentation import segment_glottis

__all__ = ["DetectionRun", "evaluate_detection"]


@dataclass(frozen=True)
class DetectionRun:
    """Scores of one sequence: detection at each tolerance (px) and the glottis segmentation."""

    path: Path
    n_frames: int
    spacing_px: float
    detection: dict[float, DetectionScore]
    segmentation: SegmentationScore


def evaluate_detection(
    paths: Sequence[os.PathLike[str] | str],
    *,
    frames: int | None = None,
    tolerances_px: Sequence[float] = (1.0, 2.0),
    progress: Callable[[int, int], None] | None = None,
) -> list[DetectionRun]:
    """Segment the glottis and detect the dots of each sequence exactly as ``vocalgrid label`` does
    (spacing estimated from the frames, glottis masks excluded from detection) and score both against
    ``gt/beam_uv_px`` and ``gt/labels``. ``frames`` limits each sequence to its first frames."""
    runs = []
    for k, path in enumerate(paths):
        with SequenceFile(path) as seq:
            if not seq.has_truth:
                raise ValueError(f"{path}: holds no ground truth to score against")
            n = seq.n_frames if frames is None else min(frames, seq.n_frames)
            video = seq.frames(0, n)
            true_uv = seq.truth("beam_uv_px", slice(0, n))
            glottis = seq.truth("labels", slice(0, n)) == LABEL_CODES["glottis"]
        estimates = [estimate_dot_spacing_px(video[i]) for i in sorted({0, n // 2, n - 1})]
        if not np.isfinite(estimates).any():
            raise ValueError(
                f"{path}: no lattice of laser dots found in frames {sorted({0, n // 2, n - 1})}; nothing to "
                "score"
            )
        spacing = float(np.nanmedian(estimates))
        segmentation = segment_glottis(video, spacing_px=spacing)
        detections = [
            detect_dots(frame, exclude_mask=mask, spacing_px=spacing).uv_px
            for frame, mask in zip(video, segmentation.masks)
        ]
        runs.append(
            DetectionRun(
                path=Path(path),
                n_frames=n,
                spacing_px=spacing,
                detection=score_detections_video(detections, true_uv, tolerances_px=tolerances_px),
                segmentation=score_segmentation(segmentation.masks, glottis),
            )
        )
        if progress is not None:
            progress(k + 1, len(paths))
    return runs
