"""Probes of machine and kernel stalls for the stamp-latency measurements, and the
attribution of every late line to what they measured.

Why: on this VM (KVM guest, 2 vCPUs, kernel preemption mode "none") even a C program
under SCHED_FIFO that only sleeps wakes > 5 ms late now and then (max ~50-120 ms): the CPU
is not available to *any* user-space thread for a while, so no stamping code can keep
every line within 5 ms. To tell such a stall from a fault of ours (the emulator, the
stamping process), three kinds of probe run beside the measurement:

* :class:`StallProbe` (default): one tiny process per CPU, pinned to it
  (``os.sched_setaffinity``), SCHED_FIFO 80 (above every thread of ours: emulators 20/30,
  stamper 10), memory locked, that sleeps ``period_s`` (1 ms) in a loop and logs every
  wakeup more than ``threshold_s`` (2 ms) late: the interval [when it was due, when it
  ran], CLOCK_REALTIME ns (the clock of ``time.time_ns()``, which stamps and emission
  logs use). Such a wakeup means the highest-priority runnable thread of that CPU did
  not run: the vCPU was descheduled by the host, or the kernel was busy (a
  non-preemptible kernel path of another task, interrupts). Per stall it also notes how
  much the probe spent *waiting on its run queue* (``/proc/thread-self/schedstat``
  run_delay: the CPU ran something else) and the steal ticks of the CPU (``/proc/stat``).
* ``StallProbe(priority=0)``: the same at normal priority (SCHED_OTHER): when a
  normal-priority thread could not run.
* ``StallProbe(pty=True)``: one real-time process that times its own byte through a pty
  of its own every 2 ms. A pty (like a USB serial driver) does not wake the reader
  itself: the writer's bytes go into the tty flip buffer and a kernel worker of the
  unbound workqueue, a normal-priority thread, moves them to the line discipline
  (``tty_flip_buffer_push`` -> ``queue_work(system_unbound_wq, ...)``, drivers/tty/
  tty_buffer.c), which then wakes the reader. A slow transit here means the kernel's
  pty path itself was slow, whoever the reader.

Cost (``process_time``; a wakeup costs 20-50 us of CPU on this VM): the real-time probe
about 5 % of each CPU at 1 ms (10 % at 0.5 ms), the normal one about 1.5 %, the pty probe
about 4 % of one CPU. They never spin; the real-time probe preempts our threads for a few
microseconds per wakeup only.

:func:`attribute` then checks every line: a late line (stamp - emission >= bound) is
*excused* when, once the time inside [emission, stamp] that the machine was stalled is
taken out, it is within the bound (a 2 ms stall cannot excuse a 40 ms delay); failing
that, it is excused by a *kernel-path stall* when the same holds with the normal-priority
and pty probes' stalls added; else it is *unexplained*, and :func:`assert_every_line`
fails on it. A reader delayed on purpose leaves the CPUs idle and the pty path quick, so
it is unexplained (test_stallprobe.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

__all__ = ["Stall", "ProbeResult", "StallProbe", "Attribution", "attribute",
           "assert_every_line"]


@dataclass(frozen=True)
class Stall:
    """One late wakeup of the probe."""

    cpu: int
    start_ns: int
    """When the wakeup was due, CLOCK_REALTIME ns."""
    end_ns: int
    """When the probe ran, CLOCK_REALTIME ns."""
    run_delay_ns: int
    """Of it, the time the probe spent runnable on its run queue (another task held the
    CPU: a non-preemptible kernel path, an interrupt thread); the rest the CPU did not run
    at all as far as the guest sees (steal, or a timer that fired late)."""
    steal_ticks: int
    """Steal ticks (10 ms) the CPU accumulated since the previous stall (or the start)."""

    @property
    def ms(self) -> float:
        return (self.end_ns - self.start_ns) / 1e6


@dataclass(frozen=True)
class ProbeResult:
    """What the probe saw over its run."""

    stalls: tuple[Stall, ...]
    wakeups: tuple[int, ...]
    """Wakeups per CPU."""
    steal_ms: tuple[float, ...]
    """Steal time per CPU over the run (from /proc/stat, 10 ms resolution)."""
    busy_ms: tuple[float, ...]
    """The probe's own CPU time per CPU over the run (its duty)."""
    duration_s: float
    late_1ms: tuple[int, ...]
    """Wakeups more than 1 ms late, per CPU (the threshold for a stall is higher)."""

    @property
    def worst_ms(self) -> float:
        return max((s.ms for s in self.stalls), default=0.0)

    def summary(self) -> str:
        n = len(self.stalls)
        tot = sum(s.ms for s in self.stalls)
        rq = sum(s.run_delay_ns for s in self.stalls) / 1e6
        return (f"probe: {n} stalls > 2 ms over {self.duration_s:.1f} s on "
                f"{len(self.wakeups)} CPUs ({sum(self.wakeups)} wakeups, "
                f"{sum(self.late_1ms)} > 1 ms late), worst {self.worst_ms:.1f} ms, "
                f"total {tot:.0f} ms of which {rq:.0f} ms waiting on the run queue; steal "
                f"{'/'.join(f'{s:.0f}' for s in self.steal_ms)} ms; probe CPU "
                f"{'/'.join(f'{b:.0f}' for b in self.busy_ms)} ms")


