"""Runners that apply toolkit modules to a benchmark's sequence files and score them.

Labelling: :func:`evaluate_labelling` labels the most-closed frame of every sequence (smallest
``gt/glottal_area_px``) with each method and scores it with the seed paper's L1 grid error
(:mod:`vocalgrid.toolkit.evaluation.labelling`). The dots come from one or both *inputs*:

- ``"gt-noisy"``: the ground-truth dot positions with Gaussian noise, dropped and spurious dots (a detector
  stand-in with known statistics, :func:`~vocalgrid.toolkit.evaluation.labelling.simulate_detections`);
- ``"detected"``: :func:`vocalgrid.toolkit.detection.detect_dots` run on the rendered frame, at the dot
  spacing estimated with the rig's footprint (as ``vocalgrid label`` does).

Every method sees the same dots and the same regions of interest per sequence. Results are grouped into the
columns of the paper's Table 1 by the swept viewing angle. The baselines follow the paper's text or its
published code where the two differ (``baselines_as``, :data:`vocalgrid.toolkit.labelling.ms.BASELINE_MODES`;
the paper's by default, which reproduces its Table 1: ``docs/table1.md``). On the benchmarks of the paper's
setup (:data:`PAPER_BENCHMARKS`) :func:`write_labelling_results` also writes the table in the paper's layout
with the paper's figures beside ours, and a plot of both per viewing angle.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.datasets.files import atomic_write, write_json
from vocalgrid.datasets.sequence import SequenceFile
from vocalgrid.toolkit.evaluation.labelling import score_labelling_frame, simulate_detections
from vocalgrid.toolkit.labelling import METHODS, corrected_rig, label_frame
from vocalgrid.toolkit.labelling.ms import BASELINE_MODES

__all__ = [
    "BASELINES_AS",
    "DEFAULT_BASELINES_AS",
    "PAPER_BENCHMARKS",
    "PAPER_TABLE1",
    "LABELLING_INPUTS",
    "HLE_LABELLING_INPUTS",
    "LabellingRun",
    "LabellingEvaluation",
    "benchmark_files",
    "evaluate_labelling",
    "evaluate_hle_labelling",
    "plot_labelling",
    "plot_table1",
    "detection_available",
]

logger = logging.getLogger(__name__)

#: Where the dots to label come from.
LABELLING_INPUTS: tuple[str, ...] = ("gt-noisy", "detected")

#: Dot sources when scoring against HLE manual labels: the manual dots themselves (labelling alone) or
#: the detector's dots on the video frame (detection + labelling).
HLE_LABELLING_INPUTS: tuple[str, ...] = ("manual", "detected")

#: The methods' names in tables (the paper's row labels).
METHOD_TITLES = {"ms": "MS", "ga": "GA", "rhc": "RHC", "ours": "ours"}

#: The seed paper's Table 1 (Henningson et al., MICCAI 2022; real silicone M5 videos, 31 × 31 grid, manual
#: labels in 20 ROIs per video): L1 grid error, mean ± std. ``"average"`` is the paper's own average column as
#: the project's issue 29 quotes it; the per-angle cells (``"columns"``, viewing angle in degrees → method →
#: (mean, std)) are not in our digest of the paper (``vocal3d.md``) and stay empty until someone types them
#: in.
PAPER_TABLE1: dict = {
    "average": {"ms": (3.26, 1.60), "ga": (2.57, 1.51), "rhc": (1.51, 1.10)},
    "columns": {},
}

#: Benchmarks of the paper's Table 1 setup (21 silicone videos, 31 × 31 grid, −15°…+15°, 50–80 mm): their
#: results are also written in the paper's layout beside the paper's figures.
PAPER_BENCHMARKS: tuple[str, ...] = ("silicone-real", "table1-silicone")

#: Where the paper's text and its published code differ, which the baselines follow (``docs/table1.md``).
BASELINES_AS: tuple[str, ...] = tuple(BASELINE_MODES)
#: The default: the paper's text, which reproduces its Table 1 for MS and GA.
DEFAULT_BASELINES_AS = "paper"


@dataclass(frozen=True)
class LabellingRun:
    """One (sequence, input, method) result. ``column`` is the Table-1 column (viewing angle, degrees)."""

    sequence: str
    column: str
    input: str
    method: str
    frame: int
    l1_mean: float
    l1_roi: tuple[float, ...]
    coverage: float
    coverage_of_detected: float
    exact_rate: float
    n_visible: int
    n_dots: int
    n_detected: int
    n_labelled: int
    n_false_labels: int
    time_ms: float


@dataclass(frozen=True)
class LabellingEvaluation:
    """All runs of one benchmark, with Table-1 style summaries."""

    benchmark: str
    runs: tuple[LabellingRun, ...]
    settings: dict = field(default_factory=dict)

    def columns(self) -> list[str]:
        """The table's angle columns, numerically sorted where they are numbers."""
        names = {run.column for run in self.runs}

        def key(name: str) -> tuple[int, float, str]:
            try:
                return (0, float(name), name)
            except ValueError:
                return (1, 0.0, name)

        return sorted(names, key=key)

    def methods(self) -> list[str]:
        present = {run.method for run in self.runs}
        return [m for m in METHODS if m in present]

    def inputs(self) -> list[str]:
        present = {run.input for run in self.runs}
        known = ("gt-noisy", "manual", "detected", *LABELLING_INPUTS, *HLE_LABELLING_INPUTS)
        return [i for i in dict.fromkeys(known) if i in present] + sorted(present - set(known))

    def cell(
        self, input_name: str, method: str, column: str | None, metric: str = "l1_roi"
    ) -> tuple[float, float, int]:
        """``(mean, std, n)`` of a metric over the runs of one table cell (``column=None`` = all columns).

        ``l1_roi`` pools the regions of interest of all videos in the cell (the paper's mean ± std); other
        metrics (``l1_mean``, ``coverage``, ``coverage_of_detected``, ``exact_rate``, ``time_ms``) pool the
        per-video values. NaN values (empty ROIs, no labels) are left out of the mean and counted out of n.
        """
        runs = [
            r
            for r in self.runs
            if r.input == input_name and r.method == method and (column is None or r.column == column)
        ]
        if metric == "l1_roi":
            values = np.array([v for r in runs for v in r.l1_roi], dtype=float)
        else:
            values = np.array([getattr(r, metric) for r in runs], dtype=float)
        values = values[np.isfinite(values)]
        if not values.size:
            return math.nan, math.nan, 0
        return float(values.mean()), float(values.std()), int(values.size)

    def table_rows(self, input_name: str, metric: str = "l1_roi") -> tuple[list[str], list[list[str]]]:
        """Header and rows of one Table-1 style table (strings, ``mean ± std``)."""
        columns = self.columns()
        header = ["method"] + [_column_title(c) for c in columns] + ["average"]
        rows = []
        percent = metric.startswith("coverage") or metric == "exact_rate"
        for method in self.methods():
            row = [METHOD_TITLES.get(method, method)]
            for column in [*columns, None]:
                mean, std, n = self.cell(input_name, method, column, metric)
                if n == 0:
                    row.append("–")
                elif percent:
                    row.append(f"{100 * mean:.1f} %")
                elif metric == "time_ms":
                    row.append(f"{mean:.1f}")
                else:
                    row.append(f"{mean:.2f} ± {std:.2f}")
            rows.append(row)
        return header, rows

    def markdown(self, input_name: str) -> str:
        """The L1 table (paper layout) followed by coverage, exact-label rate and time tables, as Markdown."""
        parts = [f"## {self.benchmark}: labelling, input `{input_name}`", ""]
        for metric, title in (
            ("l1_roi", "L1 grid error (mean ± std over 20 ROIs per video)"),
            ("l1_mean", "L1 grid error over all labelled dots (mean ± std over videos)"),
            ("coverage", "coverage: visible GT dots that received a label"),
            ("coverage_of_detected", "coverage of the detected dots (visible GT dots with a detection)"),
            ("exact_rate", "exact labels (L1 = 0) among labelled dots"),
            ("time_ms", "labelling time per frame (ms)"),
        ):
            header, rows = self.table_rows(input_name, metric)
            parts += [f"### {title}", "", _markdown_table(header, rows), ""]
        return "\n".join(parts)

    def ordered_columns(
        self, input_name: str, methods: Sequence[str] = ("ms", "ga", "rhc")
    ) -> tuple[int, int]:
        """In how many angle columns the methods' ROI L1 keeps the paper's order (first largest), of how
        many."""
        chosen = [m for m in methods if m in self.methods()]
        columns = self.columns()
        ordered = 0
        for column in columns:
            means = [self.cell(input_name, m, column)[0] for m in chosen]
            if all(math.isfinite(v) for v in means) and all(a > b for a, b in zip(means, means[1:])):
                ordered += 1
        return ordered, len(columns)

    def _conditions(self) -> str:
        text = f"baselines as {self.settings.get('baselines_as', DEFAULT_BASELINES_AS)}"
        error = self.settings.get("lpu_error_deg", 0.0)
        return text + (f", LPU off by {error:g}°" if error else "")

    def table1_markdown(self, input_name: str) -> str:
        """The ROI L1 table in the paper's Table 1 layout (methods × viewing angles + average), the paper's
        figures (:data:`PAPER_TABLE1`) in the row above ours, then the per-column ordering and whether each
        baseline's mean lies within the paper's mean ± 1 std."""
        columns = self.columns()
        header = ["method", "source"] + [_column_title(c) for c in columns] + ["average"]
        source = f"vocalgrid: {self.benchmark}, {input_name}, {self._conditions()}"
        rows = []
        verdicts = []
        for method in self.methods():
            title = METHOD_TITLES.get(method, method)
            if method in PAPER_TABLE1["average"]:
                paper_cells = []
                for column in columns:
                    cell = PAPER_TABLE1["columns"].get(column, {}).get(method)
                    paper_cells.append("–" if cell is None else f"{cell[0]:.2f} ± {cell[1]:.2f}")
                mean, std = PAPER_TABLE1["average"][method]
                rows.append([title, "paper (real silicone)", *paper_cells, f"{mean:.2f} ± {std:.2f}"])
                ours, _, n = self.cell(input_name, method, None)
                inside = n > 0 and abs(ours - mean) <= std
                verdicts.append(
                    f"{title} {ours:.2f} {'within' if inside else 'outside'} "
                    f"{mean - std:.2f}–{mean + std:.2f}"
                )
            ours_cells = []
            for column in [*columns, None]:
                mean, std, n = self.cell(input_name, method, column)
                ours_cells.append("–" if n == 0 else f"{mean:.2f} ± {std:.2f}")
            rows.append([title, source, *ours_cells])
        ordered, total = self.ordered_columns(input_name)
        order = " > ".join(METHOD_TITLES[m] for m in ("ms", "ga", "rhc") if m in self.methods())
        rois = self.settings.get("n_rois", 20)
        note = (
            "Paper: Henningson et al., MICCAI 2022, Table 1 (average column; its per-angle cells are not in "
            "our digest of the paper, `vocal3d.md`, and show –)."
        )
        if sum(m in self.methods() for m in ("ms", "ga", "rhc")) >= 2:
            note += f" {order} in {ordered} of {total} angle columns."
        if verdicts:
            note += f" Within the paper's mean ± 1 std: {'; '.join(verdicts)}."
        lines = [
            f"## {self.benchmark}: Table 1 (L1 grid error, mean ± std over {rois} ROIs per video), input "
            f"`{input_name}`",
            "",
            _markdown_table(header, rows),
            "",
            note,
        ]
        return "\n".join(lines)

    def csv(self, input_name: str) -> str:
        """Long-format CSV of every table cell: input, metric, method, column, mean, std, n."""
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(["benchmark", "input", "metric", "method", "column", "mean", "std", "n"])
        for metric in ("l1_roi", "l1_mean", "coverage", "coverage_of_detected", "exact_rate", "time_ms"):
            for method in self.methods():
                for column in [*self.columns(), None]:
                    mean, std, n = self.cell(input_name, method, column, metric)
                    writer.writerow(
                        [
                            self.benchmark,
                            input_name,
                            metric,
                            method,
                            "average" if column is None else column,
                            f"{mean:.6g}",
                            f"{std:.6g}",
                            n,
                        ]
                    )
        return buffer.getvalue()

    def runs_as_dicts(self) -> list[dict]:
        return [asdict(run) for run in self.runs]


