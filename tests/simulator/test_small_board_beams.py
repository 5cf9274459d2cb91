"""The small-board recording end to end (issue 24, item 3): rendered ``calib-hle-small`` views,
``vocalgrid calibrate camera`` + ``calibrate laser`` as documented, and the beams within the 0.05° goal of the
truth (slow: renders with Mitsuba, about 25 s in all).

The whole preset (40 camera + 20 laser views, seeds 2024 / 11 / 12 / 13) gives a beam direction median of
0.004–0.016° (was 0.105° before the camera frame's fixes of issue 13); this test uses 24 + 12 views of seed
2024 (0.018°), where the beam error is still set by the principal point (1 σ about 0.02°), so it fails when a
change loses the camera frame that the goal needs: with ``--plain-corners`` (OpenCV's ChArUco corners only, as
before issue 13) the same views give 0.059° and 0.160 mm at 65 mm. Both with and without the joint
refinement."""

import json

import pytest

from vocalgrid.cli.main import main

BOARD_FLAGS = [
    "--board",
    "charuco",
    "--squares",
    "5x8",
    "--square-mm",
    "3",
    "--marker-mm",
    "2.25",
    "--dictionary",
    "DICT_4X4_50",
]


@pytest.mark.slow
def test_small_board_beams_meet_the_goal(tmp_path, capsys):
    out = tmp_path / "small"
    assert (
        main(
            [
                "calibrate",
                "simulate",
                "calib-hle-small",
                "--out",
                str(out),
                "--camera-views",
                "24",
                "--laser-views",
                "12",
                "--seed",
                "2024",
            ]
        )
        == 0
    )
    cameras = sorted(str(p) for p in (out / "camera").glob("*.png"))
    assert len(cameras) == 24
    assert main(["calibrate", "camera", *cameras, *BOARD_FLAGS, "--out", str(out / "camera.json")]) == 0
    capsys.readouterr()
    for joint in ([], ["--no-joint"]):
        rig = out / f"rig{'-'.join(['', *joint])}.json"
        assert (
            main(
                [
                    "calibrate",
                    "laser",
                    str(out / "views"),
                    "--camera",
                    str(out / "camera.json"),
                    *BOARD_FLAGS,
                    "--grid",
                    "18x18",
                    "--camera-views",
                    str(out / "camera"),
                    *joint,
                    "--out",
                    str(rig),
                ]
            )
            == 0
        )
        capsys.readouterr()
        assert (
            main(
                [
                    "evaluate",
                    "calibration",
                    "--estimated",
                    str(rig),
                    "--truth",
                    str(out / "rig-truth.json"),
                    "--json",
                ]
            )
            == 0
        )
        errors = json.loads(capsys.readouterr().out)
        assert errors["beam_angle_deg_median"] <= 0.05, (joint, errors)
        assert errors["triangulation_rms_mm"] <= 0.15 and errors["triangulation_rigid_rms_mm"] <= 0.02, (
            joint,
            errors,
        )
