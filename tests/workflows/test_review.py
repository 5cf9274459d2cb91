"""The review session (issue 26): open a labels file with its video, look, correct, undo, save a new file.

The videos are synthetic (numpy, no Mitsuba): the HLE rig's dots on an oscillating plane with an opening
glottis (:func:`vocalgrid.toolkit.evaluation.synthetic_video.synthetic_laser_video`), so every dot's beam and
centre is known. The labels files are written from that truth (exact labels), or from it with the index moved
by one beam (what a wrong global offset looks like), or by the labeller itself.
"""

import json
import time

import cv2
import h5py
import numpy as np
import pytest

from vocalgrid.datasets import Sequence, write_sequence
from vocalgrid.datasets._files import OutputPathError, provenance
from vocalgrid.datasets.fingerprint import VideoMismatchError, frames_fingerprint
from vocalgrid.datasets.labels import LabelsWriter, read_labels, write_labels
from vocalgrid.toolkit.evaluation.labelling import score_labelling
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.segmentation import GlottisSegmentation
from vocalgrid.toolkit.segmentation.glottis import glottal_midline
from vocalgrid.toolkit.segmentation.outline import rasterise_polygon
from vocalgrid.toolkit.tracking import Tracks
from vocalgrid.toolkit.tracking.tracker import triangulate_tracks
from vocalgrid.workflows.review import MAX_RESIDUAL_PX, ReviewSession, read_review_provenance

N_FRAMES = 8


def tracks_of(rig, uv_px, *, limit=True):
    """Tracks of labelled dots ``uv_px`` (F, X, Y, 2) (NaN = none), triangulated with ``rig``."""
    n, nx, ny, _ = uv_px.shape
    labelled = np.all(np.isfinite(uv_px), axis=-1)
    f, x, y = np.nonzero(labelled)
    xyz, gap, residual, in_front = triangulate_tracks(
        rig, f, x * ny + y, uv_px[f, x, y, 0], uv_px[f, x, y, 1]
    )
    ok = in_front & (residual <= MAX_RESIDUAL_PX) if limit else in_front
    valid = np.zeros((n, nx, ny), bool)
    valid[f[ok], x[ok], y[ok]] = True
    out_xyz = np.full((n, nx, ny, 3), np.nan)
    out_xyz[f[ok], x[ok], y[ok]] = xyz[ok]
    out_res = np.full((n, nx, ny), np.nan)
    out_res[f, x, y] = residual
    out_gap = np.full((n, nx, ny), np.nan)
    out_gap[f, x, y] = gap
    uv = np.where(valid[..., None], uv_px, np.nan)
    return Tracks(uv_px=uv, xyz_mm=out_xyz, valid=valid, residual_px=out_res, gap_mm=out_gap, start_frame=0)


def segmentation_of(masks):
    area = masks.sum(axis=(1, 2)).astype(float)
    midline = np.stack([glottal_midline(m) for m in masks])
    return GlottisSegmentation(
        masks=masks,
        roi_mask=np.ones(masks.shape[1:], bool),
        area_px=area,
        midline_px=midline,
        closed_frame=int(np.argmin(area)),
        threshold=20.0,
    )


def write_truth_labels(path, rig, video, sequence_path, uv_px=None, *, limit=True, index_confidence=None):
    uv_px = video.beam_uv_px if uv_px is None else uv_px
    write_labels(
        path,
        rig=rig,
        tracks=tracks_of(rig, uv_px, limit=limit),
        segmentation=segmentation_of(video.glottis),
        method="truth",
        fps=video.fps,
        provenance_record=provenance(extra={"video": str(sequence_path)}),
        frames_fingerprint=frames_fingerprint(video.frames),
    )
    if index_confidence is not None:
        with h5py.File(path, "a") as f:
            f.attrs["index_confidence"] = index_confidence
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("review")
    rig = hle_rig()
    video = synthetic_laser_video(rig, N_FRAMES, rng=3)
    sequence = write_sequence(
        folder / "video.h5", Sequence(frames=video.frames, fps=video.fps, rig=rig, gt={})
    )
    labels = write_truth_labels(folder / "labels.h5", rig, video, sequence, index_confidence=0.4)
    shifted_uv = np.full_like(video.beam_uv_px, np.nan)
    shifted_uv[:, 1:] = video.beam_uv_px[:, :-1]  # the dot of beam (x, y) labelled (x + 1, y)
    shifted = write_truth_labels(folder / "shifted.h5", rig, video, sequence, shifted_uv, limit=False)
    other = synthetic_laser_video(rig, N_FRAMES, depth_mm=55.0, rng=4)
    other_path = write_sequence(
        folder / "other.h5", Sequence(frames=other.frames, fps=other.fps, rig=rig, gt={})
    )
    short = write_sequence(
        folder / "short.h5", Sequence(frames=video.frames[:5], fps=video.fps, rig=rig, gt={})
    )
    return {
        "folder": folder,
        "rig": rig,
        "video": video,
        "sequence": sequence,
        "labels": labels,
        "shifted": shifted,
        "other": other_path,
        "short": short,
    }


