"""Parsing speed of ``$VNYMR`` text logs and GGA sentences (imunav vs pynmea2), and
optionally the stamp latency of the serial reader over a pseudo-terminal.

    .venv/bin/python benchmarks/bench_parse.py [--quick] [--latency]
    .venv/bin/python benchmarks/bench_parse.py --latency-only [--seconds 20] [--no-probe]

With ``--latency`` the stall probes of tests/drivers/_stallprobe.py run alongside and
every late line (>= 5 ms) is attributed: excused by a machine stall, by a kernel-path
(tty) stall, or unexplained.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from imunav.protocol import nmea
from imunav.protocol import vn100 as vn


def vnymr_lines(n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    ypr = rng.uniform(-3, 3, (n, 3)) * [1, 0.3, 0.3]
    mag = rng.normal(0, 3e-5, (n, 3))
    acc = rng.normal(0, 2, (n, 3)) + [0, 0, -9.8]
    gyro = rng.normal(0, 0.3, (n, 3))
    return vn.format_vnymr_block(ypr, mag, acc, gyro)


def gga_lines(n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    lat = 42.33 + rng.normal(0, 0.01, n)
    lon = -71.09 + rng.normal(0, 0.01, n)
    return [nmea.format_gga(float(i % 86400), float(a), float(o), fix_quality=2, num_sats=7,
                            hdop=1.2, alt_m=10.5, geoid_sep_m=-33.8)
            for i, (a, o) in enumerate(zip(lat, lon, strict=True))]


def best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def bench_parsing(n: int) -> None:
    lines = vnymr_lines(n)
    text = ("\r\n".join(lines) + "\r\n").encode()
    vn.parse_vnymr_text(text[:2000])  # compile (numba caches to disk after the first run)
    vn.parse_vnymr_block(lines[:10])
    rows = []
    dt = best(lambda: vn.parse_vnymr_text(text))
    rows.append(("$VNYMR text log (bytes) parse_vnymr_text", n, dt))
    dt = best(lambda: vn.parse_vnymr_block(lines))
    rows.append(("$VNYMR list of str     parse_vnymr_block", n, dt))
    k = min(n, 50_000)
    dt = best(lambda: [vn.parse_vnymr(x) for x in lines[:k]], 1)
    rows.append(("$VNYMR per line        parse_vnymr", k, dt))
    g = gga_lines(min(n, 100_000))
    m = len(g)
    dt = best(lambda: nmea.parse_nmea_block(g), 1)
    rows.append(("GGA list of str        parse_nmea_block", m, dt))
    dt = best(lambda: [nmea.parse_gga(x) for x in g], 1)
    rows.append(("GGA per line           nmea.parse_gga", m, dt))
    try:
        import pynmea2

        dt = best(lambda: [pynmea2.parse(x, check=True) for x in g], 1)
        rows.append(("GGA per line           pynmea2.parse (lazy fields)", m, dt))

        def values(x):
            p = pynmea2.parse(x, check=True)
            return (p.timestamp, p.latitude, p.longitude, int(p.gps_qual), int(p.num_sats),
                    float(p.horizontal_dil), float(p.altitude))

        dt = best(lambda: [values(x) for x in g], 1)
        rows.append(("GGA per line           pynmea2.parse + values", m, dt))
    except ImportError:
        rows.append(("GGA pynmea2 (not installed)", 0, float("nan")))
    bad = list(lines)
    rng = np.random.default_rng(1)
    for i in rng.choice(n, n // 20, replace=False):
        bad[i] = bad[i][:40] + "9" + bad[i][41:]
    dt = best(lambda: vn.parse_vnymr_block(bad))
    b = vn.parse_vnymr_block(bad)
    rows.append((f"$VNYMR 5% corrupt ({sum(b.bad.values())} rejected) block", n, dt))
    print(f"{'case':58s} {'lines':>9s} {'seconds':>9s} {'lines/s':>12s}")
    for name, count, t in rows:
        print(f"{name:58s} {count:9d} {t:9.4f} {count / t:12,.0f}")


def _stallprobe():
    """tests/drivers/_stallprobe.py (the machine-stall probe the e2e test uses)."""
    from pathlib import Path

    here = str(Path(__file__).resolve().parents[1] / "tests" / "drivers")
    if here not in sys.path:
        sys.path.insert(0, here)
    import _stallprobe

    return _stallprobe


def bench_latency(seconds: float, stamp_process: bool = True, probe: bool = True,
                  period_s: float = 0.001) -> None:
    """Writer here, SerialLineSource (the recorder's reader: a stamping child process, or
    with ``--thread`` the former reader thread) in a subprocess on a pty; with ``probe``
    the stall probes of tests/drivers/_stallprobe.py run alongside (machine: real-time,
    one per CPU, sleeping ``period_s``; kernel path: normal priority, and a pty of their
    own) and every late line is attributed: excused by a machine stall, by a
    kernel-path stall, or unexplained (the e2e test fails on those)."""
    import tty

    from imunav.drivers.serialport import normal_priority, try_realtime

    m, s = os.openpty()
    tty.setraw(s)
    path = os.ttyname(s)
    os.close(s)
    os.set_blocking(m, False)  # never block on a full pty: a lost line shows in the count
    code = f"""
