"""Moved rigs in the simulator: the [moved_rig] spec section, the invivo-moved benchmark, and a tiny render
through a true rig that differs from the published one (issue 23)."""

import dataclasses
import math

import numpy as np
import pytest
from sim_helpers import QUIET

from sim_helpers import centroid_errors, cropped_hle_rig
from vocalgrid.datasets import FileFormatError, SequenceFile, validate_sequence
from vocalgrid.simulator.generate import (
    _moved_field_of_view,
    sequence_fingerprint,
    sequence_rigs,
    simulate_sequence,
)
from vocalgrid.simulator.postprocess import FieldOfView, SensorParams
from vocalgrid.simulator.spec import MovedRigParams, load_benchmark

MOVED = """
[moved_rig]
roll_deg = 10.0
tilt_deg = 2.0
principal_point_px = 6.0
baseline_mm = 1.0
"""


def test_the_section_is_read_in_degrees_and_checked(tiny_spec_factory, tmp_path):
    spec = load_benchmark(tiny_spec_factory(frames=1, extra=MOVED)).sequences[0].spec
    assert spec.moved_rig == MovedRigParams(
        roll_rad=math.radians(10.0), tilt_rad=math.radians(2.0), principal_point_px=6.0, baseline_mm=1.0
    )
    assert load_benchmark(tiny_spec_factory(frames=1)).sequences[0].spec.moved_rig is None
    for bad, match in (
        ("roll_deg = 60.0", "roll_rad"),
        ("baseline_mm = -1.0", "baseline_mm"),
        ("yaw_deg = 1.0", "unknown key"),
    ):
        with pytest.raises(FileFormatError, match=match):
            load_benchmark(
                tiny_spec_factory(frames=1, extra=f"[moved_rig]\n{bad}\n", name=f"bad{abs(hash(bad))}")
            )


def test_draws_are_uniform_within_the_ranges_and_follow_the_seed():
    params = MovedRigParams(
        roll_rad=math.radians(10.0), tilt_rad=math.radians(2.0), principal_point_px=30.0, baseline_mm=1.0
    )
    draws = [params.draw(np.random.default_rng(seed)) for seed in range(400)]
    roll = np.degrees([d.roll_rad for d in draws])
    tilt = np.degrees([d.tilt_rad for d in draws])
    offset = np.array([d.principal_offset_px for d in draws])
    baseline = np.array([d.baseline_change_mm for d in draws])
    axis = np.degrees([d.tilt_axis_rad for d in draws])
    for values, limit in ((roll, 10.0), (tilt, 2.0), (offset, 30.0), (baseline, 1.0)):
        assert np.all(np.abs(values) <= limit) and np.max(np.abs(values)) > 0.9 * limit  # fills ± the range
        assert abs(np.mean(values)) < 0.15 * limit and np.std(values) == pytest.approx(
            limit / math.sqrt(3), rel=0.15
        )
    assert np.all((axis >= 0) & (axis <= 180)) and np.ptp(axis) > 170
    assert params.draw(np.random.default_rng(3)) == params.draw(np.random.default_rng(3))
    zero = MovedRigParams().draw(np.random.default_rng(3))
    assert zero.is_zero


def test_invivo_moved_is_invivo_real_through_moved_rigs():
    moved, real = load_benchmark("invivo-moved", frames=2), load_benchmark("invivo-real", frames=2)
    assert len(moved.sequences) >= 40
    expected = MovedRigParams(
        roll_rad=math.radians(10.0), tilt_rad=math.radians(2.0), principal_point_px=30.0, baseline_mm=1.0
    )
    assert all(s.spec.moved_rig == expected for s in moved.sequences)
    for mine, theirs in zip(
        moved.sequences, real.sequences
    ):  # the realism settings and draws are invivo-real's
        assert dataclasses.replace(mine.spec, moved_rig=None) == theirs.spec and mine.seed == theirs.seed
    ranges = {key for s in moved.sequences for key in s.randomized}
    assert ranges == {key for s in real.sequences for key in s.randomized}
    changes = [sequence_rigs(s.spec, seed=s.seed)[2] for s in moved.sequences]
    assert len({c.roll_rad for c in changes}) == len(changes)  # every video its own change
    assert max(abs(math.degrees(c.roll_rad)) for c in changes) > 8.0
    assert max(max(map(abs, c.principal_offset_px)) for c in changes) > 25.0


