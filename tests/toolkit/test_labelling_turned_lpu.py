"""Labelling a frame whose LPU sits slightly turned against its calibration (as on real recordings).

A turn of the LPU by about one beam angle can mimic a whole-grid shift by one beam, so the labeller must
fit the turn together with the offset and tell the two apart by the grid's extent and its visible edges.
The frames are synthetic: faint dots (contrast ≈ 0.2, as on real tissue) of the turned rig on a lit plane.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from vocalgrid.datasets import load_rig
from vocalgrid.toolkit.detection import detect_dots
from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
from vocalgrid.toolkit.geometry import Plane
from vocalgrid.toolkit.labelling import corrected_rig, fit_lpu_correction, label_frame

# (rotation vector in degrees, plane depth in mm): turns of 0.7–2.4° (1–3 beam angles) about varied axes
CASES = [
    ((0.35, -1.1, 0.6), 66.0),
    ((-1.5, 0.9, 1.4), 53.0),
    ((0.3, 0.5, -0.4), 44.0),
    ((1.2, 1.3, -1.6), 58.0),
]


@pytest.fixture(scope="module")
def rig():
    return load_rig("hle")


def test_the_turn_is_recovered_from_labelled_dots(rig):
    turn = np.radians([0.6, -0.9, 0.4])
    hits = corrected_rig(rig, tuple(turn)).beam_hits(Plane.at_depth(60.0))
    beams = np.flatnonzero(hits.inside)
    fitted = fit_lpu_correction(rig, hits.uv_px[beams], beams)
    # the turn about the camera–LPU baseline leaves the epipolar planes in place; the rest is recovered
    origin = rig.projector.origin_mm / np.linalg.norm(rig.projector.origin_mm)
    error = np.asarray(fitted) - turn
    error -= origin * (error @ origin)
    assert np.degrees(np.linalg.norm(error)) < 0.02


def test_a_turned_lpu_is_labelled_exactly_or_refused(rig):
    refused = 0
    for case, (turn_deg, depth) in enumerate(CASES):
        true_rig = corrected_rig(rig, tuple(np.radians(turn_deg)))
        hits = true_rig.beam_hits(Plane.at_depth(depth))
        beams = np.flatnonzero(hits.inside)
        image = faint_dot_frame(hits.uv_px[beams], rng=case)
        dots = detect_dots(image, spacing_px=9.4)
        result = label_frame(dots.uv_px, rig, frame=image)
        if result.ambiguous:  # an honest refusal: no label at all
            assert result.n_labelled == 0
            refused += 1
            continue
        distance, nearest = cKDTree(hits.uv_px[beams]).query(dots.uv_px)
        truth = np.where(distance < 1.5, beams[nearest], -1)
        labelled = result.beam_index >= 0
        assert labelled.sum() >= 0.9 * len(beams), case
        assert np.mean(result.beam_index[labelled] == truth[labelled]) >= 0.99, case  # never a shifted grid
        assert np.degrees(np.linalg.norm(result.lpu_correction_rad)) > 0.3, case
        assert np.nanmean(result.residual_px[labelled]) < 0.5, case
    assert (
        refused <= 1
    )  # `vocalgrid bench label-turned-lpu`: 28 of 30 random turns of 0.5–2.5° exact, 2 refused


def test_offsets_that_give_the_same_points_decide_as_one():
    import math

    from vocalgrid.toolkit.geometry import hle_rig
    from vocalgrid.toolkit.labelling.offsets import OffsetChoice
    from vocalgrid.toolkit.labelling.ours import _same_shape

    rig = hle_rig()
    depth = np.linspace(40.0, 70.0, 50)
    # half a pixel of disparity at ~55 mm on the HLE rig is about a third of a millimetre
    assert _same_shape(depth, depth + 0.05, rig) and not _same_shape(depth, depth + 1.6, rig)
    assert not _same_shape(depth, np.where(np.arange(50) < 45, np.nan, depth), rig)  # too few dots in common
    unsure_index = OffsetChoice(
        offset=(4, 15), margin=0.5, confidence=0.36, n_hypotheses=9, shape_confidence=0.68
    )
    assert unsure_index.decisive_confidence == 0.68
    plain = OffsetChoice(offset=(4, 15), margin=0.5, confidence=0.36, n_hypotheses=9)
    assert math.isnan(plain.shape_confidence) and plain.decisive_confidence == 0.36


def test_a_further_patch_pays_for_lying_far_from_the_frames_depth():
    from vocalgrid.toolkit.geometry import Plane, hle_rig
    from vocalgrid.toolkit.labelling._common import EpipolarGeometry
    from vocalgrid.toolkit.labelling.offsets import _PATCH_DEPTH_SPREAD, _depth_prior_cost, _patch_depths

    rig = hle_rig()
    hits = rig.beam_hits(Plane.at_depth(40.0))
    beams = np.flatnonzero(hits.inside)[:12]
    geometry = EpipolarGeometry(rig)
    rays = geometry.rays(hits.uv_px[beams])
    members = np.arange(len(beams))
    xy = np.stack(np.divmod(beams, rig.grid_shape[1]), axis=1)[None]  # one offset: the true beams
    inside = np.ones((1, len(beams)), bool)
    z = _patch_depths(geometry, rays, members, xy, inside)
    assert _depth_prior_cost(z, 40.0)[0] == pytest.approx(0.0, abs=1e-6)
    expected = 0.5 * (np.log(0.5) / _PATCH_DEPTH_SPREAD) ** 2  # the frame's other dots twice as deep
    assert _depth_prior_cost(z, 80.0)[0] == pytest.approx(expected, rel=1e-3)
    assert _depth_prior_cost(z, float("nan"))[0] == 0.0


class _NoSink:
    def segmentation(self, *args):
        pass

    def tracks(self, *args):
        pass


def test_a_frame_that_shows_no_x_end_gets_sure_points_and_an_uncertain_index(rig):
    # an x offset one column over fits as well with the LPU turned by one beam angle more or less, and gives
    # the same 3-D points: the frame is labelled (the surface is sure), the index's uncertainty recorded,
    # and a confidence above the shape's refuses it
    from vocalgrid.toolkit.tracking import label_video, label_video_stream

    from vocalgrid.toolkit.evaluation.synthetic_video import faint_frame_without_x_end

    image, uv, xyz = faint_frame_without_x_end(rig, tuple(np.radians([-1.9, 0.0, -0.1])), 44.0, rng=6)
    result = label_video(image[None], rig)
    assert result.offset_confidence < 0.5 <= result.shape_confidence
    assert result.equivalent_offsets and all(len(o) == 2 for o in result.equivalent_offsets)
    dots = result.dots[result.tracks.start_frame].uv_px
    labelled = result.start_beam_index >= 0
    distance, nearest = cKDTree(uv).query(dots[labelled])
    on_dot = distance < 1.5
    assert on_dot.sum() >= 0.8 * len(uv)
    error = np.linalg.norm(result.start_xyz_mm[labelled][on_dot] - xyz[nearest[on_dot]], axis=1)
    assert np.median(error) < 0.5  # whichever of the equivalent offsets: the same points
    with pytest.raises(ValueError, match="ambiguous grid offset"):
        label_video_stream(image[None], rig, _NoSink(), min_confidence=0.5 * (1.0 + result.shape_confidence))


def test_two_agreeing_second_opinions_overrule_a_labelling_that_flipped(rig, monkeypatch):
    # a realistic render with the LPU turned by 2° (tests/data/renders/SOURCE.md), blurred by half a pixel:
    # its labelling alone takes an offset that puts the surface about 10 mm off (confidence 0.53, shape 0.98);
    # its dots detected again at 0.93 and 1.07 times the spacing both label it right, and win
    import cv2

    from vocalgrid.toolkit.tracking import label_video, start_frame

    image, truth = _render_with_truth("invivo-real-turned-20")
    image = cv2.GaussianBlur(image, (0, 0), 0.5)
    assert _median_error_mm(label_video(image[None], rig), truth) < 1.0
    monkeypatch.setattr(start_frame, "_SECOND_OPINION_BELOW", 0.0)  # no second opinions: the flipped offset
    monkeypatch.setattr(start_frame, "_SECOND_OPINION_ON_CORRECTION", False)
    assert _median_error_mm(label_video(image[None], rig), truth) > 5.0


def test_a_turn_that_a_shifted_grid_mimics_is_found_by_its_residual_field(rig, monkeypatch):
    # render 26 (tests/data/renders): its LPU is turned by 2°, and its grid shifted by three columns fits the
    # unturned calibration to a twentieth of a spacing; the residual left varies smoothly over the frame
    # (affine R² 0.36; a calibrated render's ≤ 0.05), which sends it to the turned path
    from vocalgrid.toolkit.labelling import ours
    from vocalgrid.toolkit.tracking import label_video

    image, truth = _render_with_truth("invivo-real-turned-26")
    result = label_video(image[None], rig)
    assert _median_error_mm(result, truth) < 1.0 and any(result.lpu_correction_rad)
    monkeypatch.setattr(ours, "_SYSTEMATIC_SHARE", np.inf)  # the median misfit alone: the calibrated path
    result = label_video(image[None], rig)
    assert _median_error_mm(result, truth) > 2.0 and not any(result.lpu_correction_rad)


def test_the_affine_share_of_residuals_tells_a_field_from_noise():
    from vocalgrid.toolkit.labelling.offsets import _affine_share

    rng = np.random.default_rng(0)
    rays = np.column_stack([rng.uniform(-0.2, 0.2, (200, 2)), np.ones(200)])
    noise = rng.normal(scale=0.4, size=200)
    assert _affine_share(noise, rays) < 0.05
    assert _affine_share(noise + 6.0 * rays[:, 0], rays) > 0.5
    assert _affine_share(noise[:20], rays[:20]) == 0.0  # too few dots to say


def _render_with_truth(name):
    """A committed render (tests/data/renders/SOURCE.md) and its visible beams' truth."""
    from pathlib import Path

    import cv2

    folder = Path(__file__).resolve().parents[1] / "data" / "renders"
    image = cv2.imread(str(folder / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
    return image, np.load(folder / f"{name}-truth.npz")


def _median_error_mm(result, truth):
    """Median 3-D error (mm) of the start frame's labelled dots within 1.5 px of a true dot (at least 100)."""
    labelled = np.flatnonzero(result.start_beam_index >= 0)
    distance, nearest = cKDTree(truth["uv_px"]).query(result.dots[result.tracks.start_frame].uv_px[labelled])
    near = distance < 1.5
    assert near.sum() >= 100
    return float(
        np.median(
            np.linalg.norm(result.start_xyz_mm[labelled[near]] - truth["xyz_mm"][nearest[near]], axis=1)
        )
    )


def _moved(rig, roll_deg, tilt_deg, principal_offset_px, baseline_change_mm=0.0):
    """``rig`` as it moves in practice (:func:`~vocalgrid.toolkit.geometry.moved_rig`), angles in degrees."""
    from vocalgrid.toolkit.geometry import moved_rig

    return moved_rig(
        rig,
        roll_rad=np.radians(roll_deg),
        tilt_rad=np.radians(tilt_deg),
        principal_offset_px=principal_offset_px,
        baseline_change_mm=baseline_change_mm,
    )


# (roll °, tilt °, principal point offset px, baseline change mm, plane depth mm): rolls beyond what a small
# turn of the LPU fits; at the start of issue 23 the first four were labelled one or more beams off,
# confidently
MOVED = [
    (6.0, 0.0, (0.0, 0.0), 0.0, 55.0),
    (-7.5, 0.7, (6.9, -7.0), 1.0, 79.0),
    (8.0, 1.3, (-16.0, 18.0), 0.8, 51.0),
    (-8.7, -0.6, (20.0, 3.7), -0.5, 50.0),
    (9.9, 1.8, (15.5, 0.0), 0.1, 71.0),
]


@pytest.mark.parametrize("case", range(len(MOVED)))
def test_a_rolled_lpu_is_labelled_exactly_with_the_roll_in_its_correction(rig, case):
    roll, tilt, offset, baseline, depth = MOVED[case]
    hits = _moved(rig, roll, tilt, offset, baseline).beam_hits(Plane.at_depth(depth))
    beams = np.flatnonzero(hits.inside)
    image = faint_dot_frame(hits.uv_px[beams], rng=case)
    dots = detect_dots(image, spacing_px=9.4)
    result = label_frame(dots.uv_px, rig, frame=image)
    distance, nearest = cKDTree(hits.uv_px[beams]).query(dots.uv_px)
    truth = np.where(distance < 1.5, beams[nearest], -1)
    labelled = result.beam_index >= 0
    assert not result.ambiguous and labelled.sum() >= 0.9 * len(beams)
    assert np.all(result.beam_index[labelled] == truth[labelled])
    assert (
        abs(np.degrees(np.linalg.norm(result.lpu_correction_rad)) - abs(roll)) < 2.0
    )  # the roll, with the tilt it takes
    assert np.nanmedian(result.residual_px[labelled]) < 0.5


def test_the_lattice_roll_is_measured_from_one_frame_and_left_alone_when_small(rig):
    from vocalgrid.toolkit.labelling import EpipolarGeometry
    from vocalgrid.toolkit.labelling.roll import ROLL_FIRST_DEG, lattice_roll_rad
    from vocalgrid.toolkit.labelling.lattice import build_lattice

    geometry = EpipolarGeometry(rig)
    for roll in (-9.0, -4.0, 3.0, 7.0, 0.5):
        uv = _moved(rig, roll, 0.0, (0.0, 0.0)).beam_hits(Plane.at_depth(60.0))
        uv = uv.uv_px[uv.inside]
        _, step_x, step_y = geometry.grid_steps_px(60.0)
        centre = np.nanargmin(np.linalg.norm(geometry.grid_steps_px(60.0)[0] - np.median(uv, axis=0), axis=1))
        basis = build_lattice(uv, step_x[centre], step_y[centre]).basis
        fitted = lattice_roll_rad(geometry, 60.0, uv, basis)
        if abs(roll) < ROLL_FIRST_DEG:
            assert fitted is None
        else:
            axis = rig.projector.R_cam_from_lpu[:, 2]
            assert (
                abs(np.degrees(fitted @ axis) - roll) < 0.2
                and np.degrees(np.linalg.norm(np.cross(fitted, axis))) < 0.2
            )  # about the mean beam


def _rolled_frame(rig, roll_deg=6.0, rng=3):
    hits = _moved(rig, roll_deg, 0.5, (10.0, -5.0)).beam_hits(Plane.at_depth(55.0))
    beams = np.flatnonzero(hits.inside)
    image = faint_dot_frame(hits.uv_px[beams], rng=rng)
    dots = detect_dots(image, spacing_px=9.4)
    distance, nearest = cKDTree(hits.uv_px[beams]).query(dots.uv_px)
    return image, dots.uv_px, np.where(distance < 1.5, beams[nearest], -1)


def test_an_anchor_fixes_the_grid_index_and_the_turn_follows_it(rig):
    image, uv, truth = _rolled_frame(rig)
    ny = rig.grid_shape[1]
    dot = int(np.flatnonzero(truth == 9 * ny + 8)[0])
    click = tuple(uv[dot] + (1.5, -1.0))  # a click near the dot, not on its centre
    for shift in (0, 1, -2):
        result = label_frame(uv, rig, frame=image, anchor=(click, (9 + shift, 8)))
        labelled = result.beam_index >= 0
        assert (
            result.beam_index[dot] == (9 + shift) * ny + 8
            and result.offset_confidence == 1.0
            and not result.ambiguous
        )
        assert labelled.sum() >= 0.8 * (truth >= 0).sum()
        # every label follows the user's word: the whole grid shifted by as many columns
        assert np.all(result.beam_index[labelled] // ny - truth[labelled] // ny == shift)
        assert np.all(result.beam_index[labelled] % ny == truth[labelled] % ny)


def test_an_anchor_that_points_at_no_dot_or_off_the_grid_is_refused(rig):
    image, uv, truth = _rolled_frame(rig)
    between = tuple(0.5 * (uv[0] + uv[np.argsort(np.linalg.norm(uv - uv[0], axis=1))[1]]))
    with pytest.raises(ValueError, match="no dot lies near the anchor's pixel"):
        label_frame(uv, rig, frame=image, anchor=(between, (9, 8)))
    with pytest.raises(ValueError, match=r"not in the 18×18 grid"):
        label_frame(uv, rig, frame=image, anchor=(tuple(uv[0]), (18, 3)))
    with pytest.raises(ValueError, match="method 'ours'"):
        label_frame(uv, rig, method="ms", anchor=(tuple(uv[0]), (3, 3)))


def test_a_moved_rig_video_has_one_grid_index_in_every_frame(rig):
    # the LPU does not move against the camera within a recording: whatever offset the labeller chooses, every
    # frame of the output carries that one (here the true one), as the folds (a plane) move 2 mm in depth
    from vocalgrid.toolkit.tracking import label_video

    moved = _moved(rig, -7.0, 1.0, (18.0, -12.0))
    ny = rig.grid_shape[1]
    frames, truths = [], []
    for f, depth in enumerate(np.linspace(50.0, 52.0, 10)):
        hits = moved.beam_hits(Plane.at_depth(depth))
        beams = np.flatnonzero(hits.inside)
        frames.append(faint_dot_frame(hits.uv_px[beams], rng=f))
        truths.append((hits.uv_px[beams], beams))
    result = label_video(np.stack(frames), rig, workers=1)
    steps = set()
    for f, (uv, beams) in enumerate(truths):
        valid = np.flatnonzero(result.tracks.valid[f].ravel())
        labelled_uv = result.tracks.uv_px[f].reshape(-1, 2)[valid]
        distance, nearest = cKDTree(uv).query(labelled_uv)
        close = distance < 1.0
        assert close.sum() >= 0.6 * len(beams)  # most of each frame's dots are labelled (and so checked)
        true = beams[nearest[close]]
        steps |= {
            (int(dx), int(dy))
            for dx, dy in zip(valid[close] // ny - true // ny, valid[close] % ny - true % ny)
        }
    assert steps == {(0, 0)}


def _label_render_with_its_rig(name):
    """A committed render labelled alone with its committed rig (``NAME-rig.json``): the result, and per
    detection whether it is labelled and within 1.5 px of a true dot, and that dot's beam."""
    from pathlib import Path

    from vocalgrid.datasets.rig_files import read_rig_json
    from vocalgrid.toolkit.tracking import label_video

    image, truth = _render_with_truth(name)
    rig = read_rig_json(Path(__file__).resolve().parents[1] / "data" / "renders" / f"{name}-rig.json")
    result = label_video(image[None], rig, workers=1)
    distance, nearest = cKDTree(truth["uv_px"]).query(result.dots[0].uv_px, distance_upper_bound=1.5)
    on_truth = np.isfinite(distance) & (result.start_beam_index >= 0)
    true_beam = np.where(on_truth, truth["beam"][np.minimum(nearest, len(truth["beam"]) - 1)], -1)
    return result, on_truth, true_beam


def test_a_rolled_rig_whose_crop_moved_too_gets_its_own_index_not_one_two_beams_over():
    # an invivo-moved render (SOURCE.md): roll −2.4°, tilt 1.9°, crop (4.8, 18.1) px, labelled with the rig it
    # publishes. Once the LPU was rolled to the lattice, the rolled rig's lines fitted the dots two beams over
    # as closely as the true ones, and the labeller took that at confidence 1 without fitting the turn
    result, on_truth, true_beam = _label_render_with_its_rig("invivo-moved-3-029")
    assert on_truth.sum() >= 150
    assert np.array_equal(result.start_beam_index[on_truth], true_beam[on_truth])


def test_an_obliquely_seen_frame_through_its_own_rig_is_labelled_without_a_turn():
    # a table1-silicone render at −15° (SOURCE.md): its elongated dots miss the true epipolar lines by 0.39 px
    # (median), which used to count as a calibration that does not fit; the turn then fitted traded against
    # the index, and every dot came out one beam off
    result, on_truth, true_beam = _label_render_with_its_rig("table1-silicone-000")
    assert on_truth.sum() >= 550
    assert np.array_equal(result.start_beam_index[on_truth], true_beam[on_truth])
    assert not any(result.lpu_correction_rad)


def _turned_plane_dots(rig, turn_deg, depth, noise_px, seed):
    true_rig = corrected_rig(rig, tuple(np.radians(turn_deg)))
    hits = true_rig.beam_hits(Plane.at_depth(depth))
    beams = np.flatnonzero(hits.inside)
    uv = hits.uv_px[beams] + np.random.default_rng(seed).normal(0.0, noise_px, (len(beams), 2))
    return uv, beams, fit_lpu_correction(rig, uv, beams)


def test_the_corrected_residual_gate_follows_the_spread_of_the_dots_centres(rig):
    from vocalgrid.toolkit.labelling import CORRECTED_MAX_RESIDUAL_PX, corrected_residual_gate
    from vocalgrid.toolkit.labelling._common import CORRECTED_GATE_SHARE, EpipolarGeometry

    gates = []
    for noise in (0.05, 0.5, 1.0):
        uv, beams, turn = _turned_plane_dots(rig, (0.4, -0.8, 1.5), 55.0, noise, seed=3)
        gates.append(corrected_residual_gate(corrected_rig(rig, turn), uv, beams))
    spacing = EpipolarGeometry(rig).nominal_spacing_px(55.0)
    # sharp centres (renders): the least gate; centres spread by a pixel (real frames): the spacing's share
    assert gates[0] == CORRECTED_MAX_RESIDUAL_PX
    assert CORRECTED_MAX_RESIDUAL_PX <= gates[1] <= gates[2]
    assert gates[2] == pytest.approx(CORRECTED_GATE_SHARE * spacing, rel=0.05)
    # too few labels to measure a spread: the least gate
    assert corrected_residual_gate(rig, uv[:5], beams[:5]) == CORRECTED_MAX_RESIDUAL_PX


def test_labels_of_spread_centres_under_a_fitted_turn_are_kept_within_the_measured_gate(rig):
    from vocalgrid.toolkit.labelling._common import finish

    uv, beams, turn = _turned_plane_dots(rig, (0.4, -0.8, 1.5), 55.0, 1.0, seed=4)
    result = finish(rig, uv, beams, "ours", correct_lpu=True, lpu_start_rad=turn)
    assert result.residual_gate_px > 2.5
    kept = result.beam_index >= 0
    # a fixed 2 px gate would drop the dots whose centres spread furthest; the measured one keeps them
    assert np.sum(result.residual_px[kept] > 2.0) > 0
    assert kept.mean() > 0.97
    assert np.all(result.residual_px[kept] <= result.residual_gate_px)
    # and a label on a beam whose line passes far from its dot still goes
    far = np.setdiff1d(np.arange(rig.grid_shape[0] * rig.grid_shape[1]), beams)
    assert far.size
    wrong = beams.copy()
    wrong[0] = far[0]
    assert finish(rig, uv, wrong, "ours", correct_lpu=True, lpu_start_rad=turn).beam_index[0] == -1


def test_a_second_opinion_on_another_surface_lowers_the_confidence_and_joins_the_candidates(rig, monkeypatch):
    # a real frame's index can flip with the detection (DD.png: labelled from its dots detected at 0.93 times
    # the spacing it lies 1.3 mm deeper): the labels stand, their confidence falls by the share of the
    # labellings that see another surface, and that surface is among the candidates the output reports
    import dataclasses

    from vocalgrid.toolkit.detection import Dots
    from vocalgrid.toolkit.tracking import start_frame

    hits = rig.beam_hits(Plane.at_depth(50.0))
    beams = np.flatnonzero(hits.inside)
    uv = hits.uv_px[beams]
    first = dataclasses.replace(label_frame(uv, rig), offset_confidence=0.96)
    assert first.n_labelled == len(beams)
    ny = rig.grid_shape[1]
    x, y = np.divmod(first.beam_index, ny)
    shifted = np.where(x + 1 < rig.grid_shape[0], (x + 1) * ny + y, -1)  # one column over ...
    deeper = first.xyz_mm + np.array([0.0, 0.0, 4.0])  # ... and 4 mm deeper
    deeper = np.where((shifted >= 0)[:, None], deeper, np.nan)
    other = dataclasses.replace(first, beam_index=shifted, xyz_mm=deeper)
    opinions = iter([first, other])
    dots = Dots(uv_px=uv, peak=np.ones(len(uv)), score=np.ones(len(uv)))
    monkeypatch.setattr(start_frame, "detect_dots", lambda image, spacing_px: dots)
    monkeypatch.setattr(start_frame, "_outside_glottis", lambda dots, mask, spacing_px: dots)
    result = start_frame._with_second_opinions(uv, first, None, None, 9.5, rig, lambda _uv: next(opinions))
    assert np.array_equal(result.beam_index, first.beam_index)  # the labels stand
    assert result.offset_confidence == pytest.approx(0.96 * 2 / 3)
    (dx0, dy0, share0, depth0), (dx1, dy1, share1, depth1) = result.offset_candidates
    assert (dx0, dy0, dx1, dy1) == (0, 0, 1, 0)
    assert share0 == pytest.approx(2 / 3) and share1 == pytest.approx(1 / 3)
    assert depth1 - depth0 == pytest.approx(4.0, abs=0.1)
    # both second opinions on the first's surface: nothing changes
    opinions = iter([first, first])
    unchanged = start_frame._with_second_opinions(uv, first, None, None, 9.5, rig, lambda _uv: next(opinions))
    assert unchanged is first


def test_two_surer_second_opinions_on_another_index_of_the_same_surface_overrule(rig, monkeypatch):
    # an index step traded against an LPU turn gives the same points, so a labelling can take the wrong one
    # at a low confidence (a silicone-real render, one of 21, labelled 7 rows off at 0.47 with a turn its own
    # rig does not need): two second opinions that agree on another index, each surer, take over
    import dataclasses

    from vocalgrid.toolkit.detection import Dots
    from vocalgrid.toolkit.tracking import start_frame

    hits = rig.beam_hits(Plane.at_depth(50.0))
    beams = np.flatnonzero(hits.inside)
    uv = hits.uv_px[beams]
    right = dataclasses.replace(label_frame(uv, rig), offset_confidence=0.99)
    ny = rig.grid_shape[1]
    x, y = np.divmod(right.beam_index, ny)
    one_row_over = np.where(y + 1 < ny, x * ny + y + 1, -1)
    wrong = dataclasses.replace(right, beam_index=one_row_over, offset_confidence=0.47)
    dots = Dots(uv_px=uv, peak=np.ones(len(uv)), score=np.ones(len(uv)))
    monkeypatch.setattr(start_frame, "detect_dots", lambda image, spacing_px: dots)
    monkeypatch.setattr(start_frame, "_outside_glottis", lambda dots, mask, spacing_px: dots)
    opinions = iter([right, right])
    result = start_frame._with_second_opinions(uv, wrong, None, None, 9.5, rig, lambda _uv: next(opinions))
    assert np.array_equal(result.beam_index, right.beam_index) and result.offset_confidence == 0.99
    # less sure than the first: the first stands
    unsure = dataclasses.replace(right, offset_confidence=0.4)
    opinions = iter([unsure, unsure])
    result = start_frame._with_second_opinions(uv, wrong, None, None, 9.5, rig, lambda _uv: next(opinions))
    assert np.array_equal(result.beam_index, wrong.beam_index)


def test_a_frame_sent_to_the_turned_path_by_its_residual_field_alone_keeps_a_surer_plain_labelling():
    # a silicone-real render at −5° (SOURCE.md) through its own rig: its dots' residuals vary over the frame
    # as a turned LPU's would (affine R² 0.27), so it went to the fitted-turn path, where it came out one
    # column off at confidence 0.49. The calibration as it stands labels it exactly at 1.00, 0.47 mm from the
    # turned labelling's points, and is taken
    from pathlib import Path

    from vocalgrid.datasets.rig_files import read_rig_json

    image, truth = _render_with_truth("silicone-real-006")
    folder = Path(__file__).resolve().parents[1] / "data" / "renders"
    rig = read_rig_json(folder / "silicone-real-006-rig.json")
    dots = detect_dots(image, spacing_px=6.3)
    result = label_frame(dots.uv_px, rig, frame=image)
    distance, nearest = cKDTree(truth["uv_px"]).query(dots.uv_px, distance_upper_bound=1.5)
    on_truth = np.isfinite(distance) & (result.beam_index >= 0)
    assert on_truth.sum() >= 400
    assert np.array_equal(result.beam_index[on_truth], truth["beam"][nearest[on_truth]])
    assert not any(result.lpu_correction_rad) and result.offset_confidence >= 0.9


def test_second_opinions_that_lower_the_confidence_below_the_least_asked_refuse_the_frame(rig, monkeypatch):
    # a labelling sure enough alone (0.95), doubted by its second opinions to 0.6: asked for at least 0.7 the
    # frame is refused as ambiguous, not labelled below what was asked; asked for nothing it is labelled, with
    # the lowered confidence
    import dataclasses

    import vocalgrid.toolkit.labelling as labelling
    from vocalgrid.toolkit.tracking import start_frame

    hits = rig.beam_hits(Plane.at_depth(50.0))
    uv = hits.uv_px[np.flatnonzero(hits.inside)]
    turn = (0.01, 0.0, 0.0)
    sure = dataclasses.replace(label_frame(uv, rig), offset_confidence=0.95, lpu_correction_rad=turn)
    monkeypatch.setattr(labelling, "label_frame", lambda *args, **options: sure)
    monkeypatch.setattr(
        start_frame, "_with_second_opinions",
        lambda *args: dataclasses.replace(args[1], offset_confidence=0.6),
    )
    image = np.zeros(rig.camera.image_shape, np.uint8)

    def start(min_confidence):
        return start_frame._label_start_frame(
            [0], lambda f: image, lambda f: uv, lambda im: None, rig, method="ours", rng=None,
            depth_range_mm=None, min_confidence=min_confidence, anchor=None, spacing_px=9.5,
        )

    with pytest.raises(ValueError, match="ambiguous grid offset"):
        start(0.7)
    assert start(None)[1].offset_confidence == 0.6


def test_the_frame_without_an_x_end_has_its_rigs_image_size(rig):
    import dataclasses

    from vocalgrid.toolkit.evaluation.synthetic_video import faint_frame_without_x_end

    wider = dataclasses.replace(rig, camera=dataclasses.replace(rig.camera, width_px=320))
    image, uv, _ = faint_frame_without_x_end(wider, (0.0, 0.0, 0.0), 44.0, rng=0)
    assert image.shape == (512, 320)
    assert len(uv) and np.all((uv[:, 0] >= 0) & (uv[:, 0] < 320))


@pytest.mark.parametrize(
    "roll_deg, tilt_deg, tilt_axis, crop_px, baseline_mm, depth_mm, gap_x_mm, slope",
    [
        (-4.78, 1.64, 2.501, (3.7, -14.3), 0.20, 48.6, 1.06, 0.0),  # was 2 columns off
        (2.70, -1.81, 1.780, (-7.2, 12.9), -0.31, 59.9, 2.74, 0.0),  # was 2 columns off at confidence 0.85
        (-0.93, -1.09, 1.675, (1.5, 6.3), -0.11, 46.6, -0.61, 0.0),  # was 2 columns off
        # the folds seen at about 22°: each was labelled with the other fold's patch stranded beyond the grid
        (-2.22, 1.43, 1.587, (5.4, 15.2), -0.46, 49.2, 1.67, 0.4),  # at confidence 0.86
        (-4.61, -0.40, 0.003, (-17.6, 6.9), 0.03, 65.1, 4.53, 0.4),
        # the smaller fold's columns each a patch of its own: the places predicted between them with the
        # frame's step counted as empty against the right offset (a column off at 0.75)
        (0.43, 1.61, 0.074, (7.5, 7.4), -0.69, 46.6, 0.37, 0.4),
    ],
)
def test_a_lattice_split_by_the_glottis_takes_its_index_from_the_grid_end_beside_either_fold(
    rig, roll_deg, tilt_deg, tilt_axis, crop_px, baseline_mm, depth_mm, gap_x_mm, slope
):
    # the larger fold's patch reaches the frame's edge and the dark glottis: it shows no end of the grid, so
    # its offset is a guess; the grid's end beside the other fold, the depth jump an offset that closes the
    # gap gives the beams either side of it and the other fold's dots an offset leaves with no beam decide
    # over the whole frame
    from vocalgrid.toolkit.geometry import moved_rig

    true_rig = moved_rig(rig, roll_rad=np.radians(roll_deg), tilt_rad=np.radians(tilt_deg),
                         tilt_axis_rad=tilt_axis, principal_offset_px=crop_px, baseline_change_mm=baseline_mm)
    labels, truth, visible = _split_lattice_labels(rig, true_rig, depth_mm, gap_x_mm, slope, noise_seed=3)
    labelled = labels >= 0
    assert labelled.sum() >= 0.8 * visible
    assert np.mean(labels[labelled] == truth[labelled]) >= 0.99


def _split_lattice_labels(rig, true_rig, depth_mm, gap_x_mm, slope, noise_seed):
    """A split-lattice frame made through ``true_rig``, labelled as ``vocalgrid label`` does a single image
    with ``rig``: the labels, the true beam of each detected dot (-1 = none within 1.5 px) and the number of
    dots drawn."""
    from vocalgrid.toolkit.evaluation.synthetic_video import split_folds_frame
    from vocalgrid.toolkit.tracking import label_video

    image, uv, beams = split_folds_frame(true_rig, depth_mm, gap_x_mm, slope=slope, rng=noise_seed)
    result = label_video(image[None], rig, workers=1)
    distance, nearest = cKDTree(uv).query(result.dots[0].uv_px)
    return result.start_beam_index, np.where(distance < 1.5, beams[nearest], -1), len(beams)


@pytest.mark.parametrize(
    "roll_deg, tilt_deg, tilt_axis, crop_px, baseline_mm, depth_mm, gap_x_mm, noise_seed",
    [
        # the larger fold's offsets along a row cost the same under an affine correction of the residuals; the
        # right one, which needs the smallest turn, was 17th of them and not re-scored with a fitted turn, and
        # the frame was labelled a column off at confidence 0.93–0.98 (the pre-rank's prior on the turn)
        (7.36, 0.99, 0.787, (-19.2, -4.1), -0.75, 49.8, 0.43, 3),
        (7.36, 0.99, 0.787, (-19.2, -4.1), -0.75, 49.8, 0.43, 5),
        # the whole grid in view: the offsets within the tie cost all left 29–136 of the other fold's dots
        # unlabelled, fewer towards one end of them, and the right one lay one step beyond (the walk on)
        (-7.91, -1.82, 2.851, (-13.5, 10.6), 0.0, 69.2, -3.86, 0),
    ],
)
def test_a_split_lattice_of_a_31_by_31_lpu_rolled_by_7_to_8_degrees_is_labelled_on_its_own_beams(
    roll_deg, tilt_deg, tilt_axis, crop_px, baseline_mm, depth_mm, gap_x_mm, noise_seed
):
    # another rig (31 × 31 beams 0.43° apart, a centred camera of f 560 px); the larger fold's patch shows no
    # grid end
    from scipy.spatial.transform import Rotation

    from vocalgrid.toolkit.geometry import Camera, ParametricLaserProjector, Rig, moved_rig

    camera = Camera(fx_px=560.0, fy_px=560.0, cx_px=128.0, cy_px=256.0, width_px=256, height_px=512,
                    distortion=(-0.2, 0.1, 0.0, 0.0, 0.0))
    projector = ParametricLaserProjector(
        grid_shape=(31, 31), origin_mm=np.array([6.0, -3.0, -5.0]),
        R_cam_from_lpu=Rotation.from_rotvec([0.05, -0.12, 0.02]).as_matrix(), beam_spacing_rad=0.0075,
        centring="symmetric", mirrored=False,
    )
    rig = Rig(camera=camera, projector=projector)
    true_rig = moved_rig(rig, roll_rad=np.radians(roll_deg), tilt_rad=np.radians(tilt_deg),
                         tilt_axis_rad=tilt_axis, principal_offset_px=crop_px, baseline_change_mm=baseline_mm)
    labels, truth, visible = _split_lattice_labels(rig, true_rig, depth_mm, gap_x_mm, 0.0, noise_seed)
    labelled = labels >= 0
    assert labelled.sum() >= 0.6 * visible
    assert np.mean(labels[labelled] == truth[labelled]) >= 0.99


def test_stranded_dots_are_the_further_patches_dots_left_unlabelled():
    from vocalgrid.toolkit.labelling.lattice import LatticePatches
    from vocalgrid.toolkit.labelling.ours import _stranded_dots

    # patch 0 (the first, 4 dots), patch 1 (5 dots, 2 unlabelled), patch 2 (2 dots: too small to count), and
    # a dot in no patch
    patch = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2, -1])
    patches = LatticePatches(coords=np.zeros((12, 2), dtype=np.int64), patch=patch,
                             steps=np.zeros((12, 2, 2)), basis=np.eye(2))
    labels = np.array([0, 1, -1, 3, 10, -1, 12, -1, 14, -1, -1, -1])
    assert _stranded_dots(labels, patches, np.array([0, 1, 2]), min_component=4) == 2
    assert _stranded_dots(labels, patches, np.array([1, 0, 2]), min_component=4) == 1  # patch 0 counts now
    assert _stranded_dots(labels, patches, np.array([0, 1, 2]), min_component=2) == 4


def test_depth_jumps_count_the_grid_neighbours_an_offset_tears_apart():
    from vocalgrid.toolkit.labelling.ours import _depth_jumps

    # a 4 × 3 grid of labels at 50 mm, with the last column at 60 mm (20 % deeper): three torn pairs
    labels = np.arange(12)
    depth = np.where(labels // 3 == 3, 60.0, 50.0)
    assert _depth_jumps(labels, depth, (4, 3)) == 3
    assert _depth_jumps(labels, np.full(12, 50.0), (4, 3)) == 0
    depth[labels // 3 == 3] = 53.0  # 6 %: a slope, not a jump
    assert _depth_jumps(labels, depth, (4, 3)) == 0
