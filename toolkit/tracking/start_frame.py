"""Which frame of a video starts its tracks, and with which labelling.

:func:`_label_start_frame` labels the frames :func:`_start_candidates` proposes (the most-closed, the
richest, the richest of each part of the video) until one labels; where the labeller is unsure of the grid
index, or fitted an LPU correction (a real recording), two second opinions on the frame's dots detected at
other scales may overrule or doubt it (:func:`_with_second_opinions`). :func:`_start_failure` says why a frame
cannot start the tracks. Also here: what counts as a frame labelled (:func:`_labels_frame`, its dots within
the tracker's gate, :func:`_on_beams`) and the dots clear of the glottis mask (:func:`_outside_glottis`).
:func:`~.pipeline.label_video_stream` calls them.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from vocalgrid.toolkit.detection import Dots, detect_dots
from vocalgrid.toolkit.detection.dots import DOT_SIGMA_SHARE, dots_in_mask
from vocalgrid.toolkit.geometry import Rig

if TYPE_CHECKING:
    from .pipeline import Anchor

__all__: list[str] = []

logger = logging.getLogger(__name__)

#: A labelled frame whose labeller accepts fewer than this share of its dots does not fit the rig.
_MIN_LABELLED_SHARE = 0.2
#: The tracker's reprojection gate (px): a start label that misses its beam by more is dropped there, so it
#: does not count towards the share above.
_TRACK_MAX_RESIDUAL_PX = 2.0


def _residual_gate(correspondence: Any) -> float:
    """The reprojection gate (px) for a labelling's dots in the tracks: the tracker's, or the wider one the
    labeller kept its labels within under a fitted LPU correction (``residual_gate_px``)."""
    gate = float(correspondence.residual_gate_px)
    return max(_TRACK_MAX_RESIDUAL_PX, gate) if math.isfinite(gate) else _TRACK_MAX_RESIDUAL_PX


def _on_beams(correspondence: Any) -> np.ndarray:
    """Which of a frame's dots are labelled within the tracker's reprojection gate (what the tracks keep)."""
    with np.errstate(invalid="ignore"):
        gate = _residual_gate(correspondence)
        return (correspondence.beam_index >= 0) & (correspondence.residual_px <= gate)


def _on_beams_share(correspondence: Any) -> float:
    """The share of a frame's dots :func:`_on_beams`."""
    on_beams = _on_beams(correspondence)
    return float(np.mean(on_beams)) if on_beams.size else 0.0


def _labels_frame(correspondence: Any) -> bool:
    """Whether a frame's labelling can start the tracks: not ambiguous, and enough of its dots on beams."""
    return not correspondence.ambiguous and _on_beams_share(correspondence) >= _MIN_LABELLED_SHARE

#: A glottis mask that would remove more than this share of a frame's detections is not trusted: the
#: glottis is dark and shows (almost) no dots, so a mask over many dots is a segmentation failure.
_MAX_GLOTTIS_SHARE_OF_DOTS = 0.25


def _outside_glottis(dots: Dots, mask: np.ndarray, spacing_px: float) -> Dots:
    """The dots clear of the glottis mask, unless the mask covers an implausible share of them.

    A dot is dropped when its footprint (two dot σ, :data:`~vocalgrid.toolkit.detection.dots.DOT_SIGMA_SHARE`
    of the spacing) reaches into the mask: half under a fold edge at the widest opening, the detector still
    finds its visible half, pulled towards the fold, while its beam already hits the tissue beyond.
    """
    if not len(dots) or not mask.any():
        return dots
    inside = dots_in_mask(dots, mask)
    if inside.mean() > _MAX_GLOTTIS_SHARE_OF_DOTS:
        logger.info("glottis mask covers %.0f %% of the dots: not used to reject dots", 100 * inside.mean())
        return dots
    radius = max(1, int(round(2.0 * DOT_SIGMA_SHARE * spacing_px)))
    du, dv = np.meshgrid(np.arange(-radius, radius + 1), np.arange(-radius, radius + 1))
    disc = du**2 + dv**2 <= radius**2
    height, width = mask.shape
    iu = np.clip(np.round(dots.uv_px[:, 0]).astype(np.intp)[:, None] + du[disc], 0, width - 1)
    iv = np.clip(np.round(dots.uv_px[:, 1]).astype(np.intp)[:, None] + dv[disc], 0, height - 1)
    return dots.subset(~mask[iv, iu].any(axis=1))


#: Frames of a video tried for the labelling besides the most-closed and the richest one (the richest of
#: each equal part), when those leave the grid offset ambiguous.
_EXTRA_START_FRAMES = 4


