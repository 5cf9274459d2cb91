"""``vocalgrid rig show | project | convert | fit``: inspect and convert camera + laser calibrations, and fit
one to a recording."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from vocalgrid.datasets import provenance, read_json_object, write_hle_pair, write_rig_json
from vocalgrid.datasets.files import check_output_file, check_output_folder, refuse_input_as_output
from vocalgrid.toolkit.geometry import ParametricLaserProjector, Plane, Rig
from vocalgrid.toolkit.visualization import draw_grid_overlay
from vocalgrid.workflows.pictures import check_picture_path, write_png

from ._common import add_rig_options, print_json, rig_from_args, rig_input_files


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "rig",
        help="inspect, project, convert rig calibrations and fit them to a recording",
        description=__doc__,
    )
    sub = parser.add_subparsers(dest="rig_command", metavar="ACTION", required=True)

    show = sub.add_parser(
        "show",
        help="summarise a rig: field of view, grid, α, baseline, where the grid lands",
        description="Summarise a rig: camera field of view, grid, beam spacing α, baseline, and where the "
        "grid lands on fronto-parallel planes (dots inside the frame, spacing). --json adds every beam.",
    )
    add_rig_options(show)
    show.add_argument(
        "--depth-mm",
        type=float,
        nargs="+",
        default=[50.0, 80.0],
        metavar="Z",
        help="plane depths to report (default 50 80)",
    )
    show.add_argument(
        "--json",
        action="store_true",
        help="machine-readable output, including every beam in flat order n = x·Y + y",
    )
    show.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="also draw the epipolar segments and dots at the depths into PNG",
    )
    show.set_defaults(run=run_show)

    project = sub.add_parser(
        "project",
        help="pixel position of every beam's hit on the plane z = Z",
        description="Distorted pixel position of every beam's hit on the camera-frame plane z = Z (mm).",
    )
    add_rig_options(project)
    project.add_argument(
        "--depth-mm", type=float, required=True, metavar="Z", help="camera depth of the plane (mm)"
    )
    project.add_argument("--json", action="store_true", help="machine-readable output")
    project.set_defaults(run=run_project)

    convert = sub.add_parser(
        "convert",
        help="convert between our rig JSON and the HLE camera/laser JSON pair",
        description="Convert a rig (any readable form) to our rig JSON (--to rig --out RIG.json) or to the "
        "HLE pair (--to hle --out DIR, writing DIR/camera_calibration.json and DIR/laser_calibration.json).",
    )
    add_rig_options(convert)
    convert.add_argument("--to", choices=("rig", "hle"), required=True, help="output layout")
    convert.add_argument("--out", type=Path, required=True, help="output file (rig) or folder (hle)")
    convert.set_defaults(run=run_convert)

    fit = sub.add_parser(
        "fit",
        help="fit the rig to a recording whose rig moved since calibration (LPU roll, tilt, crop offset)",
        description="Fit the rig to a recording: label it (as vocalgrid label does) and take the turn of the "
        "LPU its dots need, then write the fitted rig as our rig JSON. Real rigs move between calibration "
        "and recording: the LPU rolls and tilts in its mount, the sensor is read out with another crop; the "
        "lattice's orientation in one frame gives the roll, the dots' epipolar residuals the rest. Prints "
        "the roll, the tilt (and the image shift it amounts to, which a crop offset looks like) and the "
        "dots' median epipolar residual before and after. Refused, saying the range searched, when no rig "
        "within it fits.",
    )
    fit.add_argument(
        "recording",
        type=Path,
        metavar="RECORDING",
        help="sequence .h5, .avi/.mp4, a folder of .png frames, or one image",
    )
    add_rig_options(fit)
    fit.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="RIG.json",
        help="where to write the fitted rig (our rig JSON)",
    )
    fit.add_argument(
        "--anchor",
        type=_anchor,
        default=None,
        metavar="[FRAME:]U,V:X,Y",
        help="the dot nearest pixel (U, V) is beam (X, Y), when the grid index is known (as vocalgrid label "
             "--anchor)",
    )
    fit.add_argument(
        "--depth-range",
        type=_depth_range,
        default=None,
        metavar="NEAR,FAR",
        help="camera depths (mm) of the tissue, if known",
    )
    fit.add_argument(
        "--workers", type=int, default=None, metavar="N", help="worker processes (default: the usable cores)"
    )
    fit.add_argument("--json", action="store_true", help="print the fit as JSON")
    fit.set_defaults(run=run_fit)


def _anchor(text: str):  # -> Anchor
    from .label import _anchor as parse

    return parse(text)


def _depth_range(text: str) -> tuple[float, float]:
    from .label import _depth_range as parse

    return parse(text)


def beam_records(rig: Rig) -> list[dict[str, object]]:
    origins, directions = rig.beams()
    xy = rig.projector.grid_xy()
    return [
        {
            "n": n,
            "x": int(xy[n, 0]),
            "y": int(xy[n, 1]),
            "origin_mm": origins[n].tolist(),
            "direction": directions[n].tolist(),
        }
        for n in range(rig.projector.n_beams)
    ]


def _uncertainty(args: argparse.Namespace) -> dict | None:
    """The additive ``uncertainty`` block of our rig JSON (written by ``vocalgrid calibrate laser``), if
    any."""
    if args.rig is None or not str(args.rig).lower().endswith(".json") or not Path(args.rig).is_file():
        return None
    try:
        block = read_json_object(args.rig).get("uncertainty")
    except ValueError:
        return None
    return block if isinstance(block, dict) else None


def run_show(args: argparse.Namespace) -> int:
    rig, source = rig_from_args(args)
    uncertainty = _uncertainty(args)
    if args.plot:
        refuse_input_as_output(args.plot, rig_input_files(args), option="--plot")
        check_picture_path(args.plot)
    if not all(math.isfinite(depth) and depth > 0 for depth in args.depth_mm):
        raise ValueError(
            f"--depth-mm must be positive depths, got {' '.join(f'{d:g}' for d in args.depth_mm)}"
        )
    summary = rig.describe()
    footprints = [rig.footprint(depth) for depth in args.depth_mm]
    if args.plot:
        write_png(args.plot, draw_grid_overlay(rig, depths_mm=tuple(args.depth_mm)))
    if args.json:
        print_json(
            {
                "source": source,
                **summary,
                "footprints": [vars(f) for f in footprints],
                "beams": beam_records(rig),
                **({"uncertainty": uncertainty} if uncertainty is not None else {}),
            }
        )
        return 0
    cam = rig.camera
    fov_h, fov_v = summary["fov_deg"]  # type: ignore[misc]
    coefficients = ", ".join(
        f"{name} {value:.4g}" for name, value in zip(cam.distortion_names, cam.distortion)
    )
    lines = [
        f"rig from {source}",
        f"camera      {cam.width_px} × {cam.height_px} px, fx {cam.fx_px:.2f} px, fy {cam.fy_px:.2f} px, "
        f"principal point ({cam.cx_px:.2f}, {cam.cy_px:.2f}) px",
        f"            field of view {fov_h:.1f}° × {fov_v:.1f}° (H × V); distortion {cam.distortion_model}: "
        f"{coefficients}",
    ]
    nx, ny = rig.grid_shape
    if isinstance(rig.projector, ParametricLaserProjector):
        p = rig.projector
        centring = "x − X/2 (HLE)" if p.centring == "hle" else "x − (X−1)/2 (symmetric)"
        origin = ", ".join(f"{v:.3f}" for v in p.origin_mm)
        lines += [
            f"laser       {nx} × {ny} beams, parametric, α = {math.degrees(p.beam_spacing_rad):.4f}° between "
            f"beams, centring {centring}{', mirrored' if p.mirrored else ''}",
            f"            origin ({origin}) mm, baseline {summary['baseline_mm']:.2f} mm, central axis "
            f"{summary['central_axis_off_optical_axis_deg']:.1f}° off the optical axis",
        ]
    else:
        lines.append(
            f"laser       {nx} × {ny} beams, free beam lines, mean origin {summary['baseline_mm']:.2f} mm "
            "from the camera"
        )
    lines.append("")
    lines.append(
        f"{'depth':>8}  {'dots inside':>12}  {'u range px':>13}  {'v range px':>13}  "
        f"{'spacing px (x, y)':>17}  {'spacing mm':>10}"
    )
    for f in footprints:
        u0, u1 = f.u_range_px
        v0, v1 = f.v_range_px
        lines.append(
            f"{f.depth_mm:>5.1f} mm  {f.n_inside:>5d} of {rig.projector.n_beams:<4d}  {u0:>6.0f}–{u1:<6.0f}  "
            f"{v0:>6.0f}–{v1:<6.0f}  {f.spacing_x_px:>8.2f}, {f.spacing_y_px:<7.2f}  {f.spacing_mm:>10.3f}"
        )
    if uncertainty is not None:
        u = uncertainty
        lines += ["", "uncertainty (1 σ, from the calibration): fx ± "
                  f"{u.get('std_fx_px', float('nan')):.3f}, fy ± {u.get('std_fy_px', float('nan')):.3f}, cx "
                  f"± {u.get('std_cx_px', float('nan')):.3f}, cy ± {u.get('std_cy_px', float('nan')):.3f} "
                  f"px; beam direction median {u.get('beam_direction_std_deg_median', float('nan')):.4f}°, "
                  f"max {u.get('beam_direction_std_deg_max', float('nan')):.4f}°; origin "
                  f"{u.get('beam_origin_std_mm', float('nan')):.4f} mm",
                  f"{'depth':>8}  {'expected triangulation RMS':>27}  {'after a rigid fit':>17}"]  # fmt: skip
        for z, a, r in zip(
            u.get("depths_mm", []),
            u.get("expected_triangulation_rms_mm", []),
            u.get("expected_triangulation_rms_after_rigid_fit_mm", []),
        ):
            lines.append(f"{z:>5.1f} mm  {a:>24.4f} mm  {r:>14.4f} mm")
    if args.plot:
        lines += ["", f"wrote {args.plot}"]
    print("\n".join(lines))
    return 0


def run_project(args: argparse.Namespace) -> int:
    rig, source = rig_from_args(args)
    if not (math.isfinite(args.depth_mm) and args.depth_mm > 0):
        raise ValueError(f"--depth-mm must be a positive depth, got {args.depth_mm}")
    hits = rig.beam_hits(Plane.at_depth(args.depth_mm))
    xy = rig.projector.grid_xy()
    records = [
        {
            "n": n,
            "x": int(xy[n, 0]),
            "y": int(xy[n, 1]),
            "uv_px": hits.uv_px[n].tolist(),
            "inside": bool(hits.inside[n]),
        }
        for n in range(rig.projector.n_beams)
    ]
    if args.json:
        print_json(
            {
                "source": source,
                "depth_mm": args.depth_mm,
                "grid_shape": list(rig.grid_shape),
                "beams": records,
            }
        )
        return 0
    print(
        f"rig from {source}; plane z = {args.depth_mm:g} mm; {int(hits.inside.sum())} of {len(records)} dots "
        "inside the image"
    )
    print(f"{'x':>3} {'y':>3} {'u px':>9} {'v px':>9}  inside")
    for r in records:
        u, v = r["uv_px"]  # type: ignore[misc]
        print(f"{r['x']:>3} {r['y']:>3} {u:>9.3f} {v:>9.3f}  {'yes' if r['inside'] else 'no'}")
    return 0


def run_convert(args: argparse.Namespace) -> int:
    refuse_input_as_output(
        args.out,
        rig_input_files(args),
        writes=("camera_calibration.json", "laser_calibration.json") if args.to == "hle" else (),
    )
    rig, source = rig_from_args(args)
    record = provenance(extra={"converted_from": source})
    if args.to == "rig":
        check_output_file(args.out)
        write_rig_json(rig, args.out, provenance_record=record)
        print(f"wrote {args.out}")
    else:
        check_output_folder(args.out)  # an existing file is refused and left as it is
        camera_path, laser_path = args.out / "camera_calibration.json", args.out / "laser_calibration.json"
        write_hle_pair(rig, camera_path, laser_path)
        print(f"wrote {camera_path}\nwrote {laser_path}")
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from vocalgrid.workflows.label import input_kind
    from vocalgrid.workflows.label_report import working_depth_warning
    from vocalgrid.workflows.rig_fit import fit_rig_file

    if args.out.suffix.lower() != ".json":
        raise ValueError(f"--out must be our rig JSON (a .json file), got {args.out}")
    refuse_input_as_output(args.out, [(input_kind(args.recording), args.recording), *rig_input_files(args)])
    check_output_file(args.out)
    given = args.rig is not None or args.camera is not None or args.laser is not None
    rig, source = rig_from_args(args) if given else (None, None)
    fit, source = fit_rig_file(
        args.recording, rig, source, anchor=args.anchor, depth_range_mm=args.depth_range, workers=args.workers
    )
    record = provenance(
        extra={"fitted_to": str(args.recording), "published_rig": source, "fit": fit.as_dict()}
    )
    write_rig_json(fit.rig, args.out, provenance_record=record)
    if args.json:
        print_json(
            {"recording": str(args.recording), "published_rig": source, "out": str(args.out), **fit.as_dict()}
        )
        return 0
    print(f"published rig: {source}")
    print(
        f"fitted on frame {fit.frame}: {fit.dots} labelled dots (grid index confidence "
        f"{fit.index_confidence:.2f})"
    )
    print(
        f"LPU roll {fit.lpu_roll_deg:+.2f}°, tilt {fit.lpu_tilt_deg:.2f}° (moves the dots by "
        f"{fit.lpu_shift_px:.1f} px, as a crop offset would)"
    )
    print(
        f"median epipolar residual {fit.residual_before_px:.2f} px with the published rig, "
        f"{fit.residual_after_px:.2f} px fitted; median depth {fit.median_depth_mm:.1f} mm"
    )
    warning = working_depth_warning(fit.median_depth_mm)
    if warning:
        print(warning, file=sys.stderr)
    print(f"wrote {args.out}")
    return 0
