"""``vocalgrid demo``: the main job on the embedded default, end to end as far as it exists.

1. the HLE rig (embedded preset): summarised, written in both file layouts, read back and checked; its beams
   projected and triangulated back; a picture of the grid's epipolar segments;
2. a short in-vivo-like video simulated with the HLE rig (Mitsuba, CPU) with complete ground truth, checked
   with the sequence validator, previewed as a picture and exported in the HLE dataset's layout.

Later stages (label → reconstruct → evaluate) join as they land.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from vocalgrid.datasets import load_rig, validate_sequence, write_hle_pair, write_rig_json
from vocalgrid.toolkit.geometry import Plane
from vocalgrid.toolkit.visualization import draw_dots_overlay, draw_grid_overlay

from .rig import _write_png


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "demo", help="run the main job on the embedded default (what 'make demo' runs)", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="output folder (default demo-output)")
    parser.add_argument("--frames", type=int, default=60, help="frames of the simulated video (default 60)")
    parser.set_defaults(run=run_demo)


def _rig_part(out: Path) -> list[Path]:
    rig = load_rig("hle")
    rig_path = out / "rig.json"
    write_rig_json(rig, rig_path)
    write_hle_pair(rig, out / "camera_calibration.json", out / "laser_calibration.json")
    reread = load_rig(camera=out / "camera_calibration.json", laser=out / "laser_calibration.json")
    beam_error = float(np.abs(reread.beams()[1] - rig.beams()[1]).max())
    print("1. the HLE rig")
    print(f"   {'depth':>8}  {'dots inside':>11}  {'spacing px':>12}  {'triangulation round trip':>24}")
    for depth in (40.0, 50.0, 65.0, 80.0):
        hits = rig.beam_hits(Plane.at_depth(depth))
        seen = np.flatnonzero(hits.inside)
        back = rig.triangulate(hits.uv_px[seen], seen)
        error_mm = float(np.abs(back.xyz_mm - hits.xyz_mm[seen]).max()) if len(seen) else float("nan")
        footprint = rig.footprint(depth)
        print(f"   {depth:>5.0f} mm  {len(seen):>11d}  {footprint.spacing_x_px:>5.2f}, {footprint.spacing_y_px:<5.2f}  {error_mm:>21.2e} mm")
    print(f"   rig files re-read with max beam-direction difference {beam_error:.1e}")
    picture = out / "grid_overlay.png"
    _write_png(picture, draw_grid_overlay(rig, depths_mm=(50.0, 80.0)))
    return [rig_path, out / "camera_calibration.json", out / "laser_calibration.json", picture]


def _simulation_part(out: Path, frames: int) -> list[Path]:
    from vocalgrid.datasets import read_sequence
    from vocalgrid.datasets.hle_export import export_hle
    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark

    sequence = load_benchmark("invivo-hle", frames=frames).sequences[0]
    path = out / f"{sequence.name}.h5"
    print(f"2. simulating {frames} frames of {sequence.name} (HLE rig, Mitsuba on the CPU)")
    with tqdm(total=frames, unit="frame", file=sys.stderr, desc="   render") as bar:
        result = simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path, name=sequence.name, progress=lambda done, total: bar.update(1))
    problems = validate_sequence(path)
    data = read_sequence(path)
    visible = data.gt["beam_visible"].sum(axis=(1, 2))
    area = data.gt["glottal_area_mm2"]
    print(f"   {result.frames_per_s:.1f} frames/s after {result.seconds['setup']:.1f} s of set-up; file validated: {'ok' if not problems else problems}")
    print(f"   visible dots per frame {visible.min()}–{visible.max()}; glottal area {area.min():.2f}–{area.max():.2f} mm²")
    open_frame = int(np.argmax(area))
    closed_frame = int(np.argmin(area))
    tiles = [
        draw_dots_overlay(data.frames[f], data.gt["beam_uv_px"][f], grid_shape=data.rig.grid_shape, labels=data.gt["labels"][f])
        for f in (closed_frame, open_frame)
    ]
    plain = [cv2.resize(np.repeat(data.frames[f][..., None], 3, -1), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) for f in (closed_frame, open_frame)]
    preview = out / "simulated_frames.png"
    _write_png(preview, np.hstack([plain[0], tiles[0], plain[1], tiles[1]]))
    exported = export_hle(path, out / "hle-export", video="avi")
    print(f"   frames {closed_frame} (most closed) and {open_frame} (most open) drawn with their true dots; exported to HLE layout")
    return [path, preview, *exported]


def run_demo(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"vocalgrid demo → {out}/")
    written = _rig_part(out) + _simulation_part(out, args.frames)
    print("wrote:")
    for path in written:
        print(f"  {path}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0
