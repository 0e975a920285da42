"""How long to record for a given noise term's uncertainty (:func:`plan_recording`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._deviation import _TERMS, tau_grid
from ._edf import edf_simple
from ._fit import _basis, _sigma
from ._json import _json_float

__all__ = ["RecordingPlan", "plan_recording"]


# --------------------------------------------------------------------------- how long to record

_ALPHA_OF_TERM = np.array([2, 0, -1, -2, -2])  # Q, N, B, K, R -> rate-PSD exponent


@dataclass(frozen=True, eq=False)
class RecordingPlan:
    """Predicted 1-sigma relative uncertainty of each noise term against recording length."""

    durations_s: np.ndarray
    """(D,) recording lengths, s."""
    rel_sigma: dict[str, np.ndarray]
    """Term ('N', 'B', 'K', 'Q', 'R' with a non-zero value) -> (D,) predicted sigma / value."""
    target: float
    """The relative uncertainty asked for (e.g. 0.1)."""
    needed_s: dict[str, float]
    """Term -> shortest recording reaching ``target`` (NaN beyond the longest duration)."""
    rate_hz: float
    """Sample rate assumed, Hz."""

    def to_json(self) -> dict:
        return {
            "target": self.target,
            "rate_hz": self.rate_hz,
            "durations_s": self.durations_s.tolist(),
            "rel_sigma": {k: v.tolist() for k, v in self.rel_sigma.items()},
            "needed_s": {k: _json_float(v) for k, v in self.needed_s.items()},
        }


def plan_recording(
    *,
    rate_hz: float,
    N: float,
    B: float = 0.0,
    K: float = 0.0,
    Q: float = 0.0,
    R: float = 0.0,
    target: float = 0.1,
    durations_s: np.ndarray | None = None,
) -> RecordingPlan:
    """How long a stationary recording must be to measure each term to ``target`` (1 sigma).

    For each duration, the expected octave Allan curve of the noise model (SI values as in
    :class:`NoiseParams`), the EDF of each point for the noise type that dominates there,
    and the same weighted-fit covariance (with the same correlation inflation) as
    :func:`fit_noise` give the uncertainty the fit would report. Durations default to a
    log grid from 1 min to 10 days.
    """
    values = np.array([Q, N, B, K, R], dtype=float)
    if not np.all(np.isfinite(values)) or np.any(values < 0) or not values.any():
        raise ValueError("plan_recording needs finite, non-negative noise terms, at least one > 0")
    durations = (
        np.logspace(math.log10(60.0), math.log10(10 * 86400.0), 60)
        if durations_s is None
        else np.asarray(durations_s, dtype=float)
    )
    active = np.flatnonzero(values > 0)
    c = values[active] ** 2
    rel = np.full((durations.size, active.size), np.nan)
    for i, T in enumerate(durations):
        n = int(T * rate_hz)
        m = tau_grid(n, rate_hz)
        if m.size < 2:
            continue
        tau = m / rate_hz
        A = _basis(tau)[:, active]
        contrib = A * c
        model = contrib.sum(axis=1)
        alpha = _ALPHA_OF_TERM[active][np.argmax(contrib, axis=1)]
        edf = edf_simple(n + 1, m, alpha)
        sd = model * np.sqrt(2.0 / edf)
        rel[i] = _sigma(A, sd) / (2.0 * c)  # sigma(p) / p = sigma(c) / (2 c)
    names = [_TERMS[j] for j in active]
    needed: dict[str, float] = {}
    for k, name in enumerate(names):
        r = rel[:, k]
        ok = np.flatnonzero(np.isfinite(r) & (r <= target))
        if ok.size == 0:
            needed[name] = float("nan")
        elif ok[0] == 0:
            needed[name] = float(durations[0])
        else:
            i = int(ok[0])
            # log-log interpolation between the bracketing durations
            x0, x1 = np.log(durations[i - 1 : i + 1])
            y0, y1 = np.log(r[i - 1 : i + 1]) if np.isfinite(r[i - 1]) else (np.inf, np.log(r[i]))
            frac = 1.0 if not np.isfinite(y0) else (math.log(target) - y0) / (y1 - y0)
            needed[name] = float(np.exp(x0 + frac * (x1 - x0)))
    return RecordingPlan(
        durations_s=durations,
        rel_sigma={name: rel[:, k] for k, name in enumerate(names)},
        target=float(target),
        needed_s=needed,
        rate_hz=float(rate_hz),
    )
