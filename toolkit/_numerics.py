"""Small numeric helpers shared by the toolkit's image code (one copy each)."""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "OTSU_BINS", "odd_size", "otsu_threshold"]

#: The median absolute deviation of a normal sample times this is its standard deviation.
MAD_TO_SIGMA = 1.4826

#: Histogram bins of :func:`otsu_threshold`: 128 for every caller. The detector (log dot strengths) and the
#: glottis segmentation (grey levels, their logs, the temporal variation) had their own copies with 128 and
#: 256 bins. With 128 the detector's dots are as they were and the segmentation's masks are too (2 real HLE
#: frames; 4 synthetic glottis videos and 24-frame renders of invivo-hle, invivo-real and invivo-moved, in the
#: auto, frame and video modes: every mask the same). 256 moved the detector's dots on the real frames (DD at
#: half brightness: 203 dots instead of 205). The detection and segmentation tests pass with either.
OTSU_BINS = 128


def odd_size(value: float) -> int:
    """``value`` rounded to an odd window size of at least 3 px (OpenCV's kernels and median filters want
    one)."""
    size = max(3, int(round(value)))
    return size if size % 2 else size + 1


def otsu_threshold(values: np.ndarray, *, bins: int = OTSU_BINS) -> float | None:
    """Otsu's threshold of a 1-D sample (any shape, flattened): the histogram bin edge (``bins`` bins over
    ``[min, max]``) that maximises the between-class variance; values ``>=`` it are the upper class.

    ``None`` for a sample with no two distinct values (empty or constant, or spread over so few floating-point
    steps that ``bins`` bins cannot be told apart): there is no split, and each caller says what that means
    for it.
    """
    values = np.asarray(values).ravel()  # its own dtype: the histogram bins float32 samples as float32
    if values.size == 0:
        return None
    low, high = float(values.min()), float(values.max())
    if not high > low:
        return None
    if values.dtype.kind == "f" and (high - low) / bins <= 4 * np.finfo(values.dtype).eps * max(
        abs(low), abs(high)
    ):
        return None  # the spread is rounding: the bins would be narrower than the dtype can tell apart
    counts, edges = np.histogram(values, bins=bins, range=(low, high))
    centres = 0.5 * (edges[:-1] + edges[1:])
    weight0 = np.cumsum(counts).astype(np.float64)
    weight1 = weight0[-1] - weight0
    sum0 = np.cumsum(counts * centres)
    mean0 = sum0 / np.maximum(weight0, 1)
    mean1 = (sum0[-1] - sum0) / np.maximum(weight1, 1)
    between = weight0 * weight1 * (mean0 - mean1) ** 2
    return float(edges[int(np.argmax(between)) + 1])
