"""IMU noise model, the VN-100 datasheet values, and what they mean for navigation without GPS.

The noise terms are the IEEE Std 952 / 1293 ones, in SI, per axis:

* ``N`` random walk (white rate / white acceleration noise): gyro rad/s/sqrt(Hz)
  (= rad/sqrt(s), "angle random walk", ARW), accel m/s^2/sqrt(Hz) ("velocity random walk",
  VRW). Allan deviation ``N / sqrt(tau)``; read on the slope -1/2 line at tau = 1 s.
  It equals the datasheet "noise density".
* ``B`` bias instability (flicker, 1/f): rad/s, m/s^2. Two-sided PSD ``B^2 / (2 pi f)``;
  Allan deviation flat at ``sqrt(2 ln 2 / pi) B = 0.664 B``.
* ``K`` rate random walk: rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz). Allan deviation
  ``K sqrt(tau / 3)``; read on the slope +1/2 line at tau = 3 s.

:func:`navigation_budget` propagates these analytically into heading and position error
after a given time without a GPS fix (1-sigma, root-sum-square of independent terms), and
into the time until the position error exceeds a threshold (e.g. 2 m, 10 m). Pure
functions on floats and arrays; nothing here touches files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .units import STANDARD_GRAVITY

__all__ = [
    "ImuNoise",
    "Vn100Datasheet",
    "VN100_DATASHEET",
    "datasheet_noise",
    "NavigationBudget",
    "navigation_budget",
    "heading_error_rad",
    "position_error_m",
    "DatasheetRow",
    "compare_with_datasheet",
    "quoted",
    "plot_navigation_budget",
]

_DEG = math.pi / 180.0
_SQRT_H = 60.0  # sqrt(3600 s / h)
_G = STANDARD_GRAVITY


@dataclass(frozen=True)
class ImuNoise:
    """The noise of one gyro axis and one accelerometer axis, SI (see the module doc).

    A term that is unknown (not on a datasheet, not resolved by a recording) is 0 and is
    named in ``unknown``; the budget then leaves it out (optimistic at long horizons).
    """

    gyro_N: float
    """Angle random walk, rad/s/sqrt(Hz)."""
    gyro_B: float
    """Gyro bias instability, rad/s."""
    gyro_K: float
    """Gyro rate random walk, rad/s^2/sqrt(Hz)."""
    accel_N: float
    """Velocity random walk, m/s^2/sqrt(Hz)."""
    accel_B: float
    """Accelerometer bias instability, m/s^2."""
    accel_K: float
    """Accelerometer rate random walk, m/s^3/sqrt(Hz)."""
    label: str = ""
    """Where the values come from ('VN-100 datasheet', 'measured: file.bag gyro z'...)."""
    unknown: tuple[str, ...] = ()
    """Names of the terms set to 0 because they are unknown (e.g. ('gyro_K', 'accel_K'))."""

    def to_json(self) -> dict:
        return {
            "gyro_N": self.gyro_N,
            "gyro_B": self.gyro_B,
            "gyro_K": self.gyro_K,
            "accel_N": self.accel_N,
            "accel_B": self.accel_B,
            "accel_K": self.accel_K,
            "label": self.label,
            "unknown": list(self.unknown),
        }

    @classmethod
    def from_json(cls, d: dict) -> ImuNoise:
        return cls(
            **{
                k: float(d[k])
                for k in ("gyro_N", "gyro_B", "gyro_K", "accel_N", "accel_B", "accel_K")
            },
            label=str(d.get("label", "")),
            unknown=tuple(d.get("unknown", ())),
        )


@dataclass(frozen=True)
class Vn100Datasheet:
    """Noise figures of the VectorNav VN-100 as printed in the VN-100 datasheet (edge units).

    Values as the datasheet quotes them (VN-100 datasheet, IMU specifications table):
    gyro noise density 0.0035 deg/s/sqrt(Hz), gyro in-run bias stability < 10 deg/h,
    accelerometer noise density 0.14 mg/sqrt(Hz), accelerometer in-run bias stability
    < 0.04 mg, magnetometer noise density 140 ugauss/sqrt(Hz). The datasheet gives no
    rate random walk. The bias stabilities are upper bounds ("<"), so the consequences
    computed from them are what a unit meeting its datasheet can do at worst.
    """

    gyro_noise_density_deg_s_sqrt_hz: float = 0.0035
    gyro_bias_stability_deg_h: float = 10.0
    accel_noise_density_mg_sqrt_hz: float = 0.14
    accel_bias_stability_mg: float = 0.04
    mag_noise_density_ugauss_sqrt_hz: float = 140.0

    @property
    def gyro_N(self) -> float:
        """rad/s/sqrt(Hz)."""
        return self.gyro_noise_density_deg_s_sqrt_hz * _DEG

    @property
    def gyro_B(self) -> float:
        """rad/s."""
        return self.gyro_bias_stability_deg_h * _DEG / 3600.0

    @property
    def accel_N(self) -> float:
        """m/s^2/sqrt(Hz)."""
        return self.accel_noise_density_mg_sqrt_hz * 1e-3 * _G

    @property
    def accel_B(self) -> float:
        """m/s^2."""
        return self.accel_bias_stability_mg * 1e-3 * _G

    @property
    def mag_N(self) -> float:
        """tesla/sqrt(Hz) (1 gauss = 1e-4 T)."""
        return self.mag_noise_density_ugauss_sqrt_hz * 1e-6 * 1e-4


VN100_DATASHEET = Vn100Datasheet()
"""The VN-100 datasheet values used throughout imunav."""


def datasheet_noise(sheet: Vn100Datasheet = VN100_DATASHEET) -> ImuNoise:
    """The VN-100 datasheet as an :class:`ImuNoise` (K unknown, set to 0)."""
    return ImuNoise(
        gyro_N=sheet.gyro_N,
        gyro_B=sheet.gyro_B,
        gyro_K=0.0,
        accel_N=sheet.accel_N,
        accel_B=sheet.accel_B,
        accel_K=0.0,
        label="VN-100 datasheet",
        unknown=("gyro_K", "accel_K"),
    )


# --------------------------------------------------------------------------- propagation


def _heading_terms(noise: ImuNoise, t: np.ndarray) -> dict[str, np.ndarray]:
    """1-sigma heading error terms (rad) of a yaw gyro after ``t`` seconds.

    ARW: the angle is a random walk, N sqrt(t). Bias: the gyro bias is calibrated at the
    start (e.g. over the stationary period) and then wanders by about B over the horizon;
    treated as a constant residual bias of 1-sigma B, error B t (the usual rule). RRW:
    the rate is a random walk K W(t), the angle its integral, K t^1.5 / sqrt(3).
    """
    return {
        "arw": noise.gyro_N * np.sqrt(t),
        "bias": noise.gyro_B * t,
        "rrw": noise.gyro_K * t**1.5 / math.sqrt(3.0),
    }


def _position_terms(
    noise: ImuNoise, t: np.ndarray, speed_mps: float, include_tilt: bool
) -> dict[str, np.ndarray]:
    """1-sigma horizontal position error terms (m) after ``t`` seconds (see navigation_budget)."""
    v = float(speed_mps)
    terms = {
        # along track: forward accelerometer integrated twice
        "accel_vrw": noise.accel_N * t**1.5 / math.sqrt(3.0),
        "accel_bias": noise.accel_B * t**2 / 2.0,
        "accel_rrw": noise.accel_K * t**2.5 / math.sqrt(20.0),
        # cross track: heading error times distance, integrated along the path
        "heading_arw": v * noise.gyro_N * t**1.5 / math.sqrt(3.0),
        "heading_bias": v * noise.gyro_B * t**2 / 2.0,
        "heading_rrw": v * noise.gyro_K * t**2.5 / math.sqrt(20.0),
    }
    if include_tilt:
        # a pitch/roll error theta leaks g*theta into the horizontal specific force
        terms["tilt_arw"] = _G * noise.gyro_N * t**2.5 / math.sqrt(20.0)
        terms["tilt_bias"] = _G * noise.gyro_B * t**3 / 6.0
        terms["tilt_rrw"] = _G * noise.gyro_K * t**3.5 / math.sqrt(252.0)
    return terms


def _rss(terms: dict[str, np.ndarray]) -> np.ndarray:
    return np.sqrt(sum(np.square(v) for v in terms.values()))


def heading_error_rad(noise: ImuNoise, t_s: np.ndarray | float) -> np.ndarray:
    """1-sigma heading error (rad) after ``t_s`` seconds of gyro-only heading (any shape)."""
    t = np.asarray(t_s, dtype=float)
    return _rss(_heading_terms(noise, t))


def position_error_m(
    noise: ImuNoise, t_s: np.ndarray | float, *, speed_mps: float, include_tilt: bool = False
) -> np.ndarray:
    """1-sigma horizontal position error (m) after ``t_s`` seconds without a fix (any shape)."""
    t = np.asarray(t_s, dtype=float)
    return _rss(_position_terms(noise, t, speed_mps, include_tilt))


@dataclass(frozen=True, eq=False)
class NavigationBudget:
    """How the IMU's noise grows into heading and position error without GPS (1-sigma).

    Arrays have length H (one value per horizon). Position error is the root-sum-square of
    the along-track error (forward accelerometer integrated twice) and the cross-track
    error (heading error times the distance driven); with ``include_tilt`` also the
    gravity leaking through a drifting pitch/roll (a free inertial solution; the VN-100's
    own filter levels with gravity, so it is off by default).
    """

    noise: ImuNoise
    """The noise values used."""
    speed_mps: float
    """Assumed constant speed, m/s."""
    include_tilt: bool
    """Whether the tilt (gravity leak) terms are in ``position_err_m``."""
    horizons_s: np.ndarray
    """(H,) time since the last fix, s."""
    heading_err_rad: np.ndarray
    """(H,) total 1-sigma heading error, rad."""
    heading_terms_rad: dict[str, np.ndarray]
    """Term name ('arw', 'bias', 'rrw') -> (H,) heading error of that term, rad."""
    position_err_m: np.ndarray
    """(H,) total 1-sigma horizontal position error, m."""
    position_terms_m: dict[str, np.ndarray]
    """Term name -> (H,) position error of that term, m."""
    thresholds_m: np.ndarray
    """(P,) position-error thresholds, m."""
    time_to_threshold_s: np.ndarray
    """(P,) time until the 1-sigma position error reaches each threshold, s."""
    heading_thresholds_deg: np.ndarray = field(default_factory=lambda: np.array([1.0, 5.0]))
    """(Q,) heading-error thresholds, degrees."""
    time_to_heading_s: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    """(Q,) time until the 1-sigma heading error reaches each threshold, s."""

    @property
    def heading_err_deg(self) -> np.ndarray:
        """(H,) total 1-sigma heading error, degrees."""
        return np.degrees(self.heading_err_rad)

    def dominant_position_term(self) -> list[str]:
        """Name of the largest position term at each horizon."""
        names = list(self.position_terms_m)
        stack = np.vstack([self.position_terms_m[n] for n in names])
        return [names[i] for i in np.argmax(stack, axis=0)]

    def to_json(self) -> dict:
        return {
            "noise": self.noise.to_json(),
            "speed_mps": self.speed_mps,
            "include_tilt": self.include_tilt,
            "horizons_s": self.horizons_s.tolist(),
            "heading_err_deg": self.heading_err_deg.tolist(),
            "heading_terms_deg": {
                k: np.degrees(v).tolist() for k, v in self.heading_terms_rad.items()
            },
            "position_err_m": self.position_err_m.tolist(),
            "position_terms_m": {k: v.tolist() for k, v in self.position_terms_m.items()},
            "dominant_position_term": self.dominant_position_term(),
            "thresholds_m": self.thresholds_m.tolist(),
            "time_to_threshold_s": [_finite_or_none(x) for x in self.time_to_threshold_s],
            "heading_thresholds_deg": self.heading_thresholds_deg.tolist(),
            "time_to_heading_s": [_finite_or_none(x) for x in self.time_to_heading_s],
        }

    def table(self) -> str:
        """A plain-text table for terminals and reports."""
        lines = [
            f"Without GPS ({self.noise.label or 'IMU'}; {self.speed_mps:g} m/s, 1-sigma):",
            f"  {'after':>8}  {'heading':>10}  {'position':>10}  dominant",
        ]
        dom = self.dominant_position_term()
        for i, t in enumerate(self.horizons_s):
            lines.append(
                f"  {_fmt_time(t):>8}  {self.heading_err_deg[i]:8.3f} deg  "
                f"{self.position_err_m[i]:8.2f} m  {dom[i]}"
            )
        for thr, ts in zip(self.thresholds_m, self.time_to_threshold_s, strict=True):
            lines.append(f"  position error reaches {thr:g} m after {_fmt_time(ts)}")
        for thr, ts in zip(self.heading_thresholds_deg, self.time_to_heading_s, strict=True):
            lines.append(f"  heading error reaches {thr:g} deg after {_fmt_time(ts)}")
        if self.noise.unknown:
            lines.append(
                f"  (not measured: {', '.join(self.noise.unknown)}; a bare name is left out as 0)"
            )
        return "\n".join(lines)


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _fmt_time(t: float) -> str:
    if not np.isfinite(t):
        return "never"
    if t < 120:
        return f"{t:.3g} s"
    if t < 7200:
        return f"{t / 60:.3g} min"
    return f"{t / 3600:.3g} h"


def _time_to(fun, level: float, t_max: float = 1e7) -> float:
    """Smallest t > 0 with fun(t) = level for a monotonically increasing fun (NaN if never)."""
    grid = np.logspace(-3, math.log10(t_max), 400)
    vals = fun(grid)
    above = np.flatnonzero(vals >= level)
    if above.size == 0:
        return float("nan")
    i = int(above[0])
    if i == 0:
        return float(grid[0])
    # the crossing bracketed by grid[i-1] < t <= grid[i], narrowed on whole grids (each
    # round 1/256 of the last bracket, 5 rounds: 1e-12 of it, finer than brentq's
    # xtol=1e-9 / rtol=1e-10 that this replaces without importing scipy.optimize)
    lo, hi = float(grid[i - 1]), float(grid[i])
    for _ in range(5):
        sub = np.linspace(lo, hi, 257)
        up = np.flatnonzero(fun(sub) >= level)
        j = int(up[0]) if up.size else 256
        lo, hi = float(sub[max(j - 1, 0)]), float(sub[j])
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def navigation_budget(
    noise: ImuNoise,
    *,
    speed_mps: float = 10.0,
    horizons_s: tuple[float, ...] | np.ndarray = (10.0, 60.0, 600.0),
    thresholds_m: tuple[float, ...] | np.ndarray = (2.0, 10.0),
    heading_thresholds_deg: tuple[float, ...] | np.ndarray = (1.0, 5.0),
    include_tilt: bool = False,
) -> NavigationBudget:
    """Expected heading and position error after ``horizons_s`` without a GPS fix.

    Analytic 1-sigma error propagation of independent terms (root-sum-square):

    * heading (yaw gyro): ARW ``N sqrt(t)``, residual bias ``B t``, RRW ``K t^1.5/sqrt(3)``;
    * along track (forward accelerometer integrated twice): ``N_a t^1.5/sqrt(3)``,
      ``B_a t^2/2``, ``K_a t^2.5/sqrt(20)``;
    * cross track (heading error times distance at ``speed_mps``):
      ``v N t^1.5/sqrt(3)``, ``v B t^2/2``, ``v K t^2.5/sqrt(20)``;
    * with ``include_tilt`` (free inertial): ``g N t^2.5/sqrt(20)``, ``g B t^3/6``,
      ``g K t^3.5/sqrt(252)``.

    The bias terms assume the bias was calibrated at the start (stationary period) and
    the residual is the bias instability B; with a datasheet's "<" bound they are worst
    cases. Returns also the time until the position error reaches each of ``thresholds_m``
    (the answer to "how long could this IMU navigate without a fix").
    """
    if not (np.isfinite(speed_mps) and speed_mps >= 0):
        raise ValueError(f"speed_mps must be a finite non-negative speed, got {speed_mps!r}")
    t = np.asarray(horizons_s, dtype=float)
    heading_terms = _heading_terms(noise, t)
    position_terms = _position_terms(noise, t, speed_mps, include_tilt)
    thr = np.asarray(thresholds_m, dtype=float)
    hthr = np.asarray(heading_thresholds_deg, dtype=float)

    def pos(x: np.ndarray) -> np.ndarray:
        return position_error_m(noise, x, speed_mps=speed_mps, include_tilt=include_tilt)

    def head(x: np.ndarray) -> np.ndarray:
        return heading_error_rad(noise, x)

    return NavigationBudget(
        noise=noise,
        speed_mps=float(speed_mps),
        include_tilt=include_tilt,
        horizons_s=t,
        heading_err_rad=_rss(heading_terms),
        heading_terms_rad=heading_terms,
        position_err_m=_rss(position_terms),
        position_terms_m=position_terms,
        thresholds_m=thr,
        time_to_threshold_s=np.array([_time_to(pos, x) for x in thr]),
        heading_thresholds_deg=hthr,
        time_to_heading_s=np.array([_time_to(head, math.radians(x)) for x in hthr]),
    )


# --------------------------------------------------------------------------- units, comparison


_QUOTED: dict[tuple[str, str], tuple[float, str]] = {
    # (sensor, term) -> (factor from SI, unit people quote)
    ("gyro", "N"): (60.0 / _DEG, "deg/sqrt(h)"),
    ("gyro", "B"): (3600.0 / _DEG, "deg/h"),
    ("gyro", "K"): (3600.0 * 60.0 / _DEG, "deg/h/sqrt(h)"),
    ("gyro", "Q"): (1.0 / _DEG * 3600.0, "arcsec"),
    ("gyro", "R"): (3600.0**2 / _DEG, "deg/h^2"),
    ("accel", "N"): (_SQRT_H, "m/s/sqrt(h)"),
    ("accel", "B"): (1e3 / _G, "mg"),
    ("accel", "K"): (3600.0 * _SQRT_H, "m/s/h/sqrt(h)"),
    ("accel", "Q"): (1.0, "m/s"),
    ("accel", "R"): (3600.0**2, "m/s/h^2"),
    ("mag", "N"): (1e9, "nT/sqrt(Hz)"),
    ("mag", "B"): (1e9, "nT"),
    ("mag", "K"): (1e9, "nT/s/sqrt(Hz)"),
    ("mag", "Q"): (1e9, "nT s"),
    ("mag", "R"): (1e9, "nT/s"),
}

_SI_UNITS: dict[tuple[str, str], str] = {
    ("gyro", "N"): "rad/s/sqrt(Hz)",
    ("gyro", "B"): "rad/s",
    ("gyro", "K"): "rad/s^2/sqrt(Hz)",
    ("gyro", "Q"): "rad",
    ("gyro", "R"): "rad/s^2",
    ("accel", "N"): "m/s^2/sqrt(Hz)",
    ("accel", "B"): "m/s^2",
    ("accel", "K"): "m/s^3/sqrt(Hz)",
    ("accel", "Q"): "m/s",
    ("accel", "R"): "m/s^3",
    ("mag", "N"): "T/sqrt(Hz)",
    ("mag", "B"): "T",
    ("mag", "K"): "T/s/sqrt(Hz)",
    ("mag", "Q"): "T s",
    ("mag", "R"): "T/s",
}

# second quoted form, the one datasheets print for noise density
_DENSITY: dict[str, tuple[float, str]] = {
    "gyro": (1.0 / _DEG, "deg/s/sqrt(Hz)"),
    "accel": (1e3 / _G, "mg/sqrt(Hz)"),
    "mag": (1e4 * 1e6, "ugauss/sqrt(Hz)"),
}


def quoted(sensor: str, term: str, value_si: float) -> tuple[float, str, float, str]:
    """(value, unit) in the unit people quote, and (value, unit) in SI.

    ``sensor`` is 'gyro', 'accel' or 'mag'; ``term`` 'N', 'B', 'K', 'Q' or 'R'.
    For N the datasheet's noise-density form (deg/s/sqrt(Hz), mg/sqrt(Hz)) is available
    with term 'ND'.
    """
    if term == "ND":
        f, u = _DENSITY[sensor]
        return value_si * f, u, value_si, _SI_UNITS[(sensor, "N")]
    f, u = _QUOTED[(sensor, term)]
    return value_si * f, u, value_si, _SI_UNITS[(sensor, term)]


@dataclass(frozen=True)
class DatasheetRow:
    """One measured value next to the VN-100 datasheet's."""

    quantity: str
    """e.g. 'gyro noise density'."""
    measured: float
    """Measured value, in ``unit``."""
    datasheet: float
    """VN-100 datasheet value, in ``unit`` (an upper bound for bias stability)."""
    unit: str
    ratio: float
    """measured / datasheet."""
    measured_is_upper: bool = False
    """The recording did not resolve the term: ``measured`` is only an upper bound."""
    measured_from_datasheet: bool = False
    """The recording did not resolve the term and ``measured`` is the datasheet value."""

    def to_json(self) -> dict:
        return {
            "quantity": self.quantity,
            "measured": _finite_or_none(self.measured),
            "datasheet": self.datasheet,
            "unit": self.unit,
            "ratio": _finite_or_none(self.ratio),
            "measured_is_upper": self.measured_is_upper,
            "measured_from_datasheet": self.measured_from_datasheet,
        }


