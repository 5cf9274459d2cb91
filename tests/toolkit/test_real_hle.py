"""Detection and labelling on two real HLE frames (tests/data/hle, MIT, see SOURCE.md).

The issue-11 targets (≥ 150 labelled dots, lattice consistency ≥ 0.95, depth smoothness ≥ 0.95, median depth
25–110 mm) are pinned as expected failures until the labeller reaches them; everything else must hold now.
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vocalgrid.datasets import load_rig
from vocalgrid.datasets.video import open_video
from vocalgrid.toolkit.detection import detect_dots, estimate_dot_spacing_px
from vocalgrid.toolkit.evaluation.lattice import (
    depth_smoothness,
    lattice_consistency,
    regular_lattice_dots,
    score_lattice,
)
from vocalgrid.toolkit.tracking import label_video
from vocalgrid.workflows.label import label_file

DATA = Path(__file__).resolve().parents[1] / "data" / "hle"
NAMES = ("CF", "DD")


@pytest.fixture(scope="module")
def rig():
    return load_rig("hle")


def frame(name):
    return cv2.imread(str(DATA / f"{name}_gray_inpainted.png"), cv2.IMREAD_GRAYSCALE)


def manual(name):
    return np.array(json.loads((DATA / f"{name}_labels.json").read_text())["green_marker_centroids_xy"])


@pytest.mark.parametrize("name", NAMES)
def test_spacing_is_the_real_lattice_period(rig, name):
    image = frame(name)
    # the real dots are 8–10 px apart; the old autocorrelation answered 36–62 px
    assert 8.0 < estimate_dot_spacing_px(image, rig=rig) < 10.5
    assert 8.0 < estimate_dot_spacing_px(image) < 10.5


@pytest.mark.parametrize("name", NAMES)
def test_detection_finds_the_faint_dots_and_no_saturated_highlight(rig, name):
    image = frame(name)
    spacing = estimate_dot_spacing_px(image, rig=rig)
    dots = detect_dots(image, spacing_px=spacing)
    assert 150 <= len(dots) <= 320
    iu, iv = np.round(dots.uv_px).astype(int).T
    peaks = cv2.dilate(image, np.ones((3, 3), np.uint8))[iv, iu]
    assert np.all(peaks < 254)  # specular highlights (saturated) are rejected


@pytest.mark.parametrize("name", NAMES)
def test_a_darker_copy_of_a_real_frame_shows_the_same_dots(rig, name):
    # at 0.5–0.7 of the brightness the dim mucosa takes a level or two, its median residual collapses and the
    # detector used to take the quantisation for a quieter frame: 361 dots instead of 165 on CF
    image = frame(name)
    spacing = estimate_dot_spacing_px(image, rig=rig)
    counts = [
        len(detect_dots(np.round(image * gain).astype(np.uint8), spacing_px=spacing))
        for gain in (0.5, 0.7, 1.0, 1.4)
    ]
    assert max(counts) <= 1.2 * min(counts), counts


def test_single_image_and_one_frame_folder_are_videos(tmp_path):
    video = open_video(DATA / "CF_gray_inpainted.png")
    assert video.frames.shape == (1, 512, 256) and video.source == "image"
    folder = tmp_path / "one"
    folder.mkdir()
    (folder / "DD.png").write_bytes((DATA / "DD_gray_inpainted.png").read_bytes())
    assert open_video(folder).frames.shape == (1, 512, 256)


def test_label_file_runs_on_one_real_image_and_records_the_offset_confidence(rig, tmp_path):
    summary = label_file(DATA / "CF_gray_inpainted.png", tmp_path / "cf.h5", rig=rig, rig_source="preset hle")
    assert (tmp_path / "cf.h5").is_file()
    assert summary.frames == 1 and summary.dots_labelled_per_frame_mean > 0
    assert 0.0 <= summary.offset_confidence <= 1.0 and summary.offset_margin >= 0.0
    assert 25.0 <= summary.median_depth_mm <= 110.0


def test_a_real_frame_gets_a_calibration_correction_that_puts_its_dots_on_their_beams(rig):
    # CF misses the published calibration's epipolar lines by 1–2 spacings; the labeller fits the small LPU
    # turn that explains its lattice and triangulates with the corrected rig instead of dropping the dots
    result = label_video(frame("CF")[None], rig)
    turn_deg = np.degrees(np.linalg.norm(result.lpu_correction_rad))
    assert 0.5 < turn_deg < 4.0
    labelled = result.start_beam_index >= 0
    assert labelled.sum() >= 105
    assert (
        result.tracks.valid[result.tracks.start_frame].sum() == labelled.sum()
    )  # none lost to the 2 px gate
    assert result.tracks.mean_residual_px() < 1.0
    # CF shows the grid's end along y but not along x: its x index trades against the LPU turn, so the
    # labeller is unsure of the index (the offsets it weighed are listed with their depths) but not of the
    # surface they give (all within 1 mm of the chosen one's median depth)
    assert 0.0 < result.offset_confidence < 0.9
    depths = [depth for _, _, _, depth in result.offset_candidates]
    assert len(depths) >= 2 and max(depths) - min(depths) < 1.0


def test_dd_is_labelled_on_its_lattice(rig):
    # DD shows no grid end along x (its index may trade against an LPU turn: see
    # test_labelling_turned_lpu.py for frames built that way); its dots are labelled all the same, the
    # index reported as uncertain with the offsets weighed, which put the surface within 1.5 mm of each other
    result = label_video(frame("DD")[None], rig)
    assert 0.0 < result.offset_confidence < 0.9
    assert len(result.offset_candidates) >= 2
    depths = [depth for _, _, share, depth in result.offset_candidates if share >= 0.1]
    assert max(depths) - min(depths) < 1.5
    dots = result.dots[result.tracks.start_frame]
    xy = np.where(
        result.start_beam_index[:, None] >= 0,
        np.stack(np.divmod(result.start_beam_index, rig.grid_shape[1]), 1),
        -1,
    )
    score = score_lattice(dots.uv_px, xy, result.start_xyz_mm[:, 2])
    assert score.n_labelled >= 100 and score.consistency >= 0.9 and 25.0 <= score.median_depth_mm <= 110.0


def test_cf_with_its_fold_dots_put_back_is_labelled_as_one_frame(rig):
    # the dots under the manual crosses were inpainted away; put faint dots back at the crosses (contrast 0.25
    # of the local background, sigma 1.1 px: the real dots' figures). The largest lattice patch alone then
    # fits several offsets equally; labelling the whole frame with each and counting the dots each leaves
    # beyond the grid decides between them. It decides the surface: the grid index itself stays close (the
    # noise floor for whole grey levels moved it from 0.53 to 0.42, with the index's equivalents recorded)
    image = frame("CF").astype(float)
    background = cv2.medianBlur(frame("CF"), 9).astype(float)
    rows, cols = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    for u, v in manual("CF"):
        image += (
            0.25
            * background[int(round(v)), int(round(u))]
            * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * 1.1**2))
        )
    restored = np.clip(np.round(image), 0, 255).astype(np.uint8)
    result = label_video(restored[None], rig)
    dots = result.dots[result.tracks.start_frame]
    xy = np.where(
        result.start_beam_index[:, None] >= 0,
        np.stack(np.divmod(result.start_beam_index, rig.grid_shape[1]), 1),
        -1,
    )
    score = score_lattice(dots.uv_px, xy, result.start_xyz_mm[:, 2])
    assert score.n_labelled >= 100 and score.consistency >= 0.95
    assert result.shape_confidence >= 0.5
    assert result.offset_confidence >= 0.5 or result.equivalent_offsets
    # most of the put-back fold dots are among the labelled ones
    near = np.min(
        np.linalg.norm(dots.uv_px[result.start_beam_index >= 0][None] - manual("CF")[:, None], axis=-1),
        axis=1,
    )
    assert np.mean(near < 1.5) >= 0.5


def test_a_simulated_frame_needs_no_calibration_correction(rig):
    from vocalgrid.toolkit.geometry import Plane
    from vocalgrid.toolkit.labelling import label_frame

    hits = rig.beam_hits(Plane.at_depth(55.0))
    truth = np.flatnonzero(hits.inside)
    result = label_frame(hits.uv_px[truth], rig)
    assert result.lpu_correction_rad == (0.0, 0.0, 0.0)
    assert np.array_equal(result.beam_index, truth)


def test_lattice_measures_on_a_perfect_and_a_broken_grid():
    gx, gy = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    uv = np.stack([-9.5 * xy[:, 0] + 100.0, -9.5 * xy[:, 1] + 200.0], axis=1)
    depth = 60.0 + 0.1 * xy[:, 0]
    assert lattice_consistency(uv, xy) == 1.0 and depth_smoothness(uv, xy, depth) == 1.0
    broken = xy.copy()
    broken[xy[:, 0] == 5, 1] += 2  # one column two rows off
    assert lattice_consistency(uv, broken) < 1.0
    jumpy = depth.copy()
    jumpy[xy[:, 0] == 5] += 10.0
    assert depth_smoothness(uv, xy, jumpy) < 1.0
    score = score_lattice(uv, np.where(np.arange(len(xy))[:, None] < 3, -1, xy), depth)
    assert score.n_labelled == len(xy) - 3


def _real_labels(rig, name):
    result = label_video(frame(name)[None], rig)
    dots = result.dots[result.tracks.start_frame].uv_px
    labelled = result.start_beam_index >= 0
    xy = np.where(labelled[:, None], np.stack(np.divmod(result.start_beam_index, rig.grid_shape[1]), 1), -1)
    return result, dots, labelled, xy


@pytest.mark.parametrize("name", NAMES)
def test_real_frame_targets(rig, name):
    # the maintainers' targets (issue 23, settling issue 11): ≥ 95 % of the labelled dots one grid step from
    # their nearest labelled neighbour, neighbouring depths within 4 % of the depth on ≥ 90 % of the one-step
    # pairs (CF 0.956, DD 0.966 when set), a median depth of 25–110 mm
    result, dots, _, xy = _real_labels(rig, name)
    depth = result.start_xyz_mm[:, 2]
    assert lattice_consistency(dots, xy) >= 0.95
    assert depth_smoothness(dots, xy, depth, max_step_share=0.04) >= 0.90
    assert 25.0 <= score_lattice(dots, xy, depth).median_depth_mm <= 110.0


@pytest.mark.parametrize(
    "name",
    [
        pytest.param("CF"),
        pytest.param(
            "DD",
            marks=pytest.mark.xfail(
                reason="issue 23: DD labels 106 of the 135 dots of its lattice's regular part (78.5 %, "
                "sessions 13 and 14). Of the 29 left: 19 in lattice patches that are labelled, off their "
                "beam's line or on a beam already taken (some are inpainting's blends of two removed dots, "
                "3-4 px from either); 4 in a patch left unlabelled (offsets many beams apart fit it about as "
                "well); 6 in no patch",
                strict=True,
            ),
        ),
    ],
)
def test_real_frame_labels_nine_tenths_of_the_lattice(rig, name):
    # the count target: ≥ 90 % of the dots on the lattice's regular part (CF about 110 of them, DD 135)
    result, dots, labelled, _ = _real_labels(rig, name)
    regular = regular_lattice_dots(dots, result.spacing_px)
    assert regular.sum() >= 100
    assert (labelled & regular).sum() >= 0.9 * regular.sum()


def test_relative_smoothness_and_the_regular_part_of_a_lattice():
    # depths that step by 1.8 mm from beam to beam, from 60 mm on: not smooth at 1.5 mm, smooth at 4 % (2.4 mm
    # and more)
    from vocalgrid.toolkit.geometry import Plane, hle_rig

    rig = hle_rig()
    hits = rig.beam_hits(Plane.at_depth(60.0))
    inside = np.flatnonzero(hits.inside)
    uv = hits.uv_px[inside]
    xy = np.stack(np.divmod(inside, rig.grid_shape[1]), 1)
    depth = 60.0 + 1.8 * xy.sum(axis=1)
    assert (
        depth_smoothness(uv, xy, depth) == 0.0 and depth_smoothness(uv, xy, depth, max_step_share=0.04) == 1.0
    )
    spacing = float(np.median(np.linalg.norm(np.diff(uv[:2], axis=0), axis=1)))
    regular = regular_lattice_dots(uv, spacing)
    assert regular.all()  # every dot of a full grid has at least two lattice neighbours
    lone = np.vstack([uv, uv.min(axis=0) - 5 * spacing])  # a spurious dot far off the lattice
    assert not regular_lattice_dots(lone, spacing)[-1]


@pytest.mark.parametrize("name, angle_deg", [("CF", -6.0), ("CF", 5.0), ("DD", 5.0), ("DD", -6.0)])
def test_a_real_frame_turned_further_is_still_labelled_on_its_lattice(rig, name, angle_deg):
    # a rig whose LPU rolled by 5–6° more than the frame's own (the lattice then stands 1–10° off the
    # calibration's): turned in the image about its centre, dark where it turns in from outside. DD at +5°
    # once gave 58 labels: its best offsets needed turns beyond the fit's box, and an offset whose turn fit
    # failed was scored against the lines without any turn or its prior, and won
    image = frame(name)
    height, width = image.shape
    turn = cv2.getRotationMatrix2D((width / 2, height / 2), angle_deg, 1.0)
    image = cv2.warpAffine(image, turn, (width, height), borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    result = label_video(image[None], rig)
    dots = result.dots[result.tracks.start_frame].uv_px
    labelled = result.start_beam_index >= 0
    xy = np.stack(np.divmod(result.start_beam_index[labelled], rig.grid_shape[1]), 1)
    assert (labelled & regular_lattice_dots(dots, result.spacing_px)).sum() >= 90
    assert lattice_consistency(dots[labelled], xy) >= 0.95
    depth = result.start_xyz_mm[labelled, 2]
    assert depth_smoothness(dots[labelled], xy, depth, max_step_share=0.04) >= 0.9
    assert 25.0 <= float(np.median(depth)) <= 110.0
