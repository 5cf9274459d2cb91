"""Labelled dots of a video → triangulated points → BM5 surfaces of both folds → measurements, in one call.

This is the array-level chain behind ``vocalgrid reconstruct`` and ``vocalgrid.reconstruct``: no files.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from vocalgrid.toolkit.geometry import Rig

from .confidence import VertexConfidence, vertex_confidence
from .fitting import SIDES, FitOptions, SurfaceReconstruction, fit_sequence
from .measurements import Measurements, PointsOfInterest, default_points_of_interest, measure
from .outline import fold_regions

__all__ = ["Reconstruction", "reconstruct_labels", "triangulate_labels"]


def triangulate_labels(rig: Rig, beam_uv_px: np.ndarray, *, max_gap_mm: float | None = None) -> np.ndarray:
    """Triangulate labelled dots ``(F, X, Y, 2)`` (NaN = none) into ``(F, X, Y, 3)`` camera-frame points (mm).

    Invalid triangulations (behind the camera or LPU, or beyond ``max_gap_mm``) are NaN.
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
    fold_mask : (F, H, W) bool array or None
        The folds' visible region found in the video (None without frames).
    """

    surfaces: SurfaceReconstruction
    measurements: Measurements
    points_of_interest: PointsOfInterest
    beam_xyz_mm: np.ndarray
    fit_seconds: float
    confidence: VertexConfidence | None = None
    fold_mask: np.ndarray | None = None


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
) -> Reconstruction:
    """Fit both folds to the labelled dots of a video and measure them.

    Parameters
    ----------
    beam_uv_px : (F, X, Y, 2) float array
        Each beam's dot per frame in distorted pixels; NaN where the beam has no dot.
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
    progress : callable, optional
        ``progress(stage, fraction)`` of the fit.
    """
    uv = np.asarray(beam_uv_px, dtype=float)
    if uv.ndim != 4 or uv.shape[1:3] != rig.grid_shape or uv.shape[-1] != 2:
        raise ValueError(f"beam_uv_px must have shape (F, {rig.grid_shape[0]}, {rig.grid_shape[1]}, 2) for this rig, got {uv.shape}")
    xyz = triangulate_labels(rig, uv)
    n_frames = len(xyz)
    fold_mask = None
    if frames is not None:
        if len(frames) != n_frames:
            raise ValueError(f"frames has {len(frames)} frames, beam_uv_px {n_frames}")
        seen_uv = np.where(np.all(np.isfinite(xyz), axis=-1)[..., None], uv, np.nan)
        fold_mask = fold_regions(frames, seen_uv.reshape(n_frames, -1, 2))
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
    )
    fit_seconds = time.perf_counter() - start
    poi = default_points_of_interest(surfaces)
    measurements = measure({n: surfaces.vertices_vf_mm(n) for n in SIDES}, poi, fps)
    confidence = vertex_confidence(surfaces, xyz.reshape(n_frames, -1, 3), rig.camera, fold_mask=fold_mask)
    return Reconstruction(surfaces, measurements, poi, xyz, fit_seconds, confidence, fold_mask)
