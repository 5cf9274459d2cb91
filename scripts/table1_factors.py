"""Where do the baselines' L1 figures differ from the seed paper's Table 1? One factor at a time (issue 29).

    vocalgrid simulate silicone-real --out DIR --frames 24            # once: 21 videos, 31 × 31 grid
    python scripts/table1_factors.py DIR --out docs-table.md           # every factor, as a Markdown table
    python scripts/table1_factors.py DIR --only sweep input            # some factor groups only

Every run labels the same most-closed frame of every video (as ``vocalgrid evaluate labelling`` does), with
the same dots, the same random streams and the same regions of interest, and changes one setting of the
baselines (MS → GA → RHC) or of the scoring protocol against the reference setting (the published code's
sweep, dots from our detector, 20 ROIs of 5 × 5 spacings per video, ROIs pooled). The dots of each video
(detected once) are cached in ``--cache`` so that a rerun skips the detector (delete the cache after changing
the detector or the renders).
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from vocalgrid.datasets.sequence import SequenceFile
from vocalgrid.toolkit.evaluation.labelling import (
    average_l1,
    match_dots,
    roi_l1_values,
    sample_roi_centres,
    simulate_detections,
    grid_l1,
    median_spacing_px,
)
from vocalgrid.toolkit.labelling import BASELINE_MAX_GAP_MM
from vocalgrid.toolkit.labelling._common import EpipolarGeometry, corrected_rig, finish
from vocalgrid.toolkit.labelling.ga import label_ga
from vocalgrid.toolkit.labelling.ms import label_ms
from vocalgrid.toolkit.labelling.rhc import label_rhc
from vocalgrid.workflows.evaluate_labelling import PAPER_TABLE1, _column_of, _detected_dots, benchmark_files

BASELINES = ("ms", "ga", "rhc")


@dataclass(frozen=True)
class Video:
    name: str
    column: str
    distance_mm: float
    index: int
    rig: object
    truth: np.ndarray  # (X, Y, 2)
    depth_mm: np.ndarray  # (X, Y) camera depth of each true hit
    detected: np.ndarray  # (M, 2)


@dataclass(frozen=True)
class Setting:
    """One experiment: the baselines' options and the scoring protocol."""

    input: str = "detected"  # detected | true | true-noisy
    noise_px: float = 0.3
    drop_fraction: float = 0.05
    spurious_fraction: float = 0.03
    lpu_turn_deg: tuple[float, float, float] = (
        0.0,
        0.0,
        0.0,
    )  # the labellers' rig misses the true one by this turn
    sweep_range_mm: tuple[float, float] | None = (40.0, 80.0)  # along the beam (the code)
    depth_range_mm: tuple[float, float] | None = None  # camera depth (replaces the along-beam range)
    radius_px: float = 2.0
    step_mm: float = 0.5
    order: str = "x-ascending"
    pick: str = "nearest"
    only_visible_beams: bool = False
    ga_anchor: str = "ms"  # ms | truth
    roi_size: float = 5.0
    n_rois: int = 20
    averaging: str = "rois"  # rois | videos | labels | all-dots


def load_videos(data: Path, benchmark: str, cache: Path | None) -> list[Video]:
    if cache is not None and cache.exists():
        return pickle.loads(cache.read_bytes())
    videos = []
    for index, path in enumerate(benchmark_files(data, benchmark)):
        with SequenceFile(path) as seq:
            frame_index = int(np.argmin(seq.truth("glottal_area_px")))
            truth = seq.truth("beam_uv_px", frame_index)
            depth = seq.truth("beam_xyz_mm", frame_index)[..., 2]
            frame = seq.frame(frame_index)
            rig = seq.rig
            column = _column_of(seq)
            swept = (seq.provenance or {}).get("swept") or {}
        videos.append(
            Video(
                name=path.stem,
                column=column,
                distance_mm=float(swept.get("camera.distance_mm", math.nan)),
                index=index,
                rig=rig,
                truth=truth,
                depth_mm=depth,
                detected=_detected_dots(frame, rig),
            )
        )
        print(f"  loaded {path.name}: {len(videos[-1].detected)} dots", file=sys.stderr)
    if cache is not None:
        cache.write_bytes(pickle.dumps(videos))
    return videos


def dots_of(video: Video, setting: Setting, seed: int) -> np.ndarray:
    streams = np.random.SeedSequence([seed, video.index]).spawn(3)
    if setting.input == "detected":
        return video.detected
    if setting.input == "true":
        flat = video.truth.reshape(-1, 2)
        visible = flat[np.all(np.isfinite(flat), axis=1)]
        return visible[np.random.default_rng(streams[0]).permutation(len(visible))]
    if setting.input == "true-noisy":
        return simulate_detections(
            video.truth,
            rng=np.random.default_rng(streams[0]),
            noise_px=setting.noise_px,
            drop_fraction=setting.drop_fraction,
            spurious_fraction=setting.spurious_fraction,
        )
    raise ValueError(setting.input)