import sys, time, threading
from imunav.drivers.serialport import SerialLineSource
out = []
src = SerialLineSource("imu", {path!r}, 115200, on_line=lambda n, sl: out.append(sl),
                       on_event=lambda e: None, stamp_process={stamp_process})
src.open_once(); src.start(); src.connected.wait(10); print("ready", flush=True)
time.sleep({seconds} + 2.0); src.stop()
print(" ".join(f"{{int(sl.line[1:].split(b',')[0])}}:{{sl.stamp_ns}}" for sl in out))
"""
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    probes = []
    if probe:
        sp_mod = _stallprobe()
        probes = [sp_mod.StallProbe(period_s=period_s).start(),
                  sp_mod.StallProbe(priority=0).start(),
                  sp_mod.StallProbe(period_s=0.002, pty=True).start()]
    rt = try_realtime(20)  # as the emulators write: on time even on a busy machine
    n = int(seconds * 40)
    sent = np.zeros(n, dtype=np.int64)
    t0 = time.time_ns()
    for k in range(n):
        due = t0 + k * 25_000_000
        while (left := due - time.time_ns()) > 0:
            time.sleep(left / 1e9)
        sent[k] = time.time_ns()
        try:
            os.write(m, b"$%d," % k + b"0" * 110 + b"\r\n")
        except BlockingIOError:
            pass
    if rt:
        normal_priority()
    got = [x.split(":") for x in p.communicate(timeout=seconds + 30)[0].split()]
    results = [x.stop() for x in probes]
    os.close(m)
    k_got = np.array([int(k) for k, _ in got], dtype=np.int64)
    stamps = np.array([int(t) for _, t in got], dtype=np.int64)
    d = (stamps - sent[k_got]) / 1e6
    pct = np.percentile(d, [50, 90, 95, 99, 100])
    how = "stamping process" if stamp_process else "reader thread"
    print(f"\nstamp latency over a pty ({how}), 40 Hz, {len(d)}/{n} lines received "
          f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print("median {:.3f} ms, p90 {:.3f}, p95 {:.3f}, p99 {:.3f}, max {:.3f} ms".format(*pct))
    print(f"within 5 ms: {np.mean(d < 5) * 100:.1f} %")
    if results:
        machine, normal, pty = results
        for name, r in zip(("real-time", "normal", "pty"), results, strict=True):
            print(f"{name} {r.summary()}")
        att = sp_mod.attribute(sent[k_got], stamps, machine.stalls,
                               normal.stalls + pty.stalls)
        print(att.summary())
        un = np.flatnonzero(att.unexplained)
        if len(un):
            print("unexplained lines (index: latency ms):",
                  ", ".join(f"{i}: {att.latency_ms[i]:.2f}" for i in un))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100,000 lines instead of 1,000,000")
    ap.add_argument("--latency", action="store_true", help="also measure pty stamp latency")
    ap.add_argument("--thread", action="store_true",
                    help="--latency with the reader thread instead of the stamping process")
    ap.add_argument("--no-probe", action="store_true",
                    help="--latency without the stall probes alongside")
    ap.add_argument("--latency-only", action="store_true", help="skip the parsing benchmark")
    ap.add_argument("--seconds", type=float, default=None, help="--latency duration, s")
    ap.add_argument("--probe-period", type=float, default=1.0,
                    help="sleep of the real-time stall probe, ms")
    a = ap.parse_args()
    if not a.latency_only:
        bench_parsing(100_000 if a.quick else 1_000_000)
    if a.latency or a.latency_only:
        secs = a.seconds if a.seconds else (5.0 if a.quick else 20.0)
        bench_latency(secs, stamp_process=not a.thread, probe=not a.no_probe,
                      period_s=a.probe_period / 1e3)


if __name__ == "__main__":
    main()
