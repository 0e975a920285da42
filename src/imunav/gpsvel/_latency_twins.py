"""Numpy twins of the latency search's kernels (:mod:`._latency_kernels`): the same
arguments, the same numbers bit for bit (the same expressions, the sums in the same
sequential order: ``np.cumsum`` along the samples, ``np.add.at`` in the fixes' order), so
that a first run (the kernels not compiled yet, :func:`imunav._jit.compiled`) computes
them at once instead of waiting 3-4 s for the compiler. Whole arrays over (fixes x lags);
the only Python loop is over the spline knots of the tridiagonal solve (tens of them)."""

from __future__ import annotations

import numpy as np

__all__: list[str] = []  # private: imunav.gpsvel._latency picks them


def _interp_rows(t, f, tq, off):
    """``np.interp((tq - lags) + off, t, f)`` for the (fixes, lags) grid ``tq`` of
    ``tm - lags`` values: :func:`._latency_kernels._interp_row` per fix."""
    return np.interp(tq + off, t, f)


def _yaw_scan_twin(t, g, integrate, out):
    """:func:`._latency_kernels._yaw_scan`."""
    n = t.size
    with np.errstate(invalid="ignore"):
        if integrate:
            if n == 0:
                return True, True
            dt = np.diff(t)
            clean = bool(np.all(dt > 0) and np.all(np.isfinite(g)))
            dt = np.where((dt > 1.0) | (dt < 0), 0.0, dt)
            out[0] = 0.0
            np.cumsum(0.5 * (g[1:] + g[:-1]) * dt, out=out[1:])
            smooth = bool(np.all(np.abs(np.diff(out)) < np.pi))
            return clean, smooth
        return bool(np.all(np.isfinite(g))), bool(np.all(np.abs(np.diff(g)) < np.pi))


def _tridiag_solve_twin(diag, off, rhs):
    """:func:`._latency_kernels._tridiag_solve`: the same recurrences, knot by knot, each
    over every column at once."""
    n, nr = rhs.shape
    ud = np.full(n, np.nan)
    uo = np.zeros(n)
    x = np.empty((n, nr))
    for k in range(n):
        a = diag[k]
        if k > 0:
            uo[k] = off[k - 1] / ud[k - 1]
            a = a - uo[k] * uo[k]
        if not a > 0:
            return ud, x
        ud[k] = np.sqrt(a)
    x[0] = rhs[0] / ud[0]
    for k in range(1, n):
        x[k] = (rhs[k] - uo[k] * x[k - 1]) / ud[k]
    x[n - 1] = x[n - 1] / ud[n - 1]
    for k in range(n - 2, -1, -1):
        x[k] = (x[k] - uo[k + 1] * x[k + 1]) / ud[k]
    return ud, x


def _speed_rows_twin(t, acc, tk, lags, j0, uniform, ga, gb, gc, dg, keep, blk, nblk):
    """:func:`._latency_kernels._speed_rows`."""
    n = t.size
    pos = np.empty(n)
    if n:
        pos[0] = 0.0
        dt = np.diff(t)
        vel = np.empty(n)
        vel[0] = 0.0
        np.cumsum(dt * (acc[1:] + acc[:-1]) / 2.0, out=vel[1:])
        np.cumsum(dt * (vel[1:] + vel[:-1]) / 2.0, out=pos[1:])
    m_n, nl = tk.size, lags.size
    p = np.interp((tk[:, None] - lags[None, :]) + 0.0, t, pos) if m_n else np.empty((0, nl))
    s1 = np.zeros((nblk, nl))
    s2 = np.zeros((nblk, nl))
    if m_n < 3:
        return p, s1, s2, pos
    spd = np.empty((m_n, nl))  # spd[k], k = 1..m_n-2, and the ends repeated
    spd[1:-1] = (p[2:] - p[:-2]) / (tk[2:] - tk[:-2])[:, None]
    spd[0] = spd[1]
    spd[-1] = spd[-2]
    ks = np.flatnonzero(keep[1:-1]) + 1
    if uniform:
        di = (spd[ks + 1] - spd[ks - 1]) / (2.0 * ga[0])
    else:
        di = (ga[ks][:, None] * spd[ks - 1] + gb[ks][:, None] * spd[ks]
              + gc[ks][:, None] * spd[ks + 1])
    d = di - dg[ks][:, None]
    np.add.at(s1, blk[ks], d)
    np.add.at(s2, blk[ks], d * d)
    return p, s1, s2, pos


def _course_rows_twin(t, y, ts, c, v, lags, h, j0):
    """:func:`._latency_kernels._course_rows`."""
    tq = ts[:, None] - lags[None, :]
    ya = _interp_rows(t, y, tq, 0.0)
    yb = _interp_rows(t, y, tq, h)
    yc = _interp_rows(t, y, tq, -h)
    x = c[:, None] - ya
    u = (yb - yc) / (2 * h) / v[:, None]
    step = np.zeros_like(x)
    dd = x[1:] - x[:-1]
    with np.errstate(invalid="ignore"):
        big = ~(np.abs(dd) < np.pi)
        md = np.mod(dd + np.pi, 2 * np.pi) - np.pi
    md = np.where((md == -np.pi) & (dd > 0), np.pi, md)
    step[1:] = np.where(big, md - dd, 0.0)
    return x + np.cumsum(step, axis=0), u


def _course_stats_twin(d, u, lo, hi, step, j, w, blk, nblk, nk, coef, xa):
    """:func:`._latency_kernels._course_stats`."""
    nl = d.shape[1]
    srr = np.zeros((nblk, nl))
    suu = np.zeros((nblk, nl))
    sru = np.zeros((nblk, nl))
    br = np.zeros((nblk, nk, nl))
    bu = np.zeros((nblk, nk, nl))
    ms = np.arange(lo, hi, step)
    if ms.size == 0:
        return srr, suu, sru, br, bu
    b, k, w1 = blk[ms], j[ms], w[ms][:, None]
    w0 = 1.0 - w1
    um = u[ms]
    r = d[ms] - (w0 * coef[k] + w1 * coef[k + 1]) - xa[None, :] * um
    np.add.at(srr, b, r * r)
    np.add.at(suu, b, um * um)
    np.add.at(sru, b, r * um)
    # each fix adds to its knot, then to the next: interleaved, in the fixes' order
    bb = np.repeat(b, 2)
    kk = np.column_stack([k, k + 1]).ravel()
    np.add.at(br, (bb, kk), np.stack([w0 * r, w1 * r], axis=1).reshape(-1, nl))
    np.add.at(bu, (bb, kk), np.stack([w0 * um, w1 * um], axis=1).reshape(-1, nl))
    return srr, suu, sru, br, bu
