"""``vocalgrid dataset validate | preview | convert-hle``: check sequence files, look at them, convert the HLE
dataset."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "dataset", help="validate, preview or convert sequence files", description=__doc__
    )
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    validate = sub.add_parser(
        "validate",
        help="check sequence files (schema, shapes, NaN rules, format version); exit 1 on any problem",
        description="Check a sequence file or every .h5 in a folder: schema, shapes, NaN rules, format "
        "version. Lists every problem; the exit status is 1 if any file has one.",
    )
    validate.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="sequence .h5 files or folders")
    validate.set_defaults(run=run_validate)
    preview = sub.add_parser(
        "preview",
        help="draw frames with their ground-truth dots and labels into a PNG",
        description="Draw chosen frames of a sequence side by side: the frame, and the frame with the "
        "ground-truth dot positions (coloured by grid index) over the label map.",
    )
    preview.add_argument("sequence", type=Path, metavar="SEQUENCE.h5")
    preview.add_argument(
        "--frames", type=int, nargs="+", default=[0], metavar="F", help="frame indices (default 0)"
    )
    preview.add_argument("--scale", type=int, default=2, help="integer magnification (default 2)")
    preview.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="PNG",
        help="output picture (.png, or .jpg for a smaller file)",
    )
    preview.set_defaults(run=run_preview)
    convert = sub.add_parser(
        "convert-hle",
        help="convert an HLE dataset (XX/XX.avi + XX/XX.json) into sequence .h5 files with its manual labels",
        description="Read the subjects of an HLE dataset folder (XX/XX.avi + XX/XX.json, shared "
        "camera_calibration.json and laser_calibration.json) and write OUT/XX.h5 per subject: frames and rig "
        "as every sequence file, the manual labels (2DPoints with Offset applied, rasterised "
        "GlottalSegmentation, GlottalMidline, 3DPoints) under manual/.",
    )
    convert.add_argument("hle_dir", type=Path, metavar="HLE_DIR", help="the HLE dataset folder")
    convert.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder for XX.h5")
    convert.add_argument("--subjects", nargs="+", metavar="XX", help="subjects to convert (default all)")
    convert.add_argument(
        "--camera",
        type=Path,
        metavar="CAM",
        help="camera calibration (default HLE_DIR/camera_calibration.json)",
    )
    convert.add_argument(
        "--laser",
        type=Path,
        metavar="LASER",
        help="laser calibration (default HLE_DIR/laser_calibration.json)",
    )
    convert.add_argument(
        "--fps", type=float, default=4000.0, help="recording rate in Hz (AVI files store none; default 4000)"
    )
    convert.add_argument(
        "--point-order",
        choices=("xy", "yx"),
        default="xy",
        help="coordinate order of 2DPoints: xy = (column, row) (default xy)",
    )
    convert.add_argument(
        "--drop-out-of-grid",
        action="store_true",
        help="drop labelled dots whose Offset index lies outside the grid (default: refuse the file)",
    )
    convert.set_defaults(run=run_convert_hle)


def run_validate(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.dataset import validate_paths

    results = validate_paths(args.paths)
    for path, problems in results:
        for problem in problems:
            print(f"PROBLEM  {problem}")
        if not problems:
            print(f"ok       {path}")
    bad = sum(1 for _, problems in results if problems)
    print(f"{len(results) - bad} of {len(results)} file(s) valid")
    return 1 if bad else 0


def run_preview(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.files import refuse_input_as_output
    from vocalgrid.workflows.dataset import preview_sequence

    refuse_input_as_output(args.out, [("the input sequence", args.sequence)])
    print(f"wrote {preview_sequence(args.sequence, args.frames, args.out, scale=args.scale)}")
    return 0


def run_convert_hle(args: argparse.Namespace) -> int:
    from vocalgrid.datasets import validate_sequence
    import glob

    from vocalgrid.datasets.files import check_output_folder, refuse_input_as_output
    from vocalgrid.datasets.hle_dataset import convert_hle, open_hle_dataset

    if not (np.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps must be a positive frame rate, got {args.fps}")
    dataset = open_hle_dataset(args.hle_dir, camera=args.camera, laser=args.laser)
    chosen = [s.name for s in dataset.select(args.subjects)]
    inputs = [
        ("the HLE dataset folder", dataset.root),
        ("the camera calibration", dataset.camera_path),
        ("the laser calibration", dataset.laser_path),
        *(
            (f"an input of subject {s.name}", path)
            for s in dataset.select(chosen)
            for path in (s.video_path, s.labels_path)
        ),
    ]
    refuse_input_as_output(args.out, inputs, writes=[glob.escape(f"{name}.h5") for name in chosen])
    check_output_folder(args.out)  # before any video is read
    print(
        f"convert-hle {dataset.root}: subjects {' '.join(chosen)}; calibration {dataset.camera_path} + "
        f"{dataset.laser_path.name}"
    )

    def progress(done: int, total: int, name: str) -> None:
        print(f"  [{done}/{total}] {name}")

    written = convert_hle(
        dataset,
        args.out,
        subjects=chosen,
        point_order=args.point_order,
        out_of_grid="drop" if args.drop_out_of_grid else "error",
        fps=args.fps,
        progress=progress,
    )
    bad = 0
    for path in written:
        problems = validate_sequence(path)
        bad += bool(problems)
        for problem in problems:
            print(f"PROBLEM  {problem}")
    print(f"wrote {len(written)} file(s) to {args.out}" + (f"; {bad} with problems" if bad else ""))
    return 1 if bad else 0
