"""``vocalgrid demo``: the main job on the embedded default rig.

For now the end-to-end path is the geometry: the HLE rig is summarised, written in both file layouts, read
back and checked, its beams are projected and triangulated back, and a picture of the grid's epipolar
segments is drawn. Later stages (simulate → label → reconstruct → evaluate) join as they land.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vocalgrid.datasets import load_rig, write_hle_pair, write_rig_json
from vocalgrid.toolkit.geometry import Plane, rig_preset
from vocalgrid.toolkit.visualization import draw_grid_overlay

from .rig import _write_png


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("demo", help="run the main job on the embedded default (what 'make demo' runs)", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="output folder (default demo-output)")
    parser.add_argument("--rig", default="hle", help="rig preset or rig JSON (default: the embedded HLE rig)")
    parser.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    rig = load_rig(args.rig)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"vocalgrid demo: rig {args.rig!r} → {out}/")

    rig_path = out / "rig.json"
    write_rig_json(rig, rig_path)
    write_hle_pair(rig, out / "camera_calibration.json", out / "laser_calibration.json")
    reread = load_rig(camera=out / "camera_calibration.json", laser=out / "laser_calibration.json")
    beam_error = float(np.abs(reread.beams()[1] - rig.beams()[1]).max())

    rows = []
    for depth in (40.0, 50.0, 65.0, 80.0):
        hits = rig.beam_hits(Plane.at_depth(depth))
        seen = np.flatnonzero(hits.inside)
        back = rig.triangulate(hits.uv_px[seen], seen)
        error_mm = float(np.abs(back.xyz_mm - hits.xyz_mm[seen]).max()) if len(seen) else float("nan")
        footprint = rig.footprint(depth)
        rows.append((depth, len(seen), footprint.spacing_x_px, footprint.spacing_y_px, error_mm))
    picture = out / "grid_overlay.png"
    _write_png(picture, draw_grid_overlay(rig, depths_mm=(50.0, 80.0)))

    print(f"{'depth':>8}  {'dots inside':>11}  {'spacing px':>12}  {'triangulation round trip':>24}")
    for depth, n_inside, sx, sy, err in rows:
        print(f"{depth:>5.0f} mm  {n_inside:>11d}  {sx:>5.2f}, {sy:<5.2f}  {err:>21.2e} mm")
    print(f"rig files re-read with max beam-direction difference {beam_error:.1e}")
    print("wrote:")
    for path in (rig_path, out / "camera_calibration.json", out / "laser_calibration.json", picture):
        print(f"  {path}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0
