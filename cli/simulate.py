"""``vocalgrid simulate SPEC --out DIR``: render a benchmark's sequences with complete ground truth.

SPEC is a shipped benchmark name (see ``--list``) or a TOML spec file. One HDF5 file per sequence is written
into DIR; files that exist are skipped, so rerunning an interrupted command resumes it, and Ctrl-C loses
nothing that was finished (unfinished files never appear under their final names).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tqdm import tqdm

from vocalgrid.datasets.specs import list_specs


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "simulate",
        help="render benchmark sequences (Mitsuba, CPU) with complete ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("spec", nargs="?", metavar="SPEC_OR_PRESET", help=f"benchmark spec: {', '.join(list_specs())} or a .toml file")
    parser.add_argument("--out", type=Path, help="output folder (one .h5 per sequence)")
    parser.add_argument("--frames", type=int, metavar="N", help="override the number of frames per sequence")
    parser.add_argument("--seed", type=int, metavar="S", help="override the spec's base seed")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="simulate only these sequences (names or indices)")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="local worker processes (default 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the tasks on a Dask distributed scheduler, e.g. tcp://host:8786")
    parser.add_argument("--list", action="store_true", help="list the sequences of SPEC (or the shipped specs) and exit")
    parser.set_defaults(run=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    from vocalgrid.simulator.generate import simulate_benchmark
    from vocalgrid.simulator.spec import load_benchmark

    if args.spec is None:
        if not args.list:
            raise ValueError("give a SPEC (e.g. invivo-hle) or --list")
        print("\n".join(list_specs()))
        return 0
    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    benchmark = load_benchmark(args.spec, frames=args.frames, seed=args.seed)
    if args.list:
        for sequence in benchmark.sequences:
            print(f"{sequence.index:>3}  {sequence.name}  ({sequence.spec.video.frames} frames)")
        return 0
    if args.out is None:
        raise ValueError("--out DIR is required")
    selected = [s for s in benchmark.sequences if args.only is None or s.name in args.only or str(s.index) in args.only]
    frames_each = {s.name: s.spec.video.frames for s in selected}
    print(f"vocalgrid simulate: {benchmark.name} ({benchmark.path.name}), {len(selected)} sequences × "
          f"{'/'.join(sorted({str(n) for n in frames_each.values()}))} frames, seed {benchmark.seed}, "
          f"{'scheduler ' + args.scheduler if args.scheduler else f'{args.workers} worker(s)'} → {args.out}/")
    start = time.perf_counter()
    sequences_bar = tqdm(total=len(selected), unit="seq", desc="sequences", file=sys.stderr, position=0)
    frames_bar = tqdm(unit="frame", desc="frames", file=sys.stderr, position=1, leave=False) if args.workers == 1 and not args.scheduler else None
    results = []

    def on_done(result) -> None:
        results.append(result)
        sequences_bar.update(1)
        sequences_bar.set_postfix_str(f"{result.path.name}{' (exists)' if result.skipped else ''}")

    def on_frame(done: int, total: int) -> None:
        if frames_bar is not None:
            if done == 1:
                frames_bar.reset(total=total)
            frames_bar.update(1)

    try:
        simulate_benchmark(
            benchmark, args.out, workers=args.workers, scheduler=args.scheduler, only=args.only, on_done=on_done, on_frame=on_frame
        )
    finally:
        if frames_bar is not None:
            frames_bar.close()
        sequences_bar.close()
    rendered = [r for r in results if not r.skipped]
    frames = sum(r.n_frames for r in rendered)
    elapsed = time.perf_counter() - start
    print(f"wrote {len(rendered)} sequence(s), {frames} frames in {elapsed:.1f} s"
          + (f" ({frames / elapsed:.2f} frames/s)" if frames else "")
          + (f"; skipped {len(results) - len(rendered)} that existed" if len(results) > len(rendered) else ""))
    for result in sorted(results, key=lambda r: r.path.name):
        print(f"  {result.path}")
    return 0
