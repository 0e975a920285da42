"""Settings and results of the forward velocity."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..stationary import StationarySettings

__all__ = ["VelocitySettings", "VelocityResult", "VelocityScore"]


Method = Literal["auto", "lab", "interp", "gps_ls"]
PitchSource = Literal["auto", "none", "ypr", "acc", "gps"]


@dataclass(frozen=True)
class VelocitySettings:
    """How the forward velocity is estimated."""

    method: Method = "auto"
    """Bias removal: 'lab', 'interp', 'gps_ls' or 'auto' (gps_ls with GPS, else interp)."""
    pitch_source: PitchSource = "auto"
    """Pitch for the gravity leak g*sin(pitch): the unit's own pitch ('ypr'), the IMU's
    accelerometer at stops plus its gyro between them ('acc'), a GPS-aided complementary
    pitch ('gps', see :func:`pitch_from_imu`), none, or 'auto'. On the Ruggles drive the
    VN-100's own pitch, into which its filter lets the car's acceleration leak,
    made lab and interp worse than no correction at all, and the IMU-only 'acc' pitch drifted
    with the gyro between stops minutes apart. 'auto' is 'gps' for 'gps_ls' (best on
    that drive: 0.36 m/s RMS against 1.0 without) and 'none' for 'lab' and 'interp'."""
    stationary: StationarySettings = field(default_factory=StationarySettings)
    """Stop detection settings."""
    zero_at_stops: bool = True
    """Force the velocity to zero at detected stops and restart the integration there."""
    close_segments: bool = True
    """'interp' only: spread the velocity left at the next stop over the moving segment."""
    gps_segment_s: float = 60.0
    """'gps_ls': length of the pieces of constant bias, s."""
    gps_fit_scale: bool = False
    """'gps_ls': also fit one scale factor of the accelerometer."""
    gps_bias_jump_weight_s: float = 5.0
    """'gps_ls': weight of the penalty on bias jumps between pieces, s (a jump of
    0.01 m/s^2 costs as much as a 0.05 m/s speed residual at the default)."""
    gps_max_gap_s: float = 3.5
    """GPS gaps longer than this are not interpolated over, s."""
    pitch_tau_s: float = 5.0
    """'acc' pitch: time constant of the complementary filter, s."""
    clamp_nonnegative: bool = False
    """Clamp the velocity to >= 0 (a car that never reverses)."""
    min_duration_s: float = 60.0
    """Shorter recordings give a warning (the estimate is still computed), s."""
    gps_lag_s: float | None = None
    """How late the GPS stamps are relative to the IMU clock, s (a fix stamped t was taken
    at t - lag). None estimates it with the shared
    :func:`imunav.gpsvel.estimate_gps_latency` (within +/- ``max_lag_s``; the heading
    module estimates the same value); on the Ruggles drive 0.62 +/- 0.03 s. A pipeline
    that estimates the latency once passes it here."""
    max_lag_s: float = 1.5
    """Largest GPS lag searched for, s."""
    lever_arm_m: float = 0.0
    """IMU offset ahead of the rotation centre, m: the centripetal term -w^2 x_c it puts
    into acc_x is removed (w the low-passed gyro z). Take it from :func:`dynamics_check`;
    :func:`forward_velocity_with_lever_arm` iterates the two."""


@dataclass(frozen=True)
class VelocityScore:
    """Agreement of an IMU velocity with the GPS speed at the GPS fixes."""

    rms_mps: float
    """RMS of (IMU - GPS) speed, m/s (NaN without GPS)."""
    mean_mps: float
    """Mean of (IMU - GPS), m/s."""
    max_abs_mps: float
    """Largest |IMU - GPS|, m/s."""
    n: int
    """Number of GPS fixes compared."""


@dataclass(frozen=True, eq=False)
class VelocityResult:
    """Forward velocity at every IMU sample (arrays of length N)."""

    stamp_s: np.ndarray
    """(N,) UNIX seconds of the IMU samples."""
    v_raw_mps: np.ndarray
    """(N,) plain integral of acc_x from zero, m/s (the naive estimate)."""
    v_mps: np.ndarray
    """(N,) adjusted forward velocity, m/s."""
    acc_forward_mps2: np.ndarray
    """(N,) forward acceleration with the gravity leak removed (bias not removed), m/s^2.
    With pitch source 'gps' it carries GPS information from after each sample: for the
    fair dead-reckoning comparison use :func:`forward_acceleration` with the unit's pitch
    or none instead."""
    pitch_rad: np.ndarray
    """(N,) pitch used for the gravity leak, rad (zeros for 'none')."""
    stationary: np.ndarray
    """(N,) bool: detected stops."""
    bias_mps2: np.ndarray
    """(N,) bias removed from acc_forward at each sample, m/s^2."""
    method: str
    """Method actually used (after any fallback)."""
    pitch_source: str
    """Pitch source actually used."""
    scale: float
    """Accelerometer scale factor applied (1 unless gps_ls fitted one)."""
    n_stops: int
    """Number of stationary periods."""
    gps_stamp_s: np.ndarray
    """(M,) GPS fix times used for the scores (empty without GPS)."""
    gps_speed_mps: np.ndarray
    """(M,) GPS speed at those fixes, m/s."""
    score: VelocityScore
    """Adjusted velocity vs GPS."""
    score_raw: VelocityScore
    """Raw integral vs GPS."""
    gps_lag_s: float = 0.0
    """GPS lag applied (estimated or given), s; ``gps_stamp_s`` is already corrected."""
    warnings: tuple[str, ...] = ()
    """What went wrong and what was done about it."""
    gps_lag_std_s: float = float("nan")
    """Standard uncertainty of an estimated ``gps_lag_s``, s (NaN when given)."""

    def to_json(self) -> dict:
        """The scalars, for a report or ``--json`` (arrays left out)."""
        def f(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            "method": self.method, "pitch_source": self.pitch_source, "scale": f(self.scale),
            "n_stops": self.n_stops, "gps_lag_s": f(self.gps_lag_s),
            "gps_lag_std_s": f(self.gps_lag_std_s),
            "duration_s": f(self.stamp_s[-1] - self.stamp_s[0]),
            "rms_vs_gps_mps": f(self.score.rms_mps), "mean_vs_gps_mps": f(self.score.mean_mps),
            "max_abs_vs_gps_mps": f(self.score.max_abs_mps), "n_gps": self.score.n,
            "rms_raw_vs_gps_mps": f(self.score_raw.rms_mps),
            "warnings": list(self.warnings),
        }

    @property
    def rms_vs_gps_mps(self) -> float:
        """RMS of the adjusted velocity minus GPS speed, m/s (NaN without GPS)."""
        return self.score.rms_mps

    @property
    def rms_raw_vs_gps_mps(self) -> float:
        """RMS of the raw integral minus GPS speed, m/s (NaN without GPS)."""
        return self.score_raw.rms_mps
