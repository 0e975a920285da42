"""Automatic choices made by a score the data gives, not by a fixed rule.

:func:`choose_velocity` picks the forward-velocity method and pitch source of
``VelocitySettings(method="auto", pitch_source="auto")``: every candidate is fitted
twice with every other GPS fix left out (:func:`heldout_folds`) and scored on the fixes
it did not see: each fix is predicted from its neighbours one second away, so no
stretch of the drive loses its GPS (the stop detection and the GPS-aided pitch keep
working) while the held-out speed never entered the fit. A candidate whose score,
in-sample or held out, is implausible against the drive's speed
(:func:`imunav.quality.check_velocity`) is not chosen; the lowest held-out RMS of the
rest is. When none is plausible the best is kept and the velocity stage is flagged
failed. Without GPS there is nothing to score: 'interp' (the stops alone), said so.

On the Ruggles drive the held-out RMS is 0.39 m/s for ``gps_ls`` with the GPS-aided
pitch (0.38 in-sample), 0.61 with the unit's own pitch, 1.1 without pitch and 1.6 m/s for
``interp``; on the simulated drive 0.19, 0.72, 0.29 and 0.40. (Folds of alternate fixes
regardless of gaps and repeated fixes, tried first, opened gaps of 3-4 s around the
Ruggles puck's 83 repeated fixes, where the GPS-aided pitch switches off: 0.85 m/s for it
there, a score of the folds, not of the method.)

Cost: three velocity fits per GPS-fitted candidate (all GPS, and the two folds), one for
'lab' and 'interp' (they never fit the GPS speed, so their fit with every fix predicts
each of them); the lever arm is iterated only for the chosen one. A one-hour drive at
40 Hz: about 1.2 s on top of the chosen fit's 0.7 s.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .model import GpsData, ImuData
from .quality import QualityLimits, StageQuality, check_velocity, speed_scale_flag

__all__ = ["VelocityCandidate", "VelocityChoice", "velocity_candidates", "heldout_folds",
           "heldout_training",
           "heldout_rms_mps",
           "choose_velocity", "choose_heading", "TILT_SCORE_CUTOFF_HZ", "gyro_consistency_rad", "tilt_sources"]


@dataclass(frozen=True)
class VelocityCandidate:
    """One (method, pitch source) tried by :func:`choose_velocity`, and its scores."""

    method: str
    """'gps_ls', 'interp' or 'lab'."""
    pitch_source: str
    """'gps', 'ypr', 'acc' or 'none'."""
    rms_in_sample_mps: float
    """RMS against the GPS speed with every fix in the fit, m/s."""
    rms_heldout_mps: float
    """RMS on the fixes held out of the fit (two folds of alternate fixes), m/s."""
    level: str
    """'ok', 'doubtful' or 'failed' (:func:`imunav.quality.check_velocity`)."""
    reason: str = ""
    """Why it is not ok, or why it could not run."""

    def to_json(self) -> dict:
        def f(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"method": self.method, "pitch_source": self.pitch_source,
                "rms_in_sample_mps": f(self.rms_in_sample_mps),
                "rms_heldout_mps": f(self.rms_heldout_mps), "level": self.level,
                "reason": self.reason}


@dataclass(frozen=True)
class VelocityChoice:
    """What :func:`choose_velocity` chose, and why."""

    method: str
    pitch_source: str
    candidates: tuple[VelocityCandidate, ...]
    """Every candidate tried, in the order tried."""
    note: str
    """One sentence: the rule and the winner's score."""
    plausible: bool
    """False when no candidate passed the plausibility checks (the best was kept)."""

    @property
    def heldout_rms_mps(self) -> float:
        """Held-out RMS of the chosen candidate, m/s (NaN without GPS)."""
        for c in self.candidates:
            if (c.method, c.pitch_source) == (self.method, self.pitch_source):
                return c.rms_heldout_mps
        return float("nan")

    def to_json(self) -> dict:
        return {"method": self.method, "pitch_source": self.pitch_source, "note": self.note,
                "plausible": self.plausible,
                "candidates": [c.to_json() for c in self.candidates]}


def velocity_candidates(imu: ImuData) -> tuple[tuple[str, str], ...]:
    """(method, pitch source) pairs worth trying on this IMU: ``gps_ls`` with the
    GPS-aided pitch, the unit's own pitch (when recorded), the IMU-only pitch and none;
    ``interp`` and ``lab`` without pitch (their best on the Ruggles drive)."""
    out = [("gps_ls", "gps")]
    if imu.ypr is not None and np.isfinite(imu.ypr[:, 1]).mean() > 0.5:
        out.append(("gps_ls", "ypr"))
    out += [("gps_ls", "acc"), ("gps_ls", "none"), ("interp", "none"), ("lab", "none")]
    return tuple(out)


