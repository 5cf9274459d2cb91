"""``vocalgrid evaluate realism REAL... --sim SEQ.h5...``: do simulated sequences look like real recordings?

Laser-dot contrast (peak above the local background ÷ background), peak ÷ noise, dot σ, nearest-neighbour
spacing, grey levels, specular-highlight density and the glottis's length ÷ width, measured on real frames
(images; dots found with ``detect_dots(frame, spacing_px=6.5)``) and on simulated sequences (their true
visible dots), side by side as a Markdown table (``--json`` for everything) and, with ``--picture``, the
frames next to each other. Scene-level statistics (tissue texture, edges, small bright structures, the open
glottis ÷ the tissue ring around it, the framing; inside each frame's field of view) follow in a second
table against the real frames' 5th–95th percentiles (real frames with masks beside them: ``_glottis_mask``
or BAGLS ``_seg``); ``--scene-picture`` draws a real and a simulated frame side by side with each
statistic's histogram for both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser(
        "realism",
        help="realism statistics of real frames and simulated sequences, side by side",
        description=__doc__,
    )
    parser.add_argument(
        "real", nargs="*", type=Path, metavar="REAL", help="real frames (images) or folders of them"
    )
    parser.add_argument(
        "--sim",
        nargs="+",
        type=Path,
        default=[],
        metavar="SEQ",
        help="simulated sequence .h5 files or folders of them",
    )
    parser.add_argument(
        "--frames-per-sequence",
        type=int,
        default=4,
        metavar="N",
        help="evenly spaced frames measured per sequence (default 4)",
    )
    parser.add_argument(
        "--picture", type=Path, metavar="PNG", help="write the frames side by side to this image"
    )
    parser.add_argument(
        "--scene-picture",
        type=Path,
        metavar="PNG",
        help="write a real and a simulated frame side by side with the scene statistics' histograms",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output (every frame's figures)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.files import atomic_path, check_output_file, refuse_input_as_output
    from vocalgrid.datasets.images import write_image_file
    from vocalgrid.workflows.realism import evaluate_realism, realism_markdown, realism_picture, scene_picture

    outputs = [
        (option, path)
        for option, path in (("--picture", args.picture), ("--scene-picture", args.scene_picture))
        if path is not None
    ]
    if outputs:
        inputs = [("a real frame", path) for path in args.real] + [
            ("a simulated sequence", path) for path in args.sim
        ]
        for folder in (path for path in [*args.real, *args.sim] if path.is_dir()):
            inputs += [("an input file", path) for path in sorted(folder.iterdir()) if path.is_file()]
        for option, path in outputs:
            refuse_input_as_output(path, inputs, option=option)
            check_output_file(path)
        if len(outputs) == 2 and args.picture.resolve() == args.scene_picture.resolve():
            raise ValueError("--picture and --scene-picture must be different files")

    with tqdm(unit="item", file=sys.stderr, desc="measuring", disable=args.json) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        report = evaluate_realism(
            args.real, args.sim, frames_per_sequence=args.frames_per_sequence, progress=progress
        )
    for option, path in outputs:
        picture = realism_picture(report) if option == "--picture" else scene_picture(report)

        def write(tmp: Path, picture=picture, path=path) -> None:
            if not write_image_file(tmp, picture):
                raise ValueError(f"could not write {path}")

        atomic_path(path, write)  # a link there is replaced, never written through
    if args.json:
        print_json(report.as_dict())
        return 0
    print(realism_markdown(report), end="")
    for option, path in outputs:
        print(f"\n{option.removeprefix('--')}: {path}")
    return 0
