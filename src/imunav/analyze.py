"""The whole lab analysis: from a circles run and a driving run to every number and figure.

:func:`analyze` is the pure core: two :class:`~imunav.model.Recording` in, one
:class:`Analysis` out (nothing touches files). It calls each stage of the toolkit in turn:

1. checks of the two runs (an IMU with a magnetometer in each, plausible field magnitudes in
   the same unit, a circles run that actually goes round: otherwise a clear error that says
   what to do, e.g. swap ``--circles`` and ``--driving``);
2. the hard/soft-iron calibration on the circles (:mod:`imunav.calibration`);
3. the declination (WMM at the driving run's first fix, or ``declination_deg``);
4. the prepared drive (:func:`imunav.prepare.prepare_drive`, stage key ``gps``): the GPS
   velocity and true course, the one GPS latency, the stops, the GPS speed at the IMU
   stamps, the pitch reference and w^2, computed once and passed to every later stage;
5. the heading estimates on the driving run (:mod:`imunav.heading`) and, next to them,
   Madgwick and Mahony (:mod:`imunav.ahrs`) on the calibrated field (computed once);
6. the forward velocity, its 'auto' method chosen by the held-out score
   (:mod:`imunav.selection`), and the lab's dynamics check (:mod:`imunav.velocity`);
7. dead reckoning and its comparison with GPS (:mod:`imunav.deadreckon`);
8. the VN-100 datasheet's navigation budget (:mod:`imunav.noise`);
9. the self-checks of every result (:mod:`imunav.quality`).

:func:`_analyze` is that list as code: one ``with stages.run(key):`` block per stage around
one call of a typed stage function (``_stage_calibration``, ``_stage_prepare``,
``_stage_heading``, ...), whose result is passed on by name. A stage that cannot run on
this data (no GPS, a stage error) is recorded in :attr:`Analysis.stages` with the reason
(:class:`StageSkipped`, or the error); the report then says so plainly instead of showing
a figure. :func:`write_outputs` is the thin I/O edge that writes ``report.html``,
``metrics.json``, ``calibration.json``, the CSV time series and ``figures/*.png`` from the
:class:`Analysis` alone (:mod:`imunav.report` computes nothing of the stages);
:func:`run_demo` does all of it on simulated runs with known truth.

Time: ``t`` is seconds since the driving run's first IMU sample; ``stamp`` is UNIX seconds
on the clock the importer chose. Heading: every yaw here is **magnetic** (clockwise from
magnetic north) unless its name says ``true``; GPS course is clockwise from true north, so
comparisons add the declination to the magnetic estimates.
"""

from __future__ import annotations

import contextlib
import math
import re
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from threadpoolctl import threadpool_limits

from . import _ahead
from ._jit import compile_ahead, compile_while_waiting
from ._parallel import Call, Helper
from .ahrs import madgwick, mahony
from .calibration import (
    EARTH_FIELD_MAX_T,
    EARTH_FIELD_MIN_T,
    MagCalibration,
    fit_calibration,
    median_field_t,
)
from .deadreckon import DeadReckoningResult, DeadReckonSettings, compare_with_gps, dead_reckon
from .errors import CalibrationError, ImunavError, StreamNotFoundError
from .gpsvel import GpsLatency, GpsVelocity
from .heading import (
    HeadingResult,
    HeadingScore,
    HeadingSettings,
    estimate_headings,
    heading_error_vs_course,
    score_heading,
)
from .io import ImportOptions, load
from .magmodel import earth_field
from .model import ImuData, Recording
from .noise import ImuNoise, NavigationBudget, datasheet_noise, navigation_budget
from .prepare import PreparedDrive, PrepareSettings, prepare_recording
from .quality import DriveQuality, assess
from .selection import VelocityChoice, choose_heading, choose_velocity, heldout_rms_mps
from .units import GAUSS_PER_TESLA
from .velocity import (
    DynamicsResult,
    VelocityResult,
    VelocitySettings,
    forward_acceleration,
    forward_velocity_with_lever_arm,
    moving_mean_speed_mps,
)

if TYPE_CHECKING:  # the simulator (and scipy.ndimage) only for the demo: run_demo imports it
    from . import sim

__all__ = [
    "AnalyzeSettings",
    "StageStatus",
    "Truth",
    "Analysis",
    "Progress",
    "AhrsHeading",
    "OutputFiles",
    "StartedOutputs",
    "STAGES",
    "StageSkipped",
    "moving_mean_speed_mps",
    "imu_only_forward_acceleration",
    "deadreckon_heading_true",
    "field_mismatch",
    "load_runs",
    "check_runs",
    "analyze",
    "heading_error_vs_course",
    "heading_errors_vs_course",
    "start_outputs",
    "write_outputs",
    "run_demo",
    "truth_from_sim",
    "summary_text",
]

Progress = Callable[[str, int, int], None]
"""``progress(stage_label, index, total)``: called before each stage (index from 1);
``total == 0`` for steps outside the counted stages (writing files)."""

STAGES = (
    ("checks", "checking the two runs"),
    ("calibration", "calibrating the magnetometer on the circles"),
    ("declination", "declination from the World Magnetic Model"),
    ("gps", "GPS velocity and course"),
    ("fusion", "GPS/INS fusion and outage test"),
    ("heading", "heading estimates"),
    ("ahrs", "Madgwick / Mahony filters"),
    ("velocity", "forward velocity"),
    ("dynamics", "dynamics check (w X' vs y''_obs)"),
    ("deadreckon", "dead reckoning vs GPS"),
    ("noise", "VN-100 datasheet navigation budget"),
    ("truth", "comparison with the simulation truth"),
)
"""(key, label) of every stage, in order."""


@dataclass(frozen=True)
class AnalyzeSettings:
    """What the analysis does; every field has a sensible default."""

    declination_deg: float | None = None
    """Magnetic declination, degrees east positive; None: WMM at the driving run's first
    GPS fix (or the circles run's), 0 without any GPS (and the report says so)."""
    min_speed_mps: float = 3.0
    """Heading is scored against the GPS course only where the GPS speed exceeds this,
    m/s (the course of a slow car is noise)."""
    calibration_model: Literal["auto", "2d", "3d"] = "auto"
    """Magnetometer calibration model, see :func:`imunav.calibration.fit_calibration`."""
    min_coverage_deg: float = 300.0
    """Heading coverage the circles must reach, degrees."""
    heading: HeadingSettings | None = None
    """Settings of :func:`imunav.heading.estimate_headings` (None: its defaults)."""
    velocity: VelocitySettings | None = None
    """:class:`imunav.velocity.VelocitySettings` (None: its defaults); its stop settings
    are also the prepared drive's (:mod:`imunav.prepare`)."""
    deadreckon: DeadReckonSettings | None = None
    """Settings of the dead reckoning (None: its defaults)."""
    run_ahrs: bool = True
    """Also run Madgwick and Mahony on the calibrated field and score them."""
    swap_check: bool = True
    """Refuse runs that look swapped (see :func:`check_runs`)."""
    gps_latency_s: float | None = None
    """How late the GPS stamps are on the IMU clock, s; None: estimated once
    (:func:`imunav.gpsvel.estimate_gps_latency`) and the same value used by the heading
    scores, the velocity and the dead reckoning."""
    deadreckon_heading: Literal["auto", "acf", "cf", "gyro", "mag"] = "auto"
    """Heading the dead reckoning uses (as ``imunav deadreckon --heading``); 'auto': the
    one of acf, cf and mag with the lowest RMS against the GPS course
    (:func:`imunav.selection.choose_heading`; acf without GPS)."""
    allan: ImuNoise | None = None
    """Measured IMU noise (:class:`imunav.noise.ImuNoise`, e.g. from ``imunav allan``'s
    JSON via :meth:`imunav.allan.AllanAnalysis.imu_noise`), shown next to the datasheet
    budget; None: the datasheet only."""
    allan_source: str = ""
    """Where the measured noise came from (file name), for the report."""
    run_fusion: bool = True
    """Also run the GPS/INS filter and smoother (:func:`imunav.fusion.fuse`, default
    settings, this analysis's GPS latency and measured noise) and its outage test."""
    fusion_outages_s: tuple[float, ...] = (10.0, 30.0, 60.0)
    """Outage durations of the fusion's outage test, s."""
    max_field_mismatch: float = 0.30
    """Largest relative difference of the calibrated horizontal field radius between the
    driving run and the circles run (the larger over the smaller, minus 1) before the
    calibration is declared not to belong to this drive (different car, mounting or
    place): see :func:`field_mismatch`."""


