"""Magnetometer calibration: hard iron and soft iron from a "going in circles" run.

The measured field is modelled as ``m_meas = S_dist @ m_true + h`` (body frame FRD,
tesla), where ``h`` is the hard-iron offset and ``S_dist`` the soft-iron distortion. The
calibration returns the inverse map::

    m_corr = soft_iron @ (m_meas - hard_iron_t)

* **2-D** (a car driving circles on level ground): a direct least-squares ellipse fit
  (Fitzgibbon's constraint ``4ac - b^2 = 1``, solved with Halir & Flusser's numerically
  stable partition) of the horizontal components ``(m_x, m_y)``. ``soft_iron`` is the
  *symmetric* square root of the ellipse's shape matrix: it rotates to the ellipse's
  axes, scales, and rotates back, so no constant heading offset is introduced. It is
  scaled so that the corrected circle has the geometric-mean radius ``sqrt(a b)`` of the
  ellipse (the field magnitude is kept, ``det(soft_iron) = 1``). ``m_z`` is passed through
  unchanged.
* **3-D**: an algebraic ellipsoid fit (9-parameter quadric) when the data has enough tilt
  (the body z component of the field must span at least ``min_tilt_span`` of the
  horizontal radius); ``soft_iron`` is the symmetric square root of the ellipsoid's shape
  matrix scaled to the geometric-mean radius.

Robustness: samples are weighted so that every 5-degree heading sector counts the same
(the seconds before the car moves, or a slow part of a circle, do not pull the fit);
outliers of the corrected radius (more than ``outlier_mad`` scaled MADs) are rejected and
the fit repeated. The heading coverage is measured independently of the ellipse shape:
the range of the integrated gyro z rate over the used samples, and the 5-degree sectors
occupied around the fitted centre; the smaller of the two must reach
``min_coverage_deg`` or the fit fails with a :class:`~imunav.errors.CalibrationError`.
A straight line, a stationary recording, a partial circle or a degenerate fit never
return a calibration.

Everything inside is tesla; the JSON file (``calibration.json``) is in gauss.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import CalibrationError
from .filters import moving_average
from .model import ImuData
from .units import GAUSS_PER_TESLA, TESLA_PER_GAUSS

__all__ = [
    "check_field_units",
    "median_field_t",
    "MagCalibration",
    "CalibrationQuality",
    "EllipseParams",
    "fit_calibration",
    "fit_ellipse",
    "fit_ellipsoid",
    "roll_pitch",
    "level_field",
    "identity_calibration",
]

_SECTOR_DEG = 5.0
_MIN_SAMPLES = 30
# Earth's field is 22-67 uT at the surface; hard iron near a car's steel adds up to ~1 G
EARTH_FIELD_MIN_T = 5.0e-6
EARTH_FIELD_MAX_T = 5.0e-4
_MIN_HORIZONTAL_T = 1.0e-6  # 0.01 gauss: below this the horizontal field is not a circle
_MAX_AXIS_RATIO = 3.0
_MAX_REL_STD = 0.15
_MAX_FIT = 20_000  # samples used by the iterative fit (all samples are scored)


@dataclass(frozen=True)
class EllipseParams:
    """The fitted ellipse of the horizontal field, for plots (tesla, body x-y plane)."""

    centre_t: np.ndarray
    """(2,) ellipse centre (m_x, m_y), tesla."""
    semi_axes_t: np.ndarray
    """(2,) semi-major and semi-minor axis lengths, tesla."""
    tilt_rad: float
    """Angle of the major axis from the body x axis towards body y, radians."""

    def points(self, n: int = 361) -> np.ndarray:
        """(n, 2) points on the ellipse, tesla (for plotting)."""
        t = np.linspace(0.0, 2.0 * np.pi, n)
        a, b = self.semi_axes_t
        c, s = np.cos(self.tilt_rad), np.sin(self.tilt_rad)
        x = a * np.cos(t)
        y = b * np.sin(t)
        return np.column_stack([c * x - s * y, s * x + c * y]) + self.centre_t


@dataclass(frozen=True)
class CalibrationQuality:
    """How good a fit is. All figures are computed on the samples used (inliers)."""

    radius_rel_std: float
    """Std of the corrected (horizontal for 2-D, total for 3-D) radius divided by its mean."""
    radius_t: float
    """Mean corrected radius, tesla (horizontal field for 2-D, total field for 3-D)."""
    coverage_deg: float
    """Heading coverage used for the check: min of the two figures below, degrees."""
    coverage_sectors_deg: float
    """5-degree heading sectors occupied around the fitted centre, degrees (<= 360)."""
    coverage_gyro_deg: float
    """Range of the integrated gyro z over the used samples, degrees (NaN without gyro)."""
    field_before_t: float
    """Median magnitude of the raw field (3-D norm), tesla."""
    field_after_t: float
    """Median magnitude of the corrected field (3-D norm), tesla."""
    field_before_std_t: float
    """Std of the raw horizontal (2-D) or total (3-D) magnitude, tesla."""
    field_after_std_t: float
    """Std of the corrected horizontal (2-D) or total (3-D) magnitude, tesla."""
    condition_number: float
    """Condition number of the normalised least-squares scatter matrix of the fit."""
    axis_ratio: float
    """Major over minor axis of the fitted ellipse / ellipsoid (1 = no soft iron)."""
    n_used: int
    """Samples used in the final fit."""
    n_outliers: int
    """Samples rejected as outliers of the corrected radius."""
    n_input: int
    """Samples with a finite magnetometer reading offered to the fit."""
    dip_rad: float
    """Median angle of the corrected field below the body x-y plane, radians (NaN for 2-D
    fits of untilted data: it is only meaningful when the z axis is calibrated)."""

    def to_json(self) -> dict:
        g = GAUSS_PER_TESLA
        return {
            "radius_rel_std": _f(self.radius_rel_std),
            "radius_gauss": _f(self.radius_t * g),
            "coverage_deg": _f(self.coverage_deg),
            "coverage_sectors_deg": _f(self.coverage_sectors_deg),
            "coverage_gyro_deg": _f(self.coverage_gyro_deg),
            "field_before_gauss": _f(self.field_before_t * g),
            "field_after_gauss": _f(self.field_after_t * g),
            "field_before_std_gauss": _f(self.field_before_std_t * g),
            "field_after_std_gauss": _f(self.field_after_std_t * g),
            "condition_number": _f(self.condition_number),
            "axis_ratio": _f(self.axis_ratio),
            "n_used": int(self.n_used),
            "n_outliers": int(self.n_outliers),
            "n_input": int(self.n_input),
            "dip_deg": _f(np.degrees(self.dip_rad)),
        }

    @classmethod
    def from_json(cls, d: dict) -> CalibrationQuality:
        t = TESLA_PER_GAUSS

        def g(k: str) -> float:
            v = d.get(k)
            return float("nan") if v is None else float(v)

        return cls(
            radius_rel_std=g("radius_rel_std"),
            radius_t=g("radius_gauss") * t,
            coverage_deg=g("coverage_deg"),
            coverage_sectors_deg=g("coverage_sectors_deg"),
            coverage_gyro_deg=g("coverage_gyro_deg"),
            field_before_t=g("field_before_gauss") * t,
            field_after_t=g("field_after_gauss") * t,
            field_before_std_t=g("field_before_std_gauss") * t,
            field_after_std_t=g("field_after_std_gauss") * t,
            condition_number=g("condition_number"),
            axis_ratio=g("axis_ratio"),
            n_used=int(d.get("n_used", 0)),
            n_outliers=int(d.get("n_outliers", 0)),
            n_input=int(d.get("n_input", 0)),
            dip_rad=float(np.radians(g("dip_deg"))),
        )


def _f(x: float) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class MagCalibration:
    """A hard/soft-iron correction ``m_corr = soft_iron @ (m - hard_iron_t)``."""

    hard_iron_t: np.ndarray
    """(2,) for model '2d' (x, y) or (3,) for '3d': hard-iron offset, tesla, body frame."""
    soft_iron: np.ndarray
    """(2, 2) or (3, 3) symmetric soft-iron correction (dimensionless)."""
    model: Literal["2d", "3d"]
    """'2d': horizontal ellipse (z passed through); '3d': ellipsoid."""
    quality: CalibrationQuality
    """Fit quality figures."""
    ellipse: EllipseParams
    """The horizontal ellipse (for the 3-D model: the x-y section through the centre)."""
    tilt_compensated: bool = False
    """True: the fit was made on the field levelled with roll/pitch; heading must level
    the field the same way before applying (see :func:`level_field`)."""
    source: str = ""
    """Where the calibration came from (files, or 'fit')."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """What the fit decided (model choice, rejected samples...), one sentence each."""

    def apply(self, mag_b: np.ndarray) -> np.ndarray:
        """(N, 3) corrected field from (N, 3) raw field, tesla (body frame FRD).

        For the 2-D model the z component is passed through unchanged.
        """
        m = np.asarray(mag_b, dtype=float)
        if m.ndim != 2 or m.shape[1] != 3:
            raise CalibrationError(
                f"calibration.apply: expected an (N, 3) magnetometer array, got shape {m.shape}"
            )
        # column by column (contiguous 1-D arithmetic): a (N, 2) @ (2, 2) product on
        # strided rows is several times slower for a million samples
        k = 2 if self.model == "2d" else 3
        h = np.asarray(self.hard_iron_t, float)
        s_mat = np.asarray(self.soft_iron, float)
        out = np.empty(m.shape) if k == 3 else m.copy()
        cols = [m[:, i] - h[i] for i in range(k)]
        for r in range(k):
            acc = s_mat[r, 0] * cols[0]
            for i in range(1, k):
                acc += s_mat[r, i] * cols[i]
            out[:, r] = acc
        return out

    def apply_gauss(self, mag_gauss: np.ndarray) -> np.ndarray:
        """Like :meth:`apply` for a field in gauss; returns gauss."""
        return self.apply(np.asarray(mag_gauss, float) * TESLA_PER_GAUSS) * GAUSS_PER_TESLA

    # --- serialisation (the JSON is in gauss) -------------------------------------
    def to_json(self) -> dict:
        g = GAUSS_PER_TESLA
        e = self.ellipse
        return {
            "format": "imunav-mag-calibration",
            "version": 1,
            "model": self.model,
            "units": "gauss",
            "hard_iron_gauss": [float(v) * g for v in self.hard_iron_t],
            "soft_iron": [[float(v) for v in row] for row in self.soft_iron],
            "equation": "m_corr = soft_iron @ (m - hard_iron)",
            "tilt_compensated": bool(self.tilt_compensated),
            "ellipse": {
                "centre_gauss": [float(v) * g for v in e.centre_t],
                "semi_axes_gauss": [float(v) * g for v in e.semi_axes_t],
                "tilt_deg": float(np.degrees(e.tilt_rad)),
            },
            "quality": self.quality.to_json(),
            "source": self.source,
            "notes": list(self.notes),
        }

    @classmethod
    def from_json(cls, d: dict, *, source: str = "calibration") -> MagCalibration:
        """A calibration from its JSON dict; ``source`` names the file in errors."""
        try:
            model = str(d["model"]).lower()
            units = str(d.get("units", "gauss")).lower()
            scale = {"gauss": TESLA_PER_GAUSS, "tesla": 1.0, "t": 1.0, "g": TESLA_PER_GAUSS}[
                units
            ]
            key = "hard_iron_gauss" if "hard_iron_gauss" in d else "hard_iron"
            hard = np.asarray(d[key], float) * scale
            soft = np.asarray(d["soft_iron"], float)
        except (KeyError, TypeError, ValueError) as err:
            raise CalibrationError(
                f"{source}: not a magnetometer calibration ({err!r} missing or invalid); "
                "write one with `imunav calibrate CIRCLES -o calibration.json`"
            ) from err
        n = {"2d": 2, "3d": 3}.get(model)
        if n is None or hard.shape != (n,) or soft.shape != (n, n) or not np.all(
            np.isfinite(soft)
        ) or not np.all(np.isfinite(hard)):
            raise CalibrationError(
                f"{source}: model {model!r} needs hard_iron of {n} values and a {n}x{n} "
                f"soft_iron matrix (got {hard.shape} and {soft.shape}); re-run `imunav calibrate`"
            )
        e = d.get("ellipse") or {}
        ell = EllipseParams(
            centre_t=np.asarray(e.get("centre_gauss", hard[:2] / scale), float) * TESLA_PER_GAUSS,
            semi_axes_t=np.asarray(e.get("semi_axes_gauss", [np.nan, np.nan]), float)
            * TESLA_PER_GAUSS,
            tilt_rad=float(np.radians(e.get("tilt_deg", 0.0))),
        )
        return cls(
            hard_iron_t=hard,
            soft_iron=soft,
            model=model,  # type: ignore[arg-type]
            quality=CalibrationQuality.from_json(d.get("quality") or {}),
            ellipse=ell,
            tilt_compensated=bool(d.get("tilt_compensated", False)),
            source=str(d.get("source", source)),
            notes=tuple(d.get("notes", ())),
        )

    def save(self, path: str | Path) -> None:
        """Write ``calibration.json`` (gauss)."""
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> MagCalibration:
        """Read a ``calibration.json`` written by :meth:`save` (or by hand, in gauss)."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError as err:
            raise CalibrationError(
                f"{p}: calibration file not found; write one with `imunav calibrate`"
            ) from err
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CalibrationError(f"{p}: not a JSON calibration file ({err})") from err
        if not isinstance(d, dict):
            raise CalibrationError(f"{p}: not a JSON calibration object")
        return cls.from_json(d, source=str(p))


