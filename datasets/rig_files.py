"""Rig files: our versioned rig JSON, the HLE JSON pair and the MATLAB ``cam`` / ``lsr`` structs.

Every reader validates what it reads and raises :class:`FileFormatError` naming the file and the field;
``docs/format.md`` describes the layouts. :func:`load_rig` takes any of them (or an embedded preset name).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.geometry import (
    CENTRINGS,
    DISTORTION_MODELS,
    RIG_PRESETS,
    BeamLineLaserProjector,
    Camera,
    LaserProjector,
    ParametricLaserProjector,
    Rig,
    camera_range_problems,
    rig_preset,
)
from vocalgrid.toolkit.geometry.projector import GRID_SIDE_RANGE

from ._files import (
    FileFormatError,
    damaged_file_error,
    parse_format_version,
    provenance,
    read_json_object,
    resolve_name_or_path,
    write_json,
)

__all__ = [
    "RIG_FORMAT",
    "RIG_FORMAT_VERSION",
    "DEFAULT_IMAGE_SIZE_PX",
    "read_rig_json",
    "write_rig_json",
    "rig_to_dict",
    "rig_from_dict",
    "read_hle_camera",
    "read_hle_laser",
    "write_hle_pair",
    "read_matlab_calibration",
    "read_camera",
    "read_projector",
    "CAMERA_FORMAT",
    "camera_to_dict",
    "camera_from_dict",
    "hle_camera_parameters",
    "write_camera_json",
    "load_rig",
    "PRESET_PREFIX",
    "resolve_rig_argument",
    "describe_rig_argument",
]

RIG_FORMAT = "vocalgrid.rig"
RIG_FORMAT_VERSION = "1.1.0"
#: A camera alone (what ``vocalgrid calibrate camera`` writes for a model the HLE camera layout cannot hold).
CAMERA_FORMAT = "vocalgrid.camera"
CAMERA_FORMAT_VERSION = "1.0.0"
#: HLE and MATLAB calibration files store no image size; the high-speed camera's frames are 256 × 512.
DEFAULT_IMAGE_SIZE_PX = (256, 512)

_UNITS = {"length": "mm", "angle": "rad", "pixel": "px"}
_CONVENTIONS = {
    "camera_frame": "OpenCV: x right, y down, z forward",
    "pixel_origin": "(0, 0) is the centre of the top-left pixel; uv = (column, row)",
    "beam_index": "beam (x, y), flat index n = x*Y + y",
    "projector_parametric": "direction ∝ R_cam_from_lpu · [s·tan(i_x·α), s·tan(i_y·α), 1], s = -1 if "
                            "mirrored",
}


# ------------------------------------------------------------------------------------------- field access


class _Fields:
    """Typed access to the keys of one JSON object / MATLAB struct, with errors naming file and field."""

    def __init__(self, path: Path, data: Any, prefix: str = "") -> None:
        self.path, self.prefix = path, prefix
        if not isinstance(data, dict):
            raise FileFormatError(
                path, prefix.rstrip(".") or None, f"expected an object, got {type(data).__name__}"
            )
        self.data = data

    def name(self, key: str) -> str:
        return self.prefix + key

    def error(self, key: str, message: str) -> FileFormatError:
        return FileFormatError(self.path, self.name(key), message)

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str) -> Any:
        if key not in self.data:
            raise self.error(key, "missing")
        return self.data[key]

    def sub(self, key: str) -> _Fields:
        return _Fields(self.path, self.get(key), self.name(key) + ".")

    def array(self, key: str, shape: tuple[int | None, ...], *, finite: bool = True) -> np.ndarray:
        value = self.get(key)
        try:
            array = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise self.error(
                key, f"must be numbers with shape {_shape(shape)}, got {_short(value)}"
            ) from None
        if any(isinstance(v, bool) for v in _leaves(value)):
            raise self.error(key, "must hold numbers, not true/false")
        if array.ndim != len(shape) or any(w is not None and g != w for g, w in zip(array.shape, shape)):
            raise self.error(key, f"must have shape {_shape(shape)}, got shape {array.shape}")
        if finite and not np.all(np.isfinite(array)):
            raise self.error(key, "must be finite (found NaN or infinity)")
        return array

    def number(self, key: str) -> float:
        return float(self.array(key, ()))

    def integers(self, key: str, count: int) -> tuple[int, ...]:
        array = self.array(key, (count,))
        if not np.all(array == np.round(array)) or np.any(array < 1):
            raise self.error(key, f"must be {count} positive integers, got {array.tolist()}")
        return tuple(int(v) for v in array)

    def string(self, key: str, choices: dict[str, Any] | tuple[str, ...] | None = None) -> str:
        value = self.get(key)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {_short(value)}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {sorted(choices)}, got {value!r}")
        return value

    def boolean(self, key: str) -> bool:
        value = self.get(key)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {_short(value)}")
        return value

    def build(self, key: str, factory: Any, **kwargs: Any) -> Any:
        """Call a validating constructor and turn its ``ValueError`` into a :class:`FileFormatError`."""
        try:
            return factory(**kwargs)
        except ValueError as error:
            raise FileFormatError(
                self.path, self.name(key) if key else (self.prefix.rstrip(".") or None), str(error)
            ) from None


def _leaves(value: Any) -> list[Any]:
    if isinstance(value, (list, tuple)):
        return [leaf for item in value for leaf in _leaves(item)]
    return [value]


def _shape(shape: tuple[int | None, ...]) -> str:
    if not shape:
        return "() (a single number)"
    return (
        "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    )


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_rotation(fields: _Fields, key: str, rotation: np.ndarray) -> None:
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > 1e-6:
        raise fields.error(key, f"is not a rotation matrix: not orthonormal (max |RᵀR − I| = {error:.3g})")
    if np.linalg.det(rotation) < 0:
        raise fields.error(key, "is not a rotation matrix: determinant −1 (a reflection)")


def _camera_from(
    fields: _Fields,
    *,
    K: np.ndarray,
    distortion: np.ndarray,
    image_size_px: tuple[int, int],
    key: str,
    distortion_key: str,
    size_key: str | None,
    distortion_model: str = "opencv5",
) -> Camera:
    """Build the camera, refusing values outside the sane ranges (``camera_range_problems``) by field name.

    ``size_key`` names where the image size came from (``None``: the caller's ``image_size_px`` / default).
    """
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise fields.error(key, f"focal lengths must be positive, got fx = {K[0, 0]:g}, fy = {K[1, 1]:g}")
    problems = camera_range_problems(
        fx_px=K[0, 0], fy_px=K[1, 1], cx_px=K[0, 2], cy_px=K[1, 2],
        width_px=image_size_px[0], height_px=image_size_px[1], distortion=distortion,
        distortion_model=distortion_model,
    )  # fmt: skip
    for name, message in problems:
        if name in ("width_px", "height_px"):
            if size_key is None:
                raise ValueError(
                    f"image size {image_size_px[0]}x{image_size_px[1]}: {message} (see --image-size)"
                )
            raise fields.error(size_key, message)
        raise fields.error(distortion_key if name in DISTORTION_MODELS[distortion_model] else key, message)
    return fields.build(
        key,
        Camera.from_matrix,
        K=K,
        distortion=distortion,
        image_size_px=image_size_px,
        distortion_model=distortion_model,
    )


def _grid(fields: _Fields, key: str, grid: tuple[int, ...]) -> tuple[int, int]:
    low, high = GRID_SIDE_RANGE
    if any(side > high for side in grid):
        raise fields.error(
            key, f"{grid[0]} × {grid[1]} beams is outside the sane range {low} … {high} beams per side"
        )
    return grid[0], grid[1]


# ------------------------------------------------------------------------------------------- our rig JSON


def camera_to_dict(camera: Camera) -> dict[str, Any]:
    """The ``camera`` block of our rig JSON (``model`` is the distortion model, :data:`DISTORTION_MODELS`).

    Parameters
    ----------
    camera : Camera
        The camera.

    Returns
    -------
    dict
        ``{"model": str, "K": 3 × 3 list (px), "distortion": list of the model's coefficients,
        "image_size_px": [W, H]}``.
    """
    return {
        "model": camera.distortion_model,
        "K": camera.K.tolist(),
        "distortion": list(camera.distortion),
        "image_size_px": list(camera.image_size_px),
    }


def _camera_from_block(fields: _Fields) -> Camera:
    """Read a ``camera`` block; ``model`` absent (files before 1.1.0 could leave it out) is ``opencv5``."""
    model = fields.string("model", tuple(DISTORTION_MODELS)) if fields.has("model") else "opencv5"
    size = fields.integers("image_size_px", 2)
    return _camera_from(
        fields,
        K=fields.array("K", (3, 3)),
        distortion=fields.array("distortion", (len(DISTORTION_MODELS[model]),)),
        image_size_px=(size[0], size[1]),
        key="K",
        distortion_key="distortion",
        size_key="image_size_px",
        distortion_model=model,
    )


def write_camera_json(camera: Camera, path: os.PathLike[str] | str, *,
                      provenance_record: dict[str, Any] | None = None,
                      extra: dict[str, Any] | None = None) -> None:  # fmt: skip
    """Write a camera alone (``format = "vocalgrid.camera"``: the rig JSON's ``camera`` block, units,
    provenance) atomically; :func:`read_camera` and every ``--camera`` read it. ``extra`` keys are added at
    the top level.

    Parameters
    ----------
    camera : Camera
        The camera (any distortion model).
    path : str or os.PathLike
        The target ``.json`` file.
    provenance_record : dict, optional
        Keyword-only: the provenance (JSON-able); default: :func:`~vocalgrid.datasets.files.provenance`.
    extra : dict, optional
        Keyword-only: further top-level keys; they would replace ``format``, ``format_version``, ``units``
        or ``camera`` of the same name (never ``provenance``), so keep their names apart.
    """
    write_json(path, {"format": CAMERA_FORMAT, "format_version": CAMERA_FORMAT_VERSION, "units": dict(_UNITS),
                      "camera": camera_to_dict(camera), **(extra or {}),
                      "provenance": (provenance_record if provenance_record is not None
                                     else provenance())})  # fmt: skip


def rig_to_dict(rig: Rig, *, provenance_record: dict[str, Any] | None = None) -> dict[str, Any]:
    """The rig as our rig-JSON document (a plain dict).

    Parameters
    ----------
    rig : Rig
        The rig (a parametric or a beam-line projector).
    provenance_record : dict, optional
        Keyword-only: the provenance (JSON-able); default: :func:`~vocalgrid.datasets.files.provenance`.

    Returns
    -------
    dict
        ``{"format", "format_version", "units", "conventions", "camera", "projector", "provenance"}``; the
        projector block holds ``grid_shape`` [X, Y] and either ``origin_mm`` (3,), ``R_cam_from_lpu``
        (3 × 3), ``beam_spacing_rad``, ``centring``, ``mirrored`` (``"parametric"``) or ``origins_mm``
        (X·Y × 3) and unit ``directions`` (X·Y × 3), flat order ``n = x·Y + y`` (``"beam_lines"``); lengths
        in mm, camera frame.
    """
    cam = rig.camera
    projector = rig.projector
    if isinstance(projector, ParametricLaserProjector):
        lpu: dict[str, Any] = {
            "model": "parametric",
            "grid_shape": list(projector.grid_shape),
            "origin_mm": projector.origin_mm.tolist(),
            "R_cam_from_lpu": projector.R_cam_from_lpu.tolist(),
            "beam_spacing_rad": projector.beam_spacing_rad,
            "centring": projector.centring,
            "mirrored": projector.mirrored,
        }
    elif isinstance(projector, BeamLineLaserProjector):
        lpu = {
            "model": "beam_lines",
            "grid_shape": list(projector.grid_shape),
            "origins_mm": projector.origins_mm.tolist(),
            "directions": projector.directions.tolist(),
        }
    else:  # pragma: no cover - only the two models exist
        raise ValueError(f"cannot write a projector of type {type(projector).__name__}")
    return {
        "format": RIG_FORMAT,
        "format_version": RIG_FORMAT_VERSION,
        "units": dict(_UNITS),
        "conventions": dict(_CONVENTIONS),
        "camera": camera_to_dict(cam),
        "projector": lpu,
        "provenance": provenance_record if provenance_record is not None else provenance(),
    }


def _document_fields(data: dict[str, Any], path: os.PathLike[str] | str, expected_format: str) -> _Fields:
    """``data``'s fields once its format, major version and units are checked (a rig or a camera document)."""
    fields = _Fields(Path(path), data)
    fmt = fields.get("format")
    if fmt != expected_format:
        raise fields.error("format", f"expected {expected_format!r}, got {_short(fmt)}")
    parse_format_version(fields.path, fields.get("format_version"), supported_major=1)
    if fields.has("units"):
        units = fields.sub("units")
        for key, unit in _UNITS.items():
            if units.has(key) and units.get(key) != unit:
                raise units.error(key, f"must be {unit!r}, got {_short(units.get(key))}")
    return fields


def rig_from_dict(data: dict[str, Any], path: os.PathLike[str] | str = "<rig>") -> Rig:
    """Validate a rig-JSON document and build the :class:`Rig`.

    Parameters
    ----------
    data : dict
        The parsed document (``format = "vocalgrid.rig"``, major version 1).
    path : str or os.PathLike
        The file it came from, for the error messages.

    Returns
    -------
    Rig
        The validated rig.

    Raises
    ------
    FileFormatError
        Another format or major version, units other than mm / rad / px, or a missing, mistyped or
        out-of-range field (not a rotation, non-unit directions, insane camera values, ...), named.
    """
    fields = _document_fields(data, path, RIG_FORMAT)
    camera = _camera_from_block(fields.sub("camera"))
    return Rig(camera=camera, projector=_projector_from_rig_json(fields.sub("projector")))


def _projector_from_rig_json(fields: _Fields) -> LaserProjector:
    model = fields.string("model", ("parametric", "beam_lines"))
    grid = _grid(fields, "grid_shape", fields.integers("grid_shape", 2))
    if model == "parametric":
        rotation = fields.array("R_cam_from_lpu", (3, 3))
        _check_rotation(fields, "R_cam_from_lpu", rotation)
        alpha = fields.number("beam_spacing_rad")
        if alpha <= 0:
            raise fields.error("beam_spacing_rad", f"must be positive, got {alpha:g}")
        return fields.build(
            "",
            ParametricLaserProjector,
            grid_shape=grid,
            origin_mm=fields.array("origin_mm", (3,)),
            R_cam_from_lpu=rotation,
            beam_spacing_rad=alpha,
            centring=fields.string("centring", CENTRINGS),
            mirrored=fields.boolean("mirrored"),
        )
    n = grid[0] * grid[1]
    directions = fields.array("directions", (n, 3))
    lengths = np.linalg.norm(directions, axis=-1)
    if np.any(np.abs(lengths - 1.0) > 1e-6):
        bad = int(np.argmax(np.abs(lengths - 1.0)))
        raise fields.error("directions", f"row {bad} is not a unit vector (length {lengths[bad]:.6g})")
    return fields.build(
        "",
        BeamLineLaserProjector,
        grid_shape=grid,
        origins_mm=fields.array("origins_mm", (n, 3)),
        directions=directions,
    )


def read_rig_json(path: os.PathLike[str] | str) -> Rig:
    """Read our rig JSON (``format = "vocalgrid.rig"``).

    Parameters
    ----------
    path : str or os.PathLike
        The rig ``.json`` file.

    Returns
    -------
    Rig
        The validated rig (see :func:`rig_from_dict`).

    Raises
    ------
    FileFormatError
        The file cannot be read as JSON, or the document is not a valid rig.
    """
    return rig_from_dict(read_json_object(path), path)


def write_rig_json(
    rig: Rig, path: os.PathLike[str] | str, *, provenance_record: dict[str, Any] | None = None
) -> None:
    """Write our rig JSON atomically, with provenance (``vocalgrid.write_rig``).

    Parameters
    ----------
    rig : Rig
        The camera + LPU to write.
    path : str or os.PathLike
        The JSON file (replaced only once complete); :func:`vocalgrid.load_rig` reads it back.
    provenance_record : dict, optional
        Provenance to store (JSON-able; default: :func:`~vocalgrid.datasets.files.provenance`).

    Examples
    --------
    >>> import json
    >>> rig = vg.load_rig("hle")
    >>> vg.write_rig(rig, "rig.json")
    >>> "provenance" in json.load(open("rig.json"))
    True
    >>> again = vg.load_rig("rig.json")
    >>> again.grid_shape, bool(np.isclose(again.camera.fx_px, rig.camera.fx_px))
    ((18, 18), True)
    """
    write_json(path, rig_to_dict(rig, provenance_record=provenance_record))


# ------------------------------------------------------------------------------------------- HLE JSON pair


def read_hle_camera(path: os.PathLike[str] | str, *, image_size_px: tuple[int, int] | None = None) -> Camera:
    """Read an HLE ``camera_calibration.json`` (``Intrinsic``, ``DistortionCoefficients``).

    The HLE file stores no image size: ``image_size_px`` (W, H), else an ``ImageSize`` key if present (which
    our writer adds), else 256 × 512.

    Parameters
    ----------
    path : str or os.PathLike
        The ``camera_calibration.json`` file.
    image_size_px : (int, int), optional
        Keyword-only: ``(width, height)`` px; when given, any ``ImageSize`` key is ignored.

    Returns
    -------
    Camera
        An ``opencv5`` camera. ``DistortionCoefficients`` may hold 4 (k3 = 0), 5, or 8 / 12 / 14 coefficients
        whose extra ones are all zero.

    Raises
    ------
    FileFormatError
        A missing or invalid key, or camera values outside the sane ranges.
    ValueError
        The ``image_size_px`` given is outside the sane range.
    """
    fields = _Fields(Path(path), read_json_object(path))
    return _hle_camera_from(fields, image_size_px)


def _hle_camera_from(fields: _Fields, image_size_px: tuple[int, int] | None) -> Camera:
    size_key = None
    if image_size_px is None:
        if fields.has("ImageSize"):
            image_size_px, size_key = fields.integers("ImageSize", 2), "ImageSize"
        else:
            image_size_px = DEFAULT_IMAGE_SIZE_PX
    distortion = fields.array("DistortionCoefficients", (None,))
    if distortion.size not in (4, 5, 8, 12, 14):
        raise fields.error(
            "DistortionCoefficients", f"must hold 4 or 5 OpenCV coefficients, got {distortion.size}"
        )
    if distortion.size > 5:
        if np.any(distortion[5:] != 0):
            raise fields.error(
                "DistortionCoefficients", "only the 5-coefficient model (k1, k2, p1, p2, k3) is supported"
            )
        distortion = distortion[:5]
    distortion = np.concatenate([distortion, np.zeros(5 - distortion.size)])
    return _camera_from(
        fields,
        K=fields.array("Intrinsic", (3, 3)),
        distortion=distortion,
        image_size_px=tuple(image_size_px),
        key="Intrinsic",
        distortion_key="DistortionCoefficients",
        size_key=size_key,
    )


def read_hle_laser(path: os.PathLike[str] | str) -> ParametricLaserProjector:
    """Read an HLE ``laser_calibration.json`` (``Rotation``, ``Translation``, ``Alpha``, ``Dimensions``).

    The HLE model is centring ``x − X/2`` and a mirrored grid (see ``docs/conventions.md``).

    Parameters
    ----------
    path : str or os.PathLike
        The ``laser_calibration.json`` file.

    Returns
    -------
    ParametricLaserProjector
        ``Dimensions`` [X, Y] beams, origin ``Translation`` (mm, camera frame), ``R_cam_from_lpu`` =
        ``Rotation``, ``beam_spacing_rad`` = ``Alpha``, ``centring="hle"``, ``mirrored=True``.

    Raises
    ------
    FileFormatError
        A missing or invalid key (``Rotation`` not a rotation, ``Alpha`` ≤ 0, ``Dimensions`` not two positive
        integers, ...).
    """
    fields = _Fields(Path(path), read_json_object(path))
    return _hle_laser_from(
        fields,
        rotation_key="Rotation",
        translation_key="Translation",
        alpha_key="Alpha",
        dims_key="Dimensions",
    )


def _hle_laser_from(
    fields: _Fields,
    *,
    rotation_key: str,
    translation_key: str,
    alpha_key: str,
    dims_key: str,
    default_dims: tuple[int, int] | None = None,
) -> ParametricLaserProjector:
    rotation = fields.array(rotation_key, (3, 3))
    _check_rotation(fields, rotation_key, rotation)
    translation = fields.array(translation_key, (None,)).ravel()
    if translation.size != 3:
        raise fields.error(translation_key, f"must hold 3 numbers, got {translation.size}")
    alpha = fields.number(alpha_key)
    if alpha <= 0:
        raise fields.error(alpha_key, f"must be positive, got {alpha:g}")
    if fields.has(dims_key) or default_dims is None:
        dims_array = fields.array(dims_key, (None,)).ravel()
        if dims_array.size != 2 or np.any(dims_array != np.round(dims_array)) or np.any(dims_array < 1):
            raise fields.error(dims_key, f"must be two positive integers [X, Y], got {dims_array.tolist()}")
        dims = _grid(fields, dims_key, (int(dims_array[0]), int(dims_array[1])))
    else:
        dims = default_dims
    return fields.build(
        alpha_key,
        ParametricLaserProjector,
        grid_shape=dims,
        origin_mm=translation,
        R_cam_from_lpu=rotation,
        beam_spacing_rad=alpha,
        centring="hle",
        mirrored=True,
    )


def hle_laser_parameters(projector: LaserProjector) -> dict[str, Any]:
    """The HLE ``laser_calibration.json`` content of a projector, exactly, or ``ValueError`` if it has no HLE
    form.

    A non-mirrored grid is written as the HLE mirrored grid turned by 180° about the central axis (identical
    beams); a symmetric centring or free beam lines cannot be written in the HLE layout.
    """
    if not isinstance(projector, ParametricLaserProjector):
        raise ValueError("the HLE layout holds only the parametric LPU model; this rig has free beam lines")
    if projector.centring != "hle":
        raise ValueError(
            "the HLE layout assumes the centring x − X/2; this rig uses the symmetric centring x − (X−1)/2, "
            "which the HLE formula cannot express exactly (write our rig JSON instead)"
        )
    rotation = (
        projector.R_cam_from_lpu
        if projector.mirrored
        else projector.R_cam_from_lpu @ np.diag([-1.0, -1.0, 1.0])
    )
    return {
        "Rotation": rotation.tolist(),
        "Translation": projector.origin_mm.tolist(),
        "Alpha": projector.beam_spacing_rad,
        "Dimensions": list(projector.grid_shape),
    }


def write_hle_pair(rig: Rig, camera_path: os.PathLike[str] | str, laser_path: os.PathLike[str] | str) -> None:
    """Write ``camera_calibration.json`` and ``laser_calibration.json`` in the HLE layout.

    The camera file gets an extra ``ImageSize`` [W, H] key (HLE readers ignore it; ours read it back). A rig
    the HLE layout cannot hold (free beam lines, the symmetric centring, a camera whose distortion model is
    not ``opencv5``) raises ``ValueError`` before anything is written.

    Parameters
    ----------
    rig : Rig
        The rig to write.
    camera_path : str or os.PathLike
        The target ``camera_calibration.json``.
    laser_path : str or os.PathLike
        The target ``laser_calibration.json``.
    """
    laser = hle_laser_parameters(rig.projector)  # raises before anything is written
    camera = hle_camera_parameters(rig.camera)
    write_json(camera_path, camera)
    write_json(laser_path, laser)


def hle_camera_parameters(camera: Camera) -> dict[str, Any]:
    """The HLE ``camera_calibration.json`` content of a camera (plus ``ImageSize``), or ``ValueError`` if its
    distortion model has no HLE form: the HLE camera file holds only OpenCV's 5-coefficient model.

    Parameters
    ----------
    camera : Camera
        The camera.

    Returns
    -------
    dict
        ``{"Intrinsic": 3 × 3 list (px), "DistortionCoefficients": [k1, k2, p1, p2, k3],
        "ImageSize": [W, H]}``.
    """
    if camera.distortion_model != "opencv5":
        raise ValueError(
            "the HLE camera file holds only OpenCV's 5-coefficient distortion model (k1, k2, p1, p2, k3); "
            f"this camera has the {camera.distortion_model} model ({', '.join(camera.distortion_names)}), "
            "which HLE tools would misread (write our rig JSON instead)"
        )
    return {
        "Intrinsic": camera.K.tolist(),
        "DistortionCoefficients": list(camera.distortion),
        "ImageSize": list(camera.image_size_px),
    }


# ------------------------------------------------------------------------------------------- MATLAB structs


def read_matlab_calibration(path: os.PathLike[str] | str) -> dict[str, Any]:
    """Read the MATLAB calibration structs ``cam`` (``A``, ``kc``) and/or ``lsr`` (``R``, ``t``, ``alpha``,
    ``lsrArrayDims``) from a ``.mat`` file (v5/v7 via SciPy, v7.3 via h5py).

    Returns a dict with the keys ``"cam"`` and/or ``"lsr"``, each a dict of the struct's fields as loaded.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mat`` file.

    Returns
    -------
    dict
        ``{"cam": {...}, "lsr": {...}}`` (either may be absent): each struct's fields as loaded, field name →
        value (a number or a numpy array as SciPy reads it; for v7.3 files numpy arrays, transposed back to
        MATLAB's order). The values are not checked here: :func:`read_camera` and :func:`read_projector` do.

    Raises
    ------
    FileFormatError
        The file is missing, not a MATLAB file, ``cam`` / ``lsr`` is not a struct, or it holds neither.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    structs = _read_mat_v5(path)
    if structs is None:
        structs = _read_mat_v73(path)
    if not ({"cam", "lsr"} & structs.keys()):
        raise FileFormatError(
            path, None, f"holds neither a 'cam' nor an 'lsr' struct (variables: {sorted(structs) or 'none'})"
        )
    return {name: value for name, value in structs.items() if name in ("cam", "lsr") and value is not None}


def _read_mat_v5(path: Path) -> dict[str, Any] | None:
    import scipy.io

    try:
        raw = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError:  # v7.3 (HDF5) files
        return None
    except Exception as error:  # scipy raises many types for garbage input
        try:
            head = path.read_bytes()[:128]
        except OSError as read_error:
            raise FileFormatError(path, None, f"cannot be read ({read_error.strerror})") from None
        if head[:8] == b"\x89HDF\r\n\x1a\n" or b"MATLAB 7.3" in head:
            return None
        raise FileFormatError(
            path, None, f"not a MATLAB .mat file ({type(error).__name__}: {error})"
        ) from None
    structs: dict[str, Any] = {name: None for name in raw if not name.startswith("__")}
    for name in ("cam", "lsr"):
        if name in raw:
            value = raw[name]
            if not hasattr(value, "_fieldnames"):
                raise FileFormatError(path, name, "must be a struct")
            structs[name] = {field: getattr(value, field) for field in value._fieldnames}
    return structs


def _read_mat_v73(path: Path) -> dict[str, Any]:
    try:
        import h5py
    except ImportError:  # pragma: no cover - h5py is a dependency of datasets
        raise FileFormatError(path, None, "is a MATLAB v7.3 file; install h5py to read it") from None
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise FileFormatError(path, None, f"not a MATLAB .mat file ({error})") from None
    structs: dict[str, Any] = {}
    with handle:
        try:
            for name in handle:
                if name.startswith("#"):
                    continue
                group = handle[name]
                if name in ("cam", "lsr") and isinstance(group, h5py.Group):
                    # MATLAB writes column-major arrays, so h5py sees them transposed.
                    structs[name] = {
                        key: np.array(group[key]).T for key in group if isinstance(group[key], h5py.Dataset)
                    }
                else:
                    structs[name] = None
        except (OSError, RuntimeError, KeyError) as error:  # damaged metadata or data
            raise damaged_file_error(path, error) from None
    return structs


def _matlab_camera(path: Path, cam: dict[str, Any], image_size_px: tuple[int, int] | None) -> Camera:
    fields = _Fields(
        path, {k: np.asarray(v, dtype=float).tolist() if _numeric(v) else v for k, v in cam.items()}, "cam."
    )
    if not fields.has("kc"):
        raise fields.error("kc", "missing")
    data = {
        "Intrinsic": fields.get("A") if fields.has("A") else None,
        "DistortionCoefficients": np.ravel(fields.get("kc")).tolist(),
    }
    if data["Intrinsic"] is None:
        raise fields.error("A", "missing")
    return _hle_camera_from(_Fields(path, data, "cam."), image_size_px or DEFAULT_IMAGE_SIZE_PX)


def _matlab_projector(path: Path, lsr: dict[str, Any]) -> ParametricLaserProjector:
    clean = {k: np.asarray(v, dtype=float).tolist() if _numeric(v) else v for k, v in lsr.items()}
    fields = _Fields(path, clean, "lsr.")
    return _hle_laser_from(
        fields,
        rotation_key="R",
        translation_key="t",
        alpha_key="alpha",
        dims_key="lsrArrayDims",
        default_dims=(18, 18),
    )


def _numeric(value: Any) -> bool:
    try:
        return np.asarray(value).dtype.kind in "biuf"
    except Exception:
        return False


# ------------------------------------------------------------------------------------------- one loader


def _kind(path: Path) -> str:
    if path.suffix.lower() == ".mat":
        return "mat"
    return "json"


def read_camera(path: os.PathLike[str] | str, *, image_size_px: tuple[int, int] | None = None) -> Camera:
    """Read a camera from an HLE camera JSON, our rig JSON, or a MATLAB file with a ``cam`` struct.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.mat`` file (by its suffix), else a JSON file: a ``vocalgrid.camera`` document, our rig JSON (any
        other document with a ``format`` key is read as one), or an HLE camera JSON (no ``format`` key).
    image_size_px : (int, int), optional
        Keyword-only: ``(width, height)`` px for files that store no size (MATLAB, HLE); ignored for our
        files, which store their own. Default for MATLAB: 256 × 512; for HLE see :func:`read_hle_camera`.

    Returns
    -------
    Camera
        The validated camera.

    Raises
    ------
    FileFormatError
        The file cannot be read, or a field is missing or invalid.
    """
    path = Path(path)
    if _kind(path) == "mat":
        structs = read_matlab_calibration(path)
        if "cam" not in structs:
            raise FileFormatError(path, "cam", "missing (this MATLAB file holds no camera struct)")
        return _matlab_camera(path, structs["cam"], image_size_px)
    data = read_json_object(path)
    if data.get("format") == CAMERA_FORMAT:
        return camera_from_dict(data, path)
    if "format" in data:
        rig = rig_from_dict(data, path)
        return rig.camera
    return _hle_camera_from(_Fields(path, data), image_size_px)


def camera_from_dict(data: dict[str, Any], path: os.PathLike[str] | str = "<camera>") -> Camera:
    """Validate a ``vocalgrid.camera`` document (:func:`write_camera_json`) and build the :class:`Camera`.

    Parameters
    ----------
    data : dict
        The parsed document (``format = "vocalgrid.camera"``, major version 1).
    path : str or os.PathLike
        The file it came from, for the error messages.

    Returns
    -------
    Camera
        The validated camera (``model`` absent: ``opencv5``).

    Raises
    ------
    FileFormatError
        Another format or major version, wrong units, or a missing or invalid field.
    """
    fields = _document_fields(data, path, CAMERA_FORMAT)
    return _camera_from_block(fields.sub("camera"))


def read_projector(path: os.PathLike[str] | str) -> LaserProjector:
    """Read an LPU from an HLE laser JSON, our rig JSON, or a MATLAB file with an ``lsr`` struct.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.mat`` file with an ``lsr`` struct (``lsrArrayDims`` absent: 18 × 18 beams), else a JSON file: our
        rig JSON (any document with a ``format`` key is read as one) or an HLE laser JSON.

    Returns
    -------
    LaserProjector
        The validated projector (HLE and MATLAB: a :class:`ParametricLaserProjector` in the HLE conventions).

    Raises
    ------
    FileFormatError
        The file cannot be read, or a field is missing or invalid.
    """
    path = Path(path)
    if _kind(path) == "mat":
        structs = read_matlab_calibration(path)
        if "lsr" not in structs:
            raise FileFormatError(path, "lsr", "missing (this MATLAB file holds no laser struct)")
        return _matlab_projector(path, structs["lsr"])
    data = read_json_object(path)
    if "format" in data:
        return rig_from_dict(data, path).projector
    return _hle_laser_from(
        _Fields(path, data),
        rotation_key="Rotation",
        translation_key="Translation",
        alpha_key="Alpha",
        dims_key="Dimensions",
    )


#: ``preset:NAME`` always names the embedded preset NAME, whatever lies in the current folder.
PRESET_PREFIX = "preset:"


def resolve_rig_argument(value: os.PathLike[str] | str) -> tuple[str, str | Path]:
    """What a rig argument names: ``("preset", name)`` or ``("file", path)``, by one explicit rule.

    - ``preset:NAME`` is always the embedded preset NAME (an unknown name is an error);
    - a path object, or text with a path separator or a suffix (``./hle``, ``rigs/a``, ``rig.json``), is a
      path;
    - a bare known preset name (``hle``) is the preset, unless a file or folder of that name exists in the
      current folder: then the value is ambiguous and refused, saying how to choose (``preset:hle`` or
      ``./hle``);
    - any other bare name is a path (a file without a suffix), refused if there is no such file.

    Parameters
    ----------
    value : str or os.PathLike
        The ``--rig`` argument.

    Returns
    -------
    (str, str or pathlib.Path)
        ``("preset", name)`` or ``("file", Path)``; the file is not checked to exist when the value has a
        separator or a suffix.

    Raises
    ------
    ValueError
        For an unknown ``preset:`` name, an ambiguous bare name, or a bare name that is neither.
    """
    kind, what = resolve_name_or_path(
        value, RIG_PRESETS, prefix=PRESET_PREFIX, label="the rig preset", unknown="rig preset"
    )
    if kind == "missing":
        raise ValueError(
            f"{value!r} is neither a file nor a rig preset (presets: {', '.join(sorted(RIG_PRESETS))}; a "
            f"file name has a suffix such as .json, or a path such as ./{value})"
        )
    return ("preset", what) if kind == "name" else ("file", what)


def describe_rig_argument(value: os.PathLike[str] | str) -> str:
    """``"preset 'hle'"`` or the path, for messages such as ``rig from …`` (same rule
    as :func:`resolve_rig_argument`).

    Parameters
    ----------
    value : str or os.PathLike
        The rig argument.

    Returns
    -------
    str
        ``"preset 'NAME'"`` or the path as text.

    Raises
    ------
    ValueError
        As :func:`resolve_rig_argument`.
    """
    kind, what = resolve_rig_argument(value)
    return f"preset '{what}'" if kind == "preset" else str(what)


def load_rig(
    rig: os.PathLike[str] | str | None = None,
    *,
    camera: os.PathLike[str] | str | None = None,
    laser: os.PathLike[str] | str | None = None,
    image_size_px: tuple[int, int] | None = None,
) -> Rig:
    """Load a rig from our rig JSON or a preset name (``rig``), or from a camera file plus a laser file.

    Parameters
    ----------
    rig : path or str, optional
        Our rig JSON (or a ``.mat`` file with both structs), or an embedded preset (``"hle"``,
        ``"preset:hle"``); :func:`resolve_rig_argument` states the rule that tells the two apart.
    camera, laser : path, optional
        An HLE camera / laser JSON pair, MATLAB files with ``cam`` / ``lsr`` structs, or mixes thereof.
    image_size_px : (W, H), optional
        Image size for camera files that do not store one (HLE, MATLAB); default 256 × 512. Refused with a
        preset or a rig file (they hold their own).

    Returns
    -------
    Rig
        The validated rig.

    Raises
    ------
    ValueError
        Both ``rig`` and a camera or laser file, neither a rig nor both files, ``image_size_px`` with a
        preset or a rig file, or a ``rig`` argument that names nothing (see :func:`resolve_rig_argument`).
    FileFormatError
        A file that cannot be read, is a folder, or holds a missing or invalid field.
    """
    if rig is not None:
        if camera is not None or laser is not None:
            raise ValueError("give either a rig, or a camera file and a laser file, not both")
        kind, what = resolve_rig_argument(rig)
        if kind == "preset":
            if image_size_px is not None:
                raise ValueError(
                    "image_size_px applies to camera files without an image size; a preset has its own"
                )
            return rig_preset(str(what))
        path = Path(what)
        if path.is_dir():
            raise FileFormatError(path, None, "is a folder, not a rig file")
        if _kind(path) == "mat":
            structs = read_matlab_calibration(path)
            if not {"cam", "lsr"} <= structs.keys():
                raise FileFormatError(path, None, "a MATLAB rig file needs both a 'cam' and an 'lsr' struct")
            return Rig(
                camera=_matlab_camera(path, structs["cam"], image_size_px),
                projector=_matlab_projector(path, structs["lsr"]),
            )
        data = read_json_object(path)
        if "format" not in data:
            hle_keys = {"Intrinsic", "Rotation"} & data.keys()
            hint = (
                " (it looks like an HLE file: load it as a camera file and a laser file)" if hle_keys else ""
            )
            raise FileFormatError(path, "format", f"missing: not a vocalgrid rig file{hint}")
        loaded = rig_from_dict(data, path)
        if image_size_px is not None:
            raise ValueError(
                "image_size_px applies to camera files without an image size; a rig file stores its own"
            )
        return loaded
    if camera is None or laser is None:
        raise ValueError("a rig needs either a rig file / preset, or both a camera file and a laser file")
    return Rig(camera=read_camera(camera, image_size_px=image_size_px), projector=read_projector(laser))
