"""``imunav deadreckon DRIVING... --calibration calibration.json -o trajectory.csv``."""

from __future__ import annotations

import argparse

from ._common import add_common_args, set_result, warn
from ._options import number_in
from ._velocity import velocity_from_args

__all__ = ["register", "run", "COLUMNS", "HEADINGS"]

COLUMNS = ("t", "stamp", "e_m", "n_m", "gps_e_m", "gps_n_m", "err_m", "v_imu_mps",
           "heading_true_deg")
HEADINGS = ("acf", "cf", "gyro", "mag", "imu", "gps")


def register(sub) -> None:
    p = sub.add_parser(
        "deadreckon",
        help="dead-reckoned trajectory from IMU velocity and heading, compared with GPS",
        description="Dead reckoning: the forward velocity (as in `imunav velocity`) rotated "
        "by the heading and integrated, in UTM metres. Two comparisons with GPS are "
        "printed: (a) the lab's (start and first straight segment aligned, scale reported) "
        "and (b) a fair one: from a start point every 10 s while moving the IMU navigates "
        "alone for 60 s (position, speed and heading offset from GPS at the start only, "
        "the accelerometer bias from the GPS before it); error after 10/30/60 s, time "
        "within 2 m and drift per distance. The CSV holds the aligned track (a).",
    )
    p.add_argument("paths", nargs="+", metavar="DRIVING", help="recording(s) of the drive")
    p.add_argument("--calibration", default=None,
                   help="calibration.json from `imunav calibrate` (needed for the "
                   "acf, cf, gyro and mag headings)")
    p.add_argument("--heading", choices=HEADINGS, default="acf",
                   help="heading used: adaptive complementary filter (acf, default), "
                   "complementary filter (cf), integrated gyro (gyro), calibrated "
                   "magnetometer (mag), the unit's own yaw (imu), or the GPS course (gps: "
                   "a reference, not IMU-only)")
    p.add_argument("--declination", default=None, metavar="DEG",
                   type=number_in(-180, 180, flag="--declination", what="the declination",
                                  unit="deg"),
                   help="declination, degrees east (default: WMM at the first GPS fix)")
    p.add_argument("-o", "--output", default="trajectory.csv",
                   help="CSV to write (default trajectory.csv)")
    p.add_argument("--method", choices=["auto", "lab", "interp", "gps_ls"], default="auto",
                   help="velocity bias removal (as in `imunav velocity`, default auto)")
    p.add_argument("--pitch", choices=["auto", "none", "ypr", "acc", "gps"], default="auto",
                   help="pitch for the velocity's gravity leak (default auto)")
    p.add_argument("--segment", default=60.0, metavar="S",
                   type=number_in(0, None, lo_open=True, flag="--segment",
                                  what="the bias piece length", unit="s"),
                   help="gps_ls: seconds of constant bias per piece (default 60)")
    p.add_argument("--fit-scale", action="store_true", help="gps_ls: also fit a scale factor")
    p.add_argument("--gps-lag", default="auto", metavar="S|auto",
                   help="seconds the GPS stamps are late (default: estimated)")
    p.add_argument("--lever-arm", default="auto", metavar="M|auto",
                   help="IMU offset ahead of the rotation centre, m, or auto (default)")
    p.add_argument("--clamp", action="store_true", help="clamp the velocity to >= 0")
    p.add_argument("--horizon", default=60.0, metavar="S",
                   type=number_in(0, None, lo_open=True, flag="--horizon",
                                  what="the IMU-only horizon", unit="s"),
                   help="(b) seconds of IMU-only navigation from each start (default 60)")
    p.add_argument("--every", default=10.0, metavar="S",
                   type=number_in(0, None, lo_open=True, flag="--every",
                                  what="the spacing of start points", unit="s"),
                   help="(b) seconds between start points (default 10)")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


HEADING_LABELS = {
    "acf": "adaptive complementary filter (acf)",
    "cf": "complementary filter (cf)",
    "gyro": "integrated gyro",
    "mag": "calibrated magnetometer",
}


