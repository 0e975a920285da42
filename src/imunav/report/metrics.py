"""Every number of the report, as one nested dict (``metrics.json``).

:func:`collect_metrics` reads an :class:`imunav.analyze.Analysis` and returns plain
Python (floats, ints, strings, lists; NaN becomes ``None`` in the JSON). The report's
sentences and tables are generated from this dict, so ``metrics.json`` holds every
number the report shows. Units are in the key names (``_deg``, ``_gauss``, ``_mps``,
``_m``, ``_s``, ``_pct``); headings compared with the GPS course are in true north.

Keys guaranteed when the stage ran: ``calibration.hard_iron_gauss`` ([x, y] for the 2-D
model, [x, y, z] for 3-D), ``calibration.soft_iron`` (matrix),
``heading.<estimate>.rms_vs_gps_course_deg``, ``velocity.rms_vs_gps_mps``,
``dead_reckoning.time_within_2m_s``, ``dead_reckoning.lever_arm_m``.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from .._version import __version__
from ..units import GAUSS_PER_TESLA, wrap_rad

__all__ = ["collect_metrics", "to_json_text", "summary_lines", "HEADING_LABELS", "fmt",
           "deadreckon_heading_label", "MEAN_SPEED_DEFINITION"]

HEADING_LABELS = {
    "mag_raw": "magnetometer, raw",
    "mag": "magnetometer, calibrated",
    "gyro": "integrated gyro",
    "lowpass_mag": "low-pass magnetometer (CF branch, lags)",
    "cf": "complementary filter",
    "acf": "adaptive complementary filter",
    "imu": "the VN-100's own yaw",
    "madgwick": "Madgwick AHRS",
    "mahony": "Mahony AHRS",
    "acf_test": "adaptive CF, test half",
    "acf+offset_test": "adaptive CF + mounting offset, test half",
    "acf+offset_insample": "adaptive CF + offset fitted in-sample",
    "cf_test": "complementary filter, test half",
    "cf+offset_test": "CF + mounting offset, test half",
    "cf+offset_insample": "CF + offset fitted in-sample",
    "acf_no_latency": "adaptive CF, GPS stamps as recorded",
}
"""Estimate key -> human name."""


def deadreckon_heading_label(a: Any) -> str:
    """The name of the heading the dead reckoning actually used (from the result, e.g.
    'adaptive complementary filter'), '' when it did not run."""
    key = getattr(a, "deadreckon_heading", "") or ""
    return HEADING_LABELS.get(key, key)


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def fmt(x: Any, spec: str = ".2f", missing: str = "n/a") -> str:
    """A number formatted for a sentence, or ``missing`` for None/NaN."""
    v = _num(x)
    return missing if v is None else format(v, spec)


def _clean(obj: Any) -> Any:
    """JSON-ready: numpy to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    return obj


def to_json_text(metrics: dict) -> str:
    """``metrics.json`` text (strict JSON: no NaN)."""
    return json.dumps(_clean(metrics), indent=2, allow_nan=False) + "\n"


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _recording(rec: Any) -> dict:
    streams = [s.to_json() for s in rec.streams]
    return {"sources": list(rec.sources), "streams": streams, "warnings": list(rec.warnings),
            "imu_samples": len(rec.imu) if rec.imu is not None else 0,
            "gps_fixes": len(rec.gps) if rec.gps is not None else 0}