def identity_calibration(model: Literal["2d", "3d"] = "2d") -> MagCalibration:
    """A calibration that changes nothing (for raw-magnetometer comparisons)."""
    n = 2 if model == "2d" else 3
    nan = float("nan")
    q = CalibrationQuality(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, 1.0, 0, 0, 0, nan)
    return MagCalibration(
        hard_iron_t=np.zeros(n), soft_iron=np.eye(n), model=model, quality=q,
        ellipse=EllipseParams(np.zeros(2), np.array([nan, nan]), 0.0), source="identity",
    )


# --- attitude helpers --------------------------------------------------------------
def roll_pitch(
    imu: ImuData, *, source: Literal["auto", "ypr", "acc"] = "auto", acc_smooth_s: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) in radians per sample, NED/FRD (roll right-down +, pitch nose-up +).

    ``ypr``: the unit's own estimate (best in turns). ``acc``: from the specific force
    (``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, hypot(f_y, f_z))``), smoothed with
    a centred moving average of ``acc_smooth_s``; it includes the car's accelerations as
    tilt. ``auto``: ypr when recorded, otherwise acc.
    """
    if source in ("auto", "ypr") and imu.ypr is not None and np.isfinite(imu.ypr).any():
        ypr = imu.ypr
        return _fill_nan(ypr[:, 2]), _fill_nan(ypr[:, 1])
    if source == "ypr":
        raise CalibrationError(
            "tilt compensation from ypr: the recording has no yaw/pitch/roll; use the "
            "accelerometer (source='acc')"
        )
    f = np.asarray(imu.acc_b, float)
    n = f.shape[0]
    if n >= 2 and acc_smooth_s > 0:
        dt = float(np.median(np.diff(imu.stamp_s))) if n > 1 else 0.0
        w = max(1, int(round(acc_smooth_s / dt))) if dt > 0 else 1
        f = np.column_stack([moving_average(_fill_nan(f[:, k]), w) for k in range(3)])
    roll = np.arctan2(-f[:, 1], -f[:, 2])
    pitch = np.arctan2(f[:, 0], np.hypot(f[:, 1], f[:, 2]))
    return roll, pitch


def _fill_nan(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return np.where(ok, x, 0.0)
    i = np.arange(x.shape[0])
    return np.interp(i, i[ok], x[ok])


def level_field(mag_b: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(N, 3) field rotated to the local level frame (heading-aligned, NED-like).

    ``x_h = m_x cos(th) + m_y sin(ph) sin(th) + m_z cos(ph) sin(th)``,
    ``y_h = m_y cos(ph) - m_z sin(ph)``, ``z_h = -m_x sin(th) + m_y sin(ph) cos(th) +
    m_z cos(ph) cos(th)``: then ``atan2(-y_h, x_h)`` is the tilt-compensated heading.
    """
    m = np.asarray(mag_b, float)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    x = m[:, 0] * cp + m[:, 1] * sr * sp + m[:, 2] * cr * sp
    y = m[:, 1] * cr - m[:, 2] * sr
    z = -m[:, 0] * sp + m[:, 1] * sr * cp + m[:, 2] * cr * cp
    return np.column_stack([x, y, z])


