"""The recording's frame rate: what a file states, what the user gives, and the default where neither says.

Every velocity, frequency and duration depends on it, so it is never taken in
silence: :func:`resolve_frame_rate` returns a :class:`FrameRate` that says where its number came from, and the
commands print it with their results.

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

from .files import FileFormatError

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
    "sidecar_path",
    "stated_frame_rate",
]

#: Frame rate assumed where no file states one and none is given (the HLE high-speed camera's, Hz).
DEFAULT_FPS = 4000.0
#: Container rates at or below this (Hz) are playback rates (25, 30, 60, 120 fps), not a high-speed
#: recording's.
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
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and 0 < value <= _MAX_FPS
    )


def check_fps(value: Any, what: str = "fps") -> float:
    """``value`` as a frame rate (Hz), or ``ValueError`` naming ``what`` unless it is one positive finite
    number.

    Parameters
    ----------
    value : any
        The rate (Hz): anything ``float()`` converts (so a numeric string too), except a bool; it must be
        finite, > 0 and at most 1e7 Hz.
    what : str
        Name of the value, used in the error message (``"--fps"``).

    Returns
    -------
    float
        The rate (Hz).
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a positive frame rate in Hz, got {value!r}") from None
    if isinstance(value, bool) or not _sane(number):
        raise ValueError(f"{what} must be a positive frame rate in Hz (at most {_MAX_FPS:g}), got {value!r}")
    return number


def _shown(value: Any) -> str:
    """A short account of a value that is not a frame rate (never the whole of a long or deeply nested
    value)."""
    if isinstance(value, dict):
        return "a JSON object"
    if isinstance(value, list):
        return "a JSON list"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def recorded_frame_rate(path: os.PathLike[str] | str, document: dict[str, Any]) -> float | None:
    """The ``RecordedFrameRateHz`` of an HLE labels JSON document (None when absent): the top-level key only
    (one nested deeper, e.g. under ``"Meta"``, is not the recording's rate); of duplicate keys, the last (as
    :func:`json.loads` keeps it). :func:`json_frame_rate` reads the same from a file without parsing it whole.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file ``document`` was read from, for the error message.
    document : dict
        The parsed top-level object.

    Returns
    -------
    float or None
        The recording rate (Hz); ``None`` when the key is absent or ``null``.

    Raises
    ------
    FileFormatError
        When the key is there but is not one positive number (it is not silently replaced by a default).
    """
    if RATE_KEY not in document or document[RATE_KEY] is None:
        return None
    value = document[RATE_KEY]
    if not _sane(value):
        raise FileFormatError(path, RATE_KEY, f"must be a positive frame rate in Hz, got {_shown(value)}")
    return float(value)


#: The last member of the top-level object, when it is ``RecordedFrameRateHz`` with a number (or literal) as
#: value, as our writers put it: ``…, "RecordedFrameRateHz": 4000.0}`` at the very end of the file. In valid
#: JSON a key whose quote follows ``{`` or ``,`` is no string's content, and the ``}`` that ends the file
#: closes the top-level object, so this is its top-level key (and, of duplicates, the last, which json.loads
#: keeps).
_TAIL_PATTERN = re.compile(rb'[{,]\s*"' + RATE_KEY.encode() + rb'"\s*:\s*([-+.0-9A-Za-z]+)\s*}\s*\Z')
_KEY = b'"' + RATE_KEY.encode() + b'"'
_SPACE = re.compile(rb"[ \t\r\n]*")
_TOKEN = re.compile(rb"[-+.0-9A-Za-z]+")
#: A string value short enough to show in the message (as the document's reader shows it).
_SHORT_STRING = re.compile(rb'"(?:[^"\\]|\\.){0,200}"')
#: Bytes read at a time by the full scan (memory stays at about this, whatever the file's size).
_BLOCK = 1 << 20
#: The longest value token looked at (a longer one is no rate).
_LOOKAHEAD = 4096


def json_frame_rate(path: os.PathLike[str] | str) -> float | None:
    """The ``RecordedFrameRateHz`` an HLE labels JSON states (None: it states none); ``FileFormatError`` when
    the key holds something else than a positive number.

    The same answer as :func:`recorded_frame_rate` of the parsed document (the top-level key only, the last of
    duplicates), read without parsing the file: our labeller's JSON outputs hold about 40 kB per frame, a long
    recording's hundreds of MB, which a parse would hold in memory many times over. The file is read in
    blocks of :data:`_BLOCK` bytes (its last 4 KB first: our writers put the key last).

    Parameters
    ----------
    path : str or os.PathLike
        The HLE labels JSON file.

    Returns
    -------
    float or None
        The recording rate (Hz); ``None`` when the top-level object has no such key or it is ``null``.

    Raises
    ------
    FileFormatError
        The key holds a string, a list, an object, or a number that is not a sane rate (see
        :func:`check_fps`), or the file cannot be read.
    """
    return _scan_recorded_rate(Path(path))


