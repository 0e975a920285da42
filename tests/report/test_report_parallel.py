"""The report's figures drawn in forked processes are the figures drawn in one: the same
PNG bytes, figure by figure (the oracle is the serial rendering of the same analysis);
and imunav._parallel.fork_map returns what the list comprehension would, even when a child
dies."""

from __future__ import annotations

import os

import pytest

from imunav._parallel import can_fork, fork_map, start_helper
from imunav.analyze import analyze
from imunav.report.document import build_report
from imunav.report.metrics import collect_metrics
from imunav.report.renderer import start_renderer
from imunav.sim import simulate

needs_fork = pytest.mark.skipif(not can_fork(), reason="needs fork and two CPUs")


@needs_fork
def test_parallel_figures_are_byte_for_byte_the_serial_ones():
    c = simulate("circles", seed=4, duration_s=80.0)
    d = simulate("driving", seed=5, duration_s=240.0)
    a = analyze(c.recording, d.recording, truth=d.truth)
    m = collect_metrics(a)
    doc1, serial = build_report(a, m, workers=1)
    doc2, parallel = build_report(a, m, workers=3)
    assert len(serial) >= 9
    assert list(parallel) == list(serial)
    for key in serial:
        assert parallel[key] == serial[key], key
    _, two = build_report(a, m, workers=2)
    assert list(two) == list(serial)
    for key in serial:
        assert two[key] == serial[key], key
    assert ([(f.key, f.caption) for s in doc1.sections for f in s.figures]
            == [(f.key, f.caption) for s in doc2.sections for f in s.figures])
    # drawn by the renderer process (prepared before, the values pickled to it): the same
    with start_renderer() as r:
        assert r.forked
        doc3, prepared = r.submit(build_report, a, m).result()
    assert list(prepared) == list(serial)
    for key in serial:
        assert prepared[key] == serial[key], key
    assert doc3.sections == doc1.sections  # (the footer says how long each took)


@needs_fork
def test_figures_drawn_before_the_fusion_are_those_of_the_whole_report(tmp_path):
    """``analyze(meanwhile=...)`` hands over the analysis without its fusion (the fusion
    still running in its process); the figures drawn from it then, and the report made
    with them, are byte for byte the report of the finished analysis drawn at once."""
    from dataclasses import replace

    from imunav.analyze import start_outputs, write_outputs
    from imunav.report.document import FUSION_FIGURES, LATER, draw_figures

    c = simulate("circles", seed=4, duration_s=80.0)
    d = simulate("driving", seed=5, duration_s=240.0)
    parts = []
    a = analyze(c.recording, d.recording, truth=d.truth, meanwhile=parts.append)
    assert len(parts) == 1
    part = parts[0]
    assert part.fusion is None and a.fusion is not None
    assert "fusion" not in [s.key for s in part.stages]
    assert a.stage("fusion").state == "ok"
    assert a.heading is part.heading and a.deadreckon is part.deadreckon
    m = collect_metrics(a)
    doc1, serial = build_report(a, m, workers=1)
    early = draw_figures(part, collect_metrics(part), workers=1)
    assert set(early) == set(serial) - set(FUSION_FIGURES)
    doc2, pngs = build_report(a, m, workers=1, drawn=early)
    assert list(pngs) == list(serial)
    for key in serial:
        assert pngs[key] == serial[key], key
    assert doc2.sections == doc1.sections
    # the command's way (the CSVs meanwhile, the figures by the renderer): the same files
    with start_renderer() as r:
        started = start_outputs(part, tmp_path / "two", renderer=r)
        files = write_outputs(a, tmp_path / "two", renderer=r, started=started)
    ref = write_outputs(a, tmp_path / "one")
    for p in (*ref.csv, ref.calibration_json, *ref.figures):
        assert (tmp_path / "two" / p.relative_to(ref.out_dir)).read_bytes() == p.read_bytes(), p
    assert sorted(p.name for p in files.figures) == sorted(p.name for p in ref.figures)
    html = files.report_html.read_text()
    assert LATER not in html
    assert _without_times(html) == _without_times(ref.report_html.read_text())
    assert ((tmp_path / "two" / "metrics.json").read_text()
            == (tmp_path / "one" / "metrics.json").read_text())
    with pytest.raises(ValueError, match="another analysis"):
        write_outputs(replace(a, heading=None), tmp_path / "two", started=started)


def _without_times(html: str) -> str:
    """The report without its timings (the stages table's seconds, the footer)."""
    import re

    html = re.sub(r'<td class="num">[0-9.]+</td>', "", html)
    return re.sub(r"[0-9.]+ s\b", "", html)


def _square(x: int) -> int:
    return x * x


@needs_fork
def test_fork_map_keeps_the_order():
    items = list(range(23))
    assert fork_map(_square, items, workers=4) == [x * x for x in items]
    assert fork_map(_square, [], workers=4) == []
    assert fork_map(_square, [5], workers=4) == [25]


@needs_fork
def test_fork_map_redoes_the_share_of_a_child_that_dies():
    parent = os.getpid()

    def fragile(x: int) -> int:
        if x == 5 and os.getpid() != parent:
            os._exit(3)  # a child killed mid-share sends nothing
        return x + 100

    items = list(range(12))
    assert fork_map(fragile, items, workers=3) == [x + 100 for x in items]


