"""``vocalgrid evaluate labelling``: the seed paper's Table 1 (L1 grid error of MS, GA, RHC and ours), on a
simulated benchmark (``--benchmark``) or against the manual labels of an HLE dataset (``--hle``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vocalgrid.datasets import provenance
from vocalgrid.datasets.files import refuse_input_as_output
from vocalgrid.toolkit.labelling import METHODS
from vocalgrid.workflows.evaluate_labelling import (
    BASELINES_AS,
    DEFAULT_BASELINES_AS,
    HLE_LABELLING_INPUTS,
    LABELLING_INPUTS,
    PAPER_BENCHMARKS,
    benchmark_files,
    detection_available,
    evaluate_hle_labelling,
    evaluate_labelling,
    labelling_summary,
    write_labelling_results,
)

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser(
        "labelling",
        help="L1 grid error and coverage of the labellers (the paper's Table 1)",
        description=(
            "Label the most-closed frame of every sequence of a benchmark with each method and score it "
            "with the L1 grid error (20 random ROIs per video) and coverage. Writes Markdown, CSV, a plot "
            "and the per-video runs (JSON) to --out, and prints the tables. With --hle HLE_DIR instead of "
            "--benchmark, the truth is the HLE manual labels (2DPoints with Offset added to the grid "
            "indices), the labelled frame each subject's most-closed annotated frame, and the tables have "
            "one column per subject. On the paper's own setup (silicone-real, table1-silicone) it also "
            "writes table1-INPUT.md / .png: the table in the paper's layout with the paper's figures beside "
            "ours, and both per viewing angle. The baselines follow the paper's text by default (--as "
            "paper), which reproduces its Table 1 for MS and GA (docs/table1.md)."
        ),
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--benchmark", metavar="NAME", help="benchmark name, e.g. table1-silicone or invivo-hle"
    )
    source.add_argument(
        "--hle",
        type=Path,
        metavar="HLE_DIR",
        help="an HLE dataset folder (XX/XX.avi + XX/XX.json, shared calibration)",
    )
    parser.add_argument("--subjects", nargs="+", metavar="XX", help="--hle: subjects to score (default all)")
    parser.add_argument(
        "--camera",
        type=Path,
        metavar="CAM",
        help="--hle: camera calibration (default HLE_DIR/camera_calibration.json)",
    )
    parser.add_argument(
        "--laser",
        type=Path,
        metavar="LASER",
        help="--hle: laser calibration (default HLE_DIR/laser_calibration.json)",
    )
    parser.add_argument("--point-order", choices=("xy", "yx"), default="xy",
                        help="--hle: coordinate order of 2DPoints, xy = (column, row) (default xy)")
    parser.add_argument(
        "--data", type=Path, metavar="DIR", help="folder of the benchmark's .h5 files (default data/NAME)"
    )
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="output folder (default results/labelling/NAME)"
    )
    parser.add_argument(
        "--methods", nargs="+", choices=METHODS, default=list(METHODS), help="labellers (default all)"
    )
    parser.add_argument(
        "--input",
        nargs="+",
        dest="inputs",
        choices=tuple(dict.fromkeys((*LABELLING_INPUTS, *HLE_LABELLING_INPUTS))),
        metavar="INPUT",
        help="dot sources: gt-noisy (GT + noise, drops, spurious), detected (toolkit.detection); default "
        "both when detection exists. With --hle: manual (the manual dots, unperturbed), detected; default "
        "manual",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument(
        "--noise-px",
        type=float,
        default=0.3,
        help="gt-noisy: Gaussian noise per coordinate, px (default 0.3)",
    )
    parser.add_argument(
        "--drop-fraction", type=float, default=0.05, help="gt-noisy: share of dots dropped (default 0.05)"
    )
    parser.add_argument(
        "--spurious-fraction",
        type=float,
        default=0.03,
        help="gt-noisy: spurious dots added, share of visible dots (default 0.03)",
    )
    parser.add_argument("--rois", type=int, default=20, help="regions of interest per video (default 20)")
    parser.add_argument(
        "--as",
        dest="baselines_as",
        choices=BASELINES_AS,
        default=DEFAULT_BASELINES_AS,
        help="where the seed paper's text and its published code differ, which the baselines MS, GA, RHC "
        "follow: paper = MS sweeps the text's working distance, 50-80 mm of camera depth (reproduces the "
        "paper's Table 1 for MS and GA); code = 40-80 mm along each beam, as the published code does (MS and "
        "GA then come out 3-4x the paper's L1: the sweep starts far in front of the surface, where beams "
        "visited early take other beams' dots). ours is the same either way (default "
        f"{DEFAULT_BASELINES_AS}; docs/table1.md)",
    )
    parser.add_argument(
        "--lpu-error-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="--benchmark: give every labeller the rig with its LPU turned by DEG degrees about the camera x "
        "axis, a calibration error as real rigs have (the truth stays as rendered; default 0 = the exact "
        "rig). RHC needs about 0.1 to come out as in the paper's Table 1; with the exact rig it is near 0 "
        "(docs/table1.md)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON instead of tables")
    parser.set_defaults(run=run_labelling)


#: What --out receives (write_labelling_results).
_WRITES = (
    "labelling-*.md",
    "labelling-*.csv",
    "labelling-*.png",
    "labelling-runs.json",
    "table1-*.md",
    "table1-*.png",
)


def _check_options(args: argparse.Namespace) -> None:
    if args.hle is None:
        stray = [
            flag
            for flag, value in (
                ("--subjects", args.subjects),
                ("--camera", args.camera),
                ("--laser", args.laser),
            )
            if value
        ]
        if stray:
            raise ValueError(f"{', '.join(stray)} only apply with --hle")
        wrong = [i for i in args.inputs or () if i not in LABELLING_INPUTS]
        allowed = LABELLING_INPUTS
    else:
        if args.data is not None:
            raise ValueError("--data applies to --benchmark; with --hle the data is HLE_DIR")
        if args.lpu_error_deg:
            raise ValueError("--lpu-error-deg applies to --benchmark (simulated truth), not to --hle")
        wrong = [i for i in args.inputs or () if i not in HLE_LABELLING_INPUTS]
        allowed = HLE_LABELLING_INPUTS
    if wrong:
        raise ValueError(f"--input: {', '.join(wrong)} not available here (choose from {', '.join(allowed)})")


def run_labelling(args: argparse.Namespace) -> int:
    _check_options(args)

    def progress(done: int, total: int, name: str) -> None:
        print(f"  [{done}/{total}] {name}", file=sys.stderr)

    if args.hle is not None:
        data = args.hle
        out = args.out or Path("results") / "labelling" / f"hle-{args.hle.resolve().name}"
        refuse_input_as_output(
            out,
            [
                ("the HLE dataset folder", data),
                ("the --camera file", args.camera),
                ("the --laser file", args.laser),
            ],
            writes=_WRITES,
        )
        inputs = args.inputs or ["manual"]
        print(
            f"evaluate labelling: HLE dataset {data}, subjects "
            f"{' '.join(args.subjects) if args.subjects else 'all'}, methods {' '.join(args.methods)}, "
            f"inputs {' '.join(inputs)}",
            file=sys.stderr,
        )
        evaluation = evaluate_hle_labelling(
            data,
            subjects=args.subjects,
            camera=args.camera,
            laser=args.laser,
            methods=args.methods,
            inputs=inputs,
            seed=args.seed,
            n_rois=args.rois,
            point_order=args.point_order,
            baselines_as=args.baselines_as,
            progress=progress,
        )
    else:
        data = args.data or Path("data") / args.benchmark
        out = args.out or Path("results") / "labelling" / args.benchmark
        inputs = args.inputs or (list(LABELLING_INPUTS) if detection_available() else ["gt-noisy"])
        files = benchmark_files(data, args.benchmark)
        refuse_input_as_output(
            out,
            [("the --data folder", data), *(("an input sequence", path) for path in files)],
            writes=_WRITES,
        )
        print(
            f"evaluate labelling: {len(files)} sequences from {data}, methods {' '.join(args.methods)}, "
            f"inputs {' '.join(inputs)}, baselines as {args.baselines_as}"
            + (f", LPU off by {args.lpu_error_deg:g}°" if args.lpu_error_deg else ""),
            file=sys.stderr,
        )
        evaluation = evaluate_labelling(
            files,
            benchmark=args.benchmark,
            methods=args.methods,
            inputs=inputs,
            seed=args.seed,
            noise_px=args.noise_px,
            drop_fraction=args.drop_fraction,
            spurious_fraction=args.spurious_fraction,
            n_rois=args.rois,
            baselines_as=args.baselines_as,
            lpu_error_deg=args.lpu_error_deg,
            progress=progress,
        )
    record = provenance(seed=args.seed, extra={"settings": evaluation.settings, "data": str(data)})
    written = write_labelling_results(evaluation, out, record=record)
    if args.json:
        print_json(
            {
                **labelling_summary(evaluation, per_subject=args.hle is not None),
                "written": [str(p) for p in written],
            }
        )
    else:
        for input_name in evaluation.inputs():
            if evaluation.benchmark in PAPER_BENCHMARKS:
                print(evaluation.table1_markdown(input_name) + "\n")
            print(evaluation.markdown(input_name))
        print("written: " + ", ".join(str(p) for p in written))
    return 0
