"""Dots followed through a video from key frames (the labelling pipeline's detection): as accurate and
nearly as complete as a full detection of every frame, dots that vanish come back, none is doubled."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from vocalgrid.toolkit.detection import (
    FollowedDots,
    detect_dots,
    detect_dots_to_follow,
    detect_dots_video,
    estimate_dot_spacing_px,
    follow_dots,
    with_dots_gone_since,
)
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig


def moving_dots(n_frames=12, shape=(80, 90), spacing=10.0, sigma=1.5, step=(0.35, -0.2), noise=1.0, seed=0):
    """Frames of a dot grid moving by ``step`` px per frame; the true centres per frame."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    base = np.array(
        [
            (u, v)
            for u in np.arange(15.2, shape[1] - 15, spacing)
            for v in np.arange(15.7, shape[0] - 15, spacing)
        ]
    )
    frames, truth = [], []
    for f in range(n_frames):
        centres = base + f * np.asarray(step)
        image = np.full(shape, 40.0)
        for u, v in centres:
            image += 150 * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma**2))
        image += rng.normal(0, noise, shape)
        frames.append(np.clip(image, 0, 255).astype(np.uint8))
        truth.append(centres)
    return np.stack(frames), truth


def test_followed_dots_keep_subpixel_precision_as_they_move():
    frames, truth = moving_dots()
    state = detect_dots_to_follow(frames[0], spacing_px=10.0)
    assert isinstance(state, FollowedDots) and state.seen.all() and len(state.dots) == len(truth[0])
    for f in range(1, len(frames)):
        state = follow_dots(frames[f], state, spacing_px=10.0)
        distance, _ = cKDTree(state.dots.uv_px).query(truth[f])
        assert len(state.dots) == len(truth[f]) and distance.max() < 0.15, (
            f
        )  # 4 px travelled by the last frame
    full = detect_dots(frames[-1], spacing_px=10.0)
    assert np.abs(np.sort(full.uv_px, axis=0) - np.sort(state.dots.uv_px, axis=0)).max() < 0.1


def test_a_vanished_dot_is_looked_for_where_it_was_and_comes_back():
    frames, truth = moving_dots(step=(0.0, 0.0))
    u, v = truth[0][7]
    rows, cols = np.mgrid[0 : frames.shape[1], 0 : frames.shape[2]]
    hidden = frames.copy()
    patch = ((cols - u) ** 2 + (rows - v) ** 2) <= 9
    hidden[3:6][:, patch] = 40  # the dot is gone in frames 3–5
    state = detect_dots_to_follow(hidden[0], spacing_px=10.0)
    seen = []
    for f in range(1, len(hidden)):
        state = follow_dots(hidden[f], state, spacing_px=10.0)
        seen.append(cKDTree(state.dots.uv_px).query([u, v])[0] < 0.3)
    assert seen == [True, True, False, False, False, True, True, True, True, True, True]
    assert len(state.uv_px) == len(truth[0])  # the entry stayed while unseen


def test_a_dot_absent_from_a_key_frame_is_taken_over_from_the_one_before():
    frames, truth = moving_dots(step=(0.0, 0.0))
    earlier = detect_dots_to_follow(frames[0], spacing_px=10.0)
    u, v = truth[0][4]
    rows, cols = np.mgrid[0 : frames.shape[1], 0 : frames.shape[2]]
    without = frames[1].copy()
    without[((cols - u) ** 2 + (rows - v) ** 2) <= 9] = 40
    key = detect_dots_to_follow(without, spacing_px=10.0)
    merged = with_dots_gone_since(key, earlier, spacing_px=10.0)
    assert len(merged.uv_px) == len(key.uv_px) + 1 and merged.seen.sum() == len(key.uv_px)
    assert np.allclose(merged.uv_px[~merged.seen][0], (u, v), atol=0.15)
    back = follow_dots(frames[2], merged, spacing_px=10.0)
    assert back.seen.all() and len(back.dots) == len(truth[0])


def test_two_entries_on_one_dot_become_one():
    frames, _ = moving_dots(step=(0.0, 0.0))
    state = detect_dots_to_follow(frames[0], spacing_px=10.0)
    doubled = FollowedDots(
        uv_px=np.concatenate([state.uv_px, state.uv_px[:1] + 0.8]),
        noise=np.concatenate([state.noise, state.noise[:1]]),
        seen=np.ones(len(state.uv_px) + 1, bool),
        peak=np.concatenate([state.peak, state.peak[:1]]),
        score=np.concatenate([state.score, state.score[:1]]),
        floor=state.floor,
    )
    after = follow_dots(frames[1], doubled, spacing_px=10.0)
    assert len(after.dots) == len(state.uv_px)


def test_video_detection_from_key_frames_matches_full_detection_of_every_frame():
    rig = hle_rig()
    video = synthetic_laser_video(rig, 64, rng=3)
    spacing = estimate_dot_spacing_px(video.frames[0], rig=rig)
    truth = video.beam_uv_px.reshape(len(video.frames), -1, 2)

    def recall_and_error(per_frame):
        recall, error = [], []
        for f, dots in enumerate(per_frame):
            visible = truth[f][np.isfinite(truth[f][:, 0])]
            distance, _ = cKDTree(dots.uv_px).query(visible, distance_upper_bound=1.5)
            recall.append(np.isfinite(distance).mean())
            error.append(np.median(distance[np.isfinite(distance)]))
        return np.mean(recall), np.median(error)

    full_recall, full_error = recall_and_error(detect_dots_video(video.frames, spacing_px=spacing))
    followed = detect_dots_video(video.frames, spacing_px=spacing, keyframe_every=16)
    recall, error = recall_and_error(followed)
    assert full_recall > 0.99 and recall > full_recall - 0.01
    assert error < max(1.25 * full_error, 0.03)
    key = detect_dots(video.frames[16], spacing_px=spacing)  # a key frame is a full detection
    assert np.array_equal(followed[16].uv_px, key.uv_px)


def test_key_frame_interval_is_checked():
    with pytest.raises(ValueError, match="keyframe_every"):
        detect_dots_video(np.zeros((2, 20, 20), np.uint8), spacing_px=5.0, keyframe_every=0)


def test_following_several_runs_at_once_gives_the_same_dots():
    from vocalgrid.toolkit.detection import follow_dots_batch

    a, _ = moving_dots(seed=1)
    b, _ = moving_dots(step=(-0.3, 0.25), seed=2)
    states = [
        detect_dots_to_follow(a[0], spacing_px=10.0),
        detect_dots_to_follow(b[0], spacing_px=10.0),
        FollowedDots(
            uv_px=np.zeros((0, 2)),
            noise=np.zeros(0),
            seen=np.zeros(0, bool),
            peak=np.zeros(0),
            score=np.zeros(0),
            floor=0.0,
        ),
    ]
    for f in range(1, 5):
        together = follow_dots_batch([a[f], b[f], a[f]], states, spacing_px=10.0)
        alone = [
            follow_dots(frame, state, spacing_px=10.0) for frame, state in zip([a[f], b[f], a[f]], states)
        ]
        for x, y in zip(together, alone):
            assert (
                np.array_equal(x.uv_px, y.uv_px)
                and np.array_equal(x.seen, y.seen)
                and np.array_equal(x.score, y.score)
            )
        states = together
    with pytest.raises(ValueError, match="one FollowedDots per frame"):
        follow_dots_batch([a[1]], states, spacing_px=10.0)
