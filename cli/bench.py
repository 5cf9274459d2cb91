"""``vocalgrid bench STAGE [--json]``: speed and memory figures of a stage (benchmarks, not tests).

Each stage is timed as the best of several repeats (these machines are noisy) and reports peak RSS.
"""

from __future__ import annotations

import argparse
import platform
import resource
import time
from collections.abc import Callable

import numpy as np

from vocalgrid.toolkit.geometry import Plane, hle_rig

from ._common import print_json


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("bench", help="measure the speed and memory of a stage", description=__doc__)
    parser.add_argument("stage", choices=sorted(STAGES), help="what to measure")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats; the best is reported (default 5)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(run=run_bench)


def _best_seconds(work: Callable[[], object], repeats: int) -> float:
    work()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - start)
    return best


def bench_geometry(repeats: int) -> dict[str, float]:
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


STAGES: dict[str, Callable[[int], dict[str, float]]] = {"geometry": bench_geometry}


def run_bench(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        raise ValueError(f"--repeats must be at least 1, got {args.repeats}")
    figures = STAGES[args.stage](args.repeats)
    figures["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    report = {"stage": args.stage, "machine": f"{platform.machine()} {platform.processor() or ''}".strip(), "figures": figures}
    if args.json:
        print_json(report)
    else:
        print(f"vocalgrid bench {args.stage} (best of {args.repeats})")
        for key, value in figures.items():
            print(f"  {key:<28} {value:>14,.1f}")
    return 0
