"""Heading from the magnetometer and the gyro, fused, and scored against the GPS course.

Conventions: radians inside, NED, yaw clockwise from north, of the IMU's x axis. Every
``yaw_*`` series is **magnetic** heading, **unwrapped** (continuous, may leave (-pi, pi]);
wrap with :func:`imunav.units.wrap_rad` for display. True heading = magnetic + declination.

Estimates (see ``docs/heading.md`` for the equations):

* magnetometer yaw ``psi_m = atan2(-m_y, m_x)`` (FRD), raw and calibrated, optionally
  tilt-compensated with roll/pitch (:func:`imunav.calibration.level_field`);
* gyro yaw ``psi_g(t) = psi_m(t0) + int (omega_z - b) dt`` (trapezoid on the real, non-
  uniform stamps; ``b`` from the stationary seconds; across gaps longer than
  ``max_gap_s`` the rate is not integrated and the heading change is taken from the
  magnetometer, :func:`reanchor_after_gaps`);
* complementary filter ``psi_cf = LP(psi_m) + HP(psi_g) = psi_g + LP(psi_m - psi_g)``
  with one cut-off (first-order or Butterworth, causal or zero-phase), and the lab's
  two-cut-off weighted form;
* adaptive complementary filter: ``psi_acf = psi_g + LP_w(psi_m - psi_g)`` where ``LP_w``
  is the normalised weighted low-pass ``LP(w e) / LP(w)`` and ``w`` is 0 on samples whose
  corrected field is disturbed (horizontal magnitude off the calibrated circle, total
  field and dip for 3-D calibrations, or the magnetometer turning at a different rate
  than the gyro): the gyro carries the heading through disturbances;
* truth from GPS: course over ground where the speed exceeds ``min_speed_mps``; every
  estimate is interpolated to the GPS times on its unwrapped series (angle-safe) and
  scored in true north (RMS, mean, std of the wrapped difference), after removing the
  GPS puck's latency found from the turns (:func:`gps_latency`; raw-stamp score kept);
* the IMU's mounting yaw offset, estimated on straight segments against the GPS course
  on the first part of the drive and scored on the rest (and in-sample, labelled so).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numba import njit

from ._arrays import kernel_array
from ._stats import median as _median
from .calibration import MagCalibration, level_field, roll_pitch
from .errors import ImunavError, InsufficientDataError
from .filters import (
    FilterKind,
    _lowpass2,
    moving_average,
    unwrap,
    weighted_lowpass,
)
from .gpsvel import (
    GpsVelocity,
    antenna_from_course,
    estimate_gps_latency,
    gps_velocity,
    latency_from_course,
)
from .model import GpsData, ImuData
from .units import wrap_rad

__all__ = [
    "HeadingSettings",
    "HeadingScore",
    "HeadingResult",
    "GpsCourse",
    "mag_yaw",
    "gyro_yaw",
    "gyro_bias_from_stationary",
    "reanchor_after_gaps",
    "complementary",
    "complementary_two_cutoff",
    "adaptive_complementary",
    "disturbance_weights",
    "gps_course",
    "interp_angle",
    "score_heading",
    "heading_error_vs_course",
    "mounting_offset",
    "gps_latency",
    "estimate_headings",
    "nominal_rate",
]

AUTO_CUTOFFS_HZ: tuple[float, ...] = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
"""Cut-offs tried by ``cutoff="auto"``."""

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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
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


def _wrapped_difference(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(wrap_rad(a - b), sums): see :func:`_wrap_diff_kernel`."""
    a = kernel_array(a, dtype=float)
    b = kernel_array(b, dtype=float)
    w = np.empty(0) if weights is None else kernel_array(weights, dtype=float)
    return _wrap_diff_kernel(a, b, 0.0, w, True, weights is not None)


def _circ_ref(sums: np.ndarray, trusted: bool) -> float:
    """The circular mean of :func:`_wrapped_difference`'s samples: the trusted ones when
    asked and there are any, else every finite one; 0 without any."""
    ss, cs, cnt = sums[3:6] if trusted and sums[5] > 0 else sums[0:3]
    return float(np.arctan2(ss / cnt, cs / cnt)) if cnt else 0.0


def _wrap_about(d: np.ndarray, ref: float) -> np.ndarray:
    """``wrap_rad(d - ref) + ref`` in one compiled pass (bit for bit)."""
    d = kernel_array(d, dtype=float)
    return _wrap_diff_kernel(d, d, float(ref), np.empty(0), False, False)[0]


