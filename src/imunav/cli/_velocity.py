"""``imunav velocity DRIVING... [--method lab|interp|gps_ls] -o velocity.csv``."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from ._common import add_common_args, import_options, set_result, warn

__all__ = ["register", "run", "COLUMNS"]

COLUMNS = ("t", "stamp", "v_imu_raw_mps", "v_imu_mps", "stationary", "bias_mps2", "v_gps_mps")


def register(sub) -> None:
    p = sub.add_parser(
        "velocity",
        help="forward velocity from the accelerometer, bias removed, compared with GPS",
        description="Forward velocity of a drive: the plain integral of acc_x (v_imu_raw_mps) "
        "and the adjusted one (v_imu_mps): gravity leak on slopes removed with the pitch, "
        "accelerometer bias removed at the stops ('lab': the mean of each stop subtracted "
        "from the segment after it; 'interp': interpolated between stops, each segment "
        "closed at zero) or fitted to the GPS speed ('gps_ls'). Also the lab's dynamics "
        "check (yaw rate x speed against the lateral acceleration) and the IMU's offset "
        "from the rotation centre. v_gps_mps is the GPS speed at the IMU stamps.",
    )
    p.add_argument("paths", nargs="+", metavar="DRIVING", help="recording(s) of the drive")
    p.add_argument("-o", "--output", default="velocity.csv",
                   help="CSV to write (default velocity.csv)")
    p.add_argument("--method", choices=["auto", "lab", "interp", "gps_ls"], default="auto",
                   help="bias removal (default auto: with GPS, the method and pitch with the "
                   "lowest RMS on held-out GPS fixes among the plausible ones; interp "
                   "without GPS)")
    p.add_argument("--pitch", choices=["auto", "none", "ypr", "acc", "gps"], default="auto",
                   help="pitch for the gravity leak (default auto: chosen with the method by the "
                   "held-out score; gps-aided for a given gps_ls, none otherwise)")
    p.add_argument("--segment", type=float, default=60.0, metavar="S",
                   help="gps_ls: seconds of constant bias per piece (default 60)")
    p.add_argument("--fit-scale", action="store_true", help="gps_ls: also fit a scale factor")
    p.add_argument("--gps-lag", default="auto", metavar="S|auto",
                   help="seconds the GPS stamps are late (default: estimated)")
    p.add_argument("--lever-arm", default="auto", metavar="M|auto",
                   help="IMU offset ahead of the rotation centre in m, or auto (fitted "
                   "with the dynamics check and the velocity iterated); 0 to ignore")
    p.add_argument("--clamp", action="store_true", help="clamp the velocity to >= 0")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def _number_or_auto(text: str, flag: str) -> float | None:
    from ..errors import ImunavError

    if text.strip().lower() == "auto":
        return None
    try:
        return float(text)
    except ValueError as err:
        raise ImunavError(f"{flag}: {text!r} is neither a number nor 'auto'") from err


def velocity_from_args(args: argparse.Namespace):
    """(recording, VelocityResult, DynamicsResult, PreparedDrive) for the shared velocity
    flags: the drive is prepared once (:func:`imunav.prepare.prepare_drive`) and passed to
    the velocity, as the analysis does."""
    import warnings

    from ..io import load
    from ..prepare import PrepareSettings, prepare_drive
    from ..velocity import (
        VelocitySettings,
        dynamics_check,
        forward_velocity,
        forward_velocity_with_lever_arm,
    )

    rec = load(args.paths, import_options(args))
    for w in rec.warnings:
        warn(w)
    imu = rec.require_imu("velocity")
    if rec.gps is None:
        warn("no GPS stream: the velocity is not scored and gps_ls is not possible "
             "(pass the GPS file too)")
    lever = _number_or_auto(args.lever_arm, "--lever-arm")
    settings = VelocitySettings(
        method=args.method, pitch_source=args.pitch, gps_segment_s=args.segment,
        gps_fit_scale=args.fit_scale, gps_lag_s=_number_or_auto(args.gps_lag, "--gps-lag"),
        clamp_nonnegative=args.clamp, lever_arm_m=lever or 0.0,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # printed below, once each
        drive = prepare_drive(imu, rec.gps, PrepareSettings.from_velocity(settings))
        settings, choice = _auto_choice(imu, rec.gps, settings, drive)
        if lever is None:
            vel, dyn = forward_velocity_with_lever_arm(imu, rec.gps, settings, drive=drive)
        else:
            vel = forward_velocity(imu, rec.gps, settings, drive=drive)
            dyn = dynamics_check(imu, vel.v_mps)
    for w in vel.warnings:
        warn(w)
    if choice is not None:
        print(f"velocity: {choice.note}", file=sys.stderr)
    return rec, vel, dyn, drive


def _auto_choice(imu, gps, settings, drive):
    """(settings, VelocityChoice or None): method and pitch 'auto' with GPS are chosen by
    their held-out score (:func:`imunav.selection.choose_velocity`), with the prepared
    drive's GPS latency."""
    if settings.method != "auto" or settings.pitch_source != "auto" or not drive.has_gps:
        return settings, None
    from ..selection import choose_velocity
    from ..velocity import moving_mean_speed_mps

    if settings.gps_lag_s is None:
        settings = replace(settings, gps_lag_s=drive.latency_s)
    choice = choose_velocity(imu, gps, settings, drive=drive,
                             mean_speed_mps=moving_mean_speed_mps(drive.gps_vel.speed_mps))
    return replace(settings, method=choice.method, pitch_source=choice.pitch_source), choice


