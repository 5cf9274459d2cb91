"""Glottis segmentation of a single endoscopic frame (BAGLS-like: no laser needed), without learned weights.

The glottis is the dark, elongated gap between the two bright vocal folds. In one frame nothing moves, so
the method relies on what the gap looks like:

1. **Grey levels.** Colour frames (RGB) become luma; integer types other than uint8 are scaled to 0–255.
2. **Field of view.** The endoscope's round image lies on black; pixels outside the (convex, slightly
   eroded) bright field are never glottis, and its black rim does not count as a dark gap.
3. **Clean-up.** A grey-scale opening with a 5 px disc removes small bright specks (laser dots, specular
   glints) without changing dark structures; a 3 × 3 median removes salt noise.
4. **Relative darkness.** A grey-scale closing with a disc wider than the gap (``closing_px``) fills in
   narrow dark structures and so estimates the fold level around every pixel; ``rel = (fold − I) / fold`` is
   0 on tissue and near 1 in the black trachea seen through an open glottis, independent of exposure.
5. **Candidates and shape prior.** Connected regions of ``rel > candidate_level`` whose 90th-percentile
   ``rel`` reaches ``seed_level`` and that are at least twice as long as wide are scored by ``darkness³ ·
   √area · elongation`` (elongation capped at 8) times Gaussian priors on the distance from the field-of-view
   centre and on the angle of the long axis to the expected direction (vertical in the usual portrait frames).
   The best one is the glottis; smaller candidates lying on its long axis (the folds touching between two
   openings) join it.
6. **Adaptive boundary.** Per image, the gap's dark level (10th percentile inside) and the fold level
   around it (median of a ring) set the threshold ``dark + boundary_fraction · (fold − dark)``; the mask is
   the pixels below it near the candidate and connected to it.

A frame with no candidate dark enough (closed glottis, the folds touching along their length) gives an empty
mask and ``found = False``.

The parameters were chosen on a sample of 50 public BAGLS frames by two-fold cross-validation over a small
grid (not fitted per file); the defaults are the ones most often chosen.

Pixels follow ``docs/conventions.md``: masks are ``mask[row, col]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from vocalgrid.toolkit.checks import check_frame_size

__all__ = ["FrameSegmentation", "segment_glottis_frame", "to_grey", "field_of_view"]

#: Opening that removes laser dots and small glints (px, disc diameter).
SPECK_PX = 5
#: Largest disc of the morphology (``closing_px``, ``margin_px``, the laser method's ``spacing_px``) in px: a
#: larger one is refused before any work (its structuring element alone would grow with its square).
DISC_PX_MAX = 1024.0


def check_size_px(name: str, value: object, low: float, *, low_open: bool = False) -> float:
    """``value`` as a float, or ``ValueError`` naming ``name`` and the sane range ``low``
    … :data:`DISC_PX_MAX` px."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if ok:
        number = float(value)  # type: ignore[arg-type]
        ok = math.isfinite(number) and (number > low if low_open else number >= low) and number <= DISC_PX_MAX
    if not ok:
        raise ValueError(
            f"{name} = {value!r} is outside the sane range {'above ' if low_open else ''}{low:g} … "
            f"{DISC_PX_MAX:g} px"
        )
    return number


@dataclass(frozen=True)
class FrameSegmentation:
    """Glottis segmentation of one frame of H × W pixels.

    Attributes
    ----------
    mask : (H, W) bool array
        Glottis pixels (empty when the glottis is closed or not found).
    found : bool
        Whether a glottis was found (``mask.any()``).
    area_px : int
        Glottis pixels.
    darkness : float
        90th percentile of the relative darkness ``(fold − I) / fold`` inside the chosen candidate (0–1;
        0 when nothing was found): how black the gap is against the folds around it.
    threshold : float
        Grey level (0–255 scale) of the mask boundary; NaN when nothing was found.
    field_of_view : (H, W) bool array
        The endoscope's bright field the glottis was searched in.
    """

    mask: np.ndarray
    found: bool
    area_px: int
    darkness: float
    threshold: float
    field_of_view: np.ndarray

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask, dtype=bool)
        if mask.ndim != 2:
            raise ValueError(f"FrameSegmentation.mask must be (H, W), got shape {mask.shape}")
        fov = np.asarray(self.field_of_view, dtype=bool)
        if fov.shape != mask.shape:
            raise ValueError(f"FrameSegmentation.field_of_view must have shape {mask.shape}, got {fov.shape}")
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "field_of_view", fov)
        object.__setattr__(self, "found", bool(self.found))
        object.__setattr__(self, "area_px", int(self.area_px))
        object.__setattr__(self, "darkness", float(self.darkness))
        object.__setattr__(self, "threshold", float(self.threshold))


