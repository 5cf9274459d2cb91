"""Glottis masks ↔ polygons: the outline of a mask and the mask of a polygon (pixel-centre exact)."""

from __future__ import annotations

import cv2
import numpy as np

from .glottis import glottal_midline

__all__ = ["glottis_outline", "glottis_outline_and_midline", "rasterise_polygon"]


def glottis_outline(glottis: np.ndarray) -> np.ndarray:
    """(V, 2) outline polygon (x, y) px of the largest region of a boolean mask; (0, 2) when empty.

    Parameters
    ----------
    glottis : (H, W) bool array
        Glottis mask ``mask[row, col]``.

    Returns
    -------
    (V, 2) float array
        Vertices ``(x, y) = (column, row)`` px of the outer boundary of the region with the largest contour
        area (8-connected, external contour only, straight runs reduced to their end points), through the
        centres of its boundary pixels; (0, 2) for an empty mask.
    """
    mask = np.asarray(glottis, dtype=np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 2))
    return max(contours, key=cv2.contourArea)[:, 0, :].astype(float)


def glottis_outline_and_midline(glottis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outline polygon of the largest glottis region and its least-squares midline, in (x, y) px.

    The midline is :func:`glottal_midline` (the line ``x = m·y + c`` between the region's lowest and highest
    rows, the HLE / Vocal3D definition): NaN endpoints and an empty outline for a closed glottis.

    Parameters
    ----------
    glottis : (H, W) bool array
        Glottis mask ``mask[row, col]``.

    Returns
    -------
    outline : (V, 2) float array
        :func:`glottis_outline`: ``(x, y)`` px vertices of the largest region; (0, 2) when empty.
    midline : (2, 2) float array
        ``[[x_top, y_top], [x_bottom, y_bottom]]`` px, fitted to all glottis pixels of the mask (not only
        the largest region); NaN when the mask is empty or spans a single row.
    """
    outline = glottis_outline(glottis)
    if not len(outline):
        return outline, np.full((2, 2), np.nan)
    return outline, glottal_midline(np.asarray(glottis, dtype=bool))


def rasterise_polygon(outline_px: np.ndarray, image_shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of the pixels whose centres lie inside or on a polygon given as (V, 2) (x, y) px.

    Fewer than three vertices give the pixels on the points / segment (an empty outline an empty mask).

    Parameters
    ----------
    outline_px : (V, 2) float array
        Polygon vertices ``(x, y) = (column, row)`` px, pixel centres at whole numbers (rounded to 1/256 px).
    image_shape : (H, W)
        Size of the mask.

    Returns
    -------
    (H, W) bool array
        ``mask[row, col]``: True for the pixels filled by the polygon or on its (closed) boundary.
    """
    mask = np.zeros(image_shape, np.uint8)
    outline = np.asarray(outline_px, dtype=float).reshape(-1, 2)
    if not len(outline):
        return mask.astype(bool)
    shift = 8
    points = np.round(outline * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(mask, [points], 1, lineType=cv2.LINE_8, shift=shift)
    cv2.polylines(mask, [points], True, 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)
