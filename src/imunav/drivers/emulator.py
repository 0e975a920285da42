"""``imunav emulate``: a VN-100 or a GPS puck on a pseudo-terminal, in real time.

The emulator replays a recording (or a simulated run) as the device would send it:
``$VNYMR`` at the configured rate (register 7, changeable by the host), or GGA + RMC once
a second, each line written whole on a schedule fixed to the start time (no drift). It
answers the VN-100 register commands it implements (read registers 1, 3, 4, 5, 6, 7;
write 5, 6 (0 off or 14 VNYMR), 7), with ``$VNERR`` for the rest, as the unit does.

Faults (``Faults``): random garbage bytes between lines (``garbage``, the line itself
stays good), a corrupted character so the checksum fails (``badsum``), a dropped line
(``drop``), and an unplug every ``disconnect`` seconds for ``unplug`` seconds: the pty
closes (the host's read fails as with a USB unplug) and a new one opens; with
``link`` set, a symlink at that path always points to the current pty, as udev's
``/dev/serial/by-id`` names do, so the host reopens the same path.

Every write is logged in :attr:`PtyDevice.emitted` (host time just before the write,
status, line) for tests and ``--emit-log``.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DeviceError, FormatError, ImunavError
from ..model import GpsData, ImuData, Recording
from ..protocol import vn100 as vn

if TYPE_CHECKING:
    from ..io.options import ImportOptions

__all__ = [
    "Faults",
    "parse_faults",
    "Emission",
    "Vn100Registers",
    "PtyDevice",
    "Vn100Emulator",
    "GpsEmulator",
    "imu_lines",
    "gps_lines",
    "load_source",
]


@dataclass(frozen=True)
class Faults:
    """Fault probabilities per line and the unplug schedule."""

    garbage: float = 0.0
    """Probability of 1-20 random bytes (no ``$``) written before a line."""
    badsum: float = 0.0
    """Probability that one character of a line is corrupted (checksum then fails)."""
    drop: float = 0.0
    """Probability that a line is not sent."""
    disconnect: float = 0.0
    """Unplug every this many seconds (0: never)."""
    unplug: float = 1.0
    """How long each unplug lasts, s."""
    seed: int = 0
    """Seed of the fault generator."""


def parse_faults(spec: str | None) -> Faults:
    """``"garbage=0.01,badsum=0.05,drop=0.01,disconnect=10,unplug=1"`` -> :class:`Faults`."""
    if not spec:
        return Faults()
    kw: dict[str, float] = {}
    names = set(Faults.__dataclass_fields__)
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        key, _, val = part.partition("=")
        key = key.strip()
        if key not in names:
            raise ImunavError(f"--faults: unknown fault {key!r}; use "
                              f"{', '.join(sorted(names))}")
        try:
            kw[key] = int(val) if key == "seed" else float(val)
        except ValueError:
            raise ImunavError(f"--faults: {key}={val!r} is not a number") from None
    f = Faults(**kw)
    for p in ("garbage", "badsum", "drop"):
        if not 0.0 <= getattr(f, p) <= 1.0:
            raise ImunavError(f"--faults: {p} is a probability (0-1), not {getattr(f, p)}")
    if f.disconnect < 0 or f.unplug < 0:
        raise ImunavError("--faults: disconnect and unplug are durations >= 0 s")
    return f


@dataclass(frozen=True)
class Emission:
    """One write of the emulated device."""

    t_ns: int
    """Host time just before the write, ns."""
    status: str
    """'sent', 'badsum', 'dropped', 'unplugged', 'reply'."""
    line: str
    """The sentence (as intended, before corruption, for 'badsum')."""
    sent: str = ""
    """What was actually written (after corruption), without CRLF."""
    t_after_ns: int = 0
    """Host time just after the write returned, ns (``t_ns`` to this brackets the moment
    the bytes reached the pty; a wide bracket means this side was preempted)."""


# --------------------------------------------------------------------------- VN-100 registers
class Vn100Registers:
    """The register subset the emulator implements; :meth:`handle` answers a command."""

    def __init__(self, rate_hz: int = 40, baud: int = 115200) -> None:
        self.values: dict[int, str] = {
            vn.REG_MODEL: "VN-100T-CR",
            vn.REG_SERIAL_NUMBER: "0100012345",
            vn.REG_FIRMWARE_VERSION: "2.1.0.0",
            vn.REG_BAUD_RATE: str(baud),
            vn.REG_ASYNC_OUTPUT_TYPE: str(vn.ASYNC_OUTPUT_CODES["VNYMR"]),
            vn.REG_ASYNC_OUTPUT_RATE: str(rate_hz),
        }

    @property
    def rate_hz(self) -> int:
        return int(self.values[vn.REG_ASYNC_OUTPUT_RATE])

    @property
    def output_on(self) -> bool:
        return self.values[vn.REG_ASYNC_OUTPUT_TYPE] != "0"

    def handle(self, line: bytes) -> str:
        """The unit's reply to one command line (``$VNRRG``/``$VNWRG``; else ``$VNERR``)."""
        def err(code: int) -> str:
            return vn.with_checksum(f"VNERR,{code:02d}")

        try:
            if not vn.verify(line, allow_no_checksum=True):
                return err(3)
            payload = line.strip()[1 : line.strip().rindex(b"*")].decode("ascii")
        except (ValueError, UnicodeDecodeError, FormatError):
            return err(4)
        parts = payload.split(",")
        cmd = parts[0]
        if cmd not in ("VNRRG", "VNWRG"):
            return err(4)
        if len(parts) < 2:
            return err(5)
        try:
            reg = int(parts[1])
        except ValueError:
            return err(7)
        if cmd == "VNRRG":
            if len(parts) > 2:
                return err(6)
            if reg not in self.values:
                return err(8)
            return vn.with_checksum(f"VNRRG,{reg:02d},{self.values[reg]}")
        if reg in (vn.REG_MODEL, vn.REG_SERIAL_NUMBER, vn.REG_FIRMWARE_VERSION):
            return err(9)
        if reg not in self.values:
            return err(8)
        if len(parts) < 3:
            return err(5)
        if len(parts) > 3:
            return err(6)
        v = parts[2]
        try:
            iv = int(v)
        except ValueError:
            return err(7)
        ok = {
            vn.REG_BAUD_RATE: iv in vn.BAUD_RATES,
            vn.REG_ASYNC_OUTPUT_TYPE: iv in (0, vn.ASYNC_OUTPUT_CODES["VNYMR"]),
            vn.REG_ASYNC_OUTPUT_RATE: iv in vn.OUTPUT_RATES_HZ,
        }[reg]
        if not ok:
            return err(7)
        self.values[reg] = str(iv)
        return vn.with_checksum(f"VNWRG,{reg:02d},{iv}")


