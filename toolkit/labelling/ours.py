"""Our labeller: the image's own lattice, an outlier-robust global offset per patch, then epipolar
re-assignment.

:func:`label_ours` runs the steps below; this module holds the orchestration, the steps live where named.

1. **Candidates** (here, with :class:`._common.EpipolarGeometry`). Every (dot, beam) pair whose dot lies
   within ``candidate_gate`` grid spacings of the beam's epipolar line (and in front of camera and LPU) is a
   candidate, with its triangulated depth.
2. **The image lattice** (:mod:`.lattice`, seeded from the rig's steps by :func:`_image_lattice`): patches
   of dots with integer *lattice coordinates*, grown from the rig's image step vectors (refined by the dots,
   so perspective, tilt and lens distortion are followed) and cut where a depth step would link a dot of
   another beam. When the lattice is turned against the rig's by more than ``ROLL_FIRST_DEG`` (an LPU
   rolled in its mount), the frame is labelled against the rig rolled by that much (:mod:`.roll`).
3. **Global offset per patch** (:mod:`.offsets`), scored over *all* its dots by a truncated quadratic of
   the epipolar residual: a dot whose shifted label leaves the grid or misses its beam costs the truncation
   value, it does not veto the offset (the paper's RHC rejects any offset that moves a label out of the
   grid). Where the dots miss the calibration's epipolar lines (a real recording; the test is
   :func:`.offsets._calibration_misfit` against ``_MISFIT_SHARE`` and ``_SYSTEMATIC_SHARE``), the offsets
   are scored together with the LPU turn each needs (:func:`.offsets._label_patches`), and those the first
   patch cannot tell apart are decided over the whole frame (:func:`_whole_frame_choice`, here: the grid's
   ends seen beside every patch, and the depth jumps an offset gives grid neighbours). A frame sent
   there by its residual field alone that comes out unsure of its index keeps the calibration's own labels
   where those are sure and near the same points (:func:`_label_calibrated`, here, labels a frame the
   calibration fits). The user's anchor fixes the offset instead (:func:`_anchored`, here).
4. **Re-assignment** (:mod:`.reassign`). The depths of the labelled dots, smoothed over grid neighbours
   (leave-one-out median in a ``(2·window + 1)²`` window), predict where every beam's dot should be. Dots
   and beams are matched one-to-one (Hungarian on each connected block of the gated pairs) with a cost that
   is tight across the epipolar line and loose along it. This repairs locally wrong rows, extends the labels
   to dots the growth missed and rejects spurious dots. It repeats until the labels stop changing; the
   across-line tolerance adapts to the measured residuals.

Nothing depends on a particular rig: spacings, step vectors and working depth come from the rig and the dots.
"""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Rig
from ._common import EpipolarGeometry, corrected_rig, fit_lpu_correction
from .lattice import LatticePatches, build_lattice
from .offsets import OffsetChoice, _calibration_misfit, _EmptinessEvidence, _label_patches, _score_offsets
from .reassign import (
    _beyond_grid,
    _reassign_rounds,
    _residual_for,
    _residual_of_labels,
    _supported,
    _unique_labels,
)
from .roll import compose_rotations, lattice_roll_rad

__all__ = ["label_ours"]

logger = logging.getLogger(__name__)

#: Above this share of the spacing, the median epipolar miss of the best-voted offsets of the largest patch
#: says the calibration does not fit the frame to sub-pixel precision. Simulated frames through their own
#: rig: ≈ 0.01, but up to 0.055 where the surface is seen obliquely (a table1-silicone frame at −15°, whose
#: elongated dots bias the centroids by 0.39 px); real frames and moved rigs (an LPU turned by 0.5° or
#: more): half a spacing and more.
_MISFIT_SHARE = 0.1
#: ... or when an affine function of the image position explains more than this share of the residuals'
#: variance (of at least this many dots): a turned LPU that a shifted grid mimics
#: (:func:`.offsets._affine_share`).
_SYSTEMATIC_SHARE = 0.2
#: Offsets of the first patch within this many dot equivalents of the best are decided over the whole frame
#: (at most this many): labelled in full, each pays for the dots it leaves on beams beyond the grid, for the
#: other patches' empty places where it puts beams...
_TIE_COST = 3.0
_TIE_CANDIDATES = 10
#: ... and pays half a dot for each pair of one-step grid neighbours whose depths differ by more than this
#: share of the depth. Where the glottis splits the lattice and the grid's end beside the larger patch lies
#: beyond the frame, an offset that closes the dark gap (the beams in it given to the dots beyond it) gives
#: such pairs all along the gap; on 20 such frames (moved HLE rigs, fold-like surfaces) it took the exact
#: index from 12 to 19 together with the other patches' empty places below and 10 candidates (6 before).
_JUMP_SHARE = 0.08
_JUMP_PAIR_COST = 0.5
#: ... and half a dot for each dot of the other patches that it leaves unlabelled: the right offset gives
#: every patch its beams, while a wrong one that the first patch cannot tell from it pushes another patch
#: beyond the grid or onto taken beams. On 20 split-lattice frames of folds seen at about 22° (moved HLE rigs)
#: it took the exact index from 14 to 18; with level folds, from 19 to 20.
_STRANDED_COST = 0.5
#: Where the cheapest offset in total is at the edge of those labelled in full, the re-scored offsets one grid
#: step on are labelled in full too, for at most this many steps (a 31 × 31 LPU's split lattice with its
#: whole grid in view: the offsets within the tie cost all stranded 29–136 of the other fold's dots, fewer
#: towards one edge, and the frame was labelled a column off at 0.74).
_WALK_STEPS = 4


