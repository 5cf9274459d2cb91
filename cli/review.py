"""``vocalgrid review LABELS [--video VIDEO]``: look at a labels file over its frames in the browser, correct
it, save the corrections as a new file.

The page is served on 127.0.0.1 only, at an address with a random token (printed; opened in the default
browser unless --no-browser); it works offline. It shows each frame with its dots coloured by beam (hover:
beam, depth, confidence, track), the glottis outline and, on demand, the rig's epipolar segments; play, step
and scrub; a timeline of coverage, confidence, refused and edited frames. Corrections: shift the whole
recording's grid index by a beam (with the median depth and glottis length it gives), anchor a dot to a beam,
delete a dot, add a missed one (snapped to its centre), move the glottis outline; undo and redo. Saving writes
a new labels file (the corrections re-triangulated and recorded in its provenance) or the HLE layout, into
the labels file's folder (or --save-dir) under a plain file name, never over the input.

Without --video, the video recorded in the labels file is used where it still exists. Stop with Ctrl-C.
Needs the optional extra: pip install 'vocalgrid[review]'.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import add_rig_options, number_in, rig_from_args

EXTRA_HINT = "the review page needs its web library: pip install 'vocalgrid[review]'"


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "review",
        help="look at and correct labels in the browser",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("labels", type=Path, metavar="LABELS", help="labels file (.h5, from vocalgrid label)")
    parser.add_argument(
        "--video",
        type=Path,
        default=None,
        metavar="VIDEO",
        help="the video the labels were made from (sequence .h5, .avi/.mp4, folder of frames); "
        "default: the one recorded in the labels file",
    )
    add_rig_options(parser)
    parser.add_argument(
        "--port", type=_port, default=0, metavar="N", help="TCP port on 127.0.0.1 (default 0: any free one)"
    )
    parser.add_argument("--save-dir", type=Path, default=None, metavar="DIR",
                        help="folder the page saves into (default: the labels file's folder)")
    parser.add_argument(
        "--no-browser", action="store_true", help="print the address only, do not open a browser"
    )
    parser.set_defaults(run=run_review)


_port = number_in(int, low=0, high=65535, expected="a port number 0-65535")


def run_review(args: argparse.Namespace) -> int:
    try:
        from vocalgrid.web.server import serve
    except ImportError as error:  # the optional extra is not installed: one line, as every other error
        if getattr(args, "debug", False):
            raise
        missing = getattr(error, "name", None)
        print(
            f"vocalgrid review: error: {EXTRA_HINT}" + (f" ({missing} is missing)" if missing else ""),
            file=sys.stderr,
        )
        return 2
    from vocalgrid.workflows.review import ReviewSession

    if args.save_dir is not None and not args.save_dir.is_dir():
        raise ValueError(f"--save-dir {args.save_dir} is not a folder")
    given = args.rig is not None or args.camera is not None or args.laser is not None
    rig = rig_from_args(args)[0] if given else None
    session = ReviewSession.open(args.labels, args.video, rig=rig)
    try:
        for warning in getattr(session, "warnings", []):
            print(f"warning: {warning}", file=sys.stderr)
        server = serve(session, port=args.port, save_dir=args.save_dir)
        try:
            info = session.info()
            print(
                f"vocalgrid review {args.labels}: {session.n_frames} frames of {info.get('video_path')}",
                file=sys.stderr,
            )
            print(f"saves go into {server.save_dir}", file=sys.stderr)
            print(server.url, flush=True)
            if not args.no_browser and not server.open_browser():
                print("no browser could be opened: open the address above", file=sys.stderr)
            print("serving on 127.0.0.1 only; Ctrl-C stops", file=sys.stderr)
            try:
                server.wait()
            except KeyboardInterrupt:
                print("stopped", file=sys.stderr)
        finally:
            server.close()
    finally:
        session.close()
    return 0
