"""The heading stage before the speed work (commit 4f362d9), kept verbatim as the oracle.

``imunav.heading`` / ``imunav.filters`` were rewritten for speed (one nominal rate, one
unwrap and one interpolation set-up per series, compiled passes); these are the old array
versions, copied unchanged (dataclasses and unchanged helpers imported), and the tests at
the end check that the new code gives the same numbers (~1e-9) on simulated drives.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Literal

import numpy as np
import pytest
from scipy import signal

import imunav.filters as new_filters
import imunav.heading as new
from imunav._stats import median as stats_median
from imunav.calibration import MagCalibration, fit_calibration, level_field, roll_pitch
from imunav.errors import ImunavError, InsufficientDataError
from imunav.filters import FilterKind
from imunav.gpsvel import antenna_from_course, estimate_gps_latency
from imunav.heading import (
    AUTO_CUTOFFS_HZ,
    GpsCourse,
    HeadingResult,
    HeadingScore,
    HeadingSettings,
    gps_course,
)
from imunav.heading import _angles as heading_angles
from imunav.heading import _kernels as heading_kernels
from imunav.heading import _score as heading_score
from imunav.model import GpsData, ImuData
from imunav.units import wrap_rad


# --- old imunav.filters ---------------------------------------------------------------------
def _check(cutoff_hz: float, fs_hz: float) -> None:
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ImunavError(f"filter: the sample rate must be positive, got {fs_hz}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < fs_hz / 2):
        raise ImunavError(
            f"filter: cut-off {cutoff_hz} Hz must be in (0, {fs_hz / 2:g}) Hz (half the rate)"
        )


def lowpass(
    x: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """Low-pass ``x`` (N,) sampled at ``fs_hz``; returns (N,). ``order`` is for Butterworth.

    Zero-phase filtering runs the filter forwards and backwards: the magnitude response
    is squared (a first-order filter's -3 dB point moves to about 0.64 fc) and it is not
    causal (offline analysis only).
    """
    _check(cutoff_hz, fs_hz)
    x = np.asarray(x, float)
    n = x.shape[0]
    if n == 0:
        return x.copy()
    if kind == "first":
        a = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz / fs_hz)
        b_coef, a_coef = np.array([a]), np.array([1.0, a - 1.0])
        if zero_phase and n > 6:
            return signal.filtfilt(b_coef, a_coef, x, padtype="odd", padlen=min(n - 1, 3 * 1))
        zi = signal.lfilter_zi(b_coef, a_coef) * x[0]
        return signal.lfilter(b_coef, a_coef, x, zi=zi)[0]
    if kind == "butter":
        if order < 1:
            raise ImunavError(f"filter: Butterworth order must be >= 1, got {order}")
        sos = signal.butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
        if zero_phase and n > 3 * (2 * sos.shape[0] + 1):
            return signal.sosfiltfilt(sos, x, padtype="odd")
        zi = signal.sosfilt_zi(sos) * x[0]
        return signal.sosfilt(sos, x, zi=zi)[0]
    raise ImunavError(f"filter: unknown kind {kind!r}; use 'first' or 'butter'")


def highpass(x: np.ndarray, fs_hz: float, cutoff_hz: float, **kw) -> np.ndarray:
    """The complement ``x - lowpass(x)`` (same keywords as :func:`lowpass`)."""
    x = np.asarray(x, float)
    return x - lowpass(x, fs_hz, cutoff_hz, **kw)


def weighted_lowpass(
    x: np.ndarray, w: np.ndarray, fs_hz: float, cutoff_hz: float, **kw
) -> np.ndarray:
    """Low-pass of ``x`` that ignores the samples with weight 0.

    First-order filter: the normalised form ``lowpass(w x) / lowpass(w)`` (its impulse
    response is positive, so the denominator never rings): through a run of zero weights
    the output holds (causal) or bridges (zero-phase) the estimate from the trusted
    samples around. Butterworth (whose impulse response has negative lobes, so that a
    normalised form can divide by a ringing denominator): the zero-weight samples are
    replaced by that first-order estimate (same cut-off and phase mode), then the
    Butterworth filter runs over the bridged series. ``w`` (N,)
    must be >= 0 (fractional weights are used by the first-order form only; the
    Butterworth form trusts every sample with w > 0). Same keywords as :func:`lowpass`.
    """
    x = np.asarray(x, float)
    w = np.clip(np.asarray(w, float), 0.0, None)
    ok = (w > 0) & np.isfinite(x)
    if not ok.any():
        raise ImunavError("weighted low-pass: every sample has zero weight")
    if kw.get("kind", "first") == "butter":
        if ok.all():
            return lowpass(x, fs_hz, cutoff_hz, **kw)
        # bridge the gaps with the (positive-kernel) first-order estimate, then filter
        first = {k: v for k, v in kw.items() if k not in ("kind", "order")}
        bridge = weighted_lowpass(x, w, fs_hz, cutoff_hz, kind="first", **first)
        return lowpass(np.where(ok, x, bridge), fs_hz, cutoff_hz, **kw)
    w = np.where(ok, w, 0.0)
    xs = np.where(ok, x, 0.0)
    num = lowpass(w * xs, fs_hz, cutoff_hz, **kw)
    den = lowpass(w, fs_hz, cutoff_hz, **kw)
    good = den > 1e-3 * float(np.max(den))
    out = np.full(x.shape[0], np.nan)
    out[good] = num[good] / den[good]
    if not good.all():
        i = np.arange(x.shape[0])
        out[~good] = np.interp(i[~good], i[good], out[good])
    return out


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """(N,) centred moving average over ``window`` samples (shrinking at the ends).

    Cumulative-sum form: O(N) for any window. ``x`` must be finite.
    """
    x = np.asarray(x, float)
    if window <= 1 or x.shape[0] == 0:
        return x.copy()
    c = np.concatenate([[0.0], np.cumsum(x)])
    n = x.shape[0]
    i = np.arange(n)
    lo = np.clip(i - window // 2, 0, n)
    hi = np.clip(i + window - window // 2, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


def unwrap(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """``np.unwrap(p, axis=axis)`` (period 2 pi), bit for bit, in fewer passes.

    The correction ``mod(dd + pi, 2 pi) - pi - dd`` of a step ``dd`` is computed only at
    the steps of at least pi (and NaN ones): everywhere else numpy's correction is zero,
    and a running sum over exact zeros is the running sum of the rest. Float64 only
    (anything else goes to numpy).
    """
    a = np.asarray(p)
    if a.dtype != np.float64 or a.ndim == 0 or a.shape[axis] < 2:
        return np.unwrap(a, axis=axis)
    dd = np.diff(a, axis=axis)
    jump = ~(np.abs(dd) < np.pi)
    ph = np.zeros_like(dd)
    if jump.any():
        dj = dd[jump]
        m = np.mod(dj - (-np.pi), 2 * np.pi) + (-np.pi)
        np.copyto(m, np.pi, where=(m == -np.pi) & (dj > 0))
        ph[jump] = m - dj
    sl = [slice(None)] * a.ndim
    sl[axis] = slice(1, None)
    sl = tuple(sl)
    up = a.copy()
    up[sl] = a[sl] + ph.cumsum(axis)
    return up


# --- old imunav.heading ---------------------------------------------------------------------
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
    return float(1.0 / np.median(dt))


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
    dt = np.diff(t)
    dt = np.where((dt > max_gap_s) | (dt < 0), 0.0, dt)
    inc = 0.5 * (r[1:] + r[:-1]) * dt
    return yaw0 + np.concatenate([[0.0], np.cumsum(inc)])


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
    g = np.asarray(gyro_b, float)
    if t.shape[0] < 4:
        return 0.0, 0.0
    fs = nominal_rate(t)
    w = max(4, int(round(window_s * fs)))
    nwin = g.shape[0] // w
    if nwin == 0:
        return 0.0, 0.0
    blocks = g[: nwin * w].reshape(nwin, w, 3)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        std = np.nanstd(blocks, axis=1)
        mean = np.nanmean(blocks, axis=1)
        quiet = np.all(std < max_std_rad_s, axis=1) & np.all(np.abs(mean) < max_mean_rad_s,
                                                              axis=1)
        if acc_b is not None:
            a = np.asarray(acc_b, float)[: nwin * w].reshape(nwin, w, 3)
            quiet &= np.all(np.nanstd(a, axis=1) < max_acc_std, axis=1)
    total = float(quiet.sum() * w / fs)
    if total < min_total_s:
        return 0.0, total
    return float(np.nanmedian(blocks[quiet][:, :, 2])), total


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
    kw = dict(kind=kind, order=order, zero_phase=zero_phase)
    g = np.asarray(yaw_gyro, float)
    e = _mag_minus_gyro(yaw_mag, g)
    m = g + e  # psi_m on the gyro's branch
    lp_m = lowpass(_fill(m), fs_hz, cutoff_hz, **kw)
    hp_g = g - lowpass(g, fs_hz, cutoff_hz, **kw)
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
    """
    d = wrap_rad(np.asarray(yaw_mag, float) - np.asarray(yaw_gyro, float))
    ok = np.isfinite(d)
    if weights is not None:
        ok &= np.asarray(weights) > 0
    if not ok.any():
        ok = np.isfinite(d)
    ref = float(np.arctan2(np.mean(np.sin(d[ok])), np.mean(np.cos(d[ok])))) if ok.any() else 0.0
    return wrap_rad(d - ref) + ref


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
    m = np.asarray(mag_corr_b, float)
    fs = nominal_rate(t)
    h = np.hypot(m[:, 0], m[:, 1])
    size = h if magnitude == "horizontal" else np.hypot(h, m[:, 2])
    missing = ~np.isfinite(size)
    with np.errstate(invalid="ignore"):
        bad = np.abs(size / radius_t - 1.0) > radius_rel_tol  # NaN compares False
        if dip_rad is not None and np.isfinite(dip_rad):
            bad |= np.abs(np.arctan2(m[:, 2], h) - dip_rad) > dip_tol_rad
    win = max(1, int(round(smooth_s * fs)))
    psi = _fill(_unwrap(np.asarray(yaw_mag, float)))
    psi_s = moving_average(psi, win)
    rate_m = np.gradient(psi_s, t)
    rate_g = moving_average(_fill(np.asarray(gyro_z, float)), win)
    bad |= np.abs(rate_m - rate_g) > rate_tol_rad_s
    g = int(round(grow_s * fs))
    if g > 0 and bad.any():
        k = np.ones(2 * g + 1)
        bad = np.convolve(bad.astype(float), k, mode="same") > 0.5
    return (~(bad | missing)).astype(float)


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
    e = _fill(_mag_minus_gyro(yaw_mag, g, weights))
    corr = weighted_lowpass(e, weights, fs_hz, cutoff_hz, kind=kind, order=order,
                            zero_phase=zero_phase)
    return g + corr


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
    ts = truth.stamp_s
    sel = np.ones(ts.shape[0], bool)
    if window is not None:
        sel = (ts >= window[0]) & (ts <= window[1])
    est = interp_angle(ts[sel], stamp_s, yaw_true_rad)
    err = np.degrees(wrap_rad(est + offset_rad - truth.course_rad[sel]))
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
    fs = nominal_rate(t)
    w = max(1, int(round(turn_window_s * fs)))
    rate = np.abs(moving_average(_fill(np.asarray(gyro_z, float)), w))
    ts = truth.stamp_s
    sel = np.ones(ts.shape[0], bool)
    if window is not None:
        sel = (ts >= window[0]) & (ts <= window[1])
    r_at = np.interp(ts, t, rate, left=np.inf, right=np.inf)
    sel &= r_at < max_turn_rad_s
    est = interp_angle(ts[sel], t, yaw_true_rad)
    d = wrap_rad(truth.course_rad[sel] - est)
    d = d[np.isfinite(d)]
    if d.size < 5:
        return 0.0, int(d.size)
    return float(np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d)))), int(d.size)


