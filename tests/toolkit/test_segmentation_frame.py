"""Glottis segmentation of single frames and of videos without laser, on synthetic frames with known masks."""

import numpy as np
import pytest
from glottis_synth import glottis_frame, glottis_video

from vocalgrid.toolkit.evaluation.segmentation import mask_iou
from vocalgrid.toolkit.segmentation import (
    FrameSegmentation,
    segment_glottis,
    segment_glottis_frame,
    segment_glottis_video,
    to_grey,
)


@pytest.mark.parametrize(
    "options", [{}, {"angle_deg": 20.0}, {"opening_px": 20.0, "angle_deg": -15.0}, {"opening_px": 4.0}]
)
def test_finds_the_dark_gap_between_the_folds(options):
    for seed in (0, 1):
        image, truth = glottis_frame(seed, **options)
        result = segment_glottis_frame(image)
        assert isinstance(result, FrameSegmentation)
        assert result.found and result.area_px == result.mask.sum()
        assert mask_iou(result.mask, truth) > 0.85
        assert result.darkness > 0.7
        assert not result.field_of_view[0, 0] and result.field_of_view[256, 128]


def test_colour_laser_dots_and_bit_depths_give_the_same_glottis():
    grey, truth = glottis_frame(3)
    reference = segment_glottis_frame(grey).mask
    colour, _ = glottis_frame(3, colour=True)
    dotted, _ = glottis_frame(3, dots=True)
    assert mask_iou(segment_glottis_frame(colour).mask, truth) > 0.85
    assert mask_iou(segment_glottis_frame(dotted).mask, truth) > 0.85
    assert mask_iou(segment_glottis_frame(grey.astype(np.uint16) * 257).mask, reference) > 0.98
    assert mask_iou(segment_glottis_frame(grey / 255.0).mask, reference) > 0.98
    assert to_grey(colour).shape == grey.shape


def test_a_closed_glottis_gives_an_empty_mask():
    for seed in range(3):
        image, truth = glottis_frame(seed, opening_px=0.0)
        assert not truth.any()
        result = segment_glottis_frame(image)
        assert not result.found and result.area_px == 0 and not result.mask.any()
        assert np.isnan(result.threshold) or result.darkness < 0.5
    assert not segment_glottis_frame(np.full((64, 64), 120, np.uint8)).found
    assert not segment_glottis_frame(np.zeros((64, 64), np.uint8)).found


def test_roi_limits_the_search():
    image, truth = glottis_frame(4)
    roi = np.zeros(truth.shape, bool)
    roi[:, :40] = True
    assert not segment_glottis_frame(image, roi_mask=roi).found


def test_bad_frames_and_options_are_refused():
    with pytest.raises(ValueError, match="image"):
        segment_glottis_frame(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="image"):
        segment_glottis_frame(np.zeros((20, 20, 5)))
    with pytest.raises(ValueError, match="finite"):
        segment_glottis_frame(np.full((20, 20), np.nan))
    with pytest.raises(ValueError, match="roi_mask"):
        segment_glottis_frame(np.zeros((20, 20)), roi_mask=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="boundary_fraction"):
        segment_glottis_frame(np.zeros((20, 20)), boundary_fraction=1.5)
    with pytest.raises(ValueError, match="mode"):
        segment_glottis(np.zeros((2, 20, 20)), mode="magic")


@pytest.fixture(scope="module")
def oscillating():
    return glottis_video(24, period=8.0, rng=5)


def test_video_mode_follows_the_opening_and_closing(oscillating):
    frames, truth = oscillating
    seg = segment_glottis(frames)
    assert seg.mode == "video" and seg.masks.shape == truth.shape
    true_area = truth.sum(axis=(1, 2))
    assert np.corrcoef(seg.area_px, true_area)[0, 1] > 0.97
    assert np.all(seg.area_px[true_area == 0] == 0)
    open_frames = true_area > 0
    assert np.mean([mask_iou(p, t) for p, t in zip(seg.masks[open_frames], truth[open_frames])]) > 0.8
    assert true_area[seg.closed_frame] == 0
    assert seg.roi_mask[truth.any(axis=0)].all()
    masks, roi, relative = segment_glottis_video(frames)
    assert np.array_equal(masks, seg.masks) and 0.2 <= relative <= 0.9


def test_colour_video_and_auto_mode(oscillating):
    frames, truth = glottis_video(10, period=8.0, rng=6, colour=True)
    seg = segment_glottis(frames)
    assert seg.mode == "video" and seg.masks.shape == truth.shape
    assert np.corrcoef(seg.area_px, truth.sum(axis=(1, 2)))[0, 1] > 0.95
    single = segment_glottis(oscillating[0][2:3])
    assert single.mode == "frame" and mask_iou(single.masks[0], oscillating[1][2]) > 0.85
    framewise = segment_glottis(oscillating[0], mode="frame")
    assert (
        framewise.mode == "frame"
        and np.corrcoef(framewise.area_px, oscillating[1].sum(axis=(1, 2)))[0, 1] > 0.95
    )


def test_a_video_that_never_opens_is_empty():
    frames, _ = glottis_video(6, opening_px=0.0, rng=2)
    seg = segment_glottis(frames)
    assert seg.area_px.sum() == 0 and np.isnan(seg.threshold) and not seg.roi_mask.any()
