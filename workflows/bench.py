"""Speed and memory benchmarks of each stage (``vocalgrid bench STAGE``): figures, not tests.

Each stage is timed as the best of several repeats (these machines are noisy); :func:`run_bench` adds the
process's peak RSS.
"""

from __future__ import annotations

import math
import platform
import resource
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.geometry import Plane, hle_rig

__all__ = ["STAGES", "run_bench"]


def bench_simulate(*, repeats: int = 5, frames: int = 40) -> dict[str, float]:
    """One invivo-hle sequence (18×18, 4 spp, all ground truth): frames/s, ms per frame per stage, the
    cost of a full-ground-truth frame against a plain Mitsuba Cornell box in the same run, and the realistic
    spec's rate against the boxy one's.

    Three parts, all in this process:

    1. ``simulate_sequence`` writes the sequence (``frames_per_s``, ``{stage}_ms_per_frame``, the file size);
    2. the same sequence frame by frame (:func:`~vocalgrid.simulator.generate.prepare_sequence` →
       :func:`~vocalgrid.simulator.render.render_frame`, not written), each frame right after a frame of
       Mitsuba's own Cornell box (``mi.cornell_box()``, its ``path`` integrator of depth 8, the film made
       256 × 512 and the same spp; rendered with ``mi.render``) and of the same box with the tissue pass's
       depth: ``full_gt_frame_over_cornell_box`` is the median over frames of our frame's time (pose,
       geometry, ground truth, both passes, post-processing) ÷ the Cornell-box frame before it, so that a
       busy spell of a shared machine slows both; ``median_{stage}_ms`` the per-stage medians;
    3. the first sequences of ``invivo-real`` (anatomical, textured, realistic look) and ``invivo-hle``
       rendered frame by frame in turn (:func:`~vocalgrid.simulator.costs.alternating_render_costs`, all
       ground truth, not written): ``invivo_real_over_invivo_hle_frames_per_s`` is the median over rounds
       of the ``invivo-hle`` frame's time ÷ the ``invivo-real`` frame's, with each spec's frames/s and
       per-stage medians (``invivo_real_{stage}_ms``, ``invivo_hle_{stage}_ms``).
    """
    import tempfile
    from pathlib import Path

    from vocalgrid.simulator.generate import STAGES as SIM_STAGES
    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark

    sequence = load_benchmark("spec:invivo-hle", frames=frames).sequences[0]
    with tempfile.TemporaryDirectory() as folder:
        result = simulate_sequence(sequence.spec, seed=sequence.seed, out_path=Path(folder) / "bench.h5")
        file_mb = (Path(folder) / "bench.h5").stat().st_size / 1e6
    figures = {
        "frames": float(result.n_frames),
        "spp": float(sequence.spec.video.spp),
        "frames_per_s": result.frames_per_s,
    }
    figures.update(
        {f"{stage}_ms_per_frame": 1e3 * result.seconds[stage] / result.n_frames for stage in SIM_STAGES}
    )
    figures["setup_s"] = result.seconds["setup"]
    figures["frames_per_s_including_setup"] = result.n_frames / result.seconds["total"]
    figures["file_mb_per_frame"] = file_mb / result.n_frames
    figures.update(_against_cornell_box(sequence, frames))
    figures.update(_realistic_against_boxy(frames))
    return figures


def _realistic_against_boxy(frames: int) -> dict[str, float]:
    """``invivo-real`` against ``invivo-hle``, one frame of each in turn (see :func:`bench_simulate`)."""
    from vocalgrid.simulator.costs import alternating_render_costs
    from vocalgrid.simulator.render import FRAME_STAGES

    boxy, real = alternating_render_costs(["invivo-hle", "invivo-real"], frames)
    out = {
        "invivo_real_over_invivo_hle_frames_per_s": float(real["alternating_frames_per_s_relative_to_first"])
    }
    for name, row in (("invivo_hle", boxy), ("invivo_real", real)):
        out[f"{name}_frames_per_s"] = float(row["alternating_frames_per_s"])
        out.update({f"{name}_{stage}_ms": float(row[f"alternating_{stage}_ms"]) for stage in FRAME_STAGES})
    return out


def _against_cornell_box(sequence: Any, frames: int) -> dict[str, float]:
    """Our full-ground-truth frames alternated with Cornell-box frames of the same size and spp (see
    :func:`bench_simulate`)."""
    from vocalgrid.simulator.costs import cornell_box
    from vocalgrid.simulator.generate import SequenceFrames, prepare_sequence
    from vocalgrid.simulator.render import FRAME_STAGES

    spec = sequence.spec
    prepared = prepare_sequence(spec, seed=sequence.seed, name=sequence.name)
    height, width = prepared.rig.camera.image_shape
    spp = spec.video.spp
    depth = 2 + spec.appearance.indirect_bounces  # the tissue pass's path depth
    boxes = {
        "cornell_box": cornell_box(width, height, spp=spp),
        "depth_matched_cornell_box": cornell_box(width, height, spp=spp, max_depth=depth),
    }
    times: dict[str, list[float]] = {name: [] for name in (*boxes, "full_gt_frame", *FRAME_STAGES)}
    with SequenceFrames(prepared) as frames:
        for f in range(prepared.n_frames):
            for name, render_box in boxes.items():
                start = time.perf_counter()
                render_box(f)
                times[name].append(time.perf_counter() - start)
            start = time.perf_counter()
            rendered = frames.render_next(finish_next_pose=True)  # the next pose in our time, not the box's
            times["full_gt_frame"].append(time.perf_counter() - start)
            for stage in FRAME_STAGES:
                times[stage].append(rendered.seconds[stage])
    kept = slice(1, None) if prepared.n_frames > 2 else slice(None)  # the first frames compile the kernels
    ours = np.asarray(times["full_gt_frame"][kept])
    out = {"full_gt_frame_ms": 1e3 * float(np.median(ours))}
    for name in boxes:
        box = np.asarray(times[name][kept])
        out[f"{name}_frame_ms"] = 1e3 * float(np.median(box))
        out[f"full_gt_frame_over_{name}"] = float(np.median(ours / box))
    out["cornell_box_max_depth"] = 8.0
    out["depth_matched_cornell_box_max_depth"] = float(depth)
    out.update({f"median_{stage}_ms": 1e3 * float(np.median(times[stage][kept])) for stage in FRAME_STAGES})
    return out


