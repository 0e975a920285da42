"""The report's content: figures with the sentence that reads each, sections and tables.

:func:`build_report` turns an :class:`imunav.analyze.Analysis` and its metrics into a
:class:`~imunav.report.html.ReportDoc` plus the PNG of every figure (keyed by file stem).
Figures are drawn with the helpers of :mod:`imunav.report.figures` on headless
``Figure`` objects; every caption is generated from the metrics. A figure whose stage is
missing is replaced by a box that says why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .._parallel import can_fork, cpus_available, fork_map
from .._version import __version__
from ..units import GAUSS_PER_TESLA
from . import figures as F
from .findings import findings
from .html import FigureBlock, ReportDoc, Section, Table
from .keys import FIGURE_KEYS, FUSION_FIGURES
from .metrics import HEADING_LABELS, fmt

__all__ = ["build_report", "draw_figures", "render_figures", "FIGURE_KEYS", "FUSION_FIGURES"]


_DEG = 180.0 / math.pi


def _t(a: Any, stamp: np.ndarray) -> np.ndarray:
    return np.asarray(stamp, float) - a.t0


def _missing(a: Any, *keys: str) -> str | None:
    for k in keys:
        s = a.stage(k)
        if s.state != "ok":
            return f"the {k} stage was {s.state}: {s.message}"
    return None


def _fig(job: tuple[str, str, Callable[[], tuple[Any, str]], str | None]) -> FigureBlock:
    """One figure drawn and rendered: ``job`` is (key, title, draw, missing reason)."""
    key, title, draw, missing = job
    if missing:
        return FigureBlock(key, title, "", None, missing)
    try:
        fig, caption = draw()
        png = F.render_png(fig)
    except Exception as err:  # noqa: BLE001 - one broken figure must not lose the report
        return FigureBlock(key, title, "", None,
                           f"the figure could not be drawn ({type(err).__name__}: {err}); "
                           "please report it")
    return FigureBlock(key, title, caption, png)


def render_figures(jobs: list[tuple[str, str, Callable[[], tuple[Any, str]], str | None]],
                   *, workers: int | None = None) -> list[FigureBlock]:
    """The figure blocks of ``jobs`` ((key, title, draw, missing reason) each), drawn in
    processes forked from this one, one per available CPU (:func:`imunav._parallel.fork_map`:
    each figure is drawn by the same code on the same values as in one process, so the
    PNGs are byte for byte the same; ``workers=1``: all here). The figures are dealt so
    that each process gets about the same drawing time (:data:`_DRAW_COST`: the heaviest
    first, each to the least loaded process), not round-robin: round-robin gave one of
    the demo's two processes 1.6 s of CPU and the other 1.24 s."""
    n = max(1, min(workers or cpus_available(), len(jobs)))
    if n == 1 or not can_fork():
        return [_fig(j) for j in jobs]
    shares: list[list[int]] = [[] for _ in range(n)]
    load = [0.0] * n
    cost = [0.0 if j[3] else _DRAW_COST.get(j[0], 1.0) for j in jobs]
    for i in sorted(range(len(jobs)), key=lambda i: -cost[i]):
        k = load.index(min(load))
        shares[k].append(i)
        load[k] += cost[i]
    drawn = fork_map(lambda share: [_fig(jobs[i]) for i in share], shares, workers=n)
    out: list[FigureBlock | None] = [None] * len(jobs)
    for share, blocks in zip(shares, drawn, strict=True):
        for i, b in zip(share, blocks, strict=True):
            out[i] = b
    return out  # type: ignore[return-value]


_DRAW_COST = {"fig3_cf_panels": 2.2, "fig6_trajectory": 2.3, "fig7_dynamics": 2.4,
              "fig10_truth_errors": 2.3, "fig11_fusion": 3.4}
"""Drawing time of a figure relative to a one-panel time series (1.0, the default), as
measured on the demo (CPU s: a series 0.12-0.16, the fusion's three panels 0.50); only
to share the figures fairly among processes."""


# --------------------------------------------------------------------------- figures


def _fig0(a: Any, m: dict):
    cal = a.calibration
    imu = a.circles.imu
    raw = np.asarray(imu.mag_b, float)
    ok = np.all(np.isfinite(raw), axis=1)
    raw = raw[ok]
    corr = cal.apply(raw)
    g = GAUSS_PER_TESLA
    e = cal.ellipse
    ell = None
    if np.all(np.isfinite(e.semi_axes_t)):
        ell = F.ellipse_points(e.centre_t * g, e.semi_axes_t * g, e.tilt_rad)
    fig, ax = F.new_figure(1, 1, width_in=6.5, height_in=5.5)
    F.plot_mag_xy(ax, raw[:, :2] * g, corr[:, :2] * g, ellipse_xy=ell,
                  title="Circles run: horizontal magnetic field (body frame)")
    c = m["calibration"]
    q = c.get("quality", {})
    hi = ", ".join(f"{v:+.3f}" for v in c["hard_iron_gauss"])
    cap = (f"Before correction the field traces an ellipse centred at [{hi}] G (hard iron) "
           f"with axis ratio {fmt(q.get('axis_ratio'), '.3f')} (soft iron); after "
           f"`soft_iron @ (m - hard_iron)` it is a circle around the origin of radius "
           f"{fmt(q.get('radius_gauss'), '.3f')} G whose radius varies by "
           f"{fmt(100 * (q.get('radius_rel_std') or float('nan')), '.1f')}% (std). "
           f"{q.get('n_used', 0)} samples used, {q.get('n_outliers', 0)} rejected as outliers.")
    return fig, cap


