"""The recording's frame rate: what a file states, what the user gives, and the default where neither says.

Every velocity, frequency and duration depends on it, so it is never taken in silence: :func:`resolve_frame_rate`
returns a :class:`FrameRate` that says where its number came from, and the commands print it with their results.

Where a file states it:

- our sequence ``.h5``: ``frames.attrs.fps``;
- our labels ``.h5``: its ``fps`` attribute (when the video it was made from stated one);
- an HLE labels JSON: ``RecordedFrameRateHz`` (our exports add it; HLE readers ignore it);
- an ``.avi`` / ``.mp4`` (any OpenCV container): the container's rate (``CAP_PROP_FPS``) when it is a
  plausible recording rate. A container rate of :data:`PLAYBACK_FPS_MAX` (120) or less is a *playback* rate
  (high-speed recordings are saved to play at 25 or 30 fps: AVI cannot even time-stamp 4000 fps), and is
  not taken as the recording's; so is a missing or absurd one;
- a video or a folder of frames in the HLE layout (``XX/XX.avi`` + ``XX/XX.json``, or ``XX/`` of PNG frames +
  ``XX.json`` beside it): that labels JSON's ``RecordedFrameRateHz`` (before the container's rate).

A folder of PNG frames or one image states nothing. ``--fps`` (``given``) always wins, with a note where a
file states another rate; where nothing states it, :data:`DEFAULT_FPS` (4000, the HLE camera's rate) is
assumed, and said.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ._files import FileFormatError

__all__ = [
    "DEFAULT_FPS",
    "PLAYBACK_FPS_MAX",
    "FrameRate",
    "check_fps",
    "container_frame_rate",
    "json_frame_rate",
    "recorded_frame_rate",
    "resolve_frame_rate",
    "sidecar_frame_rate",
    "stated_frame_rate",
]

#: Frame rate assumed where no file states one and none is given (the HLE high-speed camera's, Hz).
DEFAULT_FPS = 4000.0
#: Container rates at or below this (Hz) are playback rates (25, 30, 60, 120 fps), not a high-speed recording's.
PLAYBACK_FPS_MAX = 120.0
#: Largest frame rate taken from a file or ``--fps`` (Hz): beyond any high-speed camera.
_MAX_FPS = 1e7
#: The HLE labels JSON key of the recording rate.
RATE_KEY = "RecordedFrameRateHz"


@dataclass(frozen=True)
class FrameRate:
    """A frame rate and where it came from.

    Attributes
    ----------
    fps : float
        Frames per second (Hz).
    source : str
        ``"given"`` (the caller's ``fps`` / ``--fps``), ``"file"`` (stated by the input) or ``"default"``
        (:data:`DEFAULT_FPS`, assumed: nothing stated it).
    note : str
        Where it came from, in words (e.g. ``"frames.attrs.fps of clip.h5"``, ``"default: ... states none;
        give --fps"``).
    """

    fps: float
    source: str
    note: str

    @property
    def assumed(self) -> bool:
        """Whether the rate is the default, not stated by a file nor given."""
        return self.source == "default"

    @property
    def stated(self) -> float | None:
        """The rate to store in an output file: None where it was only assumed (so readers assume it too)."""
        return None if self.assumed else self.fps

    def describe(self) -> str:
        """``"2000 fps (RecordedFrameRateHz of CF.json)"`` / ``"4000 fps assumed (default: ...)"``."""
        return f"{self.fps:g} fps {'assumed ' if self.assumed else ''}({self.note})"

    def as_dict(self) -> dict[str, Any]:
        return {"fps": self.fps, "fps_source": self.source, "fps_note": self.note}


def _sane(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and 0 < value <= _MAX_FPS


def check_fps(value: Any, what: str = "fps") -> float:
    """``value`` as a frame rate (Hz), or ``ValueError`` naming ``what`` unless it is one positive finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a positive frame rate in Hz, got {value!r}") from None
    if isinstance(value, bool) or not _sane(number):
        raise ValueError(f"{what} must be a positive frame rate in Hz (at most {_MAX_FPS:g}), got {value!r}")
    return number


def recorded_frame_rate(path: os.PathLike[str] | str, document: dict[str, Any]) -> float | None:
    """The ``RecordedFrameRateHz`` of an HLE labels JSON document (None when absent).

    Raises
    ------
    FileFormatError
        When the key is there but is not one positive number (it is not silently replaced by a default).
    """
    if RATE_KEY not in document or document[RATE_KEY] is None:
        return None
    value = document[RATE_KEY]
    if not _sane(value):
        raise FileFormatError(path, RATE_KEY, f"must be a positive frame rate in Hz, got {value!r}")
    return float(value)


_RATE_PATTERN = re.compile(rb'"' + RATE_KEY.encode() + rb'"\s*:\s*([^,}\]\s]+)')


def json_frame_rate(path: os.PathLike[str] | str) -> float | None:
    """The ``RecordedFrameRateHz`` an HLE labels JSON states (None: it states none); ``FileFormatError`` when
    the key holds something else than a positive number."""
    return _scan_recorded_rate(Path(path))


def _scan_recorded_rate(path: Path) -> float | None:
    """``RecordedFrameRateHz`` of a (possibly very large) HLE labels JSON, found without parsing the whole file
    (our writers put it last; the file is searched in blocks)."""
    block = 1 << 20
    overlap = 64
    try:
        with open(path, "rb") as handle:
            size = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, size - 4096))
            found = _RATE_PATTERN.search(handle.read())
            tail = b""
            handle.seek(0)
            while found is None:
                data = handle.read(block)
                if not data:
                    break
                found = _RATE_PATTERN.search(tail + data)
                tail = data[-overlap:]
    except OSError as error:
        raise FileFormatError(path, None, f"cannot be read: {error}") from None
    if found is None:
        return None
    try:
        value = json.loads(found.group(1))
    except ValueError:
        value = found.group(1).decode("ascii", "replace")
    return recorded_frame_rate(path, {RATE_KEY: value})


