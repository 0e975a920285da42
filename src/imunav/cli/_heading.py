"""``imunav heading DRIVING... --calibration calibration.json -o heading.csv``."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result, warn

__all__ = ["register", "run"]

COLUMNS = ("t", "stamp", "yaw_mag_raw_deg", "yaw_mag_deg", "yaw_gyro_deg", "yaw_cf_deg",
           "yaw_imu_deg", "yaw_acf_deg", "mag_weight", "heading_true_deg")


def register(sub) -> None:
    p = sub.add_parser(
        "heading",
        help="magnetometer, gyro and fused heading of a drive, scored against the GPS course",
        description="Heading estimates of a drive: calibrated magnetometer, integrated gyro, "
        "complementary filter and the adaptive complementary filter that trusts the gyro "
        "through magnetic disturbances. Yaw columns are magnetic heading in degrees wrapped "
        "to (-180, 180]; heading_true_deg adds the declination. With a GPS stream every "
        "estimate is scored against the GPS course over ground (speed > 3 m/s).",
    )
    p.add_argument("paths", nargs="+", metavar="DRIVING", help="recording(s) of the drive")
    p.add_argument("--calibration", required=True, help="calibration.json from `imunav calibrate`")
    p.add_argument("-o", "--output", default="heading.csv", help="CSV to write (default heading.csv)")
    p.add_argument("--declination", type=float, default=None, metavar="DEG",
                   help="declination, degrees east (default: WMM at the first GPS fix)")
    p.add_argument("--cutoff", default="0.002", metavar="HZ|auto",
                   help="complementary-filter cut-off in Hz, or 'auto' (chosen on the first "
                   "half of the GPS course; default 0.002)")
    p.add_argument("--filter", choices=["first", "butter"], default="first",
                   help="first-order or Butterworth low-pass (default first)")
    p.add_argument("--order", type=int, default=2, help="Butterworth order (default 2)")
    p.add_argument("--causal", action="store_true",
                   help="causal (live) filters instead of zero-phase forward-backward")
    p.add_argument("--no-adaptive", action="store_true",
                   help="do not gate disturbed magnetometer samples")
    add_tilt_arg(p)
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def _cutoff(text: str):
    from ..errors import ImunavError

    if text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError as err:
        raise ImunavError(f"--cutoff: {text!r} is neither a frequency in Hz nor 'auto'") from err
    if not v > 0:
        raise ImunavError(f"--cutoff: {v} Hz must be positive")
    return v


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..calibration import MagCalibration
    from ..heading import HeadingSettings, estimate_headings
    from ..io import load
    from ..units import wrap_deg_for_output

    settings = HeadingSettings(
        cutoff_hz=_cutoff(args.cutoff), filter_kind=args.filter, filter_order=args.order,
        zero_phase=not args.causal, adaptive=not args.no_adaptive,
        declination_deg=args.declination, tilt_compensate=tilt_setting(args.tilt_compensate),
    )
    cal = MagCalibration.load(args.calibration)
    rec = load(args.paths, import_options(args))
    for w in rec.warnings:
        warn(w)
    imu = rec.require_imu("heading")
    from ._calibrate import check_units

    check_units(rec, imu, ", ".join(str(p) for p in args.paths))
    if rec.gps is None:
        warn("no GPS stream: the estimates are not scored (pass the GPS file too)")
    from .._jit import compile_ahead

    # a first run compiles the heading's kernels on a second core meanwhile (imunav._jit)
    with compile_ahead(("imunav.gpsvel", "imunav.heading", "imunav.filters")):
        res = estimate_headings(imu, rec.gps, cal, settings)
    n = res.stamp_s.shape[0]
    nan = np.full(n, np.nan)
    d = np.degrees

    def deg(x):  # rounded to the 3 decimals written, then wrapped: never -180.000
        return wrap_deg_for_output(d(x), 3)

    cols = [
        res.stamp_s - res.stamp_s[0], res.stamp_s,
        deg(res.yaw_mag_raw), deg(res.yaw_mag), deg(res.yaw_gyro),
        deg(res.yaw_cf), nan if res.yaw_imu is None else deg(res.yaw_imu),
        deg(res.yaw_acf), res.mag_weight, deg(res.heading_true),
    ]
    table = np.column_stack(cols)
    fmt = ["%.4f", "%.6f"] + ["%.3f"] * 6 + ["%.0f", "%.3f"]
    np.savetxt(args.output, table, delimiter=",", header=",".join(COLUMNS), comments="",
               fmt=fmt)
    print(f"{args.output}: {n} samples; cut-off {res.cutoff_hz:g} Hz; declination "
          f"{d(res.declination_rad):.2f} deg ({res.declination_source})")
    for note in res.notes:
        print(f"  {note}")
    if res.scores:
        print("heading vs GPS course (true north, speed > "
              f"{settings.min_speed_mps:g} m/s):")
        print(f"  {'estimate':<22} {'RMS deg':>8} {'mean deg':>9} {'n':>5}  scored on")
        for name, sc in res.scores.items():
            print(f"  {name:<22} {sc.rms_deg:8.2f} {sc.mean_deg:9.2f} {sc.n:5d}  {sc.note}")
    set_result(args, {
        "file": str(args.output), "samples": n, "cutoff_hz": res.cutoff_hz,
        "declination_deg": float(d(res.declination_rad)),
        "declination_source": res.declination_source, "notes": list(res.notes),
        "scores_vs_gps_course": {name: {"rms_deg": sc.rms_deg, "mean_deg": sc.mean_deg,
                                        "std_deg": sc.std_deg, "p95_deg": sc.p95_deg,
                                        "n": sc.n, "note": sc.note}
                                 for name, sc in res.scores.items()}})
    return 0


def add_tilt_arg(p: argparse.ArgumentParser) -> None:
    """``--tilt-compensate [auto|on|off]`` (``imunav heading`` and ``imunav analyze``)."""
    p.add_argument("--tilt-compensate", nargs="?", const="on", default="auto",
                   choices=["auto", "on", "off"],
                   help="level the magnetometer with roll/pitch before computing the yaw: "
                        "on (alone: the unit's ypr, else the accelerometer), off, or auto "
                        "(default: unlevelled or levelled with the ypr, the accelerometer or "
                        "the GPS-aided pitch, whichever agrees best with the gyro)")


def tilt_setting(text: str) -> bool | str:
    """``HeadingSettings.tilt_compensate`` of the ``--tilt-compensate`` value."""
    return {"on": True, "off": False}.get(text, "auto")
