"""Pitch models for the gravity leak of the forward specific force: the unit's own pitch, the
accelerometer/gyro complementary pitch and the GPS-aided pitch (its reference from
:func:`imunav.prepare.gps_pitch_reference`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._signals import _fill_nan, _lowpass, _median_dt, cumulative_trapezoid
from ..errors import InsufficientDataError
from ..model import GpsData, ImuData
from ..prepare import PitchReference, gps_pitch_reference
from ..stationary import stationary_periods
from ._acceleration import forward_acceleration
from ._bias import _period_means
from ._settings import PitchSource

__all__ = ["pitch_from_imu"]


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
              tau_s: float, t: np.ndarray, dt: float,
              reference: PitchReference | None = None) -> _PitchModel:
        """``reference``: the GPS pitch reference of ``gps`` when already computed (the
        prepared drive's), for ``source='gps'``."""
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
            ref = reference if reference is not None else gps_pitch_reference(imu, gps, dt)
            known_frac, a_ref, near = ref.known_fraction, ref.acc_mps2, ref.near_gap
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
