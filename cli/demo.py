"""``vocalgrid demo``: the whole chain on the embedded default, with an HTML report.

1. the HLE rig (embedded preset) is summarised and written in both calibration layouts;
2. an in-vivo-like video is simulated with it (Mitsuba, CPU) with complete ground truth;
3. our labeller labels the dots (glottis segmentation, detection, correspondence on the most-closed
   frame, tracking) and triangulates them;
4. the BM5 fold surfaces are reconstructed and measured;
5. every step is scored against the simulator's truth, and ``report.html`` shows pictures, scores and
   timings.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tqdm import tqdm


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "demo",
        help="simulate → label → reconstruct → evaluate on the embedded default (what 'make demo' runs)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--out", type=Path, default=Path("demo-output"), help="output folder (default demo-output)"
    )
    parser.add_argument(
        "--frames", type=int, default=100, help="frames of the simulated video (default 100 = 25 ms)"
    )
    parser.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.demo import run_demo as demo

    start = time.perf_counter()
    print(f"vocalgrid demo → {args.out}/")
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        key = stage.split(":")[0]
        bar = bars.get(key)
        if bar is None:
            unit, desc = (
                ("frame", "simulate") if key == "simulate" else ("stage", "label → reconstruct → evaluate")
            )
            bar = bars[key] = tqdm(total=total, unit=unit, file=sys.stderr, desc=desc)
        bar.update(done - bar.n)
        if ":" in stage:
            bar.set_postfix_str(stage.split(": ", 1)[1])

    try:
        result = demo(args.out, frames=args.frames, progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    width = max(len(r[0]) for r in result.rows)
    print(f"{'stage':<{width}}  {'seconds':>7}  result")
    for name, text, secs in result.rows:
        print(f"{name:<{width}}  {secs if secs == '' else f'{secs:7.1f}':>7}  {text}")
    print(f"report: {result.report}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0
