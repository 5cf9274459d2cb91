"""The dot lattice of one frame from the image alone: patches of dots with relative integer grid indices.

A laser grid images as a slowly distorted 2-D lattice. :func:`build_lattice` recovers it without the rig's
epipolar geometry (which real calibrations get right only to a pixel or two):

1. **Basis.** Two step vectors ``a`` and ``b`` (one grid index along beam x and beam y) start from the rig's
   prediction and are refined from the dots' neighbour displacements (the median of the displacements near
   ``±a`` / ``±b``), so a rig whose image scale or rotation is a little off still gives the real lattice.
2. **Best-first growth.** From the most regular dot, the patch grows along its most reliable edges first: a
   dot's neighbour in each of the four directions is the detection nearest to the dot plus its *local* step
   (measured on the way, so perspective and depth drift are followed), accepted within a tolerance relative
   to the spacing. A missing dot is bridged by a double step when the place between is empty.
3. **Cuts.** A dot joins a patch only when its lattice position is free in the patch and the patch's dots
   around it agree with that position; where edges disagree (a depth discontinuity shifts the dots along the
   epipolar direction: fold edge, glottis, ventricular folds) the growth stops and the dots beyond seed
   another patch. Every patch is therefore locally consistent by construction: no two of its dots share a
   lattice position and every accepted edge is one step.

The lattice axes are the beam axes (x, y) with the rig's signs; only each patch's absolute offset is left
open (chosen with the rig by :mod:`.offsets`, for :mod:`.ours`). A calibration board's lattice is indexed
otherwise (:mod:`vocalgrid.toolkit.calibration.grid`): on a plane one homography of the whole lattice holds.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["LatticePatches", "build_lattice", "refine_basis"]

_UNIT = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int64)  # direction d → lattice step
_AXIS = np.array([0, 0, 1, 1])
_SIGN = np.array([1.0, -1.0, 1.0, -1.0])
_OPPOSITE = np.array([1, 0, 3, 2])


@dataclass(frozen=True)
class LatticePatches:
    """Lattice coordinates of the dots of one frame.

    Attributes
    ----------
    coords : (M, 2) int64
        Lattice coordinates (x, y) relative to the dot's patch (meaningless where ``patch`` is -1).
    patch : (M,) int64
        Patch id per dot (0 = the largest), -1 = in no patch.
    basis : (2, 2) float
        The refined image step of one grid index along x (row 0) and y (row 1), px.
    steps : (M, 2, 2) float
        Each dot's local step vectors (px) as measured during growth.
    """

    coords: np.ndarray
    patch: np.ndarray
    basis: np.ndarray
    steps: np.ndarray

    @property
    def n_patches(self) -> int:
        return int(self.patch.max()) + 1 if self.patch.size and self.patch.max() >= 0 else 0

    def members(self, p: int) -> np.ndarray:
        return np.flatnonzero(self.patch == p)

    @property
    def spacing_px(self) -> float:
        return float(0.5 * (np.linalg.norm(self.basis[0]) + np.linalg.norm(self.basis[1])))


def refine_basis(
    uv_px: np.ndarray, step_x: np.ndarray, step_y: np.ndarray, *, tolerance: float = 0.3, rounds: int = 3
) -> np.ndarray:
    """The lattice's two step vectors (2, 2) from the dots' neighbour displacements, starting at the rig's.

    Displacements between each dot and its 8 nearest neighbours that lie within ``tolerance`` spacings of
    ``±a`` (or ``±b``) are folded onto ``+a`` and their median becomes the new ``a``; a few rounds converge.
    With too few supporting displacements the start value is kept.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (px, column/row); with fewer than 6 the start basis is returned.
    step_x, step_y : (2,) float array
        Start values of ``a`` and ``b``: the image step (px) of one grid index along beam x and beam y.
    tolerance : float
        Gate around ``±a`` (``±b``), in multiples of that vector's length.
    rounds : int
        Most refinement rounds (they stop early once no component moves by more than 0.001 px).

    Returns
    -------
    (2, 2) float array
        The refined steps (px): row 0 ``a`` (grid x), row 1 ``b`` (grid y). An axis with fewer than 6
        supporting displacements keeps its previous value; a non-finite start is returned unchanged.
    """
    basis = np.array([step_x, step_y], dtype=float)
    m = len(uv_px)
    if m < 6 or not np.all(np.isfinite(basis)):
        return basis
    k = min(9, m)
    _, knn = cKDTree(uv_px).query(uv_px, k=k)
    delta = (uv_px[knn[:, 1:]] - uv_px[:, None, :]).reshape(-1, 2)
    for _ in range(rounds):
        new = basis.copy()
        for axis in range(2):
            vector = basis[axis]
            gate = tolerance * np.linalg.norm(vector)
            forward = np.linalg.norm(delta - vector, axis=1) < gate
            backward = np.linalg.norm(delta + vector, axis=1) < gate
            folded = np.concatenate([delta[forward], -delta[backward]])
            if len(folded) >= 6:
                new[axis] = np.median(folded, axis=0)
        if np.allclose(new, basis, atol=1e-3):
            basis = new
            break
        basis = new
    return basis


def build_lattice(
    uv_px: np.ndarray,
    step_x: np.ndarray,
    step_y: np.ndarray,
    *,
    tolerance: float = 0.3,
    min_patch: int = 4,
    weight: np.ndarray | None = None,
    along: np.ndarray | None = None,
    across_tolerance: float = 0.3,
    seedable: np.ndarray | None = None,
    max_extent: tuple[int, int] | None = None,
) -> LatticePatches:
    """Patches of dots with relative lattice coordinates (see the module docstring).

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (px, column/row).
    step_x, step_y : (2,) float array
        Predicted image step (px) of one grid index along beam x and beam y (the rig's, at a nominal depth);
        refined from the dots first (:func:`refine_basis`).
    tolerance : float
        Acceptance radius of a step, in spacings (a double step gets 1.4 times it); also the gate of
        :func:`refine_basis`.
    min_patch : int
        Patches with fewer dots are dissolved (their dots get patch -1).
    weight : (M,) float, optional
        Detection strength per dot; ties between equally regular seeds go to the stronger dot.
    along : (M, 2) float, optional
        Unit image direction of the epipolar line through each dot (where its dot moves as depth grows).
        With it a step's miss is split: along the line it may reach ``tolerance`` spacings (a change of
        depth between neighbours), across it only ``across_tolerance`` (no depth change moves a dot
        there), so a depth discontinuity cuts the patch instead of linking a dot of another beam.
    across_tolerance : float
        Largest miss across the epipolar line, in spacings (used with ``along``).
    seedable : (M,) bool, optional
        Dots that may start a patch (default all). Weak detections can then join a patch only where the
        lattice predicts a dot, never start one.
    max_extent : (X, Y), optional
        The grid's size: a dot may not join a patch whose coordinates would then span more than X columns or
        Y rows (a patch that does has linked across a depth step to the wrong row or column somewhere).

    Returns
    -------
    LatticePatches
        Per dot its lattice coordinates (x, y) within its patch and its patch id (0 = the largest, -1 =
        none), the refined basis (2, 2) px and each dot's local steps (M, 2, 2) px.
    """
    uv = np.asarray(uv_px, dtype=float)
    m = len(uv)
    basis = refine_basis(uv, np.asarray(step_x, float), np.asarray(step_y, float), tolerance=tolerance)
    coords = np.zeros((m, 2), dtype=np.int64)
    patch = np.full(m, -1, dtype=np.int64)
    steps = np.broadcast_to(basis, (m, 2, 2)).copy()
    if m < 2:
        return LatticePatches(coords, patch, basis, steps)
    spacing = 0.5 * (np.linalg.norm(basis[0]) + np.linalg.norm(basis[1]))
    gate = tolerance * spacing
    across_gate = across_tolerance * spacing if along is not None else gate
    tree = cKDTree(uv)

    # precomputed single-step edges with the global basis: regularity of each dot (seed order)
    vectors = _SIGN[:, None] * basis[_AXIS]  # (4, 2)
    targets = uv[:, None, :] + vectors[None]  # (M, 4, 2)
    dist, idx = tree.query(targets.reshape(-1, 2), k=1, distance_upper_bound=gate)
    dist, idx = dist.reshape(m, 4), idx.reshape(m, 4)
    found = np.isfinite(dist)
    mutual = np.zeros((m, 4), dtype=bool)
    rows, dirs = np.nonzero(found)
    back = idx[rows, dirs]
    mutual[rows, dirs] = found[back, _OPPOSITE[dirs]] & (idx[back, _OPPOSITE[dirs]] == rows)
    regularity = mutual.sum(axis=1) - np.where(found, dist / gate, 1.0).mean(axis=1)
    strength = np.zeros(m) if weight is None else np.asarray(weight, float)
    seed_order = np.lexsort((-strength, -regularity))

    n_patches = 0
    for seed in seed_order:
        if patch[seed] != -1 or mutual[seed].sum() < 2 or (seedable is not None and not seedable[seed]):
            continue
        label = n_patches
        occupied: dict[tuple[int, int], int] = {(0, 0): int(seed)}
        low, high = np.zeros(2, np.int64), np.zeros(2, np.int64)
        patch[seed] = label
        coords[seed] = 0
        steps[seed] = basis
        heap: list[tuple[float, int, int, int]] = []
        _push(heap, uv, tree, steps, patch, int(seed), gate, along, across_gate)
        while heap:
            cost, i, d, multiple = heapq.heappop(heap)
            j = _target(uv, tree, steps, i, d, multiple, gate, along, across_gate)
            if j < 0 or patch[j] >= 0:
                continue
            if multiple == 2:
                middle = uv[i] + _SIGN[d] * steps[i, _AXIS[d]]
                dm, _ = tree.query(middle, k=1, distance_upper_bound=0.5 * spacing)
                if np.isfinite(dm):
                    continue
            position = coords[i] + multiple * _UNIT[d]
            key = (int(position[0]), int(position[1]))
            if key in occupied:
                continue
            if max_extent is not None and np.any(
                np.maximum(high, position) - np.minimum(low, position) >= max_extent
            ):
                continue
            # the patch's dots around j must agree with the position
            agree, disagree = 0, 0
            local = steps[i].copy()
            for d2 in range(4):
                k2 = idx[j, d2]
                if not found[j, d2] or patch[k2] != label:
                    continue
                if np.array_equal(coords[k2], position + _UNIT[d2]):
                    agree += 1
                    local[_AXIS[d2]] = _SIGN[d2] * (uv[k2] - uv[j])
                else:
                    disagree += 1
            if disagree and disagree >= agree:
                continue
            patch[j] = label
            coords[j] = position
            occupied[key] = int(j)
            low, high = np.minimum(low, position), np.maximum(high, position)
            local[_AXIS[d]] = _SIGN[d] * (uv[j] - uv[i]) / multiple
            steps[j] = local
            _push(heap, uv, tree, steps, patch, int(j), gate, along, across_gate)
        members = np.flatnonzero(patch == label)
        if len(members) < min_patch:
            patch[members] = -2  # tried: not a seed again, dissolved below
        else:
            n_patches += 1
    patch[patch == -2] = -1
    # order patches by size (0 = largest)
    if n_patches:
        sizes = np.bincount(patch[patch >= 0], minlength=n_patches)
        rank = np.empty(n_patches, dtype=np.int64)
        rank[np.argsort(-sizes, kind="stable")] = np.arange(n_patches)
        patch = np.where(patch >= 0, rank[np.maximum(patch, 0)], -1)
    return LatticePatches(coords, patch, basis, steps)


def _miss(uv: np.ndarray, i: int, candidates: np.ndarray, prediction: np.ndarray, along: np.ndarray | None,
          gate: float, across_gate: float) -> tuple[int, float]:
    """The candidate nearest the prediction within the (anisotropic) gate and its cost in gates; (-1, inf) if
    none."""
    best, best_cost = -1, np.inf
    for j in candidates:
        delta = uv[j] - prediction
        if along is None:
            cost = float(np.hypot(*delta)) / gate
        else:
            direction = along[i]
            a = float(delta @ direction)
            c = float(delta[0] * direction[1] - delta[1] * direction[0])
            if abs(c) > across_gate or abs(a) > gate:
                continue
            cost = float(np.hypot(a / gate, c / across_gate)) / np.sqrt(2.0)
        if cost <= 1.0 and cost < best_cost:
            best, best_cost = int(j), cost
    return best, best_cost


def _target(uv, tree, steps, i, d, multiple, gate, along, across_gate) -> int:
    prediction = uv[i] + _SIGN[d] * multiple * steps[i, _AXIS[d]]
    scale = 1.4 if multiple == 2 else 1.0
    candidates = tree.query_ball_point(prediction, gate * scale)
    j, _ = _miss(uv, i, candidates, prediction, along, gate * scale, across_gate * scale)
    return j


def _push(
    heap: list,
    uv: np.ndarray,
    tree: cKDTree,
    steps: np.ndarray,
    patch: np.ndarray,
    i: int,
    gate: float,
    along: np.ndarray | None,
    across_gate: float,
) -> None:
    """Queue dot i's four single steps (cost = miss in gates) and, where no dot is near, double steps."""
    for d in range(4):
        step = _SIGN[d] * steps[i, _AXIS[d]]
        prediction = uv[i] + step
        near = tree.query_ball_point(prediction, gate)
        if near:
            j, cost = _miss(uv, i, near, prediction, along, gate, across_gate)
            if j >= 0 and patch[j] < 0:
                heapq.heappush(heap, (cost, i, d, 1))
            continue
        prediction = uv[i] + 2.0 * step
        near = tree.query_ball_point(prediction, 1.4 * gate)
        j, cost = _miss(uv, i, near, prediction, along, 1.4 * gate, 1.4 * across_gate)
        if j >= 0 and patch[j] < 0:
            heapq.heappush(heap, (1.0 + cost, i, d, 2))
