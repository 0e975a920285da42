"""The whole lab analysis: from a circles run and a driving run to every number and figure.

:func:`analyze` is the pure core: two :class:`~imunav.model.Recording` in, one
:class:`Analysis` out (nothing touches files). It calls each stage of the toolkit in turn:

1. checks of the two runs (an IMU with a magnetometer in each, plausible field magnitudes in
   the same unit, a circles run that actually goes round: otherwise a clear error that says
   what to do, e.g. swap ``--circles`` and ``--driving``);
2. the hard/soft-iron calibration on the circles (:mod:`imunav.calibration`);
3. the declination (WMM at the driving run's first fix, or ``declination_deg``);
4. the GPS velocity and true course (:mod:`imunav.gpsvel`);
5. the heading estimates on the driving run (:mod:`imunav.heading`) and, next to them,
   Madgwick and Mahony (:mod:`imunav.ahrs`) on the calibrated field;
6. the forward velocity and the lab's dynamics check (:mod:`imunav.velocity`);
7. dead reckoning and its comparison with GPS (:mod:`imunav.deadreckon`);
8. the VN-100 datasheet's navigation budget (:mod:`imunav.noise`).

A stage whose module is not installed, or that cannot run on this data (no GPS, a
stage error), is recorded in :attr:`Analysis.stages` with the reason; the report then says
so plainly instead of showing a figure. :func:`write_outputs` is the thin I/O edge that
writes ``report.html``, ``metrics.json``, ``calibration.json``, the CSV time series and
``figures/*.png``; :func:`run_demo` does all of it on simulated runs with known truth.

Time: ``t`` is seconds since the driving run's first IMU sample; ``stamp`` is UNIX seconds
on the clock the importer chose. Heading: every yaw here is **magnetic** (clockwise from
magnetic north) unless its name says ``true``; GPS course is clockwise from true north, so
comparisons add the declination to the magnetic estimates.
"""

from __future__ import annotations

import importlib
import math
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ._jit import compile_ahead
from .calibration import EARTH_FIELD_MAX_T, EARTH_FIELD_MIN_T, median_field_t
from .errors import CalibrationError, ImunavError, StreamNotFoundError
from .heading import heading_error_vs_course
from .model import ImuData, Recording
from .units import GAUSS_PER_TESLA
from .velocity import moving_mean_speed_mps

