"""``vocalgrid calibrate rig | camera | laser | simulate``: the whole rig (camera intrinsics, camera–LPU
geometry and their joint refinement) or either half from board views, and simulated calibration recordings
with known truth."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from vocalgrid.datasets import load_rig, read_camera
from vocalgrid.datasets.files import refuse_input_as_output
from vocalgrid.toolkit.calibration import AXES, BOARD_KINDS, BoardSpec, IndexHint
from vocalgrid.toolkit.calibration.intrinsics import AUTO_MARGIN, CAMERA_MODELS
from vocalgrid.toolkit.calibration.rig import CAMERA_REFINEMENTS, LPU_CAMERA_MODELS
from vocalgrid.workflows.calibrate import (
    IMAGE_SUFFIXES,
    calibrate_camera_files,
    calibrate_laser_files,
    calibrate_rig_files,
    default_report_dir,
    simulate_calibration_files,
)

from ._common import print_json, rig_input_files

#: What the report folder of ``calibrate camera`` / ``calibrate laser`` holds.
_REPORT_FILES = {
    "camera": ("report.md", "camera.png", "summary.json"),
    "laser": ("report.md", "laser.png", "summary.json"),
    "rig": ("report.md", "camera.png", "laser.png", "summary.json"),
}


def _squares(text: str) -> tuple[int, int]:
    try:
        sx, sy = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SXxSY such as 8x6, got {text!r}") from None
    return sx, sy


def _axes(text: str) -> tuple[str, str]:
    parts = tuple(p.strip() for p in text.split(","))
    if len(parts) != 2 or any(p not in AXES for p in parts):
        raise argparse.ArgumentTypeError(
            f"expected two of {', '.join(AXES)} separated by a comma (e.g. -u,-v), got {text!r}"
        )
    return parts  # type: ignore[return-value]


def _hint(text: str) -> IndexHint:
    try:
        view, uv, xy = text.split(":")
        u, v = (float(p) for p in uv.split(","))
        x, y = (int(p) for p in xy.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected VIEW:U,V:X,Y (e.g. view-000:120.5,300:9,9), got {text!r}"
        ) from None
    return IndexHint(view=view, uv_px=(u, v), beam_xy=(x, y))


def add_board_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("board")
    group.add_argument(
        "--board", choices=BOARD_KINDS, required=True, help="ChArUco board or plain checkerboard"
    )
    group.add_argument(
        "--squares",
        type=_squares,
        required=True,
        metavar="SXxSY",
        help="squares along x by squares along y, e.g. 8x6",
    )
    group.add_argument("--square-mm", type=float, required=True, metavar="S", help="side of a square (mm)")
    group.add_argument(
        "--marker-mm", type=float, metavar="M", help="side of the ArUco markers (mm; ChArUco, default 0.75·S)"
    )
    group.add_argument(
        "--dictionary", default="DICT_4X4_50", help="ArUco dictionary (ChArUco; default DICT_4X4_50)"
    )
    group.add_argument("--legacy-pattern", action="store_true", help="ChArUco board printed by OpenCV < 4.6")


def add_lpu_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--grid", type=_squares, required=True, metavar="XxY", help="beams of the LPU, e.g. 18x18"
    )
    parser.add_argument("--axes", type=_axes, default=("-u", "-v"), metavar="DX,DY",
                        help="image directions of +x and +y beam indices (default -u,-v: +x left, +y up, as "
                        "HLE)")  # fmt: skip
    parser.add_argument(
        "--hint",
        type=_hint,
        metavar="VIEW:U,V:X,Y",
        help="fix the absolute index: the dot nearest (U, V) in VIEW is beam (X, Y)",
    )
    parser.add_argument("--nominal", metavar="RIG", help="nominal rig (file or preset, e.g. hle): when no "
                        "view shows an end of the dot pattern, the grid offset whose beams are nearest the "
                        "nominal ones is taken (the report gives the margin)")  # fmt: skip
    parser.add_argument("--centring", choices=("auto", "hle", "symmetric"), default="auto")


def board_from_args(args: argparse.Namespace) -> BoardSpec:
    return BoardSpec(kind=args.board, squares=args.squares, square_mm=args.square_mm,
                     marker_mm=args.marker_mm, dictionary=args.dictionary,
                     legacy_pattern=args.legacy_pattern)  # fmt: skip


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "calibrate",
        help="calibrate the camera and the camera–LPU geometry from board views",
        description=__doc__,
    )
    sub = parser.add_subparsers(dest="calibrate_command", metavar="ACTION", required=True)

    rig = sub.add_parser("rig", help="the whole rig: camera intrinsics, LPU and their joint refinement, one "
                         "rig file",
                         description="Calibrate the whole rig from two sets of board views: the intrinsics "
                         "views (board only) and the laser views (a folder of NAME.png or NAME_board.png + "
                         "NAME_laser.png pairs, the board at several distances and tilts with the laser on). "
                         "Runs the camera calibration, the LPU calibration and the joint refinement of "
                         "camera, every board pose and the LPU; writes one rig JSON (with its uncertainty) "
                         "and one report.")  # fmt: skip
    rig.add_argument(
        "--camera-views",
        nargs="+",
        type=Path,
        required=True,
        metavar="IMAGE",
        help="the intrinsics views (images or folders)",
    )
    rig.add_argument(
        "--laser-views", type=Path, required=True, metavar="DIR", help="the folder of laser views"
    )
    add_board_options(rig)
    add_lpu_options(rig)
    rig.add_argument("--model", choices=(*LPU_CAMERA_MODELS, "auto"), default="opencv5",
                     help="the camera's distortion model: opencv5 (default; k1 k2 p1 p2 k3), opencv8 "
                     "(OpenCV's rational model) or auto (whichever of the two has the lower held-out "
                     f"reprojection error, the simpler unless the other is {100 * AUTO_MARGIN:g} %% lower); "
                     "the joint refinement models opencv5 only")  # fmt: skip
    rig.add_argument(
        "--no-joint",
        action="store_true",
        help="skip the joint refinement (the camera of the intrinsics views, the LPU fitted to it)",
    )
    rig.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
    rig.add_argument(
        "--plain-corners", action="store_true", help="ChArUco: only the corners OpenCV's interpolation finds"
    )
    rig.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="RIG.json",
        help="our rig JSON (camera + parametric LPU); the free per-beam lines go to RIG-beam-lines.json",
    )
    rig.add_argument(
        "--hle",
        type=Path,
        metavar="DIR",
        help="also write the HLE pair (camera_calibration.json, laser_calibration.json)",
    )
    rig.add_argument(
        "--report", type=Path, metavar="DIR", help="report folder (default: OUT's name + '-report')"
    )
    rig.add_argument("--json", action="store_true", help="print the summary as JSON")
    rig.set_defaults(run=run_rig)

    camera = sub.add_parser("camera", help="camera intrinsics and distortion from board images",
                            description="Calibrate K and an OpenCV distortion model from images of a planar "
                            "board. Writes the HLE camera layout (Intrinsic, DistortionCoefficients, "
                            "ImageSize) for the 5-coefficient model, our vocalgrid.camera JSON for the "
                            "others (the HLE layout holds only the 5 coefficients); every --camera reads "
                            "both.")  # fmt: skip
    camera.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    add_board_options(camera)
    camera.add_argument("--out", type=Path, required=True, metavar="CAMERA.json")
    camera.add_argument("--fix-k3", action="store_true", help="keep k3 = 0 (fisheye: k4 = 0)")
    camera.add_argument("--model", choices=CAMERA_MODELS, default="opencv5",
                        help="distortion model: opencv5 (default; k1 k2 p1 p2 k3, what HLE files hold), "
                        "opencv8 (OpenCV's rational model, k1 … k6, p1, p2), fisheye (OpenCV's cv2.fisheye "
                        "equidistant model, k1 … k4), or auto: each model is fitted on all folds of the "
                        "views but one and scored by the reprojection RMS of the views left out; opencv5 is "
                        "kept unless fisheye, then opencv8, lowers that held-out RMS by at least "
                        f"{100 * AUTO_MARGIN:g} %% (every score is printed)")  # fmt: skip
    camera.add_argument(
        "--plain-corners",
        action="store_true",
        help="ChArUco: only the corners OpenCV's interpolation finds (by default the "
        "corners next to markers cut by the image edge are added from each view's board pose after a first "
        "calibration)",
    )
    camera.add_argument(
        "--report", type=Path, metavar="DIR", help="report folder (default: OUT's name + '-report')"
    )
    camera.add_argument("--json", action="store_true", help="print the summary as JSON")
    camera.set_defaults(run=run_camera)

    laser = sub.add_parser("laser", help="camera–LPU geometry from board views with the laser on",
                           description="Calibrate the LPU from a folder of views of a planar board at "
                           "several distances and tilts with the laser on: each view one image NAME.png, or "
                           "a pair NAME_board.png + NAME_laser.png.")  # fmt: skip
    laser.add_argument("views", type=Path, metavar="VIEWS_DIR")
    source = laser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--camera", type=Path, metavar="CAM", help="camera calibration (HLE JSON, MATLAB, our rig JSON)"
    )
    source.add_argument("--rig", metavar="RIG", help="take the camera of this rig (file or preset)")
    add_board_options(laser)
    add_lpu_options(laser)
    laser.add_argument("--camera-views", nargs="+", type=Path, metavar="IMAGE", help="the intrinsics views "
                       "(images or folders) for the joint refinement of camera, board poses and LPU (without "
                       "them the distortion is held)")  # fmt: skip
    laser.add_argument("--camera-refinement", choices=CAMERA_REFINEMENTS, default="auto",
                       help="without --camera-views: auto (default) frees only those of fx, fy and cx, cy "
                       "that lower the held-out error of the laser views by a margin (reported); keep holds "
                       "the camera as given; all frees fx, fy, cx, cy")  # fmt: skip
    laser.add_argument(
        "--no-joint", action="store_true", help="skip the joint refinement (camera kept as given)"
    )
    laser.add_argument("--fix-k3", action="store_true", help="keep k3 in the joint refinement")
    laser.add_argument(
        "--plain-corners",
        action="store_true",
        help="ChArUco: only the corners OpenCV's interpolation finds (by default the "
        "corners next to markers cut by the image edge are added from each board's pose with the given "
        "camera)",
    )
    laser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="RIG.json",
        help="our rig JSON (parametric LPU); the free per-beam lines go to RIG-beam-lines.json",
    )
    laser.add_argument(
        "--hle",
        type=Path,
        metavar="DIR",
        help="also write the HLE pair (camera_calibration.json, laser_calibration.json)",
    )
    laser.add_argument(
        "--report", type=Path, metavar="DIR", help="report folder (default: OUT's name + '-report')"
    )
    laser.add_argument("--json", action="store_true", help="print the summary as JSON")
    laser.set_defaults(run=run_laser)

    simulate = sub.add_parser("simulate", help="render a simulated calibration recording with known truth",
                              description="Render board views (intrinsics) and laser views of a calibration "
                              "preset or TOML file, with the true rig, into OUT (camera/, views/, "
                              "rig-truth.json, truth.json).")  # fmt: skip
    simulate.add_argument(
        "spec",
        metavar="PRESET_OR_TOML",
        help="calibration preset (calib-hle; preset:calib-hle is always the preset) or a TOML file "
        "of CalibrationSimSpec fields (a path with a suffix or separator, e.g. ./calib.toml)",
    )
    simulate.add_argument("--out", type=Path, required=True, metavar="DIR")
    simulate.add_argument("--laser-views", type=int, metavar="N", help="override the number of laser views")
    simulate.add_argument(
        "--camera-views", type=int, metavar="N", help="override the number of intrinsics views"
    )
    simulate.add_argument("--seed", type=int, help="override the seed")
    simulate.set_defaults(run=run_simulate)


def _images_in(paths: list[Path], what: str) -> list[tuple[str, Path]]:
    """``paths`` (image files and folders) and the images in those folders, as inputs for
    refuse_input_as_output."""
    found = []
    for path in paths:
        if path.is_dir():
            found.append((f"the folder of {what}s", path))
            found += [(f"an {what}", p) for p in sorted(path.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
        else:
            found.append((f"an {what}", path))
    return found


def _refuse_inputs_as_outputs(args: argparse.Namespace, inputs: list[tuple[str, Path]], kind: str) -> None:
    """Every output of ``calibrate camera`` / ``laser`` (--out, the beam-lines file, --hle, --report) against
    ``inputs``."""
    refuse_input_as_output(args.out, inputs)
    if kind in ("laser", "rig"):
        refuse_input_as_output(args.out.with_name(args.out.stem + "-beam-lines.json"), inputs)
        if args.hle is not None:
            refuse_input_as_output(
                args.hle, inputs, option="--hle", writes=("camera_calibration.json", "laser_calibration.json")
            )
    report = args.report if args.report is not None else default_report_dir(args.out)
    refuse_input_as_output(
        report, inputs, option="--report" if args.report is not None else "--out", writes=_REPORT_FILES[kind]
    )


# ------------------------------------------------------------------------------------------------ camera


def run_camera(args: argparse.Namespace) -> int:
    _refuse_inputs_as_outputs(args, _images_in(args.images, "input image"), "camera")
    board = board_from_args(args)
    print(
        f"calibrate camera: {len(args.images)} images, {board.kind} {board.squares[0]}x{board.squares[1]} "
        f"squares of {board.square_mm:g} mm",
        file=sys.stderr,
    )
    run = calibrate_camera_files(args.images, board, out=args.out, report=args.report, fix_k3=args.fix_k3,
                                 complete_corners=not args.plain_corners, model=args.model)  # fmt: skip
    for warning in run.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    result, summary = run.result, run.summary
    if args.json:
        print_json(summary)
        return 0
    cam = result.camera
    print(f"fx {cam.fx_px:.3f} ± {result.std_intrinsics[0]:.3f}  fy {cam.fy_px:.3f} ± "
          f"{result.std_intrinsics[1]:.3f}  cx {cam.cx_px:.3f} ± {result.std_intrinsics[2]:.3f}  cy "
          f"{cam.cy_px:.3f} ± {result.std_intrinsics[3]:.3f} px")  # fmt: skip
    if result.model_choice is not None:
        print(f"model {result.model_choice.detail}")
    print(
        f"distortion {cam.distortion_model} {' '.join(cam.distortion_names)}: "
        + " ".join(f"{v:.5f}" for v in cam.distortion)
    )
    print(f"reprojection RMS {result.rms_px:.3f} px over {int(result.kept.sum())} of {len(result.kept)} views"
          + (f" (rejected: {', '.join(summary['rejected'])})" if summary["rejected"] else ""))  # fmt: skip
    if summary["corners_added"] or summary["corners_edge_refined"]:
        print(
            f"corners {summary['corners']}: {summary['corners_added']} added from the board poses, "
            f"{summary['corners_edge_refined']} refined along the edges"
        )
    print(f"image coverage {summary['coverage_fraction']:.0%} of 16-px cells; {run.seconds:.2f} s")
    print(f"wrote {run.out}, {run.report}")
    return 0


# ------------------------------------------------------------------------------------------------ laser


def run_laser(args: argparse.Namespace) -> int:
    inputs = [
        *_images_in([args.views], "input laser view"),
        *_images_in(list(args.camera_views or ()), "input intrinsics view"),
        *rig_input_files(args, ("camera", "rig", "nominal")),
    ]
    _refuse_inputs_as_outputs(args, inputs, "laser")
    board = board_from_args(args)
    camera = read_camera(args.camera) if args.camera is not None else load_rig(args.rig).camera
    print(
        f"calibrate laser: views in {args.views}, grid {args.grid[0]}x{args.grid[1]}, {board.kind} board",
        file=sys.stderr,
    )
    nominal = load_rig(args.nominal).projector if args.nominal is not None else None
    run = calibrate_laser_files(args.views, camera=camera, board=board, grid_shape=args.grid, out=args.out,
                                axes=args.axes, hint=args.hint, nominal=nominal, centring=args.centring,
                                camera_views=args.camera_views, joint=not args.no_joint, fix_k3=args.fix_k3,
                                hle=args.hle, report=args.report, complete_corners=not args.plain_corners,
                                camera_refinement=args.camera_refinement)  # fmt: skip
    for warning in run.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    result, summary = run.result, run.summary
    if args.json:
        print_json(summary)
    else:
        p = result.parametric
        print(
            f"views used {len(result.views)} of {run.n_views}"
            + (f"; rejected: {result.rejected_views}" if result.rejected_views else "")
        )
        print(
            f"origin {np.round(p.projector.origin_mm, 4).tolist()} mm ± "
            f"{np.round(p.std_origin_mm, 4).tolist()}"
        )
        print(f"alpha {math.degrees(p.projector.beam_spacing_rad):.5f}° ± "
              f"{math.degrees(p.std_beam_spacing_rad):.5f}°, centring {p.projector.centring}, central axis "
              f"{np.round(p.projector.central_axis, 5).tolist()}")  # fmt: skip
        print(f"point-to-ray RMS {p.rms_mm:.4f} mm (per beam median {summary['beam_rms_mm_median']:.4f}, max "
              f"{summary['beam_rms_mm_max']:.4f}); origin spread of the free lines RMS "
              f"{summary['origin_spread_mm_rms']:.3f} mm")  # fmt: skip
        rms = [v.reprojection_rms_px for v in result.views]
        print(
            f"board reprojection RMS per view: median {np.median(rms):.3f}, max {np.max(rms):.3f} px; "
            f"{run.seconds:.2f} s"
        )
        if result.index is not None:
            print(f"grid index: {result.index.detail}")
        _print_refinement(run.joint, run.uncertainty, run.camera_choice)
        print(f"wrote {run.out}, {run.beam_lines}" + (f", {run.hle}/" if run.hle else "") + f", {run.report}")
    if run.hle_error:
        print(f"vocalgrid calibrate: error: {run.hle_error}", file=sys.stderr)
        return 2
    return 0


def _print_refinement(j, u, choice) -> None:
    """The joint refinement's camera and LPU, the camera-parameter choice and the uncertainty, for people."""
    if choice is not None:
        print(f"camera parameters from the laser views: {choice.detail}")
    if j is not None:
        s = j.std_intrinsics
        q = j.projector
        moved = ", ".join(j.free_intrinsics) if j.free_intrinsics else "none, camera as given"
        print(f"joint refinement (refined: {moved}): fx {j.camera.fx_px:.3f} ± {s[0]:.3f}  fy "
              f"{j.camera.fy_px:.3f} ± {s[1]:.3f}  cx {j.camera.cx_px:.3f} ± {s[2]:.3f}  cy "
              f"{j.camera.cy_px:.3f} ± {s[3]:.3f} px; origin {np.round(q.origin_mm, 4).tolist()} mm; α "
              f"{math.degrees(q.beam_spacing_rad):.5f}°; σ corner {j.sigma_corner_px:.3f} / "
              f"{j.sigma_laser_corner_px:.3f} px (intrinsics / laser views), σ dot {j.sigma_dot_px:.3f} "
              "px")  # fmt: skip
    if u is not None:
        print(f"uncertainty (1 σ): beam direction median {np.nanmedian(u.beam_direction_std_deg):.4f}°, "
              f"origin {u.beam_origin_std_mm:.4f} mm; expected triangulation error "
              + ", ".join(f"{z:.0f} mm: {a:.3f} (rigid {r:.3f})"
                          for z, a, r in zip(u.depths_mm, u.triangulation_mm, u.triangulation_rigid_mm))
              + " mm")  # fmt: skip


