"""Writing pictures: RGB arrays to PNG and animated GIF files, atomically."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from vocalgrid.datasets.files import OutputPathError, atomic_path, check_output_file
from vocalgrid.datasets.images import can_write_image, write_image_file

__all__ = ["check_picture_path", "write_gif", "write_png"]


def check_picture_path(path: os.PathLike[str] | str) -> Path:
    """Check, before any drawing, that ``path`` names a picture OpenCV can write (``.png``, ``.jpg``, ...) in
    a writable place; creates its folder. Raises :class:`OutputPathError` (a ``ValueError``) naming the
    path."""
    path = Path(path)
    if not path.suffix:
        raise OutputPathError(path, "a picture needs a suffix that names its format, such as .png or .jpg")
    if not can_write_image(path):  # (OpenCV asked by the path's name crashes on a name that is not UTF-8)
        raise OutputPathError(path, f"cannot write pictures of the kind {path.suffix!r}: use .png or .jpg")
    return check_output_file(path)


#: zlib level of the PNG pictures :func:`write_png` writes.
_PNG_COMPRESSION = 3


def write_png(path: os.PathLike[str] | str, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB (or (H, W) grey) array as an image file; the suffix picks the format."""
    import cv2

    path = check_picture_path(path)
    image = np.asarray(rgb)
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image

    # PNG at zlib level 3: a third smaller than OpenCV's default for a CLAHE-equalised frame (the label
    # report's 768 × 1598 labels.png: 916 → 624 kB) for about 60 ms more
    params = (cv2.IMWRITE_PNG_COMPRESSION, _PNG_COMPRESSION) if path.suffix.lower() == ".png" else ()

    def write(tmp: Path) -> None:
        try:
            written = write_image_file(tmp, bgr, params)
        except cv2.error as error:
            raise OutputPathError(
                path, f"OpenCV could not write the picture ({str(error).strip().splitlines()[-1]})"
            ) from None
        if not written:
            raise OutputPathError(path, "OpenCV could not write the picture (is the suffix .png or .jpg?)")

    atomic_path(path, write)
    return path


def write_gif(path: os.PathLike[str] | str, frames: Iterable[np.ndarray], *, duration_ms: int = 80) -> Path:
    """Write RGB frames as a looping animated GIF.

    ``frames`` may be any iterable, such as a generator that renders each frame when it is asked for: the
    frames are then taken one at a time as the GIF is encoded, never all held as RGB pictures at once."""
    from PIL import Image  # Pillow comes with matplotlib

    frames = iter(frames)
    try:
        first = Image.fromarray(next(frames))
    except StopIteration:
        raise ValueError(f"{path}: a GIF needs at least one frame") from None
    rest = (Image.fromarray(frame) for frame in frames)
    atomic_path(
        Path(path),
        lambda tmp: first.save(
            tmp, format="GIF", save_all=True, append_images=rest, duration=duration_ms, loop=0
        ),
    )
    return Path(path)
