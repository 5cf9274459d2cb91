"""Sequence HDF5 files: one video with its rig and (for simulated videos) complete ground truth.

Layout (``docs/format.md`` has the table)::

    /                      attrs: format, format_version, provenance (JSON), spec (JSON, optional)
    frames                 (F, H, W) uint8, one chunk per frame, gzip; attrs: fps
    rig                    attrs: json (our rig JSON document)
    gt/beam_uv_px          (F, X, Y, 2) float64, distorted pixel of each beam's dot; NaN where not visible
    gt/beam_xyz_mm         (F, X, Y, 3) float64, first surface hit, camera frame; NaN on a miss
    gt/beam_visible        (F, X, Y) bool: hit, not occluded, inside image and field of view
    gt/beam_label          (F, X, Y) uint8 label code of the surface each beam hits (0 = miss); optional
    gt/depth_mm            (F, H, W) float32 z-depth; NaN on background
    gt/labels              (F, H, W) uint8; attrs: one per code name (LABEL_CODES)
    gt/surface/<name>/vertices  (F, V, 3) float32 mm, camera frame; <name>/faces (T, 3) int32
    gt/glottal_area_px     (F,) float64;  gt/glottal_area_mm2  (F,) float64
    gt/rig                 optional (1.2): attrs json (the TRUE rig, when the video was made through a rig
    that
                           differs from the published ``rig``), perturbation (JSON, how it differs)

Files are written into a hidden staging folder beside the target (``.vocalgrid-tmp-*``, see
``files.StagedFile``) and renamed when complete, so an interrupted run leaves no file under the final name
and nothing that a ``*.h5`` glob would pick up; the next write into the folder removes what a killed run left.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.geometry import Rig, RigPerturbation

from ._chunks import frame_chunk_shape, read_frame_chunks
from .files import (
    FileFormatError,
    StagedFile,
    StagedWriter,
    damaged_file_error,
    dumps_json,
    number_attr,
    parse_format_version,
    provenance,
    text_attr,
)
from .rig_files import rig_from_dict, rig_to_dict

__all__ = [
    "SEQUENCE_FORMAT",
    "SEQUENCE_FORMAT_VERSION",
    "LABEL_CODES",
    "FrameTruth",
    "Sequence",
    "SequenceWriter",
    "SequenceFile",
    "write_sequence",
    "read_sequence",
    "validate_sequence",
]

SEQUENCE_FORMAT = "vocalgrid.sequence"
SEQUENCE_FORMAT_VERSION = "1.2.0"

#: Label codes of ``gt/labels`` (stable: new codes may be added, existing ones never change).
LABEL_CODES: dict[str, int] = {"background": 0, "glottis": 1, "left_fold": 2, "right_fold": 3, "tissue": 4}

_GZIP_LEVEL = 1

#: Sane range of a sequence's frame count: 10⁶ frames is 250 s at 4000 fps (131 GB of 256 × 512 frames).
MAX_FRAMES = 1_000_000


@dataclass
class FrameTruth:
    """Ground truth of one frame (shapes for an X × Y grid and an H × W image)."""

    beam_uv_px: np.ndarray  # (X, Y, 2)
    beam_xyz_mm: np.ndarray  # (X, Y, 3)
    beam_visible: np.ndarray  # (X, Y) bool
    depth_mm: np.ndarray  # (H, W) float
    labels: np.ndarray  # (H, W) uint8
    surfaces_mm: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (V, 3)
    beam_label: np.ndarray | None = None  # (X, Y) uint8 label code of the surface hit, 0 on a miss
    glottal_area_px: float = float("nan")
    glottal_area_mm2: float = float("nan")


@dataclass
class Sequence:
    """A whole sequence in memory. ``gt`` holds arrays named as in the file without the ``gt/`` prefix
    (``beam_uv_px``, ..., ``surface/left/vertices``, ``surface/left/faces``); empty for real videos.

    ``rig`` is the published rig (what a user of the recording has); ``true_rig`` the rig the video was
    really made through when it differs (a simulated moved rig, ``gt/rig``), with ``rig_perturbation`` the
    change (:class:`~vocalgrid.toolkit.geometry.RigPerturbation`) when known; ``None``: ``rig`` is the truth.
    """

    frames: np.ndarray
    fps: float
    rig: Rig
    gt: dict[str, np.ndarray] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    spec: dict[str, Any] | None = None
    true_rig: Rig | None = None
    rig_perturbation: RigPerturbation | None = None

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])


def _h5py():
    try:
        import h5py
    except ImportError as error:  # pragma: no cover - a declared dependency
        raise ImportError("reading or writing sequence files needs h5py: pip install h5py") from error
    return h5py


class SequenceWriter(StagedWriter):
    """Write a sequence frame by frame into a temporary file, renamed to ``path`` on :meth:`close`.

    Parameters
    ----------
    path : path
        Final file name (``.h5``).
    rig : Rig
        The rig of the recording (stored as our rig JSON).
    n_frames : int
        Number of frames F (datasets are pre-allocated).
    fps : float
        Frame rate (Hz).
    with_truth : bool
        Allocate the ``gt/`` datasets; then every frame needs a :class:`FrameTruth`.
    surface_faces : mapping of name to (T, 3) int array
        Faces of the true surfaces (vertices come per frame), e.g. ``{"left": ..., "right": ...}``.
    provenance_record, spec : dict, optional
        Stored as JSON attributes.
    true_rig : Rig, optional
        The rig the video was really made through, when it differs from the published ``rig`` (a moved
        rig); stored as ``gt/rig``, so only with ``with_truth``. Same grid and image size as ``rig``.
    rig_perturbation : RigPerturbation, optional
        How ``true_rig`` differs from ``rig`` (stored beside it); ``true_rig`` defaults to
        ``rig_perturbation.apply(rig)``.

    Use as a context manager (:class:`~vocalgrid.datasets.files.StagedWriter`): leaving it by an exception
    removes the temporary file and writes nothing; leaving it cleanly closes it (:meth:`close`).
    """

    def __init__(
        self,
        path: os.PathLike[str] | str,
        *,
        rig: Rig,
        n_frames: int,
        fps: float,
        with_truth: bool = False,
        surface_faces: Mapping[str, np.ndarray] | None = None,
        provenance_record: dict[str, Any] | None = None,
        spec: dict[str, Any] | None = None,
        true_rig: Rig | None = None,
        rig_perturbation: RigPerturbation | None = None,
    ) -> None:
        h5py = _h5py()
        if not 1 <= n_frames <= MAX_FRAMES:
            raise ValueError(
                f"n_frames = {n_frames} is outside the sane range 1 … {MAX_FRAMES} frames of a sequence file"
            )
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        self._true_rig = _check_true_rig(rig, true_rig, rig_perturbation, with_truth)
        self._rig_perturbation = rig_perturbation
        self.path = Path(path)
        self._staged = StagedFile(self.path)  # refuses a path that cannot be written, before any work
        self._tmp = self._staged.path
        self._written = np.zeros(n_frames, bool)
        self._with_truth = with_truth
        try:
            self._file = h5py.File(self._tmp, "w")
            self._create_layout(rig, n_frames, fps, with_truth, surface_faces, provenance_record, spec)
        except BaseException:
            self.abort()
            raise

    def _create_layout(
        self,
        rig: Rig,
        n_frames: int,
        fps: float,
        with_truth: bool,
        surface_faces: Mapping[str, np.ndarray] | None,
        provenance_record: dict[str, Any] | None,
        spec: dict[str, Any] | None,
    ) -> None:
        height, width = rig.camera.image_shape
        nx, ny = rig.grid_shape
        f = self._file
        f.attrs["format"] = SEQUENCE_FORMAT
        f.attrs["format_version"] = SEQUENCE_FORMAT_VERSION
        f.attrs["provenance"] = dumps_json(
            provenance_record if provenance_record is not None else provenance(), indent=None
        )
        if spec is not None:
            f.attrs["spec"] = dumps_json(spec, indent=None)
        f.create_group("rig").attrs["json"] = dumps_json(rig_to_dict(rig, provenance_record={}), indent=None)
        frames = f.create_dataset(
            "frames", (n_frames, height, width), np.uint8, chunks=(1, height, width), compression="gzip",
            compression_opts=_GZIP_LEVEL,
        )
        frames.attrs["fps"] = float(fps)
        self._surface_names: tuple[str, ...] = ()
        if with_truth:
            gt = f.create_group("gt")

            def per_frame(name: str, shape: tuple[int, ...], dtype: Any, **options: Any) -> Any:
                # one chunk per frame: frames are written one at a time, never re-compressed
                return gt.create_dataset(
                    name,
                    (n_frames, *shape),
                    dtype,
                    chunks=(1, *shape),
                    compression="gzip",
                    compression_opts=_GZIP_LEVEL,
                    shuffle=np.dtype(dtype).itemsize > 1,
                    **options,
                )

            per_frame("beam_uv_px", (nx, ny, 2), np.float64, fillvalue=np.nan)
            per_frame("beam_xyz_mm", (nx, ny, 3), np.float64, fillvalue=np.nan)
            per_frame("beam_visible", (nx, ny), bool)
            per_frame("beam_label", (nx, ny), np.uint8)
            per_frame("depth_mm", (height, width), np.float32, fillvalue=np.nan)
            labels = per_frame("labels", (height, width), np.uint8)
            for name, code in LABEL_CODES.items():
                labels.attrs[name] = code
            gt.create_dataset("glottal_area_px", (n_frames,), np.float64, fillvalue=np.nan)
            gt.create_dataset("glottal_area_mm2", (n_frames,), np.float64, fillvalue=np.nan)
            for name, faces in (surface_faces or {}).items():
                faces = np.asarray(faces, dtype=np.int32)
                gt.create_dataset(f"surface/{name}/faces", data=faces)
                n_vertices = int(faces.max()) + 1 if faces.size else 0
                per_frame(f"surface/{name}/vertices", (n_vertices, 3), np.float32, fillvalue=np.nan)
            self._surface_names = tuple(surface_faces or {})
            if self._true_rig is not None:
                group = gt.create_group("rig")
                group.attrs["json"] = dumps_json(
                    rig_to_dict(self._true_rig, provenance_record={}), indent=None
                )
                if self._rig_perturbation is not None:
                    group.attrs["perturbation"] = dumps_json(self._rig_perturbation.to_dict(), indent=None)

    def write_frame(self, index: int, frame: np.ndarray, truth: FrameTruth | None = None) -> None:
        """Store frame ``index`` (H, W) uint8 and, for a ground-truth file, its :class:`FrameTruth`."""
        frames = self._file["frames"]
        if not 0 <= index < frames.shape[0]:
            raise ValueError(f"frame index {index} outside 0..{frames.shape[0] - 1}")
        frame = np.asarray(frame)
        if frame.shape != frames.shape[1:] or frame.dtype != np.uint8:
            raise ValueError(
                f"frame must be uint8 with shape {frames.shape[1:]}, got {frame.dtype} {frame.shape}"
            )
        if self._with_truth != (truth is not None):
            raise ValueError(
                "this file holds ground truth: give a FrameTruth"
                if self._with_truth
                else "this file holds no ground truth"
            )
        frames[index] = frame
        if truth is not None:
            gt = self._file["gt"]
            for name in ("beam_uv_px", "beam_xyz_mm", "beam_visible", "depth_mm", "labels"):
                value = np.asarray(getattr(truth, name))
                if value.shape != gt[name].shape[1:]:
                    raise ValueError(
                        f"FrameTruth.{name} must have shape {gt[name].shape[1:]}, got {value.shape}"
                    )
                gt[name][index] = value
            if truth.beam_label is not None:
                gt["beam_label"][index] = truth.beam_label
            gt["glottal_area_px"][index] = truth.glottal_area_px
            gt["glottal_area_mm2"][index] = truth.glottal_area_mm2
            if set(truth.surfaces_mm) != set(self._surface_names):
                raise ValueError(
                    f"FrameTruth.surfaces_mm must hold {sorted(self._surface_names)}, got "
                    f"{sorted(truth.surfaces_mm)}"
                )
            for name, vertices in truth.surfaces_mm.items():
                gt[f"surface/{name}/vertices"][index] = vertices
        self._written[index] = True

    def set_provenance(self, record: dict[str, Any]) -> None:
        """Replace the provenance record (e.g. to add what was only known after the first frame)."""
        self._file.attrs["provenance"] = dumps_json(record, indent=None)

    def close(self) -> Path:
        """Finish: every frame must have been written; the file then appears under its final name."""
        if self.finished:
            return self._finished_path()
        missing = np.flatnonzero(~self._written)
        if missing.size:
            self.abort()
            raise ValueError(
                f"{self.path}: frames {missing[:5].tolist()}{'...' if missing.size > 5 else ''} were never "
                "written"
            )
        return self._commit()


def write_sequence(path: os.PathLike[str] | str, sequence: Sequence) -> Path:
    """Write a whole in-memory :class:`Sequence` (atomically).

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.h5`` file.
    sequence : Sequence
        Frames (F, H, W) uint8, fps (Hz), rig and, when ``gt`` is not empty, every per-frame truth array
        (``beam_uv_px`` (F, X, Y, 2) px, ``beam_xyz_mm`` (F, X, Y, 3) mm camera frame, ``beam_visible``,
        ``depth_mm``, ``labels``, ``glottal_area_px``, ``glottal_area_mm2``, optionally ``beam_label`` and
        ``surface/<name>/vertices`` with ``surface/<name>/faces``).

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    gt = sequence.gt
    faces = {
        name.split("/")[1]: gt[name] for name in gt if name.startswith("surface/") and name.endswith("/faces")
    }
    with SequenceWriter(
        path, rig=sequence.rig, n_frames=sequence.n_frames, fps=sequence.fps, with_truth=bool(gt),
        surface_faces=faces, provenance_record=sequence.provenance or None, spec=sequence.spec,
        true_rig=sequence.true_rig, rig_perturbation=sequence.rig_perturbation,
    ) as writer:
        for i in range(sequence.n_frames):
            truth = None
            if gt:
                truth = FrameTruth(
                    beam_uv_px=gt["beam_uv_px"][i],
                    beam_xyz_mm=gt["beam_xyz_mm"][i],
                    beam_visible=gt["beam_visible"][i],
                    depth_mm=gt["depth_mm"][i],
                    labels=gt["labels"][i],
                    beam_label=gt["beam_label"][i] if "beam_label" in gt else None,
                    surfaces_mm={name: gt[f"surface/{name}/vertices"][i] for name in faces},
                    glottal_area_px=float(gt["glottal_area_px"][i]),
                    glottal_area_mm2=float(gt["glottal_area_mm2"][i]),
                )
            writer.write_frame(i, sequence.frames[i], truth)
    return Path(path)


