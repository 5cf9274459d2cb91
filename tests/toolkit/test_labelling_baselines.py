"""The baselines' knobs where the seed paper's text and its code differ (issue 29), on noise-free 31 × 31
planes."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.labelling import grid_l1
from vocalgrid.toolkit.geometry import ParametricLaserProjector, Plane, Rig, hle_rig
from vocalgrid.toolkit.labelling import label_frame
from vocalgrid.toolkit.labelling.ms import BASELINE_MODES, PAPER_DEPTH_RANGE_MM, SWEEP_RANGE_MM, label_ms


def dense_rig():
    """The 31 × 31 LPU of the paper's Table 1 setup on the HLE mounting (0.5° spacing, symmetric centring)."""
    hle = hle_rig()
    projector = ParametricLaserProjector(
        grid_shape=(31, 31),
        origin_mm=hle.projector.origin_mm,
        R_cam_from_lpu=hle.projector.R_cam_from_lpu,
        beam_spacing_rad=math.radians(0.5),
        centring="symmetric",
        mirrored=True,
    )
    return Rig(camera=hle.camera, projector=projector)


def plane_dots(rig, depth_mm):
    hits = rig.beam_hits(Plane(np.array([0.0, 0.0, depth_mm]), np.array([0.1, 0.0, 1.0])))
    truth = np.flatnonzero(hits.inside)
    return hits.uv_px[truth], truth


def mean_l1(labels, truth):
    return float(np.nanmean(grid_l1(labels, truth, (31, 31))))


def test_the_two_modes_are_the_papers_text_and_its_code():
    assert BASELINE_MODES["paper"] == {"depth_range_mm": PAPER_DEPTH_RANGE_MM} and PAPER_DEPTH_RANGE_MM == (
        50.0,
        80.0,
    )
    assert BASELINE_MODES["code"] == {"sweep_range_mm": SWEEP_RANGE_MM} and SWEEP_RANGE_MM == (40.0, 80.0)
    rig = dense_rig()
    uv, _ = plane_dots(rig, 65.0)
    # "code" is what label_frame does without options
    code = label_frame(uv, rig, method="ms", **BASELINE_MODES["code"])
    assert np.array_equal(code.beam_index, label_frame(uv, rig, method="ms").beam_index)


def test_the_papers_sweep_is_exact_at_its_near_end_and_errs_as_the_surface_moves_away():
    """A sweep that starts in front of the surface lets the beams visited first (x from 0) take other beams'
    dots; the text's 50–80 mm camera-depth range starts at the nearest silicone distance, the code's 40 mm
    along the beam (≈ 32 mm of depth) well in front of every one."""
    rig = dense_rig()
    paper, code = {}, {}
    for depth in (50.0, 65.0, 80.0):
        uv, truth = plane_dots(rig, depth)
        paper[depth] = mean_l1(label_frame(uv, rig, method="ms", **BASELINE_MODES["paper"]).beam_index, truth)
        code[depth] = mean_l1(label_frame(uv, rig, method="ms", **BASELINE_MODES["code"]).beam_index, truth)
    assert paper[50.0] == 0.0
    assert paper[50.0] < paper[65.0] < paper[80.0] < 10
    assert all(code[d] > paper[d] + 5 for d in code)


def test_visiting_order_decides_who_takes_a_shared_dot():
    rig = dense_rig()
    uv, truth = plane_dots(rig, 65.0)
    ascending = label_ms(uv, rig)
    descending = label_ms(uv, rig, order="x-descending")
    assert (
        mean_l1(ascending, truth) > 10
    )  # the code's order: beams with small x come first and take others' dots
    assert mean_l1(descending, truth) == 0.0 and np.all(descending >= 0)


def test_pick_and_beam_mask():
    rig = dense_rig()
    uv, truth = plane_dots(rig, 50.0)
    nearest = label_ms(uv, rig, depth_range_mm=(45.0, 80.0))
    closest = label_ms(uv, rig, depth_range_mm=(45.0, 80.0), pick="closest")
    assert not np.array_equal(nearest, closest)
    assert mean_l1(closest, truth) < mean_l1(nearest, truth)
    none = label_ms(uv, rig, beams=np.zeros(31 * 31, bool))
    assert np.all(none == -1)
    only = np.zeros(31 * 31, bool)
    only[truth[:5]] = True
    some = label_ms(uv, rig, beams=only, depth_range_mm=(49.0, 51.0))
    assert set(some[some >= 0]) == set(truth[:5])


def test_bad_knobs_name_themselves():
    rig = dense_rig()
    uv, _ = plane_dots(rig, 65.0)
    with pytest.raises(ValueError, match="order"):
        label_ms(uv, rig, order="random")
    with pytest.raises(ValueError, match="pick"):
        label_ms(uv, rig, pick="farthest")
    with pytest.raises(ValueError, match="beams"):
        label_ms(uv, rig, beams=np.ones(3, bool))
