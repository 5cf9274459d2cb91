"""Camera intrinsics from views of a planar board (``cv2.calibrateCameraExtended``; ``cv2.fisheye.calibrate``
for the fisheye model), with any of the camera's distortion models and a held-out choice between them.

Per-view reprojection errors, iterative rejection of bad views, parameter standard deviations and a
coverage picture of where in the image corners were seen. Pixels follow ``docs/conventions.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from vocalgrid.toolkit.geometry import DISTORTION_MODELS, Camera

from .boards import BoardDetection, BoardNotFound, BoardSpec, detect_board

__all__ = [
    "CameraCalibration",
    "calibrate_camera",
    "calibrate_camera_from_images",
    "coverage_map",
    "CalibrationError",
    "conditioning_warnings",
    "CAMERA_MODELS",
    "ModelChoice",
    "intrinsic_names",
    "choose_camera_model",
    "AUTO_ORDER",
    "AUTO_MARGIN",
]

#: Warn when a focal length's standard deviation exceeds this fraction of it.
MAX_FOCAL_STD_FRACTION = 0.005
#: Warn when the principal point's standard deviation exceeds this (px).
MAX_PRINCIPAL_POINT_STD_PX = 2.0
#: Fewest views, and fewest views tilted by more than :data:`MIN_TILT_DEG`, before a warning.
MIN_GOOD_VIEWS = 8
MIN_TILTED_VIEWS = 4
MIN_TILT_DEG = 15.0

log = logging.getLogger(__name__)

#: Names of the intrinsic parameters of the ``opencv5`` model, in the order
#: of :attr:`CameraCalibration.std_intrinsics`.
INTRINSIC_NAMES = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3")
#: What ``model=`` of :func:`calibrate_camera` takes: a distortion model of :class:`Camera`, or ``"auto"``.
CAMERA_MODELS = (*DISTORTION_MODELS, "auto")
#: The order in which ``model="auto"`` weighs the models (simplest first: the HLE-compatible default, then the
#: fisheye model with fewer coefficients, then the rational one); a later one is taken only if it lowers the
#: held-out RMS of the one chosen so far by :data:`AUTO_MARGIN`.
AUTO_ORDER = ("opencv5", "fisheye", "opencv8")
#: Least relative drop of the held-out RMS for ``model="auto"`` to take a richer model (5 %).
AUTO_MARGIN = 0.05
#: Folds of the held-out comparison (fewer when there are fewer views).
AUTO_FOLDS = 5


def intrinsic_names(model: str = "opencv5") -> tuple[str, ...]:
    """``fx_px, fy_px, cx_px, cy_px`` and the distortion coefficients of ``model`` (the order of
    :attr:`CameraCalibration.std_intrinsics`).

    Parameters
    ----------
    model : {"opencv5", "opencv8", "fisheye"}
        A distortion model of :class:`~vocalgrid.toolkit.geometry.Camera`.

    Returns
    -------
    tuple of str
        The 4 + n parameter names, e.g. 9 for ``opencv5`` (:data:`INTRINSIC_NAMES`).
    """
    return ("fx_px", "fy_px", "cx_px", "cy_px", *DISTORTION_MODELS[model])


@dataclass(frozen=True)
class ModelChoice:
    """How ``model="auto"`` chose the distortion model.

    Attributes
    ----------
    model : str
        The model taken.
    held_out_rms_px : dict of str to float
        Each candidate's reprojection RMS over views it was not fitted to (px; each view's board pose fitted
        to the view itself, the camera to the other folds); NaN where the model could not be fitted.
    folds : int
        Number of folds.
    margin : float
        Least relative drop of the held-out RMS for a richer model (:data:`AUTO_MARGIN`).
    """

    model: str
    held_out_rms_px: dict[str, float]
    folds: int
    margin: float = AUTO_MARGIN

    @property
    def detail(self) -> str:
        """One line for people: each model's held-out RMS and the choice."""
        scores = ", ".join(f"{m} {v:.4f} px" for m, v in self.held_out_rms_px.items())
        return (
            f"{self.model} (held-out RMS over {self.folds} folds: {scores}; a richer model is taken when it "
            f"lowers the held-out RMS by at least {100 * self.margin:g} %)"
        )

    def summary(self) -> dict[str, object]:
        return {
            "model": self.model,
            "held_out_rms_px": dict(self.held_out_rms_px),
            "folds": self.folds,
            "margin": self.margin,
        }


class CalibrationError(ValueError):
    """A calibration could not be computed from the given views (too few, degenerate, not found)."""


