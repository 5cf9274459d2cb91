"""The whole labelling pipeline of a video: glottis segmentation → dot detection → labels of the most-closed
frame → tracking and triangulation of every frame.

:func:`label_video_stream` runs it over a video of any length in bounded memory: frames are read a chunk at
a time from anything with ``len()`` and slicing (a numpy array, or the lazy
:class:`vocalgrid.datasets.video.FrameSource`), in two passes (pass 1: the segmentation's video-wide
statistics, from every frame of a short video or from runs of frames spread over a long one; pass 2:
glottis masks and dots, handed to a sink chunk by chunk), and the tracks go to the sink
block by block. What stays in memory grows only by the dot positions (16 bytes per dot, ≈ 4 KB per frame of
a 241-dot grid) and a few numbers per frame. The dots are detected in full on every 16th frame (a key
frame) and followed between by a local search (:func:`vocalgrid.toolkit.detection.follow_dots`, a sixth of
the work; a dot moves well under a pixel per frame at 4000 frames/s). Pass 2 runs a chunk per worker
process (forked at the start; the chunks go through shared memory, the masks come back as bits), since
its many small numpy operations hold the GIL; off Linux, or for a short video, the key frames and the
runs of frames between them run on a thread pool instead. Pass 1's frames are kept for pass
2 rather than read twice. The results are the same either way. :func:`label_video` is the same pipeline
with everything collected in memory. The frame that starts the tracks, and its labelling (with second
opinions where the grid index is unsure), is chosen in :mod:`.start_frame`.
"""

from __future__ import annotations

import gc
import logging
import math
import mmap
import multiprocessing
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from vocalgrid.toolkit.detection import (
    Dots,
    FollowedDots,
    detect_dots_to_follow,
    estimate_video_spacing_px,
    follow_dots_batch,
    with_dots_gone_since,
)
from vocalgrid.toolkit.checks import (
    check_grey_levels,
)  # (its home: detection and segmentation check frames too)
from vocalgrid.toolkit.geometry import Rig, frame_size_problem
from vocalgrid.toolkit.segmentation import GlottisSegmentation
from vocalgrid.toolkit.segmentation.glottis import (
    LaserGlottisStatistics,
    glottal_midline,
    laser_glottis_mask,
    roi_box,
)

from .rays import RayTable
from .start_frame import (
    _TRACK_MAX_RESIDUAL_PX,
    _label_start_frame,
    _outside_glottis,
    _residual_gate,
    _start_candidates,
)
from .tracker import Tracks, track_labels_streamed

__all__ = [
    "Anchor",
    "LabelledVideo",
    "label_video",
    "label_video_stream",
    "LabelSink",
    "StreamedLabels",
    "default_workers",
]

logger = logging.getLogger(__name__)

#: Frames from one full dot detection to the next in a video (the ones between follow the dots): at 4000
#: frames/s, 4 ms.
DEFAULT_KEYFRAME_EVERY = 16

#: Pass 1 (the glottis statistics) reads every frame of a video of up to this many, else this many in
#: ``_STATISTICS_RUNS`` runs of consecutive frames (64 frames = 16 ms at 4000 frames/s: one or more
#: glottal cycles).
_STATISTICS_FRAMES = 512
_STATISTICS_RUNS = 8

#: Pass 1's frames are kept for pass 2 (not read twice) while they take at most this many bytes.
_KEPT_BYTES = 96 * 2**20

#: Blocks of tracks handed to the sink's thread and not yet written, at most.
_TRACK_BLOCKS_IN_FLIGHT = 4

@dataclass(frozen=True)
class Anchor:
    """The user's word on the grid index: the dot nearest pixel ``uv_px`` is beam ``beam`` = (x, y), in
    frame ``frame`` (None: in whichever frame is labelled; the dots move by a few pixels at most)."""

    uv_px: tuple[float, float]
    beam: tuple[int, int]
    frame: int | None = None

    @classmethod
    def parse(cls, text: str) -> Anchor:
        """``[FRAME:]U,V:X,Y`` (as ``vocalgrid label --anchor`` takes it)."""
        parts = text.split(":")
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            frame = int(parts[0]) if len(parts) == 3 else None
            u, v = (float(p) for p in parts[-2].split(","))
            x, y = (int(p) for p in parts[-1].split(","))
        except ValueError:
            raise ValueError(
                "expected [FRAME:]U,V:X,Y (e.g. 120.5,260:9,8: the dot nearest pixel (120.5, 260) is beam "
                f"(9, 8)), got {text!r}"
            ) from None
        if not (math.isfinite(u) and math.isfinite(v)) or (frame is not None and frame < 0):
            raise ValueError(f"expected a finite pixel U,V and a frame >= 0, got {text!r}")
        return cls(uv_px=(u, v), beam=(x, y), frame=frame)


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
        The dots of each frame outside its glottis mask (detected in full on the key frames, followed in the
        frames between).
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
    lpu_correction_rad : (float, float, float)
        The small LPU rotation (rotation vector, rad) the labeller fitted because the frame misfits its
        calibration (a real recording); the tracks are triangulated with the rig so corrected. Zeros when
        none.
    shape_confidence : float
        On such a frame, the confidence of the 3-D points when the grid index itself is uncertain (offsets
        whose index steps trade against LPU turns give the same points; see
        :class:`vocalgrid.toolkit.labelling.Correspondence`); NaN when not scored.
    equivalent_offsets : tuple of (int, int)
        The other offsets that give the same points (the grid index may be any of them).
    offset_candidates : tuple of (dx, dy, share, median depth mm)
        The offsets weighed for the labelled frame, as steps from the chosen one, with their likelihood shares
        and median depths (:class:`vocalgrid.toolkit.labelling.Correspondence`); empty when there was no
        contest.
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
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_confidence: float = math.nan
    equivalent_offsets: tuple[tuple[int, int], ...] = ()
    offset_candidates: tuple[tuple[int, int, float, float], ...] = ()