__all__ = [
    "AnalyzeSettings",
    "StageStatus",
    "Truth",
    "Analysis",
    "Progress",
    "AhrsHeading",
    "OutputFiles",
    "STAGES",
    "moving_mean_speed_mps",
    "imu_only_forward_acceleration",
    "deadreckon_heading_true",
    "field_mismatch",
    "load_runs",
    "check_runs",
    "analyze",
    "heading_error_vs_course",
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
    heading: Any = None
    """Settings of :func:`imunav.heading.estimate_headings` (None: its defaults)."""
    velocity: Any = None
    """:class:`imunav.velocity.VelocitySettings` (None: its defaults)."""
    deadreckon: Any = None
    """Settings of the dead reckoning (None: its defaults)."""
    run_ahrs: bool = True
    """Also run Madgwick and Mahony on the calibrated field and score them."""
    swap_check: bool = True
    """Refuse runs that look swapped (see :func:`check_runs`)."""
    gps_latency_s: float | None = None
    """How late the GPS stamps are on the IMU clock, s; None: estimated once
    (:func:`imunav.gpsvel.estimate_gps_latency`) and the same value used by the heading
    scores, the velocity and the dead reckoning."""
    deadreckon_heading: Literal["acf", "cf", "gyro", "mag"] = "acf"
    """Heading the dead reckoning uses (as ``imunav deadreckon --heading``)."""
    allan: Any = None
    """Measured IMU noise (:class:`imunav.noise.ImuNoise`, e.g. from ``imunav allan``'s
    JSON via :meth:`imunav.allan.AllanAnalysis.imu_noise`), shown next to the datasheet
    budget; None: the datasheet only."""
    allan_source: str = ""
    """Where the measured noise came from (file name), for the report."""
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
    """ok; missing (module not installed yet); skipped (no data for it, e.g. no GPS);
    failed (it raised: the message says why)."""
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
    calibration: Any = None
    """:class:`imunav.calibration.MagCalibration` fitted on the circles."""
    declination_rad: float = 0.0
    """Declination used (east positive), rad."""
    declination_source: str = ""
    """Where it came from (sentence)."""
    gps_vel: Any = None
    """:class:`imunav.gpsvel.GpsVelocity` of the driving run's GPS (None without GPS)."""
    heading: Any = None
    """The heading result (:mod:`imunav.heading`)."""
    ahrs: dict[str, Any] = field(default_factory=dict)
    """Filter name -> :class:`AhrsHeading` (the filter's heading) on the driving run."""
    velocity: Any = None
    """:class:`imunav.velocity.VelocityResult`."""
    dynamics: Any = None
    """:class:`imunav.velocity.DynamicsResult`."""
    deadreckon: Any = None
    """The dead-reckoning comparison (:mod:`imunav.deadreckon`)."""
    trajectory: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """The IMU dead-reckoned track: (stamps UNIX s, east m, north m), each (N,); UTM when
    compared with GPS (the lab-aligned track), metres from the start without GPS."""
    budget: Any = None
    """:class:`imunav.noise.NavigationBudget` from the VN-100 datasheet."""
    budget_measured: Any = None
    """:class:`imunav.noise.NavigationBudget` from the measured (Allan) noise, or None."""
    gps_latency: Any = None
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
              options: Any = None, *, circles_options: Any = None,
              driving_options: Any = None) -> tuple[Recording, Recording]:
    """Import the two runs with :func:`imunav.io.load` (one :class:`ImportOptions` for
    both, or one per run)."""
    try:
        io = importlib.import_module("imunav.io")
        load = io.load
    except (ImportError, AttributeError) as err:  # pragma: no cover - io lands in parallel
        raise ImunavError(
            "imunav.io.load is not available in this installation; "
            "reinstall imunav (pip install -e .)"
        ) from err
    if options is None:
        options = io.ImportOptions()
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


def _module(name: str):
    """The imunav module ``name``, or None when it is not installed (yet)."""
    try:
        return importlib.import_module(f"imunav.{name}")
    except ModuleNotFoundError as err:
        if err.name and err.name.startswith("imunav"):
            return None
        raise


class _Skip(Exception):
    """A stage that cannot run on this data (the message says why)."""


class _Missing(Exception):
    """A stage whose module (or function) is not available."""


def _need(mod_name: str, attr: str):
    mod = _module(mod_name)
    if mod is None or not hasattr(mod, attr):
        raise _Missing(f"imunav.{mod_name}.{attr} is not available in this version")
    return getattr(mod, attr)


def _stage_calibration(circles: Recording, settings: AnalyzeSettings, dname: str):
    fit = _need("calibration", "fit_calibration")
    cname = _source_name(circles, "the circles run")
    try:
        return fit(circles.require_imu(), model=settings.calibration_model,
                   min_coverage_deg=settings.min_coverage_deg, source=cname)
    except CalibrationError as err:
        raise CalibrationError(
            f"{err} (circles run: {cname}; driving run: {dname}; if you swapped them, "
            "swap --circles and --driving)"
        ) from err


def _stage_declination(circles: Recording, driving: Recording, settings: AnalyzeSettings
                       ) -> tuple[float, str]:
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
        mm = _need("magmodel", "earth_field")
        f = mm(float(g.lat_deg[i]), float(g.lon_deg[i]), float(g.stamp_s[i]))
        return f.declination_rad, (
            f"{math.degrees(f.declination_rad):+.2f} deg from {f.model} at the {which} run's "
            f"first fix ({g.lat_deg[i]:.4f}, {g.lon_deg[i]:.4f})")
    return 0.0, "0 deg: no GPS position to look it up and no --declination given"


