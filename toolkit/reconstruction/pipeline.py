"""Labelled dots of a video → triangulated points → BM5 surfaces of both folds → measurements, in one call.

This is the array-level chain behind ``vocalgrid reconstruct`` and ``vocalgrid.reconstruct``: no files.
"""

from __future__ import annotations

import ctypes
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from vocalgrid.toolkit.geometry import Rig

import zlib

from .confidence import VertexConfidence, vertex_confidence
from .fitting import DEFAULT_CHUNK_FRAMES, SIDES, FitOptions, SurfaceReconstruction, fit_sequence
from .measurements import Measurements, PointsOfInterest, default_points_of_interest, measure_blocks
from .outline import fold_regions

__all__ = [
    "PackedMasks",
    "Reconstruction",
    "reconstruct_labels",
    "release_freed_memory",
    "triangulate_labels",
]

#: Frames per block of the vertex measurements (their section masks are frames × sections × vertices: ~17 MB
#: a frame with the glottal area's 48 sections; the results do not depend on it, the speed hardly).
_MEASURE_CHUNK_FRAMES = 8


class PackedMasks:
    """Boolean masks ``(F, H, W)`` kept bit-packed and zlib-compressed per frame (a fold region is a few
    blobs: a few hundred bytes a frame), read back like an array: ``len``, ``shape``, ``m[f]``, ``m[a:b]``,
    ``np.asarray(m)``."""

    dtype = np.dtype(bool)
    ndim = 3

    def __init__(self, n_frames: int, height: int, width: int) -> None:
        self.shape = (int(n_frames), int(height), int(width))
        self._empty = zlib.compress(np.packbits(np.zeros(height * width, bool)).tobytes())
        self._frames = [self._empty] * int(n_frames)

    def __len__(self) -> int:
        return self.shape[0]

    def put(self, start: int, masks: np.ndarray) -> None:
        for k, mask in enumerate(np.asarray(masks, dtype=bool)):
            self._frames[start + k] = zlib.compress(np.packbits(mask.ravel()).tobytes(), 1)

    def _one(self, f: int) -> np.ndarray:
        height, width = self.shape[1:]
        bits = np.frombuffer(zlib.decompress(self._frames[f]), np.uint8)
        return np.unpackbits(bits, count=height * width).astype(bool).reshape(height, width)

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            return self._one(int(index) % self.shape[0])
        if isinstance(index, slice):
            picks = range(*index.indices(self.shape[0]))
            return (
                np.stack([self._one(f) for f in picks])
                if len(picks)
                else np.zeros((0,) + self.shape[1:], bool)
            )
        raise TypeError(f"PackedMasks takes a frame or a slice, got {index!r}")

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        whole = self[:]
        return whole if dtype is None else whole.astype(dtype)


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim`` (None elsewhere)."""
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> None:
    """Hand the memory that earlier steps freed back to the system (glibc's ``malloc_trim``; a no-op
    elsewhere).

    glibc keeps freed heap memory for reuse by the thread that freed it, notably in the arenas of the fit's
    (and the labeller's) worker threads, which the next steps on the main thread do not reuse: without this a
    long run's resident memory stays at each step's high-water mark and the next step's allocations come on
    top. Costs milliseconds; called between the stages of :func:`reconstruct_labels` and of the workflow."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def triangulate_labels(rig: Rig, beam_uv_px: np.ndarray, *, max_gap_mm: float | None = None) -> np.ndarray:
    """Triangulate labelled dots ``(F, X, Y, 2)`` (NaN = none) into ``(F, X, Y, 3)`` camera-frame points (mm).

    Invalid triangulations (behind the camera or LPU, or beyond ``max_gap_mm``) are NaN.

    Parameters
    ----------
    rig : Rig
        Camera and LPU of the labels, with an ``(X, Y)`` grid.
    beam_uv_px : (F, X, Y, 2) float array
        Each beam's dot per frame (px, distorted image coordinates); NaN where the beam has no dot. Beam
        ``(x, y)`` is the rig's flat beam ``x·Y + y``.
    max_gap_mm : float, optional
        Largest distance (mm) between the camera ray and the beam line for a valid point; no limit by default.

    Returns
    -------
    (F, X, Y, 3) float array
        The point on each beam line closest to its dot's camera ray (camera frame, mm); NaN where there is no
        dot or the triangulation is invalid.
    """
    uv = np.asarray(beam_uv_px, dtype=float)
    n_frames = uv.shape[0]
    flat = uv.reshape(n_frames, -1, 2)
    out = np.full(flat.shape[:2] + (3,), np.nan)
    ok = np.all(np.isfinite(flat), axis=-1)
    frame, beam = np.nonzero(ok)
    if len(frame):
        tri = rig.triangulate(flat[frame, beam], beam, max_gap_mm=max_gap_mm)
        out[frame, beam] = np.where(tri.valid[:, None], tri.xyz_mm, np.nan)
    return out.reshape(uv.shape[:3] + (3,))


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Both folds' surfaces over a video with their measurements.

    Attributes
    ----------
    surfaces : SurfaceReconstruction
        The BM5 fits of every frame (``surfaces.fitted`` marks the frames with both folds fitted).
    measurements : Measurements
        Displacements, amplitudes, phases, velocities and glottal area at the points of interest.
    points_of_interest : PointsOfInterest
        Where the measurements are taken (25 / 50 / 75 % of the A–P range).
    beam_xyz_mm : (F, X, Y, 3) float array
        The triangulated dots that were fitted (NaN = none).
    fit_seconds : float
        Wall-clock time of the surface fit.
    confidence : VertexConfidence or None
        Per vertex: distance to the nearest dot, seen by the camera.
    fold_mask : PackedMasks or None
        The folds' visible region found in the video, (F, H, W) bool array-like (None without frames).
    """

    surfaces: SurfaceReconstruction
    measurements: Measurements
    points_of_interest: PointsOfInterest
    beam_xyz_mm: np.ndarray
    fit_seconds: float
    confidence: VertexConfidence | None = None
    fold_mask: PackedMasks | None = None


def reconstruct_labels(
    beam_uv_px: np.ndarray,
    rig: Rig,
    *,
    fps: float,
    midline_uv_px: np.ndarray | None = None,
    glottis_mask: np.ndarray | None = None,
    frames: np.ndarray | None = None,
    options: FitOptions | None = None,
    progress: Callable[[str, float], None] | None = None,
    chunk_frames: int | None = DEFAULT_CHUNK_FRAMES,
    with_confidence: bool = True,
) -> Reconstruction:
    """Fit both folds to the labelled dots of a video and measure them.

    Parameters
    ----------
    beam_uv_px : (F, X, Y, 2) float array
        Each beam's dot per frame in distorted pixels; NaN where the beam has no dot. May be a lazy
        array-like with ``shape`` that slices (an HDF5 dataset): it is then read a block at a time and never
        held whole (only the triangulated points are).
    rig : Rig
        Camera and LPU the labels belong to.
    fps : float
        Frame rate (Hz).
    midline_uv_px : (F, 2, 2) float array, optional
        Glottal midline end points per frame (px), e.g. ``GlottisSegmentation.midline_px``.
    glottis_mask : (F, H, W) bool array, optional
        Glottis masks (used for the midline when ``midline_uv_px`` is not given, and for the edge constraint).
    frames : (F, H, W) or (F, H, W, 3) array, optional
        The video: the folds' visible outline (:func:`.outline.fold_regions`) sizes the surfaces so that
        they cover all of each fold the camera sees.
    options : FitOptions, optional
        Options of the surface fit (:func:`~vocalgrid.toolkit.reconstruction.fit_sequence`); default
        ``FitOptions()``.
    progress : callable, optional
        ``progress(stage, fraction)`` of the fit.
    chunk_frames : int or None
        Work on this many frames at a time (triangulation, fold outline, the fit with its halo of neighbours,
        measurements): memory is bounded by the block plus the compact per-frame state (dots, control nets),
        with the same results as all frames at once (None) to rounding. ``glottis_mask`` and ``frames`` may
        be lazy array-likes that slice (an HDF5 dataset, :class:`vocalgrid.datasets.video.FrameSource`).
    with_confidence : bool
        Compute the per-vertex confidence of every frame (F × V per fold, the one output as large as the
        meshes); False leaves it to the caller (:func:`.confidence.confidence_block`, a block at a time).

    Returns
    -------
    Reconstruction
        The BM5 surfaces of both folds per frame, their measurements at the default points of interest (25 /
        50 / 75 % of the A–P range), the triangulated dots ``beam_xyz_mm`` (F, X, Y, 3) (camera frame, mm),
        the fit's wall-clock time (s), the per-vertex confidence (None without ``with_confidence``) and the
        fold mask found in ``frames`` (None without frames).

    Raises
    ------
    ValueError
        When ``beam_uv_px`` is not (F, X, Y, 2) for the rig's grid, or ``frames`` has another number of
        frames; the fit's own input checks (:func:`~vocalgrid.toolkit.reconstruction.fit_sequence`) apply too.
    """
    lazy = (
        hasattr(beam_uv_px, "shape")
        and hasattr(beam_uv_px, "__getitem__")
        and not isinstance(beam_uv_px, np.ndarray)
    )
    uv = beam_uv_px if lazy else np.asarray(beam_uv_px, dtype=float)
    shape = tuple(int(n) for n in uv.shape)
    if len(shape) != 4 or shape[1:3] != rig.grid_shape or shape[-1] != 2:
        raise ValueError(
            f"beam_uv_px must have shape (F, {rig.grid_shape[0]}, {rig.grid_shape[1]}, 2) for this rig, got "
            f"{shape}"
        )
    n_frames = shape[0]
    chunk = max(1, int(chunk_frames or n_frames or 1))

    def uv_of(a: int, b: int) -> np.ndarray:
        return np.asarray(uv[a:b], dtype=float)

    xyz = np.full(shape[:3] + (3,), np.nan)
    for a in range(0, n_frames, chunk):
        xyz[a : a + chunk] = triangulate_labels(rig, uv_of(a, a + chunk))
    fold_mask = None
    if frames is not None:
        if len(frames) != n_frames:
            raise ValueError(f"frames has {len(frames)} frames, beam_uv_px {n_frames}")
        height, width = rig.camera.image_shape
        first = np.asarray(frames[0:1]) if n_frames else None
        if first is not None and first.shape[1:3] != (height, width):
            height, width = first.shape[1:3]
        fold_mask = PackedMasks(n_frames, height, width)
        for a in range(0, n_frames, chunk):
            b = min(a + chunk, n_frames)
            seen_uv = np.where(np.all(np.isfinite(xyz[a:b]), axis=-1)[..., None], uv_of(a, b), np.nan)
            fold_mask.put(a, fold_regions(np.asarray(frames[a:b]), seen_uv.reshape(b - a, -1, 2)))
    release_freed_memory()  # the video and mask blocks read for the outline
    start = time.perf_counter()
    surfaces = fit_sequence(
        xyz.reshape(n_frames, -1, 3),
        rig.camera,
        fps=fps,
        midline_uv_px=midline_uv_px,
        glottis_mask=glottis_mask,
        fold_mask=fold_mask,
        options=options or FitOptions(),
        progress=progress,
        chunk_frames=chunk,
    )
    fit_seconds = time.perf_counter() - start
    release_freed_memory()  # the fit's blocks, freed in its worker threads' arenas
    poi = default_points_of_interest(surfaces)
    measurements = measure_blocks(
        lambda a, b: {n: surfaces.vertices_vf_mm(n, a, b) for n in SIDES},
        n_frames,
        poi,
        fps,
        chunk_frames=min(chunk, _MEASURE_CHUNK_FRAMES),
    )
    confidence = (
        vertex_confidence(surfaces, xyz.reshape(n_frames, -1, 3), rig.camera, fold_mask=fold_mask)
        if with_confidence
        else None
    )
    return Reconstruction(surfaces, measurements, poi, xyz, fit_seconds, confidence, fold_mask)
