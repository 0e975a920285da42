"""Tables of the field's tools read to the right numbers: MATLAB writetable of rosbag-read
messages (run-together names, split seconds/nanoseconds, local date-time text, GPS header
stamps in UTC seconds of day), rostopic echo -p, bagpy and pandas to_csv layouts."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import bagmaker as bm
import numpy as np
import pytest
import tablemaker as tm
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav.io import ImportOptions, info_text, load
from imunav.io._datetime import infer_utc_offset, parse_datetimes, utc_offset_s


def _inferences(rec, kind: str) -> str:
    return " | ".join(next(s for s in rec.streams if s.kind == kind).inferences)


def test_matlab_imu_and_gps_tables(tmp_path: Path) -> None:
    tr = bm.imu_truth(200)
    gstamp, lat, lon, alt = bm.gps_truth(6)
    p = tm.matlab_imu(tmp_path / "imu.csv", tr, tr.stamp_ns + 300_000)
    q = tm.matlab_gps(tmp_path / "gps.csv", gstamp, lat, lon, alt, gstamp + 400_000)
    rec = load([p, q])
    np.testing.assert_array_equal(rec.imu.acc_b, tr.acc)
    np.testing.assert_array_equal(rec.imu.gyro_b, tr.gyro)
    np.testing.assert_allclose(rec.imu.mag_b, tr.mag_t, rtol=1e-14)  # gauss
    np.testing.assert_allclose(rec.imu.ypr, tr.ypr, atol=1e-9)
    np.testing.assert_array_equal(rec.imu.stamp_s, bm.exact_s(tr.stamp_ns))
    # the GPS header's UTC seconds of day dated by the local time column: epoch UTC
    np.testing.assert_allclose(rec.gps.stamp_s, bm.exact_s(gstamp), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(rec.gps.lat_deg, lat)
    np.testing.assert_array_equal(rec.gps.lon_deg, lon)
    assert "UTC-04:00 (inferred from the epoch header stamps" in _inferences(rec, "imu")
    assert "UTC seconds of day" in _inferences(rec, "gps")
    assert "UTC-04:00" in info_text(rec)


@pytest.mark.parametrize("zone", ["Asia/Kolkata", "Europe/Berlin", "UTC"])
def test_matlab_gps_in_other_zones_and_across_midnight(tmp_path: Path, zone: str) -> None:
    # a drive that crosses 00:00 UTC: the seconds of day wrap, the dates must not
    t0 = (bm.T0_NS // (86400 * 10**9) + 1) * 86400 * 10**9 - 3 * 10**9
    gstamp, lat, lon, alt = bm.gps_truth(6, t0_ns=t0)
    q = tm.matlab_gps(tmp_path / "gps.csv", gstamp, lat, lon, alt, gstamp + 200_000,
                      tz=dt.UTC if zone == "UTC" else tm.ZoneInfo(zone))
    rec = load(q)
    np.testing.assert_allclose(rec.gps.stamp_s, bm.exact_s(gstamp), rtol=0, atol=1e-6)
    want = {"Asia/Kolkata": "UTC+05:30", "Europe/Berlin": "UTC+01:00", "UTC": "UTC+00:00"}[zone]
    assert want in _inferences(rec, "gps")


def test_matlab_imu_without_header_stamps_needs_the_zone(tmp_path: Path) -> None:
    tr = bm.imu_truth(80)
    recv = tr.stamp_ns + 300_000
    zero = bm.ImuTruth(np.zeros_like(tr.stamp_ns), tr.acc, tr.gyro, tr.mag_t, tr.ypr)
    p = tm.matlab_imu(tmp_path / "imu.csv", zero, recv)
    rec = load(p)  # nothing tells the zone: taken as UTC, with a warning saying what to do
    assert any("--timezone" in w and "'time'" in w for w in rec.warnings)
    np.testing.assert_allclose(rec.imu.stamp_s - bm.exact_s(recv), -4 * 3600, atol=1e-6)
    rec = load(p, ImportOptions(timezone="America/New_York"))
    np.testing.assert_allclose(rec.imu.stamp_s, bm.exact_s(recv // 1000 * 1000), rtol=0, atol=2e-7)
    assert not any("--timezone" in w for w in rec.warnings)
    rec = load(p, ImportOptions(timezone="-04:00"))
    np.testing.assert_allclose(rec.imu.stamp_s, bm.exact_s(recv // 1000 * 1000), rtol=0, atol=2e-7)


def test_matlab_gps_zone_from_the_raw_sentences_and_wrong_zone_warned(tmp_path: Path) -> None:
    gstamp, lat, lon, alt = bm.gps_truth(6)
    q = tm.matlab_gps(tmp_path / "gps.csv", gstamp, lat, lon, alt, gstamp + 200_000, gga=True,
                      zero_header=True)
    rec = load(q)
    assert "UTC-04:00 (inferred from the raw GGA sentences" in _inferences(rec, "gps")
    np.testing.assert_allclose(rec.gps.stamp_s, bm.exact_s(gstamp + 200_000), rtol=0, atol=1e-6)
    q = tm.matlab_gps(tmp_path / "gps2.csv", gstamp, lat, lon, alt, gstamp + 200_000)
    rec = load(q, ImportOptions(timezone="Europe/Berlin"))
    assert any("disagrees" in w and "UTC-04:00" in w for w in rec.warnings)


def test_rostopic_bagpy_and_pandas_layouts(tmp_path: Path) -> None:
    tr = bm.imu_truth(120)
    recv = tr.stamp_ns + 300_000
    rec = load(tm.rostopic_echo_imu(tmp_path / "echo.csv", tr, recv))
    np.testing.assert_array_equal(rec.imu.acc_b, tr.acc)
    np.testing.assert_array_equal(rec.imu.gyro_b, tr.gyro)
    np.testing.assert_array_equal(rec.imu.stamp_s, bm.exact_s(recv))  # %time, as before
    np.testing.assert_allclose(rec.imu.ypr, tr.ypr, atol=1e-9)
    rec = load(tm.pandas_imu(tmp_path / "pd.csv", tr, recv))
    np.testing.assert_array_equal(rec.imu.acc_b, tr.acc)
    np.testing.assert_array_equal(rec.imu.stamp_s, bm.exact_s(tr.stamp_ns))
    assert "stated in the text" in _inferences(rec, "imu")
    gstamp, lat, lon, alt = bm.gps_truth(8)
    rec = load(tm.bagpy_gps(tmp_path / "bp.csv", gstamp, lat, lon, alt, gstamp + 400_000))
    np.testing.assert_array_equal(rec.gps.lat_deg, lat)
    np.testing.assert_array_equal(rec.gps.lon_deg, lon)
    np.testing.assert_array_equal(rec.gps.stamp_s, bm.exact_s(gstamp))


def test_timezone_cli_option(tmp_path: Path, capsys) -> None:
    from imunav.cli import main

    tr = bm.imu_truth(40)
    zero = bm.ImuTruth(np.zeros_like(tr.stamp_ns), tr.acc, tr.gyro, tr.mag_t, tr.ypr)
    p = tm.matlab_imu(tmp_path / "imu.csv", zero, tr.stamp_ns)
    assert main(["info", str(p), "--timezone", "America/New_York"]) == 0
    assert "America/New_York (--timezone)" in capsys.readouterr().out
    assert main(["info", str(p), "--timezone", "Mars/Olympus"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--timezone" in err[0]


# ------------------------------------------------------------------ the pure functions


def test_daylight_saving_switch_analytic() -> None:
    # US 2024-03-10: 02:00 EST -> 03:00 EDT; 2024-11-03: 02:00 EDT -> 01:00 EST
    local = parse_datetimes(["2024-03-10 01:59:59", "2024-03-10 03:00:00", "2024-11-03 00:30:00",
                             "2024-11-03 02:30:00"])[0]
    np.testing.assert_array_equal(utc_offset_s("America/New_York", local),
                                  [-5 * 3600, -4 * 3600, -4 * 3600, -5 * 3600])
    assert utc_offset_s("+05:30", local)[0] == 19800 and utc_offset_s("UTC-3", local)[0] == -10800


@settings(max_examples=40, deadline=None)
@given(t=st.integers(946_684_800, 4_000_000_000), us=st.integers(0, 999_999),
       off=st.integers(-43, 52).map(lambda k: k * 900), fmt=st.sampled_from(
           ["%Y/%m/%d/%H:%M:%S.%f", "%Y-%m-%d %H:%M:%S.%f", "%d-%b-%Y %H:%M:%S.%f", "%Y-%m-%dT%H:%M:%S.%f"]))
def test_datetime_text_round_trip_and_offset(t: int, us: int, off: int, fmt: str) -> None:
    """Second implementation: Python's datetime formats the text, our array parser reads it
    back; the offset inferred from epoch and from seconds of day is the one applied."""
    utc = dt.datetime.fromtimestamp(t, tz=dt.UTC).replace(microsecond=us)
    local = utc.astimezone(dt.timezone(dt.timedelta(seconds=off)))
    got, stated, bad = parse_datetimes([local.strftime(fmt)])
    assert bad == 0 and stated is None
    assert got[0] - off == pytest.approx(t + us * 1e-6, abs=2e-6)
    truth = np.array([t + us * 1e-6])
    assert infer_utc_offset(got, truth + 0.3, of_day=False)[0] == off
    assert infer_utc_offset(got, np.mod(truth, 86400.0), of_day=True)[0] == off


def test_zone_told_by_the_gps_table_used_for_the_imu_table(tmp_path: Path) -> None:
    """A MATLAB IMU table without epoch stamps (its time column the only clock) next to the
    GPS table of the same run: the GPS's local time against its UTC seconds of day gives
    the zone, and the IMU table is read in it."""
    tr = bm.imu_truth(120)
    gstamp, lat, lon, alt = bm.gps_truth(4)
    zero = bm.ImuTruth(np.zeros_like(tr.stamp_ns), tr.acc, tr.gyro, tr.mag_t, tr.ypr)
    p = tm.matlab_imu(tmp_path / "imu.csv", zero, tr.stamp_ns)
    q = tm.matlab_gps(tmp_path / "gps.csv", gstamp, lat, lon, alt, gstamp + 1000)
    rec = load([p, q])
    np.testing.assert_allclose(rec.imu.stamp_s, bm.exact_s(tr.stamp_ns // 1000 * 1000), atol=2e-7)
    np.testing.assert_allclose(rec.gps.stamp_s, bm.exact_s(gstamp), atol=1e-6)
    assert "gps.csv told" in _inferences(rec, "imu")
    assert not any("--timezone" in w for w in rec.warnings)


def test_gps_seconds_of_day_dated_by_the_imu(tmp_path: Path) -> None:
    """GPS stamps in UTC seconds of day with nothing else to date them (a plain table) are
    put on the IMU's UTC day; relative stamps that no day puts over the IMU stay as read."""
    tr = bm.imu_truth(400)
    gstamp, lat, lon, alt = bm.gps_truth(8)
    imu = tm.rostopic_echo_imu(tmp_path / "imu.csv", tr, tr.stamp_ns)
    g = tmp_path / "gps.csv"
    sod = (gstamp % (86400 * 10**9)) / 1e9
    g.write_text("stamp,latitude,longitude\n" + "".join(
        f"{float(sod[i])!r},{float(lat[i])!r},{float(lon[i])!r}\n" for i in range(8)))
    rec = load([imu, g])
    np.testing.assert_allclose(rec.gps.stamp_s, gstamp / 1e9, atol=1e-6)
    assert "dated 2024-03-24 by the IMU" in _inferences(rec, "gps")
    g.write_text("time,latitude,longitude\n" + "".join(
        f"{float(i)!r},{float(lat[i])!r},{float(lon[i])!r}\n" for i in range(8)))  # seconds since start
    rec = load([imu, g])
    np.testing.assert_array_equal(rec.gps.stamp_s, np.arange(8.0))
