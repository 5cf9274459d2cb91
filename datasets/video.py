"""Read a video for labelling: our sequence ``.h5``, an ``.avi`` / ``.mp4`` (any container OpenCV reads), a
folder of PNG frames (sorted by name) or a single image file (``.png``, ``.jpg``, ``.tif``, ``.bmp``: a
one-frame video). Frames come back as monochrome ``(F, H, W)`` uint8 arrays."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from vocalgrid.toolkit.geometry import Rig

from ._files import FileFormatError

__all__ = ["Video", "open_video", "read_video", "VIDEO_SUFFIXES", "IMAGE_SUFFIXES"]

logger = logging.getLogger(__name__)

#: Container suffixes read through OpenCV.
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")

#: Single-image suffixes read as a one-frame video.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass(frozen=True)
class Video:
    """A video in memory.

    Attributes
    ----------
    frames : (F, H, W) uint8 array
        Monochrome frames, ``frames[f, row, col]``.
    fps : float or None
        Recorded frame rate (Hz) where the file states it (sequence files); None otherwise (AVI/MP4 rates are
        playback rates, not the recording's).
    rig : Rig or None
        The rig stored with the video (sequence files), else None.
    source : str
        What was read (``"sequence"``, ``"video"``, ``"png"`` (a folder) or ``"image"`` (one image file)).
    """

    frames: np.ndarray
    fps: float | None
    rig: Rig | None
    source: str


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
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".png" and p.is_file())
    if not files:
        raise FileFormatError(folder, None, "the folder holds no .png frames")
    frames = []
    for i, path in enumerate(files):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FileFormatError(path, None, "not a readable PNG image")
        image = _to_grey_uint8(image, path)
        if frames and image.shape != frames[0].shape:
            raise FileFormatError(path, None, f"frame size {image.shape} differs from the first frame's {frames[0].shape} ({files[0].name})")
        frames.append(image)
        if progress is not None:
            progress(i + 1, len(files))
    return np.stack(frames)


def _read_image(path: Path, progress: Callable[[int, int], None] | None) -> np.ndarray:
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FileFormatError(path, None, "not a readable image")
    frame = _to_grey_uint8(image, path)
    if progress is not None:
        progress(1, 1)
    return frame[None]


def _read_container(path: Path, progress: Callable[[int, int], None] | None) -> np.ndarray:
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise FileFormatError(path, None, "OpenCV cannot open this video (unknown codec or not a video)")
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
    if not frames:
        raise FileFormatError(path, None, "no readable frames (empty, truncated or an unsupported codec)")
    return np.stack(frames)


def open_video(path: os.PathLike[str] | str, *, progress: Callable[[int, int], None] | None = None) -> Video:
    """Read a whole video into memory.

    Parameters
    ----------
    path : path
        A sequence file (``.h5``), a video container (:data:`VIDEO_SUFFIXES`), a folder of ``.png`` frames or
        one image file (:data:`IMAGE_SUFFIXES`, a one-frame video).
    progress : callable, optional
        ``progress(done, total)`` while reading frames.

    Returns
    -------
    Video

    Raises
    ------
    FileFormatError
        For a missing, unreadable or empty video, frames of different sizes, or an unknown kind of file.
    """
    path = Path(path)
    if path.is_dir():
        return Video(frames=_read_png_folder(path, progress), fps=None, rig=None, source="png")
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        from .sequence import SequenceFile

        with SequenceFile(path) as seq:
            if seq.n_frames == 0:
                raise FileFormatError(path, "frames", "the sequence holds no frames")
            frames = seq.frames()
            if progress is not None:
                progress(seq.n_frames, seq.n_frames)
            return Video(frames=frames, fps=seq.fps, rig=seq.rig, source="sequence")
    if suffix in VIDEO_SUFFIXES:
        return Video(frames=_read_container(path, progress), fps=None, rig=None, source="video")
    if suffix in IMAGE_SUFFIXES:
        return Video(frames=_read_image(path, progress), fps=None, rig=None, source="image")
    if not path.exists():
        raise FileFormatError(path, None, "no such file or folder")
    raise FileFormatError(
        path, None,
        f"unknown video kind {suffix!r}: give a sequence .h5, one of {', '.join(VIDEO_SUFFIXES)}, a folder of .png frames "
        f"or one image ({', '.join(IMAGE_SUFFIXES)})",
    )


def read_video(path: os.PathLike[str] | str) -> np.ndarray:
    """The frames of a video (``.h5``, ``.avi``/``.mp4``, a PNG folder or one image) as ``(F, H, W)`` uint8."""
    return open_video(path).frames
