"""Calibration metrics: an estimated rig against the true one (camera intrinsics, distortion, LPU).

All errors are *estimated − true* where signed. Beams are compared by their flat index (the labelling
must agree, which is what a calibration has to get right).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from vocalgrid.toolkit.geometry import Camera, ParametricLaserProjector, Plane, Rig
from vocalgrid.toolkit.geometry.triangulation import closest_points_between_lines

__all__ = [
    "CalibrationErrors",
    "calibration_errors",
    "distortion_difference_px",
    "lines_common_point",
    "rigid_fit_rms",
]


@dataclass(frozen=True)
class CalibrationErrors:
    """How far an estimated rig is from the truth.

    Attributes
    ----------
    fx_px, fy_px, cx_px, cy_px : float
        Signed intrinsic errors (px).
    distortion_px : float
        Largest difference of the distortion displacement field over the image (px), see
        :func:`distortion_difference_px`.
    beam_angle_deg_median, beam_angle_deg_max : float
        Angle between estimated and true beam directions, per beam (degrees).
    origin_mm : float
        Distance between the estimated and true beam origins (common point of the lines for free lines).
    beam_spacing_rad : float
        Signed α error (NaN unless both LPUs are parametric).
    triangulation_rms_mm : float
        RMS 3-D error of triangulating the true dots on a held-out plane with the estimated rig.
    triangulation_max_mm : float
    held_out_depth_mm : float
    n_beams_triangulated : int
    triangulation_rigid_rms_mm : float
        RMS after the best rigid motion (rotation + translation) of the triangulated points onto the true
        ones: what is left when a frame that is turned or shifted as a whole is forgiven (shape error).
    held_out_tilt_deg : float
        Tilt of the held-out plane about the camera x axis.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion_px: float
    beam_angle_deg_median: float
    beam_angle_deg_max: float
    origin_mm: float
    beam_spacing_rad: float
    triangulation_rms_mm: float
    triangulation_max_mm: float
    held_out_depth_mm: float
    n_beams_triangulated: int
    triangulation_rigid_rms_mm: float = math.nan
    held_out_tilt_deg: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def distortion_difference_px(estimated: Camera, truth: Camera, *, step_px: float = 4.0) -> float:
    """Largest difference between two cameras' distortion displacement fields over the true image.

    The displacement of a pixel is ``uv − K·undistort(K⁻¹·uv)`` (where the ideal pinhole would have put
    the point, each camera with its own K); compared on a grid of ``step_px`` over the true image.

    Parameters
    ----------
    estimated, truth : Camera
        The two cameras; the grid covers ``truth``'s image, from its edges at -0.5 px to ``W - 0.5`` /
        ``H - 0.5`` px.
    step_px : float
        Grid spacing (px) in both image directions.

    Returns
    -------
    float
        Largest norm (px) of the difference of the two displacement fields over the grid points, ignoring
        points where a camera's distortion cannot be inverted; NaN when it can be inverted nowhere.
    """
    us = np.arange(-0.5, truth.width_px - 0.5 + 1e-9, step_px)
    vs = np.arange(-0.5, truth.height_px - 0.5 + 1e-9, step_px)
    uv = np.stack(np.meshgrid(us, vs), axis=-1).reshape(-1, 2)

    def displacement(cam: Camera) -> np.ndarray:
        ray = cam.unproject(uv)
        ideal = cam.normalized_to_pixels(ray[:, :2] / ray[:, 2:3])
        return uv - ideal

    diff = np.linalg.norm(displacement(estimated) - displacement(truth), axis=1)
    return float(np.nanmax(diff)) if np.any(np.isfinite(diff)) else math.nan


