"""What of a fitted surface is measured: per vertex, the distance to the nearest triangulated dot and whether
the camera sees it.

- ``dot_distance_mm`` (F, V): distance (mm) from each vertex to the nearest of its fold's triangulated dots in
  that frame (the points the fit used: those on the fold's side of the midline). Within about one dot
  spacing the surface is measured by the laser grid; beyond, it is carried by the glottal contour, the
  visible outline, smoothness and the M5 shape.
- ``seen`` (F, V): the vertex faces the camera unoccluded by either fitted fold (depth test against a depth
  buffer of both meshes), projects into the image and, where the folds' visible outline is known, onto it.
  What is not seen (the inferior and lateral walls, the parts under the larynx wall) is the model's
  extrapolation, never evidence.

NaN / False where a fold is not fitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import minimum_filter
from scipy.spatial import cKDTree
from vocalgrid.toolkit.geometry import Camera

from .fitting import SIDES, SurfaceReconstruction

__all__ = [
    "StreamedConfidence",
    "VertexConfidence",
    "confidence_block",
    "dot_spacing_mm",
    "vertex_confidence",
]

#: Slack (mm) of the depth test: a vertex no deeper than the front surface plus this is seen.
_DEPTH_SLACK_MM = 0.2
#: The visible outline is grown by this many pixels before the test (its border is uncertain).
_OUTLINE_GROW_PX = 2


@dataclass(frozen=True, eq=False)
class VertexConfidence:
    """Per-vertex confidence of both folds (see the module docstring).

    Attributes
    ----------
    dot_distance_mm : dict of str to ndarray of shape (F, V)
    seen : dict of str to ndarray of bool, shape (F, V)
    dot_spacing_mm : float
        Median distance between neighbouring dots of the sequence (mm): the scale of ``dot_distance_mm``.
    """

    dot_distance_mm: dict[str, np.ndarray]
    seen: dict[str, np.ndarray]
    dot_spacing_mm: float

    def measured(self, name: str) -> np.ndarray:
        """(F, V) bool: seen and within one dot spacing of a dot."""
        with np.errstate(invalid="ignore"):
            return self.seen[name] & (self.dot_distance_mm[name] <= self.dot_spacing_mm)


def dot_spacing_mm(points: np.ndarray) -> float:
    """Median distance (mm) between neighbouring dots of ``points`` (F, N, 3), over five frames spread over
    them.

    Parameters
    ----------
    points : ndarray of shape (F, N, 3)
        Triangulated dots per frame (mm, any frame; NaN rows are missing dots).

    Returns
    -------
    float
        The median over the sampled frames of each frame's median nearest-neighbour distance (mm); NaN when
        no sampled frame has two finite dots.
    """
    spacings = []
    for f in np.linspace(0, len(points) - 1, min(5, len(points))).astype(int):
        finite = points[f][np.all(np.isfinite(points[f]), axis=1)]
        if len(finite) >= 2:
            distance, _ = cKDTree(finite).query(finite, k=2)
            spacings.append(np.median(distance[:, 1]))
    return float(np.median(spacings)) if spacings else float("nan")


def vertex_confidence(
    reconstruction: SurfaceReconstruction,
    points_xyz_mm: np.ndarray,
    camera: Camera,
    *,
    fold_mask: np.ndarray | None = None,
    chunk_frames: int = 64,
) -> VertexConfidence:
    """Distance to the nearest dot and camera visibility of every vertex of both fitted folds.

    Parameters
    ----------
    reconstruction : SurfaceReconstruction
        The fitted folds of F frames (:func:`~vocalgrid.toolkit.reconstruction.fit_sequence`).
    points_xyz_mm : ndarray of shape (F, N, 3)
        The triangulated dots that were fitted, camera frame (mm; NaN = none). Each fold's distances use the
        dots on its side of the glottal midline (by the sign of ``x`` in the vocal-fold frame).
    camera : Camera
        The camera that took the frames (projection and image size for the visibility test).
    fold_mask : ndarray of bool, shape (F, H, W), optional
        The folds' visible region (:func:`.outline.fold_regions`); a frame that is all False does not
        restrict. Any array-like that slices will do.
    chunk_frames : int
        Vertices evaluated this many frames at a time (:func:`confidence_block`).

    Returns
    -------
    VertexConfidence
        Per fold (``"left"``, ``"right"``): ``dot_distance_mm`` (F, V) float32 (mm; NaN where the fold is not
        fitted or has no dots in the frame) and ``seen`` (F, V) bool, with the sequence's dot spacing (mm).

    Raises
    ------
    ValueError
        When ``points_xyz_mm`` does not hold one (N, 3) block per frame of ``reconstruction``.
    """
    points = np.asarray(points_xyz_mm, dtype=float)
    n_frames = reconstruction.n_frames
    if points.shape[0] != n_frames or points.shape[-1] != 3:
        raise ValueError(f"points_xyz_mm must have shape ({n_frames}, N, 3), got {points.shape}")
    points = points.reshape(n_frames, -1, 3)
    n_vertices = {
        name: reconstruction.folds[name].model.eval_u * reconstruction.folds[name].model.eval_v
        for name in SIDES
    }
    distance = {name: np.full((n_frames, n_vertices[name]), np.nan, np.float32) for name in SIDES}
    seen = {name: np.zeros((n_frames, n_vertices[name]), bool) for name in SIDES}
    for a in range(0, n_frames, chunk_frames):
        b = min(a + chunk_frames, n_frames)
        part = confidence_block(
            reconstruction, points[a:b], camera, a, None if fold_mask is None else fold_mask[a:b]
        )
        for name in SIDES:
            distance[name][a:b] = part[1][name]
            seen[name][a:b] = part[2][name]
    return VertexConfidence(dot_distance_mm=distance, seen=seen, dot_spacing_mm=dot_spacing_mm(points))


def confidence_block(
    reconstruction: SurfaceReconstruction,
    points_xyz_mm: np.ndarray,
    camera: Camera,
    start: int,
    fold_mask: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """:func:`vertex_confidence` of the frames ``start … start + n − 1`` with their dots ``(n, N, 3)`` and
    fold masks ``(n, H, W)``: ``(vertices_mm, dot_distance_mm, seen)`` per fold, (n, V, 3), (n, V), (n, V).

    Parameters
    ----------
    reconstruction : SurfaceReconstruction
        The fitted folds of the whole sequence.
    points_xyz_mm : ndarray of shape (n, N, 3)
        The fitted dots of frames ``start … start + n − 1``, camera frame (mm; NaN = none).
    camera : Camera
        The camera that took the frames.
    start : int
        Index (in ``reconstruction``) of the block's first frame.
    fold_mask : ndarray of bool, shape (n, H, W), optional
        The folds' visible region in these frames (grown by 2 px before the test); an all-False frame does
        not restrict.

    Returns
    -------
    vertices_mm : dict of str to ndarray of shape (n, V, 3)
        Per fold, the mesh vertices (camera frame, mm; NaN where not fitted).
    dot_distance_mm : dict of str to float32 ndarray of shape (n, V)
        Distance to the nearest dot of the fold's side (mm; NaN where not fitted or without such dots).
    seen : dict of str to bool ndarray of shape (n, V)
        Whether the vertex faces the camera unoccluded, in the image and in the grown fold mask.
    """
    points = np.asarray(points_xyz_mm, dtype=float)
    n = points.shape[0]
    points = points.reshape(n, -1, 3)
    stop = start + n
    frames = reconstruction.frames.part(start, stop)
    safe_R = np.where(frames.valid[:, None, None], frames.R_cam_from_vf, np.eye(3))
    safe_origin = np.where(frames.valid[:, None], frames.origin_mm, 0.0)
    points_vf = np.einsum("fji,fnj->fni", safe_R, points - safe_origin[:, None, :])
    lateral = points_vf[..., 0]
    vertices = {name: reconstruction.vertices_mm(name, start, stop) for name in SIDES}
    faces = {name: reconstruction.folds[name].model.faces for name in SIDES}
    distance = {name: np.full(vertices[name].shape[:2], np.nan, np.float32) for name in SIDES}
    seen = {name: np.zeros(vertices[name].shape[:2], bool) for name in SIDES}
    height, width = camera.image_shape
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * _OUTLINE_GROW_PX + 1,) * 2)
    for f in range(n):
        fitted = [name for name in SIDES if reconstruction.folds[name].fitted[start + f]]
        if not fitted:
            continue
        finite = np.all(np.isfinite(points[f]), axis=1)
        for name in fitted:
            mine = points[f][finite & (SIDES[name] * lateral[f] > 0)]
            if len(mine):
                distance[name][f], _ = cKDTree(mine).query(vertices[name][f])
        # Depth buffer of both fitted folds: vertices and triangle centres splatted, then a 3 × 3 minimum.
        samples = np.concatenate(
            [np.concatenate([vertices[n][f], vertices[n][f][faces[n]].mean(axis=1)]) for n in fitted]
        )
        uv = camera.project(samples)
        col, row = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        inside = (
            np.isfinite(col)
            & np.isfinite(row)
            & (col >= 0)
            & (col < width)
            & (row >= 0)
            & (row < height)
            & (samples[:, 2] > 0)
        )
        buffer = np.full((height, width), np.inf)
        np.minimum.at(buffer, (row[inside].astype(int), col[inside].astype(int)), samples[inside, 2])
        buffer = minimum_filter(buffer, size=3)
        region = None
        if fold_mask is not None and fold_mask[f].any():
            region = cv2.dilate(fold_mask[f].astype(np.uint8), grow).astype(bool)
        for name in fitted:
            v = vertices[name][f]
            count = len(v)
            vc, vr, vin = col[:count], row[:count], inside[:count]
            skip = count + len(faces[name])  # this fold's vertices and triangle centres
            col, row, inside = col[skip:], row[skip:], inside[skip:]
            ok = vin.copy()
            r, c = vr[vin].astype(int), vc[vin].astype(int)
            test = v[vin, 2] <= buffer[r, c] + _DEPTH_SLACK_MM
            if region is not None:
                test &= region[r, c]
            ok[vin] = test
            seen[name][f] = ok
    return vertices, distance, seen


class _FrameView:
    """``view[f]`` → one frame's (V,) values of one fold, computed on demand."""

    def __init__(self, get, name: str) -> None:
        self._get, self._name = get, name

    def __getitem__(self, f: int) -> np.ndarray:
        return self._get(int(f))[self._name]


