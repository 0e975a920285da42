"""The GPS latency on the IMU clock from the speed and the course signals (:func:`estimate_gps_latency`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._arrays import kernel_array
from .._jit import compiled
from ..filters import unwrap, unwrap_correction
from ..model import GpsData, ImuData
from ._latency_kernels import _course_rows, _course_stats, _speed_rows, _tridiag_solve, _yaw_scan
from ._latency_twins import (
    _course_rows_twin,
    _course_stats_twin,
    _speed_rows_twin,
    _tridiag_solve_twin,
    _yaw_scan_twin,
)
from ._velocity import gps_speed_at, gps_velocity

__all__ = ["GpsLatency", "estimate_gps_latency", "latency_from_speed", "latency_from_course", "antenna_from_course"]


@dataclass(frozen=True)
class GpsLatency:
    """How late the GPS stamps are on the IMU clock: a fix stamped ``t`` was valid at
    ``t - latency_s``."""

    latency_s: float
    """Combined estimate, s (0.0 when neither signal could give one; see ``notes``)."""
    std_s: float
    """Standard uncertainty of ``latency_s``, s (NaN when not estimated)."""
    from_speed_s: float
    """From forward acceleration vs GPS speed, s (NaN: not observable)."""
    from_speed_std_s: float
    """Block-jackknife standard uncertainty of ``from_speed_s``, s."""
    from_course_s: float
    """From gyro yaw vs GPS course, antenna lever arm fitted, s (NaN: not observable)."""
    from_course_std_s: float
    """Block-jackknife standard uncertainty of ``from_course_s``, s."""
    antenna_ahead_m: float
    """Antenna lever arm ahead of the rotation centre fitted with the course, m (NaN)."""
    notes: tuple[str, ...] = ()
    """What was used and why (one signal missing, the two disagreeing)."""

    @property
    def estimated(self) -> bool:
        """True when at least one signal gave an estimate."""
        return bool(np.isfinite(self.std_s))

    def to_json(self) -> dict:
        """The numbers, NaN as None."""
        def f(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {"latency_s": f(self.latency_s), "std_s": f(self.std_s),
                "from_speed_s": f(self.from_speed_s),
                "from_speed_std_s": f(self.from_speed_std_s),
                "from_course_s": f(self.from_course_s),
                "from_course_std_s": f(self.from_course_std_s),
                "antenna_ahead_m": f(self.antenna_ahead_m), "notes": list(self.notes)}


_STEP_S = 0.02
"""Lag grid step of the latency searches, s (the default ``step_s``)."""
_DRIFT_KNOT_S = 120.0
"""Knot spacing of the course model's drift, s (the default ``drift_knot_s``)."""



def _pick(kernel_fn, twin_fn):
    """The compiled kernel, or during a first run (not compiled yet) its numpy twin: the
    same numbers (:mod:`._latency_twins`)."""
    return kernel_fn if compiled(kernel_fn) else twin_fn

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


