"""Nothing assumed in silence: the frame rate comes from the file where it says it (or --fps), and is printed
with the results; our own masks are never read as frames; scores that cannot be computed say so; a baseline
that cannot label a frame says why; a NaN field, a rig given by name and signed 8-bit frames are met with
clear words."""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from robust_helpers import one_line_error
from vocalgrid.datasets import Sequence, write_sequence
from vocalgrid.datasets.labels import read_labels
from vocalgrid.datasets.video import open_video
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import Plane, hle_rig

sys.path.insert(0, str(Path(__file__).parents[1] / "datasets"))
from hle_synth import write_hle_dataset  # noqa: E402

N_FRAMES = 6


@pytest.fixture(scope="module")
def video():
    return synthetic_laser_video(hle_rig(), N_FRAMES, rng=3)


def _avi(path, frames, fps):
    writer = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (frames.shape[2], frames.shape[1]), isColor=False
    )
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def _hle_labels(path, *, rate=None, midline=True, n_frames=8):
    """An HLE labels JSON of the HLE rig's dots on a gently moving plane (as
    tests/cli/test_reconstruct_cli.py)."""
    rig = hle_rig()
    nx, ny = rig.grid_shape
    points = np.full((n_frames, nx, ny, 2), np.nan)
    for f in range(n_frames):
        hits = rig.beam_hits(
            Plane(
                np.array([0.0, 0.0, 50.0 + 0.4 * np.sin(2 * np.pi * f / n_frames)]),
                np.array([0.05, -0.03, -1.0]),
            )
        )
        points[f] = np.where(hits.inside[:, None], hits.uv_px, np.nan).reshape(nx, ny, 2)
    centre = rig.camera.project(np.array([[0.0, -4.0, 50.0], [0.0, 4.0, 50.0]])).tolist()
    document = {
        "2DPoints": np.where(np.isnan(points), None, points).tolist(),
        "Offset": [0, 0],
        "GlottalMidline": [centre if midline else [[None, None], [None, None]]] * n_frames,
        "GlottalSegmentation": [[]] * n_frames,
    }
    if rate is not None:
        document["RecordedFrameRateHz"] = rate
    path.write_text(json.dumps(document))
    return path


# ----------------------------------------------------------------------------------- the frame rate


def test_label_takes_an_avi_containers_recording_rate_prints_and_stores_it(tmp_path, cli, video):
    avi = _avi(tmp_path / "clip.avi", video.frames, 1000.0)
    assert open_video(avi).fps == 1000.0 and open_video(avi, lazy=True).fps == 1000.0
    status, out, err = cli("label", avi, "--rig", "hle", "--out", tmp_path / "labels.h5", "--workers", 1)
    assert status == 0, err
    assert "frame rate 1000 fps (the container of clip.avi)" in out
    assert (
        read_labels(tmp_path / "labels.h5").fps == 1000.0
    )  # was: nothing stored, and 4000 assumed downstream
    status, out, err = cli(
        "label", avi, "--rig", "hle", "--out", tmp_path / "given.json", "--workers", 1, "--fps", 2000
    )
    assert status == 0
    assert "note: --fps 2000 overrides the 1000 fps stated by the input (the container of clip.avi)" in err
    assert "frame rate 2000 fps (--fps)" in out
    assert json.loads((tmp_path / "given.json").read_text())["RecordedFrameRateHz"] == 2000.0


def test_a_playback_rate_or_a_frame_folder_is_not_a_recording_rate_and_the_default_is_said(
    tmp_path, cli, video
):
    avi = _avi(tmp_path / "clip.avi", video.frames, 30.0)
    status, out, _ = cli("label", avi, "--rig", "hle", "--out", tmp_path / "labels.h5", "--workers", 1)
    assert status == 0
    assert (
        "frame rate 4000 fps assumed (default: the container of clip.avi states 30 fps, a playback rate"
        in out
    )
    assert "give --fps" in out and "not stored" in out
    assert read_labels(tmp_path / "labels.h5").fps is None  # the readers assume it too, and say so
    frames = tmp_path / "frames"
    frames.mkdir()
    for f, frame in enumerate(video.frames):
        cv2.imwrite(str(frames / f"{f:05d}.png"), frame)
    status, out, _ = cli("label", frames, "--rig", "hle", "--out", tmp_path / "png.h5", "--workers", 1)
    assert (
        status == 0
        and "frame rate 4000 fps assumed (default: a folder of PNG frames (frames) states no frame rate"
        in out
    )
    with pytest.raises(SystemExit):
        cli("label", frames, "--rig", "hle", "--out", tmp_path / "bad.h5", "--fps", "0")


