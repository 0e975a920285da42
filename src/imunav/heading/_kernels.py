"""Compiled passes (numba) of the heading estimates: angle sums, wrapped differences, gyro integration, disturbance tests."""

from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import B1, B1_1D, F8, F8_1D, F8_2D, I8, kernel

_PI = np.pi
_TWO_PI = 2.0 * np.pi
_TWO_PI_HI = 134217729.0 * _TWO_PI - (134217729.0 * _TWO_PI - _TWO_PI)  # Veltkamp split:
_TWO_PI_LO = _TWO_PI - _TWO_PI_HI  # 26 + 26 bits, _TWO_PI_HI + _TWO_PI_LO == _TWO_PI exactly
_INV_TWO_PI = 1.0 / _TWO_PI


# --- compiled passes (numba) ----------------------------------------------------------------
# Each replaces several numpy passes over the N samples with one, computing the same
# expressions in the same order (IEEE, no fastmath), so the results are numpy's bit for bit
# except where a comment says otherwise. error_model="numpy": x / 0 gives inf/NaN as numpy
# does, instead of raising.
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _neumaier(total, comp, v):  # pragma: no cover (compiled)
    t = total + v
    if abs(total) >= abs(v):
        comp += (total - t) + v
    else:
        comp += (v - t) + total
    return t, comp


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _mod_two_pi(y):  # pragma: no cover (compiled)
    """``np.mod(y, 2 pi)`` bit for bit for |y| < 4e8 (the caller checks), without fmod.

    numpy takes ``fmod`` (the exact remainder ``|y| - k 2pi``, sign of ``y``), then adds
    2 pi to a negative one. Here ``k`` comes from a multiplication (at most one off, then
    corrected) and ``|y| - k 2pi`` is formed exactly: ``k`` < 2^26 times either 26-bit
    half of 2 pi is exact, ``|y| - k hi`` is exact (Sterbenz: ``k hi`` is within a factor
    two of ``|y|``), and the last subtraction is rounded once, to the representable exact
    remainder. Then numpy's sign fix, the same rounded addition, and +0 for a zero.
    """
    r = abs(y)
    k = float(np.int64(r * _INV_TWO_PI))
    m = (r - k * _TWO_PI_HI) - k * _TWO_PI_LO
    if m < 0.0 or m >= _TWO_PI:
        k = k - 1.0 if m < 0.0 else k + 1.0
        m = (r - k * _TWO_PI_HI) - k * _TWO_PI_LO
    m = -m if y < 0.0 else m
    m = m + _TWO_PI if m < 0.0 else m
    return m + 0.0


@kernel(F8_1D, F8_1D, F8, F8_1D, B1, B1, twin=True, nogil=True, error_model="numpy")
def _wrap_diff_kernel(a, b, ref, w, first, use_w):  # pragma: no cover (compiled)
    """``first``: d = wrap_rad(a - b) and ``sums`` = [sum sin d, sum cos d, count] over the
    finite samples, then the same over the finite samples with ``w > 0`` (``use_w``);
    else: wrap_rad(a - ref) + ref (``b`` unused, no sums).

    ``wrap_rad(x) = pi - mod(pi - x, 2 pi)`` as numpy computes it, bit for bit: the fast
    branches are the cases where ``pi - x`` is within one period of [0, 2 pi) (numpy's
    fmod returns it unchanged, the sign fix adds 2 pi to a negative one); the other
    samples take :func:`_mod_two_pi` in a second loop, and NaN, inf and huge ones the
    fmod in a third (apart, so that the compiler cannot speculate the slow fmod into
    the other loops). The sums are Neumaier-compensated (as
    accurate as numpy's pairwise sums or better; equal to rounding).
    """
    n = a.shape[0]
    out = np.empty(n)
    slow = np.empty(n + 1, np.int64)
    ns = 0
    for i in range(n):
        y = _PI - (a[i] - b[i] if first else a[i] - ref)
        if y >= 0.0 and y < _TWO_PI:
            out[i] = _PI - y
        elif y < 0.0 and y > -_TWO_PI:
            out[i] = _PI - (y + _TWO_PI)
        else:
            slow[ns] = i
            ns += 1
    nf = 0  # the rest: NaN, inf, beyond 4e8: numpy's fmod
    for k in range(ns):
        i = slow[k]
        y = _PI - (a[i] - b[i] if first else a[i] - ref)
        if abs(y) < 4.0e8:
            out[i] = _PI - _mod_two_pi(y)
        else:
            slow[nf] = i
            nf += 1
    for k in range(nf):
        i = slow[k]
        out[i] = _PI - (_PI - (a[i] - b[i] if first else a[i] - ref)) % _TWO_PI
    sums = np.zeros(6)
    if not first:
        for i in range(n):
            out[i] += ref
        return out, sums
    ss = cs = ess = ecs = 0.0
    ssw = csw = essw = ecsw = 0.0
    cnt = cntw = 0
    for i in range(n):
        v = out[i]
        if np.isfinite(v):
            sv = np.sin(v)
            cv = np.cos(v)
            ss, ess = _neumaier(ss, ess, sv)
            cs, ecs = _neumaier(cs, ecs, cv)
            cnt += 1
            if use_w and w[i] > 0:
                ssw, essw = _neumaier(ssw, essw, sv)
                csw, ecsw = _neumaier(csw, ecsw, cv)
                cntw += 1
    sums[0] = ss + ess
    sums[1] = cs + ecs
    sums[2] = cnt
    sums[3] = ssw + essw
    sums[4] = csw + ecsw
    sums[5] = cntw
    return out, sums


