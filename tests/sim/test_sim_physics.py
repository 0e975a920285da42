"""Physics of the simulator against analytic oracles and independent computations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav.sim import ProfileBuilder, Scenario, SimParams, simulate
from imunav.sim.vehicle import (
    cumulative_integral,
    smooth_knots,
    smoothstep_coefficients,
    vehicle_kinematics,
)

BOSTON_G = 9.8035  # normal gravity at 42.34 N, sea level (textbook value), m/s^2
LEVEL = dict(
    mount_yaw_rad=0.0, pitch_per_accel_rad=0.0, roll_per_lateral_accel_rad=0.0,
    include_earth_rate=False,
)


def circle_scenario(radius=12.0, speed=4.0, n=2.0, still=3.0, ccw=True):
    w = (-1.0 if ccw else 1.0) * speed / radius
    period = 2 * np.pi * radius / speed
    b = ProfileBuilder(0.3)
    b.hold(still).knot(4.0, v=speed, w=w).hold(n * period - 4.0).knot(4.0, v=0.0, w=0.0)
    b.hold(2.0)
    return Scenario(name="circle", profile=b.build()), period, w


def test_stationary_level_reads_minus_g_plus_bias():
    run = simulate("stationary", duration_s=30.0, seed=3)
    imu, tr = run.recording.imu, run.truth
    # the truth: exactly (0, 0, -g) at rest and level
    np.testing.assert_allclose(tr.acc_true_b, np.tile([0, 0, -BOSTON_G], (len(imu), 1)),
                               atol=2e-3)
    # the measurement: (0, 0, -g) times (1 + scale error) plus the bias, within the noise
    resid = imu.acc_b - tr.acc_bias_b - (1 + tr.acc_scale_b) * np.array([0, 0, -tr.gravity_mps2])
    assert 0 < np.abs(tr.acc_scale_b).max() < 0.02
    sigma = run.params.acc_noise_density * np.sqrt(40.0)
    assert np.all(np.abs(resid.mean(axis=0)) < 5 * sigma / np.sqrt(len(imu)) + 1e-3)
    assert np.allclose(resid.std(axis=0), sigma, rtol=0.15)
    # and the bias is really there (turn-on bias of a few 0.01 m/s^2)
    assert np.abs(tr.acc_bias_b.mean(axis=0)).max() > 1e-3


def test_stationary_gyro_sees_earth_rate_and_bias():
    run = simulate("stationary", duration_s=20.0, seed=1)
    imu, tr = run.recording.imu, run.truth
    lat = np.radians(run.params.start_lat_deg)
    earth = 7.292115e-5 * np.array([np.cos(lat), 0.0, -np.sin(lat)])  # NED
    # at rest the body sees the Earth rate rotated by the attitude (level, yaw 30 deg)
    yaw = np.radians(30.0) + run.params.mount_yaw_rad
    mat_bn = np.array([[np.cos(yaw), np.sin(yaw), 0], [-np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(tr.gyro_true_b[0], mat_bn @ earth, atol=1e-9)
    resid = imu.gyro_b - tr.gyro_bias_b - tr.gyro_true_b
    sigma = run.params.gyro_noise_density * np.sqrt(40.0)
    assert np.allclose(resid.std(axis=0), sigma, rtol=0.15)


def test_circle_integrates_to_360_degrees_per_period():
    sc, period, w = circle_scenario()
    p = replace(SimParams(), **LEVEL)
    run = simulate(sc, params=p, seed=5)
    tr, imu = run.truth, run.recording.imu
    t = tr.t_s
    t0 = 3.0 + 4.0 + 1.0  # inside the steady circle
    def turned(rate):  # integral of a rate from t0 to t0 + period (trapezoid)
        cum = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (rate[1:] + rate[:-1]))])
        return np.interp(t0 + period, t, cum) - np.interp(t0, t, cum)

    # the true rate integrates to exactly one turn
    turn = turned(tr.gyro_true_b[:, 2])
    assert turn == pytest.approx(-2 * np.pi, abs=1e-4)
    # the unwrapped true yaw advances by one turn per period
    yaw = np.unwrap(tr.yaw_rad)
    assert np.interp(t0 + period, t, yaw) - np.interp(t0, t, yaw) == pytest.approx(-2 * np.pi,
                                                                                   abs=1e-4)
    # measured gyro: one turn times (1 + scale error) plus bias * period, within noise
    meas = turned(imu.gyro_b[:, 2]) - turned(tr.gyro_bias_b[:, 2])
    assert meas == pytest.approx(turn * (1 + tr.gyro_scale_b[2]), abs=2e-3)


def test_circle_track_radius_includes_the_lever_arm():
    sc, period, w = circle_scenario(radius=12.0)
    x = 1.5
    p = replace(SimParams(), lever_arm_x_m=x, **LEVEL)
    tr = simulate(sc, params=p).truth
    t = tr.t_s
    m = (t > 9.0) & (t < 9.0 + period)
    e, n = tr.pos_e_m[m], tr.pos_n_m[m]
    # centre of the circle by a linear least-squares fit (Kasa)
    a = np.column_stack([2 * e, 2 * n, np.ones_like(e)])
    ce, cn, _ = np.linalg.lstsq(a, e**2 + n**2, rcond=None)[0]
    r = np.hypot(e - ce, n - cn)
    scale = 0.99996  # UTM point scale at 71.09 W, 42.34 N in zone 19 (grid m per m)
    assert np.allclose(r / scale, np.hypot(12.0, x), atol=2e-3)
    # the IMU's speed in the plane is w * sqrt(R^2 + x^2)
    v = np.hypot(tr.vel_enu_mps[m, 0], tr.vel_enu_mps[m, 1])
    assert np.allclose(v, abs(w) * np.hypot(12.0, x), rtol=1e-6)


def test_lever_arm_terms_sign_and_size():
    sc, period, w = circle_scenario(radius=10.0, speed=5.0, ccw=False)
    p0 = replace(SimParams(), lever_arm_x_m=0.0, **LEVEL)
    x = 2.0
    p1 = replace(p0, lever_arm_x_m=x)
    a0 = simulate(sc, params=p0, seed=2).truth
    a1 = simulate(sc, params=p1, seed=2).truth
    d = a1.acc_true_b - a0.acc_true_b
    rate = a0.yaw_rate_radps
    rate_dot = np.gradient(rate, a0.t_s)  # independent: numerical derivative
    # centripetal: -w^2 x along x (towards the centre of rotation)
    np.testing.assert_allclose(d[:, 0], -(rate**2) * x, atol=1e-6)
    # tangential: w' x across (right positive in FRD)
    np.testing.assert_allclose(d[:, 1], rate_dot * x, atol=2e-3)
    assert np.abs(rate_dot).max() > 0.1  # the ramps really exercised it
    np.testing.assert_allclose(d[:, 2], 0.0, atol=1e-9)


def test_specific_force_matches_differentiated_velocity():
    """A second implementation: a_n = d(vel)/dt numerically, f_b = R_bn (a_n - g_n)."""
    p0 = replace(SimParams(), stamp_jitter_s=0.0, include_earth_rate=False,
                 road_roughness_mps2=0.0)
    run = simulate("driving", duration_s=120.0, seed=0, rate_hz=100.0, params=p0)
    tr = run.truth
    vel_ned = np.stack([tr.vel_enu_mps[:, 1], tr.vel_enu_mps[:, 0], -tr.vel_enu_mps[:, 2]], 1)
    a_n = np.gradient(vel_ned, tr.t_s, axis=0)
    from imunav.sim.vehicle import euler_zyx_to_mat

    mat_nb = euler_zyx_to_mat(tr.yaw_rad, tr.pitch_rad, tr.roll_rad)
    f_n = np.einsum("nij,nj->ni", mat_nb, tr.acc_true_b)
    inner = slice(2, -2)
    err = np.abs((f_n + [0, 0, tr.gravity_mps2])[inner] - a_n[inner])
    # numerical differences only smear the few kinks of the jerk (knot ends)
    assert np.median(err) < 1e-5 and np.percentile(err, 99.9) < 3e-3 and err.max() < 0.02
    # with the Earth's rotation the accelerometer also feels Coriolis: 2 w_ie x v_n
    p1 = replace(p0, include_earth_rate=True)
    tr1 = simulate("driving", duration_s=120.0, seed=0, rate_hz=100.0, params=p1).truth
    w_ie = 7.292115e-5 * np.array([np.cos(np.radians(42.3371)), 0, -np.sin(np.radians(42.3371))])
    cor = np.cross(2 * w_ie, vel_ned)
    f1_n = np.einsum("nij,nj->ni", mat_nb, tr1.acc_true_b)
    # (plus the transport-rate term w_en x v, at most v^2 / R_earth = 2.3e-5 m/s^2)
    np.testing.assert_allclose(f1_n - f_n, cor, atol=3e-5)
    assert np.abs(cor).max() > 1e-3
    # the gyro equals the derivative of the attitude: R' = R [w]x (no Earth rate here)
    tr2 = tr
    mat = euler_zyx_to_mat(tr2.yaw_rad, tr2.pitch_rad, tr2.roll_rad)
    dmat = np.gradient(mat, tr2.t_s, axis=0)
    skew = np.einsum("nji,njk->nik", mat, dmat)  # R^T R'
    omega = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    err = np.abs(omega[inner] - tr2.gyro_true_b[inner])
    assert np.median(err) < 1e-6 and err.max() < 1e-3


def test_magnetometer_locus_of_level_circle_is_the_ellipse():
    sc, period, w = circle_scenario(radius=10.0, speed=4.0, n=3.0)
    p = replace(SimParams(), **LEVEL)
    run = simulate(sc, params=p, seed=4)
    tr, imu = run.truth, run.recording.imu
    t = tr.t_s
    m = (t >= 8.0) & (t < 8.0 + 2 * period)
    S, h = tr.soft_iron, tr.hard_iron_t
    b_ned = tr.earth_field_ned_t
    bh = np.hypot(b_ned[0], b_ned[1])
    # undo the distortion: the field's norm is the WMM total, its heading the magnetic yaw
    corr = (imu.mag_b - h) @ np.linalg.inv(S).T
    assert np.allclose(np.linalg.norm(corr[m], axis=1), np.linalg.norm(b_ned), atol=6e-7)
    heading = np.arctan2(-corr[:, 1], corr[:, 0])
    err = np.angle(np.exp(1j * (heading - tr.yaw_mag_rad)))[m]
    noise = run.params.mag_noise_rms_t / bh  # rad, per sample
    assert abs(err.mean()) < 4 * noise / np.sqrt(err.size)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(noise, rel=0.2)
    # raw locus: centre h_xy + S[:2, 2] B_down, covariance B_h^2 / 2 * S2 S2^T
    xy = imu.mag_b[m, :2]
    centre = h[:2] + S[:2, 2] * b_ned[2]
    np.testing.assert_allclose(xy.mean(axis=0), centre, atol=3e-8)
    S2 = S[:2, :2]
    np.testing.assert_allclose(np.cov(xy.T), bh**2 / 2 * S2 @ S2.T, rtol=0.01, atol=1e-14)
    # z stays constant (level): S[2,:2] m_xy varies, so check against the model directly
    z_model = (S @ tr.mag_true_b[m].T).T[:, 2] + h[2]
    assert np.abs(imu.mag_b[m, 2] - z_model).std() < 3 * run.params.mag_noise_rms_t


def test_unit_yaw_is_magnetic_and_includes_the_mount():
    p = replace(SimParams(), ypr_yaw_error_sigma_rad=0.0, ypr_white_rad=0.0,
                ypr_yaw_heading_error_rad=0.0,
                pitch_per_accel_rad=0.0, roll_per_lateral_accel_rad=0.0)
    run = simulate("circles", duration_s=40.0, params=p)
    tr, imu = run.truth, run.recording.imu
    d = np.angle(np.exp(1j * (imu.ypr[:, 0] - (tr.vehicle_yaw_rad + p.mount_yaw_rad
                                                - tr.declination_rad))))
    assert np.abs(d).max() < np.radians(0.002)
    assert tr.declination_rad == pytest.approx(np.radians(-14.1), abs=np.radians(0.5))


def test_gps_follows_the_truth_within_the_configured_noise():
    p = replace(SimParams(), gps_corr_time_s=3.0)
    run = simulate("driving", duration_s=400.0, seed=7, params=p)
    gps, tr = run.recording.gps, run.truth
    assert np.allclose(gps.stamp_s, tr.gps_stamp_s)
    de = gps.utm_e_m - tr.gps_true_e_m
    dn = gps.utm_n_m - tr.gps_true_n_m
    sigma = np.hypot(p.gps_white_sigma_m, p.gps_walk_sigma_m)
    assert np.std(de) == pytest.approx(sigma, rel=0.2)
    assert np.std(dn) == pytest.approx(sigma, rel=0.2)
    cep = np.median(np.hypot(de, dn))
    assert cep == pytest.approx(1.1774 * sigma, rel=0.2)
    # the antenna sits at its lever arm from the IMU: compare with the IMU truth
    e_imu = tr.at(gps.stamp_s, "pos_e_m")
    n_imu = tr.at(gps.stamp_s, "pos_n_m")
    arm = np.hypot(p.gps_lever_arm_b_m[0] - p.lever_arm_x_m, p.gps_lever_arm_b_m[1])
    sep = np.hypot(tr.gps_true_e_m - e_imu, tr.gps_true_n_m - n_imu)
    # (the roof antenna, 1.4 m up, swings sideways with the body roll in turns)
    assert np.allclose(sep, arm, atol=1.4 * np.radians(2.0))
    # whole UTC seconds, 1 Hz
    assert np.allclose(np.diff(gps.stamp_s), 1.0)
    assert np.allclose(gps.stamp_s % 1.0, 0.0, atol=1e-6)


def test_gps_dropouts_and_outages():
    p = replace(SimParams(), gps_dropout_prob=0.1, gps_outages=((20.0, 15.0),))
    gps = simulate("circles", duration_s=80.0, params=p).recording.gps
    rel = gps.stamp_s - p.start_stamp_s
    assert not np.any((rel >= 20.0) & (rel < 35.0))
    assert 0.75 * 65 < len(gps) < 65


def test_same_seed_same_run_other_seed_other_noise():
    a = simulate("circles", duration_s=20.0, seed=11)
    b = simulate("circles", duration_s=20.0, seed=11)
    c = simulate("circles", duration_s=20.0, seed=12)
    for name in ("acc_b", "gyro_b", "mag_b", "ypr", "stamp_s"):
        assert np.array_equal(getattr(a.recording.imu, name), getattr(b.recording.imu, name))
    assert not np.array_equal(a.recording.imu.acc_b, c.recording.imu.acc_b)
    # the motion does not depend on the seed
    assert np.allclose(a.truth.speed_mps[:100], c.truth.speed_mps[:100], atol=1e-9)


def test_stamps_are_realistic():
    run = simulate("circles", duration_s=30.0, rate_hz=40.0)
    dt = np.diff(run.recording.imu.stamp_s)
    assert np.all(dt > 0)
    assert np.median(dt) == pytest.approx(0.025, abs=2e-4)
    assert 0.0003 < dt.std() < 0.0015
    info = run.recording.streams[0]
    assert info.clock == "sim" and info.rate_hz == pytest.approx(40.0, rel=0.01)


@pytest.mark.parametrize("rate", [1.0, 10.0, 200.0, 800.0])
def test_every_rate_gives_the_same_motion(rate):
    run = simulate("circles", duration_s=20.0, rate_hz=rate)
    tr = run.truth
    assert len(tr) == pytest.approx(20.0 * rate + 1, abs=1)
    # the analytic oracle: heading from the integral of the knot curve
    # reference: the same profile integrated on a dense grid holding the run's stamps
    dense = np.unique(np.concatenate([tr.t_s, np.linspace(0.0, tr.t_s[-1], 40001)]))
    ref = vehicle_kinematics(run.scenario.profile, dense, run.params)
    idx = np.searchsorted(dense, tr.t_s)
    assert np.abs(ref.vehicle_yaw_rad[idx] - np.unwrap(tr.vehicle_yaw_rad)).max() < 1e-6
    d_ref = ref.distance_m[idx]
    assert np.abs(d_ref - tr.distance_m).max() < 1e-5


def test_bad_rate_and_scenario_are_user_errors():
    from imunav.errors import ImunavError

    with pytest.raises(ImunavError, match="1-800 Hz"):
        simulate("circles", rate_hz=2000.0)
    with pytest.raises(ImunavError, match="unknown scenario"):
        simulate("spirals")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.2, 5.0), st.floats(-3.0, 3.0)), min_size=1, max_size=8))
def test_integral_of_knot_curve_is_exact_at_the_knots(knots):
    """Each smootherstep segment integrates to its duration times the mean of its ends."""
    kt = np.concatenate([[0.0], np.cumsum([k[0] for k in knots])])
    kv = np.concatenate([[0.5], [k[1] for k in knots]])
    # the simulator integrates on steps of at most a tenth of the shortest knot span
    h = min(0.02, np.diff(kt).min() / 10)
    t = np.unique(np.concatenate([np.arange(0, kt[-1], h), kt]))
    f, f1, _, _ = smooth_knots(t, kt, kv)
    integ = cumulative_integral(t, f, f1)
    expect = np.concatenate([[0.0], np.cumsum(np.diff(kt) * 0.5 * (kv[1:] + kv[:-1]))])
    got = np.interp(kt, t, integ)
    assert np.allclose(got, expect, atol=1e-5 * (1 + np.abs(expect)))


@pytest.mark.parametrize("k", [2, 3, 4, 5, 6])
def test_smoothstep_rises_with_k_flat_derivatives(k):
    """The smoothstep of continuity k: 0 to 1, its first k derivatives zero at both ends,
    the (k+1)-th not; k = 2 is the smootherstep, whose own expressions the default runs
    keep (the polynomial path gives the same curve to rounding)."""
    from numpy.polynomial import polynomial as P

    c = smoothstep_coefficients(k)
    assert P.polyval(0.0, c) == 0.0 and P.polyval(1.0, c) == pytest.approx(1.0, abs=1e-12)
    d = c
    for m in range(1, k + 2):
        d = P.polyder(d)
        ends = [P.polyval(0.0, d), P.polyval(1.0, d)]
        if m <= k:
            assert np.allclose(ends, 0.0, atol=1e-9), (m, ends)
        else:
            assert abs(ends[0]) > 1.0 and abs(ends[1]) > 1.0
    kt, kv = np.array([0.0, 2.0, 3.5, 6.0]), np.array([0.0, 4.0, 4.0, -1.0])
    t = np.linspace(-1.0, 7.0, 2001)
    ref = smooth_knots(t, kt, kv)
    got = smooth_knots(t, kt, kv, k)
    if k == 2:
        from imunav.sim.vehicle import _smooth_knots_poly

        for a, b in zip(ref, _smooth_knots_poly(t, kt, kv, 2), strict=True):
            assert np.allclose(a, b, rtol=0, atol=1e-9)
    # the derivatives against central differences (away from the knots, where the
    # smootherstep's third derivative jumps), and the knots held
    h = 1e-4
    away = np.abs(t[:, None] - kt[None, :]).min(axis=1) > 3 * h
    for m in range(3):
        lo, hi = smooth_knots(t - h, kt, kv, k)[m], smooth_knots(t + h, kt, kv, k)[m]
        assert np.allclose(((hi - lo) / (2 * h))[away], got[m + 1][away],
                           atol=2e-3 * 10 ** m)
    assert np.allclose(np.interp(kt, t, got[0]), kv, atol=0.02)


def test_knot_continuity_default_is_the_smootherstep():
    """The default runs stay bit for bit (the reference metrics depend on them)."""
    a = simulate("driving", rate_hz=10.0, duration_s=60.0).recording.imu.gyro_b
    b = simulate("driving", rate_hz=10.0, duration_s=60.0,
                 params=replace(SimParams(), knot_continuity=2)).recording.imu.gyro_b
    c = simulate("driving", rate_hz=10.0, duration_s=60.0,
                 params=replace(SimParams(), knot_continuity=4)).recording.imu.gyro_b
    assert np.array_equal(a, b) and not np.allclose(a, c, rtol=0, atol=1e-6)


def test_driving_loop_returns_to_start_with_enough_turns_and_stops():
    tr = simulate("driving", rate_hz=10.0).truth
    assert 2000 < tr.distance_m[-1] < 3200
    assert 500 < tr.t_s[-1] < 720
    assert np.hypot(tr.pos_e_m[-1] - tr.pos_e_m[0], tr.pos_n_m[-1] - tr.pos_n_m[0]) < 0.05
    moving = tr.speed_mps > 0.05
    stops = np.count_nonzero(np.diff(moving.astype(int)) == -1)
    assert stops >= 5
    turning = np.abs(tr.yaw_rate_radps) > 0.05
    turns = np.count_nonzero(np.diff(turning.astype(int)) == 1)
    assert turns >= 10


def test_kinematics_integration_is_converged():
    sc, period, w = circle_scenario()
    p = SimParams()
    t_f = np.linspace(0.0, sc.duration_s, 20001)
    t_c = t_f[::40]
    kf = vehicle_kinematics(sc.profile, t_f, p)
    kc = vehicle_kinematics(sc.profile, t_c, p)
    assert np.abs(kf.pos_c_n_m[::40] - kc.pos_c_n_m).max() < 1e-4
    assert np.abs(kf.vehicle_yaw_rad[::40] - kc.vehicle_yaw_rad).max() < 1e-7


def test_gps_no_fix_outages_and_repeated_fixes():
    p = replace(SimParams(), gps_outages=((10.0, 5.0),), gps_outage_mode="no_fix",
                gps_repeat_prob=0.3, gps_static_hold_mps=0.0)
    gps = simulate("driving", duration_s=120.0, params=p, seed=3).recording.gps
    rel = gps.stamp_s - p.start_stamp_s
    out = (rel >= 10.0) & (rel < 15.0)
    assert out.sum() == 5 and len(gps) == 120  # whole seconds from 184 to 303
    assert np.all(gps.fix_quality[out] == 0) and np.all(np.isnan(gps.lat_deg[out]))
    assert np.all(gps.fix_quality[~out] == 1) and np.all(np.isfinite(gps.lat_deg[~out]))
    same = (np.diff(gps.lat_deg) == 0) & (np.diff(gps.lon_deg) == 0)
    assert 0.15 < same[~out[1:] & ~out[:-1]].mean() < 0.45  # ~30 % stale fixes
    with pytest.raises(Exception, match="gps_outage_mode"):
        replace(SimParams(), gps_outage_mode="sometimes")


def test_magnetic_disturbances_are_in_the_truth():
    amp = 0.05e-4  # 0.05 gauss
    p = replace(SimParams(), mag_disturbance_t=amp, mag_disturbance_length_m=20.0)
    run = simulate("driving", duration_s=200.0, params=p, seed=8)
    tr, imu = run.truth, run.recording.imu
    d = tr.mag_disturbance_n_t
    assert np.std(d) == pytest.approx(amp, rel=0.5)
    # the measured field minus the Earth field's model is the disturbance, in the body
    from imunav.sim.vehicle import euler_zyx_to_mat

    mat_bn = np.swapaxes(euler_zyx_to_mat(tr.yaw_rad, tr.pitch_rad, tr.roll_rad), 1, 2)
    corr = (imu.mag_b - tr.hard_iron_t) @ np.linalg.inv(tr.soft_iron).T
    earth_b = np.einsum("nij,j->ni", mat_bn, tr.earth_field_ned_t)
    resid = corr - earth_b - np.einsum("nij,nj->ni", mat_bn, d)
    assert np.abs(resid).max() < 6 * p.mag_noise_rms_t / 0.8  # only noise is left
    # it changes along the route only: constant while the car stands still
    still = tr.speed_mps < 1e-6
    assert np.ptp(d[still & (tr.t_s < 5.0)], axis=0).max() < 1e-12
    # without disturbances the truth column is zero
    assert not simulate("circles", duration_s=5.0).truth.mag_disturbance_n_t.any()


def test_road_bumps_are_real_motion():
    """The road's vertical motion is in the truth velocity and in the accelerometer alike."""
    p = replace(SimParams(), stamp_jitter_s=0.0, include_earth_rate=False)
    run = simulate("driving", duration_s=60.0, rate_hz=800.0, params=p, seed=2)
    tr = run.truth
    vel_d = -tr.vel_enu_mps[:, 2]
    a_d = np.gradient(vel_d, tr.t_s)
    from imunav.sim.vehicle import euler_zyx_to_mat

    mat_nb = euler_zyx_to_mat(tr.yaw_rad, tr.pitch_rad, tr.roll_rad)
    f_d = np.einsum("nj,nj->n", mat_nb[:, 2, :], tr.acc_true_b) + tr.gravity_mps2
    inner = slice(2, -2)
    assert np.percentile(np.abs(f_d - a_d)[inner], 99) < 2e-3
    # size: RMS 0.45 m/s^2 at 10 m/s, proportional to speed, nothing at rest
    fast = tr.speed_mps > 8.0
    rms = np.sqrt(np.mean((f_d[fast] / (tr.speed_mps[fast] / 10.0)) ** 2))
    assert rms == pytest.approx(0.45, rel=0.35)
    v = tr.speed_mps
    still = np.zeros(v.size, bool)  # at rest, not at the instant a ramp starts
    still[1:-1] = (v[1:-1] == 0) & (v[:-2] == 0) & (v[2:] == 0)
    assert np.abs(f_d[still]).max() < 1e-9
    # the displacement stays at the millimetre level (the car does not leave the road)
    alt = tr.alt_m - tr.alt_m[0]
    assert np.abs(alt[tr.t_s < 40]).max() < 0.05


