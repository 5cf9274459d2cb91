"""How real do simulated sequences look? Realism statistics of real frames and of simulated sequences, side
by side (the runner; the statistics are :mod:`vocalgrid.toolkit.evaluation.realism`).

Real frames are images (PNG, JPEG, ...; colour is turned grey); their dots are found with
``detect_dots(frame, spacing_px=6.5)``. A glottis mask beside a frame (``<stem>_glottis_mask.png``, the
same with a ``_gray_inpainted`` suffix removed, or BAGLS's ``<stem>_seg.png``) gives its length ÷ width.
Simulated sequences use their true visible dots and their true glottis labels, on a few evenly spaced
frames each (the figures are medians over them; the glottis's length ÷ width and the frame shown are
those of the most open of them).

Scene-level statistics (:func:`~vocalgrid.toolkit.evaluation.realism.scene_statistics`: tissue texture,
edges, small bright structures, the open glottis against the tissue around it, the framing) are measured
on the same frames, inside each frame's field of view. Pixels of a real frame that are not the recording
(an inpainted label overlay, ``<stem>_overlay_mask.png`` beside it) are left out. The real frames' 5th–95th
percentiles are the target range; :func:`scene_picture` draws a real and a simulated frame side by side
with each statistic's histogram over the real and the simulated frames.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from vocalgrid.datasets.images import read_image_file
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.toolkit.detection import detect_dots
from vocalgrid.toolkit.evaluation.realism import (
    SCENE_STATISTICS,
    STATISTICS,
    FrameRealism,
    RealismSummary,
    SceneStatistics,
    frame_realism,
    scene_statistics,
    summarize_realism,
)

__all__ = [
    "RealismItem",
    "RealismReport",
    "SceneRange",
    "evaluate_realism",
    "find_real_frames",
    "realism_markdown",
    "realism_picture",
    "scene_picture",
]

#: Percentiles of the real frames that bound the target range of each scene-level statistic.
SCENE_PERCENTILES = (5.0, 95.0)

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_MASK_MARKERS = ("_mask", "_seg", "_labels")
#: The dot scale the real-frame recipe detects with (px).
REAL_SPACING_PX = 6.5


@dataclass(frozen=True)
class RealismItem:
    """One real frame or one simulated sequence: its statistics (median over its frames for a sequence)."""

    kind: str  # "real" or "sim"
    path: Path
    frames: tuple[FrameRealism, ...]
    summary: RealismSummary
    picture: np.ndarray  # one uint8 frame to show
    scene: tuple[SceneStatistics, ...] = ()  # scene-level statistics of the same frames

    def scene_median(self, name: str) -> float:
        """Median of scene statistic ``name`` over the item's frames (NaN if undefined on all)."""
        values = np.array([getattr(s, name) for s in self.scene], dtype=float)
        values = values[np.isfinite(values)]
        return float(np.median(values)) if values.size else math.nan

    def as_dict(self) -> dict:
        return {
            "kind": self.kind,
            "path": str(self.path),
            "n_frames": len(self.frames),
            "statistics": self.summary.median,
            "scene_statistics": {name: self.scene_median(name) for name, _, _ in SCENE_STATISTICS},
            "frames": [f.as_dict() for f in self.frames],
            "scene_frames": [s.as_dict() for s in self.scene],
        }


@dataclass(frozen=True)
class SceneRange:
    """The real frames' range of one scene statistic: ``low``–``high`` (the :data:`SCENE_PERCENTILES`),
    median and how many real frames define it."""

    low: float
    median: float
    high: float
    n_frames: int

    def contains(self, value: float) -> bool | None:
        if not (math.isfinite(value) and math.isfinite(self.low) and math.isfinite(self.high)):
            return None
        return bool(self.low <= value <= self.high)


