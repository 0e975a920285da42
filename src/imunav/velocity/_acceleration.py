"""The forward acceleration: acc_x minus the gravity leak and the lever arm's centripetal term."""

from __future__ import annotations

import numpy as np

from .._signals import _fill_nan, _median_dt
from ..model import ImuData
from ..prepare import yaw_rate_squared
from ..units import STANDARD_GRAVITY

__all__ = ["forward_acceleration"]


def forward_acceleration(
    imu: ImuData, pitch_rad: np.ndarray, *, lever_arm_m: float = 0.0,
    w2_rps2: np.ndarray | None = None,
) -> np.ndarray:
    """acc_x minus the gravity leak g*sin(pitch), m/s^2 (N,). NaN samples interpolated.

    In FRD with pitch nose-up positive, a car at rest nose-up reads acc_x = +g sin(pitch)
    (the x row of the body-to-NED rotation has down component -sin(pitch), for any roll).
    With ``lever_arm_m`` = x_c the centripetal -w^2 x_c of an IMU ahead of the rotation
    centre is added back (w = gyro z low-passed at 2 Hz; ``w2_rps2``: that w^2 when already
    computed, :attr:`imunav.prepare.PreparedDrive.w2_rps2`).
    """
    t = np.asarray(imu.stamp_s, float)
    ax, _ = _fill_nan(t, np.asarray(imu.acc_b[:, 0], float))
    out = ax - STANDARD_GRAVITY * np.sin(pitch_rad)
    if lever_arm_m:
        w2 = yaw_rate_squared(imu, _median_dt(t)) if w2_rps2 is None else w2_rps2
        out = out + w2 * lever_arm_m
    return out
