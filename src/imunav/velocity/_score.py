"""The velocity against GPS: scores, the moving mean speed, the GPS lag from the speed."""

from __future__ import annotations

import numpy as np

from ..gpsvel import latency_from_speed
from ._settings import VelocityScore

__all__ = ["moving_mean_speed_mps", "score_vs_gps", "estimate_gps_lag"]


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
