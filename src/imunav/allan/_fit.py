"""The noise terms (Q, N, B, K, R) fitted to an Allan variance (:func:`fit_noise`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InsufficientDataError
from ..noise import (
    quoted,
)
from ._deviation import _TERMS, BIAS_FACTOR, AllanResult
from ._json import _from_json_float, _json_float

__all__ = ["NoiseTerm", "NoiseParams", "fit_noise"]


# --------------------------------------------------------------------------- noise terms


@dataclass(frozen=True)
class NoiseTerm:
    """One noise coefficient with its uncertainty (SI; see :mod:`imunav.noise` for units)."""

    value: float
    """Best estimate (0 when the fit finds no such term)."""
    sigma: float
    """1-sigma uncertainty of ``value`` (NaN when the term is not resolved)."""
    resolved: bool
    """True when the term is visible in the curve (value above twice its uncertainty)."""
    upper: float
    """Upper bound (value + 2 sigma of the variance coefficient): quote this when not resolved."""
    dominates_s: tuple[float, float] | None
    """(first, last) tau in s where this term is the largest in the fitted model, or None."""

    def to_json(self) -> dict:
        f = _json_float
        return {
            "value": f(self.value),
            "sigma": f(self.sigma),
            "resolved": self.resolved,
            "upper": f(self.upper),
            "dominates_s": None if self.dominates_s is None else [f(x) for x in self.dominates_s],
        }

    @classmethod
    def from_json(cls, d: dict) -> NoiseTerm:
        dom = d.get("dominates_s")
        return cls(
            value=_from_json_float(d["value"]),
            sigma=_from_json_float(d["sigma"]),
            resolved=bool(d["resolved"]),
            upper=_from_json_float(d["upper"]),
            dominates_s=None if dom is None else (float(dom[0]), float(dom[1])),
        )


@dataclass(frozen=True)
class NoiseParams:
    """The IEEE 952 noise terms of one axis, SI.

    Gyro: N rad/s/sqrt(Hz), B rad/s, K rad/s^2/sqrt(Hz), Q rad, R rad/s^2.
    Accel: N m/s^2/sqrt(Hz), B m/s^2, K m/s^3/sqrt(Hz), Q m/s, R m/s^3.
    Mag: N T/sqrt(Hz), B T, K T/s/sqrt(Hz), Q T s, R T/s.
    """

    sensor: str
    """'gyro', 'accel', 'mag' (or any label for raw arrays)."""
    axis: str
    """'x', 'y', 'z' (body frame FRD)."""
    N: NoiseTerm
    """Random walk (white noise): Allan deviation N / sqrt(tau); N = adev at tau = 1 s."""
    B: NoiseTerm
    """Bias instability: flat Allan deviation 0.664 B (flicker PSD B^2 / (2 pi f))."""
    K: NoiseTerm
    """Rate random walk: Allan deviation K sqrt(tau / 3); K = adev at tau = 3 s."""
    Q: NoiseTerm
    """Quantisation: Allan deviation sqrt(3) Q / tau."""
    R: NoiseTerm
    """Rate ramp: Allan deviation R tau / sqrt(2)."""
    tau_min_s: float
    """Averaging time of the curve's minimum, s."""
    adev_min: float
    """The curve's minimum (adev_min / 0.664 is the classic read-off of B)."""
    min_is_last: bool
    """The minimum is at the longest tau: the curve did not turn up, B is an upper bound
    and K is not seen (record longer)."""

    def terms(self) -> dict[str, NoiseTerm]:
        return {"N": self.N, "B": self.B, "K": self.K, "Q": self.Q, "R": self.R}

    def model_adev(self, tau_s: np.ndarray) -> np.ndarray:
        """The fitted Allan deviation at ``tau_s``."""
        c = np.array([self.Q.value, self.N.value, self.B.value, self.K.value, self.R.value]) ** 2
        return np.sqrt(_basis(np.asarray(tau_s, dtype=float)) @ c)

    def to_json(self) -> dict:
        d: dict = {"sensor": self.sensor, "axis": self.axis}
        # flat keys: the value only where the curve resolves the term (null otherwise,
        # never a misleading 0), its sigma, and the upper bound that always holds
        for name, term in self.terms().items():
            d[name] = _json_float(term.value) if term.resolved else None
            d[f"{name}_sigma"] = _json_float(term.sigma) if term.resolved else None
            d[f"{name}_upper"] = _json_float(term.upper)
            d[f"{name}_term"] = term.to_json()
            if self.sensor in ("gyro", "accel", "mag"):
                qv, qu, _, su = quoted(self.sensor, name, term.value)
                qup = quoted(self.sensor, name, term.upper)[0]
                d[f"{name}_quoted"] = {
                    "value": _json_float(qv) if term.resolved else None,
                    "upper": _json_float(qup),
                    "unit": qu,
                }
                d[f"{name}_unit"] = su
        if self.sensor in ("gyro", "accel", "mag") and self.N.resolved:
            nv, nu, _, _ = quoted(self.sensor, "ND", self.N.value)
            d["noise_density"] = {"value": _json_float(nv), "unit": nu}
        d["tau_min_s"] = _json_float(self.tau_min_s)
        d["adev_min"] = _json_float(self.adev_min)
        d["B_from_min"] = _json_float(self.adev_min / BIAS_FACTOR)
        d["min_is_last"] = self.min_is_last
        return d

    @classmethod
    def from_json(cls, d: dict) -> NoiseParams:
        return cls(
            sensor=d["sensor"],
            axis=d["axis"],
            **{n: NoiseTerm.from_json(d[f"{n}_term"]) for n in ("N", "B", "K", "Q", "R")},
            tau_min_s=_from_json_float(d["tau_min_s"]),
            adev_min=_from_json_float(d["adev_min"]),
            min_is_last=bool(d["min_is_last"]),
        )