def _heading(args, rec, imu, gps_latency_s=None):
    """(true heading rad (N,), label). ``gps_latency_s``: the shared GPS latency (the
    velocity's), so that heading and velocity use one value."""
    import numpy as np

    from ..errors import ImunavError

    if args.heading == "gps":
        from ..gpsvel import gps_velocity

        gps = rec.require_gps("the GPS-course heading")
        gv = gps_velocity(gps)
        ok = np.isfinite(gv.course_rad) & (gv.speed_mps > 2.0)
        if ok.sum() < 2:
            raise ImunavError("--heading gps: the GPS never moves faster than 2 m/s")
        # the course belongs to when the fix was taken: its stamp minus the GPS latency
        lag = float(gps_latency_s) if gps_latency_s is not None else 0.0
        psi = np.interp(imu.stamp_s, gps.stamp_s[ok] - lag, np.unwrap(gv.course_rad[ok]))
        return psi, "GPS course over ground (reference, not IMU-only)"
    if args.heading == "imu":
        if imu.ypr is None:
            raise ImunavError("--heading imu: the recording has no yaw from the unit; "
                              "use --calibration with --heading acf")
        if args.declination is not None:
            decl = float(np.radians(args.declination))
        elif rec.gps is not None and len(rec.gps):
            from ..magmodel import declination_rad

            i = int(np.flatnonzero(np.isfinite(rec.gps.lat_deg))[0])
            decl = declination_rad(float(rec.gps.lat_deg[i]), float(rec.gps.lon_deg[i]),
                                   float(rec.gps.stamp_s[i]))
        else:
            decl = 0.0
            warn("no GPS and no --declination: the unit's magnetic yaw is used as true")
        return np.unwrap(imu.ypr[:, 0]) + decl, "the unit's own yaw + declination"
    from ..analyze import deadreckon_heading_true
    from ..calibration import MagCalibration
    from ..heading import HeadingSettings, estimate_headings
    from ._calibrate import check_units

    check_units(rec, imu, ", ".join(str(p) for p in args.paths))

    cal = MagCalibration.load(args.calibration)
    hs = HeadingSettings(declination_deg=args.declination)
    if gps_latency_s is not None:
        from dataclasses import replace

        hs = replace(hs, gps_latency_s=float(gps_latency_s))
    res = estimate_headings(imu, rec.gps, cal, hs)
    decl = res.declination_rad
    psi = deadreckon_heading_true(res, args.heading)
    default = " (the default)" if args.heading == "acf" else ""
    return (np.asarray(psi, float),
            f"{HEADING_LABELS[args.heading]}{default} + declination "
            f"{np.degrees(decl):.2f} deg ({res.declination_source})")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..analyze import imu_only_forward_acceleration
    from ..deadreckon import DeadReckonSettings, compare_with_gps
    from ..errors import ImunavError

    if args.heading in ("acf", "cf", "gyro", "mag") and args.calibration is None:
        raise ImunavError(f"--heading {args.heading} needs --calibration calibration.json "
                          "(from `imunav calibrate CIRCLES...`), or use --heading imu")
    rec, vel, dyn, drive = velocity_from_args(args)
    imu = rec.require_imu("dead reckoning")
    gps = rec.require_gps("comparing the dead-reckoned track with GPS")
    psi, label = _heading(args, rec, imu, vel.gps_lag_s)
    lever = float(dyn.x_c_m) if np.isfinite(dyn.x_c_m) else 0.0
    # (b) uses the forward acceleration without anything fitted to GPS (the same input as
    # `imunav analyze`)
    acc = imu_only_forward_acceleration(imu, lever, w2_rps2=drive.w2_rps2)
    res = compare_with_gps(
        imu.stamp_s, vel.v_mps, psi, gps, acc_forward_mps2=acc,
        stationary=np.array(drive.stops_imu), yaw_rate_rps=imu.gyro_b[:, 2],
        lever_arm_m=lever,
        gps_lag_s=vel.gps_lag_s,
        settings=DeadReckonSettings(horizon_s=args.horizon, start_every_s=args.every,
                                    report_at_s=tuple(h for h in (10.0, 30.0, 60.0)
                                                      if h <= args.horizon) or (args.horizon,)),
    )
    for w in res.warnings:
        warn(w)
    from ..units import wrap_deg_for_output

    t = res.stamp_s
    table = np.column_stack([t - t[0], t, res.e_m, res.n_m, res.gps_e_m, res.gps_n_m,
                             res.err_m, vel.v_mps, wrap_deg_for_output(np.degrees(psi), 3)])
    fmt = ["%.4f", "%.6f"] + ["%.3f"] * 5 + ["%.4f", "%.3f"]
    np.savetxt(args.output, table, delimiter=",", header=",".join(COLUMNS), comments="",
               fmt=fmt)
    print(f"{args.output}: {t.shape[0]} samples, UTM zone {gps.utm_zone}{gps.utm_band}")
    print(f"  heading: {label}")
    vs = (f"RMS vs GPS {vel.rms_vs_gps_mps:.2f} m/s" if np.isfinite(vel.rms_vs_gps_mps)
          else "no usable GPS speed: no comparison")
    print(f"  velocity {vel.method} ({vs}), GPS latency {vel.gps_lag_s:.2f} s (one value for "
          f"heading and velocity), lever arm {lever:.2f} m")
    print(res.summary())
    set_result(args, {"heading": label, "heading_source": args.heading,
                      "velocity": vel.to_json(), "dynamics": dyn.to_json(),
                      "dead_reckoning": res.to_json()})
    return 0
