"""Post-processing of the rendered passes into camera frames: speckle, halo, field of view, sensor noise.

Synthetic inputs only (no renderer); fixed seeds, explicit tolerances.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import j1

from vocalgrid.simulator.postprocess import (
    FieldOfView,
    LaserLookParams,
    SensorParams,
    SpeckleBank,
    apply_blooming,
    apply_field_of_view,
    apply_halo,
    apply_speckle,
    compose_frame,
    expose,
    field_of_view_mask,
    field_of_view_weight,
    inside_field_of_view,
    quantize,
    sensor_noise,
    speckle_field,
)

SHAPE = (512, 256)  # (H, W) of the standard camera

#: A sensor without noise, black level or field of view: the frame is the rounded, scaled radiance.
CLEAN = SensorParams(shot_noise=False, read_noise_e=0.0, black_level_dn=0.0, field_of_view=None)
#: No speckle, no halo.
PLAIN = LaserLookParams(speckle_contrast=0.0, halo_strength=0.0)


def gaussian_dot(shape, uv_px, sigma_px, peak):
    """A Gaussian dot evaluated at the pixel centres (u = column, v = row)."""
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    r_sq = (cols - uv_px[0]) ** 2 + (rows - uv_px[1]) ** 2
    return (peak * np.exp(-r_sq / (2.0 * sigma_px**2))).astype(np.float32)


def centroid_uv(image, uv_px, half_px=12):
    """Intensity centroid (u, v) of ``image`` in a window round ``uv_px``."""
    u0, v0 = int(round(uv_px[0])), int(round(uv_px[1]))
    window_rows = slice(v0 - half_px, v0 + half_px + 1)
    window_cols = slice(u0 - half_px, u0 + half_px + 1)
    window = np.asarray(image, dtype=np.float64)[window_rows, window_cols]
    rows, cols = np.mgrid[window_rows, window_cols]
    total = window.sum()
    return np.array([(window * cols).sum() / total, (window * rows).sum() / total])


def autocovariance(field):
    """Normalised circular autocovariance of a periodic field (1 at lag 0)."""
    centred = field.astype(np.float64) - field.mean()
    power = np.abs(np.fft.fft2(centred)) ** 2
    acov = np.fft.ifft2(power).real
    return acov / acov[0, 0]


def airy_squared(lag_px, grain_px):
    """Theoretical speckle autocovariance |2 J1(x)/x|² for the pupil that gives ``grain_px``."""
    rho = 1.6163399 / (math.pi * grain_px)
    x = 2.0 * math.pi * rho * np.asarray(lag_px, dtype=float)
    return (2.0 * j1(x) / x) ** 2


def some_scene(rng):
    """A tissue gradient with a dark glottis gap and a few laser dots."""
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    tissue = 0.4 * np.exp(-((cols - 128) ** 2) / (2 * 90.0**2) - (rows - 256) ** 2 / (2 * 200.0**2))
    tissue[np.abs(cols - 128) < 6] *= 0.05
    laser = np.zeros(SHAPE, np.float32)
    for u, v in rng.uniform([20, 20], [236, 492], size=(40, 2)):
        laser += gaussian_dot(SHAPE, (u, v), 1.4, 1.2)
    return tissue.astype(np.float32), laser


# ------------------------------------------------------------------------------------------- determinism


def test_same_seed_gives_identical_bytes_and_other_seeds_differ():
    tissue, laser = some_scene(np.random.default_rng(3))
    sensor, look = SensorParams(), LaserLookParams()
    bank_a = SpeckleBank(SHAPE, grain_px=look.speckle_grain_px, rng=np.random.default_rng(11), n_fields=3)
    bank_b = SpeckleBank(SHAPE, grain_px=look.speckle_grain_px, rng=np.random.default_rng(11), n_fields=3)
    assert bank_a.fields.tobytes() == bank_b.fields.tobytes()

    def frame(bank, seed):
        rng = np.random.default_rng(seed)
        return compose_frame(tissue, laser, sensor=sensor, look=look, rng=rng, speckle_bank=bank)

    first, again = frame(bank_a, 5), frame(bank_b, 5)
    assert first.dtype == np.uint8 and first.shape == SHAPE
    assert first.tobytes() == again.tobytes()
    assert frame(bank_a, 6).tobytes() != first.tobytes()
    # without a bank the field comes from the same generator: still reproducible
    no_bank = [compose_frame(tissue, laser, sensor=sensor, look=look, rng=9) for _ in range(2)]
    assert no_bank[0].tobytes() == no_bank[1].tobytes()
    assert np.mean(no_bank[0] != compose_frame(tissue, laser, sensor=sensor, look=look, rng=10)) > 0.3


def test_inputs_are_not_modified():
    tissue, laser = some_scene(np.random.default_rng(4))
    tissue_copy, laser_copy = tissue.copy(), laser.copy()
    compose_frame(tissue, laser, sensor=SensorParams(blooming_radius_px=1.0),
                  look=LaserLookParams(laser_gain=2.0), rng=1)  # fmt: skip
    assert np.array_equal(tissue, tissue_copy) and np.array_equal(laser, laser_copy)


# ----------------------------------------------------------------------------------------------- speckle


def test_speckle_fields_have_mean_one_and_full_contrast():
    bank = SpeckleBank(SHAPE, grain_px=1.2, rng=np.random.default_rng(0), n_fields=4)
    assert bank.fields.shape == (4, *SHAPE) and bank.fields.dtype == np.float32
    assert not bank.fields.flags.writeable
    for field in bank.fields:
        assert field.min() >= 0.0
        assert field.mean() == pytest.approx(1.0, abs=1e-5)
        assert field.std() == pytest.approx(1.0, abs=0.03)  # fully developed: exponential statistics
        assert np.mean(field > 2.0) == pytest.approx(math.exp(-2.0), abs=0.01)


@pytest.mark.parametrize("contrast", [0.25, 0.7, 1.0])
def test_apply_speckle_gives_the_requested_contrast(contrast):
    bank = SpeckleBank(SHAPE, grain_px=1.2, rng=np.random.default_rng(1), n_fields=2)
    flat = np.full(SHAPE, 3.0, np.float32)
    out = apply_speckle(flat, bank.sample(np.random.default_rng(2)), contrast=contrast)
    assert out.min() >= 0.0
    assert out.mean() == pytest.approx(3.0, rel=0.01)
    assert out.std() / out.mean() == pytest.approx(contrast, rel=0.05)


@pytest.mark.parametrize("grain_px", [1.2, 3.0])
def test_speckle_grain_matches_the_autocorrelation_width(grain_px):
    rng = np.random.default_rng(21)
    fields = [speckle_field(SHAPE, grain_px=grain_px, rng=rng) for _ in range(3)]
    acov = np.mean([autocovariance(field) for field in fields], axis=0)
    lags = np.arange(1, 4)
    along_rows, along_cols = acov[lags, 0], acov[0, lags]
    expected = airy_squared(lags, grain_px)
    np.testing.assert_allclose(along_rows, expected, atol=0.04)
    np.testing.assert_allclose(along_cols, expected, atol=0.04)
    if grain_px >= 2.0:  # enough samples inside the peak to read its width off directly
        profile = 0.5 * (acov[:6, 0] + acov[0, :6])
        k = int(np.argmax(profile < 0.5))
        half_lag = (k - 1) + (profile[k - 1] - 0.5) / (profile[k - 1] - profile[k])
        assert 2.0 * half_lag == pytest.approx(grain_px, rel=0.1)


def test_bank_samples_are_shifted_fields_tied_to_the_pixel_grid():
    bank = SpeckleBank((64, 48), grain_px=1.5, rng=np.random.default_rng(5), n_fields=2)
    rng = np.random.default_rng(6)
    samples = [bank.sample(rng) for _ in range(6)]
    for sample in samples:
        assert sample.shape == (64, 48)
        assert sample.mean() == pytest.approx(1.0, abs=1e-5)
        # every sample is a flipped, circularly shifted copy of a bank field: same values, same histogram
        assert any(np.allclose(np.sort(sample, axis=None), np.sort(f, axis=None)) for f in bank.fields)
    assert len({s.tobytes() for s in samples}) == len(samples)
    assert bank.sample(np.random.default_rng(7)).tobytes() == bank.sample(np.random.default_rng(7)).tobytes()


# -------------------------------------------------------------------------------------------------- halo


@pytest.mark.parametrize("uv_px", [(120.37, 250.81), (64.5, 100.0), (200.12, 400.66)])
def test_halo_and_full_chain_keep_the_dot_centroid(uv_px):
    dot = gaussian_dot(SHAPE, uv_px, sigma_px=1.5, peak=0.8)
    before = centroid_uv(dot, uv_px)

    halo = apply_halo(dot, strength=0.3, radius_px=2.5)
    assert halo.sum() == pytest.approx(dot.sum(), rel=1e-4)  # power conserved
    assert halo.max() < dot.max()  # a glow, not a sharper dot
    assert np.abs(centroid_uv(halo, uv_px) - before).max() < 1e-3

    # full chain without noise: in-vivo look without speckle, default field of view and vignetting
    sensor = SensorParams(shot_noise=False, read_noise_e=0.0, black_level_dn=2.0)
    look = LaserLookParams(speckle_contrast=0.0, halo_strength=0.3, halo_radius_px=2.5)
    frame = compose_frame(np.zeros(SHAPE, np.float32), dot, sensor=sensor, look=look, rng=0)
    signal = np.clip(frame.astype(np.float64) - sensor.black_level_dn, 0.0, None)
    assert 100 < signal.max() < 250  # well exposed, not saturated
    assert np.abs(centroid_uv(signal, uv_px) - before).max() < 0.05


def test_blooming_conserves_charge_and_centroid():
    uv = (100.3, 200.6)
    electrons = gaussian_dot(SHAPE, uv, 1.5, 30000.0)
    bloomed = apply_blooming(electrons, full_well_e=6000.0, radius_px=2.0)
    assert bloomed.sum() == pytest.approx(electrons.sum(), rel=1e-4)
    assert bloomed.max() < electrons.max()
    assert np.abs(centroid_uv(bloomed, uv) - centroid_uv(electrons, uv)).max() < 1e-3
    assert np.array_equal(apply_blooming(electrons, full_well_e=1e6, radius_px=2.0), electrons)


# ------------------------------------------------------------------------------------------ sensor noise


def test_photon_transfer_of_sensor_noise():
    sensor = SensorParams(gain_dn_per_e=0.5, read_noise_e=3.0, black_level_dn=10.0, full_well_e=1e6,
                          poisson_exact_below_e=30.0, field_of_view=None)  # fmt: skip
    rng = np.random.default_rng(42)
    levels_e = [0.0, 2.0, 10.0, 29.0, 31.0, 100.0, 1000.0, 20000.0]  # both sides of the exact-Poisson switch
    means, variances = [], []
    for level in levels_e:
        dn = sensor_noise(np.full((256, 256), level, np.float32), sensor=sensor, rng=rng).astype(np.float64)
        means.append(dn.mean())
        variances.append(dn.var())
        predicted = sensor.gain_dn_per_e * (level * sensor.gain_dn_per_e) + sensor.read_noise_dn**2
        standard_error = math.sqrt(predicted / dn.size)
        expected_mean = sensor.black_level_dn + sensor.gain_dn_per_e * level
        assert dn.mean() == pytest.approx(expected_mean, abs=5 * standard_error)
        assert dn.var() == pytest.approx(predicted, rel=0.04)
    slope, intercept = np.polyfit(np.array(means) - sensor.black_level_dn, variances, 1)
    assert slope == pytest.approx(sensor.gain_dn_per_e, rel=0.02)
    assert intercept == pytest.approx(sensor.read_noise_dn**2, rel=0.05)


def test_photon_transfer_of_whole_frames():
    """Flat fields through compose_frame: var = K·(mean − black) + read² + 1/12 (rounding)."""
    sensor = SensorParams(exposure_e_per_unit=1000.0, gain_dn_per_e=0.25, read_noise_e=8.0,
                          black_level_dn=8.0, full_well_e=1e5, field_of_view=None)  # fmt: skip
    look = LaserLookParams()  # speckle and halo act on the (empty) laser pass only
    rng = np.random.default_rng(8)
    for radiance in [0.02, 0.1, 0.4, 0.8]:
        frame = compose_frame(np.full(SHAPE, radiance, np.float32), np.zeros(SHAPE, np.float32),
                              sensor=sensor, look=look, rng=rng).astype(np.float64)  # fmt: skip
        mean_dn = frame.mean()
        assert mean_dn == pytest.approx(sensor.black_level_dn + 0.25 * 1000.0 * radiance, abs=0.05)
        signal_dn = mean_dn - sensor.black_level_dn
        predicted = sensor.gain_dn_per_e * signal_dn + sensor.read_noise_dn**2 + 1 / 12
        assert frame.var() == pytest.approx(predicted, rel=0.04)


def test_exact_poisson_and_switches():
    exact = SensorParams(gain_dn_per_e=1.0, read_noise_e=0.0, black_level_dn=0.0, full_well_e=1e6,
                         poisson_exact_below_e=math.inf, bit_depth=16, field_of_view=None)  # fmt: skip
    dn = sensor_noise(np.full((128, 128), 3.0, np.float32), sensor=exact, rng=1)
    assert np.array_equal(dn, np.round(dn))  # integer electron counts
    assert dn.mean() == pytest.approx(3.0, abs=0.05) and dn.var() == pytest.approx(3.0, rel=0.05)
    no_shot = SensorParams(shot_noise=False, read_noise_e=0.0, black_level_dn=1.5, field_of_view=None)
    flat = np.full((8, 8), 1000.0, np.float32)
    np.testing.assert_allclose(sensor_noise(flat, sensor=no_shot, rng=1), 1.5 + 0.05 * 1000.0, rtol=1e-6)
    assert np.all(sensor_noise(np.zeros((8, 8), np.float32), sensor=exact, rng=2) == 0.0)  # Poisson(0) = 0


def test_expose_is_linear_and_non_negative():
    sensor = SensorParams(exposure_e_per_unit=200.0, field_of_view=None)
    radiance = np.array([[-1.0, 0.0, 0.5, 2.0]], np.float32)
    np.testing.assert_allclose(expose(radiance, sensor=sensor), [[0.0, 0.0, 100.0, 400.0]])


# ---------------------------------------------------------------------------------------- saturation


def test_saturation_clips_at_255():
    np.testing.assert_array_equal(quantize(np.array([[-5.0, 0.4, 0.5, 1.5, 254.6, 300.0, 1e9]])),
                                  [[0, 0, 0, 2, 255, 255, 255]])  # fmt: skip
    assert quantize(np.array([[-1.0, 5000.0]]), bit_depth=12).tolist() == [[0, 4095]]
    assert quantize(np.zeros((2, 2)), bit_depth=12).dtype == np.uint16
    uv = (128.0, 256.0)
    laser = gaussian_dot(SHAPE, uv, 1.5, 50.0)  # far above full scale
    for sensor in (CLEAN, SensorParams(), SensorParams(blooming_radius_px=1.5)):
        frame = compose_frame(np.zeros(SHAPE, np.float32), laser, sensor=sensor, look=LaserLookParams(),
                              rng=3)  # fmt: skip
        assert frame.dtype == np.uint8 and frame.max() == 255
        assert frame[int(uv[1]), int(uv[0])] == 255
    with pytest.raises(ValueError, match="NaN"):
        quantize(np.array([[np.nan]]))


# -------------------------------------------------------------------------------------- field of view


FOVS = [
    FieldOfView(),
    FieldOfView(edge_width_px=0.0, vignetting=0.0),
    FieldOfView(centre_uv_px=(140.3, 240.7), radius_px=180.25, edge_width_px=10.0, vignetting=0.5),
    FieldOfView(centre_uv_px=[100, 300], radius_fraction=0.3),
]


@pytest.mark.parametrize("fov", FOVS)
def test_inside_field_of_view_agrees_with_the_mask_at_pixel_centres(fov):
    mask = field_of_view_mask(SHAPE, fov)
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    uv_px = np.stack([cols, rows], axis=-1).astype(float)  # (u, v) = (column, row)
    assert mask.dtype == bool and mask.shape == SHAPE
    assert np.array_equal(inside_field_of_view(uv_px, fov, SHAPE), mask)
    assert 0 < mask.sum() < mask.size


@pytest.mark.parametrize("fov", FOVS)
def test_field_of_view_zeroes_the_outside(fov):
    mask = field_of_view_mask(SHAPE, fov)
    u0, v0, radius = fov.resolve(SHAPE)
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    r = np.hypot(cols - u0, rows - v0)
    weight = field_of_view_weight(SHAPE, fov)
    out = apply_field_of_view(np.full(SHAPE, 2.0, np.float32), fov)
    np.testing.assert_allclose(out, 2.0 * weight)
    unlit = r >= radius + fov.edge_width_px / 2
    assert np.all(out[unlit] == 0.0)
    assert np.all(weight[~mask] <= 0.5 + 1e-6) and np.all(weight[mask] >= 0.5 * (1 - fov.vignetting) - 1e-6)
    if fov.vignetting == 0:
        assert np.all(weight[r <= radius - fov.edge_width_px / 2] == 1.0)
    if fov.edge_width_px == 0:
        assert np.all(out[~mask] == 0.0)

    sensor = SensorParams(field_of_view=fov)
    frame = compose_frame(np.full(SHAPE, 0.5, np.float32), np.zeros(SHAPE, np.float32), sensor=sensor,
                          look=LaserLookParams(), rng=4)  # fmt: skip
    assert np.all(frame[unlit] == 0)  # blanked, no black level or read noise outside
    assert frame[mask].mean() > 50
    dark = compose_frame(np.full(SHAPE, 0.5, np.float32), np.zeros(SHAPE, np.float32),
                         sensor=SensorParams(field_of_view=dataclasses.replace(fov, blank_outside=False)),
                         look=LaserLookParams(), rng=4)  # fmt: skip
    assert dark[unlit].mean() == pytest.approx(2.0, abs=0.2)  # not blanked: black level + read noise
    assert dark[unlit].std() == pytest.approx(1.0, abs=0.2)


def test_field_of_view_edge_is_half_at_the_radius_and_nan_is_outside():
    fov = FieldOfView(centre_uv_px=(0.0, 0.0), radius_px=10.0, edge_width_px=4.0, vignetting=0.0)
    weight = field_of_view_weight((20, 20), fov)
    assert weight[0, 10] == pytest.approx(0.5, abs=1e-6) and weight[0, 8] == 1.0 and weight[0, 12] == 0.0
    assert field_of_view_mask((20, 20), fov)[0, 10]
    inside = inside_field_of_view([[10.0, 0.0], [10.01, 0.0], [np.nan, 1.0], [3.0, 4.0]], fov, (20, 20))
    assert inside.tolist() == [True, False, False, True]
    assert inside_field_of_view(np.zeros((3, 4, 2)), fov, (20, 20)).shape == (3, 4)
    assert inside_field_of_view([[1e6, -1e6], [np.nan, 0.0]], None, (20, 20)).tolist() == [True, False]
    assert FieldOfView().resolve(SHAPE) == (127.5, 255.5, pytest.approx(0.52 * 512))


def test_presets_are_valid_and_differ():
    assert SensorParams.in_vivo() == SensorParams() and LaserLookParams.in_vivo() == LaserLookParams()
    assert SensorParams.silicone() != SensorParams()
    assert LaserLookParams.silicone().halo_strength > LaserLookParams().halo_strength
    assert SensorParams().max_dn == 255 and SensorParams().read_noise_dn == pytest.approx(1.0)


# ----------------------------------------------------------------------------------- invalid parameters


@pytest.mark.parametrize(
    ("cls", "kwargs", "name"),
    [
        (FieldOfView, {"radius_px": 0.0}, "radius_px"),
        (FieldOfView, {"radius_px": -3.0}, "radius_px"),
        (FieldOfView, {"radius_fraction": 0.0}, "radius_fraction"),
        (FieldOfView, {"edge_width_px": -1.0}, "edge_width_px"),
        (FieldOfView, {"vignetting": 1.0}, "vignetting"),
        (FieldOfView, {"vignetting": -0.1}, "vignetting"),
        (FieldOfView, {"centre_uv_px": (1.0,)}, "centre_uv_px"),
        (FieldOfView, {"centre_uv_px": (1.0, math.nan)}, "centre_uv_px"),
        (FieldOfView, {"blank_outside": "yes"}, "blank_outside"),
        (SensorParams, {"exposure_e_per_unit": 0.0}, "exposure_e_per_unit"),
        (SensorParams, {"gain_dn_per_e": -0.1}, "gain_dn_per_e"),
        (SensorParams, {"full_well_e": 0.0}, "full_well_e"),
        (SensorParams, {"read_noise_e": -1.0}, "read_noise_e"),
        (SensorParams, {"read_noise_e": math.inf}, "read_noise_e"),
        (SensorParams, {"black_level_dn": -1.0}, "black_level_dn"),
        (SensorParams, {"black_level_dn": 300.0}, "black_level_dn"),
        (SensorParams, {"shot_noise": 1}, "shot_noise"),
        (SensorParams, {"poisson_exact_below_e": -1.0}, "poisson_exact_below_e"),
        (SensorParams, {"bit_depth": 0}, "bit_depth"),
        (SensorParams, {"bit_depth": 17}, "bit_depth"),
        (SensorParams, {"bit_depth": 8.0}, "bit_depth"),
        (SensorParams, {"blooming_radius_px": -1.0}, "blooming_radius_px"),
        (SensorParams, {"field_of_view": "circle"}, "field_of_view"),
        (LaserLookParams, {"speckle_contrast": 1.5}, "speckle_contrast"),
        (LaserLookParams, {"speckle_contrast": math.nan}, "speckle_contrast"),
        (LaserLookParams, {"speckle_grain_px": 0.8}, "speckle_grain_px"),
        (LaserLookParams, {"halo_strength": -0.1}, "halo_strength"),
        (LaserLookParams, {"halo_radius_px": 0.0}, "halo_radius_px"),
        (LaserLookParams, {"laser_gain": -1.0}, "laser_gain"),
        (LaserLookParams, {"laser_gain": "1"}, "laser_gain"),
    ],
)
def test_invalid_parameters_raise_value_error_naming_the_field(cls, kwargs, name):
    with pytest.raises(ValueError, match=name):
        cls(**kwargs)


def test_invalid_calls_raise_value_error():
    tissue, laser = np.zeros(SHAPE, np.float32), np.zeros(SHAPE, np.float32)
    bank = SpeckleBank((64, 64), grain_px=1.2, rng=0, n_fields=1)
    kw = {"sensor": SensorParams(), "look": LaserLookParams()}
    with pytest.raises(ValueError, match="n_fields"):
        SpeckleBank(SHAPE, grain_px=1.2, rng=0, n_fields=0)
    with pytest.raises(ValueError, match="grain_px"):
        SpeckleBank(SHAPE, grain_px=1.0, rng=0)
    with pytest.raises(ValueError, match="shape"):
        compose_frame(tissue, laser[:-1], rng=0, **kw)
    with pytest.raises(ValueError, match="speckle_bank.shape"):
        compose_frame(tissue, laser, rng=0, speckle_bank=bank, **kw)
    with pytest.raises(ValueError, match="grain_px"):
        compose_frame(tissue[:64, :64], laser[:64, :64], rng=0, speckle_bank=bank, sensor=SensorParams(),
                      look=LaserLookParams(speckle_grain_px=2.0))  # fmt: skip
    with pytest.raises(ValueError, match="rng"):
        compose_frame(tissue, laser, rng=None, **kw)
    with pytest.raises(ValueError, match="finite"):
        compose_frame(tissue, np.full(SHAPE, np.nan, np.float32), rng=0, **kw)
    with pytest.raises(ValueError, match="contrast"):
        apply_speckle(laser, laser, contrast=2.0)
    with pytest.raises(ValueError, match="uv_px"):
        inside_field_of_view(np.zeros((4, 3)), FieldOfView(), SHAPE)
    with pytest.raises(ValueError, match="2-D"):
        expose(np.zeros(5), sensor=SensorParams())


def test_tissue_softening_keeps_the_light_on_its_side_of_the_glottis_rim():
    from vocalgrid.simulator.postprocess import soften_tissue

    def soft_at(image, glottis):
        return soften_tissue(image, strength=0.7, radius_px=4.0, glottis=glottis)[10, 10]

    tissue = np.full((64, 64), 0.5, np.float32)
    glottis = np.zeros(tissue.shape, bool)
    glottis[20:44, 30:34] = True
    tissue[glottis] = 0.02
    tissue[10, 10] = 5.0  # a highlight far from the glottis
    soft = soften_tissue(tissue, strength=0.7, radius_px=4.0, glottis=glottis)
    # no light crosses the rim: the glottis stays as dark as it was, the tissue beside it as bright
    np.testing.assert_allclose(soft[glottis], 0.02, rtol=1e-5)
    np.testing.assert_allclose(soft[30, 26], 0.5, rtol=1e-4)
    # a highlight spreads into a glow and keeps its power (up to the border)
    assert soft[10, 10] < 0.5 * 5.0 and soft[10, 14] > 0.5
    assert soft.sum() == pytest.approx(tissue.sum(), rel=1e-3)
    # without a glottis it is the halo's plain blur: the dark slit is filled by its surroundings
    plain = soften_tissue(tissue, strength=0.7, radius_px=4.0)
    assert plain[glottis].mean() > 0.1
    # a specular highlight (above the highlight level) stays sharp: only the light below it is softened
    sharp = soften_tissue(tissue, strength=0.7, radius_px=4.0, glottis=glottis, highlight_level=1.0)
    assert sharp[10, 10] == pytest.approx(4.0 + soft_at(tissue.clip(max=1.0), glottis), rel=1e-4)
    assert sharp.sum() == pytest.approx(tissue.sum(), rel=1e-3)
    with pytest.raises(ValueError, match="strength"):
        soften_tissue(tissue, strength=1.5, radius_px=4.0)


def test_veiling_glare_lifts_a_dark_slit_and_keeps_the_power():
    from vocalgrid.simulator.postprocess import FieldOfView

    tissue = np.full((128, 96), 0.4, np.float32)
    tissue[40:90, 46:50] = 0.0  # a black glottis
    laser = np.zeros_like(tissue)
    quiet = dict(shot_noise=False, read_noise_e=0.0, black_level_dn=0.0, auto_exposure_target=None,
                 field_of_view=FieldOfView(radius_px=1e4, vignetting=0.0))  # fmt: skip
    look = LaserLookParams(speckle_contrast=0.0, halo_strength=0.0)
    plain = compose_frame(tissue, laser, sensor=SensorParams(**quiet), look=look, rng=0).astype(float)
    glare = compose_frame(
        tissue,
        laser,
        sensor=SensorParams(**quiet, veiling_glare=0.1, veiling_glare_px=20.0),
        look=look,
        rng=0,
    ).astype(float)
    assert plain[60, 47] == 0
    ring = glare[60, 30]
    assert 0.05 * ring < glare[60, 47] < 0.15 * ring  # ≈ g × the surroundings
    assert glare[20:108, 20:76].sum() == pytest.approx(plain[20:108, 20:76].sum(), rel=0.02)
    with pytest.raises(ValueError, match="veiling_glare"):
        SensorParams(veiling_glare=1.0)


def _dot_grid(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A laser-pass-like image: jittered dots of σ 1.1 px, 8.7 px apart, of random power; (H, W) float32."""
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    image = np.zeros(shape, np.float32)
    for cy in np.arange(6.0, shape[0] - 4, 8.7):
        for cx in np.arange(6.0, shape[1] - 4, 8.7):
            y0, x0 = cy + rng.uniform(-2, 2), cx + rng.uniform(-2, 2)
            image += rng.uniform(0.5, 1.5) * np.exp(-((yy - y0) ** 2 + (xx - x0) ** 2) / (2 * 1.1**2)).astype(
                np.float32
            )
    return image


