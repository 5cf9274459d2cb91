"""What to simulate: the typed form of a benchmark spec (one :class:`SimulationSpec` per sequence).

A spec file (``vocalgrid/datasets/benchmarks/*.toml``, read strictly by :mod:`vocalgrid.datasets.specs`)
has one table per section below; keys are the fields of that section's dataclass (``*_deg`` keys fill
``*_rad`` fields). The sections ``appearance``, ``sensor`` and ``look`` accept ``preset = "tissue"`` /
``"silicone"`` (``"in_vivo"`` for sensor and look), and the other keys then override the preset.

====================  ========================================================================
section               dataclass
====================  ========================================================================
``video``             :class:`VideoParams` (frames, fps, samples per pixel)
``rig``               :class:`RigParams` (a preset or rig file, with optional LPU overrides)
``moved_rig``         :class:`MovedRigParams`, optional: render through a moved rig (the file keeps both)
``larynx``            :class:`~vocalgrid.simulator.anatomy.LarynxParams` (``[larynx.profile]``: M5)
``motion``            :class:`~vocalgrid.simulator.motion.MotionParams` (``[motion.left]``/``[motion.right]``)
``camera``            :class:`~vocalgrid.simulator.pose.CameraPose`
``camera_motion``     :class:`~vocalgrid.simulator.pose.CameraMotion`
``appearance``        :class:`~vocalgrid.simulator.scene.AppearanceParams`
``laser``             :class:`~vocalgrid.simulator.scene.LaserParams`
``sensor``            :class:`~vocalgrid.simulator.postprocess.SensorParams`
``look``              :class:`~vocalgrid.simulator.postprocess.LaserLookParams`
====================  ========================================================================
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vocalgrid.datasets import FileFormatError, load_rig
from vocalgrid.datasets.rig_files import PRESET_PREFIX
from vocalgrid.datasets.sequence import MAX_FRAMES
from vocalgrid.datasets.specs import (
    build_dataclass,
    draw_randomized,
    expand_sweep,
    find_spec,
    read_spec_file,
    set_section_value,
)
from vocalgrid.toolkit.geometry import RIG_PRESETS, ParametricLaserProjector, Rig, RigPerturbation

from .anatomy import LarynxParams
from .motion import MotionParams
from .pose import CameraMotion, CameraPose
from .postprocess import LaserLookParams, SensorParams
from .scene import APPEARANCE_PRESETS, AppearanceParams, LaserParams

__all__ = [
    "VideoParams",
    "RigParams",
    "MovedRigParams",
    "MOVED_RIG_LIMITS",
    "SimulationSpec",
    "SequenceSpec",
    "BenchmarkSpec",
    "load_benchmark",
    "spec_to_dict",
    "spec_rig_argument",
    "load_spec_rig",
    "SPP_RANGE",
    "RENDER_SIDE_RANGE_PX",
    "MAX_RENDER_VOLUME_PX",
    "render_size_problems",
]

#: Sane range of the samples per pixel of one render pass.
SPP_RANGE = (1, 1024)
#: Sane range of each side of a rendered image (px): beyond it a frame takes minutes and gigabytes.
RENDER_SIDE_RANGE_PX = (8, 4096)
#: Most pixels of one simulated video (frames × height × width): the volume of the longest sequence file
#: (``MAX_FRAMES``) of 256 × 512 frames, about 131 GB of uint8 frames.
MAX_RENDER_VOLUME_PX = MAX_FRAMES * 256 * 512


def spec_rig_argument(name: str | os.PathLike[str]) -> str | os.PathLike[str]:
    """The :func:`~vocalgrid.datasets.load_rig` argument for a rig named in a spec (``[rig] preset = ...``,
    ``CalibrationSimSpec.rig``).

    In a spec a bare name is always an embedded preset (so a file or folder of that name in the current
    folder, e.g. ``hle/`` after ``vocalgrid export hle --out hle``, does not matter); a value with a path
    separator or a suffix (``rigs/a.json``, ``./my-rig``), or a path object, is a rig file; ``preset:NAME``
    stays as it is.

    Raises
    ------
    ValueError
        For a bare name that is no embedded preset (naming the presets and how to give a file).
    """
    if not isinstance(name, str):
        return name
    if name.startswith(PRESET_PREFIX):
        return name
    separators = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    if any(sep in name for sep in separators) or Path(name).suffix:
        return name
    if name not in RIG_PRESETS:
        raise ValueError(
            f"unknown rig preset {name!r} (presets: {', '.join(sorted(RIG_PRESETS))}); in a spec a rig file "
            f"is named by a path with a suffix or a folder, e.g. ./{name}.json or ./{name}"
        )
    return PRESET_PREFIX + name


def load_spec_rig(name: str | os.PathLike[str]) -> Rig:
    """Load the rig that a spec names (the rule of :func:`spec_rig_argument`)."""
    return load_rig(spec_rig_argument(name))


def render_size_problems(frames: int, image_shape: tuple[int, int]) -> list[str]:
    """Why a video of ``frames`` frames of ``image_shape`` (H, W) px is too large to render (empty: fine)."""
    problems = []
    height, width = (int(v) for v in image_shape)
    low, high = RENDER_SIDE_RANGE_PX
    for name, value in (("width", width), ("height", height)):
        if not low <= value <= high:
            problems.append(
                f"image {name} {value} px is outside the sane range {low} … {high} px of a rendered frame"
            )
    volume = int(frames) * height * width
    if not problems and volume > MAX_RENDER_VOLUME_PX:
        problems.append(
            f"{frames} frames of {width} × {height} px are {volume:.3g} pixels, more than the sane "
            f"{MAX_RENDER_VOLUME_PX:.3g} of one video ({MAX_FRAMES} frames of 256 × 512): use fewer frames "
            "or a smaller image"
        )
    return problems


@dataclass(frozen=True)
class VideoParams:
    """Length and sampling of the video.

    Parameters
    ----------
    frames : int
        Number of frames (≥ 1).
    fps : float
        Frame rate (Hz); the high-speed camera records 4000 fps.
    spp : int
        Samples per pixel of each render pass (4 is the budgeted default).
    """

    frames: int = 100
    fps: float = 4000.0
    spp: int = 4

    def __post_init__(self) -> None:
        if not 1 <= self.frames <= MAX_FRAMES:
            raise ValueError(
                f"VideoParams.frames = {self.frames!r} is outside the sane range 1 … {MAX_FRAMES}"
            )
        if not (math.isfinite(self.fps) and 0 < self.fps <= 1e7):
            raise ValueError(f"VideoParams.fps must be a positive frame rate up to 1e7 Hz, got {self.fps!r}")
        low, high = SPP_RANGE
        if not low <= self.spp <= high:
            raise ValueError(f"VideoParams.spp = {self.spp!r} is outside the sane range {low} … {high}")


@dataclass(frozen=True)
class RigParams:
    """The rig: an embedded preset or a rig file, optionally with a different LPU grid.

    Parameters
    ----------
    preset : str
        Name of an embedded rig (``"hle"``, ``"preset:hle"``) or a path to a rig JSON file (with a suffix or
        a separator: ``rigs/a.json``, ``./my-rig``); a bare name is always a preset (see
        :func:`spec_rig_argument`).
    grid_shape : (int, int), optional
        Replace the LPU grid dimensions (X, Y), e.g. (31, 31).
    beam_spacing_rad : float, optional
        Replace α (``beam_spacing_deg`` in degrees).
    centring : {"hle", "symmetric"}, optional
        Replace the index centring.
    """

    preset: str = "hle"
    grid_shape: tuple[int, int] | None = None
    beam_spacing_rad: float | None = None
    centring: Literal["hle", "symmetric"] | None = None

    def build(self) -> Rig:
        """The rig, with the overrides applied to its (parametric) LPU."""
        rig = load_spec_rig(self.preset)
        overrides = {
            key: value
            for key, value in (
                ("grid_shape", self.grid_shape),
                ("beam_spacing_rad", self.beam_spacing_rad),
                ("centring", self.centring),
            )
            if value is not None
        }
        if not overrides:
            return rig
        if not isinstance(rig.projector, ParametricLaserProjector):
            raise ValueError("rig overrides (grid_shape, beam_spacing_rad, centring) need a parametric LPU")
        return Rig(camera=rig.camera, projector=dataclasses.replace(rig.projector, **overrides))


#: Largest accepted range of each part of :class:`MovedRigParams` (beyond it a rig has not "moved", it is
#: another rig): roll 45°, tilt 10°, principal point 200 px, baseline 10 mm.
MOVED_RIG_LIMITS = {
    "roll_rad": math.radians(45.0),
    "tilt_rad": math.radians(10.0),
    "principal_point_px": 200.0,
    "baseline_mm": 10.0,
}


@dataclass(frozen=True)
class MovedRigParams:
    """A moved rig: the video is rendered through a TRUE rig that differs from the published ``[rig]``.

    Real rigs move between calibration and recording: the LPU rolls in its mount, the sensor is read out
    with another crop. With this section each sequence draws its own change from its seed, renders the scene
    through the moved (true) rig, and writes the published rig as the file's ``rig`` (what a user has) and
    the true rig with the drawn change as ``gt/rig`` (:class:`~vocalgrid.toolkit.geometry.RigPerturbation`).

    Every part is drawn uniformly within ± its range (independently): the roll about the LPU's central
    axis, the tilt about an axis perpendicular to it (the axis's direction uniform in 0 … 180°), each
    component of the principal-point (crop) offset, the change of the baseline's length. A zero range
    draws zero.

    Parameters
    ----------
    roll_rad : float
        Range of the LPU roll (``roll_deg`` in degrees), ≥ 0.
    tilt_rad : float
        Range of the LPU tilt (``tilt_deg``), ≥ 0.
    principal_point_px : float
        Range of each of ``du``, ``dv`` added to the principal point (px), ≥ 0. The endoscope's circular
        field of view (``[sensor.field_of_view]``) moves with it: a crop offset shifts the whole image.
    baseline_mm : float
        Range of the change of the camera–LPU distance along the baseline (mm), ≥ 0.
    """

    roll_rad: float = 0.0
    tilt_rad: float = 0.0
    principal_point_px: float = 0.0
    baseline_mm: float = 0.0

    def __post_init__(self) -> None:
        for name, limit in MOVED_RIG_LIMITS.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= limit):
                shown = (
                    f"{math.degrees(value):g}°"
                    if name.endswith("_rad") and math.isfinite(value)
                    else f"{value!r}"
                )
                top = f"{math.degrees(limit):g}°" if name.endswith("_rad") else f"{limit:g}"
                raise ValueError(
                    f"MovedRigParams.{name} = {shown} is outside the sane range 0 … {top} (a ± range)"
                )

    def draw(self, rng: np.random.Generator) -> RigPerturbation:
        """One change, drawn from ``rng`` (always six numbers in the same order, whatever the ranges)."""
        roll, tilt, axis, du, dv, baseline = rng.uniform(-1.0, 1.0, 6)
        return RigPerturbation(
            roll_rad=float(roll * self.roll_rad),
            tilt_rad=float(tilt * self.tilt_rad),
            tilt_axis_rad=float(0.5 * math.pi * (axis + 1.0)) if self.tilt_rad else 0.0,
            principal_offset_px=(float(du * self.principal_point_px), float(dv * self.principal_point_px)),
            baseline_change_mm=float(baseline * self.baseline_mm),
        )


@dataclass(frozen=True)
class SimulationSpec:
    """Everything that defines one simulated sequence (with a seed)."""

    video: VideoParams = field(default_factory=VideoParams)
    rig: RigParams = field(default_factory=RigParams)
    larynx: LarynxParams = field(default_factory=LarynxParams)
    motion: MotionParams = field(default_factory=MotionParams)
    camera: CameraPose = field(default_factory=CameraPose)
    camera_motion: CameraMotion = field(default_factory=CameraMotion)
    appearance: AppearanceParams = field(default_factory=AppearanceParams)
    laser: LaserParams = field(default_factory=LaserParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    look: LaserLookParams = field(default_factory=LaserLookParams)
    moved_rig: MovedRigParams | None = None

    def __post_init__(self) -> None:
        if abs(self.motion.fps - self.video.fps) > 1e-9:
            raise ValueError(f"motion.fps ({self.motion.fps}) must equal video.fps ({self.video.fps})")


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of a benchmark: its name, index, the swept values, the spec and its seed."""

    name: str
    index: int
    swept: dict[str, Any]
    spec: SimulationSpec
    seed: int
    randomized: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class BenchmarkSpec:
    """A benchmark: a named, versioned list of sequences."""

    name: str
    description: str
    path: Path
    seed: int
    sequences: tuple[SequenceSpec, ...]


#: Presets per section (``preset = "..."`` in the section's table).
_PRESETS: dict[str, dict[str, Any]] = {
    "appearance": dict(APPEARANCE_PRESETS),
    "sensor": {
        "in_vivo": SensorParams.in_vivo(),
        "tissue": SensorParams.in_vivo(),
        "silicone": SensorParams.silicone(),
    },
    "look": {
        "in_vivo": LaserLookParams.in_vivo(),
        "tissue": LaserLookParams.in_vivo(),
        "silicone": LaserLookParams.silicone(),
    },
}

def _build_spec(sections: dict[str, dict[str, Any]], path: Path) -> SimulationSpec:
    types = typing.get_type_hints(SimulationSpec)
    values: dict[str, Any] = {}
    for name, table in sections.items():
        if name not in types:
            raise FileFormatError(path, name, f"unknown section; sections: {', '.join(types)}")
        table = dict(table)
        base = None
        if "preset" in table and name in _PRESETS:
            preset = table.pop("preset")
            if preset not in _PRESETS[name]:
                raise FileFormatError(
                    path, f"{name}.preset", f"must be one of {sorted(_PRESETS[name])}, got {preset!r}"
                )
            base = _PRESETS[name][preset]
        kind = types[name]
        if name == "moved_rig":  # an optional section: MovedRigParams | None
            kind = MovedRigParams
        values[name] = build_dataclass(kind, table, path=path, where=name, base=base)
    if "video" in values and "motion" not in values:
        values["motion"] = dataclasses.replace(MotionParams(), fps=values["video"].fps)
    elif "video" in values and "fps" not in sections.get("motion", {}):
        values["motion"] = dataclasses.replace(values["motion"], fps=values["video"].fps)
    try:
        return SimulationSpec(**values)
    except ValueError as error:
        raise FileFormatError(path, None, str(error)) from None


#: Extra seed word of the ``[randomize]`` draws (keeps them independent of the sequence's own seed).
_RANDOMIZE_STREAM = 0x72616E64


def _sequence_seed(base_seed: int, index: int) -> int:
    """A 63-bit seed for sequence ``index``, independent across indices (SeedSequence spawning)."""
    return int(np.random.SeedSequence([base_seed, index]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def _short_value(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return str(value).replace(" ", "").replace("/", "_")


def load_benchmark(
    name_or_path: str | os.PathLike[str], *, frames: int | None = None, seed: int | None = None
) -> BenchmarkSpec:
    """Read a benchmark spec (shipped name or TOML path) into typed sequences.

    Parameters
    ----------
    name_or_path : str or path
        ``"table1-silicone"``, ``"invivo-hle"``, ... or a TOML file.
    frames : int, optional
        Override every sequence's frame count (quick looks, tests).
    seed : int, optional
        Override the spec's base seed.
    """
    path = find_spec(name_or_path)
    spec_file = read_spec_file(path)
    base_seed = spec_file.seed if seed is None else int(seed)
    sequences = []
    combinations = [
        (swept, sections, draw)
        for swept, sections in expand_sweep(spec_file)
        for draw in range(spec_file.randomize_count)
    ]
    for index, (swept, sections, _) in enumerate(combinations):
        sections = copy.deepcopy(sections)
        randomized = (
            draw_randomized(spec_file, [base_seed, index, _RANDOMIZE_STREAM]) if spec_file.randomize else {}
        )
        for key, value in randomized.items():
            set_section_value(sections, key, value, path=path, where=f"randomize.{key}")
        if frames is not None:
            sections.setdefault("video", {})["frames"] = int(frames)
        spec = _build_spec(sections, path)
        suffix = "_".join(f"{key.split('.')[-1]}{_short_value(value)}" for key, value in swept.items())
        name = f"{spec_file.name}-{index:03d}" + (f"-{suffix}" if suffix else "")
        sequences.append(
            SequenceSpec(
                name=name,
                index=index,
                swept=swept,
                spec=spec,
                seed=_sequence_seed(base_seed, index),
                randomized=randomized,
            )
        )
    return BenchmarkSpec(
        name=spec_file.name,
        description=spec_file.description,
        path=path,
        seed=base_seed,
        sequences=tuple(sequences),
    )


def spec_to_dict(spec: Any) -> Any:
    """A JSON-ready dict of a (nested) spec dataclass, for provenance."""
    if dataclasses.is_dataclass(spec):
        return {f.name: spec_to_dict(getattr(spec, f.name)) for f in dataclasses.fields(spec) if f.init}
    if isinstance(spec, (tuple, list)):
        return [spec_to_dict(v) for v in spec]
    if isinstance(spec, np.ndarray):
        return spec.tolist()
    if isinstance(spec, Path):
        return str(spec)
    return spec
