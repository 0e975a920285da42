"""Independent oracles of the fusion's pieces: the mechanisation against noise-free
simulation, the measurement Jacobians and the transition matrix against finite
differences of the nonlinear functions, the static alignment, and the car constraints
and stop updates on cases with known answers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from imunav.fusion import earth_model, static_tilt, strapdown
from imunav.fusion.ekf import (
    AIDING_NONE,
    N_PIECES,
    N_PIECES_SCALE,
    PRM,
    build_transition,
    filter_run,
    mount_matrix,
)
from imunav.fusion.measurements import (
    gps_position,
    gps_velocity,
    magnetic_heading,
    nonholonomic,
    scalar_update,
    zero_rotation,
    zero_velocity,
)
from imunav.fusion.states import E_ATT, E_BG, E_VEL, NX, state_layout
from imunav.fusion.strapdown import euler_to_mat, mat_to_quat, quat_to_mat
from imunav.geo import latlon_to_local_ned
from imunav.sim import SimParams, simulate

QUIET = dict(gyro_noise_density=0.0, gyro_bias_instability=0.0, gyro_rate_random_walk=0.0,
             gyro_turn_on_bias_sigma=0.0, gyro_scale_sigma=0.0, gyro_vibration_rms=0.0,
             acc_noise_density=0.0, acc_bias_instability=0.0, acc_random_walk=0.0,
             acc_turn_on_bias_sigma=0.0, acc_scale_sigma=0.0, acc_vibration_rms=0.0,
             quantize=False, road_roughness_mps2=0.0, stamp_jitter_s=0.0)


def _truth_state(run, i):
    tr, p = run.truth, run.params
    pos = latlon_to_local_ned(tr.lat_deg, tr.lon_deg, tr.alt_m,
                              (p.start_lat_deg, p.start_lon_deg, p.start_alt_m))
    vel = np.stack([tr.vel_enu_mps[:, 1], tr.vel_enu_mps[:, 0], -tr.vel_enu_mps[:, 2]], 1)
    q0 = mat_to_quat(euler_to_mat(tr.yaw_rad[i], tr.pitch_rad[i], tr.roll_rad[i]))
    return pos, vel, q0


@pytest.mark.parametrize("scenario,start_s,continuity,limit_mm", [
    ("stationary", 0.0, 2, 1.0),   # Earth rate in the gyro, gravity, nothing else
    ("driving", 0.0, 2, 1.0),      # stop, pull away, straight
    # minutes of turns, on knot curves smooth enough to be sampled (SimParams.
    # knot_continuity: with the default smootherstep the pitch rate of the suspension has
    # a kink at every knot, which costs any mechanisation of 40 Hz samples 1-2 mm): the
    # fourth-order mechanisation drifts 0.02-0.03 mm, the second-order one before it
    # (trapezoid with end corrections, linear coning) 1.8-2.2 mm
    ("driving", 60.0, 4, 0.1),
    ("driving", 100.0, 4, 0.1),
    ("driving", 130.0, 4, 0.1),
])
def test_mechanisation_against_noise_free_simulation(scenario, start_s, continuity, limit_mm):
    params = replace(SimParams(), **QUIET, knot_continuity=continuity)
    run = simulate(scenario, seed=1, duration_s=200.0 if scenario == "driving" else 70.0,
                   params=params)
    imu = run.recording.imu
    rate = 40.0
    i0 = int(start_s * rate)
    i1 = i0 + int(60 * rate) + 1
    pos, vel, q0 = _truth_state(run, i0)
    t = imu.stamp_s - imu.stamp_s[0]
    p_out, v_out, _ = strapdown(t[i0:i1], imu.gyro_b[i0:i1], imu.acc_b[i0:i1],
                                pos0_n_m=pos[i0], vel0_n_mps=vel[i0], q0_nb=q0,
                                earth=earth_model(params.start_lat_deg, params.start_alt_m))
    drift_mm = 1e3 * np.linalg.norm(p_out[-1] - pos[i1 - 1])
    assert drift_mm < limit_mm, drift_mm


@pytest.mark.parametrize("scale", [False, True])
def test_filter_mechanisation_against_noise_free_simulation(scale):
    """The filter's own free-inertial mechanisation (``filter_run`` without aiding, its
    epochs every 0.5 s) over a minute of turns, with biases (and scale factors) put into
    the IMU and given in the state: the same 0.1 mm as :func:`strapdown`, so the biases
    and ``1 / (1 + s)`` reach the Gauss-point rates and the force rates (a scale factor
    of 1e-3 left out of them drifts metres)."""
    params = replace(SimParams(), **QUIET, knot_continuity=4)
    run = simulate("driving", seed=1, duration_s=200.0, params=params)
    imu = run.recording.imu
    t = np.ascontiguousarray(imu.stamp_s - imu.stamp_s[0])
    bg, ba = np.array([2e-4, -1e-4, 3e-4]), np.array([0.02, -0.01, 0.03])
    sg = np.array([1e-3, -2e-3, 3e-3]) if scale else np.zeros(3)
    sa = np.array([-2e-3, 1e-3, 2e-3]) if scale else np.zeros(3)
    gyro = np.ascontiguousarray(imu.gyro_b * (1 + sg) + bg)
    acc = np.ascontiguousarray(imu.acc_b * (1 + sa) + ba)
    lay = state_layout(False, False, scale)
    n = lay.n
    em = earth_model(params.start_lat_deg, params.start_alt_m)
    i0 = 100 * 40
    ep_idx = (i0 + 20 * np.arange(121)).astype(np.int64)
    e = ep_idx.shape[0]
    pos, vel, q0 = _truth_state(run, i0)
    x0 = np.zeros(NX)
    x0[0:3], x0[3:6], x0[6:10], x0[10:13], x0[13:16] = pos[i0], vel[i0], q0, bg, ba
    x0[23:26], x0[26:29] = sg, sa
    prm = np.zeros(len(PRM))
    prm[PRM["gb_tau"]] = 1000.0
    prm[PRM["i_scale"]] = lay.scale
    nav = np.zeros((t.shape[0], 10))
    filter_run(t, gyro, acc, ep_idx, np.full(e, -1, np.int64), np.zeros(e, bool),
               np.zeros(1), np.zeros((1, 3)), np.ones(1), np.ones(1), np.zeros((1, 2)),
               np.zeros(1, bool), em.array, prm, n, -1, -1, np.eye(3), x0, np.eye(n), 0,
               e - 1, AIDING_NONE, True, nav, np.zeros((e, NX)), np.zeros((e, n, n)),
               np.zeros((e, N_PIECES_SCALE if scale else N_PIECES)), np.zeros((e, n)),
               np.zeros(1, np.int8), np.zeros(1), np.full((e, 3), np.nan), np.zeros(e))
    i1 = ep_idx[-1]
    drift_mm = 1e3 * np.linalg.norm(nav[i1, 0:3] - pos[i1])
    assert drift_mm < 0.1, drift_mm


def test_mechanisation_across_a_dropout_keeps_to_the_chord():
    """A 1 s dropout in a noisy gyro at rest: the step across it is integrated with the
    second-order rules (the samples on both sides are 25 ms apart, the gap 1 s: a cubic
    through them turns the noise into a slope, 0.6-7.4 mrad over the gap for seeds 1-3;
    the chord 0.3-0.9 mrad, the Earth rate 0.09 mrad)."""
    quiet = {k: v for k, v in QUIET.items() if k != "gyro_noise_density"}
    params = replace(SimParams(), **quiet)
    em = earth_model(params.start_lat_deg, params.start_alt_m)
    worst = 0.0
    for seed in (1, 2, 3):
        run = simulate("stationary", seed=seed, duration_s=30.0, params=params)
        imu = run.recording.imu
        keep = np.ones(len(imu), bool)
        keep[400:440] = False
        t = (imu.stamp_s - imu.stamp_s[0])[keep][396:404]
        pos, vel, q0 = _truth_state(run, 0)
        _, _, q = strapdown(t, imu.gyro_b[keep][396:404], imu.acc_b[keep][396:404],
                            pos0_n_m=pos[0], vel0_n_mps=vel[0], q0_nb=q0, earth=em)
        c = quat_to_mat(q[-1]) @ quat_to_mat(q[0]).T
        worst = max(worst, float(np.arccos(np.clip((np.trace(c) - 1) / 2, -1, 1))))
    assert worst < 1.5e-3, worst


def _weave(t):
    """An analytic drive with exact derivatives: a 40 s circle of 60 m radius with a 4 m,
    7 s weave and 1.5 m hills, yaw along the track, roll and pitch oscillating (3 s, 5 s:
    the body rate changes direction, which is what coning terms are about). Returns
    pos, vel, acc (NED, m, m/s, m/s^2), C_nb (N, 3, 3) and the body rate relative to NED
    (rad/s)."""
    r, w, a, wa, hh, wh = 60.0, 2 * np.pi / 40.0, 4.0, 2 * np.pi / 7.0, 1.5, 2 * np.pi / 23.0
    s, c, sa, ca = np.sin(w * t), np.cos(w * t), np.sin(wa * t), np.cos(wa * t)
    pos = np.stack([r * s + a * sa, r * (1 - c) + 0.3 * a * (1 - ca), hh * np.sin(wh * t)], 1)
    vel = np.stack([r * w * c + a * wa * ca, r * w * s + 0.3 * a * wa * sa,
                    hh * wh * np.cos(wh * t)], 1)
    acc = np.stack([-r * w * w * s - a * wa * wa * sa, r * w * w * c + 0.3 * a * wa * wa * ca,
                    -hh * wh * wh * np.sin(wh * t)], 1)
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    yaw_d = ((vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0])
             / (vel[:, 0] ** 2 + vel[:, 1] ** 2))
    roll, roll_d = 0.05 * np.sin(2 * np.pi * t / 3), 0.05 * 2 * np.pi / 3 * np.cos(2 * np.pi * t / 3)
    ph = 2 * np.pi * t / 5 + 0.4
    pitch, pitch_d = 0.03 * np.sin(ph), 0.03 * 2 * np.pi / 5 * np.cos(ph)
    c_nb = np.stack([euler_to_mat(y, p, r_) for y, p, r_ in zip(yaw, pitch, roll, strict=True)])
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    w_nb_b = np.stack([roll_d - yaw_d * sp, pitch_d * cr + yaw_d * sr * cp,
                       -pitch_d * sr + yaw_d * cr * cp], 1)  # ZYX Euler rates -> body
    return pos, vel, acc, c_nb, w_nb_b


def test_mechanisation_against_analytic_weave():
    """A minute of hard turns, weaving, hills and rolling at 40 Hz, the IMU synthesised
    exactly from the navigation equations (Earth rate, transport rate, Coriolis, gravity
    of the origin): the gyro reads ``w_nb_b + C_bn (w_ie + w_en)`` and the accelerometer
    ``C_bn (a - g + (2 w_ie + w_en) x v)``. The mechanisation drifts 0.03 mm (fourth
    order: 0.001 mm at 80 Hz); the plain trapezoid, a missing coning term or a first step
    without its end correction drift 10-100 mm."""
    em = earth_model(42.34, 10.0)
    e = em.array
    t = np.arange(2401) / 40.0
    pos, vel, acc, c_nb, w_nb_b = _weave(t)
    w_en = np.stack([vel[:, 1] / e[5], -vel[:, 0] / e[4], -vel[:, 1] * e[6] / e[5]], 1)
    c_bn = np.swapaxes(c_nb, 1, 2)
    gyro = w_nb_b + np.einsum("nij,nj->ni", c_bn, e[None, 1:4] + w_en)
    f_n = acc - [0.0, 0.0, e[0]] + np.cross(2 * e[None, 1:4] + w_en, vel)
    p_out, v_out, q_out = strapdown(t, gyro, np.einsum("nij,nj->ni", c_bn, f_n),
                                    pos0_n_m=pos[0], vel0_n_mps=vel[0],
                                    q0_nb=mat_to_quat(c_nb[0]), earth=em)
    drift_mm = 1e3 * np.abs(p_out - pos).max()
    assert drift_mm < 0.1, drift_mm
    att = np.einsum("nij,nkj->nik", quat_to_mat(q_out), c_nb)  # C_hat C^T = I + [phi x]
    assert np.abs(att[:, 2, 1]).max() < 1e-7 and np.abs(att[:, 1, 0]).max() < 1e-7


def test_earth_rate_matters():
    """Without the Earth rate in the mechanisation the same minute drifts by metres: the
    rate is of the order of the VN-100's gyro bias."""
    params = replace(SimParams(), **QUIET)
    run = simulate("stationary", seed=1, duration_s=70.0, params=params)
    imu = run.recording.imu
    pos, vel, q0 = _truth_state(run, 0)
    em = earth_model(params.start_lat_deg, params.start_alt_m)
    t = imu.stamp_s - imu.stamp_s[0]
    n = 2401
    p_ok, _, _ = strapdown(t[:n], imu.gyro_b[:n], imu.acc_b[:n], pos0_n_m=pos[0],
                           vel0_n_mps=vel[0], q0_nb=q0, earth=em)
    bias = -quat_to_mat(q0).T @ np.array([*em.array[1:4]])
    p_no, _, _ = strapdown(t[:n], imu.gyro_b[:n] + bias, imu.acc_b[:n], pos0_n_m=pos[0],
                           vel0_n_mps=vel[0], q0_nb=q0, earth=replace(em, lat_deg=0.0))
    assert np.linalg.norm(p_ok[-1] - pos[n - 1]) < 1e-3
    assert np.linalg.norm(p_no[-1] - pos[n - 1]) > 0.05


