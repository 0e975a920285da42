"""``imunav record``: record a VN-100 and a GPS puck into a crash-safe ROS 2 bag."""

from __future__ import annotations

import argparse

from ._common import add_common_args, set_result

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record", help="record a VN-100 and a GPS puck (serial) into a ROS 2 bag (mcap)",
        description="Record the IMU and GPS serial devices into a ROS 2 bag directory "
        "(mcap storage: sensor_msgs/Imu, MagneticField, NavSatFix and the raw lines). "
        "The bag is readable at every moment: if the recorder is killed or the disk fills, "
        "everything up to the last second is kept. Stop with Ctrl-C.")
    p.add_argument("--imu", help="IMU serial device: a path (/dev/ttyUSB0) or usb:VID:PID")
    p.add_argument("--gps", help="GPS serial device: a path (/dev/ttyACM0) or usb:VID:PID")
    p.add_argument("-o", "--out", help="bag directory to create (e.g. RUN)")
    p.add_argument("--imu-rate", type=int, default=None, metavar="HZ",
                   help="configure the VN-100: async output VNYMR at this rate "
                        "(1, 2, 4, 5, 10, 20, 25, 40, 50, 100 or 200 Hz); default: leave as is")
    p.add_argument("--imu-baud", type=int, default=115200, help="IMU baud rate (115200)")
    p.add_argument("--gps-baud", type=int, default=4800, help="GPS baud rate (4800)")
    p.add_argument("--format", choices=["mcap", "ros1"], default="mcap",
                   help="mcap: ROS 2 bag (default); ros1: also write RUN/RUN.bag at the end")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--no-realtime", action="store_true",
                   help="do not ask for real-time priority for the serial readers")
    p.add_argument("--finalize", metavar="RUN", default=None,
                   help="give a bag whose recorder was killed its full MCAP index and exit "
                        "(it is readable without; this makes every tool open it fast)")
    p.add_argument("--list-ports", action="store_true",
                   help="list the serial ports (path, USB VID:PID, description) and exit")
    add_common_args(p, imports=False)  # it records devices, it reads no recording
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..drivers.recorder import RecordSettings, record
    from ..drivers.serialport import list_ports
    from ..errors import DeviceError

    if args.finalize:
        from ..drivers.bag import finalize_bag

        res = finalize_bag(args.finalize)
        counts = ", ".join(f"{k} {v}" for k, v in res.counts.items() if v)
        print(f"{res.mcap_path}: complete ({counts})")
        set_result(args, {"path": str(res.mcap_path), "counts": dict(res.counts)})
        return 0
    if args.list_ports:
        ports = list_ports()
        for port in ports:
            usb = f"usb:{port.vid:04x}:{port.pid:04x}" if port.vid is not None else "-"
            print(f"{port.device}\t{usb}\t{port.serial_number or ''}\t{port.description}")
        set_result(args, {"ports": [{"device": p.device, "vid": p.vid, "pid": p.pid,
                                     "serial_number": p.serial_number,
                                     "description": p.description} for p in ports]})
        return 0
    if not args.out:
        raise DeviceError("record: give the output bag directory with -o RUN")
    if args.imu is None and args.gps is None:
        raise DeviceError("record: give --imu and/or --gps (a device path or usb:VID:PID)")
    settings = RecordSettings(
        out=Path(args.out), imu=args.imu, gps=args.gps, imu_baud=args.imu_baud,
        gps_baud=args.gps_baud, imu_rate_hz=args.imu_rate, duration_s=args.duration,
        fmt=args.format, status=not args.quiet, realtime=not args.no_realtime)
    if args.imu_rate is not None:
        from ..protocol.vn100 import set_output_rate

        set_output_rate(args.imu_rate)  # validate before opening anything
    result = record(settings)
    set_result(args, result.to_json())
    counts = ", ".join(f"{k} {v}" for k, v in result.counts.items() if v)
    bad = "; ".join(f"{d}: " + ", ".join(f"{r} {n}" for r, n in b.items())
                    for d, b in result.bad.items() if b)
    print(f"recorded {result.duration_s:.1f} s into {result.path} ({counts})")
    if bad:
        print(f"bad lines kept on the raw topics: {bad}")
    for dev, _t, gap in result.gaps:
        print(f"{dev} was disconnected for {gap:.1f} s (the recording continued)")
    for c in result.configured:
        print(c)
    return 0