# One probe process: pinned, real-time, memory locked, sleeping `period` in a select on
# its stdin (the parent closes it to stop), logging wakeups later than `threshold`.
_PROBE_CODE = r"""
import json, os, select, sys, time
cpu, prio, period_ns, thr_ns = (int(a) for a in sys.argv[1:5])
os.sched_setaffinity(0, {cpu})
try:
    if prio > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except (AttributeError, OSError):
    pass
try:
    import ctypes
    ctypes.CDLL(None, use_errno=True).mlockall(3)  # MCL_CURRENT | MCL_FUTURE
except Exception:
    pass
sched = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
stat = os.open("/proc/stat", os.O_RDONLY)
tag = b"cpu%d " % cpu
def run_delay():
    return int(os.pread(sched, 200, 0).split()[1])
def steal():
    for ln in os.pread(stat, 65536, 0).split(b"\n"):
        if ln.startswith(tag):
            return int(ln.split()[8])
    return 0
mono, real = time.monotonic_ns, time.time_ns
stalls, n, late1 = [], 0, 0
rd0, st0 = run_delay(), steal()
rd, st = rd0, st0
period = period_ns / 1e9
c0 = time.process_time_ns()
m0 = mono()
sys.stdout.write("ready\n"); sys.stdout.flush()
prev = mono()
while True:
    r, _, _ = select.select([0], [], [], period)
    now = mono()
    n += 1
    if r:
        break
    late = now - prev - period_ns
    if late > 1_000_000:
        late1 += 1
        if late > thr_ns:
            t = real()
            rd2, st2 = run_delay(), steal()
            stalls.append((t - late, t, rd2 - rd, st2 - st))
            rd, st = rd2, st2
    prev = mono()
out = dict(cpu=cpu, stalls=stalls, wakeups=n, late1=late1, steal=steal() - st0,
           busy_ns=time.process_time_ns() - c0, dur_ns=mono() - m0)
sys.stdout.write(json.dumps(out) + "\n"); sys.stdout.flush()
"""

# The pty probe: one real-time process that writes a byte into a pty of its own every
# `period` and times how long the kernel takes to make it readable at the other end
# (the same flip buffer -> kernel worker -> line discipline path as the device's bytes).
_PTY_PROBE_CODE = r"""
import json, os, select, sys, time, tty
cpu, prio, period_ns, thr_ns = (int(a) for a in sys.argv[1:5])
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except (AttributeError, OSError):
    pass
try:
    import ctypes
    ctypes.CDLL(None, use_errno=True).mlockall(3)
except Exception:
    pass
m, s = os.openpty()
tty.setraw(s)
mono, real = time.monotonic_ns, time.time_ns
stalls, n, late1 = [], 0, 0
period = period_ns / 1e9
c0 = time.process_time_ns()
m0 = mono()
sys.stdout.write("ready\n"); sys.stdout.flush()
stop = False
while not stop:
    r, _, _ = select.select([0], [], [], period)
    if r:
        break
    t0, w0 = mono(), real()
    os.write(m, b"x")
    got = 0
    while not got:
        r, _, _ = select.select([s, 0], [], [], 1.0)
        if 0 in r:
            stop = True
        if s in r:
            got = len(os.read(s, 4096))
        elif stop:
            break
        else:
            break  # over 1 s: logged as such, the byte is read later
    dt = mono() - t0
    n += 1
    if dt > 1_000_000:
        late1 += 1
        if dt > thr_ns:
            stalls.append((w0, w0 + dt, 0, 0))
out = dict(cpu=cpu, stalls=stalls, wakeups=n, late1=late1, steal=0,
           busy_ns=time.process_time_ns() - c0, dur_ns=mono() - m0)
sys.stdout.write(json.dumps(out) + "\n"); sys.stdout.flush()
"""


