"""A moved rig: the small change between a rig's published calibration and the rig that made a recording.

Real rigs move between calibration and recording: the LPU rolls (and tilts a little) in its mount, the
sensor is read out with another crop, the LPU sits a little nearer or farther along the endoscope. A
:class:`RigPerturbation` names that change in four parts, and :func:`moved_rig` applies it to a rig:

``roll_rad``
    Rotation of the beam grid about the LPU's own central axis (the published ``R_cam_from_lpu[:, 2]``),
    through the LPU origin, right-handed. The central axis points into the scene, so a positive roll turns
    the projected lattice from ``u`` towards ``v``: clockwise as the image is shown (rows down).
``tilt_rad``, ``tilt_axis_rad``
    Rotation by ``tilt_rad`` about an axis through the LPU origin perpendicular to the central axis; the
    axis is ``cos φ·x_lpu + sin φ·y_lpu`` with ``φ = tilt_axis_rad`` and ``x_lpu``, ``y_lpu`` the published
    LPU frame's axes in the camera frame. It turns the central axis by ``|tilt_rad|``. Roll is applied
    first, then tilt (both about the published LPU's axes, so for small angles the order does not matter).
``principal_offset_px``
    ``(du, dv)`` added to the camera's principal point ``(cx, cy)``: the sensor read out with a crop
    shifted by ``(−du, −dv)`` px. Every point projects ``(du, dv)`` px away from where the published
    camera puts it (exactly: the OpenCV distortion acts before the principal point is added).
``baseline_change_mm``
    Translation of the LPU origin along the baseline (the unit vector from the camera centre to the LPU
    origin): the baseline becomes ``|t| + baseline_change_mm`` long, its direction unchanged.

The camera's focal lengths, distortion and image size, and the LPU's beam spacing and grid, do not change.
For a free beam-line LPU (:class:`~vocalgrid.toolkit.geometry.BeamLineLaserProjector`) the LPU origin is
the mean beam origin, the central axis the normalised mean beam direction, and the LPU's x axis the camera
x axis made perpendicular to it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..checks import check_number
from .projector import BeamLineLaserProjector, ParametricLaserProjector
from .rig import Rig

__all__ = ["RigPerturbation", "moved_rig"]

#: Shortest baseline (mm) that has a direction to change its length along.
_MIN_BASELINE_MM = 1e-9


def _axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle_rad`` about the unit vector ``axis``."""
    x, y, z = axis
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle_rad) * cross + (1.0 - math.cos(angle_rad)) * (cross @ cross)


