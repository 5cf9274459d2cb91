"""Nothing lost, nothing written where it should not be (issue 28): an output that is one of the command's
inputs (or a folder output that would replace one) is refused in one line (exit 2) with nothing written; a
rerun never removes the previous results before its new ones are complete; no file is written or removed
outside --out, whether through a spec name or a symbolic link inside --out."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from robust_helpers import make_sequence, one_line_error, write_rig
from test_robust_reconstruct import _labels_json
from test_robust_simulate import snapshot, tiny_spec
from vocalgrid.datasets import write_hle_pair
from vocalgrid.datasets._files import (
    TEMP_PREFIX,
    OutputPathError,
    StagedFolder,
    refuse_input_as_output,
    refuse_links_out_of,
)
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.workflows import reconstruct as reconstruct_workflow

sys.path.insert(0, str(Path(__file__).parents[1] / "datasets"))
from hle_synth import write_hle_dataset  # noqa: E402

BOARD = ("--board", "checkerboard", "--squares", "8x6", "--square-mm", "1")


def _image(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((32, 48), 128, np.uint8))
    return path


def _hle_pair(folder: Path) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    camera, laser = folder / "camera_calibration.json", folder / "laser_calibration.json"
    write_hle_pair(hle_rig(), camera, laser)
    return camera, laser


def _no_staging(*folders: Path) -> None:
    for folder in folders:
        assert not list(folder.rglob(f"{TEMP_PREFIX}*")), folder


# --------------------------------------------------------------------------------- an output that is an input


@pytest.mark.parametrize("spelling", ["same", "dotted", "through a link"])
def test_label_out_that_is_the_input_sequence_is_refused(tmp_path, cli, monkeypatch, spelling):
    monkeypatch.chdir(tmp_path)
    sequence = make_sequence(Path("io") / "in.h5", truth=True)
    before = sequence.read_bytes()
    os.symlink("io", "link")
    source, out = {"same": ("io/in.h5", "io/in.h5"), "dotted": ("io/in.h5", "./io/../io/in.h5"),
                   "through a link": ("link/in.h5", "io/in.h5")}[spelling]
    status, stdout, err = cli("label", source, "--out", out)
    assert status == 2 and stdout == ""
    one_line_error(
        err,
        "vocalgrid label: error: ",
        out.removeprefix("./"),
        "is the input sequence",
        "choose another --out",
        "nothing was written",
    )
    assert sequence.read_bytes() == before
    _no_staging(tmp_path)


def test_label_out_that_is_a_calibration_file_is_refused(tmp_path, cli):
    sequence = make_sequence(tmp_path / "in.h5")
    camera, laser = _hle_pair(tmp_path / "calib")
    before = camera.read_bytes()
    status, _, err = cli("label", sequence, "--camera", camera, "--laser", laser, "--out", camera)
    assert status == 2
    one_line_error(err, str(camera), "is the --camera file")
    assert camera.read_bytes() == before


def test_label_library_call_refuses_its_input_too(tmp_path):
    from vocalgrid.workflows.label import label_file

    sequence = make_sequence(tmp_path / "in.h5")
    before = sequence.read_bytes()
    with pytest.raises(OutputPathError, match="is the input sequence"):
        label_file(sequence, tmp_path / "." / "in.h5")
    assert sequence.read_bytes() == before


def test_calibrate_camera_out_or_report_that_is_an_input_image(tmp_path, cli):
    images = [_image(tmp_path / "calib" / "camera" / f"cam-{k:03d}.png") for k in range(2)]
    before = images[0].read_bytes()
    status, _, err = cli("calibrate", "camera", *images, *BOARD, "--out", images[0])
    assert status == 2
    one_line_error(err, str(images[0]), "is an input image")
    report_image = _image(tmp_path / "report" / "camera.png")  # the report writes camera.png
    status, _, err = cli(
        "calibrate",
        "camera",
        *images,
        report_image,
        *BOARD,
        "--out",
        tmp_path / "cam.json",
        "--report",
        tmp_path / "report",
    )
    assert status == 2
    one_line_error(err, str(report_image), "is an input image", "--report")
    assert images[0].read_bytes() == before and report_image.is_file()
    assert not (tmp_path / "cam.json").exists()


def test_calibrate_laser_outputs_that_are_inputs(tmp_path, cli):
    views = tmp_path / "views"
    view = _image(views / "view-000.png")
    camera, _ = _hle_pair(tmp_path / "hle")
    before = camera.read_bytes()
    base = ("calibrate", "laser", views, "--camera", camera, *BOARD, "--grid", "18x18")
    status, _, err = cli(*base, "--out", view)
    assert status == 2
    one_line_error(err, str(view), "is an input laser view")
    status, _, err = cli(
        *base, "--out", tmp_path / "rig.json", "--hle", tmp_path / "hle"
    )  # would replace the camera file
    assert status == 2
    one_line_error(err, str(camera), "is the --camera file", "--hle")
    status, _, err = cli(
        *base, "--out", tmp_path / "rig.json", "--report", views
    )  # laser.png would become a view
    assert status == 2
    one_line_error(err, str(views), "is the folder of input laser views")
    assert camera.read_bytes() == before and sorted(p.name for p in views.iterdir()) == ["view-000.png"]
    assert not (tmp_path / "rig.json").exists()


def test_calibrate_rig_outputs_that_are_inputs(tmp_path, cli):
    views = tmp_path / "views"
    _image(views / "view-000.png")
    camera_view = _image(tmp_path / "camera" / "cam-000.png")
    base = (
        "calibrate",
        "rig",
        "--camera-views",
        tmp_path / "camera",
        "--laser-views",
        views,
        *BOARD,
        "--grid",
        "18x18",
    )
    status, _, err = cli(*base, "--out", camera_view)
    assert status == 2
    one_line_error(err, str(camera_view), "is an input intrinsics view")
    status, _, err = cli(
        *base, "--out", tmp_path / "rig.json", "--report", views
    )  # laser.png would become a view
    assert status == 2
    one_line_error(err, str(views), "is the folder of input laser views")
    status, _, err = cli(
        *base, "--out", tmp_path / "rig.json", "--report", tmp_path / "camera"
    )  # camera.png would become a view
    assert status == 2
    one_line_error(err, str(tmp_path / "camera"), "is the folder of input intrinsics views")
    assert sorted(p.name for p in views.iterdir()) == ["view-000.png"] and sorted(
        p.name for p in (tmp_path / "camera").iterdir()
    ) == ["cam-000.png"]
    assert not (tmp_path / "rig.json").exists()


def test_calibrate_simulate_out_that_holds_the_spec(tmp_path, cli):
    out = tmp_path / "sim"
    out.mkdir()
    spec = out / "truth.json"  # a TOML file that happens to bear the name of what the simulation writes
    spec.write_text('laser_views = 1\ncamera_views = 1\n')
    status, _, err = cli("calibrate", "simulate", spec, "--out", out)
    assert status == 2
    one_line_error(err, str(spec), "is the calibration spec")
    assert spec.read_text() == "laser_views = 1\ncamera_views = 1\n" and sorted(
        p.name for p in out.iterdir()
    ) == ["truth.json"]


@pytest.mark.parametrize("to", ["rig", "hle"])
def test_rig_convert_out_that_is_its_input(tmp_path, cli, to):
    camera, laser = _hle_pair(tmp_path / "calib")
    before = camera.read_bytes(), laser.read_bytes()
    out = camera if to == "rig" else camera.parent
    status, stdout, err = cli(
        "rig", "convert", "--camera", camera, "--laser", laser, "--to", to, "--out", out
    )
    assert status == 2 and stdout == ""
    one_line_error(err, str(camera), "is the --camera file")
    assert (camera.read_bytes(), laser.read_bytes()) == before
    rig = write_rig(tmp_path / "rig.json")
    status, _, err = cli("rig", "show", "--rig", rig, "--plot", rig)
    assert status == 2
    one_line_error(err, str(rig), "is the --rig file", "--plot")


def test_segment_mask_that_would_replace_an_input_image(tmp_path, cli):
    out = tmp_path / "masks"
    other = _image(out / "a_seg.png")  # an input image that lies where a's mask goes
    before = other.read_bytes()
    status, _, err = cli("segment", _image(tmp_path / "src" / "a.png"), other, "--out", out)
    assert status == 2
    one_line_error(err, str(other), "is an input image")
    assert other.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["a_seg.png"]


@pytest.mark.parametrize("kind", ["hle", "bagls"])
def test_export_out_that_is_the_input_sequence(tmp_path, cli, kind):
    sequence = make_sequence(tmp_path / "clip.h5", truth=True)
    before = sequence.read_bytes()
    status, _, err = cli("export", kind, sequence, "--out", sequence)
    assert status == 2
    one_line_error(err, str(sequence), "is an input sequence")
    assert sequence.read_bytes() == before


def test_dataset_preview_out_that_is_the_input_sequence(tmp_path, cli):
    sequence = make_sequence(tmp_path / "clip.h5", truth=True)
    before = sequence.read_bytes()
    status, _, err = cli("dataset", "preview", sequence, "--out", tmp_path / "." / "clip.h5")
    assert status == 2
    one_line_error(err, "is the input sequence")
    assert sequence.read_bytes() == before


def test_evaluate_outputs_that_are_inputs(tmp_path, cli):
    data = tmp_path / "data"
    make_sequence(data / "bench-000.h5", truth=True)
    status, _, err = cli("evaluate", "labelling", "--benchmark", "bench", "--data", data, "--out", data)
    assert status == 2
    one_line_error(err, str(data), "is the --data folder")
    frame = _image(tmp_path / "real" / "frame.png")
    before = frame.read_bytes()
    status, _, err = cli("evaluate", "realism", tmp_path / "real", "--picture", frame)
    assert status == 2
    one_line_error(err, str(frame), "is an input file", "--picture")
    assert frame.read_bytes() == before


def test_dataset_convert_hle_out_that_is_the_dataset_or_its_calibration(tmp_path, cli):
    root = tmp_path / "hle"
    write_hle_dataset(root, {"TT": {"frames": 2}})
    before = snapshot(root)
    status, _, err = cli("dataset", "convert-hle", root, "--out", root)
    assert status == 2
    one_line_error(err, str(root), "is the HLE dataset folder")
    status, _, err = cli("dataset", "convert-hle", root, "--out", root / "camera_calibration.json")
    assert status == 2
    one_line_error(err, "camera_calibration.json", "is the camera calibration")
    assert snapshot(root) == before


def test_simulate_out_that_is_the_spec(tmp_path, cli):
    spec = tiny_spec(tmp_path / "spec.toml", "preset:hle")
    before = spec.read_bytes()
    status, _, err = cli("simulate", spec, "--out", tmp_path / "." / "spec.toml")
    assert status == 2
    one_line_error(err, "spec.toml", "is the benchmark spec")
    assert spec.read_bytes() == before


def test_reconstruct_out_that_holds_or_is_an_input(tmp_path, cli):
    out = tmp_path / "rec"
    out.mkdir()
    labels = _labels_json(out / "summary.json")  # HLE labels where the reconstruction writes its summary
    before = labels.read_bytes()
    status, _, err = cli("reconstruct", labels, "--rig", "hle", "--out", out, "--no-pictures")
    assert status == 2
    one_line_error(err, str(labels), "is the input", "--out")
    assert labels.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["summary.json"]
    frames = tmp_path / "frames"  # a PNG-folder video: renders written there would become frames
    _image(frames / "00000.png")
    status, _, err = cli("reconstruct", frames, "--rig", "hle", "--out", frames)
    assert status == 2
    one_line_error(err, str(frames), "is the input")
    assert sorted(p.name for p in frames.iterdir()) == ["00000.png"]


def test_the_helper_compares_files_not_spellings(tmp_path):
    original = tmp_path / "a.h5"
    original.write_bytes(b"x")
    os.link(original, tmp_path / "hard.h5")
    with pytest.raises(OutputPathError, match=r"hard\.h5: is the input \(.*a\.h5\)"):
        refuse_input_as_output(tmp_path / "hard.h5", [("the input", original)])
    refuse_input_as_output(
        tmp_path / "b.h5", [("the input", original), ("nothing", None)]
    )  # another file: fine
    refuse_input_as_output(
        tmp_path, [("the input", original)], writes=("*.json", "sub/*.h5")
    )  # nothing written over it
    with pytest.raises(OutputPathError, match="would replace it"):
        refuse_input_as_output(tmp_path, [("the input", original)], writes=("[a-c].h5",))


# --------------------------------------------------- a rerun keeps the old results until the new are complete


def test_ctrl_c_during_a_reconstruct_rerun_keeps_every_previous_result(tmp_path, cli, monkeypatch):
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "rec"
    status, _, err = cli(
        "reconstruct", labels, "--rig", "hle", "--out", out, "--meshes", "obj", "--render", "2"
    )
    assert status == 0, err
    before = snapshot(out)
    assert {
        "surfaces.h5",
        "measurements.csv",
        "summary.json",
        "render_00002.png",
        "cycle.gif",
        "measurements.png",
    } <= set(before)
    assert any(name.startswith("meshes/") for name in before)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(reconstruct_workflow, "reconstruct_labels", interrupted)
    status, _, err = cli("reconstruct", labels, "--rig", "hle", "--out", out, "--no-pictures")
    assert status == 130 and "interrupted" in err
    assert snapshot(out) == before  # every file of the previous run, unchanged
    _no_staging(out)


def test_a_failed_write_during_a_rerun_keeps_the_previous_results(tmp_path, monkeypatch):
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "rec"
    reconstruct_workflow.reconstruct(labels, out, rig=hle_rig(), pictures=False)
    before = snapshot(out)

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(
        reconstruct_workflow, "write_measurements_csv", disk_full
    )  # surfaces.h5 is already staged then
    with pytest.raises(OSError):
        reconstruct_workflow.reconstruct(labels, out, rig=hle_rig(), pictures=False)
    assert snapshot(out) == before
    _no_staging(out)


def test_staged_folder_moves_everything_in_or_nothing(tmp_path):
    (tmp_path / "old.txt").write_text("old")
    staged = StagedFolder(tmp_path)
    (staged.path / "sub").mkdir()
    (staged.path / "sub" / "new.txt").write_text("new")
    (staged.path / "old.txt").write_text("newer")
    assert not (tmp_path / "sub").exists()  # nothing in place before the commit
    assert staged.commit() == [tmp_path / "old.txt", tmp_path / "sub" / "new.txt"]
    assert (tmp_path / "old.txt").read_text() == "newer" and (
        tmp_path / "sub" / "new.txt"
    ).read_text() == "new"
    other = StagedFolder(tmp_path)
    (other.path / "old.txt").write_text("never")
    other.discard()
    assert (tmp_path / "old.txt").read_text() == "newer"
    _no_staging(tmp_path)


# ------------------------------------------------------------------- nothing written or removed outside --out


def _user_meshes(tmp_path: Path) -> tuple[Path, dict]:
    elsewhere = tmp_path / "my-meshes"
    elsewhere.mkdir()
    for name in ("00000.obj", "00001.ply", "scan.obj"):
        (elsewhere / name).write_text(f"user's {name}")
    return elsewhere, snapshot(elsewhere)


@pytest.mark.parametrize("meshes", [None, "obj"])
def test_reconstruct_refuses_a_meshes_link_out_of_its_folder(tmp_path, cli, meshes):
    labels = _labels_json(tmp_path / "l.json")
    elsewhere, before = _user_meshes(tmp_path)
    out = tmp_path / "rec"
    out.mkdir()
    os.symlink(elsewhere, out / "meshes")
    status, stdout, err = cli(
        "reconstruct",
        labels,
        "--rig",
        "hle",
        "--out",
        out,
        "--no-pictures",
        *(("--meshes", meshes) if meshes else ()),
    )
    assert status == 2 and stdout == ""
    one_line_error(err, str(out / "meshes"), "symbolic link", str(elsewhere), "outside --out")
    assert snapshot(elsewhere) == before  # nothing deleted, nothing new
    assert sorted(p.name for p in out.iterdir()) == ["meshes"]
    with pytest.raises(OutputPathError, match="symbolic link"):
        reconstruct_workflow.remove_previous_outputs(out)
    assert snapshot(elsewhere) == before


def test_a_link_that_stays_inside_the_folder_is_fine(tmp_path):
    (tmp_path / "real-meshes").mkdir()
    os.symlink("real-meshes", tmp_path / "meshes")
    refuse_links_out_of(tmp_path, ("meshes", "missing"))
    os.symlink(tmp_path.parent, tmp_path / "up")
    with pytest.raises(OutputPathError, match="outside --out"):
        refuse_links_out_of(tmp_path, ("up",))


def test_export_hle_refuses_a_frames_folder_link_out_of_its_folder(tmp_path, cli):
    sequence = make_sequence(tmp_path / "clip.h5", truth=True)
    elsewhere, before = _user_meshes(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(elsewhere, out / "clip")
    status, _, err = cli("export", "hle", sequence, "--out", out)
    assert status == 2
    one_line_error(err, str(out / "clip"), "symbolic link", "outside --out")
    assert snapshot(elsewhere) == before and sorted(p.name for p in out.iterdir()) == ["clip"]


def test_calibrate_simulate_refuses_a_views_link_out_of_its_folder(tmp_path, cli):
    elsewhere, before = _user_meshes(tmp_path)
    out = tmp_path / "sim"
    out.mkdir()
    os.symlink(elsewhere, out / "views")
    status, _, err = cli(
        "calibrate",
        "simulate",
        "preset:calib-hle-small",
        "--out",
        out,
        "--laser-views",
        "1",
        "--camera-views",
        "1",
    )
    assert status == 2
    one_line_error(err, str(out / "views"), "symbolic link", "outside --out")
    assert snapshot(elsewhere) == before and sorted(p.name for p in out.iterdir()) == ["views"]


def test_demo_refuses_a_reconstruction_link_out_of_its_folder(tmp_path, cli):
    elsewhere, before = _user_meshes(tmp_path)
    out = tmp_path / "demo"
    out.mkdir()
    os.symlink(elsewhere, out / "reconstruction")
    status, _, err = cli("demo", "--out", out, "--frames", "20")
    assert status == 2
    one_line_error(err, str(out / "reconstruction"), "symbolic link", "outside --out")
    assert snapshot(elsewhere) == before and sorted(p.name for p in out.iterdir()) == ["reconstruction"]


def test_a_link_to_a_file_outside_is_replaced_not_written_through(tmp_path, cli):
    """A writer that replaces an entry replaces the link itself: the file it pointed to is untouched."""
    outside = tmp_path / "precious.png"
    outside.write_bytes(b"keep me")
    out = tmp_path / "masks"
    out.mkdir()
    os.symlink(outside, out / "a_seg.png")
    status, _, err = cli("segment", _image(tmp_path / "src" / "a.png"), "--out", out)
    assert status == 0, err
    assert outside.read_bytes() == b"keep me"
    assert not (out / "a_seg.png").is_symlink() and cv2.imread(str(out / "a_seg.png")) is not None


@pytest.mark.parametrize("name", ["../escape", "/tmp/vocalgrid-escape", "sub/dir", ".hidden"])
def test_a_spec_name_that_would_leave_out_is_refused(tmp_path, cli, name):
    spec = tiny_spec(tmp_path / "spec.toml", "preset:hle", name=name)
    out = tmp_path / "deep" / "out"
    before = snapshot(tmp_path)
    status, stdout, err = cli("simulate", spec, "--out", out)
    assert status == 2 and stdout == ""
    one_line_error(err, str(spec), "field 'name'", "plain file name", repr(name))
    assert snapshot(tmp_path) == before and not out.exists()
    assert not Path("/tmp/vocalgrid-escape-000.h5").exists()


# --------------------------------------------------------------- files read beside the input (QA of issue 28)


@pytest.fixture
def hle_subject(tmp_path):
    """An HLE-layout dataset: root/CF/CF.avi + CF.json (the labels its frame rate is read from), root's
    calibration pair."""
    root = tmp_path / "hv"
    write_hle_dataset(root, {"CF": {"frames": 2}})
    return root


@pytest.mark.parametrize("target", ["CF/CF.json", "camera_calibration.json", "laser_calibration.json"])
def test_label_out_over_a_file_it_reads_beside_the_video_is_refused(hle_subject, cli, target):
    """`label hv/CF/CF.avi --out hv/CF/CF.json` overwrote the HLE labels its frame rate came from, and --out
    hv/camera_calibration.json the calibration it found (an explicit --camera was refused already)."""
    before = snapshot(hle_subject)
    status, stdout, err = cli(
        "label", hle_subject / "CF" / "CF.avi", "--out", hle_subject / target, "--workers", 1
    )
    assert status == 2 and stdout == ""
    what = (
        "is the HLE labels file beside CF.avi"
        if target.endswith("CF.json")
        else "calibration found beside CF.avi"
    )
    one_line_error(err, str(hle_subject / target), what, "choose another --out", "nothing was written")
    assert snapshot(hle_subject) == before
    with pytest.raises(OutputPathError, match="beside CF.avi"):  # the library call too
        from vocalgrid.workflows.label import label_file

        label_file(hle_subject / "CF" / "CF.avi", hle_subject / target)
    assert snapshot(hle_subject) == before


def test_label_with_a_given_rig_may_write_where_the_unused_calibration_lies(hle_subject, cli, tmp_path):
    # (the pair beside the video is not read when a rig is given: only the sidecar is still an input)
    from vocalgrid.datasets.hle_dataset import files_read_beside

    video = hle_subject / "CF" / "CF.avi"
    assert [path.name for _, path in files_read_beside(video, rig_given=True)] == ["CF.json"]
    assert [path.name for _, path in files_read_beside(video)] == [
        "CF.json",
        "camera_calibration.json",
        "laser_calibration.json",
    ]
    assert files_read_beside(tmp_path / "x.h5") == []


def test_reconstruct_out_over_the_labels_json_beside_its_video_is_refused(hle_subject, cli, tmp_path):
    """A video whose HLE labels (read for the frame rate) bear the name of the summary reconstruct writes."""
    folder = tmp_path / "v"
    folder.mkdir()
    (folder / "summary.avi").write_bytes((hle_subject / "CF" / "CF.avi").read_bytes())
    (folder / "summary.json").write_bytes((hle_subject / "CF" / "CF.json").read_bytes())
    before = snapshot(folder)
    status, _, err = cli(
        "reconstruct", folder / "summary.avi", "--rig", "hle", "--out", folder, "--no-pictures"
    )
    assert status == 2
    one_line_error(
        err, str(folder / "summary.json"), "is the HLE labels file beside summary.avi", "would replace it"
    )
    assert snapshot(folder) == before


# ------------------------------------------------------------------ only an earlier run's outputs are removed


def test_reconstruct_never_removes_a_users_files_that_match_its_names(tmp_path, cli):
    """The cleanup globs (render_*.png, meshes/[0-9]*.ply) took the user's files, even on a first run."""
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "rec"
    (out / "meshes").mkdir(parents=True)
    users = {
        "render_final_for_paper.png": b"figure 3",
        "meshes/2019_patient_scan.ply": b"scan",
        "meshes/00042.obj": b"mine",
    }
    for name, data in users.items():
        (out / name).write_bytes(data)
    status, _, err = cli(
        "reconstruct", labels, "--rig", "hle", "--out", out, "--meshes", "ply", "--render", "1"
    )
    assert status == 0, err
    assert all(
        (out / name).read_bytes() == data for name, data in users.items()
    )  # the first run: nothing removed
    first = {name for name in snapshot(out) if name not in users}
    assert {
        "render_00001.png",
        "cycle.gif",
        "meshes/00000.ply",
        reconstruct_workflow.OUTPUTS_MANIFEST,
    } <= first
    (out / "cycle.gif").write_bytes(b"edited since")  # changed by the user after the run: theirs now
    status, _, err = cli("reconstruct", labels, "--rig", "hle", "--out", out, "--no-pictures")
    assert status == 0, err
    assert all((out / name).read_bytes() == data for name, data in users.items())
    assert (out / "cycle.gif").read_bytes() == b"edited since"
    assert (
        not (out / "render_00001.png").exists() and not (out / "meshes" / "00000.ply").exists()
    )  # the first run's own


