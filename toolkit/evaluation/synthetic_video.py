"""Synthetic laser-grid videos rendered with numpy (no Mitsuba): fast fixtures for tests and benchmarks.

The surface is a plane at ``depth_mm`` whose depth oscillates (a stand-in for vibrating folds) and drifts
slowly; a vertical glottis slit opens and closes at the same frequency and hides the dots that fall into it.
Every dot lies exactly on its beam (projected through the rig's camera), so labels are known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vocalgrid.toolkit.geometry import Plane, Rig

__all__ = [
    "SyntheticVideo",
    "synthetic_laser_video",
    "faint_dot_frame",
    "faint_frame_without_x_end",
    "split_folds_frame",
]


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

    Returns
    -------
    SyntheticVideo
        ``frames`` (F, H, W) uint8 of the camera's image shape; ``beam_uv_px`` (F, X, Y, 2) the true dot
        positions ``(u, v)`` px in the rig's grid order, NaN for beams outside the image (2 px margin) or
        hidden by the glottis; ``glottis`` (F, H, W) bool ``[f, row, col]``; ``fps`` (Hz).

    Notes
    -----
    The plane is fronto-parallel (camera z = depth in every frame); its depth is ``depth_mm +
    amplitude_mm · sin(2π f0 t) + drift_mm_per_s · t`` (mm, t in s). The slit opens while the sine is
    positive, centred on the median column of the dots seen at ``depth_mm``, widest halfway between their
    10th- and 90th-percentile rows and closed beyond those. Tissue brightens from 60 grey levels at the top
    and bottom rows to 80 at mid-height; the glottis is 3 grey levels.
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
    span = np.clip(
        1.0 - ((rows - 0.5 * (top + bottom)) / (0.5 * (bottom - top) + 1e-9)) ** 2, 0.0, None
    )  # lens profile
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
        value = dot_peak * np.exp(
            -((pu - cu[:, None]) ** 2 + (pv - cv[:, None]) ** 2) / (2 * dot_sigma_px**2)
        )
        ok = (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
        np.add.at(image.ravel(), (pv * width + pu)[ok], value[ok])
        image += rng.normal(0.0, noise, image.shape).astype(np.float32)
        frames[f] = np.clip(image, 0, 255).astype(np.uint8)
    return SyntheticVideo(
        frames=frames, beam_uv_px=beam_uv.reshape(n_frames, nx, ny, 2), glottis=glottis, fps=float(fps)
    )


def faint_dot_frame(
    uv_px: np.ndarray,
    image_shape: tuple[int, int] = (512, 256),
    *,
    contrast: float = 0.2,
    sigma_px: float = 1.1,
    noise: float = 1.2,
    rng: np.random.Generator | int | None = None,
    dark_left_of_u: float | None = None,
) -> np.ndarray:
    """A uint8 frame of faint laser dots at ``uv_px`` (M, 2) on lit, smooth tissue, as on real recordings.

    The tissue is a broad bright disc (grey 40–50) in the middle of the frame; each dot is a Gaussian of
    ``sigma_px`` whose peak stands ``contrast`` above the tissue, plus white noise of ``noise`` grey levels
    (peak ÷ noise ≈ 7–9, the real HLE frames' 7–12). ``dark_left_of_u``: the tissue fades to a tenth of its
    brightness left of this column (over a few pixels), as where the field of view ends; pass only dots right
    of it. With the grid's other x end beyond the right border (the HLE rig), no x end of the grid is seen.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres ``(u, v) = (column, row)`` px (dots outside the frame add nothing).
    image_shape : (H, W)
        Frame size (px).
    contrast : float
        Dot peak as a fraction of the tissue grey level at the dot (0.2: about 9 grey levels).
    sigma_px : float
        Standard deviation of each dot's Gaussian (px), drawn out to 4 σ.
    noise : float
        Standard deviation of the white Gaussian noise (grey levels).
    rng : Generator, int or None
        Randomness of the noise.
    dark_left_of_u : float, optional
        Column (px) left of which the tissue fades to a tenth (a logistic edge 2 px wide).

    Returns
    -------
    (H, W) uint8 array
        The frame ``image[row, col]``, rounded and clipped to 0–255.
    """
    height, width = image_shape
    rows, cols = np.mgrid[0:height, 0:width]
    tissue = 40.0 + 10.0 * np.exp(-((cols - width / 2) ** 2 + (rows - height / 2) ** 2) / (2 * 150.0**2))
    if dark_left_of_u is not None:
        tissue *= 0.1 + 0.9 / (1.0 + np.exp(-(cols - float(dark_left_of_u)) / 2.0))
    image = tissue.copy()
    reach = int(math.ceil(4 * sigma_px))
    for u, v in np.asarray(uv_px, dtype=float).reshape(-1, 2):
        r0, c0 = int(round(v)), int(round(u))
        window = (
            slice(max(r0 - reach, 0), max(r0 + reach + 1, 0)),
            slice(max(c0 - reach, 0), max(c0 + reach + 1, 0)),
        )
        peak = contrast * tissue[min(max(r0, 0), height - 1), min(max(c0, 0), width - 1)]
        image[window] += peak * np.exp(
            -((cols[window] - u) ** 2 + (rows[window] - v) ** 2) / (2 * sigma_px**2)
        )
    image += np.random.default_rng(rng).normal(scale=noise, size=image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)



def faint_frame_without_x_end(
    rig: Rig,
    turn_rad: tuple[float, float, float],
    depth_mm: float,
    *,
    rng: np.random.Generator | int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A :func:`faint_dot_frame` of ``rig`` with its LPU turned by ``turn_rad`` (rotation vector, camera
    frame) on a plane at ``depth_mm``, whose tissue goes dark just inside the grid's left x end. For the HLE
    rig the right x end lies beyond the image, so the frame shows no x end of the grid, as the real HLE frame
    DD.

    Returns the frame and the true pixels (N, 2) and 3-D hits (N, 3) of the dots drawn.

    Parameters
    ----------
    rig : Rig
        Camera and LPU (e.g. the HLE rig); the frame has its camera's image size.
    turn_rad : (3,) float
        Rotation vector (rad, camera frame) by which the LPU is turned against ``rig``.
    depth_mm : float
        Depth (mm, camera z) of the fronto-parallel plane the beams hit.
    rng : Generator, int or None
        Randomness of the noise.

    Returns
    -------
    frame : (H, W) uint8 array
        :func:`faint_dot_frame` of the drawn dots, the size of the rig's images; dark left of 20 px right of
        the 2nd percentile of the dots' u.
    uv_px : (N, 2) float array
        True positions ``(u, v)`` px of the drawn dots: those of the turned rig's in-image hits lying more
        than 3 px right of the dark edge.
    xyz_mm : (N, 3) float array
        Their 3-D points on the plane (mm, camera frame).
    """
    from vocalgrid.toolkit.labelling import corrected_rig  # the turn a real LPU has against its calibration

    hits = corrected_rig(rig, turn_rad).beam_hits(Plane.at_depth(depth_mm))
    beams = np.flatnonzero(hits.inside)
    uv, xyz = hits.uv_px[beams], hits.xyz_mm[beams]
    edge = float(np.percentile(uv[:, 0], 2) + 20.0)
    shown = uv[:, 0] > edge + 3.0
    frame = faint_dot_frame(uv[shown], rig.camera.image_shape, rng=rng, dark_left_of_u=edge)
    return frame, uv[shown], xyz[shown]


def split_folds_frame(
    rig: Rig,
    depth_mm: float,
    gap_x_mm: float,
    *,
    gap_width_mm: float = 2.4,
    bulge_mm: float = 5.0,
    slope: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A :func:`faint_dot_frame` of ``rig``'s beams on two fold-like bulges either side of a dark glottis: the
    lattice split in two patches, as on real laryngoscopy frames.

    The surface is ``z = depth − bulge·exp(−((|x − gap_x| − 5) / 3.5)²) + 0.05·y + 0.004·y² + slope·x``
    (camera frame, mm); the beams that meet it within ``gap_width_mm / 2`` of ``x = gap_x_mm`` fall into the
    glottis and show no dot, and the frame is dark (×0.15) around where they would be.

    Parameters
    ----------
    rig : Rig
        Camera and LPU the frame is made through (e.g. a moved rig); the frame has its camera's image size.
    depth_mm : float
        Depth (mm, camera z) of the folds' base.
    gap_x_mm : float
        Camera x (mm) of the glottis' middle.
    gap_width_mm, bulge_mm : float
        Width of the glottis and height of each fold's bulge towards the camera (mm).
    slope : float
        Depth change per mm of camera x: the folds seen at an angle across them (0.4: about 22°).
    rng : Generator, int or None
        Randomness of the noise.

    Returns
    -------
    frame : (H, W) uint8 array
        The frame.
    uv_px : (N, 2) float array
        True positions ``(u, v)`` px of the dots drawn.
    beams : (N,) int array
        Their flat beam indices.
    """
    import cv2

    def surface(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        fold = bulge_mm * np.exp(-(((np.abs(x - gap_x_mm) - 5.0) / 3.5) ** 2))
        return depth_mm - fold + 0.05 * y + 0.004 * y**2 + slope * x

    origins, directions = rig.projector.beams()
    s = depth_mm / directions[:, 2]
    for _ in range(60):  # where each beam meets the surface: a fixed point along the beam
        p = origins + s[:, None] * directions
        s -= 0.5 * (p[:, 2] - surface(p[:, 0], p[:, 1])) / directions[:, 2]
    p = origins + s[:, None] * directions
    uv = rig.camera.project(p)
    seen = rig.camera.contains(uv, margin_px=2)
    in_gap = np.abs(p[:, 0] - gap_x_mm) <= 0.5 * gap_width_mm
    beams = np.flatnonzero(seen & ~in_gap)
    frame = faint_dot_frame(uv[beams], rig.camera.image_shape, rng=rng)
    dark = np.zeros(frame.shape, np.uint8)
    for u, v in uv[seen & in_gap]:
        cv2.circle(dark, (int(round(u)), int(round(v))), 7, 255, -1)
    shade = 1.0 - 0.85 * cv2.GaussianBlur(dark, (0, 0), 2.0) / 255.0
    return np.clip(frame * shade, 0, 255).astype(np.uint8), uv[beams], beams
