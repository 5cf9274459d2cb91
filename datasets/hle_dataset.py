"""The public HLE dataset layout: discover subjects, read their videos and manual labels, convert them.

Layout (per subject ``XX``; the calibration is shared)::

    HLE_DIR/
        camera_calibration.json     Intrinsic, DistortionCoefficients (no image size: the video gives it)
        laser_calibration.json      Rotation, Translation, Alpha, Dimensions
        CF/CF.avi                   the recording (4000 fps; AVI files store no usable rate)
        CF/CF.json                  the manual labels
        ...

The labels JSON holds, for F frames:

============================  ===========================  ============================================
key                           shape                        meaning
============================  ===========================  ============================================
``2DPoints``                  F × X' × Y' × 2, or F × N × 2  dot of each stored grid cell, (x, y) px; NaN
                                                           (or null) where not seen. The flat form is
                                                           the rig's X × Y grid in order ``n = x·Y + y``
``Offset``                    2 integers                   (dx, dy) **added** to the stored indices: the
                                                           dot stored at (i, j) belongs to beam
                                                           (i + dx, j + dy)
``GlottalSegmentation``       F × V_f × 2 (ragged)         glottis outline polygon, (x, y) px; empty when
                                                           the glottis is closed
``GlottalMidline``            F × 2 × 2                    two (x, y) endpoints; NaN when closed
``3DPoints`` (optional)       F × X'·Y' × 3                triangulated dots, mm, camera frame (stored
                                                           cell order, flat ``n = i·Y' + j``)
============================  ===========================  ============================================

**Axis order.** Points are read as ``(x, y) = (column, row)`` in pixels with (0, 0) the centre of the top-left
pixel (our convention, ``docs/conventions.md``). Some tools store ``2DPoints`` as ``(y, x)`` (row, column);
pass ``point_order="yx"`` for such files. Every dot must then lie inside the image (pixel edges at −0.5 and
W − 0.5, H − 0.5): a file read in the wrong order fails there, with a hint, instead of giving silent nonsense.
The polygon and midline are always read as (x, y).

Manual labels are not simulator ground truth, so :func:`convert_hle` stores them in our sequence HDF5 under
``manual/`` (``docs/format.md``), never under ``gt/``.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.segmentation.outline import glottis_outline, rasterise_polygon

from .files import FileFormatError, atomic_path, damaged_file_error, provenance, read_json_object
from .rig_files import load_rig
from .sequence import LABEL_CODES, SequenceFile, SequenceWriter

__all__ = [
    "HLE_CAMERA_FILE",
    "HLE_FPS",
    "HLE_LASER_FILE",
    "MANUAL_GROUP",
    "HLEDataset",
    "HLERecording",
    "HLESubject",
    "ManualLabels",
    "convert_hle",
    "files_read_beside",
    "find_hle_calibration",
    "read_hle_rig",
    "rig_beside",
    "RigNotFoundError",
    "open_hle_dataset",
    "read_hle_subject",
    "read_manual_group",
    "read_manual_labels",
    "write_manual_sequence",
]

logger = logging.getLogger(__name__)

HLE_CAMERA_FILE = "camera_calibration.json"
HLE_LASER_FILE = "laser_calibration.json"
#: Recording rate of the HLE videos (Hz); their AVI headers carry a playback rate only.
HLE_FPS = 4000.0
#: Group of our sequence HDF5 that holds manual (human) labels.
MANUAL_GROUP = "manual"

PointOrder = Literal["xy", "yx"]
_REQUIRED_KEYS = ("2DPoints", "Offset", "GlottalSegmentation", "GlottalMidline")
_VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")


# ------------------------------------------------------------------------------------------ discovery


@dataclass(frozen=True)
class HLESubject:
    """One subject of an HLE dataset: ``name`` (e.g. ``"CF"``), its video and its labels JSON."""

    name: str
    video_path: Path
    labels_path: Path


@dataclass(frozen=True)
class HLEDataset:
    """An HLE dataset folder: its subjects (sorted by name) and the shared calibration files."""

    root: Path
    subjects: tuple[HLESubject, ...]
    camera_path: Path
    laser_path: Path

    def names(self) -> list[str]:
        return [s.name for s in self.subjects]

    def subject(self, name: str) -> HLESubject:
        for s in self.subjects:
            if s.name == name:
                return s
        raise ValueError(
            f"subjects: {name!r} is not in {self.root} (found: {', '.join(self.names()) or 'none'})"
        )

    def select(self, names: Iterable[str] | None) -> list[HLESubject]:
        """The named subjects in the given order (all when ``names`` is None); unknown names are errors."""
        return list(self.subjects) if names is None else [self.subject(n) for n in names]


def _subject_in(folder: Path) -> HLESubject | None:
    labels = folder / f"{folder.name}.json"
    videos = [folder / f"{folder.name}{s}" for s in _VIDEO_SUFFIXES] + [
        folder / f"{folder.name}{s.upper()}" for s in _VIDEO_SUFFIXES
    ]
    video = next((v for v in videos if v.is_file()), None)
    if video is None or not labels.is_file():
        return None
    return HLESubject(name=folder.name, video_path=video, labels_path=labels)


def open_hle_dataset(
    root: os.PathLike[str] | str,
    *,
    camera: os.PathLike[str] | str | None = None,
    laser: os.PathLike[str] | str | None = None,
) -> HLEDataset:
    """Discover an HLE dataset: subjects are the sub-folders ``XX`` holding ``XX.avi`` and ``XX.json``.

    Parameters
    ----------
    root : path
        The dataset folder.
    camera, laser : path, optional
        Calibration files; default ``root/camera_calibration.json`` and ``root/laser_calibration.json``.

    Returns
    -------
    HLEDataset
        The root, the subjects sorted by folder name and the two calibration paths (checked to exist,
        not read).

    Raises
    ------
    FileFormatError
        If the folder does not exist, holds no subject, or a calibration file is missing.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileFormatError(
            root, None, "no such folder (expected an HLE dataset: XX/XX.avi + XX/XX.json per subject)"
        )
    subjects = tuple(
        s for s in (_subject_in(p) for p in sorted(root.iterdir()) if p.is_dir()) if s is not None
    )
    if not subjects:
        raise FileFormatError(root, None, "holds no HLE subject (a sub-folder XX with XX.avi and XX.json)")
    camera_path = Path(camera) if camera is not None else root / HLE_CAMERA_FILE
    laser_path = Path(laser) if laser is not None else root / HLE_LASER_FILE
    for path in (camera_path, laser_path):
        if not path.is_file():
            raise FileFormatError(
                path, None, "no such calibration file (give the camera and laser files explicitly)"
            )
    return HLEDataset(root=root, subjects=subjects, camera_path=camera_path, laser_path=laser_path)