def _declination(gps: GpsData | None, settings: HeadingSettings) -> tuple[float, str]:
    if settings.declination_deg is not None:
        return float(np.radians(settings.declination_deg)), "user"
    if gps is not None and len(gps):
        ok = np.flatnonzero(np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg))
        if ok.size:
            from imunav.magmodel import earth_field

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
            from imunav.magmodel import earth_field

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
    s = settings or HeadingSettings()
    notes: list[str] = []
    if calibration is None:
        from imunav.calibration import identity_calibration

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
    yaw_m_unw = _fill(_unwrap(yaw_m))

    gz = np.asarray(imu.gyro_b, float)[:, 2]
    if s.gyro_bias == "auto":
        bias, still = gyro_bias_from_stationary(t, imu.gyro_b, imu.acc_b)
        notes.append(f"gyro z bias {np.degrees(bias) * 3600:.1f} deg/h from {still:.0f} s stationary")
    else:
        bias = float(s.gyro_bias or 0.0)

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
    w = disturbance_weights(
        t, gate_field, yaw_m, gz - bias, radius_t=radius, radius_rel_tol=float(tol),
        rate_tol_rad_s=s.rate_tol_rad_s, magnitude="total" if three_d else "horizontal",
        dip_rad=dip_ref)
    if not s.adaptive or not w.any():
        w_used = np.ones_like(w)
    else:
        w_used = w
    notes.append(f"{100 * (1 - w.mean()):.0f}% of magnetometer samples judged disturbed")

    # start value: circular mean of (mag yaw - relative gyro yaw) over the first seconds,
    # trusted samples only where possible (exact even if the car turns meanwhile)
    yaw_rel = gyro_yaw(t, gz, 0.0, bias_rad_s=bias, max_gap_s=s.max_gap_s)
    first = t <= t[0] + s.initial_yaw_s
    pick = first & (w_used > 0)
    yaw0 = _circ_mean(wrap_rad(yaw_m - yaw_rel)[pick if pick.any() else first])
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
                wz = np.gradient(_fill(yaw_g), t)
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

    filt = dict(kind=s.filter_kind, order=s.filter_order, zero_phase=s.zero_phase)

    def acf(fc: float) -> np.ndarray:
        return adaptive_complementary(yaw_m_unw, yaw_g, w_used, fs, fc, **filt)

    if s.cutoff_hz == "auto":
        if truth is not None:
            best = None
            for fc in AUTO_CUTOFFS_HZ:
                if fc >= fs / 2:
                    continue
                sc = score_heading(t, acf(fc) + decl, truth, window=train)
                if best is None or sc.rms_deg < best[1]:
                    best = (fc, sc.rms_deg)
            fc_used = float(best[0])
            notes.append(f"cut-off {fc_used:g} Hz chosen on the training part of the GPS course")
        else:
            fc_used = 0.002
            notes.append("cut-off auto without GPS: 0.002 Hz")
    else:
        fc_used = float(s.cutoff_hz)

    yaw_cf, lp_m, hp_g = complementary(yaw_m_unw, yaw_g, fs, fc_used, **filt)
    yaw_acf = acf(fc_used)
    yaw_imu = None
    if imu.ypr is not None and np.isfinite(imu.ypr[:, 0]).any():
        yaw_imu = _unwrap(imu.ypr[:, 0])

    scores: dict[str, HeadingScore] = {}
    offset = 0.0
    best_series = yaw_acf if s.adaptive else yaw_cf
    if truth is not None:
        series = {
            "mag_raw": _unwrap(yaw_raw), "mag": yaw_m_unw, "gyro": yaw_g, "lowpass_mag": lp_m,
            "cf": yaw_cf, "acf": yaw_acf,
        }
        if yaw_imu is not None:
            series["imu"] = yaw_imu
        for name, y in series.items():
            scores[name] = score_heading(t, y + decl, truth, note="whole drive, no offset")
        if latency != 0.0 and raw_truth is not None:
            base0 = "acf" if s.adaptive else "cf"
            scores[f"{base0}_no_latency"] = score_heading(
                t, series[base0] + decl, raw_truth,
                note="whole drive, no offset, GPS stamps as recorded")
        test = (train[1], float(truth.stamp_s[-1]))
        offset, n_off = mounting_offset(t, best_series + decl, gz - bias, truth, window=train)
        notes.append(f"mounting offset {np.degrees(offset):.2f} deg from {n_off} straight fixes "
                     "of the training part")
        base = "acf" if s.adaptive else "cf"
        scores[f"{base}_test"] = score_heading(t, best_series + decl, truth, window=test,
                                               note="test part, no offset")
        scores[f"{base}+offset_test"] = score_heading(
            t, best_series + decl, truth, window=test, offset_rad=offset,
            note="test part, offset from the training part")
        off_all, _ = mounting_offset(t, best_series + decl, gz - bias, truth)
        scores[f"{base}+offset_insample"] = score_heading(
            t, best_series + decl, truth, offset_rad=off_all,
            note=f"whole drive, offset {np.degrees(off_all):.2f} deg fitted on the same drive "
            "(in-sample, optimistic)")
    return HeadingResult(
        stamp_s=t,
        yaw_mag_raw=_unwrap(yaw_raw),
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
        heading_true=best_series + decl + (offset if s.apply_mounting_offset else 0.0),
        scores=scores,
        truth=truth,
        train_window=train,
        notes=tuple(notes),
    )


