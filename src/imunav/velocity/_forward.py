"""The forward velocity of a drive (:func:`forward_velocity`): the shared preparation and the chosen bias method."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .._signals import _fill_nan, _median_dt, cumulative_trapezoid
from ..errors import ImunavError, InsufficientDataError
from ..gpsvel import estimate_gps_latency
from ..model import GpsData, ImuData
from ..prepare import PitchReference, PreparedDrive, gps_pitch_reference, yaw_rate_squared
from ..stationary import detect_stationary, gps_speed_at, stationary_periods
from ..units import STANDARD_GRAVITY
from ._bias import (
    _bias_gps_ls,
    _bias_interp,
    _bias_lab,
    _close_segments,
    _hold_outside_gps,
    _integrate_with_resets,
)
from ._pitch import _PitchModel
from ._score import score_vs_gps
from ._settings import VelocityResult, VelocitySettings

__all__ = ["forward_velocity", "forward_velocities"]


def forward_velocity(
    imu: ImuData,
    gps: GpsData | None = None,
    settings: VelocitySettings | None = None,
    *,
    drive: PreparedDrive | None = None,
) -> VelocityResult:
    """Forward velocity at every IMU sample, adjusted to remove bias and gravity leak.

    Raises :class:`InsufficientDataError` with fewer than 10 IMU samples. Warns (and
    records the warning in the result) and falls back when a method cannot run: no stop
    for 'lab'/'interp' (gps_ls with GPS, else no bias removal), no usable GPS for
    'gps_ls' (interp), a recording shorter than ``min_duration_s``.

    ``drive``: the :func:`imunav.prepare.prepare_drive` of ``imu`` with these settings'
    stops and GPS gap (:meth:`imunav.prepare.PrepareSettings.from_velocity`): its IMU
    answers (time base, stop test, w^2) are used instead of computing them again, and its
    GPS answers (latency, stops, GPS speed, pitch reference) too when ``gps`` is the
    drive's GPS record (another one, e.g. a subset of the fixes, gets its own). Without
    it everything is computed here.
    """
    s = settings or VelocitySettings()
    return _prepare(imu, gps, s, drive).solve(s.lever_arm_m)


_VARIANT_FIELDS = ("method", "pitch_source", "gps_fit_scale", "pitch_tau_s")
"""The settings :func:`forward_velocities` may vary between its entries."""


def forward_velocities(
    imu: ImuData,
    gps: GpsData | None,
    settings: Sequence[VelocitySettings],
    *,
    drive: PreparedDrive | None = None,
) -> list[VelocityResult | Exception]:
    """:func:`forward_velocity` of each of ``settings`` (the same numbers), which may differ
    only in ``method``, ``pitch_source``, ``gps_fit_scale`` and ``pitch_tau_s``, sharing
    one preparation. An entry that cannot run is the error it
    raised (:class:`imunav.errors.ImunavError`, ``ValueError``,
    ``numpy.linalg.LinAlgError``) instead of a result; a problem of the shared part
    raises. All the results are alive together (about 0.4x the IMU input each): to score
    many candidates, fit them one at a time (:func:`imunav.selection.choose_velocity`)."""
    if not settings:
        return []
    first = settings[0]
    keep = {f: getattr(first, f) for f in _VARIANT_FIELDS}
    for s in settings[1:]:
        if replace(s, **keep) != first:
            raise ValueError("forward_velocities: the settings may differ only in "
                             + ", ".join(_VARIANT_FIELDS))
    common = _prepare_common(imu, gps, first, drive)
    out: list[VelocityResult | Exception] = []
    for s in settings:
        try:
            out.append(_finish(common, s).solve(s.lever_arm_m))
        except (ImunavError, ValueError, np.linalg.LinAlgError) as err:
            out.append(err)
    return out


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Everything :func:`forward_velocity` computes that does not depend on the lever arm
    (the GPS lag, GPS speed, stops, the method and pitch source, the pitch's own parts):
    :func:`forward_velocity_with_lever_arm` computes it once and only :meth:`solve` runs
    again for each new x_c."""

    c: _Common
    """What does not depend on the method and the pitch source (shared among candidates)."""
    s: VelocitySettings
    method: str
    pitch: _PitchModel
    notes: tuple[str, ...]

    def solve(self, lever_arm_m: float) -> VelocityResult:
        c, s = self.c, self.s
        t, still, tg, sg = c.t, c.still, c.tg, c.sg
        n = t.shape[0]
        notes = list(self.notes)
        ax = c.ax
        if lever_arm_m and c.w2 is not None:
            ax = ax + c.w2 * lever_arm_m
        pitch = self.pitch.pitch(t, ax, c.dt)
        # = forward_acceleration(imu, pitch, lever_arm_m=lever_arm_m)
        a = c.ax - STANDARD_GRAVITY * np.sin(pitch)
        if lever_arm_m and c.w2 is not None:
            a = a + c.w2 * lever_arm_m
        method = self.method
        scale = 1.0
        if method == "gps_ls":
            bias, scale, v = _bias_gps_ls(t, a, still, tg, sg, s, c.dt)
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
                bias = _bias_lab(t, a, still, c.starts, c.stops)
            elif method == "interp":
                bias = _bias_interp(t, a, still, c.starts, c.stops)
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
            v_raw_mps=c.v_raw,
            v_mps=v,
            acc_forward_mps2=a,
            pitch_rad=pitch,
            stationary=still,
            bias_mps2=bias,
            method=method,
            pitch_source=self.pitch.source,
            scale=scale,
            n_stops=int(c.starts.size),
            gps_stamp_s=tg,
            gps_speed_mps=sg,
            score=score_vs_gps(t, v, tg, sg),
            score_raw=score_vs_gps(t, c.v_raw, tg, sg),
            gps_lag_s=c.lag,
            gps_lag_std_s=c.lag_std,
            warnings=tuple(notes),
        )