def _start_candidates(closed: int, richest: int, counts: np.ndarray, keyframe_every: int) -> list[int]:
    """The frames to label, in order, until one is labelled: the most-closed frame (where the folds hide
    the fewest dots), the frame with the most dots, then the key frame (a full detection; the frames
    between only follow its dots) with the most dots of each of :data:`_EXTRA_START_FRAMES` equal parts of
    the video; only frames with at least 4 dots."""
    order = [closed, richest]
    keys = np.arange(0, len(counts), keyframe_every)
    for part in np.array_split(keys, min(_EXTRA_START_FRAMES, len(keys))):
        if part.size:
            order.append(int(part[np.argmax(counts[part])]))
    seen: list[int] = []
    for f in order:
        if counts[f] >= 4 and f not in seen:
            seen.append(f)
    return seen


#: A start frame labelled by ``ours`` whose grid index is less sure than this (or refused, or labelled with
#: a fitted LPU correction: a real recording, where the index can flip with the detection) gets two second
#: opinions: its dots detected again at these multiples of the video's spacing, each labelled.
_SECOND_OPINION_BELOW = 0.9
_SECOND_OPINION_ON_CORRECTION = True
_SECOND_OPINION_SCALES = (0.93, 1.07)
#: Two labellings describe the same surface when the depths of the dots they share differ by less than this
#: (mm, median over at least ``_SAME_SURFACE_MIN_DOTS`` dots within 1 px of each other, labelled in both).
_SAME_SURFACE_MM = 1.0
_SAME_SURFACE_MIN_DOTS = 10


def _shared_dots(
    uv_a: np.ndarray, a: Any, uv_b: np.ndarray, b: Any, min_dots: int = _SAME_SURFACE_MIN_DOTS
) -> tuple[np.ndarray, np.ndarray] | None:
    """The dots two labellings of one frame share: indices into ``a`` (of dots ``uv_a``) and ``b`` (of
    ``uv_b``) of the dots labelled in both and within 1 px of each other; None with fewer than
    ``min_dots``."""
    from scipy.spatial import cKDTree

    la, lb = np.flatnonzero(a.beam_index >= 0), np.flatnonzero(b.beam_index >= 0)
    if min(la.size, lb.size) < max(min_dots, 1):
        return None
    distance, nearest = cKDTree(uv_b[lb]).query(uv_a[la], distance_upper_bound=1.0)
    close = np.isfinite(distance)
    if close.sum() < max(min_dots, 1):
        return None
    return la[close], lb[nearest[close]]


def _same_surface(uv_a: np.ndarray, a: Any, uv_b: np.ndarray, b: Any) -> bool:
    """Whether correspondences ``a`` (of dots ``uv_a``) and ``b`` (of ``uv_b``) put the shared dots at the
    same depths."""
    shared = _shared_dots(uv_a, a, uv_b, b)
    if shared is None:
        return False
    step = np.abs(a.xyz_mm[shared[0], 2] - b.xyz_mm[shared[1], 2])
    return bool(np.nanmedian(step) < _SAME_SURFACE_MM)


def _same_labels(uv_a: np.ndarray, a: Any, uv_b: np.ndarray, b: Any) -> bool:
    """Whether two labellings of one frame give the same beams: nine in ten of the dots they share
    (:func:`_shared_dots`) have the same label."""
    shared = _shared_dots(uv_a, a, uv_b, b)
    return shared is not None and bool(np.mean(a.beam_index[shared[0]] == b.beam_index[shared[1]]) >= 0.9)


def _carried_over(uv: np.ndarray, source_uv: np.ndarray, source: Any, rig: Rig) -> Any:
    """``source``'s labels put on the dots ``uv`` (each takes the label of the source dot within 1 px of it,
    the nearest if two claim one), triangulated with ``source``'s LPU correction."""
    from scipy.spatial import cKDTree

    from vocalgrid.toolkit.labelling import corrected_rig

    beam_index = np.full(len(uv), -1, np.int64)
    labelled = np.flatnonzero(source.beam_index >= 0)
    if labelled.size and len(uv):
        distance, nearest = cKDTree(source_uv[labelled]).query(uv, distance_upper_bound=1.0)
        order = np.argsort(distance, kind="stable")
        taken: set[int] = set()
        for i in order[np.isfinite(distance[order])]:
            if int(nearest[i]) not in taken:
                taken.add(int(nearest[i]))
                beam_index[i] = source.beam_index[labelled[nearest[i]]]
    xyz = np.full((len(uv), 3), np.nan)
    residual = np.full(len(uv), np.nan)
    kept = np.flatnonzero(beam_index >= 0)
    if kept.size:
        turned = corrected_rig(rig, source.lpu_correction_rad)
        result = turned.triangulate(
            uv[kept],
            beam_index[kept],
            max_residual_px=_residual_gate(source) if any(source.lpu_correction_rad) else None,
        )
        beam_index[kept[~result.valid]] = -1
        xyz[kept[result.valid]] = result.xyz_mm[result.valid]
        residual[kept[result.valid]] = result.residual_px[result.valid]
    return dataclasses.replace(source, beam_index=beam_index, xyz_mm=xyz, residual_px=residual)


