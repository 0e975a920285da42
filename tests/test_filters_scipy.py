"""The scipy-free filters of a warm run (imunav.filters: ``butter2_sos``, ``sosfiltfilt2``,
``lfilter1``; imunav._signals: ``_lowpass``, ``cumulative_trapezoid``) against scipy itself,
bit for bit, on random signals of every length the callers meet; and the warm simulation
and low-pass never importing ``scipy.signal`` / ``scipy.integrate``."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, signal

from imunav import _jit, _signals, filters


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


@pytest.fixture(scope="module", autouse=True)
def _kernels_compiled():
    """The kernels compiled in this process, so that the functions call them and not their
    twin (scipy itself: a test against scipy would then prove nothing)."""
    for k in _jit.kernels(["imunav.filters"]):
        if k.name in ("imunav.filters._lfilter1_kernel",
                      "imunav.filters._biquad_filtfilt_kernel"):
            k.compile(k.argtypes)
    assert filters._ready(filters._lfilter1_kernel)
    assert filters._ready(filters._biquad_filtfilt_kernel)


@settings(max_examples=300, deadline=None)
@given(wn=st.floats(1e-5, 0.99999, allow_nan=False))
def test_butter2_sos_is_scipys(wn):
    assert _same(filters.butter2_sos(wn), signal.butter(2, wn, output="sos"))


@pytest.mark.parametrize("wn", [0.5 / 20.0, 1.0 / 20.0, 0.2 / 20.0, 0.05, 1e-4, 0.5, 0.9999])
def test_butter2_sos_at_the_analysis_cutoffs(wn):
    assert _same(filters.butter2_sos(wn), signal.butter(2, wn, output="sos"))


def _x(seed: int, n: int, k: int | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (n,) if k is None else (n, k)
    return np.cumsum(rng.normal(0.0, 1.0, shape), axis=0) + rng.normal(0.0, 5.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(10, 5000),
       wn=st.floats(1e-3, 0.95, allow_nan=False))
def test_sosfiltfilt2_is_scipys(seed, n, wn):
    x = _x(seed, n)
    sos = signal.butter(2, wn, output="sos")
    assert _same(filters.sosfiltfilt2(sos, x), signal.sosfiltfilt(sos, x))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 3000), k=st.sampled_from([None, 1, 2, 3]),
       phi=st.floats(-0.999, 0.999, allow_nan=False), steady=st.booleans(),
       b0=st.sampled_from([1.0, 0.3, 0.025, 1e-3]))
def test_lfilter1_is_scipys(seed, n, k, phi, steady, b0):
    x = _x(seed, n, k)
    a1 = -phi
    got = filters.lfilter1(x, b0, a1, steady=steady)
    if n == 0:
        assert got.shape == x.shape
        return
    if steady:
        zi = signal.lfilter_zi([b0], [1.0, a1])
        want = signal.lfilter([b0], [1.0, a1], x, axis=0,
                              zi=(zi * x[:1]) if k is not None else zi * x[0])[0]
    else:
        want = signal.lfilter([b0], [1.0, a1], x, axis=0)
    assert _same(got, want)


def test_lfilter1_with_nan_and_inf_is_scipys():
    x = _x(3, 400, 2)
    x[10, 0] = np.nan
    x[50, 1] = np.inf
    assert _same(filters.lfilter1(x, 1.0, -0.9), signal.lfilter([1.0], [1.0, -0.9], x, axis=0))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(16, 4000),
       cutoff=st.floats(0.01, 19.0, allow_nan=False))
def test_lowpass_is_butter_sosfiltfilt(seed, n, cutoff):
    """``_signals._lowpass`` (1-D: the kernels; 2-D: scipy) against the scipy calls it
    replaces."""
    dt = 0.025
    x = _x(seed, n)
    sos = signal.butter(2, cutoff / (0.5 / dt), output="sos")
    assert _same(_signals._lowpass(x, cutoff, dt), signal.sosfiltfilt(sos, x, axis=0))
    x2 = _x(seed, n, 3)
    assert _same(_signals._lowpass(x2, cutoff, dt), signal.sosfiltfilt(sos, x2, axis=0))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 3000))
def test_cumulative_trapezoid_is_scipys(seed, n):
    rng = np.random.default_rng(seed)
    t = 1.7e9 + np.cumsum(rng.uniform(0.01, 0.05, n))
    y = rng.normal(0.0, 3.0, n)
    y[rng.random(n) < 0.02] = np.nan
    assert _same(_signals.cumulative_trapezoid(y, t, initial=0.0),
                 integrate.cumulative_trapezoid(y, t, initial=0))


def test_cumulative_trapezoid_refuses_what_it_does_not_do():
    with pytest.raises(ValueError):
        _signals.cumulative_trapezoid(np.ones(3), np.arange(3.0), initial=1.0)
    with pytest.raises(ValueError):
        _signals.cumulative_trapezoid(np.ones(0), np.ones(0))


def test_warm_simulation_and_lowpass_import_no_scipy_signal(tmp_path):
    """With the kernels in numba's cache (a warm run), the simulator, the low-pass and the
    integrations never import ``scipy.signal`` or ``scipy.integrate`` (a second of every
    command's start-up); nor with every twin (``IMUNAV_KERNELS=numpy``: what a first run
    takes while the kernels are not compiled)."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from imunav import _jit, filters, _signals\n"
        "from imunav.sim import simulate\n"
        "for k in _jit.kernels(['imunav.filters']):\n"
        "    k.compile(k.argtypes)\n"
        "if sys.argv[1] == 'run':\n"
        "    simulate('circles', seed=0, duration_s=60.0)\n"
        "    _signals._lowpass(np.cumsum(np.ones(500)), 1.0, 0.025)\n"
        "    filters.lowpass(np.cumsum(np.ones(500)), 40.0, 0.3, zero_phase=True)\n"
        "    filters._lowpass2(np.ones(500), np.ones(500), 40.0, 0.3, zero_phase=True)\n"
        "    _signals.cumulative_trapezoid(np.ones(5), np.arange(5.0))\n"
        "    bad = [m for m in ('scipy.signal', 'scipy.integrate') if m in sys.modules]\n"
        "    print('IMPORTED', bad)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    for what in ("fill", "run"):  # the first process fills the cache, the second is warm
        out = subprocess.run([sys.executable, "-c", code, what], env=env, capture_output=True,
                             text=True, check=True)
    assert "IMPORTED []" in out.stdout, out.stdout + out.stderr
    twins = code.replace("for k in _jit.kernels(['imunav.filters']):\n    k.compile(k.argtypes)\n",
                         "")
    assert twins != code
    out = subprocess.run([sys.executable, "-c", twins, "run"], capture_output=True, text=True,
                         check=True, env={**env, "IMUNAV_KERNELS": "numpy"})
    assert "IMPORTED []" in out.stdout, out.stdout + out.stderr
