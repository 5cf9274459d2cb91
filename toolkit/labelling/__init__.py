"""Grid correspondence: which laser beam made which dot.

:func:`label_frame` labels the dots of one frame with any of four methods:

- ``"ms"``: the seed paper's epipolar mask sweep (:mod:`.ms`);
- ``"ga"``: mask sweep → global alignment by grid search (:mod:`.ga`);
- ``"rhc"``: mask sweep → global alignment → RANSAC hill climbing of the global offset (:mod:`.rhc`), the
  seed paper's full pipeline;
- ``"ours"``: lattice growth (:mod:`.lattice`), a robust global offset per patch (:mod:`.offsets`) and
  one-to-one epipolar re-assignment (:mod:`.reassign`), put together by :func:`.ours.label_ours`.

The baselines reimplement Henningson et al. (MICCAI 2022) with their constants, without the reference code's
bugs (each module lists what was fixed).

Where the grid offset (the absolute index) is chosen: for one frame in :mod:`.offsets`, per lattice patch
(:func:`.offsets._score_offsets` where the calibration fits the frame, :func:`.offsets._label_patches`
with the LPU turn each offset needs where it misfits; the LPU's roll is measured first, :mod:`.roll`).
:func:`.ours.label_ours` calls them, decides between the first patch's near-tied offsets over the whole
frame (:func:`.ours._whole_frame_choice`) and lets the user's anchor fix the offset
(:func:`.ours._anchored`). For a video, the frame that decides it is picked in
:mod:`vocalgrid.toolkit.tracking.start_frame` (for :func:`vocalgrid.toolkit.tracking.label_video_stream`)
and its labels carried to every other frame by the
tracker, so all frames share one offset. Its calibrated confidence is :mod:`.confidence`'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..checks import as_generator
from ..geometry import Rig
from ._common import (
    CORRECTED_MAX_RESIDUAL_PX,
    MAX_LPU_CORRECTION_RAD,
    Correspondence,
    EpipolarGeometry,
    as_dots,
    check_depth_range,
    corrected_residual_gate,
    corrected_rig,
    finish,
    fit_lpu_correction,
)
from .ga import label_ga
from .ms import label_ms
from .offsets import OffsetChoice
from .ours import label_ours
from .rhc import label_rhc

__all__ = [
    "Correspondence",
    "OffsetChoice",
    "corrected_residual_gate",
    "corrected_rig",
    "fit_lpu_correction",
    "label_frame",
    "METHODS",
    "BASELINE_MAX_GAP_MM",
    "MAX_LPU_CORRECTION_RAD",
    "CORRECTED_MAX_RESIDUAL_PX",
]

#: The labellers :func:`label_frame` offers, baselines first.
METHODS: tuple[str, ...] = ("ms", "ga", "rhc", "ours")

#: The reference code's triangulation filter (computed there but discarded): gap between ray and beam ≤ 5 mm.
BASELINE_MAX_GAP_MM = 5.0

_OPTIONS = {
    "ms": {"sweep_range_mm", "step_mm", "radius_px"},
    "ga": {"sweep_range_mm", "step_mm", "radius_px", "epsilon_px", "n_seeds"},
    "rhc": {
        "sweep_range_mm",
        "step_mm",
        "radius_px",
        "epsilon_px",
        "n_seeds",
        "iterations",
        "samples",
        "random_start_probability",
        "random_start_range",
    },
    "ours": {
        "candidate_gate",
        "growth_gate",
        "along_gate",
        "window",
        "max_iterations",
        "top_offsets",
        "min_component",
        "min_confidence",
    },
}


def label_frame(
    uv_px: np.ndarray,
    rig: Rig,
    *,
    method: str = "ours",
    rng: np.random.Generator | int | None = None,
    depth_range_mm: tuple[float, float] | None = None,
    frame: np.ndarray | None = None,
    anchor: tuple[tuple[float, float], tuple[int, int]] | None = None,
    **options: Any,
) -> Correspondence:
    """Label the laser dots of one frame with the beams of ``rig``.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Detected dot centres (distorted pixels, column/row), finite.
    rig : Rig
        Calibrated camera + LPU.
    method : {"ours", "rhc", "ga", "ms"}
        The labeller; each baseline is the paper's pipeline up to that stage (ms → ga → rhc).
    rng : numpy Generator, int or None
        Randomness of GA's seeds and RHC's samples (``ours`` and ``ms`` are deterministic).
    depth_range_mm : (near, far), optional
        Camera-depth (z, mm) range of the surface. ``ours`` estimates its working depth from the dots when
        it is absent; the baselines then use the published code's 40–80 mm sweep along each beam (the
        paper's text: 50–80 mm of depth, :data:`.ms.BASELINE_MODES`).
    frame : (H, W) array, optional
        The frame the dots were detected in. ``ours`` then also uses the grid's visible edges (where the
        lattice stops inside lit tissue) to choose the global offset; the baselines ignore it.
    anchor : ((u, v), (x, y)), optional
        The user's word on the grid index (``ours`` only): the dot nearest pixel ``(u, v)`` is beam
        ``(x, y)``. It fixes the offset of that dot's lattice patch (reported with confidence 1); where the
        frame labelled without it gives that dot another beam, the LPU turn is fitted to the anchor's
        offset (:func:`~.ours.label_ours`). ``ValueError`` when no dot lies within
        0.4 dot spacings of ``(u, v)`` or the dot is in no lattice patch.
    **options
        Method-specific settings (see :func:`~.ms.label_ms`, :func:`~.ga.label_ga`,
        :func:`~.rhc.label_rhc`, :func:`~.ours.label_ours`); unknown names raise ``ValueError``.

    Returns
    -------
    Correspondence
        ``beam_index`` (M,) (flat ``n = x·Y + y``, -1 = unlabelled) and the triangulated ``xyz_mm`` (M, 3).

    Examples
    --------
    >>> from vocalgrid.toolkit.geometry import Plane, hle_rig
    >>> rig = hle_rig()
    >>> hits = rig.beam_hits(Plane.at_depth(50.0))
    >>> truth = np.flatnonzero(hits.inside)
    >>> result = label_frame(hits.uv_px[truth], rig)
    >>> bool(np.all(result.beam_index == truth))
    True
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not isinstance(rig, Rig):
        raise ValueError(f"rig must be a Rig, got {type(rig).__name__}")
    unknown = set(options) - _OPTIONS[method]
    if unknown:
        raise ValueError(f"unknown option(s) for method {method!r}: {', '.join(sorted(unknown))}")
    uv = as_dots(uv_px)
    depth_range = check_depth_range(depth_range_mm)
    generator = as_generator(rng)
    geometry = EpipolarGeometry(rig)
    if len(uv) == 0:
        return finish(rig, uv, np.empty(0, dtype=np.int64), method)
    if anchor is not None and method != "ours":
        raise ValueError(f"an anchor (the user's grid index) works with method 'ours', not {method!r}")
    if method == "ours":
        anchored = (anchor_dot(uv, anchor[0]), _beam_xy(anchor[1])) if anchor is not None else None
        labels, hypotheses, choice = label_ours(
            uv, rig, depth_range_mm=depth_range, geometry=geometry, frame=frame, anchor=anchored, **options
        )
        if choice is None:
            return finish(rig, uv, labels, method, n_hypotheses=hypotheses)
        return finish(
            rig,
            uv,
            labels,
            method,
            n_hypotheses=hypotheses,
            offset=choice.offset,
            offset_margin=choice.margin,
            offset_confidence=choice.confidence,
            ambiguous=choice.decisive_confidence < options.get("min_confidence", 0.5),
            correct_lpu=any(choice.lpu_correction_rad),
            lpu_start_rad=choice.lpu_correction_rad,
            shape_confidence=choice.shape_confidence,
            equivalent_offsets=choice.equivalent_offsets,
            offset_candidates=choice.candidates,
        )
    ms_options = {k: options[k] for k in ("sweep_range_mm", "step_mm", "radius_px") if k in options}
    labels = label_ms(uv, rig, depth_range_mm=depth_range, geometry=geometry, **ms_options)
    hypotheses = 1
    if method in ("ga", "rhc"):
        ga_options = {k: options[k] for k in ("epsilon_px", "n_seeds") if k in options}
        labels, hypotheses = label_ga(uv, rig, labels, rng=generator, geometry=geometry, **ga_options)
    if method == "rhc":
        rhc_options = {k: options[k] for k in _OPTIONS["rhc"] - _OPTIONS["ga"] if k in options}
        labels, hypotheses = label_rhc(uv, rig, labels, rng=generator, geometry=geometry, **rhc_options)
    return finish(rig, uv, labels, method, max_gap_mm=BASELINE_MAX_GAP_MM, n_hypotheses=hypotheses)


