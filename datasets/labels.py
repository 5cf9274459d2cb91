"""Labels files: the labelled, triangulated dots and the glottis segmentation of a video.

Two layouts:

- **Our HDF5** (``vocalgrid.labels``, version 1.1.0): the names of the sequence format's ground truth
  without the ``gt/`` prefix, so tools read truth and estimates alike::

      /                    attrs: format, format_version, provenance (JSON), method, start_frame,
      closed_frame,
                           glottis_threshold, fps (optional), frames_fingerprint (JSON, from 1.1),
                           lpu_correction_rad (optional), offset_confidence, offset_margin, shape_confidence,
                           index_confidence (optional: how sure the grid index is, see below)
      rig                  attrs: json (our rig JSON document): the rig the points were triangulated with
      beam_uv_px           (F, X, Y, 2) float64 px; NaN where unlabelled
      beam_xyz_mm          (F, X, Y, 3) float64 mm, camera frame; NaN where not triangulated
      beam_visible         (F, X, Y) bool: labelled and accepted by the triangulation limits
      beam_residual_px     (F, X, Y) float64 reprojection error (NaN where no label)
      beam_gap_mm          (F, X, Y) float64 ray–beam gap (NaN where no label)
      labels               (F, H, W) uint8 label codes (glottis = 1, everything else 0 = background)
      glottal_area_px      (F,) float64
      glottal_midline_px   (F, 2, 2) float64 [[x_top, y_top], [x_bottom, y_bottom]]; NaN when closed
      roi_mask             (H, W) bool, where the glottis was searched

  ``frames_fingerprint`` identifies the video the labels were made from (frame count, size, type and a hash
  of 16 sampled frames: :mod:`vocalgrid.datasets.fingerprint`); readers of the labels together with a video
  check it. Files of 1.0 have none (they read as ``None``: cannot be checked). ``lpu_correction_rad`` is
  the LPU turn (rotation vector, rad, camera frame) the labeller fitted to the labels; ``rig`` is then the
  rig so corrected. ``start_frame`` is the frame labelled (the tracks start there), ``closed_frame`` the
  most-closed one, ``glottis_threshold`` the segmentation's grey-level threshold. ``offset_confidence`` and
  ``offset_margin`` are the labeller's raw confidence of the global grid offset and its margin (dot
  equivalents), ``shape_confidence`` that of the 3-D points where offsets giving the same points could not
  be told apart, ``index_confidence`` the grid index's calibrated confidence
  (:mod:`vocalgrid.toolkit.labelling.confidence`; 1 when the user's anchor fixed it).

- **The HLE JSON layout** (``2DPoints``, ``3DPoints``, ``GlottalSegmentation``, ``GlottalMidline``,
  ``Offset`` = [0, 0]), as :mod:`vocalgrid.datasets.hle_export` writes it for ground truth.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.segmentation import GlottisSegmentation
from vocalgrid.toolkit.tracking import Tracks

from ._chunks import frame_chunk_shape, write_frame_chunks
from .files import (
    FileFormatError,
    StagedFile,
    StagedWriter,
    atomic_path,
    atomic_write,
    damaged_file_error,
    dumps_json,
    number_attr,
    parse_format_version,
    provenance,
    text_attr,
)
from .hle_export import hle_labels_document, write_hle_json
from .rig_files import rig_from_dict, rig_to_dict
from .sequence import LABEL_CODES

__all__ = [
    "LABELS_FORMAT",
    "LABELS_FORMAT_VERSION",
    "Labels",
    "LabelsHeader",
    "LabelsWriter",
    "write_labels",
    "read_labels",
    "read_labels_header",
    "hle_document",
    "write_hle_labels",
    "write_hle_labels_from_file",
]

LABELS_FORMAT = "vocalgrid.labels"
LABELS_FORMAT_VERSION = "1.1.0"


@dataclass(frozen=True)
class Labels:
    """A labels file in memory (see the module docstring for shapes and units)."""

    rig: Rig
    tracks: Tracks
    segmentation: GlottisSegmentation
    method: str
    fps: float | None
    provenance: dict[str, Any]
    offset_confidence: float = float("nan")
    offset_margin: float = float("nan")
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape_confidence: float = float("nan")
    #: The grid index's calibrated confidence (:mod:`vocalgrid.toolkit.labelling.confidence`; 1 when the
    #: user's anchor fixed it; NaN in files written before it was stored).
    index_confidence: float = float("nan")
    #: The video's :func:`~vocalgrid.datasets.fingerprint.frames_fingerprint` (None: a 1.0 file, cannot be
    #: checked).
    frames_fingerprint: dict[str, Any] | None = None


def write_labels(
    path: os.PathLike[str] | str,
    *,
    rig: Rig,
    tracks: Tracks,
    segmentation: GlottisSegmentation,
    method: str,
    fps: float | None = None,
    provenance_record: dict[str, Any] | None = None,
    frames_fingerprint: dict[str, Any] | None = None,
    lpu_correction_rad: tuple[float, float, float] | None = None,
) -> Path:
    """Write our HDF5 labels file atomically; returns its path.

    Parameters
    ----------
    path : str or os.PathLike
        The labels file to write (``.h5``); replaced only once complete.
    rig : Rig
        The camera + LPU the tracks were triangulated with (before ``lpu_correction_rad``).
    tracks : Tracks
        Each beam's dot per frame (``uv_px`` (F, X, Y, 2) px, ``xyz_mm`` (F, X, Y, 3), camera frame, mm), e.g.
        :attr:`LabelledVideo.tracks <vocalgrid.toolkit.tracking.LabelledVideo>`.
    segmentation : GlottisSegmentation
        The glottis masks (F, H, W), area and midline of the same frames.
    method : str
        The labeller that made the labels (``"ours"``, ``"rhc"``, ``"ga"``, ``"ms"``, ``"gt"``, ...).
    fps : float, optional
        The recording's frame rate (Hz); not stored when None (readers then assume 4000).
    provenance_record : dict, optional
        Provenance to store (JSON-able; default: :func:`~vocalgrid.datasets.files.provenance`).
    frames_fingerprint : dict, optional
        The labelled video's :func:`~vocalgrid.datasets.fingerprint.frames_fingerprint` (stored, so that the
        labels can be checked against a video they are used with).
    lpu_correction_rad : (float, float, float), optional
        The LPU turn the labeller fitted (:attr:`LabelledVideo.lpu_correction_rad
        <vocalgrid.toolkit.tracking.LabelledVideo>`; the tracks were triangulated with ``rig`` so turned): the
        file then stores the corrected rig and the turn, as :meth:`LabelsWriter.close` does.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ValueError
        When tracks, segmentation and rig disagree in frame count, grid or image size.

    Examples
    --------
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> labelled = vg.label_video(video.frames, rig)
    >>> path = vg.write_labels("labels.h5", rig=rig, tracks=labelled.tracks,
    ...                        segmentation=labelled.segmentation, method="ours", fps=video.fps)
    >>> path.name
    'labels.h5'
    >>> labels = vg.read_labels(path)
    >>> labels.method, labels.fps, labels.tracks.valid.shape
    ('ours', 4000.0, (4, 18, 18))
    """
    import h5py

    path = Path(path)
    n_frames = tracks.n_frames
    if segmentation.n_frames != n_frames:
        raise ValueError(f"tracks have {n_frames} frames but the segmentation {segmentation.n_frames}")
    if tracks.grid_shape != rig.grid_shape:
        raise ValueError(f"tracks are for a {tracks.grid_shape} grid but the rig has {rig.grid_shape}")
    if segmentation.masks.shape[1:] != rig.camera.image_shape:
        raise ValueError(
            f"segmentation masks are {segmentation.masks.shape[1:]} but the rig's image is "
            f"{rig.camera.image_shape}"
        )
    turned = lpu_correction_rad is not None and any(lpu_correction_rad)
    if turned:
        from vocalgrid.toolkit.labelling import corrected_rig

        rig = corrected_rig(rig, tuple(lpu_correction_rad))

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = LABELS_FORMAT
            f.attrs["format_version"] = LABELS_FORMAT_VERSION
            f.attrs["provenance"] = dumps_json(
                provenance_record if provenance_record is not None else provenance(), indent=None
            )
            f.attrs["method"] = method
            f.attrs["start_frame"] = tracks.start_frame
            if fps is not None:
                f.attrs["fps"] = float(fps)
            if frames_fingerprint is not None:
                f.attrs["frames_fingerprint"] = dumps_json(frames_fingerprint, indent=None)
            if turned:
                f.attrs["lpu_correction_rad"] = np.asarray(lpu_correction_rad, float)
            f.create_group("rig").attrs["json"] = dumps_json(
                rig_to_dict(rig, provenance_record={}), indent=None
            )
            options = {"compression": "gzip", "compression_opts": 1}
            f.create_dataset("beam_uv_px", data=tracks.uv_px, **options)
            f.create_dataset("beam_xyz_mm", data=tracks.xyz_mm, **options)
            f.create_dataset("beam_visible", data=tracks.valid, **options)
            f.create_dataset("beam_residual_px", data=tracks.residual_px, **options)
            f.create_dataset("beam_gap_mm", data=tracks.gap_mm, **options)
            labels = f.create_dataset(
                "labels", data=segmentation.masks.astype(np.uint8) * np.uint8(LABEL_CODES["glottis"]),
                chunks=(1, *segmentation.masks.shape[1:]), **options,
            )
            for name in ("background", "glottis"):
                labels.attrs[name] = LABEL_CODES[name]
            f.create_dataset("glottal_area_px", data=segmentation.area_px)
            f.create_dataset("glottal_midline_px", data=segmentation.midline_px)
            f.create_dataset("roi_mask", data=segmentation.roi_mask)
            f.attrs["glottis_threshold"] = segmentation.threshold
            f.attrs["closed_frame"] = segmentation.closed_frame

    atomic_path(path, write)
    return path


#: The per-beam track datasets: name, :class:`Tracks` field, per-beam shape, dtype, fill value.
_TRACK_FIELDS = (
    ("beam_uv_px", "uv_px", (2,), np.float64, np.nan),
    ("beam_xyz_mm", "xyz_mm", (3,), np.float64, np.nan),
    ("beam_visible", "valid", (), np.bool_, False),
    ("beam_residual_px", "residual_px", (), np.float64, np.nan),
    ("beam_gap_mm", "gap_mm", (), np.float64, np.nan),
)


class _TrackChunks:
    """The track datasets' chunks (``block`` frames each) gathered in memory until every frame of a chunk has
    arrived, then deflated together on the chunk pool and stored whole (``write_direct_chunk``): tracks come
    in blocks that need not align with the chunks, forward and backward from the labelled frame, and
    h5py's own partial writes deflate under its lock. A chunk written again after it was stored goes through
    h5py; the chunks still incomplete at :meth:`finish` are stored with the fill values in the frames not
    given (the same file either way)."""

    def __init__(self, file: Any, n_frames: int, block: int, grid: tuple[int, int]) -> None:
        self._file, self._n, self._block, self._grid = file, n_frames, block, grid
        self._buffers: dict[int, dict[str, np.ndarray]] = {}
        self._filled: dict[int, np.ndarray] = {}
        self._stored: set[int] = set()
        datasets = [file[name] for name, *_ in _TRACK_FIELDS]
        # our own layout (made in LabelsWriter): the raw path applies only to exactly it
        self._direct = all(
            ds.compression == "gzip"
            and not ds.shuffle
            and not ds.fletcher32
            and ds.scaleoffset is None
            and ds.chunks == (block, *ds.shape[1:])
            for ds in datasets
        )

    def add(self, start: int, tracks: Tracks) -> None:
        end = start + tracks.n_frames
        if not self._direct or start < 0 or end > self._n:
            self._write_with_h5py(start, end, tracks, 0)
            return
        for chunk in range(start // self._block, (end - 1) // self._block + 1):
            a, b = max(start, chunk * self._block), min(end, (chunk + 1) * self._block)
            if chunk in self._stored:  # already stored whole: h5py rewrites those frames in place
                self._write_with_h5py(a, b, tracks, start)
                continue
            buffers = self._buffers.get(chunk)
            if buffers is None:
                buffers = {
                    name: np.full((self._block, *self._grid, *tail), fill, dtype)
                    for name, _, tail, dtype, fill in _TRACK_FIELDS
                }
                self._buffers[chunk] = buffers
                self._filled[chunk] = np.zeros(self._block, bool)
            rows = slice(a - chunk * self._block, b - chunk * self._block)
            for name, field, *_ in _TRACK_FIELDS:
                buffers[name][rows] = getattr(tracks, field)[a - start : b - start]
            self._filled[chunk][rows] = True
            if self._filled[chunk][: min(self._block, self._n - chunk * self._block)].all():
                self._store(chunk)

    def _write_with_h5py(self, a: int, b: int, tracks: Tracks, start: int) -> None:
        for name, field, *_ in _TRACK_FIELDS:
            self._file[name][a:b] = getattr(tracks, field)[a - start : b - start]

    def _store(self, chunk: int) -> None:
        from ._chunks import deflate_all

        buffers = self._buffers.pop(chunk)
        del self._filled[chunk]
        encoded = deflate_all([buffers[name] for name, *_ in _TRACK_FIELDS], level=1)
        for (name, *_), data in zip(_TRACK_FIELDS, encoded):
            ds = self._file[name]
            ds.id.write_direct_chunk((chunk * self._block, *(0,) * (ds.ndim - 1)), data, filter_mask=0)
        self._stored.add(chunk)

    def finish(self) -> None:
        """Store the chunks not complete yet: the frames never given keep the fill values, as in a chunk
        h5py would have written in part."""
        for chunk in sorted(self._buffers):
            self._store(chunk)


class LabelsWriter(StagedWriter):
    """Write our HDF5 labels file chunk by chunk (bounded memory for any length), atomically.

    The datasets are allocated for ``n_frames`` at creation; :meth:`segmentation` and :meth:`tracks` fill
    frame ranges in any order (the :class:`vocalgrid.toolkit.tracking.LabelSink` interface), and
    :meth:`close` writes the video-wide fields and renames the file into place. The layout is that of
    :func:`write_labels` (module docstring). Leaving the context by an exception leaves no file, and so does
    leaving it without :meth:`close`, which then raises (:class:`~vocalgrid.datasets.files.StagedWriter`).
    """

    _CHUNK_FRAMES = 64

    def __init__(
        self,
        path: os.PathLike[str] | str,
        *,
        rig: Rig,
        n_frames: int,
        method: str,
        fps: float | None = None,
        provenance_record: dict[str, Any] | None = None,
        frames_fingerprint: dict[str, Any] | None = None,
    ) -> None:
        import h5py

        if n_frames < 1:
            raise ValueError(f"n_frames must be at least 1, got {n_frames}")
        self.path = Path(path)
        self._staged = StagedFile(self.path)  # refuses a path that cannot be written, before any work
        self.rig = rig
        self.n_frames = int(n_frames)
        height, width = rig.camera.image_shape
        nx, ny = rig.grid_shape
        try:
            # a chunk cache of a few chunks per dataset (tracks arrive in blocks that need not align with
            # them; a larger cache would keep every chunk of a long file)
            self._file = h5py.File(self._staged.path, "w", rdcc_nbytes=4 * 2**20, rdcc_nslots=1009)
            f = self._file
            f.attrs["format"] = LABELS_FORMAT
            f.attrs["format_version"] = LABELS_FORMAT_VERSION
            f.attrs["provenance"] = dumps_json(
                provenance_record if provenance_record is not None else provenance(), indent=None
            )
            f.attrs["method"] = method
            if fps is not None:
                f.attrs["fps"] = float(fps)
            if frames_fingerprint is not None:
                f.attrs["frames_fingerprint"] = dumps_json(frames_fingerprint, indent=None)
            f.create_group("rig").attrs["json"] = dumps_json(
                rig_to_dict(rig, provenance_record={}), indent=None
            )
            options = {"compression": "gzip", "compression_opts": 1}
            block = min(self._CHUNK_FRAMES, self.n_frames)
            for name, _, tail, dtype, fill in _TRACK_FIELDS:
                f.create_dataset(
                    name,
                    (self.n_frames, nx, ny, *tail),
                    dtype,
                    chunks=(block, nx, ny, *tail),
                    fillvalue=fill,
                    **options,
                )
            self._tracks = _TrackChunks(f, self.n_frames, block, (nx, ny))
            labels = f.create_dataset(
                "labels", (self.n_frames, height, width), np.uint8, chunks=(1, height, width), **options
            )
            for name in ("background", "glottis"):
                labels.attrs[name] = LABEL_CODES[name]
            # the masks' chunks are deflated on a thread pool and stored whole (see ._chunks) when h5py made
            # the layout asked for; otherwise h5py writes them
            self._labels_chunks = frame_chunk_shape(labels) == (height, width)
            f.create_dataset("glottal_area_px", (self.n_frames,), np.float64, fillvalue=np.nan)
            f.create_dataset("glottal_midline_px", (self.n_frames, 2, 2), np.float64, fillvalue=np.nan)
        except BaseException:
            self.abort()
            raise

    def segmentation(
        self, start: int, masks: np.ndarray, area_px: np.ndarray, midline_px: np.ndarray
    ) -> None:
        """Glottis masks (n, H, W) bool, area (n,) and midline (n, 2, 2) of frames ``start … start + n −
        1``."""
        end = start + len(masks)
        f = self._file
        glottis = np.uint8(LABEL_CODES["glottis"])
        shape = np.shape(masks)
        if (
            self._labels_chunks
            and len(shape) == 3
            and shape[1:] == self.rig.camera.image_shape
            and 0 <= start < end <= self.n_frames
        ):

            def code(
                k: int,
            ) -> np.ndarray:  # 0 / the glottis code, as uint8 (a bool frame is viewed, not converted)
                mask = np.asarray(masks[k])
                return (mask.view(np.uint8) if mask.dtype == np.bool_ else mask.astype(np.uint8)) * glottis

            write_frame_chunks(f["labels"], start, end - start, code, level=1)
        else:  # anything else as before (h5py's checks and errors)
            f["labels"][start:end] = np.asarray(masks, dtype=np.uint8) * glottis
        f["glottal_area_px"][start:end] = area_px
        f["glottal_midline_px"][start:end] = midline_px

    def tracks(self, start: int, tracks: Tracks) -> None:
        """Tracks of frames ``start … start + tracks.n_frames − 1``."""
        if tracks.grid_shape != self.rig.grid_shape:
            raise ValueError(
                f"tracks are for a {tracks.grid_shape} grid but the rig has {self.rig.grid_shape}"
            )
        self._tracks.add(int(start), tracks)

    def close(self, *, start_frame: int, roi_mask: np.ndarray, threshold: float, closed_frame: int,
              corrected_rig: Rig | None = None, lpu_correction_rad: tuple[float, float, float] | None = None,
              offset_confidence: float | None = None, offset_margin: float | None = None,
              shape_confidence: float | None = None, index_confidence: float | None = None) -> Path:
        """Write the video-wide fields and move the file into place; returns its path.

        ``offset_confidence`` / ``offset_margin`` / ``shape_confidence``: how sure the labeller was of the
        global grid offset, and of the 3-D points when offsets that give the same points could not be told
        apart (see :class:`vocalgrid.toolkit.labelling.Correspondence`), stored as root attributes when given;
        ``index_confidence`` the calibrated confidence of the grid index
        (:mod:`vocalgrid.toolkit.labelling.confidence`).

        ``corrected_rig``: the rig the points were triangulated with when the labeller corrected the given
        one (it replaces ``rig``; the correction, an LPU rotation vector in rad, goes to the attribute
        ``lpu_correction_rad``).
        """
        if self.finished:
            return self._finished_path()
        try:
            f = self._file
            if corrected_rig is not None:
                f["rig"].attrs["json"] = dumps_json(
                    rig_to_dict(corrected_rig, provenance_record={}), indent=None
                )
                f.attrs["lpu_correction_rad"] = np.asarray(
                    lpu_correction_rad if lpu_correction_rad is not None else (0.0, 0.0, 0.0), float
                )
            roi = np.asarray(roi_mask, dtype=bool)
            if roi.shape != self.rig.camera.image_shape:
                raise ValueError(
                    f"roi_mask is {roi.shape} but the rig's image is {self.rig.camera.image_shape}"
                )
            f.attrs["start_frame"] = int(start_frame)
            for name, value in (
                ("offset_confidence", offset_confidence),
                ("offset_margin", offset_margin),
                ("shape_confidence", shape_confidence),
                ("index_confidence", index_confidence),
            ):
                if value is not None:
                    f.attrs[name] = float(value)
            f.create_dataset("roi_mask", data=roi)
            f.attrs["glottis_threshold"] = float(threshold)
            f.attrs["closed_frame"] = int(closed_frame)
            self._tracks.finish()
        except BaseException:
            self.abort()
            raise
        return self._commit()

    def set_provenance(self, record: dict[str, Any]) -> None:
        """Replace the provenance given at creation (before :meth:`close`), for facts found while writing."""
        self._file.attrs["provenance"] = dumps_json(record, indent=None)

    def _close_on_exit(self) -> None:
        """A clean exit without :meth:`close`: the video-wide fields were never given, so nothing is
        written."""
        self.abort()
        raise ValueError(
            f"{self.path}: the labels writer was left without close(start_frame=..., roi_mask=..., ...): "
            "nothing was written"
        )


def read_labels(path: os.PathLike[str] | str) -> Labels:
    """Read and validate a labels file written by :func:`write_labels`.

    Parameters
    ----------
    path : str or os.PathLike
        Our HDF5 labels file (:func:`write_labels`, ``vocalgrid label ... --out labels.h5``).

    Returns
    -------
    Labels
        ``rig`` (with the labeller's LPU correction), ``tracks`` (``uv_px`` (F, X, Y, 2) px, ``xyz_mm``
        (F, X, Y, 3), camera frame, mm; NaN where none), the glottis ``segmentation``, ``method``, ``fps``
        (Hz or None), ``provenance`` and the grid index's confidences.

    Raises
    ------
    FileFormatError
        Naming the file and field for a missing, foreign, newer-major or inconsistent file.

    Examples
    --------
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> labelled = vg.label_video(video.frames, rig)
    >>> path = vg.write_labels("labels.h5", rig=rig, tracks=labelled.tracks,
    ...                        segmentation=labelled.segmentation, method="ours", fps=video.fps)
    >>> labels = vg.read_labels("labels.h5")
    >>> labels.tracks.uv_px.shape, labels.segmentation.masks.shape
    ((4, 18, 18, 2), (4, 512, 256))
    >>> bool(np.array_equal(labels.tracks.valid, labelled.tracks.valid))
    True
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise FileFormatError(path, None, f"not a readable HDF5 file: {error}") from None
    with handle as f:
        try:
            return _read_labels(path, f)
        except FileFormatError:
            raise
        except (OSError, RuntimeError, KeyError) as error:  # damaged metadata, e.g. a bad global heap
            raise damaged_file_error(path, error) from None
        except (TypeError, ValueError, AttributeError) as error:  # an object of an unexpected kind
            raise FileFormatError(
                path, None, f"unexpected content ({error}); is it a vocalgrid labels file?"
            ) from None


