"""The label report: what ``vocalgrid label INPUT --out L.h5 --report DIR`` writes beside the labels, for a
person to check them before trusting the numbers.

:func:`write_label_report` writes ``DIR/report.md`` and two pictures:

- ``labels.png``: the labelled (start) frame, contrast-equalised and enlarged three times, each detected dot
  with the grid index the labeller gave it (a circle coloured by grid column, the index ``x,y`` written at
  every third column and row; a grey cross where a detection is unlabelled)
  (:func:`vocalgrid.toolkit.visualization.overlays.draw_labelled_dots`);
- ``reliability.png``: the reliability diagram of the calibrated index confidence shipped with the package
  (:func:`vocalgrid.workflows.index_reliability.shipped_reliability_diagram`: the share of renders through
  moved rigs whose index came out exact, per confidence bin), with this recording's confidence marked.

``report.md`` gives the numbers to check: dots detected and labelled, the rig correction (roll, tilt, image
shift, the epipolar residual before and after), the median depth, the raw and calibrated index confidence
and, where the index is uncertain, the lines ``vocalgrid label`` prints
(:func:`index_warnings`) and the table of the offsets weighed.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .index_reliability import ReliabilityDiagram
    from .label import LabelSummary

__all__ = [
    "LabelReport",
    "check_report_folder",
    "write_label_report",
    "index_warnings",
    "depth_warnings",
    "working_depth_warning",
    "WORKING_DEPTH_MM",
    "draw_labels_picture",
    "draw_reliability_diagram",
    "LABELS_SCALE",
    "KEY_HEIGHT_PX",
    "RELIABILITY_SIZE_PX",
]

#: Magnification of the labelled frame in ``labels.png``.
LABELS_SCALE = 3
#: Height (px) of the key written above the enlarged frame in ``labels.png``.
KEY_HEIGHT_PX = 62
#: Width, height (px) of ``reliability.png``.
RELIABILITY_SIZE_PX = (720, 780)
#: The index of the dots of every this many grid columns and rows is written in ``labels.png``.
_TEXT_EVERY = 3
#: Camera depths (mm) at which laryngoscopic tissue is filmed: a median depth of the labels outside them says
#: that the rig's camera is not the video's (its focal length or image scale), or that the index is wrong.
#: Real HLE frames lie at 50–66 mm, the simulator's scenes at 38–90 mm (the moved-rig issue asks 25–110 mm).
WORKING_DEPTH_MM = (25.0, 110.0)


@dataclass(frozen=True)
class LabelReport:
    """The files of a label report (:func:`write_label_report`)."""

    folder: Path
    markdown: Path
    labels_png: Path
    reliability_png: Path


def check_report_folder(folder: os.PathLike[str] | str) -> Path:
    """``folder`` as a path, or ``ValueError`` when it names a file (a report is a folder).

    Parameters
    ----------
    folder : path
        The report's folder; it need not exist yet.

    Returns
    -------
    Path
        ``folder``.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"the report folder {folder} is a file")
    return folder


def depth_warnings(summary: LabelSummary) -> list[str]:
    """What to say when the labels triangulate to depths no laryngoscope films at (outside
    :data:`WORKING_DEPTH_MM`): a rig whose camera is not the video's (the HLE frames shrunk by 10 % lie at
    145–570 mm) or a grid index off by several beams. ``vocalgrid label`` prints it and the label
    report writes it; empty when the depth is inside the range, unknown or fixed by ``--anchor``.

    Parameters
    ----------
    summary : LabelSummary
        What :func:`vocalgrid.workflows.label.label_file` returned.

    Returns
    -------
    list of str
        One line starting "warning: the labels lie at", or none.
    """
    from .index_reliability import SURE

    if summary.anchor:
        return []
    listed = summary.offset_candidates and summary.index_confidence < SURE  # as "index uncertain" lists them
    hint = " (the offsets weighed say where other grid indices put them)" if listed else ""
    line = working_depth_warning(summary.median_depth_mm, hint)
    return [line] if line else []


def working_depth_warning(depth_mm: float, hint: str = "") -> str:
    """The line "warning: the labels lie at a median depth of …" for a median depth outside
    :data:`WORKING_DEPTH_MM` (``hint`` ends it); "" inside it or when unknown (NaN). :func:`depth_warnings`
    and ``vocalgrid rig fit`` say it."""
    near, far = WORKING_DEPTH_MM
    if not math.isfinite(depth_mm) or near <= depth_mm <= far:
        return ""
    side = "beyond" if depth_mm > far else "nearer than"
    return (
        f"warning: the labels lie at a median depth of {depth_mm:.1f} mm, {side} the {near:g}–{far:g} mm at "
        "which laryngoscopes film: is the rig the video's? A camera of another focal length or a resized "
        f"video gives such depths{hint}"
    )


