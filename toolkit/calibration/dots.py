"""Laser dots on a calibration board: a small, robust blob detector with sub-pixel centroids.

The board image may hold the printed pattern as well (one image per view) or only the laser (the
``NAME_laser.png`` of a pair). A white top-hat removes everything wider than a dot (squares, markers,
illumination); the top-hat size, the smoothing and the centroid window are derived from the dots' own
spacing, estimated from the image, so nothing depends on a particular camera or grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["DotDetection", "detect_laser_dots", "subtract_background"]


@dataclass(frozen=True)
class DotDetection:
    """Laser dots found in one image.

    Attributes
    ----------
    uv_px : (M, 2) float array
        Sub-pixel dot centres (intensity-weighted centroids of the top-hat response), OpenCV pixel centres.
    peak : (M,) float array
        Top-hat response at each dot's brightest pixel (grey levels above the local background).
    spacing_px : float
        Median distance between neighbouring dots (px).
    noise : float
        Robust standard deviation of the top-hat response (grey levels).
    """

    uv_px: np.ndarray
    peak: np.ndarray
    spacing_px: float
    noise: float


def _odd(value: float) -> int:
    n = max(3, int(round(value)))
    return n if n % 2 else n + 1


def _candidates(response: np.ndarray, smooth_sigma: float, threshold: float, min_distance: int, mask: np.ndarray | None) -> np.ndarray:
    smooth = cv2.GaussianBlur(response, (0, 0), smooth_sigma) if smooth_sigma > 0 else response
    dilated = cv2.dilate(smooth, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * min_distance + 1,) * 2))
    peaks = (smooth >= dilated) & (smooth > threshold)
    if mask is not None:
        peaks &= mask
    rows, cols = np.nonzero(peaks)
    return np.stack([cols, rows], axis=-1), smooth[rows, cols]


def _spacing(uv: np.ndarray) -> float:
    if len(uv) < 3:
        return math.nan
    distance, _ = cKDTree(uv).query(uv, k=2)
    return float(np.median(distance[:, 1]))


def subtract_background(image: np.ndarray, background: np.ndarray, *, flatten: bool = False) -> np.ndarray:
    """``image − a·background`` with the scale ``a`` fitted robustly (the median ratio over the brighter
    half of the background): removes the board's pattern from a laser image taken with (some of) the same
    light, and does nothing harmful when the laser image was taken in the dark (``a ≈ 0``).

    With ``flatten`` the difference is also divided by the background (relative to its 90th percentile,
    floored at 5 % of it): the printed pattern's albedo multiplies each dot's light, and a dot that straddles
    a square's edge would otherwise be pulled towards the white side."""
    img = np.asarray(image, dtype=np.float32)
    bg = np.asarray(background, dtype=np.float32)
    if bg.shape != img.shape:
        raise ValueError(f"background has shape {bg.shape}, the image {img.shape}")
    bright = bg > np.median(bg)
    if bright.sum() < 16:
        return img
    scale = float(np.median(img[bright] / np.maximum(bg[bright], 1e-6)))
    difference = img - max(scale, 0.0) * bg
    if not flatten:
        return difference
    level = float(np.percentile(bg, 90))
    if level <= 0:
        return difference
    return difference * (level / np.maximum(bg, 0.05 * level))


