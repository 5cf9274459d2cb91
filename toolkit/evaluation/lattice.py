"""Self-consistency of grid labels where no ground truth exists (real recordings).

Two label-free measures of a labelled frame:

- **lattice consistency**: of the labelled dots, the share whose nearest labelled neighbour in the image
  carries a grid index one step away (``|Δx| + |Δy| == 1``). A correct labelling of a regular grid scores
  close to 1; a wrong local row or a spurious dot labelled into the grid lowers it.
- **depth smoothness**: of those nearest-neighbour one-step pairs, the share whose triangulated depths
  differ by less than ``max_step_mm``, or by less than ``max_step_share`` of their depth (the maintainers'
  target for real frames, issue 23: 4 %, 1.5 mm at 38 mm and 2.6 mm at 65 mm, since the same disparity
  error is more millimetres further away). Neighbouring beams hit neighbouring tissue, so a correct
  labelling gives small steps; a label one row off triangulates millimetres away.
- **the lattice's regular part** (:func:`regular_lattice_dots`): the detected dots with at least two of
  their four lattice neighbours detected too, the dots a labelling should reach (the count target is a
  share of them).

Both take arrays only (pixels ``uv_px`` (M, 2), integer ``beam_xy`` (M, 2) with ``-1`` = unlabelled, depths
``depth_mm`` (M,)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "LatticeScore",
    "nearest_neighbour_steps",
    "lattice_consistency",
    "depth_smoothness",
    "regular_lattice_dots",
    "score_lattice",
]


def _labelled(uv_px: np.ndarray, beam_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    xy = np.asarray(beam_xy).reshape(-1, 2)
    if len(uv) != len(xy):
        raise ValueError(f"uv_px and beam_xy must have the same length, got {len(uv)} and {len(xy)}")
    keep = np.flatnonzero(np.all(xy >= 0, axis=1) & np.all(np.isfinite(uv), axis=1))
    return uv[keep], xy[keep].astype(np.int64), keep


def nearest_neighbour_steps(
    uv_px: np.ndarray, beam_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each labelled dot, its nearest labelled neighbour in the image and their grid-index step.

    Returns ``dots`` (K,) indices of the labelled dots (into the inputs), ``neighbours`` (K,) the index of
    each one's nearest labelled neighbour, and ``step`` (K,) ``|Δx| + |Δy|`` between their grid indices.
    Fewer than two labelled dots give empty arrays.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot positions ``(u, v)`` px (column, row); dots with a non-finite position are not labelled.
    beam_xy : (M, 2) int array
        Grid index ``(x, y)`` of each dot's beam; a negative entry = unlabelled.

    Returns
    -------
    dots : (K,) int64 array
        Indices (into the M inputs) of the K labelled dots.
    neighbours : (K,) int64 array
        Index (into the inputs) of each one's nearest labelled dot in the image (Euclidean, px).
    step : (K,) int64 array
        ``|Δx| + |Δy|`` between the two dots' grid indices (grid steps).

    Raises
    ------
    ValueError
        When ``uv_px`` and ``beam_xy`` differ in length.
    """
    uv, xy, keep = _labelled(uv_px, beam_xy)
    if len(uv) < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    _, nearest = cKDTree(uv).query(uv, k=2)
    other = nearest[:, 1]
    step = np.abs(xy - xy[other]).sum(axis=1)
    return keep, keep[other], step


def lattice_consistency(uv_px: np.ndarray, beam_xy: np.ndarray) -> float:
    """Share of labelled dots whose nearest labelled neighbour is one grid step away (NaN with < 2 labels).

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot positions ``(u, v)`` px (column, row); dots with a non-finite position are not labelled.
    beam_xy : (M, 2) int array
        Grid index ``(x, y)`` of each dot's beam; a negative entry = unlabelled.

    Returns
    -------
    float
        The share (0–1) over the labelled dots of :func:`nearest_neighbour_steps`; NaN with fewer than two.
    """
    _, _, step = nearest_neighbour_steps(uv_px, beam_xy)
    return float(np.mean(step == 1)) if step.size else math.nan


