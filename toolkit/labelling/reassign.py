"""Epipolar re-assignment: the labels repaired and extended from the depths of their grid neighbours.

Once the patches have their grid offsets (:mod:`.offsets`), :func:`_reassign_rounds` repeats
:func:`_reassign` until the labels stop changing: the depths of the labelled dots, smoothed over grid
neighbours (:func:`_smoothed_depth`, a leave-one-out median), predict where every beam's dot should be, and
dots and beams are matched one to one (Hungarian on each connected block of the gated pairs) with a cost
that is tight across the epipolar line and loose along it. Also here: the one-label-per-beam rule
(:func:`_unique_labels`, with the residuals of :func:`_residual_for` / :func:`_residual_of_labels`), the
removal of lone labels (:func:`_supported`), and the count of dots an offset leaves beyond the grid
(:func:`_beyond_grid`, re-assignment on a grid one beam larger all round, :func:`_extended_geometry`).
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..geometry.projector import ParametricLaserProjector
from ._common import EpipolarGeometry

__all__: list[str] = []

logger = logging.getLogger(__name__)


def _reassign_rounds(
    geometry, uv_px, rays, labels, window, gate_px, along_gate_px, spacing, max_iterations
) -> np.ndarray:
    """Rounds of :func:`_reassign` until the labels stop changing; the across-line tolerance adapts to the
    measured residuals (4 σ, between a tenth of a spacing and ``gate_px``)."""
    tolerance = gate_px
    tree = cKDTree(uv_px)
    for iteration in range(max_iterations):
        new_labels, perp = _reassign(geometry, uv_px, rays, labels, tree, window, tolerance, along_gate_px)
        assigned = new_labels >= 0
        if assigned.sum() >= 10:
            sigma = float(np.median(perp[assigned])) / 0.6745
            tolerance = float(np.clip(4.0 * sigma, 0.1 * spacing, gate_px))
        changed = int(np.sum(new_labels != labels))
        labels = new_labels
        logger.debug(
            "re-assignment %d: %d labelled, %d changed, tolerance %.2f px",
            iteration,
            assigned.sum(),
            changed,
            tolerance,
        )
        if changed == 0:
            break
    return labels


def _reassign(
    geometry: EpipolarGeometry,
    uv_px: np.ndarray,
    rays: np.ndarray,
    labels: np.ndarray,
    tree: cKDTree,
    window: int,
    perp_gate_px: float,
    along_gate_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One round of prediction + one-to-one assignment. Returns new labels and each dot's perpendicular
    distance to its assigned beam's epipolar line (NaN when unassigned)."""
    nx, ny = geometry.grid_shape
    m = len(uv_px)
    labelled = np.flatnonzero(labels >= 0)
    depth_grid = np.full(nx * ny, np.nan)
    if labelled.size:
        depth_grid[labels[labelled]] = geometry.beam_depth_mm(rays, labelled, labels[labelled])
    predicted_depth = _smoothed_depth(depth_grid.reshape(nx, ny), window).ravel()
    beams = np.flatnonzero(np.isfinite(predicted_depth))
    new_labels = np.full(m, -1, dtype=np.int64)
    perp = np.full(m, np.nan)
    if not beams.size:
        return new_labels, perp
    predicted = geometry.beam_uv_at_depth(predicted_depth[beams], beams)
    tangent = geometry.epipolar_direction(predicted_depth[beams], beams)
    ok = np.all(np.isfinite(predicted), axis=1) & np.all(np.isfinite(tangent), axis=1)
    beams, predicted, tangent = beams[ok], predicted[ok], tangent[ok]
    k = min(6, m)
    distance, neighbour = tree.query(predicted, k=k, distance_upper_bound=along_gate_px + perp_gate_px)
    distance, neighbour = distance.reshape(len(beams), k), neighbour.reshape(len(beams), k)
    rows, cols = np.nonzero(np.isfinite(distance))
    if not rows.size:
        return new_labels, perp
    pair_beam = rows  # index into `beams`
    pair_dot = neighbour[rows, cols]
    delta = uv_px[pair_dot] - predicted[pair_beam]
    along = np.abs(np.sum(delta * tangent[pair_beam], axis=1))
    across = np.abs(delta[:, 0] * tangent[pair_beam, 1] - delta[:, 1] * tangent[pair_beam, 0])
    gated = (across < perp_gate_px) & (along < along_gate_px)
    pair_beam, pair_dot, along, across = pair_beam[gated], pair_dot[gated], along[gated], across[gated]
    if not pair_beam.size:
        return new_labels, perp
    cost = (across / perp_gate_px) ** 2 + (along / along_gate_px) ** 2
    # one-to-one: Hungarian on each connected block of the bipartite gated graph
    n_b = len(beams)
    graph = coo_matrix((np.ones(len(cost)), (pair_beam, n_b + pair_dot)), shape=(n_b + m, n_b + m))
    _, block = connected_components(graph, directed=False)
    pair_block = block[pair_beam]
    order = np.argsort(pair_block, kind="stable")
    pair_beam, pair_dot, cost, across, pair_block = (
        a[order] for a in (pair_beam, pair_dot, cost, across, pair_block)
    )
    bounds = np.flatnonzero(np.diff(pair_block)) + 1
    for start, stop in zip(np.r_[0, bounds], np.r_[bounds, len(pair_block)]):
        if stop - start == 1:
            new_labels[pair_dot[start]] = beams[pair_beam[start]]
            perp[pair_dot[start]] = across[start]
            continue
        block_beams, beam_pos = np.unique(pair_beam[start:stop], return_inverse=True)
        block_dots, dot_pos = np.unique(pair_dot[start:stop], return_inverse=True)
        matrix = np.full((len(block_beams), len(block_dots)), 1e6)
        matrix[beam_pos, dot_pos] = cost[start:stop]
        matrix_across = np.zeros_like(matrix)
        matrix_across[beam_pos, dot_pos] = across[start:stop]
        r, c = linear_sum_assignment(matrix)
        real = matrix[r, c] < 1e6
        new_labels[block_dots[c[real]]] = beams[block_beams[r[real]]]
        perp[block_dots[c[real]]] = matrix_across[r[real], c[real]]
    return new_labels, perp


