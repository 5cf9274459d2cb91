"""The L1 grid error and coverage: the truth scores perfectly, known perturbations score the known error."""

import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.labelling import (
    grid_l1,
    match_dots,
    median_spacing_px,
    score_labelling,
    simulate_detections,
)
from vocalgrid.toolkit.geometry import Plane, hle_rig


def truth_frame(depth_mm=55.0):
    rig = hle_rig()
    hits = rig.beam_hits(Plane(np.array([0.0, 0.0, depth_mm]), np.array([0.1, 0.0, 1.0])))
    nx, ny = rig.grid_shape
    uv = np.where(hits.inside[:, None], hits.uv_px, np.nan).reshape(nx, ny, 2)
    return uv, (nx, ny)


def visible_dots(gt):
    flat = gt.reshape(-1, 2)
    ids = np.flatnonzero(np.all(np.isfinite(flat), axis=1))
    return flat[ids], ids


def test_ground_truth_as_prediction_scores_perfectly():
    gt, _ = truth_frame()
    uv, ids = visible_dots(gt)
    order = np.random.default_rng(0).permutation(len(ids))  # the order of the dots must not matter
    score = score_labelling(uv[order], ids[order], gt, rng=1)
    assert score.l1_mean == 0.0 and score.l1_roi_mean == 0.0
    assert score.coverage == 1.0 and score.exact_rate == 1.0
    assert score.n_false_labels == 0 and score.n_empty_rois == 0
    assert score.l1_roi.shape == (20,)


def test_a_global_offset_of_one_column_scores_one():
    gt, (nx, ny) = truth_frame()
    uv, ids = visible_dots(gt)
    x, y = np.divmod(ids, ny)
    shifted = np.where(x + 1 < nx, (x + 1) * ny + y, -1)  # labels that would leave the grid stay unlabelled
    score = score_labelling(uv, shifted, gt, rng=2)
    assert score.l1_mean == 1.0
    assert np.all(score.l1_roi[np.isfinite(score.l1_roi)] == 1.0)
    assert score.coverage == pytest.approx(np.mean(x + 1 < nx))
    assert score.exact_rate == 0.0


def test_unlabelled_and_undetected_dots_lower_coverage_not_l1():
    gt, _ = truth_frame()
    uv, ids = visible_dots(gt)
    labels = ids.copy()
    labels[:10] = -1  # detected but unlabelled
    score = score_labelling(uv[5:], labels[5:], gt)  # the first 5 are not even detected
    assert score.l1_mean == 0.0
    assert score.n_labelled == len(ids) - 10
    assert score.coverage == pytest.approx((len(ids) - 10) / len(ids))
    assert score.n_detected == len(ids) - 5


def test_spurious_labelled_dots_are_false_labels():
    gt, _ = truth_frame()
    uv, ids = visible_dots(gt)
    spurious = np.array([[-100.0, -100.0]])
    score = score_labelling(np.concatenate([uv, spurious]), np.concatenate([ids, [-1]]), gt)
    assert score.n_false_labels == 0
    free_beam = np.setdiff1d(np.arange(gt.shape[0] * gt.shape[1]), ids)[0]
    score = score_labelling(np.concatenate([uv, spurious]), np.concatenate([ids, [free_beam]]), gt)
    assert score.n_false_labels == 1 and score.l1_mean == 0.0


def test_matching_is_one_to_one_within_the_radius():
    gt, _ = truth_frame()
    uv, ids = visible_dots(gt)
    spacing = median_spacing_px(gt)
    doubled = np.concatenate([uv[:1] + 0.3, uv[:1] - 0.1])  # two predictions near one truth
    match = match_dots(doubled, gt)
    assert sorted(match.true_beam.tolist()) == [-1, ids[0]]
    assert match.true_beam[1] == ids[0]  # the closer one wins
    far = uv[:1] + 0.45 * spacing
    assert match_dots(far, gt).true_beam[0] == -1


def test_grid_l1_values():
    assert grid_l1(np.array([0, 5, -1]), np.array([0, 0, 3]), (3, 4)).tolist()[:2] == [0.0, 2.0]
    assert np.isnan(grid_l1(np.array([-1]), np.array([3]), (3, 4))[0])
    with pytest.raises(ValueError, match="same shape"):
        grid_l1(np.array([1, 2]), np.array([1]), (3, 4))


def test_simulated_detections_have_the_requested_statistics():
    gt, _ = truth_frame()
    uv, _ = visible_dots(gt)
    dots = simulate_detections(gt, rng=3, noise_px=0.3, drop_fraction=0.1, spurious_fraction=0.05)
    n_spurious = round(0.05 * len(uv))
    assert abs((len(dots) - n_spurious) - 0.9 * len(uv)) < 4 * np.sqrt(0.09 * len(uv))
    match = match_dots(dots, gt)
    real = match.true_beam >= 0
    error = dots[real] - gt.reshape(-1, 2)[match.true_beam[real]]
    assert np.std(error) == pytest.approx(0.3, rel=0.15)
    with pytest.raises(ValueError, match="drop_fraction"):
        simulate_detections(gt, drop_fraction=1.5)


def test_score_checks_its_inputs():
    gt, _ = truth_frame()
    uv, ids = visible_dots(gt)
    with pytest.raises(ValueError, match="beam_index"):
        score_labelling(uv, ids[:-1], gt)
    with pytest.raises(ValueError, match="gt_beam_uv_px"):
        score_labelling(uv, ids, gt.reshape(-1, 2))
