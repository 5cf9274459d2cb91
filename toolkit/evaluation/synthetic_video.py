"""Synthetic laser-grid videos rendered with numpy (no Mitsuba): fast fixtures for tests and benchmarks.

The surface is a plane at ``depth_mm`` whose depth oscillates (a stand-in for vibrating folds) and drifts
slowly; a vertical glottis slit opens and closes at the same frequency and hides the dots that fall into it.
Every dot lies exactly on its beam (projected through the rig's camera), so labels are known.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vocalgrid.toolkit.geometry import Plane, Rig

__all__ = ["SyntheticVideo", "synthetic_laser_video"]


@dataclass(frozen=True)
class SyntheticVideo:
    """Frames with their truth: ``frames`` (F, H, W) uint8, ``beam_uv_px`` (F, X, Y, 2) (NaN where hidden),
    ``glottis`` (F, H, W) bool, ``fps`` (Hz)."""

    frames: np.ndarray
    beam_uv_px: np.ndarray
    glottis: np.ndarray
    fps: float


def synthetic_laser_video(
    rig: Rig,
    n_frames: int,
    *,
    depth_mm: float = 50.0,
    amplitude_mm: float = 0.5,
    f0_hz: float = 200.0,
    fps: float = 4000.0,
    drift_mm_per_s: float = 2.0,
    glottis_width_px: float = 12.0,
    dot_sigma_px: float = 1.3,
    dot_peak: float = 170.0,
    noise: float = 2.0,
    rng: np.random.Generator | int | None = None,
) -> SyntheticVideo:
    """Render a synthetic video of the rig's dot grid on an oscillating plane with an opening glottis.

    Parameters
    ----------
    rig : Rig
        Camera and LPU.
    n_frames : int
        Frames to render.
    depth_mm, amplitude_mm, f0_hz, drift_mm_per_s : float
        Mean camera depth of the plane, oscillation amplitude and frequency, slow depth drift.
    fps : float
        Frame rate (Hz).
    glottis_width_px : float
        Largest width of the glottis slit (0 = never opens).
    dot_sigma_px, dot_peak, noise : float
        Gaussian dot scale and height (grey levels), and the standard deviation of the sensor noise.
    rng : Generator, int or None
        Randomness of the noise.
    """
    rng = np.random.default_rng(rng)
    height, width = rig.camera.image_shape
    nx, ny = rig.grid_shape
    origins, directions = rig.beams()
    times = np.arange(n_frames) / fps
    phase = np.sin(2 * np.pi * f0_hz * times)
    depth = depth_mm + amplitude_mm * phase + drift_mm_per_s * times  # (F,)
    t = (depth[:, None] - origins[None, :, 2]) / directions[None, :, 2]
    points = origins[None] + t[..., None] * directions[None]
    uv = rig.camera.project(points)  # (F, N, 2)
    inside = rig.camera.contains(uv, margin_px=2.0)
    mid = rig.beam_hits(Plane.at_depth(depth_mm))
    seen = mid.uv_px[mid.inside]
    centre_u = float(np.median(seen[:, 0])) if len(seen) else width / 2
    top = float(np.percentile(seen[:, 1], 10)) if len(seen) else height * 0.3
    bottom = float(np.percentile(seen[:, 1], 90)) if len(seen) else height * 0.7
    opening = np.maximum(phase, 0.0) * glottis_width_px  # (F,) px
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    span = np.clip(1.0 - ((rows - 0.5 * (top + bottom)) / (0.5 * (bottom - top) + 1e-9)) ** 2, 0.0, None)  # lens profile
    glottis = np.abs(cols[None] - centre_u) <= 0.5 * opening[:, None, None] * np.sqrt(span)[None]
    iu = np.clip(np.rint(uv[..., 0]), 0, width - 1).astype(int)
    iv = np.clip(np.rint(uv[..., 1]), 0, height - 1).astype(int)
    hidden = glottis[np.arange(n_frames)[:, None], iv, iu]
    visible = inside & ~hidden
    beam_uv = np.where(visible[..., None], uv, np.nan)

    base = (60.0 + 20.0 * np.cos(np.pi * (rows / height - 0.5)) * np.ones((1, width))).astype(np.float32)
    radius = int(np.ceil(3 * dot_sigma_px))
    du, dv = np.meshgrid(np.arange(-radius, radius + 1), np.arange(-radius, radius + 1))
    du, dv = du.ravel(), dv.ravel()
    frames = np.empty((n_frames, height, width), np.uint8)
    for f in range(n_frames):
        image = base.copy()
        image[glottis[f]] = 3.0
        k = np.flatnonzero(visible[f])
        cu, cv = uv[f, k, 0], uv[f, k, 1]
        pu = np.rint(cu)[:, None].astype(int) + du[None]
        pv = np.rint(cv)[:, None].astype(int) + dv[None]
        value = dot_peak * np.exp(-((pu - cu[:, None]) ** 2 + (pv - cv[:, None]) ** 2) / (2 * dot_sigma_px**2))
        ok = (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
        np.add.at(image.ravel(), (pv * width + pu)[ok], value[ok])
        image += rng.normal(0.0, noise, image.shape).astype(np.float32)
        frames[f] = np.clip(image, 0, 255).astype(np.uint8)
    return SyntheticVideo(frames=frames, beam_uv_px=beam_uv.reshape(n_frames, nx, ny, 2), glottis=glottis, fps=float(fps))
