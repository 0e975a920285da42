"""The Allan deviation plot (:func:`plot_allan`)."""

from __future__ import annotations

import math

import numpy as np

from ..noise import (
    datasheet_noise,
)
from ._analysis import AllanAnalysis
from ._deviation import _AXES, BIAS_FACTOR

__all__ = ["plot_allan"]


# --------------------------------------------------------------------------- plots

_PLOT_SCALE = {
    # sensor -> (factor from SI, unit on the plot): units where the datasheet is read directly
    "gyro": (180.0 / math.pi, "deg/s"),
    "accel": (1e3 / 9.80665, "mg"),
    "mag": (1e9, "nT"),
}


def plot_allan(
    ax,
    analysis: AllanAnalysis,
    sensor: str,
    *,
    lines: bool = True,
    datasheet: bool = True,
) -> None:
    """Log-log Allan deviation of one sensor's axes on ``ax``, with confidence bands, the
    fitted N / B / K slope lines and (gyro, accel) the VN-100 datasheet noise density."""
    res = analysis.curves[sensor]
    f, unit = _PLOT_SCALE.get(sensor, (1.0, analysis.units.get(sensor, "")))
    tau = res.tau_s
    colors = ("tab:red", "tab:green", "tab:blue")
    for j, axis in enumerate(_AXES[: res.adev.shape[1]]):
        col = res.column(j)
        c = colors[j % 3]
        ax.loglog(tau, col.adev * f, "o-", color=c, ms=3, lw=1.2, label=f"{axis}")
        ax.fill_between(tau, col.adev_lo * f, col.adev_hi * f, color=c, alpha=0.15, lw=0)
        if not lines:
            continue
        try:
            p = analysis.param(sensor, axis)
        except KeyError:
            continue
        tt = np.logspace(np.log10(tau[0]), np.log10(tau[-1]), 100)
        ax.loglog(tt, p.model_adev(tt) * f, "-", color=c, lw=0.6, alpha=0.7)
        if p.N.value > 0:
            ax.loglog(tt, p.N.value / np.sqrt(tt) * f, ":", color=c, lw=0.8)
        if p.B.value > 0:
            ax.loglog(tt, np.full_like(tt, BIAS_FACTOR * p.B.value * f), "--", color=c, lw=0.8)
        if p.K.value > 0:
            ax.loglog(tt, p.K.value * np.sqrt(tt / 3.0) * f, "-.", color=c, lw=0.8)
    if datasheet and sensor in ("gyro", "accel"):
        sheet = datasheet_noise()
        nd = sheet.gyro_N if sensor == "gyro" else sheet.accel_N
        ax.loglog(
            tau,
            nd / np.sqrt(tau) * f,
            color="k",
            lw=0.8,
            alpha=0.6,
            label="VN-100 datasheet noise density",
        )
    ax.set_xlabel("averaging time tau [s]")
    ax.set_ylabel(f"Allan deviation [{unit}]")
    title = {"gyro": "Gyroscope", "accel": "Accelerometer", "mag": "Magnetometer"}.get(
        sensor, sensor
    )
    ax.set_title(f"{title}: overlapping Allan deviation ({analysis.confidence:.0%} band)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(
        fontsize="small",
        title="fit: thin; dotted N, dashed 0.664 B, dash-dot K",
        title_fontsize="x-small",
    )
