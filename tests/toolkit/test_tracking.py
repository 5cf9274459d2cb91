"""Tracking through a closing/opening cycle, and the fast triangulation against the exact one."""

import numpy as np
from scipy.spatial import cKDTree
import pytest

from vocalgrid.toolkit.geometry import Plane, hle_rig
from vocalgrid.toolkit.tracking import RayTable, track_labels, triangulate_tracks


@pytest.fixture(scope="module")
def rig():
    return hle_rig()


def moving_dots(rig, n_frames=120, seed=0):
    """True dot pixels (F, N, 2) of a plane oscillating ±0.6 mm at 200 Hz and drifting, with a glottis that
    hides the central columns of dots for 9 frames of every 20-frame cycle; plus noisy detections."""
    rng = np.random.default_rng(seed)
    origins, directions = rig.beams()
    frames = np.arange(n_frames)
    depth = 50.0 + 0.6 * np.sin(2 * np.pi * frames / 20.0) + 0.004 * frames
    t = (depth[:, None] - origins[None, :, 2]) / directions[None, :, 2]
    uv = rig.camera.project(origins[None] + t[..., None] * directions[None])
    visible = rig.camera.contains(uv, margin_px=1.0)
    centre = np.nanmedian(uv[0, visible[0], 0])
    closing = (frames % 20) >= 11
    hidden = closing[:, None] & (np.abs(uv[..., 0] - centre) < 12.0)
    visible &= ~hidden
    detections = []
    truth = []
    for f in range(n_frames):
        beams = np.flatnonzero(visible[f])
        order = rng.permutation(len(beams))
        beams = beams[order]
        detections.append(uv[f, beams] + rng.normal(0, 0.05, (len(beams), 2)))
        truth.append(beams)
    return uv, visible, hidden, detections, truth


def test_labels_survive_a_closing_opening_cycle(rig):
    uv, visible, hidden, detections, truth = moving_dots(rig)
    start = 5
    tracks = track_labels(detections, rig, start_frame=start, beam_index=truth[start])
    nx, ny = rig.grid_shape
    labelled = tracks.valid.reshape(len(detections), nx * ny)
    got = tracks.uv_px.reshape(len(detections), nx * ny, 2)
    # every label is the right beam: the tracked pixel is that beam's true pixel
    error = np.linalg.norm(got - uv, axis=-1)[labelled]
    assert error.max() < 0.5
    # every visible beam that was labelled at the start is labelled in every frame, including frames after
    # it had vanished into the glottis
    expected = visible & visible[start][None]
    assert np.array_equal(labelled & expected, expected)
    reappeared = hidden[:-1] & ~hidden[1:] & visible[1:]
    assert reappeared.sum() > 50 and labelled[1:][reappeared].all()
    assert tracks.start_frame == start and np.nanmax(tracks.residual_px) < 0.5
    assert np.all(np.isnan(tracks.xyz_mm[~tracks.valid]))


def test_wrong_labels_are_rejected_by_triangulation(rig):
    uv, visible, hidden, detections, truth = moving_dots(rig, n_frames=10)
    wrong = truth[0].copy()
    wrong[:] = np.roll(wrong, 1)  # every dot gets another beam
    tracks = track_labels(detections, rig, start_frame=0, beam_index=wrong)
    assert tracks.valid[0].sum() < 0.05 * len(wrong)


