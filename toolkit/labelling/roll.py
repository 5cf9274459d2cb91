"""The LPU's roll about its own axis, measured from one frame's lattice.

A rolled LPU turns the projected lattice in the image by about the roll, whatever the depth and the grid
index: the angle between the image lattice's step vectors and the ones the rig predicts there measures it
(:func:`lattice_roll_rad`). The labeller (:mod:`.ours`) labels a frame whose lattice is turned by more than
``ROLL_FIRST_DEG`` against the LPU rolled by that much, and fits the small turn that is left on top.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Rig
from ._common import EpipolarGeometry, compose_rotations, corrected_rig

__all__ = ["ROLL_FIRST_DEG", "MAX_ROLL_DEG", "compose_rotations", "lattice_roll_rad", "lpu_axis"]


#: A lattice turned by more than this against the rig's predicted one is labelled against the rolled LPU.
ROLL_FIRST_DEG = 1.5
#: The largest LPU roll :func:`lattice_roll_rad` fits (what moves in practice: up to ±10°).
MAX_ROLL_DEG = 12.0


def _lattice_angle(
    geometry: EpipolarGeometry, depth_mm: float, centre_uv: np.ndarray, basis: np.ndarray
) -> float:
    """Signed image angle (rad) from the rig's predicted grid steps near ``centre_uv`` to the image
    lattice's."""
    predicted, step_x, step_y = geometry.grid_steps_px(depth_mm)
    finite = np.flatnonzero(
        np.all(np.isfinite(predicted), axis=1)
        & np.all(np.isfinite(step_x), axis=1)
        & np.all(np.isfinite(step_y), axis=1)
    )
    if not finite.size:
        return math.nan
    centre = finite[cKDTree(predicted[finite]).query(centre_uv)[1]]
    angles = [
        math.atan2(a[0] * b[1] - a[1] * b[0], float(a @ b))
        for a, b in ((step_x[centre], basis[0]), (step_y[centre], basis[1]))
    ]
    return float(np.mean(angles))


def lpu_axis(rig: Rig) -> np.ndarray:
    """The LPU's central axis (3,), camera frame: the normalised mean beam direction (what a roll turns
    about).

    Parameters
    ----------
    rig : Rig
        Camera and LPU; beams with NaN directions are left out of the mean.

    Returns
    -------
    (3,) float array
        Unit vector (camera frame, dimensionless) along the mean beam direction.
    """
    _, directions = rig.beams()
    axis = np.nanmean(directions, axis=0)
    return axis / np.linalg.norm(axis)


def lattice_roll_rad(
    geometry: EpipolarGeometry, depth_mm: float, uv_px: np.ndarray, basis: np.ndarray
) -> np.ndarray | None:
    """The roll of the LPU about its own axis (rotation vector, rad, camera frame) that turns the rig's
    predicted lattice onto the image lattice ``basis`` (the image steps of one grid index along x and y,
    :class:`.lattice.LatticePatches`) at the dots ``uv_px``; None when they agree within ``ROLL_FIRST_DEG``
    or the roll needed lies beyond ``MAX_ROLL_DEG``.

    A single frame fixes the lattice's orientation whatever the depth and the grid index: the image angle
    is measured, then the roll that gives it found from the image turn of a trial roll (the two differ by
    the perspective of the LPU's axis against the camera's).

    Parameters
    ----------
    geometry : EpipolarGeometry
        The rig's epipolar geometry (:class:`._common.EpipolarGeometry`); its rig is the one rolled.
    depth_mm : float
        Working depth (camera z, mm) at which the rig's grid steps are predicted.
    uv_px : (M, 2) float array
        Dots of the lattice patch (distorted pixels, column/row); their median is where the angle is
        measured. Fewer than 6 dots give None.
    basis : (2, 2) float array
        The image lattice's steps (px): row 0 one grid index along x, row 1 along y
        (:attr:`.lattice.LatticePatches.basis`). Non-finite gives None.

    Returns
    -------
    (3,) float array or None
        Rotation vector (camera frame, rad) along :func:`lpu_axis`, of length the roll; None when the
        measured turn is under ``ROLL_FIRST_DEG`` or not finite, the roll does not follow from a trial
        (its image turn per roll outside 0.3 … 3) or it exceeds ``MAX_ROLL_DEG``.
    """
    if len(uv_px) < 6 or not np.all(np.isfinite(basis)):
        return None
    centre = np.median(uv_px, axis=0)
    measured = _lattice_angle(geometry, depth_mm, centre, basis)
    if not math.isfinite(measured) or abs(measured) < math.radians(ROLL_FIRST_DEG):
        return None
    axis = lpu_axis(geometry.rig)
    trial = EpipolarGeometry(corrected_rig(geometry.rig, tuple(measured * axis)))
    gain = (measured - _lattice_angle(trial, depth_mm, centre, basis)) / measured
    if not math.isfinite(gain) or not 0.3 < abs(gain) < 3.0:
        return None
    roll = measured / gain
    if abs(roll) > math.radians(MAX_ROLL_DEG):
        return None
    return roll * axis