def _fig1(a: Any, m: dict):
    h = a.heading
    t = _t(a, h.stamp_s)
    fig, ax = F.new_figure(1, 1)
    hm = m.get("heading", {})
    F.plot_angle_series(ax, t, {"before calibration (raw)": h.yaw_mag_raw * _DEG,
                                "after hard/soft-iron calibration": h.yaw_mag * _DEG},
                        ylabel="magnetic heading (deg)",
                        title="Driving run: magnetometer yaw atan2(-m_y, m_x), magnetic north")
    raw = hm.get("mag_raw", {}).get("rms_vs_gps_course_deg")
    cor = hm.get("mag", {}).get("rms_vs_gps_course_deg")
    mean_raw = hm.get("raw_vs_calibrated_mean_abs_diff_deg")
    cap = (f"Magnetic heading from the magnetometer before and after the calibration fitted on "
           f"the circles; the two differ by {fmt(mean_raw, '.1f')} deg on average (mean absolute "
           f"wrapped difference).")
    if raw is not None and cor is not None:
        cap += (f" Against the GPS course the calibration takes the RMS error from "
                f"{fmt(raw, '.1f')} to {fmt(cor, '.1f')} deg.")
    return fig, cap


def _fig2(a: Any, m: dict):
    h = a.heading
    t = _t(a, h.stamp_s)
    fig, ax = F.new_figure(1, 1)
    F.plot_angle_series(ax, t, {"integrated gyro z": h.yaw_gyro * _DEG,
                                "calibrated magnetometer": h.yaw_mag * _DEG},
                        ylabel="magnetic heading (deg)",
                        styles={"calibrated magnetometer": {"lw": 0.6, "alpha": 0.6}},
                        title="Driving run: gyro-integrated yaw, magnetic north")
    hm = m.get("heading", {})
    drift = hm.get("gyro_minus_mag_at_end_deg")
    cap = (f"The gyro z rate (bias {fmt(hm.get('gyro_bias_deg_per_h'), '.1f')} deg/h removed) "
           f"integrated from the calibrated magnetometer heading at the start. It is smooth but "
           f"drifts: at the end it differs from the magnetometer by {fmt(drift, '+.1f')} deg.")
    g = hm.get("gyro", {}).get("rms_vs_gps_course_deg")
    if g is not None:
        cap += f" RMS against the GPS course: {fmt(g, '.1f')} deg."
    return fig, cap


def _fig3(a: Any, m: dict):
    h = a.heading
    t = _t(a, h.stamp_s)
    fig, axes = F.new_figure(2, 2, width_in=11, height_in=6.5, sharex=True)
    hm = m.get("heading", {})
    fc = hm.get("cutoff_hz")
    F.plot_angle_series(axes[0, 0], t, {"low-pass magnetometer": h.yaw_lowpass_mag * _DEG},
                        ylabel="magnetic heading (deg)",
                        title=f"(a) low-pass magnetometer yaw, {fmt(fc, 'g')} Hz")
    F.plot_series(axes[0, 1], t, {"high-pass gyro": h.yaw_highpass_gyro * _DEG},
                  ylabel="heading change (deg)",
                  title=f"(b) high-pass gyro yaw, {fmt(fc, 'g')} Hz")
    series = {"complementary filter": h.yaw_cf * _DEG}
    if h.yaw_acf is not None:
        series["adaptive CF"] = h.yaw_acf * _DEG
    F.plot_angle_series(axes[1, 0], t, series, ylabel="magnetic heading (deg)",
                        styles={"adaptive CF": {"lw": 0.7, "ls": "--"}},
                        title="(c) complementary filter = (a) + (b)")
    if h.yaw_imu is not None:
        F.plot_angle_series(axes[1, 1], t, {"VN-100 yaw": h.yaw_imu * _DEG},
                            ylabel="magnetic heading (deg)", title="(d) the VN-100's own yaw")
    else:
        axes[1, 1].text(0.5, 0.5, "not recorded", ha="center", va="center",
                        transform=axes[1, 1].transAxes)
        axes[1, 1].set_xlabel("time since first IMU sample (s)")
        axes[1, 1].set_ylabel("magnetic heading (deg)")
    parts = []
    for k in ("cf", "acf", "imu"):
        v = hm.get(k, {}).get("rms_vs_gps_course_deg")
        if v is not None:
            parts.append(f"{HEADING_LABELS[k]} {fmt(v, '.1f')} deg")
    cap = (f"(a) the magnetometer yaw through a first-order low-pass at {fmt(fc, 'g')} Hz; "
           f"(b) the gyro yaw minus its low-pass at the same cut-off (it stays within "
           f"{fmt(hm.get('highpass_gyro_max_abs_deg'), '.0f')} deg of "
           f"zero); (c) their sum, the complementary filter; (d) the unit's own estimate. All "
           f"magnetic heading.")
    if parts:
        cap += " RMS against the GPS course: " + ", ".join(parts) + "."
    return fig, cap


def _fig8(a: Any, m: dict):
    errs = a.heading_errors
    fig, ax = F.new_figure(1, 1)
    for i, (name, (tg, err)) in enumerate(errs.items()):
        ax.plot(_t(a, tg), err, ".", ms=2.5, label=name, color=F._COLORS[i % len(F._COLORS)],
                alpha=0.7, rasterized=tg.size > 2000)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylim(-60, 60)
    ax.set_xlabel("time since first IMU sample (s)")
    ax.set_ylabel("heading - GPS course (deg)")
    ax.set_title("Heading error against the GPS course (true north: declination added)",
                 fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, markerscale=3)
    hm = m.get("heading", {})
    keys = {"calibrated magnetometer": "mag", "integrated gyro": "gyro",
            "adaptive complementary filter": "acf", "complementary filter": "cf",
            "VN-100 yaw": "imu"}
    parts = []
    for name in errs:
        sc = hm.get(keys.get(name, ""), {})
        if sc.get("rms_vs_gps_course_deg") is not None:
            parts.append(f"{name} {fmt(sc['rms_vs_gps_course_deg'], '.1f')} deg RMS, mean "
                         f"{fmt(sc.get('mean_vs_gps_course_deg'), '+.1f')}")
    n = max((e.size for _, e in errs.values()), default=0)
    lat = hm.get("gps_latency_s")
    lat_txt = (f" (GPS stamps corrected by the run's one GPS latency, {fmt(lat, '+.2f')} s: "
               "see the GPS velocity figure)" if lat else "")
    cap = (f"Each estimate (magnetic) plus the declination ({fmt(hm.get('declination_deg'), '+.2f')} "
           f"deg) minus the GPS course at the {n} fixes faster than "
           f"{fmt(hm.get('min_speed_mps'), 'g')} m/s{lat_txt}: " + "; ".join(parts) + ". A "
           "constant offset is mounting misalignment or a residual calibration error; bursts "
           "are magnetic disturbances or GPS course noise in turns.")
    return fig, cap