# --- the new code against the old -------------------------------------------------------------
RTOL = 1e-9
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the repeated stamp


def _same(a, b, what: str, atol: float = 1e-9) -> None:
    if a is None or b is None:
        assert a is None and b is None, what
        return
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=atol, equal_nan=True, err_msg=what)


def _same_result(new_res: HeadingResult, old_res: HeadingResult) -> None:
    for name in ("stamp_s", "yaw_mag_raw", "yaw_mag", "yaw_gyro", "yaw_lowpass_mag",
                 "yaw_highpass_gyro", "yaw_cf", "yaw_acf", "yaw_imu", "mag_weight",
                 "heading_true"):
        _same(getattr(new_res, name), getattr(old_res, name), name)
    for name in ("declination_rad", "cutoff_hz", "gyro_bias_rad_s", "mounting_offset_rad",
                 "gps_latency_s", "gps_latency_std_s"):
        _same(getattr(new_res, name), getattr(old_res, name), name, atol=1e-12)
    assert new_res.declination_source == old_res.declination_source
    assert new_res.notes == old_res.notes
    assert new_res.train_window == pytest.approx(old_res.train_window, rel=1e-12) \
        if old_res.train_window else new_res.train_window is None
    assert list(new_res.scores) == list(old_res.scores)
    for key, sc in old_res.scores.items():
        nsc = new_res.scores[key]
        assert nsc.n == sc.n and nsc.note == sc.note, key
        for f in ("rms_deg", "mean_deg", "std_deg", "p95_deg"):
            _same(getattr(nsc, f), getattr(sc, f), f"{key}.{f}", atol=1e-10)
    if old_res.truth is None:
        assert new_res.truth is None
    else:
        for f in ("stamp_s", "course_rad", "speed_mps"):
            _same(getattr(new_res.truth, f), getattr(old_res.truth, f), f"truth.{f}")