def latency_from_speed(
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
    return _speed_latency_jackknife(t, acc_forward_mps2, tg, sg, ok, lags, 0)[0]


def _speed_ok(t: np.ndarray, tg: np.ndarray, sg: np.ndarray, max_lag_s: float) -> np.ndarray:
    """The fixes :func:`latency_from_speed` uses (elementwise: a subset of fixes keeps its
    own)."""
    return np.isfinite(sg) & (tg >= t[0] + max_lag_s + 2.5) & (tg <= t[-1] - max_lag_s - 2.5)


def _hat_basis(x: np.ndarray, knot_s: float) -> np.ndarray:
    """(M, K) piecewise-linear (hat) basis on knots every ``knot_s`` over the span of x."""
    span = float(x[-1] - x[0]) if x.size else 0.0
    k = max(int(np.ceil(span / knot_s)), 1)
    knots = x[0] + np.linspace(0.0, span, k + 1)
    eye = np.eye(k + 1)
    return np.column_stack([np.interp(x, knots, eye[j]) for j in range(k + 1)])


def latency_from_course(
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
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * step_s, step_s)
    lag, _, x_a = _course_latency_jackknife(t, y, ts, c, v, ok, lags, 0, drift_knot_s,
                                            fit_antenna)
    if not np.isfinite(lag):
        return nan  # no turns (or the minimum at the edge): the timing is not observable
    return lag, (x_a if fit_antenna else float("nan"))


def _course_fit(t, y, ts, c, v, lags, fit_antenna: bool, drift_knot_s: float):
    """(residual RMS per lag, x_a per lag) of the course model, or None without turns."""
    yq, wq = _course_signals(t, y, ts, lags)
    return _course_solve(_wrap_diff(c, yq), wq, ts, v, lags, fit_antenna, drift_knot_s)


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


def antenna_from_course(
    stamp_s: np.ndarray,
    yaw_rel: np.ndarray,
    course_stamp_s: np.ndarray,
    course_rad: np.ndarray,
    speed_mps: np.ndarray,
    latency_s: float,
    *,
    drift_knot_s: float = 120.0,
) -> float:
    """The antenna's lever arm ahead of the rotation centre, m, at a given latency (the
    ``x_a`` of :func:`latency_from_course`'s model; NaN without turns)."""
    t = np.asarray(stamp_s, float)
    y = np.asarray(yaw_rel, float)
    ok_y = np.isfinite(y)
    if ok_y.sum() < 2:
        return float("nan")
    t, y = t[ok_y], unwrap(y[ok_y])
    ts = np.asarray(course_stamp_s, float)
    c = np.asarray(course_rad, float)
    v = np.asarray(speed_mps, float)
    ok = (np.isfinite(c) & np.isfinite(v) & (v > 0.5) & (ts - latency_s - 0.5 >= t[0])
          & (ts - latency_s + 0.5 <= t[-1]))
    if ok.sum() < 20:
        return float("nan")
    fit = _course_fit(t, y, ts[ok], c[ok], v[ok], np.array([float(latency_s)]), True,
                      drift_knot_s)
    return float("nan") if fit is None else float(fit[1][0])


# --- the latency jackknife from per-block sums --------------------------------------------
# Every estimate of estimate_gps_latency (the whole drive and each leave-one-block-out
# subset) is a function of sums over the fixes. One compiled pass over (fixes x lags) gives
# those sums per block; a subset's sums are the sums of its blocks plus the few terms its
# removed block changes (the fixes next to the hole, the course's unwrap step across it);
# only a subset whose hat-basis knots move (first or last block left out) needs one more
# pass over its fixes. The arithmetic per element is that of the previous implementation
# (which re-solved every subset; kept verbatim as the oracle in
# tests/test_gpsvel_speed_oracle.py), so the results agree to rounding (~1e-13 s).


def _knots_of(ts: np.ndarray, knot_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(knots, j, w) of the hat basis over the span of ``ts``: fix ``m`` has the weights
    ``1 - w[m]`` and ``w[m]`` on the knots ``j[m]`` and ``j[m] + 1``."""
    span = float(ts[-1] - ts[0])
    k = max(int(np.ceil(span / knot_s)), 1)
    knots = ts[0] + np.linspace(0.0, span, k + 1)
    j = np.clip(np.searchsorted(knots, ts, side="right") - 1, 0, k - 1)
    w = np.clip((ts - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    return knots, j, w


def _solve_sums(j, w, nk: int, cnt: int, rr, uu, ru, rb, ub):
    """(cost per lag, x_a per lag, drift coefficients (knots, lags)) of the least squares
    ``r ~ B c + x_a u`` from its sums (``rr`` = sum r^2, ``uu``, ``ru``, ``rb`` = B^T r,
    ``ub`` = B^T u; ``j, w`` of the fixes for B^T B); the drift projected out through the
    tridiagonal normal matrix (Frisch-Waugh), as :func:`_course_solve_banded`. None when
    that matrix is (near) singular."""
    w0 = 1.0 - w
    diag = np.bincount(j, w0 * w0, nk) + np.bincount(j + 1, w * w, nk)
    off = np.bincount(j, w0 * w, nk)[:-1]
    empty = diag == 0.0
    diag[empty] = 1.0
    nl = rr.size
    rhs = np.concatenate([rb, ub], axis=1)
    rhs[empty] = 0.0
    ud, sol = _pick(_tridiag_solve, _tridiag_solve_twin)(diag, off, rhs)
    piv = ud ** 2
    if not np.all(np.isfinite(piv)) or piv.min() < 1e-9 * piv.max():
        return None
    cr, cu = sol[:, :nl], sol[:, nl:]
    rr_p = rr - np.sum(rhs[:, :nl] * cr, axis=0)
    uu_p = uu - np.sum(rhs[:, nl:] * cu, axis=0)
    ru_p = ru - np.sum(rhs[:, :nl] * cu, axis=0)
    xa = np.where(uu_p > 0, ru_p / np.where(uu_p > 0, uu_p, 1.0), 0.0)
    cost_sq = np.maximum((rr_p - 2.0 * xa * ru_p + xa * xa * uu_p) / cnt, 0.0)
    return np.sqrt(cost_sq), xa, cr - xa[None, :] * cu


def _block_ranges(idx: np.ndarray, m: int, blocks: int) -> np.ndarray:
    """(blocks + 1,) positions in the sorted item indices ``idx`` where each of the
    jackknife's ``blocks`` contiguous blocks of ``m`` items (``linspace`` edges) starts."""
    edges = np.linspace(0, m, blocks + 1).astype(int)
    return np.searchsorted(idx, edges, side="left")


def _jackknife_se(est: list[float]) -> float:
    """The block-jackknife standard error of the finite leave-one-block-out estimates
    (NaN when fewer than 3)."""
    e = np.asarray([x for x in est if np.isfinite(x)], float)
    if e.size < 3:
        return float("nan")
    k = e.size
    return float(np.sqrt((k - 1) / k * np.sum((e - e.mean()) ** 2)))


def _speed_keep(tk: np.ndarray, sk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the fixes the speed signal compares: moving, regular spacing, not at an end; the
    GPS speed derivative at every fix)."""
    dg = np.gradient(sk, tk)
    keep = np.concatenate([[False], np.diff(tk) < 1.6 * np.median(np.diff(tk))])
    keep[:-1] &= keep[1:]
    moving = sk > 1.0
    keep &= moving & np.concatenate([[False], moving[:-1]]) & np.concatenate([moving[1:], [False]])
    keep[[0, -1]] = False
    return keep, dg


def _grad_coefs(tk: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray]:
    """np.gradient's interior coefficients along ``tk``, aligned with the fixes (uniform
    spacing: the spacing in the first array, as numpy then uses its other formula)."""
    dx = np.diff(tk)
    if (dx == dx[0]).all():
        return True, dx[:1].copy(), dx[:1].copy(), dx[:1].copy()
    dx1, dx2 = dx[:-1], dx[1:]
    a = np.zeros(tk.size)
    b = np.zeros(tk.size)
    c = np.zeros(tk.size)
    a[1:-1] = -(dx2) / (dx1 * (dx1 + dx2))
    b[1:-1] = (dx2 - dx1) / (dx1 * dx2)
    c[1:-1] = dx1 / (dx2 * (dx1 + dx2))
    return False, a, b, c


def _speed_d_at(p: np.ndarray, rows: np.ndarray, tq: np.ndarray, ks: np.ndarray,
                dg: np.ndarray) -> np.ndarray:
    """(len(ks), lags) the ``D`` of :func:`_speed_rows` at the positions ``ks`` (all in
    1..n-2) of the fix sequence ``rows`` (rows of ``p``, stamps ``tq``, GPS derivative
    ``dg``), with numpy's formulas for that sequence."""
    n = rows.size

    def spd(k: np.ndarray) -> np.ndarray:
        kk = np.clip(k, 1, n - 2)
        return (p[rows[kk + 1]] - p[rows[kk - 1]]) / (tq[kk + 1] - tq[kk - 1])[:, None]

    uniform, ga, gb, gc = _grad_coefs(tq)
    sm, s0, sp = spd(ks - 1), spd(ks), spd(ks + 1)
    if uniform:
        di = (sp - sm) / (2.0 * ga[0])
    else:
        di = ga[ks][:, None] * sm + gb[ks][:, None] * s0 + gc[ks][:, None] * sp
    return di - dg[ks][:, None]


def _speed_latency_jackknife(t, acc, tg, sg, ok_sp, lags, blocks: int):
    """(latency from the speed, its block-jackknife std) of :func:`estimate_gps_latency`
    (NaN, NaN when not observable; ``blocks=0``: no jackknife, std NaN)."""
    nan = float("nan")
    t = kernel_array(t, dtype=float)
    rows_g = np.flatnonzero(ok_sp)
    tk, sk = tg[rows_g], sg[rows_g]
    m = tk.size
    if m < 20:
        return nan, nan
    keep_f, dg_f = _speed_keep(tk, sk)
    if keep_f.sum() < 20 or np.std(dg_f[keep_f]) < 0.05:
        return nan, nan
    starts = _block_ranges(rows_g, tg.size, max(blocks, 1))
    blk = np.repeat(np.arange(max(blocks, 1)), np.diff(starts))
    uniform, ga, gb, gc = _grad_coefs(tk)
    j0 = np.searchsorted(t, tk - lags[-1] - 1e-3, side="right") - 1
    a = kernel_array(acc, dtype=float)
    p, s1b, s2b, _ = _pick(_speed_rows, _speed_rows_twin)(t, a, tk, lags, j0, uniform, ga, gb, gc, dg_f, keep_f, blk,
                                 max(blocks, 1))

    def cost(s1: np.ndarray, s2: np.ndarray, n: int) -> float:
        mean = s1 / n
        return _parabola_min(lags, np.sqrt(np.maximum(s2 / n - mean * mean, 0.0)))

    full = cost(s1b.sum(axis=0), s2b.sum(axis=0), int(keep_f.sum()))
    if not np.isfinite(full):
        return nan, nan
    all_rows = np.arange(m)
    est = []
    for b in range(blocks):
        q0, q1 = int(starts[b]), int(starts[b + 1])
        if q0 == q1:
            est.append(full)
            continue
        rows_s = np.concatenate([all_rows[:q0], all_rows[q1:]])
        n_s = rows_s.size
        if n_s < 20:
            est.append(nan)
            continue
        tks, sks = tk[rows_s], sk[rows_s]
        keep_s, dg_s = _speed_keep(tks, sks)
        if keep_s.sum() < 20 or np.std(dg_s[keep_s]) < 0.05:
            est.append(nan)
            continue
        # positions whose comparison the hole (or the new end) changes
        near = []
        if q0 > 0 and q1 < m:
            near.append(np.arange(q0 - 3, q0 + 3))
        if q0 == 0:
            near.append(np.arange(0, 3))
        if q1 == m:
            near.append(np.arange(n_s - 3, n_s))
        near.append(np.flatnonzero(keep_s != keep_f[rows_s]))
        ch = np.unique(np.concatenate(near))
        ch = ch[(ch >= 0) & (ch < n_s)]
        s1 = s1b.sum(axis=0) - s1b[b]
        s2 = s2b.sum(axis=0) - s2b[b]
        old = rows_s[ch]
        old = old[keep_f[old]]
        if old.size:
            d_old = _speed_d_at(p, all_rows, tk, old, dg_f)
            s1 = s1 - d_old.sum(axis=0)
            s2 = s2 - (d_old * d_old).sum(axis=0)
        new = ch[keep_s[ch]]
        if new.size:
            d_new = _speed_d_at(p, rows_s, tks, new, dg_s)
            s1 = s1 + d_new.sum(axis=0)
            s2 = s2 + (d_new * d_new).sum(axis=0)
        est.append(cost(s1, s2, int(keep_s.sum())))
    return full, _jackknife_se(est)


def _course_latency_jackknife(ty, yy, tc, cc, vc, okc, lags, blocks: int,
                              knot_s: float = _DRIFT_KNOT_S, fit_antenna: bool = True):
    """(latency from the course, its block-jackknife std, antenna lever arm) of
    :func:`estimate_gps_latency` (NaN where not observable; ``blocks=0``: no jackknife,
    std NaN; ``fit_antenna=False``: no lever-arm term, its value NaN)."""
    nan = float("nan")
    rows_c = np.flatnonzero(okc)
    m = rows_c.size
    if m < 20:
        return nan, nan, nan
    ts, c, v = tc[rows_c], cc[rows_c], vc[rows_c]
    ty, yy = kernel_array(ty, dtype=float), kernel_array(yy, dtype=float)
    h = 0.5
    # the yaw rate at the middle lag, exactly as _course_signals has it (the turns test)
    tq = ts - lags[lags.size // 2]
    w_mid = (np.interp(tq + h, ty, yy) - np.interp(tq - h, ty, yy)) / (2 * h)
    if float(np.std(w_mid)) < 0.02:
        return nan, nan, nan
    j0 = np.searchsorted(ty, ts - lags[-1] - h - 1e-3, side="right") - 1
    d, u = _pick(_course_rows, _course_rows_twin)(ty, yy, ts, c, v, lags, h, j0)
    if not fit_antenna:
        u[:] = 0.0  # a zero column: x_a = 0 and the fit is the drift's alone
    nblk = max(blocks, 1)
    starts = _block_ranges(rows_c, tc.size, nblk)
    blk = np.repeat(np.arange(nblk), np.diff(starts))
    zero_blk = np.zeros(m, np.int64)
    nl = lags.size

    def direct(sel: np.ndarray):  # the reference solvers, when the banded one declines
        dd = unwrap(kernel_array(d[sel].T), axis=1)
        uu = kernel_array(u[sel].T)
        if not fit_antenna:
            uu = None
        out = _course_solve_banded(dd, uu, ts[sel], knot_s)
        return out if out is not None else _course_solve_lstsq(dd, uu, ts[sel], lags, knot_s)

    def lag_of(cost: np.ndarray) -> float:
        return _parabola_min(lags, cost)

    knots, j, w = _knots_of(ts, knot_s)
    nk = knots.size
    # pass 1: the fit of the whole drive (a baseline); pass 2: the sums of its residuals
    # (every 8th fix is plenty for a baseline; all of them if that leaves a knot bare)
    fit0 = None
    for step in (8, 1):
        st = _pick(_course_stats, _course_stats_twin)(d, u, 0, m, step, j, w, zero_blk, 1, nk, np.zeros((nk, nl)),
                           np.zeros(nl))
        fit0 = _solve_sums(j[::step], w[::step], nk, len(range(0, m, step)),
                           *(a[0] for a in st))
        if fit0 is not None:
            break
    if fit0 is None:
        full_cost, full_xa = direct(np.ones(m, bool))
        l_co = lag_of(full_cost)
        x_a = float(np.interp(l_co, lags, full_xa)) if np.isfinite(l_co) else nan
        if not np.isfinite(l_co):
            return nan, nan, nan
        est = []
        for b in range(blocks):
            sel = np.ones(m, bool)
            sel[starts[b]:starts[b + 1]] = False
            if sel.sum() < 20 or float(np.std(w_mid[sel])) < 0.02:
                est.append(nan)
            else:
                est.append(lag_of(direct(sel)[0]))
        return l_co, _jackknife_se(est), x_a
    _, xa0, c0 = fit0
    srr, suu, sru, br, bu = _pick(_course_stats, _course_stats_twin)(d, u, 0, m, 1, j, w, blk, nblk, nk, c0, xa0)
    tot = [a.sum(axis=0) for a in (srr, suu, sru, br, bu)]
    fit1 = _solve_sums(j, w, nk, m, *tot)
    if fit1 is None:  # pragma: no cover - pass 1 solved the same matrix
        return nan, nan, nan
    full_cost, xa_r, c_r = fit1
    full_xa = xa0 + xa_r
    coef_full = c0 + c_r
    l_co = lag_of(full_cost)
    if not np.isfinite(l_co):
        return nan, nan, nan
    x_a = float(np.interp(l_co, lags, full_xa))
    w0 = 1.0 - w
    est = []
    for b in range(blocks):
        q0, q1 = int(starts[b]), int(starts[b + 1])
        if q0 == q1:
            est.append(l_co)
            continue
        sel = np.ones(m, bool)
        sel[q0:q1] = False
        n_s = m - (q1 - q0)
        if n_s < 20 or float(np.std(w_mid[sel])) < 0.02:
            est.append(nan)
            continue
        if 0 < q0 and q1 < m:  # same span, same knots: the sums of the other blocks
            s_rr = tot[0] - srr[b]
            s_uu = tot[1] - suu[b]
            s_ru = tot[2] - sru[b]
            s_rb = tot[3] - br[b]
            s_ub = tot[4] - bu[b]
            # unwrapped without the block, the fixes after the hole move by 2 pi k
            delta = unwrap_correction(d[q1] - d[q0 - 1])
            if np.any(delta != 0.0):
                n_post = m - q1
                sr_post = br[b + 1:].sum(axis=(0, 1))
                su_post = bu[b + 1:].sum(axis=(0, 1))
                b1_post = (np.bincount(j[q1:], w0[q1:], nk)
                           + np.bincount(j[q1:] + 1, w[q1:], nk))
                s_rr = s_rr + 2.0 * delta * sr_post + delta * delta * n_post
                s_ru = s_ru + delta * su_post
                s_rb = s_rb + b1_post[:, None] * delta[None, :]
            fit = _solve_sums(j[sel], w[sel], nk, n_s, s_rr, s_uu, s_ru, s_rb, s_ub)
            est.append(lag_of(fit[0]) if fit is not None else lag_of(direct(sel)[0]))
            continue
        # first or last block left out: the span, so the knots, change; one pass over the
        # rest with the whole drive's fit (evaluated at the new knots) as the baseline
        lo, hi = (q1, m) if q0 == 0 else (0, q0)
        kn_s, j_s, w_s = _knots_of(ts[lo:hi], knot_s)
        nks = kn_s.size
        jk = np.clip(np.searchsorted(knots, kn_s, side="right") - 1, 0, nk - 2)
        wk = np.clip((kn_s - knots[jk]) / (knots[jk + 1] - knots[jk]), 0.0, 1.0)
        base = (1.0 - wk)[:, None] * coef_full[jk] + wk[:, None] * coef_full[jk + 1]
        jj = np.zeros(m, np.int64)
        ww = np.zeros(m)
        jj[lo:hi], ww[lo:hi] = j_s, w_s
        st = _pick(_course_stats, _course_stats_twin)(d, u, lo, hi, 1, jj, ww, zero_blk, 1, nks, base, full_xa)
        fit = _solve_sums(j_s, w_s, nks, n_s, *(a[0] for a in st))
        est.append(lag_of(fit[0]) if fit is not None else lag_of(direct(sel)[0]))
    return l_co, _jackknife_se(est), x_a


def estimate_gps_latency(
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

    # every estimate (the whole drive and each jackknife subset) from per-block sums of
    # one compiled pass over (fixes x lags): see _speed_latency_jackknife and
    # _course_latency_jackknife
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * _STEP_S, _STEP_S)
    ok_sp = (_speed_ok(t, tg, sg, max_lag_s) if t.size >= 2 and tg.size >= 3
             else np.zeros(tg.size, bool))
    l_sp, s_sp = _speed_latency_jackknife(t, acc, tg, sg, ok_sp, lags, blocks)

    smooth = False  # the yaw's steps all below pi (known from the gyro pass)
    if yaw_rel is None:
        gz = kernel_array(imu.gyro_b[:, 2], dtype=float)
        yaw_rel = np.empty(t.size)
        clean, smooth = _pick(_yaw_scan, _yaw_scan_twin)(t, gz, True, yaw_rel)
        if not clean:  # gaps or repeated stamps: the plain path
            smooth = False
            ok = np.isfinite(gz)
            if ok.sum() >= 2:
                gz = np.interp(t, t[ok], gz[ok])
                dt = np.diff(t)
                dt = np.where((dt > 1.0) | (dt < 0), 0.0, dt)
                yaw_rel = np.concatenate([[0.0], np.cumsum(0.5 * (gz[1:] + gz[:-1]) * dt)])
            else:
                yaw_rel = None
    l_co = x_a = s_co = nan
    if yaw_rel is not None and tg.size >= 3:
        gv = gps_velocity(gps, max_gap_s=max_gap_s)
        sel = np.isfinite(gv.course_rad) & (gv.speed_mps > min_speed_mps)
        tc, cc, vc = gv.stamp_s[sel], gv.course_rad[sel], gv.speed_mps[sel]

        yr = kernel_array(yaw_rel, dtype=float)
        if not smooth:
            clean, smooth = _pick(_yaw_scan, _yaw_scan_twin)(t, yr, False, yr[:0])
            ok_y = np.ones(t.size, bool) if clean else np.isfinite(yr)
        else:
            ok_y = np.ones(t.size, bool)
        if ok_y.sum() >= 2:
            if ok_y.all():
                ty, yy = t, yr
            else:
                ty, yy = t[ok_y], yr[ok_y]
                smooth = bool(np.all(np.abs(np.diff(yy)) < np.pi))
            if not smooth:
                yy = unwrap(yy)  # (else np.unwrap is the identity)
            okc = (np.isfinite(cc) & np.isfinite(vc) & (vc > 0.5)
                   & (tc - max_lag_s - 0.5 >= ty[0]) & (tc + max_lag_s + 0.5 <= ty[-1]))
            l_co, s_co, x_a = _course_latency_jackknife(ty, yy, tc, cc, vc, okc, lags,
                                                         blocks)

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
