"""Planar car kinematics from speed, yaw-rate and road-grade profiles (pure, vectorised).

A profile is a list of knots; between two knots every channel moves from one value to
the next along a quintic "smootherstep" ``s(u) = 10u^3 - 15u^4 + 6u^5``, so speed and
yaw rate have continuous first and second derivatives. Two knots with equal values are
a hold. When speed and yaw rate ramp together from zero on the same interval their
ratio (the curvature) stays constant: that is how circles are entered.

Frames: navigation NED (true north) on a local tangent plane at the start; the vehicle
frame ``v`` is forward/right/down; the IMU body frame ``b`` is the vehicle frame rotated
by the mounting misalignment. The rotation centre (rear-axle midpoint) moves along the
vehicle's forward axis (no side slip); the suspension pitches with the longitudinal
acceleration and rolls with the lateral one.

Everything is computed on whole arrays. The only integrals (heading from yaw rate,
position from velocity) use the trapezoid rule with the Euler-Maclaurin end correction
``h^2/12 (f'(a) - f'(b))``, exact to fourth order, because the derivatives are known
analytically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import SimParams

__all__ = [
    "Profile",
    "RoadBumps",
    "Kinematics",
    "smooth_knots",
    "smoothstep_coefficients",
    "cumulative_integral",
    "euler_zyx_to_mat",
    "vehicle_kinematics",
]


@dataclass(frozen=True, eq=False)
class Profile:
    """Knots of the vehicle's motion. All arrays have length K >= 2."""

    t_s: np.ndarray
    """(K,) knot times, seconds since the start, strictly increasing, first 0."""
    speed_mps: np.ndarray
    """(K,) forward speed of the rotation centre at each knot, m/s (>= 0)."""
    yaw_rate_radps: np.ndarray
    """(K,) heading rate at each knot, rad/s (clockwise seen from above positive)."""
    grade_rad: np.ndarray
    """(K,) road grade at each knot, rad (uphill positive)."""
    initial_yaw_rad: float = 0.0
    """Heading of the vehicle at t = 0, rad clockwise from true north."""

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


def smoothstep_coefficients(continuity: int) -> np.ndarray:
    """Power-series coefficients (lowest first) of the smoothstep of degree ``2k + 1``
    that rises from 0 to 1 on [0, 1] with its first ``k`` derivatives zero at both ends
    (``k = continuity``; 2 is the smootherstep ``10u^3 - 15u^4 + 6u^5``)."""
    from math import comb

    k = int(continuity)
    c = np.zeros(2 * k + 2)
    for j in range(k + 1):
        c[k + 1 + j] = comb(k + j, j) * comb(2 * k + 1, k - j) * (-1) ** j
    return c