def run(args: argparse.Namespace) -> int:
    import numpy as np

    rec, vel, dyn, _ = velocity_from_args(args)
    t = vel.stamp_s
    n = t.shape[0]
    v_gps = np.full(n, np.nan)
    ok = np.isfinite(vel.gps_speed_mps)
    if ok.sum() >= 2:  # GPS stamps already corrected for the lag
        v_gps = np.interp(t, vel.gps_stamp_s[ok], vel.gps_speed_mps[ok], left=np.nan,
                          right=np.nan)
    table = np.column_stack([t - t[0], t, vel.v_raw_mps, vel.v_mps,
                             vel.stationary.astype(float), vel.bias_mps2, v_gps])
    np.savetxt(args.output, table, delimiter=",", header=",".join(COLUMNS), comments="",
               fmt=["%.4f", "%.6f", "%.4f", "%.4f", "%.0f", "%.5f", "%.4f"])
    if rec.gps is None:
        lag = "none (no GPS)"
    elif np.isfinite(vel.gps_lag_std_s):
        lag = f"{vel.gps_lag_s:.2f} +/- {vel.gps_lag_std_s:.2f} s (estimated)"
    else:
        lag = f"{vel.gps_lag_s:.2f} s"
    print(f"{args.output}: {n} samples, {t[-1] - t[0]:.1f} s; method {vel.method}, pitch "
          f"{vel.pitch_source}, {vel.n_stops} stops, GPS lag {lag}, "
          f"lever arm {dyn.x_c_m:.2f} +/- {dyn.x_c_std_m:.2f} m")
    if not vel.score.n:
        print("  no GPS: no comparison" if rec.gps is None else
              "  no usable GPS speed inside the IMU span: no comparison")
    else:
        print(f"  vs GPS speed ({vel.score.n} fixes): adjusted RMS {vel.score.rms_mps:.2f} m/s "
              f"(mean {vel.score.mean_mps:+.2f}, max {vel.score.max_abs_mps:.2f}); plain "
              f"integral RMS {vel.score_raw.rms_mps:.1f} m/s")
        if vel.method == "gps_ls":
            print("  (gps_ls was fitted to this GPS: the score is in-sample)")
    print(f"  dynamics check: corr(w X', y''_obs) {dyn.correlation:.3f}, RMS difference "
          f"{dyn.rms_diff_mps2:.2f} m/s^2 over {dyn.n_used} samples")
    set_result(args, {"velocity": vel.to_json(), "dynamics": dyn.to_json()})
    return 0