def sidecar_frame_rate(video: os.PathLike[str] | str) -> tuple[float, str] | None:
    """The recording rate stated by the HLE labels JSON beside a video (``XX/XX.avi`` → ``XX/XX.json``) or a
    folder of frames (``XX/`` → ``XX.json`` beside it), with where it was found; None without one."""
    video = Path(video)
    candidate = video.parent / f"{video.name}.json" if video.is_dir() else video.with_suffix(".json")
    if not candidate.is_file():
        return None
    rate = _scan_recorded_rate(candidate)
    return None if rate is None else (rate, f"{RATE_KEY} of {candidate.name} beside {video.name}")


def container_frame_rate(path: os.PathLike[str] | str) -> tuple[float | None, str]:
    """The rate a video container states (``CAP_PROP_FPS``) when it is a plausible recording rate, and a note:
    where it came from, or why it is not taken (none stated, or a playback rate)."""
    import cv2

    from .images import OpenCVName

    path = Path(path)
    name = OpenCVName(path)  # a name OpenCV can take: str(path) crashes it where the name is not UTF-8
    capture = cv2.VideoCapture(name.name)
    try:
        value = float(capture.get(cv2.CAP_PROP_FPS)) if capture.isOpened() else math.nan
    finally:
        capture.release()
        name.close()
    if not _sane(value):
        return None, f"the container of {path.name} states no frame rate"
    if value <= PLAYBACK_FPS_MAX:
        return None, f"the container of {path.name} states {value:g} fps, a playback rate, not a high-speed recording's"
    return value, f"the container of {path.name}"


def stated_frame_rate(path: os.PathLike[str] | str, kind: str) -> tuple[float | None, str]:
    """What a video input states of its frame rate: ``(fps or None, note)``. ``kind`` is
    :class:`~vocalgrid.datasets.video.Video`'s ``source`` (``"video"``, ``"png"``, ``"image"``); sequence files
    state theirs in ``frames.attrs.fps``."""
    path = Path(path)
    if kind in ("video", "png"):
        beside = sidecar_frame_rate(path)
        if beside is not None:
            return beside
    if kind == "video":
        return container_frame_rate(path)
    if kind == "png":
        return None, f"a folder of PNG frames ({path.name}) states no frame rate"
    return None, f"an image file ({path.name}) states no frame rate"


def resolve_frame_rate(stated: float | None, note: str | None, given: float | None = None) -> tuple[FrameRate, str | None]:
    """The frame rate to use: ``given`` (the user's) wins, else ``stated`` (the file's), else :data:`DEFAULT_FPS`.

    Parameters
    ----------
    stated : float or None
        What the input states (None: nothing).
    note : str or None
        Where ``stated`` comes from, or why nothing is stated.
    given : float, optional
        The user's rate (``--fps``); checked here.

    Returns
    -------
    FrameRate
        The rate and where it came from.
    str or None
        A one-line note where ``given`` overrides a different stated rate (for stderr), else None.
    """
    if given is not None:
        given = check_fps(given)
        overridden = None
        if stated is not None and not math.isclose(stated, given, rel_tol=1e-9):
            overridden = f"note: --fps {given:g} overrides the {stated:g} fps stated by the input ({note}); the results use {given:g} fps"
        return FrameRate(given, "given", "--fps"), overridden
    if stated is not None:
        return FrameRate(float(stated), "file", note or "stated by the input"), None
    why = note or "the input states no frame rate"
    return FrameRate(DEFAULT_FPS, "default", f"default: {why}; give --fps"), None