class StallProbe:
    """One probe process per CPU (see the module docstring); use as a context manager or
    :meth:`start` / :meth:`stop`."""

    def __init__(self, *, period_s: float = 0.001, threshold_s: float = 0.002,
                 priority: int = 80, cpus: list[int] | None = None,
                 pty: bool = False) -> None:
        """``priority`` 0: an ordinary (SCHED_OTHER) probe instead, which measures how
        late a normal-priority thread may run. ``pty``: instead one process (on no
        particular CPU, as the tty layer's kernel worker) that times its own byte through
        a pty every ``period_s``: a 'stall' is a transit longer than ``threshold_s``."""
        self.code = _PTY_PROBE_CODE if pty else _PROBE_CODE
        if pty:
            cpus = [-1]
        self.period_ns = int(period_s * 1e9)
        self.threshold_ns = int(threshold_s * 1e9)
        self.priority = priority
        self.cpus = sorted(os.sched_getaffinity(0)) if cpus is None else list(cpus)
        self._procs: list[subprocess.Popen] = []
        self.result: ProbeResult | None = None

    def start(self) -> StallProbe:
        for cpu in self.cpus:
            p = subprocess.Popen(
                [sys.executable, "-I", "-S", "-c", self.code, str(cpu), str(self.priority),
                 str(self.period_ns), str(self.threshold_ns)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            self._procs.append(p)
        for p in self._procs:
            line = p.stdout.readline()
            if line.strip() != "ready":
                self._kill()
                raise RuntimeError(f"stall probe did not start: {line!r}")
        return self

    def _kill(self) -> None:
        for p in self._procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)

    def stop(self) -> ProbeResult:
        outs = []
        for p in self._procs:
            p.stdin.close()
        for p in self._procs:
            try:
                line = p.stdout.readline()
                p.wait(10)
            except subprocess.TimeoutExpired:
                self._kill()
                raise
            outs.append(json.loads(line))
        self._procs = []
        stalls = sorted((Stall(o["cpu"], a, b, rd, st) for o in outs
                         for a, b, rd, st in o["stalls"]), key=lambda s: s.start_ns)
        self.result = ProbeResult(
            stalls=tuple(stalls), wakeups=tuple(o["wakeups"] for o in outs),
            steal_ms=tuple(o["steal"] * 10.0 for o in outs),
            busy_ms=tuple(o["busy_ns"] / 1e6 for o in outs),
            duration_s=max(o["dur_ns"] for o in outs) / 1e9,
            late_1ms=tuple(o["late1"] for o in outs))
        return self.result

    def __enter__(self) -> StallProbe:
        return self.start()

    def __exit__(self, *exc) -> None:
        if self._procs:
            if exc[0] is None:
                self.stop()
            else:
                self._kill()


@dataclass(frozen=True)
class Attribution:
    """Every line's latency, and which late lines the measured stalls explain."""

    latency_ms: np.ndarray
    """stamp - emission per line (N,), ms."""
    late: np.ndarray
    """latency >= bound (N,) bool."""
    uncovered_ms: np.ndarray
    """latency minus the machine-stalled time inside [emission, stamp] (N,), ms: what is
    left to explain once the machine's stalls are taken out."""
    excused: np.ndarray
    """late, but within the bound once the machine-stalled time is taken out (N,) bool:
    the line would have been on time had the machine not stalled."""
    uncovered_normal_ms: np.ndarray
    """latency minus the time inside [emission, stamp] when the machine stalled *or* a
    normal-priority thread could not run (N,), ms."""
    excused_normal: np.ndarray
    """late, not excused, but within the bound once the time a normal-priority thread
    could not run is also taken out (N,) bool (the tty layer hands bytes over in a
    normal-priority kernel worker: see the module docstring)."""
    overlaps: np.ndarray
    """[emission, stamp] overlaps a machine stall at all (N,) bool (a weaker criterion)."""
    bound_ms: float
    worst_stall_ms: float
    n_stalls: int

    @property
    def unexplained(self) -> np.ndarray:
        """Late lines that no measured stall explains (N,) bool."""
        return self.late & ~self.excused & ~self.excused_normal

    def summary(self) -> str:
        n = len(self.latency_ms)
        un = self.unexplained
        worst_un = self.latency_ms[un].max() if un.any() else 0.0
        return (f"{n} lines: {self.late.sum()} late (>= {self.bound_ms:g} ms): "
                f"{self.excused.sum()} excused by a machine stall, "
                f"{self.excused_normal.sum()} by a kernel-path stall, "
                f"{un.sum()} unexplained (worst {worst_un:.2f} ms); "
                f"{(self.late & self.overlaps).sum()} late lines overlap a machine stall; "
                f"{self.n_stalls} machine stalls, worst {self.worst_stall_ms:.1f} ms")


def _merge(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The union of intervals as sorted disjoint intervals."""
    if len(starts) == 0:
        return starts, ends
    o = np.argsort(starts, kind="stable")
    s, e = starts[o], np.maximum.accumulate(ends[o])
    new = np.ones(len(s), bool)
    new[1:] = s[1:] > e[:-1]
    idx = np.flatnonzero(new)
    last = np.r_[idx[1:] - 1, len(s) - 1]
    return s[idx], e[last]


def _intervals(stalls) -> np.ndarray:
    """(K, 2) int64 [start, end] ns of :class:`Stall` s or (start_ns, end_ns) pairs."""
    return np.array([(x.start_ns, x.end_ns) if isinstance(x, Stall) else tuple(x)
                     for x in stalls], dtype=np.int64).reshape(-1, 2)


def _covered_ms(e: np.ndarray, s: np.ndarray, iv: np.ndarray) -> np.ndarray:
    """Time inside each [e, s] covered by the union of the intervals ``iv``, ms."""
    a, b = _merge(iv[:, 0], iv[:, 1])
    # overlap of [e, s] with every merged interval (lines x stalls; both are small)
    ov = np.clip(np.minimum(s[:, None], b[None, :]) - np.maximum(e[:, None], a[None, :]),
                 0, None)
    return ov.sum(axis=1) / 1e6


def attribute(emit_ns, stamp_ns, stalls, normal_stalls=(), *,
              bound_ms: float = 5.0) -> Attribution:
    """Latency of each line (emission ``emit_ns`` -> stamp ``stamp_ns``, int ns arrays)
    and its attribution to the machine ``stalls`` (the real-time probe's) and, second,
    to ``normal_stalls`` (the kernel path: the normal-priority probe's and the pty
    probe's); :class:`Stall` s or (start_ns, end_ns) pairs. A late line is excused only if taking the stalled time out of its
    interval brings it within ``bound_ms``: a short stall cannot excuse a long delay."""
    e = np.asarray(emit_ns, dtype=np.int64)
    s = np.asarray(stamp_ns, dtype=np.int64)
    iv = _intervals(stalls)
    ivn = np.concatenate([iv, _intervals(normal_stalls)])
    lat = (s - e) / 1e6
    late = lat >= bound_ms
    unc = lat - _covered_ms(e, s, iv)
    unc_n = lat - _covered_ms(e, s, ivn)
    excused = late & (unc < bound_ms)
    overlaps = ((e[:, None] <= iv[None, :, 1]) & (iv[None, :, 0] <= s[:, None])).any(axis=1)
    worst = float((iv[:, 1] - iv[:, 0]).max() / 1e6) if len(iv) else 0.0
    return Attribution(latency_ms=lat, late=late, uncovered_ms=unc, excused=excused,
                       uncovered_normal_ms=unc_n,
                       excused_normal=late & ~excused & (unc_n < bound_ms),
                       overlaps=overlaps, bound_ms=bound_ms, worst_stall_ms=worst,
                       n_stalls=len(iv))


def assert_every_line(att: Attribution, what: str = "", *, max_unexplained: int = 0) -> None:
    """Every line within the bound, or late only by time a measured stall explains (at
    most ``max_unexplained`` lines not); otherwise AssertionError naming the worst lines."""
    bad = np.flatnonzero(att.unexplained)
    if len(bad) > max_unexplained:
        worst = bad[np.argsort(att.latency_ms[bad])[::-1][:5]]
        raise AssertionError(
            f"{what}{len(bad)} line(s) late with no measured stall to explain it: lines "
            f"{worst.tolist()} at {', '.join(f'{att.latency_ms[i]:.2f}' for i in worst)} "
            f"ms (unexplained part {', '.join(f'{att.uncovered_normal_ms[i]:.2f}' for i in worst)} ms); "
            f"{att.summary()}")