def index_warnings(summary: LabelSummary, min_confidence: float = 0.5) -> list[str]:
    """What to say when the grid index is not sure: below :data:`~vocalgrid.workflows.index_reliability.SURE`
    calibrated confidence "index uncertain", with the offsets weighed and what each means in 3-D.

    ``vocalgrid label`` prints these lines and the label report (:func:`write_label_report`) writes them.

    Parameters
    ----------
    summary : LabelSummary
        What :func:`vocalgrid.workflows.label.label_file` returned.
    min_confidence : float
        The least confidence asked for (``--min-confidence``; 0.5 when none was): a shape confidence at
        least this says the 3-D points are sure although the index is not.

    Returns
    -------
    list of str
        The lines, the first starting "warning: index uncertain"; empty when the index is sure or anchored.
    """
    from .index_reliability import SURE

    if summary.anchor or not summary.index_confidence < SURE:
        return []
    lines = [
        f"warning: index uncertain: the grid index is right with confidence {summary.index_confidence:.2f} "
        f"(calibrated on renders through moved rigs; below {SURE:g}), so the beam indices may be off by a "
        "column or row or more"
    ]
    if summary.equivalent_offsets and summary.shape_confidence >= min_confidence:
        others = ", ".join(f"({x}, {y})" for x, y in summary.equivalent_offsets)
        lines.append(
            f"  the grid index is uncertain but the shape is not: offsets {others} fit about as well as the "
            "chosen one and give the same 3-D points (the LPU turned by a beam angle more or less; shape "
            f"confidence {summary.shape_confidence:.2f})"
        )
    elif summary.offset_confidence < 0.5:
        lines.append(
            "  the labels are consistent among themselves, but their absolute grid index (and so depth) may "
            "be off by a beam or more"
        )
    if summary.offset_candidates:
        steps = _step_texts([(int(c[0]), int(c[1])) for c in summary.offset_candidates])
        weighed = "; ".join(
            f"{step} {share:.0%}, median depth {depth:.1f} mm"
            + (f", glottis {length:.1f} mm" if length == length else "")
            for step, (share, depth, length) in zip(
                steps, ((c[2], c[3], c[4]) for c in summary.offset_candidates)
            )
            if share >= 0.01
        )
        lines.append(f"  offsets weighed, as steps from the labels written (columns, rows): {weighed}; "
                     "--anchor U,V:X,Y fixes the index where you know a dot's beam")
    return lines