@dataclass(frozen=True)
class CameraCalibration:
    """Result of :func:`calibrate_camera`.

    Attributes
    ----------
    camera : Camera
        The calibrated camera.
    rms_px : float
        Reprojection RMS over all corners of the kept views (px).
    view_names : tuple of str
        Names of all views given (kept and rejected), in input order.
    view_rms_px : (V,) float array
        Reprojection RMS per view (px), NaN for views without a board; rejected views keep the value they
        had in the calibration that rejected them.
    kept : (V,) bool array
        Which views the final calibration used.
    std_intrinsics : (4 + n,) float array
        Standard deviations of ``fx, fy, cx, cy`` (px) and the n distortion coefficients of the camera's model
        (:attr:`intrinsic_names`; 9 values for ``opencv5``, :data:`INTRINSIC_NAMES`).
    n_corners : (V,) int array
        Corners detected per view.
    coverage : (rows, cols) int array
        Corners of the kept views per image cell (see :func:`coverage_map`).
    rvecs, tvecs : (V, 3) float arrays
        Board pose per view (``R_cam_from_board`` as a Rodrigues vector, ``t_cam_from_board_mm``); NaN
        for views not kept.
    warnings : tuple of str
        What the views cannot fix and which views to add (:func:`conditioning_warnings`).
    detections : tuple of BoardDetection or None
        The detections used (one per view), for a later joint refinement.
    model_choice : ModelChoice or None
        With ``model="auto"``: every candidate model's held-out RMS and the choice.
    """

    camera: Camera
    rms_px: float
    view_names: tuple[str, ...]
    view_rms_px: np.ndarray
    kept: np.ndarray
    std_intrinsics: np.ndarray
    n_corners: np.ndarray
    coverage: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    warnings: tuple[str, ...] = ()
    detections: tuple[BoardDetection | None, ...] = ()
    model_choice: ModelChoice | None = field(default=None)

    @property
    def intrinsic_names(self) -> tuple[str, ...]:
        """Names of :attr:`std_intrinsics` (:func:`intrinsic_names` of the camera's model)."""
        return intrinsic_names(self.camera.distortion_model)

    def summary(self) -> dict[str, object]:
        """A JSON-friendly summary (numbers only)."""
        cam = self.camera
        return {
            "fx_px": cam.fx_px,
            "fy_px": cam.fy_px,
            "cx_px": cam.cx_px,
            "cy_px": cam.cy_px,
            "distortion_model": cam.distortion_model,
            "distortion": list(cam.distortion),
            "image_size_px": list(cam.image_size_px),
            "rms_px": self.rms_px,
            "std": dict(zip(self.intrinsic_names, self.std_intrinsics.tolist())),
            "views": len(self.view_names),
            "views_kept": int(self.kept.sum()),
            "rejected": [n for n, k in zip(self.view_names, self.kept) if not k],
            "coverage_fraction": float(np.mean(self.coverage > 0)),
            "detectors": sorted({d.method for d in self.detections if d is not None}),
            "corners": int(self.n_corners[self.kept].sum()),
            "corners_added": int(
                sum(d.n_added for d, k in zip(self.detections, self.kept) if d is not None and k)
            ),
            "corners_edge_refined": int(
                sum(d.n_edge_refined for d, k in zip(self.detections, self.kept) if d is not None and k)
            ),
            "warnings": list(self.warnings),
            **({"model_choice": self.model_choice.summary()} if self.model_choice is not None else {}),
        }