def _stage_latency(driving: Recording, settings: AnalyzeSettings) -> tuple[Any, float, str]:
    """(GpsLatency or None, latency s, source sentence): the one GPS latency of the run."""
    if settings.gps_latency_s is not None:
        lat = float(settings.gps_latency_s)
        return None, lat, f"{lat:+.2f} s, given with --gps-lag"
    if not _has_gps(driving):
        return None, 0.0, "no GPS"
    est = _need("gpsvel", "estimate_gps_latency")(
        driving.require_imu(), driving.gps, min_speed_mps=settings.min_speed_mps)
    if not est.estimated:
        return est, 0.0, "0 s: not observable on this drive (" + "; ".join(est.notes) + ")"
    return est, float(est.latency_s), (
        f"{est.latency_s:+.2f} +/- {est.std_s:.2f} s estimated once from the GPS speed against "
        f"the forward acceleration and the GPS course against the gyro "
        f"(imunav.gpsvel.estimate_gps_latency)")


def _stage_heading(driving: Recording, calibration: Any, settings: AnalyzeSettings,
                   declination_rad: float, latency_s: float | None):
    est = _need("heading", "estimate_headings")
    hs = settings.heading
    if hs is None:
        hs = _need("heading", "HeadingSettings")()
    # one declination and one GPS latency for the whole analysis: this pipeline's
    hs = replace(hs, declination_deg=math.degrees(declination_rad),
                 min_speed_mps=settings.min_speed_mps)
    if latency_s is not None:
        hs = replace(hs, gps_latency_s=float(latency_s))
    return est(driving.require_imu(), driving.gps if _has_gps(driving) else None,
               calibration, hs)


def _stage_ahrs(driving: Recording, calibration: Any) -> dict[str, Any]:
    ahrs = _module("ahrs")
    if ahrs is None or not hasattr(ahrs, "madgwick"):
        raise _Missing("imunav.ahrs is not available in this version")
    imu = driving.require_imu()
    mag = calibration.apply(imu.mag_b) if calibration is not None else imu.mag_b
    out = {}
    for name in ("madgwick", "mahony"):
        fn = getattr(ahrs, name, None)
        if fn is not None:
            res = fn(imu.acc_b, imu.gyro_b, mag, imu.stamp_s)
            out[name] = AhrsHeading(method=res.method, yaw=res.yaw, used_mag=res.used_mag,
                                    counts=dict(res.counts))
    return out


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


def _stage_velocity(driving: Recording, settings: AnalyzeSettings, latency_s: float | None):
    """(VelocityResult, DynamicsResult): the velocity and the lever arm iterated together,
    as ``imunav velocity`` / ``imunav deadreckon`` do, with the pipeline's GPS latency."""
    fv = _need("velocity", "forward_velocity_with_lever_arm")
    vs = settings.velocity or _need("velocity", "VelocitySettings")()
    if latency_s is not None and _has_gps(driving):
        vs = replace(vs, gps_lag_s=float(latency_s))
    return fv(driving.require_imu(), driving.gps if _has_gps(driving) else None, vs)


def _has_gps(rec: Recording) -> bool:
    return rec.gps is not None and len(rec.gps) > 1


def _stage_dynamics(driving: Recording, velocity: Any, dynamics: Any = None):
    if velocity is None:
        raise _Skip("needs the forward velocity, which is not available")
    if dynamics is not None:  # already computed with the velocity (lever arm iterated)
        return dynamics
    return _need("velocity", "dynamics_check")(driving.require_imu(), velocity.v_mps)


def imu_only_forward_acceleration(imu: ImuData, lever_arm_m: float) -> np.ndarray:
    """(N,) forward acceleration, m/s^2, from the IMU alone: acc_x with the gravity leak of
    the unit's own pitch removed (zero pitch when the unit recorded none) and the
    centripetal term of the lever arm. Nothing in it is fitted to GPS, so the fair
    dead-reckoning test may use it (the velocity's own ``acc_forward_mps2`` may carry a
    GPS-aided pitch). The same input as ``imunav deadreckon``."""
    fa = _need("velocity", "forward_acceleration")
    pitch = (np.nan_to_num(np.asarray(imu.ypr[:, 1], float)) if imu.ypr is not None
             else np.zeros(len(imu)))
    lever = float(lever_arm_m) if np.isfinite(lever_arm_m) else 0.0
    return fa(imu, pitch, lever_arm_m=lever)


