"""Synthetic vibrating BM5 folds sampled at known parameters: data with a known answer for tests and
benchmarks.

Not a simulator (that is :mod:`vocalgrid.simulator`): the truth here *is* a BM5, so a fit can recover it
exactly, which is what the tests of the fitting need; the benchmarks use it for the timing only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from vocalgrid.toolkit.geometry import Camera
from vocalgrid.toolkit.vocalfold import M5Profile

from .bm5 import BM5Model
from .fitting import SIDES

__all__ = ["SyntheticFolds", "camera_from_vf_looking_down", "synthetic_folds"]


def camera_from_vf_looking_down(distance_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """``R_cam_from_vf`` (3, 3) and origin (3,) of a fold frame ``distance_mm`` in front of the camera, seen
    from above.

    The fold frame's ``z`` (superior) points at the camera (camera −z), its ``y`` along the image's down
    direction (camera +y), ``x = y × z`` to the image's left.

    Parameters
    ----------
    distance_mm : float
        Distance (mm) of the fold frame's origin from the camera, along the optical axis.

    Returns
    -------
    R_cam_from_vf : (3, 3) float array
        Rotation from vocal-fold to camera coordinates (columns: the fold frame's x, y, z axes in the camera
        frame: camera −x, +y, −z).
    origin_mm : (3,) float array
        The fold frame's origin in the camera frame, ``(0, 0, distance_mm)`` (mm).
    """
    y = np.array([0.0, 1.0, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    R = np.stack([np.cross(y, z), y, z], axis=1)
    return R, np.array([0.0, 0.0, float(distance_mm)])


@dataclass(frozen=True, eq=False)
class SyntheticFolds:
    """A synthetic sequence.

    Attributes
    ----------
    models : dict of str to BM5Model
        The true templates (``left``, ``right``).
    control_nets_vf_mm : dict of str to ndarray of shape (F, n_v, n_u, 3)
        True control nets per frame, vocal-fold frame.
    points_xyz_mm : ndarray of shape (F, N, 3)
        Sampled surface points, camera frame (both folds; NaN rows where removed).
    midline_uv_px : ndarray of shape (F, 2, 2)
        Projected midline end points.
    R_cam_from_vf, origin_mm : ndarray
        The (fixed) vocal-fold frame.
    """

    models: dict[str, BM5Model]
    control_nets_vf_mm: dict[str, np.ndarray]
    points_xyz_mm: np.ndarray
    midline_uv_px: np.ndarray
    R_cam_from_vf: np.ndarray
    origin_mm: np.ndarray


def synthetic_folds(
    camera: Camera,
    *,
    n_frames: int = 50,
    fps: float = 4000.0,
    f0_hz: float = 200.0,
    lateral_amplitude_mm: float = 0.4,
    vertical_amplitude_mm: float = 0.3,
    samples: tuple[int, int] = (12, 12),
    distance_mm: float = 50.0,
    n_u: int = 16,
    n_v: int = 8,
    rng: np.random.Generator | int | None = None,
) -> SyntheticFolds:
    """Two vibrating BM5 folds (nets moved sinusoidally in their medial region), sampled at random parameters.

    Points are drawn per frame at ``samples = (n_along_u, n_along_v)`` jittered parameters over the part a
    camera above sees (the superior surface and the upper medial surface).

    Parameters
    ----------
    camera : Camera
        The camera the midline is projected with (the points are returned in its frame).
    n_frames : int
        Frames F of the sequence.
    fps : float
        Frame rate (Hz).
    f0_hz : float
        Vibration frequency (Hz).
    lateral_amplitude_mm, vertical_amplitude_mm : float
        Amplitudes (mm) of the medial control points' sinusoidal motion along ``x`` (away from the midline for
        positive values) and ``z``; the vertical motion lags the lateral by 1 rad.
    samples : (int, int)
        Points per fold and frame along ``u`` and along ``v`` (jittered on a regular grid).
    distance_mm : float
        Distance of the fold frame from the camera (see :func:`camera_from_vf_looking_down`).
    n_u, n_v : int
        Control points of each BM5 around the profile and along A–P.
    rng : numpy.random.Generator or int or None
        Random generator (or seed) for the parameter jitter.

    Returns
    -------
    SyntheticFolds
        The true templates and per-frame control nets (vocal-fold frame, mm), the sampled points
        (F, 2 · n_along_u · n_along_v, 3) (camera frame, mm; the left fold's first), the projected midline
        end points (F, 2, 2) (px, the same every frame) and the fixed vocal-fold frame.
    """
    rng = np.random.default_rng(rng)
    profile = M5Profile(depth_mm=6.0)
    R, origin = camera_from_vf_looking_down(distance_mm)
    t = np.arange(n_frames) / fps
    points = []
    nets_out = {}
    models = {}
    for name, side in SIDES.items():
        model = BM5Model(profile, side=side, ap_range_mm=(-6.0, 6.0), medial_offset_mm=0.2, n_u=n_u, n_v=n_v)
        models[name] = model
        net = np.array(model.control_net_mm)
        u_controls = np.linspace(0, 1, model.n_u)
        medial = np.exp(-0.5 * ((u_controls - model.landmark_u["medial_tip"]) / 0.1) ** 2)  # (n_u,)
        medial[model.constrained[0]] = 0.0
        medial[0] = 0.0
        along = np.sin(np.pi * np.linspace(0.0, 1.0, model.n_v)) ** 0.5  # (n_v,)
        phase = 2 * np.pi * f0_hz * t
        weight = along[:, None] * medial[None, :]
        nets = np.repeat(net[None], n_frames, axis=0)
        nets[..., 0] += side * lateral_amplitude_mm * np.sin(phase)[:, None, None] * weight
        nets[..., 2] += vertical_amplitude_mm * np.sin(phase - 1.0)[:, None, None] * weight
        nets_out[name] = nets
        nu, nv = samples
        u_max = model.landmark_u["entrance_tangent"]
        for f in range(n_frames):
            uu = (np.arange(nu) + rng.uniform(0.1, 0.9, nu)) / nu * u_max * 0.98 + 0.01
            vv = (np.arange(nv) + rng.uniform(0.1, 0.9, nv)) / nv
            U, V = np.meshgrid(uu, vv)
            xyz_vf = model.point_at(nets[f], U.ravel(), V.ravel())
            if len(points) <= f:
                points.append([])
            points[f].append(xyz_vf @ R.T + origin)
    points_xyz = np.stack([np.concatenate(p) for p in points])
    ends_vf = np.array([[0.0, -6.0, 0.0], [0.0, 6.0, 0.0]])
    midline = camera.project(ends_vf @ R.T + origin)
    return SyntheticFolds(
        models=models,
        control_nets_vf_mm=nets_out,
        points_xyz_mm=points_xyz,
        midline_uv_px=np.repeat(midline[None], n_frames, axis=0),
        R_cam_from_vf=R,
        origin_mm=origin,
    )
