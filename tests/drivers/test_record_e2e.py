"""End to end over pseudo-terminals: emulated VN-100 (40 Hz) and GPS (1 Hz) recorded by
``imunav record`` in a subprocess: a 30 s clean run on its own (its stamp latency checked
line by line against a machine-stall probe, see _stallprobe.py), then three shorter
scenarios at the same time (corruption, unplugs, SIGKILL); the emulators' emission logs
are the oracle: which lines were written, when."""

from __future__ import annotations

import json
import multiprocessing
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from _stallprobe import ProbeResult, StallProbe, assert_every_line, attribute

from imunav.drivers.emulator import Faults, GpsEmulator, Vn100Emulator
from imunav.drivers.serialport import normal_priority, try_realtime
from imunav.model import GpsData, ImuData

pytestmark = pytest.mark.slow

RECORD = [sys.executable, "-c",
          "import sys; from imunav.cli import main; sys.exit(main(sys.argv[1:]))", "record"]


def synthetic(duration_s: float = 40.0, rate: float = 40.0) -> tuple[ImuData, GpsData]:
    """A smooth drive: every IMU line differs (yaw advances), GPS moves north-east."""
    n = int(duration_s * rate)
    t = 1.7e9 + np.arange(n) / rate
    rng = np.random.default_rng(3)
    yaw = np.radians(np.linspace(-170, 170, n))
    ypr = np.column_stack([yaw, np.full(n, 0.01), np.full(n, -0.02)])
    mag = np.column_stack([2e-5 * np.cos(yaw), -2e-5 * np.sin(yaw), np.full(n, 4e-5)])
    acc = np.column_stack([rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), np.full(n, -9.8)])
    gyro = rng.normal(0, 0.01, (n, 3))
    imu = ImuData(stamp_s=t, acc_b=acc, gyro_b=gyro, mag_b=mag, ypr=ypr)
    m = int(duration_s)
    tg = 1.7e9 + np.arange(m, dtype=float)
    lat = 42.3371 + np.arange(m) * 1e-5
    lon = -71.0895 + np.arange(m) * 1e-5
    gps = GpsData(stamp_s=tg, lat_deg=lat, lon_deg=lon, alt_m=np.full(m, 10.5),
                  utm_e_m=np.zeros(m), utm_n_m=np.zeros(m), utm_zone=19, utm_band="T",
                  fix_quality=np.full(m, 2, np.int16), hdop=np.full(m, 1.2),
                  num_sats=np.full(m, 7, np.int16), speed_mps=np.full(m, 1.4),
                  course_rad=np.full(m, 0.78))
    return imu, gps


@dataclass
class Run:
    name: str
    out: Path
    proc: subprocess.Popen
    emu_s: float
    kill_after_s: float | None = None
    errfile: Path | None = None
    t_emulate_ns: int = 0
    t_kill_ns: int = 0
    returncode: int | None = None
    imu_emitted: list = field(default_factory=list)
    gps_emitted: list = field(default_factory=list)
    unplugs: int = 0
    load: float = 0.0
    """1-minute load average per CPU just before the run."""
    probe: ProbeResult | None = None
    """The machine-stall probe's findings during the run (clean run only)."""
    normal_probe: ProbeResult | None = None
    """The same at normal priority (SCHED_OTHER): when a normal thread could not run."""
    pty_probe: ProbeResult | None = None
    """Slow transits through a pty of the probe's own (the kernel's tty path)."""
    policies: dict = field(default_factory=dict)
    """Scheduling policy of the latency-critical threads: the recorder's stamping
    processes and the emulators' writer threads (clean run only)."""


NO_FAULTS = Faults()


def _emulators(tmp: Path, data, spec: dict) -> tuple[Vn100Emulator, GpsEmulator]:
    imu_d, gps_d = data
    name = spec["name"]
    imu = Vn100Emulator(imu_d, rate_hz=40, link=tmp / f"{name}_imu",
                        faults=spec.get("imu_faults", NO_FAULTS), loop=False)
    gps = GpsEmulator(gps_d, link=tmp / f"{name}_gps", faults=spec.get("gps_faults", NO_FAULTS),
                      loop=False)
    return imu, gps


