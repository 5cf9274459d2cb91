"""Review and correct a labels file against its video: the model behind ``vocalgrid review``.

A :class:`ReviewSession` opens a labels file (our HDF5 layout, :mod:`vocalgrid.datasets.labels`) and the video
it was made from, shows what the page needs (a frame, its labelled dots, the glottis outline, the rig's
epipolar segments, a timeline of the whole recording), takes a person's corrections and writes them as a
**new** labels file. The review page is a thin server over this class; a script can do everything the page
does::

    from vocalgrid.workflows.review import ReviewSession
    with ReviewSession.open("labels.h5", "recording.h5") as session:
        session.consequence(1, 0)                    # what a shift by one beam in x would mean in 3-D
        session.apply({"op": "shift", "dx": 1, "dy": 0})
        session.apply({"op": "delete", "frame": 120, "x": 9, "y": 4})
        session.save("labels-reviewed.h5")

Opening is lazy: the file stays open read-only, per-frame arrays are read when a frame is asked for, and the
timeline comes from one pass over ``beam_visible`` (no frame or mask is read), so a recording of any length
opens in well under a second or two (a 16,000-frame file: see the tests).

Corrections (:meth:`ReviewSession.apply`, JSON dicts as the page sends them) are kept as a list of operations
replayed on read, never as copies of the arrays; :meth:`~ReviewSession.undo` and
:meth:`~ReviewSession.redo` move a pointer in that list, and a new operation after an undo drops the ones
undone. Their meaning:

``{"op": "shift", "dx": int, "dy": int}``
    The whole recording's grid index moves by (dx, dy) beams: the dot labelled beam (x, y) becomes beam
    (x + dx, y + dy) in every frame. Dots that fall off the grid (outside 0 ≤ x < X, 0 ≤ y < Y) are
    **dropped** (they have no beam to be); :meth:`~ReviewSession.info` counts them (``off_grid_dots``). They
    come back when a later shift or an undo brings the index back: corrections are always replayed on the
    file's labels. A step of the index trades against a turn of the LPU by about one beam angle, so after a
    shift the LPU turn that puts the labelled frame's dots back on their new beams is fitted where the rig as
    it was misses them (:meth:`~ReviewSession.lpu_turn_rad`); it is shown in ``info()["rig_correction"]`` and
    saved with the rig.
``{"op": "anchor", "frame": i, "u": float, "v": float, "x": int, "y": int}``
    The labelled dot of frame i nearest pixel (u, v) is beam (x, y): the shift that makes it so, applied to
    the whole recording (the LPU does not move within a recording). Stored with the shift it resolved to.
``{"op": "delete", "frame": i, "x": int, "y": int}``
    Frame i's dot of beam (x, y) is wrong: removed.
``{"op": "add", "frame": i, "u": float, "v": float, "x": int, "y": int}``
    A dot the labeller missed: the dot found near (u, v) in frame i (the project's detector on a small window,
    :func:`vocalgrid.toolkit.detection.detect_dots`: its sub-pixel centre) is beam (x, y). Refused when no dot
    is found there, when that dot is already labelled, when the beam already has a dot in the frame, or when
    the dot does not lie on the beam's epipolar curve (reprojection error over
    :attr:`ReviewSession.max_residual_px`).
``{"op": "glottis", "frame": i, "polygon": [[u, v], ...]}``
    Frame i's glottis mask becomes the pixels inside the polygon (``[]``: closed); the glottal area and
    midline of the frame are recomputed from it.

Per-frame corrections are stored in the index the labeller gave (the index shift at the time taken off), so a
later shift moves a person's added dots with the others and a deleted dot stays deleted.

Saving (:meth:`ReviewSession.save`) streams the recording a chunk of frames at a time into a new file through
:class:`~vocalgrid.datasets.labels.LabelsWriter` (atomic; never over the input labels or the video): the
changed frames' dots are re-triangulated with the session's rig (every frame after a shift or with another
rig; after a shift, the rig with the LPU turn fitted for the new index, stored as the file's rig and
``lpu_correction_rad``), a dot whose triangulation misses its beam by more than
:attr:`ReviewSession.max_residual_px` is dropped (as the labeller drops it; counted in the provenance), and
the provenance records the input file and every correction (:func:`read_review_provenance`). A person's
index decision (a shift or an anchor) sets the stored ``index_confidence`` to 1, as the labeller's own anchor
does; the labeller's value is kept in the provenance.

The labels format stores no per-dot or per-frame confidence: a dot's ``confidence`` (and the timeline's) is
the recording's calibrated index confidence (:mod:`vocalgrid.toolkit.labelling.confidence`), the probability
that the grid index, hence every dot's beam, is right; ``None`` where the file has none.
"""

from __future__ import annotations

import copy
import json
from collections import OrderedDict
import math
import os
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vocalgrid.datasets.labels import LabelsHeader, read_labels_header
from vocalgrid.toolkit.geometry import Rig

__all__ = ["MAX_RESIDUAL_PX", "OPERATIONS", "ReviewSession", "read_review_provenance"]

#: The largest reprojection error (px) a dot may have on its beam to be kept: the tracker's limit
#: (:func:`vocalgrid.toolkit.tracking.track_labels` ``max_residual_px``).
MAX_RESIDUAL_PX = 2.0

#: The corrections :meth:`ReviewSession.apply` takes (the ``"op"`` of its dict).
OPERATIONS = ("shift", "anchor", "delete", "add", "glottis")

#: Frames kept decoded (a step back on a container video would otherwise decode it again from the start).
_CACHED_FRAMES = 32

#: Frames per chunk when saving (the labels writer's chunk, so every chunk is stored whole).
_SAVE_CHUNK_FRAMES = 64

#: The key of the review record in a saved file's provenance.
_PROVENANCE_KEY = "review"


def read_review_provenance(path: os.PathLike[str] | str) -> dict[str, Any] | None:
    """The review record of a labels file written by :meth:`ReviewSession.save`, or None for any other file.

    The record holds ``labels`` (the input labels file), ``video``, ``edits`` (the corrections, as applied,
    in order: op dicts with their frames and beams, an anchor with the shift it resolved to and an add with
    the dot's snapped centre), ``edited_frames`` (the frames a person changed), ``index_shift`` ([dx, dy] of
    the whole recording), ``dropped_off_grid`` / ``dropped_off_beam`` (dots the corrections dropped),
    ``retriangulated_frames`` and ``index_confidence_before`` (the labeller's).

    Raises
    ------
    FileFormatError
        For a file that is not a readable labels file.
    """
    import h5py

    from vocalgrid.datasets.files import FileFormatError, text_attr

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    try:
        with h5py.File(path, "r") as f:
            text = text_attr(f.attrs.get("provenance", "{}"))
    except OSError as error:
        raise FileFormatError(path, None, f"not a readable HDF5 file: {error}") from None
    try:
        record = json.loads(text) if isinstance(text, str) else {}
    except ValueError:
        raise FileFormatError(path, "provenance", "not JSON") from None
    review = record.get(_PROVENANCE_KEY) if isinstance(record, dict) else None
    return review if isinstance(review, dict) else None


@dataclass
class _FrameEdits:
    """A person's changes to one frame, in the labeller's index (the recording's index shift taken off)."""

    deleted: set[tuple[int, int]] = field(default_factory=set)  # stored dots removed
    added: dict[tuple[int, int], tuple[float, float]] = field(default_factory=dict)  # beam → (u, v) px
    mask: np.ndarray | None = None  # (H, W) bool glottis mask replacing the stored one

    def empty(self) -> bool:
        return not self.deleted and not self.added and self.mask is None


