"""Pictures people would rather look at than read: overlays of the laser grid on frames."""

from .overlays import draw_dots_overlay, draw_grid_overlay, label_colours

__all__ = ["draw_grid_overlay", "draw_dots_overlay", "label_colours"]
