"""Compiled kernels of the latency search: one pass each over (fixes x lags)."""

from __future__ import annotations

import numpy as np

from .._jit import B1, B1_1D, F8, F8_1D, F8_2D, I8, I8_1D, kernel


# --- compiled kernels of the latency search (one pass each over fixes x lags) -------------
@kernel(F8_1D, F8_1D, F8, F8_1D, F8, I8, F8_1D, twin=True, nogil=True)
def _interp_row(t, f, tm, lags, off, j, out):  # pragma: no cover - compiled
    """``out[i] = np.interp((tm - lags[i]) + off, t, f)`` bit for bit (numpy's branches
    and arithmetic) for ascending ``lags``, walking the index from ``j`` (any index);
    returns the last index. One call per fix: the walk is a step or two per lag."""
    n = t.size
    t0 = t[0]
    tn = t[n - 1]
    for i in range(lags.size - 1, -1, -1):
        q = (tm - lags[i]) + off
        if q < t0:
            out[i] = f[0]
            continue
        if q >= tn:
            out[i] = f[n - 1]
            continue
        while j > 0 and t[j] > q:
            j -= 1
        while t[j + 1] <= q:
            j += 1
        if t[j] == q:
            out[i] = f[j]
            continue
        slope = (f[j + 1] - f[j]) / (t[j + 1] - t[j])
        r = slope * (q - t[j]) + f[j]
        if np.isnan(r):
            r = slope * (q - t[j + 1]) + f[j + 1]
            if np.isnan(r) and f[j] == f[j + 1]:
                r = f[j]
        out[i] = r
    return j


@kernel(F8_1D, F8_1D, B1, F8_1D, twin=True, nogil=True)
def _yaw_scan(t, g, integrate, out):  # pragma: no cover - compiled
    """One pass over the IMU for the course signal. ``integrate``: ``out`` = ``g`` (the
    gyro z) integrated by the trapezoid rule, steps over gaps > 1 s or backwards dropped
    (``np.cumsum(0.5 * (g[1:] + g[:-1]) * dt)`` term by term); else ``out`` is unused and
    ``g`` is the yaw. (every value finite and, integrating, the stamps increasing; every
    step of the yaw below pi, so that np.unwrap leaves it as it is)."""
    n = t.size
    clean = True
    smooth = True
    if integrate:
        if n:
            out[0] = 0.0
        for k in range(n - 1):
            dt = t[k + 1] - t[k]
            if not (dt > 0):
                clean = False
            if not np.isfinite(g[k + 1]):
                clean = False
            if (dt > 1.0) or (dt < 0):
                dt = 0.0
            out[k + 1] = out[k] + 0.5 * (g[k + 1] + g[k]) * dt
            if not abs(out[k + 1] - out[k]) < np.pi:
                smooth = False
        if n and not np.isfinite(g[0]):
            clean = False
    else:
        for k in range(n):
            if not np.isfinite(g[k]):
                clean = False
        for k in range(n - 1):
            if not abs(g[k + 1] - g[k]) < np.pi:
                smooth = False
    return clean, smooth


