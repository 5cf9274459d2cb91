"""Checkerboard views through a wide-angle endoscope camera (any distortion model of
:class:`~vocalgrid.toolkit.geometry.Camera`), rendered with OpenCV (no Mitsuba): fixtures for the camera
calibration's tests and benchmark (``vocalgrid bench calibrate``).

A printed checkerboard (white margin of one square, darker surroundings) is warped through a pinhole camera
with strong barrel distortion (k1 ≈ −0.3) from varied poses, each output pixel averaged over 2 × 2 samples
(as a sensor's pixels do); then vignetting, a defocus blur, signal-dependent noise and JPEG compression. The
true corners are the board corners projected through the same camera (OpenCV pixel centres,
``docs/conventions.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vocalgrid.toolkit.calibration.boards import BoardSpec
from vocalgrid.toolkit.geometry import Camera

__all__ = ["SyntheticBoardViews", "ENDOSCOPE_BOARD", "endoscope_camera", "wide_angle_checkerboard_views"]

#: The board of the generated views: 11 × 8 squares (10 × 7 inner corners) of 2 mm.
ENDOSCOPE_BOARD = BoardSpec(kind="checkerboard", squares=(11, 8), square_mm=2.0)


#: The lens of :func:`endoscope_camera` per distortion model: focal length as a fraction of the image width
#: and the distortion coefficients.
_LENSES = {
    "opencv5": (0.54, (-0.30, 0.09, 4e-4, -3e-4, 0.0)),
    "opencv8": (0.54, (0.40, 0.05, 4e-4, -3e-4, 0.0, 0.75, 0.12, 0.0)),
    "fisheye": (0.45, (0.03, -0.02, 0.004, -0.001)),
}


def endoscope_camera(image_size_px: tuple[int, int] = (1664, 1232), *, model: str = "opencv5") -> Camera:
    """The wide-angle camera of the generated views, the principal point a few pixels off the centre.

    ``model="opencv5"`` (default): fx = fy = 0.54 · width (900 px at 1664 px, about 85° across), k1 = −0.30,
    k2 = 0.09, slight tangential terms. ``"opencv8"``: the same focal length with a rational barrel distortion
    of about the same strength. ``"fisheye"``: a ``cv2.fisheye`` lens with fx = fy = 0.45 · width, about 125°
    across (nearly equidistant, k1 … k4 = 0.03, −0.02, 0.004, −0.001), far wider than a polynomial fits.

    Parameters
    ----------
    image_size_px : (W, H)
        Image width and height (px).
    model : {"opencv5", "opencv8", "fisheye"}
        Distortion model and lens (see above).

    Returns
    -------
    Camera
        fx = fy as above, principal point ``(0.5·(W − 1) + 0.004·W, 0.5·(H − 1) − 0.005·H)`` px (OpenCV pixel
        centres: about 7 px right of and 6 px above the centre at 1664 × 1232), no skew.

    Raises
    ------
    ValueError
        For an unknown ``model``.
    """
    if model not in _LENSES:
        raise ValueError(f"model must be one of {', '.join(_LENSES)}, got {model!r}")
    width, height = (int(v) for v in image_size_px)
    fraction, distortion = _LENSES[model]
    f = fraction * width
    K = np.array(
        [
            [f, 0.0, 0.5 * (width - 1) + 0.004 * width],
            [0.0, f, 0.5 * (height - 1) - 0.005 * height],
            [0.0, 0.0, 1.0],
        ]
    )
    return Camera.from_matrix(K, np.array(distortion), image_size_px=(width, height), distortion_model=model)


@dataclass(frozen=True)
class SyntheticBoardViews:
    """Generated views and their truth.

    Attributes
    ----------
    images : tuple of (H, W) uint8 arrays
        The views as decoded from ``jpeg``.
    jpeg : tuple of bytes
        The JPEG files (write them as they are: re-encoding compresses twice).
    truth_uv_px : (V, N, 2) float array
        True inner-corner positions per view (distorted image, px), in :meth:`BoardSpec.corner_xyz_mm` order.
    rvecs, tvecs : (V, 3) float arrays
        ``R_cam_from_board`` (Rodrigues) and ``t_cam_from_board_mm`` per view.
    camera : Camera
    board : BoardSpec
    """

    images: tuple[np.ndarray, ...]
    jpeg: tuple[bytes, ...]
    truth_uv_px: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    camera: Camera
    board: BoardSpec


def _rotation(rng: np.random.Generator, max_tilt_deg: float) -> np.ndarray:
    """A board turned by up to ``max_tilt_deg`` about the camera's x and y axes and by any angle about its
    normal."""
    roll = rng.uniform(-math.pi, math.pi)
    tilt_x, tilt_y = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
    Rx = cv2.Rodrigues(np.array([tilt_x, 0.0, 0.0]))[0]
    Ry = cv2.Rodrigues(np.array([0.0, tilt_y, 0.0]))[0]
    return Ry @ Rx @ Rz


def wide_angle_checkerboard_views(
    n_views: int = 20,
    *,
    rng: np.random.Generator | int | None = 0,
    image_size_px: tuple[int, int] = (1664, 1232),
    board: BoardSpec = ENDOSCOPE_BOARD,
    camera: Camera | None = None,
    max_tilt_deg: float = 35.0,
    board_fraction: tuple[float, float] = (0.35, 0.7),
    blur_px: tuple[float, float] = (1.0, 2.2),
    noise_dn: float = 5.0,
    jpeg_quality: int = 85,
    model: str = "opencv5",
) -> SyntheticBoardViews:
    """``n_views`` checkerboard views through a wide-angle camera, the whole board (and its margin) in each.

    Parameters
    ----------
    n_views : int
    rng : Generator, int or None
        Random poses, blur and noise.
    image_size_px : (W, H)
    board : BoardSpec
        A checkerboard.
    camera : Camera, optional
        Any distortion model; default :func:`endoscope_camera` of ``image_size_px`` and ``model``.
    max_tilt_deg : float
        Largest tilt of the board about the camera's x and y axes.
    board_fraction : (float, float)
        Range of the board's width (squares only) as a fraction of the image width, seen head-on at the pose's
        distance.
    blur_px : (float, float)
        Range of the Gaussian defocus σ (px).
    noise_dn : float
        Noise σ (grey levels) at mid-grey; it grows with the square root of the signal.
    jpeg_quality : int
    model : {"opencv5", "opencv8", "fisheye"}
        The lens of the default camera (:func:`endoscope_camera`); ignored when ``camera`` is given.

    Returns
    -------
    SyntheticBoardViews
    """
    if board.kind != "checkerboard":
        raise ValueError(f"board must be a checkerboard, got {board.kind!r}")
    if n_views < 1:
        raise ValueError(f"n_views must be at least 1, got {n_views}")
    rng = np.random.default_rng(rng)
    camera = endoscope_camera(image_size_px, model=model) if camera is None else camera
    width, height = camera.image_size_px
    # every output pixel's 2 × 2 samples as normalised (undistorted) image coordinates, once for all views:
    # exact on every 4th sample along both axes (nodes placed so that cv2.resize's ×4 puts them where they
    # belong), bilinear between (the map is smooth: at most 0.0015 px off in the image, median 0.0003 px)
    fine, step = 2, 4
    nx, ny = -(-fine * width // step), -(-fine * height // step)
    nodes_u = (step * np.arange(nx) + 0.5 * (step - 1) + 0.5) / fine - 0.5
    nodes_v = (step * np.arange(ny) + 0.5 * (step - 1) + 0.5) / fine - 0.5
    uu, vv = np.meshgrid(nodes_u, nodes_v)
    node_uv = np.stack([uu.ravel(), vv.ravel()], axis=-1)
    if camera.distortion_model == "opencv5":  # (as the first version: the same views, byte for byte)
        nodes = cv2.undistortPointsIter(node_uv.reshape(-1, 1, 2), camera.K, camera.distortion_coefficients,
                                        None, None,
                                        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40,
                                         1e-12))  # fmt: skip
    else:  # any other model through the camera's exact inverse; pixels without one see the background
        rays = camera.unproject(node_uv)
        nodes = np.nan_to_num(rays[:, :2] / rays[:, 2:3], nan=-1e6)
    nodes = nodes.reshape(ny, nx, 2).astype(np.float32)
    xy_n = np.ascontiguousarray(
        cv2.resize(nodes, (step * nx, step * ny), interpolation=cv2.INTER_LINEAR)[
            : fine * height, : fine * width
        ]
    )
    border = np.concatenate([nodes[0], nodes[-1], nodes[:, 0], nodes[:, -1]]).astype(np.float64)
    # radial vignetting of the endoscope's optics (cos⁴-like: 55 % of the centre's light in the image corners)
    r2 = (
        (np.arange(width) - camera.cx_px)[None, :] ** 2 + (np.arange(height) - camera.cy_px)[:, None] ** 2
    ) / (0.5 * math.hypot(width, height)) ** 2
    vignetting = 1.0 / (1.0 + 0.35 * r2) ** 2

    sx, sy = board.squares
    ppm = 24.0 / board.square_mm  # texture: 24 texels per square
    pattern = board.render(ppm).astype(np.float32)
    margin = int(round(board.square_mm * ppm))
    texture = cv2.copyMakeBorder(pattern, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255.0)
    texture = 30.0 + texture * (160.0 / 255.0)  # black 30, white 190 grey levels before vignetting
    width_mm, height_mm = board.size_mm
    edge_mm = np.stack([np.r_[np.linspace(-1, sx + 1, 40), np.full(40, sx + 1), np.linspace(sx + 1, -1, 40),
                              np.full(40, -1)],
                        np.r_[np.full(40, -1), np.linspace(-1, sy + 1, 40), np.full(40, sy + 1),
                              np.linspace(sy + 1, -1, 40)],
                        np.zeros(160)], axis=-1) * board.square_mm  # fmt: skip
    corners = board.corner_xyz_mm()
    images, jpegs, truths, rvecs, tvecs = [], [], [], [], []
    attempts = 0
    while len(images) < n_views:
        attempts += 1
        if attempts > 200 * n_views:
            raise ValueError("could not place the board inside the image; widen board_fraction or the image")
        R = _rotation(rng, max_tilt_deg)
        distance = camera.fx_px * width_mm / (rng.uniform(*board_fraction) * width)
        target = rng.uniform((0.15 * width, 0.15 * height), (0.85 * width, 0.85 * height))
        ray = camera.unproject(target)
        centre = ray * distance / ray[2]
        t = centre - R @ np.array([0.5 * width_mm, 0.5 * height_mm, 0.0])
        outline_uv = camera.project(edge_mm @ R.T + t)
        if not np.all(np.isfinite(outline_uv)) or not np.all(camera.contains(outline_uv, margin_px=12.0)):
            continue
        # board (texture) coordinates of every sample: the ray through it meets the plane z_board = 0, a
        # homography of the normalised coordinates; all samples in front of the camera (checked on the border,
        # which bounds them: the homography's denominator is linear)
        norm_from_board = np.column_stack([R[:, 0], R[:, 1], t])
        board_from_norm = np.linalg.inv(norm_from_board)
        if camera.distortion_model == "opencv5" and np.any(
            np.c_[border, np.ones(len(border))] @ board_from_norm[2] <= 0
        ):
            continue
        texture_from_board = np.array(
            [
                [ppm, 0.0, board.square_mm * ppm - 0.5],
                [0.0, ppm, board.square_mm * ppm - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )
        maps = cv2.perspectiveTransform(xy_n, texture_from_board @ board_from_norm)
        if (
            camera.distortion_model != "opencv5"
        ):  # a wider lens: the rays that meet the plane behind the camera see the background
            behind = (
                xy_n[..., 0] * board_from_norm[2, 0]
                + xy_n[..., 1] * board_from_norm[2, 1]
                + board_from_norm[2, 2]
                <= 0
            )
            maps[behind] = -1e6
        map_x, map_y = maps[..., 0], maps[..., 1]
        background = float(rng.uniform(35.0, 70.0))
        sampled = cv2.remap(
            texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background
        )
        image = cv2.resize(sampled, (width, height), interpolation=cv2.INTER_AREA)
        # a light gradient across the board (the endoscope's light is off-axis), then the vignetting
        gx, gy = rng.uniform(-0.15, 0.15, 2)
        ramp = (
            1.0
            + gx * (np.arange(width) / width - 0.5)[None, :]
            + gy * (np.arange(height) / height - 0.5)[:, None]
        )
        image = image * ramp * vignetting
        sigma = float(rng.uniform(*blur_px))
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), sigma)
        image = image + noise_dn * np.sqrt(np.maximum(image, 0.0) / 128.0) * rng.standard_normal(image.shape)
        grey = np.clip(np.round(image), 0, 255).astype(np.uint8)
        ok, encoded = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        data = encoded.tobytes()
        jpegs.append(data)
        images.append(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE))
        truths.append(camera.project(corners @ R.T + t))
        rvecs.append(cv2.Rodrigues(R)[0].ravel())
        tvecs.append(t)
    return SyntheticBoardViews(images=tuple(images), jpeg=tuple(jpegs), truth_uv_px=np.asarray(truths),
                               rvecs=np.asarray(rvecs), tvecs=np.asarray(tvecs), camera=camera,
                               board=board)  # fmt: skip
