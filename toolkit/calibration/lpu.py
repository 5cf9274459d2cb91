"""Camera–LPU calibration from views of a planar board with the laser grid on it: the driver.

:func:`calibrate_lpu` runs the three steps, each in its own module:

1. :mod:`~vocalgrid.toolkit.calibration.laser_views` — observe each view: board pose, laser dots, their
   lattice and their 3-D hits on the board plane (:func:`observe_view`, :func:`observe_points`);
2. :mod:`~vocalgrid.toolkit.calibration.grid_index` — index the grid across views: per-view offsets from the
   consistency of the beam lines (:func:`align_views`), the absolute index from the pattern's edges (or a
   hint, a nominal rig, the centring convention);
3. :mod:`~vocalgrid.toolkit.calibration.beams` — fit the beams: one 3-D line per beam, their common origin
   and the parametric model (:func:`fit_beam_lines`, :func:`common_origin`, :func:`fit_parametric`).

:class:`LaserCalibration`, the result, lives here with the driver that assembles it. The names of the three
modules are re-exported, so ``from vocalgrid.toolkit.calibration.lpu import ...`` keeps working.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vocalgrid.toolkit.geometry import BeamLineLaserProjector, Camera, LaserProjector, Rig

from .beams import BeamLines, ParametricFit, common_origin, fit_beam_lines, fit_parametric
from .boards import BoardNotFound, BoardSpec
from .grid_index import IndexHint, IndexResolution, _absolute_offset, align_views
from .intrinsics import CalibrationError
from .laser_views import LaserView, ViewObservation, board_pose, observe_points, observe_view


__all__ = [
    "LaserView",
    "IndexHint",
    "ViewObservation",
    "BeamLines",
    "ParametricFit",
    "LaserCalibration",
    "IndexResolution",
    "observe_view",
    "observe_points",
    "calibrate_lpu_from_observations",
    "board_pose",
    "align_views",
    "fit_beam_lines",
    "common_origin",
    "fit_parametric",
    "calibrate_lpu",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LaserCalibration:
    """Result of :func:`calibrate_lpu`.

    Attributes
    ----------
    rig : Rig
        Camera with the parametric LPU (the main result).
    rig_beam_lines : Rig
        Camera with the free per-beam lines (beams never seen take the parametric model's line).
    parametric : ParametricFit
    lines : BeamLines
    origin_mm : (3,) array
        Least-squares common point of the free lines.
    origin_spread_mm : (N,) array
        Distance of each free line from ``origin_mm`` (NaN where not fitted).
    views : tuple of ViewObservation
        The views used.
    beam_index : tuple of (M_v,) int arrays
        Flat beam index of each dot per used view (−1: not a lattice dot or rejected).
    rejected_views : dict
        Views not used, with the reason.
    offsets : tuple of (int, int)
        Grid index of each used view's lattice origin.
    index : IndexResolution
        How the absolute grid index was fixed (sources, margin).
    """

    rig: Rig
    rig_beam_lines: Rig
    parametric: ParametricFit
    lines: BeamLines
    origin_mm: np.ndarray
    origin_spread_mm: np.ndarray
    views: tuple[ViewObservation, ...]
    beam_index: tuple[np.ndarray, ...]
    rejected_views: dict[str, str] = field(default_factory=dict)
    offsets: tuple[tuple[int, int], ...] = ()
    index: IndexResolution | None = None

    def summary(self) -> dict[str, object]:
        p = self.parametric.projector
        spread = self.origin_spread_mm[np.isfinite(self.origin_spread_mm)]
        return {
            "views_used": len(self.views),
            "views_rejected": dict(self.rejected_views),
            "beams_fitted": int(self.lines.fitted.sum()),
            "beams": p.n_beams,
            "origin_mm": p.origin_mm.tolist(),
            "central_axis": p.central_axis.tolist(),
            "beam_spacing_rad": p.beam_spacing_rad,
            "beam_spacing_deg": math.degrees(p.beam_spacing_rad),
            "centring": p.centring,
            "mirrored": p.mirrored,
            "point_to_ray_rms_mm": self.parametric.rms_mm,
            "beam_rms_mm_median": float(np.nanmedian(self.parametric.beam_rms_mm)),
            "beam_rms_mm_max": float(np.nanmax(self.parametric.beam_rms_mm)),
            "free_line_rms_mm_median": float(np.nanmedian(self.lines.rms_mm)),
            "origin_spread_mm_rms": float(np.sqrt(np.mean(spread**2))) if spread.size else math.nan,
            "origin_spread_mm_max": float(spread.max()) if spread.size else math.nan,
            "std_origin_mm": self.parametric.std_origin_mm.tolist(),
            "std_rotation_rad": self.parametric.std_rotation_rad.tolist(),
            "std_beam_spacing_rad": self.parametric.std_beam_spacing_rad,
            "view_reprojection_rms_px": {v.name: v.reprojection_rms_px for v in self.views},
            "dots_per_view": {v.name: int((b >= 0).sum()) for v, b in zip(self.views, self.beam_index)},
            "cost_by_centring_mm": dict(self.parametric.cost_by_centring),
            "grid_index": self.index.as_dict() if self.index is not None else None,
        }


# ----------------------------------------------------------------------------------------------- driver


def calibrate_lpu(
    views: Sequence[LaserView],
    camera: Camera,
    board: BoardSpec,
    grid_shape: tuple[int, int],
    *,
    axes: tuple[str, str] = ("-u", "-v"),
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    min_views: int = 3,
    progress: Callable[[str, int, int], None] | None = None,
    complete_corners: bool = True,
) -> LaserCalibration:
    """Calibrate the LPU from board views with the laser grid on.

    Parameters
    ----------
    views : sequence of LaserView
        The board views with the laser grid on (at least ``min_views``): each a board image and, optionally,
        a separate laser image of the same pose.
    camera : Camera
        The calibrated camera (intrinsics and distortion).
    board : BoardSpec
        The calibration board.
    grid_shape : (X, Y)
        Beams of the LPU per axis.
    axes : (str, str)
        Image directions that +x and +y beam indices point towards (see
        :func:`~vocalgrid.toolkit.calibration.grid.index_lattice`); default: +x left, +y up (HLE).
    hint : IndexHint, optional
        Fixes the absolute grid index; by default it comes from the pattern's edges, else from ``nominal``,
        else from the centring convention (see :class:`IndexResolution`).
    nominal : LaserProjector, optional
        A nominal LPU (e.g. the ``hle`` preset's) for the absolute index when no view shows an end of the
        pattern: the offset whose beams are nearest the nominal ones.
    centring : {"auto", "hle", "symmetric"}
        Centring of the parametric model (see :func:`fit_parametric`): ``"auto"`` keeps ``"hle"`` unless
        ``"symmetric"`` fits clearly better.
    min_views : int
        Fewest usable views (≥ 3).
    progress : callable, optional
        ``progress(stage, done, total)``, called with stage ``"views"`` after each view is observed.
    complete_corners : bool
        ChArUco boards: add the corners that OpenCV's interpolation leaves out from each board's pose (see
        :func:`observe_view`).

    Returns
    -------
    LaserCalibration
        The rig with the parametric LPU (origin and ``R_cam_from_lpu`` in the camera frame, mm; α in rad), the
        rig with free per-beam lines, the fits and their statistics, the views used with each dot's flat
        beam index, and the views left out with the reason.

    Raises
    ------
    CalibrationError
        Fewer than ``min_views`` views given, or fewer than ``min_views`` left with a board and a laser grid
        (the message names each view left out and why), or fewer than that aligned across views. A single
        view without a board (``BoardNotFound``) or without a laser grid is left out and reported in
        ``rejected_views``, not raised.
    ValueError
        A view whose image size differs from the camera's.
    """
    min_views = max(3, int(min_views))
    if len(views) < min_views:
        raise CalibrationError(f"LPU calibration needs at least {min_views} views, got {len(views)}")
    observations = []
    failed: dict[str, str] = {}
    for k, view in enumerate(views):
        try:
            observations.append(
                observe_view(view, camera, board, axes=axes, complete_corners=complete_corners)
            )
        except (
            BoardNotFound,
            CalibrationError,
        ) as error:  # a view without a usable board or grid is left out
            failed[view.name] = str(error)
            log.warning("%s", error)
        if progress is not None:
            progress("views", k + 1, len(views))
    if len(observations) < min_views:
        raise CalibrationError(
            f"LPU calibration needs at least {min_views} views with a board and a laser grid, got "
            f"{len(observations)} of {len(views)}: "
            + "; ".join(failed.values())
        )
    result = calibrate_lpu_from_observations(
        observations, camera, grid_shape, hint=hint, nominal=nominal, centring=centring, min_views=min_views
    )
    if failed:
        result = dataclasses.replace(result, rejected_views={**failed, **result.rejected_views})
    return result


def calibrate_lpu_from_observations(
    observations: Sequence[ViewObservation],
    camera: Camera,
    grid_shape: tuple[int, int],
    *,
    hint: IndexHint | None = None,
    nominal: LaserProjector | None = None,
    centring: str = "auto",
    min_views: int = 3,
) -> LaserCalibration:
    """The multi-view part of :func:`calibrate_lpu`, from :func:`observe_view` / :func:`observe_points`
    results.

    Parameters
    ----------
    observations : sequence of ViewObservation
        The observed views (at least ``min_views``): board poses, dots, lattice indices and hits
        (camera frame, mm).
    camera : Camera
        The calibrated camera the observations were made with.
    grid_shape : (X, Y)
        Beams of the LPU per axis.
    hint, nominal, centring, min_views
        As for :func:`calibrate_lpu`.

    Returns
    -------
    LaserCalibration
        As :func:`calibrate_lpu`; ``rejected_views`` holds the views that could not be aligned.

    Raises
    ------
    CalibrationError
        With fewer than ``min_views`` observations or aligned views, or when the beams cannot be fitted.
    """
    min_views = max(3, int(min_views))
    if len(observations) < min_views:
        raise CalibrationError(
            f"LPU calibration needs at least {min_views} views with a laser grid, got {len(observations)}"
        )
    nx, ny = (int(v) for v in grid_shape)
    offsets, problems = align_views(observations)
    used = [i for i, k in enumerate(offsets) if k is not None]
    if len(used) < min_views:
        raise CalibrationError(
            f"only {len(used)} views could be aligned (need {min_views}): "
            + "; ".join(f"{k}: {v}" for k, v in problems.items())
        )
    obs_used = [observations[i] for i in used]
    off_used = [offsets[i] for i in used]
    index_resolution = _absolute_offset(
        obs_used, off_used, camera, (nx, ny), hint, nominal=nominal, centring=centring
    )
    shift = np.asarray(index_resolution.shift, np.int64)
    beam_index, hits = [], []
    for obs, k in zip(obs_used, off_used):
        xy = obs.lattice.ij + k + shift
        inside = obs.lattice.assigned & (xy[:, 0] >= 0) & (xy[:, 0] < nx) & (xy[:, 1] >= 0) & (xy[:, 1] < ny)
        index = np.where(inside, xy[:, 0] * ny + xy[:, 1], -1)
        beam_index.append(index)
        hits.append(obs.hits_xyz_mm)
    lines = fit_beam_lines(beam_index, hits, nx * ny)
    origin, _ = common_origin(lines.points_mm, lines.directions)
    parametric = fit_parametric(
        np.concatenate(beam_index),
        np.concatenate(hits),
        (nx, ny),
        lines=lines,
        origin_mm=origin,
        centring=centring,
    )
    # free lines: beams never fitted take the parametric line
    p_origins, p_dirs = parametric.projector.beams()
    fitted = lines.fitted
    origins = np.where(fitted[:, None], lines.points_mm, p_origins)
    dirs = np.where(fitted[:, None], lines.directions, p_dirs)
    beam_lines = BeamLineLaserProjector(grid_shape=(nx, ny), origins_mm=origins, directions=dirs)
    _, spread = common_origin(lines.points_mm, lines.directions)
    rejected = dict(problems)
    return LaserCalibration(
        rig=Rig(camera=camera, projector=parametric.projector),
        rig_beam_lines=Rig(camera=camera, projector=beam_lines),
        parametric=parametric, lines=lines, origin_mm=origin, origin_spread_mm=spread,
        views=tuple(obs_used), beam_index=tuple(beam_index), rejected_views=rejected,
        offsets=tuple((int(a), int(b)) for a, b in (k + shift for k in off_used)), index=index_resolution,
    )
