"""Self-checks of every result against the data it came from: never a silent wrong answer.

Each check is a pure function of one stage's result (and the GPS it can be held against)
that returns a :class:`StageQuality`: ``ok``, ``doubtful`` or ``failed``, with one
:class:`QualityFlag` per finding, each saying what was measured, against which limit, and
why it matters. :func:`assess` runs them all on the values of an analysis and gives a
:class:`DriveQuality` with an overall status (the worst stage), which the analysis keeps;
``metrics.json["quality"]``, the printed summary and the report's banner show it.

What is checked (limits in :class:`QualityLimits`):

* velocity: the RMS of the forward velocity against the GPS speed, relative to the
  drive's moving mean speed (a diverged fit reads tens of m/s where the car drove 7 m/s);
  the score on GPS fixes held out of the fit when the method used GPS (in-sample scores
  are optimistic);
* heading: the best estimate (the one the dead reckoning and the report use) must beat
  the raw magnetometer against the GPS course, and the calibration must not make the
  magnetometer worse than raw;
* dead reckoning: the lab comparison rotates and scales the track onto GPS; a track that
  needs a large rotation or a scale far from 1 to fit is not a navigation solution;
* dynamics: the lab's w X' against y''_obs must correlate, and the lever arm fitted from
  it must be physically possible for a car;
* calibration: the corrected field must be a circle on the circles run, and the driving
  run must see the same field radius (a circles run from another car or place).

A stage that did not run is not judged here (its :class:`imunav.analyze.StageStatus`
says why). Everything is a plain function of values: no file, no terminal.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = [
    "Level",
    "LEVELS",
    "QualityFlag",
    "StageQuality",
    "DriveQuality",
    "QualityLimits",
    "worst",
    "check_velocity",
    "check_heading",
    "check_deadreckon",
    "check_dynamics",
    "speed_scale_flag",
    "check_calibration",
    "assess",
]

Level = Literal["ok", "doubtful", "failed"]
LEVELS: tuple[Level, ...] = ("ok", "doubtful", "failed")
"""The levels in increasing order of trouble."""


def worst(levels: Iterable[str]) -> Level:
    """The most severe of ``levels`` ('ok' for none)."""
    rank = max((LEVELS.index(lv) for lv in levels), default=0)
    return LEVELS[rank]


@dataclass(frozen=True)
class QualityFlag:
    """One finding of a self-check."""

    check: str
    """Short identifier of the check (e.g. ``velocity_vs_gps``)."""
    level: Level
    """'ok' (a note: the check passed, or an automatic choice it explains), 'doubtful'
    or 'failed'."""
    reason: str
    """One sentence: what was measured, against which limit, what it means."""
    value: float = float("nan")
    """The measured value, in the unit the check's name gives (NaN if none)."""
    limit: float = float("nan")
    """The limit it was held against (NaN if none)."""

    def to_json(self) -> dict:
        def f(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"check": self.check, "level": self.level, "reason": self.reason,
                "value": f(self.value), "limit": f(self.limit)}


@dataclass(frozen=True)
class StageQuality:
    """The self-checks of one stage."""

    stage: str
    """Stage key (as :data:`imunav.analyze.STAGES`)."""
    flags: tuple[QualityFlag, ...] = ()
    """Every finding, notes included."""

    @property
    def level(self) -> Level:
        """The worst level of the flags ('ok' without any)."""
        return worst(f.level for f in self.flags)

    @property
    def reason(self) -> str:
        """The reasons of the flags at the stage's level, joined ('' when ok)."""
        if self.level == "ok":
            return ""
        return "; ".join(f.reason for f in self.flags if f.level == self.level)

    def to_json(self) -> dict:
        return {"level": self.level, "reason": self.reason,
                "flags": [f.to_json() for f in self.flags]}