def conditioning_warnings(
    camera: Camera,
    std_intrinsics: np.ndarray,
    rvecs: np.ndarray,
    uv_px: Sequence[np.ndarray],
) -> tuple[str, ...]:
    """What a set of board views cannot fix, and which views to add.

    Parameters
    ----------
    camera : Camera
        The calibrated camera.
    std_intrinsics : (4 + n,) array
        Standard deviations of fx, fy, cx, cy (px) and the n distortion coefficients of the camera's model
        (9 values for ``opencv5``); only the first four are judged.
    rvecs : (V, 3) array
        Board rotations of the views used (Rodrigues).
    uv_px : sequence of (M, 2) arrays
        Corners of the views used.

    Returns
    -------
    tuple of str
        One sentence per problem (empty when the views are fine): focal-length std above
        :data:`MAX_FOCAL_STD_FRACTION` of f, principal-point std above :data:`MAX_PRINCIPAL_POINT_STD_PX`,
        fewer than :data:`MIN_GOOD_VIEWS` views or :data:`MIN_TILTED_VIEWS` views tilted by
        ≥ :data:`MIN_TILT_DEG`°, image regions (thirds of the image) without corners.
    """
    out: list[str] = []
    std = np.asarray(std_intrinsics, dtype=float)
    rv = np.asarray(rvecs, dtype=float).reshape(-1, 3)
    n = len(rv)
    tilts = (
        np.degrees(np.arccos(np.clip(np.abs([cv2.Rodrigues(r)[0][2, 2] for r in rv]), 0, 1)))
        if n
        else np.zeros(0)
    )
    n_tilted = int(np.sum(tilts >= MIN_TILT_DEG))
    width, height = camera.image_size_px
    names = (("top", "middle", "bottom"), ("left", "centre", "right"))
    seen = np.zeros((3, 3), bool)
    for uv in uv_px:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        c = np.clip(((uv[:, 0] + 0.5) * 3 // width).astype(int), 0, 2)
        r = np.clip(((uv[:, 1] + 0.5) * 3 // height).astype(int), 0, 2)
        seen[r, c] = True
    empty = [
        f"{names[0][r]}-{names[1][c]}" if (r, c) != (1, 1) else "centre"
        for r in range(3)
        for c in range(3)
        if not seen[r, c]
    ]
    advice = []
    if n < MIN_GOOD_VIEWS:
        advice.append(f"at least {MIN_GOOD_VIEWS} views (got {n})")
    if n_tilted < MIN_TILTED_VIEWS:
        advice.append(
            f"views with the board tilted by 20–40° about different axes (only {n_tilted} of {n} tilted by ≥ "
            f"{MIN_TILT_DEG:g}°)"
        )
    if empty:
        advice.append(
            "views that put the board's corners into the image's "
            + ", ".join(empty)
            + " region"
            + ("s" if len(empty) > 1 else "")
        )
    add = (
        ("; add " + "; ".join(advice))
        if advice
        else "; add views at other distances, tilts and image positions"
    )
    for name, value, s in (("fx", camera.fx_px, std[0]), ("fy", camera.fy_px, std[1])):
        if not np.isfinite(s) or s > MAX_FOCAL_STD_FRACTION * value:
            out.append(f"the views do not fix the focal length: {name} = {value:.1f} ± {s:.1f} px "
                       f"({100 * s / value:.1f} %, more than {100 * MAX_FOCAL_STD_FRACTION:g} "
                       f"%){add}")  # fmt: skip
            break
    for name, value, s in (("cx", camera.cx_px, std[2]), ("cy", camera.cy_px, std[3])):
        if not np.isfinite(s) or s > MAX_PRINCIPAL_POINT_STD_PX:
            out.append(
                f"the views do not fix the principal point: {name} = {value:.1f} ± {s:.1f} px (more than "
                f"{MAX_PRINCIPAL_POINT_STD_PX:g} px){add}"
            )
            break
    if not out and advice:
        out.append("the calibration is fixed by few or similar views; " + add[2:])
    return tuple(out)


def coverage_map(
    uv_px: Sequence[np.ndarray], image_size_px: tuple[int, int], *, cell_px: int = 16
) -> np.ndarray:
    """Count corners per image cell.

    Parameters
    ----------
    uv_px : sequence of (M_i, 2) arrays
        Corner positions per view (px).
    image_size_px : (W, H)
    cell_px : int
        Cell side (px).

    Returns
    -------
    (ceil(H / cell_px), ceil(W / cell_px)) int array
        ``counts[row, col]``; zero cells are parts of the image the calibration has not seen.
    """
    width, height = image_size_px
    rows, cols = -(-height // cell_px), -(-width // cell_px)
    counts = np.zeros((rows, cols), dtype=np.int64)
    for uv in uv_px:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        c = np.clip(np.floor((uv[:, 0] + 0.5) / cell_px).astype(int), 0, cols - 1)
        r = np.clip(np.floor((uv[:, 1] + 0.5) / cell_px).astype(int), 0, rows - 1)
        np.add.at(counts, (r, c), 1)
    return counts


#: Least ratio of the smaller to the larger spread of a view's board corners: corners on (nearly) one line
#: fix no homography (OpenCV's initial estimate fails on them).
_MIN_CORNER_SPREAD_RATIO = 0.05


def _spans(detection: BoardDetection) -> bool:
    xy = np.asarray(detection.xyz_board_mm, dtype=float)[:, :2]
    spread = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    return bool(spread[0] > 0 and spread[-1] >= _MIN_CORNER_SPREAD_RATIO * spread[0])


def _spans_the_board(detection: BoardDetection, name: str) -> bool:
    """The view's corners span the board plane (not all on one row or column)."""
    if not _spans(detection):
        log.warning(
            "%s: the %d board corners found lie on one line; the view is not used", name, detection.n_corners
        )
        return False
    return True


def _run_opencv(detections: Sequence[BoardDetection], image_size_px: tuple[int, int], flags: int,
                initial: Camera | None = None, model: str = "opencv5") -> tuple:  # fmt: skip
    """One OpenCV calibration: ``(rms, K, D, rvecs, tvecs, std_intrinsics, std_extrinsics, per_view_rms)``
    (``std_intrinsics`` None for the fisheye model, whose OpenCV calibration gives none)."""
    if model == "fisheye":
        return _run_fisheye(detections, image_size_px, flags, initial)
    objects = [d.xyz_board_mm.astype(np.float32).reshape(-1, 1, 3) for d in detections]
    images = [d.uv_px.astype(np.float32).reshape(-1, 1, 2) for d in detections]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    K = D = None
    if model == "opencv8":
        flags |= cv2.CALIB_RATIONAL_MODEL
    if initial is not None:
        # (OpenCV 4.14's calibrateCamera takes no first poses: it ignores CALIB_USE_EXTRINSIC_GUESS)
        K, D = initial.K.copy(), np.asarray(initial.distortion_coefficients, dtype=np.float64).copy()
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    return cv2.calibrateCameraExtended(
        objects, images, tuple(int(v) for v in image_size_px), K, D, flags=flags, criteria=criteria
    )


def _fisheye_flags(flags: int) -> int:
    """``cv2.fisheye`` flags for the pinhole flags this module sets (``CALIB_FIX_K3`` holds the fisheye's
    highest term, k4)."""
    out = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    if flags & cv2.CALIB_FIX_K3:
        out |= cv2.fisheye.CALIB_FIX_K4
    return out


def _run_fisheye(
    detections: Sequence[BoardDetection], image_size_px: tuple[int, int], flags: int, initial: Camera | None
) -> tuple:
    """``cv2.fisheye.calibrate`` with the same outputs as :func:`_run_opencv` (per-view RMS computed here)."""
    objects = [d.xyz_board_mm.astype(np.float64).reshape(-1, 1, 3) for d in detections]
    images = [d.uv_px.astype(np.float64).reshape(-1, 1, 2) for d in detections]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    fisheye_flags = _fisheye_flags(flags)
    K, D = np.eye(3), np.zeros((4, 1))
    if initial is not None and initial.is_fisheye:
        K, D = (
            initial.K.copy(),
            np.asarray(initial.distortion_coefficients, dtype=np.float64).reshape(4, 1).copy(),
        )
        fisheye_flags |= cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(objects, images, tuple(int(v) for v in image_size_px), K, D,
                                                  flags=fisheye_flags, criteria=criteria)  # fmt: skip
    camera = Camera.from_matrix(
        np.asarray(K, dtype=float),
        np.ravel(D),
        image_size_px=tuple(image_size_px),
        distortion_model="fisheye",
    )
    squared, per_view = 0.0, []
    for obj, img, r, t in zip(objects, images, rvecs, tvecs):
        e2 = _squared_errors(camera, obj.reshape(-1, 3), img.reshape(-1, 2), np.ravel(r), np.ravel(t))
        squared += float(np.sum(e2))
        per_view.append(math.sqrt(float(np.mean(e2))))
    rms = math.sqrt(squared / sum(len(o) for o in objects))
    return rms, K, D, rvecs, tvecs, None, None, np.array(per_view).reshape(-1, 1)


def _squared_errors(
    camera: Camera, xyz_board_mm: np.ndarray, uv_px: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> np.ndarray:
    """Squared reprojection error (px²) of each board point with the board at (rvec, tvec); inf where it does
    not project."""
    R = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    e2 = np.sum((camera.project(xyz_board_mm @ R.T + np.ravel(tvec)) - uv_px) ** 2, axis=-1)
    return np.where(np.isfinite(e2), e2, np.inf)


def _std_by_jacobian(
    camera: Camera,
    detections: Sequence[BoardDetection],
    rvecs: Sequence[np.ndarray],
    tvecs: Sequence[np.ndarray],
) -> np.ndarray:
    """Standard deviations of fx, fy, cx, cy and the distortion coefficients from the reprojection Jacobian
    (over the intrinsics and every board pose, by central differences), as OpenCV's
    ``calibrateCameraExtended`` gives them for the pinhole models: σ² (JᵀJ)⁻¹ with σ² the residual
    variance."""
    n_int = 4 + len(camera.distortion)
    base = np.array([camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, *camera.distortion])
    poses = np.concatenate([np.r_[np.ravel(r), np.ravel(t)] for r, t in zip(rvecs, tvecs)])
    theta0 = np.r_[base, poses]

    obj = np.concatenate([np.asarray(d.xyz_board_mm, dtype=float) for d in detections])
    uv = np.concatenate([np.asarray(d.uv_px, dtype=float) for d in detections])
    view = np.repeat(np.arange(len(detections)), [len(d.uv_px) for d in detections])

    def residuals(theta: np.ndarray) -> np.ndarray:
        cam = Camera(fx_px=theta[0], fy_px=theta[1], cx_px=theta[2], cy_px=theta[3], width_px=camera.width_px,
                     height_px=camera.height_px, distortion=tuple(theta[4:n_int]),
                     distortion_model=camera.distortion_model)  # fmt: skip
        pose = theta[n_int:].reshape(-1, 6)
        R = np.stack([cv2.Rodrigues(p[:3].reshape(3, 1))[0] for p in pose])
        xyz = np.einsum("nij,nj->ni", R[view], obj) + pose[view, 3:]
        return (cam.normalized_to_pixels(cam.distort(_normalized(xyz))) - uv).ravel()

    r0 = residuals(theta0)
    J = np.empty((r0.size, theta0.size))
    for j in range(theta0.size):
        h = 1e-6 * max(1.0, abs(theta0[j]))
        up, down = theta0.copy(), theta0.copy()
        up[j] += h
        down[j] -= h
        J[:, j] = (residuals(up) - residuals(down)) / (2.0 * h)
    dof = max(1, r0.size - theta0.size)
    sigma2 = float(r0 @ r0) / dof
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(n_int, np.nan)
    return np.sqrt(np.maximum(np.diag(cov)[:n_int], 0.0))


def _normalized(xyz: np.ndarray) -> np.ndarray:
    return xyz[:, :2] / xyz[:, 2:3]


@contextlib.contextmanager
def _one_opencv_thread() -> Iterator[None]:
    """OpenCV on one thread: its calibration sums in another order on several threads, and where a view's fit
    is near the edge of a false minimum those last digits decide whether it is kept (rendered
    ``calib-hle-noend``: 29, 30 or 31 views from run to run)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)


def _calibrate_best(detections: Sequence[BoardDetection], image_size_px: tuple[int, int], flags: int,
                    initial: Camera | None, model: str = "opencv5") -> tuple:  # fmt: skip
    """OpenCV's calibration from its own start and, with ``initial``, from that camera: the lower RMS. With
    strong distortion (the HLE camera: k1 ≈ −0.39, k2 ≈ 0.92) and corners near the image corners either start
    can stop in a false minimum that misfits views by pixels, which the view rejection would then drop. On the
    rendered ``calib-hle-noend`` each fails where the other does not: seed 11, 40 views, OpenCV's start
    0.019 px RMS, the first calibration's camera 4.7 px; seed 2024 with one view left out, 0.28 against
    0.020 px."""
    best, failure = None, None
    for start in [None] + ([initial] if initial is not None and initial.distortion_model == model else []):
        try:
            with _one_opencv_thread():
                result = _run_opencv(detections, image_size_px, flags, start, model)
        except cv2.error as error:
            failure = failure or error
            continue
        if np.isfinite(result[0]) and (best is None or result[0] < best[0]):
            best = result
    if best is None:
        raise failure if failure is not None else cv2.error("calibration failed")
    return best


def calibrate_camera(
    detections: Sequence[BoardDetection | None],
    image_size_px: tuple[int, int],
    *,
    names: Sequence[str] | None = None,
    min_views: int = 3,
    reject_factor: float = 3.0,
    reject_floor_px: float = 0.5,
    fix_k3: bool = False,
    flags: int = 0,
    initial: Camera | None = None,
    model: str = "opencv5",
    auto_models: Sequence[str] = AUTO_ORDER,
    folds: int = AUTO_FOLDS,
) -> CameraCalibration:
    """Calibrate K and the distortion of ``model`` from board detections.

    Views whose RMS exceeds ``max(reject_factor · median view RMS, reject_floor_px)`` are dropped and the
    calibration is repeated until none is dropped (at least ``min_views`` always remain).

    Parameters
    ----------
    detections : sequence of BoardDetection or None
        One per view; ``None`` for views where no board was found (reported, not used). Views with fewer
        than 6 corners, or whose corners lie on one line of the board, are not used either.
    image_size_px : (W, H)
        Image width and height (px).
    names : sequence of str, optional
        View names for reports and errors (default ``view-000``, ...).
    min_views : int
        Fewest usable views (≥ 3).
    reject_factor, reject_floor_px : float
        Rejection rule for bad views (see above).
    fix_k3 : bool
        Keep ``k3 = 0`` (advisable with few or narrow views).
    flags : int
        Extra ``cv2.CALIB_*`` flags.
    initial : Camera, optional
        A second start for the optimisation besides OpenCV's own (``CALIB_USE_INTRINSIC_GUESS``; with
        ``fix_k3`` its k3 is kept): the lower RMS wins (either can stop in a false minimum with strong
        distortion). When views are rejected, the calibration is repeated once more with all of them, started
        from the camera of the views kept, and taken if it keeps more views. Used only where its model is
        the one fitted.
    model : {"opencv5", "opencv8", "fisheye", "auto"}
        The distortion model (:data:`~vocalgrid.toolkit.geometry.camera.DISTORTION_MODELS`; ``fisheye``
        through ``cv2.fisheye.calibrate``, with ``fix_k3`` holding its k4). ``"auto"`` fits each of
        ``auto_models`` on ``folds − 1`` folds of the views, scores it by the reprojection RMS of the views
        left out (each one's board pose fitted to it, the camera held), and takes the first model of
        ``auto_models`` unless a later one lowers the held-out RMS of the one chosen so far
        by :data:`AUTO_MARGIN` (5 %); the result's ``model_choice`` holds every score. Then the chosen model
        is calibrated from all views.
    auto_models : sequence of str
        The candidates of ``model="auto"``, simplest first (default :data:`AUTO_ORDER`).
    folds : int
        Folds of ``model="auto"`` (fewer where there are too few views: every training set keeps
        ``min_views``).

    Returns
    -------
    CameraCalibration
        The camera (K in px, distortion of the model fitted), the reprojection RMS (px) overall and per view,
        which views were kept, the intrinsics' standard deviations, the board pose per view
        (``R_cam_from_board`` as a Rodrigues vector, ``t_cam_from_board_mm``), the coverage map and the
        conditioning warnings; with ``model="auto"`` also the :class:`ModelChoice`.

    Raises
    ------
    CalibrationError
        With fewer than ``min_views`` usable views (the message lists the views without a board), when OpenCV
        fails, or when the fitted camera is outside the sane ranges.
    ValueError
        When ``names`` and ``detections`` differ in length, or ``model`` is unknown.
    """
    if names is None:
        names = [f"view-{i:03d}" for i in range(len(detections))]
    names = [str(n) for n in names]
    if len(names) != len(detections):
        raise ValueError(f"names has {len(names)} entries for {len(detections)} detections")
    min_views = max(3, int(min_views))
    if model not in CAMERA_MODELS:
        raise ValueError(f"model must be one of {', '.join(CAMERA_MODELS)}, got {model!r}")
    options = {
        "min_views": min_views,
        "reject_factor": reject_factor,
        "reject_floor_px": reject_floor_px,
        "fix_k3": fix_k3,
        "flags": flags,
    }
    if model == "auto":
        choice = choose_camera_model(
            detections,
            image_size_px,
            names=names,
            models=auto_models,
            folds=folds,
            initial=initial,
            **options,
        )
        chosen = calibrate_camera(
            detections, image_size_px, names=names, initial=initial, model=choice.model, **options
        )
        return dataclasses.replace(chosen, model_choice=choice)
    usable = [
        i
        for i, d in enumerate(detections)
        if d is not None and d.n_corners >= 6 and _spans_the_board(d, names[i])
    ]
    if len(usable) < min_views:
        missing = [names[i] for i in range(len(detections)) if i not in usable]
        raise CalibrationError(
            f"camera calibration needs at least {min_views} views with a board, got {len(usable)} "
            f"of {len(detections)}" + (f" (no board in: {', '.join(missing)})" if missing else "")
        )
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    n_views = len(detections)

    def with_rejection(start: Camera | None) -> tuple[tuple, list[int], np.ndarray]:
        view_rms = np.full(n_views, np.nan)
        kept_idx = list(usable)
        while True:
            try:
                result = _calibrate_best(
                    [detections[i] for i in kept_idx], image_size_px, flags, start, model
                )
            except cv2.error as error:
                raise CalibrationError(
                    f"OpenCV could not calibrate from the {len(kept_idx)} views with a board "
                    f"({str(error).strip().splitlines()[-1]}); check the board options and add views"
                ) from None
            per_view = np.asarray(result[-1], dtype=float).ravel()
            view_rms[kept_idx] = per_view
            limit = max(reject_factor * float(np.median(per_view)), reject_floor_px)
            bad = [i for i, e in zip(kept_idx, per_view) if e > limit]
            if not bad or len(kept_idx) - len(bad) < min_views:
                return result, kept_idx, view_rms
            log.info(
                "rejecting %d views with RMS > %.3g px: %s", len(bad), limit, ", ".join(names[i] for i in bad)
            )
            kept_idx = [i for i in kept_idx if i not in bad]

    result, kept_idx, view_rms = with_rejection(initial)
    if len(kept_idx) < len(usable):
        # a view can be misfitted because the optimisation stopped in a false minimum, not because its corners
        # are wrong: start once more, all views back in, from the camera of the views kept
        again = with_rejection(_camera_of(result[1], result[2], image_size_px, model))
        if len(again[1]) > len(kept_idx):
            log.info(
                "%d rejected views fit when started from the camera of the others",
                len(again[1]) - len(kept_idx),
            )
            result, kept_idx, view_rms = again
    rms, K, D, rvecs, tvecs, std_in, _std_ex, per_view = result
    kept = np.zeros(n_views, dtype=bool)
    kept[kept_idx] = True
    rv = np.full((n_views, 3), np.nan)
    tv = np.full((n_views, 3), np.nan)
    for i, r, t in zip(kept_idx, rvecs, tvecs):
        rv[i] = np.ravel(r)
        tv[i] = np.ravel(t)
    camera = _camera_of(K, D, image_size_px, model)
    n_corners = np.array([0 if d is None else d.n_corners for d in detections], dtype=np.int64)
    n_std = 4 + len(camera.distortion)
    if std_in is None:  # the fisheye calibration gives no standard deviations: from the Jacobian here
        std = _std_by_jacobian(camera, [detections[i] for i in kept_idx], rvecs, tvecs)
    else:
        std = np.ravel(std_in)[:n_std].astype(float)
    std = np.concatenate([std, np.full(n_std - std.size, np.nan)])
    return CameraCalibration(
        camera=camera,
        rms_px=float(rms),
        view_names=tuple(names),
        view_rms_px=view_rms,
        kept=kept,
        std_intrinsics=std,
        n_corners=n_corners,
        coverage=coverage_map([detections[i].uv_px for i in kept_idx], image_size_px),
        rvecs=rv,
        tvecs=tv,
        warnings=conditioning_warnings(camera, std, rv[kept_idx],
                                       [detections[i].uv_px for i in kept_idx]),  # fmt: skip
        detections=tuple(detections),
    )


def _camera_of(K: np.ndarray, D: np.ndarray, image_size_px: tuple[int, int], model: str) -> Camera:
    """The camera of OpenCV's K and D for ``model`` (D cut or padded to the model's coefficients)."""
    n = len(DISTORTION_MODELS[model])
    d = np.ravel(np.asarray(D, dtype=float))
    distortion = np.zeros(n)
    distortion[: min(n, d.size)] = d[:n]
    try:
        return Camera.from_matrix(
            np.asarray(K, dtype=float), distortion, image_size_px=tuple(image_size_px), distortion_model=model
        )
    except ValueError as error:
        raise CalibrationError(
            f"the {model} calibration gave a camera outside the sane ranges ({error}); the views do not fix "
            "this model: add views or take a simpler model"
        ) from None


def _fit_pose_px(camera: Camera, xyz_board_mm: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Squared reprojection errors (px²) of a board view with its pose fitted to it (the camera held): IPPE on
    the points undistorted by the camera's exact inverse, then least squares in pixels
    through :meth:`Camera.project` (the same for every model). inf where no pose fits."""
    from scipy.optimize import least_squares

    obj = np.asarray(xyz_board_mm, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    rays = camera.unproject(uv)
    ok = np.all(np.isfinite(rays), axis=1)
    failed = np.full(len(uv), np.inf)
    if ok.sum() < 4:
        return failed
    xy = (rays[ok, :2] / rays[ok, 2:3]).reshape(-1, 1, 2)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj[ok].reshape(-1, 1, 3), xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE
        )
    except cv2.error:
        return failed

    def residuals(pose: np.ndarray) -> np.ndarray:
        R = cv2.Rodrigues(pose[:3].reshape(3, 1))[0]
        xyz = obj @ R.T + pose[3:]
        r = (camera.normalized_to_pixels(camera.distort(_normalized(xyz))) - uv).ravel()
        return np.where(np.isfinite(r), r, 1e6)

    best = failed
    for r, t in zip(rvecs[:n], tvecs[:n]):
        fit = least_squares(residuals, np.r_[np.ravel(r), np.ravel(t)], method="lm", xtol=1e-12, ftol=1e-12)
        e2 = _squared_errors(camera, obj, uv, fit.x[:3], fit.x[3:])
        if np.sum(e2) < np.sum(best):
            best = e2
    return best


def choose_camera_model(
    detections: Sequence[BoardDetection | None],
    image_size_px: tuple[int, int],
    *,
    names: Sequence[str] | None = None,
    models: Sequence[str] = AUTO_ORDER,
    folds: int = AUTO_FOLDS,
    margin: float = AUTO_MARGIN,
    initial: Camera | None = None,
    **options: object,
) -> ModelChoice:
    """Which distortion model the views support: each of ``models`` fitted on ``folds − 1`` folds of the
    usable views (view i in fold i mod folds) and scored by the reprojection RMS of the views left out, each
    with its board pose fitted to it. The first model is taken unless a later one lowers the held-out RMS of
    the one chosen so far by ``margin`` (relative). ``options`` go to :func:`calibrate_camera`.

    Parameters
    ----------
    detections : sequence of BoardDetection or None
        One per view, as for :func:`calibrate_camera` (``None``: no board; views with fewer than 6 corners or
        corners on one line are not used).
    image_size_px : (W, H)
        Image width and height (px).
    names : sequence of str, optional
        View names for reports (default ``view-000``, ...).
    models : sequence of str
        The candidate distortion models, simplest first (default :data:`AUTO_ORDER`).
    folds : int
        Folds of the held-out comparison (at least 2; fewer where a training set would keep fewer than
        ``min_views`` views).
    margin : float
        Least relative drop of the held-out RMS for a later model to be taken (default 5 %).
    initial : Camera, optional
        A second start for each fold's calibration (see :func:`calibrate_camera`).
    **options
        Further options of :func:`calibrate_camera` (``min_views``, ``reject_factor``, ``reject_floor_px``,
        ``fix_k3``, ``flags``).

    Returns
    -------
    ModelChoice
        The model taken, each candidate's held-out reprojection RMS (px; NaN where it could not be fitted,
        inf where a held-out view's pose could not be), the folds used and the margin.

    Raises
    ------
    CalibrationError
        With too few usable views to leave one out (``min_views`` + 1).
    ValueError
        When ``models`` is empty or names an unknown model.
    """
    models = tuple(models)
    unknown = [m for m in models if m not in DISTORTION_MODELS]
    if not models or unknown:
        raise ValueError(
            f"models must be distortion models of {', '.join(DISTORTION_MODELS)}, got {list(models)!r}"
        )
    names = [f"view-{i:03d}" for i in range(len(detections))] if names is None else [str(n) for n in names]
    min_views = max(3, int(options.get("min_views", 3)))  # type: ignore[call-overload]
    usable = [i for i, d in enumerate(detections) if d is not None and d.n_corners >= 6 and _spans(d)]
    if len(usable) < min_views + 1:
        raise CalibrationError(f"choosing the camera model needs at least {min_views + 1} views with a board "
                               f"(one to leave out), got {len(usable)}")  # fmt: skip
    k = max(2, min(int(folds), len(usable)))
    while k > 2 and len(usable) - math.ceil(len(usable) / k) < min_views:
        k -= 1
    scores: dict[str, float] = {}
    for model in models:
        squared: list[np.ndarray] = []
        try:
            for fold in range(k):
                test = [i for j, i in enumerate(usable) if j % k == fold]
                train = [i for i in usable if i not in test]
                fit = calibrate_camera(
                    [detections[i] for i in train],
                    image_size_px,
                    names=[names[i] for i in train],
                    model=model,
                    initial=initial,
                    **options,
                )  # type: ignore[arg-type]
                for i in test:
                    squared.append(_fit_pose_px(fit.camera, detections[i].xyz_board_mm,
                                                detections[i].uv_px))  # type: ignore[union-attr]
        except (CalibrationError, cv2.error) as error:
            log.info(
                "camera model %s could not be fitted on the folds: %s",
                model,
                str(error).strip().splitlines()[-1],
            )
            scores[model] = math.nan
            continue
        e2 = np.concatenate(squared)
        scores[model] = math.sqrt(float(np.mean(e2))) if np.all(np.isfinite(e2)) else math.inf
    chosen = models[0]
    for model in models[1:]:
        if np.isfinite(scores[model]) and (
            not np.isfinite(scores[chosen]) or scores[model] < (1.0 - margin) * scores[chosen]
        ):
            chosen = model
    log.info(
        "camera model: %s (held-out RMS %s)", chosen, ", ".join(f"{m} {v:.4f} px" for m, v in scores.items())
    )
    return ModelChoice(model=chosen, held_out_rms_px=scores, folds=k, margin=float(margin))


def default_workers() -> int:
    """Threads for the per-view board detection: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _detect_all(images: Sequence[np.ndarray], board: BoardSpec, names: Sequence[str], camera: Camera | None,
                progress: Callable[[int, int], None] | None,
                workers: int) -> tuple[list[BoardDetection | None], list[str]]:  # fmt: skip
    """Detections per image (None without a board) and the messages of the images without one, in input order.
    The views are detected on ``workers`` threads (OpenCV and numpy release the GIL in the heavy parts; each
    view's detection is independent of the others, so the result does not depend on ``workers``)."""

    def one(i: int) -> BoardDetection | str:
        try:
            return detect_board(images[i], board, name=names[i], camera=camera)
        except BoardNotFound as error:
            return str(error)

    detections: list[BoardDetection | None] = []
    missing: list[str] = []
    workers = max(1, min(int(workers), len(images)))
    with contextlib.ExitStack() as stack:
        if workers > 1:
            pool = stack.enter_context(
                ThreadPoolExecutor(max_workers=workers, thread_name_prefix="vocalgrid-board")
            )
            results: Iterator[BoardDetection | str] = pool.map(one, range(len(images)))
        else:
            results = map(one, range(len(images)))
        for i, found in enumerate(results):
            if isinstance(found, str):
                missing.append(found)
                detections.append(None)
            else:
                detections.append(found)
            if progress is not None:
                progress(i + 1, len(images))
    return detections, missing


def calibrate_camera_from_images(
    images: Sequence[np.ndarray],
    board: BoardSpec,
    *,
    names: Sequence[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    complete_corners: bool = True,
    workers: int | None = None,
    **options: object,
) -> CameraCalibration:
    """Detect the board in every image, then :func:`calibrate_camera`.

    With ``complete_corners`` (ChArUco boards), the board is detected again with the first calibration's
    camera (``detect_board(..., camera=...)``): the corners next to markers cut by the image edge, which
    OpenCV's interpolation leaves out, are added from each view's board pose, views with too few corners for
    the first pass can join, and every corner is refined along the board's edges (see
    :func:`~vocalgrid.toolkit.calibration.boards.detect_board`); then the camera is calibrated again from
    these detections, started both from OpenCV's start and from the first camera
    (see :func:`calibrate_camera`). The added corners lie near the image edges, where they fix the principal
    point and the distortion. On the rendered ``calib-hle-noend`` (seed 2024) this uses 39 views with 638
    corners instead of 29 with 410, with an RMS corner error against the truth of 0.016 instead of 0.069 px,
    and the principal point comes within 0.05 px instead of 0.7 / 1.1 px (cx / cy).

    The views are detected on ``workers`` threads (default: one per core the process may use; the result is
    the same for any number). Checkerboards in large images are found on a reduced copy and refined at full
    size (see :func:`~vocalgrid.toolkit.calibration.boards.detect_board`): twenty 1664 × 1232 px views take
    about as long as OpenCV's classic detector, ``cornerSubPix`` and ``calibrateCamera`` (``vocalgrid bench
    calibrate``).

    Views without a board are reported in the result (``n_corners == 0``) and logged; all images must have
    the same size. ``options`` go to :func:`calibrate_camera`, among them ``model`` (``"opencv5"`` by default,
    ``"opencv8"``, ``"fisheye"``, or ``"auto"``: each model fitted on all folds of the views but one and the
    simplest taken unless a richer one lowers the held-out reprojection RMS by 5 %; the result's
    ``model_choice`` holds every score). With ``complete_corners`` and ``"auto"`` the first calibration
    chooses too, on the first detections, and the final one chooses again on the completed corners.

    Parameters
    ----------
    images : sequence of (H, W) arrays
        Grey board images (uint8 or any numeric type), all of the same size.
    board : BoardSpec
        The calibration board.
    names : sequence of str, optional
        View names for reports and errors (default ``view-000``, ...).
    progress : callable ``(done, total)``, optional
        Called after each image's detection (with ``complete_corners``, in the second detection pass only).
    complete_corners : bool
        ChArUco boards: detect again with the first calibration's camera, as described above.
    workers : int, optional
        Threads for the board detection (at least 1; default one per core the process may use).
    **options
        Options of :func:`calibrate_camera` (``min_views``, ``reject_factor``, ``reject_floor_px``,
        ``fix_k3``, ``flags``, ``initial``, ``model``, ``auto_models``, ``folds``).

    Returns
    -------
    CameraCalibration
        As :func:`calibrate_camera`, for image size ``(W, H)`` of the images.

    Raises
    ------
    CalibrationError
        Without images, or as :func:`calibrate_camera` (too few views with a board, ...).
    ValueError
        When the images differ in size, or ``workers`` is below 1.
    """
    if not images:
        raise CalibrationError("camera calibration needs images, got none")
    if names is None:
        names = [f"view-{i:03d}" for i in range(len(images))]
    names = [str(n) for n in names]
    shape = np.asarray(images[0]).shape[:2]
    for image, name in zip(images, names):
        if np.asarray(image).shape[:2] != shape:
            raise ValueError(
                f"{name}: image size {np.asarray(image).shape[:2]} differs from the first image's {shape}"
            )
    size = (int(shape[1]), int(shape[0]))
    complete = complete_corners and board.kind == "charuco"
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    detections, missing = _detect_all(images, board, names, None, None if complete else progress, workers)
    if complete:
        try:
            first = calibrate_camera(detections, size, names=names, **options)  # type: ignore[arg-type]
        except CalibrationError:
            for message in missing:
                log.warning("%s", message)
            raise
        detections, missing = _detect_all(images, board, names, first.camera, progress, workers)
        options.setdefault("initial", first.camera)
    for message in missing:
        log.warning("%s", message)
    return calibrate_camera(detections, size, names=names, **options)  # type: ignore[arg-type]