def _number(path: Path, token: bytes) -> float | None:
    """The rate a scalar token states (``null``: none, as :func:`recorded_frame_rate` of the document)."""
    try:
        value = json.loads(token)
    except ValueError:
        value = token.decode("ascii", "replace")
    return recorded_frame_rate(path, {RATE_KEY: value})


def _scan_recorded_rate(path: Path) -> float | None:
    """``RecordedFrameRateHz`` at the top level of a (possibly very large) HLE labels JSON, without parsing
    it: the nesting depth is followed through the file (brackets counted outside strings), and a member of the
    top-level object of that name is taken, the last where there are several. A value that is not a number is
    an error (a list or an object is said to be one, never parsed: it may nest deeper than Python reads)."""
    try:
        with open(path, "rb") as handle:
            size = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, size - 4096))
            tail = _TAIL_PATTERN.search(handle.read())
            if tail is not None:
                return _number(path, tail.group(1))
            handle.seek(0)
            found = _scan_top_level(handle)
    except OSError as error:
        raise FileFormatError(path, None, f"cannot be read: {error}") from None
    if found is None:
        return None
    kind, token = found
    if kind == "scalar":
        return _number(path, token)
    what = {b'"': "a JSON string", b"[": "a JSON list", b"{": "a JSON object"}[token]
    raise FileFormatError(path, RATE_KEY, f"must be a positive frame rate in Hz, got {what}")


def _scan_top_level(handle: Any) -> tuple[str, bytes] | None:
    """The last value of a top-level ``RecordedFrameRateHz`` in the JSON read from ``handle``:
    ``("scalar", token)`` (a number, a literal, a short string) or ``("container", opening character)``; None
    where there is none. Reads :data:`_BLOCK` bytes at a time, keeping no more than a few KB between
    blocks."""
    depth = 0
    state = "outside"  # or "string" (in a string), "key" (after the rate's key), "colon" (after its colon)
    found: tuple[str, bytes] | None = None
    data = b""
    at_end = False
    while not at_end:
        block = handle.read(_BLOCK)
        at_end = not block
        data += block
        position, keep = 0, len(data)
        while position < len(data):
            if state == "string":  # the closing quote: one not escaped by an odd run of backslashes
                close = data.find(b'"', position)
                while close >= 0 and _escaped(data, close):
                    close = data.find(b'"', close + 1)
                if close < 0:
                    keep = max(position, len(data) - 64)  # (a run of backslashes may go on in the next block)
                    break
                state, position = "outside", close + 1
            elif state in ("key", "colon"):
                position = _SPACE.match(data, position).end()
                if position == len(data):
                    break
                if state == "key":
                    if data[position] != 0x3A:  # not "key": value (a string value followed by something else)
                        state = "outside"
                        continue
                    state, position = "colon", position + 1
                    continue
                first = data[position:position + 1]
                if first in (b"[", b"{"):
                    found, state = ("container", first), "outside"
                    continue
                if first == b'"':
                    short = _SHORT_STRING.match(data, position)
                    if short is None and not at_end and len(data) - position < 2 * 200 + 2:
                        keep = position
                        break
                    found = ("scalar", short.group(0)) if short is not None else ("container", first)
                    state, position = "string", position + 1
                    continue
                token = _TOKEN.match(data, position)
                if token is None:  # a stray character: not JSON; no rate
                    found, state = ("scalar", first), "outside"
                    continue
                if token.end() == len(data) and not at_end and token.end() - position < _LOOKAHEAD:
                    keep = position
                    break
                found, state, position = ("scalar", token.group(0)[:_LOOKAHEAD]), "outside", token.end()
            else:
                quote = data.find(b'"', position)
                end = len(data) if quote < 0 else quote
                depth += _depth_change(data, position, end)
                if quote < 0:
                    break
                if depth == 1 and not at_end and len(data) - quote < len(_KEY):
                    keep = quote
                    break
                if depth == 1 and data.startswith(_KEY, quote):
                    state, position = "key", quote + len(_KEY)
                else:
                    state, position = "string", quote + 1
        data = data[keep:]
    return found


def _escaped(data: bytes, at: int) -> bool:
    """Whether the quote at ``data[at]`` is escaped (an odd run of backslashes before it)."""
    run = 0
    while at - 1 - run >= 0 and data[at - 1 - run] == 0x5C:
        run += 1
    return run % 2 == 1