# ------------------------------------------------------------------------------------------- reading


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class SequenceFile:
    """An open, validated sequence file; frames and truth are read on demand.

    Attributes read on open: ``rig`` (the published rig, what a user of the recording has), ``true_rig`` and
    ``rig_perturbation`` (``gt/rig`` of a moved-rig video, see :class:`Sequence`; ``None`` without one),
    ``fps``, ``n_frames``, ``provenance``, ``spec``.

    >>> with SequenceFile("clip.h5") as seq:          # doctest: +SKIP
    ...     first = seq.frame(0); uv = seq.truth("beam_uv_px")[0]
    """

    def __init__(self, path: os.PathLike[str] | str) -> None:
        h5py = _h5py()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileFormatError(self.path, None, "no such file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as error:
            raise FileFormatError(
                self.path, None, f"not a readable HDF5 file (truncated or corrupt?): {error}"
            ) from None
        try:
            self._check_header()
        except FileFormatError:
            self._file.close()
            raise
        except (OSError, RuntimeError, KeyError) as error:  # damaged metadata, e.g. a bad global heap
            self._file.close()
            raise damaged_file_error(self.path, error) from None
        except (
            TypeError,
            ValueError,
            AttributeError,
        ) as error:  # an object of an unexpected kind that a check missed
            self._file.close()
            raise FileFormatError(
                self.path, None, f"unexpected content ({error}); is it a vocalgrid sequence file?"
            ) from None
        except BaseException:
            self._file.close()
            raise

    def _error(self, field_name: str | None, message: str) -> FileFormatError:
        return FileFormatError(self.path, field_name, message)

    def _check_header(self) -> None:
        f = self._file
        fmt = text_attr(f.attrs.get("format"))
        if not isinstance(fmt, str) or fmt != SEQUENCE_FORMAT:
            raise self._error("format", f"expected {SEQUENCE_FORMAT!r}, got {_short(fmt)}")
        parse_format_version(self.path, text_attr(f.attrs.get("format_version")), supported_major=1)
        if "frames" not in f:
            raise self._error("frames", "missing")
        frames = f["frames"]
        if not isinstance(frames, _h5py().Dataset):
            raise self._error("frames", "must be a dataset (F, H, W) uint8, got a group")
        if frames.ndim != 3 or frames.dtype != np.uint8:
            raise self._error("frames", f"must be (F, H, W) uint8, got {frames.dtype} {frames.shape}")
        raw_fps = frames.attrs.get("fps")
        fps = number_attr(raw_fps)
        if fps is None or not np.isfinite(fps) or fps <= 0:
            raise self._error(
                "frames.attrs.fps",
                f"must be a positive frame rate (a number in Hz), got {_short(text_attr(raw_fps))}",
            )
        if "rig" not in f or "json" not in f["rig"].attrs:
            raise self._error("rig", "missing (the rig JSON attribute rig.attrs['json'])")
        try:
            rig_document = json.loads(text_attr(f["rig"].attrs["json"]))
        except (TypeError, ValueError, RecursionError) as error:
            raise self._error("rig", f"not JSON ({error})") from None
        try:
            self.rig = rig_from_dict(rig_document, self.path)
        except FileFormatError as error:
            raise self._error(f"rig.{error.field}" if error.field else "rig", error.reason) from None
        if self.rig.camera.image_shape != frames.shape[1:]:
            raise self._error(
                "frames",
                f"frame size {frames.shape[1:]} (H, W) differs from the rig's camera "
                f"{self.rig.camera.image_shape}",
            )
        self.true_rig, self.rig_perturbation = self._read_true_rig()
        self.fps = float(fps)
        self.n_frames = int(frames.shape[0])
        self._frame_chunks = frame_chunk_shape(frames)  # (H, W) when ._chunks can decode the frames itself
        self.provenance = self._json_attr("provenance") or {}
        self.spec = self._json_attr("spec")
        if "gt" in f:
            self._check_truth_shapes()

    def _read_true_rig(self) -> tuple[Rig | None, RigPerturbation | None]:
        """``gt/rig`` (format 1.2): the true rig and its perturbation, or ``(None, None)`` without one."""
        gt = self._file.get("gt")
        if gt is None or "rig" not in gt:
            return None, None
        group = gt["rig"]
        if not isinstance(group, _h5py().Group) or "json" not in group.attrs:
            raise self._error("gt/rig", "must be a group with the true rig's JSON in its attribute 'json'")
        try:
            document = json.loads(text_attr(group.attrs["json"]))
        except (TypeError, ValueError, RecursionError) as error:
            raise self._error("gt/rig", f"not JSON ({error})") from None
        try:
            true_rig = rig_from_dict(document, self.path)
        except FileFormatError as error:
            raise self._error(f"gt/rig.{error.field}" if error.field else "gt/rig", error.reason) from None
        for what, mine, published in (
            ("grid", true_rig.grid_shape, self.rig.grid_shape),
            ("image size (H, W)", true_rig.camera.image_shape, self.rig.camera.image_shape),
        ):
            if mine != published:
                raise self._error("gt/rig", f"its {what} {mine} differs from the rig's {published}")
        perturbation = None
        if "perturbation" in group.attrs:
            try:
                perturbation = RigPerturbation.from_dict(json.loads(text_attr(group.attrs["perturbation"])))
            except (TypeError, ValueError, RecursionError) as error:
                raise self._error("gt/rig.attrs.perturbation", f"not a rig perturbation ({error})") from None
        return true_rig, perturbation

    def _json_attr(self, name: str) -> Any:
        if name not in self._file.attrs:
            return None
        try:
            return json.loads(text_attr(self._file.attrs[name]))
        except (TypeError, ValueError, RecursionError):
            raise self._error(name, "not JSON") from None

    def _check_truth_shapes(self) -> None:
        gt = self._file["gt"]
        F, (H, W), (X, Y) = self.n_frames, self.rig.camera.image_shape, self.rig.grid_shape
        expected = {
            "beam_uv_px": ((F, X, Y, 2), "f"),
            "beam_xyz_mm": ((F, X, Y, 3), "f"),
            "beam_visible": ((F, X, Y), "b"),
            "depth_mm": ((F, H, W), "f"),
            "labels": ((F, H, W), "u"),
            "glottal_area_px": ((F,), "f"),
            "glottal_area_mm2": ((F,), "f"),
        }
        for name, (shape, kind) in expected.items():
            if name not in gt:
                raise self._error(f"gt/{name}", "missing")
            if gt[name].shape != shape or gt[name].dtype.kind != kind:
                raise self._error(
                    f"gt/{name}",
                    f"must have shape {shape} and kind {kind!r}, got {gt[name].shape} {gt[name].dtype}",
                )
        for name in self.surface_names():
            group = gt[f"surface/{name}"]
            if "faces" not in group or "vertices" not in group:
                raise self._error(f"gt/surface/{name}", "needs 'faces' and 'vertices'")
            faces, vertices = group["faces"], group["vertices"]
            if (
                faces.ndim != 2
                or faces.shape[1] != 3
                or vertices.ndim != 3
                or vertices.shape[0] != F
                or vertices.shape[2] != 3
            ):
                raise self._error(
                    f"gt/surface/{name}",
                    f"faces must be (T, 3) and vertices (F, V, 3), got {faces.shape}, {vertices.shape}",
                )

    # -------------------------------------------------------------- access

    @property
    def has_truth(self) -> bool:
        try:
            return "gt" in self._file
        except (OSError, RuntimeError, KeyError) as error:
            raise damaged_file_error(self.path, error, "gt") from None

    def has(self, name: str) -> bool:
        """Whether the ground truth holds ``gt/<name>`` (optional fields such as ``beam_label``)."""
        try:
            return self.has_truth and name in self._file["gt"]
        except (OSError, RuntimeError, KeyError) as error:
            raise damaged_file_error(self.path, error, f"gt/{name}") from None

    def surface_names(self) -> list[str]:
        try:
            gt = self._file.get("gt")
            return sorted(gt["surface"]) if gt is not None and "surface" in gt else []
        except (OSError, RuntimeError, KeyError) as error:
            raise damaged_file_error(self.path, error, "gt/surface") from None

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W) uint8."""
        return self._read("frames", index)

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop`` as (F', H, W) uint8."""
        return self._read("frames", slice(start, stop))

    def iter_frames(self) -> Iterator[np.ndarray]:
        for i in range(self.n_frames):
            yield self.frame(i)

    def truth(self, name: str, index: int | slice = slice(None)) -> np.ndarray:
        """Ground-truth array ``gt/<name>`` (e.g. ``"beam_uv_px"``, ``"surface/left/vertices"``)."""
        if not self.has_truth:
            raise self._error("gt", "this sequence holds no ground truth (a real recording?)")
        if not self.has(name):
            raise self._error(f"gt/{name}", "missing")
        return self._read(f"gt/{name}", index)

    def _read(self, name: str, index: int | slice) -> np.ndarray:
        try:
            if name == "frames":
                fast = self._read_frame_chunks(index)
                if fast is not None:
                    return fast
            return np.asarray(self._file[name][index])
        except (OSError, RuntimeError, KeyError) as error:  # a truncated or damaged chunk
            raise damaged_file_error(self.path, error, name) from None

    def _read_frame_chunks(self, index: int | slice) -> np.ndarray | None:
        """Whole frames decoded by :mod:`._chunks` (the deflate work on its thread pool, free of the GIL) when
        ``frames`` has the layout the writer gives it and ``index`` is a frame or a non-empty range of them;
        ``None`` (read with h5py) otherwise. Equal to h5py's read; frames stored any other way and damaged
        chunks are read by h5py, so their fill values and errors are h5py's."""
        shape = self._frame_chunks
        if shape is None:
            return None
        ds, n = self._file["frames"], self.n_frames
        if isinstance(index, slice):
            try:
                start, stop, step = index.indices(n)
            except TypeError:
                return None
            if step != 1 or stop <= start:
                return None
            return read_frame_chunks(ds, start, stop, shape)
        if (
            isinstance(index, (int, np.integer))
            and not isinstance(index, (bool, np.bool_))
            and -n <= index < n
        ):
            return read_frame_chunks(ds, int(index) % n, int(index) % n + 1, shape)[0]
        return None

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> SequenceFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_sequence(path: os.PathLike[str] | str) -> Sequence:
    """Read a whole sequence file into memory (validated).

    Parameters
    ----------
    path : str or os.PathLike
        A sequence file (``.h5``: :func:`write_sequence`, :func:`vocalgrid.simulate`, ``vocalgrid simulate``).

    Returns
    -------
    Sequence
        ``frames`` (F, H, W) uint8, ``fps`` (Hz), ``rig``, the ground truth ``gt`` (name → array; empty for a
        file without truth), ``provenance`` and the ``spec`` it was rendered from.

    Raises
    ------
    FileFormatError
        Naming the file and field for a missing, foreign or inconsistent file.

    Examples
    --------
    >>> from vocalgrid.datasets import write_sequence
    >>> rig = vg.load_rig("hle")
    >>> frames = np.zeros((2, 512, 256), np.uint8)
    >>> _ = write_sequence("video.h5", vg.Sequence(frames=frames, fps=4000.0, rig=rig))
    >>> seq = vg.read_sequence("video.h5")
    >>> seq.frames.shape, seq.fps, seq.rig.grid_shape, seq.gt
    ((2, 512, 256), 4000.0, (18, 18), {})
    """
    with SequenceFile(path) as seq:
        gt: dict[str, np.ndarray] = {}
        if seq.has_truth:
            for name in (
                "beam_uv_px",
                "beam_xyz_mm",
                "beam_visible",
                "depth_mm",
                "labels",
                "glottal_area_px",
                "glottal_area_mm2",
            ):
                gt[name] = seq.truth(name)
            if seq.has("beam_label"):
                gt["beam_label"] = seq.truth("beam_label")
            for name in seq.surface_names():
                gt[f"surface/{name}/vertices"] = seq.truth(f"surface/{name}/vertices")
                gt[f"surface/{name}/faces"] = seq.truth(f"surface/{name}/faces")
        return Sequence(
            frames=seq.frames(),
            fps=seq.fps,
            rig=seq.rig,
            gt=gt,
            provenance=seq.provenance,
            spec=seq.spec,
            true_rig=seq.true_rig,
            rig_perturbation=seq.rig_perturbation,
        )


