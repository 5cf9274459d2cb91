"""Simulated calibration recordings with known truth: a ChArUco / checkerboard plane at given poses,
rendered with and without the laser grid.

The board is a textured quad (the pattern from OpenCV's ``generateImage``, or a plain checkerboard, on a
white margin) lit by the endoscope light; the camera rays are :class:`~vocalgrid.simulator.camera.RayCamera`'s
(exact distortion), the dots come from :func:`~vocalgrid.simulator.laser.build_laser_emitter`, and the
sensor and dot look from :func:`~vocalgrid.simulator.postprocess.compose_frame`, as in the video simulator.

Output folder layout (:func:`simulate_calibration`)::

    OUT/camera/cam-000.png ...                   board-only views for the intrinsics
    OUT/views/view-000_board.png, _laser.png ... laser views (pairs), or one image per view
    OUT/rig-truth.json                           the true rig
    OUT/truth.json                               the spec, board, poses and true dots of every view
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from vocalgrid.datasets import atomic_path, provenance, write_rig_json
from vocalgrid.datasets.files import (
    check_output_folder,
    refuse_links_out_of,
    resolve_name_or_path,
    unreadable_file_error,
    write_json,
)
from vocalgrid.datasets.images import write_image_file
from vocalgrid.datasets.rig_files import PRESET_PREFIX
from vocalgrid.datasets.specs import build_dataclass
from vocalgrid.toolkit.calibration import BoardSpec
from vocalgrid.toolkit.geometry import Plane, Rig

from .camera import RayCamera
from .laser import build_laser_emitter, laser_integrator
from .postprocess import LaserLookParams, SensorParams, compose_frame
from .runtime import import_mitsuba
from .scene import AppearanceParams, LaserParams
from .spec import SPP_RANGE, load_spec_rig, render_size_problems, spec_rig_argument

__all__ = ["CalibrationSimSpec", "CALIBRATION_PRESETS", "calibration_preset", "load_calibration_spec",
           "resolve_calibration_spec_argument", "BoardScene",
           "view_poses", "simulate_calibration", "CalibrationSimResult"]

_LIGHT_UNIT = 6.2e3
#: Most views of one kind in a simulated calibration recording (real recordings have tens).
MAX_VIEWS = 10_000


@dataclass(frozen=True)
class CalibrationSimSpec:
    """What to render for a simulated calibration recording.

    Parameters
    ----------
    name : str
    rig : str
        Rig preset or rig JSON path (the truth); a bare name is always a preset, a file is named by a path
        with a suffix or a separator (see :func:`~vocalgrid.simulator.spec.spec_rig_argument`).
    board_kind, squares, square_mm, marker_mm, dictionary
        The board (see :class:`~vocalgrid.toolkit.calibration.BoardSpec`).
    margin_mm : float
        White margin around the printed pattern (the plane is larger than the pattern).
    white_reflectance, black_reflectance : float
        Diffuse albedo of the white paper and the black print.
    texture_px_per_mm : float
        Resolution of the board texture.
    laser_views : int
        Views with the laser on.
    laser_depth_mm : (float, float)
        Camera depth range of the board centre for the laser views (evenly spaced).
    max_tilt_deg : float
        Largest tilt about the board's x and y axes (uniformly random in ±max).
    camera_views : int
        Board-only views for the intrinsics.
    camera_depth_mm : (float, float)
        Depth range of the intrinsics views (random), with random lateral shifts so corners cover the image.
    paired : bool
        Write each laser view as ``NAME_board.png`` + ``NAME_laser.png`` (True) or one image (False).
    ambient_in_laser : float
        Fraction of the endoscope light still on in the laser image of a pair (0 = dark room).
    spp : int
    light_intensity : float
        Endoscope light (``AppearanceParams.light_intensity``).
    exposure_target : float
        Linear radiance the brightest board pixels (98th percentile) are scaled to (the sensor saturates
        at ≈ 1), per view, as an auto-exposing camera would.
    laser : LaserParams
    sensor : SensorParams
    look : LaserLookParams
    seed : int
    """

    name: str = "calib"
    rig: str = "hle"
    board_kind: str = "charuco"
    squares: tuple[int, int] = (8, 12)
    square_mm: float = 3.0
    marker_mm: float = 2.25
    dictionary: str = "DICT_4X4_50"
    margin_mm: float = 25.0
    white_reflectance: float = 0.8
    black_reflectance: float = 0.12
    texture_px_per_mm: float = 40.0
    laser_views: int = 20
    laser_depth_mm: tuple[float, float] = (40.0, 90.0)
    max_tilt_deg: float = 30.0
    camera_views: int = 40
    camera_depth_mm: tuple[float, float] = (38.0, 60.0)
    paired: bool = True
    ambient_in_laser: float = 0.3
    spp: int = 4
    light_intensity: float = 1.0
    exposure_target: float = 0.8
    laser: LaserParams = field(
        default_factory=lambda: LaserParams(beam_fwhm_mm=0.3, power=1.2, power_jitter=0.15)
    )
    sensor: SensorParams = field(
        default_factory=lambda: dataclasses.replace(SensorParams.in_vivo(), field_of_view=None)
    )
    look: LaserLookParams = field(default_factory=LaserLookParams.in_vivo)
    seed: int = 2023

    def __post_init__(self) -> None:
        self.board()  # validates the board fields
        spec_rig_argument(self.rig)  # a bare rig name must be a preset (no file is read here)
        for name in ("laser_views", "camera_views"):
            if not 0 <= getattr(self, name) <= MAX_VIEWS:
                raise ValueError(
                    f"CalibrationSimSpec.{name} = {getattr(self, name)!r} is outside the sane range "
                    f"0 … {MAX_VIEWS}"
                )
        low, high = SPP_RANGE
        if not low <= self.spp <= high:
            raise ValueError(
                f"CalibrationSimSpec.spp = {self.spp!r} is outside the sane range {low} … {high}"
            )
        for name in ("laser_depth_mm", "camera_depth_mm"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(
                    f"CalibrationSimSpec.{name} must be 0 < near ≤ far, got {getattr(self, name)!r}"
                )
        if not 0 <= self.max_tilt_deg < 80:
            raise ValueError(
                f"CalibrationSimSpec.max_tilt_deg must lie in [0, 80), got {self.max_tilt_deg!r}"
            )
        if not 0 <= self.ambient_in_laser <= 1:
            raise ValueError(
                f"CalibrationSimSpec.ambient_in_laser must lie in [0, 1], got {self.ambient_in_laser!r}"
            )
        if not 0 <= self.black_reflectance < self.white_reflectance <= 1:
            raise ValueError("CalibrationSimSpec needs 0 ≤ black_reflectance < white_reflectance ≤ 1")

    def board(self) -> BoardSpec:
        return BoardSpec(
            kind=self.board_kind,
            squares=tuple(self.squares),
            square_mm=self.square_mm,  # type: ignore[arg-type]
            marker_mm=self.marker_mm if self.board_kind == "charuco" else None,
            dictionary=self.dictionary,
        )

    def board_options(self) -> list[str]:
        """The ``vocalgrid calibrate`` board flags that describe this board."""
        sx, sy = self.squares
        opts = ["--board", self.board_kind, "--squares", f"{sx}x{sy}", "--square-mm", f"{self.square_mm:g}"]
        if self.board_kind == "charuco":
            opts += ["--marker-mm", f"{self.marker_mm:g}", "--dictionary", self.dictionary]
        return opts


#: Shipped calibration recordings: ``calib-hle`` is the HLE rig, 20 laser views from 40 to 90 mm with tilts
#: up to ±30°, 40 intrinsics views, in-vivo sensor noise and dot look (speckle, halo), no endoscope mask.
#: ``calib-hle-small`` is a harder case: a small ChArUco board (5 × 8 squares of 3 mm, 15 × 24 mm, with a
#: 0.5 mm white border: dots beyond it fall off the board), intrinsics views at 40–65 mm, laser views at
#: 45–85 mm in which grid columns x = 0–2 never enter the image. ``calib-hle-noend`` is ``calib-hle-small``
#: with a narrower board (4 × 8 squares, 12 × 24 mm) and laser views at 55–75 mm: no laser view shows an end
#: of the dot pattern along x (columns x = 0–3 never enter the image, and where column x = 17 is seen, the
#: place of an 18th lies off the board), so the x index needs a nominal rig (``calibrate laser --nominal``).
CALIBRATION_PRESETS: dict[str, CalibrationSimSpec] = {
    "calib-hle": CalibrationSimSpec(name="calib-hle"),
    "calib-hle-small": CalibrationSimSpec(
        name="calib-hle-small",
        squares=(5, 8),
        square_mm=3.0,
        marker_mm=2.25,
        margin_mm=0.5,
        laser_depth_mm=(45.0, 85.0),
        camera_depth_mm=(40.0, 65.0),
        seed=2024,
    ),
    "calib-hle-noend": CalibrationSimSpec(
        name="calib-hle-noend",
        squares=(4, 8),
        square_mm=3.0,
        marker_mm=2.25,
        margin_mm=0.5,
        laser_depth_mm=(55.0, 75.0),
        camera_depth_mm=(40.0, 65.0),
        seed=2024,
    ),
}


def calibration_preset(name: str) -> CalibrationSimSpec:
    """The shipped calibration preset ``name`` (``"calib-hle"`` or ``"preset:calib-hle"``)."""
    bare = name.removeprefix(PRESET_PREFIX)
    try:
        return CALIBRATION_PRESETS[bare]
    except KeyError:
        raise ValueError(
            f"unknown calibration preset {bare!r}; presets: {', '.join(sorted(CALIBRATION_PRESETS))}"
        ) from None


def resolve_calibration_spec_argument(value: str | os.PathLike[str]) -> tuple[str, str | Path]:
    """What a calibration spec argument names: ``("preset", name)`` or ``("file", path)``, by the rule of rigs
    and benchmark specs.

    - ``preset:NAME`` is always the shipped preset (an unknown name is an error listing the presets);
    - a path object, or text with a path separator or a suffix (``./calib-hle``, ``calib.toml``), is a path;
    - a bare preset name (``calib-hle``) is the preset, unless a file or folder of that name exists in the
      current folder: then it is ambiguous and refused, saying how to choose;
    - any other bare name is a path, refused if there is no such file.
    """
    kind, what = resolve_name_or_path(
        value,
        CALIBRATION_PRESETS,
        prefix=PRESET_PREFIX,
        label="a calibration preset",
        unknown="calibration preset",
    )
    if kind == "missing":
        raise ValueError(
            f"{value!r} is neither a calibration preset ({', '.join(sorted(CALIBRATION_PRESETS))}) nor a "
            f"file (a spec file is named by a path such as ./{value} or {value}.toml)"
        )
    return ("preset", what) if kind == "name" else ("file", what)


def load_calibration_spec(name_or_path: str | os.PathLike[str], **overrides: Any) -> CalibrationSimSpec:
    """A preset by name, or a TOML file whose keys are :class:`CalibrationSimSpec` fields (strict; a ``base``
    key names the preset it starts from, default ``calib-hle``); ``overrides`` replace fields.

    Which of the two a value names follows :func:`resolve_calibration_spec_argument`."""
    import tomllib

    from vocalgrid.datasets import FileFormatError

    kind, what = resolve_calibration_spec_argument(name_or_path)
    if kind == "preset":
        spec = CALIBRATION_PRESETS[str(what)]
    else:
        path = Path(what)
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise FileFormatError(path, None, f"not TOML ({error})") from None
        except OSError as error:
            folder = "is a folder, not a calibration spec file (give a .toml file)"
            raise unreadable_file_error(path, error, folder=folder) from None
        base_name = table.pop("base", "calib-hle")
        if not isinstance(base_name, str):
            raise FileFormatError(
                path,
                "base",
                f"must be a preset name ({', '.join(sorted(CALIBRATION_PRESETS))}), got {base_name!r}",
            )
        try:
            base = calibration_preset(base_name)
        except ValueError as error:
            raise FileFormatError(path, "base", str(error)) from None
        spec = build_dataclass(CalibrationSimSpec, table, path=path, where="", base=base)
    try:
        return dataclasses.replace(spec, **overrides) if overrides else spec
    except ValueError as error:
        raise ValueError(f"calibration spec {spec.name}: {error}") from None


# ------------------------------------------------------------------------------------------------ poses


def _grid_centre(rig: Rig, depth_mm: float) -> np.ndarray:
    origins, directions = rig.beams()
    axis = directions.mean(axis=0)
    axis /= np.linalg.norm(axis)
    o = origins.mean(axis=0)
    return o + (depth_mm - o[2]) / axis[2] * axis


def view_poses(
    spec: CalibrationSimSpec, rig: Rig, rng: np.random.Generator
) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """``R_cam_from_board``, ``t_cam_from_board_mm`` of every view: ``{"camera": [...], "laser": [...]}``.

    Laser views centre the board's pattern on the grid's centre; intrinsics views put it at random
    positions of the image (so that corners are seen everywhere)."""
    board = spec.board()
    w, h = board.size_mm
    poses: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {"camera": [], "laser": []}
    depths = (
        np.linspace(*spec.laser_depth_mm, spec.laser_views)
        if spec.laser_views > 1
        else np.array([np.mean(spec.laser_depth_mm)] * spec.laser_views)
    )
    cam = rig.camera
    for depth in depths:
        tilt = rng.uniform(-spec.max_tilt_deg, spec.max_tilt_deg, 2)
        R = Rotation.from_euler("xy", tilt, degrees=True).as_matrix()
        centre = _grid_centre(rig, float(depth))
        poses["laser"].append((R, centre - R @ np.array([w / 2, h / 2, 0.0])))
    for _ in range(spec.camera_views):
        depth = rng.uniform(*spec.camera_depth_mm)
        tilt = rng.uniform(-spec.max_tilt_deg, spec.max_tilt_deg, 2)
        roll = rng.uniform(-20.0, 20.0)
        R = Rotation.from_euler("xyz", [tilt[0], tilt[1], roll], degrees=True).as_matrix()
        target = np.array([rng.uniform(0.0, cam.width_px - 1.0), rng.uniform(0.0, cam.height_px - 1.0)])
        ray = cam.unproject(target)
        centre = ray * depth / ray[2]
        poses["camera"].append((R, centre - R @ np.array([w / 2, h / 2, 0.0])))
    return poses


# ------------------------------------------------------------------------------------------------ scene


class BoardScene:
    """A Mitsuba scene: the textured board quad, the endoscope light and the rig's laser grid.

    Parameters
    ----------
    rig : Rig
    spec : CalibrationSimSpec
    beam_powers : (N,) array
    """

    def __init__(self, rig: Rig, spec: CalibrationSimSpec, beam_powers: np.ndarray) -> None:
        mi = import_mitsuba()
        self.rig = rig
        self.spec = spec
        board = spec.board()
        scale = spec.texture_px_per_mm
        pattern = board.render(scale).astype(np.float32) / 255.0
        margin_px = int(round(spec.margin_mm * scale))
        texture = np.pad(pattern, margin_px, mode="constant", constant_values=1.0)
        albedo = spec.black_reflectance + (spec.white_reflectance - spec.black_reflectance) * texture
        self.margin_mm = margin_px / scale
        w, h = texture.shape[1] / scale, texture.shape[0] / scale
        x0 = y0 = -self.margin_mm
        # quad corners in the board frame and their texture coordinates (u right, v down the image rows)
        self._corners_board = np.array(
            [[x0, y0, 0.0], [x0 + w, y0, 0.0], [x0 + w, y0 + h, 0.0], [x0, y0 + h, 0.0]]
        )
        texcoords = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=np.float32)
        bsdf = mi.load_dict(
            {
                "type": "diffuse",
                "reflectance": {
                    "type": "bitmap",
                    "bitmap": mi.Bitmap(np.ascontiguousarray(albedo[:, :, None])),
                    "raw": True,
                    "filter_type": "bilinear",
                    "wrap_mode": "clamp",
                },
            }
        )
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh("board", 4, 2, props=props, has_vertex_normals=False, has_vertex_texcoords=True)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(self._corners_board.astype(np.float32).ravel())
        params["faces"] = mi.UInt32(
            np.array([0, 2, 1, 0, 3, 2], dtype=np.uint32)
        )  # normal towards the camera (−z of the board)
        params["vertex_texcoords"] = mi.Float(texcoords.ravel())
        params.update()
        appearance = AppearanceParams(light_intensity=spec.light_intensity)
        light_origin = np.asarray(appearance.light_offset_mm, dtype=float)
        self.scene = mi.load_dict(
            {
                "type": "scene",
                "board": mesh,
                "endoscope_light": {
                    "type": "spot",
                    "intensity": {
                        "type": "uniform",
                        "value": float(appearance.light_intensity) * _LIGHT_UNIT,
                    },
                    "cutoff_angle": math.degrees(appearance.light_cutoff_rad),
                    "beam_width": 0.7 * math.degrees(appearance.light_cutoff_rad),
                    "to_world": mi.ScalarTransform4f().look_at(
                        origin=light_origin.tolist(),
                        target=(light_origin + [0.0, 0.0, 1.0]).tolist(),
                        up=[0.0, -1.0, 0.0],
                    ),
                },
                "laser": build_laser_emitter(
                    rig.projector,
                    beam_fwhm_mm=spec.laser.beam_fwhm_mm,
                    beam_powers=beam_powers,
                    beam_divergence_rad=spec.laser.beam_divergence_rad,
                ),  # fmt: skip
            }
        )
        self.params = mi.traverse(self.scene)
        self.rays = RayCamera(rig.camera, spp=spec.spp)
        self._tissue = mi.load_dict({"type": "path", "max_depth": 2})
        self._laser = laser_integrator()

    def set_pose(self, R_cam_from_board: np.ndarray, t_cam_from_board_mm: np.ndarray) -> None:
        mi = import_mitsuba()
        corners = self._corners_board @ np.asarray(R_cam_from_board).T + np.asarray(t_cam_from_board_mm)
        self.params["board.vertex_positions"] = mi.Float(corners.astype(np.float32).ravel())
        self.params.update()

    def _only(self, emitter: str) -> None:
        for name in ("endoscope_light", "laser"):
            self.params[f"{name}.sampling_weight"] = 1.0 if name == emitter else 0.0
        self.params.update()

    def render_board(self, *, seed: int) -> np.ndarray:
        """(H, W) float32 radiance under the endoscope light only."""
        self._only("endoscope_light")
        return self.rays.render(self.scene, self._tissue, seed=seed)

    def render_laser(self, *, seed: int) -> np.ndarray:
        """(H, W) float32 radiance of the laser grid only."""
        self._only("laser")
        return self.rays.render(self.scene, self._laser, seed=seed)


# ------------------------------------------------------------------------------------------------ driver


@dataclass(frozen=True)
class CalibrationSimResult:
    """Where :func:`simulate_calibration` wrote things."""

    out_dir: Path
    camera_images: tuple[Path, ...]
    laser_views: tuple[Path, ...]
    truth_rig: Path
    truth: Path


def _write_png(path: Path, image: np.ndarray) -> None:
    def write(tmp: Path) -> None:
        if not write_image_file(tmp, image):
            raise OSError(f"could not write {path}")

    atomic_path(path, write)


def simulate_calibration(
    spec: CalibrationSimSpec,
    out_dir: str | Path,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> CalibrationSimResult:
    """Render the intrinsics views and the laser views of ``spec`` into ``out_dir`` with the truth.

    All randomness comes from ``spec.seed`` (poses, beam powers, render seeds, noise): same spec, same bytes.
    """
    rig = load_spec_rig(spec.rig)
    problems = render_size_problems(
        max(1, spec.laser_views * (2 if spec.paired else 1) + spec.camera_views), rig.camera.image_shape
    )
    if problems:
        raise ValueError(f"calibration spec {spec.name}: {problems[0]}")
    out = check_output_folder(out_dir)  # refuses a file, a path under a file, a folder that cannot be written
    refuse_links_out_of(out, ("camera", "views"))  # the pictures go there: never through a link out of --out
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(spec.seed).spawn(4)]
    pose_rng, power_rng, render_rng, noise_rng = streams
    poses = view_poses(spec, rig, pose_rng)
    powers = spec.laser.beam_powers(rig.projector.n_beams, power_rng)
    scene = BoardScene(rig, spec, powers)
    total = len(poses["camera"]) + len(poses["laser"])
    done = 0
    exposure: float | None = None
    camera_paths, view_paths, truth_views = [], [], []
    no_laser = np.zeros(rig.camera.image_shape, np.float32)
    cam = rig.camera

    def expose(board: np.ndarray) -> float:
        level = float(np.percentile(board, 98)) if board.size else 0.0  # the white paper, not saturated
        return spec.exposure_target / level if level > 0 else 1.0

    board = spec.board()
    corners = board.corner_xyz_mm()
    for kind in ("laser", "camera"):
        for k, (R, t) in enumerate(poses[kind]):
            scene.set_pose(R, t)
            seeds = render_rng.integers(0, 2**32, 2)
            radiance = scene.render_board(seed=int(seeds[0]))
            exposure = expose(radiance)  # auto exposure per view, as the camera would
            radiance *= exposure
            record: dict[str, Any] = {
                "kind": kind,
                "exposure_scale": exposure,
                "R_cam_from_board": R.tolist(),
                "t_cam_from_board_mm": t.tolist(),
            }
            uv = cam.project(corners @ R.T + t)
            record["corners_in_image"] = int(cam.contains(uv).sum())
            if kind == "camera":
                name = f"cam-{k:03d}"
                frame = compose_frame(radiance, no_laser, sensor=spec.sensor, look=spec.look, rng=noise_rng)
                path = out / "camera" / f"{name}.png"
                _write_png(path, frame)
                camera_paths.append(path)
            else:
                name = f"view-{k:03d}"
                laser = scene.render_laser(seed=int(seeds[1])) * exposure
                _, hits = Plane(point_mm=t, normal=R[:, 2]).intersect(*rig.beams())
                dots = cam.project(hits)
                record["dots_uv_px"] = np.where(np.isfinite(dots), dots, -1.0).round(4).tolist()
                record["dots_in_image"] = int(cam.contains(dots).sum())
                if spec.paired:
                    board_frame = compose_frame(
                        radiance, no_laser, sensor=spec.sensor, look=spec.look, rng=noise_rng
                    )
                    laser_frame = compose_frame(
                        radiance * np.float32(spec.ambient_in_laser),
                        laser,
                        sensor=spec.sensor,
                        look=spec.look,
                        rng=noise_rng,
                    )
                    _write_png(out / "views" / f"{name}_board.png", board_frame)
                    _write_png(out / "views" / f"{name}_laser.png", laser_frame)
                    view_paths.append(out / "views" / f"{name}_laser.png")
                else:
                    frame = compose_frame(radiance, laser, sensor=spec.sensor, look=spec.look, rng=noise_rng)
                    _write_png(out / "views" / f"{name}.png", frame)
                    view_paths.append(out / "views" / f"{name}.png")
            record["name"] = name
            truth_views.append(record)
            done += 1
            if progress is not None:
                progress(done, total)
    truth_rig = out / "rig-truth.json"
    write_rig_json(
        rig, truth_rig, provenance_record=provenance(seed=spec.seed, extra={"calibration_spec": spec.name})
    )
    truth_path = out / "truth.json"
    document = {
        "format": "vocalgrid.calibration-truth",
        "format_version": "1.0.0",
        "spec": dataclasses.asdict(spec),
        "board_options": spec.board_options(),
        "grid_shape": list(rig.grid_shape),
        "views": truth_views,
        "provenance": provenance(seed=spec.seed),
    }
    write_json(truth_path, document, indent=1)
    return CalibrationSimResult(
        out_dir=out,
        camera_images=tuple(camera_paths),
        laser_views=tuple(view_paths),
        truth_rig=truth_rig,
        truth=truth_path,
    )