def run_video(video: Video, setting: Setting, seed: int) -> dict[str, dict]:
    """The three baselines' labels of one video, scored: per method the ROI values and per-dot L1."""
    streams = np.random.SeedSequence([seed, video.index]).spawn(3)
    uv = dots_of(video, setting, seed)
    rig = corrected_rig(video.rig, tuple(np.radians(setting.lpu_turn_deg)))
    geometry = EpipolarGeometry(rig)
    match = match_dots(uv, video.truth)
    visible_beams = np.all(np.isfinite(video.truth.reshape(-1, 2)), axis=1)
    ms = label_ms(
        uv,
        rig,
        geometry=geometry,
        sweep_range_mm=setting.sweep_range_mm or (40.0, 80.0),
        depth_range_mm=setting.depth_range_mm,
        radius_px=setting.radius_px,
        step_mm=setting.step_mm,
        order=setting.order,
        pick=setting.pick,
        beams=visible_beams if setting.only_visible_beams else None,
    )
    rng = np.random.default_rng(streams[1])
    anchor = ms if setting.ga_anchor == "ms" else match.true_beam
    ga, _ = label_ga(uv, rig, anchor, rng=rng, geometry=geometry)
    rhc, _ = label_rhc(uv, rig, ga, rng=rng, geometry=geometry)
    spacing = median_spacing_px(video.truth)
    centres = sample_roi_centres(video.truth, setting.n_rois, rng=np.random.default_rng(streams[2]))
    out = {}
    for method, labels in (("ms", ms), ("ga", ga), ("rhc", rhc)):
        labels = finish(rig, uv, labels, method, max_gap_mm=BASELINE_MAX_GAP_MM).beam_index
        l1 = grid_l1(labels, match.true_beam, rig.grid_shape)
        true_uv = video.truth.reshape(-1, 2)[np.where(match.true_beam >= 0, match.true_beam, 0)]
        per_roi = roi_l1_values(l1, true_uv, centres, 0.5 * setting.roi_size * spacing)
        out[method] = {"rois": per_roi, "all": l1[np.isfinite(l1)], "labels": labels, "true": match.true_beam}
    return out


def evaluate(videos: list[Video], setting: Setting, seed: int) -> dict:
    results = [run_video(v, setting, seed) for v in videos]
    summary = {}
    for method in BASELINES:
        per_video = [r[method]["rois"] for r in results]
        if setting.averaging == "all-dots":
            values = np.concatenate([r[method]["all"] for r in results])
            summary[method] = (
                (float(values.mean()), float(values.std())) if values.size else (math.nan, math.nan)
            )
        else:
            summary[method] = average_l1(per_video, how=setting.averaging)
        columns = {}
        for column in sorted({v.column for v in videos}, key=float):
            chosen = [r[method]["rois"] for r, v in zip(results, videos) if v.column == column]
            columns[column] = average_l1(
                chosen, how="rois" if setting.averaging == "all-dots" else setting.averaging
            )[0]
        summary[method + "-columns"] = columns
    ordered = sum(1 for c in summary["ms-columns"]
                  if summary["ms-columns"][c] > summary["ga-columns"][c] > summary["rhc-columns"][c])
    summary["ordered_columns"] = ordered
    summary["n_columns"] = len(summary["ms-columns"])
    summary["results"] = results
    return summary


