"""Noise identification by the lag-1 autocorrelation (Riley and Greenhall)."""

from __future__ import annotations

import numpy as np

from .._jit import F8_1D, I8, kernel

__all__ = ["noise_id_lag1"]


@kernel(F8_1D, I8, nogil=True)
def _noise_id_kernel(z_in: np.ndarray, dmax: int) -> tuple[int, float]:
    """Lag-1 noise identification of block averages (see :func:`noise_id_lag1`), compiled:
    linear detrend, then lag-1 autocorrelation r1, differencing while delta >= 0.25."""
    z = z_in.copy()
    n = z.shape[0]
    kbar = (n - 1) / 2.0
    zbar = 0.0
    for i in range(n):
        zbar += z[i]
    zbar /= n
    sxy = 0.0
    sxx = 0.0
    for i in range(n):
        sxy += (i - kbar) * (z[i] - zbar)
        sxx += (i - kbar) * (i - kbar)
    slope = sxy / sxx if sxx > 0 else 0.0
    for i in range(n):
        z[i] = z[i] - zbar - slope * (i - kbar)
    d = 0
    while True:
        mu = 0.0
        for i in range(n):
            mu += z[i]
        mu /= n
        num = 0.0
        den = 0.0
        for i in range(n):
            den += (z[i] - mu) * (z[i] - mu)
        for i in range(n - 1):
            num += (z[i] - mu) * (z[i + 1] - mu)
        r1 = num / den if den > 0 else 0.0
        rho = r1 / (1.0 + r1) if r1 > -1.0 else -1.0
        if rho < 0.25 or d >= dmax or n < 3:
            alpha = -2.0 * (rho + d)
            alpha_int = int(-np.round(2.0 * rho) - 2 * d)
            return min(max(alpha_int, -2), 2), alpha
        for i in range(n - 1):
            z[i] = z[i + 1] - z[i]
        n -= 1
        d += 1


def _noise_id_blocks(z: np.ndarray, dmax: int) -> tuple[int, float]:
    a, f = _noise_id_kernel(np.ascontiguousarray(z, dtype=np.float64), dmax)
    return int(a), float(f)


def noise_id_lag1(y: np.ndarray, m: int, *, dmax: int = 2) -> tuple[int, float] | None:
    """Power-law noise type of rate data ``y`` (N,) at averaging factor ``m``.

    Lag-1 autocorrelation method (Riley & Greenhall, "Power law noise identification using
    the lag 1 autocorrelation", 2004) on frequency (rate) data: average in blocks of m,
    remove a linear trend, difference until delta = r1 / (1 + r1) < 0.25, alpha =
    -2 (delta + d). Returns (alpha rounded, alpha) or None with fewer than 32 blocks.
    """
    y = np.asarray(y, dtype=float)
    blocks = y.shape[0] // m
    if blocks < 32:
        return None
    z = y[: blocks * m].reshape(blocks, m).mean(axis=1)
    return _noise_id_blocks(z, dmax)