def test_a_manifest_names_nothing_outside_the_outputs(tmp_path):
    out = tmp_path / "rec"
    out.mkdir()
    (tmp_path / "outside.h5").write_bytes(b"keep")
    (out / "notes.txt").write_bytes(b"keep")
    (out / "surfaces.h5").write_bytes(b"ours")
    (out / "render_00001.png").write_bytes(b"named like ours, listed by no run")
    stamp = lambda p: {"size": p.stat().st_size, "mtime_ns": p.stat().st_mtime_ns}  # noqa: E731
    listed = {
        "../outside.h5": stamp(tmp_path / "outside.h5"),
        "notes.txt": stamp(out / "notes.txt"),
        "surfaces.h5": stamp(out / "surfaces.h5"),
        str(tmp_path / "outside.h5"): stamp(tmp_path / "outside.h5"),
    }
    (out / reconstruct_workflow.OUTPUTS_MANIFEST).write_text(__import__("json").dumps({"files": listed}))
    assert reconstruct_workflow.remove_previous_outputs(out) == [out / "surfaces.h5"]
    assert (tmp_path / "outside.h5").read_bytes() == b"keep" and (out / "notes.txt").read_bytes() == b"keep"
    (out / reconstruct_workflow.OUTPUTS_MANIFEST).write_text("[[[")  # unreadable: nothing removed
    assert reconstruct_workflow.remove_previous_outputs(out) == []
    assert (out / "render_00001.png").is_file()


