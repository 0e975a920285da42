"""The GPS latency estimate against its previous implementation (the oracle).

:func:`imunav.gpsvel.estimate_gps_latency` computes the whole-drive estimate and every
leave-one-block-out jackknife estimate from per-block sums of one compiled pass (only the
few terms a removed block changes recomputed). The implementation it replaced solved every
subset again from scratch; it is kept here verbatim (``old_estimate_gps_latency`` and its
helpers) and both must agree to rounding on simulated drives (several seeds, 40 and
200 Hz, gaps, NaNs, a fast-drifting gyro that makes the course unwrap step across a
removed block) and on the real Ruggles drive.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import cumulative_trapezoid

from conftest import real_path
from imunav.filters import unwrap
from imunav.gpsvel import GpsLatency, estimate_gps_latency, gps_velocity
from imunav.gpsvel._latency_kernels import _interp_row
from imunav.model import GpsData, ImuData

_STEP_S = 0.02
_DRIFT_KNOT_S = 120.0


# --- the previous implementation, verbatim ------------------------------------------------
def _parabola_min(lags: np.ndarray, cost: np.ndarray) -> float:
    """Grid minimum refined by a parabola; NaN at the edge of the grid (not a minimum)."""
    if not np.isfinite(cost).any():
        return float("nan")
    i = int(np.nanargmin(cost))
    if i in (0, lags.size - 1) or not np.all(np.isfinite(cost[i - 1:i + 2])):
        return float("nan")
    y0, y1, y2 = cost[i - 1:i + 2]
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den > 0 else 0.0
    return float(lags[i] + frac * (lags[1] - lags[0]))


def _speed_ok(t: np.ndarray, tg: np.ndarray, sg: np.ndarray, max_lag_s: float) -> np.ndarray:
    """The fixes :func:`latency_from_speed` uses (elementwise: a subset of fixes keeps its
    own)."""
    return np.isfinite(sg) & (tg >= t[0] + max_lag_s + 2.5) & (tg <= t[-1] - max_lag_s - 2.5)


def _speed_positions(t: np.ndarray, acc: np.ndarray, tk: np.ndarray,
                     lags: np.ndarray) -> np.ndarray:
    """(lags, fixes) doubly integrated forward acceleration at ``tk - lag`` (elementwise
    in the fixes: the columns of a subset are the subset's columns)."""
    a = np.asarray(acc, float)
    pos = cumulative_trapezoid(cumulative_trapezoid(a, t, initial=0.0), t, initial=0.0)
    return np.interp((tk[None, :] - lags[:, None]).ravel(), t, pos).reshape(lags.size, -1)


def _speed_cost(tk: np.ndarray, sk: np.ndarray, p: np.ndarray, lags: np.ndarray) -> float:
    """The lag of :func:`latency_from_speed` from the fixes ``tk`` (speeds ``sk``) and their
    interpolated positions ``p`` (see :func:`_speed_positions`)."""
    if tk.size < 20:
        return float("nan")
    dg = np.gradient(sk, tk)
    keep = np.concatenate([[False], np.diff(tk) < 1.6 * np.median(np.diff(tk))])
    keep[:-1] &= keep[1:]
    moving = sk > 1.0
    keep &= moving & np.concatenate([[False], moving[:-1]]) & np.concatenate([moving[1:], [False]])
    keep[[0, -1]] = False
    if keep.sum() < 20 or np.std(dg[keep]) < 0.05:
        return float("nan")
    # speed as the GPS differencing sees it, then its derivative, per lag
    spd = np.empty_like(p)
    spd[:, 1:-1] = (p[:, 2:] - p[:, :-2]) / (tk[2:] - tk[:-2])
    spd[:, 0], spd[:, -1] = spd[:, 1], spd[:, -2]
    di = np.gradient(spd, tk, axis=1)
    d = di[:, keep] - dg[keep][None, :]
    d -= d.mean(axis=1, keepdims=True)
    return _parabola_min(lags, np.sqrt(np.mean(d * d, axis=1)))


def _course_signals(t, y, ts, lags) -> tuple[np.ndarray, np.ndarray]:
    """(yaw, yaw rate) at ``ts - lag`` for every lag, each (lags, fixes); elementwise in the
    fixes (the columns of a subset of fixes are the subset's)."""
    h = 0.5
    tq = ts[None, :] - lags[:, None]
    yq = np.interp(tq.ravel(), t, y).reshape(tq.shape)
    wq = ((np.interp((tq + h).ravel(), t, y) - np.interp((tq - h).ravel(), t, y))
          .reshape(tq.shape) / (2 * h))
    return yq, wq


def _wrap_diff(c: np.ndarray, yq: np.ndarray) -> np.ndarray:
    """Course minus yaw, wrapped to (-pi, pi] (elementwise)."""
    return np.angle(np.exp(1j * (c[None, :] - yq)))


def _course_solve(d, wq, ts, v, lags, fit_antenna: bool, drift_knot_s: float, ez=None):
    """:func:`_course_fit` from the wrapped differences ``d`` and the yaw rates ``wq``
    (``ez``: ``exp(1j d)`` when already known)."""
    if float(np.std(wq[lags.size // 2])) < 0.02:
        return None
    ez = np.exp(1j * d) if ez is None else ez
    d = unwrap(d - np.angle(np.mean(ez, axis=1, keepdims=True)), axis=1)
    u = wq / v[None, :] if fit_antenna else None
    fast = _course_solve_banded(d, u, ts, drift_knot_s)
    if fast is not None:
        return fast
    return _course_solve_lstsq(d, u, ts, lags, drift_knot_s)


def _course_solve_lstsq(d, u, ts, lags, drift_knot_s: float):
    """The reference solver: one dense least squares per lag (drift basis and x_a)."""
    basis = _hat_basis(ts, drift_knot_s)
    cost = np.full(lags.size, np.inf)
    xa = np.full(lags.size, np.nan)
    for i in range(lags.size):  # ~150 small least-squares problems
        a_mat = np.column_stack([basis, u[i]]) if u is not None else basis
        sol, *_ = np.linalg.lstsq(a_mat, d[i], rcond=None)
        r = d[i] - a_mat @ sol
        cost[i] = float(np.sqrt(np.mean(r * r)))
        if u is not None:
            xa[i] = float(sol[-1])
    return cost, xa


def _hat_basis(x: np.ndarray, knot_s: float) -> np.ndarray:
    """(M, K) piecewise-linear (hat) basis on knots every ``knot_s`` over the span of x."""
    span = float(x[-1] - x[0]) if x.size else 0.0
    k = max(int(np.ceil(span / knot_s)), 1)
    knots = x[0] + np.linspace(0.0, span, k + 1)
    eye = np.eye(k + 1)
    return np.column_stack([np.interp(x, knots, eye[j]) for j in range(k + 1)])


def _course_solve_banded(d, u, ts, drift_knot_s: float):
    """Every lag at once: the hat basis is banded (two non-zeros per fix), so its normal
    matrix is tridiagonal; the drift is projected out of ``d`` and ``u`` (Frisch-Waugh)
    and ``x_a`` is the one-column regression of the residuals. None when the banded
    normal matrix is (near) singular (the dense solver then decides)."""
    from scipy.linalg import cho_solve_banded, cholesky_banded

    m = ts.size
    span = float(ts[-1] - ts[0]) if m else 0.0
    if m < 2 or not span > 0:
        return None
    k = max(int(np.ceil(span / drift_knot_s)), 1)
    knots = ts[0] + np.linspace(0.0, span, k + 1)
    j = np.clip(np.searchsorted(knots, ts, side="right") - 1, 0, k - 1)
    w = np.clip((ts - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    w0 = 1.0 - w
    n = k + 1
    diag = np.bincount(j, w0 * w0, n) + np.bincount(j + 1, w * w, n)
    off = np.bincount(j, w0 * w, n)[:-1]
    empty = diag == 0.0  # knots without fixes: their column is zero (dropped)
    diag[empty] = 1.0
    ab = np.zeros((2, n))
    ab[0, 1:] = off
    ab[1] = diag
    try:
        fac = cholesky_banded(ab, lower=False)
    except np.linalg.LinAlgError:
        return None
    piv = fac[1] ** 2
    if not np.all(np.isfinite(piv)) or piv.min() < 1e-9 * piv.max():
        return None

    from scipy.sparse import csr_matrix

    rows = np.concatenate([j, j + 1])
    bt = csr_matrix((np.concatenate([w0, w]), (rows, np.concatenate([np.arange(m)] * 2))),
                    shape=(n, m))

    def resid(x: np.ndarray) -> np.ndarray:  # x (lags, fixes) minus its drift fit
        btx = np.asarray(bt @ np.ascontiguousarray(x.T))  # (knots, lags): B^T x
        btx[empty] = 0.0
        coef = cho_solve_banded((fac, False), btx)
        return x - (w0[None, :] * coef[j].T + w[None, :] * coef[j + 1].T)

    rd = resid(d)
    cost_sq: np.ndarray
    if u is None:
        xa = np.full(d.shape[0], np.nan)
        cost_sq = np.mean(rd * rd, axis=1)
    else:
        ru = resid(u)
        uu = np.sum(ru * ru, axis=1)
        xa = np.where(uu > 0, np.sum(rd * ru, axis=1) / np.where(uu > 0, uu, 1.0), 0.0)
        r = rd - xa[:, None] * ru
        cost_sq = np.mean(r * r, axis=1)
    return np.sqrt(cost_sq), xa


def _jackknife(fn, m: int, blocks: int) -> float:
    """Block-jackknife standard error of ``fn(keep_mask)`` over ``blocks`` contiguous
    blocks of ``m`` items (NaN when fewer than 3 leave-one-block-out estimates exist)."""
    edges = np.linspace(0, m, blocks + 1).astype(int)
    est = []
    for b in range(blocks):
        keep = np.ones(m, bool)
        keep[edges[b]:edges[b + 1]] = False
        e = fn(keep)
        if np.isfinite(e):
            est.append(e)
    if len(est) < 3:
        return float("nan")
    est = np.asarray(est)
    k = est.size
    return float(np.sqrt((k - 1) / k * np.sum((est - est.mean()) ** 2)))


def old_estimate_gps_latency(
    imu: ImuData,
    gps: GpsData,
    *,
    yaw_rel: np.ndarray | None = None,
    acc_forward_mps2: np.ndarray | None = None,
    max_lag_s: float = 1.5,
    min_speed_mps: float = 3.0,
    max_gap_s: float = 3.5,
    blocks: int = 8,
    min_std_s: float = 0.01,
) -> GpsLatency:
    """The GPS latency of a drive, s, from both signals, with its uncertainty.

    ``yaw_rel`` (N,): relative heading for the course signal (default: gyro z integrated,
    its median over the drive not removed: the drift term absorbs a bias);
    ``acc_forward_mps2`` (N,): forward acceleration for the speed signal (default: raw
    acc_x; its bias and gravity leak drop out with the mean). Each signal's uncertainty is
    a block jackknife over ``blocks`` contiguous parts of the fixes (floored at
    ``min_std_s``); the combined value is their inverse-variance mean. When only one
    signal is observable it is used alone; when neither is, ``latency_s`` is 0 (said in
    ``notes``). Search range +/- ``max_lag_s``.
    """
    from imunav.stationary import gps_speed_at

    t = np.asarray(imu.stamp_s, float)
    tg = np.asarray(gps.stamp_s, float)
    nan = float("nan")
    notes: list[str] = []
    if acc_forward_mps2 is None:
        ax = np.asarray(imu.acc_b[:, 0], float)
        ok = np.isfinite(ax)
        acc_forward_mps2 = np.interp(t, t[ok], ax[ok]) if 2 <= ok.sum() < ax.size else ax
    acc = np.asarray(acc_forward_mps2, float)
    sg = gps_speed_at(tg, gps, max_gap_s=max_gap_s) if tg.size >= 2 else np.zeros(0)

    # every estimate (the whole drive and each jackknife subset) uses the same per-fix
    # interpolations: computed once, then the columns of the subset are picked
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * _STEP_S, _STEP_S)
    ok_sp = (_speed_ok(t, tg, sg, max_lag_s) if t.size >= 2 and tg.size >= 3
             else np.zeros(tg.size, bool))
    p_sp = _speed_positions(t, acc, tg[ok_sp], lags) if ok_sp.sum() >= 20 else None

    def speed_est(keep: np.ndarray) -> float:
        sel = keep & ok_sp
        if p_sp is None or sel.sum() < 20:
            return nan
        return _speed_cost(tg[sel], sg[sel], p_sp[:, keep[ok_sp]], lags)

    l_sp = speed_est(np.ones(tg.size, bool)) if tg.size >= 3 else nan
    s_sp = _jackknife(speed_est, tg.size, blocks) if np.isfinite(l_sp) else nan

    if yaw_rel is None:
        gz = np.asarray(imu.gyro_b[:, 2], float)
        ok = np.isfinite(gz)
        if ok.sum() >= 2:
            gz = np.interp(t, t[ok], gz[ok])
            dt = np.diff(t)
            dt = np.where((dt > 1.0) | (dt < 0), 0.0, dt)
            yaw_rel = np.concatenate([[0.0], np.cumsum(0.5 * (gz[1:] + gz[:-1]) * dt)])
    l_co = x_a = s_co = nan
    if yaw_rel is not None and tg.size >= 3:
        gv = gps_velocity(gps, max_gap_s=max_gap_s)
        sel = np.isfinite(gv.course_rad) & (gv.speed_mps > min_speed_mps)
        tc, cc, vc = gv.stamp_s[sel], gv.course_rad[sel], gv.speed_mps[sel]

        yr = np.asarray(yaw_rel, float)
        ok_y = np.isfinite(yr)
        okc = np.zeros(tc.size, bool)
        if ok_y.sum() >= 2:
            ty, yy = t[ok_y], unwrap(yr[ok_y])
            okc = (np.isfinite(cc) & np.isfinite(vc) & (vc > 0.5)
                   & (tc - max_lag_s - 0.5 >= ty[0]) & (tc + max_lag_s + 0.5 <= ty[-1]))
            yq, wq = _course_signals(ty, yy, tc[okc], lags)
            dq = _wrap_diff(cc[okc], yq)
            ezq = np.exp(1j * dq)

        def course_fit(keep: np.ndarray):
            sel = keep & okc
            if sel.sum() < 20:
                return None
            cols = keep[okc]
            return _course_solve(dq[:, cols], wq[:, cols], tc[sel], vc[sel], lags, True,
                                 _DRIFT_KNOT_S, ezq[:, cols])

        def course_est(keep: np.ndarray) -> float:
            fit = course_fit(keep)
            return nan if fit is None else _parabola_min(lags, fit[0])

        fit = course_fit(np.ones(tc.size, bool))
        if fit is not None:
            l_co = _parabola_min(lags, fit[0])
            if np.isfinite(l_co):
                x_a = float(np.interp(l_co, lags, fit[1]))
        s_co = _jackknife(course_est, tc.size, blocks) if np.isfinite(l_co) else nan

    est = [(v, max(s, min_std_s)) for v, s in ((l_sp, s_sp), (l_co, s_co))
           if np.isfinite(v) and np.isfinite(s)]
    if not est:
        notes.append("the GPS latency could not be estimated (too few speed changes and "
                     "turns); none applied")
        return GpsLatency(0.0, nan, l_sp, s_sp, l_co, s_co, x_a, tuple(notes))
    w = np.array([1.0 / s**2 for _, s in est])
    val = float(np.sum(w * np.array([v for v, _ in est])) / w.sum())
    std = float(1.0 / np.sqrt(w.sum()))
    if len(est) == 1:
        which = "speed" if np.isfinite(s_sp) and np.isfinite(l_sp) else "course"
        notes.append(f"GPS latency from the {which} signal only (the other is not observable)")
    else:
        diff = abs(l_sp - l_co)
        comb = float(np.hypot(est[0][1], est[1][1]))
        if diff > 3.0 * comb:
            notes.append(f"the two GPS latency signals disagree: {l_sp:.2f} s (speed) and "
                         f"{l_co:.2f} s (course), {diff / comb:.1f} sigma apart")
    return GpsLatency(val, std, l_sp, s_sp, l_co, s_co, x_a, tuple(notes))


def old_latency_from_speed(
    stamp_s: np.ndarray,
    acc_forward_mps2: np.ndarray,
    gps_stamp_s: np.ndarray,
    gps_speed_mps: np.ndarray,
    *,
    max_lag_s: float = 1.5,
    step_s: float = 0.02,
) -> float:
    """GPS latency from the forward acceleration against the GPS speed, s (NaN if not
    observable).

    A matched comparison: the IMU forward acceleration (N,) is integrated twice and put
    through the same central differences as the GPS speed (a difference of the positions
    at the neighbouring fixes, then the derivative of that speed at the fixes), at
    ``gps_stamp_s - lag`` for every lag on a grid (one vectorised ``np.interp``); the mean
    difference is removed (the accelerometer bias drops out) and the lag of least RMS,
    refined by a parabola, is returned. Only fixes while moving are used (next to a stop,
    repeated static-hold fixes make the GPS differences lopsided). Needs speed changes: a
    drive at constant speed gives NaN.
    """
    t = np.asarray(stamp_s, float)
    tg = np.asarray(gps_stamp_s, float)
    sg = np.asarray(gps_speed_mps, float)
    if t.size < 2 or tg.size < 3:
        return float("nan")
    ok = _speed_ok(t, tg, sg, max_lag_s)
    if ok.sum() < 20:
        return float("nan")
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * step_s, step_s)
    p = _speed_positions(t, acc_forward_mps2, tg[ok], lags)
    return _speed_cost(tg[ok], sg[ok], p, lags)


def old_latency_from_course(
    stamp_s: np.ndarray,
    yaw_rel: np.ndarray,
    course_stamp_s: np.ndarray,
    course_rad: np.ndarray,
    speed_mps: np.ndarray,
    *,
    max_lag_s: float = 1.5,
    step_s: float = 0.02,
    fit_antenna: bool = True,
    drift_knot_s: float = 120.0,
) -> tuple[float, float]:
    """(latency s, antenna lever arm m) from a relative IMU heading against the GPS course.

    ``yaw_rel`` (N,) is any relative heading on the IMU stamps (the integrated gyro z:
    clockwise, radians); its offset and slow drift are fitted away (a piecewise-linear
    function of time with knots every ``drift_knot_s``). The GPS course at the fixes
    ``course_stamp_s`` (M,), taken where the speed ``speed_mps`` is well above zero, is
    modelled as ``yaw(t - lag) + x_a w / v + drift(t)``, ``w`` the yaw rate (1 s central
    difference of ``yaw_rel``): an antenna ``x_a`` ahead of the rotation centre moves
    along a course that leads the heading in turns. For every lag on the grid the
    linear part is solved by least squares; the lag of least residual, refined by a
    parabola, is returned with its ``x_a`` (NaN, NaN when the drive has too few turns or
    the minimum is at the edge). ``fit_antenna=False`` drops the ``x_a`` term (biased low
    by ``x_a / v`` for a real car).
    """
    nan = (float("nan"), float("nan"))
    t = np.asarray(stamp_s, float)
    y = np.asarray(yaw_rel, float)
    ok_y = np.isfinite(y)
    if ok_y.sum() < 2:
        return nan
    t, y = t[ok_y], unwrap(y[ok_y])
    ts = np.asarray(course_stamp_s, float)
    c = np.asarray(course_rad, float)
    v = np.asarray(speed_mps, float)
    h = 0.5
    ok = (np.isfinite(c) & np.isfinite(v) & (v > 0.5) & (ts - max_lag_s - h >= t[0])
          & (ts + max_lag_s + h <= t[-1]))
    if ok.sum() < 20:
        return nan
    ts, c, v = ts[ok], c[ok], v[ok]
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * step_s, step_s)
    fit = _course_fit(t, y, ts, c, v, lags, fit_antenna, drift_knot_s)
    if fit is None:
        return nan  # no turns: the timing is not observable
    cost, xa = fit
    lag = _parabola_min(lags, cost)
    if not np.isfinite(lag):
        return nan
    x_a = float(np.interp(lag, lags, xa)) if fit_antenna else float("nan")
    return lag, x_a


def _course_fit(t, y, ts, c, v, lags, fit_antenna: bool, drift_knot_s: float):
    """(residual RMS per lag, x_a per lag) of the course model, or None without turns."""
    yq, wq = _course_signals(t, y, ts, lags)
    return _course_solve(_wrap_diff(c, yq), wq, ts, v, lags, fit_antenna, drift_knot_s)


# --- the comparisons -----------------------------------------------------------------------
_FIELDS = ("latency_s", "std_s", "from_speed_s", "from_speed_std_s", "from_course_s",
           "from_course_std_s", "antenna_ahead_m")


def _assert_same(new: GpsLatency, old: GpsLatency, tol: float = 1e-10) -> None:
    for f in _FIELDS:
        a, b = getattr(new, f), getattr(old, f)
        if np.isnan(b):
            assert np.isnan(a), (f, a, b)
        else:
            assert a == pytest.approx(b, abs=tol, rel=tol), (f, a, b)
    assert new.notes == old.notes


def _both(imu: ImuData, gps: GpsData, **kw) -> tuple[GpsLatency, GpsLatency]:
    return estimate_gps_latency(imu, gps, **kw), old_estimate_gps_latency(imu, gps, **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("lag", [0.0, 0.6])
def test_same_as_before_on_the_turning_drive(seed, lag):
    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(lag, antenna_m=2.0, seed=seed)
    new, old = _both(imu, gps)
    assert np.isfinite(old.from_speed_std_s) and np.isfinite(old.from_course_std_s)
    _assert_same(new, old)


def _with_gyro_bias(imu: ImuData, bias: float) -> ImuData:
    gyro = imu.gyro_b.copy()
    gyro[:, 2] += bias
    return ImuData(stamp_s=imu.stamp_s, acc_b=imu.acc_b, gyro_b=gyro, mag_b=imu.mag_b)


def test_same_as_before_when_the_course_unwraps_across_a_removed_block(monkeypatch):
    """A gyro drifting 3.75 rad per block: without a block the course-minus-yaw jumps by
    2 pi at the hole (the subsets' sums get the step term)."""
    from imunav.gpsvel import _latency as g
    from test_gpsvel import _turning_drive

    steps = []
    real = g.unwrap_correction

    def spy(dd):
        out = real(dd)
        steps.append(bool(np.any(out != 0.0)))
        return out

    monkeypatch.setattr(g, "unwrap_correction", spy)
    imu, gps = _turning_drive(0.3, antenna_m=1.0, seed=4)
    new, old = _both(_with_gyro_bias(imu, 0.05), gps)
    assert any(steps)
    _assert_same(new, old)


def _drop(gps: GpsData, keep: np.ndarray) -> GpsData:
    from dataclasses import fields, replace

    per_fix = {f.name: getattr(gps, f.name)[keep] for f in fields(gps)
               if isinstance(getattr(gps, f.name), np.ndarray)
               and getattr(gps, f.name).shape[:1] == gps.stamp_s.shape}
    return replace(gps, **per_fix)


def test_same_as_before_with_gaps_nans_and_repeats():
    """Gaps (a hole inside a block, one at a block edge), lost fixes (NaN) and repeated
    fixes change the neighbours of many fixes: every subset still agrees."""
    from dataclasses import replace

    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(0.4, antenna_m=1.5, seed=5)
    t = gps.stamp_s
    keep = ~(((t > 150) & (t < 170)) | ((t > 370.5) & (t < 374)) | ((t > 520) & (t < 522)))
    g2 = _drop(gps, keep)
    e, n = g2.utm_e_m.copy(), g2.utm_n_m.copy()
    e[[40, 41, 300]] = np.nan
    e[200], n[200] = e[199], n[199]  # a repeated fix
    g2 = replace(g2, utm_e_m=e, utm_n_m=n)
    new, old = _both(imu, g2)
    assert np.isfinite(old.from_speed_s) and np.isfinite(old.from_course_s)
    _assert_same(new, old)
    new, old = _both(imu, g2, blocks=5, max_lag_s=1.0, min_speed_mps=5.0)
    _assert_same(new, old)


@pytest.mark.parametrize("rate_hz", [40.0, 200.0])
@pytest.mark.parametrize("seed", [1, 2])
def test_same_as_before_on_simulated_drives(rate_hz, seed):
    from imunav.sim import get_scenario, simulate

    rec = simulate(get_scenario("driving", duration_s=900), seed=seed, rate_hz=rate_hz).recording
    new, old = _both(rec.require_imu(), rec.gps)
    assert np.isfinite(old.std_s)
    _assert_same(new, old)


def test_same_as_before_on_the_real_ruggles_drive():
    from imunav.io import load

    drive = load([real_path("ruggles-2024-ros1", "driving", "town_imu.csv"),
                  real_path("ruggles-2024-ros1", "driving", "town_gps.bag")])
    new, old = _both(drive.require_imu(), drive.require_gps())
    assert new.latency_s == pytest.approx(0.62, abs=0.02)
    _assert_same(new, old)


def test_interp_row_is_np_interp_bit_for_bit():
    """The compiled lagged interpolation equals np.interp exactly: uneven and repeated
    stamps, queries on the stamps, outside them, NaN values."""
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate([1.7e9 + np.cumsum(rng.uniform(0.001, 0.05, 4000)),
                                np.full(3, 1.7e9 + 50.0)]))
    t[100] = t[101]  # a repeated stamp
    f = np.cumsum(rng.normal(size=t.size))
    f[2000] = np.nan
    lags = np.arange(-1.5, 1.5 + 0.01, 0.02)
    ts = np.concatenate([rng.uniform(t[0] - 3, t[-1] + 3, 300), t[95:110] + lags[40],
                         [t[0] - 10.0, t[-1] + 10.0]])
    for off in (0.0, 0.5, -0.5):
        out = np.empty(lags.size)
        ref = np.interp((ts[:, None] - lags[None, :] + off).ravel(), t, f).reshape(-1, lags.size)
        for m in range(ts.size):
            _interp_row(t, f, ts[m], lags, off, int(rng.integers(0, t.size)), out)
            np.testing.assert_array_equal(out, ref[m])


def test_speed_pass_integrates_like_cumulative_trapezoid():
    """The compiled speed pass's double integral is scipy's, bit for bit."""
    from imunav.gpsvel._latency_kernels import _speed_rows

    rng = np.random.default_rng(4)
    t = 1.7e9 + np.cumsum(rng.uniform(0.02, 0.03, 5000))
    acc = rng.normal(size=t.size)
    tk = t[100:4900:40]
    lags = np.arange(-1.5, 1.5 + 0.01, 0.02)
    one = np.ones(1)
    *_, pos = _speed_rows(t, acc, tk, lags, np.zeros(tk.size, np.int64), True, one, one, one,
                          np.zeros(tk.size), np.zeros(tk.size, bool),
                          np.zeros(tk.size, np.int64), 1)
    ref = cumulative_trapezoid(cumulative_trapezoid(acc, t, initial=0.0), t, initial=0.0)
    np.testing.assert_array_equal(pos, ref)


def test_same_as_before_with_a_gappy_gyro_and_a_wrapped_yaw():
    """The plain paths of the yaw: NaN gyro samples and a repeated IMU stamp (the gyro is
    interpolated), and a given yaw wrapped to (-pi, pi] with NaNs (it is unwrapped)."""
    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(0.5, antenna_m=1.0, seed=6)
    gyro = imu.gyro_b.copy()
    gyro[1000:1040, 2] = np.nan
    t = imu.stamp_s.copy()
    t[5001] = t[5000]
    bad = ImuData(stamp_s=t, acc_b=imu.acc_b, gyro_b=gyro, mag_b=imu.mag_b)
    _assert_same(*_both(bad, gps))
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (imu.gyro_b[1:, 2] + imu.gyro_b[:-1, 2])
                                           * np.diff(imu.stamp_s))])
    wrapped = np.angle(np.exp(1j * (yaw + 3.0)))
    wrapped[[7000, 7001, 15000]] = np.nan
    new, old = _both(imu, gps, yaw_rel=wrapped)
    assert np.isfinite(old.from_course_s)
    _assert_same(new, old)
    _assert_same(*_both(imu, gps, yaw_rel=yaw + 3.0))