def test_fork_map_serial_when_forking_is_off(monkeypatch):
    monkeypatch.setenv("IMUNAV_FORK", "0")
    pids = fork_map(lambda _x: os.getpid(), list(range(6)), workers=3)
    assert set(pids) == {os.getpid()}


def test_no_fork_from_a_threaded_process():
    import threading

    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        assert not can_fork()  # another thread could hold a lock the child would need
        pids = fork_map(lambda _x: os.getpid(), list(range(4)), workers=2)
        assert set(pids) == {os.getpid()}
    finally:
        stop.set()
        th.join()


def _pid_and_sum(*xs: int) -> tuple[int, int]:
    return os.getpid(), sum(xs)


def _prepare_marker() -> None:
    os.environ["IMUNAV_TEST_PREPARED"] = "yes"  # in the helper only


def _prepared_and_pid() -> tuple[str | None, int]:
    return os.environ.get("IMUNAV_TEST_PREPARED"), os.getpid()


@needs_fork
def test_helper_prepares_then_runs_the_call_in_its_process():
    with start_helper(_prepare_marker) as h:
        assert h.forked
        prepared, pid = h.submit(_prepared_and_pid).result()
    assert prepared == "yes" and pid != os.getpid()  # prepare() ran there, before the call
    assert "IMUNAV_TEST_PREPARED" not in os.environ
    with start_helper(lambda: None) as h:
        assert h.submit(_pid_and_sum, 1, 2, 3).result()[1] == 6


def _die() -> None:
    os._exit(3)


@needs_fork
def test_helper_that_dies_has_its_call_run_here():
    with start_helper(lambda: None) as h:  # dies in the call
        assert h.submit(_die_in_child).result() == ("here", os.getpid())
    with start_helper(_die) as h:  # dies while preparing
        assert h.submit(_pid_and_sum, 4, 5).result() == (os.getpid(), 9)


_PARENT = os.getpid()


def _die_in_child() -> tuple[str, int]:
    if os.getpid() != _PARENT:
        os._exit(3)
    return "here", os.getpid()


def test_helper_without_fork_runs_here_and_an_unused_one_is_stopped(monkeypatch):
    monkeypatch.setenv("IMUNAV_FORK", "0")
    with start_helper(_prepare_marker) as h:
        assert not h.forked
        assert h.submit(_pid_and_sum, 2).result() == (os.getpid(), 2)
    assert "IMUNAV_TEST_PREPARED" not in os.environ  # prepare() is the helper's, not ours
    monkeypatch.delenv("IMUNAV_FORK")
    if can_fork():
        h = start_helper(lambda: None)
        pid = h._pid
        h.close()  # never given a call: stopped and reaped
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, 0)


@needs_fork
def test_a_forked_child_reads_its_fonts_through_its_own_file_offsets():
    """FreeType reads glyphs by seek-then-read on the font file's descriptor; one inherited
    through fork shares its offset with the parent, so a parent and a child drawing at once
    read glyphs from each other's positions (figures lost to ``FT_Load_Glyph ... invalid
    outline``). After imunav._parallel.fork the child's font descriptors are its own."""
    from matplotlib import font_manager

    from imunav._parallel import _font_offsets, fork

    path = font_manager.findfont("DejaVu Sans")
    fd = os.open(path, os.O_RDONLY)
    try:
        os.lseek(fd, 100, os.SEEK_SET)
        assert fd in _font_offsets()
        pid = fork()
        if pid == 0:  # pragma: no cover - the child
            ok = os.lseek(fd, 0, os.SEEK_CUR) == 100  # the parent's offset, kept
            os.lseek(fd, 5000, os.SEEK_SET)
            os.read(fd, 10)
            os._exit(0 if ok else 3)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        assert os.lseek(fd, 0, os.SEEK_CUR) == 100  # untouched by the child's reads
    finally:
        os.close(fd)


@needs_fork
def test_figures_are_dealt_by_drawing_time_and_come_back_in_order():
    """The heavy figures are shared among the processes (not dealt round-robin, which
    would give one process all four heavy ones here); the blocks come back in job order."""
    from imunav.report import figures as F
    from imunav.report.document import render_figures

    def draw():
        fig, ax = F.new_figure(1, 1, width_in=2.0, height_in=1.5)
        ax.plot([0, 1], [0, 1])
        return fig, str(os.getpid())

    keys = ["fig11_fusion", "fig0_mag_xy", "fig7_dynamics", "fig1_mag_yaw",
            "fig6_trajectory", "fig2_gyro_yaw", "fig10_truth_errors", "fig4_velocity_imu"]
    jobs = [(k, k, draw, None) for k in keys]
    jobs.append(("fig5_velocity_gps", "missing", draw, "no GPS"))
    blocks = render_figures(jobs, workers=2)
    assert [b.key for b in blocks] == [j[0] for j in jobs]
    pid = {b.key: b.caption for b in blocks}
    assert pid["fig11_fusion"] != pid["fig7_dynamics"]
    assert len({pid[k] for k in ("fig11_fusion", "fig7_dynamics", "fig6_trajectory",
                                 "fig10_truth_errors")}) == 2
    assert blocks[-1].png is None and blocks[-1].missing_reason == "no GPS"