def _disc(diameter: float) -> np.ndarray:
    size = max(3, int(round(diameter)))
    size += 1 - size % 2
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def to_grey(image: np.ndarray) -> np.ndarray:
    """An image as float32 grey levels on a 0–255 scale.

    ``(H, W)`` stays grey; ``(H, W, 3)`` is taken as RGB and turned into luma (0.299 R + 0.587 G + 0.114 B);
    ``(H, W, 4)`` drops alpha; ``(H, W, 1)`` is grey. uint8 is kept, other integer types are scaled by their
    maximum (uint16: / 257), floats whose maximum is at most 1 are multiplied by 255.

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array
        ``image[row, col]`` grey or ``image[row, col, :]`` RGB(A), any integer or float type; H, W ≥ 8.

    Returns
    -------
    (H, W) float32 array
        Grey levels ``grey[row, col]`` on a 0–255 scale (floats above 1 are kept as they are).

    Raises
    ------
    ValueError
        For other shapes, non-numeric or non-finite values, or an image over the frame size limit
        (:data:`vocalgrid.toolkit.geometry.FRAME_PIXELS_MAX`).
    """
    array = np.asarray(image)
    if array.ndim in (2, 3):
        check_frame_size(array.shape, "image")  # before any conversion
    if array.ndim == 3 and array.shape[2] in (1, 3, 4):
        if array.shape[2] == 1:
            array = array[:, :, 0]
        else:
            weights = np.array([0.299, 0.587, 0.114])
            array = (
                array[:, :, :3].astype(np.float64) @ weights
                if array.dtype != np.uint8
                else cv2.cvtColor(np.ascontiguousarray(array[:, :, :3]), cv2.COLOR_RGB2GRAY)
            )
    if array.ndim != 2 or min(array.shape) < 8:
        raise ValueError(
            f"image must be (H, W) grey or (H, W, 3) RGB with H, W >= 8, got shape {np.shape(image)}"
        )
    dtype = np.asarray(image).dtype
    if dtype == np.bool_ or not np.issubdtype(dtype, np.number):
        raise ValueError(f"image must hold numbers, got dtype {dtype}")
    if dtype == np.uint8:
        return array.astype(np.float32)
    grey = array.astype(np.float32)
    if not np.all(np.isfinite(grey)):
        raise ValueError("image must be finite (no NaN or infinity)")
    if np.issubdtype(dtype, np.integer):
        grey *= 255.0 / float(np.iinfo(dtype).max)
    elif grey.size and float(grey.max()) <= 1.0:
        grey *= 255.0
    return grey