def _json_attr(path: Path, f: Any, name: str) -> Any:
    try:
        return json.loads(text_attr(f.attrs[name]))
    except (TypeError, ValueError, RecursionError) as error:
        raise FileFormatError(path, name, f"not JSON ({error})") from None


def _int_attr(path: Path, f: Any, name: str, default: int) -> int:
    if name not in f.attrs:
        return default
    value = number_attr(f.attrs[name])
    if value is None or not np.isfinite(value) or value != round(value) or value < 0:
        raise FileFormatError(path, name, f"must be a non-negative integer, got {text_attr(f.attrs[name])!r}")
    return int(value)


#: The per-frame datasets of a labels file.
_FRAME_DATASETS = (
    "beam_uv_px",
    "beam_xyz_mm",
    "beam_visible",
    "beam_residual_px",
    "beam_gap_mm",
    "labels",
    "glottal_area_px",
    "glottal_midline_px",
    "roi_mask",
)


@dataclass(frozen=True)
class LabelsHeader:
    """What a labels file says of itself, checked as :func:`read_labels` checks it, without its per-frame data
    (see the module docstring for the attributes)."""

    rig: Rig
    n_frames: int
    fps: float | None
    method: str
    provenance: dict[str, Any]
    start_frame: int
    closed_frame: int
    glottis_threshold: float
    offset_confidence: float
    offset_margin: float
    shape_confidence: float
    index_confidence: float
    lpu_correction_rad: tuple[float, float, float]
    frames_fingerprint: dict[str, Any] | None


