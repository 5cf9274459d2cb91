"""Segment the glottis in image files or a video file and write one mask per image / frame (the runner behind
``vocalgrid segment``; the algorithms are :mod:`vocalgrid.toolkit.segmentation`).

Inputs are image files (PNG, JPEG, BMP, TIFF; grey, RGB or RGBA, 8 or 16 bit), folders of them (sorted by
name; BAGLS masks ``*_seg.png`` in the folder are skipped), or one video (``.avi``/``.mp4``/``.mkv``/``.mov``
or a sequence ``.h5``). Images are segmented one by one (single-frame method); a video's frames together
(``mode="auto"`` → the video method). Masks are uint8 0/255 PNGs: ``<stem>_seg.png`` for images (the BAGLS
naming), ``NNNNN_seg.png`` (5-digit frame number from 0) for a video.

No argparse and no printing here: the command prints what :func:`segment_files` returns.
"""

from __future__ import annotations

import glob
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.files import atomic_path, check_output_folder, refuse_input_as_output
from vocalgrid.datasets.images import read_image_file, write_image_file
from vocalgrid.datasets.video import VIDEO_SUFFIXES, open_video
from vocalgrid.toolkit.segmentation import SEGMENTATION_MODES, segment_glottis, segment_glottis_frame

__all__ = [
    "IMAGE_SUFFIXES",
    "SegmentedItem",
    "SegmentReport",
    "find_inputs",
    "read_segmentation_image",
    "read_image",
    "segment_files",
    "summary_dict",
]

#: Image suffixes read as single frames.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Video inputs: OpenCV containers and sequence files.
VIDEO_INPUT_SUFFIXES = (*VIDEO_SUFFIXES, ".h5", ".hdf5")
#: Suffix of a mask file's stem (BAGLS naming).
MASK_SUFFIX = "_seg"


@dataclass(frozen=True)
class SegmentedItem:
    """One segmented image or video frame.

    Attributes
    ----------
    source : str
        The image file, or ``"<video>#<frame>"``.
    mask_path : str
        The mask written.
    area_px : int
        Glottis pixels.
    found : bool
        Whether a glottis was found.
    """

    source: str
    mask_path: str
    area_px: int
    found: bool


@dataclass(frozen=True)
class SegmentReport:
    """What :func:`segment_files` did.

    Attributes
    ----------
    kind : str
        ``"images"`` or ``"video"``.
    mode : str
        The segmentation method used (``frame``, ``video`` or ``laser``).
    out_dir : str
        Folder of the masks.
    items : tuple of SegmentedItem
        Per image / frame, in order.
    seconds : float
        Wall time of reading, segmenting and writing.
    video : str or None
        The video read (``kind == "video"``).
    """

    kind: str
    mode: str
    out_dir: str
    items: tuple[SegmentedItem, ...]
    seconds: float
    video: str | None = None

    @property
    def glottal_area_px(self) -> np.ndarray:
        """Glottal area waveform (px per image / frame, in order)."""
        return np.array([item.area_px for item in self.items], dtype=np.int64)

    @property
    def n_found(self) -> int:
        return sum(item.found for item in self.items)


