"""The Table-1 protocol on a case small enough to compute by hand: ROI sampling, per-label L1, averaging."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.labelling import (
    average_l1,
    grid_l1,
    roi_l1_values,
    sample_roi_centres,
    score_labelling,
)


def hand_grid():
    """A 3 × 3 grid, beam (x, y) at pixel (100 + 10x, 100 + 10y), beam (2, 2) not visible."""
    xs, ys = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    truth = np.stack([100.0 + 10 * xs, 100.0 + 10 * ys], axis=-1)
    truth[2, 2] = np.nan
    return truth


def flat(x, y):
    return 3 * x + y


# the dots sit on their true positions; their labels, and the L1 each makes by hand:
LABELS = {  # true beam: (label, L1)
    (0, 0): (flat(1, 1), 2),
    (0, 1): (-1, None),  # unlabelled: left out of every L1
    (0, 2): (flat(0, 2), 0),
    (1, 0): (flat(2, 0), 1),
    (1, 1): (flat(1, 1), 0),
    (1, 2): (flat(1, 2), 0),
    (2, 0): (flat(0, 1), 3),
    (2, 1): (flat(2, 1), 0),
}


def hand_dots():
    truth = hand_grid()
    beams = list(LABELS)
    uv = np.array([truth[x, y] for x, y in beams])
    labels = np.array([LABELS[b][0] for b in beams])
    true = np.array([flat(*b) for b in beams])
    return truth, uv, labels, true


def test_per_label_l1_by_hand():
    _, _, labels, true = hand_dots()
    l1 = grid_l1(labels, true, (3, 3))
    expected = [np.nan if v is None else v for _, v in LABELS.values()]
    np.testing.assert_array_equal(l1, expected)


def test_roi_members_and_means_by_hand():
    truth, uv, labels, true = hand_dots()
    l1 = grid_l1(labels, true, (3, 3))
    centres = np.array([truth[1, 1], truth[0, 0], truth[2, 1], [300.0, 300.0]])
    rois = roi_l1_values(l1, uv, centres, 10.0)  # half side 10 px = one spacing: borders included
    # around (1, 1): every labelled dot; around (0, 0): x, y ∈ {0, 1} (beam (0, 1) unlabelled);
    # around (2, 1): x ∈ {1, 2}; far away: none
    assert sorted(rois[0]) == [0, 0, 0, 0, 1, 2, 3]
    assert sorted(rois[1]) == [0, 1, 2]
    assert sorted(rois[2]) == [0, 0, 0, 1, 3]
    assert rois[3].size == 0
    # a half side just under one spacing keeps only the centre's own dot
    assert [list(v) for v in roi_l1_values(l1, uv, centres[:3], 9.99)] == [[0], [2], [0]]


def test_score_uses_the_sampled_rois_and_five_spacings_by_default():
    truth, uv, labels, _ = hand_dots()
    centres = sample_roi_centres(truth, 6, rng=11)
    score = score_labelling(uv, labels, truth, n_rois=6, roi_size=2.0, rng=11)
    assert score.roi_half_size_px == 10.0  # 0.5 × 2 spacings × 10 px
    by_centre = {  # the ROI means by hand (half side one spacing)
        (100, 100): 3 / 3, (100, 110): 3 / 5, (100, 120): 0 / 3, (110, 100): 6 / 5, (110, 110): 6 / 7,
        (110, 120): 0 / 4, (120, 100): 4 / 4, (120, 110): 4 / 5,
    }
    expected = [by_centre[(int(u), int(v))] for u, v in centres]
    np.testing.assert_allclose(score.l1_roi, expected)
    assert score.l1_mean == pytest.approx(6 / 7)
    assert score_labelling(uv, labels, truth, rng=0).roi_half_size_px == 25.0


def test_roi_centres_are_visible_dots_drawn_reproducibly():
    truth = hand_grid()
    centres = sample_roi_centres(truth, 200, rng=3)
    assert centres.shape == (200, 2)
    visible = {tuple(p) for p in truth.reshape(-1, 2) if np.all(np.isfinite(p))}
    assert {
        tuple(c) for c in centres
    } == visible  # 200 draws reach all 8 visible dots and never the hidden one
    np.testing.assert_array_equal(centres, sample_roi_centres(truth, 200, rng=3))
    assert sample_roi_centres(truth, 0, rng=3).shape == (0, 2)
    with pytest.raises(ValueError, match="n_rois"):
        sample_roi_centres(truth, -1)


def test_the_three_averagings_by_hand():
    video_a = [np.array([2.0, 1.0, 0.0]), np.array([]), np.array([0.0, 0.0])]
    video_b = [np.array([4.0])]
    # every ROI one sample: ROI means 1, 0, 4 (the empty ROI left out)
    mean, std = average_l1([video_a, video_b], how="rois")
    assert mean == pytest.approx(5 / 3) and std == pytest.approx(math.sqrt(78 / 27))
    # every video one sample: 0.5 and 4
    assert average_l1([video_a, video_b], how="videos") == pytest.approx((2.25, 1.75))
    # every labelled dot one sample: 2, 1, 0, 0, 0, 4
    mean, std = average_l1([video_a, video_b], how="labels")
    assert mean == pytest.approx(7 / 6) and std == pytest.approx(math.sqrt(77) / 6)
    # ROI means (NaN = empty) give the same ROI and video averages
    means = [np.array([1.0, np.nan, 0.0]), np.array([4.0])]
    assert average_l1(means, how="rois") == pytest.approx((5 / 3, math.sqrt(78 / 27)))
    assert average_l1(means, how="videos") == pytest.approx((2.25, 1.75))
    with pytest.raises(ValueError, match="per-label"):
        average_l1(means, how="labels")
    with pytest.raises(ValueError, match="how"):
        average_l1(means, how="median")
    assert all(math.isnan(v) for v in average_l1([[np.array([])]], how="rois"))
