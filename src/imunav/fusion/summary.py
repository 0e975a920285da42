"""The fusion's numbers as a reader checks them against its own data, and its tables.

* position RMS against the GPS: the antenna position the filter predicts at each used
  fix's time of validity against the fix, horizontal, m;
* heading RMS against the GPS course: the car's yaw against the course over ground where
  the GPS moves faster than 3 m/s (the course is meaningless slower), degrees;
* a plausibility verdict (``quality``): 'ok', or 'doubtful' with the reason when a check
  fails (many fixes rejected by the gate, a heading far from the course, a mounting that
  could not be estimated).
"""

from __future__ import annotations

import numpy as np

from ..units import wrap_rad
from .core import FusionResult
from .ekf import FIX_USED
from .outages import OutageResult
from .states import E_BA, E_BG, E_GB, STATE_NAMES, X_BA, X_BG, X_GB, X_LEVER, X_SA, X_SG
from .strapdown import quat_to_mat, rotated_euler

__all__ = ["FUSED_COLUMNS", "fusion_summary", "fused_table", "states_table"]

FUSED_COLUMNS = ("t", "stamp", "lat_deg", "lon_deg", "alt_m", "utm_e_m", "utm_n_m",
                 "v_e_mps", "v_n_mps", "v_u_mps", "yaw_deg", "pitch_deg", "roll_deg",
                 "sigma_h_m", "sigma_yaw_deg", "gps_used")
"""Columns of ``fused.csv`` (one row per IMU sample)."""


def _gps_course(res: FusionResult, gps) -> tuple[np.ndarray, np.ndarray]:
    """(fix times s since the first IMU sample, true course rad) where the GPS moves
    faster than 3 m/s."""
    from ..gpsvel import gps_velocity

    course = np.asarray(gps.course_rad, float)
    speed = np.asarray(gps.speed_mps, float)
    if not np.isfinite(course).any():
        gv = gps_velocity(gps)
        course, speed = np.asarray(gv.course_rad), np.asarray(gv.speed_mps)
    ok = np.isfinite(course) & (speed > 3.0) & np.isfinite(res.fix_t_s)
    return res.fix_t_s[ok], course[ok]


def _car_yaw_at(res: FusionResult, t_q: np.ndarray) -> np.ndarray:
    """The car's yaw at times ``t_q``, linear between the two IMU samples around each
    (across the +/-pi wrap), from those samples' attitude alone (as ``np.interp`` of the
    unwrapped IMU-rate yaw, without it)."""
    t = res.t_s
    tq = np.clip(t_q, t[0], t[-1])
    j = np.clip(np.searchsorted(t, tq, side="right"), 1, t.size - 1)
    m = j.size
    y = rotated_euler(res.q_nb[np.concatenate([j - 1, j])], res.mounting.mat_vb)[:, 0]
    ya = y[:m]
    yb = ya + wrap_rad(y[m:] - ya)
    return ya + (yb - ya) / (t[j] - t[j - 1]) * (tq - t[j - 1])


def fusion_summary(res: FusionResult, gps, outages: OutageResult | None = None) -> dict:
    """The numbers of ``fuse.json`` / ``metrics.json`` ``fusion.*``."""
    pb = res.problem
    used = res.fix_status == FIX_USED
    pos_rms = float("nan")
    if used.any():
        tf = pb.fix_t_s[used]
        p = np.stack([np.interp(tf, res.t_s, res.pos_n_m[:, k]) for k in range(3)], 1)
        q = np.stack([np.interp(tf, res.t_s, res.q_nb[:, k]) for k in range(4)], 1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        i = np.clip(np.searchsorted(pb.t_s[pb.epoch_idx], tf) - 1, 0, len(res.states) - 1)
        lever = res.states[i, X_LEVER:X_LEVER + 3]
        ant = p + np.einsum("nij,nj->ni", quat_to_mat(q), lever)
        d = ant[:, :2] - pb.fix_pos_n_m[used, :2]
        pos_rms = float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))
    tc, course = _gps_course(res, gps)
    head_rms = float("nan")
    if tc.size:
        yaw = _car_yaw_at(res, tc)
        head_rms = float(np.degrees(np.sqrt(np.mean(wrap_rad(yaw - course) ** 2))))
    counts = res.fix_counts
    reasons = []
    tested = counts["used"] + counts["rejected"]
    if tested and counts["rejected"] > 0.2 * tested:
        reasons.append(f"{counts['rejected']} of {tested} GPS fixes failed the innovation "
                       "gate")
    if np.isfinite(head_rms) and head_rms > 5.0:
        reasons.append(f"the heading is {head_rms:.1f} deg RMS from the GPS course")
    if res.mounting.source == "assumed":
        reasons.append("the mounting could not be estimated")
    if np.isfinite(pos_rms) and pos_rms > 10.0:
        reasons.append(f"the track is {pos_rms:.1f} m RMS from the GPS fixes")
    ypr = res.mount_ypr_deg
    sig = res.states_sigma[0 if res.smoothed else -1]
    x = res.states[0 if res.smoothed else -1]
    out = {
        "quality": "doubtful" if reasons else "ok",
        "quality_reason": "; ".join(reasons),
        "position_rms_vs_gps_m": pos_rms,
        "heading_rms_vs_gps_course_deg": head_rms,
        "smoothed": res.smoothed,
        "fixes": counts,
        "gps_latency_s": res.latency_s,
        "mounting": {"source": res.mounting.source, "roll_deg": float(ypr[2]),
                     "pitch_deg": float(ypr[1]), "yaw_deg": float(ypr[0]),
                     "pitch_sigma_deg": float(np.degrees(res.mount_sigma_rad[0])),
                     "yaw_sigma_deg": float(np.degrees(res.mount_sigma_rad[1]))},
        "gyro_bias_degph": (np.degrees(x[X_BG:X_BG + 3]) * 3600).tolist(),
        "gyro_bias_sigma_degph": (np.degrees(sig[E_BG:E_BG + 3]) * 3600).tolist(),
        "acc_bias_mps2": x[X_BA:X_BA + 3].tolist(),
        "acc_bias_sigma_mps2": sig[E_BA:E_BA + 3].tolist(),
        "gps_error_m": x[X_GB:X_GB + 2].tolist(),
        "gps_error_sigma_m": sig[E_GB:E_GB + 2].tolist(),
        "alignment": {"yaw_deg": float(np.degrees(res.alignment.yaw_rad)),
                      "pitch_deg": float(np.degrees(res.alignment.pitch_rad)),
                      "roll_deg": float(np.degrees(res.alignment.roll_rad)),
                      "static_s": res.alignment.static_s,
                      "fixes_used": res.alignment.fixes_used,
                      "yaw_residual_mps": res.alignment.yaw_residual_mps},
        "magnetometer": res.magnetometer.to_json(),
        **_scale_factors(res, x, sig),
        "notes": list(res.notes),
    }
    if outages is not None:
        out["outages"] = outages.to_json()
        out["outage_median_m"] = {f"{s.duration_s:g}": (float(np.median(s.error_m))
                                                        if s.windows else None)
                                  for s in outages.stats}
        out["outage_imu_only_median_m"] = {
            f"{s.duration_s:g}": (float(np.median(s.imu_only_error_m)) if s.windows else None)
            for s in outages.stats}
    return _finite(out)


