"""GPS velocity and course over ground from the UTM track.

Central differences on the GPS clock over fixes that actually moved (repeated fixes, which
a 1 Hz puck emits when it has no new solution, are dropped first); gaps longer than
``max_gap_s`` break the differencing. Where RMC/VTG speed and course were recorded they are
kept alongside.

Frames: ``vel_e``/``vel_n`` are ENU-style east/north components in the UTM grid (m/s);
``course_rad`` is clockwise from grid north. The difference between grid north and true
north (meridian convergence, ~1.3 deg at the edge of zone 19 in Boston) is corrected with
pyproj so that the course is clockwise from **true** north.

The GPS latency (how late the puck's stamps are on the IMU clock) is estimated here, once,
for every module (:func:`estimate_gps_latency`): from the forward acceleration against the
GPS speed (:func:`latency_from_speed`) and from the gyro yaw against the GPS course
(:func:`latency_from_course`), each with a block-jackknife uncertainty, combined by inverse
variance. The course signal alone is biased low by the antenna's lever arm: in a turn the
course of an antenna ``x_a`` ahead of the rotation centre leads the heading by
``x_a w / v``, which looks like a GPS that is ``x_a / v`` early (on the Ruggles drive
0.37 s from the course alone, 0.66 +/- 0.09 s from the speed; with the lever-arm term
fitted the course gives 0.62 +/- 0.03 s and the antenna 1.1 m ahead of the rotation
centre; combined 0.62 +/- 0.03 s). So the lever-arm term
is always fitted with the course.

Speed: the search over ~150 lags and the 8 leave-one-block-out jackknife estimates of both
signals come from one compiled pass over (fixes x lags) per signal: it interpolates the
IMU at every lagged fix time (numpy's interpolation, bit for bit, walking the index) and
accumulates the sums the estimates need per block; each subset's estimate is then its
blocks' sums plus the few terms its hole changes (see ``_speed_latency_jackknife``,
``_course_latency_jackknife``). 25,000 fixes over 1,000,000 IMU samples: ~0.1 s (was
~2.7 s when each subset was solved again; the same numbers to ~1e-13 s, see
tests/test_gpsvel_speed_oracle.py and benchmarks/bench_gps.py).
"""

from __future__ import annotations

from ._latency import (
    GpsLatency,
    antenna_from_course,
    estimate_gps_latency,
    latency_from_course,
    latency_from_speed,
)
from ._velocity import (
    GpsVelocity,
    gps_speed_at,
    gps_velocity,
)

__all__ = [
    "GpsVelocity",
    "gps_velocity",
    "gps_speed_at",
    "GpsLatency",
    "estimate_gps_latency",
    "latency_from_speed",
    "latency_from_course",
    "antenna_from_course",
]
