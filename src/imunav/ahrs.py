"""Attitude and heading reference systems (AHRS): Madgwick, Mahony and a tilt-compensated
complementary filter, batch over whole arrays, compiled with numba.

Frames and conventions (see ``docs/conventions.md`` and ``docs/ahrs.md``):

* Body frame ``_b``: FRD (x forward, y right, z down), as the VN-100 reports it. The
  accelerometer gives the *specific force*: at rest and level ``acc_b`` is about
  (0, 0, -9.81) m/s^2.
* Navigation frame ``_n``: NED, with north = the magnetometer's north (magnetic north unless
  the field was rotated by the declination). Yaw is clockwise from north, pitch nose-up
  positive, roll right-wing-down positive (aerospace Z-Y-X Euler angles).
* Quaternions are scalar-first ``(w, x, y, z)``, Hamilton product, and rotate a body vector
  into the navigation frame: ``vec_n = q_nb * vec_b * conj(q_nb)`` (the same rotation as
  ``mat_nb``). For a level magnetometer the yaw equals the magnetic heading
  ``atan2(-m_y, m_x)``.
* Units: SI (m/s^2, rad/s, tesla, s). The filters only use directions, so the accelerometer
  and the magnetometer are normalised inside and any consistent unit works.

Gains (the same names and meanings as the papers and the reference libraries):

* Madgwick: ``beta`` (rad/s), the step of the normalised gradient of the gravity (and field)
  alignment error; 0.01 to 0.1 is typical. The update of ``ahrs.filters.Madgwick``, term for
  term, in Madgwick's own z-up earth frame (see ``docs/ahrs.md``).
* Mahony: ``kp`` (1/s) proportional and ``ki`` (1/s^2) integral gain of the explicit
  complementary filter on SO(3); the integral is a gyro bias estimate, updated *before* it
  is used (``b += -ki * e * dt; w = gyro - b + kp * e``), as ``ahrs.filters.Mahony`` does.
  ``mag_feedback="heading"`` uses imufusion's heading-only magnetometer term instead: with
  ``ki=0`` the filter is then imufusion's (Fusion AHRS, rejection off).
* Tilt-compensated complementary filter: two time constants; the accelerometer corrects only
  roll and pitch (``tau_tilt_s``), the magnetometer corrects only the heading, about the
  navigation frame's vertical (``tau_heading_s``), so a disturbed field never tilts the
  attitude (the structure of Valenti et al. 2015, "Keeping a good attitude").
* Every filter has an optional magnetic disturbance gate, ``field_rel_tol``: samples whose
  field norm is off the run's median by more than that fraction get no magnetometer
  correction (the gyro is trusted through them).

Every filter integrates the gyro to first order, ``q += 0.5 * q * (0, w) * dt`` and
normalises, with ``dt`` from the stamps (or ``1 / rate_hz``). Samples whose gyro is not
finite are held; a non-finite or zero accelerometer sample skips the accelerometer
correction (Madgwick and Mahony then integrate the gyro only); a non-finite or zero
magnetometer sample uses the IMU-only correction for that sample. Over steps longer than
``max_dt_s`` (a gap in the recording) the attitude holds. ``AhrsResult.counts`` counts each.

The initial attitude comes from the first accelerometer and magnetometer samples
(:func:`initial_attitude`: roll and pitch from gravity, yaw from the tilt-compensated field).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numba import njit

from ._jit import B1, F8, F8_1D, F8_2D, I8_1D, kernel
from .errors import InsufficientDataError
from .model import ImuData

__all__ = [
    "MadgwickSettings",
    "MahonySettings",
    "ComplementarySettings",
    "AhrsResult",
    "madgwick",
    "mahony",
    "tilt_complementary",
    "estimate_attitude",
    "initial_attitude",
    "quat_to_ypr",
    "ypr_to_quat",
    "quat_to_mat",
    "warm_up",
]

# Fast-math flags: everything but "no NaN / no inf", so that the finiteness checks survive.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class MadgwickSettings:
    """Gains of the Madgwick gradient-descent filter."""

    beta: float = 0.041
    """Gradient step gain, rad/s (>= 0). 0 integrates the gyro only."""
    field_rel_tol: float | None = None
    """Magnetic disturbance gate: where the field's norm differs from the run's median norm
    by more than this fraction (e.g. 0.05) the sample gets the IMU-only update (counted as
    'mag_rejected'). None uses every sample. Needs a calibrated field."""
    init_samples: int = 10
    """Number of first samples whose mean accel/mag sets the initial attitude (>= 1)."""
    max_dt_s: float = 1.0
    """Longest step used, s; over a longer step (a gap) or dt <= 0 the attitude holds."""


@dataclass(frozen=True)
class MahonySettings:
    """Gains of the Mahony explicit complementary filter."""

    kp: float = 1.0
    """Proportional gain, 1/s (>= 0)."""
    ki: float = 0.3
    """Integral gain (gyro bias estimation), 1/s^2 (>= 0). 0 disables bias estimation."""
    mag_feedback: Literal["field", "heading"] = "field"
    """'field': Mahony's error ``m x v_m`` (the whole field direction, also tilts);
    'heading': imufusion's (Fusion AHRS) feedback, the measured east ``normalise(v_a x m)``
    against the expected east: it only turns the heading; beyond 90 degrees of error each
    term is twice the unit axis (imufusion's half-scaled unit feedback). With ``ki=0`` and ``kp`` = Fusion's gain this
    is imufusion's update (rejection and start-up ramp off)."""
    bias0_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Initial gyro bias, body frame (FRD), rad/s."""
    field_rel_tol: float | None = None
    """Magnetic disturbance gate: where the field's norm differs from the run's median norm
    by more than this fraction (e.g. 0.05) the sample gets the IMU-only update (counted as
    'mag_rejected'). None uses every sample. Needs a calibrated field."""
    init_samples: int = 10
    """Number of first samples whose mean accel/mag sets the initial attitude (>= 1)."""
    max_dt_s: float = 1.0
    """Longest step used, s; over a longer step (a gap) or dt <= 0 the attitude holds."""


@dataclass(frozen=True)
class ComplementarySettings:
    """Time constants of the tilt-compensated complementary filter.

    Per sample the correction moves the attitude a fraction ``dt / (tau + dt)`` of the way
    to the accelerometer's tilt and to the magnetometer's heading.
    """

    tau_tilt_s: float = 2.0
    """Time constant of the roll/pitch correction by the accelerometer, s (> 0; use a
    large value to trust the gyro)."""
    tau_heading_s: float = 60.0
    """Time constant of the heading correction by the magnetometer, s (> 0)."""
    field_rel_tol: float | None = None
    """Magnetic disturbance gate: skip the heading correction (trust the gyro) where the
    field's norm differs from the run's median norm by more than this fraction (e.g. 0.05;
    counted as 'mag_rejected'). None uses every sample. Needs a calibrated field: the norm
    of a raw field swings with the heading."""
    init_samples: int = 10
    """Number of first samples whose mean accel/mag sets the initial attitude (>= 1)."""
    max_dt_s: float = 1.0
    """Longest step used, s; over a longer step (a gap) or dt <= 0 the attitude holds."""


Settings = MadgwickSettings | MahonySettings | ComplementarySettings


@dataclass(frozen=True, eq=False)
class AhrsResult:
    """Attitude estimate of one filter run. All arrays have the same first dimension N.

    ``yaw``, ``pitch`` and ``roll`` are computed from ``quat_nb`` on first access (one
    compiled pass, then kept; ``yaw`` alone costs one arctan2 per sample), so a caller who
    only needs quaternions does not pay for them.
    """

    method: str
    """'madgwick', 'mahony' or 'complementary' (with '-imu' when run without magnetometer)."""
    quat_nb: np.ndarray
    """(N, 4) float64: unit quaternions (w, x, y, z), navigation (NED) from body (FRD)."""
    settings: Settings
    """The settings used."""
    gyro_bias_b: np.ndarray | None = None
    """(N, 3) float64 or None: Mahony's gyro bias estimate after each sample, body frame,
    rad/s (None for the other filters)."""
    used_mag: bool = True
    """Whether the magnetometer was used (False: IMU-only, yaw is the integrated gyro)."""
    counts: dict[str, int] = field(default_factory=dict)
    """Steps not fully used, by reason: 'gyro_not_finite' (held), 'gap' (dt <= 0 or
    > max_dt_s: held), 'acc_not_finite' (no accelerometer correction), 'mag_not_finite'
    (IMU-only correction), 'mag_rejected' (the disturbance gate ``field_rel_tol``)."""

    def __len__(self) -> int:
        return int(self.quat_nb.shape[0])

    @cached_property
    def ypr(self) -> np.ndarray:
        """(N, 3) float64: yaw, pitch, roll (Z-Y-X), rad."""
        out = np.empty((self.quat_nb.shape[0], 3))
        _ypr_kernel(self.quat_nb, out)
        return out

    @cached_property
    def yaw(self) -> np.ndarray:
        """(N,) float64: yaw, rad, clockwise from the magnetometer's north, in (-pi, pi]."""
        if "ypr" in self.__dict__:
            return self.ypr[:, 0]
        out = np.empty(self.quat_nb.shape[0])
        _yaw_kernel(self.quat_nb, out)
        return out

    @property
    def pitch(self) -> np.ndarray:
        """(N,) float64: pitch, rad, nose up positive, in [-pi/2, pi/2]."""
        return self.ypr[:, 1]

    @property
    def roll(self) -> np.ndarray:
        """(N,) float64: roll, rad, right wing down positive, in (-pi, pi]."""
        return self.ypr[:, 2]

    @property
    def yaw_deg(self) -> np.ndarray:
        """(N,) float64: yaw in degrees, in (-180, 180]."""
        return np.degrees(self.yaw)


# --------------------------------------------------------------------------- kernels


@njit(cache=True, fastmath=_FASTMATH)
def _ypr_into(q0, q1, q2, q3, ypr, k):  # pragma: no cover - compiled
    """Yaw, pitch, roll (Z-Y-X) of q_nb into ypr[k]."""
    yaw = np.arctan2(2.0 * (q1 * q2 + q0 * q3), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    if yaw <= -np.pi:
        yaw = np.pi
    s = 2.0 * (q0 * q2 - q1 * q3)
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    ypr[k, 0] = yaw
    ypr[k, 1] = np.arcsin(s)
    ypr[k, 2] = np.arctan2(2.0 * (q2 * q3 + q0 * q1), 1.0 - 2.0 * (q1 * q1 + q2 * q2))


@kernel(F8, fastmath=_FASTMATH)
def _inv_norm(s):  # pragma: no cover - compiled
    """1 / sqrt(s) for a squared norm s: near 1 (every step of a filter) by the series
    1 - d/2 + 3 d^2 / 8 - 5 d^3 / 16 (d = s - 1, error < 1e-13 for |d| < 1e-3), which keeps
    the square root and the division off the filter's dependency chain; exact otherwise."""
    d = s - 1.0
    if -1e-3 < d < 1e-3:
        return 1.0 + d * (-0.5 + d * (0.375 - 0.3125 * d))
    return 1.0 / np.sqrt(s)


@kernel(F8_2D, F8_1D, fastmath=_FASTMATH)
def _yaw_kernel(quat, yaw):  # pragma: no cover - compiled
    for k in range(quat.shape[0]):
        q0 = quat[k, 0]
        q1 = quat[k, 1]
        q2 = quat[k, 2]
        q3 = quat[k, 3]
        y = np.arctan2(2.0 * (q1 * q2 + q0 * q3), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
        yaw[k] = np.pi if y <= -np.pi else y


@kernel(F8_2D, F8_2D, fastmath=_FASTMATH)
def _ypr_kernel(quat, ypr):  # pragma: no cover - compiled
    for k in range(quat.shape[0]):
        _ypr_into(quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3], ypr, k)


@kernel(F8_2D, F8_2D, F8_2D, B1, F8_1D, F8, F8, F8, F8_1D, F8_2D, I8_1D, F8, F8, fastmath=_FASTMATH)
def _madgwick_kernel(
    acc, gyr, mag, use_mag, stamp, dt_const, beta, max_dt, q_init, quat, counts, mn2_lo, mn2_hi
):  # pragma: no cover - compiled
    # The state is Madgwick's own: the earth frame has z up (NWU) and the accelerometer's
    # specific force is compared with (0, 0, 1). The gradient step of his polynomial cost
    # depends on that choice (its radial part enters the normalisation), so we keep it and
    # rotate in and out of NED with c = (0, 1, 0, 0) (180 deg about north):
    # q_nwu = conj(c) * q_ned = (x, -w, z, -y);  q_ned = c * q_nwu = (-x, w, -z, y).
    n = acc.shape[0]
    q0 = q_init[1]
    q1 = -q_init[0]
    q2 = q_init[3]
    q3 = -q_init[2]
    for k in range(n):
        if k > 0:
            dt = dt_const if dt_const > 0.0 else stamp[k] - stamp[k - 1]
            gx = gyr[k, 0]
            gy = gyr[k, 1]
            gz = gyr[k, 2]
            if not (np.isfinite(gx) and np.isfinite(gy) and np.isfinite(gz)):
                counts[0] += 1
            elif not (dt > 0.0 and dt <= max_dt):
                counts[3] += 1
            else:
                # rate of change from the gyro: 0.5 * q * (0, w)
                qd0 = 0.5 * (-q1 * gx - q2 * gy - q3 * gz)
                qd1 = 0.5 * (q0 * gx + q2 * gz - q3 * gy)
                qd2 = 0.5 * (q0 * gy - q1 * gz + q3 * gx)
                qd3 = 0.5 * (q0 * gz + q1 * gy - q2 * gx)
                # specific force: "up" measured in the body frame
                ax = acc[k, 0]
                ay = acc[k, 1]
                az = acc[k, 2]
                an = np.sqrt(ax * ax + ay * ay + az * az)
                if an > 0.0 and np.isfinite(an):
                    ax /= an
                    ay /= an
                    az /= an
                    # f_g = R^T e_up - a  and its Jacobian rows (Madgwick eq. 25/26)
                    f1 = 2.0 * (q1 * q3 - q0 * q2) - ax
                    f2 = 2.0 * (q0 * q1 + q2 * q3) - ay
                    f3 = 2.0 * (0.5 - q1 * q1 - q2 * q2) - az
                    s0 = -2.0 * q2 * f1 + 2.0 * q1 * f2
                    s1 = 2.0 * q3 * f1 + 2.0 * q0 * f2 - 4.0 * q1 * f3
                    s2 = -2.0 * q0 * f1 + 2.0 * q3 * f2 - 4.0 * q2 * f3
                    s3 = 2.0 * q1 * f1 + 2.0 * q2 * f2
                    mn = 0.0
                    if use_mag:
                        mx = mag[k, 0]
                        my = mag[k, 1]
                        mz = mag[k, 2]
                        mn2 = mx * mx + my * my + mz * mz
                        mn = np.sqrt(mn2)
                        if not (mn > 0.0 and np.isfinite(mn)):
                            counts[2] += 1
                            mn = 0.0
                        elif mn2 < mn2_lo or mn2 > mn2_hi:
                            counts[4] += 1
                            mn = 0.0
                    if mn > 0.0:
                        mx /= mn
                        my /= mn
                        mz /= mn
                        # field in the navigation frame: h = R m (eq. 45) -> b = (|h_xy|, 0, h_z)
                        hx = (
                            (1.0 - 2.0 * (q2 * q2 + q3 * q3)) * mx
                            + 2.0 * (q1 * q2 - q0 * q3) * my
                            + 2.0 * (q1 * q3 + q0 * q2) * mz
                        )
                        hy = (
                            2.0 * (q1 * q2 + q0 * q3) * mx
                            + (1.0 - 2.0 * (q1 * q1 + q3 * q3)) * my
                            + 2.0 * (q2 * q3 - q0 * q1) * mz
                        )
                        bz = (
                            2.0 * (q1 * q3 - q0 * q2) * mx
                            + 2.0 * (q2 * q3 + q0 * q1) * my
                            + (1.0 - 2.0 * (q1 * q1 + q2 * q2)) * mz
                        )
                        bx = np.sqrt(hx * hx + hy * hy)
                        f4 = (
                            2.0 * bx * (0.5 - q2 * q2 - q3 * q3)
                            + 2.0 * bz * (q1 * q3 - q0 * q2)
                            - mx
                        )
                        f5 = 2.0 * bx * (q1 * q2 - q0 * q3) + 2.0 * bz * (q0 * q1 + q2 * q3) - my
                        f6 = (
                            2.0 * bx * (q0 * q2 + q1 * q3)
                            + 2.0 * bz * (0.5 - q1 * q1 - q2 * q2)
                            - mz
                        )
                        s0 += (
                            -2.0 * bz * q2 * f4
                            + (-2.0 * bx * q3 + 2.0 * bz * q1) * f5
                            + 2.0 * bx * q2 * f6
                        )
                        s1 += (
                            2.0 * bz * q3 * f4
                            + (2.0 * bx * q2 + 2.0 * bz * q0) * f5
                            + (2.0 * bx * q3 - 4.0 * bz * q1) * f6
                        )
                        s2 += (
                            (-4.0 * bx * q2 - 2.0 * bz * q0) * f4
                            + (2.0 * bx * q1 + 2.0 * bz * q3) * f5
                            + (2.0 * bx * q0 - 4.0 * bz * q2) * f6
                        )
                        s3 += (
                            (-4.0 * bx * q3 + 2.0 * bz * q1) * f4
                            + (-2.0 * bx * q0 + 2.0 * bz * q2) * f5
                            + 2.0 * bx * q1 * f6
                        )
                    sn = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3)
                    # at an exact fit the gradient is rounding noise, and normalising it
                    # would turn that into a full beta step: skip (ahrs tests norm(f) > 0)
                    if sn > 1e-12:
                        g = beta / sn
                        qd0 -= g * s0
                        qd1 -= g * s1
                        qd2 -= g * s2
                        qd3 -= g * s3
                else:
                    counts[1] += 1
                q0 += qd0 * dt
                q1 += qd1 * dt
                q2 += qd2 * dt
                q3 += qd3 * dt
                qn = _inv_norm(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
                q0 *= qn
                q1 *= qn
                q2 *= qn
                q3 *= qn
        quat[k, 0] = -q1
        quat[k, 1] = q0
        quat[k, 2] = -q3
        quat[k, 3] = q2


@kernel(B1, F8_2D, F8_2D, F8_2D, B1, F8_1D, F8, F8, F8, F8, F8_1D, F8_1D, F8_2D, F8_2D, I8_1D, F8, F8, fastmath=_FASTMATH)
def _mahony_kernel(
    heading_only,
    acc,
    gyr,
    mag,
    use_mag,
    stamp,
    dt_const,
    kp,
    ki,
    max_dt,
    q_init,
    b_init,
    quat,
    bias,
    counts,
    mn2_lo,
    mn2_hi,
):  # pragma: no cover - compiled
    n = acc.shape[0]
    q0 = q_init[0]
    q1 = q_init[1]
    q2 = q_init[2]
    q3 = q_init[3]
    bx_ = b_init[0]
    by_ = b_init[1]
    bz_ = b_init[2]
    for k in range(n):
        if k > 0:
            dt = dt_const if dt_const > 0.0 else stamp[k] - stamp[k - 1]
            wx = gyr[k, 0]
            wy = gyr[k, 1]
            wz = gyr[k, 2]
            if not (np.isfinite(wx) and np.isfinite(wy) and np.isfinite(wz)):
                counts[0] += 1
            elif not (dt > 0.0 and dt <= max_dt):
                counts[3] += 1
            else:
                ax = -acc[k, 0]
                ay = -acc[k, 1]
                az = -acc[k, 2]
                an = np.sqrt(ax * ax + ay * ay + az * az)
                if an > 0.0 and np.isfinite(an):
                    ax /= an
                    ay /= an
                    az /= an
                    # expected "down" in the body frame: v_a = R^T e_down
                    vx = 2.0 * (q1 * q3 - q0 * q2)
                    vy = 2.0 * (q0 * q1 + q2 * q3)
                    vz = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
                    ex = ay * vz - az * vy
                    ey = az * vx - ax * vz
                    ez = ax * vy - ay * vx
                    if heading_only and ax * vx + ay * vy + az * vz < 0.0:
                        # imufusion: beyond 90 degrees its half-scaled feedback is the unit
                        # axis, i.e. an error of twice the unit axis here
                        en = np.sqrt(ex * ex + ey * ey + ez * ez)
                        if en > 0.0:
                            en = 2.0 / en
                            ex *= en
                            ey *= en
                            ez *= en
                    mn = 0.0
                    if use_mag:
                        mx = mag[k, 0]
                        my = mag[k, 1]
                        mz = mag[k, 2]
                        mn2 = mx * mx + my * my + mz * mz
                        mn = np.sqrt(mn2)
                        if not (mn > 0.0 and np.isfinite(mn)):
                            counts[2] += 1
                            mn = 0.0
                        elif mn2 < mn2_lo or mn2 > mn2_hi:
                            counts[4] += 1
                            mn = 0.0
                    if mn > 0.0:
                        mx /= mn
                        my /= mn
                        mz /= mn
                        r10 = 2.0 * (q1 * q2 + q0 * q3)
                        r11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
                        r12 = 2.0 * (q2 * q3 - q0 * q1)
                        if heading_only:
                            # imufusion's feedback: measured east normalise(v_a x m) against
                            # the expected east R^T e_east; the error is about the vertical
                            sx = vy * mz - vz * my
                            sy = vz * mx - vx * mz
                            sz = vx * my - vy * mx
                            sn = np.sqrt(sx * sx + sy * sy + sz * sz)
                            if sn > 0.0:
                                sx /= sn
                                sy /= sn
                                sz /= sn
                                fx = sy * r12 - sz * r11
                                fy = sz * r10 - sx * r12
                                fz = sx * r11 - sy * r10
                                if sx * r10 + sy * r11 + sz * r12 < 0.0:
                                    fn = np.sqrt(fx * fx + fy * fy + fz * fz)
                                    if fn > 0.0:
                                        fn = 2.0 / fn
                                        fx *= fn
                                        fy *= fn
                                        fz *= fn
                                ex += fx
                                ey += fy
                                ez += fz
                        else:
                            r00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
                            r01 = 2.0 * (q1 * q2 - q0 * q3)
                            r02 = 2.0 * (q1 * q3 + q0 * q2)
                            hx = r00 * mx + r01 * my + r02 * mz
                            hy = r10 * mx + r11 * my + r12 * mz
                            hz = vx * mx + vy * my + vz * mz
                            hn = np.sqrt(hx * hx + hy * hy)
                            # expected field in the body frame: v_m = R^T (|h_xy|, 0, h_z), unit
                            ux = r00 * hn + vx * hz
                            uy = r01 * hn + vy * hz
                            uz = r02 * hn + vz * hz
                            un = np.sqrt(ux * ux + uy * uy + uz * uz)
                            if un > 0.0:
                                ux /= un
                                uy /= un
                                uz /= un
                            ex += my * uz - mz * uy
                            ey += mz * ux - mx * uz
                            ez += mx * uy - my * ux
                    bx_ -= ki * ex * dt
                    by_ -= ki * ey * dt
                    bz_ -= ki * ez * dt
                    wx = wx - bx_ + kp * ex
                    wy = wy - by_ + kp * ey
                    wz = wz - bz_ + kp * ez
                else:
                    counts[1] += 1
                    wx -= bx_
                    wy -= by_
                    wz -= bz_
                h = 0.5 * dt
                d0 = (-q1 * wx - q2 * wy - q3 * wz) * h
                d1 = (q0 * wx + q2 * wz - q3 * wy) * h
                d2 = (q0 * wy - q1 * wz + q3 * wx) * h
                d3 = (q0 * wz + q1 * wy - q2 * wx) * h
                q0 += d0
                q1 += d1
                q2 += d2
                q3 += d3
                qn = _inv_norm(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
                q0 *= qn
                q1 *= qn
                q2 *= qn
                q3 *= qn
        quat[k, 0] = q0
        quat[k, 1] = q1
        quat[k, 2] = q2
        quat[k, 3] = q3
        bias[k, 0] = bx_
        bias[k, 1] = by_
        bias[k, 2] = bz_


@kernel(F8_2D, F8_2D, F8_2D, B1, F8_1D, F8, F8, F8, F8, F8_1D, F8_2D, I8_1D, F8, F8, fastmath=_FASTMATH)
def _complementary_kernel(
    acc,
    gyr,
    mag,
    use_mag,
    stamp,
    dt_const,
    tau_tilt,
    tau_head,
    max_dt,
    q_init,
    quat,
    counts,
    mn2_lo,
    mn2_hi,
):  # pragma: no cover - compiled
    # Written for a short dependency chain through q: the quaternion is normalised once per
    # step, at the end; in between, rotations use the homogeneous form (q v q* = |q|^2 R v)
    # and the correction quaternions are left unnormalised (only their direction matters).
    # The result is the same as normalising after every operation, to rounding.
    n = acc.shape[0]
    q0 = q_init[0]
    q1 = q_init[1]
    q2 = q_init[2]
    q3 = q_init[3]
    for k in range(n):
        if k > 0:
            dt = dt_const if dt_const > 0.0 else stamp[k] - stamp[k - 1]
            wx = gyr[k, 0]
            wy = gyr[k, 1]
            wz = gyr[k, 2]
            if not (np.isfinite(wx) and np.isfinite(wy) and np.isfinite(wz)):
                counts[0] += 1
            elif not (dt > 0.0 and dt <= max_dt):
                counts[3] += 1
            else:
                # 1. prediction: q += 0.5 q (0, w) dt
                h = 0.5 * dt
                d0 = (-q1 * wx - q2 * wy - q3 * wz) * h
                d1 = (q0 * wx + q2 * wz - q3 * wy) * h
                d2 = (q0 * wy - q1 * wz + q3 * wx) * h
                d3 = (q0 * wz + q1 * wy - q2 * wx) * h
                q0 += d0
                q1 += d1
                q2 += d2
                q3 += d3
                # 2. tilt: rotate the predicted "down" g_n = q (-acc) q* onto e_down, by a
                # fraction ka (lerp of the identity and the half-way quaternion)
                ax = -acc[k, 0]
                ay = -acc[k, 1]
                az = -acc[k, 2]
                an2 = ax * ax + ay * ay + az * az
                if an2 > 0.0 and np.isfinite(an2):
                    an = np.sqrt(an2)
                    w2 = q0 * q0
                    x2 = q1 * q1
                    y2 = q2 * q2
                    z2 = q3 * q3
                    s = w2 + x2 + y2 + z2
                    gx = (
                        (w2 + x2 - y2 - z2) * ax
                        + 2.0 * (q1 * q2 - q0 * q3) * ay
                        + 2.0 * (q1 * q3 + q0 * q2) * az
                    )
                    gy = (
                        2.0 * (q1 * q2 + q0 * q3) * ax
                        + (w2 - x2 + y2 - z2) * ay
                        + 2.0 * (q2 * q3 - q0 * q1) * az
                    )
                    gz = (
                        2.0 * (q1 * q3 - q0 * q2) * ax
                        + 2.0 * (q2 * q3 + q0 * q1) * ay
                        + (w2 - x2 - y2 + z2) * az
                    )
                    gn = s * an  # |g_n|
                    if gz > -0.999 * gn:
                        ka = dt / (tau_tilt + dt)
                        # half-way quaternion from g_n to e_z: (gn + gz, gy, -gx, 0) / norm
                        c = ka / np.sqrt(2.0 * gn * (gn + gz))
                        e0 = (1.0 - ka) + c * (gn + gz)
                        e1 = c * gy
                        e2 = -c * gx
                        # q = dq * q (navigation-frame rotation, dq = (e0, e1, e2, 0))
                        p0 = e0 * q0 - e1 * q1 - e2 * q2
                        p1 = e0 * q1 + e1 * q0 + e2 * q3
                        p2 = e0 * q2 + e2 * q0 - e1 * q3
                        p3 = e0 * q3 + e1 * q2 - e2 * q1
                        q0 = p0
                        q1 = p1
                        q2 = p2
                        q3 = p3
                else:
                    counts[1] += 1
                # 3. heading: rotate about e_down so that the field's horizontal part points
                # north, by a fraction km
                if use_mag:
                    mx = mag[k, 0]
                    my = mag[k, 1]
                    mz = mag[k, 2]
                    mn2 = mx * mx + my * my + mz * mz
                    if not (mn2 > 0.0 and np.isfinite(mn2)):
                        counts[2] += 1
                    elif mn2 < mn2_lo or mn2 > mn2_hi:
                        counts[4] += 1
                    else:
                        lx = (
                            (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * mx
                            + 2.0 * (q1 * q2 - q0 * q3) * my
                            + 2.0 * (q1 * q3 + q0 * q2) * mz
                        )
                        ly = (
                            2.0 * (q1 * q2 + q0 * q3) * mx
                            + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * my
                            + 2.0 * (q2 * q3 - q0 * q1) * mz
                        )
                        gam = np.sqrt(lx * lx + ly * ly)
                        if gam > 0.0:
                            km = dt / (tau_head + dt)
                            # from (lx, ly) to north: (gam + lx, 0, 0, -ly) / norm; near the
                            # opposite direction turn towards it by the 180 degree quaternion
                            if lx > -0.999 * gam:
                                c = km / np.sqrt(2.0 * gam * (gam + lx))
                                e0 = (1.0 - km) + c * (gam + lx)
                                e3 = -c * ly
                            else:
                                e0 = 1.0 - km
                                e3 = km if ly <= 0.0 else -km
                            p0 = e0 * q0 - e3 * q3
                            p1 = e0 * q1 - e3 * q2
                            p2 = e0 * q2 + e3 * q1
                            p3 = e0 * q3 + e3 * q0
                            q0 = p0
                            q1 = p1
                            q2 = p2
                            q3 = p3
                qn = _inv_norm(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
                q0 *= qn
                q1 *= qn
                q2 *= qn
                q3 *= qn
        quat[k, 0] = q0
        quat[k, 1] = q1
        quat[k, 2] = q2
        quat[k, 3] = q3


# --------------------------------------------------------------------------- helpers


def quat_to_mat(quat_nb: np.ndarray) -> np.ndarray:
    """Rotation matrices ``mat_nb`` ((..., 3, 3)) of scalar-first unit quaternions (..., 4)."""
    q = np.asarray(quat_nb, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    m[..., 0, 1] = 2.0 * (x * y - w * z)
    m[..., 0, 2] = 2.0 * (x * z + w * y)
    m[..., 1, 0] = 2.0 * (x * y + w * z)
    m[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    m[..., 1, 2] = 2.0 * (y * z - w * x)
    m[..., 2, 0] = 2.0 * (x * z - w * y)
    m[..., 2, 1] = 2.0 * (y * z + w * x)
    m[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return m


def quat_to_ypr(quat_nb: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (Z-Y-X, rad) of scalar-first quaternions ``q_nb`` (..., 4) -> (..., 3).

    Yaw is wrapped to (-pi, pi]. The same formulas as the filters' own output.
    """
    q = np.asarray(quat_nb, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    yaw = np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    yaw = np.where(yaw <= -np.pi, np.pi, yaw)
    pitch = np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    roll = np.arctan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    return np.stack([yaw, pitch, roll], axis=-1)


def ypr_to_quat(
    yaw: np.ndarray | float, pitch: np.ndarray | float, roll: np.ndarray | float
) -> np.ndarray:
    """Scalar-first quaternions ``q_nb`` (..., 4) of Z-Y-X Euler angles (rad), w >= 0."""
    cy, sy = np.cos(np.asarray(yaw, float) / 2), np.sin(np.asarray(yaw, float) / 2)
    cp, sp = np.cos(np.asarray(pitch, float) / 2), np.sin(np.asarray(pitch, float) / 2)
    cr, sr = np.cos(np.asarray(roll, float) / 2), np.sin(np.asarray(roll, float) / 2)
    q = np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )
    return np.where(q[..., :1] < 0, -q, q)


def initial_attitude(acc_b: np.ndarray, mag_b: np.ndarray | None = None, n: int = 10) -> np.ndarray:
    """The attitude ``q_nb`` (4,) from the mean of the first ``n`` finite samples.

    Roll and pitch from gravity (``acc_b`` is the specific force, FRD: level reads
    (0, 0, -g)), yaw from the magnetometer levelled by them (``atan2(-m_y, m_x)`` of the
    levelled field), or 0 without a magnetometer.
    """
    acc_all = np.asarray(acc_b, dtype=float)
    mag_all = None if mag_b is None else np.asarray(mag_b, dtype=float)
    n = max(int(n), 1)
    # look at the head first (cheap), the whole stream only if the head has nothing usable
    for stop in (min(acc_all.shape[0], 1000 + 100 * n), acc_all.shape[0]):
        acc = acc_all[:stop]
        ok = np.isfinite(acc).all(axis=1) & (np.einsum("ij,ij->i", acc, acc) > 0)
        if ok.any():
            break
    idx = np.flatnonzero(ok)[:n]
    if idx.size == 0:
        raise InsufficientDataError(
            "no finite, non-zero accelerometer sample to set the initial attitude; "
            "check the accelerometer columns of the recording"
        )
    f = acc[idx].mean(axis=0)
    roll = np.arctan2(-f[1], -f[2])
    pitch = np.arctan2(f[0], np.hypot(f[1], f[2]))
    yaw = 0.0
    if mag_all is not None:
        mag = mag_all[: acc.shape[0]]
        okm = ok & np.isfinite(mag).all(axis=1) & (np.einsum("ij,ij->i", mag, mag) > 0)
        idm = np.flatnonzero(okm)[:n]
        if idm.size:
            m = mag[idm].mean(axis=0)
            cr, sr = np.cos(roll), np.sin(roll)
            cp, sp = np.cos(pitch), np.sin(pitch)
            mx_h = m[0] * cp + (m[1] * sr + m[2] * cr) * sp
            my_h = m[1] * cr - m[2] * sr
            yaw = np.arctan2(-my_h, mx_h)
    return ypr_to_quat(yaw, pitch, roll)


def _prepare(acc_b, gyro_b, mag_b, stamp_s, rate_hz, init_samples, max_dt_s, q0_nb):
    acc = np.ascontiguousarray(acc_b, dtype=np.float64)
    gyr = np.ascontiguousarray(gyro_b, dtype=np.float64)
    if acc.ndim != 2 or acc.shape[1] != 3 or gyr.shape != acc.shape:
        raise ValueError(
            f"acc_b and gyro_b must both have shape (N, 3); got {acc.shape} and {gyr.shape}"
        )
    n = acc.shape[0]
    if n == 0:
        raise InsufficientDataError("no IMU samples to estimate the attitude from")
    use_mag = mag_b is not None
    if use_mag:
        mag = np.ascontiguousarray(mag_b, dtype=np.float64)
        if mag.shape != acc.shape:
            raise ValueError(f"mag_b must have shape {acc.shape}; got {mag.shape}")
    if not use_mag:
        mag = np.zeros((1, 3))
    if (stamp_s is None) == (rate_hz is None):
        raise ValueError("give exactly one of stamp_s (N,) seconds or rate_hz")
    if rate_hz is not None:
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be positive and finite; got {rate_hz}")
        stamp = np.zeros(1)
        dt_const = 1.0 / float(rate_hz)
    else:
        stamp = np.ascontiguousarray(stamp_s, dtype=np.float64)
        if stamp.shape != (n,):
            raise ValueError(
                f"stamp_s must be the ({n},) sample times in s; got shape {stamp.shape} "
                "(for a constant rate pass rate_hz=... instead)"
            )
        dt_const = 0.0
    if q0_nb is None:
        q_init = initial_attitude(acc, mag if use_mag else None, init_samples)
    else:
        q_init = np.asarray(q0_nb, dtype=np.float64).reshape(4)
        qn = float(np.linalg.norm(q_init))
        if not (qn > 0 and np.isfinite(qn)):
            raise ValueError(f"q0_nb must be a finite, non-zero quaternion; got {q0_nb!r}")
        q_init = q_init / qn
    if not (max_dt_s > 0):
        raise ValueError(f"max_dt_s must be positive; got {max_dt_s}")
    quat = np.empty((n, 4))
    counts = np.zeros(5, dtype=np.int64)
    return acc, gyr, mag, use_mag, stamp, dt_const, np.ascontiguousarray(q_init), quat, counts


def _gate_bounds(mag: np.ndarray, use_mag: bool, tol: float | None) -> tuple[float, float]:
    """Squared-norm bounds of the magnetic disturbance gate (0, inf: off)."""
    if tol is None or not use_mag:
        return 0.0, np.inf
    if not tol > 0:
        raise ValueError(f"field_rel_tol must be > 0 or None; got {tol}")
    norm = np.sqrt(np.einsum("ij,ij->i", mag, mag))
    good = norm[np.isfinite(norm) & (norm > 0)]
    if good.size == 0:
        return 0.0, np.inf
    ref = float(np.median(good))
    return (ref * max(1.0 - tol, 0.0)) ** 2, (ref * (1.0 + tol)) ** 2


def _check_settings(settings, cls, fn):
    if settings is None:
        return cls()
    if not isinstance(settings, cls):
        raise TypeError(f"{fn}() takes {cls.__name__}, not {type(settings).__name__}")
    return settings


_COUNT_NAMES = ("gyro_not_finite", "acc_not_finite", "mag_not_finite", "gap", "mag_rejected")


def _result(method, use_mag, quat, settings, counts, bias=None) -> AhrsResult:
    return AhrsResult(
        method=method if use_mag else f"{method}-imu",
        quat_nb=quat,
        settings=settings,
        gyro_bias_b=bias,
        used_mag=use_mag,
        counts={k: int(v) for k, v in zip(_COUNT_NAMES, counts, strict=True) if v},
    )


# --------------------------------------------------------------------------- public filters


def madgwick(
    acc_b: np.ndarray,
    gyro_b: np.ndarray,
    mag_b: np.ndarray | None = None,
    stamp_s: np.ndarray | None = None,
    *,
    rate_hz: float | None = None,
    settings: MadgwickSettings | None = None,
    q0_nb: np.ndarray | None = None,
) -> AhrsResult:
    """Madgwick's gradient-descent AHRS over whole arrays (MARG, or IMU-only without mag).

    Args:
        acc_b: (N, 3) specific force, FRD body frame, m/s^2 (level at rest: (0, 0, -g)).
        gyro_b: (N, 3) angular rate, FRD body frame, rad/s.
        mag_b: (N, 3) magnetic field, FRD body frame, tesla (any unit: normalised), or None
            for the IMU-only filter (yaw then starts at 0 and follows the gyro).
        stamp_s: (N,) sample times, s; or give ``rate_hz`` for a constant period.
        rate_hz: constant sample rate, Hz (instead of ``stamp_s``).
        settings: gains (:class:`MadgwickSettings`).
        q0_nb: initial attitude (4,), default :func:`initial_attitude` of the first samples.

    Returns:
        :class:`AhrsResult`; sample 0 holds the initial attitude.
    """
    s = _check_settings(settings, MadgwickSettings, "madgwick")
    if not s.beta >= 0:
        raise ValueError(f"beta must be >= 0; got {s.beta}")
    acc, gyr, mag, use_mag, stamp, dtc, qi, quat, counts = _prepare(
        acc_b, gyro_b, mag_b, stamp_s, rate_hz, s.init_samples, s.max_dt_s, q0_nb
    )
    lo2, hi2 = _gate_bounds(mag, use_mag, s.field_rel_tol)
    _madgwick_kernel(
        acc,
        gyr,
        mag,
        use_mag,
        stamp,
        dtc,
        float(s.beta),
        float(s.max_dt_s),
        qi,
        quat,
        counts,
        lo2,
        hi2,
    )
    return _result("madgwick", use_mag, quat, s, counts)


def mahony(
    acc_b: np.ndarray,
    gyro_b: np.ndarray,
    mag_b: np.ndarray | None = None,
    stamp_s: np.ndarray | None = None,
    *,
    rate_hz: float | None = None,
    settings: MahonySettings | None = None,
    q0_nb: np.ndarray | None = None,
) -> AhrsResult:
    """Mahony's explicit complementary filter over whole arrays (MARG or IMU-only).

    Same arguments as :func:`madgwick`; gains in :class:`MahonySettings`. The result's
    ``gyro_bias_b`` holds the integral term (gyro bias estimate) after every sample.
    """
    s = _check_settings(settings, MahonySettings, "mahony")
    if not (s.kp >= 0 and s.ki >= 0):
        raise ValueError(f"kp and ki must be >= 0; got {s.kp}, {s.ki}")
    acc, gyr, mag, use_mag, stamp, dtc, qi, quat, counts = _prepare(
        acc_b, gyro_b, mag_b, stamp_s, rate_hz, s.init_samples, s.max_dt_s, q0_nb
    )
    b0 = np.ascontiguousarray(np.asarray(s.bias0_b, dtype=np.float64).reshape(3))
    bias = np.empty((acc.shape[0], 3))
    lo2, hi2 = _gate_bounds(mag, use_mag, s.field_rel_tol)
    if s.mag_feedback not in ("field", "heading"):
        raise ValueError(f"mag_feedback must be 'field' or 'heading'; got {s.mag_feedback!r}")
    _mahony_kernel(
        s.mag_feedback == "heading",
        acc,
        gyr,
        mag,
        use_mag,
        stamp,
        dtc,
        float(s.kp),
        float(s.ki),
        float(s.max_dt_s),
        qi,
        b0,
        quat,
        bias,
        counts,
        lo2,
        hi2,
    )
    return _result("mahony", use_mag, quat, s, counts, bias)


def tilt_complementary(
    acc_b: np.ndarray,
    gyro_b: np.ndarray,
    mag_b: np.ndarray | None = None,
    stamp_s: np.ndarray | None = None,
    *,
    rate_hz: float | None = None,
    settings: ComplementarySettings | None = None,
    q0_nb: np.ndarray | None = None,
) -> AhrsResult:
    """Tilt-compensated complementary filter over whole arrays (quaternion form).

    The gyro propagates the attitude; the accelerometer then pulls roll and pitch towards
    gravity (time constant ``tau_tilt_s``) and the magnetometer pulls the heading, about the
    vertical only, towards the tilt-compensated field (``tau_heading_s``). Same arguments
    as :func:`madgwick`.
    """
    s = _check_settings(settings, ComplementarySettings, "tilt_complementary")
    if not (s.tau_tilt_s > 0 and s.tau_heading_s > 0):
        raise ValueError(
            f"tau_tilt_s and tau_heading_s must be > 0; got {s.tau_tilt_s}, {s.tau_heading_s}"
        )
    acc, gyr, mag, use_mag, stamp, dtc, qi, quat, counts = _prepare(
        acc_b, gyro_b, mag_b, stamp_s, rate_hz, s.init_samples, s.max_dt_s, q0_nb
    )
    lo2, hi2 = _gate_bounds(mag, use_mag, s.field_rel_tol)
    _complementary_kernel(
        acc,
        gyr,
        mag,
        use_mag,
        stamp,
        dtc,
        float(s.tau_tilt_s),
        float(s.tau_heading_s),
        float(s.max_dt_s),
        qi,
        quat,
        counts,
        lo2,
        hi2,
    )
    return _result("complementary", use_mag, quat, s, counts)


_METHODS = {"madgwick": madgwick, "mahony": mahony, "complementary": tilt_complementary}


def estimate_attitude(
    imu: ImuData,
    method: Literal["madgwick", "mahony", "complementary"] = "madgwick",
    settings: Settings | None = None,
    *,
    use_mag: bool = True,
    q0_nb: np.ndarray | None = None,
) -> AhrsResult:
    """Run one AHRS over an :class:`~imunav.model.ImuData` stream (its own stamps).

    ``use_mag=False`` (or a stream without magnetometer) runs the IMU-only variant.
    Calibrate the magnetometer first (hard/soft iron) for a meaningful yaw.
    """
    try:
        fn = _METHODS[method]
    except KeyError:
        raise ValueError(f"unknown AHRS method {method!r}; use one of {sorted(_METHODS)}") from None
    mag = imu.mag_b if (use_mag and imu.has_mag) else None
    return fn(imu.acc_b, imu.gyro_b, mag, imu.stamp_s, settings=settings, q0_nb=q0_nb)  # type: ignore[arg-type]


def warm_up() -> None:
    """Compile (or load from the numba cache) every kernel, on a tiny input."""
    n = 4
    acc = np.tile([0.0, 0.0, -9.8], (n, 1))
    gyr = np.full((n, 3), 0.01)
    mag = np.tile([2e-5, 0.0, 4e-5], (n, 1))
    for fn in (madgwick, mahony, tilt_complementary):
        _ = fn(acc, gyr, mag, rate_hz=100.0).yaw
        _ = fn(acc, gyr, None, np.arange(n) * 0.01).ypr
