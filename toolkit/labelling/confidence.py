"""The grid index's confidence, calibrated: the share of recordings whose index came out exact among those
the labeller gave that raw confidence.

The labeller's raw confidence (:class:`~vocalgrid.toolkit.labelling.OffsetChoice`: the winning offset's
likelihood share when each dot equivalent of extra cost makes an offset e times less likely) ranks well but
does not say how often it is right: on renders through moved rigs an index of raw confidence 0.3 was right
more than half of the time. :func:`calibrated_index_confidence` maps it by a
logistic fit on the raw confidence's logit (Platt scaling, :data:`INDEX_CALIBRATION`; two parameters, so it
varies less between samples than a step function fitted to the same videos) made on renders of the
``invivo-moved`` spec, whose truth is known. ``BENCHMARKS.md`` ("The index confidence") gives the
reliability diagram on videos held out of the fit, and the command. The diagram ``vocalgrid label --report``
draws (renders of the current
scene; :func:`vocalgrid.workflows.index_reliability.shipped_reliability_diagram`) ships with the package.
"""

from __future__ import annotations

import math

__all__ = ["INDEX_CALIBRATION", "calibrated_index_confidence"]

#: ``(a, b)`` of ``p = σ(a · logit(raw) + b)``, fitted by maximum likelihood on 432 ``invivo-moved`` videos
#: (4 frames each: the spec's 48 and seeds + 1000·k, k = 1 … 8, of the same sequences), labelled by the
#: labeller of 2026-12-25 (session 9: the grid's visible ends decide):
#: ``python scripts/index_reliability.py fit RECORDS.json``. Fitted on either half alone and scored on the
#: other, its expected calibration error was 0.051 and 0.040. Those renders predate the scene of
#: issue 25, on which the index is harder to get wrong: on 288 renders of the current scene (k = 0 … 5) the
#: same fit has an ECE of 0.007, and a refit on them alone is degenerate (almost all exact).
INDEX_CALIBRATION: tuple[float, float] = (0.914, 0.203)
#: The raw confidence is clipped to [ε, 1 − ε] before its logit is taken.
_EPSILON = 1e-3


def calibrated_index_confidence(raw: float, calibration: tuple[float, float] = INDEX_CALIBRATION) -> float:
    """The calibrated confidence (0–1) of a grid index whose raw offset confidence is ``raw``; NaN stays NaN.

    Parameters
    ----------
    raw : float
        The labeller's raw offset confidence (0–1, :attr:`OffsetChoice.confidence`); clipped to
        [0.001, 0.999] before its logit is taken. NaN or ±infinity gives NaN.
    calibration : (a, b) float
        Parameters of ``p = σ(a · logit(raw) + b)``; default :data:`INDEX_CALIBRATION`.

    Returns
    -------
    float
        The estimated probability (0–1) that the grid index is exact; NaN where ``raw`` is not finite.
    """
    if not math.isfinite(raw):
        return math.nan
    a, b = calibration
    x = min(max(float(raw), _EPSILON), 1.0 - _EPSILON)
    return 1.0 / (1.0 + math.exp(-(a * math.log(x / (1.0 - x)) + b)))
