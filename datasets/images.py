"""Image and video files through OpenCV, safely: the bytes are read and written by Python, OpenCV only decodes
and encodes them, and a frame too large to work on is refused from the file's header, before it is decoded.

Why not ``cv2.imread`` / ``cv2.imwrite``: OpenCV's Python binding takes file names as UTF-8 text, and a name
that is not (a folder made from other bytes, ``fr\\xe9mes``, which Python holds with surrogate escapes)
crashes it with a segmentation fault instead of an error. Reading the bytes with Python takes every name the
system does. Video containers are opened by name (FFmpeg reads them), so :class:`OpenCVName` gives OpenCV a
name it can take: the path itself, or a symbolic link with an ASCII name in a temporary folder.

The size limit (:data:`vocalgrid.toolkit.geometry.FRAME_PIXELS_MAX`, 4096 × 4096 px, and a side of at most
:data:`~vocalgrid.toolkit.geometry.IMAGE_SIDE_RANGE_PX` 16384 px) is read from the header of a PNG, JPEG, TIFF
or BMP file, so a small file that claims a huge picture (a 270 KB PNG of 16000 × 16000 px) is refused at
once, without the gigabytes its decoding would take. Files of other formats are not decoded (they read as
unreadable, as ``cv2.imread`` reports a file it cannot decode).
"""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
from pathlib import Path
from typing import IO

import cv2
import numpy as np
from vocalgrid.toolkit.geometry import frame_size_problem

from .files import FileFormatError, unreadable_file_error

__all__ = [
    "read_grey_image",
    "read_image_file",
    "write_image_file",
    "image_file_size",
    "can_write_image",
    "opencv_can_take",
    "OpenCVName",
    "real_sample_frame",
]

#: Bytes an image file may hold beyond 8 per pixel (16-bit RGBA, uncompressed): metadata, ICC profiles, EXIF.
_SLACK_BYTES = 64 * 1024 * 1024
#: Most JPEG segments walked to find the frame header.
_JPEG_SEGMENTS = 1024


def opencv_can_take(path: os.PathLike[str] | str) -> bool:
    """Whether OpenCV can be given ``path`` by name: its text is valid UTF-8 (no surrogate-escaped bytes).

    Parameters
    ----------
    path : str or os.PathLike
        The file name.

    Returns
    -------
    bool
        True when ``os.fspath(path)`` encodes as UTF-8.
    """
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def image_file_size(path: os.PathLike[str] | str) -> tuple[int, int] | None:
    """``(width, height)`` in px from the header of a PNG, JPEG, TIFF or BMP file (``None``: none of those, or
    a header that does not say). Reads a few bytes; raises ``OSError`` where the file cannot be read.

    Parameters
    ----------
    path : str or os.PathLike
        The image file.

    Returns
    -------
    (int, int) or None
        ``(width_px, height_px)`` as the header states them (not checked against any limit).
    """
    with open(path, "rb") as handle:
        return _header_size(handle)


