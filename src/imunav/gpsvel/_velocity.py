"""GPS velocity and course over ground from the UTM track (:func:`gps_velocity`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geo import meridian_convergence_rad
from ..model import GpsData

__all__ = ["GpsVelocity", "gps_velocity", "gps_speed_at"]


@dataclass(frozen=True, eq=False)
class GpsVelocity:
    """Velocity at each GPS fix (length M, aligned with the input fixes)."""

    stamp_s: np.ndarray
    """(M,) UNIX seconds of the fixes."""
    vel_e: np.ndarray
    """(M,) east velocity, m/s (NaN where it cannot be computed)."""
    vel_n: np.ndarray
    """(M,) north velocity, m/s (NaN where it cannot be computed)."""
    speed_mps: np.ndarray
    """(M,) horizontal speed, m/s."""
    course_rad: np.ndarray
    """(M,) course over ground, radians clockwise from true north, wrapped to (-pi, pi]."""
    repeated: np.ndarray
    """(M,) bool: the fix repeats the previous position (no new solution)."""


def _convergence_rad(gps: GpsData) -> np.ndarray:
    """Meridian convergence (grid north relative to true north) at every fix, radians
    (0 where the position is unknown)."""
    if len(gps) == 0 or gps.utm_zone <= 0:
        return np.zeros(len(gps))
    south = bool(np.nanmedian(gps.lat_deg) < 0)
    conv = meridian_convergence_rad(gps.lat_deg, gps.lon_deg, gps.utm_zone, south)
    return np.nan_to_num(conv, nan=0.0)


def gps_velocity(gps: GpsData, *, max_gap_s: float = 3.5) -> GpsVelocity:
    """Velocity and course of every fix by central differences of the UTM track.

    M-sized work (a fix a second): every stage that needs it computes it from its GPS
    record; the analysis keeps the one of the recorded fixes in the prepared drive
    (:attr:`imunav.prepare.PreparedDrive.gps_vel`)."""
    return _gps_velocity(gps, max_gap_s=max_gap_s)


def _gps_velocity(gps: GpsData, *, max_gap_s: float) -> GpsVelocity:
    t = np.array(gps.stamp_s, float)
    e = np.asarray(gps.utm_e_m, float)
    n = np.asarray(gps.utm_n_m, float)
    m = t.shape[0]
    repeated = np.zeros(m, bool)
    if m >= 2:
        repeated[1:] = (np.diff(e) == 0) & (np.diff(n) == 0)
    # Keep the first of each run of repeated fixes; a car standing still repeats too, which
    # correctly gives zero speed between the kept fixes around it.
    keep = ~repeated & np.isfinite(e) & np.isfinite(n)
    tk, ek, nk = t[keep], e[keep], n[keep]
    ve = np.full(m, np.nan)
    vn = np.full(m, np.nan)
    if tk.shape[0] >= 2:
        # np.gradient does second-order central differences on non-uniform spacing.
        vek = np.gradient(ek, tk)
        vnk = np.gradient(nk, tk)
        # a long gap on either side breaks the difference
        dt = np.diff(tk)
        bad = np.zeros(tk.shape[0], bool)
        big = dt > max_gap_s
        bad[:-1] |= big
        bad[1:] |= big
        vek[bad] = np.nan
        vnk[bad] = np.nan
        # interpolate onto every fix (repeated fixes get the velocity of their time)
        ok = np.isfinite(vek)
        if ok.sum() >= 2:
            ve = np.interp(t, tk[ok], vek[ok], left=np.nan, right=np.nan)
            vn = np.interp(t, tk[ok], vnk[ok], left=np.nan, right=np.nan)
            # no interpolation across gaps
            idx = np.searchsorted(tk, t)
            idx = np.clip(idx, 1, tk.shape[0] - 1)
            across = (tk[idx] - tk[idx - 1]) > max_gap_s
            ve[across] = np.nan
            vn[across] = np.nan
    speed = np.hypot(ve, vn)
    course_grid = np.arctan2(ve, vn)
    course = course_grid + _convergence_rad(gps)
    course = np.pi - np.mod(np.pi - course, 2 * np.pi)
    return GpsVelocity(
        stamp_s=t, vel_e=ve, vel_n=vn, speed_mps=speed, course_rad=course, repeated=repeated
    )


def gps_speed_at(stamp_s: np.ndarray, gps: GpsData, *, max_gap_s: float = 3.5) -> np.ndarray:
    """GPS ground speed interpolated to ``stamp_s``, m/s (NaN outside or across gaps).

    Uses the receiver's RMC/VTG speed where at least half of the fixes have it, otherwise
    the speed from :func:`imunav.gpsvel.gps_velocity` (central differences on UTM). Runs
    of three or more identical fixes (a puck's static hold while the car stands) count
    as zero speed where the differences give none. The speed at the IMU stamps of a drive
    is computed once, in :attr:`imunav.prepare.PreparedDrive.gps_speed_imu_mps`.
    """
    return _gps_speed_at(stamp_s, gps, max_gap_s)


def _gps_speed_at(stamp_s, gps: GpsData, max_gap_s: float) -> np.ndarray:
    tg = np.asarray(gps.stamp_s, float)
    rmc = np.asarray(gps.speed_mps, float)
    if tg.size and np.isfinite(rmc).mean() >= 0.5:
        speed = rmc
    else:
        gv = gps_velocity(gps, max_gap_s=max_gap_s)
        speed = gv.speed_mps.copy()
        rep = gv.repeated
        # i repeats i-1 and i+1 repeats i: the middle of a run of >= 3 identical fixes
        held = np.zeros(rep.shape[0], bool)
        if rep.shape[0] >= 3:
            r2 = rep[1:-1] & rep[2:]
            held[1:-1] = r2
            held[:-2] |= r2
            held[2:] |= r2
        speed[held & ~np.isfinite(speed)] = 0.0
    ok = np.isfinite(speed) & np.isfinite(tg)
    out = np.full(np.shape(stamp_s), np.nan)
    if ok.sum() < 2:
        return out
    tk, sk = tg[ok], speed[ok]
    out = np.interp(stamp_s, tk, sk, left=np.nan, right=np.nan)
    idx = np.clip(np.searchsorted(tk, stamp_s), 1, tk.size - 1)
    out[(tk[idx] - tk[idx - 1]) > max_gap_s] = np.nan
    return out