def default_workers() -> int:
    """Workers (processes or threads) for the per-frame work: the cores this process may use.

    Returns
    -------
    int
        The CPUs in this process's affinity mask (``os.cpu_count()`` where there is none), at least 1.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class LabelSink(Protocol):
    """Where :func:`label_video_stream` puts its results as they are known."""

    def segmentation(
        self, start: int, masks: np.ndarray, area_px: np.ndarray, midline_px: np.ndarray
    ) -> None:
        """Glottis masks (n, H, W), area (n,) and midline (n, 2, 2) of frames ``start … start + n − 1`` (in
        order)."""

    def tracks(self, start: int, tracks: Tracks) -> None:
        """Tracks of frames ``start … start + tracks.n_frames − 1`` (blocks forward from the labelled frame,
        then backward; every frame once)."""


@dataclass(frozen=True)
class StreamedLabels:
    """What :func:`label_video_stream` returns besides what went to the sink.

    ``roi_mask``, ``threshold``, ``mode``, ``area_px`` (F,), ``midline_px`` (F, 2, 2), ``closed_frame``: the
    glottis segmentation without its masks (``mode`` "frame" for a one-frame video, else "laser");
    ``dots_per_frame`` (F,) detections per frame, ``labelled_per_frame`` (F,) accepted labels,
    ``residual_px_sum`` the sum of their reprojection errors; ``start_uv_px``: the labelled frame's
    detections; ``dots``: every frame's :class:`Dots` when asked for (``keep_dots``), else None. The other
    fields are those of :class:`LabelledVideo`.
    """

    n_frames: int
    start_frame: int
    closed_frame: int
    roi_mask: np.ndarray
    threshold: float
    mode: str
    area_px: np.ndarray
    midline_px: np.ndarray
    dots_per_frame: np.ndarray
    labelled_per_frame: np.ndarray
    residual_px_sum: float
    start_uv_px: np.ndarray
    start_beam_index: np.ndarray
    spacing_px: float
    seconds: dict[str, float]
    start_xyz_mm: np.ndarray | None
    offset_confidence: float
    offset_margin: float
    dots: list[Dots] | None = None
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_confidence: float = math.nan
    equivalent_offsets: tuple[tuple[int, int], ...] = ()
    offset_candidates: tuple[tuple[int, int, float, float], ...] = ()

    def mean_residual_px(self) -> float:
        total = int(self.labelled_per_frame.sum())
        return self.residual_px_sum / total if total else math.nan

    def median_depth_mm(self) -> float:
        """Median camera depth (mm) of the labelled frame's triangulated dots; NaN when there is none."""
        if self.start_xyz_mm is None:
            return math.nan
        depth = np.asarray(self.start_xyz_mm, float)[:, 2]
        depth = depth[np.isfinite(depth)]
        return float(np.median(depth)) if depth.size else math.nan