def test_an_hle_json_beside_a_video_states_its_recording_rate(tmp_path, cli, video):
    subject = tmp_path / "CF"
    subject.mkdir()
    avi = _avi(subject / "CF.avi", video.frames, 30.0)  # a playback rate, as our HLE exports write
    (subject / "CF.json").write_text(json.dumps({"2DPoints": [], "RecordedFrameRateHz": 2000.0}))
    assert open_video(avi).fps == 2000.0
    status, out, _ = cli("label", avi, "--rig", "hle", "--out", tmp_path / "labels.h5", "--workers", 1)
    assert status == 0 and "frame rate 2000 fps (RecordedFrameRateHz of CF.json beside CF.avi)" in out


def _peak_velocity(out):
    summary = json.loads((out / "summary.json").read_text())
    return summary["measurements"]["left_ap50_peak_vertical_velocity_mm_per_s"], summary["frame_rate"]


def test_reconstruct_measures_at_the_hle_jsons_recorded_rate_and_says_so(tmp_path, cli):
    at_2000 = _hle_labels(tmp_path / "at2000.json", rate=2000)
    status, out, err = cli("reconstruct", at_2000, "--rig", "hle", "--out", tmp_path / "a", "--no-pictures")
    assert status == 0, err
    assert "velocities, F0 and times at 2000 fps (RecordedFrameRateHz of at2000.json)" in out
    with h5py.File(tmp_path / "a" / "surfaces.h5") as f:
        assert f.attrs["fps"] == 2000.0
    rows = list(csv.reader((tmp_path / "a" / "measurements.csv").open()))
    assert float(rows[2][1]) - float(rows[1][1]) == pytest.approx(1 / 2000)
    unstated = _hle_labels(tmp_path / "unstated.json")
    status, out, _ = cli("reconstruct", unstated, "--rig", "hle", "--out", tmp_path / "b", "--no-pictures")
    assert status == 0
    assert "at 4000 fps assumed (default: unstated.json has no RecordedFrameRateHz; give --fps)" in out
    v_2000, rate_2000 = _peak_velocity(tmp_path / "a")
    v_4000, rate_4000 = _peak_velocity(tmp_path / "b")
    assert rate_2000 == {
        "fps": 2000.0,
        "fps_source": "file",
        "fps_note": "RecordedFrameRateHz of at2000.json",
    }
    assert rate_4000["fps_source"] == "default"
    assert v_2000 == pytest.approx(v_4000 / 2, rel=1e-6)  # the same dots: half the rate, half the velocity
    status, out, err = cli(
        "reconstruct",
        at_2000,
        "--rig",
        "hle",
        "--out",
        tmp_path / "c",
        "--no-pictures",
        "--fps",
        4000,
        "--json",
    )
    assert status == 0
    assert (
        "note: --fps 4000 overrides the 2000 fps stated by the input (RecordedFrameRateHz of at2000.json)"
        in err
    )
    report = json.loads(out)
    assert report["fps"] == 4000.0 and report["fps_source"] == "given"
    assert _peak_velocity(tmp_path / "c")[0] == pytest.approx(v_4000, rel=1e-9)


def test_a_recorded_rate_that_is_not_a_number_is_refused_naming_the_field(tmp_path, cli):
    path = _hle_labels(tmp_path / "labels.json", rate="fast")
    status, _, err = cli(
        "reconstruct", path, "--rig", "hle", "--out", tmp_path / "out", "--no-pictures", "--json"
    )
    assert status == 2
    one_line_error(err, str(path), "field 'RecordedFrameRateHz'", "positive frame rate")


def _with_members(path, head="", tail=""):
    """Rewrite the JSON object at ``path`` with members ``head`` put first and ``tail`` last (raw JSON
    text)."""
    document = json.loads(path.read_text())
    document.pop("RecordedFrameRateHz", None)
    text = json.dumps(document)
    path.write_text("{" + head + text[1:-1] + tail + "}")
    return path


