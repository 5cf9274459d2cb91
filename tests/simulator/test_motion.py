"""Kinematic motion: periodicity, measured mucosal and vertical phase lags, contact clamping, asymmetry,
jitter/shimmer determinism, onset ramp, glottal width and area."""

import math

import numpy as np
import pytest

from vocalgrid.simulator.anatomy import LarynxParams, build_larynx
from vocalgrid.simulator.motion import FoldMotion, KinematicModel, MotionParams

SAMPLES_PER_CYCLE = 64


@pytest.fixture(scope="module")
def larynx():
    return build_larynx(LarynxParams(ap_spacing_mm=0.5))


@pytest.fixture(scope="module")
def open_larynx():
    """Folds 2 mm from the midline: a 1 mm vibration never reaches contact, so displacements are unclamped."""
    return build_larynx(LarynxParams(ap_spacing_mm=0.5, anterior_half_gap_mm=2.0, posterior_half_gap_mm=2.0))


def vertex_index(fold, landmark: str, y_mm: float) -> int:
    """Index of the ring vertex at the named profile landmark in the row nearest ``y_mm``."""
    n_profile = fold.ring_shape[1]
    row = int(np.argmin(np.abs(fold.ap_rows_mm - y_mm)))
    s = getattr(fold.profile.landmarks(), landmark).s_mm
    column = int(np.argmin(np.abs(fold.profile_s_mm[:n_profile] - s)))
    assert abs(fold.profile_s_mm[column] - s) < 1e-12
    return row * n_profile + column


def one_cycle(f0_hz: float) -> np.ndarray:
    return np.arange(SAMPLES_PER_CYCLE) / (SAMPLES_PER_CYCLE * f0_hz)


def fundamental(signal: np.ndarray) -> complex:
    """Complex amplitude of the first harmonic of a signal sampled over exactly one period."""
    return np.fft.rfft(signal)[1]


def lag_rad(leading: np.ndarray, lagging: np.ndarray) -> float:
    """How far ``lagging`` is behind ``leading`` (rad, in (−π, π]), from the FFT phase at the fundamental."""
    return float(np.angle(fundamental(leading) / fundamental(lagging)))


def test_defaults_follow_the_domain_digest():
    params = MotionParams()
    assert 100 <= params.left.f0_hz <= 250 and params.left == params.right
    assert params.left.lateral_amplitude_mm == pytest.approx(1.0)
    assert 0.5 <= params.left.vertical_amplitude_mm <= 1.0
    assert params.fps == 4000.0
    assert math.degrees(params.mucosal_phase_lag_rad) == pytest.approx(72.0)
    np.testing.assert_allclose(params.frame_times_s(3), [0.0, 0.00025, 0.0005])


def test_motion_is_periodic_at_f0_without_jitter(larynx):
    model = KinematicModel(MotionParams.symmetric(FoldMotion(f0_hz=150.0)))
    t = np.array([0.0, 0.0011, 0.0047])
    for fold in (larynx.left_fold, larynx.right_fold):
        now, later = model.deform(fold, t), model.deform(fold, t + 1 / 150.0)
        np.testing.assert_allclose(later.vertices_mm, now.vertices_mm, atol=1e-9)
        np.testing.assert_array_equal(later.contact, now.contact)
        half = model.deform(fold, t + 0.5 / 150.0)
        assert np.abs(half.vertices_mm - now.vertices_mm).max() > 0.5  # it does move


@pytest.mark.parametrize("set_lag_rad", [0.6, 0.4 * math.pi, 2.0])
def test_measured_mucosal_lag_between_inferior_and_superior_margin(open_larynx, set_lag_rad):
    params = MotionParams(mucosal_phase_lag_rad=set_lag_rad)
    model = KinematicModel(params)
    fold = open_larynx.left_fold
    t = one_cycle(params.left.f0_hz)
    x = model.deform(fold, t).vertices_mm[..., 0] - fold.vertices_mm[:, 0]
    inferior = x[:, vertex_index(fold, "entrance_tangent", fold.length_mm / 2)]
    superior = x[:, vertex_index(fold, "superior_medial", fold.length_mm / 2)]
    assert lag_rad(inferior, superior) == pytest.approx(set_lag_rad, abs=1e-9)
    assert np.abs(inferior).max() > 0.9  # a full-amplitude signal at mid-length, not noise


