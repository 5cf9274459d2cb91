"""Export a sequence in the layout of the public HLE dataset, so tools that read HLE can read our data.

The HLE layout is a video (``.avi``) or a folder of frames (``NNNNN.png``) plus one JSON file with the keys
``2DPoints`` (F × X × Y × 2, (x, y) px, NaN where a dot is not seen), ``3DPoints`` (F × N × 3, mm, camera
frame, N = X·Y in flat order, NaN where missing), ``GlottalSegmentation`` (per frame a polygon of (x, y)
points, ragged), ``GlottalMidline`` (F × 2 × 2, the two (x, y) endpoints) and ``Offset`` ([0, 0]: our grid
indices are the true beam indices); we add ``RecordedFrameRateHz``, which HLE readers ignore. JSON has no NaN; like the HLE files we write the ``NaN`` literal that
Python's ``json`` module reads.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from vocalgrid.toolkit.segmentation import glottal_midline

from ._files import atomic_path, atomic_write
from .sequence import LABEL_CODES, SequenceFile

__all__ = ["glottis_outline_and_midline", "hle_labels_document", "export_hle"]

#: Frame rate written into exported AVI files (players cannot show 4000 fps; AVI cannot even store it).
_AVI_PLAYBACK_FPS = 30.0


def glottis_outline_and_midline(glottis: np.ndarray) -> tuple[list[list[float]], list[list[float]]]:
    """Outline polygon of the largest glottis region and its least-squares midline, in (x, y) px.

    The midline is the line ``x = m·y + c`` fitted to the glottis pixels, between the region's lowest and
    highest rows (the HLE / Vocal3D definition). Empty lists / NaN endpoints for a closed glottis.
    """
    mask = np.asarray(glottis, dtype=np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return [], np.full((2, 2), np.nan).tolist()
    largest = max(contours, key=cv2.contourArea)
    outline = largest[:, 0, :].astype(float).tolist()
    return outline, glottal_midline(mask).tolist()


def hle_labels_document(seq: SequenceFile) -> dict[str, Any]:
    """The HLE JSON document of a ground-truth sequence (2-D / 3-D dots, glottis outline and midline)."""
    uv = seq.truth("beam_uv_px")
    xyz = seq.truth("beam_xyz_mm").copy()
    visible = seq.truth("beam_visible")
    xyz[~visible] = np.nan
    outlines, midlines = [], []
    for f in range(seq.n_frames):
        outline, midline = glottis_outline_and_midline(seq.truth("labels", f) == LABEL_CODES["glottis"])
        outlines.append(outline)
        midlines.append(midline)
    return {
        "2DPoints": uv.tolist(),
        "3DPoints": xyz.reshape(seq.n_frames, -1, 3).tolist(),
        "GlottalSegmentation": outlines,
        "GlottalMidline": midlines,
        "Offset": [0, 0],
        "RecordedFrameRateHz": seq.fps,
    }


def export_hle(
    sequence_path: os.PathLike[str] | str,
    out_dir: os.PathLike[str] | str,
    *,
    video: Literal["png", "avi"] = "png",
) -> list[Path]:
    """Write ``out_dir/<name>.json`` plus frames (``<name>/NNNNN.png`` or ``<name>.avi``); returns the paths.

    AVI frames are FFV1-coded (lossless; read by OpenCV, FFmpeg and common players).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(sequence_path).stem
    written: list[Path] = []
    with SequenceFile(sequence_path) as seq:
        document = hle_labels_document(seq)
        json_path = out / f"{name}.json"
        with atomic_write(json_path) as handle:
            json.dump(document, handle)
        written.append(json_path)
        height, width = seq.rig.camera.image_shape
        if video == "png":
            folder = out / name
            folder.mkdir(exist_ok=True)
            for f, frame in enumerate(seq.iter_frames()):
                path = folder / f"{f:05d}.png"
                atomic_path(path, lambda tmp, frame=frame: _imwrite(tmp, frame))
            written.append(folder)
        elif video == "avi":
            def write_avi(tmp: Path) -> None:
                # AVI cannot time-stamp 4000 fps (FFmpeg drops frames), so the file plays at a viewing rate;
                # the recorded rate is in the JSON (RecordedFrameRateHz).
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"FFV1"), _AVI_PLAYBACK_FPS, (width, height), isColor=False)
                if not writer.isOpened():
                    raise ValueError(f"OpenCV cannot write an FFV1 AVI to {tmp}")
                try:
                    for frame in seq.iter_frames():
                        writer.write(frame)
                finally:
                    writer.release()
                readable = _count_frames(tmp)
                if readable != seq.n_frames:
                    raise ValueError(f"{tmp}: the AVI holds {readable} readable frames instead of {seq.n_frames}")

            avi = out / f"{name}.avi"
            atomic_path(avi, write_avi)
            written.append(avi)
        else:
            raise ValueError(f"video must be 'png' or 'avi', got {video!r}")
    return written


def _count_frames(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    try:
        while capture.read()[0]:
            count += 1
    finally:
        capture.release()
    return count


def _imwrite(path: Path, frame: np.ndarray) -> None:
    if not cv2.imwrite(str(path), frame, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
        raise ValueError(f"OpenCV could not write {path}")
