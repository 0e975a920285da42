"""imunav._stats.median: the same value as np.median, bit for bit (oracle: numpy)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav._stats import median


@pytest.mark.parametrize("n", [19_999, 20_000, 20_001, 100_000, 1_000_001])
@pytest.mark.parametrize("kind", ["normal", "ties", "sorted", "reversed", "steps", "ints"])
def test_median_equals_numpy(n, kind):
    rng = np.random.default_rng(n)
    x = {
        "normal": lambda: rng.normal(0.0, 1.0, n),
        "ties": lambda: np.round(rng.normal(0.0, 1.0, n), 1),  # many equal middle values
        "sorted": lambda: np.sort(rng.exponential(1.0, n)),
        "reversed": lambda: np.sort(rng.exponential(1.0, n))[::-1].copy(),
        "steps": lambda: np.where(rng.random(n) < 0.5, 0.025, 0.0250001),  # two values
        "ints": lambda: rng.integers(0, 7, n),
    }[kind]()
    assert median(x) == np.median(x)


@pytest.mark.parametrize("where", [0, 7, 500_000, -1])
def test_nan_anywhere_gives_nan(where):
    x = np.random.default_rng(1).normal(size=1_000_000)
    x[where] = np.nan
    assert np.isnan(median(x)) and np.isnan(np.median(x))


def test_a_strided_sample_that_misses_the_middle_falls_back():
    # every sampled value (stride n // 2000) is huge, the rest tiny: the bracket is wrong
    n = 200_000
    x = np.zeros(n)
    x[:: n // 2000] = 1e9
    assert median(x) == np.median(x) == 0.0


@settings(max_examples=40, deadline=None)
@given(st.integers(20_000, 60_000), st.integers(0, 2**32 - 1), st.floats(0.0, 0.9))
def test_median_equals_numpy_on_lumpy_data(n, seed, frac_const):
    rng = np.random.default_rng(seed)
    x = rng.standard_cauchy(n)
    x[rng.random(n) < frac_const] = rng.choice([-1.0, 0.0, 3.0])
    assert median(x) == np.median(x)
