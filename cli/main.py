"""The ``vocalgrid`` command: parse arguments, call library functions, print summaries.

Libraries never print or exit; this module does both. Every failure is one line on stderr, naming the file or
option: errors caused by the user's input (a bad file, a bad flag value, an output path that cannot be
written) exit with status 2, runtime failures (disk full, an I/O error, a bug) with status 1. ``--debug``
re-raises instead, for the traceback.
"""

from __future__ import annotations

import argparse
import errno
import logging
import sys
from collections.abc import Sequence

from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.files import describe_os_error
from vocalgrid.datasets.hle_dataset import RigNotFoundError

from . import (
    bench,
    calibrate,
    dataset,
    demo,
    evaluate,
    export,
    label,
    reconstruct,
    review,
    rig,
    segment,
    simulate,
)

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vocalgrid",
        description=(
            "Calibration, labelling, reconstruction and ground-truth simulation for laser-grid "
            "structured-light laryngoscopy. Lengths are in mm; see docs/conventions.md."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'vocalgrid COMMAND --help' for the options of a command. Try: vocalgrid rig show --rig "
               "hle",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details to stderr")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the Python traceback of a failure instead of the one-line message (also accepted after "
             "the command)",
    )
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
    review.add_parser(commands)
    demo.add_parser(commands)
    bench.add_parser(commands)
    return parser


#: OSErrors that come from the path the user gave (exit 2); any other OSError is a runtime failure (exit 1).
_BAD_PATH_ERRORS = (
    PermissionError,
    NotADirectoryError,
    IsADirectoryError,
    FileExistsError,
    FileNotFoundError,
)


def _split_debug(argv: Sequence[str]) -> tuple[list[str], bool]:
    """``--debug`` anywhere before a ``--`` (so ``vocalgrid label ... --debug`` works too)."""
    argv = list(argv)
    head = argv[: argv.index("--")] if "--" in argv else argv
    debug = "--debug" in head
    if debug:
        position = head.index("--debug")
        argv = argv[:position] + argv[position + 1:]
    return argv, debug


def _print_any_file_name() -> None:
    """Let stdout print file names that are not text in its encoding (a folder made from other bytes, which
    Python holds with surrogate escapes): as the bytes of the name (``surrogateescape``), instead of failing
    with ``UnicodeEncodeError`` after the work is done. (stderr already escapes them:
    ``backslashreplace``.)"""
    stream = sys.stdout
    if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
        try:
            stream.reconfigure(errors="surrogateescape")
        except (ValueError, OSError):  # pragma: no cover - a stream that cannot change
            pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    _print_any_file_name()
    argv, debug = _split_debug(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.debug = debug or args.debug
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    command = f"vocalgrid {args.command}"

    def fail(message: str, status: int) -> int:
        print(f"{command}: error: {message}", file=sys.stderr)
        return status

    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("vocalgrid: interrupted", file=sys.stderr)
        return 130
    except Exception as error:
        if args.debug:
            raise
        if isinstance(error, RigNotFoundError):
            return fail(f"{error}: give --rig RIG (file or preset), or --camera CAM --laser LASER", 2)
        if isinstance(error, (FileFormatError, ValueError)):
            return fail(str(error), 2)
        if isinstance(error, _BAD_PATH_ERRORS) or (isinstance(error, OSError) and error.errno == errno.EROFS):
            return fail(
                describe_os_error(error), 2
            )  # (a read-only file system is a path the user chose, as a folder without write permission)
        if isinstance(error, OSError):
            return fail(describe_os_error(error), 1)
        if isinstance(error, MemoryError):
            return fail("out of memory: use fewer or smaller frames (or a machine with more memory)", 1)
        reason = str(error).strip().splitlines()[0] if str(error).strip() else ""
        return fail(f"internal error ({type(error).__name__}{': ' + reason if reason else ''}); "
                    f"rerun with --debug for the traceback and please report it", 1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
