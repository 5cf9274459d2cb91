"""Grid indices of laser dots: the 2-D lattice in one view, and one consistent labelling over all views.

A point-source grid of beams meets a plane in (very nearly) a projective image of the integer lattice, and
the camera images the plane by another projective map. So in undistorted, normalised image coordinates the
dots of one view are a homography of ``(i, j) ∈ Z²``: :func:`index_lattice` recovers the relative indices
``(i, j)`` of every dot (unknown offset) by growing the lattice from a seed dot and checking it with a
homography fit. The lattice axes are oriented by an image convention (``axes``): by default +i points to
the image's left and +j up, the HLE/Vocal3D convention (+x index moves a dot left, +y up), so the labelling
agrees with HLE files without a hint.

The per-view offsets are fixed in :mod:`vocalgrid.toolkit.calibration.grid_index` by the consistency of
the beam lines through all views, and the absolute index by the edges of the pattern (see its
:class:`~vocalgrid.toolkit.calibration.grid_index.IndexResolution`).

The labeller has its own lattice (:mod:`vocalgrid.toolkit.labelling.lattice`), on purpose: a board is a
plane, so one homography of the whole lattice holds and checks it, and the offsets are settled over many
views; a frame of the folds is curved tissue with depth steps, where no homography holds, the lattice must
be cut into patches at the steps, and each patch's offset is chosen with the rig.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["LatticeIndices", "index_lattice", "AXES"]

#: Image directions (in normalised camera coordinates: +u right, +v down) that the +i / +j lattice axes
#: are chosen closest to, by name.
AXES: dict[str, tuple[float, float]] = {
    "-u": (-1.0, 0.0),
    "+u": (1.0, 0.0),
    "-v": (0.0, -1.0),
    "+v": (0.0, 1.0),
}


@dataclass(frozen=True)
class LatticeIndices:
    """Relative lattice indices of the dots of one view.

    Attributes
    ----------
    ij : (M, 2) int array
        Lattice index of each dot (relative: the seed dot is (0, 0)); ``(-2**31, -2**31)`` for dots that
        are not part of the lattice (see :attr:`assigned`).
    assigned : (M,) bool array
    homography : (3, 3) float array
        Maps ``[i, j, 1]`` to homogeneous normalised image coordinates ``[x, y, w]`` (least squares over
        the assigned dots).
    residual : (M,) float array
        Distance of each assigned dot from the homography's prediction, in lattice steps (NaN otherwise).
    step : float
        Median lattice step in normalised coordinates.
    """

    ij: np.ndarray
    assigned: np.ndarray
    homography: np.ndarray
    residual: np.ndarray
    step: float

    def predict(self, ij: np.ndarray) -> np.ndarray:
        """Normalised image coordinates (K, 2) of lattice indices (K, 2) (floats allowed)."""
        ij = np.asarray(ij, dtype=float).reshape(-1, 2)
        h = np.concatenate([ij, np.ones((len(ij), 1))], axis=1) @ self.homography.T
        return h[:, :2] / h[:, 2:3]


def _basis(xy: np.ndarray, tree: cKDTree) -> tuple[np.ndarray, np.ndarray, float]:
    k = min(5, len(xy))
    distance, index = tree.query(xy, k=k)
    step = float(np.median(distance[:, 1]))
    vectors = (xy[index[:, 1:]] - xy[:, None, :]).reshape(-1, 2)
    length = np.linalg.norm(vectors, axis=-1)
    vectors = vectors[(length > 0.7 * step) & (length < 1.3 * step)]
    if len(vectors) < 4:
        raise ValueError("too few regularly spaced dots to find a lattice")
    angle = np.arctan2(vectors[:, 1], vectors[:, 0])
    doubled = np.stack([np.cos(2 * angle), np.sin(2 * angle)], axis=-1)
    # two clusters of axis directions (mod 180°): k-means on the doubled angle
    centres = np.stack([doubled[0], -doubled[0]])
    for _ in range(20):
        label = np.argmax(doubled @ centres.T, axis=1)
        new = np.stack(
            [doubled[label == c].mean(axis=0) if np.any(label == c) else centres[c] for c in range(2)]
        )
        new /= np.maximum(np.linalg.norm(new, axis=1, keepdims=True), 1e-12)
        if np.allclose(new, centres):
            break
        centres = new
    axes = []
    for c in range(2):
        members = vectors[label == c]
        if len(members) == 0:
            raise ValueError("the dots do not form a 2-D lattice")
        direction = np.array(
            [
                math.cos(math.atan2(centres[c, 1], centres[c, 0]) / 2),
                math.sin(math.atan2(centres[c, 1], centres[c, 0]) / 2),
            ]
        )
        signs = np.sign(members @ direction)
        axes.append(np.median(members * signs[:, None], axis=0))
    return axes[0], axes[1], step


def index_lattice(
    xy: np.ndarray,
    *,
    axes: tuple[str, str] = ("-u", "-v"),
    tolerance: float = 0.3,
) -> LatticeIndices:
    """Relative lattice indices of dots in one view.

    Parameters
    ----------
    xy : (M, 2) float array
        Dot positions in undistorted normalised image coordinates (``X/Z, Y/Z``, camera frame).
    axes : (str, str)
        Image directions (keys of :data:`AXES`) that +i and +j point closest to; default ``("-u", "-v")``
        (+i left, +j up: the HLE convention for +x, +y).
    tolerance : float
        A dot is accepted at a predicted lattice position when it lies within this many lattice steps.

    Returns
    -------
    LatticeIndices

    Raises
    ------
    ValueError
        When the dots do not form a lattice (fewer than 6 dots, no two axis directions, or fewer than 6
        dots consistent with a homography of the lattice).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 6:
        raise ValueError(f"a lattice needs at least 6 dots, got {len(xy)}")
    if axes[0] not in AXES or axes[1] not in AXES:
        raise ValueError(f"axes must name two of {sorted(AXES)}, got {axes!r}")
    tree = cKDTree(xy)
    a, b, step = _basis(xy, tree)
    target_i, target_j = np.array(AXES[axes[0]]), np.array(AXES[axes[1]])
    if abs(target_i @ target_j) > 0.5:
        raise ValueError(f"axes {axes!r} must be perpendicular image directions")
    # orient: +i is the lattice axis closest to target_i (either sign), +j the other one
    if abs(a @ target_i) / np.linalg.norm(a) < abs(b @ target_i) / np.linalg.norm(b):
        a, b = b, a
    a = a if a @ target_i > 0 else -a
    b = b if b @ target_j > 0 else -b

    n = len(xy)
    unassigned = np.iinfo(np.int32).min
    ij = np.full((n, 2), unassigned, dtype=np.int64)
    basis = np.zeros((n, 2, 2))
    seed = int(tree.query(np.median(xy, axis=0))[1])
    ij[seed] = (0, 0)
    basis[seed] = (a, b)
    taken: dict[tuple[int, int], int] = {(0, 0): seed}
    queue = deque([seed])
    while queue:
        p = queue.popleft()
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            target = (int(ij[p, 0]) + sign * (axis == 0), int(ij[p, 1]) + sign * (axis == 1))
            if target in taken:
                continue
            step_vector = sign * basis[p, axis]
            distance, q = tree.query(xy[p] + step_vector)
            if distance > tolerance * np.linalg.norm(step_vector) or ij[q, 0] != unassigned:
                continue
            ij[q] = target
            taken[target] = int(q)
            basis[q] = basis[p]
            basis[q, axis] = sign * (xy[q] - xy[p])
            queue.append(int(q))
    lattice = _refine(xy, ij, ij[:, 0] != unassigned, tree, step, tolerance)
    return _prune(xy, lattice)


