"""``imunav fuse DRIVING... -o OUT``: GPS-aided inertial navigation of a drive."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result, warn
from ._options import number_in

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "fuse",
        help="GPS/INS fusion: one best trajectory, and how far the IMU carries the car "
        "through GPS outages",
        description="An error-state Kalman filter over a strapdown mechanisation (position, "
        "velocity, attitude, gyro and accelerometer biases, the GPS's slow error, the "
        "mounting) with GPS position and velocity, the car's no-sideways/no-vertical "
        "constraint and the stops, then an RTS smoother. Writes OUT/fused.csv (the IMU-rate "
        "trajectory), OUT/states.csv (biases, mounting, lever arm with 1-sigma), "
        "OUT/outages.json (the outage test: GPS withheld in windows along the drive) and "
        "OUT/fuse.json (settings, fixes used and rejected, latency, mounting). See "
        "docs/fusion.md.",
    )
    p.add_argument("paths", nargs="+", metavar="DRIVING", help="recording(s) of the drive "
                   "(IMU and GPS)")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="output folder")
    p.add_argument("--allan", default=None, metavar="A",
                   help="allan.json from `imunav allan`: the process noise from the measured "
                   "noise (default: the VN-100 datasheet)")
    p.add_argument("--mount", default="auto", metavar="auto|R,P,Y",
                   help="IMU-to-car rotation in degrees (roll, pitch, yaw; e.g. 180,0,0 for "
                   "upside down), or auto (default: estimated from the drive)")
    p.add_argument("--lever-arm", default="0,0,0", metavar="X,Y,Z",
                   help="GPS antenna relative to the IMU in the car frame (forward, right, "
                   "down), m (default 0,0,0)")
    p.add_argument("--gps-lag", default="auto", metavar="S|auto",
                   type=number_in(-2.0, 2.0, flag="--gps-lag", what="the GPS latency",
                                  unit="s", auto=True),
                   help="seconds the GPS stamps are late (default: estimated)")
    p.add_argument("--withhold", action="append", default=[], metavar="A:B",
                   help="ignore the GPS for A <= t < B (seconds since the first IMU "
                   "sample); repeatable")
    p.add_argument("--outages", default="10,30,60", metavar="D,...",
                   help="outage durations of the outage test, s (default 10,30,60; "
                   "'none' skips it)")
    p.add_argument("--calibration", default=None, metavar="C",
                   help="calibration.json from `imunav calibrate`: adds the magnetic heading "
                   "update (tilt-compensated with the filter's attitude, gated by the "
                   "disturbance test and a chi-square gate), used where it helps (see "
                   "--mag-aiding)")
    p.add_argument("--mag-aiding", default="auto", metavar="auto|on|off",
                   help="with --calibration: auto (default: kept when the outage test's "
                   "30 s and 60 s windows end closer to the withheld GPS with it than "
                   "without; fuse.json magnetometer.benefit_ratio), on, or off")
    p.add_argument("--declination", default=None, metavar="DEG",
                   type=number_in(-90.0, 90.0, flag="--declination", what="the declination",
                                  unit="deg"),
                   help="magnetic declination, degrees east (default: the WMM at the first "
                   "fix)")
    p.add_argument("--scale-factors", action="store_true",
                   help="also estimate the gyro and accelerometer scale-factor errors (six "
                   "more states; written to states.csv and fuse.json)")
    p.add_argument("--no-smooth", action="store_true",
                   help="the forward filter only (what a real-time system has)")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def _floats(text: str, flag: str, count: int | None = None) -> list[float]:
    import math

    from ..errors import ImunavError

    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        vals = []
    if not vals or (count is not None and len(vals) != count) or not all(
            math.isfinite(v) for v in vals):
        what = f"{count} numbers" if count else "numbers"
        raise ImunavError(f"{flag} {text!r}: give {what} separated by commas")
    return vals


def _withhold(items: list[str]) -> tuple[tuple[float, float], ...]:
    from ..errors import ImunavError

    out = []
    for w in items:
        a, sep, b = w.partition(":")
        try:
            lo, hi = float(a), float(b)
        except ValueError:
            sep = ""
        if not sep or not hi > lo:
            raise ImunavError(f"--withhold {w!r}: give A:B in seconds since the first IMU "
                              "sample, A < B (e.g. --withhold 120:180)")
        out.append((lo, hi))
    return tuple(out)


def _noise(path: str):
    import json
    from pathlib import Path

    from ..allan import AllanAnalysis
    from ..errors import ImunavError
    from ..noise import ImuNoise

    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ImunavError(f"{path}: cannot read an allan.json ({err}); run "
                          "`imunav allan STATIONARY.bag --json allan.json` first") from err
    try:
        if "measured_noise" in d:
            return ImuNoise.from_json(d["measured_noise"])
        return AllanAnalysis.from_json(d).imu_noise()
    except (KeyError, TypeError, ValueError) as err:
        raise ImunavError(f"{path}: not an allan.json of `imunav allan` ({err})") from err


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from ..calibration import MagCalibration
    from ..errors import ImunavError
    from ..fusion import FusionSettings, evaluate_outages, fuse, parse_mount
    from ..fusion.summary import fused_table, fusion_summary, states_table
    from ..io import load

    if args.mag_aiding not in ("auto", "on", "off"):
        raise ImunavError(f"--mag-aiding {args.mag_aiding!r}: give auto, on or off")
    settings = FusionSettings(
        noise=_noise(args.allan) if args.allan else None,
        mount=parse_mount(args.mount),
        lever_arm_v_m=tuple(_floats(args.lever_arm, "--lever-arm", 3)),
        latency_s=None if args.gps_lag == "auto" else float(args.gps_lag),
        withhold=_withhold(args.withhold),
        smooth=not args.no_smooth,
        estimate_scale_factors=args.scale_factors,
        mag_calibration=MagCalibration.load(args.calibration) if args.calibration else None,
        mag_aiding=args.mag_aiding,
        declination_deg=None if args.declination is None else float(args.declination),
    )
    durations = (() if args.outages.strip().lower() == "none"
                 else tuple(_floats(args.outages, "--outages")))
    rec = load(args.paths, import_options(args))
    for w in rec.warnings:
        warn(w)
    from .._jit import compile_ahead
    from ..fusion._compiled import KERNEL_MODULES

    # a first run compiles the fusion's kernels on a second core meanwhile (imunav._jit)
    with compile_ahead(KERNEL_MODULES):
        res = fuse(rec, settings)
        outages = evaluate_outages(res, durations) if durations else None
    summary = fusion_summary(res, rec.require_gps(), outages)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols, table = fused_table(res)
    fmt = ["%.4f", "%.6f", "%.9f", "%.9f", "%.3f", "%.3f", "%.3f", "%.4f", "%.4f", "%.4f",
           "%.4f", "%.4f", "%.4f", "%.3f", "%.4f", "%d"]
    np.savetxt(out / "fused.csv", table, delimiter=",", header=",".join(cols), comments="",
               fmt=fmt)
    scols, stable = states_table(res)
    np.savetxt(out / "states.csv", stable, delimiter=",", header=",".join(scols),
               comments="", fmt="%.9g")
    (out / "outages.json").write_text(json.dumps(
        outages.to_json() if outages else {"reference": None, "durations": []}, indent=2)
        + "\n", encoding="utf-8")
    doc = {"sources": list(rec.sources), "settings": settings.to_json(), **summary}
    (out / "fuse.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    set_result(args, doc)
    for note in res.notes:
        warn(note)
    _print(summary, out)
    return 0


def _print(s: dict, out) -> None:
    f = s["fixes"]
    m = s["mounting"]

    def num(x, spec=".2f"):
        return "n/a" if x is None else format(x, spec)

    print(f"GPS/INS fusion ({'smoothed' if s['smoothed'] else 'forward filter'}): "
          f"quality {s['quality']}{': ' + s['quality_reason'] if s['quality_reason'] else ''}")
    print(f"  GPS fixes: {f['used']} used, {f['rejected']} rejected by the gate, "
          f"{f['stale']} repeated, {f['withheld']} withheld, {f['invalid']} without a fix; "
          f"latency {s['gps_latency_s']:.3f} s")
    print(f"  position {num(s['position_rms_vs_gps_m'])} m RMS from the GPS; heading "
          f"{num(s['heading_rms_vs_gps_course_deg'])} deg RMS from the GPS course")
    mg = s.get("magnetometer") or {}
    if mg.get("available"):
        print(f"  magnetic heading: {mg['reason']}; {mg['rejected']} of {mg['tested']} "
              f"rejected by the gate, {100 * (mg['disturbed_fraction'] or 0):.0f}% of the "
              "samples disturbed")
    print(f"  mounting ({m['source']}): roll {m['roll_deg']:.2f}, pitch {m['pitch_deg']:.2f} "
          f"+/- {num(m['pitch_sigma_deg'])}, yaw {m['yaw_deg']:.2f} +/- "
          f"{num(m['yaw_sigma_deg'])} deg")
    for d in s.get("outages", {}).get("durations", []):
        fu, io = d["fusion"], d["imu_only"]
        print(f"  outage {d['duration_s']:g} s ({d['windows']} windows): median "
              f"{num(fu['median_m'], '.1f')} m, p90 {num(fu['p90_m'], '.1f')} m, max "
              f"{num(fu['max_m'], '.1f')} m; IMU alone {num(io['median_m'], '.1f')} m median")
    print(f"  wrote {out}/fused.csv, states.csv, outages.json, fuse.json")
