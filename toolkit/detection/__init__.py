"""Laser-dot detection: sub-pixel centres of the laser dots in a frame (arrays in, :class:`Dots` out).

:func:`estimate_dot_spacing_px` is the one estimator of the grid's image period (rig-constrained when a rig
is given); detection, tracking and the evaluation runners all call it (:func:`estimate_video_spacing_px`: the
median over a few frames of a video).

The modules, each importing only those before it: ``_common`` (input checks, the coarse blur), ``lattice``
(the lattice of a set of dots), ``dots`` (the detector at a given spacing, and the follower between frames),
``spacing`` (the estimator, which detects dots at trial spacings), ``detect`` (:func:`detect_dots` and
:func:`detect_dots_video`, which estimate a spacing they are not given).
"""

from ._common import DOT_SPACING_RANGE_PX
from .detect import detect_dots, detect_dots_video
from .dots import (
    Dots,
    FollowedDots,
    detect_dots_to_follow,
    dot_snr_map,
    follow_dots,
    follow_dots_batch,
    with_dots_gone_since,
)
from .spacing import (
    DEFAULT_DEPTH_RANGE_MM,
    estimate_dot_spacing_px,
    estimate_video_spacing_px,
    rig_spacing_range_px,
)

__all__ = [
    "Dots",
    "FollowedDots",
    "detect_dots",
    "detect_dots_to_follow",
    "detect_dots_video",
    "follow_dots",
    "follow_dots_batch",
    "with_dots_gone_since",
    "dot_snr_map",
    "estimate_dot_spacing_px",
    "estimate_video_spacing_px",
    "rig_spacing_range_px",
    "DEFAULT_DEPTH_RANGE_MM",
    "DOT_SPACING_RANGE_PX",
]
