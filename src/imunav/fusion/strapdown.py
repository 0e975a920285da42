"""Strapdown inertial mechanisation in a local-level NED frame (compiled).

Between two IMU samples ``k`` and ``k+1`` (rates and specific forces are instantaneous
samples, bias-corrected):

* attitude: ``q_nb(k+1) = q(-zeta) * q_nb(k) * q(alpha)`` with the body rotation vector
  ``alpha = (w_k + w_k1) dt / 2 + (w_k x w_k1) dt^2 / 12`` (a linearly varying rate,
  coning term included) and the navigation-frame rotation ``zeta = (w_ie + w_en) dt``
  (Earth rate plus transport rate);
* velocity: ``v(k+1) = v(k) + (C_nb(k) f_k + C_nb(k+1) f_k1) dt / 2
  + (g_n - (2 w_ie + w_en) x v(k)) dt`` (trapezoid in the navigation frame);
* position: ``p(k+1) = p(k) + (v(k) + v(k+1)) dt / 2``, metres on the tangent plane;
* the rotation and velocity increments carry the Euler-Maclaurin end correction of the
  trapezoid (:func:`end_correction`), which makes the whole run fourth-order accurate in
  the sample period (a noise-free simulated drive at 40 Hz drifts well below 1 mm per
  minute on straights and about 2 mm in a minute of turns; the plain trapezoid drifts
  about 10 mm in a minute of turns).

Gravity and the Earth rate are those of the drive's origin (:class:`EarthModel`): over a
car drive of tens of kilometres they change by less than 1e-4 m/s^2 and 1e-8 rad/s, far
below the VN-100's biases. ``earth`` arrays are ``[g, w_ie_n, w_ie_e, w_ie_d, R_M + h,
R_N + h, tan(lat)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._arrays import kernel_array
from .._jit import F8_1D, F8_2D, I8, kernel
from ._compiled import OPTIONS, helper
from .earth import earth_rate_ned, normal_gravity, radii_of_curvature_m

__all__ = [
    "EarthModel",
    "earth_model",
    "strapdown",
    "quat_to_mat",
    "mat_to_quat",
    "euler_to_mat",
    "mat_to_euler",
    "rotated_euler",
    "rotate_to_body",
]


@dataclass(frozen=True)
class EarthModel:
    """Gravity and rotation rates at the drive's origin."""

    lat_deg: float
    """Latitude of the origin, degrees."""
    alt_m: float
    """Height of the origin, m."""
    gravity_mps2: float
    """Normal gravity magnitude there (down), m/s^2."""

    @property
    def array(self) -> np.ndarray:
        """``[g, w_ie_n, w_ie_e, w_ie_d, R_M + h, R_N + h, tan(lat)]`` for the kernels."""
        w = earth_rate_ned(self.lat_deg)
        rm, rn = radii_of_curvature_m(self.lat_deg)
        return np.array([self.gravity_mps2, w[0], w[1], w[2], rm + self.alt_m,
                         rn + self.alt_m, math.tan(math.radians(self.lat_deg))])


def earth_model(lat_deg: float, alt_m: float = 0.0) -> EarthModel:
    """The :class:`EarthModel` of an origin (NaN height counts as 0)."""
    h = float(alt_m) if np.isfinite(alt_m) else 0.0
    return EarthModel(float(lat_deg), h, normal_gravity(lat_deg, h))


# ----------------------------------------------------------------- rotations (compiled)
@helper
def _rotvec_q(r0, r1, r2):  # pragma: no cover - compiled
    """(w, x, y, z) of a rotation vector, as scalars."""
    a2 = r0 * r0 + r1 * r1 + r2 * r2
    if a2 < 1e-16:
        w = 1.0 - a2 / 8.0
        s = 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        w = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return w, r0 * s, r1 * s, r2 * s


