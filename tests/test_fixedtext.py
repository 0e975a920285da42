"""imunav._fixedtext: whole-array %.Nf text, byte for byte Python's own formatting.

The oracle is Python's float formatting, one cell at a time (a second implementation:
David Gay's correctly rounded conversion in CPython)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav._fixedtext import fixed_table, percent_table


def _oracle(columns, decimals, nan="nan") -> bytes:
    rows = []
    for i in range(len(columns[0]) if columns else 0):
        cells = []
        for c, d in zip(columns, decimals, strict=True):
            x = float(c[i])
            cells.append(nan if x != x else f"{x:.{d}f}")
        rows.append(",".join(cells) + "\n")
    return "".join(rows).encode()


def _ties(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """Values exactly (or within an ulp of) half-way between two d-decimal numbers."""
    k = rng.integers(-10**6, 10**6, n)
    x = (k + 0.5) / 10.0**d
    return np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf),
                           (k + 0.5) * 2.0**-rng.integers(1, 12, n)])


@pytest.mark.parametrize("d", [0, 1, 2, 3, 4, 6, 9])
def test_ties_and_signs_exactly_as_python(d):
    rng = np.random.default_rng(d)
    x = np.concatenate([_ties(rng, 500, d), [0.0, -0.0, -1e-12, 1e-12, -0.4 / 10**d,
                                             0.5 / 10**d, -0.5 / 10**d, 9.5, 99.5, -999.5]])
    assert fixed_table([x], [d]) == _oracle([x], [d])


def test_drive_like_table_and_nan_text():
    rng = np.random.default_rng(0)
    n = 20_000
    cols = [np.arange(n) * 0.025, 1.711303183e9 + np.arange(n) * 0.025,
            rng.uniform(-180, 180, n), rng.normal(0, 1e-3, n), 3.3e5 + rng.normal(0, 1e3, n),
            4.69e6 + rng.normal(0, 1e3, n)]
    cols[2][::7] = np.nan
    cols[3][::5] = -0.0
    dec = [4, 6, 3, 4, 3, 3]
    for nan in ("", "nan", "NaN"):
        got = fixed_table(cols, dec, nan=nan)
        assert got == _oracle(cols, dec, nan)
        assert got == percent_table(cols, dec, nan=nan)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.floats(-1e7, 1e7), st.integers(-10**6, 10**6).map(lambda k: k / 8)),
                min_size=1, max_size=40),
       st.integers(0, 8))
def test_any_float_as_python(values, d):
    x = np.asarray(values, float)
    assert fixed_table([x, -x], [d, 3], nan="") == _oracle([x, -x], [d, 3], "")


def test_huge_values_take_the_general_route():
    x = np.array([1e300, -2.5e17, 3.0, np.inf, -np.inf, np.nan])
    assert fixed_table([x], [4]) == _oracle([x], [4])


def test_bad_calls():
    assert fixed_table([], []) == b""
    assert fixed_table([np.zeros(0)], [3]) == b""
    with pytest.raises(ValueError, match="decimal counts"):
        fixed_table([np.zeros(3)], [3, 4])
    with pytest.raises(ValueError, match="equally long"):
        fixed_table([np.zeros(3), np.zeros(4)], [3, 4])
    with pytest.raises(ValueError, match="0..15"):
        fixed_table([np.zeros(3)], [16])