def test_a_recorded_rate_nested_too_deep_is_one_line_naming_the_field(tmp_path, cli, video):
    """A RecordedFrameRateHz nested 100 000 lists deep gave 'internal error (RecursionError)'."""
    deep = ', "RecordedFrameRateHz": ' + "[" * 100_000 + "]" * 100_000
    path = _with_members(_hle_labels(tmp_path / "labels.json"), tail=deep)
    status, _, err = cli(
        "reconstruct", path, "--rig", "hle", "--out", tmp_path / "out", "--no-pictures", "--json"
    )
    assert status == 2
    one_line_error(err, str(path), "field 'RecordedFrameRateHz'", "positive frame rate", "got a JSON list")
    subject = tmp_path / "CF"  # the same file beside a video, read for the video's rate
    subject.mkdir()
    avi = _avi(subject / "CF.avi", video.frames, 30.0)
    shutil.copy(path, subject / "CF.json")
    status, _, err = cli(
        "label", avi, "--rig", "hle", "--out", tmp_path / "labels.h5", "--workers", 1, "--json"
    )
    assert status == 2
    one_line_error(err, str(subject / "CF.json"), "field 'RecordedFrameRateHz'", "got a JSON list")
    assert not (tmp_path / "out" / "surfaces.h5").exists() and not (tmp_path / "labels.h5").exists()


@pytest.fixture(scope="module")
def hle_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("hle") / "hv"
    write_hle_dataset(root, {"CF": {"frames": 4}})
    return root


#: HLE labels JSONs that state a rate in more than one place, and the rate they state (None: none).
_RATES = {
    "a nested one after the top-level one": (
        '"RecordedFrameRateHz": 2000, ',
        ', "Meta": {"RecordedFrameRateHz": 1000}',
        2000.0,
    ),
    "duplicate top-level keys: the last": (
        '"RecordedFrameRateHz": 2000, ',
        ', "RecordedFrameRateHz": 5000',
        5000.0,
    ),
    "a nested one only": (
        '"Meta": {"RecordedFrameRateHz": 1000}, ',
        ', "Extra": [{"RecordedFrameRateHz": 3000}]',
        None,
    ),
    "one in a string only": ('"Note": "\\"RecordedFrameRateHz\\": 1000}", ', "", None),
}


@pytest.mark.parametrize("case", list(_RATES))
def test_every_command_reads_the_top_level_rate_the_same(hle_dataset, tmp_path, cli, case):
    """label and reconstruct scanned for the key anywhere (the last 4 KB first), convert-hle parsed the JSON:
    a nested "Meta" rate after the top-level one gave 1000 fps in the first two and 2000 in convert-hle."""
    root = tmp_path / "hv"
    shutil.copytree(hle_dataset, root)
    head, tail, stated = _RATES[case]
    labels = _with_members(root / "CF" / "CF.json", head, tail)
    assert (
        json.loads(labels.read_text()).get("RecordedFrameRateHz") == stated
    )  # what json, and HLE readers, read
    want, source = (stated, "file") if stated is not None else (4000.0, "default")
    status, out, err = cli(
        "label", root / "CF" / "CF.avi", "--out", tmp_path / "l.h5", "--json", "--workers", 1
    )
    assert status == 0, err
    assert (json.loads(out)["fps"], json.loads(out)["fps_source"]) == (want, source)
    status, out, err = cli("reconstruct", labels, "--out", tmp_path / "r", "--no-pictures", "--json")
    assert status == 0, err
    assert (json.loads(out)["fps"], json.loads(out)["fps_source"]) == (want, source)
    status, _, err = cli("dataset", "convert-hle", root, "--out", tmp_path / "conv")
    assert status == 0, err
    with h5py.File(tmp_path / "conv" / "CF.h5") as f:
        assert float(f["frames"].attrs["fps"]) == want