# ------------------------------------------------------------ every target checked before anything is written


def test_reconstruct_with_a_folder_where_a_result_goes_writes_nothing(tmp_path, cli):
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "rec"
    (out / "surfaces.h5").mkdir(parents=True)
    status, _, err = cli("reconstruct", labels, "--rig", "hle", "--out", out)
    assert status == 2
    one_line_error(err, str(out / "surfaces.h5"), "is a folder", "nothing was written")
    assert snapshot(out) == {} and sorted(p.name for p in out.iterdir()) == ["surfaces.h5"]
    _no_staging(out)


def test_staged_folder_checks_every_target_before_moving_the_first(tmp_path):
    (tmp_path / "meshes").write_text("a file where the meshes folder goes")
    (tmp_path / "render_00001.png").mkdir()
    for blocked in ("meshes/00000.ply", "render_00001.png"):
        staged = StagedFolder(tmp_path)
        for name in ("a.txt", blocked, "z.txt"):
            (staged.path / name).parent.mkdir(parents=True, exist_ok=True)
            (staged.path / name).write_text("new")
        with pytest.raises(OutputPathError, match="nothing was written"):
            staged.commit()
        staged.discard()
        assert not (tmp_path / "a.txt").exists() and not (tmp_path / "z.txt").exists()
    _no_staging(tmp_path)


