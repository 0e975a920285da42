"""The compiled fair comparison (b) against the array version it replaced.

Oracle: ``_fair_reference`` below is the former ``imunav.deadreckon._fair`` verbatim
((starts x horizon) arrays, ~30 numpy passes). ``compare_with_gps`` is run with it and with
the compiled :func:`imunav.deadreckon._fair` on simulated drives with stops (accepted and
gated), the clamp, a lateral term with NaN, GPS gaps and NaN fixes, irregular rates and
dropped samples, with every bias source; all fields must agree to ~1e-9. Absolute
tolerance: positions are added to UTM coordinates (~4.7e6 m, one ulp ~1e-9 m) before the
error is taken, so the error itself carries that rounding in both versions.
"""

from __future__ import annotations

import warnings
from dataclasses import fields

import numpy as np
import pytest

from imunav import deadreckon
from imunav.deadreckon import DeadReckonSettings, compare_with_gps, dead_reckon
from imunav.filters import unwrap
from imunav.geo import latlon_to_utm, utm_to_latlon
from imunav.model import GpsData

T0 = 1.7e9
E0, N0 = 327_000.0, 4_689_000.0


def _fair_reference(t, v, psi, acc, still, lateral, tg, course, speed_g, e_i, n_i, sp_i,
                    s: DeadReckonSettings, notes: list[str], **_ignored) -> dict:
    """The former ``deadreckon._fair``: all start points at once on (starts x horizon)
    arrays, in chunks."""
    _causal_bias = deadreckon._causal_bias
    nn = t.shape[0]
    dt_med = float(np.median(np.diff(t)))
    if acc is None:
        acc = np.gradient(v, t)
        notes.append(
            "(b) no forward acceleration given: it was taken from the derivative of the "
            "adjusted velocity, which may have been fitted to GPS after the start points"
        )
    acc = np.asarray(acc, float)
    still_b = np.zeros(nn, bool) if still is None else np.asarray(still, bool)
    cand = np.arange(t[0], t[-1] - s.horizon_s * 0.25, s.start_every_s)
    ci = np.clip(np.searchsorted(t, cand), 0, nn - 1)
    okc = (sp_i[ci] > s.min_start_speed_mps) & np.isfinite(e_i[ci])
    si = np.unique(ci[okc])
    report = np.asarray(s.report_at_s, float)
    curve_t = np.arange(0.0, s.horizon_s + 1e-9, s.curve_step_s)
    empty = dict(
        start_stamp_s=np.zeros(0), report_at_s=report, err_at_m=np.zeros((0, report.size)),
        median_err_at_m=np.full(report.size, np.nan), worst_err_at_m=np.full(report.size, np.nan),
        time_to_threshold_s=np.zeros(0), censored=np.zeros(0, bool),
        median_time_within_2m_s=float("nan"), worst_time_within_2m_s=float("nan"),
        drift_pct=np.zeros(0), median_drift_pct=float("nan"), curve_t_s=curve_t,
        curve_median_m=np.full(curve_t.size, np.nan), curve_p90_m=np.full(curve_t.size, np.nan),
    )
    if si.size == 0:
        notes.append("(b) no start point while moving with GPS: no fair comparison")
        return empty
    t0s = t[si]
    bias = _causal_bias(t, acc, still_b, tg, speed_g, t0s, s)
    v0_all = np.interp(t0s, t, sp_i)
    offs = np.zeros(si.size)
    if s.align_heading_at_start:
        okg = np.isfinite(course) & (speed_g > s.min_start_speed_mps)
        tgc, cg = tg[okg], course[okg]
        psi_g = np.interp(tgc, t, unwrap(psi))
        dz = np.exp(1j * (cg - psi_g))
        cz = np.concatenate([[0.0], np.cumsum(dz)])
        lo = np.searchsorted(tgc, t0s - s.heading_window_s, side="left")
        hi = np.searchsorted(tgc, t0s + 0.5, side="right")
        has = hi > lo
        offs[has] = np.angle(cz[hi[has]] - cz[lo[has]])
    nh = int(np.ceil(1.2 * s.horizon_s / dt_med)) + 3
    dist = np.concatenate([[0.0], np.cumsum(np.nan_to_num(np.hypot(np.diff(e_i), np.diff(n_i))))])
    errs = []
    for c0 in range(0, si.size, max(s.chunk, 1)):
        sl = slice(c0, c0 + s.chunk)
        idx = si[sl, None] + np.arange(nh)[None, :]
        inside = idx < nn
        idx = np.minimum(idx, nn - 1)
        tt = t[idx]
        a = acc[idx] - bias[sl, None]
        dtt = np.diff(tt, axis=1)
        vel = np.concatenate(
            [np.zeros((idx.shape[0], 1)), np.cumsum(0.5 * (a[:, 1:] + a[:, :-1]) * dtt, axis=1)],
            axis=1,
        )
        v0 = v0_all[sl]
        st = still_b[idx].copy()
        st[:, 0] = False
        first = st & ~np.concatenate([np.zeros((st.shape[0], 1), bool), st[:, :-1]], axis=1)
        ok_first = first & (np.abs(vel + v0[:, None]) < s.zupt_max_speed_mps)
        cols = np.arange(nh)[None, :]
        run_start = np.maximum.accumulate(np.where(first, cols, 0), axis=1)
        st &= np.take_along_axis(ok_first, run_start, axis=1)
        j = np.where(st, np.arange(nh)[None, :], 0)
        anc = np.maximum.accumulate(j, axis=1)
        vel = np.where(anc > 0, vel - np.take_along_axis(vel, anc, axis=1), vel + v0[:, None])
        vel[st] = 0.0
        if s.clamp_nonnegative:
            vel = np.maximum(vel, 0.0)
        hd = psi[idx] + offs[sl, None]
        ve, vn = vel * np.sin(hd), vel * np.cos(hd)
        if lateral is not None:
            la = lateral[idx]
            ve, vn = ve + la * np.cos(hd), vn - la * np.sin(hd)
        de = np.concatenate(
            [np.zeros((idx.shape[0], 1)), np.cumsum(0.5 * (ve[:, 1:] + ve[:, :-1]) * dtt, axis=1)],
            axis=1,
        )
        dn = np.concatenate(
            [np.zeros((idx.shape[0], 1)), np.cumsum(0.5 * (vn[:, 1:] + vn[:, :-1]) * dtt, axis=1)],
            axis=1,
        )
        ee = e_i[si[sl], None] + de - e_i[idx]
        en = n_i[si[sl], None] + dn - n_i[idx]
        er = np.hypot(ee, en)
        er[~inside | (tt - tt[:, :1] > s.horizon_s + 1.5 * dt_med)] = np.nan
        errs.append(er)
    err = np.vstack(errs)
    tau = t[np.minimum(si[:, None] + np.arange(nh)[None, :], nn - 1)] - t0s[:, None]

    def at(times: np.ndarray) -> np.ndarray:
        j = np.searchsorted(t, t0s[:, None] + times[None, :]) - si[:, None]
        okj = (j >= 0) & (j < nh)
        out = np.full((si.size, times.size), np.nan)
        rows = np.broadcast_to(np.arange(si.size)[:, None], j.shape)
        out[okj] = err[rows[okj], j[okj]]
        return out

    err_at = at(report)
    curve = at(curve_t)
    with np.errstate(invalid="ignore"):
        exceed = np.where(np.isfinite(err), err > s.threshold_m, False)
    any_ex = exceed.any(axis=1)
    first = np.argmax(exceed, axis=1)
    valid_len = np.where(np.isfinite(err), tau, -np.inf).max(axis=1)
    ttt = np.where(any_ex, tau[np.arange(si.size), first], valid_len)
    lastj = np.where(np.isfinite(err), np.arange(nh)[None, :], -1).max(axis=1)
    end_idx = np.minimum(si + lastj, nn - 1)
    travelled = dist[end_idx] - dist[si]
    with np.errstate(invalid="ignore", divide="ignore"):
        drift = 100.0 * err[np.arange(si.size), lastj] / travelled
    drift[travelled < 1.0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return dict(
            start_stamp_s=t0s, report_at_s=report, err_at_m=err_at,
            median_err_at_m=np.nanmedian(err_at, axis=0),
            worst_err_at_m=np.nanmax(err_at, axis=0),
            time_to_threshold_s=ttt, censored=~any_ex,
            median_time_within_2m_s=float(np.median(ttt)),
            worst_time_within_2m_s=float(np.min(ttt)),
            drift_pct=drift, median_drift_pct=float(np.nanmedian(drift)),
            curve_t_s=curve_t, curve_median_m=np.nanmedian(curve, axis=0),
            curve_p90_m=np.nanpercentile(curve, 90, axis=0),
        )


# ----------------------------------------------------------------------------- drives


def _gps(tg, e, n, speed, course):
    lat, lon = utm_to_latlon(e, n, 19)
    e2, n2, zone, band = latlon_to_utm(lat, lon, zone=19)
    m = tg.size
    return GpsData(
        stamp_s=tg, lat_deg=lat, lon_deg=lon, alt_m=np.zeros(m), utm_e_m=e2, utm_n_m=n2,
        utm_zone=zone, utm_band=band, fix_quality=np.ones(m, np.int16), hdop=np.ones(m),
        num_sats=np.full(m, 8, np.int16), speed_mps=speed, course_rad=course,
    )


def _sim(seed: int, rate: float = 40.0, duration: float = 420.0, irregular: bool = False):
    """A drive with two stops, turns, noisy GPS at 1 Hz with a gap and NaN fixes, and the
    IMU's view: biased forward acceleration, stop flags (true stops plus a quiet cruise
    that must be gated), a lateral term with a few NaN, a heading offset and noise.
    ``irregular``: jittered sample steps and dropped samples (gaps of 0.5-2 s)."""
    rng = np.random.default_rng(seed)
    if irregular:
        dt = (1 / rate) * rng.uniform(0.5, 1.5, int(duration * rate))
        t = np.cumsum(dt)
        keep = np.ones(t.size, bool)
        for g in rng.uniform(20, duration - 20, 6):
            keep &= ~((t > g) & (t < g + rng.uniform(0.5, 2.0)))
        t = t[keep]
    else:
        t = np.arange(0, duration, 1 / rate)
    v = 8.5 + 3.5 * np.sin(2 * np.pi * t / 70.0 + rng.uniform(0, 6))
    still = np.zeros(t.size, bool)
    for a, b in ((100.0, 130.0), (250.0, 262.0)):
        f = np.clip(np.maximum((a - t) / 5.0, (t - b) / 5.0), 0.0, 1.0)
        v = v * 0.5 * (1 - np.cos(np.pi * f))
        still |= (t > a + 0.2) & (t < b - 0.2)
    still |= (t > 300) & (t < 315)  # a quiet cruise: gated by the IMU speed
    w = 0.15 * np.sin(2 * np.pi * t / 45.0) * (t > 20)
    psi = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    acc = np.gradient(v, t) + 0.03 + rng.normal(0, 0.05, t.size)
    e, n = dead_reckon(t, v, psi + 0.01 * np.sin(t / 30), start_e_n=(E0, N0))
    tg = np.arange(0.5, duration, 1.0)
    ok = ~((tg > 180) & (tg < 190))  # a GPS gap
    tg = tg[ok]
    ge = np.interp(tg, t, e) + rng.normal(0, 0.5, tg.size)
    gn = np.interp(tg, t, n) + rng.normal(0, 0.5, tg.size)
    sp = np.interp(tg, t, v) + rng.normal(0, 0.1, tg.size)
    co = np.interp(tg, t, psi) + rng.normal(0, 0.02, tg.size)
    m = tg.size
    sp[[40, 41, m - 60]] = np.nan
    co[[40, 41, m - 60, m - 59]] = np.nan
    ge[[m // 2, m // 2 + 1]] = np.nan  # fixes without a position
    gps = _gps(T0 + tg, ge, gn, sp, co)
    lateral_rate = w + rng.normal(0, 0.01, t.size)
    lateral_rate[[500, 501, t.size - 3000]] = np.nan
    heading = psi + 0.02 + rng.normal(0, 0.003, t.size)
    return T0 + t, v + rng.normal(0, 0.05, t.size), heading, acc, still, lateral_rate, gps


def _assert_same(new, ref) -> None:
    for f in fields(ref):
        a, b = getattr(new, f.name), getattr(ref, f.name)
        if isinstance(b, np.ndarray):
            assert a.shape == b.shape, f.name
            if b.dtype == bool:
                np.testing.assert_array_equal(a, b, err_msg=f.name)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-8, err_msg=f.name)
        elif isinstance(b, float):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-8, err_msg=f.name)
        else:
            assert a == b, f.name


def _both(monkeypatch, *args, **kwargs):
    new = compare_with_gps(*args, **kwargs)
    with monkeypatch.context() as m:
        m.setattr(deadreckon, "_fair", _fair_reference)
        ref = compare_with_gps(*args, **kwargs)
    return new, ref


CASES = [
    dict(),
    dict(clamp_nonnegative=False),
    dict(bias_source="stop"),
    dict(bias_source="none", align_heading_at_start=False),
    dict(zupt_max_speed_mps=100.0, horizon_s=45.0, report_at_s=(5.0, 60.0, 20.0)),
    dict(start_every_s=3.7, curve_step_s=0.25, threshold_m=0.5, chunk=7),
]


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("irregular", [False, True])
def test_compiled_fair_equals_the_array_version(monkeypatch, case, irregular):
    t, v, psi, acc, still, rate, gps = _sim(case, irregular=irregular)
    s = DeadReckonSettings(**CASES[case])
    new, ref = _both(monkeypatch, t, v, psi, gps, acc_forward_mps2=acc, stationary=still,
                     yaw_rate_rps=rate, lever_arm_m=0.8, settings=s)
    _assert_same(new, ref)
    # the drives exercise what they are meant to
    assert ref.start_stamp_s.size > 20
    assert ref.censored.any() or CASES[case].get("threshold_m") == 0.5
    assert not ref.censored.all()
    assert np.isnan(ref.err_at_m).any() or np.isnan(ref.drift_pct).any() or irregular


def _exactly(new, ref) -> None:
    for f in fields(ref):
        a, b = getattr(new, f.name), getattr(ref, f.name)
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), f.name
        elif isinstance(b, float):
            assert a == b or (np.isnan(a) and np.isnan(b)), f.name
        else:
            assert a == b, f.name


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("irregular", [False, True])
def test_fair_twin_is_the_kernel_bit_for_bit(monkeypatch, case, irregular):
    """The numpy twin a first run takes while ``_fair_kernel`` is not compiled
    (``IMUNAV_KERNELS=numpy``) gives the kernel's numbers exactly."""
    t, v, psi, acc, still, rate, gps = _sim(case, irregular=irregular)
    s = DeadReckonSettings(**CASES[case])
    args = (t, v, psi, gps)
    kw = dict(acc_forward_mps2=acc, stationary=still, yaw_rate_rps=rate, lever_arm_m=0.8,
              settings=s)
    monkeypatch.delenv("IMUNAV_KERNELS", raising=False)
    compiled = compare_with_gps(*args, **kw)
    monkeypatch.setenv("IMUNAV_KERNELS", "numpy")
    twin = compare_with_gps(*args, **kw)
    _exactly(twin, compiled)
    assert compiled.start_stamp_s.size > 20