def test_long_driving_runs_drive_more_laps():
    run1 = simulate("driving", rate_hz=5.0)
    one, lap = run1.truth, run1.scenario.duration_s
    two = simulate("driving", rate_hz=5.0, duration_s=2 * lap - 30.0).truth
    assert two.t_s[-1] == pytest.approx(2 * lap - 30.0, abs=0.3)
    assert two.distance_m[-1] > 1.8 * one.distance_m[-1]
    # the second lap retraces the first (same start, same streets)
    t = np.linspace(20.0, lap - 40.0, 50)
    for name in ("pos_e_m", "pos_n_m"):
        a1 = np.interp(t, one.t_s, getattr(one, name))
        a2 = np.interp(t + lap, two.t_s, getattr(two, name))
        assert np.abs(a2 - a1).max() < 0.05


def test_noise_processes_have_their_stated_statistics():
    from imunav.sim.sensors import gauss_markov, random_walk

    rng = np.random.default_rng(0)
    # Gauss-Markov: stationary standard deviation sigma, lag-1 correlation exp(-dt/tau)
    x = gauss_markov(rng, 200_000, 0.1, 2.0, 5.0, dims=2)
    assert x.std() == pytest.approx(2.0, rel=0.05)
    r1 = np.mean(x[1:] * x[:-1]) / np.mean(x * x)
    assert r1 == pytest.approx(np.exp(-0.1 / 5.0), abs=0.003)
    assert abs(x[0]).max() < 10  # starts stationary, not at a huge transient
    # random walk: variance K^2 T after T seconds, across many walks
    k = 0.3
    w = random_walk(rng, np.full(400, 0.05), k, dims=2000)
    assert w[-1].var() == pytest.approx(k**2 * 20.0, rel=0.1)
    assert np.all(w[0] == 0)


