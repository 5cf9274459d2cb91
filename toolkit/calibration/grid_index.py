"""One grid index for the dots of all views: which beam made each dot.

:func:`~vocalgrid.toolkit.calibration.grid.index_lattice` gives each view's dots lattice indices relative to
a seed dot of that view. Here they become beam indices shared by all views, in two steps: the per-view
integer offsets that make the beam lines through all views consistent (:func:`align_views`), then the
absolute index of the common labelling (:func:`_absolute_offset`, recorded as an :class:`IndexResolution`):
per axis from an :class:`IndexHint`, from every beam being seen, from a view that shows an end of the
pattern, else from a nominal rig or from the parametric model's centring convention, and refused (with a
message saying what would decide it) when the best and second-best offsets cannot be told apart.

Why not in :mod:`~vocalgrid.toolkit.calibration.grid`: that module is the lattice of one view, arrays in and
out (2-D normalised image coordinates), and :mod:`~vocalgrid.toolkit.calibration.laser_views` builds each
view's observation on it. Indexing across views works on those observations (board planes, 3-D hits) and
scores offsets by fitting beams (:mod:`~vocalgrid.toolkit.calibration.beams`); in ``grid`` it would import
``laser_views``, which imports ``grid``: a cycle, and a 2-D helper tied to the whole calibration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vocalgrid.toolkit.geometry import Camera, LaserProjector, ParametricLaserProjector

from .beams import common_origin, fit_beam_lines, fit_parametric
from .intrinsics import CalibrationError
from .laser_views import ViewObservation

__all__ = ["IndexHint", "IndexResolution", "align_views", "NOMINAL_MARGIN_BEAMS", "CENTRING_MARGIN"]


@dataclass(frozen=True)
class IndexHint:
    """Which beam made the dot nearest ``uv_px`` in view ``view``: fixes the absolute grid index."""

    view: str
    uv_px: tuple[float, float]
    beam_xy: tuple[int, int]


# ----------------------------------------------------------------------------------------------- alignment

_KEY = 1 << 20


def _encode(ij: np.ndarray) -> np.ndarray:
    ij = np.asarray(ij, dtype=np.int64)
    return (ij[..., 0] + _KEY // 2) * _KEY + (ij[..., 1] + _KEY // 2)


def _decode(key: np.ndarray) -> np.ndarray:
    key = np.asarray(key, dtype=np.int64)
    return np.stack([key // _KEY - _KEY // 2, key % _KEY - _KEY // 2], axis=-1)


def _view_data(obs: ViewObservation) -> tuple[np.ndarray, np.ndarray]:
    ok = obs.lattice.assigned & np.all(np.isfinite(obs.hits_xyz_mm), axis=1)
    return obs.lattice.ij[ok], obs.hits_xyz_mm[ok]


def _lines_from(labelled: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lines (keys, points, directions) through points with the same label key over ≥ 2 views."""
    keys = np.concatenate([k for k, _ in labelled])
    xyz = np.concatenate([p for _, p in labelled])
    order = np.argsort(keys, kind="stable")
    keys, xyz = keys[order], xyz[order]
    unique, start, count = np.unique(keys, return_index=True, return_counts=True)
    many = count >= 2
    out_keys, points, directions = [], [], []
    for key, s, c in zip(unique[many], start[many], count[many]):
        pts = xyz[s : s + c]
        centre = pts.mean(axis=0)
        if c == 2:
            d = pts[1] - pts[0]
        else:
            d = np.linalg.svd(pts - centre, full_matrices=False)[2][0]
        norm = np.linalg.norm(d)
        if norm < 1e-9:
            continue
        d = d / norm
        if d[2] < 0:
            d = -d
        out_keys.append(key)
        points.append(centre)
        directions.append(d)
    if not out_keys:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    return np.array(out_keys), np.array(points), np.array(directions)


def _match_view(
    obs: ViewObservation, keys: np.ndarray, points: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, int, int]:
    """Best integer offset of a view's lattice given lines: (offset (2,), inliers, matches)."""
    ij, xyz = _view_data(obs)
    if len(keys) == 0 or len(ij) == 0:
        return np.zeros(2, np.int64), 0, 0
    _, predicted = obs.plane.intersect(points, directions)
    good = np.all(np.isfinite(predicted), axis=1)
    if not good.any():
        return np.zeros(2, np.int64), 0, 0
    distance, nearest = cKDTree(xyz).query(predicted[good])
    close = distance < 0.3 * obs.spacing_mm
    if not close.any():
        return np.zeros(2, np.int64), 0, 0
    offsets = _decode(keys[good][close]) - ij[nearest[close]]
    values, counts = np.unique(_encode(offsets), return_counts=True)
    best = int(np.argmax(counts))
    return _decode(values[best]), int(counts[best]), int(close.sum())


