"""Score moved-rig renders and fit / check the index confidence's calibration (issue 23).

    python scripts/index_reliability.py score SEQ.h5 ... --out records.json   # label each, score against truth
    python scripts/index_reliability.py fit records.json ...                    # the isotonic table to ship
    python scripts/index_reliability.py summary records.json ...                # exact / refused / ECE / bins

The renders: ``vocalgrid simulate invivo-moved --out D --frames 4`` (48 videos) and more seeds of the same
spec (``vocalgrid bench label-moved-renders`` renders them itself).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from tqdm import tqdm

from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence
from vocalgrid.workflows.index_reliability import fit_isotonic, fit_platt, score_sequence, summarise, write_records


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="action", required=True)
    score = sub.add_parser("score")
    score.add_argument("sequences", nargs="+")
    score.add_argument("--out", required=True)
    for name in ("fit", "summary"):
        sub.add_parser(name).add_argument("records", nargs="+")
    args = parser.parse_args()
    if args.action == "score":
        records = [score_sequence(path) for path in tqdm(args.sequences, file=sys.stderr)]
        write_records(records, args.out)
        return 0
    records = [r for path in args.records for r in json.loads(open(path, encoding="utf-8").read())]
    if args.action == "fit":
        labelled = [r for r in records if not r["refused"]]
        raw, exact = np.array([r["raw_confidence"] for r in labelled]), np.array([r["exact"] for r in labelled])
        a, b = fit_platt(raw, exact)
        print(f"# fitted on {len(labelled)} labelled of {len(records)} videos")
        print(f"INDEX_CALIBRATION = ({a:.3f}, {b:.3f})")
        steps = fit_isotonic(raw, exact, prior=1.0, min_count=5)
        print("# for comparison, the isotonic steps (raw from, share exact): " + ", ".join(f"({s:.3f}, {v:.3f})" for s, v, _ in steps))
        return 0
    for r in records:  # the calibrated confidence by the table shipped now, whichever scored the records
        if not r["refused"]:
            r["confidence"] = calibrated_index_confidence(r["raw_confidence"])
    for key in ("raw_confidence", "confidence"):
        print(f"-- {key}")
        for name, value in summarise(records, key=key).items():
            print(f"  {name:<28} {value:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
