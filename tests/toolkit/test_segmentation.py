"""Glottis segmentation of a synthetic laser-grid video."""

import numpy as np
import pytest
from vocalgrid.toolkit.evaluation.segmentation import score_segmentation
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.segmentation import dark_threshold, glottal_midline, segment_glottis


@pytest.fixture(scope="module")
def video():
    return synthetic_laser_video(hle_rig(), 30, glottis_width_px=14.0, rng=3)


def test_segments_the_opening_glottis(video):
    seg = segment_glottis(video.frames, mode="laser")
    assert seg.mode == "laser"
    score = score_segmentation(seg.masks, video.glottis)
    assert score.iou > 0.8
    truth_area = video.glottis.sum(axis=(1, 2))
    assert truth_area[seg.closed_frame] == truth_area.min()
    assert np.corrcoef(seg.area_px, truth_area)[0, 1] > 0.98
    open_frame = int(np.argmax(truth_area))
    top, bottom = seg.midline_px[open_frame]
    columns = np.nonzero(video.glottis[open_frame])[1]
    assert abs(top[0] - columns.mean()) < 1.5 and abs(bottom[0] - columns.mean()) < 1.5
    assert np.all(np.isnan(seg.midline_px[truth_area == 0]))
    assert seg.roi_mask[video.glottis.any(axis=0)].all()


def test_laser_callers_keep_the_laser_method_and_the_other_modes_cope_with_dots(video):
    laser = segment_glottis(video.frames, spacing_px=9.0)
    assert laser.mode == "laser"
    assert np.array_equal(laser.masks, segment_glottis(video.frames, mode="laser", spacing_px=9.0).masks)
    assert score_segmentation(segment_glottis(video.frames, mode="video").masks, video.glottis).iou > 0.7
    open_frame = int(np.argmax(video.glottis.sum(axis=(1, 2))))
    single = segment_glottis(video.frames[open_frame : open_frame + 1], spacing_px=9.0)
    assert single.mode == "frame"
    assert score_segmentation(single.masks, video.glottis[open_frame : open_frame + 1]).iou > 0.7


def test_midline_of_a_slanted_slit():
    mask = np.zeros((50, 40), bool)
    for row in range(10, 41):
        col = int(round(5 + 0.5 * row))
        mask[row, col - 1 : col + 2] = True
    line = glottal_midline(mask)
    assert line[0, 1] == 10 and line[1, 1] == 40
    assert line[0, 0] == pytest.approx(10.0, abs=0.3) and line[1, 0] == pytest.approx(25.0, abs=0.3)
    assert np.all(np.isnan(glottal_midline(np.zeros((5, 5), bool))))


def test_a_video_that_never_opens_has_no_glottis():
    video = synthetic_laser_video(hle_rig(), 8, glottis_width_px=0.0, rng=1)
    seg = segment_glottis(video.frames, mode="laser")
    assert seg.area_px.sum() == 0
    assert segment_glottis(video.frames, mode="video").area_px.sum() == 0
    assert dark_threshold(np.full(100, 50.0)) == 0.0


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="frames"):
        segment_glottis(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="roi_mask"):
        segment_glottis(np.zeros((2, 20, 20), np.uint8), roi_mask=np.ones((3, 3), bool), spacing_px=5.0)


def test_laser_statistics_in_chunks_equal_the_whole_video(video):
    from concurrent.futures import ThreadPoolExecutor

    from vocalgrid.toolkit.segmentation.glottis import LaserGlottisStatistics, laser_glottis_masks

    whole = segment_glottis(video.frames, spacing_px=9.0)
    with ThreadPoolExecutor(2) as pool:
        for step in (1, 7, 30):
            statistics = LaserGlottisStatistics(video.frames.shape[1:], 9.0)
            for a in range(0, len(video.frames), step):
                statistics.update(video.frames[a : a + step], executor=pool)
            roi, threshold = statistics.finish()
            assert np.array_equal(roi, whole.roi_mask) and threshold == whole.threshold
            masks, area, midline = laser_glottis_masks(video.frames[3:11], roi, threshold, executor=pool)
            assert np.array_equal(masks, whole.masks[3:11]) and np.array_equal(area, whole.area_px[3:11])
            assert np.array_equal(midline, whole.midline_px[3:11], equal_nan=True)


def test_masks_filtered_in_the_roi_box_equal_the_whole_frame_masks():
    from vocalgrid.toolkit.segmentation.glottis import laser_glottis_mask, roi_box

    rng = np.random.default_rng(5)
    rows, cols = np.mgrid[0:60, 0:50]
    for trial in range(6):
        frame = rng.integers(0, 255, (60, 50)).astype(np.uint8)
        frame[rng.random((60, 50)) < 0.3] = 5  # dark specks and blobs, some at the box's edge
        centre = rng.uniform(0, [50, 60])
        roi = ((cols - centre[0]) / rng.uniform(3, 25)) ** 2 + (
            (rows - centre[1]) / rng.uniform(3, 30)
        ) ** 2 <= 1
        if trial == 5:
            roi[:] = False
        box = roi_box(roi)
        for threshold in (20.0, 120.0):
            whole = laser_glottis_mask(frame, roi, threshold)
            assert np.array_equal(laser_glottis_mask(frame, roi, threshold, box=box), whole)
            assert np.array_equal(glottal_midline(whole, box=box), glottal_midline(whole), equal_nan=True)


def test_long_videos_take_their_statistics_from_runs_spread_over_them():
    from vocalgrid.toolkit.segmentation.glottis import LaserGlottisStatistics
    from vocalgrid.toolkit.tracking.pipeline import _STATISTICS_FRAMES, _STATISTICS_RUNS, _statistics_spans

    assert _statistics_spans(300, 128) == [(0, 128), (128, 256), (256, 300)]
    spans = _statistics_spans(16_000, 48)
    assert sum(b - a for a, b in spans) == _STATISTICS_FRAMES and all(b - a <= 48 for a, b in spans)
    starts = [a for k, (a, b) in enumerate(spans) if k == 0 or a != spans[k - 1][1]]
    assert len(starts) == _STATISTICS_RUNS and starts[0] == 0 and spans[-1][1] == 16_000
    assert all(
        end <= start for (_, end), (start, _) in zip(spans[:-1], spans[1:])
    )  # in order, never overlapping
    # the frame-to-frame change is counted within runs only
    frames = np.zeros((6, 20, 20), np.uint8)
    frames[3:] = 200
    statistics = LaserGlottisStatistics((20, 20), 5.0)
    statistics.update(frames[:3])
    statistics.update(frames[3:], follows=False)
    assert statistics.n_frames == 6 and np.all(statistics.variation == 0)
    statistics.update(frames[:1])  # follows the last frame: one more change, of 200
    assert np.allclose(statistics.variation, 200 / 5)
