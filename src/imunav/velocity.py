"""Forward velocity from the accelerometer, made to agree with GPS; the lab's dynamics check.

The forward specific force of a car-mounted IMU (FRD, x forward) is

    acc_x = X'' + g sin(pitch) - w^2 x_c + bias

(``X''`` the forward acceleration, the gravity leak on a slope, the centripetal term of
an IMU mounted ``x_c`` ahead of the rotation centre, and the sensor bias). Integrated
naively it drifts to tens of m/s within minutes. :func:`forward_velocity` removes the
gravity leak with the pitch (the unit's own pitch, or an accelerometer/gyro complementary
pitch), then the bias with one of three methods:

``"lab"``
    the mean of each stationary period subtracted from the moving segment that follows it
    (what the lab handout asks for);
``"interp"``
    the bias interpolated linearly in time between stationary periods, and each moving
    segment between two stops closed so that the velocity is zero at both ends (a
    zero-velocity update spread over the segment);
``"gps_ls"``
    a piecewise-constant bias (knots every ``gps_segment_s``), optionally a scale factor,
    fitted by linear least squares to the GPS speed and to zero at detected stops, with a
    small penalty on bias jumps so that gaps in GPS are bridged.

``"auto"`` picks ``gps_ls`` when there is GPS and ``interp`` otherwise. GPS stamps that
lag the IMU clock are detected and corrected (the shared
:func:`imunav.gpsvel.estimate_gps_latency`, also used for the heading). Scores against
GPS speed are reported; for ``gps_ls`` they are in-sample (the GPS was used): on the
Ruggles drive 0.38 m/s in-sample, about 1.0 m/s on GPS fixes held out in blocks.

:func:`dynamics_check` is the lab's check of the lateral acceleration against yaw rate
times speed, with the IMU's lever arm fitted; :func:`forward_velocity_with_lever_arm`
iterates the two. See ``docs/velocity.md`` for the equations and measured numbers.

Everything is vectorised over whole arrays (cumulative sums, ``cumulative_trapezoid``,
``np.interp``, sparse least squares).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, sosfiltfilt

from ._memo import RecordMemo
from ._stats import median as _median
from .errors import InsufficientDataError
from .gpsvel import estimate_gps_latency, latency_from_speed
from .model import GpsData, ImuData
from .stationary import StationarySettings, detect_stationary, gps_speed_at, stationary_periods
from .units import STANDARD_GRAVITY

__all__ = [
    "moving_mean_speed_mps",
    "VelocitySettings",
    "VelocityResult",
    "VelocityScore",
    "DynamicsSettings",
    "DynamicsResult",
    "forward_velocity",
    "forward_acceleration",
    "pitch_from_imu",
    "score_vs_gps",
    "estimate_gps_lag",
    "dynamics_check",
    "forward_velocity_with_lever_arm",
]

Method = Literal["auto", "lab", "interp", "gps_ls"]
PitchSource = Literal["auto", "none", "ypr", "acc", "gps"]


@dataclass(frozen=True)
class VelocitySettings:
    """How the forward velocity is estimated."""

    method: Method = "auto"
    """Bias removal: 'lab', 'interp', 'gps_ls' or 'auto' (gps_ls with GPS, else interp)."""
    pitch_source: PitchSource = "auto"
    """Pitch for the gravity leak g*sin(pitch): the unit's own pitch ('ypr'), the IMU's
    accelerometer at stops plus its gyro between them ('acc'), a GPS-aided complementary
    pitch ('gps', see :func:`pitch_from_imu`), none, or 'auto'. On the Ruggles drive the
    VN-100's own pitch, into which its filter lets the car's acceleration leak,
    made lab and interp worse than no correction at all, and the IMU-only 'acc' pitch drifted
    with the gyro between stops minutes apart. 'auto' is 'gps' for 'gps_ls' (best on
    that drive: 0.36 m/s RMS against 1.0 without) and 'none' for 'lab' and 'interp'."""
    stationary: StationarySettings = field(default_factory=StationarySettings)
    """Stop detection settings."""
    zero_at_stops: bool = True
    """Force the velocity to zero at detected stops and restart the integration there."""
    close_segments: bool = True
    """'interp' only: spread the velocity left at the next stop over the moving segment."""
    gps_segment_s: float = 60.0
    """'gps_ls': length of the pieces of constant bias, s."""
    gps_fit_scale: bool = False
    """'gps_ls': also fit one scale factor of the accelerometer."""
    gps_bias_jump_weight_s: float = 5.0
    """'gps_ls': weight of the penalty on bias jumps between pieces, s (a jump of
    0.01 m/s^2 costs as much as a 0.05 m/s speed residual at the default)."""
    gps_max_gap_s: float = 3.5
    """GPS gaps longer than this are not interpolated over, s."""
    pitch_tau_s: float = 5.0
    """'acc' pitch: time constant of the complementary filter, s."""
    clamp_nonnegative: bool = False
    """Clamp the velocity to >= 0 (a car that never reverses)."""
    min_duration_s: float = 60.0
    """Shorter recordings give a warning (the estimate is still computed), s."""
    gps_lag_s: float | None = None
    """How late the GPS stamps are relative to the IMU clock, s (a fix stamped t was taken
    at t - lag). None estimates it with the shared
    :func:`imunav.gpsvel.estimate_gps_latency` (within +/- ``max_lag_s``; the heading
    module estimates the same value); on the Ruggles drive 0.62 +/- 0.03 s. A pipeline
    that estimates the latency once passes it here."""
    max_lag_s: float = 1.5
    """Largest GPS lag searched for, s."""
    lever_arm_m: float = 0.0
    """IMU offset ahead of the rotation centre, m: the centripetal term -w^2 x_c it puts
    into acc_x is removed (w the low-passed gyro z). Take it from :func:`dynamics_check`;
    :func:`forward_velocity_with_lever_arm` iterates the two."""


@dataclass(frozen=True)
class VelocityScore:
    """Agreement of an IMU velocity with the GPS speed at the GPS fixes."""

    rms_mps: float
    """RMS of (IMU - GPS) speed, m/s (NaN without GPS)."""
    mean_mps: float
    """Mean of (IMU - GPS), m/s."""
    max_abs_mps: float
    """Largest |IMU - GPS|, m/s."""
    n: int
    """Number of GPS fixes compared."""


@dataclass(frozen=True, eq=False)
class VelocityResult:
    """Forward velocity at every IMU sample (arrays of length N)."""

    stamp_s: np.ndarray
    """(N,) UNIX seconds of the IMU samples."""
    v_raw_mps: np.ndarray
    """(N,) plain integral of acc_x from zero, m/s (the naive estimate)."""
    v_mps: np.ndarray
    """(N,) adjusted forward velocity, m/s."""
    acc_forward_mps2: np.ndarray
    """(N,) forward acceleration with the gravity leak removed (bias not removed), m/s^2.
    With pitch source 'gps' it carries GPS information from after each sample: for the
    fair dead-reckoning comparison use :func:`forward_acceleration` with the unit's pitch
    or none instead."""
    pitch_rad: np.ndarray
    """(N,) pitch used for the gravity leak, rad (zeros for 'none')."""
    stationary: np.ndarray
    """(N,) bool: detected stops."""
    bias_mps2: np.ndarray
    """(N,) bias removed from acc_forward at each sample, m/s^2."""
    method: str
    """Method actually used (after any fallback)."""
    pitch_source: str
    """Pitch source actually used."""
    scale: float
    """Accelerometer scale factor applied (1 unless gps_ls fitted one)."""
    n_stops: int
    """Number of stationary periods."""
    gps_stamp_s: np.ndarray
    """(M,) GPS fix times used for the scores (empty without GPS)."""
    gps_speed_mps: np.ndarray
    """(M,) GPS speed at those fixes, m/s."""
    score: VelocityScore
    """Adjusted velocity vs GPS."""
    score_raw: VelocityScore
    """Raw integral vs GPS."""
    gps_lag_s: float = 0.0
    """GPS lag applied (estimated or given), s; ``gps_stamp_s`` is already corrected."""
    warnings: tuple[str, ...] = ()
    """What went wrong and what was done about it."""
    gps_lag_std_s: float = float("nan")
    """Standard uncertainty of an estimated ``gps_lag_s``, s (NaN when given)."""

    def to_json(self) -> dict:
        """The scalars, for a report or ``--json`` (arrays left out)."""
        def f(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            "method": self.method, "pitch_source": self.pitch_source, "scale": f(self.scale),
            "n_stops": self.n_stops, "gps_lag_s": f(self.gps_lag_s),
            "gps_lag_std_s": f(self.gps_lag_std_s),
            "duration_s": f(self.stamp_s[-1] - self.stamp_s[0]),
            "rms_vs_gps_mps": f(self.score.rms_mps), "mean_vs_gps_mps": f(self.score.mean_mps),
            "max_abs_vs_gps_mps": f(self.score.max_abs_mps), "n_gps": self.score.n,
            "rms_raw_vs_gps_mps": f(self.score_raw.rms_mps),
            "warnings": list(self.warnings),
        }

    @property
    def rms_vs_gps_mps(self) -> float:
        """RMS of the adjusted velocity minus GPS speed, m/s (NaN without GPS)."""
        return self.score.rms_mps

    @property
    def rms_raw_vs_gps_mps(self) -> float:
        """RMS of the raw integral minus GPS speed, m/s (NaN without GPS)."""
        return self.score_raw.rms_mps


def _median_dt(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    return _median(dt) if dt.size else 1.0


def _lowpass(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass (identity if the cutoff is above Nyquist)."""
    nyq = 0.5 / dt
    if cutoff_hz <= 0 or cutoff_hz >= nyq or x.shape[0] < 16:
        return x.copy()
    sos = butter(2, cutoff_hz / nyq, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _fill_nan(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, int]:
    ok = np.isfinite(x)
    bad = int((~ok).sum())
    if bad == 0:
        return x, 0
    if ok.sum() < 2:
        return np.zeros_like(x), bad
    return np.interp(t, t[ok], x[ok]), bad


def pitch_from_imu(
    imu: ImuData,
    *,
    source: PitchSource = "auto",
    gps: GpsData | None = None,
    stationary: np.ndarray | None = None,
    tau_s: float = 5.0,
    lever_arm_m: float = 0.0,
) -> tuple[np.ndarray, str]:
    """(pitch rad (N,), source used) for removing the gravity leak from acc_x.

    ``'ypr'`` is the unit's own pitch. ``'acc'`` uses the IMU alone: the accelerometer
    pitch ``atan2(acc_x, sqrt(acc_y^2 + acc_z^2))`` averaged over each stop, interpolated
    between stops, plus the pitch changes between stops from integrating the pitch rate
    (gyro y, bias taken at the stops, drift closed at each stop). An accelerometer x bias
    and the mounting pitch cannot be told apart, so the median pitch over the stops is
    subtracted: that constant is left to the bias removal (and shows in ``bias_mps2``).
    Without stops 'acc' gives no correction ('none'). ``'gps'`` is a complementary filter
    of the accelerometer pitch, with the car's own acceleration taken from the derivative
    of GPS speed, low-passed with ``tau_s``, and the high-passed gyro pitch: it uses GPS
    before and after each sample, so it also absorbs a slowly varying bias. With
    ``lever_arm_m`` the centripetal term is removed from acc_x first.
    """
    t = np.asarray(imu.stamp_s, float)
    dt = _median_dt(t)
    model = _PitchModel.build(imu, source, gps, stationary, tau_s, t, dt)
    ax = forward_acceleration(imu, np.zeros(t.shape[0]), lever_arm_m=lever_arm_m)
    return model.pitch(t, ax, dt), model.source


@dataclass(frozen=True, eq=False)
class _PitchModel:
    """The parts of :func:`pitch_from_imu` that do not depend on the lever arm (computed
    once; the lever-arm iterations only redo :meth:`pitch` with a new acc_x)."""

    source: str
    """'none', 'ypr', 'acc' or 'gps' (after 'auto' and the no-stop fallback)."""
    fixed: np.ndarray | None = None
    """(N,) the pitch itself for 'none' and 'ypr', rad."""
    hyp: np.ndarray | None = None
    """(N,) sqrt(acc_y^2 + acc_z^2), m/s^2 ('acc', 'gps')."""
    gyro_part: np.ndarray | None = None
    """(N,) 'gps': the high-passed gyro pitch; 'acc': the gyro pitch deviation from its
    stop means (zero at stops), rad."""
    a_ref: np.ndarray | None = None
    """(N,) 'gps': the car's acceleration from GPS speed, m/s^2."""
    near: np.ndarray | None = None
    """(N,) bool, 'gps': samples within 2 s of a GPS gap."""
    fc_hz: float = 0.0
    """'gps': complementary filter cut-off, Hz."""
    starts: np.ndarray | None = None
    """'acc': stop period starts (sample indices)."""
    stops: np.ndarray | None = None
    """'acc': stop period ends (exclusive)."""
    mids: np.ndarray | None = None
    """'acc': stop period mid times, s."""

    @staticmethod
    def build(imu: ImuData, source: str, gps: GpsData | None, stationary: np.ndarray | None,
              tau_s: float, t: np.ndarray, dt: float) -> _PitchModel:
        n = t.shape[0]
        has_ypr = imu.ypr is not None and np.isfinite(imu.ypr[:, 1]).mean() > 0.5
        if source == "auto":
            source = "none"
        if source == "none":
            return _PitchModel("none", fixed=np.zeros(n))
        if source == "ypr":
            if not has_ypr:
                raise InsufficientDataError(
                    "pitch source 'ypr' asked for, but the recording has no yaw/pitch/roll "
                    "from the unit; use pitch source 'acc' or 'none'"
                )
            p, _ = _fill_nan(t, np.asarray(imu.ypr[:, 1], float))
            return _PitchModel("ypr", fixed=p)
        still = np.zeros(n, bool) if stationary is None else np.asarray(stationary, bool)
        if source == "gps":
            known_frac, a_ref, near = _gps_pitch_reference(imu, gps, dt)
            if known_frac < 0.2:
                raise InsufficientDataError(
                    "pitch source 'gps' needs GPS speed over much of the recording; use 'none'"
                )
        else:  # 'acc': IMU only
            starts, stops = stationary_periods(still)
            if starts.size == 0:
                return _PitchModel("none", fixed=np.zeros(n))
        acc = np.asarray(imu.acc_b, float)
        ay, _ = _fill_nan(t, acc[:, 1])
        az, _ = _fill_nan(t, acc[:, 2])
        hyp = np.hypot(ay, az)
        q, _ = _fill_nan(t, np.asarray(imu.gyro_b[:, 1], float))
        q_bias = float(np.mean(q[still])) if still.any() else float(np.median(q))
        pitch_gyro = cumulative_trapezoid(q - q_bias, t, initial=0.0)
        if source == "gps":
            fc = 1.0 / (2.0 * np.pi * tau_s)
            hp_gyro = pitch_gyro - _lowpass(pitch_gyro, fc, dt)
            return _PitchModel("gps", hyp=hyp, gyro_part=hp_gyro, a_ref=a_ref, near=near,
                               fc_hz=fc)
        gmeans = _period_means(pitch_gyro, starts, stops)
        mids = 0.5 * (t[starts] + t[stops - 1])
        dev = pitch_gyro - np.interp(t, mids, gmeans)
        dev[still] = 0.0
        return _PitchModel("acc", hyp=hyp, gyro_part=dev, starts=starts, stops=stops,
                           mids=mids)

    def pitch(self, t: np.ndarray, ax: np.ndarray, dt: float) -> np.ndarray:
        """(N,) pitch, rad, given acc_x (N,) with any centripetal term already removed."""
        if self.fixed is not None:
            return self.fixed.copy()
        if self.source == "gps":
            pitch_acc = np.arctan2(ax - self.a_ref, self.hyp)
            # in GPS gaps (and 2 s around them) the reference is unknown: interpolate the
            # pitch there. (6 s margins, for the spread of the low-pass of the filled
            # speed, did worse on the Ruggles drive: 0.43 against 0.38 m/s; long gaps are
            # kept out of 'auto' by the coverage rule instead.)
            near = self.near
            if near.any() and (~near).sum() >= 2:
                far = ~near  # (np.interp at its own knots returns their values exactly)
                pitch_acc[near] = np.interp(t[near], t[far], pitch_acc[far])
            return _lowpass(pitch_acc, self.fc_hz, dt) + self.gyro_part
        pitch_acc = np.arctan2(ax, self.hyp)
        means = _period_means(pitch_acc, self.starts, self.stops)
        static = np.interp(t, self.mids, means)
        return static + self.gyro_part - float(np.median(means))


_PITCH_REF_CACHE = RecordMemo()
"""ImuData -> {(with GPS, dt): (the GPS record and source arrays, reference)}: the GPS
acceleration reference of the 'gps' pitch, the same in every lever-arm iteration (for the
latest GPS record asked with: the velocity's lag-shifted copies do not pile up)."""


def _gps_pitch_reference(imu: ImuData, gps: GpsData | None, dt: float
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """(fraction of samples with GPS speed, the car's acceleration from the low-passed GPS
    speed (N,), samples within 2 s of a GPS gap (N,) bool) for :func:`pitch_from_imu`
    (read-only arrays, cached per recording and GPS)."""
    use = gps is not None and len(gps) >= 3
    src = (imu.stamp_s, *((gps, gps.stamp_s, gps.utm_e_m, gps.utm_n_m, gps.speed_mps)
                          if use else ()))
    key = (use, float(dt))  # the GPS record is among the sources: one entry, not one each
    hit = _PITCH_REF_CACHE.get(imu, key, src)
    if hit is not RecordMemo.MISSING:
        return hit
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    sp = gps_speed_at(t, gps) if use else np.full(n, np.nan)
    known = np.isfinite(sp)
    frac = float(known.mean())
    if frac < 0.2:
        return frac, np.zeros(0), np.zeros(0, bool)  # the caller raises
    a_ref = np.gradient(_lowpass(_fill_nan(t, sp)[0], 0.25, dt), t)
    near = _dilate(~known, int(4.0 / dt) | 1)
    a_ref.flags.writeable = False
    near.flags.writeable = False
    out = (frac, a_ref, near)
    _PITCH_REF_CACHE.put(imu, key, src, out)
    return out


def _dilate(mask: np.ndarray, width: int) -> np.ndarray:
    """(N,) bool: True within ``width // 2`` samples of a True of ``mask`` (``width`` odd);
    = ``np.convolve(mask, np.ones(width), "same") > 0`` by a cumulative count, O(N)."""
    n = mask.shape[0]
    h = width // 2
    c = np.concatenate([[0], np.cumsum(mask, dtype=np.int64)])
    i = np.arange(n)
    return c[np.minimum(i + h + 1, n)] - c[np.maximum(i - h, 0)] > 0


def forward_acceleration(
    imu: ImuData, pitch_rad: np.ndarray, *, lever_arm_m: float = 0.0
) -> np.ndarray:
    """acc_x minus the gravity leak g*sin(pitch), m/s^2 (N,). NaN samples interpolated.

    In FRD with pitch nose-up positive, a car at rest nose-up reads acc_x = +g sin(pitch)
    (the x row of the body-to-NED rotation has down component -sin(pitch), for any roll).
    With ``lever_arm_m`` = x_c the centripetal -w^2 x_c of an IMU ahead of the rotation
    centre is added back (w = gyro z low-passed at 2 Hz).
    """
    t = np.asarray(imu.stamp_s, float)
    ax, _ = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))
    out = ax - STANDARD_GRAVITY * np.sin(pitch_rad)
    if lever_arm_m:
        out = out + _yaw_rate_squared(imu, t, _median_dt(t)) * lever_arm_m
    return out


