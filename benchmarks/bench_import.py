"""Import throughput: imunav.io.load vs plain rosbags deserialisation, on the same bags.

Bags as users have them (:func:`drive_table`, the default): a simulated one-hour 40 Hz
drive written by rosbags' writers in the layouts ``ros2 bag record -a`` / ``rosbag
record -a`` produce (benchmarks/_drivebags.py: the VN-100 driver's custom message with a
$VNYMR string whose length follows the digits, the GPS driver's custom message
interleaved at 1 Hz, /rosout, /tf, /tf_static) in seven formats (MCAP plain / zstd /
lz4 chunks, sqlite3, ROS 1 plain / bz2 / lz4 chunks): imunav.io.load against rosbags
deserialising the IMU and GPS messages (AnyReader.messages(connections=...) +
deserialize), the numbers checked identical; then ``imunav allan`` of 2 h at rest and
``imunav analyze`` of the drive with its circles run, as the commands users type
(subprocesses, end to end), with the import part of each.

    .venv/bin/python benchmarks/bench_import.py                # one-hour drive, 7 formats
    .venv/bin/python benchmarks/bench_import.py --seconds 300  # a shorter drive
    .venv/bin/python benchmarks/bench_import.py --fixed        # the fixed-size table below

The fixed-size table (``--fixed``) generates (in a temporary folder) a ROS 2 MCAP bag and a ROS 1 bag of N custom VN-100-like
IMU messages (the Ruggles ``vn_driver/msg/Vectornav`` layout: header, nested
sensor_msgs/Imu, nested sensor_msgs/MagneticField, raw $VNYMR string) and reports messages/s
for: rosbags raw iteration (no decoding), rosbags per-message deserialisation, and
``imunav.io.load`` (bulk decode + clock/unit inference + cleaning, a full Recording).

    .venv/bin/python benchmarks/bench_import.py            # N = 1,000,000
    .venv/bin/python benchmarks/bench_import.py --quick    # N = 100,000
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

VN_MSG = (
    "std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\n"
    "string vnymr_read\n"
)
VN_TYPE = "vn_driver/msg/Vectornav"
DISTINCT = 2000
"""Distinct payloads serialised with rosbags; the bag repeats them with new log times."""


def _store(ros1: bool):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    s = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    s.register(get_types_from_msg(VN_MSG, VN_TYPE))
    return s


def _payloads(ros1: bool, k: int, t0_ns: int) -> list[bytes]:
    from imunav.protocol import vn100

    s = _store(ros1)
    T = s.types
    rng = np.random.default_rng(0)
    acc = np.round(rng.normal([0, 0, -9.8], 0.3, (k, 3)), 3)
    gyro = np.round(rng.normal(0, 0.05, (k, 3)), 6)
    mag = np.round(rng.normal([0.2, 0.0, -0.45], 0.05, (k, 3)), 4)
    ypr = np.radians(np.column_stack([np.linspace(-170, 170, k), np.zeros(k), np.zeros(k)]))
    lines = vn100.format_vnymr_block(ypr, mag * 1e-4, acc, gyro)
    z9 = np.zeros(9)
    out = []
    for i in range(k):
        ns = t0_ns + i * 25_000_000
        tm = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        z = T["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
        H = T["std_msgs/msg/Header"]
        h = (
            H(seq=i, stamp=tm, frame_id="imu1_frame")
            if ros1
            else H(stamp=tm, frame_id="imu1_frame")
        )
        hz = H(seq=0, stamp=z, frame_id="") if ros1 else H(stamp=z, frame_id="")
        V3 = T["geometry_msgs/msg/Vector3"]
        q = T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=float(np.sin(ypr[i, 0] / 2)), w=float(np.cos(ypr[i, 0] / 2))
        )
        imu = T["sensor_msgs/msg/Imu"](
            header=hz,
            orientation=q,
            orientation_covariance=z9,
            angular_velocity=V3(x=gyro[i, 0], y=gyro[i, 1], z=gyro[i, 2]),
            angular_velocity_covariance=z9,
            linear_acceleration=V3(x=acc[i, 0], y=acc[i, 1], z=acc[i, 2]),
            linear_acceleration_covariance=z9,
        )
        mf = T["sensor_msgs/msg/MagneticField"](
            header=hz,
            magnetic_field=V3(x=mag[i, 0], y=mag[i, 1], z=mag[i, 2]),
            magnetic_field_covariance=z9,
        )
        msg = T[VN_TYPE](header=h, imu=imu, mag_field=mf, vnymr_read=lines[i] + "\r\n")
        out.append(bytes(s.serialize_ros1(msg, VN_TYPE) if ros1 else s.serialize_cdr(msg, VN_TYPE)))
    return out


def make_bag(folder: Path, fmt: str, n: int) -> Path:
    t0 = 1_711_303_183_000_000_000
    ros1 = fmt == "ros1"
    pays = _payloads(ros1, DISTINCT, t0)
    s = _store(ros1)
    if ros1:
        from rosbags.rosbag1 import Writer

        path = folder / "bench.bag"
        with Writer(path) as w:
            c = w.add_connection("/imu", VN_TYPE, typestore=s)
            for i in range(n):
                w.write(c, t0 + i * 25_000_000, pays[i % DISTINCT])
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = folder / "bench_mcap"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/imu", VN_TYPE, typestore=s)
        for i in range(n):
            w.write(c, t0 + i * 25_000_000, pays[i % DISTINCT])
    return path


def bench_rosbags(path: Path, deserialize: bool) -> tuple[float, float, int]:
    from rosbags.highlevel import AnyReader

    c0 = time.process_time()
    t = time.perf_counter()
    n = 0
    with AnyReader([path]) as r:
        if deserialize:
            for c, _, raw in r.messages():
                m = r.deserialize(raw, c.msgtype)
                n += m is not None
        else:
            for _ in r.messages():
                n += 1
    return time.perf_counter() - t, time.process_time() - c0, n


def bench_imunav(path: Path) -> tuple[float, float, int]:
    from imunav.io import load

    c0 = time.process_time()
    t = time.perf_counter()
    rec = load(path)
    return time.perf_counter() - t, time.process_time() - c0, len(rec.imu)


# ------------------------------------------------------------------ bags as users have them


def bench_rosbags_streams(path: Path, topics: tuple[str, ...] = ("/imu", "/gps")):
    """(wall s, cpu s, {topic: deserialised messages}): rosbags reading and deserialising
    the messages of ``topics`` only (what imunav reads), the others skipped unread."""
    from rosbags.highlevel import AnyReader

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _drivebags as D

    c0, t0 = time.process_time(), time.perf_counter()
    out: dict[str, list] = {t: [] for t in topics}
    with AnyReader([path], default_typestore=D.typestore(path.suffix == ".bag")) as r:
        conns = [c for c in r.connections if c.topic in topics]
        for c, _, raw in r.messages(connections=conns):
            out[c.topic].append(r.deserialize(raw, c.msgtype))
    return time.perf_counter() - t0, time.process_time() - c0, out


def same_numbers(rec, msgs: dict[str, list]) -> bool:
    """The imported Recording's numbers equal rosbags' deserialised fields, bit for bit
    (accelerometer, gyro, magnetometer, header stamps; GPS latitude, longitude, altitude)."""
    imu, gps = msgs["/imu"], msgs["/gps"]

    def vec(attr: str, sub: str) -> np.ndarray:
        return np.array([[getattr(getattr(getattr(m, attr), sub), a) for a in "xyz"] for m in imu])

    hdr = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in imu])
    checks = [
        (rec.imu.acc_b, vec("imu", "linear_acceleration")),
        (rec.imu.gyro_b, vec("imu", "angular_velocity")),
        (rec.imu.mag_b, vec("mag_field", "magnetic_field")),
        (rec.imu.header_stamp_ns, hdr),
        (rec.gps.lat_deg, np.array([m.latitude for m in gps])),
        (rec.gps.lon_deg, np.array([m.longitude for m in gps])),
        (rec.gps.alt_m, np.array([m.altitude for m in gps])),
    ]
    return all(a.shape == b.shape and np.array_equal(a, b) for a, b in checks)


def drive_table(folder: Path, seconds: float = 3600.0, formats=None, repeat: int = 2,
                progress=print) -> list[dict]:
    """One row per format: imunav.io.load (best of ``repeat``, warm) against rosbags
    deserialising the IMU and GPS messages (once), the numbers compared."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _drivebags as D

    from imunav.io import load
    from imunav.sim import get_scenario, simulate

    formats = formats or D.FORMATS
    run = simulate(get_scenario("driving", duration_s=seconds), seed=1, rate_hz=40.0)
    msgs: dict[bool, list] = {}
    rows = []
    for fmt in formats:
        ros1 = fmt.startswith("ros1")
        if ros1 not in msgs:
            msgs[ros1] = D.drive_messages(run.recording, ros1)
        sub = folder / fmt
        sub.mkdir()
        path = D.write_messages(sub, fmt, msgs[ros1])
        small = D.write_messages(sub, fmt, msgs[ros1][:4000], name="warm")
        load(small)  # imports, numba cache
        best = None
        for _ in range(max(repeat, 1)):
            c0, t0 = time.process_time(), time.perf_counter()
            rec = load(path)
            got = (time.perf_counter() - t0, time.process_time() - c0)
            best = got if best is None or got[0] < best[0] else best
        rw, rc, ref = bench_rosbags_streams(path)
        n = len(ref["/imu"]) + len(ref["/gps"])
        row = {"format": fmt, "messages": n, "imunav_s": best[0], "imunav_cpu_s": best[1],
               "rosbags_s": rw, "rosbags_cpu_s": rc, "same": same_numbers(rec, ref),
               "mb": sum(f.stat().st_size for f in ([path] if path.is_file() else path.iterdir()))
               / 1e6}
        rows.append(row)
        progress(_drive_line(row))
        del rec, ref
        shutil.rmtree(sub)
    return rows