def _basis(tau: np.ndarray) -> np.ndarray:
    """(T, 5) Allan-variance basis of Q^2, N^2, B^2, K^2, R^2 (IEEE Std 952 Annex C)."""
    return np.column_stack(
        [3.0 / tau**2, 1.0 / tau, np.full_like(tau, BIAS_FACTOR**2), tau / 3.0, tau**2 / 2.0]
    )


def _scaled(A: np.ndarray, sd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Aw = A / sd[:, None]
    scale = np.linalg.norm(Aw, axis=0)
    scale[scale == 0] = 1.0
    return Aw / scale, scale


def _nnls(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """``argmin ||A x - b||`` subject to ``x >= 0`` and the residual norm, for the few
    columns (at most five noise terms) of the Allan fit: Lawson and Hanson's active-set
    algorithm (the one ``scipy.optimize.nnls`` runs; ``tests/test_allan.py`` compares the
    two), a loop over active-set changes, not over samples. Our own because importing
    ``scipy.optimize`` for it cost a quarter of a second of every ``imunav allan``.
    """
    A = np.asarray(A, float)
    b = np.asarray(b, float)
    n = A.shape[1]
    x = np.zeros(n)
    passive = np.zeros(n, bool)
    tol = 10.0 * np.finfo(float).eps * max(float(np.abs(A).sum(axis=0).max(initial=0.0)), 1.0) \
        * max(A.shape)
    for _ in range(3 * n + 1):
        w = A.T @ (b - A @ x)
        free = ~passive & (w > tol)
        if not free.any():
            break
        passive[int(np.argmax(np.where(free, w, -np.inf)))] = True
        for _ in range(3 * n + 1):  # inner loop: step back until the passive set is positive
            z = np.zeros(n)
            z[passive] = np.linalg.lstsq(A[:, passive], b, rcond=None)[0]
            if np.all(z[passive] > 0):
                x = z
                break
            neg = passive & (z <= 0)
            alpha = float(np.min(x[neg] / (x[neg] - z[neg])))
            x = x + alpha * (z - x)
            passive &= x > tol
            x[~passive] = 0.0
    return x, float(np.linalg.norm(A @ x - b))


def _chi2_fixed(A: np.ndarray, avar: np.ndarray, sd: np.ndarray) -> tuple[np.ndarray, float]:
    """Non-negative weighted fit with fixed standard deviations: (coefficients, chi^2)."""
    As, scale = _scaled(A, sd)
    cs, rnorm = _nnls(As, avar / sd)
    return cs / scale, float(rnorm**2)


def _irls(A: np.ndarray, avar: np.ndarray, edf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted NNLS with weights from the model (re-weighted until it settles)."""
    tiny = np.finfo(float).tiny
    model = np.maximum(avar, tiny)
    c = np.zeros(A.shape[1])
    for _ in range(20):
        c_new, _ = _chi2_fixed(A, avar, model * np.sqrt(2.0 / edf))
        new_model = np.maximum(A @ c_new, tiny)
        done = np.allclose(new_model, model, rtol=1e-7)
        c, model = c_new, new_model
        if done:
            break
    return c, model


def _inflation(A: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """Per-term sqrt(total information / information of the best single point).

    Overlapping-ADEV points at neighbouring taus share most of their data, so their
    information does not add up as for independent points; this is the fully correlated
    limit for each term, so sigmas scaled by it err on the safe side.
    """
    info = (A / sd[:, None]) ** 2
    best = info.max(axis=0)
    best[best == 0] = 1.0
    return np.sqrt(info.sum(axis=0) / best)


def _sigma(A: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """1-sigma of the coefficients of a weighted linear fit, inflated for correlated points."""
    As, scale = _scaled(A, sd)
    cov = np.linalg.pinv(As.T @ As) / np.outer(scale, scale)
    return np.sqrt(np.clip(np.diag(cov), 0, None)) * _inflation(A, sd)


def fit_noise(
    result: AllanResult,
    column: int = 0,
    *,
    sensor: str = "",
    axis: str = "",
    terms: tuple[str, ...] = _TERMS,
) -> NoiseParams:
    """Noise terms of one column of ``result`` by weighted non-negative least squares.

    The Allan variance is linear in Q^2, N^2, B^2, K^2, R^2; each point is weighted by the
    standard deviation of an Allan-variance estimate with ``edf`` degrees of freedom,
    ``avar * sqrt(2 / edf)``, taken from the model (re-weighted until it settles) rather
    than from the noisy point itself. Uncertainties come from the covariance of the
    weighted fit, inflated for the correlation of neighbouring points (see docs/allan.md).
    Terms the curve does not show are dropped by backward elimination and reported as 0,
    not resolved, with an upper bound. ``terms`` restricts the candidate model (e.g.
    ``("N", "B", "K")``).
    """
    r = result.column(column)
    tau = r.tau_s
    avar = r.adev**2
    edf = r.edf
    if tau.size < 2:
        raise InsufficientDataError(
            f"{tau.size} averaging time(s): fitting noise terms needs at least 2; record longer"
        )
    unknown = [t for t in terms if t not in _TERMS]
    if unknown:
        raise ValueError(f"unknown noise terms {unknown}; use a subset of {_TERMS}")
    A_all = _basis(tau)
    active = [i for i, t in enumerate(_TERMS) if t in terms]
    imin = int(np.argmin(r.adev))
    v_scale = float(np.max(avar))
    if not (np.isfinite(v_scale) and v_scale > 0):
        # a constant (flat-lined) channel: no noise at all
        zero = NoiseTerm(0.0, float("nan"), False, 0.0, None)
        return NoiseParams(
            sensor,
            axis,
            zero,
            zero,
            zero,
            zero,
            zero,
            float(tau[imin]),
            float(r.adev[imin]),
            bool(imin == tau.size - 1),
        )
    avar = avar / v_scale  # fit in units of the largest point (no overflow in the weights)
    # Backward elimination: fit all candidate terms, then drop, one at a time, the term
    # whose removal raises the weighted chi-squared least, while that rise is below 4
    # (2 sigma) after correcting for correlated points. A term that survives is
    # "resolved"; a term that never shows in the curve is reported as 0 with an upper bound.
    while True:
        c, model = _irls(A_all[:, active], avar, edf)
        if len(active) > 1 and np.any(c <= 0):
            active = [a for a, cj in zip(active, c, strict=True) if cj > 0] or active[:1]
            continue
        if len(active) <= 1:
            break
        sd = model * np.sqrt(2.0 / edf)
        chi_full = _chi2_fixed(A_all[:, active], avar, sd)[1]
        infl = _inflation(A_all[:, active], sd)
        deltas = []
        for j in range(len(active)):
            keep = [a for k, a in enumerate(active) if k != j]
            deltas.append((_chi2_fixed(A_all[:, keep], avar, sd)[1] - chi_full) / infl[j] ** 2)
        j = int(np.argmin(deltas))
        if deltas[j] >= 4.0:
            break
        active = [a for k, a in enumerate(active) if k != j]
    sd = model * np.sqrt(2.0 / edf)
    sig_c = _sigma(A_all[:, active], sd) * v_scale
    contrib = A_all[:, active] * c
    c = c * v_scale
    dom = np.argmax(contrib, axis=1)
    out: dict[str, NoiseTerm] = {}
    for ti, name in enumerate(_TERMS):
        if ti in active:
            k = active.index(ti)
            cj, sj = float(c[k]), float(sig_c[k])
            value = math.sqrt(cj) if cj > 0 else 0.0
            sigma = sj / (2.0 * value) if value > 0 else float("nan")
            where = np.flatnonzero(dom == k)
            dominates = (float(tau[where[0]]), float(tau[where[-1]])) if where.size else None
            resolved = value > 0 and not cj <= 2.0 * sj  # a lone survivor still needs 2 sigma
            out[name] = NoiseTerm(value, sigma, resolved, value + 2.0 * sigma, dominates)
        elif name in terms:
            # upper bound: add the term back alone to the final model
            cols = [*active, ti]
            cu = _chi2_fixed(A_all[:, cols], avar, sd)[0][-1] * v_scale
            su = _sigma(A_all[:, cols], sd)[-1] * v_scale
            upper = math.sqrt(max(cu, 0.0) + 2.0 * su) if np.isfinite(su) else float("nan")
            out[name] = NoiseTerm(0.0, float("nan"), False, upper, None)
        else:
            out[name] = NoiseTerm(0.0, float("nan"), False, float("nan"), None)
    return NoiseParams(
        sensor=sensor,
        axis=axis,
        N=out["N"],
        B=out["B"],
        K=out["K"],
        Q=out["Q"],
        R=out["R"],
        tau_min_s=float(tau[imin]),
        adev_min=float(r.adev[imin]),
        min_is_last=bool(imin == tau.size - 1),
    )