def find_hle_calibration(path: os.PathLike[str] | str, *, levels: int = 3) -> tuple[Path, Path] | None:
    """The HLE calibration pair nearest to a video: ``camera_calibration.json`` + ``laser_calibration.json``
    in the video's folder or one of its ``levels - 1`` parent folders (both in the same folder); None if none.

    Parameters
    ----------
    path : str or os.PathLike
        A video, frame folder, image or labels file (a folder is searched from itself, a file from its
        folder); resolved (links followed) first.
    levels : int
        Keyword-only: folders searched, the first one included (3: the folder and the two above it;
        ≤ 0: none).

    Returns
    -------
    (pathlib.Path, pathlib.Path) or None
        ``(camera_calibration.json, laser_calibration.json)`` of the nearest folder holding both, or ``None``.
    """
    folder = Path(path).resolve()
    if not folder.is_dir():
        folder = folder.parent
    for _ in range(max(int(levels), 0)):
        camera, laser = folder / HLE_CAMERA_FILE, folder / HLE_LASER_FILE
        if camera.is_file() and laser.is_file():
            return camera, laser
        if folder.parent == folder:
            break
        folder = folder.parent
    return None


def read_hle_rig(
    camera: os.PathLike[str] | str, laser: os.PathLike[str] | str, image_shape: tuple[int, int]
) -> Rig:
    """The rig of an HLE calibration pair for frames of ``image_shape`` (H, W).

    The HLE camera file stores no image size, so the frames give it. A camera file that does state one
    (``ImageSize``, as our writer adds) must agree with the frames.

    Parameters
    ----------
    camera : str or os.PathLike
        The HLE ``camera_calibration.json``.
    laser : str or os.PathLike
        The HLE ``laser_calibration.json``.
    image_shape : (int, int)
        ``(H, W)`` px of the video's frames (rows, columns; note the order differs from ``ImageSize`` (W, H)).

    Returns
    -------
    Rig
        The camera with that image size and the LPU in the HLE conventions.

    Raises
    ------
    FileFormatError
        A calibration file that cannot be read or is invalid, or an ``ImageSize`` that differs from the
        frames.
    """
    height, width = (int(v) for v in image_shape)
    document = read_json_object(camera)
    if "ImageSize" in document:
        rig = load_rig(camera=camera, laser=laser)
        if rig.camera.image_shape != (height, width):
            raise FileFormatError(
                camera,
                "ImageSize",
                f"{document['ImageSize']} (W, H) differs from the video's frames ({width} × {height})",
            )
        return rig
    return load_rig(camera=camera, laser=laser, image_size_px=(width, height))