# --------------------------------------------------------------------------- sources
def imu_lines(imu: ImuData) -> tuple[np.ndarray, list[str]]:
    """(seconds since the first sample (N,), ``$VNYMR`` lines) of an IMU stream; samples
    with NaN are skipped, a missing attitude is sent as zeros."""
    ypr = imu.ypr if imu.ypr is not None else np.zeros((len(imu), 3))
    good = (np.isfinite(imu.acc_b).all(1) & np.isfinite(imu.gyro_b).all(1)
            & np.isfinite(imu.mag_b).all(1) & np.isfinite(ypr).all(1))
    if not good.any():
        raise FormatError("emulate: the IMU stream has no complete sample to send")
    t = imu.stamp_s[good] - imu.stamp_s[good][0]
    lines = vn.format_vnymr_block(ypr[good], imu.mag_b[good], imu.acc_b[good], imu.gyro_b[good])
    return t, lines


def gps_lines(gps: GpsData, *, t0: float | None = None) -> tuple[np.ndarray, list[list[str]]]:
    """(seconds since ``t0`` (M,), [GGA, RMC] per fix) of a GPS stream: the sentences
    :mod:`imunav.io.writers` writes for it (one mapping of a fix to its sentences, built
    on the canonical :func:`imunav.protocol.nmea.format_gga` / ``format_rmc``)."""
    from ..io.writers import gga_lines, rmc_lines

    base = gps.stamp_s[0] if t0 is None else t0
    out = [list(pair) for pair in zip(gga_lines(gps), rmc_lines(gps), strict=True)]
    return gps.stamp_s - base, out


def load_source(source: str | None, simulate: str | None, *, rate_hz: float = 40.0,
                duration_s: float | None = None, seed: int = 0,
                options: ImportOptions | None = None) -> Recording:
    """The recording to replay: a file (via :func:`imunav.io.load` with ``options``) or a
    simulated run starting now (:func:`imunav.sim.simulate`)."""
    if source:
        from ..io import load

        return load(source, options)
    from ..sim import SimParams
    from ..sim import simulate as sim

    run = sim(simulate or "circles", seed=seed, rate_hz=rate_hz, duration_s=duration_s,
              params=SimParams(start_stamp_s=round(time.time(), 3)))
    return run.recording