def _heading(a: Any) -> dict:
    out: dict[str, Any] = {}
    h = a.heading
    if h is None:
        return out
    for name, sc in h.scores.items():
        out[name] = {"rms_vs_gps_course_deg": sc.rms_deg, "mean_vs_gps_course_deg": sc.mean_deg,
                     "std_vs_gps_course_deg": sc.std_deg, "p95_abs_vs_gps_course_deg": sc.p95_deg,
                     "n_fixes": sc.n, "note": sc.note}
    for name, res in (a.ahrs or {}).items():
        sc = res.score
        if sc is not None:
            out[name] = {"rms_vs_gps_course_deg": sc.rms_deg,
                         "mean_vs_gps_course_deg": sc.mean_deg,
                         "std_vs_gps_course_deg": sc.std_deg,
                         "p95_abs_vs_gps_course_deg": sc.p95_deg, "n_fixes": sc.n,
                         "note": sc.note}
    # the figures' own numbers (so that metrics.json holds every number of the report)
    d_raw = wrap_rad(np.asarray(h.yaw_mag_raw, float) - np.asarray(h.yaw_mag, float))
    out["raw_vs_calibrated_mean_abs_diff_deg"] = float(np.degrees(np.nanmean(np.abs(d_raw))))
    out["gyro_minus_mag_at_end_deg"] = float(np.degrees(wrap_rad(h.yaw_gyro[-1] - h.yaw_mag[-1])))
    hp = np.asarray(h.yaw_highpass_gyro, float)
    out["highpass_gyro_max_abs_deg"] = (float(np.degrees(np.nanmax(np.abs(hp))))
                                        if np.isfinite(hp).any() else None)
    out["cutoff_hz"] = h.cutoff_hz
    out["time_constant_s"] = (1.0 / (2.0 * math.pi * h.cutoff_hz)
                              if h.cutoff_hz and math.isfinite(h.cutoff_hz) else None)
    out["gyro_bias_deg_per_h"] = math.degrees(h.gyro_bias_rad_s) * 3600.0
    out["mounting_offset_deg"] = math.degrees(h.mounting_offset_rad)
    out["disturbed_fraction"] = float(1.0 - np.mean(h.mag_weight))
    out["declination_deg"] = math.degrees(h.declination_rad)
    out["gps_latency_s"] = float(getattr(h, "gps_latency_s", 0.0))
    out["min_speed_mps"] = h.truth.min_speed_mps if h.truth is not None else None
    out["notes"] = list(h.notes)
    scored = {k: v["rms_vs_gps_course_deg"] for k, v in out.items()
              if isinstance(v, dict) and _num(v.get("rms_vs_gps_course_deg")) is not None
              and not any(x in k for x in ("_test", "_insample"))}
    # The recommendation is among the estimates with an absolute reference: the integrated
    # gyro drifts without bound and the low-pass branch lags, whatever they score here.
    absolute = {k: v for k, v in scored.items() if k not in ("gyro", "lowpass_mag", "mag_raw")}
    if absolute:
        best = min(absolute, key=absolute.get)
        out["best_estimate"] = best
        out["best_rms_vs_gps_course_deg"] = absolute[best]
    if scored:
        low = min(scored, key=scored.get)
        out["lowest_rms_estimate"] = low
        out["lowest_rms_vs_gps_course_deg"] = scored[low]
    return out


def _gps(a: Any) -> dict:
    g = a.driving.gps
    if g is None or len(g) == 0:
        return {"available": False}
    gv = a.gps_vel
    out: dict[str, Any] = {"available": True, "fixes": len(g),
                           "duration_s": float(g.stamp_s[-1] - g.stamp_s[0])}
    de = np.diff(g.utm_e_m)
    dn = np.diff(g.utm_n_m)
    step = np.hypot(de, dn)
    out["distance_m"] = float(np.nansum(step))
    out["loop_closure_m"] = float(np.hypot(g.utm_e_m[-1] - g.utm_e_m[0],
                                           g.utm_n_m[-1] - g.utm_n_m[0]))
    if gv is not None:
        sp = np.asarray(gv.speed_mps, float)
        # one definition of "mean speed" in the whole report (GPS and datasheet sections)
        out["mean_speed_mps"] = a.mean_speed_mps
        out["mean_speed_definition"] = MEAN_SPEED_DEFINITION
        out["max_speed_mps"] = float(np.nanmax(sp)) if np.isfinite(sp).any() else None
        out["repeated_fixes"] = int(np.sum(gv.repeated))
    out["utm_zone"] = f"{g.utm_zone}{g.utm_band}"
    return out