def _host(tmp: Path, data, specs: list[dict], conn, start) -> None:
    """Run the emulators of ``specs`` (in a forked process: no GIL shared with the
    emulators of the latency-measured run)."""
    devs = {s["name"]: _emulators(tmp, data, s) for s in specs}
    conn.send("ready")
    start.wait(120)
    try_realtime(30)
    t0 = {}
    for s in specs:
        t0[s["name"]] = time.time_ns()
        for d in devs[s["name"]]:
            d.start(s["emu_s"])
    for s in specs:
        for d in devs[s["name"]]:
            d.join(s["emu_s"] + 10)
    conn.send({n: (t0[n], imu.emitted, gps.emitted, imu.unplugs)
               for n, (imu, gps) in devs.items()})
    for imu, gps in devs.values():
        imu.stop()
        gps.stop()


def _record(tmp: Path, spec: dict) -> Run:
    name = spec["name"]
    out = tmp / name
    errfile = tmp / f"{name}.stderr"
    with open(errfile, "w") as err:
        proc = subprocess.Popen(
            [*RECORD, "--imu", str(tmp / f"{name}_imu"), "--gps", str(tmp / f"{name}_gps"),
             "-o", str(out), "--imu-rate", "40", *spec.get("extra", ())],
            stdout=subprocess.DEVNULL, stderr=err)
    return Run(name, out, proc, spec["emu_s"], spec.get("kill_after_s"), errfile=errfile)


def _policies(recorder_pid: int) -> dict[str, int]:
    """Scheduling policy of the recorder's child processes (its stamping processes)."""
    import os

    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == recorder_pid:
                out[f"stamper {d.name}"] = os.sched_getscheduler(int(d.name))
    return out


def _drive(rs: list[Run]) -> None:
    """From now on, kill or stop each run's recorder when its scenario says; returns when
    all have ended."""
    t0 = time.monotonic()
    pending = list(rs)
    while pending:
        el = time.monotonic() - t0
        for r in list(pending):
            if r.kill_after_s is not None and el >= r.kill_after_s:
                r.t_kill_ns = time.time_ns()
                r.proc.kill()
                r.returncode = r.proc.wait(10)
                pending.remove(r)
            elif r.kill_after_s is None and el >= r.emu_s + 1.0:
                # a clean stop: Ctrl-C, or SIGTERM (as systemd / docker stop send it)
                r.proc.send_signal(signal.SIGTERM if r.name == "unplug" else signal.SIGINT)
                r.returncode = r.proc.wait(30)
                pending.remove(r)
        time.sleep(0.02)


def _stderr(run: Run) -> str:
    return run.errfile.read_text()


def _wait_ready(run: Run, timeout: float = 60.0) -> None:
    t = time.monotonic()
    while "imunav record: recording" not in _stderr(run):
        if run.proc.poll() is not None or time.monotonic() - t > timeout:
            raise AssertionError(f"{run.name}: recorder did not start: {_stderr(run)}")
        time.sleep(0.02)