def _fig4(a: Any, m: dict):
    v = a.velocity
    t = _t(a, v.stamp_s)
    fig, ax = F.new_figure(1, 1)
    F.plot_series(ax, t, {"raw integral of acc_x": v.v_raw_mps,
                          f"adjusted ({v.method})": v.v_mps}, ylabel="forward velocity (m/s)",
                  title="Driving run: forward velocity from the accelerometer")
    vm = m["velocity"]
    has_gps = vm.get("rms_vs_gps_mps") is not None
    cap = (f"The plain integral of the forward acceleration drifts to "
           f"{fmt(vm['raw_final_mps'], '.1f')} m/s by the end"
           + (f" ({fmt(vm['raw_rms_vs_gps_mps'], '.1f')} m/s RMS against GPS)" if has_gps else "")
           + f"; the adjusted velocity has the gravity leak removed, the {vm['n_stops']} stops "
           f"zeroed and the bias removed ({vm['method']})"
           + (f": it is within {fmt(vm['rms_vs_gps_mps'], '.2f')} m/s RMS of the GPS speed."
              if has_gps else "; there is no GPS speed to compare it with."))
    return fig, cap


def _fig5(a: Any, m: dict):
    gv = a.gps_vel
    fig, ax = F.new_figure(1, 1)
    series = {"GPS speed": gv.speed_mps}
    t = _t(a, gv.stamp_s)
    F.plot_series(ax, t, series, ylabel="speed (m/s)",
                  title="Driving run: forward velocity from GPS (UTM track differenced)",
                  styles={"GPS speed": {"marker": ".", "ms": 3}})
    if a.velocity is not None:
        v = a.velocity
        tt, vv = F.decimate(_t(a, v.stamp_s), v.v_mps)
        ax.plot(tt, vv, color="#999999", lw=0.7, label="IMU, adjusted (for comparison)")
        ax.legend(fontsize=8)
    g = m.get("gps", {})
    cap = (f"{g.get('fixes', 0)} fixes over {fmt(g.get('duration_s'), '.0f')} s, "
           f"{fmt(g.get('distance_m'), '.0f')} m driven, mean speed while moving "
           f"(> 1 m/s) {fmt(g.get('mean_speed_mps'), '.1f')} m/s, top {fmt(g.get('max_speed_mps'), '.1f')} "
           f"m/s; {g.get('repeated_fixes', 0)} repeated fixes were dropped before differencing.")
    gl = m.get("gps_latency") or {}
    if gl.get("used_s") is not None:
        cap += (f" GPS latency: {gl['source']}; this one value is taken off the GPS stamps for "
                "the heading scores, the velocity and the dead reckoning.")
    return fig, cap


def _timing(a: Any) -> str:
    """'runs imported in I s, analysed in A s' (what was measured, each named)."""
    imp = getattr(a, "import_seconds", float("nan"))
    what = "simulated" if a.truth is not None else "imported"
    head = f"runs {what} in {imp:.1f} s, " if math.isfinite(imp) else ""
    return f"{head}analysed in {a.seconds:.1f} s ({len(a.stages)} stages)"


def _fig6(a: Any, m: dict):
    g = a.driving.gps
    st, e, n = a._track
    fig, axes = F.new_figure(1, 3, width_in=14, height_in=5)
    origin = (float(g.utm_e_m[0]), float(g.utm_n_m[0])) if g is not None and len(g) else None
    if g is not None and len(g):
        F.plot_track(axes[0], {"GPS": (g.utm_e_m, g.utm_n_m)}, origin=origin, title="(a) GPS")
    else:
        axes[0].text(0.5, 0.5, "no GPS", ha="center", va="center", transform=axes[0].transAxes)
        axes[0].set_xlabel("east from start (m)")
        axes[0].set_ylabel("north from start (m)")
    F.plot_track(axes[1], {"IMU dead reckoning": (e, n)}, origin=origin,
                 styles={"IMU dead reckoning": {"color": "#d1495b"}},
                 title="(b) IMU dead reckoning")
    tracks = {}
    if g is not None and len(g):
        tracks["GPS"] = (g.utm_e_m, g.utm_n_m)
    tracks["IMU"] = (e, n)
    styles = {"IMU": {"color": "#d1495b"}}
    if a.truth is not None:
        tracks["truth"] = (a.truth.pos_e_m, a.truth.pos_n_m)
        styles["truth"] = {"color": "k", "lw": 0.8, "ls": "--"}
    F.plot_track(axes[2], tracks, origin=origin, styles=styles, title="(c) overlay")
    dr = m.get("dead_reckoning", {})
    if dr.get("compared_with_gps"):
        cap = (f"UTM metres from the first GPS fix. The IMU track (forward velocity rotated by the "
               f"{dr.get('heading_label') or 'estimated'} true heading, started at the first fix, "
               f"then the whole track rotated by {fmt(dr.get('rotation_deg'), '+.1f')} deg about "
               f"that fix to line up with the first straight GPS segment) is {fmt(dr['path_length_m'], '.0f')} m long against "
               f"{fmt(m.get('gps', {}).get('distance_m'), '.0f')} m of GPS (scale factor "
               f"{fmt(dr['scale'], '.3f')}, not applied); it ends {fmt(dr['final_err_m'], '.0f')} m "
               f"from GPS (RMS {fmt(dr['rms_err_m'], '.0f')} m).")
    else:
        cap = (f"No GPS in the driving run: the IMU track ({fmt(dr.get('path_length_m'), '.0f')} m, "
               f"{dr.get('heading_label') or 'estimated'} heading) in metres from its start, not "
               "compared with anything.")
    return fig, cap


