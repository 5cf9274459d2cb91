"""The lattice of a set of laser dots in the image: its two steps, the dots on it, the faint dots it supports.

A laser grid's dots sit (locally, up to perspective) on a lattice of two image steps. :func:`lattice_basis`
finds the steps from the dots' nearest-neighbour displacements; :func:`lattice_neighbour_counts` counts each
dot's lattice neighbours; :func:`lattice_supported` grows the faint dots on the lattice of the strong ones.
Used by the detector (:mod:`.dots`: faint dots among texture), the spacing estimator (:mod:`.spacing`: which
trial spacing shows a lattice) and the label-free scores (:mod:`vocalgrid.toolkit.evaluation.lattice`).
Arrays only: nothing here detects dots.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["lattice_basis", "lattice_neighbour_counts", "lattice_supported"]

#: Dots whose neighbour displacements give the lattice's steps (spread over the frame by their scan order).
_BASIS_SAMPLE = 80


def lattice_basis(uv_px: np.ndarray, spacing_px: float) -> np.ndarray | None:
    """The image lattice's two step vectors (2, 2) from the dots' nearest-neighbour displacements.

    The displacements to each dot's four nearest neighbours that are 0.7–1.3 spacings long are folded onto
    half a turn; the most common direction is the first step, the most common at least 30° from it the
    second (within 12° of each, the median displacement). None with fewer than 8 dots or no such pairs.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres ``(u, v)`` (px, image coordinates).
    spacing_px : float
        Expected distance between neighbouring dots (px).

    Returns
    -------
    (2, 2) float array or None
        The two steps ``(du, dv)`` (px), one per row, each pointing into the half turn of angles
        ``[0°, 180°)`` from +u towards +v; None where the dots show no lattice (see above).
    """
    if len(uv_px) < 8:
        return None
    sample = uv_px[:: max(1, len(uv_px) // _BASIS_SAMPLE)]  # a few hundred displacements fix two steps
    _, knn = cKDTree(uv_px).query(sample, k=5)
    delta = (uv_px[knn[:, 1:]] - sample[:, None, :]).reshape(-1, 2)
    length = np.hypot(delta[:, 0], delta[:, 1])
    delta = delta[(length > 0.7 * spacing_px) & (length < 1.3 * spacing_px)]
    if len(delta) < 8:
        return None
    angle = np.mod(np.arctan2(delta[:, 1], delta[:, 0]), np.pi)
    bins = 36

    def mode(values: np.ndarray) -> float:
        counts = np.bincount(np.minimum((values * (bins / np.pi)).astype(np.intp), bins - 1), minlength=bins)
        counts = counts + np.roll(counts, 1) + np.roll(counts, -1)  # half a turn wraps round
        return (int(np.argmax(counts)) + 0.5) * np.pi / bins

    def apart(a: np.ndarray, b: float) -> np.ndarray:
        return np.abs(np.mod(a - b + 0.5 * np.pi, np.pi) - 0.5 * np.pi)

    first = mode(angle)
    far = apart(angle, first) > np.radians(30.0)
    if far.sum() < 4:
        return None
    steps = []
    for direction in (first, mode(angle[far])):
        near = delta[apart(angle, direction) < np.radians(12.0)]
        forward = near @ np.array([math.cos(direction), math.sin(direction)]) >= 0
        steps.append(np.median(np.where(forward[:, None], near, -near), axis=0))
    return np.array(steps)


def lattice_neighbour_counts(uv_px: np.ndarray, basis: np.ndarray, *, tolerance_px: float) -> np.ndarray:
    """(M,) int: how many of each dot's four lattice neighbours (± each step of ``basis``, within
    ``tolerance_px``) are among the dots ``uv_px`` (M, 2).

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres ``(u, v)`` (px).
    basis : (2, 2) float array
        The lattice's two steps (px, one per row), e.g. from :func:`lattice_basis`.
    tolerance_px : float
        Greatest distance (px) of a dot from a predicted neighbour position for it to count.

    Returns
    -------
    (M,) int array
        Neighbours found per dot, 0 … 4.
    """
    tree = cKDTree(uv_px)
    found = np.zeros(len(uv_px), np.intp)
    for step in (basis[0], -basis[0], basis[1], -basis[1]):
        distance, _ = tree.query(uv_px + step, distance_upper_bound=tolerance_px)
        found += np.isfinite(distance)
    return found


def lattice_supported(uv_px: np.ndarray, strong: np.ndarray, weak: np.ndarray, spacing_px: float, *,
                      tolerance: float = 0.3, need: int = 2) -> np.ndarray:
    """Which ``weak`` dots sit on the lattice of the ``strong`` ones: a weak dot is accepted when ``need``
    of its four lattice neighbours (± each step of :func:`lattice_basis`, within ``tolerance`` spacings)
    are dots, strong or weak, and one of them is accepted; grown from the strong dots until no more are. A
    texture maximum seldom has two maxima at exactly the lattice's steps; a faint dot among dots has four.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Centres ``(u, v)`` of all maxima (px).
    strong, weak : (M,) bool arrays
        Which maxima are strong dots (their lattice is the reference) and which are weak candidates.
    spacing_px : float
        Expected distance between neighbouring dots (px), for :func:`lattice_basis`.
    tolerance : float
        Greatest distance of a neighbour from its predicted lattice position, in spacings.
    need : int
        Fewest of the four lattice neighbours (strong or weak dots) a weak dot needs.

    Returns
    -------
    (M,) bool array
        The weak dots accepted (always False for the strong ones, and for all where the strong dots show no
        lattice).
    """
    accepted = np.zeros(len(uv_px), bool)
    candidates = np.flatnonzero(weak)
    basis = lattice_basis(uv_px[strong], spacing_px) if candidates.size else None
    if basis is None:
        return accepted
    accepted[strong] = True
    pool = np.flatnonzero(strong | weak)
    tree = cKDTree(uv_px[pool])
    neighbours = np.full((candidates.size, 4), -1)
    for j, step in enumerate((basis[0], -basis[0], basis[1], -basis[1])):
        distance, index = tree.query(uv_px[candidates] + step, distance_upper_bound=tolerance * spacing_px)
        neighbours[:, j] = np.where(np.isfinite(distance), pool[np.minimum(index, pool.size - 1)], -1)
    regular = (neighbours >= 0).sum(axis=1) >= need  # on the lattice of its neighbours, strong or weak
    candidates, neighbours = candidates[regular], neighbours[regular]
    while candidates.size:
        linked = (accepted[np.maximum(neighbours, 0)] & (neighbours >= 0)).any(axis=1)
        if not linked.any():
            break
        accepted[candidates[linked]] = True
        candidates, neighbours = candidates[~linked], neighbours[~linked]
    return accepted & weak
