"""Pinhole camera with an OpenCV distortion model: ``opencv5`` (k1, k2, p1, p2, k3; the default), ``opencv8``
(the rational model) or ``fisheye`` (``cv2.fisheye``'s equidistant model); see :data:`DISTORTION_MODELS`.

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

from ..checks import (
    FRAME_PIXELS_MAX,
    IMAGE_SIDE_RANGE_PX,
    as_float_array,
    check_int,
    check_number,
    frame_size_problem,
    require_finite,
)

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
    "DISTORTION_MODELS",
    "MODEL_DISTORTION_LIMITS",
    "camera_range_problems",
]

# Sane ranges: values outside them are finite but no real camera has them (a broken file, a typo, a wrong
# unit); they are refused where a camera is made, with the name of the value and the range. The image size's
# (IMAGE_SIDE_RANGE_PX) and a frame's size limit (FRAME_PIXELS_MAX, frame_size_problem) live in
# vocalgrid.toolkit.checks, which every function that takes frames uses; they are re-exported here.
#: Focal lengths fx, fy (px): 1 … 10⁶ (10⁶ px is a field of view of about 1° across 16384 px).
FOCAL_RANGE_PX = (1.0, 1e6)
#: The principal point may lie at most this many image widths (heights) outside the image.
PRINCIPAL_POINT_REACH = 10.0
#: The distortion models a :class:`Camera` may have, with the names of their coefficients in OpenCV's order:
#: ``opencv5`` — OpenCV's classic model (``cv2.projectPoints`` with 5 coefficients; the default, and what the
#: HLE files and every rig file without a model hold); ``opencv8`` — OpenCV's rational model
#: (``CALIB_RATIONAL_MODEL``: the radial factor ``(1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6
#: r⁶)``); ``fisheye`` — OpenCV's ``cv2.fisheye`` equidistant model (``θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4
#: θ⁸)``, θ the angle off the optical axis).
DISTORTION_MODELS: dict[str, tuple[str, ...]] = {
    "opencv5": ("k1", "k2", "p1", "p2", "k3"),
    "opencv8": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "fisheye": ("k1", "k2", "k3", "k4"),
}
#: Largest magnitude of each OpenCV distortion coefficient (k1, k2, p1, p2, k3) of the ``opencv5`` model.
DISTORTION_LIMITS = {"k1": 100.0, "k2": 1e4, "p1": 1.0, "p2": 1.0, "k3": 1e6}
#: The same sanity limits for every model (the rational model's denominator as its numerator; the fisheye
#: polynomial in θ ≤ π/2, where θ⁸ ≤ 37).
MODEL_DISTORTION_LIMITS: dict[str, dict[str, float]] = {
    "opencv5": DISTORTION_LIMITS,
    "opencv8": {**DISTORTION_LIMITS, "k4": 100.0, "k5": 1e4, "k6": 1e6},
    "fisheye": {"k1": 100.0, "k2": 100.0, "k3": 100.0, "k4": 100.0},
}

#: Most Newton iterations used to invert the distortion (convergence is quadratic: 4–6 suffice).
_NEWTON_ITERATIONS = 30
#: Newton stops once no point moves by more than this (normalised units, ≈ 1e-12 px).
_NEWTON_STEP_TOLERANCE = 1e-15
#: A normalised point whose re-distortion misses its target by more than this is reported as NaN.
_INVERSE_TOLERANCE = 1e-10


def _model_of(distortion: np.ndarray, model: str | None) -> str:
    """The distortion model: ``model``, or (``None``) the pinhole model of that many coefficients (5 or 8)."""
    if model is None:
        by_length = {5: "opencv5", 8: "opencv8"}
        if distortion.size not in by_length:
            raise ValueError(
                f"distortion has {distortion.size} coefficients; give model= (one of "
                f"{', '.join(DISTORTION_MODELS)})"
            )
        return by_length[distortion.size]
    if model not in DISTORTION_MODELS:
        raise ValueError(f"distortion model must be one of {', '.join(DISTORTION_MODELS)}, got {model!r}")
    if distortion.size != len(DISTORTION_MODELS[model]):
        raise ValueError(
            f"the {model} model has {len(DISTORTION_MODELS[model])} coefficients, got {distortion.size}"
        )
    return model


def _rational(r2: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radial factor of the pinhole models at ``r2 = r²`` and its derivative by ``r2`` (c: 5 or 8
    coefficients)."""
    k1, k2, k3 = c[0], c[1], c[4]
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_num = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)
    if c.size == 5:
        return num, d_num
    k4, k5, k6 = c[5], c[6], c[7]
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    d_den = k4 + r2 * (2.0 * k5 + 3.0 * r2 * k6)
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den, (d_num * den - num * d_den) / (den * den)