@dataclass(frozen=True)
class RealismReport:
    """Real frames and simulated sequences, each set summarised, and whether each simulated figure lies
    inside the real range."""

    real: tuple[RealismItem, ...]
    sim: tuple[RealismItem, ...]
    real_summary: RealismSummary
    sim_summary: RealismSummary

    def scene_range(self, name: str) -> SceneRange:
        """The real frames' 5th–95th percentile range of scene statistic ``name``."""
        values = np.array([getattr(s, name) for item in self.real for s in item.scene], dtype=float)
        values = values[np.isfinite(values)]
        if not values.size:
            return SceneRange(math.nan, math.nan, math.nan, 0)
        low, high = np.percentile(values, SCENE_PERCENTILES)
        return SceneRange(float(low), float(np.median(values)), float(high), int(values.size))

    def scene_inside_real_range(self) -> dict[str, bool | None]:
        """Per scene statistic: does *every* simulated sequence's median lie within the real 5th–95th
        range?"""
        out: dict[str, bool | None] = {}
        for name, _, _ in SCENE_STATISTICS:
            bounds = self.scene_range(name)
            verdicts = [bounds.contains(item.scene_median(name)) for item in self.sim]
            verdicts = [v for v in verdicts if v is not None]
            out[name] = all(verdicts) if verdicts else None
        return out

    def inside_real_range(self) -> dict[str, bool | None]:
        """Per statistic: do *all* simulated sequences' medians lie within [min, max] of the real frames?"""
        out: dict[str, bool | None] = {}
        for name, _, _ in STATISTICS:
            low, high = self.real_summary.low[name], self.real_summary.high[name]
            values = [item.summary.median[name] for item in self.sim]
            values = [v for v in values if math.isfinite(v)]
            if not values or not (math.isfinite(low) and math.isfinite(high)):
                out[name] = None
            else:
                out[name] = all(low <= v <= high for v in values)
        return out

    def as_dict(self) -> dict:
        def summary(s: RealismSummary) -> dict:
            return {"n_frames": s.n_frames, "low": s.low, "median": s.median, "high": s.high}

        return {
            "real": [item.as_dict() for item in self.real],
            "sim": [item.as_dict() for item in self.sim],
            "real_summary": summary(self.real_summary),
            "sim_summary": summary(self.sim_summary),
            "sim_inside_real_range": self.inside_real_range(),
            "scene_real_range": {name: vars(self.scene_range(name)) for name, _, _ in SCENE_STATISTICS},
            "scene_sim_inside_real_range": self.scene_inside_real_range(),
        }