# ------------------------------------------------------------------ Jacobians
def _state(rng):
    x = np.zeros(NX)
    x[0:3] = rng.normal(0, 50, 3)
    x[3:6] = [8.0, -3.0, 0.2]
    c = euler_to_mat(0.7, 0.05, -0.04)
    x[6:10] = mat_to_quat(c)
    x[10:13] = rng.normal(0, 1e-3, 3)
    x[13:16] = rng.normal(0, 0.02, 3)
    x[16:18] = [0.8, -0.5]
    x[18:20] = [0.0, 0.0]  # the mounting's correction at its linearisation point
    x[20:23] = [-0.9, 0.1, -1.4]
    return x


def _perturb(x, j, eps, lay):
    """x (+) eps e_j in the error-state convention of imunav.fusion.states."""
    y = x.copy()
    if j < 6:
        y[j] += eps
    elif j < 9:
        r = np.zeros(3)
        r[j - 6] = eps
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_rotvec(r) * Rotation.from_quat(x[[7, 8, 9, 6]])
        xyzw = rot.as_quat()
        y[6:10] = [xyzw[3], *xyzw[:3]]
    elif j < 15:
        y[10 + (j - 9)] += eps
    elif j < 17:
        y[16 + (j - 15)] += eps
    elif lay.mount >= 0 and lay.mount <= j < lay.mount + 2:
        y[18 + (j - lay.mount)] += eps
    elif lay.lever >= 0 and lay.lever <= j < lay.lever + 3:
        y[20 + (j - lay.lever)] += eps
    elif lay.scale >= 0 and lay.scale <= j < lay.scale + 6:
        y[23 + (j - lay.scale)] += eps
    return y


