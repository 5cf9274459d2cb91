"""Clamped B-spline bases evaluated in compact form (span index + the ``degree + 1`` non-zero values).

Everything the BM5 surface needs: knot vectors, compact basis values and first derivatives at many
parameters at once (vectorised Cox–de Boor), dense basis matrices, and Greville abscissae.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SpanPolynomials", "basis_compact", "basis_matrix", "clamped_uniform_knots", "greville_abscissae"]


def clamped_uniform_knots(n_control: int, degree: int = 3) -> np.ndarray:
    """Clamped uniform knot vector on ``[0, 1]`` for ``n_control`` control points.

    Parameters
    ----------
    n_control : int
        Number of control points, ``≥ degree + 1``.
    degree : int
        Spline degree (3 = cubic).

    Returns
    -------
    ndarray of shape (n_control + degree + 1,)
        ``degree + 1`` zeros, uniformly spaced interior knots, ``degree + 1`` ones.
    """
    if not isinstance(n_control, (int, np.integer)) or n_control < degree + 1:
        raise ValueError(f"n_control must be an integer ≥ degree + 1 = {degree + 1}, got {n_control!r}")
    n_spans = n_control - degree
    interior = np.arange(1, n_spans) / n_spans
    return np.concatenate([np.zeros(degree + 1), interior, np.ones(degree + 1)])


def basis_compact(x: np.ndarray, knots: np.ndarray, degree: int = 3, *, derivative: bool = False):
    """Non-zero B-spline basis values at parameters ``x``.

    Parameters
    ----------
    x : ndarray of shape (...)
        Parameters in ``[0, 1]`` (clipped).
    knots : ndarray of shape (n_control + degree + 1,)
        Clamped knot vector.
    degree : int
        Spline degree.
    derivative : bool
        Also return the first derivatives ``d/dx`` of the non-zero basis functions.

    Returns
    -------
    first : ndarray of int, shape (...)
        Index of the first non-zero basis function (the others are ``first + 1 … first + degree``).
    values : ndarray of shape (..., degree + 1)
        The non-zero basis values (they sum to 1).
    derivatives : ndarray of shape (..., degree + 1)
        Only when ``derivative`` is true.
    """
    knots = np.asarray(knots, dtype=float)
    x = np.clip(np.asarray(x, dtype=float), knots[degree], knots[-degree - 1])
    n_control = len(knots) - degree - 1
    span = np.searchsorted(knots, x, side="right") - 1
    span = np.clip(span, degree, n_control - 1)
    flat = x.reshape(-1)
    s = span.reshape(-1)
    # Cox–de Boor triangle, one column per basis order; N[:, j] is the j-th non-zero function of order k.
    values = np.zeros((flat.size, degree + 1))
    values[:, 0] = 1.0
    lower_order = None
    for k in range(1, degree + 1):
        if k == degree:
            lower_order = values[:, :degree].copy()
        new = np.zeros_like(values)
        for j in range(k + 1):
            # basis N_{s-k+j, k}
            i = s - k + j
            if j > 0:
                left_den = knots[i + k] - knots[i]
                term = np.divide(flat - knots[i], left_den, out=np.zeros_like(flat), where=left_den > 0)
                new[:, j] += term * values[:, j - 1]
            if j < k:
                right_den = knots[i + k + 1] - knots[i + 1]
                term = np.divide(
                    knots[i + k + 1] - flat, right_den, out=np.zeros_like(flat), where=right_den > 0
                )
                new[:, j] += term * values[:, j]
        values = new
    first = (s - degree).reshape(x.shape)
    values = values.reshape(x.shape + (degree + 1,))
    if not derivative:
        return first, values
    derivs = np.zeros((flat.size, degree + 1))
    if degree == 0:
        return first, values, derivs.reshape(values.shape)
    for j in range(degree + 1):
        i = s - degree + j
        if j > 0:
            den = knots[i + degree] - knots[i]
            derivs[:, j] += np.divide(
                degree * lower_order[:, j - 1], den, out=np.zeros_like(flat), where=den > 0
            )
        if j < degree:
            den = knots[i + degree + 1] - knots[i + 1]
            derivs[:, j] -= np.divide(degree * lower_order[:, j], den, out=np.zeros_like(flat), where=den > 0)
    return first, values, derivs.reshape(values.shape)


def basis_matrix(x: np.ndarray, knots: np.ndarray, degree: int = 3) -> np.ndarray:
    """Dense basis matrix, shape ``(len(x), n_control)``: row ``i`` holds every basis function at ``x[i]``.

    Parameters
    ----------
    x : ndarray of shape (...)
        Parameters in ``[0, 1]`` (clipped to the knot range; flattened).
    knots : ndarray of shape (n_control + degree + 1,)
        Clamped knot vector.
    degree : int
        Spline degree.

    Returns
    -------
    ndarray of shape (x.size, n_control)
        Basis values (each row sums to 1; at most ``degree + 1`` non-zero entries per row).
    """
    x = np.asarray(x, dtype=float).reshape(-1)
    n_control = len(knots) - degree - 1
    first, values = basis_compact(x, knots, degree)
    out = np.zeros((x.size, n_control))
    rows = np.arange(x.size)[:, None]
    out[rows, first[:, None] + np.arange(degree + 1)] = values
    return out


def greville_abscissae(knots: np.ndarray, degree: int = 3) -> np.ndarray:
    """Greville abscissae (the mean of the ``degree`` knots ``knots[i + 1 … i + degree]`` for control point
    ``i``), shape ``(n_control,)``.

    A linear function of the parameter is reproduced exactly by control values at these abscissae.

    Parameters
    ----------
    knots : ndarray of shape (n_control + degree + 1,)
        Knot vector (e.g. :func:`clamped_uniform_knots`).
    degree : int
        Spline degree.

    Returns
    -------
    ndarray of shape (n_control,)
        One parameter per control point, non-decreasing (0 and 1 at the ends of a clamped vector on
        ``[0, 1]``).
    """
    knots = np.asarray(knots, dtype=float)
    n_control = len(knots) - degree - 1
    return np.array([knots[i + 1 : i + degree + 1].mean() for i in range(n_control)])


class SpanPolynomials:
    """A B-spline basis as per-span polynomials, for fast repeated evaluation at arbitrary parameters.

    On each knot span the ``degree + 1`` non-zero basis functions are polynomials of degree ``degree`` in
    the local parameter ``t = x − knots[span]``; their coefficients are computed once (exactly, from
    ``degree + 1`` samples per span), so evaluation is a search plus a Horner scheme.

    Parameters
    ----------
    knots : ndarray of shape (n_control + degree + 1,)
        Clamped knot vector.
    degree : int
    """

    def __init__(self, knots: np.ndarray, degree: int = 3) -> None:
        self.knots = np.asarray(knots, dtype=float)
        self.degree = degree
        n_control = len(self.knots) - degree - 1
        spans = np.arange(degree, n_control)
        spans = spans[self.knots[spans + 1] > self.knots[spans]]
        self._spans = spans
        self._starts = self.knots[spans]
        coefficients = np.empty((len(spans), degree + 1, degree + 1))  # (span, function, power)
        for k, span in enumerate(spans):
            a, b = self.knots[span], self.knots[span + 1]
            t = np.linspace(0.0, b - a, degree + 1)
            first, values = basis_compact(a + t, self.knots, degree)
            # force the samples onto this span (the right end belongs to the next span otherwise)
            x_mid = a + 0.5 * (b - a)
            first_mid, _ = basis_compact(np.array([x_mid]), self.knots, degree)
            if np.any(first != first_mid[0]):
                values = np.array([_basis_on_span(a + ti, self.knots, degree, span) for ti in t])
            vandermonde = np.vander(t, degree + 1, increasing=True)
            coefficients[k] = np.linalg.solve(vandermonde, values).T
        self._coefficients = coefficients

    def __call__(self, x: np.ndarray, *, derivative: bool = False):
        """Same outputs as :func:`basis_compact` (``first``, ``values`` and optionally ``derivatives``)."""
        x = np.clip(np.asarray(x, dtype=float), self.knots[self.degree], self.knots[-self.degree - 1])
        k = np.clip(np.searchsorted(self._starts, x, side="right") - 1, 0, len(self._spans) - 1)
        t = (x - self._starts[k])[..., None]
        c = self._coefficients[k]  # (..., function, power)
        values = c[..., self.degree]
        for power in range(self.degree - 1, -1, -1):
            values = values * t + c[..., power]
        first = self._spans[k] - self.degree
        if not derivative:
            return first, values
        derivs = self.degree * c[..., self.degree]
        for power in range(self.degree - 1, 0, -1):
            derivs = derivs * t + power * c[..., power]
        return first, values, derivs


def _basis_on_span(x: float, knots: np.ndarray, degree: int, span: int) -> np.ndarray:
    """The non-zero basis values of ``span`` at ``x`` (Cox–de Boor, scalar), for the span's right end."""
    values = np.zeros(degree + 1)
    values[0] = 1.0
    for k in range(1, degree + 1):
        new = np.zeros(degree + 1)
        for j in range(k + 1):
            i = span - k + j
            if j > 0 and knots[i + k] > knots[i]:
                new[j] += (x - knots[i]) / (knots[i + k] - knots[i]) * values[j - 1]
            if j < k and knots[i + k + 1] > knots[i + 1]:
                new[j] += (knots[i + k + 1] - x) / (knots[i + k + 1] - knots[i + 1]) * values[j]
        values = new
    return values