@dataclass(frozen=True)
class StageStatus:
    """What happened to one stage."""

    key: str
    """Stage key (see :data:`STAGES`)."""
    state: Literal["ok", "missing", "skipped", "failed"]
    """ok; skipped (no data for it, e.g. no GPS); failed (it raised: the message says
    why); missing (a stage this version does not have: never produced by :func:`analyze`,
    which calls every stage directly, but kept for results written by other versions)."""
    message: str = ""
    """Why it is not ok (one sentence), or notes."""
    seconds: float = 0.0
    """Wall time of the stage, s."""


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of simulated runs (from :mod:`imunav.sim`), for the demo."""

    hard_iron_t: np.ndarray
    """(3,) simulated hard iron h of ``m_meas = S m_true + h``, tesla, body frame."""
    hard_iron_2d_t: np.ndarray
    """(2,) the horizontal offset a 2-D (level) calibration should find, tesla: ``h_xy +
    S_xz m_z`` with ``m_z`` the mean true vertical body field of the circles run (the
    soft iron's cross terms turn the constant vertical field into a horizontal offset)."""
    soft_iron_distortion: np.ndarray
    """(3, 3) the simulated distortion S."""
    stamp_s: np.ndarray
    """(N,) driving run IMU stamps, UNIX s."""
    yaw_mag_rad: np.ndarray
    """(N,) true magnetic heading of the IMU's x axis, rad."""
    yaw_rad: np.ndarray
    """(N,) true heading (from true north) of the IMU's x axis, rad."""
    pos_e_m: np.ndarray
    """(N,) true UTM easting of the IMU, m."""
    pos_n_m: np.ndarray
    """(N,) true UTM northing of the IMU, m."""
    speed_mps: np.ndarray
    """(N,) true forward speed of the rotation centre, m/s."""
    lever_arm_x_m: float
    """True forward offset of the IMU from the rotation centre, m."""
    declination_rad: float
    """Declination the simulator used, rad east."""
    mount_yaw_rad: float
    """True mounting yaw of the IMU relative to the car, rad."""


@dataclass(frozen=True, eq=False)
class Analysis:
    """Everything the analysis found. Results of missing or failed stages are None."""

    circles: Recording
    driving: Recording
    settings: AnalyzeSettings
    stages: tuple[StageStatus, ...]
    calibration: MagCalibration | None = None
    """:class:`imunav.calibration.MagCalibration` fitted on the circles."""
    declination_rad: float = 0.0
    """Declination used (east positive), rad."""
    declination_source: str = ""
    """Where it came from (sentence)."""
    gps_vel: GpsVelocity | None = None
    """:class:`imunav.gpsvel.GpsVelocity` of the driving run's GPS (None without GPS)."""
    heading: HeadingResult | None = None
    """The heading result (:mod:`imunav.heading`)."""
    ahrs: dict[str, AhrsHeading] = field(default_factory=dict)
    """Filter name -> :class:`AhrsHeading` (the filter's heading) on the driving run."""
    velocity: VelocityResult | None = None
    """:class:`imunav.velocity.VelocityResult`."""
    dynamics: DynamicsResult | None = None
    """:class:`imunav.velocity.DynamicsResult`."""
    deadreckon: DeadReckoningResult | None = None
    """The dead-reckoning comparison (:mod:`imunav.deadreckon`)."""
    trajectory: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """The IMU dead-reckoned track: (stamps UNIX s, east m, north m), each (N,); UTM when
    compared with GPS (the lab-aligned track), metres from the start without GPS."""
    budget: NavigationBudget | None = None
    """:class:`imunav.noise.NavigationBudget` from the VN-100 datasheet."""
    budget_measured: NavigationBudget | None = None
    """:class:`imunav.noise.NavigationBudget` from the measured (Allan) noise, or None."""
    gps_latency: GpsLatency | None = None
    """:class:`imunav.gpsvel.GpsLatency` of the one latency estimate (None when given or
    without GPS)."""
    gps_latency_s: float = 0.0
    """The GPS latency used by every stage (heading scores, velocity, dead reckoning), s."""
    gps_latency_source: str = ""
    """How it was obtained (sentence)."""
    deadreckon_heading: str = ""
    """Key of the heading the dead reckoning used (``acf``, ``cf``, ...), '' if not run."""
    field_mismatch: str = ""
    """Non-empty when the circles run does not match the driving run (calibrated field
    radius differs by more than ``max_field_mismatch``): the banner text."""
    field_radius_ratio: float = float("nan")
    """Median calibrated horizontal field radius, driving run / circles run."""
    truth: Truth | None = None
    """Simulation truth (demo only)."""
    circles_turn_deg: float = float("nan")
    """Net heading change of the circles run from the integrated gyro z, degrees."""
    warnings: tuple[str, ...] = ()
    """Everything the user should know that is not an error (one sentence each)."""
    quality: DriveQuality | None = None
    """:class:`imunav.quality.DriveQuality`: every stage's self-checks (ok / doubtful /
    failed with the reason) and the overall status."""
    velocity_choice: VelocityChoice | None = None
    """:class:`imunav.selection.VelocityChoice` of an 'auto' velocity (None when the
    method was given or without GPS)."""
    velocity_heldout_rms_mps: float = float("nan")
    """RMS of the velocity on GPS fixes held out of its fit, m/s (NaN when not scored)."""
    mean_speed_mps: float = float("nan")
    """The drive's moving mean GPS speed (:func:`imunav.velocity.moving_mean_speed_mps`),
    m/s: the one "mean speed" of the whole report (NaN without GPS)."""
    heading_errors: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """Estimate -> (GPS stamps UNIX s, error deg) against the GPS course
    (:func:`heading_errors_vs_course`), for the report's heading-error figure."""
    fusion: Any = None
    """:class:`imunav.fusion.FusionResult` of the driving run (None: not run or failed)."""
    fusion_outages: Any = None
    """:class:`imunav.fusion.OutageResult` of its outage test."""
    fusion_summary: dict = field(default_factory=dict)
    """:func:`imunav.fusion.summary.fusion_summary` of it (``metrics.json`` ``fusion``)."""
    seconds: float = 0.0
    """Wall time of :func:`analyze`, s."""
    import_seconds: float = float("nan")
    """Wall time of importing the two runs, s (set by the caller that imported them)."""

    def stage(self, key: str) -> StageStatus:
        for s in self.stages:
            if s.key == key:
                return s
        return StageStatus(key, "skipped", "not run")

    @property
    def t0(self) -> float:
        """Origin of ``t``: the driving run's first IMU stamp, UNIX s."""
        return self.driving.t0

    @property
    def has_gps(self) -> bool:
        return self.driving.gps is not None and len(self.driving.gps) > 1


# --------------------------------------------------------------------------- loading


def _source_name(rec: Recording, fallback: str) -> str:
    return ", ".join(rec.sources) or fallback


def load_runs(circles_paths: Sequence[str | Path], driving_paths: Sequence[str | Path],
              options: ImportOptions | None = None, *,
              circles_options: ImportOptions | None = None,
              driving_options: ImportOptions | None = None) -> tuple[Recording, Recording]:
    """Import the two runs with :func:`imunav.io.load` (one :class:`ImportOptions` for
    both, or one per run)."""
    if options is None:
        options = ImportOptions()
    circles = load([str(p) for p in circles_paths], circles_options or options)
    driving = load([str(p) for p in driving_paths], driving_options or options)
    return circles, driving


# --------------------------------------------------------------------------- checks


def _net_turn_deg(imu: ImuData) -> tuple[float, float]:
    """(net heading change from the integrated gyro z in degrees, fraction of time turning
    faster than 5 deg/s)."""
    t = np.asarray(imu.stamp_s, float)
    wz = np.asarray(imu.gyro_b[:, 2], float)
    if t.shape[0] < 3:
        return 0.0, 0.0
    wz = np.where(np.isfinite(wz), wz, 0.0)
    dt = np.diff(t)
    med = float(np.median(dt)) if dt.size else 0.0
    dt = np.where(dt > 5 * med, 0.0, dt)
    turn = float(np.degrees(np.sum(0.5 * (wz[1:] + wz[:-1]) * dt)))
    frac = float(np.mean(np.abs(wz) > np.radians(5.0)))
    return turn, frac


def _units_of(rec: Recording) -> str:
    units = {s.mag_units for s in rec.streams if s.kind == "imu" and s.mag_units}
    return "/".join(sorted(units)) if units else "unknown units"


def check_runs(circles: Recording, driving: Recording, *, swap_check: bool = True
               ) -> tuple[list[str], float]:
    """Check that the runs can be analysed; returns (warnings, net turn of the circles run
    in degrees). Raises an :class:`ImunavError` subclass with what to do otherwise.

    Swapped runs are recognised two ways: the circles run does not turn a full circle, or
    (``swap_check``) it turns less than 30% of the time while the driving run turns more
    than 60% of the time.
    """
    warns: list[str] = []
    field_t: dict[int, float] = {}  # median field of each run, computed once
    cname = _source_name(circles, "the circles run")
    dname = _source_name(driving, "the driving run")
    cimu = circles.require_imu("the magnetometer calibration (--circles)")
    dimu = driving.require_imu("heading, velocity and dead reckoning (--driving)")
    for rec, imu, name, flag in ((circles, cimu, cname, "--circles-mag-units"),
                                 (driving, dimu, dname, "--driving-mag-units")):
        units = _units_of(rec)
        other = "gauss" if units == "tesla" else "tesla"
        if not imu.has_mag:
            raise StreamNotFoundError(
                f"{name}: the IMU stream has no magnetometer samples; record the VN-100's "
                "magnetometer too (e.g. the $VNYMR output)"
            )
        rows = np.all(np.isfinite(np.asarray(imu.mag_b, float)), axis=1)
        if rows.mean() < 0.5:
            dropped = sum(v for st in rec.streams if st.kind == "imu"
                          for k, v in st.skipped.items() if k.startswith("mag"))
            raise ImunavError(
                f"{name}: {100 * (1 - rows.mean()):.0f}% of the magnetometer samples are "
                f"missing or out of range when read as {units} ({dropped} flagged by the "
                f"importer): the units are wrong; pass {flag} {other} (or auto)"
            )
        b = field_t[id(imu)] = median_field_t(imu.mag_b)
        if not (EARTH_FIELD_MIN_T <= b <= EARTH_FIELD_MAX_T):
            guess = "gauss" if b > EARTH_FIELD_MAX_T else "tesla"
            raise ImunavError(
                f"{name}: the magnetometer reads a median {b:.3g} T "
                f"({b * GAUSS_PER_TESLA:.3g} G) when read as {units}, not an Earth field "
                f"(5e-6 to 5e-4 T): the units are wrong; pass {flag} {guess}"
            )
    bc, bd = field_t[id(cimu)], field_t[id(dimu)]
    uc, ud = _units_of(circles), _units_of(driving)
    if uc != ud:
        warns.append(
            f"the circles run was recorded in {uc} and the driving run in {ud}; both were "
            "converted to tesla before the analysis"
        )
    ratio = max(bc, bd) / min(bc, bd)
    if ratio > 2.0:
        warns.append(
            f"the median field differs {ratio:.1f}x between the runs "
            f"({bc * GAUSS_PER_TESLA:.3f} G circles, {bd * GAUSS_PER_TESLA:.3f} G driving): "
            "a different mounting or a unit mix-up; check --circles-mag-units / "
            "--driving-mag-units"
        )
    turn_c, frac_c = _net_turn_deg(cimu)
    turn_d, frac_d = _net_turn_deg(dimu)
    if abs(turn_c) < 330.0:
        head = (f"{cname}: the circles run turns only {abs(turn_c):.0f} deg in total (gyro z), "
                "no full circle")
        if abs(turn_d) >= 330.0 and frac_d > frac_c:
            raise CalibrationError(
                f"{head}, while the driving run ({dname}) turns {abs(turn_d):.0f} deg: the runs "
                "look swapped; swap --circles and --driving"
            )
        raise CalibrationError(
            f"{head}; the calibration needs at least one full circle: drive a few slow "
            "circles (or swap --circles and --driving if you swapped them)"
        )
    if frac_c < 0.3 and frac_d > 0.6:
        msg = (f"the circles run ({cname}) turns faster than 5 deg/s only {100 * frac_c:.0f}% "
               f"of the time and the driving run ({dname}) {100 * frac_d:.0f}%: the runs look "
               "swapped")
        if not swap_check:
            warns.append(msg + " (check disabled)")
        else:
            raise CalibrationError(
                msg + "; swap --circles and --driving (or pass --no-swap-check if this is "
                "really the circles run)"
            )
    elif frac_c < 0.3 and frac_d > 2 * frac_c:
        warns.append(
            f"the circles run turns faster than 5 deg/s only {100 * frac_c:.0f}% of the time, "
            f"the driving run {100 * frac_d:.0f}%: are --circles and --driving swapped?"
        )
    if driving.gps is None or len(driving.gps) < 2:
        warns.append(
            f"{dname}: no GPS stream in the driving run, so nothing is compared with GPS "
            "(heading vs course, velocity vs GPS speed, trajectory vs GPS track); pass the "
            "GPS file of the drive too"
        )
    return warns, turn_c


# --------------------------------------------------------------------------- stages
# Each stage is one function: typed inputs in, a typed result out. One that cannot run on
# this data raises StageSkipped with the reason; _Stages.run records what happened.


class StageSkipped(Exception):
    """A stage that cannot run on this data (the message says why)."""


class _Stages:
    """The status of every stage, and the progress calls.

    ``with stages.run(key):`` around one stage call records ``ok``, ``skipped`` (the stage
    raised :class:`StageSkipped`, or a stream it needs is missing) or ``failed`` (it
    raised: the message names the error; a bug elsewhere is "internal error ... please
    report it") with the stage's wall time; the analysis goes on after a failed stage
    unless ``fatal``."""

    def __init__(self, progress: Progress | None) -> None:
        self.statuses: list[StageStatus] = []
        self._progress = progress
        self._index = {k: i + 1 for i, (k, _) in enumerate(STAGES)}
        self._labels = dict(STAGES)

    def in_order(self) -> tuple[StageStatus, ...]:
        """The statuses in the order of :data:`STAGES` (a stage forked to another core
        finishes later than its place: its status goes in its place all the same)."""
        return tuple(sorted(self.statuses, key=lambda st: self._index.get(st.key, 0)))

    def skip(self, key: str, message: str) -> None:
        """Record a stage that was not run at all."""
        self.statuses.append(StageStatus(key, "skipped", message))

    @contextlib.contextmanager
    def run(self, key: str, *, fatal: bool = False) -> Iterator[None]:
        if self._progress is not None:
            self._progress(self._labels[key], self._index[key], len(STAGES))
        t0 = time.perf_counter()
        try:
            yield
        except StageSkipped as err:
            self.statuses.append(StageStatus(key, "skipped", str(err), time.perf_counter() - t0))
        except StreamNotFoundError as err:
            if fatal:
                raise
            self.statuses.append(StageStatus(key, "skipped", str(err), time.perf_counter() - t0))
        except (ImunavError, ValueError, np.linalg.LinAlgError) as err:
            if fatal:
                raise
            self.statuses.append(StageStatus(key, "failed", f"{type(err).__name__}: {err}",
                                             time.perf_counter() - t0))
        except Exception as err:  # noqa: BLE001 - a bug in one stage must not lose the rest
            if fatal:
                raise
            where = traceback.extract_tb(err.__traceback__)[-1]
            self.statuses.append(StageStatus(
                key, "failed", f"internal error {type(err).__name__}: {err} "
                f"(at {Path(where.filename).name}:{where.lineno}; please report it)",
                time.perf_counter() - t0))
        else:
            self.statuses.append(StageStatus(key, "ok", "", time.perf_counter() - t0))


def _stage_calibration(circles: Recording, settings: AnalyzeSettings, dname: str
                       ) -> MagCalibration:
    cname = _source_name(circles, "the circles run")
    try:
        return fit_calibration(circles.require_imu(), model=settings.calibration_model,
                               min_coverage_deg=settings.min_coverage_deg, source=cname)
    except CalibrationError as err:
        raise CalibrationError(
            f"{err} (circles run: {cname}; driving run: {dname}; if you swapped them, "
            "swap --circles and --driving)"
        ) from err


def _stage_declination(circles: Recording, driving: Recording, settings: AnalyzeSettings
                       ) -> tuple[float, str]:
    """(declination rad east, where it came from)."""
    if settings.declination_deg is not None:
        return math.radians(settings.declination_deg), (
            f"{settings.declination_deg:+.2f} deg, given with --declination")
    for rec, which in ((driving, "driving"), (circles, "circles")):
        g = rec.gps
        if g is None or len(g) == 0:
            continue
        ok = np.isfinite(g.lat_deg) & np.isfinite(g.lon_deg)
        if not ok.any():
            continue
        i = int(np.flatnonzero(ok)[0])
        f = earth_field(float(g.lat_deg[i]), float(g.lon_deg[i]), float(g.stamp_s[i]))
        return f.declination_rad, (
            f"{math.degrees(f.declination_rad):+.2f} deg from {f.model} at the {which} run's "
            f"first fix ({g.lat_deg[i]:.4f}, {g.lon_deg[i]:.4f})")
    return 0.0, "0 deg: no GPS position to look it up and no --declination given"


def _velocity_settings(settings: AnalyzeSettings) -> VelocitySettings:
    return settings.velocity or VelocitySettings()


def _stage_prepare(driving: Recording, settings: AnalyzeSettings) -> PreparedDrive:
    """The prepared drive (:func:`imunav.prepare.prepare_drive`): the GPS velocity and
    course, the one GPS latency (for the heading scores, the velocity and the dead
    reckoning), the stops, the GPS speed at the IMU stamps, the pitch reference, w^2."""
    vs = _velocity_settings(settings)
    ps = PrepareSettings(gps_latency_s=settings.gps_latency_s,
                         latency_min_speed_mps=settings.min_speed_mps,
                         gps_max_gap_s=vs.gps_max_gap_s, stationary=vs.stationary)
    return prepare_recording(driving, ps)


def _stage_heading(driving: Recording, calibration: MagCalibration | None,
                   settings: AnalyzeSettings, declination_rad: float,
                   latency_s: float | None) -> HeadingResult:
    hs = settings.heading if settings.heading is not None else HeadingSettings()
    # one declination and one GPS latency for the whole analysis: this pipeline's
    hs = replace(hs, declination_deg=math.degrees(declination_rad),
                 min_speed_mps=settings.min_speed_mps)
    if latency_s is not None:
        hs = replace(hs, gps_latency_s=float(latency_s))
    return estimate_headings(driving.require_imu(), driving.gps if _has_gps(driving) else None,
                             calibration, hs)


def _stage_ahrs(driving: Recording, mag_cal_b_t: np.ndarray,
               heading: HeadingResult | None) -> dict[str, AhrsHeading]:
    """Madgwick and Mahony on the calibrated field ``mag_cal_b_t`` (N, 3), tesla, each
    scored against the heading stage's GPS course (``heading.truth``) when there is one."""
    imu = driving.require_imu()
    out = {}
    for name, fn in (("madgwick", madgwick), ("mahony", mahony)):
        res = fn(imu.acc_b, imu.gyro_b, mag_cal_b_t, imu.stamp_s)
        score = None
        if heading is not None and heading.truth is not None:
            score = score_heading(heading.stamp_s, np.unwrap(res.yaw) + heading.declination_rad,
                                  heading.truth, note="whole drive, no offset; calibrated field")
        out[name] = AhrsHeading(method=res.method, yaw=res.yaw, used_mag=res.used_mag,
                                counts=dict(res.counts), score=score)
    return out


def heading_errors_vs_course(heading: HeadingResult, gps_vel: GpsVelocity | None,
                             min_speed_mps: float
                             ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Estimate name -> (GPS stamps, heading error in degrees) of the calibrated
    magnetometer, the integrated gyro, the (adaptive) complementary filter and the unit's
    own yaw against the heading stage's own GPS course (latency-corrected stamps,
    speed-filtered) when it has one, so that the plotted errors are the ones its RMS
    scores are made of; else against ``gps_vel`` above ``min_speed_mps``."""
    h = heading
    course = h.truth if h.truth is not None else gps_vel
    if course is None:
        return {}
    ms = h.truth.min_speed_mps if h.truth is not None else min_speed_mps
    series = {"calibrated magnetometer": h.yaw_mag, "integrated gyro": h.yaw_gyro}
    if getattr(h, "yaw_acf", None) is not None:
        series["adaptive complementary filter"] = h.yaw_acf
    else:
        series["complementary filter"] = h.yaw_cf
    if h.yaw_imu is not None:
        series["VN-100 yaw"] = h.yaw_imu
    return {name: heading_error_vs_course(h.stamp_s, y, course, h.declination_rad, ms)
            for name, y in series.items()}


@dataclass(frozen=True, eq=False)
class AhrsHeading:
    """What the analysis keeps of one AHRS filter run (:mod:`imunav.ahrs`): its heading.
    The quaternions and Mahony's bias history, seven times the size, are not kept; run
    :func:`imunav.ahrs.madgwick` / :func:`imunav.ahrs.mahony` for them."""

    method: str
    """'madgwick' or 'mahony' ('-imu' appended when run without magnetometer)."""
    yaw: np.ndarray
    """(N,) rad, clockwise from the calibrated field's north, in (-pi, pi]."""
    used_mag: bool = True
    """Whether the magnetometer was used."""
    counts: dict[str, int] = field(default_factory=dict)
    """Steps not fully used, by reason (see :class:`imunav.ahrs.AhrsResult`)."""
    score: HeadingScore | None = None
    """Its heading (declination added) against the heading stage's GPS course, whole
    drive, no offset (None without GPS course)."""


def _stage_velocity(settings: AnalyzeSettings, drive: PreparedDrive | None
                    ) -> tuple[VelocityResult, DynamicsResult, VelocityChoice | None, float]:
    """(velocity, dynamics, 'auto' choice or None, held-out RMS m/s): the velocity and the
    lever arm iterated together, as ``imunav velocity`` / ``imunav deadreckon`` do, on the
    prepared drive (its GPS latency, stops, ...); 'auto' chosen by
    :func:`imunav.selection.choose_velocity`."""
    if drive is None:
        raise StageSkipped("needs the prepared drive (stage gps), which failed")
    vs = _velocity_settings(settings)
    imu, gps = drive.imu, drive.gps
    if gps is not None:
        vs = replace(vs, gps_lag_s=drive.latency_s)
    # 'auto': the method and pitch by their held-out score on this drive's GPS
    choice = None
    if vs.method == "auto" and vs.pitch_source == "auto" and gps is not None:
        choice = choose_velocity(imu, gps, vs, mean_speed_mps=_mean_speed(drive), drive=drive)
        vs = replace(vs, method=choice.method, pitch_source=choice.pitch_source)
    vel, dyn = forward_velocity_with_lever_arm(imu, gps, vs, drive=drive)
    heldout = choice.heldout_rms_mps if choice is not None else float("nan")
    if choice is None and gps is not None and vel.method == "gps_ls":
        # a forced GPS fit: its honest score too
        heldout = heldout_rms_mps(imu, gps, replace(vs, method=vel.method,
                                                    pitch_source=vel.pitch_source), vel,
                                  drive=drive)
    return vel, dyn, choice, heldout


def _mean_speed(drive: PreparedDrive | None) -> float:
    """The drive's moving mean GPS speed, m/s (NaN without GPS)."""
    if drive is None or drive.gps_vel is None:
        return float("nan")
    return moving_mean_speed_mps(drive.gps_vel.speed_mps)


def _has_gps(rec: Recording) -> bool:
    return rec.gps is not None and len(rec.gps) > 1


def _stage_dynamics(velocity: VelocityResult | None, dynamics: DynamicsResult | None
                    ) -> DynamicsResult:
    """The dynamics check, computed with the velocity (the lever arm iterated with it)."""
    if velocity is None or dynamics is None:
        raise StageSkipped("needs the forward velocity, which is not available")
    return dynamics


def imu_only_forward_acceleration(imu: ImuData, lever_arm_m: float, *,
                                  w2_rps2: np.ndarray | None = None) -> np.ndarray:
    """(N,) forward acceleration, m/s^2, from the IMU alone: acc_x with the gravity leak of
    the unit's own pitch removed (zero pitch when the unit recorded none) and the
    centripetal term of the lever arm. Nothing in it is fitted to GPS, so the fair
    dead-reckoning test may use it (the velocity's own ``acc_forward_mps2`` may carry a
    GPS-aided pitch). The same input as ``imunav deadreckon``. ``w2_rps2``: the drive's
    w^2 (:attr:`imunav.prepare.PreparedDrive.w2_rps2`) when already computed."""
    pitch = (np.nan_to_num(np.asarray(imu.ypr[:, 1], float)) if imu.ypr is not None
             else np.zeros(len(imu)))
    lever = float(lever_arm_m) if np.isfinite(lever_arm_m) else 0.0
    return forward_acceleration(imu, pitch, lever_arm_m=lever, w2_rps2=w2_rps2)


def deadreckon_heading_true(heading: HeadingResult, key: str) -> np.ndarray:
    """(N,) true heading, rad, of the estimate ``key`` (acf, cf, gyro, mag) of a
    :class:`imunav.heading.HeadingResult`, as ``imunav deadreckon --heading`` picks it."""
    if key == "acf":
        return np.asarray(heading.heading_true, float)
    attr = {"cf": "yaw_cf", "gyro": "yaw_gyro", "mag": "yaw_mag"}[key]
    return np.asarray(getattr(heading, attr), float) + float(heading.declination_rad)


def _stage_deadreckon(drive: PreparedDrive | None, heading: HeadingResult | None,
                      velocity: VelocityResult | None, dynamics: DynamicsResult | None,
                      settings: AnalyzeSettings
                      ) -> tuple[DeadReckoningResult | None,
                                 tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(comparison with GPS or None, (stamps, east, north) of the track)."""
    if velocity is None or drive is None:
        raise StageSkipped("needs the forward velocity, which is not available")
    if heading is None:
        raise StageSkipped("needs the heading estimates, which are not available")
    t = np.asarray(heading.stamp_s, float)
    psi = deadreckon_heading_true(heading, settings.deadreckon_heading)
    lever = float("nan")
    if dynamics is not None and np.isfinite(dynamics.x_c_m):
        lever = float(dynamics.x_c_m)
    if not drive.has_gps:
        e, n = dead_reckon(t, np.asarray(velocity.v_mps, float), psi)
        return None, (t, e, n)
    imu = drive.imu
    cmp = compare_with_gps(
        t, np.asarray(velocity.v_mps, float), psi, drive.gps,
        acc_forward_mps2=imu_only_forward_acceleration(imu, lever, w2_rps2=drive.w2_rps2),
        # the fair test's zero-velocity updates: stops from the IMU alone (the velocity's
        # own mask is vetoed by the GPS speed)
        stationary=np.array(drive.stops_imu),
        yaw_rate_rps=np.asarray(imu.gyro_b[:, 2], float), lever_arm_m=lever,
        gps_lag_s=drive.latency_s, settings=settings.deadreckon,
    )
    return cmp, (cmp.stamp_s, cmp.e_m, cmp.n_m)


def _stage_fusion(driving: Recording, s: AnalyzeSettings, drive: PreparedDrive | None,
                  calibration: MagCalibration | None = None, declination_rad: float = 0.0):
    """(FusionResult, OutageResult, summary dict) of the driving run; the analysis'
    calibration and declination for the magnetic heading update (used where the data
    says it helps: :class:`imunav.fusion.MagAiding`)."""
    if drive is None or not drive.has_gps:
        raise StageSkipped("no GPS in the driving run")
    if not s.run_fusion:
        raise StageSkipped("not asked for")
    from .fusion import FusionSettings, evaluate_outages, fuse
    from .fusion.summary import fusion_summary

    res = fuse(driving, FusionSettings(noise=s.allan, latency_s=drive.latency_s,
                                       mag_calibration=calibration,
                                       declination_deg=math.degrees(declination_rad)))
    out = evaluate_outages(res, tuple(s.fusion_outages_s))
    summary = fusion_summary(res, driving.require_gps(), out)
    return res.slim(), out, summary


def _fusion_quietly(*args: Any) -> Any:
    """:func:`_stage_fusion` for :func:`_start_fusion`'s process: its result, or None when it
    raised or warned (the stage is then run again in the analysis' own process, so that
    its error, traceback and warnings are exactly those of a run there)."""
    import warnings

    from .fusion._compiled import STAGE_AHEAD, compile_helpers_ahead

    compile_helpers_ahead(STAGE_AHEAD)  # a first run: the filter's helpers, while it waits
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = _stage_fusion(*args)
        except Exception:  # noqa: BLE001 - redone where the stage runs (see above)
            return None
    return None if caught else out


def _start_fusion(driving: Recording, s: AnalyzeSettings, drive: PreparedDrive | None,
                  calibration: MagCalibration | None, declination_rad: float) -> Helper | None:
    """The fusion stage started in a forked process (:func:`imunav._parallel.fork_call`)
    where it can run (GPS, asked for, a second CPU), or None: it then runs in its place."""
    from ._parallel import can_fork, fork_call

    if drive is None or not drive.has_gps or not s.run_fusion or not can_fork():
        return None
    return fork_call(_fusion_quietly, driving, s, drive, calibration, declination_rad)


def _fusion_result(job: Helper | None, driving: Recording, s: AnalyzeSettings,
                   drive: PreparedDrive | None, calibration: MagCalibration | None,
                   declination_rad: float) -> Any:
    """:func:`_stage_fusion`'s answer: from ``job`` (:func:`_start_fusion`) when it has one,
    else computed here (the same code on the same values)."""
    if job is not None:
        compile_while_waiting()  # a first run: what the stage needs after the filter
    got = job.result() if job is not None else None
    if got is None:
        got = _stage_fusion(driving, s, drive, calibration, declination_rad)
    return got


def _stage_noise(velocity: VelocityResult | None, gps_vel: GpsVelocity | None,
                 measured: ImuNoise | None = None
                 ) -> tuple[NavigationBudget, NavigationBudget | None]:
    """(datasheet budget, measured budget or None) at the drive's moving mean speed."""
    speed = float("nan")
    if gps_vel is not None:
        speed = moving_mean_speed_mps(gps_vel.speed_mps)
    if not np.isfinite(speed) and velocity is not None:
        speed = moving_mean_speed_mps(velocity.v_mps)
    if not np.isfinite(speed):
        speed = 10.0
    horizons = np.unique(np.concatenate([np.geomspace(0.5, 600.0, 90), [10.0, 30.0, 60.0, 600.0]]))
    sheet = navigation_budget(datasheet_noise(), speed_mps=speed, horizons_s=horizons,
                              thresholds_m=(2.0, 10.0))
    meas = (navigation_budget(measured, speed_mps=speed, horizons_s=horizons,
                              thresholds_m=(2.0, 10.0)) if measured is not None else None)
    return sheet, meas


def _horizontal_radius_t(mag_cal_b_t: np.ndarray) -> float:
    """Median horizontal magnitude of a calibrated field (N, 3), tesla (NaN without
    samples)."""
    m = np.asarray(mag_cal_b_t, float)
    r = np.hypot(m[:, 0], m[:, 1])
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def field_mismatch(circles: Recording, driving: Recording, calibration: MagCalibration,
                   max_rel_diff: float = 0.30, *, driving_mag_cal_b_t: np.ndarray | None = None
                   ) -> tuple[float, str]:
    """(driving / circles ratio of the calibrated horizontal field radius, banner text or
    '').

    A calibration only corrects the car, mounting and place it was made in: the corrected
    horizontal field of the drive should have the radius of the circles'. When the two
    differ by more than ``max_rel_diff`` (symmetrically: the larger over the smaller, so
    a drive at 0.7x and one at 1.43x are equally far off) the circles run does not belong
    to this drive and every calibrated heading is untrustworthy. The same car on the same
    day gives 0.98 (Ruggles 2024), 1.00 (simulation); the 2025 ROS 2 circles against the
    2024 Ruggles drive 0.71 (1.41x). ``driving_mag_cal_b_t``: the driving run's calibrated
    field when already computed.
    """
    rc = _horizontal_radius_t(calibration.apply(circles.require_imu().mag_b))
    if driving_mag_cal_b_t is None:
        driving_mag_cal_b_t = calibration.apply(driving.require_imu().mag_b)
    rd = _horizontal_radius_t(driving_mag_cal_b_t)
    if not (np.isfinite(rc) and np.isfinite(rd)) or rc <= 0:
        return float("nan"), ""
    ratio = rd / rc
    if max(ratio, 1.0 / ratio) - 1.0 <= max_rel_diff:
        return ratio, ""
    return ratio, (
        f"THE CIRCLES RUN DOES NOT MATCH THE DRIVING RUN: the calibrated horizontal field of "
        f"the drive has {ratio:.2f}x the radius of the circles' "
        f"({rd * GAUSS_PER_TESLA:.3f} G vs {rc * GAUSS_PER_TESLA:.3f} G; more than "
        f"{100 * max_rel_diff:.0f}% apart): a different vehicle, mounting or place. The "
        f"magnetometer calibration does not apply to this drive, so the calibrated "
        f"magnetometer, complementary-filter and AHRS headings (and the dead reckoning "
        f"built on them) are NOT trustworthy. Record the circles with the same car and "
        f"mounting, on the same day, as the drive.")


# --------------------------------------------------------------------------- the core


def analyze(circles: Recording, driving: Recording,
            settings: AnalyzeSettings | None = None, *, truth: Truth | None = None,
            progress: Progress | None = None,
            meanwhile: Callable[[Analysis], object] | None = None) -> Analysis:
    """Run every stage on the two runs (see the module docstring).

    ``meanwhile``: where the fusion runs in a forked process (:func:`_start_fusion`), it
    is called once, while the fusion still runs, with the analysis of every other stage
    (``fusion`` None, no fusion status yet): the caller's chance to do on this core what
    does not need the fusion (``imunav analyze`` writes the CSVs and hands the figures
    that do not show it to its renderer: :func:`start_outputs`). The analysis returned is
    that one with the fusion's results and status added (:func:`dataclasses.replace`:
    the same stage results). Not called when the fusion runs here.

    Raises :class:`ImunavError` subclasses for runs that cannot be analysed at all (no IMU,
    no magnetometer, implausible units, no full circle in the circles run, a calibration
    that cannot be fitted). Every later stage that cannot run is recorded in
    :attr:`Analysis.stages` and the analysis goes on.

    BLAS runs on one thread meanwhile (threadpoolctl): every BLAS call here is small (a
    few hundred unknowns) or a memory-bound dot product, and OpenBLAS's thread pool spins
    on a busy machine (1M samples: 2.2 CPU s with it, 1.9 without).
    """
    with threadpool_limits(limits=1, user_api="blas"), \
            compile_ahead(KERNEL_MODULES, forked=_ahead.FORKED):
        return _analyze(circles, driving, settings or AnalyzeSettings(), truth=truth,
                        progress=progress, meanwhile=meanwhile)


KERNEL_MODULES = _ahead.ANALYSIS
"""The modules whose compiled kernels the analysis calls, in the order it first reaches them:
a first run (empty numba cache) compiles them on a second core from the last one back
(:func:`imunav._jit.compile_ahead`) while the stages compile from the first."""


def _analyze(circles: Recording, driving: Recording, s: AnalyzeSettings,
             *, truth: Truth | None, progress: Progress | None,
             meanwhile: Callable[[Analysis], object] | None = None) -> Analysis:
    """The stages in order: each is one call, its result passed on by name (a forked
    fusion's last: what comes before it does not read it)."""
    t_start = time.perf_counter()
    stages = _Stages(progress)
    warns: list[str] = list(circles.warnings) + list(driving.warnings)
    dname = _source_name(driving, "the driving run")

    with stages.run("checks", fatal=True):
        check_warnings, turn_c = check_runs(circles, driving, swap_check=s.swap_check)
    warns.extend(check_warnings)

    with stages.run("calibration", fatal=True):
        cal = _stage_calibration(circles, s, dname)

    decl_rad, decl_src = 0.0, "0 deg: the lookup failed"
    with stages.run("declination"):
        decl_rad, decl_src = _stage_declination(circles, driving, s)

    drive: PreparedDrive | None = None
    with stages.run("gps"):
        drive = _stage_prepare(driving, s)
        if not drive.has_gps:
            raise StageSkipped("no GPS in the driving run")
    # the fusion needs only what is known by now: it runs on the second core meanwhile
    # (_start_fusion). Where it cannot, it runs here first: its working set (the IMU-rate
    # trajectory and a covariance per filter epoch, ~3.4x the IMU input at 40 Hz) is the
    # analysis' largest, and it is smallest next to what the later stages keep (their
    # results, ~2.5x); its own kept result (UTM track, epoch states) is 0.5x
    fusion_job = _start_fusion(driving, s, drive, cal, decl_rad)
    fusion = fusion_out = None
    fusion_sum: dict = {}
    if fusion_job is None:
        with stages.run("fusion"):
            fusion, fusion_out, fusion_sum = _stage_fusion(driving, s, drive, cal, decl_rad)
    mag_cal = cal.apply(driving.require_imu().mag_b)  # the calibrated field, once

    heading: HeadingResult | None = None
    with stages.run("heading"):
        heading = _stage_heading(driving, cal, s, decl_rad,
                                 drive.latency_s if drive is not None and drive.has_gps
                                 else None)
    heading_errors = (heading_errors_vs_course(
        heading, drive.gps_vel if drive is not None else None, s.min_speed_mps)
        if heading is not None else {})
    ratio, mismatch = field_mismatch(circles, driving, cal, s.max_field_mismatch,
                                     driving_mag_cal_b_t=mag_cal)

    ahrs: dict[str, AhrsHeading] = {}
    if s.run_ahrs:
        with stages.run("ahrs"):
            ahrs = _stage_ahrs(driving, mag_cal, heading)
    else:
        stages.skip("ahrs", "not asked for")
    del mag_cal

    velocity: VelocityResult | None = None
    dynamics0: DynamicsResult | None = None
    vchoice: VelocityChoice | None = None
    v_heldout = float("nan")
    with stages.run("velocity"):
        velocity, dynamics0, vchoice, v_heldout = _stage_velocity(s, drive)
    if velocity is not None:
        warns.extend(f"velocity: {w}" for w in velocity.warnings)

    dynamics: DynamicsResult | None = None
    with stages.run("dynamics"):
        dynamics = _stage_dynamics(velocity, dynamics0)

    deadreckon: DeadReckoningResult | None = None
    track: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    dr_key, dr_note = s.deadreckon_heading, ""
    if dr_key == "auto":  # a heading worse than another is not the one dead-reckoned
        dr_key, dr_note = choose_heading(heading)
    with stages.run("deadreckon"):
        deadreckon, track = _stage_deadreckon(drive, heading, velocity, dynamics,
                                              replace(s, deadreckon_heading=dr_key))

    budget: NavigationBudget | None = None
    budget_measured: NavigationBudget | None = None
    with stages.run("noise"):
        budget, budget_measured = _stage_noise(
            velocity, drive.gps_vel if drive is not None else None, s.allan)

    if truth is None:
        stages.skip("truth", "real data: no truth")
    else:
        with stages.run("truth"):
            pass  # compared with the outputs by the report (imunav.report.metrics)

    quality = assess(
        calibration=cal, field_mismatch=mismatch, heading=heading,
        heading_key=dr_key, heading_choice_note=dr_note, velocity=velocity,
        velocity_heldout_rms_mps=v_heldout,
        velocity_choice_note=vchoice.note if vchoice is not None else "",
        velocity_choice_plausible=vchoice.plausible if vchoice is not None else True,
        mean_speed_mps=_mean_speed(drive), dynamics=dynamics, deadreckon=deadreckon)
    has_gps = drive is not None and drive.has_gps
    a = Analysis(
        circles=circles, driving=driving, settings=s, stages=stages.in_order(),
        calibration=cal, declination_rad=float(decl_rad), declination_source=decl_src,
        gps_vel=drive.gps_vel if drive is not None else None,
        heading=heading, ahrs=ahrs, velocity=velocity, dynamics=dynamics,
        deadreckon=deadreckon, trajectory=track, budget=budget,
        budget_measured=budget_measured, truth=truth, circles_turn_deg=float(turn_c),
        warnings=tuple(dict.fromkeys(([mismatch] if mismatch else []) + warns)),
        gps_latency=drive.latency if drive is not None else None,
        gps_latency_s=drive.latency_s if drive is not None else 0.0,
        gps_latency_source=drive.latency_source if has_gps else "no GPS",
        deadreckon_heading=dr_key if track is not None else "",
        field_mismatch=mismatch, field_radius_ratio=float(ratio),
        quality=quality, velocity_choice=vchoice, velocity_heldout_rms_mps=float(v_heldout),
        mean_speed_mps=_mean_speed(drive), heading_errors=heading_errors,
        fusion=fusion, fusion_outages=fusion_out, fusion_summary=fusion_sum,
        seconds=time.perf_counter() - t_start,
    )
    if fusion_job is None:
        return a
    if meanwhile is not None:  # the fusion still runs on the other core
        meanwhile(a)
    with stages.run("fusion"):
        fusion, fusion_out, fusion_sum = _fusion_result(fusion_job, driving, s, drive, cal,
                                                        decl_rad)
    return replace(a, stages=stages.in_order(), fusion=fusion, fusion_outages=fusion_out,
                   fusion_summary=fusion_sum, seconds=time.perf_counter() - t_start)


# --------------------------------------------------------------------------- outputs


@dataclass(frozen=True)
class OutputFiles:
    """The files :func:`write_outputs` wrote."""

    out_dir: Path
    report_html: Path | None
    """None when the report was not asked for."""
    metrics_json: Path
    calibration_json: Path | None
    csv: tuple[Path, ...]
    figures: tuple[Path, ...]
    seconds: float
    """Wall time of writing (figures and report included), s."""


def _write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray],
               formats: Sequence[str]) -> Path:
    """A CSV of equally long columns, each written with its ``%.Nf`` format (the bytes
    Python's ``%`` gives); NaN is written as an empty cell.

    Whole-array formatting (:func:`imunav._fixedtext.fixed_table`): the IMU-rate tables of
    a one-hour drive hold about two million numbers.
    """
    from ._fixedtext import fixed_table

    decimals = []
    for f in formats:
        m = re.fullmatch(r"%\.(\d+)f", f)
        if m is None:
            raise ValueError(f"CSV column format {f!r}: only '%.Nf' formats are written")
        decimals.append(int(m.group(1)))
    body = fixed_table(columns, decimals, nan="") if columns else b""
    try:
        path.write_bytes((",".join(header) + "\n").encode("utf-8") + body)
    except OSError as err:
        raise ImunavError(f"{path}: cannot write ({err.strerror})") from err
    return path