#: Offsets whose triangulated points differ from the winner's by less than this many pixels of disparity
#: (median over the dots both label) give the same surface. On the two real HLE frames (at 40 and 68 mm,
#: where half a pixel is about 0.2 and 0.55 mm): 0.02–0.3 mm for steps of the index traded against LPU turns,
#: 1.5–1.8 mm for offsets that differ otherwise.
_SAME_SHAPE_PX = 0.5
#: A frame sent to the fitted-turn path by its residual field alone is labelled with the calibration as it
#: stands when that labels it at least this surely (a silicone-real render seen at −5° through its own rig:
#: residual field R² 0.27, labelled one column off at 0.49 with a turn, exact at 1.00 without; since the
#: pre-rank's turn prior, exact at 1.00 with a turn of 0.11° that the calibration does not need).
_CALIBRATED_SURE = 0.9
#: ... and puts the dots within this many pixels of disparity (median) of the turned labelling's points (that
#: render: 1.4 px, 0.47 mm at 50 mm, for an index one column over).
_CALIBRATED_NEAR_PX = 3.0
#: ... or, when the turned labelling is sure too, gives this share of the dots both label the same beams (that
#: render: 524 of 525).
_SAME_BEAMS_SHARE = 0.99


def label_ours(
    uv_px: np.ndarray,
    rig: Rig,
    *,
    depth_range_mm: tuple[float, float] | None = None,
    candidate_gate: float = 0.3,
    growth_gate: float = 0.35,
    along_gate: float = 0.6,
    window: int = 2,
    max_iterations: int = 10,
    top_offsets: int = 12,
    min_component: int = 4,
    min_confidence: float = 0.5,
    frame: np.ndarray | None = None,
    geometry: EpipolarGeometry | None = None,
    fit_roll: bool = True,
    anchor: tuple[int, tuple[int, int]] | None = None,
    rig_moved: bool = False,
) -> tuple[np.ndarray, int, OffsetChoice | None]:
    """Label the dots ``uv_px`` (M, 2) px with beams of ``rig``.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row), finite.
    rig : Rig
        Camera and LPU (grid X × Y).
    depth_range_mm : (near, far), optional
        Camera depths (z, mm) the surface may have; candidates outside are dropped. Default: no limit (the
        working depth is estimated from the dots).
    candidate_gate : float
        Largest distance of a dot from a beam's epipolar line for a candidate pair, in grid spacings.
    growth_gate : float
        Acceptance radius of a lattice step, in grid spacings.
    along_gate : float
        Largest deviation along the epipolar line from a beam's predicted position, in grid spacings.
    window : int
        Half-width (grid steps) of the neighbourhood whose depths predict a beam's position.
    max_iterations : int
        Re-assignment rounds at most.
    top_offsets : int
        Offsets per component (the most voted) that get the full robust score.
    min_component : int
        Smallest lattice component that gets its own global offset.
    min_confidence : float
        Least confidence (:class:`OffsetChoice`) of the largest component's global offset; below it the
        frame is left unlabelled and the choice reports the ambiguity. Smaller components below it are
        left to the re-assignment (they are labelled only where their neighbours' depths predict them).
    frame : (H, W) array, optional
        The frame the dots came from. With it the grid's own edges count: where the lattice ends inside
        lit tissue that would show a dot, an offset that puts beams beyond that edge is penalised.
    geometry : EpipolarGeometry, optional
        The epipolar geometry of ``rig``, when the caller has it already (built from ``rig`` otherwise).
    fit_roll : bool
        First turn the LPU about its own axis until the rig's predicted lattice has the orientation of the
        image's lattice (:func:`.roll.lattice_roll_rad`), when they differ by more than ``ROLL_FIRST_DEG``: a
        rig whose LPU rolled in its mount since calibration. The roll is part of the returned correction.
    anchor : (dot, (x, y)), optional
        The user's word: dot ``dot`` (an index into ``uv_px``) is beam ``(x, y)``. It fixes the grid offset
        of the dot's lattice patch (confidence 1): when the frame labelled without the anchor already puts
        the dot on that beam, those labels stand; otherwise the LPU turn is fitted to the anchor's offset.
        ``min_confidence`` does not apply.
    rig_moved : bool
        Label as a frame that misfits its calibration (offsets scored with the LPU turn each needs,
        :func:`.offsets._label_patches`) whatever the misfit test says. The rolled-LPU path sets it: a rig
        whose LPU rolled has moved, and its crop and tilt may have moved with it, so a wrong offset can fit
        the rolled rig's lines as closely as the right one (without it, one of 288 ``invivo-moved`` renders
        was two beams off at confidence 1).

    Returns
    -------
    beam_index : (M,) int64
        Flat beam index per dot, -1 = unlabelled.
    n_hypotheses : int
        Offsets scored.
    choice : OffsetChoice or None
        The largest component's global offset with its margin and confidence (None when nothing could be
        scored). Its ``lpu_correction_rad`` (rotation vector, camera frame, rad) is the LPU roll and turn
        fitted, zeros when none.

    Raises
    ------
    ValueError
        With ``anchor``: its beam lies outside the grid, its dot is in no lattice patch of at least
        ``min_component`` dots, or its offset puts too little of the patch on the grid.
    """
    geometry = geometry or EpipolarGeometry(rig)
    m = len(uv_px)
    labels = np.full(m, -1, dtype=np.int64)
    if m == 0:
        return labels, 0, None
    nx, ny = geometry.grid_shape
    rays = geometry.rays(uv_px)
    usable = np.all(np.isfinite(rays), axis=1)
    # one residual matrix for everything: a broad gate first (half the angle between neighbouring beams)
    broad_px = 0.5 * geometry._beam_spread_px()
    dots, beams, residual, depth = geometry.candidate_pairs(rays, broad_px)
    if depth_range_mm is not None:
        depth_ref = 0.5 * (depth_range_mm[0] + depth_range_mm[1])
    elif depth.size:
        depth_ref = float(np.median(depth))
    else:
        logger.debug("no dot lies near any beam's epipolar line; nothing labelled")
        return labels, 0, None
    _, step_x, step_y = geometry.grid_steps_px(depth_ref)
    spacing = geometry.nominal_spacing_px(depth_ref)
    gate_px = candidate_gate * spacing
    if gate_px > broad_px:
        dots, beams, residual, depth = geometry.candidate_pairs(rays, gate_px)
    keep = residual < gate_px
    if depth_range_mm is not None:
        keep &= (depth >= depth_range_mm[0]) & (depth <= depth_range_mm[1])
    dots, beams, residual, depth = dots[keep], beams[keep], residual[keep], depth[keep]
    if dots.size == 0:
        return labels, 0, None

    # ---- 2. lattice growth
    patches = _image_lattice(uv_px, geometry, depth_ref, step_x, step_y, growth_gate)
    lattice, component = patches.coords, patches.patch
    if fit_roll and patches.n_patches:
        roll = lattice_roll_rad(geometry, depth_ref, uv_px[component == 0], patches.basis)
        if roll is not None:
            # the LPU rolled in its mount: label against the rolled rig, whose residual turn is small
            logger.debug(
                "lattice turned by %.2f° against the rig's: labelling with the LPU rolled by as much",
                math.degrees(np.linalg.norm(roll)),
            )
            rolled = corrected_rig(rig, tuple(roll))
            labels, n_hypotheses, choice = label_ours(
                uv_px,
                rolled,
                depth_range_mm=depth_range_mm,
                candidate_gate=candidate_gate,
                growth_gate=growth_gate,
                along_gate=along_gate,
                window=window,
                max_iterations=max_iterations,
                top_offsets=top_offsets,
                min_component=min_component,
                min_confidence=min_confidence,
                frame=frame,
                fit_roll=False,
                anchor=anchor,
                rig_moved=True,
            )
            if choice is not None:
                choice = dataclasses.replace(
                    choice, lpu_correction_rad=compose_rotations(choice.lpu_correction_rad, roll)
                )
            return labels, n_hypotheses, choice

    # ---- 3. a robust global offset per component, largest first; the largest sets the frame's confidence
    evidence = _EmptinessEvidence.from_frame(frame, uv_px, spacing) if frame is not None else None
    sizes = np.bincount(component[component >= 0]) if (component >= 0).any() else np.zeros(0, dtype=int)
    order = np.argsort(-sizes, kind="stable")
    misfit, systematic = (
        _calibration_misfit(geometry, rays, component, lattice, dots, beams, order[0], gate_px)
        if sizes.size
        else (0.0, 0.0)
    )
    # what the fitted-turn path (:func:`.offsets._label_patches`) and the re-assignment after it take
    args = (geometry, uv_px, rays, patches, order, gate_px, spacing, evidence, min_component, depth_range_mm)
    settings = (window, gate_px, along_gate * spacing, spacing, max_iterations)
    if anchor is not None:
        return _anchored(
            anchor,
            dict(
                uv_px=uv_px,
                rig=rig,
                depth_range_mm=depth_range_mm,
                candidate_gate=candidate_gate,
                growth_gate=growth_gate,
                along_gate=along_gate,
                window=window,
                max_iterations=max_iterations,
                top_offsets=top_offsets,
                min_component=min_component,
                frame=frame,
                geometry=geometry,
            ),
            args,
            settings,
            usable,
        )
    calibrated_args = (geometry, uv_px, rays, patches, order, dots, beams, gate_px, evidence, min_component,
                       min_confidence, settings, usable)
    if rig_moved or misfit > _MISFIT_SHARE * spacing or systematic > _SYSTEMATIC_SHARE:
        # the epipolar lines miss the dots by a good part of a pixel or more (a real recording whose LPU sits
        # a little turned against its calibration), or by a residual that varies smoothly over the frame (a
        # turn that a shifted grid mimics): label from the image lattice with a fitted LPU turn
        labels, n_hypotheses, choice = _turned_labelling(args, settings, usable, depth_range_mm)
        if not rig_moved and misfit <= _MISFIT_SHARE * spacing and choice is not None:
            # sent here by the residual field alone: the calibration as it stands may do as well
            plain = _calibration_as_good(labels, choice, calibrated_args)
            if plain is not None:
                return plain[0], n_hypotheses + plain[1], plain[2]
        if choice is not None and choice.decisive_confidence < min_confidence:
            return np.full(m, -1, dtype=np.int64), n_hypotheses, choice
        if choice is not None and choice.confidence < min_confidence:
            logger.info(
                "grid index uncertain (confidence %.2f; offsets %s give the same 3-D points): labelled with "
                "offset %s, shape confidence %.2f",
                choice.confidence,
                list(choice.equivalent_offsets),
                choice.offset,
                choice.shape_confidence,
            )
        return labels, n_hypotheses, choice
    return _label_calibrated(*calibrated_args)


