"""What a calibration's covariance means for the user: each beam's direction and origin uncertainty, the
uncertainty of the camera frame (focal length, principal point), and the triangulation error to expect
over the working depth range, absolute and after the best rigid motion.

The parameters are the 9 intrinsics and the 7 parametric-LPU parameters of
:class:`~vocalgrid.toolkit.calibration.JointCalibration` (``frame_covariance``). The expected error of a
triangulated point is first-order propagation: the pixel of a dot is what the camera really saw, the rig
that turns it into a point is uncertain, ``δX = (∂X/∂θ) δθ`` with ``δθ ~ N(0, Σ)``. "After a rigid fit"
removes, per plane, the part of the error field that a rotation + translation of the whole point set explains
(a frame that is turned or shifted as a whole, which is what principal-point and focal-length errors do): what
is left distorts the shape. Dot-localisation noise at measurement time comes on top of both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.geometry import Camera, ParametricLaserProjector, Plane, Rig
from vocalgrid.toolkit.geometry.triangulation import closest_points_between_lines

__all__ = ["RigUncertainty", "rig_uncertainty"]


@dataclass(frozen=True)
class RigUncertainty:
    """Standard deviations and expected errors of a calibrated rig (1 σ).

    Attributes
    ----------
    std_fx_px, std_fy_px, std_cx_px, std_cy_px : float
    std_origin_mm : (3,) array
        Of the LPU origin (camera x, y, z).
    beam_direction_std_deg : (N,) array
        Per beam, the standard deviation of its direction (angle, degrees), flat order.
    beam_origin_std_mm : float
        Of the common beam origin (root of the trace of its covariance).
    depths_mm : (D,) array
        Depths of the fronto-parallel planes the triangulation error is given for.
    triangulation_mm : (D,) array
        Expected RMS 3-D error of the dots triangulated on each plane.
    triangulation_rigid_mm : (D,) array
        The same after the best rigid motion of each plane's points.
    n_beams : (D,) int array
        Dots inside the image on each plane.
    """

    std_fx_px: float
    std_fy_px: float
    std_cx_px: float
    std_cy_px: float
    std_origin_mm: np.ndarray
    beam_direction_std_deg: np.ndarray
    beam_origin_std_mm: float
    depths_mm: np.ndarray
    triangulation_mm: np.ndarray
    triangulation_rigid_mm: np.ndarray
    n_beams: np.ndarray

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly (the rig file's ``uncertainty`` block)."""
        return {
            "std_fx_px": self.std_fx_px, "std_fy_px": self.std_fy_px, "std_cx_px": self.std_cx_px,
            "std_cy_px": self.std_cy_px, "std_origin_mm": self.std_origin_mm.tolist(),
            "beam_direction_std_deg": self.beam_direction_std_deg.tolist(),
            "beam_direction_std_deg_median": float(np.nanmedian(self.beam_direction_std_deg)),
            "beam_direction_std_deg_max": float(np.nanmax(self.beam_direction_std_deg)),
            "beam_origin_std_mm": self.beam_origin_std_mm,
            "depths_mm": self.depths_mm.tolist(),
            "expected_triangulation_rms_mm": self.triangulation_mm.tolist(),
            "expected_triangulation_rms_after_rigid_fit_mm": self.triangulation_rigid_mm.tolist(),
            "note": "1 sigma from the calibration's covariance; dot-localisation noise at measurement time "
                    "comes on top",
        }  # fmt: skip


def _perturbed(rig: Rig, theta: np.ndarray) -> tuple[Camera, ParametricLaserProjector]:
    cam, p = rig.camera, rig.projector
    assert isinstance(p, ParametricLaserProjector)
    camera = Camera(fx_px=cam.fx_px + theta[0], fy_px=cam.fy_px + theta[1], cx_px=cam.cx_px + theta[2],
                    cy_px=cam.cy_px + theta[3], width_px=cam.width_px, height_px=cam.height_px,
                    distortion=tuple(np.asarray(cam.distortion) + theta[4:9]))  # fmt: skip
    R = Rotation.from_rotvec(theta[12:15]).as_matrix() @ p.R_cam_from_lpu
    projector = ParametricLaserProjector(grid_shape=p.grid_shape, origin_mm=p.origin_mm + theta[9:12],
                                         R_cam_from_lpu=R, beam_spacing_rad=p.beam_spacing_rad + theta[15],
                                         centring=p.centring, mirrored=p.mirrored)  # fmt: skip
    return camera, projector


