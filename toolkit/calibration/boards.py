"""Planar calibration boards (ChArUco and plain checkerboards): description, detection, object points.

The board frame: origin at the outer corner of the board's first square (the top-left corner of the image
that :meth:`BoardSpec.render` draws), x along the squares' rows (image right), y along the columns (image
down), z = 0 on the printed surface, z into the board (right-handed). Lengths in mm. Detected corners are
``uv_px`` in OpenCV pixel centres (``docs/conventions.md``).

Only the OpenCV ≥ 4.7 ChArUco API is used (``cv2.aruco.CharucoBoard``, ``CharucoDetector.detectBoard``);
checkerboards use ``cv2.findChessboardCorners`` and ``cv2.findChessboardCornersSB``, on a reduced copy of a
large image first, and ``cv2.cornerSubPix`` at full size. Given a camera (a first calibration), a ChArUco view
also gets the corners that OpenCV's interpolation leaves out (:func:`complete_charuco_corners`) and every
corner is refined along the two board lines through it (:func:`refine_corners_along_edges`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from vocalgrid.toolkit.geometry import Camera

__all__ = [
    "BoardSpec",
    "BoardDetection",
    "BoardNotFound",
    "detect_board",
    "complete_charuco_corners",
    "refine_corners_along_edges",
    "BOARD_KINDS",
]

BoardKind = Literal["charuco", "checkerboard"]
#: The supported board kinds.
BOARD_KINDS = ("charuco", "checkerboard")


#: Half-window of the checkerboard corners' ``cornerSubPix``, as a fraction of the smallest corner spacing in
#: the image (see :func:`detect_board`).
CHECKERBOARD_WINDOW_FRACTION = 0.35
#: Checkerboards are first looked for on the image halved (``cv2.pyrDown``) while its longer side stays at
#: least this (px); see :func:`detect_board`.
REDUCED_SIDE_PX = 400


class BoardNotFound(ValueError):
    """The board was not found in an image (the message names the image when the caller knows it)."""


def _positive(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name} must be positive and finite, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class BoardSpec:
    """A planar calibration board.

    Parameters
    ----------
    kind : {"charuco", "checkerboard"}
        ChArUco board (partial views are fine) or a plain checkerboard (the whole board must be seen).
    squares : (int, int)
        Squares along x by squares along y, as OpenCV's ``CharucoBoard((squaresX, squaresY), ...)``. A
        checkerboard of ``(sx, sy)`` squares has ``(sx − 1) × (sy − 1)`` inner corners.
    square_mm : float
        Side of one square (mm).
    marker_mm : float, optional
        Side of the ArUco markers (ChArUco only, < ``square_mm``); default 0.75 · ``square_mm``.
    dictionary : str
        Name of the predefined ArUco dictionary (ChArUco only), e.g. ``"DICT_4X4_50"``.
    legacy_pattern : bool
        ChArUco boards printed by OpenCV < 4.6 with an even number of rows (``setLegacyPattern``).
    """

    kind: BoardKind = "charuco"
    squares: tuple[int, int] = (8, 6)
    square_mm: float = 1.0
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        owner = "BoardSpec"
        if self.kind not in BOARD_KINDS:
            raise ValueError(f"{owner}.kind must be one of {BOARD_KINDS}, got {self.kind!r}")
        try:
            sx, sy = (int(v) for v in self.squares)
        except (TypeError, ValueError):
            raise ValueError(
                f"{owner}.squares must be two integers (squares x, squares y), got {self.squares!r}"
            ) from None
        if sx < 2 or sy < 2 or (sx, sy) != tuple(self.squares):
            raise ValueError(f"{owner}.squares must be two integers ≥ 2, got {self.squares!r}")
        object.__setattr__(self, "squares", (sx, sy))
        object.__setattr__(self, "square_mm", _positive(owner, "square_mm", self.square_mm))
        if self.kind == "charuco":
            marker = (
                0.75 * self.square_mm
                if self.marker_mm is None
                else _positive(owner, "marker_mm", self.marker_mm)
            )
            if marker >= self.square_mm:
                raise ValueError(
                    f"{owner}.marker_mm ({marker:g}) must be smaller than square_mm ({self.square_mm:g})"
                )
            object.__setattr__(self, "marker_mm", marker)
            if not isinstance(self.dictionary, str) or not hasattr(cv2.aruco, self.dictionary):
                raise ValueError(
                    f"{owner}.dictionary must name an OpenCV ArUco dictionary such as 'DICT_4X4_50', got "
                    f"{self.dictionary!r}"
                )
            n_markers = (sx * sy) // 2
            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
            if dictionary.bytesList.shape[0] < n_markers:
                raise ValueError(
                    f"{owner}.dictionary {self.dictionary} has {dictionary.bytesList.shape[0]} markers; a "
                    f"{sx}×{sy} ChArUco board needs {n_markers}"
                )

    # ------------------------------------------------------------------ geometry

    @property
    def size_mm(self) -> tuple[float, float]:
        """Printed pattern size ``(width, height)`` in mm (squares only, no margin)."""
        return (self.squares[0] * self.square_mm, self.squares[1] * self.square_mm)

    @property
    def n_corners(self) -> int:
        """Number of inner corners, ``(sx − 1)·(sy − 1)``."""
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    def corner_xyz_mm(self) -> np.ndarray:
        """(n_corners, 3) board-frame positions of the inner corners, in OpenCV's id order (row-major from
        the top-left, x fastest)."""
        sx, sy = self.squares
        rows, cols = np.mgrid[1:sy, 1:sx]
        return np.stack(
            [cols.ravel() * self.square_mm, rows.ravel() * self.square_mm, np.zeros(cols.size)], axis=-1
        )

    # ------------------------------------------------------------------ OpenCV objects

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        """The ``cv2.aruco.CharucoBoard`` (ChArUco boards only)."""
        if self.kind != "charuco":
            raise ValueError("opencv_board() is only defined for ChArUco boards")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard(self.squares, float(self.square_mm), float(self.marker_mm), dictionary)
        if self.legacy_pattern:
            board.setLegacyPattern(True)
        return board

    def render(self, px_per_mm: float) -> np.ndarray:
        """The printed pattern as a (H, W) uint8 image (255 = white) at ``px_per_mm``, no margin.

        Pixel ``(col, row)`` covers board coordinates ``[col, col + 1) / px_per_mm`` (mm), so the board
        point ``(x_mm, y_mm)`` sits at ``(x_mm·px_per_mm − 0.5, y_mm·px_per_mm − 0.5)`` in pixel centres.
        """
        scale = _positive("BoardSpec.render", "px_per_mm", px_per_mm)
        width = int(round(self.size_mm[0] * scale))
        height = int(round(self.size_mm[1] * scale))
        if self.kind == "charuco":
            return self.opencv_board().generateImage((width, height), marginSize=0, borderBits=1)
        cols = (np.arange(width) + 0.5) / scale // self.square_mm
        rows = (np.arange(height) + 0.5) / scale // self.square_mm
        dark = (rows[:, None] + cols[None, :]) % 2 == 0
        return np.where(dark, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class BoardDetection:
    """Board corners found in one image.

    Attributes
    ----------
    uv_px : (M, 2) float array
        Corner pixel positions (distorted image, OpenCV pixel centres).
    xyz_board_mm : (M, 3) float array
        The same corners in the board frame (mm, z = 0).
    ids : (M,) int array
        Corner ids (row-major from the board's top-left inner corner).
    method : str
        Which detector found them: ``"charuco"``, ``"sector"`` (``findChessboardCornersSB``) or ``"classic"``
        (``findChessboardCorners``, the fallback); both checkerboard paths end with ``cornerSubPix``.
    n_added : int
        How many of the corners were added from the board pose (``detect_board(..., camera=...)``) rather than
        found by OpenCV's ChArUco interpolation.
    n_edge_refined : int
        How many corners were refined along the board's edges (``detect_board(..., camera=...)``); the others
        keep their ``cornerSubPix`` position.
    scale : int
        Checkerboards: how much the image was reduced where the board was found (1: at full size, 4: on a
        quarter-width copy; the corners are refined at full size either way).
    """

    uv_px: np.ndarray
    xyz_board_mm: np.ndarray
    ids: np.ndarray
    method: str = "charuco"
    n_added: int = 0
    n_edge_refined: int = 0
    scale: int = 1

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))


def _as_gray8(image: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = cv2.cvtColor(
            array[..., :3].astype(np.uint8) if array.dtype != np.uint8 else array[..., :3], cv2.COLOR_BGR2GRAY
        )
    if array.ndim != 2:
        raise ValueError(f"{name} must be a (H, W) grey image, got shape {array.shape}")
    if array.dtype != np.uint8:
        finite = np.nan_to_num(array.astype(float))
        top = float(finite.max()) if finite.size else 0.0
        array = np.clip(finite * (255.0 / top if top > 255 else 1.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(array)


def _charuco_half_window(uv: np.ndarray) -> int:
    """Half-window of the ChArUco corners' ``cornerSubPix``: 1/10 of the smallest corner spacing in the image.

    OpenCV refines ChArUco corners with a window that reaches the markers (biased by up to ~0.3 px on ideal
    images); 1/10 keeps the window inside the white frame around the markers (RMS error against the truth on
    the rendered recordings, fractions 0.06 / 0.08 / 0.1 / 0.12 / 0.14: 0.090 / 0.083 / 0.077 / 0.079 /
    0.093 px on ``calib-hle-noend``)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if len(uv) < 2:
        return 2
    gap = np.linalg.norm(uv[:, None] - uv[None, :], axis=-1)
    np.fill_diagonal(gap, np.inf)
    return int(np.clip(round(0.1 * float(np.min(gap))), 2, 10))


def _refine(gray: np.ndarray, uv: np.ndarray, half: int) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float32).reshape(-1, 1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    return cv2.cornerSubPix(gray, uv, (half, half), (-1, -1), criteria).reshape(-1, 2).astype(float)


def detect_board(
    image: np.ndarray,
    board: BoardSpec,
    *,
    min_corners: int = 6,
    name: str = "image",
    camera: Camera | None = None,
    complete: bool = True,
    edges: bool = True,
    reduce: bool = True,
) -> BoardDetection:
    """Find the board's inner corners in a grey image.

    Parameters
    ----------
    image : (H, W) array
        Grey image (uint8, or any numeric type: scaled to 8 bits).
    board : BoardSpec
    min_corners : int
        Fewest corners accepted (ChArUco views may be partial; a checkerboard is all or nothing).
    name : str
        What to call the image in error messages (e.g. its file name).
    camera : Camera, optional
        A calibration of the camera (it need not be final). With it, a ChArUco view also gets the corners
        that OpenCV's interpolation leaves out, those next to markers cut by the image edge or not decoded:
        each is predicted from the board pose fitted to the markers and corners found, refined like the
        others and kept only where the refinement agrees with the prediction and the image shows the
        board's checker pattern around it (see :func:`complete_charuco_corners`); then every corner is
        refined from the two board lines through it (:func:`refine_corners_along_edges`). Checkerboards
        ignore it.
    complete, edges : bool
        With ``camera``: whether to add the missing corners, and whether to refine along the edges.
    reduce : bool
        Checkerboards in images whose longer side is at least 2 · :data:`REDUCED_SIDE_PX`: find the board on
        a reduced copy of the image (halved while its longer side stays at least that, e.g. 416 × 308 px for a
        1664 × 1232 px image: a few ms per view instead of the 1–2 s of the sector-based detector at full
        size) and refine its corners level by level up to full size. The corners end within 0.001 px of where
        the full-size detection puts them (on generated 1664 × 1232 px endoscope views, 0.0002 px at most).
        Where no reduced copy gives corners that all refine, the board is looked for at full size.

    Returns
    -------
    BoardDetection

    Raises
    ------
    BoardNotFound
        When fewer than ``min_corners`` corners are found (the message names ``name``).
    """
    gray = _as_gray8(image, name)
    if board.kind == "charuco":
        detector = cv2.aruco.CharucoDetector(board.opencv_board())
        corners, ids, marker_corners, marker_ids = detector.detectBoard(gray)
        n = 0 if ids is None else len(ids)
        markers = 0 if marker_ids is None else len(marker_ids)
        if n < min_corners and camera is None:
            raise BoardNotFound(
                f"{name}: ChArUco board not found ({n} corners, {markers} markers; need ≥ {min_corners} "
                "corners)"
            )
        ids = np.zeros(0, np.int64) if ids is None else np.asarray(ids, dtype=np.int64).ravel()
        uv = np.zeros((0, 2)) if n == 0 else np.asarray(corners, dtype=float).reshape(-1, 2)
        half = _charuco_half_window(uv)
        uv = _refine(gray, uv, half)
        added = n_edges = 0
        if camera is not None:
            if complete:
                uv, ids, added = complete_charuco_corners(
                    gray, board, camera, uv, ids, marker_corners, marker_ids
                )
            if len(ids) < min_corners:
                raise BoardNotFound(f"{name}: ChArUco board not found ({len(ids)} corners with {n} from "
                                    f"OpenCV's interpolation, {markers} markers; need ≥ {min_corners} "
                                    "corners)")  # fmt: skip
            if edges:
                uv, refined = refine_corners_along_edges(gray, board, camera, uv, ids)
                n_edges = int(refined.sum())
        xyz = board.corner_xyz_mm()[ids]
        return BoardDetection(uv_px=uv, xyz_board_mm=xyz, ids=ids, n_added=added, n_edge_refined=n_edges)
    return _detect_checkerboard(gray, board, name, reduce=reduce)


def _checkerboard_half_window(uv: np.ndarray) -> int:
    """Half-window of the checkerboard corners' ``cornerSubPix``: 0.35 of the smallest corner spacing in the
    image.

    Larger windows average out more noise (RMS corner error against the truth on simulated checkerboard views,
    ±30° / ±55° tilts: 0.087 / 0.104 px at 0.25, 0.073 / 0.097 px at 0.35, 0.069 / 0.092 px at 0.4) but reach
    the neighbouring corners in strongly tilted views: at 0.4 OpenCV's left02 sample view is pulled (its RMS
    0.17 → 0.35 px), and a fixed 23 × 23 px window (OpenCV's samples) moves corners there by up to 6 px."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    gap = np.linalg.norm(uv[:, None] - uv[None, :], axis=-1)
    np.fill_diagonal(gap, np.inf)
    return int(np.clip(round(CHECKERBOARD_WINDOW_FRACTION * float(np.min(gap))), 2, 10))


def _reduced_levels(gray: np.ndarray) -> list[np.ndarray]:
    """``[gray, pyrDown(gray), …]`` down to the last level whose longer side is at
    least :data:`REDUCED_SIDE_PX`."""
    levels = [gray]
    while max(levels[-1].shape) // 2 >= REDUCED_SIDE_PX:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _find_checkerboard(
    levels: Sequence[np.ndarray], pattern: tuple[int, int]
) -> Iterator[tuple[int, np.ndarray, str]]:
    """Each detection of a checkerboard's inner corners, in the order tried: the pyramid level it was found
    on, OpenCV's corners there ((N, 1, 2) float32, row by row) and the detector (``"classic"``:
    ``findChessboardCorners``, ``"sector"``: ``findChessboardCornersSB``). On the reduced copies
    (``levels[1:]``) the classic detector first, coarsest level first (a few ms there, where the sector-based
    detector takes 50–400 ms), then the sector-based one without its accurate mode (the corners are refined at
    full size afterwards); then at full size as before reduced copies were used: the sector-based detector in
    its accurate mode, then the classic one."""
    classic = (
        "classic",
        lambda gray: cv2.findChessboardCorners(
            gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ),
    )
    sector = (
        "sector",
        lambda gray: cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE),
    )
    accurate = (
        "sector",
        lambda gray: cv2.findChessboardCornersSB(
            gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ),
    )
    reduced = range(len(levels) - 1, 0, -1)
    # the sector-based detector gives up on some strongly tilted or blurred views that the classic
    # (quad-based) detector finds, and the other way round: try both before dropping the view
    tries = (
        [(level, classic) for level in reduced]
        + [(level, sector) for level in reduced]
        + [(0, accurate), (0, classic)]
    )
    for level, (method, find) in tries:
        found, corners = find(levels[level])
        if found and corners is not None:
            yield level, np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2), method


def _refine_up(levels: Sequence[np.ndarray], level: int, uv: np.ndarray) -> np.ndarray | None:
    """Corners found on ``levels[level]`` refined (``cornerSubPix``) there and on every finer level down to
    full size, in full-size pixels ((N, 1, 2) float32); None when a corner's refinement runs out of its window
    on a level (``cornerSubPix`` then returns its start unchanged): its start was too far off (the classic
    detector's corners on a reduced copy are off by up to a fifth of a square), so the detection is not
    used."""
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    for at in range(level, -1, -1):
        if at < level:
            uv = uv * np.float32(
                2.0
            )  # pyrDown keeps every second pixel: pixel centre i of a level is 2i on the next
        half = _checkerboard_half_window(uv)
        start = uv.copy()
        uv = cv2.cornerSubPix(levels[at], uv, (half, half), (-1, -1), criteria)
        if level > 0 and np.any(np.all(uv == start, axis=-1)):
            return None
    return uv


def _detect_checkerboard(gray: np.ndarray, board: BoardSpec, name: str, *, reduce: bool) -> BoardDetection:
    """A checkerboard's inner corners, found on the most reduced level of the image's pyramid
    (:func:`_reduced_levels`) that shows it and refined level by level up to full size (:func:`_refine_up`);
    ``reduce=False``: found at full size. Where no reduced level gives corners that all refine, the board is
    looked for at full size."""
    pattern = (board.squares[0] - 1, board.squares[1] - 1)
    levels = _reduced_levels(gray) if reduce else [gray]
    for level, corners, method in _find_checkerboard(levels, pattern):
        uv = _refine_up(levels, level, corners)
        if uv is not None:
            uv = uv.reshape(-1, 2).astype(float)
            return BoardDetection(
                uv_px=uv,
                xyz_board_mm=board.corner_xyz_mm(),
                ids=np.arange(len(uv)),
                method=method,
                scale=2**level,
            )
    raise BoardNotFound(
        f"{name}: checkerboard with {pattern[0]}×{pattern[1]} inner corners not found (sector-based and "
        "classic detectors)"
    )


#: :func:`complete_charuco_corners`: largest distance (px) between a corner predicted from the board pose and
#: where its refinement converges, for the corner to be kept.
COMPLETION_MAX_SHIFT_PX = 0.5
#: :func:`complete_charuco_corners`: least checker contrast around an added corner, as a fraction of the
#: median contrast around the corners OpenCV found in the same image.
COMPLETION_MIN_CONTRAST = 0.5
#: Where the checker contrast is sampled: this fraction of a square from the corner along both board axes
#: (inside the white frame around the markers, which starts 1/8 of a square from a square's edge).
_CONTRAST_OFFSET = 0.07


@functools.lru_cache(maxsize=16)
def _white_squares(board: BoardSpec) -> np.ndarray:
    """(squares y, squares x) bool: the ChArUco squares that hold a marker (the white ones); read-only."""
    sx, sy = board.squares
    white = np.zeros((sy, sx), bool)
    for points in board.opencv_board().getObjPoints():
        centre = np.asarray(points, dtype=float).reshape(-1, 3)[:, :2].mean(axis=0)
        col, row = (int(v) for v in np.clip(centre // board.square_mm, 0, (sx - 1, sy - 1)))
        white[row, col] = True
    white.flags.writeable = False
    return white


def _pnp(
    obj: np.ndarray, img: np.ndarray, camera: Camera, start: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Board pose (rvec, tvec) from planar points: refined (Levenberg–Marquardt, with the distortion) from
    ``start``, else from the better of the two IPPE solutions; None without one.

    The IPPE solutions come from the points undistorted by the camera's exact inverse
    (:meth:`~vocalgrid.toolkit.geometry.Camera.unproject`): OpenCV's own ``undistortPoints`` stops after a few
    iterations and misplaces points near the corners of a strongly distorted image (the HLE camera), where
    its pose then fails."""
    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 1, 3)
    img = np.asarray(img, dtype=np.float64).reshape(-1, 1, 2)
    flat = obj.reshape(-1, 3)[:, :2]
    if len(obj) < 4 or np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False)[-1] < 1e-3 * _board_span(
        flat
    ):
        return None
    if camera.is_fisheye:
        return _pnp_undistorted(obj, img, camera, start)
    K, D = camera.K, camera.distortion_coefficients
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-10)

    def refine(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        r, t = cv2.solvePnPRefineLM(obj, img, K, D, np.array(rvec, dtype=np.float64).reshape(3, 1).copy(),
                                    np.array(tvec, dtype=np.float64).reshape(3, 1).copy(),
                                    criteria)  # fmt: skip
        uv, _ = cv2.projectPoints(obj, r, t, K, D)
        error = float(np.sum((uv.reshape(-1, 2) - img.reshape(-1, 2)) ** 2))
        # a pose that puts the board behind the camera, or its points where the distortion polynomial folds
        # back (beyond the radius it is valid to), can fit the pixels too
        if not np.all(
            np.isfinite(camera.project(obj.reshape(-1, 3) @ cv2.Rodrigues(r)[0].T + t.reshape(1, 3)))
        ):
            error = np.inf
        return (
            r,
            t,
            error if np.isfinite(error) and np.all(np.isfinite(r)) and np.all(np.isfinite(t)) else np.inf,
        )

    try:
        if start is not None:
            candidates = [refine(*start)]
        else:
            candidates = []
            rays = camera.unproject(img.reshape(-1, 2))
            ok = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > 0)
            if ok.sum() >= 4:
                xy = (rays[ok, :2] / rays[ok, 2:3]).reshape(-1, 1, 2)
                n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                    obj[ok], xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE
                )
                candidates = [refine(r, t) for r, t in zip(rvecs[:n], tvecs[:n])]
            # where the camera cannot be inverted (a first calibration's distortion beyond the corners it
            # saw), OpenCV's own undistortion; where no homography fits (all corners but one on a line), SQPnP
            for method in (cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP):
                if candidates and min(c[2] for c in candidates) < 1.0 * len(obj):
                    break
                n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, D, flags=method)
                candidates += [refine(r, t) for r, t in zip(rvecs[:n], tvecs[:n])]
    except cv2.error:
        return None
    if not candidates:
        return None
    rvec, tvec, error = min(candidates, key=lambda c: c[2])
    return (rvec, tvec) if np.isfinite(error) else None


