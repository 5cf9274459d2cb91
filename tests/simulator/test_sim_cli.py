"""`vocalgrid simulate | export hle | dataset validate | dataset preview` on tiny specs."""

import json

import cv2
import h5py
import numpy as np
import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import read_sequence

pytestmark = pytest.mark.slow


def run(capsys, *argv):
    status = main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, tiny_spec_factory):
    out = tmp_path_factory.mktemp("cli-sim")
    spec = tiny_spec_factory(frames=3, name="cli")
    status = main(["simulate", spec, "--out", str(out)])
    assert status == 0
    return spec, out


def test_simulate_writes_and_resumes(capsys, simulated):
    spec, out = simulated
    files = sorted(out.glob("*.h5"))
    assert [f.name for f in files] == ["cli-000.h5"]
    status, text, _ = run(capsys, "simulate", spec, "--out", out)
    assert status == 0 and "skipped 1 that existed" in text


def test_simulate_list_and_bad_input(capsys, tmp_path):
    status, text, _ = run(capsys, "simulate", "--list")
    assert status == 0 and "invivo-hle" in text and "table1-silicone" in text
    status, text, _ = run(capsys, "simulate", "table1-silicone", "--list")
    assert status == 0 and len(text.strip().splitlines()) == 21
    status, _, err = run(capsys, "simulate", "no-such-spec", "--out", tmp_path)
    assert status == 2 and "unknown benchmark spec" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'format = "vocalgrid.benchmark"\nformat_version = "1.0.0"\nname = "x"\n'
        '[camera]\ndistance_mm = "far"\n'
    )
    status, _, err = run(capsys, "simulate", bad, "--out", tmp_path)
    assert status == 2 and "camera.distance_mm" in err and "must be a number" in err
    status, _, err = run(capsys, "simulate", "invivo-hle", "--out", tmp_path, "--frames", "0")
    assert status == 2 and "--frames" in err


def test_export_hle_png_and_avi(capsys, simulated, tmp_path):
    _, out = simulated
    sequence = out / "cli-000.h5"
    data = read_sequence(sequence)
    for video in ("png", "avi"):
        status, text, _ = run(capsys, "export", "hle", sequence, "--out", tmp_path / video, "--video", video)
        assert status == 0 and "wrote" in text
    document = json.loads((tmp_path / "png" / "cli-000.json").read_text())
    assert np.array(document["2DPoints"], dtype=float).shape == (3, 18, 18, 2)
    np.testing.assert_array_equal(np.array(document["2DPoints"], dtype=float), data.gt["beam_uv_px"])
    assert np.array(document["3DPoints"], dtype=float).shape == (3, 324, 3)
    assert len(document["GlottalSegmentation"]) == 3 and np.array(
        document["GlottalMidline"], dtype=float
    ).shape == (3, 2, 2)
    assert document["Offset"] == [0, 0]
    pngs = sorted((tmp_path / "png" / "cli-000").glob("*.png"))
    assert len(pngs) == 3
    np.testing.assert_array_equal(cv2.imread(str(pngs[2]), cv2.IMREAD_GRAYSCALE), data.frames[2])
    capture = cv2.VideoCapture(str(tmp_path / "avi" / "cli-000.avi"))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame[..., 0])
    np.testing.assert_array_equal(np.array(frames), data.frames)  # lossless, none dropped


def test_dataset_validate_and_preview(capsys, simulated, tmp_path):
    _, out = simulated
    status, text, _ = run(capsys, "dataset", "validate", out)
    assert status == 0 and "1 of 1 file(s) valid" in text
    broken = tmp_path / "broken.h5"
    broken.write_bytes((out / "cli-000.h5").read_bytes()[:5000])
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes((out / "cli-000.h5").read_bytes())
    with h5py.File(damaged, "a") as f:
        f["gt/beam_visible"][0] = True  # claims every beam visible, including those with no pixel
    status, text, _ = run(capsys, "dataset", "validate", broken, damaged, out / "cli-000.h5")
    assert status == 1 and "1 of 3 file(s) valid" in text
    assert "broken.h5" in text and "visible beams have no pixel" in text
    status, text, _ = run(
        capsys, "dataset", "preview", out / "cli-000.h5", "--frames", "0", "2", "--out", tmp_path / "p.png"
    )
    assert status == 0
    picture = cv2.imread(str(tmp_path / "p.png"))
    assert picture.shape == (256, 4 * 192, 3) and picture.std() > 5
    status, _, err = run(
        capsys, "dataset", "preview", out / "cli-000.h5", "--frames", "9", "--out", tmp_path / "q.png"
    )
    assert status == 2 and "outside" in err


def test_export_bagls(capsys, simulated, tmp_path):
    _, out = simulated
    sequence = out / "cli-000.h5"
    data = read_sequence(sequence)
    status, text, _ = run(
        capsys, "export", "bagls", sequence, sequence, "--out", tmp_path, "--every", "2", "--start", "10"
    )
    assert status == 0 and "wrote 4 frames" in text
    assert sorted(p.name for p in tmp_path.glob("*.png") if "_seg" not in p.name) == [
        "10.png",
        "11.png",
        "12.png",
        "13.png",
    ]
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "11.png"), cv2.IMREAD_GRAYSCALE), data.frames[2])
    mask = cv2.imread(str(tmp_path / "11_seg.png"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(mask == 255, data.gt["labels"][2] == 1)
    assert set(np.unique(mask)) <= {0, 255}
    meta = json.loads((tmp_path / "11.meta").read_text())
    assert meta["Frame index"] == 2 and meta["Image width"] == 96 and meta["Image height"] == 128


def test_evaluate_detection(capsys, simulated):
    _, out = simulated
    status, text, _ = run(capsys, "evaluate", "detection", out, "--json")
    assert status == 0
    result = json.loads(text)
    row = result["sequences"][0]
    assert row["frames"] == 3 and 0.5 < row["recall_2px"] <= 1.0 and 0.5 < row["precision_2px"] <= 1.0
    assert row["error_px"] < 1.0
    status, _, err = run(capsys, "evaluate", "detection", out / "nothing-here")
    assert status == 2
