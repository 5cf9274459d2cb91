"""Our :class:`~vocalgrid.toolkit.geometry.Camera` in Mitsuba: a pinhole sensor, and exact distorted rays.

Frames (see ``docs/conventions.md``): the scene is built in the OpenCV camera frame (x right, y down,
z forward, mm) and pixels are ``uv_px = (column, row)`` with (0, 0) at the centre of the top-left pixel.
Mitsuba's sensor frame differs: +X points left, +Y up, +Z forward, the field of view is in degrees and the
principal point is a film-relative offset. In Mitsuba's continuous film coordinates pixel ``(col, row)``
covers ``[col, col + 1] × [row, row + 1]``, so an OpenCV position ``u`` is film position ``u + 0.5`` and

    principal_point_offset_x = -(cx_px + 0.5 - W / 2) / W        (likewise y with cy_px, H)

(a positive offset moves the principal point towards −x / −y; ``−(cx − W/2)/W`` is half a pixel off).

Two ways to render:

- :func:`perspective_sensor_dict` — Mitsuba's ``perspective`` sensor for the **pinhole** part of a camera
  with square pixels (``fx == fy``; Mitsuba rejects scaled camera transforms). Used with ``mi.render``.
- :class:`RayCamera` — camera rays generated through the **exact inverse of the camera's distortion model**
  (:meth:`Camera.unproject <vocalgrid.toolkit.geometry.Camera.unproject>`, float64, computed once per
  camera: ``opencv5``, ``opencv8`` or ``fisheye``), traced with ``integrator.sample`` and box-filtered per
  pixel. Handles every model and ``fx != fy`` exactly with no resampling; this is how the simulator renders
  frames and casts the per-pixel ground-truth rays, and the ground-truth dots are ``Camera.project`` of the
  beam hits through the same model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vocalgrid.toolkit.geometry import Camera

from .runtime import import_drjit, import_mitsuba

__all__ = ["perspective_sensor_dict", "subpixel_offsets_px", "RayCamera"]

_GOLDEN_RATIO = (1.0 + math.sqrt(5.0)) / 2.0


def _opencv_to_mitsuba_camera(mi: Any) -> Any:
    """``world_from_sensor`` for a world that *is* the OpenCV camera frame: look along +z with up = −y."""
    return mi.ScalarTransform4f().look_at(origin=[0.0, 0.0, 0.0], target=[0.0, 0.0, 1.0], up=[0.0, -1.0, 0.0])


def _film_dict(mi: Any, width_px: int, height_px: int) -> dict[str, Any]:
    return {
        "type": "hdrfilm",
        "width": int(width_px),
        "height": int(height_px),
        "pixel_format": "luminance" if "mono" in mi.variant() else "rgb",
        "component_format": "float32",
        "rfilter": {"type": "box"},
        "sample_border": False,
    }


def perspective_sensor_dict(
    camera: Camera,
    *,
    spp: int = 1,
    seed: int = 0,
    sampler: str = "independent",
    near_clip_mm: float = 0.1,
    far_clip_mm: float = 1.0e5,
    ignore_distortion: bool = False,
    square_pixel_rtol: float = 1e-9,
) -> dict[str, Any]:
    """A Mitsuba ``perspective`` sensor dict reproducing the pinhole part of ``camera``.

    The scene must be expressed in the OpenCV camera frame of ``camera`` (mm). A camera-frame point
    ``xyz_mm`` then appears in the rendered image ``img[row, col]`` at ``camera.project(xyz_mm)`` (exactly,
    for zero distortion). The film uses a box reconstruction filter so a pixel is the mean over its area.

    Parameters
    ----------
    camera : Camera
        Must have square pixels (``fx_px == fy_px`` within ``square_pixel_rtol``): Mitsuba's perspective
        sensor has a single focal length and refuses a scaled camera transform. Use :class:`RayCamera`
        otherwise, or build a square virtual camera with ``dataclasses.replace``.
    spp : int
        Samples per pixel of the sensor's sampler.
    seed : int
        Seed of the sensor's sampler.
    sampler : str
        Mitsuba sampler plugin (``"independent"``, ``"stratified"``, ...).
    near_clip_mm, far_clip_mm : float
        Clip distances along the optical axis (mm).
    ignore_distortion : bool
        The sensor has no distortion model. By default a camera with non-zero distortion, or a fisheye
        camera (not a pinhole even with zero coefficients), is refused, so that it is not silently rendered
        as a pinhole; set True to render its pinhole part.
    square_pixel_rtol : float
        Relative tolerance for ``fx_px == fy_px``.

    Returns
    -------
    dict
        For ``mi.load_dict`` (alone or as the ``"sensor"`` entry of a scene dict): ``to_world``, ``fov``
        (degrees, along x), ``fov_axis``, ``principal_point_offset_x/y``, clip planes, ``film`` (W × H) and
        ``sampler``.

    Raises
    ------
    ValueError
        For non-square pixels, distortion without ``ignore_distortion``, or bad options.
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    if not math.isclose(camera.fx_px, camera.fy_px, rel_tol=square_pixel_rtol, abs_tol=0.0):
        raise ValueError(
            f"Mitsuba's perspective sensor needs square pixels, got fx_px={camera.fx_px!r} and "
            f"fy_px={camera.fy_px!r}; use RayCamera (exact for any fx, fy) or a square virtual camera"
        )
    if (any(camera.distortion) or camera.is_fisheye) and not ignore_distortion:
        raise ValueError(
            f"camera has the {camera.distortion_model} distortion {camera.distortion!r}, which the "
            "perspective sensor cannot model; use RayCamera for exact distorted rays, or pass "
            "ignore_distortion=True to render the pinhole part"
        )
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise ValueError(f"spp must be a positive integer, got {spp!r}")
    if not (0.0 < near_clip_mm < far_clip_mm and math.isfinite(far_clip_mm)):
        raise ValueError(f"need 0 < near_clip_mm < far_clip_mm < inf, got {near_clip_mm!r}, {far_clip_mm!r}")
    mi = import_mitsuba()
    width, height = camera.width_px, camera.height_px
    return {
        "type": "perspective",
        "to_world": _opencv_to_mitsuba_camera(mi),
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(0.5 * width / camera.fx_px)),
        "principal_point_offset_x": -(camera.cx_px + 0.5 - 0.5 * width) / width,
        "principal_point_offset_y": -(camera.cy_px + 0.5 - 0.5 * height) / height,
        "near_clip": float(near_clip_mm),
        "far_clip": float(far_clip_mm),
        "film": _film_dict(mi, width, height),
        "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
    }