# --------------------------------------------------------------------------- the pty device
class PtyDevice:
    """A device on a pseudo-terminal: writes scheduled lines, applies faults, unplugs."""

    kind = "device"

    def __init__(self, *, link: str | os.PathLike[str] | None = None,
                 faults: Faults = Faults(), loop: bool = True, realtime: bool = True) -> None:
        self.link = Path(link) if link else None
        self.faults = faults
        self.loop = loop
        self.realtime = realtime
        self.rng = np.random.default_rng(faults.seed)
        self.emitted: list[Emission] = []
        self._master: int | None = None
        self.slave_path = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        self.unplugs = 0
        self._open_pty()

    # ------------------------------------------------------------- pty
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self.slave_path = os.ttyname(slave)
        os.close(slave)  # like a real port: nothing is buffered until someone opens it
        os.set_blocking(master, False)
        self._master = master
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link)

    def _close_pty(self) -> None:
        if self.link is not None:
            try:
                self.link.unlink()
            except FileNotFoundError:
                pass
        if self._master is not None:
            os.close(self._master)
            self._master = None

    @property
    def path(self) -> str:
        """Where the host opens the device: the link if any, else the pty slave."""
        return str(self.link) if self.link is not None else self.slave_path

    def _write(self, data: bytes) -> tuple[int, bool, int]:
        """(host time just before the write, whether it was written, time after it): the
        bytes are ready before the first stamp, nothing runs between it and the syscall."""
        master = self._master
        t = time.time_ns()
        if master is None:
            return t, False, t
        try:
            os.write(master, data)
            ok = True
        except OSError:  # BlockingIOError: nobody reading fast enough, lost as on a wire
            ok = False
        return t, ok, time.time_ns()

    # ------------------------------------------------------------- subclass hooks
    def _schedule(self, k: int) -> tuple[int, list[str]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _on_input(self, data: bytes) -> None:
        """Bytes the host sent (commands)."""

    def _period_changed(self) -> bool:
        return False

    # ------------------------------------------------------------- running
    def emit(self, lines: list[str]) -> None:
        """Write lines now, applying the per-line faults."""
        for line in lines:
            t = time.time_ns()
            f = self.faults
            if f.drop and self.rng.random() < f.drop:
                self.emitted.append(Emission(t, "dropped", line))
                continue
            data = line
            status = "sent"
            if f.badsum and self.rng.random() < f.badsum:
                data = _corrupt(line, self.rng)
                status = "badsum"
            prefix = b""
            if f.garbage and self.rng.random() < f.garbage:
                g = self.rng.integers(0, 256, int(self.rng.integers(1, 21)), dtype=np.uint8)
                g = g[(g != 36) & (g != 10)]
                prefix = g.tobytes()
            t, ok, t_after = self._write(prefix + data.encode("latin-1") + b"\r\n")
            self.emitted.append(Emission(t, status if ok else "unplugged", line, data, t_after))

    def run(self, duration_s: float | None = None) -> None:
        """Emit in real time until ``duration_s`` (or :meth:`stop`)."""
        if self.realtime:
            from .serialport import try_realtime

            try_realtime(20)  # write on time even on a busy machine (best effort)
        start = time.time_ns()
        end = None if duration_s is None else start + int(duration_s * 1e9)
        f = self.faults
        next_unplug = start + int(f.disconnect * 1e9) if f.disconnect > 0 else None
        base = start
        k = 0
        self.ready.set()
        while not self._stop.is_set():
            due, lines = self._schedule(k)
            if due < 0:
                break
            t_due = base + due
            if end is not None and t_due >= end:
                break
            restart = False
            while True:  # wait until it is due, answering commands meanwhile
                now = time.time_ns()
                if (next_unplug is not None and now >= next_unplug
                        and (end is None or next_unplug < end)):  # none at the very end
                    self._unplug(next_unplug)
                    next_unplug += int(f.disconnect * 1e9)
                    continue
                wait = (t_due - now) / 1e9
                if wait <= 0 or self._stop.is_set():
                    break
                master = self._master
                if master is None:
                    time.sleep(min(wait, 0.02))
                    continue
                try:
                    r, _, _ = select.select([master], [], [], min(wait, 0.05))
                    data = os.read(master, 4096) if r else b""
                except (OSError, ValueError):
                    # EIO: nobody has the port open, and select keeps saying "readable":
                    # never spin (this thread may be real-time)
                    time.sleep(min(max(wait, 0.0), 0.005))
                    data = b""
                if data:
                    self._on_input(data)
                    if self._period_changed():
                        restart = True
                        break
            if restart:
                now = time.time_ns()
                self._restarted(now - base)
                base = now
                k = 0
                continue
            self.emit(lines)
            k += 1

    def _restarted(self, elapsed_ns: int) -> None:
        """The schedule restarts (new rate) after ``elapsed_ns`` of the old one."""

    def _unplug(self, at_ns: int) -> None:
        self.unplugs += 1
        self._close_pty()
        back = at_ns + int(self.faults.unplug * 1e9)
        self._unplugged_until = back
        # the schedule keeps running (lines due meanwhile are logged as 'unplugged')
        threading.Timer(max(0.0, (back - time.time_ns()) / 1e9), self._replug).start()

    def _replug(self) -> None:
        if not self._stop.is_set() and self._master is None:
            self._open_pty()

    def start(self, duration_s: float | None = None) -> None:
        """Run in a background thread."""
        self._thread = threading.Thread(target=self.run, args=(duration_s,), daemon=True,
                                        name=f"emulate-{self.kind}")
        self._thread.start()
        self.ready.wait(5.0)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close_pty()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)