@dataclass(frozen=True)
class DriveQuality:
    """The self-checks of a whole analysis."""

    stages: tuple[StageQuality, ...] = ()

    @property
    def status(self) -> Level:
        """Overall status: the worst stage."""
        return worst(s.level for s in self.stages)

    def stage(self, key: str) -> StageQuality:
        for s in self.stages:
            if s.stage == key:
                return s
        return StageQuality(key)

    def problems(self) -> list[tuple[str, Level, str]]:
        """(stage, level, reason) of every stage that is not ok, worst first."""
        bad = [(s.stage, s.level, s.reason) for s in self.stages if s.level != "ok"]
        return sorted(bad, key=lambda x: -LEVELS.index(x[1]))

    def banner_lines(self) -> list[str]:
        """One line per stage that is not ok, worst first (the report's banner and the
        printed summary): ``QUALITY FAILED: velocity: <reason>``."""
        return [f"QUALITY {level.upper()}: {stage}: {reason}"
                for stage, level, reason in self.problems()]

    def to_json(self) -> dict:
        """``metrics.json["quality"]``: ``status`` and one entry per checked stage."""
        return {"status": self.status,
                "stages": {s.stage: s.to_json() for s in self.stages}}


@dataclass(frozen=True)
class QualityLimits:
    """Where a result stops being plausible. Relative limits are fractions of the drive's
    moving mean GPS speed (so a slow parking-lot run and a highway run are judged alike),
    with an absolute floor for slow drives."""

    velocity_doubtful_rel: float = 0.2
    """Velocity RMS against GPS above this fraction of the moving mean speed (and above
    ``velocity_doubtful_mps``): doubtful. The Ruggles drive: 0.38-0.8 m/s at 6.8 m/s."""
    velocity_doubtful_mps: float = 1.0
    """Absolute floor of the doubtful limit, m/s."""
    velocity_failed_rel: float = 0.5
    """... above this fraction (and ``velocity_failed_mps``): failed (the motivating
    diverged fit read 32.6 m/s)."""
    velocity_failed_mps: float = 2.5
    """Absolute floor of the failed limit, m/s."""
    dr_rotation_doubtful_deg: float = 20.0
    """Lab comparison rotation beyond this: doubtful, degrees (the Ruggles drive: 5.4)."""
    dr_rotation_failed_deg: float = 45.0
    """... beyond this: failed, degrees."""
    dr_scale_doubtful: float = 0.2
    """Lab comparison scale (GPS path length / dead-reckoned) off 1 by more than this
    (either way, as a ratio): doubtful (the Ruggles drive: 0.998)."""
    dr_scale_failed: float = 0.5
    """... by more than this: failed (0.14 is 7x off)."""
    dynamics_min_correlation: float = 0.5
    """corr(w X', y''_obs) below this: doubtful (the Ruggles drive: 0.90)."""
    speed_scale_doubtful: float = 0.35
    """RMS of w X' (yaw rate times the velocity) over RMS of the measured lateral
    acceleration off 1 by more than this (as a ratio, either way): doubtful. In a turn the
    lateral acceleration is w v, so the ratio is the velocity's scale seen by the IMU
    alone (the Ruggles drive: 0.98; the simulated one: 0.85-0.9, its lever arm)."""
    speed_scale_failed: float = 1.0
    """... by more than this (half or double): failed."""
    max_lever_arm_m: float = 5.0
    """|x_c| beyond this (a car is ~4.5 m long): doubtful."""
    calibration_max_radius_rel_std: float = 0.15
    """Relative std of the corrected field radius on the circles above this: doubtful
    (the Ruggles circles: 0.06)."""
    heading_worse_margin_deg: float = 0.5
    """The best heading counts as worse than the raw magnetometer when its RMS against
    the GPS course exceeds the raw one's by more than this, degrees."""


def _limit(rel: float, floor: float, speed_mps: float) -> float:
    return max(floor, rel * speed_mps) if math.isfinite(speed_mps) else floor


def _fmt(x: float, spec: str = ".2f") -> str:
    return format(x, spec) if math.isfinite(x) else "n/a"