def validate_sequence(path: os.PathLike[str] | str) -> list[str]:
    """All problems found in a sequence file (empty list = valid): schema, shapes, NaN rules, versions.

    NaN rules: a visible beam has a finite pixel and 3-D hit, and its pixel is inside the image; a beam that
    is not visible has a NaN pixel; every surface vertex is finite; labels use known codes.

    Parameters
    ----------
    path : str or os.PathLike
        The sequence ``.h5`` file.

    Returns
    -------
    list of str
        One message per problem, each starting with the file's path: a file that cannot be opened or read
        (damaged chunks included: every frame is read), a broken NaN rule, unknown label codes, a ``gt/rig``
        that is not the published rig moved by the stored perturbation, or surface faces indexing outside
        their vertices. Never raises for a bad file.
    """
    try:
        seq = SequenceFile(path)
    except FileFormatError as error:
        return [str(error)]
    problems: list[str] = []
    with seq:
        try:
            frames_ok = seq.frames()  # reads every chunk: damage shows here
            del frames_ok
            if seq.has_truth:
                visible = seq.truth("beam_visible")
                uv = seq.truth("beam_uv_px")
                xyz = seq.truth("beam_xyz_mm")
                finite_uv = np.all(np.isfinite(uv), axis=-1)
                if np.any(visible & ~finite_uv):
                    problems.append(
                        f"{seq.path}: gt/beam_uv_px: {int(np.sum(visible & ~finite_uv))} visible beams have "
                        "no pixel"
                    )
                if np.any(visible & ~np.all(np.isfinite(xyz), axis=-1)):
                    problems.append(f"{seq.path}: gt/beam_xyz_mm: visible beams without a 3-D hit")
                if np.any(~visible & finite_uv):
                    problems.append(
                        f"{seq.path}: gt/beam_uv_px: {int(np.sum(~visible & finite_uv))} beams that are not "
                        "visible have a pixel (must be NaN)"
                    )
                inside = seq.rig.camera.contains(uv)
                if np.any(visible & ~inside):
                    problems.append(f"{seq.path}: gt/beam_uv_px: visible beams outside the image")
                labels = seq.truth("labels")
                unknown = np.setdiff1d(np.unique(labels), list(LABEL_CODES.values()))
                if unknown.size:
                    problems.append(f"{seq.path}: gt/labels: unknown codes {unknown.tolist()}")
                problems.extend(_true_rig_problems(seq))
                for name in seq.surface_names():
                    vertices = seq.truth(f"surface/{name}/vertices")
                    faces = seq.truth(f"surface/{name}/faces")
                    if not np.all(np.isfinite(vertices)):
                        problems.append(
                            f"{seq.path}: gt/surface/{name}/vertices: NaN vertices (frames never written?)"
                        )
                    if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[1]):
                        problems.append(
                            f"{seq.path}: gt/surface/{name}/faces: indices outside the vertex array"
                        )
        except FileFormatError as error:
            problems.append(str(error))
        except (OSError, RuntimeError, KeyError) as error:  # damage the accessors did not catch
            problems.append(str(damaged_file_error(seq.path, error)))
        except (TypeError, ValueError, AttributeError) as error:
            problems.append(f"{seq.path}: unexpected content ({error})")
    return problems


