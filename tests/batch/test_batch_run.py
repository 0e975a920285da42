"""``imunav batch`` end to end on a local Dask cluster of 2 worker processes.

A cohort of simulated runs (seeds, formats, mountings, magnetometer units) and broken
entries (a missing file, a truncated bag, a circles run with half a turn). Oracles:
``imunav analyze`` of each good run on its own (the batch must give the same
metrics.json); the broken runs' known causes; a worker SIGKILLed while it analyses a run
(the batch must still give every row, with the same numbers); a second invocation
(nothing recomputed: no file rewritten); a changed input (exactly that run redone).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from cohort_runs import GOOD, write_cohort

from imunav.batch import BATCH_JSON, read_manifest, run
from imunav.cli import main

pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")

TIMING = ("seconds", "analysis_seconds", "import_seconds")


def _strip_timing(d):
    """metrics.json without wall times (the only values two analyses may differ in)."""
    if isinstance(d, dict):
        return {k: _strip_timing(v) for k, v in d.items() if k not in TIMING}
    if isinstance(d, list):
        return [_strip_timing(v) for v in d]
    return d


class _Killer(threading.Thread):
    """SIGKILLs the worker process that is analysing a run, once, as soon as one is."""

    def __init__(self, client, runs_dir: Path):
        super().__init__(daemon=True)
        self.client, self.runs_dir = client, runs_dir
        self.killed: str = ""
        self.stop = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + 120
        while not self.stop.is_set() and time.monotonic() < deadline:
            busy = [d.name for d in self.runs_dir.glob("*")
                    if d.is_dir() and not (d / BATCH_JSON).exists()
                    and (d / "calibration.json").exists()]  # mid-analysis: writing outputs
            if not busy:
                busy = [d.name for d in self.runs_dir.glob("*")
                        if d.is_dir() and not (d / BATCH_JSON).exists()]
            if busy:
                for addr, keys in self.client.processing().items():
                    if any(f"imunav-run-{busy[0]}-" in str(k) for k in keys):
                        pid = self.client.run(os.getpid, workers=[addr])[addr]
                        os.kill(pid, signal.SIGKILL)
                        self.killed = busy[0]
                        return
            time.sleep(0.05)


@pytest.fixture(scope="module")
def client():
    """A local cluster of 2 worker processes (one thread each), as imunav batch makes."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=":0")
    with cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def batch(tmp_path_factory, client):
    root = tmp_path_factory.mktemp("batch")
    manifest, runs = write_cohort(root / "data")
    out = root / "out"
    killer = _Killer(client, out / "runs")
    killer.start()
    seen = []
    table = run(manifest, out, client=client, progress=seen.append)
    killer.stop.set()
    killer.join()
    client.wait_for_workers(2, timeout=60)
    n_workers_after = len(client.scheduler_info()["workers"])
    return {"root": root, "manifest": manifest, "runs": runs, "out": out, "table": table,
            "killed": killer.killed, "n_workers_after": n_workers_after, "progress": seen}


def _same(a, b) -> bool:
    """Equal tables, NaN equal to NaN (pyarrow's equals says NaN != NaN)."""
    def norm(t):
        return {c: [None if v != v else v for v in t.column(c).to_pylist()]
                for c in t.column_names}

    return a.schema.equals(b.schema) and norm(a) == norm(b)


def _rows(table):
    return {r["name"]: r for r in table.to_pylist()}


def test_every_run_is_a_row_and_a_killed_worker_loses_nothing(batch):
    rows = _rows(batch["table"])
    assert list(rows) == [r.name for r in read_manifest(batch["manifest"]).runs]
    assert batch["killed"], "the test did not manage to kill a worker mid-run"
    assert batch["n_workers_after"] == 2  # the nanny restarted it
    for name, *_ in GOOD:
        assert rows[name]["status"] == "ok", (name, rows[name]["doubtful_reasons"])
        assert rows[name]["error"] == ""
        assert (batch["out"] / rows[name]["report"]).is_file()
    # the run on the killed worker was redone elsewhere and is complete
    killed = rows[batch["killed"]]
    assert killed["status"] != "failed" or "worker" not in killed["error"]


def test_progress_counts_and_eta(batch):
    seen = batch["progress"]
    n = len(batch["runs"])
    assert [p.done for p in seen] == list(range(1, n + 1))
    assert all(p.total == n for p in seen)
    last = seen[-1]
    status = batch["table"].column("status").to_pylist()
    assert (last.ok, last.doubtful, last.failed, last.reused) == (
        status.count("ok"), status.count("doubtful"), status.count("failed"), 0)
    assert last.ok == len(GOOD)
    assert all(p.eta_s >= 0 for p in seen) and seen[-1].eta_s == 0
    assert {p.last for p in seen} == set(batch["runs"])


def test_good_runs_equal_imunav_analyze(batch, tmp_path):
    for name, *_ in GOOD:
        circles, driving = batch["runs"][name]
        ref = tmp_path / name
        assert main(["analyze", "--circles", *circles, "--driving", *driving, "-o", str(ref),
                     "--quiet", "--no-report"]) == 0
        want = json.loads((ref / "metrics.json").read_text())
        got = json.loads((batch["out"] / "runs" / name / "metrics.json").read_text())
        assert _strip_timing(got) == _strip_timing(want), name
        row = _rows(batch["table"])[name]
        assert row["heading.acf.rms_vs_gps_course_deg"] == \
            want["heading"]["acf"]["rms_vs_gps_course_deg"]
        assert row["dead_reckoning.lever_arm_m"] == want["dead_reckoning"]["lever_arm_m"]
        assert row["velocity.rms_vs_gps_mps"] == want["velocity"]["rms_vs_gps_mps"]