class RigNotFoundError(ValueError):
    """A recording carries no calibration and none lies beside it: the caller must name a rig."""


def rig_beside(source: os.PathLike[str] | str, image_shape: tuple[int, int]) -> tuple[Rig, str]:
    """The rig of the HLE calibration pair next to ``source`` (the HLE dataset layout, see
    :func:`find_hle_calibration`) and a description of where it was found.

    Parameters
    ----------
    source : str or os.PathLike
        The recording (video, frame folder, image or labels file).
    image_shape : (int, int)
        ``(H, W)`` px of its frames.

    Returns
    -------
    rig : Rig
        See :func:`read_hle_rig`.
    where : str
        ``"CAMERA_PATH + laser_calibration.json (found beside NAME)"``.

    Raises
    ------
    RigNotFoundError
        If no pair lies in the source's folder or the two above it.
    """
    found = find_hle_calibration(source)
    if found is None:
        raise RigNotFoundError(
            f"{source} carries no calibration and no {HLE_CAMERA_FILE} + {HLE_LASER_FILE} lies in its folder "
            "or the two above: a rig must be given"
        )
    return read_hle_rig(
        *found, image_shape
    ), f"{found[0]} + {found[1].name} (found beside {Path(source).name})"


def files_read_beside(source: os.PathLike[str] | str, *, rig_given: bool = False) -> list[tuple[str, Path]]:
    """The files a command reads beside its input ``source`` without their being named, as ``(what, path)``
    inputs for :func:`vocalgrid.datasets.files.refuse_input_as_output` (an output over one would lose it):

    - beside a video or a folder of frames, the HLE labels JSON whose ``RecordedFrameRateHz`` gives the frame
      rate (``XX/XX.avi`` → ``XX/XX.json``, ``XX/`` →
      ``XX.json``; :func:`vocalgrid.datasets.frame_rate.sidecar_path`);
    - unless ``rig_given``, the HLE calibration pair found beside a video, frame folder, image or HLE labels
      JSON (:func:`find_hle_calibration`): the rig. A sequence or labels ``.h5`` stores its own, and has
      neither.

    Parameters
    ----------
    source : str or os.PathLike
        The command's input.
    rig_given : bool
        Keyword-only: the caller names a rig, so no calibration pair is looked for.

    Returns
    -------
    list of (str, pathlib.Path)
        ``(what, path)`` for each such file that exists (empty for ``.h5`` inputs).
    """
    from .frame_rate import sidecar_path
    from .video import IMAGE_SUFFIXES

    source = Path(source)
    suffix = source.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        return []
    found: list[tuple[str, Path]] = []
    sidecar = None if suffix in IMAGE_SUFFIXES or suffix == ".json" else sidecar_path(source)
    if sidecar is not None:
        found.append((f"the HLE labels file beside {source.name} (its frame rate is read from it)", sidecar))
    pair = None if rig_given else find_hle_calibration(source)
    if pair is not None:
        found += [(f"the camera calibration found beside {source.name}", pair[0]),
                  (f"the laser calibration found beside {source.name}", pair[1])]
    return found


# ------------------------------------------------------------------------------------------ labels


