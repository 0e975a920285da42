"""The magnetic heading update on simulated drives with known truth: a clean calibrated
magnetometer holds the heading through a long GPS outage with stops and slow driving
(where the gyro alone drifts) and the benefit score (the outage test's errors with and
without it, against the withheld GPS) keeps it; a nearby magnet turning the field by
30 deg is rejected by the chi-square gate; disturbances that pass the field test and the
gate (a magnet turning it by 10 deg, a hard-iron jump) make the outages worse, and the
score drops the update, as the truth confirms; without a magnetometer nothing changes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from imunav.calibration import fit_calibration
from imunav.fusion import FusionSettings, fuse
from imunav.sim import simulate
from imunav.units import wrap_rad

LEVER_V = (-0.9, 0.0, -1.4)
OUTAGE = (120.0, 600.0)  # eight minutes without GPS, a third of it stopped or slow


@pytest.fixture(scope="module")
def sim():
    cal = fit_calibration(simulate("circles", seed=0).recording.require_imu())
    run = simulate("driving", seed=1)
    return run, cal


def _fuse(rec, cal, mode):
    return fuse(rec, FusionSettings(lever_arm_v_m=LEVER_V, mag_calibration=cal,
                                    mag_aiding=mode, withhold=(OUTAGE,)))


def _heading_rms_deg(res, run):
    w = (res.t_s >= OUTAGE[0]) & (res.t_s < OUTAGE[1])
    dy = wrap_rad(res.car_ypr_rad[:, 0] - run.truth.vehicle_yaw_rad)
    return float(np.degrees(np.sqrt(np.mean(dy[w] ** 2))))


def _with_mag(run, mag):
    rec = run.recording
    return replace(rec, imu=replace(rec.imu, mag_b=mag))


@pytest.fixture(scope="module")
def without_mag(sim):
    run, cal = sim
    return _fuse(run.recording, cal, "off")


def test_clean_magnetometer_holds_the_heading_in_a_long_outage(sim, without_mag):
    run, cal = sim
    t = run.recording.imu.stamp_s - run.recording.imu.stamp_s[0]
    w = (t >= OUTAGE[0]) & (t < OUTAGE[1])
    assert np.mean(run.truth.speed_mps[w] < 2.0) > 0.2  # stops and slow driving in it
    res = _fuse(run.recording, cal, "auto")
    m = res.magnetometer
    assert m.available and m.used, m
    assert m.tested > 1000 and m.rejected <= 5
    # the score: its outage errors are smaller (measured 0.88 of those without)
    assert m.score_windows >= 20 and m.benefit_ratio < 0.95, m
    assert set(m.outage_error_with_m) == {"30", "60"}
    assert "smaller outage errors" in m.reason
    off = _heading_rms_deg(without_mag, run)
    on = _heading_rms_deg(res, run)
    assert off > 1.0  # the gyro alone drifts over eight minutes
    assert on < 0.5 * off, (on, off)
    assert not without_mag.magnetometer.used


def _magnet(run, cal, angle_deg):
    """The field turned by ``angle_deg`` for 200 s (its magnitude unchanged)."""
    imu = run.recording.imu
    t = imu.stamp_s - imu.stamp_s[0]
    mag = imu.mag_b.copy()
    k = (t >= 150.0) & (t < 350.0)
    a = np.radians(angle_deg)
    h = cal.hard_iron_t
    d = mag[k, :2] - h
    mag[k, 0] = h[0] + np.cos(a) * d[:, 0] - np.sin(a) * d[:, 1]
    mag[k, 1] = h[1] + np.sin(a) * d[:, 0] + np.cos(a) * d[:, 1]
    return _with_mag(run, mag)


def test_nearby_magnet_is_rejected_by_the_gate(sim, without_mag):
    """The field turned by 30 deg for 200 s (its magnitude nearly unchanged, so the field
    test passes it): the gate rejects it and the heading is no worse than without the
    magnetometer; the rest of the drive's field is clean, so the benefit score sees
    little either way (measured 0.97)."""
    run, cal = sim
    rec = _magnet(run, cal, 30.0)
    on = _fuse(rec, cal, "on")
    m = on.magnetometer
    assert m.used and m.disturbed_fraction < 0.1  # the field test alone misses it
    ep_t = on.epoch_t_s
    in_k = (ep_t >= 152.0) & (ep_t < 350.0)
    nis = on.forward.mag_nis
    assert np.mean(nis[in_k & np.isfinite(nis)] < 0) > 0.9  # gated out
    assert _heading_rms_deg(on, run) <= _heading_rms_deg(without_mag, run) + 0.1
    auto = _fuse(rec, cal, "auto")
    assert 0.8 < auto.magnetometer.benefit_ratio < 1.2
    assert _heading_rms_deg(auto, run) <= _heading_rms_deg(without_mag, run) + 0.1


def test_magnet_that_passes_the_gate_is_not_used(sim, without_mag):
    """The field turned by 10 deg for 200 s: within the field test and mostly within the
    gate (3 sigma), so the update pulls the heading off; the outage errors grow with it
    (measured 3.2x those without) and 'auto' keeps the trajectory without it. The truth
    agrees: forced on, the heading is worse."""
    run, cal = sim
    rec = _magnet(run, cal, 10.0)
    auto = _fuse(rec, cal, "auto")
    m = auto.magnetometer
    assert m.available and not m.used, m
    assert m.benefit_ratio > 1.5 and "no smaller outage errors" in m.reason
    np.testing.assert_allclose(auto.pos_n_m, without_mag.pos_n_m, atol=1e-9)
    on = _fuse(rec, cal, "on")
    assert _heading_rms_deg(on, run) > _heading_rms_deg(without_mag, run) + 0.5


def test_hard_iron_jump_is_dropped_by_the_score(sim, without_mag):
    """A 0.09 gauss hard-iron jump half-way: steady heading errors that would pull the
    heading through the outage ('on' makes it worse); 'auto' sees the outage errors grow
    with it (measured 1.18x those without) and keeps the trajectory without the
    magnetometer."""
    run, cal = sim
    imu = run.recording.imu
    t = imu.stamp_s - imu.stamp_s[0]
    mag = imu.mag_b.copy()
    mag[t >= 300.0, :2] += np.array([0.08, -0.05]) * 1e-4
    rec = _with_mag(run, mag)
    auto = _fuse(rec, cal, "auto")
    m = auto.magnetometer
    assert not m.used and m.benefit_ratio > 1.05, m
    assert "not used" in m.reason
    np.testing.assert_allclose(auto.pos_n_m, without_mag.pos_n_m, atol=1e-9)
    assert _heading_rms_deg(auto, run) == pytest.approx(_heading_rms_deg(without_mag, run))
    on = _fuse(rec, cal, "on")
    assert _heading_rms_deg(on, run) > _heading_rms_deg(without_mag, run)


def test_no_magnetometer_is_no_aiding(sim, without_mag):
    run, cal = sim
    mag = np.full_like(run.recording.imu.mag_b, np.nan)
    res = _fuse(_with_mag(run, mag), cal, "auto")
    assert not res.magnetometer.available and not res.magnetometer.used
    assert "no magnetometer" in res.magnetometer.reason
    np.testing.assert_allclose(res.pos_n_m, without_mag.pos_n_m, atol=1e-9)


def test_no_window_to_score_on_is_not_used(sim):
    """An 85 s drive has no 30 s outage window after its first minute: the benefit cannot
    be measured, and the update is not used (said so), whatever its consistency."""
    from imunav.sim import get_scenario

    _, cal = sim
    run = simulate(get_scenario("driving", duration_s=85.0), seed=1)
    res = fuse(run.recording, FusionSettings(mag_calibration=cal))
    m = res.magnetometer
    assert m.available and m.tested > 100 and m.mean_nis < m.nis_limit  # consistent
    assert not m.used and m.score_windows == 0 and not np.isfinite(m.benefit_ratio)
    assert "no outage window" in m.reason
    off = fuse(run.recording, FusionSettings(mag_calibration=cal, mag_aiding="off"))
    np.testing.assert_allclose(res.pos_n_m, off.pos_n_m, atol=1e-9)