def test_a_spec_without_the_section_renders_through_its_published_rig(tiny_spec_factory):
    sequence = load_benchmark(tiny_spec_factory(frames=1)).sequences[0]
    published, true, change = sequence_rigs(sequence.spec, seed=sequence.seed)
    assert true is published and change is None
    assert "moved_rig" not in str(sequence_fingerprint(sequence.spec, seed=sequence.seed))


def test_the_field_of_view_moves_with_the_crop():
    sensor = dataclasses.replace(
        SensorParams.in_vivo(), field_of_view=FieldOfView(centre_uv_px=(153.0, 265.0), radius_px=179.0)
    )
    change = MovedRigParams(principal_point_px=30.0).draw(np.random.default_rng(1))
    moved = _moved_field_of_view(sensor, change, (512, 256))
    du, dv = change.principal_offset_px
    assert moved.field_of_view.centre_uv_px == pytest.approx((153.0 + du, 265.0 + dv))
    assert moved.field_of_view.radius_px == 179.0 and _moved_field_of_view(sensor, None, (512, 256)) is sensor


@pytest.mark.slow
def test_a_moved_rig_video_is_rendered_through_the_true_rig_and_keeps_both(tiny_spec_factory, tmp_path):
    sequence = load_benchmark(tiny_spec_factory(frames=1, extra=MOVED + QUIET, name="moved")).sequences[0]
    path = tmp_path / "moved.h5"
    simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path)
    assert validate_sequence(path) == []
    published = cropped_hle_rig()
    with SequenceFile(path) as seq:
        rig, true_rig, change = seq.rig, seq.true_rig, seq.rig_perturbation
        frame = seq.frame(0).astype(float)
        uv = seq.truth("beam_uv_px", 0).reshape(-1, 2)
        xyz = seq.truth("beam_xyz_mm", 0).reshape(-1, 3)
        visible = seq.truth("beam_visible", 0).ravel()
        labels = seq.truth("beam_label", 0).ravel()
    # the file's rig is the published one; the true rig and the drawn change are kept beside it
    assert rig.camera == published.camera
    np.testing.assert_array_equal(rig.beams()[1], published.beams()[1])
    assert change == sequence_rigs(sequence.spec, seed=sequence.seed)[2]
    assert abs(math.degrees(change.roll_rad)) <= 10.0 and abs(math.degrees(change.tilt_rad)) <= 2.0
    assert max(map(abs, change.principal_offset_px)) <= 6.0 and abs(change.baseline_change_mm) <= 1.0
    assert (
        abs(math.degrees(change.roll_rad)) > 1.0 and np.hypot(*change.principal_offset_px) > 3.0
    )  # this seed's draw: a real move
    expected = change.apply(published)
    assert true_rig.camera == expected.camera
    np.testing.assert_allclose(true_rig.beams()[1], expected.beams()[1], atol=1e-12)
    # the true dots lie on the TRUE beams and project through the TRUE camera, not the published ones
    assert visible.sum() > 30
    seen = visible
    for beams, on in ((true_rig.beams(), True), (rig.beams(), False)):
        origins, directions = beams
        off_line = np.linalg.norm(np.cross(xyz[seen] - origins[seen], directions[seen]), axis=1)
        assert (np.max(off_line) < 1e-6) if on else (np.median(off_line) > 0.2)
    np.testing.assert_allclose(true_rig.camera.project(xyz[seen]), uv[seen], atol=1e-6)
    shift = uv[seen] - rig.camera.project(xyz[seen])
    np.testing.assert_allclose(shift, np.broadcast_to(change.principal_offset_px, shift.shape), atol=1e-6)
    # and the rendered dots are where the truth says (not where the published camera would put them)
    on_folds = seen & np.isin(labels, [2, 3])
    true_errors = centroid_errors(frame, uv[on_folds])
    published_errors = centroid_errors(frame, rig.camera.project(xyz[on_folds]))
    assert len(true_errors) > 20 and np.median(true_errors) <= 0.3 and np.mean(true_errors < 0.5) > 0.9
    assert np.mean(published_errors < 0.5) < 0.2
