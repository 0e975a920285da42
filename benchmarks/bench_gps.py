"""Speed of the GPS stage: the GPS latency estimate (speed and course signals, each with
its block jackknife) and the GPS velocity, on a long simulated drive.

    .venv/bin/python benchmarks/bench_gps.py           # 1,000,000 IMU samples at 40 Hz
    .venv/bin/python benchmarks/bench_gps.py --rate 200   # ... at 200 Hz (5,000 fixes)
    .venv/bin/python benchmarks/bench_gps.py --quick   # 100,000 samples

Prints best-of-3 CPU and wall seconds after start-up (the kernels compiled or loaded from
the numba cache first) of ``estimate_gps_latency`` and ``gps_velocity``, and, for the
"before" row, of the previous implementation (kept as the test oracle in
``tests/test_gpsvel_speed_oracle.py``), with the largest difference of the two results.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from imunav.gpsvel import estimate_gps_latency, gps_velocity
from imunav.sim import get_scenario, simulate

TESTS = Path(__file__).resolve().parents[1] / "tests"
FIELDS = ("latency_s", "std_s", "from_speed_s", "from_speed_std_s", "from_course_s",
          "from_course_std_s", "antenna_ahead_m")


def best(f: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """(best CPU s, best wall s, last result) of ``repeat`` runs."""
    cpu, wall, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = f()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(cpu), min(wall), out


def old_estimate() -> Callable | None:
    """The previous implementation (the test oracle), or None without the tests folder."""
    path = TESTS / "test_gpsvel_speed_oracle.py"
    if not path.is_file():
        return None
    sys.path.insert(0, str(TESTS))
    spec = importlib.util.spec_from_file_location("gps_oracle", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.old_estimate_gps_latency


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=40.0, help="IMU rate, Hz (default 40)")
    ap.add_argument("--quick", action="store_true", help="100,000 samples")
    ap.add_argument("--no-before", action="store_true", help="skip the previous version")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    n = 100_000 if a.quick else 1_000_000
    rec = simulate(get_scenario("driving", duration_s=n / a.rate), seed=1,
                   rate_hz=a.rate).recording
    imu, gps = rec.require_imu(), rec.gps
    print(f"{n:,} IMU samples at {a.rate:g} Hz, {len(gps):,} GPS fixes")
    estimate_gps_latency(imu, gps)  # start-up: compile or load the kernels

    rows = []
    c, w, new = best(lambda: estimate_gps_latency(imu, gps), a.repeat)
    rows.append(("estimate_gps_latency (now)", c, w))
    # the GPS stage of the analysis: the velocity, then the latency (velocity remembered)
    def stage():
        gps2 = type(gps)(**{k: getattr(gps, k) for k in gps.__dataclass_fields__})
        gps_velocity(gps2)
        return estimate_gps_latency(imu, gps2)

    c, w, _ = best(stage, a.repeat)
    rows.append(("GPS stage: gps_velocity + estimate (fresh record)", c, w))
    diff = float("nan")
    old = None if a.no_before else old_estimate()
    if old is not None:
        c, w, ref = best(lambda: old(imu, gps), 1)
        rows.append(("estimate_gps_latency (before: re-solve per subset)", c, w))
        diff = max(abs(getattr(new, f) - getattr(ref, f)) for f in FIELDS
                   if np.isfinite(getattr(ref, f)))
    print(f"{'task':52s} {'CPU s':>8s} {'wall s':>8s}")
    for name, c, w in rows:
        print(f"{name:52s} {c:8.3f} {w:8.3f}")
    print(f"latency {new.latency_s:+.4f} +/- {new.std_s:.4f} s (speed {new.from_speed_s:+.4f} "
          f"+/- {new.from_speed_std_s:.4f}, course {new.from_course_s:+.4f} +/- "
          f"{new.from_course_std_s:.4f}); largest difference to before: {diff:.2g} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
