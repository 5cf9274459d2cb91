"""``vocalgrid evaluate calibration``: an estimated rig against the true one."""

from __future__ import annotations

import argparse

from vocalgrid.datasets import load_rig
from vocalgrid.toolkit.evaluation.calibration import calibration_errors

from ._common import print_json


def add_parser(subcommands: argparse._SubParsersAction) -> None:
    parser = subcommands.add_parser(
        "calibration", help="score an estimated rig against the true rig",
        description="Intrinsic errors (px), distortion difference (largest pixel displacement difference "
        "over the image), per-beam direction error (deg), origin error (mm), α error and the triangulation "
        "error on a held-out plane, absolute and after the best rigid motion of the triangulated points onto "
        "the true ones.",
    )  # fmt: skip
    parser.add_argument(
        "--estimated", required=True, metavar="RIG", help="estimated rig (our rig JSON or preset)"
    )
    parser.add_argument("--truth", required=True, metavar="RIG", help="true rig")
    parser.add_argument(
        "--held-out-depth-mm",
        type=float,
        default=65.0,
        metavar="Z",
        help="depth of the held-out plane (default 65)",
    )
    parser.add_argument(
        "--held-out-tilt-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="tilt of the held-out plane about the camera x axis (default 0)",
    )
    parser.add_argument("--json", action="store_true")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    errors = calibration_errors(load_rig(args.estimated), load_rig(args.truth),
                                held_out_depth_mm=args.held_out_depth_mm,
                                held_out_tilt_deg=args.held_out_tilt_deg)  # fmt: skip
    if args.json:
        print_json(errors.as_dict())
        return 0
    e = errors
    print(
        f"fx {e.fx_px:+.4f}  fy {e.fy_px:+.4f}  cx {e.cx_px:+.4f}  cy {e.cy_px:+.4f} px; distortion (max "
        f"displacement difference) {e.distortion_px:.4f} px"
    )
    print(
        f"beam direction error median {e.beam_angle_deg_median:.5f}°, max {e.beam_angle_deg_max:.5f}°; "
        f"origin {e.origin_mm:.4f} mm; α {e.beam_spacing_rad:+.3e} rad"
    )
    plane = f"z = {e.held_out_depth_mm:g} mm" + (
        f", tilted {e.held_out_tilt_deg:g}°" if e.held_out_tilt_deg else ""
    )
    print(f"triangulation on the plane {plane}: RMS {e.triangulation_rms_mm:.4f} mm absolute, "
          f"{e.triangulation_rigid_rms_mm:.4f} mm after the best rigid fit; max {e.triangulation_max_mm:.4f} "
          f"mm ({e.n_beams_triangulated} beams)")  # fmt: skip
    return 0
