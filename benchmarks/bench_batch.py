"""Throughput of ``imunav batch``: 16 one-hour drives on a local Dask cluster of 1 and 2
worker processes, against calling the analysis directly.

Run: ``.venv/bin/python benchmarks/bench_batch.py [--quick] [--runs N] [--minutes M]``.
Inputs (not timed): one default circles run and N drives (the simulator's city loop
repeated to M minutes, 40 Hz, a different seed each), written as ROS 2 mcap bags.

Timed, each on the same manifest into a fresh OUT:

* direct: ``imunav.batch._adapter.analyze_run`` (what one batch task runs: import from the
  files, every analysis stage, metrics, CSVs, figures and report) called in this process,
  one run after the other, after a warm-up run (numba's kernels loaded);
* batch on 1 and on 2 worker processes: :func:`imunav.batch.run` with a
  :class:`distributed.LocalCluster` started beforehand (its start-up, workers importing
  imunav, is reported on its own line), including the content hashing, Dask's
  scheduling and transfers, the first-task numba load in every worker, and the summary
  and cohort page.

Overhead per task = (batch wall on 1 worker - direct wall) / N, and, less exposed to a
busy machine, the worker time outside ``analyze_run`` per task = (wall x workers - the
tasks' own ``analyze_run`` seconds) / N. Runs per minute = N / wall * 60. The machine may be shared: the CPU seconds of this process (direct) and
the load average are printed next to the walls. ``--quick``: 4 drives of 10 minutes.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_analyze import long_drive  # noqa: E402

from imunav.batch import Manifest, RunSpec, run  # noqa: E402
from imunav.batch._adapter import analyze_run  # noqa: E402
from imunav.sim import simulate, write_run  # noqa: E402


def _inputs(root: Path, n: int, minutes: float) -> Manifest:
    c = simulate("circles", seed=0)
    circles = [str(p) for p in write_run(c, root / "circles") if p.suffix not in (".json",
                                                                                  ".csv")]
    runs = []
    for i in range(n):
        d = simulate(long_drive(minutes * 60.0), seed=100 + i)
        paths = write_run(d, root / f"drive{i:02d}")
        runs.append(RunSpec(f"drive{i:02d}", tuple(circles),
                            tuple(str(p) for p in paths if p.suffix not in (".json", ".csv"))))
    return Manifest(tuple(runs))


def _load() -> str:
    try:
        return "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 drives of 10 minutes")
    ap.add_argument("--runs", type=int, default=None, help="number of drives (default 16)")
    ap.add_argument("--minutes", type=float, default=None, help="drive length (default 60)")
    ap.add_argument("--workers", default="1,2", help="worker counts to time (default 1,2)")
    args = ap.parse_args()
    n = args.runs or (4 if args.quick else 16)
    minutes = args.minutes or (10.0 if args.quick else 60.0)
    import distributed

    with tempfile.TemporaryDirectory(prefix="bench-batch-") as td:
        root = Path(td)
        t0 = time.perf_counter()
        manifest = _inputs(root / "data", n, minutes)
        print(f"inputs: {n} drives of {minutes:g} min at 40 Hz (mcap) + one circles run, "
              f"written in {time.perf_counter() - t0:.0f} s (not timed); {_load()}")
        # direct, after a warm-up (numba's cache loaded in this process)
        warm = manifest.runs[0]
        analyze_run(warm.circles, warm.driving, root / "warm")
        t0, c0 = time.perf_counter(), time.process_time()
        for spec in manifest.runs:
            analyze_run(spec.circles, spec.driving, root / "direct" / spec.name)
        direct = time.perf_counter() - t0
        direct_cpu = time.process_time() - c0
        print(f"direct analyze_run x{n}: {direct:.1f} s wall ({direct / n:.1f} s per run, "
              f"{direct_cpu / n:.1f} CPU s per run), {n / direct * 60:.2f} runs/min; {_load()}")
        walls = {}
        for w in (int(x) for x in args.workers.split(",")):
            t0 = time.perf_counter()
            cluster = distributed.LocalCluster(n_workers=w, threads_per_worker=1,
                                               processes=True, host="127.0.0.1",
                                               dashboard_address=":0")
            with cluster, distributed.Client(cluster) as client:
                client.wait_for_workers(w)
                start = time.perf_counter() - t0
                t0 = time.perf_counter()
                table = run(manifest, root / f"batch{w}", client=client)
                wall = time.perf_counter() - t0
            status = table.column("status").to_pylist()
            inside = float(sum(table.column("seconds").to_pylist()))
            inside_cpu = float(sum(table.column("cpu_seconds").to_pylist()))
            walls[w] = wall
            print(f"batch, {w} worker(s): {wall:.1f} s wall, {n / wall * 60:.2f} runs/min "
                  f"(cluster start-up {start:.1f} s not included; "
                  f"{status.count('ok')} ok, {status.count('doubtful')} doubtful, "
                  f"{status.count('failed')} failed); {_load()}")
            print(f"  time of a worker outside analyze_run, per task: "
                  f"{(wall * w - inside) / n:.2f} s (hashing, scheduling, transfers, the "
                  f"worker's first numba load, summary and cohort page; analyze_run itself "
                  f"{inside / n:.1f} s wall, {inside_cpu / n:.1f} CPU s per run in the "
                  f"workers)")
        if 1 in walls:
            print(f"overhead per task (1 worker vs direct): {(walls[1] - direct) / n:+.2f} s "
                  f"({(walls[1] / direct - 1) * 100:+.1f} %)")
        if 1 in walls and 2 in walls:
            print(f"speed-up 2 workers vs 1: {walls[1] / walls[2]:.2f}x (2 cores, shared)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
