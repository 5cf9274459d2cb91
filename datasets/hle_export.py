"""Export a sequence in the layout of the public HLE dataset, so tools that read HLE can read our data.

The HLE layout is a video (``.avi``) or a folder of frames (``NNNNN.png``) plus one JSON file with the keys
``2DPoints`` (F × X × Y × 2, (x, y) px, NaN where a dot is not seen), ``3DPoints`` (F × N × 3, mm, camera
frame, N = X·Y in flat order, NaN where missing), ``GlottalSegmentation`` (per frame a polygon of (x, y)
points, ragged), ``GlottalMidline`` (F × 2 × 2, the two (x, y) endpoints) and ``Offset`` ([0, 0]: our grid
indices are the true beam indices); we add ``RecordedFrameRateHz``, which HLE readers ignore. JSON has no NaN;
like the HLE files we write the ``NaN`` literal that Python's ``json`` module reads.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from vocalgrid.toolkit.segmentation.outline import glottis_outline_and_midline

from ._files import (
    OutputPathError,
    StagedFolder,
    atomic_path,
    atomic_write,
    check_output_folder,
    refuse_links_out_of,
)
from .images import OpenCVName, write_image_file
from .sequence import LABEL_CODES, SequenceFile

__all__ = [
    "hle_labels_document",
    "sequence_hle_document",
    "write_hle_json",
    "export_hle",
    "check_frames_folder",
]

#: Frame rate written into exported AVI files (players cannot show 4000 fps; AVI cannot even store it).
_AVI_PLAYBACK_FPS = 30.0


def hle_labels_document(
    beam_uv_px: np.ndarray,
    beam_xyz_mm: np.ndarray,
    glottis_masks: np.ndarray,
    *,
    fps: float | None = None,
    midline_px: np.ndarray | None = None,
    frames_fingerprint: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The HLE JSON document of per-frame dots and glottis masks: the one place that builds that layout.

    ``beam_uv_px`` (F, X, Y, 2) and ``beam_xyz_mm`` (F, X, Y, 3) carry NaN for beams without a dot;
    ``glottis_masks`` (F, H, W) bool. The outline is the largest glottis region's polygon; the midline is
    ``midline_px`` (F, 2, 2) when given (a labeller's own), else fitted to each mask. ``frames_fingerprint``
    (the video's) goes under ``vocalgrid_frames_fingerprint``, ``fps`` under ``RecordedFrameRateHz``, last.

    Parameters
    ----------
    beam_uv_px : (F, X, Y, 2) float array
        Dot of each beam per frame, ``(x, y)`` px (column, row); NaN where there is none.
    beam_xyz_mm : (F, X, Y, 3) float array
        Triangulated dot of each beam per frame, mm, camera frame; NaN where there is none.
    glottis_masks : (F, H, W) bool array
        Glottis mask of each frame, ``mask[row, col]``.
    fps : float, optional
        Keyword-only: the recording rate (Hz), stored as ``RecordedFrameRateHz``; omitted when ``None``.
    midline_px : (F, 2, 2) float array, optional
        Keyword-only: per frame ``[[x_top, y_top], [x_bottom, y_bottom]]`` px; default: fitted to each mask.
    frames_fingerprint : dict, optional
        Keyword-only: the video's :func:`~vocalgrid.datasets.fingerprint.frames_fingerprint`.

    Returns
    -------
    dict
        ``{"2DPoints": F × X × Y × 2, "3DPoints": F × X·Y × 3 (flat order n = x·Y + y), "GlottalSegmentation":
        F outlines of V × 2 (x, y) px, "GlottalMidline": F × 2 × 2, "Offset": [0, 0], ...}`` as nested lists,
        NaN kept as float NaN (write it with :func:`write_hle_json`).
    """
    n_frames = len(beam_uv_px)
    outlines, midlines = [], []
    for f in range(n_frames):
        outline, midline = glottis_outline_and_midline(glottis_masks[f])
        outlines.append(outline.tolist())
        midlines.append(midline.tolist())
    document: dict[str, Any] = {
        "2DPoints": np.asarray(beam_uv_px, dtype=float).tolist(),
        "3DPoints": np.asarray(beam_xyz_mm, dtype=float).reshape(n_frames, -1, 3).tolist(),
        "GlottalSegmentation": outlines,
        "GlottalMidline": midlines if midline_px is None else np.asarray(midline_px, dtype=float).tolist(),
        "Offset": [0, 0],
    }
    if frames_fingerprint is not None:
        from .fingerprint import HLE_FINGERPRINT_KEY

        document[HLE_FINGERPRINT_KEY] = frames_fingerprint
    if fps is not None:
        document["RecordedFrameRateHz"] = float(fps)
    return document