def _messages(bagdir: Path) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bagdir]) as r:
        for c, t, d in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(d, c.msgtype)))
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    import os

    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    tmp = tmp_path_factory.mktemp("rec")
    data = synthetic()
    clean = dict(name="clean", emu_s=30.0)
    others = [
        dict(name="corrupt", emu_s=12.0,
             imu_faults=Faults(badsum=0.05, garbage=0.05, seed=1),
             gps_faults=Faults(badsum=0.1, garbage=0.1, seed=2), extra=("--format", "ros1")),
        dict(name="unplug", emu_s=12.0, imu_faults=Faults(disconnect=4.0, unplug=1.0)),
        dict(name="kill", emu_s=10.0, kill_after_s=6.0),
    ]
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe()
    start = ctx.Event()
    host = ctx.Process(target=_host, args=(tmp, data, others, child, start), daemon=True)
    host.start()
    assert parent.poll(60) and parent.recv() == "ready"
    # 1. the clean run on its own: its stamp latency is measured as a recorder runs in
    # the field, without the other scenarios' recorders starting, converting and exiting
    # around it (measured: alongside them 42 lines of 1260 were late, 11-13 of them by
    # the kernel's tty path, which the pty probe saw slow down for every pty; on its own
    # 9-54, 0-11 of them by the tty path)
    imu, gps = _emulators(tmp, data, clean)
    rc = _record(tmp, clean)
    _wait_ready(rc)
    # one sleeping real-time probe per CPU, above all our threads: it logs every moment
    # no user-space thread could run (see _stallprobe); late lines are checked against
    # it, and against the kernel path: a normal-priority probe (the tty layer's kernel
    # worker is such a thread) and a probe timing its own bytes through a pty
    probe = StallProbe().start()
    normal_probe = StallProbe(priority=0).start()
    pty_probe = StallProbe(period_s=0.002, pty=True).start()
    rt = False
    try:
        rc.policies = _policies(rc.proc.pid)
        rt = try_realtime(30)  # the emulators' clock must not wait behind other programs
        rc.t_emulate_ns = time.time_ns()
        imu.start(clean["emu_s"])
        gps.start(clean["emu_s"])
        rc.policies.update({d.kind: os.sched_getscheduler(d._thread.native_id)
                            for d in (imu, gps)})
        _drive([rc])
    finally:
        if rt:
            normal_priority()
        rc.probe = probe.stop()
        rc.normal_probe = normal_probe.stop()
        rc.pty_probe = pty_probe.stop()
    imu.stop()
    gps.stop()
    rc.imu_emitted, rc.gps_emitted, rc.unplugs = imu.emitted, gps.emitted, imu.unplugs
    rc.load = load
    # 2. the fault scenarios, together
    rs = [rc, *(_record(tmp, s) for s in others)]
    for r in rs[1:]:
        _wait_ready(r)
    start.set()
    _drive(rs[1:])
    assert parent.poll(30)
    res = parent.recv()
    host.join(10)
    by = {r.name: r for r in rs}
    for name, (t0_ns, ie, ge, unplugs) in res.items():
        r = by[name]
        r.t_emulate_ns, r.imu_emitted, r.gps_emitted, r.unplugs = t0_ns, ie, ge, unplugs
    return by


def _sent(emitted, status=("sent",)) -> list:
    return [e for e in emitted if e.status in status]


def _dump(att, probe: ProbeResult, emit_ns, stamp_ns, kernel=()) -> None:
    """With IMUNAV_LATENCY_DUMP=path: every line and stall as JSON, for a closer look."""
    import os

    path = os.environ.get("IMUNAV_LATENCY_DUMP")
    if path:
        Path(path).write_text(json.dumps(dict(
            emit_ns=np.asarray(emit_ns).tolist(), stamp_ns=np.asarray(stamp_ns).tolist(),
            stalls=[(x.cpu, x.start_ns, x.end_ns, x.run_delay_ns, x.steal_ticks)
                    for x in probe.stalls],
            kernel=[(x.cpu, x.start_ns, x.end_ns) for x in kernel])))