def _velocity(a: Any) -> dict:
    v = a.velocity
    if v is None:
        return {}
    out = {
        "rms_vs_gps_mps": v.score.rms_mps, "mean_vs_gps_mps": v.score.mean_mps,
        "max_abs_vs_gps_mps": v.score.max_abs_mps, "n_fixes": v.score.n,
        "raw_rms_vs_gps_mps": v.score_raw.rms_mps, "raw_mean_vs_gps_mps": v.score_raw.mean_mps,
        "raw_max_abs_vs_gps_mps": v.score_raw.max_abs_mps,
        "raw_final_mps": float(v.v_raw_mps[-1]), "method": v.method,
        "pitch_source": v.pitch_source, "scale": v.scale, "n_stops": v.n_stops,
        "stationary_fraction": float(np.mean(v.stationary)),
        "mean_bias_mps2": float(np.nanmean(v.bias_mps2)),
        "in_sample": v.method == "gps_ls",
        "warnings": list(v.warnings),
        "heldout_rms_vs_gps_mps": getattr(a, "velocity_heldout_rms_mps", float("nan")),
    }
    choice = getattr(a, "velocity_choice", None)
    if choice is not None:
        out["choice"] = choice.to_json()
    if a.gps_vel is not None:
        sp = np.asarray(a.gps_vel.speed_mps, float)
        vi = np.interp(a.gps_vel.stamp_s, v.stamp_s, v.v_mps, left=np.nan, right=np.nan)
        mov = np.isfinite(sp) & np.isfinite(vi) & (sp > 1.0)
        if mov.any():
            out["rms_vs_gps_moving_mps"] = _rms(vi[mov] - sp[mov])
    return out


def _dynamics(a: Any) -> dict:
    d = a.dynamics
    if d is None:
        return {}
    return {"correlation": d.correlation, "rms_diff_mps2": d.rms_diff_mps2,
            "x_c_m": d.x_c_m, "x_c_std_m": d.x_c_std_m, "ay_offset_mps2": d.ay_offset_mps2,
            "n_used": d.n_used,
            "wx_rms_mps2": _rms(np.asarray(d.wx_mps2)[d.used]),
            "ay_obs_rms_mps2": _rms(np.asarray(d.ay_obs_mps2)[d.used])}


def _deadreckon(a: Any) -> dict:
    d = a.deadreckon
    if d is None:
        if a.trajectory is not None:
            st, e, n = a.trajectory
            return {"compared_with_gps": False, "heading": a.deadreckon_heading,
                    "heading_label": deadreckon_heading_label(a),
                    "path_length_m": float(np.nansum(np.hypot(np.diff(e), np.diff(n))))}
        return {}
    out = {
        "compared_with_gps": True,
        "heading": a.deadreckon_heading, "heading_label": deadreckon_heading_label(a),
        "gps_latency_s": float(a.gps_latency_s),
        "lab_alignment": ("start at the first GPS fix, then the whole track rotated by "
                          "rotation_deg about it to match the first straight GPS segment"),
        "time_within_2m_s": d.time_within_2m_s, "lever_arm_m": d.lever_arm_m,
        "scale": d.scale, "rotation_deg": math.degrees(d.rotation_rad),
        "final_err_m": d.final_err_m, "rms_err_m": d.rms_err_m,
        "max_err_m": float(np.nanmax(d.err_m)) if np.isfinite(d.err_m).any() else None,
        "fair": {
            "n_starts": int(d.start_stamp_s.size),
            "report_at_s": d.report_at_s, "median_err_at_m": d.median_err_at_m,
            "worst_err_at_m": d.worst_err_at_m,
            "median_time_within_2m_s": d.median_time_within_2m_s,
            "worst_time_within_2m_s": d.worst_time_within_2m_s,
            "censored_fraction": float(np.mean(d.censored)) if d.censored.size else None,
            "median_drift_pct": d.median_drift_pct,
        },
        "warnings": list(d.warnings),
    }
    e, n = d.e_m, d.n_m
    out["path_length_m"] = float(np.nansum(np.hypot(np.diff(e), np.diff(n))))
    return out