def _corrupt(line: str, rng: np.random.Generator) -> str:
    """One digit of the payload changed to another digit: the checksum no longer matches."""
    star = line.rfind("*")
    idx = [i for i in range(1, star) if line[i].isdigit()]
    if not idx:
        return line[:-1] + ("0" if line[-1] != "0" else "1")
    i = int(rng.choice(idx))
    d = str((int(line[i]) + int(rng.integers(1, 10))) % 10)
    return line[:i] + d + line[i + 1 :]


class Vn100Emulator(PtyDevice):
    """An emulated VN-100 sending ``$VNYMR`` at its register-7 rate."""

    kind = "vn100"

    def __init__(self, imu: ImuData, *, rate_hz: int = 40, **kw) -> None:
        if rate_hz not in vn.OUTPUT_RATES_HZ:
            raise DeviceError(f"emulate: the VN-100 outputs at {vn.OUTPUT_RATES_HZ} Hz, "
                              f"not {rate_hz}")
        self.t, self.lines = imu_lines(imu)
        self.registers = Vn100Registers(rate_hz=rate_hz)
        self._rate = rate_hz
        self._inbuf = b""
        self._changed = False
        self._t_offset = 0.0
        super().__init__(**kw)

    def _restarted(self, elapsed_ns: int) -> None:
        self._t_offset += elapsed_ns / 1e9

    def _schedule(self, k: int) -> tuple[int, list[str]]:
        period_ns = round(1e9 / self._rate)
        due = k * period_ns
        t = due / 1e9 + self._t_offset
        span = self.t[-1] + (self.t[1] - self.t[0] if len(self.t) > 1 else 0.025)
        if t > self.t[-1]:
            if not self.loop:
                return -1, []
            t = t % span
        # the latest sample at or before t (1 us tolerance for float stamps)
        i = max(0, min(int(np.searchsorted(self.t, t + 1e-6, side="right")) - 1,
                       len(self.lines) - 1))
        return due, [self.lines[i]] if self.registers.output_on else []

    def _on_input(self, data: bytes) -> None:
        self._inbuf += data
        while b"\n" in self._inbuf:
            line, self._inbuf = self._inbuf.split(b"\n", 1)
            line = line.strip()
            if not line:
                continue
            d = line.rfind(b"$")
            if d < 0:
                continue
            reply = self.registers.handle(line[d:])
            t, _, t_after = self._write(reply.encode() + b"\r\n")
            self.emitted.append(Emission(t, "reply", reply, reply, t_after))
            if self.registers.rate_hz != self._rate:
                self._rate = self.registers.rate_hz
                self._changed = True

    def _period_changed(self) -> bool:
        if self._changed:
            self._changed = False
            return True
        return False


class GpsEmulator(PtyDevice):
    """An emulated GPS puck sending GGA + RMC once per fix (1 Hz)."""

    kind = "gps"

    def __init__(self, gps: GpsData, **kw) -> None:
        self.t, self.fixes = gps_lines(gps)
        self.t = self.t - self.t[0]
        super().__init__(**kw)

    def _schedule(self, k: int) -> tuple[int, list[str]]:
        n = len(self.fixes)
        if n == 0:
            return -1, []
        if k >= n and not self.loop:
            return -1, []
        period = float(np.median(np.diff(self.t))) if n > 1 else 1.0
        lap = k // n
        i = k % n
        due = (self.t[i] + lap * (self.t[-1] + period)) * 1e9
        return int(round(due)), list(self.fixes[i])


