"""The benchmark table runs in CI size and produces every row it can (no speed asserted).

benchmarks/run.py is a script, not part of the package: it is loaded from its path.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load_run():
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_run", BENCH / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    return _load_run()


def _have(mod: str) -> bool:
    return importlib.util.find_spec(mod) is not None


@pytest.fixture(scope="module")
def rows(bench):
    return bench.run_all(100_000, quick=True, repeat=1)


def test_every_section_runs_without_failure(rows, bench):
    failed = [f"{r.task}: {r.note}" for r in rows if r.impl == "FAILED"]
    assert not failed, failed
    tasks = {r.task for r in rows}
    expected = {
        "floor: one pass over the data",
        "AHRS Madgwick MARG",
        "AHRS Madgwick IMU-only",
        "AHRS Mahony MARG",
        "AHRS Mahony IMU-only",
        "AHRS complementary MARG",
        "AHRS Fusion (imufusion's filter)",
        "heading: complementary filter",
        "import: MCAP custom IMU messages",
        "parse: $VNYMR lines",
        "parse: $GPGGA lines",
        "allan: overlapping ADEV, 1 axis",
        "analyze: whole analysis, 200 Hz",
        "analyze: whole analysis, 40 Hz",
        "memory: Madgwick MARG + yaw",
        "memory: process",
        "demo end to end, EMPTY numba cache",
        "demo end to end, warm numba cache",
        "report and files: demo",
    }
    assert expected <= tasks, sorted(expected - tasks)


def test_reference_rows_are_present_and_compared(rows):
    impls = {(r.task, r.impl.split()[0]) for r in rows}
    refs = {
        "ahrs": ["AHRS Madgwick MARG", "AHRS Mahony MARG", "AHRS complementary MARG"],
        "imufusion": ["AHRS Madgwick MARG", "AHRS Mahony MARG", "AHRS Fusion (imufusion's filter)"],
        "rosbags": ["import: MCAP custom IMU messages"],
        "pynmea2": ["parse: $VNYMR lines", "parse: $GPGGA lines"],
        "allantools": ["allan: overlapping ADEV, 1 axis"],
        "filterpy": ["heading: complementary filter"],
    }
    for lib, tasks in refs.items():
        if not _have(lib):
            continue
        for task in tasks:
            assert (task, lib) in impls, (task, lib)
    for r in rows:
        if r.impl.split()[0] in refs and r.seconds > 0:
            assert np.isfinite(r.ratio) and r.ratio > 0, r
        assert r.seconds >= 0 and r.n > 0 and r.measured_n > 0


def test_slow_references_are_extrapolated_and_say_so(rows, bench):
    slow = [r for r in rows if r.impl.startswith("ahrs ") and r.task.startswith("AHRS")]
    assert slow and all(r.extrapolated for r in slow)
    table = bench.format_table(rows)
    assert "extrapolated from 3,000" in table
    for r in rows:
        assert r.task in table


def test_allan_agrees_with_allantools(rows):
    if not _have("allantools"):
        pytest.skip("allantools is not installed (bench extra)")
    (r,) = [r for r in rows if r.task.startswith("allan") and r.impl.startswith("allantools")]
    rel = float(r.note.split("max rel. diff ")[1])
    assert rel < 1e-9


def test_memory_is_a_few_times_the_data(rows):
    mem = [r for r in rows if r.task.startswith("memory: Madgwick")]
    assert len(mem) == 2
    for r in mem:
        factor = float(r.note.split("= ")[1].split("x")[0])
        assert 0.3 < factor < 4.0, r.note


def test_unknown_section_is_refused(bench):
    with pytest.raises(ValueError, match="unknown sections"):
        bench.run_all(1000, only=["nope"])
    assert bench.main(["--n", "2000", "--only", "floor", "--repeat", "1"]) == 0


def test_generated_data_is_consistent_with_its_truth(bench):
    """The benchmark's drive-like stream is physically consistent: the filters recover
    its attitude (so the table times filters doing real work, not diverging)."""
    from _common import make_imu_arrays

    from imunav import ahrs as A
    from imunav.units import angle_diff_rad

    d = make_imu_arrays(20_000)
    for fn in (A.madgwick, A.mahony, A.tilt_complementary):
        r = fn(d["acc_b"], d["gyro_b"], d["mag_b"], d["stamp_s"])
        assert np.degrees(np.abs(angle_diff_rad(r.yaw, d["yaw"]))[400:]).max() < 1.5
        assert np.degrees(np.abs(r.pitch - d["pitch"])[400:]).max() < 0.5
        assert np.degrees(np.abs(r.roll - d["roll"])[400:]).max() < 0.5


def test_import_rows_count_every_message(rows):
    imp = {r.impl.split()[0]: r for r in rows if r.task == "import: MCAP custom IMU messages"}
    assert imp["imunav.io.load"].measured_n == 100_000  # every message of the bag decoded
    if _have("rosbags"):
        assert imp["rosbags"].measured_n == 20_000 and imp["rosbags"].extrapolated


def test_import_of_bags_as_users_have_them_gives_rosbags_numbers(rows):
    """The drive bags (rosbags-written, strings, interleaved GPS, -a topics) of the quick
    run: one imunav and one rosbags row per format, every number equal to rosbags'."""
    drive = [r for r in rows if r.task.startswith("import: 1 min drive")]
    fmts = {r.task.rsplit(", ", 1)[1] for r in drive}
    assert fmts == {"mcap", "sqlite3", "ros1"}
    ours = [r for r in drive if r.impl.startswith("imunav")]
    assert len(ours) == 3 and all("identical numbers" in r.note for r in ours), ours
    assert all(r.measured_n > 2400 for r in ours)  # 60 s of 40 Hz IMU + 1 Hz GPS


def test_analysis_memory_is_a_few_times_the_input(rows):
    """The warm analysis allocates at most a few times the IMU input (tracemalloc peak) and
    its result keeps less than that (with the GPS/INS fusion, 100,000 samples: peak 4.5x /
    4.2x and kept 3.1x / 2.9x at 40 / 200 Hz)."""
    mem = [r for r in rows if r.task.startswith("analyze:") and "memory" in r.impl]
    assert len(mem) == 2
    for r in mem:
        peak = float(r.note.split("MB = ")[1].split("x")[0])
        kept = float(r.note.split("MB = ")[2].split("x")[0])
        assert 0.5 < kept < peak < 5.0, r.note
