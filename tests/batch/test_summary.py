"""The batch summary and cohort page as pure functions of outcomes (no cluster)."""

from __future__ import annotations

import json
import math

import pyarrow as pa
import pytest

from imunav.batch import (
    RunOutcome,
    RunSpec,
    assess,
    build_cohort_html,
    failure_reason,
    input_key,
    key_numbers,
    run_one,
    summary_table,
)
from imunav.batch.summary import table_csv_text


def _metrics(**extra):
    m = {"stages": {"heading": {"state": "ok", "message": "", "seconds": 1.0}},
         "warnings": [], "field_match": {"matches": True},
         "heading": {"acf": {"rms_vs_gps_course_deg": 2.5, "n_fixes": 40},
                     "mag": {"rms_vs_gps_course_deg": 3.5}, "notes": ["x"]},
         "velocity": {"rms_vs_gps_mps": 0.2, "method": "gps_ls"},
         "dead_reckoning": {"time_within_2m_s": 12.0, "lever_arm_m": 1.1},
         "calibration": {"quality": {"radius_rel_std": 0.01, "coverage_deg": 360.0}}}
    m.update(extra)
    return m


def test_key_numbers_read_new_blocks_generically():
    m = _metrics(fusion={"rms_pos_m": 1.5, "outage": {"drift_30s_m": 4.0, "list": [1, 2]}},
                 heading={**_metrics()["heading"], "ekf": {"rms_vs_gps_course_deg": 1.0}})
    k = key_numbers(m)
    assert k["heading.ekf.rms_vs_gps_course_deg"] == 1.0  # a new heading estimate
    assert k["fusion.rms_pos_m"] == 1.5 and k["fusion.outage.drift_30s_m"] == 4.0
    assert "fusion.outage.list" not in k  # lists are not scalars
    assert "heading.acf.n_fixes" not in k and "heading.notes" not in k


def test_assess_uses_the_quality_block_when_present():
    assert assess(_metrics()) == ("ok", ())
    # the layout imunav.quality writes: status, and a level and reason per stage
    st, why = assess(_metrics(quality={"status": "doubtful", "stages": {
        "heading": {"level": "doubtful", "reason": "gyro bias drifts", "flags": []},
        "velocity": {"level": "ok", "reason": "", "flags": []}}}))
    assert (st, why) == ("doubtful", ("heading: gyro bias drifts",))
    assert assess(_metrics(quality={"status": "failed", "reason": "no circle"})) == (
        "failed", ("no circle",))
    # the quality verdict, made doubtful by the importer's warnings it does not check...
    st, why = assess(_metrics(quality={"status": "ok", "stages": {}}, warnings=["cut bag"],
                              inputs={"driving": {"warnings": ["cut bag"]}}))
    assert (st, why) == ("doubtful", ("warning: cut bag",))
    # ... but not by the analysis' notes, which it has judged
    assert assess(_metrics(quality={"status": "ok", "stages": {}},
                           warnings=["velocity: 8 s after the last fix"])) == ("ok", ())
    # without one: the run's own flags
    st, why = assess(_metrics(warnings=["3 bad records skipped"]))
    assert st == "doubtful" and why == ("warning: 3 bad records skipped",)
    st, why = assess(_metrics(stages={"velocity": {"state": "failed", "message": "boom"}}))
    assert st == "doubtful" and "stage velocity failed: boom" in why
    assert assess(_metrics(field_match={"matches": False, "message": "other car"})) == (
        "doubtful", ("other car",))


def test_failure_reason_groups_same_cause():
    a = failure_reason("/data/t1/circles.bag: the circles run turns only 179 deg in total")
    b = failure_reason("/x/y/run.mcap: the circles run turns only 92.5 deg in total")
    assert a == b == "FILE: the circles run turns only # deg in total"
    assert failure_reason("town.csv: no IMU stream") == "FILE: no IMU stream"


def _outcomes():
    return [
        RunOutcome("a", "ok", metrics=_metrics(), report="/out/runs/a/report.html",
                   out_dir="/out/runs/a", seconds=3.0),
        RunOutcome("b<x>", "doubtful", reasons=("warning: <script>alert(1)</script>",),
                   metrics=_metrics(fusion={"rms_pos_m": 2.0})),
        RunOutcome("c", "failed", error="/d/c.bag: no such file or directory",
                   reasons=("...",)),
        RunOutcome("d", "failed", error="/d/e.bag: no such file or directory"),
    ]


def test_summary_table_types_and_csv():
    t = summary_table(_outcomes(), "/out")
    assert t.column_names[:8] == ["name", "status", "error", "reason", "doubtful_reasons",
                                  "reused", "seconds", "report"]
    assert t.schema.field("heading.acf.rms_vs_gps_course_deg").type == pa.float64()
    assert t.schema.field("reused").type == pa.bool_()
    assert t.column("report").to_pylist() == ["runs/a/report.html", "", "", ""]
    fus = t.column("fusion.rms_pos_m").to_pylist()
    assert math.isnan(fus[0]) and fus[1] == 2.0
    assert t.column("reason").to_pylist()[2:] == ["FILE: no such file or directory"] * 2
    lines = table_csv_text(t).splitlines()
    assert len(lines) == 5 and lines[0].startswith("name,status,error")