_OUTPUT_NAMES = ("report.html", "metrics.json", "calibration.json", "heading.csv",
                 "velocity.csv", "gps.csv", "trajectory.csv")
"""The files :func:`write_outputs` owns in its output folder."""


def _yaw_deg(a: Any) -> np.ndarray:
    """Radians -> degrees for a CSV column (%.3f): rounded, then wrapped to (-180, 180]."""
    from .report.series import angle_deg_for_csv

    return angle_deg_for_csv(np.degrees(np.asarray(a, float)), 3)


@dataclass(frozen=True, eq=False)
class StartedOutputs:
    """The outputs :func:`start_outputs` wrote and handed out before the fusion was known;
    :func:`write_outputs` (``started=``) writes the rest."""

    analysis: Analysis
    """The analysis they were started from (without the fusion)."""
    out_dir: Path
    report: bool
    """Whether the report (and its figures) is being made."""
    calibration_json: Path | None
    csv: tuple[Path, ...]
    figures: Call | None
    """The renderer's :func:`imunav.report.renderer.draw_figures` call (every figure but
    the fusion's), None without the report."""
    seconds: float
    """Wall time of starting them, s."""


def _clear_outputs(out: Path) -> None:
    """The folder made, and the outputs of an earlier run into it removed: a figure whose
    stage is now missing, gps.csv of a run that had GPS, must not linger next to the new
    ones (exactly those names, nothing else)."""
    from .report.keys import FIGURE_KEYS

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ImunavError(f"{out}: cannot create the output folder ({err.strerror})") from err
    for name in (*_OUTPUT_NAMES, *(f"figures/{k}.png" for k in FIGURE_KEYS)):
        stale = out / name
        if stale.is_file():
            stale.unlink()


