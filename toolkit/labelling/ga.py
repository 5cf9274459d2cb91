"""GA: the seed paper's global alignment by grid search from a random seed (digest §5.2), as a baseline.

The dots' mean spacing ``s`` is the mean distance to their 4 nearest neighbours. From a seed dot, a
depth-first search steps ``±s`` along the four *image* axes, accepting the nearest free dot within
``epsilon_px``; each step changes the grid index by one. The lattice is anchored at the seed's mask-sweep
label and shifted back into the grid. Up to ``n_seeds`` seeds are tried; the first that labels more than half
of the dots wins (otherwise the one that labelled most).

Bugs of the reference fixed here: the image-axis → grid-step mapping comes from the rig (the reference hard-
codes the HLE orientation), labels below zero are shifted back like those beyond the grid, two dots that
reach the same grid position do not both get it, and the search is iterative (no recursion limit).
It still assumes the grid is roughly aligned with the image axes, as the paper does.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Rig
from ._common import EpipolarGeometry, nearest_free

__all__ = ["label_ga", "EPSILON_PX", "N_SEEDS"]

#: The paper's constants: acceptance radius and number of random seeds.
EPSILON_PX = 3.0
N_SEEDS = 10


def image_axis_steps(geometry: EpipolarGeometry, depth_mm: float) -> np.ndarray:
    """(4, 2) int grid steps for the image directions right (+u), left (−u), down (+v), up (−v)."""
    _, step_x, step_y = geometry.grid_steps_px(depth_mm)
    ex = np.nanmedian(step_x, axis=0)
    ey = np.nanmedian(step_y, axis=0)
    options = {(1, 0): ex, (-1, 0): -ex, (0, 1): ey, (0, -1): -ey}
    result = []
    for axis in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        best = max(
            options, key=lambda k: float(np.dot(options[k], axis)) / (np.linalg.norm(options[k]) + 1e-12)
        )
        result.append(best)
    return np.array(result, dtype=np.int64)


def label_ga(
    uv_px: np.ndarray,
    rig: Rig,
    initial_beam_index: np.ndarray,
    *,
    rng: np.random.Generator,
    epsilon_px: float = EPSILON_PX,
    n_seeds: int = N_SEEDS,
    depth_mm: float | None = None,
    geometry: EpipolarGeometry | None = None,
) -> tuple[np.ndarray, int]:
    """Grid-search labels of the dots ``uv_px`` (M, 2), anchored at ``initial_beam_index`` (M,) (MS labels).

    ``depth_mm`` is the working depth used only to find which grid step each image axis makes (default: the
    median depth of the dots' epipolar candidates). Returns the labels (M,) int64 (-1 = unlabelled) and the
    number of seeds tried.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row).
    rig : Rig
        Camera and LPU (grid X × Y).
    initial_beam_index : (M,) int array
        The labels that anchor a seed, flat ``n = x·Y + y`` (-1 = unlabelled); seeds are drawn among the
        labelled dots.
    rng : numpy.random.Generator
        Draws the order of the seeds (keyword-only, required).
    epsilon_px : float
        Acceptance radius (px) around the point one spacing away along an image axis.
    n_seeds : int
        Most seeds tried.
    depth_mm : float, optional
        Working depth (camera z, mm) used only to map image axes to grid steps.
    geometry : EpipolarGeometry, optional
        The rig's epipolar geometry, when the caller has it already (built from ``rig`` otherwise).

    Returns
    -------
    beam_index : (M,) int64 array
        Flat beam index per dot, -1 = unlabelled (all -1 with fewer than 5 dots, no labelled dot or no finite
        working depth).
    n_seeds_tried : int
        Seeds tried (0 when nothing could be tried).
    """
    geometry = geometry or EpipolarGeometry(rig)
    m = len(uv_px)
    labels = np.full(m, -1, dtype=np.int64)
    anchored = np.flatnonzero(initial_beam_index >= 0)
    if m < 5 or anchored.size == 0:
        return labels, 0
    tree = cKDTree(uv_px)
    distances, _ = tree.query(uv_px, k=5)
    spacing_px = float(distances[:, 1:].mean())
    if depth_mm is None:
        depth_mm = geometry.typical_depth_mm(geometry.rays(uv_px))
        if not np.isfinite(depth_mm):
            return labels, 0
    axis_steps = image_axis_steps(geometry, depth_mm)
    axis_vectors = spacing_px * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    nx, ny = geometry.grid_shape
    best: tuple[int, np.ndarray] = (-1, labels)
    tried = 0
    for seed in rng.permutation(anchored)[:n_seeds]:
        tried += 1
        relative = np.zeros((m, 2), dtype=np.int64)
        free = np.ones(m, dtype=bool)
        free[seed] = False
        stack = [int(seed)]
        while stack:
            current = stack.pop()
            for vector, step in zip(axis_vectors, axis_steps):
                found = nearest_free(tree, uv_px[current] + vector, free, epsilon_px)
                if found >= 0:
                    free[found] = False
                    relative[found] = relative[current] + step
                    stack.append(found)
        reached = ~free
        seed_xy = np.array(divmod(int(initial_beam_index[seed]), ny))
        absolute = relative + seed_xy
        for axis, size in enumerate((nx, ny)):
            low, high = absolute[reached, axis].min(), absolute[reached, axis].max()
            if high >= size:
                absolute[:, axis] -= high - (size - 1)
            elif low < 0:
                absolute[:, axis] -= low
        inside = reached & np.all((absolute >= 0) & (absolute < (nx, ny)), axis=1)
        candidate = np.full(m, -1, dtype=np.int64)
        flat = absolute[:, 0] * ny + absolute[:, 1]
        # one dot per grid position (the lowest dot index, deterministic)
        order = np.flatnonzero(inside)
        _, first = np.unique(flat[order], return_index=True)
        candidate[order[first]] = flat[order[first]]
        count = int((candidate >= 0).sum())
        if count > best[0]:
            best = (count, candidate)
        if count > m / 2:
            break
    return best[1], tried