def subpixel_offsets_px(spp: int) -> np.ndarray:
    """Deterministic sample positions inside a pixel, relative to its centre (px).

    A stratified ``n × n`` grid of cell centres when ``spp = n²`` (``spp = 1`` is the pixel centre), else
    a rank-1 lattice ``((k + ½)/spp, ((k·g mod spp) + ½)/spp)`` with ``g`` the integer coprime to ``spp``
    nearest ``spp/φ`` (a Fibonacci-like lattice, in which each coordinate takes every value
    ``(j + ½)/spp − ½`` once). Either way the mean offset is exactly zero (the box filter over the pixel is
    unbiased for a signal linear across it) and all offsets lie in ``(-0.5, 0.5)``.

    Returns
    -------
    (spp, 2) float array
        ``(du, dv)`` per sample.
    """
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise ValueError(f"spp must be a positive integer, got {spp!r}")
    n = math.isqrt(spp)
    if n * n == spp:
        cells = (np.arange(n) + 0.5) / n - 0.5
        dv, du = np.meshgrid(cells, cells, indexing="ij")
        return np.stack([du.ravel(), dv.ravel()], axis=-1)
    target = spp / _GOLDEN_RATIO
    generator = min((g for g in range(1, spp) if math.gcd(g, spp) == 1), key=lambda g: (abs(g - target), g))
    k = np.arange(spp)
    return np.stack([(k + 0.5) / spp - 0.5, ((k * generator) % spp + 0.5) / spp - 0.5], axis=-1)