def _best_seconds(work: Callable[[], object], repeats: int) -> float:
    work()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - start)
    return best


def bench_geometry(*, repeats: int = 5, frames: int = 40) -> dict[str, float]:
    """Projection, exact unprojection of a whole frame, and triangulation of the HLE grid."""
    rig = hle_rig()
    camera = rig.camera
    u, v = np.meshgrid(np.arange(camera.width_px, dtype=float), np.arange(camera.height_px, dtype=float))
    pixels = np.stack([u.ravel(), v.ravel()], axis=-1)
    rays = camera.unproject(pixels)
    points = rays * 60.0
    hits = rig.beam_hits(Plane.at_depth(60.0))
    seen = np.flatnonzero(hits.inside)
    frames = 1000
    uv_many = np.tile(hits.uv_px[seen], (frames, 1))
    beams_many = np.tile(seen, frames)
    unproject_s = _best_seconds(lambda: camera.unproject(pixels), repeats)
    project_s = _best_seconds(lambda: camera.project(points), repeats)
    triangulate_s = _best_seconds(lambda: rig.triangulate(uv_many, beams_many), repeats)
    return {
        "unproject_frame_ms": 1e3 * unproject_s,
        "unproject_pixels_per_s": len(pixels) / unproject_s,
        "project_points_per_s": len(points) / project_s,
        "triangulate_pairs_per_s": len(uv_many) / triangulate_s,
        "triangulate_frames_per_s": frames / triangulate_s,
        "dots_per_frame": float(len(seen)),
    }


def bench_label(*, repeats: int = 5, frames: int = 40) -> dict[str, float]:
    """A synthetic 1000-frame HLE-rig video (numpy-rendered, oscillating surface, opening glottis, drift):
    initial correspondence (``ours``) ms, tracking + triangulation frames/s (one core), detection (full, and
    followed from key frames as the pipeline does) and segmentation ms per frame (one core), and the whole
    ``vocalgrid label`` path (:func:`label_file` on a sequence file: reading, both passes on the worker pool,
    tracking, writing; the best of up to three runs) in frames/s with its stage breakdown
    (``label_pipeline_<stage>_ms_per_frame``: wall time per frame of each stage)."""
    import tempfile
    from pathlib import Path

    from vocalgrid.datasets import SequenceWriter
    from vocalgrid.toolkit.detection import detect_dots, detect_dots_video
    from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    from vocalgrid.toolkit.labelling import label_frame
    from vocalgrid.toolkit.segmentation import segment_glottis
    from vocalgrid.toolkit.tracking import RayTable, label_video, track_labels
    from vocalgrid.toolkit.tracking.pipeline import DEFAULT_KEYFRAME_EVERY
    from vocalgrid.workflows.label import label_file

    n_frames = 1000
    rig = hle_rig()
    video = synthetic_laser_video(rig, n_frames, rng=0)
    with tempfile.TemporaryDirectory() as folder:
        # the whole `vocalgrid label` path: lazy reading of a sequence file, two passes on the thread pool,
        # tracking, the labels file written chunk by chunk
        sequence = Path(folder) / "video.h5"
        with SequenceWriter(sequence, rig=rig, n_frames=n_frames, fps=video.fps) as writer:
            for f, frame in enumerate(video.frames):
                writer.write_frame(f, frame)
        whole_s, summary = math.inf, None
        for repeat in range(min(max(repeats, 1), 3)):  # the best of up to three runs, as the other stages
            out = Path(folder) / f"labels-{repeat}.h5"
            start = time.perf_counter()
            run = label_file(sequence, out)
            seconds = time.perf_counter() - start
            if seconds < whole_s:
                whole_s, summary = seconds, run
            out.unlink()
    result = label_video(video.frames, rig)
    first = result.tracks.start_frame
    dots = result.dots
    correspondence_s = _best_seconds(lambda: label_frame(dots[first].uv_px, rig, method="ours"), repeats)
    table = RayTable(rig.camera)
    beam_index = result.start_beam_index
    tracking_s = _best_seconds(
        lambda: track_labels(dots, rig, start_frame=first, beam_index=beam_index, table=table), repeats
    )
    segmentation = result.segmentation
    detect_s = (
        _best_seconds(
            lambda: [
                detect_dots(video.frames[f], exclude_mask=segmentation.masks[f], spacing_px=result.spacing_px)
                for f in range(50)
            ],
            1,
        )
        / 50
    )
    # the pipeline's video detection: a full detection every DEFAULT_KEYFRAME_EVERY frames, the dots
    # followed between
    followed_s = (
        _best_seconds(
            lambda: detect_dots_video(
                video.frames[:64], spacing_px=result.spacing_px, keyframe_every=DEFAULT_KEYFRAME_EVERY
            ),
            1,
        )
        / 64
    )
    # both against the true dot centres of the first 192 frames: share of visible dots found within 1.5 px,
    # and the median distance of those found
    found = {
        name: _dot_recall_and_error(
            detect_dots_video(video.frames[:192], spacing_px=result.spacing_px, keyframe_every=k),
            video.beam_uv_px[:192],
        )
        for name, k in (("full", 1), ("followed", DEFAULT_KEYFRAME_EVERY))
    }
    segment_s = (
        _best_seconds(lambda: segment_glottis(video.frames[:200], spacing_px=result.spacing_px), 1) / 200
    )
    truth = video.beam_uv_px.reshape(n_frames, -1, 2)
    got = result.tracks.uv_px.reshape(n_frames, -1, 2)
    labelled = np.isfinite(got[..., 0])
    visible = np.isfinite(truth[..., 0])
    return {
        "frames": float(n_frames),
        "dots_per_frame": float(np.mean([len(d) for d in dots])),
        "initial_correspondence_ms": 1e3 * correspondence_s,
        "tracking_triangulation_frames_per_s": n_frames / tracking_s,
        "detection_ms_per_frame": 1e3 * detect_s,
        "detection_followed_ms_per_frame": 1e3 * followed_s,
        **{f"detection_{name}_recall": recall for name, (recall, _) in found.items()},
        **{f"detection_{name}_median_error_px": error for name, (_, error) in found.items()},
        "segmentation_ms_per_frame": 1e3 * segment_s,
        "label_pipeline_frames_per_s": n_frames / whole_s,
        **{
            f"label_pipeline_{stage}_ms_per_frame": 1e3 * seconds / n_frames
            for stage, seconds in summary.seconds.items()
        },
        "coverage_of_visible_dots": float((labelled & visible).sum() / max(visible.sum(), 1)),
        "wrong_beam_labels": float(
            np.sum(labelled & (np.linalg.norm(got - truth, axis=-1) > 1.0) | (labelled & ~visible))
        ),
    }


