"""The forward acceleration: acc_x minus the gravity leak and the lever arm's centripetal term."""

from __future__ import annotations

import numpy as np

from .._memo import RecordMemo
from .._signals import _fill_nan, _lowpass, _median_dt
from ..model import ImuData
from ..units import STANDARD_GRAVITY

__all__ = ["forward_acceleration"]


def forward_acceleration(
    imu: ImuData, pitch_rad: np.ndarray, *, lever_arm_m: float = 0.0
) -> np.ndarray:
    """acc_x minus the gravity leak g*sin(pitch), m/s^2 (N,). NaN samples interpolated.

    In FRD with pitch nose-up positive, a car at rest nose-up reads acc_x = +g sin(pitch)
    (the x row of the body-to-NED rotation has down component -sin(pitch), for any roll).
    With ``lever_arm_m`` = x_c the centripetal -w^2 x_c of an IMU ahead of the rotation
    centre is added back (w = gyro z low-passed at 2 Hz).
    """
    t = np.asarray(imu.stamp_s, float)
    ax, _ = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))
    out = ax - STANDARD_GRAVITY * np.sin(pitch_rad)
    if lever_arm_m:
        out = out + _yaw_rate_squared(imu, t, _median_dt(t)) * lever_arm_m
    return out


def _yaw_rate_squared(imu: ImuData, t: np.ndarray, dt: float) -> np.ndarray:
    """(N,) w^2 of the centripetal term, w = gyro z low-passed at 2 Hz, (rad/s)^2
    (read-only, cached per recording: the velocity and the dead reckoning both ask)."""
    src = (imu.stamp_s, imu.gyro_b)
    hit = _W2_CACHE.get(imu, float(dt), src)
    if hit is not RecordMemo.MISSING:
        return hit
    w = _lowpass(_fill_nan(t, np.asarray(imu.gyro_b[:, 2], float))[0], 2.0, dt)
    w2 = w * w
    w2.flags.writeable = False
    _W2_CACHE.put(imu, float(dt), src, w2)
    return w2


_W2_CACHE = RecordMemo()
"""ImuData -> {dt: (source arrays, w^2)} for :func:`_yaw_rate_squared`."""