def read_labels_header(path: Path, f: Any) -> LabelsHeader:
    """The header of an open labels file ``f`` (an ``h5py.File``): format, version, rig, every dataset there
    with the shape the rig and the frame count give, and the root attributes. Raises :class:`FileFormatError`
    naming the field.

    Parameters
    ----------
    path : pathlib.Path
        The file's path, for the error messages.
    f : h5py.File
        The labels file, open for reading.

    Returns
    -------
    LabelsHeader
        The rig, the frame count F (≥ 1), ``fps`` (Hz; ``None`` where the file states none), the method, the
        provenance, ``start_frame`` and ``closed_frame`` (0 where absent), the confidence numbers (NaN where
        absent), ``lpu_correction_rad`` (a rotation vector, rad; zeros where absent) and the video fingerprint
        (``None`` where absent).
    """
    import h5py

    fmt = text_attr(f.attrs.get("format"))
    if not isinstance(fmt, str) or fmt != LABELS_FORMAT:
        raise FileFormatError(
            path, "format", f"expected {LABELS_FORMAT!r}, got {fmt!r}: is it a vocalgrid labels file?"
        )
    parse_format_version(path, text_attr(f.attrs.get("format_version")), supported_major=1)
    if "rig" not in f or "json" not in f["rig"].attrs:
        raise FileFormatError(path, "rig", "missing")
    try:
        rig_document = json.loads(text_attr(f["rig"].attrs["json"]))
    except (TypeError, ValueError, RecursionError) as error:
        raise FileFormatError(path, "rig", f"not JSON ({error})") from None
    try:
        rig = rig_from_dict(rig_document, path)
    except FileFormatError as error:
        raise FileFormatError(path, f"rig.{error.field}" if error.field else "rig", error.reason) from None
    nx, ny = rig.grid_shape
    height, width = rig.camera.image_shape
    for name in _FRAME_DATASETS:
        if name not in f:
            raise FileFormatError(path, name, "missing")
        if not isinstance(f[name], h5py.Dataset):
            raise FileFormatError(path, name, "must be a dataset, got a group")
    n_frames = int(f["beam_visible"].shape[0]) if f["beam_visible"].ndim else 0
    shapes = {
        "beam_uv_px": (n_frames, nx, ny, 2),
        "beam_xyz_mm": (n_frames, nx, ny, 3),
        "beam_visible": (n_frames, nx, ny),
        "beam_residual_px": (n_frames, nx, ny),
        "beam_gap_mm": (n_frames, nx, ny),
        "labels": (n_frames, height, width),
        "glottal_area_px": (n_frames,),
        "glottal_midline_px": (n_frames, 2, 2),
        "roi_mask": (height, width),
    }
    for name, shape in shapes.items():
        if tuple(f[name].shape) != shape:
            raise FileFormatError(
                path,
                name,
                f"shape {tuple(f[name].shape)} disagrees with the rig (grid {nx}x{ny}, image "
                f"{height}x{width}) and {n_frames} frames: expected {shape}",
            )
    if n_frames < 1:
        raise FileFormatError(path, "beam_visible", "the labels file holds no frames")
    method = text_attr(f.attrs.get("method", ""))
    fps = None
    if "fps" in f.attrs:
        fps = number_attr(f.attrs["fps"])
        if fps is None or not np.isfinite(fps) or fps <= 0:
            raise FileFormatError(
                path,
                "fps",
                f"must be a positive frame rate (a number in Hz), got {text_attr(f.attrs['fps'])!r}",
            )
        fps = float(fps)
    record = _json_attr(path, f, "provenance") if "provenance" in f.attrs else {}
    numbers: dict[str, float] = {}
    for name in (
        "glottis_threshold",
        "offset_confidence",
        "offset_margin",
        "shape_confidence",
        "index_confidence",
    ):
        value = number_attr(f.attrs[name]) if name in f.attrs else float("nan")
        if value is None:
            raise FileFormatError(path, name, f"must be a number, got {text_attr(f.attrs[name])!r}")
        numbers[name] = float(value)
    return LabelsHeader(
        rig=rig,
        n_frames=n_frames,
        fps=fps,
        method=method if isinstance(method, str) else str(method),
        provenance=record if isinstance(record, dict) else {},
        start_frame=_int_attr(path, f, "start_frame", 0),
        closed_frame=_int_attr(path, f, "closed_frame", 0),
        **numbers,
        lpu_correction_rad=read_lpu_correction(path, f),
        frames_fingerprint=read_frames_fingerprint(path, f),
    )


