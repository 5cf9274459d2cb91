"""Planar calibration boards (ChArUco and plain checkerboards): description, detection, object points.

The board frame: origin at the outer corner of the board's first square (the top-left corner of the image
that :meth:`BoardSpec.render` draws), x along the squares' rows (image right), y along the columns (image
down), z = 0 on the printed surface, z into the board (right-handed). Lengths in mm. Detected corners are
``uv_px`` in OpenCV pixel centres (``docs/conventions.md``).

Only the OpenCV ≥ 4.7 ChArUco API is used (``cv2.aruco.CharucoBoard``, ``CharucoDetector.detectBoard``,
``CharucoBoard.matchImagePoints``); checkerboards use ``cv2.findChessboardCornersSB``, falling back to ``cv2.findChessboardCorners``, both refined
with ``cv2.cornerSubPix``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

__all__ = ["BoardSpec", "BoardDetection", "BoardNotFound", "detect_board", "BOARD_KINDS"]

BoardKind = Literal["charuco", "checkerboard"]
#: The supported board kinds.
BOARD_KINDS = ("charuco", "checkerboard")


#: Half-window of the checkerboard corners' ``cornerSubPix``, as a fraction of the smallest corner spacing in the
#: image (see :func:`detect_board`).
CHECKERBOARD_WINDOW_FRACTION = 0.35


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
            raise ValueError(f"{owner}.squares must be two integers (squares x, squares y), got {self.squares!r}") from None
        if sx < 2 or sy < 2 or (sx, sy) != tuple(self.squares):
            raise ValueError(f"{owner}.squares must be two integers ≥ 2, got {self.squares!r}")
        object.__setattr__(self, "squares", (sx, sy))
        object.__setattr__(self, "square_mm", _positive(owner, "square_mm", self.square_mm))
        if self.kind == "charuco":
            marker = 0.75 * self.square_mm if self.marker_mm is None else _positive(owner, "marker_mm", self.marker_mm)
            if marker >= self.square_mm:
                raise ValueError(f"{owner}.marker_mm ({marker:g}) must be smaller than square_mm ({self.square_mm:g})")
            object.__setattr__(self, "marker_mm", marker)
            if not isinstance(self.dictionary, str) or not hasattr(cv2.aruco, self.dictionary):
                raise ValueError(f"{owner}.dictionary must name an OpenCV ArUco dictionary such as 'DICT_4X4_50', got {self.dictionary!r}")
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
        return np.stack([cols.ravel() * self.square_mm, rows.ravel() * self.square_mm, np.zeros(cols.size)], axis=-1)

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
    """

    uv_px: np.ndarray
    xyz_board_mm: np.ndarray
    ids: np.ndarray
    method: str = "charuco"

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))


def _as_gray8(image: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = cv2.cvtColor(array[..., :3].astype(np.uint8) if array.dtype != np.uint8 else array[..., :3], cv2.COLOR_BGR2GRAY)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a (H, W) grey image, got shape {array.shape}")
    if array.dtype != np.uint8:
        finite = np.nan_to_num(array.astype(float))
        top = float(finite.max()) if finite.size else 0.0
        array = np.clip(finite * (255.0 / top if top > 255 else 1.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(array)


def detect_board(image: np.ndarray, board: BoardSpec, *, min_corners: int = 6, name: str = "image") -> BoardDetection:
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
        corners, ids, _, marker_ids = detector.detectBoard(gray)
        n = 0 if ids is None else len(ids)
        if n < min_corners:
            markers = 0 if marker_ids is None else len(marker_ids)
            raise BoardNotFound(f"{name}: ChArUco board not found ({n} corners, {markers} markers; need ≥ {min_corners} corners)")
        ids = np.asarray(ids, dtype=np.int64).ravel()
        uv = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
        # OpenCV refines ChArUco corners with a window that reaches the markers (biased by up to ~0.3 px on
        # ideal images); refine again with a window of 1/10 of the corner spacing seen in this image
        gap = np.linalg.norm(uv[:, None, 0] - uv[None, :, 0], axis=-1)
        np.fill_diagonal(gap, np.inf)
        half = int(np.clip(round(0.1 * float(np.min(gap))), 2, 10)) if len(uv) > 1 else 2
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        uv = cv2.cornerSubPix(gray, uv, (half, half), (-1, -1), criteria).reshape(-1, 2).astype(float)
        xyz = board.corner_xyz_mm()[ids]
        return BoardDetection(uv_px=uv, xyz_board_mm=xyz, ids=ids)
    pattern = (board.squares[0] - 1, board.squares[1] - 1)
    found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    method = "sector"
    if not found or corners is None:
        # the sector-based detector gives up on some strongly tilted or blurred views that the classic
        # (quad-based) detector finds: try it before dropping the view
        found, corners = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        method = "classic"
    if not found or corners is None:
        raise BoardNotFound(f"{name}: checkerboard with {pattern[0]}×{pattern[1]} inner corners not found (sector-based and classic detectors)")
    uv = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
    # refine with a half-window of 0.35 of the smallest corner spacing seen in this image. Larger windows average out
    # more noise (RMS corner error against the truth on simulated checkerboard views, ±30° / ±55° tilts: 0.087 /
    # 0.104 px at 0.25, 0.073 / 0.097 px at 0.35, 0.069 / 0.092 px at 0.4) but reach the neighbouring corners in
    # strongly tilted views: at 0.4 OpenCV's left02 sample view is pulled (its RMS 0.17 → 0.35 px), and a fixed
    # 23 × 23 px window (OpenCV's samples) moves corners there by up to 6 px
    gap = np.linalg.norm(uv[:, None, 0] - uv[None, :, 0], axis=-1)
    np.fill_diagonal(gap, np.inf)
    half = int(np.clip(round(CHECKERBOARD_WINDOW_FRACTION * float(np.min(gap))), 2, 10))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    uv = cv2.cornerSubPix(gray, uv, (half, half), (-1, -1), criteria).reshape(-1, 2).astype(float)
    ids = np.arange(len(uv))
    return BoardDetection(uv_px=uv, xyz_board_mm=board.corner_xyz_mm(), ids=ids, method=method)
