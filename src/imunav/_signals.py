"""Small signal helpers shared by the prepared drive and the velocity stages: the nominal
step, a zero-phase low-pass, NaN filling."""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfiltfilt

from ._stats import median as _median


def _median_dt(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    return _median(dt) if dt.size else 1.0


def _lowpass(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass (identity if the cutoff is above Nyquist)."""
    nyq = 0.5 / dt
    if cutoff_hz <= 0 or cutoff_hz >= nyq or x.shape[0] < 16:
        return x.copy()
    sos = butter(2, cutoff_hz / nyq, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _fill_nan(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, int]:
    ok = np.isfinite(x)
    bad = int((~ok).sum())
    if bad == 0:
        return x, 0
    if ok.sum() < 2:
        return np.zeros_like(x), bad
    return np.interp(t, t[ok], x[ok]), bad
