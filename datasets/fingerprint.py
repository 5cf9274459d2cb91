"""Fingerprints of a video's frames: which video a labels file (or a reconstruction) was made from.

:func:`frames_fingerprint` hashes the frame count, the frame size and type, and the bytes of a fixed sample
of frames (:data:`SAMPLED_FRAMES`, spread evenly from the first to the last, always both) with SHA-256. It
reads those frames one at a time in increasing order (an HDF5 dataset or a
:class:`~vocalgrid.datasets.video.FrameSource` read on demand: memory stays at one frame, a container is
decoded once up to its last frame), so it is cheap for any length. Two videos that differ in a frame outside
the sample give the same fingerprint; another recording or another clip of the same frame count does not.

The fingerprint is a small JSON object (:data:`FINGERPRINT_SCHEME` names how it was made)::

    {"scheme": "vocalgrid.frames-sha256/1", "n_frames": 4000, "frame_shape": [512, 256], "dtype": "uint8",
     "sampled_frames": 16, "sha256": "…"}

:func:`check_fingerprint` compares a stored one with a video's frames: a mismatch raises
:class:`VideoMismatchError` naming both files; a file without one gives a warning that it cannot be checked.
"""

from __future__ import annotations

import hashlib
import os
from typing import Any

import numpy as np

__all__ = [
    "FINGERPRINT_SCHEME",
    "HLE_FINGERPRINT_KEY",
    "SAMPLED_FRAMES",
    "VideoMismatchError",
    "check_fingerprint",
    "frames_fingerprint",
    "parse_fingerprint",
]

#: How :func:`frames_fingerprint` makes its hash (a reader compares only fingerprints of a scheme it knows).
FINGERPRINT_SCHEME = "vocalgrid.frames-sha256/1"

#: The top-level key of an HLE labels JSON written by ``vocalgrid label`` that holds the fingerprint (HLE
#: readers ignore keys they do not know, as they ignore ``RecordedFrameRateHz``).
HLE_FINGERPRINT_KEY = "vocalgrid_frames_fingerprint"

#: Frames hashed (or every frame of a shorter video).
SAMPLED_FRAMES = 16


class VideoMismatchError(ValueError):
    """Files that do not belong together: a labels file (or a reconstruction) and a video it was not made
    from."""


def sampled_frames(n_frames: int, samples: int = SAMPLED_FRAMES) -> list[int]:
    """The frame indices hashed: ``samples`` spread evenly over ``0 … n_frames − 1`` (both ends included)."""
    if n_frames < 1:
        return []
    return [
        int(i) for i in np.unique(np.linspace(0, n_frames - 1, min(n_frames, samples)).round().astype(int))
    ]


def frames_fingerprint(frames: Any) -> dict[str, Any]:
    """The fingerprint of a video: ``frames`` is an (F, H, W[, C]) array or array-like that gives one frame
    per integer index (a :class:`~vocalgrid.datasets.video.FrameSource`, an HDF5 dataset, a numpy array).

    Parameters
    ----------
    frames : (F, H, W) or (F, H, W, C) array-like
        Supports ``len`` and integer indexing; only the sampled frames (:func:`sampled_frames`) are read, in
        increasing order.

    Returns
    -------
    dict
        ``{"scheme", "n_frames", "frame_shape", "dtype", "sampled_frames", "sha256"}``: ``frame_shape`` is
        ``[H, W]`` or ``[H, W, C]``, ``dtype`` the numpy name (``"uint8"``), ``sha256`` a 64-digit hex string.
    """
    n_frames = len(frames)
    picks = sampled_frames(n_frames)
    digest = hashlib.sha256()
    shape: tuple[int, ...] | None = None
    dtype = None
    for index in picks:
        frame = np.ascontiguousarray(np.asarray(frames[index]))
        if shape is None:
            shape, dtype = tuple(int(n) for n in frame.shape), frame.dtype
            digest.update(f"{FINGERPRINT_SCHEME} {n_frames} {shape} {dtype.str}\n".encode())
        digest.update(np.int64(index).tobytes())
        digest.update(frame.tobytes())
    if shape is None:  # no frame at all
        shape = tuple(int(n) for n in np.shape(frames)[1:])
        dtype = np.dtype(getattr(frames, "dtype", np.uint8))
    return {
        "scheme": FINGERPRINT_SCHEME,
        "n_frames": int(n_frames),
        "frame_shape": list(shape),
        "dtype": np.dtype(dtype).name,
        "sampled_frames": len(picks),
        "sha256": digest.hexdigest(),
    }