def _turned_labelling(
    args: tuple, settings: tuple, usable: np.ndarray, depth_range_mm: tuple[float, float] | None
) -> tuple[np.ndarray, int, OffsetChoice | None]:
    """Labels from the image lattice with a fitted LPU turn (:func:`.offsets._label_patches`), extended by the
    re-assignment, with the first patch's ties decided over the whole frame (:func:`_whole_frame_choice`) and,
    with ``depth_range_mm``, the labels that the turned LPU triangulates outside those depths dropped."""
    geometry, uv_px, rays = args[0], args[1], args[2]
    labels, n_hypotheses, choice, corrected, candidates = _label_patches(*args)
    labels = _extended(labels, corrected, geometry, uv_px, rays, usable, settings)
    if choice is not None and candidates is not None:
        labels, choice = _whole_frame_choice(args, settings, candidates, labels, choice, usable)
    if depth_range_mm is not None and choice is not None and (labels >= 0).any():
        # the working depths are a constraint: a label the turned LPU triangulates outside them goes
        turned = EpipolarGeometry(corrected_rig(geometry.rig, choice.lpu_correction_rad))
        z = _label_depths(turned, rays, labels)
        with np.errstate(invalid="ignore"):
            labels[(labels >= 0) & ~((z >= depth_range_mm[0]) & (z <= depth_range_mm[1]))] = -1
    return labels, n_hypotheses, choice