def field_of_view(grey: np.ndarray, *, erode_px: int = 15) -> np.ndarray:
    """The endoscope's bright field: the largest bright region (above a quarter of the 90th-percentile level,
    at least 8 grey levels), as its convex hull, eroded with a disc ``erode_px`` wide (the image border
    counts as outside). All True for an image with no bright pixel (e.g. black: nowhere above 8 grey levels
    after a σ = 3 px Gaussian blur); a uniformly bright image gives the frame less its eroded rim.

    Parameters
    ----------
    grey : (H, W) array
        Grey levels ``grey[row, col]`` on a 0–255 scale (e.g. :func:`to_grey`).
    erode_px : int
        Diameter (px) of the disc the hull is eroded with (rounded to an odd size of at least 3), so about
        ``erode_px / 2`` px are taken off its edge; 0 or less: no erosion.

    Returns
    -------
    (H, W) bool array
        ``fov[row, col]``: True inside the field of view.
    """
    grey = np.asarray(grey, dtype=np.float32)
    blur = cv2.GaussianBlur(grey, (0, 0), 3)
    level = max(8.0, 0.25 * float(np.percentile(blur, 90)))
    bright = (blur > level).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
    if count <= 1:
        return np.ones(grey.shape, bool)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours(
        (labels == largest).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    hull = cv2.convexHull(max(contours, key=cv2.contourArea))
    fov = np.zeros(grey.shape, np.uint8)
    cv2.fillPoly(fov, [hull], 1)
    if erode_px > 0:
        fov = cv2.erode(fov, _disc(erode_px), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return fov.astype(bool)


def relative_darkness(grey: np.ndarray, *, closing_px: float = 21.0) -> tuple[np.ndarray, np.ndarray]:
    """The cleaned frame (opening + median) and its relative darkness ``(fold − I) / fold`` against the
    fold level (grey closing with a ``closing_px`` disc, lightly blurred), both float32 (H, W)."""
    clean = cv2.morphologyEx(np.asarray(grey, dtype=np.float32), cv2.MORPH_OPEN, _disc(SPECK_PX))
    clean = cv2.medianBlur(clean, 3)
    fold = cv2.GaussianBlur(cv2.morphologyEx(clean, cv2.MORPH_CLOSE, _disc(closing_px)), (0, 0), 2)
    rel = np.clip(fold - clean, 0, None) / np.maximum(fold, 10.0)
    return clean, rel


def _axis(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float, np.ndarray, float, float]:
    """Centroid (x, y), unit long axis (x, y), and the long / short axis lengths (4 σ) of a pixel set."""
    x, y = cols.astype(float), rows.astype(float)
    mx, my = x.mean(), y.mean()
    if x.size < 3:
        return mx, my, np.array([0.0, 1.0]), 1.0, 1.0
    cov = np.cov(np.vstack([x - mx, y - my]))
    values, vectors = np.linalg.eigh(cov)
    return mx, my, vectors[:, 1], 4.0 * math.sqrt(max(values[1], 1e-6)), 4.0 * math.sqrt(max(values[0], 0.25))


def segment_glottis_frame(
    image: np.ndarray,
    *,
    closing_px: float = 21.0,
    candidate_level: float = 0.35,
    seed_level: float = 0.5,
    boundary_fraction: float = 0.3,
    min_area_px: int = 15,
    min_elongation: float = 2.0,
    expected_angle_deg: float = 0.0,
    angle_sigma_deg: float = 40.0,
    centre_sigma: float = 0.6,
    roi_mask: np.ndarray | None = None,
) -> FrameSegmentation:
    """Segment the glottis in one frame.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) array
        Grey or RGB frame (uint8, uint16 or float; see :func:`to_grey`). Laser dots may be present.
    closing_px : float
        Diameter (px) of the closing that estimates the fold level; wider than the widest gap expected
        (3 … :data:`DISC_PX_MAX` px).
    candidate_level, seed_level : float
        Relative darkness of candidate pixels, and the 90th percentile a candidate must reach (0–1).
    boundary_fraction : float
        Mask boundary between the gap's dark level (0) and the fold level around it (1).
    min_area_px : int
        Candidates smaller than this are ignored.
    min_elongation : float
        Candidates whose long axis is shorter than this many times their short axis (round dark blobs:
        shadows, a sinus) are ignored; the glottis is a slit even when barely open.
    expected_angle_deg, angle_sigma_deg : float
        Expected direction of the glottis' long axis (degrees from the image's vertical, positive towards
        +x at the bottom) and the width of that prior. ``angle_sigma_deg = inf`` switches it off.
    centre_sigma : float
        Width of the position prior, in radii of the field of view, around its centre (``inf``: off).
    roi_mask : (H, W) bool array, optional
        Search only here (e.g. where a video varies), within the field of view.

    Returns
    -------
    FrameSegmentation

    Raises
    ------
    ValueError
        For a malformed image, a mask of the wrong shape, or parameters out of range.
    """
    closing_px = check_size_px("closing_px", closing_px, 3.0)
    grey = to_grey(image)
    height, width = grey.shape
    if not (
        closing_px >= 3
        and 0 < candidate_level <= seed_level < 1
        and 0 < boundary_fraction < 1
        and min_area_px >= 1
    ):
        raise ValueError(
            "need closing_px >= 3, 0 < candidate_level <= seed_level < 1, 0 < boundary_fraction < 1 and "
            f"min_area_px >= 1, got {closing_px}, {candidate_level}, {seed_level}, {boundary_fraction}, "
            f"{min_area_px}"
        )
    fov = field_of_view(grey)
    if roi_mask is not None:
        roi = np.asarray(roi_mask, dtype=bool)
        if roi.shape != grey.shape:
            raise ValueError(f"roi_mask must have shape {grey.shape}, got {roi.shape}")
        search = fov & roi
    else:
        search = fov
    empty = FrameSegmentation(
        mask=np.zeros(grey.shape, bool),
        found=False,
        area_px=0,
        darkness=0.0,
        threshold=math.nan,
        field_of_view=fov,
    )
    if not search.any():
        return empty
    clean, rel = relative_darkness(grey, closing_px=closing_px)
    rel = np.where(search, rel, 0.0).astype(np.float32)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(
        (rel > candidate_level).astype(np.uint8), connectivity=8
    )
    rows_fov, cols_fov = np.nonzero(fov)
    centre_x, centre_y = cols_fov.mean(), rows_fov.mean()
    radius = math.sqrt(rows_fov.size / math.pi)
    expected = math.radians(expected_angle_deg)
    expected_axis = np.array([math.sin(expected), math.cos(expected)])
    best, best_score, best_darkness = 0, 0.0, 0.0
    pixels: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    boxes = stats[:, :4]
    for k in range(1, count):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area < min(5, min_area_px):
            continue
        x0, y0, w, h = boxes[k]
        sub_rows, sub_cols = np.nonzero(labels[y0 : y0 + h, x0 : x0 + w] == k)
        rows, cols = sub_rows + y0, sub_cols + x0
        pixels[k] = (rows, cols)
        if area < min_area_px:
            continue
        darkness = float(np.percentile(rel[rows, cols], 90))
        if darkness < seed_level:
            continue
        mx, my, axis, major, minor = _axis(rows, cols)
        if major < min_elongation * minor:
            continue
        angle = math.degrees(math.acos(min(1.0, abs(float(axis @ expected_axis)))))
        distance = math.hypot(mx - centre_x, my - centre_y) / max(radius, 1.0)
        score = darkness**3 * math.sqrt(area) * min(major / minor, 8.0)
        score *= math.exp(-((distance / centre_sigma) ** 2)) * math.exp(-((angle / angle_sigma_deg) ** 2))
        if score > best_score:
            best, best_score, best_darkness = k, score, darkness
    if best == 0:
        return empty
    rows, cols = pixels[best]
    chosen = np.zeros(grey.shape, bool)
    chosen[rows, cols] = True
    # Fragments of the same slit: candidates on the chosen one's long axis, within a gap of its half length.
    mx, my, axis, major, _ = _axis(rows, cols)
    for k, (k_rows, k_cols) in pixels.items():
        if k == best or k_rows.size < 5:
            continue
        dx, dy = k_cols - mx, k_rows - my
        along = dx * axis[0] + dy * axis[1]
        across = np.abs(-dx * axis[1] + dy * axis[0])
        if np.median(across) < 4.0 and np.min(np.abs(along)) < major / 2 + 40.0:
            chosen[k_rows, k_cols] = True
    chosen_u8 = chosen.astype(np.uint8)
    ring = cv2.dilate(chosen_u8, _disc(15)).astype(bool) & ~cv2.dilate(chosen_u8, _disc(5)).astype(bool) & fov
    fold_level = float(np.median(clean[ring])) if ring.any() else float(np.median(clean[chosen]))
    dark_level = float(np.percentile(clean[chosen], 10))
    threshold = dark_level + boundary_fraction * (fold_level - dark_level)
    near = cv2.dilate(chosen_u8, _disc(7)).astype(bool) & search
    below = (clean < threshold) & near
    _, below_labels = cv2.connectedComponents(below.astype(np.uint8), connectivity=8)
    keep = np.unique(below_labels[chosen & below])
    mask = np.isin(below_labels, keep[keep > 0])
    if not mask.any():
        return FrameSegmentation(
            mask=mask, found=False, area_px=0, darkness=best_darkness, threshold=threshold, field_of_view=fov
        )
    return FrameSegmentation(
        mask=mask,
        found=True,
        area_px=int(mask.sum()),
        darkness=best_darkness,
        threshold=threshold,
        field_of_view=fov,
    )