def _fd(meas, x, lay, rows, eps=1e-6):
    n = lay.n
    h_fd = np.zeros((rows, n))
    for j in range(n):
        zp = meas(_perturb(x, j, eps, lay))
        zm = meas(_perturb(x, j, -eps, lay))
        h_fd[:, j] = -(zp - zm) / (2 * eps)
    return h_fd


def _eval(fun, x, lay, rows):
    n = lay.n
    h = np.zeros((3, n))
    z = np.zeros(3)
    r = np.zeros(3)
    fun(x, h, z, r)
    return h[:rows].copy(), z[:rows].copy()


def test_jacobians_against_finite_differences():
    rng = np.random.default_rng(5)
    lay = state_layout(True, True)
    x = _state(rng)
    fix = x[0:3] + rng.normal(0, 2, 3)
    c_vb0 = euler_to_mat(0.03, 0.01, np.pi)  # upside down, turned 1.7 deg

    def gps_pos(x, h, z, r):
        gps_position(x[0:3], x[3:6], quat_to_mat(x[6:10]), x[16:18], x[20:23], 0.3, fix,
                     1.0, 2.0, lay.lever, h, z, r)

    def nhc(x, h, z, r):
        c_vb = mount_matrix(c_vb0, x[18], x[19])
        nonholonomic(x[3:6], quat_to_mat(x[6:10]), c_vb, lay.mount, 0.1, 0.1, h, z, r)

    def zupt(x, h, z, r):
        zero_velocity(x[3:6], 0.05, h, z, r)

    w_ie = earth_model(42.3).array[1:4]
    gm = rng.normal(0, 1e-3, 3)

    def zaru(x, h, z, r):
        zero_rotation(x[10:13], quat_to_mat(x[6:10]), w_ie, gm, 1e-4, h, z, r)

    fv = np.array([7.5, -2.5])

    def gvel(x, h, z, r):
        gps_velocity(x[3:6], quat_to_mat(x[6:10]), np.zeros(3), x[20:23], fv, 0.3, h, z, r)

    # a field of Boston's dip (66 deg) as the body sees it, 1 mG off
    field_n = np.array([19.0, -5.0, 46.0]) * 1e-6
    mag_b = quat_to_mat(x[6:10]).T @ field_n + rng.normal(0, 1e-7, 3)
    decl = np.arctan2(field_n[1], field_n[0])

    def mag3d(x, h, z, r):
        magnetic_heading(quat_to_mat(x[6:10]), mag_b, decl, np.nan, 0.05, h, z, r)

    def mag2d(x, h, z, r):  # body z replaced by the virtual value of the vertical field
        magnetic_heading(quat_to_mat(x[6:10]), mag_b * [1, 1, 0], decl, field_n[2], 0.05,
                         h, z, r)

    for fun, rows, cols in ((gps_pos, 3, slice(None)), (nhc, 2, slice(None)),
                            (zupt, 3, slice(None)), (zaru, 3, slice(E_BG, E_BG + 3)),
                            (gvel, 2, slice(E_VEL, E_VEL + 3)), (mag3d, 1, slice(None)),
                            (mag2d, 1, slice(None))):
        h, _ = _eval(fun, x, lay, rows)

        def meas(y, fun=fun, rows=rows):
            return _eval(fun, y, lay, rows)[1]

        h_fd = _fd(meas, x, lay, rows)
        np.testing.assert_allclose(h[:, cols], h_fd[:, cols], atol=2e-5,
                                   err_msg=fun.__name__)
    # the closed form of the 3-D case, and a field that matches gives no innovation
    h, z = _eval(mag3d, x, lay, 1)
    m_n = quat_to_mat(x[6:10]) @ mag_b
    h2 = m_n[0] ** 2 + m_n[1] ** 2
    np.testing.assert_allclose(h[0, E_ATT:E_ATT + 3],
                               [-m_n[0] * m_n[2] / h2, -m_n[1] * m_n[2] / h2, 1.0], atol=1e-6)
    assert abs(z[0]) < 1e-2


