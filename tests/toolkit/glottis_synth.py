"""Synthetic endoscopy frames with a known glottis: two bright textured folds around a dark spindle gap in a
round field of view on black, with noise, a specular highlight, optionally colour and laser dots."""

from __future__ import annotations

import math

import cv2
import numpy as np


def glottis_frame(
    rng: int | np.random.Generator = 0,
    *,
    opening_px: float = 10.0,
    length_px: float = 150.0,
    angle_deg: float = 0.0,
    shape: tuple[int, int] = (512, 256),
    colour: bool = False,
    dots: bool = False,
    highlight: bool = True,
    centre: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One frame (uint8, (H, W) or (H, W, 3) RGB) and its true glottis mask (H, W) bool.

    ``opening_px`` is the widest opening of the spindle; 0 gives a closed glottis (only a faint contact line).
    """
    rng = np.random.default_rng(rng)
    height, width = shape
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy = (
        centre
        if centre is not None
        else (width / 2 + rng.uniform(-10, 10), height / 2 + rng.uniform(-20, 20))
    )
    # Tissue: a smooth random texture around grey level 110.
    texture = cv2.GaussianBlur(rng.normal(0, 1, shape), (0, 0), 12)
    image = 110 + 25 * texture / max(texture.std(), 1e-9)
    # The folds: two bright ellipses either side of the glottis axis.
    angle = math.radians(angle_deg)
    along = (rows - cy) * math.cos(angle) + (cols - cx) * math.sin(angle)
    across = (cols - cx) * math.cos(angle) - (rows - cy) * math.sin(angle)
    for side in (-1, 1):
        folds = ((across - side * 14) / 16) ** 2 + (along / (0.6 * length_px)) ** 2
        image += 60 * np.exp(-np.clip(folds, 0, None) ** 2)
    # The gap: half-width opening/2 · sin(π t)^0.8 along the axis.
    t = along / length_px + 0.5
    inside = (t > 0) & (t < 1)
    half = 0.5 * opening_px * np.sin(np.pi * np.clip(t, 0, 1)) ** 0.8
    if opening_px > 0:
        mask = inside & (np.abs(across) <= half)
        image[mask] = 12 + 4 * rng.random(np.count_nonzero(mask))
        edge = inside & (np.abs(across) > half) & (np.abs(across) <= half + 1.5)
        image[edge] = 0.5 * (image[edge] + 12)
    else:
        mask = np.zeros(shape, bool)
        line = inside & (np.abs(across) <= 1.0)
        image[line] *= 0.85
    if highlight:
        hx, hy = cx + 14 * math.cos(angle) + rng.uniform(-3, 3), cy - 30 + rng.uniform(-10, 10)
        image[(cols - hx) ** 2 + (rows - hy) ** 2 <= 9] = 255
    if dots:
        dx = (cols - 4.5 + 4.5) % 9.0 - 4.5  # offset to the nearest dot of a 9 px grid
        dy = (rows - 4.5 + 4.5) % 9.0 - 4.5
        image = np.where(mask, image, image + 45 * np.exp(-(dx**2 + dy**2) / (2 * 1.2**2)))
    image += rng.normal(0, 3, shape)
    fov = (cols - width / 2) ** 2 + (rows - height / 2) ** 2 <= (0.5 * min(height, 2 * width) - 4) ** 2
    image[~fov] = 2
    mask &= fov
    image = np.clip(image, 0, 255)
    if colour:
        image = np.stack([image, 0.7 * image, 0.6 * image], axis=-1)
    return np.round(image).astype(np.uint8), mask


def glottis_video(
    n_frames: int = 24, *, period: float = 8.0, opening_px: float = 12.0, rng: int = 0, **options
) -> tuple[np.ndarray, np.ndarray]:
    """A video of an oscillating glottis (closed for part of each cycle): frames (F, H, W[, 3]) and masks."""
    generator = np.random.default_rng(rng)
    centre = (128.0 + generator.uniform(-5, 5), 256.0 + generator.uniform(-10, 10))
    frames, masks = [], []
    for f in range(n_frames):
        opening = opening_px * max(0.0, math.sin(2 * math.pi * f / period)) ** 1.0
        frame, mask = glottis_frame(
            rng + f, opening_px=opening if opening > 1.5 else 0.0, centre=centre, **options
        )
        frames.append(frame)
        masks.append(mask)
    return np.stack(frames), np.stack(masks)
