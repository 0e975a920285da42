"""Equivalent degrees of freedom of an Allan variance: the simple formula and Greenhall's algorithm."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["edf_simple", "edf_greenhall"]


def edf_simple(n_phase: int, m: np.ndarray | int, alpha: np.ndarray | int) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping ADEV, NIST SP 1065 Table 5.

    ``n_phase`` is the number of phase points (rate samples + 1), ``m`` the averaging
    factor, ``alpha`` the power-law exponent of the rate PSD (2, 1, 0, -1, -2; others are
    clipped to that range). Vectorised over ``m`` and ``alpha``; never below 1.

    Flicker rate noise at m = 1 uses ``2 (N-2)^2 / (2.3 N - 4.9)`` (the square is in
    SP 1065; allantools 2019.9 ``edf_simple`` drops it and returns about 0.9 whatever N;
    a Monte-Carlo estimate, 2 E[avar]^2 / Var[avar], agrees with the squared form).
    """
    n = float(n_phase)
    m = np.asarray(m, dtype=float)
    a = np.clip(np.rint(np.asarray(alpha, dtype=float)), -2, 2)
    m, a = np.broadcast_arrays(m, a)
    with np.errstate(all="ignore"):
        wpm = (n + 1) * (n - 2 * m) / (2 * (n - m))
        la = np.log((n - 1) / (2 * m))
        lb = np.log((2 * m + 1) * (n - 1) / 4)
        fpm = np.exp(np.sqrt(np.clip(la * lb, 0, None)))
        wfm = (3 * (n - 1) / (2 * m) - 2 * (n - 2) / n) * (4 * m**2 / (4 * m**2 + 5))
        ffm = np.where(m == 1, 2 * (n - 2) ** 2 / (2.3 * n - 4.9), 5 * n**2 / (4 * m * (n + 3 * m)))
        rwfm = (n - 2) / (m * (n - 3) ** 2) * ((n - 1) ** 2 - 3 * m * (n - 1) + 4 * m**2)
    edf = np.select([a == 2, a == 1, a == 0, a == -1], [wpm, fpm, wfm, ffm], rwfm)
    edf = np.where(np.isfinite(edf), edf, 1.0)
    return np.maximum(edf, 1.0)


# Greenhall & Riley, "Uncertainty of stability variances based on finite differences"
# (PTTI 2003): the EDF of the overlapping Allan variance (d = 2, filter factor F = m,
# stride factor S = m) of power-law noise, from the autocovariance of the second
# differences; large-J cases by the paper's fitted tables (Table 2, Table 3 row d = 2).
_GH_TABLE2 = {
    2: (35.0 / 18.0, 1.0),
    1: (790.0, 410.0),
    0: (2.0 / 3.0, 1.0 / 3.0),
    -1: (0.852, 0.375),
    -2: (1.079, 0.368),
}
_GH_TABLE3 = (15.23, 12.0)
_GH_JMAX = 100


