"""Writing pictures: RGB arrays to PNG and animated GIF files, atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from vocalgrid.datasets._files import atomic_path

__all__ = ["write_gif", "write_png"]


def write_png(path: os.PathLike[str] | str, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB (or (H, W) grey) array as an image file; the suffix picks the format."""
    import cv2

    path = Path(path)
    if not path.suffix:
        raise ValueError(f"picture {path} needs a suffix such as .png")
    image = np.asarray(rgb)
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), bgr):
            raise ValueError(f"could not write the picture {path} (is the suffix .png?)")

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_path(path, write)
    return path


def write_gif(path: os.PathLike[str] | str, frames: list[np.ndarray], *, duration_ms: int = 80) -> Path:
    """Write RGB frames as a looping animated GIF."""
    from PIL import Image  # Pillow comes with matplotlib

    images = [Image.fromarray(frame) for frame in frames]
    atomic_path(Path(path), lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0))
    return Path(path)