def check_velocity(velocity: Any, mean_speed_mps: float, *, heldout_rms_mps: float = float("nan"),
                   choice_note: str = "", choice_plausible: bool = True,
                   limits: QualityLimits | None = None) -> StageQuality:
    """The forward velocity against the GPS speed it came with.

    ``velocity`` is a :class:`imunav.velocity.VelocityResult`; ``mean_speed_mps`` the
    drive's moving mean GPS speed; ``heldout_rms_mps`` the RMS on GPS fixes held out of
    the fit (NaN when not computed); ``choice_note`` how the method was chosen (a note,
    'failed' when ``choice_plausible`` is False: no candidate passed)."""
    lim = limits or QualityLimits()
    flags: list[QualityFlag] = []
    if choice_note:
        flags.append(QualityFlag("velocity_choice", "ok" if choice_plausible else "failed",
                                 choice_note))
    rms = float(velocity.score.rms_mps)
    if velocity.score.n == 0 or not math.isfinite(rms):
        flags.append(QualityFlag("velocity_vs_gps", "ok",
                                 "no GPS speed to check the velocity against"))
        return StageQuality("velocity", tuple(flags))
    bad = _limit(lim.velocity_failed_rel, lim.velocity_failed_mps, mean_speed_mps)
    poor = _limit(lim.velocity_doubtful_rel, lim.velocity_doubtful_mps, mean_speed_mps)
    in_sample = velocity.method == "gps_ls"
    what = (f"{velocity.method} (pitch {velocity.pitch_source})"
            + (", fitted to this GPS, in-sample" if in_sample else ""))
    for check, x, label in (("velocity_vs_gps", rms, "RMS against the GPS speed"),
                            ("velocity_heldout_vs_gps", float(heldout_rms_mps),
                             "RMS on GPS fixes held out of the fit")):
        if not math.isfinite(x):
            continue
        if x > bad:
            level: Level = "failed"
            tail = (f"above {bad:.1f} m/s ({100 * lim.velocity_failed_rel:.0f}% of the "
                    f"{_fmt(mean_speed_mps, '.1f')} m/s moving mean speed): the velocity "
                    "diverged and every number built on it (dead reckoning, lever arm) is "
                    "wrong; try another --velocity-method / --pitch")
        elif x > poor:
            level = "doubtful"
            tail = (f"above {poor:.1f} m/s ({100 * lim.velocity_doubtful_rel:.0f}% of the "
                    f"moving mean speed)")
        else:
            level, tail = "ok", f"within {poor:.1f} m/s"
        flags.append(QualityFlag(check, level, f"forward velocity {what}: {label} "
                                 f"{x:.2f} m/s, {tail}", x, bad if level == "failed" else poor))
    return StageQuality("velocity", tuple(flags))


def check_heading(heading: Any, best_key: str, *, choice_note: str = "",
                  limits: QualityLimits | None = None) -> StageQuality:
    """The heading estimates against the GPS course and the raw magnetometer.

    ``heading`` is a :class:`imunav.heading.HeadingResult`; ``best_key`` the estimate the
    analysis uses downstream (e.g. 'acf'); ``choice_note`` how it was chosen (a note)."""
    lim = limits or QualityLimits()
    sc = getattr(heading, "scores", {}) or {}
    flags: list[QualityFlag] = []
    if choice_note:
        flags.append(QualityFlag("heading_choice", "ok", choice_note))
    raw = sc.get("mag_raw")
    best = sc.get(best_key)
    cal = sc.get("mag")
    if raw is None or best is None or not math.isfinite(raw.rms_deg):
        flags.append(QualityFlag("heading_vs_raw", "ok", "no GPS course to score the heading"))
        return StageQuality("heading", tuple(flags))
    margin = lim.heading_worse_margin_deg
    if best.rms_deg > raw.rms_deg + margin:
        flags.append(QualityFlag(
            "heading_vs_raw", "failed",
            f"the heading used ({best_key}) is {best.rms_deg:.1f} deg RMS off the GPS course, "
            f"worse than the raw magnetometer ({raw.rms_deg:.1f} deg): the calibration or "
            "the fusion made it worse", best.rms_deg, raw.rms_deg))
    else:
        flags.append(QualityFlag(
            "heading_vs_raw", "ok",
            f"the heading used ({best_key}) is {best.rms_deg:.1f} deg RMS off the GPS course "
            f"against {raw.rms_deg:.1f} deg for the raw magnetometer", best.rms_deg,
            raw.rms_deg))
    if cal is not None and cal.rms_deg > raw.rms_deg + margin:
        flags.append(QualityFlag(
            "calibration_vs_raw", "doubtful",
            f"the calibrated magnetometer ({cal.rms_deg:.1f} deg RMS off the GPS course) is "
            f"worse than the raw one ({raw.rms_deg:.1f} deg): the circles' calibration does "
            "not fit this drive", cal.rms_deg, raw.rms_deg))
    return StageQuality("heading", tuple(flags))


