"""Scores of grid labels against ground truth: the seed paper's L1 grid error and coverage.

Predicted dots are matched one-to-one to ground-truth dots by pixel distance (``gt/beam_uv_px`` of the
frame). For every matched dot that received a label, its **L1 grid error** is ``|x̂ − x| + |ŷ − y|``
between the estimated and the true grid index. **Coverage** is the share of *visible* ground-truth dots
whose matched prediction received a label, so undetected and unlabelled dots lower coverage instead of
disappearing. Labelled predictions without a ground-truth dot (spurious detections) are counted as
``n_false_labels``.

**Regions of interest** (the paper's protocol): ``n_rois`` squares placed at random inside the laser
pattern, each centred on a randomly chosen visible ground-truth dot, with side ``roi_size`` × the median
ground-truth neighbour spacing (default 5 spacings, about 5 × 5 = 25 dots). A ROI's L1 is the mean L1 of
the labelled, matched dots whose true position lies inside it; ROIs with no such dot are left out of the L1
and counted in ``n_empty_rois``. A table's ``mean ± std`` pools the ROIs of its videos (:func:`average_l1`,
which also averages per video or per label). The L1 uses absolute grid indices, so a whole grid shifted by one
column scores 1 in every ROI. ``docs/table1.md`` measures how each of these choices moves the paper's Table 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from vocalgrid.toolkit.checks import as_generator

if TYPE_CHECKING:
    from vocalgrid.toolkit.tracking import LabelledVideo

__all__ = [
    "DotMatch",
    "LabellingScore",
    "match_dots",
    "grid_l1",
    "score_labelling_frame",
    "score_labelling_video",
    "median_spacing_px",
    "sample_roi_centres",
    "roi_l1_values",
    "average_l1",
    "AVERAGINGS",
    "score_labelling",
    "labelling_scores",
]


@dataclass(frozen=True)
class DotMatch:
    """Predicted dot → ground-truth beam matching.

    ``true_beam`` (M,) int64: flat index of the ground-truth beam each predicted dot was matched to (-1 =
    no ground-truth dot within ``max_distance_px``); ``distance_px`` (M,) the match distance (NaN if none).
    """

    true_beam: np.ndarray
    distance_px: np.ndarray


@dataclass(frozen=True)
class LabellingScore:
    """Scores of one labelled frame.

    Attributes
    ----------
    l1_mean : float
        Mean L1 over all labelled dots that match a ground-truth dot (NaN when none).
    l1_roi : (R,) float array
        Mean L1 per region of interest (NaN for ROIs without a labelled dot).
    coverage : float
        Visible ground-truth dots whose matched prediction is labelled / visible ground-truth dots.
    exact_rate : float
        Share of labelled, matched dots with L1 = 0.
    n_visible, n_detected, n_labelled, n_false_labels, n_empty_rois : int
        Visible GT dots, predictions matched to one, labelled among those, labelled predictions without a
        GT dot, ROIs without any labelled dot.
    roi_half_size_px : float
        Half the side of the ROI squares (px).
    """

    l1_mean: float
    l1_roi: np.ndarray
    coverage: float
    exact_rate: float
    n_visible: int
    n_detected: int
    n_labelled: int
    n_false_labels: int
    n_empty_rois: int
    roi_half_size_px: float

    @property
    def l1_roi_mean(self) -> float:
        """Mean of the non-empty ROIs' L1 (NaN when all are empty)."""
        values = self.l1_roi[np.isfinite(self.l1_roi)]
        return float(values.mean()) if values.size else math.nan


