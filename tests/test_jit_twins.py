"""The numpy twins a first run takes while a kernel is not compiled yet give the compiled
kernels' numbers bit for bit: each public function with IMUNAV_KERNELS=numpy (every twin)
against the same call compiled, on random, gappy and NaN-holding inputs, and the whole
analysis of a simulated drive (its metrics.json text)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav import _jit, deadreckon, filters, stationary
from imunav.heading import gyro_yaw
from imunav.heading._score import _max_step


def _both(monkeypatch, fn):
    monkeypatch.delenv("IMUNAV_KERNELS", raising=False)
    compiled = fn()
    monkeypatch.setenv("IMUNAV_KERNELS", "numpy")
    twin = fn()
    monkeypatch.delenv("IMUNAV_KERNELS")
    return compiled, twin


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def _signal(seed: int, n: int, nan_frac: float = 0.0):
    rng = np.random.default_rng(seed)
    t = 1.7e9 + np.cumsum(rng.uniform(0.02, 0.03, n))
    if n > 40:
        t[n // 3:] += 2.5  # a gap of 2.5 s
    x = np.cumsum(rng.normal(0.0, 0.3, n))
    if nan_frac:
        x[rng.random(n) < nan_frac] = np.nan
    return t, x


def test_twins_switch_with_the_environment(monkeypatch):
    monkeypatch.setenv("IMUNAV_KERNELS", "numpy")
    assert not _jit.compiled(filters._unwrap_kernel)
    monkeypatch.delenv("IMUNAV_KERNELS")
    monkeypatch.setattr(_jit, "_FIRST_RUN", [])  # this test process is no first run
    monkeypatch.setattr(_jit, "_LOCK_DIR", [])
    assert _jit.compiled(filters._unwrap_kernel)  # outside a first run: always compiled
    monkeypatch.setattr(_jit, "_FIRST_RUN", [True])  # after a first run's helper started:
    spec = next(k for k in _jit.kernels() if k.name == "imunav.filters._unwrap_kernel")
    missing = bool(_jit.missing_from_cache([spec]))
    assert _jit.compiled(filters._unwrap_kernel) is (not missing
                                                     or bool(filters._unwrap_kernel.overloads))
    twins = {k.name for k in _jit.kernels() if k.twin}
    assert {"imunav.filters._unwrap_kernel", "imunav.stationary._moving_std_kernel",
            "imunav.deadreckon._cumtrapz_kernel"} <= twins


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(8, 3000),
       nan_frac=st.sampled_from([0.0, 0.0, 0.05]))
def test_filters_and_stationary_twins(seed, n, nan_frac):
    mp = pytest.MonkeyPatch()
    try:
        t, x = _signal(seed, n)
        _, xn = _signal(seed, n, nan_frac)
        wrapped = np.mod(3.0 * x, 2 * np.pi)
        cases = {
            "unwrap": lambda: filters.unwrap(wrapped),
            "moving_average": lambda: filters.moving_average(x, 41),
            "lowpass zero-phase": lambda: filters.lowpass(x, 40.0, 0.3, zero_phase=True),
            "lowpass pair": lambda: filters._lowpass2(x, 2 * x + 1, 40.0, 0.05,
                                                      zero_phase=True),
            "moving_std": lambda: stationary.moving_std(np.column_stack([xn, x, -xn]), 21),
            "gyro_yaw": lambda: gyro_yaw(t, np.diff(x, prepend=0.0), 0.3),
            "max_step": lambda: _max_step(wrapped, 0.7),
            "cumtrapz": lambda: deadreckon._cumtrapz(t, x),
            "interp_gap": lambda: deadreckon._interp_gap(
                np.sort(t[0] - 1 + (t[-1] - t[0] + 2) * np.random.default_rng(seed).random(n)),
                t[::5].copy(), x[::5].copy(), 1.0),
        }
        for name, fn in cases.items():
            a, b = _both(mp, fn)
            if isinstance(a, tuple):
                assert all(_same(u, v) for u, v in zip(a, b, strict=True)), name
            else:
                assert _same(a, b), name
    finally:
        mp.undo()


def test_whole_analysis_is_the_same_with_every_twin(monkeypatch):
    from imunav.analyze import analyze
    from imunav.report.metrics import collect_metrics, to_json_text
    from imunav.sim import simulate

    c = simulate("circles", seed=7, duration_s=90.0)
    d = simulate("driving", seed=8, duration_s=300.0)

    def run():
        a = analyze(c.recording, d.recording, truth=d.truth)
        m = collect_metrics(a)
        m.pop("timing", None)
        return to_json_text(m)

    compiled, twin = _both(monkeypatch, run)
    strip = [ln for ln in compiled.splitlines() if "seconds" not in ln]
    strip_t = [ln for ln in twin.splitlines() if "seconds" not in ln]
    assert strip == strip_t
