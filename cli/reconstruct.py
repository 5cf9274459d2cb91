"""``vocalgrid reconstruct VIDEO_OR_LABELS --out DIR``: dense BM5 fold surfaces and measurements.

For our sequence files the rig and the frame rate come from the file. Without ``--labels`` our labeller
runs on the video (detection, glottis segmentation, correspondence, tracking); ``--labels gt`` uses a
simulated sequence's true dots, ``--labels FILE`` a labels file (``vocalgrid label`` output, or the HLE JSON
layout with ``2DPoints`` + ``Offset``). VIDEO_OR_LABELS may also be an ``.avi`` / ``.mp4`` / PNG folder or a
labels file itself (then give ``--rig`` where the file holds no calibration). Writes ``surfaces.h5``,
``measurements.csv``, ``summary.json``, renders (``render_NNNNN.png``, ``cycle.gif``), ``measurements.png``
and optionally per-frame meshes.

Velocities, F0 and times depend on the recording's frame rate: the one the input states (a sequence's, our
labels file's, an HLE JSON's RecordedFrameRateHz, a video's; see ``vocalgrid label --help``) or --fps. It is
printed with the results and kept in ``summary.json``; where nothing states it, 4000 fps is assumed and said.

The dots are triangulated with the rig the labels were made with: our labeller's and our labels files' rig,
including the LPU correction the labeller fitted where the dots missed the calibration (``--rig-as-given``
takes the rig as given instead). Which rig was used is printed and kept in ``summary.json`` and the files'
provenance. A labels file made from another video than the one given is refused (``vocalgrid label`` stores a
fingerprint of its video's frames in both its outputs, the HLE JSON too; an older file or an HLE JSON without
one is used with a warning that it cannot be checked).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from vocalgrid.datasets.surfaces import MESH_KINDS
from vocalgrid.toolkit.reconstruction import FitOptions

from ._common import add_fps_option, add_rig_options, print_json, rig_from_args, rig_input_files


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "reconstruct",
        help="fit BM5 fold surfaces to the triangulated dots; measure them",
        description=__doc__,
    )
    parser.add_argument(
        "source",
        metavar="VIDEO_OR_LABELS",
        help="sequence .h5 (rig from the file), video, our labels .h5, or HLE labels .json (needs --rig)",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--labels",
        metavar="gt|FILE",
        help="dot labels: 'gt' (true dots of a simulated sequence) or a labels file (.h5 / HLE .json); "
             "default: run our labeller",
    )
    add_rig_options(parser)
    parser.add_argument(
        "--rig-as-given",
        action="store_true",
        help="triangulate with the rig as given (--rig, else the sequence's stored rig or the calibration "
        "beside the video) even where the labels were made with another; by default the rig the labels were "
        "made with is used, the LPU correction the labeller fitted and stored with them included",
    )
    parser.add_argument(
        "--net",
        metavar="NVxNU",
        default="8x16",
        help="control-net size per fold, A-P x profile (default 8x16)",
    )
    parser.add_argument(
        "--smoothness",
        type=float,
        default=FitOptions.smoothness,
        help=f"deformation smoothness weight (default {FitOptions.smoothness})",
    )
    parser.add_argument(
        "--temporal-weight",
        type=float,
        default=FitOptions.temporal_weight,
        help=f"coupling to neighbouring frames (default {FitOptions.temporal_weight})",
    )
    parser.add_argument(
        "--edge-weight",
        type=float,
        default=FitOptions.edge_weight,
        help=f"weight of the glottal-outline edge constraints, 0 = off (default {FitOptions.edge_weight})",
    )
    parser.add_argument(
        "--min-points",
        type=int,
        default=FitOptions.min_points,
        help=f"fewest dots per fold for a fitted frame (default {FitOptions.min_points})",
    )
    parser.add_argument(
        "--render",
        type=int,
        nargs="*",
        metavar="FRAME",
        help="frames to render as PNG (default: three spread over the video)",
    )
    parser.add_argument(
        "--meshes", choices=MESH_KINDS, help="also write one mesh file per fitted frame (through trimesh)"
    )
    parser.add_argument("--no-pictures", action="store_true", help="skip renders and plots")
    add_fps_option(parser, "the measurements")
    parser.add_argument("--json", action="store_true", help="machine-readable summary")
    parser.set_defaults(run=run_reconstruct)


def _net(text: str) -> tuple[int, int]:
    try:
        n_v, n_u = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--net must look like 8x16 (A-P x profile), got {text!r}") from None
    if not (4 <= n_v <= 64 and 4 <= n_u <= 64):
        raise ValueError(
            f"--net {text}: each size must lie in 4 … 64 control points (cubic B-splines; default 8x16)"
        )
    return n_v, n_u


def _labels_said(args: argparse.Namespace) -> str:
    """Where the dots come from, for the header line: --labels, the input itself when it is a labels file, or
    our labeller."""
    from vocalgrid.workflows.reconstruct import _labels_file_kind

    if args.labels:
        return args.labels
    try:
        if _labels_file_kind(Path(args.source)) in ("json", "labels"):
            return f"the labels file {args.source}"
    except ValueError:  # unreadable: the reconstruction says so in its own words
        pass
    return "our labeller"


def run_reconstruct(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.files import refuse_input_as_output, refuse_links_out_of
    from vocalgrid.datasets.hle_dataset import files_read_beside
    from vocalgrid.workflows.reconstruct import (
        OUTPUT_FOLDERS,
        OUTPUT_PATTERNS,
        check_output_targets,
        reconstruct,
    )

    labels_file = args.labels if args.labels not in (None, "gt") else None
    given = args.rig is not None or args.camera is not None or args.laser is not None
    refuse_input_as_output(
        args.out,
        [
            ("the input", args.source),
            ("the labels file", labels_file),
            *rig_input_files(args),
            *files_read_beside(args.source, rig_given=given),
        ],
        writes=OUTPUT_PATTERNS,
    )
    refuse_links_out_of(args.out, OUTPUT_FOLDERS)
    check_output_targets(
        Path(args.out), meshes=args.meshes, pictures=not args.no_pictures, render_frames=args.render
    )
    rig, rig_source = None, None
    if args.rig is not None or args.camera is not None or args.laser is not None:
        rig, rig_source = rig_from_args(args)
    n_v, n_u = _net(args.net)
    options = FitOptions(
        n_u=n_u,
        n_v=n_v,
        smoothness=args.smoothness,
        temporal_weight=args.temporal_weight,
        min_points=args.min_points,
        edge_weight=args.edge_weight,
    )
    if not args.json:
        print(
            f"vocalgrid reconstruct {args.source} -> {args.out}  (labels: {_labels_said(args)}, net "
            f"{n_v}x{n_u}, smoothness {options.smoothness})",
            file=sys.stderr,
        )
    start = time.perf_counter()
    result = reconstruct(
        args.source,
        args.out,
        labels=args.labels,
        rig=rig,
        options=options,
        render_frames=args.render,
        meshes=args.meshes,
        pictures=not args.no_pictures,
        command_line=shlex.join(sys.argv),
        fps=args.fps,
        rig_source=rig_source,
        rig_as_given=args.rig_as_given,
    )
    rec = result.reconstruction
    report = {
        "frames": rec.n_frames,
        "fitted": int(rec.fitted.sum()),
        "unfitted_frames": [int(f) for f in (~rec.fitted).nonzero()[0]],
        "fit_seconds": result.fit_seconds,
        "fit_frames_per_s": rec.n_frames / result.fit_seconds if result.fit_seconds > 0 else None,
        "total_seconds": time.perf_counter() - start,
        "measurements": {
            k: v
            for k, v in result.measurements.summary.items()
            if "ap50" in k or "minus" in k or k == "f0_hz"
        },
        "written": [str(p) for p in result.paths if p.parent.name != "meshes"],
        **(result.frame_rate.as_dict() if result.frame_rate is not None else {}),
        "rig": result.rig_source,
        "lpu_correction_rad": list(result.lpu_correction_rad),
    }
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if result.fps_overridden:
        print(result.fps_overridden, file=sys.stderr)
    status = 0 if report["fitted"] else 1
    if not report["fitted"]:
        print(
            f"vocalgrid reconstruct: error: no frame of {args.source} could be fitted (fewer than "
            f"--min-points {options.min_points} dots per fold in every frame); the files written mark every "
            "frame unfitted",
            file=sys.stderr,
        )
    if args.json:
        print_json(report)
        return status
    print(f"rig: {result.rig_source}", file=sys.stderr)
    print(
        f"fitted {report['fitted']} / {report['frames']} frames in {result.fit_seconds:.2f} s "
        f"({report['fit_frames_per_s']:.0f} frames/s)"
    )
    if report["unfitted_frames"]:
        print(
            "not fitted (marked, kept in place): "
            f"{report['unfitted_frames'][:20]}{' ...' if len(report['unfitted_frames']) > 20 else ''}"
        )
    summary = result.measurements.summary
    for fold in ("left", "right"):
        print(
            f"  {fold:5s}  vertical amplitude "
            f"{summary.get(f'{fold}_ap50_vertical_amplitude_mm', float('nan')):.3f} mm, lateral amplitude "
            f"{summary.get(f'{fold}_ap50_lateral_amplitude_mm', float('nan')):.3f} mm, peak velocity "
            f"{summary.get(f'{fold}_ap50_peak_vertical_velocity_mm_per_s', float('nan')):.0f} mm/s"
        )
    print(
        f"  F0 {summary.get('f0_hz', float('nan')):.1f} Hz, left-right lateral phase "
        f"{summary.get('left_minus_right_lateral_phase_rad', float('nan')):.3f} rad"
    )
    if result.frame_rate is not None:
        print(f"  velocities, F0 and times at {result.frame_rate.describe()}")
    n_meshes = sum(1 for p in result.paths if p.parent.name == "meshes")
    print(
        "wrote "
        + ", ".join(report["written"])
        + (f" and {n_meshes} meshes in {args.out}/meshes" if n_meshes else "")
    )
    return status
