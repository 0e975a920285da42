"""The Allan analysis of a stationary recording (:func:`analyze_stationary`, :class:`AllanAnalysis`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import ImunavError, InsufficientDataError
from ..model import ImuData, estimate_rate, find_gaps
from ..noise import (
    VN100_DATASHEET,
    DatasheetRow,
    ImuNoise,
    compare_with_datasheet,
    datasheet_noise,
    quoted,
)
from ._deviation import _AXES, ONE_SIGMA, AllanResult, allan_deviation
from ._fit import NoiseParams, fit_noise
from ._plan import RecordingPlan, plan_recording
from ._stillness import check_stationary

__all__ = ["AllanAnalysis", "analyze_stationary", "join_imu"]


# --------------------------------------------------------------------------- recording level


@dataclass(frozen=True, eq=False)
class AllanAnalysis:
    """Allan deviation and noise terms of every axis of a stationary recording."""

    source: str
    """The file(s) analysed."""
    rate_hz: float
    """Sample rate used, Hz (median of the stamps)."""
    duration_s: float
    """Length of the analysed (still) segment, s."""
    n_samples: int
    """Samples analysed."""
    segment_s: tuple[float, float]
    """(start, end) of the analysed segment, s since the first sample."""
    curves: dict[str, AllanResult]
    """Sensor ('gyro', 'accel', 'mag') -> (T, 3) result over axes x, y, z."""
    params: tuple[NoiseParams, ...]
    """Noise terms of every analysed sensor axis."""
    bias_compensated: bool
    """The gyro rates were already bias-compensated by the unit (VN-100 $VNYMR)."""
    warnings: tuple[str, ...] = ()
    """Everything the user should know about the result (too short, moved, NaN...)."""
    confidence: float = ONE_SIGMA
    """Confidence level of the curve's intervals."""
    units: dict[str, str] = field(
        default_factory=lambda: {"gyro": "rad/s", "accel": "m/s^2", "mag": "T"}
    )
    """Sensor -> unit of its Allan deviation."""

    def param(self, sensor: str, axis: str) -> NoiseParams:
        for p in self.params:
            if p.sensor == sensor and p.axis == axis:
                return p
        raise KeyError(f"no noise parameters for {sensor} {axis}")

    def imu_noise(
        self,
        *,
        gyro_axis: str = "z",
        accel_axis: str = "x",
        fallback: Literal["datasheet", "upper", "zero"] = "datasheet",
    ) -> ImuNoise:
        """Measured :class:`ImuNoise` for the navigation budget: the yaw gyro (z, FRD, level
        vehicle) and the forward accelerometer (x).

        Terms the recording does not resolve (typically B and K from a short recording) take
        the VN-100 datasheet value (``fallback="datasheet"``, K then 0), their upper bound
        (``"upper"``, pessimistic) or 0 (``"zero"``); each is named in ``unknown``.
        """
        g = self.param("gyro", gyro_axis)
        a = self.param("accel", accel_axis)
        sheet = datasheet_noise()
        unknown: list[str] = []

        def val(p: NoiseParams, name: str, key: str) -> float:
            t = p.terms()[name]
            if t.resolved:
                return t.value
            if fallback == "upper" and np.isfinite(t.upper):
                unknown.append(f"{key} (upper bound)")
                return t.upper
            if fallback == "datasheet" and getattr(sheet, key) > 0:
                unknown.append(f"{key} (datasheet)")
                return float(getattr(sheet, key))
            unknown.append(key)
            return 0.0

        return ImuNoise(
            gyro_N=val(g, "N", "gyro_N"),
            gyro_B=val(g, "B", "gyro_B"),
            gyro_K=val(g, "K", "gyro_K"),
            accel_N=val(a, "N", "accel_N"),
            accel_B=val(a, "B", "accel_B"),
            accel_K=val(a, "K", "accel_K"),
            label=f"measured (gyro {gyro_axis}, accel {accel_axis})",
            unknown=tuple(unknown),
        )

    def recording_plan(
        self, sensor: str = "gyro", axis: str = "z", *, target: float = 0.1
    ) -> RecordingPlan:
        """How long a recording must be to measure each term of ``sensor`` ``axis`` to
        ``target`` (1 sigma): :func:`plan_recording` with the resolved values and the
        VN-100 datasheet value for an unresolved B (gyro, accel). An unresolved K is left
        out: nothing says how small it is (the datasheet gives none)."""
        p = self.param(sensor, axis)
        sheet = datasheet_noise()
        vals: dict[str, float] = {}
        for name in ("N", "B", "K"):
            t = p.terms()[name]
            if t.resolved:
                vals[name] = t.value
            elif name == "B" and sensor in ("gyro", "accel"):
                vals[name] = sheet.gyro_B if sensor == "gyro" else sheet.accel_B
        if "N" not in vals:
            vals["N"] = p.N.upper if np.isfinite(p.N.upper) and p.N.upper > 0 else 0.0
        return plan_recording(rate_hz=self.rate_hz, target=target, **vals)

    def table(self) -> str:
        """Plain-text table of the noise terms in the units people quote."""
        lines = [
            f"Allan deviation of {self.source or 'recording'}: {self.duration_s:.1f} s at "
            f"{self.rate_hz:.4g} Hz ({self.n_samples} samples)",
        ]
        for p in self.params:
            cells = []
            for name in ("N", "B", "K"):
                t = p.terms()[name]
                if p.sensor in ("gyro", "accel", "mag"):
                    f, unit, _, _ = quoted(p.sensor, name, 1.0)
                else:
                    f, unit = 1.0, ""
                if t.resolved:
                    cells.append(f"{name}={t.value * f:.4g}+-{t.sigma * f:.2g} {unit}")
                elif np.isfinite(t.upper):
                    cells.append(f"{name}<{t.upper * f:.3g} {unit}")
                else:
                    cells.append(f"{name}=n/a")
            lines.append(f"  {p.sensor:5} {p.axis}: " + "  ".join(cells))
        if "gyro" in self.curves:
            try:
                plan = self.recording_plan("gyro", "z")
                need = "  ".join(f"{k} {_fmt_duration(v)}" for k, v in plan.needed_s.items())
                lines.append(
                    f"Recording needed for 10 % (1 sigma) on gyro z: {need}"
                    + (
                        ""
                        if "K" in plan.needed_s
                        else "  K: not seen yet (record longer than the curve's minimum)"
                    )
                )
            except ValueError:
                pass
        rows = self.datasheet_rows()
        if rows:
            lines.append(
                "Compared with the VN-100 datasheet (gyro z, accel x, mag median of axes):"
            )
            for row in rows:
                rel = "<" if row.measured_is_upper else " "
                lines.append(
                    f"  {row.quantity:22} {rel}{row.measured:10.4g} vs {row.datasheet:8.4g} "
                    f"{row.unit}  ({'at most ' if row.measured_is_upper else ''}x{row.ratio:.2g})"
                )
        return "\n".join(lines)

    def to_json(self) -> dict:
        """The ``allan.json`` content: per sensor and axis N, B, K (SI), quoted units and
        the curve (tau_s, adev, adev_lo, adev_hi, edf, alpha)."""
        sensors: dict = {}
        for sensor, res in self.curves.items():
            entry: dict = {"unit": self.units.get(sensor, "")}
            for j, ax in enumerate(_AXES[: res.adev.shape[1]]):
                col = res.column(j)
                try:
                    d = self.param(sensor, ax).to_json()
                except KeyError:
                    continue
                d.update(
                    tau_s=col.tau_s.tolist(),
                    adev=col.adev.tolist(),
                    adev_lo=col.adev_lo.tolist(),
                    adev_hi=col.adev_hi.tolist(),
                    edf=col.edf.tolist(),
                    alpha=col.alpha.tolist(),
                )
                entry[ax] = d
            sensors[sensor] = entry
        out = {
            "kind": "allan",
            "source": self.source,
            "rate_hz": self.rate_hz,
            "duration_s": self.duration_s,
            "n_samples": self.n_samples,
            "segment_s": list(self.segment_s),
            "confidence": self.confidence,
            "bias_compensated": self.bias_compensated,
            "warnings": list(self.warnings),
            "sensors": sensors,
        }
        if "gyro" in self.curves and "accel" in self.curves:
            out["datasheet"] = datasheet_noise().to_json()
            out["measured_noise"] = self.imu_noise().to_json()
        out["datasheet_comparison"] = [r.to_json() for r in self.datasheet_rows()]
        plans = {}
        for sensor in ("gyro", "accel"):
            if sensor in self.curves:
                try:
                    plans[sensor] = self.recording_plan(
                        sensor, "z" if sensor == "gyro" else "x"
                    ).to_json()
                except ValueError:
                    continue
        out["recording_plan"] = plans
        return out

    def datasheet_rows(self) -> tuple[DatasheetRow, ...]:
        """Measured against the VN-100 datasheet: gyro z and accel x noise density and bias
        stability (unresolved terms as upper bounds), and the magnetometer noise density
        (median over the axes)."""
        rows: list[DatasheetRow] = []
        if "gyro" in self.curves and "accel" in self.curves:
            rows.extend(compare_with_datasheet(self.imu_noise(fallback="upper")))
        mags = [p for p in self.params if p.sensor == "mag"]
        if mags:
            f = 1e4 * 1e6  # T -> ugauss
            resolved = all(p.N.resolved for p in mags)
            vals = [p.N.value if p.N.resolved else p.N.upper for p in mags]
            m = float(np.median(vals))
            d = VN100_DATASHEET.mag_N
            rows.append(
                DatasheetRow(
                    "mag noise density",
                    m * f,
                    d * f,
                    "ugauss/sqrt(Hz)",
                    m / d,
                    measured_is_upper=not resolved,
                )
            )
        return tuple(rows)

    @classmethod
    def from_json(cls, d: dict) -> AllanAnalysis:
        """Rebuild from :meth:`to_json` output (e.g. ``json.load`` of allan.json)."""
        if d.get("kind") != "allan":
            raise ImunavError(
                'not an allan.json (no "kind": "allan"); pass the file `imunav allan` wrote'
            )
        curves: dict[str, AllanResult] = {}
        params: list[NoiseParams] = []
        units: dict[str, str] = {}
        rate = float(d["rate_hz"])
        for sensor, entry in d["sensors"].items():
            units[sensor] = entry.get("unit", "")
            axes = [a for a in _AXES if a in entry]
            if not axes:
                continue
            cols = [entry[a] for a in axes]
            params.extend(NoiseParams.from_json(c) for c in cols)
            tau = np.asarray(cols[0]["tau_s"], dtype=float)
            m = np.rint(tau * rate).astype(np.int64)
            stack = {
                k: np.column_stack([np.asarray(c[k], dtype=float) for c in cols])
                for k in ("adev", "adev_lo", "adev_hi", "edf")
            }
            curves[sensor] = AllanResult(
                tau_s=tau,
                m=m,
                adev=stack["adev"],
                adev_lo=stack["adev_lo"],
                adev_hi=stack["adev_hi"],
                edf=stack["edf"],
                alpha=np.column_stack([np.asarray(c["alpha"], dtype=np.int64) for c in cols]),
                n_terms=int(d["n_samples"]) + 1 - 2 * m,
                rate_hz=rate,
                n_samples=int(d["n_samples"]),
                confidence=float(d["confidence"]),
            )
        seg = d.get("segment_s", [0.0, float(d["duration_s"])])
        return cls(
            source=d.get("source", ""),
            rate_hz=rate,
            duration_s=float(d["duration_s"]),
            n_samples=int(d["n_samples"]),
            segment_s=(float(seg[0]), float(seg[1])),
            curves=curves,
            params=tuple(params),
            bias_compensated=bool(d.get("bias_compensated", False)),
            warnings=tuple(d.get("warnings", ())),
            confidence=float(d["confidence"]),
            units=units,
        )


