"""Bias removal of the integrated forward acceleration: the lab's per-stop means, the interpolated bias with closed segments, and the GPS least-squares fit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .._signals import cumulative_trapezoid
from ..stationary import stationary_periods
from ._settings import VelocitySettings


def _anchor_prev(still: np.ndarray) -> np.ndarray:
    """Index of the last stationary sample at or before each sample (-1 if none)."""
    idx = np.where(still, np.arange(still.shape[0]), -1)
    return np.maximum.accumulate(idx)


def _anchor_next(still: np.ndarray) -> np.ndarray:
    """Index of the first stationary sample at or after each sample (N if none)."""
    n = still.shape[0]
    idx = np.where(still, np.arange(n), n)
    return np.minimum.accumulate(idx[::-1])[::-1]


def _integrate_with_resets(
    t: np.ndarray, a: np.ndarray, still: np.ndarray, reset: bool
) -> np.ndarray:
    """Integral of ``a`` restarted from zero at every stationary sample (if ``reset``)."""
    big = cumulative_trapezoid(a, t, initial=0.0)
    if not reset or not still.any():
        return big
    anc = _anchor_prev(still)
    v = big - np.where(anc >= 0, big[np.maximum(anc, 0)], 0.0)
    v[still] = 0.0
    return v


def _period_means(a: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(a)])
    return (c[stops] - c[starts]) / (stops - starts)


def _bias_lab(t, a, still, starts, stops):
    means = _period_means(a, starts, stops)
    k = np.clip(np.searchsorted(starts, np.arange(t.shape[0]), side="right") - 1, 0, None)
    return means[k]


def _bias_interp(t, a, still, starts, stops):
    means = _period_means(a, starts, stops)
    mids = 0.5 * (t[starts] + t[stops - 1])
    return np.interp(t, mids, means)


def _close_segments(t, a_corr, still, bias):
    """Extra constant bias per moving segment between two stops so that v ends at zero."""
    n = t.shape[0]
    big = cumulative_trapezoid(a_corr, t, initial=0.0)
    prev = _anchor_prev(still)
    nxt = _anchor_next(still)
    seg = (~still) & (prev >= 0) & (nxt < n)
    extra = np.zeros(n)
    if seg.any():
        p, q = prev[seg], nxt[seg]
        dur = t[q] - t[p]
        extra[seg] = (big[q] - big[p]) / np.where(dur > 0, dur, np.inf)
    return bias + extra


def _count_le(edges: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N,) int: how many of the sorted ``edges`` are <= each ``t`` (=
    ``np.searchsorted(edges, t, side="right")``); for sorted ``t`` (IMU stamps) from the
    few positions of the edges in ``t`` and one cumulative sum instead of a binary search
    per sample."""
    if t.shape[0] < 2 or not bool(np.all(t[1:] >= t[:-1])):
        return np.searchsorted(edges, t, side="right")
    pos = np.searchsorted(t, edges, side="left")  # first sample at or after each edge
    return np.cumsum(np.bincount(pos, minlength=t.shape[0] + 1)[: t.shape[0]])


