"""Read a video for labelling: our sequence ``.h5``, an ``.avi`` / ``.mp4`` (any container OpenCV reads), a
folder of PNG frames (sorted by name; masks named ``*_seg.png``, as ``vocalgrid segment`` writes them, are not
frames and are skipped) or a single image file (``.png``, ``.jpg``, ``.tif``, ``.bmp``: a
one-frame video). Frames come back as monochrome ``(F, H, W)`` uint8 arrays.

``open_video(path)`` reads the whole video into memory; ``open_video(path, lazy=True)`` returns a
:class:`FrameSource` in ``Video.frames`` instead: ``len()``, ``shape``, indexing (``frames[i]``,
``frames[a:b]``) and :meth:`FrameSource.iter_chunks` read frames on demand, so a long recording is never
held whole (``np.asarray(source)`` still gives the whole array where a caller wants it)."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import cv2
import numpy as np
from vocalgrid.toolkit.geometry import Rig, frame_size_problem

from .files import FileFormatError
from .frame_rate import stated_frame_rate
from .images import OpenCVName, read_image_file

__all__ = ["Video", "FrameSource", "open_video", "read_video", "VIDEO_SUFFIXES", "IMAGE_SUFFIXES"]

logger = logging.getLogger(__name__)

#: Container suffixes read through OpenCV.
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")

#: Single-image suffixes read as a one-frame video.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")

#: Stem suffix of glottis mask files (``vocalgrid segment``, the BAGLS naming): never read as frames.
MASK_STEM_SUFFIX = "_seg"


@dataclass(frozen=True)
class Video:
    """A video in memory.

    Attributes
    ----------
    frames : (F, H, W) uint8 array, or FrameSource
        Monochrome frames, ``frames[f, row, col]`` (a lazy :class:`FrameSource` from ``open_video(...,
        lazy=True)``).
    fps : float or None
        Recorded frame rate (Hz) where the input states it (:mod:`vocalgrid.datasets.frame_rate`: a sequence's
        ``frames.attrs.fps``, the ``RecordedFrameRateHz`` of an HLE labels JSON beside the video, a container
        rate above the playback rates); None otherwise.
    rig : Rig or None
        The rig stored with the video (sequence files), else None.
    source : str
        What was read (``"sequence"``, ``"video"``, ``"png"`` (a folder) or ``"image"`` (one image file)).
    fps_note : str or None
        Where ``fps`` came from, or why the input states none (e.g. a container's playback rate).
    """

    frames: np.ndarray | FrameSource
    fps: float | None
    rig: Rig | None
    source: str
    fps_note: str | None = None


def _frame_files(folder: Path) -> list[Path]:
    """The PNG frames of a folder, sorted by name: ``*_seg.png`` masks are not frames."""
    files = sorted(
        p
        for p in folder.iterdir()
        if p.suffix.lower() == ".png" and not p.stem.endswith(MASK_STEM_SUFFIX) and p.is_file()
    )
    if not files:
        raise FileFormatError(
            folder, None, f"the folder holds no .png frames (*{MASK_STEM_SUFFIX}.png masks are not frames)"
        )
    return files


def _rate(path: Path, kind: str) -> dict[str, object]:
    fps, note = stated_frame_rate(path, kind)
    return {"fps": fps, "fps_note": note}


def _to_grey_uint8(image: np.ndarray, path: Path) -> np.ndarray:
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        elif image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif image.shape[2] == 1:
            image = image[:, :, 0]
        else:
            raise FileFormatError(path, None, f"frames with {image.shape[2]} channels are not supported")
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)  # 16-bit → 8-bit grey levels
    elif image.dtype != np.uint8:
        raise FileFormatError(path, None, f"frames must be 8- or 16-bit, got {image.dtype}")
    return image


def _read_png_folder(folder: Path, progress: Callable[[int, int], None] | None) -> np.ndarray:
    files = _frame_files(folder)
    frames = []
    for i, path in enumerate(files):
        image = read_image_file(path)
        if image is None:
            raise FileFormatError(path, None, "not a readable PNG image")
        image = _to_grey_uint8(image, path)
        if frames and image.shape != frames[0].shape:
            raise FileFormatError(
                path,
                None,
                f"frame size {image.shape} differs from the first frame's {frames[0].shape} "
                f"({files[0].name})",
            )
        frames.append(image)
        if progress is not None:
            progress(i + 1, len(files))
    return np.stack(frames)


def _read_image(path: Path, progress: Callable[[int, int], None] | None) -> np.ndarray:
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    image = read_image_file(path)
    if image is None:
        raise FileFormatError(path, None, "not a readable image")
    frame = _to_grey_uint8(image, path)
    if progress is not None:
        progress(1, 1)
    return frame[None]


def _read_container(path: Path, progress: Callable[[int, int], None] | None) -> np.ndarray:
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    name = OpenCVName(path)
    capture = cv2.VideoCapture(name.name)
    if not capture.isOpened():
        name.close()
        raise FileFormatError(path, None, "OpenCV cannot open this video (unknown codec or not a video)")
    _check_container_frame_size(capture, path, name)
    total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
    frames = []
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                break
            frames.append(_to_grey_uint8(image, path))
            if progress is not None:
                progress(len(frames), max(total, len(frames)))
    finally:
        capture.release()
        name.close()
    if not frames:
        raise FileFormatError(path, None, "no readable frames (empty, truncated or an unsupported codec)")
    return np.stack(frames)


def _check_container_frame_size(
    capture: cv2.VideoCapture, path: Path, name: OpenCVName | None = None
) -> None:
    """Refuse a container whose frames are over the size limit (:func:`frame_size_problem`) before decoding
    one."""
    problem = frame_size_problem(
        int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    )
    if problem is not None:
        capture.release()
        if name is not None:
            name.close()
        raise FileFormatError(path, None, f"{problem}; refused before decoding it")


class FrameSource:
    """Frames of a video file read on demand: an array-like ``(F, H, W)`` uint8 video.

    ``len(source)``, ``source.shape``, ``source[i]`` (H, W), ``source[a:b]`` / ``source[[i, j]]``
    (n, H, W), :meth:`iter_chunks` and ``np.asarray(source)`` (everything, into memory). Sequence files
    are read through HDF5 (per-frame chunks), containers through OpenCV (sequentially: a read behind the
    current position re-opens the file; the frame count is found by one decoding pass at opening, since
    container headers are not trusted), PNG folders one file per frame.
    """

    dtype = np.dtype(np.uint8)
    ndim = 3

    def __init__(
        self,
        path: Path,
        n_frames: int,
        frame_shape: tuple[int, int],
        read: Callable[[int, int], np.ndarray],
        close: Callable[[], None] | None = None,
    ) -> None:
        self.path = path
        self._n = int(n_frames)
        self._frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
        self._read = read
        self._close = close

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self._n, *self._frame_shape)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index: object) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            i = int(index)
            if i < 0:
                i += self._n
            if not 0 <= i < self._n:
                raise IndexError(f"frame {index} outside a video of {self._n} frames")
            return self._read(i, i + 1)[0]
        if isinstance(index, slice):
            start, stop, step = index.indices(self._n)
            if step == 1:
                return (
                    self._read(start, max(start, stop))
                    if stop > start
                    else np.zeros((0, *self._frame_shape), np.uint8)
                )
            return (
                np.stack([self[i] for i in range(start, stop, step)])
                if len(range(start, stop, step))
                else np.zeros((0, *self._frame_shape), np.uint8)
            )
        picks = np.asarray(index)
        if picks.dtype == bool:
            picks = np.flatnonzero(picks)
        return (
            np.stack([self[int(i)] for i in picks.ravel()])
            if picks.size
            else np.zeros((0, *self._frame_shape), np.uint8)
        )

    def iter_chunks(self, chunk_frames: int = 256) -> Iterator[tuple[int, np.ndarray]]:
        """``(start, frames[start : start + chunk_frames])`` over the whole video, in order."""
        if chunk_frames < 1:
            raise ValueError(f"chunk_frames must be at least 1, got {chunk_frames}")
        for start in range(0, self._n, chunk_frames):
            yield start, self._read(start, min(start + chunk_frames, self._n))

    def __iter__(self) -> Iterator[np.ndarray]:
        for _, chunk in self.iter_chunks(64):
            yield from chunk

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        whole = self._read(0, self._n)
        return whole if dtype is None else whole.astype(dtype)

    def close(self) -> None:
        if self._close is not None:
            self._close()
            self._close = None

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def _lazy_sequence(path: Path) -> tuple[FrameSource, float, Rig]:
    from .sequence import SequenceFile

    seq = SequenceFile(path)
    if seq.n_frames == 0:
        seq.close()
        raise FileFormatError(path, "frames", "the sequence holds no frames")
    problem = frame_size_problem(seq.rig.camera.width_px, seq.rig.camera.height_px)
    if problem is not None:
        seq.close()
        raise FileFormatError(path, "frames", problem)
    return (
        FrameSource(path, seq.n_frames, seq.rig.camera.image_shape, lambda a, b: seq.frames(a, b), seq.close),
        seq.fps,
        seq.rig,
    )


def _lazy_png_folder(folder: Path) -> FrameSource:
    files = _frame_files(folder)

    def load(path: Path) -> np.ndarray:
        image = read_image_file(path)
        if image is None:
            raise FileFormatError(path, None, "not a readable PNG image")
        return _to_grey_uint8(image, path)

    first = load(files[0])

    def read(a: int, b: int) -> np.ndarray:
        out = np.empty((b - a, *first.shape), np.uint8)
        for k, path in enumerate(files[a:b]):
            image = load(path)
            if image.shape != first.shape:
                raise FileFormatError(
                    path,
                    None,
                    f"frame size {image.shape} differs from the first frame's {first.shape} "
                    f"({files[0].name})",
                )
            out[k] = image
        return out

    return FrameSource(folder, len(files), first.shape, read)


class _ContainerReader:
    """Sequential OpenCV reading with a position, re-opened for reads behind it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._capture: cv2.VideoCapture | None = None
        self._position = 0
        self._name = OpenCVName(
            path
        )  # a name OpenCV can take (a link for a name that is not UTF-8), kept while open
        count, shape = 0, None
        capture = self._open()
        try:
            ok, image = capture.read()
            while ok:
                if shape is None:
                    shape = _to_grey_uint8(image, path).shape
                count += 1
                ok = capture.grab()
        finally:
            capture.release()
        if count == 0 or shape is None:
            raise FileFormatError(path, None, "no readable frames (empty, truncated or an unsupported codec)")
        self.n_frames, self.frame_shape = count, shape

    def _open(self) -> cv2.VideoCapture:
        capture = cv2.VideoCapture(self._name.name)
        if not capture.isOpened():
            raise FileFormatError(
                self.path, None, "OpenCV cannot open this video (unknown codec or not a video)"
            )
        _check_container_frame_size(capture, self.path)
        return capture

    def read(self, a: int, b: int) -> np.ndarray:
        if self._capture is None or a < self._position:
            self.close()
            self._capture, self._position = self._open(), 0
        while self._position < a:
            if not self._capture.grab():
                raise FileFormatError(
                    self.path, None, f"frame {self._position} cannot be read (truncated video?)"
                )
            self._position += 1
        out = np.empty((b - a, *self.frame_shape), np.uint8)
        for k in range(b - a):
            ok, image = self._capture.read()
            if not ok:
                raise FileFormatError(self.path, None, f"frame {a + k} cannot be read (truncated video?)")
            out[k] = _to_grey_uint8(image, self.path)
            self._position += 1
        return out

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


def open_video(
    path: os.PathLike[str] | str, *, progress: Callable[[int, int], None] | None = None, lazy: bool = False
) -> Video:
    """Read a whole video into memory, or (``lazy=True``) open it for reading frames on demand.

    Parameters
    ----------
    path : path
        A sequence file (``.h5``), a video container (:data:`VIDEO_SUFFIXES`), a folder of ``.png`` frames or
        one image file (:data:`IMAGE_SUFFIXES`, a one-frame video).
    progress : callable, optional
        ``progress(done, total)`` while reading frames (not used when ``lazy``).
    lazy : bool
        Return a :class:`FrameSource` as ``Video.frames`` (bounded memory, any length) instead of an array.

    Returns
    -------
    Video
        ``frames`` (F, H, W) uint8 (or a :class:`FrameSource` when ``lazy``), ``fps`` (Hz, None where the
        input states none), the stored ``rig`` (sequence files; else None) and the ``source`` kind read.

    Raises
    ------
    FileFormatError
        For a missing, unreadable or empty video, frames of different sizes, or an unknown kind of file.

    Examples
    --------
    A folder of three PNG frames:

    >>> import os
    >>> import cv2
    >>> os.makedirs("frames")
    >>> for i in range(3):
    ...     _ = cv2.imwrite(f"frames/frame-{i:03d}.png", np.full((32, 48), 10 * i, np.uint8))
    >>> video = vg.open_video("frames")
    >>> video.frames.shape, video.frames.dtype.name, video.source, video.rig is None
    ((3, 32, 48), 'uint8', 'png', True)
    >>> video.frames[:, 0, 0].tolist()
    [0, 10, 20]
    """
    path = Path(path)
    if lazy:
        return _open_lazy(path)
    if path.is_dir():
        return Video(frames=_read_png_folder(path, progress), rig=None, source="png", **_rate(path, "png"))
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        from .sequence import SequenceFile

        with SequenceFile(path) as seq:
            if seq.n_frames == 0:
                raise FileFormatError(path, "frames", "the sequence holds no frames")
            problem = frame_size_problem(seq.rig.camera.width_px, seq.rig.camera.height_px)
            if problem is not None:
                raise FileFormatError(path, "frames", problem)
            frames = seq.frames()
            if progress is not None:
                progress(seq.n_frames, seq.n_frames)
            return Video(
                frames=frames,
                fps=seq.fps,
                rig=seq.rig,
                source="sequence",
                fps_note=f"frames.attrs.fps of {path.name}",
            )
    if suffix in VIDEO_SUFFIXES:
        return Video(frames=_read_container(path, progress), rig=None, source="video", **_rate(path, "video"))
    if suffix in IMAGE_SUFFIXES:
        return Video(frames=_read_image(path, progress), rig=None, source="image", **_rate(path, "image"))
    _unknown_kind(path, suffix)


def _open_lazy(path: Path) -> Video:
    if path.is_dir():
        return Video(frames=_lazy_png_folder(path), rig=None, source="png", **_rate(path, "png"))
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        source, fps, rig = _lazy_sequence(path)
        return Video(
            frames=source, fps=fps, rig=rig, source="sequence", fps_note=f"frames.attrs.fps of {path.name}"
        )
    if suffix in VIDEO_SUFFIXES:
        if not path.is_file():
            raise FileFormatError(path, None, "no such file")
        reader = _ContainerReader(path)
        return Video(
            frames=FrameSource(path, reader.n_frames, reader.frame_shape, reader.read, reader.close),
            rig=None,
            source="video",
            **_rate(path, "video"),
        )
    if suffix in IMAGE_SUFFIXES:
        frame = _read_image(path, None)
        return Video(
            frames=FrameSource(path, 1, frame.shape[1:], lambda a, b: frame[a:b].copy()),
            rig=None,
            source="image",
            **_rate(path, "image"),
        )
    _unknown_kind(path, suffix)


def _unknown_kind(path: Path, suffix: str) -> NoReturn:
    if not path.exists():
        raise FileFormatError(path, None, "no such file or folder")
    raise FileFormatError(
        path,
        None,
        f"unknown video kind {suffix!r}: give a sequence .h5, one of {', '.join(VIDEO_SUFFIXES)}, a folder "
        f"of .png frames or one image ({', '.join(IMAGE_SUFFIXES)})",
    )


def read_video(path: os.PathLike[str] | str) -> np.ndarray:
    """The frames of a video (``.h5``, ``.avi``/``.mp4``, a PNG folder or one image) as ``(F, H, W)`` uint8.

    Parameters
    ----------
    path : str or os.PathLike
        A sequence ``.h5``, a video container (:data:`VIDEO_SUFFIXES`), a folder of PNG frames or one image
        file (see :func:`open_video`).

    Returns
    -------
    (F, H, W) uint8 array
        Every frame, ``frames[f, row, col]``, read into memory (one frame, F = 1, for an image).

    Raises
    ------
    FileFormatError
        As :func:`open_video`.
    """
    return open_video(path).frames