def _dot_recall_and_error(per_frame: list, beam_uv_px: np.ndarray) -> tuple[float, float]:
    """Share of the visible true dots with a detection within 1.5 px, and the median distance of those."""
    from scipy.spatial import cKDTree

    found, distances = [], []
    for dots, truth in zip(per_frame, beam_uv_px.reshape(len(per_frame), -1, 2)):
        visible = truth[np.isfinite(truth[:, 0])]
        if not len(visible):
            continue
        distance = (
            cKDTree(dots.uv_px).query(visible, distance_upper_bound=1.5)[0]
            if len(dots)
            else np.full(len(visible), np.inf)
        )
        found.append(np.isfinite(distance))
        distances.append(distance[np.isfinite(distance)])
    hits = np.concatenate(found) if found else np.zeros(0, bool)
    return float(hits.mean()) if hits.size else float("nan"), float(
        np.median(np.concatenate(distances))
    ) if hits.any() else float("nan")


@contextmanager
def _long_video(frames: int) -> Iterator[tuple[Path, Path]]:
    """A ``frames``-frame synthetic HLE sequence file in a temporary folder: ``(video, folder)``.

    ``synthetic_laser_video`` without drift, rendered 400 frames at a time (whole vibration periods, so
    seamless) and written chunk-wise with ``SequenceWriter``, so this process stays small; a command run on it
    in a subprocess then has its own peak RSS (``RUSAGE_CHILDREN``).
    """
    import tempfile

    from vocalgrid.datasets import SequenceWriter
    from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video

    rig = hle_rig()
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        video = folder / "long.h5"
        with SequenceWriter(video, rig=rig, n_frames=frames, fps=4000.0) as writer:
            for a in range(0, frames, 400):
                chunk = synthetic_laser_video(rig, min(400, frames - a), drift_mm_per_s=0.0, rng=a)
                for k, frame in enumerate(chunk.frames):
                    writer.write_frame(a + k, frame)
                del chunk
        yield video, folder