def test_tridiagonal_solve_is_lapacks():
    """The compiled tridiagonal Cholesky solve equals scipy's banded one; an indefinite
    matrix is reported by a NaN pivot."""
    from scipy.linalg import cho_solve_banded, cholesky_banded

    from imunav.gpsvel._latency_kernels import _tridiag_solve

    rng = np.random.default_rng(8)
    n = 60
    off = rng.uniform(-1.0, 1.0, n - 1)
    diag = 2.5 + rng.uniform(0.0, 1.0, n)
    rhs = rng.normal(size=(n, 7))
    ab = np.zeros((2, n))
    ab[0, 1:] = off
    ab[1] = diag
    fac = cholesky_banded(ab, lower=False)
    ud, x = _tridiag_solve(diag, off, rhs)
    np.testing.assert_allclose(ud, fac[1], rtol=1e-14)
    np.testing.assert_allclose(x, cho_solve_banded((fac, False), rhs), rtol=1e-12, atol=1e-14)
    diag[30] = -1.0
    ud, _ = _tridiag_solve(diag, off, rhs)
    assert np.isnan(ud[30:]).all() and np.isfinite(ud[:30]).all()


@pytest.mark.parametrize("decline", ["always", "subsets"])
def test_same_as_before_when_the_banded_solve_declines(monkeypatch, decline):
    """Where the tridiagonal normal matrix is (near) singular the reference solvers take
    over (forced here): the same numbers."""
    from imunav.gpsvel import _latency as g
    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(0.2, antenna_m=1.0, seed=7)
    old = old_estimate_gps_latency(imu, gps)
    real = g._solve_sums
    calls = []

    def fake(j, w, nk, cnt, *sums):
        calls.append(cnt)
        if decline == "always" or cnt < max(calls):
            return None
        return real(j, w, nk, cnt, *sums)

    monkeypatch.setattr(g, "_solve_sums", fake)
    _assert_same(estimate_gps_latency(imu, gps), old)
    assert len(calls) >= 2


