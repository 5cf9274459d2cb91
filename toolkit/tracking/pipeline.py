"""The whole labelling pipeline of a video: glottis segmentation → dot detection → labels of the most-closed
frame → tracking and triangulation of every frame."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vocalgrid.toolkit.detection import Dots, detect_dots, estimate_dot_spacing_px
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.segmentation import GlottisSegmentation, segment_glottis

from .rays import RayTable
from .tracker import Tracks, track_labels

__all__ = ["LabelledVideo", "label_video"]

logger = logging.getLogger(__name__)

#: A labelled frame whose labeller accepts fewer than this share of its dots does not fit the rig.
_MIN_LABELLED_SHARE = 0.2

#: A glottis mask that would remove more than this share of a frame's detections is not trusted: the
#: glottis is dark and shows (almost) no dots, so a mask over many dots is a segmentation failure.
_MAX_GLOTTIS_SHARE_OF_DOTS = 0.25


def _outside_glottis(dots: Dots, mask: np.ndarray) -> Dots:
    """The dots outside the glottis mask, unless the mask covers an implausible share of them."""
    if not len(dots) or not mask.any():
        return dots
    height, width = mask.shape
    iu = np.clip(np.round(dots.uv_px[:, 0]).astype(int), 0, width - 1)
    iv = np.clip(np.round(dots.uv_px[:, 1]).astype(int), 0, height - 1)
    inside = mask[iv, iu]
    if inside.mean() > _MAX_GLOTTIS_SHARE_OF_DOTS:
        logger.info("glottis mask covers %.0f %% of the dots: not used to reject dots", 100 * inside.mean())
        return dots
    return dots.subset(~inside)


@dataclass(frozen=True)
class LabelledVideo:
    """Everything :func:`label_video` found.

    Attributes
    ----------
    tracks : Tracks
        Labels and 3-D points of every frame.
    segmentation : GlottisSegmentation
        Glottis masks, area waveform, midline, most-closed frame.
    dots : list of Dots
        Detections per frame.
    start_beam_index : (M,) int array
        The labeller's beam per detection of ``tracks.start_frame`` (−1 = unlabelled).
    spacing_px : float
        Dot spacing used by segmentation and detection (px).
    seconds : dict
        Wall-clock time of each stage (``segmentation``, ``detection``, ``correspondence``, ``tracking``).
    start_xyz_mm : (M, 3) float array or None
        The labeller's triangulated point per detection of ``tracks.start_frame`` (NaN = unlabelled).
    offset_confidence : float
        Confidence of the labeller's global grid offset (1 = unambiguous, 0.5 = a tie; NaN for the baselines).
    offset_margin : float
        Runner-up offset's cost minus the winner's, in dot equivalents (NaN for the baselines).
    """

    tracks: Tracks
    segmentation: GlottisSegmentation
    dots: list[Dots]
    start_beam_index: np.ndarray
    spacing_px: float
    seconds: dict[str, float] = field(default_factory=dict)
    start_xyz_mm: np.ndarray | None = None
    offset_confidence: float = math.nan
    offset_margin: float = math.nan


def label_video(
    frames: np.ndarray,
    rig: Rig,
    *,
    method: str = "ours",
    rng: np.random.Generator | int | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    spacing_px: float | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> LabelledVideo:
    """Label every laser dot of a video with its beam and triangulate it.

    Parameters
    ----------
    frames : (F, H, W) uint8 array
        The monochrome video; (H, W) must be the rig camera's image shape.
    rig : Rig
        Camera and LPU.
    method : {"ours", "rhc", "ga", "ms"}
        Labeller of the most-closed frame (:func:`vocalgrid.toolkit.labelling.label_frame`).
    rng : Generator, int or None
        Randomness of the GA / RHC labellers.
    depth_range_mm : (near, far), optional
        Working-depth range passed to the labeller.
    spacing_px : float, optional
        Dot spacing; estimated from up to five frames when omitted
        (:func:`vocalgrid.toolkit.detection.estimate_dot_spacing_px`, limited to the spacings the rig's grid
        has over the working depths).
    progress : callable, optional
        ``progress(stage, done, total)`` with stage ``"segmentation"``, ``"detection"`` or ``"tracking"``.

    Raises
    ------
    ValueError
        If the frame size differs from the rig's camera, the video shows no laser dots (empty frames), or
        the labeller accepts too few dots of the labelled frame (the rig does not fit the video).
    """
    from vocalgrid.toolkit.labelling import label_frame

    video = np.asarray(frames)
    if video.ndim != 3 or video.shape[0] < 1:
        raise ValueError(f"frames must have shape (F, H, W) with at least one frame, got {video.shape}")
    if video.shape[1:] != rig.camera.image_shape:
        raise ValueError(
            f"rig/video mismatch: frames are {video.shape[2]}x{video.shape[1]} (WxH) but the rig's camera is "
            f"{rig.camera.width_px}x{rig.camera.height_px}"
        )
    if not np.any(video.max(axis=(1, 2)) > video.min(axis=(1, 2))):
        raise ValueError("empty frames: every frame is uniform (no image content, no laser dots)")

    def report(stage: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(stage, done, total))

    seconds: dict[str, float] = {}
    if spacing_px is None:
        picks = np.unique(np.linspace(0, len(video) - 1, min(len(video), 5)).astype(int))
        estimates = [estimate_dot_spacing_px(video[i], rig=rig, depth_range_mm=depth_range_mm) for i in picks]
        finite = [e for e in estimates if math.isfinite(e)]
        if not finite:
            raise ValueError("empty frames: no laser-dot pattern found in the video")
        spacing_px = float(np.median(finite))
    start = time.perf_counter()
    segmentation = segment_glottis(video, spacing_px=spacing_px, progress=report("segmentation"))
    seconds["segmentation"] = time.perf_counter() - start
    start = time.perf_counter()
    dots = []
    detect_progress = report("detection")
    for f, frame in enumerate(video):
        found = detect_dots(frame, spacing_px=spacing_px)
        dots.append(_outside_glottis(found, segmentation.masks[f]))
        if detect_progress is not None:
            detect_progress(f + 1, len(video))
    seconds["detection"] = time.perf_counter() - start
    first = segmentation.closed_frame
    counts = np.array([len(d) for d in dots])
    if counts.max() < 4:
        raise ValueError("empty frames: fewer than 4 laser dots were found in every frame")
    if counts[first] < 4:
        first = int(np.argmax(counts))
    start = time.perf_counter()
    correspondence = label_frame(
        dots[first].uv_px, rig, method=method, rng=rng, depth_range_mm=depth_range_mm,
        frame=video[first] if method == "ours" else None,
    )
    seconds["correspondence"] = time.perf_counter() - start
    if correspondence.ambiguous:
        raise ValueError(
            f"ambiguous grid offset: the labeller found no clear global offset for frame {first} (confidence "
            f"{correspondence.offset_confidence:.2f}, margin {correspondence.offset_margin:.2f} dots) and labelled nothing "
            "rather than guess; a longer video or a tighter working-depth range may decide it"
        )
    beam_index = np.asarray(correspondence.beam_index, dtype=np.int64)
    share = float(np.mean(beam_index >= 0)) if beam_index.size else 0.0
    if share < _MIN_LABELLED_SHARE:
        raise ValueError(
            f"rig/grid mismatch: the labeller placed only {share:.0%} of the {len(beam_index)} dots of frame "
            f"{first} on the rig's {rig.grid_shape[0]}x{rig.grid_shape[1]} beams; is this the video's rig?"
        )
    start = time.perf_counter()
    tracks = track_labels(dots, rig, start_frame=first, beam_index=beam_index, table=RayTable(rig.camera), progress=report("tracking"))
    seconds["tracking"] = time.perf_counter() - start
    logger.info("labelled frame %d with %s: %d of %d dots", first, method, int((beam_index >= 0).sum()), len(beam_index))
    return LabelledVideo(
        tracks=tracks, segmentation=segmentation, dots=dots, start_beam_index=beam_index, spacing_px=spacing_px, seconds=seconds,
        start_xyz_mm=correspondence.xyz_mm, offset_confidence=correspondence.offset_confidence,
        offset_margin=correspondence.offset_margin,
    )
