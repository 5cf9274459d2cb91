"""Overlays drawn with OpenCV onto frames (or a blank canvas), returned as RGB uint8 arrays."""

from __future__ import annotations

import cv2
import numpy as np

from vocalgrid.toolkit.geometry import Plane, Rig

__all__ = ["draw_grid_overlay", "draw_dots_overlay", "draw_labelled_dots", "label_colours"]


def _beam_colours(grid_shape: tuple[int, int]) -> np.ndarray:
    """(N, 3) RGB colours: hue follows the x index, brightness the y index, so neighbours are told apart."""
    nx, ny = grid_shape
    x, y = np.divmod(np.arange(nx * ny), ny)
    hsv = np.stack(
        [
            (x * 170 // max(nx - 1, 1)).astype(np.uint8),
            np.full(x.shape, 230, np.uint8),
            (150 + 105 * y // max(ny - 1, 1)).astype(np.uint8),
        ],
        axis=-1,
    )
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(int)


def draw_grid_overlay(
    rig: Rig,
    *,
    frame: np.ndarray | None = None,
    depths_mm: tuple[float, ...] = (50.0, 80.0),
    depth_range_mm: tuple[float, float] = (40.0, 90.0),
    scale: int = 2,
    legend: bool = True,
) -> np.ndarray:
    """Draw every beam's epipolar segment and its dots at ``depths_mm`` over ``frame``.

    Parameters
    ----------
    rig : Rig
        The camera and LPU.
    frame : (H, W) or (H, W, 3) uint8 array, optional
        Background; a dark canvas of the camera's size if omitted.
    depths_mm : tuple of float
        Camera depths (z, mm) at which to mark the dots (filled for the first, rings for the others).
    depth_range_mm : (float, float)
        Camera-depth range of the epipolar segments.
    scale : int
        Integer magnification of the output (the standard frame is only 256 px wide).
    legend : bool
        Write a three-line key in the top-left corner.

    Returns
    -------
    (H·scale, W·scale, 3) uint8 array
        RGB image; the (0, 0) grid corner beam is marked with a white square.
    """
    height, width = rig.camera.image_shape
    if frame is None:
        canvas = np.full((height, width, 3), 24, np.uint8)
    else:
        frame = np.asarray(frame)
        if frame.shape[:2] != (height, width):
            raise ValueError(
                f"frame must have shape {(height, width)} (H, W) for this camera, got {frame.shape}"
            )
        canvas = frame if frame.ndim == 3 else np.repeat(frame[..., None], 3, axis=-1)
        canvas = canvas.astype(np.uint8)
    image = cv2.resize(canvas, (width * scale, height * scale), interpolation=cv2.INTER_NEAREST)
    colours = _beam_colours(rig.grid_shape)

    def to_image(uv: np.ndarray) -> np.ndarray:
        return np.round((uv + 0.5) * scale - 0.5).astype(int)

    segments = rig.epipolar_segments(depth_range_mm, samples=12)
    for n, curve in enumerate(segments.uv_px):
        curve = curve[np.all(np.isfinite(curve), axis=-1)]
        if len(curve) >= 2:
            colour = tuple(int(c * 0.55) for c in colours[n])
            cv2.polylines(image, [to_image(curve)], False, colour, 1, cv2.LINE_AA)
    for k, depth in enumerate(depths_mm):
        hits = rig.beam_hits(Plane.at_depth(depth))
        for n in np.flatnonzero(hits.inside):
            centre = tuple(int(v) for v in to_image(hits.uv_px[n]))
            colour = tuple(int(c) for c in colours[n])
            if k == 0:
                cv2.circle(image, centre, max(scale, 2), colour, -1, cv2.LINE_AA)
            else:
                cv2.circle(image, centre, max(scale + 1, 3), colour, 1, cv2.LINE_AA)
        if hits.inside[0]:
            u, v = to_image(hits.uv_px[0])
            cv2.rectangle(image, (u - 4, v - 4), (u + 4, v + 4), (255, 255, 255), 1)
    if legend:
        depths = ", ".join(f"{d:g}" for d in depths_mm[1:])
        text = [
            f"lines: beams over z = {depth_range_mm[0]:g}-{depth_range_mm[1]:g} mm",
            f"dots: z = {depths_mm[0]:g} mm" + (f"; rings: z = {depths} mm" if depths else ""),
            "square: beam (0, 0); hue: x index",
        ]
        for row, line in enumerate(text):
            cv2.putText(
                image,
                line,
                (6, 16 + 16 * row),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (220, 220, 220),
                1,
                cv2.LINE_AA,
            )
    return image


#: RGB colour of each label code in overlays (background, glottis, left fold, right fold, tissue).
_LABEL_COLOURS = np.array(
    [[0, 0, 0], [40, 90, 255], [255, 170, 40], [60, 220, 120], [170, 80, 170]], np.uint8
)


def label_colours(labels: np.ndarray) -> np.ndarray:
    """RGB picture (H, W, 3) of a label map with codes 0–4; unknown codes are white.

    Parameters
    ----------
    labels : (H, W) int array
        Label map ``labels[row, col]`` with the codes of
        :data:`vocalgrid.datasets.sequence.LABEL_CODES` (0 background black, 1 glottis blue, 2 left fold
        orange, 3 right fold green, 4 tissue purple). Codes are cast to uint8 first, so codes outside
        0…255 wrap (256 is drawn as 0).

    Returns
    -------
    (H, W, 3) uint8 array
        RGB colour of each pixel.
    """
    labels = np.asarray(labels)
    palette = np.vstack([_LABEL_COLOURS, np.full((256 - len(_LABEL_COLOURS), 3), 255, np.uint8)])
    return palette[labels.astype(np.uint8)]


def draw_dots_overlay(
    frame: np.ndarray,
    uv_px: np.ndarray,
    *,
    grid_shape: tuple[int, int],
    labels: np.ndarray | None = None,
    scale: int = 2,
    label_alpha: float = 0.35,
) -> np.ndarray:
    """A frame with laser-dot positions drawn on it, coloured by grid index, optionally over a label map.

    Parameters
    ----------
    frame : (H, W) uint8 array
        The video frame.
    uv_px : (X, Y, 2) or (N, 2) float array
        Dot position of each beam (flat order ``n = x·Y + y``); NaN rows are not drawn.
    grid_shape : (int, int)
        ``(X, Y)``, for the colours (hue follows x, brightness y, as in :func:`draw_grid_overlay`).
    labels : (H, W) int array, optional
        Label codes blended over the frame.
    scale : int
        Integer magnification.
    label_alpha : float
        Opacity of the label colours.

    Returns
    -------
    (H·scale, W·scale, 3) uint8 RGB array
    """
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ValueError(f"frame must be a (H, W) grey image, got shape {frame.shape}")
    rgb = np.repeat(frame[..., None], 3, axis=-1).astype(np.float32)
    if labels is not None:
        if labels.shape != frame.shape:
            raise ValueError(f"labels must have the frame's shape {frame.shape}, got {labels.shape}")
        tint = label_colours(labels).astype(np.float32)
        mask = (np.asarray(labels) > 0)[..., None]
        rgb = np.where(mask, (1 - label_alpha) * rgb + label_alpha * tint, rgb)
    height, width = frame.shape
    image = cv2.resize(
        np.clip(rgb, 0, 255).astype(np.uint8),
        (width * scale, height * scale),
        interpolation=cv2.INTER_NEAREST,
    )
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    if len(uv) != grid_shape[0] * grid_shape[1]:
        raise ValueError(
            f"uv_px must hold {grid_shape[0] * grid_shape[1]} beams for grid {grid_shape}, got {len(uv)}"
        )
    colours = _beam_colours(grid_shape)
    for n in np.flatnonzero(np.all(np.isfinite(uv), axis=-1)):
        centre = tuple(int(v) for v in np.round((uv[n] + 0.5) * scale - 0.5))
        cv2.circle(image, centre, max(scale + 1, 3), tuple(int(c) for c in colours[n]), 1, cv2.LINE_AA)
    return image


#: RGB colours of the grid columns in :func:`draw_labelled_dots` (``colour_by="column"``), cycled:
#: neighbouring columns get clearly different colours.
_COLUMN_COLOURS = (
    (255, 80, 80),
    (80, 200, 255),
    (255, 220, 60),
    (120, 255, 120),
    (255, 120, 255),
    (255, 160, 60),
)


def _index_colour(x: int, y: int) -> tuple[int, int, int]:
    """An RGB colour per grid index; one step in x or y moves the hue far."""
    hue = int((x * 47 + y * 97) % 180)
    r, g, b = cv2.cvtColor(np.uint8([[[hue, 230, 255]]]), cv2.COLOR_HSV2RGB)[0, 0]
    return int(r), int(g), int(b)


def draw_labelled_dots(
    frame: np.ndarray,
    uv_px: np.ndarray,
    beam_xy: np.ndarray,
    *,
    scale: int = 3,
    text_every: int = 3,
    colour_by: str = "column",
) -> np.ndarray:
    """One frame's detected dots with the grid index the labeller gave each, for a person to check.

    The frame is contrast-equalised (CLAHE) and enlarged ``scale`` times (pixel centres kept: a dot at
    ``(u, v)`` is drawn at ``((u + 0.5)·scale − 0.5, (v + 0.5)·scale − 0.5)``). A labelled dot gets a
    coloured circle, an unlabelled detection a small grey cross; the dots whose ``x`` and ``y`` are both
    multiples of ``text_every`` carry their index ``x,y`` (outlined in black, readable on any tissue).

    Parameters
    ----------
    frame : (H, W) uint8 array
        The grey frame.
    uv_px : (M, 2) float array
        The detections (pixel coordinates u, v; px).
    beam_xy : (M, 2) int array
        The grid index ``(x, y)`` of each detection; ``-1`` where it is unlabelled.
    scale : int
        Integer magnification (3 makes a 256 px wide frame readable).
    text_every : int
        Write the index of the dots on every ``text_every``-th column and row (1: every labelled dot).
    colour_by : {"column", "index"}
        ``"column"``: one colour per grid column (cycling through six), so a column reads as a line;
        ``"index"``: a colour per beam, neighbours in x and y far apart in hue.

    Returns
    -------
    (H·scale, W·scale, 3) uint8 array
        RGB picture.
    """
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ValueError(f"frame must be a (H, W) grey image, got shape {frame.shape}")
    uv, beam_xy = np.asarray(uv_px, float).reshape(-1, 2), np.asarray(beam_xy).reshape(-1, 2).astype(int)
    if len(uv) != len(beam_xy):
        raise ValueError(f"uv_px and beam_xy must have as many rows, got {len(uv)} and {len(beam_xy)}")
    if colour_by not in ("column", "index"):
        raise ValueError(f"colour_by must be 'column' or 'index', got {colour_by!r}")
    scale, every = max(int(scale), 1), max(int(text_every), 1)
    grey = (
        frame
        if frame.dtype == np.uint8
        else cv2.normalize(frame, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    )
    equalised = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(grey)
    big = cv2.resize(equalised, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    image = np.repeat(big[..., None], 3, axis=-1)
    font_scale = 0.3 * scale
    for (u, v), (x, y) in zip(uv, beam_xy):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        centre = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        if x < 0 or y < 0:
            cv2.drawMarker(image, centre, (150, 150, 150), cv2.MARKER_TILTED_CROSS, 2 * scale, 1, cv2.LINE_AA)
            continue
        colour = _COLUMN_COLOURS[x % len(_COLUMN_COLOURS)] if colour_by == "column" else _index_colour(x, y)
        cv2.circle(image, centre, scale + 2, colour, 2 if scale >= 3 else 1, cv2.LINE_AA)
        if x % every == 0 and y % every == 0:
            text = f"{x},{y}"
            (text_width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_PLAIN, font_scale, 1)
            left = (
                centre[0] + scale + 2
                if centre[0] + scale + 2 + text_width < image.shape[1]
                else centre[0] - scale - 2 - text_width
            )
            corner = (left, max(centre[1] - scale - 2, 10))
            cv2.putText(image, text, corner, cv2.FONT_HERSHEY_PLAIN, font_scale, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(image, text, corner, cv2.FONT_HERSHEY_PLAIN, font_scale, colour, 1, cv2.LINE_AA)
    return image