@pytest.mark.parametrize("seed", [0, 3])
def test_single_signal_functions_same_as_before(seed):
    """latency_from_speed and latency_from_course (with and without the lever arm, other
    knots and lag grids) run on the same compiled passes: the same numbers."""
    from imunav.gpsvel import latency_from_course, latency_from_speed
    from imunav.stationary import gps_speed_at
    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(0.4, antenna_m=2.0, seed=seed)
    t = imu.stamp_s
    sg = gps_speed_at(gps.stamp_s, gps)
    acc = imu.acc_b[:, 0]
    for kw in ({}, {"max_lag_s": 1.0, "step_s": 0.05}):
        a = latency_from_speed(t, acc, gps.stamp_s, sg, **kw)
        b = old_latency_from_speed(t, acc, gps.stamp_s, sg, **kw)
        assert np.isfinite(b) and a == pytest.approx(b, abs=1e-10)
    gv = gps_velocity(gps)
    ok = gv.speed_mps > 3.0
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (imu.gyro_b[1:, 2] + imu.gyro_b[:-1, 2])
                                           * np.diff(t))])
    args = (t, yaw, gv.stamp_s[ok], gv.course_rad[ok], gv.speed_mps[ok])
    for kw in ({}, {"fit_antenna": False}, {"drift_knot_s": 60.0, "step_s": 0.03},
               {"max_lag_s": 0.8}):
        a = latency_from_course(*args, **kw)
        b = old_latency_from_course(*args, **kw)
        for x, y in zip(a, b, strict=True):
            assert (np.isnan(x) and np.isnan(y)) or x == pytest.approx(y, abs=1e-10), kw


@settings(max_examples=8, deadline=None)
@given(blocks=st.integers(3, 12), max_lag=st.sampled_from([0.7, 1.0, 1.5, 2.0]),
       min_speed=st.floats(1.0, 6.0), drop=st.floats(0.0, 0.3), seed=st.integers(0, 99))
def test_same_as_before_for_any_settings_and_lost_fixes(blocks, max_lag, min_speed, drop,
                                                         seed):
    from test_gpsvel import _turning_drive

    imu, gps = _turning_drive(0.3, antenna_m=1.0, seed=seed)
    keep = np.random.default_rng(seed).uniform(size=len(gps)) >= drop
    g2 = _drop(gps, keep)
    new, old = _both(imu, g2, blocks=blocks, max_lag_s=max_lag, min_speed_mps=min_speed)
    _assert_same(new, old)
