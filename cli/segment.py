"""``vocalgrid segment INPUT... --out DIR``: find the glottis in real or simulated endoscopy images or a
video.

INPUT is one or more image files (PNG, JPEG, BMP, TIFF; grey or colour, 8 or 16 bit), folders of images
(sorted by name; BAGLS masks named *_seg.png are skipped), or one video (.avi, .mp4, .mkv, .mov, or a
sequence .h5). No laser is needed; laser dots in the frames are tolerated.

Each image is segmented alone: the glottis is taken as the dark, elongated gap between the bright folds
(near the middle of the endoscope's field, roughly vertical), with its boundary set per image between the
gap's dark level and the folds around it; a closed glottis gives an empty mask. A video's frames are
segmented together: the per-frame detections agree on where the glottis is, and one threshold against each
pixel's tissue level gives a consistent glottal area waveform (--mode frame segments every frame alone;
--mode laser is the labelling pipeline's method for laser-grid videos).

Writes DIR/<stem>_seg.png for images (BAGLS naming) and DIR/NNNNN_seg.png (5-digit frame number from 0)
for a video: uint8 masks, 255 = glottis. DIR may be the input folder itself (the BAGLS layout, each mask
beside its image): *_seg.png files are never read as images or frames, here or by label and reconstruct, so
the folder stays a video of its own frames. --json prints a summary: per image its area (px) and whether a
glottis was found; for a video the glottal area waveform (px per frame).

Examples:
  vocalgrid segment frames/ --out masks/
  vocalgrid segment 12.png 13.png --out masks/ --json
  vocalgrid segment clip.mp4 --out clip-masks/ --json > clip-area.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ._common import print_json


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "segment",
        help="glottis masks of images or a video (no laser needed)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "inputs", type=Path, nargs="+", metavar="INPUT", help="image files, folders of images, or one video"
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="folder for the masks (created if missing)"
    )
    parser.add_argument(
        "--mode",
        choices=("auto", "frame", "video", "laser"),
        default="auto",
        help="auto (default): images one by one, a video's frames together; frame: every frame alone; "
        "video: frames together; laser: the laser-grid method of the labelling pipeline",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(run=run_segment)


def run_segment(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.segment import segment_files, summary_dict

    bar: tqdm | None = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(
                total=total,
                desc="segmenting",
                unit="frame",
                file=sys.stderr,
                leave=False,
                disable=total < 20 or None,
            )
        bar.update(done - bar.n)

    try:
        report = segment_files(args.inputs, args.out, mode=args.mode, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    summary = summary_dict(report)
    if args.json:
        print_json(summary)
        return 0
    n = summary["count"]
    what = f"{n} frames of {report.video}" if report.kind == "video" else f"{n} image{'s' if n != 1 else ''}"
    print(
        f"segmented {what} ({report.mode} mode): glottis found in {summary['found']}; "
        f"{summary['ms_per_frame']:.0f} ms per frame"
    )
    if report.kind == "video":
        area = report.glottal_area_px
        print(
            f"glottal area {int(area.min())}–{int(area.max())} px (mean {area.mean():.0f}); most closed "
            f"frame {int(area.argmin())}"
        )
    beside = report.kind == "images" and any(
        Path(item.mask_path).parent.resolve() == Path(item.source).parent.resolve() for item in report.items
    )
    print(
        f"wrote {n} masks to {args.out}/"
        + (
            " (beside the images, named *_seg.png: no command reads them as images or frames)"
            if beside
            else ""
        )
    )
    return 0