def _with_second_opinions(
    uv: np.ndarray,
    first: Any,
    image: np.ndarray,
    mask: np.ndarray,
    spacing_px: float,
    rig: Rig,
    label: Callable[[np.ndarray], Any],
) -> Any:
    """The start frame's labelling, overruled where two second opinions agree on another surface (or on
    another grid index that both are surer of), and doubted where one of them sees another surface.

    The frame's dots are detected again at :data:`_SECOND_OPINION_SCALES` times the spacing and labelled
    (``label``). A labeller whose offset decision rests on a dot or two of cost can flip with the detection;
    so when both second opinions label the frame (:func:`_labels_frame`), agree with each other and neither
    agrees with ``first`` (or ``first`` does not label it), the more confident of them is carried over to the
    frame's own dots (:func:`_carried_over`). So it is when they give ``first``'s surface but both give
    another grid index (:func:`_same_labels`), each with a higher offset confidence than ``first``'s: an
    index step traded against an LPU turn gives the same points, and the detection can tip which one a
    labelling takes. Otherwise ``first`` stands; where a second opinion that labels
    the frame puts it on another surface, ``first`` keeps its labels with its confidence lowered and that
    opinion among its candidates (:func:`_doubted`).
    """
    opinions = []
    for scale in _SECOND_OPINION_SCALES:
        dots = _outside_glottis(detect_dots(image, spacing_px=scale * spacing_px), mask, spacing_px)
        opinions.append((dots.uv_px, label(dots.uv_px)))
    labelling = [(opinion_uv, opinion) for opinion_uv, opinion in opinions if _labels_frame(opinion)]
    agreeing = len(labelling) == 2 and _same_surface(*labelling[0], *labelling[1])
    first_labels = _labels_frame(first)
    another_surface = not (first_labels and any(_same_surface(uv, first, *o) for o in labelling))
    # the same surface, but a grid index both second opinions share and are surer of (an index step traded
    # against an LPU turn gives the same points)
    another_index = (
        agreeing
        and first_labels
        and _same_labels(*labelling[0], *labelling[1])
        and not any(_same_labels(uv, first, *o) for o in labelling)
        and min(o.offset_confidence for _, o in labelling) > first.offset_confidence
    )
    if agreeing and (another_surface or another_index):
        source_uv, source = max(labelling, key=lambda o: o[1].offset_confidence)
        logger.info(
            "the start frame's labelling (offset confidence %.2f) is overruled by two agreeing labellings of "
            "its dots detected at %s times the spacing (confidence %.2f and %.2f)",
            first.offset_confidence,
            " and ".join(f"{s:g}" for s in _SECOND_OPINION_SCALES),
            labelling[0][1].offset_confidence,
            labelling[1][1].offset_confidence,
        )
        return _carried_over(uv, source_uv, source, rig)
    if not first_labels:
        return first
    others = [o for o in labelling if not _same_surface(uv, first, *o)]
    return _doubted(uv, first, others, len(labelling)) if others else first


