"""Complementary filters: one cut-off, the lab's two cut-offs, and the adaptive one with disturbance weights."""

from __future__ import annotations

from typing import Literal

import numpy as np

from .._arrays import kernel_array
from .._jit import compiled
from ..errors import ImunavError
from ..filters import (
    FilterKind,
    _lowpass2,
    moving_average,
    weighted_lowpass,
)
from ._angles import _circ_ref, _fill, _unwrap, _wrap_about, _wrapped_difference
from ._kernels import _disturbed_kernel
from ._yaw import nominal_rate

__all__ = ["complementary", "complementary_two_cutoff", "adaptive_complementary", "disturbance_weights"]


def complementary(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-cut-off complementary filter; returns ``(yaw_cf, lp_mag, hp_gyro)`` (N,) each.

    ``lp_mag = LP(unwrap(psi_m))``, ``hp_gyro = psi_g - LP(psi_g)`` and
    ``yaw_cf = lp_mag + hp_gyro``: at any frequency the two weights sum to one. The
    magnetometer yaw is unwrapped consistently with the gyro yaw (its wrapped difference
    to the gyro yaw is unwrapped), so the result is continuous.
    """
    g = np.asarray(yaw_gyro, float)
    return _complementary_e(_mag_minus_gyro(yaw_mag, g), g, fs_hz, cutoff_hz, kind=kind,
                            order=order, zero_phase=zero_phase)


def _complementary_e(e: np.ndarray, g: np.ndarray, fs_hz: float, cutoff_hz: float,
                     **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`complementary` from ``e = _mag_minus_gyro(yaw_mag, g)``."""
    m = g + e  # psi_m on the gyro's branch
    lp_m, lp_g = _lowpass2(_fill(m), g, fs_hz, cutoff_hz, **kw)
    hp_g = g - lp_g
    return lp_m + hp_g, lp_m, hp_g


def complementary_two_cutoff(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    fs_hz: float,
    cutoff_mag_hz: float,
    cutoff_gyro_hz: float,
    *,
    weight: float = 0.5,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """The lab's two-cut-off variant with a weight, in a unit-gain form.

    ``psi = (1 - w) [LP_fm(psi_m) + HP_fm(psi_g)] + w [LP_fg(psi_m) + HP_fg(psi_g)]``:
    a blend of two complementary filters, one at the magnetometer cut-off ``fm`` and one
    at the gyro cut-off ``fg``; ``w`` in [0, 1] weights the second. At every frequency
    the magnetometer and gyro weights still sum to one, so a constant heading passes
    unchanged (the literal ``(1 - w) LP(psi_m) + w HP(psi_g)`` seen in some write-ups
    scales the heading by ``1 - w`` and is not offered). Equal to :func:`complementary`
    when ``fm == fg`` or ``w`` is 0 (``fm``) or 1 (``fg``).
    """
    if not 0.0 <= weight <= 1.0:
        raise ImunavError(f"complementary filter: weight must be in [0, 1], got {weight}")
    kw = dict(kind=kind, order=order, zero_phase=zero_phase)
    a, _, _ = complementary(yaw_mag, yaw_gyro, fs_hz, cutoff_mag_hz, **kw)
    b, _, _ = complementary(yaw_mag, yaw_gyro, fs_hz, cutoff_gyro_hz, **kw)
    return (1.0 - weight) * a + weight * b


def _mag_minus_gyro(
    yaw_mag: np.ndarray, yaw_gyro: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """``psi_m - psi_g`` wrapped around its circular mean (not unwrapped sample by sample).

    Unwrapping the difference would carry a 2 pi slip forever after a disturbance that
    spins the magnetometer yaw; the gyro stays within tens of degrees of the truth, so
    the difference is taken within +/- pi of its (trusted-sample) circular mean.
    Two compiled passes (the wrapped difference with its sin/cos sums, then the wrap
    about the mean) instead of about ten numpy ones.
    """
    d, sums = _wrapped_difference(yaw_mag, yaw_gyro, weights)
    return _wrap_about(d, _circ_ref(sums, weights is not None))


def disturbance_weights(
    stamp_s: np.ndarray,
    mag_corr_b: np.ndarray,
    yaw_mag: np.ndarray,
    gyro_z: np.ndarray,
    *,
    radius_t: float,
    radius_rel_tol: float = 0.2,
    rate_tol_rad_s: float = 0.1,
    magnitude: Literal["horizontal", "total"] = "horizontal",
    dip_rad: float | None = None,
    dip_tol_rad: float = np.radians(5.0),
    smooth_s: float = 1.0,
    grow_s: float = 1.0,
) -> np.ndarray:
    """(N,) weights in {0, 1}: 0 where the magnetometer is disturbed.

    A sample is disturbed when the corrected field magnitude (``magnitude``: the
    horizontal one for a 2-D calibration, the total one for 3-D) deviates from the
    calibrated radius ``radius_t`` by more than ``radius_rel_tol`` (relative); when
    ``dip_rad`` is given (3-D calibrations), when the angle of the field below the x-y
    plane of ``mag_corr_b`` (pass a levelled field when the vehicle tilts) deviates from
    it by more than ``dip_tol_rad``; or when the
    magnetometer yaw rate (smoothed over ``smooth_s``) differs from the gyro z rate by
    more than ``rate_tol_rad_s``. Disturbed stretches are grown by ``grow_s`` each side.
    Samples without a magnetometer reading get weight 0 (and are not grown).
    """
    t = np.asarray(stamp_s, float)
    return _disturbance_weights(
        t, nominal_rate(t), mag_corr_b, yaw_mag, gyro_z, radius_t=radius_t,
        radius_rel_tol=radius_rel_tol, rate_tol_rad_s=rate_tol_rad_s, magnitude=magnitude,
        dip_rad=dip_rad, dip_tol_rad=dip_tol_rad, smooth_s=smooth_s, grow_s=grow_s)


def _disturbance_weights(
    t: np.ndarray, fs: float, mag_corr_b: np.ndarray, yaw_mag: np.ndarray,
    gyro_z: np.ndarray, *, radius_t: float, radius_rel_tol: float, rate_tol_rad_s: float,
    magnitude: str, dip_rad: float | None, dip_tol_rad: float, smooth_s: float,
    grow_s: float,
) -> np.ndarray:
    """:func:`disturbance_weights` at the nominal rate ``fs`` (computed once by the caller)."""
    m = np.asarray(mag_corr_b, float)
    bad_in = np.empty(0, bool)
    if dip_rad is not None and np.isfinite(dip_rad):
        h = np.hypot(m[:, 0], m[:, 1])
        with np.errstate(invalid="ignore"):
            bad_in = np.abs(np.arctan2(m[:, 2], h) - dip_rad) > dip_tol_rad
    win = max(1, int(round(smooth_s * fs)))
    psi = _fill(_unwrap(np.asarray(yaw_mag, float)))
    psi_s = moving_average(psi, win)
    rate_g = moving_average(_fill(np.asarray(gyro_z, float)), win)
    g = int(round(grow_s * fs))
    n = m.shape[0]
    if (n >= 3 and m.ndim == 2 and m.shape[1] == 3 and t.shape == (n,)
            and 0 <= 2 * g + 1 <= n and compiled(_disturbed_kernel)):
        return _disturbed_kernel(kernel_array(m), magnitude != "horizontal",
                                 float(radius_t), float(radius_rel_tol), bad_in, psi_s,
                                 kernel_array(t), rate_g, float(rate_tol_rad_s),
                                 max(g, 0))
    h = np.hypot(m[:, 0], m[:, 1])
    size = h if magnitude == "horizontal" else np.hypot(h, m[:, 2])
    with np.errstate(invalid="ignore"):  # tiny inputs, and the twin: the array version
        bad = np.abs(size / radius_t - 1.0) > radius_rel_tol  # NaN compares False
        if bad_in.shape[0] == n:
            bad |= bad_in
        bad |= np.abs(np.gradient(psi_s, t) - rate_g) > rate_tol_rad_s
    if g > 0 and bad.any():
        k = np.ones(2 * g + 1)
        bad = np.convolve(bad.astype(float), k, mode="same") > 0.5
    return (~(bad | ~np.isfinite(size))).astype(float)


def adaptive_complementary(
    yaw_mag: np.ndarray,
    yaw_gyro: np.ndarray,
    weights: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """(N,) ``psi_g + LP_w(psi_m - psi_g)`` with the normalised weighted low-pass.

    With all weights 1 this is exactly :func:`complementary`. Disturbed samples
    (weight 0) do not pull the estimate: the gyro carries the heading through them.
    """
    g = np.asarray(yaw_gyro, float)
    return _adaptive_e(_mag_minus_gyro(yaw_mag, g, weights), g, weights, fs_hz, cutoff_hz,
                       kind=kind, order=order, zero_phase=zero_phase)


def _adaptive_e(e: np.ndarray, g: np.ndarray, weights: np.ndarray, fs_hz: float,
                cutoff_hz: float, **kw) -> np.ndarray:
    """:func:`adaptive_complementary` from ``e = _mag_minus_gyro(yaw_mag, g, weights)``."""
    return g + weighted_lowpass(_fill(e), weights, fs_hz, cutoff_hz, **kw)