def test_cohort_html_escapes_and_groups():
    page = build_cohort_html(summary_table(_outcomes(), "/out"))
    assert "<script>alert(1)</script>" not in page and "&lt;script&gt;" in page
    assert "b&lt;x&gt;" in page
    assert "2 &times; FILE: no such file or directory" in page
    assert "fusion.rms_pos_m" in page  # a new block's numbers get a column and a chart
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")


def test_input_key_follows_content_not_paths(tmp_path):
    a = tmp_path / "a"
    a.mkdir()
    (a / "c.csv").write_text("1,2\n")
    (a / "d.csv").write_text("3,4\n")
    spec = RunSpec("r", (str(a / "c.csv"),), (str(a / "d.csv"),))
    k = input_key(spec)
    moved = tmp_path / "moved"
    a.rename(moved)
    spec2 = RunSpec("r", (str(moved / "c.csv"),), (str(moved / "d.csv"),))
    assert input_key(spec2) == k  # moved: same key
    assert input_key(spec2, ["--no-ahrs"]) != k  # settings change it
    assert input_key(RunSpec("r", spec2.driving, spec2.circles)) != k  # roles matter
    (moved / "d.csv").write_text("3,5\n")
    assert input_key(spec2) != k  # content changes it


def test_run_one_never_raises_and_remembers(tmp_path, monkeypatch):
    spec = RunSpec("r", (str(tmp_path / "c.bag"),), (str(tmp_path / "d.bag"),))
    o = run_one(spec, tmp_path / "out" / "r")
    assert o.status == "failed" and "no such file" in o.error and not o.reused
    rec = json.loads((tmp_path / "out" / "r" / "batch.json").read_text())
    assert rec["input_key"] == o.input_key and rec["status"] == "failed"
    assert run_one(spec, tmp_path / "out" / "r").reused
    # a bug inside the analysis is a row too, naming where it happened
    import imunav.batch._adapter as adapter

    def boom(*a, **k):
        raise ZeroDivisionError("x")

    monkeypatch.setattr(adapter, "analyze_run", boom)
    o = run_one(spec, tmp_path / "out" / "r", force=True)
    assert o.status == "failed" and o.error.startswith("internal error ZeroDivisionError")
    assert "test_summary.py" in o.error


def test_bad_run_options_are_that_runs_failure(tmp_path):
    spec = RunSpec("r", ("c.bag",), ("d.bag",), ("--model", "4d"))
    o = run_one(spec, tmp_path / "r")
    assert o.status == "failed" and "--model" in o.error and "4d" in o.error
    from imunav.batch import Manifest, run
    from imunav.errors import ImunavError

    # a bad batch-wide option stops the batch before any cluster starts
    with pytest.raises(ImunavError, match="--min-speed -1: out of range"):
        run(Manifest((spec,)), tmp_path / "o", options=["--min-speed", "-1"])
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_run_one_with_fuse_adds_the_filters_numbers(tmp_path):
    """--fuse: imunav fuse of the drive next to the analysis; its fuse.json and outage
    test become metrics["fusion"] (and summary columns), also when reused."""
    from cohort_runs import write_good

    from imunav.batch._adapter import fusion_metrics

    c, d = write_good(tmp_path / "data", "f", 11, "mcap", 1.0, 1.2)
    spec = RunSpec("f", tuple(c), tuple(d))
    o = run_one(spec, tmp_path / "out" / "f", ["--no-report"], fuse=True)
    assert o.status in ("ok", "doubtful"), o.reasons
    want = fusion_metrics(tmp_path / "out" / "f" / "fusion")
    assert want and o.metrics["fusion"] == want
    assert math.isfinite(want["position_rms_vs_gps_m"])
    row = summary_table([o], tmp_path / "out").to_pylist()[0]
    assert row["fusion.position_rms_vs_gps_m"] == want["position_rms_vs_gps_m"]
    assert any(k.startswith("fusion.outage_") for k in row)
    again = run_one(spec, tmp_path / "out" / "f", ["--no-report"], fuse=True)
    assert again.reused and again.metrics["fusion"] == want
    # without --fuse the key differs: the run is redone, and its fusion numbers are the
    # analysis' own fusion stage (imunav analyze runs the filter too), not fuse.json's
    plain = run_one(spec, tmp_path / "out" / "f", ["--no-report"])
    assert not plain.reused
    own = json.loads((tmp_path / "out" / "f" / "metrics.json").read_text())
    assert plain.metrics.get("fusion") == own.get("fusion")