def test_clean_30s_all_messages_once_and_stamped_within_5ms(runs):
    r = runs["clean"]
    assert r.returncode == 0, _stderr(r)
    m = _messages(r.out)
    sent = _sent(r.imu_emitted)
    assert len(sent) == 1200
    assert len(m["/imu"]) == 1200 and len(m["/imu/mag"]) == 1200
    assert len(m["/gps/fix"]) == 30 and len(m["/gps/vel"]) == 30
    raw = [(t, msg.data) for t, msg in m["/imu/raw"] if msg.data.startswith("$VNYMR")]
    assert Counter(x for _, x in raw) == Counter(e.line for e in sent)  # none lost, none twice
    assert len({e.line for e in sent}) == len(sent)  # every line differs: a unique key
    emitted_at = {e.line: e.t_ns for e in sent}
    emitted_after = {e.line: e.t_after_ns for e in sent}
    emit_ns = np.array([emitted_at[line] for _, line in raw], dtype=np.int64)
    stamp_ns = np.array([t for t, _ in raw], dtype=np.int64)
    dt_ms = (stamp_ns - emit_ns) / 1e6
    assert dt_ms.min() >= 0.0  # stamped after the write, never before
    p50, p90, p95, p99 = np.percentile(dt_ms, [50, 90, 95, 99])
    within = float(np.mean(dt_ms < 5.0))
    # the emulator's own write preempted (t_ns .. t_after_ns wide): for the report
    slow_write = np.array([emitted_after[line] - emitted_at[line] >= 1_000_000
                           for _, line in raw])
    # the GPS sentences too (GGA and RMC, each stamped on its own)
    gsent = {e.line: e.t_ns for e in _sent(r.gps_emitted)}
    graw = [(t, msg.data) for t, msg in m["/gps/raw"] if msg.data in gsent]
    assert len(graw) == len(gsent) == 60
    g_emit = np.array([gsent[line] for _, line in graw], dtype=np.int64)
    g_stamp = np.array([t for t, _ in graw], dtype=np.int64)
    # every line within 5 ms of emission, or late only by time the machine stalled: the
    # real-time probe measured (> 2 ms) that no user-space thread, even at the highest
    # priority, could run (this VM: vCPU descheduled by the host, or a non-preemptible
    # kernel path; see _stallprobe); second, time the kernel's tty path was slow (the
    # pty probe's byte took > 2 ms) or a normal-priority thread could not run (the pty's
    # bytes pass through a normal-priority kernel worker). That excuse
    # holds only because every user-space step of the path is real-time:
    import os

    assert sum(k.startswith("stamper") for k in r.policies) == 2, r.policies
    assert all(p == os.SCHED_FIFO for p in r.policies.values()), r.policies
    att = attribute(np.r_[emit_ns, g_emit], np.r_[stamp_ns, g_stamp], r.probe.stalls,
                    r.normal_probe.stalls + r.pty_probe.stalls)
    msg = (f"latency ms: median {p50:.2f}, p90 {p90:.2f}, p95 {p95:.2f}, p99 {p99:.2f}, "
           f"max {dt_ms.max():.2f}, {within * 100:.1f} % within 5 ms "
           f"({slow_write.sum()} slow emulator writes); load {r.load:.2f} per CPU before "
           f"the run\n{att.summary()}\nreal-time {r.probe.summary()}\n"
           f"normal {r.normal_probe.summary()}\npty {r.pty_probe.summary()}")
    print(msg)
    _dump(att, r.probe, np.r_[emit_ns, g_emit], np.r_[stamp_ns, g_stamp],
          r.normal_probe.stalls + r.pty_probe.stalls)
    assert p50 < 1.0 and within >= 0.9, msg
    # Every line of 1260, strictly, is the bound, but this VM breaks it now and
    # then below anything the probes can see: in 6 of 8 runs every late line was
    # explained, in 2 one line was not (5.0 and 13.4 ms, among 9 and 78 late lines). A
    # recorder that delays lines itself leaves dozens unexplained (test_stallprobe's
    # delayed reader: all of them), so at most 3 of 1260 (0.25 %) are tolerated here.
    assert_every_line(att, "IMU + GPS: ", max_unexplained=3)
    # header stamps of /imu are the same receive stamps
    hdr = sorted(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                 for _, msg in m["/imu"])
    assert hdr == sorted(t for t, _ in raw)
    gdt = (g_stamp - g_emit) / 1e6
    assert gdt.min() >= 0.0 and np.median(gdt) < 1.0, gdt
    summary = json.loads((r.out / "imunav_record.json").read_text())
    assert summary["bad"] == {"imu": {}, "gps": {}} and summary["gaps"] == []
    assert any("configured" in c for c in summary["configured"])
    # the importer reads the recorder's output
    from imunav.io import load

    rec = load(r.out)
    assert len(rec.imu) == 1200
    # 30 fixes, one record each (the importer merges the RMC into the GGA of its second)
    sec = np.round(rec.gps.stamp_s - rec.gps.stamp_s[0])
    assert len(np.unique(sec)) == 30 and len(rec.gps) == 30
    assert np.nanmax(np.abs(rec.imu.acc_b[:, 2] + 9.8)) < 1e-9


