"""Heading from the magnetometer and the gyro, fused, and scored against the GPS course.

Conventions: radians inside, NED, yaw clockwise from north, of the IMU's x axis. Every
``yaw_*`` series is **magnetic** heading, **unwrapped** (continuous, may leave (-pi, pi]);
wrap with :func:`imunav.units.wrap_rad` for display. True heading = magnetic + declination.

Estimates (see ``docs/heading.md`` for the equations):

* magnetometer yaw ``psi_m = atan2(-m_y, m_x)`` (FRD), raw and calibrated, optionally
  tilt-compensated with roll/pitch (:func:`imunav.calibration.level_field`);
* gyro yaw ``psi_g(t) = psi_m(t0) + int (omega_z - b) dt`` (trapezoid on the real, non-
  uniform stamps; ``b`` from the stationary seconds; across gaps longer than
  ``max_gap_s`` the rate is not integrated and the heading change is taken from the
  magnetometer, :func:`reanchor_after_gaps`);
* complementary filter ``psi_cf = LP(psi_m) + HP(psi_g) = psi_g + LP(psi_m - psi_g)``
  with one cut-off (first-order or Butterworth, causal or zero-phase), and the lab's
  two-cut-off weighted form;
* adaptive complementary filter: ``psi_acf = psi_g + LP_w(psi_m - psi_g)`` where ``LP_w``
  is the normalised weighted low-pass ``LP(w e) / LP(w)`` and ``w`` is 0 on samples whose
  corrected field is disturbed (horizontal magnitude off the calibrated circle, total
  field and dip for 3-D calibrations, or the magnetometer turning at a different rate
  than the gyro): the gyro carries the heading through disturbances;
* truth from GPS: course over ground where the speed exceeds ``min_speed_mps``; every
  estimate is interpolated to the GPS times on its unwrapped series (angle-safe) and
  scored in true north (RMS, mean, std of the wrapped difference), after removing the
  GPS puck's latency found from the turns (:func:`gps_latency`; raw-stamp score kept);
* the IMU's mounting yaw offset, estimated on straight segments against the GPS course
  on the first part of the drive and scored on the rest (and in-sample, labelled so).
"""

from __future__ import annotations

from ._complementary import (
    adaptive_complementary,
    complementary,
    complementary_two_cutoff,
    disturbance_weights,
)
from ._estimate import AUTO_CUTOFFS_HZ as AUTO_CUTOFFS_HZ
from ._estimate import (
    HeadingResult,
    HeadingSettings,
    estimate_headings,
)
from ._score import (
    GpsCourse,
    HeadingScore,
    gps_course,
    gps_latency,
    heading_error_vs_course,
    interp_angle,
    mounting_offset,
    score_heading,
)
from ._yaw import (
    gyro_bias_from_stationary,
    gyro_yaw,
    mag_yaw,
    nominal_rate,
    reanchor_after_gaps,
)

__all__ = [
    "HeadingSettings",
    "HeadingScore",
    "HeadingResult",
    "GpsCourse",
    "mag_yaw",
    "gyro_yaw",
    "gyro_bias_from_stationary",
    "reanchor_after_gaps",
    "complementary",
    "complementary_two_cutoff",
    "adaptive_complementary",
    "disturbance_weights",
    "gps_course",
    "interp_angle",
    "score_heading",
    "heading_error_vs_course",
    "mounting_offset",
    "gps_latency",
    "estimate_headings",
    "nominal_rate",
]
