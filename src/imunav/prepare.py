"""The prepared drive: what every estimator of one driving run shares, computed once.

The heading, the forward velocity, the lever-arm iteration and the dead reckoning all ask
the same questions of a drive: its time base, when the car stands, how late the GPS is, the
GPS speed at the IMU stamps, the GPS acceleration reference of the pitch, the centripetal
``w^2``. :func:`prepare_drive` answers them once and returns a frozen
:class:`PreparedDrive` that the stages take as an argument (``drive=``): nothing is kept
anywhere else, so what goes from one stage to the next is what the reader sees passed.

Pipeline position: import (:mod:`imunav.io`) -> **prepared drive** -> calibration and
heading (:mod:`imunav.calibration`, :mod:`imunav.heading`) -> velocity
(:mod:`imunav.velocity`) -> dead reckoning (:mod:`imunav.deadreckon`) -> report. This module
depends only on the low layers (model, stationary, gpsvel, signal helpers).

Time: ``t_s`` is the IMU's own stamps (UNIX s on the importer's clock). GPS: ``gps`` is the
record as imported; ``gps_on_imu_clock`` the same fixes with the latency removed (a fix
stamped ``t`` was valid at ``t - latency_s``), which is what the stop mask, the GPS speed
at the IMU stamps and the pitch reference are computed from.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from ._signals import _fill_nan, _lowpass, _median_dt
from .gpsvel import GpsLatency, GpsVelocity, estimate_gps_latency, gps_speed_at, gps_velocity
from .model import GpsData, ImuData, Recording
from .stationary import StationarySettings, detect_stationary, imu_stop_test, stationary_periods

if TYPE_CHECKING:  # the velocity reads the prepared drive, not the other way round
    from .velocity import VelocitySettings

__all__ = [
    "PrepareSettings",
    "PitchReference",
    "PreparedDrive",
    "prepare_drive",
    "with_gps",
    "prepare_recording",
    "yaw_rate_squared",
    "gps_pitch_reference",
]


_DEFAULT_GAP_S = 3.5
"""The GPS gap of :func:`imunav.gpsvel.gps_speed_at`'s default, s (the stop test's and the
pitch reference's)."""


@dataclass(frozen=True)
class PrepareSettings:
    """How the shared answers are computed (the analysis derives them from its own
    settings; the velocity's are :meth:`from_velocity`)."""

    gps_latency_s: float | None = None
    """The GPS latency, s, when known (``--gps-lag``); None: estimated once with
    :func:`imunav.gpsvel.estimate_gps_latency`."""
    latency_min_speed_mps: float = 3.0
    """The latency estimate uses the fixes faster than this, m/s."""
    latency_max_lag_s: float = 1.5
    """The latency is searched within +/- this, s."""
    gps_max_gap_s: float = 3.5
    """GPS gaps longer than this are not interpolated over, s."""
    stationary: StationarySettings = field(default_factory=StationarySettings)
    """Stop detection settings (both stop masks)."""

    @staticmethod
    def from_velocity(velocity: VelocitySettings, *, latency_min_speed_mps: float = 3.0
                      ) -> PrepareSettings:
        """The settings a :class:`imunav.velocity.VelocitySettings` implies (its stops,
        GPS gap, latency search and given latency)."""
        return PrepareSettings(gps_latency_s=velocity.gps_lag_s,
                               latency_min_speed_mps=latency_min_speed_mps,
                               latency_max_lag_s=velocity.max_lag_s,
                               gps_max_gap_s=velocity.gps_max_gap_s,
                               stationary=velocity.stationary)


@dataclass(frozen=True, eq=False)
class PitchReference:
    """The GPS acceleration reference of the GPS-aided pitch
    (:func:`imunav.velocity.pitch_from_imu` with ``source='gps'``)."""

    known_fraction: float
    """Fraction of the IMU samples with a GPS speed (the reference is empty below 0.2)."""
    acc_mps2: np.ndarray
    """(N,) the car's acceleration from the low-passed (0.25 Hz) GPS speed, m/s^2; (0,)
    when ``known_fraction < 0.2``."""
    near_gap: np.ndarray
    """(N,) bool: samples within 2 s of a GPS gap; (0,) when ``known_fraction < 0.2``."""


