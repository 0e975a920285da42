"""Dead reckoning: forward speed rotated by the heading, integrated to a track, vs GPS.

Frames: the heading is **true**, radians clockwise from north; the track is ENU-style
east/north in metres (UTM when started at a UTM point). Forward is (sin psi, cos psi)
in (east, north), right is (cos psi, -sin psi).

Two comparisons with GPS (:func:`compare_with_gps`):

(a) **the lab's**: the whole drive dead-reckoned once from the first GPS fix; the start
    point and the direction of the first straight segment aligned with GPS, the scale
    factor (GPS path length / dead-reckoned path length) reported. Easy to game (the
    velocity was itself fitted to GPS), kept for comparison with lab reports.
(b) **a fair one**, nothing fitted to the whole track: from many start points along the
    drive (every ``start_every_s`` while moving) the IMU navigates alone for
    ``horizon_s``. Position, speed and (optionally) heading offset come from GPS at the
    start point only; the accelerometer bias from the GPS *before* the start point (or
    the last stop before it). Errors after 10/30/60 s, the time until the error exceeds
    2 m (median and worst), the drift as a percentage of distance travelled, and an
    error-growth curve.

Each start point is one compiled pass over the samples up to its horizon (no
(starts x horizon) arrays); (a) and the GPS interpolation are compiled passes too, with
the array versions they replaced kept as oracles in ``tests/test_deadreckon_fair.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ._arrays import kernel_array
from ._jit import B1, B1_1D, F8, F8_1D, F8_2D, I8, I8_1D, compiled, kernel
from ._signals import cumulative_trapezoid
from ._stats import median as _median
from .errors import InsufficientDataError
from .filters import unwrap
from .gpsvel import gps_velocity
from .model import GpsData, ImuData
from .stationary import gps_speed_at
from .units import wrap_rad

# The compiled kernels write into arrays allocated by numpy: numpy backs large arrays with
# huge pages (madvise), numba's own allocations are not, and their first touch cost 3-4x
# the kernel's work (8 ms instead of 2 for the track of 1M samples).

__all__ = [
    "grid_convergence_rad",
    "DeadReckonSettings",
    "DeadReckoningResult",
    "dead_reckon",
    "gyro_heading",
    "compare_with_gps",
]


def dead_reckon(
    stamp_s: np.ndarray,
    v_forward_mps: np.ndarray,
    heading_rad: np.ndarray,
    *,
    start_e_n: tuple[float, float] = (0.0, 0.0),
    lateral_mps: np.ndarray | None = None,
    grid_convergence_rad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(east m, north m) at every sample: the integral of the velocity in the map frame.

    ``heading_rad`` is the true heading clockwise from north (N,). For a track in UTM
    metres pass ``grid_convergence_rad=grid_convergence_rad(gps)``: the grid heading is
    the true heading minus the convergence (-1.4 deg in Boston, 2.4 m per 100 m if
    forgotten). ``lateral_mps`` is an optional velocity to the right (e.g.
    ``yaw_rate * lever_arm`` for an IMU ahead of the rotation centre), m/s. Trapezoidal
    integration of (v sin psi, v cos psi).
    """
    t = np.asarray(stamp_s, float)
    v = np.asarray(v_forward_mps, float)
    psi = np.asarray(heading_rad, float) - grid_convergence_rad
    if not (t.shape == v.shape == psi.shape) or t.ndim != 1:
        raise ValueError(
            f"stamp_s, v_forward_mps and heading_rad must be 1-D of one length, got "
            f"{t.shape}, {v.shape}, {psi.shape}"
        )
    if t.size == 0:
        return np.zeros(0), np.zeros(0)
    e, n, _, _ = _track(t, v, psi, lateral_mps, start_e_n)
    return e, n


def _track(t, v, psi, lateral, start_e_n=(0.0, 0.0)):
    """(e, n, sin psi, cos psi): :func:`dead_reckon` of the (grid) heading ``psi``."""
    # writable and contiguous either way (np.broadcast_to gives a read-only view, and a
    # read-only array is another numba type: a second specialization compiled at run time)
    lat = np.zeros(0)
    if lateral is not None:
        lat = np.asarray(lateral, float)
        if lat.shape != t.shape:
            lat = np.broadcast_to(lat, t.shape)
        lat = np.require(lat, float, ("C", "W"))
    # numpy's memory (see the top); four arrays, so that a kept track holds no sin/cos
    if not compiled(_track_kernel):
        return _track_twin(np.asarray(t, float), np.asarray(v, float),
                           np.asarray(psi, float), lat, start_e_n)
    out = [np.empty(t.shape[0]) for _ in range(4)]
    _track_kernel(kernel_array(t, float), kernel_array(v, float),
                  kernel_array(psi, float), lat, float(start_e_n[0]),
                  float(start_e_n[1]), *out)
    return tuple(out)


def _track_twin(t, v, psi, lat, start_e_n):
    """:func:`_track_kernel`'s numbers from numpy, bit for bit: the same products and
    scipy's ``cumsum(d * (y[1:] + y[:-1]) / 2.0)`` (numpy's cumsum is sequential, as the
    kernel's running sums)."""
    sp, cp = np.sin(psi), np.cos(psi)
    ve, vn = v * sp, v * cp
    if lat.shape[0] == t.shape[0]:
        ve, vn = ve + lat * cp, vn - lat * sp
    d = np.diff(t)
    out = []
    for y, start in ((ve, start_e_n[0]), (vn, start_e_n[1])):
        c = np.empty(t.shape[0])
        c[0] = 0.0
        np.cumsum(d * (y[1:] + y[:-1]) / 2.0, out=c[1:])
        out.append(float(start) + c)
    return out[0], out[1], sp, cp


@kernel(F8_1D, F8_1D, F8_1D, F8_1D, F8, F8, F8_1D, F8_1D, F8_1D, F8_1D, twin=True, nogil=True)
def _track_kernel(t, v, psi, lateral, e0, n0, e, nn, sin_psi,
                  cos_psi):  # pragma: no cover - compiled
    """Into (e, nn, sin_psi, cos_psi): ``e0 + cumulative_trapezoid(v sin psi + lat cos
    psi, t, initial=0)`` and the north one (``v cos psi - lat sin psi``), bit for bit
    scipy's ``cumsum(d * (y[1:] + y[:-1]) / 2.0)``; the sine and cosine are kept for the
    fair comparison (libm's, as numpy's here). ``lateral`` of size 0: none."""
    n = t.shape[0]
    has_lat = lateral.shape[0] == n
    ce = 0.0
    cn = 0.0
    ve_prev = 0.0
    vn_prev = 0.0
    for i in range(n):  # in a loop of its own: 2x faster than inside the one below
        sin_psi[i] = math.sin(psi[i])
        cos_psi[i] = math.cos(psi[i])
    for i in range(n):
        sp = sin_psi[i]
        cp = cos_psi[i]
        ve = v[i] * sp
        vn = v[i] * cp
        if has_lat:
            ve = ve + lateral[i] * cp
            vn = vn - lateral[i] * sp
        if i > 0:
            d = t[i] - t[i - 1]
            ce += d * (ve + ve_prev) / 2.0
            cn += d * (vn + vn_prev) / 2.0
        e[i] = e0 + ce
        nn[i] = n0 + cn
        ve_prev = ve
        vn_prev = vn