# ---------------------------------------------------------- exports: replaced whole, never mixed, never twice


def test_export_hle_replaces_an_earlier_exports_frames_folder_as_a_whole(tmp_path, cli):
    from vocalgrid.datasets.video import open_video

    longer = make_sequence(tmp_path / "a" / "x.h5", truth=True, n_frames=5)
    shorter = make_sequence(tmp_path / "b" / "x.h5", truth=True, n_frames=3)
    out = tmp_path / "out"
    assert cli("export", "hle", longer, "--out", out)[0] == 0
    status, _, err = cli("export", "hle", shorter, "--out", out)
    assert status == 0, err
    assert sorted(p.name for p in (out / "x").iterdir()) == [
        "00000.png",
        "00001.png",
        "00002.png",
    ]  # no stale 00003, 00004
    assert len(open_video(out / "x").frames) == 3
    _no_staging(out)
    (out / "x" / "notes.txt").write_text("mine")  # not a frame: replacing the folder would lose it
    before = snapshot(out)
    status, _, err = cli("export", "hle", longer, "--out", out)
    assert status == 2
    one_line_error(
        err, str(out / "x"), "not frames of an earlier export", "'notes.txt'", "nothing was written"
    )
    assert snapshot(out) == before


def test_export_hle_of_two_inputs_of_one_name_is_refused(tmp_path, cli):
    a = make_sequence(tmp_path / "a" / "x.h5", truth=True)
    b = make_sequence(tmp_path / "b" / "x.h5", truth=True)
    for video in ("png", "avi"):
        status, stdout, err = cli("export", "hle", a, b, "--out", tmp_path / "out", "--video", video)
        assert status == 2 and stdout == ""
        one_line_error(err, "two inputs would write the same x.json", str(a), str(b), "nothing was written")
        assert not (tmp_path / "out").exists()


def test_export_bagls_over_an_earlier_export_needs_overwrite(tmp_path, cli):
    first = make_sequence(tmp_path / "a.h5", truth=True)
    second = make_sequence(tmp_path / "b.h5", truth=True, n_frames=3)
    out = tmp_path / "eb"
    assert cli("export", "bagls", first, "--out", out)[0] == 0
    before = snapshot(out)
    status, _, err = cli("export", "bagls", second, "--out", out)
    assert status == 2
    one_line_error(
        err, str(out), "6 of the 9 files", "0.png", "--overwrite", "--start", "nothing was written"
    )
    assert snapshot(out) == before
    assert cli("export", "bagls", second, "--out", out, "--start", 2)[0] == 0  # after them: nothing replaced
    assert all(snapshot(out)[name] == data for name, data in before.items())
    status, _, err = cli("export", "bagls", second, "--out", out, "--overwrite")
    assert status == 0, err
    assert sorted(snapshot(out)) == sorted(
        f"{n}{end}" for n in range(5) for end in (".png", "_seg.png", ".meta")
    )