def _column_title(column: str) -> str:
    try:
        return f"{float(column):+g}°"
    except ValueError:
        return column


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def benchmark_files(data_dir: os.PathLike[str] | str, benchmark: str) -> list[Path]:
    """The benchmark's sequence files in ``data_dir`` (``<benchmark>-*.h5``), sorted by name."""
    folder = Path(data_dir)
    if not folder.is_dir():
        raise ValueError(f"--data {folder}: no such folder")
    files = sorted(folder.glob(f"{benchmark}-*.h5"))
    if not files:
        raise ValueError(
            f"--data {folder}: holds no sequence files named {benchmark}-*.h5 (simulate them first)"
        )
    return files


def _column_of(seq: SequenceFile) -> str:
    swept = (seq.provenance or {}).get("swept") or {}
    if "camera.viewing_angle_deg" in swept:
        return f"{float(swept['camera.viewing_angle_deg']):g}"
    camera = (seq.spec or {}).get("camera") or {}
    if "viewing_angle_rad" in camera:
        return f"{round(math.degrees(float(camera['viewing_angle_rad'])), 6):g}"
    return "all"


def _detected_dots(frame: np.ndarray, rig) -> np.ndarray:
    """The detector's dots, at the dot spacing estimated with the rig's footprint (as ``vocalgrid label``)."""
    from vocalgrid.toolkit.detection import (
        detect_dots,
        estimate_dot_spacing_px,
    )  # the dot detector (optional input)

    spacing = estimate_dot_spacing_px(frame, rig=rig)
    if not math.isfinite(spacing):
        return np.zeros((0, 2))
    return np.asarray(detect_dots(frame, spacing_px=spacing).uv_px, dtype=float).reshape(-1, 2)


