"""Pictures people would rather look at than read: overlays of the laser grid on frames."""

from .overlays import draw_grid_overlay

__all__ = ["draw_grid_overlay"]
