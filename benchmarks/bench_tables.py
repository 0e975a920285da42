"""Tables of the field's tools and the longitude-sign check: throughput.

* A MATLAB ``writetable`` IMU table (run-together names, a ``time`` column of local
  date-time text, a raw ``$VNYMR`` column) of N rows read by ``imunav.io.load``; its
  date-time text parsed by imunav (one regex pass over the joined column, the dates in
  numpy) against Python's ``datetime.strptime`` per cell (the obvious implementation,
  also the oracle: same seconds).
* The longitude-sign evidence of an IMU drive (:func:`imunav.hemisphere.imu_evidence`:
  handedness, inclination, declination) on a simulated drive at 400 Hz.

    .venv/bin/python benchmarks/bench_tables.py            # N = 144,000 (an hour at 40 Hz)
    .venv/bin/python benchmarks/bench_tables.py --quick    # N = 20,000
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "io"))

from _common import Row, format_table  # noqa: E402


def bench(n: int) -> list[Row]:
    import datetime as dt

    import bagmaker as bm
    import tablemaker as tm

    from imunav.io import load
    from imunav.io._datetime import parse_datetimes

    rows: list[Row] = []
    tr = bm.imu_truth(n)
    with tempfile.TemporaryDirectory() as d:
        p = tm.matlab_imu(Path(d) / "imu.csv", tr, tr.stamp_ns + 300_000)
        load(tm.matlab_imu(Path(d) / "small.csv", bm.imu_truth(200), bm.imu_truth(200).stamp_ns))
        t = time.perf_counter()
        rec = load(p)
        rows.append(Row("MATLAB IMU table -> Recording", "imunav.io.load", n,
                        time.perf_counter() - t, n))
        assert np.array_equal(rec.imu.acc_b, tr.acc)
    cells = tm.matlab_time(tr.stamp_ns)
    t = time.perf_counter()
    ours, _, bad = parse_datetimes(cells)
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    ref = np.array([dt.datetime.strptime(c, "%Y/%m/%d/%H:%M:%S.%f").replace(tzinfo=dt.UTC).timestamp()
                    for c in cells])
    t_ref = time.perf_counter() - t
    assert bad == 0 and np.max(np.abs(ours - ref)) < 1e-6
    rows.append(Row("date-time text -> s", "imunav parse_datetimes", n, t_ours, n))
    rows.append(Row("date-time text -> s", "datetime.strptime per cell", n, t_ref, n,
                    ratio=t_ref / t_ours))
    from imunav.hemisphere import imu_evidence
    from imunav.sim import simulate

    r = simulate("driving", seed=1, rate_hz=400).recording
    i, g = r.imu, r.gps
    imu_evidence(i.stamp_s[:5000], i.acc_b[:5000], i.gyro_b[:5000], i.mag_b[:5000], g.stamp_s, g.lat_deg, g.lon_deg)
    t = time.perf_counter()
    ev = imu_evidence(i.stamp_s, i.acc_b, i.gyro_b, i.mag_b, g.stamp_s, g.lat_deg, g.lon_deg)
    rows.append(Row("longitude-sign IMU evidence (400 Hz drive)", "imunav.hemisphere", len(i),
                    time.perf_counter() - t, len(i), note=", ".join(f"{e.source}: {e.says}" for e in ev)))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20,000 rows")
    args = ap.parse_args(argv)
    print(format_table(bench(20_000 if args.quick else 144_000)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
