"""Render cost of benchmark specs side by side, in one run: ``python -m vocalgrid.simulator.costs SPEC...``.

Each spec's first sequence is rendered (``--frames`` frames, all ground truth, written to a temporary
file) in its own fresh process, one after the other, so the peak RSS of each is its own; frames/s are
counted after the set-up (meshes, scene, textures), as ``vocalgrid bench simulate`` counts them.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import sys
import tempfile
from pathlib import Path

__all__ = ["render_cost", "compare_render_costs"]


def render_cost(spec: str, frames: int, sequence: int = 0) -> dict[str, float | str]:
    """Render sequence ``sequence`` of ``spec`` for ``frames`` frames in this process; figures as a dict."""
    from .generate import STAGES, simulate_sequence
    from .spec import load_benchmark

    chosen = load_benchmark(spec, frames=frames).sequences[sequence]
    with tempfile.TemporaryDirectory() as folder:
        result = simulate_sequence(chosen.spec, seed=chosen.seed, out_path=Path(folder) / "cost.h5", name=chosen.name)
    figures: dict[str, float | str] = {"spec": spec, "sequence": chosen.name, "frames": float(frames), "spp": float(chosen.spec.video.spp)}
    figures["frames_per_s"] = result.frames_per_s
    figures["setup_s"] = result.seconds["setup"]
    figures.update({f"{stage}_ms_per_frame": 1e3 * result.seconds[stage] / frames for stage in STAGES})
    figures["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return figures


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vocalgrid.simulator.costs", description=__doc__)
    parser.add_argument("specs", nargs="+", help="shipped spec names or TOML files")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--sequence", type=int, default=0)
    args = parser.parse_args(argv)
    rows = compare_render_costs(args.specs, args.frames, args.sequence)
    base = float(rows[0]["frames_per_s"])
    for row in rows:
        row["frames_per_s_relative_to_first"] = float(row["frames_per_s"]) / base
    json.dump(rows, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