def test_white_noise_density_convention():
    """1-s averages of white noise sampled at f have standard deviation N (tau = 1 s)."""
    p = replace(SimParams(), gyro_bias_instability=0.0, gyro_rate_random_walk=0.0,
                acc_bias_instability=0.0, acc_random_walk=0.0, stamp_jitter_s=0.0,
                quantize=False)
    run = simulate("stationary", duration_s=400.0, rate_hz=100.0, params=p, seed=6)
    tr, imu = run.truth, run.recording.imu
    g = (imu.gyro_b - tr.gyro_true_b - tr.gyro_bias_b)[:40000].reshape(400, 100, 3).mean(1)
    a = (imu.acc_b - tr.acc_true_b - tr.acc_bias_b)[:40000].reshape(400, 100, 3).mean(1)
    assert np.allclose(g.std(axis=0), p.gyro_noise_density, rtol=0.15)
    assert np.allclose(a.std(axis=0), p.acc_noise_density, rtol=0.15)


@pytest.mark.parametrize("kw, match", [
    (dict(gyro_noise_density=-1.0), "cannot be negative"),
    (dict(gps_dropout_prob=1.0), r"\[0, 1\)"),
    (dict(soft_iron=np.zeros((3, 3))), "invertible"),
    (dict(lever_arm_x_m=float("nan")), "finite"),
])
def test_bad_settings_are_user_errors(kw, match):
    from imunav.errors import ImunavError

    with pytest.raises(ImunavError, match=match):
        replace(SimParams(), **kw)
    replace(SimParams(), lever_arm_x_m=-0.5)  # an IMU behind the axle is fine


