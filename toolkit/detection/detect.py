"""The detector's entry points: :func:`detect_dots` (a frame) and :func:`detect_dots_video` (a video) take the
dot spacing where it is known and estimate it (:mod:`.spacing`) where it is not, then detect at it
(:mod:`.dots`).

They sit above both modules because the estimator itself detects dots (at trial spacings, with
:func:`~vocalgrid.toolkit.detection.dots.detect_dots_at_spacing`): the detector never imports the estimator.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence

import numpy as np

from ._common import as_frame, as_mask, check_iterations, check_spacing_px
from .dots import Dots, FollowedDots, detect_dots_at_spacing, detect_dots_to_follow, dots_in_mask, follow_dots
from .spacing import estimate_dot_spacing_px, estimate_video_spacing_px

__all__ = ["detect_dots", "detect_dots_video"]

logger = logging.getLogger(__name__)


def detect_dots(
    frame: np.ndarray,
    *,
    roi_mask: np.ndarray | None = None,
    exclude_mask: np.ndarray | None = None,
    spacing_px: float | None = None,
    dot_sigma_px: float | None = None,
    min_snr: float = 4.0,
    adaptive_threshold: bool = True,
    max_ring_ratio: float = 0.5,
    max_elongation: float = 2.0,
    centroid_iterations: int = 3,
    max_brightness_ratio: float = 6.0,
    lattice_support: bool = True,
) -> Dots:
    """Detect laser dots and their sub-pixel centres in one frame.

    Parameters
    ----------
    frame : (H, W) array
        Monochrome frame (any numeric type; e.g. uint8 grey levels), ``frame[row, col]``.
    roi_mask : (H, W) bool array, optional
        Keep only dots whose maximum lies inside this region (e.g. the vocal-fold region).
    exclude_mask : (H, W) bool array, optional
        Reject dots whose maximum lies inside this region (e.g. the glottis of this frame).
    spacing_px : float, optional
        Expected distance between neighbouring dots (px), e.g. ``rig.footprint(z).spacing_x_px``, in
        :data:`~vocalgrid.toolkit.detection.DOT_SPACING_RANGE_PX` (3 … 512 px); estimated from the frame
        (:func:`~vocalgrid.toolkit.detection.estimate_dot_spacing_px`) when omitted.
    dot_sigma_px : float, optional
        Gaussian scale of one dot (px); default ``0.12 · spacing_px``
        (:data:`~vocalgrid.toolkit.detection.dots.DOT_SIGMA_SHARE`).
    min_snr : float
        Least band-passed response, in units of the local robust band-passed noise level (estimated over a
        few spacings, so textured bright mucosa needs a stronger dot than a smooth dark region).
    adaptive_threshold : bool
        Also require the response to exceed Otsu's threshold between weak and strong maxima (on the log
        response), which separates the dot population from texture and speckle maxima.
    max_ring_ratio : float
        Reject blobs whose mean background-subtracted intensity on a ring of radius ``0.4 · spacing_px``
        exceeds this fraction of their centre's (a dot has faded there; a specular highlight has not).
    max_elongation : float
        Reject maxima whose principal curvatures (Hessian of the smoothed frame) differ by more than this
        squared: bright lines such as highlights along a fold edge curve down across, hardly along.
    centroid_iterations : int
        Iterations of the re-centred intensity centroid (1 … 100).
    max_brightness_ratio : float
        Reject maxima whose band-passed response exceeds this multiple of the median dot's (specular
        highlights); saturated maxima are rejected too when the typical dot is well below saturation.
    lattice_support : bool
        Also keep the maxima below Otsu's threshold that sit on the lattice of the dots above it (two of
        their four lattice neighbours are dots, grown from the strong dots): the faint dots of real frames,
        which share the weak population with the texture. On realistic renders it finds over half as many
        true dots again, at a higher precision (see ``BENCHMARKS.md``).

    Returns
    -------
    Dots
        Dot centres ``uv_px`` (M, 2), ``peak`` and ``score`` (M,), sorted by row then column of the maximum.

    Raises
    ------
    ValueError
        If the frame is not a finite 2-D array or is larger than
        :data:`~vocalgrid.toolkit.geometry.FRAME_PIXELS_MAX` (4096 × 4096 px), a mask has the wrong shape or
        an option is out of range (refused before any work, naming the option and its range).

    Examples
    --------
    One Gaussian dot, found at its sub-pixel centre (column, row):

    >>> import numpy as np
    >>> import vocalgrid as vg
    >>> rows, cols = np.mgrid[0:64, 0:64]
    >>> frame = 255 * np.exp(-((cols - 20.3) ** 2 + (rows - 30.6) ** 2) / (2 * 1.5**2))
    >>> dots = vg.detect_dots(frame, spacing_px=10.0)
    >>> np.round(dots.uv_px, 2)
    array([[20.3, 30.6]])

    A 5 × 4 lattice of dots 12 px apart on a noisy background, the spacing estimated from the frame:

    >>> centres = [(10.0 + 12 * i + 0.25, 8.0 + 12 * j + 0.5) for j in range(4) for i in range(5)]
    >>> frame = 30 + np.random.default_rng(0).normal(0.0, 2.0, (64, 64))
    >>> frame += sum(150 * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * 1.4**2)) for u, v in centres)
    >>> len(vg.detect_dots(frame).uv_px)
    20
    """
    if spacing_px is None:
        # the options and the frame are refused before the estimate's work, as with a given spacing
        check_iterations(centroid_iterations, "centroid_iterations")
        image = as_frame(frame)
        roi = as_mask(roi_mask, image.shape, "roi_mask")
        as_mask(exclude_mask, image.shape, "exclude_mask")
        spacing_px = estimate_dot_spacing_px(image, roi_mask=roi)
        if not math.isfinite(spacing_px):
            logger.info("no periodic dot pattern found in the frame; no dots")
            return Dots.empty()
    return detect_dots_at_spacing(
        frame,
        spacing_px=spacing_px,
        roi_mask=roi_mask,
        exclude_mask=exclude_mask,
        dot_sigma_px=dot_sigma_px,
        min_snr=min_snr,
        adaptive_threshold=adaptive_threshold,
        max_ring_ratio=max_ring_ratio,
        max_elongation=max_elongation,
        centroid_iterations=centroid_iterations,
        max_brightness_ratio=max_brightness_ratio,
        lattice_support=lattice_support,
    )


def detect_dots_video(
    frames: np.ndarray | Sequence[np.ndarray],
    *,
    roi_mask: np.ndarray | None = None,
    exclude_masks: np.ndarray | None = None,
    spacing_px: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    keyframe_every: int = 1,
    **options: object,
) -> list[Dots]:
    """:func:`detect_dots` on every frame of a video, or on every ``keyframe_every``-th with the dots followed
    between (:func:`~vocalgrid.toolkit.detection.follow_dots`).

    Parameters
    ----------
    frames : (F, H, W) array or sequence of (H, W) arrays
        The video.
    roi_mask : (H, W) bool array, optional
        Region of interest shared by all frames.
    exclude_masks : (F, H, W) bool array, optional
        Per-frame regions to reject (e.g. the glottis masks of a :class:`GlottisSegmentation`).
    spacing_px : float, optional
        Dot spacing; estimated once from the brightest-response frame among a few when omitted, so all frames
        use the same scale.
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.
    keyframe_every : int
        1: a full detection of every frame. K > 1: of frames 0, K, 2K, …, the frames between following the
        dots (as the labelling pipeline does; ``roi_mask`` and ``exclude_masks`` then select among the
        followed dots, by their centres, instead of among the maxima).
    **options
        Passed to :func:`detect_dots` (and, for ``dot_sigma_px`` / ``min_snr``, to
        :func:`~vocalgrid.toolkit.detection.follow_dots`).

    Returns
    -------
    list of Dots
        One entry per frame.
    """
    n_frames = len(frames)
    if exclude_masks is not None and len(exclude_masks) != n_frames:
        raise ValueError(f"exclude_masks must hold one mask per frame ({n_frames}), got {len(exclude_masks)}")
    if spacing_px is not None:
        spacing_px = check_spacing_px(spacing_px)
    if spacing_px is None and n_frames:
        spacing_px = estimate_video_spacing_px(frames, roi_mask=roi_mask)
        if not math.isfinite(spacing_px):
            logger.info("no periodic dot pattern found in the video; no dots")
            return [Dots.empty() for _ in range(n_frames)]
    if keyframe_every < 1:
        raise ValueError(f"keyframe_every must be at least 1, got {keyframe_every}")
    result = []
    followed: FollowedDots | None = None
    key: FollowedDots | None = None
    follow_options = {name: options[name] for name in ("dot_sigma_px", "min_snr") if name in options}
    for f in range(n_frames):
        exclude = None if exclude_masks is None else exclude_masks[f]
        if keyframe_every == 1:
            dots = detect_dots(
                frames[f], roi_mask=roi_mask, exclude_mask=exclude, spacing_px=spacing_px, **options
            )  # type: ignore[arg-type]
        else:
            if f % keyframe_every == 0 or followed is None:
                followed = key = detect_dots_to_follow(
                    frames[f], spacing_px=spacing_px, earlier=key, **options
                )
            else:
                followed = follow_dots(frames[f], followed, spacing_px=spacing_px,
                                       **follow_options)  # type: ignore[arg-type]
            dots = _inside_masks(followed.dots, roi_mask, exclude)
        result.append(dots)
        if progress is not None:
            progress(f + 1, n_frames)
    return result


def _inside_masks(dots: Dots, roi_mask: np.ndarray | None, exclude_mask: np.ndarray | None) -> Dots:
    """The dots whose rounded centre lies inside ``roi_mask`` and outside ``exclude_mask`` (either
    optional)."""
    if not len(dots) or (roi_mask is None and exclude_mask is None):
        return dots
    keep = np.ones(len(dots), bool)
    if roi_mask is not None:
        keep &= dots_in_mask(dots, roi_mask)
    if exclude_mask is not None:
        keep &= ~dots_in_mask(dots, exclude_mask)
    return dots.subset(keep)
