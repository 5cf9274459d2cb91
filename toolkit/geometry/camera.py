"""Pinhole camera with the 5-coefficient OpenCV distortion model.

Frames and pixels follow ``docs/conventions.md``: the camera frame is OpenCV's (x right, y down, z forward),
lengths are in mm, and ``uv_px = (u, v) = (column, row)`` with (0, 0) at the centre of the top-left pixel.

Examples
--------
>>> cam = Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0, width_px=256, height_px=512)
>>> cam.project(np.array([0.0, 0.0, 50.0]))
array([128., 256.])
>>> cam.unproject(np.array([128.0, 256.0]))
array([0., 0., 1.])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .._checks import as_float_array, check_int, check_number, require_finite

__all__ = [
    "Camera",
    "distort_normalized",
    "undistort_normalized",
    "max_valid_radius",
    "IMAGE_SIDE_RANGE_PX",
    "FRAME_PIXELS_MAX",
    "frame_size_problem",
    "FOCAL_RANGE_PX",
    "PRINCIPAL_POINT_REACH",
    "DISTORTION_LIMITS",
    "camera_range_problems",
]

# Sane ranges: values outside them are finite but no real camera has them (a broken file, a typo, a wrong
# unit); they are refused where a camera is made, with the name of the value and the range.
#: Image width and height (px): 1 … 16384 (a 16k × 16k frame is already 256 MB of uint8).
IMAGE_SIDE_RANGE_PX = (1, 16384)
#: Most pixels of one frame that is read or worked on: 4096 × 4096 = 16.8 Mpx (twice a 4K UHD frame; high-speed
#: laryngoscopy frames are 0.1–1 Mpx). A larger frame, or one with a side outside :data:`IMAGE_SIDE_RANGE_PX`, is
#: refused before any work: an image file from its header, before it is decoded (``vocalgrid.datasets.images``),
#: an array by the functions that take frames (:func:`frame_size_problem`).
FRAME_PIXELS_MAX = 4096 * 4096
#: Focal lengths fx, fy (px): 1 … 10⁶ (10⁶ px is a field of view of about 1° across 16384 px).
FOCAL_RANGE_PX = (1.0, 1e6)
#: The principal point may lie at most this many image widths (heights) outside the image.
PRINCIPAL_POINT_REACH = 10.0
#: Largest magnitude of each OpenCV distortion coefficient (k1, k2, p1, p2, k3).
DISTORTION_LIMITS = {"k1": 100.0, "k2": 1e4, "p1": 1.0, "p2": 1.0, "k3": 1e6}

#: Most Newton iterations used to invert the distortion polynomial (convergence is quadratic: 4–6 suffice).
_NEWTON_ITERATIONS = 20
#: Newton stops once no point moves by more than this (normalised units, ≈ 1e-12 px).
_NEWTON_STEP_TOLERANCE = 1e-15
#: A normalised point whose re-distortion misses its target by more than this is reported as NaN.
_INVERSE_TOLERANCE = 1e-10


def frame_size_problem(width_px: int, height_px: int) -> str | None:
    """Why a frame of ``width_px`` × ``height_px`` is refused before any work (``None``: it is not): a side
    outside :data:`IMAGE_SIDE_RANGE_PX` or more than :data:`FRAME_PIXELS_MAX` pixels."""
    low, high = IMAGE_SIDE_RANGE_PX
    if not (low <= width_px <= high and low <= height_px <= high):
        return f"a frame of {width_px} × {height_px} px has a side outside the sane range {low} … {high} px"
    if width_px * height_px > FRAME_PIXELS_MAX:
        return (f"a frame of {width_px} × {height_px} px ({width_px * height_px / 1e6:.1f} Mpx) is larger than the limit of "
                f"{FRAME_PIXELS_MAX:,} px ({FRAME_PIXELS_MAX / 1e6:.1f} Mpx, e.g. 4096 × 4096)")
    return None


def distort_normalized(xy: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Apply the OpenCV distortion ``(k1, k2, p1, p2, k3)`` to normalised image points.

    Parameters
    ----------
    xy : (..., 2) float array
        Ideal normalised coordinates ``(X/Z, Y/Z)``.
    distortion : (5,) float array
        OpenCV coefficients ``k1, k2, p1, p2, k3``.

    Returns
    -------
    (..., 2) float array
        Distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = np.asarray(distortion, dtype=float)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distortion_jacobian(xy: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Jacobian ``d distorted / d ideal`` of :func:`distort_normalized`, shape (..., 2, 2)."""
    k1, k2, p1, p2, k3 = np.asarray(distortion, dtype=float)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_radial_d_r2 = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)
    jac = np.empty(xy.shape[:-1] + (2, 2))
    jac[..., 0, 0] = radial + 2.0 * x * x * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x
    jac[..., 0, 1] = 2.0 * x * y * d_radial_d_r2 + 2.0 * p1 * x + 2.0 * p2 * y
    jac[..., 1, 0] = jac[..., 0, 1]
    jac[..., 1, 1] = radial + 2.0 * y * y * d_radial_d_r2 + 6.0 * p1 * y + 2.0 * p2 * x
    return jac