def test_unit_attitude_mistakes_acceleration_for_tilt():
    c = 0.1
    p = replace(SimParams(), ypr_yaw_error_sigma_rad=0.0, ypr_tilt_error_sigma_rad=0.0,
                ypr_white_rad=0.0, ypr_yaw_heading_error_rad=0.0, ypr_accel_coupling=c,
                ypr_accel_time_s=0.5, quantize=False, road_roughness_mps2=0.0)
    run = simulate("driving", duration_s=120.0, params=p, rate_hz=50.0)
    tr, imu = run.truth, run.recording.imu
    err_p = imu.ypr[:, 1] - tr.pitch_rad
    err_r = imu.ypr[:, 2] - tr.roll_rad
    # the kinematic acceleration along x / y (from the truth, differentiated)
    a_x = np.gradient(tr.speed_mps, tr.t_s)  # forward acceleration of the car
    a_y = tr.speed_mps * tr.yaw_rate_radps  # centripetal, to the right in a right turn
    assert np.corrcoef(err_p, a_x)[0, 1] > 0.9
    assert np.corrcoef(err_r, -a_y)[0, 1] > 0.9
    slope = np.polyfit(a_x / tr.gravity_mps2, err_p, 1)[0]
    assert slope == pytest.approx(c, rel=0.2)
    # nothing of it at rest
    still = tr.speed_mps == 0
    assert np.abs(err_p[still][:50]).max() < 1e-6