# ------------------------------------------------------------------------------------------------ rig


def run_rig(args: argparse.Namespace) -> int:
    inputs = [*_images_in([args.laser_views], "input laser view"),
              *_images_in(list(args.camera_views), "input intrinsics view"),
              *rig_input_files(args, ("nominal",))]  # fmt: skip
    _refuse_inputs_as_outputs(args, inputs, "rig")
    board = board_from_args(args)
    print(f"calibrate rig: intrinsics views {' '.join(map(str, args.camera_views))}, laser views in "
          f"{args.laser_views}, grid {args.grid[0]}x{args.grid[1]}, {board.kind} "
          f"{board.squares[0]}x{board.squares[1]} squares of {board.square_mm:g} mm",
          file=sys.stderr)  # fmt: skip
    nominal = load_rig(args.nominal).projector if args.nominal is not None else None
    run = calibrate_rig_files(args.camera_views, args.laser_views, board=board, grid_shape=args.grid,
                              out=args.out, axes=args.axes, hint=args.hint, nominal=nominal,
                              centring=args.centring, fix_k3=args.fix_k3, joint=not args.no_joint,
                              hle=args.hle, report=args.report, complete_corners=not args.plain_corners,
                              model=args.model)  # fmt: skip
    for warning in run.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        print_json(run.summary)
    else:
        result = run.result
        c = result.camera_calibration
        if c is not None:
            print(f"camera: {int(c.kept.sum())} of {len(c.kept)} intrinsics views, reprojection RMS "
                  f"{c.rms_px:.3f} px, distortion model "
                  + (c.model_choice.detail if c.model_choice is not None
                     else c.camera.distortion_model))  # fmt: skip
        p = result.laser.parametric
        print(f"LPU: {len(result.laser.views)} of {run.n_laser_views} laser views"
              + (f" (rejected: {result.laser.rejected_views})" if result.laser.rejected_views else "")
              + f"; point-to-ray RMS {p.rms_mm:.4f} mm"
              + (f"; grid index: {result.laser.index.detail}" if result.laser.index is not None
                 else ""))  # fmt: skip
        _print_refinement(result.joint, result.uncertainty, result.camera_choice)
        print(
            f"{run.seconds:.2f} s; wrote {run.out}, {run.beam_lines}"
            + (f", {run.hle}/" if run.hle else "")
            + f", {run.report}"
        )
    if run.hle_error:
        print(f"vocalgrid calibrate: error: {run.hle_error}", file=sys.stderr)
        return 2
    return 0