def max_valid_radius(distortion: np.ndarray, *, search_radius: float = 4.0) -> float:
    """Largest normalised radius up to which the radial distortion map ``r ↦ r·(1 + k1 r² + k2 r⁴ + k3 r⁶)``
    keeps increasing (``inf`` if it does up to ``search_radius``, i.e. ±76° off axis).

    Beyond it the polynomial folds back: points there would project onto the image a second time, and
    pixels would have two inverses. :class:`Camera` treats such points as not imaged.
    """
    k1, k2, _, _, k3 = np.asarray(distortion, dtype=float)
    r = np.linspace(0.0, search_radius, 8001)
    r2 = r * r
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    folds = np.flatnonzero(slope <= 0.0)
    return float(r[folds[0] - 1]) if folds.size else math.inf


def undistort_normalized(xy_distorted: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (exact to float precision).

    Points where the iteration does not converge, or converges to a point beyond
    :func:`max_valid_radius` (a second branch of the polynomial), come back as NaN rather than as a
    silently wrong value.

    Parameters
    ----------
    xy_distorted : (..., 2) float array
        Distorted normalised coordinates.
    distortion : (5,) float array
        OpenCV coefficients ``k1, k2, p1, p2, k3``.

    Returns
    -------
    (..., 2) float array
        Ideal normalised coordinates.
    """
    target = np.asarray(xy_distorted, dtype=float)
    if not np.any(distortion):
        return target.copy()
    xy = target.copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(_NEWTON_ITERATIONS):
            r = target - distort_normalized(xy, distortion)
            j = _distortion_jacobian(xy, distortion)
            det = j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]
            step = np.stack(
                [
                    (j[..., 1, 1] * r[..., 0] - j[..., 0, 1] * r[..., 1]) / det,
                    (j[..., 0, 0] * r[..., 1] - j[..., 1, 0] * r[..., 0]) / det,
                ],
                axis=-1,
            )
            xy = xy + step
            if not np.any(np.abs(step) > _NEWTON_STEP_TOLERANCE):  # NaN steps never stop the loop early
                break
        miss = np.linalg.norm(target - distort_normalized(xy, distortion), axis=-1)
        r_max = max_valid_radius(distortion)
        xy[~((miss <= _INVERSE_TOLERANCE) & (np.sum(xy * xy, axis=-1) <= r_max * r_max))] = np.nan
    return xy


def camera_range_problems(
    *, fx_px: float, fy_px: float, cx_px: float, cy_px: float, width_px: int, height_px: int, distortion: object
) -> list[tuple[str, str]]:
    """``(value name, message)`` for every camera value outside its sane range (empty: all sane).

    Names are ``width_px``, ``height_px``, ``fx_px``, ``fy_px``, ``cx_px``, ``cy_px`` and ``k1`` … ``k3``;
    the message states the value and the range, e.g. ``"fx_px = 1e+308 px is outside the sane range 1 … 1e+06 px"``.
    """
    problems: list[tuple[str, str]] = []
    low, high = IMAGE_SIDE_RANGE_PX
    for name, value in (("width_px", width_px), ("height_px", height_px)):
        if not low <= value <= high:
            problems.append((name, f"{name} = {value} px is outside the sane range {low} … {high} px"))
    low_f, high_f = FOCAL_RANGE_PX
    for name, value in (("fx_px", fx_px), ("fy_px", fy_px)):
        if not low_f <= value <= high_f:
            problems.append((name, f"{name} = {value:g} px is outside the sane range {low_f:g} … {high_f:g} px"))
    for name, value, side in (("cx_px", cx_px, width_px), ("cy_px", cy_px, height_px)):
        low_c, high_c = -PRINCIPAL_POINT_REACH * side, (1 + PRINCIPAL_POINT_REACH) * side
        if not low_c <= value <= high_c:
            problems.append((name, f"{name} = {value:g} px is outside the sane range {low_c:g} … {high_c:g} px "
                                   f"(at most {PRINCIPAL_POINT_REACH:g} image sizes outside the image)"))
    coefficients = np.ravel(np.asarray(distortion, dtype=float))
    for (name, limit), value in zip(DISTORTION_LIMITS.items(), coefficients):
        if not abs(value) <= limit:
            problems.append((name, f"distortion {name} = {value:g} is outside the sane range −{limit:g} … {limit:g}"))
    return problems


@dataclass(frozen=True)
class Camera:
    """A calibrated camera: intrinsics (zero skew), OpenCV distortion and image size.

    Parameters
    ----------
    fx_px, fy_px : float
        Focal lengths in pixels (> 0).
    cx_px, cy_px : float
        Principal point in pixels (OpenCV pixel centres).
    width_px, height_px : int
        Image size; the standard high-speed camera is 256 wide × 512 high.
    distortion : sequence of 5 floats
        OpenCV ``k1, k2, p1, p2, k3``; zeros for an ideal pinhole.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int = 256
    height_px: int = 512
    distortion: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            positive = {"low": 0.0, "low_open": True} if name in ("fx_px", "fy_px") else {}
            object.__setattr__(self, name, check_number(f"Camera.{name}", getattr(self, name), **positive))
        for name in ("width_px", "height_px"):
            object.__setattr__(self, name, check_int(f"Camera.{name}", getattr(self, name), low=1))
        coeffs = as_float_array(self.distortion, (5,), "Camera.distortion")
        require_finite(coeffs, "Camera.distortion")
        object.__setattr__(self, "distortion", tuple(float(c) for c in coeffs))
        problems = camera_range_problems(
            fx_px=self.fx_px, fy_px=self.fy_px, cx_px=self.cx_px, cy_px=self.cy_px,
            width_px=self.width_px, height_px=self.height_px, distortion=coeffs,
        )  # fmt: skip
        if problems:
            raise ValueError("Camera." + problems[0][1])

    # ---------------------------------------------------------------- construction and views

    @classmethod
    def from_matrix(
        cls,
        K: np.ndarray,
        distortion: np.ndarray | None = None,
        *,
        image_size_px: tuple[int, int] = (256, 512),
    ) -> Camera:
        """Build a camera from a 3×3 intrinsic matrix (zero skew) and ``image_size_px = (W, H)``."""
        K = as_float_array(K, (3, 3), "K")
        require_finite(K, "K")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
            raise ValueError(f"K[0][1] (skew) must be 0, got {K[0, 1]!r}")
        if np.any(np.abs(K[2] - (0.0, 0.0, 1.0)) > 1e-12) or abs(K[1, 0]) > 1e-12:
            raise ValueError(f"K must have the form [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()!r}")
        dist = np.zeros(5) if distortion is None else distortion
        return cls(
            fx_px=K[0, 0],
            fy_px=K[1, 1],
            cx_px=K[0, 2],
            cy_px=K[1, 2],
            width_px=image_size_px[0],
            height_px=image_size_px[1],
            distortion=tuple(as_float_array(dist, (5,), "distortion")),
        )

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix (a fresh array)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def distortion_coefficients(self) -> np.ndarray:
        """``(k1, k2, p1, p2, k3)`` as a (5,) array."""
        return np.array(self.distortion)

    @property
    def image_size_px(self) -> tuple[int, int]:
        """``(W, H)``."""
        return (self.width_px, self.height_px)

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)``, the shape of a frame array ``img[row, col]``."""
        return (self.height_px, self.width_px)

    def field_of_view_rad(self) -> tuple[float, float]:
        """Horizontal and vertical field of view (rad) through the image edges along the principal axes.

        Measured with distortion: the angle between the rays of the outermost pixel edges
        ``u = -0.5`` and ``u = W - 0.5`` on the row (column) of the principal point.
        """
        left, right, top, bottom = self.unproject(
            np.array(
                [
                    [-0.5, self.cy_px],
                    [self.width_px - 0.5, self.cy_px],
                    [self.cx_px, -0.5],
                    [self.cx_px, self.height_px - 0.5],
                ]
            )
        )
        horizontal = math.acos(float(np.clip(left @ right, -1.0, 1.0)))
        vertical = math.acos(float(np.clip(top @ bottom, -1.0, 1.0)))
        return horizontal, vertical

    # ---------------------------------------------------------------- projection

    def project(self, xyz_mm: np.ndarray) -> np.ndarray:
        """Project camera-frame points to distorted pixel positions.

        Parameters
        ----------
        xyz_mm : (..., 3) float array
            Points in the camera frame (mm). Points with z ≤ 0 (behind the camera) or so far off axis that
            the distortion polynomial folds back (see :func:`max_valid_radius`) give NaN.

        Returns
        -------
        (..., 2) float array
            ``uv_px`` (column, row), not clipped to the image.
        """
        xyz = np.asarray(xyz_mm, dtype=float)
        if xyz.shape[-1:] != (3,):
            raise ValueError(f"xyz_mm must have shape (..., 3), got {xyz.shape}")
        z = xyz[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = xyz[..., :2] / z[..., None]
            xy[~((z > 0) & (np.sum(xy * xy, axis=-1) <= self._max_valid_radius**2))] = np.nan
        return self.normalized_to_pixels(distort_normalized(xy, self.distortion_coefficients))

    @cached_property
    def _max_valid_radius(self) -> float:
        return max_valid_radius(self.distortion_coefficients)

    def unproject(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit viewing rays (camera frame) of distorted pixel positions: the exact inverse of :meth:`project`.

        Parameters
        ----------
        uv_px : (..., 2) float array
            Pixel positions (column, row).

        Returns
        -------
        (..., 3) float array
            Unit direction vectors with z > 0; NaN where the distortion cannot be inverted.
        """
        uv = np.asarray(uv_px, dtype=float)
        if uv.shape[-1:] != (2,):
            raise ValueError(f"uv_px must have shape (..., 2), got {uv.shape}")
        xy = undistort_normalized(self.pixels_to_normalized(uv), self.distortion_coefficients)
        rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Map (already distorted) normalised coordinates to pixels with K."""
        return np.stack([self.fx_px * xy[..., 0] + self.cx_px, self.fy_px * xy[..., 1] + self.cy_px], axis=-1)

    def pixels_to_normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """Map pixels to (still distorted) normalised coordinates with K⁻¹."""
        return np.stack([(uv_px[..., 0] - self.cx_px) / self.fx_px, (uv_px[..., 1] - self.cy_px) / self.fy_px], axis=-1)

    def contains(self, uv_px: np.ndarray, *, margin_px: float = 0.0) -> np.ndarray:
        """Whether pixel positions lie inside the image (pixel edges at -0.5 and W-0.5), shrunk by ``margin_px``."""
        uv = np.asarray(uv_px, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5 + margin_px)
                & (uv[..., 0] <= self.width_px - 0.5 - margin_px)
                & (uv[..., 1] >= -0.5 + margin_px)
                & (uv[..., 1] <= self.height_px - 0.5 - margin_px)
            )