@pytest.mark.parametrize("block", [1, 3, 7, 64, 1 << 20])
def test_the_rate_read_without_parsing_is_the_parsed_documents_at_any_block_size(
    tmp_path, monkeypatch, block
):
    """json_frame_rate (a bounded scan: our labeller's JSONs reach hundreds of MB) against the parsed
    document's."""
    from vocalgrid.datasets import FileFormatError, frame_rate

    monkeypatch.setattr(frame_rate, "_BLOCK", block)
    key = "RecordedFrameRateHz"
    documents = [
        {key: 2000, "2DPoints": [[[1, 2]]], "Meta": {key: 1000}},
        {"a": [{key: 1}], key: 3000.5},
        {"Meta": {key: 1}},
        {"s": 'x\\"RecordedFrameRateHz": 7', "t": "[{", key: 250},
        {key: None},
        {key: "2000"},
        {key: True},
        {key: -5},
        {key: [[1]]},
        {key: {key: 5}},
        {"b\\": {"c": [key, {key: 9}]}},
        {},
    ]
    texts = [json.dumps(d, indent=indent) for d in documents for indent in (None, 1)]
    texts += [
        '{"RecordedFrameRateHz": 2000, "RecordedFrameRateHz": 5000}',
        '{"RecordedFrameRateHz"  :\n  NaN}',
        '{"x": [], "RecordedFrameRateHz": 1e400}',
    ]

    def outcome(read):
        try:
            return read()
        except FileFormatError as error:
            assert error.field == key
            return "error"

    for k, text in enumerate(texts):
        path = tmp_path / f"{k}.json"
        path.write_text(text)
        parsed = outcome(lambda: frame_rate.recorded_frame_rate(path, json.loads(text)))
        assert outcome(lambda: frame_rate.json_frame_rate(path)) == parsed, text


# ----------------------------------------------------------------------------------- our masks are not frames


def test_masks_segmented_into_the_frame_folder_are_not_read_as_frames(tmp_path, cli, video):
    frames = tmp_path / "frames"
    frames.mkdir()
    for f, frame in enumerate(video.frames):
        cv2.imwrite(str(frames / f"{f:05d}.png"), frame)
    status, out, _ = cli("segment", frames, "--out", frames)
    assert status == 0 and "beside the images, named *_seg.png" in out
    assert len(list(frames.glob("*_seg.png"))) == N_FRAMES
    assert (
        len(open_video(frames).frames) == N_FRAMES and len(open_video(frames, lazy=True).frames) == N_FRAMES
    )  # was 12
    status, out, err = cli("label", frames, "--rig", "hle", "--out", tmp_path / "labels.h5", "--workers", 1)
    assert status == 0, err
    assert f"{N_FRAMES} frames in" in out
    assert read_labels(tmp_path / "labels.h5").tracks.uv_px.shape[0] == N_FRAMES
    only_masks = tmp_path / "masks"
    only_masks.mkdir()
    shutil.copy(frames / "00000_seg.png", only_masks)
    status, _, err = cli("label", only_masks, "--rig", "hle", "--out", tmp_path / "none.h5", "--json")
    assert status == 2
    one_line_error(err, str(only_masks), "no .png frames", "_seg.png masks are not frames")