def _calibration_as_good(
    labels: np.ndarray, choice: OffsetChoice, calibrated_args: tuple
) -> tuple[np.ndarray, int, OffsetChoice | None] | None:
    """The calibration's own labelling (:func:`_label_calibrated`) of a frame that the residual field alone
    sent to the fitted-turn path, where it needs no turn: it labels the frame surely (``_CALIBRATED_SURE``),
    puts the dots within ``_CALIBRATED_NEAR_PX`` of disparity of the turned labelling's points, and the turned
    labelling (``labels``, ``choice``) is unsure or gives the same beams (a sure turned labelling that differs
    stands). None where the turned labelling stands."""
    geometry, uv_px, rays = calibrated_args[0], calibrated_args[1], calibrated_args[2]
    plain = _label_calibrated(*calibrated_args)
    if plain[2] is None or plain[2].confidence < _CALIBRATED_SURE:
        return None
    both = (plain[0] >= 0) & (labels >= 0)
    agree = both.any() and float(np.mean(plain[0][both] == labels[both])) >= _SAME_BEAMS_SHARE
    if choice.confidence >= _CALIBRATED_SURE and not agree:
        return None
    # the turn as the labels will be triangulated with (refitted to all of them, as ``finish`` does)
    turn = fit_lpu_correction(geometry.rig, uv_px, labels, start_rad=choice.lpu_correction_rad)
    turned = EpipolarGeometry(corrected_rig(geometry.rig, turn))
    near = _same_shape(
        _label_depths(geometry, rays, plain[0]),
        _label_depths(turned, rays, labels),
        geometry.rig,
        tolerance_px=_CALIBRATED_NEAR_PX,
    )
    if not near:
        return None
    logger.debug(
        "the turned labelling (confidence %.2f) is near the calibration's own (%.2f): taking the "
        "calibration's",
        choice.confidence,
        plain[2].confidence,
    )
    return plain


