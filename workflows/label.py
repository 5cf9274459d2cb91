"""Label one video file: read it, find its rig, run the labelling pipeline, write the labels file.

:func:`label_file` is what ``vocalgrid label`` runs (the CLI only parses options and prints). The input is
anything :func:`vocalgrid.datasets.video.open_video` reads: a sequence ``.h5`` (its stored rig is used unless
one is given), an ``.avi`` / ``.mp4``, a folder of PNG frames, or one image file (a one-frame video). The
output is ``.json`` (the HLE layout) or ``.h5`` (our labels layout).

The video is read lazily and labelled in chunks (:func:`vocalgrid.toolkit.tracking.label_video_stream`);
the ``.h5`` output is written chunk by chunk, so memory stays bounded whatever the length (the dot
positions, 16 bytes per dot ≈ 4 KB per frame, are the only part that grows). A ``.json`` output goes
through a temporary labels file and is then encoded a chunk of frames at a time
(:func:`vocalgrid.datasets.labels.write_hle_labels_from_file`); the JSON text itself is large (≈ 40 kB per
frame for 18 × 18 beams).
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.labelling import corrected_rig
from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence
from vocalgrid.toolkit.tracking import Anchor

from .rigs import as_rig, resolve_rig

__all__ = ["LabelSummary", "as_rig", "label_file", "input_kind", "resolve_rig", "OUTPUT_SUFFIXES"]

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
    #: the grid index's calibrated confidence: the share of exact indices among moved-rig renders labelled
    #: with that raw offset confidence (:mod:`vocalgrid.toolkit.labelling.confidence`); 1 with an anchor
    index_confidence: float
    offset_margin: float
    shape_confidence: float
    equivalent_offsets: list[list[int]]
    lpu_correction_deg: float
    median_depth_mm: float
    seconds: dict[str, float] = field(default_factory=dict)
    frames_per_s: float = math.nan
    #: the recording's frame rate (Hz), and where it came from
    #: (:class:`vocalgrid.datasets.frame_rate.FrameRate`)
    fps: float = math.nan
    fps_source: str = ""
    fps_note: str = ""
    #: the one-line note where the given fps overrides another rate the input states, else None
    fps_overridden: str | None = None
    #: the user's anchor that fixed the grid index ("" when the labeller chose it)
    anchor: str = ""
    #: the offsets weighed for the labelled frame: [dx, dy, likelihood share, median depth mm, glottis length
    #: mm], dx, dy the step from the chosen offset (grid columns, rows), best first; empty when there was no
    #: contest. The glottis length is the midline of the most open frame seen at that depth (px · depth /
    #: focal length; NaN where no midline was found)
    offset_candidates: list[list[float]] = field(default_factory=list)
    #: the LPU correction in the words of what moves, and the labelled frame's median epipolar residual with
    #: the rig as given and as corrected (px) (:func:`vocalgrid.workflows.rig_fit.what_moved`); NaN without
    #: one
    lpu_roll_deg: float = math.nan
    lpu_tilt_deg: float = math.nan
    lpu_shift_px: float = math.nan
    residual_before_px: float = math.nan
    residual_after_px: float = math.nan
    #: the label report's ``report.md`` (:mod:`vocalgrid.workflows.label_report`), "" when none was asked for
    report: str = ""

    def as_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def _glottis_length_px(area_px: np.ndarray, midline_px: np.ndarray) -> float:
    """Length (px) of the glottal midline in the most open frame (NaN when none was found)."""
    if not len(area_px) or not np.isfinite(area_px).any():
        return math.nan
    ends = np.asarray(midline_px[int(np.nanargmax(area_px))], float)
    return float(np.linalg.norm(ends[1] - ends[0])) if np.all(np.isfinite(ends)) else math.nan


def input_kind(input_path: os.PathLike[str] | str) -> str:
    """What ``vocalgrid label``'s input is called in messages: "the input sequence" (``.h5``) or "the input
    video"."""
    return "the input sequence" if Path(input_path).suffix.lower() in (".h5", ".hdf5") else "the input video"