class StreamedConfidence:
    """:class:`VertexConfidence` computed a block of frames at a time instead of kept for every frame.

    :meth:`block` gives ``(dot_distance_mm, seen)`` per fold for frames ``a … b − 1`` (what a chunk-wise
    writer needs); ``seen[name][f]``, ``dot_distance_mm[name][f]`` and ``measured(name)[f]`` work frame by
    frame (the last frame is cached), as the renders use them."""

    def __init__(
        self,
        reconstruction: SurfaceReconstruction,
        points_xyz_mm: np.ndarray,
        camera: Camera,
        *,
        fold_mask=None,
    ) -> None:
        self._rec = reconstruction
        self._points = np.asarray(points_xyz_mm).reshape(reconstruction.n_frames, -1, 3)
        self._camera = camera
        self._mask = fold_mask
        self.dot_spacing_mm = dot_spacing_mm(self._points)
        self._cached: tuple[int, dict, dict] | None = None
        self.seen = {name: _FrameView(lambda f: self._frame(f)[1], name) for name in SIDES}
        self.dot_distance_mm = {name: _FrameView(lambda f: self._frame(f)[0], name) for name in SIDES}

    def block(self, a: int, b: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        _, distance, seen = confidence_block(
            self._rec, self._points[a:b], self._camera, a, None if self._mask is None else self._mask[a:b]
        )
        return distance, seen

    def _frame(self, f: int) -> tuple[dict, dict]:
        if self._cached is None or self._cached[0] != f:
            distance, seen = self.block(f, f + 1)
            self._cached = (f, {n: d[0] for n, d in distance.items()}, {n: v[0] for n, v in seen.items()})
        return self._cached[1], self._cached[2]

    def measured(self, name: str) -> _FrameView:
        def get(f: int) -> dict[str, np.ndarray]:
            distance, seen = self._frame(f)
            with np.errstate(invalid="ignore"):
                return {name: seen[name] & (distance[name] <= self.dot_spacing_mm)}

        return _FrameView(get, name)