def _label_calibrated(geometry, uv_px, rays, patches, order, dots, beams, gate_px, evidence, min_component,
                      min_confidence, settings, usable) -> tuple[np.ndarray, int, OffsetChoice | None]:
    """Labels where the calibration fits the frame: a robust global offset per lattice patch, largest first
    (:func:`.offsets._score_offsets`; the largest sets the frame's confidence, and below ``min_confidence``
    nothing is labelled), then the epipolar re-assignment. ``dots``, ``beams``: the candidate pairs; the
    rest as :func:`label_ours` has them."""
    window, _, along_gate_px, spacing, max_iterations = settings
    ny = geometry.grid_shape[1]
    lattice, component, knn_steps = patches.coords, patches.patch, patches.steps
    grid_xy = geometry.grid_xy
    labels = np.full(len(uv_px), -1, dtype=np.int64)
    n_hypotheses = 0
    choice: OffsetChoice | None = None
    for c in order:
        members = np.flatnonzero(component == c)
        if members.size < min_component:
            continue
        in_c = component[dots] == c
        if not in_c.any():  # e.g. a cluster of spurious dots far from every epipolar line
            continue
        offsets = grid_xy[beams[in_c]] - lattice[dots[in_c]]
        empties = (
            evidence.beyond_edges(members, lattice, uv_px, knn_steps)
            if evidence is not None
            else np.zeros((0, 2), np.int64)
        )
        scored = _score_offsets(geometry, rays, members, lattice[members], offsets, gate_px, empties)
        n_hypotheses += scored.n_hypotheses
        if choice is None:
            choice = scored
            if scored.confidence < min_confidence:
                logger.info(
                    "global grid offset ambiguous (confidence %.2f, margin %.2f dots): nothing labelled",
                    scored.confidence,
                    scored.margin,
                )
                return labels, n_hypotheses, scored
        elif scored.confidence < min_confidence:
            continue  # a small patch whose offset is not clear: left to the re-assignment below
        xy = lattice[members] + np.asarray(scored.offset)
        r = _residual_for(geometry, rays, members, xy, gate_px)
        good = r < gate_px
        labels[members[good]] = xy[good, 0] * ny + xy[good, 1]
    labels = _unique_labels(labels, _residual_of_labels(geometry, rays, labels))

    # ---- 4. re-assignment from smoothed depths
    labels = _reassign_rounds(
        geometry, uv_px, rays, labels, window, gate_px, along_gate_px, spacing, max_iterations
    )
    labels[~usable] = -1
    return labels, n_hypotheses, choice