@dataclass(frozen=True)
class ManualLabels:
    """Manual labels of one video in our beam indexing (Offset applied).

    Attributes
    ----------
    beam_uv_px : (F, X, Y, 2) float64
        Dot of each beam, (x, y) = (column, row) px; NaN where not labelled.
    beam_xyz_mm : (F, X, Y, 3) float64 or None
        The file's triangulated dots (mm, camera frame), NaN where missing; None when the file has none.
    glottis_masks : (F, H, W) bool
        The glottis polygons rasterised (pixel centres inside or on the outline).
    glottal_outlines : tuple of (V_f, 2) float64 arrays
        The polygons as stored, (x, y) px.
    glottal_midline_px : (F, 2, 2) float64
        Midline endpoints ``[[x0, y0], [x1, y1]]``; NaN when closed.
    offset : (int, int)
        The file's ``Offset`` (dx, dy).
    frames_fingerprint : dict or None
        The fingerprint of the video the labels were made from, where the file holds one (``vocalgrid label``
        writes it under :data:`~vocalgrid.datasets.fingerprint.HLE_FINGERPRINT_KEY`; HLE files hold none).
    """

    beam_uv_px: np.ndarray
    beam_xyz_mm: np.ndarray | None
    glottis_masks: np.ndarray
    glottal_outlines: tuple[np.ndarray, ...]
    glottal_midline_px: np.ndarray
    offset: tuple[int, int]
    frames_fingerprint: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        uv = self.beam_uv_px
        if uv.ndim != 4 or uv.shape[3] != 2:
            raise ValueError(f"beam_uv_px must have shape (F, X, Y, 2), got {uv.shape}")
        n = uv.shape[0]
        if self.beam_xyz_mm is not None and self.beam_xyz_mm.shape != (*uv.shape[:3], 3):
            raise ValueError(
                f"beam_xyz_mm must have shape {(*uv.shape[:3], 3)}, got {self.beam_xyz_mm.shape}"
            )
        if (
            self.glottis_masks.ndim != 3
            or self.glottis_masks.shape[0] != n
            or self.glottis_masks.dtype != bool
        ):
            raise ValueError(
                f"glottis_masks must be (F={n}, H, W) bool, got {self.glottis_masks.dtype} "
                f"{self.glottis_masks.shape}"
            )
        if len(self.glottal_outlines) != n or self.glottal_midline_px.shape != (n, 2, 2):
            raise ValueError(
                f"need {n} outlines and a ({n}, 2, 2) midline, got {len(self.glottal_outlines)} and "
                f"{self.glottal_midline_px.shape}"
            )

    @property
    def n_frames(self) -> int:
        return int(self.beam_uv_px.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int]:
        return int(self.beam_uv_px.shape[1]), int(self.beam_uv_px.shape[2])

    @property
    def beam_visible(self) -> np.ndarray:
        """(F, X, Y) bool: the beam has a labelled dot."""
        return np.all(np.isfinite(self.beam_uv_px), axis=-1)

    @property
    def glottal_area_px(self) -> np.ndarray:
        """(F,) float64: pixels of the rasterised glottis."""
        return self.glottis_masks.sum(axis=(1, 2)).astype(float)


def _float_array(path: Path, key: str, value: Any, what: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)  # JSON null becomes NaN
    except (TypeError, ValueError):
        raise FileFormatError(
            path, key, f"must be {what} of numbers (ragged or non-numeric entries)"
        ) from None
    return array


def read_manual_labels(
    path: os.PathLike[str] | str,
    *,
    grid_shape: tuple[int, int],
    image_shape: tuple[int, int],
    n_frames: int | None = None,
    point_order: PointOrder = "xy",
    out_of_grid: Literal["error", "drop"] = "error",
) -> ManualLabels:
    """Read and validate an HLE labels JSON into our beam indexing.

    Parameters
    ----------
    path : path
        The ``XX.json`` (keys in the module docstring).
    grid_shape : (X, Y)
        The rig's beam grid.
    image_shape : (H, W)
        The video's frame size (pixels outside it are errors; masks get this shape).
    n_frames : int, optional
        The video's frame count; every key must then hold that many frames.
    point_order : {"xy", "yx"}
        Order of the two coordinates in ``2DPoints`` (``"xy"`` = column, row).
    out_of_grid : {"error", "drop"}
        What to do with a labelled dot whose offset index falls outside the grid.

    Returns
    -------
    ManualLabels

    Raises
    ------
    FileFormatError
        Naming the file and the key: bad JSON, a missing key, a wrong shape, a frame count that differs from
        the video, a non-integer Offset, dots outside the image or (``out_of_grid="error"``) the grid.
    """
    path = Path(path)
    if point_order not in ("xy", "yx"):
        raise ValueError(f"point_order must be 'xy' or 'yx', got {point_order!r}")
    if out_of_grid not in ("error", "drop"):
        raise ValueError(f"out_of_grid must be 'error' or 'drop', got {out_of_grid!r}")
    return _labels_from_document(
        path, _read_labels_json(path), grid_shape, image_shape, n_frames, point_order, out_of_grid
    )


