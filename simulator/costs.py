"""Render cost of benchmark specs side by side, in one run: ``python -m vocalgrid.simulator.costs SPEC...``.

Two measurements, the first spec being the reference:

1. **Alternating** (the rate ratio to trust on a shared, busy machine): the specs' first sequences are
   prepared in one process and rendered frame by frame in turn (one frame of each spec, then the next
   frame of each, ...; :class:`~vocalgrid.simulator.generate.SequenceFrames`, all ground truth, not
   written), so that a busy spell slows every spec alike. ``alternating_frames_per_s_relative_to_first``
   is the median over rounds of the first spec's frame time ÷ this spec's.
2. **Separate processes** (peak RSS, and frames/s including the writing): each spec's first sequence is
   rendered (``--frames`` frames, written to a temporary file) in its own fresh process, one after the
   other, so the peak RSS of each is its own; frames/s are counted after the set-up (meshes, scene,
   textures), as ``vocalgrid bench simulate`` counts them. ``--no-separate`` skips this part.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["render_cost", "compare_render_costs", "alternating_render_costs", "cornell_box"]


def cornell_box(
    width_px: int, height_px: int, *, spp: int, max_depth: int | None = None
) -> Callable[[int], np.ndarray]:
    """Mitsuba's own Cornell box as a reference frame for render costs: ``render(seed) -> (H, W) image``.

    The scene is ``mi.cornell_box()`` as shipped (its ``path`` integrator of depth 8) with the film made
    ``width_px × height_px`` (luminance in a mono variant) and ``spp`` samples per pixel; ``max_depth``
    changes the integrator's depth. ``render`` is ``mi.render`` read back into numpy.
    """
    from .runtime import import_mitsuba

    mi = import_mitsuba()
    description = mi.cornell_box()
    film = description["sensor"]["film"]
    film["width"], film["height"] = int(width_px), int(height_px)
    if "mono" in mi.variant():
        film["pixel_format"] = "luminance"  # what a mono variant renders anyway (without its warning)
    description["sensor"]["sampler"]["sample_count"] = int(spp)
    if max_depth is not None:
        description["integrator"]["max_depth"] = int(max_depth)
    scene = mi.load_dict(description)

    def render(seed: int) -> np.ndarray:
        return np.asarray(mi.render(scene, spp=int(spp), seed=int(seed)), dtype=np.float32)[..., 0]

    return render


def render_cost(spec: str, frames: int, sequence: int = 0) -> dict[str, float | str]:
    """Render sequence ``sequence`` of ``spec`` for ``frames`` frames in this process; figures as a dict."""
    from .generate import STAGES, simulate_sequence
    from .spec import load_benchmark

    chosen = load_benchmark(spec, frames=frames).sequences[sequence]
    with tempfile.TemporaryDirectory() as folder:
        result = simulate_sequence(
            chosen.spec, seed=chosen.seed, out_path=Path(folder) / "cost.h5", name=chosen.name
        )
    figures: dict[str, float | str] = {
        "spec": spec,
        "sequence": chosen.name,
        "frames": float(frames),
        "spp": float(chosen.spec.video.spp),
    }
    figures["frames_per_s"] = result.frames_per_s
    figures["setup_s"] = result.seconds["setup"]
    figures.update({f"{stage}_ms_per_frame": 1e3 * result.seconds[stage] / frames for stage in STAGES})
    figures["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return figures


def alternating_render_costs(
    specs: list[str], frames: int, sequence: int = 0
) -> list[dict[str, float | str]]:
    """Render sequence ``sequence`` of every spec in this process, one frame of each in turn; per spec the
    median frame time and stages (the first frame, which compiles the kernels, left out) and the median over
    rounds of the first spec's frame time ÷ this spec's."""
    from .generate import SequenceFrames, prepare_sequence
    from .render import FRAME_STAGES
    from .spec import load_benchmark

    chosen = [load_benchmark(spec, frames=frames).sequences[sequence] for spec in specs]
    prepared = [prepare_sequence(c.spec, seed=c.seed, name=c.name) for c in chosen]
    renderers = [SequenceFrames(p) for p in prepared]
    times = [{key: [] for key in ("frame", *FRAME_STAGES)} for _ in specs]
    try:
        for _ in range(frames):
            for frames_of, spent in zip(renderers, times):
                start = time.perf_counter()
                rendered = frames_of.render_next(finish_next_pose=True)
                spent["frame"].append(time.perf_counter() - start)
                for stage in FRAME_STAGES:
                    spent[stage].append(rendered.seconds[stage])
    finally:
        for frames_of in renderers:
            frames_of.close()
    kept = slice(1, None) if frames > 2 else slice(None)
    first = np.asarray(times[0]["frame"][kept])
    rows: list[dict[str, float | str]] = []
    for spec, c, spent in zip(specs, chosen, times):
        frame_s = np.asarray(spent["frame"][kept])
        row: dict[str, float | str] = {
            "spec": spec,
            "sequence": c.name,
            "frames": float(frames),
            "spp": float(c.spec.video.spp),
        }
        row["alternating_frames_per_s"] = 1.0 / float(np.median(frame_s))
        row["alternating_frames_per_s_relative_to_first"] = float(np.median(first / frame_s))
        row.update(
            {f"alternating_{stage}_ms": 1e3 * float(np.median(spent[stage][kept])) for stage in FRAME_STAGES}
        )
        rows.append(row)
    return rows


def _child(spec: str, frames: int, sequence: int, queue: multiprocessing.Queue) -> None:
    queue.put(render_cost(spec, frames, sequence))


def compare_render_costs(specs: list[str], frames: int, sequence: int = 0) -> list[dict[str, float | str]]:
    """:func:`render_cost` of every spec, each in a fresh spawned process, one after the other."""
    context = multiprocessing.get_context("spawn")
    out = []
    for spec in specs:
        queue = context.Queue()
        process = context.Process(target=_child, args=(spec, frames, sequence, queue))
        process.start()
        out.append(queue.get())
        process.join()
    return out


def _alternating_child(specs: list[str], frames: int, sequence: int, queue: multiprocessing.Queue) -> None:
    queue.put(alternating_render_costs(specs, frames, sequence))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vocalgrid.simulator.costs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument(
        "specs", nargs="+", help="shipped spec names or TOML files; the first is the reference"
    )
    parser.add_argument("--frames", type=int, default=40, help="frames per spec (default 40)")
    parser.add_argument("--sequence", type=int, default=0, help="which sequence of each spec (default 0)")
    parser.add_argument(
        "--no-separate",
        action="store_true",
        help="only the alternating run (no per-spec processes, no peak RSS)",
    )
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"--frames must be at least 1, got {args.frames}")
    context = multiprocessing.get_context("spawn")  # a fresh process: its RSS does not inflate the others'
    queue = context.Queue()
    process = context.Process(target=_alternating_child, args=(args.specs, args.frames, args.sequence, queue))
    process.start()
    rows = queue.get()
    process.join()
    if not args.no_separate:
        separate = compare_render_costs(args.specs, args.frames, args.sequence)
        base = float(separate[0]["frames_per_s"])
        for row, alone in zip(rows, separate):
            alone["frames_per_s_relative_to_first"] = float(alone["frames_per_s"]) / base
            row.update({key: value for key, value in alone.items() if key not in row})
    json.dump(rows, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
