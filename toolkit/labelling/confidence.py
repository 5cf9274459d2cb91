"""The grid index's confidence, calibrated: the share of recordings whose index came out exact among those
the labeller gave that raw confidence.

The labeller's raw confidence (:class:`~vocalgrid.toolkit.labelling.OffsetChoice`: the winning offset's
likelihood share when each dot equivalent of extra cost makes an offset e times less likely) ranks well but
does not say how often it is right: on renders through moved rigs an index with raw confidence 0.6 was
right far more often than 60 % of the time, and one of 0.3 far less. :func:`calibrated_index_confidence` maps it
through :data:`INDEX_CALIBRATION`, a non-decreasing step function fitted (isotonic regression,
:func:`vocalgrid.workflows.index_reliability.fit_isotonic`) on renders of the ``invivo-moved`` spec whose
truth is known; ``BENCHMARKS.md`` gives its reliability diagram on held-out renders and the command.
"""

from __future__ import annotations

import bisect
import math

__all__ = ["INDEX_CALIBRATION", "calibrated_index_confidence"]

#: ``(raw confidence from, share of exact indices)`` steps, raw confidence ascending. Fitted on 144 videos of
#: ``invivo-moved`` (4 frames each: the spec's 48 and seeds + 1000, + 2000 of the same sequences; 143 labelled,
#: 17 / 13 / 6 / 10 / 16 / 81 videos per step), each share (right + 1) / (videos + 2):
#: ``python scripts/index_reliability.py fit RECORDS.json`` (see BENCHMARKS.md, "The index confidence").
INDEX_CALIBRATION: tuple[tuple[float, float], ...] = (
    (0.0, 0.053), (0.295, 0.267), (0.434, 0.500), (0.543, 0.667), (0.619, 0.889), (0.722, 0.964),
)


def calibrated_index_confidence(raw: float) -> float:
    """The calibrated confidence (0–1) of a grid index whose raw offset confidence is ``raw``; NaN stays NaN."""
    if not math.isfinite(raw):
        return math.nan
    starts = [start for start, _ in INDEX_CALIBRATION]
    step = max(bisect.bisect_right(starts, raw) - 1, 0)
    return INDEX_CALIBRATION[step][1]
