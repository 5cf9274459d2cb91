"""The ``vocalgrid`` command: parse arguments, call library functions, print summaries.

Libraries never print or exit; this module does both. Errors caused by the user's input (a bad file, a bad
flag value) are printed as one line and exit with status 2; anything else is a bug and shows a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.hle_dataset import RigNotFoundError

from . import bench, calibrate, dataset, demo, evaluate, export, label, reconstruct, rig, segment, simulate

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vocalgrid",
        description=(
            "Calibration, labelling, reconstruction and ground-truth simulation for laser-grid "
            "structured-light laryngoscopy. Lengths are in mm; see docs/conventions.md."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'vocalgrid COMMAND --help' for the options of a command. Try: vocalgrid rig show --rig hle",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details to stderr")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    rig.add_parser(commands)
    simulate.add_parser(commands)
    calibrate.add_parser(commands)
    label.add_parser(commands)
    segment.add_parser(commands)
    export.add_parser(commands)
    dataset.add_parser(commands)
    reconstruct.add_parser(commands)
    evaluate.add_parser(commands)
    demo.add_parser(commands)
    bench.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.run(args) or 0)
    except RigNotFoundError as error:
        print(f"vocalgrid {args.command}: error: {error}: give --rig RIG (file or preset), or --camera CAM --laser LASER", file=sys.stderr)
        return 2
    except (FileFormatError, ValueError) as error:
        print(f"vocalgrid {args.command}: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("vocalgrid: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