def _labels_from_document(
    path: Path,
    document: dict[str, Any],
    grid_shape: tuple[int, int],
    image_shape: tuple[int, int],
    n_frames: int | None,
    point_order: str,
    out_of_grid: str,
) -> ManualLabels:
    nx, ny = (int(v) for v in grid_shape)
    height, width = (int(v) for v in image_shape)
    for key in _REQUIRED_KEYS:
        if key not in document:
            raise FileFormatError(
                path, key, "missing (an HLE labels file needs " + ", ".join(_REQUIRED_KEYS) + ")"
            )

    points = _float_array(path, "2DPoints", document["2DPoints"], "an F × X × Y × 2 or F × N × 2 array")
    if points.ndim == 3 and points.shape[2] == 2:
        if points.shape[1] != nx * ny:
            raise FileFormatError(
                path,
                "2DPoints",
                f"flat layout F × N × 2 with N = {points.shape[1]} does not match the {nx} × {ny} grid (N = "
                f"{nx * ny})",
            )
        points = points.reshape(points.shape[0], nx, ny, 2)
    if points.ndim != 4 or points.shape[3] != 2 or points.shape[0] < 1:
        raise FileFormatError(
            path, "2DPoints", f"must be F × X × Y × 2 or F × N × 2 with F ≥ 1, got shape {points.shape}"
        )
    n = points.shape[0]
    if n_frames is not None and n != n_frames:
        raise FileFormatError(path, "2DPoints", f"has {n} frames but the video has {n_frames}")
    if point_order == "yx":
        points = points[..., ::-1]
    stored = np.all(np.isfinite(points), axis=-1)
    points = np.where(stored[..., None], points, np.nan)
    inside = (
        (points[..., 0] >= -0.5)
        & (points[..., 0] <= width - 0.5)
        & (points[..., 1] >= -0.5)
        & (points[..., 1] <= height - 0.5)
    )
    if np.any(stored & ~inside):
        f, i, j = (int(v[0]) for v in np.nonzero(stored & ~inside))
        hint = (
            " (is the file stored as (y, x)? read it with point order 'yx')"
            if point_order == "xy"
            else " (is the file stored as (x, y)? read it with point order 'xy')"
        )
        raise FileFormatError(
            path,
            "2DPoints",
            f"{int(np.sum(stored & ~inside))} dots lie outside the {width} × {height} image, "
            f"e.g. frame {f} cell ({i}, {j}) at {points[f, i, j].tolist()}{hint}",
        )

    offset_raw = document["Offset"]
    offset = _float_array(path, "Offset", offset_raw, "two integers")
    if offset.shape != (2,) or not np.all(np.isfinite(offset)) or not np.all(offset == np.round(offset)):
        raise FileFormatError(path, "Offset", f"must be two integers [dx, dy], got {offset_raw!r}")
    dx, dy = int(offset[0]), int(offset[1])
    sx, sy = points.shape[1], points.shape[2]
    beam_x, beam_y = np.arange(sx) + dx, np.arange(sy) + dy
    keep_x, keep_y = (beam_x >= 0) & (beam_x < nx), (beam_y >= 0) & (beam_y < ny)
    outside = stored & ~(keep_x[None, :, None] & keep_y[None, None, :])
    if np.any(outside):
        message = (
            f"{int(outside.sum())} labelled dots map outside the {nx} × {ny} grid with Offset {[dx, dy]} "
            f"(stored grid {sx} × {sy}; stored (i, j) is beam (i + dx, j + dy))"
        )
        if out_of_grid == "error":
            raise FileFormatError(path, "Offset", message)
        logger.warning("%s: %s; dropped", path, message)

    def place(values: np.ndarray) -> np.ndarray:
        out = np.full((n, nx, ny, values.shape[-1]), np.nan)
        out[:, beam_x[keep_x][:, None], beam_y[keep_y][None, :]] = values[:, keep_x][:, :, keep_y]
        return out

    beam_uv_px = place(points)

    beam_xyz_mm = None
    if "3DPoints" in document and document["3DPoints"] is not None:
        xyz = _float_array(path, "3DPoints", document["3DPoints"], "an F × N × 3 array")
        if xyz.shape == (n, sx, sy, 3):
            xyz = xyz.reshape(n, sx * sy, 3)
        if xyz.shape != (n, sx * sy, 3):
            raise FileFormatError(
                path, "3DPoints", f"must be F × N × 3 = ({n}, {sx * sy}, 3) like 2DPoints, got {xyz.shape}"
            )
        xyz = np.where(np.all(np.isfinite(xyz), axis=-1, keepdims=True), xyz, np.nan)
        beam_xyz_mm = place(xyz.reshape(n, sx, sy, 3))

    polygons = document["GlottalSegmentation"]
    if not isinstance(polygons, list) or len(polygons) != n:
        count = len(polygons) if isinstance(polygons, list) else type(polygons).__name__
        raise FileFormatError(
            path, "GlottalSegmentation", f"must be a list of one polygon per frame ({n} frames), got {count}"
        )
    outlines, masks = [], np.zeros((n, height, width), bool)
    for f, polygon in enumerate(polygons):
        outline = _float_array(
            path, f"GlottalSegmentation[{f}]", polygon if polygon is not None else [], "a V × 2 list"
        )
        if outline.size == 0:
            outline = outline.reshape(0, 2)
        if outline.ndim != 2 or outline.shape[1] != 2 or not np.all(np.isfinite(outline)):
            raise FileFormatError(
                path,
                f"GlottalSegmentation[{f}]",
                f"must be a V × 2 polygon of finite (x, y) px, got shape {outline.shape}",
            )
        outlines.append(outline)
        masks[f] = rasterise_polygon(outline, (height, width))

    midline = _float_array(path, "GlottalMidline", document["GlottalMidline"], "an F × 2 × 2 array")
    if midline.shape != (n, 2, 2):
        raise FileFormatError(path, "GlottalMidline", f"must be F × 2 × 2 = ({n}, 2, 2), got {midline.shape}")
    from .fingerprint import HLE_FINGERPRINT_KEY, parse_fingerprint

    fingerprint = None
    if document.get(HLE_FINGERPRINT_KEY) is not None:
        fingerprint = parse_fingerprint(document[HLE_FINGERPRINT_KEY])
        if fingerprint is None:
            raise FileFormatError(
                path, HLE_FINGERPRINT_KEY, "not a video fingerprint (scheme, n_frames, frame_shape, sha256)"
            )
    return ManualLabels(
        beam_uv_px=beam_uv_px, beam_xyz_mm=beam_xyz_mm, glottis_masks=masks, glottal_outlines=tuple(outlines),
        glottal_midline_px=midline, offset=(dx, dy), frames_fingerprint=fingerprint,
    )


