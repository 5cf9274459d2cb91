"""Glottis segmentation without learned weights: single frames (BAGLS-like), high-speed videos (OpenHSV-like)
and laser-grid videos; region of interest, per-frame glottis masks, glottal area waveform, midline and the
most-closed frame."""

from .frame import FrameSegmentation, field_of_view, segment_glottis_frame, to_grey
from .glottis import (
    SEGMENTATION_MODES,
    GlottisSegmentation,
    dark_threshold,
    glottal_midline,
    glottis_roi,
    segment_glottis,
)
from .video import segment_glottis_video

__all__ = [
    "GlottisSegmentation",
    "FrameSegmentation",
    "SEGMENTATION_MODES",
    "segment_glottis",
    "segment_glottis_frame",
    "segment_glottis_video",
    "glottis_roi",
    "glottal_midline",
    "dark_threshold",
    "field_of_view",
    "to_grey",
]