def test_mucosal_wave_travels_up_and_then_laterally(open_larynx):
    model = KinematicModel()
    fold = open_larynx.left_fold
    t = one_cycle(model.params.left.f0_hz)
    x = model.deform(fold, t).vertices_mm[..., 0] - fold.vertices_mm[:, 0]
    n_profile = fold.ring_shape[1]
    row = int(np.argmin(np.abs(fold.ap_rows_mm - fold.length_mm / 2)))
    marks = fold.profile.landmarks()
    s = fold.profile_s_mm[:n_profile]
    # From the inferior margin up the medial surface and 2 mm out over the superior surface.
    path = (s <= marks.entrance_tangent.s_mm) & (s >= marks.superior_medial.s_mm - 2.0)
    signals = x[:, row * n_profile + np.flatnonzero(path)]
    spectrum = np.fft.rfft(signals, axis=0)[1]
    phase = np.unwrap(np.angle(spectrum[::-1]))  # ordered from inferior to lateral
    assert np.all(np.diff(phase) < 0)  # every point lags the one below / medial to it
    # Beyond the taper the superior surface and the lateral wall do not move at all.
    still = s < marks.superior_medial.s_mm - model.params.superior_taper_mm
    assert np.abs(x[:, row * n_profile + np.flatnonzero(still)]).max() == 0.0


@pytest.mark.parametrize("vertical_lag_rad", [math.radians(75.0), 1.0])
def test_vertical_motion_lags_the_lateral_motion(open_larynx, vertical_lag_rad):
    params = MotionParams(vertical_phase_lag_rad=vertical_lag_rad)
    model = KinematicModel(params)
    fold = open_larynx.right_fold
    t = one_cycle(params.right.f0_hz)
    moved = model.deform(fold, t).vertices_mm - fold.vertices_mm
    index = vertex_index(fold, "medial_tip", fold.length_mm / 2)
    lateral = fold.side * moved[:, index, 0]  # away from the midline
    vertical = moved[:, index, 2]
    assert lag_rad(lateral, vertical) == pytest.approx(vertical_lag_rad, abs=1e-9)
    envelope = math.sin(math.pi * fold.ap_y_mm[index] / fold.length_mm)
    assert np.ptp(vertical) == pytest.approx(2 * params.right.vertical_amplitude_mm * envelope, rel=0.01)


def test_contact_is_clamped_at_the_midline_and_reported(larynx):
    model = KinematicModel()
    t = model.params.frame_times_s(SAMPLES_PER_CYCLE)
    for fold in (larynx.left_fold, larynx.right_fold):
        state = model.deform(fold, t)
        lateral = fold.side * state.vertices_mm[..., 0]
        assert lateral.min() >= 0.0  # no vertex crosses x = 0
        assert state.contact.any(axis=1).sum() >= 5  # several frames of closure
        assert not state.contact.all(axis=1).any()
        np.testing.assert_array_equal(lateral[state.contact], 0.0)
        unclamped = fold.side * fold.vertices_mm[:, 0] + model.displacement_mm(fold, t).lateral_mm
        np.testing.assert_array_equal(state.contact, unclamped < 0.0)
        np.testing.assert_allclose(lateral[~state.contact], unclamped[~state.contact], atol=1e-12)


def test_contact_margin_keeps_the_folds_apart(larynx):
    model = KinematicModel(MotionParams(contact_margin_mm=0.02))
    t = model.params.frame_times_s(SAMPLES_PER_CYCLE)
    left = model.deform(larynx.left_fold, t).vertices_mm[..., 0]
    right = model.deform(larynx.right_fold, t).vertices_mm[..., 0]
    assert left.min() == pytest.approx(0.02) and right.max() == pytest.approx(-0.02)


def test_fold_ends_and_lateral_wall_stay_put(larynx):
    model = KinematicModel()
    fold = larynx.left_fold
    moved = model.deform(fold, model.params.frame_times_s(20)).vertices_mm
    ends = np.isin(fold.ap_y_mm, [0.0, fold.length_mm])
    np.testing.assert_allclose(
        moved[:, ends], np.broadcast_to(fold.vertices_mm[ends], moved[:, ends].shape), atol=1e-12
    )
    lateral_wall = fold.profile_s_mm >= fold.profile.landmarks().inferior_lateral.s_mm
    assert np.abs(moved[:, lateral_wall] - fold.vertices_mm[lateral_wall]).max() == 0.0