def _anchored(anchor: tuple[int, tuple[int, int]], options: dict, args: tuple, settings: tuple,
              usable: np.ndarray) -> tuple[np.ndarray, int, OffsetChoice | None]:
    """Labels whose grid offset the user fixed: dot ``anchor[0]`` is beam ``anchor[1]``.

    The frame is labelled as without the anchor first; where that already puts the dot on that beam, the
    labels stand. Otherwise the anchor's patch takes the offset the anchor says, with the LPU turn fitted to
    it (as on a frame that misfits its calibration), and the other patches follow it. Either way the offset
    is the user's, so its confidence is 1. Raises ``ValueError`` when the anchor's dot lies in no lattice
    patch (the offset of an isolated dot says nothing about the others) or its beam is not in the grid.
    """
    dot, (x, y) = anchor
    geometry, uv_px, rays, patches, order, *_ = args
    min_component = args[8]
    nx, ny = geometry.grid_shape
    if not (0 <= x < nx and 0 <= y < ny):
        raise ValueError(
            f"the anchor's beam ({x}, {y}) is not in the {nx}×{ny} grid (beams 0…{nx - 1}, 0…{ny - 1})"
        )
    patch = int(patches.patch[dot])
    if patch < 0 or patches.members(patch).size < min_component:
        raise ValueError(
            f"the anchor's dot at ({uv_px[dot, 0]:.1f}, {uv_px[dot, 1]:.1f}) px is in no lattice patch of at "
            f"least {min_component} dots: choose a dot inside the regular part of the grid"
        )
    labels, n_hypotheses, choice = label_ours(**options, min_confidence=0.0, fit_roll=False)
    sure = dict(
        confidence=1.0, margin=math.inf, shape_confidence=math.nan, equivalent_offsets=(), candidates=()
    )
    if choice is not None and labels[dot] == x * ny + y:
        return labels, n_hypotheses, dataclasses.replace(choice, **sure)
    order = np.concatenate([[patch], [c for c in order if c != patch]])
    wanted = np.array([x, y]) - patches.coords[dot]
    labels, n, choice, corrected, _ = _label_patches(
        *args[:4], order, *args[5:], anchor_offset=tuple(int(v) for v in wanted)
    )
    if choice is None:
        raise ValueError(
            f"the anchor puts too little of its patch on the grid (offset {tuple(int(v) for v in wanted)}): "
            f"check its beam ({x}, {y})"
        )
    labels = _extended(labels, corrected, geometry, uv_px, rays, usable, settings)
    return labels, n_hypotheses + n, dataclasses.replace(choice, **sure)


def _image_lattice(
    uv_px: np.ndarray,
    geometry: EpipolarGeometry,
    depth_ref: float,
    step_x: np.ndarray,
    step_y: np.ndarray,
    tolerance: float,
) -> LatticePatches:
    """The image's own lattice (:func:`.lattice.build_lattice`), started from the rig's steps at ``depth_ref``
    and gated tightly across each dot's epipolar line (the direction of its nearest beam there)."""
    predicted_uv, _, _ = geometry.grid_steps_px(depth_ref)
    finite = np.flatnonzero(
        np.all(np.isfinite(predicted_uv), axis=1)
        & np.all(np.isfinite(step_x), axis=1)
        & np.all(np.isfinite(step_y), axis=1)
    )
    _, nearest = cKDTree(predicted_uv[finite]).query(uv_px)
    beams = finite[nearest]
    # the rig's steps near the dots' centre start the basis; the dots refine it
    centre = finite[cKDTree(predicted_uv[finite]).query(np.median(uv_px, axis=0))[1]]
    along = geometry.epipolar_direction(np.full(len(beams), depth_ref), beams)
    along = np.where(np.all(np.isfinite(along), axis=1)[:, None], along, np.nan)
    return build_lattice(
        uv_px,
        step_x[centre],
        step_y[centre],
        tolerance=tolerance,
        along=None if np.isnan(along).any() else along,
        max_extent=geometry.grid_shape,
    )


def _extended(
    labels: np.ndarray,
    corrected: EpipolarGeometry | None,
    geometry: EpipolarGeometry,
    uv_px: np.ndarray,
    rays: np.ndarray,
    usable: np.ndarray,
    settings: tuple,
) -> np.ndarray:
    """With the LPU turned to fit, the epipolar re-assignment extends the labels to dots the lattice missed
    (isolated dots, small patches next to labelled ones) as on well-calibrated frames; lone labels are then
    dropped (:func:`.reassign._supported`)."""
    window, gate_px, along_gate_px, spacing, max_iterations = settings
    labels = labels.copy()
    if corrected is not None:
        labels = _reassign_rounds(
            corrected, uv_px, rays, labels, window, gate_px, along_gate_px, spacing, max_iterations
        )
        labels = _supported(labels, uv_px, geometry.grid_shape, spacing)
    labels[~usable] = -1
    return labels


def _depth_jumps(labels: np.ndarray, depth: np.ndarray, grid_shape: tuple[int, int]) -> int:
    """The pairs of one-step grid neighbours, both labelled, whose depths (mm, per dot) differ by more than
    ``_JUMP_SHARE`` of the nearer one's."""
    nx, ny = grid_shape
    grid = np.full((nx, ny), np.nan)
    kept = np.flatnonzero((labels >= 0) & np.isfinite(depth))
    x, y = np.divmod(labels[kept], ny)
    grid[x, y] = depth[kept]
    count = 0
    for a, b in ((grid[1:, :], grid[:-1, :]), (grid[:, 1:], grid[:, :-1])):
        with np.errstate(invalid="ignore"):
            count += int(np.sum(np.abs(a - b) > _JUMP_SHARE * np.fmin(a, b)))
    return count