def deadreckon_heading_true(heading: Any, key: str) -> np.ndarray:
    """(N,) true heading, rad, of the estimate ``key`` (acf, cf, gyro, mag) of a
    :class:`imunav.heading.HeadingResult`, as ``imunav deadreckon --heading`` picks it."""
    if key == "acf":
        return np.asarray(heading.heading_true, float)
    attr = {"cf": "yaw_cf", "gyro": "yaw_gyro", "mag": "yaw_mag"}[key]
    return np.asarray(getattr(heading, attr), float) + float(heading.declination_rad)


def _stage_deadreckon(driving: Recording, heading: Any, velocity: Any, dynamics: Any,
                      settings: AnalyzeSettings, latency_s: float):
    """(comparison with GPS or None, (stamps, east, north) of the track or None)."""
    mod = _module("deadreckon")
    if mod is None or not hasattr(mod, "dead_reckon"):
        raise _Missing("imunav.deadreckon is not available in this version")
    if velocity is None:
        raise _Skip("needs the forward velocity, which is not available")
    if heading is None:
        raise _Skip("needs the heading estimates, which are not available")
    imu = driving.require_imu()
    t = np.asarray(heading.stamp_s, float)
    psi = deadreckon_heading_true(heading, settings.deadreckon_heading)
    lever = float("nan")
    if dynamics is not None and np.isfinite(dynamics.x_c_m):
        lever = float(dynamics.x_c_m)
    if not _has_gps(driving):
        e, n = mod.dead_reckon(t, np.asarray(velocity.v_mps, float), psi)
        return None, (t, e, n)
    cmp = mod.compare_with_gps(
        t, np.asarray(velocity.v_mps, float), psi, driving.gps,
        acc_forward_mps2=imu_only_forward_acceleration(imu, lever),
        # the fair test's zero-velocity updates: stops from the IMU alone (the velocity's
        # own mask is vetoed by the GPS speed)
        stationary=_need("stationary", "detect_stationary")(
            imu, settings=getattr(settings.velocity, "stationary", None)),
        yaw_rate_rps=np.asarray(imu.gyro_b[:, 2], float), lever_arm_m=lever,
        gps_lag_s=float(latency_s), settings=settings.deadreckon,
    )
    return cmp, (cmp.stamp_s, cmp.e_m, cmp.n_m)


def _stage_noise(driving: Recording, velocity: Any, gps_vel: Any,
                 measured: Any = None) -> tuple[Any, Any]:
    """(datasheet budget, measured budget or None) at the drive's moving mean speed."""
    mod = _module("noise")
    if mod is None or not hasattr(mod, "navigation_budget"):
        raise _Missing("imunav.noise is not available in this version")
    speed = float("nan")
    if gps_vel is not None:
        speed = moving_mean_speed_mps(gps_vel.speed_mps)
    if not np.isfinite(speed) and velocity is not None:
        speed = moving_mean_speed_mps(velocity.v_mps)
    if not np.isfinite(speed):
        speed = 10.0
    kw = {"speed_mps": speed,
          "horizons_s": np.unique(np.concatenate(
              [np.geomspace(0.5, 600.0, 90), [10.0, 30.0, 60.0, 600.0]])),
          "thresholds_m": (2.0, 10.0)}
    sheet = mod.navigation_budget(mod.datasheet_noise(), **kw)
    meas = mod.navigation_budget(measured, **kw) if measured is not None else None
    return sheet, meas


