"""``vocalgrid bench calibrate``: our ``calibrate camera`` path and plain OpenCV timed on the same generated
views."""

import math

import pytest

from vocalgrid.toolkit.evaluation import synthetic_boards
from vocalgrid.workflows.bench import STAGES, bench_calibrate, opencv_checkerboard_calibration


@pytest.fixture
def small_views(monkeypatch):
    # the bench's twenty 1664 × 1232 px views take ~10 s to render: six 832 × 616 px ones exercise the same
    # path
    made = []
    real = synthetic_boards.wide_angle_checkerboard_views

    def views(n_views, **options):
        made.append(real(6, rng=options.get("rng", 0), image_size_px=(832, 616)))
        return made[-1]

    monkeypatch.setattr(synthetic_boards, "wide_angle_checkerboard_views", views)
    return made


def test_bench_calibrate_times_both_on_the_same_views(small_views):
    figures = bench_calibrate(repeats=1)
    assert STAGES["calibrate"] is bench_calibrate
    truth = small_views[0].camera
    assert figures["views"] == 6 and figures["width_px"] == 832
    assert figures["ours_views_used"] == 6 and figures["opencv_views_used"] == 6
    assert figures["true_fx_px"] == truth.fx_px
    for key in ("ours_fx_px", "ours_fy_px", "opencv_fx_px", "opencv_fy_px"):
        assert abs(figures[key] / truth.fx_px - 1) < 0.005, key
    assert 0 < figures["ours_rms_px"] < 0.3 and 0 < figures["opencv_rms_px"] < 0.3
    assert figures["ratio"] == pytest.approx(figures["ours_s"] / figures["opencv_s"])
    assert figures["ratio_calibration"] == pytest.approx(figures["ours_calibration_s"] / figures["opencv_s"])
    assert all(
        math.isfinite(figures[k]) and figures[k] > 0 for k in ("ours_s", "ours_calibration_s", "opencv_s")
    )


def test_plain_opencv_needs_three_views(tmp_path):
    views = synthetic_boards.wide_angle_checkerboard_views(2, rng=1, image_size_px=(832, 616))
    paths = []
    for i, data in enumerate(views.jpeg):
        paths.append(tmp_path / f"v{i}.jpg")
        paths[-1].write_bytes(data)
    n, rms, K = opencv_checkerboard_calibration(paths, (10, 7), 2.0)
    assert n == 2 and math.isnan(rms) and math.isnan(K[0, 0])
