"""Settings of the simulator: vehicle geometry, sensor errors, GPS errors.

Defaults: the VectorNav VN-100 datasheet for the IMU (noise densities, in-run bias
stability) plus the vibration of a running car engine, and a consumer USB GPS puck
(CEP about 2.5 m) at 1 Hz. Every field says its unit; densities are per square root of
hertz, so the white-noise standard deviation of one sample at rate ``f`` is
``density * sqrt(f)`` (the Allan-deviation convention: ``sigma(tau) = N / sqrt(tau)``).

The magnetometer distortion model is

    m_meas_b = soft_iron @ m_true_b + hard_iron_t + noise

with ``m_true_b`` the Earth field rotated into the body frame. A calibration that
recovers ``(soft_iron, hard_iron_t)`` corrects with ``soft_iron^-1 @ (m_meas_b - hard_iron_t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..units import STANDARD_GRAVITY, TESLA_PER_GAUSS

__all__ = ["SimParams", "BOSTON_LAT_DEG", "BOSTON_LON_DEG", "DEFAULT_START_STAMP_S"]

BOSTON_LAT_DEG = 42.3371
"""Start latitude of the default runs (Ruggles, Boston), degrees north."""
BOSTON_LON_DEG = -71.0895
"""Start longitude of the default runs, degrees east (west negative)."""
DEFAULT_START_STAMP_S = 1711303183.227
"""2024-03-24 17:59:43.227 UTC: the start of the default runs, UNIX seconds."""

_DEG = math.pi / 180.0
_G_MG = STANDARD_GRAVITY * 1e-3  # one milli-g in m/s^2


def _default_soft_iron() -> np.ndarray:
    # The Ruggles car's circles show an ellipse of axis ratio ~1.12 and a mean radius of
    # ~0.18 gauss where the WMM horizontal field is 0.206 gauss: the body's steel
    # attenuates the horizontal field, more across than along the car.
    return np.array(
        [
            [0.92, 0.04, 0.01],
            [0.04, 0.83, -0.02],
            [0.01, -0.02, 0.95],
        ]
    )


def _default_hard_iron() -> np.ndarray:
    # About what the Ruggles 2024 car shows: a 0.16 gauss horizontal offset and a large
    # vertical one (the unit sits near the car's steel).
    return np.array([0.14, 0.07, -0.60]) * TESLA_PER_GAUSS


@dataclass(frozen=True)
class SimParams:
    """Everything the simulator can vary besides the scenario and the seed.

    Use :func:`dataclasses.replace` to change a field:
    ``replace(SimParams(), lever_arm_x_m=0.0)``.
    """

    # -- place and time --------------------------------------------------------------
    start_lat_deg: float = BOSTON_LAT_DEG
    """Latitude of the rotation centre at t = 0, degrees north."""
    start_lon_deg: float = BOSTON_LON_DEG
    """Longitude of the rotation centre at t = 0, degrees east."""
    start_alt_m: float = 10.5
    """Altitude above mean sea level at t = 0, m."""
    start_stamp_s: float = DEFAULT_START_STAMP_S
    """UNIX time of the first IMU sample, s."""

    # -- geometry --------------------------------------------------------------------
    lever_arm_x_m: float = 1.2
    """How far the IMU sits ahead of the rotation centre (rear-axle midpoint) along the
    vehicle's x axis, m. It feels ``-w^2 x`` along x and ``w' x`` across in a turn."""
    mount_yaw_rad: float = 1.5 * _DEG
    """Mounting misalignment: yaw of the IMU body x axis relative to the vehicle's
    forward axis, rad (clockwise seen from above positive)."""
    mount_pitch_rad: float = 0.0
    """Mounting pitch of the IMU relative to the vehicle, rad (nose up positive)."""
    mount_roll_rad: float = 0.0
    """Mounting roll of the IMU relative to the vehicle, rad (right side down positive)."""
    gps_lever_arm_b_m: tuple[float, float, float] = (0.3, 0.0, -1.4)
    """GPS antenna position relative to the rotation centre in the vehicle frame
    (forward, right, down), m. The default is on the roof above the rear seats."""
    pitch_per_accel_rad: float = 0.3 * _DEG
    """Suspension pitch per m/s^2 of forward acceleration (squat under acceleration is
    nose up, dive under braking nose down), rad per m/s^2."""
    roll_per_lateral_accel_rad: float = 0.4 * _DEG
    """Suspension roll per m/s^2 of lateral (centripetal) acceleration; the body rolls
    to the outside of the turn, rad per m/s^2."""

    road_roughness_mps2: float = 0.45
    """RMS vertical acceleration the road gives the car at 10 m/s (proportional to the
    speed, zero at rest), m/s^2; 0 for a glass-smooth road. The Ruggles drive shows an
    accelerometer z standard deviation of 0.37 m/s^2."""

    # -- IMU timing ------------------------------------------------------------------
    stamp_jitter_s: float = 0.0006
    """Standard deviation of the host's stamp jitter around the nominal period, s
    (the Ruggles VN-100 at 40 Hz shows about 0.8 ms). Stamps stay strictly increasing;
    the samples are taken at the stamps."""
    receive_delay_s: float = 0.0006
    """Mean delay from a message's header stamp to its bag receive (log) time, s (the
    Ruggles bags show 0.6-0.7 ms); exponentially distributed per message, so the receive
    times stay in order. ``stamp_s`` is the header clock."""

    # -- gyroscope (VN-100 datasheet) -------------------------------------------------
    gyro_noise_density: float = 0.0035 * _DEG
    """Angle random walk: gyro white-noise density, rad/s/sqrt(Hz) (0.0035 deg/s/sqrt(Hz))."""
    gyro_bias_instability: float = 10.0 * _DEG / 3600.0
    """In-run bias stability, modelled as a first-order Gauss-Markov process with this
    standard deviation, rad/s (10 deg/h)."""
    gyro_bias_corr_time_s: float = 300.0
    """Correlation time of that Gauss-Markov bias, s."""
    gyro_rate_random_walk: float = 5.0e-7
    """Rate random walk of the gyro bias, rad/s/sqrt(s)."""
    gyro_turn_on_bias_sigma: float = 0.02 * _DEG
    """Standard deviation of the constant turn-on bias drawn per run and axis, rad/s."""
    gyro_scale_sigma: float = 0.001
    """Standard deviation of the per-axis scale-factor error drawn per run
    (``meas = (1 + s) true + bias + noise``), dimensionless."""
    gyro_vibration_rms: float = 6.0e-4
    """Extra white noise while the engine runs (scenario ``engine_on``), rad/s RMS per
    sample (the Ruggles car idling shows about 8e-4 rad/s in total)."""
    include_earth_rate: bool = True
    """Add the Earth's rotation (15 deg/h) and the transport rate to the gyro truth."""
    knot_continuity: int = 2
    """How many derivatives of speed, yaw rate and grade are continuous at the profile's
    knots: 2, the smootherstep ``10u^3 - 15u^4 + 6u^5``, or 3-6, the smoothstep of degree
    ``2k + 1``. The suspension pitches with the acceleration, so with 2 the pitch rate's
    own rate of change (the jerk's) jumps at every knot, and so does the force of the
    IMU's lever arm: a kink between samples that no mechanisation of 40 Hz samples
    integrates to better than about 2 mm in a minute of turns. The noise-free
    mechanisation test uses 4 (the gyro then has four continuous derivatives)."""

    # -- accelerometer (VN-100 datasheet) --------------------------------------------
    acc_noise_density: float = 0.14 * _G_MG
    """Velocity random walk: accelerometer white-noise density, m/s^2/sqrt(Hz)
    (0.14 mg/sqrt(Hz))."""
    acc_bias_instability: float = 0.04 * _G_MG
    """In-run bias stability (Gauss-Markov standard deviation), m/s^2 (0.04 mg)."""
    acc_bias_corr_time_s: float = 300.0
    """Correlation time of the accelerometer Gauss-Markov bias, s."""
    acc_random_walk: float = 2.0e-5
    """Random walk of the accelerometer bias, m/s^2/sqrt(s)."""
    acc_turn_on_bias_sigma: float = 0.03
    """Standard deviation of the constant turn-on bias per run and axis, m/s^2."""
    acc_scale_sigma: float = 0.003
    """Standard deviation of the accelerometer's per-axis scale-factor error per run."""
    acc_vibration_rms: float = 0.02
    """Extra white noise while the engine runs, m/s^2 RMS per sample (the Ruggles car
    idling shows 0.015-0.03 m/s^2 in total)."""

    # -- magnetometer ----------------------------------------------------------------
    mag_noise_rms_t: float = 1.5e-3 * TESLA_PER_GAUSS
    """White noise of one magnetometer sample, tesla RMS per axis (1.5 mGauss)."""
    hard_iron_t: np.ndarray = field(default_factory=_default_hard_iron)
    """(3,) hard-iron offset in the body frame, tesla (default 0.14, 0.07, -0.60 gauss)."""
    soft_iron: np.ndarray = field(default_factory=_default_soft_iron)
    """(3, 3) soft-iron matrix S in ``m_meas = S m_true + h`` (dimensionless)."""
    mag_disturbance_t: float = 0.0
    """Amplitude of local magnetic disturbances along the route (steel, power lines,
    parked cars), tesla per axis; 0 disables them. They are a smooth random field of the
    distance travelled, added in the navigation frame. 2.6e-6 (0.026 gauss) gives the
    driving loop the spread of the corrected field radius of the Ruggles drive (std 0.029
    gauss against 0.003 without)."""
    mag_disturbance_length_m: float = 30.0
    """Correlation length of those disturbances along the route, m."""

    # -- the unit's own yaw/pitch/roll -----------------------------------------------
    ypr_yaw_error_sigma_rad: float = 4.0 * _DEG
    """Slowly varying error of the unit's own yaw (Gauss-Markov standard deviation), rad.
    The unit's yaw is relative to magnetic north."""
    ypr_yaw_heading_error_rad: float = 3.0 * _DEG
    """Amplitude of the unit's heading-dependent yaw error, rad: ``A sin(yaw_mag + p)``
    with a random phase ``p`` per run (what residual hard iron does to a compass)."""
    ypr_tilt_error_sigma_rad: float = 0.3 * _DEG
    """Slowly varying error of the unit's own pitch and roll, rad."""
    ypr_accel_coupling: float = 0.1
    """Fraction of the non-gravity acceleration the unit's attitude filter mistakes for a
    tilt: pitch error ``+c a_x / g``, roll error ``-c a_y / g`` (low-passed with
    ``ypr_accel_time_s``). Cars see 1-2 degrees in braking and turns."""
    ypr_accel_time_s: float = 2.0
    """Time constant of that coupling, s."""
    ypr_error_corr_time_s: float = 60.0
    """Correlation time of those errors, s."""
    ypr_white_rad: float = 0.01 * _DEG
    """White noise of the unit's own yaw/pitch/roll per sample, rad."""

    # -- GPS (consumer puck) ---------------------------------------------------------
    gps_rate_hz: float = 1.0
    """GPS fix rate, Hz (fixes at whole multiples of the period, UTC)."""
    gps_white_sigma_m: float = 0.1
    """White part of the horizontal position error, m per axis (consumer pucks are
    smooth from fix to fix: the second differences of the Ruggles drive's fixes are
    0.7 m, of which the car's own motion explains most)."""
    gps_walk_sigma_m: float = 2.1
    """Slowly varying part of the horizontal error (Gauss-Markov standard deviation), m
    per axis. With the white part the CEP is ``1.1774 * hypot(white, walk)`` ~ 2.5 m."""
    gps_corr_time_s: float = 300.0
    """Correlation time of the slowly varying GPS error, s."""
    gps_vertical_factor: float = 1.6
    """Vertical error standard deviation relative to the horizontal one."""
    gps_speed_sigma_mps: float = 0.05
    """Noise of the puck's Doppler velocity (RMC speed and course), m/s per axis."""
    gps_latency_s: float = 0.0
    """Delay from the fix's time of validity (whole UTC second) to its stamp, s. Real
    pucks show 0.1-0.3 s; the truth of a fix is at its time of validity."""
    gps_fix_quality: int = 1
    """GGA fix quality reported (1 GPS, 2 DGPS/SBAS)."""
    gps_hdop: float = 1.2
    """Typical HDOP; it varies slowly around this value."""
    gps_num_sats: int = 8
    """Typical number of satellites used."""
    gps_dropout_prob: float = 0.0
    """Probability that a single fix is missing, independently per fix."""
    gps_outages: tuple[tuple[float, float], ...] = ()
    """Outages as (start, length) in seconds since the first IMU sample."""
    gps_outage_mode: str = "drop"
    """What the puck sends during an outage: 'drop' (nothing) or 'no_fix' (a fix with
    quality 0, no position (NaN), as GGA sentences with empty fields)."""
    gps_repeat_prob: float = 0.0
    """Probability that a fix repeats the previous position (the puck had no new
    solution), independently per fix (the Ruggles puck repeats 12 % of its fixes)."""
    gps_jump_prob: float = 0.0
    """Probability that a fix carries a multipath jump, independently per fix (0: none)."""
    gps_jump_m: float = 15.0
    """Standard deviation of a multipath jump per horizontal axis, m."""
    gps_static_hold_mps: float = 0.2
    """Below this antenna speed the puck holds its position (static hold: the fixes repeat
    exactly while the car stands, as the Ruggles puck does), m/s; 0 disables it."""
    quantize: bool = True
    """Round every output to the resolution of the VN-100 ``$VNYMR`` and NMEA
    sentences (so that every file format carries the same numbers)."""

    def __post_init__(self) -> None:
        from ..errors import ImunavError

        if self.gps_outage_mode not in ("drop", "no_fix"):
            raise ImunavError(f"gps_outage_mode must be 'drop' or 'no_fix', not "
                              f"{self.gps_outage_mode!r}")
        object.__setattr__(self, "hard_iron_t", np.asarray(self.hard_iron_t, float).reshape(3))
        object.__setattr__(self, "soft_iron", np.asarray(self.soft_iron, float).reshape(3, 3))
        object.__setattr__(
            self, "gps_lever_arm_b_m", tuple(float(x) for x in self.gps_lever_arm_b_m)
        )
        bad = [name for name in self.__dataclass_fields__
               if isinstance(getattr(self, name), float) and not math.isfinite(getattr(self, name))]
        bad += [name for name in ("hard_iron_t", "soft_iron")
                if not np.all(np.isfinite(getattr(self, name)))]
        if bad:
            raise ImunavError(f"SimParams: {', '.join(bad)} must be finite numbers")
        negative = [name for name in self.__dataclass_fields__
                    if (name.endswith(("_sigma", "_sigma_m", "_sigma_rad", "_rms", "_rms_t",
                                       "_density", "_instability", "_walk", "_mps2",
                                       "_time_s", "_jitter_s", "_disturbance_t"))
                        or name.startswith("gps_") and name.endswith("_m"))
                    and name != "gps_lever_arm_b_m"
                    and isinstance(getattr(self, name), float) and getattr(self, name) < 0]
        if negative:
            raise ImunavError(f"SimParams: {', '.join(negative)} cannot be negative")
        for name in ("gps_dropout_prob", "gps_repeat_prob", "gps_jump_prob"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ImunavError(f"SimParams: {name} must be in [0, 1)")
        if self.gps_rate_hz <= 0:
            raise ImunavError("SimParams: gps_rate_hz must be positive")
        if abs(np.linalg.det(self.soft_iron)) < 1e-9:
            raise ImunavError("SimParams: soft_iron must be invertible")

    def to_json(self) -> dict:
        """Every field as JSON-ready values (arrays as lists)."""
        out: dict = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[name] = v
        return out