def _flat_truth(gt_beam_uv_px: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    truth = np.asarray(gt_beam_uv_px, dtype=float)
    if truth.ndim != 3 or truth.shape[2] != 2:
        raise ValueError(f"gt_beam_uv_px must have shape (X, Y, 2), got {truth.shape}")
    return truth.reshape(-1, 2), (truth.shape[0], truth.shape[1])


def median_spacing_px(gt_beam_uv_px: np.ndarray) -> float:
    """Median image distance between grid-neighbouring visible ground-truth dots (px).

    Parameters
    ----------
    gt_beam_uv_px : (X, Y, 2) float array
        Ground-truth image position ``(u, v)`` px of beam ``(x, y)``; NaN where the dot is not visible.

    Returns
    -------
    float
        Median distance (px) over all pairs of visible dots one grid step apart in x or in y.

    Raises
    ------
    ValueError
        When no two grid neighbours are both visible.
    """
    truth = np.asarray(gt_beam_uv_px, dtype=float)
    steps = np.concatenate([
        np.linalg.norm(np.diff(truth, axis=0), axis=-1).ravel(),
        np.linalg.norm(np.diff(truth, axis=1), axis=-1).ravel(),
    ])
    steps = steps[np.isfinite(steps)]
    if not steps.size:
        raise ValueError("gt_beam_uv_px has no two visible neighbouring dots")
    return float(np.median(steps))


def match_dots(
    uv_px: np.ndarray, gt_beam_uv_px: np.ndarray, *, max_distance_px: float | None = None
) -> DotMatch:
    """Match predicted dots (M, 2) one-to-one to visible ground-truth dots (X, Y, 2; NaN = not visible).

    The matching minimises the total distance (Hungarian) among pairs closer than ``max_distance_px``
    (default: 0.4 × the median ground-truth spacing, so a dot is never matched to a neighbour's truth).

    Parameters
    ----------
    uv_px : (M, 2) float array
        Predicted dot positions ``(u, v)`` px (column, row).
    gt_beam_uv_px : (X, Y, 2) float array
        Ground-truth position ``(u, v)`` px of beam ``(x, y)`` in the same frame; NaN = not visible.
    max_distance_px : float, optional
        Largest distance (px) at which a prediction and a ground-truth dot may be paired (pairs at exactly
        this distance included); positive. Default 0.4 × :func:`median_spacing_px`.

    Returns
    -------
    DotMatch
        Per prediction the flat index ``n = x·Y + y`` of its ground-truth beam (-1 if unmatched) and the
        distance (px, NaN if unmatched).

    Raises
    ------
    ValueError
        For a malformed ``gt_beam_uv_px``, a ``max_distance_px`` ≤ 0, or (default radius) no two visible
        neighbouring ground-truth dots.
    """
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    truth, _ = _flat_truth(gt_beam_uv_px)
    visible = np.flatnonzero(np.all(np.isfinite(truth), axis=1))
    true_beam = np.full(len(uv), -1, dtype=np.int64)
    distance_px = np.full(len(uv), np.nan)
    if max_distance_px is None:
        max_distance_px = 0.4 * median_spacing_px(gt_beam_uv_px)
    if max_distance_px <= 0:
        raise ValueError(f"max_distance_px must be positive, got {max_distance_px!r}")
    if not len(uv) or not visible.size:
        return DotMatch(true_beam=true_beam, distance_px=distance_px)
    pairs = cKDTree(uv).sparse_distance_matrix(
        cKDTree(truth[visible]), max_distance_px, output_type="ndarray"
    )
    if pairs.size:
        pred_ids, pred_pos = np.unique(pairs["i"], return_inverse=True)
        gt_ids, gt_pos = np.unique(pairs["j"], return_inverse=True)
        cost = np.full((len(pred_ids), len(gt_ids)), 1e9)
        cost[pred_pos, gt_pos] = pairs["v"]
        rows, cols = linear_sum_assignment(cost)
        real = cost[rows, cols] < 1e9
        true_beam[pred_ids[rows[real]]] = visible[gt_ids[cols[real]]]
        distance_px[pred_ids[rows[real]]] = cost[rows[real], cols[real]]
    return DotMatch(true_beam=true_beam, distance_px=distance_px)


def grid_l1(beam_index: np.ndarray, true_beam: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """(M,) L1 grid error ``|x̂ − x| + |ŷ − y|`` of flat labels; NaN where either is -1.

    Parameters
    ----------
    beam_index : (M,) int array
        Estimated flat beam index ``n = x·Y + y`` per dot (negative = unlabelled).
    true_beam : (M,) int array
        True flat beam index per dot (negative = no ground truth, e.g. :attr:`DotMatch.true_beam`).
    grid_shape : (X, Y)
        Grid size; only Y is used, to split flat indices into ``(x, y)``.

    Returns
    -------
    (M,) float array
        L1 error in grid steps (whole numbers); NaN where either index is negative.

    Raises
    ------
    ValueError
        When the two index arrays differ in shape.
    """
    est = np.asarray(beam_index, dtype=np.int64)
    true = np.asarray(true_beam, dtype=np.int64)
    if est.shape != true.shape:
        raise ValueError(
            f"beam_index and true_beam must have the same shape, got {est.shape} and {true.shape}"
        )
    ny = int(grid_shape[1])
    ex, ey = np.divmod(est, ny)
    tx, ty = np.divmod(true, ny)
    l1 = (np.abs(ex - tx) + np.abs(ey - ty)).astype(float)
    l1[(est < 0) | (true < 0)] = np.nan
    return l1


def sample_roi_centres(
    gt_beam_uv_px: np.ndarray, n_rois: int, *, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """(R, 2) ROI centres: the true positions of ``n_rois`` visible beams drawn at random (with replacement).

    The paper's protocol places its ROIs inside the laser pattern; centring each on a visible dot does that.
    Returns an empty (0, 2) array when ``n_rois`` is 0 or no dot is visible.

    Parameters
    ----------
    gt_beam_uv_px : (X, Y, 2) float array
        Ground-truth position ``(u, v)`` px of beam ``(x, y)``; NaN = not visible.
    n_rois : int
        Number of ROI centres to draw (≥ 0).
    rng : numpy Generator, int or None
        Random source (a seed or a Generator; None: fresh entropy).

    Returns
    -------
    (R, 2) float array
        ROI centres ``(u, v)`` px, R = ``n_rois`` (0 when no dot is visible).

    Raises
    ------
    ValueError
        For a malformed ``gt_beam_uv_px`` or a negative ``n_rois``.
    """
    truth, _ = _flat_truth(gt_beam_uv_px)
    visible_ids = np.flatnonzero(np.all(np.isfinite(truth), axis=1))
    if n_rois < 0:
        raise ValueError(f"n_rois must be ≥ 0, got {n_rois!r}")
    if not n_rois or not visible_ids.size:
        return np.zeros((0, 2))
    generator = as_generator(rng)
    return truth[generator.choice(visible_ids, size=n_rois, replace=True)]


def roi_l1_values(
    l1: np.ndarray, true_uv_px: np.ndarray, centres_px: np.ndarray, half_size_px: float
) -> list[np.ndarray]:
    """Per ROI, the L1 of the labelled dots whose *true* position lies inside it.

    ``l1`` (M,) is each dot's L1 (NaN = unlabelled or unmatched, left out); ``true_uv_px`` (M, 2) the true
    position of each dot's beam; a ROI is the axis-aligned square of half side ``half_size_px`` around each
    of ``centres_px`` (R, 2), borders included. Returns R arrays (an empty array for an empty ROI).

    Parameters
    ----------
    l1 : (M,) float array
        L1 grid error per dot (:func:`grid_l1`); NaN = not scored.
    true_uv_px : (M, 2) float array
        True image position ``(u, v)`` px of each dot's beam (any value where ``l1`` is NaN).
    centres_px : (R, 2) float array
        ROI centres ``(u, v)`` px (e.g. :func:`sample_roi_centres`).
    half_size_px : float
        Half the side of the square ROIs (px).

    Returns
    -------
    list of R (k,) float arrays
        The finite L1 values of the dots inside each ROI, in dot order.

    Raises
    ------
    ValueError
        When ``true_uv_px`` does not have one row per ``l1`` value.
    """
    l1 = np.asarray(l1, dtype=float).reshape(-1)
    true_uv = np.asarray(true_uv_px, dtype=float).reshape(-1, 2)
    if len(true_uv) != len(l1):
        raise ValueError(f"true_uv_px must have shape ({len(l1)}, 2), got {np.shape(true_uv_px)}")
    scored = np.isfinite(l1)
    centres = np.asarray(centres_px, dtype=float).reshape(-1, 2)
    return [l1[scored & np.all(np.abs(true_uv - centre) <= half_size_px, axis=1)] for centre in centres]


#: How :func:`average_l1` pools the per-label L1 of many videos' ROIs into one ``mean ± std``.
AVERAGINGS = ("rois", "videos", "labels")


def average_l1(
    per_video_rois: list[list[np.ndarray]] | list[np.ndarray], *, how: str = "rois"
) -> tuple[float, float]:
    """``(mean, std)`` of the L1 of several videos' ROIs.

    ``per_video_rois`` holds per video either its ROIs' per-label L1 arrays (:func:`roi_l1_values`) or one
    array of its ROI means (NaN = empty ROI). ``how``:

    - ``"rois"``: every non-empty ROI's mean L1 is one sample (the ROIs of all videos pooled; the default);
    - ``"videos"``: every video's mean over its non-empty ROIs is one sample;
    - ``"labels"``: every labelled dot of every ROI is one sample (a dot in two ROIs counts twice; needs
      the per-label arrays).

    Empty ROIs and videos without a labelled ROI are left out; ``(nan, nan)`` when nothing is left.

    Parameters
    ----------
    per_video_rois : list of (list of (k,) float arrays) or list of (R,) float arrays
        Per video, its ROIs' per-label L1 (grid steps), or its ROI means (NaN = empty ROI).
    how : {"rois", "videos", "labels"}
        What one sample is (see above; :data:`AVERAGINGS`).

    Returns
    -------
    mean, std : float
        Mean and population standard deviation (``ddof = 0``) of the samples (grid steps).

    Raises
    ------
    ValueError
        For an unknown ``how``, or ``how="labels"`` given ROI means.
    """
    if how not in AVERAGINGS:
        raise ValueError(f"how must be one of {', '.join(AVERAGINGS)}, got {how!r}")

    def roi_means(video: list[np.ndarray] | np.ndarray) -> np.ndarray:
        if isinstance(video, np.ndarray) and video.dtype != object:
            return video[np.isfinite(video)].astype(float)
        return np.array([np.mean(v) for v in video if len(v)], dtype=float)

    if how == "labels":
        if any(isinstance(video, np.ndarray) and video.dtype != object for video in per_video_rois):
            raise ValueError('how="labels" needs the per-label L1 of every ROI, not the ROI means')
        pieces = [np.asarray(v, dtype=float) for video in per_video_rois for v in video]
        values = np.concatenate(pieces) if pieces else np.zeros(0)
    elif how == "rois":
        pieces = [roi_means(video) for video in per_video_rois]
        values = np.concatenate(pieces) if pieces else np.zeros(0)
    else:
        means = [roi_means(video) for video in per_video_rois]
        values = np.array([m.mean() for m in means if m.size], dtype=float)
    if not values.size:
        return math.nan, math.nan
    return float(values.mean()), float(values.std())


def score_labelling_frame(
    uv_px: np.ndarray,
    beam_index: np.ndarray,
    gt_beam_uv_px: np.ndarray,
    *,
    n_rois: int = 20,
    roi_size: float = 5.0,
    rng: np.random.Generator | int | None = None,
    max_distance_px: float | None = None,
) -> LabellingScore:
    """Score the labels ``beam_index`` (M,) of dots ``uv_px`` (M, 2) against one frame's ``gt/beam_uv_px``
    (``vocalgrid.score_labelling_frame``).

    The dots are matched to the true dots by position; a matched labelled dot's L1 is the grid distance
    ``|Δx| + |Δy|`` (in beams) between its label and the true dot's beam.

    Parameters
    ----------
    uv_px : (M, 2) float array
        The labelled frame's dot centres (distorted image, px, column/row).
    beam_index : (M,) int array
        Each dot's label, flat ``x·Y + y`` (-1 = unlabelled), e.g. :attr:`Correspondence.beam_index
        <vocalgrid.toolkit.labelling.Correspondence>`.
    gt_beam_uv_px : (X, Y, 2) float array
        Each beam's true dot in this frame (px; NaN where not visible), e.g. a frame of a sequence's
        ``gt["beam_uv_px"]``.
    n_rois : int
        Regions of interest to place (the paper uses 20 per video).
    roi_size : float
        ROI side in ground-truth grid spacings.
    rng : numpy Generator, int or None
        Placement of the ROIs.
    max_distance_px : float, optional
        Match radius (see :func:`match_dots`).

    Returns
    -------
    LabellingScore
        ``l1_mean`` (beams), ``l1_roi`` per ROI, ``coverage`` (share of visible true dots labelled),
        ``exact_rate`` and the counts ``n_visible``, ``n_detected``, ``n_labelled``, ``n_false_labels``.

    Examples
    --------
    The dots where the HLE rig's beams hit a plane 50 mm away, labelled with their own beams, then with every
    other label left out:

    >>> import numpy as np
    >>> import vocalgrid as vg
    >>> from vocalgrid.toolkit.geometry import Plane
    >>> rig = vg.load_rig("hle")
    >>> hits = rig.beam_hits(Plane.at_depth(50.0))
    >>> truth = np.where(hits.inside[:, None], hits.uv_px, np.nan).reshape(18, 18, 2)
    >>> beams = np.flatnonzero(hits.inside)
    >>> score = vg.score_labelling_frame(hits.uv_px[beams], beams, truth, rng=0)
    >>> float(score.l1_mean), float(score.coverage), score.n_labelled == len(beams)
    (0.0, 1.0, True)
    >>> half = np.where(np.arange(len(beams)) % 2 == 0, beams, -1)
    >>> score = vg.score_labelling_frame(hits.uv_px[beams], half, truth, rng=0)
    >>> float(score.l1_mean), score.n_labelled == len(beams[::2]), round(float(score.coverage), 2)
    (0.0, True, 0.5)
    """
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    labels = np.asarray(beam_index, dtype=np.int64)
    if labels.shape != (len(uv),):
        raise ValueError(f"beam_index must have shape ({len(uv)},), got {labels.shape}")
    if n_rois < 0 or roi_size <= 0:
        raise ValueError(f"n_rois must be ≥ 0 and roi_size > 0, got {n_rois!r}, {roi_size!r}")
    truth, grid_shape = _flat_truth(gt_beam_uv_px)
    n_beams = grid_shape[0] * grid_shape[1]
    if labels.size and labels.max() >= n_beams:
        raise ValueError(f"beam_index must be < {n_beams} for a {grid_shape} grid, got {labels.max()}")
    generator = as_generator(rng)
    match = match_dots(uv, gt_beam_uv_px, max_distance_px=max_distance_px)
    visible = np.all(np.isfinite(truth), axis=1)
    l1 = grid_l1(labels, match.true_beam, grid_shape)
    matched_labelled = np.isfinite(l1)
    spacing = median_spacing_px(gt_beam_uv_px)
    half = 0.5 * roi_size * spacing
    centres = sample_roi_centres(gt_beam_uv_px, n_rois, rng=generator)
    true_uv = truth[np.where(match.true_beam >= 0, match.true_beam, 0)]
    per_roi = roi_l1_values(l1, true_uv, centres, half)
    l1_roi = np.full(n_rois, np.nan)
    for r, values in enumerate(per_roi):
        if values.size:
            l1_roi[r] = float(values.mean())
    n_visible = int(visible.sum())
    n_labelled = int(matched_labelled.sum())
    return LabellingScore(
        l1_mean=float(l1[matched_labelled].mean()) if n_labelled else math.nan,
        l1_roi=l1_roi,
        coverage=n_labelled / n_visible if n_visible else math.nan,
        exact_rate=float(np.mean(l1[matched_labelled] == 0)) if n_labelled else math.nan,
        n_visible=n_visible,
        n_detected=int((match.true_beam >= 0).sum()),
        n_labelled=n_labelled,
        n_false_labels=int(np.sum((labels >= 0) & (match.true_beam < 0))),
        n_empty_rois=int(np.sum(~np.isfinite(l1_roi))),
        roi_half_size_px=half,
    )


def simulate_detections(
    gt_beam_uv_px: np.ndarray,
    *,
    rng: np.random.Generator | int | None = None,
    noise_px: float = 0.3,
    drop_fraction: float = 0.05,
    spurious_fraction: float = 0.03,
) -> np.ndarray:
    """A detector stand-in: visible ground-truth dots with Gaussian noise, some dropped, some spurious added.

    Parameters
    ----------
    gt_beam_uv_px : (X, Y, 2) float array
        Ground-truth dot positions (NaN = not visible).
    noise_px : float
        Standard deviation of the isotropic Gaussian added to each coordinate (px).
    drop_fraction : float
        Share of visible dots removed at random.
    spurious_fraction : float
        Spurious dots added, as a share of the visible dots, uniformly inside the bounding box of the
        visible pattern.

    Returns
    -------
    (M, 2) float array
        Shuffled dot positions (px).
    """
    if noise_px < 0 or not 0 <= drop_fraction <= 1 or spurious_fraction < 0:
        raise ValueError(
            f"need noise_px ≥ 0, 0 ≤ drop_fraction ≤ 1, spurious_fraction ≥ 0; got {noise_px!r}, "
            f"{drop_fraction!r}, {spurious_fraction!r}"
        )
    generator = as_generator(rng)
    truth, _ = _flat_truth(gt_beam_uv_px)
    visible = truth[np.all(np.isfinite(truth), axis=1)]
    keep = generator.random(len(visible)) >= drop_fraction
    dots = visible[keep] + generator.normal(0.0, noise_px, size=(int(keep.sum()), 2))
    n_spurious = int(round(spurious_fraction * len(visible)))
    if n_spurious and len(visible):
        low, high = visible.min(axis=0), visible.max(axis=0)
        dots = np.concatenate([dots, generator.uniform(low, high, size=(n_spurious, 2))])
    return dots[generator.permutation(len(dots))]


def score_labelling_video(
    labelled: LabelledVideo, gt_beam_uv_px: np.ndarray, *, rng: int = 0
) -> dict[str, float]:
    """L1 grid error and coverage of the tracked labels over all frames, plus the labelled frame's ROI L1
    (``vocalgrid.score_labelling_video``).

    Every frame's labelled dots are matched to the true dots by position (as in the paper's L1 metric).

    Parameters
    ----------
    labelled : LabelledVideo
        What :func:`vocalgrid.label_video` returned for the video.
    gt_beam_uv_px : (F, X, Y, 2) float array
        Each beam's true dot per frame (px; NaN where not visible), e.g. a sequence's ``gt["beam_uv_px"]``.
    rng : int
        Seed of the ROI placement on the labelled frame (:func:`score_labelling_frame`).

    Returns
    -------
    dict of str to float
        ``l1_mean``: the mean L1 (beams) over all matched labelled dots of all frames; ``coverage``: the share
        of visible true dots that got a label; ``wrong_label_rate``: the share of labelled dots with L1 > 0;
        ``labelled_frame`` (its index), ``labelled_frame_l1_roi`` and ``labelled_frame_coverage``: the
        frame the labeller labelled, scored as :func:`score_labelling_frame` does.

    Examples
    --------
    >>> import vocalgrid as vg
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> scores = vg.score_labelling_video(vg.label_video(video.frames, rig), video.beam_uv_px)
    >>> {name: round(scores[name], 3) for name in ("l1_mean", "coverage", "wrong_label_rate")}
    {'l1_mean': 0.0, 'coverage': 1.0, 'wrong_label_rate': 0.0}
    """
    tracks = labelled.tracks
    n_frames = len(gt_beam_uv_px)
    total_l1 = labelled_matched = visible = exact = 0.0
    for f in range(n_frames):
        uv = tracks.uv_px[f].reshape(-1, 2)
        labelled_beams = np.flatnonzero(np.all(np.isfinite(uv), axis=-1))
        score = score_labelling_frame(uv[labelled_beams], labelled_beams, gt_beam_uv_px[f], n_rois=0, rng=rng)
        visible += score.n_visible
        if score.n_labelled:
            labelled_matched += score.n_labelled
            total_l1 += score.l1_mean * score.n_labelled
            exact += score.exact_rate * score.n_labelled
    start = tracks.start_frame
    first = score_labelling_frame(
        labelled.dots[start].uv_px, labelled.start_beam_index, gt_beam_uv_px[start], n_rois=20, rng=rng
    )
    return {
        "l1_mean": total_l1 / labelled_matched if labelled_matched else float("nan"),
        "coverage": labelled_matched / visible if visible else float("nan"),
        "wrong_label_rate": 1.0 - exact / labelled_matched if labelled_matched else float("nan"),
        "labelled_frame": float(start),
        "labelled_frame_l1_roi": first.l1_roi_mean,
        "labelled_frame_coverage": first.coverage,
    }


# The old names (kept for one release): they said neither "one frame" nor "a video".
#: Old name of :func:`score_labelling_frame` (one frame's labels → :class:`LabellingScore`).
score_labelling = score_labelling_frame
#: Old name of :func:`score_labelling_video` (a labelled video → a dict of scores).
labelling_scores = score_labelling_video