def _solve_normal(ata: np.ndarray, atb: np.ndarray) -> np.ndarray:
    """Solve the (K x K, unit-diagonal) normal equations of the gps_ls fit by Cholesky
    (K^3/3 flops; on a 7-hour drive K = 418: ~5 ms against ~90 ms for the SVD), falling
    back to the SVD least squares (minimum norm) when the matrix is not clearly positive
    definite: a Cholesky pivot below 1e-6 of the largest means cond > ~1e12."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    try:
        cf = cho_factor(ata, lower=False, check_finite=True)
        piv = np.abs(np.diag(cf[0]))
        if piv.min() > 1e-6 * piv.max():
            return cho_solve(cf, atb)
    except (LinAlgError, ValueError):
        pass
    return np.linalg.lstsq(ata, atb, rcond=None)[0]


def _bias_gps_ls(t, a, still, tg, sg, s: VelocitySettings, dt: float):
    """Piecewise-constant bias (and scale) by least squares to GPS speed and stops.

    v(t) = scale * A(t) + c - B(t), A the integral of a, B the integral of the bias: B is
    piecewise linear, so it is parameterised by its values at the knots (B_0 = 0) and each
    observation row has two non-zeros; a jump penalty row (bias_k - bias_(k-1)) has three.
    The sparse system is solved through its small (K x K) normal equations, columns
    scaled to unit norm first. Returns (bias per sample (of a, so that
    v = scale * integral(a - bias)), scale, v).
    """
    from scipy import sparse

    t0 = t[0]
    big = cumulative_trapezoid(a, t, initial=0.0)
    span = t[-1] - t0
    k = max(int(np.ceil(span / max(s.gps_segment_s, 1e-3))), 1)
    knots = t0 + np.linspace(0.0, span, k + 1)
    seg_len = np.diff(knots)

    # observations: GPS speed at the fixes, zero at stops (decimated to ~1 Hz)
    ok = np.isfinite(sg) & (tg >= t[0]) & (tg <= t[-1])
    to, vo = tg[ok], sg[ok]
    if still.any():
        step = max(int(round(1.0 / dt)), 1)
        ts = t[np.flatnonzero(still)[::step]]
        to = np.concatenate([to, ts])
        vo = np.concatenate([vo, np.zeros(ts.size)])
    m = to.size
    ao = np.interp(to, t, big)
    nfix = 2 if s.gps_fit_scale else 1
    ncol = nfix + k  # [scale], c, B_1..B_K

    rows, cols, vals = [], [], []

    def add(r: np.ndarray, c: np.ndarray, v: np.ndarray) -> None:
        rows.append(r)
        cols.append(c)
        vals.append(v)

    r_obs = np.arange(m)
    if s.gps_fit_scale:
        add(r_obs, np.zeros(m, int), ao)
    add(r_obs, np.full(m, nfix - 1), np.ones(m))
    j = np.clip(np.searchsorted(knots, to, side="right") - 1, 0, k - 1)
    f = (to - knots[j]) / seg_len[j]
    left = j >= 1  # B_0 = 0 has no column
    add(r_obs[left], nfix + j[left] - 1, -(1 - f[left]))
    add(r_obs, nfix + j, -f)
    rhs = vo if s.gps_fit_scale else vo - ao
    if k > 1:
        w = s.gps_bias_jump_weight_s
        kk = np.arange(1, k)  # jump between bias_(kk-1) and bias_kk
        rp = m + kk - 1
        add(rp, nfix + kk, w / seg_len[kk])
        add(rp, nfix + kk - 1, -w * (1 / seg_len[kk] + 1 / seg_len[kk - 1]))
        inner = kk >= 2
        add(rp[inner], nfix + kk[inner] - 2, w / seg_len[kk[inner] - 1])
        rhs = np.concatenate([rhs, np.zeros(k - 1)])
    design = sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(rhs.size, ncol),
    )
    norms = np.sqrt(np.asarray(design.multiply(design).sum(axis=0)).ravel())
    norms[norms == 0] = 1.0
    ds = design @ sparse.diags(1.0 / norms)
    ata = (ds.T @ ds).toarray()
    atb = ds.T @ rhs
    sol = _solve_normal(ata, atb) / norms
    if s.gps_fit_scale:
        scale, c, b_k = float(sol[0]), float(sol[1]), sol[2:]
        if not (0.5 < scale < 2.0):
            # an implausible scale means the fit is degenerate: refit without it
            return _bias_gps_ls(t, a, still, tg, sg, replace(s, gps_fit_scale=False), dt)
    else:
        scale, c, b_k = 1.0, float(sol[0]), sol[1:]
    b_knots = np.concatenate([[0.0], b_k])
    bias_piece = np.diff(b_knots) / seg_len
    piece = np.clip(_count_le(knots, t) - 1, 0, k - 1)
    v = scale * big + c - np.interp(t, knots, b_knots)
    return bias_piece[piece] / scale, scale, v


def _past_coverage(t, a, still, v, bias, scale, i0, close):
    """Velocity and bias from sample ``i0`` (the last one with GPS) to the end, in place.

    No GPS constrains the fitted bias there, so it is not used: the bias of the last
    GPS-covered sample is held until the first stop, each stop's mean acc applies from
    that stop on (the lab method), the velocity restarts from zero at every stop and,
    with ``close``, the stretch from the last fix to the first stop is closed so that it
    reaches zero there (a car does not reverse).
    """
    idx = np.arange(i0, t.shape[0])
    ts, aa, st = t[idx], a[idx], still[idx]
    b = np.full(idx.size, bias[i0])
    starts, stops = stationary_periods(st)
    if starts.size:
        means = _period_means(aa, starts, stops)
        k = np.searchsorted(starts, np.arange(idx.size), side="right") - 1
        b = np.where(k >= 0, means[np.maximum(k, 0)], b)
    inc = cumulative_trapezoid(scale * (aa - b), ts, initial=0.0)
    anc = _anchor_prev(st)
    vv = np.where(anc >= 0, inc - inc[np.maximum(anc, 0)], v[i0] + inc)
    if close and starts.size and starts[0] > 0:
        q = int(starts[0])
        dur = ts[q] - ts[0]
        if dur > 0:
            extra = (v[i0] + inc[q]) / dur  # the velocity the stretch ends with
            vv[:q] -= extra * (ts[:q] - ts[0])
            b[:q] += extra / scale
    vv[st] = 0.0
    v[idx] = vv
    bias[idx] = b


def _hold_outside_gps(t, a, still, v, bias, scale, tg, sg, close):
    """Apply :func:`_past_coverage` after the last and before the first GPS speed fix.

    Returns the seconds of IMU data outside the GPS coverage (before, after)."""
    ok = np.isfinite(sg) & (tg >= t[0]) & (tg <= t[-1])
    if not ok.any():
        return 0.0, 0.0
    t_lo, t_hi = float(tg[ok].min()), float(tg[ok].max())
    after = before = 0.0
    i_hi = int(np.searchsorted(t, t_hi, side="right")) - 1
    if i_hi < t.shape[0] - 1:
        _past_coverage(t, a, still, v, bias, scale, max(i_hi, 0), close)
        after = float(t[-1] - t_hi)
    i_lo = int(np.searchsorted(t, t_lo, side="left"))
    if i_lo > 0:
        # the same, backwards in time: v'(t') = v(t) with t' = -t, so dv'/dt' = -(a - b);
        # only samples 0..i_lo take part (reversed, i_lo is the first)
        lo = slice(i_lo, None, -1)
        vr, br = v[lo].copy(), -bias[lo]
        _past_coverage(-t[lo], -a[lo], still[lo], vr, br, scale, 0, close)
        v[: i_lo + 1] = vr[::-1]
        bias[: i_lo + 1] = -br[::-1]
        before = float(t_lo - t[0])
    return before, after