def _drive_line(r: dict) -> str:
    return (f"{r['format']:10s} {r['mb']:7.1f} MB {r['messages']:8,d} msgs   imunav "
            f"{r['imunav_s']:6.2f} s (cpu {r['imunav_cpu_s']:5.2f})   rosbags {r['rosbags_s']:6.2f} s"
            f" (cpu {r['rosbags_cpu_s']:5.2f})   x{r['rosbags_s'] / r['imunav_s']:5.1f} wall"
            f"  x{r['rosbags_cpu_s'] / max(r['imunav_cpu_s'], 1e-9):5.1f} cpu   identical numbers: "
            f"{'yes' if r['same'] else 'NO'}")


def _cli(*args: str) -> tuple[float, float]:
    """(wall s, cpu s) of ``imunav ARGS`` started as a user starts it (a new process; cpu:
    user + system time of the child, what it costs on a machine shared with others)."""
    import resource

    exe = Path(sys.executable).with_name("imunav")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "imunav.cli", *args]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


_PARTS_CHILD = r"""
import json, os, resource, sys, time
def kids():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime
marks = [("python imports", time.perf_counter(), time.process_time(), kids())]
from imunav.analyze import analyze, load_runs, start_outputs, write_outputs
from imunav.cli import main  # noqa: F401  (what the command imports too)
def mark(label, i=0, n=0):
    marks.append((label, time.perf_counter(), time.process_time(), kids()))
from imunav.report.renderer import start_renderer
renderer = start_renderer()  # as the command: matplotlib prepared on the other core
mark("import (imunav.io.load)")
circles, driving = load_runs([sys.argv[1]], [sys.argv[2]])
from imunav.analyze import STAGES
labels = dict((v, "stage " + k) for k, v in STAGES)
during = []
def prog(label, i, n):
    mark(("during the fusion: " if during else "") + labels.get(label, label))
started = []
def meanwhile(part):  # as the command: while the fusion runs, the CSVs and other figures
    during.append(1)
    started.append(start_outputs(part, sys.argv[3], progress=prog, renderer=renderer))
    during.clear()
a = analyze(circles, driving, progress=prog, meanwhile=meanwhile)
mark("outputs: imports (report, figures)")
write_outputs(a, sys.argv[3], progress=prog, renderer=renderer,
              started=started[0] if started else None)
mark("renderer closed (the CPU of it and of its drawing fork)")
renderer.close()  # as the command's `with` block: the renderer process waited for
mark("END")
out = []
for (l, w, c, k), (_, w1, c1, k1) in zip(marks, marks[1:]):
    out.append((l, w1 - w, c1 - c, k1 - k))
print(json.dumps(out))
sys.stdout.flush()
os._exit(0)  # as the command leaves (imunav.cli.entry)
"""


