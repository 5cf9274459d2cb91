"""Laser dots on a calibration board: a small, robust blob detector with sub-pixel centroids.

The board image may hold the printed pattern as well (one image per view) or only the laser (the
``NAME_laser.png`` of a pair). A white top-hat removes everything wider than a dot (squares, markers,
illumination); with the board image of a pair, each dot's centroid is taken after dividing by the board's
reflectance (the print's albedo multiplies the dot's light). The top-hat size, the smoothing and the
centroid window are derived from the dots' own spacing, estimated from the image, so nothing depends on a
particular camera or grid.

It is not the video detector (:mod:`vocalgrid.toolkit.detection.dots`), on purpose: a board view is one
still, bright image of a flat print, whose squares and markers must go and whose dots are divided by the
print's albedo; the video detector finds dim dots on moving tissue at a given spacing, thousands of frames a
second, and has no board to divide by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from vocalgrid.toolkit._numerics import odd_size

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


def _candidates(
    response: np.ndarray, smooth_sigma: float, threshold: float, min_distance: int, mask: np.ndarray | None
) -> np.ndarray:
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
    """``image − a·background`` with the scale ``a`` fitted robustly (the median ratio over the white
    paper: pixels at least half as bright as the brightest 1 % of the background): removes the board's
    pattern from a laser image taken with (some of) the same light, and does nothing harmful when the laser
    image was taken in the dark (``a ≈ 0``).

    With ``flatten`` the difference is also divided by the background (relative to its 90th percentile,
    floored at 5 % of it): the printed pattern's albedo multiplies each dot's light, and a dot that straddles
    a square's edge would otherwise be pulled towards the white side.

    Parameters
    ----------
    image : (H, W) array
        Grey laser image of the view (any numeric type, linear or 8-bit).
    background : (H, W) array
        The same view without the laser (the board image of the pair), same shape as ``image``.
    flatten : bool
        Also divide the difference by the background (relative to its 90th percentile, see above).

    Returns
    -------
    (H, W) float32 array
        The laser light with the board's pattern removed (grey levels of ``image``; may be negative). The
        image unchanged (as float32) when the background has fewer than 16 bright pixels to fit ``a`` on.

    Raises
    ------
    ValueError
        When ``background`` and ``image`` differ in shape.
    """
    img = np.asarray(image, dtype=np.float32)
    bg = np.asarray(background, dtype=np.float32)
    if bg.shape != img.shape:
        raise ValueError(f"background has shape {bg.shape}, the image {img.shape}")
    # the scale is fitted on the white paper: pixels at least half as bright as the brightest 1 % (the
    # brighter half of the image would be the dark surroundings where the board fills less than half of it)
    bright = bg >= 0.5 * float(np.percentile(bg, 99))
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


#: a dot is divided by the reflectance only where its window's darkest pixel reflects at least this fraction
#: of its brightest: black print on white paper (≈ 0.15 on the rendered boards); a window that reaches past
#: the board's edge (the dark surroundings, < 0.05) keeps the plain centroid: the dot is cut off there, and
#: dividing its halo and noise by the surroundings' near-zero reflectance pulls it off the board
_MIN_CONTRAST = 0.1
#: the reflectance the dots' light sees is the board image blurred by this much (px): part of a dot's light
#: is scattered (halo, blur) after it met the print, so the sharp print over-corrects (rendered ``calib-hle``
#: / ``-small`` views, seeds 2023 / 2024: centre error against the truth, RMS per coordinate, 0.47 / 0.40 px
#: uncorrected, 0.26 / 0.34 px divided by the sharp board image, 0.25 / 0.28 px with 1 px; seed 11 alike;
#: 1.5 and 2 px under-corrected calib-hle again)
_REFLECTANCE_SMOOTH_PX = 1.0


def board_reflectance(background: np.ndarray, *, smooth_px: float = _REFLECTANCE_SMOOTH_PX) -> np.ndarray:
    """Relative albedo of the board from its image without the laser (same pose, same light): the image
    (linear grey levels), Gaussian-smoothed by ``smooth_px``, over its 90th percentile (the white paper)."""
    bg = np.asarray(background, dtype=np.float32)
    if smooth_px > 0:
        bg = cv2.GaussianBlur(bg, (0, 0), smooth_px)
    level = float(np.percentile(bg, 90))
    if level <= 0:
        return np.ones_like(bg)
    return bg / level


def _patches(image: np.ndarray, uv: np.ndarray, radius: int) -> np.ndarray:
    """(M, 2r+1, 2r+1) windows of ``image`` centred on the integer pixels ``uv`` (zero outside)."""
    padded = np.pad(np.asarray(image, dtype=np.float64), radius, mode="constant")
    offsets = np.arange(2 * radius + 1)
    rows = uv[:, 1, None, None] + offsets[None, :, None]
    cols = uv[:, 0, None, None] + offsets[None, None, :]
    return padded[rows, cols]


def _centroids(
    response: np.ndarray,
    uv: np.ndarray,
    spacing: float,
    *,
    reflectance: np.ndarray | None = None,
    iterations: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel centres: Gaussian-weighted centroids of the top-hat response, re-centred until they settle
    (a window that follows the estimate is symmetric about it, so a symmetric dot is not pulled towards the
    pixel grid); the window scale follows the dot spacing. Vectorised over the dots.

    ``reflectance`` (relative board albedo, same shape): the dot's light is the beam's profile times the
    albedo of the print under it, so the response is divided by it first; otherwise a dot on a square's edge
    is pulled towards the white side."""
    uv = np.asarray(uv, dtype=int).reshape(-1, 2)
    radius = max(2, int(math.ceil(spacing / 2.0)))
    width = spacing / 3.0
    if len(uv) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    offsets = np.arange(-radius, radius + 1, dtype=float)
    dv, du = np.meshgrid(offsets, offsets, indexing="ij")
    patch = _patches(response, uv, radius)
    peaks = patch[:, radius, radius].copy()
    shift = _window_centroids(patch, du, dv, width, radius, iterations)
    if reflectance is not None:
        # a dot whose window reaches past the board (no reflectance to divide by: the dot is cut off there)
        # keeps the plain centroid
        albedo = _patches(reflectance, uv, radius)
        on_board = albedo.min(axis=(1, 2)) >= _MIN_CONTRAST * albedo.max(axis=(1, 2))
        if on_board.any():
            shift[on_board] = _window_centroids(
                patch[on_board] / albedo[on_board], du, dv, width, radius, iterations
            )
    return uv + shift, peaks


