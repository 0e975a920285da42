"""``imunav batch --scheduler ADDRESS`` against a separately started Dask cluster: a
``dask scheduler`` and a ``dask worker`` process on this machine (loopback only),
started and stopped by the test, every wait bounded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cohort_runs import write_good

from imunav.cli import main

pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")


def _stop(proc: subprocess.Popen) -> None:
    """End a process we started (and its own children: it leads its session)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture
def dask_cluster(tmp_path):
    sched_file = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("wb")
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (tmp_path / "dask.log").read_text()
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", address, "--nworkers", "2",
             "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        with distributed.Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def test_batch_on_a_separately_started_cluster(tmp_path, dask_cluster, capsys):
    assert dask_cluster.startswith("tcp://127.0.0.1:")
    data = tmp_path / "data"
    c, d = write_good(data, "log-s7", 7, "log", 3.0, 0.9)
    manifest = tmp_path / "runs.toml"
    manifest.write_text(
        "[[run]]\n"
        f'name = "log-s7"\ncircles = {json.dumps(c)}\ndriving = {json.dumps(d)}\n'
        'options = "--no-ahrs --dr-heading gyro"\n\n'
        "[[run]]\n"
        f'name = "no-circles"\ncircles = "{data}/none.log"\ndriving = {json.dumps(d)}\n')
    out = tmp_path / "out"
    assert main(["batch", str(manifest), "-o", str(out), "--scheduler", dask_cluster,
                 "--min-speed", "2.5", "--quiet"]) == 0
    import pyarrow.parquet as pq

    rows = {r["name"]: r for r in pq.read_table(out / "summary.parquet").to_pylist()}
    assert rows["log-s7"]["status"] == "ok"
    assert rows["no-circles"]["status"] == "failed"
    assert "none.log: no such file" in rows["no-circles"]["error"]
    # the batch-wide option and the run's own options reached the analysis
    ref = tmp_path / "ref"
    assert main(["analyze", "--circles", *c, "--driving", *d, "-o", str(ref), "--quiet",
                 "--no-report", "--min-speed", "2.5", "--no-ahrs", "--dr-heading", "gyro"]) == 0
    want = json.loads((ref / "metrics.json").read_text())
    got = json.loads((out / "runs" / "log-s7" / "metrics.json").read_text())
    assert got["heading"] == want["heading"] and got["dead_reckoning"] == want["dead_reckoning"]
    assert got["dead_reckoning"]["heading"] == "gyro" and "madgwick" not in got["heading"]
    assert got["heading"]["min_speed_mps"] == 2.5


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    m = tmp_path / "m.csv"
    m.write_text("name,circles,driving\na,c.bag,d.bag\n")
    t0 = time.monotonic()
    assert main(["batch", str(m), "-o", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in err and err.count("\n") == 1
    assert time.monotonic() - t0 < 60
    assert not Path(tmp_path / "o" / "summary.csv").exists()