#: The factor groups: (group, what it changes, [(label, Setting)]). The first setting is the reference.
def factor_groups() -> list[tuple[str, str, list[tuple[str, Setting]]]]:
    base = Setting()
    return [
        (
            "reference",
            "the published code's MS/GA/RHC on our detector's dots, 5 × 5-spacing ROIs pooled",
            [("code, detected", base)],
        ),
        (
            "input",
            "the dots fed in",
            [
                ("true dots", replace(base, input="true")),
                ("true + 0.3 px noise, 5 % dropped, 3 % spurious", replace(base, input="true-noisy")),
            ],
        ),
        (
            "input",
            "harder dots",
            [
                (
                    "true + 0.6 px noise, 15 % dropped, 10 % spurious",
                    replace(
                        base, input="true-noisy", noise_px=0.6, drop_fraction=0.15, spurious_fraction=0.10
                    ),
                ),
            ],
        ),
        (
            "calibration",
            "the labellers' rig misses the true one (real calibrations do): LPU turned by",
            [
                ("0.1° about camera x", replace(base, lpu_turn_deg=(0.1, 0.0, 0.0))),
                ("0.25° about camera x", replace(base, lpu_turn_deg=(0.25, 0.0, 0.0))),
                ("0.5° about camera x", replace(base, lpu_turn_deg=(0.5, 0.0, 0.0))),
                ("0.5° about camera z (roll)", replace(base, lpu_turn_deg=(0.0, 0.0, 0.5))),
            ],
        ),
        (
            "sweep",
            "MS sweep range (paper text 50–80 mm vs code 40–80 mm along the beam)",
            [
                ("50–80 mm along the beam", replace(base, sweep_range_mm=(50.0, 80.0))),
                ("50–80 mm camera depth", replace(base, depth_range_mm=(50.0, 80.0))),
                ("40–80 mm camera depth", replace(base, depth_range_mm=(40.0, 80.0))),
                ("45–90 mm camera depth", replace(base, depth_range_mm=(45.0, 90.0))),
            ],
        ),
        (
            "mask",
            "MS mask radius and step",
            [
                ("radius 1 px", replace(base, radius_px=1.0)),
                ("radius 3 px", replace(base, radius_px=3.0)),
                ("step 0.25 mm", replace(base, step_mm=0.25)),
                ("step 1 mm", replace(base, step_mm=1.0)),
            ],
        ),
        (
            "greedy",
            "MS loop order and which mask dot a beam takes",
            [
                ("x descending", replace(base, order="x-descending")),
                ("closest to the line", replace(base, pick="closest")),
                ("x descending + closest", replace(base, order="x-descending", pick="closest")),
            ],
        ),
        (
            "visibility",
            "beams whose dot is out of view (clipped grid): swept or not",
            [
                ("sweep only beams with a visible dot", replace(base, only_visible_beams=True)),
                (
                    "… and 50–80 mm camera depth",
                    replace(base, only_visible_beams=True, depth_range_mm=(50.0, 80.0)),
                ),
            ],
        ),
        (
            "anchor",
            "GA's absolute index: from MS (code) or from the true label of its seed",
            [
                ("GA seeded with the true label", replace(base, ga_anchor="truth")),
            ],
        ),
        (
            "roi",
            "ROI size (grid spacings per side)",
            [
                ("3 × 3 spacings", replace(base, roi_size=3.0)),
                ("7 × 7 spacings", replace(base, roi_size=7.0)),
            ],
        ),
        (
            "averaging",
            "how the per-label L1 is averaged",
            [
                ("per video (mean of its ROIs), then over videos", replace(base, averaging="videos")),
                ("every labelled dot in every ROI", replace(base, averaging="labels")),
                ("every labelled dot, no ROIs", replace(base, averaging="all-dots")),
            ],
        ),
        (
            "paper",
            "the paper's text (`--as paper`): 50–80 mm camera-depth sweep",
            [
                ("--as paper, detected", replace(base, depth_range_mm=(50.0, 80.0))),
                ("--as paper, true dots", replace(base, depth_range_mm=(50.0, 80.0), input="true")),
                ("--as paper, true + noise", replace(base, depth_range_mm=(50.0, 80.0), input="true-noisy")),
                (
                    "--as paper, detected, LPU off by 0.1°",
                    replace(base, depth_range_mm=(50.0, 80.0), lpu_turn_deg=(0.1, 0.0, 0.0)),
                ),
                (
                    "--as paper, detected, LPU off by 0.25°",
                    replace(base, depth_range_mm=(50.0, 80.0), lpu_turn_deg=(0.25, 0.0, 0.0)),
                ),
            ],
        ),
    ]


def shift_split(summary: dict, videos: list[Video], grid_ny: int) -> dict[str, tuple[float, float]]:
    """Per method: mean over videos of the L1 of its median (global) index shift, and of what is left after
    it."""
    split = {}
    for method in BASELINES:
        shifts, local = [], []
        for result in summary["results"]:
            labels, true = result[method]["labels"], result[method]["true"]
            ok = (labels >= 0) & (true >= 0)
            if not ok.any():
                continue
            d = np.stack(np.divmod(labels[ok], grid_ny), 1) - np.stack(np.divmod(true[ok], grid_ny), 1)
            median = np.round(np.median(d, axis=0))
            shifts.append(float(np.abs(median).sum()))
            local.append(float(np.abs(d - median).sum(axis=1).mean()))
        split[method] = (float(np.mean(shifts)), float(np.mean(local)))
    return split


def column_line(summary: dict, method: str) -> str:
    return " | ".join(f"{summary[method + '-columns'][c]:.2f}" for c in summary[method + "-columns"])