def _horizontal_radius_t(imu: ImuData, calibration: Any) -> float:
    """Median horizontal magnitude of the calibrated field, tesla (NaN without samples)."""
    m = np.asarray(calibration.apply(imu.mag_b), float)
    r = np.hypot(m[:, 0], m[:, 1])
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def field_mismatch(circles: Recording, driving: Recording, calibration: Any,
                   max_rel_diff: float = 0.30) -> tuple[float, str]:
    """(driving / circles ratio of the calibrated horizontal field radius, banner text or
    '').

    A calibration only corrects the car, mounting and place it was made in: the corrected
    horizontal field of the drive should have the radius of the circles'. When the two
    differ by more than ``max_rel_diff`` (symmetrically: the larger over the smaller, so
    a drive at 0.7x and one at 1.43x are equally far off) the circles run does not belong
    to this drive and every calibrated heading is untrustworthy. The same car on the same
    day gives 0.98 (Ruggles 2024), 1.00 (simulation); the 2025 ROS 2 circles against the
    2024 Ruggles drive 0.71 (1.41x).
    """
    rc = _horizontal_radius_t(circles.require_imu(), calibration)
    rd = _horizontal_radius_t(driving.require_imu(), calibration)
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
            progress: Progress | None = None) -> Analysis:
    """Run every stage on the two runs (see the module docstring).

    Raises :class:`ImunavError` subclasses for runs that cannot be analysed at all (no IMU,
    no magnetometer, implausible units, no full circle in the circles run, a calibration
    that cannot be fitted). Every later stage that cannot run is recorded in
    :attr:`Analysis.stages` and the analysis goes on.

    BLAS runs on one thread meanwhile (threadpoolctl): every BLAS call here is small (a
    few hundred unknowns) or a memory-bound dot product, and OpenBLAS's thread pool spins
    on a busy machine (1M samples: 2.2 CPU s with it, 1.9 without).
    """
    with _one_blas_thread(), compile_ahead(KERNEL_MODULES):
        return _analyze(circles, driving, settings, truth=truth, progress=progress)


KERNEL_MODULES = ("imunav.gpsvel", "imunav.heading", "imunav.filters", "imunav.ahrs",
                  "imunav.stationary", "imunav.velocity", "imunav.deadreckon")
"""The modules whose compiled kernels the analysis calls, in the order it first reaches them:
a first run (empty numba cache) compiles them on a second core from the last one back
(:func:`imunav._jit.compile_ahead`) while the stages compile from the first."""


