"""Long recordings (issue 15): `vocalgrid label` reads lazily, labels in chunks and writes the labels file
chunk by chunk; the results equal the in-memory pipeline's, and a bad --out is refused before any work."""

from __future__ import annotations

import numpy as np
import pytest
from vocalgrid.datasets import SequenceWriter
from vocalgrid.datasets.labels import read_labels
from vocalgrid.datasets.video import FrameSource, open_video
from vocalgrid.toolkit.detection import detect_dots_video
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.labelling import label_frame
from vocalgrid.toolkit.segmentation import segment_glottis
from vocalgrid.toolkit.tracking import RayTable, label_video, label_video_stream, track_labels
from vocalgrid.toolkit.tracking.pipeline import DEFAULT_KEYFRAME_EVERY, _outside_glottis
from vocalgrid.workflows.label import label_file

N_FRAMES = 70


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    rig = hle_rig()
    video = synthetic_laser_video(rig, N_FRAMES, rng=11)
    path = tmp_path_factory.mktemp("long") / "clip.h5"
    with SequenceWriter(path, rig=rig, n_frames=N_FRAMES, fps=video.fps) as writer:
        for f, frame in enumerate(video.frames):
            writer.write_frame(f, frame)
    return rig, video, path


def reference(frames, rig):
    """The labelling pipeline composed from the whole-video (non-streamed) stages."""
    from vocalgrid.toolkit.detection import estimate_dot_spacing_px

    picks = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), 5)).astype(int))
    spacing = float(np.median([estimate_dot_spacing_px(frames[i], rig=rig) for i in picks]))
    segmentation = segment_glottis(frames, spacing_px=spacing)
    found = detect_dots_video(frames, spacing_px=spacing, keyframe_every=DEFAULT_KEYFRAME_EVERY)
    dots = [_outside_glottis(d, segmentation.masks[i], spacing) for i, d in enumerate(found)]
    first = segmentation.closed_frame
    beams = np.asarray(label_frame(dots[first].uv_px, rig, frame=frames[first]).beam_index, np.int64)
    tracks = track_labels(dots, rig, start_frame=first, beam_index=beams, table=RayTable(rig.camera))
    return segmentation, dots, tracks


def test_lazy_source_reads_like_the_array(clip):
    rig, video, path = clip
    with open_video(path, lazy=True).frames as source:
        assert (
            isinstance(source, FrameSource) and len(source) == N_FRAMES and source.shape == video.frames.shape
        )
        assert np.array_equal(source[5], video.frames[5]) and np.array_equal(source[-1], video.frames[-1])
        assert np.array_equal(source[10:23], video.frames[10:23]) and np.array_equal(
            source[[3, 1]], video.frames[[3, 1]]
        )
        chunks = list(source.iter_chunks(32))
        assert [a for a, _ in chunks] == [0, 32, 64] and np.array_equal(
            np.concatenate([c for _, c in chunks]), video.frames
        )
        assert np.array_equal(np.asarray(source), video.frames)
    assert isinstance(open_video(path).frames, np.ndarray)  # the eager default is unchanged


@pytest.mark.parametrize("chunk_frames, workers", [(16, 2), (N_FRAMES, 1), (5, 2)])
def test_streamed_labels_equal_the_whole_video_pipeline(clip, chunk_frames, workers):
    rig, video, path = clip
    segmentation, dots, tracks = reference(video.frames, rig)

    class Sink:
        def __init__(self):
            self.masks = np.zeros(video.frames.shape, bool)
            self.uv = np.full(tracks.uv_px.shape, -5.0)
            self.xyz = np.full(tracks.xyz_mm.shape, -5.0)

        def segmentation(self, a, masks, area, midline):
            self.masks[a : a + len(masks)] = masks

        def tracks(self, a, block):
            self.uv[a : a + block.n_frames] = block.uv_px
            self.xyz[a : a + block.n_frames] = block.xyz_mm

    sink = Sink()
    with open_video(path, lazy=True).frames as source:
        result = label_video_stream(source, rig, sink, chunk_frames=chunk_frames, workers=workers)
    assert result.start_frame == tracks.start_frame and result.closed_frame == segmentation.closed_frame
    assert np.array_equal(sink.masks, segmentation.masks) and np.array_equal(
        result.roi_mask, segmentation.roi_mask
    )
    assert np.array_equal(result.area_px, segmentation.area_px)
    assert np.array_equal(sink.uv, tracks.uv_px, equal_nan=True) and np.array_equal(
        sink.xyz, tracks.xyz_mm, equal_nan=True
    )
    assert np.array_equal(result.dots_per_frame, [len(d) for d in dots])
    assert np.array_equal(result.labelled_per_frame, tracks.labelled_per_frame())


