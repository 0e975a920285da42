"""Sensor models: accelerometer, gyroscope, magnetometer, the unit's own attitude, GPS.

Pure functions of the true motion (:class:`~imunav.sim.vehicle.Kinematics`), the settings
(:class:`~imunav.sim.params.SimParams`) and a seeded ``numpy.random.Generator``. Body frame
FRD, navigation frame NED, SI units (tesla, rad/s, m/s^2).

* accelerometer: specific force ``f_b = mat_bn (a_n - g_n)`` (at rest and level
  (0, 0, -g)), times ``1 + scale error``, plus bias (turn-on constant + Gauss-Markov
  in-run + random walk), white noise (datasheet density) and engine vibration;
* gyroscope: body rate + Earth rate + transport rate, same error structure (and the
  accelerometer then feels the Coriolis term ``(2 w_ie + w_en) x v_n``, up to 2e-3 m/s^2);
* magnetometer: the WMM field rotated into the body (plus optional route disturbances),
  ``S m + h``, plus white noise;
* the unit's own yaw/pitch/roll: the truth (yaw from magnetic north) plus slowly varying
  errors and white noise;
* GPS: antenna position plus white and Gauss-Markov errors, 1 Hz on whole UTC seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..filters import lfilter1
from ..fusion.earth import (
    EARTH_RATE_RADPS,
    earth_rate_ned,
    normal_gravity,
    transport_rate_ned,
)
from .params import SimParams
from .vehicle import Kinematics

__all__ = [
    "EARTH_RATE_RADPS",
    "normal_gravity",
    "earth_rate_ned",
    "transport_rate_ned",
    "gauss_markov",
    "random_walk",
    "mat_to_euler_zyx",
    "ImuTruth",
    "ImuSamples",
    "imu_truth",
    "imu_samples",
    "GpsSamples",
    "gps_samples",
]

def gauss_markov(
    rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float, dims: int = 3
) -> np.ndarray:
    """(n, dims) first-order Gauss-Markov process, stationary from the first sample.

    ``x[k] = phi x[k-1] + sigma sqrt(1 - phi^2) w[k]`` with ``phi = exp(-dt / tau)``.
    """
    if n == 0:
        return np.zeros((0, dims))
    if sigma <= 0.0:
        return np.zeros((n, dims))
    phi = float(np.exp(-dt / tau)) if tau > 0 else 0.0
    w = rng.standard_normal((n, dims))
    w[0] *= sigma  # stationary start
    w[1:] *= sigma * np.sqrt(1.0 - phi * phi)
    return lfilter1(w, 1.0, -phi)  # scipy.signal.lfilter([1], [1, -phi], w, axis=0)


def random_walk(rng: np.random.Generator, dt: np.ndarray, density: float, dims: int = 3) -> np.ndarray:
    """(n, dims) random walk starting at 0 with increments ``density sqrt(dt)`` (n = len(dt)+1)."""
    n = dt.shape[0] + 1
    out = np.zeros((n, dims))
    if density > 0.0 and n > 1:
        steps = rng.standard_normal((n - 1, dims)) * (density * np.sqrt(dt))[:, None]
        out[1:] = np.cumsum(steps, axis=0)
    return out


def mat_to_euler_zyx(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(yaw, pitch, roll) in radians of (N, 3, 3) ``mat_nb`` (ZYX, NED/FRD)."""
    yaw = np.arctan2(mat[:, 1, 0], mat[:, 0, 0])
    pitch = -np.arcsin(np.clip(mat[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(mat[:, 2, 1], mat[:, 2, 2])
    return yaw, pitch, roll


@dataclass(frozen=True, eq=False)
class ImuTruth:
    """Error-free IMU quantities at the sample times (length N)."""

    mat_nb: np.ndarray
    """(N, 3, 3) attitude of the IMU body, body -> NED (true north)."""
    acc_b: np.ndarray
    """(N, 3) true specific force, FRD, m/s^2."""
    gyro_b: np.ndarray
    """(N, 3) true angular rate relative to inertial space, FRD, rad/s."""
    mag_b: np.ndarray
    """(N, 3) undistorted field (Earth plus route disturbances) in the body, tesla."""
    mag_disturbance_n: np.ndarray
    """(N, 3) the route disturbances alone, NED, tesla (zeros when disabled)."""
    gravity_mps2: float
    """Magnitude of gravity used, m/s^2."""


def _mount_matrix(params: SimParams) -> np.ndarray:
    from .vehicle import euler_zyx_to_mat

    return euler_zyx_to_mat(
        np.array(params.mount_yaw_rad), np.array(params.mount_pitch_rad),
        np.array(params.mount_roll_rad),
    )


def _disturbance_n(
    rng: np.random.Generator, distance_m: np.ndarray, params: SimParams
) -> np.ndarray:
    """(N, 3) smooth random field along the distance travelled, NED, tesla."""
    n = distance_m.shape[0]
    if params.mag_disturbance_t <= 0.0 or n == 0:
        return np.zeros((n, 3))
    length = max(params.mag_disturbance_length_m, 1e-3)
    step = length / 4.0
    total = float(distance_m[-1] - distance_m[0])
    m = int(np.ceil(total / step)) + 9
    grid = distance_m[0] - 4 * step + step * np.arange(m)
    raw = rng.standard_normal((m, 3))
    from scipy.ndimage import gaussian_filter1d

    smooth = gaussian_filter1d(raw, sigma=4.0 / np.sqrt(2.0), axis=0, mode="wrap")
    smooth /= max(float(np.std(smooth)), 1e-12)
    field = np.stack([np.interp(distance_m, grid, smooth[:, k]) for k in range(3)], axis=1)
    return params.mag_disturbance_t * field


def imu_truth(
    kin: Kinematics,
    params: SimParams,
    field_ned_t: np.ndarray,
    disturbance_rng: np.random.Generator,
) -> ImuTruth:
    """True specific force, angular rate and field of the IMU (no sensor errors)."""
    mat_vb = _mount_matrix(params)
    mat_nb = kin.mat_nv @ mat_vb
    mat_bn = np.swapaxes(mat_nb, 1, 2)
    g = normal_gravity(params.start_lat_deg, params.start_alt_m)
    f_n = kin.acc_imu_n_mps2 - np.array([0.0, 0.0, g])
    mat_bv = mat_vb.T
    gyro_b = kin.omega_v_radps @ mat_bv.T
    if params.include_earth_rate:
        w_ie = earth_rate_ned(params.start_lat_deg)[None, :]
        w_en = transport_rate_ned(kin.vel_imu_n_mps, params.start_lat_deg, params.start_alt_m)
        gyro_b = gyro_b + np.einsum("nij,nj->ni", mat_bn, w_ie + w_en)
        # navigation equation v_n' = f_n - (2 w_ie + w_en) x v_n + g_n, solved for f_n
        f_n = f_n + np.cross(2.0 * w_ie + w_en, kin.vel_imu_n_mps)
    acc_b = np.einsum("nij,nj->ni", mat_bn, f_n)
    dist_n = _disturbance_n(disturbance_rng, kin.distance_m, params)
    field_n = np.asarray(field_ned_t, float)[None, :] + dist_n
    mag_b = np.einsum("nij,nj->ni", mat_bn, field_n)
    return ImuTruth(mat_nb=mat_nb, acc_b=acc_b, gyro_b=gyro_b, mag_b=mag_b,
                    mag_disturbance_n=dist_n, gravity_mps2=g)


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """What the VN-100 outputs, and the error terms that went into it (length N)."""

    acc_b: np.ndarray
    """(N, 3) measured specific force, m/s^2."""
    gyro_b: np.ndarray
    """(N, 3) measured angular rate, rad/s."""
    mag_b: np.ndarray
    """(N, 3) measured field, tesla."""
    ypr: np.ndarray
    """(N, 3) the unit's own yaw (from magnetic north), pitch, roll, rad; yaw wrapped."""
    acc_bias_b: np.ndarray
    """(N, 3) accelerometer bias (turn-on + in-run + random walk), m/s^2."""
    gyro_bias_b: np.ndarray
    """(N, 3) gyro bias, rad/s."""
    ypr_error: np.ndarray
    """(N, 3) error of the unit's own yaw/pitch/roll (before quantisation), rad."""
    acc_scale_b: np.ndarray
    """(3,) accelerometer scale-factor errors (``meas = (1 + s) true + ...``)."""
    gyro_scale_b: np.ndarray
    """(3,) gyro scale-factor errors."""


def _quantize(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step


def _inertial_errors(true_b, rng, rng_scale, dt, dt_nom, sq, engine_on, *, turn_on,
                     instability, corr_time_s, walk, density, vibration,
                     scale_sigma):
    """(measured (N, 3), bias (N, 3), scale (3,)) of one inertial sensor (gyro or
    accelerometer): turn-on bias + Gauss-Markov bias instability + random walk, white noise
    (with the engine's vibration when running) and a scale error, drawn in that order."""
    n = true_b.shape[0]
    bias = (
        rng.normal(0.0, turn_on, 3)[None, :]
        + gauss_markov(rng, n, dt_nom, instability, corr_time_s)
        + random_walk(rng, dt, walk)
    )
    sigma = density * sq
    if engine_on:
        sigma = float(np.hypot(sigma, vibration))
    noise = rng.standard_normal((n, 3)) * sigma
    scale = rng_scale.normal(0.0, scale_sigma, 3)
    return true_b * (1.0 + scale) + bias + noise, bias, scale


def imu_samples(
    truth: ImuTruth,
    stamp_s: np.ndarray,
    rate_hz: float,
    yaw_mag_rad: np.ndarray,
    params: SimParams,
    *,
    engine_on: bool,
    rngs: dict[str, np.random.Generator],
) -> ImuSamples:
    """Add the VN-100's errors to the true IMU quantities."""
    n = stamp_s.shape[0]
    dt_nom = 1.0 / rate_hz
    dt = np.diff(stamp_s)
    sq = np.sqrt(rate_hz)

    gyro, gyro_bias, gyro_scale = _inertial_errors(
        truth.gyro_b, rngs["gyro"], rngs["scale"], dt, dt_nom, sq, engine_on,
        turn_on=params.gyro_turn_on_bias_sigma, instability=params.gyro_bias_instability,
        corr_time_s=params.gyro_bias_corr_time_s, walk=params.gyro_rate_random_walk,
        density=params.gyro_noise_density, vibration=params.gyro_vibration_rms,
        scale_sigma=params.gyro_scale_sigma)
    acc, acc_bias, acc_scale = _inertial_errors(
        truth.acc_b, rngs["acc"], rngs["scale"], dt, dt_nom, sq, engine_on,
        turn_on=params.acc_turn_on_bias_sigma, instability=params.acc_bias_instability,
        corr_time_s=params.acc_bias_corr_time_s, walk=params.acc_random_walk,
        density=params.acc_noise_density, vibration=params.acc_vibration_rms,
        scale_sigma=params.acc_scale_sigma)

    rm = rngs["mag"]
    mag = truth.mag_b @ params.soft_iron.T + params.hard_iron_t[None, :]
    mag = mag + rm.standard_normal((n, 3)) * params.mag_noise_rms_t

    ry = rngs["ypr"]
    slow = gauss_markov(ry, n, dt_nom, 1.0, params.ypr_error_corr_time_s)
    err = slow * np.array(
        [params.ypr_yaw_error_sigma_rad, params.ypr_tilt_error_sigma_rad,
         params.ypr_tilt_error_sigma_rad]
    )
    err = err + ry.standard_normal((n, 3)) * params.ypr_white_rad
    phase = ry.uniform(0.0, 2.0 * np.pi)
    err[:, 0] += params.ypr_yaw_heading_error_rad * np.sin(yaw_mag_rad + phase)
    if params.ypr_accel_coupling > 0 and n > 1:
        # the unit's filter partly takes the car's acceleration for gravity
        g_b = np.einsum("nji,j->ni", truth.mat_nb, np.array([0.0, 0.0, truth.gravity_mps2]))
        a_b = truth.acc_b + g_b  # kinematic acceleration in the body frame
        alpha = dt_nom / (max(params.ypr_accel_time_s, 0.0) + dt_nom)
        lp = lfilter1(a_b[:, :2] / truth.gravity_mps2, alpha, alpha - 1.0)
        err[:, 1] += params.ypr_accel_coupling * lp[:, 0]
        err[:, 2] -= params.ypr_accel_coupling * lp[:, 1]
    _, pitch, roll = mat_to_euler_zyx(truth.mat_nb)
    ypr = np.stack([yaw_mag_rad, pitch, roll], axis=1) + err
    ypr[:, 0] = np.pi - np.mod(np.pi - ypr[:, 0], 2.0 * np.pi)

    if params.quantize:  # $VNYMR resolution
        ypr = _quantize(ypr, np.radians(1e-3))
        mag = _quantize(mag, 1e-8)  # 0.0001 gauss
        acc = _quantize(acc, 1e-3)
        gyro = _quantize(gyro, 1e-6)
    return ImuSamples(
        acc_b=acc, gyro_b=gyro, mag_b=mag, ypr=ypr, acc_bias_b=acc_bias,
        gyro_bias_b=gyro_bias, ypr_error=err, acc_scale_b=acc_scale, gyro_scale_b=gyro_scale,
    )


@dataclass(frozen=True, eq=False)
class GpsSamples:
    """GPS fixes (length M) and their truth."""

    stamp_s: np.ndarray
    """(M,) stamps (time of validity + latency), UNIX s."""
    valid_s: np.ndarray
    """(M,) time of validity of each fix (whole UTC seconds), UNIX s."""
    pos_n_m: np.ndarray
    """(M, 3) measured antenna position in the local NED plane, m."""
    true_pos_n_m: np.ndarray
    """(M, 3) true antenna position, local NED, m."""
    vel_n_mps: np.ndarray
    """(M, 3) measured (Doppler) velocity, NED, m/s."""
    true_vel_n_mps: np.ndarray
    """(M, 3) true antenna velocity, NED, m/s."""
    hdop: np.ndarray
    """(M,) HDOP."""
    num_sats: np.ndarray
    """(M,) int16 satellites used."""
    fix_quality: np.ndarray
    """(M,) int16 GGA fix quality."""
    jump: np.ndarray | None = None
    """(M,) bool: the fix carries a multipath jump (``SimParams.gps_jump_prob``)."""


def gps_samples(
    valid_s: np.ndarray,
    true_pos_n_m: np.ndarray,
    true_vel_n_mps: np.ndarray,
    t0_stamp_s: float,
    params: SimParams,
    rng: np.random.Generator,
) -> GpsSamples:
    """Noisy fixes at the times of validity ``valid_s``; dropouts and outages removed."""
    m = valid_s.shape[0]
    dt = 1.0 / params.gps_rate_hz
    walk = gauss_markov(rng, m, dt, params.gps_walk_sigma_m, params.gps_corr_time_s)
    white = rng.standard_normal((m, 3)) * params.gps_white_sigma_m
    err = walk + white
    err[:, 2] *= params.gps_vertical_factor
    pos = true_pos_n_m + err
    vel = true_vel_n_mps + rng.standard_normal((m, 3)) * params.gps_speed_sigma_mps
    hdop_var = gauss_markov(rng, m, dt, 0.1, 120.0, dims=1)[:, 0]
    hdop = np.maximum(0.7, params.gps_hdop + hdop_var)
    sats_var = gauss_markov(rng, m, dt, 1.0, 120.0, dims=1)[:, 0]
    sats = np.clip(np.round(params.gps_num_sats + sats_var), 4, 14).astype(np.int16)
    quality = np.full(m, params.gps_fix_quality, np.int16)
    keep = rng.random(m) >= params.gps_dropout_prob
    # stale fixes: the previous position again (forward fill of the last fresh index)
    fresh = rng.random(m) >= params.gps_repeat_prob
    if params.gps_static_hold_mps > 0 and m > 1:
        slow = np.hypot(true_vel_n_mps[:, 0], true_vel_n_mps[:, 1]) < params.gps_static_hold_mps
        fresh[1:] &= ~(slow[1:] & slow[:-1])  # the first fix of a standstill is new
    fresh[:1] = True
    src = np.maximum.accumulate(np.where(fresh, np.arange(m), 0))
    pos = pos[src]
    jump = np.zeros(m, bool)
    if params.gps_jump_prob > 0:  # drawn last: runs without jumps keep their numbers
        jump = rng.random(m) < params.gps_jump_prob
        pos = pos.copy()
        pos[jump, :2] += rng.standard_normal((int(jump.sum()), 2)) * params.gps_jump_m
    rel = valid_s - t0_stamp_s
    out = np.zeros(m, bool)
    for start, length in params.gps_outages:  # a handful of intervals
        out |= (rel >= start) & (rel < start + length)
    if params.gps_outage_mode == "drop":
        keep &= ~out
    else:
        pos = np.where(out[:, None], np.nan, pos)
        vel = np.where(out[:, None], np.nan, vel)
        quality = np.where(out, 0, quality).astype(np.int16)
        hdop = np.where(out, np.nan, hdop)
        sats = np.where(out, 0, sats).astype(np.int16)
    if params.quantize:
        hdop = np.round(hdop, 1)
    return GpsSamples(
        stamp_s=(valid_s + params.gps_latency_s)[keep],
        valid_s=valid_s[keep],
        pos_n_m=pos[keep],
        true_pos_n_m=true_pos_n_m[keep],
        vel_n_mps=vel[keep],
        true_vel_n_mps=true_vel_n_mps[keep],
        hdop=hdop[keep],
        num_sats=sats[keep],
        fix_quality=quality[keep],
        jump=jump[keep],
    )
