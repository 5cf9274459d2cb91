"""Options and output helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vocalgrid.datasets import load_rig
from vocalgrid.datasets.files import dumps_json, jsonable  # noqa: F401  (jsonable: for the subcommands)
from vocalgrid.datasets.rig_files import describe_rig_argument, resolve_rig_argument
from vocalgrid.toolkit.geometry import IMAGE_SIDE_RANGE_PX, RIG_PRESETS, Rig


def add_rig_options(parser: argparse.ArgumentParser) -> None:
    """``--rig RIG | --camera CAM --laser LASER`` (+ ``--image-size``), as every rig-taking command has."""
    group = parser.add_argument_group(
        "rig", "either --rig, or --camera together with --laser (HLE JSON, MATLAB .mat or our rig JSON)"
    )
    group.add_argument(
        "--rig",
        metavar="RIG",
        help=(
            "our rig JSON file (or a .mat with cam + lsr), or an embedded preset: "
            f"{', '.join(sorted(RIG_PRESETS))}. preset:NAME is always the preset; a value with a '/' or a "
            "suffix (./hle, rig.json) is always a file; a bare preset name that is also a file or folder "
            "here is refused as ambiguous"
        ),
    )
    group.add_argument(
        "--camera", metavar="CAM", help="camera calibration (e.g. HLE camera_calibration.json)"
    )
    group.add_argument("--laser", metavar="LASER", help="laser calibration (e.g. HLE laser_calibration.json)")
    group.add_argument(
        "--image-size",
        metavar="WxH",
        type=parse_size,
        help="image size for camera files that store none (HLE, MATLAB); default 256x512",
    )


def rig_from_args(args: argparse.Namespace) -> tuple[Rig, str]:
    """Load the rig the options name; returns it with a short description of where it came from."""
    if args.rig is not None and (args.camera is not None or args.laser is not None):
        raise ValueError("give either --rig, or --camera and --laser, not both")
    if args.rig is None and (args.camera is None or args.laser is None):
        raise ValueError(
            "a rig is needed: --rig RIG (file or preset such as 'hle'), or --camera CAM --laser LASER"
        )
    if args.rig is not None:
        rig = load_rig(args.rig, image_size_px=args.image_size)
        return rig, describe_rig_argument(args.rig)
    return load_rig(
        camera=args.camera, laser=args.laser, image_size_px=args.image_size
    ), f"{args.camera} + {args.laser}"


def rig_input_files(
    args: argparse.Namespace, options: tuple[str, ...] = ("rig", "camera", "laser")
) -> list[tuple[str, Path]]:
    """The files that rig options name (``--rig`` when it is not a preset, ``--camera``, ``--laser``), as
    ``(what, path)`` inputs for :func:`vocalgrid.datasets.files.refuse_input_as_output`."""
    found: list[tuple[str, Path]] = []
    for option in options:
        value = getattr(args, option, None)
        if value is None:
            continue
        if option in ("rig", "nominal"):
            try:
                kind, what = resolve_rig_argument(value)
            except ValueError:  # neither a file nor a preset: loading the rig says so
                continue
            if kind == "preset":
                continue
            value = what
        found.append((f"the --{option} file", Path(value)))
    return found


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``256x512``)."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH such as 256x512, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"image size must be positive, got {text!r}")
    low, high = IMAGE_SIDE_RANGE_PX
    if width > high or height > high:
        raise argparse.ArgumentTypeError(
            f"image size {text!r} is outside the sane range {low} … {high} px per side"
        )
    return width, height


def number_in(kind: Callable[[str], Any], *, low: float | None = None, high: float | None = None,
              expected: str) -> Callable[[str], Any]:
    """An argparse ``type=`` that reads ``kind(text)`` (``int`` or ``float``) and keeps ``low <= value <=
    high``.

    Parameters
    ----------
    kind : callable
        ``int`` or ``float``: what the text must be.
    low, high : float, optional
        Inclusive bounds; None = unbounded on that side (a NaN is never within a bound).
    expected : str
        What the option takes, for the error: ``"expected {expected}, got '<text>'"``.

    Returns
    -------
    callable
        The parser; it raises :class:`argparse.ArgumentTypeError` for text that is no such number or out of
        bounds.
    """

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not ((low is None or low <= value) and (high is None or value <= high)):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


def print_json(value: Any) -> None:
    """Print ``value`` as strict JSON (the datasets' one NaN rule: NaN → null)."""
    sys.stdout.write(dumps_json(value) + "\n")


def add_fps_option(parser: argparse.ArgumentParser, what: str = "the results") -> None:
    """``--fps HZ``: the recording's frame rate, for inputs that do not state it (or to override what they
    state)."""
    from vocalgrid.datasets.frame_rate import DEFAULT_FPS

    parser.add_argument(
        "--fps",
        type=_fps,
        default=None,
        metavar="HZ",
        help=f"the recording's frame rate in Hz, which {what} depend on (velocities, frequencies, times). "
        "Default: the rate the input states (a sequence's, the RecordedFrameRateHz of an HLE labels "
        "JSON, a video container's above 120 fps); where none does, "
        f"{DEFAULT_FPS:g} is assumed and said. Given, it wins over the input's (with a note)",
    )


def _fps(text: str) -> float:
    from vocalgrid.datasets.frame_rate import check_fps

    try:
        return check_fps(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive frame rate in Hz, e.g. 4000, got {text!r}"
        ) from None