def _depth_change(data: bytes, start: int, end: int) -> int:
    """Brackets opened minus closed in ``data[start:end]`` (a stretch outside strings)."""
    return (data.count(b"[", start, end) + data.count(b"{", start, end)
            - data.count(b"]", start, end) - data.count(b"}", start, end))


def sidecar_path(video: os.PathLike[str] | str) -> Path | None:
    """The HLE labels JSON beside a video (``XX/XX.avi`` → ``XX/XX.json``) or a folder of frames (``XX/`` →
    ``XX.json`` beside it), where there is one (its rate is read: it is an input of the command).

    Parameters
    ----------
    video : str or os.PathLike
        A video file or a folder of frames; a ``.json`` file has no sidecar.

    Returns
    -------
    pathlib.Path or None
        The existing ``.json`` file beside it, or ``None``.
    """
    video = Path(video)
    if video.suffix.lower() == ".json":
        return None
    candidate = video.parent / f"{video.name}.json" if video.is_dir() else video.with_suffix(".json")
    return candidate if candidate.is_file() else None


def sidecar_frame_rate(video: os.PathLike[str] | str) -> tuple[float, str] | None:
    """The recording rate stated by the HLE labels JSON beside a video (``XX/XX.avi`` → ``XX/XX.json``) or a
    folder of frames (``XX/`` → ``XX.json`` beside it), with where it was found; None without one.

    Parameters
    ----------
    video : str or os.PathLike
        A video file or a folder of frames (see :func:`sidecar_path`).

    Returns
    -------
    (float, str) or None
        ``(fps, note)``: the rate (Hz) and ``"RecordedFrameRateHz of XX.json beside XX.avi"``; ``None`` when
        there is no sidecar or it states no rate.

    Raises
    ------
    FileFormatError
        The sidecar's key holds something else than a rate (see :func:`json_frame_rate`).
    """
    video = Path(video)
    candidate = sidecar_path(video)
    if candidate is None:
        return None
    rate = _scan_recorded_rate(candidate)
    return None if rate is None else (rate, f"{RATE_KEY} of {candidate.name} beside {video.name}")


def container_frame_rate(path: os.PathLike[str] | str) -> tuple[float | None, str]:
    """The rate a video container states (``CAP_PROP_FPS``) when it is a plausible recording rate, and a note:
    where it came from, or why it is not taken (none stated, or a playback rate).

    Parameters
    ----------
    path : str or os.PathLike
        A video file OpenCV can open (AVI, MP4, ...).

    Returns
    -------
    fps : float or None
        The container's rate (Hz) when it is above :data:`PLAYBACK_FPS_MAX` and sane, else ``None`` (also for
        a file OpenCV cannot open).
    note : str
        Where the rate came from, or why none was taken.
    """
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
        return (
            None,
            f"the container of {path.name} states {value:g} fps, a playback rate, not a high-speed "
            "recording's",
        )
    return value, f"the container of {path.name}"


def stated_frame_rate(path: os.PathLike[str] | str, kind: str) -> tuple[float | None, str]:
    """What a video input states of its frame rate: ``(fps or None, note)``. ``kind`` is
    :class:`~vocalgrid.datasets.video.Video`'s ``source`` (``"video"``, ``"png"``, ``"image"``); sequence
    files state theirs in ``frames.attrs.fps``.

    Parameters
    ----------
    path : str or os.PathLike
        The video file, folder of PNG frames or image file.
    kind : {"video", "png", "image"}
        What ``path`` is. For ``"video"`` and ``"png"`` the sidecar JSON (:func:`sidecar_frame_rate`) comes
        first, then for ``"video"`` the container's rate (:func:`container_frame_rate`); any other value is
        treated as ``"image"``.

    Returns
    -------
    fps : float or None
        The stated rate (Hz), or ``None``.
    note : str
        Where it came from, or why nothing is stated.

    Raises
    ------
    FileFormatError
        A sidecar JSON states an unusable rate.
    """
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


def resolve_frame_rate(
    stated: float | None, note: str | None, given: float | None = None
) -> tuple[FrameRate, str | None]:
    """The frame rate to use: ``given`` (the user's) wins, else ``stated`` (the file's),
    else :data:`DEFAULT_FPS`.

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
            overridden = (f"note: --fps {given:g} overrides the {stated:g} fps stated by the input ({note}); "
                          f"the results use {given:g} fps")
        return FrameRate(given, "given", "--fps"), overridden
    if stated is not None:
        return FrameRate(float(stated), "file", note or "stated by the input"), None
    why = note or "the input states no frame rate"
    return FrameRate(DEFAULT_FPS, "default", f"default: {why}; give --fps"), None
