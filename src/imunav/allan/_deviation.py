"""The Allan deviation curve with its confidence intervals (:func:`allan_deviation`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.special import gammaincinv

from .._jit import F8_1D, I8_1D, kernel
from ..errors import ImunavError, InsufficientDataError
from ._edf import edf_greenhall, edf_simple
from ._noise_id import _noise_id_blocks

__all__ = ["AllanResult", "allan_deviation", "tau_grid", "ONE_SIGMA", "BIAS_FACTOR"]


ONE_SIGMA = 0.682689492137086
"""Confidence level of a 1-sigma interval."""
BIAS_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
"""0.664: the flat Allan deviation of flicker rate noise with two-sided PSD B^2/(2 pi f)."""

Sensor = Literal["gyro", "accel", "mag"]
_AXES = ("x", "y", "z")
_TERMS = ("Q", "N", "B", "K", "R")


# --------------------------------------------------------------------------- the curve


@dataclass(frozen=True, eq=False)
class AllanResult:
    """Overlapping Allan deviation of k columns at T averaging times.

    Arrays over columns have shape (T,) when the input was 1-D and (T, k) when it was
    (N, k). Units: those of the input (e.g. rad/s for gyro data).
    """

    tau_s: np.ndarray
    """(T,) averaging times, s (multiples of the sample period)."""
    m: np.ndarray
    """(T,) int: averaging factors, tau = m / rate_hz."""
    adev: np.ndarray
    """(T,) or (T, k): overlapping Allan deviation, input units."""
    adev_lo: np.ndarray
    """(T,) or (T, k): lower bound of the ``confidence`` interval (chi-squared, EDF)."""
    adev_hi: np.ndarray
    """(T,) or (T, k): upper bound of the ``confidence`` interval."""
    edf: np.ndarray
    """(T,) or (T, k): equivalent degrees of freedom (NIST SP 1065 Table 5 by default)."""
    alpha: np.ndarray
    """(T,) or (T, k) int: power-law noise type used for the EDF (exponent of the rate
    PSD: 2 white phase / quantisation, 0 white rate, -1 flicker, -2 random walk)."""
    n_terms: np.ndarray
    """(T,) int: number of second differences averaged (N + 1 - 2 m)."""
    rate_hz: float
    """Sample rate, Hz."""
    n_samples: int
    """Number of rate samples N."""
    confidence: float
    """Confidence level of adev_lo / adev_hi (0.683 = 1 sigma)."""
    warnings: tuple[str, ...] = ()
    """What was dropped or assumed (e.g. taus too long for the recording)."""

    def column(self, j: int) -> AllanResult:
        """The result of column ``j`` alone (1-D arrays)."""
        if self.adev.ndim == 1:
            if j != 0:
                raise IndexError(j)
            return self
        return AllanResult(
            tau_s=self.tau_s,
            m=self.m,
            adev=self.adev[:, j],
            adev_lo=self.adev_lo[:, j],
            adev_hi=self.adev_hi[:, j],
            edf=self.edf[:, j],
            alpha=self.alpha[:, j],
            n_terms=self.n_terms,
            rate_hz=self.rate_hz,
            n_samples=self.n_samples,
            confidence=self.confidence,
            warnings=self.warnings,
        )


def tau_grid(n_samples: int, rate_hz: float, taus: None | str | np.ndarray = None) -> np.ndarray:
    """Averaging factors m (sorted, unique, 1 <= m <= N/2) for ``taus``.

    ``None`` or ``"octave"``: m = 1, 2, 4, ... ; ``"decade"``: 1, 2, 5, 10, 20, 50, ...;
    ``"dense"``: about 10 per decade; an array: averaging times in seconds, rounded to
    the nearest multiple of the sample period (those beyond N/2 samples are dropped).
    """
    m_max = n_samples // 2
    if m_max < 1:
        return np.zeros(0, dtype=np.int64)
    if taus is None or (isinstance(taus, str) and taus == "octave"):
        m = 2 ** np.arange(int(math.floor(math.log2(m_max))) + 1)
    elif isinstance(taus, str) and taus == "decade":
        dec = 10 ** np.arange(int(math.floor(math.log10(m_max))) + 1)
        m = np.concatenate([dec, 2 * dec, 5 * dec])
    elif isinstance(taus, str) and taus == "dense":
        m = np.unique(np.round(np.logspace(0, math.log10(m_max), int(10 * math.log10(m_max)) + 2)))
    elif isinstance(taus, str):
        raise ValueError(
            f"taus must be None, 'octave', 'decade', 'dense' or an array, got {taus!r}"
        )
    else:
        t = np.asarray(taus, dtype=float).ravel()
        m = np.round(t * rate_hz)
    m = np.unique(np.asarray(m, dtype=np.int64))
    return m[(m >= 1) & (m <= m_max)]


@kernel(F8_1D, I8_1D, nogil=True)
def _second_difference_sums(theta: np.ndarray, m: np.ndarray) -> np.ndarray:
    """sum_i (theta[i+2m] - 2 theta[i+m] + theta[i])^2 for each m: one fused pass per tau,
    no temporaries (numba)."""
    out = np.empty(m.shape[0])
    for t in range(m.shape[0]):
        mi = m[t]
        acc = 0.0
        for i in range(theta.shape[0] - 2 * mi):
            d = theta[i + 2 * mi] - 2.0 * theta[i + mi] + theta[i]
            acc += d * d
        out[t] = acc
    return out


def _chi2_ppf(q: float, dof: np.ndarray) -> np.ndarray:
    """``scipy.stats.chi2.ppf(q, dof)`` for 0 < q < 1: the same special function
    (``2 gammaincinv(dof / 2, q)``, the same bits; NaN where ``dof <= 0``) without importing
    ``scipy.stats``, half a second of every ``imunav allan``."""
    dof = np.asarray(dof, float)
    with np.errstate(invalid="ignore"):
        return np.where(dof > 0, 2.0 * gammaincinv(dof / 2.0, q), np.nan)


def allan_deviation(
    x: np.ndarray,
    rate_hz: float,
    taus: None | str | np.ndarray = None,
    *,
    confidence: float = ONE_SIGMA,
    alpha: int | None = None,
    breaks: np.ndarray | None = None,
    edf: Literal["simple", "greenhall"] = "simple",
) -> AllanResult:
    """Overlapping Allan deviation of rate samples ``x`` (N,) or (N, k) sampled at ``rate_hz``.

    sigma^2(tau) = 1 / (2 tau^2 (N + 1 - 2m)) * sum_i (theta[i+2m] - 2 theta[i+m] +
    theta[i])^2 with theta the cumulative sum of (x - mean) / rate_hz (one leading zero):
    the same definition as ``allantools.oadev(x, rate, data_type="freq")``. Each tau costs
    one compiled pass. ``taus``: see :func:`tau_grid`. The noise type for the EDF is
    identified at each tau (or forced with ``alpha``, e.g. 0 for white noise); the EDF is
    from the simple formulas (:func:`edf_simple`, default: in our Monte-Carlo runs they
    match the true EDF of discrete data best, within 3 % at short tau) or Greenhall's
    algorithm (:func:`edf_greenhall`, as Stable32 does; up to 25 % off at m = 1).

    ``breaks``: sample indices where a new contiguous segment starts (after a gap in the
    stamps). The second differences never straddle a break: the sums and counts of all
    segments long enough for a tau are pooled, and their EDFs add.
    """
    arr = np.asarray(x, dtype=float)
    one_d = arr.ndim == 1
    if one_d:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"x must be (N,) or (N, k), got shape {np.shape(x)}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
    n, k = arr.shape
    if n < 3:
        raise InsufficientDataError(f"{n} samples: the Allan deviation needs at least 3")
    bad = int((~np.isfinite(arr)).sum())
    if bad:
        raise ImunavError(
            f"{bad} non-finite samples in the rate data: fill or drop them before the Allan "
            "deviation (analyze_stationary interpolates isolated ones)"
        )
    cuts = np.unique(np.asarray([] if breaks is None else breaks, dtype=np.int64))
    cuts = cuts[(cuts > 0) & (cuts < n)]
    edges = np.concatenate([[0], cuts, [n]])
    segs = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    longest = max(b - a for a, b in segs)
    warnings: list[str] = []
    m = tau_grid(longest, rate_hz, taus)
    if taus is not None and not isinstance(taus, str):
        asked = np.asarray(taus, dtype=float).ravel()
        too_long = asked[np.round(asked * rate_hz) > longest // 2]
        if too_long.size:
            span = "recording" if len(segs) == 1 else "longest gap-free segment"
            warnings.append(
                f"{too_long.size} averaging time(s) up to {too_long.max():g} s dropped: the "
                f"{span} ({longest / rate_hz:.1f} s) allows at most "
                f"{longest // 2 / rate_hz:.1f} s (half its length); record at least "
                f"{2 * too_long.max():.0f} s, better {10 * too_long.max():.0f} s for a useful "
                "confidence"
            )
    if m.size == 0:
        raise InsufficientDataError(f"{n} samples: no averaging time fits in the recording")

    # One column at a time (its phase fits in cache far better than all k at once). The
    # mean is removed first so the cumulative sum stays small: a large bias would otherwise
    # cost precision in the second differences (which cancel any constant rate exactly).
    tau = m / rate_hz
    n_terms = np.zeros(m.size, dtype=np.int64)
    for a, b in segs:
        n_terms += np.maximum(b - a + 1 - 2 * m, 0)
    sums = np.zeros((m.size, k))
    alphas = np.zeros((m.size, k), dtype=np.int64)
    theta = np.zeros(longest + 1)
    a_long = next(a for a, b in segs if b - a == longest)
    for j in range(k):
        col = arr[:, j]
        mean = col.mean()
        for a, b in segs:
            L = b - a
            fit = m <= L // 2
            if not fit.any():
                continue
            th = theta[: L + 1]
            np.cumsum(col[a:b] - mean, out=th[1:])
            th /= rate_hz
            sums[fit, j] += _second_difference_sums(th, m[fit])
            if a != a_long or alpha is not None:
                continue
            last = 0
            for i, mi in enumerate(m):
                # block averages from the phase: (theta[(b+1)m] - theta[bm]) / tau; at most
                # 2^16 blocks (r1 then has a standard error of 0.004)
                blocks = min(L // int(mi), 65536)
                if blocks >= 32:
                    z = np.diff(th[: blocks * mi + 1 : mi]) / tau[i]
                    last = _noise_id_blocks(z, 2)[0]
                alphas[i, j] = last
    if alpha is not None:
        alphas[:] = int(np.clip(alpha, -2, 2))
    avar = sums / (2.0 * tau[:, None] ** 2 * n_terms[:, None])
    adev = np.sqrt(avar)

    if edf not in ("greenhall", "simple"):
        raise ValueError(f"edf must be 'greenhall' or 'simple', got {edf!r}")
    edf_fun = edf_greenhall if edf == "greenhall" else edf_simple
    dof = np.zeros((m.size, k))
    for a, b in segs:
        L = b - a
        fit = m <= L // 2
        if fit.any():
            dof[fit] += edf_fun(L + 1, m[fit, None], alphas[fit])
    lo_q = _chi2_ppf(0.5 + confidence / 2.0, dof)
    hi_q = _chi2_ppf(0.5 - confidence / 2.0, dof)
    adev_lo = adev * np.sqrt(dof / lo_q)
    adev_hi = adev * np.sqrt(dof / hi_q)

    def out(a: np.ndarray) -> np.ndarray:
        return a[:, 0] if one_d else a

    return AllanResult(
        tau_s=tau,
        m=m,
        adev=out(adev),
        adev_lo=out(adev_lo),
        adev_hi=out(adev_hi),
        edf=out(dof),
        alpha=out(alphas),
        n_terms=n_terms,
        rate_hz=float(rate_hz),
        n_samples=n,
        confidence=float(confidence),
        warnings=tuple(warnings),
    )
