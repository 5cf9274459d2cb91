"""The index confidence's calibration: the isotonic fit, the reliability diagram, the ECE, the shipped
table."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.labelling.confidence import INDEX_CALIBRATION, calibrated_index_confidence
from vocalgrid.workflows.index_reliability import (
    expected_calibration_error,
    fit_isotonic,
    fit_platt,
    reliability_bins,
    summarise,
)


def test_the_isotonic_fit_is_non_decreasing_and_pools_violators():
    raw = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    right = np.array([0, 1, 0, 1, 1, 1], bool)
    steps = fit_isotonic(raw, right)
    assert [s for s, _, _ in steps] == [
        0.0,
        0.2,
        0.4,
    ]  # 0.2 and 0.3 pooled into one step of 0.5; the first from 0
    assert [v for _, v, _ in steps] == [0.0, 0.5, 1.0] and [n for _, _, n in steps] == [1, 2, 3]
    assert [v for _, v, _ in fit_isotonic(raw, right, prior=1.0)] == [
        1 / 3,
        0.5,
        0.8,
    ]  # (right + 1) / (n + 2)


def test_a_calibrated_confidence_has_no_calibration_error_and_an_overconfident_one_has():
    rng = np.random.default_rng(0)
    confidence = rng.uniform(0, 1, 20000)
    right = rng.uniform(0, 1, 20000) < confidence
    assert expected_calibration_error(confidence, right) < 0.02
    assert expected_calibration_error(np.minimum(confidence + 0.3, 1.0), right) > 0.2
    bins = reliability_bins(confidence, right)
    assert len(bins) == 10 and sum(b["count"] for b in bins) == 20000
    assert all(abs(b["share_exact"] - b["mean_confidence"]) < 0.05 for b in bins)


def test_the_summary_counts_exact_refused_and_confidently_wrong():
    records = [{"refused": True}] + [
        {"refused": False, "exact": e, "confidence": c, "l1": 0.0 if e else 1.0, "coverage": 0.8}
        for e, c in ((True, 0.95), (True, 0.6), (False, 0.95), (False, 0.2))
    ]
    figures = summarise(records)
    assert figures["videos"] == 5 and figures["refused_share"] == 0.2
    assert figures["exact_index_share"] == 0.4 and figures["confidently_wrong_share"] == 0.2
    assert figures["l1_labelled_mean"] == 0.5 and figures["coverage_labelled_mean"] == pytest.approx(0.8)


def test_the_logistic_fit_recovers_a_known_calibration():
    rng = np.random.default_rng(1)
    raw = rng.uniform(0.01, 0.99, 20000)
    truth = (1.5, 0.4)
    right = rng.uniform(0, 1, raw.size) < np.array([calibrated_index_confidence(r, truth) for r in raw])
    a, b = fit_platt(raw, right)
    assert abs(a - 1.5) < 0.1 and abs(b - 0.4) < 0.1


def test_the_shipped_calibration_is_increasing_onto_zero_to_one():
    grid = np.linspace(0, 1, 101)
    mapped = [calibrated_index_confidence(x) for x in grid]
    assert (
        all(b > a for a, b in zip(mapped, mapped[1:-1]))
        and 0.0 < mapped[0] < 0.05
        and 0.95 < mapped[-1] < 1.0
    )
    assert (
        INDEX_CALIBRATION[0] > 0.0
    )  # increasing in the raw confidence (its slope follows the labeller: 0.91 now)
    assert math.isnan(calibrated_index_confidence(math.nan))
