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
import logging
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from vocalgrid.datasets import FrameTruth, SequenceWriter, provenance

from .anatomy import Larynx, LarynxParams, build_larynx
from .motion import KinematicModel
from .pose import cam_from_larynx, pose_track
from .postprocess import SpeckleBank, compose_frame, field_of_view_mask, inside_field_of_view
from .runtime import runtime_info, set_thread_count, threads_per_worker
from .scene import LarynxScene
from .spec import BenchmarkSpec, SequenceSpec, SimulationSpec, spec_to_dict

__all__ = ["SequenceResult", "simulate_sequence", "simulate_benchmark", "ground_truth_larynx_params", "STAGES"]

logger = logging.getLogger(__name__)

#: Timed stages of a frame, in order.
STAGES = ("geometry", "ground_truth", "tissue_pass", "laser_pass", "post", "write")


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
    names = ("motion", "laser", "shake", "speckle", "noise", "render", "texture")  # append only: keeps the others
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: np.random.default_rng(child) for name, child in zip(names, children)}


def _glottis_centre(larynx: Larynx) -> np.ndarray:
    return np.array([0.0, 0.5 * larynx.params.length_mm, 0.0])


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
    streams = _streams(seed)
    rig = spec.rig.build()
    n_frames = spec.video.frames
    camera = rig.camera
    shape = camera.image_shape

    larynx = build_larynx(spec.larynx)
    truth_larynx = build_larynx(ground_truth_larynx_params(spec.larynx))
    duration_s = n_frames / spec.video.fps
    model = KinematicModel(spec.motion, duration_s=duration_s, rng=streams["motion"])
    t_s = spec.motion.frame_times_s(n_frames)
    base_pose = cam_from_larynx(rig, spec.camera, _glottis_centre(larynx))
    poses = pose_track(base_pose, spec.camera_motion, t_s, rng=streams["shake"])
    static_meshes = [larynx.tissue, larynx.trachea]

    powers = spec.laser.beam_powers(rig.projector.n_beams, streams["laser"])
    scene = LarynxScene(
        rig,
        [dataclasses.replace(m, vertices_mm=base_pose.apply(m.vertices_mm)) for m in larynx.meshes],
        appearance=spec.appearance,
        laser=spec.laser,
        beam_powers=powers,
        spp=spec.video.spp,
        texture_rng=streams["texture"],
    )
    fov = spec.sensor.field_of_view
    fov_pixels = field_of_view_mask(shape, fov) if fov is not None else np.ones(shape, bool)
    speckle_bank = SpeckleBank(shape, grain_px=spec.look.speckle_grain_px, rng=streams["speckle"]) if spec.look.speckle_contrast > 0 else None
    areas_mm2 = model.glottal_area_mm2(larynx, t_s)
    render_seeds = streams["render"].integers(0, 2**32, (n_frames, 2))
    folds = (larynx.left_fold, larynx.right_fold)
    truth_folds = {"left": truth_larynx.left_fold, "right": truth_larynx.right_fold}
    seconds["setup"] = time.perf_counter() - start

    record = provenance(seed=seed, extra={"sequence": name, "renderer": spec_to_dict(runtime_info()), **(extra_provenance or {})})
    nx, ny = rig.grid_shape
    exposure: float | None = None
    previous_uv: np.ndarray | None = None  # the true dots of the previous frame (motion blur)
    background = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vocalgrid-writer")
    pending: Future[None] = background.submit(lambda: None)
    with SequenceWriter(
        out_path,
        rig=rig,
        n_frames=n_frames,
        fps=spec.video.fps,
        with_truth=True,
        surface_faces={side: mesh.faces for side, mesh in truth_folds.items()},
        provenance_record=record,
        spec=spec_to_dict(spec),
    ) as writer:
        for f in range(n_frames):
            tick = time.perf_counter()
            pose = poses[f]
            vertices = {m.name: pose.apply(model.deform(m, t_s[f]).vertices_mm) for m in folds}
            if not spec.camera_motion.is_static:  # the camera moved: so did the static tissue, in its frame
                vertices.update({m.name: pose.apply(m.vertices_mm) for m in static_meshes})
            scene.set_vertices(vertices)
            surfaces = {side: pose.apply(model.deform(m, t_s[f]).vertices_mm).astype(np.float32) for side, m in truth_folds.items()}
            tock = time.perf_counter()
            seconds["geometry"] += tock - tick

            beams = scene.beam_truth()
            pixels = scene.pixel_truth()
            uv = camera.project(beams.xyz_mm)
            visible = beams.unoccluded & camera.contains(uv) & inside_field_of_view(uv, fov, shape)
            uv[~visible] = np.nan
            labels = np.where(fov_pixels, pixels.labels, 0).astype(np.uint8)
            depth = np.where(fov_pixels, pixels.depth_mm, np.nan).astype(np.float32)
            tick = time.perf_counter()
            seconds["ground_truth"] += tick - tock

            tissue = scene.render_tissue(seed=int(render_seeds[f, 0]))
            tock = time.perf_counter()
            seconds["tissue_pass"] += tock - tick
            laser = scene.render_laser(seed=int(render_seeds[f, 1]))
            tick = time.perf_counter()
            seconds["laser_pass"] += tick - tock
            if exposure is None:
                exposure = _auto_exposure(tissue, labels, spec.sensor.auto_exposure_target)
                pending = background.submit(writer.set_provenance, record | {"exposure_scale": exposure})
            tissue *= exposure
            laser *= exposure

            dot_motion = None
            if spec.sensor.exposure_fraction > 0 and previous_uv is not None:
                dot_motion = (uv, uv - previous_uv)  # NaN where a dot is not seen in both frames: left sharp
            previous_uv = uv
            frame = compose_frame(tissue, laser, sensor=spec.sensor, look=spec.look, rng=streams["noise"], speckle_bank=speckle_bank,
                                  dot_motion=dot_motion)  # fmt: skip
            tock = time.perf_counter()
            seconds["post"] += tock - tick

            truth = FrameTruth(
                beam_uv_px=uv.reshape(nx, ny, 2),
                beam_xyz_mm=beams.xyz_mm.reshape(nx, ny, 3),
                beam_visible=visible.reshape(nx, ny),
                beam_label=beams.label.reshape(nx, ny),
                depth_mm=depth,
                labels=labels,
                surfaces_mm=surfaces,
                glottal_area_px=float(np.count_nonzero(labels == 1)),
                glottal_area_mm2=float(areas_mm2[f]),
            )
            pending.result()  # one frame in flight: compression overlaps the next frame's rendering
            pending = background.submit(writer.write_frame, f, frame, truth)
            seconds["write"] += time.perf_counter() - tock
            if progress is not None:
                progress(f + 1, n_frames)
        tick = time.perf_counter()
        pending.result()
    background.shutdown()
    seconds["write"] += time.perf_counter() - tick  # the last frame, the last chunks and the rename
    seconds["total"] = time.perf_counter() - start
    return SequenceResult(path=Path(out_path), n_frames=n_frames, seconds=seconds)