# --- fits ----------------------------------------------------------------------------
def _centre_and_scale(points: np.ndarray, weights: np.ndarray | None, what: str):
    """(points centred on their weighted mean and divided by their RMS spread, mean, spread,
    weights): the conditioning step of both conic fits. Raises :class:`CalibrationError`
    when the points do not spread."""
    p = np.asarray(points, float)
    w = np.ones(p.shape[0]) if weights is None else np.asarray(weights, float)
    mu = np.average(p, axis=0, weights=w)
    s = float(np.sqrt(np.average(np.sum((p - mu) ** 2, axis=1), weights=w)))
    if not np.isfinite(s) or s <= 0:
        raise CalibrationError(f"the magnetometer points do not spread: no {what} to fit")
    return (p - mu) / s, mu, s, w


def fit_ellipse(
    xy: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Direct least-squares ellipse fit (Fitzgibbon; Halir & Flusser's stable form).

    Returns ``(centre (2,), shape M (2, 2), condition number)`` with the ellipse
    ``(p - c)^T M (p - c) = 1``. Points are centred and scaled first for conditioning.
    Raises :class:`CalibrationError` when the points are not on an ellipse.
    """
    q, mu, s, w = _centre_and_scale(xy, weights, "ellipse")
    x, y = q[:, 0], q[:, 1]
    d1 = np.column_stack([x * x, x * y, y * y])
    d2 = np.column_stack([x, y, np.ones_like(x)])
    wd1 = d1 * w[:, None]
    s1 = d1.T @ wd1
    s2 = wd1.T @ d2
    s3 = (d2 * w[:, None]).T @ d2
    full = np.block([[s1, s2], [s2.T, s3]])
    cond = float(np.linalg.cond(full))
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError as err:
        raise CalibrationError("ellipse fit: singular scatter matrix (points on a line?)") from err
    m = s1 + s2 @ t
    c1inv = np.array([[0.0, 0.0, 0.5], [0.0, -1.0, 0.0], [0.5, 0.0, 0.0]])
    m = c1inv @ m
    evals, evecs = np.linalg.eig(m)
    evecs = np.real(evecs)
    cond_e = 4 * evecs[0] * evecs[2] - evecs[1] ** 2
    ok = np.flatnonzero(cond_e > 0)
    if ok.size == 0:
        raise CalibrationError("ellipse fit: the points do not lie on an ellipse")
    a1 = evecs[:, ok[np.argmin(np.abs(np.real(evals[ok])))]]
    a2 = t @ a1
    a, b, c = a1
    d, e, f = a2
    return _conic_to_centre_shape(a, b, c, d, e, f, mu, s) + (cond,)


def _conic_to_centre_shape(a, b, c, d, e, f, mu, s):
    q = np.array([[a, b / 2.0], [b / 2.0, c]])
    try:
        cn = np.linalg.solve(2.0 * q, -np.array([d, e]))
    except np.linalg.LinAlgError as err:
        raise CalibrationError("ellipse fit: degenerate conic") from err
    fc = a * cn[0] ** 2 + b * cn[0] * cn[1] + c * cn[1] ** 2 + d * cn[0] + e * cn[1] + f
    if fc == 0:
        raise CalibrationError("ellipse fit: degenerate conic")
    mshape = q / (-fc)
    if np.any(np.linalg.eigvalsh(mshape) <= 0):
        raise CalibrationError("ellipse fit: the points do not lie on an ellipse")
    # back to the original coordinates: p = mu + s q
    return mu + s * cn, mshape / (s * s)


def fit_ellipsoid(
    xyz: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Algebraic least-squares ellipsoid fit.

    Solves ``A x^2 + B y^2 + C z^2 + 2D xy + 2E xz + 2F yz + 2G x + 2H y + 2I z = 1`` on
    centred, scaled points. Returns ``(centre (3,), shape M (3, 3), condition number)``
    with ``(p - c)^T M (p - c) = 1``; raises :class:`CalibrationError` if not an ellipsoid.
    """
    q, mu, s, w = _centre_and_scale(xyz, weights, "ellipsoid")
    x, y, z = q.T
    dm = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y,
                          2 * z])
    sw = np.sqrt(w)
    a_mat = dm * sw[:, None]
    cond = float(np.linalg.cond(a_mat.T @ a_mat))
    v, *_ = np.linalg.lstsq(a_mat, sw, rcond=None)
    aa = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    g = v[6:9]
    try:
        cn = -np.linalg.solve(aa, g)
    except np.linalg.LinAlgError as err:
        raise CalibrationError("ellipsoid fit: degenerate quadric") from err
    k = 1.0 + cn @ aa @ cn
    mshape = aa / k
    if k <= 0 or np.any(np.linalg.eigvalsh(mshape) <= 0):
        raise CalibrationError("ellipsoid fit: the points do not lie on an ellipsoid")
    return mu + s * cn, mshape / (s * s), cond