def _yaw_rate_squared(imu: ImuData, t: np.ndarray, dt: float) -> np.ndarray:
    """(N,) w^2 of the centripetal term, w = gyro z low-passed at 2 Hz, (rad/s)^2
    (read-only, cached per recording: the velocity and the dead reckoning both ask)."""
    src = (imu.stamp_s, imu.gyro_b)
    hit = _W2_CACHE.get(imu, float(dt), src)
    if hit is not RecordMemo.MISSING:
        return hit
    w = _lowpass(_fill_nan(t, np.asarray(imu.gyro_b[:, 2], float))[0], 2.0, dt)
    w2 = w * w
    w2.flags.writeable = False
    _W2_CACHE.put(imu, float(dt), src, w2)
    return w2


_W2_CACHE = RecordMemo()
"""ImuData -> {dt: (source arrays, w^2)} for :func:`_yaw_rate_squared`."""


def moving_mean_speed_mps(speed_mps: np.ndarray, *, moving_mps: float = 1.0) -> float:
    """The mean speed this analysis reports everywhere: the mean of the GPS (or IMU) speed
    over the samples faster than ``moving_mps`` (stops excluded), m/s; NaN if none."""
    sp = np.asarray(speed_mps, float)
    sp = sp[np.isfinite(sp) & (sp > moving_mps)]
    return float(np.mean(sp)) if sp.size else float("nan")