class RayCamera:
    """Camera rays of a (distorted) :class:`Camera`, for rendering with any Mitsuba sampling integrator.

    Every pixel gets ``spp`` rays through the fixed :func:`subpixel_offsets_px` positions, mapped to
    directions by the exact inverse of the camera's distortion model (``camera.unproject``, float64; any of
    ``opencv5``, ``opencv8``, ``fisheye``). :meth:`render` averages
    each pixel's samples (a box filter over the pixel area), so a rendered point ``xyz_mm`` appears at
    ``camera.project(xyz_mm)`` including distortion, with no resampling. Rays start at the camera centre;
    the scene must be in the OpenCV camera frame (mm).

    Computing the rays costs about 1.4 µs per ray, once (0.7 s for 256 × 512 × 4 spp on a 2-core Xeon);
    keep one ``RayCamera`` per sequence. Samples whose distortion cannot be inverted (far outside the
    calibrated field) are not traced and contribute zero; see :attr:`valid`.

    Parameters
    ----------
    camera : Camera
        Intrinsics, distortion and image size.
    spp : int
        Samples per pixel (1 = the pixel centre only, as for per-pixel ground truth).
    window_px : (col0, row0, width, height), optional
        Render only this window of the image (pixels ``col0 ≤ u < col0 + width``,
        ``row0 ≤ v < row0 + height``); default: the whole image.

    Attributes
    ----------
    camera : Camera
    spp : int
    window_px : tuple of 4 int
    uv_px : (h, w, spp, 2) float array
        Sample positions (full-image pixel coordinates).
    directions_cam : (h, w, spp, 3) float array
        Unit ray directions, camera frame; ``(0, 0, 1)`` where not :attr:`valid`.
    valid : (h, w, spp) bool array
        Whether the sample's ray could be computed.

    The arrays are read-only. Each :meth:`render` traces all ``h · w · spp`` lanes at once; split very
    high sample counts into several renders with different seeds (memory grows with the lane count).
    """

    def __init__(self, camera: Camera, *, spp: int = 4, window_px: tuple[int, int, int, int] | None = None):
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
        offsets = subpixel_offsets_px(spp)
        if window_px is None:
            window_px = (0, 0, camera.width_px, camera.height_px)
        window = tuple(window_px)
        if len(window) != 4 or any(isinstance(v, bool) or int(v) != v for v in window):
            raise ValueError(f"window_px must be 4 integers (col0, row0, width, height), got {window_px!r}")
        col0, row0, width, height = (int(v) for v in window)
        if (
            width < 1
            or height < 1
            or col0 < 0
            or row0 < 0
            or col0 + width > camera.width_px
            or row0 + height > camera.height_px
        ):
            raise ValueError(
                f"window_px={window_px!r} must be a non-empty window inside the "
                f"{camera.width_px}×{camera.height_px} image"
            )
        self.camera = camera
        self.spp = spp
        self.window_px = (col0, row0, width, height)
        rows, cols = np.mgrid[row0 : row0 + height, col0 : col0 + width].astype(float)
        centres = np.stack([cols, rows], axis=-1)  # (h, w, 2) = (u, v)
        self.uv_px = centres[:, :, None, :] + offsets[None, None, :, :]
        directions = camera.unproject(self.uv_px)
        self.valid = np.all(np.isfinite(directions), axis=-1)
        directions[~self.valid] = (0.0, 0.0, 1.0)
        self.directions_cam = directions
        for array in (self.uv_px, self.directions_cam, self.valid):
            array.flags.writeable = False  # the Mitsuba rays are cached from them
        self._rays: dict[str, tuple[Any, Any]] = {}

    @property
    def shape(self) -> tuple[int, int]:
        """``(h, w)`` of the rendered image (the window)."""
        return (self.window_px[3], self.window_px[2])

    @property
    def n_rays(self) -> int:
        """Number of traced lanes, ``h · w · spp``."""
        return int(self.valid.size)

    def mitsuba_rays(self) -> tuple[Any, Any]:
        """The rays as ``(mi.RayDifferential3f, mi.Bool active)`` for the current Mitsuba variant.

        Lane order is pixel-major: lane ``(row · w + col) · spp + s`` is sample ``s`` of window pixel
        ``(row, col)``. Cached per variant.
        """
        mi = import_mitsuba()
        variant = mi.variant()
        if variant not in self._rays:
            d = self.directions_cam.reshape(-1, 3).astype(np.float32)
            zeros = mi.Float(np.zeros(len(d), dtype=np.float32))
            origin = mi.Point3f(zeros, zeros, zeros)
            direction = mi.Vector3f(*(mi.Float(np.ascontiguousarray(d[:, k])) for k in range(3)))
            ray = mi.RayDifferential3f(mi.Ray3f(origin, direction))
            active = mi.Bool(np.ascontiguousarray(self.valid.ravel()))
            self._rays[variant] = (ray, active)
        return self._rays[variant]

    def render(self, scene: Any, integrator: Any, *, seed: int) -> np.ndarray:
        """Render the window with ``integrator.sample`` and average each pixel's samples.

        Parameters
        ----------
        scene : mitsuba.Scene
            Built in the OpenCV camera frame (mm); its own sensor is not used.
        integrator : mitsuba.SamplingIntegrator
            E.g. ``mi.load_dict({"type": "path", "max_depth": 3})``.
        seed : int
            Seed of the independent sampler, ``0 ≤ seed < 2**32``. Same seed → same image.

        Returns
        -------
        (h, w) float32 array, or (h, w, C) for multi-channel variants
            Mean radiance per pixel, ``img[row, col]`` of the window.
        """
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
            raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
        mi = import_mitsuba()
        dr = import_drjit()
        ray, active = self.mitsuba_rays()
        sampler = mi.load_dict({"type": "independent", "sample_count": self.spp})
        sampler.seed(int(seed), self.n_rays)
        radiance, _, _ = integrator.sample(scene, sampler, ray, None, active)
        radiance = dr.select(active, radiance, 0.0)
        mean = dr.block_sum(radiance, self.spp) * (1.0 / self.spp)
        channels = np.atleast_2d(np.asarray(mean, dtype=np.float32))  # (C, h·w)
        image = channels.T.reshape(*self.shape, channels.shape[0])
        return image[..., 0] if image.shape[-1] == 1 else image