@dataclass
class _State:
    """The corrections so far, replayed from the operation list."""

    shift: tuple[int, int] = (0, 0)
    frames: dict[int, _FrameEdits] = field(default_factory=dict)
    index_decided: bool = False  # a shift or an anchor: a person decided the index

    def frame(self, i: int) -> _FrameEdits:
        return self.frames.setdefault(i, _FrameEdits())


@dataclass(frozen=True)
class _FrameDots:
    """One frame's dots as corrected: (X, Y) grids in the corrected index."""

    uv_px: np.ndarray  # (X, Y, 2), NaN where no dot
    xyz_mm: np.ndarray  # (X, Y, 3), NaN where not triangulated
    residual_px: np.ndarray  # (X, Y)
    gap_mm: np.ndarray  # (X, Y)
    accepted: np.ndarray  # (X, Y) bool: a dot that passes the triangulation limits
    track: np.ndarray  # (X, Y) int: flat index of the labeller's beam the dot was tracked as; −1 added / none
    added: np.ndarray  # (X, Y) bool: added by a person

    @property
    def labelled(self) -> np.ndarray:
        return np.all(np.isfinite(self.uv_px), axis=-1)


def _as_int(op: dict[str, Any], name: str) -> int:
    value = op.get(name)
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
        or value != int(value)
    ):
        raise ValueError(f"{op.get('op')!r} needs an integer {name!r}, got {value!r}")
    return int(value)


def _as_float(op: dict[str, Any], name: str) -> float:
    value = op.get(name)
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
    ):
        raise ValueError(f"{op.get('op')!r} needs a finite number {name!r} (px), got {value!r}")
    return float(value)


def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


