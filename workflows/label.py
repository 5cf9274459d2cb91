"""Label one video file: read it, find its rig, run the labelling pipeline, write the labels file.

:func:`label_file` is what ``vocalgrid label`` runs (the CLI only parses options and prints). The input is
anything :func:`vocalgrid.datasets.video.open_video` reads: a sequence ``.h5`` (its stored rig is used unless
one is given), an ``.avi`` / ``.mp4``, a folder of PNG frames, or one image file (a one-frame video). The
output is ``.json`` (the HLE layout) or ``.h5`` (our labels layout).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vocalgrid.toolkit.geometry import Rig

__all__ = ["LabelSummary", "label_file", "resolve_rig", "OUTPUT_SUFFIXES"]

#: Output kinds: the HLE JSON layout and our labels HDF5 layout.
OUTPUT_SUFFIXES = (".json", ".h5")


@dataclass(frozen=True)
class LabelSummary:
    """What :func:`label_file` did, in plain numbers (``asdict`` gives a JSON-ready dict)."""

    video: str
    out: str
    frames: int
    method: str
    rig_source: str
    labelled_frame: int
    dots_detected_per_frame_mean: float
    dots_labelled_per_frame_mean: float
    dots_labelled_per_frame_min: int
    dots_labelled_per_frame_max: int
    labelled_share_of_detections: float
    mean_reprojection_error_px: float
    glottal_area_px_max: float
    spacing_px: float
    offset_confidence: float
    offset_margin: float
    median_depth_mm: float
    seconds: dict[str, float] = field(default_factory=dict)
    frames_per_s: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def resolve_rig(input_path: Path, video_rig: Rig | None, image_shape: tuple[int, int], rig: Rig | None = None,
                rig_source: str | None = None) -> tuple[Rig, str]:
    """The rig to label with: the given one, else the one stored with the video, else the HLE calibration
    pair found beside the video (its folder or the two above).

    Raises ``ValueError`` when the given rig's grid differs from the stored one, and
    :class:`~vocalgrid.datasets.hle_dataset.RigNotFoundError` when there is no rig at all.
    """
    if rig is not None:
        if video_rig is not None and video_rig.grid_shape != rig.grid_shape:
            raise ValueError(
                f"rig/grid mismatch: {input_path} was recorded with a {video_rig.grid_shape[0]}x{video_rig.grid_shape[1]} "
                f"grid but the given rig has {rig.grid_shape[0]}x{rig.grid_shape[1]}"
            )
        return rig, rig_source or "given"
    if video_rig is not None:
        return video_rig, f"stored in {input_path}"
    from vocalgrid.datasets.hle_dataset import rig_beside

    return rig_beside(input_path, image_shape)


def label_file(
    input_path: os.PathLike[str] | str,
    out_path: os.PathLike[str] | str,
    *,
    rig: Rig | None = None,
    rig_source: str | None = None,
    method: str = "ours",
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> LabelSummary:
    """Label every laser dot of the video at ``input_path`` and write the labels to ``out_path``.

    Parameters
    ----------
    input_path : path
        Sequence ``.h5``, ``.avi`` / ``.mp4``, folder of PNG frames, or one image file.
    out_path : path
        ``.json`` (HLE layout) or ``.h5`` (our layout).
    rig : Rig, optional
        The camera + LPU; default: the video's stored rig, else the HLE calibration beside the video.
    rig_source : str, optional
        Where ``rig`` came from, for the summary.
    method : {"ours", "rhc", "ga", "ms"}
        Labeller of the most-closed frame.
    seed : int
        Seed of the GA / RHC labellers.
    progress : callable, optional
        ``progress(stage, done, total)`` (stages ``"reading"``, ``"segmentation"``, ``"detection"``,
        ``"tracking"``).

    Raises
    ------
    ValueError
        For an unknown output kind, a rig that does not fit the video, or an ambiguous global grid offset
        (the labeller says so rather than guessing).
    RigNotFoundError
        When no rig is given, the video stores none and no HLE calibration lies beside it.
    """
    from vocalgrid.datasets import provenance
    from vocalgrid.datasets.labels import write_hle_labels, write_labels
    from vocalgrid.datasets.video import open_video
    from vocalgrid.toolkit.tracking import label_video

    input_path, out_path = Path(input_path), Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise ValueError(f"the output must end in .json (HLE layout) or .h5 (our layout), got {out_path}")
    started = time.perf_counter()
    reading = None if progress is None else (lambda done, total: progress("reading", done, total))
    video = open_video(input_path, progress=reading)
    rig, rig_source = resolve_rig(input_path, video.rig, video.frames.shape[1:], rig, rig_source)
    result = label_video(video.frames, rig, method=method, rng=seed, progress=progress)
    tracks, segmentation = result.tracks, result.segmentation
    record = provenance(seed=seed, extra={"method": method, "video": str(input_path)})
    if suffix == ".json":
        write_hle_labels(out_path, tracks, segmentation, fps=video.fps)
    else:
        write_labels(out_path, rig=rig, tracks=tracks, segmentation=segmentation, method=method, fps=video.fps, provenance_record=record)
    per_frame = tracks.labelled_per_frame()
    detected = np.array([len(d) for d in result.dots])
    elapsed = time.perf_counter() - started
    depth = result.start_xyz_mm[:, 2] if result.start_xyz_mm is not None else np.zeros(0)
    depth = depth[np.isfinite(depth)]
    return LabelSummary(
        video=str(input_path),
        out=str(out_path),
        frames=len(video.frames),
        method=method,
        rig_source=rig_source or "given",
        labelled_frame=int(tracks.start_frame),
        dots_detected_per_frame_mean=float(detected.mean()),
        dots_labelled_per_frame_mean=float(per_frame.mean()),
        dots_labelled_per_frame_min=int(per_frame.min()),
        dots_labelled_per_frame_max=int(per_frame.max()),
        labelled_share_of_detections=float(per_frame.sum() / max(detected.sum(), 1)),
        mean_reprojection_error_px=float(tracks.mean_residual_px()),
        glottal_area_px_max=float(segmentation.area_px.max()),
        spacing_px=float(result.spacing_px),
        offset_confidence=float(result.offset_confidence),
        offset_margin=float(result.offset_margin),
        median_depth_mm=float(np.median(depth)) if depth.size else math.nan,
        seconds={**result.seconds, "total": elapsed},
        frames_per_s=len(video.frames) / elapsed,
    )
