"""Realism statistics of laser-grid frames: how a frame's laser dots, grey levels, highlights and glottis
look, measured the same way on real recordings and on simulated frames (arrays in, numbers out).

The dot figures follow one recipe (the one the project's real-vs-simulated comparison was made with):

- ``bg`` = 9 × 9 median filter of the frame, ``hp = frame − bg`` (the high-passed frame);
- for each dot (real frames: detections; simulated frames: the true visible dots), rounded to the nearest
  pixel: ``peak`` = max of ``hp`` in the 3 × 3 pixels around the centre; **contrast** = ``peak ÷ bg`` at the
  centre (dots on an unlit background, ``bg ≤ 0``, are left out of it);
- **noise** = 1.4826 × median absolute deviation of ``hp`` over the whole frame;
  **peak ÷ noise** = median peak ÷ noise;
- **σ** = √(second moment ÷ 2) of ``max(hp, 0)`` in the 5 × 5 window around the dot (the central second
  moment about the window's intensity centroid, summed over both axes: 2σ² for a round Gaussian);
- every figure is the median over the frame's dots.

Also: the median nearest-neighbour distance between the dots, the grey-level histogram of the lit part
of the frame (pixels with ``bg ≥ lit_level``), the density of specular highlights (connected blobs of
pixels at least ``highlight_above_bg`` grey levels above the local background, per 10 000 lit pixels)
and, when a glottis mask is given, the glottis's length ÷ width (axes of the moment ellipse of its largest
connected part).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from vocalgrid.toolkit.checks import as_grey_frame, finite_points
from vocalgrid.toolkit._numerics import MAD_TO_SIGMA

__all__ = [
    "DotStatistics",
    "FrameRealism",
    "GlottisShape",
    "RealismSummary",
    "SceneStatistics",
    "SCENE_STATISTICS",
    "dot_statistics",
    "field_of_view_disc",
    "scene_statistics",
    "frame_realism",
    "glottis_shape",
    "grey_histogram",
    "highlight_density",
    "local_background",
    "summarize_realism",
    "STATISTICS",
]


#: The scalar statistics of a :class:`FrameRealism`, in table order: (attribute, short label, unit).
STATISTICS: tuple[tuple[str, str, str], ...] = (
    ("contrast", "dot contrast (peak ÷ bg)", ""),
    ("peak_over_noise", "peak ÷ noise", ""),
    ("sigma_px", "dot σ", "px"),
    ("peak_dn", "dot peak above bg", "DN"),
    ("noise_dn", "noise (robust, high-passed)", "DN"),
    ("spacing_px", "nearest-neighbour spacing", "px"),
    ("mean_grey", "mean grey level", "DN"),
    ("median_lit_grey", "median grey of lit pixels", "DN"),
    ("highlights_per_10k", "highlights per 10 000 lit px", ""),
    ("glottis_length_over_width", "glottis length ÷ width", ""),
)


def _as_frame(frame: np.ndarray) -> np.ndarray:
    """The frame as float32 grey levels (H, W): colour (OpenCV BGR order) converted to grey
    (:func:`vocalgrid.toolkit.checks.as_grey_frame`)."""
    return as_grey_frame(frame, colour="convert")


def local_background(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(bg, hp)``: the 9 × 9 median of the frame (edges replicated) and ``frame − bg``, float32.

    Parameters
    ----------
    frame : (H, W) array
        Grey levels ``frame[row, col]`` (DN, 0–255), or an (H, W, 3|4) colour image in OpenCV's BGR(A)
        order (converted to grey).

    Returns
    -------
    bg : (H, W) float32 array
        Local background (DN): the 9 × 9 median.
    hp : (H, W) float32 array
        High-passed frame ``frame − bg`` (DN; positive on dots and highlights).
    """
    image = _as_frame(frame)
    bg = ndimage.median_filter(image, size=9, mode="nearest")
    return bg, image - bg