def heldout_folds(gps: GpsData, *, max_spacing_s: float = 1.5) -> np.ndarray:
    """(M,) int: the fold (0 or 1) each GPS fix is held out in, -1 for fixes never held out.

    A fix may be held out only when it and both neighbours moved (not a repeat of the fix
    before) and both neighbours are within ``max_spacing_s``: removing it then opens a gap
    of two fix periods at most, which the GPS speed interpolation bridges (a longer gap
    switches the GPS-aided pitch off there, and the score would judge the gap instead of
    the method). Eligible fixes alternate between the folds, so no fold holds two
    neighbours. Vectorised (cumulative count)."""
    tg = np.asarray(gps.stamp_s, float)
    m = tg.shape[0]
    e, n = np.asarray(gps.utm_e_m, float), np.asarray(gps.utm_n_m, float)
    rep = np.zeros(m, bool)
    rep[1:] = (np.diff(e) == 0) & (np.diff(n) == 0)
    close = np.diff(tg) < max_spacing_s
    ok = ~rep & np.isfinite(e) & np.isfinite(n)
    ok[1:] &= close & ~rep[:-1]
    ok[:-1] &= close & ~rep[1:]
    if m:
        ok[0] = ok[-1] = False
    return np.where(ok, np.cumsum(ok) % 2, -1)


def heldout_training(gps: GpsData, drive: Any = None
                     ) -> tuple[tuple[GpsData, Any], tuple[GpsData, Any]]:
    """For fold 0 and 1 of :func:`heldout_folds`: (the GPS without that fold's fixes, the
    prepared drive with that GPS or None), computed once for every candidate (the
    drive's IMU answers are shared, :func:`imunav.prepare.with_gps`)."""
    from .prepare import with_gps

    fold = heldout_folds(gps)
    out = []
    for k in (0, 1):
        g = gps.select(np.flatnonzero(fold != k))
        out.append((g, with_gps(drive, g) if drive is not None else None))
    return out[0], out[1]


def heldout_rms_mps(imu: ImuData, gps: GpsData, settings: Any, full: Any, *,
                    drive: Any = None, folds: Any = None) -> float:
    """RMS of the forward velocity of ``settings`` on GPS fixes held out of its fit, m/s:
    two folds of alternate fixes (:func:`heldout_folds`), each predicted by the fit on the
    others. ``full`` is the fit with every fix (its lag-corrected GPS speed is the
    reference). ``drive``: the :class:`imunav.prepare.PreparedDrive` of ``imu`` and
    ``gps``; ``folds``: :func:`heldout_training` of it (computed here when None)."""
    from .velocity import forward_velocity

    lag = float(settings.gps_lag_s or 0.0)
    fold = heldout_folds(gps)
    if folds is None:
        folds = heldout_training(gps, drive)
    # the reference: the full fit's GPS speed at its (lag-corrected) fix times
    t_ref = np.asarray(full.gps_stamp_s, float)
    v_ref = np.asarray(full.gps_speed_mps, float)
    t_fix = np.asarray(gps.stamp_s, float) - lag
    sq, n = 0.0, 0
    for k in (0, 1):
        # 'lab' and 'interp' never fit the GPS speed (GPS only vetoes stops): their fit
        # with every fix is their prediction of any of them (saves two fits each)
        res = full if full.method in ("lab", "interp") else forward_velocity(
            imu, folds[k][0], settings, drive=folds[k][1])
        held = np.isin(t_ref, t_fix[fold == k])
        ok = held & np.isfinite(v_ref) & (t_ref >= res.stamp_s[0]) & (t_ref <= res.stamp_s[-1])
        if ok.any():
            d = np.interp(t_ref[ok], res.stamp_s, res.v_mps) - v_ref[ok]
            sq += float(d @ d)
            n += int(ok.sum())
        res = None  # not alive while the next fold is fitted (memory: ~0.5x the IMU input)
    return math.sqrt(sq / n) if n else float("nan")


def _lateral_check(channels: Any, velocity: Any) -> Any:
    """What :func:`imunav.quality.speed_scale_flag` reads of a dynamics check (w X',
    y''_obs, the samples used), for one candidate velocity: the dynamics check's own
    definitions (:func:`imunav.velocity.dynamics_check`) without its lever-arm fit, which
    the choice does not need (0.16 s of a one-hour drive per candidate)."""
    from types import SimpleNamespace

    from ._signals import _fill_nan, _lowpass
    from .velocity import DynamicsSettings

    ds = DynamicsSettings()
    t = np.asarray(velocity.stamp_s, float)
    vl = _lowpass(_fill_nan(t, np.asarray(velocity.v_mps, float))[0], ds.lowpass_hz,
                  channels.dt_s)
    return SimpleNamespace(used=vl > ds.min_speed_mps, wx_mps2=channels.yaw_rate_rps * vl,
                           ay_obs_mps2=channels.acc_y_mps2)