def analyze_parts(circles: Path, drive: Path, out: Path) -> list[tuple[str, float, float]]:
    """(part, wall s, CPU s) of ``imunav analyze``'s work in a fresh process (warm numba
    cache), the way the command runs it (the renderer forked before the import, the quick
    exit): Python start-up and exit, imports, ``imunav.io.load``, each analysis stage, the
    outputs' own imports, the CSVs and the figures handed to the renderer while the fusion
    runs (``analyze(meanwhile=...)``), metrics.json, the wait for the renderer's figures (its
    CPU and that of the process it forks included), report.html. CPU: this process's
    user + system time plus that of the processes it forked and waited for."""
    import json
    import resource

    def kids() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    k0, t0 = kids(), time.perf_counter()
    res = subprocess.run([sys.executable, "-c", _PARTS_CHILD, str(circles), str(drive), str(out)],
                         check=True, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, kids() - k0
    parts = [(label, w, c + k) for label, w, c, k in json.loads(res.stdout.splitlines()[-1])
             if label != "stage truth" or w > 1e-3]
    labels = {"writing calibration.json and the CSV time series": "outputs: CSV, metrics.json",
              "drawing the figures": "outputs: figures handed to the renderer",
              "waiting for the figures": "outputs: waiting for the renderer",
              "writing report.html and figures/": "outputs: report.html, PNG files"}
    parts = [(labels.get(p, p) if not p.startswith("during the fusion: ") else
              "during the fusion: " + labels.get(p[19:], p[19:]), w, c) for p, w, c in parts]
    inner_w, inner_c = sum(p[1] for p in parts), sum(p[2] for p in parts)
    return [("python start-up and exit", wall - inner_w, cpu - inner_c), *parts,
            ("TOTAL", wall, cpu)]


def commands_table(folder: Path, drive_s: float = 3600.0, still_s: float = 7200.0,
                   fmt: str = "mcap", progress=print) -> list[dict]:
    """``imunav allan`` of ``still_s`` at rest and ``imunav analyze`` of a ``drive_s``
    drive with its circles run (bags in ``fmt``, warm numba cache: each command run once
    before), end to end, with the in-process import time of the same bags."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _drivebags as D

    from imunav.io import load
    from imunav.sim import get_scenario, simulate

    rows = []
    bags = {}
    for name, scen, dur, seed in (("still", "stationary", still_s, 3), ("drive", "driving", drive_s, 1),
                                  ("circles", "circles", None, 0)):
        run = simulate(get_scenario(scen, duration_s=dur), seed=seed, rate_hz=40.0)
        bags[name] = D.write_bag(folder, fmt, run.recording, name=name)
    jobs = [
        ("imunav allan STILL -o OUT", ["allan", str(bags["still"]), "-o", str(folder / "allan")],
         [bags["still"]], f"{still_s / 3600:.3g} h at rest, 40 Hz"),
        ("imunav analyze --circles C --driving D -o OUT",
         ["analyze", "--circles", str(bags["circles"]), "--driving", str(bags["drive"]), "-o",
          str(folder / "analyze")], [bags["circles"], bags["drive"]],
         f"{drive_s / 3600:.3g} h drive + circles, 40 Hz"),
    ]
    for name, args, paths, what in jobs:
        _cli(*args)  # warm: numba cache, file cache
        total, total_cpu = min(_cli(*args) for _ in range(2))
        for p in paths:  # warm this process too
            load(p)
        c0, t0 = time.process_time(), time.perf_counter()
        for p in paths:
            load(p)
        imp, imp_cpu = time.perf_counter() - t0, time.process_time() - c0
        row = {"command": name, "what": what, "format": fmt, "total_s": total,
               "total_cpu_s": total_cpu, "import_s": imp, "import_cpu_s": imp_cpu}
        if name.startswith("imunav analyze"):
            parts = min((analyze_parts(bags["circles"], bags["drive"], folder / "parts")
                         for _ in range(2)), key=lambda p: p[-1][2])
            row["parts"] = parts
        rows.append(row)
        progress(f"{name:48s} {what:32s} {fmt:6s} end to end {total:6.2f} s (cpu {total_cpu:5.2f})"
                 f"   import {imp:5.2f} s (cpu {imp_cpu:5.2f})")
        for label, w, c in row.get("parts", ()):
            progress(f"    {label:44s} {w:6.2f} s wall  {c:6.2f} s cpu")
    return rows


def allan_rows(folder: Path, still_s: float = 7200.0, fmt: str = "mcap",
               repeat: int = 3) -> list:
    """``imunav allan`` of ``still_s`` at rest at 40 Hz from a rosbags-written bag (the
    bag of :func:`commands_table`), end to end as a user starts it, on a warm numba cache
    (one untimed run first): best wall and least CPU of ``repeat`` runs, the run's own CPU
    and its forked plot processes' apart (:func:`bench_coldstart.warm_rows`, which adds the
    row with imunav's bytecode cached where the shell forbids writing it)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _drivebags as D
    from bench_coldstart import _run_child, fill_numba_cache, warm_rows

    from imunav.sim import get_scenario, simulate

    run = simulate(get_scenario("stationary", duration_s=still_s), seed=3, rate_hz=40.0)
    bag = D.write_bag(folder, fmt, run.recording, name="still")
    args = ["allan", str(bag), "-o", str(folder / "allan")]
    env = dict(os.environ)
    fill_numba_cache("allan", env)
    _run_child(args, env)  # warm: numba cache, file cache
    return warm_rows(args, env, f"allan end to end, {still_s / 3600:.3g} h at rest, 40 Hz, {fmt}",
                     "imunav allan STILL -o OUT", repeat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fixed", action="store_true", help="the fixed-size message table instead")
    ap.add_argument("--seconds", type=float, default=3600.0, help="drive length (default 3600)")
    ap.add_argument("--formats", default="", help="comma-separated subset of the formats")
    ap.add_argument("--no-commands", action="store_true", help="skip allan / analyze")
    ap.add_argument("--quick", action="store_true", help="100,000 messages instead of 1,000,000")
    ap.add_argument("-n", type=int, default=None, help="number of messages")
    ap.add_argument("--allan-only", action="store_true",
                    help="only the rows of imunav allan on 2 h at rest (best of 3)")
    args = ap.parse_args()
    if args.allan_only:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _common import format_table

        with tempfile.TemporaryDirectory() as tmp:
            rows = allan_rows(Path(tmp), 2 * args.seconds)
        print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end")
        print(format_table(rows))
        return
    if not args.fixed:
        print(f"imunav import benchmark: a {args.seconds:g} s 40 Hz drive written by rosbags "
              f"(custom messages with strings, GPS interleaved, -a topics); {os.cpu_count()} "
              f"CPUs, load average {os.getloadavg()[0]:.1f}")
        with tempfile.TemporaryDirectory() as tmp:
            drive_table(Path(tmp), args.seconds, [f for f in args.formats.split(",") if f] or None)
            if not args.no_commands:
                commands_table(Path(tmp), args.seconds, 2 * args.seconds)
        return
    n = args.n or (100_000 if args.quick else 1_000_000)
    print(f"imunav import benchmark: {n:,} vn_driver/msg/Vectornav messages per bag")
    print("(wall time, and CPU time of this process: on a shared machine msgs/s follows CPU)")
    print(f"{'bag':8s} {'method':34s} {'wall s':>8s} {'cpu s':>8s} {'msgs/s wall':>12s} "
          f"{'msgs/s cpu':>12s}")
    with tempfile.TemporaryDirectory() as tmp:
        # warm up imports (numpy, pyproj, rosbags typestores) on small bags: steady state
        for fmt in ("mcap", "ros1"):
            warm = Path(tmp) / f"warm_{fmt}"
            warm.mkdir()
            small = make_bag(warm, fmt, 2 * DISTINCT)
            bench_imunav(small)
            bench_rosbags(small, True)
        for fmt in ("mcap", "ros1"):
            t = time.perf_counter()
            path = make_bag(Path(tmp), fmt, n)
            print(f"{fmt:8s} {'(write the bag with rosbags)':34s} {time.perf_counter() - t:8.2f}")
            rows = [
                ("rosbags raw iteration (no decode)", lambda p=path: bench_rosbags(p, False)),
                ("rosbags deserialise per message", lambda p=path: bench_rosbags(p, True)),
                ("imunav.io.load (full Recording)", lambda p=path: bench_imunav(p)),
            ]
            for name, fn in rows:
                dt, cpu, count = fn()
                assert count == n, (name, count, n)
                print(f"{fmt:8s} {name:34s} {dt:8.2f} {cpu:8.2f} {count / dt:12,.0f} "
                      f"{count / max(cpu, 1e-9):12,.0f}")


if __name__ == "__main__":
    main()