def parse_fingerprint(value: Any) -> dict[str, Any] | None:
    """A stored fingerprint as read from JSON: the dict when it has the fields of :func:`frames_fingerprint`,
    else None (a value a reader cannot use; the caller says where it came from).

    Parameters
    ----------
    value : any
        The value stored under the fingerprint key.

    Returns
    -------
    dict or None
        ``value`` itself (not copied) when it is a dict with a string ``scheme`` and ``sha256``, an int
        ``n_frames`` and a list ``frame_shape``; otherwise ``None``.
    """
    if not isinstance(value, dict):
        return None
    if not isinstance(value.get("scheme"), str) or not isinstance(value.get("sha256"), str):
        return None
    if not isinstance(value.get("n_frames"), int) or not isinstance(value.get("frame_shape"), list):
        return None
    return value


def check_fingerprint(
    stored: dict[str, Any] | None,
    frames: Any,
    *,
    made: os.PathLike[str] | str,
    video: os.PathLike[str] | str,
    what: str = "labels",
) -> str | None:
    """Check that ``made`` (a labels file, a reconstruction) was made from the video ``video`` whose frames
    are ``frames``, by the fingerprint ``stored`` in it.

    Returns None when they belong together, and a one-line warning when ``stored`` is None or of an unknown
    scheme (an older file: the pair cannot be checked).

    Parameters
    ----------
    stored : dict or None
        The fingerprint read from ``made`` (see :func:`parse_fingerprint`); ``None`` where it has none.
    frames : (F, H, W) or (F, H, W, C) array-like
        The video's frames (see :func:`frames_fingerprint`); not read when ``stored`` cannot be compared.
    made : str or os.PathLike
        Keyword-only: the file that holds ``stored``, for the messages.
    video : str or os.PathLike
        Keyword-only: the video file, for the messages.
    what : str
        Keyword-only: what ``made`` holds, plural (``"labels"``), for the error message.

    Returns
    -------
    str or None
        ``None`` when the fingerprints are equal; a one-line warning when the pair cannot be checked.

    Raises
    ------
    VideoMismatchError
        When the fingerprints differ (frame count, size, type or the sampled frames' bytes), naming both
        files.
    """
    if stored is None:
        return (
            f"{made} holds no fingerprint of its video's frames (an older file, or one vocalgrid label did "
            f"not write): cannot check that it belongs to {video}"
        )
    if stored.get("scheme") != FINGERPRINT_SCHEME:
        return (f"{made}: video fingerprint of unknown scheme {stored.get('scheme')!r}: cannot check that it "
                f"belongs to {video}")
    actual = frames_fingerprint(frames)
    if stored == actual:
        return None
    if stored.get("n_frames") != actual["n_frames"]:
        reason = f"{stored.get('n_frames')} frames, the video {actual['n_frames']}"
    elif (
        list(stored.get("frame_shape", [])) != actual["frame_shape"] or stored.get("dtype") != actual["dtype"]
    ):
        reason = (
            f"frames of {'x'.join(map(str, stored.get('frame_shape', [])))} {stored.get('dtype')}, the "
            f"video's {'x'.join(map(str, actual['frame_shape']))} {actual['dtype']}"
        )
    else:
        reason = ("same frame count and size, but the frames differ: fingerprint of "
                  f"{actual['sampled_frames']} sampled frames")
    raise VideoMismatchError(
        f"{made} does not belong to {video}: its {what} were made from another video ({reason})"
    )