def _rigid_residual(points: np.ndarray, field: np.ndarray) -> np.ndarray:
    """``field`` (M·3, K) with its least-squares rigid part (rotation about the centroid + translation)
    removed."""
    m = len(points)
    centred = points - points.mean(axis=0)
    basis = np.zeros((m, 3, 6))
    basis[:, :, :3] = np.eye(3)
    # δX = ω × X: columns of −[X]×
    x, y, z = centred.T
    basis[:, 0, 4], basis[:, 0, 5] = z, -y
    basis[:, 1, 3], basis[:, 1, 5] = -z, x
    basis[:, 2, 3], basis[:, 2, 4] = y, -x
    B = basis.reshape(3 * m, 6)
    coef, *_ = np.linalg.lstsq(B, field, rcond=None)
    return field - B @ coef


def rig_uncertainty(rig: Rig, frame_covariance: np.ndarray, depths_mm: Sequence[float]) -> RigUncertainty:
    """Propagate the 16 × 16 covariance of (fx, fy, cx, cy, k1, k2, p1, p2, k3, origin (3), rotation about the
    camera axes (3), α) to beam directions, the origin and the triangulation error on planes at ``depths_mm``.

    Parameters
    ----------
    rig : Rig
        The calibrated rig: an ``opencv5`` camera and a parametric LPU (camera frame, mm).
    frame_covariance : (16, 16) float array
        Covariance of the 9 intrinsics (px, and unitless distortion coefficients) and the 7 LPU parameters
        (origin in mm, small rotations about the camera axes in rad, α in rad), e.g.
        :attr:`JointCalibration.frame_covariance`; symmetrised before use.
    depths_mm : sequence of float
        Depths (camera z, mm) of the fronto-parallel planes to give the triangulation error for. On each,
        the dots are where the rig's beams hit it inside the image.

    Returns
    -------
    RigUncertainty
        1 σ of fx, fy, cx, cy (px) and of the LPU origin (mm, camera axes), each beam's direction (deg, flat
        order), and per depth the expected RMS 3-D error of the triangulated dots (mm; NaN with fewer than
        3 dots in the image), absolute and after the best rigid motion, with the number of dots.

    Raises
    ------
    ValueError
        For a rig without a parametric LPU, or a covariance that is not 16 × 16.
    """
    if not isinstance(rig.projector, ParametricLaserProjector):
        raise ValueError("rig_uncertainty needs a parametric LPU")
    cov = np.asarray(frame_covariance, dtype=float)
    if cov.shape != (16, 16):
        raise ValueError(f"frame_covariance must be 16 × 16, got {cov.shape}")
    cov = 0.5 * (cov + cov.T)
    w, V = np.linalg.eigh(cov)
    root = V * np.sqrt(np.clip(w, 0, None))  # Σ = root rootᵀ
    base = np.sqrt(np.clip(np.diag(cov), 1e-30, None))
    steps = 1e-3 * base
    _, d0 = rig.projector.beams()
    Jd = []
    for k in range(16):
        theta = np.zeros(16)
        theta[k] = steps[k]
        _, p = _perturbed(rig, theta)
        Jd.append((p.beams()[1] - d0) / steps[k])
    Jd = np.stack(Jd, axis=-1)  # (N, 3, 16)
    dir_var = np.einsum("nik,kl,nil->n", Jd, cov, Jd)
    depths = np.asarray(list(depths_mm), dtype=float)
    tri, tri_rigid, counts = [], [], []
    for depth in depths:
        hits = rig.beam_hits(Plane.at_depth(float(depth)))
        seen = hits.inside & np.all(np.isfinite(hits.uv_px), axis=1)
        counts.append(int(seen.sum()))
        if seen.sum() < 3:
            tri.append(math.nan)
            tri_rigid.append(math.nan)
            continue
        uv = hits.uv_px[seen]

        def points(theta: np.ndarray) -> np.ndarray:
            camera, projector = _perturbed(rig, theta)
            o, d = projector.beams()
            rays = camera.unproject(uv)
            rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
            _, _, _, xyz = closest_points_between_lines(np.zeros_like(rays), rays, o[seen], d[seen])
            return xyz

        x0 = points(np.zeros(16))
        E = np.stack(
            [(points(np.eye(16)[k] * steps[k]) - x0).ravel() / steps[k] for k in range(16)], axis=-1
        )  # (3M, 16)
        field = E @ root
        m = len(x0)
        tri.append(float(np.sqrt(np.sum(field**2) / m)))
        tri_rigid.append(float(np.sqrt(np.sum(_rigid_residual(x0, field) ** 2) / m)))
    std = np.sqrt(np.clip(np.diag(cov), 0, None))
    return RigUncertainty(
        std_fx_px=float(std[0]), std_fy_px=float(std[1]), std_cx_px=float(std[2]), std_cy_px=float(std[3]),
        std_origin_mm=std[9:12], beam_direction_std_deg=np.degrees(np.sqrt(np.clip(dir_var, 0, None))),
        beam_origin_std_mm=float(np.sqrt(np.sum(std[9:12] ** 2))), depths_mm=depths,
        triangulation_mm=np.array(tri), triangulation_rigid_mm=np.array(tri_rigid), n_beams=np.array(counts),
    )  # fmt: skip
