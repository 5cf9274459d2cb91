"""The vocal-fold frame of every video frame: glottal plane from the 3-D points, midline from the glottis.

Vocal-fold frame (per video frame ``f``; mm, right-handed): ``z`` is the normal of the glottal plane,
pointing towards the camera (superior); ``y`` is the glottal midline projected onto the plane, pointing
from the midline's first end point to its second (with :func:`midlines_from_masks` that is from the image top
to the image bottom: posterior in the usual laryngoscopic view); ``x = y × z``. The origin lies on the
midline, on the plane, level with the points' centroid along the midline. ``xyz_cam = R_cam_from_vf ·
xyz_vf + origin_mm``.

The plane and the midline of a single frame move with the vibration (the points rise and fall, the
glottis opens and closes), so the frame is averaged over a centred window of ``window_frames`` frames
(by default 10 ms): it follows the endoscope's drift and shake, not the vibration, and displacements
measured in it are relative to the glottal plane. A frame whose window holds no points or no midline is
not valid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d
from vocalgrid.toolkit.geometry import Camera

from ..segmentation import glottal_midline

__all__ = ["FoldFrames", "align_sequence", "midlines_from_masks"]

#: Fraction of points kept (closest to the plane) in the second, trimmed plane fit.
_PLANE_TRIM_FRACTION = 0.8


@dataclass(frozen=True, eq=False)
class FoldFrames:
    """Per-frame vocal-fold frames (see the module docstring).

    Attributes
    ----------
    R_cam_from_vf : ndarray of shape (F, 3, 3)
        Columns: the frame's x, y, z axes in camera coordinates.
    origin_mm : ndarray of shape (F, 3)
        The frame's origin, camera frame (mm).
    valid : ndarray of bool, shape (F,)
        Whether a frame could be estimated (NaN axes and origin where not).
    """

    R_cam_from_vf: np.ndarray
    origin_mm: np.ndarray
    valid: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.valid)

    def part(self, start: int, stop: int) -> FoldFrames:
        """The frames ``start … stop − 1``."""
        return FoldFrames(self.R_cam_from_vf[start:stop], self.origin_mm[start:stop], self.valid[start:stop])

    def to_vf(self, xyz_cam_mm: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(F, N, 3)`` → vocal-fold frame ``(F, N, 3)`` (mm)."""
        return np.einsum(
            "fji,fnj->fni", self.R_cam_from_vf, np.asarray(xyz_cam_mm) - self.origin_mm[:, None, :]
        )

    def to_cam(self, xyz_vf_mm: np.ndarray) -> np.ndarray:
        """Vocal-fold-frame points ``(F, ..., 3)`` → camera frame, same shape (mm)."""
        xyz = np.asarray(xyz_vf_mm)
        shape = xyz.shape
        flat = xyz.reshape(shape[0], -1, 3)
        out = np.einsum("fij,fnj->fni", self.R_cam_from_vf, flat) + self.origin_mm[:, None, :]
        return out.reshape(shape)


