"""The longitude-sign check: the pure decision on evidence, and the import on the
simulator's drive (known truth) with a GPS whose longitude lost its sign, with and without
the raw sentence, a stated UTM zone, and UTM fields computed from the wrong longitude."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from imunav.geo import latlon_to_utm
from imunav.hemisphere import MODERATE, STRONG, Evidence, decide_lon_sign, imu_evidence
from imunav.io import ImportOptions, load
from imunav.sim import simulate, write_run

LON = np.array([-71.09, -71.08])


def E(says: str, w: int = STRONG) -> Evidence:
    return Evidence("x", says, w, "d")  # type: ignore[arg-type]


@pytest.mark.parametrize("ev, status, flip", [
    ([], "no_evidence", False),
    ([E("as_recorded")], "consistent", False),
    ([E("flipped")], "fixed", True),
    ([E("flipped", MODERATE)], "doubtful", False),
    ([E("flipped", MODERATE), E("flipped", MODERATE)], "fixed", True),
    ([E("flipped"), E("as_recorded")], "doubtful", False),
    ([E("flipped"), E("as_recorded", 0)], "fixed", True),  # a weightless agreement does not block
    ([E("neither", 0)], "no_evidence", False),
])
def test_decision_table(ev, status, flip) -> None:
    d = decide_lon_sign(ev, LON)
    assert (d.status, d.flip) == (status, flip)
    if status in ("fixed", "doubtful"):
        assert "--lon-sign" in d.reason


def test_overrides() -> None:
    assert decide_lon_sign([E("flipped")], LON, "keep").flip is False
    assert decide_lon_sign([], LON, "east").flip is True
    assert decide_lon_sign([], LON, "west").flip is False
    assert decide_lon_sign([], -LON, "west").flip is True


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    run = simulate("driving", seed=3)
    out = tmp_path_factory.mktemp("sim")
    write_run(run, out, ("csv",))
    return run, out / "csv" / "imu.csv"


def _gps_csv(path: Path, gps, *, lon, utm_from=None, zone=True, gga=False) -> Path:
    """A GPS table (stamp, lat, lon, alt, UTM, zone, letter[, raw GGA]) of the simulated
    fixes with the longitudes ``lon`` and UTM computed from ``utm_from`` (None: none)."""
    from imunav.protocol import nmea

    head = ["stamp", "latitude", "longitude", "altitude"]
    if utm_from is not None:
        e, n, z, b = latlon_to_utm(gps.lat_deg, utm_from)
        head += ["utm_easting", "utm_northing"] + (["zone", "letter"] if zone else [])
    if gga:
        head.append("gpgga")
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for i in range(len(gps)):
            row = [repr(float(gps.stamp_s[i])), repr(float(gps.lat_deg[i])), repr(float(lon[i])), "8.0"]
            if utm_from is not None:
                row += [repr(float(e[i])), repr(float(n[i]))] + ([z, b] if zone else [])
            if gga:
                row.append(nmea.format_gga(float(gps.stamp_s[i] % 86400), float(gps.lat_deg[i]),
                                           float(gps.lon_deg[i]), alt_m=8.0, hdop=1.0))
            w.writerow(row)
    return path


def test_lost_sign_with_utm_from_the_wrong_longitude_fixed_by_the_imu(drive, tmp_path: Path) -> None:
    """The issue's case: +71.09 for Boston, UTM zone 42 from that wrong longitude (lat/lon and
    UTM agree with each other): only the IMU can tell; the mirrored track turns against the
    gyro, and the declination matches Boston's, not Kazakhstan's."""
    run, imu_csv = drive
    gps = run.recording.gps
    wrong = -gps.lon_deg
    g = _gps_csv(tmp_path / "gps.csv", gps, lon=wrong, utm_from=wrong)
    alone = load(g)  # nothing in the GPS file tells: kept, nothing claimed
    np.testing.assert_array_equal(alone.gps.lon_deg, wrong)
    rec = load([imu_csv, g])
    np.testing.assert_allclose(rec.gps.lon_deg, gps.lon_deg, rtol=0, atol=1e-9)
    assert rec.gps.utm_zone == 19
    w = " ".join(rec.warnings)
    assert "longitude sign looks lost" in w and "handedness" in w and "declination" in w
    assert "--lon-sign" in w
    info = next(s for s in rec.streams if s.kind == "gps")
    assert any("handedness against the sign" in i for i in info.inferences)
    # overrides
    kept = load([imu_csv, g], ImportOptions(lon_sign="keep"))
    np.testing.assert_array_equal(kept.gps.lon_deg, wrong)
    west = load([imu_csv, g], ImportOptions(lon_sign="west"))
    np.testing.assert_allclose(west.gps.lon_deg, gps.lon_deg, atol=1e-9)


def test_right_sign_is_left_alone(drive, tmp_path: Path) -> None:
    run, imu_csv = drive
    gps = run.recording.gps
    g = _gps_csv(tmp_path / "gps.csv", gps, lon=gps.lon_deg, utm_from=gps.lon_deg)
    rec = load([imu_csv, g])
    np.testing.assert_array_equal(rec.gps.lon_deg, gps.lon_deg)
    assert not any("sign" in w for w in rec.warnings)
    info = next(s for s in rec.streams if s.kind == "gps")
    assert any("handedness supports the sign" in i for i in info.inferences)


def test_lost_sign_told_by_the_stated_zone_or_the_raw_sentence(drive, tmp_path: Path) -> None:
    run, _ = drive
    gps = run.recording.gps
    wrong = -gps.lon_deg
    # zone 19 and UTM from the true position, no raw sentence: the file itself says
    rec = load(_gps_csv(tmp_path / "z.csv", gps, lon=wrong, utm_from=gps.lon_deg))
    np.testing.assert_allclose(rec.gps.lon_deg, gps.lon_deg, atol=1e-9)
    assert any("UTM zone" in w and "zone 19" in w for w in rec.warnings)
    # the raw GGA's W, nothing else
    rec = load(_gps_csv(tmp_path / "r.csv", gps, lon=wrong, gga=True))
    np.testing.assert_allclose(rec.gps.lon_deg, gps.lon_deg, atol=1e-9)
    assert any("GGA sentences say W" in w for w in rec.warnings)


def test_conflicting_evidence_warns_and_keeps(drive, tmp_path: Path) -> None:
    """Raw sentences saying E for a drive whose track turns against the gyro: doubtful."""
    run, imu_csv = drive
    gps = run.recording.gps
    from dataclasses import replace

    fake = replace(gps, lon_deg=-gps.lon_deg)  # the sentences are written from these
    g = _gps_csv(tmp_path / "c.csv", fake, lon=fake.lon_deg, gga=True)
    rec = load([imu_csv, g])
    np.testing.assert_array_equal(rec.gps.lon_deg, fake.lon_deg)
    assert any("doubtful" in w and "--lon-sign" in w for w in rec.warnings)


def test_imu_evidence_on_a_straight_drive_is_not_telling() -> None:
    """No turns: no handedness claim (never a guess from noise)."""
    run = simulate("stationary", seed=1, duration_s=60)
    r = run.recording
    ev = imu_evidence(r.imu.stamp_s, r.imu.acc_b, r.imu.gyro_b, r.imu.mag_b, r.gps.stamp_s,
                      r.gps.lat_deg, -r.gps.lon_deg)
    assert not any(e.source == "handedness" for e in ev)
    assert decide_lon_sign(ev, -r.gps.lon_deg).flip is False


def test_real_drive_consistent_and_its_mirror_fixed() -> None:
    from dataclasses import replace

    from conftest import real_path
    from imunav.io._lonsign import with_imu

    d = real_path("ruggles-2024-ros1", "driving")
    rec = load([d / "town_imu.csv", d / "town_gps.bag"])
    assert not any("sign" in w for w in rec.warnings)
    mirrored = replace(rec, gps=replace(rec.gps, lon_deg=-rec.gps.lon_deg),
                       streams=tuple(replace(s, lon_evidence=()) for s in rec.streams))
    fixed = with_imu(mirrored, "auto")
    np.testing.assert_array_equal(fixed.gps.lon_deg, rec.gps.lon_deg)