def draw_labels_picture(
    frame: np.ndarray,
    uv_px: np.ndarray,
    beam_index: np.ndarray,
    grid_shape: tuple[int, int],
    *,
    title: str = "",
    note: str = "",
    warn: bool = False,
) -> np.ndarray:
    """The labelled frame with its labels, enlarged :data:`LABELS_SCALE` times under a two-line key.

    Parameters
    ----------
    frame : (H, W) uint8 array
        The labelled frame.
    uv_px : (M, 2) float array
        Its detections (px).
    beam_index : (M,) int array
        The flat beam index ``n = x·Y + y`` of each detection (−1 = unlabelled).
    grid_shape : (int, int)
        ``(X, Y)`` beams of the grid.
    title : str
        The key's first line (e.g. the frame and the dots labelled).
    note : str
        Its second line (e.g. the index confidence).
    warn : bool
        Write the second line in orange (the index is uncertain).

    Returns
    -------
    (KEY_HEIGHT_PX + H·3, W·3, 3) uint8 array
        RGB picture.
    """
    import cv2

    from vocalgrid.toolkit.visualization.overlays import draw_labelled_dots

    beam_index = np.asarray(beam_index).astype(int)
    ny = int(grid_shape[1])
    beam_xy = np.where(beam_index[:, None] >= 0, np.stack(np.divmod(beam_index, ny), axis=1), -1)
    image = draw_labelled_dots(
        frame, uv_px, beam_xy, scale=LABELS_SCALE, text_every=_TEXT_EVERY, colour_by="column"
    )
    key = np.full((KEY_HEIGHT_PX, image.shape[1], 3), 32, np.uint8)
    cv2.putText(key, title, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (235, 235, 235), 1, cv2.LINE_AA)
    cv2.putText(
        key,
        note,
        (6, 36),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.48,
        (255, 170, 40) if warn else (235, 235, 235),
        1,
        cv2.LINE_AA,
    )
    cv2.putText(
        key,
        f"circles: labelled (colour: grid column); x,y: beam (every {_TEXT_EVERY}rd column, row); grey x: "
        "unlabelled",
        (6, 54),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        (200, 200, 200),
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([key, image], axis=0)


def draw_reliability_diagram(diagram: ReliabilityDiagram, confidence: float | None = None) -> np.ndarray:
    """The reliability diagram: share exact against mean confidence per confidence bin, with the diagonal,
    the videos per bin, and ``confidence`` (this recording's calibrated one) marked where finite.

    Parameters
    ----------
    diagram : ReliabilityDiagram
        The bins (:func:`vocalgrid.workflows.index_reliability.shipped_reliability_diagram`).
    confidence : float, optional
        The calibrated index confidence to mark (0–1).

    Returns
    -------
    (RELIABILITY_SIZE_PX[1], RELIABILITY_SIZE_PX[0], 3) uint8 array
        RGB picture (matplotlib, Agg canvas).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    figure = Figure(figsize=(RELIABILITY_SIZE_PX[0] / dpi, RELIABILITY_SIZE_PX[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1], "hspace": 0.08})
    bins = [b for b in diagram.bins if b["count"] > 0]
    low = np.array([b["low"] for b in bins])
    width = np.array([b["high"] - b["low"] for b in bins])
    share = np.array([b["share_exact"] for b in bins])
    mean = np.array([b["mean_confidence"] for b in bins])
    count = np.array([b["count"] for b in bins])
    top.plot([0, 1], [0, 1], ls="--", color="0.5", lw=1, label="perfectly calibrated")
    top.bar(
        low,
        share,
        width=width,
        align="edge",
        color="#9ecae1",
        edgecolor="#3182bd",
        label="share exact per bin",
    )
    top.plot(mean, share, "o", color="#08519c", label="(mean confidence, share exact)")
    for x, y, n in zip(low + width / 2, share, count):
        top.annotate(f"{int(n)}", (x, y), textcoords="offset points", xytext=(0, 4), ha="center", fontsize=8)
    if confidence is not None and math.isfinite(confidence):
        for axes in (top, bottom):
            axes.axvline(confidence, color="#e6550d", lw=2)
        top.annotate(
            f"this recording: {confidence:.2f}",
            (confidence, 0.45),
            xytext=(-6 if confidence > 0.5 else 6, 0),
            textcoords="offset points",
            ha="right" if confidence > 0.5 else "left",
            color="#e6550d",
            fontsize=10,
            bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "#e6550d"},
        )
    top.set(xlim=(0, 1), ylim=(0, 1.08), ylabel="share with the exact grid index")
    ece = diagram.figures.get("expected_calibration_error", math.nan)
    top.set_title(f"Index confidence: {diagram.videos} moved-rig renders, ECE {ece:.3f}", fontsize=11)
    top.legend(loc="upper left", fontsize=8)
    bottom.bar(low, count, width=width, align="edge", color="0.6", edgecolor="0.3")
    bottom.set_yscale("log")
    bottom.set(
        ylim=(0.5, max(2.0, count.max() * 3.0) if count.size else 2.0),
        xlabel="calibrated index confidence",
        ylabel="videos",
    )
    figure.subplots_adjust(left=0.11, right=0.97, top=0.94, bottom=0.08)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _number(value: float, spec: str, unit: str = "") -> str:
    return "—" if not math.isfinite(value) else f"{value:{spec}}{unit}"


def _confidence_lines(summary: LabelSummary) -> list[str]:
    if summary.anchor:
        return [f"| grid index | fixed by `--anchor` ({summary.anchor}): confidence 1 |"]
    if not math.isfinite(summary.offset_confidence):
        return [f"| grid index | the {summary.method} labeller's own (the baselines give no confidence) |"]
    return [
        f"| grid index confidence, calibrated | **{summary.index_confidence:.2f}** (the share of exact "
        "indices among moved-rig renders that got this raw confidence) |",
        f"| labeller's raw offset confidence | {summary.offset_confidence:.2f} (margin "
        f"{_number(summary.offset_margin, '.1f')} dots of cost to the runner-up) |",
        "| shape confidence | "
        + (_number(summary.shape_confidence, ".2f") if math.isfinite(summary.shape_confidence)
           else "— (not scored)")
        + " |",
    ]


def _correction_lines(summary: LabelSummary) -> list[str]:
    if not summary.lpu_correction_deg > 0:
        return ["No correction: the dots lie on the rig's epipolar lines as given."]
    return [
        "The dots missed the rig's epipolar lines; the labels are triangulated with the LPU turned (fitted "
        "to the labels, stored with them; `vocalgrid rig fit` writes the corrected rig for reuse).",
        "",
        "| | |",
        "|---|---|",
        f"| LPU turn | {summary.lpu_correction_deg:.2f}° |",
        f"| roll (about the LPU axis) | {summary.lpu_roll_deg:+.2f}° |",
        f"| tilt (across it) | {summary.lpu_tilt_deg:.2f}° = {summary.lpu_shift_px:.1f} px of image shift "
        "(as a crop offset) |",
        f"| median epipolar residual | {_number(summary.residual_before_px, '.2f', ' px')} as given → "
        f"{_number(summary.residual_after_px, '.2f', ' px')} corrected |",
    ]


def _candidate_lines(summary: LabelSummary) -> list[str]:
    if not summary.offset_candidates:
        return []
    lines = [
        "Offsets weighed for the labelled frame, as steps from the labels written (grid columns, rows): the "
        "labels written first, then the frame's other offsets, best first, then any the second opinions saw:",
        "",
        "| step (columns, rows) | likelihood share | median depth (mm) | glottis length (mm) |",
        "|---|---:|---:|---:|",
    ]
    steps = _step_texts([(int(c[0]), int(c[1])) for c in summary.offset_candidates])
    for step, (share, depth, length) in zip(steps, ((c[2], c[3], c[4]) for c in summary.offset_candidates)):
        lines.append(f"| {step} | {share:.1%} | {_number(depth, '.1f')} | {_number(length, '.1f')} |")
    return lines


def _step_texts(steps: list[tuple[int, int]]) -> list[str]:
    """Each candidate's grid step from the labels written, ``(+dx, +dy)``. The labels written are the step
    (0, 0); a later candidate with a step already listed differs from that one only by its LPU turn (a
    second opinion that saw another surface), and says so."""
    texts, seen = [], {(0, 0)}
    for k, (dx, dy) in enumerate(steps):
        again = k > 0 and (dx, dy) in seen
        seen.add((dx, dy))
        texts.append(f"({dx:+d}, {dy:+d}{', another LPU turn' if again else ''})")
    return texts


def _reliability_lines(diagram: ReliabilityDiagram, confidence: float) -> list[str]:
    lines = [
        "Bars: per confidence bin, the share of renders whose grid index came out exact; dots at the bin's "
        "mean confidence; the number above each bar is its videos; the orange line is this recording. "
        f"Source: {diagram.source}. Calibration (a, b) = ({diagram.calibration[0]:g}, "
        f"{diagram.calibration[1]:g}) of `vocalgrid.toolkit.labelling.confidence`."
    ]
    if math.isfinite(confidence):
        from .index_reliability import confidence_bin

        b = diagram.bins[int(confidence_bin(confidence, len(diagram.bins)))]
        if b["count"] > 0:
            n = int(b["count"])
            lines += [
                "",
                f"This recording's calibrated confidence {confidence:.2f} falls in the bin "
                f"{b['low']:.1f}–{b['high']:.1f}: {n} render{'s' if n != 1 else ''} there, "
                f"{b['share_exact']:.0%} of {'them' if n != 1 else 'it'} with the exact index"
                + (" (too few to check the calibration there)." if n < 10 else "."),
            ]
        else:
            lines += [
                "",
                f"This recording's calibrated confidence {confidence:.2f} falls in the bin "
                f"{b['low']:.1f}–{b['high']:.1f}, where none of the renders fell: the "
                "diagram does not check it there.",
            ]
    return lines


def write_label_report(
    folder: os.PathLike[str] | str,
    summary: LabelSummary,
    *,
    frame: np.ndarray,
    uv_px: np.ndarray,
    beam_index: np.ndarray,
    grid_shape: tuple[int, int],
    min_confidence: float = 0.5,
) -> LabelReport:
    """Write the label report of one labelling into ``folder`` (created if missing; its files replaced).

    Parameters
    ----------
    folder : path
        The report's folder: ``report.md``, ``labels.png``, ``reliability.png``.
    summary : LabelSummary
        What :func:`vocalgrid.workflows.label.label_file` returned.
    frame : (H, W) uint8 array
        The labelled frame (``summary.labelled_frame``).
    uv_px : (M, 2) float array
        Its detections (px).
    beam_index : (M,) int array
        The labeller's flat beam index of each detection (−1 = unlabelled).
    grid_shape : (int, int)
        ``(X, Y)`` beams of the rig's grid.
    min_confidence : float
        The least confidence asked for (for the "index uncertain" lines, as ``vocalgrid label`` prints them).

    Returns
    -------
    LabelReport
        The paths written.
    """
    from vocalgrid.datasets.files import atomic_write

    from .index_reliability import shipped_reliability_diagram
    from .pictures import write_png

    folder = check_report_folder(folder)
    folder.mkdir(parents=True, exist_ok=True)
    beam_index = np.asarray(beam_index).astype(int)
    detected, labelled = len(beam_index), int(np.sum(beam_index >= 0))
    warnings = index_warnings(summary, min_confidence)
    depth_lines = depth_warnings(summary)
    anchored_or_baseline = summary.anchor or not math.isfinite(summary.offset_confidence)
    title = (f"frame {summary.labelled_frame} of {Path(summary.video).name}: {labelled} of {detected} dots "
             "labelled")
    if summary.anchor:
        note = "grid index fixed by --anchor"
    elif anchored_or_baseline:
        note = f"grid index: the {summary.method} labeller's own"
    else:
        note = f"grid index confidence {summary.index_confidence:.2f}" + (
            ": INDEX UNCERTAIN" if warnings else ""
        )
    picture = draw_labels_picture(
        frame, uv_px, beam_index, grid_shape, title=title, note=note, warn=bool(warnings)
    )
    labels_png = write_png(folder / "labels.png", picture)
    diagram = shipped_reliability_diagram()
    confidence = math.nan if anchored_or_baseline else summary.index_confidence
    reliability_png = write_png(folder / "reliability.png", draw_reliability_diagram(diagram, confidence))

    lines = [
        f"# Label report: {Path(summary.video).name}",
        "",
        f"`vocalgrid label {summary.video}` → `{summary.out}`: method {summary.method}, rig "
        f"{summary.rig_source}, {summary.frames} frame{'s' if summary.frames != 1 else ''}, labelled frame "
        f"{summary.labelled_frame}.",
        "",
    ]
    if warnings:
        lines += ["**Index uncertain.** What `vocalgrid label` said:", "", "```", *warnings, "```", ""]
    if depth_lines:
        lines += ["**Depth out of range.**", "", "```", *depth_lines, "```", ""]
    lines += [
        "## The labelled frame",
        "",
        f"![frame {summary.labelled_frame} with its labels]({labels_png.name})",
        "",
        "Circles: labelled dots, coloured by grid column (six colours in turn); `x,y`: the beam, written at "
        "every third column and row; grey crosses: detections left unlabelled. The frame is "
        "contrast-equalised and enlarged three times.",
        "",
        "## Numbers",
        "",
        "| | |",
        "|---|---|",
        f"| dots on the labelled frame | {detected} detected, {labelled} labelled by the labeller |",
        f"| dots labelled per frame (tracks) | mean {summary.dots_labelled_per_frame_mean:.1f}, min "
        f"{summary.dots_labelled_per_frame_min}, max {summary.dots_labelled_per_frame_max} (of "
        f"{summary.dots_detected_per_frame_mean:.1f} detected) |",
        f"| mean reprojection error | {_number(summary.mean_reprojection_error_px, '.3f', ' px')} |",
        f"| median depth (labelled frame) | {_number(summary.median_depth_mm, '.1f', ' mm')} |",
        *_confidence_lines(summary),
        "",
        "## Rig correction",
        "",
        *_correction_lines(summary),
        "",
    ]
    candidates = _candidate_lines(summary)
    if candidates:
        lines += ["## Grid offsets weighed", "", *candidates, "",
                  "`--anchor U,V:X,Y` fixes the index where you know a dot's beam.", ""]
    lines += [
        "## Reliability of the index confidence",
        "",
        f"![reliability diagram]({reliability_png.name})",
        "",
        *_reliability_lines(diagram, confidence),
        "",
    ]
    markdown = folder / "report.md"
    with atomic_write(markdown) as handle:
        handle.write("\n".join(lines))
    return LabelReport(
        folder=folder, markdown=markdown, labels_png=labels_png, reliability_png=reliability_png
    )
