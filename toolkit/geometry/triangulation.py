"""Triangulation of (pixel, beam) pairs: the closest point between a camera ray and a beam line.

Vectorised over many pairs; nothing is silently dropped — every pair gets a result and a ``valid`` flag.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .camera import Camera

__all__ = ["Triangulation", "triangulate", "closest_points_between_lines"]

#: Lines closer to parallel than this (1 − (r·d)²) are reported invalid.
_PARALLEL_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate`, one entry per (pixel, beam) pair.

    Attributes
    ----------
    xyz_mm : (M, 3) float array
        Triangulated points, camera frame, mm (NaN where the lines are parallel or inputs are NaN).
    gap_mm : (M,) float array
        Shortest distance between the camera ray and the beam line (mm).
    residual_px : (M,) float array
        Reprojection error ``‖project(xyz_mm) − uv_px‖`` (px).
    valid : (M,) bool array
        Finite, in front of the camera and of the LPU, and within the optional gap / residual limits.
    """

    xyz_mm: np.ndarray
    gap_mm: np.ndarray
    residual_px: np.ndarray
    valid: np.ndarray


def closest_points_between_lines(
    origin_a: np.ndarray, direction_a: np.ndarray, origin_b: np.ndarray, direction_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parameters ``(s_a, s_b)`` and points of closest approach of two families of infinite lines.

    Parameters
    ----------
    origin_a, direction_a, origin_b, direction_b : (M, 3) float arrays
        Lines ``origin + s·direction``; directions must be unit vectors.

    Returns
    -------
    s_a, s_b : (M,) float arrays
        Line parameters (mm along each unit direction); NaN for parallel lines.
    point_a, point_b : (M, 3) float arrays
        The closest points on each line.
    """
    w = origin_a - origin_b
    b = np.einsum("ij,ij->i", direction_a, direction_b)
    d = np.einsum("ij,ij->i", direction_a, w)
    e = np.einsum("ij,ij->i", direction_b, w)
    denominator = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        denominator = np.where(denominator > _PARALLEL_TOLERANCE, denominator, np.nan)
        s_a = (b * e - d) / denominator
        s_b = (e - b * d) / denominator
    point_a = origin_a + s_a[:, None] * direction_a
    point_b = origin_b + s_b[:, None] * direction_b
    return s_a, s_b, point_a, point_b


def triangulate(
    camera: Camera,
    uv_px: np.ndarray,
    beam_origins_mm: np.ndarray,
    beam_directions: np.ndarray,
    *,
    point: Literal["beam", "midpoint"] = "beam",
    max_gap_mm: float | None = None,
    max_residual_px: float | None = None,
) -> Triangulation:
    """Triangulate laser dots seen at ``uv_px`` that were made by the given beams.

    Parameters
    ----------
    camera : Camera
        The calibrated camera (its distortion is inverted exactly).
    uv_px : (M, 2) float array
        Distorted pixel positions of the dots.
    beam_origins_mm, beam_directions : (M, 3) float arrays
        The beam line of each dot (camera frame; unit directions), e.g. ``rig.beams()`` indexed by label.
    point : {"beam", "midpoint"}
        ``"beam"`` returns the point on the beam line closest to the camera ray (the beam is the better-known
        line); ``"midpoint"`` the middle of the shortest segment between the lines (the classic estimate).
    max_gap_mm, max_residual_px : float, optional
        Pairs whose gap or reprojection error exceeds these are marked invalid (their values are kept).

    Returns
    -------
    Triangulation

    Examples
    --------
    >>> cam = Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0)
    >>> hit = np.array([[1.0, -2.0, 50.0]])
    >>> origin = np.array([[-8.0, 4.0, -7.0]])
    >>> direction = (hit - origin) / np.linalg.norm(hit - origin)
    >>> result = triangulate(cam, cam.project(hit), origin, direction)
    >>> np.allclose(result.xyz_mm, hit), bool(result.valid[0])
    (True, True)
    """
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    origins = np.asarray(beam_origins_mm, dtype=float).reshape(-1, 3)
    directions = np.asarray(beam_directions, dtype=float).reshape(-1, 3)
    if not (len(uv) == len(origins) == len(directions)):
        raise ValueError(
            f"uv_px, beam_origins_mm and beam_directions must have the same length, got "
            f"{len(uv)}, {len(origins)}, {len(directions)}"
        )
    if point not in ("beam", "midpoint"):
        raise ValueError(f"point must be 'beam' or 'midpoint', got {point!r}")
    rays = camera.unproject(uv)
    s_camera, s_beam, on_ray, on_beam = closest_points_between_lines(
        np.zeros_like(rays), rays, origins, directions
    )
    gap_mm = np.linalg.norm(on_beam - on_ray, axis=-1)
    xyz_mm = on_beam if point == "beam" else 0.5 * (on_ray + on_beam)
    residual_px = np.linalg.norm(camera.project(xyz_mm) - uv, axis=-1)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(residual_px) & (s_camera > 0) & (s_beam > 0) & (xyz_mm[:, 2] > 0)
        if max_gap_mm is not None:
            valid &= gap_mm <= max_gap_mm
        if max_residual_px is not None:
            valid &= residual_px <= max_residual_px
    return Triangulation(xyz_mm=xyz_mm, gap_mm=gap_mm, residual_px=residual_px, valid=valid)
