"""Glottis segmentation without learned weights: region of interest, per-frame glottis masks, glottal area
waveform, midline and the most-closed frame."""

from .glottis import GlottisSegmentation, dark_threshold, glottal_midline, glottis_roi, segment_glottis

__all__ = ["GlottisSegmentation", "segment_glottis", "glottis_roi", "glottal_midline", "dark_threshold"]