@pytest.mark.parametrize("scale", [False, True])
def test_transition_against_finite_differences(scale):
    """Phi of one 0.5 s epoch in a turn against the nonlinear mechanisation run from
    perturbed initial states (free inertial); with the scale-factor states, their columns
    too (the nominal scale factors perturbed, the mechanisation dividing by 1 + s)."""
    run = simulate("driving", seed=2, duration_s=150.0)
    imu = run.recording.imu
    t = np.ascontiguousarray(imu.stamp_s - imu.stamp_s[0])
    gyro, acc = np.ascontiguousarray(imu.gyro_b), np.ascontiguousarray(imu.acc_b)
    lay = state_layout(False, False, scale)
    n = lay.n
    em = earth_model(42.3, 10.0)
    i0 = 120 * 40
    ep_idx = np.array([i0, i0 + 20], np.int64)
    pos, vel, q0 = _truth_state(run, i0)
    x0 = np.zeros(NX)
    x0[0:3], x0[3:6], x0[6:10] = pos[i0], vel[i0], q0
    x0[10:13] = [2e-4, -1e-4, 3e-4]
    x0[13:16] = [0.02, -0.01, 0.03]
    prm = np.zeros(len(PRM))
    prm[PRM["gb_tau"]] = 1000.0
    prm[PRM["i_scale"]] = lay.scale

    def run_from(x):
        e = ep_idx.shape[0]
        ep_m = np.zeros((e, N_PIECES_SCALE if scale else N_PIECES))
        nav = np.zeros((t.shape[0], 10))
        xe, _ = filter_run(t, gyro, acc, ep_idx, np.full(2, -1, np.int64), np.zeros(2, bool),
                           np.zeros(1), np.zeros((1, 3)), np.ones(1), np.ones(1),
                           np.zeros((1, 2)), np.zeros(1, bool), em.array, prm, n, -1, -1,
                           np.eye(3), x, np.eye(n), 0, 1, AIDING_NONE, True, nav,
                           np.zeros((e, NX)), np.zeros((e, n, n)), ep_m, np.zeros((e, n)),
                           np.zeros(1, np.int8), np.zeros(1), np.full((e, 3), np.nan),
                           np.zeros(e))
        return xe, ep_m[1]

    x_end, pieces = run_from(x0)
    phi = np.empty((n, n))
    qd = np.empty((n, n))
    build_transition(pieces, prm, n, -1, -1, phi, qd)
    c_end = quat_to_mat(x_end[6:10])
    cols = list(range(15)) + (list(range(lay.scale, lay.scale + 6)) if scale else [])
    for j in cols:
        eps = 1e-3 if j < 6 else (1e-4 if j < 12 else 1e-3)
        xp = run_from(_perturb(x0, j, eps, lay))[0]
        d = np.zeros(15)
        d[0:6] = xp[0:6] - x_end[0:6]
        dc = quat_to_mat(xp[6:10]) @ c_end.T  # (I + [phi x])
        d[6:9] = [dc[2, 1], dc[0, 2], dc[1, 0]]
        d[9:15] = xp[10:16] - x_end[10:16]
        # Phi from sums over the epoch's samples (time-ordered for the attitude and bias
        # blocks): the neglected products of small terms stay within a few percent
        np.testing.assert_allclose(d / eps, phi[:15, j], rtol=0.03,
                                   atol=1.5e-2 if j < 9 else (2e-2 if j < 15 else 2e-3),
                                   err_msg=f"column {j}")
        if scale and j in (lay.scale + 2, lay.scale + 3, lay.scale + 5):
            # gyro z (the epoch turns), accelerometer x and z: blocks far from empty
            assert np.abs(phi[6:9, j] if j < lay.scale + 3 else phi[3:6, j]).max() > 0.01