@helper
def q_correct(q, iq, r0, r1, r2, out, io):  # pragma: no cover - compiled
    """``out[io:io+4] = q(r) * q[iq:iq+4]``, normalised with a non-negative scalar part:
    the attitude ``q_nb`` corrected by a navigation-frame rotation vector ``r`` (rad), as
    the filter's error injection and the smoother apply it (``out`` may be ``q``)."""
    aw, ax, ay, az = _rotvec_q(r0, r1, r2)
    bw, bx, by, bz = q[iq], q[iq + 1], q[iq + 2], q[iq + 3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    s = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        s = -s
    out[io], out[io + 1], out[io + 2], out[io + 3] = w * s, x * s, y * s, z * s


@helper
def q_to_dcm(q, c):  # pragma: no cover - compiled
    """Write the rotation matrix of ``q`` (body -> nav) into ``c`` (3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    c[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    c[0, 1] = 2.0 * (x * y - w * z)
    c[0, 2] = 2.0 * (x * z + w * y)
    c[1, 0] = 2.0 * (x * y + w * z)
    c[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    c[1, 2] = 2.0 * (y * z - w * x)
    c[2, 0] = 2.0 * (x * z - w * y)
    c[2, 1] = 2.0 * (y * z + w * x)
    c[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@helper
def mech_step(pos, vel, q, w0, w1, f0, f1, dw, df, dt, earth, c0, c1):  # pragma: no cover
    """One mechanisation step in place (``pos``, ``vel``, ``q``); ``w0, w1, f0, f1``: the
    bias-corrected body rates and specific forces at both ends; ``dw``, ``df`` the
    end corrections of :func:`end_correction` (rad, m/s; zeros for the plain trapezoid);
    ``c0`` holds ``C_nb(k)`` on entry, ``c1`` receives ``C_nb(k+1)``."""
    # navigation-frame rate: Earth rate + transport rate (at the start velocity)
    wen0 = vel[1] / earth[5]
    wen1 = -vel[0] / earth[4]
    wen2 = -vel[1] * earth[6] / earth[5]
    win0 = earth[1] + wen0
    win1 = earth[2] + wen1
    win2 = earth[3] + wen2
    h = 0.5 * dt
    a0 = (w0[0] + w1[0]) * h + (w0[1] * w1[2] - w0[2] * w1[1]) * dt * dt / 12.0 + dw[0]
    a1 = (w0[1] + w1[1]) * h + (w0[2] * w1[0] - w0[0] * w1[2]) * dt * dt / 12.0 + dw[1]
    a2 = (w0[2] + w1[2]) * h + (w0[0] * w1[1] - w0[1] * w1[0]) * dt * dt / 12.0 + dw[2]
    # q <- q(-zeta) * q * q(alpha), scalar arithmetic (no temporary arrays: this runs
    # once per IMU sample)
    bw, bx, by, bz = _rotvec_q(a0, a1, a2)
    w, x, y, z = q[0], q[1], q[2], q[3]
    tw = w * bw - x * bx - y * by - z * bz
    tx = w * bx + x * bw + y * bz - z * by
    ty = w * by - x * bz + y * bw + z * bx
    tz = w * bz + x * by - y * bx + z * bw
    nw, nx, ny, nz = _rotvec_q(-win0 * dt, -win1 * dt, -win2 * dt)
    w = nw * tw - nx * tx - ny * ty - nz * tz
    x = nw * tx + nx * tw + ny * tz - nz * ty
    y = nw * ty - nx * tz + ny * tw + nz * tx
    z = nw * tz + nx * ty - ny * tx + nz * tw
    s = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        s = -s
    q[0], q[1], q[2], q[3] = w * s, x * s, y * s, z * s
    q_to_dcm(q, c1)
    # Coriolis and gravity at the start velocity
    c2x = 2.0 * earth[1] + wen0
    c2y = 2.0 * earth[2] + wen1
    c2z = 2.0 * earth[3] + wen2
    cor0 = c2y * vel[2] - c2z * vel[1]
    cor1 = c2z * vel[0] - c2x * vel[2]
    cor2 = c2x * vel[1] - c2y * vel[0]
    for i in range(3):
        fn = (c0[i, 0] * f0[0] + c0[i, 1] * f0[1] + c0[i, 2] * f0[2]
              + c1[i, 0] * f1[0] + c1[i, 1] * f1[1] + c1[i, 2] * f1[2]) * h
        fn += c0[i, 0] * df[0] + c0[i, 1] * df[1] + c0[i, 2] * df[2]
        cor = cor0 if i == 0 else (cor1 if i == 1 else cor2)
        g = earth[0] if i == 2 else 0.0
        v_new = vel[i] + fn + (g - cor) * dt
        pos[i] += (vel[i] + v_new) * h
        vel[i] = v_new


@helper
def end_correction(x, k, dt, out):  # pragma: no cover - compiled
    """Euler-Maclaurin end correction of the trapezoid over samples ``k, k+1`` of
    ``x`` (N, 3): ``-dt^2/12 (x'(k+1) - x'(k))`` with central-difference derivatives,
    ``-(dt/24) (x[k+2] - x[k+1] - x[k] + x[k-1])``; the sum over a run telescopes into a
    fourth-order rule (a constant bias cancels). Zero at the ends of the array."""
    n = x.shape[0]
    if k < 1 or k + 2 >= n:
        for j in range(3):
            out[j] = 0.0
        return
    c = -dt / 24.0
    for j in range(3):
        out[j] = c * (x[k + 2, j] - x[k + 1, j] - x[k, j] + x[k - 1, j])


@kernel(F8_1D, F8_2D, F8_2D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, F8_1D, I8, I8, F8_2D, F8_2D,
        F8_2D, **OPTIONS)
def _strapdown_kernel(t, gyro, acc, pos0, vel0, q0, bg, ba, earth, i0, i1,
                      pos_out, vel_out, q_out):  # pragma: no cover - compiled
    pos = pos0.copy()
    vel = vel0.copy()
    q = q0.copy()
    c0 = np.empty((3, 3))
    c1 = np.empty((3, 3))
    q_to_dcm(q, c0)
    w0 = np.empty(3)
    w1 = np.empty(3)
    f0 = np.empty(3)
    f1 = np.empty(3)
    dw = np.empty(3)
    df = np.empty(3)
    for j in range(3):
        w0[j] = gyro[i0, j] - bg[j]
        f0[j] = acc[i0, j] - ba[j]
    for j in range(3):
        pos_out[0, j] = pos[j]
        vel_out[0, j] = vel[j]
    for j in range(4):
        q_out[0, j] = q[j]
    for k in range(i0, i1 - 1):
        for j in range(3):
            w1[j] = gyro[k + 1, j] - bg[j]
            f1[j] = acc[k + 1, j] - ba[j]
        dt = t[k + 1] - t[k]
        end_correction(gyro, k, dt, dw)
        end_correction(acc, k, dt, df)
        mech_step(pos, vel, q, w0, w1, f0, f1, dw, df, dt, earth, c0, c1)
        r = k + 1 - i0
        for j in range(3):
            pos_out[r, j] = pos[j]
            vel_out[r, j] = vel[j]
            w0[j] = w1[j]
            f0[j] = f1[j]
        for j in range(4):
            q_out[r, j] = q[j]
        c0, c1 = c1, c0  # C_nb(k+1) is the next step's start (a swap, not a slice copy)


def strapdown(
    t_s: np.ndarray,
    gyro_b: np.ndarray,
    acc_b: np.ndarray,
    *,
    pos0_n_m: np.ndarray,
    vel0_n_mps: np.ndarray,
    q0_nb: np.ndarray,
    earth: EarthModel,
    gyro_bias_b: np.ndarray | None = None,
    acc_bias_b: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free-inertial navigation from an initial state: ``(pos_n_m (N, 3), vel_n_mps (N, 3),
    q_nb (N, 4))`` at every sample (the first row is the initial state).

    ``t_s`` (N,) seconds; ``gyro_b`` rad/s and ``acc_b`` m/s^2 (N, 3), FRD body frame;
    constant biases subtracted."""
    t = kernel_array(t_s)
    g = kernel_array(gyro_b)
    a = kernel_array(acc_b)
    n = t.shape[0]
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    q = np.empty((n, 4))
    if n == 0:
        return pos, vel, q
    zero = np.zeros(3)
    _strapdown_kernel(t, g, a, kernel_array(pos0_n_m), kernel_array(vel0_n_mps),
                      kernel_array(q0_nb), kernel_array(zero if gyro_bias_b is None
                                                        else gyro_bias_b),
                      kernel_array(zero if acc_bias_b is None else acc_bias_b),
                      earth.array, 0, n, pos, vel, q)
    return pos, vel, q


# ------------------------------------------------------------- rotations (numpy edges)
def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of scalar-first quaternions (..., 4)."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _quat_row(q: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row ``a`` of the rotation matrices of quaternions (N, 4), as three (N,) arrays:
    :func:`quat_to_mat`'s expressions, one row at a time (no (N, 3, 3) array)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    if a == 0:
        return 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    if a == 1:
        return 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    return 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


def rotated_euler(q_nb: np.ndarray, mat_vb: np.ndarray) -> np.ndarray:
    """(N, 3) yaw, pitch, roll (ZYX, rad) of ``C_nb C_vb^T`` for quaternions (N, 4) and one
    (3, 3) ``C_vb``: :func:`mat_to_euler` of that product, computed row by row in (N,)
    arrays (the (N, 3, 3) matrices of a long drive are 9 times its IMU rate)."""
    q = np.asarray(q_nb, float)
    m = np.asarray(mat_vb, float)

    def elem(row, b):  # (C_nb C_vb^T)[a, b] = sum_k C_nb[a, k] C_vb[b, k]
        return row[0] * m[b, 0] + row[1] * m[b, 1] + row[2] * m[b, 2]

    out = np.empty((q.shape[0], 3))
    r2 = _quat_row(q, 2)
    out[:, 1] = -np.arcsin(np.clip(elem(r2, 0), -1.0, 1.0))
    out[:, 2] = np.arctan2(elem(r2, 1), elem(r2, 2))
    del r2
    c10 = elem(_quat_row(q, 1), 0)
    out[:, 0] = np.arctan2(c10, elem(_quat_row(q, 0), 0))
    return out


def rotate_to_body(q_nb: np.ndarray, vec_n: np.ndarray) -> np.ndarray:
    """(N, 3) ``C_nb^T v_n`` for quaternions (N, 4) and vectors (N, 3), without the
    (N, 3, 3) matrices."""
    q = np.asarray(q_nb, float)
    v = np.asarray(vec_n, float)
    out = np.zeros((q.shape[0], 3))
    for a in range(3):
        row = _quat_row(q, a)
        for i in range(3):
            out[:, i] += row[i] * v[:, a]
    return out


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Scalar-first quaternion (4,) of one rotation matrix (scalar part >= 0)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(m, float)).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def euler_to_mat(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """(3, 3) ``R_z(yaw) R_y(pitch) R_x(roll)`` (ZYX, radians): e.g. ``C_nb`` from the
    body's yaw/pitch/roll, or ``C_vb`` from the mounting angles."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def mat_to_euler(m: np.ndarray) -> np.ndarray:
    """(..., 3) yaw, pitch, roll (ZYX, radians) of rotation matrices (..., 3, 3)."""
    m = np.asarray(m, float)
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    pitch = -np.arcsin(np.clip(m[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    return np.stack([yaw, pitch, roll], -1)
