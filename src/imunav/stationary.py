"""Stationary (zero-velocity) detection for a car-mounted IMU, optionally aided by GPS.

A sample is stationary when, over a centred window, the accelerometer and the gyroscope
both vary little (the engine still vibrates the car: the default thresholds sit between
an idling car, about 0.03-0.05 m/s^2 and 0.001 rad/s, and a moving one, 0.1-0.5 m/s^2),
and, where GPS speed is known, the GPS says the car is slow. Runs shorter than
``min_duration_s`` are dropped, so a car cruising smoothly for half a second is not a stop.

Everything is vectorised: moving variances from cumulative sums, run lengths from edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import kernel_array
from ._jit import F8, F8_1D, I8, compiled, kernel
from ._stats import median as _median
from .errors import InsufficientDataError
from .gpsvel import gps_speed_at
from .model import GpsData, ImuData

__all__ = [
    "StationarySettings",
    "detect_stationary",
    "stationary_periods",
    "moving_std",
    "imu_stop_test",
    "gps_speed_at",
]


@dataclass(frozen=True)
class StationarySettings:
    """How stops are detected."""

    window_s: float = 1.0
    """Length of the centred window for the moving standard deviations, s."""
    acc_std_max_mps2: tuple[float, float, float] = (0.10, 0.20, 0.20)
    """Largest standard deviation of each accelerometer axis (x, y, z) over the window at
    a stop, m/s^2. An idling engine shakes y and z more than x; driving shakes x more."""
    gyro_std_max_rps: tuple[float, float, float] = (0.01, 0.004, 0.002)
    """Largest standard deviation of each gyro axis over the window at a stop, rad/s.
    The yaw rate (z) separates stops from driving best."""
    gyro_abs_max_rps: float = 0.02
    """Largest mean absolute yaw rate (gyro z) over the window at a stop, rad/s."""
    gps_speed_max_mps: float = 1.0
    """Largest GPS speed at a stop, m/s (used where GPS speed is known). Speed from
    differenced positions of a puck without static hold reads 0.3-1 m/s at rest."""
    gps_window_s: float = 5.0
    """GPS speed is averaged over this many seconds of fixes before the comparison, s."""
    min_duration_s: float = 1.5
    """Shortest stop kept, s."""


def moving_std(x: np.ndarray, window: int) -> np.ndarray:
    """Standard deviation over a centred window of ``window`` samples, per column.

    ``x`` is (N,) or (N, K); the window is shortened at the ends. NaN samples are ignored
    (a window without any finite sample gives NaN). Uses cumulative sums of the
    median-removed signal, so it is O(N) and numerically safe for offsets like gravity.
    Columns are processed one at a time on contiguous arrays (5x faster than gathering
    rows of an (N, K) array).
    """
    x = np.asarray(x, float)
    if not compiled(_moving_std_kernel):  # the twin: the same running sums, as arrays
        return _moving_std_reference(x, window)
    one = x.ndim == 1
    if one:
        x = x[:, None]
    window = max(int(window), 1)
    half = window // 2
    out = np.empty(x.shape)
    for k in range(x.shape[1]):  # a loop over the axes, not the samples
        col = kernel_array(x[:, k])
        ok = np.isfinite(col)
        med = float(np.median(col[ok])) if ok.any() else 0.0
        out[:, k] = _moving_std_kernel(col, med, half, window)
    return out[:, 0] if one else out


@kernel(F8_1D, F8, I8, I8, twin=True)
def _moving_std_kernel(col: np.ndarray, med: float, half: int, window: int) -> np.ndarray:
    """One column of :func:`moving_std`: the same running sums (in the same order) as the
    array version :func:`_moving_std_reference`, in one pass and without temporaries."""
    n = col.shape[0]
    c0 = np.empty(n + 1)
    c1 = np.empty(n + 1)
    c2 = np.empty(n + 1)
    c0[0] = c1[0] = c2[0] = 0.0
    a0 = 0
    a1 = 0.0
    a2 = 0.0
    for i in range(n):
        v = col[i]
        if np.isfinite(v):
            xc = v - med
            a0 += 1
            a1 += xc
            a2 += xc * xc
        else:
            a1 += 0.0
            a2 += 0.0
        c0[i + 1] = a0
        c1[i + 1] = a1
        c2[i + 1] = a2
    out = np.empty(n)
    for i in range(n):
        lo = min(max(i - half, 0), n)
        hi = min(max(i - half + window, 0), n)
        cnt = c0[hi] - c0[lo]
        if cnt == 0:
            out[i] = np.nan
            continue
        mean = (c1[hi] - c1[lo]) / cnt
        var = (c2[hi] - c2[lo]) / cnt - mean * mean
        out[i] = np.sqrt(var) if var > 0.0 else 0.0
    return out


def _moving_std_reference(x: np.ndarray, window: int) -> np.ndarray:
    """The array (cumulative-sum) version of :func:`moving_std`, kept as its test oracle."""
    x = np.asarray(x, float)
    one = x.ndim == 1
    if one:
        x = x[:, None]
    n = x.shape[0]
    window = max(int(window), 1)
    half = window // 2
    i = np.arange(n)
    lo = np.clip(i - half, 0, n)
    hi = np.clip(i - half + window, 0, n)
    out = np.empty(x.shape)
    for k in range(x.shape[1]):
        col = kernel_array(x[:, k])
        ok = np.isfinite(col)
        med = float(np.median(col[ok])) if ok.any() else 0.0
        xc = np.where(ok, col - med, 0.0)
        c0 = np.concatenate([[0.0], np.cumsum(ok)])
        c1 = np.concatenate([[0.0], np.cumsum(xc)])
        c2 = np.concatenate([[0.0], np.cumsum(xc * xc)])
        cnt = c0[hi] - c0[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (c1[hi] - c1[lo]) / cnt
            var = (c2[hi] - c2[lo]) / cnt - mean * mean
        sd = np.sqrt(np.clip(var, 0.0, None))
        sd[cnt == 0] = np.nan
        out[:, k] = sd
    return out[:, 0] if one else out


def _moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    x = np.asarray(x, float)
    n = x.shape[0]
    ok = np.isfinite(x)
    c0 = np.concatenate([[0.0], np.cumsum(ok)])
    c1 = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    half = window // 2
    i = np.arange(n)
    lo = np.clip(i - half, 0, n)
    hi = np.clip(i - half + window, 0, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c1[hi] - c1[lo]) / (c0[hi] - c0[lo])


def stationary_periods(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, stops) sample indices of the runs of True in ``mask`` (half-open)."""
    m = np.asarray(mask, bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], m, [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _drop_short_runs(mask: np.ndarray, stamp_s: np.ndarray, min_s: float) -> np.ndarray:
    starts, stops = stationary_periods(mask)
    if starts.size == 0:
        return mask
    dur = stamp_s[stops - 1] - stamp_s[starts]
    short = dur < min_s
    out = mask.copy()
    if short.any():
        # mark the samples of short runs False, vectorised with a +1/-1 edge count
        d = np.zeros(mask.shape[0] + 1, np.int32)
        np.add.at(d, starts[short], 1)
        np.add.at(d, stops[short], -1)
        out &= np.cumsum(d[:-1]) == 0
    return out


def imu_stop_test(imu: ImuData, settings: StationarySettings | None = None) -> np.ndarray:
    """(N,) bool: the IMU-only part of :func:`detect_stationary` (moving std of every
    accelerometer and gyro axis, mean yaw rate), before the GPS veto and before short runs
    are dropped. Computed once by :func:`imunav.prepare.prepare_drive` and passed to
    :func:`detect_stationary` (``imu_test``) for both of the drive's stop masks."""
    s = settings or StationarySettings()
    t = np.asarray(imu.stamp_s, float)
    dt = np.diff(t)
    pos = dt[dt > 0]
    dt_med = _median(pos) if pos.size else 1.0
    window = max(int(round(s.window_s / dt_med)), 3)
    acc_sd = moving_std(imu.acc_b, window)
    gyr_sd = moving_std(imu.gyro_b, window)
    yaw_rate = np.abs(_moving_mean(imu.gyro_b[:, 2], window))
    with np.errstate(invalid="ignore"):
        still = (
            np.all(np.nan_to_num(acc_sd, nan=np.inf) < np.asarray(s.acc_std_max_mps2), axis=1)
            & np.all(np.nan_to_num(gyr_sd, nan=np.inf) < np.asarray(s.gyro_std_max_rps), axis=1)
            & (yaw_rate < s.gyro_abs_max_rps)
        )
    return still


def detect_stationary(
    imu: ImuData,
    *,
    gps: GpsData | None = None,
    settings: StationarySettings | None = None,
    imu_test: np.ndarray | None = None,
    gps_speed_imu_mps: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool: True where the car stands still.

    Low moving standard deviation of every accelerometer and gyro axis over
    ``settings.window_s``, a small mean yaw rate, and (where GPS speed is known) a GPS
    speed below ``settings.gps_speed_max_mps``; runs shorter than ``min_duration_s`` are
    dropped. ``imu_test``: the result of :func:`imu_stop_test` with the same settings,
    when already computed (otherwise it is computed here); ``gps_speed_imu_mps``: likewise
    ``gps_speed_at(imu.stamp_s, gps)`` (default gap).
    """
    s = settings or StationarySettings()
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    if n < 3:
        raise InsufficientDataError(
            f"stationary detection needs at least 3 IMU samples, got {n}; record longer"
        )
    if imu_test is None:
        imu_test = imu_stop_test(imu, s)
    elif np.shape(imu_test) != (n,):
        raise ValueError(f"imu_test must have shape ({n},), got {np.shape(imu_test)}")
    use_gps = gps is not None and len(gps) >= 2
    return _detect_stationary(np.array(imu_test, bool), t, gps if use_gps else None, s,
                              gps_speed_imu_mps)


def _detect_stationary(still: np.ndarray, t: np.ndarray, gps: GpsData | None,
                       s: StationarySettings, speed_imu: np.ndarray | None = None
                       ) -> np.ndarray:
    """The GPS veto and the short runs dropped, on ``still`` (a copy, changed in place)."""
    with np.errstate(invalid="ignore"):
        if gps is not None:
            # GPS speed averaged over a few fixes: differenced positions are noisy at rest
            tg = np.asarray(gps.stamp_s, float)
            spg = gps_speed_at(tg, gps)
            dtg = np.diff(tg)
            per = float(np.median(dtg[dtg > 0])) if np.any(dtg > 0) else 1.0
            k = max(int(round(s.gps_window_s / per)) | 1, 1)
            spg = _moving_mean(spg, k)
            ok = np.isfinite(spg)
            if ok.sum() >= 2:
                sp = np.interp(t, tg[ok], spg[ok], left=np.nan, right=np.nan)
                if speed_imu is None:
                    speed_imu = gps_speed_at(t, gps)
                sp[np.isnan(speed_imu)] = np.nan  # not across gaps
                still &= ~(sp > s.gps_speed_max_mps)  # NaN speed: no veto
    return _drop_short_runs(still, t, s.min_duration_s)
