"""Is the recording really stationary? (:func:`check_stationary`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StillCheck", "check_stationary"]


# --------------------------------------------------------------------------- stationarity


@dataclass(frozen=True, eq=False)
class StillCheck:
    """Did the unit stay still? One verdict per window of ``window_s`` seconds."""

    window_s: float
    """Window length, s."""
    start_index: np.ndarray
    """(W,) int: first sample of each window."""
    moving: np.ndarray
    """(W,) bool: the window shows motion (rate or vibration far above the quiet windows)."""
    gyro_std: np.ndarray
    """(W,) rad/s: norm over axes of the per-window gyro standard deviation."""
    accel_std: np.ndarray
    """(W,) m/s^2: norm over axes of the per-window accelerometer standard deviation."""
    still: slice
    """Sample range of the longest run of still windows (empty slice when none)."""

    @property
    def n_moving(self) -> int:
        return int(self.moving.sum())


def check_stationary(
    gyro_b: np.ndarray,
    acc_b: np.ndarray,
    rate_hz: float,
    *,
    window_s: float = 1.0,
    ratio: float = 3.0,
    rate_floor: float = math.radians(1.0),
    tilt_floor: float = 0.15,
) -> StillCheck:
    """Windows where the unit moved, from gyro (N, 3) rad/s and accel (N, 3) m/s^2.

    A window is moving when its gyro or accel scatter is ``ratio`` times that of the
    quiet windows (5th percentile: a recording may be mostly motion), when its mean rate differs from the median by more than
    ``rate_floor`` (1 deg/s), or its mean specific force by more than ``tilt_floor``
    m/s^2 (about 0.9 deg of tilt). Vectorised over windows.
    """
    n = gyro_b.shape[0]
    w = max(int(round(window_s * rate_hz)), 4)
    nw = n // w
    if nw < 1:
        return StillCheck(
            window_s, np.zeros(0, int), np.zeros(0, bool), np.zeros(0), np.zeros(0), slice(0, n)
        )
    g = np.nan_to_num(gyro_b[: nw * w]).reshape(nw, w, -1)
    a = np.nan_to_num(acc_b[: nw * w]).reshape(nw, w, -1)
    gstd = np.linalg.norm(g.std(axis=1), axis=1)
    astd = np.linalg.norm(a.std(axis=1), axis=1)
    gq = np.percentile(gstd, 5)
    aq = np.percentile(astd, 5)
    quiet = (gstd <= ratio * gq) & (astd <= ratio * aq)
    # mean rate and specific force against those of the quiet windows (a recording that is
    # mostly motion must not set the reference)
    gmean = g.mean(axis=1)
    amean = a.mean(axis=1)
    ref = quiet if quiet.any() else np.ones(nw, bool)
    gdev = np.linalg.norm(gmean - np.median(gmean[ref], axis=0), axis=1)
    adev = np.linalg.norm(amean - np.median(amean[ref], axis=0), axis=1)
    moving = (
        ~quiet
        | (gdev > max(rate_floor, 10.0 * gq / math.sqrt(w)))
        | (adev > max(tilt_floor, 10.0 * aq / math.sqrt(w)))
    )
    # longest run of still windows
    still = ~moving
    best = (0, 0)
    if still.any():
        edges = np.diff(np.concatenate([[0], still.astype(np.int8), [0]]))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        j = int(np.argmax(ends - starts))
        best = (int(starts[j]), int(ends[j]))
    lo = best[0] * w
    hi = n if best[1] == nw else best[1] * w
    if best == (0, 0):
        lo = hi = 0
    return StillCheck(window_s, np.arange(nw) * w, moving, gstd, astd, slice(lo, hi))