def align_views(
    observations: Sequence[ViewObservation], *, progress: Callable[[int, int], None] | None = None
) -> tuple[list[np.ndarray | None], dict[str, str]]:
    """Integer index offsets that make every view's lattice agree with one common labelling.

    A dot of view ``v`` with lattice index ``ij`` gets the common label ``ij + offset_v``. The view with the
    most dots is the reference (offset 0). Two further views at well separated depths are aligned by
    searching all offsets of the second and keeping the one whose beam lines, intersected with the third
    view's plane, land on its dots; every other view is then matched against the lines of the aligned ones,
    and all offsets are re-checked against the lines of all views.

    Parameters
    ----------
    observations : sequence of ViewObservation
        At least three views, each with its dots' lattice indices (its own frame), their hits on the board
        plane (camera frame, mm) and the board depth.
    progress : callable ``(done, total)``, optional
        Called after each further view (beyond the three that fix the labelling) is aligned.

    Returns
    -------
    offsets : list of (2,) int arrays or None
        Per view, the ``(Δx, Δy)`` lattice index offset; None for views that could not be aligned.
    problems : dict
        View name → reason, for views that could not be aligned.

    Raises
    ------
    CalibrationError
        With fewer than three views, or when the two views that fix the labelling share too few beams.
    """
    n = len(observations)
    if n < 3:
        raise CalibrationError(f"LPU calibration needs at least 3 views with a laser grid, got {n}")
    data = [_view_data(o) for o in observations]
    depth = np.array([o.depth_mm for o in observations])
    ref = int(np.argmax([len(d[0]) for d in data]))
    others = [i for i in range(n) if i != ref]
    b = max(others, key=lambda i: abs(depth[i] - depth[ref]))
    rest = [i for i in others if i != b]
    c = max(rest, key=lambda i: min(abs(depth[i] - depth[ref]), abs(depth[i] - depth[b])))
    offsets: list[np.ndarray | None] = [None] * n
    offsets[ref] = np.zeros(2, np.int64)
    ref_keys = _encode(data[ref][0])
    ref_order = np.argsort(ref_keys)
    ref_keys_sorted = ref_keys[ref_order]

    def lines_for(kb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _lines_from([(ref_keys, data[ref][1]), (_encode(data[b][0] + kb), data[b][1])])

    # candidate offsets of b: those that overlap the reference labels substantially
    ij_ref, ij_b = data[ref][0], data[b][0]
    lo = ij_ref.min(axis=0) - ij_b.max(axis=0)
    hi = ij_ref.max(axis=0) - ij_b.min(axis=0)
    min_overlap = max(6, int(0.3 * min(len(ij_ref), len(ij_b))))
    scored = []
    for dx in range(int(lo[0]), int(hi[0]) + 1):
        for dy in range(int(lo[1]), int(hi[1]) + 1):
            kb = np.array([dx, dy])
            keys = _encode(ij_b + kb)
            pos = np.searchsorted(ref_keys_sorted, keys)
            overlap = int(np.sum(ref_keys_sorted[np.minimum(pos, len(ref_keys_sorted) - 1)] == keys))
            if overlap < min_overlap:
                continue
            _, inliers, _ = _match_view(observations[c], *lines_for(kb))
            scored.append((inliers, overlap, dx, dy))
    if not scored:
        raise CalibrationError(
            f"views {observations[ref].name} and {observations[b].name} share too few beams to be aligned"
        )
    scored.sort(reverse=True)
    best_total, best_kb = -1, None
    for inliers, _, dx, dy in scored[:12]:
        kb = np.array([dx, dy])
        keys, points, directions = lines_for(kb)
        total = sum(_match_view(observations[i], keys, points, directions)[1] for i in rest)
        if total > best_total:
            best_total, best_kb = total, kb
    offsets[b] = best_kb
    kc, inliers, _ = _match_view(observations[c], *lines_for(best_kb))
    offsets[c] = kc

    def aligned_lines(exclude: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _lines_from(
            [
                (_encode(data[i][0] + offsets[i]), data[i][1])
                for i in range(n)
                if offsets[i] is not None and i != exclude
            ]
        )

    problems: dict[str, str] = {}
    pending = sorted((i for i in rest if i != c), key=lambda i: abs(depth[i] - depth[ref]))
    for done, i in enumerate(pending):
        k, inliers, matches = _match_view(observations[i], *aligned_lines())
        if inliers < max(6, 0.5 * len(data[i][0])):
            problems[observations[i].name] = (
                f"its dots do not fit the beam lines of the other views ({inliers} of {len(data[i][0])} dots)"
            )
            continue
        offsets[i] = k
        if progress is not None:
            progress(done + 1, len(pending))
    for _ in range(3):  # re-check every view against the lines of all the others
        changed = False
        for i in range(n):
            if offsets[i] is None or i == ref:
                continue
            k, inliers, _ = _match_view(observations[i], *aligned_lines(exclude=i))
            if inliers < max(6, 0.5 * len(data[i][0])):
                problems[observations[i].name] = (
                    f"its dots do not fit the beam lines of the other views ({inliers} of {len(data[i][0])} "
                    "dots)"
                )
                offsets[i] = None
                changed = True
            elif not np.array_equal(k, offsets[i]):
                offsets[i] = k
                changed = True
        if not changed:
            break
    return offsets, problems


def _edge_evidence(
    obs: ViewObservation, offset: np.ndarray, camera: Camera, axis: int, end: int, label_end: int
) -> bool:
    """Whether a view shows the pattern end ``label_end`` (common labels) along ``axis`` on side ``end``
    (+1 high, −1 low): the next lattice row lies inside the image but holds no dot."""
    ij = obs.lattice.ij[obs.lattice.assigned]
    labels = ij + offset
    row = labels[labels[:, axis] == label_end]
    if len(row) < 3 or np.sum(labels[:, axis] == label_end + end) >= 3:
        # a view that holds dots in the next row (one that the 5 % rule of _absolute_offset left out as too
        # sparse over all views) shows no end there
        return False
    beyond = row.copy()
    beyond[:, axis] += end
    xy = obs.lattice.predict(beyond - offset)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    uv = camera.project(rays)
    margin = 0.5 * obs.lattice.step * camera.fx_px
    inside = camera.contains(uv, margin_px=margin)
    if obs.board_extent_mm is not None:
        # where the board is not, a missing dot says nothing about the pattern
        normal = obs.R_cam_from_board[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (obs.t_cam_from_board_mm @ normal) / (rays @ normal)
        local = (rays * s[:, None] - obs.t_cam_from_board_mm) @ obs.R_cam_from_board
        x0, y0, x1, y1 = obs.board_extent_mm
        inside &= (local[:, 0] >= x0) & (local[:, 0] <= x1) & (local[:, 1] >= y0) & (local[:, 1] <= y1)
    return bool(inside.sum() >= max(3, 0.5 * len(row)))


#: A nominal rig decides an axis when the second-best offset's beams are off by this many beam spacings
#: more than the best one's (median angle to the nominal beams).
NOMINAL_MARGIN_BEAMS = 0.3
#: The centring convention decides when the second-best offset's point-to-ray RMS exceeds the best one's
#: by this fraction.
CENTRING_MARGIN = 0.03


@dataclass(frozen=True)
class IndexResolution:
    """How the absolute grid index was fixed.

    Attributes
    ----------
    shift : (int, int)
        Beam index (x, y) of common label (0, 0).
    sources : (str, str)
        Per axis: ``"hint"``, ``"extent"`` (every beam seen), ``"edge"`` (a view shows an end of the
        pattern), ``"nominal"`` (beams nearest a nominal rig's) or ``"centring"`` (the parametric model's
        centring convention fits best).
    margin : float or None
        For ``"nominal"``: how much farther (in beam spacings, median angle) the second-best offset's beams
        are from the nominal ones than the best offset's; for ``"centring"``: the second-best offset's
        point-to-ray RMS over the best one's, minus 1.
    candidates : tuple of ((int, int), float)
        Every offset tried with its score (nominal: median angle in degrees; centring: RMS in mm).
    detail : str
        One sentence for reports.
    """

    shift: tuple[int, int]
    sources: tuple[str, str]
    margin: float | None = None
    candidates: tuple[tuple[tuple[int, int], float], ...] = ()
    detail: str = ""

    def as_dict(self) -> dict[str, object]:
        return {"shift": list(self.shift), "sources": {"x": self.sources[0], "y": self.sources[1]},
                "margin": self.margin, "candidates": [{"shift": list(s), "score": v} for s,
                                                      v in self.candidates],
                "detail": self.detail}  # fmt: skip


def _labelled_hits(
    observations: Sequence[ViewObservation], offsets: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    labels, hits = [], []
    for o, k in zip(observations, offsets):
        ij, xyz = _view_data(o)
        labels.append(ij + k)
        hits.append(xyz)
    return np.concatenate(labels), np.concatenate(hits)


def _score_nominal(
    labels: np.ndarray, hits: np.ndarray, candidates: list[np.ndarray], nominal: LaserProjector
) -> list[float]:
    keys, _, directions = _lines_from([(_encode(labels), hits)])
    label_ij = _decode(keys)
    _, nominal_dirs = nominal.beams()
    nx, ny = nominal.grid_shape
    scores = []
    for s in candidates:
        xy = label_ij + s
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny)
        d = nominal_dirs[xy[inside, 0] * ny + xy[inside, 1]]
        angle = np.degrees(
            np.arctan2(
                np.linalg.norm(np.cross(directions[inside], d), axis=1),
                np.sum(directions[inside] * d, axis=1),
            )
        )
        scores.append(float(np.median(angle)) if angle.size else math.inf)
    return scores


def _score_centring(
    labels: np.ndarray,
    hits: np.ndarray,
    candidates: list[np.ndarray],
    grid_shape: tuple[int, int],
    centring: str,
) -> list[float]:
    nx, ny = grid_shape
    rng = np.random.default_rng(0)
    pick = (
        rng.choice(len(labels), size=min(len(labels), 3000), replace=False)
        if len(labels) > 3000
        else np.arange(len(labels))
    )
    scores = []
    for s in candidates:
        xy = labels + s
        index = np.where(
            (xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny),
            xy[:, 0] * ny + xy[:, 1],
            -1,
        )
        lines = fit_beam_lines([index], [hits], nx * ny)
        try:
            origin, _ = common_origin(lines.points_mm, lines.directions)
            fit = fit_parametric(
                index[pick], hits[pick], grid_shape, lines=lines, origin_mm=origin, centring=centring
            )
            scores.append(min(fit.cost_by_centring.values()))
        except CalibrationError:
            scores.append(math.inf)
    return scores


def _absolute_offset(
    observations: Sequence[ViewObservation],
    offsets: Sequence[np.ndarray],
    camera: Camera,
    grid_shape: tuple[int, int],
    hint: IndexHint | None,
    *,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
) -> IndexResolution:
    """The beam index (x, y) of common label (0, 0), and how it was found.

    Per axis, in this order: a hint; every beam seen; a view that shows an end of the pattern (the next
    lattice row lies on the board, inside the image, and holds no dot). Axes still open are resolved together:
    by the nominal rig if one is given (the offset whose fitted beam lines are nearest the nominal beams),
    else by the parametric model's centring convention (the offset whose point-to-ray RMS is lowest). The
    decision is refused only when the best and second-best offsets are too close to tell apart.
    """
    if hint is not None:
        for obs, k in zip(observations, offsets):
            if obs.name == hint.view:
                ok = obs.lattice.assigned
                d = np.linalg.norm(obs.dots_uv_px[ok] - np.asarray(hint.uv_px, float), axis=1)
                label = obs.lattice.ij[ok][int(np.argmin(d))] + k
                shift = np.asarray(hint.beam_xy, np.int64) - label
                return IndexResolution(
                    shift=(int(shift[0]), int(shift[1])),
                    sources=("hint", "hint"),
                    detail=f"from the index hint in {hint.view}",
                )
        raise ValueError(
            f"IndexHint.view {hint.view!r} is not among the views used: "
            f"{', '.join(o.name for o in observations)}"
        )
    if nominal is not None and tuple(nominal.grid_shape) != tuple(grid_shape):
        raise CalibrationError(
            f"the nominal rig's grid is {nominal.grid_shape[0]}×{nominal.grid_shape[1]}, the calibration's "
            f"{grid_shape[0]}×{grid_shape[1]}"
        )
    labels_all = np.concatenate([o.lattice.ij[o.lattice.assigned] + k for o, k in zip(observations, offsets)])
    # a few stray detections adopted into a lattice beyond the grid's end must not widen the pattern: rows and
    # columns with fewer than 5 % of the fullest one's dots do not count (their dots get no beam)
    lo, hi = np.zeros(2, np.int64), np.zeros(2, np.int64)
    for axis in (0, 1):
        values, counts = np.unique(labels_all[:, axis], return_counts=True)
        kept = values[counts >= max(3, 0.05 * counts.max())]
        lo[axis], hi[axis] = kept.min(), kept.max()
    shift = np.zeros(2, np.int64)
    sources = ["", ""]
    open_axes: list[int] = []
    seen = []
    for axis, name in ((0, "x"), (1, "y")):
        extent = int(hi[axis] - lo[axis] + 1)
        size = grid_shape[axis]
        seen.append(f"{extent} of {size} beams along {name}")
        if extent > size:
            raise CalibrationError(
                f"the dots span {extent} beams along {name}, more than the grid's {size}: wrong grid size, "
                "or views mislabelled"
            )
        low_edge = any(
            _edge_evidence(o, k, camera, axis, -1, int(lo[axis])) for o, k in zip(observations, offsets)
        )
        high_edge = any(
            _edge_evidence(o, k, camera, axis, +1, int(hi[axis])) for o, k in zip(observations, offsets)
        )
        if extent == size:
            shift[axis], sources[axis] = -lo[axis], "extent"
        elif low_edge and not high_edge:
            shift[axis], sources[axis] = -lo[axis], "edge"
        elif high_edge and not low_edge:
            shift[axis], sources[axis] = size - 1 - hi[axis], "edge"
        elif low_edge and high_edge:
            raise CalibrationError(
                f"the pattern's both ends along {name} are seen, {extent} beams apart, but the grid has "
                f"{size}: wrong grid size?"
            )
        else:
            open_axes.append(axis)
    if not open_axes:
        return IndexResolution(shift=(int(shift[0]), int(shift[1])), sources=(sources[0], sources[1]),
                               detail="; ".join(f"{n}: {s}" for n, s in zip("xy", sources)))  # fmt: skip
    ranges = []
    for axis in (0, 1):
        if axis in open_axes:
            ranges.append(range(int(-lo[axis]), int(grid_shape[axis] - 1 - hi[axis]) + 1))
        else:
            ranges.append(range(int(shift[axis]), int(shift[axis]) + 1))
    candidates = [np.array([a, b], np.int64) for a in ranges[0] for b in ranges[1]]
    labels, hits = _labelled_hits(observations, offsets)
    names = " and ".join("xy"[a] for a in open_axes)
    if nominal is not None:
        scores = _score_nominal(labels, hits, candidates, nominal)
        unit = (
            math.degrees(nominal.beam_spacing_rad)
            if isinstance(nominal, ParametricLaserProjector)
            else _median_spacing_deg(nominal)
        )
        source = "nominal"
    else:
        scores = _score_centring(labels, hits, candidates, (int(grid_shape[0]), int(grid_shape[1])), centring)
        source = "centring"
    order = np.argsort(scores)
    best = candidates[int(order[0])]
    table = tuple(((int(c[0]), int(c[1])), float(v)) for c, v in zip(candidates, scores))
    if len(candidates) == 1:
        margin = math.inf
    elif source == "nominal":
        margin = (scores[int(order[1])] - scores[int(order[0])]) / unit
    else:
        margin = scores[int(order[1])] / max(scores[int(order[0])], 1e-12) - 1.0
    threshold = NOMINAL_MARGIN_BEAMS if source == "nominal" else CENTRING_MARGIN
    second = candidates[int(order[1])] if len(candidates) > 1 else best
    if source == "nominal":
        detail = (f"{names} from the nominal rig: offset {tuple(int(v) for v in best)} puts the beams "
                  f"{scores[int(order[0])]:.3f}° (median) from the nominal ones, the next best "
                  f"{tuple(int(v) for v in second)} "
                  f"{scores[int(order[1])] if len(candidates) > 1 else math.nan:.3f}°; margin {margin:.2f} "
                  f"beam spacings (needs ≥ {threshold:g})")  # fmt: skip
    else:
        detail = (f"{names} from the centring convention: offset {tuple(int(v) for v in best)} fits the "
                  f"parametric model with point-to-ray RMS {scores[int(order[0])]:.4f} mm, the next best "
                  f"{tuple(int(v) for v in second)} "
                  f"{scores[int(order[1])] if len(candidates) > 1 else math.nan:.4f} mm; margin "
                  f"{100 * margin:.1f} % (needs ≥ {100 * threshold:g} %)")  # fmt: skip
    if not margin >= threshold:
        raise CalibrationError(
            f"no view shows an end of the dot pattern along {names} (seen: "
            f"{', '.join(seen[a] for a in open_axes)}), and the "
            f"{'nominal rig' if source == 'nominal' else 'centring convention'} cannot tell the offsets "
            f"apart ({detail}); give an index hint (a dot's pixel in one view and its beam)"
            + ("" if nominal is not None else " or a nominal rig")
        )
    for axis in open_axes:
        sources[axis] = source
    return IndexResolution(
        shift=(int(best[0]), int(best[1])),
        sources=(sources[0], sources[1]),
        margin=float(margin),
        candidates=table,
        detail=detail,
    )


def _median_spacing_deg(projector: LaserProjector) -> float:
    nx, ny = projector.grid_shape
    _, d = projector.beams()
    d = d.reshape(nx, ny, 3)
    cos = np.sum(d[1:] * d[:-1], axis=-1)
    return float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))
