"""The label report (``vocalgrid label ... --report DIR``): its files, pictures and numbers, on a synthetic
video and on the real HLE frame CF (whose grid index is uncertain), and the shipped reliability diagram."""

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import Sequence
from vocalgrid.datasets.sequence import write_sequence
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.workflows.index_reliability import reliability_diagram_data, shipped_reliability_diagram
from vocalgrid.workflows.label import LabelSummary, label_file
from vocalgrid.workflows.label_report import (
    KEY_HEIGHT_PX,
    LABELS_SCALE,
    RELIABILITY_SIZE_PX,
    _step_texts,
    depth_warnings,
    index_warnings,
)

CF = Path(__file__).resolve().parents[1] / "data" / "hle" / "CF_gray_inpainted.png"


def check_pictures(folder: Path, frame_shape: tuple[int, int]) -> np.ndarray:
    """The two pictures exist, have their sizes and show something; returns labels.png (BGR)."""
    labels = cv2.imread(str(folder / "labels.png"))
    height, width = frame_shape
    assert labels.shape == (KEY_HEIGHT_PX + LABELS_SCALE * height, LABELS_SCALE * width, 3)
    colour = np.ptp(labels.astype(int), axis=-1) > 80  # the dots' circles and indices (the frame is grey)
    assert colour.sum() > 500 and labels[KEY_HEIGHT_PX:].std() > 10
    diagram = cv2.imread(str(folder / "reliability.png"))
    assert diagram.shape == (RELIABILITY_SIZE_PX[1], RELIABILITY_SIZE_PX[0], 3)
    assert (
        diagram.std() > 20 and (np.ptp(diagram.astype(int), axis=-1) > 80).sum() > 1000
    )  # bars and the marker
    return labels


def check_numbers(text: str, summary: LabelSummary) -> None:
    """report.md holds the numbers of the summary, as printed."""
    assert (
        f"**{summary.index_confidence:.2f}**" in text
        and f"raw offset confidence | {summary.offset_confidence:.2f}" in text
    )
    assert (
        f"{summary.median_depth_mm:.1f} mm" in text
        and f"mean {summary.dots_labelled_per_frame_mean:.1f}" in text
    )
    assert f"{summary.mean_reprojection_error_px:.3f} px" in text
    assert "![reliability diagram](reliability.png)" in text and "![frame" in text
    assert "288 invivo-moved renders" in text  # the diagram's source


def test_report_of_a_synthetic_video(tmp_path):
    rig = hle_rig()
    video = synthetic_laser_video(rig, 4, rng=0)
    path = write_sequence(tmp_path / "video.h5", Sequence(frames=video.frames, fps=video.fps, rig=rig))
    summary = label_file(path, tmp_path / "labels.h5", workers=1, report=tmp_path / "report")
    folder = tmp_path / "report"
    assert summary.report == str(folder / "report.md")
    check_pictures(folder, rig.camera.image_shape)
    text = (folder / "report.md").read_text(encoding="utf-8")
    check_numbers(text, summary)
    assert ("Index uncertain" in text) == bool(index_warnings(summary))
    if summary.lpu_correction_deg == 0:
        assert "No correction" in text


def test_report_of_the_real_frame_cf_says_the_index_is_uncertain(tmp_path, capsys):
    folder = tmp_path / "cf-report"
    assert (
        main(
            [
                "label",
                str(CF),
                "--rig",
                "hle",
                "--out",
                str(tmp_path / "cf.h5"),
                "--report",
                str(folder),
                "--json",
            ]
        )
        == 0
    )
    summary = LabelSummary(**json.loads(capsys.readouterr().out))
    assert summary.report == str(folder / "report.md")
    check_pictures(folder, cv2.imread(str(CF), cv2.IMREAD_GRAYSCALE).shape)
    text = (folder / "report.md").read_text(encoding="utf-8")
    check_numbers(text, summary)
    warnings = index_warnings(summary)
    assert (
        warnings and "**Index uncertain.**" in text and all(line in text for line in warnings)
    )  # as the CLI prints them
    assert summary.lpu_correction_deg > 0  # the published HLE rig misses CF's dots
    for number in (
        f"{summary.lpu_correction_deg:.2f}°",
        f"{summary.lpu_roll_deg:+.2f}°",
        f"{summary.lpu_tilt_deg:.2f}°",
        f"{summary.lpu_shift_px:.1f} px",
        f"{summary.residual_before_px:.2f} px as given → {summary.residual_after_px:.2f} px",
    ):
        assert number in text, number
    assert summary.offset_candidates and "| step (columns, rows) | likelihood share |" in text
    steps = _step_texts([(int(c[0]), int(c[1])) for c in summary.offset_candidates])
    for step, (_, _, share, depth, _) in zip(steps, summary.offset_candidates):
        assert f"| {step} | {share:.1%} | {depth:.1f} |" in text
    assert not depth_warnings(summary) and "Depth out of range" not in text  # CF lies at about 65 mm