def _read_labels(path: Path, f: Any) -> Labels:
    header = read_labels_header(path, f)
    data = {name: np.asarray(f[name]) for name in _FRAME_DATASETS}
    try:
        tracks = Tracks(
            uv_px=data["beam_uv_px"], xyz_mm=data["beam_xyz_mm"], valid=data["beam_visible"],
            residual_px=data["beam_residual_px"], gap_mm=data["beam_gap_mm"], start_frame=header.start_frame,
        )
        segmentation = GlottisSegmentation(
            masks=data["labels"] == LABEL_CODES["glottis"],
            roi_mask=data["roi_mask"],
            area_px=data["glottal_area_px"],
            midline_px=data["glottal_midline_px"],
            closed_frame=header.closed_frame,
            threshold=header.glottis_threshold,
        )
    except ValueError as error:
        raise FileFormatError(path, None, f"inconsistent contents: {error}") from None
    return Labels(
        rig=header.rig,
        tracks=tracks,
        segmentation=segmentation,
        method=header.method,
        fps=header.fps,
        provenance=header.provenance,
        offset_confidence=header.offset_confidence,
        offset_margin=header.offset_margin,
        lpu_correction_rad=header.lpu_correction_rad,
        shape_confidence=header.shape_confidence,
        index_confidence=header.index_confidence,
        frames_fingerprint=header.frames_fingerprint,
    )


