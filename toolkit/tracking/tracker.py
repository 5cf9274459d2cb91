"""Propagate beam labels from one labelled frame to a whole video, and triangulate every frame.

At 4000 fps a laser dot moves at most about 1.5 px per frame, and only along its beam's epipolar curve
(camera and LPU are rigid, so camera drift changes only the depth at which a beam hits the tissue).
Neighbouring dots are about one grid spacing apart, so a dot is recognised by being the detection nearest
to where its beam's dot was last seen. :func:`track_labels` does this for blocks of frames at once:

1. A *reference* position per beam: where it was last labelled (starting from the labelled frame; beams
   unlabelled there get a prediction from their labelled grid neighbours' depth when ``fill_missing``).
2. For a block of ``block_frames`` frames, the nearest-reference assignment (a Voronoi partition capped at
   ``max_step_px``) is painted once into a label image; every detection of the block is labelled by one
   look-up. Two detections of one frame claiming the same beam: the nearer keeps it.
3. The reference moves to each beam's latest labelled position, so slow drift is followed; a dot that
   vanishes (into the glottis) keeps its last reference and is picked up again when it reappears there.
4. All labelled dots are triangulated at once (:class:`RayTable` unprojection, closest points of camera ray
   and beam); labels whose reprojection error or ray–beam gap exceeds the limits are dropped.

The work per frame is a few vectorised operations per dot and no per-frame Python loop, so tracking plus
triangulation runs at tens of thousands of frames per second on one core (``vocalgrid bench label``).
Blocks run forward from the labelled frame to the end and backward from it to the start.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vocalgrid.toolkit.geometry import Rig

from .rays import RayTable

__all__ = ["Tracks", "track_labels", "track_labels_streamed", "triangulate_tracks"]

logger = logging.getLogger(__name__)

_BIG_KEY = np.iinfo(np.int64).max


@dataclass(frozen=True)
class Tracks:
    """Labelled and triangulated dots of a video, aligned with its frames and the beam grid.

    Attributes
    ----------
    uv_px : (F, X, Y, 2) float64 array
        Pixel of each beam's dot (column, row); NaN where the beam is unlabelled in that frame or its
        label was rejected by the triangulation limits.
    xyz_mm : (F, X, Y, 3) float64 array
        Triangulated point on the beam (camera frame, mm); NaN where ``valid`` is False.
    valid : (F, X, Y) bool array
        Labelled and accepted (finite ``uv_px`` ⇔ ``valid``).
    residual_px : (F, X, Y) float64 array
        Reprojection error of every label that was tried (also of rejected ones); NaN where no label.
    gap_mm : (F, X, Y) float64 array
        Distance between camera ray and beam line (mm); NaN where no label.
    start_frame : int
        The frame whose labels were propagated.
    """

    uv_px: np.ndarray
    xyz_mm: np.ndarray
    valid: np.ndarray
    residual_px: np.ndarray
    gap_mm: np.ndarray
    start_frame: int

    def __post_init__(self) -> None:
        uv = np.asarray(self.uv_px, dtype=np.float64)
        if uv.ndim != 4 or uv.shape[-1] != 2:
            raise ValueError(f"Tracks.uv_px must have shape (F, X, Y, 2), got {uv.shape}")
        shape = uv.shape[:3]
        checks = {
            "xyz_mm": (shape + (3,), np.float64),
            "valid": (shape, bool),
            "residual_px": (shape, np.float64),
            "gap_mm": (shape, np.float64),
        }
        for name, (expected, dtype) in checks.items():
            value = np.asarray(getattr(self, name), dtype=dtype)
            if value.shape != expected:
                raise ValueError(f"Tracks.{name} must have shape {expected}, got {value.shape}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "uv_px", uv)
        object.__setattr__(self, "start_frame", int(self.start_frame))

    @property
    def n_frames(self) -> int:
        return int(self.uv_px.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (int(self.uv_px.shape[1]), int(self.uv_px.shape[2]))

    def labelled_per_frame(self) -> np.ndarray:
        """(F,) number of accepted labels per frame."""
        return self.valid.sum(axis=(1, 2))

    def mean_residual_px(self) -> float:
        """Mean reprojection error of the accepted labels (NaN without any)."""
        values = self.residual_px[self.valid]
        return float(values.mean()) if values.size else math.nan


def _as_uv_list(detections: Sequence[object]) -> list[np.ndarray]:
    out = []
    for f, item in enumerate(detections):
        uv = getattr(item, "uv_px", item)
        uv = np.asarray(uv, dtype=np.float64)
        if uv.size == 0:
            uv = uv.reshape(0, 2)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"detections[{f}] must be (M, 2) pixel positions or Dots, got shape {uv.shape}")
        out.append(uv)
    return out


def triangulate_tracks(
    rig: Rig,
    frame: np.ndarray,
    beam: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    *,
    table: RayTable | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triangulate labelled dots given as flat arrays (vectorised, look-up-table unprojection).

    Parameters
    ----------
    rig : Rig
        Camera and LPU.
    frame, beam : (M,) int arrays
        Frame index (not used: the triangulation is the same in every frame) and flat beam index
        ``n = x·Y + y`` of each dot.
    u, v : (M,) float arrays
        Pixel position of each dot (px, distorted: column ``u``, row ``v``).
    table : RayTable, optional
        Reuse a table built for ``rig.camera``.

    Returns
    -------
    xyz_mm : (M, 3) float array
        Closest point on the beam (camera frame, mm).
    gap_mm : (M,) float array
        Camera-ray to beam distance (mm).
    residual_px : (M,) float array
        Reprojection error of ``xyz_mm`` (px).
    in_front : (M,) bool array
        Both line parameters positive, the point in front of the camera and its reprojection finite.
    """
    table = table if table is not None else RayTable(rig.camera)
    origins, directions = rig.beams()
    x, y = table.normalized_xy(np.asarray(u, dtype=float), np.asarray(v, dtype=float))
    ox, oy, oz = origins[beam, 0], origins[beam, 1], origins[beam, 2]
    dx, dy, dz = directions[beam, 0], directions[beam, 1], directions[beam, 2]
    # camera line s·r with r = (x, y, 1); beam line o + t·d, |d| = 1
    rr = x * x + y * y + 1.0
    rd = x * dx + y * dy + dz
    ro = x * ox + y * oy + oz
    do = dx * ox + dy * oy + dz * oz
    with np.errstate(divide="ignore", invalid="ignore"):
        denominator = rr - rd * rd
        s = (ro - rd * do) / denominator
        t = (rd * ro - rr * do) / denominator
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    gx, gy, gz = s * x - px, s * y - py, s - pz
    gap = np.sqrt(gx * gx + gy * gy + gz * gz)
    pu, pv = table.project_xy(px, py, pz)
    du, dv = pu - u, pv - v
    residual = np.sqrt(du * du + dv * dv)
    with np.errstate(invalid="ignore"):
        in_front = (s > 0) & (t > 0) & (pz > 0) & np.isfinite(residual)
    return np.stack([px, py, pz], axis=-1), gap, residual, in_front