def _one_blas_thread():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _analyze(circles: Recording, driving: Recording, settings: AnalyzeSettings | None,
             *, truth: Truth | None, progress: Progress | None) -> Analysis:
    s = settings or AnalyzeSettings()
    t_start = time.perf_counter()
    stages: list[StageStatus] = []
    results: dict[str, Any] = {}
    warns: list[str] = list(circles.warnings) + list(driving.warnings)
    dname = _source_name(driving, "the driving run")
    total = len(STAGES)
    labels = dict(STAGES)

    def run(key: str, fn: Callable[[], Any], *, fatal: bool = False) -> Any:
        idx = [k for k, _ in STAGES].index(key) + 1
        if progress is not None:
            progress(labels[key], idx, total)
        t0 = time.perf_counter()
        try:
            out = fn()
        except _Missing as err:
            stages.append(StageStatus(key, "missing", str(err), time.perf_counter() - t0))
            return None
        except _Skip as err:
            stages.append(StageStatus(key, "skipped", str(err), time.perf_counter() - t0))
            return None
        except StreamNotFoundError as err:
            if fatal:
                raise
            stages.append(StageStatus(key, "skipped", str(err), time.perf_counter() - t0))
            return None
        except (ImunavError, ValueError, np.linalg.LinAlgError) as err:
            if fatal:
                raise
            stages.append(StageStatus(key, "failed", f"{type(err).__name__}: {err}",
                                      time.perf_counter() - t0))
            return None
        except Exception as err:  # noqa: BLE001 - a bug in one stage must not lose the rest
            if fatal:
                raise
            where = traceback.extract_tb(err.__traceback__)[-1]
            stages.append(StageStatus(
                key, "failed", f"internal error {type(err).__name__}: {err} "
                f"(at {Path(where.filename).name}:{where.lineno}; please report it)",
                time.perf_counter() - t0))
            return None
        stages.append(StageStatus(key, "ok", "", time.perf_counter() - t0))
        return out

    check = run("checks", lambda: check_runs(circles, driving, swap_check=s.swap_check),
                fatal=True)
    warns.extend(check[0])
    turn_c = check[1]
    cal = run("calibration", lambda: _stage_calibration(circles, s, dname), fatal=True)
    decl = run("declination", lambda: _stage_declination(circles, driving, s))
    decl_rad, decl_src = decl if decl is not None else (0.0, "0 deg: the lookup failed")
    def gps_stage() -> Any:
        if not _has_gps(driving):
            raise _Skip("no GPS in the driving run")
        gv = _need("gpsvel", "gps_velocity")(driving.gps)
        # the GPS latency, once, for the heading scores, the velocity and dead reckoning
        try:
            results["latency"] = _stage_latency(driving, s)
        except _Missing:
            results["latency"] = None  # older gpsvel: the heading stage estimates it
        return gv

    gv = run("gps", gps_stage)
    lat_obj, lat_s, lat_src = results.get("latency") or (None, None, "")
    results["heading"] = run("heading",
                             lambda: _stage_heading(driving, cal, s, decl_rad, lat_s))
    h = results["heading"]
    if lat_s is None:  # fallback: the heading stage's estimate, passed on to the others
        lat_s = float(getattr(h, "gps_latency_s", 0.0)) if h is not None else 0.0
        lat_src = f"{lat_s:+.2f} s, estimated by the heading stage"
    ratio, mismatch = float("nan"), ""
    if cal is not None:
        ratio, mismatch = field_mismatch(circles, driving, cal, s.max_field_mismatch)
    if s.run_ahrs:
        results["ahrs"] = run("ahrs", lambda: _stage_ahrs(driving, cal)) or {}
    else:
        stages.append(StageStatus("ahrs", "skipped", "not asked for"))
        results["ahrs"] = {}
    vd = run("velocity", lambda: _stage_velocity(driving, s, lat_s))
    vel, dyn0 = vd if vd is not None else (None, None)
    if vel is not None:
        warns.extend(f"velocity: {w}" for w in getattr(vel, "warnings", ()))
    dyn = run("dynamics", lambda: _stage_dynamics(driving, vel, dyn0))
    dr = run("deadreckon",
             lambda: _stage_deadreckon(driving, results["heading"], vel, dyn, s, lat_s))
    dr_cmp, dr_traj = dr if dr is not None else (None, None)
    budgets = run("noise", lambda: _stage_noise(driving, vel, gv, s.allan))
    budget, budget_meas = budgets if budgets is not None else (None, None)
    if truth is None:
        stages.append(StageStatus("truth", "skipped", "real data: no truth"))
    else:
        run("truth", lambda: None)
    return Analysis(
        circles=circles, driving=driving, settings=s, stages=tuple(stages), calibration=cal,
        declination_rad=float(decl_rad), declination_source=decl_src, gps_vel=gv,
        heading=results["heading"], ahrs=results["ahrs"], velocity=vel, dynamics=dyn,
        deadreckon=dr_cmp, trajectory=dr_traj, budget=budget, budget_measured=budget_meas,
        truth=truth, circles_turn_deg=float(turn_c),
        warnings=tuple(dict.fromkeys(([mismatch] if mismatch else []) + warns)),
        gps_latency=lat_obj, gps_latency_s=float(lat_s),
        gps_latency_source=lat_src if _has_gps(driving) else "no GPS",
        deadreckon_heading=s.deadreckon_heading if dr is not None else "",
        field_mismatch=mismatch, field_radius_ratio=float(ratio),
        seconds=time.perf_counter() - t_start,
    )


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
    """A CSV of equally long columns; NaN is written as an empty cell.

    One ``%``-format over the whole table (C speed, no per-row Python work).
    """
    arr = np.column_stack([np.asarray(c, float) for c in columns]) if columns else np.empty((0, 0))
    line = ",".join(formats) + "\n"
    body = (line * arr.shape[0]) % tuple(arr.ravel()) if arr.size else ""
    body = body.replace("nan", "")  # Python spells NaN 'nan'; numbers never contain it
    try:
        path.write_text(",".join(header) + "\n" + body, encoding="utf-8")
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