def midlines_from_masks(masks: np.ndarray, *, min_pixels: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """The glottal midline (:func:`vocalgrid.toolkit.segmentation.glottal_midline`) of every frame of
    ``masks`` ``(F, H, W)``, and each frame's glottis pixel count (a confidence weight): ``(F, 2, 2)`` and
    ``(F,)``. Frames with fewer than ``min_pixels`` glottis pixels have no midline (NaN).

    Parameters
    ----------
    masks : (F, H, W) bool array
        Glottis mask of each frame.
    min_pixels : int
        Fewest glottis pixels a frame needs for a midline.

    Returns
    -------
    midline_uv_px : (F, 2, 2) float array
        Per frame ``[[u_top, v_top], [u_bottom, v_bottom]]`` (px, image coordinates; the top end has the
        smaller row), NaN without a midline: the ``midline_uv_px`` of :func:`align_sequence`.
    weight : (F,) float array
        Glottis pixels per frame (its ``midline_weight``).

    Raises
    ------
    ValueError
        When ``masks`` is not 3-D.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3:
        raise ValueError(f"masks must be an (F, H, W) array, got shape {masks.shape}")
    midlines = np.array([glottal_midline(m, min_pixels=min_pixels) for m in masks]).reshape(-1, 2, 2)
    return midlines, masks.sum(axis=(1, 2)).astype(float)


def _plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Trimmed least-squares plane (centroid, unit normal towards the camera) of finite points (N, 3)."""
    if len(points) < 3:
        return None
    centroid = points.mean(axis=0)
    normal = np.linalg.svd(points - centroid, full_matrices=False)[2][-1]
    keep = max(3, int(round(_PLANE_TRIM_FRACTION * len(points))))
    if keep < len(points):
        distance = np.abs((points - centroid) @ normal)
        inliers = points[np.argsort(distance)[:keep]]
        centroid = inliers.mean(axis=0)
        normal = np.linalg.svd(inliers - centroid, full_matrices=False)[2][-1]
    if normal @ centroid > 0:  # point towards the camera at the origin
        normal = -normal
    return centroid, normal


def _windowed_mean(values: np.ndarray, weights: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred weighted box average over axis 0; returns the mean (NaN where no weight) and the weight sum."""
    values = np.where(weights[:, None] > 0, values, 0.0)
    total = uniform_filter1d(weights, window, mode="constant") * window
    summed = uniform_filter1d(values * weights[:, None], window, axis=0, mode="constant") * window
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = summed / total[:, None]
    mean[total <= 1e-12] = np.nan
    return mean, total


def align_sequence(
    points_xyz_mm: np.ndarray,
    midline_uv_px: np.ndarray,
    camera: Camera,
    *,
    window_frames: int = 41,
    midline_weight: np.ndarray | None = None,
) -> FoldFrames:
    """Estimate the vocal-fold frame of every frame.

    Parameters
    ----------
    points_xyz_mm : ndarray of shape (F, N, 3)
        Triangulated points of each frame, camera frame (mm); NaN rows are missing points.
    midline_uv_px : ndarray of shape (F, 2, 2)
        Glottal midline end points ``(u, v)`` per frame (px, distorted image); NaN where unknown (a closed
        glottis). The direction from the first to the second end point defines ``+y``.
    camera : Camera
        The camera that took the frames (to back-project the midline onto the plane).
    window_frames : int
        Length of the centred averaging window (frames, ≥ 1).
    midline_weight : ndarray of shape (F,), optional
        Confidence of each frame's midline (e.g. the glottis pixel count); default 1 where finite.

    Returns
    -------
    FoldFrames
    """
    points = np.asarray(points_xyz_mm, dtype=float)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points_xyz_mm must have shape (F, N, 3), got {points.shape}")
    n_frames = points.shape[0]
    midline = np.asarray(midline_uv_px, dtype=float)
    if midline.shape != (n_frames, 2, 2):
        raise ValueError(f"midline_uv_px must have shape ({n_frames}, 2, 2), got {midline.shape}")
    if not isinstance(window_frames, (int, np.integer)) or window_frames < 1:
        raise ValueError(f"window_frames must be an integer ≥ 1, got {window_frames!r}")
    weight_m = np.ones(n_frames) if midline_weight is None else np.asarray(midline_weight, dtype=float).copy()
    if weight_m.shape != (n_frames,):
        raise ValueError(f"midline_weight must have shape ({n_frames},), got {weight_m.shape}")

    centroids = np.full((n_frames, 3), np.nan)
    normals = np.full((n_frames, 3), np.nan)
    for f in range(n_frames):
        finite = points[f][np.all(np.isfinite(points[f]), axis=1)]
        plane = _plane(finite)
        if plane is not None:
            centroids[f], normals[f] = plane
    has_plane = np.all(np.isfinite(normals), axis=1)
    plane_weight = has_plane.astype(float)
    normal_mean, plane_total = _windowed_mean(normals, plane_weight, window_frames)
    centroid_mean, _ = _windowed_mean(centroids, plane_weight, window_frames)
    normal_mean /= np.linalg.norm(normal_mean, axis=1, keepdims=True)

    # Midline end points back-projected onto the (smoothed) plane of their frame.
    direction = np.full((n_frames, 3), np.nan)
    anchor = np.full((n_frames, 3), np.nan)
    usable = np.all(np.isfinite(midline.reshape(n_frames, 4)), axis=1) & np.all(
        np.isfinite(normal_mean), axis=1
    )
    usable &= np.isfinite(weight_m) & (weight_m > 0)
    if np.any(usable):
        idx = np.flatnonzero(usable)
        rays = camera.unproject(midline[idx].reshape(-1, 2)).reshape(-1, 2, 3)
        n = normal_mean[idx]
        c = centroid_mean[idx]
        scale = np.einsum("fk,fk->f", c, n)[:, None] / np.einsum("fek,fk->fe", rays, n)
        ends = rays * scale[..., None]
        ok = np.all(np.isfinite(ends.reshape(len(idx), -1)), axis=1) & np.all(scale > 0, axis=1)
        d = ends[:, 1] - ends[:, 0]
        d -= np.einsum("fk,fk->f", d, n)[:, None] * n
        length = np.linalg.norm(d, axis=1)
        ok &= length > 1e-9
        direction[idx[ok]] = d[ok] / length[ok, None]
        anchor[idx[ok]] = 0.5 * (ends[ok, 0] + ends[ok, 1])
        usable[idx[~ok]] = False
    weight_m = np.where(usable, weight_m, 0.0)
    direction_mean, midline_total = _windowed_mean(direction, weight_m, window_frames)
    anchor_mean, _ = _windowed_mean(anchor, weight_m, window_frames)

    valid = (plane_total > 0) & (midline_total > 0)
    z = normal_mean
    y = direction_mean - np.einsum("fk,fk->f", direction_mean, z)[:, None] * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=-1)
    # Origin: on the midline (through the anchor, along y), on the plane, level with the centroid along y.
    anchor_on_plane = anchor_mean - np.einsum("fk,fk->f", anchor_mean - centroid_mean, z)[:, None] * z
    along = np.einsum("fk,fk->f", centroid_mean - anchor_on_plane, y)
    origin = anchor_on_plane + along[:, None] * y
    valid &= np.all(np.isfinite(R.reshape(n_frames, -1)), axis=1) & np.all(np.isfinite(origin), axis=1)
    R[~valid] = np.nan
    origin[~valid] = np.nan
    return FoldFrames(R_cam_from_vf=R, origin_mm=origin, valid=valid)
