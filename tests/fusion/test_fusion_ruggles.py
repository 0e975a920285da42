"""The shared Ruggles drive (real VN-100 + GPS puck, Boston 2024) with the default
settings: the outage test against the withheld GPS, and the same trajectory from the
recording without its magnetometer and with the IMU turned upside down (180 deg about x,
made from the real data here)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import real_path
from imunav.fusion import evaluate_outages, fuse
from imunav.io import load
from imunav.model import Recording
from imunav.units import wrap_rad


@pytest.fixture(scope="module")
def ruggles():
    imu = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    rec = load([imu, gps])
    return rec, fuse(rec)


def test_outages_with_defaults(ruggles):
    _, res = ruggles
    out = evaluate_outages(res, (10.0, 30.0, 60.0))
    assert out.reference == "gps"
    s10, s30, s60 = out.stats
    assert s30.windows >= 20 and s60.windows >= 10
    assert np.median(s30.error_m) <= 6.0
    assert np.median(s60.error_m) <= 15.0
    # 4x better than the IMU alone from the same starts at 60 s
    assert np.median(s60.error_m) * 4 < np.median(s60.imu_only_error_m)


def _variant(rec: Recording, *, drop_mag: bool, flip_x: bool) -> Recording:
    from dataclasses import replace

    imu = rec.imu
    acc, gyro, mag = imu.acc_b.copy(), imu.gyro_b.copy(), imu.mag_b.copy()
    if flip_x:  # the unit turned upside down about its x axis: y and z change sign
        for a in (acc, gyro, mag):
            a[:, 1:] *= -1.0
    if drop_mag:
        mag[:] = np.nan
    return replace(rec, imu=replace(imu, acc_b=acc, gyro_b=gyro, mag_b=mag, ypr=None))


@pytest.mark.parametrize("drop_mag,flip_x", [(True, False), (False, True), (True, True)])
def test_same_trajectory_without_mag_and_upside_down(ruggles, drop_mag, flip_x):
    rec, ref = ruggles
    res = fuse(_variant(rec, drop_mag=drop_mag, flip_x=flip_x))
    d = np.hypot(res.utm_e_m - ref.utm_e_m, res.utm_n_m - ref.utm_n_m)
    # within the GPS noise (the puck's fixes scatter by ~1 m RMS about the fused track)
    assert np.sqrt(np.mean(d ** 2)) < 1.0
    assert np.percentile(d, 99) < 3.0
    dy = np.degrees(wrap_rad(res.car_ypr_rad[:, 0] - ref.car_ypr_rad[:, 0]))
    moving = np.hypot(ref.vel_n_mps[:, 0], ref.vel_n_mps[:, 1]) > 2.0
    assert np.sqrt(np.mean(dy[moving] ** 2)) < 0.5
    if flip_x:
        roll = res.mount_ypr_deg[2]
        assert abs(abs(roll) - 180.0) < 5.0
        assert not res.notes or all("mounting" not in n for n in res.notes)


def test_magnetometer_aiding_with_the_circles_calibration(ruggles):
    """With the calibration of the circles run the magnetic heading is offered and scored
    by its benefit on the outage windows; the choice follows the score, is said, and the
    outage medians hold either way."""
    from imunav.calibration import fit_calibration
    from imunav.fusion import FusionSettings

    rec, ref = ruggles
    circles = load([real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")])
    cal = fit_calibration(circles.require_imu())
    res = fuse(rec, FusionSettings(mag_calibration=cal))
    m = res.magnetometer
    assert m.available and m.tested > 100
    assert np.isfinite(m.mean_nis) and np.isfinite(m.nis_limit)
    assert m.score_windows >= 20 and np.isfinite(m.benefit_ratio)
    assert m.used == (m.benefit_ratio < 1.0)
    assert ("used: " if m.used else "not used: ") in m.reason
    assert abs(m.declination_deg + 14.1) < 0.5  # WMM, Boston 2024
    out = evaluate_outages(res, (30.0, 60.0))
    s30, s60 = out.stats
    assert np.median(s30.error_m) <= 6.0
    assert np.median(s60.error_m) <= 15.0
    # forced on, the gate keeps the worst of the town's field out: still within bounds
    on = fuse(rec, FusionSettings(mag_calibration=cal, mag_aiding="on"))
    assert on.magnetometer.used and on.magnetometer.rejected > 0
    s30, s60 = evaluate_outages(on, (30.0, 60.0)).stats
    assert np.median(s30.error_m) <= 6.0
    assert np.median(s60.error_m) <= 15.0