def l1_against_truth(labels, truth_uv_px):
    """Mean L1 grid error and coverage of a labels file's dots against the true dots, over all frames."""
    total, labelled, visible = 0.0, 0, 0
    for f in range(labels.tracks.n_frames):
        uv = labels.tracks.uv_px[f].reshape(-1, 2)
        beams = np.flatnonzero(np.all(np.isfinite(uv), axis=-1))
        score = score_labelling(uv[beams], beams, truth_uv_px[f], n_rois=0)
        visible += score.n_visible
        labelled += score.n_labelled
        total += score.l1_mean * score.n_labelled if score.n_labelled else 0.0
    return total / labelled, labelled / visible


def test_open_info_and_timeline(data):
    with ReviewSession.open(data["labels"]) as session:  # the video from the labels' provenance
        assert session.video_path == data["sequence"]
        assert session.n_frames == N_FRAMES and session.grid == (18, 18) and session.image_size == (256, 512)
        info = session.info()
        json.dumps(info, allow_nan=False)  # plain JSON
        assert info["n_frames"] == N_FRAMES and info["grid"] == [18, 18] and info["image_size"] == [256, 512]
        assert info["fps"] == 4000.0 and info["method"] == "truth" and info["index_confidence"] == 0.4
        assert info["can_undo"] is False and info["can_redo"] is False and info["edits"] == 0
        assert info["rig_correction"] is None and info["warnings"] == []
        assert info["consequence"]["dx"] == 0 and 48 < info["consequence"]["median_depth_mm"] < 52
        timeline = session.timeline()
        json.dumps(timeline, allow_nan=False)
        assert {k: len(v) for k, v in timeline.items()} == {
            k: N_FRAMES for k in ("coverage", "confidence", "refused", "edited")
        }
        counts = np.isfinite(data["video"].beam_uv_px[..., 0]).sum(axis=(1, 2))
        np.testing.assert_allclose(timeline["coverage"], counts / counts.max(), atol=1e-6)
        assert max(timeline["coverage"]) == 1.0 and timeline["confidence"] == [0.4] * N_FRAMES
        assert not any(timeline["refused"]) and not any(timeline["edited"])


def test_frames_and_dots_match_the_files(data):
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        png = session.frame_png(3)
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(image, data["video"].frames[3])
        labels = read_labels(data["labels"])
        dots = session.dots(3)
        uv = labels.tracks.uv_px[3]
        assert len(dots) == int(labels.tracks.valid[3].sum()) > 100
        for dot in dots[:: 7]:
            x, y = dot["x"], dot["y"]
            assert (dot["u"], dot["v"]) == tuple(uv[x, y])
            assert dot["depth_mm"] == labels.tracks.xyz_mm[3, x, y, 2]
            assert (
                dot["track"] == x * 18 + y
                and dot["edited"] is False
                and dot["confidence"] == 0.4
                and not dot["rejected"]
            )
        outline = session.glottis(3)
        mask = labels.segmentation.masks[3]
        assert mask.any() and len(outline) == 1
        polygon = np.asarray(outline[0])
        assert np.all(
            mask[polygon[:, 1].astype(int), polygon[:, 0].astype(int)]
        )  # the outline runs on the mask's border pixels
        closed = int(np.argmin(labels.segmentation.area_px))
        assert labels.segmentation.area_px[closed] == 0 and session.glottis(closed) == []
        segments = session.epipolar()
        assert 150 < len(segments) <= 324
        assert all(len(s["uv0"]) == 2 and len(s["uv1"]) == 2 for s in segments)
        for bad in (N_FRAMES, -1):
            with pytest.raises(IndexError, match="outside the recording"):
                session.frame_png(bad)
        with pytest.raises(ValueError, match="integer"):
            session.dots("3")