def _fill_nan(a: np.ndarray) -> tuple[np.ndarray, int]:
    """Linear interpolation over non-finite samples of each column; count filled."""
    bad = ~np.isfinite(a)
    count = int(bad.any(axis=1).sum())
    if not bad.any():
        return a, 0
    out = a.copy()
    idx = np.arange(a.shape[0])
    for j in range(a.shape[1]):
        b = bad[:, j]
        if b.any() and not b.all():
            out[b, j] = np.interp(idx[b], idx[~b], a[~b, j])
    return out, count


def analyze_stationary(
    imu: ImuData,
    *,
    taus: None | str | np.ndarray = None,
    sensors: tuple[str, ...] = ("gyro", "accel", "mag"),
    confidence: float = ONE_SIGMA,
    still_only: bool = False,
    bias_compensated: bool | None = None,
    source: str = "",
    edf: Literal["simple", "greenhall"] = "simple",
) -> AllanAnalysis:
    """Allan deviation and noise terms of every axis of a stationary IMU recording.

    ``still_only`` keeps only the longest run of still 1-s windows (see
    :func:`check_stationary`); otherwise motion is only warned about. ``bias_compensated``
    says whether the gyro rates were already bias-compensated by the unit; ``None`` infers
    it from the stream (the unit's own yaw/pitch/roll present means VN-100 ``$VNYMR``
    output, whose rates are compensated by its filter).
    """
    n_all = len(imu)
    where = source or "recording"
    if n_all < 64:
        raise InsufficientDataError(
            f"{where}: {n_all} IMU samples; the Allan deviation needs a stationary recording "
            "of at least a few minutes (hours for bias instability)"
        )
    t = np.asarray(imu.stamp_s, dtype=float)
    rate = estimate_rate(t)
    if not np.isfinite(rate) or rate <= 0:
        raise InsufficientDataError(f"{where}: the IMU stamps give no sample rate")
    warnings: list[str] = []

    check = check_stationary(imu.gyro_b, imu.acc_b, rate)
    sel = slice(0, n_all)
    if check.n_moving:
        first = float(check.start_index[np.argmax(check.moving)] / rate)
        if still_only:
            sel = check.still
            if sel.stop - sel.start < 64:
                raise InsufficientDataError(
                    f"{where}: no still segment of at least 64 samples; record with the unit at rest"
                )
            warnings.append(
                f"the unit moved in {check.n_moving} of {check.moving.size} 1-s windows; only the "
                f"longest still segment ({sel.start / rate:.1f}-{sel.stop / rate:.1f} s) is analysed"
            )
        else:
            warnings.append(
                f"the unit moved in {check.n_moving} of {check.moving.size} 1-s windows (first at "
                f"{first:.1f} s): the curve mixes motion with noise; keep only the still part "
                "(--still, or --start/--end)"
            )
    imu = imu.select(sel)
    n = len(imu)
    seg = (float(t[sel.start] - t[0]), float(t[sel.stop - 1] - t[0] + 1.0 / rate))
    t = t[sel]
    duration = n / rate
    breaks = None
    gaps = find_gaps(t)
    if gaps:
        dt = np.diff(t)
        breaks = np.flatnonzero(dt > 3.0 * np.median(dt[dt > 0])) + 1
        total = sum(g[1] for g in gaps)
        seg_len = np.diff(np.concatenate([[0], breaks, [n]]))
        warnings.append(
            f"{len(gaps)} gap(s) in the stamps ({total:.2f} s in all): the curve pools the "
            f"{seg_len.size} gap-free segments (no difference straddles a gap); the longest, "
            f"{seg_len.max() / rate:.0f} s, limits the averaging time"
        )
    if duration < 3600.0:
        warnings.append(
            f"the recording is {duration:.3g} s long: the curve is reliable up to about "
            f"{duration / 10:.2g} s; bias instability (the minimum, often at 10-1000 s for a "
            "MEMS IMU) and rate random walk need 1-3 h of stationary data; N is reliable"
        )
    if bias_compensated is None:
        bias_compensated = imu.ypr is not None
    if bias_compensated and "gyro" in sensors:
        warnings.append(
            "the gyro rates are the VN-100's bias-compensated output ($VNYMR, with its own "
            "yaw/pitch/roll): its filter keeps estimating the gyro bias, so the long-tau curve "
            "describes the filtered rates, not the sensor; bias instability and especially the "
            "rate random walk K are underestimated (record the uncompensated IMU measurements "
            "for the sensor's own K)"
        )

    arrays = {"gyro": imu.gyro_b, "accel": imu.acc_b, "mag": imu.mag_b}
    curves: dict[str, AllanResult] = {}
    params: list[NoiseParams] = []
    for sensor in sensors:
        if sensor not in arrays:
            raise ValueError(f"unknown sensor {sensor!r}; use gyro, accel, mag")
        a = np.asarray(arrays[sensor], dtype=float)
        finite = np.isfinite(a)
        if not finite.any():
            if sensor != "mag":
                warnings.append(f"no {sensor} samples: {sensor} skipped")
            continue
        if not finite.all(axis=0).any() or finite.sum() < 0.5 * a.size:
            warnings.append(f"{sensor}: {int((~finite).sum())} of {a.size} values missing; skipped")
            continue
        a, filled = _fill_nan(a)
        if filled:
            warnings.append(f"{sensor}: {filled} samples with missing values interpolated")
        flat = [ax for j, ax in enumerate(_AXES) if np.ptp(a[:, j]) == 0]
        if flat:
            warnings.append(
                f"{sensor}: axis {', '.join(flat)} never changes (a flat-lined channel or a "
                "placeholder value): no noise can be measured there"
            )
        res = allan_deviation(a, rate, taus, confidence=confidence, breaks=breaks, edf=edf)
        warnings.extend(f"{sensor}: {w}" for w in res.warnings)
        curves[sensor] = res
        for j, ax in enumerate(_AXES):
            p = fit_noise(res, j, sensor=sensor, axis=ax)
            params.append(p)
        if sensor == "gyro" and duration >= 3600.0:
            last = [p for p in params if p.sensor == "gyro" and p.min_is_last]
            if last:
                warnings.append(
                    "gyro: the curve has not turned up by the longest tau on "
                    f"{', '.join(p.axis for p in last)}: B is an upper bound, K is not seen; record longer"
                )
    if not curves:
        raise InsufficientDataError(f"{where}: no gyro, accel or mag samples to analyse")
    return AllanAnalysis(
        source=source,
        rate_hz=float(rate),
        duration_s=float(duration),
        n_samples=n,
        segment_s=seg,
        curves=curves,
        params=tuple(params),
        bias_compensated=bool(bias_compensated),
        warnings=tuple(warnings),
        confidence=confidence,
    )