def _fusion(a: Any) -> dict:
    """``fusion.*``: the GPS/INS filter's numbers (imunav.fusion.summary), the outage
    medians per duration next to the IMU alone, and on simulated runs the truth."""
    f = dict(a.fusion_summary)
    tr, r = a.truth, a.fusion
    if tr is not None and r is not None and len(tr.pos_e_m) == len(r.utm_e_m):
        d = np.hypot(r.utm_e_m - tr.pos_e_m, r.utm_n_m - tr.pos_n_m)
        f["position_rms_vs_truth_m"] = _rms(d)
    return f


MEAN_SPEED_DEFINITION = "mean GPS speed while moving (fixes faster than 1 m/s; stops excluded)"
"""What every "mean speed" of the report and metrics.json is."""


def _budget(b: Any) -> dict:
    hs = np.asarray(b.horizons_s, float)

    def at(arr: np.ndarray, t: float) -> float:
        return float(np.interp(t, hs, np.asarray(arr, float)))

    out = {
        "source": b.noise.label,
        "speed_mps": b.speed_mps,
        "gyro_noise_density_deg_s_sqrt_hz": math.degrees(b.noise.gyro_N),
        "gyro_bias_stability_deg_h": math.degrees(b.noise.gyro_B) * 3600.0,
        "accel_noise_density_mg_sqrt_hz": b.noise.accel_N / 9.80665e-3,
        "accel_bias_stability_mg": b.noise.accel_B / 9.80665e-3,
        "position_err_at_m": {f"{t:g}s": at(b.position_err_m, t) for t in (10, 30, 60, 600)},
        "heading_err_at_deg": {f"{t:g}s": at(b.heading_err_deg, t) for t in (10, 60, 600)},
    }
    for thr, ts in zip(b.thresholds_m, b.time_to_threshold_s, strict=True):
        out[f"time_to_{thr:g}m_s"] = float(ts)
    return out


def _datasheet(a: Any) -> dict:
    b = a.budget
    if b is None:
        return {}
    out = _budget(b)
    out["speed_definition"] = MEAN_SPEED_DEFINITION
    mb = getattr(a, "budget_measured", None)
    if mb is not None:
        out["measured"] = _budget(mb)
        out["measured"]["allan_source"] = getattr(a.settings, "allan_source", "") or None
    return out


def _latency(a: Any) -> dict:
    """The one GPS latency every stage used."""
    if not a.has_gps:
        return {"used_s": None, "source": "no GPS"}
    out: dict[str, Any] = {"used_s": float(a.gps_latency_s), "source": a.gps_latency_source}
    est = getattr(a, "gps_latency", None)
    if est is not None and hasattr(est, "to_json"):
        out["estimate"] = est.to_json()
    return out


def _field_match(a: Any) -> dict:
    return {"driving_over_circles_radius": getattr(a, "field_radius_ratio", float("nan")),
            "max_rel_diff": getattr(a.settings, "max_field_mismatch", None),
            "matches": not getattr(a, "field_mismatch", ""),
            "message": getattr(a, "field_mismatch", "") or None}