def grid_convergence_rad(gps: GpsData) -> float:
    """Meridian convergence of the GPS stream's UTM zone at its median position, rad.

    The angle from true north to grid north, as :mod:`imunav.gpsvel` uses it (true
    course = grid course + convergence): a true heading ``psi`` is the grid heading
    ``psi - convergence`` (the convergence is about -1.4 deg at 71.09 W in zone 19). Dead reckoning in UTM metres must use the grid heading; over a city drive one
    value is enough (it changes by ~0.01 deg per km).
    """
    from .geo import meridian_convergence_rad

    ok = np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg)
    if not ok.any() or gps.utm_zone <= 0:
        return 0.0
    lat = float(np.median(gps.lat_deg[ok]))
    lon = float(np.median(gps.lon_deg[ok]))
    return float(meridian_convergence_rad(lat, lon, gps.utm_zone, lat < 0))


def gyro_heading(
    imu: ImuData,
    initial_heading_rad: float,
    *,
    stationary: np.ndarray | None = None,
) -> np.ndarray:
    """Heading (N,) rad, unwrapped, from integrating the yaw rate from a known start.

    The Euler yaw rate ``(q sin(roll) + r cos(roll)) / cos(pitch)`` is used when the unit's
    roll/pitch are recorded, else gyro z. The gyro bias is the mean rate at the samples
    marked ``stationary`` (none removed without them).

    Not the pipeline's integrator: that is :func:`imunav.heading.gyro_yaw` (body z rate
    only, a scalar bias, NaN rates interpolated, nothing integrated across gaps). Without
    roll/pitch and gaps the two are the same integral (tested); with the unit's attitude
    this one follows the Euler yaw rate (0.02 deg apart after 10 min of the simulated
    drive, more on a tilted mount).
    """
    t = np.asarray(imu.stamp_s, float)
    g = np.asarray(imu.gyro_b, float)
    g = np.where(np.isfinite(g), g, 0.0)
    if stationary is not None and np.any(stationary):
        g = g - g[np.asarray(stationary, bool)].mean(axis=0)
    if imu.ypr is not None and np.isfinite(imu.ypr[:, 1:]).all():
        pitch, roll = imu.ypr[:, 1], imu.ypr[:, 2]
        rate = (g[:, 1] * np.sin(roll) + g[:, 2] * np.cos(roll)) / np.cos(pitch)
    else:
        rate = g[:, 2]
    return initial_heading_rad + cumulative_trapezoid(rate, t, initial=0.0)


@dataclass(frozen=True)
class DeadReckonSettings:
    """How dead reckoning is compared with GPS."""

    start_every_s: float = 10.0
    """(b) Spacing of the start points, s."""
    horizon_s: float = 60.0
    """(b) How long the IMU navigates alone from each start point, s."""
    report_at_s: tuple[float, ...] = (10.0, 30.0, 60.0)
    """(b) Times after the start at which the error is reported, s."""
    threshold_m: float = 2.0
    """Error threshold for 'time within', m."""
    min_start_speed_mps: float = 2.0
    """(b) Start points only where GPS speed exceeds this, m/s."""
    bias_source: Literal["gps_window", "stop", "none"] = "gps_window"
    """(b) Accelerometer bias at a start point: least squares on the GPS speed over the
    ``bias_window_s`` before it, the mean at the last stop before it, or none."""
    bias_window_s: float = 90.0
    """(b) Length of the GPS window before the start used for the bias, s. Longer
    averages out more of the grade leak (simulated drive, median error after 60 s:
    9.9 m at 60 s, 8.6 m at 90 s, 8.5 m at 120 s); on the Ruggles drive with the unit's
    pitch 60 s did best (55 m, 70 m at 90 s)."""
    align_heading_at_start: bool = True
    """(b) Offset the heading by the GPS course at the start point (initial state from
    GPS, like the initial speed), averaged over ``heading_window_s`` before it."""
    heading_window_s: float = 3.0
    """(b) Window of GPS course used for that offset, s."""
    zupt_max_speed_mps: float = 1.5
    """(b) A run of ``stationary`` samples is applied only if the IMU-only speed is below
    this where the run begins, m/s."""
    clamp_nonnegative: bool = True
    """(b) The car does not reverse: clamp the IMU-only speed to >= 0."""
    curve_step_s: float = 1.0
    """(b) Time step of the error-growth curve, s."""
    straight_min_s: float = 5.0
    """(a) Shortest straight segment used to align the heading, s."""
    straight_max_turn_rad: float = 0.1
    """(a) Largest course change within that straight segment, rad."""
    scale_step_s: float = 5.0
    """(a) Path lengths for the scale factor are measured on points this far apart, s."""
    lab_apply_scale: bool = False
    """(a) Also multiply the aligned track by the scale factor."""
    max_gap_s: float = 3.5
    """GPS gaps longer than this are not interpolated over, s."""
    chunk: int = 256
    """(b) Unused since (b) is one compiled pass per start point (it was the number of
    start points evaluated together on arrays); kept so that settings files still load."""