def test_compiled_fair_without_lateral_stops_or_acceleration(monkeypatch):
    t, v, psi, acc, still, rate, gps = _sim(11, rate=100.0, duration=300.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        new, ref = _both(monkeypatch, t, v, psi, gps)
    _assert_same(new, ref)
    assert any("derivative" in w for w in new.warnings)


def test_compiled_fair_with_no_start_point(monkeypatch):
    t, v, psi, acc, still, rate, gps = _sim(12, duration=200.0)
    s = DeadReckonSettings(min_start_speed_mps=50.0)
    new, ref = _both(monkeypatch, t, v, psi, gps, acc_forward_mps2=acc, settings=s)
    _assert_same(new, ref)
    assert new.start_stamp_s.size == 0


# ----------------------------------------------------------------------------- helpers


def _interp_gap_reference(t, tk, xk, max_gap):
    """The former ``deadreckon._interp_gap`` (np.interp, then a searchsorted gap mask)."""
    ok = np.isfinite(xk) & np.isfinite(tk)
    tk, xk = tk[ok], xk[ok]
    if tk.size < 2:
        return np.full(t.shape, np.nan)
    out = np.interp(t, tk, xk, left=np.nan, right=np.nan)
    idx = np.clip(np.searchsorted(tk, t), 1, tk.size - 1)
    out[(tk[idx] - tk[idx - 1]) > max_gap] = np.nan
    return out


@pytest.mark.parametrize("seed", range(8))
def test_interp_gap_equals_np_interp_with_the_gap_mask(seed):
    rng = np.random.default_rng(seed)
    tk = np.cumsum(rng.choice([0.0, 0.2, 1.0, 1.0, 1.0, 5.0], 300))  # repeats and gaps
    xk = rng.normal(0, 100, tk.size)
    xk[rng.integers(0, tk.size, 10)] = np.nan
    xk[rng.integers(0, tk.size, 3)] = np.inf
    t = np.sort(np.concatenate([rng.uniform(-5, tk[-1] + 5, 3000), tk[::7], [tk[0], tk[-1]]]))
    for max_gap in (0.5, 3.5, 1e9):
        got = deadreckon._interp_gap(t, tk, xk, max_gap)
        np.testing.assert_array_equal(got, _interp_gap_reference(t, tk, xk, max_gap))
    assert np.all(np.isnan(deadreckon._interp_gap(t, tk[:1], xk[:1], 3.5)))


def test_interp_gap_at_repeated_first_and_last_fixes():
    tk = np.array([0.0, 0.0, 1.0, 2.0, 2.0, 6.0, 7.0, 7.0, 7.0])
    xk = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    t = np.sort(np.concatenate([tk, tk, [-1.0, 0.5, 1.5, 3.0, 6.5, 8.0]]))
    for max_gap in (0.5, 1.0, 3.5):
        np.testing.assert_array_equal(deadreckon._interp_gap(t, tk, xk, max_gap),
                                      _interp_gap_reference(t, tk, xk, max_gap))


def _dead_reckon_reference(t, v, psi, start_e_n=(0.0, 0.0), lateral=None):
    """The former ``dead_reckon`` body: numpy products and scipy's cumulative trapezoid."""
    from scipy.integrate import cumulative_trapezoid

    ve, vn = v * np.sin(psi), v * np.cos(psi)
    if lateral is not None:
        ve, vn = ve + lateral * np.cos(psi), vn - lateral * np.sin(psi)
    return (start_e_n[0] + cumulative_trapezoid(ve, t, initial=0.0),
            start_e_n[1] + cumulative_trapezoid(vn, t, initial=0.0))


@pytest.mark.parametrize("with_lateral", [False, True])
def test_dead_reckon_equals_scipy_cumulative_trapezoid(with_lateral):
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.001, 0.05, 5000))
    v = rng.uniform(0, 15, t.size)
    v[100] = np.nan
    psi = np.cumsum(rng.normal(0, 0.05, t.size))
    lat = rng.normal(0, 0.3, t.size) if with_lateral else None
    got = dead_reckon(t, v, psi, start_e_n=(E0, N0), lateral_mps=lat)
    ref = _dead_reckon_reference(t, v, psi, (E0, N0), lat)
    for a, b in zip(got, ref, strict=True):
        # bit for bit where numba's libm sin/cos equal numpy's (here); 1 ulp otherwise
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-9)
    # a scalar lateral speed broadcasts, as before
    e, _ = dead_reckon(t, np.zeros(t.size), np.zeros(t.size), lateral_mps=2.0)
    assert e[-1] == pytest.approx(2.0 * (t[-1] - t[0]))


