"""Output paths that cannot be written, and temporaries: refused up front in one line (exit 2) with nothing
lost; temporaries never carry a data suffix where a reader looks, and a killed writer's are cleaned up."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from robust_helpers import make_sequence, one_line_error
from test_robust_inputs import _labels
from vocalgrid.datasets import SequenceWriter, _files, atomic_path, atomic_write
from vocalgrid.datasets._files import (
    TEMP_PREFIX,
    OutputPathError,
    check_output_file,
    check_output_folder,
    remove_stale_temporaries,
)
from vocalgrid.datasets.labels import write_labels
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.workflows.pictures import write_png

# ---------------------------------------------------------------------------- 3: --out that cannot be written


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "precious.txt"
    path.write_text("keep me")
    return path


def test_rig_convert_out_that_is_a_folder_or_under_a_file(tmp_path, cli, a_file):
    folder = tmp_path / "folder.json"
    folder.mkdir()
    status, out, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", folder)
    assert status == 2 and out == ""
    one_line_error(err, str(folder), "is a folder")
    assert folder.is_dir() and not any(folder.iterdir())
    status, out, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", a_file / "rig.json")
    assert status == 2
    one_line_error(err, str(a_file), "is a file, not a folder")
    assert a_file.read_text() == "keep me"


def test_rig_convert_to_hle_refuses_an_existing_file_and_leaves_it(cli, a_file):
    status, _out, err = cli("rig", "convert", "--rig", "hle", "--to", "hle", "--out", a_file)
    assert status == 2
    one_line_error(err, str(a_file), "is a file, not a folder")
    assert a_file.read_text() == "keep me"


@pytest.mark.parametrize("kind", ["hle", "bagls"])
def test_export_out_that_is_a_file_or_under_a_file(tmp_path, cli, a_file, kind):
    sequence = make_sequence(tmp_path / "clip.h5", truth=True)
    for out in (a_file, a_file / "sub"):
        status, stdout, err = cli("export", kind, sequence, "--out", out)
        assert status == 2 and stdout == ""
        one_line_error(err, str(a_file), "is a file")
        assert a_file.read_text() == "keep me"
    status, stdout, err = cli("export", kind, sequence, "--out", tmp_path / "ok")
    assert status == 0 and err == ""
    assert not list((tmp_path / "ok").glob(f"{TEMP_PREFIX}*"))


def _read_only(folder: Path, monkeypatch) -> None:
    """Make ``folder`` read-only; as root (who may write anyway) also make the writability check say so."""
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:
        real_access = os.access
        monkeypatch.setattr(
            _files.os, "access", lambda p, mode: False if Path(p) == folder else real_access(p, mode)
        )


def test_out_in_a_read_only_folder_is_refused_before_any_work(tmp_path, cli, monkeypatch):
    folder = tmp_path / "read-only"
    _read_only(folder, monkeypatch)
    try:
        status, _, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", folder / "rig.json")
        assert status == 2
        one_line_error(err, str(folder), "not writable")
        sequence = make_sequence(tmp_path / "clip.h5", truth=True)
        status, _out, err = cli("export", "bagls", sequence, "--out", folder)
        assert status == 2
        one_line_error(err, str(folder), "not writable")
        with pytest.raises(OutputPathError, match="not writable"):
            write_labels(
                folder / "labels.h5",
                rig=hle_rig(),
                tracks=_labels(hle_rig())[0],
                segmentation=_labels(hle_rig())[1],
                method="ours",
            )
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


def test_label_outputs_that_cannot_be_written_are_refused_and_nothing_is_lost(tmp_path, a_file):
    rig = hle_rig()
    tracks, segmentation = _labels(rig)
    folder = tmp_path / "labels.h5"
    folder.mkdir()
    (folder / "inside").write_text("x")
    with pytest.raises(OutputPathError, match="is a folder"):
        write_labels(folder, rig=rig, tracks=tracks, segmentation=segmentation, method="ours")
    assert (folder / "inside").read_text() == "x"
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        write_labels(a_file / "labels.h5", rig=rig, tracks=tracks, segmentation=segmentation, method="ours")
    assert a_file.read_text() == "keep me"
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        SequenceWriter(a_file / "x" / "clip.h5", rig=rig, n_frames=1, fps=4000.0)


def test_os_errors_during_a_write_are_one_line_with_the_path(tmp_path, cli, monkeypatch):
    """A failure while writing: a path problem exits 2, a runtime one (disk full) exits 1; the old file
    stays."""
    out = tmp_path / "rig.json"
    out.write_text("old")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(out))

    monkeypatch.setattr(_files.os, "fsync", full)
    status, _, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", out)
    assert status == 1
    one_line_error(err, str(out), "no space left")
    assert out.read_text() == "old" and not list(tmp_path.glob(f"{TEMP_PREFIX}*"))

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(out))

    monkeypatch.setattr(_files.os, "fsync", denied)
    status, _stdout, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", out)
    assert status == 2
    one_line_error(err, str(out), "permission denied")
    assert out.read_text() == "old"


def test_a_read_only_file_system_is_a_path_problem_with_advice(tmp_path, cli, monkeypatch):
    """`segment … --out` on a read-only file system exited 1 with the bare "Read-only file system"."""
    import cv2

    image = tmp_path / "src" / "a.png"
    image.parent.mkdir()
    assert cv2.imwrite(str(image), np.full((32, 48), 128, np.uint8))
    real_mkdir = Path.mkdir

    def read_only_mkdir(self, *args, **kwargs):
        if self.name == "masks":
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", read_only_mkdir)
    status, stdout, err = cli("segment", image, "--out", tmp_path / "masks")
    assert status == 2 and stdout == ""
    one_line_error(err, str(tmp_path / "masks"), "read-only file system", "choose a folder")
    monkeypatch.setattr(Path, "mkdir", real_mkdir)
    out = tmp_path / "rig.json"

    def read_only(*args, **kwargs):  # a write that fails on the way (the folder's own check passed)
        raise OSError(errno.EROFS, "Read-only file system", str(out))

    monkeypatch.setattr(_files.os, "fsync", read_only)
    status, _, err = cli("rig", "convert", "--rig", "hle", "--to", "rig", "--out", out)
    assert status == 2
    one_line_error(err, str(out), "read-only file system")
    monkeypatch.undo()
    monkeypatch.setattr(
        _files.os, "access", lambda *args, **kwargs: False
    )  # an existing folder there: not writable
    monkeypatch.setattr(_files, "_read_only", lambda folder: True)
    with pytest.raises(OutputPathError, match="not writable .read-only file system"):
        check_output_folder(tmp_path / "src")


def test_output_checks_accept_what_is_fine(tmp_path, a_file):
    assert check_output_file(a_file) == a_file  # an existing file is replaced atomically on success
    assert check_output_file(tmp_path / "new" / "deeper" / "x.h5").parent.is_dir()
    assert check_output_folder(tmp_path / "made").is_dir()
    assert check_output_folder(tmp_path / "made").is_dir()


# ------------------------------------------------------------------------------- 4: pictures without a format


@pytest.mark.parametrize("name", ["preview", "preview.xyz"])
def test_dataset_preview_out_without_a_picture_suffix(tmp_path, cli, name):
    sequence = make_sequence(tmp_path / "clip.h5", truth=True)
    out = tmp_path / name
    status, stdout, err = cli("dataset", "preview", sequence, "--out", out)
    assert status == 2 and stdout == ""
    one_line_error(err, str(out), ".png")
    assert not out.exists() and not list(tmp_path.glob(f"{TEMP_PREFIX}*"))
    status, stdout, err = cli("dataset", "preview", sequence, "--out", tmp_path / "ok.png")
    assert status == 0 and (tmp_path / "ok.png").is_file()


def test_rig_show_plot_without_a_suffix(tmp_path, cli):
    status, _stdout, err = cli("rig", "show", "--rig", "hle", "--plot", tmp_path / "grid")
    assert status == 2
    one_line_error(err, str(tmp_path / "grid"), "suffix")
    with pytest.raises(OutputPathError, match="suffix"):
        write_png(tmp_path / "x", np.zeros((4, 4, 3), np.uint8))


# ----------------------------------------------------------------------------------- 10: temporaries


def test_temporaries_keep_the_suffix_but_no_glob_of_the_folder_sees_them(tmp_path):
    seen = {}

    def write(tmp: Path) -> None:
        seen["tmp"] = tmp
        seen["glob"] = sorted(p.name for p in tmp_path.glob("*.h5"))
        tmp.write_bytes(b"data")

    atomic_path(tmp_path / "x.h5", write)
    tmp = seen["tmp"]
    assert tmp.name == "x.h5" and tmp.parent.parent == tmp_path and tmp.parent.name.startswith(TEMP_PREFIX)
    assert seen["glob"] == []  # while writing, `*.h5` saw nothing
    assert (tmp_path / "x.h5").read_bytes() == b"data"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.h5"]  # staging folder gone


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "x.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as handle:
        handle.write("half")
        raise RuntimeError("writer died")
    def dies_half_way(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("died")

    with pytest.raises(RuntimeError):
        atomic_path(target, dies_half_way)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]
    with pytest.raises(OutputPathError, match="produced no file"):
        atomic_path(target, lambda tmp: None)
    assert target.read_text() == "old"
    rig = hle_rig()
    with (
        pytest.raises(ValueError),
        SequenceWriter(tmp_path / "clip.h5", rig=rig, n_frames=2, fps=4000.0) as writer,
    ):
        writer.write_frame(0, np.zeros(rig.camera.image_shape, np.uint8))
        raise ValueError("stop")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def _staging(folder: Path, pid: int, name: str = "clip.h5") -> Path:
    staging = folder / f"{TEMP_PREFIX}{_files._host_tag()}-{pid}-abc123"
    staging.mkdir()
    (staging / name).write_bytes(b"half a file")
    return staging


def test_a_killed_writers_temporary_is_removed_by_the_next_write_and_never_validated(tmp_path, cli):
    make_sequence(tmp_path / "good.h5")
    dead = _staging(tmp_path, _dead_pid())
    alive = _staging(tmp_path, os.getpid(), "other.h5")  # a writer still at work: kept
    legacy = tmp_path / ".old.h5.12345.part.h5"  # what older versions left
    legacy.write_bytes(b"half")
    old = time.time() - 2 * _files.LEGACY_STALE_AFTER_S
    os.utime(legacy, (old, old))
    status, out, _err = cli("dataset", "validate", tmp_path)
    assert status == 0, out
    assert out.splitlines() == [f"ok       {tmp_path / 'good.h5'}", "1 of 1 file(s) valid"]
    _files._SWEPT.clear()  # a later run (a new process): its first write into the folder cleans up
    make_sequence(tmp_path / "next.h5")
    assert not dead.exists() and not legacy.exists()
    assert alive.is_dir()


def test_a_staging_folder_untouched_for_a_day_is_stale_even_from_a_live_or_foreign_writer(tmp_path):
    foreign = tmp_path / f"{TEMP_PREFIX}otherhost-{os.getpid()}-xyz"
    foreign.mkdir()
    (foreign / "a.h5").write_bytes(b"x")
    fresh = _staging(tmp_path, os.getpid())
    assert remove_stale_temporaries(tmp_path) == []
    old = time.time() - 2 * _files.STALE_AFTER_S
    for path in (foreign, foreign / "a.h5"):
        os.utime(path, (old, old))
    assert remove_stale_temporaries(tmp_path) == [foreign]
    assert fresh.is_dir()


def test_a_sequence_being_written_is_invisible_to_validate(tmp_path, cli):
    rig = hle_rig()
    writer = SequenceWriter(tmp_path / "clip.h5", rig=rig, n_frames=1, fps=4000.0)
    try:
        status, out, _err = cli("dataset", "validate", tmp_path)
        assert status == 1 and "no sequence files in this folder" in out
        writer.write_frame(0, np.zeros(rig.camera.image_shape, np.uint8))
    finally:
        writer.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.h5"]


def test_a_folder_is_swept_once_per_process_not_before_every_write(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(_files, "remove_stale_temporaries", lambda folder: calls.append(folder) or [])
    _files._SWEPT.discard(tmp_path.resolve())
    for i in range(5):
        _files.write_json(tmp_path / f"{i}.json", {"i": i})
    assert calls == [tmp_path.resolve()]


def test_pictures_are_written_compressed_and_read_back_the_same(tmp_path):
    # a textured picture (as a report's CLAHE-equalised frame) is written at zlib level 3, smaller than
    # OpenCV's default encoding, and loses nothing; a JPEG is written as before
    import cv2

    frame = cv2.imread(str(Path(__file__).resolve().parents[1] / "data" / "hle" / "CF_gray_inpainted.png"), 0)
    equalised = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(frame)
    enlarged = cv2.resize(equalised, None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC)
    picture = cv2.cvtColor(enlarged, cv2.COLOR_GRAY2RGB)
    path = write_png(tmp_path / "p.png", picture)
    default = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))[1]
    assert path.stat().st_size < len(default)
    assert np.array_equal(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB), picture)
    assert write_png(tmp_path / "p.jpg", picture).stat().st_size > 0
