"""Calibration runners on files: a folder of board views → camera file, laser views → rig file, simulated
calibration recordings; with their Markdown + PNG reports.

No argparse and no printing: every function returns what it did (result, summary, paths, warnings) and
raises ``ValueError`` (``CalibrationError``, ``BoardNotFound``, ``FileFormatError``) with messages that name
files and views, never command-line flags. ``vocalgrid calibrate`` is argparse + one call per command +
printing.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vocalgrid.datasets import atomic_write, load_rig, provenance, write_hle_pair, write_rig_json
from vocalgrid.toolkit.calibration import (
    BoardSpec,
    CameraCalibration,
    IndexHint,
    LaserCalibration,
    LaserView,
    calibrate_camera_from_images,
    calibrate_lpu,
)
from vocalgrid.toolkit.geometry import Camera

__all__ = [
    "IMAGE_SUFFIXES",
    "read_gray",
    "read_views",
    "default_report_dir",
    "CameraRun",
    "LaserRun",
    "SimulationRun",
    "calibrate_camera_files",
    "calibrate_laser_files",
    "simulate_calibration_files",
    "camera_report",
    "laser_report",
]

#: Image files a folder of views may hold.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def read_gray(path: str | Path) -> np.ndarray:
    """An image file as a (H, W) uint8 grey array; ``ValueError`` naming the file if it cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return image


def read_views(folder: str | Path) -> list[LaserView]:
    """The views of a folder: ``NAME_board.png`` + ``NAME_laser.png`` pairs, or single ``NAME.png`` images."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of views")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    views = []
    for path in files:
        stem = path.stem
        if stem.endswith("_laser"):
            if not path.with_name(stem[:-6] + "_board" + path.suffix).exists():
                raise ValueError(f"{path}: laser image without its board image {stem[:-6]}_board{path.suffix}")
            continue
        if stem.endswith("_board"):
            laser = path.with_name(stem[:-6] + "_laser" + path.suffix)
            if not laser.exists():
                raise ValueError(f"{path}: board image without its laser image {laser.name}")
            views.append(LaserView(name=stem[:-6], board_image=read_gray(path), laser_image=read_gray(laser)))
        else:
            views.append(LaserView(name=stem, board_image=read_gray(path)))
    return views


def default_report_dir(out: str | Path) -> Path:
    """Where a report goes by default: beside ``out``, named after it with ``-report``."""
    out = Path(out)
    return out.with_name(out.stem + "-report")


# ------------------------------------------------------------------------------------------------ camera


@dataclass(frozen=True)
class CameraRun:
    """What :func:`calibrate_camera_files` did."""

    result: CameraCalibration
    summary: dict[str, Any]
    out: Path
    report: Path
    seconds: float
    warnings: tuple[str, ...] = ()


def calibrate_camera_files(
    images: Sequence[str | Path],
    board: BoardSpec,
    *,
    out: str | Path,
    report: str | Path | None = None,
    fix_k3: bool = False,
) -> CameraRun:
    """Calibrate the camera from board image files; write the camera file (HLE camera layout + ``ImageSize``)
    and a report folder (``report.md``, ``camera.png``, ``summary.json``)."""
    paths = [Path(p) for p in images]
    out = Path(out)
    start = time.perf_counter()
    grey = [read_gray(p) for p in paths]
    result = calibrate_camera_from_images(grey, board, names=[p.name for p in paths], fix_k3=fix_k3)
    seconds = time.perf_counter() - start
    cam = result.camera
    document = {"Intrinsic": cam.K.tolist(), "DistortionCoefficients": list(cam.distortion), "ImageSize": list(cam.image_size_px)}
    with atomic_write(out) as handle:
        json.dump(document, handle, indent=2)
    folder = Path(report) if report is not None else default_report_dir(out)
    summary = result.summary() | {"seconds": seconds, "out": str(out), "report": str(folder / "report.md")}
    camera_report(folder, result, summary)
    return CameraRun(result=result, summary=summary, out=out, report=folder / "report.md", seconds=seconds)


def camera_report(folder: str | Path, result: CameraCalibration, summary: dict[str, Any]) -> None:
    """Write ``report.md``, ``camera.png`` (coverage, per-view RMS) and ``summary.json`` into ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    axes[0].imshow(result.coverage, cmap="viridis", extent=(-0.5, result.camera.width_px - 0.5, result.camera.height_px - 0.5, -0.5))
    axes[0].set_title("corners per 16-px cell")
    axes[1].bar(range(len(result.view_rms_px)), np.nan_to_num(result.view_rms_px), color=["C0" if k else "C3" for k in result.kept])
    axes[1].set_title("reprojection RMS per view (px; red = rejected)")
    fig.tight_layout()
    fig.savefig(folder / "camera.png", dpi=100)
    plt.close(fig)
    lines = ["# Camera calibration", "", "| parameter | value | std |", "|---|---|---|"]
    cam = result.camera
    values = [cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, *cam.distortion]
    for name, value, std in zip(("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3"), values, result.std_intrinsics):
        lines.append(f"| {name} | {value:.6g} | {std:.3g} |")
    lines += ["", f"Reprojection RMS {result.rms_px:.4f} px; views kept {int(result.kept.sum())} of {len(result.kept)}.", "",
              "| view | corners | RMS px | kept |", "|---|---|---|---|"]  # fmt: skip
    for name, n, rms, kept in zip(result.view_names, result.n_corners, result.view_rms_px, result.kept):
        lines.append(f"| {name} | {n} | {rms:.4f} | {'yes' if kept else 'no'} |")
    lines += ["", "![coverage and per-view RMS](camera.png)", ""]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")
    (folder / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2), encoding="utf-8")