def choose_velocity(imu: ImuData, gps: GpsData | None, settings: Any, *,
                    mean_speed_mps: float, limits: QualityLimits | None = None,
                    drive: Any = None) -> VelocityChoice:
    """The method and pitch source for the forward velocity (see the module docstring).

    ``settings``: the :class:`imunav.velocity.VelocitySettings` the candidates start from
    (its ``gps_lag_s`` should be set: the latency is then not re-estimated for each fit;
    the lever arm of the settings is used throughout). ``mean_speed_mps``: the drive's
    moving mean GPS speed, for the plausibility limits. ``drive``: the
    :class:`imunav.prepare.PreparedDrive` of ``imu`` and ``gps`` (what every candidate
    shares: stops, GPS speed, pitch reference, w^2, computed once).
    """
    from .errors import ImunavError
    from .velocity import DynamicsSettings, dynamics_channels, forward_velocity

    if gps is None or len(gps) < 6:
        return VelocityChoice("interp", "none", (), "no GPS to score the candidates: "
                              "'interp' (bias from the stops), pitch none", True)
    base = replace(settings, gps_fit_scale=False)
    folds = heldout_training(gps, drive)  # the two training GPS sets, once
    channels = dynamics_channels(imu, DynamicsSettings().lowpass_hz)  # and the IMU's
    cands: list[VelocityCandidate] = []
    # one candidate at a time, each fit with its own preparation, freed before the next:
    # sharing one preparation among the candidates (imunav.velocity.forward_velocities) saves
    # ~0.05 s CPU on a one-hour drive but keeps it alive beside the folds' fits, and the
    # stage then peaked at 5.2x the IMU input (100,000 samples, 40 Hz) against 4.5x
    for method, pitch in velocity_candidates(imu):
        s = replace(base, method=method, pitch_source=pitch)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # the chosen one warns later
                full = forward_velocity(imu, gps, s, drive=drive)
                if (full.method, full.pitch_source) != (method, pitch):
                    cands.append(VelocityCandidate(
                        method, pitch, float("nan"), float("nan"), "failed",
                        f"cannot run here (fell back to {full.method}/{full.pitch_source})"))
                    continue
                held = heldout_rms_mps(imu, gps, s, full, drive=drive, folds=folds)
        except (ImunavError, ValueError, np.linalg.LinAlgError) as err:
            cands.append(VelocityCandidate(method, pitch, float("nan"), float("nan"),
                                           "failed", f"cannot run here: {err}"))
            continue
        q = check_velocity(full, mean_speed_mps, heldout_rms_mps=held, limits=limits)
        # and by the IMU alone: w v against the lateral acceleration (a GPS-fitted velocity
        # follows a wrong GPS speed; this does not)
        scale = speed_scale_flag(_lateral_check(channels, full), limits=limits)
        if scale is not None:
            q = StageQuality("velocity", (*q.flags, scale))
        cands.append(VelocityCandidate(method, pitch, float(full.score.rms_mps), held,
                                       q.level, q.reason))
        full = None  # not alive while the next candidate is fitted (memory: ~0.4x the IMU input)
    scored = [c for c in cands if math.isfinite(c.rms_heldout_mps)]
    if not scored:
        return VelocityChoice("interp", "none", tuple(cands),
                              "no candidate could be scored against GPS: 'interp'", False)
    good = [c for c in scored if c.level == "ok"] or [c for c in scored
                                                        if c.level == "doubtful"]
    pool = good or scored
    best = min(pool, key=lambda c: c.rms_heldout_mps)
    rejected = [c for c in cands if c.level == "failed"]
    note = (f"{best.method} with pitch {best.pitch_source} chosen by the lowest RMS on "
            f"GPS fixes held out of the fit ({best.rms_heldout_mps:.2f} m/s; in-sample "
            f"{best.rms_in_sample_mps:.2f} m/s) among {len(scored)} candidates")
    if not good:
        note = ("NO PLAUSIBLE FORWARD VELOCITY: every candidate is far off the GPS speed "
                "(the IMU's forward axis, its units or the GPS speed may be wrong); the least "
                "bad kept: " + note)
    elif rejected:
        note += "; not chosen as implausible: " + ", ".join(
            f"{c.method}/{c.pitch_source}" + (f" ({c.rms_heldout_mps:.1f} m/s held out)"
                                              if math.isfinite(c.rms_heldout_mps) else "")
            for c in rejected)
    return VelocityChoice(best.method, best.pitch_source, tuple(cands), note, bool(good))


# --------------------------------------------------------------------------- heading