def test_a_shift_and_its_reverse_round_trip(data):
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        before = session.dots(2)
        result = session.apply({"op": "shift", "dx": 1, "dy": 0})
        assert (
            result["ok"]
            and result["info"]["index_shift"] == [1, 0]
            and result["info"]["index_confidence"] == 1.0
        )
        shifted = session.dots(2)
        moved = {(d["track"]): (d["x"], d["y"]) for d in shifted}
        assert all(moved[d["track"]] == (d["x"] + 1, d["y"]) for d in before if d["x"] < 17)
        assert len(shifted) == len(before) - sum(
            d["x"] == 17 for d in before
        )  # the last column fell off the grid
        assert (
            result["info"]["off_grid_dots"]
            == int(np.isfinite(data["video"].beam_uv_px[:, 17, :, 0]).sum())
            > 0
        )
        assert shifted[0]["depth_mm"] is None or shifted[0]["depth_mm"] != before[0]["depth_mm"]
        session.apply({"op": "shift", "dx": -1, "dy": 0})
        # corrections are replayed on the file's labels: the column that fell off comes back
        assert session.dots(2) == [dict(d, confidence=1.0) for d in before]
        assert session.info()["edits"] == 2 and session.index_shift == (0, 0)


def test_a_wrong_index_corrected_by_a_shift_scores_perfectly(data, tmp_path):
    truth = data["video"].beam_uv_px
    wrong, _ = l1_against_truth(read_labels(data["shifted"]), truth)
    assert wrong == 1.0
    with ReviewSession.open(data["shifted"], data["sequence"]) as session:
        consequence = session.consequence(-1, 0)
        assert consequence["on_beam_share"] == 1.0 and 48 < consequence["median_depth_mm"] < 52
        assert abs(session.consequence(0, 0)["median_depth_mm"] - consequence["median_depth_mm"]) > 1.0
        assert consequence["glottis_length_mm"] > 0
        session.apply({"op": "shift", "dx": -1, "dy": 0})
        out = session.save(tmp_path / "corrected.h5")
    corrected = read_labels(out)
    l1, coverage = l1_against_truth(corrected, truth)
    assert l1 == 0.0 and coverage > 0.9
    np.testing.assert_allclose(
        corrected.tracks.xyz_mm[..., 2][corrected.tracks.valid], 50.0, atol=0.6
    )  # the plane's depth ± its motion
    assert corrected.index_confidence == 1.0
    review = read_review_provenance(out)
    assert review["index_shift"] == [-1, 0] and review["edits"] == [{"op": "shift", "dx": -1, "dy": 0}]
    assert review["labels"] == str(data["shifted"]) and review["retriangulated_frames"] == N_FRAMES
    assert corrected.provenance["video"] == str(data["sequence"].resolve())


def test_a_shift_of_a_right_index_turns_the_lpu_by_a_beam_angle(data, tmp_path):
    """A step of the index trades against a turn of the LPU by one beam angle: the dots stay on their (new)
    beams with the LPU turned, and the file records the turn."""
    rig = data["rig"]
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        consequence = session.consequence(-1, 0)
        assert consequence["lpu_turn_deg"] == pytest.approx(
            np.degrees(rig.projector.beam_spacing_rad), rel=0.1
        )
        assert consequence["on_beam_share"] > 0.95
        # on a plane the turned LPU gives the same surface (the labeller's "equivalent offsets")
        assert consequence["median_depth_mm"] == pytest.approx(
            session.consequence(0, 0)["median_depth_mm"], abs=0.5
        )
        session.apply({"op": "shift", "dx": -1, "dy": 0})
        assert np.degrees(np.linalg.norm(session.lpu_turn_rad())) == pytest.approx(
            consequence["lpu_turn_deg"]
        )
        info = session.info()
        assert info["rig_correction"]["index_turn_deg"] == pytest.approx(consequence["lpu_turn_deg"])
        assert info["consequence"]["median_depth_mm"] == pytest.approx(consequence["median_depth_mm"])
        dots = session.dots(0)
        assert sum(d["rejected"] for d in dots) < 0.05 * len(dots)
        out = session.save(tmp_path / "turned.h5")
    saved = read_labels(out)
    assert np.degrees(np.linalg.norm(saved.lpu_correction_rad)) == pytest.approx(consequence["lpu_turn_deg"])
    assert saved.tracks.valid.sum() > 0.9 * read_labels(data["labels"]).tracks.valid.sum() - N_FRAMES * 18
    review = read_review_provenance(out)
    assert review["dropped_off_grid"] == int(np.isfinite(data["video"].beam_uv_px[:, 0, :, 0]).sum())
    assert review["lpu_turn_rad"] == list(saved.lpu_correction_rad)