def test_corrupted_lines_counted_and_every_good_line_kept(runs):
    r = runs["corrupt"]
    assert r.returncode == 0, _stderr(r)
    m = _messages(r.out)
    good = _sent(r.imu_emitted)
    badsum = _sent(r.imu_emitted, ("badsum",))
    assert len(badsum) >= 10 and len(good) + len(badsum) == 480
    assert len(m["/imu"]) == len(good)
    raw = Counter(msg.data for _, msg in m["/imu/raw"])
    assert all(raw[e.line] == 1 for e in good)
    assert all(raw[e.sent] == 1 for e in badsum)  # the bad lines are kept, as received
    summary = json.loads((r.out / "imunav_record.json").read_text())
    assert summary["bad"]["imu"] == {"checksum": len(badsum)}
    gps_bad = [e for e in _sent(r.gps_emitted, ("badsum",))]
    assert sum(summary["bad"]["gps"].values()) == len(gps_bad)
    assert len(m["/gps/fix"]) == sum("GGA" in e.line for e in _sent(r.gps_emitted))
    assert summary["garbage_bytes"]["imu"] > 0
    # --format ros1: the same messages in a ROS 1 bag
    from rosbags.highlevel import AnyReader

    with AnyReader([r.out / "corrupt.bag"]) as rd:
        n = sum(1 for c, _, _ in rd.messages() if c.topic == "/imu")
    assert n == len(good)


def test_unplug_resumes_the_same_recording(runs):
    r = runs["unplug"]
    assert r.returncode == 0, _stderr(r)
    assert r.unplugs == 2
    assert sorted(p.name for p in r.out.iterdir() if p.suffix == ".mcap") == ["unplug_0.mcap"]
    m = _messages(r.out)
    ev = [json.loads(msg.data) for _, msg in m["/imunav/events"]]
    kinds = [e["event"] for e in ev if e["device"] == "imu"]
    assert kinds.count("disconnect") == 2 and kinds.count("reconnect") == 2
    gaps = [e["gap_s"] for e in ev if e["event"] == "reconnect"]
    assert all(0.9 <= g <= 2.0 for g in gaps), gaps
    # lines written while nobody had the port open (just after each replug) are lost, as
    # with a real device; every other line is there, once
    replug_ns = [r.t_emulate_ns + int(k * 4e9 + 1e9) for k in (1, 2)]
    raw = Counter(msg.data for _, msg in m["/imu/raw"])
    sent = _sent(r.imu_emitted)
    lost = [e for e in sent if raw[e.line] == 0]
    assert all(any(0 <= e.t_ns - t < 1_000_000_000 for t in replug_ns) for e in lost), \
        [(e.t_ns - r.t_emulate_ns) / 1e9 for e in lost]
    assert all(raw[e.line] <= 1 for e in sent)
    assert len(m["/imu"]) == len(sent) - len(lost)
    after = [e for e in sent if e.t_ns > replug_ns[1] + 1_000_000_000]
    assert after and all(raw[e.line] == 1 for e in after)  # it resumed after the 2nd unplug
    summary = json.loads((r.out / "imunav_record.json").read_text())
    assert len(summary["gaps"]) == 2
    assert sum("configured" in c for c in summary["configured"]) >= 6  # reconfigured


def test_sigkill_leaves_a_readable_bag_with_all_but_the_last_second(runs):
    r = runs["kill"]
    assert r.returncode == -signal.SIGKILL
    assert not (r.out / "imunav_record.json").exists()  # it really died mid-run
    m = _messages(r.out)
    raw = Counter(msg.data for _, msg in m["/imu/raw"])
    old = [e for e in _sent(r.imu_emitted) if e.t_ns < r.t_kill_ns - 1_000_000_000]
    assert len(old) > 150
    assert all(raw[e.line] == 1 for e in old)
    n_gga = sum(1 for e in _sent(r.gps_emitted) if "GGA" in e.line and e.t_ns < r.t_kill_ns - 1e9)
    assert len(m["/gps/fix"]) >= n_gga
    from imunav.io import load

    rec = load(r.out)
    assert len(rec.imu) >= len(old)
