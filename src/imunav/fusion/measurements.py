"""The filter's measurements (compiled): each fills rows of (innovation ``z``, Jacobian
``H`` on the error state, variance ``r``), as pyins's measurement classes return
``(z, H, R)``; the engine (:mod:`imunav.fusion.ekf`) only gates and applies rows.

Error-state convention (:mod:`imunav.fusion.states`): true ``C_nb = (I + [phi x]) C_nb_hat``,
true ``C_vb = (I - [dm x]) C_vb_hat`` with ``dm = (0, d_pitch, d_yaw)`` in the car frame,
every other state additive. ``[a x]`` is the cross-product matrix.

* :func:`gps_position`: antenna position ``p + C_nb l_b`` back-dated to the fix's time of
  validity (``- v dt``) plus the GPS's slowly varying error, NED, m;
* :func:`gps_velocity`: horizontal antenna velocity ``v + C_nb (w_b x l_b)``, m/s;
* :func:`nonholonomic`: the car's lateral and vertical velocity are zero:
  ``(C_vb C_nb^T v)_{y,z} = 0``;
* :func:`zero_velocity`: ``v = 0`` at a stop;
* :func:`zero_rotation`: at a stop the gyro reads its bias plus the Earth rate:
  ``mean(w_meas) = b_g + C_nb^T w_ie``.
* :func:`magnetic_heading`: the calibrated field rotated to NED with the filter's own
  attitude (its roll and pitch level it), ``m_n = C_nb m_b``, points to magnetic north:
  ``atan2(m_E, m_N) = D`` (the declination, east positive). For a 2-D calibration, which
  leaves body z unknown, ``m_b,z`` is the virtual value that gives ``m_n`` the reference
  vertical field ``V`` (``C_nb[2] . m_b = V``), as :mod:`imunav.heading` levels its field.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import F8, F8_1D, F8_2D, I8
from ._compiled import helper
from .states import E_ATT, E_BG, E_GB, E_POS, E_VEL

__all__ = ["gps_position", "gps_velocity", "nonholonomic", "zero_velocity", "zero_rotation",
           "magnetic_heading", "mag_north_angle", "scalar_update"]


@helper(F8_2D, F8_1D, F8_1D)
def _clear(h, z, r):  # pragma: no cover - compiled
    """Zero every row of ``h``, ``z``, ``r`` (no row-count argument: a constant one would
    be typed as a literal and compile this once per count)."""
    for i in range(h.shape[0]):
        z[i] = 0.0
        r[i] = 0.0
        for j in range(h.shape[1]):
            h[i, j] = 0.0


@helper(F8_1D, F8_1D, F8_2D, F8_1D, F8_1D, F8, F8_1D, F8, F8, I8, F8_2D, F8_1D, F8_1D)
def gps_position(pos, vel, c_nb, gb, lever_b, dt_back, fix_pos, sig_h, sig_v, i_lever,
                 h, z, r):  # pragma: no cover - compiled
    """Rows 0-2 (N, E, D). ``dt_back``: epoch time minus the fix's time of validity, s;
    ``fix_pos`` (3,) NED m; ``sig_h``/``sig_v`` 1-sigma of the fix's white error, m;
    ``i_lever``: first lever-arm error state or -1. Returns the row count (3)."""
    _clear(h, z, r)
    cl = np.empty(3)
    for i in range(3):
        cl[i] = c_nb[i, 0] * lever_b[0] + c_nb[i, 1] * lever_b[1] + c_nb[i, 2] * lever_b[2]
    for i in range(3):
        pred = pos[i] - vel[i] * dt_back + cl[i] + (gb[i] if i < 2 else 0.0)
        z[i] = fix_pos[i] - pred
        h[i, E_POS + i] = 1.0
        h[i, E_VEL + i] = -dt_back
        if i < 2:
            h[i, E_GB + i] = 1.0
        r[i] = sig_h * sig_h if i < 2 else sig_v * sig_v
    # d(C l)/d(phi) = -[C l x]
    h[0, E_ATT + 1] = cl[2]
    h[0, E_ATT + 2] = -cl[1]
    h[1, E_ATT + 0] = -cl[2]
    h[1, E_ATT + 2] = cl[0]
    h[2, E_ATT + 0] = cl[1]
    h[2, E_ATT + 1] = -cl[0]
    if i_lever >= 0:
        for i in range(3):
            for j in range(3):
                h[i, i_lever + j] = c_nb[i, j]
    return np.int64(3)  # a plain int64: see _clear


@helper(F8_1D, F8_2D, F8_1D, F8_1D, F8_1D, F8, F8_2D, F8_1D, F8_1D)
def gps_velocity(vel, c_nb, w_b, lever_b, fix_vel, sig, h, z, r):  # pragma: no cover
    """Rows 0-1 (N, E): ``fix_vel`` (2,) NED m/s, ``w_b`` the bias-corrected body rate.
    Returns 2."""
    _clear(h, z, r)
    wl0 = w_b[1] * lever_b[2] - w_b[2] * lever_b[1]
    wl1 = w_b[2] * lever_b[0] - w_b[0] * lever_b[2]
    wl2 = w_b[0] * lever_b[1] - w_b[1] * lever_b[0]
    for i in range(2):
        pred = vel[i] + c_nb[i, 0] * wl0 + c_nb[i, 1] * wl1 + c_nb[i, 2] * wl2
        z[i] = fix_vel[i] - pred
        h[i, E_VEL + i] = 1.0
        r[i] = sig * sig
    return np.int64(2)  # a plain int64: see _clear


@helper(F8_1D, F8_2D, F8_2D, I8, F8, F8, F8_2D, F8_1D, F8_1D)
def nonholonomic(vel, c_nb, c_vb, i_mount, sig_lat, sig_vert, h, z, r):  # pragma: no cover
    """Rows 0-1: the car's lateral (y) and vertical (z) velocity, zero. ``c_vb`` the
    current IMU-to-car rotation; ``i_mount`` the first mounting error state or -1.
    Returns 2."""
    _clear(h, z, r)
    # A = C_vb C_nb^T (nav -> car)
    a = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            a[i, j] = c_vb[i, 0] * c_nb[j, 0] + c_vb[i, 1] * c_nb[j, 1] + c_vb[i, 2] * c_nb[j, 2]
    vv = np.empty(3)
    for i in range(3):
        vv[i] = a[i, 0] * vel[0] + a[i, 1] * vel[1] + a[i, 2] * vel[2]
    # [v x]
    vx = np.array([[0.0, -vel[2], vel[1]], [vel[2], 0.0, -vel[0]], [-vel[1], vel[0], 0.0]])
    for row in range(2):
        i = row + 1
        z[row] = -vv[i]
        for j in range(3):
            h[row, E_VEL + j] = a[i, j]
            h[row, E_ATT + j] = a[i, 0] * vx[0, j] + a[i, 1] * vx[1, j] + a[i, 2] * vx[2, j]
    r[0] = sig_lat * sig_lat
    r[1] = sig_vert * sig_vert
    if i_mount >= 0:
        # d v_v / d dm = [v_v x], columns y (pitch) and z (yaw)
        h[0, i_mount + 0] = 0.0
        h[0, i_mount + 1] = -vv[0]
        h[1, i_mount + 0] = vv[0]
        h[1, i_mount + 1] = 0.0
    return np.int64(2)  # a plain int64: see _clear


@helper(F8_1D, F8, F8_2D, F8_1D, F8_1D)
def zero_velocity(vel, sig, h, z, r):  # pragma: no cover - compiled
    """Rows 0-2: ``v = 0`` (NED). Returns 3."""
    _clear(h, z, r)
    for i in range(3):
        z[i] = -vel[i]
        h[i, E_VEL + i] = 1.0
        r[i] = sig * sig
    return np.int64(3)  # a plain int64: see _clear


@helper(F8_1D, F8_2D, F8_1D, F8_1D, F8, F8_2D, F8_1D, F8_1D)
def zero_rotation(bg, c_nb, w_ie_n, gyro_mean_b, sig, h, z, r):  # pragma: no cover
    """Rows 0-2: ``gyro_mean_b = b_g + C_nb^T w_ie`` (body). Returns 3."""
    _clear(h, z, r)
    for i in range(3):
        e = c_nb[0, i] * w_ie_n[0] + c_nb[1, i] * w_ie_n[1] + c_nb[2, i] * w_ie_n[2]
        z[i] = gyro_mean_b[i] - bg[i] - e
        h[i, E_BG + i] = 1.0
        r[i] = sig * sig
    return np.int64(3)  # a plain int64: see _clear


@helper(F8_2D, F8_1D, F8)
def mag_north_angle(c_nb, mag_b, vert_t):  # pragma: no cover - compiled
    """(angle of the field's horizontal part east of north, rad; dip below the horizontal,
    rad) of ``m_n = C_nb m_b``; ``vert_t`` finite: body z replaced by the virtual value
    that makes the vertical field ``vert_t`` (2-D calibrations). NaN where the body z
    axis is too far from the vertical for that (|C_nb[2, 2]| < 0.5)."""
    mz = mag_b[2]
    if math.isfinite(vert_t):
        if abs(c_nb[2, 2]) < 0.5:
            return math.nan, math.nan
        mz = (vert_t - c_nb[2, 0] * mag_b[0] - c_nb[2, 1] * mag_b[1]) / c_nb[2, 2]
    mn = c_nb[0, 0] * mag_b[0] + c_nb[0, 1] * mag_b[1] + c_nb[0, 2] * mz
    me = c_nb[1, 0] * mag_b[0] + c_nb[1, 1] * mag_b[1] + c_nb[1, 2] * mz
    md = c_nb[2, 0] * mag_b[0] + c_nb[2, 1] * mag_b[1] + c_nb[2, 2] * mz
    return math.atan2(me, mn), math.atan2(md, math.hypot(mn, me))


@helper(F8_2D, F8_1D, F8, F8, F8, F8_2D, F8_1D, F8_1D)
def magnetic_heading(c_nb, mag_b, decl, vert_t, sig, h, z, r):  # pragma: no cover
    """Row 0: ``D - atan2(m_E, m_N)`` of the calibrated field ``mag_b`` (body, tesla)
    levelled by ``c_nb``, with ``decl`` the declination (rad, east positive), ``vert_t``
    the reference vertical field for a 2-D calibration (NaN for 3-D) and ``sig`` the
    heading noise (rad). The Jacobian on the attitude error is the central difference
    of the angle under ``C_nb -> exp([phi x]) C_nb`` (the virtual z of a 2-D calibration
    depends on the tilt too, so no closed form serves both); for a 3-D calibration it is
    ``(-m_N m_D / h^2, -m_E m_D / h^2, 1)``. Returns 1, or 0 when the field cannot be
    levelled."""
    _clear(h, z, r)
    a0, _ = mag_north_angle(c_nb, mag_b, vert_t)
    if not math.isfinite(a0):
        return np.int64(0)  # a plain int64: see _clear
    eps = 1e-5
    c = np.empty((3, 3))
    rot = np.empty((3, 3))
    for j in range(3):
        d = 0.0
        for sgn in (1.0, -1.0):
            e = sgn * eps
            # exp([e_j x]) to second order (orthonormal to 1e-15 at this size)
            for a in range(3):
                for b in range(3):
                    rot[a, b] = 1.0 if a == b else 0.0
            k1, k2 = (j + 1) % 3, (j + 2) % 3
            rot[k2, k1] = e
            rot[k1, k2] = -e
            rot[k1, k1] -= 0.5 * e * e
            rot[k2, k2] -= 0.5 * e * e
            for a in range(3):
                for b in range(3):
                    c[a, b] = rot[a, 0] * c_nb[0, b] + rot[a, 1] * c_nb[1, b] + rot[a, 2] * c_nb[2, b]
            aj, _ = mag_north_angle(c, mag_b, vert_t)
            da = aj - a0
            da = da - 2.0 * math.pi * math.floor(da / (2.0 * math.pi) + 0.5)
            d += sgn * da
        # z = D - a(phi_hat); the true attitude is exp([phi x]) C_hat: z = H phi
        h[0, E_ATT + j] = d / (2.0 * eps)
    dz = decl - a0
    z[0] = dz - 2.0 * math.pi * math.floor(dz / (2.0 * math.pi) + 0.5)
    r[0] = sig * sig
    return np.int64(1)  # a plain int64: see _clear


@helper(F8_2D, F8_1D, F8_1D, F8, F8, F8_1D)
def scalar_update(p_mat, dx, h_row, z_i, r_i, ph):  # pragma: no cover - compiled
    """One scalar Kalman update in place (``p_mat``, ``dx``); ``ph`` scratch (n,).
    Returns the normalised innovation squared of the row."""
    n = dx.shape[0]
    s = r_i
    innov = z_i
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += p_mat[i, j] * h_row[j]
        ph[i] = acc
        innov -= h_row[i] * dx[i]
    for i in range(n):
        s += h_row[i] * ph[i]
    if s <= 0.0:
        return 0.0
    for i in range(n):
        k = ph[i] / s
        dx[i] += k * innov
        for j in range(n):
            p_mat[i, j] -= k * ph[j]
    return innov * innov / s