def _predict_missing(rig: Rig, ref_uv: np.ndarray, table: RayTable) -> np.ndarray:
    """Predicted pixels (N, 2) of beams without a reference, from the mean depth of their labelled grid
    neighbours (4-neighbourhood, at least two needed); NaN where no prediction."""
    nx, ny = rig.grid_shape
    known = np.all(np.isfinite(ref_uv), axis=1)
    out = np.full_like(ref_uv, np.nan)
    if known.sum() < 2:
        return out
    beams = np.flatnonzero(known)
    xyz, _, _, ok = triangulate_tracks(
        rig, np.zeros(len(beams), int), beams, ref_uv[beams, 0], ref_uv[beams, 1], table=table
    )
    depth = np.full(nx * ny, np.nan)
    depth[beams[ok]] = xyz[ok, 2]
    grid = depth.reshape(nx, ny)
    padded = np.pad(grid, 1, constant_values=np.nan)
    neighbours = np.stack([padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]])
    count = np.isfinite(neighbours).sum(axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.where(count >= 2, np.nansum(neighbours, axis=0) / np.maximum(count, 1), np.nan).ravel()
    todo = np.flatnonzero(~known & np.isfinite(mean))
    if todo.size == 0:
        return out
    origins, directions = rig.beams()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (mean[todo] - origins[todo, 2]) / directions[todo, 2]
    points = origins[todo] + t[:, None] * directions[todo]
    good = t > 0
    pu, pv = table.project_xy(points[:, 0], points[:, 1], points[:, 2])
    uv = np.stack([pu, pv], axis=-1)
    good &= rig.camera.contains(uv)
    out[todo[good]] = uv[good]
    return out


def track_labels(
    detections: Sequence[object],
    rig: Rig,
    *,
    start_frame: int,
    beam_index: np.ndarray,
    max_step_px: float | None = None,
    block_frames: int = 32,
    max_residual_px: float = 2.0,
    max_gap_mm: float | None = None,
    fill_missing: bool = True,
    table: RayTable | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Tracks:
    """Propagate the labels of ``start_frame`` to every frame and triangulate all labelled dots.

    Parameters
    ----------
    detections : sequence of F (M_f, 2) arrays or :class:`~vocalgrid.toolkit.detection.Dots`
        Dot positions per frame (distorted pixels, column/row), finite and inside the camera's image.
    rig : Rig
        Camera and LPU (grid X × Y).
    start_frame : int
        The labelled frame (e.g. the most-closed frame).
    beam_index : (M_start,) int array
        Flat beam index ``n = x·Y + y`` of each detection of ``start_frame``; −1 = unlabelled.
    max_step_px : float, optional
        Largest distance (px) between a dot and its beam's reference position (the last labelled one);
        default 0.45 × the median nearest-neighbour distance of the labelled dots (just under half the
        grid spacing, so neighbouring beams never compete).
    block_frames : int
        Frames labelled against one reference; the reference is updated between blocks. Larger blocks are
        faster; dots must stay within ``max_step_px`` of their reference over a block.
    max_residual_px : float
        Labels whose reprojection error exceeds this (px) are dropped (the dot is not on its beam's epipolar
        curve: a wrong label).
    max_gap_mm : float, optional
        The same for the camera-ray to beam distance (mm); ``None`` applies no gap limit.
    fill_missing : bool
        Also look for beams unlabelled in ``start_frame``, at the position predicted from their labelled
        grid neighbours' depth (accepted only if they also pass the triangulation limits).
    table : RayTable, optional
        Reuse the unprojection table of ``rig.camera``.
    progress : callable, optional
        ``progress(done, total)`` over the blocks.

    Returns
    -------
    Tracks
        Per frame and beam (F, X, Y): the dot's pixel (px), its triangulated point (camera frame, mm), the
        reprojection error (px), the ray–beam gap (mm) and whether the label was accepted.

    Raises
    ------
    ValueError
        For a start frame outside the video, detections that are not finite or lie outside the image, a
        ``beam_index`` of the wrong length or with indices outside the grid, or options out of range.
    """
    uv_list = _as_uv_list(detections)
    n_frames = len(uv_list)
    if not 0 <= int(start_frame) < n_frames:
        raise ValueError(f"start_frame must lie in [0, {n_frames}), got {start_frame!r}")
    start_frame = int(start_frame)
    width, height = rig.camera.image_size_px
    counts = np.array([len(uv) for uv in uv_list], dtype=np.intp)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    all_uv = np.concatenate(uv_list) if offsets[-1] else np.zeros((0, 2))
    all_frame = np.repeat(np.arange(n_frames), counts)
    _check_detections(all_uv, width, height)
    table = table if table is not None else RayTable(rig.camera)
    label = np.full(len(all_uv), -1, np.int64)
    state = _start_state(
        rig,
        uv_list[start_frame],
        start_frame,
        beam_index,
        max_step_px,
        block_frames,
        max_residual_px,
        max_gap_mm,
        fill_missing,
        table,
    )
    label[offsets[start_frame] + state.labelled] = state.labels0[state.labelled]

    def block_uv(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        return all_uv[offsets[a] : offsets[b]], all_frame[offsets[a] : offsets[b]]

    def store(a: int, b: int, uv: np.ndarray, frames: np.ndarray, beams: np.ndarray) -> None:
        label[offsets[a] : offsets[b]] = beams

    _propagate(state, rig, n_frames, start_frame, block_frames, block_uv, store, progress)
    return _assemble(rig, table, all_uv, all_frame, label, n_frames, start_frame, max_residual_px, max_gap_mm)


def track_labels_streamed(
    block_uv: Callable[[int, int], np.ndarray],
    n_frames: int,
    rig: Rig,
    *,
    start_frame: int,
    beam_index: np.ndarray,
    sink: Callable[[int, Tracks], None],
    max_step_px: float | None = None,
    block_frames: int = 32,
    max_residual_px: float = 2.0,
    max_gap_mm: float | None = None,
    fill_missing: bool = True,
    table: RayTable | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """:func:`track_labels` for a video of any length: detections are asked for one block at a time and
    the tracks of each block are handed to ``sink`` as soon as they are known (bounded memory).

    Parameters
    ----------
    block_uv : callable
        ``block_uv(a, b)`` → ``(uv, frame)``: the detections of frames ``a … b − 1`` as (M, 2) pixel
        positions in frame order, and the (M,) frame index of each (in ``[a, b)``).
    n_frames : int
        Frames of the video.
    rig : Rig
        Camera and LPU (grid X × Y).
    start_frame, beam_index
        The labelled frame and the flat beam index (M_start,) of each of its detections, as in
        :func:`track_labels`.
    sink : callable
        ``sink(a, tracks)``: :class:`Tracks` of frames ``a … a + tracks.n_frames − 1`` (their
        ``start_frame`` is the video's). Blocks come forward from the labelled frame to the end, then
        backward from it to the start, each frame exactly once.
    max_step_px, block_frames, max_residual_px, max_gap_mm, fill_missing, table, progress
        As in :func:`track_labels`.

    The tracks are identical to :func:`track_labels`' result, and so are the errors.
    """
    n_frames = int(n_frames)
    if not 0 <= int(start_frame) < n_frames:
        raise ValueError(f"start_frame must lie in [0, {n_frames}), got {start_frame!r}")
    start_frame = int(start_frame)
    width, height = rig.camera.image_size_px
    table = table if table is not None else RayTable(rig.camera)
    start_uv, _ = block_uv(start_frame, start_frame + 1)
    start_uv = np.asarray(start_uv, dtype=np.float64).reshape(-1, 2)
    _check_detections(start_uv, width, height)
    state = _start_state(
        rig,
        start_uv,
        start_frame,
        beam_index,
        max_step_px,
        block_frames,
        max_residual_px,
        max_gap_mm,
        fill_missing,
        table,
    )
    label0 = np.full(len(start_uv), -1, np.int64)
    label0[state.labelled] = state.labels0[state.labelled]
    sink(
        start_frame,
        _assemble(
            rig,
            table,
            start_uv,
            np.zeros(len(start_uv), np.intp),
            label0,
            1,
            start_frame,
            max_residual_px,
            max_gap_mm,
        ),
    )

    def checked_uv(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        uv, frames = block_uv(a, b)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        _check_detections(uv, width, height)
        return uv, np.asarray(frames, dtype=np.intp)

    def emit(a: int, b: int, uv: np.ndarray, frames: np.ndarray, beams: np.ndarray) -> None:
        sink(a, _assemble(rig, table, uv, frames - a, beams, b - a, start_frame, max_residual_px, max_gap_mm))

    _propagate(state, rig, n_frames, start_frame, block_frames, checked_uv, emit, progress)


def _check_detections(uv: np.ndarray, width: int, height: int) -> None:
    if len(uv) and not (
        np.isfinite(uv).all() and uv[:, 0].min() >= -1.0 and uv[:, 0].max() < width
        and uv[:, 1].min() >= -1.0 and uv[:, 1].max() < height
    ):
        raise ValueError(f"detections must be finite pixel positions inside the {width}x{height} image")


@dataclass
class _StartState:
    labels0: np.ndarray  # (M_start,) beam per detection of the start frame
    labelled: np.ndarray  # indices of the start frame's detections that keep their label
    ref: np.ndarray  # (N, 2) reference position per beam
    max_step_px: float


def _start_state(
    rig: Rig,
    start_uv: np.ndarray,
    start_frame: int,
    beam_index: np.ndarray,
    max_step_px: float | None,
    block_frames: int,
    max_residual_px: float,
    max_gap_mm: float | None,
    fill_missing: bool,
    table: RayTable,
) -> _StartState:
    """Validate the options and the labelled frame's labels; the reference positions tracking starts from."""
    nx, ny = rig.grid_shape
    n_beams = nx * ny
    labels0 = np.asarray(beam_index)
    if (
        labels0.ndim != 1
        or len(labels0) != len(start_uv)
        or (labels0.size and not np.issubdtype(labels0.dtype, np.integer))
    ):
        raise ValueError(
            f"beam_index must be a 1-D integer array with one entry per detection of frame {start_frame} "
            f"({len(start_uv)}), got shape {labels0.shape} dtype {labels0.dtype}"
        )
    if labels0.size and (labels0.max() >= n_beams or labels0.min() < -1):
        raise ValueError(
            f"beam_index must lie in [-1, {n_beams}) for a {nx}×{ny} grid, got "
            f"{labels0.min()}..{labels0.max()}"
        )
    if block_frames < 1:
        raise ValueError(f"block_frames must be at least 1, got {block_frames!r}")
    if not max_residual_px > 0 or (max_gap_mm is not None and not max_gap_mm > 0):
        raise ValueError(
            f"max_residual_px and max_gap_mm must be positive, got {max_residual_px!r}, {max_gap_mm!r}"
        )
    # reference positions from the labelled frame (first of duplicate labels wins)
    ref = np.full((n_beams, 2), np.nan)
    labelled = np.flatnonzero(labels0 >= 0)
    _, first = np.unique(labels0[labelled], return_index=True)
    labelled = labelled[first]
    ref[labels0[labelled]] = start_uv[labelled]
    if max_step_px is None:
        max_step_px = _default_step(ref)
    max_step_px = float(max_step_px)
    if not (math.isfinite(max_step_px) and max_step_px > 0):
        raise ValueError(f"max_step_px must be positive, got {max_step_px!r}")
    if fill_missing:
        predicted = _predict_missing(rig, ref, table)
        fill = np.all(np.isfinite(predicted), axis=1)
        ref[fill] = predicted[fill]
        logger.debug(
            "predicted %d beams unlabelled in frame %d from their neighbours", int(fill.sum()), start_frame
        )
    return _StartState(
        labels0=labels0.astype(np.int64, copy=False), labelled=labelled, ref=ref, max_step_px=max_step_px
    )


def _propagate(state: _StartState, rig: Rig, n_frames: int, start_frame: int, block_frames: int,
               block_uv: Callable[[int, int], tuple[np.ndarray, np.ndarray]],
               store: Callable[[int, int, np.ndarray, np.ndarray, np.ndarray], None],
               progress: Callable[[int, int], None] | None) -> None:
    """Label the blocks forward from the start frame, then backward; ``store(a, b, uv, frames, beams)`` gets
    each block's detections and their beams (−1 = none)."""
    nx, ny = rig.grid_shape
    n_beams = nx * ny
    width, height = rig.camera.image_size_px
    painter = _Painter(width, height, state.max_step_px, n_beams)
    blocks = [(a, min(a + block_frames, n_frames)) for a in range(start_frame + 1, n_frames, block_frames)]
    back = [(max(b - block_frames, 0), b) for b in range(start_frame, 0, -block_frames)]
    total = len(blocks) + len(back)
    done = 0
    for direction, spans in ((1, blocks), (-1, back)):
        reference = state.ref.copy()
        for a, b in spans:
            uv, frames = block_uv(a, b)
            beams_out = np.full(len(uv), -1, np.int64)
            if len(uv):
                beams = painter.lookup(reference, uv)
                hit = np.flatnonzero(beams >= 0)
                if hit.size:
                    hb = beams[hit]
                    du = uv[hit, 0] - reference[hb, 0]
                    dv = uv[hit, 1] - reference[hb, 1]
                    distance = du * du + dv * dv
                    # one detection per (frame, beam): the nearest to the reference
                    slot = (frames[hit] - a) * n_beams + hb
                    best = np.full((b - a) * n_beams, np.inf)
                    np.minimum.at(best, slot, distance)
                    keep = distance <= best[slot]
                    hit, hb = hit[keep], hb[keep]
                    beams_out[hit] = hb
                    # each beam's latest position in processing order becomes its reference
                    order = frames[hit] * direction
                    latest = np.full(n_beams, np.iinfo(np.int64).min)
                    np.maximum.at(latest, hb, order)
                    newest = order == latest[hb]
                    reference[hb[newest]] = uv[hit[newest]]
            store(a, b, uv, frames, beams_out)
            done += 1
            if progress is not None:
                progress(done, total)


def _default_step(ref: np.ndarray) -> float:
    points = ref[np.all(np.isfinite(ref), axis=1)]
    if len(points) < 2:
        raise ValueError(
            "max_step_px cannot be derived from fewer than two labelled dots; pass it explicitly"
        )
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(points).query(points, k=2)
    return 0.45 * float(np.median(distance[:, 1]))


class _Painter:
    """Nearest-reference label image: every pixel within ``radius`` of a reference gets the nearest beam."""

    def __init__(self, width: int, height: int, radius: float, n_beams: int) -> None:
        r = int(math.ceil(radius))
        du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
        d2 = du * du + dv * dv
        inside = d2 <= radius * radius
        self._pad = r + 1
        self._stride = width + 2 * self._pad
        self._offsets = (dv[inside] * self._stride + du[inside]).astype(np.intp)
        # key = squared distance (exact integers) above the beam index, so the minimum is the nearest beam
        self._shift = int(n_beams).bit_length() + 1
        self._dist_key = (d2[inside].astype(np.int64) << self._shift)
        self._mask = (1 << self._shift) - 1
        self._image = np.full((height + 2 * self._pad) * self._stride, _BIG_KEY, np.int64)
        self._width, self._height = width, height

    def lookup(self, reference: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Beam of each pixel position (M,), −1 where no reference is within the radius."""
        known = np.flatnonzero(np.isfinite(reference[:, 0]) & np.isfinite(reference[:, 1]))
        if known.size == 0 or len(uv) == 0:
            return np.full(len(uv), -1, np.int64)
        pad = self._pad
        ru = np.clip(np.rint(reference[known, 0]).astype(np.intp), 0, self._width - 1) + pad
        rv = np.clip(np.rint(reference[known, 1]).astype(np.intp), 0, self._height - 1) + pad
        where = (rv * self._stride + ru)[:, None] + self._offsets[None, :]
        keys = self._dist_key[None, :] | known[:, None].astype(np.int64)
        image = self._image
        np.minimum.at(image, where.ravel(), keys.ravel())
        with np.errstate(invalid="ignore"):
            qu = np.clip(np.rint(uv[:, 0]), -1, self._width).astype(np.intp) + pad
            qv = np.clip(np.rint(uv[:, 1]), -1, self._height).astype(np.intp) + pad
        found = image[qv * self._stride + qu]
        image[where.ravel()] = _BIG_KEY  # reset only what was painted
        return np.where(found == _BIG_KEY, -1, found & self._mask)


def _assemble(
    rig, table, all_uv, all_frame, label, n_frames, start_frame, max_residual_px, max_gap_mm, chunk_frames=32
) -> Tracks:
    """Scatter the labelled detections into (F, N) grids and triangulate them densely, a few frames at a
    time (small chunks stay in the CPU cache; beam constants broadcast over frames, no gathers)."""
    nx, ny = rig.grid_shape
    n_beams = nx * ny
    shape = (n_frames, n_beams)
    # unlabelled slots hold a harmless in-image pixel (0, 0) so the arithmetic meets no NaN (faster), and
    # are masked afterwards
    grid_u = np.zeros(shape)
    grid_v = np.zeros(shape)
    labelled = np.zeros(shape, bool)
    chosen = np.flatnonzero(label >= 0)
    slot = all_frame[chosen] * n_beams + label[chosen]
    grid_u.ravel()[slot] = all_uv[chosen, 0]
    grid_v.ravel()[slot] = all_uv[chosen, 1]
    labelled.ravel()[slot] = True
    xyz_out = np.empty(shape + (3,))
    residual_out = np.empty(shape)
    gap_out = np.empty(shape)
    valid = np.empty(shape, bool)
    beams = _BeamConstants(rig)
    for a in range(0, n_frames, chunk_frames):
        b = min(a + chunk_frames, n_frames)
        ok = beams.triangulate(
            table,
            grid_u[a:b],
            grid_v[a:b],
            xyz_out=xyz_out[a:b],
            gap_out=gap_out[a:b],
            residual_out=residual_out[a:b],
        )
        ok &= labelled[a:b]
        with np.errstate(invalid="ignore"):
            ok &= residual_out[a:b] <= max_residual_px
            if max_gap_mm is not None:
                ok &= gap_out[a:b] <= max_gap_mm
        valid[a:b] = ok
        # adding 0 keeps a value, adding NaN blanks it: cheaper than masked assignment
        blank_rejected = np.where(ok, 0.0, np.nan)
        blank_unlabelled = np.where(labelled[a:b], 0.0, np.nan)
        xyz_out[a:b] += blank_rejected[..., None]
        residual_out[a:b] += blank_unlabelled
        gap_out[a:b] += blank_unlabelled
        grid_u[a:b] += blank_rejected
        grid_v[a:b] += blank_rejected
    return Tracks(
        uv_px=np.stack([grid_u, grid_v], axis=-1).reshape(n_frames, nx, ny, 2),
        xyz_mm=xyz_out.reshape(n_frames, nx, ny, 3),
        valid=valid.reshape(n_frames, nx, ny),
        residual_px=residual_out.reshape(n_frames, nx, ny),
        gap_mm=gap_out.reshape(n_frames, nx, ny),
        start_frame=start_frame,
    )


class _BeamConstants:
    """Per-beam line constants as contiguous (N,) arrays, for dense (frames × beams) triangulation."""

    def __init__(self, rig: Rig) -> None:
        origins, directions = rig.beams()
        self.ox, self.oy, self.oz = (np.ascontiguousarray(origins[:, k]) for k in range(3))
        self.dx, self.dy, self.dz = (np.ascontiguousarray(directions[:, k]) for k in range(3))
        self.do = self.dx * self.ox + self.dy * self.oy + self.dz * self.oz

    def triangulate(
        self,
        table: RayTable,
        u: np.ndarray,
        v: np.ndarray,
        *,
        xyz_out: np.ndarray,
        gap_out: np.ndarray,
        residual_out: np.ndarray,
    ) -> np.ndarray:
        """Triangulate (..., N) pixel arrays against the N beams (same maths as :func:`triangulate_tracks`),
        writing ``xyz_out (..., N, 3)``, ``gap_out (..., N)`` and ``residual_out (..., N)``; returns
        ``in_front (..., N)``."""
        shape = u.shape
        x, y = table.normalized_xy(u.ravel(), v.ravel(), checked=False)
        x = x.reshape(shape)
        y = y.reshape(shape)
        ox, oy, oz, dx, dy, dz, do = self.ox, self.oy, self.oz, self.dx, self.dy, self.dz, self.do
        rr = x * x
        rr += y * y
        rr += 1.0
        rd = x * dx
        rd += y * dy
        rd += dz
        ro = x * ox
        ro += y * oy
        ro += oz
        with np.errstate(divide="ignore", invalid="ignore"):
            denominator = rr - rd * rd
            s = ro - rd * do
            s /= denominator
            t = rd * ro
            t -= rr * do
            t /= denominator
        px = np.multiply(t, dx, out=xyz_out[..., 0])
        px += ox
        py = np.multiply(t, dy, out=xyz_out[..., 1])
        py += oy
        pz = np.multiply(t, dz, out=xyz_out[..., 2])
        pz += oz
        gx = s * x
        gx -= px
        gx *= gx
        gy = s * y
        gy -= py
        gy *= gy
        gx += gy
        gz = s - pz
        gz *= gz
        gx += gz
        np.sqrt(gx, out=gap_out)
        pu, pv = table.project_xy(px, py, pz)
        pu -= u
        pu *= pu
        pv -= v
        pv *= pv
        pu += pv
        np.sqrt(pu, out=residual_out)
        with np.errstate(invalid="ignore"):
            return (s > 0) & (t > 0) & (pz > 0) & np.isfinite(residual_out)