def read_segmentation_image(path: os.PathLike[str] | str) -> np.ndarray:
    """An image file as ``(H, W)`` grey or ``(H, W, 3)`` RGB (uint8 or uint16), what the glottis segmentation
    of single images takes; colour PNGs whose three channels are equal come back grey. (Calibration images are
    read grey: :func:`vocalgrid.datasets.images.read_grey_image`, ``vocalgrid.read_grey_image``.)

    Raises
    ------
    FileFormatError
        For a missing or unreadable image, or an unsupported channel count.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    image = read_image_file(path)  # a frame over the size limit is refused from its header
    if image is None:
        raise FileFormatError(path, None, "not a readable image")
    if image.dtype not in (np.uint8, np.uint16):
        raise FileFormatError(path, None, f"images must be 8- or 16-bit, got {image.dtype}")
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        elif image.shape[2] in (3, 4):
            image = np.ascontiguousarray(image[:, :, 2::-1])  # BGR(A) → RGB
            if np.array_equal(image[:, :, 0], image[:, :, 1]) and np.array_equal(
                image[:, :, 1], image[:, :, 2]
            ):
                image = image[:, :, 0]
        else:
            raise FileFormatError(path, None, f"images with {image.shape[2]} channels are not supported")
    if min(image.shape[:2]) < 8:
        raise FileFormatError(
            path, None, f"image of {image.shape[1]}x{image.shape[0]} px is too small (at least 8x8)"
        )
    return image


#: The old name of :func:`read_segmentation_image` (kept for one release; ``vocalgrid.read_image`` is another
#: reader, the grey one, under its own old name).
read_image = read_segmentation_image


def find_inputs(inputs: Sequence[os.PathLike[str] | str]) -> tuple[str, list[Path]]:
    """Sort the inputs out: ``("video", [video])`` or ``("images", [image, ...])``.

    Raises
    ------
    FileFormatError
        For a missing input, an unknown kind of file or a folder without images.
    ValueError
        For no inputs, a video mixed with other inputs, or two images with the same stem.
    """
    if not inputs:
        raise ValueError("no input given: name image files, a folder of images, or one video")
    images: list[Path] = []
    videos: list[Path] = []
    for item in map(Path, inputs):
        if item.is_dir():
            found = sorted(
                p
                for p in item.iterdir()
                if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith(MASK_SUFFIX)
            )
            if not found:
                raise FileFormatError(
                    item,
                    None,
                    f"the folder holds no images ({', '.join(IMAGE_SUFFIXES)}; *{MASK_SUFFIX} masks are "
                    "skipped)",
                )
            images.extend(found)
        elif not item.exists():
            raise FileFormatError(item, None, "no such file or folder")
        elif item.suffix.lower() in VIDEO_INPUT_SUFFIXES:
            videos.append(item)
        elif item.suffix.lower() in IMAGE_SUFFIXES:
            images.append(item)
        else:
            raise FileFormatError(
                item,
                None,
                f"unknown kind of input {item.suffix!r}: give images ({', '.join(IMAGE_SUFFIXES)}), a folder "
                f"of them, or a video ({', '.join(VIDEO_INPUT_SUFFIXES)})",
            )
    if videos:
        if len(videos) > 1 or images:
            raise ValueError(
                "give one video alone, or images / folders of images (not both, not several videos)"
            )
        return "video", videos
    stems: dict[str, Path] = {}
    for path in images:
        if path.stem in stems and stems[path.stem] != path:
            raise ValueError(
                f"two inputs would write the same mask {path.stem}{MASK_SUFFIX}.png: {stems[path.stem]} and "
                f"{path}"
            )
        stems[path.stem] = path
    return "images", list(dict.fromkeys(images))


def _write_mask(path: Path, mask: np.ndarray) -> None:
    def write(tmp: Path) -> None:
        if not write_image_file(tmp, np.where(mask, 255, 0).astype(np.uint8)):
            raise FileFormatError(path, None, "cannot write the mask (is the folder writable?)")

    atomic_path(path, write)  # a link in the folder is replaced, never written through


def segment_files(
    inputs: Sequence[os.PathLike[str] | str],
    out_dir: os.PathLike[str] | str,
    *,
    mode: str = "auto",
    progress: Callable[[int, int], None] | None = None,
) -> SegmentReport:
    """Segment the glottis in images or a video and write ``out_dir/<stem>_seg.png`` (images) or
    ``out_dir/NNNNN_seg.png`` (video frames), uint8 0/255.

    Parameters
    ----------
    inputs : paths
        Image files and folders of images, or one video (module docstring).
    out_dir : path
        Created if missing. A mask that would replace one of the input folder's own files is refused.
    mode : {"auto", "frame", "video", "laser"}
        Method (:func:`vocalgrid.toolkit.segmentation.segment_glottis`); images always use ``frame``.
    progress : callable, optional
        ``progress(done, total)`` over the images / frames.

    Returns
    -------
    SegmentReport

    Raises
    ------
    FileFormatError, ValueError
        For bad inputs (see :func:`find_inputs`), an unknown mode or ``video`` / ``laser`` mode for images.
    """
    if mode not in SEGMENTATION_MODES:
        raise ValueError(f"mode must be one of {', '.join(SEGMENTATION_MODES)}, got {mode!r}")
    started = time.perf_counter()
    kind, paths = find_inputs(inputs)
    out = Path(out_dir)
    names = (
        [glob.escape(f"{path.stem}{MASK_SUFFIX}.png") for path in paths]
        if kind == "images"
        else [f"[0-9]*{MASK_SUFFIX}.png"]
    )
    refuse_input_as_output(
        out, [(f"an input {'image' if kind == 'images' else 'video'}", path) for path in paths], writes=names
    )
    if out.exists() and not out.is_dir():
        raise FileFormatError(out, None, "--out must be a folder, and this is a file")
    check_output_folder(
        out
    )  # a folder that cannot be made or written (permission, read-only file system) before any work
    items: list[SegmentedItem] = []
    if kind == "images":
        if mode in ("video", "laser"):
            raise ValueError(
                f"mode {mode!r} needs a video; images are segmented one by one (mode 'frame' or 'auto')"
            )
        targets = [out / f"{path.stem}{MASK_SUFFIX}.png" for path in paths]
        for path, target in zip(paths, targets):
            if target.exists() and target.resolve().parent == path.resolve().parent:
                raise ValueError(
                    f"{target} lies beside the input {path.name} and would be overwritten: choose another "
                    "--out folder"
                )
        out.mkdir(parents=True, exist_ok=True)
        for i, (path, target) in enumerate(zip(paths, targets)):
            result = segment_glottis_frame(read_segmentation_image(path))
            _write_mask(target, result.mask)
            items.append(
                SegmentedItem(
                    source=str(path), mask_path=str(target), area_px=result.area_px, found=result.found
                )
            )
            if progress is not None:
                progress(i + 1, len(paths))
        return SegmentReport(
            kind=kind,
            mode="frame",
            out_dir=str(out),
            items=tuple(items),
            seconds=time.perf_counter() - started,
        )
    video_path = paths[0]
    frames = open_video(video_path).frames
    segmentation = segment_glottis(frames, mode=mode, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    for f, mask in enumerate(segmentation.masks):
        target = out / f"{f:05d}{MASK_SUFFIX}.png"
        _write_mask(target, mask)
        items.append(
            SegmentedItem(
                source=f"{video_path}#{f}",
                mask_path=str(target),
                area_px=int(mask.sum()),
                found=bool(mask.any()),
            )
        )
    return SegmentReport(
        kind=kind,
        mode=segmentation.mode,
        out_dir=str(out),
        items=tuple(items),
        seconds=time.perf_counter() - started,
        video=str(video_path),
    )


def summary_dict(report: SegmentReport) -> dict:
    """The JSON summary: counts, timing, per image (area, found) and, for a video, the glottal area
    waveform."""
    n = len(report.items)
    summary: dict = {
        "kind": report.kind,
        "mode": report.mode,
        "out": report.out_dir,
        "count": n,
        "found": report.n_found,
        "seconds": report.seconds,
        "ms_per_frame": 1000.0 * report.seconds / max(n, 1),
    }
    if report.kind == "video":
        summary["video"] = report.video
        summary["glottal_area_px"] = report.glottal_area_px.tolist()
        summary["masks"] = [item.mask_path for item in report.items]
    else:
        summary["images"] = [
            {"image": item.source, "mask": item.mask_path, "area_px": item.area_px, "found": item.found}
            for item in report.items
        ]
    return summary
