"""``imunav simulate SCENARIO -o OUT``: a simulated run with its ground truth."""

from __future__ import annotations

import argparse

from ._common import add_common_args, set_result

__all__ = ["register", "run"]

_SCENARIOS = ("circles", "driving", "stationary")


def _floats(n: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(x) for x in text.replace(" ", "").split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, "
                                             f"got {text!r}") from None
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, "
                                             f"got {len(vals)}")
        return vals

    return parse


def _scenario(args: argparse.Namespace):
    """The scenario name, or a Scenario built with the speed/radius options."""
    from ..errors import ImunavError
    from ..sim import circles, driving

    if args.speed is not None and not args.speed > 0:
        raise ImunavError("--speed must be positive")
    if args.radius is not None and not args.radius > 0:
        raise ImunavError("--radius must be positive")
    if args.scenario == "circles" and (args.speed is not None or args.radius is not None):
        kw = {}
        if args.speed is not None:
            kw["speed_mps"] = args.speed
        if args.radius is not None:
            kw["radius_m"] = args.radius
        return circles(duration_s=args.duration, **kw)
    if args.scenario == "driving" and args.speed is not None:
        return driving(speed_scale=args.speed, duration_s=args.duration)
    if args.radius is not None or args.speed is not None:
        raise ImunavError(f"--speed/--radius do not apply to the {args.scenario} scenario")
    return args.scenario


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a run (circles, driving, stationary) with ground truth",
        description="Simulate a car with a VN-100 and a GPS puck and write the recording in "
                    "the formats labs produce, plus truth.json and truth.csv.",
    )
    p.add_argument("scenario", choices=_SCENARIOS, help="what the car does")
    p.add_argument("-o", "--out", required=True, help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--format", default="mcap",
                   help="comma-separated: mcap, db3, ros1, standard, csv, log, or 'all' "
                        "(default mcap)")
    p.add_argument("--rate", type=float, default=40.0, help="IMU rate, Hz (1-800, default 40)")
    p.add_argument("--duration", type=float, default=None,
                   help="length of the run, s (default: the scenario's own)")
    p.add_argument("--mag-units", choices=["tesla", "gauss"], default="tesla",
                   help="unit of the magnetic field in the bags (default tesla, as "
                        "sensor_msgs says; many lab drivers write gauss)")
    p.add_argument("--zero-nested-stamps", action="store_true",
                   help="leave the nested imu/mag_field header stamps at 0 in the bags "
                        "(as some lab drivers do)")
    p.add_argument("--speed", type=float, default=None,
                   help="circles: speed, m/s (default 3.8); driving: scale of every cruise "
                        "speed (default 1.0)")
    p.add_argument("--radius", type=float, default=None,
                   help="circles: radius of the circles, m (default 15)")
    p.add_argument("--hard-iron", type=_floats(3, "--hard-iron"), default=None,
                   metavar="X,Y,Z", help="hard-iron offset in the body frame, gauss")
    p.add_argument("--soft-iron", type=_floats(9, "--soft-iron"), default=None,
                   metavar="S11,...,S33", help="soft-iron matrix row by row (9 numbers)")
    p.add_argument("--lever-arm", type=float, default=None,
                   help="IMU ahead of the rotation centre, m (default 1.2)")
    p.add_argument("--mount-yaw", type=float, default=None,
                   help="mounting yaw misalignment, degrees (default 1.5)")
    p.add_argument("--mag-disturbance", type=float, default=None,
                   help="amplitude of magnetic disturbances along the route, gauss (default 0)")
    p.add_argument("--gps-outage", type=_floats(2, "--gps-outage"), action="append",
                   default=None, metavar="START,LENGTH",
                   help="no GPS fixes from START for LENGTH seconds (repeatable)")
    p.add_argument("--gps-dropout", type=float, default=None,
                   help="probability that a single GPS fix is missing (default 0)")
    p.add_argument("--gps-latency", type=float, default=None,
                   help="delay of the GPS stamps after the fix time, s (default 0)")
    add_common_args(p, imports=False)  # it writes recordings, it reads none
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math
    from dataclasses import replace

    import numpy as np

    from ..errors import ImunavError
    from ..sim import FORMATS, SimParams, simulate, write_run
    from ..units import TESLA_PER_GAUSS

    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    if formats == ["all"]:
        formats = list(FORMATS)
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ImunavError(f"--format: unknown {', '.join(bad) or 'empty list'}; choose from "
                          f"{', '.join(FORMATS)} or 'all'")
    p = SimParams()
    changes: dict = {}
    if args.hard_iron is not None:
        changes["hard_iron_t"] = np.array(args.hard_iron) * TESLA_PER_GAUSS
    if args.soft_iron is not None:
        s = np.array(args.soft_iron).reshape(3, 3)
        if abs(np.linalg.det(s)) < 1e-6:
            raise ImunavError("--soft-iron: the matrix is singular; give an invertible matrix "
                              "(identity is 1,0,0,0,1,0,0,0,1)")
        changes["soft_iron"] = s
    if args.lever_arm is not None:
        changes["lever_arm_x_m"] = args.lever_arm
    if args.mount_yaw is not None:
        changes["mount_yaw_rad"] = math.radians(args.mount_yaw)
    if args.mag_disturbance is not None:
        changes["mag_disturbance_t"] = args.mag_disturbance * TESLA_PER_GAUSS
    if args.gps_outage:
        changes["gps_outages"] = tuple(tuple(o) for o in args.gps_outage)
    if args.gps_dropout is not None:
        if not 0.0 <= args.gps_dropout < 1.0:
            raise ImunavError("--gps-dropout: give a probability in [0, 1)")
        changes["gps_dropout_prob"] = args.gps_dropout
    if args.gps_latency is not None:
        changes["gps_latency_s"] = args.gps_latency
    if changes:
        p = replace(p, **changes)
    scenario = _scenario(args)
    sim = simulate(scenario, seed=args.seed, rate_hz=args.rate, duration_s=args.duration,
                   params=p)
    paths = write_run(sim, args.out, formats, mag_units=args.mag_units,
                      zero_nested_stamps=args.zero_nested_stamps)
    tr = sim.truth
    print(f"simulated {args.scenario} (seed {args.seed}): {len(tr)} IMU samples at "
          f"{args.rate:g} Hz, {len(sim.recording.gps)} GPS fixes, {tr.t_s[-1]:.1f} s, "
          f"{tr.distance_m[-1]:.0f} m")
    for path in paths:
        print(f"  {path}")
    set_result(args, {"scenario": args.scenario, "seed": args.seed, "rate_hz": args.rate,
                      "imu_samples": len(tr), "gps_fixes": len(sim.recording.gps),
                      "duration_s": float(tr.t_s[-1]), "distance_m": float(tr.distance_m[-1]),
                      "files": [str(p) for p in paths]})
    return 0