# ------------------------------------------------------------------ alignment, updates
@pytest.mark.parametrize("roll_deg,pitch_deg", [(0.0, 0.0), (3.0, -2.0), (180.0, 0.0),
                                                (-170.0, 10.0)])
def test_static_tilt_analytic(roll_deg, pitch_deg):
    c_nb = euler_to_mat(0.4, np.radians(pitch_deg), np.radians(roll_deg))
    f = np.tile(c_nb.T @ np.array([0.0, 0.0, -9.80]), (50, 1))
    roll, pitch = static_tilt(f)
    assert np.degrees(roll) == pytest.approx(roll_deg, abs=1e-9)
    assert np.degrees(pitch) == pytest.approx(pitch_deg, abs=1e-9)


def test_static_alignment_on_simulation_upside_down():
    p = replace(SimParams(), mount_roll_rad=np.pi, mount_yaw_rad=0.0)
    run = simulate("stationary", seed=3, duration_s=30.0, params=p)
    roll, pitch = static_tilt(run.recording.imu.acc_b)
    assert abs(abs(np.degrees(roll)) - 180.0) < 0.3
    assert abs(np.degrees(pitch)) < 0.3


def test_nonholonomic_update_known_case():
    """A car heading north at 10 m/s whose filter velocity slides 0.5 m/s east: with a
    tight constraint the east and down velocity go to zero, north is untouched, and the
    heading turns toward the velocity (the yaw error is what a sideways velocity means)."""
    n = state_layout(False, False).n
    p_mat = np.zeros((n, n))
    p_mat[E_VEL:E_VEL + 3, E_VEL:E_VEL + 3] = np.eye(3) * 1.0
    vel = np.array([10.0, 0.5, 0.2])
    h = np.zeros((3, n))
    z = np.zeros(3)
    r = np.zeros(3)
    rows = nonholonomic(vel, np.eye(3), np.eye(3), -1, 1e-3, 1e-3, h, z, r)
    dx = np.zeros(n)
    ph = np.zeros(n)
    for k in range(rows):
        scalar_update(p_mat, dx, h[k], z[k], r[k], ph)
    np.testing.assert_allclose(vel[1:] + dx[E_VEL + 1:E_VEL + 3], 0.0, atol=1e-5)
    assert dx[E_VEL] == pytest.approx(0.0, abs=1e-12)
    # with only the attitude uncertain the same constraint rotates the car onto the
    # velocity instead: yaw += atan(0.5 / 10)
    p2 = np.zeros((n, n))
    p2[E_ATT + 2, E_ATT + 2] = 0.1
    dx = np.zeros(n)
    scalar_update(p2, dx, h[0], z[0], r[0], ph)
    assert dx[E_ATT + 2] == pytest.approx(0.5 / 10.0, rel=1e-3)


def test_zero_velocity_update_known_case():
    """At a stop the velocity error is seen; a position correlated with it (P_pv / P_vv =
    5 s) moves by 5 s times the velocity correction."""
    n = state_layout(False, False).n
    p_mat = np.eye(n) * 1e-6
    for i in range(3):
        p_mat[E_VEL + i, E_VEL + i] = 0.04
        p_mat[i, i] = 1.0 + 25 * 0.04
        p_mat[i, E_VEL + i] = p_mat[E_VEL + i, i] = 5.0 * 0.04
    vel = np.array([0.3, -0.2, 0.05])
    h = np.zeros((3, n))
    z = np.zeros(3)
    r = np.zeros(3)
    rows = zero_velocity(vel, 1e-4, h, z, r)
    dx = np.zeros(n)
    ph = np.zeros(n)
    for k in range(rows):
        scalar_update(p_mat, dx, h[k], z[k], r[k], ph)
    np.testing.assert_allclose(dx[E_VEL:E_VEL + 3], -vel, rtol=1e-5)
    np.testing.assert_allclose(dx[0:3], -5.0 * vel, rtol=1e-4)
    assert p_mat[E_VEL, E_VEL] < 1e-7