def _check_drive(drive: PreparedDrive, imu: ImuData, gps: GpsData | None,
                 s: VelocitySettings) -> bool:
    """Whether ``drive``'s GPS answers apply too (``gps`` is the drive's GPS record); its
    IMU answers must (a prepared drive of another IMU or other stop settings would give
    a silently wrong answer: ValueError)."""
    ps = drive.settings
    if drive.imu is not imu:
        raise ValueError("the prepared drive belongs to another IMU record than the one "
                         "passed; prepare the drive of this record")
    if ps.stationary != s.stationary or ps.gps_max_gap_s != s.gps_max_gap_s:
        raise ValueError("the prepared drive was computed with other stop or GPS-gap "
                         "settings than the velocity's; use PrepareSettings.from_velocity")
    same_gps = drive.gps is (gps if gps is not None and len(gps) >= 2 else None)
    if same_gps and s.gps_lag_s is not None and drive.has_gps \
            and float(s.gps_lag_s) != drive.latency_s:
        raise ValueError(f"the velocity asks for a GPS latency of {s.gps_lag_s} s, the "
                         f"prepared drive used {drive.latency_s} s")
    return same_gps


def _prepare(imu: ImuData, gps: GpsData | None, s: VelocitySettings,
             drive: PreparedDrive | None = None) -> _Prepared:
    """The lever-arm-independent part of :func:`forward_velocity` (see :class:`_Prepared`);
    the shared parts from ``drive`` when given."""
    return _finish(_prepare_common(imu, gps, s, drive), s)


@dataclass(frozen=True, eq=False)
class _Common:
    """What :func:`_prepare` computes that does not depend on the method and the pitch
    source (:data:`_VARIANT_FIELDS`)."""

    imu: ImuData
    gps: GpsData | None
    """The GPS on the IMU clock (the latency removed), or None."""
    t: np.ndarray
    dt: float
    ax: np.ndarray
    w2: np.ndarray | None
    still: np.ndarray
    starts: np.ndarray
    stops: np.ndarray
    tg: np.ndarray
    sg: np.ndarray
    have_gps: bool
    sp_imu: np.ndarray | None
    sp_default: np.ndarray | None
    ref: PitchReference | None
    v_raw: np.ndarray
    lag: float
    lag_std: float
    notes: tuple[str, ...]