@dataclass(frozen=True, eq=False)
class DeadReckoningResult:
    """Dead reckoning against GPS: (a) the lab's aligned comparison, (b) the fair one."""

    stamp_s: np.ndarray
    """(N,) UNIX seconds."""
    e_m: np.ndarray
    """(N,) (a) dead-reckoned east, aligned, m (UTM easting if GPS is in UTM)."""
    n_m: np.ndarray
    """(N,) (a) dead-reckoned north, aligned, m."""
    gps_e_m: np.ndarray
    """(N,) GPS east interpolated to the IMU stamps, m (NaN outside / across gaps)."""
    gps_n_m: np.ndarray
    """(N,) GPS north interpolated to the IMU stamps, m."""
    err_m: np.ndarray
    """(N,) (a) distance between the aligned track and GPS, m."""
    time_within_2m_s: float
    """(a) Time from the start of motion until the aligned track first leaves
    ``threshold_m`` of GPS, s (the lab's figure)."""
    rotation_rad: float
    """(a) Rotation applied to align the first straight segment, rad (clockwise)."""
    scale: float
    """(a) GPS path length / dead-reckoned path length."""
    final_err_m: float
    """(a) Error at the last sample with GPS, m."""
    rms_err_m: float
    """(a) RMS error over the drive, m."""
    start_stamp_s: np.ndarray
    """(S,) (b) start points, UNIX seconds."""
    report_at_s: np.ndarray
    """(H,) (b) times after the start at which errors are reported, s."""
    err_at_m: np.ndarray
    """(S, H) (b) error at those times, m (NaN where the drive or GPS ended)."""
    median_err_at_m: np.ndarray
    """(H,) (b) median over start points, m."""
    worst_err_at_m: np.ndarray
    """(H,) (b) largest over start points, m."""
    time_to_threshold_s: np.ndarray
    """(S,) (b) time until the error first exceeds ``threshold_m``, s (the horizon if
    never, see ``censored``)."""
    censored: np.ndarray
    """(S,) bool: the error stayed within the threshold for the whole horizon."""
    median_time_within_2m_s: float
    """(b) median of ``time_to_threshold_s``, s."""
    worst_time_within_2m_s: float
    """(b) smallest ``time_to_threshold_s``, s."""
    drift_pct: np.ndarray
    """(S,) (b) error at the horizon / GPS distance travelled, percent."""
    median_drift_pct: float
    """(b) median of ``drift_pct``."""
    curve_t_s: np.ndarray
    """(C,) (b) time since start of the error-growth curve, s."""
    curve_median_m: np.ndarray
    """(C,) (b) median error over start points at ``curve_t_s``, m."""
    curve_p90_m: np.ndarray
    """(C,) (b) 90th percentile, m."""
    lever_arm_m: float
    """IMU offset ahead of the rotation centre used for the lateral velocity, m (NaN if
    not given)."""
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict:
        """The scalars and the error-growth curve, for a report or ``--json``."""
        def f(x) -> float | None:
            x = float(x)
            return x if np.isfinite(x) else None

        return {
            "lab": {"time_within_2m_s": f(self.time_within_2m_s),
                    "rotation_deg": f(np.degrees(self.rotation_rad)), "scale": f(self.scale),
                    "final_err_m": f(self.final_err_m), "rms_err_m": f(self.rms_err_m)},
            "fair": {
                "n_starts": int(self.start_stamp_s.size),
                "report_at_s": [f(x) for x in self.report_at_s],
                "median_err_at_m": [f(x) for x in self.median_err_at_m],
                "worst_err_at_m": [f(x) for x in self.worst_err_at_m],
                "median_time_within_2m_s": f(self.median_time_within_2m_s),
                "worst_time_within_2m_s": f(self.worst_time_within_2m_s),
                "median_drift_pct": f(self.median_drift_pct),
                "curve_t_s": [f(x) for x in self.curve_t_s],
                "curve_median_m": [f(x) for x in self.curve_median_m],
                "curve_p90_m": [f(x) for x in self.curve_p90_m],
            },
            "lever_arm_m": f(self.lever_arm_m),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A few human lines for the CLI and the report."""
        lines = [
            f"(a) lab comparison (start and first straight aligned): within "
            f"{self.time_within_2m_s:.1f} s of 2 m, final error {self.final_err_m:.1f} m, "
            f"RMS {self.rms_err_m:.1f} m, scale {self.scale:.3f}, "
            f"rotation {np.degrees(self.rotation_rad):.1f} deg",
            f"(b) fair, {self.start_stamp_s.size} start points, IMU alone for the horizon:",
        ]
        for h, m, w in zip(self.report_at_s, self.median_err_at_m, self.worst_err_at_m,
                           strict=True):
            lines.append(f"    after {h:4.0f} s: median {m:7.1f} m, worst {w:7.1f} m")
        lines.append(
            f"    time within 2 m: median {self.median_time_within_2m_s:.1f} s, worst "
            f"{self.worst_time_within_2m_s:.1f} s; drift {self.median_drift_pct:.1f} % of "
            "distance (median)"
        )
        return "\n".join(lines)


def _fill(t: np.ndarray, x: np.ndarray, ok: np.ndarray | None = None) -> np.ndarray:
    """NaN samples linearly interpolated (headings must come unwrapped); ``ok`` is
    ``np.isfinite(x)`` if the caller has it."""
    if ok is None:
        ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return x
    return np.interp(t, t[ok], x[ok])


def _interp_gap(t: np.ndarray, tk: np.ndarray, xk: np.ndarray, max_gap: float) -> np.ndarray:
    """``xk`` (at the finite ``tk``, sorted) linearly interpolated to the non-decreasing
    ``t``: NaN outside and within gaps of ``tk`` longer than ``max_gap``."""
    ok = np.isfinite(xk) & np.isfinite(tk)
    tk, xk = tk[ok], xk[ok]
    if tk.size < 2:
        return np.full(t.shape, np.nan)
    if not compiled(_interp_gap_kernel):  # the twin: numpy's interp and searchsorted
        t = np.asarray(t, float)
        out = np.interp(t, tk, xk, left=np.nan, right=np.nan)
        i = np.clip(np.searchsorted(tk, t), 1, tk.shape[0] - 1)
        out[(tk[i] - tk[i - 1]) > max_gap] = np.nan
        return out
    out = np.empty(t.shape[0])  # numpy's memory (see the top)
    _interp_gap_kernel(kernel_array(t, float), tk, xk, float(max_gap), out)
    return out


@kernel(F8_1D, F8_1D, F8_1D, F8, F8_1D, twin=True, nogil=True)
def _interp_gap_kernel(t, tk, xk, max_gap, out):  # pragma: no cover - compiled
    """:func:`_interp_gap` in one walk over the sorted ``t``, interval by interval of ``tk``.

    Bit for bit ``np.interp(t, tk, xk, left=nan, right=nan)`` (its bracket
    ``tk[j] <= x < tk[j + 1]``, ``xk[j]`` where ``x == tk[j]``, its formula and NaN
    fallbacks), with the sample set to NaN where ``tk[i] - tk[i - 1] > max_gap`` for
    ``i = clip(searchsorted(tk, x), 1, m - 1)``. ``t`` must be sorted and finite.
    """
    n = t.shape[0]
    m = tk.shape[0]
    i = 0
    while i < n and t[i] < tk[0]:
        out[i] = np.nan
        i += 1
    f = 0  # first index with the value tk[j] (searchsorted, left, of x == tk[j])
    for j in range(m - 1):
        if j > 0 and tk[j] != tk[j - 1]:
            f = j
        a = tk[j]
        b = tk[j + 1]
        if not b > a:  # repeated stamp: its samples belong to the last repeat
            continue
        g = max(f, 1)
        masked = tk[g] - tk[g - 1] > max_gap
        while i < n and t[i] == a:
            out[i] = np.nan if masked else xk[j]
            i += 1
        if b - a > max_gap:  # inside a gap: searchsorted gives j + 1
            while i < n and t[i] < b:
                out[i] = np.nan
                i += 1
            continue
        y0 = xk[j]
        y1 = xk[j + 1]
        slope = (y1 - y0) / (b - a)
        while i < n and t[i] < b:
            x = t[i]
            val = slope * (x - a) + y0
            if np.isnan(val):
                val = slope * (x - b) + y1
                if np.isnan(val) and y0 == y1:
                    val = y0
            out[i] = val
            i += 1
    f = m - 1
    while f > 0 and tk[f - 1] == tk[m - 1]:
        f -= 1
    g = min(max(f, 1), m - 1)
    masked = tk[g] - tk[g - 1] > max_gap
    while i < n and t[i] == tk[m - 1]:
        out[i] = np.nan if masked else xk[m - 1]
        i += 1
    while i < n:
        out[i] = np.nan
        i += 1


def _first_straight(tg, course, speed, s: DeadReckonSettings):
    """(i0, i1) GPS indices of the first straight, moving segment, or None.

    Windows of ``w`` consecutive usable fixes (``w`` spanning ``straight_min_s`` at the
    median fix rate), all at once with a sliding-window view: the first whose time span
    has no gap and whose course changes by less than ``straight_max_turn_rad``.
    """
    ok = np.isfinite(course) & (speed > s.min_start_speed_mps)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return None
    cu = unwrap(course[idx])
    tk = tg[idx]
    dt = np.diff(tk)
    per = float(np.median(dt)) if dt.size else 1.0
    w = max(int(np.ceil(s.straight_min_s / max(per, 1e-6))), 1) + 1  # fixes per window
    if idx.size < w:
        return None
    win = np.lib.stride_tricks.sliding_window_view(cu, w)
    gaps = np.lib.stride_tricks.sliding_window_view(dt, w - 1).max(axis=1)
    good = (np.ptp(win, axis=1) < s.straight_max_turn_rad) & (gaps <= s.max_gap_s)
    hit = np.flatnonzero(good)
    if hit.size == 0:
        return None
    i = int(hit[0])
    return idx[i], idx[i + w - 1]


def _path_length(e: np.ndarray, n: np.ndarray) -> float:
    ok = np.isfinite(e) & np.isfinite(n)
    if ok.sum() < 2:
        return float("nan")
    return float(np.sum(np.hypot(np.diff(e[ok]), np.diff(n[ok]))))


@kernel(F8_1D, F8_1D, F8_1D, F8, F8, F8, F8, F8, B1, F8_1D, F8_1D, F8_1D, I8, F8, F8_1D, F8_1D, F8_1D, twin=True, nogil=True)
def _lab_kernel(t, e_dr, n_dr, e_r0, n_r0, cr, sr, scale, apply_scale, e_i, n_i, sp_i, i0,
                threshold, e_a, n_a, err):  # pragma: no cover - compiled
    """(a) after the track, in one pass.

    Into ``e_a``/``n_a`` (may be ``e_dr``/``n_dr`` themselves): the track relative to
    sample ``i0``, rotated by (``cr``, ``sr``), times ``scale`` if ``apply_scale``, moved
    to the GPS position at ``i0``; into ``err``: its distance to GPS. Returns (t_move,
    t_out, sum, count): the first time GPS speed exceeds 0.5 m/s (else ``t[i0]``), the
    first time at or after it the distance exceeds ``threshold`` (NaN if never), the sum
    of squared distances where GPS is (NaN ones left out, as ``np.nanmean``) and their
    count. Element for element the array expressions it replaced (distance:
    sqrt(x^2 + y^2), ~1 ulp from hypot; the sum sequential, not pairwise)."""
    n = t.shape[0]
    t_move = t[i0]
    for j in range(n):
        if sp_i[j] > 0.5:
            t_move = t[j]
            break
    e_off = e_i[i0]
    n_off = n_i[i0]
    t_out = np.nan
    sum_sq = 0.0
    cnt = 0
    for j in range(n):
        de = e_dr[j] - e_r0
        dn = n_dr[j] - n_r0
        ea = de * cr + dn * sr
        na = -de * sr + dn * cr
        if apply_scale:
            ea = ea * scale
            na = na * scale
        ea = ea + e_off
        na = na + n_off
        dx = ea - e_i[j]
        dy = na - n_i[j]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        e_a[j] = ea
        n_a[j] = na
        err[j] = r
    for j in range(n):  # separate short loops: faster than branches in the one above
        if err[j] > threshold and t[j] >= t_move:
            t_out = t[j]
            break
    for j in range(n):
        if np.isfinite(e_i[j]):
            r = err[j]
            q = r * r
            if not np.isnan(q):
                sum_sq += q
                cnt += 1
    return t_move, t_out, sum_sq, cnt


def _lab_twin(t, e_dr, n_dr, e_r0, n_r0, cr, sr, scale, apply_scale, e_i, n_i, sp_i, i0,
              threshold, e_a, n_a, err):
    """:func:`_lab_kernel` in numpy, bit for bit: the same expressions element for element,
    the sum of squares sequential (the last of a cumsum, not numpy's pairwise sum)."""
    moving = np.flatnonzero(sp_i > 0.5)
    t_move = t[moving[0]] if moving.size else t[i0]
    de, dn = e_dr - e_r0, n_dr - n_r0
    ea, na = de * cr + dn * sr, -de * sr + dn * cr
    if apply_scale:
        ea, na = ea * scale, na * scale
    ea, na = ea + e_i[i0], na + n_i[i0]
    dx, dy = ea - e_i, na - n_i
    e_a[:], n_a[:] = ea, na
    err[:] = np.sqrt(dx * dx + dy * dy)
    out = np.flatnonzero((err > threshold) & (t >= t_move))
    t_out = t[out[0]] if out.size else np.nan
    q = err * err
    q = q[np.isfinite(e_i) & ~np.isnan(q)]
    return t_move, t_out, (float(np.cumsum(q)[-1]) if q.size else 0.0), int(q.size)


def compare_with_gps(
    stamp_s: np.ndarray,
    v_forward_mps: np.ndarray,
    heading_rad: np.ndarray,
    gps: GpsData,
    *,
    acc_forward_mps2: np.ndarray | None = None,
    stationary: np.ndarray | None = None,
    yaw_rate_rps: np.ndarray | None = None,
    lever_arm_m: float = float("nan"),
    gps_lag_s: float = 0.0,
    settings: DeadReckonSettings | None = None,
) -> DeadReckoningResult:
    """Dead reckoning vs GPS: the lab's aligned comparison and a fair multi-start one.

    ``v_forward_mps`` (N,) is the adjusted forward speed (used for (a));
    ``acc_forward_mps2`` (N,) the forward acceleration with gravity leak removed but the
    bias not (used for (b); without it (b) differentiates ``v_forward_mps``, which is only
    fair if that velocity was not fitted to the future). ``heading_rad`` (N,) true, clockwise
    from north. ``stationary`` (N,) stops detected from the IMU alone (zero-velocity
    updates in (b)); ``yaw_rate_rps`` with ``lever_arm_m`` adds the lateral velocity
    ``w x_c`` of an IMU ahead of the rotation centre. ``gps_lag_s`` is subtracted from
    the GPS stamps (use :attr:`imunav.velocity.VelocityResult.gps_lag_s`).
    """
    s = settings or DeadReckonSettings()
    t = kernel_array(stamp_s, float)  # the kernels take contiguous arrays
    v = np.asarray(v_forward_mps, float)
    psi = np.asarray(heading_rad, float)
    nn = t.shape[0]
    if v.shape != (nn,) or psi.shape != (nn,):
        raise ValueError("stamp_s, v_forward_mps and heading_rad must have one length")
    if nn < 10:
        raise InsufficientDataError(f"dead reckoning needs at least 10 IMU samples, got {nn}")
    if not np.all(t[1:] >= t[:-1]):
        raise ValueError("stamp_s must be finite and non-decreasing (sort the IMU samples "
                         "by time)")
    if gps is None or len(gps) < 2:
        raise InsufficientDataError(
            "comparing dead reckoning with GPS needs a GPS stream with at least 2 fixes; "
            "pass the GPS file too"
        )
    notes: list[str] = []
    filled = []
    for name, arr in (("heading", psi), ("velocity", v)):
        ok = np.isfinite(arr)
        n_ok = int(np.count_nonzero(ok))
        if n_ok < nn:
            if n_ok == 0:
                raise InsufficientDataError(f"dead reckoning: the {name} is NaN everywhere")
            notes.append(f"{nn - n_ok} samples without {name} were interpolated")
        filled.append(_fill(t, arr, ok))
    psi, v = filled
    if acc_forward_mps2 is not None:
        acc_forward_mps2 = _fill(t, np.asarray(acc_forward_mps2, float))
    # the track is compared in UTM metres: turn the true heading into grid heading
    conv = grid_convergence_rad(gps)
    psi = psi - conv
    if gps_lag_s:
        gps = replace(gps, stamp_s=np.asarray(gps.stamp_s, float) - gps_lag_s)
    tg = np.asarray(gps.stamp_s, float)
    ge, gn = np.asarray(gps.utm_e_m, float), np.asarray(gps.utm_n_m, float)
    gv = gps_velocity(gps, max_gap_s=s.max_gap_s)
    course = np.asarray(gps.course_rad, float)
    if np.isfinite(course).mean() < 0.5:
        course = gv.course_rad
    course = course - conv  # true -> grid, like the heading
    speed_g = gps_speed_at(tg, gps, max_gap_s=s.max_gap_s)
    e_i = _interp_gap(t, tg, ge, s.max_gap_s)
    n_i = _interp_gap(t, tg, gn, s.max_gap_s)
    have = np.isfinite(e_i)
    if have.sum() < 2:
        raise InsufficientDataError(
            "the GPS fixes do not overlap the IMU recording in time; check the clocks "
            "(imunav info shows both streams)"
        )
    lateral = None
    if yaw_rate_rps is not None and np.isfinite(lever_arm_m):
        lateral = np.asarray(yaw_rate_rps, float) * lever_arm_m

    # ---------------- (a) the lab's comparison
    i0 = int(np.argmax(have))  # the first and the last sample with GPS
    last = nn - 1 - int(np.argmax(have[::-1]))
    e_dr, n_dr, sin_psi, cos_psi = _track(t, v, psi, lateral)  # sin/cos for (b) too
    # the track relative to its first GPS sample, e_dr - e_dr[i0], is formed where used
    e_r0, n_r0 = e_dr[i0], n_dr[i0]
    rot = 0.0
    seg = _first_straight(tg, course, speed_g, s)
    if seg is None:
        notes.append("(a) no straight moving GPS segment found: heading not aligned")
    else:
        ta, tb = tg[seg[0]], tg[seg[1]]
        ia, ib = np.searchsorted(t, [ta, tb])
        ia, ib = min(ia, nn - 1), min(ib, nn - 1)  # a GPS that goes on after the IMU
        d_gps = np.arctan2(gv.vel_e[seg[0] : seg[1] + 1], gv.vel_n[seg[0] : seg[1] + 1])
        c_gps = np.arctan2(np.nanmean(np.sin(d_gps)), np.nanmean(np.cos(d_gps)))
        de_ab = (e_dr[ib] - e_r0) - (e_dr[ia] - e_r0)
        dn_ab = (n_dr[ib] - n_r0) - (n_dr[ia] - n_r0)
        c_dr = np.arctan2(de_ab, dn_ab)
        if np.hypot(de_ab, dn_ab) > 1.0:
            rot = float(wrap_rad(c_gps - c_dr))
    # rotate clockwise by rot (heading + rot): east' = e cos + n sin, north' = -e sin + n cos
    cr, sr = float(np.cos(rot)), float(np.sin(rot))
    # path lengths sampled every scale_step_s, so that GPS noise does not lengthen the path
    ts = np.arange(t[i0], t[last], s.scale_step_s)
    len_gps = _path_length(np.interp(ts, t, e_i), np.interp(ts, t, n_i))
    # the rotated track at ts: np.interp on the samples around each ts only (the same
    # bracketing samples, so the same numbers as on the whole rotated track)
    nb = np.searchsorted(t, ts, side="right") - 1
    nb = np.unique(np.clip(np.concatenate([nb, nb + 1]), 0, nn - 1))
    e_nb, n_nb = e_dr[nb] - e_r0, n_dr[nb] - n_r0
    len_dr = _path_length(np.interp(ts, t[nb], e_nb * cr + n_nb * sr),
                          np.interp(ts, t[nb], -e_nb * sr + n_nb * cr))
    scale = len_gps / len_dr if len_dr > 0 else float("nan")
    sp_i = _interp_gap(t, tg, speed_g, s.max_gap_s)
    # the aligned track overwrites the raw one (read before written, element by element)
    e_a, n_a, err = e_dr, n_dr, np.empty(nn)
    t_move, t_out, sum_sq, cnt = (_lab_kernel if compiled(_lab_kernel) else _lab_twin)(
        t, e_dr, n_dr, e_r0, n_r0, cr, sr, float(scale),
        bool(s.lab_apply_scale and np.isfinite(scale)), e_i, n_i, sp_i, i0, float(s.threshold_m),
        e_a, n_a, err,
    )
    if t_out != t_out:  # never left the threshold
        t_out = t[last]
    time_within = float(t_out - t_move)
    final_err = float(err[last])
    rms_err = float(np.sqrt(sum_sq / cnt)) if cnt else float("nan")

    # ---------------- (b) the fair multi-start comparison
    fair = _fair(t, v, psi, acc_forward_mps2, stationary, lateral, tg, course,
                 speed_g, e_i, n_i, sp_i, s, notes, sin_psi=sin_psi, cos_psi=cos_psi)
    return DeadReckoningResult(
        stamp_s=t, e_m=e_a, n_m=n_a, gps_e_m=e_i, gps_n_m=n_i, err_m=err,
        time_within_2m_s=time_within, rotation_rad=rot, scale=float(scale),
        final_err_m=final_err, rms_err_m=rms_err, lever_arm_m=float(lever_arm_m),
        warnings=tuple(notes), **fair,
    )


def _causal_bias(t, acc, still, tg, speed_g, starts_t, s: DeadReckonSettings) -> np.ndarray:
    """Accelerometer bias at each start time from data before it only, m/s^2.

    (Taking the start speed from the fitted line too, instead of the GPS fix, was tried:
    worse on the Ruggles drive, the grade changes within the window bend the line.)
    """
    nst = starts_t.size
    b = np.zeros(nst)
    if s.bias_source == "none":
        return b
    if s.bias_source == "stop":
        if still is None or not np.any(still):
            return b
        from .stationary import stationary_periods

        a0, a1 = stationary_periods(still)
        c = np.concatenate([[0.0], np.cumsum(acc)])
        means = (c[a1] - c[a0]) / (a1 - a0)
        k = np.searchsorted(t[a1 - 1], starts_t, side="right") - 1
        b[k >= 0] = means[k[k >= 0]]
        return b
    # gps_window: residual r = integral(acc) - v_gps over [t0 - W, t0]; its slope is the bias
    big = _cumtrapz(t, acc)
    ok = np.isfinite(speed_g) & (tg >= t[0]) & (tg <= t[-1])
    tk = tg[ok]
    rk = np.interp(tk, t, big) - speed_g[ok]
    if tk.size < 3:
        return b
    tr = tk - t[0]
    # windowed linear regression from cumulative sums (no loop over start points)
    c1 = np.concatenate([[0.0], np.cumsum(np.ones_like(tr))])
    cx = np.concatenate([[0.0], np.cumsum(tr)])
    cy = np.concatenate([[0.0], np.cumsum(rk)])
    cxx = np.concatenate([[0.0], np.cumsum(tr * tr)])
    cxy = np.concatenate([[0.0], np.cumsum(tr * rk)])
    lo = np.searchsorted(tk, starts_t - s.bias_window_s, side="left")
    hi = np.searchsorted(tk, starts_t, side="right")
    cnt = c1[hi] - c1[lo]
    sx, sy = cx[hi] - cx[lo], cy[hi] - cy[lo]
    sxx, sxy = cxx[hi] - cxx[lo], cxy[hi] - cxy[lo]
    den = cnt * sxx - sx * sx
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (cnt * sxy - sx * sy) / den
    good = (cnt >= 5) & (den > 1e-9 * np.maximum(cnt * sxx, 1.0))
    b[good] = slope[good]
    return b


def _cumtrapz(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``scipy.integrate.cumulative_trapezoid(y, t, initial=0)``, bit for bit."""
    if not compiled(_cumtrapz_kernel):  # the twin: scipy itself
        return cumulative_trapezoid(np.asarray(y, float), np.asarray(t, float), initial=0)
    out = np.empty(t.shape[0])  # numpy's memory (see the top)
    _cumtrapz_kernel(kernel_array(t, float), kernel_array(y, float), out)
    return out


@kernel(F8_1D, F8_1D, F8_1D, twin=True, nogil=True)
def _cumtrapz_kernel(t, y, out):  # pragma: no cover - compiled
    """Into ``out``: ``cumulative_trapezoid(y, t, initial=0)`` in one pass, bit for bit
    scipy's ``cumsum(d * (y[1:] + y[:-1]) / 2.0)``."""
    n = t.shape[0]
    c = 0.0
    if n:
        out[0] = 0.0
    for i in range(1, n):
        c += (t[i] - t[i - 1]) * (y[i] + y[i - 1]) / 2.0
        out[i] = c


def _nan_median_p90(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(np.nanmedian(x, axis=0), np.nanpercentile(x, 90, axis=0))`` of an (S, C)
    array, bit for bit (numpy's middle-pair mean and its 'linear' interpolation with the
    same lerp), from one sort per column: 10x faster than numpy's per-column NaN path."""
    srt = np.sort(x.T, axis=1)  # (C, S), NaN last
    cnt = x.shape[0] - np.count_nonzero(np.isnan(srt), axis=1)
    med = np.full(srt.shape[0], np.nan)
    p90 = np.full(srt.shape[0], np.nan)
    ok = cnt > 0
    rows = np.flatnonzero(ok)
    c = cnt[ok]
    med[ok] = (srt[rows, (c - 1) // 2] + srt[rows, c // 2]) / 2
    virt = (c - 1) * 0.9
    prev = np.floor(virt)
    gamma = virt - prev
    ip = prev.astype(np.int64)
    a = srt[rows, ip]
    b = srt[rows, np.minimum(ip + 1, c - 1)]
    diff = b - a
    res = a + diff * gamma
    upper = gamma >= 0.5
    res[upper] = (b - diff * (1 - gamma))[upper]
    p90[ok] = res
    return med, p90


def _fair(t, v, psi, acc, still, lateral, tg, course, speed_g, e_i, n_i, sp_i,
          s: DeadReckonSettings, notes: list[str], *,
          sin_psi: np.ndarray | None = None, cos_psi: np.ndarray | None = None) -> dict:
    """(b): start points, their initial state from GPS, and one compiled pass per start.

    ``sin_psi``/``cos_psi`` may be passed when the caller has them (the lab track needs
    them too). The per-start navigation and its error statistics are
    :func:`_fair_kernel`; the array version it replaced is the oracle in
    ``tests/test_deadreckon_fair.py``.
    """
    nn = t.shape[0]
    dt_med = _median(np.diff(t))
    if acc is None:
        acc = np.gradient(v, t)
        notes.append(
            "(b) no forward acceleration given: it was taken from the derivative of the "
            "adjusted velocity, which may have been fitted to GPS after the start points"
        )
    acc = kernel_array(acc, float)
    still_b = np.zeros(nn, bool) if still is None else kernel_array(still, bool)
    # start points: every start_every_s while moving, with GPS at the start
    cand = np.arange(t[0], t[-1] - s.horizon_s * 0.25, s.start_every_s)
    ci = np.clip(np.searchsorted(t, cand), 0, nn - 1)
    okc = (sp_i[ci] > s.min_start_speed_mps) & np.isfinite(e_i[ci])
    si = np.unique(ci[okc])
    report = np.asarray(s.report_at_s, float)
    curve_t = np.arange(0.0, s.horizon_s + 1e-9, s.curve_step_s)
    empty = dict(
        start_stamp_s=np.zeros(0), report_at_s=report, err_at_m=np.zeros((0, report.size)),
        median_err_at_m=np.full(report.size, np.nan), worst_err_at_m=np.full(report.size, np.nan),
        time_to_threshold_s=np.zeros(0), censored=np.zeros(0, bool),
        median_time_within_2m_s=float("nan"), worst_time_within_2m_s=float("nan"),
        drift_pct=np.zeros(0), median_drift_pct=float("nan"), curve_t_s=curve_t,
        curve_median_m=np.full(curve_t.size, np.nan), curve_p90_m=np.full(curve_t.size, np.nan),
    )
    if si.size == 0:
        notes.append("(b) no start point while moving with GPS: no fair comparison")
        return empty
    t0s = t[si]
    bias = _causal_bias(t, acc, still_b, tg, speed_g, t0s, s)
    v0_all = np.interp(t0s, t, sp_i)
    # heading offset from the GPS course just before each start (circular mean)
    offs = np.zeros(si.size)
    if s.align_heading_at_start:
        okg = np.isfinite(course) & (speed_g > s.min_start_speed_mps)
        tgc, cg = tg[okg], course[okg]
        psi_g = np.interp(tgc, t, unwrap(psi))
        dz = np.exp(1j * (cg - psi_g))
        cz = np.concatenate([[0.0], np.cumsum(dz)])
        lo = np.searchsorted(tgc, t0s - s.heading_window_s, side="left")
        hi = np.searchsorted(tgc, t0s + 0.5, side="right")
        has = hi > lo
        offs[has] = np.angle(cz[hi[has]] - cz[lo[has]])
    # enough samples for the horizon even where the rate jitters; masked by time
    nh = int(np.ceil(1.2 * s.horizon_s / dt_med)) + 3
    if sin_psi is None or cos_psi is None:
        sin_psi, cos_psi = np.sin(psi), np.cos(psi)
    times = np.concatenate([report, curve_t])
    vals = np.empty((si.size, times.size))
    ttt = np.empty(si.size)
    any_ex = np.empty(si.size, np.bool_)
    drift = np.empty(si.size)
    (_fair_kernel if compiled(_fair_kernel) else _fair_twin)(
        t, acc, still_b, kernel_array(sin_psi, float),
        kernel_array(cos_psi, float),
        np.zeros(0) if lateral is None else kernel_array(lateral, float),
        e_i, n_i, si.astype(np.int64), bias, v0_all, np.cos(offs), np.sin(offs), nh,
        s.horizon_s + 1.5 * dt_med, s.zupt_max_speed_mps, s.clamp_nonnegative,
        s.threshold_m, times, vals, ttt, any_ex, drift, np.empty(t.shape[0]),
    )
    err_at = vals[:, : report.size]
    curve_median, curve_p90 = _nan_median_p90(vals[:, report.size :])
    import warnings as _w

    with _w.catch_warnings():
        _w.simplefilter("ignore", RuntimeWarning)  # all-NaN columns at long horizons
        return dict(
            start_stamp_s=t0s, report_at_s=report, err_at_m=err_at,
            median_err_at_m=np.nanmedian(err_at, axis=0),
            worst_err_at_m=np.nanmax(err_at, axis=0),
            time_to_threshold_s=ttt, censored=~any_ex,
            median_time_within_2m_s=float(np.median(ttt)),
            worst_time_within_2m_s=float(np.min(ttt)),
            drift_pct=drift, median_drift_pct=float(np.nanmedian(drift)),
            curve_t_s=curve_t, curve_median_m=curve_median, curve_p90_m=curve_p90,
        )


@kernel(F8_1D, F8_1D, B1_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, F8, F8, B1, F8, F8_1D, F8_2D, F8_1D, B1_1D, F8_1D, F8_1D, twin=True, nogil=True)
def _fair_kernel(t, acc, still, sin_psi, cos_psi, lateral, e_i, n_i, si, bias, v0, off_c,
                 off_s, nh, horizon_lim, zupt_max, clamp, threshold, times, vals, ttt,
                 any_ex, drift, dist_buf):  # pragma: no cover - compiled
    """(b) for every start point ``si[i]``, one pass over the samples up to the horizon.

    The IMU alone from the GPS state at the start: the trapezoid integral of the forward
    acceleration minus ``bias[i]`` from ``v0[i]``; a run of ``still`` samples restarts it
    from zero if the IMU speed (from the start, without restarts) is below ``zupt_max``
    where the run begins; clamped to >= 0 if ``clamp``; rotated by the heading plus the
    start's offset (``off_c``/``off_s`` its cosine/sine, so that sin/cos of the heading are
    taken once for the drive); plus ``lateral`` to the right if given (size N, else 0);
    the trapezoid to position from the GPS start; the distance to GPS. The error is
    masked beyond ``horizon_lim`` s (the loop stops there, found by bisection: stamps are
    non-decreasing)
    and beyond ``nh`` samples. Out, per start: ``vals[i, k]`` the error at the first
    sample at or after ``t0 + times[k]`` (``np.searchsorted``), ``ttt[i]`` the time until
    it first exceeds ``threshold`` (else the last time with an error), ``any_ex[i]``
    whether it did, ``drift[i]`` the last error / GPS distance travelled, percent.
    Same operations in the same order as the array version (the test oracle), except
    sin/cos(psi + offset) by the angle-sum formula and distances by sqrt(x^2 + y^2)
    instead of hypot (each ~1 ulp).
    """
    nn = t.shape[0]
    has_lat = lateral.shape[0] == nn
    # GPS distance travelled, cumulative, for the drift per distance
    dist = dist_buf
    dist[0] = 0.0
    acc_d = 0.0
    for k in range(1, nn):
        dx = e_i[k] - e_i[k - 1]
        dy = n_i[k] - n_i[k - 1]
        h = math.sqrt(dx * dx + dy * dy)
        if np.isfinite(h):
            acc_d += h
        dist[k] = acc_d
    buf = np.empty(nh)  # squared errors of the current start point
    nt = times.shape[0]
    thr2_lo = threshold * threshold * (1.0 - 1e-9) if threshold > 0.0 else -1.0
    for i in range(si.shape[0]):
        s0 = si[i]
        b = bias[i]
        v0i = v0[i]
        co = off_c[i]
        so = off_s[i]
        t0 = t[s0]
        e0 = e_i[s0]
        n0 = n_i[s0]
        jmax = min(nh, nn - s0)
        vraw = 0.0
        a_prev = 0.0
        t_prev = t0
        ve_prev = 0.0
        vn_prev = 0.0
        de = 0.0
        dn = 0.0
        prev_st = False
        run_ok = False
        exceeded = False
        t_ex = 0.0
        lastj = -1
        jend = 0
        # the last sample within the horizon: tau <= horizon_lim (sorted stamps)
        lo = 0
        hi = jmax
        while lo < hi:
            mid = (lo + hi) >> 1
            if t[s0 + mid] - t0 > horizon_lim:
                hi = mid
            else:
                lo = mid + 1
        jend = lo
        if jend > 0:  # the start sample: speed v0, no stop, nothing integrated yet
            a_prev = acc[s0] - b
            vel = 0.0 + v0i
            if clamp and vel < 0.0:
                vel = 0.0
            sp = sin_psi[s0]
            cp = cos_psi[s0]
            sh = sp * co + cp * so
            ch = cp * co - sp * so
            ve_prev = vel * sh
            vn_prev = vel * ch
            if has_lat:
                la = lateral[s0]
                ve_prev = ve_prev + la * ch
                vn_prev = vn_prev - la * sh
            ex = e0 + de - e_i[s0]
            ey = n0 + dn - n_i[s0]
            buf[0] = ex * ex + ey * ey
        base = -v0i  # vraw - base: from v0 (vraw + v0 exactly), after a stop from it
        for j in range(1, jend):
            k = s0 + j
            tk = t[k]
            ak = acc[k] - b
            dt = tk - t_prev
            vraw += 0.5 * (ak + a_prev) * dt
            stk = still[k]
            if stk:
                if not prev_st:  # a run of stop samples begins
                    run_ok = abs(vraw + v0i) < zupt_max
                if run_ok:  # zero-velocity update: restart from zero after it
                    base = vraw
                    vel = 0.0
                else:
                    vel = vraw - base
            else:
                vel = vraw - base
            prev_st = stk
            if clamp and vel < 0.0:
                vel = 0.0
            sp = sin_psi[k]
            cp = cos_psi[k]
            sh = sp * co + cp * so
            ch = cp * co - sp * so
            ve = vel * sh
            vn = vel * ch
            if has_lat:
                la = lateral[k]
                ve = ve + la * ch
                vn = vn - la * sh
            de += 0.5 * (ve + ve_prev) * dt
            dn += 0.5 * (vn + vn_prev) * dt
            ex = e0 + de - e_i[k]
            ey = n0 + dn - n_i[k]
            buf[j] = ex * ex + ey * ey
            a_prev = ak
            t_prev = tk
            ve_prev = ve
            vn_prev = vn
        # the first error above the threshold: sqrt(q) > threshold, tested on q first
        # (sqrt is correctly rounded and monotonic, so the margin only skips sure
        # negatives); NaN never counts. In a second loop: 20% faster than in the first.
        for j in range(jend):
            q = buf[j]
            if q > thr2_lo and math.sqrt(q) > threshold:
                exceeded = True
                t_ex = t[s0 + j] - t0
                break
        for j in range(jend - 1, -1, -1):
            if np.isfinite(buf[j]):
                lastj = j
                break
        # the last time with an error (the stamps are sorted: the largest such tau)
        valid_len = t[s0 + lastj] - t0 if lastj >= 0 else -np.inf
        ttt[i] = t_ex if exceeded else valid_len
        any_ex[i] = exceeded
        if lastj >= 0:
            travelled = dist[min(s0 + lastj, nn - 1)] - dist[s0]
            drift[i] = (100.0 * math.sqrt(buf[lastj]) / travelled if travelled >= 1.0
                        else np.nan)
        else:
            drift[i] = np.nan
        # the error at the first sample at or after t0 + times[m] (np.searchsorted, left)
        for m in range(nt):
            x = t0 + times[m]
            out = np.nan
            if x <= t0:
                if (s0 == 0 or t[s0 - 1] < x) and jend > 0:
                    out = math.sqrt(buf[0])
            elif jend > 1 and t[s0 + jend - 1] >= x:
                lo = s0 + 1
                hi = s0 + jend - 1
                while lo < hi:
                    mid = (lo + hi) >> 1
                    if t[mid] < x:
                        lo = mid + 1
                    else:
                        hi = mid
                out = math.sqrt(buf[lo - s0])
            vals[i, m] = out


def _fair_twin(t, acc, still, sin_psi, cos_psi, lateral, e_i, n_i, si, bias, v0, off_c,
               off_s, nh, horizon_lim, zupt_max, clamp, threshold, times, vals, ttt,
               any_ex, drift, dist_buf) -> None:
    """:func:`_fair_kernel`, a first run's twin while it is not compiled: the same steps,
    with the state of up to :data:`_FAIR_TWIN_STARTS` start points in arrays (one numpy
    operation per step of the horizon for all of them; the IEEE operations of each start
    in the kernel's order, compiled without fast-math: the same bits). The demo's 40
    starts over a 60 s horizon: about 0.1 CPU s, where compiling the kernel cost the run
    1 s. A start's steps past its own last sample (``jend``) compute values never read
    (its index clipped)."""
    nn = t.shape[0]
    dist = dist_buf
    dist[0] = 0.0
    with np.errstate(all="ignore"):
        dx = e_i[1:] - e_i[:-1]
        dy = n_i[1:] - n_i[:-1]
        h = np.sqrt(dx * dx + dy * dy)
        dist[1:] = np.cumsum(np.where(np.isfinite(h), h, 0.0))  # sequential, as the loop
    tl = t.tolist()
    s0 = si.astype(np.int64)
    jend = np.zeros(s0.shape[0], np.int64)
    for i in range(s0.shape[0]):  # the kernel's bisection: the last sample in the horizon
        s, lo, hi = int(s0[i]), 0, min(nh, nn - int(s0[i]))
        while lo < hi:
            mid = (lo + hi) >> 1
            if tl[s + mid] - tl[s] > horizon_lim:
                hi = mid
            else:
                lo = mid + 1
        jend[i] = lo
    for c in range(0, s0.shape[0], _FAIR_TWIN_STARTS):
        sel = slice(c, c + _FAIR_TWIN_STARTS)
        buf = _fair_twin_errors(t, acc, still, sin_psi, cos_psi, lateral, e_i, n_i,
                                s0[sel], bias[sel], v0[sel], off_c[sel], off_s[sel],
                                int(jend[sel].max()), zupt_max, clamp)
        _fair_twin_stats(tl, dist, buf, s0[sel], jend[sel], threshold, times.tolist(),
                         vals[sel], ttt[sel], any_ex[sel], drift[sel])


_FAIR_TWIN_STARTS = 64
"""Start points :func:`_fair_twin` steps together: their squared errors are (starts,
horizon samples), 1.5 MB for 64 starts over 60 s at 40 Hz."""


def _east_north(vel, k, sin_psi, cos_psi, off_c, off_s, lateral):
    """(east, north) velocity of the forward speeds ``vel`` at samples ``k``: along the
    heading turned by the mounting offset (``off_c``, ``off_s``: its cosine and sine),
    plus the lateral velocity across it where ``lateral`` is given."""
    sp = sin_psi[k]
    cp = cos_psi[k]
    sh = sp * off_c + cp * off_s
    ch = cp * off_c - sp * off_s
    ve = vel * sh
    vn = vel * ch
    if lateral is not None:
        la = lateral[k]
        ve = ve + la * ch
        vn = vn - la * sh
    return ve, vn


def _fair_twin_errors(t, acc, still, sin_psi, cos_psi, lateral, e_i, n_i, s0, bias, v0,
                      off_c, off_s, width, zupt_max, clamp) -> np.ndarray:
    """(starts, max(width, 1)): the squared error to GPS of each start point's navigation,
    sample ``j`` after its start (the kernel's ``buf``, every start at once)."""
    nn = t.shape[0]
    has_lat = lateral.shape[0] == nn
    ns = s0.shape[0]
    buf = np.empty((ns, max(width, 1)))
    with np.errstate(all="ignore"):
        a_prev = acc[s0] - bias  # the start sample: speed v0, nothing integrated yet
        vel = 0.0 + v0
        if clamp:
            vel = np.where(vel < 0.0, 0.0, vel)
        ve_prev, vn_prev = _east_north(vel, s0, sin_psi, cos_psi, off_c, off_s,
                                       lateral if has_lat else None)
        e0 = e_i[s0]
        n0 = n_i[s0]
        de = np.zeros(ns)
        dn = np.zeros(ns)
        ex = e0 + de - e_i[s0]
        ey = n0 + dn - n_i[s0]
        buf[:, 0] = ex * ex + ey * ey
        t_prev = t[s0]
        vraw = np.zeros(ns)
        base = -v0
        prev_st = np.zeros(ns, np.bool_)
        run_ok = np.zeros(ns, np.bool_)
        for j in range(1, width):
            k = np.minimum(s0 + j, nn - 1)
            tk = t[k]
            ak = acc[k] - bias
            dt = tk - t_prev
            vraw = vraw + 0.5 * (ak + a_prev) * dt
            stk = still[k]
            run_ok = np.where(stk & ~prev_st, np.abs(vraw + v0) < zupt_max, run_ok)
            zupt = stk & run_ok  # zero-velocity update: restart from zero after it
            base = np.where(zupt, vraw, base)
            vel = np.where(zupt, 0.0, vraw - base)
            prev_st = stk
            if clamp:
                vel = np.where(vel < 0.0, 0.0, vel)
            ve, vn = _east_north(vel, k, sin_psi, cos_psi, off_c, off_s,
                                 lateral if has_lat else None)
            de = de + 0.5 * (ve + ve_prev) * dt
            dn = dn + 0.5 * (vn + vn_prev) * dt
            ex = e0 + de - e_i[k]
            ey = n0 + dn - n_i[k]
            buf[:, j] = ex * ex + ey * ey
            a_prev = ak
            t_prev = tk
            ve_prev = ve
            vn_prev = vn
    return buf


def _fair_twin_stats(tl, dist, buf, s0, jend, threshold, tm, vals, ttt, any_ex,
                     drift) -> None:
    """The kernel's per-start results from the squared errors ``buf`` (``tl``: the stamps
    as a list): time to the threshold, drift per distance, the errors at ``tm``."""
    nn = len(tl)
    thr2_lo = threshold * threshold * (1.0 - 1e-9) if threshold > 0.0 else -1.0
    for i in range(s0.shape[0]):
        s, je, t0i = int(s0[i]), int(jend[i]), tl[int(s0[i])]
        b = buf[i, :je]
        with np.errstate(all="ignore"):
            over = np.flatnonzero((b > thr2_lo) & (np.sqrt(b) > threshold))
        fin = np.flatnonzero(np.isfinite(b))
        lastj = int(fin[-1]) if fin.size else -1
        valid_len = tl[s + lastj] - t0i if lastj >= 0 else -np.inf
        ttt[i] = tl[s + int(over[0])] - t0i if over.size else valid_len
        any_ex[i] = over.size > 0
        if lastj >= 0:
            travelled = dist[min(s + lastj, nn - 1)] - dist[s]
            drift[i] = (100.0 * math.sqrt(b[lastj]) / travelled if travelled >= 1.0
                        else np.nan)
        else:
            drift[i] = np.nan
        for m in range(len(tm)):  # at the first sample at or after t0 + times[m]
            x = t0i + tm[m]
            out = np.nan
            if x <= t0i:
                if (s == 0 or tl[s - 1] < x) and je > 0:
                    out = math.sqrt(b[0])
            elif je > 1 and tl[s + je - 1] >= x:
                lo, hi = s + 1, s + je - 1
                while lo < hi:
                    mid = (lo + hi) >> 1
                    if tl[mid] < x:
                        lo = mid + 1
                    else:
                        hi = mid
                out = math.sqrt(b[lo - s])
            vals[i, m] = out