def anchor_dot(uv_px: np.ndarray, at_px: tuple[float, float]) -> int:
    """Index of the dot nearest pixel ``at_px``; ``ValueError`` unless it lies within 0.4 of the distance from
    that dot to its own nearest neighbour (a click about halfway to the next dot could mean either).

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row); at least two.
    at_px : (u, v) float
        The pixel the user pointed at (column, row).

    Returns
    -------
    int
        Index into ``uv_px`` of the nearest dot.

    Raises
    ------
    ValueError
        ``at_px`` is not two finite numbers, there are fewer than two dots, or the nearest dot is too far.
    """
    at = np.asarray(at_px, dtype=float).reshape(-1)
    if at.shape != (2,) or not np.all(np.isfinite(at)):
        raise ValueError(f"an anchor's pixel must be two finite numbers U,V, got {at_px!r}")
    if len(uv_px) < 2:
        raise ValueError("an anchor needs at least two dots in the frame")
    distance = np.linalg.norm(uv_px - at, axis=1)
    dot = int(np.argmin(distance))
    neighbour = float(np.partition(np.linalg.norm(uv_px - uv_px[dot], axis=1), 1)[1])
    if distance[dot] >= 0.4 * neighbour:
        raise ValueError(
            f"no dot lies near the anchor's pixel ({at[0]:g}, {at[1]:g}): the nearest is at "
            f"({uv_px[dot, 0]:.1f}, {uv_px[dot, 1]:.1f}), {distance[dot]:.1f} px away (dots here are "
            f"{neighbour:.1f} px apart)"
        )
    return dot


def _beam_xy(beam: tuple[int, int]) -> tuple[int, int]:
    values = tuple(beam)
    if len(values) != 2 or not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values
    ):
        raise ValueError(f"an anchor's beam must be two whole numbers X,Y, got {beam!r}")
    return int(values[0]), int(values[1])