@dataclass(frozen=True)
class DotStatistics:
    """Per-dot figures of one frame (arrays over the dots that lie far enough inside the frame).

    Attributes
    ----------
    uv_px : (M, 2)
        The dots measured.
    peak_dn, background_dn, sigma_px : (M,)
        Peak of ``hp`` near the dot, ``bg`` at its centre and its σ.
    noise_dn : float
        Robust noise of the high-passed frame.
    """

    uv_px: np.ndarray
    peak_dn: np.ndarray
    background_dn: np.ndarray
    sigma_px: np.ndarray
    noise_dn: float

    @property
    def contrast(self) -> np.ndarray:
        """``peak ÷ bg`` of the dots on a lit background (``bg > 0``)."""
        lit = self.background_dn > 0
        return self.peak_dn[lit] / self.background_dn[lit]


def dot_statistics(
    frame: np.ndarray, uv_px: np.ndarray, *, background: tuple[np.ndarray, np.ndarray] | None = None
) -> DotStatistics:
    """Peak, background and σ of every dot at ``uv_px`` (M, 2) in ``frame``, and the frame's noise.

    Dots whose rounded centre lies within 2 px of the border are left out (the 5 × 5 window must fit).
    ``background`` may pass a precomputed :func:`local_background`.

    Parameters
    ----------
    frame : (H, W) array
        Grey levels ``frame[row, col]`` (DN, 0–255), or an (H, W, 3|4) colour image in OpenCV's BGR(A)
        order (converted to grey).
    uv_px : (M, 2) float array
        Dot centres ``(u, v) = (column, row)`` px; rows with a non-finite value are left out.
    background : (bg, hp), optional
        :func:`local_background` of this frame, two (H, W) float arrays (DN), to save computing it again.

    Returns
    -------
    DotStatistics
        Over the K ≤ M dots kept (finite, rounded centre at least 2 px inside the border): their positions
        (K, 2) px, ``peak_dn`` (max of ``hp`` in the 3 × 3 pixels about the rounded centre, DN),
        ``background_dn`` (``bg`` at the rounded centre, DN) and ``sigma_px`` (px; NaN where the 5 × 5
        window holds no positive ``hp``), plus the whole frame's robust noise ``noise_dn`` (DN).
    """
    image = _as_frame(frame)
    bg, hp = local_background(image) if background is None else background
    noise = float(MAD_TO_SIGMA * np.median(np.abs(hp - np.median(hp))))
    uv = finite_points(uv_px)
    height, width = image.shape
    cols = np.rint(uv[:, 0]).astype(int)
    rows = np.rint(uv[:, 1]).astype(int)
    keep = (cols >= 2) & (cols < width - 2) & (rows >= 2) & (rows < height - 2)
    uv, cols, rows = uv[keep], cols[keep], rows[keep]
    offsets = np.arange(-2, 3)
    window_rows = rows[:, None, None] + offsets[None, :, None]
    window_cols = cols[:, None, None] + offsets[None, None, :]
    windows = hp[window_rows, window_cols]  # (M, 5, 5)
    peak = windows[:, 1:4, 1:4].reshape(len(uv), -1).max(axis=1) if len(uv) else np.zeros(0)
    weights = np.maximum(windows, 0.0).astype(np.float64)
    total = weights.sum(axis=(1, 2))
    dr, dc = np.meshgrid(offsets, offsets, indexing="ij")
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_r = (weights * dr).sum(axis=(1, 2)) / total
        mean_c = (weights * dc).sum(axis=(1, 2)) / total
        second = (weights * ((dr - mean_r[:, None, None]) ** 2 + (dc - mean_c[:, None, None]) ** 2)).sum(
            axis=(1, 2)
        ) / total
    sigma = np.where(total > 0, np.sqrt(second / 2.0), np.nan)
    return DotStatistics(
        uv_px=uv,
        peak_dn=peak.astype(np.float64),
        background_dn=bg[rows, cols].astype(np.float64),
        sigma_px=sigma,
        noise_dn=noise,
    )


