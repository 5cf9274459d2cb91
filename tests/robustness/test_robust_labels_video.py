"""Labels, rigs and videos that belong together (issue 28): reconstruct triangulates with the rig the labels
were made with (the labeller's LPU correction included) unless told --rig-as-given, and says which; a labels
file (or a reconstruction) of another video is refused in one line; an older file without a fingerprint is
used with a one-line warning.

The videos are synthetic (numpy, no Mitsuba): dots of an LPU turned by 0.7° against the HLE rig stored with
them, on an oscillating plane, so the labeller fits the turn and the true 3-D points are known.
"""

import json
import warnings

import h5py
import numpy as np
import pytest
from robust_helpers import one_line_error, write_rig
from vocalgrid.datasets import Sequence, write_sequence
from vocalgrid.datasets.fingerprint import VideoMismatchError, frames_fingerprint
from vocalgrid.datasets.labels import LABELS_FORMAT_VERSION, read_labels
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.labelling import corrected_rig
from vocalgrid.toolkit.reconstruction.pipeline import triangulate_labels

TURN_RAD = tuple(np.radians([0.3, 0.5, -0.4]))  # 0.71°
N_FRAMES = 8


@pytest.fixture(scope="module")
def turned(tmp_path_factory):
    """A sequence rendered with the LPU turned (the HLE rig stored with it), another video of the same length,
    the labels of the first (``vocalgrid label``) and the true 3-D points of the first."""
    from vocalgrid.cli.main import main

    folder = tmp_path_factory.mktemp("turned")
    rig = hle_rig()
    true_rig = corrected_rig(rig, TURN_RAD)
    video = synthetic_laser_video(true_rig, N_FRAMES, rng=1)
    write_sequence(folder / "turned.h5", Sequence(frames=video.frames, fps=4000.0, rig=rig, gt={}))
    other = synthetic_laser_video(true_rig, N_FRAMES, depth_mm=55.0, rng=2)
    write_sequence(folder / "other.h5", Sequence(frames=other.frames, fps=4000.0, rig=rig, gt={}))
    assert (
        main(
            [
                "label",
                str(folder / "turned.h5"),
                "--out",
                str(folder / "labels.h5"),
                "--json",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    return {
        "folder": folder,
        "sequence": folder / "turned.h5",
        "other": folder / "other.h5",
        "labels": folder / "labels.h5",
        "truth_xyz_mm": triangulate_labels(true_rig, video.beam_uv_px),
    }


def _error_mm(out, truth):
    with h5py.File(out / "surfaces.h5") as f:
        xyz = f["points/beam_xyz_mm"][:]
    return float(np.nanmean(np.linalg.norm(xyz - truth, axis=-1)))


def test_the_labels_file_carries_its_videos_fingerprint_and_the_correction(turned):
    labels = read_labels(turned["labels"])
    with h5py.File(turned["labels"]) as f:
        assert f.attrs["format_version"] == LABELS_FORMAT_VERSION == "1.1.0"
    with h5py.File(turned["sequence"]) as f:
        assert labels.frames_fingerprint == frames_fingerprint(f["frames"])
    assert np.degrees(np.linalg.norm(labels.lpu_correction_rad)) == pytest.approx(0.71, abs=0.05)


def test_reconstruct_runs_the_labeller_and_triangulates_with_its_corrected_rig(turned, cli, tmp_path):
    """The hostile case: `reconstruct S.h5 --rig preset:hle` on a turned-LPU render dropped the correction."""
    out = tmp_path / "o"
    status, stdout, err = cli(
        "reconstruct", turned["sequence"], "--rig", "preset:hle", "--out", out, "--no-pictures"
    )
    assert status == 0, err
    said = [line for line in err.splitlines() if line.startswith("rig: ")]
    assert len(said) == 1 and "preset 'hle'" in said[0] and "LPU turned by 0.7" in said[0], err
    assert _error_mm(out, turned["truth_xyz_mm"]) < 0.05  # the uncorrected rig is off by millimetres
    summary = json.loads((out / "summary.json").read_text())
    assert np.degrees(np.linalg.norm(summary["rig"]["lpu_correction_rad"])) == pytest.approx(0.71, abs=0.05)
    assert (
        "LPU turned by 0.7" in summary["rig"]["source"]
        and summary["provenance"]["rig"] == summary["rig"]["source"]
    )
    with h5py.File(out / "surfaces.h5") as f:
        assert "LPU turned by 0.7" in json.loads(f.attrs["provenance"])["rig"]

    status, _, err = cli(
        "reconstruct",
        turned["sequence"],
        "--rig",
        "preset:hle",
        "--rig-as-given",
        "--out",
        out,
        "--no-pictures",
    )
    assert status == 0, err
    said = [line for line in err.splitlines() if line.startswith("rig: ")]
    assert len(said) == 1 and "not applied" in said[0], err
    assert _error_mm(out, turned["truth_xyz_mm"]) > 1.0
    assert json.loads((out / "summary.json").read_text())["rig"]["lpu_correction_rad"] == [0.0, 0.0, 0.0]


def test_reconstruct_with_a_labels_file_uses_the_rig_stored_with_it(turned, cli, tmp_path):
    status, stdout, err = cli(
        "reconstruct",
        turned["sequence"],
        "--labels",
        turned["labels"],
        "--out",
        tmp_path / "a",
        "--no-pictures",
        "--json",
    )
    assert status == 0, err
    report = json.loads(stdout)
    assert "LPU turned by 0.7" in report["rig"] and str(turned["labels"]) in report["rig"]
    assert _error_mm(tmp_path / "a", turned["truth_xyz_mm"]) < 0.05
    # the labels file on its own, with its rig
    status, stdout, err = cli(
        "reconstruct", turned["labels"], "--out", tmp_path / "b", "--no-pictures", "--json"
    )
    assert status == 0, err
    assert "LPU turned by 0.7" in json.loads(stdout)["rig"]
    assert _error_mm(tmp_path / "b", turned["truth_xyz_mm"]) < 0.05
    # as given: the file's rig without its correction
    status, stdout, err = cli(
        "reconstruct", turned["labels"], "--rig-as-given", "--out", tmp_path / "c", "--no-pictures", "--json"
    )
    assert status == 0, err
    assert "not applied" in json.loads(stdout)["rig"]
    assert _error_mm(tmp_path / "c", turned["truth_xyz_mm"]) > 1.0


def test_labels_made_with_another_rig_than_the_given_one_are_said_so(turned, cli, tmp_path):
    rig = write_rig(
        tmp_path / "moved.json",
        lambda d: d["projector"].update(origin_mm=[v + 0.5 for v in d["projector"]["origin_mm"]]),
    )
    status, stdout, err = cli(
        "reconstruct",
        turned["sequence"],
        "--labels",
        turned["labels"],
        "--rig",
        rig,
        "--out",
        tmp_path / "o",
        "--no-pictures",
        "--json",
    )
    assert status == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and "another rig" in warnings[0] and str(rig) in warnings[0], err
    assert _error_mm(tmp_path / "o", turned["truth_xyz_mm"]) < 0.05  # still the labels' rig


def test_labels_of_another_video_of_the_same_length_are_refused(turned, cli, tmp_path):
    out = tmp_path / "o"
    status, _, err = cli("reconstruct", turned["other"], "--labels", turned["labels"], "--out", out, "--json")
    assert status == 2
    one_line_error(err, str(turned["labels"]), str(turned["other"]), "does not belong", "frames differ")
    assert not (out / "surfaces.h5").exists()


def test_an_older_labels_file_without_a_fingerprint_is_used_with_a_warning(turned, cli, tmp_path):
    old = tmp_path / "old.h5"
    old.write_bytes(turned["labels"].read_bytes())
    with h5py.File(old, "a") as f:
        del f.attrs["frames_fingerprint"]
        f.attrs["format_version"] = "1.0.0"
    assert read_labels(old).frames_fingerprint is None
    status, _, err = cli(
        "reconstruct", turned["sequence"], "--labels", old, "--out", tmp_path / "o", "--no-pictures", "--json"
    )
    assert status == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert (
        len(lines) == 1
        and lines[0].startswith("warning: ")
        and str(old) in lines[0]
        and "cannot check" in lines[0]
    ), err


def test_an_hle_json_of_another_video_is_refused_and_one_without_a_fingerprint_warned_of(
    turned, cli, tmp_path
):
    """`reconstruct seq.h5 --labels LB.json`, LB.json the HLE-layout labels of another video, was taken in
    silence."""
    from vocalgrid.datasets.fingerprint import HLE_FINGERPRINT_KEY

    labels = tmp_path / "labels.json"
    status, _, err = cli("label", turned["sequence"], "--out", labels, "--json", "--workers", 1)
    assert status == 0, err
    document = json.loads(labels.read_text())
    with h5py.File(turned["sequence"]) as f:
        assert document[HLE_FINGERPRINT_KEY] == frames_fingerprint(
            f["frames"]
        )  # an extra key, which HLE readers ignore
    assert list(document)[-1] == "RecordedFrameRateHz"  # (still last)
    status, _, err = cli(
        "reconstruct", turned["other"], "--labels", labels, "--out", tmp_path / "o", "--no-pictures", "--json"
    )
    assert status == 2
    one_line_error(err, str(labels), str(turned["other"]), "does not belong", "frames differ")
    assert not (tmp_path / "o" / "surfaces.h5").exists()
    status, _, err = cli(
        "reconstruct",
        turned["sequence"],
        "--labels",
        labels,
        "--out",
        tmp_path / "a",
        "--no-pictures",
        "--json",
    )
    assert status == 0 and err.strip() == "", err  # its own video: checked, nothing to say
    hle = (
        tmp_path / "hle.json"
    )  # an HLE file: no fingerprint, so the pair cannot be checked, and that is said
    del document[HLE_FINGERPRINT_KEY]
    hle.write_text(json.dumps(document))
    status, _, err = cli(
        "reconstruct", turned["other"], "--labels", hle, "--out", tmp_path / "b", "--no-pictures", "--json"
    )
    assert status == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert (
        len(lines) == 1
        and lines[0].startswith("warning: ")
        and str(hle) in lines[0]
        and "cannot check" in lines[0]
    ), err
    document[HLE_FINGERPRINT_KEY] = [1, 2]
    hle.write_text(json.dumps(document))
    status, _, err = cli(
        "reconstruct", turned["sequence"], "--labels", hle, "--out", tmp_path / "c", "--no-pictures", "--json"
    )
    assert status == 2
    one_line_error(err, str(hle), f"field '{HLE_FINGERPRINT_KEY}'", "not a video fingerprint")


def test_a_damaged_fingerprint_names_the_field(turned, tmp_path):
    from vocalgrid.datasets import FileFormatError

    bad = tmp_path / "bad.h5"
    bad.write_bytes(turned["labels"].read_bytes())
    with h5py.File(bad, "a") as f:
        f.attrs["frames_fingerprint"] = "[1, 2]"
    with pytest.raises(FileFormatError, match="frames_fingerprint"):
        read_labels(bad)


def test_evaluate_refuses_a_reconstruction_of_another_video(turned, cli, tmp_path):
    from vocalgrid.workflows.evaluate_reconstruction import check_video

    out = tmp_path / "o"
    status, _, err = cli(
        "reconstruct",
        turned["sequence"],
        "--labels",
        turned["labels"],
        "--out",
        out,
        "--no-pictures",
        "--json",
    )
    assert status == 0, err
    assert check_video(out / "surfaces.h5", turned["sequence"]) == []
    with pytest.raises(VideoMismatchError):
        check_video(out / "surfaces.h5", turned["other"])
    status, _, err = cli("evaluate", "reconstruction", "--pred", out, "--gt", turned["other"])
    assert status == 2
    one_line_error(err, str(out / "surfaces.h5"), str(turned["other"]), "does not belong")
    with h5py.File(out / "surfaces.h5", "a") as f:  # an older reconstruction: no fingerprint
        record = json.loads(f.attrs["provenance"])
        del record["video_fingerprint"]
        f.attrs["provenance"] = json.dumps(record)
    (warning,) = check_video(out / "surfaces.h5", turned["other"])
    assert "cannot check" in warning


def test_the_python_api_triangulates_with_the_labellers_corrected_rig(turned, tmp_path):
    import vocalgrid as vg

    seq = vg.read_sequence(turned["sequence"])
    labelled = vg.label_video(seq.frames, seq.rig)
    assert any(labelled.lpu_correction_rad)
    truth = turned["truth_xyz_mm"]

    def error(recon):
        return float(np.nanmean(np.linalg.norm(recon.beam_xyz_mm - truth, axis=-1)))

    assert error(vg.reconstruct(labelled, seq.rig, fps=seq.fps)) < 0.05
    assert error(vg.reconstruct(labelled, seq.rig, fps=seq.fps, rig_as_given=True)) > 1.0
    stored = vg.read_labels(turned["labels"])
    assert error(vg.reconstruct(stored, fps=seq.fps)) < 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rig they were made with: no warning
        assert error(vg.reconstruct(stored, seq.rig, fps=seq.fps)) < 0.05
    with pytest.warns(UserWarning, match="another rig"):
        vg.reconstruct(stored, stored.rig, fps=seq.fps)  # the turned rig, not the one the labeller was given
    # labels written from memory keep the correction too
    vg.write_labels(
        tmp_path / "l.h5",
        rig=seq.rig,
        tracks=labelled.tracks,
        segmentation=labelled.segmentation,
        method="ours",
        lpu_correction_rad=labelled.lpu_correction_rad,
    )
    written = vg.read_labels(tmp_path / "l.h5")
    assert written.lpu_correction_rad == pytest.approx(labelled.lpu_correction_rad)
    assert error(vg.reconstruct(written, fps=seq.fps)) < 0.05


def test_load_inputs_read_whole_choose_the_same_rig_and_check_the_video(turned):
    from vocalgrid.workflows.reconstruct import load_inputs

    inputs = load_inputs(turned["sequence"], labels=str(turned["labels"]), rig=None)
    assert any(inputs["lpu_correction_rad"]) and "LPU turned by 0.7" in inputs["rig_source"]
    assert inputs["rig"].grid_shape == (18, 18) and inputs["warnings"] == []
    plain = load_inputs(turned["sequence"], labels=str(turned["labels"]), rig=None, rig_as_given=True)
    assert plain["lpu_correction_rad"] == (0.0, 0.0, 0.0) and "not applied" in plain["rig_source"]
    with pytest.raises(VideoMismatchError, match="does not belong"):
        load_inputs(turned["other"], labels=str(turned["labels"]), rig=None)
