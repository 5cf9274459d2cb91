"""The global grid offset of each lattice patch: which beam index its lattice coordinate (0, 0) is.

The image lattice (:mod:`.lattice`) fixes every dot's grid index up to one integer offset per patch; this
module chooses it. :func:`label_ours <.ours.label_ours>` calls it in one of two ways:

- **The calibration fits the frame** (:func:`_calibration_misfit` says so): :func:`_score_offsets` scores
  every offset of a patch over all its dots by a truncated quadratic of the epipolar residual, plus the empty
  lit places beyond the patch's edges where the offset would put a beam (:class:`_EmptinessEvidence`). The
  result is an :class:`OffsetChoice` with its margin and confidence.
- **The dots miss the calibration's epipolar lines** (a real recording whose LPU sits a little turned):
  :func:`_label_patches` scores each offset together with a correction of the calibration: first a constant
  shift across the lines, then, for the cheapest offsets (pre-ranked by :func:`_affine_cost`), the LPU turn
  fitted to them (:func:`_rotation_scores`). Further patches also pay for depth jumps against the labelled
  dots next to them and for lying far from the frame's depth (:func:`_patch_depths`,
  :func:`_depth_jump_cost`, :func:`_depth_prior_cost`).

Deciding between the offsets the first patch cannot tell apart over the whole frame, and the user's anchor,
are the orchestration's (:func:`.ours._whole_frame_choice`, :func:`.ours._anchored`).
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ._common import EpipolarGeometry, corrected_rig, decisive_confidence, fit_lpu_correction

__all__ = ["OffsetChoice"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class OffsetChoice:
    """The global grid offset of a lattice component and how sure it is.

    Attributes
    ----------
    offset : (int, int)
        Added to the lattice coordinates to give grid indices ``(x, y)``.
    margin : float
        Cost of the runner-up offset minus the winner's, in *dot equivalents* (one dot that misses its beam
        entirely, or two empty places where the offset predicts a dot, cost 1).
    confidence : float
        ``1 / Σ_o exp(−Δ_o)`` over all scored offsets (Δ in dot equivalents): the winner's share if each dot
        equivalent of extra cost makes an offset e times less likely. 1 = unambiguous, 0.5 = a tie of two.
    n_hypotheses : int
        Offsets scored.
    runner_up : (int, int)
        The second-best offset.
    lpu_correction_rad : (float, float, float)
        The LPU rotation (rotation vector, rad) that puts the patch's dots on their beams' epipolar lines
        under this offset, when the frame misfits the calibration (a real recording); zeros otherwise.
    shape_confidence : float
        On such a frame: the summed likelihood share of the offsets (this one included) whose labelling
        triangulates the dots to the same depths (:data:`.ours._SAME_SHAPE_PX`); NaN when not scored.
    equivalent_offsets : tuple of (int, int)
        Those other offsets.
    candidates : tuple of (dx, dy, share, median depth mm)
        On a frame whose offsets were decided over the whole frame: each offset that was labelled in full, as
        its step from this one (grid columns, rows), its likelihood share and the median depth (mm) its
        labels triangulate to; the best first. Empty otherwise.
    """

    offset: tuple[int, int]
    margin: float
    confidence: float
    n_hypotheses: int
    runner_up: tuple[int, int] = (0, 0)
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_confidence: float = math.nan
    equivalent_offsets: tuple[tuple[int, int], ...] = ()
    candidates: tuple[tuple[int, int, float, float], ...] = ()

    @property
    def decisive_confidence(self) -> float:
        """What decides whether to label (:func:`._common.decisive_confidence`)."""
        return decisive_confidence(self.confidence, self.shape_confidence)


def _score_offsets(
    geometry: EpipolarGeometry,
    rays: np.ndarray,
    members: np.ndarray,
    lattice: np.ndarray,
    voted: np.ndarray,
    gate_px: float,
    empties: np.ndarray,
) -> OffsetChoice:
    """Score every offset that puts at least a third of the component inside the grid (plus the voted ones).

    Cost per offset: Σ min(r, gate)² over the component's dots (r the epipolar residual of the shifted
    label; a label off the grid costs gate²), plus gate²/2 for every place just beyond the lattice's edge
    that shows no dot although a dot would be visible there, when the offset puts a beam at that place.
    """
    nx, ny = geometry.grid_shape
    low = -lattice.min(axis=0)
    high = np.array([nx - 1, ny - 1]) - lattice.max(axis=0)
    span_lo = np.minimum(low, high) - (np.array([nx, ny]) // 2)
    span_hi = np.maximum(low, high) + (np.array([nx, ny]) // 2)
    ox, oy = np.meshgrid(
        np.arange(span_lo[0], span_hi[0] + 1), np.arange(span_lo[1], span_hi[1] + 1), indexing="ij"
    )
    offsets = np.unique(
        np.concatenate([np.stack([ox.ravel(), oy.ravel()], axis=1), voted.reshape(-1, 2)]), axis=0
    )
    xy = lattice[None, :, :] + offsets[:, None, :]  # (O, K, 2)
    inside = np.all((xy >= 0) & (xy < (nx, ny)), axis=2)
    enough = inside.mean(axis=1) >= 1.0 / 3.0
    if not enough.any():
        enough = inside.mean(axis=1) >= inside.mean(axis=1).max()
    offsets, xy, inside = offsets[enough], xy[enough], inside[enough]
    flat = np.where(inside, xy[..., 0] * ny + xy[..., 1], 0)
    normalised = rays[members] / rays[members, 2:3]
    r = np.abs(np.einsum("kc,okc->ok", normalised, geometry.plane_normals[flat])) * geometry.focal_px
    r = np.where(inside & np.isfinite(r), np.minimum(r, gate_px), gate_px)
    cost = np.sum(r**2, axis=1) / gate_px**2
    if len(empties):
        beyond = empties[None, :, :] + offsets[:, None, :]
        predicted = np.all((beyond >= 0) & (beyond < (nx, ny)), axis=2)
        cost = cost + 0.5 * predicted.sum(axis=1)
    order = np.argsort(cost, kind="stable")
    best = int(order[0])
    delta = cost - cost[best]
    confidence = float(1.0 / np.sum(np.exp(-delta)))
    if len(order) > 1:
        second = int(order[1])
        margin, runner_up = float(delta[second]), (int(offsets[second, 0]), int(offsets[second, 1]))
    else:
        margin, runner_up = float("inf"), (int(offsets[best, 0]), int(offsets[best, 1]))
    return OffsetChoice(
        offset=(int(offsets[best, 0]), int(offsets[best, 1])), margin=margin, confidence=confidence,
        n_hypotheses=len(offsets), runner_up=runner_up,
    )


#: A place is empty when the frame's dot response there (the most of the 3 × 3 pixels around it) stays under
#: this share of the detector's threshold, although a dot there would give twice the threshold. (Half the
#: threshold missed most of the empty places beside a real grid end in noisy renders: 8 of 23 on one.)
_EMPTY_LOCAL = 1.0
#: A patch side is the grid's end when the first places beyond at least this share of its edge dots (of
#: those whose place would show a dot, and at least ``_END_MIN`` of them) are empty; each empty place beyond
#: such a side then counts, not only those whose next place is empty too. On 48 + 96 ``invivo-moved``
#: renders (4 frames each) this took the exact index from 31 to 40 and from 73 to 86 videos.
_END_SHARE = 0.5
_END_MIN = 3
#: A place counts as empty with no detected dot within this many spacings of it; beyond a patch's edge across
#: an axis it does not span (one column wide: its step there is the frame's), within this many. On 20
#: split-lattice frames of folds seen at about 22° (``label-split-tilted``) the smaller fold's columns were
#: each a patch of their own, and the places predicted between them counted as empty against the right
#: offset (a frame a column off at 0.75; 17 → 18 of 20 exact). 0.6 and 0.75 do the same there.
_EMPTY_CLEAR = 0.4
_UNMEASURED_CLEAR = 0.6


@dataclass(frozen=True, eq=False)
class _EmptinessEvidence:
    """Where a dot would have been seen: the frame's dot SNR map and the tissue brightness.

    A place counts as *empty* when the dots' typical contrast on the tissue there would give at least twice
    the detector's threshold, yet the response there stays under ``_EMPTY_LOCAL`` times it and no detected
    dot is near.
    """

    snr: np.ndarray
    expected_snr: np.ndarray
    tree: cKDTree
    spacing: float

    @classmethod
    def from_frame(cls, frame: np.ndarray, uv_px: np.ndarray, spacing: float) -> _EmptinessEvidence:
        from vocalgrid.toolkit.detection import dot_snr_map

        snr, background = dot_snr_map(frame, spacing)
        height, width = snr.shape
        iu = np.clip(np.round(uv_px[:, 0]).astype(int), 0, width - 1)
        iv = np.clip(np.round(uv_px[:, 1]).astype(int), 0, height - 1)
        # a dot's SNR per unit of background brightness, typical over the detected dots
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = snr[iv, iu] / np.maximum(background[iv, iu], 1e-6)
        ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
        typical = float(np.median(ratio)) if ratio.size else 0.0
        return cls(snr=snr, expected_snr=typical * background, tree=cKDTree(uv_px), spacing=float(spacing))

    def _pixels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Whether each point lies inside the frame (2 px from its border), and its pixel's column and row."""
        height, width = self.snr.shape
        u, v = points[:, 0], points[:, 1]
        inside = (u >= 2) & (u <= width - 3) & (v >= 2) & (v <= height - 3)
        return (
            inside,
            np.clip(np.round(u).astype(int), 1, width - 2),
            np.clip(np.round(v).astype(int), 1, height - 2),
        )

    def seen_at(self, points: np.ndarray, threshold: float = 4.0) -> np.ndarray:
        """Where a dot would be seen (inside the frame, on tissue bright enough), empty or not."""
        inside, iu, iv = self._pixels(points)
        return inside & (self.expected_snr[iv, iu] >= 2.0 * threshold)

    def empty_at(self, points: np.ndarray, threshold: float = 4.0, clear: float = _EMPTY_CLEAR) -> np.ndarray:
        """Where a dot would be seen but none is (none detected within ``clear`` spacings)."""
        _, iu, iv = self._pixels(points)
        local = np.max([self.snr[iv + dv, iu + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=0)
        distance, _ = self.tree.query(points, k=1)
        return (
            self.seen_at(points, threshold)
            & (local < _EMPTY_LOCAL * threshold)
            & (distance > clear * self.spacing)
        )

    def beyond_edges(
        self, members: np.ndarray, lattice: np.ndarray, uv_px: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """Lattice coordinates (E, 2) just beyond the component's edges that are empty: where the next two
        places are, or, on a side where the grid ends (``_END_SHARE``), where the next one is.

        Across an axis the component does not span (a patch one column wide) its step was never measured:
        the frame's basis stands in for it, and on folds seen at an angle that falls between the columns,
        where the next column's dots lie half a step away. There a place counts as empty only with no dot
        within ``_UNMEASURED_CLEAR`` spacings."""
        coords = {tuple(c) for c in lattice[members]}
        found = []
        spans = np.ptp(lattice[members], axis=0) > 0 if len(members) else np.ones(2, dtype=bool)
        for axis in (0, 1):
            clear = _EMPTY_CLEAR if spans[axis] else _UNMEASURED_CLEAR
            for sign in (1, -1):
                step = np.zeros(2, dtype=np.int64)
                step[axis] = sign
                edge = np.array([tuple(lattice[i] + step) not in coords for i in members])
                if not edge.any():
                    continue
                dots = members[edge]
                vector = sign * steps[dots, axis]
                first = self.empty_at(uv_px[dots] + vector, clear=clear)
                second = self.empty_at(uv_px[dots] + 2.0 * vector, clear=clear)
                empty = first & second
                if first.sum() >= max(_END_MIN, _END_SHARE * self.seen_at(uv_px[dots] + vector).sum()):
                    empty = first  # the grid ends here: every empty place beyond it counts
                found.append(lattice[dots[empty]] + step)
        return np.concatenate(found) if found else np.zeros((0, 2), dtype=np.int64)


#: An affine function of the image position must explain the residuals of at least this many dots to say
#: that the LPU is turned (:func:`_affine_share`; the threshold is :data:`.ours._SYSTEMATIC_SHARE`).
_SYSTEMATIC_MIN_DOTS = 30
#: Largest image-space correction of the calibration across the epipolar lines, in spacings, and the cost
#: (dot equivalents) of a correction of one spacing: real recordings miss the published lines by 1–2 spacings.
_MAX_SHIFT = 2.5
_SHIFT_PRIOR = 2.0
#: A depth jump against the labelled neighbours costs half a dot per ``jump_mm``, up to this many times that.
_JUMP_SATURATION = 4.0
#: Spread (in ln depth) of the prior that a further patch lies at the depth of the frame's labelled dots.
_PATCH_DEPTH_SPREAD = 0.2
#: Least share of the largest patch an offset must keep on the grid to count as fitting the calibration.
_INSIDE_SHARE = 0.97
#: Offsets of the largest patch re-scored with a fitted LPU rotation, and the prior on that rotation: dots per
#: squared angle between neighbouring beams (the HLE frames need turns of 2–4 beam angles). Capped at 1.5 dots
#: (so that among large turns the grid's ends decide) it made 3 more of 48 + 96 moved-rig renders exact but
#: put a calibrated invivo-real frame 5 beams off; weaker (0.05) it put 2 of 21 silicone-real videos one beam
#: off. 24 offsets instead of 16 took in the right one that 16 leave out on a split lattice of a 31 × 31 LPU
#: rolled by 7.4° (labelled a column off at confidence 0.98), but a silicone-real render seen at −5° then
#: kept a fitted turn over its own calibration, and DD's candidates and its copy turned by 5° got worse
#: (session 13; not taken).
_ROTATION_CANDIDATES = 16
_ROTATION_PRIOR = 0.25
#: The pre-rank's prior on the turn an offset needs (dots per squared beam angle, the turn measured as the
#: affine field's rms shift over the patch in beam spreads): it breaks the near-ties of the affine costs,
#: which are flat along a row of offsets that a turn trades against and, without it, slightly favour far
#: offsets. That put the right one 17th on the 31 × 31 LPU's split lattice above; with a fifth of the
#: re-score's prior it is among the 16 (0.01 does as well). As strong as the re-score's (0.25), it changed
#: DD's weighed candidates (their depths 1.3 → 1.9 mm apart); the 288 moved-rig renders stay the same at both.
_PRE_RANK_PRIOR = 0.05


def _signed_residual(
    geometry: EpipolarGeometry, rays: np.ndarray, dots: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed epipolar residual (px) of ``dots`` for grid positions ``xy`` (..., K, 2); NaN off the grid."""
    nx, ny = geometry.grid_shape
    inside = np.all((xy >= 0) & (xy < (nx, ny)), axis=-1)
    flat = np.where(inside, xy[..., 0] * ny + xy[..., 1], 0)
    normalised = rays[dots] / rays[dots, 2:3]
    r = np.einsum("kc,...kc->...k", normalised, geometry.plane_normals[flat]) * geometry.focal_px
    return np.where(inside & np.isfinite(r), r, np.nan), inside


def _calibration_misfit(geometry, rays, component, lattice, dots, beams, c, gate_px) -> tuple[float, float]:
    """How the largest patch misses the calibration under its best of the most-voted offsets: the median
    |epipolar residual| (px), and the share of its residuals' variance that an affine function of the image
    position explains (:func:`_affine_share`)."""
    in_c = component[dots] == c
    members = np.flatnonzero(component == c)
    if not in_c.any() or members.size < 4:
        return 0.0, 0.0
    votes = geometry.grid_xy[beams[in_c]] - lattice[dots[in_c]]
    offsets, counts = np.unique(votes, axis=0, return_counts=True)
    top = offsets[np.argsort(-counts, kind="stable")[:5]]
    r, inside = _signed_residual(geometry, rays, members, lattice[members][None] + top[:, None])
    # an offset that puts part of the patch off the grid does not count as a fit: a slightly turned LPU
    # can mimic a whole-grid shift, and then only the grid's extent tells the two apart
    within = np.flatnonzero(inside.mean(axis=1) >= _INSIDE_SHARE)
    if not within.size:
        return float("inf"), 0.0
    with np.errstate(invalid="ignore"):
        miss = np.where(np.isfinite(r[within]), np.abs(r[within]), gate_px)
    medians = np.median(miss, axis=1)
    best = int(np.argmin(medians))
    return float(medians[best]), _affine_share(r[within[best]], rays[members])


def _affine_share(residual: np.ndarray, rays: np.ndarray) -> float:
    """R² of an affine fit of the signed residuals (K,) to the image position of their dots (rays (K, 3)); 0
    with fewer than :data:`_SYSTEMATIC_MIN_DOTS` finite residuals. A well-calibrated frame's residuals are
    noise (simulated: R² ≤ 0.05); an LPU turned by a few beam angles whose grid, shifted by as many beams,
    fits the calibration to a twentieth of a spacing still leaves a residual that varies smoothly over the
    frame (R² ≈ 0.35 on such a render)."""
    finite = np.isfinite(residual)
    if finite.sum() < _SYSTEMATIC_MIN_DOTS:
        return 0.0
    values = residual[finite]
    position = rays[finite, :2] / rays[finite, 2:3]
    design = np.column_stack([np.ones(len(values)), position])
    coefficients, *_ = np.linalg.lstsq(design, values, rcond=None)
    spread = float(np.var(values))
    return float(1.0 - np.var(values - design @ coefficients) / spread) if spread > 0 else 0.0


def _label_patches(geometry, uv_px, rays, patches, order, gate_px, spacing, evidence, min_component,
                   depth_range_mm=None, forced=None, anchor_offset=None):
    """Labels from the image lattice when the calibration misses the frame's dots by a pixel or more.

    The largest patch chooses its offset together with a correction of the calibration. Every offset gets a
    constant shift across the epipolar lines first (up to ``_MAX_SHIFT`` spacings, with a prior against
    large ones). The cheapest offsets, pre-ranked with an affine correction, are then re-scored with the LPU
    turn fitted to them (:func:`_rotation_scores`). A cost counts each dot's corrected residual (truncated at
    the gate), each dot the offset puts off the grid, and the empty lit places beyond the patch's edges where
    the offset puts a beam.

    The first patch is re-gated against the turned LPU. Every further patch, largest first, is scored
    against the turned LPU and also pays for beams already taken, for depth jumps against the labelled
    dots next to it (so patches are linked where one offset explains both) and for lying far deeper or
    nearer than the labelled dots (:func:`_depth_prior_cost`). A patch whose offset is not clear
    stays unlabelled.

    ``forced`` = ``(offset, turn)`` makes the first patch take that offset and LPU turn (no search);
    ``anchor_offset`` makes it take that offset with the turn fitted to it.

    Returns the labels, the offsets scored, the first patch's choice (with its turn), the turned
    :class:`EpipolarGeometry` (None when no turn was fitted) and the first patch's candidates
    ``(offsets, costs, turns)`` (turns per re-scored offset index).
    """
    nx, ny = geometry.grid_shape
    m = len(uv_px)
    labels = np.full(m, -1, dtype=np.int64)
    used = np.zeros(nx * ny, dtype=bool)
    depth = np.full(m, np.nan)
    shift: float | None = None
    choice: OffsetChoice | None = None
    n_hypotheses = 0
    max_shift = _MAX_SHIFT * spacing
    first, corrected = True, False
    candidates = None
    for c in order:
        members = patches.members(int(c))
        if members.size < min_component:
            continue
        coords = patches.coords[members]
        low = -coords.min(axis=0) - np.array([nx, ny]) // 3
        high = np.array([nx - 1, ny - 1]) - coords.max(axis=0) + np.array([nx, ny]) // 3
        ox, oy = np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1), indexing="ij")
        offsets = np.stack([ox.ravel(), oy.ravel()], axis=1)
        if shift is None and anchor_offset is not None:
            offsets = np.array([anchor_offset], dtype=np.int64)
        xy = coords[None] + offsets[:, None]
        r, inside = _signed_residual(geometry, rays, members, xy)
        enough = inside.mean(axis=1) >= (0.5 if anchor_offset is None or shift is not None else 0.2)
        if not enough.any():
            if shift is None and anchor_offset is not None:
                return labels, n_hypotheses, None, None, None
            continue
        offsets, xy, r, inside = offsets[enough], xy[enough], r[enough], inside[enough]
        if shift is None:
            with np.errstate(invalid="ignore"):
                correction = np.clip(np.nanmedian(r, axis=1), -max_shift, max_shift)
        else:
            correction = np.full(len(offsets), shift)
        miss = np.abs(r - correction[:, None])
        cost = np.where(inside & np.isfinite(miss), np.minimum(miss / gate_px, 1.0) ** 2, 1.0).sum(axis=1)
        if shift is None:
            # the calibration is nearly right: a larger correction is less likely (one dot per spacing²/prior)
            cost += _SHIFT_PRIOR * (correction / spacing) ** 2
        flat = np.where(inside, xy[..., 0] * ny + xy[..., 1], 0)
        cost += (inside & used[flat]).sum(axis=1)
        empties = np.zeros((0, 2), dtype=np.int64)
        cost_of_empties = np.zeros(len(offsets))
        if evidence is not None:
            empties = evidence.beyond_edges(members, patches.coords, uv_px, patches.steps)
            if len(empties):
                beyond = empties[None] + offsets[:, None]
                cost_of_empties = 0.5 * np.all((beyond >= 0) & (beyond < (nx, ny)), axis=2).sum(axis=1)
                cost += cost_of_empties
        if shift is not None and np.isfinite(depth).any():
            z = _patch_depths(geometry, rays, members, xy, inside)
            cost += _depth_jump_cost(z, uv_px, members, inside, depth, spacing)
            cost += _depth_prior_cost(z, float(np.nanmedian(depth)))
        rotations: dict[int, tuple[float, float, float]] = {}
        if shift is None and forced is not None:
            match = np.flatnonzero(np.all(offsets == np.asarray(forced[0]), axis=1))
            if not match.size:
                return labels, n_hypotheses, None, None, None
            cost = np.where(np.arange(len(cost)) == match[0], 0.0, np.inf)
            rotations = {int(match[0]): tuple(forced[1])}
        elif shift is None:
            # a constant shift only approximates a turned LPU (its misfit varies across a wide patch): the
            # offsets that fit best get the LPU rotation that fits them, and are scored with it
            cost, rotations = _rotation_scores(
                geometry,
                uv_px,
                rays,
                members,
                offsets,
                xy,
                inside,
                cost,
                cost_of_empties,
                gate_px,
                depth_range_mm=depth_range_mm,
            )
            candidates = (offsets.copy(), cost.copy(), dict(rotations))
        n_hypotheses += len(offsets)
        ranking = np.argsort(cost, kind="stable")
        best = int(ranking[0])
        delta = cost - cost[best]
        confidence = float(1.0 / np.sum(np.exp(-delta)))
        second = int(ranking[1]) if len(ranking) > 1 else best
        scored = OffsetChoice(
            offset=(int(offsets[best, 0]), int(offsets[best, 1])),
            margin=float(delta[second]) if second != best else float("inf"),
            confidence=confidence,
            n_hypotheses=len(offsets),
            runner_up=(int(offsets[second, 0]), int(offsets[second, 1])),
        )
        if choice is None:
            shift = float(correction[best])
            rotation = rotations.get(best, (0.0, 0.0, 0.0))
            scored = dataclasses.replace(scored, lpu_correction_rad=rotation)
            choice = scored
            logger.debug(
                "lattice labelling: offset %s, calibration shift %.2f px, confidence %.2f",
                scored.offset,
                shift,
                confidence,
            )
        elif confidence < 0.5:
            logger.debug(
                "lattice labelling: patch of %d dots left unlabelled (offset %s or %s, confidence %.2f)",
                members.size,
                scored.offset,
                scored.runner_up,
                confidence,
            )
            continue
        good = inside[best] & (miss[best] < gate_px) & ~used[flat[best]]
        if first:
            # the LPU turned to fit the first patch's labels: the other patches are then scored against the
            # corrected lines with no further shift, and the first patch is re-gated against them
            first = False
            if any(rotation):
                corrected = True
                geometry = EpipolarGeometry(corrected_rig(geometry.rig, rotation))
                shift = 0.0
                r_best, _ = _signed_residual(geometry, rays, members, xy[best][None])
                with np.errstate(invalid="ignore"):
                    good = inside[best] & (np.abs(r_best[0]) < gate_px)
        chosen = members[good]
        labels[chosen] = flat[best][good]
        used[flat[best][good]] = True
        depth[chosen] = geometry.beam_depth_mm(rays, chosen, labels[chosen])
    return labels, n_hypotheses, choice, (geometry if corrected else None), candidates


def _affine_cost(uv: np.ndarray, xy: np.ndarray, inside: np.ndarray, rays: np.ndarray, members: np.ndarray,
                 geometry: EpipolarGeometry, gate_px: float) -> np.ndarray:
    """Per offset: the truncated residual cost after the best affine field ``a + b·u + c·v`` is taken off the
    dots' signed epipolar residuals (least squares over the dots on the grid), plus one per dot off it, plus
    :data:`_PRE_RANK_PRIOR` per squared beam spread of the field's rms over those dots (the turn it stands
    for)."""
    r, _ = _signed_residual(geometry, rays, members, xy)
    design = np.stack(
        [np.ones(len(uv)), (uv[:, 0] - uv[:, 0].mean()) / 100.0, (uv[:, 1] - uv[:, 1].mean()) / 100.0], axis=1
    )
    usable = inside & np.isfinite(r)
    weights = usable.astype(float)
    normal = np.einsum("ok,ki,kj->oij", weights, design, design) + 1e-9 * np.eye(3)
    rhs = np.einsum("ok,ki,ok->oi", weights, design, np.where(usable, r, 0.0))
    params = np.linalg.solve(normal, rhs[..., None])[..., 0]
    field = params @ design.T
    miss = np.abs(r - field)
    fit = np.where(usable, np.minimum(miss / gate_px, 1.0) ** 2, 1.0).sum(axis=1)
    rms = np.sqrt(np.sum(weights * field**2, axis=1) / np.maximum(weights.sum(axis=1), 1.0))
    return fit + _PRE_RANK_PRIOR * (rms / geometry._beam_spread_px()) ** 2


def _rotation_scores(
    geometry,
    uv_px,
    rays,
    members,
    offsets,
    xy,
    inside,
    cost,
    cost_of_empties,
    gate_px,
    top: int = _ROTATION_CANDIDATES,
    depth_range_mm: tuple[float, float] | None = None,
):
    """Re-score the ``top`` cheapest offsets of a patch with the LPU rotation fitted to each.

    Each gets: its dots' residuals against the turned LPU (truncated quadratic in gates), one per dot off
    the grid, its empty places beyond the patch's edges (``cost_of_empties``) and a prior on the turn
    (``_ROTATION_PRIOR`` dots per squared angle between neighbouring beams); with ``depth_range_mm`` also one
    per dot the offset puts outside that camera-depth range. A turn by one beam spacing
    can mimic a whole-grid shift by one beam, so only the grid's extent, its visible edges and the prior
    tell such offsets apart, and the confidence says how well they do. Returns the new costs and the
    rotation per re-scored offset index.
    """
    nx, ny = geometry.grid_shape
    m = len(uv_px)
    step_rad = geometry._beam_spread_px() / geometry.focal_px
    cost = cost.copy()
    rotations: dict[int, tuple[float, float, float]] = {}
    # pre-rank with an affine correction of the residual field (what a small turn gives, to first order) and
    # a weak prior on the turn it stands for
    candidates = np.argsort(
        np.minimum(cost, _affine_cost(uv_px[members], xy, inside, rays, members, geometry, gate_px)),
        kind="stable",
    )[:top]
    refined = np.zeros(len(cost), dtype=bool)
    for o in candidates:
        trial = np.full(m, -1, dtype=np.int64)
        ok = inside[o]
        trial[members[ok]] = xy[o, ok, 0] * ny + xy[o, ok, 1]
        rotation = fit_lpu_correction(geometry.rig, uv_px, trial)
        rotations[int(o)] = rotation
        refined[o] = True
        if not any(rotation):
            # no turn within the box fits it: it keeps its constant-shift cost (scored against the lines
            # without the shift and without a turn prior, it could beat offsets whose larger turns fit)
            continue
        turned = EpipolarGeometry(corrected_rig(geometry.rig, rotation))
        r, _ = _signed_residual(turned, rays, members, xy[o][None])
        miss = np.abs(r[0])
        fit = np.where(ok & np.isfinite(miss), np.minimum(miss / gate_px, 1.0) ** 2, 1.0).sum()
        angle = float(np.linalg.norm(rotation))
        cost[o] = fit + cost_of_empties[o] + _ROTATION_PRIOR * (angle / step_rad) ** 2
        if depth_range_mm is not None and ok.any():
            z = turned.beam_depth_mm(rays, members[ok], trial[members[ok]])
            with np.errstate(invalid="ignore"):
                cost[o] += float(np.sum(~((z >= depth_range_mm[0]) & (z <= depth_range_mm[1]))))
    # the offsets left out fit worst even with a constant shift: they are not in the running
    cost[~refined] = np.inf
    if logger.isEnabledFor(logging.DEBUG):
        for o in np.argsort(cost, kind="stable")[:5]:
            logger.debug(
                "  offset %s: cost %.2f (turn %.2f beam angles, empties %.1f)",
                tuple(int(v) for v in offsets[o]),
                cost[o],
                float(np.linalg.norm(rotations[int(o)])) / step_rad,
                cost_of_empties[o],
            )
    return cost, rotations


def _patch_depths(
    geometry: EpipolarGeometry, rays: np.ndarray, members: np.ndarray, xy: np.ndarray, inside: np.ndarray
) -> np.ndarray:
    """(O, N) camera depth (mm) of each of a patch's N ``members`` on its beam under each of O offsets (grid
    coordinates ``xy`` (O, N, 2)); NaN where the beam is off the grid (``inside`` False) or behind."""
    ny = geometry.grid_shape[1]
    z = np.full(inside.shape, np.nan)
    o, n = np.nonzero(inside)
    if o.size:
        z[o, n] = geometry.beam_depth_mm(rays, members[n], xy[o, n, 0] * ny + xy[o, n, 1])
    return z


def _depth_prior_cost(z: np.ndarray, depth_mm: float) -> np.ndarray:
    """Per offset: the prior against a patch far deeper or nearer than the frame's labelled dots (median
    ``depth_mm``), ½ (ln(z / depth_mm) / ``_PATCH_DEPTH_SPREAD``)² dot equivalents for the patch's median
    depth z (from :func:`_patch_depths`): the surfaces of one laryngoscopic frame lie within a few tens of
    per cent of each other's depth, while an offset one beam off along the epipolar lines moves a whole
    patch by a third or more."""
    cost = np.zeros(len(z))
    if not (math.isfinite(depth_mm) and depth_mm > 0):
        return cost
    seen = np.isfinite(z).any(axis=1)
    if seen.any():
        median = np.nanmedian(z[seen], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cost[seen] = np.where(
                median > 0, 0.5 * (np.log(median / depth_mm) / _PATCH_DEPTH_SPREAD) ** 2, 0.0
            )
    return cost


def _depth_jump_cost(
    z: np.ndarray, uv_px, members, inside, depth, spacing, jump_mm: float = 3.0
) -> np.ndarray:
    """Per offset: half a dot for each member whose depth (``z`` of :func:`_patch_depths`) differs by more
    than ``jump_mm`` from the nearest labelled dot within two spacings (linearly less for smaller
    differences; a member behind the camera or beam counts as one ``jump_mm``)."""
    known = np.flatnonzero(np.isfinite(depth))
    distance, nearest = cKDTree(uv_px[known]).query(uv_px[members], k=1, distance_upper_bound=2.0 * spacing)
    close = np.isfinite(distance)
    if not close.any():
        return np.zeros(len(z))
    near_depth = depth[known[nearest[close]]]
    jump = np.where(np.isfinite(z[:, close]), np.abs(z[:, close] - near_depth), jump_mm)
    return 0.5 * np.where(inside[:, close], np.minimum(jump / jump_mm, _JUMP_SATURATION), 0.0).sum(axis=1)