def grey_histogram(
    frame: np.ndarray, *, lit: np.ndarray | None = None, bins: int = 16, max_dn: float = 256.0
) -> np.ndarray:
    """Fraction of the (lit) pixels in each of ``bins`` equal grey-level bins over ``[0, max_dn]``; sums to 1.

    Pixels outside ``[0, max_dn]`` are not counted (nor in the total); the last bin includes ``max_dn``.

    Parameters
    ----------
    frame : (H, W) array
        Grey levels ``frame[row, col]`` (DN, 0–255), or an (H, W, 3|4) colour image in OpenCV's BGR(A)
        order (converted to grey).
    lit : (H, W) bool array, optional
        The pixels to count (e.g. ``bg ≥ lit_level_dn``); all of them when omitted.
    bins : int
        Number of equal-width bins.
    max_dn : float
        Upper end of the grey-level range (DN).

    Returns
    -------
    (bins,) float array
        Share of the counted pixels per bin, from dark to bright; all zeros when no pixel is counted.
    """
    image = _as_frame(frame)
    values = image[lit] if lit is not None else image.ravel()
    counts, _ = np.histogram(values, bins=bins, range=(0.0, max_dn))
    return counts / max(1, counts.sum())


def highlight_density(hp: np.ndarray, lit: np.ndarray, *, above_bg_dn: float = 50.0) -> float:
    """Specular highlights per 10 000 lit pixels: connected blobs (8-connected) of ``hp ≥ above_bg_dn``.

    Parameters
    ----------
    hp : (H, W) float array
        High-passed frame ``frame − bg`` (DN, :func:`local_background`).
    lit : (H, W) bool array
        Lit pixels; blobs are made of lit pixels only, and the density is per lit pixel.
    above_bg_dn : float
        Height above the local background (DN) from which a pixel is part of a highlight.

    Returns
    -------
    float
        Number of blobs × 10 000 ÷ number of lit pixels; NaN when no pixel is lit.
    """
    bright = (np.asarray(hp) >= above_bg_dn) & lit
    _, count = ndimage.label(bright, structure=np.ones((3, 3)))
    n_lit = int(np.count_nonzero(lit))
    return 1e4 * count / n_lit if n_lit else math.nan


@dataclass(frozen=True)
class GlottisShape:
    """The glottis's extent: full axes of the moment ellipse of its largest connected part (px)."""

    area_px: int
    length_px: float
    width_px: float

    @property
    def length_over_width(self) -> float:
        return self.length_px / self.width_px if self.width_px > 0 else math.inf


