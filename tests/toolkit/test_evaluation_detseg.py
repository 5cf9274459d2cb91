"""Detection and segmentation metrics: the truth scores perfectly, known perturbations score as predicted."""

import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.detection import match_detections, score_detections, score_detections_video
from vocalgrid.toolkit.evaluation.segmentation import mask_dice, mask_iou, score_segmentation


def truth_grid():
    uv = np.full((6, 5, 2), np.nan)
    x, y = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    uv[..., 0] = 20 + 10 * x
    uv[..., 1] = 30 + 10 * y
    uv[0, 0] = np.nan  # not visible
    return uv


def test_truth_as_detections_is_perfect():
    truth = truth_grid()
    detected = truth.reshape(-1, 2)[np.isfinite(truth.reshape(-1, 2)[:, 0])]
    for tolerance in (1.0, 2.0):
        score = score_detections(detected, truth, tolerance_px=tolerance)
        assert (score.precision, score.recall, score.f1) == (1.0, 1.0, 1.0)
        assert score.mean_error_px == 0.0 and score.n_true == 29


def test_known_shift_missing_and_false_dots():
    truth = truth_grid()
    detected = truth.reshape(-1, 2)[np.isfinite(truth.reshape(-1, 2)[:, 0])] + [
        1.5,
        0.0,
    ]  # every dot 1.5 px off
    detected = np.vstack([detected[:-4], [[200.0, 200.0], [210.0, 200.0]]])  # 4 missed, 2 false
    at1 = score_detections(detected, truth, tolerance_px=1.0)
    at2 = score_detections(detected, truth, tolerance_px=2.0)
    assert at1.n_matched == 0 and at1.recall == 0.0
    assert at2.n_matched == 25
    assert at2.precision == pytest.approx(25 / 27) and at2.recall == pytest.approx(25 / 29)
    assert at2.f1 == pytest.approx(2 * (25 / 27) * (25 / 29) / (25 / 27 + 25 / 29))
    assert at2.mean_error_px == pytest.approx(1.5) and at2.rms_error_px == pytest.approx(1.5)


def test_matching_is_one_to_one_and_video_pools_frames():
    true = np.array([[10.0, 10.0], [11.0, 10.0]])
    det_index, true_index, _ = match_detections(np.array([[10.5, 10.0]]), true, tolerance_px=2.0)
    assert len(det_index) == 1
    scores = score_detections_video([true, true[:1]], np.stack([true, true]), tolerances_px=(1.0,))
    assert scores[1.0].recall == pytest.approx(3 / 4) and scores[1.0].precision == 1.0


def test_segmentation_truth_is_perfect_and_shift_is_known():
    truth = np.zeros((3, 20, 20), bool)
    truth[:, 5:15, 8:12] = True  # 10 rows × 4 columns
    score = score_segmentation(truth, truth)
    assert score.iou == 1.0 and score.dice == 1.0 and np.all(score.area_error_px == 0)
    shifted = np.roll(truth, 1, axis=2)  # one column: overlap 3 of 4 columns
    score = score_segmentation(shifted, truth)
    assert score.iou == pytest.approx(30 / 50) and score.dice == pytest.approx(60 / 80)
    assert mask_iou(shifted[0], truth[0]) == pytest.approx(0.6) and mask_dice(
        shifted[0], truth[0]
    ) == pytest.approx(0.75)
    empty = np.zeros((2, 4, 4), bool)
    assert score_segmentation(empty, empty).iou == 1.0
    with pytest.raises(ValueError, match="same shape"):
        score_segmentation(truth, truth[0])
