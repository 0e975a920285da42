"""``fuse(recording) -> FusionResult``: the whole GPS/INS pipeline, pure (no files).

1. the stops (:func:`imunav.stationary.detect_stationary`) and the GPS fixes on the
   tangent plane of the first fix, each with its noise from HDOP and fix quality; repeated
   (stale) fixes and ``withhold`` windows left out and counted;
2. the initial alignment (:mod:`.alignment`), no magnetometer needed;
3. unless the mounting is given: a first forward pass without the car constraints, and the
   mounting from it (:mod:`.mounting`);
4. the GPS latency, estimated as ``imunav velocity`` does (:func:`imunav.gpsvel.
   estimate_gps_latency`) on the car-frame forward acceleration and yaw rate;
5. the forward error-state filter (:mod:`.ekf`) and the RTS smoother (:mod:`.smoother`).

Defaults (:class:`FusionSettings`) are one documented set for every drive; the process
noise comes from the sensor's noise parameters (:class:`imunav.noise.ImuNoise`: the VN-100
datasheet, or ``imunav allan``'s measurement).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from .._arrays import kernel_array
from ..errors import ImunavError, InsufficientDataError
from ..geo import latlon_to_local_ned, latlon_to_utm, local_ned_to_latlon
from ..model import Recording
from ..noise import ImuNoise, datasheet_noise

if TYPE_CHECKING:
    from ..calibration import MagCalibration
from .alignment import Alignment, align
from .ekf import (
    AIDING_ALL,
    FIX_INVALID,
    FIX_REJECTED,
    FIX_STALE,
    FIX_UNUSED,
    FIX_USED,
    FIX_WITHHELD,
    N_PIECES,
    N_PIECES_SCALE,
    N_PRM,
    PRM,
    build_epochs,
    filter_run,
)
from .mounting import Mounting, estimate_mounting
from .smoother import rts, smoothed_trajectory
from .states import (
    E_ATT,
    E_BA,
    E_BG,
    E_GB,
    E_POS,
    E_VEL,
    NX,
    X_BA,
    X_BG,
    X_GB,
    X_LEVER,
    X_MOUNT,
    X_POS,
    X_QUAT,
    X_SG,
    X_VEL,
    StateLayout,
    state_layout,
)
from .strapdown import EarthModel, earth_model, q_correct_rows, rotated_euler

__all__ = ["FusionSettings", "FusionResult", "FilterProblem", "ForwardRun", "MagAiding", "fuse",
           "filter_parameters"]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class FusionSettings:
    """Everything the fusion can vary. The defaults are the one set used for every drive
    (``docs/fusion.md`` explains each); nothing is tuned per drive."""

    noise: ImuNoise | None = None
    """The IMU's noise (None: the VN-100 datasheet, :func:`imunav.noise.datasheet_noise`)."""
    acc_vibration_density: float = 0.004
    """Engine and road vibration added to the accelerometer's white noise, m/s^2/sqrt(Hz)
    (a datasheet is measured at rest; a car idling shakes the VN-100 by 0.02 m/s^2 RMS per
    40 Hz sample)."""
    gyro_vibration_density: float = 3.0e-4
    """Added to the gyro's white noise for the engine's vibration and what the error state
    leaves out (scale factors, axis misalignment: 0.1 % of a 30 deg/s turn is 0.03 deg/s),
    rad/s/sqrt(Hz)."""
    bias_corr_time_s: float = 300.0
    """Time over which the bias instability B is reached: the bias random walk density is
    ``sqrt(2 B^2 / tau + K^2)``, s."""
    epoch_s: float = 0.5
    """Longest interval between two filter epochs (covariance propagation, car
    constraints), s; every GPS fix also makes one."""
    gps_sigma_per_hdop_m: float = 0.6
    """White part of the GPS horizontal error per unit of HDOP, m (1-sigma per axis)."""
    gps_vertical_factor: float = 2.5
    """Vertical white error relative to the horizontal one."""
    gps_error_sigma_m: float = 1.5
    """Slowly varying GPS error per horizontal axis (Gauss-Markov state), m: a consumer
    puck's CEP is 2-3 m, of which the white part below is a fraction)."""
    gps_error_tau_s: float = 1000.0
    """Correlation time of that error, s."""
    gps_vel_sigma_mps: float = 0.3
    """GPS (Doppler) velocity noise per axis, m/s; used above ``gps_vel_min_speed_mps``."""
    gps_vel_min_speed_mps: float = 2.0
    """Slowest GPS speed whose velocity (course) is used, m/s."""
    use_gps_velocity: bool = True
    """Use the GPS speed and course (RMC) where the recording has them."""
    gate_chi2: float = 13.8
    """Normalised innovation squared above which a GPS fix is rejected (chi-square, 2
    degrees of freedom, p = 0.001): jumps and multipath."""
    max_reject_run: int = 5
    """After this many rejected fixes in a row the next one is used anyway (recovery)."""
    nhc_lateral_sigma_mps: float = 0.1
    """Non-holonomic constraint: lateral velocity noise, m/s."""
    nhc_lateral_per_yaw_rate_m: float = 0.2
    """... plus this times the car's yaw rate (rad/s): the IMU is not on the rear axle, so
    it slides sideways in turns, m."""
    nhc_vertical_sigma_mps: float = 0.15
    """Non-holonomic constraint: vertical velocity noise (bumps), m/s."""
    nhc_min_speed_mps: float = 0.5
    """Slowest speed at which the car constraints are applied, m/s."""
    use_nhc: bool = True
    """Apply the non-holonomic constraint."""
    zupt_sigma_mps: float = 0.05
    """Zero-velocity update noise at stops, m/s."""
    zaru_sigma_radps: float = 2.0e-4
    """Zero-rotation update noise at stops (mean gyro over an epoch), rad/s."""
    zupt_max_speed_mps: float = 0.3
    """A stop the IMU sees is used only where the filter's own speed is below this (a
    slowly rolling car looks still to the IMU), m/s."""
    use_stops: bool = True
    """Apply the zero-velocity and zero-rotation updates at stops."""
    mount: Mounting | None = None
    """The IMU-to-car rotation if known (``--mount R,P,Y``); None: estimated."""
    estimate_mount: bool = True
    """Refine the mounting's pitch and yaw as filter states (reported with 1-sigma)."""
    lever_arm_v_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """GPS antenna relative to the IMU in the car frame (forward, right, down), m."""
    estimate_lever_arm: bool = False
    """Estimate the antenna lever arm as three more states."""
    estimate_scale_factors: bool = False
    """Estimate the gyro and accelerometer scale-factor errors as six more states (random
    constants with a small walk; ``--scale-factors``). Off by default: on a car drive
    only the gyro z and accelerometer x factors are well observable, and the process noise
    covers the rest (``gyro_vibration_density``)."""
    scale_walk_per_sqrt_h: float = 1.0e-4
    """Random walk of the scale-factor states, per sqrt(hour) (0.01 %/sqrt(h): a random
    constant over a drive)."""
    latency_s: float | None = None
    """GPS latency (a fix stamped t was valid at t - latency), s; None: estimated."""
    withhold: tuple[tuple[float, float], ...] = ()
    """GPS ignored for A <= t < B, seconds since the first IMU sample."""
    smooth: bool = True
    """Run the RTS smoother (False: the forward filter, as a real-time system has it)."""
    mag_calibration: MagCalibration | None = None
    """The magnetometer's hard/soft-iron calibration (``imunav calibrate``'s
    ``calibration.json``, or the analysis' own); None: no magnetometer aiding."""
    mag_aiding: str = "auto"
    """With a calibration: 'auto' (the magnetic heading update is kept where it makes the
    outage test's errors smaller: :class:`MagAiding`), 'on' or 'off'."""
    mag_score_outages_s: tuple[float, ...] = (30.0, 60.0)
    """Outage durations whose windows score the magnetometer's benefit with 'auto', s (the
    heading error shows in the position after tens of seconds without GPS)."""
    declination_deg: float | None = None
    """Magnetic declination, degrees east; None: the WMM at the first fix."""
    mag_heading_sigma_deg: float = 3.0
    """Noise of one magnetic heading update, degrees (residual calibration error and the
    car's own field: the calibrated heading of the Ruggles drive scatters by 2-4 deg
    about the GPS course)."""
    mag_gate_chi2: float = 10.83
    """Normalised innovation squared above which a magnetic heading is rejected
    (chi-square, 1 degree of freedom, p = 0.001): a disturbance the field test missed."""
    init_sigma: dict = field(default_factory=lambda: {
        "pos_m": 5.0, "vel_mps": 0.5, "tilt_deg": 1.0, "yaw_deg": 5.0,
        "gyro_bias_degps": 0.05, "acc_bias_mps2": 0.1, "mount_deg": 2.0, "lever_m": 0.5,
        "gyro_scale": 0.003, "acc_scale": 0.005})
    """Initial 1-sigma of the error states (scale factors: the VN-100's datasheet order,
    0.3 % gyro and 0.5 % accelerometer)."""

    def __post_init__(self) -> None:
        for name in ("epoch_s", "gps_sigma_per_hdop_m", "gps_error_sigma_m",
                     "gps_error_tau_s", "gps_vel_sigma_mps", "gate_chi2", "bias_corr_time_s",
                     "nhc_lateral_sigma_mps", "nhc_vertical_sigma_mps", "zupt_sigma_mps",
                     "zaru_sigma_radps", "mag_heading_sigma_deg", "mag_gate_chi2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ImunavError(f"FusionSettings.{name} must be a positive number, not {v!r}")
        if self.mag_aiding not in ("auto", "on", "off"):
            raise ImunavError(f"FusionSettings.mag_aiding must be 'auto', 'on' or 'off', not "
                              f"{self.mag_aiding!r}")
        if not self.mag_score_outages_s or not all(
                isinstance(d, int | float) and math.isfinite(d) and d > 0
                for d in self.mag_score_outages_s):
            raise ImunavError("FusionSettings.mag_score_outages_s must be positive durations "
                              f"in seconds, not {self.mag_score_outages_s!r}")
        for a, b in self.withhold:
            if not (math.isfinite(a) and math.isfinite(b) and b > a):
                raise ImunavError(f"withhold window {a}:{b}: give A:B with A < B, seconds")

    def to_json(self) -> dict:
        skip = ("noise", "mount", "mag_calibration")
        d = {k: v for k, v in asdict(self).items() if k not in skip}
        d["mag_calibration"] = (None if self.mag_calibration is None
                                else self.mag_calibration.source or "given")
        d["noise"] = (self.noise or datasheet_noise()).to_json()
        d["mount"] = (None if self.mount is None
                      else np.degrees(self.mount.ypr_rad[::-1]).round(4).tolist())
        d["withhold"] = [list(w) for w in self.withhold]
        return d


def filter_parameters(s: FusionSettings) -> np.ndarray:
    """The ``prm`` array of the compiled kernels from the settings."""
    nz = s.noise or datasheet_noise()
    p = np.zeros(N_PRM)
    tau = s.bias_corr_time_s
    p[PRM["q_acc"]] = nz.accel_N ** 2 + s.acc_vibration_density ** 2
    p[PRM["q_gyro"]] = nz.gyro_N ** 2 + s.gyro_vibration_density ** 2
    p[PRM["q_bg"]] = 2.0 * nz.gyro_B ** 2 / tau + nz.gyro_K ** 2
    p[PRM["q_ba"]] = 2.0 * nz.accel_B ** 2 / tau + nz.accel_K ** 2
    p[PRM["gb_sigma"]] = s.gps_error_sigma_m
    p[PRM["gb_tau"]] = s.gps_error_tau_s
    p[PRM["nhc_lat"]] = s.nhc_lateral_sigma_mps
    p[PRM["nhc_lat_per_rate"]] = s.nhc_lateral_per_yaw_rate_m
    p[PRM["nhc_vert"]] = s.nhc_vertical_sigma_mps
    p[PRM["zupt_sig"]] = s.zupt_sigma_mps
    p[PRM["zaru_sig"]] = s.zaru_sigma_radps
    p[PRM["gate_pos"]] = s.gate_chi2
    p[PRM["gate_vel"]] = s.gate_chi2
    p[PRM["vel_min_speed"]] = s.gps_vel_min_speed_mps
    p[PRM["gps_vel_sig"]] = s.gps_vel_sigma_mps
    p[PRM["max_reject_run"]] = s.max_reject_run
    p[PRM["q_mount"]] = (0.01 * _DEG) ** 2 / 3600.0
    p[PRM["q_lever"]] = 0.01 ** 2 / 3600.0
    p[PRM["use_nhc"]] = float(s.use_nhc)
    p[PRM["use_zupt"]] = float(s.use_stops)
    p[PRM["use_gps_vel"]] = float(s.use_gps_velocity)
    p[PRM["nhc_min_speed"]] = s.nhc_min_speed_mps
    p[PRM["zupt_max_speed"]] = s.zupt_max_speed_mps
    p[PRM["use_mag"]] = 0.0  # set by fuse when there is a calibrated magnetometer
    p[PRM["mag_sig"]] = s.mag_heading_sigma_deg * _DEG
    p[PRM["gate_mag"]] = s.mag_gate_chi2
    p[PRM["mag_decl"]] = 0.0
    p[PRM["mag_vert"]] = math.nan
    p[PRM["q_sg"]] = p[PRM["q_sa"]] = s.scale_walk_per_sqrt_h ** 2 / 3600.0
    p[PRM["i_scale"]] = -1.0  # set by fuse from the layout
    return p


@dataclass(frozen=True, eq=False)
class FilterProblem:
    """Everything the compiled filter reads, prepared once (the outage test reuses it)."""

    t_s: np.ndarray
    """(N,) seconds since the first IMU sample."""
    gyro_b: np.ndarray
    """(N, 3) rad/s."""
    acc_b: np.ndarray
    """(N, 3) m/s^2."""
    still: np.ndarray
    """(N,) bool stop mask."""
    epoch_idx: np.ndarray
    """(E,) IMU sample index of each epoch."""
    epoch_fix: np.ndarray
    """(E,) GPS fix handled at each epoch, or -1."""
    epoch_stop: np.ndarray
    """(E,) bool: the car stood still over the interval ending at the epoch (IMU and the
    GPS that is not withheld)."""
    epoch_stop_imu: np.ndarray
    """(E,) bool: the same from the IMU alone (what the outage test may use)."""
    fix_t_s: np.ndarray
    """(M,) time of validity of each fix, seconds since the first IMU sample."""
    fix_pos_n_m: np.ndarray
    """(M, 3) fix positions on the tangent plane, NED, m."""
    fix_sig_h_m: np.ndarray
    """(M,) white horizontal 1-sigma, m."""
    fix_sig_v_m: np.ndarray
    """(M,) white vertical 1-sigma, m."""
    fix_vel_ne_mps: np.ndarray
    """(M, 2) GPS velocity north/east (NaN where unknown), m/s."""
    fix_ok: np.ndarray
    """(M,) bool: usable (not invalid, stale or withheld)."""
    fix_status0: np.ndarray
    """(M,) int8 status before filtering (invalid, stale, withheld, unused)."""
    earth: EarthModel
    prm: np.ndarray
    layout: StateLayout
    mat_vb0: np.ndarray
    """(3, 3) the mounting the filter starts from."""
    origin: tuple[float, float, float]
    """(lat deg, lon deg, alt m) of the tangent plane's origin."""
    epoch_mag_b: np.ndarray
    """(E, 3) calibrated magnetic field at each epoch, body, tesla; NaN rows where there is
    none or the disturbance test failed (all NaN without magnetometer aiding)."""


@dataclass(frozen=True, eq=False)
class ForwardRun:
    """The forward filter's stored epochs."""

    nav: np.ndarray | None
    """(N, 10) nominal pos (NED m), vel (NED m/s), q_nb at every IMU sample (None in a
    result: the smoother writes its trajectory over it)."""
    ep_x: np.ndarray
    """(E, NX) nominal state after each epoch's update."""
    ep_p: np.ndarray
    """(E, n, n) covariance after each epoch's update."""
    ep_m: np.ndarray | None
    """(E, N_PIECES) pieces of the transition into each epoch (None in a result: only the
    smoother reads them)."""
    ep_u: np.ndarray
    """(E, n) correction applied at each epoch."""
    fix_status: np.ndarray
    """(M,) int8 what happened to each fix (FIX_*)."""
    fix_nis: np.ndarray
    """(M,) normalised innovation squared of each fix (NaN: not tested)."""
    mag_nis: np.ndarray
    """(E,) normalised innovation squared of each epoch's magnetic heading (NaN: not
    tested; negative: rejected by the gate)."""


@dataclass(frozen=True)
class MagAiding:
    """What the magnetic heading update did, and why it is used or not.

    The choice with ``mag_aiding='auto'`` is by its benefit on this drive's data: the
    forward filter runs with the update and without it, and the outage test's windows of
    ``mag_score_outages_s`` (30 and 60 s, four start offsets; the GPS withheld, the car
    constraints and, in the run with it, the magnetic heading kept) are run from both, the
    same windows for both. The score is the ratio of the summed horizontal errors at the
    windows' ends against their GPS fixes, with / without; the update is used when it is
    below 1 (the magnetometer carries the car closer to where the withheld GPS says it
    is). Why this score: the magnetometer matters where the GPS is missing (with GPS the
    heading is observable from the track), the errors are measured against fixes the
    filter did not see in that window, and the decision is one bit chosen on dozens of
    windows. The mean normalised innovation squared (the update's consistency with its
    noise) is reported too, but it does not decide: a consistent update can still make the
    outages worse (the simulated demo: NIS 0.05, 60 s outage median 3.5 m with it and 3.1
    m without) and an inconsistent one better. On the simulator a clean magnetometer
    through a long outage with stops and slow driving scores well below 1 and is used; a
    hard-iron jump (steady heading errors the field test and the gate leave partly
    through) and a nearby magnet that the gate lets through score above 1 and are not.
    Without a window to score on (a drive shorter than the windows), it is not used."""

    available: bool
    """A calibration and a magnetometer in the recording."""
    used: bool
    """The final trajectory has the magnetic heading updates."""
    mode: str
    """The setting: 'auto', 'on' or 'off'."""
    reason: str
    """One sentence: why used or not."""
    declination_deg: float = float("nan")
    """Declination used, degrees east."""
    declination_source: str = ""
    disturbed_fraction: float = float("nan")
    """Fraction of the magnetometer samples the disturbance test (:func:`imunav.heading.
    disturbance_weights`: field magnitude against the calibrated radius, magnetic yaw rate
    against the gyro) left out."""
    tested: int = 0
    """Epochs whose magnetic heading was tested against the gate (run with the update)."""
    rejected: int = 0
    """... of which the chi-square gate rejected."""
    mean_nis: float = float("nan")
    """The score: mean normalised innovation squared, rejected ones at the gate."""
    nis_limit: float = float("nan")
    """Its 99.9 % bound for a consistent update (reported; the choice is by benefit)."""
    score_windows: int = 0
    """Outage windows the benefit was scored on (the same for the runs with and without)."""
    benefit_ratio: float = float("nan")
    """The score: summed outage errors with the magnetic heading / without, on the same
    windows (used when below 1 with 'auto')."""
    outage_error_with_m: dict = field(default_factory=dict)
    """{duration s: median outage error with the magnetic heading, m} of the scored
    windows."""
    outage_error_without_m: dict = field(default_factory=dict)
    """{duration s: the same without it, m}."""

    def to_json(self) -> dict:
        return asdict(self)


def _nis_limit(n_eff: float) -> float:
    """99.9 % quantile of a chi-square with ``n_eff`` degrees of freedom over ``n_eff``
    (Wilson-Hilferty: accurate to 1 % from 1 degree of freedom up)."""
    k = max(float(n_eff), 1.0)
    a = 2.0 / (9.0 * k)
    return (1.0 - a + 3.0902 * math.sqrt(a)) ** 3


def _run_forward(pb: FilterProblem, x0: np.ndarray, p0: np.ndarray,
                 covariances: bool = True) -> ForwardRun:
    """The forward filter with its epochs stored (``covariances`` False: without them, an
    (1, n, n) ``ep_p``: the mounting's first pass needs only the track)."""
    n_imu = pb.t_s.shape[0]
    e = pb.epoch_idx.shape[0]
    n = pb.layout.n
    nav = np.zeros((n_imu, 10))
    ep_x = np.zeros((e, NX))
    ep_p = np.zeros((e if covariances else 1, n, n))
    ep_m = np.zeros((e, N_PIECES_SCALE if pb.layout.scale >= 0 else N_PIECES))
    ep_u = np.zeros((e, n))
    status = pb.fix_status0.copy()
    nis = np.full(pb.fix_t_s.shape[0], np.nan)
    mag_nis = np.full(e, np.nan)
    filter_run(pb.t_s, pb.gyro_b, pb.acc_b, pb.epoch_idx, pb.epoch_fix, pb.epoch_stop,
               pb.fix_t_s, pb.fix_pos_n_m, pb.fix_sig_h_m, pb.fix_sig_v_m, pb.fix_vel_ne_mps,
               pb.fix_ok, pb.earth.array, pb.prm, n, pb.layout.mount, pb.layout.lever,
               pb.mat_vb0, x0, p0, 0, e - 1, AIDING_ALL, True, nav, ep_x, ep_p, ep_m, ep_u,
               status, nis, pb.epoch_mag_b, mag_nis)
    return ForwardRun(nav, ep_x, ep_p, ep_m, ep_u, status, nis, mag_nis)


@dataclass(frozen=True, eq=False)
class FusionResult:
    """The fused trajectory at the IMU rate, the estimated states with 1-sigma, and what
    the filter did. Frames: NED tangent plane of ``origin`` (positions of the IMU), true
    north; the car's attitude is ``C_nv = C_nb C_vb^T``."""

    t_s: np.ndarray
    """(N,) seconds since the first IMU sample."""
    t0_s: float
    """UNIX time of the first IMU sample, s."""
    origin: tuple[float, float, float]
    """(lat deg, lon deg, alt m) of the tangent plane's origin."""
    pos_n_m: np.ndarray | None
    """(N, 3) IMU position, NED tangent plane, m (smoothed unless ``smoothed`` is False);
    None after :meth:`slim`, as ``vel_n_mps``, ``q_nb`` and ``gps_used``."""
    vel_n_mps: np.ndarray | None
    """(N, 3) IMU velocity, NED, m/s."""
    q_nb: np.ndarray | None
    """(N, 4) IMU attitude, body -> NED."""
    utm_e_m: np.ndarray
    utm_n_m: np.ndarray
    utm_zone: int
    gps_used: np.ndarray | None
    """(N,) bool: a GPS fix was applied at this IMU sample."""
    epoch_t_s: np.ndarray
    """(E,) filter epochs, s since the first IMU sample."""
    states: np.ndarray
    """(E, NX) nominal states at the epochs (smoothed when ``smoothed``)."""
    states_sigma: np.ndarray
    """(E, n) 1-sigma of the error states at the epochs."""
    layout: StateLayout
    mounting: Mounting
    """The final IMU-to-car rotation (``source``: given/estimated/assumed)."""
    mount_sigma_rad: np.ndarray
    """(2,) 1-sigma of the mounting's pitch and yaw (NaN when not estimated)."""
    latency_s: float
    alignment: Alignment
    fix_status: np.ndarray
    """(M,) int8 FIX_* of every GPS fix."""
    fix_t_s: np.ndarray
    """(M,) time of validity of every fix, s since the first IMU sample."""
    smoothed: bool
    settings: FusionSettings
    problem: FilterProblem | None
    """The filter's inputs (None after :meth:`slim`)."""
    forward: ForwardRun | None
    """The forward run's stored epochs (None after :meth:`slim`)."""
    smoothed_correction: np.ndarray | None = None
    """(E, n) the smoother's error estimate relative to the forward nominal at each epoch
    (None without smoothing and after :meth:`slim`)."""
    magnetometer: MagAiding = MagAiding(False, False, "off", "no calibration given")
    """What the magnetic heading update did."""
    notes: tuple[str, ...] = ()
    """What was inferred or doubtful, one sentence each."""

    @property
    def fix_counts(self) -> dict[str, int]:
        s = self.fix_status
        return {"total": int(s.size), "used": int((s == FIX_USED).sum()),
                "rejected": int((s == FIX_REJECTED).sum()),
                "withheld": int((s == FIX_WITHHELD).sum()),
                "stale": int((s == FIX_STALE).sum()),
                "invalid": int((s == FIX_INVALID).sum()),
                "unused": int((s == FIX_UNUSED).sum())}

    def slim(self) -> FusionResult:
        """What the report and the metrics read, for keeping: the UTM track, the epoch
        states with 1-sigma and the counts; without the filter's inputs, its stored epochs
        (covariances) and the IMU-rate position, velocity and attitude (the caller that
        needs them keeps the full result)."""
        from dataclasses import replace

        return replace(self, problem=None, forward=None, smoothed_correction=None,
                       pos_n_m=None, vel_n_mps=None, q_nb=None, gps_used=None)

    # --- IMU-rate columns computed from the stored ones when read (not stored: a long
    # drive's result would otherwise hold ten more arrays of its IMU rate)
    @property
    def stamp_s(self) -> np.ndarray:
        """(N,) UNIX seconds."""
        return self.t_s + self.t0_s

    @property
    def car_ypr_rad(self) -> np.ndarray:
        """(N, 3) the car's yaw (true heading, clockwise from north), pitch, roll, rad."""
        return rotated_euler(self.q_nb, self.mounting.mat_vb)

    def geodetic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(latitude deg, longitude deg, altitude m) (N,) of the IMU positions."""
        return local_ned_to_latlon(self.pos_n_m, self.origin)

    @property
    def sigma_h_m(self) -> np.ndarray:
        """(N,) horizontal position 1-sigma, m (sqrt of the north plus east variances)."""
        sig = self.states_sigma
        return np.interp(self.t_s, self.epoch_t_s, np.hypot(sig[:, E_POS], sig[:, E_POS + 1]))

    @property
    def sigma_yaw_rad(self) -> np.ndarray:
        """(N,) heading 1-sigma, rad."""
        return np.interp(self.t_s, self.epoch_t_s, self.states_sigma[:, E_ATT + 2])

    @property
    def forward_pos_n_m(self) -> np.ndarray:
        """(N, 3) the forward filter's position (what a real-time system has), m: the
        smoothed one less the smoother's position correction (interpolated between the
        epochs as the smoothed trajectory applies it)."""
        if not self.smoothed:
            return self.pos_n_m
        if self.smoothed_correction is None or self.forward is None:
            raise ImunavError("the forward track is not kept after FusionResult.slim()")
        ds, u = self.smoothed_correction, self.forward.ep_u
        ep_t = self.epoch_t_s
        out = self.pos_n_m.copy()
        # between epochs e and e+1 the correction goes from ds[e] to ds[e+1] + u[e+1];
        # at an epoch itself it is ds[e]
        e = np.clip(np.searchsorted(ep_t, self.t_s, side="right") - 1, 0, ep_t.size - 2)
        span = ep_t[e + 1] - ep_t[e]
        w = np.where(span > 0, (self.t_s - ep_t[e]) / np.where(span > 0, span, 1.0), 0.0)
        at = self.t_s == ep_t[e]
        for k in range(3):
            a, b = ds[e, E_POS + k], ds[e + 1, E_POS + k] + u[e + 1, E_POS + k]
            corr = np.where(at, ds[e, E_POS + k], (1.0 - w) * a + w * b)
            out[:, k] -= corr
        out[-1] = self.pos_n_m[-1] - ds[-1, E_POS:E_POS + 3]
        return out

    @property
    def mount_ypr_deg(self) -> np.ndarray:
        return np.degrees(self.mounting.ypr_rad)


def _gps_inputs(rec: Recording, t0: float, latency_s: float, s: FusionSettings):
    gps = rec.require_gps("GPS/INS fusion")
    ok = np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg) & (gps.fix_quality != 0)
    if ok.sum() < 10:
        raise InsufficientDataError(
            f"{', '.join(rec.sources) or 'recording'}: {int(ok.sum())} GPS fixes with a "
            "position; the fusion needs at least 10")
    i0 = int(np.flatnonzero(ok)[0])
    alt = np.where(np.isfinite(gps.alt_m), gps.alt_m, np.nan)
    alt0 = float(alt[i0]) if np.isfinite(alt[i0]) else 0.0
    origin = (float(gps.lat_deg[i0]), float(gps.lon_deg[i0]), alt0)
    pos = latlon_to_local_ned(gps.lat_deg, gps.lon_deg, alt, origin)
    status = np.full(len(gps), FIX_UNUSED, np.int8)
    status[~ok] = FIX_INVALID
    same = np.zeros(len(gps), bool)
    same[1:] = (gps.lat_deg[1:] == gps.lat_deg[:-1]) & (gps.lon_deg[1:] == gps.lon_deg[:-1])
    status[ok & same] = FIX_STALE
    tv = gps.stamp_s - latency_s - t0
    for a, b in s.withhold:
        status[(tv >= a) & (tv < b) & (status == FIX_UNUSED)] = FIX_WITHHELD
    hdop = np.where(np.isfinite(gps.hdop) & (gps.hdop > 0), gps.hdop, 1.5)
    q = gps.fix_quality
    factor = np.where(q == 4, 0.05, np.where(q == 5, 0.3, np.where(q == 2, 0.7, 1.0)))
    sig_h = s.gps_sigma_per_hdop_m * np.maximum(hdop, 0.5) * factor
    sig_v = s.gps_vertical_factor * sig_h + (0.0 if np.isfinite(alt).any() else 1e3)
    pos = np.where(np.isfinite(pos), pos, 0.0)
    vel = np.stack([gps.speed_mps * np.cos(gps.course_rad),
                    gps.speed_mps * np.sin(gps.course_rad)], axis=1)
    vel[(gps.speed_mps < 0.3) & ~np.isfinite(gps.course_rad)] = 0.0
    return tv, pos, sig_h, sig_v, vel, status, origin


def _alignment_velocity(rec: Recording, vel: np.ndarray) -> np.ndarray:
    """GPS velocity for the alignment: RMC where present, else differenced positions."""
    if np.isfinite(vel).all(axis=1).sum() >= 10:
        return vel
    from ..gpsvel import gps_velocity

    gv = gps_velocity(rec.require_gps())
    return np.stack([gv.vel_n, gv.vel_e], axis=1)


def _initial(al: Alignment, pos0: np.ndarray, vel0: np.ndarray, layout: StateLayout,
             s: FusionSettings, lever_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros(NX)
    x[X_POS:X_POS + 3] = pos0
    x[X_VEL:X_VEL + 3] = vel0
    x[X_QUAT:X_QUAT + 4] = al.q0_nb
    x[X_BG:X_BG + 3] = al.gyro_bias_b
    x[X_LEVER:X_LEVER + 3] = lever_b
    sg = s.init_sigma
    d = np.zeros(layout.n)
    d[E_POS:E_POS + 3] = sg["pos_m"]
    d[E_VEL:E_VEL + 3] = sg["vel_mps"]
    d[E_ATT:E_ATT + 2] = sg["tilt_deg"] * _DEG
    d[E_ATT + 2] = sg["yaw_deg"] * _DEG
    d[E_BG:E_BG + 3] = sg["gyro_bias_degps"] * _DEG
    d[E_BA:E_BA + 3] = sg["acc_bias_mps2"]
    d[E_GB:E_GB + 2] = s.gps_error_sigma_m
    if layout.mount >= 0:
        d[layout.mount:layout.mount + 2] = sg["mount_deg"] * _DEG
    if layout.lever >= 0:
        d[layout.lever:layout.lever + 3] = sg["lever_m"]
    if layout.scale >= 0:
        d[layout.scale:layout.scale + 3] = sg["gyro_scale"]
        d[layout.scale + 3:layout.scale + 6] = sg["acc_scale"]
    return x, np.diag(d * d)


def _erode(still: np.ndarray, t: np.ndarray, before_s: float = 1.0,
           after_s: float = 0.5) -> np.ndarray:
    """The stop mask without the first ``before_s`` and last ``after_s`` seconds of every
    stop: the ends of a detected stop are where a car rolling slowly looks still (a zero
    velocity there pulls the position by metres after a GPS outage)."""
    cs = np.concatenate([[0], np.cumsum(~still)])
    lo = np.searchsorted(t, t - before_s, side="left")
    hi = np.searchsorted(t, t + after_s, side="right")
    return still & (cs[hi] - cs[lo] == 0)


def _epoch_stops(still: np.ndarray, ep_idx: np.ndarray) -> np.ndarray:
    """(E,) bool: every sample since the previous epoch is a stop."""
    cs = np.concatenate([[0], np.cumsum(~still)])
    moving_in = cs[ep_idx + 1] - cs[np.concatenate([[ep_idx[0]], ep_idx[:-1]]) + 1]
    ep_stop = (moving_in == 0) & still[ep_idx]
    ep_stop[0] = False
    return ep_stop


def _problem(rec, t, gyro, acc, still, still_imu, tv, pos, sig_h, sig_v, vel, status,
             origin, earth, prm, layout, mat_vb0, epoch_s, mag=None) -> FilterProblem:
    finite = np.isfinite(tv) & (status != FIX_INVALID)
    ep_idx, ep_fix = build_epochs(t, np.where(finite, tv, np.nan), epoch_s)
    ok = status == FIX_UNUSED
    ep_mag = np.full((ep_idx.shape[0], 3), np.nan)
    if mag is not None:  # (calibration, raw field (N, 3), trusted (N,) bool)
        cal, raw, trusted = mag
        good = trusted[ep_idx]
        ep_mag[good] = cal.apply(raw[ep_idx[good]])
    return FilterProblem(
        t_s=t, gyro_b=gyro, acc_b=acc, still=still, epoch_idx=ep_idx, epoch_fix=ep_fix,
        epoch_stop=_epoch_stops(still, ep_idx), epoch_stop_imu=_epoch_stops(still_imu, ep_idx),
        fix_t_s=kernel_array(np.nan_to_num(tv, nan=-1e9)),
        fix_pos_n_m=kernel_array(pos), fix_sig_h_m=kernel_array(sig_h),
        fix_sig_v_m=kernel_array(sig_v), fix_vel_ne_mps=kernel_array(vel),
        fix_ok=ok, fix_status0=status, earth=earth, prm=prm, layout=layout,
        mat_vb0=kernel_array(mat_vb0), origin=origin, epoch_mag_b=ep_mag)


def _car_signals(t, gyro, acc, mat_vb, bg):
    """(yaw angle of the car integrated from the gyro, forward acceleration) (N,)."""
    w = (gyro - bg) @ mat_vb.T
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:, 2] + w[:-1, 2]) * np.diff(t))])
    return yaw, (acc @ mat_vb.T)[:, 0]


def _mag_inputs(rec: Recording, imu, t: np.ndarray, gyro: np.ndarray, s: FusionSettings,
                prm: np.ndarray):
    """((calibration, raw field, trusted mask) or None, MagAiding): the magnetometer's
    inputs, with ``prm``'s declination and 2-D vertical field set."""
    cal = s.mag_calibration
    if cal is None or s.mag_aiding == "off":
        why = "no calibration given" if cal is None else "turned off"
        return None, MagAiding(False, False, s.mag_aiding, why)
    raw = imu.mag_b
    if raw is None or not np.isfinite(raw).all(axis=1).any():
        return None, MagAiding(False, False, s.mag_aiding, "the recording has no magnetometer")
    from ..heading import disturbance_weights
    from ..magmodel import earth_field

    gps = rec.require_gps()
    ok = np.flatnonzero(np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg))
    i = int(ok[0])
    ef = earth_field(float(gps.lat_deg[i]), float(gps.lon_deg[i]), float(gps.stamp_s[i]))
    if s.declination_deg is not None:
        decl, src = math.radians(s.declination_deg), "given"
    else:
        decl, src = ef.declination_rad, f"{ef.model} at the first fix"
    corr = cal.apply(raw)
    three_d = cal.model == "3d"
    radius = cal.quality.radius_t  # total field for 3-D, horizontal for 2-D
    size = (np.linalg.norm(corr, axis=1) if three_d else np.hypot(corr[:, 0], corr[:, 1]))
    if not np.isfinite(radius):
        radius = float(np.nanmedian(size))
    rel = cal.quality.radius_rel_std
    # the heading module's tolerances: a 1 deg tilt leaks ~5 % of the vertical field into
    # the horizontal one at 66 deg dip; the total field of a 3-D calibration does not leak
    floor = 0.05 if three_d else 0.2
    tol = max(floor, 3.0 * rel) if np.isfinite(rel) else floor
    dip = None
    if three_d:
        dip = float(np.nanmedian(np.arctan2(corr[:, 2], np.hypot(corr[:, 0], corr[:, 1]))))
    w = disturbance_weights(imu.stamp_s, corr, np.arctan2(-corr[:, 1], corr[:, 0]),
                            gyro[:, 2], radius_t=radius, radius_rel_tol=tol,
                            magnitude="total" if three_d else "horizontal", dip_rad=dip)
    del corr, size
    trusted = w > 0.5
    prm[PRM["mag_decl"]] = decl
    # 2-D: body z is unknown; the vertical field the calibrated horizontal radius implies
    # at the WMM inclination (imunav.heading's virtual z)
    prm[PRM["mag_vert"]] = math.nan if three_d else radius * math.tan(ef.inclination_rad)
    info = MagAiding(True, False, s.mag_aiding, "", math.degrees(decl), src,
                     float(1.0 - trusted.mean()))
    return (cal, raw, trusted), info