def write_outputs(analysis: Analysis, out_dir: str | Path, *, figures: bool = True,
                  report: bool = True, progress: Progress | None = None) -> OutputFiles:
    """Write ``report.html``, ``metrics.json``, ``calibration.json``, the CSVs and
    ``figures/*.png`` into ``out_dir`` (created). ``figures=False`` skips the PNG files
    (the report still embeds them); ``report=False`` skips the report and the figures
    (metrics, calibration and CSVs only: the fast path for batch runs)."""
    from .report.document import build_report
    from .report.html import build_html
    from .report.metrics import collect_metrics, to_json_text
    from .report.series import heading_columns

    t_start = time.perf_counter()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ImunavError(f"{out}: cannot create the output folder ({err.strerror})") from err
    a = analysis
    t0 = a.t0
    csvs: list[Path] = []

    def note(label: str) -> None:
        if progress is not None:
            progress(label, 0, 0)

    # Outputs of an earlier run into the same folder that this run will not write (a
    # figure whose stage is now missing, gps.csv of a run that had GPS) must not linger
    # next to the new ones: remove exactly those names, nothing else.
    from .report.document import FIGURE_KEYS

    for name in (*_OUTPUT_NAMES, *(f"figures/{k}.png" for k in FIGURE_KEYS)):
        stale = out / name
        if stale.is_file():
            stale.unlink()
    note("writing calibration.json and the CSV time series")
    cal_path = None
    if a.calibration is not None:
        cal_path = out / "calibration.json"
        a.calibration.save(cal_path)
    # heading.csv: magnetic heading, wrapped to (-180, 180]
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
    from .report.series import trajectory_columns

    tr = trajectory_columns(a)
    if tr is not None:
        st, e, n = tr
        csvs.append(_write_csv(out / "trajectory.csv", ["t", "stamp", "e_m", "n_m"],
                               [st - t0, st, e, n], ["%.4f", "%.6f", "%.3f", "%.3f"]))
    metrics = collect_metrics(a)
    (out / "metrics.json").write_text(to_json_text(metrics), encoding="utf-8")
    report_path = out / "report.html"
    fig_paths: list[Path] = []
    if not report:
        return OutputFiles(out_dir=out, report_html=None, metrics_json=out / "metrics.json",
                           calibration_json=cal_path, csv=tuple(csvs), figures=(),
                           seconds=time.perf_counter() - t_start)
    note("drawing the figures")
    doc, pngs = build_report(a, metrics)
    note("writing report.html and figures/")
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
                       seconds=time.perf_counter() - t_start)


# --------------------------------------------------------------------------- demo


def truth_from_sim(circles_run: Any, driving_run: Any) -> Truth:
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
             figures: bool = True, report: bool = True, progress: Progress | None = None
             ) -> tuple[Analysis, OutputFiles]:
    """Simulate a circles run and a driving run, analyse them with their truth, and write
    everything into ``out_dir``."""
    sim = _module("sim")
    if sim is None or not hasattr(sim, "simulate"):
        raise ImunavError("imunav.sim.simulate is not available in this version; "
                          "the demo needs the simulator")
    kw: dict[str, Any] = {"seed": seed, "rate_hz": rate_hz}
    t_sim = time.perf_counter()
    circles = sim.simulate("circles", **kw)
    if driving_duration_s is not None:
        kw["duration_s"] = driving_duration_s
    driving = sim.simulate("driving", **{**kw, "seed": seed + 1})
    truth = truth_from_sim(circles, driving)
    t_sim = time.perf_counter() - t_sim
    a = analyze(circles.recording, driving.recording, settings, truth=truth, progress=progress)
    a = replace(a, import_seconds=t_sim)  # the demo's "import" is the simulation
    files = write_outputs(a, out_dir, figures=figures, report=report, progress=progress)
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
