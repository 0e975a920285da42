"""GPS truth and scores: the GPS course, angle interpolation, the GPS latency from the turns, heading scores and the mounting offset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._arrays import kernel_array
from .._jit import compiled
from ..filters import (
    moving_average,
    unwrap,
)
from ..gpsvel import (
    GpsVelocity,
    gps_velocity,
    latency_from_course,
)
from ..model import GpsData
from ..units import wrap_rad
from ._angles import _fill, _unwrap
from ._kernels import _max_step_kernel
from ._yaw import nominal_rate

__all__ = ["HeadingScore", "GpsCourse", "gps_course", "interp_angle", "score_heading", "heading_error_vs_course", "mounting_offset", "gps_latency"]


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
    if not compiled(_max_step_kernel):  # the twin: the same steps, as an array
        d = np.abs(np.diff(np.asarray(y, float) + c))
        return float(d.max()) if np.isfinite(d).all() else float("nan")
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