def _ratio_off(scale: float) -> float:
    """How far a ratio is from 1, symmetrically (0.5 and 2 are both 1.0 off)."""
    return max(scale, 1.0 / scale) - 1.0 if scale > 0 else float("inf")


def check_deadreckon(comparison: Any, *, limits: QualityLimits | None = None
                     ) -> StageQuality:
    """The lab comparison's alignment: rotation and scale needed to fit the GPS track.

    ``comparison`` is a :class:`imunav.deadreckon.GpsComparison` (``rotation_rad``,
    ``scale``)."""
    lim = limits or QualityLimits()
    flags: list[QualityFlag] = []
    rot = abs(math.degrees(float(getattr(comparison, "rotation_rad", float("nan")))))
    scale = float(getattr(comparison, "scale", float("nan")))
    if math.isfinite(rot):
        level: Level = ("failed" if rot > lim.dr_rotation_failed_deg else
                        "doubtful" if rot > lim.dr_rotation_doubtful_deg else "ok")
        flags.append(QualityFlag(
            "deadreckon_rotation", level,
            f"the dead-reckoned track had to be rotated by {rot:.1f} deg to fit the first "
            f"straight GPS segment"
            + ("" if level == "ok" else
               f" (more than {lim.dr_rotation_doubtful_deg if level == 'doubtful' else lim.dr_rotation_failed_deg:.0f}"
               " deg): its heading or velocity is wrong"),
            rot, lim.dr_rotation_failed_deg if level == "failed" else lim.dr_rotation_doubtful_deg))
    if math.isfinite(scale):
        off = _ratio_off(scale)
        level = ("failed" if off > lim.dr_scale_failed else
                 "doubtful" if off > lim.dr_scale_doubtful else "ok")
        flags.append(QualityFlag(
            "deadreckon_scale", level,
            f"GPS path length / dead-reckoned path length {scale:.3f}"
            + ("" if level == "ok" else ": the integrated velocity is far off the distance "
               "driven"), scale, lim.dr_scale_failed if level == "failed" else lim.dr_scale_doubtful))
    return StageQuality("deadreckon", tuple(flags))


def speed_scale_flag(dynamics: Any, *, limits: QualityLimits | None = None
                     ) -> QualityFlag | None:
    """The velocity's scale seen by the IMU alone: RMS(w X') / RMS(y''_obs) over the
    samples the dynamics check used (a :class:`imunav.velocity.DynamicsResult`); None when
    it used too few. A velocity that matches a GPS whose speed is wrong (or a wrong
    forward axis) is caught here, where the GPS comparison cannot see it."""
    lim = limits or QualityLimits()
    used = np.asarray(getattr(dynamics, "used", np.zeros(0, bool)), bool)
    if used.sum() < 20:
        return None
    wx = np.asarray(dynamics.wx_mps2, float)[used]
    ay = np.asarray(dynamics.ay_obs_mps2, float)[used]
    den = float(np.sqrt(np.nanmean(ay * ay)))
    if not den > 0:
        return None
    ratio = float(np.sqrt(np.nanmean(wx * wx))) / den
    # The ratio measures the velocity's scale only where turning explains the lateral
    # acceleration: a drive that barely turns (a short or straight one) has a lateral
    # acceleration of vibration and noise, and any velocity gives a tiny ratio. The
    # correlation is scale-free, so a velocity off by a factor (a GPS speed in the wrong
    # unit) still correlates and is still caught.
    fin = np.isfinite(wx) & np.isfinite(ay)
    corr = (float(np.corrcoef(wx[fin], ay[fin])[0, 1])
            if fin.sum() >= 20 and np.std(wx[fin]) > 0 and np.std(ay[fin]) > 0 else float("nan"))
    if not corr >= lim.dynamics_min_correlation:
        return QualityFlag(
            "speed_scale", "ok",
            f"not telling: yaw rate x velocity is {ratio:.2f} times the measured lateral "
            f"acceleration, but the two correlate only {_fmt(corr)} (turning does not explain "
            "the lateral acceleration here)", ratio, lim.speed_scale_doubtful)
    off = _ratio_off(ratio)
    level: Level = ("failed" if off > lim.speed_scale_failed else
                    "doubtful" if off > lim.speed_scale_doubtful else "ok")
    return QualityFlag(
        "speed_scale", level,
        f"yaw rate x velocity is {ratio:.2f} times the measured lateral acceleration"
        + ("" if level == "ok" else ": the velocity's scale is wrong (a GPS speed in the "
           "wrong unit, or the IMU's forward axis)"),
        ratio, lim.speed_scale_failed if level == "failed" else lim.speed_scale_doubtful)