HEADING_CANDIDATES = ("acf", "cf", "mag")
"""Headings with an absolute reference the dead reckoning may use (the integrated gyro
drifts without bound, the low-pass branch lags)."""


def choose_heading(heading: Any, candidates: tuple[str, ...] = HEADING_CANDIDATES
                   ) -> tuple[str, str]:
    """(key, sentence): the heading estimate of a :class:`imunav.heading.HeadingResult`
    with the lowest RMS against the GPS course among ``candidates`` (none of them is
    fitted to the course, so the score is not in-sample); ties keep the earlier one
    (the adaptive filter first). Without scores: 'acf'."""
    scores = getattr(heading, "scores", {}) or {}
    rms = {k: float(scores[k].rms_deg) for k in candidates
           if k in scores and math.isfinite(scores[k].rms_deg)}
    if not rms:
        return "acf", "no GPS course to score the headings: the adaptive filter (acf)"
    low = min(rms.values())
    key = next(k for k, v in rms.items() if v <= low + 1e-6)  # the first of equal ones
    return key, (f"dead-reckoning heading {key} chosen by the lowest RMS against the GPS "
                 "course (" + ", ".join(f"{k} {v:.1f} deg" for k, v in rms.items()) + ")")


# --------------------------------------------------------------------------- tilt


TILT_SCORE_CUTOFF_HZ = 0.003
"""High-pass cut-off of :func:`gyro_consistency_rad`, Hz: slower than the gyro's bias
drift is left out, faster (hills, turns: tens of seconds) kept."""


def gyro_consistency_rad(stamp_s: np.ndarray, yaw_mag_rad: np.ndarray,
                         yaw_gyro_rad: np.ndarray, *,
                         cutoff_hz: float = TILT_SCORE_CUTOFF_HZ) -> float:
    """RMS of the magnetometer yaw minus the integrated gyro yaw, high-passed at
    ``cutoff_hz`` (zero-phase, first order), rad: how much the magnetometer heading moves
    where the gyro says the car did not turn. The gyro is precise over a minute and
    knows nothing of the field, so an error of the levelling (a tilt taken for a turn on
    a slope) shows here; its slow drift is filtered out. Needs no GPS.

    On the simulated drives it ranks the tilt sources as their error against the truth
    does (graded 5 %: 2.52 deg unlevelled, 1.07 with the unit's pitch and roll, 0.84 with
    the GPS-aided pitch; truth errors 2.57, 1.14, 0.91)."""
    from .filters import lowpass, unwrap
    from .units import wrap_rad

    t = np.asarray(stamp_s, float)
    d = wrap_rad(np.asarray(yaw_mag_rad, float) - np.asarray(yaw_gyro_rad, float))
    ok = np.isfinite(d) & np.isfinite(t)
    if ok.sum() < 10:
        return float("nan")
    t, d = t[ok], unwrap(d[ok])
    dt = np.diff(t)
    fs = 1.0 / float(np.median(dt[dt > 0])) if (dt > 0).any() else 1.0
    if cutoff_hz >= fs / 2:
        return float("nan")
    hp = d - lowpass(d, fs, cutoff_hz, zero_phase=True)
    return float(np.sqrt(np.mean(hp * hp)))


def tilt_sources(imu: ImuData, gps: GpsData | None, *, gps_lag_s: float = 0.0
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Candidate (roll, pitch) series, rad (N,) each, for levelling the magnetometer.

    ``ypr``: the unit's own (when recorded); ``acc``: the accelerometer (the car's own
    accelerations taken for tilt); ``gps``: the GPS-aided pitch of the velocity stage
    (:func:`imunav.velocity.pitch_from_imu`, the car's acceleration from the GPS speed
    taken out), about its median over the drive (a 2-D calibration on level circles
    already absorbed the constant part: mounting pitch, accelerometer bias), with the
    unit's roll (the accelerometer's without it). ``gps_lag_s``: the GPS latency, s."""
    from .calibration import roll_pitch
    from .errors import ImunavError
    from .velocity import pitch_from_imu

    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    ypr = imu.ypr
    if ypr is not None and np.isfinite(ypr[:, 1:]).mean() > 0.5:
        out["ypr"] = roll_pitch(imu, source="ypr")
    out["acc"] = roll_pitch(imu, source="acc")
    if gps is not None and len(gps) >= 3:
        g = gps if not gps_lag_s else replace(
            gps, stamp_s=np.asarray(gps.stamp_s, float) - float(gps_lag_s))
        try:
            pitch, src = pitch_from_imu(imu, source="gps", gps=g)
        except ImunavError:
            src = ""
        if src == "gps" and np.isfinite(pitch).any():
            roll = out["ypr"][0] if "ypr" in out else out["acc"][0]
            out["gps"] = (roll, pitch - float(np.nanmedian(pitch)))
    return out