def _write_tables(a: Analysis, out: Path) -> tuple[Path | None, list[Path]]:
    """calibration.json and the CSV time series (none of them reads the fusion)."""
    t0 = a.t0
    csvs: list[Path] = []
    cal_path = None
    if a.calibration is not None:
        cal_path = out / "calibration.json"
        a.calibration.save(cal_path)
    # heading.csv: magnetic heading, wrapped to (-180, 180]
    from .report.series import heading_columns, trajectory_columns

    cols = heading_columns(a)
    if cols is not None:
        stamp, series = cols
        names = ["yaw_mag_raw_deg", "yaw_mag_deg", "yaw_gyro_deg", "yaw_cf_deg", "yaw_imu_deg"]
        extra = [k for k in series if k not in names]
        names += extra
        data = [series.get(k, np.full(stamp.shape, np.nan)) for k in names]
        csvs.append(_write_csv(out / "heading.csv", ["t", "stamp", *names],
                               [stamp - t0, stamp, *[_yaw_deg(d) for d in data]],
                               ["%.4f", "%.6f"] + ["%.3f"] * len(names)))
    if a.velocity is not None:
        v = a.velocity
        csvs.append(_write_csv(out / "velocity.csv", ["t", "stamp", "v_imu_raw_mps", "v_imu_mps"],
                               [v.stamp_s - t0, v.stamp_s, v.v_raw_mps, v.v_mps],
                               ["%.4f", "%.6f", "%.4f", "%.4f"]))
    g = a.driving.gps
    if g is not None and len(g):
        gv = a.gps_vel
        speed = gv.speed_mps if gv is not None else np.full(len(g), np.nan)
        course_rad = gv.course_rad if gv is not None else np.full(len(g), np.nan)
        csvs.append(_write_csv(out / "gps.csv", ["t", "stamp", "e_m", "n_m", "v_gps_mps",
                                                 "course_deg"],
                               [g.stamp_s - t0, g.stamp_s, g.utm_e_m, g.utm_n_m, speed,
                                _yaw_deg(course_rad)],
                               ["%.4f", "%.6f", "%.3f", "%.3f", "%.4f", "%.3f"]))
    tr = trajectory_columns(a)
    if tr is not None:
        st, e, n = tr
        csvs.append(_write_csv(out / "trajectory.csv", ["t", "stamp", "e_m", "n_m"],
                               [st - t0, st, e, n], ["%.4f", "%.6f", "%.3f", "%.3f"]))
    return cal_path, csvs