# ------------------------------------------------------------------------------------------------ simulate


def run_simulate(args: argparse.Namespace) -> int:
    said: list[bool] = []

    def progress(done: int, total: int) -> None:  # the header once rendering has started (errors come first)
        if not said:
            said.append(True)
            print(f"simulate calibration {args.spec} → {args.out}: {total} images", file=sys.stderr)

    run = simulate_calibration_files(
        args.spec,
        args.out,
        laser_views=args.laser_views,
        camera_views=args.camera_views,
        seed=args.seed,
        progress=progress,
    )
    board = " ".join(run.board_options)
    sx, sy = run.grid_shape
    files = run.files
    print(
        f"wrote {len(files.camera_images)} camera images, {len(files.laser_views)} laser views, "
        f"{files.truth_rig}, {files.truth} in {run.seconds:.1f} s"
    )
    print("next:")
    print(
        f"  vocalgrid calibrate rig --camera-views {args.out}/camera --laser-views {args.out}/views {board} "
        f"--grid {sx}x{sy} --out {args.out}/rig.json"
    )
    print(
        "    (if no view shows an end of the dot pattern, add --nominal RIG: the LPU's design or an earlier "
        "calibration)"
    )
    print(f"  vocalgrid evaluate calibration --estimated {args.out}/rig.json --truth {files.truth_rig}")
    return 0