def _fig7(a: Any, m: dict):
    d = a.dynamics
    t = _t(a, d.stamp_s)
    fig, axes = F.new_figure(1, 2, width_in=13, height_in=4.2)
    wx = np.where(d.used, d.wx_mps2, np.nan)
    ay = np.where(d.used, d.ay_obs_mps2, np.nan)
    F.plot_series(axes[0], t, {"y''_obs (measured acc_y)": ay, "w X' (gyro z x speed)": wx},
                  ylabel="lateral acceleration (m/s^2)",
                  title="w X' and y''_obs over time (moving samples)")
    F.plot_scatter_compare(axes[1], wx, ay, xlabel="w X' (m/s^2)", ylabel="y''_obs (m/s^2)",
                           title="y''_obs against w X'")
    dm = m["dynamics"]
    cap = (f"Both low-passed at 1 Hz, FRD (right positive). Correlation "
           f"{fmt(dm['correlation'], '.3f')}, RMS difference {fmt(dm['rms_diff_mps2'], '.3f')} "
           f"m/s^2 over {dm['n_used']} samples; the fitted lever arm is x_c = "
           f"{fmt(dm['x_c_m'], '.2f')} +/- {fmt(dm['x_c_std_m'], '.2f')} m.")
    return fig, cap


def _fig9(a: Any, m: dict):
    d = a.deadreckon
    fig, ax = F.new_figure(1, 1)
    curves = {"measured, median over start points": d.curve_median_m,
              "measured, 90th percentile": d.curve_p90_m}
    F.plot_error_growth(ax, d.curve_t_s, curves, threshold_m=2.0,
                        title="Dead-reckoning error growth from a GPS fix")
    b = a.budget
    if b is not None:
        hs = np.asarray(b.horizons_s, float)
        pe = np.asarray(b.position_err_m, float)
        keep = (hs <= float(np.nanmax(d.curve_t_s)) if d.curve_t_s.size else hs > 0) & (pe > 0)
        ax.plot(hs[keep], pe[keep], color="#2a9d8f", lw=1.4, ls=":",
                label="VN-100 datasheet (1-sigma)")
        mb = getattr(a, "budget_measured", None)
        if mb is not None:
            pm = np.asarray(mb.position_err_m, float)
            km = keep & (pm > 0)
            # wide and underneath: a unit at its datasheet values hides neither curve
            ax.plot(hs[km], pm[km], color="#e9c46a", lw=4.0, alpha=0.7, zorder=1,
                    label="measured noise, Allan (1-sigma)")
        ax.set_ylim(bottom=max(1e-3, float(np.nanmin(pe[keep])) * 0.5) if keep.any() else None)
        ax.legend(fontsize=8)
    dm = m["dead_reckoning"]["fair"]
    ds = m.get("datasheet", {})
    cap = (f"From {dm['n_starts']} start points along the drive the IMU navigates alone; the "
           f"median error passes 2 m after {fmt(dm['median_time_within_2m_s'], '.1f')} s. The "
           f"datasheet's 1-sigma budget reaches 2 m after {fmt(ds.get('time_to_2m_s'), '.0f')} s"
           + (f", the measured (Allan) one after "
              f"{fmt(ds['measured'].get('time_to_2m_s'), '.0f')} s" if ds.get("measured") else "")
           + ".")
    return fig, cap


def _fig10(a: Any, m: dict):
    """Simulated runs only: heading and position error against the truth over time."""
    tr = a.truth
    h = a.heading
    fig, axes = F.new_figure(2, 1, width_in=9, height_in=6, sharex=True)
    t = _t(a, tr.stamp_s)
    series = {}
    if h is not None and np.asarray(h.stamp_s).shape == tr.stamp_s.shape:
        for name, y in (("calibrated magnetometer", h.yaw_mag),
                        ("adaptive complementary filter", getattr(h, "yaw_acf", None)),
                        ("VN-100 yaw", h.yaw_imu)):
            if y is not None:
                series[name] = np.degrees(np.angle(np.exp(1j * (np.asarray(y) - tr.yaw_mag_rad))))
    F.plot_series(axes[0], t, series, ylabel="heading - truth (deg)",
                  title="Heading error against the simulation truth (magnetic)")
    d = a.deadreckon
    if d is not None and np.asarray(d.stamp_s).shape == tr.stamp_s.shape:
        pos = {"IMU dead reckoning (lab comparison)": np.hypot(d.e_m - tr.pos_e_m,
                                                               d.n_m - tr.pos_n_m)}
        g = a.driving.gps
        if g is not None and len(g):
            te = np.interp(g.stamp_s, tr.stamp_s, tr.pos_e_m)
            tn = np.interp(g.stamp_s, tr.stamp_s, tr.pos_n_m)
            ge = np.interp(tr.stamp_s, g.stamp_s, np.hypot(g.utm_e_m - te, g.utm_n_m - tn))
            pos["GPS fixes"] = ge
        F.plot_series(axes[1], t, pos, ylabel="position error (m)",
                      title="Position error against the simulation truth")
    else:
        axes[1].set_xlabel("time since first IMU sample (s)")
        axes[1].set_ylabel("position error (m)")
    th = (m.get("truth") or {}).get("heading") or {}
    tt = (m.get("truth") or {}).get("trajectory") or {}
    parts = [f"{HEADING_LABELS.get(k, k)} {fmt(th[k]['rms_vs_truth_deg'], '.2f')} deg RMS"
             for k in ("mag", "acf", "imu") if k in th]
    cap = ("What really happened is known for simulated runs: " + ", ".join(parts) + "."
           + (f" The IMU track is {fmt(tt.get('rms_vs_truth_m'), '.1f')} m RMS from the truth, "
              f"the GPS fixes {fmt(tt.get('gps_rms_vs_truth_m'), '.1f')} m." if tt else ""))
    return fig, cap