def detection_available() -> bool:
    """Whether :mod:`vocalgrid.toolkit.detection` provides ``detect_dots``."""
    try:
        from vocalgrid.toolkit.detection import detect_dots  # noqa: F401
    except ImportError:
        return False
    return True


def _label_and_score(
    name: str,
    column: str,
    frame_index: int,
    truth: np.ndarray,
    rig,
    dots_by_input: dict[str, np.ndarray],
    methods: list[str],
    streams: list[np.random.SeedSequence],
    n_rois: int,
    baselines_as: str = DEFAULT_BASELINES_AS,
) -> list[LabellingRun]:
    """Label one frame's dots with every method and score them against ``truth`` (X, Y, 2)."""
    runs = []
    baseline_options = BASELINE_MODES[baselines_as]
    for input_name, dots in dots_by_input.items():
        for method in methods:
            method_rng = np.random.default_rng(streams[1])
            start = time.perf_counter()
            result = label_frame(
                dots, rig, method=method, rng=method_rng, **({} if method == "ours" else baseline_options)
            )
            elapsed_ms = 1000.0 * (time.perf_counter() - start)
            score = score_labelling_frame(
                dots, result.beam_index, truth, n_rois=n_rois, rng=np.random.default_rng(streams[2])
            )
            runs.append(LabellingRun(
                sequence=name, column=column, input=input_name, method=method, frame=frame_index,
                l1_mean=score.l1_mean, l1_roi=tuple(float(v) for v in score.l1_roi), coverage=score.coverage,
                coverage_of_detected=score.n_labelled / score.n_detected if score.n_detected else math.nan,
                exact_rate=score.exact_rate, n_visible=score.n_visible, n_dots=len(dots),
                n_detected=score.n_detected, n_labelled=score.n_labelled, n_false_labels=score.n_false_labels,
                time_ms=elapsed_ms,
            ))
            logger.info(
                "%s %s %s: L1 %.3f, coverage %.3f", name, input_name, method, score.l1_mean, score.coverage
            )
    return runs