def _gh_sw(t: np.ndarray, alpha: int) -> np.ndarray:
    """Greenhall's generalised autocovariance sw(t) of power-law noise (eq. 7)."""
    a = np.abs(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.where(a > 0, np.log(np.where(a > 0, a, 1.0)), 0.0)
    if alpha == 2:
        return -a
    if alpha == 1:
        return t**2 * lg
    if alpha == 0:
        return a**3
    if alpha == -1:
        return t**4 * lg
    if alpha == -2:
        return a**5
    if alpha == -3:
        return t**6 * lg
    if alpha == -4:
        return a**7
    raise ValueError(alpha)


def _gh_sz(t: np.ndarray, F: float, alpha: int) -> np.ndarray:
    """sz(t) for d = 2: the second difference (6, -4, -4, 1, 1) of sx (eqs. 8-9)."""

    def sx(u: np.ndarray) -> np.ndarray:
        if math.isinf(F):
            return _gh_sw(u, alpha + 2)
        return F**2 * (
            2.0 * _gh_sw(u, alpha) - _gh_sw(u - 1.0 / F, alpha) - _gh_sw(u + 1.0 / F, alpha)
        )

    return 6.0 * sx(t) - 4.0 * (sx(t - 1.0) + sx(t + 1.0)) + sx(t - 2.0) + sx(t + 2.0)


def _gh_basic_sum(J: int, M: float, S: float, F: float, alpha: int) -> float:
    """Eq. 10: sz(0)^2 + (1 - J/M) sz(J/S)^2 + 2 sum_{j<J} (1 - j/M) sz(j/S)^2."""
    j = np.arange(1, J, dtype=float)
    first = _gh_sz(np.array([0.0]), F, alpha)[0] ** 2
    last = (1.0 - J / M) * _gh_sz(np.array([J / S]), F, alpha)[0] ** 2
    mid = float(np.sum(2.0 * (1.0 - j / M) * _gh_sz(j / S, F, alpha) ** 2))
    return float(first + last + mid)


def _edf_greenhall_one(n_phase: int, m: int, alpha: int) -> float:
    """Greenhall EDF of one overlapping-ADEV point (NaN where the algorithm has no case)."""
    d = 2
    M = float(n_phase - 2 * m)  # number of second differences
    if M < 1:
        return float("nan")
    S = float(m)
    J = int(min(M, (d + 1) * S))
    r = M / S
    if alpha <= 0:
        if J <= _GH_JMAX:
            Fp = float(m) if m * (d + 1) <= _GH_JMAX else math.inf
            s0 = _gh_sz(np.array([0.0]), Fp, alpha)[0]
            return s0**2 * M / _gh_basic_sum(J, M, S, Fp, alpha)
        a0, a1 = _GH_TABLE2[alpha]
        if r > d + 1:
            return r / (a0 - a1 / r)
        mp = _GH_JMAX / r
        s0 = _gh_sz(np.array([0.0]), math.inf, alpha)[0]
        return s0**2 * _GH_JMAX / _gh_basic_sum(_GH_JMAX, _GH_JMAX, mp, math.inf, alpha)
    if alpha == 1:
        if J <= _GH_JMAX:
            s0 = _gh_sz(np.array([0.0]), float(m), 1)[0]
            return s0**2 * M / _gh_basic_sum(J, M, S, float(m), 1)
        b0, b1 = _GH_TABLE3
        if r > d + 1:
            a0, a1 = _GH_TABLE2[1]
            return (b0 + b1 * math.log(m)) ** 2 * r / (a0 - a1 / r)
        mp = _GH_JMAX / r
        return (
            (b0 + b1 * math.log(m)) ** 2 * _GH_JMAX / _gh_basic_sum(_GH_JMAX, _GH_JMAX, mp, mp, 1)
        )
    # alpha == 2 (white phase): closed form for r > d
    if math.ceil(r) <= d:
        return float("nan")
    a0 = math.comb(4 * d, 2 * d) / math.comb(2 * d, d) ** 2
    return M / (a0 - (d / 2.0) / r)


def edf_greenhall(n_phase: int, m: np.ndarray | int, alpha: np.ndarray | int) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping ADEV by Greenhall's algorithm.

    Same arguments as :func:`edf_simple`. Where the algorithm has no case (white phase
    noise at the longest taus) the simple formula is used. Never below 1.
    """
    m_arr, a_arr = np.broadcast_arrays(np.asarray(m), np.clip(np.rint(np.asarray(alpha)), -2, 2))
    out = np.empty(m_arr.shape, dtype=float)
    cache: dict[tuple[int, int], float] = {}
    for idx in np.ndindex(m_arr.shape):
        key = (int(m_arr[idx]), int(a_arr[idx]))
        if key not in cache:
            cache[key] = _edf_greenhall_one(int(n_phase), *key)
        out[idx] = cache[key]
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = edf_simple(n_phase, m_arr[bad], a_arr[bad])
    return np.maximum(out, 1.0)
