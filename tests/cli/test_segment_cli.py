"""``vocalgrid segment``: images, folders and a video in, BAGLS-named 0/255 masks and a JSON summary out."""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "toolkit"))
from glottis_synth import glottis_frame, glottis_video  # noqa: E402

from vocalgrid.cli.main import main  # noqa: E402
from vocalgrid.toolkit.evaluation.segmentation import mask_iou  # noqa: E402


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    truths = {}
    for name, options in (
        ("open", {}),
        ("colour", {"colour": True, "angle_deg": 15.0}),
        ("closed", {"opening_px": 0.0}),
    ):
        image, truth = glottis_frame(7, **options)
        cv2.imwrite(str(folder / f"{name}.png"), image[:, :, ::-1] if image.ndim == 3 else image)
        truths[name] = truth
    cv2.imwrite(
        str(folder / "open_seg.png"), np.where(truths["open"], 255, 0).astype(np.uint8)
    )  # a BAGLS mask: skipped
    return folder, truths


def test_a_folder_of_images(images, tmp_path, capsys):
    folder, truths = images
    out = tmp_path / "masks"
    assert main(["segment", str(folder), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == ["closed_seg.png", "colour_seg.png", "open_seg.png"]
    assert summary["kind"] == "images" and summary["count"] == 3 and summary["found"] == 2
    by_name = {Path(item["image"]).stem: item for item in summary["images"]}
    assert by_name["closed"]["found"] is False and by_name["closed"]["area_px"] == 0
    for name in ("open", "colour"):
        mask = cv2.imread(str(out / f"{name}_seg.png"), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        assert mask_iou(mask == 255, truths[name]) > 0.85
        assert by_name[name]["found"] is True and by_name[name]["area_px"] == int((mask == 255).sum())


def test_single_files_and_plain_output(images, tmp_path, capsys):
    folder, _ = images
    assert (
        main(["segment", str(folder / "open.png"), str(folder / "closed.png"), "--out", str(tmp_path)]) == 0
    )
    text = capsys.readouterr().out
    assert (
        "glottis found in 1" in text
        and (tmp_path / "open_seg.png").is_file()
        and (tmp_path / "closed_seg.png").is_file()
    )


def test_a_video(tmp_path, capsys):
    frames, truth = glottis_video(16, period=8.0, rng=3, colour=True)
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (256, 512), isColor=True)
    for frame in frames:
        writer.write(np.ascontiguousarray(frame[:, :, ::-1]))
    writer.release()
    out = tmp_path / "masks"
    assert main(["segment", str(video), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["kind"] == "video" and summary["mode"] == "video" and summary["count"] == 16
    assert sorted(p.name for p in out.iterdir()) == [f"{f:05d}_seg.png" for f in range(16)]
    area = np.array(summary["glottal_area_px"])
    assert np.corrcoef(area, truth.sum(axis=(1, 2)))[0, 1] > 0.95
    assert area[truth.sum(axis=(1, 2)) == 0].max() == 0


def test_bad_input_is_one_line(images, tmp_path, capsys):
    folder, _ = images
    cases = [
        ([str(tmp_path / "missing.png")], "no such file"),
        ([str(Path(__file__))], "unknown kind of input"),
        ([str(tmp_path)], "holds no images"),
        ([str(folder / "open.png"), "--mode", "video"], "needs a video"),
    ]
    for inputs, message in cases:
        assert main(["segment", *inputs, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("vocalgrid segment: error:") and message in err and "\n" not in err
    assert (
        main(["segment", str(folder), "--out", str(folder)]) == 2
    )  # would overwrite open_seg.png beside open.png
    assert "would be overwritten" in capsys.readouterr().err