def check_dynamics(dynamics: Any, *, limits: QualityLimits | None = None) -> StageQuality:
    """The lab's dynamics check: correlation, the velocity's scale it implies
    (:func:`speed_scale_flag`) and a physically possible lever arm."""
    lim = limits or QualityLimits()
    flags: list[QualityFlag] = []
    scale = speed_scale_flag(dynamics, limits=lim)
    if scale is not None:
        flags.append(scale)
    corr = float(getattr(dynamics, "correlation", float("nan")))
    x_c = float(getattr(dynamics, "x_c_m", float("nan")))
    if math.isfinite(corr):
        ok = corr >= lim.dynamics_min_correlation
        flags.append(QualityFlag(
            "dynamics_correlation", "ok" if ok else "doubtful",
            f"corr(w X', y''_obs) {corr:.3f}" + ("" if ok else
            f" (below {lim.dynamics_min_correlation:g}): the velocity or the yaw rate does "
            "not explain the lateral acceleration"), corr, lim.dynamics_min_correlation))
    if math.isfinite(x_c) and abs(x_c) > lim.max_lever_arm_m:
        flags.append(QualityFlag(
            "dynamics_lever_arm", "doubtful",
            f"fitted lever arm x_c {x_c:+.2f} m is longer than a car "
            f"(|x_c| > {lim.max_lever_arm_m:g} m)", x_c, lim.max_lever_arm_m))
    return StageQuality("dynamics", tuple(flags))


def check_calibration(calibration: Any, field_mismatch: str = "", *,
                      limits: QualityLimits | None = None) -> StageQuality:
    """The magnetometer calibration: a circle on the circles run, the same field on the
    drive (``field_mismatch``: the analysis' banner text when it is not)."""
    lim = limits or QualityLimits()
    flags: list[QualityFlag] = []
    q = getattr(calibration, "quality", None)
    rel = float(getattr(q, "radius_rel_std", float("nan"))) if q is not None else float("nan")
    if math.isfinite(rel):
        ok = rel <= lim.calibration_max_radius_rel_std
        flags.append(QualityFlag(
            "calibration_radius", "ok" if ok else "doubtful",
            f"corrected field radius on the circles varies {100 * rel:.1f}%"
            + ("" if ok else f" (more than {100 * lim.calibration_max_radius_rel_std:.0f}%): "
               "the fit is not a circle; disturbances or too little coverage"),
            rel, lim.calibration_max_radius_rel_std))
    if field_mismatch:
        flags.append(QualityFlag("calibration_field_match", "failed", field_mismatch))
    return StageQuality("calibration", tuple(flags))


def assess(*, calibration: Any = None, field_mismatch: str = "", heading: Any = None,
           heading_key: str = "acf", heading_choice_note: str = "", velocity: Any = None,
           velocity_heldout_rms_mps: float = float("nan"), velocity_choice_note: str = "",
           velocity_choice_plausible: bool = True,
           mean_speed_mps: float = float("nan"), dynamics: Any = None,
           deadreckon: Any = None, extra: Iterable[StageQuality] = (),
           limits: QualityLimits | None = None) -> DriveQuality:
    """Every self-check on the results given (None: the stage is not judged).

    ``extra``: stage qualities computed elsewhere (e.g. an automatic choice's notes)."""
    lim = limits or QualityLimits()
    out: list[StageQuality] = []
    if calibration is not None:
        out.append(check_calibration(calibration, field_mismatch, limits=lim))
    if heading is not None:
        out.append(check_heading(heading, heading_key, choice_note=heading_choice_note,
                                 limits=lim))
    if velocity is not None:
        out.append(check_velocity(velocity, mean_speed_mps,
                                  heldout_rms_mps=velocity_heldout_rms_mps,
                                  choice_note=velocity_choice_note,
                                  choice_plausible=velocity_choice_plausible, limits=lim))
    if dynamics is not None:
        out.append(check_dynamics(dynamics, limits=lim))
    if deadreckon is not None:
        out.append(check_deadreckon(deadreckon, limits=lim))
    out.extend(extra)
    return DriveQuality(tuple(out))