def join_imu(streams: list[ImuData], names: list[str] | None = None) -> tuple[ImuData, list[str]]:
    """Several IMU streams of one stationary session (e.g. split bags) as one, in time order.

    Streams that overlap in time cannot be pieces of one session: a
    :class:`~imunav.errors.ImunavError` names them. A time gap between pieces stays a gap
    in the stamps, which :func:`analyze_stationary` turns into a break. Optional arrays
    (yaw/pitch/roll, raw stamps) are kept only when every piece has them. Returns the
    joined stream and notes for the user.
    """
    if not streams:
        raise InsufficientDataError("no IMU stream to analyse")
    names = names or [f"stream {i + 1}" for i in range(len(streams))]
    if len(streams) == 1:
        return streams[0], []
    order = sorted(range(len(streams)), key=lambda i: float(streams[i].stamp_s[0]))
    parts = [streams[i] for i in order]
    for a, b, ia, ib in zip(parts[:-1], parts[1:], order[:-1], order[1:], strict=True):
        if float(b.stamp_s[0]) <= float(a.stamp_s[-1]):
            raise ImunavError(
                f"{names[ia]} and {names[ib]} overlap in time: they are not pieces of one "
                "stationary session; analyse them separately"
            )

    def cat(attr: str) -> np.ndarray | None:
        vals = [getattr(p, attr) for p in parts]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    joined = ImuData(
        stamp_s=np.concatenate([p.stamp_s for p in parts]),
        acc_b=np.concatenate([p.acc_b for p in parts]),
        gyro_b=np.concatenate([p.gyro_b for p in parts]),
        mag_b=np.concatenate([p.mag_b for p in parts]),
        ypr=cat("ypr"),
        header_stamp_ns=cat("header_stamp_ns"),
        receive_stamp_ns=cat("receive_stamp_ns"),
    )
    gaps = [float(b.stamp_s[0] - a.stamp_s[-1]) for a, b in zip(parts[:-1], parts[1:], strict=True)]
    notes = [
        f"{len(parts)} IMU recordings joined in time order ({', '.join(names[i] for i in order)}); "
        f"time between them {', '.join(f'{g:.3g} s' for g in gaps)}"
    ]
    return joined, notes


def _fmt_duration(t: float) -> str:
    if not np.isfinite(t):
        return "> 10 days"
    if t <= 60.0:
        return "<= 1 min"
    if t < 120:
        return f"{t:.0f} s"
    if t < 7200:
        return f"{t / 60:.0f} min"
    return f"{t / 3600:.1f} h"