# ----------------------------------------------------------------------------- scores that cannot be computed


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A short simulated sequence (our renderer) and its reconstruction from the true dots."""
    from vocalgrid.cli.main import main

    folder = tmp_path_factory.mktemp("simulated")
    assert main(["simulate", "invivo-hle", "--only", "0", "--frames", "4", "--out", str(folder / "sim")]) == 0
    sequence = next((folder / "sim").glob("*.h5"))
    assert (
        main(
            [
                "reconstruct",
                str(sequence),
                "--labels",
                "gt",
                "--out",
                str(folder / "rec"),
                "--no-pictures",
                "--json",
            ]
        )
        == 0
    )
    return sequence, folder / "rec"


def test_evaluate_reconstruction_does_not_score_both_folds_as_one(tmp_path, cli, simulated):
    sequence, rec = simulated
    status, out, _ = cli("evaluate", "reconstruction", "--pred", rec, "--gt", sequence, "--json")
    assert status == 0
    whole = json.loads(out)["surface"]
    assert np.isfinite(whole["both"]["mean_mm"]) and "note" not in whole["both"]
    broken = tmp_path / "truth.h5"
    shutil.copy(sequence, broken)
    with h5py.File(broken, "a") as f:
        f["gt/surface/right/vertices"][...] = np.nan
    status, out, _ = cli("evaluate", "reconstruction", "--pred", rec, "--gt", broken, "--json")
    assert status == 0
    surface = json.loads(out)["surface"]
    assert surface["left"]["mean_mm"] == pytest.approx(whole["left"]["mean_mm"])
    assert (
        surface["both"]["mean_mm"] is None and surface["both"]["n_pred"] == 0
    )  # was: the left fold's figures
    assert (
        "gt/surface/right/vertices" in surface["right"]["note"]
        and "NaN in every frame" in surface["both"]["note"]
    )
    status, out, _ = cli("evaluate", "reconstruction", "--pred", rec, "--gt", broken)
    assert "both  not scored: both folds are needed and the truth's right fold is NaN in every frame" in out
    assert "velocities and F0 at 4000 fps (the reconstruction's), the truth's at 4000 fps" in out


def test_evaluate_reconstruction_measures_the_truth_at_the_sequences_rate(tmp_path, cli, simulated):
    sequence, rec = simulated
    slower = tmp_path / "slower.h5"
    shutil.copy(sequence, slower)
    with h5py.File(slower, "a") as f:
        f["frames"].attrs["fps"] = 2000.0
    status, out, err = cli("evaluate", "reconstruction", "--pred", rec, "--gt", slower, "--json")
    assert status == 0
    report = json.loads(out)
    assert report["frame_rate"]["pred_fps"] == 4000.0 and report["frame_rate"]["gt_fps"] == 2000.0
    assert "off by the factor 2" in report["frame_rate"]["note"]
    truth = report["measurements"]["truth"]["left_ap50_peak_vertical_velocity_mm_per_s"]
    status, out, _ = cli("evaluate", "reconstruction", "--pred", rec, "--gt", sequence, "--json")
    same = json.loads(out)["measurements"]["truth"]["left_ap50_peak_vertical_velocity_mm_per_s"]
    assert truth == pytest.approx(same / 2, rel=1e-6)


def test_evaluate_detection_without_true_dots_gives_no_score(tmp_path, cli, video):
    rig = hle_rig()
    nx, ny = rig.grid_shape
    height, width = rig.camera.image_shape
    gt = {
        "beam_uv_px": np.full((N_FRAMES, nx, ny, 2), np.nan),
        "beam_xyz_mm": np.full((N_FRAMES, nx, ny, 3), np.nan),
        "beam_visible": np.zeros((N_FRAMES, nx, ny), bool),
        "beam_label": np.zeros((N_FRAMES, nx, ny), np.uint8),
        "depth_mm": np.full((N_FRAMES, height, width), np.nan, np.float32),
        "labels": np.zeros((N_FRAMES, height, width), np.uint8),
        "glottal_area_px": np.zeros(N_FRAMES),
        "glottal_area_mm2": np.zeros(N_FRAMES),
    }
    path = write_sequence(tmp_path / "no-dots.h5", Sequence(frames=video.frames, fps=4000.0, rig=rig, gt=gt))
    status, out, _ = cli("evaluate", "detection", path, "--json")
    assert status == 0
    row = json.loads(out)["sequences"][0]
    assert row["precision_2px"] is None and row["recall_2px"] is None  # was: P 0, R nan
    assert "no true dots" in row["note"]
    status, out, _ = cli("evaluate", "detection", path)
    line = next(line for line in out.splitlines() if line.startswith("no-dots.h5 "))
    assert line.split()[1:8] == ["n/a"] * 7  # P, R, F1 at 1 and 2 px, error
    assert "no-dots.h5: no true dots: gt/beam_uv_px shows no dot" in out


# ----------------------------------------------------------------------------------- the GA baseline


def test_ga_on_our_simulated_video_says_the_method_fails_not_the_rig(tmp_path, cli, simulated):
    sequence, _ = simulated
    status, _, err = cli(
        "label", sequence, "--method", "ga", "--out", tmp_path / "ga.h5", "--workers", 1, "--json"
    )
    assert status == 2
    line = one_line_error(
        err,
        "the ga labeller cannot label frame",
        "yet the rig fits the frame",
        "--depth-range",
        "--method rhc",
    )
    assert "is this the video's rig" not in line and "rig/grid mismatch" not in line
    status, _, err = cli(
        "label",
        sequence,
        "--method",
        "ga",
        "--depth-range",
        "40,50",
        "--out",
        tmp_path / "ga.h5",
        "--workers",
        1,
    )
    assert status == 0, err  # with the tissue's depths GA labels the video


# -------------------------------------------------------------------------------- NaN fields, rig names, int8


def test_a_nan_glottal_midline_is_named_not_blamed_on_min_points(tmp_path, cli):
    path = _hle_labels(tmp_path / "labels.json", midline=False)
    status, _, err = cli(
        "reconstruct", path, "--rig", "hle", "--out", tmp_path / "out", "--no-pictures", "--json"
    )
    assert status == 2
    line = one_line_error(err, str(path), "field 'GlottalMidline'", "NaN in every frame")
    assert "--min-points" not in line


def test_the_python_api_takes_a_rig_by_name_as_the_commands_do(tmp_path, video):
    import vocalgrid as vg
    from vocalgrid.datasets import write_rig_json

    rig = hle_rig()
    hits = rig.beam_hits(Plane.at_depth(50.0))
    uv = hits.uv_px[hits.inside]
    assert np.array_equal(vg.label_frame(uv, "hle").beam_index, vg.label_frame(uv, rig).beam_index)
    write_rig_json(rig, tmp_path / "rig.json")
    labelled = vg.label_video(video.frames, str(tmp_path / "rig.json"), workers=1)  # was: AttributeError
    assert labelled.tracks.uv_px.shape[:3] == (N_FRAMES, *rig.grid_shape)
    recon = vg.reconstruct(labelled, "hle", fps=4000.0)
    assert recon.surfaces.n_frames == N_FRAMES
    with pytest.raises(TypeError, match="rig must be a Rig, a preset name"):
        vg.label_video(video.frames, 42)
    with pytest.raises(ValueError, match="unknown rig preset|no such|not found|preset"):
        vg.label_video(video.frames, "no-such-rig")
    summary = vg.label_file(
        _avi(tmp_path / "clip.avi", video.frames, 1000.0), tmp_path / "l.h5", rig="hle", workers=1
    )
    assert summary.frames == N_FRAMES and summary.fps == 1000.0 and summary.rig_source == "hle"


def test_signed_8_bit_frames_are_refused(video):
    import vocalgrid as vg

    with pytest.raises(ValueError, match=r"frames are int8 \(signed 8-bit\).*uint8 0…255"):
        vg.label_video(video.frames.astype(np.int8), "hle")


@pytest.mark.parametrize("entry", ["detect_dots", "segment_glottis", "segment_glottis of a list"])
def test_signed_8_bit_frames_are_refused_wherever_frames_enter(video, entry):
    """The refusal was label_video's only: detect_dots and segment_glottis ran on int8 frames, wrongly."""
    import vocalgrid as vg

    signed = video.frames.view(np.int8)
    call = {
        "detect_dots": lambda: vg.detect_dots(signed[0]),
        "segment_glottis": lambda: vg.segment_glottis(signed),
        "segment_glottis of a list": lambda: vg.segment_glottis(list(signed)),
    }[entry]
    with pytest.raises(ValueError, match=r"frames are int8 \(signed 8-bit\)"):
        call()


def test_label_video_without_a_rig_is_a_clear_type_error(video):
    import vocalgrid as vg
    from vocalgrid.toolkit.tracking import label_video

    for call in (lambda: vg.label_video(video.frames, None), lambda: label_video(video.frames, None)):
        with pytest.raises(
            TypeError, match="rig must be a Rig.*got NoneType"
        ):  # was: AttributeError, 'grid_shape'
            call()


def test_the_reconstruct_header_names_the_labels_file_it_is_given(tmp_path, cli):
    path = _hle_labels(tmp_path / "at2000.json", rate=2000)
    status, _, err = cli("reconstruct", path, "--rig", "hle", "--out", tmp_path / "a", "--no-pictures")
    assert status == 0, err
    header = err.splitlines()[0]
    assert f"(labels: the labels file {path}," in header and "our labeller" not in header
