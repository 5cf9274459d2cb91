"""``vocalgrid label VIDEO --out OUT``: label every laser dot of a video with its beam and triangulate it.

VIDEO is a sequence ``.h5`` (its rig is used unless one is given), an ``.avi`` / ``.mp4``, or a folder of PNG
frames (sorted by name). Without --rig / --camera --laser, a sequence's stored rig is used; for other videos the HLE
calibration pair (camera_calibration.json + laser_calibration.json) is looked up in the video's folder and the two
folders above it, so ``vocalgrid label HLE_DIR/CF/CF.avi`` runs on the HLE dataset layout as it is. OUT is ``.json`` (the HLE layout: 2DPoints, 3DPoints, GlottalSegmentation,
GlottalMidline, Offset) or ``.h5`` (our labels layout: beam_uv_px, beam_xyz_mm, beam_visible, labels, ...).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ._common import add_rig_options, print_json, rig_from_args

_METHODS = ("ours", "rhc", "ga", "ms")


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("label", help="label and triangulate the laser dots of a video", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("video", type=Path, metavar="VIDEO", help="sequence .h5, .avi/.mp4, or a folder of .png frames")
    add_rig_options(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="OUT", help="output .json (HLE layout) or .h5 (our layout)")
    parser.add_argument("--method", choices=_METHODS, default="ours", help="labeller of the most-closed frame (default ours)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the GA / RHC labellers (default 0)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(run=run_label)


def run_label(args: argparse.Namespace) -> int:
    from vocalgrid.datasets import provenance
    from vocalgrid.datasets.labels import write_hle_labels, write_labels
    from vocalgrid.datasets.video import open_video
    from vocalgrid.toolkit.tracking import label_video

    suffix = args.out.suffix.lower()
    if suffix not in (".json", ".h5"):
        raise ValueError(f"--out must end in .json (HLE layout) or .h5 (our layout), got {args.out}")
    started = time.perf_counter()
    video = open_video(args.video)
    given = args.rig is not None or args.camera is not None or args.laser is not None
    if given:
        rig, rig_source = rig_from_args(args)
        if video.rig is not None and video.rig.grid_shape != rig.grid_shape:
            raise ValueError(
                f"rig/grid mismatch: {args.video} was recorded with a {video.rig.grid_shape[0]}x{video.rig.grid_shape[1]} "
                f"grid but the given rig has {rig.grid_shape[0]}x{rig.grid_shape[1]}"
            )
    elif video.rig is not None:
        rig, rig_source = video.rig, f"stored in {args.video}"
    else:
        from vocalgrid.datasets.hle_dataset import (
            HLE_CAMERA_FILE,
            HLE_LASER_FILE,
            find_hle_calibration,
            read_hle_rig,
        )

        found = find_hle_calibration(args.video)
        if found is None:
            raise ValueError(
                f"{args.video} stores no rig and no {HLE_CAMERA_FILE} + {HLE_LASER_FILE} lies in its folder or the two above: "
                "give --rig RIG or --camera CAM --laser LASER"
            )
        rig, rig_source = read_hle_rig(*found, video.frames.shape[1:]), f"{found[0]} + {found[1].name} (found beside the video)"
    n_frames = len(video.frames)
    if not args.json:
        print(f"vocalgrid label {args.video}: {n_frames} frames, rig {rig_source} (grid {rig.grid_shape[0]}x{rig.grid_shape[1]}), method {args.method}", file=sys.stderr)
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(total=total, desc=f"{stage:>12}", unit="frame" if stage != "tracking" else "block", file=sys.stderr, leave=False, disable=args.json)
        bar.update(done - bar.n)

    try:
        result = label_video(video.frames, rig, method=args.method, rng=args.seed, progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    tracks, segmentation = result.tracks, result.segmentation
    record = provenance(seed=args.seed, extra={"method": args.method, "video": str(args.video)})
    if suffix == ".json":
        write_hle_labels(args.out, tracks, segmentation, fps=video.fps)
    else:
        write_labels(args.out, rig=rig, tracks=tracks, segmentation=segmentation, method=args.method, fps=video.fps, provenance_record=record)
    per_frame = tracks.labelled_per_frame()
    detected = np.array([len(d) for d in result.dots])
    elapsed = time.perf_counter() - started
    summary = {
        "video": str(args.video),
        "out": str(args.out),
        "frames": n_frames,
        "method": args.method,
        "labelled_frame": tracks.start_frame,
        "dots_detected_per_frame_mean": float(detected.mean()),
        "dots_labelled_per_frame_mean": float(per_frame.mean()),
        "dots_labelled_per_frame_min": int(per_frame.min()),
        "dots_labelled_per_frame_max": int(per_frame.max()),
        "labelled_share_of_detections": float(per_frame.sum() / max(detected.sum(), 1)),
        "mean_reprojection_error_px": tracks.mean_residual_px(),
        "glottal_area_px_max": float(segmentation.area_px.max()),
        "spacing_px": result.spacing_px,
        "seconds": {**result.seconds, "total": elapsed},
        "frames_per_s": n_frames / elapsed,
    }
    if args.json:
        print_json(summary)
    else:
        print(f"labelled frame {tracks.start_frame} ({args.method}); dots labelled per frame: mean {summary['dots_labelled_per_frame_mean']:.1f}, "
              f"min {summary['dots_labelled_per_frame_min']}, max {summary['dots_labelled_per_frame_max']} "
              f"(of {summary['dots_detected_per_frame_mean']:.1f} detected)")
        print(f"mean reprojection error {summary['mean_reprojection_error_px']:.3f} px; {n_frames} frames in {elapsed:.1f} s ({summary['frames_per_s']:.0f} frames/s)")
        print(f"wrote {args.out}")
    return 0