class ReviewSession:
    """A labels file and its video opened for review and correction (see the module docstring).

    Create it with :meth:`open`; close it with :meth:`close` (or use it as a context manager). The methods are
    safe to call from several threads (one lock).

    Attributes
    ----------
    n_frames : int
        Frames of the recording.
    grid : (int, int)
        ``(X, Y)`` of the laser grid.
    image_size : (int, int)
        ``(W, H)`` of the frames (px).
    labels_path, video_path : pathlib.Path
        The files under review.
    rig : Rig
        The rig the dots are triangulated with now: the labels file's (or the one given), its LPU turned after
        a shift (:meth:`lpu_turn_rad`).
    warnings : list of str
        What could not be checked when opening (e.g. a labels file without a video fingerprint).
    """

    def __init__(
        self,
        *,
        labels_path: Path,
        video_path: Path,
        handle: Any,
        frames: Any,
        rig: Rig,
        rig_given: bool,
        header: LabelsHeader,
        warnings: list[str],
    ) -> None:
        self.labels_path = labels_path
        self.video_path = video_path
        self._file = handle
        self._frames = frames
        self._base_rig = rig
        self._rigs: dict[tuple[int, int], tuple[Rig, tuple[float, float, float]]] = {}
        self._rig_given = rig_given
        self._header = header
        self.warnings = warnings
        self.n_frames = int(header.n_frames)
        self.grid = tuple(int(n) for n in rig.grid_shape)
        height, width = rig.camera.image_shape
        self.image_size = (int(width), int(height))
        self._lock = threading.RLock()
        self._ops: list[dict[str, Any]] = []
        self._done = 0
        self._state = _State()
        # read once: (F, X, Y) bool (1 byte per beam and frame) and the (F,) glottal area; nothing else is
        # held
        self._visible = np.asarray(handle["beam_visible"][...], dtype=bool)
        self._max_residual: float | None = None
        self._area_px = np.asarray(handle["glottal_area_px"][...], dtype=np.float64)
        self._focal_px = 0.5 * (rig.camera.fx_px + rig.camera.fy_px)
        self._table = None
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._block: tuple[int, dict[str, np.ndarray]] | None = None

    # ------------------------------------------------------------------------------------------ opening

    @classmethod
    def open(cls, labels_path: os.PathLike[str] | str, video_path: os.PathLike[str] | str | None = None,
             rig: Rig | os.PathLike[str] | str | None = None) -> ReviewSession:
        """Open a labels file (our ``.h5`` layout) and its video for review.

        Parameters
        ----------
        labels_path : path
            The labels file (``vocalgrid label … --out labels.h5``, or one this class saved).
        video_path : path, optional
            The video the labels were made from (anything :func:`vocalgrid.datasets.video.open_video` reads).
            Default: the video recorded in the labels file's provenance, where that file still exists
            (relative paths are tried from the current folder and from the labels file's folder).
        rig : Rig, rig file path or preset name, optional
            Triangulate with this rig instead of the labels file's (its grid must match); every frame is then
            re-triangulated when saving. Default: the rig stored in the labels file (the labeller's LPU
            correction included).

        Raises
        ------
        FileFormatError
            For a file that is not a readable labels file.
        VideoMismatchError
            When the video is not the one the labels were made from (frame count, frame size or the
            ``frames_fingerprint`` stored in the labels).
        ValueError
            When no video is given and the labels record none that exists, or the rig's grid or image size
            does not fit the labels.
        """
        import h5py

        from vocalgrid.datasets.files import FileFormatError, damaged_file_error
        from vocalgrid.datasets.fingerprint import VideoMismatchError, check_fingerprint
        from vocalgrid.datasets.video import open_video

        labels_path = Path(labels_path)
        if not labels_path.is_file():
            raise FileFormatError(labels_path, None, "no such file")
        try:
            # a chunk cache (per dataset) of a few chunks: one 64-frame chunk of the (F, X, Y, 3) points of a
            # 31 × 31 grid is 1.5 MB; a larger one would hold much of a long file while saving
            handle = h5py.File(labels_path, "r", rdcc_nbytes=4 * 2**20, rdcc_nslots=1009)
        except OSError as error:
            raise FileFormatError(labels_path, None, f"not a readable HDF5 file: {error}") from None
        frames = None
        try:
            try:
                header = read_labels_header(labels_path, handle)
            except (OSError, RuntimeError, KeyError) as error:
                raise damaged_file_error(labels_path, error) from None
            file_rig: Rig = header.rig
            rig_given = rig is not None
            if rig_given:
                from .label import as_rig

                session_rig = as_rig(rig)
                if session_rig.grid_shape != file_rig.grid_shape:
                    raise ValueError(
                        f"the rig has a {session_rig.grid_shape[0]}x{session_rig.grid_shape[1]} grid but "
                        f"{labels_path} labels a {file_rig.grid_shape[0]}x{file_rig.grid_shape[1]} grid"
                    )
                if session_rig.camera.image_shape != file_rig.camera.image_shape:
                    raise ValueError(
                        f"the rig's camera has {session_rig.camera.image_shape} (H, W) frames but "
                        f"{labels_path} labels {file_rig.camera.image_shape} frames"
                    )
            else:
                session_rig = file_rig
            warnings: list[str] = []
            if video_path is None:
                video_path = _recorded_video(labels_path, header.provenance)
            video_path = Path(video_path)
            video = open_video(video_path, lazy=True)
            frames = video.frames
            n_video, height, width = frames.shape
            if n_video != header.n_frames or (height, width) != file_rig.camera.image_shape:
                raise VideoMismatchError(
                    f"{labels_path} does not belong to {video_path}: the labels have {header.n_frames} "
                    f"frames of {file_rig.camera.image_shape[1]}x{file_rig.camera.image_shape[0]} px, the "
                    f"video {n_video} of {width}x{height} px"
                )
            warning = check_fingerprint(header.frames_fingerprint, frames, made=labels_path, video=video_path)
            if warning is not None:
                warnings.append(warning)
            if rig_given and any(header.lpu_correction_rad):
                warnings.append(
                    f"{labels_path} was triangulated with an LPU correction the given rig does not have: the "
                    "given rig is used as it is"
                )
            return cls(
                labels_path=labels_path,
                video_path=video_path,
                handle=handle,
                frames=frames,
                rig=session_rig,
                rig_given=rig_given,
                header=header,
                warnings=warnings,
            )
        except BaseException:
            if frames is not None and hasattr(frames, "close"):
                frames.close()
            handle.close()
            raise

    def close(self) -> None:
        """Close the labels file and the video."""
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
            if self._frames is not None and hasattr(self._frames, "close"):
                self._frames.close()
            self._frames = None
            self._cache.clear()
            self._block = None

    def __enter__(self) -> ReviewSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ looking

    @property
    def rig(self) -> Rig:
        """The rig the dots are triangulated with: the labels file's (or the one given to :meth:`open`), its
        LPU turned again to fit the index after a shift (:meth:`lpu_turn_rad`)."""
        return self._rig_for(self._state.shift)[0]

    def lpu_turn_rad(self) -> tuple[float, float, float]:
        """The LPU turn (rotation vector, rad, camera frame) fitted on top of the session's starting rig for
        the index as shifted now; zeros when none was needed.

        A step of the grid index trades against a turn of the LPU by about one beam angle (the labeller's
        ``equivalent_offsets``): after a shift, the dots of the labelled frame usually miss their new beams'
        epipolar curves with the rig as it was. When fewer than 90 % of them lie
        within :attr:`max_residual_px`, the turn that puts them back
        (:func:`vocalgrid.toolkit.labelling.fit_lpu_correction`, at most
        :data:`~vocalgrid.toolkit.labelling.MAX_LPU_CORRECTION_RAD`) is fitted, and kept where it fits more of
        them. It is part of the saved rig and its ``lpu_correction_rad``.
        """
        with self._lock:
            return self._rig_for(self._state.shift)[1]

    def lpu_correction_rad(self) -> tuple[float, float, float]:
        """The whole LPU correction of the rig the dots are triangulated with: the labeller's (unless a rig
        was given) composed with :meth:`lpu_turn_rad`."""
        from vocalgrid.toolkit.labelling.roll import compose_rotations

        turn = self.lpu_turn_rad()
        stored = (0.0, 0.0, 0.0) if self._rig_given else tuple(self._header.lpu_correction_rad)
        if not any(turn):
            return stored  # type: ignore[return-value]
        return compose_rotations(turn, stored) if any(stored) else turn

    @property
    def fps(self) -> float | None:
        """The recording's frame rate (Hz) stored with the labels, or None."""
        return self._header.fps

    @property
    def index_shift(self) -> tuple[int, int]:
        """``(dx, dy)``: how far the corrections so far move the whole recording's grid index (beams)."""
        return self._state.shift

    def index_confidence(self) -> float:
        """The grid index's confidence now: 1 after a person's shift or anchor, else the labeller's (NaN:
        none)."""
        return 1.0 if self._state.index_decided else float(self._header.index_confidence)

    def info(self) -> dict[str, Any]:
        """What the page shows about the recording and the session, as plain JSON types (NaN as None).

        Keys: ``n_frames``, ``grid`` [X, Y], ``image_size`` [W, H] px, ``fps`` (Hz or None), ``method``,
        ``labels_path``, ``video_path``, ``rig_correction`` (the LPU correction of :attr:`rig`: ``roll_deg``,
        ``tilt_deg``, ``shift_px``, ``angle_deg``, ``rotation_rad``, ``index_turn_deg`` (the part fitted after
        a shift, :meth:`lpu_turn_rad`), ``labeller_rotation_rad``; None without one),
        ``index_confidence`` (now), ``labeller_index_confidence``, ``offset_confidence``, ``start_frame``,
        ``can_undo``, ``can_redo``, ``edits`` (corrections in effect), ``index_shift`` [dx, dy],
        ``edited_frames`` (how many frames a person changed), ``off_grid_dots`` (dots the shift drops),
        ``consequence`` (:meth:`consequence` ``(0, 0)``), ``rig_source``, ``depth_range_mm``,
        ``max_residual_px``, ``warnings``.
        """
        from vocalgrid.datasets.files import jsonable

        with self._lock:
            header = self._header
            correction = self.lpu_correction_rad()
            turn = self.lpu_turn_rad()
            rig_correction = None
            if any(correction):
                from .rig_fit import describe_correction

                roll, tilt, shift = describe_correction(self._base_rig, correction)
                rig_correction = {
                    "roll_deg": roll,
                    "tilt_deg": tilt,
                    "shift_px": shift,
                    "angle_deg": math.degrees(float(np.linalg.norm(correction))),
                    "rotation_rad": list(correction),
                    "index_turn_deg": math.degrees(float(np.linalg.norm(turn))),
                    "labeller_rotation_rad": None if self._rig_given else list(header.lpu_correction_rad),
                }
            info = {
                "n_frames": self.n_frames,
                "grid": list(self.grid),
                "image_size": list(self.image_size),
                "fps": self.fps,
                "method": header.method,
                "labels_path": str(self.labels_path),
                "video_path": str(self.video_path),
                "rig_correction": rig_correction,
                "index_confidence": self.index_confidence(),
                "labeller_index_confidence": header.index_confidence,
                "offset_confidence": header.offset_confidence,
                "start_frame": header.start_frame,
                "can_undo": self._done > 0,
                "can_redo": self._done < len(self._ops),
                "edits": self._done,
                "index_shift": list(self._state.shift),
                "edited_frames": sum(1 for e in self._state.frames.values() if not e.empty()),
                "off_grid_dots": self._off_grid_dots(),
                "consequence": self.consequence(0, 0),
                "rig_source": "given" if self._rig_given else f"stored in {self.labels_path.name}",
                "depth_range_mm": list(_depth_range_mm()),
                "max_residual_px": self.max_residual_px,
                "warnings": list(self.warnings),
            }
            return jsonable(info)

    def timeline(self) -> dict[str, list[Any]]:
        """Per-frame arrays for the timeline, each of ``n_frames`` entries (from ``beam_visible``, no frame
        read).

        Returns
        -------
        dict
            ``coverage``: labelled dots of the frame (corrections included) divided by those of the frame with
            the most (0–1); ``confidence``: the index confidence (:meth:`index_confidence`) for frames with
            dots, None for frames without (or where the file stores none); ``refused``: frames where no dot is
            labelled (the labeller labelled nothing there, or everything was deleted); ``edited``: frames a
            person changed (dots or glottis; a shift changes every frame and is not marked).
        """
        with self._lock:
            counts = self._dot_counts().astype(float)
            most = counts.max() if counts.size else 0.0
            coverage = counts / most if most > 0 else np.zeros_like(counts)
            confidence = self.index_confidence()
            labelled = counts > 0
            edited = np.zeros(self.n_frames, bool)
            for i, edits in self._state.frames.items():
                edited[i] = not edits.empty()
            conf: list[float | None] = [None] * self.n_frames
            if math.isfinite(confidence):
                conf = np.where(labelled, confidence, np.nan).tolist()
                conf = [None if c != c else c for c in conf]
            return {
                "coverage": np.round(coverage, 6).tolist(),
                "confidence": conf,
                "refused": (~labelled).tolist(),
                "edited": edited.tolist(),
            }

    def frame_image(self, i: int) -> np.ndarray:
        """Frame ``i`` of the video as (H, W) uint8 (read-only: the last frames asked for are kept).

        Raises
        ------
        IndexError
            For a frame outside ``0 … n_frames − 1``.
        ValueError
            For an index that is not an integer.
        """
        i = self._frame_index(i)
        with self._lock:
            self._check_open()
            frame = self._cache.get(i)
            if frame is None:
                frame = np.asarray(self._frames[i])
                frame.setflags(write=False)
                self._cache[i] = frame
                while len(self._cache) > _CACHED_FRAMES:
                    self._cache.popitem(last=False)
            else:
                self._cache.move_to_end(i)
            return frame

    def frame_png(self, i: int) -> bytes:
        """Frame ``i`` as PNG bytes (fast deflate; a few milliseconds for a 256 × 512 frame)."""
        import cv2

        ok, data = cv2.imencode(".png", self.frame_image(i), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
            raise ValueError(f"frame {i} could not be encoded as PNG")
        return data.tobytes()

    def dots(self, i: int) -> list[dict[str, Any]]:
        """Frame ``i``'s labelled dots as corrected, one dict each.

        Keys: ``x``, ``y`` (beam), ``u``, ``v`` (px), ``depth_mm`` (camera z of the triangulated point; None
        where it does not triangulate), ``confidence`` (the index confidence, None without one), ``track``
        (flat index ``x·Y + y`` of the beam the labeller tracked the dot as: it stays with the dot through
        shifts; None for a dot a person added), ``edited`` (added by a person), ``residual_px`` (reprojection
        error on its beam) and ``rejected`` (the residual exceeds :attr:`max_residual_px`: the dot would be
        dropped when saving).
        """
        i = self._frame_index(i)
        with self._lock:
            dots = self._frame_dots(i)
            confidence = _finite_or_none(self.index_confidence())
            out = []
            for x, y in zip(*np.nonzero(dots.labelled)):
                z = dots.xyz_mm[x, y, 2]
                accepted = bool(dots.accepted[x, y])
                out.append(
                    {
                        "x": int(x),
                        "y": int(y),
                        "u": float(dots.uv_px[x, y, 0]),
                        "v": float(dots.uv_px[x, y, 1]),
                        "depth_mm": float(z) if accepted and math.isfinite(z) else None,
                        "confidence": confidence,
                        "track": int(dots.track[x, y]) if dots.track[x, y] >= 0 else None,
                        "edited": bool(dots.added[x, y]),
                        "residual_px": _finite_or_none(dots.residual_px[x, y]),
                        "rejected": not accepted,
                    }
                )
            return out

    def glottis(self, i: int) -> list[list[list[float]]]:
        """Frame ``i``'s glottis outline: polygons ``[[[u, v], …], …]`` (px) of every region of its mask (as
        corrected), ``[]`` when the glottis is closed."""
        import cv2

        i = self._frame_index(i)
        with self._lock:
            mask = self._mask(i)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return [c[:, 0, :].astype(float).tolist() for c in contours if len(c)]

    def epipolar(self, i: int | None = None) -> list[dict[str, Any]]:
        """Each beam's epipolar segment over the depth range (``depth_range_mm`` of :meth:`info`).

        Returns ``[{"x", "y", "uv0": [u, v], "uv1": [u, v], "points": [[u, v], …]}]`` (px): the image of the
        beam from the near to the far depth, ``points`` along the (distorted) curve; only beams whose segment
        touches the image. ``i`` is accepted for symmetry with the per-frame methods: the rig is one for the
        whole recording.
        """
        if i is not None:
            self._frame_index(i)
        with self._lock:
            rig = self.rig
        segments = rig.epipolar_segments(_depth_range_mm(), samples=8)
        uv = segments.uv_px  # (N, S, 2)
        inside = rig.camera.contains(uv).any(axis=1)
        ny = self.grid[1]
        out = []
        for n in np.flatnonzero(inside):
            points = uv[n][np.all(np.isfinite(uv[n]), axis=1)]
            if len(points) < 2:
                continue
            out.append(
                {
                    "x": int(n // ny),
                    "y": int(n % ny),
                    "uv0": points[0].tolist(),
                    "uv1": points[-1].tolist(),
                    "points": points.tolist(),
                }
            )
        return out

    def consequence(self, dx: int, dy: int) -> dict[str, Any]:
        """What shifting the whole index by ``(dx, dy)`` more beams would mean in 3-D, on the reference frame
        (the labelled frame, or the frame with the most dots where it has none).

        Returns
        -------
        dict
            ``dx``, ``dy``; ``median_depth_mm`` (camera z of the frame's dots triangulated with the shifted
            index; None without dots); ``glottis_length_mm`` (the most open frame's glottal midline at that
            depth: px · depth / focal length, as ``vocalgrid label`` weighs an unsure index; None without a
            midline); ``frame``; ``dots`` (dots that stay on the grid); ``on_beam_share`` (share of them
            within
            :attr:`max_residual_px` of their new beam's epipolar curve: low for an index the rig does not
            fit); ``lpu_turn_deg`` (the LPU turn fitted for that index, :meth:`lpu_turn_rad`). The points are
            triangulated with the rig that index would get.
        """
        dx, dy = int(dx), int(dy)
        with self._lock:
            frame = self._reference_frame()
            dots = self._frame_dots(frame)
            nx, ny = self.grid
            xs, ys = np.nonzero(dots.labelled)
            tx, ty = xs + dx, ys + dy
            keep = (tx >= 0) & (tx < nx) & (ty >= 0) & (ty < ny)
            depth, share = math.nan, math.nan
            if keep.any():
                uv = dots.uv_px[xs[keep], ys[keep]]
                sx, sy = self._state.shift
                rig, _ = self._rig_for((sx + dx, sy + dy))
                xyz, _, residual, in_front = self._triangulate(uv, tx[keep] * ny + ty[keep], rig)
                z = xyz[in_front, 2]
                depth = float(np.median(z)) if z.size else math.nan
                with np.errstate(invalid="ignore"):
                    share = float(np.mean(in_front & (residual <= self.max_residual_px)))
            length_px = self._glottis_length_px()
            length = length_px * depth / self._focal_px if math.isfinite(depth) else math.nan
            turn = self._rig_for((self._state.shift[0] + dx, self._state.shift[1] + dy))[1]
            return {
                "dx": dx,
                "dy": dy,
                "median_depth_mm": _finite_or_none(depth),
                "glottis_length_mm": _finite_or_none(length),
                "frame": int(frame),
                "dots": int(keep.sum()),
                "on_beam_share": _finite_or_none(share),
                "lpu_turn_deg": math.degrees(float(np.linalg.norm(turn))),
            }

    # ------------------------------------------------------------------------------------------ correcting

    def apply(self, op: dict[str, Any]) -> dict[str, Any]:
        """Apply one correction (see the module docstring for the operations); returns
        ``{"ok": True, "info": info(), "op": the op as recorded}``.

        Raises
        ------
        ValueError
            For an unknown or malformed operation, a frame or beam outside the recording, a dot that is not
            there, or an added dot that is not found or does not fit its beam (nothing is changed).
        """
        with self._lock:
            self._check_open()
            recorded = self._resolve(op)
            state = copy.deepcopy(self._state)
            self._replay_one(state, recorded)
            del self._ops[self._done:]
            self._ops.append(recorded)
            self._done += 1
            self._state = state
            return {"ok": True, "info": self.info(), "op": copy.deepcopy(recorded)}

    def undo(self) -> dict[str, Any]:
        """Take back the last correction (``{"ok": False, …}`` when there is none)."""
        with self._lock:
            ok = self._done > 0
            if ok:
                self._done -= 1
                self._state = self._replay(self._ops[: self._done])
            return {"ok": ok, "info": self.info()}

    def redo(self) -> dict[str, Any]:
        """Apply again the last correction taken back (``{"ok": False, …}`` when there is none)."""
        with self._lock:
            ok = self._done < len(self._ops)
            if ok:
                self._replay_one(self._state, self._ops[self._done])
                self._done += 1
            return {"ok": ok, "info": self.info()}

    def edits(self) -> list[dict[str, Any]]:
        """The corrections in effect, in order, as recorded (copies)."""
        with self._lock:
            return copy.deepcopy(self._ops[: self._done])

    # ------------------------------------------------------------------------------------------ saving

    def save(self, out_path: os.PathLike[str] | str, *, progress: Any = None) -> Path:
        """Write the corrected labels as a new labels file (our ``.h5`` layout), atomically; returns its path.

        The recording is streamed a chunk of frames at a time (memory stays bounded for any length). Frames a
        person changed are re-triangulated with the session's rig, :attr:`rig` (every frame after an index
        shift or with a given rig); dots that then miss their beam by more than :attr:`max_residual_px` are
        dropped. Glottal area and midline are recomputed for edited masks, and the most closed frame is found
        again. The provenance holds the review record (:func:`read_review_provenance`).

        Parameters
        ----------
        out_path : path
            ``.h5`` file; never the labels file under review or its video.
        progress : callable, optional
            ``progress(done_frames, n_frames)`` after each chunk.

        Raises
        ------
        OutputPathError
            For an output that is one of the inputs or cannot be written (nothing is written).
        ValueError
            For an output that does not end in ``.h5``.
        """
        from vocalgrid.datasets.files import provenance

        out_path = Path(out_path)
        if out_path.suffix.lower() not in (".h5", ".hdf5"):
            raise ValueError(
                f"a labels file ends in .h5, got {out_path} (export_hle writes the HLE JSON layout)"
            )
        with self._lock:
            self._check_output(out_path)
            return self._write(out_path, provenance, progress)

    def export_hle(self, out_path: os.PathLike[str] | str) -> Path:
        """Write the corrected labels in the HLE JSON layout (``2DPoints``, ``3DPoints``,
        ``GlottalSegmentation``, ``GlottalMidline``,
        ``Offset``; :func:`vocalgrid.datasets.labels.write_hle_labels_from_file`), atomically; returns its
        path. Refuses the inputs as output, as :meth:`save` does."""
        from vocalgrid.datasets.labels import write_hle_labels_from_file

        out_path = Path(out_path)
        if out_path.suffix.lower() != ".json":
            raise ValueError(f"the HLE layout is a .json file, got {out_path}")
        with self._lock:
            self._check_output(out_path)
            fingerprint = self._header.frames_fingerprint
            if self._done == 0 and not self._rig_given:
                return write_hle_labels_from_file(
                    out_path, self.labels_path, fps=self.fps, frames_fingerprint=fingerprint
                )
            with tempfile.TemporaryDirectory(prefix="vocalgrid-review-") as folder:
                corrected = self.save(Path(folder) / "labels.h5")
                return write_hle_labels_from_file(
                    out_path, corrected, fps=self.fps, frames_fingerprint=fingerprint
                )

    # ------------------------------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._file is None:
            raise ValueError("the review session is closed")

    def _check_output(self, out_path: Path) -> None:
        """Refuse an output while closed, or one that is the labels file, its video or cannot be written (hold
        the lock)."""
        from vocalgrid.datasets.files import check_output_file, refuse_input_as_output

        self._check_open()
        refuse_input_as_output(
            out_path,
            [("the labels file under review", self.labels_path), ("the video", self.video_path)],
            option="output path",
        )
        check_output_file(out_path)

    def _frame_index(self, i: Any) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            if isinstance(i, (float, np.floating)) and math.isfinite(i) and i == int(i):
                i = int(i)
            else:
                raise ValueError(f"a frame index must be an integer, got {i!r}")
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} outside the recording (frames 0 … {self.n_frames - 1})")
        return i

    def _beam(self, op: dict[str, Any]) -> tuple[int, int]:
        x, y = _as_int(op, "x"), _as_int(op, "y")
        nx, ny = self.grid
        if not (0 <= x < nx and 0 <= y < ny):
            raise ValueError(f"beam ({x}, {y}) is outside the {nx}x{ny} grid")
        return x, y

    def _op_frame(self, op: dict[str, Any]) -> int:
        try:
            return self._frame_index(op.get("frame"))
        except IndexError as error:
            raise ValueError(str(error)) from None
        except ValueError:
            raise ValueError(f"{op.get('op')!r} needs an integer 'frame', got {op.get('frame')!r}") from None

    def _resolve(self, op: Any) -> dict[str, Any]:
        """Validate an operation against the current state and return it as it is recorded."""
        if not isinstance(op, dict):
            raise ValueError(f"a correction is a dict with an 'op', got {type(op).__name__}")
        kind = op.get("op")
        if kind not in OPERATIONS:
            raise ValueError(f"unknown correction {kind!r}: one of {', '.join(OPERATIONS)}")
        nx, ny = self.grid
        if kind == "shift":
            dx, dy = _as_int(op, "dx"), _as_int(op, "dy")
            sx, sy = self._state.shift
            if abs(sx + dx) >= nx or abs(sy + dy) >= ny:
                raise ValueError(
                    f"a shift of the index by ({sx + dx}, {sy + dy}) beams in all would move every dot off "
                    f"the {nx}x{ny} grid"
                )
            if dx == 0 and dy == 0:
                raise ValueError("a shift of (0, 0) changes nothing")
            return {"op": "shift", "dx": dx, "dy": dy}
        frame = self._op_frame(op)
        if kind == "anchor":
            u, v = _as_float(op, "u"), _as_float(op, "v")
            x, y = self._beam(op)
            dots = self._frame_dots(frame)
            xs, ys = np.nonzero(dots.labelled)
            if not xs.size:
                raise ValueError(f"frame {frame} has no labelled dot to anchor")
            distance = np.hypot(dots.uv_px[xs, ys, 0] - u, dots.uv_px[xs, ys, 1] - v)
            k = int(np.argmin(distance))
            reach = max(3.0, 0.5 * self._spacing_px(dots))
            if distance[k] > reach:
                raise ValueError(
                    f"no labelled dot of frame {frame} within {reach:.1f} px of ({u:g}, {v:g}): the nearest "
                    f"is {distance[k]:.1f} px away"
                )
            dx, dy = x - int(xs[k]), y - int(ys[k])
            sx, sy = self._state.shift
            if abs(sx + dx) >= nx or abs(sy + dy) >= ny:
                raise ValueError(f"anchoring that dot to beam ({x}, {y}) would move every dot off the grid")
            return {
                "op": "anchor",
                "frame": frame,
                "u": u,
                "v": v,
                "x": x,
                "y": y,
                "dot_uv_px": dots.uv_px[xs[k], ys[k]].tolist(),
                "was": [int(xs[k]), int(ys[k])],
                "dx": dx,
                "dy": dy,
            }
        if kind == "delete":
            x, y = self._beam(op)
            dots = self._frame_dots(frame)
            if not dots.labelled[x, y]:
                raise ValueError(f"frame {frame} has no dot labelled beam ({x}, {y})")
            return {
                "op": "delete",
                "frame": frame,
                "x": x,
                "y": y,
                "uv_px": dots.uv_px[x, y].tolist(),
                "added": bool(dots.added[x, y]),
            }
        if kind == "add":
            u, v = _as_float(op, "u"), _as_float(op, "v")
            x, y = self._beam(op)
            return self._resolve_add(frame, u, v, x, y)
        # glottis
        polygon = op.get("polygon")
        try:
            outline = np.asarray(polygon if polygon is not None else [], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"'glottis' needs a 'polygon' [[u, v], ...] of numbers, got {polygon!r}"
            ) from None
        if outline.size == 0:
            outline = outline.reshape(0, 2)
        if outline.ndim != 2 or outline.shape[1] != 2 or not np.all(np.isfinite(outline)):
            raise ValueError(
                f"'glottis' needs a 'polygon' [[u, v], ...] of finite numbers, got shape {outline.shape}"
            )
        if 0 < len(outline) < 3:
            raise ValueError(
                f"a glottis polygon needs at least 3 vertices (or none: a closed glottis), got {len(outline)}"
            )
        return {"op": "glottis", "frame": frame, "polygon": outline.tolist()}

    def _resolve_add(self, frame: int, u: float, v: float, x: int, y: int) -> dict[str, Any]:
        from vocalgrid.toolkit.detection import detect_dots

        dots = self._frame_dots(frame)
        if dots.labelled[x, y]:
            at = dots.uv_px[x, y]
            raise ValueError(
                f"beam ({x}, {y}) already has a dot in frame {frame}, at ({at[0]:.1f}, {at[1]:.1f}) px: "
                "delete it first"
            )
        spacing = self._spacing_px(dots)
        width, height = self.image_size
        if not (-0.5 <= u <= width - 0.5 and -0.5 <= v <= height - 0.5):
            raise ValueError(f"({u:g}, {v:g}) px lies outside the {width}x{height} frame")
        half = int(math.ceil(1.5 * spacing)) + 2
        c0, r0 = int(round(u)), int(round(v))
        cols = slice(max(c0 - half, 0), min(c0 + half + 1, width))
        rows = slice(max(r0 - half, 0), min(r0 + half + 1, height))
        window = self.frame_image(frame)[rows, cols].astype(np.float64)
        found = np.zeros((0, 2))
        if min(window.shape) >= 5:
            found = detect_dots(window, spacing_px=spacing, adaptive_threshold=False, lattice_support=False,
                                max_brightness_ratio=np.inf).uv_px + [cols.start, rows.start]
        reach = 0.5 * spacing
        distance = np.hypot(found[:, 0] - u, found[:, 1] - v) if len(found) else np.zeros(0)
        if not distance.size or distance.min() > reach:
            raise ValueError(f"no laser dot found within {reach:.1f} px of ({u:g}, {v:g}) in frame {frame}")
        centre = found[int(np.argmin(distance))]
        xs, ys = np.nonzero(dots.labelled)
        if xs.size:
            taken = np.hypot(dots.uv_px[xs, ys, 0] - centre[0], dots.uv_px[xs, ys, 1] - centre[1])
            k = int(np.argmin(taken))
            if taken[k] < 0.3 * spacing:
                raise ValueError(
                    f"the dot at ({centre[0]:.1f}, {centre[1]:.1f}) px is already labelled beam ({xs[k]}, "
                    f"{ys[k]}) in frame {frame}"
                )
        ny = self.grid[1]
        xyz, _, residual, in_front = self._triangulate(centre[None], np.array([x * ny + y]))
        if not (in_front[0] and residual[0] <= self.max_residual_px):
            raise ValueError(
                f"the dot at ({centre[0]:.1f}, {centre[1]:.1f}) px does not lie on beam ({x}, {y})'s "
                f"epipolar curve (reprojection error {residual[0]:.1f} px; at most "
                f"{self.max_residual_px:.2g} px is accepted)"
            )
        return {
            "op": "add",
            "frame": frame,
            "u": u,
            "v": v,
            "x": x,
            "y": y,
            "uv_px": centre.tolist(),
            "depth_mm": float(xyz[0, 2]),
        }

    def _replay(self, ops: list[dict[str, Any]]) -> _State:
        state = _State()
        for op in ops:
            self._replay_one(state, op)
        return state

    def _replay_one(self, state: _State, op: dict[str, Any]) -> None:
        """Apply a recorded (resolved) operation to ``state`` in place."""
        kind = op["op"]
        sx, sy = state.shift
        if kind in ("shift", "anchor"):
            state.shift = (sx + op["dx"], sy + op["dy"])
            state.index_decided = True
            return
        edits = state.frame(op["frame"])
        if kind == "glottis":
            from vocalgrid.toolkit.segmentation.outline import rasterise_polygon

            width, height = self.image_size
            edits.mask = rasterise_polygon(np.asarray(op["polygon"], float).reshape(-1, 2), (height, width))
            return
        beam = (op["x"] - sx, op["y"] - sy)  # in the labeller's index
        if kind == "delete":
            if beam in edits.added:
                del edits.added[beam]
            else:
                edits.deleted.add(beam)
        elif kind == "add":
            u, v = op["uv_px"]
            edits.added[beam] = (float(u), float(v))

    def _stored(self, a: int, b: int) -> dict[str, np.ndarray]:
        """The stored per-beam arrays of frames ``a … b − 1``; a single frame comes from the block of
        :data:`_SAVE_CHUNK_FRAMES` frames around it, kept decoded (a step to the next frame reads nothing)."""
        f = self._file
        names = ("beam_uv_px", "beam_xyz_mm", "beam_visible", "beam_residual_px", "beam_gap_mm")
        if b - a != 1:
            return {name: np.asarray(f[name][a:b]) for name in names}
        start = a - a % _SAVE_CHUNK_FRAMES
        block = self._block
        if block is None or block[0] != start:
            stop = min(start + _SAVE_CHUNK_FRAMES, self.n_frames)
            block = self._block = (start, {name: np.asarray(f[name][start:stop]) for name in names})
        k = a - start
        return {name: block[1][name][k : k + 1] for name in names}

    def _needs_retriangulation(self) -> bool:
        """Every frame must be triangulated again: the index moved, or another rig is used."""
        return self._state.shift != (0, 0) or self._rig_given

    def _corrected(self, a: int, b: int) -> dict[str, np.ndarray]:
        """Frames ``a … b − 1`` as corrected: the stored arrays shifted, per-frame edits applied, and
        re-triangulated where needed (``accepted``: the dots kept; ``added``, ``track`` as
        in :class:`_FrameDots`)."""
        stored = self._stored(a, b)
        n = b - a
        nx, ny = self.grid
        sx, sy = self._state.shift
        track0 = np.where(stored["beam_visible"], np.arange(nx * ny).reshape(nx, ny)[None], -1)
        uv = np.full((n, nx, ny, 2), np.nan)
        track = np.full((n, nx, ny), -1, np.int64)
        # dot of the labeller's beam (x, y) → beam (x + sx, y + sy); off the grid: dropped
        src_x, dst_x = slice(max(0, -sx), nx - max(0, sx)), slice(max(0, sx), nx - max(0, -sx))
        src_y, dst_y = slice(max(0, -sy), ny - max(0, sy)), slice(max(0, sy), ny - max(0, -sy))
        uv[:, dst_x, dst_y] = np.where(stored["beam_visible"][..., None], stored["beam_uv_px"], np.nan)[
            :, src_x, src_y
        ]
        track[:, dst_x, dst_y] = track0[:, src_x, src_y]
        added = np.zeros((n, nx, ny), bool)
        touched = np.zeros(n, bool)
        for i in range(a, b):
            edits = self._state.frames.get(i)
            if edits is None or (not edits.deleted and not edits.added):
                continue
            k = i - a
            touched[k] = True
            for ox, oy in edits.deleted:
                x, y = ox + sx, oy + sy
                if 0 <= x < nx and 0 <= y < ny:
                    uv[k, x, y] = np.nan
                    track[k, x, y] = -1
            for (ox, oy), (u, v) in edits.added.items():
                x, y = ox + sx, oy + sy
                if 0 <= x < nx and 0 <= y < ny:
                    uv[k, x, y] = (u, v)
                    track[k, x, y] = -1
                    added[k, x, y] = True
        labelled = np.all(np.isfinite(uv), axis=-1)
        if self._needs_retriangulation():
            xyz = np.full((n, nx, ny, 3), np.nan)
            residual = np.full((n, nx, ny), np.nan)
            gap = np.full((n, nx, ny), np.nan)
            accepted = np.zeros((n, nx, ny), bool)
            redo = labelled
        else:  # the stored triangulation, and the added dots triangulated
            xyz, residual, gap = (
                stored["beam_xyz_mm"].copy(),
                stored["beam_residual_px"].copy(),
                stored["beam_gap_mm"].copy(),
            )
            accepted = labelled & stored["beam_visible"]
            gone = stored["beam_visible"] & ~labelled  # deleted dots: no values left
            xyz[gone] = np.nan
            residual[gone] = np.nan
            gap[gone] = np.nan
            redo = added
        k, x, y = np.nonzero(redo)
        if k.size:
            point, gap_mm, residual_px, in_front = self._triangulate(uv[k, x, y], x * ny + y)
            with np.errstate(invalid="ignore"):
                ok = in_front & (residual_px <= self.max_residual_px)
            xyz[k, x, y] = np.where(ok[:, None], point, np.nan)
            residual[k, x, y] = residual_px
            gap[k, x, y] = gap_mm
            accepted[k, x, y] = ok
        return {
            "uv_px": uv,
            "xyz_mm": xyz,
            "residual_px": residual,
            "gap_mm": gap,
            "accepted": accepted,
            "track": track,
            "added": added,
            "labelled": labelled,
        }

    def _frame_dots(self, i: int) -> _FrameDots:
        self._check_open()
        c = self._corrected(i, i + 1)
        return _FrameDots(
            uv_px=c["uv_px"][0],
            xyz_mm=c["xyz_mm"][0],
            residual_px=c["residual_px"][0],
            gap_mm=c["gap_mm"][0],
            accepted=c["accepted"][0],
            track=c["track"][0],
            added=c["added"][0],
        )

    def _triangulate(
        self, uv_px: np.ndarray, beam: np.ndarray, rig: Rig | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Triangulate dots (M, 2) of flat beams (M,) with ``rig`` (default :attr:`rig`): xyz, gap, residual,
        in front."""
        from vocalgrid.toolkit.tracking.rays import RayTable
        from vocalgrid.toolkit.tracking.tracker import triangulate_tracks

        rig = self.rig if rig is None else rig
        if self._table is None:  # the camera is the same whatever the LPU's turn
            self._table = RayTable(self._base_rig.camera)
        uv_px = np.asarray(uv_px, float).reshape(-1, 2)
        beam = np.asarray(beam, np.int64).reshape(-1)
        return triangulate_tracks(
            rig, np.zeros(len(beam), np.int64), beam, uv_px[:, 0], uv_px[:, 1], table=self._table
        )

    def _rig_for(self, shift: tuple[int, int]) -> tuple[Rig, tuple[float, float, float]]:
        """The rig for the index shifted by ``shift`` and the LPU turn fitted for it
        (see :meth:`lpu_turn_rad`)."""
        shift = (int(shift[0]), int(shift[1]))
        cached = self._rigs.get(shift)
        if cached is not None:
            return cached
        base, none = self._base_rig, (0.0, 0.0, 0.0)
        result = (base, none)
        if shift != (0, 0):
            uv, beams = self._reference_dots(shift)
            if len(beams) >= 6:
                from vocalgrid.toolkit.labelling import corrected_rig, fit_lpu_correction

                share = self._on_beam_share(uv, beams, base)
                if share < 0.9:
                    turn = fit_lpu_correction(base, uv, beams)
                    if any(turn):
                        turned = corrected_rig(base, turn)
                        if self._on_beam_share(uv, beams, turned) > share:
                            result = (turned, tuple(float(t) for t in turn))
        self._rigs[shift] = result
        return result

    @property
    def max_residual_px(self) -> float:
        """The reprojection error (px) a dot may have on its beam to be kept: :data:`MAX_RESIDUAL_PX`, or,
        for labels the labeller triangulated with an LPU correction it fitted, the wider limit it kept them
        within (:func:`vocalgrid.toolkit.labelling.corrected_residual_gate` of the labelled frame's stored
        dots on the stored rig: 2.1–2.9 px on the real HLE frames)."""
        if self._max_residual is None:
            limit = MAX_RESIDUAL_PX
            if not self._rig_given and any(self._header.lpu_correction_rad):
                from vocalgrid.toolkit.labelling import corrected_residual_gate

                uv, beams = self._reference_dots((0, 0))
                limit = max(limit, corrected_residual_gate(self._base_rig, uv, beams))
            self._max_residual = float(limit)
        return self._max_residual

    def _reference_dots(self, shift: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The labelled frame's stored dots (M, 2) and their flat beams (M,) with the index shifted by
        ``shift``."""
        nx, ny = self.grid
        frame = int(self._header.start_frame)
        counts = self._visible.sum(axis=(1, 2))
        if not (0 <= frame < self.n_frames and counts[frame]):
            frame = int(np.argmax(counts))
        visible = self._visible[frame]
        x, y = np.nonzero(visible)
        uv = np.asarray(self._file["beam_uv_px"][frame])[x, y]
        x, y = x + shift[0], y + shift[1]
        keep = (x >= 0) & (x < nx) & (y >= 0) & (y < ny) & np.all(np.isfinite(uv), axis=1)
        return uv[keep], (x * ny + y)[keep]

    def _on_beam_share(self, uv: np.ndarray, beams: np.ndarray, rig: Rig) -> float:
        _, _, residual, in_front = self._triangulate(uv, beams, rig)
        with np.errstate(invalid="ignore"):
            return float(np.mean(in_front & (residual <= self.max_residual_px))) if len(beams) else 0.0

    def _mask(self, i: int) -> np.ndarray:
        from vocalgrid.datasets.sequence import LABEL_CODES

        edits = self._state.frames.get(i)
        if edits is not None and edits.mask is not None:
            return edits.mask
        self._check_open()
        return np.asarray(self._file["labels"][i]) == LABEL_CODES["glottis"]

    def _areas(self) -> np.ndarray:
        """(F,) glottal area (px) as corrected."""
        area = self._area_px.copy()
        for i, edits in self._state.frames.items():
            if edits.mask is not None:
                area[i] = float(edits.mask.sum())
        return area

    def _glottis_length_px(self) -> float:
        """The glottal midline's length (px) in the most open frame, as corrected (NaN without one)."""
        from vocalgrid.toolkit.segmentation.glottis import glottal_midline

        area = self._areas()
        if not area.size or not np.isfinite(area).any():
            return math.nan
        frame = int(np.nanargmax(area))
        edits = self._state.frames.get(frame)
        if edits is not None and edits.mask is not None:
            ends = glottal_midline(edits.mask)
        else:
            ends = np.asarray(self._file["glottal_midline_px"][frame], float)
        return float(np.linalg.norm(ends[1] - ends[0])) if np.all(np.isfinite(ends)) else math.nan

    def _reference_frame(self) -> int:
        start = int(self._header.start_frame)
        counts = self._dot_counts()
        if 0 <= start < self.n_frames and counts[start] > 0:
            return start
        return int(np.argmax(counts)) if counts.size else 0

    def _dot_counts(self) -> np.ndarray:
        """(F,) labelled dots per frame as corrected (before the triangulation limits), from
        ``beam_visible``."""
        nx, ny = self.grid
        sx, sy = self._state.shift
        kept = self._visible[:, max(0, -sx): nx - max(0, sx), max(0, -sy): ny - max(0, sy)]
        counts = kept.sum(axis=(1, 2)).astype(np.int64)
        for i, edits in self._state.frames.items():
            if not edits.deleted and not edits.added:
                continue
            inside = 0
            for ox, oy in edits.deleted:
                if 0 <= ox + sx < nx and 0 <= oy + sy < ny:
                    inside -= 1
            for ox, oy in edits.added:
                if 0 <= ox + sx < nx and 0 <= oy + sy < ny:
                    inside += 1
            counts[i] += inside
        return counts

    def _off_grid_dots(self) -> int:
        nx, ny = self.grid
        sx, sy = self._state.shift
        if (sx, sy) == (0, 0):
            return 0
        return int(
            self._visible.sum()
            - self._visible[:, max(0, -sx) : nx - max(0, sx), max(0, -sy) : ny - max(0, sy)].sum()
        )

    def _spacing_px(self, dots: _FrameDots) -> float:
        """The frame's dot spacing (px): median nearest-neighbour distance of its dots, else the rig's at
        50 mm."""
        from scipy.spatial import cKDTree

        uv = dots.uv_px[dots.labelled]
        if len(uv) >= 4:
            distance, _ = cKDTree(uv).query(uv, k=2)
            spacing = float(np.median(distance[:, 1]))
            if math.isfinite(spacing) and spacing >= 3.0:
                return spacing
        footprint = self._base_rig.footprint(50.0)
        spacing = np.nanmean([footprint.spacing_x_px, footprint.spacing_y_px])
        return float(spacing) if math.isfinite(spacing) and spacing >= 3.0 else 8.0

    def _write(self, out_path: Path, provenance: Any, progress: Any) -> Path:
        from vocalgrid.datasets.labels import LabelsWriter
        from vocalgrid.datasets.sequence import LABEL_CODES
        from vocalgrid.toolkit.segmentation.glottis import glottal_midline
        from vocalgrid.toolkit.tracking import Tracks

        header = self._header
        state = self._state
        edited_frames = sorted(i for i, e in state.frames.items() if not e.empty())
        original = header.provenance
        review = {
            "labels": str(self.labels_path),
            "video": str(self.video_path),
            "edits": copy.deepcopy(self._ops[: self._done]),
            "edited_frames": edited_frames,
            "index_shift": list(state.shift),
            "rig": "given" if self._rig_given else "stored",
            "index_confidence_before": _finite_or_none(header.index_confidence),
            "input_provenance": original,
        }
        extra = {"method": header.method, "video": str(self.video_path.resolve()), _PROVENANCE_KEY: review}
        record = provenance(extra=extra)
        dropped_beam = 0
        retriangulated = 0
        area_all = np.empty(self.n_frames)
        glottis = np.uint8(LABEL_CODES["glottis"])
        rig = self.rig
        review["lpu_turn_rad"] = list(self.lpu_turn_rad())
        with LabelsWriter(out_path, rig=rig, n_frames=self.n_frames, method=header.method, fps=header.fps,
                          provenance_record=record, frames_fingerprint=header.frames_fingerprint) as writer:
            for a in range(0, self.n_frames, _SAVE_CHUNK_FRAMES):
                b = min(a + _SAVE_CHUNK_FRAMES, self.n_frames)
                c = self._corrected(a, b)
                keep = c["accepted"]
                dropped_beam += int((c["labelled"] & ~keep).sum())
                if self._needs_retriangulation():
                    retriangulated += b - a
                else:
                    retriangulated += sum(
                        1 for i in range(a, b) if i in state.frames and state.frames[i].added
                    )
                uv = np.where(keep[..., None], c["uv_px"], np.nan)
                writer.tracks(
                    a,
                    Tracks(
                        uv_px=uv,
                        xyz_mm=np.where(keep[..., None], c["xyz_mm"], np.nan),
                        valid=keep,
                        residual_px=c["residual_px"],
                        gap_mm=c["gap_mm"],
                        start_frame=header.start_frame,
                    ),
                )
                masks = np.asarray(self._file["labels"][a:b]) == glottis
                area = np.asarray(self._file["glottal_area_px"][a:b], dtype=np.float64).copy()
                midline = np.asarray(self._file["glottal_midline_px"][a:b], dtype=np.float64).copy()
                for i in range(a, b):
                    edits = state.frames.get(i)
                    if edits is not None and edits.mask is not None:
                        masks[i - a] = edits.mask
                        area[i - a] = float(edits.mask.sum())
                        midline[i - a] = glottal_midline(edits.mask)
                writer.segmentation(a, masks, area, midline)
                area_all[a:b] = area
                if progress is not None:
                    progress(b, self.n_frames)
            review["dropped_off_grid"] = self._off_grid_dots()
            review["dropped_off_beam"] = dropped_beam
            review["retriangulated_frames"] = retriangulated
            writer.set_provenance(record)  # with the counts found while writing
            glottis_edited = any(e.mask is not None for e in state.frames.values())
            closed = (
                int(np.nanargmin(area_all))
                if glottis_edited and np.isfinite(area_all).any()
                else header.closed_frame
            )
            correction = self.lpu_correction_rad()
            turned = any(correction)
            return writer.close(
                start_frame=header.start_frame,
                roi_mask=np.asarray(self._file["roi_mask"][...], dtype=bool),
                threshold=header.glottis_threshold,
                closed_frame=closed,
                corrected_rig=rig if turned else None,
                lpu_correction_rad=correction if turned else None,
                offset_confidence=_none_if_nan(header.offset_confidence),
                offset_margin=_none_if_nan(header.offset_margin),
                shape_confidence=_none_if_nan(header.shape_confidence),
                index_confidence=_none_if_nan(self.index_confidence()),
            )


def _none_if_nan(value: float) -> float | None:
    """None for NaN (an attribute the input did not have), the value otherwise (an infinite margin stays)."""
    return None if math.isnan(float(value)) else float(value)


def _depth_range_mm() -> tuple[float, float]:
    from vocalgrid.toolkit.geometry.rig import DEFAULT_DEPTH_RANGE_MM

    return (float(DEFAULT_DEPTH_RANGE_MM[0]), float(DEFAULT_DEPTH_RANGE_MM[1]))


def _recorded_video(labels_path: Path, record: dict[str, Any]) -> Path:
    """The video a labels file's provenance names, where it exists (as given, or beside the labels file)."""
    named = record.get("video") if isinstance(record, dict) else None
    if not isinstance(named, str) or not named:
        raise ValueError(
            f"{labels_path} records no video it was made from: give the video (a sequence .h5, .avi, .mp4 or "
            "a folder of frames) to review it"
        )
    path = Path(named)
    for candidate in (
        [path] if path.is_absolute() else [path, labels_path.parent / path, labels_path.parent / path.name]
    ):
        if candidate.exists():
            return candidate
    raise ValueError(
        f"{labels_path} was made from {named}, which is not there any more: give the video to review it"
    )