def evaluate_labelling(
    paths: Sequence[os.PathLike[str] | str],
    *,
    benchmark: str = "",
    methods: Iterable[str] = METHODS,
    inputs: Iterable[str] = LABELLING_INPUTS,
    seed: int = 0,
    noise_px: float = 0.3,
    drop_fraction: float = 0.05,
    spurious_fraction: float = 0.03,
    n_rois: int = 20,
    baselines_as: str = DEFAULT_BASELINES_AS,
    lpu_error_deg: float = 0.0,
    progress: Callable[[int, int, str], None] | None = None,
) -> LabellingEvaluation:
    """Label the most-closed frame of each sequence with every method and score it.

    Every method labels the same dots (:func:`~vocalgrid.toolkit.labelling.label_frame`, as the seed paper's
    labellers see them), so the table compares labellers, not detectors. ``vocalgrid label`` does more on a
    frame whose rig needed a correction: it detects the dots again at other spacings and weighs those second
    opinions (:mod:`vocalgrid.toolkit.tracking.start_frame`); what it gives on moved rigs is scored by
    ``scripts/index_reliability.py`` and ``vocalgrid bench label-moved-renders``.

    Parameters
    ----------
    paths : sequence of paths
        Sequence ``.h5`` files with ground truth.
    methods : iterable of str
        Labellers (:data:`vocalgrid.toolkit.labelling.METHODS`).
    inputs : iterable of str
        Dot sources (:data:`LABELLING_INPUTS`).
    seed : int
        Base seed; sequence ``i`` derives its noise, ROI and method generators from ``(seed, i)``.
    noise_px, drop_fraction, spurious_fraction : float
        The ``gt-noisy`` input's perturbation.
    n_rois : int
        Regions of interest per video.
    baselines_as : {"paper", "code"}
        Where the paper's text and its published code differ, which the baselines (ms, ga, rhc) follow
        (:data:`BASELINES_AS`); ``ours`` is the same either way.
    lpu_error_deg : float
        A calibration error, as a real rig's: every method labels with the sequence's rig whose LPU is turned
        by this angle (degrees) about the camera's x axis; the truth stays the rendered one. 0 = the exact
        rig. (About 0.1° brings RHC to the paper's real-silicone figures: ``docs/table1.md``.)
    progress : callable, optional
        Called as ``progress(done, total, sequence_name)`` after each sequence.
    """
    methods = list(methods)
    inputs = list(inputs)
    _check_options(methods, inputs, LABELLING_INPUTS, baselines_as)
    if not (math.isfinite(lpu_error_deg) and abs(lpu_error_deg) <= 5.0):
        raise ValueError(f"lpu_error_deg must lie within ±5°, got {lpu_error_deg!r}")
    if "detected" in inputs and not detection_available():
        raise ValueError(
            "input 'detected' needs vocalgrid.toolkit.detection.detect_dots, which is not available"
        )
    turn_rad = (math.radians(lpu_error_deg), 0.0, 0.0)
    runs: list[LabellingRun] = []
    for index, path in enumerate(paths):
        with SequenceFile(path) as seq:
            if not seq.has_truth:
                raise ValueError(f"{path}: holds no ground truth to score against")
            frame_index = int(np.argmin(seq.truth("glottal_area_px")))
            truth = seq.truth("beam_uv_px", frame_index)
            frame = seq.frame(frame_index) if "detected" in inputs else None
            rig = seq.rig
            column = _column_of(seq)
            name = Path(path).stem
        streams = np.random.SeedSequence([seed, index]).spawn(3)
        noise_rng = np.random.default_rng(streams[0])
        dots_by_input = {}
        for input_name in inputs:
            if input_name == "gt-noisy":
                dots_by_input[input_name] = simulate_detections(
                    truth,
                    rng=noise_rng,
                    noise_px=noise_px,
                    drop_fraction=drop_fraction,
                    spurious_fraction=spurious_fraction,
                )
            else:
                dots_by_input[input_name] = _detected_dots(frame, rig)
        labelling_rig = corrected_rig(rig, turn_rad)
        runs += _label_and_score(
            name,
            column,
            frame_index,
            truth,
            labelling_rig,
            dots_by_input,
            methods,
            streams,
            n_rois,
            baselines_as,
        )
        if progress is not None:
            progress(index + 1, len(paths), name)
    settings = dict(
        seed=seed,
        noise_px=noise_px,
        drop_fraction=drop_fraction,
        spurious_fraction=spurious_fraction,
        n_rois=n_rois,
        baselines_as=baselines_as,
        lpu_error_deg=lpu_error_deg,
    )
    return LabellingEvaluation(benchmark=benchmark, runs=tuple(runs), settings=settings)