def _truth(a: Any) -> dict:
    tr = a.truth
    if tr is None:
        return {}
    out: dict[str, Any] = {
        "hard_iron_gauss": (tr.hard_iron_t * GAUSS_PER_TESLA),
        "hard_iron_2d_gauss": (tr.hard_iron_2d_t * GAUSS_PER_TESLA),
        "soft_iron_distortion": tr.soft_iron_distortion,
        "lever_arm_x_m": tr.lever_arm_x_m,
        "declination_deg": math.degrees(tr.declination_rad),
        "mount_yaw_deg": math.degrees(tr.mount_yaw_rad),
    }
    cal = a.calibration
    if cal is not None:
        ref = tr.hard_iron_2d_t if cal.model == "2d" else tr.hard_iron_t
        err = (np.asarray(cal.hard_iron_t) - ref) * GAUSS_PER_TESLA * 1000.0
        out["hard_iron_error_mgauss"] = err
        out["hard_iron_error_norm_mgauss"] = float(np.linalg.norm(err))
        n = 2 if cal.model == "2d" else 3
        s_true = tr.soft_iron_distortion[:n, :n]
        prod = np.asarray(cal.soft_iron) @ s_true
        prod = prod / math.sqrt(abs(np.linalg.det(prod))) ** (2 / n)
        # a perfect correction undoes S up to a scale: soft @ S = c * I
        out["soft_iron_residual"] = float(np.linalg.norm(prod - np.eye(n)))
    h = a.heading
    st = np.asarray(tr.stamp_s, float)
    if h is not None and st.shape == np.asarray(h.stamp_s).shape:
        heads: dict[str, Any] = {}
        series = dict(h.series())
        for name, res in (a.ahrs or {}).items():
            series[name] = np.asarray(res.yaw, float)
        for name, y in series.items():
            err = np.degrees(wrap_rad(np.asarray(y, float) - tr.yaw_mag_rad))
            heads[name] = {"rms_vs_truth_deg": _rms(err),
                           "mean_vs_truth_deg": float(np.nanmean(err))}
        out["heading"] = heads
    v = a.velocity
    if v is not None and st.shape == np.asarray(v.stamp_s).shape:
        out["velocity"] = {"rms_vs_truth_mps": _rms(v.v_mps - tr.speed_mps),
                           "raw_rms_vs_truth_mps": _rms(v.v_raw_mps - tr.speed_mps)}
    if a.dynamics is not None:
        out["lever_arm_error_m"] = a.dynamics.x_c_m - tr.lever_arm_x_m
    d = a.deadreckon
    if d is not None and st.shape == np.asarray(d.stamp_s).shape:
        e = np.hypot(d.e_m - tr.pos_e_m, d.n_m - tr.pos_n_m)
        out["trajectory"] = {"rms_vs_truth_m": _rms(e),
                             "final_vs_truth_m": float(e[-1]),
                             "gps_rms_vs_truth_m": _gps_truth_rms(a)}
    return out


def _gps_truth_rms(a: Any) -> float | None:
    g, tr = a.driving.gps, a.truth
    if g is None or len(g) == 0:
        return None
    te = np.interp(g.stamp_s, tr.stamp_s, tr.pos_e_m, left=np.nan, right=np.nan)
    tn = np.interp(g.stamp_s, tr.stamp_s, tr.pos_n_m, left=np.nan, right=np.nan)
    return _rms(np.hypot(g.utm_e_m - te, g.utm_n_m - tn))


def _radius_on_drive(a: Any) -> dict:
    """How round the corrected horizontal field stays on each run (relative std of its
    magnitude): a drive much less round than the circles means disturbances along the
    route, not a bad fit."""
    out = {}
    for key, rec in (("circles", a.circles), ("driving", a.driving)):
        imu = rec.imu
        if imu is None:
            continue
        mag = np.asarray(imu.mag_b, float)
        ok = np.all(np.isfinite(mag), axis=1)
        if ok.sum() < 10:
            continue
        c = a.calibration.apply(mag[ok])
        r = np.hypot(c[:, 0], c[:, 1])
        out[f"{key}_corrected_radius_gauss"] = float(np.median(r)) * GAUSS_PER_TESLA
        out[f"{key}_corrected_radius_rel_std"] = float(np.std(r) / np.mean(r))
    if "circles_corrected_radius_rel_std" in out and "driving_corrected_radius_rel_std" in out:
        out["driving_vs_circles_radius_spread"] = (
            out["driving_corrected_radius_rel_std"] / out["circles_corrected_radius_rel_std"])
    return out