def test_gps_static_hold_while_standing():
    run = simulate("driving", duration_s=120.0, seed=4)
    gps, tr = run.recording.gps, run.truth
    speed = np.interp(gps.stamp_s, tr.stamp_s, tr.speed_mps)
    same = (np.diff(gps.lat_deg) == 0) & (np.diff(gps.lon_deg) == 0)
    standing = (speed[1:] < 0.05) & (speed[:-1] < 0.05)
    assert standing.sum() > 5 and np.all(same[standing])
    moving = (speed[1:] > 2.0) & (speed[:-1] > 2.0)
    assert not np.any(same[moving])
    off = simulate("driving", duration_s=120.0, seed=4,
                   params=replace(SimParams(), gps_static_hold_mps=0.0)).recording.gps
    same_off = (np.diff(off.lat_deg) == 0) & (np.diff(off.lon_deg) == 0)
    assert same_off[standing].mean() < 0.5  # (only the 0.0001' rounding repeats some)


def test_bag_receive_times_trail_the_header_stamps():
    imu = simulate("circles", duration_s=30.0).recording.imu
    lag = (imu.receive_stamp_ns - imu.header_stamp_ns) * 1e-9
    assert np.all(lag >= 0) and np.all(np.diff(imu.receive_stamp_ns) > 0)
    assert np.mean(lag) == pytest.approx(0.0006, rel=0.3)
    np.testing.assert_allclose(imu.stamp_s, imu.header_stamp_ns * 1e-9, rtol=0, atol=1e-6)