def test_a_given_rig_that_misses_the_dots_rejects_them(data, tmp_path):
    from vocalgrid.toolkit.labelling import corrected_rig

    turned = corrected_rig(data["rig"], (0.0, np.radians(1.5), 0.0))
    with ReviewSession.open(data["labels"], data["sequence"], rig=turned) as session:
        dots = session.dots(0)
        rejected = [d for d in dots if d["rejected"]]
        assert len(rejected) > 0.5 * len(dots) and all(
            d["depth_mm"] is None and d["residual_px"] > MAX_RESIDUAL_PX for d in rejected
        )
        assert session.info()["rig_source"] == "given"
        out = session.save(tmp_path / "given.h5")
    saved = read_labels(out)
    assert saved.tracks.valid[0].sum() == len(dots) - len(rejected)
    assert (
        read_review_provenance(out)["dropped_off_beam"] > 0 and read_review_provenance(out)["rig"] == "given"
    )
    with ReviewSession.open(
        data["labels"], data["sequence"], rig="hle"
    ) as session:  # a preset name, as --rig takes it
        assert not any(d["rejected"] for d in session.dots(0))


def test_frames_without_dots_are_refused_in_the_timeline(data, tmp_path):
    uv = data["video"].beam_uv_px.copy()
    uv[6] = np.nan
    labels = write_truth_labels(tmp_path / "gap.h5", data["rig"], data["video"], data["sequence"], uv)
    with ReviewSession.open(labels, data["sequence"]) as session:
        timeline = session.timeline()
        assert timeline["refused"] == [i == 6 for i in range(N_FRAMES)] and timeline["coverage"][6] == 0.0
        assert timeline["confidence"] == [None] * N_FRAMES and session.info()["index_confidence"] is None
        assert session.dots(6) == []
        session.apply({"op": "shift", "dx": 0, "dy": 1})
        assert session.timeline()["confidence"] == [1.0 if i != 6 else None for i in range(N_FRAMES)]


def test_epipolar_segments_pass_through_their_dots(data):
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        segments = {(s["x"], s["y"]): np.asarray(s["points"]) for s in session.epipolar(0)}
        for dot in session.dots(0)[::10]:
            points = segments[(dot["x"], dot["y"])]
            a, b = points[:-1], points[1:]
            p = np.array([dot["u"], dot["v"]])
            t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
            assert np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)) < 0.5


def test_an_anchor_shifts_the_whole_index(data, tmp_path):
    truth = data["video"].beam_uv_px
    with ReviewSession.open(data["shifted"], data["sequence"]) as session:
        u, v = truth[5, 9, 8]
        result = session.apply({"op": "anchor", "frame": 5, "u": u + 0.8, "v": v - 0.5, "x": 9, "y": 8})
        assert result["op"]["dx"] == -1 and result["op"]["dy"] == 0 and result["op"]["was"] == [10, 8]
        assert session.index_shift == (-1, 0)
        dots = session.dots(0)
        assert len(dots) > 100
        for dot in dots:
            assert (dot["u"], dot["v"]) == tuple(truth[0, dot["x"], dot["y"]])
        with pytest.raises(ValueError, match="no labelled dot"):
            session.apply({"op": "anchor", "frame": 5, "u": 1.0, "v": 1.0, "x": 9, "y": 8})
        l1, _ = l1_against_truth(read_labels(session.save(tmp_path / "anchored.h5")), truth)
        assert l1 == 0.0