def glottis_shape(mask: np.ndarray, *, min_area_px: int = 20) -> GlottisShape | None:
    """Length and width of the largest connected part of a glottis ``mask`` (None when it is too small).

    Parameters
    ----------
    mask : (H, W) bool array
        Glottis pixels ``mask[row, col]``.
    min_area_px : int
        Fewest pixels (px²) of the largest part for a shape to be given.

    Returns
    -------
    GlottisShape or None
        Of the largest 4-connected part: its area (px²) and the full major and minor axes (px) of its moment
        ellipse, ``4·√λ`` of the pixel coordinates' covariance (plus 1/12 px² for each pixel's own extent);
        None for an empty mask or a largest part smaller than ``min_area_px``.

    Raises
    ------
    ValueError
        When ``mask`` is not 2-D.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    labels, count = ndimage.label(mask)
    if count == 0:
        return None
    sizes = np.bincount(labels.ravel())[1:]
    largest = int(np.argmax(sizes)) + 1
    if sizes[largest - 1] < min_area_px:
        return None
    rows, cols = np.nonzero(labels == largest)
    cov = np.cov(np.stack([cols, rows]).astype(float)) + np.eye(2) / 12.0  # + a pixel's own spread
    small, large = np.linalg.eigvalsh(cov)
    return GlottisShape(
        area_px=int(len(rows)), length_px=4.0 * math.sqrt(large), width_px=4.0 * math.sqrt(max(small, 0.0))
    )


@dataclass(frozen=True)
class FrameRealism:
    """The realism statistics of one frame (NaN where a figure is undefined, e.g. no dots, no glottis)."""

    n_dots: int
    contrast: float
    peak_over_noise: float
    sigma_px: float
    peak_dn: float
    noise_dn: float
    spacing_px: float
    mean_grey: float
    median_lit_grey: float
    highlights_per_10k: float
    glottis_length_over_width: float
    histogram: tuple[float, ...] = field(default=())

    def as_dict(self) -> dict[str, float | int | list[float]]:
        out: dict[str, float | int | list[float]] = {
            k: getattr(self, k) for k in self.__dataclass_fields__ if k != "histogram"
        }
        out["histogram"] = list(self.histogram)
        return out


def _median(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else math.nan


def frame_realism(
    frame: np.ndarray,
    uv_px: np.ndarray,
    *,
    glottis_mask: np.ndarray | None = None,
    lit_level_dn: float = 5.0,
    highlight_above_bg_dn: float = 50.0,
    bins: int = 16,
) -> FrameRealism:
    """All realism statistics of one frame with its dots at ``uv_px`` (M, 2) (see the module docstring).

    Parameters
    ----------
    frame : (H, W) array
        Grey levels (0–255), or a colour image (converted to grey).
    uv_px : (M, 2) array
        Dot centres (u, v) = (column, row); NaN rows are ignored.
    glottis_mask : (H, W) bool array, optional
        Where the glottis is; its length ÷ width is reported when it is visible (≥ 20 px).
    lit_level_dn : float
        Pixels whose local background reaches this are *lit* (inside the endoscope's field, not black).
    highlight_above_bg_dn : float
        How far above the local background a pixel must be to count as a specular highlight.
    bins : int
        Bins of the grey-level histogram over 0–256.

    Returns
    -------
    FrameRealism
        ``n_dots`` (dots measured by :func:`dot_statistics`), the medians over them of contrast, σ (px) and
        peak (DN), the noise (DN), ``peak_over_noise``, ``spacing_px`` (median nearest-neighbour distance of
        all finite ``uv_px``, px), ``mean_grey`` (whole frame, DN), ``median_lit_grey`` (DN),
        ``highlights_per_10k``, ``glottis_length_over_width`` (NaN without a visible glottis) and the
        lit pixels' ``histogram`` (``bins`` shares); NaN where a figure is undefined.
    """
    image = _as_frame(frame)
    bg, hp = local_background(image)
    dots = dot_statistics(image, uv_px, background=(bg, hp))
    lit = bg >= lit_level_dn
    uv = finite_points(uv_px)
    if len(uv) >= 2:
        distance, _ = cKDTree(uv).query(uv, k=2)
        spacing = _median(distance[:, 1])
    else:
        spacing = math.nan
    peak = _median(dots.peak_dn)
    shape = glottis_shape(glottis_mask) if glottis_mask is not None else None
    return FrameRealism(
        n_dots=len(dots.peak_dn),
        contrast=_median(dots.contrast),
        peak_over_noise=peak / dots.noise_dn if dots.noise_dn > 0 else math.nan,
        sigma_px=_median(dots.sigma_px),
        peak_dn=peak,
        noise_dn=dots.noise_dn,
        spacing_px=spacing,
        mean_grey=float(image.mean()),
        median_lit_grey=_median(image[lit]),
        highlights_per_10k=highlight_density(hp, lit, above_bg_dn=highlight_above_bg_dn),
        glottis_length_over_width=shape.length_over_width if shape is not None else math.nan,
        histogram=tuple(float(v) for v in grey_histogram(image, lit=lit, bins=bins)),
    )


@dataclass(frozen=True)
class RealismSummary:
    """Range (min, median, max) of each statistic over a set of frames, NaNs left out."""

    n_frames: int
    low: dict[str, float]
    median: dict[str, float]
    high: dict[str, float]

    def inside(self, other: RealismSummary, name: str) -> bool | None:
        """Whether this set's median of ``name`` lies within ``other``'s [low, high] (None if undefined)."""
        value, low, high = self.median[name], other.low[name], other.high[name]
        if not all(math.isfinite(v) for v in (value, low, high)):
            return None
        return bool(low <= value <= high)


def summarize_realism(frames: Sequence[FrameRealism]) -> RealismSummary:
    """Min, median and max of every scalar statistic over ``frames``.

    Parameters
    ----------
    frames : sequence of FrameRealism
        One per frame (e.g. :func:`frame_realism` of every frame of a set).

    Returns
    -------
    RealismSummary
        ``n_frames`` and, for every attribute named in :data:`STATISTICS`, its min, median and max over the
        frames where it is finite (NaN when it is finite in none).
    """
    low, median, high = {}, {}, {}
    for name, _, _ in STATISTICS:
        values = np.array([getattr(f, name) for f in frames], dtype=float)
        values = values[np.isfinite(values)]
        low[name] = float(values.min()) if values.size else math.nan
        median[name] = float(np.median(values)) if values.size else math.nan
        high[name] = float(values.max()) if values.size else math.nan
    return RealismSummary(n_frames=len(frames), low=low, median=median, high=high)


# --------------------------------------------------------------------------------------------------
# scene-level statistics: tissue texture, edges, small bright structures, the open glottis, framing
# --------------------------------------------------------------------------------------------------

#: The scene-level statistics of a :class:`SceneStatistics`, in table order: (attribute, short label, unit).
SCENE_STATISTICS: tuple[tuple[str, str, str], ...] = (
    ("texture", "mid-frequency texture (band-pass ÷ mean)", ""),
    ("edges", "edges (p90 smoothed gradient ÷ mean)", "1/px"),
    ("bright_structures", "small bright structures (p99 9×9 top-hat ÷ mean)", ""),
    ("glottis_over_ring", "open glottis ÷ tissue ring (mean grey)", ""),
    ("fov_fraction", "field of view ÷ frame (area)", ""),
    ("glottis_length_over_fov", "glottis length ÷ field-of-view diameter", ""),
    ("fov_mean_grey", "mean grey in the field of view", "DN"),
)

#: Standard deviations (px) of the band-pass of :func:`scene_statistics`: Gaussian(σ₁) − Gaussian(σ₂).
TEXTURE_BAND_PX = (3.0, 12.0)
#: Standard deviation (px) of the Gaussian whose gradient measures the edges.
EDGE_SIGMA_PX = 2.0
#: Side (px) of the square structuring element of the white top-hat.
TOPHAT_SIZE_PX = 9
#: The ring of tissue around the glottis: from this far (px) outside the glottis mask ...
RING_INNER_PX = 3
#: ... to this far.
RING_OUTER_PX = 12
#: The field of view is eroded by this margin (px) before anything is measured in it (its soft edge is no
#: tissue edge).
FOV_MARGIN_PX = 8
#: Fewest glottis pixels (inside the field of view) for the glottis ÷ ring figure.
MIN_GLOTTIS_PX = 30


def _disk(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def field_of_view_disc(
    frame: np.ndarray, *, lit_level_dn: float = 6.0, margin_px: int = FOV_MARGIN_PX
) -> np.ndarray:
    """The endoscope's bright disc of a frame, (H, W) bool, found from the image alone.

    The frame is smoothed (Gaussian, σ = 3 px); pixels reaching ``max(lit_level_dn, 0.15 × the median of the
    smoothed pixels above lit_level_dn)`` are lit; the largest 8-connected lit part is taken, filled to its
    convex hull (the disc is convex: a dark glottis or a dark fold inside it stays in), and eroded by
    ``margin_px`` (the disc's soft rim is not measured). Real and simulated frames go through the same steps.

    Parameters
    ----------
    frame : (H, W) array
        Grey levels ``frame[row, col]`` (DN, 0–255), or an (H, W, 3|4) colour image in OpenCV's BGR(A)
        order (converted to grey).
    lit_level_dn : float
        Lowest smoothed grey level (DN) of a lit pixel.
    margin_px : int
        Radius (px) of the disc the hull is eroded with (the image border counts as outside); 0: none.

    Returns
    -------
    (H, W) bool array
        ``disc[row, col]``: True inside the field of view; all False when no pixel is lit.
    """
    image = _as_frame(frame)
    smooth = cv2.GaussianBlur(image, (0, 0), sigmaX=3.0, borderType=cv2.BORDER_REPLICATE)
    bright = smooth[smooth > lit_level_dn]
    if bright.size == 0:
        return np.zeros(image.shape, bool)
    level = max(lit_level_dn, 0.15 * float(np.median(bright)))
    labels, count = ndimage.label(smooth >= level, structure=np.ones((3, 3)))
    if count == 0:
        return np.zeros(image.shape, bool)
    largest = int(np.argmax(np.bincount(labels.ravel())[1:])) + 1
    points = np.argwhere(labels == largest)[:, ::-1].astype(np.int32)  # (u, v)
    hull = cv2.convexHull(points)
    disc = np.zeros(image.shape, np.uint8)
    cv2.fillConvexPoly(disc, hull, 1)
    if margin_px > 0:
        disc = cv2.erode(disc, _disk(margin_px), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return disc.astype(bool)


def _masked_blur(image: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of ``image`` over ``mask`` only (normalised convolution): no light leaks in from
    outside."""
    weight = mask.astype(np.float32)
    num = cv2.GaussianBlur(image * weight, (0, 0), sigmaX=sigma_px, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(weight, (0, 0), sigmaX=sigma_px, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-3, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)


@dataclass(frozen=True)
class SceneStatistics:
    """Scene-level realism figures of one frame, all measured inside the field of view (NaN: undefined).

    Attributes
    ----------
    texture : float
        Mid-frequency tissue texture: mean ``|G(σ₁) − G(σ₂)|`` of the 5 × 5-median-filtered frame (the
        median removes the laser dots; band-pass σ = :data:`TEXTURE_BAND_PX`, Gaussians over the tissue
        only) over the tissue pixels ÷ their mean grey. *Tissue* = the field of
        view less the glottis dilated by 6 px.
    edges : float
        90th percentile of the gradient magnitude of the frame smoothed by a Gaussian of σ =
        :data:`EDGE_SIGMA_PX` (DN/px, central differences) over the field of view ÷ its mean grey.
    bright_structures : float
        99th percentile of the white top-hat (frame − its morphological opening by a
        :data:`TOPHAT_SIZE_PX`-square) over the field of view ÷ its mean grey: thin bright ridges, small
        highlights and laser dots.
    glottis_over_ring : float
        Mean grey of the glottis (mask ∩ field of view, at least :data:`MIN_GLOTTIS_PX` px) ÷ mean grey of
        the ring from :data:`RING_INNER_PX` to :data:`RING_OUTER_PX` px around it (in the field of view);
        NaN without a mask or a visible glottis.
    fov_fraction : float
        Area of the field of view ÷ the frame's (framing).
    glottis_length_over_fov : float
        Length of the glottis (full major axis of its moment ellipse, :func:`glottis_shape`) ÷ the
        field-of-view diameter ``2·√(area/π)`` (how large the glottis is framed); NaN without a glottis.
    fov_mean_grey : float
        Mean grey level in the field of view (DN).
    """

    texture: float
    edges: float
    bright_structures: float
    glottis_over_ring: float
    fov_fraction: float
    glottis_length_over_fov: float
    fov_mean_grey: float

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def scene_statistics(
    frame: np.ndarray,
    *,
    glottis_mask: np.ndarray | None = None,
    fov_mask: np.ndarray | None = None,
    ignore_mask: np.ndarray | None = None,
) -> SceneStatistics:
    """Scene-level statistics of one frame (see :class:`SceneStatistics` for each definition).

    Parameters
    ----------
    frame : (H, W) array
        Grey levels (0–255), or a colour image (converted to grey).
    glottis_mask : (H, W) bool array, optional
        Where the glottis is (a manual mask, BAGLS ``_seg.png``, or the simulator's labels).
    fov_mask : (H, W) bool array, optional
        The field of view; :func:`field_of_view_disc` of the frame when omitted.
    ignore_mask : (H, W) bool array, optional
        Pixels that are not the recording (e.g. inpainted label overlays): left out of every figure (a
        glottis that lies under them is not measured).

    Returns
    -------
    SceneStatistics
        The figures, measured in the field of view less the pixels within 2 px of ``ignore_mask``; all NaN
        but ``fov_fraction`` (the field of view before ``ignore_mask`` ÷ the frame's area) when fewer than
        100 such pixels remain.

    Raises
    ------
    ValueError
        When a mask's shape differs from the frame's.

    Examples
    --------
    >>> flat = np.full((128, 128), 50.0)
    >>> s = scene_statistics(flat)
    >>> round(s.texture, 6), round(s.edges, 6), round(s.bright_structures, 6)
    (0.0, 0.0, 0.0)
    """
    image = _as_frame(frame)
    fov = field_of_view_disc(image) if fov_mask is None else np.asarray(fov_mask, dtype=bool)
    if fov.shape != image.shape:
        raise ValueError(f"fov_mask has shape {fov.shape}, the frame {image.shape}")
    glottis = None
    if glottis_mask is not None:
        glottis = np.asarray(glottis_mask, dtype=bool)
        if glottis.shape != image.shape:
            raise ValueError(f"glottis_mask has shape {glottis.shape}, the frame {image.shape}")
    nan = math.nan
    outline = None if glottis is None else glottis & fov  # its shape is known even where its grey is not
    if ignore_mask is not None:
        ignore = np.asarray(ignore_mask, dtype=bool)
        if ignore.shape != image.shape:
            raise ValueError(f"ignore_mask has shape {ignore.shape}, the frame {image.shape}")
        area_fov = int(np.count_nonzero(fov))
        fov = fov & ~cv2.dilate(ignore.astype(np.uint8), _disk(2)).astype(bool)
        if glottis is not None:
            glottis = glottis & ~ignore
    else:
        area_fov = int(np.count_nonzero(fov))
    n_fov = int(np.count_nonzero(fov))
    if n_fov < 100:
        return SceneStatistics(nan, nan, nan, nan, area_fov / image.size, nan, nan)
    mean_fov = float(image[fov].mean())

    tissue = fov.copy()
    if glottis is not None and glottis.any():
        tissue &= ~cv2.dilate(glottis.astype(np.uint8), _disk(6)).astype(bool)
    if np.count_nonzero(tissue) >= 100:
        # a 5 × 5 median first: laser dots (σ ≈ 1 px) are no tissue texture
        base = ndimage.median_filter(image, size=5, mode="nearest")
        band = _masked_blur(base, tissue, TEXTURE_BAND_PX[0]) - _masked_blur(base, tissue, TEXTURE_BAND_PX[1])
        mean_tissue = float(image[tissue].mean())
        texture = float(np.abs(band[tissue]).mean()) / mean_tissue if mean_tissue > 0 else nan
    else:
        texture = nan

    smooth = cv2.GaussianBlur(image, (0, 0), sigmaX=EDGE_SIGMA_PX, borderType=cv2.BORDER_REPLICATE)
    gv, gu = np.gradient(smooth)
    gradient = np.hypot(gu, gv)
    edges = float(np.percentile(gradient[fov], 90)) / mean_fov if mean_fov > 0 else nan

    kernel = np.ones((TOPHAT_SIZE_PX, TOPHAT_SIZE_PX), np.uint8)
    tophat = cv2.morphologyEx(image, cv2.MORPH_TOPHAT, kernel, borderType=cv2.BORDER_REPLICATE)
    bright = float(np.percentile(tophat[fov], 99)) / mean_fov if mean_fov > 0 else nan

    ratio, length_over_fov = nan, nan
    if glottis is not None:
        inside = glottis & fov
        if np.count_nonzero(inside) >= MIN_GLOTTIS_PX:
            g8 = inside.astype(np.uint8)
            ring = cv2.dilate(g8, _disk(RING_OUTER_PX)).astype(bool) & ~cv2.dilate(
                g8, _disk(RING_INNER_PX)
            ).astype(bool)
            ring &= fov & ~glottis
            if np.count_nonzero(ring) >= MIN_GLOTTIS_PX:
                ring_mean = float(image[ring].mean())
                ratio = float(image[inside].mean()) / ring_mean if ring_mean > 0 else nan
        shape = glottis_shape(outline, min_area_px=MIN_GLOTTIS_PX)
        if shape is not None:
            length_over_fov = shape.length_px / (2.0 * math.sqrt(area_fov / math.pi))
    return SceneStatistics(
        texture=texture,
        edges=edges,
        bright_structures=bright,
        glottis_over_ring=ratio,
        fov_fraction=area_fov / image.size,
        glottis_length_over_fov=length_over_fov,
        fov_mean_grey=mean_fov,
    )