def read_grey_image(path: os.PathLike[str] | str) -> np.ndarray:
    """An image file as a (H, W) uint8 grey array (a colour file converted by OpenCV): what calibration
    views and board images are read as (``vocalgrid.read_grey_image``).

    Parameters
    ----------
    path : str or os.PathLike
        The image file (PNG, JPEG, TIFF, BMP, ...).

    Returns
    -------
    (H, W) uint8 array
        The grey levels, ``image[row, col]``.

    Raises
    ------
    FileFormatError
        (a ``ValueError``) naming the file, for a file that cannot be read or decoded, or whose header states
        a frame over the size limit (see :func:`read_image_file`).

    Examples
    --------
    >>> import cv2
    >>> colour = np.full((20, 30, 3), 90, np.uint8)  # a colour file of grey pixels
    >>> colour[:, 15:] = 200
    >>> _ = cv2.imwrite("board.png", colour)
    >>> grey = vg.read_grey_image("board.png")
    >>> grey.shape, grey.dtype.name, int(grey[0, 0]), int(grey[0, 29])
    ((20, 30), 'uint8', 90, 200)
    """
    image = read_image_file(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileFormatError(path, None, "not a readable image")
    return image


def read_image_file(path: os.PathLike[str] | str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """The image in ``path`` decoded by OpenCV with ``flags`` (as ``cv2.imread``, which it replaces: any file
    name works); ``None`` where the file is not a PNG, JPEG, TIFF or BMP image OpenCV decodes.

    Parameters
    ----------
    path : str or os.PathLike
        The image file.
    flags : int
        ``cv2.IMREAD_*`` flags (default ``IMREAD_UNCHANGED``: the stored depth and channels).

    Returns
    -------
    (H, W) or (H, W, C) array or None
        The decoded image, ``image[row, col]``, channels in OpenCV's BGR(A) order, dtype as stored (uint8 or
        uint16) unless ``flags`` converts it; ``None`` where it is not decoded.

    Raises
    ------
    FileFormatError
        For a file that cannot be read, or whose header states a frame over the size limit
        (:func:`vocalgrid.toolkit.geometry.frame_size_problem`): refused before it is decoded.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            size = _header_size(handle)
            if size is None:
                return None
            problem = frame_size_problem(*size)
            if problem is not None:
                raise FileFormatError(path, None, f"{problem}; refused before decoding it")
            most = size[0] * size[1] * 8 + _SLACK_BYTES
            if os.fstat(handle.fileno()).st_size > most:
                raise FileFormatError(
                    path,
                    None,
                    f"holds more bytes than any {size[0]} × {size[1]} px image needs "
                    f"(over {most:,}): not an image",
                )
            handle.seek(0)
            data = handle.read(most + 1)
    except OSError as error:
        raise unreadable_file_error(path, error, folder="is a folder, not an image file") from None
    if len(data) > most:
        raise FileFormatError(path, None, f"holds more bytes than any {size[0]} × {size[1]} px image needs "
                                          f"(over {most:,}): not an image")
    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error:
        return None


def can_write_image(path: os.PathLike[str] | str) -> bool:
    """Whether OpenCV has an encoder for ``path``'s suffix (``.png``, ``.jpg``, ...; as
    ``cv2.haveImageWriter``).

    Parameters
    ----------
    path : str or os.PathLike
        The file name; only its suffix (ASCII, case as given) matters.

    Returns
    -------
    bool
        True when OpenCV can write that format.
    """
    suffix = Path(path).suffix
    return suffix.isascii() and len(suffix) > 1 and cv2.haveImageWriter("image" + suffix)


def write_image_file(
    path: os.PathLike[str] | str, image: np.ndarray, params: list[int] | tuple[int, ...] = ()
) -> bool:
    """Encode ``image`` by ``path``'s suffix and write the bytes (as ``cv2.imwrite``, which it replaces: any
    file name works). Returns False where OpenCV has no encoder for the suffix or cannot encode the image;
    raises ``OSError`` where the file cannot be written (and ``cv2.error`` where OpenCV refuses the array, as
    ``cv2.imwrite`` does).

    Parameters
    ----------
    path : str or os.PathLike
        The target file; it is written in place (not atomically: see
        :func:`~vocalgrid.datasets.files.atomic_path`).
    image : (H, W) or (H, W, C) array
        ``image[row, col]``, channels in OpenCV's BGR(A) order; uint8 (or uint16 where the format holds it).
    params : sequence of int
        ``cv2.IMWRITE_*`` pairs passed to ``cv2.imencode`` (e.g. ``[cv2.IMWRITE_PNG_COMPRESSION, 1]``).

    Returns
    -------
    bool
        True when the file was written.
    """
    path = Path(path)
    if not can_write_image(path):
        return False
    ok, encoded = cv2.imencode(path.suffix, image, list(params))
    if not ok:
        return False
    with open(path, "wb") as handle:
        handle.write(encoded.tobytes())
    return True


class OpenCVName:
    """A name by which OpenCV (``cv2.VideoCapture``, ``cv2.VideoWriter``) can open ``path``: ``str(path)``
    itself where OpenCV can take it, else a symbolic link with an ASCII name in a temporary folder (removed by
    :meth:`close`, or on leaving a ``with`` block). The link may point to a file not written yet.

    Raises
    ------
    FileFormatError
        Where no such link can be made (then the file needs a name of UTF-8 text).
    """

    def __init__(self, path: os.PathLike[str] | str) -> None:
        self.path = Path(path)
        self._folder: str | None = None
        if opencv_can_take(self.path):
            self.name = str(self.path)
            return
        try:
            self._folder = tempfile.mkdtemp(prefix="vocalgrid-name-")
            link = os.path.join(
                self._folder, "file" + (self.path.suffix if self.path.suffix.isascii() else "")
            )
            os.symlink(os.fsencode(self.path.absolute()), link)
        except OSError as error:
            self.close()
            raise FileFormatError(
                self.path,
                None,
                f"OpenCV cannot open a file whose name is not UTF-8 text, and no link to it "
                f"could be made ({error.strerror or error}): rename it",
            ) from None
        if not opencv_can_take(link):
            self.close()
            raise FileFormatError(self.path, None, "OpenCV cannot open a file whose name is not UTF-8 text "
                                                   "(nor the temporary folder's): rename it")
        self.name = link

    def close(self) -> None:
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

    def __enter__(self) -> str:
        return self.name

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


# ------------------------------------------------------------------------------------------ headers


def _header_size(handle: IO[bytes]) -> tuple[int, int] | None:
    head = handle.read(32)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        if len(head) < 24 or head[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", head[16:24])
        return width, height
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(handle)
    if head.startswith(b"BM") and len(head) >= 26:
        (header_bytes,) = struct.unpack("<I", head[14:18])
        if header_bytes == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sides
            width, height = struct.unpack("<HH", head[18:22])
            return width, height
        width, height = struct.unpack("<ii", head[18:26])
        return abs(width), abs(height)  # a negative height: rows stored top-down
    if head[:4] in (b"II*\x00", b"MM\x00*") and len(head) >= 8:
        order = "<" if head[:2] == b"II" else ">"
        return _tiff_size(handle, order, struct.unpack(order + "I", head[4:8])[0])
    return None


def _jpeg_size(handle: IO[bytes]) -> tuple[int, int] | None:
    """The size in the first start-of-frame segment (SOF0 … SOF15 but DHT, JPG and DAC), walking the segments
    (at most :data:`_JPEG_SEGMENTS` of them: a real file has a few dozen before its frame header)."""
    handle.seek(2)
    for _ in range(_JPEG_SEGMENTS):
        byte = handle.read(1)
        if not byte:
            return None
        if byte != b"\xff":
            return None  # not at a marker: a damaged file
        marker = handle.read(1)
        while marker == b"\xff":  # fill bytes
            marker = handle.read(1)
        if not marker:
            return None
        code = marker[0]
        if code == 0x01 or 0xD0 <= code <= 0xD8:  # TEM, RSTn, SOI: no length
            continue
        if code in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        length_bytes = handle.read(2)
        if len(length_bytes) < 2:
            return None
        (length,) = struct.unpack(">H", length_bytes)
        if 0xC0 <= code <= 0xCF and code not in (0xC4, 0xC8, 0xCC):
            body = handle.read(5)
            if len(body) < 5:
                return None
            height, width = struct.unpack(">HH", body[1:5])
            return width, height
        if length < 2:
            return None
        handle.seek(length - 2, os.SEEK_CUR)
    return None


def _tiff_size(handle: IO[bytes], order: str, offset: int) -> tuple[int, int] | None:
    """ImageWidth (256) and ImageLength (257) of the first image file directory (at ``offset``)."""
    handle.seek(offset)
    count_bytes = handle.read(2)
    if len(count_bytes) < 2:
        return None
    (count,) = struct.unpack(order + "H", count_bytes)
    entries = handle.read(12 * count)
    sides: dict[int, int] = {}
    for k in range(len(entries) // 12):
        tag, kind, _n = struct.unpack(order + "HHI", entries[12 * k : 12 * k + 8])
        if tag in (256, 257):
            value = entries[12 * k + 8 : 12 * k + 12]
            sides[tag] = (
                struct.unpack(order + "H", value[:2])[0]
                if kind == 3
                else struct.unpack(order + "I", value)[0]
            )
    if 256 not in sides or 257 not in sides:
        return None
    return sides[256], sides[257]


def real_sample_frame() -> np.ndarray:
    """A real in-vivo frame of the HLE dataset shipped with the package ((512, 256) uint8; ``datasets/real/``,
    MIT, see its ``SOURCE.md``): what the simulator's realistic frames imitate, for pictures beside them.

    Returns
    -------
    (512, 256) uint8 array
        The grey frame, ``frame[row, col]`` (512 rows high, 256 columns wide).
    """
    from importlib import resources

    data = (resources.files("vocalgrid.datasets") / "real" / "hle-CF-gray.png").read_bytes()
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