#: Deepest nesting of an HLE labels file (2DPoints: frames × X × Y × 2 in the top-level object).
_LABELS_DEPTH = 5

_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def _too_deep_key(text: str) -> str | None:
    """The top-level key whose value nests deepest in a JSON object's text (None when there is none), by
    scanning its brackets: for a file too deep for ``json`` to parse, which field is at fault."""
    depth, key, worst, deepest = 0, None, None, 0
    for token in _JSON_TOKEN.finditer(text):
        item = token.group()
        if item[0] == '"':
            if depth == 1:
                key = item[1:-1]
        elif item in "[{":
            depth += 1
            if depth > deepest:
                deepest, worst = depth, key
        else:
            depth -= 1
    return worst


def _read_labels_json(path: Path) -> dict[str, Any]:
    # HLE files write NaN as the bare ``NaN`` literal, which read_json_object (for calibrations) refuses.
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(path, None, "no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise FileFormatError(path, None, f"cannot be read: {error}") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise FileFormatError(
            path, None, f"not valid JSON: {error.msg} at line {error.lineno}, column {error.colno}"
        ) from None
    except RecursionError:
        raise FileFormatError(
            path,
            _too_deep_key(text),
            f"nested deeper than Python can read (an HLE labels file nests lists "
            f"{_LABELS_DEPTH} deep at most)",
        ) from None
    if not isinstance(document, dict):
        raise FileFormatError(
            path, None, f"the top level must be a JSON object, got {type(document).__name__}"
        )
    return document


# ------------------------------------------------------------------------------------------ subjects


@dataclass(frozen=True)
class HLERecording:
    """One subject in memory: ``frames`` (F, H, W) uint8, its ``rig``, recording ``fps`` (Hz), ``labels``."""

    name: str
    frames: np.ndarray
    rig: Rig
    fps: float
    labels: ManualLabels
    video_path: Path
    labels_path: Path


def read_hle_subject(
    dataset: HLEDataset,
    name: str,
    *,
    point_order: PointOrder = "xy",
    out_of_grid: Literal["error", "drop"] = "error",
    fps: float = HLE_FPS,
    progress: Callable[[int, int], None] | None = None,
) -> HLERecording:
    """Read a subject's video (through :func:`vocalgrid.datasets.video.open_video`) and manual labels.

    Parameters
    ----------
    dataset : HLEDataset
        From :func:`open_hle_dataset`.
    name : str
        Subject name (``"CF"``, ...).
    point_order, out_of_grid
        See :func:`read_manual_labels`.
    fps : float
        The recording rate (Hz) where the labels file states none; its ``RecordedFrameRateHz`` wins where
        present (a value there that is not a positive number is a ``FileFormatError``).
    progress : callable, optional
        ``progress(done, total)`` while reading frames.

    Returns
    -------
    HLERecording
        The frames (F, H, W) uint8, the rig with the frames' image size, the rate (Hz) and the manual
        labels in our beam indexing.

    Raises
    ------
    FileFormatError
        For an unreadable video or labels file, or labels whose frame count differs from the video's.
    ValueError
        ``fps`` is not positive and finite, ``point_order`` / ``out_of_grid`` is not a known value, or
        ``name`` is not a subject of ``dataset``.
    """
    from .video import open_video

    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps!r}")
    if point_order not in ("xy", "yx") or out_of_grid not in ("error", "drop"):
        raise ValueError(
            f"point_order must be 'xy' or 'yx' and out_of_grid 'error' or 'drop', got {point_order!r}, "
            f"{out_of_grid!r}"
        )
    subject = dataset.subject(name)
    document = _read_labels_json(
        subject.labels_path
    )  # a broken labels file fails before the video is decoded
    frames = open_video(subject.video_path, progress=progress).frames
    rig = read_hle_rig(dataset.camera_path, dataset.laser_path, frames.shape[1:])
    labels = _labels_from_document(
        subject.labels_path, document, rig.grid_shape, frames.shape[1:], len(frames), point_order, out_of_grid
    )
    from .frame_rate import json_frame_rate

    # the one reader of the rate (label and reconstruct read it so too): the top-level key only, the last of
    # duplicates; one there that is not a rate is an error, not the default
    recorded = json_frame_rate(subject.labels_path)
    rate = recorded if recorded is not None else float(fps)
    return HLERecording(name=subject.name, frames=frames, rig=rig, fps=rate, labels=labels,
                        video_path=subject.video_path, labels_path=subject.labels_path)