def _check_options(methods: list[str], inputs: list[str], known_inputs: Sequence[str], baselines_as: str, *,
                   data: str = "") -> None:
    """Refuse an unknown method, an input not in ``known_inputs`` (``data`` follows the input's name in the
    message, e.g. ``" for HLE data"``) or an unknown ``baselines_as``."""
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"methods: unknown method {method!r} (choose from {', '.join(METHODS)})")
    for name in inputs:
        if name not in known_inputs:
            raise ValueError(f"inputs: unknown input {name!r}{data} (choose from {', '.join(known_inputs)})")
    if baselines_as not in BASELINES_AS:
        raise ValueError(f"baselines_as must be one of {', '.join(BASELINES_AS)}, got {baselines_as!r}")


def evaluate_hle_labelling(
    dataset_dir: os.PathLike[str] | str,
    *,
    subjects: Sequence[str] | None = None,
    camera: os.PathLike[str] | str | None = None,
    laser: os.PathLike[str] | str | None = None,
    methods: Iterable[str] = METHODS,
    inputs: Iterable[str] = ("manual",),
    seed: int = 0,
    n_rois: int = 20,
    point_order: str = "xy",
    baselines_as: str = DEFAULT_BASELINES_AS,
    progress: Callable[[int, int, str], None] | None = None,
) -> LabellingEvaluation:
    """Score the labellers against the manual labels of an HLE dataset (``2DPoints`` with ``Offset``).

    For every subject, the frame to label is the most-closed one among the frames with manual dots (smallest
    rasterised ``GlottalSegmentation``), as in :func:`evaluate_labelling`; the manual dots, in our beam
    indexing, are the truth. The table column of a run is its subject, so every table reads per subject.

    Parameters
    ----------
    dataset_dir : path
        The HLE folder (:func:`vocalgrid.datasets.hle_dataset.open_hle_dataset`).
    subjects : sequence of str, optional
        Subjects to score (default all, sorted by name).
    camera, laser : path, optional
        Calibration files other than the dataset's shared pair.
    methods : iterable of str
        Labellers (:data:`vocalgrid.toolkit.labelling.METHODS`).
    inputs : iterable of str
        Dot sources (:data:`HLE_LABELLING_INPUTS`): ``"manual"`` labels the manual dot positions (shuffled,
        unperturbed), ``"detected"`` the detector's dots on the frame.
    seed : int
        Base seed; subject ``i`` derives its ROI and method generators from ``(seed, i)``.
    n_rois : int
        Regions of interest per subject.
    point_order : {"xy", "yx"}
        Coordinate order of the files' ``2DPoints``.
    baselines_as : {"paper", "code"}
        Which the baselines follow where the paper's text and its code differ (:data:`BASELINES_AS`).
    progress : callable, optional
        ``progress(done, total, subject)`` after each subject.

    Raises
    ------
    FileFormatError
        For a malformed dataset or labels file.
    ValueError
        For unknown methods, inputs or subjects, or a subject without any manual dot.
    """
    from vocalgrid.datasets.hle_dataset import open_hle_dataset, read_hle_subject

    methods = list(methods)
    inputs = list(dict.fromkeys(inputs))
    _check_options(methods, inputs, HLE_LABELLING_INPUTS, baselines_as, data=" for HLE data")
    if "detected" in inputs and not detection_available():
        raise ValueError(
            "input 'detected' needs vocalgrid.toolkit.detection.detect_dots, which is not available"
        )
    dataset = open_hle_dataset(dataset_dir, camera=camera, laser=laser)
    chosen = dataset.select(subjects)
    runs: list[LabellingRun] = []
    for index, subject in enumerate(chosen):
        recording = read_hle_subject(dataset, subject.name, point_order=point_order)  # type: ignore[arg-type]
        labelled = recording.labels.beam_visible.reshape(recording.labels.n_frames, -1).any(axis=1)
        if not labelled.any():
            raise ValueError(f"{subject.labels_path}: no frame has a manual dot (2DPoints are all NaN)")
        area = np.where(labelled, recording.labels.glottal_area_px, np.inf)
        frame_index = int(np.argmin(area))
        truth = recording.labels.beam_uv_px[frame_index]
        streams = np.random.SeedSequence([seed, index]).spawn(3)
        dots_by_input = {}
        for input_name in inputs:
            if input_name == "manual":
                visible = truth[np.all(np.isfinite(truth), axis=-1)]
                dots_by_input[input_name] = visible[
                    np.random.default_rng(streams[0]).permutation(len(visible))
                ]
            else:
                dots_by_input[input_name] = _detected_dots(recording.frames[frame_index], recording.rig)
        runs += _label_and_score(
            subject.name,
            subject.name,
            frame_index,
            truth,
            recording.rig,
            dots_by_input,
            methods,
            streams,
            n_rois,
            baselines_as,
        )
        if progress is not None:
            progress(index + 1, len(chosen), subject.name)
    settings = {
        "seed": seed,
        "n_rois": n_rois,
        "point_order": point_order,
        "baselines_as": baselines_as,
        "dataset": str(dataset.root),
        "camera": str(dataset.camera_path),
        "laser": str(dataset.laser_path),
    }
    return LabellingEvaluation(benchmark=f"hle:{dataset.root.name}", runs=tuple(runs), settings=settings)