def test_cross_section_does_not_fold_over(open_larynx):
    params = MotionParams.symmetric(FoldMotion(lateral_amplitude_mm=1.2, vertical_amplitude_mm=1.2))
    model = KinematicModel(params)
    fold = open_larynx.left_fold
    n_ap, n_profile = fold.ring_shape
    moved = model.deform(fold, one_cycle(params.left.f0_hz)).vertices_mm[:, : fold.ring_count]
    rows = moved.reshape(len(moved), n_ap, n_profile, 3)[..., [0, 2]]
    rest = fold.vertices_mm[: fold.ring_count].reshape(n_ap, n_profile, 3)[..., [0, 2]]
    edge = np.roll(rows, -1, axis=2) - rows
    rest_edge = np.roll(rest, -1, axis=1) - rest
    assert np.einsum("tjik,jik->tji", edge, rest_edge).min() > 0  # no profile edge reverses


def test_amplitude_asymmetry(open_larynx):
    params = MotionParams(
        left=FoldMotion(lateral_amplitude_mm=1.0), right=FoldMotion(lateral_amplitude_mm=0.4)
    )
    model = KinematicModel(params)
    t = one_cycle(params.left.f0_hz)
    spans = []
    for fold in (open_larynx.left_fold, open_larynx.right_fold):
        x = model.deform(fold, t).vertices_mm[:, vertex_index(fold, "medial_tip", fold.length_mm / 2), 0]
        spans.append(np.ptp(x))
    assert spans[1] / spans[0] == pytest.approx(0.4, rel=1e-9)


def test_phase_asymmetry(open_larynx):
    params = MotionParams(right=FoldMotion(phase_lag_rad=0.5))
    model = KinematicModel(params)
    t = one_cycle(params.left.f0_hz)
    signals = []
    for fold in (open_larynx.left_fold, open_larynx.right_fold):
        index = vertex_index(fold, "medial_tip", fold.length_mm / 2)
        signals.append(
            fold.side * (model.deform(fold, t).vertices_mm[:, index, 0] - fold.vertices_mm[index, 0])
        )
    assert lag_rad(signals[0], signals[1]) == pytest.approx(0.5, abs=1e-9)


def test_f0_asymmetry(open_larynx):
    params = MotionParams(left=FoldMotion(f0_hz=120.0), right=FoldMotion(f0_hz=150.0))
    model = KinematicModel(params)
    t = np.linspace(0.0, 0.01, 7)
    left, right = open_larynx.left_fold, open_larynx.right_fold
    np.testing.assert_allclose(
        model.deform(left, t + 1 / 120).vertices_mm, model.deform(left, t).vertices_mm, atol=1e-9
    )
    np.testing.assert_allclose(
        model.deform(right, t + 1 / 150).vertices_mm, model.deform(right, t).vertices_mm, atol=1e-9
    )
    assert (
        np.abs(model.deform(right, t + 1 / 120).vertices_mm - model.deform(right, t).vertices_mm).max() > 0.1
    )


def test_same_seed_same_motion_and_jitter_statistics(larynx):
    params = MotionParams(jitter_fraction=0.02, shimmer_fraction=0.1)
    t = params.frame_times_s(30) + 0.2
    runs = [KinematicModel(params, duration_s=10.0, rng=np.random.default_rng(seed)) for seed in (7, 7, 8)]
    moved = [run.deform(larynx.left_fold, t).vertices_mm for run in runs]
    np.testing.assert_array_equal(moved[0], moved[1])
    assert np.abs(moved[0] - moved[2]).max() > 1e-3
    # The realised periods scatter by the set jitter (≈1200 cycles: the estimate is good to a few %).
    periods = np.diff(runs[0].drive("left_fold").cycle_start_s)
    assert np.std(periods) / np.mean(periods) == pytest.approx(0.02, rel=0.1)
    assert np.mean(periods) == pytest.approx(1 / 120.0, rel=0.005)
    amplitude = runs[0].drive("left_fold").cycle_amplitude
    assert np.std(amplitude) == pytest.approx(0.1, rel=0.1)
    # Both folds share the draws, so equal F0 keeps them synchronous.
    np.testing.assert_array_equal(
        runs[0].drive("left_fold").cycle_start_s, runs[0].drive("right_fold").cycle_start_s
    )
    # Jitter breaks exact periodicity.
    late = runs[0].deform(larynx.left_fold, t + 1 / 120.0).vertices_mm
    assert np.abs(late - moved[0]).max() > 1e-3