# ------------------------------------------------------------------------------------------ conversion


def write_manual_sequence(
    path: os.PathLike[str] | str, recording: HLERecording, *, provenance_record: dict[str, Any] | None = None
) -> Path:
    """Write a subject as our sequence HDF5: frames and rig as usual, the manual labels under ``manual/``.

    ``manual/`` holds ``beam_uv_px`` (F, X, Y, 2), ``beam_visible`` (F, X, Y), ``beam_xyz_mm`` (F, X, Y, 3,
    only if the file had 3DPoints), ``labels`` (F, H, W) uint8 (glottis = 1, else 0), ``glottal_area_px``
    (F,), ``glottal_midline_px`` (F, 2, 2); attributes ``source``, ``offset``. Written atomically; the file
    stays a valid sequence (``validate_sequence``) without ground truth.

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.h5`` file.
    recording : HLERecording
        The subject (from :func:`read_hle_subject`).
    provenance_record : dict, optional
        Keyword-only: the provenance (JSON-able); default: :func:`~vocalgrid.datasets.files.provenance`
        with the source, subject, video and labels paths.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    import h5py

    path = Path(path)
    labels = recording.labels
    record = (
        provenance_record
        if provenance_record is not None
        else provenance(
            extra={
                "source": "HLE dataset",
                "subject": recording.name,
                "video": str(recording.video_path),
                "labels": str(recording.labels_path),
            }
        )
    )

    def write(tmp: Path) -> None:
        with SequenceWriter(
            tmp,
            rig=recording.rig,
            n_frames=len(recording.frames),
            fps=recording.fps,
            provenance_record=record,
        ) as writer:
            for f, frame in enumerate(recording.frames):
                writer.write_frame(f, frame)
        with h5py.File(tmp, "a") as f:
            group = f.create_group(MANUAL_GROUP)
            group.attrs["source"] = str(recording.labels_path)
            group.attrs["offset"] = np.asarray(labels.offset, dtype=np.int64)
            options = {"compression": "gzip", "compression_opts": 1}
            group.create_dataset("beam_uv_px", data=labels.beam_uv_px, **options)
            group.create_dataset("beam_visible", data=labels.beam_visible, **options)
            if labels.beam_xyz_mm is not None:
                group.create_dataset("beam_xyz_mm", data=labels.beam_xyz_mm, **options)
            codes = group.create_dataset(
                "labels",
                data=labels.glottis_masks.astype(np.uint8) * np.uint8(LABEL_CODES["glottis"]),
                chunks=(1, *labels.glottis_masks.shape[1:]),
                **options,
            )
            for name in ("background", "glottis"):
                codes.attrs[name] = LABEL_CODES[name]
            group.create_dataset("glottal_area_px", data=labels.glottal_area_px)
            group.create_dataset("glottal_midline_px", data=labels.glottal_midline_px)

    atomic_path(path, write)
    return path


def read_manual_group(path: os.PathLike[str] | str) -> ManualLabels:
    """The manual labels stored under ``manual/`` of a sequence file (as :func:`write_manual_sequence` wrote).

    Parameters
    ----------
    path : str or os.PathLike
        A sequence ``.h5`` with a ``manual/`` group.

    Returns
    -------
    ManualLabels
        The labels; the outlines are traced again from the stored masks (``(x, y)`` px, the largest region),
        not the polygons of the original JSON, and ``frames_fingerprint`` is ``None``.

    Raises
    ------
    FileFormatError
        If the file is no valid sequence, has no ``manual/`` group, or its shapes disagree with the video.
    """
    import h5py

    path = Path(path)
    with SequenceFile(path) as seq:
        n, (height, width), (nx, ny) = seq.n_frames, seq.rig.camera.image_shape, seq.rig.grid_shape
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise damaged_file_error(path, error) from None
    with handle as f:
        try:
            data, xyz, offset = _read_manual(path, f, n=n, height=height, width=width, nx=nx, ny=ny)
        except FileFormatError:
            raise
        except (OSError, RuntimeError, KeyError) as error:  # damaged metadata or data, e.g. a bad global heap
            raise damaged_file_error(path, error, MANUAL_GROUP) from None
        except (TypeError, ValueError, AttributeError) as error:  # an object of an unexpected kind
            raise FileFormatError(
                path, MANUAL_GROUP, f"unexpected content ({error}); was it written by write_manual_sequence?"
            ) from None
    masks = data["labels"] == LABEL_CODES["glottis"]
    outlines = tuple(glottis_outline(m) for m in masks)
    return ManualLabels(
        beam_uv_px=data["beam_uv_px"],
        beam_xyz_mm=xyz,
        glottis_masks=masks,
        glottal_outlines=outlines,
        glottal_midline_px=data["glottal_midline_px"],
        offset=offset,
    )  # type: ignore[arg-type]


def _read_manual(
    path: Path, f: Any, *, n: int, height: int, width: int, nx: int, ny: int
) -> tuple[dict[str, np.ndarray], np.ndarray | None, tuple[int, ...]]:
    """The arrays of ``manual/`` in the open file ``f``, checked against the video's shapes."""
    import h5py

    if MANUAL_GROUP not in f:
        raise FileFormatError(path, MANUAL_GROUP, "missing: this sequence holds no manual labels")
    group = f[MANUAL_GROUP]
    if not isinstance(group, h5py.Group):
        raise FileFormatError(path, MANUAL_GROUP, "must be a group, got a dataset")
    expected = {"beam_uv_px": (n, nx, ny, 2), "labels": (n, height, width), "glottal_midline_px": (n, 2, 2)}
    data = {}
    for name, shape in expected.items():
        if name not in group:
            raise FileFormatError(path, f"{MANUAL_GROUP}/{name}", "missing")
        data[name] = np.asarray(group[name])
        if data[name].shape != shape:
            raise FileFormatError(
                path, f"{MANUAL_GROUP}/{name}", f"must have shape {shape}, got {data[name].shape}"
            )
    xyz = np.asarray(group["beam_xyz_mm"]) if "beam_xyz_mm" in group else None
    if xyz is not None and xyz.shape != (n, nx, ny, 3):
        raise FileFormatError(
            path, f"{MANUAL_GROUP}/beam_xyz_mm", f"must have shape {(n, nx, ny, 3)}, got {xyz.shape}"
        )
    raw_offset = np.asarray(group.attrs.get("offset", [0, 0])).ravel()
    if raw_offset.size < 2 or raw_offset.dtype.kind not in "iuf" or not np.all(np.isfinite(raw_offset[:2])):
        raise FileFormatError(
            path, f"{MANUAL_GROUP}.attrs.offset", f"must be two integers, got {raw_offset.tolist()!r}"
        )
    offset = tuple(int(v) for v in raw_offset[:2])
    return data, xyz, offset


