"""MS: the seed paper's epipolar mask sweep (Henningson et al. 2022; digest §5.1), as a baseline.

Each beam sweeps a line segment over a depth range; dots within ``radius_px`` of the segment are the beam's
*mask*. Beams are visited in the paper's order (x outer, y from Y−1 down to 0) and greedily take the free
dot of their mask that lies nearest along the beam, which is then removed.

Differences to the reference code (bugs fixed, not design changes): beam ``y = 0`` is swept like every other
beam (the reference skipped it), the sweep uses the rig's distorted projection instead of undistorting the
frame, and "nearest along the beam" replaces "largest image row", which is the same rule for the HLE rig
but also holds for rigs mounted differently.

The sweep range is where the paper's text and its code differ (:data:`BASELINE_MODES`): the code sweeps
40–80 mm *along each beam* (camera depth ≈ 32–71 mm with the HLE mounting), the text gives the working
distance as 50–80 mm. A range that starts far in front of the surface lets the beams visited first take the
dots of beams visited later, and the whole grid comes out shifted by several steps; ``docs/table1.md``
measures this and the other knobs (``order``, ``pick``, ``beams``: experiments, the code's choices by
default).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Rig
from ._common import EpipolarGeometry

__all__ = [
    "label_ms",
    "BASELINE_MODES",
    "SWEEP_RANGE_MM",
    "PAPER_DEPTH_RANGE_MM",
    "SWEEP_STEP_MM",
    "MASK_RADIUS_PX",
    "ORDERS",
    "PICKS",
]

#: The published code's sweep: 40…80 mm along each beam, in 0.5 mm steps, discs of radius 2 px.
SWEEP_RANGE_MM = (40.0, 80.0)
#: The paper's text: the sweep covers the working distance of 50…80 mm (camera depth); see ``docs/table1.md``.
PAPER_DEPTH_RANGE_MM = (50.0, 80.0)
SWEEP_STEP_MM = 0.5
MASK_RADIUS_PX = 2.0

#: Where the paper's text and its published code differ, the baselines can follow either (``docs/table1.md``):
#: keyword arguments of :func:`vocalgrid.toolkit.labelling.label_frame` for the methods ms, ga and rhc (GA and
#: RHC start from MS's labels). ``"paper"``: the sweep covers the text's working distance, 50–80 mm of camera
#: depth (this reproduces the paper's Table 1 for MS and GA); ``"code"``: 40–80 mm along each beam.
BASELINE_MODES: dict[str, dict] = {
    "paper": {"depth_range_mm": PAPER_DEPTH_RANGE_MM},
    "code": {"sweep_range_mm": SWEEP_RANGE_MM},
}

#: Visiting orders of the greedy pick: the code's (x from 0 up, y from Y−1 down) and its reverse.
ORDERS = ("x-ascending", "x-descending")
#: Which dot of its mask a beam takes: ``"nearest"`` along the beam (the code's "largest image row"), or
#: ``"closest"`` to the beam's line (smallest disc distance; ties nearest along the beam).
PICKS = ("nearest", "closest")


def label_ms(
    uv_px: np.ndarray,
    rig: Rig,
    *,
    depth_range_mm: tuple[float, float] | None = None,
    sweep_range_mm: tuple[float, float] = SWEEP_RANGE_MM,
    step_mm: float = SWEEP_STEP_MM,
    radius_px: float = MASK_RADIUS_PX,
    order: str = "x-ascending",
    pick: str = "nearest",
    beams: np.ndarray | None = None,
    geometry: EpipolarGeometry | None = None,
) -> np.ndarray:
    """Greedy mask-sweep labels of the dots ``uv_px`` (M, 2) px.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres (distorted pixels, column/row).
    rig : Rig
        Camera and LPU (grid X × Y).
    depth_range_mm : (near, far), optional
        Camera-depth (z, mm) range to sweep; when given it replaces ``sweep_range_mm``.
    sweep_range_mm : (near, far)
        Range along each beam (mm from the beam's origin), the published code's 40–80 mm by default.
    step_mm, radius_px : float
        Sweep step along the beam (mm) and mask disc radius (px); both positive.
    order : {"x-ascending", "x-descending"}
        Visiting order of the beams (:data:`ORDERS`); the code's is ``"x-ascending"``.
    pick : {"nearest", "closest"}
        Which free dot of its mask a beam takes (:data:`PICKS`); the code's is ``"nearest"``.
    beams : (N,) bool array, optional
        Sweep only these beams (an experiment's knob: e.g. only the beams whose dots are in view); flat
        beam order ``n = x·Y + y``.
    geometry : EpipolarGeometry, optional
        The rig's epipolar geometry, when the caller has it already (built from ``rig`` otherwise).

    Returns
    -------
    (M,) int64 array
        Flat beam index ``n = x·Y + y`` per dot, -1 where no beam took it.

    Raises
    ------
    ValueError
        ``step_mm`` or ``radius_px`` not positive, an unknown ``order`` or ``pick``, or ``beams`` of another
        length than the grid's beams.
    """
    if step_mm <= 0 or radius_px <= 0:
        raise ValueError(f"step_mm and radius_px must be positive, got {step_mm!r}, {radius_px!r}")
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    if pick not in PICKS:
        raise ValueError(f"pick must be one of {', '.join(PICKS)}, got {pick!r}")
    geometry = geometry or EpipolarGeometry(rig)
    origins, directions = geometry.origins_mm, geometry.directions
    n_beams = len(origins)
    swept = np.ones(n_beams, dtype=bool) if beams is None else np.asarray(beams, dtype=bool).reshape(-1)
    if swept.shape != (n_beams,):
        raise ValueError(f"beams must be a ({n_beams},) bool mask, got shape {np.shape(beams)}")
    labels = np.full(len(uv_px), -1, dtype=np.int64)
    if len(uv_px) == 0:
        return labels
    if depth_range_mm is not None:
        # camera depth z → distance along each beam
        near = (depth_range_mm[0] - origins[:, 2]) / directions[:, 2]
        far = (depth_range_mm[1] - origins[:, 2]) / directions[:, 2]
    else:
        near = np.full(n_beams, float(sweep_range_mm[0]))
        far = np.full(n_beams, float(sweep_range_mm[1]))
    n_samples = int(np.floor(np.max(far - near) / step_mm)) + 1
    steps = np.arange(n_samples) * step_mm
    along = near[:, None] + steps[None, :]  # (N, S)
    inside = along <= far[:, None] + 1e-9
    samples_uv = geometry.rig.camera.project(origins[:, None, :] + along[..., None] * directions[:, None, :])
    ok = inside & np.all(np.isfinite(samples_uv), axis=-1) & swept[:, None]
    beam_of_sample, step_of_sample = np.nonzero(ok)
    if beam_of_sample.size == 0:
        return labels
    pairs = cKDTree(samples_uv[ok]).sparse_distance_matrix(cKDTree(uv_px), radius_px, output_type="ndarray")
    if pairs.size == 0:
        return labels
    beam = beam_of_sample[pairs["i"]]
    step = step_of_sample[pairs["i"]]
    dot = pairs["j"]
    # per beam, its mask dots in the order the beam prefers them: nearest-first along the beam, or
    # closest to the beam's line first
    ranking = (
        np.lexsort((pairs["v"], step, beam)) if pick == "nearest" else np.lexsort((step, pairs["v"], beam))
    )
    beam, dot = beam[ranking], dot[ranking]
    starts = np.searchsorted(beam, np.arange(n_beams + 1))
    nx, ny = geometry.grid_shape
    taken = np.zeros(len(uv_px), dtype=bool)
    xs = range(nx) if order == "x-ascending" else range(nx - 1, -1, -1)
    for x in xs:
        for y in (range(ny - 1, -1, -1) if order == "x-ascending" else range(ny)):
            n = x * ny + y
            for candidate in dot[starts[n]:starts[n + 1]]:
                if not taken[candidate]:
                    taken[candidate] = True
                    labels[candidate] = n
                    break
    return labels