def test_cumulative_trapezoid_equals_scipy():
    from scipy.integrate import cumulative_trapezoid

    rng = np.random.default_rng(5)
    t = T0 + np.cumsum(rng.uniform(0.0, 0.05, 20000))  # repeated stamps too
    y = rng.normal(0, 1, t.size)
    y[[7, 900]] = np.nan
    np.testing.assert_array_equal(deadreckon._cumtrapz(t, y),
                                  cumulative_trapezoid(y, t, initial=0.0))
    assert deadreckon._cumtrapz(t[:0], y[:0]).size == 0


@pytest.mark.parametrize("n", [100, 20000, 1_000_000, 1_000_001])
def test_median_equals_numpy(n):
    rng = np.random.default_rng(n)
    cases = [
        np.diff(np.cumsum(rng.uniform(0.02, 0.03, n + 1))),  # a jittered rate
        np.round(rng.normal(0.005, 1e-4, n), 6),  # many ties
        np.concatenate([np.full(n // 2, 0.01), rng.uniform(0, 1, n - n // 2)]),  # a step
        np.sort(rng.exponential(1.0, n)),  # sorted: a strided sample still brackets
        np.where(rng.uniform(size=n) < 0.5, 0.0, 1.0),  # two values: the bracket misses
    ]
    for x in cases:
        assert deadreckon._median(x) == np.median(x)
    x = cases[0].copy()
    x[5] = np.nan
    assert np.isnan(deadreckon._median(x))


@pytest.mark.parametrize("rows", [1, 2, 3, 326, 599, 600, 1621])  # numpy's <600 path too
def test_column_median_and_90th_percentile_equal_numpy(rows):
    rng = np.random.default_rng(rows)
    for trial in range(6):
        x = rng.uniform(0, 50, (rows, 61))
        x[rng.uniform(size=x.shape) < rng.uniform(0, 0.5)] = np.nan
        x[:, 0] = np.nan
        if trial % 2:
            x = np.round(x, 1)  # ties
        med, p90 = deadreckon._nan_median_p90(x)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            np.testing.assert_array_equal(med, np.nanmedian(x, axis=0))
            np.testing.assert_array_equal(p90, np.nanpercentile(x, 90, axis=0))


def test_unsorted_stamps_are_refused():
    t, v, psi, acc, still, rate, gps = _sim(1, duration=120.0)
    t = t.copy()
    t[[50, 51]] = t[[51, 50]]
    with pytest.raises(ValueError, match="non-decreasing"):
        compare_with_gps(t, v, psi, gps)


# ----------------------------------------------------------------------------- (a)


def _lab_reference(t, v, heading, gps, lateral, s: DeadReckonSettings, gps_lag_s=0.0):
    """The former array version of (a), the lab's comparison, from the track on."""
    from dataclasses import replace

    from imunav.gpsvel import gps_velocity
    from imunav.stationary import gps_speed_at
    from imunav.units import wrap_rad

    conv = deadreckon.grid_convergence_rad(gps)
    psi = heading - conv
    gps = replace(gps, stamp_s=gps.stamp_s - gps_lag_s)
    tg = gps.stamp_s
    gv = gps_velocity(gps, max_gap_s=s.max_gap_s)
    course = np.asarray(gps.course_rad, float)
    if np.isfinite(course).mean() < 0.5:
        course = gv.course_rad
    course = course - conv
    speed_g = gps_speed_at(tg, gps, max_gap_s=s.max_gap_s)
    e_i = _interp_gap_reference(t, tg, gps.utm_e_m, s.max_gap_s)
    n_i = _interp_gap_reference(t, tg, gps.utm_n_m, s.max_gap_s)
    have = np.isfinite(e_i)
    i0 = int(np.flatnonzero(have)[0])
    e_dr, n_dr = _dead_reckon_reference(t, v, psi, lateral=lateral)
    e_dr = e_dr - e_dr[i0]
    n_dr = n_dr - n_dr[i0]
    rot = 0.0
    seg = deadreckon._first_straight(tg, course, speed_g, s)
    if seg is not None:
        ta, tb = tg[seg[0]], tg[seg[1]]
        ia, ib = np.searchsorted(t, [ta, tb])
        ib = min(ib, t.size - 1)
        d_gps = np.arctan2(gv.vel_e[seg[0] : seg[1] + 1], gv.vel_n[seg[0] : seg[1] + 1])
        c_gps = np.arctan2(np.nanmean(np.sin(d_gps)), np.nanmean(np.cos(d_gps)))
        c_dr = np.arctan2(e_dr[ib] - e_dr[ia], n_dr[ib] - n_dr[ia])
        if np.hypot(e_dr[ib] - e_dr[ia], n_dr[ib] - n_dr[ia]) > 1.0:
            rot = float(wrap_rad(c_gps - c_dr))
    cr, sr = np.cos(rot), np.sin(rot)
    e_a = e_dr * cr + n_dr * sr
    n_a = -e_dr * sr + n_dr * cr
    ts = np.arange(t[i0], t[np.flatnonzero(have)[-1]], s.scale_step_s)
    len_gps = deadreckon._path_length(np.interp(ts, t, e_i), np.interp(ts, t, n_i))
    len_dr = deadreckon._path_length(np.interp(ts, t, e_a), np.interp(ts, t, n_a))
    scale = len_gps / len_dr if len_dr > 0 else float("nan")
    if s.lab_apply_scale and np.isfinite(scale):
        e_a, n_a = e_a * scale, n_a * scale
    e_a = e_a + e_i[i0]
    n_a = n_a + n_i[i0]
    err = np.hypot(e_a - e_i, n_a - n_i)
    sp_i = _interp_gap_reference(t, tg, speed_g, s.max_gap_s)
    moving = np.flatnonzero(sp_i > 0.5)
    t_move = t[moving[0]] if moving.size else t[i0]
    over = np.flatnonzero((err > s.threshold_m) & (t >= t_move))
    t_out = t[over[0]] if over.size else t[np.flatnonzero(have)[-1]]
    last = int(np.flatnonzero(have)[-1])
    return dict(e_m=e_a, n_m=n_a, gps_e_m=e_i, gps_n_m=n_i, err_m=err,
                time_within_2m_s=float(t_out - t_move), rotation_rad=rot, scale=float(scale),
                final_err_m=float(err[last]), rms_err_m=float(np.sqrt(np.nanmean(err[have] ** 2))))


@pytest.mark.parametrize("case", [dict(), dict(lab_apply_scale=True),
                                  dict(straight_max_turn_rad=1e-6), dict(threshold_m=0.3)])
@pytest.mark.parametrize("irregular", [False, True])
@pytest.mark.parametrize("nan_rate", [False, True])
def test_lab_comparison_equals_the_array_version(case, irregular, nan_rate):
    t, v, psi, acc, still, rate, gps = _sim(20 + len(case), irregular=irregular)
    if not nan_rate:
        rate = np.nan_to_num(rate)
    s = DeadReckonSettings(**case)
    lateral = rate * 0.8
    res = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc, stationary=still,
                           yaw_rate_rps=rate, lever_arm_m=0.8, gps_lag_s=0.05, settings=s)
    ref = _lab_reference(t, v, psi, gps, lateral, s, gps_lag_s=0.05)
    for name, want in ref.items():
        np.testing.assert_allclose(getattr(res, name), want, rtol=1e-12, atol=1e-9,
                                   err_msg=name)
    assert (ref["rotation_rad"] == 0.0) == ("straight_max_turn_rad" in case)
    assert np.isnan(ref["err_m"]).any()  # the GPS gap
    late = (t > T0 + 380) & (t < T0 + 400)
    assert np.isfinite(ref["err_m"][late]).all() != nan_rate  # NaN rate: NaN from there on


@pytest.mark.realdata
def test_compiled_fair_equals_the_array_version_on_the_real_drive(monkeypatch):
    from conftest import real_path
    from imunav.io import load
    from imunav.stationary import detect_stationary
    from imunav.velocity import forward_acceleration, forward_velocity_with_lever_arm

    rec = load([real_path("ruggles-2024-ros1", "driving", "town_imu.csv"),
                real_path("ruggles-2024-ros1", "driving", "town_gps.csv")])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        vel, dyn = forward_velocity_with_lever_arm(rec.imu, rec.gps)
    acc = forward_acceleration(rec.imu, rec.imu.ypr[:, 1], lever_arm_m=dyn.x_c_m)
    for s in (DeadReckonSettings(), DeadReckonSettings(bias_source="stop")):
        new, ref = _both(monkeypatch, rec.imu.stamp_s, vel.v_mps, np.unwrap(rec.imu.ypr[:, 0]),
                         rec.gps, acc_forward_mps2=acc, stationary=detect_stationary(rec.imu),
                         yaw_rate_rps=rec.imu.gyro_b[:, 2], lever_arm_m=dyn.x_c_m,
                         gps_lag_s=vel.gps_lag_s, settings=s)
        _assert_same(new, ref)
        assert new.start_stamp_s.size > 30