def _gradient(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.gradient(f, x)`` for 1-D float arrays, in one compiled pass."""
    f = kernel_array(f, dtype=float)
    x = kernel_array(x, dtype=float)
    if f.shape[0] < 3 or x.shape != f.shape:
        return np.gradient(f, x)
    return _gradient_kernel(f, x)


# --- elementary estimates ----------------------------------------------------------------
def mag_yaw(
    mag_b: np.ndarray, *, roll: np.ndarray | None = None, pitch: np.ndarray | None = None
) -> np.ndarray:
    """(N,) magnetic heading ``atan2(-m_y, m_x)`` of an (N, 3) FRD field, radians, wrapped.

    With ``roll`` and ``pitch`` (radians, (N,)) the field is levelled first.
    """
    m = np.asarray(mag_b, float)
    if roll is not None and pitch is not None:
        m = level_field(m, roll, pitch)
    return np.arctan2(-m[:, 1], m[:, 0])


def nominal_rate(stamp_s: np.ndarray) -> float:
    """Median sample rate of the stamps, Hz (raises when it cannot be computed)."""
    dt = np.diff(np.asarray(stamp_s, float))
    dt = dt[dt > 0]
    if dt.size == 0:
        raise InsufficientDataError("heading: fewer than two distinct IMU stamps")
    return float(1.0 / _median(dt))


def gyro_yaw(
    stamp_s: np.ndarray,
    gyro_z: np.ndarray,
    yaw0: float = 0.0,
    *,
    bias_rad_s: float = 0.0,
    max_gap_s: float = 1.0,
) -> np.ndarray:
    """(N,) yaw from the trapezoid integral of the body z rate (rad/s) on stamps ``stamp_s``.

    ``yaw0`` is the yaw at the first sample. NaN rates are interpolated from their
    neighbours; across a time step longer than ``max_gap_s`` nothing is integrated (the
    yaw holds: a complementary filter then re-acquires the magnetometer).
    """
    t = np.asarray(stamp_s, float)
    r = np.asarray(gyro_z, float) - bias_rad_s
    ok = np.isfinite(r)
    if not ok.any():
        raise InsufficientDataError("gyro yaw: no finite gyro z rate")
    if not ok.all():
        r = np.interp(t, t[ok], r[ok])
    if t.ndim != 1 or t.shape != r.shape or t.shape[0] < 2:
        dt = np.diff(t)
        dt = np.where((dt > max_gap_s) | (dt < 0), 0.0, dt)
        inc = 0.5 * (r[1:] + r[:-1]) * dt
        return yaw0 + np.concatenate([[0.0], np.cumsum(inc)])
    return _trapezoid_kernel(kernel_array(t), kernel_array(r), float(yaw0),
                             float(max_gap_s))


def reanchor_after_gaps(
    stamp_s: np.ndarray,
    yaw_gyro: np.ndarray,
    yaw_mag: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    max_gap_s: float = 1.0,
    window_s: float = 5.0,
) -> tuple[np.ndarray, int]:
    """(yaw, gaps re-anchored): the gyro yaw with the heading change across each gap.

    :func:`gyro_yaw` integrates nothing across a gap longer than ``max_gap_s``; the car may
    have turned meanwhile. The step is taken from the magnetometer: the circular mean of
    ``psi_m - psi_g`` over the ``window_s`` after the gap minus the one before it (trusted
    samples, ``weights > 0``, when there are any). Gaps without magnetometer samples on
    both sides are left as they are.
    """
    t = np.asarray(stamp_s, float)
    y = np.asarray(yaw_gyro, float).copy()
    gaps = np.flatnonzero(np.diff(t) > max_gap_s)
    if gaps.size == 0:
        return y, 0
    d = wrap_rad(np.asarray(yaw_mag, float) - y)
    ok = np.isfinite(d)
    if weights is not None:
        trusted = ok & (np.asarray(weights) > 0)
    else:
        trusted = ok
    done = 0
    for g in gaps:  # one iteration per gap, not per sample
        before = (t > t[g] - window_s) & (t <= t[g])
        after = (t >= t[g + 1]) & (t < t[g + 1] + window_s)
        use_b = before & trusted if (before & trusted).any() else before & ok
        use_a = after & trusted if (after & trusted).any() else after & ok
        if not (use_b.any() and use_a.any()):
            continue
        step = _circ_mean(wrap_rad(d[use_a] - _circ_mean(d[use_b])))
        y[g + 1:] += step
        d[g + 1:] = wrap_rad(d[g + 1:] - step)
        done += 1
    return y, done


def gyro_bias_from_stationary(
    stamp_s: np.ndarray,
    gyro_b: np.ndarray,
    acc_b: np.ndarray | None = None,
    *,
    window_s: float = 1.0,
    max_std_rad_s: float = 0.005,
    max_mean_rad_s: float = 0.01,
    max_acc_std: float = 0.15,
    min_total_s: float = 2.0,
) -> tuple[float, float]:
    """(z bias rad/s, stationary seconds) from windows where the vehicle stands still.

    A ``window_s`` window is stationary when the std of each gyro axis is below
    ``max_std_rad_s``, each mean |rate| is below ``max_mean_rad_s`` (0.6 deg/s: far above a
    MEMS bias, far below a slow bend) and, with ``acc_b``, the std of each specific-force
    axis is below ``max_acc_std`` m/s^2 (a moving car shakes). The bias is the median z
    rate over those windows; (0.0, s) when fewer than ``min_total_s`` seconds qualify.
    """
    t = np.asarray(stamp_s, float)
    if t.shape[0] < 4:
        return 0.0, 0.0
    return _gyro_bias(t, nominal_rate(t), gyro_b, acc_b, window_s=window_s,
                      max_std_rad_s=max_std_rad_s, max_mean_rad_s=max_mean_rad_s,
                      max_acc_std=max_acc_std, min_total_s=min_total_s)


def _gyro_bias(t: np.ndarray, fs: float, gyro_b: np.ndarray, acc_b: np.ndarray | None, *,
               window_s: float = 1.0, max_std_rad_s: float = 0.005,
               max_mean_rad_s: float = 0.01, max_acc_std: float = 0.15,
               min_total_s: float = 2.0) -> tuple[float, float]:
    """:func:`gyro_bias_from_stationary` at the nominal rate ``fs`` (computed once by the
    caller); the block means and stds in one compiled pass per sensor."""
    if t.shape[0] < 4:
        return 0.0, 0.0
    g = np.asarray(gyro_b, float)
    w = max(4, int(round(window_s * fs)))
    nwin = g.shape[0] // w
    if nwin == 0:
        return 0.0, 0.0
    blocks = g[: nwin * w].reshape(nwin, w, 3)  # (N, 3) or a ValueError, as before
    mean, std = _block_stats_kernel(kernel_array(g[: nwin * w]), w, nwin,
                                    np.empty(0, bool))
    with np.errstate(invalid="ignore"):
        quiet = np.all(std < max_std_rad_s, axis=1) & np.all(np.abs(mean) < max_mean_rad_s,
                                                              axis=1)
        if acc_b is not None:  # only where the gyro is quiet (NaN, not quiet, elsewhere)
            a = np.asarray(acc_b, float)[: nwin * w].reshape(nwin * w, 3)
            quiet &= np.all(_block_stats_kernel(kernel_array(a), w, nwin, quiet)[1]
                            < max_acc_std, axis=1)
    total = float(quiet.sum() * w / fs)
    if total < min_total_s:
        return 0.0, total
    z = blocks[:, :, 2][quiet].ravel()  # the same samples as blocks[quiet][:, :, 2]
    if not np.isnan(z).any():
        return _median(z), total
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmedian(z)), total


def _unwrap(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, float)
    ok = np.isfinite(a)
    if ok.all():
        return unwrap(a)
    out = np.full(a.shape, np.nan)
    out[ok] = unwrap(a[ok])
    return out


def complementary(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-cut-off complementary filter; returns ``(yaw_cf, lp_mag, hp_gyro)`` (N,) each.

    ``lp_mag = LP(unwrap(psi_m))``, ``hp_gyro = psi_g - LP(psi_g)`` and
    ``yaw_cf = lp_mag + hp_gyro``: at any frequency the two weights sum to one. The
    magnetometer yaw is unwrapped consistently with the gyro yaw (its wrapped difference
    to the gyro yaw is unwrapped), so the result is continuous.
    """
    g = np.asarray(yaw_gyro, float)
    return _complementary_e(_mag_minus_gyro(yaw_mag, g), g, fs_hz, cutoff_hz, kind=kind,
                            order=order, zero_phase=zero_phase)


def _complementary_e(e: np.ndarray, g: np.ndarray, fs_hz: float, cutoff_hz: float,
                     **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`complementary` from ``e = _mag_minus_gyro(yaw_mag, g)``."""
    m = g + e  # psi_m on the gyro's branch
    lp_m, lp_g = _lowpass2(_fill(m), g, fs_hz, cutoff_hz, **kw)
    hp_g = g - lp_g
    return lp_m + hp_g, lp_m, hp_g


def complementary_two_cutoff(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    fs_hz: float,
    cutoff_mag_hz: float,
    cutoff_gyro_hz: float,
    *,
    weight: float = 0.5,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """The lab's two-cut-off variant with a weight, in a unit-gain form.

    ``psi = (1 - w) [LP_fm(psi_m) + HP_fm(psi_g)] + w [LP_fg(psi_m) + HP_fg(psi_g)]``:
    a blend of two complementary filters, one at the magnetometer cut-off ``fm`` and one
    at the gyro cut-off ``fg``; ``w`` in [0, 1] weights the second. At every frequency
    the magnetometer and gyro weights still sum to one, so a constant heading passes
    unchanged (the literal ``(1 - w) LP(psi_m) + w HP(psi_g)`` seen in some write-ups
    scales the heading by ``1 - w`` and is not offered). Equal to :func:`complementary`
    when ``fm == fg`` or ``w`` is 0 (``fm``) or 1 (``fg``).
    """
    if not 0.0 <= weight <= 1.0:
        raise ImunavError(f"complementary filter: weight must be in [0, 1], got {weight}")
    kw = dict(kind=kind, order=order, zero_phase=zero_phase)
    a, _, _ = complementary(yaw_mag, yaw_gyro, fs_hz, cutoff_mag_hz, **kw)
    b, _, _ = complementary(yaw_mag, yaw_gyro, fs_hz, cutoff_gyro_hz, **kw)
    return (1.0 - weight) * a + weight * b


def _mag_minus_gyro(
    yaw_mag: np.ndarray, yaw_gyro: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """``psi_m - psi_g`` wrapped around its circular mean (not unwrapped sample by sample).

    Unwrapping the difference would carry a 2 pi slip forever after a disturbance that
    spins the magnetometer yaw; the gyro stays within tens of degrees of the truth, so
    the difference is taken within +/- pi of its (trusted-sample) circular mean.
    Two compiled passes (the wrapped difference with its sin/cos sums, then the wrap
    about the mean) instead of about ten numpy ones.
    """
    d, sums = _wrapped_difference(yaw_mag, yaw_gyro, weights)
    return _wrap_about(d, _circ_ref(sums, weights is not None))


def _fill(x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if ok.all():
        return x
    if not ok.any():
        raise InsufficientDataError("heading: no finite magnetometer yaw")
    i = np.arange(x.shape[0])
    return np.interp(i, i[ok], x[ok])


def disturbance_weights(
    stamp_s: np.ndarray,
    mag_corr_b: np.ndarray,
    yaw_mag: np.ndarray,
    gyro_z: np.ndarray,
    *,
    radius_t: float,
    radius_rel_tol: float = 0.2,
    rate_tol_rad_s: float = 0.1,
    magnitude: Literal["horizontal", "total"] = "horizontal",
    dip_rad: float | None = None,
    dip_tol_rad: float = np.radians(5.0),
    smooth_s: float = 1.0,
    grow_s: float = 1.0,
) -> np.ndarray:
    """(N,) weights in {0, 1}: 0 where the magnetometer is disturbed.

    A sample is disturbed when the corrected field magnitude (``magnitude``: the
    horizontal one for a 2-D calibration, the total one for 3-D) deviates from the
    calibrated radius ``radius_t`` by more than ``radius_rel_tol`` (relative); when
    ``dip_rad`` is given (3-D calibrations), when the angle of the field below the x-y
    plane of ``mag_corr_b`` (pass a levelled field when the vehicle tilts) deviates from
    it by more than ``dip_tol_rad``; or when the
    magnetometer yaw rate (smoothed over ``smooth_s``) differs from the gyro z rate by
    more than ``rate_tol_rad_s``. Disturbed stretches are grown by ``grow_s`` each side.
    Samples without a magnetometer reading get weight 0 (and are not grown).
    """
    t = np.asarray(stamp_s, float)
    return _disturbance_weights(
        t, nominal_rate(t), mag_corr_b, yaw_mag, gyro_z, radius_t=radius_t,
        radius_rel_tol=radius_rel_tol, rate_tol_rad_s=rate_tol_rad_s, magnitude=magnitude,
        dip_rad=dip_rad, dip_tol_rad=dip_tol_rad, smooth_s=smooth_s, grow_s=grow_s)


def _disturbance_weights(
    t: np.ndarray, fs: float, mag_corr_b: np.ndarray, yaw_mag: np.ndarray,
    gyro_z: np.ndarray, *, radius_t: float, radius_rel_tol: float, rate_tol_rad_s: float,
    magnitude: str, dip_rad: float | None, dip_tol_rad: float, smooth_s: float,
    grow_s: float,
) -> np.ndarray:
    """:func:`disturbance_weights` at the nominal rate ``fs`` (computed once by the caller)."""
    m = np.asarray(mag_corr_b, float)
    bad_in = np.empty(0, bool)
    if dip_rad is not None and np.isfinite(dip_rad):
        h = np.hypot(m[:, 0], m[:, 1])
        with np.errstate(invalid="ignore"):
            bad_in = np.abs(np.arctan2(m[:, 2], h) - dip_rad) > dip_tol_rad
    win = max(1, int(round(smooth_s * fs)))
    psi = _fill(_unwrap(np.asarray(yaw_mag, float)))
    psi_s = moving_average(psi, win)
    rate_g = moving_average(_fill(np.asarray(gyro_z, float)), win)
    g = int(round(grow_s * fs))
    n = m.shape[0]
    if (n >= 3 and m.ndim == 2 and m.shape[1] == 3 and t.shape == (n,)
            and 0 <= 2 * g + 1 <= n):
        return _disturbed_kernel(kernel_array(m), magnitude != "horizontal",
                                 float(radius_t), float(radius_rel_tol), bad_in, psi_s,
                                 kernel_array(t), rate_g, float(rate_tol_rad_s),
                                 max(g, 0))
    h = np.hypot(m[:, 0], m[:, 1])
    size = h if magnitude == "horizontal" else np.hypot(h, m[:, 2])
    with np.errstate(invalid="ignore"):  # tiny inputs: the plain array version
        bad = np.abs(size / radius_t - 1.0) > radius_rel_tol  # NaN compares False
        if bad_in.shape[0] == n:
            bad |= bad_in
        bad |= np.abs(np.gradient(psi_s, t) - rate_g) > rate_tol_rad_s
    if g > 0 and bad.any():
        k = np.ones(2 * g + 1)
        bad = np.convolve(bad.astype(float), k, mode="same") > 0.5
    return (~(bad | ~np.isfinite(size))).astype(float)


def adaptive_complementary(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    weights: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """(N,) ``psi_g + LP_w(psi_m - psi_g)`` with the normalised weighted low-pass.

    With all weights 1 this is exactly :func:`complementary`. Disturbed samples
    (weight 0) do not pull the estimate: the gyro carries the heading through them.
    """
    g = np.asarray(yaw_gyro, float)
    return _adaptive_e(_mag_minus_gyro(yaw_mag, g, weights), g, weights, fs_hz, cutoff_hz,
                       kind=kind, order=order, zero_phase=zero_phase)


def _adaptive_e(e: np.ndarray, g: np.ndarray, weights: np.ndarray, fs_hz: float,
                cutoff_hz: float, **kw) -> np.ndarray:
    """:func:`adaptive_complementary` from ``e = _mag_minus_gyro(yaw_mag, g, weights)``."""
    return g + weighted_lowpass(_fill(e), weights, fs_hz, cutoff_hz, **kw)


# --- GPS truth and scores ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GpsCourse:
    """The GPS course used as heading truth."""

    stamp_s: np.ndarray
    """(M,) UNIX s of the fixes kept (speed above the threshold)."""
    course_rad: np.ndarray
    """(M,) course over ground, radians clockwise from true north, wrapped."""
    speed_mps: np.ndarray
    """(M,) speed, m/s."""
    min_speed_mps: float
    """The speed threshold used."""


def gps_course(gps: GpsData, *, min_speed_mps: float = 3.0) -> GpsCourse:
    """GPS course over ground where the speed exceeds ``min_speed_mps`` (true north)."""
    v = gps_velocity(gps)
    ok = np.isfinite(v.course_rad) & np.isfinite(v.speed_mps) & (v.speed_mps > min_speed_mps)
    return GpsCourse(v.stamp_s[ok], v.course_rad[ok], v.speed_mps[ok], float(min_speed_mps))


def interp_angle(t_new: np.ndarray, t: np.ndarray, yaw: np.ndarray, *,
                 max_gap_s: float = 1.0) -> np.ndarray:
    """Angle-safe interpolation of ``yaw`` (radians) at ``t_new``; wrapped result.

    Interpolates the unwrapped series (never across the wrap); NaN outside ``t`` or where
    the neighbouring samples are more than ``max_gap_s`` apart.
    """
    t = np.asarray(t, float)
    y = _unwrap(np.asarray(yaw, float))
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    tn = np.asarray(t_new, float)
    out = np.interp(tn, t, y, left=np.nan, right=np.nan)
    i = np.clip(np.searchsorted(t, tn), 1, t.shape[0] - 1)
    out[(t[i] - t[i - 1]) > max_gap_s] = np.nan
    return wrap_rad(out)


def _max_step(y: np.ndarray, c: float = 0.0) -> float:
    """max |step| of ``y + c`` (NaN if a sample is not finite)."""
    if y.shape[0] < 2:
        return float("nan")
    return float(_max_step_kernel(kernel_array(y, dtype=float), float(c)))


def _sorted_finite(t: np.ndarray) -> bool:
    """Finite and non-decreasing (what the shared interpolation needs)."""
    return bool(np.isfinite(t[0]) and np.isfinite(t[-1]) and np.all(t[1:] >= t[:-1])) \
        if t.shape[0] else False


class _AngleAt:
    """:func:`interp_angle` at the same stamps ``ts`` for many series on the same ``t``.

    The search, the gap test and the neighbour indices are set up once; a finite series
    is then unwrapped (not at all when every step is below pi: the usual case, they are
    unwrapped already) and interpolated on just the samples next to the fixes,
    ``np.interp(ts, t[idx], y[idx])``: the same bracketing pair and the same formula as
    on the whole series, so the same numbers. Anything else (a NaN, unsorted stamps)
    goes to :func:`interp_angle`.
    """

    def __init__(self, t: np.ndarray, ts: np.ndarray, max_gap_s: float = 1.0,
                 t_sorted: bool | None = None) -> None:
        self.t = np.asarray(t, float)
        self.ts = np.asarray(ts, float)
        self.max_gap_s = max_gap_s
        n = self.t.shape[0]
        if t_sorted is None:
            t_sorted = _sorted_finite(self.t)
        self.fast = bool(n >= 2 and t_sorted)
        if self.fast:
            j = np.searchsorted(self.t, self.ts, side="right") - 1
            near = np.zeros(n, bool)  # the samples either side of each fix (sorted, unique)
            near[np.clip(j, 0, n - 1)] = True
            near[np.clip(j + 1, 0, n - 1)] = True
            self.idx = np.flatnonzero(near)
            self.t_idx = self.t[self.idx]
            i = np.clip(np.searchsorted(self.t, self.ts), 1, n - 1)
            self.gap = (self.t[i] - self.t[i - 1]) > max_gap_s

    def __call__(self, yaw: np.ndarray, add: float = 0.0) -> np.ndarray:
        """``interp_angle(ts, t, yaw + add)`` (``yaw + add`` only formed when needed)."""
        y = np.asarray(yaw, float)
        if self.fast and y.shape == self.t.shape:
            step = _max_step(y, add)
            if np.isfinite(step):  # every sample finite
                if step < np.pi:  # unwrap(y + add) is y + add
                    at = y[self.idx] + add
                else:
                    at = unwrap(y + add)[self.idx]
                out = np.interp(self.ts, self.t_idx, at, left=np.nan, right=np.nan)
                out[self.gap] = np.nan
                return wrap_rad(out)
        return interp_angle(self.ts, self.t, y + add, max_gap_s=self.max_gap_s)


def gps_latency(
    stamp_s: np.ndarray,
    yaw_rel: np.ndarray,
    truth: GpsCourse,
    *,
    max_lag_s: float = 2.0,
    step_s: float = 0.05,
) -> tuple[float, float]:
    """(latency s, std deg at that latency): the course signal of the shared estimator.

    A thin wrapper of :func:`imunav.gpsvel.latency_from_course` (antenna lever arm and
    slow drift fitted) on a :class:`GpsCourse`; the std is that of the wrapped difference
    (IMU heading at ``t - lag``) - (GPS course at ``t``) around its circular mean.
    :func:`estimate_headings` uses :func:`imunav.gpsvel.estimate_gps_latency`, which
    combines this with the speed signal, the same estimate the velocity module uses.
    Returns (0.0, NaN) when the timing is not observable.
    """
    ts = truth.stamp_s
    lag, _ = latency_from_course(stamp_s, yaw_rel, ts, truth.course_rad, truth.speed_mps,
                                 max_lag_s=max_lag_s, step_s=step_s)
    if not np.isfinite(lag):
        return 0.0, float("nan")
    y = _fill(_unwrap(np.asarray(yaw_rel, float)))
    d = wrap_rad(np.interp(ts - lag, np.asarray(stamp_s, float), y, left=np.nan,
                           right=np.nan) - truth.course_rad)
    d = d[np.isfinite(d)]
    ref = np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d))) if d.size else 0.0
    return lag, float(np.degrees(np.std(wrap_rad(d - ref)))) if d.size else float("nan")


def heading_error_vs_course(stamp_s: np.ndarray, yaw_mag_rad: np.ndarray,
                            gps_vel: GpsCourse | GpsVelocity,
                            declination_rad: float, min_speed_mps: float
                            ) -> tuple[np.ndarray, np.ndarray]:
    """(GPS stamps, heading error in degrees) of a magnetic yaw series against the GPS
    true course, at the fixes faster than ``min_speed_mps``.

    ``gps_vel`` is anything with ``stamp_s``, ``speed_mps`` and ``course_rad`` arrays
    (:class:`imunav.gpsvel.GpsVelocity`, or the heading stage's latency-corrected
    :class:`imunav.heading.GpsCourse`). The yaw (N,) rad is unwrapped, interpolated to the
    fix times, turned into true heading by adding the declination, and the difference is
    wrapped to (-180, 180].
    """
    t = np.asarray(stamp_s, float)
    y = np.asarray(yaw_mag_rad, float)
    ok = np.isfinite(y)
    tg = np.asarray(gps_vel.stamp_s, float)
    if ok.sum() < 2 or tg.size == 0:
        return np.empty(0), np.empty(0)
    yu = unwrap(y[ok])
    at = np.interp(tg, t[ok], yu, left=np.nan, right=np.nan)
    use = (np.asarray(gps_vel.speed_mps) > min_speed_mps) & np.isfinite(gps_vel.course_rad)
    use &= np.isfinite(at)
    err = np.degrees(wrap_rad(at[use] + declination_rad - np.asarray(gps_vel.course_rad)[use]))
    return tg[use], err


@dataclass(frozen=True)
class HeadingScore:
    """Error of one heading estimate against the GPS course (true north)."""

    rms_deg: float
    """RMS of the wrapped error (estimate - GPS course), degrees."""
    mean_deg: float
    """Mean wrapped error, degrees (a constant offset shows here)."""
    std_deg: float
    """Std of the wrapped error, degrees."""
    p95_deg: float
    """95th percentile of the absolute error, degrees."""
    n: int
    """GPS fixes scored."""
    note: str = ""
    """What was scored (window, offset applied, in-sample or not)."""


def score_heading(
    stamp_s: np.ndarray,
    yaw_true_rad: np.ndarray,
    truth: GpsCourse,
    *,
    window: tuple[float, float] | None = None,
    offset_rad: float = 0.0,
    note: str = "",
) -> HeadingScore:
    """Score a true-north heading series against the GPS course (``window``: UNIX s)."""
    sel = _window(truth.stamp_s, window)
    est = interp_angle(truth.stamp_s[sel], stamp_s, yaw_true_rad)
    return _score(est, truth.course_rad[sel], offset_rad, note)


def _window(ts: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    if window is None:
        return np.ones(ts.shape[0], bool)
    return (ts >= window[0]) & (ts <= window[1])


def _score(est: np.ndarray, course: np.ndarray, offset_rad: float, note: str) -> HeadingScore:
    """The score of the interpolated heading ``est`` against ``course`` (same fixes)."""
    err = np.degrees(wrap_rad(est + offset_rad - course))
    err = err[np.isfinite(err)]
    if err.size == 0:
        nan = float("nan")
        return HeadingScore(nan, nan, nan, nan, 0, note)
    return HeadingScore(
        rms_deg=float(np.sqrt(np.mean(err**2))),
        mean_deg=float(np.mean(err)),
        std_deg=float(np.std(err)),
        p95_deg=float(np.percentile(np.abs(err), 95)),
        n=int(err.size),
        note=note,
    )


def mounting_offset(
    stamp_s: np.ndarray,
    yaw_true_rad: np.ndarray,
    gyro_z: np.ndarray,
    truth: GpsCourse,
    *,
    window: tuple[float, float] | None = None,
    max_turn_rad_s: float = 0.05,
    turn_window_s: float = 3.0,
) -> tuple[float, int]:
    """(offset rad, n fixes): circular mean of (GPS course - heading) on straight segments.

    Straight: the gyro z rate averaged over ``turn_window_s`` around the fix is below
    ``max_turn_rad_s``. Add the offset to the heading to get the vehicle's course.
    """
    t = np.asarray(stamp_s, float)
    r_at = _turn_rate_at(t, nominal_rate(t), gyro_z, truth.stamp_s, turn_window_s)
    sel = _window(truth.stamp_s, window) & (r_at < max_turn_rad_s)
    est = interp_angle(truth.stamp_s[sel], t, yaw_true_rad)
    return _offset(est, truth.course_rad[sel])


def _turn_rate_at(t: np.ndarray, fs: float, gyro_z: np.ndarray, ts: np.ndarray,
                  turn_window_s: float = 3.0) -> np.ndarray:
    """|gyro z| averaged over ``turn_window_s``, at the fixes ``ts`` (inf outside ``t``)."""
    w = max(1, int(round(turn_window_s * fs)))
    rate = np.abs(moving_average(_fill(np.asarray(gyro_z, float)), w))
    return np.interp(ts, t, rate, left=np.inf, right=np.inf)


def _offset(est: np.ndarray, course: np.ndarray) -> tuple[float, int]:
    d = wrap_rad(course - est)
    d = d[np.isfinite(d)]
    if d.size < 5:
        return 0.0, int(d.size)
    return float(np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d)))), int(d.size)


# --- one call ----------------------------------------------------------------------------
@dataclass(frozen=True)
class HeadingSettings:
    """Settings of :func:`estimate_headings`."""

    cutoff_hz: float | Literal["auto"] = 0.002
    """Complementary-filter cut-off, Hz; 'auto' picks from ``AUTO_CUTOFFS_HZ`` the one
    with the lowest RMS of the adaptive filter against the GPS course on the training part
    (the first ``train_fraction`` of the GPS-scored drive); without GPS, 0.002 Hz."""
    filter_kind: FilterKind = "first"
    """'first' (first-order) or 'butter' (Butterworth of ``filter_order``)."""
    filter_order: int = 2
    """Butterworth order."""
    zero_phase: bool = True
    """True: forward-backward filtering (offline); False: causal (what a live system does)."""
    adaptive: bool = True
    """Gate disturbed magnetometer samples out of the fusion (``yaw_acf``)."""
    radius_rel_tol: float | Literal["auto"] = "auto"
    """Disturbance threshold on the relative deviation of the corrected field magnitude
    (horizontal for a 2-D calibration, total for 3-D) from the calibrated radius; 'auto' =
    max(0.2, 3 x the circles' relative std) for 2-D (a 1 deg tilt leaks about 5% of the
    vertical field into the horizontal one at 66 deg dip), max(0.05, 3 x) for 3-D, which
    also gates on the dip (5 deg from the drive's median dip; levelled field with
    ``tilt_compensate``)."""
    rate_tol_rad_s: float = 0.1
    """Disturbance threshold on |mag yaw rate - gyro rate|, rad/s (1 s smoothing)."""
    declination_deg: float | None = None
    """Declination, degrees east; None: WMM at the first GPS fix (0 without GPS)."""
    tilt_compensate: bool = False
    """Level the field with roll/pitch before atan2 (ypr if recorded, else accelerometer)."""
    gyro_bias: float | Literal["auto"] | None = "auto"
    """Gyro z bias, rad/s; 'auto': from stationary seconds (0 when there are none)."""
    max_gap_s: float = 1.0
    """IMU gaps longer than this are not integrated."""
    min_speed_mps: float = 3.0
    """GPS course is used as truth only above this speed."""
    train_fraction: float = 0.5
    """Fraction of the GPS-scored time (from the start) used to fit the mounting offset
    and the auto cut-off; the scores tagged 'test' use only the rest."""
    gps_latency_s: float | Literal["auto"] | None = "auto"
    """How late the GPS stamps are, s (the course stamped t is compared with the IMU
    heading at t - latency); 'auto': the shared estimate of
    :func:`imunav.gpsvel.estimate_gps_latency` (speed and course signals, the same value
    the velocity module estimates); None: 0. A pipeline that estimates the latency once
    passes it here. The raw scores are reported too."""
    gps_antenna_ahead_m: float | Literal["auto"] | None = "auto"
    """Lever arm of the GPS antenna ahead of the rotation centre, m: the GPS course used
    as truth is corrected by ``atan(x_a w / v)`` (the antenna's path leads the heading in
    turns). 'auto': fitted with the course (:func:`imunav.gpsvel.antenna_from_course`);
    None or 0: no correction."""
    apply_mounting_offset: bool = False
    """Add the mounting offset estimated on the training part to ``heading_true``. Off by
    default: on the Ruggles drive the 'offset' is route-dependent magnetic error, and
    adding it makes the test part worse; the estimate is always reported."""
    initial_yaw_s: float = 10.0
    """The gyro yaw starts at the circular mean of the calibrated magnetometer yaw over
    this many seconds (trusted samples only when possible)."""


@dataclass(frozen=True, eq=False)
class HeadingResult:
    """Heading time series (N IMU samples) and their scores.

    All ``yaw_*`` are **magnetic** heading of the IMU x axis, radians, **unwrapped**
    (continuous); add ``declination_rad`` for true heading, wrap for display.
    """

    stamp_s: np.ndarray
    """(N,) UNIX s of the IMU samples."""
    yaw_mag_raw: np.ndarray
    """(N,) magnetometer yaw before calibration."""
    yaw_mag: np.ndarray
    """(N,) magnetometer yaw after calibration (and levelling when asked)."""
    yaw_gyro: np.ndarray
    """(N,) integrated gyro yaw started at the calibrated magnetometer heading (and
    re-anchored on it after gaps longer than ``max_gap_s``)."""
    yaw_lowpass_mag: np.ndarray
    """(N,) low-passed magnetometer yaw (the complementary filter's low branch)."""
    yaw_highpass_gyro: np.ndarray
    """(N,) high-passed gyro yaw (the high branch; oscillates around 0)."""
    yaw_cf: np.ndarray
    """(N,) complementary filter ``yaw_lowpass_mag + yaw_highpass_gyro``."""
    yaw_acf: np.ndarray
    """(N,) adaptive complementary filter (disturbed magnetometer samples gated out)."""
    yaw_imu: np.ndarray | None
    """(N,) the unit's own yaw (comparison only), or None."""
    mag_weight: np.ndarray
    """(N,) 1 where the magnetometer was trusted, 0 where judged disturbed."""
    declination_rad: float
    """Declination used, radians east."""
    declination_source: str
    """'user', 'WMM2025 at lat, lon' or 'none (no GPS): 0'."""
    cutoff_hz: float
    """Cut-off used."""
    gyro_bias_rad_s: float
    """Gyro z bias removed, rad/s."""
    mounting_offset_rad: float
    """Mounting yaw offset (GPS course - heading on straight segments, training part),
    radians; 0 without GPS. ``heading_true`` includes it."""
    gps_latency_s: float
    """GPS latency used for scoring, s (0 without GPS): the shared estimate of
    :func:`imunav.gpsvel.estimate_gps_latency` with ``gps_latency_s='auto'``, else the
    value given."""
    heading_true: np.ndarray
    """(N,) best estimate of the vehicle's true heading: ``yaw_acf + declination +
    mounting offset when ``apply_mounting_offset``)`` (``yaw_cf`` when not adaptive),
    unwrapped."""
    scores: dict[str, HeadingScore] = field(default_factory=dict)
    """Name -> score vs GPS course, in true north (empty without GPS)."""
    truth: GpsCourse | None = None
    """The GPS course used for scoring (None without GPS); its stamps are the GPS stamps
    minus ``gps_latency_s`` (on the IMU's time line)."""
    train_window: tuple[float, float] | None = None
    """(start, end) UNIX s of the training part; the test part is after it."""
    gps_latency_std_s: float = float("nan")
    """Standard uncertainty of an estimated ``gps_latency_s``, s (NaN when given)."""
    notes: tuple[str, ...] = ()
    """What was decided (declination source, cut-off, bias, disturbed fraction...)."""

    def series(self) -> dict[str, np.ndarray]:
        """The estimates by name (magnetic, unwrapped)."""
        out = {
            "mag_raw": self.yaw_mag_raw, "mag": self.yaw_mag, "gyro": self.yaw_gyro,
            "lowpass_mag": self.yaw_lowpass_mag, "cf": self.yaw_cf, "acf": self.yaw_acf,
        }
        if self.yaw_imu is not None:
            out["imu"] = self.yaw_imu
        return out


def _declination(gps: GpsData | None, settings: HeadingSettings) -> tuple[float, str]:
    if settings.declination_deg is not None:
        return float(np.radians(settings.declination_deg)), "user"
    if gps is not None and len(gps):
        ok = np.flatnonzero(np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg))
        if ok.size:
            from .magmodel import earth_field

            i = int(ok[0])
            ef = earth_field(float(gps.lat_deg[i]), float(gps.lon_deg[i]), float(gps.stamp_s[i]))
            return ef.declination_rad, (
                f"{ef.model} at {gps.lat_deg[i]:.4f}, {gps.lon_deg[i]:.4f}"
            )
    return 0.0, "none (no GPS and no --declination): 0"


def _dip(gps: GpsData | None) -> float:
    """WMM inclination at the first GPS fix (67 deg, mid-northern latitudes, without GPS)."""
    if gps is not None and len(gps):
        ok = np.flatnonzero(np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg))
        if ok.size:
            from .magmodel import earth_field

            i = int(ok[0])
            return earth_field(float(gps.lat_deg[i]), float(gps.lon_deg[i]),
                               float(gps.stamp_s[i])).inclination_rad
    return float(np.radians(67.0))


def _circ_mean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))) if a.size else 0.0


