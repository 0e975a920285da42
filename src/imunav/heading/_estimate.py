"""The one call: every heading estimate of a drive, scored against the GPS course (:func:`estimate_headings`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..calibration import MagCalibration, level_field, roll_pitch
from ..errors import InsufficientDataError
from ..filters import (
    FilterKind,
    moving_average,
)
from ..gpsvel import (
    antenna_from_course,
    estimate_gps_latency,
)
from ..model import GpsData, ImuData
from ..units import wrap_rad
from ._angles import _circ_mean, _circ_ref, _gradient, _wrap_about, _wrapped_difference
from ._complementary import (
    _adaptive_e,
    _complementary_e,
    _disturbance_weights,
    _fill,
    _mag_minus_gyro,
    _unwrap,
)
from ._score import (
    GpsCourse,
    HeadingScore,
    _AngleAt,
    _offset,
    _score,
    _sorted_finite,
    _turn_rate_at,
    _window,
    gps_course,
)
from ._yaw import _gyro_bias, gyro_yaw, mag_yaw, nominal_rate, reanchor_after_gaps

__all__ = ["HeadingSettings", "HeadingResult", "estimate_headings"]


AUTO_CUTOFFS_HZ: tuple[float, ...] = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
"""Cut-offs tried by ``cutoff="auto"``."""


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
    tilt_compensate: bool | Literal["auto"] = "auto"
    """Level the field with roll/pitch before atan2: True (the unit's ypr if recorded,
    else the accelerometer), False, or 'auto': unlevelled, or levelled with the unit's
    ypr, the accelerometer or the GPS-aided pitch (:func:`imunav.selection.tilt_sources`),
    whichever makes the magnetometer heading most consistent with the gyro
    (:func:`imunav.selection.gyro_consistency_rad`). On the simulated drive with 5 %
    grades: 2.6 deg RMS off the truth unlevelled, 1.1 with the unit's ypr, 0.9 chosen
    (GPS-aided pitch); on the flat Ruggles drive it keeps the unlevelled field."""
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
            from ..magmodel import earth_field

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
            from ..magmodel import earth_field

            i = int(ok[0])
            return earth_field(float(gps.lat_deg[i]), float(gps.lon_deg[i]),
                               float(gps.stamp_s[i])).inclination_rad
    return float(np.radians(67.0))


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
        from ..calibration import identity_calibration

        calibration = identity_calibration()
        notes.append("no magnetometer calibration: the raw field is used")
    t = np.asarray(imu.stamp_s, float)
    if t.shape[0] < 10:
        raise InsufficientDataError(f"heading: only {t.shape[0]} IMU samples (need >= 10)")
    if not imu.has_mag:
        raise InsufficientDataError("heading: the IMU stream has no magnetometer samples")
    fs = nominal_rate(t)
    gz = np.asarray(imu.gyro_b, float)[:, 2]
    if s.gyro_bias == "auto":
        bias, still = _gyro_bias(t, fs, imu.gyro_b, imu.acc_b)
        bias_note = f"gyro z bias {np.degrees(bias) * 3600:.1f} deg/h from {still:.0f} s stationary"
    else:
        bias = float(s.gyro_bias or 0.0)
        bias_note = ""
    gz_b = gz - bias
    yaw_rel = gyro_yaw(t, gz, 0.0, bias_rad_s=bias, max_gap_s=s.max_gap_s)
    mag = np.asarray(imu.mag_b, float)
    field_in = mag
    roll = pitch = None
    if calibration.tilt_compensated:
        roll, pitch = roll_pitch(imu)
        field_in = level_field(mag, roll, pitch)
    corr = calibration.apply(field_in)
    decl, decl_src = _declination(gps, s)
    level_notes: list[str] = []

    def levelled_yaw(r: np.ndarray, p: np.ndarray) -> np.ndarray:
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
            level_notes[:] = [f"tilt compensation with a virtual body-z field (dip "
                              f"{np.degrees(dip):.1f} deg): the 2-D calibration leaves z "
                              "unknown"]
        return mag_yaw(lev, roll=r, pitch=p)

    tilt_on = s.tilt_compensate is True and not calibration.tilt_compensated
    yaw_m = None
    if s.tilt_compensate == "auto" and not calibration.tilt_compensated:
        # levelled or not, and with which roll/pitch: the data's score (the magnetometer's
        # consistency with the gyro), not a rule
        from ..selection import gyro_consistency_rad, tilt_sources

        lag = s.gps_latency_s if isinstance(s.gps_latency_s, float | int) else 0.0
        cands = {"none": (None, None), **tilt_sources(imu, gps, gps_lag_s=float(lag))}
        yaws = {k: (mag_yaw(corr) if k == "none" else levelled_yaw(*rp))
                for k, rp in cands.items()}
        scores = {k: gyro_consistency_rad(t, y, yaw_rel) for k, y in yaws.items()}
        finite = {k: v for k, v in scores.items() if np.isfinite(v)}
        key = min(finite, key=finite.get) if finite else "none"
        notes.append(f"tilt compensation: {key} (auto, by the magnetometer's consistency "
                     "with the gyro, high-passed RMS: " + ", ".join(
                         f"{k} {np.degrees(v):.2f} deg" for k, v in scores.items()) + ")")
        yaw_m = yaws[key]
        if key != "none":
            tilt_on = True
            roll, pitch = cands[key]
        else:
            level_notes.clear()
    elif tilt_on:
        roll, pitch = roll_pitch(imu)
    raw_level = tilt_on or (s.tilt_compensate is True and roll is not None)
    yaw_raw = mag_yaw(mag, roll=roll, pitch=pitch) if raw_level else mag_yaw(mag)
    if yaw_m is None:
        yaw_m = levelled_yaw(roll, pitch) if tilt_on else mag_yaw(corr)
    notes.extend(level_notes)
    if bias_note:
        notes.append(bias_note)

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
        if roll is not None and pitch is not None and tilt_on:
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
