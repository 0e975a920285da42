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
            "lowpass causal": lambda: filters.lowpass(x, 40.0, 0.3),
            "lfilter1 (N, 3) from rest": lambda: filters.lfilter1(
                np.column_stack([xn, x, -x]), 1.0, -0.97),
            "lfilter1 (N,) steady": lambda: filters.lfilter1(xn, 0.025, -0.975, steady=True),
            "sosfiltfilt2": lambda: (filters.sosfiltfilt2(filters.butter2_sos(0.05), xn)
                                     if n > 9 else filters.unwrap(wrapped)),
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


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(40, 3000),
       nan_frac=st.sampled_from([0.0, 0.0, 0.05]))
def test_heading_and_dead_reckoning_twins(seed, n, nan_frac):
    """The heading's angle passes, its block statistics and disturbance weights, and the
    dead reckoning's track and lab comparison: the twins give the kernels' numbers (bit for
    bit; the circular sums, correctly rounded against Neumaier-compensated, to 1e-12)."""
    from imunav.heading import _angles, _yaw
    from imunav.heading._complementary import disturbance_weights

    mp = pytest.MonkeyPatch()
    try:
        rng = np.random.default_rng(seed)
        t, x = _signal(seed, n)
        _, xn = _signal(seed + 1, n, nan_frac)
        big = x * 50.0  # many turns: every branch of the kernel's wrap
        w = rng.random(n) - 0.3
        mag = np.column_stack([2e-5 * np.cos(x), -2e-5 * np.sin(x), 4e-5 + 1e-6 * xn])
        mag[rng.random(n) < 0.02] *= 1.5  # disturbed samples
        g3 = np.column_stack([xn * 1e-3, x * 1e-3, 0.001 + 0.0 * x])
        gyro = np.gradient(x, t)
        psi = x * 0.1
        acc = rng.normal(0.0, 0.2, n)
        e_i, n_i = np.cumsum(rng.normal(0, 1, n)), np.cumsum(rng.normal(0, 1, n))
        e_i[rng.random(n) < 0.05] = np.nan
        sp = np.abs(rng.normal(1.0, 1.0, n))
        only = rng.random(n // 20) < 0.5

        def lab():
            outs = [np.empty(n) for _ in range(3)]
            fn = (deadreckon._lab_kernel if _jit.compiled(deadreckon._lab_kernel)
                  else deadreckon._lab_twin)
            r = fn(t, e_i * 0.9, n_i * 1.1, 0.3, -0.2, 0.8, 0.6, 1.01, True, e_i, n_i, sp,
                   n // 4, 2.0, *outs)
            return (np.array(r[:3]), np.array([r[3]]), *outs)

        cases = {
            "wrapped_difference": lambda: _angles._wrapped_difference(big, xn, w),
            "wrap_about": lambda: _angles._wrap_about(big, 0.4),
            "gradient": lambda: _angles._gradient(x, t),
            "block_stats": lambda: _yaw._block_stats(g3[: (n // 20) * 20], 20, n // 20,
                                                     np.empty(0, bool)),
            "block_stats only": lambda: _yaw._block_stats(g3[: (n // 20) * 20], 20,
                                                          n // 20, only),
            "disturbance_weights": lambda: disturbance_weights(
                t, mag, x, gyro, radius_t=2e-5, radius_rel_tol=0.2, grow_s=0.2),
            "track": lambda: deadreckon._track(t, 5.0 + acc, psi, 0.3 * acc),
            "track without lateral": lambda: deadreckon._track(t, 5.0 + acc, psi, None),
            "lab": lab,
        }
        for name, fn in cases.items():
            a, b = _both(mp, fn)
            if name == "wrapped_difference":
                assert _same(a[0], b[0]), name
                np.testing.assert_allclose(b[1], a[1], rtol=1e-12, atol=1e-12 * n)
                continue
            a, b = (a, b) if isinstance(a, tuple) else ((a,), (b,))
            assert all(_same(u, v) for u, v in zip(a, b, strict=True)), name
    finally:
        mp.undo()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(50, 2000), nl=st.integers(1, 30),
       uniform=st.booleans())
def test_latency_search_twins(seed, n, nl, uniform):
    """The latency search's kernels against their numpy twins (imunav.gpsvel._latency_twins)
    called with the same arguments on random drives: every output bit for bit."""
    from imunav.gpsvel import _latency_kernels as K
    from imunav.gpsvel import _latency_twins as T

    rng = np.random.default_rng(seed)
    t, x = _signal(seed, n)
    t = t - t[0]
    acc = rng.normal(0.0, 0.5, n)
    lags = np.sort(rng.uniform(-1.0, 1.0, nl))
    m = max(3, n // 10)
    tk = np.sort(rng.uniform(t[0] + 1.0, t[-1] - 1.0, m))
    j0 = np.clip(np.searchsorted(t, tk - lags[-1] - 1e-3, side="right") - 1, 0, n - 1)
    ga, gb, gc = (rng.normal(0, 1, m) for _ in range(3))
    if uniform:
        ga[:] = 0.37
    dg = rng.normal(0, 1, m)
    keep = rng.random(m) < 0.8
    nblk = 3
    blk = np.sort(rng.integers(0, nblk, m))
    yaw = np.cumsum(rng.normal(0, 0.3, n))
    course = yaw[np.searchsorted(t, tk)] + 6.0 * rng.integers(-1, 2, m) + rng.normal(0, 0.1, m)
    v = rng.uniform(2.0, 10.0, m)
    nk = 6
    jj = np.sort(rng.integers(0, nk - 1, m))
    w = rng.random(m)
    coef = rng.normal(0, 1, (nk, nl))
    xa = rng.normal(0, 1, nl)
    d, u = K._course_rows(t, yaw, tk, course, v, lags, 0.5, j0)
    diag = rng.uniform(1.0, 3.0, nk)
    off = rng.uniform(-0.4, 0.4, nk - 1)
    if seed % 7 == 0:
        diag[nk // 2] = -1.0  # a non-positive pivot: the factorisation stops
    rhs = rng.normal(0, 1, (nk, 2 * nl))
    gz = np.where(rng.random(n) < 0.01, np.nan, x) if seed % 3 == 0 else x
    cases = {
        "speed_rows": lambda f: f(t, acc, tk, lags, j0, uniform, ga, gb, gc, dg, keep, blk,
                                  nblk),
        "course_rows": lambda f: f(t, yaw, tk, course, v, lags, 0.5, j0),
        "course_stats": lambda f: f(d, u, 1, m, 2, jj, w, blk, nblk, nk, coef, xa),
        "tridiag_solve": lambda f: f(diag, off, rhs),
        "yaw_scan integrate": lambda f: (*f(t, gz, True, out := np.empty(n)), out),
        "yaw_scan": lambda f: f(t, yaw, False, yaw[:0]),
    }
    for name, call in cases.items():
        fn = name.split()[0]
        a = call(getattr(K, "_" + fn))
        b = call(getattr(T, "_" + fn + "_twin"))
        if name == "tridiag_solve" and not np.all(np.isfinite(a[0])):
            a, b = a[:1], b[:1]  # stopped: the solution is not defined
        assert len(a) == len(b), name
        for i, (p, q) in enumerate(zip(a, b, strict=True)):
            assert _same(p, q), f"{name}[{i}]"
