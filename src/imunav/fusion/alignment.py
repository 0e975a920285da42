"""Initial alignment without a magnetometer: roll and pitch from gravity at the first
stop, yaw from the first motion against the GPS velocity.

The yaw step is the in-motion (velocity-matching) alignment: navigate from the start with
the levelled attitude and yaw 0 (frame ``n'``); since gravity is vertical, the change of
the horizontal velocity in ``n'`` is the true change rotated by minus the initial yaw:
``dv_n = R_z(psi) dv_n'``. The yaw that best rotates the inertial velocity changes onto the
GPS velocity changes over the first minute of driving is the closed-form 2-D Wahba
solution ``psi = atan2(sum(b_N a_E - b_E a_N), sum(b . a))``. Gyro drift over that minute
(VN-100: < 0.5 deg) bounds its error; the filter then refines it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._arrays import kernel_array
from ..errors import InsufficientDataError
from .strapdown import EarthModel, _strapdown_kernel, euler_to_mat, mat_to_quat

__all__ = ["Alignment", "static_tilt", "align"]


@dataclass(frozen=True)
class Alignment:
    """The initial attitude and gyro bias, and how they were found."""

    q0_nb: np.ndarray
    """(4,) attitude quaternion at the first sample, body -> NED."""
    yaw_rad: float
    """Initial yaw of the IMU body x axis, clockwise from true north, rad."""
    pitch_rad: float
    """Initial pitch of the body, rad."""
    roll_rad: float
    """Initial roll of the body, rad."""
    gyro_bias_b: np.ndarray
    """(3,) gyro bias from the first stop (zeros without one), rad/s."""
    static_s: float
    """Length of the stop the tilt came from, s (0: the start was moving)."""
    fixes_used: int
    """GPS fixes in the yaw solution."""
    yaw_residual_mps: float
    """RMS residual of the velocity match, m/s."""


def static_tilt(acc_b: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) in radians from the mean specific force at rest (FRD: f = C_bn (0, 0,
    -g)); an upside-down unit gives roll ~ pi."""
    f = np.nanmean(np.asarray(acc_b, float).reshape(-1, 3), axis=0)
    roll = math.atan2(-f[1], -f[2])
    pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
    return roll, pitch


def align(
    t_s: np.ndarray,
    gyro_b: np.ndarray,
    acc_b: np.ndarray,
    still: np.ndarray,
    fix_t_s: np.ndarray,
    fix_vel_ne: np.ndarray,
    earth: EarthModel,
    *,
    window_s: float = 60.0,
    min_dv_mps: float = 2.0,
) -> Alignment:
    """Align at the first sample. ``still`` (N,) the stop mask; ``fix_t_s`` (M,) fix times
    of validity on the IMU clock; ``fix_vel_ne`` (M, 2) GPS velocity north/east (NaN where
    unknown). Uses the GPS from the first fix to ``window_s`` after the car first moves
    faster than 3 m/s."""
    t = np.asarray(t_s, float)
    n = t.shape[0]
    # --- tilt from the first stop (or the first second)
    n_still = int(np.argmin(still)) if not still.all() else n
    if n_still >= 5:
        seg = slice(0, n_still)
        static_s = float(t[n_still - 1] - t[0])
    else:
        seg = slice(0, max(5, int(np.searchsorted(t, t[0] + 1.0))))
        static_s = 0.0
    roll, pitch = static_tilt(acc_b[seg])
    bg = np.nanmean(gyro_b[seg], axis=0) if static_s > 0 else np.zeros(3)
    # --- yaw from the first motion
    vt = np.asarray(fix_t_s, float)
    vel = np.asarray(fix_vel_ne, float)
    ok = np.isfinite(vel).all(axis=1) & (vt >= t[0]) & (vt <= t[-1])
    speed = np.hypot(vel[:, 0], vel[:, 1])
    moving = np.flatnonzero(ok & (speed > 3.0))
    if moving.size == 0:
        raise InsufficientDataError(
            "alignment: the GPS never shows the car moving faster than 3 m/s; the "
            "filter needs some driving to find the heading (or give a drive with GPS)")
    t_end = vt[moving[0]] + window_s
    use = np.flatnonzero(ok & (vt <= t_end))
    i_end = min(n, int(np.searchsorted(t, t_end)) + 2)
    q_level = mat_to_quat(euler_to_mat(0.0, pitch, roll))
    arr = earth.array.copy()
    arr[1:4] = 0.0  # Earth rate left out of the one-minute coarse solution
    pos = np.empty((i_end, 3))
    vn = np.empty((i_end, 3))
    qq = np.empty((i_end, 4))
    _strapdown_kernel(kernel_array(t[:i_end]), kernel_array(gyro_b[:i_end]),
                      kernel_array(acc_b[:i_end]), np.zeros(3), np.zeros(3), q_level, bg,
                      np.zeros(3), arr, 0, i_end, pos, vn, qq)
    b_n = np.interp(vt[use], t[:i_end], vn[:, 0])
    b_e = np.interp(vt[use], t[:i_end], vn[:, 1])
    a = vel[use] - vel[use[0]]
    b = np.stack([b_n - b_n[0], b_e - b_e[0]], axis=1)
    big = np.hypot(a[:, 0], a[:, 1]) > min_dv_mps
    if big.sum() < 3:
        raise InsufficientDataError(
            "alignment: fewer than 3 GPS fixes with a velocity change above "
            f"{min_dv_mps:g} m/s in the first {window_s:g} s of driving")
    a, b = a[big], b[big]
    psi = math.atan2(float(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0])),
                     float(np.sum(b[:, 0] * a[:, 0] + b[:, 1] * a[:, 1])))
    c, s = math.cos(psi), math.sin(psi)
    rb = np.stack([c * b[:, 0] - s * b[:, 1], s * b[:, 0] + c * b[:, 1]], axis=1)
    resid = float(np.sqrt(np.mean(np.sum((a - rb) ** 2, axis=1))))
    c_nb = euler_to_mat(psi, pitch, roll)
    if static_s > 0:
        w = earth.array[1:4]
        bg = bg - c_nb.T @ w
    return Alignment(q0_nb=mat_to_quat(c_nb), yaw_rad=float(psi), pitch_rad=float(pitch),
                     roll_rad=float(roll), gyro_bias_b=bg, static_s=static_s,
                     fixes_used=int(a.shape[0]), yaw_residual_mps=resid)