def test_random_motion_needs_an_rng_and_a_duration():
    params = MotionParams(jitter_fraction=0.01)
    with pytest.raises(ValueError, match="rng"):
        KinematicModel(params, duration_s=1.0)
    with pytest.raises(ValueError, match="duration_s"):
        KinematicModel(params, rng=np.random.default_rng(1))
    model = KinematicModel(params, duration_s=0.1, rng=np.random.default_rng(1))
    with pytest.raises(ValueError, match="t_s"):
        model.drive("left_fold").phase_rad(0.2)


def test_onset_ramp(open_larynx):
    params = MotionParams(onset_s=0.02)
    model = KinematicModel(params)
    fold = open_larynx.left_fold
    index = vertex_index(fold, "medial_tip", fold.length_mm / 2)
    assert np.abs(model.displacement_mm(fold, 0.0).lateral_mm).max() == 0.0
    after = 0.02 + one_cycle(params.left.f0_hz)
    ramped = model.displacement_mm(fold, after).lateral_mm[:, index]
    full = KinematicModel().displacement_mm(fold, after).lateral_mm[:, index]
    np.testing.assert_allclose(ramped, full, atol=1e-12)
    assert np.abs(full).max() > 0.9
    ramp = model.drive("left_fold").amplitude_factor(np.linspace(0.0, 0.02, 50))
    assert np.all(np.diff(ramp) > 0) and ramp[-1] == pytest.approx(1.0)


def test_glottal_width_and_area(larynx):
    params = MotionParams(onset_s=0.01)
    model = KinematicModel(params)
    rows = larynx.left_fold.ap_rows_mm
    # At rest (t = 0, zero amplitude) the width is twice the prephonatory half-gap; the area is exact.
    np.testing.assert_allclose(
        model.glottal_width_mm(larynx, 0.0), 2 * larynx.params.half_gap_mm(rows), atol=1e-12
    )
    trapezoid = larynx.params.length_mm * (
        larynx.params.anterior_half_gap_mm + larynx.params.posterior_half_gap_mm
    )
    assert model.glottal_area_mm2(larynx, 0.0) == pytest.approx(trapezoid, rel=1e-12)
    # During vibration: periodic, non-negative, closing at mid-length, and consistent with the meshes.
    t = 0.02 + params.frame_times_s(SAMPLES_PER_CYCLE)
    width = model.glottal_width_mm(larynx, t)
    assert width.shape == (len(t), len(rows)) and width.min() >= 0.0
    mid = int(np.argmin(np.abs(rows - larynx.params.length_mm / 2)))
    assert width[:, mid].min() == 0.0 and width[:, mid].max() > 1.5
    np.testing.assert_allclose(model.glottal_width_mm(larynx, t + 1 / 120.0), width, atol=1e-9)
    n_ap, n_profile = larynx.left_fold.ring_shape
    brute = sum(
        np.abs(model.deform(fold, t).vertices_mm[:, : fold.ring_count, 0])
        .reshape(len(t), n_ap, n_profile)
        .min(axis=2)
        for fold in (larynx.left_fold, larynx.right_fold)
    )
    np.testing.assert_allclose(width, brute, atol=1e-12)
    area = model.glottal_area_mm2(larynx, t)
    assert area.shape == (len(t),) and area.max() > 5 * area.min() > 0.0


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: FoldMotion(f0_hz=0.0), "f0_hz"),
        (lambda: FoldMotion(lateral_amplitude_mm=-1.0), "lateral_amplitude_mm"),
        (lambda: FoldMotion(vertical_amplitude_mm=float("nan")), "vertical_amplitude_mm"),
        (lambda: MotionParams(jitter_fraction=0.5), "jitter_fraction"),
        (lambda: MotionParams(shimmer_fraction=-0.1), "shimmer_fraction"),
        (lambda: MotionParams(mucosal_phase_lag_rad=7.0), "mucosal_phase_lag_rad"),
        (lambda: MotionParams(superior_taper_mm=0.0), "superior_taper_mm"),
        (lambda: MotionParams(left=FoldMotion(f0_hz=2500.0)), "f0_hz"),
        (lambda: MotionParams(left=120.0), "left"),
    ],
)
def test_invalid_parameters_name_the_parameter(make, name):
    with pytest.raises(ValueError, match=name):
        make()