def test_delete_and_add_snaps_to_the_dot_centre(data, tmp_path):
    truth = data["video"].beam_uv_px
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        n = len(session.dots(4))
        session.apply({"op": "delete", "frame": 4, "x": 7, "y": 9})
        assert len(session.dots(4)) == n - 1 and not any((d["x"], d["y"]) == (7, 9) for d in session.dots(4))
        assert session.timeline()["edited"] == [i == 4 for i in range(N_FRAMES)]
        with pytest.raises(ValueError, match="no dot labelled beam"):
            session.apply({"op": "delete", "frame": 4, "x": 7, "y": 9})
        u, v = truth[4, 7, 9]
        result = session.apply({"op": "add", "frame": 4, "u": u + 1.2, "v": v - 0.9, "x": 7, "y": 9})
        snapped = np.asarray(result["op"]["uv_px"])
        assert np.hypot(*(snapped - truth[4, 7, 9])) < 0.3
        added = next(d for d in session.dots(4) if (d["x"], d["y"]) == (7, 9))
        assert (
            added["edited"] and added["track"] is None and added["depth_mm"] == pytest.approx(50.0, abs=0.6)
        )
        with pytest.raises(ValueError, match="already has a dot"):
            session.apply({"op": "add", "frame": 4, "u": u, "v": v, "x": 7, "y": 9})
        with pytest.raises(
            ValueError, match=r"already labelled beam \(7, 9\)"
        ):  # the dot just added, as another beam
            session.apply({"op": "delete", "frame": 4, "x": 7, "y": 10})
            session.apply({"op": "add", "frame": 4, "u": u, "v": v, "x": 7, "y": 10})
        session.undo()  # the delete of (7, 10)
        free = [tuple(b) for b in np.argwhere(~np.isfinite(truth[4, ..., 0]))]
        with pytest.raises(ValueError, match="no laser dot found"):
            session.apply(
                {
                    "op": "add",
                    "frame": 4,
                    "u": 0.5 * (truth[4, 7, 9, 0] + truth[4, 8, 9, 0]),
                    "v": 0.5 * (truth[4, 7, 9, 1] + truth[4, 7, 10, 1]),
                    "x": int(free[0][0]),
                    "y": int(free[0][1]),
                }
            )
        with pytest.raises(
            ValueError, match="epipolar"
        ):  # the dot of beam (8, 9) is not on a far beam's curve
            session.apply({"op": "delete", "frame": 4, "x": 8, "y": 9})
            session.apply(
                {
                    "op": "add",
                    "frame": 4,
                    "u": truth[4, 8, 9, 0],
                    "v": truth[4, 8, 9, 1],
                    "x": int(free[0][0]),
                    "y": int(free[0][1]),
                }
            )
        session.undo()
        out = session.save(tmp_path / "edited.h5")
    saved = read_labels(out)
    assert np.hypot(*(saved.tracks.uv_px[4, 7, 9] - truth[4, 7, 9])) < 0.3
    assert saved.tracks.valid[4].sum() == n and saved.tracks.valid[4, 8, 9]
    original = read_labels(data["labels"])
    for f in (0, 1, 2, 3, 5, 6, 7):  # the other frames are copied as they were
        np.testing.assert_array_equal(saved.tracks.uv_px[f], original.tracks.uv_px[f])
        np.testing.assert_array_equal(saved.tracks.xyz_mm[f], original.tracks.xyz_mm[f])
    review = read_review_provenance(out)
    assert [e["op"] for e in review["edits"]] == ["delete", "add"] and review["edited_frames"] == [4]
    assert review["edits"][1]["uv_px"] == snapped.tolist() and review["index_shift"] == [0, 0]