def _fisheye_theta_d(theta: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``θd(θ) = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`` and ``dθd/dθ``."""
    k1, k2, k3, k4 = c
    t2 = theta * theta
    theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return theta_d, slope


def distort_normalized(xy: np.ndarray, distortion: np.ndarray, *, model: str | None = None) -> np.ndarray:
    """Apply a distortion model to normalised image points.

    Parameters
    ----------
    xy : (..., 2) float array
        Ideal normalised coordinates ``(X/Z, Y/Z)``.
    distortion : (5,), (8,) or (4,) float array
        The model's coefficients in OpenCV's order (see :data:`DISTORTION_MODELS`).
    model : {"opencv5", "opencv8", "fisheye"}, optional
        Default: the pinhole model of that many coefficients (5: ``opencv5``, 8: ``opencv8``).

    Returns
    -------
    (..., 2) float array
        Distorted normalised coordinates (what K maps to pixels).
    """
    c = np.asarray(distortion, dtype=float).ravel()
    model = _model_of(c, model)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    if model == "fisheye":
        r = np.sqrt(r2)
        theta_d, _ = _fisheye_theta_d(np.arctan(r), c)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)  # θd / r → 1 on the axis
        return np.stack([x * scale, y * scale], axis=-1)
    p1, p2 = c[2], c[3]
    radial, _ = _rational(r2, c)
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distortion_jacobian(xy: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Jacobian ``d distorted / d ideal`` of :func:`distort_normalized` for the pinhole models, shape (..., 2,
    2)."""
    c = np.asarray(distortion, dtype=float)
    p1, p2 = c[2], c[3]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial, d_radial_d_r2 = _rational(r2, c)
    jac = np.empty(xy.shape[:-1] + (2, 2))
    jac[..., 0, 0] = radial + 2.0 * x * x * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x
    jac[..., 0, 1] = 2.0 * x * y * d_radial_d_r2 + 2.0 * p1 * x + 2.0 * p2 * y
    jac[..., 1, 0] = jac[..., 0, 1]
    jac[..., 1, 1] = radial + 2.0 * y * y * d_radial_d_r2 + 6.0 * p1 * y + 2.0 * p2 * x
    return jac


def max_valid_radius(
    distortion: np.ndarray, *, search_radius: float = 4.0, model: str | None = None
) -> float:
    """Largest normalised radius ``r = √((X/Z)² + (Y/Z)²)`` up to which the radial distortion map keeps
    increasing (``inf`` if it does over the whole search).

    The pinhole models are searched up to ``search_radius`` (4: 76° off axis): ``r ↦ r·radial(r²)``, and the
    rational model's denominator must stay positive. The fisheye model is searched over every angle
    θ < 90°: ``θ ↦ θd(θ)``, and the radius is ``tan θ``.

    Beyond it the map folds back: points there would project onto the image a second time, and pixels would
    have two inverses. :class:`Camera` treats such points as not imaged.

    Parameters
    ----------
    distortion : (5,), (8,) or (4,) float array
        The model's coefficients in OpenCV's order (see :data:`DISTORTION_MODELS`).
    search_radius : float
        Keyword-only: largest normalised radius searched for the pinhole models (ignored for ``fisheye``).
    model : {"opencv5", "opencv8", "fisheye"}, optional
        Keyword-only; default: the pinhole model of that many coefficients (5 or 8).

    Returns
    -------
    float
        The radius (normalised image units, dimensionless: ``tan`` of the angle off the optical axis), on a
        grid of 8000 steps over the searched range; ``inf`` where the map never folds.

    Raises
    ------
    ValueError
        ``model`` is unknown or does not match the number of coefficients.
    """
    c = np.asarray(distortion, dtype=float).ravel()
    model = _model_of(c, model)
    if model == "fisheye":
        theta = np.linspace(0.0, 0.5 * math.pi, 8001)[:-1]
        _, slope = _fisheye_theta_d(theta, c)
        folds = np.flatnonzero(slope <= 0.0)
        return float(math.tan(theta[folds[0] - 1])) if folds.size else math.inf
    r = np.linspace(0.0, search_radius, 8001)
    r2 = r * r
    radial, d_radial = _rational(r2, c)
    slope = radial + 2.0 * r2 * d_radial
    bad = ~(slope > 0.0)
    if model == "opencv8":
        bad |= ~(1.0 + r2 * (c[5] + r2 * (c[6] + r2 * c[7])) > 0.0)
    folds = np.flatnonzero(bad)
    return float(r[folds[0] - 1]) if folds.size else math.inf


def undistort_normalized(
    xy_distorted: np.ndarray, distortion: np.ndarray, *, model: str | None = None
) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (exact to float precision).

    The pinhole models are inverted by a 2-D Newton iteration on the forward model; the fisheye model
    (radially symmetric) by a 1-D Newton iteration on ``θd(θ)``. Points where the iteration does not converge,
    or converges to a point beyond :func:`max_valid_radius` (a second branch of the map), come back as NaN
    rather than as a silently wrong value.

    Parameters
    ----------
    xy_distorted : (..., 2) float array
        Distorted normalised coordinates.
    distortion : (5,), (8,) or (4,) float array
        The model's coefficients (see :func:`distort_normalized`).
    model : {"opencv5", "opencv8", "fisheye"}, optional
        Default: the pinhole model of that many coefficients.

    Returns
    -------
    (..., 2) float array
        Ideal normalised coordinates.
    """
    c = np.asarray(distortion, dtype=float).ravel()
    model = _model_of(c, model)
    target = np.asarray(xy_distorted, dtype=float)
    if model != "fisheye" and not np.any(
        c
    ):  # an ideal pinhole (a fisheye without coefficients is still r = f·θ)
        return target.copy()
    r_max = max_valid_radius(c, model=model)
    if model == "fisheye":
        return _undistort_fisheye(target, c, r_max)
    xy = target.copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(_NEWTON_ITERATIONS):
            r = target - distort_normalized(xy, c, model=model)
            j = _distortion_jacobian(xy, c)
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
        miss = np.linalg.norm(target - distort_normalized(xy, c, model=model), axis=-1)
        xy[~((miss <= _INVERSE_TOLERANCE) & (np.sum(xy * xy, axis=-1) <= r_max * r_max))] = np.nan
    return xy


def _undistort_fisheye(target: np.ndarray, c: np.ndarray, r_max: float) -> np.ndarray:
    """The fisheye inverse: θ from ``θd = |target|`` by Newton's method, then ``r = tan θ`` along the same
    direction."""
    theta_max = math.atan(r_max) if math.isfinite(r_max) else 0.5 * math.pi
    rd = np.linalg.norm(target, axis=-1)
    theta = np.minimum(rd, theta_max)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(_NEWTON_ITERATIONS):
            theta_d, slope = _fisheye_theta_d(theta, c)
            step = (rd - theta_d) / slope
            theta = theta + step
            if not np.any(np.abs(step) > _NEWTON_STEP_TOLERANCE):
                break
        theta_d, _ = _fisheye_theta_d(theta, c)
        ok = (np.abs(theta_d - rd) <= _INVERSE_TOLERANCE) & (theta >= 0.0) & (theta < theta_max)
        scale = np.where(rd > 1e-12, np.tan(theta) / np.where(rd > 1e-12, rd, 1.0), 1.0)
        xy = target * scale[..., None]
    xy[~ok] = np.nan
    return xy


def camera_range_problems(
    *,
    fx_px: float,
    fy_px: float,
    cx_px: float,
    cy_px: float,
    width_px: int,
    height_px: int,
    distortion: object,
    distortion_model: str = "opencv5",
) -> list[tuple[str, str]]:
    """``(value name, message)`` for every camera value outside its sane range (empty: all sane).

    Names are ``width_px``, ``height_px``, ``fx_px``, ``fy_px``, ``cx_px``, ``cy_px`` and the coefficient
    names of ``distortion_model`` (:data:`DISTORTION_MODELS`, limits :data:`MODEL_DISTORTION_LIMITS`); the
    message states the value and the range, e.g. ``"fx_px = 1e+308 px is outside the sane range 1 …
    1e+06 px"``.

    Parameters
    ----------
    fx_px, fy_px : float
        Focal lengths (px); sane range :data:`FOCAL_RANGE_PX`.
    cx_px, cy_px : float
        Principal point (px); sane within :data:`PRINCIPAL_POINT_REACH` image widths (heights) outside the
        image.
    width_px, height_px : int
        Image size (px); sane range :data:`IMAGE_SIDE_RANGE_PX` per side.
    distortion : sequence of float
        The coefficients in OpenCV's order; each is checked against its limit, and coefficients beyond the
        model's count are ignored.
    distortion_model : str
        Key of :data:`MODEL_DISTORTION_LIMITS`; an unknown name is checked with the ``opencv5`` limits.
        All parameters are keyword-only; a NaN value is always reported as outside its range.

    Returns
    -------
    list of (str, str)
        ``(value name, message)`` pairs in the order above.
    """
    problems: list[tuple[str, str]] = []
    low, high = IMAGE_SIDE_RANGE_PX
    for name, value in (("width_px", width_px), ("height_px", height_px)):
        if not low <= value <= high:
            problems.append((name, f"{name} = {value} px is outside the sane range {low} … {high} px"))
    low_f, high_f = FOCAL_RANGE_PX
    for name, value in (("fx_px", fx_px), ("fy_px", fy_px)):
        if not low_f <= value <= high_f:
            problems.append(
                (name, f"{name} = {value:g} px is outside the sane range {low_f:g} … {high_f:g} px")
            )
    for name, value, side in (("cx_px", cx_px, width_px), ("cy_px", cy_px, height_px)):
        low_c, high_c = -PRINCIPAL_POINT_REACH * side, (1 + PRINCIPAL_POINT_REACH) * side
        if not low_c <= value <= high_c:
            problems.append(
                (
                    name,
                    f"{name} = {value:g} px is outside the sane range {low_c:g} … {high_c:g} px "
                    f"(at most {PRINCIPAL_POINT_REACH:g} image sizes outside the image)",
                )
            )
    coefficients = np.ravel(np.asarray(distortion, dtype=float))
    limits = MODEL_DISTORTION_LIMITS.get(distortion_model, DISTORTION_LIMITS)
    for (name, limit), value in zip(limits.items(), coefficients):
        if not abs(value) <= limit:
            problems.append(
                (name, f"distortion {name} = {value:g} is outside the sane range −{limit:g} … {limit:g}")
            )
    return problems


@dataclass(frozen=True)
class Camera:
    """A calibrated camera: intrinsics (zero skew), an OpenCV distortion model and image size.

    Parameters
    ----------
    fx_px, fy_px : float
        Focal lengths in pixels (> 0).
    cx_px, cy_px : float
        Principal point in pixels (OpenCV pixel centres).
    width_px, height_px : int
        Image size; the standard high-speed camera is 256 wide × 512 high.
    distortion : sequence of floats
        The model's coefficients in OpenCV's order (:data:`DISTORTION_MODELS`): ``k1, k2, p1, p2, k3`` for
        ``opencv5``, ``k1, k2, p1, p2, k3, k4, k5, k6`` for ``opencv8``, ``k1, k2, k3, k4`` for ``fisheye``;
        empty (the default) for zeros, an ideal pinhole.
    distortion_model : {"opencv5", "opencv8", "fisheye"}
        Which OpenCV model ``distortion`` belongs to (default ``opencv5``). :meth:`project` and
        :meth:`unproject` apply it, so triangulation and everything else that uses the camera work with any.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int = 256
    height_px: int = 512
    distortion: tuple[float, ...] = field(default=())
    distortion_model: str = "opencv5"

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            positive = {"low": 0.0, "low_open": True} if name in ("fx_px", "fy_px") else {}
            object.__setattr__(self, name, check_number(f"Camera.{name}", getattr(self, name), **positive))
        for name in ("width_px", "height_px"):
            object.__setattr__(self, name, check_int(f"Camera.{name}", getattr(self, name), low=1))
        model = self.distortion_model
        if not isinstance(model, str) or model not in DISTORTION_MODELS:
            raise ValueError(
                f"Camera.distortion_model must be one of {', '.join(DISTORTION_MODELS)}, got {model!r}"
            )
        n = len(DISTORTION_MODELS[model])
        coeffs = as_float_array(self.distortion, (None,), "Camera.distortion")
        if coeffs.size == 0:
            coeffs = np.zeros(n)
        if coeffs.size != n:
            others = [m for m, names in DISTORTION_MODELS.items() if len(names) == coeffs.size]
            hint = f" (give distortion_model={others[0]!r})" if others else ""
            raise ValueError(
                f"Camera.distortion: the {model} model has {n} coefficients "
                f"({', '.join(DISTORTION_MODELS[model])}), got {coeffs.size}{hint}"
            )
        require_finite(coeffs, "Camera.distortion")
        object.__setattr__(self, "distortion", tuple(float(c) for c in coeffs))
        problems = camera_range_problems(
            fx_px=self.fx_px, fy_px=self.fy_px, cx_px=self.cx_px, cy_px=self.cy_px,
            width_px=self.width_px, height_px=self.height_px, distortion=coeffs, distortion_model=model,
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
        distortion_model: str | None = None,
    ) -> Camera:
        """Build a camera from a 3×3 intrinsic matrix (zero skew) and ``image_size_px = (W, H)``.

        ``distortion_model`` defaults to the pinhole model of that many coefficients (none or 5: ``opencv5``,
        8: ``opencv8``); a fisheye camera must say ``"fisheye"``."""
        K = as_float_array(K, (3, 3), "K")
        require_finite(K, "K")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
            raise ValueError(f"K[0][1] (skew) must be 0, got {K[0, 1]!r}")
        if np.any(np.abs(K[2] - (0.0, 0.0, 1.0)) > 1e-12) or abs(K[1, 0]) > 1e-12:
            raise ValueError(f"K must have the form [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()!r}")
        dist = (
            np.zeros(0) if distortion is None else np.ravel(as_float_array(distortion, (None,), "distortion"))
        )
        if distortion_model is None:
            distortion_model = "opencv8" if dist.size == 8 else "opencv5"
        return cls(
            fx_px=K[0, 0],
            fy_px=K[1, 1],
            cx_px=K[0, 2],
            cy_px=K[1, 2],
            width_px=image_size_px[0],
            height_px=image_size_px[1],
            distortion=tuple(dist),
            distortion_model=distortion_model,
        )

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix (a fresh array)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def distortion_coefficients(self) -> np.ndarray:
        """The distortion coefficients as an array, in OpenCV's order: ``(k1, k2, p1, p2, k3)`` (5,) for
        ``opencv5`` and ``(k1, …, k6)`` (8,) for ``opencv8``, both what ``cv2.projectPoints`` and the other
        pinhole functions take; ``(k1, k2, k3, k4)`` (4,) for ``fisheye``, what the ``cv2.fisheye`` functions
        take (never pass those to the pinhole functions: see :attr:`is_fisheye`)."""
        return np.array(self.distortion)

    @property
    def distortion_names(self) -> tuple[str, ...]:
        """Names of the coefficients of :attr:`distortion` (``("k1", "k2", "p1", "p2", "k3")`` for
        ``opencv5``)."""
        return DISTORTION_MODELS[self.distortion_model]

    @property
    def is_fisheye(self) -> bool:
        """Whether the model is ``cv2.fisheye``'s (OpenCV's pinhole functions cannot take its
        coefficients)."""
        return self.distortion_model == "fisheye"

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
            the distortion map folds back (see :func:`max_valid_radius`) give NaN. The same numbers as
            ``cv2.projectPoints`` (pinhole models) or ``cv2.fisheye.projectPoints`` (fisheye).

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
        return self.normalized_to_pixels(self.distort(xy))

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply this camera's distortion model to ideal normalised coordinates (..., 2)
        (:func:`distort_normalized`)."""
        return distort_normalized(
            np.asarray(xy, dtype=float), self.distortion_coefficients, model=self.distortion_model
        )

    def undistort(self, xy_distorted: np.ndarray) -> np.ndarray:
        """Invert :meth:`distort` exactly (:func:`undistort_normalized`; NaN where there is no inverse)."""
        return undistort_normalized(
            np.asarray(xy_distorted, dtype=float), self.distortion_coefficients, model=self.distortion_model
        )

    @cached_property
    def _max_valid_radius(self) -> float:
        return max_valid_radius(self.distortion_coefficients, model=self.distortion_model)

    def unproject(self, uv_px: np.ndarray) -> np.ndarray:
        """Unit viewing rays (camera frame) of distorted pixel positions: the exact inverse
        of :meth:`project`.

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
        xy = self.undistort(self.pixels_to_normalized(uv))
        rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Map (already distorted) normalised coordinates to pixels with K."""
        return np.stack([self.fx_px * xy[..., 0] + self.cx_px, self.fy_px * xy[..., 1] + self.cy_px], axis=-1)

    def pixels_to_normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """Map pixels to (still distorted) normalised coordinates with K⁻¹."""
        return np.stack(
            [(uv_px[..., 0] - self.cx_px) / self.fx_px, (uv_px[..., 1] - self.cy_px) / self.fy_px], axis=-1
        )

    def contains(self, uv_px: np.ndarray, *, margin_px: float = 0.0) -> np.ndarray:
        """Whether pixel positions lie inside the image (pixel edges at -0.5 and W-0.5), shrunk by
        ``margin_px``."""
        uv = np.asarray(uv_px, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5 + margin_px)
                & (uv[..., 0] <= self.width_px - 0.5 - margin_px)
                & (uv[..., 1] >= -0.5 + margin_px)
                & (uv[..., 1] <= self.height_px - 0.5 - margin_px)
            )