def label_file(
    input_path: os.PathLike[str] | str,
    out_path: os.PathLike[str] | str,
    *,
    rig: Rig | None = None,
    rig_source: str | None = None,
    method: str = "ours",
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    min_confidence: float | None = None,
    keyframe_every: int | None = None,
    workers: int | None = None,
    fps: float | None = None,
    anchor: Anchor | None = None,
    report: os.PathLike[str] | str | None = None,
) -> LabelSummary:
    """Label every laser dot of the video at ``input_path`` and write the labels to ``out_path``.

    Parameters
    ----------
    input_path : path
        Sequence ``.h5``, ``.avi`` / ``.mp4``, folder of PNG frames, or one image file.
    out_path : path
        ``.json`` (HLE layout) or ``.h5`` (our layout).
    rig : Rig, preset name or rig file path, optional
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
    depth_range_mm : (near, far), optional
        Camera depths (z, mm) the tissue lies at, when known; it narrows the labeller's search and can decide
        a global grid offset that the frame alone leaves ambiguous.
    min_confidence : float, optional
        Least confidence of the global grid offset (0–1) to label at all; below it the run stops with an
        "ambiguous grid offset" error. Default: the best offset is taken where no frame gives a sure one, and
        its low confidence stored and reported (the summary's ``index_confidence``: "index uncertain").
    keyframe_every : int, optional
        A full dot detection every this many frames, the dots followed between (default
        :data:`vocalgrid.toolkit.tracking.pipeline.DEFAULT_KEYFRAME_EVERY`; 1 = every frame in full).
    workers : int, optional
        Worker processes for the frames (default: the usable cores; 1 = everything in this process). The
        labels do not depend on it.
    fps : float, optional
        The recording's frame rate (Hz), stored with the labels; it wins over the rate the input states
        (:mod:`vocalgrid.datasets.frame_rate`). Where neither says, 4000 is assumed (and said in the summary)
        and nothing is stored, so the labels' readers assume it too.
    anchor : Anchor, optional
        The user's word on the grid index: the dot nearest a pixel (of a frame) is a given beam
        (:class:`vocalgrid.toolkit.tracking.Anchor`); it fixes the index, confidence 1.
    report : path, optional
        A folder to write the label report to (:func:`vocalgrid.workflows.label_report.write_label_report`:
        ``report.md``, the labelled frame with its labels drawn, the reliability diagram of the index
        confidence); created if missing.

    Returns
    -------
    LabelSummary
        What was done, in plain numbers: frames, dots detected and labelled per frame, the mean reprojection
        error (px), the confidence of the grid index, the rig's source, the frame rate and the seconds per
        stage (``dataclasses.asdict`` gives a JSON-ready dict).

    Raises
    ------
    ValueError
        For an unknown output kind, a rig that does not fit the video, or an ambiguous global grid offset
        (the labeller says so rather than guessing).
    RigNotFoundError
        When no rig is given, the video stores none and no HLE calibration lies beside it.

    Examples
    --------
    A synthetic sequence file (it stores its rig), labelled into our ``.h5`` layout:

    >>> from vocalgrid.datasets import write_sequence
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> _ = write_sequence("video.h5", vg.Sequence(frames=video.frames, fps=video.fps, rig=rig))
    >>> summary = vg.label_file("video.h5", "labels.h5", workers=1)
    >>> summary.frames, summary.out
    (4, 'labels.h5')
    >>> vg.read_labels("labels.h5").tracks.uv_px.shape
    (4, 18, 18, 2)
    """
    from vocalgrid.datasets import provenance
    from vocalgrid.datasets.files import check_output_file, refuse_input_as_output
    from vocalgrid.datasets.fingerprint import frames_fingerprint
    from vocalgrid.datasets.frame_rate import check_fps, resolve_frame_rate
    from vocalgrid.datasets.labels import LabelsWriter, write_hle_labels_from_file
    from vocalgrid.datasets.video import open_video
    from vocalgrid.toolkit.tracking import label_video_stream
    from vocalgrid.workflows.rig_fit import what_moved

    input_path, out_path = Path(input_path), Path(out_path)
    if rig is not None and not isinstance(rig, Rig):
        rig_source = rig_source or str(rig)
        rig = as_rig(rig)
    if fps is not None:
        fps = check_fps(fps)  # a bad rate is refused before any work
    suffix = out_path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise ValueError(f"the output must end in .json (HLE layout) or .h5 (our layout), got {out_path}")
    from vocalgrid.datasets.hle_dataset import files_read_beside

    # labels written over the video, the HLE labels JSON its rate is read from or the calibration found beside
    # it would lose it
    refuse_input_as_output(
        out_path,
        [(input_kind(input_path), input_path), *files_read_beside(input_path, rig_given=rig is not None)],
    )
    check_output_file(out_path)  # a bad --out is refused before any work
    if report is not None:
        from .label_report import check_report_folder

        check_report_folder(report)  # before any work
    started = time.perf_counter()
    video = open_video(input_path, lazy=True)
    try:
        frame_rate, overridden = resolve_frame_rate(video.fps, video.fps_note, fps)
        frames = video.frames
        n_frames = len(frames)
        rig, rig_source = resolve_rig(input_path, video.rig, frames.shape[1:], rig, rig_source)
        if progress is not None:
            progress("reading", n_frames, n_frames)
        record = provenance(seed=seed, extra={"method": method, "video": str(input_path)})
        fingerprint = frames_fingerprint(frames)  # which video the labels belong to (16 frames read)
        with contextlib.ExitStack() as stack:
            if suffix == ".json":
                # the labels go to a temporary labels file first; the JSON is then written from it chunk by
                # chunk
                folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="vocalgrid-label-")))
                labels_path = folder / "labels.h5"
            else:
                labels_path = out_path
            writer = stack.enter_context(
                LabelsWriter(
                    labels_path,
                    rig=rig,
                    n_frames=n_frames,
                    method=method,
                    fps=frame_rate.stated,
                    provenance_record=record,
                    frames_fingerprint=fingerprint,
                )
            )
            result = label_video_stream(
                frames,
                rig,
                writer,
                method=method,
                rng=seed,
                progress=progress,
                depth_range_mm=depth_range_mm,
                min_confidence=min_confidence,
                anchor=anchor,
                workers=workers,
                **({} if keyframe_every is None else {"keyframe_every": int(keyframe_every)}),
            )
            write_started = time.perf_counter()
            index_confidence = (
                1.0 if anchor is not None else calibrated_index_confidence(result.offset_confidence)
            )
            correction = result.lpu_correction_rad
            writer.close(
                start_frame=result.start_frame,
                roi_mask=result.roi_mask,
                threshold=result.threshold,
                closed_frame=result.closed_frame,
                corrected_rig=corrected_rig(rig, correction) if any(correction) else None,
                lpu_correction_rad=correction,
                offset_confidence=result.offset_confidence,
                offset_margin=result.offset_margin,
                shape_confidence=result.shape_confidence,
                index_confidence=index_confidence,
            )
            if suffix == ".json":
                write_hle_labels_from_file(
                    out_path, labels_path, fps=frame_rate.stated, frames_fingerprint=fingerprint
                )
            seconds = dict(result.seconds)
            seconds["writing"] += time.perf_counter() - write_started
        per_frame, detected = result.labelled_per_frame, result.dots_per_frame
        start_frame, mean_residual = result.start_frame, result.mean_residual_px()
        area_max, spacing = result.area_px.max(), result.spacing_px
        median_depth, confidence = result.median_depth_mm(), result.offset_confidence
        margin = result.offset_margin
        shape_confidence, equivalent = result.shape_confidence, result.equivalent_offsets
        glottis_px = _glottis_length_px(result.area_px, result.midline_px)
        focal = 0.5 * (rig.camera.fx_px + rig.camera.fy_px)
        candidates = [[*c, glottis_px * c[3] / focal] for c in result.offset_candidates]
        correction_deg = math.degrees(float(np.linalg.norm(result.lpu_correction_rad)))
        moved = what_moved(rig, result) if any(result.lpu_correction_rad) else {}
        if report is not None:  # the labelled frame and its labels, for the report's picture
            start_image = np.asarray(frames[int(start_frame)])
            start_uv, start_beam = np.asarray(result.start_uv_px, float), np.asarray(result.start_beam_index)
    finally:
        if hasattr(video.frames, "close"):
            video.frames.close()
    elapsed = time.perf_counter() - started
    summary = LabelSummary(
        video=str(input_path),
        out=str(out_path),
        frames=n_frames,
        method=method,
        rig_source=rig_source or "given",
        labelled_frame=int(start_frame),
        dots_detected_per_frame_mean=float(detected.mean()),
        dots_labelled_per_frame_mean=float(per_frame.mean()),
        dots_labelled_per_frame_min=int(per_frame.min()),
        dots_labelled_per_frame_max=int(per_frame.max()),
        labelled_share_of_detections=float(per_frame.sum() / max(detected.sum(), 1)),
        mean_reprojection_error_px=float(mean_residual),
        glottal_area_px_max=float(area_max),
        spacing_px=float(spacing),
        offset_confidence=float(confidence),
        index_confidence=float(index_confidence),
        shape_confidence=float(shape_confidence),
        equivalent_offsets=[list(o) for o in equivalent],
        offset_candidates=candidates,
        offset_margin=float(margin),
        lpu_correction_deg=correction_deg,
        median_depth_mm=median_depth,
        seconds={**seconds, "total": elapsed},
        frames_per_s=n_frames / elapsed,
        **moved,
        anchor=""
        if anchor is None
        else (f"frame {anchor.frame}: " if anchor.frame is not None else "")
        + f"the dot nearest ({anchor.uv_px[0]:g}, {anchor.uv_px[1]:g}) px is beam ({anchor.beam[0]}, "
          f"{anchor.beam[1]})",
        fps=frame_rate.fps,
        fps_source=frame_rate.source,
        fps_note=frame_rate.note,
        fps_overridden=overridden,
    )
    if report is None:
        return summary
    from dataclasses import replace

    from .label_report import write_label_report

    written = write_label_report(
        report,
        summary,
        frame=start_image,
        uv_px=start_uv,
        beam_index=start_beam,
        grid_shape=rig.grid_shape,
        min_confidence=0.5 if min_confidence is None else min_confidence,
    )
    return replace(summary, report=str(written.markdown))