def test_a_glottis_edit_changes_the_saved_area_and_midline(data, tmp_path):
    polygon = [[100.0, 200.0], [140.0, 200.0], [140.0, 300.0], [100.0, 300.0]]
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        before = session.glottis(2)
        session.apply({"op": "glottis", "frame": 2, "polygon": polygon})
        outline = session.glottis(2)
        assert outline != before and len(outline) == 1
        np.testing.assert_array_equal(np.asarray(outline[0]).min(axis=0), [100, 200])
        session.apply({"op": "glottis", "frame": 5, "polygon": []})
        assert session.glottis(5) == []
        with pytest.raises(ValueError, match="at least 3 vertices"):
            session.apply({"op": "glottis", "frame": 5, "polygon": [[1, 2], [3, 4]]})
        out = session.save(tmp_path / "glottis.h5")
    saved = read_labels(out)
    expected = rasterise_polygon(np.asarray(polygon), (512, 256))
    np.testing.assert_array_equal(saved.segmentation.masks[2], expected)
    assert saved.segmentation.area_px[2] == expected.sum() == 41 * 101
    np.testing.assert_allclose(saved.segmentation.midline_px[2], [[120, 200], [120, 300]])
    assert saved.segmentation.area_px[5] == 0 and np.isnan(saved.segmentation.midline_px[5]).all()
    original = read_labels(data["labels"])
    np.testing.assert_array_equal(saved.segmentation.masks[3], original.segmentation.masks[3])
    assert saved.segmentation.area_px[3] == original.segmentation.area_px[3]


def test_undo_and_redo(data):
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        assert session.undo()["ok"] is False and session.redo()["ok"] is False
        first = session.dots(1)
        a, b = [(d["x"], d["y"] + 1) for d in first if d["y"] < 16][
            :2
        ]  # two dots, as beams after a shift by (0, 1)
        session.apply({"op": "shift", "dx": 0, "dy": 1})
        session.apply({"op": "delete", "frame": 1, "x": a[0], "y": a[1]})
        assert len(session.dots(1)) == len(first) - sum(d["y"] == 17 for d in first) - 1
        result = session.undo()
        assert result["ok"] and result["info"]["edits"] == 1 and result["info"]["can_redo"]
        assert any((d["x"], d["y"]) == a for d in session.dots(1))
        session.undo()
        assert (
            session.dots(1) == first
            and session.index_shift == (0, 0)
            and session.info()["index_confidence"] == 0.4
        )
        session.redo()
        session.redo()
        assert not any((d["x"], d["y"]) == a for d in session.dots(1)) and session.index_shift == (0, 1)
        assert session.info()["can_redo"] is False
        session.undo()
        session.apply(
            {"op": "delete", "frame": 1, "x": b[0], "y": b[1]}
        )  # a new correction drops the one undone
        assert session.info()["can_redo"] is False and [e["op"] for e in session.edits()] == [
            "shift",
            "delete",
        ]
        assert (session.edits()[1]["x"], session.edits()[1]["y"]) == b
        assert any((d["x"], d["y"]) == a for d in session.dots(1)) and not any(
            (d["x"], d["y"]) == b for d in session.dots(1)
        )
        for bad in (
            {"op": "twist"},
            {"op": "shift", "dx": 0.5, "dy": 0},
            {"op": "delete", "frame": 99, "x": 1, "y": 1},
            {"op": "delete", "frame": 1, "x": 18, "y": 1},
            {"op": "shift", "dx": 0, "dy": 0},
            "shift",
        ):
            with pytest.raises(ValueError):
                session.apply(bad)
        assert len(session.edits()) == 2


def test_save_refuses_its_inputs_and_export_hle(data, tmp_path):
    with ReviewSession.open(data["labels"], data["sequence"]) as session:
        for path in (data["labels"], data["sequence"]):
            with pytest.raises(OutputPathError, match="choose another output path"):
                session.save(path)
        with pytest.raises(ValueError, match=r"\.h5"):
            session.save(tmp_path / "labels.json")
        unchanged = session.export_hle(tmp_path / "unchanged.json")
        session.apply({"op": "shift", "dx": -1, "dy": 0})
        hle = session.export_hle(tmp_path / "hle.json")
        with pytest.raises(ValueError, match=r"\.json"):
            session.export_hle(tmp_path / "hle.h5")
    assert data["labels"].stat().st_size > 0 and read_labels(data["labels"]).method == "truth"
    document = json.loads(hle.read_text())
    points = np.asarray(document["2DPoints"], float)
    assert points.shape == (N_FRAMES, 18, 18, 2)
    truth = data["video"].beam_uv_px
    np.testing.assert_array_equal(points[3, 4, 5], truth[3, 5, 5])  # beam (5, 5)'s dot is beam (4, 5) now
    assert len(document["3DPoints"]) == N_FRAMES and len(document["GlottalSegmentation"]) == N_FRAMES
    assert document["vocalgrid_frames_fingerprint"] == frames_fingerprint(data["video"].frames)
    assert (
        np.asarray(json.loads(unchanged.read_text())["2DPoints"], float)[3, 5, 5].tolist()
        == truth[3, 5, 5].tolist()
    )
    assert not list(tmp_path.glob(".vocalgrid-tmp-*"))