def _mag_score(fw: ForwardRun, pb: FilterProblem, info: MagAiding, gate: float) -> MagAiding:
    """The magnetometer's consistency score of a forward run with the update."""
    from dataclasses import replace

    m = fw.mag_nis
    tested = np.isfinite(m)
    rej = tested & (m < 0)
    k = int(tested.sum())
    if k == 0:
        return replace(info, reason="no epoch had a trusted magnetometer reading")
    score = float(np.mean(np.minimum(np.abs(m[tested]), gate)))
    span = float(np.ptp(pb.t_s[pb.epoch_idx[tested]])) if k > 1 else 0.0
    lim = _nis_limit(max(span / 10.0, 1.0))
    return replace(info, tested=k, rejected=int(rej.sum()), mean_nis=score, nis_limit=lim)


def _benefit_score(info: MagAiding, durations_s, per: list, err_on: np.ndarray,
                   err_off: np.ndarray) -> MagAiding:
    """``info`` with the benefit score of the windows ``per`` (one list per duration) and
    their errors with (``err_on``) and without (``err_off``) the magnetic heading, m."""
    med_on, med_off = {}, {}
    k = 0
    for dur, ws in zip(durations_s, per, strict=True):
        if ws:
            med_on[f"{dur:g}"] = float(np.median(err_on[k:k + len(ws)]))
            med_off[f"{dur:g}"] = float(np.median(err_off[k:k + len(ws)]))
        k += len(ws)
    tot_off = float(np.sum(err_off))
    ratio = float(np.sum(err_on)) / tot_off if tot_off > 0 else float("nan")
    return replace(info, score_windows=int(err_on.size), benefit_ratio=ratio,
                   outage_error_with_m=med_on, outage_error_without_m=med_off)


