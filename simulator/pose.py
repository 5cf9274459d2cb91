"""Where the endoscope looks from: the camera pose relative to the larynx, and its drift and shake over time.

The scene is built in the camera frame (OpenCV, mm), so a pose is the rigid transform ``cam_from_larynx``
that carries larynx-frame points (see :mod:`vocalgrid.simulator.anatomy`: +x patient's left, +y
posterior, +z superior) into the camera frame. The LPU is rigidly attached to the camera, so camera motion
moves the larynx in the camera frame and leaves camera and laser fixed.

At zero angles the camera looks straight down the larynx (camera +z = larynx −z), with the posterior end
towards the bottom of the image (camera +y = larynx +y) and hence the patient's left on the image left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vocalgrid.toolkit.geometry import ParametricLaserProjector, Rig

__all__ = ["CameraPose", "CameraMotion", "RigidTransform", "aim_point_mm", "cam_from_larynx", "pose_track"]

#: Larynx axes in camera coordinates at zero angles: rows are camera x, y, z in larynx coordinates.
_R_CAM_FROM_LARYNX_0 = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


def _rotation(axis: str, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_vector(vector_rad: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by ``|v|`` about ``v``."""
    angle = float(np.linalg.norm(vector_rad))
    if angle < 1e-15:
        return np.eye(3)
    k = vector_rad / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class RigidTransform:
    """``x_cam = R_cam_from_larynx · x_larynx + t_cam_from_larynx_mm``."""

    R_cam_from_larynx: np.ndarray
    t_cam_from_larynx_mm: np.ndarray

    def apply(self, xyz_larynx_mm: np.ndarray) -> np.ndarray:
        """Map (..., 3) larynx-frame points to the camera frame."""
        return xyz_larynx_mm @ self.R_cam_from_larynx.T + self.t_cam_from_larynx_mm

    def matrix(self) -> np.ndarray:
        """The 4 × 4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R_cam_from_larynx
        m[:3, 3] = self.t_cam_from_larynx_mm
        return m


@dataclass(frozen=True)
class CameraPose:
    """Viewing distance and angles of the endoscope relative to the larynx.

    Parameters
    ----------
    distance_mm : float
        Camera depth (z) of the aim point, > 0; laryngoscopy works at about 40–90 mm.
    viewing_angle_rad : float
        Tilt of the larynx about its anterior–posterior axis (side-to-side view angle), |·| < 60°.
    elevation_rad : float
        Tilt about the lateral axis (looking more from the anterior or posterior side), |·| < 60°.
    roll_rad : float
        Rotation of the image about the optical axis.
    aim : {"grid", "image", "between"}
        Put the glottis centre (superior surface, middle of the A–P length) on the laser grid's central
        beam (``"grid"``: the dots land on the folds), on the optical axis (``"image"``: the middle of
        the endoscope's round field), or ``"between"``: ``aim_fraction`` of the way from the optical axis
        to the central beam (at the same depth), as a clinician frames the glottis near the middle with
        the grid over it.
    aim_shift_mm : (float, float)
        Extra shift of the aim point in the camera's x and y (mm).
    aim_fraction : float
        For ``aim = "between"``: 0 = the optical axis, 1 = the grid's central beam.
    """

    distance_mm: float = 65.0
    viewing_angle_rad: float = 0.0
    elevation_rad: float = 0.0
    roll_rad: float = 0.0
    aim: Literal["grid", "image", "between"] = "grid"
    aim_shift_mm: tuple[float, float] = (0.0, 0.0)
    aim_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.distance_mm) and self.distance_mm > 0):
            raise ValueError(f"CameraPose.distance_mm must be positive, got {self.distance_mm!r}")
        for name in ("viewing_angle_rad", "elevation_rad"):
            if not abs(getattr(self, name)) < math.radians(60):
                raise ValueError(f"CameraPose.{name} must lie within ±60°, got {getattr(self, name)!r}")
        if self.aim not in ("grid", "image", "between"):
            raise ValueError(f"CameraPose.aim must be 'grid', 'image' or 'between', got {self.aim!r}")
        if not (math.isfinite(self.aim_fraction) and -1.0 <= self.aim_fraction <= 2.0):
            raise ValueError(f"CameraPose.aim_fraction must lie in [-1, 2], got {self.aim_fraction!r}")


@dataclass(frozen=True)
class CameraMotion:
    """Slow drift and small shake of the endoscope over the video (camera frame).

    Parameters
    ----------
    drift_mm_per_s : (float, float, float)
        Constant velocity of the larynx relative to the camera (mm/s); 1 mm/s moves 0.25 µm per frame.
    drift_rad_per_s : (float, float, float)
        Constant angular velocity (rotation vector per second).
    shake_mm : float
        RMS amplitude of a smooth random translation (mm), ≥ 0.
    shake_hz : float
        Highest frequency in the shake (Hz), > 0: hand tremor is 4–12 Hz.
    """

    drift_mm_per_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drift_rad_per_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shake_mm: float = 0.0
    shake_hz: float = 8.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.shake_mm) and self.shake_mm >= 0):
            raise ValueError(f"CameraMotion.shake_mm must be ≥ 0, got {self.shake_mm!r}")
        if not (math.isfinite(self.shake_hz) and self.shake_hz > 0):
            raise ValueError(f"CameraMotion.shake_hz must be positive, got {self.shake_hz!r}")

    @property
    def is_static(self) -> bool:
        return self.shake_mm == 0 and not any(self.drift_mm_per_s) and not any(self.drift_rad_per_s)


def aim_point_mm(rig: Rig, pose: CameraPose) -> np.ndarray:
    """Camera-frame point where the glottis centre is placed."""
    depth = pose.distance_mm
    if pose.aim == "between":
        on_axis = np.array([0.0, 0.0, depth])
        on_grid = aim_point_mm(rig, CameraPose(distance_mm=depth, aim="grid"))
        return (
            on_axis
            + pose.aim_fraction * (on_grid - on_axis)
            + np.array([pose.aim_shift_mm[0], pose.aim_shift_mm[1], 0.0])
        )
    if pose.aim == "grid":
        projector = rig.projector
        if isinstance(projector, ParametricLaserProjector):
            origin, axis = projector.origin_mm, projector.central_axis
        else:
            origins, directions = projector.beams()
            origin, axis = origins.mean(axis=0), directions.mean(axis=0)
            axis = axis / np.linalg.norm(axis)
        point = origin + (depth - origin[2]) / axis[2] * axis
    else:
        point = np.array([0.0, 0.0, depth])
    return point + np.array([pose.aim_shift_mm[0], pose.aim_shift_mm[1], 0.0])


def cam_from_larynx(rig: Rig, pose: CameraPose, glottis_centre_mm: np.ndarray) -> RigidTransform:
    """The transform putting the larynx-frame point ``glottis_centre_mm`` at :func:`aim_point_mm`."""
    rotation = (
        _rotation("z", pose.roll_rad)
        @ _R_CAM_FROM_LARYNX_0
        @ _rotation("y", pose.viewing_angle_rad)
        @ _rotation("x", pose.elevation_rad)
    )
    translation = aim_point_mm(rig, pose) - rotation @ np.asarray(glottis_centre_mm, dtype=float)
    return RigidTransform(R_cam_from_larynx=rotation, t_cam_from_larynx_mm=translation)


@dataclass(frozen=True)
class _Shake:
    amplitudes_mm: np.ndarray  # (K, 3)
    frequencies_hz: np.ndarray  # (K,)
    phases_rad: np.ndarray  # (K, 3)

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        arg = 2 * np.pi * self.frequencies_hz[None, :, None] * t_s[:, None, None] + self.phases_rad[None]
        return np.sum(self.amplitudes_mm[None] * np.sin(arg), axis=1)


def pose_track(
    base: RigidTransform, motion: CameraMotion, t_s: np.ndarray, *, rng: np.random.Generator | None = None
) -> list[RigidTransform]:
    """The pose at each time ``t_s`` (s): ``base`` moved by drift and shake (applied in the camera frame).

    The shake is a sum of 8 sinusoids per axis with random frequencies up to ``shake_hz`` and random phases
    from ``rng`` (required when ``shake_mm > 0``), scaled to the requested RMS amplitude.
    """
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    if motion.is_static:
        return [base] * len(t_s)
    shake = np.zeros((len(t_s), 3))
    if motion.shake_mm > 0:
        if rng is None:
            raise ValueError("pose_track needs an rng when CameraMotion.shake_mm > 0")
        k = 8
        frequencies = rng.uniform(0.2, 1.0, k) * motion.shake_hz
        phases = rng.uniform(0, 2 * np.pi, (k, 3))
        # each axis: RMS of a sum of k unit sinusoids is sqrt(k/2)
        amplitudes = np.full((k, 3), motion.shake_mm / math.sqrt(k / 2))
        shake = _Shake(amplitudes, frequencies, phases)(t_s)
    drift = np.asarray(motion.drift_mm_per_s, float)[None, :] * t_s[:, None]
    poses = []
    for i, t in enumerate(t_s):
        delta = _rotation_vector(np.asarray(motion.drift_rad_per_s, float) * t)
        poses.append(
            RigidTransform(
                R_cam_from_larynx=delta @ base.R_cam_from_larynx,
                t_cam_from_larynx_mm=delta @ base.t_cam_from_larynx_mm + drift[i] + shake[i],
            )
        )
    return poses