def _scale_factors(res: FusionResult, x: np.ndarray, sig: np.ndarray) -> dict:
    """The scale-factor estimates in ppm with 1-sigma (empty when not estimated)."""
    i = res.layout.scale
    if i < 0:
        return {}
    return {"gyro_scale_ppm": (x[X_SG:X_SG + 3] * 1e6).tolist(),
            "gyro_scale_sigma_ppm": (sig[i:i + 3] * 1e6).tolist(),
            "acc_scale_ppm": (x[X_SA:X_SA + 3] * 1e6).tolist(),
            "acc_scale_sigma_ppm": (sig[i + 3:i + 6] * 1e6).tolist()}


def _finite(d):
    if isinstance(d, dict):
        return {k: _finite(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_finite(v) for v in d]
    if isinstance(d, float) and not np.isfinite(d):
        return None
    return d


def fused_table(res: FusionResult) -> tuple[tuple[str, ...], np.ndarray]:
    """(columns, (N, 16) array) of ``fused.csv``."""
    v = res.vel_n_mps
    lat, lon, alt = res.geodetic()
    car = np.degrees(res.car_ypr_rad)
    cols = [res.t_s, res.stamp_s, lat, lon, alt, res.utm_e_m, res.utm_n_m, v[:, 1], v[:, 0],
            -v[:, 2], car[:, 0], car[:, 1], car[:, 2], res.sigma_h_m,
            np.degrees(res.sigma_yaw_rad), res.gps_used.astype(float)]
    return FUSED_COLUMNS, np.stack(cols, axis=1)


def states_table(res: FusionResult) -> tuple[tuple[str, ...], np.ndarray]:
    """(columns, (E, k) array) of ``states.csv``: at every filter epoch the biases, the
    GPS error, the mounting and the lever arm, each with its 1-sigma."""
    lay = res.layout
    x, s = res.states, res.states_sigma
    names = ["t", "stamp"]
    cols = [res.epoch_t_s, res.epoch_t_s + (res.stamp_s[0] - res.t_s[0])]
    blocks = [("bg", X_BG, E_BG, 3), ("ba", X_BA, E_BA, 3), ("gb", X_GB, E_GB, 2)]
    if lay.scale >= 0:
        blocks += [("sg", X_SG, lay.scale, 3), ("sa", X_SA, lay.scale + 3, 3)]
    for key, xi, ei, k in blocks:
        for j in range(k):
            names += [STATE_NAMES[key][j], STATE_NAMES[key][j] + "_sigma"]
            cols += [x[:, xi + j], s[:, ei + j]]
    ypr = res.mount_ypr_deg
    nan = np.full(x.shape[0], np.nan)
    for j, nm in ((2, "mount_roll_deg"), (1, "mount_pitch_deg"), (0, "mount_yaw_deg")):
        names += [nm, nm + "_sigma"]
        sig = nan
        if lay.mount >= 0 and j < 2:
            sig = np.degrees(s[:, lay.mount + (1 - j)])
        cols += [np.full(x.shape[0], ypr[j]), sig]
    for j in range(3):
        nm = STATE_NAMES["lever"][j]
        names += [nm, nm + "_sigma"]
        cols += [x[:, X_LEVER + j], s[:, lay.lever + j] if lay.lever >= 0 else nan]
    return tuple(names), np.stack(cols, axis=1)