def sequence_hle_document(seq: SequenceFile) -> dict[str, Any]:
    """The HLE JSON document of a ground-truth sequence (true visible dots, true glottis).

    Parameters
    ----------
    seq : SequenceFile
        An open sequence with ground truth.

    Returns
    -------
    dict
        :func:`hle_labels_document` of the true dots (``gt/beam_uv_px``; ``gt/beam_xyz_mm`` NaN where the beam
        is not visible), the true glottis (label code 1) and the sequence's fps.
    """
    xyz = seq.truth("beam_xyz_mm").copy()
    xyz[~seq.truth("beam_visible")] = np.nan
    glottis = np.stack([seq.truth("labels", f) == LABEL_CODES["glottis"] for f in range(seq.n_frames)])
    return hle_labels_document(seq.truth("beam_uv_px"), xyz, glottis, fps=seq.fps)


def write_hle_json(path: os.PathLike[str] | str, document: dict[str, Any]) -> Path:
    """Write an HLE JSON document atomically. NaN is written as the bare ``NaN`` literal, as the HLE dataset's
    own files do (the one documented exception to strict JSON, see docs/format.md).

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.json`` file.
    document : dict
        JSON types plus float NaN / infinity (see :func:`hle_labels_document`).

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    path = Path(path)
    with atomic_write(path) as handle:
        json.dump(document, handle, allow_nan=True)
    return path


_FRAME_NAME = re.compile(r"[0-9]+\.png")


def check_frames_folder(out_dir: os.PathLike[str] | str, name: str) -> None:
    """Refuse, before any work, a frames folder ``out_dir/name`` that an export cannot replace as a whole: a
    link out of ``out_dir``, a file, or a folder that holds anything but frames (``NNNNN.png``) of an earlier
    export (those would be lost with it). :class:`OutputPathError`; nothing is touched.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The export folder.
    name : str
        The frames folder's name inside it (the sequence's stem).

    Raises
    ------
    OutputPathError
        ``out_dir/name`` is a link out of ``out_dir``, a file, or a folder holding entries other than
        ``NNNNN.png`` files.
    """
    out = Path(out_dir)
    refuse_links_out_of(out, (name,))  # the frames go there: never through a link out of the folder
    folder = out / name
    if (folder.exists() or folder.is_symlink()) and not folder.is_dir():
        raise OutputPathError(
            folder,
            "is a file, where the folder of the frames is to be written: remove it or choose another --out "
            "(nothing was written)",
        )
    if folder.is_dir():
        others = sorted(
            entry.name
            for entry in folder.iterdir()
            if not (_FRAME_NAME.fullmatch(entry.name) and entry.is_file())
        )
        if others:
            raise OutputPathError(
                folder,
                f"holds {len(others)} entr{'y' if len(others) == 1 else 'ies'} that are not frames of an "
                f"earlier export (e.g. {others[0]!r}), which replacing the frames folder would lose: move "
                "them or choose another --out (nothing was written)",
            )


def _swap_folder(staged: Path, target: Path, scratch: Path) -> None:
    """Put the folder ``staged`` in place of ``target`` (a folder or absent) as a whole: the old one is moved
    into ``scratch`` (removed with it by the caller) and put back if the new one cannot take its place."""
    previous = scratch / "previous"
    had = target.exists() or target.is_symlink()
    if had:
        os.replace(target, previous)
    try:
        os.replace(staged, target)
    except BaseException:
        if had:
            os.replace(previous, target)
        raise


def export_hle(
    sequence_path: os.PathLike[str] | str,
    out_dir: os.PathLike[str] | str,
    *,
    video: Literal["png", "avi"] = "png",
) -> list[Path]:
    """Write ``out_dir/<name>.json`` plus frames (``<name>/NNNNN.png`` or ``<name>.avi``); returns the paths.

    AVI frames are FFV1-coded (lossless; read by OpenCV, FFmpeg and common players). The PNG frames are
    written into a staging folder that then takes the place of ``<name>/`` as a whole: an earlier export's
    frames are never mixed with the new (a longer video's would be read as frames of this one); a ``<name>/``
    that holds anything else is refused (:func:`check_frames_folder`).

    Parameters
    ----------
    sequence_path : str or os.PathLike
        A sequence ``.h5`` file with ground truth; ``<name>`` is its stem.
    out_dir : str or os.PathLike
        The export folder; created if missing.
    video : {"png", "avi"}
        Keyword-only: frames as a folder of 8-bit PNGs ``<name>/00000.png`` ... or one grey FFV1 AVI
        ``<name>.avi`` (it plays at a viewing rate; the recording rate is the JSON's ``RecordedFrameRateHz``).

    Returns
    -------
    list of pathlib.Path
        ``[out_dir/<name>.json, out_dir/<name>]`` for PNG frames,
        ``[out_dir/<name>.json, out_dir/<name>.avi]`` for AVI.

    Raises
    ------
    ValueError
        ``video`` is neither, the sequence holds no ground truth, or the AVI cannot be written in full.
    OutputPathError
        The output folder or frames folder cannot be written (see :func:`check_frames_folder`).
    """
    if video not in ("png", "avi"):
        raise ValueError(f"video must be 'png' or 'avi', got {video!r}")
    out = check_output_folder(out_dir)  # an existing file there is refused and left as it is
    name = Path(sequence_path).stem
    if video == "png":
        check_frames_folder(out, name)
    written: list[Path] = []
    with SequenceFile(sequence_path) as seq:
        if not seq.has_truth:
            raise ValueError(f"{sequence_path}: holds no ground truth, so there are no HLE labels to export")
        document = sequence_hle_document(seq)
        height, width = seq.rig.camera.image_shape
        if video == "png":
            staging = StagedFolder(out)
            try:
                frames = staging.path / name
                frames.mkdir()
                for f, frame in enumerate(seq.iter_frames()):
                    _imwrite(frames / f"{f:05d}.png", frame)
                check_frames_folder(out, name)  # (again: the frames took a while)
                written.append(write_hle_json(out / f"{name}.json", document))
                _swap_folder(frames, out / name, staging.path)
            finally:
                staging.discard()  # the staging folder, with the previous frames
            written.append(out / name)
        else:
            written.append(write_hle_json(out / f"{name}.json", document))
            def write_avi(tmp: Path) -> None:
                # AVI cannot time-stamp 4000 fps (FFmpeg drops frames), so the file plays at a viewing rate;
                # the recorded rate is in the JSON (RecordedFrameRateHz).
                with OpenCVName(tmp) as tmp_name:  # a name OpenCV can take (a link for one that is not UTF-8)
                    writer = cv2.VideoWriter(
                        tmp_name,
                        cv2.VideoWriter_fourcc(*"FFV1"),
                        _AVI_PLAYBACK_FPS,
                        (width, height),
                        isColor=False,
                    )
                    if not writer.isOpened():
                        raise ValueError(f"OpenCV cannot write an FFV1 AVI to {tmp}")
                    try:
                        for frame in seq.iter_frames():
                            writer.write(frame)
                    finally:
                        writer.release()
                readable = _count_frames(tmp)
                if readable != seq.n_frames:
                    raise ValueError(
                        f"{tmp}: the AVI holds {readable} readable frames instead of {seq.n_frames}"
                    )

            avi = out / f"{name}.avi"
            atomic_path(avi, write_avi)
            written.append(avi)
    return written


def _count_frames(path: Path) -> int:
    with OpenCVName(path) as name:
        capture = cv2.VideoCapture(name)
        count = 0
        try:
            while capture.read()[0]:
                count += 1
        finally:
            capture.release()
    return count


def _imwrite(path: Path, frame: np.ndarray) -> None:
    if not write_image_file(path, frame, [cv2.IMWRITE_PNG_COMPRESSION, 3]):
        raise ValueError(f"OpenCV could not write {path}")
