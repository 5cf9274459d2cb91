"""``vocalgrid export hle SEQUENCE.h5 --out DIR``: write a sequence in the public HLE dataset's layout."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("export", help="export sequences for other tools (HLE layout)", description=__doc__)
    sub = parser.add_subparsers(dest="export_format", metavar="FORMAT", required=True)
    hle = sub.add_parser(
        "hle",
        help="frames (PNG folder or lossless AVI) + HLE-layout JSON (2DPoints, 3DPoints, GlottalSegmentation, ...)",
        description="Write DIR/NAME.json (2DPoints F×X×Y×2 with NaN where unseen, 3DPoints, GlottalSegmentation, "
        "GlottalMidline, Offset = [0, 0]) and the frames as DIR/NAME/NNNNN.png or DIR/NAME.avi (FFV1, lossless).",
    )
    hle.add_argument("sequences", nargs="+", type=Path, metavar="SEQUENCE.h5", help="simulated sequence file(s)")
    hle.add_argument("--out", type=Path, required=True, help="output folder")
    hle.add_argument("--video", choices=("png", "avi"), default="png", help="frames as a PNG folder (default) or an AVI")
    hle.set_defaults(run=run_export_hle)


def run_export_hle(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.hle_export import export_hle

    for sequence in args.sequences:
        for path in export_hle(sequence, args.out, video=args.video):
            print(f"wrote {path}")
    return 0
