"""The laser projection unit (LPU): a grid of collimated beams, as a parametric model or as free beam lines.

Beam ``(x, y)`` with ``0 ≤ x < X``, ``0 ≤ y < Y`` has the flat index ``n = x·Y + y`` (the HLE / Vocal3D
order). All positions and directions are in the camera frame (mm); see ``docs/conventions.md``.

The parametric model is the one the public HLE calibration files describe::

    origin          = t_cam_from_lpu_mm
    direction(x, y) ∝ R_cam_from_lpu · [σ·tan(i_x·α), σ·tan(i_y·α), 1]

with ``i = x − X/2`` (``centring="hle"``) or ``i = x − (X−1)/2`` (``centring="symmetric"``), α the angle
between neighbouring beams and ``σ = −1`` for the HLE's mirrored grid (``mirrored=True``). With ``σ = −1``
this is exactly the HLE/Vocal3D rule ``direction = −R·[tan(i_x·α), tan(i_y·α), −1]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..checks import as_float_array, check_number, require_finite, require_rotation

__all__ = ["Centring", "LaserProjector", "ParametricLaserProjector", "BeamLineLaserProjector", "CENTRINGS"]

Centring = Literal["hle", "symmetric"]
#: The accepted values of ``centring`` and the grid-centre offset each subtracts from an index along an axis
#: of n beams.
CENTRINGS: dict[str, object] = {"hle": lambda n: n / 2.0, "symmetric": lambda n: (n - 1) / 2.0}

#: Largest accepted deviation of a per-beam direction from unit length.
_UNIT_TOLERANCE = 1e-6


#: Sane range of each grid dimension X, Y (beams): 1 … 1000 (a 10⁶-beam grid; real LPUs have 18 × 18 or 31 ×
#: 31).
GRID_SIDE_RANGE = (1, 1000)
#: Largest distance of a beam origin from the camera centre (mm) that a rig may have: 10 m.
ORIGIN_REACH_MM = 1e4


def _check_origins(origins: np.ndarray, name: str) -> None:
    reach = float(np.max(np.linalg.norm(np.atleast_2d(origins), axis=-1))) if origins.size else 0.0
    if reach > ORIGIN_REACH_MM:
        raise ValueError(
            f"{name} lies {reach:g} mm from the camera, outside the sane range 0 … {ORIGIN_REACH_MM:g} mm"
        )


def _check_grid_shape(grid_shape: object, owner: str) -> tuple[int, int]:
    try:
        nx, ny = (int(v) for v in grid_shape)  # type: ignore[union-attr]
        exact = all(int(v) == v and not isinstance(v, bool) for v in grid_shape)  # type: ignore[union-attr]
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{owner}.grid_shape must be two positive integers (X, Y), got {grid_shape!r}"
        ) from error
    if not exact or nx < 1 or ny < 1:
        raise ValueError(f"{owner}.grid_shape must be two positive integers (X, Y), got {grid_shape!r}")
    low, high = GRID_SIDE_RANGE
    if nx > high or ny > high:
        raise ValueError(
            f"{owner}.grid_shape {nx} × {ny} is outside the sane range {low} … {high} beams per side"
        )
    return nx, ny


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False, kw_only=True)
class LaserProjector:
    """Common interface of the LPU models: a grid of ``X × Y`` beam lines in the camera frame.

    Subclasses implement :meth:`beams`. Use :class:`ParametricLaserProjector` or
    :class:`BeamLineLaserProjector`.
    """

    grid_shape: tuple[int, int]

    @property
    def n_beams(self) -> int:
        """Number of beams ``X·Y``."""
        return self.grid_shape[0] * self.grid_shape[1]

    def beams(self) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins (N, 3) mm and unit directions (N, 3), camera frame, flat order ``n = x·Y + y``."""
        raise NotImplementedError

    def flat_index(self, x: np.ndarray | int, y: np.ndarray | int) -> np.ndarray:
        """Flat beam index ``n = x·Y + y`` of grid indices ``(x, y)``."""
        return np.asarray(x) * self.grid_shape[1] + np.asarray(y)

    def grid_index(self, n: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices ``(x, y)`` of flat indices ``n``."""
        return np.divmod(np.asarray(n), self.grid_shape[1])

    def grid_xy(self) -> np.ndarray:
        """(N, 2) int array of ``(x, y)`` for every beam, in flat order."""
        x, y = self.grid_index(np.arange(self.n_beams))
        return np.stack([x, y], axis=-1)

    def to_beam_lines(self) -> BeamLineLaserProjector:
        """The same beams as a per-beam-line model."""
        origins_mm, directions = self.beams()
        return BeamLineLaserProjector(
            grid_shape=self.grid_shape, origins_mm=origins_mm, directions=directions
        )


@dataclass(frozen=True, eq=False, kw_only=True)
class ParametricLaserProjector(LaserProjector):
    """Point-source LPU: one origin, a rotation and the angle between neighbouring beams.

    Parameters
    ----------
    grid_shape : (int, int)
        Grid dimensions ``(X, Y)``, e.g. (18, 18) or (31, 31).
    origin_mm : (3,) array
        The common beam origin (virtual point source), camera frame, mm (``t_cam_from_lpu_mm``).
    R_cam_from_lpu : (3, 3) array
        Rotation from the LPU frame (z = central beam axis) to the camera frame; det +1.
    beam_spacing_rad : float
        α, the angle between neighbouring beams (rad, > 0).
    centring : {"hle", "symmetric"}
        Index offset: ``x − X/2`` (HLE) or ``x − (X−1)/2`` (symmetric, Fireflies).
    mirrored : bool
        ``True`` negates the tangent terms (the HLE files' convention: +x index moves the dot left).
    """

    origin_mm: np.ndarray
    R_cam_from_lpu: np.ndarray
    beam_spacing_rad: float
    centring: Centring = "hle"
    mirrored: bool = True

    def __post_init__(self) -> None:
        owner = "ParametricLaserProjector"
        object.__setattr__(self, "grid_shape", _check_grid_shape(self.grid_shape, owner))
        origin = as_float_array(self.origin_mm, (3,), f"{owner}.origin_mm")
        require_finite(origin, f"{owner}.origin_mm")
        _check_origins(origin, f"{owner}.origin_mm")
        rotation = as_float_array(self.R_cam_from_lpu, (3, 3), f"{owner}.R_cam_from_lpu")
        require_rotation(rotation, f"{owner}.R_cam_from_lpu")
        alpha = check_number(f"{owner}.beam_spacing_rad", self.beam_spacing_rad, low=0.0, low_open=True)
        half_fan = max(self.grid_shape) * alpha
        if half_fan >= math.pi / 2:
            raise ValueError(f"{owner}.beam_spacing_rad = {alpha!r} makes the fan wider than 180°")
        if self.centring not in CENTRINGS:
            raise ValueError(f"{owner}.centring must be one of {sorted(CENTRINGS)}, got {self.centring!r}")
        if not isinstance(self.mirrored, (bool, np.bool_)):
            raise ValueError(f"{owner}.mirrored must be true or false, got {self.mirrored!r}")
        object.__setattr__(self, "origin_mm", _frozen(origin))
        object.__setattr__(self, "R_cam_from_lpu", _frozen(rotation))
        object.__setattr__(self, "beam_spacing_rad", float(alpha))
        object.__setattr__(self, "mirrored", bool(self.mirrored))

    @property
    def central_axis(self) -> np.ndarray:
        """Unit direction of the LPU z axis (the grid centre) in the camera frame."""
        return self.R_cam_from_lpu[:, 2].copy()

    def centred_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Centred grid coordinates ``(i_x, i_y)`` per beam, flat order (floats)."""
        x, y = self.grid_index(np.arange(self.n_beams))
        offset = CENTRINGS[self.centring]
        return x - offset(self.grid_shape[0]), y - offset(self.grid_shape[1])  # type: ignore[operator]

    def directions_lpu(self) -> np.ndarray:
        """Unnormalised beam directions in the LPU frame, ``[σ·tan(i_x α), σ·tan(i_y α), 1]``, (N, 3)."""
        i_x, i_y = self.centred_indices()
        sign = -1.0 if self.mirrored else 1.0
        alpha = self.beam_spacing_rad
        return np.stack(
            [sign * np.tan(i_x * alpha), sign * np.tan(i_y * alpha), np.ones(self.n_beams)], axis=-1
        )

    def beams(self) -> tuple[np.ndarray, np.ndarray]:
        directions = self.directions_lpu() @ self.R_cam_from_lpu.T
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        origins = np.broadcast_to(self.origin_mm, directions.shape).copy()
        return origins, directions


@dataclass(frozen=True, eq=False, kw_only=True)
class BeamLineLaserProjector(LaserProjector):
    """Free LPU model: an origin and a unit direction per beam (for any diffraction pattern).

    Parameters
    ----------
    grid_shape : (int, int)
        Grid dimensions ``(X, Y)``.
    origins_mm : (N, 3) array
        A point on each beam line, camera frame, mm; ``N = X·Y``, flat order.
    directions : (N, 3) array
        Unit direction of each beam (pointing away from the LPU, into the scene).
    """

    origins_mm: np.ndarray
    directions: np.ndarray

    def __post_init__(self) -> None:
        owner = "BeamLineLaserProjector"
        grid = _check_grid_shape(self.grid_shape, owner)
        object.__setattr__(self, "grid_shape", grid)
        n = grid[0] * grid[1]
        origins = as_float_array(self.origins_mm, (n, 3), f"{owner}.origins_mm")
        directions = as_float_array(self.directions, (n, 3), f"{owner}.directions")
        require_finite(origins, f"{owner}.origins_mm")
        require_finite(directions, f"{owner}.directions")
        _check_origins(origins, f"{owner}.origins_mm")
        norms = np.linalg.norm(directions, axis=-1)
        worst = int(np.argmax(np.abs(norms - 1.0)))
        if abs(norms[worst] - 1.0) > _UNIT_TOLERANCE:
            raise ValueError(
                f"{owner}.directions[{worst}] must be a unit vector, got length {norms[worst]:.6g}"
            )
        object.__setattr__(self, "origins_mm", _frozen(origins))
        object.__setattr__(self, "directions", _frozen(directions / norms[:, None]))

    def beams(self) -> tuple[np.ndarray, np.ndarray]:
        return self.origins_mm.copy(), self.directions.copy()