def _benefit_reason(info: MagAiding) -> str:
    """The sentence of the benefit score (after 'used: ' / 'not used: ')."""
    if info.score_windows == 0:
        return ("no outage window to score its benefit on (the drive is shorter than the "
                "windows, or never moving)")
    parts = ", ".join(f"{d} s median {info.outage_error_with_m[d]:.2f} m with, "
                      f"{info.outage_error_without_m[d]:.2f} m without"
                      for d in info.outage_error_with_m)
    return (f"{'smaller' if info.benefit_ratio < 1.0 else 'no smaller'} outage errors "
            f"with it: {info.benefit_ratio:.3f} of those without on the same "
            f"{info.score_windows} windows ({parts}); mean NIS {info.mean_nis:.2f}, "
            f"99.9 % bound {info.nis_limit:.2f}")


def fuse(rec: Recording, settings: FusionSettings | None = None) -> FusionResult:
    """GPS-aided inertial navigation of one drive (see the module doc)."""
    from ..stationary import detect_stationary

    s = settings or FusionSettings()
    imu = rec.require_imu("GPS/INS fusion")
    gps = rec.require_gps("GPS/INS fusion")
    notes: list[str] = []
    good = np.isfinite(imu.acc_b).all(axis=1) & np.isfinite(imu.gyro_b).all(axis=1)
    if not good.all():
        notes.append(f"{int((~good).sum())} IMU samples without acceleration or rate "
                     "were left out")
        imu = imu.select(good)
    if len(imu) < 100:
        raise InsufficientDataError(
            f"{', '.join(rec.sources) or 'recording'}: {len(imu)} IMU samples; the fusion "
            "needs at least 100")
    t0 = float(imu.stamp_s[0])
    t = kernel_array(imu.stamp_s - t0)
    gyro = kernel_array(imu.gyro_b)
    acc = kernel_array(imu.acc_b)
    # the stops: from the IMU and the GPS that is not withheld (a withheld window must not
    # learn from its GPS), and from the IMU alone for the outage test
    tg = gps.stamp_s - t0
    keep = np.ones(len(gps), bool)
    for a, b in s.withhold:
        keep &= ~((tg >= a) & (tg < b))
    still_imu = _erode(detect_stationary(imu), t)
    still = (_erode(detect_stationary(imu, gps=gps.select(keep)), t) if keep.sum() >= 2
             else still_imu)
    lever_v = np.asarray(s.lever_arm_v_m, float)
    prm = filter_parameters(s)
    mag, mag_info = _mag_inputs(rec, imu, t, gyro, s, prm)

    tv, pos, sig_h, sig_v, vel, status, origin = _gps_inputs(rec, t0, 0.0, s)
    earth = earth_model(origin[0], origin[2])
    al = align(t, gyro, acc, still, tv, _alignment_velocity(rec, vel), earth)
    ifx = int(np.flatnonzero(status == FIX_UNUSED)[0])
    pos0 = pos[ifx]  # the first usable fix (its 5 m initial sigma covers the offset)
    vel0 = np.zeros(3) if still[0] else np.array([*np.nan_to_num(vel[ifx]), 0.0])

    # --- the mounting
    if s.mount is not None:
        mount = s.mount
    else:
        lay1 = state_layout(False, False)
        p1 = prm.copy()
        p1[PRM["use_nhc"]] = 0.0
        pb1 = _problem(rec, t, gyro, acc, still, still_imu, tv, pos, sig_h, sig_v, vel, status, origin,
                       earth, p1, lay1, np.eye(3), s.epoch_s)
        x0, p0 = _initial(al, pos0, vel0, lay1, s, np.zeros(3))
        fw1 = _run_forward(pb1, x0, p0, covariances=False)
        mount = estimate_mounting(t, fw1.nav, gyro, acc, still)
        del fw1, pb1  # the first pass's N x 10 track and covariances: not kept
        if mount.source == "assumed":
            notes.append("the car never drove straight fast enough to find the mounting; "
                         "the IMU's x axis is taken as forward (give --mount)")
    lever_b = mount.mat_vb.T @ lever_v
    prm[PRM["nhc_lever_x"]] = mount.axle_ahead_m

    # --- the GPS latency on the car-frame signals
    if s.latency_s is None:
        from ..gpsvel import estimate_gps_latency

        yaw_rel, a_fwd = _car_signals(t, gyro, acc, mount.mat_vb, al.gyro_bias_b)
        try:
            lat = estimate_gps_latency(imu, gps, yaw_rel=yaw_rel, acc_forward_mps2=a_fwd)
            del yaw_rel, a_fwd
            latency = float(lat.latency_s) if lat.estimated else 0.0
            if not lat.estimated:
                notes.append("the GPS latency could not be estimated; 0 s is used")
        except ImunavError as err:
            latency = 0.0
            notes.append(f"the GPS latency could not be estimated ({err}); 0 s is used")
    else:
        latency = float(s.latency_s)
    if latency != 0.0:
        tv, pos, sig_h, sig_v, vel, status, origin = _gps_inputs(rec, t0, latency, s)

    # --- the filter and the smoother
    layout = state_layout(s.estimate_mount and s.mount is None, s.estimate_lever_arm,
                          s.estimate_scale_factors)
    prm[PRM["i_scale"]] = float(layout.scale)
    if mag is not None:
        prm[PRM["use_mag"]] = 1.0
    pb = _problem(rec, t, gyro, acc, still, still_imu, tv, pos, sig_h, sig_v, vel, status, origin,
                  earth, prm, layout, mount.mat_vb, s.epoch_s, mag)
    x0, p0 = _initial(al, pos0, vel0, layout, s, lever_b)
    fw = _run_forward(pb, x0, p0)
    if mag is not None:
        mag_info = _mag_score(fw, pb, mag_info, s.mag_gate_chi2)
        pb_off = replace(pb, prm=prm.copy())
        pb_off.prm[PRM["use_mag"]] = 0.0
        held_on = True  # fw is the run with the magnetic heading
        if mag_info.tested == 0:  # no update was applied: the run is the one without
            keep, how, held_on = False, "", False
        elif s.mag_aiding == "on":
            keep, how = True, "asked for (--mag-aiding on)"
        else:
            # the benefit: the same outage windows from the runs with and without; one
            # forward run is held at a time (memory), the chosen one run again if needed
            from .outages import outage_windows, window_errors_m

            per = outage_windows(pb, fw, tuple(s.mag_score_outages_s))
            wins = [w for ws in per for w in ws]
            if wins:
                err_on = window_errors_m(pb, fw, wins)
                fw = None
                fw = _run_forward(pb_off, x0, p0)
                held_on = False
                err_off = window_errors_m(pb_off, fw, wins)
                mag_info = _benefit_score(mag_info, s.mag_score_outages_s, per, err_on,
                                          err_off)
            keep = bool(wins) and mag_info.benefit_ratio < 1.0
            how = _benefit_reason(mag_info)
        mag_info = replace(mag_info, used=keep, reason=(
            ("used: " if keep else "not used: ") + how) if mag_info.tested else
            "not used: " + mag_info.reason)
        if keep != held_on:  # run the chosen one (again: the same numbers)
            fw = None
            fw = _run_forward(pb if keep else pb_off, x0, p0)
        if not keep:
            pb = pb_off
    e = pb.epoch_idx.shape[0]
    n = layout.n
    ds = None
    nav = fw.nav
    if s.smooth:
        ds = np.zeros((e, n))
        sig = np.zeros((e, n))
        rts(fw.ep_p, fw.ep_m, fw.ep_u, prm, n, layout.mount, layout.lever, 0, e - 1, ds, sig)
        # in place: each sample's forward nominal is read before its smoothed value is
        # written (the forward position is kept as the smoother's correction, see
        # FusionResult.forward_pos_n_m)
        smoothed_trajectory(t, nav, pb.epoch_idx, fw.ep_u, ds, 0, e - 1, nav)
        states = _corrected_states(fw.ep_x, ds, layout)
    else:
        sig = np.sqrt(np.maximum(np.diagonal(fw.ep_p, axis1=1, axis2=2), 0.0))
        states = fw.ep_x.copy()
    # the transition pieces only serve the smoother (the outage test rebuilds its own)
    fw = replace(fw, nav=None, ep_m=None)
    return _result(rec, t, t0, nav, fw, pb, states, sig, mount, latency, al, s, notes,
                   mag_info, ds)


