"""Laser-dot detection: sub-pixel centres of the laser dots in a frame (arrays in, :class:`Dots` out)."""

from .dots import Dots, detect_dots, detect_dots_video, estimate_dot_spacing_px

__all__ = ["Dots", "detect_dots", "detect_dots_video", "estimate_dot_spacing_px"]