def test_labels_without_a_fingerprint_open_with_a_warning(data, tmp_path):
    old = tmp_path / "old.h5"
    old.write_bytes(data["labels"].read_bytes())
    with h5py.File(old, "a") as f:
        del f.attrs["frames_fingerprint"]
    with ReviewSession.open(old, data["sequence"]) as session:
        (warning,) = session.info()["warnings"]
        assert "no fingerprint" in warning and "cannot check" in warning
    session.close()  # twice is fine
    with pytest.raises(ValueError, match="closed"):
        session.dots(0)


def test_a_video_that_does_not_fit_the_labels_is_refused(data, tmp_path):
    with pytest.raises(VideoMismatchError, match="does not belong.*frames differ"):
        ReviewSession.open(data["labels"], data["other"])
    with pytest.raises(VideoMismatchError, match="8 frames.*5"):
        ReviewSession.open(data["labels"], data["short"])
    moved = tmp_path / "labels.h5"
    moved.write_bytes(data["labels"].read_bytes())
    with h5py.File(moved, "a") as f:
        f.attrs["provenance"] = json.dumps({"video": str(tmp_path / "gone.h5")})
    with pytest.raises(ValueError, match="not there any more: give the video"):
        ReviewSession.open(moved)
    with pytest.raises(ValueError, match="grid"):
        from vocalgrid.toolkit.geometry import ParametricLaserProjector
        import dataclasses

        rig = data["rig"]
        small = dataclasses.replace(rig, projector=dataclasses.replace(rig.projector, grid_shape=(31, 31)))
        assert isinstance(rig.projector, ParametricLaserProjector)
        ReviewSession.open(data["labels"], data["sequence"], rig=small)


def test_labels_made_by_the_labeller_review_and_read_back(data, tmp_path):
    from vocalgrid.workflows.label import label_file

    labels = tmp_path / "labelled.h5"
    label_file(data["sequence"], labels, workers=1)
    with ReviewSession.open(labels) as session:
        assert session.video_path == data["sequence"]
        start = session.info()["start_frame"]
        dots = session.dots(start)
        assert len(dots) > 100 and all(d["depth_mm"] is not None for d in dots)
        session.apply({"op": "delete", "frame": start, "x": dots[0]["x"], "y": dots[0]["y"]})
        out = session.save(tmp_path / "reviewed.h5")
    again = read_labels(out)
    before = read_labels(labels)
    assert again.tracks.valid[start].sum() == before.tracks.valid[start].sum() - 1
    assert (
        again.lpu_correction_rad == before.lpu_correction_rad
        and again.frames_fingerprint == before.frames_fingerprint
    )
    with ReviewSession.open(out) as session:  # a reviewed file opens again, its video found as before
        assert session.video_path.resolve() == data["sequence"].resolve()
    from vocalgrid.cli.main import main

    # and the commands that read labels take it
    assert (
        main(
            [
                "reconstruct",
                str(data["sequence"]),
                "--labels",
                str(out),
                "--out",
                str(tmp_path / "recon"),
                "--no-pictures",
                "--json",
            ]
        )
        == 0
    )
    assert (tmp_path / "recon" / "surfaces.h5").is_file()


