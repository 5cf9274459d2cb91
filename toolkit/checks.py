"""Small input checks shared by the toolkit's and the simulator's validated objects.

Every check raises ``ValueError`` whose message names the parameter (``"Owner.field"``) and the value.
"""

from __future__ import annotations

import math

import numpy as np

#: Largest accepted deviation of RᵀR from the identity for a rotation matrix.
ROTATION_TOLERANCE = 1e-6


def as_float_array(value: object, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """Convert ``value`` to a float64 array of ``shape`` (``None`` = any length) or raise ``ValueError``.

    Parameters
    ----------
    value : array_like
        Anything ``numpy.array(value, dtype=float)`` accepts.
    shape : tuple of int or None
        Wanted shape; ``None`` in a place accepts any length along that axis (``(None, 3)``: N × 3).
    name : str
        Name of the parameter, used in the error message.

    Returns
    -------
    float64 array of ``shape``
        A new array (a copy, never ``value`` itself).

    Raises
    ------
    ValueError
        ``value`` is not numeric or has another number of dimensions or another length along a fixed axis.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{name} must be numeric with shape {_shape_text(shape)}, got {_short(value)}"
        ) from error
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape)
    ):
        raise ValueError(f"{name} must have shape {_shape_text(shape)}, got shape {array.shape}")
    return array


def require_finite(array: np.ndarray, name: str) -> None:
    """Raise ``ValueError`` if ``array`` holds NaN or infinity.

    Parameters
    ----------
    array : array
        Any shape.
    name : str
        Name of the parameter, used in the error message.

    Raises
    ------
    ValueError
        Some element is NaN or ±infinity.
    """
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {_short(array.tolist())}")


def finite_points(uv_px: object, name: str = "uv_px") -> np.ndarray:
    """Points given as any ``(..., 2)`` array, flattened to ``(N, 2)`` float with the non-finite rows left
    out.

    Parameters
    ----------
    uv_px : (..., 2) array
        Points (e.g. pixel positions; NaN rows are "no point"). An empty array gives no points.
    name : str
        Name of the parameter, used in the error message.

    Returns
    -------
    (N, 2) float64 array
        The finite rows, in their order.

    Raises
    ------
    ValueError
        The last axis is not of length 2.

    Examples
    --------
    >>> finite_points([[1.0, 2.0], [float("nan"), 0.0], [3.0, 4.0]]).tolist()
    [[1.0, 2.0], [3.0, 4.0]]
    """
    points = np.asarray(uv_px, dtype=float)
    if points.size == 0:
        return np.zeros((0, 2))
    if points.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got {points.shape}")
    points = points.reshape(-1, 2)
    return points[np.all(np.isfinite(points), axis=1)]


def require_rotation(matrix: np.ndarray, name: str) -> None:
    """Raise ``ValueError`` unless ``matrix`` is a proper rotation (orthonormal, det +1).

    Parameters
    ----------
    matrix : (3, 3) float array
        The rotation matrix to check.
    name : str
        Name of the parameter, used in the error message.

    Raises
    ------
    ValueError
        ``matrix`` is not finite, max |RᵀR − I| exceeds ``ROTATION_TOLERANCE`` (1e-6), or its determinant is
        negative (a reflection).
    """
    require_finite(matrix, name)
    error = float(np.abs(matrix.T @ matrix - np.eye(3)).max())
    if error > ROTATION_TOLERANCE:
        raise ValueError(f"{name} is not orthonormal (max |RᵀR − I| = {error:.3g} > {ROTATION_TOLERANCE:g})")
    det = float(np.linalg.det(matrix))
    if det < 0:
        raise ValueError(f"{name} has determinant {det:.6f}: a reflection, not a rotation")


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return (
        "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    )


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_number(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    allow_inf: bool = False,
) -> float:
    """Return ``value`` as a float, or raise ``ValueError`` unless it is a real number (finite unless
    ``allow_inf``) with ``low ≤ value`` (``low < value`` if ``low_open``) and ``value ≤ high``.

    Parameters
    ----------
    name : str
        Name of the parameter, used in the error message.
    value : int or float
        The value to check; a bool, a string or any non-number is refused.
    low : float, optional
        Smallest accepted value (keyword-only); ``None``: no lower bound.
    high : float, optional
        Largest accepted value, inclusive (keyword-only); ``None``: no upper bound.
    low_open : bool
        Keyword-only: exclude ``low`` itself (``low < value``).
    allow_inf : bool
        Keyword-only: accept ±infinity (NaN is always refused).

    Returns
    -------
    float
        ``value`` as a Python float.

    Raises
    ------
    ValueError
        ``value`` is not a real number, is NaN, is infinite (unless ``allow_inf``) or lies outside the bounds.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise ValueError(f"{name} must be {'>' if low_open else '≥'} {low:g}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be ≤ {high:g}, got {value!r}")
    return float(value)


def check_int(name: str, value: object, *, low: int | None = None, high: int | None = None) -> int:
    """Return ``value`` as an int, or raise ``ValueError`` unless it is an integer in ``[low, high]``.

    Parameters
    ----------
    name : str
        Name of the parameter, used in the error message.
    value : int
        The value to check: a Python or numpy integer; a bool or a float (even 3.0) is refused.
    low, high : int, optional
        Keyword-only inclusive bounds; ``None``: unbounded on that side.

    Returns
    -------
    int
        ``value`` as a Python int.

    Raises
    ------
    ValueError
        ``value`` is not an integer or lies outside ``[low, high]``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        bounds = (
            f"in [{low}, {high}]"
            if low is not None and high is not None
            else f"≥ {low}"
            if low is not None
            else f"≤ {high}"
        )
        raise ValueError(f"{name} must be {bounds}, got {value!r}")
    return int(value)


def as_generator(rng: object, name: str = "rng", *, allow_none: bool = True) -> np.random.Generator:
    """``rng`` as a numpy ``Generator``: a Generator itself, or a new one from an integer seed, a
    ``SeedSequence`` or a bit generator; ``None`` (where ``allow_none``) seeds it from the system's entropy.
    Anything else (a bool, a float, a string, ``None`` where refused) is a ``ValueError`` naming ``name``.

    The one copy of what the labellers, the labelling scores and the simulator's post-processing do with an
    ``rng`` argument (style: the RNG is passed in, never global).

    Parameters
    ----------
    rng : numpy.random.Generator, int, numpy.random.SeedSequence, numpy.random.BitGenerator or None
        The generator, or a seed for a new one.
    name : str
        Name of the parameter, used in the error message.
    allow_none : bool
        Keyword-only: accept ``None`` (a generator seeded from the system's entropy); when False, ``None`` is
        refused.

    Returns
    -------
    numpy.random.Generator
        ``rng`` itself when it is a Generator, otherwise a new one.

    Raises
    ------
    ValueError
        ``rng`` is of another type (or ``None`` where refused).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None and allow_none:
        return np.random.default_rng()
    if isinstance(rng, (np.random.SeedSequence, np.random.BitGenerator)) or (
            isinstance(rng, (int, np.integer)) and not isinstance(rng, (bool, np.bool_))):
        return np.random.default_rng(rng)
    wanted = (
        "a numpy.random.Generator, an integer seed or None"
        if allow_none
        else "a numpy.random.Generator or an integer seed"
    )
    raise ValueError(f"{name} must be {wanted}, got {_short(rng)}")


def check_grey_levels(dtype: object) -> None:
    """Refuse frames of signed 8-bit grey levels (``ValueError``), wherever frames enter the toolkit (dot
    detection, glottis segmentation, the labeller): int8 holds −128…127, so a bright pixel (> 127) of an 8-bit
    video stored as int8 reads as dark, and no rule tells a wrapped uint8 from an offset one.

    Parameters
    ----------
    dtype : numpy dtype, type or None
        The frames' dtype; ``None`` (unknown) is accepted.

    Raises
    ------
    ValueError
        ``dtype`` is int8.
    """
    if dtype is not None and np.dtype(dtype) == np.int8:
        raise ValueError(
            "frames are int8 (signed 8-bit): the grey levels must be unsigned, uint8 0…255; int8 cannot hold "
            "them (bright pixels above 127 wrap to negative values). Convert them first: "
            "frames.view(np.uint8) where the bytes are uint8 grey levels, or (frames.astype(np.int16) + "
            "128).astype(np.uint8) where they are offset by −128"
        )


#: Image width and height (px): 1 … 16384 (a 16k × 16k frame is already 256 MB of uint8). Also
#: ``vocalgrid.toolkit.geometry.IMAGE_SIDE_RANGE_PX``, the sane range of a camera's image size.
IMAGE_SIDE_RANGE_PX = (1, 16384)
#: Most pixels of one frame that is read or worked on: 4096 × 4096 = 16.8 Mpx (twice a 4K UHD frame;
#: high-speed laryngoscopy frames are 0.1–1 Mpx). A larger frame, or one with a side
#: outside :data:`IMAGE_SIDE_RANGE_PX`, is refused before any work: an image file from its header, before it
#: is decoded (``vocalgrid.datasets.images``), an array by the functions that take frames
#: (:func:`frame_size_problem`, :func:`as_grey_frame`).
FRAME_PIXELS_MAX = 4096 * 4096

#: What :func:`as_grey_frame` does with an (H, W, 3) or (H, W, 4) colour image.
COLOUR_MODES = ("refuse", "convert")


def frame_size_problem(width_px: int, height_px: int) -> str | None:
    """Why a frame of ``width_px`` × ``height_px`` is refused before any work (``None``: it is not): a side
    outside :data:`IMAGE_SIDE_RANGE_PX` or more than :data:`FRAME_PIXELS_MAX` pixels.

    Parameters
    ----------
    width_px, height_px : int
        Frame size (px).

    Returns
    -------
    str or None
        A sentence stating the size and the limit it breaks, or ``None`` for a sane size.
    """
    low, high = IMAGE_SIDE_RANGE_PX
    if not (low <= width_px <= high and low <= height_px <= high):
        return f"a frame of {width_px} × {height_px} px has a side outside the sane range {low} … {high} px"
    if width_px * height_px > FRAME_PIXELS_MAX:
        return (
            f"a frame of {width_px} × {height_px} px ({width_px * height_px / 1e6:.1f} Mpx) is larger than "
            f"the limit of {FRAME_PIXELS_MAX:,} px ({FRAME_PIXELS_MAX / 1e6:.1f} Mpx, e.g. 4096 × 4096)"
        )
    return None


def check_frame_size(shape: tuple[int, ...], name: str = "frame") -> None:
    """Raise ``ValueError`` for a frame over the size limit (:func:`frame_size_problem`), before any work.

    Parameters
    ----------
    shape : tuple of int
        The frame's shape ``(H, W, ...)`` (rows, columns, then any channels), px.
    name : str
        Name of the parameter, used in the error message (``"{name}: {problem}"``).

    Raises
    ------
    ValueError
        A side lies outside :data:`IMAGE_SIDE_RANGE_PX` or H × W exceeds :data:`FRAME_PIXELS_MAX`.
    """
    problem = frame_size_problem(int(shape[1]), int(shape[0]))
    if problem is not None:
        raise ValueError(f"{name}: {problem}")


def as_grey_frame(
    frame: object, *, colour: str = "refuse", min_side_px: int = 1, name: str = "frame"
) -> np.ndarray:
    """One frame as a float32 (H, W) array of grey levels ``image[row, col]``, or ``ValueError``.

    The one check of a frame where it enters the toolkit (the dot detector, the realism statistics): a finite
    2-D array of numbers with sides of at least ``min_side_px``, within the size limit
    (:func:`check_frame_size`, tested before any copy) and of grey levels that do not wrap (no int8,
    :func:`check_grey_levels`). Integer frames are finite by construction and skip the full-frame test.

    Parameters
    ----------
    frame : (H, W) array_like, or (H, W, 3|4) with ``colour="convert"``
        Grey levels (the frame's units, e.g. DN 0–255 for uint8), row-major: ``frame[row, col]``.
    colour : {"refuse", "convert"}
        Keyword-only. What an (H, W, 3) or (H, W, 4) colour image gets: ``"refuse"``, a ``ValueError``
        asking for a grey frame; ``"convert"``, OpenCV's BGR(A) → grey (``cv2.COLOR_BGR2GRAY``; alpha
        ignored; uint8 and uint16 images are converted in their own type, others as float32).
    min_side_px : int
        Keyword-only. Smallest accepted height and width (px).
    name : str
        Keyword-only. Name of the parameter, used in the error messages.

    Returns
    -------
    (H, W) float32 array
        The grey levels, in the frame's units (a new array).

    Raises
    ------
    ValueError
        A colour image with ``colour="refuse"``, another shape, a side under ``min_side_px``, a frame over
        the size limit, a dtype that is not numeric (bool included) or is int8, or NaN or ±infinity.

    Examples
    --------
    >>> as_grey_frame(np.full((4, 5), 7, np.uint8)).dtype
    dtype('float32')
    >>> as_grey_frame(np.zeros((4, 5, 3), np.uint8), colour="convert").shape
    (4, 5)
    """
    if colour not in COLOUR_MODES:
        raise ValueError(f"colour must be one of {', '.join(COLOUR_MODES)}, got {colour!r}")
    image = np.asarray(frame)
    coloured = image.ndim == 3 and image.shape[2] in (3, 4)
    if coloured and colour == "refuse":
        raise ValueError(
            f"{name} must be a monochrome (H, W) image, got shape {image.shape}; convert colour frames to "
            "grey first"
        )
    if not (image.ndim == 2 or coloured) or min(image.shape[:2]) < min_side_px:
        shapes = "(H, W) or (H, W, 3|4)" if colour == "convert" else "(H, W)"
        raise ValueError(f"{name} must have shape {shapes} with H, W >= {min_side_px}, got {image.shape}")
    check_frame_size(image.shape, name)  # before the float copy and any filter
    if not np.issubdtype(image.dtype, np.number) or image.dtype == np.bool_:
        raise ValueError(f"{name} must hold numbers, got dtype {image.dtype}")
    check_grey_levels(image.dtype)  # int8 grey levels wrap: a bright pixel would read as dark
    if coloured:
        import cv2  # only here: the checks above need no OpenCV

        if image.dtype not in (np.uint8, np.uint16, np.float32):
            image = image.astype(np.float32)
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_BGR2GRAY)
    exact = np.issubdtype(image.dtype, np.integer)  # integer frames are finite: skip the full-frame check
    image = image.astype(np.float32)
    if not exact and not np.all(np.isfinite(image)):
        raise ValueError(f"{name} must be finite (no NaN or infinity)")
    return image