def _fig11(a: Any, m: dict):
    """GPS/INS fusion: the fused track over the GPS fixes; the outage test's error at the
    end of each window next to the IMU alone from the same starts; the gyro-bias and
    mounting estimates with their 1-sigma bands."""
    r, out = a.fusion, a.fusion_outages
    f = m.get("fusion") or {}
    fig, axes = F.new_figure(1, 3, width_in=13, height_in=4.2)
    ax = axes[0]
    g = a.driving.gps
    if g is not None and len(g):
        ax.plot(g.utm_e_m, g.utm_n_m, ".", ms=2.5, color="0.55", label="GPS fixes")
    ax.plot(r.utm_e_m, r.utm_n_m, "-", lw=1.0, color="C0",
            label="fused (smoothed)" if r.smoothed else "fused (forward filter)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("UTM east (m)")
    ax.set_ylabel("UTM north (m)")
    ax.set_title("Fused track over the GPS fixes")
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    if out is not None:
        dur = [s.duration_s for s in out.stats if s.windows]
        fu = [np.median(s.error_m) for s in out.stats if s.windows]
        fu90 = [np.percentile(s.error_m, 90) for s in out.stats if s.windows]
        io = [np.median(s.imu_only_error_m) for s in out.stats if s.windows]
        ax.plot(dur, fu, "o-", color="C0", label="GPS/INS, car constraints (median)")
        ax.plot(dur, fu90, "o--", color="C0", alpha=0.6, label="GPS/INS (p90)")
        ax.plot(dur, io, "s-", color="C3", label="IMU alone (median)")
        ax.set_yscale("log")
    ax.set_xlabel("GPS outage (s)")
    ax.set_ylabel(f"horizontal error at the end (m), vs {out.reference if out else 'GPS'}")
    ax.set_title("Outage test: error growth")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    t = r.epoch_t_s
    for k, axis in enumerate("xyz"):
        b = np.degrees(r.states[:, 10 + k]) * 3600.0
        sb = np.degrees(r.states_sigma[:, 9 + k]) * 3600.0
        ax.plot(t, b, color=f"C{k + 2}", label=f"gyro {axis} bias")
        ax.fill_between(t, b - sb, b + sb, color=f"C{k + 2}", alpha=0.25)
    ax.set_xlabel("time since first IMU sample (s)")
    ax.set_ylabel("gyro bias (deg/h), 1-sigma band")
    ax.set_title("Gyro bias estimates with 1-sigma bands")
    ax.legend(loc="best", fontsize=8)
    med = f.get("outage_median_m") or {}
    imed = f.get("outage_imu_only_median_m") or {}
    parts = [f"{k} s: {fmt(v, '.1f')} m (IMU alone {fmt(imed.get(k), '.0f')} m)"
             for k, v in med.items()]
    mt = f.get("mounting") or {}
    cap = (f"The error-state filter's {'smoothed ' if r.smoothed else ''}trajectory is "
           f"{fmt(f.get('position_rms_vs_gps_m'), '.2f')} m RMS from the GPS fixes, its heading "
           f"{fmt(f.get('heading_rms_vs_gps_course_deg'), '.2f')} deg RMS from the GPS course. "
           "Outage test (GPS withheld in windows along the drive, error at each window's end): "
           "median " + "; ".join(parts) + f". Mounting ({mt.get('source')}): roll "
           f"{fmt(mt.get('roll_deg'), '.1f')}, pitch {fmt(mt.get('pitch_deg'), '.2f')} +/- "
           f"{fmt(mt.get('pitch_sigma_deg'), '.2f')}, yaw {fmt(mt.get('yaw_deg'), '.2f')} +/- "
           f"{fmt(mt.get('yaw_sigma_deg'), '.2f')} deg. Quality: {f.get('quality')}"
           + (f" ({f.get('quality_reason')})" if f.get("quality_reason") else "") + "."
           + _mag_sentence(f.get("magnetometer") or {}))
    return fig, cap


def _mag_sentence(mg: dict) -> str:
    """The magnetometer's choice with its benefit score (the outage windows' errors with
    and without it: ``MagAiding.reason``), one sentence; empty when the fusion had no
    calibrated magnetometer."""
    if not mg.get("available"):
        return ""
    return f" Magnetic heading update {mg.get('reason')}."


# --------------------------------------------------------------------------- sections


def _provenance(a: Any, m: dict) -> Section:
    rows = []
    for which, rec in (("circles", a.circles), ("driving", a.driving)):
        for s in rec.streams:
            skipped = ", ".join(f"{k}: {v}" for k, v in s.skipped.items()) or "none"
            rows.append((which, s.kind, Path(s.source).name or s.source, s.topic or "-",
                         s.msgtype or "-", str(s.count), fmt(s.rate_hz, ".1f"),
                         fmt(s.duration_s, ".1f"), s.clock, s.mag_units or "-", skipped,
                         str(len(s.gaps))))
    table = Table(("run", "stream", "source", "topic", "type", "samples", "rate (Hz)",
                   "duration (s)", "clock", "mag units", "skipped", "gaps"), tuple(rows),
                  "Every stream imported, with the clock chosen and what was skipped.")
    bullets = []
    for which, rec in (("circles", a.circles), ("driving", a.driving)):
        for s in rec.streams:
            if s.clock_reason:
                bullets.append(f"{which} {s.kind} ({s.source}): clock '{s.clock}' because "
                               f"{s.clock_reason}")
            for inf in s.inferences:
                bullets.append(f"{which} {s.kind}: {inf}")
            if s.gaps:
                longest = max(g[1] for g in s.gaps)
                bullets.append(f"{which} {s.kind}: {len(s.gaps)} gaps in the stamps, the "
                               f"longest {longest:.2f} s")
    paras = [f"Circles run: {', '.join(a.circles.sources) or 'in memory'}. Driving run: "
             f"{', '.join(a.driving.sources) or 'in memory'}. Declination "
             f"{m['declination_deg']:+.2f} deg ({m['declination_source']})."]
    if a.warnings:
        paras.append("Warnings: " + " | ".join(a.warnings))
    return Section("provenance", "Inputs and import provenance", tuple(paras), (table,),
                   bullets=tuple(bullets))


def _calibration_table(m: dict) -> Table:
    c = m["calibration"]
    q = c.get("quality", {})
    soft = "; ".join("[" + ", ".join(f"{v:.4f}" for v in row) + "]" for row in c["soft_iron"])
    rows = [("model", c["model"]),
            ("hard iron (G)", "[" + ", ".join(f"{v:+.4f}" for v in c["hard_iron_gauss"]) + "]"),
            ("soft iron (correction matrix)", soft),
            ("ellipse tilt (deg)", fmt(c.get("ellipse", {}).get("tilt_deg"), ".2f")),
            ("axis ratio", fmt(q.get("axis_ratio"), ".4f")),
            ("heading coverage (deg)", fmt(q.get("coverage_deg"), ".0f")),
            ("corrected radius std (%)", fmt(100 * (q.get("radius_rel_std") or float("nan")), ".2f"))]
    tr = m.get("truth") or {}
    if tr.get("hard_iron_error_norm_mgauss") is not None:
        ref = tr["hard_iron_2d_gauss"] if c["model"] == "2d" else tr["hard_iron_gauss"]
        rows.append(("truth: hard iron (G)", "[" + ", ".join(f"{v:+.4f}" for v in ref) + "]"))
        rows.append(("truth: hard-iron error (mG)", fmt(tr["hard_iron_error_norm_mgauss"], ".2f")))
    return Table(("quantity", "value"), tuple(rows))


def _heading_table(m: dict) -> Table | None:
    h = m.get("heading") or {}
    tr = (m.get("truth") or {}).get("heading") or {}
    rows = []
    for k, v in h.items():
        if not isinstance(v, dict) or "rms_vs_gps_course_deg" not in v:
            continue
        row = (HEADING_LABELS.get(k, k), fmt(v["rms_vs_gps_course_deg"], ".2f"),
               fmt(v["mean_vs_gps_course_deg"], "+.2f"), fmt(v["std_vs_gps_course_deg"], ".2f"),
               str(v["n_fixes"]), v.get("note", ""))
        if tr:
            row = row + (fmt(tr.get(k, {}).get("rms_vs_truth_deg"), ".2f"),)
        rows.append(row)
    if not rows:
        return None
    header = ("estimate", "RMS (deg)", "mean (deg)", "std (deg)", "fixes", "scored on")
    if tr:
        header = header + ("RMS vs truth (deg)",)
    return Table(header, tuple(rows), "Heading against the GPS course over ground (true north).")


def _truth_section(m: dict) -> Section | None:
    tr = m.get("truth") or {}
    if not tr:
        return None
    c = m.get("calibration") or {}
    rows: list[tuple[str, str, str, str]] = []
    if c:
        ref = tr["hard_iron_2d_gauss"] if c["model"] == "2d" else tr["hard_iron_gauss"]
        rows.append(("hard iron (G)", "[" + ", ".join(f"{v:+.4f}" for v in ref) + "]",
                     "[" + ", ".join(f"{v:+.4f}" for v in c["hard_iron_gauss"]) + "]",
                     f"{fmt(tr.get('hard_iron_error_norm_mgauss'), '.2f')} mG"))
        rows.append(("soft iron: |soft_iron S - I| (scale removed)", "0",
                     fmt(tr.get("soft_iron_residual"), ".4f"), ""))
    dm = m.get("dynamics") or {}
    if dm:
        rows.append(("lever arm x_c (m)", fmt(tr.get("lever_arm_x_m"), ".2f"),
                     f"{fmt(dm.get('x_c_m'), '.2f')} +/- {fmt(dm.get('x_c_std_m'), '.2f')}",
                     f"{fmt(tr.get('lever_arm_error_m'), '+.2f')} m"))
    rows.append(("declination (deg)", fmt(tr.get("declination_deg"), "+.2f"),
                 fmt(m.get("declination_deg"), "+.2f"), ""))
    hm = m.get("heading") or {}
    off = hm.get("mounting_offset_deg")
    est = None if off is None else -off  # the offset is course - heading = -mount yaw
    err = None if est is None or tr.get("mount_yaw_deg") is None else est - tr["mount_yaw_deg"]
    rows.append(("mounting yaw of the IMU x axis (deg)", fmt(tr.get("mount_yaw_deg"), "+.2f"),
                 fmt(est, "+.2f"), f"{fmt(err, '+.2f')} deg (heading - GPS course on "
                 "straight segments, training half)"))
    for k, v in (tr.get("heading") or {}).items():
        rows.append((f"heading: {HEADING_LABELS.get(k, k)}", "truth (magnetic)", "",
                     f"{fmt(v['rms_vs_truth_deg'], '.2f')} deg RMS"))
    tv = tr.get("velocity")
    if tv:
        rows.append(("forward velocity", "truth", "adjusted / raw",
                     f"{fmt(tv['rms_vs_truth_mps'], '.3f')} / "
                     f"{fmt(tv['raw_rms_vs_truth_mps'], '.2f')} m/s RMS"))
    tt = tr.get("trajectory")
    if tt:
        rows.append(("IMU track (lab comparison)", "truth", "",
                     f"{fmt(tt['rms_vs_truth_m'], '.1f')} m RMS, {fmt(tt['final_vs_truth_m'], '.1f')} m at the end"))
        rows.append(("GPS fixes", "truth", "", f"{fmt(tt['gps_rms_vs_truth_m'], '.1f')} m RMS"))
    return Section("truth", "Against the simulation truth (demo)", (
        "The demo's runs are simulated (VN-100 and GPS puck error models), so every estimate "
        "can be checked against what really happened. The GPS comparisons above measure the "
        "estimates against a noisy reference; these do not.",),
        (Table(("quantity", "truth", "estimate", "error"), tuple(rows)),))


def _stages_table(a: Any) -> Table:
    rows = tuple((s.key, s.state, fmt(s.seconds, ".2f"), s.message) for s in a.stages)
    return Table(("stage", "state", "time (s)", "notes"), rows)


_Job = tuple[str, str, Callable[[], tuple[Any, str]], str | None]


def _figure_jobs(a: Any, m: dict) -> list[_Job]:
    """(key, title, draw, missing reason) of every figure of the report, in its order."""
    from .series import trajectory_columns

    tr = trajectory_columns(a)
    has_gps = a.gps_vel is not None
    no_gps = "the driving run has no GPS stream" if not has_gps else None
    miss_cal = _missing(a, "calibration")
    miss_head = _missing(a, "heading")

    class _A:  # a thin view adding the track to the (frozen) analysis for the figures
        def __init__(self, base: Any):
            self._base = base
            self._track = tr

        def __getattr__(self, k: str) -> Any:
            return getattr(self._base, k)

    av = _A(a)
    ts = _truth_section(m)
    jobs = [
        ("fig0_mag_xy", "(0) Magnetometer X-Y before and after correction",
         lambda: _fig0(a, m), miss_cal),
        ("fig1_mag_yaw", "(1) Magnetometer yaw before and after calibration (magnetic)",
         lambda: _fig1(a, m), miss_head),
        ("fig2_gyro_yaw", "(2) Gyro-integrated yaw (magnetic)", lambda: _fig2(a, m), miss_head),
        ("fig3_cf_panels",
         "(3) Low-pass magnetometer, high-pass gyro, complementary filter, VN-100 yaw "
         "(magnetic)", lambda: _fig3(a, m), miss_head),
        ("fig8_heading_error", "Heading error against the GPS course (true north)",
         lambda: _fig8(a, m), miss_head or no_gps),
        ("fig4_velocity_imu",
         "(4) Forward velocity from the accelerometer, before and after adjustment",
         lambda: _fig4(a, m), _missing(a, "velocity")),
        ("fig5_velocity_gps", "(5) Forward velocity from GPS", lambda: _fig5(a, m), no_gps),
        ("fig7_dynamics", "w X' against y''_obs (the lab's dynamics check)",
         lambda: _fig7(a, m), _missing(a, "dynamics")),
        ("fig6_trajectory", "(6) Trajectory from GPS and from the IMU", lambda: _fig6(av, m),
         None if tr is not None else (_missing(a, "deadreckon") or "no track")),
        ("fig9_error_growth", "Dead-reckoning error growth against the datasheet",
         lambda: _fig9(a, m),
         _missing(a, "deadreckon") or (None if a.deadreckon is not None else
                                       "no GPS to measure the error against")),
    ]
    if ts is not None:
        jobs.append(("fig10_truth_errors", "Errors against the simulation truth",
                     lambda: _fig10(a, m), None))
    fusion_ok = getattr(a, "fusion", None) is not None
    jobs.append(("fig11_fusion", "GPS/INS fusion: track, outage error growth, estimates",
                 lambda: _fig11(a, m), None if fusion_ok else (
                     _missing(a, "fusion") or "the fusion did not run")))
    return jobs


def draw_figures(a: Any, m: dict, *, workers: int | None = None) -> dict[str, FigureBlock]:
    """{key: block} of every figure but the fusion's (:data:`FUSION_FIGURES`), drawn as
    :func:`build_report` draws them. They read nothing of the fusion, so a command hands
    them to its renderer while the fusion still runs on the other core (``a`` the
    analysis without it, ``m`` its metrics), then ``build_report(..., drawn=these)``."""
    jobs = [j for j in _figure_jobs(a, m) if j[0] not in FUSION_FIGURES]
    return {b.key: b for b in render_figures(jobs, workers=workers)}


LATER = "drawn in another process meanwhile"
"""The ``missing_reason`` of a figure :func:`build_report` left to another call (``later``):
:func:`imunav.report.html.with_figures` puts it in."""


def build_report(a: Any, m: dict, *, workers: int | None = None,
                 drawn: Mapping[str, FigureBlock] | None = None,
                 later: Collection[str] = ()) -> tuple[ReportDoc, dict[str, bytes]]:
    """(the report document, {figure key: PNG bytes}); the figures are drawn by
    :func:`render_figures` (``workers`` processes, default one per CPU), except those
    already in ``drawn`` (:func:`draw_figures` of the same analysis before its fusion)
    and those of ``later`` (being drawn by :func:`draw_figures` at the same time: left as
    blocks without a PNG, missing reason :data:`LATER`, for
    :func:`imunav.report.html.with_figures`)."""
    t_start = time.perf_counter()
    has_gps = a.gps_vel is not None
    ts = _truth_section(m)
    jobs = _figure_jobs(a, m)
    done = dict(drawn or {})
    for key, title, _, _ in jobs:
        if key in later and key not in done:
            done[key] = FigureBlock(key, title, "", None, LATER)
    new = render_figures([j for j in jobs if j[0] not in done], workers=workers)
    done.update((b.key, b) for b in new)
    blocks = {j[0]: done[j[0]] for j in jobs}
    pngs = {k: b.png for k, b in blocks.items() if b.png is not None}
    fig0, fig1, fig2, fig3, fig8, fig4, fig5, fig7, fig6, fig9 = (
        blocks[j[0]] for j in jobs[:10])
    qa = findings(a, m)
    sec_find = Section("findings", "Findings: the lab's questions answered",
                       tuple(f"**{q}** {ans}" for q, ans in qa))
    sections = [sec_find]
    cal_paras = (qa[0][1],)
    sections.append(Section("calibration", "Magnetometer calibration (circles run)", cal_paras,
                            (_calibration_table(m),) if "calibration" in m else (), (fig0,)))
    ht = _heading_table(m)
    sections.append(Section("heading", "Heading (driving run)", (qa[1][1], qa[2][1]),
                            (ht,) if ht else (), (fig1, fig2, fig3, fig8)))
    sections.append(Section("velocity", "Forward velocity", (qa[3][1], qa[4][1]), (),
                            (fig4, fig5)))
    sections.append(Section("dynamics", "Dynamics: w X' and y''_obs", (qa[5][1],), (), (fig7,)))
    sections.append(Section("trajectory", "Trajectory and dead reckoning",
                            (qa[6][1], qa[7][1]), (), (fig6, fig9)))
    sections.append(Section("datasheet", "Navigation without GPS: datasheet against measured",
                            (qa[8][1],)))
    sections.append(Section("fusion", "GPS/INS fusion and the outage test", (
        "An error-state Kalman filter over a strapdown mechanisation (position, velocity, "
        "attitude, gyro and accelerometer biases, the GPS's slow error, the mounting) with "
        "the GPS, the car's no-sideways/no-vertical constraint and the stops, then an RTS "
        "smoother (imunav fuse; docs/fusion.md). The outage test withholds the GPS in windows "
        "along the drive and measures how far the car is off at each window's end.",),
        (), (blocks["fig11_fusion"],)))
    if ts is not None:
        sections.append(replace(ts, figures=(blocks["fig10_truth_errors"],)))
    sections.append(_provenance(a, m))
    sections.append(Section("stages", "Pipeline stages", (
        "What ran, what was skipped and why. A stage that is missing or failed is named here "
        "and its figures are replaced by a note; nothing is filled in.",), (_stages_table(a),)))
    notices = [f"Stage {s.key} {s.state}: {s.message}" for s in a.stages
               if s.state in ("missing", "failed")]
    if getattr(a, "field_mismatch", ""):
        notices.insert(0, a.field_mismatch)
    if getattr(a, "quality", None) is not None:  # the self-checks' banner, worst first
        notices[:0] = a.quality.banner_lines()
    fq = m.get("fusion") or {}
    if fq.get("quality") == "doubtful":
        notices.append(f"GPS/INS fusion doubtful: {fq.get('quality_reason')}")
    if not has_gps:
        notices.append("The driving run has no GPS: heading, velocity and trajectory are not "
                       "compared with GPS in this report.")
    summary = []
    if getattr(a, "field_mismatch", ""):
        summary.append("**The circles run does not match the driving run** (calibrated field "
                       f"radius {fmt(a.field_radius_ratio, '.2f')}x): the heading numbers below "
                       "are not trustworthy.")
    h = m.get("heading") or {}
    if h.get("best_estimate"):
        summary.append(f"Best heading: {HEADING_LABELS.get(h['best_estimate'], h['best_estimate'])}, "
                       f"**{fmt(h['best_rms_vs_gps_course_deg'], '.1f')} deg** RMS against the GPS course.")
    if "calibration" in m:
        summary.append("Hard iron [" + ", ".join(f"{v:+.3f}" for v in m["calibration"]["hard_iron_gauss"])
                       + "] G, soft iron corrected (" + m["calibration"]["model"] + " model).")
    v = m.get("velocity") or {}
    if v.get("rms_vs_gps_mps") is not None:
        summary.append(f"Forward velocity within **{fmt(v['rms_vs_gps_mps'], '.2f')} m/s** RMS of GPS "
                       f"(raw integral {fmt(v['raw_rms_vs_gps_mps'], '.1f')} m/s).")
    dr = m.get("dead_reckoning") or {}
    if dr.get("compared_with_gps"):
        summary.append(f"IMU alone ({dr.get('heading_label') or 'estimated'} heading) stays "
                       f"within 2 m of GPS for a median "
                       f"**{fmt(dr['fair']['median_time_within_2m_s'], '.1f')} s** after a fix "
                       f"(lab comparison, track rotated {fmt(dr['rotation_deg'], '+.1f')} deg onto "
                       f"the first straight: {fmt(dr['time_within_2m_s'], '.1f')} s; scale factor "
                       f"{fmt(dr['scale'], '.3f')}).")
    om = fq.get("outage_median_m") or {}
    if om:
        summary.append("GPS/INS fusion through GPS outages: median "
                       + ", ".join(f"**{fmt(v, '.1f')} m** after {k} s" for k, v in om.items())
                       + " (outage test).")
    ds = m.get("datasheet") or {}
    if ds.get("time_to_2m_s") is not None:
        summary.append(f"VN-100 datasheet: 2 m after {fmt(ds['time_to_2m_s'], '.0f')} s without a fix.")
    title = "imunav report: navigation with IMU and magnetometer"
    if a.truth is not None:
        title += " (simulated demo runs)"
    sub = (f"Circles: {', '.join(a.circles.sources) or 'simulated'} · Driving: "
           f"{', '.join(a.driving.sources) or 'simulated'} · imunav {__version__}")
    doc = ReportDoc(title=title, subtitle=sub, summary=tuple(summary),
                    sections=tuple(sections), notices=tuple(notices),
                    footer=(f"Generated by imunav {__version__}: {_timing(a)}, this page "
                            f"built in {time.perf_counter() - t_start:.1f} s (the command's "
                            "total wall time is printed at its end). Headings are "
                            "magnetic unless marked true; t is seconds since the driving run's "
                            "first IMU sample; maps in UTM metres. Every number here is in "
                            "metrics.json."))
    return doc, pngs