def _latency_note(est) -> str:
    def part(v: float, sd: float, what: str) -> str:
        return f"{v:.2f} +/- {sd:.2f} s {what}" if np.isfinite(v) else f"none {what}"

    return (f"GPS latency {est.latency_s:.2f} +/- {est.std_s:.2f} s estimated (shared "
            f"estimate: {part(est.from_speed_s, est.from_speed_std_s, 'from the speed')}, "
            f"{part(est.from_course_s, est.from_course_std_s, 'from the turns')})")


def estimate_headings(
    imu: ImuData,
    gps: GpsData | None,
    calibration: MagCalibration | None,
    settings: HeadingSettings | None = None,
) -> HeadingResult:
    """Every heading estimate of a drive, and its score against the GPS course.

    ``gps`` None: nothing is scored (declination from ``settings`` or 0). ``calibration``
    None: the raw magnetometer is used (an identity calibration; said in ``notes``).
    """
    # Speed: the nominal rate, the unwrapped raw yaw, the bias-corrected rate, the turn
    # rate at the fixes and each series' interpolation to the fixes are computed once
    # and shared by the steps that need them (the functions they replace are public and
    # unchanged); tests/test_heading_oracle.py holds the earlier code and checks that the
    # numbers are the same.
    s = settings or HeadingSettings()
    notes: list[str] = []
    if calibration is None:
        from .calibration import identity_calibration

        calibration = identity_calibration()
        notes.append("no magnetometer calibration: the raw field is used")
    t = np.asarray(imu.stamp_s, float)
    if t.shape[0] < 10:
        raise InsufficientDataError(f"heading: only {t.shape[0]} IMU samples (need >= 10)")
    if not imu.has_mag:
        raise InsufficientDataError("heading: the IMU stream has no magnetometer samples")
    fs = nominal_rate(t)
    roll = pitch = None
    if s.tilt_compensate or calibration.tilt_compensated:
        roll, pitch = roll_pitch(imu)
    mag = np.asarray(imu.mag_b, float)
    yaw_raw = mag_yaw(mag, roll=roll, pitch=pitch) if s.tilt_compensate else mag_yaw(mag)
    field_in = level_field(mag, roll, pitch) if calibration.tilt_compensated else mag
    corr = calibration.apply(field_in)
    decl, decl_src = _declination(gps, s)
    if s.tilt_compensate and not calibration.tilt_compensated:
        lev = corr
        if calibration.model == "2d":
            # a 2-D calibration leaves body z uncalibrated (its hard iron is unknown):
            # use the vertical field the calibrated horizontal radius implies at the WMM dip
            dip = _dip(gps)
            radius_h = calibration.quality.radius_t
            if not np.isfinite(radius_h):
                radius_h = float(np.median(np.hypot(corr[:, 0], corr[:, 1])))
            lev = corr.copy()
            lev[:, 2] = radius_h * np.tan(dip)
            notes.append(f"tilt compensation with a virtual body-z field (dip "
                         f"{np.degrees(dip):.1f} deg): the 2-D calibration leaves z unknown")
        yaw_m = mag_yaw(lev, roll=roll, pitch=pitch)
    else:
        yaw_m = mag_yaw(corr)

    gz = np.asarray(imu.gyro_b, float)[:, 2]
    if s.gyro_bias == "auto":
        bias, still = _gyro_bias(t, fs, imu.gyro_b, imu.acc_b)
        notes.append(f"gyro z bias {np.degrees(bias) * 3600:.1f} deg/h from {still:.0f} s stationary")
    else:
        bias = float(s.gyro_bias or 0.0)
    gz_b = gz - bias

    # weights before the start value so that the start uses trusted samples
    three_d = calibration.model == "3d"
    radius = calibration.quality.radius_t  # total field for 3-D, horizontal for 2-D
    if not np.isfinite(radius):
        radius = float(np.nanmedian(np.linalg.norm(corr, axis=1) if three_d
                                    else np.hypot(corr[:, 0], corr[:, 1])))
    tol = s.radius_rel_tol
    if tol == "auto":
        rel = calibration.quality.radius_rel_std
        tol = max(0.2, 3.0 * rel) if np.isfinite(rel) else 0.2
        if three_d:  # the total field does not leak with tilt: a tighter gate
            tol = max(0.05, 3.0 * rel) if np.isfinite(rel) else 0.05
    dip_ref = None
    gate_field = corr
    if three_d:
        # dip of the levelled field (body frame when not levelling), against its median
        # over this drive: the reference must be in the same frame as the samples
        if roll is not None and pitch is not None and s.tilt_compensate:
            gate_field = level_field(corr, roll, pitch)
        dip_all = np.arctan2(gate_field[:, 2], np.hypot(gate_field[:, 0], gate_field[:, 1]))
        dip_ref = float(np.nanmedian(dip_all))
    w = _disturbance_weights(
        t, fs, gate_field, yaw_m, gz_b, radius_t=radius, radius_rel_tol=float(tol),
        rate_tol_rad_s=s.rate_tol_rad_s, magnitude="total" if three_d else "horizontal",
        dip_rad=dip_ref, dip_tol_rad=np.radians(5.0), smooth_s=1.0, grow_s=1.0)
    if not s.adaptive or not w.any():
        w_used = np.ones_like(w)
    else:
        w_used = w
    notes.append(f"{100 * (1 - w.mean()):.0f}% of magnetometer samples judged disturbed")

    # start value: circular mean of (mag yaw - relative gyro yaw) over the first seconds,
    # trusted samples only where possible (exact even if the car turns meanwhile)
    yaw_rel = gyro_yaw(t, gz, 0.0, bias_rad_s=bias, max_gap_s=s.max_gap_s)
    t_sorted = _sorted_finite(t)
    if t_sorted:  # the first seconds are a prefix
        first = np.arange(int(np.searchsorted(t, t[0] + s.initial_yaw_s, side="right")))
    else:
        first = np.flatnonzero(t <= t[0] + s.initial_yaw_s)
    d_first = wrap_rad(yaw_m[first] - yaw_rel[first])
    pick = w_used[first] > 0
    yaw0 = _circ_mean(d_first[pick] if pick.any() else d_first)
    yaw_g = yaw_rel + yaw0
    yaw_g, n_gaps = reanchor_after_gaps(t, yaw_g, yaw_m, w_used, max_gap_s=s.max_gap_s)
    if n_gaps:
        notes.append(f"gyro yaw re-anchored on the magnetometer after {n_gaps} gap(s) longer "
                     f"than {s.max_gap_s:g} s")
    # put the magnetometer yaw on the gyro's branch (no slip carried past a disturbance)
    yaw_m_unw = _fill(yaw_g + _mag_minus_gyro(yaw_m, yaw_g, w_used))

    notes.append(f"declination {np.degrees(decl):.2f} deg ({decl_src})")
    truth = raw_truth = None
    train = None
    latency = 0.0
    latency_std = float("nan")
    if gps is not None and len(gps) >= 3:
        truth = gps_course(gps, min_speed_mps=s.min_speed_mps)
        if truth.stamp_s.shape[0] < 10:
            notes.append(f"only {truth.stamp_s.shape[0]} GPS fixes above {s.min_speed_mps} m/s: "
                         "no scores")
            truth = None
        else:
            raw_truth = truth
            if s.gps_latency_s == "auto":
                est = estimate_gps_latency(imu, gps, yaw_rel=yaw_g,
                                           min_speed_mps=s.min_speed_mps)
                latency, latency_std = est.latency_s, est.std_s
                notes.append(_latency_note(est))
                notes.extend(est.notes)
                antenna = est.antenna_ahead_m
            else:
                latency = float(s.gps_latency_s or 0.0)
                antenna = antenna_from_course(t, yaw_g, truth.stamp_s, truth.course_rad,
                                              truth.speed_mps, latency)
            course = truth.course_rad
            if s.gps_antenna_ahead_m != "auto":
                antenna = float(s.gps_antenna_ahead_m or 0.0)
            if np.isfinite(antenna) and antenna != 0.0:
                # the antenna's course leads the heading in turns by x_a w / v
                wz = _gradient(_fill(yaw_g), t)
                k = max(1, int(round(fs)))
                wz = moving_average(wz, k)
                w_at = np.interp(truth.stamp_s - latency, t, wz)
                course = wrap_rad(course - np.arctan2(antenna * w_at, truth.speed_mps))
                notes.append(f"GPS course corrected for the antenna {antenna:.2f} m ahead of "
                             "the rotation centre (its course leads the heading in turns)")
            truth = GpsCourse(truth.stamp_s - latency, course, truth.speed_mps,
                              truth.min_speed_mps)
            ts = truth.stamp_s
            split = ts[0] + s.train_fraction * (ts[-1] - ts[0])
            train = (float(ts[0]), float(split))
    at_fix = _AngleAt(t, truth.stamp_s, t_sorted=t_sorted) if truth is not None else None
    train_sel = _window(truth.stamp_s, train) if truth is not None else None

    filt = dict(kind=s.filter_kind, order=s.filter_order, zero_phase=s.zero_phase)
    # psi_m - psi_g about its circular mean, once with every sample (the complementary
    # filter) and once with the trusted ones (the adaptive one), as complementary() and
    # adaptive_complementary() compute it from (yaw_m_unw, yaw_g): one pass for both sums.
    # (Reusing the sums of the first difference, d1 = yaw_m - yaw_g, which this one
    # equals mod 2 pi up to an ulp of yaw_g, would save this pass's sines and cosines,
    # but moves the mean by a few ulps, and a Butterworth filter at 0.002 Hz amplifies
    # that to ~1e-10 rad: kept exact.)
    d, sums = _wrapped_difference(yaw_m_unw, yaw_g, w_used)
    ref_cf, ref_acf = _circ_ref(sums, False), _circ_ref(sums, True)
    e_cf = _wrap_about(d, ref_cf)
    e_acf = e_cf if ref_acf == ref_cf else _wrap_about(d, ref_acf)
    del d
    acf_memo: dict[float, np.ndarray] = {}

    def acf(fc: float) -> np.ndarray:
        if fc not in acf_memo:
            acf_memo[fc] = _adaptive_e(e_acf, yaw_g, w_used, fs, fc, **filt)
        return acf_memo[fc]

    if s.cutoff_hz == "auto":
        if truth is not None:
            best = None
            for fc in AUTO_CUTOFFS_HZ:
                if fc >= fs / 2:
                    continue
                sc = _score(at_fix(acf(fc), decl)[train_sel], truth.course_rad[train_sel],
                            0.0, "")
                if best is None or sc.rms_deg < best[1]:
                    best = (fc, sc.rms_deg)
            fc_used = float(best[0])
            notes.append(f"cut-off {fc_used:g} Hz chosen on the training part of the GPS course")
            for fc in list(acf_memo):
                if fc != fc_used:
                    del acf_memo[fc]
        else:
            fc_used = 0.002
            notes.append("cut-off auto without GPS: 0.002 Hz")
    else:
        fc_used = float(s.cutoff_hz)

    yaw_cf, lp_m, hp_g = _complementary_e(e_cf, yaw_g, fs, fc_used, **filt)
    del e_cf
    yaw_acf = acf(fc_used)
    yaw_imu = None
    if imu.ypr is not None and np.isfinite(imu.ypr[:, 0]).any():
        yaw_imu = _unwrap(imu.ypr[:, 0])
    yaw_mag_raw = _unwrap(yaw_raw)

    scores: dict[str, HeadingScore] = {}
    offset = 0.0
    best_series = yaw_acf if s.adaptive else yaw_cf
    best_true = best_series + decl
    if truth is not None:
        series = {
            "mag_raw": yaw_mag_raw, "mag": yaw_m_unw, "gyro": yaw_g, "lowpass_mag": lp_m,
            "cf": yaw_cf, "acf": yaw_acf,
        }
        if yaw_imu is not None:
            series["imu"] = yaw_imu
        course = truth.course_rad
        base = "acf" if s.adaptive else "cf"
        est_best = None
        for name, y in series.items():
            est = at_fix(y, decl)
            if name == base:
                est_best = est
            scores[name] = _score(est, course, 0.0, "whole drive, no offset")
        if latency != 0.0 and raw_truth is not None:
            scores[f"{base}_no_latency"] = _score(
                _AngleAt(t, raw_truth.stamp_s, t_sorted=t_sorted)(best_true),
                raw_truth.course_rad, 0.0,
                "whole drive, no offset, GPS stamps as recorded")
        test = (train[1], float(truth.stamp_s[-1]))
        test_sel = _window(truth.stamp_s, test)
        straight = _turn_rate_at(t, fs, gz_b, truth.stamp_s) < 0.05
        off_sel = train_sel & straight
        offset, n_off = _offset(est_best[off_sel], course[off_sel])
        notes.append(f"mounting offset {np.degrees(offset):.2f} deg from {n_off} straight fixes "
                     "of the training part")
        scores[f"{base}_test"] = _score(est_best[test_sel], course[test_sel], 0.0,
                                        "test part, no offset")
        scores[f"{base}+offset_test"] = _score(est_best[test_sel], course[test_sel], offset,
                                               "test part, offset from the training part")
        off_all, _ = _offset(est_best[straight], course[straight])
        scores[f"{base}+offset_insample"] = _score(
            est_best, course, off_all,
            f"whole drive, offset {np.degrees(off_all):.2f} deg fitted on the same drive "
            "(in-sample, optimistic)")
    return HeadingResult(
        stamp_s=t,
        yaw_mag_raw=yaw_mag_raw,
        yaw_mag=yaw_m_unw,
        yaw_gyro=yaw_g,
        yaw_lowpass_mag=lp_m,
        yaw_highpass_gyro=hp_g,
        yaw_cf=yaw_cf,
        yaw_acf=yaw_acf,
        yaw_imu=yaw_imu,
        mag_weight=w,
        declination_rad=float(decl),
        declination_source=decl_src,
        cutoff_hz=fc_used,
        gyro_bias_rad_s=float(bias),
        mounting_offset_rad=float(offset),
        gps_latency_s=float(latency),
        gps_latency_std_s=float(latency_std),
        heading_true=best_true + (offset if s.apply_mounting_offset else 0.0),
        scores=scores,
        truth=truth,
        train_window=train,
        notes=tuple(notes),
    )