def test_label_file_writes_what_the_in_memory_pipeline_finds(clip, tmp_path):
    rig, video, path = clip
    summary = label_file(path, tmp_path / "labels.h5")
    stored = read_labels(tmp_path / "labels.h5")
    memory = label_video(video.frames, rig)
    for name in ("uv_px", "xyz_mm", "valid", "residual_px", "gap_mm"):
        assert np.array_equal(getattr(stored.tracks, name), getattr(memory.tracks, name), equal_nan=True), (
            name
        )
    for name in ("masks", "roi_mask", "area_px", "midline_px", "closed_frame", "threshold"):
        assert np.array_equal(
            getattr(stored.segmentation, name), getattr(memory.segmentation, name), equal_nan=True
        ), name
    assert stored.tracks.start_frame == memory.tracks.start_frame == summary.labelled_frame
    assert summary.mean_reprojection_error_px == pytest.approx(memory.tracks.mean_residual_px(), rel=1e-9)
    assert summary.frames == N_FRAMES and {"reading", "writing", "detection", "tracking"} <= set(
        summary.seconds
    )


def test_a_bad_out_is_refused_before_any_work(clip, tmp_path, monkeypatch):
    import vocalgrid.datasets.video as video_module
    from vocalgrid.datasets._files import OutputPathError

    rig, video, path = clip
    blocker = tmp_path / "file"
    blocker.write_text("x")

    def no_reading(*args, **kwargs):
        raise AssertionError("the video was opened before the output was checked")

    monkeypatch.setattr(video_module, "open_video", no_reading)
    for out in (blocker / "labels.h5", tmp_path):
        target = out if out.suffix else out / "x.h5"
        if out == tmp_path:
            (tmp_path / "dir.h5").mkdir()
            target = tmp_path / "dir.h5"
        with pytest.raises(OutputPathError):
            label_file(path, target)


def test_streamed_json_is_the_in_memory_json(clip, tmp_path):
    from vocalgrid.datasets.labels import write_hle_labels

    from vocalgrid.datasets.fingerprint import frames_fingerprint

    rig, video, path = clip
    label_file(path, tmp_path / "streamed.json")
    memory = label_video(video.frames, rig)
    fingerprint = frames_fingerprint(video.frames)  # (label stores its video's in the JSON too)
    write_hle_labels(
        tmp_path / "memory.json",
        memory.tracks,
        memory.segmentation,
        fps=video.fps,
        frames_fingerprint=fingerprint,
    )
    assert (tmp_path / "streamed.json").read_bytes() == (tmp_path / "memory.json").read_bytes()
    from vocalgrid.datasets.labels import write_hle_labels_from_file

    label_file(path, tmp_path / "labels.h5")
    write_hle_labels_from_file(
        tmp_path / "chunked.json",
        tmp_path / "labels.h5",
        fps=video.fps,
        chunk_frames=16,
        frames_fingerprint=fingerprint,
    )
    assert (tmp_path / "chunked.json").read_bytes() == (tmp_path / "memory.json").read_bytes()


def test_every_frame_detected_in_full_on_request(clip, tmp_path):
    rig, video, path = clip
    label_file(path, tmp_path / "full.h5", keyframe_every=1)
    stored = read_labels(tmp_path / "full.h5")
    memory = label_video(video.frames, rig, keyframe_every=1)
    assert np.array_equal(stored.tracks.uv_px, memory.tracks.uv_px, equal_nan=True)
    # every frame's dots are then the full detector's
    f = N_FRAMES // 2 + 3
    full = _outside_glottis(
        detect_dots_video(video.frames[f : f + 1], spacing_px=memory.spacing_px)[0],
        memory.segmentation.masks[f],
        memory.spacing_px,
    )
    assert np.array_equal(memory.dots[f].uv_px, full.uv_px)


