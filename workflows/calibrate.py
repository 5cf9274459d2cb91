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
from typing import TYPE_CHECKING, Any

import numpy as np
from vocalgrid.datasets import atomic_path, atomic_write, provenance, rig_to_dict, write_hle_pair
from vocalgrid.datasets.files import jsonable, refuse_input_as_output, write_json
from vocalgrid.datasets.images import read_grey_image
from vocalgrid.datasets.rig_files import write_camera_json
from vocalgrid.toolkit.calibration import (
    BoardNotFound,
    BoardSpec,
    BoardView,
    CalibrationError,
    CameraCalibration,
    IndexHint,
    JointCalibration,
    LaserCalibration,
    LaserView,
    RigUncertainty,
    board_pose,
    calibrate_camera_from_images,
    calibrate_lpu,
    detect_board,
)
from vocalgrid.toolkit.calibration.joint import CameraChoice
from vocalgrid.toolkit.calibration.rig import RigCalibration, calibrate_rig, refine_rig, require_lpu_camera
from vocalgrid.toolkit.geometry import Camera, LaserProjector, Rig

if TYPE_CHECKING:
    from vocalgrid.simulator.calibration import CalibrationSimResult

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
    "calibrate_rig_files",
    "RigRun",
    "rig_report",
    "image_files",
    "rig_document",
    "simulate_calibration_files",
    "camera_report",
    "laser_report",
]

#: Image files a folder of views may hold.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")


#: The old name of :func:`vocalgrid.datasets.images.read_grey_image` (kept for one release).
read_gray = read_grey_image