def _further_patches(patches: LatticePatches, order: np.ndarray, min_component: int):
    """Each lattice patch but the first (in ``order``) of at least ``min_component`` dots: (id, members)."""
    for c in (int(v) for v in order[1:]):
        members = patches.members(c)
        if members.size >= min_component:
            yield c, members


def _stranded_dots(labels: np.ndarray, patches: LatticePatches, order: np.ndarray, min_component: int) -> int:
    """The dots of the lattice patches but the first (of at least ``min_component`` dots) left unlabelled."""
    further = _further_patches(patches, order, min_component)
    return sum(int(np.sum(labels[members] < 0)) for _, members in further)


def _other_patches_empties(
    labels: np.ndarray,
    patches: LatticePatches,
    order: np.ndarray,
    evidence: _EmptinessEvidence | None,
    uv_px: np.ndarray,
    grid_shape: tuple[int, int],
    min_component: int,
    cache: dict[int, np.ndarray],
) -> float:
    """The empty lit places beyond the edges of every patch but the first where its labels put a beam, half
    a dot each (as the first patch's own are counted in its offset's cost): the grid's end beside a smaller
    patch speaks for the whole frame. A patch counts with at least half its dots labelled, most of them at
    one offset. ``cache`` keeps each patch's empty places (they do not depend on the offset)."""
    if evidence is None:
        return 0.0
    nx, ny = grid_shape
    total = 0.0
    for c, members in _further_patches(patches, order, min_component):
        done = members[labels[members] >= 0]
        if done.size < max(2, members.size // 2):
            continue
        votes = np.stack(np.divmod(labels[done], ny), axis=1) - patches.coords[done]
        values, counts = np.unique(votes, axis=0, return_counts=True)
        if counts.max() < 0.5 * done.size:
            continue
        if c not in cache:
            cache[c] = evidence.beyond_edges(members, patches.coords, uv_px, patches.steps)
        if len(cache[c]):
            beyond = cache[c] + values[np.argmax(counts)]
            total += 0.5 * float(np.sum(np.all((beyond >= 0) & (beyond < (nx, ny)), axis=1)))
    return total


def _whole_frame_choice(
    args: tuple,
    settings: tuple,
    candidates: tuple,
    labels: np.ndarray,
    choice: OffsetChoice,
    usable: np.ndarray,
) -> tuple[np.ndarray, OffsetChoice]:
    """Decide between the first patch's offsets that it cannot tell apart over the whole frame.

    Each of the cheapest offsets (within ``_TIE_COST`` dot equivalents of the best, at most
    ``_TIE_CANDIDATES``) labels every patch with its turn and is extended. It then pays for what the whole
    frame says against it, not only the first patch: the dots the re-assignment puts on beams one step beyond
    the grid (:func:`.reassign._beyond_grid`), the empty lit places beyond the other patches' edges where it
    puts beams (:func:`_other_patches_empties`), the grid neighbours it gives a depth jump
    (:func:`_depth_jumps`, ``_JUMP_PAIR_COST`` each) and the other patches' dots it leaves unlabelled
    (:func:`_stranded_dots`, ``_STRANDED_COST`` each). Where the cheapest in total lies at the edge of those
    labelled in full, the re-scored offsets one grid step on are labelled in full too, for up to
    ``_WALK_STEPS`` steps while the total falls. Returns the labels and the choice (with its new confidence)
    of the cheapest in total; ``labels`` and ``choice`` unchanged when there is nothing to decide.
    """
    geometry, uv_px, rays = args[0], args[1], args[2]
    patches, order, evidence, min_component = args[3], args[4], args[7], args[8]
    empties_cache: dict[int, np.ndarray] = {}
    offsets, costs, turns = candidates
    ranked = [
        int(o)
        for o in np.argsort(costs, kind="stable")[:_TIE_CANDIDATES]
        if costs[o] - costs.min() < _TIE_COST and int(o) in turns
    ]
    if len(ranked) < 2:
        return labels, choice
    totals: dict[int, float] = {}
    runs: dict[int, tuple[np.ndarray, OffsetChoice]] = {}
    depths: dict[int, np.ndarray] = {}
    extra: dict[int, float] = {}  # what each offset labelled in full pays on top of its first patch's cost
    tried: set[int] = set()

    def label_in_full(o: int) -> None:
        tried.add(o)
        labels_o, _, choice_o, corrected_o, _ = _label_patches(*args, forced=(tuple(offsets[o]), turns[o]))
        if choice_o is None:
            return
        labels_o = _extended(labels_o, corrected_o, geometry, uv_px, rays, usable, settings)
        beyond = _beyond_grid(corrected_o or geometry, uv_px, rays, labels_o, *settings)
        depths[o] = _label_depths(corrected_o or geometry, rays, labels_o)
        jumps = _depth_jumps(labels_o, depths[o], geometry.grid_shape)
        empties = _other_patches_empties(labels_o, patches, order, evidence, uv_px, geometry.grid_shape,
                                         min_component, empties_cache)
        stranded = _stranded_dots(labels_o, patches, order, min_component)
        extra[o] = beyond + _JUMP_PAIR_COST * jumps + empties + _STRANDED_COST * stranded
        totals[o] = float(costs[o]) + extra[o]
        runs[o] = (labels_o, choice_o)
        logger.debug(
            "  offset %s: %d dots beyond the grid, %d depth jumps, other patches' empties %.1f, %d of their "
            "dots unlabelled, total %.2f",
            tuple(int(v) for v in offsets[o]),
            beyond,
            jumps,
            empties,
            stranded,
            totals[o],
        )

    for o in ranked:
        label_in_full(o)
    # the cheapest in total may lie at the edge of those labelled in full, with the frame's cost still falling
    # beyond it: the re-scored offsets one grid step from it are labelled in full too, while they lower it
    for _ in range(_WALK_STEPS):
        if not totals:
            break
        best = min(totals, key=totals.get)
        beside = np.flatnonzero(np.abs(offsets - offsets[best]).sum(axis=1) == 1)
        further = [int(o) for o in beside if int(o) in turns and int(o) not in tried]
        if not further:
            break
        for o in further:
            label_in_full(o)
        if min(totals, key=totals.get) == best:
            break
    if not totals:
        return labels, choice
    best = min(totals, key=totals.get)
    # the offsets not labelled in full pay at least the least that those labelled in full paid on top
    rest = np.delete(costs, list(totals)) + min(extra.values())
    pool = np.concatenate([np.array(list(totals.values())), rest[np.isfinite(rest)]])
    confidence = float(1.0 / np.sum(np.exp(-(pool - totals[best]))))
    others = {k: v for k, v in totals.items() if k != best}
    runner = min(others, key=others.get) if others else best
    margin = others[runner] - totals[best] if others else choice.margin
    # the offsets that give the winner's surface: their likelihoods add up to the shape's confidence (the
    # offsets not labelled in full count as different)
    same = [o for o in totals if _same_shape(depths[best], depths[o], geometry.rig)]
    shape_confidence = float(
        np.sum(np.exp(-(np.array([totals[o] for o in same]) - totals[best]))) * confidence
    )
    best_labels, best_choice = runs[best]
    equivalent = tuple(sorted(tuple(int(v) for v in offsets[o]) for o in same if o != best))
    shares = {o: float(np.exp(-(totals[o] - totals[best]))) * confidence for o in totals}
    candidates = tuple(
        (
            int(offsets[o][0] - offsets[best][0]),
            int(offsets[o][1] - offsets[best][1]),
            shares[o],
            float(np.nanmedian(depths[o])) if np.isfinite(depths[o]).any() else math.nan,
        )
        for o in sorted(totals, key=lambda o: -shares[o])
    )
    return best_labels, dataclasses.replace(
        best_choice,
        confidence=confidence,
        margin=margin,
        runner_up=tuple(int(v) for v in offsets[runner]),
        n_hypotheses=choice.n_hypotheses,
        shape_confidence=shape_confidence,
        equivalent_offsets=equivalent,
        candidates=candidates,
    )


def _label_depths(geometry: EpipolarGeometry, rays: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(M,) camera depth (mm) of each dot on its labelled beam; NaN where unlabelled."""
    depth = np.full(len(labels), np.nan)
    kept = np.flatnonzero(labels >= 0)
    if kept.size:
        depth[kept] = geometry.beam_depth_mm(rays, kept, labels[kept])
    return depth


def _same_shape(depth_a: np.ndarray, depth_b: np.ndarray, rig: Rig, *, min_common: int = 10,
                tolerance_px: float = _SAME_SHAPE_PX) -> bool:
    """Whether two labellings triangulate the dots they share to the same depths: the median difference is
    under ``tolerance_px`` pixels of disparity (depth per pixel ≈ z² / (f · baseline))."""
    both = np.isfinite(depth_a) & np.isfinite(depth_b)
    if both.sum() < min_common:
        return False
    z = float(np.median(depth_a[both]))
    per_px = z**2 / (float(rig.camera.K[0, 0]) * max(rig.baseline_mm(), 1e-6))
    return float(np.median(np.abs(depth_a[both] - depth_b[both]))) < tolerance_px * per_px
