"""The real lab recordings: rates, units, clocks, and `imunav info` on each (skips if absent)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import real_path
from imunav.cli import main
from imunav.io import load

R1 = "ruggles-2024-ros1"
R2 = "ros2-mcap-2025-circles"

CASES = [
    ((R1, "circles", "circle_imu.bag"), "imu", 6001, 40.0, "gauss", "header"),
    ((R1, "circles", "circle_gps.bag"), "gps", 147, 1.0, None, "header"),
    ((R1, "circles", "circle_imu.csv"), "imu", 6001, 40.0, "gauss", "csv"),
    ((R1, "circles", "circle_gps.csv"), "gps", 147, 1.0, None, "csv"),
    ((R1, "driving", "town_imu.csv"), "imu", None, 40.0, "gauss", "csv"),
    ((R1, "driving", "town_gps.bag"), "gps", None, 1.0, None, "header"),
    ((R1, "driving", "town_gps.csv"), "gps", None, 1.0, None, "csv"),
    ((R2, "going_in_circles1"), "imu", 2983, 40.0, "tesla", "header"),
    ((R2, "going_in_circles1", "going_in_circles1_0.mcap"), "imu", 2983, 40.0, "tesla", "header"),
    ((R2, "imugoing_in_circles1.csv"), "imu", None, 40.0, "tesla", "csv"),
    ((R2, "gpsdriving1.csv"), "gps", None, 1.0, None, "csv"),
]


@pytest.mark.realdata
@pytest.mark.parametrize(("parts", "kind", "count", "rate", "mag_units", "clock"), CASES,
                         ids=["/".join(c[0][1:]) for c in CASES])
def test_real_recordings(parts, kind, count, rate, mag_units, clock, capsys) -> None:
    p = real_path(*parts)
    rec = load(p)
    s = next(x for x in rec.streams if x.kind == kind)
    if count is not None:
        assert s.count == count
    assert s.rate_hz == pytest.approx(rate, rel=0.01)
    assert s.clock == clock
    assert s.mag_units == mag_units
    if kind == "imu":
        imu = rec.require_imu()
        # FRD at rest: gravity reads about -9.8 on z; the field is Earth-sized in tesla
        assert np.nanmedian(imu.acc_b[:, 2]) == pytest.approx(-9.9, abs=0.6)
        assert 1e-5 < np.nanmedian(np.linalg.norm(imu.mag_b, axis=1)) < 1e-4
        assert imu.ypr is not None and np.nanmax(np.abs(imu.ypr)) <= np.pi + 1e-9
        assert np.all(np.diff(imu.stamp_s) > 0)
    else:
        gps = rec.require_gps()
        assert np.all(gps.lon_deg < -71.0) and np.all((gps.lat_deg > 42.3) & (gps.lat_deg < 42.4))
        assert gps.utm_zone == 19
    assert main(["info", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    js = next(x for x in out["streams"] if x["kind"] == kind)
    assert js["rate_hz"] == pytest.approx(rate, rel=0.01) and js["clock"] == clock
    assert js["mag_units"] == mag_units


@pytest.mark.realdata
def test_info_text_on_real_bags(capsys) -> None:
    assert main(["info", str(real_path(R1, "circles", "circle_imu.bag")),
                 str(real_path(R1, "circles", "circle_gps.bag"))]) == 0
    text = capsys.readouterr().out
    assert "IMU  /imu  vn_driver/msg/Vectornav" in text and "40.02 Hz" in text
    assert "GPS  /gps  gps_driver/msg/Customgps" in text and "1.00 Hz" in text
    assert "magnetometer recorded in gauss" in text and "clock: header" in text
    assert main(["info", str(real_path(R2, "going_in_circles1"))]) == 0
    text = capsys.readouterr().out
    assert "magnetometer recorded in tesla" in text and "custom_interfaces/msg/Vectornav" in text


@pytest.mark.realdata
def test_ruggles_bag_and_csv_agree() -> None:
    bag = load(real_path(R1, "circles", "circle_imu.bag")).imu
    csv = load(real_path(R1, "circles", "circle_imu.csv")).imu
    assert len(bag) == len(csv)
    np.testing.assert_allclose(bag.acc_b, csv.acc_b, atol=1e-9)
    np.testing.assert_allclose(bag.mag_b, csv.mag_b, atol=1e-12)
    np.testing.assert_allclose(np.degrees(bag.ypr), np.degrees(csv.ypr), atol=2e-3)
    np.testing.assert_allclose(bag.stamp_s, csv.stamp_s, atol=1e-5)


@pytest.mark.realdata
def test_ros2_bag_and_csv_agree_and_combine() -> None:
    bag = load(real_path(R2, "going_in_circles1"))
    csv = load(real_path(R2, "imugoing_in_circles1.csv"))
    # the CSV holds the same messages (it started earlier): match by header stamp
    common, ib, ic = np.intersect1d(bag.imu.stamp_s, csv.imu.stamp_s, return_indices=True)
    assert common.size > 2900
    np.testing.assert_allclose(bag.imu.mag_b[ib], csv.imu.mag_b[ic], atol=1e-15)
    np.testing.assert_allclose(bag.imu.ypr[ib], csv.imu.ypr[ic], atol=1e-12)
    both = load([real_path(R1, "circles", "circle_imu.csv"), real_path(R1, "circles", "circle_gps.bag")])
    assert len(both.require_imu()) == 6001 and len(both.require_gps()) == 147


@pytest.mark.realdata
@pytest.mark.parametrize("parts", [(R1, "circles", "circle_imu.bag"), (R1, "driving", "town_gps.bag"),
                                   (R2, "going_in_circles1")], ids=["ros1-imu", "ros1-gps", "ros2-mcap"])
def test_bulk_decoder_equals_rosbags_on_real_bags(parts) -> None:
    from rosbags.highlevel import AnyReader

    from imunav.io._bulk import concat_payloads, decode_bulk, decode_slow, leaf_paths

    with AnyReader([real_path(*parts)]) as r:
        for c in r.connections:
            raws = [raw for _, _, raw in r.messages([c])][:1500]
            got = decode_bulk(concat_payloads(raws), r.typestore.fielddefs, c.msgtype, r.is2)
            paths = [p for p, _ in leaf_paths(r.typestore.fielddefs, c.msgtype)]
            want = decode_slow(raws, lambda b, t=c.msgtype: r.deserialize(b, t), paths)
            for k in paths:
                if isinstance(want[k], list):
                    assert got[k].tolist() == want[k], k
                else:  # covariance garbage included: compared bit for bit
                    np.testing.assert_array_equal(np.asarray(got[k]), want[k], err_msg=k)