def _pnp_undistorted(
    obj: np.ndarray, img: np.ndarray, camera: Camera, start: tuple[np.ndarray, np.ndarray] | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_pnp` for a camera whose model OpenCV's pinhole functions cannot take (fisheye): IPPE and the
    Levenberg–Marquardt refinement on the points undistorted by the camera's exact inverse, judged in
    pixels."""
    rays = camera.unproject(img.reshape(-1, 2))
    ok = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > 0)
    if ok.sum() < 4:
        return None
    o, xy = obj[ok], (rays[ok, :2] / rays[ok, 2:3]).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-12)
    try:
        starts = (
            [start]
            if start is not None
            else list(zip(*cv2.solvePnPGeneric(o, xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)[1:3]))
        )
        best, best_error = None, np.inf
        for rvec, tvec in starts:
            r, t = cv2.solvePnPRefineLM(o, xy, np.eye(3), None,
                                        np.array(rvec, dtype=np.float64).reshape(3, 1).copy(),
                                        np.array(tvec, dtype=np.float64).reshape(3, 1).copy(),
                                        criteria)  # fmt: skip
            uv = camera.project(obj.reshape(-1, 3) @ cv2.Rodrigues(r)[0].T + t.reshape(1, 3))
            error = float(np.sum((uv - img.reshape(-1, 2)) ** 2))
            if np.isfinite(error) and error < best_error:
                best, best_error = (r, t), error
    except cv2.error:
        return None
    return best


def _board_span(xy: np.ndarray) -> float:
    """The larger side of the points' bounding box."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return float(np.max(np.ptp(xy, axis=0))) if len(xy) else 0.0


def _project(xyz: np.ndarray, pose: tuple[np.ndarray, np.ndarray], camera: Camera) -> np.ndarray:
    if len(xyz) == 0:
        return np.zeros((0, 2))
    if camera.is_fisheye:
        R = cv2.Rodrigues(np.asarray(pose[0], dtype=np.float64).reshape(3, 1))[0]
        return camera.project(np.asarray(xyz, dtype=np.float64).reshape(-1, 3) @ R.T + np.ravel(pose[1]))
    uv, _ = cv2.projectPoints(
        np.asarray(xyz, dtype=np.float64).reshape(-1, 1, 3),
        pose[0],
        pose[1],
        camera.K,
        camera.distortion_coefficients,
    )
    return uv.reshape(-1, 2)


def _checker_contrast(gray: np.ndarray, board: BoardSpec, white: np.ndarray, ids: np.ndarray,
                      pose: tuple[np.ndarray, np.ndarray], camera: Camera) -> np.ndarray:  # fmt: skip
    """Mean grey of the two white squares minus that of the two black squares next to each corner, sampled
    :data:`_CONTRAST_OFFSET` of a square from the corner (bilinear)."""
    ids = np.asarray(ids, dtype=np.int64)
    if len(ids) == 0:
        return np.zeros(0)
    per_row = board.squares[0] - 1
    col, row = ids % per_row + 1, ids // per_row + 1
    xyz = board.corner_xyz_mm()[ids]
    a = _CONTRAST_OFFSET * board.square_mm
    total = np.zeros(len(ids))
    for dx, dy in ((-1, -1), (1, -1), (-1, 1), (1, 1)):
        square_white = white[row + (dy - 1) // 2, col + (dx - 1) // 2]
        uv = _project(xyz + np.array([dx * a, dy * a, 0.0]), pose, camera).astype(np.float32)
        value = cv2.remap(
            gray,
            uv[:, 0].reshape(-1, 1),
            uv[:, 1].reshape(-1, 1),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        total += np.where(square_white, 0.5, -0.5) * value.ravel().astype(float)
    return total


def complete_charuco_corners(
    image: np.ndarray,
    board: BoardSpec,
    camera: Camera,
    uv_px: np.ndarray,
    ids: np.ndarray,
    marker_corners: Sequence[np.ndarray] | None,
    marker_ids: np.ndarray | None,
    *,
    max_shift_px: float = COMPLETION_MAX_SHIFT_PX,
    min_contrast: float = COMPLETION_MIN_CONTRAST,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Add the ChArUco corners that OpenCV's interpolation left out (it needs both markers next to a corner).

    The board pose is fitted to the corners found and the decoded markers' corners (``camera`` gives K and the
    distortion); every other inner corner that falls inside the image, far enough from its edge for the
    refinement window, is refined (``cornerSubPix``, the window of the found corners) from where the pose puts
    it. The pose is refitted with the corners kept and the prediction repeated once. A corner is kept when the
    refinement converges within ``max_shift_px`` of the refitted pose's prediction and the image around it
    shows the board's checker pattern, white and black squares where the board has them, with at least
    ``min_contrast`` of the median contrast around the found corners.

    Parameters
    ----------
    image : (H, W) uint8 array
    board : BoardSpec
        A ChArUco board.
    camera : Camera
    uv_px : (M, 2) array
        Corners found (refined), px.
    ids : (M,) int array
        Their ids.
    marker_corners, marker_ids
        The markers OpenCV decoded (``CharucoDetector.detectBoard``'s third and fourth outputs).
    max_shift_px : float
        Largest distance (px) between an added corner's refined position and the refitted pose's prediction
        (:data:`COMPLETION_MAX_SHIFT_PX`; the first pass, whose pose may rest on the markers alone, allows
        ``max(2 · max_shift_px, half the refinement window)``).
    min_contrast : float
        Least checker contrast around an added corner, as a fraction of the median contrast around the
        corners found (:data:`COMPLETION_MIN_CONTRAST`), and never below 10 grey levels.

    Returns
    -------
    uv_px : (M', 2) array
        Found and added corners (px), sorted by id.
    ids : (M',) int array
        Their ids.
    n_added : int
        Corners added (0, with the input unchanged, when no board pose can be fitted).
    """
    gray = _as_gray8(image, "image")
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    ids = np.asarray(ids, dtype=np.int64).ravel()
    xyz_all = board.corner_xyz_mm()
    obj_m, img_m = np.zeros((0, 3)), np.zeros((0, 2))
    if marker_ids is not None and len(marker_ids):
        opencv_board = board.opencv_board()
        where = {int(k): j for j, k in enumerate(np.asarray(opencv_board.getIds()).ravel())}
        points = opencv_board.getObjPoints()
        pairs = [(np.asarray(points[where[int(k)]], dtype=float).reshape(4, 3),
                  np.asarray(c, dtype=float).reshape(4, 2))
                 for k, c in zip(np.asarray(marker_ids).ravel(), marker_corners)
                 if int(k) in where]  # fmt: skip
        if pairs:
            obj_m, img_m = np.vstack([o for o, _ in pairs]), np.vstack([c for _, c in pairs])
    # the markers' corners (OpenCV's contour corners, ~0.3 px) only seed the pose, and with ≥ 6 corners kept
    # they are left out of the refit; a pose needs corners and markers worth 6 corners (a marker counts as
    # two)
    enough = len(ids) + 2 * (len(obj_m) // 4) >= 6
    pose = _pnp(np.vstack([xyz_all[ids], obj_m]), np.vstack([uv, img_m]), camera) if enough else None
    if pose is None:
        return uv, ids, 0
    width, height = camera.image_size_px
    half = _charuco_half_window(uv if len(uv) >= 2 else _project(xyz_all, pose, camera))
    margin = half + 2
    white = _white_squares(board)
    reference = (
        float(np.median(_checker_contrast(gray, board, white, ids, pose, camera))) if len(ids) >= 3 else 0.0
    )
    floor = max(min_contrast * reference, 10.0)
    missing = np.setdiff1d(np.arange(len(xyz_all)), ids)
    new_ids, new_uv = np.zeros(0, np.int64), np.zeros((0, 2))
    for attempt in range(2):
        predicted = _project(xyz_all[missing], pose, camera)
        inside = np.all(
            (predicted >= margin) & (predicted <= np.array([width - 1 - margin, height - 1 - margin])), axis=1
        )
        candidates, start = missing[inside], predicted[inside]
        refined = _refine(gray, start, half)
        shift = np.linalg.norm(refined - start, axis=1)
        contrast = _checker_contrast(gray, board, white, candidates, pose, camera)
        # the first pose may rest on the markers' corners alone: a looser limit, tightened after the refit
        limit = max_shift_px if attempt else max(2.0 * max_shift_px, 0.5 * half)
        keep = (shift <= limit) & (contrast >= floor)
        new_ids, new_uv = candidates[keep], refined[keep]
        all_ids, all_uv = np.concatenate([ids, new_ids]), np.vstack([uv, new_uv])
        seed_obj, seed_img = (
            (xyz_all[all_ids], all_uv)
            if len(all_ids) >= 6
            else (np.vstack([xyz_all[all_ids], obj_m]), np.vstack([all_uv, img_m]))
        )
        refit = _pnp(seed_obj, seed_img, camera, start=pose)
        if refit is None:
            return uv, ids, 0
        pose = refit
    order = np.argsort(np.concatenate([ids, new_ids]), kind="stable")
    return np.vstack([uv, new_uv])[order], np.concatenate([ids, new_ids])[order], int(len(new_ids))


#: :func:`refine_corners_along_edges`: the stretch of each of the four edges that meet at a corner that is
#: sampled, in squares from the corner (clear of the corner's own junction and of the next corner's).
EDGE_STRETCH = (0.12, 0.6)
#: Profiles across the edges per board line through a corner (half on each side of the corner), and samples
#: per profile.
EDGE_PROFILES = 12
PROFILE_SAMPLES = 9
#: The profiles' half-length: ``clip(a · frame − b, lo, hi)`` px with the white frame's width in px.
_REACH = (0.7, 0.5, 1.0, 3.0)
#: A corner's refined position is dropped (the input kept) when it moves farther than this (px).
EDGE_MAX_MOVE_PX = 1.0


def refine_corners_along_edges(
    image: np.ndarray,
    board: BoardSpec,
    camera: Camera,
    uv_px: np.ndarray,
    ids: np.ndarray,
    *,
    iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine ChArUco corners from the two board lines through each of them.

    ``cornerSubPix`` must keep its window inside the white frame around the markers (1/8 of a square), so it
    sees a few pixels of each edge. The edges between the squares run straight on the board for a whole square
    on both sides of a corner, and the white side of every such edge is the frame, free of marker bits for its
    full length. So the board pose is fitted to the corners (``camera`` gives K and the distortion) and each
    board line through a corner is followed, as the camera images it (curved by the distortion), over
    :data:`EDGE_STRETCH` of a square on both sides of the corner: across it, :data:`EDGE_PROFILES` intensity
    profiles measure where the edge lies (the area of the white side between the black and white levels of
    the profile's ends, exact for an edge that the pixels average; the profile stays inside the white frame).
    A straight line, offset and turn, fitted to these positions (one robust pass) moves the board line; the
    corner is where the two moved lines cross. This repeats ``iterations`` times from the moved corners.

    Where a line runs out of the image on one side of the corner, the profiles on the other side fix its
    offset with the turn taken as predicted. A corner keeps its input position when one of its lines has
    fewer than three usable profiles (low contrast, the image edge) on both sides, or when the refinement
    moves it by more than :data:`EDGE_MAX_MOVE_PX`.

    On the rendered recording ``calib-hle-noend`` (seed 13, 40 intrinsics views) the corners' RMS error
    against the truth falls from 0.069 px (``cornerSubPix``) to 0.016 px, and stays at 0.014 / 0.022 px with a
    0.7 / 1.2 px defocus blur, 0.011 px at 16 samples per pixel and 0.021 px after a 1/2.2 gamma
    (``cornerSubPix`` 0.069 / 0.083 / 0.053 / 0.081 px): each corner rests on some 40 pixels of edge per line
    instead of a 7 × 7 window, and the sampling pattern of the pixels averages out along the edges.

    Parameters
    ----------
    image : (H, W) array
        Grey image of the view (uint8, or any numeric type: scaled to 8 bits; a BGR image is converted).
    board : BoardSpec
        The board; only ChArUco boards are refined (a checkerboard's corners come back unchanged).
    camera : Camera
        A calibration of the camera (K and distortion; it need not be final) for the board pose and the
        imaged board lines.
    uv_px : (M, 2) float array
        The detected corners (px, image frame, OpenCV pixel centres), e.g. from ``cornerSubPix``.
    ids : (M,) int array
        Their ChArUco corner ids (rows of :meth:`BoardSpec.corner_xyz_mm`). With fewer than four, or when
        the board pose cannot be fitted, nothing is refined.
    iterations : int
        Rounds of line measurement, each from the corners moved by the previous one (at least 1).

    Returns
    -------
    uv_px : (M, 2) array
        The corners (px), refined where possible, the input position elsewhere.
    refined : (M,) bool array
        Which corners were refined.
    """
    gray = _as_gray8(image, "image").astype(np.float32)
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    ids = np.asarray(ids, dtype=np.int64).ravel()
    none = np.zeros(len(ids), bool)
    if board.kind != "charuco" or len(ids) < 4:
        return uv, none
    xyz = board.corner_xyz_mm()[ids]
    pose = _pnp(xyz, uv, camera)
    if pose is None:
        return uv, none
    white = _white_squares(board)
    square = board.square_mm
    frame_mm = 0.5 * (board.square_mm - float(board.marker_mm))
    per_row = board.squares[0] - 1
    col, row = ids % per_row + 1, ids // per_row + 1
    lo, hi = EDGE_STRETCH
    half = EDGE_PROFILES // 2
    t = np.concatenate([-np.linspace(hi, lo, half), np.linspace(lo, hi, half)])  # squares along the line
    u = np.linspace(-1.0, 1.0, PROFILE_SAMPLES)
    step = 0.02 * square
    width, height = camera.image_size_px
    m, n_t = len(ids), len(t)
    offsets = np.zeros((m, 2))  # board-frame shift of each corner (mm)
    usable = np.ones(m, bool)
    for _ in range(max(1, int(iterations))):
        for axis in (0, 1):  # the board line along axis; the edge position is measured along the other axis
            other = 1 - axis
            along = np.zeros(3)
            along[axis] = square
            across = np.zeros(3)
            across[other] = step
            base = xyz + np.c_[offsets, np.zeros(m)]
            points = base[:, None, :] + t[None, :, None] * along
            on_line = _project(points.reshape(-1, 3), pose, camera).reshape(m, n_t, 2)
            nudged = _project((points + across).reshape(-1, 3), pose, camera).reshape(m, n_t, 2)
            direction = nudged - on_line
            px_per_step = np.linalg.norm(direction, axis=-1)
            direction /= np.maximum(px_per_step, 1e-12)[..., None]
            px_per_mm = px_per_step / step
            # the profile's half-length: inside the white frame (less the pixel and the interpolation)
            reach = np.clip(_REACH[0] * frame_mm * px_per_mm - _REACH[1], _REACH[2], _REACH[3])
            s = reach[..., None] * u  # (m, t, k) px along +direction
            x = on_line[..., 0, None] + s * direction[..., 0, None]
            y = on_line[..., 1, None] + s * direction[..., 1, None]
            values = cv2.remap(gray, x.reshape(-1, 1).astype(np.float32), y.reshape(-1, 1).astype(np.float32),
                               cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE).reshape(x.shape)  # fmt: skip
            # which side of the edge (+direction = +other axis) is a white square, per half of the line
            if axis == 0:
                plus_white = white[
                    row[:, None] + np.zeros(n_t, np.int64), np.where(t < 0, col[:, None] - 1, col[:, None])
                ]
            else:
                plus_white = white[
                    np.where(t < 0, row[:, None] - 1, row[:, None]), col[:, None] + np.zeros(n_t, np.int64)
                ]
            low_end, high_end = values[..., :2].mean(axis=-1), values[..., -2:].mean(axis=-1)
            dark = np.where(plus_white, low_end, high_end)
            bright = np.where(plus_white, high_end, low_end)
            contrast = bright - dark
            inside = (
                (x.min(-1) >= 0.5)
                & (x.max(-1) <= width - 1.5)
                & (y.min(-1) >= 0.5)
                & (y.max(-1) <= height - 1.5)
            )
            typical = float(np.median(contrast[inside])) if inside.any() else 0.0
            ok = inside & (contrast >= max(0.35 * typical, 10.0))
            fraction = np.clip((values - dark[..., None]) / np.maximum(contrast, 1e-6)[..., None], -0.2, 1.2)
            ds = reach * (u[1] - u[0])
            white_px = (fraction.sum(-1) - 0.5 * (fraction[..., 0] + fraction[..., -1])) * ds
            edge_mm = np.where(plus_white, reach - white_px, white_px - reach) / px_per_mm
            shift, good = _fit_lines(t, edge_mm, ok)
            usable &= good
            offsets[:, other] += np.where(good, shift, 0.0)
    moved = _project(xyz + np.c_[offsets, np.zeros(m)], pose, camera)
    refined = usable & (np.linalg.norm(moved - uv, axis=1) <= EDGE_MAX_MOVE_PX)
    return np.where(refined[:, None], moved, uv), refined


def _row_medians(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of each row's ``mask``ed values (0 for a row without any)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    count = mask.sum(axis=1)
    low = np.take_along_axis(ordered, np.maximum(count - 1, 0)[:, None] // 2, axis=1)[:, 0]
    high = np.take_along_axis(ordered, np.minimum(count // 2, values.shape[1] - 1)[:, None], axis=1)[:, 0]
    return np.where(count > 0, 0.5 * (low + high), 0.0)


def _fit_lines(t: np.ndarray, edge: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``edge`` (positions along the line parameter ``t``, both signs), the offset at t = 0 of a
    line fitted to the ``ok`` positions, after one pass that drops those off by more than 3 robust σ.

    With at least three positions on each side of t = 0 the line's offset and turn are fitted; with positions
    on one side only (the other runs out of the image), the turn is taken as predicted (the mean, which an
    extrapolated turn would make about three times as noisy). Returns the offsets and whether each row had
    three positions on at least one side."""
    weights = ok.astype(float)
    offset = np.zeros(len(edge))
    both = np.zeros(len(edge), bool)
    for attempt in range(2):
        both = ((weights * (t < 0)).sum(1) >= 3) & ((weights * (t > 0)).sum(1) >= 3)
        sw = weights.sum(1)
        st = (weights * t).sum(1)
        stt = (weights * t * t).sum(1)
        se = (weights * edge).sum(1)
        ste = (weights * t * edge).sum(1)
        det = sw * stt - st * st
        safe = both & (det > 1e-12)
        mean = se / np.maximum(sw, 1e-12)
        offset = np.where(safe, (stt * se - st * ste) / np.where(safe, det, 1.0), mean)
        turn = np.where(safe, (sw * ste - st * se) / np.where(safe, det, 1.0), 0.0)
        if attempt:
            break
        residual = np.abs(edge - offset[:, None] - turn[:, None] * t)
        scale = 1.4826 * _row_medians(residual, weights > 0)
        weights = weights * (residual <= np.maximum(3.0 * scale, 1e-4)[:, None])
    good = ((weights * (t < 0)).sum(1) >= 3) | ((weights * (t > 0)).sum(1) >= 3)
    return offset, good