def detect_laser_dots(
    image: np.ndarray,
    *,
    background: np.ndarray | None = None,
    flatten_background: bool = False,
    mask: np.ndarray | None = None,
    min_snr: float = 6.0,
    min_relative_peak: float = 0.05,
    max_dot_px: float | None = None,
) -> DotDetection:
    """Find the laser dots in a grey image of a board.

    Parameters
    ----------
    image : (H, W) array
        Grey image (any numeric type, linear or 8-bit).
    background : (H, W) array, optional
        The same view without the laser (the board image of a pair): removed first with
        :func:`subtract_background`.
    flatten_background : bool
        Also divide by the background (see :func:`subtract_background`): unbiased centres for dots on the
        edges of the print, but the background's noise is amplified on the dark print (off by default:
        on the simulated ``calib-hle`` views it raised the centre scatter from ≈ 0.4 to ≈ 0.6 px).
    mask : (H, W) bool array, optional
        Where dots may be (e.g. the board region); default everywhere.
    min_snr : float
        A dot's smoothed top-hat peak must exceed ``min_snr`` times the robust noise of the response.
    min_relative_peak : float
        ... and this fraction of the median peak of the detected dots (removes speckle and texture
        remnants that are much dimmer than the dots).
    max_dot_px : float, optional
        Upper bound of a dot's diameter (px) for the first pass; default: 1/16 of the shorter image side.
        The second pass uses the measured dot spacing instead.

    Returns
    -------
    DotDetection
        Possibly empty (``uv_px`` of shape (0, 2)).
    """
    img = np.asarray(image, dtype=np.float32)
    if background is not None:
        img = subtract_background(img, background, flatten=flatten_background)
    if img.ndim != 2:
        raise ValueError(f"image must be a (H, W) grey image, got shape {img.shape}")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != img.shape:
            raise ValueError(f"mask has shape {mask.shape}, the image {img.shape}")
    height, width = img.shape
    first_size = max_dot_px if max_dot_px is not None else min(height, width) / 16.0

    def one_pass(tophat_px: float, spacing_px: float | None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_odd(tophat_px),) * 2)
        response = cv2.morphologyEx(img, cv2.MORPH_TOPHAT, kernel)
        values = response if mask is None else response[mask]
        median = float(np.median(values)) if values.size else 0.0
        noise = 1.4826 * float(np.median(np.abs(values - median))) if values.size else 0.0
        sigma = 2.0 if spacing_px is None else max(0.7, spacing_px / 10.0)
        noise_smooth = max(noise / max(1.0, 2.0 * math.sqrt(math.pi) * sigma), 1e-6)
        min_distance = 3 if spacing_px is None else max(2, int(spacing_px * 0.35))
        uv, peak = _candidates(response, sigma, median + min_snr * noise_smooth, min_distance, mask)
        if len(peak):
            keep = peak >= min_relative_peak * float(np.median(peak))
            uv, peak = uv[keep], peak[keep]
        return uv, peak, noise, response

    uv, peak, noise, response = one_pass(first_size, None)
    spacing = _spacing(uv.astype(float))
    if not math.isfinite(spacing):
        return DotDetection(uv_px=np.zeros((0, 2)), peak=np.zeros(0), spacing_px=math.nan, noise=noise)
    uv, peak, noise, response = one_pass(max(3.0, 0.9 * spacing), spacing)
    spacing = _spacing(uv.astype(float))
    if not math.isfinite(spacing):
        return DotDetection(uv_px=np.zeros((0, 2)), peak=np.zeros(0), spacing_px=math.nan, noise=noise)
    # sub-pixel centres: Gaussian-weighted centroids of the top-hat response, re-centred until they settle
    # (a window that follows the estimate is symmetric about it, so a symmetric dot is not pulled towards
    # the pixel grid); the window scale follows the dot spacing.
    radius = max(2, int(math.ceil(spacing / 2.0)))
    width = spacing / 3.0
    offsets = np.arange(-radius, radius + 1, dtype=float)
    dv, du = np.meshgrid(offsets, offsets, indexing="ij")
    padded = np.pad(response, radius, mode="constant")
    centres = np.empty((len(uv), 2))
    peaks = np.empty(len(uv))
    for k, (u, v) in enumerate(uv):
        patch = padded[v : v + 2 * radius + 1, u : u + 2 * radius + 1].astype(float)
        peaks[k] = float(patch[radius, radius])
        signal = np.clip(patch - float(np.median(patch)), 0.0, None)
        cu = cv = 0.0
        for _ in range(10):
            weights = signal * np.exp(-((du - cu) ** 2 + (dv - cv) ** 2) / (2.0 * width * width))
            total = float(weights.sum())
            if total <= 0:
                break
            nu, nv = float((weights * du).sum()) / total, float((weights * dv).sum()) / total
            done = abs(nu - cu) + abs(nv - cv) < 1e-3
            cu, cv = float(np.clip(nu, -radius / 2, radius / 2)), float(np.clip(nv, -radius / 2, radius / 2))
            if done:
                break
        centres[k] = (u + cu, v + cv)
    return DotDetection(uv_px=centres, peak=peaks, spacing_px=spacing, noise=noise)
