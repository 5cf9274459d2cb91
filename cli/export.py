"""``vocalgrid export hle | bagls``: write sequences in the layouts of the HLE dataset and of BAGLS."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "export", help="export sequences for other tools (HLE layout)", description=__doc__
    )
    sub = parser.add_subparsers(dest="export_format", metavar="FORMAT", required=True)
    hle = sub.add_parser(
        "hle",
        help="frames (PNG folder or lossless AVI) + HLE-layout JSON (2DPoints, 3DPoints, "
             "GlottalSegmentation, ...)",
        description="Write DIR/NAME.json (2DPoints F×X×Y×2 with NaN where unseen, 3DPoints, "
        "GlottalSegmentation, GlottalMidline, Offset = [0, 0]) and the frames as DIR/NAME/NNNNN.png or "
        "DIR/NAME.avi (FFV1, lossless).",
    )
    hle.add_argument(
        "sequences", nargs="+", type=Path, metavar="SEQUENCE.h5", help="simulated sequence file(s)"
    )
    hle.add_argument("--out", type=Path, required=True, help="output folder")
    hle.add_argument(
        "--video", choices=("png", "avi"), default="png", help="frames as a PNG folder (default) or an AVI"
    )
    hle.set_defaults(run=run_export_hle)
    bagls = sub.add_parser(
        "bagls",
        help="frames + glottis masks in the BAGLS layout (N.png, N_seg.png, N.meta) for training segmenters",
        description="Write every --every-th frame of the sequences as DIR/N.png (frame), DIR/N_seg.png "
        "(glottis mask, 0/255) and DIR/N.meta (JSON), numbering frames from --start.",
    )
    bagls.add_argument(
        "sequences", nargs="+", type=Path, metavar="SEQUENCE.h5", help="simulated sequence file(s)"
    )
    bagls.add_argument("--out", type=Path, required=True, help="output folder")
    bagls.add_argument(
        "--every", type=int, default=1, metavar="K", help="export every K-th frame (default 1)"
    )
    bagls.add_argument("--start", type=int, default=0, metavar="N", help="first file number (default 0)")
    bagls.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the files of an earlier export that this one writes (default: refuse them; --start N "
        "numbers the new files after them instead)",
    )
    bagls.set_defaults(run=run_export_bagls)


def _sequences(args: argparse.Namespace) -> list[tuple[str, Path]]:
    return [("an input sequence", path) for path in args.sequences]


def _refuse_same_names(sequences: list[Path], what: str) -> None:
    """Refuse, before anything is written, two inputs whose outputs have the same name (the first would be
    lost)."""
    seen: dict[str, Path] = {}
    for path in sequences:
        if path.stem in seen:
            raise ValueError(
                f"two inputs would write the same {what.format(stem=path.stem)}: {seen[path.stem]} and "
                f"{path} (rename one, or export them into different --out folders; nothing was written)"
            )
        seen[path.stem] = path


def run_export_hle(args: argparse.Namespace) -> int:
    import glob

    from vocalgrid.datasets.files import check_output_folder, refuse_input_as_output
    from vocalgrid.datasets.hle_export import check_frames_folder, export_hle

    _refuse_same_names(args.sequences, f"{{stem}}.json and {{stem}}{'/' if args.video == 'png' else '.avi'}")
    stems = [glob.escape(path.stem) for path in args.sequences]
    refuse_input_as_output(
        args.out,
        _sequences(args),
        writes=[f"{stem}{end}" for stem in stems for end in (".json", ".avi", "/[0-9]*.png")],
    )
    check_output_folder(args.out)  # before the first sequence is read
    if args.video == "png":
        for path in (
            args.sequences
        ):  # each sequence's frames folder, replaced as a whole: nothing else in it, no link out
            check_frames_folder(args.out, path.stem)
    for sequence in args.sequences:
        for path in export_hle(sequence, args.out, video=args.video):
            print(f"wrote {path}")
    return 0


def run_export_bagls(args: argparse.Namespace) -> int:
    from vocalgrid.datasets.files import check_output_folder, refuse_input_as_output
    from vocalgrid.datasets.bagls import export_bagls

    if args.every < 1:
        raise ValueError(f"--every must be at least 1, got {args.every}")
    if args.start < 0:
        raise ValueError(f"--start must be 0 or more, got {args.start}")
    refuse_input_as_output(args.out, _sequences(args), writes=("*.png", "*.meta"))
    check_output_folder(args.out)

    count = export_bagls(
        args.sequences, args.out, every=args.every, start_index=args.start, overwrite=args.overwrite
    )
    print(
        f"wrote {count} frames ({args.start}.png … {args.start + count - 1}.png with _seg.png and .meta) to "
        f"{args.out}"
    )
    return 0
