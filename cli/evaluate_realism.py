"""``vocalgrid evaluate realism REAL... --sim SEQ.h5...``: do simulated sequences look like real recordings?

Laser-dot contrast (peak above the local background ÷ background), peak ÷ noise, dot σ, nearest-neighbour
spacing, grey levels, specular-highlight density and the glottis's length ÷ width, measured on real frames
(images; dots found with ``detect_dots(frame, spacing_px=6.5)``) and on simulated sequences (their true
visible dots), side by side as a Markdown table (``--json`` for everything) and, with ``--picture``, the
frames next to each other.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser("realism", help="realism statistics of real frames and simulated sequences, side by side", description=__doc__)
    parser.add_argument("real", nargs="*", type=Path, metavar="REAL", help="real frames (images) or folders of them")
    parser.add_argument("--sim", nargs="+", type=Path, default=[], metavar="SEQ", help="simulated sequence .h5 files or folders of them")
    parser.add_argument("--frames-per-sequence", type=int, default=4, metavar="N", help="evenly spaced frames measured per sequence (default 4)")
    parser.add_argument("--picture", type=Path, metavar="PNG", help="write the frames side by side to this image")
    parser.add_argument("--json", action="store_true", help="machine-readable output (every frame's figures)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import cv2

    from vocalgrid.workflows.realism import evaluate_realism, realism_markdown, realism_picture

    with tqdm(unit="item", file=sys.stderr, desc="measuring", disable=args.json) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        report = evaluate_realism(args.real, args.sim, frames_per_sequence=args.frames_per_sequence, progress=progress)
    if args.picture is not None:
        args.picture.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(args.picture), realism_picture(report)):
            raise ValueError(f"could not write {args.picture}")
    if args.json:
        print_json(report.as_dict())
        return 0
    print(realism_markdown(report), end="")
    if args.picture is not None:
        print(f"\npicture: {args.picture}")
    return 0