def test_fast_triangulation_matches_the_exact_one(rig):
    hits = rig.beam_hits(Plane.at_depth(55.0))
    beams = np.flatnonzero(hits.inside)
    rng = np.random.default_rng(1)
    uv = hits.uv_px[beams] + rng.normal(0, 0.7, (len(beams), 2))
    exact = rig.triangulate(uv, beams)
    xyz, gap, residual, ok = triangulate_tracks(rig, np.zeros(len(beams), int), beams, uv[:, 0], uv[:, 1])
    assert np.allclose(xyz, exact.xyz_mm, atol=1e-4)
    assert np.allclose(gap, exact.gap_mm, atol=1e-5)
    assert np.allclose(residual, exact.residual_px, atol=1e-4)
    assert np.array_equal(ok, exact.valid)
    table = RayTable(rig.camera)
    u, v = np.meshgrid(np.linspace(-0.5, 255.5, 37), np.linspace(-0.5, 511.5, 53))
    pixels = np.stack([u.ravel(), v.ravel()], axis=-1)
    rays = rig.camera.unproject(pixels)
    assert np.allclose(table.normalized(pixels), rays[:, :2] / rays[:, 2:], atol=2e-6)  # ≈ 1e-3 px


def test_bad_input_is_refused(rig):
    uv, visible, hidden, detections, truth = moving_dots(rig, n_frames=4)
    with pytest.raises(ValueError, match="start_frame"):
        track_labels(detections, rig, start_frame=9, beam_index=truth[0])
    with pytest.raises(ValueError, match="beam_index"):
        track_labels(detections, rig, start_frame=0, beam_index=truth[0][:-1])
    with pytest.raises(ValueError, match="beam_index"):
        track_labels(detections, rig, start_frame=0, beam_index=truth[0] + 10_000)
    with pytest.raises(ValueError, match="inside"):
        track_labels([d + 1000 for d in detections], rig, start_frame=0, beam_index=truth[0])


@pytest.mark.parametrize("start", [0, 57, 119])
def test_streamed_tracking_equals_the_whole_video_at_once(rig, start):
    from vocalgrid.toolkit.tracking import track_labels_streamed

    uv, visible, hidden, detections, truth = moving_dots(rig, seed=2)
    beam_index = truth[start].astype(np.int64)
    table = RayTable(rig.camera)
    whole = track_labels(detections, rig, start_frame=start, beam_index=beam_index, table=table)
    counts = np.array([len(d) for d in detections])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    all_uv, all_frame = np.concatenate(detections), np.repeat(np.arange(len(detections)), counts)
    got = {
        name: np.full(getattr(whole, name).shape, -1.0)
        for name in ("uv_px", "xyz_mm", "valid", "residual_px", "gap_mm")
    }
    seen = np.zeros(len(detections), int)

    def sink(a, block):
        assert block.start_frame == start
        seen[a : a + block.n_frames] += 1
        for name in got:
            got[name][a : a + block.n_frames] = getattr(block, name)

    track_labels_streamed(
        lambda a, b: (all_uv[offsets[a] : offsets[b]], all_frame[offsets[a] : offsets[b]]),
        len(detections),
        rig,
        start_frame=start,
        beam_index=beam_index,
        sink=sink,
        table=table,
        block_frames=16,
    )
    assert np.all(seen == 1)
    again = track_labels(
        detections, rig, start_frame=start, beam_index=beam_index, table=table, block_frames=16
    )
    for name in got:
        assert np.array_equal(
            got[name].astype(getattr(again, name).dtype), getattr(again, name), equal_nan=True
        ), name


def test_a_dot_half_under_the_glottis_edge_is_dropped_and_one_clear_of_it_kept():
    from vocalgrid.toolkit.detection import Dots
    from vocalgrid.toolkit.tracking.pipeline import _outside_glottis

    mask = np.zeros((100, 100), bool)
    mask[40:60, 45:55] = True  # the open glottis
    # centres 1 px and 4 px left of the mask's edge (column 45), one inside, one far away
    uv = np.array([[44.0, 50.0], [41.0, 50.0], [50.0, 50.0], [10.0, 10.0]])
    dots = Dots(uv_px=uv, peak=np.ones(4), score=np.ones(4))
    kept = _outside_glottis(dots, mask, spacing_px=9.4)  # a dot's footprint: two dot sigma, 2 px here
    assert kept.uv_px.tolist() == [[41.0, 50.0], [10.0, 10.0]]