# ------------------------------------------------------------------------------------------------ laser


@dataclass(frozen=True)
class LaserRun:
    """What :func:`calibrate_laser_files` did. ``hle_error`` says why the HLE pair was not written (the
    rest was); ``warnings`` are for the user."""

    result: LaserCalibration
    summary: dict[str, Any]
    n_views: int
    out: Path
    beam_lines: Path
    report: Path
    seconds: float
    hle: Path | None = None
    hle_error: str | None = None
    warnings: tuple[str, ...] = ()


def calibrate_laser_files(
    views_dir: str | Path,
    *,
    camera: Camera,
    board: BoardSpec,
    grid_shape: tuple[int, int],
    out: str | Path,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    centring: str = "auto",
    hle: str | Path | None = None,
    report: str | Path | None = None,
) -> LaserRun:
    """Calibrate the LPU from a folder of laser views (:func:`read_views`); write our rig JSON (parametric),
    ``OUT-beam-lines.json`` (free lines), optionally the HLE pair into ``hle``, and a report folder."""
    out = Path(out)
    views = read_views(views_dir)
    start = time.perf_counter()
    result = calibrate_lpu(views, camera, board, grid_shape, axes=axes, hint=hint, centring=centring)
    seconds = time.perf_counter() - start
    record = provenance(extra={"calibration": {"views": [v.name for v in result.views], "seconds": seconds}})
    write_rig_json(result.rig, out, provenance_record=record)
    lines_path = out.with_name(out.stem + "-beam-lines.json")
    write_rig_json(result.rig_beam_lines, lines_path, provenance_record=record)
    hle_error = None
    hle_dir = Path(hle) if hle is not None else None
    if hle_dir is not None:
        try:
            write_hle_pair(result.rig, hle_dir / "camera_calibration.json", hle_dir / "laser_calibration.json")
        except ValueError as error:  # e.g. a symmetric centring: the rest is written
            hle_error = f"HLE pair not written: {error}"
    folder = Path(report) if report is not None else default_report_dir(out)
    summary = result.summary() | {"seconds": seconds, "out": str(out), "beam_lines": str(lines_path), "report": str(folder / "report.md")}
    laser_report(folder, result, summary)
    return LaserRun(result=result, summary=summary, n_views=len(views), out=out, beam_lines=lines_path, report=folder / "report.md",
                    seconds=seconds, hle=hle_dir if hle_error is None else None, hle_error=hle_error)  # fmt: skip


