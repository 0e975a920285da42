"""Speed of the GPS/INS fusion (imunav.fusion) and of the outage test, next to a
filterpy-based EKF on the same data.

Run: ``.venv/bin/python benchmarks/bench_fusion.py [--n 1000000] [--quick] [--compile]``.
``--compile`` adds what a first run pays to compile the fusion's kernels: a fresh process
with an empty ``NUMBA_CACHE_DIR`` compiles each of them (declared signature, in the order
:func:`compile_rows` gives), CPU seconds per kernel (a kernel's row includes the helpers it
is the first to call), after numba's own start-up (its first compile, of a trivial
function: its own row), the best of ``repeat`` processes. The data is a
simulated drive (imunav.sim, the Boston loop repeated) at 40 Hz, the VN-100's rate in the
lab, and the same number of samples at 200 Hz (a shorter drive: fewer filter epochs).
Measured: the forward filter (mechanisation at the IMU rate, 19-state covariance at the
epochs, GPS, NHC, stops) plus the RTS smoother and the smoothed IMU-rate trajectory, best
of ``repeat``, wall and CPU seconds; the outage test of a one-hour drive (warm); and a
filterpy ``ExtendedKalmanFilter`` with the same 15 core error states propagated per IMU
sample in Python (the textbook way), on a subset, extrapolated linearly. Nothing here
asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import Row, Seconds, format_table, timed  # noqa: E402

__all__ = ["make_drive", "bench_parts", "bench_filter", "bench_outages", "bench_filterpy",
           "fusion_rows", "compile_seconds", "compile_rows", "main"]


def make_drive(n: int, rate_hz: float = 40.0, seed: int = 7):
    """A simulated drive of ``n`` IMU samples (the driving loop repeated)."""
    from imunav.sim import simulate

    return simulate("driving", seed=seed, rate_hz=rate_hz, duration_s=(n - 1) / rate_hz)


def _filter_and_smooth(res) -> None:
    from imunav.fusion.core import _run_forward
    from imunav.fusion.smoother import rts, smoothed_trajectory

    pb = res.problem
    fw = _run_forward(pb, res.forward.ep_x[0], res.forward.ep_p[0])
    e, n = pb.epoch_idx.shape[0], pb.layout.n
    ds = np.zeros((e, n))
    sig = np.zeros((e, n))
    rts(fw.ep_p, fw.ep_m, fw.ep_u, pb.prm, n, pb.layout.mount, pb.layout.lever, 0, e - 1,
        ds, sig)
    nav = np.empty_like(fw.nav)
    smoothed_trajectory(pb.t_s, fw.nav, pb.epoch_idx, fw.ep_u, ds, 0, e - 1, nav)


def bench_parts(res, repeat: int = 3) -> dict[str, object]:
    """Best CPU (and wall) of each part of :func:`_filter_and_smooth` on its own: the
    forward filter (``filter_run``: mechanisation at the IMU rate, covariance and updates
    at the epochs, epochs stored), the RTS smoother (``rts``) and the smoothed IMU-rate
    trajectory (``smoothed_trajectory``)."""
    from _common import Seconds

    from imunav.fusion.core import _run_forward
    from imunav.fusion.smoother import rts, smoothed_trajectory

    pb = res.problem
    e, n = pb.epoch_idx.shape[0], pb.layout.n
    box = {}

    def forward():
        box["fw"] = _run_forward(pb, res.forward.ep_x[0], res.forward.ep_p[0])

    def best(fn):
        runs = [timed(fn) for _ in range(max(repeat, 1))]
        return Seconds(min(runs), min(r.cpu for r in runs))

    out: dict[str, object] = {"filter_run": best(forward)}
    fw = box["fw"]
    ds, sig = np.zeros((e, n)), np.zeros((e, n))
    out["rts"] = best(lambda: rts(fw.ep_p, fw.ep_m, fw.ep_u, pb.prm, n, pb.layout.mount,
                                  pb.layout.lever, 0, e - 1, ds, sig))
    nav = np.empty_like(fw.nav)
    out["smoothed_trajectory"] = best(lambda: smoothed_trajectory(
        pb.t_s, fw.nav, pb.epoch_idx, fw.ep_u, ds, 0, e - 1, nav))
    return out


def bench_filter(rec, repeat: int = 3):
    """(best Seconds of forward filter + smoother, the FusionResult, whole fuse Seconds)."""
    from imunav.fusion import FusionSettings, fuse

    s = FusionSettings(latency_s=0.0)
    whole = timed(lambda: fuse(rec, s))
    res = fuse(rec, s)
    best = min((timed(lambda: _filter_and_smooth(res)) for _ in range(repeat)),
               key=lambda x: x.cpu)
    return best, res, whole


def bench_outages(res, repeat: int = 3):
    from imunav.fusion import evaluate_outages

    evaluate_outages(res, (10.0,))  # warm
    box = []
    best = min((timed(lambda: box.append(evaluate_outages(res, (10.0, 30.0, 60.0))))
                for _ in range(repeat)), key=lambda x: x.cpu)
    return best, box[-1]


def bench_filterpy(rec, m: int):
    """A filterpy ExtendedKalmanFilter over the same 15 error states: strapdown in numpy
    and predict per IMU sample, GPS position updates at the fixes; ``m`` samples."""
    from filterpy.kalman import ExtendedKalmanFilter

    from imunav.fusion.strapdown import euler_to_mat

    imu, gps = rec.imu, rec.gps
    t = imu.stamp_s[:m] - imu.stamp_s[0]
    gyro, acc = imu.gyro_b[:m], imu.acc_b[:m]
    tg = gps.stamp_s - imu.stamp_s[0]
    gpos = np.stack([gps.utm_n_m - gps.utm_n_m[0], gps.utm_e_m - gps.utm_e_m[0]], 1)
    ekf = ExtendedKalmanFilter(dim_x=15, dim_z=2)
    ekf.P *= 1.0
    q = np.diag([0.0] * 3 + [1e-5] * 3 + [1e-8] * 3 + [1e-12] * 3 + [1e-9] * 3)
    c = euler_to_mat(0.0, 0.0, 0.0)
    v = np.zeros(3)
    p = np.zeros(3)
    g = np.array([0.0, 0.0, 9.80])
    h_mat = np.zeros((2, 15))
    h_mat[0, 0] = h_mat[1, 1] = 1.0
    j = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(1, m):
        dt = t[k] - t[k - 1]
        xs = ekf.x.ravel()
        w = gyro[k] - xs[9:12]
        a = w * dt
        ang = np.linalg.norm(a)
        sk = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        r = np.eye(3) + sk if ang < 1e-9 else (
            np.eye(3) + np.sin(ang) / ang * sk + (1 - np.cos(ang)) / ang ** 2 * sk @ sk)
        c = c @ r
        fn = c @ (acc[k] - xs[12:15])
        v = v + (fn + g) * dt
        p = p + v * dt
        f = np.eye(15)
        f[0:3, 3:6] = np.eye(3) * dt
        fx = np.array([[0, -fn[2], fn[1]], [fn[2], 0, -fn[0]], [-fn[1], fn[0], 0]])
        f[3:6, 6:9] = -fx * dt
        f[3:6, 12:15] = -c * dt
        f[6:9, 9:12] = -c * dt
        ekf.F = f
        ekf.Q = q * dt
        ekf.predict()
        while j < tg.size and tg[j] <= t[k]:
            z = (gpos[j] - p[:2]).reshape(2, 1)
            ekf.x = np.zeros((15, 1))
            ekf.update(z, lambda x: h_mat, lambda x: h_mat @ x, R=np.eye(2) * 4.0)
            dx = ekf.x.ravel()
            p[:2] += dx[:2]
            v += dx[3:6]
            j += 1
    from _common import Seconds

    return Seconds(time.perf_counter() - t0, time.process_time() - c0)


def fusion_rows(n: int, quick: bool = False, repeat: int = 3) -> list[Row]:
    """The benchmark table's rows of the fusion section."""
    rows: list[Row] = []
    for rate in (40.0, 200.0):
        run = make_drive(n, rate)
        sec, res, whole = bench_filter(run.recording, repeat)
        e = res.problem.epoch_idx.shape[0]
        rows.append(Row(f"fusion: filter + RTS smoother ({rate:.0f} Hz)", "imunav.fusion", n,
                        float(sec), n, note=f"{e:,} epochs, {res.layout.n} states",
                        cpu_seconds=sec.cpu))
        for part, ps in bench_parts(res, repeat).items():
            rows.append(Row(f"fusion: filter + RTS smoother ({rate:.0f} Hz)",
                            f"(its part {part}, on its own)", n, float(ps), n,
                            note=f"best of {repeat}", cpu_seconds=ps.cpu))
        rows.append(Row(f"fusion: filter + RTS smoother ({rate:.0f} Hz)",
                        "(whole fuse(): stops, alignment, mounting pass, latency, outputs)",
                        n, float(whole), n, note="one run", cpu_seconds=whole.cpu))
        if rate == 40.0:
            m = min(n, 4_000 if quick else 20_000)
            try:
                fp = bench_filterpy(run.recording, m)
                rows.append(Row(f"fusion: filter + RTS smoother ({rate:.0f} Hz)",
                                "filterpy ExtendedKalmanFilter, per-sample predict", n,
                                float(fp) * n / m, m,
                                ratio=(fp.cpu * n / m) / sec.cpu if sec.cpu > 0 else np.nan,
                                note="forward only, 15 states, no smoother",
                                cpu_seconds=fp.cpu * n / m))
            except ImportError:
                pass
    hour = make_drive(int(3600 * 40) + 1, 40.0, seed=8)
    _, res, _ = bench_filter(hour.recording, 1)
    sec, out = bench_outages(res, repeat)
    windows = sum(s.windows for s in out.stats)
    med = ", ".join(f"{s.duration_s:g} s: {np.median(s.error_m):.1f} m"
                    for s in out.stats if s.windows)
    rows.append(Row("fusion: outage test, one-hour drive (10/30/60 s, 4 offsets)",
                    "imunav.fusion.evaluate_outages", len(hour.recording.imu), float(sec),
                    len(hour.recording.imu), note=f"{windows} windows; medians {med}",
                    cpu_seconds=sec.cpu))
    return rows