def density_lines(videos: list[Video]) -> list[str]:
    """Per viewing angle: visible true dots, detected dots matched to one, the grid columns out of view, and
    the camera depth of the surface (the rendered silicone's dot density and visibility)."""
    lines = [
        "| angle | visible true dots (of 961) | detected, matched | x-columns out of view | surface depth mm "
        "|",
        "|---|---|---|---|---|",
    ]
    for column in sorted({v.column for v in videos}, key=float):
        chosen = [v for v in videos if v.column == column]
        visible = [int(np.all(np.isfinite(v.truth), axis=-1).sum()) for v in chosen]
        matched = [int((match_dots(v.detected, v.truth).true_beam >= 0).sum()) for v in chosen]
        hidden = [int(np.sum(~np.any(np.all(np.isfinite(v.truth), axis=-1), axis=1))) for v in chosen]
        depth = np.concatenate([v.depth_mm[np.all(np.isfinite(v.truth), axis=-1)] for v in chosen])
        lines.append(
            f"| {float(column):+g}° | {min(visible)}–{max(visible)} | {min(matched)}–{max(matched)} | "
            f"{min(hidden)}–{max(hidden)} | {np.nanmin(depth):.0f}–{np.nanmax(depth):.0f} |"
        )
    return lines


def distance_lines(summary: dict, videos: list[Video], label: str) -> list[str]:
    out = []
    for distance in sorted({v.distance_mm for v in videos}):
        cells = []
        for method in BASELINES:
            chosen = [
                r[method]["rois"] for r, v in zip(summary["results"], videos) if v.distance_mm == distance
            ]
            cells.append(fmt(average_l1(chosen, how="rois")))
        out.append(f"| {label} | {distance:g} mm | {' | '.join(cells)} |")
    return out


def fmt(cell: tuple[float, float]) -> str:
    mean, std = cell
    return "–" if not math.isfinite(mean) else f"{mean:.2f} ± {std:.2f}"


def within(method: str, cell: tuple[float, float]) -> bool:
    mean, std = PAPER_TABLE1["average"][method]
    return abs(cell[0] - mean) <= std


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("data", type=Path, help="folder of the rendered benchmark's .h5 files")
    parser.add_argument("--benchmark", default="silicone-real")
    parser.add_argument("--cache", type=Path, default=None,
                        help="pickle of the loaded frames and detected dots (default DATA/.table1-cache.pkl)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="+", metavar="GROUP", help="factor groups to run (default all)")
    parser.add_argument("--out", type=Path, help="write the Markdown table here too")
    parser.add_argument(
        "--density",
        action="store_true",
        help="print the dots' density and visibility per angle, and the "
        "reference and paper settings per distance, then stop",
    )
    parser.add_argument(
        "--details",
        action="store_true",
        help="also print per setting the per-angle figures and the global/local split",
    )
    args = parser.parse_args()
    cache = args.cache or args.data / ".table1-cache.pkl"
    videos = load_videos(args.data, args.benchmark, cache)
    if args.density:
        print("\n".join(density_lines(videos)))
        print("\n| setting | distance | MS | GA | RHC |\n|---|---|---|---|---|")
        for label, setting in (
            ("--as code", Setting()),
            ("--as paper", Setting(depth_range_mm=(50.0, 80.0))),
        ):
            print("\n".join(distance_lines(evaluate(videos, setting, args.seed), videos, label)))
        return 0
    paper = PAPER_TABLE1["average"]
    lines = [
        "| factor | setting | MS | GA | RHC | MS > GA > RHC in columns |",
        "|---|---|---|---|---|---|",
        f"| paper | real silicone, manual labels | {fmt(paper['ms'])} | {fmt(paper['ga'])} | "
        f"{fmt(paper['rhc'])} | |",
    ]
    print(lines[0] + "\n" + lines[1] + "\n" + lines[2], flush=True)
    for group, _what, settings in factor_groups():
        if args.only and group not in args.only and group != "reference":
            continue
        for label, setting in settings:
            summary = evaluate(videos, setting, args.seed)
            cells = []
            for method in BASELINES:
                text = fmt(summary[method])
                cells.append(f"**{text}**" if within(method, summary[method]) else text)
            line = (f"| {group} | {label} | {' | '.join(cells)} | {summary['ordered_columns']} of "
                    f"{summary['n_columns']} |")
            lines.append(line)
            print(line, flush=True)
            if args.details:
                split = shift_split(summary, videos, videos[0].truth.shape[1])
                for method in BASELINES:
                    print(
                        f"    {method}: per angle {column_line(summary, method)}; global shift "
                        f"{split[method][0]:.2f}, local {split[method][1]:.2f}",
                        file=sys.stderr,
                        flush=True,
                    )
    if args.out:
        args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
