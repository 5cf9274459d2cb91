"""Score moved-rig renders and fit / check the index confidence's calibration (issue 23).

    # label each render and score it against its truth
    python scripts/index_reliability.py score SEQ.h5 ... --out records.json
    # the calibration to ship
    python scripts/index_reliability.py fit records.json ...
    # exact / refused / ECE / bins
    python scripts/index_reliability.py summary records.json ...
    # the reliability diagram the label report draws (--source: what the renders were)
    python scripts/index_reliability.py summary records.json --write-diagram-data DIAGRAM.json --source "..."
    # fit on those seeds, score the rest
    python scripts/index_reliability.py heldout records.json ... --fit-k 0 1 2 5 6

The renders: ``vocalgrid simulate invivo-moved --out D --frames 4`` (48 videos) and more seeds of the same
spec (``vocalgrid bench label-moved-renders`` renders them itself).
"""

from __future__ import annotations

import argparse
import json
import re
import sys

import numpy as np
from tqdm import tqdm

from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence
from vocalgrid.datasets.files import write_json
from vocalgrid.workflows.index_reliability import (
    fit_isotonic,
    fit_platt,
    reliability_diagram_data,
    score_sequence,
    summarise,
    write_records,
)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="action", required=True)
    score = sub.add_parser("score")
    score.add_argument("sequences", nargs="+")
    score.add_argument("--out", required=True)
    sub.add_parser("fit").add_argument("records", nargs="+")
    summary = sub.add_parser("summary")
    summary.add_argument("records", nargs="+")
    summary.add_argument(
        "--write-diagram-data",
        metavar="PATH",
        help="also write the reliability diagram of the calibrated "
        "confidence as JSON (the package's workflows/index_reliability.json, drawn by the label report)",
    )
    summary.add_argument(
        "--source",
        default=None,
        help="the diagram's 'source': which videos, labelled by which labeller and when",
    )
    summary.add_argument("--command", default="python scripts/index_reliability.py score D/*.h5 --out R.json",
                         help="the diagram's 'command': what scored the records")
    heldout = sub.add_parser("heldout")
    heldout.add_argument("records", nargs="+")
    heldout.add_argument(
        "--fit-k",
        type=int,
        nargs="+",
        required=True,
        help="seed groups k (file names moved-K-NNN; the spec's own: 0) to fit on",
    )
    args = parser.parse_args()
    if args.action == "score":
        records = [score_sequence(path) for path in tqdm(args.sequences, file=sys.stderr)]
        write_records(records, args.out)
        return 0
    records = [r for path in args.records for r in json.loads(open(path, encoding="utf-8").read())]
    if args.action == "fit":
        labelled = [r for r in records if not r["refused"]]
        raw, exact = (
            np.array([r["raw_confidence"] for r in labelled]),
            np.array([r["exact"] for r in labelled]),
        )
        a, b = fit_platt(raw, exact)
        print(f"# fitted on {len(labelled)} labelled of {len(records)} videos")
        print(f"INDEX_CALIBRATION = ({a:.3f}, {b:.3f})")
        steps = fit_isotonic(raw, exact, prior=1.0, min_count=5)
        print(
            "# for comparison, the isotonic steps (raw from, share exact): "
            + ", ".join(f"({s:.3f}, {v:.3f})" for s, v, _ in steps)
        )
        return 0
    if args.action == "heldout":
        return _held_out(records, set(args.fit_k))
    for r in records:  # the calibrated confidence by the table shipped now, whichever scored the records
        if not r["refused"]:
            r["confidence"] = calibrated_index_confidence(r["raw_confidence"])
    for key in ("raw_confidence", "confidence"):
        print(f"-- {key}")
        for name, value in summarise(records, key=key).items():
            print(f"  {name:<28} {value:8.3f}")
    if args.write_diagram_data:
        source = args.source or f"{len(records)} scored videos from {', '.join(args.records)}"
        write_json(
            args.write_diagram_data, reliability_diagram_data(records, source=source, command=args.command)
        )
        print(f"wrote {args.write_diagram_data}")
    return 0


def _seed_group(record: dict) -> int:
    """k of a render named ``moved-K-NNN.h5`` (more seeds of the spec), 0 for the spec's own videos."""
    match = re.search(r"moved-(\d+)-\d+\.h5$", str(record["file"]))
    return int(match.group(1)) if match else 0


def _held_out(records: list, fit_k: set) -> int:
    """Fit the calibration on the seed groups ``fit_k``, score the other videos with it: ECE and bins."""
    labelled = [r for r in records if not r["refused"]]
    fit = [r for r in labelled if _seed_group(r) in fit_k]
    test = [r for r in records if _seed_group(r) not in fit_k]
    a, b = fit_platt(np.array([r["raw_confidence"] for r in fit]), np.array([r["exact"] for r in fit]))
    for r in test:
        if not r["refused"]:
            r["confidence"] = calibrated_index_confidence(r["raw_confidence"], (a, b))
    print(
        f"# fitted on {len(fit)} videos (k = {sorted(fit_k)}): a = {a:.3f}, b = {b:.3f}; scored on "
        f"{len(test)}"
    )
    for name, value in summarise(test, key="confidence").items():
        print(f"  {name:<28} {value:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
