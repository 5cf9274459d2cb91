"""What the dot detector (:mod:`.dots`), the spacing estimator (:mod:`.spacing`) and the entry points that
estimate a missing spacing (:mod:`.detect`) share: the checks of their inputs (frame, masks, spacing,
iteration counts), refused before any work, and the coarse Gaussian blur of smooth backgrounds.

It imports nothing of the detection package, so the modules above it import it without a cycle.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vocalgrid.toolkit.checks import as_grey_frame, check_frame_size

__all__ = [
    "DOT_SPACING_RANGE_PX",
    "ITERATIONS_MAX",
    "as_frame",
    "as_mask",
    "check_frame_size",
    "check_iterations",
    "check_spacing_px",
    "coarse_blur",
]

#: Sane distances between neighbouring laser dots (px), where one is given (``spacing_px``, the ends of
#: ``spacing_range_px``): 3 … 512 px (the HLE rig's are 6–12 px in 256 × 512 frames). A value outside is
#: refused before any work: the filters and windows grow with the spacing (10⁵ px would ask for a 27 GiB
#: array).
DOT_SPACING_RANGE_PX = (3.0, 512.0)

#: Most iterations of a centroid (``centroid_iterations``, ``iterations``): they converge in a handful.
ITERATIONS_MAX = 100


def check_spacing_px(value: object, name: str = "spacing_px") -> float:
    """``value`` as a float, or ``ValueError`` naming ``name`` unless it lies
    in :data:`DOT_SPACING_RANGE_PX`."""
    low, high = DOT_SPACING_RANGE_PX
    try:
        spacing = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a number of px in the sane range {low:g} … {high:g}, got {value!r}"
        ) from None
    if not (math.isfinite(spacing) and low <= spacing <= high):
        raise ValueError(
            f"{name} = {value!r} is outside the sane range {low:g} … {high:g} px (the distance between "
            "neighbouring laser dots)"
        )
    return spacing


def check_iterations(value: object, name: str) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is an integer 1 … :data:`ITERATIONS_MAX`."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or not 1 <= value <= ITERATIONS_MAX
    ):
        raise ValueError(f"{name} must be an integer in the sane range 1 … {ITERATIONS_MAX}, got {value!r}")


def as_frame(frame: np.ndarray) -> np.ndarray:
    """The detector's frame as float32, or ``ValueError``: a monochrome, finite (H, W) array of numbers, H, W
    ≥ 3, within the size limit (:func:`check_frame_size`) and of grey levels that do not wrap (no int8).

    :func:`vocalgrid.toolkit.checks.as_grey_frame` with colour refused and sides of at least 3 px.
    """
    return as_grey_frame(frame, colour="refuse", min_side_px=3)


def as_mask(mask: np.ndarray | None, shape: tuple[int, int], name: str) -> np.ndarray | None:
    """``mask`` as a bool array of the frame's ``shape`` (None stays None), or ``ValueError`` naming
    ``name``."""
    if mask is None:
        return None
    array = np.asarray(mask)
    if array.shape != shape:
        raise ValueError(f"{name} must have the frame's shape {shape}, got {array.shape}")
    return array.astype(bool)


def coarse_blur(image: np.ndarray, sigma_px: float, factor: int) -> np.ndarray:
    """``image`` (float32) blurred by a Gaussian of ``sigma_px``, computed at ``1 / factor`` of the resolution
    (an area reduction, a blur with the reduction's own spread taken off, a bilinear enlargement with the
    reduced pixels at the centres of the pixels they average); ``factor`` 1 is the plain blur. For smooth
    backgrounds: the detector's (see :func:`vocalgrid.toolkit.detection.dots._coarse_background`) and the
    shading under the lattice in :mod:`.spacing`."""
    height, width = image.shape
    if factor == 1:
        return cv2.GaussianBlur(image, (0, 0), sigma_px)
    small_w, small_h = -(-width // factor), -(-height // factor)
    padded = image
    if (small_h * factor, small_w * factor) != (height, width):
        padded = cv2.copyMakeBorder(
            image, 0, small_h * factor - height, 0, small_w * factor - width, cv2.BORDER_REPLICATE
        )
    small = cv2.resize(padded, (small_w, small_h), interpolation=cv2.INTER_AREA)
    # the area reduction is a box of `factor` pixels: variance factor²/12 of the wanted σ² is already there
    residual = math.sqrt(max(sigma_px**2 - factor**2 / 12.0, 0.25)) / factor
    small = cv2.GaussianBlur(small, (0, 0), residual)
    # reduced pixel k sits at full-resolution k·f + (f − 1)/2, the centre of the f pixels it averages
    return cv2.resize(small, (small_w * factor, small_h * factor), interpolation=cv2.INTER_LINEAR)[
        :height, :width
    ]