def _prune(xy: np.ndarray, lattice: LatticeIndices) -> LatticeIndices:
    """Drop lattice members with fewer than two assigned 4-neighbours, repeatedly: a real grid has no such
    dots except where detections are missing, while stray detections (texture left over from the print,
    dots cut by the board's edge) that a homography prediction happened to adopt beyond the grid's end are
    mostly isolated. The homography is refitted without re-adopting."""
    ij, assigned = lattice.ij.copy(), lattice.assigned.copy()
    unassigned = np.iinfo(np.int32).min
    H = lattice.homography
    for _ in range(20):
        keys = {(int(a), int(b)) for a, b in ij[assigned]}
        count = np.array(
            [
                sum((int(a) + da, int(b) + db) in keys for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)))
                for a, b in ij
            ],
            dtype=int,
        )
        probe = LatticeIndices(
            ij=ij, assigned=assigned, homography=H, residual=np.full(len(xy), np.nan), step=lattice.step
        )
        residual = np.full(len(xy), np.inf)
        residual[assigned] = np.linalg.norm(
            probe.predict(ij[assigned]) - xy[assigned], axis=-1
        ) / _local_step(probe, ij[assigned])
        # a dot of the grid fits the plane's homography to a few hundredths of a step; a stray one anywhere
        # within the adoption tolerance
        off = assigned & (residual > max(0.12, 4.0 * float(np.median(residual[assigned]))))
        lonely = assigned & ((count < 2) | off)
        if not lonely.any() or assigned.sum() - lonely.sum() < 6:
            break
        assigned &= ~lonely
        ij[lonely] = unassigned
        H = _fit_homography(ij[assigned], xy[assigned])
    if np.array_equal(assigned, lattice.assigned):
        return lattice
    H = _fit_homography(ij[assigned], xy[assigned])
    pruned = LatticeIndices(
        ij=ij, assigned=assigned, homography=H, residual=np.full(len(xy), np.nan), step=lattice.step
    )
    residual = np.full(len(xy), np.nan)
    residual[assigned] = np.linalg.norm(pruned.predict(ij[assigned]) - xy[assigned], axis=-1) / _local_step(
        pruned, ij[assigned]
    )
    return LatticeIndices(ij=ij, assigned=assigned, homography=H, residual=residual, step=lattice.step)