def test_a_frame_resized_by_a_tenth_is_labelled_far_beyond_laryngoscopic_depths_and_said_so(tmp_path, capsys):
    # another camera's focal length (or a resized video) under the HLE rig: the labels triangulate to
    # 145-570 mm, and the user is told to check the rig
    frame = cv2.imread(str(CF), cv2.IMREAD_GRAYSCALE)
    height, width = frame.shape
    turn = cv2.getRotationMatrix2D((width / 2, height / 2), 0.0, 0.9)
    path = tmp_path / "cf-resized.png"
    cv2.imwrite(str(path), cv2.warpAffine(frame, turn, (width, height), borderMode=cv2.BORDER_REFLECT))
    folder = tmp_path / "report"
    arguments = ["label", str(path), "--rig", "hle", "--out", str(tmp_path / "l.h5"), "--report", str(folder)]
    assert main(arguments) == 0
    printed = capsys.readouterr().err
    summary = label_file(path, tmp_path / "again.h5", rig="hle", workers=1)
    assert summary.median_depth_mm > 110.0
    (line,) = depth_warnings(summary)
    assert line.startswith("warning: the labels lie at a median depth of")
    assert "is the rig the video's?" in line
    assert line in printed
    text = (folder / "report.md").read_text(encoding="utf-8")
    assert "**Depth out of range.**" in text and line.split(" mm,")[0] in text


def test_a_report_path_that_is_a_file_is_refused_before_any_work(tmp_path):
    (tmp_path / "taken").write_text("")
    with pytest.raises(ValueError, match="report folder"):
        label_file(CF, tmp_path / "cf.h5", rig="hle", report=tmp_path / "taken")
    assert not (tmp_path / "cf.h5").exists()


def test_the_shipped_reliability_diagram_covers_at_least_200_videos():
    diagram = shipped_reliability_diagram()
    assert diagram.videos >= 200 and len(diagram.bins) == 10
    refused = round(diagram.figures["refused_share"] * diagram.videos)
    assert sum(b["count"] for b in diagram.bins) == diagram.videos - refused
    for b in diagram.bins:
        assert (b["count"] > 0) == np.isfinite(b["share_exact"]) == np.isfinite(b["mean_confidence"])
        if b["count"]:
            assert b["low"] <= b["mean_confidence"] <= b["high"] and 0.0 <= b["share_exact"] <= 1.0
    assert "invivo-moved" in diagram.source and re.search(
        r"commit [0-9a-f]{7}", diagram.source
    )  # which labeller


def test_diagram_data_from_records():
    records = [{"refused": False, "confidence": c, "exact": e, "l1": 0.0, "coverage": 1.0}
               for c, e in ((0.95, True), (0.97, False), (0.35, True), (0.31, False))] + [{"refused": True}]
    data = reliability_diagram_data(records, source="four videos")
    counts = {b["low"]: b["count"] for b in data["bins"] if b["count"]}
    assert counts == {0.3: 2, 0.9: 2} and data["videos"] == 5 and data["source"] == "four videos"
    assert [b["share_exact"] for b in data["bins"] if b["count"]] == [0.5, 0.5]


def test_a_candidate_with_the_same_index_says_it_differs_by_the_lpu_turn():
    # a second opinion on another surface can keep the grid index and differ only in the LPU turn (DD.png)
    # and so can one that agrees on another index than the labels written, but not on the turn (DD scaled)
    from vocalgrid.workflows.label_report import _step_texts

    assert _step_texts([(0, 0), (0, 0), (-2, 1), (0, -2), (-2, 1)]) == [
        "(+0, +0)", "(+0, +0, another LPU turn)", "(-2, +1)", "(+0, -2)", "(-2, +1, another LPU turn)"
    ]
