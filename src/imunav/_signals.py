"""Small signal helpers shared by the prepared drive and the velocity stages: the nominal
step, a zero-phase low-pass, NaN filling, the cumulative trapezoid (without importing
``scipy.signal`` / ``scipy.integrate``: a second of every command's start-up)."""

from __future__ import annotations

import numpy as np

from ._stats import median as _median
from .filters import butter2_sos, sosfiltfilt2


def _median_dt(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    return _median(dt) if dt.size else 1.0


def _lowpass(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass (identity if the cutoff is above Nyquist)."""
    nyq = 0.5 / dt
    if cutoff_hz <= 0 or cutoff_hz >= nyq or x.shape[0] < 16:
        return x.copy()
    sos = butter2_sos(cutoff_hz / nyq)
    if x.ndim == 1:
        return sosfiltfilt2(sos, x)
    from scipy.signal import sosfiltfilt

    return sosfiltfilt(sos, x, axis=0)


def _fill_nan(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, int]:
    ok = np.isfinite(x)
    bad = int((~ok).sum())
    if bad == 0:
        return x, 0
    if ok.sum() < 2:
        return np.zeros_like(x), bad
    return np.interp(t, t[ok], x[ok]), bad


def cumulative_trapezoid(y: np.ndarray, t: np.ndarray, initial: float = 0.0) -> np.ndarray:
    """``scipy.integrate.cumulative_trapezoid(y, t, initial=0)`` of 1-D arrays with scipy's
    own steps (``cumsum(diff(t) * (y[1:] + y[:-1]) / 2.0)`` after a 0), bit for bit."""
    if initial != 0:
        raise ValueError("initial must be 0")
    y = np.asarray(y)
    t = np.asarray(t)
    if y.shape[0] == 0:
        raise ValueError("At least one point is required along `axis`.")
    res = np.cumsum(np.diff(t) * (y[1:] + y[:-1]) / 2.0)
    return np.concatenate((np.zeros(1, dtype=res.dtype), res))