def read_lpu_correction(path: Path, f: Any) -> tuple[float, float, float]:
    """The ``lpu_correction_rad`` attribute of an open labels file (zeros where it has none: no
    correction)."""
    turn = np.asarray(f.attrs.get("lpu_correction_rad", (0.0, 0.0, 0.0)), dtype=float).reshape(-1)
    if turn.shape != (3,) or not np.all(np.isfinite(turn)):
        raise FileFormatError(
            path, "lpu_correction_rad", f"must be 3 finite numbers (a rotation vector), got {turn.tolist()!r}"
        )
    return (float(turn[0]), float(turn[1]), float(turn[2]))


def read_frames_fingerprint(path: Path, f: Any) -> dict[str, Any] | None:
    """The ``frames_fingerprint`` attribute of an open labels file (None where it has none: a 1.0 file)."""
    from .fingerprint import parse_fingerprint

    if "frames_fingerprint" not in f.attrs:
        return None
    fingerprint = parse_fingerprint(_json_attr(path, f, "frames_fingerprint"))
    if fingerprint is None:
        raise FileFormatError(
            path, "frames_fingerprint", "not a video fingerprint (scheme, n_frames, frame_shape, sha256)"
        )
    return fingerprint


def hle_document(tracks: Tracks, segmentation: GlottisSegmentation, *, fps: float | None = None,
                 frames_fingerprint: dict[str, Any] | None = None) -> dict[str, Any]:
    """The HLE JSON document of estimated labels (the layout of :func:`.hle_export.hle_labels_document`).

    Parameters
    ----------
    tracks : Tracks
        The labelled dots: ``uv_px`` (F, X, Y, 2) px and ``xyz_mm`` (F, X, Y, 3) mm, camera frame, NaN where a
        beam has no dot.
    segmentation : GlottisSegmentation
        The glottis of the same F frames: ``masks`` (F, H, W) and ``midline_px`` (F, 2, 2).
    fps : float, optional
        Keyword-only: the recording rate (Hz), stored as ``RecordedFrameRateHz``; omitted when ``None``.
    frames_fingerprint : dict, optional
        Keyword-only: the video's fingerprint, stored under ``vocalgrid_frames_fingerprint``.

    Returns
    -------
    dict
        The document (see :func:`~vocalgrid.datasets.hle_export.hle_labels_document`).

    Raises
    ------
    ValueError
        ``tracks`` and ``segmentation`` have different frame counts.
    """
    if segmentation.n_frames != tracks.n_frames:
        raise ValueError(f"tracks have {tracks.n_frames} frames but the segmentation {segmentation.n_frames}")
    return hle_labels_document(
        tracks.uv_px,
        tracks.xyz_mm,
        segmentation.masks,
        fps=fps,
        midline_px=segmentation.midline_px,
        frames_fingerprint=frames_fingerprint,
    )