def find_real_frames(paths: Sequence[os.PathLike[str] | str]) -> list[Path]:
    """Image files among ``paths`` (folders are searched one level; mask and label images are left out)."""
    found: list[Path] = []
    for entry in map(Path, paths):
        if entry.is_dir():
            candidates = sorted(p for p in entry.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
            found.extend(p for p in candidates if not any(m in p.stem for m in _MASK_MARKERS))
        elif entry.is_file():
            found.append(entry)
        else:
            raise FileNotFoundError(f"no such file or folder: {entry}")
    return found


def _glottis_mask_beside(
    path: Path, shape: tuple[int, int], names: tuple[str, ...] = ("_glottis_mask", "_seg")
) -> np.ndarray | None:
    stems = [path.stem, path.stem.replace("_gray_inpainted", "").replace("_gray", "")]
    for stem in dict.fromkeys(stems):
        for name in (f"{stem}{suffix}.png" for suffix in names):
            candidate = path.with_name(name)
            if candidate.is_file():
                mask = read_image_file(candidate, cv2.IMREAD_GRAYSCALE)
                if mask is not None and mask.shape == shape:
                    return mask > 127
    return None


def _read_image(path: Path) -> np.ndarray:
    image = read_image_file(path)
    if image is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(
            image.astype(np.float64)
            * (255.0 / max(1.0, float(np.iinfo(image.dtype).max) if image.dtype.kind in "ui" else 1.0)),
            0,
            255,
        ).astype(np.uint8)
    return image


def _real_item(path: Path) -> RealismItem:
    frame = _read_image(path)
    dots = detect_dots(frame, spacing_px=REAL_SPACING_PX)
    glottis = _glottis_mask_beside(path, frame.shape)
    stats = frame_realism(frame, dots.uv_px, glottis_mask=glottis)
    # an inpainted overlay is not the recording (only inpainted frames have one beside them)
    ignore = _glottis_mask_beside(path, frame.shape, ("_overlay_mask",)) if "inpainted" in path.stem else None
    scene = scene_statistics(frame, glottis_mask=glottis, ignore_mask=ignore)
    return RealismItem(
        kind="real",
        path=path,
        frames=(stats,),
        summary=summarize_realism([stats]),
        picture=frame,
        scene=(scene,),
    )


def _sim_item(path: Path, frames_per_sequence: int) -> RealismItem:
    with SequenceFile(path) as seq:
        if not seq.has_truth:
            raise ValueError(f"{path}: a simulated sequence with ground truth is needed (gt/beam_uv_px)")
        n = seq.n_frames
        picks = sorted({int(round(k)) for k in np.linspace(0, n - 1, max(1, min(frames_per_sequence, n)))})
        stats, scenes, pictures, areas = [], [], [], []
        for index in picks:
            frame = seq.frame(index)
            uv = seq.truth("beam_uv_px", index)
            visible = seq.truth("beam_visible", index)
            uv = np.where(visible[..., None], uv, np.nan)
            glottis = seq.truth("labels", index) == LABEL_CODES["glottis"]
            stats.append(frame_realism(frame, uv, glottis_mask=glottis))
            scenes.append(scene_statistics(frame, glottis_mask=glottis))
            pictures.append(frame)
            areas.append(int(np.count_nonzero(glottis)))
    summary = summarize_realism(stats)
    # the glottis's shape is that of the most open measured frame (a real frame shows one moment)
    widest = int(np.argmax(areas))
    for table in (summary.low, summary.median, summary.high):
        table["glottis_length_over_width"] = stats[widest].glottis_length_over_width
    return RealismItem(
        kind="sim",
        path=path,
        frames=tuple(stats),
        summary=summary,
        picture=pictures[widest],
        scene=tuple(scenes),
    )


def evaluate_realism(
    real: Sequence[os.PathLike[str] | str],
    sim: Sequence[os.PathLike[str] | str],
    *,
    frames_per_sequence: int = 4,
    progress: Callable[[int, int], None] | None = None,
) -> RealismReport:
    """Statistics of every real frame (files or folders of images) and every simulated sequence (.h5 files
    or folders of them), and their summaries."""
    real_paths = find_real_frames(real)
    sim_paths = sorted(f for p in map(Path, sim) for f in (sorted(p.glob("*.h5")) if p.is_dir() else [p]))
    if not real_paths and not sim_paths:
        raise ValueError("nothing to measure: no real frames and no simulated sequences")
    if frames_per_sequence < 1:
        raise ValueError(f"frames_per_sequence must be at least 1, got {frames_per_sequence}")
    total = len(real_paths) + len(sim_paths)
    real_items, sim_items = [], []
    for k, path in enumerate(real_paths):
        real_items.append(_real_item(path))
        if progress:
            progress(k + 1, total)
    for k, path in enumerate(sim_paths):
        sim_items.append(_sim_item(path, frames_per_sequence))
        if progress:
            progress(len(real_paths) + k + 1, total)
    return RealismReport(
        real=tuple(real_items),
        sim=tuple(sim_items),
        real_summary=summarize_realism([f for item in real_items for f in item.frames]),
        sim_summary=summarize_realism([f for item in sim_items for f in item.frames]),
    )


def _fmt(value: float, name: str) -> str:
    if not math.isfinite(value):
        return "–"
    return (
        f"{value:.3g}"
        if name in ("contrast", "sigma_px")
        else f"{value:.3g}"
        if abs(value) < 100
        else f"{value:.0f}"
    )


def realism_markdown(report: RealismReport) -> str:
    """The report as Markdown: one column per real frame and simulated sequence, then the real range,
    the simulated range and whether every simulated sequence lies inside the real range."""
    items = [*report.real, *report.sim]
    names = [f"{'real' if i.kind == 'real' else 'sim'}: {i.path.stem}" for i in items]
    header = ["statistic", *names, "real range", "sim range", "sim inside real"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    inside = report.inside_real_range()
    for name, label, unit in STATISTICS:
        cells = [f"{label}" + (f" ({unit})" if unit else "")]
        cells += [_fmt(item.summary.median[name], name) for item in items]
        for summary in (report.real_summary, report.sim_summary):
            low, high = summary.low[name], summary.high[name]
            cells.append(f"{_fmt(low, name)} – {_fmt(high, name)}" if math.isfinite(low) else "–")
        cells.append({True: "yes", False: "**no**", None: "–"}[inside[name]])
        lines.append("| " + " | ".join(cells) + " |")
    counts = [
        "dots measured",
        *[str(int(np.median([f.n_dots for f in i.frames]))) for i in items],
        "",
        "",
        "",
    ]
    lines.append("| " + " | ".join(counts) + " |")
    return "\n".join(lines) + "\n\n" + scene_markdown(report)


def scene_markdown(report: RealismReport) -> str:
    """The scene-level statistics as Markdown: the real frames' 5th–95th percentile range and median,
    each simulated sequence's median, and whether every sequence lies inside the real range."""
    header = ["scene statistic (in the field of view)", "real "
              f"p{SCENE_PERCENTILES[0]:g}–p{SCENE_PERCENTILES[1]:g}", "real median",
              *[f"sim: {i.path.stem}" for i in report.sim], "sim inside real"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    inside = report.scene_inside_real_range()
    for name, label, unit in SCENE_STATISTICS:
        bounds = report.scene_range(name)
        cells = [label + (f" ({unit})" if unit else "")]
        cells.append(
            f"{bounds.low:.3g} – {bounds.high:.3g} ({bounds.n_frames} frames)" if bounds.n_frames else "–"
        )
        cells.append(_fmt(bounds.median, name))
        cells += [_fmt(item.scene_median(name), name) for item in report.sim]
        cells.append({True: "yes", False: "**no**", None: "–"}[inside[name]])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def realism_picture(report: RealismReport, *, height_px: int = 512) -> np.ndarray:
    """Frames next to each other (real first, then one frame per simulated sequence), each labelled; uint8."""
    tiles = []
    for item in [*report.real, *report.sim]:
        frame = item.picture
        scale = height_px / frame.shape[0]
        tile = cv2.resize(
            frame, (max(1, round(frame.shape[1] * scale)), height_px), interpolation=cv2.INTER_AREA
        )
        tile = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
        label = f"{item.kind}: {item.path.stem}"[:28]
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
        tiles.append(np.zeros((height_px, 2, 3), np.uint8))
    if not tiles:
        raise ValueError("nothing to draw")
    return np.concatenate(tiles[:-1], axis=1)


def _typical(items: Sequence[RealismItem]) -> RealismItem | None:
    """The item whose scene statistics lie closest (sum of |log ratio|) to the medians over ``items``."""
    if not items:
        return None
    names = [name for name, _, _ in SCENE_STATISTICS]
    table = np.array([[item.scene_median(n) for n in names] for item in items], dtype=float)
    positive = np.where(table > 0, table, np.nan)
    keep = np.isfinite(positive).any(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.nanmedian(positive[:, keep], axis=0)
        distance = np.nansum(np.abs(np.log(positive[:, keep] / centre)), axis=1)
    return items[int(np.argmin(distance))]


def scene_picture(
    report: RealismReport, *, real_index: int | None = None, sim_index: int | None = None
) -> np.ndarray:
    """A real and a simulated frame side by side, and each scene statistic's histogram for both (uint8 BGR).

    The frames shown are the real frame and the simulated sequence closest to their set's medians (or
    those at ``real_index`` / ``sim_index``); each histogram shows the real frames' and the simulated
    frames' values, the real 5th–95th percentile range shaded and each sequence's median as a line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real = report.real[real_index] if real_index is not None else _typical(report.real)
    sim = report.sim[sim_index] if sim_index is not None else _typical(report.sim)
    if real is None and sim is None:
        raise ValueError("nothing to draw")
    n_stats = len(SCENE_STATISTICS)
    columns = 4
    rows = math.ceil(n_stats / (columns - 2))
    fig = plt.figure(figsize=(13, 2.6 * rows))
    grid = fig.add_gridspec(rows, columns)
    for k, item in enumerate((real, sim)):
        ax = fig.add_subplot(grid[:, k])
        if item is not None:
            ax.imshow(item.picture, cmap="gray", vmin=0, vmax=255)
            ax.set_title(f"{item.kind}: {item.path.stem}"[:32], fontsize=9)
        ax.axis("off")
    for k, (name, label, unit) in enumerate(SCENE_STATISTICS):
        ax = fig.add_subplot(grid[k // (columns - 2), 2 + k % (columns - 2)])
        real_values = np.array([getattr(s, name) for item in report.real for s in item.scene], dtype=float)
        sim_values = np.array([getattr(s, name) for item in report.sim for s in item.scene], dtype=float)
        real_values, sim_values = real_values[np.isfinite(real_values)], sim_values[np.isfinite(sim_values)]
        both = np.concatenate([real_values, sim_values])
        if both.size:
            low, high = float(both.min()), float(both.max())
            bins = np.linspace(low, high if high > low else low + 1e-6, 21)
            bounds = report.scene_range(name)
            if bounds.n_frames:
                ax.axvspan(bounds.low, bounds.high, color="C0", alpha=0.12, lw=0)
            if real_values.size:
                ax.hist(real_values, bins=bins, color="C0", alpha=0.7, label=f"real ({real_values.size})")
            if sim_values.size:
                ax.hist(sim_values, bins=bins, color="C1", alpha=0.7, label=f"sim frames ({sim_values.size})")
            for item in report.sim:
                value = item.scene_median(name)
                if math.isfinite(value):
                    ax.axvline(value, color="C3", lw=1)
        ax.set_title(label + (f" ({unit})" if unit else ""), fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.canvas.draw()
    picture = np.asarray(fig.canvas.buffer_rgba())[..., :3][..., ::-1].copy()
    plt.close(fig)
    return picture