def _fit_homography(ij: np.ndarray, xy: np.ndarray) -> np.ndarray:
    H, _ = cv2.findHomography(ij.astype(np.float64), xy.astype(np.float64), 0)
    if H is None:
        raise ValueError("the dots do not form a lattice (no homography)")
    return H


def _refine(
    xy: np.ndarray, ij: np.ndarray, assigned: np.ndarray, tree: cKDTree, step: float, tolerance: float
) -> LatticeIndices:
    """Check the grown lattice with a homography; drop outliers, then adopt every dot it predicts."""
    unassigned = np.iinfo(np.int32).min
    for _ in range(3):
        if assigned.sum() < 6:
            raise ValueError(f"only {int(assigned.sum())} dots form a lattice (need ≥ 6)")
        H = _fit_homography(ij[assigned], xy[assigned])
        lattice = LatticeIndices(
            ij=ij, assigned=assigned, homography=H, residual=np.full(len(xy), np.nan), step=step
        )
        # predicted positions of every lattice node in (and one beyond) the assigned range
        lo = ij[assigned].min(axis=0) - 2
        hi = ij[assigned].max(axis=0) + 2
        gi, gj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        nodes = np.stack([gi.ravel(), gj.ravel()], axis=-1)
        predicted = lattice.predict(nodes)
        distance, nearest = tree.query(predicted)
        local = _local_step(lattice, nodes)
        good = distance <= tolerance * local
        new_ij = np.full_like(ij, unassigned)
        best = np.full(len(xy), np.inf)
        for node, q, d, ok in zip(nodes, nearest, distance / local, good):
            if ok and d < best[q]:
                best[q] = d
                new_ij[q] = node
        new_assigned = new_ij[:, 0] != unassigned
        if np.array_equal(new_assigned, assigned) and np.array_equal(new_ij[assigned], ij[assigned]):
            break
        ij, assigned = new_ij, new_assigned
    H = _fit_homography(ij[assigned], xy[assigned])
    lattice = LatticeIndices(
        ij=ij, assigned=assigned, homography=H, residual=np.full(len(xy), np.nan), step=step
    )
    residual = np.full(len(xy), np.nan)
    residual[assigned] = np.linalg.norm(lattice.predict(ij[assigned]) - xy[assigned], axis=-1) / _local_step(
        lattice, ij[assigned]
    )
    return LatticeIndices(ij=ij, assigned=assigned, homography=H, residual=residual, step=step)


def _local_step(lattice: LatticeIndices, nodes: np.ndarray) -> np.ndarray:
    nodes = np.asarray(nodes, dtype=float)
    p = lattice.predict(nodes)
    di = np.linalg.norm(lattice.predict(nodes + (1.0, 0.0)) - p, axis=-1)
    dj = np.linalg.norm(lattice.predict(nodes + (0.0, 1.0)) - p, axis=-1)
    return np.minimum(di, dj)
