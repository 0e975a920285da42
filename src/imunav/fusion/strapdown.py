"""Strapdown inertial mechanisation in a local-level NED frame (compiled).

Between two IMU samples ``k`` and ``k+1`` (rates and specific forces are instantaneous
samples, bias-corrected), fourth-order accurate in the sample period:

* attitude: ``q_nb(k+1) = q(-zeta) * q_nb(k) * q(alpha)`` with the body rotation vector of
  the fourth-order Magnus step ``alpha = (A1 + A2) dt / 2 + sqrt(3) (A1 x A2) dt^2 / 12``
  from the rates ``A1, A2`` at the step's two Gauss-Legendre points (the cubic through
  samples ``k-1 .. k+2``, :func:`gauss_rates`), and the navigation-frame rotation
  ``zeta = (w_ie + w_en) dt`` (Earth rate plus the transport rate at the mid-step
  velocity);
* velocity: ``v(k+1) = v(k) + (C_nb(k) f_k + C_nb(k+1) f_k1) dt / 2 - dt^2 / 12 ((C f)'(k+1)
  - (C f)'(k)) + (g_n - (2 w_ie + w_en) x v) dt``: the trapezoid of the navigation-frame
  force with its Euler-Maclaurin end correction, ``(C f)' = C (f' + w x f)`` from central
  differences of ``f`` (:func:`end_rates`: the body frame's rotation within the step
  included), Coriolis as a trapezoid;
* position: ``p(k+1) = p(k) + (v(k) + v(k+1)) dt / 2 - dt^2 / 12 (a(k+1) - a(k))``, metres
  on the tangent plane, with ``a = v'`` known at both ends.

A noise-free simulated drive at 40 Hz drifts 0.03 mm in a minute of turns (on knot curves
smooth enough to be sampled: ``SimParams.knot_continuity``), the second-order scheme before
it (trapezoid with end corrections, linear coning term) about 2 mm, the plain trapezoid
about 10 mm (``tests/fusion/test_oracles.py``).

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
    "q_correct_rows",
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
def mech_step(pos, vel, q, w0, w1, f0, f1, wg, df, ec, dt, earth, c0, c1):  # pragma: no cover
    """One mechanisation step in place (``pos``, ``vel``, ``q``); ``w0, w1, f0, f1``: the
    bias-corrected body rates and specific forces at both ends; ``wg`` (6,) the rates at
    the step's two Gauss-Legendre points (:func:`gauss_rates`, rad/s), ``df`` (6,) the
    specific force's rates of change at both ends (:func:`end_rates`, body, m/s^3) and
    ``ec`` their weight (1, or 0 for the plain trapezoid); ``c0`` holds ``C_nb(k)`` on
    entry, ``c1`` receives ``C_nb(k+1)``. Scalar arithmetic throughout: no temporary
    arrays, as this runs once per IMU sample."""
    # navigation-frame rate: Earth rate + transport rate, the latter at the mid-step
    # velocity predicted from the start (the start velocity alone is a first-order
    # error: 0.4 mm in a minute of turns)
    h = 0.5 * dt
    vm0 = vel[0] + h * (c0[0, 0] * f0[0] + c0[0, 1] * f0[1] + c0[0, 2] * f0[2])
    vm1 = vel[1] + h * (c0[1, 0] * f0[0] + c0[1, 1] * f0[1] + c0[1, 2] * f0[2])
    wen0 = vm1 / earth[5]
    wen1 = -vm0 / earth[4]
    wen2 = -vm1 * earth[6] / earth[5]
    win0 = earth[1] + wen0
    win1 = earth[2] + wen1
    win2 = earth[3] + wen2
    # body rotation vector: the fourth-order Magnus step from the two Gauss points,
    # alpha = dt (A1 + A2) / 2 + sqrt(3) dt^2 / 12 (A1 x A2) (for a linear rate the
    # second term is the classic coning term dt^2 / 12 (w0 x w1))
    c3 = _SQRT3_12 * dt * dt
    a0 = (wg[0] + wg[3]) * h + (wg[1] * wg[5] - wg[2] * wg[4]) * c3
    a1 = (wg[1] + wg[4]) * h + (wg[2] * wg[3] - wg[0] * wg[5]) * c3
    a2 = (wg[2] + wg[5]) * h + (wg[0] * wg[4] - wg[1] * wg[3]) * c3
    # q <- q(-zeta) * q * q(alpha); the two rotations act on opposite sides and commute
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
    # the rate of change of the navigation-frame force C f at both ends, (C f)' =
    # C (f' + w x f), for the Euler-Maclaurin correction of the trapezoid of C f: in a
    # turn C rotates within the step, and the body-frame f' alone misses it (the
    # navigation frame's own rotation, 1e-4 rad/s, is left out: its correction
    # telescopes to 1e-8 m/s over a run)
    g00 = df[0] + w0[1] * f0[2] - w0[2] * f0[1]
    g01 = df[1] + w0[2] * f0[0] - w0[0] * f0[2]
    g02 = df[2] + w0[0] * f0[1] - w0[1] * f0[0]
    g10 = df[3] + w1[1] * f1[2] - w1[2] * f1[1]
    g11 = df[4] + w1[2] * f1[0] - w1[0] * f1[2]
    g12 = df[5] + w1[0] * f1[1] - w1[1] * f1[0]
    e12 = ec * dt * dt / 12.0
    # C f at both ends (n0*, n1*), the trapezoid of C f with its end correction (fa*)
    n00 = c0[0, 0] * f0[0] + c0[0, 1] * f0[1] + c0[0, 2] * f0[2]
    n01 = c0[1, 0] * f0[0] + c0[1, 1] * f0[1] + c0[1, 2] * f0[2]
    n02 = c0[2, 0] * f0[0] + c0[2, 1] * f0[1] + c0[2, 2] * f0[2]
    n10 = c1[0, 0] * f1[0] + c1[0, 1] * f1[1] + c1[0, 2] * f1[2]
    n11 = c1[1, 0] * f1[0] + c1[1, 1] * f1[1] + c1[1, 2] * f1[2]
    n12 = c1[2, 0] * f1[0] + c1[2, 1] * f1[1] + c1[2, 2] * f1[2]
    fa0 = (n00 + n10) * h - e12 * (c1[0, 0] * g10 + c1[0, 1] * g11 + c1[0, 2] * g12
                                   - c0[0, 0] * g00 - c0[0, 1] * g01 - c0[0, 2] * g02)
    fa1 = (n01 + n11) * h - e12 * (c1[1, 0] * g10 + c1[1, 1] * g11 + c1[1, 2] * g12
                                   - c0[1, 0] * g00 - c0[1, 1] * g01 - c0[1, 2] * g02)
    fa2 = (n02 + n12) * h - e12 * (c1[2, 0] * g10 + c1[2, 1] * g11 + c1[2, 2] * g12
                                   - c0[2, 0] * g00 - c0[2, 1] * g01 - c0[2, 2] * g02)
    # Coriolis: trapezoid, its end value from the end velocity predicted without it
    c2x = 2.0 * earth[1] + wen0
    c2y = 2.0 * earth[2] + wen1
    c2z = 2.0 * earth[3] + wen2
    v0, v1, v2 = vel[0], vel[1], vel[2]
    cs0 = c2y * v2 - c2z * v1
    cs1 = c2z * v0 - c2x * v2
    cs2 = c2x * v1 - c2y * v0
    p0 = v0 + fa0 - cs0 * dt
    p1 = v1 + fa1 - cs1 * dt
    p2 = v2 + fa2 + (earth[0] - cs2) * dt
    ce0 = c2y * p2 - c2z * p1
    ce1 = c2z * p0 - c2x * p2
    ce2 = c2x * p1 - c2y * p0
    u0 = v0 + fa0 - 0.5 * (cs0 + ce0) * dt
    u1 = v1 + fa1 - 0.5 * (cs1 + ce1) * dt
    u2 = v2 + fa2 + (earth[0] - 0.5 * (cs2 + ce2)) * dt
    # position: the trapezoid of v with its end correction -dt^2/12 (a(k+1) - a(k)),
    # a = C f + g - Coriolis known exactly at both ends
    e12 = dt * dt / 12.0
    pos[0] += (v0 + u0) * h - e12 * (n10 - n00 - (ce0 - cs0))
    pos[1] += (v1 + u1) * h - e12 * (n11 - n01 - (ce1 - cs1))
    pos[2] += (v2 + u2) * h - e12 * (n12 - n02 - (ce2 - cs2))
    vel[0], vel[1], vel[2] = u0, u1, u2


@helper
def end_rates(x, k, dt, out, even):  # pragma: no cover - compiled
    """Rates of change of ``x`` (N, 3) at samples ``k`` and ``k+1`` into ``out`` (6,):
    central differences, second-order one-sided ones at the first and last sample (so
    that the first step of a run is as accurate as the others). Returns 1.0, or 0.0 (and
    zeros: the plain trapezoid) for fewer than 3 samples or where ``even`` is 0 (the
    samples around the step unevenly spaced, :func:`gauss_rates`: a dropout, where
    differences across the gap are no derivative)."""
    n = x.shape[0]
    if n < 3 or even == 0.0:
        for j in range(6):
            out[j] = 0.0
        return 0.0
    c = 0.5 / dt
    for g in range(2):
        i = k + g
        for j in range(3):
            if i == 0:
                d = -3.0 * x[0, j] + 4.0 * x[1, j] - x[2, j]
            elif i == n - 1:
                d = 3.0 * x[i, j] - 4.0 * x[i - 1, j] + x[i - 2, j]
            else:
                d = x[i + 1, j] - x[i - 1, j]
            out[3 * g + j] = c * d
    return 1.0


_SQRT3_12 = math.sqrt(3.0) / 12.0
_GL1 = 0.5 - math.sqrt(3.0) / 6.0
_GL2 = 0.5 + math.sqrt(3.0) / 6.0
_UNEVEN = 3.0
"""Sample intervals around a step differing by more than this factor (a dropout) get the
second-order rules: a cubic through samples clustered on both sides of a gap turns the
gyro's noise into a slope (a 1 s gap in 40 Hz VN-100 data: ~3 mrad of attitude, against
~0.03 mrad for the chord). The Ruggles drive has a few dozen such steps (4-55 ms), the
simulator none."""


@helper
def gauss_rates(t, x, k, b, out):  # pragma: no cover - compiled
    """``x`` (N, 3) less ``b`` (3,) at the two Gauss-Legendre points of the step from
    sample ``k`` to ``k+1`` (``t_k + (1/2 -+ sqrt(3)/6) dt``) into ``out`` (6,): the
    cubic through samples ``k-1 .. k+2`` at their own times (shifted to the four nearest
    samples at the ends of the array: a line there would make the first step alone cost
    0.6 urad, 10 mm after a minute). Returns 1.0, or 0.0 with the line through ``k`` and
    ``k+1`` for fewer than 4 samples or where their intervals differ by more than
    :data:`_UNEVEN` times (then :func:`end_rates` gives the plain trapezoid too)."""
    n = x.shape[0]
    dt = t[k + 1] - t[k]
    even = 0.0
    if n >= 4:
        s0 = min(max(k - 1, 0), n - 4)
        ta, tb, tc, td = t[s0], t[s0 + 1], t[s0 + 2], t[s0 + 3]
        dab, dac, dad = ta - tb, ta - tc, ta - td
        dbc, dbd, dcd = tb - tc, tb - td, tc - td
        # the three intervals are -dab, -dbc, -dcd
        lo = -max(dab, max(dbc, dcd))
        hi = -min(dab, min(dbc, dcd))
        if hi <= _UNEVEN * lo:
            even = 1.0
    if even == 0.0:
        for j in range(3):
            out[j] = x[k, j] + _GL1 * (x[k + 1, j] - x[k, j]) - b[j]
            out[3 + j] = x[k, j] + _GL2 * (x[k + 1, j] - x[k, j]) - b[j]
        return 0.0
    # the Lagrange basis' denominators, shared by both points
    ia = 1.0 / (dab * dac * dad)
    ib = -1.0 / (dab * dbc * dbd)
    ic = 1.0 / (dac * dbc * dcd)
    id_ = -1.0 / (dad * dbd * dcd)
    for g in range(2):
        tau = t[k] + (_GL1 if g == 0 else _GL2) * dt
        xa, xb, xc, xd = tau - ta, tau - tb, tau - tc, tau - td
        la = xb * xc * xd * ia
        lb = xa * xc * xd * ib
        lc = xa * xb * xd * ic
        ld = xa * xb * xc * id_
        for j in range(3):
            out[3 * g + j] = (la * x[s0, j] + lb * x[s0 + 1, j] + lc * x[s0 + 2, j]
                              + ld * x[s0 + 3, j]) - b[j]
    return 1.0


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
    wg = np.empty(6)
    df = np.empty(6)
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
        even = gauss_rates(t, gyro, k, bg, wg)
        ec = end_rates(acc, k, dt, df, even)
        mech_step(pos, vel, q, w0, w1, f0, f1, wg, df, ec, dt, earth, c0, c1)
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
    """Scalar-first quaternion (4,) of one rotation matrix (scalar part >= 0).

    Shepperd's method (the largest of the trace and the diagonal picks the formula), in
    numpy: scipy's ``Rotation`` gives the same rotation, but importing
    ``scipy.spatial`` cost the forked fusion stage 0.25-0.3 CPU s on every run."""
    m = np.asarray(m, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2], tr]))
    q = np.empty(4)  # (w, x, y, z)
    if i == 3:
        q[:] = (1.0 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        q[0] = m[k, j] - m[j, k]
        q[1 + i] = 1.0 - tr + 2.0 * m[i, i]
        q[1 + j] = m[j, i] + m[i, j]
        q[1 + k] = m[k, i] + m[i, k]
    q /= np.sqrt(q @ q)
    return -q if q[0] < 0 else q


def q_correct_rows(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N, 4) ``q(r) * q`` row by row, normalised with a non-negative scalar part: the
    scalar-first attitudes ``q`` (N, 4) corrected by navigation-frame rotation vectors
    ``r`` (N, 3, rad); the same steps as the kernels' ``q_correct``, on whole arrays."""
    r = np.asarray(r, float)
    a2 = np.einsum("ij,ij->i", r, r)
    small = a2 < 1e-16
    a = np.sqrt(np.where(small, 1.0, a2))
    aw = np.where(small, 1.0 - a2 / 8.0, np.cos(0.5 * a))
    s = np.where(small, 0.5 - a2 / 48.0, np.sin(0.5 * a) / a)
    ax, ay, az = r[:, 0] * s, r[:, 1] * s, r[:, 2] * s
    bw, bx, by, bz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((q.shape[0], 4))
    out[:, 0] = aw * bw - ax * bx - ay * by - az * bz
    out[:, 1] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 2] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 3] = aw * bz + ax * by - ay * bx + az * bw
    n = 1.0 / np.sqrt(np.einsum("ij,ij->i", out, out))
    out *= np.where(out[:, 0] < 0.0, -n, n)[:, None]
    return out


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
