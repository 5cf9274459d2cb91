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
        raise ValueError(f"{name} must be numeric with shape {_shape_text(shape)}, got {_short(value)}") from error
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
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
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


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
        bounds = f"in [{low}, {high}]" if low is not None and high is not None else f"≥ {low}" if low is not None else f"≤ {high}"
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
    wanted = "a numpy.random.Generator, an integer seed or None" if allow_none else "a numpy.random.Generator or an integer seed"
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
        raise ValueError("frames are int8 (signed 8-bit): the grey levels must be unsigned, uint8 0…255; int8 cannot hold "
                         "them (bright pixels above 127 wrap to negative values). Convert them first: frames.view(np.uint8) "
                         "where the bytes are uint8 grey levels, or (frames.astype(np.int16) + 128).astype(np.uint8) where "
                         "they are offset by −128")