def depth_smoothness(
    uv_px: np.ndarray,
    beam_xy: np.ndarray,
    depth_mm: np.ndarray,
    *,
    max_step_mm: float = 1.5,
    max_step_share: float | None = None,
) -> float:
    """Of the nearest-neighbour pairs one grid step apart, the share whose depths differ by < ``max_step_mm``
    (with ``max_step_share``: by less than that share of the pair's mean depth instead).

    Pairs with a non-finite depth count as not smooth. NaN when there is no one-step pair.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot positions ``(u, v)`` px (column, row); dots with a non-finite position are not labelled.
    beam_xy : (M, 2) int array
        Grid index ``(x, y)`` of each dot's beam; a negative entry = unlabelled.
    depth_mm : (M,) float array
        Triangulated depth of each dot (mm, camera z); NaN where not triangulated.
    max_step_mm : float
        Largest depth difference (mm, exclusive) of a smooth pair, used when ``max_step_share`` is None.
    max_step_share : float, optional
        Largest depth difference as a share of the pair's mean depth (e.g. 0.04); replaces ``max_step_mm``.

    Returns
    -------
    float
        Share (0–1) of the one-step nearest-neighbour pairs (one per labelled dot, so a mutual pair counts
        twice) whose depths are that close; NaN when there is none.

    Raises
    ------
    ValueError
        When ``depth_mm`` does not have one value per dot, or ``uv_px`` and ``beam_xy`` differ in length.
    """
    depth = np.asarray(depth_mm, dtype=float).reshape(-1)
    if len(depth) != len(np.asarray(uv_px).reshape(-1, 2)):
        raise ValueError("depth_mm must have one value per dot")
    dots, neighbours, step = nearest_neighbour_steps(uv_px, beam_xy)
    one = step == 1
    if not one.any():
        return math.nan
    a, b = depth[dots[one]], depth[neighbours[one]]
    limit = max_step_mm if max_step_share is None else max_step_share * 0.5 * (a + b)
    with np.errstate(invalid="ignore"):
        close = np.abs(a - b) < limit
    return float(np.mean(close))


def regular_lattice_dots(
    uv_px: np.ndarray, spacing_px: float, *, min_neighbours: int = 2, tolerance: float = 0.3
) -> np.ndarray:
    """(M,) bool: the dots with at least ``min_neighbours`` of their four lattice neighbours (one step of the
    image lattice, :func:`vocalgrid.toolkit.detection.lattice.lattice_basis`, within ``tolerance`` spacings)
    among the dots. All False when no lattice is found.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Finite detected dot positions ``(u, v)`` px (column, row).
    spacing_px : float
        Approximate dot spacing (px): the lattice's steps are sought 0.7–1.3 spacings long.
    min_neighbours : int
        Lattice neighbours (of the four, ± each step) a dot needs to count as regular.
    tolerance : float
        Radius, in spacings, around the position one step away within which a neighbour must lie.

    Returns
    -------
    (M,) bool array
        True for the dots of the regular part; all False with fewer than 8 dots or no lattice found.
    """
    from vocalgrid.toolkit.detection.lattice import lattice_basis

    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    basis = lattice_basis(uv, float(spacing_px)) if len(uv) else None
    if basis is None:
        return np.zeros(len(uv), dtype=bool)
    tree = cKDTree(uv)
    found = np.zeros(len(uv), dtype=np.int64)
    for step in (basis[0], -basis[0], basis[1], -basis[1]):
        distance, _ = tree.query(uv + step, distance_upper_bound=tolerance * float(spacing_px))
        found += np.isfinite(distance)
    return found >= min_neighbours


@dataclass(frozen=True)
class LatticeScore:
    """Label-free figures of one labelled frame (see the module docstring)."""

    n_labelled: int
    consistency: float
    smoothness: float
    median_depth_mm: float


def score_lattice(
    uv_px: np.ndarray, beam_xy: np.ndarray, depth_mm: np.ndarray, *, max_step_mm: float = 1.5
) -> LatticeScore:
    """All four figures at once: labelled count, lattice consistency, depth smoothness and median depth.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot positions ``(u, v)`` px (column, row); dots with a non-finite position are not labelled.
    beam_xy : (M, 2) int array
        Grid index ``(x, y)`` of each dot's beam; a negative entry = unlabelled.
    depth_mm : (M,) float array
        Triangulated depth of each dot (mm, camera z); NaN where not triangulated.
    max_step_mm : float
        Depth step (mm) of :func:`depth_smoothness` (the absolute limit; no share).

    Returns
    -------
    LatticeScore
        ``n_labelled`` (labelled dots with a finite position), ``consistency`` (:func:`lattice_consistency`),
        ``smoothness`` (:func:`depth_smoothness`) and ``median_depth_mm`` (median finite depth of the
        labelled dots, mm; NaN when none).

    Raises
    ------
    ValueError
        When ``uv_px`` and ``beam_xy`` differ in length or ``depth_mm`` has more values than dots (too few
        values fail with an ``IndexError``).
    """
    _, _, keep = _labelled(uv_px, beam_xy)
    depth = np.asarray(depth_mm, dtype=float).reshape(-1)
    finite = depth[keep][np.isfinite(depth[keep])]
    return LatticeScore(
        n_labelled=int(len(keep)),
        consistency=lattice_consistency(uv_px, beam_xy),
        smoothness=depth_smoothness(uv_px, beam_xy, depth, max_step_mm=max_step_mm),
        median_depth_mm=float(np.median(finite)) if finite.size else math.nan,
    )
