"""``vocalgrid evaluate STAGE ...``: score a module's output against ground truth.

Each stage's subcommand lives in its own module ``cli/evaluate_<stage>.py`` with an
``add_parser(subcommands)`` function, listed in :data:`STAGE_MODULES`.
"""

from __future__ import annotations

import argparse
import importlib

#: The modules that add an ``evaluate`` subcommand (``cli/evaluate_<stage>.py``), in --help order.
STAGE_MODULES: tuple[str, ...] = (
    "evaluate_detection",
    "evaluate_labelling",
    "evaluate_calibration",
    "evaluate_reconstruction",
    "evaluate_realism",
)


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "evaluate",
        help="score labelling, calibration or reconstruction against ground truth",
        description=__doc__,
    )
    sub = parser.add_subparsers(dest="evaluate_stage", metavar="STAGE", required=True)
    for name in STAGE_MODULES:
        importlib.import_module(f"{__package__}.{name}").add_parser(sub)