class _DotStore:
    """Dot positions of every frame, appended chunk by chunk; ``block(a, b)`` gives frames a … b − 1."""

    def __init__(self) -> None:
        self._starts: list[int] = []
        self._uv: list[np.ndarray] = []
        self._offsets: list[np.ndarray] = []

    def append(self, start: int, uv_per_frame: list[np.ndarray]) -> None:
        counts = np.array([len(uv) for uv in uv_per_frame], np.intp)
        self._starts.append(start)
        self._offsets.append(np.concatenate([[0], np.cumsum(counts)]))
        self._uv.append(np.concatenate(uv_per_frame) if counts.sum() else np.zeros((0, 2)))

    def block(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        uvs, frames = [], []
        k = int(np.searchsorted(self._starts, a, side="right")) - 1
        while k < len(self._starts) and a < b:
            start, offsets = self._starts[k], self._offsets[k]
            stop = min(b, start + len(offsets) - 1)
            lo, hi = offsets[a - start], offsets[stop - start]
            uvs.append(self._uv[k][lo:hi])
            frames.append(np.repeat(np.arange(a, stop), np.diff(offsets[a - start : stop - start + 1])))
            a, k = stop, k + 1
        if not uvs:
            return np.zeros((0, 2)), np.zeros(0, np.intp)
        return (uvs[0], frames[0]) if len(uvs) == 1 else (np.concatenate(uvs), np.concatenate(frames))


def _follow_runs(
    group: list[tuple[int, int]],
    chunk: np.ndarray,
    a: int,
    carried: FollowedDots | None,
    starts: dict[int, FollowedDots],
    spacing_px: float,
    glottis: Callable[[np.ndarray], np.ndarray],
    box: tuple[slice, slice] | None,
) -> dict[int, tuple[Any, ...]]:
    """Pass 2 for runs of frames ``(c, d)`` of a chunk that starts at frame ``a``: each run starts from its
    key frame's dots (``starts[c]``) or, the chunk's first run, continues ``carried``; the runs are stepped
    side by side, a frame of each at a time (one batched local search). Returns ``{frame: (glottis mask, dots
    outside it, glottal midline, followed dots)}``."""
    out: dict[int, tuple[Any, ...]] = {}
    states: list[Any] = [None] * len(group)
    for step in range(max(d - c for c, d in group)):
        active = [i for i, (c, d) in enumerate(group) if c + step < d]
        for i in active:
            if group[i][0] + step in starts:
                states[i] = starts[group[i][0] + step]
        follow = [i for i in active if group[i][0] + step not in starts]
        if follow:
            previous = [states[i] if step else carried for i in follow]
            images = [chunk[group[i][0] + step - a] for i in follow]
            for i, state in zip(follow, follow_dots_batch(images, previous, spacing_px=spacing_px)):
                states[i] = state
        for i in active:
            f = group[i][0] + step
            mask = glottis(chunk[f - a])
            out[f] = (
                mask,
                _outside_glottis(states[i].dots, mask, spacing_px),
                glottal_midline(mask, box=box),
                states[i],
            )
    return out


@dataclass(frozen=True)
class _ChunkDots:
    """Pass 2's results for a chunk of frames: glottis masks (n, H, W) bool, glottal midlines (n, 2, 2), the
    dots outside the glottis of each frame, the followed dots of the chunk's last frame (``last``, what the
    next chunk continues; None from a worker process) and the last key frame's detection up to the chunk's
    end (``last_key``)."""

    masks: np.ndarray
    midline: np.ndarray
    dots: list[Dots]
    last: FollowedDots | None
    last_key: FollowedDots | None


def _pass_two(
    chunk: np.ndarray,
    a: int,
    *,
    carried: FollowedDots | None,
    last_key: FollowedDots | None,
    keyframe_every: int,
    spacing_px: float,
    glottis: Callable[[np.ndarray], np.ndarray],
    box: tuple[slice, slice] | None,
    executor: Executor | None,
    workers: int,
) -> _ChunkDots:
    """Glottis masks and dots of the frames ``a … a + len(chunk) − 1``: key frames (a full detection each, in
    parallel on ``executor``), then the runs of frames from one key frame to the next (the first may continue
    ``carried``, the last chunk's run): sequential within a run, the runs split into ``workers`` groups."""
    b = a + len(chunk)
    keys = list(range(a + (-a) % keyframe_every, b, keyframe_every))

    def detect(f: int) -> FollowedDots:
        return detect_dots_to_follow(chunk[f - a], spacing_px=spacing_px)

    starts: dict[int, FollowedDots] = {}
    for f, key in zip(keys, [detect(f) for f in keys] if executor is None else executor.map(detect, keys)):
        starts[f] = key if last_key is None else with_dots_gone_since(key, last_key, spacing_px=spacing_px)
        last_key = key
    cuts = [a, *keys, b]
    runs = [(c, d) for c, d in zip(cuts[:-1], cuts[1:]) if d > c]
    groups = [runs[k::workers] for k in range(min(workers, len(runs)))]

    def work(group: list[tuple[int, int]]) -> dict[int, tuple[Any, ...]]:
        return _follow_runs(group, chunk, a, carried, starts, spacing_px, glottis, box)

    per_group = [work(group) for group in groups] if executor is None else list(executor.map(work, groups))
    merged = {f: r for group_results in per_group for f, r in group_results.items()}
    results = [merged[f] for f in range(a, b)]
    return _ChunkDots(
        masks=np.stack([r[0] for r in results]),
        midline=np.array([r[2] for r in results], float).reshape(-1, 2, 2),
        dots=[r[1] for r in results],
        last=results[-1][3],
        last_key=last_key,
    )


#: In a worker process: the chunk slots it shares with the parent (set when it starts).
_SLOTS: np.ndarray | None = None


def _start_worker(slots: np.ndarray) -> None:
    """A worker process starts: it keeps the shared chunk slots and leaves Ctrl-C to the parent (which stops
    the pool)."""
    global _SLOTS
    _SLOTS = slots
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pass_two_in_worker(
    slot: int,
    n: int,
    a: int,
    key_before: np.ndarray | None,
    keyframe_every: int,
    spacing_px: float,
    roi: np.ndarray,
    threshold: float,
    box: tuple[slice, slice],
) -> tuple[Any, ...]:
    """:func:`_pass_two` of a chunk that starts on a key frame, in a worker process: the chunk's ``n``
    frames are in shared slot ``slot``; ``key_before`` is the key frame before the chunk (detected again
    here, for the dots gone since). The results travel back small (the masks as bits of the region of
    interest's box; the dots as flat arrays)."""
    assert _SLOTS is not None
    chunk = _SLOTS[slot, :n]
    last_key = None if key_before is None else detect_dots_to_follow(key_before, spacing_px=spacing_px)
    done = _pass_two(
        chunk,
        a,
        carried=None,
        last_key=last_key,
        keyframe_every=keyframe_every,
        spacing_px=spacing_px,
        glottis=_GlottisMasker(roi, threshold, box),
        box=box,
        executor=None,
        workers=1,
    )
    inside = done.masks[:, box[0], box[1]]
    counts = np.array([len(d) for d in done.dots], np.intp)
    flat = [
        np.concatenate([getattr(d, name) for d in done.dots])
        if counts.sum()
        else np.zeros((0, 2) if name == "uv_px" else 0)
        for name in ("uv_px", "peak", "score")
    ]
    return np.packbits(inside, axis=-1), inside.shape, done.midline, counts, *flat


def _unpack_worker_result(
    result: tuple[Any, ...], frame_shape: tuple[int, int], box: tuple[slice, slice]
) -> _ChunkDots:
    packed, shape, midline, counts, uv, peak, score = result
    masks = np.zeros((shape[0], *frame_shape), bool)
    masks[:, box[0], box[1]] = np.unpackbits(packed, axis=-1, count=shape[2]).view(bool)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    dots = [Dots(uv_px=uv[i:j], peak=peak[i:j], score=score[i:j]) for i, j in zip(bounds[:-1], bounds[1:])]
    return _ChunkDots(masks=masks, midline=midline, dots=dots, last=None, last_key=None)


class _WorkerPool:
    """``workers`` forked worker processes for pass 2 and the shared memory they read the chunks from
    (``slots`` (workers + 1, chunk_frames, H, W); a chunk goes into slot ``k % len(slots)``)."""

    def __init__(self, workers: int, slots: np.ndarray) -> None:
        self.slots = slots
        self.executor = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("fork"),
            initializer=_start_worker,
            initargs=(slots,),
        )

    def shutdown(self) -> None:
        self.executor.shutdown(cancel_futures=True)


def _worker_pool(workers: int, chunk_shape: tuple[int, int, int], dtype: np.dtype) -> _WorkerPool | None:
    """The worker processes, forked now; None off Linux or in a daemonic process (the threads then do the
    work). The children run only numpy and OpenCV on the chunks they are given: they touch no file and
    none of the parent's locks, so forking a process with (idle) threads is safe here, and Python's warning
    about it is not shown. The parent's objects are frozen for the fork, so the children's garbage
    collector leaves them (and any open file among them) alone."""
    if not sys.platform.startswith("linux") or multiprocessing.current_process().daemon:
        return None  # fork is Linux's to rely on (not macOS's), and a daemonic process may not have children
    count = workers + 1
    shared = mmap.mmap(
        -1, max(1, count * int(np.prod(chunk_shape)) * np.dtype(dtype).itemsize)
    )  # anonymous, shared with the children
    slots = np.frombuffer(shared, dtype=dtype, count=count * int(np.prod(chunk_shape))).reshape(
        count, *chunk_shape
    )
    pool = _WorkerPool(workers, slots)
    # each child works on one chunk at a time with OpenCV single-threaded (its own thread pool would only
    # crowd the cores the workers share; and a forked child must not resize the pool it inherits)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    gc.freeze()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*fork\(\)")
            pool.executor.submit(int)  # with fork, the first task starts every worker
    except OSError as error:  # no processes to be had (a process limit, a sandbox): the threads do the work
        logger.info("no worker processes (%s); pass 2 runs on threads", error)
        pool.shutdown()
        return None
    finally:
        gc.unfreeze()
        cv2.setNumThreads(threads)
    return pool


