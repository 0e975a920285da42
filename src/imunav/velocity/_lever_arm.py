"""The forward velocity and the lever arm iterated together (:func:`forward_velocity_with_lever_arm`)."""

from __future__ import annotations

import warnings

import numpy as np

from ..model import GpsData, ImuData
from ..prepare import PreparedDrive
from ._dynamics import DynamicsResult, DynamicsSettings, dynamics_channels, dynamics_check
from ._forward import _prepare
from ._settings import VelocityResult, VelocitySettings

__all__ = ["forward_velocity_with_lever_arm"]


def _next_lever_arm(seen: list[tuple[float, float]]) -> float:
    """The next x_c to try, from the (x_c used, x_c fitted) pairs so far.

    The fitted x_c is close to an affine function of the one used (the velocity is linear
    in the centripetal correction, and the fit linear in the velocity), so the fixed point
    is where the secant through the last two pairs meets the diagonal: on the simulated
    and the Ruggles drives one such step lands within 1e-4 m of it, where plain
    substitution (contracting by ~0.1 a step) needs three more passes. A plain step
    when there is only one pair or the secant does not contract."""
    x_used, x_fit = seen[-1]
    if len(seen) < 2:
        return x_fit
    x0, f0 = seen[-2]
    if x_used == x0:
        return x_fit
    slope = (x_fit - f0) / (x_used - x0)  # d(fitted)/d(used)
    if not np.isfinite(slope) or abs(slope) >= 0.9:
        return x_fit
    return x_fit + slope * (x_fit - x_used) / (1.0 - slope)


def forward_velocity_with_lever_arm(
    imu: ImuData,
    gps: GpsData | None = None,
    settings: VelocitySettings | None = None,
    *,
    dynamics: DynamicsSettings | None = None,
    iterations: int = 4,
    tol_m: float = 0.005,
    drive: PreparedDrive | None = None,
) -> tuple[VelocityResult, DynamicsResult]:
    """Forward velocity and lever arm together: alternate :func:`forward_velocity` (with
    the centripetal term of the current x_c removed) and :func:`dynamics_check` (x_c
    from that velocity) until x_c changes by less than ``tol_m``.

    Without the correction the centripetal -w^2 x_c in acc_x makes the integrated speed
    low after every turn, which in turn biases x_c low (on the simulated drive: 1.07 m
    for a true 1.2 m, velocity RMS 0.15 m/s; iterated: 1.21 m and 0.10 m/s).

    ``drive``: the prepared drive of ``imu`` and ``gps`` (see :func:`forward_velocity`).
    """
    s = settings or VelocitySettings()
    ds = dynamics or DynamicsSettings()
    prep = _prepare(imu, gps, s, drive)  # what does not depend on x_c, once
    channels = dynamics_channels(imu, ds.lowpass_hz)  # the IMU side of every check, once
    vel = prep.solve(s.lever_arm_m)
    dyn = dynamics_check(imu, vel.v_mps, ds, channels=channels)
    x_c = s.lever_arm_m
    seen: list[tuple[float, float]] = []  # (x_c used, x_c fitted from that velocity)
    for _ in range(max(iterations, 0)):
        if not np.isfinite(dyn.x_c_m) or abs(dyn.x_c_m - x_c) < tol_m:
            break
        seen.append((x_c, dyn.x_c_m))
        x_c = _next_lever_arm(seen)
        del vel, dyn  # (not kept alive during the next pass: 5 arrays of N)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # already warned once
            vel = prep.solve(x_c)  # (its notes are the first pass's: none depends on x_c)
        dyn = dynamics_check(imu, vel.v_mps, ds, channels=channels)
    return vel, dyn
