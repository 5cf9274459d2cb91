"""How real do simulated sequences look? Realism statistics of real frames and of simulated sequences, side
by side (the runner; the statistics are :mod:`vocalgrid.toolkit.evaluation.realism`).

Real frames are images (PNG, JPEG, ...; colour is turned grey); their dots are found with
``detect_dots(frame, spacing_px=6.5)``. A glottis mask beside a frame (``<stem>_glottis_mask.png``, the
same with a ``_gray_inpainted`` suffix removed, or BAGLS's ``<stem>_seg.png``) gives its length ÷ width.
Simulated sequences use their true visible dots and their true glottis labels, on a few evenly spaced
frames each (the figures are medians over them; the glottis's length ÷ width and the frame shown are
those of the most open of them).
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
    STATISTICS,
    FrameRealism,
    RealismSummary,
    frame_realism,
    summarize_realism,
)

__all__ = ["RealismItem", "RealismReport", "evaluate_realism", "find_real_frames", "realism_markdown", "realism_picture"]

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

    def as_dict(self) -> dict:
        return {
            "kind": self.kind,
            "path": str(self.path),
            "n_frames": len(self.frames),
            "statistics": self.summary.median,
            "frames": [f.as_dict() for f in self.frames],
        }


@dataclass(frozen=True)
class RealismReport:
    """Real frames and simulated sequences, each set summarised, and whether each simulated figure lies
    inside the real range."""

    real: tuple[RealismItem, ...]
    sim: tuple[RealismItem, ...]
    real_summary: RealismSummary
    sim_summary: RealismSummary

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


def _glottis_mask_beside(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    stems = [path.stem, path.stem.replace("_gray_inpainted", "").replace("_gray", "")]
    for stem in dict.fromkeys(stems):
        for name in (f"{stem}_glottis_mask.png", f"{stem}_seg.png"):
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
        image = np.clip(image.astype(np.float64) * (255.0 / max(1.0, float(np.iinfo(image.dtype).max) if image.dtype.kind in "ui" else 1.0)), 0, 255).astype(np.uint8)
    return image


def _real_item(path: Path) -> RealismItem:
    frame = _read_image(path)
    dots = detect_dots(frame, spacing_px=REAL_SPACING_PX)
    stats = frame_realism(frame, dots.uv_px, glottis_mask=_glottis_mask_beside(path, frame.shape))
    return RealismItem(kind="real", path=path, frames=(stats,), summary=summarize_realism([stats]), picture=frame)


def _sim_item(path: Path, frames_per_sequence: int) -> RealismItem:
    with SequenceFile(path) as seq:
        if not seq.has_truth:
            raise ValueError(f"{path}: a simulated sequence with ground truth is needed (gt/beam_uv_px)")
        n = seq.n_frames
        picks = sorted({int(round(k)) for k in np.linspace(0, n - 1, max(1, min(frames_per_sequence, n)))})
        stats, pictures, areas = [], [], []
        for index in picks:
            frame = seq.frame(index)
            uv = seq.truth("beam_uv_px", index)
            visible = seq.truth("beam_visible", index)
            uv = np.where(visible[..., None], uv, np.nan)
            glottis = seq.truth("labels", index) == LABEL_CODES["glottis"]
            stats.append(frame_realism(frame, uv, glottis_mask=glottis))
            pictures.append(frame)
            areas.append(int(np.count_nonzero(glottis)))
    summary = summarize_realism(stats)
    # the glottis's shape is that of the most open measured frame (a real frame shows one moment)
    widest = int(np.argmax(areas))
    for table in (summary.low, summary.median, summary.high):
        table["glottis_length_over_width"] = stats[widest].glottis_length_over_width
    return RealismItem(kind="sim", path=path, frames=tuple(stats), summary=summary, picture=pictures[widest])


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
    return f"{value:.3g}" if name in ("contrast", "sigma_px") else f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"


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
    counts = ["dots measured", *[str(int(np.median([f.n_dots for f in i.frames]))) for i in items], "", "", ""]
    lines.append("| " + " | ".join(counts) + " |")
    return "\n".join(lines) + "\n"


def realism_picture(report: RealismReport, *, height_px: int = 512) -> np.ndarray:
    """Frames next to each other (real first, then one frame per simulated sequence), each labelled; uint8."""
    tiles = []
    for item in [*report.real, *report.sim]:
        frame = item.picture
        scale = height_px / frame.shape[0]
        tile = cv2.resize(frame, (max(1, round(frame.shape[1] * scale)), height_px), interpolation=cv2.INTER_AREA)
        tile = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
        label = f"{item.kind}: {item.path.stem}"[:28]
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
        tiles.append(np.zeros((height_px, 2, 3), np.uint8))
    if not tiles:
        raise ValueError("nothing to draw")
    return np.concatenate(tiles[:-1], axis=1)