@kernel(F8_1D, F8, twin=True, nogil=True, error_model="numpy")
def _max_step_kernel(y, c):  # pragma: no cover (compiled)
    """max |(y[i + 1] + c) - (y[i] + c)|, the steps :func:`imunav.filters.unwrap` tests on
    ``y + c``, without forming it; NaN if a step is NaN or infinite. Four running maxima
    (independent chains); ``d - d`` is 0 unless ``d`` is NaN or inf, which poisons ``bad``."""
    n = y.shape[0]
    m0 = m1 = m2 = m3 = 0.0
    bad = 0.0
    i = 1
    while i + 3 < n:
        d0 = abs((y[i] + c) - (y[i - 1] + c))
        d1 = abs((y[i + 1] + c) - (y[i] + c))
        d2 = abs((y[i + 2] + c) - (y[i + 1] + c))
        d3 = abs((y[i + 3] + c) - (y[i + 2] + c))
        bad += (d0 - d0) + (d1 - d1) + (d2 - d2) + (d3 - d3)
        m0 = d0 if d0 > m0 else m0
        m1 = d1 if d1 > m1 else m1
        m2 = d2 if d2 > m2 else m2
        m3 = d3 if d3 > m3 else m3
        i += 4
    while i < n:
        d0 = abs((y[i] + c) - (y[i - 1] + c))
        bad += d0 - d0
        m0 = d0 if d0 > m0 else m0
        i += 1
    if bad != 0.0:
        return np.nan
    return max(max(m0, m1), max(m2, m3))


@kernel(F8_1D, F8_1D, F8, F8, twin=True, nogil=True, error_model="numpy")
def _trapezoid_kernel(t, r, yaw0, max_gap):  # pragma: no cover (compiled)
    """:func:`gyro_yaw`'s ``yaw0 + [0, cumsum(0.5 (r[1:] + r[:-1]) dt)]`` (``dt`` 0 across a
    gap or backwards) in one pass: the same products and numpy's sequential running sum."""
    n = t.shape[0]
    out = np.empty(n)
    out[0] = yaw0 + 0.0
    acc = 0.0
    for i in range(1, n):
        dt = t[i] - t[i - 1]
        if dt > max_gap or dt < 0:
            dt = 0.0
        inc = 0.5 * (r[i] + r[i - 1]) * dt
        acc = inc if i == 1 else acc + inc
        out[i] = yaw0 + acc
    return out


@kernel(F8_1D, F8_1D, twin=True, nogil=True, error_model="numpy")
def _gradient_kernel(f, x):  # pragma: no cover (compiled)
    """``np.gradient(f, x)`` (1-D, edge_order 1), the same expressions in the same order,
    including numpy's switch to the scalar-spacing formula when every step is equal."""
    n = f.shape[0]
    out = np.empty(n)
    dx0 = x[1] - x[0]
    uniform = True
    for i in range(1, n - 1):
        if x[i + 1] - x[i] != dx0:
            uniform = False
            break
    if uniform:
        two = 2.0 * dx0
        for i in range(1, n - 1):
            out[i] = (f[i + 1] - f[i - 1]) / two
        out[0] = (f[1] - f[0]) / dx0
        out[n - 1] = (f[n - 1] - f[n - 2]) / dx0
        return out
    for i in range(1, n - 1):
        dx1 = x[i] - x[i - 1]
        dx2 = x[i + 1] - x[i]
        a = -dx2 / (dx1 * (dx1 + dx2))
        b = (dx2 - dx1) / (dx1 * dx2)
        c = dx1 / (dx2 * (dx1 + dx2))
        out[i] = a * f[i - 1] + b * f[i] + c * f[i + 1]
    out[0] = (f[1] - f[0]) / dx0
    out[n - 1] = (f[n - 1] - f[n - 2]) / (x[n - 1] - x[n - 2])
    return out


