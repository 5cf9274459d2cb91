"""A rig is a camera plus a rigidly attached laser projection unit, both in the camera frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..checks import as_float_array, require_finite
from .camera import Camera
from .projector import LaserProjector, ParametricLaserProjector
from .triangulation import Triangulation, triangulate

__all__ = ["Plane", "Rig", "BeamPlaneHits", "EpipolarSegments", "GridFootprint"]

#: Default camera-depth range (mm) for epipolar segments: the working distances of laryngoscopy.
DEFAULT_DEPTH_RANGE_MM = (40.0, 90.0)


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``{p : normal·p = normal·point_mm}`` in the camera frame.

    Parameters
    ----------
    point_mm : (3,) array
        Any point on the plane (mm).
    normal : (3,) array
        Normal (normalised on construction; its sign does not matter for intersections).
    """

    point_mm: np.ndarray
    normal: np.ndarray

    def __post_init__(self) -> None:
        point = as_float_array(self.point_mm, (3,), "Plane.point_mm")
        normal = as_float_array(self.normal, (3,), "Plane.normal")
        require_finite(point, "Plane.point_mm")
        require_finite(normal, "Plane.normal")
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise ValueError("Plane.normal must not be the zero vector")
        object.__setattr__(self, "point_mm", point)
        object.__setattr__(self, "normal", normal / length)

    @classmethod
    def at_depth(cls, depth_mm: float) -> Plane:
        """The fronto-parallel plane ``z = depth_mm`` (camera frame)."""
        return cls(point_mm=np.array([0.0, 0.0, float(depth_mm)]), normal=np.array([0.0, 0.0, 1.0]))

    def intersect(self, origins_mm: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Line parameters and points where lines ``origin + s·direction`` meet the plane.

        Returns ``(s_mm (N,), xyz_mm (N, 3))``; NaN for lines parallel to the plane.
        """
        along = directions @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((self.point_mm - origins_mm) @ self.normal) / np.where(np.abs(along) > 1e-12, along, np.nan)
        return s, origins_mm + s[:, None] * directions


@dataclass(frozen=True)
class BeamPlaneHits:
    """Where each beam meets a plane: ``xyz_mm`` (N, 3), distance along the beam ``range_mm`` (N,),
    distorted pixel position ``uv_px`` (N, 2), ``in_front`` (N,) (hit ahead of the LPU and of the camera)
    and ``inside`` (N,) (in front and inside the image)."""

    xyz_mm: np.ndarray
    range_mm: np.ndarray
    uv_px: np.ndarray
    in_front: np.ndarray
    inside: np.ndarray


@dataclass(frozen=True)
class EpipolarSegments:
    """The image curve of each beam over a camera-depth range, sampled at ``depth_mm`` (S,).

    ``uv_px`` is (N, S, 2) distorted pixel positions (curves, because of lens distortion), ``xyz_mm``
    (N, S, 3) the sampled beam points; NaN where a beam does not reach a depth in front of the camera.
    """

    depth_mm: np.ndarray
    uv_px: np.ndarray
    xyz_mm: np.ndarray

    @property
    def start_uv_px(self) -> np.ndarray:
        """(N, 2) image position at the nearest depth."""
        return self.uv_px[:, 0]

    @property
    def end_uv_px(self) -> np.ndarray:
        """(N, 2) image position at the farthest depth."""
        return self.uv_px[:, -1]

    def length_px(self) -> np.ndarray:
        """(N,) arc length of each segment in pixels."""
        return np.linalg.norm(np.diff(self.uv_px, axis=1), axis=-1).sum(axis=1)


@dataclass(frozen=True)
class GridFootprint:
    """Summary of the dot grid on the plane ``z = depth_mm``: dots inside the image, neighbour spacing."""

    depth_mm: float
    n_inside: int
    u_range_px: tuple[float, float]
    v_range_px: tuple[float, float]
    spacing_x_px: float
    spacing_y_px: float
    spacing_mm: float


@dataclass(frozen=True, eq=False)
class Rig:
    """A camera and its laser projection unit.

    Examples
    --------
    >>> from vocalgrid.toolkit.geometry import hle_rig
    >>> rig = hle_rig()
    >>> hits = rig.beam_hits(Plane.at_depth(50.0))
    >>> int(hits.inside.sum())
    249
    """

    camera: Camera
    projector: LaserProjector

    def __post_init__(self) -> None:
        if not isinstance(self.camera, Camera):
            raise ValueError(f"Rig.camera must be a Camera, got {type(self.camera).__name__}")
        if not isinstance(self.projector, LaserProjector):
            raise ValueError(f"Rig.projector must be a LaserProjector, got {type(self.projector).__name__}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        """``(X, Y)`` of the laser grid."""
        return self.projector.grid_shape

    def beams(self) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins and unit directions (N, 3), camera frame, flat order ``n = x·Y + y``."""
        return self.projector.beams()

    def baseline_mm(self) -> float:
        """Distance from the camera centre to the LPU origin (mean beam origin for free beam lines)."""
        origins, _ = self.beams()
        return float(np.linalg.norm(origins.mean(axis=0)))

    # ---------------------------------------------------------------- geometry of the grid in the image

    def beam_hits(self, plane: Plane) -> BeamPlaneHits:
        """Where every beam meets ``plane``, and where that point appears in the image."""
        origins, directions = self.beams()
        range_mm, xyz_mm = plane.intersect(origins, directions)
        with np.errstate(invalid="ignore"):
            in_front = (range_mm > 0) & (xyz_mm[:, 2] > 0)
        uv_px = self.camera.project(xyz_mm)
        uv_px[~in_front] = np.nan
        inside = in_front & self.camera.contains(uv_px)
        return BeamPlaneHits(xyz_mm=xyz_mm, range_mm=range_mm, uv_px=uv_px, in_front=in_front, inside=inside)

    def epipolar_segments(
        self, depth_range_mm: tuple[float, float] = DEFAULT_DEPTH_RANGE_MM, *, samples: int = 16
    ) -> EpipolarSegments:
        """Image curves of all beams for camera depths (z) in ``depth_range_mm``, ``samples`` points each."""
        near, far = (float(v) for v in depth_range_mm)
        if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
            raise ValueError(f"depth_range_mm must satisfy 0 < near < far, got {depth_range_mm!r}")
        if samples < 2:
            raise ValueError(f"samples must be at least 2, got {samples!r}")
        depth_mm = np.linspace(near, far, samples)
        origins, directions = self.beams()
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (depth_mm[None, :] - origins[:, 2:3]) / directions[:, 2:3]
            s = np.where(s > 0, s, np.nan)
        xyz_mm = origins[:, None, :] + s[..., None] * directions[:, None, :]
        return EpipolarSegments(depth_mm=depth_mm, uv_px=self.camera.project(xyz_mm), xyz_mm=xyz_mm)

    def footprint(self, depth_mm: float) -> GridFootprint:
        """Dots inside the image and median neighbour spacing (px and mm) on the plane ``z = depth_mm``."""
        hits = self.beam_hits(Plane.at_depth(depth_mm))
        nx, ny = self.grid_shape
        uv = hits.uv_px.reshape(nx, ny, 2)
        xyz = hits.xyz_mm.reshape(nx, ny, 3)

        def median_step(array: np.ndarray, axis: int) -> float:
            steps = np.linalg.norm(np.diff(array, axis=axis), axis=-1)
            steps = steps[np.isfinite(steps)]
            return float(np.median(steps)) if steps.size else math.nan

        inside_uv = hits.uv_px[hits.inside]
        ranges = [
            (float(inside_uv[:, k].min()), float(inside_uv[:, k].max()))
            if len(inside_uv)
            else (math.nan, math.nan)
            for k in range(2)
        ]
        spacing_mm = float(np.nanmedian(np.concatenate([
            np.linalg.norm(np.diff(xyz, axis=0), axis=-1).ravel(),
            np.linalg.norm(np.diff(xyz, axis=1), axis=-1).ravel(),
        ]))) if nx * ny > 1 else math.nan
        return GridFootprint(
            depth_mm=float(depth_mm),
            n_inside=int(hits.inside.sum()),
            u_range_px=ranges[0],
            v_range_px=ranges[1],
            spacing_x_px=median_step(uv, 0) if nx > 1 else math.nan,
            spacing_y_px=median_step(uv, 1) if ny > 1 else math.nan,
            spacing_mm=spacing_mm,
        )

    # ---------------------------------------------------------------- triangulation

    def triangulate(
        self,
        uv_px: np.ndarray,
        beam_index: np.ndarray,
        *,
        point: Literal["beam", "midpoint"] = "beam",
        max_gap_mm: float | None = None,
        max_residual_px: float | None = None,
    ) -> Triangulation:
        """Triangulate dots ``uv_px`` (M, 2) labelled with flat beam indices ``beam_index`` (M,).

        See :func:`vocalgrid.toolkit.geometry.triangulate` for the options.
        """
        index = np.asarray(beam_index)
        if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
            raise ValueError(
                f"beam_index must be a 1-D integer array, got dtype {index.dtype} shape {index.shape}"
            )
        if index.size and (index.min() < 0 or index.max() >= self.projector.n_beams):
            raise ValueError(
                f"beam_index must lie in [0, {self.projector.n_beams}), got {index.min()}..{index.max()}"
            )
        origins, directions = self.beams()
        return triangulate(
            self.camera,
            uv_px,
            origins[index],
            directions[index],
            point=point,
            max_gap_mm=max_gap_mm,
            max_residual_px=max_residual_px,
        )

    def describe(self) -> dict[str, object]:
        """A plain summary (degrees at this user-facing edge) for printing and ``--json`` output."""
        fov_h, fov_v = self.camera.field_of_view_rad()
        summary: dict[str, object] = {
            "image_size_px": list(self.camera.image_size_px),
            "fov_deg": [math.degrees(fov_h), math.degrees(fov_v)],
            "grid_shape": list(self.grid_shape),
            "n_beams": self.projector.n_beams,
            "baseline_mm": self.baseline_mm(),
            "projector_model": "parametric"
            if isinstance(self.projector, ParametricLaserProjector)
            else "beam_lines",
        }
        if isinstance(self.projector, ParametricLaserProjector):
            axis = self.projector.central_axis
            summary.update(
                beam_spacing_deg=math.degrees(self.projector.beam_spacing_rad),
                centring=self.projector.centring,
                mirrored=self.projector.mirrored,
                central_axis=axis.tolist(),
                central_axis_off_optical_axis_deg=math.degrees(math.acos(float(np.clip(axis[2], -1, 1)))),
                origin_mm=self.projector.origin_mm.tolist(),
            )
        return summary
