"""The toolkit's shared numeric helpers and checks (one copy each): Otsu's threshold, the rng argument."""

import numpy as np
import pytest

from vocalgrid.toolkit.checks import as_generator
from vocalgrid.toolkit._numerics import OTSU_BINS, otsu_threshold


def test_otsu_splits_two_populations_between_them():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(10.0, 1.0, 500), rng.normal(50.0, 2.0, 300)])
    split = otsu_threshold(values)
    assert 10.0 < split < 50.0  # in the gap between them (the first edge past the lower one, all equal there)
    assert np.sum(values >= split) == 300


@pytest.mark.parametrize("values", [np.full(7, 3.0), np.array([]), np.full((4, 4), 200, np.uint8)])
def test_otsu_has_no_split_of_a_constant_or_empty_sample(values):
    assert otsu_threshold(values) is None


def test_otsu_takes_the_bins_it_is_given():
    values = np.array([0.0, 0.1, 0.2, 10.0])
    assert OTSU_BINS == 128
    assert otsu_threshold(values, bins=2) == pytest.approx(5.0)
    assert otsu_threshold(values.astype(np.float32)) == otsu_threshold(
        values.astype(np.float32), bins=OTSU_BINS
    )


def test_as_generator_takes_generators_seeds_and_none():
    generator = np.random.default_rng(3)
    assert as_generator(generator) is generator
    assert as_generator(5).integers(1000) == np.random.default_rng(5).integers(1000)
    assert as_generator(np.int64(5)).integers(1000) == np.random.default_rng(5).integers(1000)
    assert isinstance(as_generator(None), np.random.Generator)
    assert isinstance(as_generator(np.random.SeedSequence(1)), np.random.Generator)


@pytest.mark.parametrize("bad", [True, 1.5, "7", [1, 2]])
def test_as_generator_refuses_other_values_naming_the_parameter(bad):
    with pytest.raises(ValueError, match="seed_rng must be"):
        as_generator(bad, "seed_rng")


def test_as_generator_can_refuse_none():
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator or an integer seed, got None"):
        as_generator(None, allow_none=False)


def test_otsu_has_no_split_of_a_float32_sample_a_few_rounding_steps_wide():
    low = np.float32(1.0)
    high = np.nextafter(np.nextafter(low, np.float32(2)), np.float32(2))
    assert otsu_threshold(np.array([low] * 10 + [high] * 10, np.float32)) is None
