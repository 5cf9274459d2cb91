"""``vocalgrid label INPUT --out OUT``: label every laser dot of a video with its beam and triangulate it.

INPUT is a sequence ``.h5`` (its rig is used unless one is given), an ``.avi`` / ``.mp4``, a folder of PNG
frames (sorted by name) or a single image file (``.png`` / ``.jpg``: a one-frame video). Without --rig /
--camera --laser, a sequence's stored rig is used; for other inputs the HLE calibration pair
(camera_calibration.json + laser_calibration.json) is looked up in the input's folder and the two folders
above it, so ``vocalgrid label HLE_DIR/CF/CF.avi`` runs on the HLE dataset layout as it is. OUT is ``.json``
(the HLE layout: 2DPoints, 3DPoints, GlottalSegmentation, GlottalMidline, Offset) or ``.h5`` (our labels
layout: beam_uv_px, beam_xyz_mm, beam_visible, labels, ...).

One frame is labelled, the most-closed (the folds hide the fewest dots), and its labels are tracked through
the video. Where its grid offset is unsure, its dots are detected again at slightly other scales and
labelled as second opinions; where it stays ambiguous, other frames of the video are tried. Where none
decides it, the best offset is labelled and the output says "index uncertain", with the offsets weighed and
what each would mean (median depth), its calibrated confidence stored; --min-confidence C refuses instead,
and --anchor fixes the index. A rig that does not fit even moved (LPU roll, tilt, crop) is refused.

The recording's frame rate is stored with the labels (``vocalgrid reconstruct`` measures velocities and
frequencies with it) and printed: the one the input states (a sequence's; the RecordedFrameRateHz of the HLE
labels JSON beside a video or frame folder; a video container's rate above 120 fps, lower ones being
playback rates), or --fps. Where nothing states it and --fps is not given, 4000 fps is assumed, said, and
not stored.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ._common import add_fps_option, add_rig_options, number_in, print_json, rig_from_args, rig_input_files

_METHODS = ("ours", "rhc", "ga", "ms")


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "label",
        help="label and triangulate the laser dots of a video",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "video",
        type=Path,
        metavar="INPUT",
        help="sequence .h5, .avi/.mp4, a folder of .png frames, or one image",
    )
    add_rig_options(parser)
    parser.add_argument(
        "--out", type=Path, required=True, metavar="OUT", help="output .json (HLE layout) or .h5 (our layout)"
    )
    parser.add_argument(
        "--method", choices=_METHODS, default="ours", help="labeller of the most-closed frame (default ours)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the GA / RHC labellers (default 0)")
    parser.add_argument(
        "--depth-range",
        type=_depth_range,
        default=None,
        metavar="NEAR,FAR",
        help="camera depths (mm) the tissue lies at, e.g. 30,60, when known: it can decide a grid offset "
        "that a single frame leaves ambiguous (default: estimated from the dots)",
    )
    parser.add_argument(
        "--min-confidence",
        type=_share,
        default=None,
        metavar="C",
        help="least confidence (0-1) of the global grid offset to label at all: below it the run stops "
        "(default: none; where no frame gives a sure offset the best one is taken, reported as 'index "
        "uncertain' with the offsets weighed, and its confidence recorded in the labels file)",
    )
    parser.add_argument(
        "--keyframe-every",
        type=_positive_int,
        default=None,
        metavar="K",
        help="a full dot detection every K frames, the dots followed between (default 16, 4 ms at 4000 "
        "frames/s; 1 = every frame detected in full: about 3x slower, a dot that appears between two "
        "key frames is found at once)",
    )
    parser.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        metavar="N",
        help="worker processes for the frames (default: one per usable core; 1 = all in this process); "
        "the labels do not depend on it",
    )
    add_fps_option(parser, "the labels' later measurements")
    parser.add_argument(
        "--anchor",
        type=_anchor,
        default=None,
        metavar="[FRAME:]U,V:X,Y",
        help="fix the grid index when you know it: the dot nearest pixel (U, V) is beam (X, Y) (as calibrate "
        "laser's --hint); with FRAME, in that frame, which is then the one labelled (default: the frame the "
        "labeller picks; the dots move by a few pixels at most). The LPU turn is fitted to it; --method ours "
        "only",
    )
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write a report for a person to check the labels: DIR/report.md with the labelled frame "
        "drawn (labels.png), the rig correction, the index confidence and its reliability diagram "
        "(reliability.png)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(run=run_label)


def _anchor(text: str):  # -> Anchor (imported when needed: the command's start stays light)
    from vocalgrid.toolkit.tracking import Anchor

    try:
        return Anchor.parse(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


_positive_int = number_in(int, low=1, expected="a whole number >= 1")
_share = number_in(float, low=0.0, high=1.0, expected="a number in [0, 1]")


def _depth_range(text: str) -> tuple[float, float]:
    try:
        near, far = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NEAR,FAR in mm (e.g. 30,60), got {text!r}") from None
    if not (0.0 < near < far < 1e4):
        raise argparse.ArgumentTypeError(f"expected 0 < NEAR < FAR (mm), got {text!r}")
    return near, far


def run_label(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.files import refuse_input_as_output
    from vocalgrid.datasets.hle_dataset import files_read_beside
    from vocalgrid.workflows.label import OUTPUT_SUFFIXES, input_kind, label_file
    from vocalgrid.workflows.label_report import depth_warnings, index_warnings

    given = args.rig is not None or args.camera is not None or args.laser is not None
    refuse_input_as_output(
        args.out,
        [
            (input_kind(args.video), args.video),
            *rig_input_files(args),
            *files_read_beside(args.video, rig_given=given),
        ],
    )  # (the sidecar JSON, the pair found)
    if args.out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ValueError(f"--out must end in .json (HLE layout) or .h5 (our layout), got {args.out}")
    if args.anchor is not None and args.method != "ours":
        raise ValueError(
            "--anchor works with --method ours (the baselines choose no grid offset to fix), not --method "
            f"{args.method}"
        )
    given = args.rig is not None or args.camera is not None or args.laser is not None
    rig, rig_source = rig_from_args(args) if given else (None, None)
    if not args.json:
        print(f"vocalgrid label {args.video}: method {args.method}", file=sys.stderr)
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(
                total=total,
                desc=f"{stage:>12}",
                unit="frame" if stage != "tracking" else "block",
                file=sys.stderr,
                leave=False,
                disable=args.json,
            )
        bar.update(done - bar.n)

    try:
        summary = label_file(
            args.video,
            args.out,
            rig=rig,
            rig_source=rig_source,
            method=args.method,
            seed=args.seed,
            progress=progress,
            depth_range_mm=args.depth_range,
            min_confidence=args.min_confidence,
            keyframe_every=args.keyframe_every,
            workers=args.workers,
            fps=args.fps,
            anchor=args.anchor,
            report=args.report,
        )
    except ValueError as error:
        if str(error).startswith("ambiguous grid offset"):
            raise ValueError(
                f"{error} (without --min-confidence, or with --min-confidence 0, the best offset is "
                "labelled, said to be uncertain and its confidence recorded; --anchor U,V:X,Y fixes the "
                "index)"
            ) from None
        raise
    finally:
        for bar in bars.values():
            bar.close()
    for line in index_warnings(summary, 0.5 if args.min_confidence is None else args.min_confidence):
        print(line, file=sys.stderr)
    for line in depth_warnings(summary):
        print(line, file=sys.stderr)
    if summary.fps_overridden:
        print(summary.fps_overridden, file=sys.stderr)
    if args.json:
        print_json(summary.as_dict())
        return 0
    print(f"rig: {summary.rig_source}", file=sys.stderr)
    print(
        f"labelled frame {summary.labelled_frame} ({summary.method}); dots labelled per frame: mean "
        f"{summary.dots_labelled_per_frame_mean:.1f}, min {summary.dots_labelled_per_frame_min}, max "
        f"{summary.dots_labelled_per_frame_max} (of {summary.dots_detected_per_frame_mean:.1f} detected)"
    )
    if summary.anchor:
        print(
            f"grid index fixed by --anchor ({summary.anchor}); median depth {summary.median_depth_mm:.1f} mm"
        )
    elif summary.method != "ours":
        print(
            f"grid index: {summary.method}'s own (the baselines give no confidence); median depth "
            f"{summary.median_depth_mm:.1f} mm"
        )
    else:
        print(
            f"grid index confidence {summary.index_confidence:.2f} (calibrated; the labeller's offset "
            f"confidence {summary.offset_confidence:.2f}, margin {summary.offset_margin:.1f} dots); median "
            f"depth {summary.median_depth_mm:.1f} mm"
        )
    if summary.lpu_correction_deg > 0:
        print(
            "the dots miss the rig's epipolar lines: triangulated with the LPU turned by "
            f"{summary.lpu_correction_deg:.2f}° (roll {summary.lpu_roll_deg:+.2f}°, tilt "
            f"{summary.lpu_tilt_deg:.2f}° = {summary.lpu_shift_px:.1f} px of image shift, as a crop offset; "
            f"median epipolar residual {summary.residual_before_px:.2f} px as given, "
            f"{summary.residual_after_px:.2f} px corrected; fitted to the labels, the corrected rig is "
            "stored with them: vocalgrid rig fit writes it for reuse)"
        )
    rate = f", {summary.frames_per_s:.0f} frames/s" if summary.frames > 1 else ""
    print(f"mean reprojection error {summary.mean_reprojection_error_px:.3f} px; {summary.frames} "
          f"frame{'s' if summary.frames != 1 else ''} in {summary.seconds['total']:.1f} s{rate}")
    recorded = summary.frames / summary.fps
    print(
        f"frame rate {summary.fps:g} fps "
        f"{'assumed ' if summary.fps_source == 'default' else ''}({summary.fps_note}): the recording lasts "
        f"{recorded:.4g} s"
        + ("; the rate is not stored with the labels" if summary.fps_source == "default" else "")
    )
    print(f"wrote {args.out}" + (f" and the report {summary.report}" if summary.report else ""))
    return 0