def test_worker_processes_and_kept_pass_one_frames_change_nothing(clip, monkeypatch):
    """Pass 2 in forked worker processes (chunks sent through shared memory) and pass 1's chunks kept for
    pass 2 give exactly the threads' results, and the kept frames are not read again."""
    import vocalgrid.toolkit.tracking.pipeline as pipeline

    rig, video, path = clip
    # pass 1 then samples 4 runs of 8 frames spread over the clip, which pass 2's chunks overlap in part
    monkeypatch.setattr(pipeline, "_STATISTICS_FRAMES", 32)
    monkeypatch.setattr(pipeline, "_STATISTICS_RUNS", 4)

    class Counting:
        """A lazy source that counts the frames read from it."""

        def __init__(self, source):
            self.source, self.read = source, 0
            self.shape, self.dtype = source.shape, source.dtype

        def __len__(self):
            return len(self.source)

        def __getitem__(self, index):
            frames = self.source[index]
            self.read += 1 if np.ndim(frames) == 2 else len(frames)
            return frames

    runs = {}
    for name, options in {"threads": dict(workers=2, processes=False, chunk_frames=16),
                          "processes": dict(workers=2, processes=True, chunk_frames=16),
                          "one thread, one chunk": dict(workers=1, chunk_frames=N_FRAMES)}.items():
        sink = pipeline._MemorySink(N_FRAMES, rig)
        with open_video(path, lazy=True).frames as source:
            counting = Counting(source)
            result = label_video_stream(counting, rig, sink, **options)
        runs[name] = (result, sink, counting.read)
    memory = pipeline._MemorySink(N_FRAMES, rig)
    in_memory = label_video_stream(video.frames, rig, memory, workers=2, processes=True, chunk_frames=16)
    reference, reference_sink, _ = runs["one thread, one chunk"]
    for result, sink in [(r, s) for r, s, _ in runs.values()] + [(in_memory, memory)]:
        assert np.array_equal(sink.masks, reference_sink.masks) and np.array_equal(
            sink.uv, reference_sink.uv, equal_nan=True
        )
        assert (
            np.array_equal(result.dots_per_frame, reference.dots_per_frame)
            and result.start_frame == reference.start_frame
        )
        assert np.array_equal(result.midline_px, reference.midline_px, equal_nan=True)
    # pass 1 read 32 frames, pass 2 the other 38; plus one frame for the frame type and five for the spacing
    assert runs["processes"][2] == runs["threads"][2] == N_FRAMES + 1 + 5


def _worker_dies(*args):
    import os

    os._exit(3)  # as if the system had killed the worker process


def test_a_killed_worker_process_is_a_clear_error(clip, monkeypatch):
    import vocalgrid.toolkit.tracking.pipeline as pipeline

    rig, video, path = clip
    monkeypatch.setattr(pipeline, "_pass_two_in_worker", _worker_dies)
    with pytest.raises(ChildProcessError, match="worker process of the labeller stopped.*--workers 1"):
        label_video_stream(
            video.frames, rig, pipeline._MemorySink(N_FRAMES, rig), workers=2, processes=True, chunk_frames=16
        )


def test_label_cli_workers_option(clip, tmp_path):
    from vocalgrid.cli.main import main

    rig, video, path = clip
    assert main(["label", str(path), "--out", str(tmp_path / "one.h5"), "--workers", "1", "--json"]) == 0
    assert np.array_equal(
        read_labels(tmp_path / "one.h5").tracks.uv_px,
        label_video(video.frames, rig).tracks.uv_px,
        equal_nan=True,
    )
    with pytest.raises(SystemExit) as refused:
        main(["label", str(path), "--out", str(tmp_path / "none.h5"), "--workers", "0"])
    assert refused.value.code == 2


def test_no_worker_processes_to_be_had_means_threads(clip, monkeypatch):
    import os

    import vocalgrid.toolkit.tracking.pipeline as pipeline

    rig, video, path = clip
    reference = label_video_stream(video.frames, rig, pipeline._MemorySink(N_FRAMES, rig), workers=1)

    def no_fork():
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(os, "fork", no_fork)
    sink = pipeline._MemorySink(N_FRAMES, rig)
    result = label_video_stream(video.frames, rig, sink, workers=2, processes=True, chunk_frames=16)
    assert (
        np.array_equal(result.dots_per_frame, reference.dots_per_frame)
        and result.start_frame == reference.start_frame
    )