def _statistics_spans(n_frames: int, chunk_frames: int) -> list[tuple[int, int]]:
    """The frames pass 1 reads, as spans of at most ``chunk_frames``: every frame of a video of up to
    ``_STATISTICS_FRAMES``, else ``_STATISTICS_RUNS`` runs of consecutive frames spread evenly over it (the
    region of interest and the dark threshold are video-wide statistics; a sample of whole glottal cycles
    from all parts of the recording estimates them, for a fixed cost)."""
    if n_frames <= _STATISTICS_FRAMES:
        runs = [(0, n_frames)]
    else:
        length = _STATISTICS_FRAMES // _STATISTICS_RUNS
        starts = np.linspace(0, n_frames - length, _STATISTICS_RUNS).round().astype(int)
        runs = [(int(a), int(a) + length) for a in starts]
    return [(c, min(c + chunk_frames, b)) for a, b in runs for c in range(a, b, chunk_frames)]


def _chunk(frames: Any, a: int, b: int, rig: Rig) -> np.ndarray:
    chunk = np.asarray(frames[a:b])
    if chunk.ndim != 3 or chunk.shape[1:] != rig.camera.image_shape:
        raise ValueError(
            f"rig/video mismatch: frames are {chunk.shape[-1]}x{chunk.shape[-2]} (WxH) but the rig's camera "
            f"is {rig.camera.width_px}x{rig.camera.height_px}"
        )
    return chunk


def _check_rig(rig: Any) -> None:
    if not isinstance(rig, Rig):
        raise TypeError(
            "rig must be a Rig (vocalgrid.load_rig makes one of a preset name such as 'hle' or of a rig "
            f"file), got {type(rig).__name__}"
        )


def _track_into(
    sink: LabelSink,
    block: Callable[[int, int], Any],
    n_frames: int,
    rig: Rig,
    start_frame: int,
    beam_index: np.ndarray,
    table: RayTable,
    progress: Callable[[int, int], None] | None,
    max_residual_px: float = _TRACK_MAX_RESIDUAL_PX,
) -> tuple[np.ndarray, float, float]:
    """Track the start frame's labels through the video (:func:`~.tracker.track_labels_streamed`, points
    kept within ``max_residual_px``), handing the blocks to ``sink`` on a thread of their own (in order, at
    most a few waiting) while the next ones are tracked. Returns the labelled dots per frame, the summed
    residual (px) and the seconds spent writing."""
    labelled = np.zeros(n_frames, np.intp)
    residual, writing = [0.0], [0.0]
    track_writer = ThreadPoolExecutor(1, thread_name_prefix="vocalgrid-write-tracks")
    written: list[Any] = []

    def write_tracks(a: int, tracks: Tracks) -> None:
        started = time.perf_counter()
        sink.tracks(a, tracks)
        writing[0] += time.perf_counter() - started

    def take(a: int, tracks: Tracks) -> None:
        labelled[a : a + tracks.n_frames] = tracks.labelled_per_frame()
        residual[0] += float(tracks.residual_px[tracks.valid].sum())
        while len(written) >= _TRACK_BLOCKS_IN_FLIGHT:
            written.pop(0).result()
        written.append(track_writer.submit(write_tracks, a, tracks))

    try:
        track_labels_streamed(block, n_frames, rig, start_frame=start_frame, beam_index=beam_index, sink=take,
                              max_residual_px=max_residual_px, table=table, progress=progress)
        for future in written:
            future.result()
    finally:
        track_writer.shutdown(cancel_futures=True)
    return labelled, residual[0], writing[0]


def _stage_progress(
    progress: Callable[[str, int, int], None] | None, stage: str
) -> Callable[[int, int], None] | None:
    """``progress`` for one stage: ``(done, total)`` → ``progress(stage, done, total)``; None without one."""
    return None if progress is None else (lambda done, total: progress(stage, done, total))


def _read_ahead(
    reader: Executor, spans: list[tuple[int, int]], fetch: Callable[[int, int], np.ndarray]
) -> Any:
    """``(a, b, chunk)`` of every span, the next chunk read (``fetch``) on ``reader`` while the caller works
    on this one (one read in flight at a time, so a sequential reader stays sequential)."""
    pending = reader.submit(fetch, *spans[0])
    for k, (a, b) in enumerate(spans):
        chunk = pending.result()
        if k + 1 < len(spans):
            pending = reader.submit(fetch, *spans[k + 1])
        yield a, b, chunk


class _FrameReader:
    """The video's frames, read a span at a time (the time spent added to ``seconds["reading"]``).

    Pass 1's chunks are kept for pass 2 (:meth:`keep`) when ``keep_pass_one``, so that they are not read
    (inflated) twice; :meth:`read_again` serves pass 2 from them, letting each go once passed.
    """

    def __init__(
        self,
        frames: Any,
        rig: Rig,
        spans: list[tuple[int, int]],
        seconds: dict[str, float],
        keep_pass_one: bool,
    ) -> None:
        self.frames, self.rig, self.spans, self.seconds, self.keep_pass_one = (
            frames,
            rig,
            spans,
            seconds,
            keep_pass_one,
        )
        self.pass_one: dict[tuple[int, int], np.ndarray] = {}

    def read(self, a: int, b: int) -> np.ndarray:
        """Frames ``a … b − 1`` (n, H, W), read now."""
        start = time.perf_counter()
        chunk = _chunk(self.frames, a, b, self.rig)
        self.seconds["reading"] += time.perf_counter() - start
        return chunk

    def keep(self, a: int, b: int, chunk: np.ndarray) -> None:
        """Pass 1 read frames ``a … b − 1``: kept for pass 2 where that was decided."""
        if self.keep_pass_one:
            self.pass_one[(a, b)] = chunk

    def read_again(self, a: int, b: int) -> np.ndarray:
        """Frames ``a … b − 1`` for pass 2: from pass 1's kept chunks where they cover them (each let go
        once passed), the rest read."""
        pass_one = self.pass_one
        pieces = sorted(span for span in pass_one if span[0] < b and span[1] > a)
        if not pieces:
            return self.read(a, b)
        out = np.empty((b - a, *pass_one[pieces[0]].shape[1:]), pass_one[pieces[0]].dtype)
        position = a
        for c, d in pieces:
            if c > position:
                out[position - a : c - a] = self.read(position, c)
            position = min(d, b)
            out[max(c, a) - a : position - a] = pass_one[(c, d)][max(c, a) - c : position - c]
            if d <= b:
                del pass_one[(c, d)]
        if position < b:
            out[position - a :] = self.read(position, b)
        return out

    def uniform_throughout(self) -> bool:
        """Whether every frame of the video is uniform (read in full, for the error message)."""
        return not any(
            np.any(c.max(axis=(1, 2)) > c.min(axis=(1, 2))) for c in (self.read(a, b) for a, b in self.spans)
        )


