"""Realism statistics on synthetic frames whose statistics are known by construction."""

import math

import cv2
import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.realism import dot_statistics, frame_realism, glottis_shape, highlight_density, local_background, summarize_realism


def lattice_frame(*, background=60.0, amplitude=15.0, sigma_px=1.1, spacing_px=9, noise_dn=0.0, seed=0, shape=(200, 160)):
    """Gaussian dots centred on whole pixels of a square lattice over a flat background (+ white noise)."""
    height, width = shape
    rows, cols = np.mgrid[0:height, 0:width]
    centres = np.array([(u, v) for v in range(10, height - 10, spacing_px) for u in range(10, width - 10, spacing_px)], float)
    frame = np.full(shape, background)
    for u, v in centres:
        frame += amplitude * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma_px**2))
    frame += np.random.default_rng(seed).normal(0.0, noise_dn, shape)
    return frame, centres


def test_contrast_peak_spacing_and_sigma_of_clean_dots():
    frame, uv = lattice_frame()
    stats = frame_realism(frame, uv)
    assert stats.n_dots == len(uv)
    assert stats.contrast == pytest.approx(15.0 / 60.0, rel=0.01)  # bg: the median includes faint tails
    assert stats.peak_dn == pytest.approx(15.0, rel=0.01)
    assert stats.spacing_px == pytest.approx(9.0)
    # the 5 × 5 window trims the tails: a sampled Gaussian of σ 1.1 has √(moment / 2) = 1.02 there
    r, c = np.mgrid[-2:3, -2:3]
    w = np.exp(-(r**2 + c**2) / (2 * 1.1**2))
    assert stats.sigma_px == pytest.approx(math.sqrt((w * (r**2 + c**2)).sum() / w.sum() / 2), rel=0.01)
    assert stats.mean_grey == pytest.approx(frame.mean())


def test_sigma_grows_with_the_dot_size():
    sigmas = [frame_realism(*lattice_frame(sigma_px=s)).sigma_px for s in (0.7, 1.0, 1.3)]
    assert sigmas[0] < sigmas[1] < sigmas[2]
    assert sigmas[1] == pytest.approx(1.0, rel=0.05)


def test_noise_is_the_robust_std_of_the_high_passed_frame():
    plain, _ = lattice_frame(amplitude=0.0, noise_dn=1.5, seed=3)
    assert frame_realism(plain, np.zeros((0, 2))).noise_dn == pytest.approx(1.5, rel=0.05)
    frame, uv = lattice_frame(noise_dn=1.5, seed=3)
    stats = frame_realism(frame, uv)
    assert 1.5 < stats.noise_dn < 2.0  # the dots' own pixels add to the spread of the high-passed frame
    assert stats.peak_over_noise == pytest.approx(stats.peak_dn / stats.noise_dn)
    assert 13.5 <= stats.peak_dn <= 15.0 + 4 * 1.5  # the noisy local median and the max over 3 × 3 pixels


def test_dots_near_the_border_and_nan_dots_are_left_out():
    frame, _ = lattice_frame()
    stats = dot_statistics(frame, np.array([[1.0, 50.0], [np.nan, np.nan], [10.0, 10.0]]))
    assert len(stats.peak_dn) == 1


def test_unlit_background_has_no_contrast_and_no_lit_pixels():
    frame = np.zeros((64, 64))
    stats = frame_realism(frame, np.array([[30.0, 30.0]]))
    assert math.isnan(stats.contrast) and math.isnan(stats.median_lit_grey)
    bg, hp = local_background(frame)
    assert not bg.any() and not hp.any()


def test_highlights_are_counted_as_blobs_per_lit_area():
    frame = np.full((100, 100), 40.0)
    for r, c in [(20, 20), (50, 70), (80, 30)]:
        frame[r : r + 2, c : c + 2] = 200.0
    bg, hp = local_background(frame)
    assert highlight_density(hp, bg >= 5) == pytest.approx(3 * 1e4 / 1e4)
    assert frame_realism(frame, np.zeros((0, 2))).highlights_per_10k == pytest.approx(3.0)


def test_glottis_length_over_width_of_an_ellipse():
    mask = np.zeros((200, 100), np.uint8)
    cv2.ellipse(mask, (50, 100), (6, 60), 0, 0, 360, 1, -1)  # half-axes 6 (width) and 60 (length)
    shape = glottis_shape(mask > 0)
    assert shape.length_px == pytest.approx(121, rel=0.03)  # drawn with both end pixels: 2·60 + 1
    assert shape.width_px == pytest.approx(13, rel=0.05)
    assert shape.length_over_width == pytest.approx(121 / 13, rel=0.06)
    assert glottis_shape(np.zeros((10, 10), bool)) is None


def test_summary_ranges():
    a = frame_realism(*lattice_frame(amplitude=10.0))
    b = frame_realism(*lattice_frame(amplitude=20.0))
    summary = summarize_realism([a, b])
    assert summary.low["contrast"] == pytest.approx(10 / 60, rel=0.01)
    assert summary.high["contrast"] == pytest.approx(20 / 60, rel=0.01)
    assert summary.median["contrast"] == pytest.approx(0.5 * (a.contrast + b.contrast))


def test_workflow_on_real_like_images(tmp_path):
    from vocalgrid.workflows.realism import evaluate_realism, find_real_frames, realism_markdown, realism_picture

    frame, _ = lattice_frame(shape=(256, 128), amplitude=20.0, noise_dn=1.0, spacing_px=8)
    image = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "A.png"), image)
    mask = np.zeros(image.shape, np.uint8)
    cv2.ellipse(mask, (64, 128), (4, 40), 0, 0, 360, 255, -1)
    cv2.imwrite(str(tmp_path / "A_glottis_mask.png"), mask)
    assert find_real_frames([tmp_path]) == [tmp_path / "A.png"]
    report = evaluate_realism([tmp_path], [])
    stats = report.real[0].summary.median
    assert stats["contrast"] == pytest.approx(20 / 60, rel=0.2)
    assert stats["spacing_px"] == pytest.approx(8.0, abs=0.5)
    assert stats["glottis_length_over_width"] == pytest.approx(81 / 9, rel=0.1)
    table = realism_markdown(report)
    assert "real: A" in table and "dot contrast" in table
    assert realism_picture(report).shape[0] == 512
