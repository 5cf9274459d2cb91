"""``vocalgrid reconstruct`` end to end on an HLE-layout labels file of dots on a moving plane."""

import json

import h5py
import numpy as np
import pytest
from vocalgrid.cli.main import main
from vocalgrid.toolkit.geometry import Plane, hle_rig


def _labels_file(path, n_frames=8, empty_frame=3):
    rig = hle_rig()
    nx, ny = rig.grid_shape
    points = np.full((n_frames, nx, ny, 2), np.nan)
    for f in range(n_frames):
        if f == empty_frame:
            continue
        hits = rig.beam_hits(
            Plane(np.array([0.0, 0.0, 50.0 + 0.2 * np.sin(f)]), np.array([0.05, -0.03, -1.0]))
        )
        uv = np.where(hits.inside[:, None], hits.uv_px, np.nan)
        points[f] = uv.reshape(nx, ny, 2)
    centre = rig.camera.project(np.array([[0.0, -4.0, 50.0], [0.0, 4.0, 50.0]]))
    document = {
        "2DPoints": np.where(np.isnan(points), None, points).tolist(),
        "Offset": [0, 0],
        "GlottalMidline": [centre.tolist()] * n_frames,
        "GlottalSegmentation": [[]] * n_frames,
        "RecordedFrameRateHz": 4000.0,
    }
    path.write_text(json.dumps(document))
    return path


def test_reconstruct_labels_json_keeps_every_frame(tmp_path, capsys):
    labels = _labels_file(tmp_path / "labels.json")
    out = tmp_path / "out"
    status = main(
        [
            "reconstruct",
            str(labels),
            "--rig",
            "hle",
            "--out",
            str(out),
            "--no-pictures",
            "--json",
            "--meshes",
            "obj",
        ]
    )
    assert status == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] == 8 and report["unfitted_frames"] == [3]
    with h5py.File(out / "surfaces.h5") as f:
        np.testing.assert_array_equal(f["frame_index"][:], np.arange(8))
        assert f["left/vertices"].shape[0] == 8 and f["fitted"][3] == 0 and f["fitted"][4] == 1
        vertices = f["left/vertices"][5]
    # the dots lie on a plane about 50 mm away: the fitted superior surface does too
    assert np.nanmedian(vertices[:, 2]) == pytest.approx(50.0, abs=3.0)
    assert sorted(p.name for p in (out / "meshes").iterdir()) == [f"{f:05d}.obj" for f in range(8) if f != 3]
    rows = (out / "measurements.csv").read_text().splitlines()
    assert len(rows) == 9


def test_reconstruct_without_labels_runs_the_labeller_and_refuses_empty_frames(tmp_path, capsys):
    from vocalgrid.datasets import SequenceWriter

    path = tmp_path / "clip.h5"
    rig = hle_rig()
    with SequenceWriter(path, rig=rig, n_frames=1, fps=4000.0) as writer:
        writer.write_frame(0, np.zeros(rig.camera.image_shape, np.uint8))
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "empty frames" in capsys.readouterr().err


def test_json_labels_need_a_rig(tmp_path, capsys):
    labels = _labels_file(tmp_path / "labels.json", n_frames=2, empty_frame=-1)
    assert main(["reconstruct", str(labels), "--out", str(tmp_path / "o")]) == 2
    assert "--rig" in capsys.readouterr().err