def _doubted(uv: np.ndarray, first: Any, others: list[tuple[np.ndarray, Any]], n_opinions: int) -> Any:
    """``first`` with its confidence lowered by second opinions that put the frame on other surfaces:
    the offset (and shape) confidence times ``(1 + agreeing) / (1 + n_opinions)``, the share of the
    labellings (``first`` and the ``n_opinions`` second opinions that label the frame) that see its
    surface. Each of ``others`` (dots, labelling) joins the candidates as its grid step from ``first``
    (the commonest over the dots both label, within 1 px), its share and its median depth."""
    share = (1 + n_opinions - len(others)) / (1 + n_opinions)
    ny = first.grid_shape[1]
    mine = np.flatnonzero(first.beam_index >= 0)
    candidates = list(first.offset_candidates) or [(0, 0, 1.0, float(np.nanmedian(first.xyz_mm[mine, 2])))]
    candidates = [(dx, dy, p * share, depth) for dx, dy, p, depth in candidates]
    for other_uv, other in others:
        shared = _shared_dots(uv, first, other_uv, other, min_dots=1)
        if shared is None:
            continue
        theirs = np.flatnonzero(other.beam_index >= 0)
        a, b = first.beam_index[shared[0]], other.beam_index[shared[1]]
        step = np.stack([b // ny - a // ny, b % ny - a % ny], axis=1)
        steps, counts = np.unique(step, axis=0, return_counts=True)
        dx, dy = (int(v) for v in steps[int(np.argmax(counts))])
        depth = float(np.nanmedian(other.xyz_mm[theirs, 2]))
        candidates.append((dx, dy, (1.0 - share) / len(others), depth))
    logger.info(
        "%d of %d second opinions put the start frame on another surface: its index confidence is lowered "
        "from %.2f to %.2f",
        len(others),
        n_opinions,
        first.offset_confidence,
        first.offset_confidence * share,
    )
    return dataclasses.replace(
        first,
        offset_confidence=first.offset_confidence * share,
        shape_confidence=first.shape_confidence * share,
        offset_candidates=tuple(candidates),
    )


#: The baselines without a search of the global grid offset of their own (RHC adds the paper's search).
_BASELINES_WITHOUT_OFFSET_SEARCH = ("ms", "ga")


#: What the start-frame search asks of a frame's offset confidence when no least confidence is given.
_SEARCH_CONFIDENCE = 0.5


def _start_failure(
    correspondence: Any,
    frame: int,
    rig: Rig,
    depth_range_mm: tuple[float, float] | None,
    method: str = "ours",
    rig_fits_share: float | None = None,
) -> str:
    """Why frame ``frame``'s labelling cannot start the video's tracks (the messages ``label_video`` raises).

    ``rig_fits_share``: the share of the frame's dots that our labeller puts on the rig's beams, where it
    labels the frame (None: not tried, or it does not): then the rig fits and a baseline's failure is its
    own."""
    if correspondence.ambiguous:
        return (
            f"ambiguous grid offset: the labeller found no clear global offset for frame {frame} (confidence "
            f"{correspondence.offset_confidence:.2f}, margin {correspondence.offset_margin:.2f} dots) and "
            "labelled nothing rather than guess: its dots fit several offsets about equally and no visible "
            "end of the grid decides between them"
        )
    from vocalgrid.toolkit.labelling import MAX_LPU_CORRECTION_RAD
    from vocalgrid.toolkit.labelling.roll import MAX_ROLL_DEG

    n_dots = len(correspondence.beam_index)
    share = _on_beams_share(correspondence)
    placed = f"the labeller placed only {share:.0%} of the {n_dots} dots of frame {frame} on the rig's"
    given = int(np.count_nonzero(correspondence.beam_index >= 0))
    misses = given - int(np.count_nonzero(_on_beams(correspondence)))
    if misses > 0:  # labels given that miss their beams by more than the tracker accepts
        gate = _residual_gate(correspondence)
        placed = (
            f"{misses} of the {given} labels the labeller gave frame {frame} miss their beams by more than "
            f"{gate:.2g} px (the rig does not fit them even with its LPU rolled by up to "
            f"±{MAX_ROLL_DEG:g}° and turned by up to {math.degrees(MAX_LPU_CORRECTION_RAD):.1f}° more), so "
            f"only {share:.0%} of its {n_dots} dots lie on the rig's"
        )
    if depth_range_mm is not None:
        return (f"{placed} beams at the given working depths {depth_range_mm[0]:g}–{depth_range_mm[1]:g} mm; "
                "is the depth range right (and the rig the video's)?")
    if method in _BASELINES_WITHOUT_OFFSET_SEARCH and rig_fits_share is not None:
        stage = "mask sweep" if method == "ms" else "grid search anchored at the mask sweep's labels"
        return (
            f"the {method} labeller cannot label frame {frame}: {placed} "
            f"{rig.grid_shape[0]}x{rig.grid_shape[1]} beams, yet the rig fits the frame (our labeller puts "
            f"{rig_fits_share:.0%} of its dots on the beams). {method.upper()} is the seed paper's {stage}, "
            "which takes its global grid offset from the paper's fixed 40–80 mm depth sweep without a search "
            "of its own, and that offset is wrong here. Give --depth-range NEAR,FAR (the tissue's camera "
            "depths, mm), or use --method rhc (the paper's offset search after GA) or ours"
        )
    return (
        f"rig/grid mismatch: {placed} {rig.grid_shape[0]}x{rig.grid_shape[1]} beams; is this the video's rig?"
    )


def _label_start_frame(
    tried: list[int],
    image_of: Callable[[int], np.ndarray],
    dots_of: Callable[[int], np.ndarray],
    glottis: Callable[[np.ndarray], np.ndarray],
    rig: Rig,
    *,
    method: str,
    rng: Any,
    depth_range_mm: tuple[float, float] | None,
    min_confidence: float | None,
    anchor: Anchor | None,
    spacing_px: float,
) -> tuple[int, Any, np.ndarray]:
    """The frame whose labelling starts the video's tracks: the first of ``tried`` that labels (with second
    opinions where its offset is unsure), else, without a stated ``min_confidence``, the best guess among the
    ambiguous ones. Returns ``(frame, correspondence, its dots)``; raises ``ValueError`` with the first
    frame's reason (and how many others failed) when none can.

    ``image_of(f)`` and ``dots_of(f)`` give frame ``f`` and its detected dots; ``glottis(image)`` its mask.
    """
    from vocalgrid.toolkit.labelling import label_frame

    # without a stated least confidence the frames are searched for a sure one, and the best guess is taken
    # (its low confidence reported) when none is
    options = (
        {"min_confidence": _SEARCH_CONFIDENCE if min_confidence is None else float(min_confidence)}
        if method == "ours"
        else {}
    )
    unsure: list[tuple[float, int]] = []  # (decisive confidence, frame) of the frames refused as ambiguous
    failures: list[tuple[int, str]] = []
    for candidate in tried:
        image, candidate_uv = image_of(candidate), dots_of(candidate)

        def label(uv: np.ndarray, image: np.ndarray = image) -> Any:
            return label_frame(uv, rig, method=method, rng=rng, depth_range_mm=depth_range_mm,
                               frame=image if method == "ours" else None,
                               anchor=(anchor.uv_px, anchor.beam) if anchor is not None else None, **options)

        trial = label(candidate_uv)
        if (
            anchor is None
            and method == "ours"
            and (
                not _labels_frame(trial)
                or trial.offset_confidence < _SECOND_OPINION_BELOW
                or (_SECOND_OPINION_ON_CORRECTION and any(trial.lpu_correction_rad))
            )
        ):
            trial = _with_second_opinions(candidate_uv, trial, image, glottis(image), spacing_px, rig, label)
            if (
                min_confidence is not None
                and _labels_frame(trial)
                and trial.decisive_confidence < float(min_confidence)
            ):
                # the second opinions lowered it below the least confidence asked for: refused as ambiguous
                trial = dataclasses.replace(
                    trial,
                    beam_index=np.full_like(trial.beam_index, -1),
                    xyz_mm=np.full_like(trial.xyz_mm, np.nan),
                    residual_px=np.full_like(trial.residual_px, np.nan),
                    ambiguous=True,
                )
        if _labels_frame(trial):
            if failures:
                logger.info(
                    "frame %d could not be labelled (%s); labelled frame %d instead",
                    failures[0][0],
                    failures[0][1],
                    candidate,
                )
            return candidate, trial, candidate_uv
        if trial.ambiguous:
            unsure.append((trial.decisive_confidence, candidate))
        fits = None
        if (
            method in _BASELINES_WITHOUT_OFFSET_SEARCH
            and depth_range_mm is None
            and not trial.ambiguous
            and not failures
        ):
            # is it the rig or the method? our labeller (offset search, working depth from the dots) on the
            # same dots
            ours = label_frame(candidate_uv, rig, method="ours", frame=image)
            fits = _on_beams_share(ours) if _labels_frame(ours) else None
        failures.append((candidate, _start_failure(trial, candidate, rig, depth_range_mm, method, fits)))
    if min_confidence is None and method == "ours" and unsure:
        # nothing sure anywhere: the best guess, labelled and reported with its (low) confidence
        best = max(unsure)[1]
        candidate_uv = dots_of(best)
        trial = label_frame(
            candidate_uv,
            rig,
            method=method,
            rng=rng,
            depth_range_mm=depth_range_mm,
            frame=image_of(best),
            min_confidence=0.0,
        )
        if _labels_frame(trial):
            logger.info(
                "no frame gives a sure grid offset: labelled frame %d with its best one (confidence %.2f)",
                best,
                trial.offset_confidence,
            )
            return best, trial, candidate_uv
    # the most-closed frame's reason (the first tried), and how many other frames were tried
    reason = failures[0][1]
    if len(failures) > 1:
        reason += (f" (and {len(failures) - 1} other frame(s) of the video, frames "
                   f"{', '.join(str(f) for f, _ in failures[1:])}, failed too)")
    raise ValueError(reason)
