"""``vocalgrid bench STAGE [--json]``: speed and memory figures of a stage (benchmarks, not tests).

Each stage is timed as the best of several repeats (these machines are noisy) and reports peak RSS.
``label-turned-lpu`` is an accuracy figure instead: ``--repeats`` seeds × ``--frames`` synthetic frames whose
LPU is turned against the rig (``vocalgrid bench label-turned-lpu --repeats 3 --frames 10``);
``label-turned-renders`` is its realistic counterpart: ``--repeats`` rendered ``invivo-real`` sequences of
``--frames`` frames whose LPU is turned by 2°
(``vocalgrid bench label-turned-renders --repeats 16 --frames 2``; Mitsuba on the CPU, about 5 s per
sequence); ``label-moved-lpu`` is the same through rigs moved as real ones move (LPU roll ±8°, tilt ±2°, crop
±20 px, baseline ±1 mm); ``label-split-lattice`` labels frames of two folds either side of a dark glottis
through such rigs, each as ``vocalgrid label`` does a single image (``vocalgrid bench label-split-lattice
--repeats 2 --frames 10``: about 1.5 s per frame), ``label-split-tilted`` the same with the folds seen at
about 22° across the glottis; ``label-moved-renders`` labels ``--repeats`` rendered
``invivo-moved`` videos (rigs moved as real ones do) with their published rig and reports the exact-index,
refused and confidently-wrong shares and the index confidence's calibration
(``vocalgrid bench label-moved-renders --repeats 240 --frames 4``: about 10 s per video); ``calibrate`` times
``vocalgrid calibrate camera`` against plain OpenCV (``findChessboardCorners`` + ``cornerSubPix`` +
``calibrateCamera``) on the same twenty generated 1664 × 1232 px checkerboard views in the same run, with both
focal lengths (``vocalgrid bench calibrate --repeats 3``); ``simulate`` renders ``invivo-hle`` and then
renders it again frame by frame, each frame alternated with a plain Mitsuba Cornell-box frame of the same size
and spp, and prints the ratio, then renders ``invivo-real`` and ``invivo-hle`` frame by frame in turn and
prints the realistic spec's rate over the boxy one's (``vocalgrid bench simulate --frames 40``).
"""

from __future__ import annotations

import argparse

from vocalgrid.workflows.bench import STAGES
from vocalgrid.workflows.bench import run_bench as bench

from ._common import print_json


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("bench", help="measure the speed and memory of a stage", description=__doc__)
    parser.add_argument("stage", choices=sorted(STAGES), help="what to measure")
    parser.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="timed repeats; the best is reported (default 5; label-turned-lpu: seeds; label-turned-renders, "
        "label-moved-renders: videos)",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=40,
        help="frames to render for 'simulate' and the memory stages (default 40; label-turned-lpu: frames "
        "per seed; label-turned-renders: frames per sequence)",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(run=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    report = bench(args.stage, repeats=args.repeats, frames=args.frames)
    if args.json:
        print_json(report)
    else:
        print(f"vocalgrid bench {args.stage}")
        width = max([28, *map(len, report["figures"])])
        for key, value in report["figures"].items():
            print(
                f"  {key:<{width}} {value:>14,.1f}"
                if abs(value) >= 100 or value == 0
                else f"  {key:<{width}} {value:>14.4g}"
            )
        figures = report["figures"]
        if "full_gt_frame_over_cornell_box" in figures:
            print(
                f"  a full-ground-truth frame takes {figures['full_gt_frame_over_cornell_box']:.2f} × a "
                "plain Mitsuba Cornell-box frame of the same size and spp "
                f"({figures['full_gt_frame_over_depth_matched_cornell_box']:.2f} × one of the tissue pass's "
                f"path depth {figures['depth_matched_cornell_box_max_depth']:.0f}), alternating in this run"
            )
        if "invivo_real_over_invivo_hle_frames_per_s" in figures:
            print(
                "  the realistic invivo-real renders at "
                f"{figures['invivo_real_over_invivo_hle_frames_per_s']:.2f} × the frame rate "
                "of invivo-hle (all ground truth), alternating frame by frame in this run"
            )
        before, after = report["reference_loop_s"]
        print(
            f"  (this machine's reference loop: {before:.3f} s before, {after:.3f} s after; slower means a "
            "busy spell)"
        )
    return 0