def compare_with_datasheet(
    measured: ImuNoise, sheet: Vn100Datasheet = VN100_DATASHEET
) -> tuple[DatasheetRow, ...]:
    """Measured noise next to the VN-100 datasheet values, in the datasheet's units.

    Terms named in ``measured.unknown`` as "(upper bound)" or "(datasheet)" are flagged.
    """
    rows = []
    spec = [
        ("gyro noise density", "gyro_N", sheet.gyro_N, 1.0 / _DEG, "deg/s/sqrt(Hz)"),
        ("gyro bias stability", "gyro_B", sheet.gyro_B, 3600.0 / _DEG, "deg/h"),
        ("accel noise density", "accel_N", sheet.accel_N, 1e3 / _G, "mg/sqrt(Hz)"),
        ("accel bias stability", "accel_B", sheet.accel_B, 1e3 / _G, "mg"),
    ]
    for name, key, d, f, unit in spec:
        m = float(getattr(measured, key))
        rows.append(
            DatasheetRow(
                name,
                m * f,
                d * f,
                unit,
                m / d if d else float("nan"),
                measured_is_upper=f"{key} (upper bound)" in measured.unknown,
                measured_from_datasheet=f"{key} (datasheet)" in measured.unknown,
            )
        )
    return tuple(rows)


def plot_navigation_budget(ax, budgets: list[NavigationBudget], *, t_max_s: float = 1800.0) -> None:
    """Position error (1-sigma) against time without GPS, one line per budget, on ``ax``."""
    t = np.logspace(0, math.log10(t_max_s), 200)
    for b in budgets:
        err = position_error_m(b.noise, t, speed_mps=b.speed_mps, include_tilt=b.include_tilt)
        ax.loglog(t, err, label=f"{b.noise.label} ({b.speed_mps:g} m/s)")
    for thr in budgets[0].thresholds_m if budgets else ():
        ax.axhline(thr, color="0.6", lw=0.8, ls=":")
        ax.annotate(
            f"{thr:g} m",
            (t[0], thr),
            xytext=(2, 2),
            textcoords="offset points",
            fontsize="x-small",
            color="0.4",
        )
    ax.set_xlabel("time without GPS fix [s]")
    ax.set_ylabel("1-sigma horizontal position error [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