def collect_metrics(a: Any) -> dict:
    """The nested metrics dict of an analysis (plain Python after :func:`to_json_text`)."""
    cal = a.calibration
    m: dict[str, Any] = {
        "imunav_version": __version__,
        "conventions": {
            "t": "seconds since the driving run's first IMU sample",
            "heading": "magnetic heading unless a key says vs_gps_course (true north)",
            "frames": "body FRD; maps UTM east/north metres",
        },
        "inputs": {"circles": _recording(a.circles), "driving": _recording(a.driving)},
        "stages": {s.key: {"state": s.state, "message": s.message, "seconds": s.seconds}
                   for s in a.stages},
        "analysis_seconds": a.seconds,
        "import_seconds": getattr(a, "import_seconds", float("nan")),
        "gps_latency": _latency(a),
        "field_match": _field_match(a),
        "declination_deg": math.degrees(a.declination_rad),
        "declination_source": a.declination_source,
        "circles_net_turn_deg": a.circles_turn_deg,
        "warnings": list(a.warnings),
    }
    if cal is not None:
        cj = cal.to_json()
        m["calibration"] = {
            "model": cj["model"], "hard_iron_gauss": cj["hard_iron_gauss"],
            "soft_iron": cj["soft_iron"], "equation": cj["equation"],
            "ellipse": cj["ellipse"], "quality": cj["quality"], "notes": cj["notes"],
        }
        m["calibration"].update(_radius_on_drive(a))
    errors: dict[str, str] = {}
    parts = [("gps", _gps), ("heading", _heading), ("velocity", _velocity),
             ("dynamics", _dynamics), ("dead_reckoning", _deadreckon), ("datasheet", _datasheet)]
    if a.truth is not None:
        parts.append(("truth", _truth))
    for key, fn in parts:
        try:
            m[key] = fn(a)
        except Exception as err:  # noqa: BLE001 - a result of an unexpected shape
            m[key] = {}
            errors[key] = f"{type(err).__name__}: {err}"
    if getattr(a, "fusion_summary", None):
        m["fusion"] = _fusion(a)
    if getattr(a, "quality", None) is not None:
        m["quality"] = a.quality.to_json()  # status ok/doubtful/failed, per stage
    if errors:
        m["metric_errors"] = errors
    return _clean(m)