def convert_hle(
    dataset: HLEDataset,
    out_dir: os.PathLike[str] | str,
    *,
    subjects: Sequence[str] | None = None,
    point_order: PointOrder = "xy",
    out_of_grid: Literal["error", "drop"] = "error",
    fps: float = HLE_FPS,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[Path]:
    """Convert subjects of an HLE dataset into ``out_dir/XX.h5`` (our sequence layout + ``manual/``).

    Every subject is read and validated before its file is written; a failing subject raises and leaves
    the files of the subjects before it. ``progress(done, total, name)`` after each subject.

    Parameters
    ----------
    dataset : HLEDataset
        From :func:`open_hle_dataset`.
    out_dir : str or os.PathLike
        The output folder (created if missing); an existing ``XX.h5`` is replaced.
    subjects : sequence of str, optional
        Keyword-only: subject names, converted in this order; default: all, sorted by name.
    point_order, out_of_grid, fps
        Keyword-only; see :func:`read_hle_subject`.
    progress : callable, optional
        Keyword-only: ``progress(done, total, name)``.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order converted.

    Raises
    ------
    ValueError
        An unknown subject name, or an invalid option (see :func:`read_hle_subject`).
    FileFormatError
        A subject's video, labels or the calibration cannot be read or do not agree.
    """
    out = Path(out_dir)
    chosen = dataset.select(subjects)
    written = []
    for k, subject in enumerate(chosen):
        recording = read_hle_subject(
            dataset, subject.name, point_order=point_order, out_of_grid=out_of_grid, fps=fps
        )
        written.append(write_manual_sequence(out / f"{subject.name}.h5", recording))
        logger.info(
            "converted %s: %d frames, %d labelled dots",
            subject.name,
            len(recording.frames),
            int(recording.labels.beam_visible.sum()),
        )
        if progress is not None:
            progress(k + 1, len(chosen), subject.name)
    return written