def _note(progress: Progress | None, label: str) -> None:
    if progress is not None:
        progress(label, 0, 0)


def start_outputs(analysis: Analysis, out_dir: str | Path, *, report: bool = True,
                  progress: Progress | None = None,
                  renderer: Helper | None = None) -> StartedOutputs:
    """What :func:`write_outputs` writes that does not read the fusion, done while the
    fusion still runs (``analysis``: the one :func:`analyze` hands to ``meanwhile``): the
    folder cleared of an earlier run's outputs, ``calibration.json`` and the CSVs written,
    and every figure but the fusion's handed to ``renderer`` (drawn there meanwhile, or
    here when :func:`write_outputs` needs them, without one)."""
    from .report.metrics import collect_metrics

    t_start = time.perf_counter()
    out = Path(out_dir)
    _clear_outputs(out)
    call = None
    if report:
        from .report.renderer import draw_figures

        _note(progress, "drawing the figures")
        call = (renderer or Helper()).submit(draw_figures, analysis, collect_metrics(analysis))
    _note(progress, "writing calibration.json and the CSV time series")
    cal_path, csvs = _write_tables(analysis, out)
    return StartedOutputs(analysis=analysis, out_dir=out, report=report,
                          calibration_json=cal_path, csv=tuple(csvs), figures=call,
                          seconds=time.perf_counter() - t_start)