def _check_true_rig(
    rig: Rig, true_rig: Rig | None, perturbation: RigPerturbation | None, with_truth: bool
) -> Rig | None:
    """The true rig a writer stores (``perturbation.apply(rig)`` by default), checked against ``rig``."""
    if perturbation is not None and not isinstance(perturbation, RigPerturbation):
        raise ValueError(f"rig_perturbation must be a RigPerturbation, got {type(perturbation).__name__}")
    if true_rig is None and perturbation is not None:
        true_rig = perturbation.apply(rig)
    if true_rig is None:
        return None
    if not with_truth:
        raise ValueError(
            "a true rig is ground truth (gt/rig): write it into a file with truth (with_truth=True)"
        )
    if true_rig.grid_shape != rig.grid_shape or true_rig.camera.image_shape != rig.camera.image_shape:
        raise ValueError(
            f"the true rig's grid {true_rig.grid_shape} and image {true_rig.camera.image_shape} must equal "
            f"the rig's {rig.grid_shape} and {rig.camera.image_shape}"
        )
    return true_rig


#: How far (mm, and unit-vector components) a stored true rig may lie from its perturbation applied to the
#: rig.
_TRUE_RIG_TOLERANCE = 1e-6


def _true_rig_problems(seq: SequenceFile) -> list[str]:
    """Whether ``gt/rig`` is the published rig moved by its stored perturbation."""
    if seq.true_rig is None or seq.rig_perturbation is None:
        return []
    try:
        expected = seq.rig_perturbation.apply(seq.rig)
    except ValueError as error:
        return [f"{seq.path}: gt/rig: its perturbation cannot be applied to the rig ({error})"]
    camera, stored = expected.camera, seq.true_rig.camera
    intrinsics = [camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, *camera.distortion]
    stored_intrinsics = [stored.fx_px, stored.fy_px, stored.cx_px, stored.cy_px, *stored.distortion]
    (origins, directions), (true_origins, true_directions) = expected.beams(), seq.true_rig.beams()
    if (camera.distortion_model != stored.distortion_model
            or not np.allclose(intrinsics, stored_intrinsics, rtol=0, atol=_TRUE_RIG_TOLERANCE)
            or not np.allclose(origins, true_origins, rtol=0, atol=_TRUE_RIG_TOLERANCE)
            or not np.allclose(directions, true_directions, rtol=0, atol=_TRUE_RIG_TOLERANCE)):
        return [f"{seq.path}: gt/rig: the true rig is not the rig moved by gt/rig's perturbation "
                f"({seq.rig_perturbation.describe()})"]
    return []