def test_broken_runs_are_rows_with_their_reason(batch):
    rows = _rows(batch["table"])
    miss = rows["missing-file"]
    assert miss["status"] == "failed" and "no such file" in miss["error"]
    assert "nowhere/driving.bag" in miss["error"]
    half = rows["half-turn"]
    assert half["status"] == "failed" and "no full circle" in half["error"]
    assert "# deg" in half["reason"]  # the number masked: same reason for every such run
    # salvaged up to the damage and analysed, and flagged: doubtful by the import warning,
    # or failed by the analysis' own quality checks of what is left (a third of the drive)
    cut = rows["truncated-bag"]
    assert cut["status"] in ("doubtful", "failed")
    assert "truncated" in cut["doubtful_reasons"] + cut["error"]
    assert (batch["out"] / cut["report"]).is_file()


def test_summary_files_hold_the_table(batch):
    out = batch["out"]
    table = batch["table"]
    assert _same(pq.read_table(out / "summary.parquet"), table)
    import csv

    with open(out / "summary.csv", newline="") as f:
        recs = list(csv.DictReader(f))
    assert [r["name"] for r in recs] == table.column("name").to_pylist()
    col = "heading.mag.rms_vs_gps_course_deg"
    for r, v in zip(recs, table.column(col).to_pylist(), strict=True):
        assert (r[col] == "" and v != v) or float(r[col]) == v  # exact round trip


def test_second_invocation_recomputes_nothing_and_a_changed_input_is_redone(batch, client,
                                                                           capsys):
    out = batch["out"]
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*") if p.is_file()}
    assert main(["batch", str(batch["manifest"]), "-o", str(out), "--workers", "2",
                 "--progress"]) == 0
    printed = capsys.readouterr()
    assert "(7 reused unchanged)" in printed.out
    assert "[7/7]" in printed.err and "7 reused" in printed.err
    table = pq.read_table(out / "summary.parquet")
    assert all(table.column("reused").to_pylist())
    after = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*") if p.is_file()}
    assert after == mtimes
    # same numbers as the first invocation
    first = batch["table"].drop(["reused"])
    assert _same(table.drop(["reused"]), first)
    # one input changed (a byte of the CSV run's driving IMU file): only that run is redone
    _, driving = batch["runs"]["csv-s3"]
    imu = Path(next(p for p in driving if p.endswith("imu.csv")))
    text = imu.read_text()
    imu.write_text(text.replace("\n", "\n", 1) + "\n")  # same data, one more blank line
    try:
        rows = _rows(run(batch["manifest"], out, client=client))
        assert [n for n, r in rows.items() if not r["reused"]] == ["csv-s3"]
        assert rows["csv-s3"]["status"] == "ok"
    finally:
        imu.write_text(text)


COHORT_SCRIPT = """(() => {
  const order = () => Array.from(document.querySelectorAll('#runs tbody tr'))
                           .map(r => r.dataset.run);
  const heads = Array.from(document.querySelectorAll('#runs th'));
  const th = heads.find(h => h.title === 'heading.acf.rms_vs_gps_course_deg');
  const before = order();
  th.click(); const asc = order();
  th.click(); const desc = order();
  return JSON.stringify({
    before, asc, desc,
    links: Array.from(document.querySelectorAll('#runs a')).map(a => a.getAttribute('href')),
    dists: document.querySelectorAll('.dist svg circle').length,
    figures: document.querySelectorAll('.dist figure').length,
    groups: Array.from(document.querySelectorAll('#failures h3')).map(h => h.textContent),
    doubtful: Array.from(document.querySelectorAll('#doubtful li')).map(l => l.textContent),
    width: document.querySelector('#runs').getBoundingClientRect().width,
  });
})()"""


def test_cohort_html_in_chromium(batch, artifacts_dir):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "report"))
    from _chromium_cdp import check_page, find_chromium

    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium); the cohort "
                    "page's browser check needs it")
    page_path = batch["out"] / "cohort.html"
    page = check_page(page_path, chromium=chromium, script=COHORT_SCRIPT)
    (artifacts_dir / "cohort.png").write_bytes(page.screenshot_png)
    assert page.console_errors == []
    assert [u for u in page.requests if u != page_path.resolve().as_uri()] == []
    r = page.script_result
    rows = _rows(batch["table"])
    assert r["before"] == list(rows)
    acf = {n: v["heading.acf.rms_vs_gps_course_deg"] for n, v in rows.items()}
    have = sorted((n for n in acf if acf[n] == acf[n]), key=lambda n: acf[n])
    missing = [n for n in rows if acf[n] != acf[n]]
    assert r["asc"] == have + missing  # sorted numerically, runs without a value last
    assert r["desc"] == have[::-1] + missing
    assert len(r["links"]) == sum(bool(v["report"]) for v in rows.values()) >= len(GOOD)
    for href in r["links"]:
        assert (batch["out"] / href).is_file()
    assert r["figures"] >= 6 and r["dists"] >= 6 * len(GOOD)
    failed = [v for v in rows.values() if v["status"] == "failed"]
    assert len(r["groups"]) == len({v["reason"] for v in failed})
    assert sum(int(g.split()[0]) for g in r["groups"]) == len(failed) >= 2
    doubtful = [n for n, v in rows.items() if v["status"] == "doubtful"]
    assert len(r["doubtful"]) == len(doubtful)
    assert all(any(d.startswith(n + ":") for d in r["doubtful"]) for n in doubtful)
    assert r["width"] > 600