def _auto_exposure(tissue: np.ndarray, labels: np.ndarray, target: float | None) -> float:
    """The locked exposure factor: the folds' median tissue radiance → ``target`` (1 when off or unmetered)."""
    if target is None:
        return 1.0
    metered = tissue[(labels == 2) | (labels == 3)]
    if metered.size < 100:  # folds barely in view: meter all lit tissue instead
        metered = tissue[labels > 0]
    level = float(np.median(metered)) if metered.size else 0.0
    return target / level if level > 0 else 1.0


# ------------------------------------------------------------------------------------------- benchmarks


def _job(sequence: SequenceSpec, out_path: str, threads: int, extra: dict[str, Any]) -> SequenceResult:
    """One pure task for a worker process (local pool or Dask): render and write one sequence."""
    if threads > 0:
        set_thread_count(threads)
    return simulate_sequence(sequence.spec, seed=sequence.seed, out_path=out_path, name=sequence.name, extra_provenance=extra)


def simulate_benchmark(
    benchmark: BenchmarkSpec,
    out_dir: os.PathLike[str] | str,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    only: Iterable[str] | None = None,
    on_done: Callable[[SequenceResult], None] | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> list[SequenceResult]:
    """Simulate every sequence of ``benchmark`` into ``out_dir/<sequence name>.h5``.

    Finished files are skipped (a rerun resumes). ``workers == 1`` without a scheduler renders in this
    process (``on_frame`` then reports frames); ``workers > 1`` uses a process pool with
    ``cores // workers`` Dr.Jit threads each; ``scheduler`` (a Dask address such as ``tcp://host:8786``)
    submits the same pure tasks to a Dask distributed cluster instead.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wanted = set(only) if only is not None else None
    todo, results = [], []
    for sequence in benchmark.sequences:
        if wanted is not None and sequence.name not in wanted and str(sequence.index) not in wanted:
            continue
        path = out / f"{sequence.name}.h5"
        if path.exists():
            result = SequenceResult(path=path, n_frames=sequence.spec.video.frames, skipped=True)
            results.append(result)
            if on_done:
                on_done(result)
            continue
        for stale in out.glob(f".{path.name}.*.part"):  # left by a killed run
            stale.unlink(missing_ok=True)
        todo.append((sequence, path))
    if wanted is not None and not todo and not results:
        raise ValueError(f"no sequence of {benchmark.name} matches {sorted(wanted)}")
    extra = {"benchmark": benchmark.name, "benchmark_spec": str(benchmark.path.name)}

    def finish(result: SequenceResult) -> None:
        results.append(result)
        if on_done:
            on_done(result)

    if scheduler is not None:
        from distributed import Client  # optional: only needed for clusters

        with Client(scheduler) as client:
            futures = [
                client.submit(_job, sequence, str(path), 0, extra | _sequence_extra(sequence), pure=False, key=f"simulate-{sequence.name}")
                for sequence, path in todo
            ]
            for future in _as_completed_dask(futures):
                finish(future.result())
    elif workers <= 1:
        for sequence, path in todo:
            finish(
                simulate_sequence(
                    sequence.spec, seed=sequence.seed, out_path=path, name=sequence.name, progress=on_frame,
                    extra_provenance=extra | _sequence_extra(sequence),
                )
            )
    else:
        threads = threads_per_worker(workers)
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_job, sequence, str(path), threads, extra | _sequence_extra(sequence)) for sequence, path in todo]
            try:
                for future in as_completed(futures):
                    finish(future.result())
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
    return results


def _sequence_extra(sequence: SequenceSpec) -> dict[str, Any]:
    """Provenance of one sequence of a benchmark: the swept and (if any) the randomised values."""
    return {"swept": sequence.swept, **({"randomized": sequence.randomized} if sequence.randomized else {})}


def _as_completed_dask(futures: list[Any]) -> Iterable[Any]:
    from distributed import as_completed as dask_as_completed

    return dask_as_completed(futures)