def smooth_knots(
    t: np.ndarray, knot_t: np.ndarray, knot_v: np.ndarray, continuity: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Value and first three time derivatives of the smoothstep knot curve at ``t``
    (:func:`smoothstep_coefficients`; the default 2 is the smootherstep).

    Before the first knot and after the last the value is held.
    """
    if continuity != 2:
        return _smooth_knots_poly(t, knot_t, knot_v, continuity)
    t = np.asarray(t, float)
    kt = np.asarray(knot_t, float)
    kv = np.asarray(knot_v, float)
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
    t0, t1 = kt[i], kt[i + 1]
    v0, v1 = kv[i], kv[i + 1]
    span = t1 - t0
    u = np.clip((t - t0) / span, 0.0, 1.0)
    inside = (t >= t0) & (t <= t1)
    dv = v1 - v0
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    s1 = 30.0 * u**2 * (1.0 - u) ** 2
    s2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    s3 = 60.0 - 360.0 * u + 360.0 * u**2
    f = v0 + dv * s
    f1 = np.where(inside, dv * s1 / span, 0.0)
    f2 = np.where(inside, dv * s2 / span**2, 0.0)
    f3 = np.where(inside, dv * s3 / span**3, 0.0)
    return f, f1, f2, f3


def _smooth_knots_poly(t, knot_t, knot_v, continuity):
    """:func:`smooth_knots` for any smoothstep (the smootherstep keeps its own
    expressions there, so that the default runs stay bit for bit)."""
    from numpy.polynomial import polynomial as P

    if not 2 <= int(continuity) <= 6:
        raise ValueError(f"knot continuity must be 2 to 6, not {continuity}")
    t = np.asarray(t, float)
    kt = np.asarray(knot_t, float)
    kv = np.asarray(knot_v, float)
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
    t0, t1 = kt[i], kt[i + 1]
    span = t1 - t0
    u = np.clip((t - t0) / span, 0.0, 1.0)
    inside = (t >= t0) & (t <= t1)
    dv = kv[i + 1] - kv[i]
    c = smoothstep_coefficients(continuity)
    out = [kv[i] + dv * P.polyval(u, c)]
    for d in range(1, 4):
        c = P.polyder(c)
        out.append(np.where(inside, dv * P.polyval(u, c) / span**d, 0.0))
    return out[0], out[1], out[2], out[3]


def cumulative_integral(t: np.ndarray, f: np.ndarray, df: np.ndarray) -> np.ndarray:
    """Integral of ``f`` from ``t[0]`` to each ``t`` (first axis), given ``df = f'``.

    Trapezoid rule plus the Euler-Maclaurin correction; fourth-order accurate.
    """
    h = np.diff(t)
    if f.ndim > 1:
        h = h.reshape((-1,) + (1,) * (f.ndim - 1))
    step = 0.5 * h * (f[1:] + f[:-1]) + h**2 / 12.0 * (df[:-1] - df[1:])
    out = np.zeros_like(f, dtype=float)
    out[1:] = np.cumsum(step, axis=0)
    return out


def euler_zyx_to_mat(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation ``mat_nb`` from ZYX Euler angles (yaw, then pitch, then roll).

    ``vec_n = mat_nb @ vec_b`` with n = NED and b = FRD.
    """
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    m = np.empty(np.broadcast(yaw, pitch, roll).shape + (3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


@dataclass(frozen=True, eq=False)
class RoadBumps:
    """Vertical motion of the car from the road: ``z(t) = (v / v_ref) sum a_k sin(w_k t + p_k)``
    (down positive), so it grows with speed and vanishes at rest. Derivatives are analytic,
    so the accelerometer feels exactly the motion the truth position shows."""

    amp_m: np.ndarray
    """(K,) displacement amplitudes at the reference speed, m."""
    omega_radps: np.ndarray
    """(K,) angular frequencies, rad/s."""
    phase_rad: np.ndarray
    """(K,) phases, rad."""
    v_ref_mps: float = 10.0
    """Speed at which the amplitudes apply, m/s."""

    @classmethod
    def random(cls, rng: np.random.Generator, rms_accel_mps2: float, *, k: int = 16,
               f_lo_hz: float = 0.8, f_hi_hz: float = 4.0, v_ref_mps: float = 10.0
               ) -> RoadBumps:
        """Random bumps whose vertical acceleration has RMS ``rms_accel_mps2`` at ``v_ref``."""
        om = 2 * np.pi * rng.uniform(f_lo_hz, f_hi_hz, k)
        ph = rng.uniform(0, 2 * np.pi, k)
        w = rng.uniform(0.5, 1.0, k)
        # RMS of sum a_k w_k^2 sin(...) is sqrt(sum a_k^2 w_k^4 / 2)
        c = rms_accel_mps2 / np.sqrt(np.sum((w * om**2) ** 2) / 2.0) if rms_accel_mps2 > 0 else 0.0
        return cls(amp_m=c * w, omega_radps=om, phase_rad=ph, v_ref_mps=v_ref_mps)

    def evaluate(self, t: np.ndarray, v: np.ndarray, v1: np.ndarray, v2: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, z', z'') down, at times ``t`` for the speed ``v`` and its derivatives."""
        z0 = np.zeros_like(t)
        z1 = np.zeros_like(t)
        z2 = np.zeros_like(t)
        for a, om, ph in zip(self.amp_m, self.omega_radps, self.phase_rad, strict=True):
            arg = om * t + ph  # K (~16) components, each a whole-array operation
            sn, cs = np.sin(arg), np.cos(arg)
            z0 += a * sn
            z1 += a * om * cs
            z2 -= a * om * om * sn
        s, s1, s2 = v / self.v_ref_mps, v1 / self.v_ref_mps, v2 / self.v_ref_mps
        return s * z0, s1 * z0 + s * z1, s2 * z0 + 2.0 * s1 * z1 + s * z2


@dataclass(frozen=True, eq=False)
class Kinematics:
    """The true motion at times ``t`` (length N)."""

    t: np.ndarray
    """(N,) seconds since the start."""
    speed_mps: np.ndarray
    """(N,) forward speed of the rotation centre, m/s."""
    accel_mps2: np.ndarray
    """(N,) its time derivative (longitudinal acceleration), m/s^2."""
    yaw_rate_radps: np.ndarray
    """(N,) heading rate of the vehicle, rad/s."""
    vehicle_yaw_rad: np.ndarray
    """(N,) heading of the vehicle's forward axis, rad clockwise from true north,
    unwrapped."""
    vehicle_pitch_rad: np.ndarray
    """(N,) pitch of the vehicle body (road grade plus suspension), rad."""
    vehicle_roll_rad: np.ndarray
    """(N,) roll of the vehicle body (suspension), rad."""
    distance_m: np.ndarray
    """(N,) distance travelled by the rotation centre, m."""
    pos_c_n_m: np.ndarray
    """(N, 3) rotation centre in the local NED tangent plane at the start, m."""
    vel_c_n_mps: np.ndarray
    """(N, 3) its velocity, NED, m/s."""
    mat_nv: np.ndarray
    """(N, 3, 3) rotation from the vehicle frame to NED."""
    omega_v_radps: np.ndarray
    """(N, 3) angular velocity of the vehicle relative to the (local-level) navigation
    frame, in the vehicle frame, rad/s."""
    pos_imu_n_m: np.ndarray
    """(N, 3) IMU position, NED, m."""
    vel_imu_n_mps: np.ndarray
    """(N, 3) IMU velocity, NED, m/s."""
    acc_imu_n_mps2: np.ndarray
    """(N, 3) IMU acceleration (kinematic, not specific force), NED, m/s^2."""


def _matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", m, v)


def vehicle_kinematics(profile: Profile, t: np.ndarray, params: SimParams,
                       bumps: RoadBumps | None = None) -> Kinematics:
    """The true motion of the vehicle and of the IMU at times ``t`` (seconds since start).

    ``t`` must be sorted; the integrals start at ``t[0]`` (which should be 0). ``bumps``
    adds the road's vertical motion to the rotation centre.
    """
    t = np.asarray(t, float)
    kt = profile.t_s
    kc = params.knot_continuity
    v, v1, v2, v3 = smooth_knots(t, kt, profile.speed_mps, kc)
    w, w1, w2, _ = smooth_knots(t, kt, profile.yaw_rate_radps, kc)
    g, g1, g2, _ = smooth_knots(t, kt, profile.grade_rad, kc)

    yaw = profile.initial_yaw_rad + cumulative_integral(t, w, w1)
    dist = cumulative_integral(t, v, v1)

    # suspension: pitch with the forward acceleration, roll away from the turn
    kp = params.pitch_per_accel_rad
    kr = params.roll_per_lateral_accel_rad
    a_lat = v * w
    a_lat1 = v1 * w + v * w1
    a_lat2 = v2 * w + 2.0 * v1 * w1 + v * w2
    th = g + kp * v1
    th1 = g1 + kp * v2
    th2 = g2 + kp * v3
    ph = -kr * a_lat
    ph1 = -kr * a_lat1
    ph2 = -kr * a_lat2
    ps1, ps2 = w, w1

    # angular velocity of the body from the ZYX Euler rates, and its derivative
    sth, cth = np.sin(th), np.cos(th)
    sph, cph = np.sin(ph), np.cos(ph)
    om = np.stack(
        [
            ph1 - ps1 * sth,
            th1 * cph + ps1 * sph * cth,
            ps1 * cph * cth - th1 * sph,
        ],
        axis=1,
    )
    om1 = np.stack(
        [
            ph2 - ps2 * sth - ps1 * cth * th1,
            th2 * cph - th1 * sph * ph1 + ps2 * sph * cth
            + ps1 * (cph * ph1 * cth - sph * sth * th1),
            ps2 * cph * cth - ps1 * (sph * ph1 * cth + cph * sth * th1)
            - th2 * sph - th1 * cph * ph1,
        ],
        axis=1,
    )

    # rotation centre: velocity along the road (heading, grade), NED
    cy, sy = np.cos(yaw), np.sin(yaw)
    cg, sg = np.cos(g), np.sin(g)
    dirn = np.stack([cy * cg, sy * cg, -sg], axis=1)
    ddirn = np.stack(
        [-sy * cg * w - cy * sg * g1, cy * cg * w - sy * sg * g1, -cg * g1], axis=1
    )
    vel_c = v[:, None] * dirn
    acc_c = v1[:, None] * dirn + v[:, None] * ddirn
    pos_c = cumulative_integral(t, vel_c, acc_c)
    if bumps is not None and bumps.amp_m.size and np.any(v > 0):
        z, z1, z2 = bumps.evaluate(t, v, v1, v2)
        pos_c[:, 2] += z
        vel_c[:, 2] += z1
        acc_c[:, 2] += z2

    # IMU at the lever arm r = (x, 0, 0) in the vehicle frame
    mat_nv = euler_zyx_to_mat(yaw, th, ph)
    r = np.array([params.lever_arm_x_m, 0.0, 0.0])
    rr = np.broadcast_to(r, om.shape)
    wxr = np.cross(om, rr)
    acc_rel_v = np.cross(om1, rr) + np.cross(om, wxr)
    pos_imu = pos_c + mat_nv @ r
    vel_imu = vel_c + _matvec(mat_nv, wxr)
    acc_imu = acc_c + _matvec(mat_nv, acc_rel_v)

    return Kinematics(
        t=t,
        speed_mps=v,
        accel_mps2=v1,
        yaw_rate_radps=w,
        vehicle_yaw_rad=yaw,
        vehicle_pitch_rad=th,
        vehicle_roll_rad=ph,
        distance_m=dist,
        pos_c_n_m=pos_c,
        vel_c_n_mps=vel_c,
        mat_nv=mat_nv,
        omega_v_radps=om,
        pos_imu_n_m=pos_imu,
        vel_imu_n_mps=vel_imu,
        acc_imu_n_mps2=acc_imu,
    )