def _prepare_common(imu: ImuData, gps: GpsData | None, s: VelocitySettings,
                    drive: PreparedDrive | None = None) -> _Common:
    """The part of :func:`_prepare` shared by every method and pitch source."""
    own = drive  # the drive whose GPS answers apply (None: compute them here)
    if drive is not None and not _check_drive(drive, imu, gps, s):
        own = None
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
    dt = _median_dt(t) if drive is None else drive.dt_s
    ax = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))[0] if drive is None else drive.acc_x_mps2

    lag = 0.0
    lag_std = float("nan")
    ref = None  # the GPS pitch reference, once
    if own is not None and own.has_gps:
        lag = own.latency_s
        if own.latency is not None and s.gps_lag_s is None:
            # the velocity was asked to estimate it (the drive did): its uncertainty, notes
            lag_std = own.latency.std_s
            notes.extend(own.latency.notes)
        gps = own.gps_on_imu_clock
        ref = own.pitch_reference
    elif gps is not None and len(gps) >= 2:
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
        sg = (gps_speed_at(tg, gps, max_gap_s=s.gps_max_gap_s) if own is None
              else own.gps_speed_fix_mps)
        if np.isfinite(sg).sum() < 3:
            notes.append(f"GPS has only {int(np.isfinite(sg).sum())} usable speed values")
    have_gps = bool((np.isfinite(sg) & (tg >= t[0]) & (tg <= t[-1])).sum() >= 3)

    # the GPS speed at the IMU stamps: the drive's, or computed once here (the stop test,
    # the coverage and the pitch reference all read it)
    sp_imu = None
    if own is not None and own.has_gps:
        sp_imu = own.gps_speed_imu_mps
    elif gps is not None and len(gps) >= 2:
        sp_imu = gps_speed_at(t, gps, max_gap_s=s.gps_max_gap_s)
    sp_default = sp_imu if s.gps_max_gap_s == 3.5 else None  # gps_speed_at's default gap
    if own is not None:
        still, starts, stops = own.stops, own.stop_starts, own.stop_ends
    else:
        still = detect_stationary(imu, gps=gps, settings=s.stationary,
                                  imu_test=drive.imu_stop_test if drive is not None else None,
                                  gps_speed_imu_mps=sp_default)
        starts, stops = stationary_periods(still)

    return _Common(
        imu=imu, gps=gps, t=t, dt=dt, ax=ax,
        w2=yaw_rate_squared(imu, dt) if drive is None else drive.w2_rps2, still=still,
        starts=starts, stops=stops, tg=tg, sg=sg, have_gps=have_gps, sp_imu=sp_imu,
        sp_default=sp_default, ref=ref, v_raw=cumulative_trapezoid(ax, t, initial=0.0),
        lag=lag, lag_std=lag_std, notes=tuple(notes))


def _finish(c: _Common, s: VelocitySettings) -> _Prepared:
    """:func:`_prepare` of the shared part ``c``: the method (with its fallbacks) and the
    pitch model of ``s``."""
    imu, gps, t, dt, still, tg = c.imu, c.gps, c.t, c.dt, c.still, c.tg
    starts, have_gps, sp_imu, sp_default, ref = c.starts, c.have_gps, c.sp_imu, c.sp_default, c.ref
    notes = list(c.notes)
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
            sp_t = sp_imu[inside]
            cover = float(np.isfinite(sp_t).mean()) if sp_t.size else 0.0
            if cover > 0.97 and ref is None:
                ref = gps_pitch_reference(imu, gps, dt, gps_speed_imu_mps=sp_default)
            whole = ref.known_fraction if cover > 0.97 else 0.0
            if cover > 0.97 and whole >= 0.2:
                psource = "gps"
            elif cover > 0.97:  # a short GPS span in a long IMU run (a few fixes)
                notes.append(f"GPS speed covers only {100 * whole:.0f} % of the IMU "
                             "recording: no GPS-aided pitch (pitch source 'none')")
            else:
                notes.append(f"GPS speed covers only {100 * cover:.0f} % of the drive: no "
                             "GPS-aided pitch (pitch source 'none')")
    pitch = _PitchModel.build(imu, psource, gps, still, s.pitch_tau_s, t, dt, ref)
    return _Prepared(c=c, s=s, method=method, pitch=pitch, notes=tuple(notes))