@kernel(F8_1D, F8_1D, F8_2D, twin=True, nogil=True)
def _tridiag_solve(diag, off, rhs):  # pragma: no cover - compiled
    """Cholesky ``U^T U`` of the symmetric tridiagonal matrix (``diag``, ``off``) and the
    solution of it for every column of ``rhs`` (n, k): (U's diagonal, solution). As
    LAPACK's pbtrf/pbtrs with one band, without a call per column; a non-positive
    pivot stops the factorisation (its diagonal entry is then NaN)."""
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
    for i in range(nr):  # U^T z = b, then U x = z
        x[0, i] = rhs[0, i] / ud[0]
    for k in range(1, n):
        for i in range(nr):
            x[k, i] = (rhs[k, i] - uo[k] * x[k - 1, i]) / ud[k]
    for i in range(nr):
        x[n - 1, i] = x[n - 1, i] / ud[n - 1]
    for k in range(n - 2, -1, -1):
        for i in range(nr):
            x[k, i] = (x[k, i] - uo[k + 1] * x[k + 1, i]) / ud[k]
    return ud, x


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, I8_1D, B1, F8_1D, F8_1D, F8_1D, F8_1D, B1_1D, I8_1D, I8, twin=True, nogil=True)
def _speed_rows(t, acc, tk, lags, j0, uniform, ga, gb, gc, dg, keep, blk, nblk):  # pragma: no cover
    """The speed signal of every fix and lag in one pass: ``pos`` = ``acc`` integrated
    twice (as two ``cumulative_trapezoid``: the same terms, summed in the same order),
    ``P[m, i]`` = ``pos`` at ``tk[m] - lags[i]`` (np.interp), and per block of fixes the
    sums of ``D`` and ``D^2`` over the ``keep`` fixes: ``D`` = the derivative of the speed
    of ``P`` as the GPS differencing sees it (central differences, then np.gradient with
    the coefficients ``ga, gb, gc`` or, ``uniform``, ``ga[0]`` the spacing) minus ``dg``."""
    n = t.size
    pos = np.empty(n)
    if n:
        pos[0] = 0.0
    vel = 0.0
    s = 0.0
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        v1 = vel + dt * (acc[k + 1] + acc[k]) / 2.0
        s += dt * (v1 + vel) / 2.0
        vel = v1
        pos[k + 1] = s
    m_n, nl = tk.size, lags.size
    p = np.empty((m_n, nl))
    for m in range(m_n):
        _interp_row(t, pos, tk[m], lags, 0.0, max(j0[m], 0), p[m])
    s1 = np.zeros((nblk, nl))
    s2 = np.zeros((nblk, nl))
    if m_n < 3:
        return p, s1, s2, pos
    prev = np.empty(nl)
    cur = np.empty(nl)
    nxt = np.empty(nl)
    # spd[k] for k = 0, 1 (spd[0] = spd[1])
    dt = tk[2] - tk[0]
    for i in range(nl):
        cur[i] = (p[2, i] - p[0, i]) / dt
        prev[i] = cur[i]
    for k in range(1, m_n - 1):
        if k + 1 <= m_n - 2:
            dt = tk[k + 2] - tk[k]
            for i in range(nl):
                nxt[i] = (p[k + 2, i] - p[k, i]) / dt
        else:
            for i in range(nl):
                nxt[i] = cur[i]
        if keep[k]:
            b = blk[k]
            for i in range(nl):
                if uniform:
                    di = (nxt[i] - prev[i]) / (2.0 * ga[0])
                else:
                    di = ga[k] * prev[i] + gb[k] * cur[i] + gc[k] * nxt[i]
                d = di - dg[k]
                s1[b, i] += d
                s2[b, i] += d * d
        for i in range(nl):
            prev[i] = cur[i]
            cur[i] = nxt[i]
    return p, s1, s2, pos


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8, I8_1D, twin=True, nogil=True)
def _course_rows(t, y, ts, c, v, lags, h, j0):  # pragma: no cover - compiled
    """The course signals of every fix and lag in one pass: ``d[m, i]`` = course minus
    yaw at ``ts[m] - lags[i]`` (np.interp), unwrapped along the fixes (np.unwrap's
    correction, per lag), and ``u[m, i]`` = the yaw rate there (central difference over
    +/- ``h``) over the speed ``v[m]``."""
    m_n, nl = ts.size, lags.size
    d = np.empty((m_n, nl))
    u = np.empty((m_n, nl))
    corr = np.zeros(nl)
    prev = np.zeros(nl)
    ya = np.empty(nl)
    yb = np.empty(nl)
    yc = np.empty(nl)
    for m in range(m_n):
        j = max(j0[m], 0)
        _interp_row(t, y, ts[m], lags, 0.0, j, ya)
        _interp_row(t, y, ts[m], lags, h, j, yb)
        _interp_row(t, y, ts[m], lags, -h, j, yc)
        for i in range(nl):
            x = c[m] - ya[i]
            u[m, i] = (yb[i] - yc[i]) / (2 * h) / v[m]
            if m > 0:
                dd = x - prev[i]
                if not abs(dd) < np.pi:
                    md = np.mod(dd + np.pi, 2 * np.pi) - np.pi
                    if md == -np.pi and dd > 0:
                        md = np.pi
                    corr[i] += md - dd
            prev[i] = x
            d[m, i] = x + corr[i]
    return d, u


@kernel(F8_2D, F8_2D, I8, I8, I8, I8_1D, F8_1D, I8_1D, I8, I8, F8_2D, F8_1D, twin=True, nogil=True)
def _course_stats(d, u, lo, hi, step, j, w, blk, nblk, nk, coef, xa):  # pragma: no cover
    """Per block of the fixes ``lo:hi:step``, per lag: the sums of ``r^2``, ``u^2``,
    ``r u`` and the hat-basis products ``B^T r``, ``B^T u`` (fix ``m`` has the weights
    ``1 - w[m]``, ``w[m]`` on the knots ``j[m]``, ``j[m] + 1``; the sums of ``r`` and
    ``u`` are those of ``B^T r``, ``B^T u`` over the knots), where ``r`` is ``d`` minus
    the baseline ``B coef + xa u`` (a fit close to the answer, so that no sum of large
    squares cancels)."""
    nl = d.shape[1]
    srr = np.zeros((nblk, nl))
    suu = np.zeros((nblk, nl))
    sru = np.zeros((nblk, nl))
    br = np.zeros((nblk, nk, nl))
    bu = np.zeros((nblk, nk, nl))
    for m in range(lo, hi, step):
        b = blk[m]
        k = j[m]
        w1 = w[m]
        w0 = 1.0 - w1
        for i in range(nl):
            um = u[m, i]
            r = d[m, i] - (w0 * coef[k, i] + w1 * coef[k + 1, i]) - xa[i] * um
            srr[b, i] += r * r
            suu[b, i] += um * um
            sru[b, i] += r * um
            br[b, k, i] += w0 * r
            br[b, k + 1, i] += w1 * r
            bu[b, k, i] += w0 * um
            bu[b, k + 1, i] += w1 * um
    return srr, suu, sru, br, bu