def _corrected_states(ep_x: np.ndarray, ds: np.ndarray, layout: StateLayout) -> np.ndarray:
    out = ep_x.copy()
    out[:, X_POS:X_POS + 3] += ds[:, E_POS:E_POS + 3]
    out[:, X_VEL:X_VEL + 3] += ds[:, E_VEL:E_VEL + 3]
    out[:, X_BG:X_BG + 3] += ds[:, E_BG:E_BG + 3]
    out[:, X_BA:X_BA + 3] += ds[:, E_BA:E_BA + 3]
    out[:, X_GB:X_GB + 2] += ds[:, E_GB:E_GB + 2]
    # true C_nb = (I + [phi x]) C_nb_hat: rotate by phi on the navigation side
    out[:, X_QUAT:X_QUAT + 4] = q_correct_rows(out[:, X_QUAT:X_QUAT + 4],
                                               ds[:, E_ATT:E_ATT + 3])
    if layout.mount >= 0:
        out[:, X_MOUNT:X_MOUNT + 2] += ds[:, layout.mount:layout.mount + 2]
    if layout.lever >= 0:
        out[:, X_LEVER:X_LEVER + 3] += ds[:, layout.lever:layout.lever + 3]
    if layout.scale >= 0:
        out[:, X_SG:X_SG + 6] += ds[:, layout.scale:layout.scale + 6]
    return out