def write_hle_labels(
    path: os.PathLike[str] | str,
    tracks: Tracks,
    segmentation: GlottisSegmentation,
    *,
    fps: float | None = None,
    frames_fingerprint: dict[str, Any] | None = None,
) -> Path:
    """Write the HLE JSON layout atomically (NaN written as the ``NaN`` literal, like the HLE files); with the
    video's ``frames_fingerprint`` (:mod:`vocalgrid.datasets.fingerprint`) where given, as ``vocalgrid label``
    writes it.

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.json`` file.
    tracks : Tracks
        The labelled dots (see :func:`hle_document`).
    segmentation : GlottisSegmentation
        The glottis of the same frames.
    fps : float, optional
        Keyword-only: the recording rate (Hz), written as ``RecordedFrameRateHz``.
    frames_fingerprint : dict, optional
        Keyword-only: the video's fingerprint.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    return write_hle_json(
        path, hle_document(tracks, segmentation, fps=fps, frames_fingerprint=frames_fingerprint)
    )


def write_hle_labels_from_file(
    path: os.PathLike[str] | str,
    labels_path: os.PathLike[str] | str,
    *,
    fps: float | None = None,
    chunk_frames: int = 256,
    frames_fingerprint: dict[str, Any] | None = None,
) -> Path:
    """Write the HLE JSON layout of a labels file (ours, ``.h5``) a chunk of frames at a time, atomically.

    The same text as :func:`write_hle_labels` of the file's tracks and segmentation (``json.dump``'s
    formatting, NaN as the ``NaN`` literal), but memory stays bounded whatever the length: each key's
    per-frame lists are encoded and written chunk by chunk. ``frames_fingerprint`` (the video's,
    :mod:`vocalgrid.datasets.fingerprint`) is written under
    :data:`~vocalgrid.datasets.fingerprint.HLE_FINGERPRINT_KEY`, which HLE readers ignore and ``vocalgrid
    reconstruct`` checks; ``RecordedFrameRateHz`` stays the last key.

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.json`` file.
    labels_path : str or os.PathLike
        Our labels ``.h5``; its datasets are read as they are (not checked as :func:`read_labels` checks
        them).
    fps : float, optional
        Keyword-only: the recording rate (Hz), written as ``RecordedFrameRateHz``; the file's own ``fps``
        attribute is not read, so pass it to keep it.
    chunk_frames : int
        Keyword-only: frames encoded at a time (≥ 1).
    frames_fingerprint : dict, optional
        Keyword-only: the video's fingerprint.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    from .fingerprint import HLE_FINGERPRINT_KEY

    import h5py
    from vocalgrid.toolkit.segmentation.outline import glottis_outline_and_midline

    with h5py.File(labels_path, "r") as f, atomic_write(path) as handle:
        n_frames = int(f["beam_uv_px"].shape[0])
        glottis = np.uint8(LABEL_CODES["glottis"])

        def frames_of(encode: Any) -> None:
            for a in range(0, n_frames, chunk_frames):
                b = min(a + chunk_frames, n_frames)
                pieces = encode(a, b)
                handle.write(
                    ("" if a == 0 else ", ") + ", ".join(json.dumps(item, allow_nan=True) for item in pieces)
                )

        def key(name: str, encode: Any, first: bool = False) -> None:
            handle.write(("{" if first else ", ") + json.dumps(name) + ": [")
            frames_of(encode)
            handle.write("]")

        key("2DPoints", lambda a, b: np.asarray(f["beam_uv_px"][a:b], dtype=float).tolist(), first=True)
        key(
            "3DPoints",
            lambda a, b: np.asarray(f["beam_xyz_mm"][a:b], dtype=float).reshape(b - a, -1, 3).tolist(),
        )
        key(
            "GlottalSegmentation",
            lambda a, b: [glottis_outline_and_midline(m == glottis)[0].tolist() for m in f["labels"][a:b]],
        )
        key("GlottalMidline", lambda a, b: np.asarray(f["glottal_midline_px"][a:b], dtype=float).tolist())
        handle.write(', "Offset": [0, 0]')
        if frames_fingerprint is not None:
            handle.write(f", {json.dumps(HLE_FINGERPRINT_KEY)}: {json.dumps(frames_fingerprint)}")
        if fps is not None:
            handle.write(f', "RecordedFrameRateHz": {json.dumps(float(fps))}')
        handle.write("}")
    return Path(path)