COMPILE_ORDER = ("filter_run", "_strapdown_kernel", "rts", "smoothed_trajectory",
                 "mount_matrix")
"""The fusion's kernels in the order the ``--compile`` child compiles them: the forward
filter first, as :func:`imunav.fusion.fuse` reaches it (it calls ``mount_matrix`` and the
helpers the others share, so their rows are what is left)."""

_COMPILE_CHILD = (
    "import json, sys, time\n"
    "import numpy as np\n"
    "from numba import njit\n"
    "t, w = time.process_time(), time.perf_counter()\n"
    "njit(lambda a: a[0] + 1.0)(np.ones(2))\n"
    "out = {'numba start-up': (time.process_time() - t, time.perf_counter() - w)}\n"
    "import imunav.fusion\n"
    "from imunav._jit import kernels\n"
    "specs = {k.dispatcher.py_func.__name__: k for k in kernels(['imunav.fusion'])}\n"
    "for name in sys.argv[1:]:\n"
    "    k = specs[name]\n"
    "    t, w = time.process_time(), time.perf_counter()\n"
    "    k.compile(k.argtypes)\n"
    "    out[name] = (time.process_time() - t, time.perf_counter() - w)\n"
    "print(json.dumps(out))\n"
)


def compile_seconds(order: tuple[str, ...] = COMPILE_ORDER) -> dict[str, Seconds]:
    """Seconds (wall, and CPU as ``.cpu``) of numba's start-up and of each fusion kernel's
    compile, in a fresh process with an empty ``NUMBA_CACHE_DIR`` (no compile-ahead
    helper)."""
    with tempfile.TemporaryDirectory(prefix="imunav-bench-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "IMUNAV_FORK": "0"}
        res = subprocess.run([sys.executable, "-c", _COMPILE_CHILD, *order], env=env,
                             check=True, capture_output=True, text=True)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    return {k: Seconds(wall, cpu) for k, (cpu, wall) in out.items()}


def compile_rows(repeat: int = 3) -> list[Row]:
    """The ``--compile`` rows: per kernel the least CPU of ``repeat`` fresh processes,
    and their total (numba's start-up apart)."""
    runs = [compile_seconds() for _ in range(max(repeat, 1))]
    task = "fusion: compile, empty NUMBA_CACHE_DIR"
    rows = []
    for name in runs[0]:
        best = min((r[name] for r in runs), key=lambda s: s.cpu)
        rows.append(Row(task, name, 1, float(best), 1, cpu_seconds=best.cpu,
                        note=f"least CPU of {len(runs)} fresh processes: "
                        + ", ".join(f"{r[name].cpu:.2f}" for r in runs)))
    totals = [Seconds(sum(float(v) for k, v in r.items() if k != "numba start-up"),
                      sum(v.cpu for k, v in r.items() if k != "numba start-up"))
              for r in runs]
    best = min(totals, key=lambda s: s.cpu)
    rows.append(Row(task, "all five kernels (start-up apart)", 1, float(best), 1,
                    cpu_seconds=best.cpu, note="least total CPU of the processes: "
                    + ", ".join(f"{t.cpu:.2f}" for t in totals)))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=None, help="IMU samples (default 1,000,000)")
    ap.add_argument("--quick", action="store_true", help="100,000 samples")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compile", action="store_true",
                    help="also the kernels' compile CPU from an empty numba cache")
    ap.add_argument("--compile-only", action="store_true", help="only those rows")
    args = ap.parse_args(argv)
    n = args.n or (100_000 if args.quick else 1_000_000)
    rows = [] if args.compile_only else fusion_rows(n, args.quick, args.repeat)
    if args.compile or args.compile_only:
        rows += compile_rows(args.repeat)
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