def laser_report(folder: str | Path, result: LaserCalibration, summary: dict[str, Any]) -> None:
    """Write ``report.md``, ``laser.png`` (beam residuals, dot coverage, per-view RMS) and ``summary.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    nx, ny = result.rig.grid_shape
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.5))
    image = axes[0].imshow(result.parametric.beam_rms_mm.reshape(nx, ny).T, origin="lower", cmap="magma")
    axes[0].set_title("point-to-ray RMS per beam (mm)")
    axes[0].set_xlabel("x")
    axes[0].set_ylabel("y")
    fig.colorbar(image, ax=axes[0])
    cam = result.rig.camera
    for view, index in zip(result.views, result.beam_index):
        ok = index >= 0
        axes[1].plot(view.dots_uv_px[ok, 0], view.dots_uv_px[ok, 1], ".", ms=1.5)
    axes[1].set_xlim(-0.5, cam.width_px - 0.5)
    axes[1].set_ylim(cam.height_px - 0.5, -0.5)
    axes[1].set_aspect("equal")
    axes[1].set_title("dots used, all views (px)")
    axes[2].bar(range(len(result.views)), [v.reprojection_rms_px for v in result.views])
    axes[2].set_title("board reprojection RMS per view (px)")
    fig.tight_layout()
    fig.savefig(folder / "laser.png", dpi=100)
    plt.close(fig)
    p = result.parametric
    lines = [
        "# Camera–LPU calibration", "",
        f"- views used: {len(result.views)}; rejected: {result.rejected_views or 'none'}",
        f"- origin: {np.round(p.projector.origin_mm, 5).tolist()} mm (std {np.round(p.std_origin_mm, 5).tolist()})",
        f"- α: {p.projector.beam_spacing_rad:.8f} rad (std {p.std_beam_spacing_rad:.2e}); centring {p.projector.centring}; mirrored {p.projector.mirrored}",
        f"- rotation std (rad, about camera x, y, z): {np.round(p.std_rotation_rad, 8).tolist()}",
        f"- point-to-ray RMS {p.rms_mm:.5f} mm over {p.n_points} hits ({p.n_outliers} outliers dropped); per beam median "
        f"{summary['beam_rms_mm_median']:.5f}, max {summary['beam_rms_mm_max']:.5f} mm",
        f"- free lines: {summary['beams_fitted']} of {summary['beams']} beams fitted; origin spread RMS {summary['origin_spread_mm_rms']:.4f} mm, "
        f"max {summary['origin_spread_mm_max']:.4f} mm", "",
        "| view | depth mm | board RMS px | dots used | grid index of lattice (0,0) |", "|---|---|---|---|---|",
    ]  # fmt: skip
    for view, index, offset in zip(result.views, result.beam_index, result.offsets):
        lines.append(f"| {view.name} | {view.depth_mm:.2f} | {view.reprojection_rms_px:.4f} | {int((index >= 0).sum())} | {offset} |")
    lines += ["", "![beam residuals, dot coverage, per-view RMS](laser.png)", ""]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")
    (folder / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2), encoding="utf-8")


# ------------------------------------------------------------------------------------------------ simulate


@dataclass(frozen=True)
class SimulationRun:
    """What :func:`simulate_calibration_files` wrote, and the calibration commands' arguments that fit it."""

    spec: Any
    camera_images: tuple[Path, ...]
    laser_views: tuple[Path, ...]
    truth_rig: Path
    truth: Path
    board_options: tuple[str, ...]
    grid_shape: tuple[int, int]
    seconds: float
    out: Path = field(default=Path("."))


def simulate_calibration_files(
    spec: str | Path,
    out: str | Path,
    *,
    laser_views: int | None = None,
    camera_views: int | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationRun:
    """Render a calibration preset or TOML spec (with overrides) into ``out`` (see
    :func:`vocalgrid.simulator.calibration.simulate_calibration`)."""
    from vocalgrid.simulator.calibration import load_calibration_spec, simulate_calibration

    overrides = {k: v for k, v in (("laser_views", laser_views), ("camera_views", camera_views), ("seed", seed)) if v is not None}
    resolved = load_calibration_spec(str(spec), **overrides)
    start = time.perf_counter()
    result = simulate_calibration(resolved, out, progress=progress)
    return SimulationRun(
        spec=resolved, camera_images=result.camera_images, laser_views=result.laser_views, truth_rig=result.truth_rig,
        truth=result.truth, board_options=tuple(resolved.board_options()), grid_shape=load_rig(resolved.rig).grid_shape,
        seconds=time.perf_counter() - start, out=Path(out),
    )  # fmt: skip