def test_own_scenario_from_the_builder():
    import math

    prof = ProfileBuilder().hold(5).straight(100, 10).turn(math.pi / 2, 5).stop(3).build()
    run = simulate(Scenario(name="mine", profile=prof), rate_hz=20.0,
                   params=replace(SimParams(), stamp_jitter_s=0.0))
    tr = run.truth
    assert tr.scenario == "mine" and tr.speed_mps[-1] == 0.0
    # heading turned right by exactly 90 degrees, starting north
    assert np.degrees(tr.vehicle_yaw_rad[-1]) == pytest.approx(90.0, abs=1e-6)
    # the straight covers 100 m, then braking 10 -> 5 m/s at 1.5 m/s^2 peak takes
    # 1.875 * 5 / 1.5 s at 7.5 m/s on average: the turn starts 146.9 m from the start
    first = np.flatnonzero(np.abs(tr.yaw_rate_radps) > 0)[0]
    assert tr.distance_m[first] == pytest.approx(100.0 + 7.5 * 1.875 * 5 / 1.5, abs=0.3)
    # the turn itself: 90 degrees at 0.5 rad/s (5 m/s on 10 m) with 1 s ramps at 5 m/s
    last = np.flatnonzero(np.abs(tr.yaw_rate_radps) > 0)[-1]
    assert tr.distance_m[last] - tr.distance_m[first] == pytest.approx(
        5.0 * (math.pi / 2 / 0.5 + 1.0), abs=0.6)