@pytest.mark.parametrize("border", ["constant", "replicate"])
def test_smooth_blur_matches_the_full_resolution_gaussian(border):
    """_smooth_blur (block-average, blur, bilinear back, for σ ≥ 6 px) against cv2.GaussianBlur: exact below
    6 px; within 1.2e-2 of the peak on noise, 6e-3 on a dot grid (2.5e-3 at the glare's σ ≥ 25 px; on the
    rendered invivo-real glare 7.6e-4); a constant stays constant."""
    import cv2

    from vocalgrid.simulator.postprocess import _smooth_blur

    mode = {"constant": cv2.BORDER_CONSTANT, "replicate": cv2.BORDER_REPLICATE}[border]
    rng = np.random.default_rng(0)
    noise = rng.random((96, 128), dtype=np.float32)
    dots = _dot_grid((96, 128), rng)
    for sigma in (2.0, 5.9, 6.0, 9.5, 16.0, 25.0, 40.0):
        for name, image, bound in (("noise", noise, 1.2e-2), ("dots", dots, 2.5e-3 if sigma >= 25 else 6e-3)):
            exact = cv2.GaussianBlur(image, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=mode)
            fast = _smooth_blur(image, sigma, border=mode)
            assert fast.shape == image.shape and fast.dtype == np.float32
            if sigma < 6.0:
                np.testing.assert_array_equal(fast, exact)
            else:
                assert np.abs(fast - exact).max() <= bound * exact.max(), (name, sigma)
                assert fast.sum() == pytest.approx(exact.sum(), rel=2e-3), (name, sigma)
    if mode == cv2.BORDER_REPLICATE:
        for sigma in (6.0, 16.0, 40.0):
            np.testing.assert_allclose(
                _smooth_blur(np.full((50, 70), 3.0, np.float32), sigma, border=mode), 3.0, rtol=1e-6
            )


def test_smooth_blur_of_a_lone_point_moves_it_at_most_to_its_block_centre():
    """What block averaging costs on a peaked image: a single bright pixel is blurred about its b × b
    block's centre (at most (b − 1) / 2 px off: 0.5 px from σ = 6 px, 1.5 px from 16 px), so the error there
    is up to about (b − 1) / (2σ) of the blurred peak; its power is kept."""
    import cv2

    from vocalgrid.simulator.postprocess import _smooth_blur

    yy = np.mgrid[:200, :200][0]
    for sigma, b in ((6.0, 2), (16.0, 4)):
        for row in (100, 101, 102, 103):
            image = np.zeros((200, 200), np.float32)
            image[row, 97] = 1.0
            exact = cv2.GaussianBlur(
                image, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT
            )
            fast = _smooth_blur(image, sigma, border=cv2.BORDER_CONSTANT)
            assert fast.sum() == pytest.approx(1.0, rel=1e-4)
            shift = (fast * yy).sum() / fast.sum() - row
            assert abs(shift) <= (b - 1) / 2 + 1e-3, (sigma, row, shift)
            assert np.abs(fast - exact).max() <= 0.1 * exact.max(), (sigma, row)