@dataclass(frozen=True, eq=False)
class _GlottisMasker:
    """The glottis mask (H, W) bool of a frame: the one-frame segmentation's (``single``, a one-frame video),
    else the laser method's with the video's region of interest and dark threshold (``box``: where the masks
    can be non-empty)."""

    roi: np.ndarray
    threshold: float
    box: tuple[slice, slice] | None
    single: GlottisSegmentation | None = None

    def __call__(self, image: np.ndarray) -> np.ndarray:
        return (
            self.single.masks[0]
            if self.single is not None
            else laser_glottis_mask(image, self.roi, self.threshold, box=self.box)
        )


def _segmentation_statistics(
    frames: _FrameReader,
    reader: Executor,
    executor: Executor | None,
    n_frames: int,
    chunk_frames: int,
    spacing_px: float,
    progress: Callable[[str, int, int], None] | None,
) -> tuple[_GlottisMasker, str]:
    """Pass 1: the segmentation's video-wide statistics (region of interest and dark threshold) from the
    frames :func:`_statistics_spans` names, or the single-frame method on a one-frame video. Returns the
    masker for pass 2 and the segmentation's mode ("laser" or the single-frame method's)."""
    statistics = LaserGlottisStatistics(frames.rig.camera.image_shape, spacing_px)
    seg_progress = _stage_progress(progress, "segmentation")
    sampled = _statistics_spans(n_frames, chunk_frames)
    last = 0
    for a, b, chunk in _read_ahead(reader, sampled, frames.read):
        statistics.update(chunk, executor=executor, follows=a == last)
        frames.keep(a, b, chunk)
        last = b
        if seg_progress is not None:
            seg_progress(sum(min(b, d) - c for c, d in sampled if c < b), sum(d - c for c, d in sampled))
    if not statistics.any_contrast and (n_frames <= _STATISTICS_FRAMES or frames.uniform_throughout()):
        raise ValueError("empty frames: every frame is uniform (no image content, no laser dots)")
    roi, threshold = statistics.finish()
    if n_frames == 1:
        # one frame has no temporal statistics: the single-frame method (as segment_glottis' "auto")
        from vocalgrid.toolkit.segmentation import segment_glottis

        single = segment_glottis(frames.read(0, 1), spacing_px=spacing_px)
        return _GlottisMasker(single.roi_mask, single.threshold, None, single), single.mode
    return _GlottisMasker(roi, threshold, roi_box(roi)), "laser"


class _PassTwoResults:
    """What pass 2 keeps of each chunk, taken in frame order (:meth:`take`): the glottal area (F,) px and
    midline (F, 2, 2) px, the dot count (F,) and positions (``store``) of every frame, its :class:`Dots`
    when asked for (``kept``), and the first most-closed and the richest frame (index and image). The masks
    go to the sink on ``writer``, one chunk in flight at a time (bounded memory, the sink's order)."""

    def __init__(
        self,
        n_frames: int,
        sink: LabelSink,
        writer: Executor,
        seconds: dict[str, float],
        keep_dots: bool,
        progress: Callable[[int, int], None] | None,
    ) -> None:
        self.n_frames = n_frames
        self.area = np.empty(n_frames)
        self.midline = np.empty((n_frames, 2, 2))
        self.counts = np.empty(n_frames, np.intp)
        self.store = _DotStore()
        self.kept: list[Dots] | None = [] if keep_dots else None
        self.closed = {"area": math.inf, "frame": None, "index": -1}
        self.richest = {"count": -1, "frame": None, "index": -1}
        self._sink, self._writer, self._seconds, self._progress = sink, writer, seconds, progress
        self._written: Any = None

    def _write(self, a: int, masks: np.ndarray, chunk_area: np.ndarray, chunk_midline: np.ndarray) -> None:
        started = time.perf_counter()
        self._sink.segmentation(a, masks, chunk_area, chunk_midline)
        self._seconds["writing"] += time.perf_counter() - started

    def take(self, a: int, b: int, chunk: np.ndarray, done: _ChunkDots) -> None:
        """Pass 2's results ``done`` for frames ``a … b − 1`` (images ``chunk``)."""
        chunk_area = np.count_nonzero(done.masks, axis=(1, 2)).astype(np.float64)
        self.area[a:b] = chunk_area
        self.midline[a:b] = done.midline
        self.counts[a:b] = [len(d) for d in done.dots]
        self.store.append(a, [d.uv_px for d in done.dots])
        if self.kept is not None:
            self.kept.extend(done.dots)
        low = int(np.argmin(chunk_area))
        if chunk_area[low] < self.closed["area"]:  # the first frame of the smallest area
            self.closed.update(area=float(chunk_area[low]), frame=chunk[low].copy(), index=a + low)
        most = int(np.argmax(self.counts[a:b]))
        if self.counts[a + most] > self.richest["count"]:
            self.richest.update(count=int(self.counts[a + most]), frame=chunk[most].copy(), index=a + most)
        self.flush()  # one chunk of masks in flight at a time (bounded memory, sink order)
        self._written = self._writer.submit(self._write, a, done.masks, chunk_area, self.midline[a:b].copy())
        if self._progress is not None:
            self._progress(b, self.n_frames)

    def flush(self) -> None:
        """Wait until the last chunk's masks are with the sink."""
        if self._written is not None:
            self._written.result()

    def image_of(self, f: int, read: Callable[[int, int], np.ndarray]) -> np.ndarray:
        """Frame ``f``'s image: kept when it is the most-closed or the richest frame, else read."""
        kept_frames = {
            int(self.closed["index"]): self.closed["frame"],
            int(self.richest["index"]): self.richest["frame"],
        }
        return kept_frames[f] if f in kept_frames else read(f, f + 1)[0]