@dataclass(frozen=True, eq=False)
class PreparedDrive:
    """The answers the stages of one drive share (see the module docstring). The arrays
    computed here are read-only: every stage reads the same ones."""

    imu: ImuData
    """The IMU record the answers belong to."""
    gps: GpsData | None
    """The GPS record as imported (None, or fewer than 2 fixes: no GPS)."""
    settings: PrepareSettings
    """How the answers were computed."""
    t_s: np.ndarray
    """(N,) IMU stamps, UNIX s: the time base of every per-sample array here."""
    dt_s: float
    """Median IMU sample interval, s."""
    acc_x_mps2: np.ndarray
    """(N,) forward specific force acc_x with NaN samples interpolated, m/s^2 (body x)."""
    w2_rps2: np.ndarray
    """(N,) squared yaw rate w^2 (gyro z low-passed at 2 Hz), (rad/s)^2: the centripetal
    term ``-w^2 x_c`` of an IMU ``x_c`` ahead of the rotation centre."""
    imu_stop_test: np.ndarray
    """(N,) bool, the IMU-only stop test before short runs are dropped
    (:func:`imunav.stationary.imu_stop_test`): the start of every stop mask of this IMU,
    also one with other GPS fixes (the velocity's held-out folds)."""
    stops_imu: np.ndarray
    """(N,) bool, stops from the IMU alone (the fair dead reckoning's zero-velocity
    updates may not use GPS)."""
    stops: np.ndarray
    """(N,) bool, stops from the IMU with the GPS speed's veto (the velocity's)."""
    stop_starts: np.ndarray
    """(K,) first sample index of each stop of ``stops``."""
    stop_ends: np.ndarray
    """(K,) one past the last sample index of each stop of ``stops``."""
    gps_vel: GpsVelocity | None = None
    """Velocity and true course at the recorded fixes (None without GPS)."""
    latency: GpsLatency | None = None
    """The latency estimate (None when given or without GPS)."""
    latency_s: float = 0.0
    """The GPS latency every stage uses, s (0 without GPS)."""
    latency_source: str = "no GPS"
    """How the latency was obtained (one sentence, for the report)."""
    gps_on_imu_clock: GpsData | None = None
    """The fixes with ``latency_s`` removed from their stamps (None without GPS)."""
    gps_speed_fix_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(M,) GPS speed at the fixes of ``gps_on_imu_clock``, m/s (RMC where recorded,
    else from the track; NaN across gaps); (0,) without GPS."""
    gps_speed_imu_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(N,) GPS speed at the IMU stamps, m/s (NaN outside the fixes and across gaps);
    (0,) without GPS."""
    pitch_reference: PitchReference | None = None
    """The GPS-aided pitch's acceleration reference (None without GPS)."""

    @property
    def has_gps(self) -> bool:
        return self.gps_on_imu_clock is not None


def yaw_rate_squared(imu: ImuData, dt_s: float) -> np.ndarray:
    """(N,) w^2 of the centripetal term, w = gyro z low-passed at 2 Hz, (rad/s)^2."""
    t = np.asarray(imu.stamp_s, float)
    w = _lowpass(_fill_nan(t, np.asarray(imu.gyro_b[:, 2], float))[0], 2.0, dt_s)
    return w * w


def gps_pitch_reference(imu: ImuData, gps: GpsData | None, dt_s: float, *,
                        gps_speed_imu_mps: np.ndarray | None = None) -> PitchReference:
    """The GPS acceleration reference of the GPS-aided pitch (see :class:`PitchReference`),
    from the GPS speed at the IMU stamps (``gps`` on the IMU clock; ``gps_speed_imu_mps``:
    that speed, default gap, when already computed)."""
    use = gps is not None and len(gps) >= 3
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    if not use:
        sp = np.full(n, np.nan)
    else:
        sp = gps_speed_at(t, gps) if gps_speed_imu_mps is None else gps_speed_imu_mps
    known = np.isfinite(sp)
    frac = float(known.mean())
    if frac < 0.2:
        return PitchReference(frac, np.zeros(0), np.zeros(0, bool))  # the caller raises
    a_ref = np.gradient(_lowpass(_fill_nan(t, sp)[0], 0.25, dt_s), t)
    near = _dilate(~known, int(4.0 / dt_s) | 1)
    return PitchReference(frac, a_ref, near)


def _dilate(mask: np.ndarray, width: int) -> np.ndarray:
    """(N,) bool: True within ``width // 2`` samples of a True of ``mask`` (``width`` odd);
    = ``np.convolve(mask, np.ones(width), "same") > 0`` by a cumulative count, O(N)."""
    n = mask.shape[0]
    h = width // 2
    c = np.concatenate([[0], np.cumsum(mask, dtype=np.int64)])
    i = np.arange(n)
    return c[np.minimum(i + h + 1, n)] - c[np.maximum(i - h, 0)] > 0


def _latency(imu: ImuData, gps: GpsData, ax: np.ndarray, s: PrepareSettings
             ) -> tuple[GpsLatency | None, float, str]:
    """(estimate or None, latency s, source sentence): the one GPS latency of the drive."""
    if s.gps_latency_s is not None:
        lat = float(s.gps_latency_s)
        return None, lat, f"{lat:+.2f} s, given with --gps-lag"
    # raw acc_x (NaN filled): its slowly varying bias and gravity leak drop out with the mean
    est = estimate_gps_latency(imu, gps, acc_forward_mps2=ax,
                               max_lag_s=s.latency_max_lag_s,
                               min_speed_mps=s.latency_min_speed_mps,
                               max_gap_s=s.gps_max_gap_s)
    if not est.estimated:
        return est, 0.0, "0 s: not observable on this drive (" + "; ".join(est.notes) + ")"
    return est, float(est.latency_s), (
        f"{est.latency_s:+.2f} +/- {est.std_s:.2f} s estimated once from the GPS speed against "
        f"the forward acceleration and the GPS course against the gyro "
        f"(imunav.gpsvel.estimate_gps_latency)")