def plot_labelling(evaluation: LabellingEvaluation, input_name: str, path: os.PathLike[str] | str) -> Path:
    """Bar chart of the ROI L1 (mean ± std) per method and viewing angle, written atomically as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = evaluation.columns()
    methods = evaluation.methods()
    figure, axis = plt.subplots(figsize=(1.2 + 0.9 * (len(columns) + 1), 3.2), dpi=120)
    width = 0.8 / max(len(methods), 1)
    positions = np.arange(len(columns) + 1)
    for k, method in enumerate(methods):
        cells = [evaluation.cell(input_name, method, c) for c in [*columns, None]]
        means = [c[0] for c in cells]
        stds = [c[1] for c in cells]
        axis.bar(positions + (k - (len(methods) - 1) / 2) * width, means, width, yerr=stds, capsize=2,
                 label=METHOD_TITLES.get(method, method))
    axis.set_xticks(positions, [_column_title(c) for c in columns] + ["average"])
    axis.set_ylabel("L1 grid error")
    axis.set_title(f"{evaluation.benchmark}: labelling ({input_name})", fontsize=9)
    axis.legend(fontsize=7, ncol=len(methods))
    axis.set_ylim(bottom=0)
    return _save_png(figure, path)


def plot_table1(evaluation: LabellingEvaluation, input_name: str, path: os.PathLike[str] | str) -> Path:
    """ROI L1 per viewing angle of every method (mean ± std, solid) beside the paper's Table 1 (dashed: its
    per-angle figures where known, else its average with the ± 1 std band), written atomically as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = evaluation.columns()
    try:
        x = np.array([float(c) for c in columns])
    except ValueError:
        x = np.arange(len(columns), dtype=float)
    figure, axis = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    colours = {"ms": "tab:red", "ga": "tab:orange", "rhc": "tab:blue", "ours": "tab:green"}
    for k, method in enumerate(evaluation.methods()):
        colour = colours.get(method, f"C{k}")
        title = METHOD_TITLES.get(method, method)
        cells = np.array([evaluation.cell(input_name, method, c)[:2] for c in columns], dtype=float).reshape(
            -1, 2
        )
        offset = (k - 1.5) * 0.25
        axis.errorbar(
            x + offset,
            cells[:, 0],
            yerr=cells[:, 1],
            color=colour,
            marker="o",
            ms=3,
            capsize=2,
            lw=1.2,
            label=f"{title} (vocalgrid)",
        )
        if method in PAPER_TABLE1["average"]:
            known = [
                (xc, PAPER_TABLE1["columns"][c][method])
                for xc, c in zip(x, columns)
                if method in PAPER_TABLE1["columns"].get(c, {})
            ]
            if known:
                axis.errorbar(
                    [v[0] - offset for v in known],
                    [v[1][0] for v in known],
                    yerr=[v[1][1] for v in known],
                    color=colour,
                    ls="--",
                    marker="s",
                    ms=3,
                    capsize=2,
                    lw=1,
                    label=f"{title} (paper)",
                )
            else:
                mean, std = PAPER_TABLE1["average"][method]
                axis.axhline(mean, color=colour, ls="--", lw=1, label=f"{title} (paper, average)")
                axis.axhspan(mean - std, mean + std, color=colour, alpha=0.08, lw=0)
    axis.set_xticks(x, [_column_title(c) for c in columns])
    axis.set_xlabel("viewing angle")
    axis.set_ylabel("L1 grid error (ROI mean)")
    axis.set_title(
        f"{evaluation.benchmark} ({input_name}, {evaluation._conditions()}) vs the paper's Table 1",
        fontsize=9,
    )
    axis.legend(fontsize=6, ncol=2)
    axis.set_ylim(bottom=0)
    return _save_png(figure, path)