def bench_label_memory(*, repeats: int = 1, frames: int = 40) -> dict[str, float]:
    """Peak RSS and frames/s of ``vocalgrid label`` itself (a subprocess) on a ``frames``-frame synthetic HLE
    sequence file (:func:`_long_video`)."""
    import json
    import subprocess
    import sys

    with _long_video(frames) as (video, folder):
        command = [
            sys.executable,
            "-m",
            "vocalgrid.cli",
            "label",
            str(video),
            "--out",
            str(folder / "labels.h5"),
            "--json",
        ]
        start = time.perf_counter()
        run = subprocess.run(command, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - start
    summary = json.loads(run.stdout)
    figures = {
        "frames": float(frames),
        "label_peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
        "label_frames_per_s": float(summary["frames_per_s"]),
        "label_wall_s_with_start_up": wall,
    }
    figures.update(
        {
            f"label_{stage}_ms_per_frame": 1e3 * seconds / frames
            for stage, seconds in summary["seconds"].items()
        }
    )
    return figures


def bench_reconstruct(*, repeats: int = 5, frames: int = 40) -> dict[str, float]:
    """BM5 fit of both folds (alignment, templates, control points) on 400 synthetic frames of ~290 dots."""
    from vocalgrid.toolkit.reconstruction import fit_sequence
    from vocalgrid.toolkit.reconstruction.synthetic import synthetic_folds

    camera = hle_rig().camera
    data = synthetic_folds(camera, n_frames=400, samples=(12, 12), rng=0)
    work = lambda: fit_sequence(data.points_xyz_mm, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)  # noqa: E731
    seconds = _best_seconds(work, repeats)
    n_frames = len(data.points_xyz_mm)
    return {
        "frames": float(n_frames),
        "dots_per_frame": float(np.isfinite(data.points_xyz_mm[..., 0]).sum() / n_frames),
        "fit_frames_per_s": n_frames / seconds,
        "fit_ms_per_frame": 1e3 * seconds / n_frames,
    }


def bench_reconstruct_memory(*, repeats: int = 1, frames: int = 40) -> dict[str, float]:
    """Peak RSS and wall time of ``vocalgrid reconstruct`` itself (a subprocess: our labeller, then the fit,
    surfaces.h5, measurements and pictures) on a ``frames``-frame synthetic HLE sequence file
    (:func:`_long_video`)."""
    import json
    import subprocess
    import sys

    with _long_video(frames) as (video, folder):
        out = folder / "rec"
        command = [
            sys.executable,
            "-m",
            "vocalgrid.cli",
            "reconstruct",
            str(video),
            "--out",
            str(out),
            "--json",
        ]
        start = time.perf_counter()
        run = subprocess.run(command, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - start
        summary = json.loads((out / "summary.json").read_text())
        surfaces_mb = (out / "surfaces.h5").stat().st_size / 1e6
    del run
    return {
        "frames": float(frames),
        "reconstruct_peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
        "reconstruct_wall_s_with_start_up": wall,
        "reconstruct_frames_per_s_with_start_up": frames / wall,
        "fit_seconds": float(summary["fit_seconds"]),
        "fitted_frames": float(summary["n_fitted"]),
        "surfaces_mb": surfaces_mb,
    }


def _label_faint_frame(rig: Any, hits: Any, image_seed: int) -> tuple[Any, float, float, float]:
    """A synthetic frame of faint dots (:func:`~vocalgrid.toolkit.evaluation.synthetic_video.faint_dot_frame`)
    at the visible beam hits ``hits``, its dots detected and labelled with ``rig``. Returns the labelling
    (None when refused), the share of its labels on their true beams, the labelled share of the visible
    beams, and the labelling's seconds."""
    from vocalgrid.toolkit.detection import detect_dots
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.labelling import label_frame

    beams = np.flatnonzero(hits.inside)
    image = faint_dot_frame(hits.uv_px[beams], rig.camera.image_shape, rng=image_seed)
    dots = detect_dots(image, spacing_px=9.4)
    start = time.perf_counter()
    result = label_frame(dots.uv_px, rig, frame=image)
    seconds = time.perf_counter() - start
    if result.ambiguous or result.n_labelled == 0:
        return None, math.nan, math.nan, seconds
    right, share = _labels_right(dots.uv_px, result.beam_index, hits.uv_px[beams], beams)
    return result, right, share, seconds


def _labels_right(
    uv_px: np.ndarray, labels: np.ndarray, true_uv_px: np.ndarray, true_beams: np.ndarray
) -> tuple[float, float]:
    """The share of the labels ``labels`` of dots ``uv_px`` on their true beams (each dot is the true dot
    within 1.5 px of it, if any, of those at ``true_uv_px`` with beams ``true_beams``; 0 without labels), and
    the labelled share of the true dots."""
    from scipy.spatial import cKDTree

    distance, nearest = cKDTree(true_uv_px).query(uv_px)
    truth = np.where(distance < 1.5, true_beams[nearest], -1)
    labelled = labels >= 0
    right = float(np.mean(labels[labelled] == truth[labelled])) if labelled.any() else 0.0
    return right, float(labelled.sum() / max(len(true_beams), 1))


def bench_label_turned_lpu(*, repeats: int = 3, frames: int = 10) -> dict[str, float]:
    """Labelling single frames whose LPU is turned against the rig by 0.5–2.5° about a random axis (what
    real recordings do to their published calibration): ``repeats`` × ``frames`` synthetic frames of faint
    dots (:func:`~vocalgrid.toolkit.evaluation.synthetic_video.faint_dot_frame`) on a plane at 40–80 mm,
    labelled with the unturned rig. Counts frames labelled exactly (≥ 99 % of labels right), refused as
    ambiguous, and labelled wrongly (a shifted grid), and the turn the labeller fitted against the truth."""
    from vocalgrid.toolkit.labelling import corrected_rig

    rig = hle_rig()
    counts = {"exact": 0, "refused": 0, "wrong": 0}
    turn_error_deg, labelled_share, seconds = [], [], []
    for seed in range(repeats):
        rng = np.random.default_rng(seed)
        for trial in range(frames):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            turn = np.radians(rng.uniform(0.5, 2.5)) * axis
            depth = rng.uniform(40.0, 80.0)
            hits = corrected_rig(rig, tuple(turn)).beam_hits(Plane.at_depth(depth))
            result, right, share, took = _label_faint_frame(rig, hits, 1000 * seed + trial)
            seconds.append(took)
            if result is None:
                counts["refused"] += 1
                continue
            counts["exact" if right >= 0.99 else "wrong"] += 1
            labelled_share.append(share)
            if right >= 0.99:
                # the turn about the camera–LPU baseline is not observable: compare the rest
                baseline = rig.projector.beams()[0].mean(axis=0)
                baseline /= np.linalg.norm(baseline)
                error = np.asarray(result.lpu_correction_rad) - turn
                turn_error_deg.append(
                    float(np.degrees(np.linalg.norm(error - baseline * (error @ baseline))))
                )
    return {
        "frames": float(repeats * frames),
        "exact": float(counts["exact"]),
        "refused_as_ambiguous": float(counts["refused"]),
        "wrong_shifted_grid": float(counts["wrong"]),
        "labelled_share_of_visible_beams_median": float(np.median(labelled_share))
        if labelled_share
        else float("nan"),
        "turn_error_deg_median": float(np.median(turn_error_deg)) if turn_error_deg else float("nan"),
        "correspondence_ms_median": 1e3 * float(np.median(seconds)),
    }


def _moved_as_real_rigs_move(rig: Any, rng: np.random.Generator) -> tuple[Any, float]:
    """``rig`` moved as real rigs move (issue 23), drawn from ``rng`` in this order: an LPU roll of ±8°, a
    tilt of ±2° about a random axis, a crop offset of ±20 px per axis and a baseline change of ±1 mm
    (uniform). Returns the moved rig and its roll (degrees)."""
    from vocalgrid.toolkit.geometry import moved_rig

    roll = rng.uniform(-8.0, 8.0)
    moved = moved_rig(
        rig,
        roll_rad=np.radians(roll),
        tilt_rad=np.radians(rng.uniform(-2.0, 2.0)),
        tilt_axis_rad=rng.uniform(0.0, np.pi),
        principal_offset_px=tuple(rng.uniform(-20.0, 20.0, 2)),
        baseline_change_mm=rng.uniform(-1.0, 1.0),
    )
    return moved, float(roll)


def _count_outcome(counts: dict[str, int], right: float, offset_confidence: float) -> None:
    """Count a labelled frame as exact (≥ 99 % of its labels on their true beams) or wrong, and a wrong one
    as confidently wrong when its calibrated index confidence is ≥ 0.9."""
    from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence

    counts["exact" if right >= 0.99 else "wrong"] += 1
    if right < 0.99 and calibrated_index_confidence(offset_confidence) >= 0.9:
        counts["confidently_wrong"] += 1


def bench_label_moved_lpu(*, repeats: int = 3, frames: int = 10) -> dict[str, float]:
    """Labelling single synthetic frames through rigs that moved as real ones do (issue 23: "frames made by
    other means"): ``repeats`` × ``frames`` frames of faint dots
    (:func:`~vocalgrid.toolkit.evaluation.synthetic_video.faint_dot_frame`) on a plane at 40–80 mm, through
    the HLE rig moved (:func:`~vocalgrid.toolkit.geometry.moved_rig`) by an LPU roll of ±8°, a tilt of ±2°
    about a random axis, a crop offset of ±20 px per axis and a baseline change of ±1 mm (uniform), labelled
    with the published rig. Counts frames labelled exactly (≥ 99 % of labels right), refused, and wrong, the
    wrong ones with an index confidence ≥ 0.9, and the fitted roll against the true one."""
    from vocalgrid.workflows.rig_fit import describe_correction

    rig = hle_rig()
    counts = {"exact": 0, "refused": 0, "wrong": 0, "confidently_wrong": 0}
    roll_error_deg, labelled_share, seconds = [], [], []
    for seed in range(repeats):
        rng = np.random.default_rng(10_000 + seed)
        for trial in range(frames):
            moved, roll = _moved_as_real_rigs_move(rig, rng)
            result, right, share, took = _label_faint_frame(
                rig, moved.beam_hits(Plane.at_depth(rng.uniform(40.0, 80.0))), 1000 * seed + trial
            )
            seconds.append(took)
            if result is None:
                counts["refused"] += 1
                continue
            _count_outcome(counts, right, result.offset_confidence)
            labelled_share.append(share)
            roll_error_deg.append(abs(describe_correction(rig, result.lpu_correction_rad)[0] - roll))
    return {
        "frames": float(repeats * frames),
        **{key: float(value) for key, value in counts.items()},
        "labelled_share_of_visible_beams_median": float(np.median(labelled_share))
        if labelled_share
        else float("nan"),
        "roll_error_deg_median": float(np.median(roll_error_deg)) if roll_error_deg else float("nan"),
        "correspondence_ms_median": 1e3 * float(np.median(seconds)),
    }


def bench_label_split_lattice(*, repeats: int = 2, frames: int = 10, slope: float = 0.0) -> dict[str, float]:
    """Labelling frames whose lattice the glottis splits, through rigs that moved as real ones do:
    ``repeats`` × ``frames`` frames of faint dots on two fold-like bulges either side of a dark 2.4 mm glottis
    near the grid's middle (:func:`~vocalgrid.toolkit.evaluation.synthetic_video.split_folds_frame`, base at
    45–75 mm), through the HLE rig moved as in ``label-moved-lpu`` (roll ±8°, tilt ±2°, crop ±20 px,
    baseline ±1 mm), each labelled alone with the published rig as ``vocalgrid label`` does
    (:func:`~vocalgrid.toolkit.tracking.label_video`). Counts frames labelled exactly (≥ 99 % of labels on
    their true beams), refused and wrong, the wrong ones with a calibrated index confidence ≥ 0.9. ``slope``
    tilts the folds across the glottis (depth change per mm of camera x; 0.4 is about 22°)."""
    from vocalgrid.toolkit.evaluation.synthetic_video import split_folds_frame
    from vocalgrid.toolkit.tracking import label_video

    rig = hle_rig()
    counts = {"exact": 0, "refused": 0, "wrong": 0, "confidently_wrong": 0}
    labelled_share, seconds = [], []
    for seed in range(repeats):
        for trial in range(frames):
            rng = np.random.default_rng(20_000 + 1000 * seed + trial)
            moved, _ = _moved_as_real_rigs_move(rig, rng)
            depth = rng.uniform(45.0, 75.0)
            hits = moved.beam_hits(Plane.at_depth(depth))
            middle = float(np.median(hits.xyz_mm[hits.inside, 0]))  # the glottis near the grid's middle
            image, uv, beams = split_folds_frame(moved, depth, middle + rng.uniform(-1.5, 1.5), slope=slope,
                                                 rng=1000 * seed + trial)
            start = time.perf_counter()
            try:
                result = label_video(image[None], rig, workers=1)
            except ValueError:
                counts["refused"] += 1
                continue
            finally:
                seconds.append(time.perf_counter() - start)
            right, share = _labels_right(result.dots[0].uv_px, result.start_beam_index, uv, beams)
            _count_outcome(counts, right, result.offset_confidence)
            labelled_share.append(share)
    return {
        "frames": float(repeats * frames),
        **{key: float(value) for key, value in counts.items()},
        "labelled_share_of_visible_beams_median": float(np.median(labelled_share))
        if labelled_share
        else float("nan"),
        "label_s_median": float(np.median(seconds)),
    }


def bench_label_split_tilted(*, repeats: int = 2, frames: int = 10) -> dict[str, float]:
    """``label-split-lattice`` with the folds seen at an angle across the glottis (``slope`` 0.4: the depth
    grows by 0.4 mm per mm of camera x, about 22°; the grid's two sides lie several millimetres apart)."""
    return bench_label_split_lattice(repeats=repeats, frames=frames, slope=0.4)


def bench_label_turned_renders(*, repeats: int = 8, frames: int = 2) -> dict[str, float]:
    """The realistic version of ``label-turned-lpu``: ``repeats`` sequences of the ``invivo-real`` spec
    (Mitsuba on the CPU, ``frames`` frames each) rendered with the HLE rig's LPU turned by 2° about a random
    axis, frame 0 of each labelled with the unturned rig (:func:`~vocalgrid.toolkit.tracking.label_video`,
    as ``vocalgrid label`` does a single image). Each labelled dot is matched to the nearest visible true
    beam within 1.5 px. Counts the frames refused, labelled with a clear offset (confidence ≥ 0.5) and
    labelled through the shape confidence alone; per labelled frame, the median 3-D error of its points
    against the true beam hits (within 1 mm, 1–2 mm, more) and whether the grid index is exact; over all
    frames, the visible dots, the dots labelled and those labelled within 1 mm of their true hit."""
    import dataclasses
    import tempfile

    from scipy.spatial import cKDTree

    from vocalgrid.datasets.rig_files import write_rig_json
    from vocalgrid.datasets.sequence import SequenceFile
    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark
    from vocalgrid.toolkit.labelling import corrected_rig
    from vocalgrid.toolkit.tracking import label_video

    rig = hle_rig()
    rng = np.random.default_rng(0)
    benchmark = load_benchmark("invivo-real", frames=frames)
    counts = {
        "refused": 0,
        "by_offset": 0,
        "by_shape": 0,
        "within_1mm": 0,
        "1_to_2mm": 0,
        "beyond_2mm": 0,
        "exact_index": 0,
        "visible_dots": 0,
        "dots_labelled": 0,
        "dots_within_1mm": 0,
    }
    errors = []
    with tempfile.TemporaryDirectory(prefix="vocalgrid-bench-") as folder:
        for k in range(repeats):
            axis = rng.normal(size=3)
            turn = np.radians(2.0) * axis / np.linalg.norm(axis)
            rig_path = Path(folder) / f"rig-{k}.json"
            write_rig_json(corrected_rig(rig, tuple(turn)), rig_path)
            sequence = benchmark.sequences[k % len(benchmark.sequences)]
            spec = dataclasses.replace(
                sequence.spec, rig=dataclasses.replace(sequence.spec.rig, preset=str(rig_path))
            )
            path = Path(folder) / f"turned-{k}.h5"
            simulate_sequence(
                spec,
                seed=sequence.seed + 1000 * (k // len(benchmark.sequences)),
                out_path=path,
                name=f"turned-{k}",
            )
            with SequenceFile(path) as stored:
                frame = stored.frames(0, 1)
                true_uv = stored.truth("beam_uv_px")[0].reshape(-1, 2)
                true_xyz = stored.truth("beam_xyz_mm")[0].reshape(-1, 3)
                visible = stored.truth("beam_visible")[0].ravel() & np.isfinite(true_uv[:, 0])
            counts["visible_dots"] += int(visible.sum())
            try:
                result = label_video(frame, rig)
            except ValueError:  # refused: ambiguous, or too few dots on the rig's beams
                counts["refused"] += 1
                continue
            path = "by_offset" if result.offset_confidence >= 0.5 else "by_shape"
            counts[path] += 1
            beams = np.flatnonzero(visible)
            distance, nearest = cKDTree(true_uv[beams]).query(result.dots[0].uv_px, distance_upper_bound=1.5)
            truth = np.where(np.isfinite(distance), beams[np.minimum(nearest, len(beams) - 1)], -1)
            matched = (result.start_beam_index >= 0) & (truth >= 0)
            dot_errors = np.linalg.norm(result.start_xyz_mm[matched] - true_xyz[truth[matched]], axis=1)
            counts["dots_labelled"] += int((result.start_beam_index >= 0).sum())
            counts["dots_within_1mm"] += int((dot_errors <= 1.0).sum())
            error = float(np.median(dot_errors)) if matched.any() else np.inf
            errors.append(error)
            band = "within_1mm" if error <= 1.0 else "1_to_2mm" if error <= 2.0 else "beyond_2mm"
            counts[band] += 1
            counts[f"{path}_{band}"] = counts.get(f"{path}_{band}", 0) + 1
            if not matched.any():
                continue
            counts["exact_index"] += int(np.mean(result.start_beam_index[matched] == truth[matched]) >= 0.99)
    for path in ("by_offset", "by_shape"):
        for band in ("within_1mm", "1_to_2mm", "beyond_2mm"):
            counts.setdefault(f"{path}_{band}", 0)
    return {"frames": float(repeats), **{key: float(value) for key, value in counts.items()},
            "median_3d_error_mm": float(np.median(errors)) if errors else float("nan")}


def bench_label_moved_renders(*, repeats: int = 48, frames: int = 4) -> dict[str, float]:
    """Issue 23's benchmark: ``repeats`` videos of the ``invivo-moved`` spec (realistic frames rendered
    through a rig that moved against the one the file gives: LPU roll ±10°, tilt ±2°, crop offset ±30 px,
    baseline ±1 mm; Mitsuba on the CPU, ``frames`` frames each; past the spec's 48 videos further seeds of the
    same sequences), each labelled with its published rig and scored against the truth
    (:func:`vocalgrid.workflows.index_reliability.score_sequence`): exact index, refused and confidently
    wrong shares, L1 and coverage of the labelled ones, and the index confidence's reliability diagram and
    expected calibration error (:func:`~vocalgrid.workflows.index_reliability.summarise`)."""
    import tempfile

    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark
    from vocalgrid.workflows.index_reliability import score_sequence, summarise

    benchmark = load_benchmark("invivo-moved", frames=frames)
    records = []
    with tempfile.TemporaryDirectory(prefix="vocalgrid-bench-") as folder:
        for k in range(repeats):
            sequence = benchmark.sequences[k % len(benchmark.sequences)]
            path = Path(folder) / f"moved-{k}.h5"
            simulate_sequence(
                sequence.spec,
                seed=sequence.seed + 1000 * (k // len(benchmark.sequences)),
                out_path=path,
                name=f"moved-{k}",
            )
            records.append(score_sequence(path))
            path.unlink()
    return summarise(records)


def opencv_checkerboard_calibration(
    paths: list[Path], pattern: tuple[int, int], square_mm: float
) -> tuple[int, float, np.ndarray]:
    """Plain OpenCV, as its calibration sample does it: ``findChessboardCorners`` (adaptive threshold,
    normalised image), ``cornerSubPix`` (11 × 11 px window, 30 iterations) and ``calibrateCamera`` (default
    model) on the image files; returns the views found, the RMS (px) and K."""
    import cv2

    objects, corners, size = [], [], None
    xyz = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    xyz[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square_mm
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
    for path in paths:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        found, uv = cv2.findChessboardCorners(
            gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if found:
            corners.append(cv2.cornerSubPix(gray, uv, (11, 11), (-1, -1), criteria))
            objects.append(xyz)
    if len(corners) < 3:
        return len(corners), math.nan, np.full((3, 3), np.nan)
    rms, K, *_ = cv2.calibrateCamera(objects, corners, size, None, None)
    return len(corners), float(rms), np.asarray(K)


def bench_calibrate(*, repeats: int = 5, frames: int = 40) -> dict[str, float]:
    """Issue 24's benchmark: ``vocalgrid calibrate camera`` on twenty 1664 × 1232 px checkerboard views
    against plain OpenCV (:func:`opencv_checkerboard_calibration`) on the same JPEG files, in the same run.
    The views are rendered through a wide-angle camera (fx 899 px, k1 −0.30; vignetting, blur, noise, JPEG:
    :func:`~vocalgrid.toolkit.evaluation.synthetic_boards.wide_angle_checkerboard_views`, seed 0). Times are
    the best of up to three runs each (``repeats``), after one warm-up run of each: ``ours_s`` the whole
    command's work (:func:`~vocalgrid.workflows.calibrate.calibrate_camera_files`: reading, detection,
    calibration, the report), ``ours_calibration_s`` without the report (reading the files and
    :func:`~vocalgrid.toolkit.calibration.calibrate_camera_from_images`), ``opencv_s``; and both results' fx,
    fy, RMS and views used, with the true fx. ``frames`` is not used."""
    import tempfile

    from vocalgrid.toolkit.calibration import calibrate_camera_from_images
    from vocalgrid.toolkit.evaluation.synthetic_boards import wide_angle_checkerboard_views
    from vocalgrid.workflows.calibrate import calibrate_camera_files, read_gray

    views = wide_angle_checkerboard_views(20, rng=0)
    board = views.board
    pattern = (board.squares[0] - 1, board.squares[1] - 1)
    runs = min(max(repeats, 1), 3)
    best = {"ours": math.inf, "ours_calibration": math.inf, "opencv": math.inf}
    with tempfile.TemporaryDirectory(prefix="vocalgrid-bench-") as folder:
        paths = []
        for i, data in enumerate(views.jpeg):
            paths.append(Path(folder) / f"view-{i:02d}.jpg")
            paths[-1].write_bytes(data)
        out = Path(folder) / "camera.json"

        def ours() -> Any:
            return calibrate_camera_files(paths, board, out=out).result

        def ours_calibration() -> Any:
            return calibrate_camera_from_images(
                [read_gray(p) for p in paths], board, names=[p.name for p in paths]
            )

        def opencv() -> Any:
            return opencv_checkerboard_calibration(paths, pattern, board.square_mm)

        results: dict[str, Any] = {}
        for repeat in range(runs + 1):  # the first run of each warms up (imports, caches)
            for key, work in (("opencv", opencv), ("ours", ours), ("ours_calibration", ours_calibration)):
                start = time.perf_counter()
                results[key] = work()
                seconds = time.perf_counter() - start
                if repeat:
                    best[key] = min(best[key], seconds)
    mine, (n_opencv, rms_opencv, K_opencv) = results["ours"], results["opencv"]
    truth = views.camera
    return {
        "views": float(len(paths)),
        "width_px": float(truth.width_px),
        "height_px": float(truth.height_px),
        "ours_s": best["ours"],
        "ours_calibration_s": best["ours_calibration"],
        "opencv_s": best["opencv"],
        "ratio": best["ours"] / best["opencv"],
        "ratio_calibration": best["ours_calibration"] / best["opencv"],
        "true_fx_px": truth.fx_px,
        "ours_fx_px": mine.camera.fx_px,
        "ours_fy_px": mine.camera.fy_px,
        "ours_rms_px": mine.rms_px,
        "ours_views_used": float(mine.kept.sum()),
        "opencv_fx_px": float(K_opencv[0, 0]),
        "opencv_fy_px": float(K_opencv[1, 1]),
        "opencv_rms_px": rms_opencv,
        "opencv_views_used": float(n_opencv),
    }


STAGES: dict[str, Callable[..., dict[str, float]]] = {
    "geometry": bench_geometry,
    "simulate": bench_simulate,
    "label": bench_label,
    "label-memory": bench_label_memory,
    "reconstruct": bench_reconstruct,
    "reconstruct-memory": bench_reconstruct_memory,
    "label-turned-lpu": bench_label_turned_lpu,
    "label-turned-renders": bench_label_turned_renders,
    "label-moved-lpu": bench_label_moved_lpu,
    "label-split-lattice": bench_label_split_lattice,
    "label-split-tilted": bench_label_split_tilted,
    "label-moved-renders": bench_label_moved_renders,
    "calibrate": bench_calibrate,
}




def reference_loop_s() -> float:
    """Seconds of a fixed loop of 5,000 small numpy operations (best of 3): how fast this machine is right
    now, so figures taken in one of a shared machine's slow spells can be told from a slower program (about
    0.1 s on the project's machine when it is not busy)."""
    values = np.linspace(0.0, 1.0, 300 * 49).reshape(300, 49)

    def loop() -> None:
        for _ in range(5000):
            (values * 2.0 + 1.0).sum(axis=1)

    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        loop()
        best = min(best, time.perf_counter() - start)
    return best


def run_bench(stage: str, *, repeats: int = 5, frames: int = 40) -> dict[str, Any]:
    """Measure ``stage`` (one of :data:`STAGES`); returns
    ``{"stage", "machine", "reference_loop_s", "figures"}`` with ``peak_rss_mb`` among the figures;
    ``reference_loop_s`` is :func:`reference_loop_s` before and after the stage."""
    if stage not in STAGES:
        raise ValueError(f"unknown bench stage {stage!r} (choose from {', '.join(sorted(STAGES))})")
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    if frames < 1:
        raise ValueError(f"frames must be at least 1, got {frames}")
    before = reference_loop_s()
    figures = STAGES[stage](repeats=repeats, frames=frames)
    figures["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"stage": stage, "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "reference_loop_s": [before, reference_loop_s()], "figures": figures}