def _detect_in_workers(
    frames: _FrameReader,
    reader: Executor,
    pool: _WorkerPool,
    results: _PassTwoResults,
    glottis: _GlottisMasker,
    *,
    workers: int,
    keyframe_every: int,
    spacing_px: float,
) -> RayTable | None:
    """Pass 2 as whole chunks in the worker processes (every chunk starts on a key frame; the key frame before
    it goes along): up to one chunk per worker in flight, taken back in frame order. Returns the camera's ray
    table when it was built meanwhile."""
    rig, box, table = frames.rig, glottis.box, None
    pending: list[tuple[int, int, np.ndarray, Any]] = []
    before: np.ndarray | None = None
    for k, (a, b, chunk) in enumerate(_read_ahead(reader, frames.spans, frames.read_again)):
        slot = k % len(pool.slots)  # its last chunk was taken back (at most `workers` are pending)
        pool.slots[slot, : b - a] = chunk
        pending.append(
            (
                a,
                b,
                chunk,
                pool.executor.submit(
                    _pass_two_in_worker,
                    slot,
                    b - a,
                    a,
                    before,
                    keyframe_every,
                    spacing_px,
                    glottis.roi,
                    glottis.threshold,
                    box,
                ),
            )
        )
        before = chunk[(b - a - 1) // keyframe_every * keyframe_every].copy()
        while len(pending) > workers:
            if table is None:  # the camera's ray table (the LPU correction leaves the camera), meanwhile
                table = RayTable(rig.camera)
            pa, pb, pchunk, future = pending.pop(0)
            results.take(pa, pb, pchunk, _unpack_worker_result(future.result(), rig.camera.image_shape, box))
    for pa, pb, pchunk, future in pending:
        results.take(pa, pb, pchunk, _unpack_worker_result(future.result(), rig.camera.image_shape, box))
    return table


def _detect_on_threads(
    frames: _FrameReader,
    reader: Executor,
    executor: Executor | None,
    results: _PassTwoResults,
    glottis: _GlottisMasker,
    *,
    workers: int,
    keyframe_every: int,
    spacing_px: float,
) -> None:
    """Pass 2 chunk by chunk in this process, the key frames and runs of frames on ``executor``'s threads."""
    carried: FollowedDots | None = None  # the followed dots at the end of the last chunk
    last_key: FollowedDots | None = None  # the last key frame's detection so far
    for a, b, chunk in _read_ahead(reader, frames.spans, frames.read_again):
        done = _pass_two(
            chunk,
            a,
            carried=carried,
            last_key=last_key,
            keyframe_every=keyframe_every,
            spacing_px=spacing_px,
            glottis=glottis,
            box=glottis.box,
            executor=executor,
            workers=workers,
        )
        carried, last_key = done.last, done.last_key
        results.take(a, b, chunk, done)


def _check_stream_inputs(
    frames: Any, rig: Rig, *, method: str, chunk_frames: int, keyframe_every: int, anchor: Anchor | None
) -> int:
    """``ValueError`` for a video, rig or setting :func:`label_video_stream` cannot work with (before a frame
    is read); the number of frames otherwise."""
    _check_rig(rig)
    n_frames = len(frames)
    if n_frames < 1 or len(np.shape(frames)) != 3:
        raise ValueError(f"frames must have shape (F, H, W) with at least one frame, got {np.shape(frames)}")
    problem = frame_size_problem(int(np.shape(frames)[2]), int(np.shape(frames)[1]))
    if problem is not None:  # before a frame is read
        raise ValueError(f"frames: {problem}")
    if tuple(np.shape(frames)[1:]) != rig.camera.image_shape:
        shape = np.shape(frames)
        raise ValueError(
            f"rig/video mismatch: frames are {shape[2]}x{shape[1]} (WxH) but the rig's camera is "
            f"{rig.camera.width_px}x{rig.camera.height_px}"
        )
    if chunk_frames < 1:
        raise ValueError(f"chunk_frames must be at least 1, got {chunk_frames}")
    if anchor is not None and anchor.frame is not None and not 0 <= anchor.frame < n_frames:
        raise ValueError(f"the anchor's frame {anchor.frame} is not in the video (frames 0…{n_frames - 1})")
    if anchor is not None and method != "ours":
        raise ValueError(f"an anchor (the user's grid index) works with method 'ours', not {method!r}")
    if keyframe_every < 1:
        raise ValueError(f"keyframe_every must be at least 1, got {keyframe_every}")
    return n_frames


def label_video_stream(
    frames: Any,
    rig: Rig,
    sink: LabelSink,
    *,
    method: str = "ours",
    rng: np.random.Generator | int | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    spacing_px: float | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    chunk_frames: int = 128,
    workers: int | None = None,
    keep_dots: bool = False,
    min_confidence: float | None = None,
    keyframe_every: int = DEFAULT_KEYFRAME_EVERY,
    processes: bool | None = None,
    anchor: Anchor | None = None,
) -> StreamedLabels:
    """Label every laser dot of a video of any length, handing masks and tracks to ``sink`` as they come.

    Parameters
    ----------
    frames : (F, H, W) uint8 array-like
        Anything with ``len()`` and slicing ``frames[a:b]`` → (n, H, W) array of grey levels ``[frame, row,
        col]``: a numpy array, an HDF5 dataset, a :class:`vocalgrid.datasets.video.FrameSource`. Read chunk by
        chunk: pass 1 reads every frame of a video of up to 512 frames, else 512 in 8 runs spread over it
        (kept for pass 2 where small), pass 2 every frame; plus up to five single frames for the spacing
        estimate. (H, W) must be the rig camera's image shape; int8 frames are refused.
    rig : Rig
        Camera and LPU.
    sink : LabelSink
        Receives the glottis masks (pass 2, in frame order) and the tracks (block by block).
    method, rng, depth_range_mm, spacing_px, progress
        As in :func:`label_video`.
    chunk_frames : int
        Frames read and processed at a time (memory ≈ (2 × workers + 3) × chunk_frames × H × W bytes, plus
        per-worker filter images and pass 1's kept frames, at most 96 MB).
    workers : int, optional
        Worker processes (or threads) for the per-frame work (default: the usable cores; 1 = none).
    keep_dots : bool
        Also return every frame's :class:`Dots` (memory grows with the video).
    min_confidence : float, optional
        Least confidence (0–1) of the ``ours`` labeller's global grid offset; below it the video is refused as
        ambiguous (0: always take the best offset). Default: the frames are searched for one whose offset is
        sure (confidence at least ``start_frame._SEARCH_CONFIDENCE``, 0.5); where none is, the best guess is
        labelled and its low confidence returned (``offset_confidence``; the caller says "index uncertain").
    keyframe_every : int
        A full dot detection every this many frames (frames 0, K, 2K, …); the frames between follow the dots
        from there (:func:`vocalgrid.toolkit.detection.follow_dots`, a sixth of the work). 1 = a full
        detection of every frame. The results do not depend on ``chunk_frames``, ``workers`` or ``processes``.
    processes : bool, optional
        Pass 2 (masks and dots) in ``workers`` forked worker processes, a chunk each, instead of on the
        threads (numpy's many small operations hold the GIL, so threads share one core for them). Default:
        when there are several workers and more than two chunks; needs ``chunk_frames`` to be a multiple of
        ``keyframe_every``, Linux, and a process that may have children (else the threads are used).
    anchor : Anchor, optional
        The user's word on the grid index (``ours`` only): the dot nearest a pixel is a given beam. With its
        frame, that frame is the one labelled (and the tracks start there); without, the pixel is looked up
        in the frame the labeller would choose anyway. No second opinions overrule it.

    The errors are those of :func:`label_video`; the results equal its results.

    Returns
    -------
    StreamedLabels
        What did not go to ``sink``: the glottal area (F,) px and midline (F, 2, 2) px, the segmentation's
        region of interest and threshold, counts of dots and labels per frame, the labelled frame's dots
        (M, 2) px, beams (M,) and points (M, 3) mm (camera frame), the spacing (px), the offset's confidence
        and the LPU correction (rotation vector, camera frame, rad).
    """
    from vocalgrid.toolkit.labelling import corrected_rig

    n_frames = _check_stream_inputs(
        frames, rig, method=method, chunk_frames=chunk_frames, keyframe_every=keyframe_every, anchor=anchor
    )
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    spans = [(a, min(a + chunk_frames, n_frames)) for a in range(0, n_frames, chunk_frames)]
    seconds: dict[str, float] = {"reading": 0.0, "writing": 0.0}
    # pass 1's chunks, kept for pass 2 so that they are not read (inflated) twice: not for frames already in
    # memory, only while they are small, and only where they are a good part of the video (at least an
    # eighth: on a long recording they would be held to the end for a few per cent of the reading)
    dtype = np.asarray(frames[0:1]).dtype
    check_grey_levels(dtype)  # before any work
    sampled_frames = min(n_frames, _STATISTICS_FRAMES)
    keep_pass_one = not isinstance(frames, np.ndarray) and 8 * sampled_frames >= n_frames and \
        sampled_frames * math.prod(rig.camera.image_shape) * dtype.itemsize <= _KEPT_BYTES
    video = _FrameReader(frames, rig, spans, seconds, keep_pass_one)

    if spacing_px is None:
        spacing_px = estimate_video_spacing_px(
            frames, rig=rig, depth_range_mm=depth_range_mm, workers=workers
        )
        if not math.isfinite(spacing_px):
            if video.uniform_throughout():
                raise ValueError("empty frames: every frame is uniform (no image content, no laser dots)")
            raise ValueError("empty frames: no laser-dot pattern found in the video")
    spacing_px = float(spacing_px)

    # pass 2 in worker processes (forked first, before this run's threads exist) when it pays
    use_processes = processes if processes is not None else len(spans) > 2
    pool = None
    if use_processes and workers > 1 and n_frames > 1 and chunk_frames % keyframe_every == 0:
        pool = _worker_pool(workers, (min(chunk_frames, n_frames), *rig.camera.image_shape), dtype)
    executor: Executor | None = (
        ThreadPoolExecutor(workers, thread_name_prefix="vocalgrid-label") if workers > 1 else None
    )
    # reading the next chunk and writing the last one overlap the filters of this one (the GIL-free OpenCV
    # work of the pool); results and the sink's call order are unchanged
    reader = ThreadPoolExecutor(1, thread_name_prefix="vocalgrid-read")
    writer = ThreadPoolExecutor(1, thread_name_prefix="vocalgrid-write")
    table: RayTable | None = None
    try:
        # pass 1: the segmentation's video-wide statistics
        start = time.perf_counter()
        glottis, mode = _segmentation_statistics(
            video, reader, executor, n_frames, chunk_frames, spacing_px, progress
        )
        seconds["segmentation"] = time.perf_counter() - start
        # pass 2: glottis masks and dots of every frame
        start = time.perf_counter()
        results = _PassTwoResults(
            n_frames, sink, writer, seconds, keep_dots, _stage_progress(progress, "detection")
        )
        settings = dict(workers=workers, keyframe_every=keyframe_every, spacing_px=spacing_px)
        try:
            if pool is not None:
                table = _detect_in_workers(video, reader, pool, results, glottis, **settings)
            else:
                _detect_on_threads(video, reader, executor, results, glottis, **settings)
        except BrokenProcessPool as error:
            raise ChildProcessError(
                "a worker process of the labeller stopped before its frames were done (killed, e.g. by "
                "the system when memory ran out); rerun, or label in one process (workers=1, "
                "vocalgrid label --workers 1)"
            ) from error
        finally:
            if pool is not None:
                pool.shutdown()
                pool = None
        results.flush()
        seconds["detection"] = time.perf_counter() - start
    finally:
        if pool is not None:
            pool.shutdown()
        reader.shutdown(cancel_futures=True)
        writer.shutdown()
        if executor is not None:
            executor.shutdown()
    counts, store = results.counts, results.store
    closed_frame = int(results.closed["index"])
    if counts.max() < 4:
        raise ValueError("empty frames: fewer than 4 laser dots were found in every frame")
    if min_confidence is not None and not 0.0 <= min_confidence <= 1.0:
        raise ValueError(f"min_confidence must lie in [0, 1], got {min_confidence!r}")

    start = time.perf_counter()
    tried = [anchor.frame] if anchor is not None and anchor.frame is not None else \
        _start_candidates(closed_frame, int(results.richest["index"]), counts, keyframe_every)
    first, correspondence, start_uv = _label_start_frame(
        tried,
        lambda f: results.image_of(f, video.read),
        lambda f: store.block(f, f + 1)[0],
        glottis,
        rig,
        method=method,
        rng=rng,
        depth_range_mm=depth_range_mm,
        min_confidence=min_confidence,
        anchor=anchor,
        spacing_px=spacing_px,
    )
    seconds["correspondence"] = time.perf_counter() - start
    beam_index = np.asarray(correspondence.beam_index, dtype=np.int64)
    # a frame that misfits the calibration is tracked and triangulated with the labeller's correction
    track_rig = corrected_rig(rig, correspondence.lpu_correction_rad)
    start = time.perf_counter()
    labelled, residual, writing = _track_into(
        sink,
        store.block,
        n_frames,
        track_rig,
        first,
        beam_index,
        table if table is not None else RayTable(track_rig.camera),
        _stage_progress(progress, "tracking"),
        _residual_gate(correspondence),
    )
    seconds["tracking"] = time.perf_counter() - start  # wall time (the writing overlaps it)
    seconds["writing"] += writing
    logger.info(
        "labelled frame %d with %s: %d of %d dots",
        first,
        method,
        int((beam_index >= 0).sum()),
        len(beam_index),
    )
    return StreamedLabels(
        n_frames=n_frames,
        start_frame=first,
        closed_frame=closed_frame,
        roi_mask=glottis.roi,
        threshold=glottis.threshold,
        mode=mode,
        area_px=results.area,
        midline_px=results.midline,
        dots_per_frame=counts,
        labelled_per_frame=labelled,
        residual_px_sum=residual,
        start_uv_px=start_uv,
        start_beam_index=beam_index,
        spacing_px=spacing_px,
        seconds=seconds,
        start_xyz_mm=correspondence.xyz_mm,
        offset_confidence=correspondence.offset_confidence,
        offset_margin=correspondence.offset_margin,
        dots=results.kept,
        lpu_correction_rad=correspondence.lpu_correction_rad,
        shape_confidence=correspondence.shape_confidence,
        equivalent_offsets=correspondence.equivalent_offsets,
        offset_candidates=correspondence.offset_candidates,
    )


class _MemorySink:
    """Collects everything :func:`label_video_stream` hands out, for :func:`label_video`."""

    def __init__(self, n_frames: int, rig: Rig) -> None:
        nx, ny = rig.grid_shape
        self.masks = np.zeros((n_frames, *rig.camera.image_shape), bool)
        self.uv = np.full((n_frames, nx, ny, 2), np.nan)
        self.xyz = np.full((n_frames, nx, ny, 3), np.nan)
        self.valid = np.zeros((n_frames, nx, ny), bool)
        self.residual = np.full((n_frames, nx, ny), np.nan)
        self.gap = np.full((n_frames, nx, ny), np.nan)

    def segmentation(
        self, start: int, masks: np.ndarray, area_px: np.ndarray, midline_px: np.ndarray
    ) -> None:
        self.masks[start : start + len(masks)] = masks

    def tracks(self, start: int, tracks: Tracks) -> None:
        end = start + tracks.n_frames
        self.uv[start:end] = tracks.uv_px
        self.xyz[start:end] = tracks.xyz_mm
        self.valid[start:end] = tracks.valid
        self.residual[start:end] = tracks.residual_px
        self.gap[start:end] = tracks.gap_mm


def label_video(
    frames: np.ndarray,
    rig: Rig,
    *,
    method: str = "ours",
    rng: np.random.Generator | int | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    spacing_px: float | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int | None = None,
    keyframe_every: int = DEFAULT_KEYFRAME_EVERY,
    anchor: Anchor | None = None,
) -> LabelledVideo:
    """Label every laser dot of a video with its beam and triangulate it.

    Parameters
    ----------
    frames : (F, H, W) uint8 array
        The monochrome video; (H, W) must be the rig camera's image shape.
    rig : Rig
        Camera and LPU.
    method : {"ours", "rhc", "ga", "ms"}
        Labeller of the frame whose labels are tracked (:func:`vocalgrid.toolkit.labelling.label_frame`): the
        most-closed frame, else the first that labels of the frame with the most dots and the richest key
        frames spread over the video.
    rng : Generator, int or None
        Randomness of the GA / RHC labellers.
    depth_range_mm : (near, far), optional
        Working-depth range passed to the labeller.
    spacing_px : float, optional
        Dot spacing (px); estimated from up to five frames when omitted
        (:func:`vocalgrid.toolkit.detection.estimate_dot_spacing_px`, limited to the spacings the rig's grid
        has over the working depths).
    progress : callable, optional
        ``progress(stage, done, total)`` with stage ``"segmentation"``, ``"detection"`` or ``"tracking"``.
    workers : int, optional
        Worker processes (or threads) for the per-frame work (default: the usable cores).
    keyframe_every : int
        A full dot detection every this many frames, the dots followed between (1: every frame detected).
    anchor : Anchor, optional
        The user's word on the grid index (see :func:`label_video_stream`).

    Everything is held in memory (≈ 0.15 MB per frame besides the video); :func:`label_video_stream` is
    the same pipeline for videos of any length.

    Returns
    -------
    LabelledVideo
        The tracks (F, X, Y) of every frame (pixels px, points mm in the camera frame), the glottis
        segmentation, every frame's dots, the labelled frame's labels and the offset's confidence.

    Raises
    ------
    ValueError
        If the frames are not (F, H, W), their size differs from the rig's camera, the video shows no laser
        dots (empty frames), or the labeller accepts too few dots of the labelled frame (the rig does not fit
        the video).
    TypeError
        If ``rig`` is not a :class:`~vocalgrid.toolkit.geometry.Rig`.
    """
    video = (
        frames
        if hasattr(frames, "__getitem__")
        and hasattr(frames, "__len__")
        and not isinstance(frames, (list, tuple))
        else np.asarray(frames)
    )
    if len(np.shape(video)) != 3 or np.shape(video)[0] < 1:
        raise ValueError(f"frames must have shape (F, H, W) with at least one frame, got {np.shape(video)}")
    _check_rig(rig)  # (before the sink, which reads its grid)
    sink = _MemorySink(len(video), rig)
    result = label_video_stream(
        video,
        rig,
        sink,
        method=method,
        rng=rng,
        depth_range_mm=depth_range_mm,
        spacing_px=spacing_px,
        progress=progress,
        workers=workers,
        keep_dots=True,
        keyframe_every=keyframe_every,
        anchor=anchor,
    )
    tracks = Tracks(
        uv_px=sink.uv,
        xyz_mm=sink.xyz,
        valid=sink.valid,
        residual_px=sink.residual,
        gap_mm=sink.gap,
        start_frame=result.start_frame,
    )
    segmentation = GlottisSegmentation(
        masks=sink.masks,
        roi_mask=result.roi_mask,
        area_px=result.area_px,
        midline_px=result.midline_px,
        closed_frame=result.closed_frame,
        threshold=result.threshold,
        mode=result.mode,
    )
    seconds = {
        k: v
        for k, v in result.seconds.items()
        if k in ("segmentation", "detection", "correspondence", "tracking")
    }
    return LabelledVideo(
        tracks=tracks,
        segmentation=segmentation,
        dots=result.dots or [],
        start_beam_index=result.start_beam_index,
        spacing_px=result.spacing_px,
        seconds=seconds,
        start_xyz_mm=result.start_xyz_mm,
        offset_confidence=result.offset_confidence,
        offset_margin=result.offset_margin,
        lpu_correction_rad=result.lpu_correction_rad,
        shape_confidence=result.shape_confidence,
        equivalent_offsets=result.equivalent_offsets,
        offset_candidates=result.offset_candidates,
    )
