"""``vocalgrid evaluate detection``: glottis segmentation (IoU, Dice) and dot detection (P / R / F1 at 1 and
2 px, localisation error) on simulated sequences, run as ``vocalgrid label`` runs them.

A sequence whose ground truth has no visible dot (``gt/beam_uv_px`` all NaN in the frames scored) has no
detection score: its P, R and F1 are n/a (null in --json, with a note), and it is left out of their means."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser(
        "detection",
        help="score glottis segmentation and dot detection against ground truth",
        description=__doc__,
    )
    parser.add_argument(
        "paths", nargs="+", type=Path, metavar="PATH", help="sequence .h5 files or folders of them"
    )
    parser.add_argument(
        "--frames", type=int, metavar="N", help="score only the first N frames of each sequence"
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.evaluate_detection import evaluate_detection

    files = sorted(f for p in args.paths for f in ([*sorted(p.glob("*.h5"))] if p.is_dir() else [p]))
    if not files:
        raise ValueError("no sequence files found in " + ", ".join(map(str, args.paths)))
    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    with tqdm(total=len(files), unit="seq", file=sys.stderr, desc="scoring") as bar:
        runs = evaluate_detection(files, frames=args.frames, progress=lambda done, total: bar.update(1))
    rows = [
        {
            "sequence": r.path.name,
            "frames": r.n_frames,
            **{
                f"{key}_{tol:g}px": getattr(r.detection[tol], key)
                for tol in (1.0, 2.0)
                for key in ("precision", "recall", "f1")
            },
            "error_px": r.detection[2.0].mean_error_px,
            "iou": r.segmentation.iou,
            "dice": r.segmentation.dice,
        }
        for r in runs
    ]
    detection_keys = [
        key for key in rows[0] if key.startswith(("precision_", "recall_", "f1_")) or key == "error_px"
    ]
    for r, row in zip(runs, rows):
        if r.detection[2.0].n_true == 0:  # nothing to match: no score, not "P 0, R nan"
            row.update({key: float("nan") for key in detection_keys})
            row["note"] = (
                f"no true dots: gt/beam_uv_px shows no dot in the {r.n_frames} frame(s) scored, so P, R and "
                f"F1 are undefined ({r.detection[2.0].n_detected} detections, nothing to match them with); "
                "left out of the means"
            )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a mean over no scored sequence is NaN (printed n/a)
        mean = {
            key: float(np.nanmean([row[key] for row in rows]))
            for key in rows[0]
            if key not in ("sequence", "frames", "note")
        }
    if args.json:
        print_json({"sequences": rows, "mean": mean})
        return 0
    header = (f"{'sequence':<48} {'P@1':>5} {'R@1':>5} {'F1@1':>5} {'P@2':>5} {'R@2':>5} {'F1@2':>5} "
              f"{'err px':>6} {'IoU':>5} {'Dice':>5}")
    print(header)
    for row in [*rows, {"sequence": "mean", **mean}]:
        print(
            f"{row['sequence'][:48]:<48} {_cell(row['precision_1px'])} {_cell(row['recall_1px'])} "
            f"{_cell(row['f1_1px'])} {_cell(row['precision_2px'])} {_cell(row['recall_2px'])} "
            f"{_cell(row['f1_2px'])} {_cell(row['error_px'], 6, '.2f')} {_cell(row['iou'])} "
            f"{_cell(row['dice'])}"
        )
    for row in rows:
        if "note" in row:
            print(f"{row['sequence']}: {row['note']}")
    return 0


def _cell(value: float, width: int = 5, spec: str = ".3f") -> str:
    return f"{value:>{width}{spec}}" if np.isfinite(value) else f"{'n/a':>{width}}"