def write_outputs(analysis: Analysis, out_dir: str | Path, *, figures: bool = True,
                  report: bool = True, progress: Progress | None = None,
                  renderer: Helper | None = None,
                  started: StartedOutputs | None = None) -> OutputFiles:
    """Write ``report.html``, ``metrics.json``, ``calibration.json``, the CSVs and
    ``figures/*.png`` into ``out_dir`` (created). ``figures=False`` skips the PNG files
    (the report still embeds them); ``report=False`` skips the report and the figures
    (metrics, calibration and CSVs only: the fast path for batch runs). ``renderer``
    (:func:`imunav.report.renderer.start_renderer`, started before the analysis) draws
    the report while the CSVs are written; without one it is drawn here. ``started``:
    what :func:`start_outputs` did already for this analysis before its fusion (the same
    folder; its ``report`` then decides): only the rest is done."""
    from .report.html import build_html, with_figures
    from .report.metrics import collect_metrics, to_json_text
    from .report.renderer import draw_report

    t_start = time.perf_counter()
    out = Path(out_dir)
    a = analysis
    early = None
    if started is not None:
        b = started.analysis
        if (started.out_dir != out or b.driving is not a.driving or b.heading is not a.heading
                or b.velocity is not a.velocity or b.deadreckon is not a.deadreckon):
            raise ValueError("write_outputs: `started` was made for another analysis or folder")
        report, early = started.report, started.figures
        cal_path, csvs = started.calibration_json, list(started.csv)
    else:
        _clear_outputs(out)
    metrics = collect_metrics(a)
    if report:  # the figures are drawn (by the renderer, meanwhile) from the metrics
        from .report.keys import FIGURE_KEYS, FUSION_FIGURES

        _note(progress, "drawing the figures")
        # the figures start_outputs handed over are left out: the renderer draws the rest
        # once it has drawn those, without waiting for them to come here and go back
        later = () if early is None else tuple(k for k in FIGURE_KEYS
                                               if k not in FUSION_FIGURES)
        call = (renderer or Helper()).submit(draw_report, a, metrics, None, later)
    if started is None:
        _note(progress, "writing calibration.json and the CSV time series")
        cal_path, csvs = _write_tables(a, out)
    (out / "metrics.json").write_text(to_json_text(metrics), encoding="utf-8")
    report_path = out / "report.html"
    fig_paths: list[Path] = []
    seconds = time.perf_counter() - t_start + (started.seconds if started is not None else 0.0)
    if not report:
        return OutputFiles(out_dir=out, report_html=None, metrics_json=out / "metrics.json",
                           calibration_json=cal_path, csv=tuple(csvs), figures=(),
                           seconds=seconds)
    _note(progress, "waiting for the figures")
    if early is not None:
        blocks = early.result()
        doc, rest = call.result()
        doc = with_figures(doc, blocks)
        pngs = {f.key: f.png for sec in doc.sections for f in sec.figures if f.png is not None}
        pngs.update(rest)
    else:
        doc, pngs = call.result()
    _note(progress, "writing report.html and figures/")
    if figures:
        fdir = out / "figures"
        fdir.mkdir(exist_ok=True)
        for key, png in pngs.items():
            p = fdir / f"{key}.png"
            p.write_bytes(png)
            fig_paths.append(p)
    report_path.write_text(build_html(doc), encoding="utf-8")
    return OutputFiles(out_dir=out, report_html=report_path, metrics_json=out / "metrics.json",
                       calibration_json=cal_path, csv=tuple(csvs), figures=tuple(fig_paths),
                       seconds=time.perf_counter() - t_start
                       + (started.seconds if started is not None else 0.0))


