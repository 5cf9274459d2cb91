"""Procedural surface textures of the larynx: albedo (mottling and blood vessels) and a fine relief that
breaks the wet mucosa's specular reflection into many small highlights. Pure numpy / OpenCV.

Every texture is a square image over the larynx frame's ``(x, y)`` plane (mm, the rest position, see
:mod:`vocalgrid.simulator.anatomy`), centred on the glottis; meshes carry these rest coordinates as
texture coordinates (``Mesh.texcoords_mm``), so the pattern sticks to the tissue as it moves. All
randomness comes from the ``np.random.Generator`` passed in (one per sequence), so textures are
reproducible and differ from sequence to sequence.

- **Mottling**: a sum of Gaussian-filtered white noise at three scales (0.3, 1 and 3 mm), normalised to
  unit standard deviation; the albedo is multiplied by ``exp(contrast · m − contrast² / 2)`` (mean ≈ 1).
- **Vessels**: smooth random walks (curvature changing slowly) of random length and width (0.03–0.12 mm
  radius), some branching, drawn anti-aliased and slightly blurred; the albedo is multiplied by
  ``1 − contrast · v`` with ``v`` in [0, 1]. On the folds the vessels run mostly along the fold
  (A–P, ``y``), as on real vocal folds; elsewhere in any direction.
- **Relief**: band-passed noise (≈ 0.15 mm grain) of unit standard deviation, for a bump map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["TextureFrame", "albedo_texture", "relief_texture", "mottling", "vessel_map"]


@dataclass(frozen=True)
class TextureFrame:
    """Where a square texture of ``size_px`` texels lies: centre ``(x, y)`` and half-extent (mm)."""

    centre_mm: tuple[float, float]
    half_extent_mm: float
    size_px: int

    @property
    def mm_per_texel(self) -> float:
        return 2.0 * self.half_extent_mm / self.size_px

    def uv(self, xy_mm: np.ndarray) -> np.ndarray:
        """Texture coordinates in [0, 1]² of larynx-frame points ``(x, y)`` (mm), shape (..., 2)."""
        xy = np.asarray(xy_mm, dtype=float)
        return (xy - np.asarray(self.centre_mm)) / (2.0 * self.half_extent_mm) + 0.5


def _blurred_noise(rng: np.random.Generator, size: int, sigma_px: float) -> np.ndarray:
    noise = rng.standard_normal((size, size)).astype(np.float32)
    field = cv2.GaussianBlur(noise, (0, 0), sigmaX=max(0.3, sigma_px), borderType=cv2.BORDER_REFLECT)
    std = float(field.std())
    return field / std if std > 0 else field


def mottling(rng: np.random.Generator, frame: TextureFrame) -> np.ndarray:
    """Unit-variance smooth noise at 0.3, 1 and 3 mm, (size, size) float32."""
    texel = frame.mm_per_texel
    parts = [
        w * _blurred_noise(rng, frame.size_px, scale / texel)
        for scale, w in ((0.3, 0.5), (1.0, 0.7), (3.0, 0.5))
    ]
    total = np.sum(parts, axis=0)
    return (total / total.std()).astype(np.float32)


def vessel_map(rng: np.random.Generator, frame: TextureFrame, *, per_cm2: float, along_y: bool) -> np.ndarray:
    """Vessel coverage in [0, 1], (size, size) float32: smooth random walks, anti-aliased."""
    size = frame.size_px
    texel = frame.mm_per_texel
    area_cm2 = (2.0 * frame.half_extent_mm / 10.0) ** 2
    count = int(rng.poisson(per_cm2 * area_cm2))
    shift = 4  # sub-texel precision of cv2's drawing (1/16 texel)
    canvas = np.zeros((size, size), np.uint8)
    todo = [
        (
            rng.uniform(0, size, 2),
            (math.pi / 2 + rng.normal(0, 0.35)) if along_y else rng.uniform(0, 2 * math.pi),
            rng.uniform(0.025, 0.08),
            rng.uniform(3.0, 12.0),
            0,
        )
        for _ in range(count)
    ]
    while todo:
        start, heading, radius_mm, length_mm, depth = todo.pop()
        step_px = 0.25 / texel
        n = max(2, int(length_mm / 0.25))
        headings = heading + np.cumsum(rng.normal(0.0, 0.06 if along_y else 0.12, n))
        if along_y:  # keep the fold's vessels close to the A–P direction
            headings = math.pi / 2 + 0.35 * np.tanh((headings - math.pi / 2) / 0.35)
        points = start + np.cumsum(step_px * np.stack([np.cos(headings), np.sin(headings)], axis=-1), axis=0)
        thickness = max(1, int(round(2 * radius_mm / texel)))
        cv2.polylines(
            canvas,
            [np.rint(points * (1 << shift)).astype(np.int32)],
            False,
            255,
            thickness,
            cv2.LINE_AA,
            shift,
        )
        if depth < 2 and rng.random() < 0.5:  # a branch from a random point, thinner
            k = int(rng.integers(0, n))
            todo.append(
                (
                    points[k],
                    headings[k] + rng.choice([-1, 1]) * rng.uniform(0.4, 1.0),
                    0.7 * radius_mm,
                    0.6 * length_mm,
                    depth + 1,
                )
            )
    vessels = cv2.GaussianBlur(canvas.astype(np.float32) / 255.0, (0, 0), sigmaX=0.7)
    return np.clip(vessels, 0.0, 1.0)


def albedo_texture(
    rng: np.random.Generator,
    frame: TextureFrame,
    *,
    base: float,
    mottling_contrast: float,
    vessel_contrast: float,
    vessels_per_cm2: float,
    along_y: bool,
) -> np.ndarray:
    """Diffuse albedo in [0, 1], (size, size) float32: ``base`` × mottling × (1 − contrast · vessels)."""
    albedo = np.full((frame.size_px, frame.size_px), base, np.float32)
    if mottling_contrast > 0:
        m = mottling(rng, frame)
        albedo *= np.exp(mottling_contrast * m - 0.5 * mottling_contrast**2)
    if vessel_contrast > 0 and vessels_per_cm2 > 0:
        albedo *= 1.0 - vessel_contrast * vessel_map(rng, frame, per_cm2=vessels_per_cm2, along_y=along_y)
    return np.clip(albedo, 0.0, 1.0)


def relief_texture(rng: np.random.Generator, frame: TextureFrame, *, grain_mm: float = 0.15) -> np.ndarray:
    """Band-passed noise of unit standard deviation and about ``grain_mm`` grain, (size, size) float32."""
    sigma = grain_mm / frame.mm_per_texel
    fine = _blurred_noise(rng, frame.size_px, sigma)
    coarse = cv2.GaussianBlur(fine, (0, 0), sigmaX=4 * sigma, borderType=cv2.BORDER_REFLECT)
    band = fine - coarse
    return (band / band.std()).astype(np.float32)