def prepare_drive(imu: ImuData, gps: GpsData | None = None,
                  settings: PrepareSettings | None = None) -> PreparedDrive:
    """Compute the shared answers of one drive (see :class:`PreparedDrive`).

    ``gps`` with fewer than 2 fixes counts as none. The work is O(N) over the IMU samples:
    one stop test, two low-passes, one latency search; nothing is cached anywhere.
    """
    s = settings or PrepareSettings()
    t = np.asarray(imu.stamp_s, float)
    dt = _median_dt(t)
    ax, _ = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))
    imu_test = imu_stop_test(imu, s.stationary)
    stops_imu = detect_stationary(imu, settings=s.stationary, imu_test=imu_test)
    latency = _latency(imu, gps, ax, s) if gps is not None and len(gps) >= 2 else None
    drive = PreparedDrive(
        imu=imu, gps=None, settings=s, t_s=t, dt_s=dt, acc_x_mps2=ax,
        w2_rps2=yaw_rate_squared(imu, dt), imu_stop_test=imu_test, stops_imu=stops_imu,
        stops=stops_imu, stop_starts=np.zeros(0, int), stop_ends=np.zeros(0, int))
    drive = _with_gps(drive, gps, latency)
    _read_only(drive)
    return drive


def with_gps(drive: PreparedDrive, gps: GpsData | None) -> PreparedDrive:
    """The same drive with another GPS record (e.g. a subset of its fixes: the velocity's
    held-out folds): the IMU answers are kept, the GPS ones computed again with the
    drive's latency (not estimated again)."""
    latency = None
    if gps is not None and len(gps) >= 2:
        latency = (drive.latency, drive.latency_s, drive.latency_source)
    out = _with_gps(drive, gps, latency)
    _read_only(out)
    return out


def _with_gps(drive: PreparedDrive, gps: GpsData | None,
              latency: tuple[GpsLatency | None, float, str] | None) -> PreparedDrive:
    """``drive`` with the answers that depend on ``gps`` (None or < 2 fixes: none), the
    latency given as (estimate, s, source)."""
    s, imu, t = drive.settings, drive.imu, drive.t_s
    extra: dict = {}
    gps_clock = None
    speed_default_gap = None  # the GPS speed at the IMU stamps with the default gap, once
    if latency is not None and gps is not None and len(gps) >= 2:
        est, lat, source = latency
        gps_clock = gps if lat == 0.0 else replace(
            gps, stamp_s=np.asarray(gps.stamp_s, float) - lat)
        tg = np.asarray(gps_clock.stamp_s, float)
        speed_imu = gps_speed_at(t, gps_clock, max_gap_s=s.gps_max_gap_s)
        speed_default_gap = speed_imu if s.gps_max_gap_s == _DEFAULT_GAP_S else None
        extra = dict(
            gps_vel=gps_velocity(gps),
            latency=est, latency_s=lat, latency_source=source, gps_on_imu_clock=gps_clock,
            gps_speed_fix_mps=gps_speed_at(tg, gps_clock, max_gap_s=s.gps_max_gap_s),
            gps_speed_imu_mps=speed_imu,
            pitch_reference=gps_pitch_reference(imu, gps_clock, drive.dt_s,
                                                gps_speed_imu_mps=speed_default_gap),
        )
    stops = detect_stationary(imu, gps=gps_clock, settings=s.stationary,
                              imu_test=drive.imu_stop_test, gps_speed_imu_mps=speed_default_gap)
    starts, ends = stationary_periods(stops)
    base = dict(gps_vel=None, latency=None, latency_s=0.0, latency_source="no GPS",
                gps_on_imu_clock=None, gps_speed_fix_mps=np.zeros(0),
                gps_speed_imu_mps=np.zeros(0), pitch_reference=None)
    return replace(drive, gps=gps if gps_clock is not None else None, stops=stops,
                   stop_starts=starts, stop_ends=ends, **{**base, **extra})


def prepare_recording(recording: Recording, settings: PrepareSettings | None = None
                      ) -> PreparedDrive:
    """:func:`prepare_drive` of a recording's IMU and GPS."""
    return prepare_drive(recording.require_imu("the prepared drive"), recording.gps, settings)


def _read_only(drive: PreparedDrive) -> None:
    """Freeze the arrays computed here (not the record's own: ``t_s`` and, without NaN,
    ``acc_x_mps2`` are the IMU record's arrays, left as they are)."""
    ref = drive.pitch_reference
    arrays = [drive.w2_rps2, drive.imu_stop_test, drive.stops_imu, drive.stops,
              drive.stop_starts,
              drive.stop_ends, drive.gps_speed_fix_mps, drive.gps_speed_imu_mps]
    if not np.shares_memory(drive.acc_x_mps2, drive.imu.acc_b):
        arrays.append(drive.acc_x_mps2)
    if ref is not None:
        arrays += [ref.acc_mps2, ref.near_gap]
    for a in arrays:
        a.flags.writeable = False