def _smoothed_depth(depth_grid: np.ndarray, window: int) -> np.ndarray:
    """Leave-one-out median of finite depths in a (2w+1)² grid window (X, Y); NaN with < 2 neighbours."""
    nx, ny = depth_grid.shape
    padded = np.pad(depth_grid, window, constant_values=np.nan)
    size = 2 * window + 1
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size)).reshape(nx, ny, size * size)
    centre = (size * size) // 2
    windows = np.delete(windows, centre, axis=2)
    support = np.sum(np.isfinite(windows), axis=2)
    ordered = np.sort(windows, axis=2)  # NaN sort last
    low = np.take_along_axis(ordered, np.maximum((support - 1) // 2, 0)[..., None], axis=2)[..., 0]
    high = np.take_along_axis(ordered, np.minimum(support // 2, size * size - 2)[..., None], axis=2)[..., 0]
    smoothed = 0.5 * (low + high)
    smoothed[support < 2] = np.nan
    return smoothed


def _unique_labels(labels: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Keep, for each beam claimed by several dots, only the dot of lowest ``cost``."""
    labels = labels.copy()
    dots = np.flatnonzero(labels >= 0)
    order = dots[np.lexsort((cost[dots], labels[dots]))]
    _, first = np.unique(labels[order], return_index=True)
    keep = np.zeros(len(labels), dtype=bool)
    keep[order[first]] = True
    labels[~keep] = -1
    return labels


def _residual_for(
    geometry: EpipolarGeometry, rays: np.ndarray, dots: np.ndarray, xy: np.ndarray, fill: float
) -> np.ndarray:
    """Epipolar residual (px) of dots for grid positions ``xy`` (K, 2); ``fill`` outside the grid."""
    nx, ny = geometry.grid_shape
    inside = np.all((xy >= 0) & (xy < (nx, ny)), axis=1)
    result = np.full(len(dots), float(fill))
    flat = xy[inside, 0] * ny + xy[inside, 1]
    normalised = rays[dots[inside]] / rays[dots[inside], 2:3]
    r = np.abs(np.sum(normalised * geometry.plane_normals[flat], axis=1)) * geometry.focal_px
    result[inside] = np.where(np.isfinite(r), r, fill)
    return result


def _residual_of_labels(geometry: EpipolarGeometry, rays: np.ndarray, labels: np.ndarray) -> np.ndarray:
    dots = np.flatnonzero(labels >= 0)
    xy = geometry.grid_xy[labels[dots]]
    result = np.full(len(labels), np.inf)
    result[dots] = _residual_for(geometry, rays, dots, xy, np.inf)
    return result


def _supported(
    labels: np.ndarray, uv_px: np.ndarray, grid_shape: tuple[int, int], spacing: float, reach: float = 1.5
) -> np.ndarray:
    """Labels kept only where a grid neighbour (x ± 1 or y ± 1) is labelled too, within ``reach`` spacings
    in the image; repeated until every kept label has such a neighbour. A lone label in a sparse, noisy
    region has no lattice to support it."""
    nx, ny = grid_shape
    labels = labels.copy()
    while True:
        where = np.full(nx * ny, -1, dtype=np.int64)
        labelled = np.flatnonzero(labels >= 0)
        where[labels[labelled]] = labelled
        x, y = np.divmod(labels[labelled], ny)
        supported = np.zeros(labelled.size, dtype=bool)
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            xx, yy = x + dx, y + dy
            inside = (xx >= 0) & (xx < nx) & (yy >= 0) & (yy < ny)
            other = np.where(inside, where[np.where(inside, xx * ny + yy, 0)], -1)
            near = np.linalg.norm(uv_px[np.maximum(other, 0)] - uv_px[labelled], axis=1) < reach * spacing
            supported |= (other >= 0) & near
        if supported.all():
            return labels
        labels[labelled[~supported]] = -1


def _extended_geometry(geometry: EpipolarGeometry) -> EpipolarGeometry | None:
    """The same LPU with one ring of beams more around its grid (indices shifted by one), or None for a
    beam-line model (which has no beams beyond its grid)."""
    projector = geometry.rig.projector
    if not isinstance(projector, ParametricLaserProjector):
        return None
    nx, ny = projector.grid_shape
    ring = dataclasses.replace(projector, grid_shape=(nx + 2, ny + 2))
    return EpipolarGeometry(dataclasses.replace(geometry.rig, projector=ring))


def _beyond_grid(
    geometry: EpipolarGeometry, uv_px, rays, labels, window, gate_px, along_gate_px, spacing, max_iterations
) -> int:
    """How many dots the re-assignment, run on a grid one beam larger all round, puts on the beams that do not
    exist (next to a labelled real beam): dots that the offset leaves outside the grid."""
    ring = _extended_geometry(geometry)
    if ring is None:
        return 0
    nx, ny = geometry.grid_shape
    labelled = labels >= 0
    x, y = np.divmod(np.where(labelled, labels, 0), ny)
    extended = np.where(labelled, (x + 1) * (ny + 2) + (y + 1), -1)
    extended = _reassign_rounds(
        ring, uv_px, rays, extended, window, gate_px, along_gate_px, spacing, max_iterations
    )
    extended = _supported(extended, uv_px, ring.grid_shape, spacing)
    ex, ey = np.divmod(extended[extended >= 0], ny + 2)
    return int(np.sum((ex == 0) | (ex == nx + 1) | (ey == 0) | (ey == ny + 1)))
