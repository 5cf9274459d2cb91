"""RHC: the seed paper's RANSAC-based discrete hill climbing over the global grid offset (digest §5.3).

Each of ``iterations`` rounds draws ``samples`` labelled dots and climbs over integer offsets ``(Δx, Δy)``
added to all labels, starting at (0, 0) or, with probability ``random_start_probability``, at a random offset
in ``random_start_range``². A depth-first search visits the 4-neighbour offsets; a branch stops when a
sampled label leaves the grid or the error grows. The error of an offset is ``(Σ reprojection error)²`` of
the samples triangulated with the shifted labels. The offset with the lowest error over all rounds is
applied to every label.

Bugs of the reference fixed: triangulations behind the camera or the LPU score an infinite error instead of
NaN, and labels shifted out of the grid become unlabelled instead of wrapping. The search design (pruning on
any out-of-grid sample, comparing errors of different samples) is the paper's and kept on purpose.
"""

from __future__ import annotations

import numpy as np

from ..geometry import Rig
from ..geometry.triangulation import closest_points_between_lines
from ._common import EpipolarGeometry

__all__ = ["label_rhc", "ITERATIONS", "SAMPLES", "RANDOM_START_PROBABILITY", "RANDOM_START_RANGE"]

#: The paper's GUI constants.
ITERATIONS = 30
SAMPLES = 8
RANDOM_START_PROBABILITY = 1.0 / 6.0
RANDOM_START_RANGE = (-6, 5)

_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def pair_reprojection_px(
    geometry: EpipolarGeometry, rays: np.ndarray, uv_px: np.ndarray, dots: np.ndarray, beams: np.ndarray
) -> np.ndarray:
    """Reprojection error (px) of the beam point closest to each dot's ray; inf behind camera or LPU."""
    s_cam, s_beam, _, on_beam = closest_points_between_lines(
        np.zeros((len(dots), 3)), rays[dots], geometry.origins_mm[beams], geometry.directions[beams]
    )
    error = np.linalg.norm(geometry.rig.camera.project(on_beam) - uv_px[dots], axis=1)
    with np.errstate(invalid="ignore"):
        good = (s_cam > 0) & (s_beam > 0) & np.isfinite(error)
    return np.where(good, error, np.inf)


def label_rhc(
    uv_px: np.ndarray,
    rig: Rig,
    initial_beam_index: np.ndarray,
    *,
    rng: np.random.Generator,
    iterations: int = ITERATIONS,
    samples: int = SAMPLES,
    random_start_probability: float = RANDOM_START_PROBABILITY,
    random_start_range: tuple[int, int] = RANDOM_START_RANGE,
    geometry: EpipolarGeometry | None = None,
) -> tuple[np.ndarray, int]:
    """Shift ``initial_beam_index`` (M,) (the GA labels) by the best global offset found by RHC.

    Returns the shifted labels (M,) int64 (-1 = unlabelled) and the number of offsets scored.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row).
    rig : Rig
        Camera and LPU (grid X × Y).
    initial_beam_index : (M,) int array
        Starting labels, flat ``n = x·Y + y`` (-1 = unlabelled); only the labelled dots are sampled and
        shifted.
    rng : numpy.random.Generator
        Draws each round's samples and random starts (keyword-only, required).
    iterations : int
        Rounds of sampling and climbing (≥ 1; the paper's 30).
    samples : int
        Labelled dots drawn per round (≥ 1; all of them when fewer are labelled).
    random_start_probability : float
        Probability (0–1) that a round starts at a random offset instead of (0, 0).
    random_start_range : (low, high) int
        Inclusive range of each component (Δx, Δy) of a random start, in grid steps.
    geometry : EpipolarGeometry, optional
        The rig's epipolar geometry, when the caller has it already (built from ``rig`` otherwise).

    Returns
    -------
    beam_index : (M,) int64 array
        ``initial_beam_index`` shifted by the best offset; -1 where unlabelled before or shifted out of the
        grid.
    n_scored : int
        Offsets scored over all rounds (0 when nothing was labelled).

    Raises
    ------
    ValueError
        ``iterations`` or ``samples`` below 1.
    """
    if iterations < 1 or samples < 1:
        raise ValueError(f"iterations and samples must be positive, got {iterations!r}, {samples!r}")
    geometry = geometry or EpipolarGeometry(rig)
    nx, ny = geometry.grid_shape
    labelled = np.flatnonzero(initial_beam_index >= 0)
    result = np.full(len(uv_px), -1, dtype=np.int64)
    if labelled.size == 0:
        return result, 0
    xy = np.stack(np.divmod(initial_beam_index, ny), axis=-1)
    rays = geometry.rays(uv_px)
    best_error, best_offset, scored = np.inf, (0, 0), 0
    for _ in range(iterations):
        chosen = rng.choice(labelled, size=min(samples, labelled.size), replace=False)
        if rng.random() < random_start_probability:
            start = tuple(
                int(v) for v in rng.integers(random_start_range[0], random_start_range[1] + 1, size=2)
            )
        else:
            start = (0, 0)
        visited: set[tuple[int, int]] = set()
        stack: list[tuple[tuple[int, int], float]] = [(start, np.inf)]
        while stack:
            offset, parent_error = stack.pop()
            if offset in visited:
                continue
            visited.add(offset)
            shifted = xy[chosen] + offset
            if np.any((shifted < 0) | (shifted >= (nx, ny))):
                continue
            scored += 1
            residual = pair_reprojection_px(geometry, rays, uv_px, chosen, shifted[:, 0] * ny + shifted[:, 1])
            error = float(residual.sum()) ** 2
            if not error <= parent_error:
                continue
            if error < best_error:
                best_error, best_offset = error, offset
            for step in _NEIGHBOURS:
                stack.append(((offset[0] + step[0], offset[1] + step[1]), error))
    shifted = xy[labelled] + best_offset
    inside = np.all((shifted >= 0) & (shifted < (nx, ny)), axis=1)
    result[labelled[inside]] = shifted[inside, 0] * ny + shifted[inside, 1]
    return result, scored