def long_recording(folder, n_frames):
    """A labels file and a sequence of ``n_frames`` frames, written cheaply: the video's frame chunks are
    left unwritten except those the fingerprint samples (HDF5 reads unwritten chunks as zeros); the dots
    repeat a 64-frame block of the synthetic video."""
    rig = hle_rig()
    video = synthetic_laser_video(rig, 64, rng=5)
    sequence = write_sequence(
        folder / "long-video.h5", Sequence(frames=video.frames[:1], fps=4000.0, rig=rig, gt={})
    )
    with h5py.File(sequence, "a") as f:
        attrs = dict(f["frames"].attrs)
        del f["frames"]
        frames = f.create_dataset(
            "frames", (n_frames, 512, 256), np.uint8, chunks=(1, 512, 256), compression="gzip"
        )
        for key, value in attrs.items():
            frames.attrs[key] = value
        frames[:64] = video.frames
    with h5py.File(sequence, "r") as f:
        fingerprint = frames_fingerprint(f["frames"])
    tracks = tracks_of(rig, video.beam_uv_px)
    with LabelsWriter(
        folder / "long-labels.h5",
        rig=rig,
        n_frames=n_frames,
        method="truth",
        fps=4000.0,
        provenance_record=provenance(extra={"video": str(sequence)}),
        frames_fingerprint=fingerprint,
    ) as writer:
        for a in range(0, n_frames, 64):
            b = min(a + 64, n_frames)
            writer.tracks(
                a,
                Tracks(
                    uv_px=tracks.uv_px[: b - a],
                    xyz_mm=tracks.xyz_mm[: b - a],
                    valid=tracks.valid[: b - a],
                    residual_px=tracks.residual_px[: b - a],
                    gap_mm=tracks.gap_mm[: b - a],
                    start_frame=0,
                ),
            )
        writer.close(start_frame=0, roi_mask=np.ones((512, 256), bool), threshold=20.0, closed_frame=0)
    with h5py.File(folder / "long-labels.h5", "a") as f:
        f["glottal_area_px"][:] = 0.0
    return folder / "long-labels.h5", sequence


@pytest.mark.slow
def test_a_long_recording_opens_fast_and_saves(tmp_path):
    n_frames = 16000
    labels, sequence = long_recording(tmp_path, n_frames)
    started = time.perf_counter()
    session = ReviewSession.open(labels, sequence)
    timeline = session.timeline()
    info = session.info()
    opened = time.perf_counter() - started
    try:
        assert opened < 3.0, f"opening took {opened:.2f} s"
        assert len(timeline["coverage"]) == n_frames and info["n_frames"] == n_frames
        started = time.perf_counter()
        for i in (0, 9000, 9001, 15999):
            session.frame_png(i)
            session.dots(i)
        step = (time.perf_counter() - started) / 4
        assert step < 0.05, f"a step took {step * 1000:.0f} ms"
        session.apply({"op": "shift", "dx": 1, "dy": 0})
        session.apply({"op": "delete", "frame": 12345, "x": 9, "y": 9})
        started = time.perf_counter()
        out = session.save(tmp_path / "long-reviewed.h5")
        saved_s = time.perf_counter() - started
    finally:
        session.close()
    assert saved_s < 120
    with h5py.File(out, "r") as f:
        visible = f["beam_visible"]
        assert visible.shape[0] == n_frames
        assert not visible[12345, 9, 9] and visible[12344, 9, 9] == bool(
            np.isfinite(f["beam_uv_px"][12344, 9, 9, 0])
        )
        assert not visible[:, 0].any()  # beam 0's dots are beam 1's now


def test_a_real_frames_labels_kept_within_the_labellers_wider_gate_are_not_dropped_on_review(tmp_path):
    # DD (tests/data/hle): under its fitted LPU correction the labeller keeps its labels within 2.8 px (the
    # spread of real dots' centres, toolkit.labelling.corrected_residual_gate), not the tracker's least 2 px;
    # the review shows them on their beams, and a saved review keeps them
    from pathlib import Path

    from vocalgrid.datasets import load_rig
    from vocalgrid.workflows.label import label_file

    frame = Path(__file__).resolve().parents[1] / "data" / "hle" / "DD_gray_inpainted.png"
    labels = tmp_path / "dd.h5"
    label_file(frame, labels, rig=load_rig("hle"), rig_source="preset 'hle'", workers=1)
    before = read_labels(labels)
    with ReviewSession.open(labels, frame) as session:
        assert session.max_residual_px > 2.5
        dots = session.dots(session.info()["start_frame"])
        wide = [d for d in dots if d["residual_px"] is not None and d["residual_px"] > MAX_RESIDUAL_PX]
        assert wide and not any(d["rejected"] for d in dots)
        out = session.save(tmp_path / "reviewed.h5")
    assert read_labels(out).tracks.valid.sum() == before.tracks.valid.sum()