def score_vs_gps(
    stamp_s: np.ndarray, v_mps: np.ndarray, gps_stamp_s: np.ndarray, gps_speed_mps: np.ndarray
) -> VelocityScore:
    """Compare an IMU velocity with GPS speed at the GPS fixes inside the IMU span."""
    t = np.asarray(stamp_s, float)
    tg = np.asarray(gps_stamp_s, float)
    sg = np.asarray(gps_speed_mps, float)
    if t.size < 2 or tg.size == 0:
        return VelocityScore(float("nan"), float("nan"), float("nan"), 0)
    ok = np.isfinite(sg) & (tg >= t[0]) & (tg <= t[-1])
    if not ok.any():
        return VelocityScore(float("nan"), float("nan"), float("nan"), 0)
    d = np.interp(tg[ok], t, v_mps) - sg[ok]
    return VelocityScore(
        rms_mps=float(np.sqrt(np.mean(d * d))),
        mean_mps=float(np.mean(d)),
        max_abs_mps=float(np.max(np.abs(d))),
        n=int(ok.sum()),
    )


def estimate_gps_lag(
    stamp_s: np.ndarray,
    acc_forward_mps2: np.ndarray,
    gps_stamp_s: np.ndarray,
    gps_speed_mps: np.ndarray,
    *,
    max_lag_s: float = 1.5,
    step_s: float = 0.02,
) -> float:
    """How late the GPS stamps are from the speed signal alone, s (NaN if not observable).

    A thin wrapper of :func:`imunav.gpsvel.latency_from_speed` (the matched comparison of
    the forward acceleration with the GPS speed's central differences). Needs speed
    changes: a drive at constant speed gives NaN. :func:`forward_velocity` uses
    :func:`imunav.gpsvel.estimate_gps_latency`, which combines this with the course
    signal: the same estimate the heading module uses.
    """
    return latency_from_speed(stamp_s, acc_forward_mps2, gps_stamp_s, gps_speed_mps,
                              max_lag_s=max_lag_s, step_s=step_s)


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