def write_labelling_results(
    evaluation: LabellingEvaluation, out_dir: os.PathLike[str] | str, *, record: dict[str, Any]
) -> list[Path]:
    """Write per input ``labelling-<input>.md`` / ``.csv`` / ``.png`` and ``labelling-runs.json`` (``record``:
    provenance); on the paper's benchmarks (:data:`PAPER_BENCHMARKS`) also ``table1-<input>.md`` / ``.png``,
    the paper's layout."""
    out = Path(out_dir)
    written: list[Path] = []
    for input_name in evaluation.inputs():
        stem = out / f"labelling-{input_name}"
        with atomic_write(stem.with_suffix(".md")) as handle:
            handle.write(evaluation.markdown(input_name) + "\n")
        with atomic_write(stem.with_suffix(".csv")) as handle:
            handle.write(evaluation.csv(input_name))
        written += [
            stem.with_suffix(".md"),
            stem.with_suffix(".csv"),
            plot_labelling(evaluation, input_name, stem.with_suffix(".png")),
        ]
        if evaluation.benchmark in PAPER_BENCHMARKS:
            table1 = out / f"table1-{input_name}"
            with atomic_write(table1.with_suffix(".md")) as handle:
                handle.write(evaluation.table1_markdown(input_name) + "\n")
            written += [
                table1.with_suffix(".md"),
                plot_table1(evaluation, input_name, table1.with_suffix(".png")),
            ]
    written.append(
        write_json(
            out / "labelling-runs.json", {"provenance": record, "runs": evaluation.runs_as_dicts()}, indent=1
        )
    )
    return written


