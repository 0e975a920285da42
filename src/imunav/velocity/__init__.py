"""Forward velocity from the accelerometer, made to agree with GPS; the lab's dynamics check.

The forward specific force of a car-mounted IMU (FRD, x forward) is

    acc_x = X'' + g sin(pitch) - w^2 x_c + bias

(``X''`` the forward acceleration, the gravity leak on a slope, the centripetal term of
an IMU mounted ``x_c`` ahead of the rotation centre, and the sensor bias). Integrated
naively it drifts to tens of m/s within minutes. :func:`forward_velocity` removes the
gravity leak with the pitch (the unit's own pitch, or an accelerometer/gyro complementary
pitch), then the bias with one of three methods:

``"lab"``
    the mean of each stationary period subtracted from the moving segment that follows it
    (what the lab handout asks for);
``"interp"``
    the bias interpolated linearly in time between stationary periods, and each moving
    segment between two stops closed so that the velocity is zero at both ends (a
    zero-velocity update spread over the segment);
``"gps_ls"``
    a piecewise-constant bias (knots every ``gps_segment_s``), optionally a scale factor,
    fitted by linear least squares to the GPS speed and to zero at detected stops, with a
    small penalty on bias jumps so that gaps in GPS are bridged.

``"auto"`` picks ``gps_ls`` when there is GPS and ``interp`` otherwise. GPS stamps that
lag the IMU clock are detected and corrected (the shared
:func:`imunav.gpsvel.estimate_gps_latency`, also used for the heading). Scores against
GPS speed are reported; for ``gps_ls`` they are in-sample (the GPS was used): on the
Ruggles drive 0.38 m/s in-sample, about 1.0 m/s on GPS fixes held out in blocks.

:func:`dynamics_check` is the lab's check of the lateral acceleration against yaw rate
times speed, with the IMU's lever arm fitted; :func:`forward_velocity_with_lever_arm`
iterates the two. See ``docs/velocity.md`` for the equations and measured numbers.

Everything is vectorised over whole arrays (cumulative sums, ``cumulative_trapezoid``,
``np.interp``, sparse least squares).
"""

from __future__ import annotations

from ._acceleration import (
    forward_acceleration,
)
from ._dynamics import (
    DynamicsChannels,
    DynamicsResult,
    DynamicsSettings,
    dynamics_channels,
    dynamics_check,
)
from ._forward import (
    forward_velocities,
    forward_velocity,
)
from ._lever_arm import (
    forward_velocity_with_lever_arm,
)
from ._pitch import (
    pitch_from_imu,
)
from ._score import (
    estimate_gps_lag,
    moving_mean_speed_mps,
    score_vs_gps,
)
from ._settings import (
    VelocityResult,
    VelocityScore,
    VelocitySettings,
)

__all__ = [
    "moving_mean_speed_mps",
    "VelocitySettings",
    "VelocityResult",
    "VelocityScore",
    "DynamicsSettings",
    "DynamicsResult",
    "forward_velocity",
    "forward_velocities",
    "forward_acceleration",
    "pitch_from_imu",
    "score_vs_gps",
    "estimate_gps_lag",
    "dynamics_check",
    "DynamicsChannels",
    "dynamics_channels",
    "forward_velocity_with_lever_arm",
]
