"""``vocalgrid simulate SPEC --out DIR``: render a benchmark's sequences with complete ground truth.

SPEC is a shipped benchmark name (see ``--list``) or a TOML spec file: spec:NAME is always the shipped spec,
a value with a separator or a suffix (./invivo-hle, specs/a.toml) always a file, and a bare shipped name that
is also a file or folder here is refused as ambiguous. One HDF5 file per sequence is written into DIR. A
rerun resumes: a file that exists is skipped when it was made with the same settings (spec, rig, seed,
frames, vocalgrid version: its fingerprint), and refused otherwise, before anything is rendered, unless
--overwrite renders it again. Ctrl-C loses nothing that was finished (unfinished files never appear under
their final names).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

from vocalgrid.datasets.files import check_output_folder, refuse_input_as_output
from vocalgrid.datasets.sequence import MAX_FRAMES
from vocalgrid.datasets.specs import list_specs

#: Most local worker processes (each renders one sequence at a time with its own scene and memory).
MAX_WORKERS = 256


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "simulate",
        help="render benchmark sequences (Mitsuba, CPU) with complete ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "spec",
        nargs="?",
        metavar="SPEC_OR_PRESET",
        help=f"benchmark spec: {', '.join(list_specs())} (spec:NAME is always the shipped one) "
        "or a .toml file (a path with a suffix or separator, e.g. ./my-spec.toml)",
    )
    parser.add_argument("--out", type=Path, help="output folder (one .h5 per sequence)")
    parser.add_argument("--frames", type=int, metavar="N", help="override the number of frames per sequence")
    parser.add_argument("--seed", type=int, metavar="S", help="override the spec's base seed")
    parser.add_argument(
        "--only", nargs="+", metavar="NAME", help="simulate only these sequences (names or indices)"
    )
    parser.add_argument(
        "--workers", type=int, default=1, metavar="N", help="local worker processes (default 1)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the tasks on a Dask distributed scheduler, e.g. tcp://host:8786",
    )
    parser.add_argument("--scheduler-timeout", type=float, default=None, metavar="S",
                        help="seconds to wait for the scheduler to answer before giving up (default 10)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="render again the files in DIR that were made with other settings (default: refuse them)",
    )
    parser.add_argument(
        "--list", action="store_true", help="list the sequences of SPEC (or the shipped specs) and exit"
    )
    parser.set_defaults(run=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    from vocalgrid.simulator.generate import DEFAULT_SCHEDULER_TIMEOUT_S, simulate_benchmark
    from vocalgrid.simulator.spec import load_benchmark

    if args.spec is None:
        if not args.list:
            raise ValueError("give a SPEC (e.g. invivo-hle) or --list")
        print("\n".join(list_specs()))
        return 0
    if args.frames is not None and not 1 <= args.frames <= MAX_FRAMES:
        raise ValueError(f"--frames {args.frames} is outside the sane range 1 … {MAX_FRAMES}")
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed {args.seed} is outside the range 0 … 2**63 - 1")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise ValueError(f"--workers {args.workers} is outside the sane range 1 … {MAX_WORKERS}")
    timeout_s = DEFAULT_SCHEDULER_TIMEOUT_S if args.scheduler_timeout is None else args.scheduler_timeout
    if not (math.isfinite(timeout_s) and 0 < timeout_s <= 3600):
        raise ValueError(
            f"--scheduler-timeout {args.scheduler_timeout:g} is outside the sane range (0, 3600] s"
        )
    if args.scheduler_timeout is not None and args.scheduler is None:
        raise ValueError("--scheduler-timeout applies to --scheduler ADDRESS only")
    benchmark = load_benchmark(args.spec, frames=args.frames, seed=args.seed)
    if args.list:
        from vocalgrid.simulator.generate import sequence_rigs

        for sequence in benchmark.sequences:
            moved = ""
            if sequence.spec.moved_rig is not None:  # the change of its rig, drawn from its seed
                change = sequence_rigs(sequence.spec, seed=sequence.seed)[2].describe()
                du, dv = change["principal_offset_px"]
                moved = (
                    f"  moved rig: roll {change['roll_deg']:+.2f}°, tilt {change['tilt_deg']:+.2f}°, "
                    f"crop offset ({du:+.1f}, {dv:+.1f}) px, baseline {change['baseline_change_mm']:+.2f} mm"
                )
            print(f"{sequence.index:>3}  {sequence.name}  ({sequence.spec.video.frames} frames){moved}")
        return 0
    if args.out is None:
        raise ValueError("--out DIR is required")
    refuse_input_as_output(args.out, [("the benchmark spec", benchmark.path)])
    check_output_folder(args.out)  # a file, a path under a file, a folder that cannot be written: refused now
    selected = [
        s
        for s in benchmark.sequences
        if args.only is None or s.name in args.only or str(s.index) in args.only
    ]
    frames_each = {s.name: s.spec.video.frames for s in selected}
    print(f"vocalgrid simulate: {benchmark.name} ({benchmark.path.name}), {len(selected)} sequences × "
          f"{'/'.join(sorted({str(n) for n in frames_each.values()}))} frames, seed {benchmark.seed}, "
          f"{'scheduler ' + args.scheduler if args.scheduler else f'{args.workers} worker(s)'} → {args.out}/")
    start = time.perf_counter()
    bars: dict[
        str, tqdm
    ] = {}  # opened on the first report, so that an error found up front is the only output
    per_frame = args.workers == 1 and not args.scheduler
    results = []

    def sequences_bar() -> tqdm:
        if "sequences" not in bars:
            bars["sequences"] = tqdm(
                total=len(selected), unit="seq", desc="sequences", file=sys.stderr, position=0
            )
        return bars["sequences"]

    def on_done(result) -> None:
        results.append(result)
        sequences_bar().update(1)
        sequences_bar().set_postfix_str(f"{result.path.name}{' (exists)' if result.skipped else ''}")

    def on_frame(done: int, total: int) -> None:
        if not per_frame:
            return
        sequences_bar()
        if "frames" not in bars:
            bars["frames"] = tqdm(unit="frame", desc="frames", file=sys.stderr, position=1, leave=False)
        if done == 1:
            bars["frames"].reset(total=total)
        bars["frames"].update(1)

    try:
        simulate_benchmark(
            benchmark,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            scheduler_timeout_s=timeout_s,
            only=args.only,
            overwrite=args.overwrite,
            on_done=on_done,
            on_frame=on_frame,
        )
    finally:
        for name in ("frames", "sequences"):
            if name in bars:
                bars[name].close()
    rendered = [r for r in results if not r.skipped]
    frames = sum(r.n_frames for r in rendered)
    elapsed = time.perf_counter() - start
    print(
        f"wrote {len(rendered)} sequence(s), {frames} frames in {elapsed:.1f} s"
        + (f" ({frames / elapsed:.2f} frames/s)" if frames else "")
        + (
            f"; skipped {len(results) - len(rendered)} that existed with the same settings"
            if len(results) > len(rendered)
            else ""
        )
    )
    for result in sorted(results, key=lambda r: r.path.name):
        print(f"  {result.path}")
    return 0