def _utm_track(nav: np.ndarray, origin, zone: int | None, chunk: int = 1 << 13):
    """(easting m (N,), northing m (N,), zone) of the positions ``nav[:, 0:3]``, in
    chunks: the projections' temporaries stay the size of a chunk (the same numbers as
    one call: the transforms are per point and the zone is fixed by the first point)."""
    n = nav.shape[0]
    e_m = np.empty(n)
    n_m = np.empty(n)
    for a in range(0, n, chunk):
        lat, lon, _ = local_ned_to_latlon(nav[a:a + chunk, 0:3], origin)
        e_m[a:a + chunk], n_m[a:a + chunk], zone, _ = latlon_to_utm(
            lat, lon, zone=zone, south=origin[0] < 0)
    return e_m, n_m, zone


def _result(rec, t, t0, nav, fw, pb, states, sig, mount, latency, al, s, notes,
            mag_info, ds) -> FusionResult:
    from .ekf import mount_matrix

    layout = pb.layout
    ep_t = t[pb.epoch_idx]
    # the final mounting (constant state: the smoothed value is the same at every epoch)
    mat_vb = mount.mat_vb
    m_sig = np.full(2, np.nan)
    if layout.mount >= 0:
        mat_vb = mount_matrix(pb.mat_vb0, float(states[-1, X_MOUNT]),
                              float(states[-1, X_MOUNT + 1]))
        m_sig = sig[-1 if not s.smooth else 0, layout.mount:layout.mount + 2]
    final_mount = Mounting(np.asarray(mat_vb), mount.source, mount.samples,
                           mount.axle_ahead_m)
    e_m, n_m, zone = _utm_track(nav, pb.origin, rec.require_gps().utm_zone or None)
    used = np.zeros(t.shape[0], bool)
    fe = pb.epoch_fix >= 0
    used[pb.epoch_idx[fe]] = fw.fix_status[pb.epoch_fix[fe]] == FIX_USED
    counts = fw.fix_status
    n_used = int((counts == FIX_USED).sum())
    n_rej = int((counts == FIX_REJECTED).sum())
    if n_used and n_rej > 0.2 * (n_used + n_rej):
        notes.append(f"{n_rej} of {n_used + n_rej} GPS fixes failed the innovation gate: "
                     "the trajectory is doubtful (GPS jumps, or a wrong mounting/latency)")
    return FusionResult(
        t_s=t, t0_s=t0, origin=pb.origin, pos_n_m=nav[:, 0:3], vel_n_mps=nav[:, 3:6],
        q_nb=nav[:, 6:10], utm_e_m=e_m, utm_n_m=n_m, utm_zone=int(zone), gps_used=used,
        epoch_t_s=ep_t, states=states, states_sigma=sig, smoothed_correction=ds,
        layout=layout, mounting=final_mount, mount_sigma_rad=m_sig, latency_s=latency,
        alignment=al, fix_status=fw.fix_status, fix_t_s=pb.fix_t_s, smoothed=s.smooth,
        settings=s, problem=pb, forward=fw, magnetometer=mag_info, notes=tuple(notes))