@kernel(F8_2D, I8, I8, B1_1D, twin=True, nogil=True, error_model="numpy")
def _block_stats_kernel(x, w, nwin, only):  # pragma: no cover (compiled)
    """(mean, std) (nwin, 3) of consecutive ``w``-sample blocks of each column of ``x``
    (N, 3), NaN skipped (``np.nanmean`` / ``np.nanstd``: the mean, then the mean squared
    deviation from it; NaN for an all-NaN block). The same sequential sums as numpy's
    reduction along the block axis (equal bit for bit on the data tried; in any case to
    rounding, which only matters exactly at the thresholds). Row by row, so that a block
    is still in cache for its second pass. With ``only`` (bool (nwin,), not empty) the
    other blocks are skipped (NaN)."""
    mean = np.empty((nwin, 3))
    std = np.empty((nwin, 3))
    has_only = only.shape[0] == nwin
    for blk in range(nwin):
        if has_only and not only[blk]:
            for j in range(3):
                mean[blk, j] = np.nan
                std[blk, j] = np.nan
            continue
        i0 = blk * w
        s0 = s1 = s2 = 0.0
        c0 = c1 = c2 = 0
        for i in range(i0, i0 + w):
            v0 = x[i, 0]
            v1 = x[i, 1]
            v2 = x[i, 2]
            if v0 == v0:  # not NaN
                s0 += v0
                c0 += 1
            if v1 == v1:
                s1 += v1
                c1 += 1
            if v2 == v2:
                s2 += v2
                c2 += 1
        m0 = s0 / c0 if c0 else np.nan
        m1 = s1 / c1 if c1 else np.nan
        m2 = s2 / c2 if c2 else np.nan
        q0 = q1 = q2 = 0.0
        for i in range(i0, i0 + w):
            v0 = x[i, 0]
            v1 = x[i, 1]
            v2 = x[i, 2]
            if v0 == v0:
                q0 += (v0 - m0) * (v0 - m0)
            if v1 == v1:
                q1 += (v1 - m1) * (v1 - m1)
            if v2 == v2:
                q2 += (v2 - m2) * (v2 - m2)
        mean[blk, 0] = m0
        mean[blk, 1] = m1
        mean[blk, 2] = m2
        std[blk, 0] = np.sqrt(q0 / c0) if c0 else np.nan
        std[blk, 1] = np.sqrt(q1 / c1) if c1 else np.nan
        std[blk, 2] = np.sqrt(q2 / c2) if c2 else np.nan
    return mean, std


@kernel(F8_2D, B1, F8, F8, B1_1D, F8_1D, F8_1D, F8_1D, F8, I8, twin=True, nogil=True, error_model="numpy")
def _disturbed_kernel(m, total, radius, rel_tol, bad_in, psi_s, t, rate_g, rate_tol,
                      grow):  # pragma: no cover (compiled)
    """The weights of :func:`disturbance_weights` from its pieces, in two passes.

    A sample is bad when ``|size / radius - 1| > rel_tol``, ``bad_in`` (if given: the dip
    test) or ``|gradient(psi_s, t) - rate_g| > rate_tol`` (NaN compares False, as in
    numpy). ``size`` is the horizontal (``total``: the total) magnitude of the field ``m``
    (N, 3): ``sqrt(x^2 + y^2)`` first, which libm's ``hypot`` (the old test) can differ
    from by an ulp or two, so wherever that could change the decision (within 1e-9 of
    the threshold; and where squares could overflow or underflow, or a value is not
    finite) the test is redone with ``hypot`` as before: the same decisions. Bad samples are grown by ``grow`` each side (what ``np.convolve(bad,
    ones(2 grow + 1), "same") > 0.5`` marks: the distance to the nearest bad sample is
    at most ``grow``); the weight is 0 there and where ``size`` is not finite, else 1.
    """
    n = m.shape[0]
    rate_m = _gradient_kernel(psi_s, t)
    has_in = bad_in.shape[0] == n
    bad = np.empty(n, np.bool_)
    missing = np.zeros(n, np.bool_)
    nbad = 0
    for i in range(n):
        x = m[i, 0]
        y = m[i, 1]
        z = m[i, 2]
        sz = np.sqrt(x * x + y * y + z * z) if total else np.sqrt(x * x + y * y)
        q = abs(sz / radius - 1.0)
        if not (1e-150 < sz < 1e150 and abs(q - rel_tol) > 1e-9 * (rel_tol + 1.0)):
            sz = np.hypot(x, y)
            if total:
                sz = np.hypot(sz, z)
            q = abs(sz / radius - 1.0)
            missing[i] = not np.isfinite(sz)
        b = q > rel_tol
        b = b or abs(rate_m[i] - rate_g[i]) > rate_tol
        if has_in:
            b = b or bad_in[i]
        bad[i] = b
        nbad += b
    out = np.empty(n)
    last = -n - grow - 1  # the nearest bad sample before, and after
    for i in range(n):
        if bad[i]:
            last = i
        out[i] = 0.0 if (nbad > 0 and i - last <= grow) else 1.0
    nxt = 2 * n + grow + 1
    for i in range(n - 1, -1, -1):
        if bad[i]:
            nxt = i
        if (nbad > 0 and nxt - i <= grow) or missing[i]:
            out[i] = 0.0
    return out