def labelling_summary(evaluation: LabellingEvaluation, *, per_subject: bool = False) -> dict[str, Any]:
    """Mean (and spread) of each metric per input and method; with ``per_subject`` also every column's
    values."""
    summary: dict[str, Any] = {
        "benchmark": evaluation.benchmark,
        "summary": {
            input_name: {
                method: {metric: evaluation.cell(input_name, method, None, metric)[:2]
                         for metric in ("l1_roi", "l1_mean", "coverage", "coverage_of_detected", "time_ms")}
                for method in evaluation.methods()
            }
            for input_name in evaluation.inputs()
        },
    }
    if per_subject:
        summary["per_subject"] = {
            input_name: {
                method: {subject: {metric: evaluation.cell(input_name, method, subject, metric)[0]
                                   for metric in ("l1_roi", "l1_mean", "coverage", "exact_rate")}
                         for subject in evaluation.columns()}
                for method in evaluation.methods()
            }
            for input_name in evaluation.inputs()
        }
    return summary


def _save_png(figure: Any, path: os.PathLike[str] | str) -> Path:
    """Write ``figure`` as a PNG (atomically) and close it."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    target = Path(path)
    try:
        with atomic_write(target, "wb") as handle:
            figure.savefig(handle, format="png")
    finally:
        plt.close(figure)
    return target