def read_views(folder: str | Path) -> list[LaserView]:
    """The views of a folder: ``NAME_board.png`` + ``NAME_laser.png`` pairs, or single ``NAME.png`` images.

    Parameters
    ----------
    folder : path
        The folder of views (e.g. ``views/`` of :func:`vocalgrid.simulate_calibration`).

    Returns
    -------
    list of LaserView
        One per view, in name order: ``name``, the grey (H, W) uint8 ``board_image`` and, for a pair, the
        ``laser_image`` (None for a single image, which shows board and dots together).

    Raises
    ------
    ValueError
        When ``folder`` is not a folder.

    Examples
    --------
    >>> import os
    >>> import cv2
    >>> os.makedirs("views")
    >>> board, laser = np.full((48, 64), 200, np.uint8), np.zeros((48, 64), np.uint8)
    >>> _ = cv2.imwrite("views/view-000_board.png", board), cv2.imwrite("views/view-000_laser.png", laser)
    >>> _ = cv2.imwrite("views/view-001.png", board)
    >>> views = vg.read_views("views")
    >>> [(v.name, v.board_image.shape, v.laser_image is not None) for v in views]
    [('view-000', (48, 64), True), ('view-001', (48, 64), False)]
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of views")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    views = []
    for path in files:
        stem = path.stem
        if stem.endswith("_laser"):
            if not path.with_name(stem[:-6] + "_board" + path.suffix).exists():
                raise ValueError(
                    f"{path}: laser image without its board image {stem[:-6]}_board{path.suffix}"
                )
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
    complete_corners: bool = True,
    model: str = "opencv5",
) -> CameraRun:
    """Calibrate the camera from board image files; write the camera file and a report folder (``report.md``,
    ``camera.png``, ``summary.json``). ``complete_corners`` and ``model`` (``"opencv5"``, ``"opencv8"``,
    ``"fisheye"`` or ``"auto"``: chosen by held-out reprojection error): see
    :func:`~vocalgrid.toolkit.calibration.calibrate_camera_from_images`.

    The camera file is the HLE camera layout (``Intrinsic``, ``DistortionCoefficients``, ``ImageSize``) for
    the ``opencv5`` model, which is all that layout holds; a camera of another model is written as our
    ``vocalgrid.camera`` document (the rig JSON's ``camera`` block), which every camera reader takes too."""
    paths = [Path(p) for p in images]
    out = Path(out)
    start = time.perf_counter()
    grey = [read_gray(p) for p in paths]
    result = calibrate_camera_from_images(grey, board, names=[p.name for p in paths], fix_k3=fix_k3,
                                          complete_corners=complete_corners, model=model)  # fmt: skip
    seconds = time.perf_counter() - start
    cam = result.camera
    if cam.distortion_model == "opencv5":
        write_json(
            out,
            {
                "Intrinsic": cam.K.tolist(),
                "DistortionCoefficients": list(cam.distortion),
                "ImageSize": list(cam.image_size_px),
            },
        )
    else:
        write_camera_json(cam, out, extra={"calibration": jsonable(result.summary())})
    folder = Path(report) if report is not None else default_report_dir(out)
    summary = result.summary() | {"seconds": seconds, "out": str(out), "report": str(folder / "report.md")}
    camera_report(folder, result, summary)
    return CameraRun(
        result=result,
        summary=summary,
        out=out,
        report=folder / "report.md",
        seconds=seconds,
        warnings=result.warnings,
    )


def camera_report(folder: str | Path, result: CameraCalibration, summary: dict[str, Any]) -> None:
    """Write ``report.md``, ``camera.png`` (coverage, per-view RMS) and ``summary.json`` into ``folder``."""
    folder = Path(folder)
    lines = _camera_report_lines(folder, result)
    with atomic_write(folder / "report.md") as handle:
        handle.write("\n".join(lines))
    write_json(folder / "summary.json", summary)


def _camera_report_lines(folder: Path, result: CameraCalibration, *, level: str = "#") -> list[str]:
    """Draw ``camera.png`` into ``folder``; the report's Markdown lines (headings at ``level``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    axes[0].imshow(
        result.coverage,
        cmap="viridis",
        extent=(-0.5, result.camera.width_px - 0.5, result.camera.height_px - 0.5, -0.5),
    )
    axes[0].set_title("corners per 16-px cell")
    axes[1].bar(
        range(len(result.view_rms_px)),
        np.nan_to_num(result.view_rms_px),
        color=["C0" if k else "C3" for k in result.kept],
    )
    axes[1].set_title("reprojection RMS per view (px; red = rejected)")
    fig.tight_layout()
    atomic_path(
        folder / "camera.png", lambda tmp: fig.savefig(tmp, dpi=100, format="png")
    )  # a link there is replaced, not written through
    plt.close(fig)
    lines = [f"{level} Camera calibration", "", "| parameter | value | std |", "|---|---|---|"]
    cam = result.camera
    values = [cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, *cam.distortion]
    for name, value, std in zip(result.intrinsic_names, values, result.std_intrinsics):
        lines.append(f"| {name} | {value:.6g} | {std:.3g} |")
    lines += ["",
              f"Distortion model {cam.distortion_model}"
              + (f": {result.model_choice.detail}" if result.model_choice is not None else "") + ".", "",
              f"Reprojection RMS {result.rms_px:.4f} px; views kept {int(result.kept.sum())} of "
              f"{len(result.kept)}.", "",
              "| view | corners | RMS px | kept |", "|---|---|---|---|"]  # fmt: skip
    for name, n, rms, kept in zip(result.view_names, result.n_corners, result.view_rms_px, result.kept):
        lines.append(f"| {name} | {n} | {rms:.4f} | {'yes' if kept else 'no'} |")
    if result.warnings:
        lines += ["", f"{level}# Warnings", ""] + [f"- {w}" for w in result.warnings]
    lines += ["", "![coverage and per-view RMS](camera.png)", ""]
    return lines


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
    joint: JointCalibration | None = None
    uncertainty: RigUncertainty | None = None
    camera_choice: CameraChoice | None = None


def image_files(paths: Sequence[str | Path]) -> list[Path]:
    """Files and folders (their images, sorted) as a list of image files."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif p.exists():
            files.append(p)
        else:
            raise ValueError(f"{p}: no such image or folder")
    return files


def _intrinsics_board_views(paths: Sequence[str | Path], board: BoardSpec, camera: Camera, *,
                            complete_corners: bool = True) -> tuple[list[BoardView], list[str]]:  # fmt: skip
    views, skipped = [], []
    for path in image_files(paths):
        image = read_gray(path)
        if image.shape != camera.image_shape:
            raise ValueError(
                f"{path}: image shape {image.shape} differs from the camera's {camera.image_shape}"
            )
        try:
            detection = detect_board(
                image, board, name=path.name, camera=camera if complete_corners else None
            )
            R, t, _ = board_pose(detection.uv_px, detection.xyz_board_mm, camera, name=path.name)
        except (BoardNotFound, CalibrationError) as error:
            skipped.append(str(error))
            continue
        views.append(BoardView(path.name, detection.uv_px, detection.xyz_board_mm, R, t))
    return views, skipped


def rig_document(rig: Rig, *, provenance_record: dict[str, Any], uncertainty: RigUncertainty | None = None,
                 calibration: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """Our rig JSON document, with the optional additive ``uncertainty`` block (see :class:`RigUncertainty`)
    and a ``calibration`` summary (readers that do not know these keys ignore them)."""
    document = rig_to_dict(rig, provenance_record=provenance_record)
    if uncertainty is not None:
        document["uncertainty"] = jsonable(uncertainty.as_dict())
    if calibration is not None:
        document["calibration"] = jsonable(calibration)
    return document


def _write_json(path: Path, document: dict[str, Any]) -> None:
    with atomic_write(path) as handle:
        json.dump(document, handle, indent=2, allow_nan=False)
        handle.write("\n")


def calibrate_laser_files(
    views_dir: str | Path,
    *,
    camera: Camera,
    board: BoardSpec,
    grid_shape: tuple[int, int],
    out: str | Path,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    camera_views: Sequence[str | Path] | None = None,
    joint: bool = True,
    fix_k3: bool = False,
    hle: str | Path | None = None,
    report: str | Path | None = None,
    complete_corners: bool = True,
    camera_refinement: str = "auto",
) -> LaserRun:
    """Calibrate the LPU from a folder of laser views (:func:`read_views`); write our rig JSON (parametric,
    with an ``uncertainty`` block), ``OUT-beam-lines.json`` (free lines), optionally the HLE pair into
    ``hle``, and a report folder.

    With ``joint`` (default) the camera, every board pose and the LPU are then refined together
    (:func:`~vocalgrid.toolkit.calibration.refine_jointly`) over the laser views' boards and dots and the
    intrinsics views ``camera_views`` (image files or folders). Without them the distortion is held at the
    given camera's, and ``camera_refinement`` (:data:`~vocalgrid.toolkit.calibration.rig.CAMERA_REFINEMENTS`;
    default ``"auto"``) frees only those of fx, fy and cx, cy that lower the held-out error of the laser
    views by a margin (the choice is in the summary, the report and the rig file). ``nominal`` resolves the
    absolute grid index when no view shows an end of the pattern. ``complete_corners``: ChArUco boards also
    get the corners next to markers cut by the image edge, from each board's pose with ``camera``
    (``detect_board(..., camera=...)``).
    """
    out = Path(out)
    require_lpu_camera(camera)
    views = read_views(views_dir)
    start = time.perf_counter()
    result = calibrate_lpu(views, camera, board, grid_shape, axes=axes, hint=hint, nominal=nominal,
                           centring=centring, complete_corners=complete_corners)  # fmt: skip
    warnings: list[str] = []
    board_views: list[BoardView] = []
    if joint:
        board_views, skipped = _intrinsics_board_views(
            camera_views or (), board, camera, complete_corners=complete_corners
        )
        warnings += [f"intrinsics view left out: {s}" for s in skipped]
    refined = refine_rig(
        result, camera, board_views, joint=joint, camera_refinement=camera_refinement, fix_k3=fix_k3
    )
    warnings += list(refined.warnings)
    joint_result, uncertainty, choice = refined.joint, refined.uncertainty, refined.camera_choice
    rig, rig_lines = refined.rig, refined.rig_beam_lines
    seconds = time.perf_counter() - start
    record = provenance(extra={"calibration": {"views": [v.name for v in result.views], "seconds": seconds}})
    folder = Path(report) if report is not None else default_report_dir(out)
    lines_path = out.with_name(out.stem + "-beam-lines.json")
    summary = result.summary() | {"seconds": seconds, "out": str(out), "beam_lines": str(lines_path),
                                  "report": str(folder / "report.md"), "warnings": warnings}  # fmt: skip
    if joint_result is not None:
        summary["joint"] = joint_result.summary()
    summary["free_intrinsics"] = list(refined.free_intrinsics)
    if choice is not None:
        summary["camera_choice"] = choice.summary()
    if uncertainty is not None:
        summary["uncertainty"] = uncertainty.as_dict()
    calibration_block = {"index": summary.get("grid_index"), "joint": summary.get("joint"),
                         "free_intrinsics": summary["free_intrinsics"],
                         "camera_choice": summary.get("camera_choice"), "warnings": warnings}  # fmt: skip
    _write_json(
        out,
        rig_document(rig, provenance_record=record, uncertainty=uncertainty, calibration=calibration_block),
    )
    _write_json(lines_path, rig_document(rig_lines, provenance_record=record, calibration=calibration_block))
    hle_error = None
    hle_dir = Path(hle) if hle is not None else None
    if hle_dir is not None:
        try:
            write_hle_pair(rig, hle_dir / "camera_calibration.json", hle_dir / "laser_calibration.json")
        except ValueError as error:  # e.g. a symmetric centring: the rest is written
            hle_error = f"HLE pair not written: {error}"
    laser_report(
        folder, result, summary, joint=joint_result, uncertainty=uncertainty, warnings=warnings, choice=choice
    )
    return LaserRun(result=result, summary=summary, n_views=len(views), out=out, beam_lines=lines_path,
                    report=folder / "report.md", seconds=seconds, hle=hle_dir if hle_error is None else None,
                    hle_error=hle_error, warnings=tuple(warnings), joint=joint_result,
                    uncertainty=uncertainty, camera_choice=choice)  # fmt: skip


def laser_report(folder: str | Path, result: LaserCalibration, summary: dict[str, Any], *,
                 joint: JointCalibration | None = None, uncertainty: RigUncertainty | None = None,
                 warnings: Sequence[str] = (), choice: CameraChoice | None = None) -> None:  # fmt: skip
    """Write ``report.md``, ``laser.png`` (beam residuals, dot coverage, per-view RMS) and
    ``summary.json``."""
    folder = Path(folder)
    lines = _laser_report_lines(
        folder, result, summary, joint=joint, uncertainty=uncertainty, warnings=warnings, choice=choice
    )
    with atomic_write(folder / "report.md") as handle:
        handle.write("\n".join(lines))
    write_json(folder / "summary.json", summary)


def _laser_report_lines(folder: Path, result: LaserCalibration, summary: dict[str, Any], *,
                        joint: JointCalibration | None, uncertainty: RigUncertainty | None,
                        warnings: Sequence[str], choice: CameraChoice | None,
                        level: str = "#") -> list[str]:  # fmt: skip
    """Draw ``laser.png`` into ``folder``; the report's Markdown lines (headings at ``level``)."""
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
    atomic_path(folder / "laser.png", lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    p = result.parametric
    lines = [
        f"{level} Camera–LPU calibration", "",
        f"- views used: {len(result.views)}; rejected: {result.rejected_views or 'none'}",
        f"- origin: {np.round(p.projector.origin_mm, 5).tolist()} mm (std "
        f"{np.round(p.std_origin_mm, 5).tolist()})",
        f"- α: {p.projector.beam_spacing_rad:.8f} rad (std {p.std_beam_spacing_rad:.2e}); centring "
        f"{p.projector.centring}; mirrored {p.projector.mirrored}",
        f"- rotation std (rad, about camera x, y, z): {np.round(p.std_rotation_rad, 8).tolist()}",
        f"- point-to-ray RMS {p.rms_mm:.5f} mm over {p.n_points} hits ({p.n_outliers} outliers dropped); per "
        f"beam median {summary['beam_rms_mm_median']:.5f}, max {summary['beam_rms_mm_max']:.5f} mm",
        f"- free lines: {summary['beams_fitted']} of {summary['beams']} beams fitted; origin spread RMS "
        f"{summary['origin_spread_mm_rms']:.4f} mm, max {summary['origin_spread_mm_max']:.4f} mm", "",
        "| view | depth mm | board RMS px | dots used | grid index of lattice (0,0) |",
        "|---|---|---|---|---|",
    ]  # fmt: skip
    for view, index, offset in zip(result.views, result.beam_index, result.offsets):
        lines.append(
            f"| {view.name} | {view.depth_mm:.2f} | {view.reprojection_rms_px:.4f} | "
            f"{int((index >= 0).sum())} | {offset} |"
        )
    if result.index is not None:
        lines += ["", f"{level}# Grid index", "", f"- {result.index.detail}"]
    if joint is not None:
        c, s = joint.camera, joint.std_intrinsics
        q = joint.projector
        moved = ", ".join(joint.free_intrinsics) if joint.free_intrinsics else "none (the camera as given)"
        lines += ["", f"{level}# Joint refinement (camera, every board pose, LPU, dots)", "",
                  f"- camera parameters refined: {moved}"
                  + (f"; {choice.detail}" if choice is not None else ""),
                  f"- {len(joint.board_views)} board views, {joint.n_corners} corners "
                  f"({joint.n_corner_outliers} outliers), {joint.n_dots} dots ({joint.n_dot_outliers} "
                  f"outliers); noise σ corner {joint.sigma_corner_px:.3f} px (intrinsics views) / "
                  f"{joint.sigma_laser_corner_px:.3f} px (laser views), σ dot {joint.sigma_dot_px:.3f} px",
                  f"- fx {c.fx_px:.3f} ± {s[0]:.3f}, fy {c.fy_px:.3f} ± {s[1]:.3f}, cx {c.cx_px:.3f} ± "
                  f"{s[2]:.3f}, cy {c.cy_px:.3f} ± {s[3]:.3f} px",
                  f"- distortion {np.round(c.distortion, 5).tolist()} ± {np.round(s[4:], 5).tolist()}",
                  f"- origin {np.round(q.origin_mm, 4).tolist()} mm ± "
                  f"{np.round(joint.std_lpu[:3], 4).tolist()}; α {q.beam_spacing_rad:.7f} ± "
                  f"{joint.std_lpu[6]:.1e} rad"]  # fmt: skip
    if uncertainty is not None:
        u = uncertainty
        lines += ["", f"{level}# Uncertainty (1 σ, from the joint covariance)", "",
                  f"- frame: fx ± {u.std_fx_px:.3f}, fy ± {u.std_fy_px:.3f}, cx ± {u.std_cx_px:.3f}, cy ± "
                  f"{u.std_cy_px:.3f} px",
                  f"- beam direction std: median {np.nanmedian(u.beam_direction_std_deg):.4f}°, max "
                  f"{np.nanmax(u.beam_direction_std_deg):.4f}°; origin std {u.beam_origin_std_mm:.4f} mm", "",
                  "| depth mm | dots | expected triangulation RMS mm | after a rigid fit mm |",
                  "|---|---|---|---|"]  # fmt: skip
        for z, n, a, r in zip(u.depths_mm, u.n_beams, u.triangulation_mm, u.triangulation_rigid_mm):
            lines.append(f"| {z:.1f} | {n} | {a:.4f} | {r:.4f} |")
    if choice is not None:
        lines += ["", f"{level}# Camera parameters from the laser views (no intrinsics views)", "",
                  f"Each candidate is fitted on the laser views without one fold of {choice.folds} and "
                  "scored on the views held out (corners and dots in units of their noise); a group is "
                  f"freed only if it lowers the score by {choice.margin:.0%}.", "",
                  "| candidate | held-out score | dot RMS px | corner RMS px |",
                  "|---|---|---|---|"]  # fmt: skip
        for cand, score, dot, corner in zip(
            choice.candidates, choice.held_out, choice.held_out_dot_rms_px, choice.held_out_corner_rms_px
        ):
            lines.append(f"| {cand} | {score:.4f} | {dot:.4f} | {corner:.4f} |")
        lines += ["", f"Chosen: {'+'.join(choice.groups) if choice.groups else 'none'} — {choice.detail}."]
    if warnings:
        lines += ["", f"{level}# Warnings", ""] + [f"- {w}" for w in warnings]
    lines += ["", "![beam residuals, dot coverage, per-view RMS](laser.png)", ""]
    return lines


# ------------------------------------------------------------------------------------------------ rig


@dataclass(frozen=True)
class RigRun:
    """What :func:`calibrate_rig_files` did. ``hle_error`` says why the HLE pair was not written (the rest
    was); ``warnings`` are for the user."""

    result: RigCalibration
    summary: dict[str, Any]
    n_camera_views: int
    n_laser_views: int
    out: Path
    beam_lines: Path
    report: Path
    seconds: float
    hle: Path | None = None
    hle_error: str | None = None
    warnings: tuple[str, ...] = ()


def calibrate_rig_files(
    camera_views: Sequence[str | Path],
    laser_views_dir: str | Path,
    *,
    board: BoardSpec,
    grid_shape: tuple[int, int],
    out: str | Path,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    fix_k3: bool = False,
    joint: bool = True,
    hle: str | Path | None = None,
    report: str | Path | None = None,
    complete_corners: bool = True,
    progress: Callable[[int, int], None] | None = None,
    model: str = "opencv5",
) -> RigRun:
    """Calibrate the whole rig from files: the camera from the intrinsics views ``camera_views`` (image files
    or folders), the LPU from the folder of laser views (:func:`read_views`), then both jointly
    (:func:`~vocalgrid.toolkit.calibration.rig.calibrate_rig`). Writes one rig JSON (camera + parametric LPU,
    with the ``uncertainty`` and ``calibration`` blocks), ``OUT-beam-lines.json`` (free lines), optionally the
    HLE pair into ``hle``, and one report folder (``report.md`` with the camera, the LPU, the joint refinement
    and the uncertainty table; ``camera.png``, ``laser.png``, ``summary.json``). ``model``: the camera's
    distortion model (see :func:`~vocalgrid.toolkit.calibration.rig.calibrate_rig`)."""
    out = Path(out)
    paths = image_files(camera_views)
    if not paths:
        raise ValueError(f"no intrinsics views (images) in {', '.join(map(str, camera_views))}")
    start = time.perf_counter()
    images = [read_gray(p) for p in paths]
    views = read_views(laser_views_dir)
    result = calibrate_rig(images, views, board, grid_shape, camera_names=[p.name for p in paths], axes=axes,
                           hint=hint, nominal=nominal, centring=centring, fix_k3=fix_k3,
                           complete_corners=complete_corners, joint=joint, progress=progress,
                           model=model)  # fmt: skip
    seconds = time.perf_counter() - start
    warnings = list(result.warnings)
    folder = Path(report) if report is not None else default_report_dir(out)
    lines_path = out.with_name(out.stem + "-beam-lines.json")
    summary = result.summary() | {"seconds": seconds, "out": str(out), "beam_lines": str(lines_path),
                                  "report": str(folder / "report.md"), "camera_views": len(paths),
                                  "laser_views": len(views), "warnings": warnings}  # fmt: skip
    record = provenance(extra={"calibration": {"camera_views": [p.name for p in paths],
                                               "views": [v.name for v in result.laser.views],
                                               "seconds": seconds}})  # fmt: skip
    calibration_block = {"index": summary.get("grid_index"), "camera": summary.get("camera_calibration"),
                         "joint": summary.get("joint"), "free_intrinsics": summary["free_intrinsics"],
                         "warnings": warnings}  # fmt: skip
    _write_json(
        out,
        rig_document(
            result.rig,
            provenance_record=record,
            uncertainty=result.uncertainty,
            calibration=calibration_block,
        ),
    )
    _write_json(
        lines_path,
        rig_document(result.rig_beam_lines, provenance_record=record, calibration=calibration_block),
    )
    hle_error = None
    hle_dir = Path(hle) if hle is not None else None
    if hle_dir is not None:
        try:
            write_hle_pair(
                result.rig, hle_dir / "camera_calibration.json", hle_dir / "laser_calibration.json"
            )
        except ValueError as error:
            hle_error = f"HLE pair not written: {error}"
    rig_report(folder, result, summary)
    return RigRun(result=result, summary=summary, n_camera_views=len(paths), n_laser_views=len(views),
                  out=out, beam_lines=lines_path, report=folder / "report.md", seconds=seconds,
                  hle=hle_dir if hle_error is None else None, hle_error=hle_error,
                  warnings=tuple(warnings))  # fmt: skip


def rig_report(folder: str | Path, result: RigCalibration, summary: dict[str, Any]) -> None:
    """Write one report for the whole rig: ``report.md`` (camera, LPU, joint refinement, uncertainty table),
    ``camera.png``, ``laser.png`` and ``summary.json``."""
    folder = Path(folder)
    lines = ["# Rig calibration", "",
             "- rig: camera from "
             f"{int(result.camera_calibration.kept.sum()) if result.camera_calibration is not None else 0} "
             f"intrinsics views, LPU from {len(result.laser.views)} laser views; camera parameters refined "
             f"jointly: {', '.join(result.free_intrinsics) or 'none'}", ""]  # fmt: skip
    if result.camera_calibration is not None:
        lines += _camera_report_lines(folder, result.camera_calibration, level="##")
    lines += _laser_report_lines(folder, result.laser, summary, joint=result.joint,
                                 uncertainty=result.uncertainty,
                                 warnings=[w for w in result.warnings if result.camera_calibration is None
                                           or w not in result.camera_calibration.warnings],
                                 choice=result.camera_choice, level="##")  # fmt: skip
    with atomic_write(folder / "report.md") as handle:
        handle.write("\n".join(lines))
    write_json(folder / "summary.json", summary)


# ------------------------------------------------------------------------------------------------ simulate


@dataclass(frozen=True)
class SimulationRun:
    """What :func:`simulate_calibration_files` wrote, and the calibration commands' arguments that fit it."""

    spec: Any
    files: CalibrationSimResult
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
    :func:`vocalgrid.simulator.calibration.simulate_calibration`). The spec, the overrides and ``out`` are
    checked before anything is rendered or written; ``progress(done, total)`` follows each rendered view."""
    from vocalgrid.datasets.rig_files import PRESET_PREFIX
    from vocalgrid.simulator.calibration import (
        load_calibration_spec,
        resolve_calibration_spec_argument,
        simulate_calibration,
    )
    from vocalgrid.simulator.spec import load_spec_rig, spec_rig_argument

    overrides = {
        k: v
        for k, v in (("laser_views", laser_views), ("camera_views", camera_views), ("seed", seed))
        if v is not None
    }
    resolved = load_calibration_spec(spec, **overrides)  # a Path stays a path (str() would drop a leading ./)
    kind, spec_path = resolve_calibration_spec_argument(spec)
    rig_path = spec_rig_argument(resolved.rig)
    inputs = [("the calibration spec", spec_path if kind == "file" else None),
              ("the spec's rig file", None if str(rig_path).startswith(PRESET_PREFIX) else rig_path)]
    refuse_input_as_output(out, inputs, writes=("camera/*", "views/*", "rig-truth.json", "truth.json"))
    start = time.perf_counter()
    result = simulate_calibration(resolved, out, progress=progress)
    return SimulationRun(
        spec=resolved,
        files=result,
        board_options=tuple(resolved.board_options()),
        grid_shape=load_spec_rig(resolved.rig).grid_shape,
        seconds=time.perf_counter() - start,
        out=Path(out),
    )