def summary_lines(a: Any, m: dict) -> list[str]:
    """The one-screen summary (plain text lines) from the metrics."""
    lines = [f"imunav analyze: {len(a.stages)} stages, analysis {a.seconds:.1f} s"]
    if getattr(a, "field_mismatch", ""):
        lines.append(f"!!! {a.field_mismatch}")
    q = getattr(a, "quality", None)
    if q is not None:
        lines.append(f"quality: {q.status}" + (" (self-checks of every result against its own "
                                                "data; see metrics.json quality)"
                                                if q.status != "ok" else ""))
        lines.extend(f"  ! {line}" for line in q.banner_lines())
    bad = [s for s in a.stages if s.state in ("missing", "failed")]
    for s in bad:
        lines.append(f"  ! {s.key}: {s.state}: {s.message}")
    c = m.get("calibration")
    if c:
        hi = ", ".join(f"{v:+.3f}" for v in c["hard_iron_gauss"])
        q = c.get("quality", {})
        lines.append(f"calibration ({c['model']}): hard iron [{hi}] G, corrected radius std "
                     f"{fmt(100 * (q.get('radius_rel_std') or float('nan')), '.1f')}%, coverage "
                     f"{fmt(q.get('coverage_deg'), '.0f')} deg")
    lines.append(f"declination: {m['declination_deg']:+.2f} deg ({m['declination_source']})")
    h = m.get("heading") or {}
    rows = [(k, v) for k, v in h.items() if isinstance(v, dict) and "rms_vs_gps_course_deg" in v]
    if rows:
        lines.append(f"heading vs GPS course (RMS, true north, speed > "
                     f"{fmt(h.get('min_speed_mps'), 'g')} m/s):")
        for k, v in rows:
            lines.append(f"  {HEADING_LABELS.get(k, k):44s} {fmt(v['rms_vs_gps_course_deg'], '6.1f')} deg")
    tilt = next((n for n in h.get("notes") or () if n.startswith("tilt compensation:")), "")
    if tilt:  # the automatic levelling choice and its scores
        lines.append(f"  {tilt}")
    elif a.heading is not None:
        lines.append("heading: estimated; not scored (no GPS course)")
    gl = m.get("gps_latency") or {}
    if gl.get("used_s") is not None:
        lines.append(f"GPS latency (heading, velocity, dead reckoning): {gl['source']}")
    v = m.get("velocity") or {}
    if v and not a.has_gps:
        lines.append(f"forward velocity ({v['method']}): no GPS in the driving run: no "
                     "comparison")
    elif v:
        held = (f", {fmt(v['heldout_rms_vs_gps_mps'])} m/s on held-out fixes"
                if v.get("heldout_rms_vs_gps_mps") is not None else "")
        lines.append(f"forward velocity ({v['method']}, pitch {v['pitch_source']}): RMS vs GPS "
                     f"{fmt(v['rms_vs_gps_mps'])} m/s{held} (raw integral "
                     f"{fmt(v['raw_rms_vs_gps_mps'])} m/s)")
        if v.get("choice"):
            lines.append(f"  chosen: {v['choice']['note']}")
    d = m.get("dynamics") or {}
    if d:
        lines.append(f"dynamics: corr(w X', y''_obs) {fmt(d['correlation'], '.3f')}, "
                     f"lever arm x_c {fmt(d['x_c_m'])} +/- {fmt(d['x_c_std_m'])} m")
    dr = m.get("dead_reckoning") or {}
    if dr.get("compared_with_gps"):
        fair = dr["fair"]
        lines.append(f"dead reckoning ({dr.get('heading_label') or '?'} heading): lab comparison "
                     f"within 2 m for {fmt(dr['time_within_2m_s'], '.1f')} s (rotated "
                     f"{fmt(dr['rotation_deg'], '+.1f')} deg onto the first straight, scale "
                     f"{fmt(dr['scale'], '.3f')}); fair, from {fair['n_starts']} starts: "
                     f"median {fmt(fair['median_time_within_2m_s'], '.1f')} s within 2 m, "
                     f"{fmt(fair['median_err_at_m'][-1], '.1f')} m after "
                     f"{fmt(fair['report_at_s'][-1], 'g')} s, drift "
                     f"{fmt(fair['median_drift_pct'], '.1f')} %")
    ds = m.get("datasheet") or {}
    if ds:
        lines.append(f"VN-100 datasheet: 1-sigma position error reaches 2 m after "
                     f"{fmt(ds.get('time_to_2m_s'), '.1f')} s at {fmt(ds['speed_mps'], '.1f')} m/s "
                     "(moving mean speed)")
        ms = ds.get("measured")
        if ms:
            lines.append(f"measured noise (Allan, {ms.get('allan_source') or 'given'}): 2 m after "
                         f"{fmt(ms.get('time_to_2m_s'), '.1f')} s")
    tr = m.get("truth") or {}
    if tr:
        lines.append(f"truth: hard iron off by {fmt(tr.get('hard_iron_error_norm_mgauss'), '.1f')} mG"
                     + (f", DR track RMS {fmt(tr['trajectory']['rms_vs_truth_m'], '.1f')} m"
                        if tr.get("trajectory") else ""))
    for w in a.warnings[:6]:
        lines.append(f"warning: {w}")
    if len(a.warnings) > 6:
        lines.append(f"... and {len(a.warnings) - 6} more warnings (see the report)")
    return lines
