"""``vocalgrid evaluate reconstruction --pred DIR --gt SEQUENCE.h5``: surface error of a reconstruction in mm.

Point-to-surface distances from the fitted to the true surface and back (mean, median, P95, Hausdorff),
the Chamfer distance (sum of the two one-sided mean unsquared point-to-surface distances), per-dot
triangulation error by depth, and the error of each measurement. The compared region is the part of the
true surface the camera sees and the laser grid samples (see ``vocalgrid.workflows.evaluate_reconstruction``).
Beside it, the visible-surface error: every fold pixel the camera sees, its true depth back-projected, its
distance to the fitted fold, with the medial-edge band next to the glottis reported separately.

A reconstruction of another video than SEQUENCE.h5 is refused (by the fingerprint of its video's frames that
``vocalgrid reconstruct`` keeps in the provenance of ``surfaces.h5``; an older file without one is scored
with a warning).
"""

from __future__ import annotations

import argparse
import sys

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser(
        "reconstruction", help="surface error (mm) of 'vocalgrid reconstruct' output", description=__doc__
    )
    parser.add_argument(
        "--pred",
        required=True,
        metavar="DIR",
        help="folder written by 'vocalgrid reconstruct' (or its surfaces.h5)",
    )
    parser.add_argument(
        "--gt", required=True, metavar="SEQUENCE.h5", help="the simulated sequence with true surfaces"
    )
    parser.add_argument(
        "--frame-step", type=int, default=1, help="score every N-th frame's surfaces (default 1)"
    )
    parser.add_argument(
        "--support-factor",
        type=float,
        default=1.0,
        help="compared region: within this many dot spacings of a dot (default 1)",
    )
    parser.add_argument(
        "--band-px",
        type=float,
        default=3.0,
        help="visible surface: width of the medial-edge band next to the glottis (default 3 px)",
    )
    parser.add_argument("--json", action="store_true", help="the full report as JSON")
    parser.set_defaults(run=run_evaluate)


def run_evaluate(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.evaluate_reconstruction import evaluate_reconstruction

    report = evaluate_reconstruction(
        args.pred,
        args.gt,
        frame_step=args.frame_step,
        support_factor=args.support_factor,
        band_px=args.band_px,
    )
    for warning in report["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        print_json(report)
        return 0
    print(f"vocalgrid evaluate reconstruction: {report['pred']} vs {report['gt']}")
    print(f"  frames {report['n_frames']}, fitted {report['n_fitted']}, scored every {report['frame_step']}")
    print(f"  {report['region']}")
    for fold in ("left", "right", "both"):
        s = report["surface"][fold]
        if "note" in s:
            print(f"  {fold:5s} {s['note']}")
            continue
        print(
            f"  {fold:5s} mean {s['mean_mm']:.4f}  median {s['median_mm']:.4f}  P95 {s['p95_mm']:.4f}  "
            f"Hausdorff {s['hausdorff_mm']:.3f}  Chamfer {s['chamfer_mm']:.4f} (pred->gt "
            f"{s['pred_to_gt_mean_mm']:.4f} + gt->pred {s['gt_to_pred_mean_mm']:.4f}) mm"
        )
    print(f"  {report['visible_region']}")
    seen = report["visible_surface"]
    for fold in ("left", "right", "both"):
        s = seen[fold]
        if "note" in s:
            print(f"  visible {fold:5s} {s['note']}")
            continue
        band, far = s["medial_band"], s["far_from_dots"]
        print(
            f"  visible {fold:5s} mean {s['mean_mm']:.4f}  median {s['median_mm']:.4f}  P95 "
            f"{s['p95_mm']:.4f}  max {s['max_mm']:.3f} mm ({s['n']} px); medial band ({seen['band_px']:g} "
            f"px) mean {band['mean_mm']:.4f} P95 {band['p95_mm']:.4f}; > {seen['far_px']:g} px from dots "
            f"{100 * far['fraction']:.1f} %: mean {far['mean_mm']:.4f} P95 {far['p95_mm']:.4f}"
        )
    print("  triangulation error by true depth (mm):")
    for row in report["triangulation_by_depth"]:
        span = (
            "all"
            if row["depth_min_mm"] == float("-inf")
            else f"{row['depth_min_mm']:.0f}-{row['depth_max_mm']:.0f} mm"
        )
        print(
            f"    {span:>10}  n {row['n']:6d}  mean {row['mean_mm']:.4f}  P95 {row['p95_mm']:.4f}  max "
            f"{row['max_mm']:.4f}"
        )
    errors = report["measurements"].get("abs_error", {})
    for fold in ("left", "right"):
        keys = [
            f"{fold}_ap50_vertical_amplitude_mm",
            f"{fold}_ap50_lateral_amplitude_mm",
            f"{fold}_ap50_peak_vertical_velocity_mm_per_s",
        ]
        print(
            "  "
            + fold
            + ": "
            + ", ".join(f"{k.removeprefix(fold + '_')} error {errors[k]:.4f}" for k in keys if k in errors)
        )
    for key in ("left_minus_right_lateral_phase_rad", "f0_hz"):
        if key in errors:
            print(f"  {key} error {errors[key]:.4f}")
    rate = report["frame_rate"]
    print(
        f"  velocities and F0 at {rate['pred_fps']:g} fps (the reconstruction's), the truth's at "
        f"{rate['gt_fps']:g} fps (the sequence's)"
    )
    if "note" in rate:
        print(f"warning: {rate['note']}", file=sys.stderr)
    return 0
