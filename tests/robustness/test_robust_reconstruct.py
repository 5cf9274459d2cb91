"""vocalgrid reconstruct on hostile input: bad --net, bad --render, a stale folder, nothing fittable, a
damaged surfaces file — one line, the right exit status, nothing stale left."""

import json

import h5py
import numpy as np
import pytest
from vocalgrid.cli.main import main
from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.surfaces import read_surfaces
from vocalgrid.toolkit.geometry import Plane, hle_rig


def _labels_json(path, n_frames=6, *, empty=False):
    """An HLE-layout labels file: the dots of a plane 50 mm away, the midline through its middle."""
    rig = hle_rig()
    hits = rig.beam_hits(Plane(np.array([0.0, 0.0, 50.0]), np.array([0.05, -0.03, -1.0])))
    uv = np.where(hits.inside[:, None], hits.uv_px, np.nan).reshape(*rig.grid_shape, 2)
    frames = np.repeat(uv[None], n_frames, axis=0)
    if empty:
        frames[:] = np.nan
    midline = rig.camera.project(np.array([[0.0, -4.0, 50.0], [0.0, 4.0, 50.0]])).tolist()
    document = {"2DPoints": np.where(np.isnan(frames), None, frames).tolist(), "Offset": [0, 0],
                "GlottalMidline": [midline] * n_frames, "GlottalSegmentation": [[]] * n_frames}
    path.write_text(json.dumps(document))
    return path


def test_absurd_net_is_refused_up_front(tmp_path, capsys):
    labels = _labels_json(tmp_path / "l.json")
    assert (
        main(["reconstruct", str(labels), "--rig", "hle", "--out", str(tmp_path / "o"), "--net", "1000x1000"])
        == 2
    )
    err = capsys.readouterr().err
    assert "--net 1000x1000" in err and "4 … 64" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_render_frame_outside_the_video_fails_before_writing(tmp_path, capsys):
    labels = _labels_json(tmp_path / "l.json")
    assert (
        main(["reconstruct", str(labels), "--rig", "hle", "--out", str(tmp_path / "o"), "--render", "99"])
        == 2
    )
    assert "[99]" in capsys.readouterr().err
    assert not (tmp_path / "o" / "surfaces.h5").exists()


def test_a_rerun_removes_the_previous_runs_renders_and_meshes(tmp_path):
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "o"
    (out / "meshes").mkdir(parents=True)
    users = (
        "render_00042.png",
        "cycle.gif",
        "meshes/00042.obj",
    )  # named like ours, but no run of ours wrote them
    for name in users:
        (out / name).write_bytes(b"mine")
    (out / "notes.txt").write_text("mine")
    assert (
        main(
            [
                "reconstruct",
                str(labels),
                "--rig",
                "hle",
                "--out",
                str(out),
                "--meshes",
                "ply",
                "--render",
                "1",
                "--json",
            ]
        )
        == 0
    )
    ours = {
        "render_00001.png",
        "measurements.png",
        *(str(p.relative_to(out)) for p in (out / "meshes").glob("*.ply")),
    }
    assert len(ours) > 2 and all((out / name).is_file() for name in ours)
    assert (out / "cycle.gif").read_bytes() != b"mine"  # replaced by this run's: now ours
    assert (
        main(["reconstruct", str(labels), "--rig", "hle", "--out", str(out), "--no-pictures", "--json"]) == 0
    )
    assert not any(
        (out / name).exists() for name in ours | {"cycle.gif"}
    )  # the earlier run's, not replaced: removed
    assert (out / "render_00042.png").read_bytes() == b"mine" and (
        out / "meshes" / "00042.obj"
    ).read_bytes() == b"mine"
    assert (out / "notes.txt").read_text() == "mine"  # not ours: left alone
    assert (out / "surfaces.h5").is_file()


def test_nothing_fitted_exits_1_with_a_message(tmp_path, capsys):
    labels = _labels_json(tmp_path / "l.json", empty=True)
    assert (
        main(["reconstruct", str(labels), "--rig", "hle", "--out", str(tmp_path / "o"), "--no-pictures"]) == 1
    )
    assert "no frame of" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["fps-string", "profile", "heap"])
def test_damaged_surfaces_file_is_a_file_format_error(tmp_path, damage):
    labels = _labels_json(tmp_path / "l.json")
    out = tmp_path / "o"
    assert (
        main(["reconstruct", str(labels), "--rig", "hle", "--out", str(out), "--no-pictures", "--json"]) == 0
    )
    path = out / "surfaces.h5"
    if damage == "heap":
        data = bytearray(path.read_bytes())
        data[96:4096] = b"\x00" * (4096 - 96)
        path.write_bytes(bytes(data))
    else:
        with h5py.File(path, "a") as f:
            if damage == "fps-string":
                f.attrs["fps"] = "fast"
            else:
                f["left"].attrs["profile"] = "{not json"
    with pytest.raises(FileFormatError, match="surfaces.h5"):
        read_surfaces(path)