def forward_velocity(
    imu: ImuData,
    gps: GpsData | None = None,
    settings: VelocitySettings | None = None,
) -> VelocityResult:
    """Forward velocity at every IMU sample, adjusted to remove bias and gravity leak.

    Raises :class:`InsufficientDataError` with fewer than 10 IMU samples. Warns (and
    records the warning in the result) and falls back when a method cannot run: no stop
    for 'lab'/'interp' (gps_ls with GPS, else no bias removal), no usable GPS for
    'gps_ls' (interp), a recording shorter than ``min_duration_s``.
    """
    s = settings or VelocitySettings()
    return _prepare(imu, gps, s).solve(s.lever_arm_m)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Everything :func:`forward_velocity` computes that does not depend on the lever arm
    (the GPS lag, GPS speed, stops, the method and pitch source, the pitch's own parts):
    :func:`forward_velocity_with_lever_arm` computes it once and only :meth:`solve` runs
    again for each new x_c."""

    s: VelocitySettings
    t: np.ndarray
    dt: float
    ax: np.ndarray
    """(N,) acc_x, NaN filled, m/s^2."""
    w2: np.ndarray | None
    """(N,) squared yaw rate (gyro z low-passed at 2 Hz), (rad/s)^2, or None."""
    still: np.ndarray
    starts: np.ndarray
    stops: np.ndarray
    tg: np.ndarray
    sg: np.ndarray
    method: str
    pitch: _PitchModel
    v_raw: np.ndarray
    lag: float
    lag_std: float
    notes: tuple[str, ...]

    def solve(self, lever_arm_m: float) -> VelocityResult:
        s, t, still, tg, sg = self.s, self.t, self.still, self.tg, self.sg
        n = t.shape[0]
        notes = list(self.notes)
        ax = self.ax
        if lever_arm_m and self.w2 is not None:
            ax = ax + self.w2 * lever_arm_m
        pitch = self.pitch.pitch(t, ax, self.dt)
        # = forward_acceleration(imu, pitch, lever_arm_m=lever_arm_m)
        a = self.ax - STANDARD_GRAVITY * np.sin(pitch)
        if lever_arm_m and self.w2 is not None:
            a = a + self.w2 * lever_arm_m
        method = self.method
        scale = 1.0
        if method == "gps_ls":
            bias, scale, v = _bias_gps_ls(t, a, still, tg, sg, s, self.dt)
            if s.zero_at_stops:
                v[still] = 0.0
            # outside the GPS coverage nothing pins the fitted bias (on the Ruggles drive
            # the velocity went to -2.4 m/s in the 8 s after the last fix): hold it, use
            # the stops
            before, after = _hold_outside_gps(t, a, still, v, bias, scale, tg, sg,
                                              s.close_segments)
            for dur, where in ((before, "before the first"), (after, "after the last")):
                if dur > 1.0:
                    notes.append(
                        f"{dur:.1f} s of IMU data {where} GPS speed fix: the velocity there "
                        "is integrated with the bias held from the GPS-covered part and "
                        "restarted at the stops (not fitted to GPS)")
        else:
            if method == "lab":
                bias = _bias_lab(t, a, still, self.starts, self.stops)
            elif method == "interp":
                bias = _bias_interp(t, a, still, self.starts, self.stops)
                if s.close_segments:
                    bias = _close_segments(t, a - bias, still, bias)
            else:
                bias = np.zeros(n)
            v = _integrate_with_resets(t, a - bias, still, s.zero_at_stops)
        if s.clamp_nonnegative:
            v = np.maximum(v, 0.0)

        for msg in notes:
            warnings.warn(msg, RuntimeWarning, stacklevel=3)
        return VelocityResult(
            stamp_s=t,
            v_raw_mps=self.v_raw,
            v_mps=v,
            acc_forward_mps2=a,
            pitch_rad=pitch,
            stationary=still,
            bias_mps2=bias,
            method=method,
            pitch_source=self.pitch.source,
            scale=scale,
            n_stops=int(self.starts.size),
            gps_stamp_s=tg,
            gps_speed_mps=sg,
            score=score_vs_gps(t, v, tg, sg),
            score_raw=score_vs_gps(t, self.v_raw, tg, sg),
            gps_lag_s=self.lag,
            gps_lag_std_s=self.lag_std,
            warnings=tuple(notes),
        )


def _prepare(imu: ImuData, gps: GpsData | None, s: VelocitySettings) -> _Prepared:
    """The lever-arm-independent part of :func:`forward_velocity` (see :class:`_Prepared`)."""
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    if n < 10:
        raise InsufficientDataError(
            f"forward velocity needs at least 10 IMU samples, got {n}; record longer"
        )
    notes: list[str] = []
    if t[-1] - t[0] < s.min_duration_s:
        notes.append(
            f"the IMU recording is only {t[-1] - t[0]:.1f} s long (< {s.min_duration_s:.0f} s): "
            "too short to judge the velocity drift"
        )
    dts = np.diff(t)
    gaps = dts > 1.0
    if gaps.any():
        notes.append(
            f"{int(gaps.sum())} IMU gaps longer than 1 s (longest {dts.max():.1f} s): the "
            "acceleration is interpolated across them, the velocity there is a guess"
        )
    bad_acc = int((~np.isfinite(imu.acc_b[:, 0])).sum())
    if bad_acc:
        notes.append(f"{bad_acc} IMU samples without acc_x were interpolated")
    dt = _median_dt(t)
    ax, _ = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))

    lag = 0.0
    lag_std = float("nan")
    if gps is not None and len(gps) >= 2:
        if s.gps_lag_s is None:
            # the shared estimate (speed and course signals), as the heading module's;
            # raw acc_x: the slowly varying bias and gravity leak drop out with the mean
            est = estimate_gps_latency(imu, gps, acc_forward_mps2=ax - 0.0,
                                       max_lag_s=s.max_lag_s, max_gap_s=s.gps_max_gap_s)
            lag, lag_std = est.latency_s, est.std_s
            notes.extend(est.notes)
        else:
            lag = float(s.gps_lag_s)
        if lag != 0.0:
            gps = replace(gps, stamp_s=np.asarray(gps.stamp_s, float) - lag)

    # GPS speed at the fixes (RMC speed when recorded, else from the UTM track)
    tg = np.zeros(0)
    sg = np.zeros(0)
    if gps is not None and len(gps) >= 2:
        tg = np.asarray(gps.stamp_s, float)
        sg = gps_speed_at(tg, gps, max_gap_s=s.gps_max_gap_s)
        if np.isfinite(sg).sum() < 3:
            notes.append(f"GPS has only {int(np.isfinite(sg).sum())} usable speed values")
    have_gps = bool((np.isfinite(sg) & (tg >= t[0]) & (tg <= t[-1])).sum() >= 3)

    still = detect_stationary(imu, gps=gps, settings=s.stationary)
    starts, stops = stationary_periods(still)

    method = s.method
    if method == "auto":
        method = "gps_ls" if have_gps else "interp"
    if method == "gps_ls" and not have_gps:
        notes.append("no usable GPS speed for method 'gps_ls'; fell back to 'interp'")
        method = "interp"
    if method in ("lab", "interp") and starts.size == 0:
        if have_gps:
            notes.append(
                f"no stationary period found for method '{method}'; fell back to 'gps_ls'"
            )
            method = "gps_ls"
        else:
            notes.append(
                f"no stationary period found for method '{method}' and no GPS: the bias "
                "cannot be estimated and was not removed (record a stop of a few seconds)"
            )
            method = "none"

    psource = s.pitch_source
    if psource == "auto":
        # GPS-aided pitch only where the method uses GPS anyway; lab/interp stay IMU-only
        # (not with a fitted scale: the GPS-aided pitch would absorb part of a scale error;
        # nor with GPS gaps: around them it did worse than none, 3.0 against 1.0 m/s on
        # the Ruggles drive with every other 20 s of GPS removed)
        psource = "none"
        if method == "gps_ls" and not s.gps_fit_scale:
            # coverage inside the GPS span (an IMU that starts earlier is not a gap)
            inside = (t >= tg[0]) & (t <= tg[-1])
            sp_t = gps_speed_at(t, gps, max_gap_s=s.gps_max_gap_s)[inside]
            cover = float(np.isfinite(sp_t).mean()) if sp_t.size else 0.0
            whole = _gps_pitch_reference(imu, gps, dt)[0] if cover > 0.97 else 0.0
            if cover > 0.97 and whole >= 0.2:
                psource = "gps"
            elif cover > 0.97:  # a short GPS span in a long IMU run (a few fixes)
                notes.append(f"GPS speed covers only {100 * whole:.0f} % of the IMU "
                             "recording: no GPS-aided pitch (pitch source 'none')")
            else:
                notes.append(f"GPS speed covers only {100 * cover:.0f} % of the drive: no "
                             "GPS-aided pitch (pitch source 'none')")
    pitch = _PitchModel.build(imu, psource, gps, still, s.pitch_tau_s, t, dt)
    return _Prepared(
        s=s, t=t, dt=dt, ax=ax, w2=_yaw_rate_squared(imu, t, dt), still=still,
        starts=starts, stops=stops, tg=tg, sg=sg, method=method, pitch=pitch,
        v_raw=cumulative_trapezoid(ax, t, initial=0.0), lag=lag, lag_std=lag_std,
        notes=tuple(notes),
    )


# --------------------------------------------------------------------------------------
# The lab's dynamics check: w X' vs y''_obs, and the IMU's offset from the rotation centre


@dataclass(frozen=True)
class DynamicsSettings:
    """How the dynamics check is computed."""

    lowpass_hz: float = 1.0
    """Zero-phase low-pass applied to gyro z, acc x/y and the velocity before comparing, Hz."""
    min_speed_mps: float = 1.0
    """Only samples faster than this are used, m/s."""
    use_x_equation: bool = False
    """Also fit x''_obs = X'' - w^2 x_c (X'' from the derivative of ``v_forward``). Only
    useful when ``v_forward`` does not come from integrating acc_x itself (e.g. GPS
    speed), and the only way to see x_c on a constant-radius circle."""


@dataclass(frozen=True, eq=False)
class DynamicsResult:
    """w X' against the measured lateral acceleration, and the fitted lever arm."""

    stamp_s: np.ndarray
    """(N,) UNIX seconds."""
    yaw_rate_rps: np.ndarray
    """(N,) low-passed yaw rate w (gyro z, FRD: positive turning right), rad/s."""
    wx_mps2: np.ndarray
    """(N,) w * X' (yaw rate times forward speed), m/s^2."""
    ay_obs_mps2: np.ndarray
    """(N,) low-passed measured lateral specific force (FRD y, right positive), m/s^2."""
    used: np.ndarray
    """(N,) bool: samples used for the scores and the fit."""
    correlation: float
    """Pearson correlation of w X' and y''_obs over the used samples."""
    rms_diff_mps2: float
    """RMS of (y''_obs - w X') over the used samples, m/s^2."""
    x_c_m: float
    """Forward offset of the IMU from the rotation centre, m (positive: IMU ahead)."""
    x_c_std_m: float
    """Standard uncertainty of ``x_c_m`` (residual autocorrelation accounted for), m."""
    ay_offset_mps2: float
    """Fitted constant lateral offset (roll leak + bias), m/s^2."""
    n_used: int
    """Number of samples used."""

    def to_json(self) -> dict:
        """The scalars, for a report or ``--json``."""
        def f(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {"correlation": f(self.correlation), "rms_diff_mps2": f(self.rms_diff_mps2),
                "x_c_m": f(self.x_c_m), "x_c_std_m": f(self.x_c_std_m),
                "ay_offset_mps2": f(self.ay_offset_mps2), "n_used": self.n_used}


def dynamics_check(
    imu: ImuData,
    v_forward: np.ndarray,
    settings: DynamicsSettings | None = None,
) -> DynamicsResult:
    """The lab's check of y''_obs = w X' + w' x_c, with x_c fitted by least squares.

    ``v_forward`` (N,) is the forward speed at the IMU samples, m/s. The fit solves
    ``y''_obs - w X' = w' x_c + c_y`` (and, with ``use_x_equation``,
    ``x''_obs - X'' = -w^2 x_c + c_x``); the uncertainty is the least-squares one scaled
    by the residual variance and inflated for the lag-1 autocorrelation of the residuals
    (effective sample size ``n (1 - rho) / (1 + rho)``).
    """
    s = settings or DynamicsSettings()
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    v = np.asarray(v_forward, float)
    if v.shape != (n,):
        raise ValueError(f"v_forward must have shape ({n},), got {v.shape}")
    if n < 20:
        raise InsufficientDataError(
            f"the dynamics check needs at least 20 IMU samples, got {n}; record longer"
        )
    dt, w, ay, ax, wdot = _dynamics_imu(imu, s.lowpass_hz)
    vl = _lowpass(_fill_nan(t, v)[0], s.lowpass_hz, dt)
    wx = w * vl
    used = vl > s.min_speed_mps
    nu = int(used.sum())
    nan = float("nan")
    if nu < 20:
        return DynamicsResult(t, w.copy(), wx, ay.copy(), used, nan, nan, nan, nan, nan, nu)
    wx_u, ay_u = wx[used], ay[used]
    d = ay_u - wx_u
    corr = _pearson(wx_u, ay_u)
    rms = float(np.sqrt(np.mean(d * d)))
    wd = wdot[used]
    if not s.use_x_equation:
        sol, cov, rho = _fit_y_equation(wd, d)
    else:
        sol, cov, rho = _fit_xy_equations(wd, d, w[used], ax[used] - np.gradient(vl, t)[used])
    return DynamicsResult(
        stamp_s=t,
        yaw_rate_rps=w.copy(),  # the cached channels stay read-only
        wx_mps2=wx,
        ay_obs_mps2=ay.copy(),
        used=used,
        correlation=corr,
        rms_diff_mps2=rms,
        x_c_m=float(sol[0]),
        x_c_std_m=float(np.sqrt(cov[0, 0])) if np.isfinite(cov[0, 0]) else nan,
        ay_offset_mps2=float(sol[1]),
        n_used=nu,
    )


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of x and y (NaN when either is constant)."""
    xc = x - x.mean()
    yc = y - y.mean()
    sxx, syy = float(xc @ xc), float(yc @ yc)
    if sxx <= 0 or syy <= 0:
        return float("nan")
    return float(xc @ yc) / np.sqrt(sxx * syy)


def _ls_cov(ata: np.ndarray, sigma2: float, rho: float) -> np.ndarray:
    """Least-squares covariance, scaled by the residual variance and inflated for the
    lag-1 autocorrelation ``rho`` of the residuals."""
    inflate = (1.0 + rho) / max(1.0 - rho, 1e-6) if rho > 0 else 1.0
    try:
        return np.linalg.inv(ata) * sigma2 * inflate
    except np.linalg.LinAlgError:
        return np.full(ata.shape, np.nan)


def _fit_y_equation(wdot: np.ndarray, d: np.ndarray):
    """(solution [x_c, c_y], covariance, lag-1 rho) of ``d = wdot x_c + c_y`` from its 2x2
    normal equations, built from sums (no design matrix). A single equation needs no
    weighting (a common weight cancels from the solution and the scaled covariance)."""
    nu = d.size
    sw, sd = float(wdot.sum()), float(d.sum())
    ata = np.array([[float(wdot @ wdot), sw], [sw, float(nu)]])
    atb = np.array([float(wdot @ d), sd])
    if np.all(np.isfinite(ata)) and np.linalg.cond(ata) < 1e8:
        sol = np.linalg.solve(ata, atb)
    else:
        sol = np.linalg.lstsq(np.column_stack([wdot, np.ones(nu)]), d, rcond=None)[0]
    res = d - (sol[0] * wdot + sol[1])
    sigma2 = float(res @ res) / max(nu - 2, 1)
    rho = _lag1(res)
    return sol, _ls_cov(ata, sigma2, rho), rho


def _fit_xy_equations(wdot: np.ndarray, d: np.ndarray, w: np.ndarray, dx: np.ndarray):
    """(solution [x_c, c_y, c_x], covariance, rho) of ``d = wdot x_c + c_y`` and
    ``dx = -w^2 x_c + c_x`` together, each equation weighted by its residual std (two
    passes, the first unweighted)."""
    nu = d.size
    blocks = [(np.column_stack([wdot, np.ones(nu), np.zeros(nu)]), d),
              (np.column_stack([-(w ** 2), np.zeros(nu), np.ones(nu)]), dx)]
    weights = [1.0, 1.0]
    sol = np.zeros(3)
    for _ in range(2):
        a_mat = np.vstack([b[0] * wt for b, wt in zip(blocks, weights, strict=True)])
        rhs = np.concatenate([b[1] * wt for b, wt in zip(blocks, weights, strict=True)])
        sol = _lstsq_tall(a_mat, rhs)
        res = [b[1] - b[0] @ sol for b in blocks]
        weights = [1.0 / max(float(np.std(r)), 1e-9) for r in res]
    a_mat = np.vstack([b[0] * wt for b, wt in zip(blocks, weights, strict=True)])
    r_all = np.concatenate([r * wt for r, wt in zip(res, weights, strict=True)])
    sigma2 = float(r_all @ r_all) / max(r_all.size - 3, 1)
    rho = float(np.mean([_lag1(r) for r in res]))
    return sol, _ls_cov(a_mat.T @ a_mat, sigma2, rho), rho


_DYN_IMU_CACHE = RecordMemo()
"""ImuData -> {lowpass_hz: (source arrays, (dt, w, ay, ax, wdot))}: the lever-arm
iterations of :func:`forward_velocity_with_lever_arm` check the dynamics of the same IMU
with a new velocity each time; its low-passed channels are computed once."""


def _dynamics_imu(imu: ImuData, lowpass_hz: float):
    """(dt, w, ay, ax, wdot): the median sample interval, the low-passed yaw rate, lateral
    and forward specific force and the yaw acceleration of :func:`dynamics_check`
    (read-only, cached per recording)."""
    key = float(lowpass_hz)
    src = (imu.stamp_s, imu.acc_b, imu.gyro_b)
    hit = _DYN_IMU_CACHE.get(imu, key, src)
    if hit is not RecordMemo.MISSING:
        return hit
    t = np.asarray(imu.stamp_s, float)
    dt = _median_dt(t)
    w = _lowpass(_fill_nan(t, np.asarray(imu.gyro_b[:, 2], float))[0], lowpass_hz, dt)
    ay = _lowpass(_fill_nan(t, np.asarray(imu.acc_b[:, 1], float))[0], lowpass_hz, dt)
    ax = _lowpass(_fill_nan(t, np.asarray(imu.acc_b[:, 0], float))[0], lowpass_hz, dt)
    wdot = np.gradient(w, t)
    for a in (w, ay, ax, wdot):
        a.flags.writeable = False
    out = (dt, w, ay, ax, wdot)
    _DYN_IMU_CACHE.put(imu, key, src, out)
    return out


def _lstsq_tall(a_mat: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Least squares of a tall, thin system (millions of rows, 2-3 columns) by the normal
    equations (one BLAS pass instead of an SVD of the whole matrix); the SVD solver when
    the normal matrix is ill-conditioned."""
    ata = a_mat.T @ a_mat
    if np.all(np.isfinite(ata)) and np.linalg.cond(ata) < 1e8:
        return np.linalg.solve(ata, a_mat.T @ rhs)
    return np.linalg.lstsq(a_mat, rhs, rcond=None)[0]


def _lag1(r: np.ndarray) -> float:
    r = r - r.mean()
    den = float(r @ r)
    if den <= 0 or r.size < 3:
        return 0.0
    return float(r[1:] @ r[:-1]) / den


def _next_lever_arm(seen: list[tuple[float, float]]) -> float:
    """The next x_c to try, from the (x_c used, x_c fitted) pairs so far.

    The fitted x_c is close to an affine function of the one used (the velocity is linear
    in the centripetal correction, and the fit linear in the velocity), so the fixed point
    is where the secant through the last two pairs meets the diagonal: on the simulated
    and the Ruggles drives one such step lands within 1e-4 m of it, where plain
    substitution (contracting by ~0.1 a step) needs three more passes. A plain step
    when there is only one pair or the secant does not contract."""
    x_used, x_fit = seen[-1]
    if len(seen) < 2:
        return x_fit
    x0, f0 = seen[-2]
    if x_used == x0:
        return x_fit
    slope = (x_fit - f0) / (x_used - x0)  # d(fitted)/d(used)
    if not np.isfinite(slope) or abs(slope) >= 0.9:
        return x_fit
    return x_fit + slope * (x_fit - x_used) / (1.0 - slope)


def forward_velocity_with_lever_arm(
    imu: ImuData,
    gps: GpsData | None = None,
    settings: VelocitySettings | None = None,
    *,
    dynamics: DynamicsSettings | None = None,
    iterations: int = 4,
    tol_m: float = 0.005,
) -> tuple[VelocityResult, DynamicsResult]:
    """Forward velocity and lever arm together: alternate :func:`forward_velocity` (with
    the centripetal term of the current x_c removed) and :func:`dynamics_check` (x_c
    from that velocity) until x_c changes by less than ``tol_m``.

    Without the correction the centripetal -w^2 x_c in acc_x makes the integrated speed
    low after every turn, which in turn biases x_c low (on the simulated drive: 1.07 m
    for a true 1.2 m, velocity RMS 0.15 m/s; iterated: 1.21 m and 0.10 m/s).
    """
    s = settings or VelocitySettings()
    prep = _prepare(imu, gps, s)  # what does not depend on x_c, once
    vel = prep.solve(s.lever_arm_m)
    dyn = dynamics_check(imu, vel.v_mps, dynamics)
    x_c = s.lever_arm_m
    seen: list[tuple[float, float]] = []  # (x_c used, x_c fitted from that velocity)
    for _ in range(max(iterations, 0)):
        if not np.isfinite(dyn.x_c_m) or abs(dyn.x_c_m - x_c) < tol_m:
            break
        seen.append((x_c, dyn.x_c_m))
        x_c = _next_lever_arm(seen)
        del vel, dyn  # (not kept alive during the next pass: 5 arrays of N)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # already warned once
            vel = prep.solve(x_c)  # (its notes are the first pass's: none depends on x_c)
        dyn = dynamics_check(imu, vel.v_mps, dynamics)
    return vel, dyn