def _sqrtm_sym(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    evals, evecs = np.linalg.eigh(m)
    return evecs @ np.diag(np.sqrt(evals)) @ evecs.T, evals, evecs


def _sector_weights(ang: np.ndarray) -> tuple[np.ndarray, float]:
    """Weights making every occupied 5-degree sector count the same, and the coverage."""
    nb = int(round(360.0 / _SECTOR_DEG))
    k = (np.floor((np.mod(ang, 2 * np.pi)) / (2 * np.pi) * nb).astype(int)) % nb
    counts = np.bincount(k, minlength=nb)
    w = 1.0 / counts[k]
    return w / w.mean(), float(np.count_nonzero(counts) * _SECTOR_DEG)


def _gyro_coverage_deg(stamp_s: np.ndarray, gyro_z: np.ndarray, used: np.ndarray) -> float:
    """Range of integrated gyro z over the used samples (gaps and unused parts skipped)."""
    idx = np.flatnonzero(used)
    if idx.size < 2:
        return 0.0
    r = gyro_z[idx]
    ok = np.isfinite(r)
    if not ok.any():
        return float("nan")
    r = np.where(ok, r, 0.0)
    t = stamp_s[idx]
    dt = np.diff(t)
    med = float(np.median(_spread(dt[dt > 0]))) if np.any(dt > 0) else 0.0
    dt[dt > 5 * med] = 0.0  # do not integrate across gaps / unused stretches
    inc = (r[1:] + r[:-1]) * dt
    yaw = np.cumsum(inc)
    return float(np.degrees(0.5 * (max(np.max(yaw), 0.0) - min(np.min(yaw), 0.0))))


def median_field_t(mag_b: np.ndarray) -> float:
    """Median magnitude of the (N, 3) field over the rows with every component finite, in
    the array's units (NaN when there is none); without copying the rows."""
    m = np.asarray(mag_b, float)
    n2 = np.einsum("ij,ij->i", m, m)  # |m|^2 per row; a row with NaN stays NaN
    ok = np.isfinite(n2)
    if not ok.any():
        return float("nan")
    return float(np.median(np.sqrt(n2[ok])))


def check_field_units(
    imu: ImuData,
    *,
    units: str = "",
    flagged: int = 0,
    source: str = "",
    flag: str = "--mag-units",
) -> None:
    """Raise :class:`CalibrationError` when the field is not an Earth field in ``units``.

    ``units`` is what the importer read the field as ('tesla', 'gauss' or ''), ``flagged``
    how many magnetometer values it set to NaN as out of range, ``flag`` the option that
    sets the units. Wrong units show two ways: most samples flagged out of range (gauss
    read as tesla gives ~2e3 T, which the importer rejects), or a median magnitude outside
    5e-6 .. 5e-4 T. A stream with no magnetometer at all is left to the fit's own message.
    """
    where = f"{source}: " if source else ""
    read_as = units or "the units assumed"
    other = {"tesla": "gauss", "gauss": "tesla"}.get(units, "gauss or tesla")
    mag = np.asarray(imu.mag_b, float)
    if mag.shape[0] == 0:
        return
    rows = np.all(np.isfinite(mag), axis=1)
    if rows.mean() < 0.5 and flagged > 0:
        raise CalibrationError(
            f"{where}{100 * (1 - rows.mean()):.0f}% of the magnetometer samples are missing "
            f"or out of range when read as {read_as} ({flagged} flagged by the importer): "
            f"the units are wrong; pass {flag} {other}"
        )
    if not rows.any():
        return
    b = median_field_t(mag)
    if not (EARTH_FIELD_MIN_T <= b <= EARTH_FIELD_MAX_T):
        guess = "gauss" if b > EARTH_FIELD_MAX_T else "tesla"
        raise CalibrationError(
            f"{where}the magnetometer reads a median {b:.3g} T ({b * GAUSS_PER_TESLA:.3g} G) "
            f"when read as {read_as}, not an Earth field (5e-6 to 5e-4 T): the field "
            f"magnitude is out of range for these units; pass {flag} {guess}"
        )


def fit_calibration(
    imu: ImuData,
    *,
    model: Literal["auto", "2d", "3d"] = "auto",
    min_coverage_deg: float = 300.0,
    tilt_compensate: bool = False,
    attitude: Literal["auto", "ypr", "acc"] = "auto",
    outlier_mad: float = 4.0,
    min_tilt_span: float = 0.5,
    source: str = "",
) -> MagCalibration:
    """Fit hard and soft iron to a circles run (see the module docstring).

    ``model``: '2d' ellipse, '3d' ellipsoid, or 'auto' (3-D when the body z component of
    the field spans at least ``min_tilt_span`` times the horizontal radius, 5th-95th
    percentile, and the ellipsoid fit is valid). ``tilt_compensate`` (2-D only): level the
    raw field with roll/pitch from ``attitude`` before fitting; this is only right when
    the z axis carries little hard iron (levelling rotates the uncalibrated z offset into
    x-y), so the usual way is a plain fit here and levelling at heading time
    (``HeadingSettings.tilt_compensate``, which uses a virtual vertical field). ``source`` names the recording
    in error messages. Raises :class:`CalibrationError` for too little coverage, too few
    samples, a degenerate fit or a field that is not a circle.
    """
    where = f"{source}: " if source else ""
    if model not in ("auto", "2d", "3d"):
        raise CalibrationError(f"{where}unknown calibration model {model!r}; use auto, 2d or 3d")
    mag = np.asarray(imu.mag_b, float)
    finite = np.all(np.isfinite(mag), axis=1)
    n_input = int(finite.sum())
    if n_input < _MIN_SAMPLES:
        if mag.shape[0] >= _MIN_SAMPLES:
            # plenty of samples, no field: not a short recording
            raise CalibrationError(
                f"{where}only {n_input} magnetometer samples in {mag.shape[0]} IMU samples "
                f"(need at least {_MIN_SAMPLES}): not a short recording; the field was "
                "not recorded, or "
                "the importer set it to NaN as out of range for the units it was read in "
                "(check the magnetometer units, e.g. --mag-units)"
            )
        raise CalibrationError(
            f"{where}only {n_input} magnetometer samples (need at least {_MIN_SAMPLES}); "
            "record a few full circles"
        )
    notes: list[str] = []
    data = mag
    if tilt_compensate:
        roll, pitch = roll_pitch(imu, source=attitude)
        data = level_field(mag, roll, pitch)
        notes.append("field levelled with roll/pitch before the fit")
    stamp = np.asarray(imu.stamp_s, float)
    gyro_z = np.asarray(imu.gyro_b, float)[:, 2]

    # choose the model
    fin_idx = np.flatnonzero(finite)
    if fin_idx.size > _MAX_FIT:
        fin_idx = fin_idx[np.linspace(0, fin_idx.size - 1, _MAX_FIT).astype(np.int64)]
    xy = data[fin_idx, :2]
    c0 = 0.5 * (np.percentile(xy, 1, axis=0) + np.percentile(xy, 99, axis=0))
    r0 = float(np.median(np.hypot(*(xy - c0).T)))
    z = data[fin_idx, 2]
    z_span = float(np.percentile(z, 95) - np.percentile(z, 5))
    chosen = model
    if model == "auto":
        chosen = "3d" if (r0 > 0 and z_span >= min_tilt_span * r0 and not tilt_compensate) else "2d"
        notes.append(
            f"model {chosen}: body-z field span {z_span * GAUSS_PER_TESLA:.3f} G vs horizontal "
            f"radius {r0 * GAUSS_PER_TESLA:.3f} G (3-D needs >= {min_tilt_span:g} x)"
        )
    if model == "3d" and not z_span >= 0.5 * min_tilt_span * r0:
        raise CalibrationError(
            f"{where}a 3-D fit needs the unit tilted through the field: the body-z field "
            f"spans only {z_span * GAUSS_PER_TESLA:.3f} G (< {0.5 * min_tilt_span:g} x the "
            f"horizontal radius {r0 * GAUSS_PER_TESLA:.3f} G), so the z axis cannot be "
            "calibrated; use --model 2d (or auto)"
        )
    if chosen == "3d" and tilt_compensate:
        raise CalibrationError(
            f"{where}tilt compensation applies to the 2-D model only (a 3-D fit already "
            "calibrates every axis); use --model 2d or drop tilt compensation"
        )
    try:
        if chosen == "3d":
            return _fit_3d(data, finite, stamp, gyro_z, min_coverage_deg, outlier_mad, notes,
                           source, where, n_input)
    except CalibrationError as err:
        if model == "3d":
            if str(err).startswith(where):
                raise
            raise CalibrationError(f"{where}{err}") from err
        notes.append(f"3-D fit failed ({err}); fell back to 2-D")
    return _fit_2d(data, finite, stamp, gyro_z, min_coverage_deg, outlier_mad, notes, source,
                   where, n_input, tilt_compensate)


def _robust_loop(pts, fitter, outlier_mad, max_fit=_MAX_FIT):
    """Sector-weighted fit with outlier rejection; returns centre, shape, cond, inliers.

    The iterations run on at most ``max_fit`` samples evenly spread in time (the fit's
    precision is then far below the sensor noise); the final inlier mask is computed on
    every sample with the last threshold.
    """
    n = pts.shape[0]
    sub = np.linspace(0, n - 1, max_fit).astype(np.int64) if n > max_fit else np.arange(n)
    ps = pts[sub]
    inl = np.ones(ps.shape[0], bool)
    centre, shape, cond = fitter(ps, None)
    thr = (0.0, np.inf)
    for _ in range(4):
        rel = ps - centre
        ang = np.arctan2(rel[:, 1], rel[:, 0])
        w, _cov = _sector_weights(ang[inl])
        centre, shape, cond = fitter(ps[inl], w)
        sq, _, _ = _sqrtm_sym(shape)
        res = np.linalg.norm((ps - centre) @ sq.T, axis=1) - 1.0  # 0 on the ellipse
        med = float(np.median(res[inl]))
        mad = 1.4826 * float(np.median(np.abs(res[inl] - med)))
        thr = (med, max(outlier_mad * mad, 1e-9))
        new = np.abs(res - med) <= thr[1]
        if np.array_equal(new, inl) or new.sum() < _MIN_SAMPLES:
            break
        inl = new
    if n <= max_fit:
        return centre, shape, cond, inl
    # every sample: (p - c)^T M (p - c) = radius^2 on the normalised ellipse (1-D arithmetic)
    d = [pts[:, k] - centre[k] for k in range(pts.shape[1])]
    quad = sum(shape[i, j] * d[i] * d[j] for i in range(len(d)) for j in range(len(d)))
    res_all = np.sqrt(quad) - 1.0
    return centre, shape, cond, np.abs(res_all - thr[0]) <= thr[1]


def _check_quality(where, rel_std, radius, coverage, cov_sec, cov_gyro, ratio, min_cov):
    if not np.isfinite(radius) or radius < _MIN_HORIZONTAL_T:
        raise CalibrationError(
            f"{where}the fitted field radius is {radius * GAUSS_PER_TESLA:.4f} G (< "
            f"{_MIN_HORIZONTAL_T * GAUSS_PER_TESLA:.2f} G): the recording looks stationary or "
            "the magnetometer is not working; record a few full circles"
        )
    gyro_txt = "no gyro" if not np.isfinite(cov_gyro) else f"gyro {cov_gyro:.0f} deg"
    if not coverage >= min_cov:
        raise CalibrationError(
            f"{where}the circles cover only {coverage:.0f} degrees of heading "
            f"(sectors {cov_sec:.0f} deg, {gyro_txt}); at least {min_cov:.0f} deg are "
            "needed: drive at least one full circle (or lower --min-coverage)"
        )
    if ratio > _MAX_AXIS_RATIO:
        raise CalibrationError(
            f"{where}the fitted ellipse has an axis ratio of {ratio:.1f} (> {_MAX_AXIS_RATIO:g}): "
            "a degenerate fit (straight line or partial arc?); drive full circles"
        )
    if rel_std > _MAX_REL_STD:
        raise CalibrationError(
            f"{where}the corrected field radius varies by {100 * rel_std:.0f}% (> "
            f"{100 * _MAX_REL_STD:.0f}%): the points do not lie on an ellipse (stationary or "
            "disturbed recording?)"
        )


def _spread(idx: np.ndarray, k: int = _MAX_FIT) -> np.ndarray:
    """At most ``k`` of ``idx``, evenly spread (for summary statistics)."""
    if idx.size <= k:
        return idx
    return idx[np.linspace(0, idx.size - 1, k).astype(np.int64)]


def _fit_2d(data, finite, stamp, gyro_z, min_cov, outlier_mad, notes, source, where, n_input,
            tilt):
    all_finite = bool(finite.all())
    pts = data[:, :2] if all_finite else data[finite, :2]
    centre, shape, cond, inl = _robust_loop(pts, fit_ellipse, outlier_mad)
    sq, evals, evecs = _sqrtm_sym(shape)
    semi = 1.0 / np.sqrt(evals)  # ascending evals -> semi-axes descending
    r = float(np.sqrt(semi[0] * semi[1]))
    soft = r * sq
    if all_finite:
        used = inl
    else:
        used = np.zeros(finite.shape[0], bool)
        used[np.flatnonzero(finite)[inl]] = True
    used_idx = np.flatnonzero(used)
    # heading coverage of every used sample (1-D arithmetic: fast on millions of samples)
    dx = data[:, 0][used] - centre[0]
    dy = data[:, 1][used] - centre[1]
    ang = np.arctan2(-(soft[1, 0] * dx + soft[1, 1] * dy), soft[0, 0] * dx + soft[0, 1] * dy)
    _, cov_sec = _sector_weights(ang)
    cov_gyro = _gyro_coverage_deg(stamp, gyro_z, used)
    coverage = cov_sec if not np.isfinite(cov_gyro) else min(cov_sec, min(cov_gyro, 360.0))
    # summary figures on (at most 20,000) used samples spread evenly in time
    st = _spread(used_idx)
    raw = data[st]
    corr = (raw[:, :2] - centre) @ soft.T
    rad = np.hypot(corr[:, 0], corr[:, 1])
    rel_std = float(np.std(rad) / np.mean(rad))
    ratio = float(semi.max() / semi.min())
    _check_quality(where, rel_std, float(np.mean(rad)), coverage, cov_sec, cov_gyro, ratio,
                   min_cov)
    major = evecs[:, 0]  # smallest eigenvalue = major axis
    tilt_ang = float(np.arctan2(major[1], major[0]))
    tilt_ang = (tilt_ang + np.pi / 2) % np.pi - np.pi / 2
    raw_h = np.hypot(raw[:, 0], raw[:, 1])
    n_out = int((~inl).sum())
    q = CalibrationQuality(
        radius_rel_std=rel_std,
        radius_t=float(np.mean(rad)),
        coverage_deg=float(coverage),
        coverage_sectors_deg=cov_sec,
        coverage_gyro_deg=cov_gyro,
        field_before_t=float(np.median(np.linalg.norm(raw, axis=1))),
        field_after_t=float(np.median(np.hypot(rad, raw[:, 2]))),
        field_before_std_t=float(np.std(raw_h)),
        field_after_std_t=float(np.std(rad)),
        condition_number=cond,
        axis_ratio=ratio,
        n_used=int(inl.sum()),
        n_outliers=n_out,
        n_input=n_input,
        dip_rad=float("nan"),
    )
    if n_out:
        notes.append(f"{n_out} of {n_input} samples rejected as radius outliers")
    return MagCalibration(
        hard_iron_t=np.asarray(centre, float),
        soft_iron=soft,
        model="2d",
        quality=q,
        ellipse=EllipseParams(np.asarray(centre, float), semi, tilt_ang),
        tilt_compensated=bool(tilt),
        source=source or "fit",
        notes=tuple(notes),
    )


def _fit_3d(data, finite, stamp, gyro_z, min_cov, outlier_mad, notes, source, where, n_input):
    idx = np.flatnonzero(finite)
    pts = data[idx]
    centre, shape, cond, inl = _robust_loop(pts, fit_ellipsoid, outlier_mad)
    sq, evals, _ = _sqrtm_sym(shape)
    semi = 1.0 / np.sqrt(evals)
    r = float(np.prod(semi) ** (1.0 / 3.0))
    soft = r * sq
    corr = (pts - centre) @ soft.T
    rad = np.linalg.norm(corr, axis=1)
    rel_std = float(np.std(rad[inl]) / np.mean(rad[inl]))
    ang = np.arctan2(-corr[inl, 1], corr[inl, 0])
    _, cov_sec = _sector_weights(ang)
    used = np.zeros(finite.shape[0], bool)
    used[idx[inl]] = True
    cov_gyro = _gyro_coverage_deg(stamp, gyro_z, used)
    coverage = cov_sec if not np.isfinite(cov_gyro) else min(cov_sec, min(cov_gyro, 360.0))
    ratio = float(semi.max() / semi.min())
    horiz = np.hypot(corr[inl, 0], corr[inl, 1])
    _check_quality(where, rel_std, float(np.median(horiz)), coverage, cov_sec, cov_gyro, ratio,
                   min_cov)
    # the x-y section of the ellipsoid through its centre, for plots
    m2 = shape[:2, :2]
    e2, v2 = np.linalg.eigh(m2)
    semi2 = 1.0 / np.sqrt(e2)
    tilt_ang = float(np.arctan2(v2[1, 0], v2[0, 0]))
    tilt_ang = (tilt_ang + np.pi / 2) % np.pi - np.pi / 2
    q = CalibrationQuality(
        radius_rel_std=rel_std,
        radius_t=float(np.mean(rad[inl])),
        coverage_deg=float(coverage),
        coverage_sectors_deg=cov_sec,
        coverage_gyro_deg=cov_gyro,
        field_before_t=float(np.median(np.linalg.norm(pts[inl], axis=1))),
        field_after_t=float(np.median(rad[inl])),
        field_before_std_t=float(np.std(np.linalg.norm(pts[inl], axis=1))),
        field_after_std_t=float(np.std(rad[inl])),
        condition_number=cond,
        axis_ratio=ratio,
        n_used=int(inl.sum()),
        n_outliers=int((~inl).sum()),
        n_input=n_input,
        dip_rad=float(np.median(np.arctan2(corr[inl, 2], horiz))),
    )
    if (~inl).sum():
        notes.append(f"{int((~inl).sum())} of {n_input} samples rejected as radius outliers")
    return MagCalibration(
        hard_iron_t=np.asarray(centre, float),
        soft_iron=soft,
        model="3d",
        quality=q,
        ellipse=EllipseParams(np.asarray(centre[:2], float), semi2, tilt_ang),
        tilt_compensated=False,
        source=source or "fit",
        notes=tuple(notes),
    )