# --------------------------------------------------------------------------- demo


def truth_from_sim(circles_run: sim.SimRun, driving_run: sim.SimRun) -> Truth:
    """The :class:`Truth` of two :class:`imunav.sim.SimRun` (circles, driving)."""
    ct = circles_run.truth
    d = driving_run.truth
    s_mat = np.asarray(ct.soft_iron, float)
    h = np.asarray(ct.hard_iron_t, float)
    mz = float(np.mean(np.asarray(ct.mag_true_b, float)[:, 2]))
    return Truth(
        hard_iron_t=h,
        hard_iron_2d_t=h[:2] + s_mat[:2, 2] * mz,
        soft_iron_distortion=s_mat,
        stamp_s=np.asarray(d.stamp_s, float),
        yaw_mag_rad=np.asarray(d.yaw_mag_rad, float),
        yaw_rad=np.asarray(d.yaw_rad, float),
        pos_e_m=np.asarray(d.pos_e_m, float),
        pos_n_m=np.asarray(d.pos_n_m, float),
        speed_mps=np.asarray(d.speed_mps, float),
        lever_arm_x_m=float(d.lever_arm_x_m),
        declination_rad=float(d.declination_rad),
        mount_yaw_rad=float(d.mount_yaw_rad),
    )


def run_demo(out_dir: str | Path, *, seed: int = 0, rate_hz: float = 40.0,
             driving_duration_s: float | None = None, settings: AnalyzeSettings | None = None,
             figures: bool = True, report: bool = True, progress: Progress | None = None,
             renderer: Helper | None = None) -> tuple[Analysis, OutputFiles]:
    """Simulate a circles run and a driving run, analyse them with their truth, and write
    everything into ``out_dir`` (``renderer``: as :func:`write_outputs`)."""
    from . import sim

    kw: dict[str, Any] = {"seed": seed, "rate_hz": rate_hz}
    t_sim = time.perf_counter()
    circles = sim.simulate("circles", **kw)
    if driving_duration_s is not None:
        kw["duration_s"] = driving_duration_s
    driving = sim.simulate("driving", **{**kw, "seed": seed + 1})
    truth = truth_from_sim(circles, driving)
    t_sim = time.perf_counter() - t_sim
    started: list[StartedOutputs] = []  # while the fusion runs on the other core

    def meanwhile(part: Analysis) -> None:
        started.append(start_outputs(part, out_dir, report=report, progress=progress,
                                     renderer=renderer))

    a = analyze(circles.recording, driving.recording, settings, truth=truth, progress=progress,
                meanwhile=meanwhile)
    a = replace(a, import_seconds=t_sim)  # the demo's "import" is the simulation
    files = write_outputs(a, out_dir, figures=figures, report=report, progress=progress,
                          renderer=renderer, started=started[0] if started else None)
    return a, files