def lines_common_point(origins_mm: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Least-squares common point of lines (N, 3) / unit (N, 3).

    Parameters
    ----------
    origins_mm : (N, 3) float array
        A point on each line (mm), any common frame (e.g. the camera frame).
    directions : (N, 3) float array
        Unit direction of each line (not normalised here).

    Returns
    -------
    (3,) float array
        The point (mm, same frame) with the smallest sum of squared perpendicular distances to the lines.

    Raises
    ------
    numpy.linalg.LinAlgError
        When the point is not determined (fewer than two lines, or all lines parallel).
    """
    projector = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.solve(projector.sum(axis=0), np.einsum("nij,nj->i", projector, origins_mm))


def rigid_fit_rms(points: np.ndarray, reference: np.ndarray) -> float:
    """RMS distance between ``reference`` and ``points`` after the best rigid motion of ``points`` (Kabsch).

    Parameters
    ----------
    points, reference : (N, 3) float array
        Corresponding 3-D points (e.g. triangulated and true, mm, same frame); rows where either holds a
        non-finite value are left out.

    Returns
    -------
    float
        RMS of the remaining distances (units of the inputs, e.g. mm) after the rotation (proper, no
        reflection) and translation that minimise it; NaN with fewer than three usable pairs.
    """
    ok = np.all(np.isfinite(points), axis=1) & np.all(np.isfinite(reference), axis=1)
    p, q = points[ok], reference[ok]
    if len(p) < 3:
        return math.nan
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    u, _, vt = np.linalg.svd(pc.T @ qc)
    sign = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    moved = pc @ R.T
    return float(np.sqrt(np.mean(np.sum((moved - qc) ** 2, axis=1))))


def calibration_errors(
    estimated: Rig, truth: Rig, *, held_out_depth_mm: float = 65.0, held_out_tilt_deg: float = 0.0
) -> CalibrationErrors:
    """Compare an estimated rig with the truth.

    Parameters
    ----------
    estimated, truth : Rig
        Same image size and grid shape.
    held_out_depth_mm : float
        Depth (on the optical axis) of the plane on which the true dots are triangulated with the estimated
        rig.
    held_out_tilt_deg : float
        Tilt of that plane about the camera x axis (degrees; 0: fronto-parallel).

    Returns
    -------
    CalibrationErrors
        Signed errors are estimated − true; the triangulation errors are NaN (and
        ``n_beams_triangulated`` 0) when no true beam hits the held-out plane inside the image.

    Raises
    ------
    ValueError
        If the grid shapes or image sizes differ.
    """
    if estimated.grid_shape != truth.grid_shape:
        raise ValueError(f"grid shapes differ: estimated {estimated.grid_shape}, truth {truth.grid_shape}")
    if estimated.camera.image_size_px != truth.camera.image_size_px:
        raise ValueError(
            f"image sizes differ: estimated {estimated.camera.image_size_px}, truth "
            f"{truth.camera.image_size_px}"
        )
    ce, ct = estimated.camera, truth.camera
    eo, ed = estimated.beams()
    to, td = truth.beams()
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(ed, td), axis=1), np.sum(ed * td, axis=1)))
    ep, tp = estimated.projector, truth.projector
    e_origin = ep.origin_mm if isinstance(ep, ParametricLaserProjector) else lines_common_point(eo, ed)
    t_origin = tp.origin_mm if isinstance(tp, ParametricLaserProjector) else lines_common_point(to, td)
    alpha = (
        ep.beam_spacing_rad - tp.beam_spacing_rad
        if isinstance(ep, ParametricLaserProjector) and isinstance(tp, ParametricLaserProjector)
        else math.nan
    )
    tilt = math.radians(held_out_tilt_deg)
    plane = Plane(
        point_mm=np.array([0.0, 0.0, held_out_depth_mm]),
        normal=np.array([0.0, -math.sin(tilt), math.cos(tilt)]),
    )
    hits = truth.beam_hits(plane)
    seen = hits.inside
    n = int(seen.sum())
    if n:
        rays = ce.unproject(hits.uv_px[seen])
        _, _, _, xyz = closest_points_between_lines(np.zeros_like(rays), rays, eo[seen], ed[seen])
        err = np.linalg.norm(xyz - hits.xyz_mm[seen], axis=1)
        tri_rms, tri_max = float(np.sqrt(np.nanmean(err**2))), float(np.nanmax(err))
        tri_rigid = rigid_fit_rms(xyz, hits.xyz_mm[seen])
    else:
        tri_rms = tri_max = tri_rigid = math.nan
    return CalibrationErrors(
        fx_px=ce.fx_px - ct.fx_px,
        fy_px=ce.fy_px - ct.fy_px,
        cx_px=ce.cx_px - ct.cx_px,
        cy_px=ce.cy_px - ct.cy_px,
        distortion_px=distortion_difference_px(ce, ct),
        beam_angle_deg_median=float(np.median(angle)),
        beam_angle_deg_max=float(np.max(angle)),
        origin_mm=float(np.linalg.norm(e_origin - t_origin)),
        beam_spacing_rad=float(alpha),
        triangulation_rms_mm=tri_rms,
        triangulation_max_mm=tri_max,
        held_out_depth_mm=float(held_out_depth_mm),
        n_beams_triangulated=n,
        triangulation_rigid_rms_mm=tri_rigid,
        held_out_tilt_deg=float(held_out_tilt_deg),
    )

