"""``vocalgrid calibrate camera | laser | simulate``: camera intrinsics and camera–LPU calibration from board
views, and simulated calibration recordings with known truth."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from vocalgrid.datasets import atomic_write, load_rig, provenance, read_camera, write_hle_pair, write_rig_json
from vocalgrid.toolkit.calibration import (
    AXES,
    BOARD_KINDS,
    BoardSpec,
    CalibrationError,
    IndexHint,
    LaserView,
    calibrate_camera_from_images,
    calibrate_lpu,
)

from ._common import jsonable, print_json


def _squares(text: str) -> tuple[int, int]:
    try:
        sx, sy = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SXxSY such as 8x6, got {text!r}") from None
    return sx, sy


def _axes(text: str) -> tuple[str, str]:
    parts = tuple(p.strip() for p in text.split(","))
    if len(parts) != 2 or any(p not in AXES for p in parts):
        raise argparse.ArgumentTypeError(f"expected two of {', '.join(AXES)} separated by a comma (e.g. -u,-v), got {text!r}")
    return parts  # type: ignore[return-value]


def _hint(text: str) -> IndexHint:
    try:
        view, uv, xy = text.split(":")
        u, v = (float(p) for p in uv.split(","))
        x, y = (int(p) for p in xy.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected VIEW:U,V:X,Y (e.g. view-000:120.5,300:9,9), got {text!r}") from None
    return IndexHint(view=view, uv_px=(u, v), beam_xy=(x, y))


def add_board_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("board")
    group.add_argument("--board", choices=BOARD_KINDS, required=True, help="ChArUco board or plain checkerboard")
    group.add_argument("--squares", type=_squares, required=True, metavar="SXxSY", help="squares along x by squares along y, e.g. 8x6")
    group.add_argument("--square-mm", type=float, required=True, metavar="S", help="side of a square (mm)")
    group.add_argument("--marker-mm", type=float, metavar="M", help="side of the ArUco markers (mm; ChArUco, default 0.75·S)")
    group.add_argument("--dictionary", default="DICT_4X4_50", help="ArUco dictionary (ChArUco; default DICT_4X4_50)")
    group.add_argument("--legacy-pattern", action="store_true", help="ChArUco board printed by OpenCV < 4.6")


def board_from_args(args: argparse.Namespace) -> BoardSpec:
    return BoardSpec(kind=args.board, squares=args.squares, square_mm=args.square_mm, marker_mm=args.marker_mm,
                     dictionary=args.dictionary, legacy_pattern=args.legacy_pattern)  # fmt: skip


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("calibrate", help="calibrate the camera and the camera–LPU geometry from board views", description=__doc__)
    sub = parser.add_subparsers(dest="calibrate_command", metavar="ACTION", required=True)

    camera = sub.add_parser("camera", help="camera intrinsics and distortion from board images",
                            description="Calibrate K and the 5-coefficient OpenCV distortion from images of a planar board. "
                            "Writes the HLE camera layout (Intrinsic, DistortionCoefficients, ImageSize) that every --camera reads.")  # fmt: skip
    camera.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    add_board_options(camera)
    camera.add_argument("--out", type=Path, required=True, metavar="CAMERA.json")
    camera.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
    camera.add_argument("--report", type=Path, metavar="DIR", help="report folder (default: OUT's name + '-report')")
    camera.add_argument("--json", action="store_true", help="print the summary as JSON")
    camera.set_defaults(run=run_camera)

    laser = sub.add_parser("laser", help="camera–LPU geometry from board views with the laser on",
                           description="Calibrate the LPU from a folder of views of a planar board at several distances and tilts "
                           "with the laser on: each view one image NAME.png, or a pair NAME_board.png + NAME_laser.png.")  # fmt: skip
    laser.add_argument("views", type=Path, metavar="VIEWS_DIR")
    source = laser.add_mutually_exclusive_group(required=True)
    source.add_argument("--camera", type=Path, metavar="CAM", help="camera calibration (HLE JSON, MATLAB, our rig JSON)")
    source.add_argument("--rig", metavar="RIG", help="take the camera of this rig (file or preset)")
    add_board_options(laser)
    laser.add_argument("--grid", type=_squares, required=True, metavar="XxY", help="beams of the LPU, e.g. 18x18")
    laser.add_argument("--axes", type=_axes, default=("-u", "-v"), metavar="DX,DY",
                       help="image directions of +x and +y beam indices (default -u,-v: +x left, +y up, as HLE)")  # fmt: skip
    laser.add_argument("--hint", type=_hint, metavar="VIEW:U,V:X,Y", help="fix the absolute index: the dot nearest (U, V) in VIEW is beam (X, Y)")
    laser.add_argument("--centring", choices=("auto", "hle", "symmetric"), default="auto")
    laser.add_argument("--out", type=Path, required=True, metavar="RIG.json", help="our rig JSON (parametric LPU); the free per-beam lines go to RIG-beam-lines.json")
    laser.add_argument("--hle", type=Path, metavar="DIR", help="also write the HLE pair (camera_calibration.json, laser_calibration.json)")
    laser.add_argument("--report", type=Path, metavar="DIR", help="report folder (default: OUT's name + '-report')")
    laser.add_argument("--json", action="store_true", help="print the summary as JSON")
    laser.set_defaults(run=run_laser)

    simulate = sub.add_parser("simulate", help="render a simulated calibration recording with known truth",
                              description="Render board views (intrinsics) and laser views of a calibration preset or TOML file, "
                              "with the true rig, into OUT (camera/, views/, rig-truth.json, truth.json).")  # fmt: skip
    simulate.add_argument("spec", metavar="PRESET_OR_TOML", help="calibration preset (calib-hle) or a TOML file of CalibrationSimSpec fields")
    simulate.add_argument("--out", type=Path, required=True, metavar="DIR")
    simulate.add_argument("--laser-views", type=int, metavar="N", help="override the number of laser views")
    simulate.add_argument("--camera-views", type=int, metavar="N", help="override the number of intrinsics views")
    simulate.add_argument("--seed", type=int, help="override the seed")
    simulate.set_defaults(run=run_simulate)


# ------------------------------------------------------------------------------------------------ camera


def _read_gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return image


def _report_dir(args: argparse.Namespace) -> Path:
    return args.report if args.report is not None else args.out.with_name(args.out.stem + "-report")


def run_camera(args: argparse.Namespace) -> int:
    board = board_from_args(args)
    print(f"calibrate camera: {len(args.images)} images, {board.kind} {board.squares[0]}x{board.squares[1]} squares of {board.square_mm:g} mm", file=sys.stderr)
    start = time.perf_counter()
    images = [_read_gray(p) for p in args.images]
    result = calibrate_camera_from_images(images, board, names=[p.name for p in args.images], fix_k3=args.fix_k3)
    seconds = time.perf_counter() - start
    cam = result.camera
    document = {
        "Intrinsic": cam.K.tolist(),
        "DistortionCoefficients": list(cam.distortion),
        "ImageSize": list(cam.image_size_px),
    }
    with atomic_write(args.out) as handle:
        json.dump(document, handle, indent=2)
    report = _report_dir(args)
    summary = result.summary() | {"seconds": seconds, "out": str(args.out), "report": str(report / "report.md")}
    _camera_report(report, result, summary)
    if args.json:
        print_json(summary)
    else:
        print(f"fx {cam.fx_px:.3f} ± {result.std_intrinsics[0]:.3f}  fy {cam.fy_px:.3f} ± {result.std_intrinsics[1]:.3f}  "
              f"cx {cam.cx_px:.3f} ± {result.std_intrinsics[2]:.3f}  cy {cam.cy_px:.3f} ± {result.std_intrinsics[3]:.3f} px")  # fmt: skip
        print("distortion k1 k2 p1 p2 k3: " + " ".join(f"{v:.5f}" for v in cam.distortion))
        print(f"reprojection RMS {result.rms_px:.3f} px over {int(result.kept.sum())} of {len(result.kept)} views"
              + (f" (rejected: {', '.join(summary['rejected'])})" if summary["rejected"] else ""))  # fmt: skip
        print(f"image coverage {summary['coverage_fraction']:.0%} of 16-px cells; {seconds:.2f} s")
        print(f"wrote {args.out}, {report / 'report.md'}")
    return 0


def _camera_report(folder: Path, result, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    (folder / "summary.json").write_text(json.dumps(jsonable(summary), indent=2), encoding="utf-8")


# ------------------------------------------------------------------------------------------------ laser


def read_views(folder: Path) -> list[LaserView]:
    """The views of a folder: ``NAME_board.png`` + ``NAME_laser.png`` pairs, or single ``NAME.png`` images."""
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of views")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".tif", ".tiff", ".bmp", ".jpg"))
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
            views.append(LaserView(name=stem[:-6], board_image=_read_gray(path), laser_image=_read_gray(laser)))
        else:
            views.append(LaserView(name=stem, board_image=_read_gray(path)))
    return views


def run_laser(args: argparse.Namespace) -> int:
    board = board_from_args(args)
    camera = read_camera(args.camera) if args.camera is not None else load_rig(args.rig).camera
    views = read_views(args.views)
    print(f"calibrate laser: {len(views)} views in {args.views}, grid {args.grid[0]}x{args.grid[1]}, {board.kind} board", file=sys.stderr)
    start = time.perf_counter()
    result = calibrate_lpu(views, camera, board, args.grid, axes=args.axes, hint=args.hint, centring=args.centring)
    seconds = time.perf_counter() - start
    record = provenance(extra={"calibration": {"views": [v.name for v in result.views], "seconds": seconds}})
    write_rig_json(result.rig, args.out, provenance_record=record)
    lines_path = args.out.with_name(args.out.stem + "-beam-lines.json")
    write_rig_json(result.rig_beam_lines, lines_path, provenance_record=record)
    hle_error = None
    if args.hle is not None:
        try:
            write_hle_pair(result.rig, args.hle / "camera_calibration.json", args.hle / "laser_calibration.json")
        except ValueError as error:  # e.g. a symmetric centring: the rest is written, the run still fails
            hle_error = f"HLE pair not written: {error}"
    report = _report_dir(args)
    summary = result.summary() | {"seconds": seconds, "out": str(args.out), "beam_lines": str(lines_path), "report": str(report / "report.md")}
    _laser_report(report, result, summary)
    if args.json:
        print_json(summary)
    else:
        p = result.parametric
        print(f"views used {len(result.views)} of {len(views)}" + (f"; rejected: {result.rejected_views}" if result.rejected_views else ""))
        print(f"origin {np.round(p.projector.origin_mm, 4).tolist()} mm ± {np.round(p.std_origin_mm, 4).tolist()}")
        print(f"alpha {math.degrees(p.projector.beam_spacing_rad):.5f}° ± {math.degrees(p.std_beam_spacing_rad):.5f}°, centring {p.projector.centring}, "
              f"central axis {np.round(p.projector.central_axis, 5).tolist()}")  # fmt: skip
        print(f"point-to-ray RMS {p.rms_mm:.4f} mm (per beam median {summary['beam_rms_mm_median']:.4f}, max {summary['beam_rms_mm_max']:.4f}); "
              f"origin spread of the free lines RMS {summary['origin_spread_mm_rms']:.3f} mm")  # fmt: skip
        rms = [v.reprojection_rms_px for v in result.views]
        print(f"board reprojection RMS per view: median {np.median(rms):.3f}, max {np.max(rms):.3f} px; {seconds:.2f} s")
        print(f"wrote {args.out}, {lines_path}" + (f", {args.hle}/" if args.hle and not hle_error else "") + f", {report / 'report.md'}")
    if hle_error:
        print(f"vocalgrid calibrate: error: {hle_error}", file=sys.stderr)
        return 2
    return 0


def _laser_report(folder: Path, result, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    (folder / "summary.json").write_text(json.dumps(jsonable(summary), indent=2), encoding="utf-8")


# ------------------------------------------------------------------------------------------------ simulate


def run_simulate(args: argparse.Namespace) -> int:
    from vocalgrid.simulator.calibration import load_calibration_spec, simulate_calibration

    overrides = {k: v for k, v in (("laser_views", args.laser_views), ("camera_views", args.camera_views), ("seed", args.seed)) if v is not None}
    spec = load_calibration_spec(args.spec, **overrides)
    print(f"simulate calibration {spec.name}: {spec.camera_views} camera views, {spec.laser_views} laser views → {args.out}", file=sys.stderr)
    start = time.perf_counter()
    result = simulate_calibration(spec, args.out)
    board = " ".join(spec.board_options())
    sx, sy = load_rig(spec.rig).grid_shape
    print(f"wrote {len(result.camera_images)} camera images, {len(result.laser_views)} laser views, {result.truth_rig}, {result.truth} "
          f"in {time.perf_counter() - start:.1f} s")  # fmt: skip
    print("next:")
    print(f"  vocalgrid calibrate camera {args.out}/camera/*.png {board} --out {args.out}/camera.json")
    print(f"  vocalgrid calibrate laser {args.out}/views --camera {args.out}/camera.json {board} --grid {sx}x{sy} --out {args.out}/rig.json")
    print(f"  vocalgrid evaluate calibration --estimated {args.out}/rig.json --truth {result.truth_rig}")
    return 0