def _calibration_3d() -> MagCalibration:
    """A 3-D calibration from a run through every orientation (the sim's circles are level)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(21)
    n = 6000
    f_n = np.array([0.19e-4, 0.0, 0.48e-4])
    mc = Rotation.random(n, random_state=3).inv().apply(f_n) * 1.05 + [1e-6, -2e-6, 3e-6]
    mc += rng.normal(0, 1.5e-7, (n, 3))
    gz = np.full(n, 0.3)
    circ = ImuData(stamp_s=1.7e9 + np.arange(n) / 40.0, acc_b=np.zeros((n, 3)),
                   gyro_b=np.column_stack([0 * gz, 0 * gz, gz]), mag_b=mc)
    cal = fit_calibration(circ)
    assert cal.model == "3d"
    return cal


@pytest.fixture(scope="module")
def sim_runs():
    sim = pytest.importorskip("imunav.sim")
    circles = sim.simulate("circles", seed=0, rate_hz=40.0).recording
    drive = sim.simulate(sim.get_scenario("driving", duration_s=400.0), seed=1,
                         rate_hz=100.0).recording
    cal2 = fit_calibration(circles.imu, model="2d")
    cal3 = _calibration_3d()
    return drive, cal2, cal3


PIPELINE = HeadingSettings(declination_deg=-14.1, gps_latency_s=-0.05,
                           tilt_compensate=False)  # as analyze() calls it

CASES = {
    "pipeline": PIPELINE,
    "defaults": HeadingSettings(tilt_compensate=False),  # the old code has no auto
    "auto_cutoff": replace(PIPELINE, cutoff_hz="auto"),
    "butter_zero_phase": replace(PIPELINE, filter_kind="butter", filter_order=3),
    "butter_causal": replace(PIPELINE, filter_kind="butter", zero_phase=False),
    "first_causal": replace(PIPELINE, zero_phase=False, cutoff_hz=0.01),
    "not_adaptive": replace(PIPELINE, adaptive=False, apply_mounting_offset=True),
    "tilt": replace(PIPELINE, tilt_compensate=True, radius_rel_tol=0.3),
    "fixed_bias_antenna": replace(PIPELINE, gyro_bias=0.001, gps_antenna_ahead_m=1.5,
                                  gps_latency_s=None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_estimate_headings_equals_old_on_simulated_drive(sim_runs, case):
    drive, cal2, _ = sim_runs
    s = CASES[case]
    _same_result(new.estimate_headings(drive.imu, drive.gps, cal2, s),
                 estimate_headings(drive.imu, drive.gps, cal2, s))


@pytest.mark.parametrize("tilt", [False, True])
def test_estimate_headings_equals_old_3d_calibration(sim_runs, tilt):
    drive, _, cal3 = sim_runs
    s = replace(PIPELINE, tilt_compensate=tilt)
    _same_result(new.estimate_headings(drive.imu, drive.gps, cal3, s),
                 estimate_headings(drive.imu, drive.gps, cal3, s))


def _holed(drive):
    """Magnetometer at half the rate, NaN gyro and ypr samples, a 5 s hole, a repeated stamp."""
    imu = drive.imu
    n = len(imu)
    mag = imu.mag_b.copy()
    mag[1::2] = np.nan
    gyro = imu.gyro_b.copy()
    gyro[1000:1003] = np.nan
    ypr = None if imu.ypr is None else imu.ypr.copy()
    if ypr is not None:
        ypr[5000:5100] = np.nan
    keep = np.ones(n, bool)
    keep[12000:12500] = False
    t = imu.stamp_s.copy()
    t[20001] = t[20000]
    return ImuData(stamp_s=t[keep], acc_b=imu.acc_b[keep], gyro_b=gyro[keep], mag_b=mag[keep],
                   ypr=None if ypr is None else ypr[keep])


@pytest.mark.parametrize("with_gps", [True, False])
def test_estimate_headings_equals_old_with_nan_gaps(sim_runs, with_gps):
    drive, cal2, _ = sim_runs
    imu = _holed(drive)
    gps = drive.gps if with_gps else None
    for s in (PIPELINE, replace(PIPELINE, filter_kind="butter"),
              HeadingSettings(tilt_compensate=False)):
        _same_result(new.estimate_headings(imu, gps, cal2, s),
                     estimate_headings(imu, gps, cal2, s))


def test_estimate_headings_equals_old_without_calibration(sim_runs):
    drive, _, _ = sim_runs
    fixed = HeadingSettings(tilt_compensate=False)  # the old code has no auto
    _same_result(new.estimate_headings(drive.imu, None, None, fixed),
                 estimate_headings(drive.imu, None, None, fixed))


def test_pieces_equal_old_on_random_data():
    rng = np.random.default_rng(3)
    n = 20_000
    t = 1.7e9 + np.cumsum(rng.uniform(0.004, 0.006, n))
    t[5000:] += 3.0  # a gap
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    yaw[[7, 300, 301, 9000]] = np.nan
    wrapped = wrap_rad(yaw)
    for a in (yaw, wrapped, wrapped[:2], np.array([np.nan, 1.0, 5.0, np.nan, -3.0])):
        np.testing.assert_array_equal(new_filters.unwrap(a), unwrap(a))
        np.testing.assert_array_equal(heading_angles._unwrap(a), _unwrap(a))
    x = rng.normal(size=n).cumsum()
    for w in (1, 2, 5, 400, n + 3):
        np.testing.assert_array_equal(new_filters.moving_average(x, w), moving_average(x, w))
    ts = np.sort(rng.uniform(t[0] - 5, t[-1] + 5, 3000))
    ts[10] = t[100]  # exactly on a sample
    np.testing.assert_array_equal(new.interp_angle(ts, t, wrapped), interp_angle(ts, t, wrapped))
    truth = GpsCourse(ts, wrap_rad(np.interp(ts, t, np.nan_to_num(yaw)) + 0.1),
                      np.full(ts.shape, 8.0), 3.0)
    for window, off in ((None, 0.0), ((t[0] + 20, t[0] + 80), 0.2)):
        a = new.score_heading(t, wrapped, truth, window=window, offset_rad=off)
        b = score_heading(t, wrapped, truth, window=window, offset_rad=off)
        for f in ("rms_deg", "mean_deg", "std_deg", "p95_deg", "n"):
            assert getattr(a, f) == pytest.approx(getattr(b, f), rel=RTOL, abs=1e-12), f
    gz = rng.normal(0, 0.03, n)
    gz[rng.uniform(size=n) < 0.3] = 0.0
    for window in (None, (t[0] + 20, t[0] + 80)):
        a = new.mounting_offset(t, wrapped, gz, truth, window=window)
        b = mounting_offset(t, wrapped, gz, truth, window=window)
        assert a[1] == b[1] and a[0] == pytest.approx(b[0], rel=RTOL, abs=1e-12)
    gyro = rng.normal(0, 0.002, (n, 3))
    gyro[8000:9000] += 0.5
    gyro[100] = np.nan
    acc = rng.normal(0, 0.05, (n, 3))
    assert new.gyro_bias_from_stationary(t, gyro, acc) == pytest.approx(
        gyro_bias_from_stationary(t, gyro, acc), rel=RTOL)
    assert new.gyro_bias_from_stationary(t, gyro) == pytest.approx(
        gyro_bias_from_stationary(t, gyro), rel=RTOL)
    mag = np.column_stack([np.cos(yaw), -np.sin(yaw), np.full(n, 0.5)]) * 2e-5
    mag[3000:3200] *= 1.5
    mag[[5, 6]] = np.nan
    for magnitude, dip in (("horizontal", None), ("total", 0.4)):
        np.testing.assert_array_equal(
            new.disturbance_weights(t, mag, wrapped, gz, radius_t=2e-5, magnitude=magnitude,
                                    dip_rad=dip),
            disturbance_weights(t, mag, wrapped, gz, radius_t=2e-5, magnitude=magnitude,
                                dip_rad=dip))
    w = (rng.uniform(size=n) > 0.2).astype(float)
    for kw in ({}, {"zero_phase": True}, {"kind": "butter"},
               {"kind": "butter", "zero_phase": True}):
        _same(new_filters.weighted_lowpass(x, w, 100.0, 0.01, **kw),
              weighted_lowpass(x, w, 100.0, 0.01, **kw), str(kw))
        _same(new_filters.lowpass(x, 100.0, 0.01, **kw), lowpass(x, 100.0, 0.01, **kw), str(kw))


# --- the compiled passes at their edges -------------------------------------------------------
def _bits(a, b, what=""):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64), err_msg=what)


def test_unwrap_wrap_and_moving_average_bit_for_bit_at_the_edges():
    rng = np.random.default_rng(11)
    pi = np.pi
    cases = [
        np.array([0.0, pi, 0.0, -pi, 2 * pi, -0.0, 3 * pi, -3 * pi]),
        np.array([-0.0, -0.0]),
        np.array([1.0, np.nan, 5.0, 9.0, -3.0]),
        np.array([0.0, np.inf, 1.0]),
        np.nextafter(pi, [0.0, 4.0, -4.0]).cumsum(),
        rng.uniform(-50, 50, 5000),
        np.cumsum(rng.normal(0, 1.5, 5000)),
    ]
    for a in cases:
        _bits(new_filters.unwrap(a), np.unwrap(a), str(a[:4]))
        _bits(heading_angles._wrap_about(a, 0.0) - 0.0, wrap_rad(a - 0.0) + 0.0)
        _bits(heading_angles._wrap_about(a, 1.3), wrap_rad(a - 1.3) + 1.3)
        d, sums = heading_angles._wrapped_difference(a, a[::-1])
        _bits(d, wrap_rad(a - a[::-1]))
        ok = np.isfinite(d)
        assert sums[2] == ok.sum()
        if ok.any():
            assert sums[0] == pytest.approx(np.sum(np.sin(d[ok])), rel=1e-12, abs=1e-12)
            assert sums[1] == pytest.approx(np.sum(np.cos(d[ok])), rel=1e-12, abs=1e-12)
    two_d = rng.uniform(-9, 9, (4, 300))
    for axis in (0, 1, -1):
        _bits(new_filters.unwrap(two_d, axis=axis), np.unwrap(two_d, axis=axis))
    x = rng.normal(size=997).cumsum()
    for w in (2, 3, 4, 100, 996, 997, 998, 5000):
        _bits(new_filters.moving_average(x, w), moving_average(x, w), f"window {w}")
    for n in (1, 2, 3):
        _bits(new_filters.moving_average(x[:n], 5), moving_average(x[:n], 5), f"n {n}")


def test_first_order_filters_bit_for_bit_with_scipy():
    rng = np.random.default_rng(12)
    for n in (7, 8, 50, 20_000):
        x = rng.normal(size=n).cumsum()
        x2 = rng.normal(size=n)
        for fs, fc in ((200.0, 0.002), (40.0, 0.01), (40.0, 19.0)):
            a = 1.0 - np.exp(-2.0 * np.pi * fc / fs)
            ref = signal.filtfilt([a], [1.0, a - 1.0], x, padtype="odd", padlen=3)
            _bits(new_filters.lowpass(x, fs, fc, zero_phase=True), ref, f"{n} {fc}")
            y1, y2 = new_filters._lowpass2(x, x2, fs, fc, zero_phase=True)
            _bits(y1, ref)
            _bits(y2, lowpass(x2, fs, fc, zero_phase=True))
            for kw in ({}, {"kind": "butter"}, {"kind": "butter", "zero_phase": True}):
                y1, y2 = new_filters._lowpass2(x, x2, fs, fc, **kw)
                _bits(y1, lowpass(x, fs, fc, **kw))
                _bits(y2, lowpass(x2, fs, fc, **kw))


def test_gradient_trapezoid_and_block_stats_bit_for_bit():
    rng = np.random.default_rng(13)
    n = 3000
    t_uniform = np.arange(n) * 0.25
    t = 1.7e9 + np.cumsum(rng.uniform(0.004, 0.006, n))
    t_dup = t.copy()
    t_dup[100] = t_dup[99]
    t_back = t.copy()
    t_back[200] = t_back[198]
    f = rng.normal(size=n).cumsum()
    with np.errstate(all="ignore"):
        for tt in (t_uniform, t, t_dup, t_back, t[:3]):
            _bits(heading_angles._gradient(f[: tt.shape[0]], tt), np.gradient(f[: tt.shape[0]], tt))
    gz = rng.normal(0, 0.1, n)
    gz[[0, 50, 51, n - 1]] = np.nan
    t_gap = t.copy()
    t_gap[1000:] += 5.0
    for tt in (t, t_gap, t_back, t_dup):
        for kw in ({}, {"bias_rad_s": 0.01, "max_gap_s": 0.0051}):
            _bits(new.gyro_yaw(tt, gz, 0.3, **kw), gyro_yaw(tt, gz, 0.3, **kw))
    x = rng.normal(0, 0.01, (n, 3))
    x[5, 1] = np.nan
    x[400:500, 2] = np.nan  # a whole block
    mean, std = heading_kernels._block_stats_kernel(np.ascontiguousarray(x[:3000]), 100, 30,
                                        np.empty(0, bool))
    some = np.arange(30) % 3 == 0
    m_some, s_some = heading_kernels._block_stats_kernel(np.ascontiguousarray(x[:3000]), 100, 30, some)
    np.testing.assert_array_equal(m_some[some], mean[some])
    np.testing.assert_array_equal(s_some[some], std[some])
    assert np.isnan(s_some[~some]).all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        blocks = x[:3000].reshape(30, 100, 3)
        np.testing.assert_array_equal(mean, np.nanmean(blocks, axis=1))
        np.testing.assert_array_equal(std, np.nanstd(blocks, axis=1))


def test_disturbance_gate_at_the_threshold_and_extremes():
    """The compiled gate takes sqrt(x^2 + y^2) and re-does libm's hypot near the threshold:
    fields placed exactly at the gate (and one ulp either side) decide as before."""
    rng = np.random.default_rng(14)
    n = 4000
    t = 1.7e9 + np.arange(n) / 100.0
    yaw = np.cumsum(rng.normal(0, 0.002, n))
    r0, tol = 2e-5, 0.2
    size = np.full(n, r0)
    size[::7] = r0 * (1 + tol)
    size[1::7] = np.nextafter(r0 * (1 + tol), 1.0)
    size[2::7] = np.nextafter(r0 * (1 + tol), 0.0)
    size[3::7] = r0 * (1 - tol)
    size[4::7] = np.nextafter(r0 * (1 - tol), 0.0)
    size[5::97] = np.nan
    mag = np.column_stack([size * np.cos(yaw), -size * np.sin(yaw), np.full(n, 4e-5)])
    gz = np.gradient(yaw, t) + rng.normal(0, 0.01, n)
    wrapped = wrap_rad(yaw)
    for m in (mag, mag * 1e150, mag * 1e-150, mag * 1e200):
        for magnitude, dip in (("horizontal", None), ("total", 1.1)):
            for grow in (0.0, 0.05, 1.0):
                a = new.disturbance_weights(t, m, wrapped, gz, radius_t=r0 * m[0, 2] / 4e-5,
                                            radius_rel_tol=tol, magnitude=magnitude,
                                            dip_rad=dip, grow_s=grow)
                b = disturbance_weights(t, m, wrapped, gz, radius_t=r0 * m[0, 2] / 4e-5,
                                        radius_rel_tol=tol, magnitude=magnitude,
                                        dip_rad=dip, grow_s=grow)
                np.testing.assert_array_equal(a, b)
    # tiny inputs take the array path (and a growth wider than the input fails as before)
    for k in (3, 5, 150):
        args = (t[:k], mag[:k], wrapped[:k], gz[:k])
        np.testing.assert_array_equal(
            new.disturbance_weights(*args, radius_t=r0, grow_s=0.01),
            disturbance_weights(*args, radius_t=r0, grow_s=0.01))
        with pytest.raises(ValueError):
            disturbance_weights(*args, radius_t=r0, radius_rel_tol=1e-9)
        with pytest.raises(ValueError):
            new.disturbance_weights(*args, radius_t=r0, radius_rel_tol=1e-9)


def test_shared_interpolation_equals_interp_angle():
    rng = np.random.default_rng(15)
    n = 5000
    t = 1.7e9 + np.cumsum(rng.uniform(0.004, 0.006, n))
    t[3000:] += 2.0  # a gap longer than max_gap_s
    t[4000] = t[3999]  # a repeated stamp
    ts = np.concatenate([[t[0] - 1.0, t[0], t[-1], t[-1] + 1.0, t[10], t[3999]],
                         np.sort(rng.uniform(t[0], t[-1], 700))])
    smooth = np.cumsum(rng.normal(0, 0.01, n))
    jumpy = smooth.copy()
    jumpy[2000:2300] += 2 * np.pi
    holes = smooth.copy()
    holes[[7, 8, 2500]] = np.nan
    at = heading_score._AngleAt(t, ts)
    for y in (smooth, jumpy, wrap_rad(smooth), holes, smooth * 1e3):
        for add in (0.0, -0.24):
            _bits(at(y, add), interp_angle(ts, t, y + add))
    shuffled = t.copy()
    shuffled[[10, 11]] = shuffled[[11, 10]]
    _bits(heading_score._AngleAt(shuffled, ts)(smooth), interp_angle(ts, shuffled, smooth))


def test_median_equals_numpy():
    rng = np.random.default_rng(16)
    cases = [rng.normal(size=100_001), rng.normal(size=100_000),
             np.round(rng.normal(size=300_000), 2), np.full(50_000, 0.005),
             np.r_[np.zeros(60_000), np.ones(40_000)], rng.exponential(size=400_000),
             np.sort(rng.normal(size=200_000)), np.sort(rng.normal(size=200_000))[::-1],
             0.005 + rng.normal(0, 1e-4, 123_457), rng.normal(size=999)]
    for x in cases:
        assert stats_median(x.copy()) == np.median(x)


def test_wrap_bit_for_bit_on_large_and_adversarial_values():
    """The compiled wrap replaces numpy's fmod by an exact split-constant reduction for
    |x| < 4e8: near the multiples of 2 pi and of pi, at every scale, it must agree."""
    rng = np.random.default_rng(17)
    two_pi = 2 * np.pi
    kb = np.arange(-60_000, 60_000, 7, dtype=float) * two_pi
    big = rng.integers(-2**26, 2**26, 200_000)
    x = np.concatenate([
        rng.normal(0, 10, 200_000), rng.normal(0, 1e3, 200_000),
        rng.normal(0, 1e6, 200_000), rng.uniform(-4e8, 4e8, 200_000),
        kb, np.nextafter(kb, np.inf), np.nextafter(kb, -np.inf), kb + np.pi, kb - np.pi,
        np.nextafter(kb + np.pi, np.inf), np.nextafter(kb - np.pi, -np.inf),
        big * two_pi * (1 + rng.normal(0, 1e-15, big.shape)), (big + 0.5) * two_pi,
        [0.0, -0.0, np.nan, np.inf, -np.inf, 1e300, -1e300, 5e-324, 3.99e8, -3.99e8,
         4e8, 1e9, 4e8 + np.pi, 4e8 - np.pi]])
    with np.errstate(invalid="ignore"):
        for ref in (0.0, 1.3, -2.9):
            want = wrap_rad(x - ref) + ref if ref else wrap_rad(x)
            got = heading_angles._wrap_about(x, ref) if ref else heading_angles._wrapped_difference(
                x, np.zeros_like(x))[0]
            fin = np.isfinite(want)
            _bits(got[fin], want[fin], str(ref))
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))


@pytest.mark.parametrize("settings", [HeadingSettings(tilt_compensate=False),
                                      HeadingSettings(cutoff_hz="auto", zero_phase=False,
                                                      tilt_compensate=False),
                                      HeadingSettings(tilt_compensate=True)],
                         ids=["defaults", "auto_causal", "tilt"])
def test_estimate_headings_equals_old_on_the_real_ruggles_drive(settings):
    from conftest import real_path
    from imunav.io import load

    circles = real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")
    drive = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    cal = fit_calibration(load(circles).require_imu())
    rec = load([drive, gps])
    imu, fixes = rec.require_imu(), rec.require_gps()
    _same_result(new.estimate_headings(imu, fixes, cal, settings),
                 estimate_headings(imu, fixes, cal, settings))
