"""Simulate sequences: one pure job ``(spec, seed) → HDF5 file``, and a runner for whole benchmarks.

:func:`simulate_sequence` renders one video with complete ground truth and writes it atomically.
:func:`simulate_benchmark` runs the sequences of a benchmark in a local process pool or on a Dask
distributed cluster, skipping files that already exist (a rerun resumes; an interrupted run leaves no half
file under a final name).

All randomness comes from one seed, split with ``np.random.SeedSequence``: motion (jitter, shimmer),
per-beam laser power, camera shake, speckle, sensor noise and Mitsuba's sampler seeds each get their own
stream, so the same spec and seed give identical bytes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.datasets import (
    FileFormatError,
    SequenceFile,
    SequenceWriter,
    provenance,
    rig_to_dict,
)
from vocalgrid.datasets.files import (
    check_output_folder,
    jsonable,
    remove_stale_temporaries,
    vocalgrid_version,
)
from vocalgrid.datasets.sequence import SEQUENCE_FORMAT_VERSION
from vocalgrid.toolkit.geometry import Rig, RigPerturbation

from .anatomy import Larynx, LarynxParams, build_larynx
from .motion import KinematicModel
from .pose import cam_from_larynx, pose_track
from .postprocess import SpeckleBank
from .render import FramePose, RenderedFrame, RenderOptions, render_frame
from .runtime import (
    ignore_interrupts,
    interrupts_held,
    runtime_info,
    set_thread_count,
    stop_workers,
    threads_per_worker,
)
from .scene import LarynxScene
from .spec import BenchmarkSpec, SequenceSpec, SimulationSpec, render_size_problems, spec_to_dict

__all__ = [
    "SequenceResult",
    "PreparedSequence",
    "prepare_sequence",
    "SequenceFrames",
    "simulate_sequence",
    "simulate_benchmark",
    "ground_truth_larynx_params",
    "sequence_rigs",
    "STAGES",
    "sequence_fingerprint",
    "fingerprint_differences",
    "ResumeConflictError",
    "SchedulerUnreachableError",
    "DEFAULT_SCHEDULER_TIMEOUT_S",
]

logger = logging.getLogger(__name__)

#: Timed stages of a frame, in order.
STAGES = ("geometry", "ground_truth", "render", "post", "write")

#: Seconds to wait for a Dask scheduler to answer before giving up (``--scheduler-timeout``).
DEFAULT_SCHEDULER_TIMEOUT_S = 10.0

#: Key of the fingerprint in a simulated file's provenance record.
FINGERPRINT_KEY = "fingerprint"


class ResumeConflictError(ValueError):
    """A file in the output folder that a rerun would keep, but that was made from other settings (or cannot
    be checked); names the file and what differs. ``overwrite=True`` (``--overwrite``) redoes such files."""


class SchedulerUnreachableError(ConnectionError):
    """The Dask scheduler did not answer within the connect timeout."""


def _digest(value: Any) -> str:
    text = json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def sequence_fingerprint(spec: SimulationSpec, *, seed: int, rig: Rig | None = None) -> dict[str, Any]:
    """What a simulated file was made from, for checking a resumed run: a SHA-256 over the resolved spec,
    the rig it loads, the seed, the frame count, the sequence-format version and the vocalgrid version,
    with each part kept beside it (so a mismatch can say what differs)."""
    rig = spec.rig.build() if rig is None else rig
    resolved = spec_to_dict(spec)
    resolved["video"] = {
        k: v for k, v in resolved["video"].items() if k != "frames"
    }  # frames is its own part
    if resolved.get("moved_rig") is None:
        resolved.pop(
            "moved_rig", None
        )  # a spec without the optional section keeps the digest it had before it
    parts: dict[str, Any] = {
        "frames": int(spec.video.frames),
        "seed": int(seed),
        "spec_sha256": _digest(resolved),
        "rig_sha256": _digest(rig_to_dict(rig, provenance_record={})),
        "sequence_format_version": SEQUENCE_FORMAT_VERSION,
        "vocalgrid_version": vocalgrid_version(),
    }
    return {"sha256": _digest(parts), **parts}


_PART_NAMES = {
    "frames": "frames",
    "seed": "seed",
    "spec_sha256": "spec",
    "rig_sha256": "rig",
    "sequence_format_version": "sequence format",
    "vocalgrid_version": "vocalgrid version",
}


def fingerprint_differences(stored: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    """What differs between two fingerprints, in words (``["frames 3 → 4", "seed"]``); empty if they match."""
    if stored.get("sha256") == wanted.get("sha256"):
        return []
    differences = []
    for key, name in _PART_NAMES.items():
        old, new = stored.get(key), wanted.get(key)
        if old == new:
            continue
        if key in ("frames", "sequence_format_version", "vocalgrid_version"):
            differences.append(f"{name} {old} → {new}")
        elif key == "seed":
            differences.append("seed (another --seed or spec seed)")
        else:
            differences.append(f"{name} (edited or another {name})")
    return differences or ["fingerprint"]


@dataclass
class SequenceResult:
    """What :func:`simulate_sequence` did: the file, frame count, and seconds spent per stage."""

    path: Path
    n_frames: int
    seconds: dict[str, float] = field(default_factory=dict)
    skipped: bool = False

    @property
    def frames_per_s(self) -> float:
        total = sum(v for k, v in self.seconds.items() if k in STAGES)
        return self.n_frames / total if total > 0 else float("nan")


def ground_truth_larynx_params(params: LarynxParams) -> LarynxParams:
    """The resolution of the stored true surfaces: coarser than the render mesh, still dense.

    Arcs 0.1 mm (the chord's sagitta on the 1 mm exit arc is 1.3 µm), lines 0.3 mm, A–P 0.3 mm: about 7k
    vertices per fold, so a 100-frame sequence stores about 17 MB of surfaces instead of 40 MB.
    """
    return dataclasses.replace(
        params,
        max_chord_mm=max(params.max_chord_mm, 0.1),
        line_chord_mm=max(params.line_chord_mm, 0.3),
        ap_spacing_mm=max(params.ap_spacing_mm, 0.3),
    )


def _streams(seed: int) -> dict[str, np.random.Generator]:
    names = (
        "motion",
        "laser",
        "shake",
        "speckle",
        "noise",
        "render",
        "texture",
        "rig",
    )  # append only: keeps the others
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: np.random.default_rng(child) for name, child in zip(names, children)}


def sequence_rigs(
    spec: SimulationSpec, *, seed: int, published: Rig | None = None
) -> tuple[Rig, Rig, RigPerturbation | None]:
    """``(published, true, perturbation)``: the rig a sequence's file gives its user, the rig its video is
    rendered through, and the change between them, drawn from the seed's own ``rig`` stream
    (``spec.moved_rig``; without it the two rigs are one and the change is ``None``)."""
    published = spec.rig.build() if published is None else published
    if spec.moved_rig is None:
        return published, published, None
    perturbation = spec.moved_rig.draw(_streams(seed)["rig"])
    return published, perturbation.apply(published), perturbation


def _moved_field_of_view(sensor: Any, perturbation: RigPerturbation | None, shape: tuple[int, int]) -> Any:
    """The sensor with its circular field of view moved by the crop offset (a crop shifts the whole image)."""
    fov = sensor.field_of_view
    if perturbation is None or fov is None or not any(perturbation.principal_offset_px):
        return sensor
    u0, v0, _ = fov.resolve(shape)
    du, dv = perturbation.principal_offset_px
    return dataclasses.replace(
        sensor, field_of_view=dataclasses.replace(fov, centre_uv_px=(u0 + du, v0 + dv))
    )


def _glottis_centre(larynx: Larynx) -> np.ndarray:
    return np.array([0.0, 0.5 * larynx.params.length_mm, 0.0])


@dataclass
class PreparedSequence:
    """A sequence ready to be rendered frame by frame (:func:`prepare_sequence`): its scene, the options of
    :func:`~vocalgrid.simulator.render.render_frame`, its rigs and its motion.

    :meth:`pose` gives frame ``f``'s :class:`~vocalgrid.simulator.render.FramePose`; :attr:`noise_rng` is
    the stream ``render_frame`` draws speckle and sensor noise from (frames must be rendered in order for
    the same bytes).
    """

    spec: SimulationSpec
    seed: int
    published: Rig
    rig: Rig
    perturbation: RigPerturbation | None
    scene: LarynxScene
    options: RenderOptions
    noise_rng: np.random.Generator
    n_frames: int
    setup_s: float
    truth_faces: dict[str, np.ndarray]
    _model: KinematicModel
    _t_s: np.ndarray
    _poses: list[Any]
    _folds: tuple[Any, ...]
    _static_meshes: list[Any]
    _truth_folds: dict[str, Any]
    _areas_mm2: np.ndarray
    _render_seeds: np.ndarray

    def pose(self, f: int, *, previous_beam_uv_px: np.ndarray | None = None) -> FramePose:
        """Frame ``f``'s geometry (deformed folds, moved static tissue, true surfaces) and seeds."""
        if not 0 <= f < self.n_frames:
            raise ValueError(f"frame {f} is not in 0..{self.n_frames - 1}")
        pose, t = self._poses[f], self._t_s[f]
        vertices = {m.name: pose.apply(self._model.deform(m, t).vertices_mm) for m in self._folds}
        if not self.spec.camera_motion.is_static:  # the camera moved: so did the static tissue, in its frame
            vertices.update({m.name: pose.apply(m.vertices_mm) for m in self._static_meshes})
        surfaces = {
            side: pose.apply(self._model.deform(m, t).vertices_mm).astype(np.float32)
            for side, m in self._truth_folds.items()
        }
        return FramePose(
            vertices_mm=vertices,
            surfaces_mm=surfaces,
            glottal_area_mm2=float(self._areas_mm2[f]),
            render_seeds=(int(self._render_seeds[f, 0]), int(self._render_seeds[f, 1])),
            previous_beam_uv_px=previous_beam_uv_px,
        )


def prepare_sequence(spec: SimulationSpec, *, seed: int, name: str = "sequence") -> PreparedSequence:
    """Build what a sequence's frames are rendered from: meshes, motion, camera track, the Mitsuba scene,
    the sensor options; every random stream drawn from ``seed`` as :func:`simulate_sequence` draws them."""
    start = time.perf_counter()
    streams = _streams(seed)
    published, rig, perturbation = sequence_rigs(
        spec, seed=seed
    )  # the scene is rendered through the true rig
    n_frames = spec.video.frames
    shape = rig.camera.image_shape
    problems = render_size_problems(n_frames, shape)
    if problems:
        raise ValueError(f"sequence {name}: {problems[0]}")
    sensor = _moved_field_of_view(spec.sensor, perturbation, shape)

    larynx = build_larynx(spec.larynx)
    truth_larynx = build_larynx(ground_truth_larynx_params(spec.larynx))
    duration_s = n_frames / spec.video.fps
    model = KinematicModel(spec.motion, duration_s=duration_s, rng=streams["motion"])
    t_s = spec.motion.frame_times_s(n_frames)
    base_pose = cam_from_larynx(rig, spec.camera, _glottis_centre(larynx))
    poses = pose_track(base_pose, spec.camera_motion, t_s, rng=streams["shake"])

    powers = spec.laser.beam_powers(rig.projector.n_beams, streams["laser"])
    scene = LarynxScene(
        rig,
        [dataclasses.replace(m, vertices_mm=base_pose.apply(m.vertices_mm)) for m in larynx.meshes],
        appearance=spec.appearance,
        laser=spec.laser,
        beam_powers=powers,
        spp=spec.video.spp,
        texture_rng=streams["texture"],
        instanced=(larynx.left_fold.name, larynx.right_fold.name),  # their BVHs apart from the tissue's
    )
    speckle_bank = (
        SpeckleBank(shape, grain_px=spec.look.speckle_grain_px, rng=streams["speckle"])
        if spec.look.speckle_contrast > 0
        else None
    )
    options = RenderOptions(sensor=sensor, look=spec.look, speckle_bank=speckle_bank)
    options.field_of_view_pixels(shape)  # made here, counted in the set-up
    areas_mm2 = model.glottal_area_mm2(larynx, t_s)
    render_seeds = streams["render"].integers(0, 2**32, (n_frames, 2))
    truth_folds = {"left": truth_larynx.left_fold, "right": truth_larynx.right_fold}
    return PreparedSequence(
        spec=spec,
        seed=seed,
        published=published,
        rig=rig,
        perturbation=perturbation,
        scene=scene,
        options=options,
        noise_rng=streams["noise"],
        n_frames=n_frames,
        setup_s=time.perf_counter() - start,
        truth_faces={side: mesh.faces for side, mesh in truth_folds.items()},
        _model=model,
        _t_s=t_s,
        _poses=list(poses),
        _folds=(larynx.left_fold, larynx.right_fold),
        _static_meshes=[larynx.tissue, larynx.trachea],
        _truth_folds=truth_folds,
        _areas_mm2=areas_mm2,
        _render_seeds=render_seeds,
    )


class SequenceFrames:
    """A prepared sequence's frames, rendered one after the other as :func:`simulate_sequence` renders them.

    Each :meth:`render_next` is :func:`~vocalgrid.simulator.render.render_frame` of the next frame, with the
    previous frame's dots (motion blur) and, from the second frame on, the exposure the first one metered.
    The next frame's pose (numpy: deforming the folds, moving the meshes) is made in a background thread
    while this frame renders; its wait counts in the ``geometry`` stage. Use as a context manager (or call
    :meth:`close`) to end that thread.
    """

    def __init__(self, prepared: PreparedSequence) -> None:
        self.prepared = prepared
        self.options = prepared.options
        self.next_frame = 0
        self._previous_uv: np.ndarray | None = None
        self._ahead = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vocalgrid-pose")
        self._upcoming: Future[FramePose] = self._ahead.submit(prepared.pose, 0)

    def render_next(self, *, finish_next_pose: bool = False) -> RenderedFrame:
        """Render the next frame. ``finish_next_pose`` waits for the following frame's pose before
        returning (and counts it in this frame's ``geometry``), so that no work of ours runs after."""
        f = self.next_frame
        n_frames = self.prepared.n_frames
        if f >= n_frames:
            raise ValueError(f"all {n_frames} frames are rendered")
        tick = time.perf_counter()
        pose = dataclasses.replace(self._upcoming.result(), previous_beam_uv_px=self._previous_uv)
        if f + 1 < n_frames:  # deformed while this frame renders (Dr.Jit lets go of the GIL while it works)
            self._upcoming = self._ahead.submit(self.prepared.pose, f + 1)
        waited = time.perf_counter() - tick
        rendered = render_frame(self.prepared.scene, pose, self.options, rng=self.prepared.noise_rng)
        if finish_next_pose and f + 1 < n_frames:
            tick = time.perf_counter()
            self._upcoming.result()
            waited += time.perf_counter() - tick
        rendered.seconds["geometry"] += waited
        if self.options.exposure_scale is None:
            self.options = dataclasses.replace(self.options, exposure_scale=rendered.exposure_scale)
        self._previous_uv = rendered.truth.beam_uv_px
        self.next_frame = f + 1
        return rendered

    def close(self) -> None:
        """End the background thread (a pose being made is finished first)."""
        self._ahead.shutdown()

    def __enter__(self) -> SequenceFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def simulate_sequence(
    spec: SimulationSpec,
    *,
    seed: int,
    out_path: os.PathLike[str] | str,
    name: str = "sequence",
    progress: Callable[[int, int], None] | None = None,
    extra_provenance: dict[str, Any] | None = None,
) -> SequenceResult:
    """Render one sequence with ground truth and write it to ``out_path`` (atomically).

    Each frame is :func:`~vocalgrid.simulator.render.render_frame` of the :func:`prepare_sequence` scene.

    Parameters
    ----------
    spec : SimulationSpec
        What to render.
    seed : int
        The one seed all randomness derives from.
    out_path : path
        Target ``.h5`` file.
    name : str
        Sequence name (stored in the provenance).
    progress : callable, optional
        ``progress(frames_done, n_frames)`` after each frame.
    extra_provenance : dict, optional
        Added to the file's provenance (e.g. the benchmark name and the swept values).
    """
    seconds = dict.fromkeys(STAGES, 0.0)
    start = time.perf_counter()
    prepared = prepare_sequence(spec, seed=seed, name=name)
    fingerprint = sequence_fingerprint(spec, seed=seed, rig=prepared.published)
    n_frames = prepared.n_frames
    seconds["setup"] = time.perf_counter() - start

    record = provenance(
        seed=seed,
        extra={
            "sequence": name,
            "renderer": spec_to_dict(runtime_info()),
            **(extra_provenance or {}),
            FINGERPRINT_KEY: fingerprint,
        },
    )
    background = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vocalgrid-writer")
    pending: Future[None] = background.submit(lambda: None)
    with SequenceWriter(
        out_path,
        rig=prepared.published,
        true_rig=prepared.rig if prepared.perturbation is not None else None,
        rig_perturbation=prepared.perturbation,
        n_frames=n_frames,
        fps=spec.video.fps,
        with_truth=True,
        surface_faces=prepared.truth_faces,
        provenance_record=record,
        spec=spec_to_dict(spec),
    ) as writer, SequenceFrames(prepared) as frames:
        for f in range(n_frames):
            rendered = frames.render_next()
            for stage, value in rendered.seconds.items():
                seconds[stage] += value
            tock = time.perf_counter()
            if f == 0:  # the first frame metered the exposure: locked from now on
                pending = background.submit(
                    writer.set_provenance, record | {"exposure_scale": rendered.exposure_scale}
                )
            pending.result()  # one frame in flight: compression overlaps the next frame's rendering
            pending = background.submit(writer.write_frame, f, rendered.frame, rendered.truth)
            seconds["write"] += time.perf_counter() - tock
            if progress is not None:
                progress(f + 1, n_frames)
        tick = time.perf_counter()
        pending.result()
    background.shutdown()
    seconds["write"] += time.perf_counter() - tick  # the last frame, the last chunks and the rename
    seconds["total"] = time.perf_counter() - start
    return SequenceResult(path=Path(out_path), n_frames=n_frames, seconds=seconds)


# ------------------------------------------------------------------------------------------- benchmarks


def _job(sequence: SequenceSpec, out_path: str, threads: int, extra: dict[str, Any]) -> SequenceResult:
    """One pure task for a worker process (local pool or Dask): render and write one sequence."""
    if threads > 0:
        set_thread_count(threads)
    return simulate_sequence(
        sequence.spec, seed=sequence.seed, out_path=out_path, name=sequence.name, extra_provenance=extra
    )


def simulate_benchmark(
    benchmark: BenchmarkSpec,
    out_dir: os.PathLike[str] | str,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    scheduler_timeout_s: float = DEFAULT_SCHEDULER_TIMEOUT_S,
    only: Iterable[str] | None = None,
    overwrite: bool = False,
    on_done: Callable[[SequenceResult], None] | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> list[SequenceResult]:
    """Simulate every sequence of ``benchmark`` into ``out_dir/<sequence name>.h5``.

    A rerun resumes: a file that exists is skipped if its fingerprint (:func:`sequence_fingerprint`, stored
    in its provenance) matches this run's; a file made from other settings (frames, seed, an edited spec,
    another rig or vocalgrid version), one without a fingerprint, or one that cannot be read is refused with
    a :class:`ResumeConflictError` before anything is rendered, unless ``overwrite`` is true: then it is
    rendered again (the old file is replaced only when the new one is complete).

    ``workers == 1`` without a scheduler renders in this process (``on_frame`` then reports frames);
    ``workers > 1`` uses a process pool with ``cores // workers`` Dr.Jit threads each; ``scheduler`` (a Dask
    address such as ``tcp://host:8786``) submits the same pure tasks to a Dask distributed cluster instead,
    giving up with a :class:`SchedulerUnreachableError` when it does not answer within
    ``scheduler_timeout_s``.
    """
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if not (math.isfinite(scheduler_timeout_s) and scheduler_timeout_s > 0):
        raise ValueError(
            f"the scheduler timeout must be a positive number of seconds, got {scheduler_timeout_s!r}"
        )
    wanted = set(only) if only is not None else None
    selected = [
        s for s in benchmark.sequences if wanted is None or s.name in wanted or str(s.index) in wanted
    ]
    if wanted is not None and not selected:
        raise ValueError(f"no sequence of {benchmark.name} matches {sorted(wanted)}")
    fingerprints = {}
    for sequence in selected:  # every sequence's rig and size, before anything is written
        try:
            rig = sequence.spec.rig.build()
        except FileFormatError:
            raise
        except ValueError as error:
            raise FileFormatError(benchmark.path, "rig", str(error)) from None
        try:
            sequence_rigs(sequence.spec, seed=sequence.seed, published=rig)  # the moved rig, if any, is a rig
        except ValueError as error:
            raise FileFormatError(benchmark.path, "moved_rig", f"sequence {sequence.name}: {error}") from None
        problems = render_size_problems(sequence.spec.video.frames, rig.camera.image_shape)
        if problems:
            raise ValueError(f"{benchmark.path.name}: sequence {sequence.name}: {problems[0]}")
        fingerprints[sequence.name] = sequence_fingerprint(sequence.spec, seed=sequence.seed, rig=rig)
    out = check_output_folder(out_dir)
    remove_stale_temporaries(out)  # what killed runs left
    todo, skipped, conflicts = [], [], []
    for sequence in selected:
        path = out / f"{sequence.name}.h5"
        if not path.exists():
            todo.append((sequence, path))
            continue
        problem = _resume_problem(path, fingerprints[sequence.name])
        if problem is None:
            skipped.append(SequenceResult(path=path, n_frames=sequence.spec.video.frames, skipped=True))
        elif overwrite:
            logger.info("%s: %s; rendering it again (--overwrite)", path, problem)
            todo.append((sequence, path))
        else:
            conflicts.append((path, problem))
    if conflicts:
        path, problem = conflicts[0]
        more = f" (and {len(conflicts) - 1} more file(s) in {out})" if len(conflicts) > 1 else ""
        raise ResumeConflictError(
            f"{path}: {problem}{more}; nothing was rendered: rerun with --overwrite to redo it (the old file "
            "is replaced only once the new one is complete), or choose another --out"
        )
    results: list[SequenceResult] = []

    def finish(result: SequenceResult) -> None:
        results.append(result)
        if on_done:
            on_done(result)

    extra = {"benchmark": benchmark.name, "benchmark_spec": str(benchmark.path.name)}
    # reach the cluster before reporting anything, so that an unreachable scheduler is the only message
    client = _connect_scheduler(scheduler, scheduler_timeout_s) if scheduler is not None and todo else None
    try:
        for result in skipped:
            finish(result)
        if client is not None:
            futures = [
                client.submit(
                    _job,
                    sequence,
                    str(path),
                    0,
                    extra | _sequence_extra(sequence),
                    pure=False,
                    key=f"simulate-{sequence.name}",
                )
                for sequence, path in todo
            ]
            for future in _as_completed_dask(futures):
                finish(future.result())
        elif scheduler is not None:
            pass  # everything exists and matches: no need to reach the cluster
        elif workers <= 1:
            for sequence, path in todo:
                finish(
                    simulate_sequence(
                        sequence.spec,
                        seed=sequence.seed,
                        out_path=path,
                        name=sequence.name,
                        progress=on_frame,
                        extra_provenance=extra | _sequence_extra(sequence),
                    )
                )
        elif todo:
            threads = threads_per_worker(workers)
            # Ctrl-C is the parent's alone: the workers ignore it (started with it held back, so none takes it
            # while starting) and are ended here, so the one message is the command's "interrupted"
            futures: list[Future] = []
            with ProcessPoolExecutor(
                max_workers=min(workers, len(todo)),
                mp_context=get_context("spawn"),
                initializer=ignore_interrupts,
            ) as pool:
                try:
                    with interrupts_held():
                        futures = [
                            pool.submit(_job, sequence, str(path), threads, extra | _sequence_extra(sequence))
                            for sequence, path in todo
                        ]
                    for future in as_completed(futures):
                        finish(future.result())
                except BaseException as error:
                    for future in futures:
                        future.cancel()
                    if isinstance(error, KeyboardInterrupt):
                        stop_workers(pool)
                    raise
    finally:
        if client is not None:
            client.close()
    return results


def _resume_problem(path: Path, wanted: dict[str, Any]) -> str | None:
    """Why the existing ``path`` cannot be kept as this run's result (``None``: it can)."""
    try:
        with SequenceFile(path) as existing:
            stored = (
                existing.provenance.get(FINGERPRINT_KEY) if isinstance(existing.provenance, dict) else None
            )
    except FileFormatError as error:
        return f"exists but cannot be checked ({error.reason})"
    except OSError as error:
        return f"exists but cannot be read ({error.strerror or error})"
    if not isinstance(stored, dict):
        return (
            "exists without a resume fingerprint (made by an older vocalgrid or another tool), so it cannot "
            "be checked against this run"
        )
    differences = fingerprint_differences(stored, wanted)
    if differences:
        return f"exists but was made with other settings: {', '.join(differences)}"
    return None


def _connect_scheduler(address: str, timeout_s: float) -> Any:
    """A Dask ``Client`` of the scheduler at ``address``, or a one-line error within ``timeout_s`` seconds."""
    try:
        from distributed import Client  # optional: only needed for clusters
    except ImportError:
        raise ValueError(
            "--scheduler needs the 'distributed' package (pip install distributed), or run without it"
        ) from None
    hint = (
        "start the scheduler (dask scheduler) and its workers, check the address and port, or run without "
        "--scheduler"
    )
    try:
        return Client(address, timeout=timeout_s)
    except ValueError as error:  # no port, unknown scheme, ...
        raise ValueError(
            f"--scheduler {address!r} is not a Dask address ({error}); give one such as tcp://host:8786"
        ) from None
    except (OSError, TimeoutError) as error:
        raise SchedulerUnreachableError(
            f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s: {hint} "
            f"(or allow longer with --scheduler-timeout)"
        ) from error
    except Exception as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise SchedulerUnreachableError(
            f"no Dask scheduler answered at {address} ({type(error).__name__}: {reason}): {hint}"
        ) from error


def _sequence_extra(sequence: SequenceSpec) -> dict[str, Any]:
    """Provenance of one sequence of a benchmark: the swept and (if any) the randomised values."""
    return {"swept": sequence.swept, **({"randomized": sequence.randomized} if sequence.randomized else {})}


def _as_completed_dask(futures: list[Any]) -> Iterable[Any]:
    from distributed import as_completed as dask_as_completed

    return dask_as_completed(futures)