def _window_centroids(
    patch: np.ndarray, du: np.ndarray, dv: np.ndarray, width: float, radius: int, iterations: int
) -> np.ndarray:
    """(M, 2) offsets of the re-centred Gaussian-window centroids of (M, P, P) patches from their centres."""
    signal = np.clip(patch - np.median(patch.reshape(len(patch), -1), axis=1)[:, None, None], 0.0, None)
    cu = np.zeros(len(patch))
    cv = np.zeros(len(patch))
    active = np.ones(len(patch), dtype=bool)
    for _ in range(iterations):
        if not active.any():
            break
        weights = signal * np.exp(
            -((du - cu[:, None, None]) ** 2 + (dv - cv[:, None, None]) ** 2) / (2.0 * width * width)
        )
        total = weights.sum(axis=(1, 2))
        active &= total > 0
        safe = np.where(total > 0, total, 1.0)
        nu = (weights * du).sum(axis=(1, 2)) / safe
        nv = (weights * dv).sum(axis=(1, 2)) / safe
        done = np.abs(nu - cu) + np.abs(nv - cv) < 1e-3
        cu = np.where(active, np.clip(nu, -radius / 2, radius / 2), cu)
        cv = np.where(active, np.clip(nv, -radius / 2, radius / 2), cv)
        active &= ~done
    return np.stack([cu, cv], axis=-1)


def detect_laser_dots(
    image: np.ndarray,
    *,
    background: np.ndarray | None = None,
    flatten_background: bool = False,
    reflectance_correction: bool = True,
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
    reflectance_correction : bool
        With a ``background``: each dot's response is divided by the board's relative reflectance
        (:func:`board_reflectance`) before its centroid, since the print's albedo multiplies the dot's light
        (the plain centroid leans towards the white squares: by up to ≈ 0.7 px on the rendered views).
        Detection itself is unchanged; dots whose window reaches past the board keep the plain centroid.
        No effect without a background (one image per view) or with ``flatten_background``.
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
    reflectance = None
    if background is not None and reflectance_correction and not flatten_background:
        reflectance = board_reflectance(background)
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

    def one_pass(
        tophat_px: float, spacing_px: float | None
    ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (odd_size(tophat_px),) * 2)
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
    centres, peaks = _centroids(response, uv, spacing, reflectance=reflectance)
    return DotDetection(uv_px=centres, peak=peaks, spacing_px=spacing, noise=noise)
