"""Small numeric helpers shared by the toolkit's image code (one copy each)."""

from __future__ import annotations

__all__ = ["MAD_TO_SIGMA", "odd_size"]

#: The median absolute deviation of a normal sample times this is its standard deviation.
MAD_TO_SIGMA = 1.4826


def odd_size(value: float) -> int:
    """``value`` rounded to an odd window size of at least 3 px (OpenCV's kernels and median filters want one)."""
    size = max(3, int(round(value)))
    return size if size % 2 else size + 1