# --------------------------------------------------------------------------- summary


def summary_text(analysis: Analysis, files: OutputFiles | None = None, *,
                 wall_s: float | None = None) -> str:
    """The one-screen text summary printed at the end of ``imunav analyze``.

    ``wall_s``: the command's wall time so far (from the start of the command: importing,
    analysing and writing), s; the first line then names each measured part."""
    from .report.metrics import collect_metrics, summary_lines

    a = analysis
    lines = summary_lines(a, collect_metrics(a))
    if wall_s is not None:
        parts = []
        if math.isfinite(a.import_seconds):
            what = "simulation" if a.truth is not None else "import"
            parts.append(f"{what} {a.import_seconds:.1f} s")
        parts.append(f"analysis {a.seconds:.1f} s")
        if files is not None:
            parts.append(f"report and files {files.seconds:.1f} s")
        lines[0] = (f"imunav analyze: {len(a.stages)} stages; wall time {wall_s:.1f} s "
                    f"({', '.join(parts)})")
    if files is not None:
        if files.report_html is not None:
            lines.append(f"report: {files.report_html}")
        figs = f", {len(files.figures)} figures in {files.out_dir / 'figures'}" if files.figures else ""
        lines.append(f"metrics: {files.metrics_json} ({len(files.csv)} CSV files{figs})")
    return "\n".join(lines)


__doc__ += "\n" + "\n".join(f"* ``{k}``: {v}" for k, v in STAGES)