def test_an_ambiguous_closed_frame_hands_the_labelling_to_another_frame_of_the_video(rig):
    # frames 0-15 (frame 0: the first of the smallest glottal area) show a 3 × 3 patch of dots, which several
    # offsets fit; key frame 16 shows the whole grid. The video is labelled from frame 16 and tracked back
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.tracking import label_video, label_video_stream

    hits = rig.beam_hits(Plane.at_depth(50.0))
    xy = np.stack(np.divmod(np.arange(len(hits.uv_px)), rig.grid_shape[1]), axis=1)
    patch = hits.inside & np.all(np.abs(xy - 9) < 2, axis=1)
    small = faint_dot_frame(hits.uv_px[patch], contrast=0.6, rng=1)
    guessed = label_video(small[None], rig)  # nothing decides: the best guess, with its low confidence
    assert (guessed.start_beam_index >= 0).sum() >= 8 and guessed.offset_confidence < 0.5
    with pytest.raises(ValueError, match="ambiguous grid offset"):  # unless a least confidence is asked for
        label_video_stream(small[None], rig, _NoSink(), min_confidence=0.5)
    full = faint_dot_frame(hits.uv_px[hits.inside], contrast=0.6, rng=2)
    result = label_video(np.stack([small] * 16 + [full]), rig)
    assert result.tracks.start_frame == 16 and result.offset_confidence >= 0.5
    truth = np.flatnonzero(hits.inside)
    labelled = result.start_beam_index >= 0
    assert labelled.sum() >= 0.95 * len(truth)
    distance, nearest = cKDTree(hits.uv_px[truth]).query(result.dots[16].uv_px[labelled])
    assert np.all(distance < 1.0) and np.array_equal(truth[nearest], result.start_beam_index[labelled])
    # the patch's dots are tracked into frame 0 with their beams
    assert result.tracks.labelled_per_frame()[0] >= 8
    # when every frame is ambiguous the message says how many were tried
    with pytest.raises(ValueError, match=r"ambiguous grid offset.*other frame\(s\) of the video"):
        label_video_stream(
            np.stack([small, faint_dot_frame(hits.uv_px[patch], contrast=0.6, rng=3)]),
            rig,
            _NoSink(),
            keyframe_every=1,
            min_confidence=0.5,
        )


def test_labels_that_miss_their_beams_do_not_count_as_a_labelled_frame(rig):
    # the LPU rolled by 20°, beyond the roll the labeller fits (12°, and 8.6° more of any turn): most of the
    # labels it gives miss their beams by more than the tracker's 2 px, which used to leave a labels file with
    # a few dozen dubious labels and no error. A 9° roll (refused before issue 23) is inside the range and
    # fits.
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import moved_rig
    from vocalgrid.toolkit.labelling import corrected_rig
    from vocalgrid.toolkit.tracking import label_video

    hits = moved_rig(rig, roll_rad=np.radians(20.0)).beam_hits(Plane.at_depth(50.0))
    image = faint_dot_frame(hits.uv_px[hits.inside], contrast=0.5, rng=1)
    with pytest.raises(
        ValueError,
        match=r"rig/grid mismatch: \d+ of the \d+ labels .* miss their beams by more than 2 px .*rolled by "
              r"up to ±12°",
    ):
        label_video(image[None], rig)
    hits = corrected_rig(rig, (0.0, 0.0, float(np.radians(9.0)))).beam_hits(Plane.at_depth(50.0))
    image = faint_dot_frame(hits.uv_px[hits.inside], contrast=0.5, rng=1)
    result = label_video(image[None], rig)
    assert (result.start_beam_index >= 0).sum() >= 0.95 * hits.inside.sum()
    assert abs(np.degrees(np.linalg.norm(result.lpu_correction_rad)) - 9.0) < 0.5


class _NoSink:
    """A label sink that keeps nothing."""

    def segmentation(self, *args):
        pass

    def tracks(self, *args):
        pass