def _lpu_frame(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """The LPU origin (3,) and its frame (3, 3), columns = LPU x, y, z (central axis) in the camera frame."""
    projector = rig.projector
    if isinstance(projector, ParametricLaserProjector):
        return projector.origin_mm.copy(), projector.R_cam_from_lpu.copy()
    origins, directions = projector.beams()
    z = directions.mean(axis=0)
    z /= np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:  # the mean beam runs along the camera x axis
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    return origins.mean(axis=0), np.stack([x, np.cross(z, x), z], axis=1)


@dataclass(frozen=True)
class RigPerturbation:
    """How a rig moved: LPU roll and tilt, crop offset of the principal point, baseline change.

    The parts are described in :mod:`vocalgrid.toolkit.geometry.moved`; :meth:`apply` gives the moved rig.
    All zeros (the default) is no change.

    Parameters
    ----------
    roll_rad : float
        Turn of the beam grid about the LPU's central axis (rad).
    tilt_rad : float
        Turn of the LPU about an axis perpendicular to its central axis (rad).
    tilt_axis_rad : float
        Direction φ of the tilt axis in the LPU's x–y plane, from its x axis (rad).
    principal_offset_px : (float, float)
        ``(du, dv)`` added to the principal point ``(cx, cy)`` (px).
    baseline_change_mm : float
        Change of the camera–LPU distance along the baseline (mm).
    """

    roll_rad: float = 0.0
    tilt_rad: float = 0.0
    tilt_axis_rad: float = 0.0
    principal_offset_px: tuple[float, float] = (0.0, 0.0)
    baseline_change_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("roll_rad", "tilt_rad", "tilt_axis_rad", "baseline_change_mm"):
            object.__setattr__(self, name, check_number(f"RigPerturbation.{name}", getattr(self, name)))
        try:
            offset = tuple(float(v) for v in self.principal_offset_px)
        except (TypeError, ValueError) as error:
            raise ValueError(
                "RigPerturbation.principal_offset_px must be (du, dv) in px, got "
                f"{self.principal_offset_px!r}"
            ) from error
        if len(offset) != 2 or not all(math.isfinite(v) for v in offset):
            raise ValueError(
                "RigPerturbation.principal_offset_px must be two finite numbers (du, dv), got "
                f"{self.principal_offset_px!r}"
            )
        object.__setattr__(self, "principal_offset_px", offset)

    @property
    def is_zero(self) -> bool:
        """Whether this is no change at all."""
        return not (
            self.roll_rad or self.tilt_rad or any(self.principal_offset_px) or self.baseline_change_mm
        )

    def apply(self, rig: Rig) -> Rig:
        """The rig moved by this perturbation (:func:`moved_rig`)."""
        return moved_rig(
            rig,
            roll_rad=self.roll_rad,
            tilt_rad=self.tilt_rad,
            tilt_axis_rad=self.tilt_axis_rad,
            principal_offset_px=self.principal_offset_px,
            baseline_change_mm=self.baseline_change_mm,
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (radians, px, mm; the keys are the field names)."""
        return {
            "roll_rad": self.roll_rad,
            "tilt_rad": self.tilt_rad,
            "tilt_axis_rad": self.tilt_axis_rad,
            "principal_offset_px": list(self.principal_offset_px),
            "baseline_change_mm": self.baseline_change_mm,
        }

    @classmethod
    def from_dict(cls, document: Mapping[str, Any]) -> RigPerturbation:
        """The inverse of :meth:`to_dict`; missing keys are zero.

        Raises
        ------
        ValueError
            For an unknown key or a value that is not a finite number (pair).
        """
        if not isinstance(document, Mapping):
            raise ValueError(
                f"a rig perturbation must be a mapping of its parts, got {type(document).__name__}"
            )
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(document) - set(known))
        if unknown:
            raise ValueError(
                f"unknown rig perturbation key(s) {', '.join(map(repr, unknown))}; known keys: "
                f"{', '.join(known)}"
            )
        values = dict(document)
        for name, value in values.items():
            items = value if name == "principal_offset_px" and isinstance(value, (list, tuple)) else [value]
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in items):
                raise ValueError(
                    f"rig perturbation {name} must be a "
                    f"number{' pair' if name == 'principal_offset_px' else ''}, got {value!r}"
                )
        return cls(**values)

    def describe(self) -> dict[str, object]:
        """A plain summary for printing (degrees at this user-facing edge)."""
        return {
            "roll_deg": math.degrees(self.roll_rad),
            "tilt_deg": math.degrees(self.tilt_rad),
            "tilt_axis_deg": math.degrees(self.tilt_axis_rad),
            "principal_offset_px": list(self.principal_offset_px),
            "baseline_change_mm": self.baseline_change_mm,
        }


def moved_rig(
    rig: Rig,
    *,
    roll_rad: float = 0.0,
    tilt_rad: float = 0.0,
    tilt_axis_rad: float = 0.0,
    principal_offset_px: tuple[float, float] = (0.0, 0.0),
    baseline_change_mm: float = 0.0,
) -> Rig:
    """``rig`` moved as a real rig moves between calibration and recording (see :class:`RigPerturbation`).

    Parameters
    ----------
    rig : Rig
        The published (calibrated) rig.
    roll_rad, tilt_rad, tilt_axis_rad : float
        LPU roll about its central axis, tilt about a perpendicular axis at angle ``tilt_axis_rad`` in the
        LPU's x–y plane (rad).
    principal_offset_px : (float, float)
        ``(du, dv)`` added to the principal point (px).
    baseline_change_mm : float
        Change of the camera–LPU distance, along the baseline (mm).

    Returns
    -------
    Rig
        The moved rig; ``rig`` itself when every part is zero.

    Raises
    ------
    ValueError
        For a baseline change of a rig whose LPU origin is the camera centre (no baseline direction), or a
        principal point moved outside the camera's sane range.

    Examples
    --------
    >>> from vocalgrid.toolkit.geometry import hle_rig
    >>> rig = hle_rig()
    >>> moved = moved_rig(rig, principal_offset_px=(20.0, -5.0), baseline_change_mm=1.0)
    >>> round(moved.camera.cx_px - rig.camera.cx_px, 6), round(moved.baseline_mm() - rig.baseline_mm(), 6)
    (20.0, 1.0)
    """
    perturbation = RigPerturbation(
        roll_rad=roll_rad,
        tilt_rad=tilt_rad,
        tilt_axis_rad=tilt_axis_rad,
        principal_offset_px=principal_offset_px,
        baseline_change_mm=baseline_change_mm,
    )
    if perturbation.is_zero:
        return rig
    camera = rig.camera
    du, dv = perturbation.principal_offset_px
    if du or dv:
        camera = dataclasses.replace(camera, cx_px=camera.cx_px + du, cy_px=camera.cy_px + dv)
    origin, frame = _lpu_frame(rig)
    roll = _axis_angle(np.array([0.0, 0.0, 1.0]), perturbation.roll_rad)
    phi = perturbation.tilt_axis_rad
    tilt = _axis_angle(np.array([math.cos(phi), math.sin(phi), 0.0]), perturbation.tilt_rad)
    turn = frame @ tilt @ roll @ frame.T  # camera frame: roll, then tilt, about the published LPU's axes
    shift = np.zeros(3)
    if perturbation.baseline_change_mm:
        length = float(np.linalg.norm(origin))
        if length < _MIN_BASELINE_MM:
            raise ValueError(
                "the LPU origin is the camera centre: there is no baseline to change the length of"
            )
        shift = perturbation.baseline_change_mm * origin / length
    projector = rig.projector
    turned = bool(perturbation.roll_rad or perturbation.tilt_rad)
    if not turned and not perturbation.baseline_change_mm:
        moved = projector  # the crop offset alone: the same LPU
    elif isinstance(projector, ParametricLaserProjector):
        rotation = _orthonormal(turn @ projector.R_cam_from_lpu) if turned else projector.R_cam_from_lpu
        moved = dataclasses.replace(projector, origin_mm=projector.origin_mm + shift, R_cam_from_lpu=rotation)
    else:
        origins, directions = projector.beams()
        directions = directions @ turn.T
        moved = BeamLineLaserProjector(
            grid_shape=projector.grid_shape,
            origins_mm=origin + (origins - origin) @ turn.T + shift,
            directions=directions / np.linalg.norm(directions, axis=1, keepdims=True),
        )
    return Rig(camera=camera, projector=moved)


def _orthonormal(matrix: np.ndarray) -> np.ndarray:
    """The nearest rotation (removes the rounding a product of rotations collects)."""
    u, _, vt = np.linalg.svd(matrix)
    return u @ vt
