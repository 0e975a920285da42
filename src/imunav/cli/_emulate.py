"""``imunav emulate``: a VN-100 or GPS puck on a pseudo-terminal, for testing without one."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate", help="emulate a VN-100 or a GPS puck on a pseudo-terminal",
        description="Replay a recording or a simulated run as a serial device on a "
        "pseudo-terminal, in real time, with optional faults; prints the device path. "
        "The VN-100 answers register reads/writes (1, 3, 4, 5, 6, 7).")
    p.add_argument("device", choices=["vn100", "gps"], help="which device to emulate")
    p.add_argument("--pty", action="store_true", required=True,
                   help="create a pseudo-terminal (the only mode)")
    p.add_argument("--link", default=None,
                   help="also create this symlink to the pty (kept across unplugs)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--source", default=None, help="a recording to replay (any format)")
    src.add_argument("--simulate", choices=["circles", "driving", "stationary"], default=None,
                     help="simulate a run (default: circles)")
    p.add_argument("--rate", type=int, default=40, metavar="HZ",
                   help="VN-100 output rate at start (40; the host may change it)")
    p.add_argument("--faults", default=None,
                   help="e.g. garbage=0.01,badsum=0.05,drop=0.01,disconnect=10,unplug=1")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--seed", type=int, default=0, help="simulation seed")
    p.add_argument("--no-loop", action="store_true", help="stop at the end of the data")
    p.add_argument("--emit-log", default=None,
                   help="write every emission (host ns, status, line) to this TSV file")
    add_common_args(p, imports=True)  # --source is read like any recording
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import signal
    import threading

    from ..drivers.emulator import GpsEmulator, Vn100Emulator, load_source, parse_faults

    faults = parse_faults(args.faults)
    sim_s = None if args.duration is None else args.duration + 2.0
    rec = load_source(args.source, args.simulate, rate_hz=float(args.rate), seed=args.seed,
                      duration_s=sim_s, options=import_options(args))
    kw = dict(link=args.link, faults=faults, loop=not args.no_loop)
    if args.device == "vn100":
        dev = Vn100Emulator(rec.require_imu("emulate vn100"), rate_hz=args.rate, **kw)
    else:
        dev = GpsEmulator(rec.require_gps("emulate gps"), **kw)
    print(dev.path, flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: dev._stop.set())
    try:
        dev.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        dev.stop()
        if args.emit_log:
            with open(args.emit_log, "w", encoding="latin-1") as f:
                for e in dev.emitted:
                    f.write(f"{e.t_ns}\t{e.status}\t{e.line}\n")
    statuses: dict[str, int] = {}
    for e in dev.emitted:
        statuses[e.status] = statuses.get(e.status, 0) + 1
    set_result(args, {"device": args.device, "path": str(dev.path),
                      "lines": len(dev.emitted), "by_status": statuses})
    return 0
