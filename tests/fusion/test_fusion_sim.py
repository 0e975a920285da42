"""GPS/INS fusion on simulated drives with known truth (imunav.sim): position against the
truth below the simulated GPS error, heading, mounting (also upside down and turned on the
roof), outages, GPS jumps, and a NEES consistency test."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from imunav.errors import ImunavError
from imunav.fusion import FusionSettings, evaluate_outages, fuse
from imunav.fusion.ekf import FIX_REJECTED
from imunav.geo import latlon_to_local_ned
from imunav.sim import SimParams, simulate
from imunav.units import wrap_rad

# antenna relative to the IMU in the car frame: the simulator's antenna (0.3, 0, -1.4) from
# the rear axle minus the IMU's 1.2 m ahead of it (a lever arm a user measures with a tape)
LEVER_V = (-0.9, 0.0, -1.4)


def _truth_ned(run, res):
    tr = run.truth
    return latlon_to_local_ned(tr.lat_deg, tr.lon_deg, tr.alt_m, res.problem.origin)


@pytest.fixture(scope="module")
def drive():
    run = simulate("driving", seed=1)
    res = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V))
    return run, res


def test_position_below_gps_error(drive):
    run, res = drive
    tr = run.truth
    truth = _truth_ned(run, res)
    err = np.hypot(*(res.pos_n_m[:, :2] - truth[:, :2]).T)
    gps = run.recording.gps
    gps_err = np.hypot(gps.utm_e_m - tr.gps_true_e_m, gps.utm_n_m - tr.gps_true_n_m)
    rms, gps_rms = np.sqrt(np.mean(err ** 2)), np.sqrt(np.mean(gps_err ** 2))
    assert rms < gps_rms, (rms, gps_rms)


def test_heading_and_mounting(drive):
    run, res = drive
    tr = run.truth
    moving = tr.speed_mps > 1.0
    dy = wrap_rad(res.car_ypr_rad[:, 0] - tr.vehicle_yaw_rad)
    assert np.degrees(np.sqrt(np.mean(dy[moving] ** 2))) <= 0.3
    yaw, pitch, _ = res.mount_ypr_deg
    assert abs(yaw - np.degrees(tr.mount_yaw_rad)) < 0.5
    assert abs(pitch - np.degrees(tr.mount_pitch_rad)) < 0.5
    assert res.mounting.source == "estimated"
    assert np.all(np.degrees(res.mount_sigma_rad) < 0.5)


def test_outages_against_truth(drive):
    run, res = drive
    out = evaluate_outages(res, (30.0, 60.0), truth_pos_n_m=_truth_ned(run, res))
    assert out.reference == "truth"
    s30, s60 = out.stats
    assert s30.windows >= 10 and s60.windows >= 5
    assert np.median(s30.error_m) <= 3.0
    assert np.median(s60.error_m) <= 8.0
    # the car constraints beat the free-inertial IMU from the same starts at 60 s
    assert np.median(s60.error_m) < np.median(s60.imu_only_error_m)


def test_nees_consistent(drive):
    """Normalised estimation error squared of horizontal position, horizontal velocity and
    heading at the epochs: mean over the drive within the 99 % band of a consistent filter
    of that many (correlated) samples, taken wide (0.3-3) for the time correlation."""
    run, res = drive
    tr = run.truth
    truth = _truth_ned(run, res)
    ei = res.problem.epoch_idx
    sig = res.states_sigma
    e_pos = res.states[:, 0:2] - truth[ei, :2]
    v_true = np.stack([tr.vel_enu_mps[:, 1], tr.vel_enu_mps[:, 0]], 1)[ei]
    e_vel = res.states[:, 3:5] - v_true
    from imunav.fusion.strapdown import mat_to_euler, quat_to_mat

    yaw = mat_to_euler(quat_to_mat(res.states[:, 6:10]))[:, 0]
    e_yaw = wrap_rad(yaw - tr.yaw_rad[ei])
    for e, s, dof in ((e_pos, sig[:, 0:2], 2), (e_vel, sig[:, 3:5], 2),
                      (e_yaw[:, None], sig[:, 8:9], 1)):
        nees = np.sum((e / s) ** 2, axis=1)
        assert 0.3 < np.mean(nees) / dof < 3.0, (dof, np.mean(nees) / dof)


@pytest.mark.parametrize("roll_deg,pitch_deg,yaw_deg", [(180.0, 0.0, 0.0), (0.0, 0.0, 90.0),
                                                        (180.0, 2.0, -35.0)])
def test_any_mounting(roll_deg, pitch_deg, yaw_deg):
    p = replace(SimParams(), mount_roll_rad=np.radians(roll_deg),
                mount_pitch_rad=np.radians(pitch_deg), mount_yaw_rad=np.radians(yaw_deg))
    run = simulate("driving", seed=2, params=p)
    res = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V))
    tr = run.truth
    est = res.mount_ypr_deg
    d = np.degrees(wrap_rad(np.radians(est - [yaw_deg, pitch_deg, roll_deg])))
    assert np.all(np.abs(d[:2]) < 0.5), est
    assert abs(d[2]) < 3.0, est
    moving = tr.speed_mps > 1.0
    dy = wrap_rad(res.car_ypr_rad[:, 0] - tr.vehicle_yaw_rad)
    assert np.degrees(np.sqrt(np.mean(dy[moving] ** 2))) <= 0.3


def test_gps_jumps_rejected_and_outage_bridged():
    p = replace(SimParams(), gps_jump_prob=0.03, gps_jump_m=20.0,
                gps_outages=((300.0, 40.0),))
    run = simulate("driving", seed=3, params=p)
    res = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V))
    tr = run.truth
    gps = run.recording.gps
    gps_err = np.hypot(gps.utm_e_m - tr.gps_true_e_m, gps.utm_n_m - tr.gps_true_n_m)
    jump, clean = gps_err > 15.0, gps_err < 6.0  # between: small jumps, either way
    assert jump.sum() >= 5
    rejected = res.fix_status == FIX_REJECTED
    assert rejected[jump].mean() >= 0.8
    assert rejected[clean].mean() < 0.02
    truth = _truth_ned(run, res)
    err = np.hypot(*(res.pos_n_m[:, :2] - truth[:, :2]).T)
    gap = (res.t_s >= 300.0) & (res.t_s < 340.0)
    assert err[gap].max() < 6.0
    assert np.sqrt(np.mean(err ** 2)) < 4.0


def test_withhold_and_forward_only():
    run = simulate("driving", seed=1)
    res = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V, withhold=((200.0, 260.0),),
                                             smooth=False))
    in_window = (res.fix_t_s >= 200.0) & (res.fix_t_s < 260.0)
    assert res.fix_counts["withheld"] >= 20  # the rest of the window: stale (a stop)
    assert not (res.fix_status[in_window] == 1).any()
    assert not res.smoothed
    assert not res.gps_used[(res.t_s >= 200.0) & (res.t_s < 260.0)].any()
    np.testing.assert_array_equal(res.pos_n_m, res.forward_pos_n_m)
    # the smoothed run's forward track (its smoothed positions less the smoother's
    # correction: not stored) is the forward filter's own
    sm = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V, withhold=((200.0, 260.0),)))
    assert sm.smoothed and np.abs(sm.pos_n_m - res.pos_n_m).max() > 0.1
    np.testing.assert_allclose(sm.forward_pos_n_m, res.pos_n_m, rtol=0, atol=1e-9)
    slim = sm.slim()
    assert slim.pos_n_m is None and slim.utm_e_m is sm.utm_e_m
    with pytest.raises(ImunavError, match="slim"):
        _ = replace(sm, forward=None).forward_pos_n_m
    # the forward filter's sigma grows through the withheld minute and shrinks after it
    i_a, i_b = np.searchsorted(res.t_s, [199.0, 259.0])
    assert res.sigma_h_m[i_b] > 1.2 * res.sigma_h_m[i_a]
