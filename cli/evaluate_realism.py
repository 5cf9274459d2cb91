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
    from vocalgrid.datasets._files import atomic_path, check_output_file, refuse_input_as_output
    from vocalgrid.datasets.images import write_image_file
    from vocalgrid.workflows.realism import evaluate_realism, realism_markdown, realism_picture

    if args.picture is not None:
        inputs = [("a real frame", path) for path in args.real] + [("a simulated sequence", path) for path in args.sim]
        for folder in (path for path in [*args.real, *args.sim] if path.is_dir()):
            inputs += [("an input file", path) for path in sorted(folder.iterdir()) if path.is_file()]
        refuse_input_as_output(args.picture, inputs, option="--picture")
        check_output_file(args.picture)

    with tqdm(unit="item", file=sys.stderr, desc="measuring", disable=args.json) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        report = evaluate_realism(args.real, args.sim, frames_per_sequence=args.frames_per_sequence, progress=progress)
    if args.picture is not None:
        picture = realism_picture(report)

        def write(tmp: Path) -> None:
            if not write_image_file(tmp, picture):
                raise ValueError(f"could not write {args.picture}")

        atomic_path(args.picture, write)  # a link there is replaced, never written through
    if args.json:
        print_json(report.as_dict())
        return 0
    print(realism_markdown(report), end="")
    if args.picture is not None:
        print(f"\npicture: {args.picture}")
    return 0
