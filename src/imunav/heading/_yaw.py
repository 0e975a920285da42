"""The elementary yaw estimates: the magnetometer's and the integrated gyro's."""

from __future__ import annotations

import warnings

import numpy as np

from .._arrays import kernel_array
from .._jit import compiled
from .._stats import median as _median
from ..calibration import level_field
from ..errors import InsufficientDataError
from ..units import wrap_rad
from ._angles import _circ_mean
from ._kernels import _block_stats_kernel, _trapezoid_kernel

__all__ = ["mag_yaw", "gyro_yaw", "gyro_bias_from_stationary", "reanchor_after_gaps", "nominal_rate"]


# --- elementary estimates ----------------------------------------------------------------
def mag_yaw(
    mag_b: np.ndarray, *, roll: np.ndarray | None = None, pitch: np.ndarray | None = None
) -> np.ndarray:
    """(N,) magnetic heading ``atan2(-m_y, m_x)`` of an (N, 3) FRD field, radians, wrapped.

    With ``roll`` and ``pitch`` (radians, (N,)) the field is levelled first.
    """
    m = np.asarray(mag_b, float)
    if roll is not None and pitch is not None:
        m = level_field(m, roll, pitch)
    return np.arctan2(-m[:, 1], m[:, 0])


def nominal_rate(stamp_s: np.ndarray) -> float:
    """Median sample rate of the stamps, Hz (raises when it cannot be computed)."""
    dt = np.diff(np.asarray(stamp_s, float))
    dt = dt[dt > 0]
    if dt.size == 0:
        raise InsufficientDataError("heading: fewer than two distinct IMU stamps")
    return float(1.0 / _median(dt))


def gyro_yaw(
    stamp_s: np.ndarray,
    gyro_z: np.ndarray,
    yaw0: float = 0.0,
    *,
    bias_rad_s: float = 0.0,
    max_gap_s: float = 1.0,
) -> np.ndarray:
    """(N,) yaw from the trapezoid integral of the body z rate (rad/s) on stamps ``stamp_s``.

    ``yaw0`` is the yaw at the first sample. NaN rates are interpolated from their
    neighbours; across a time step longer than ``max_gap_s`` nothing is integrated (the
    yaw holds: a complementary filter then re-acquires the magnetometer).
    """
    t = np.asarray(stamp_s, float)
    r = np.asarray(gyro_z, float) - bias_rad_s
    ok = np.isfinite(r)
    if not ok.any():
        raise InsufficientDataError("gyro yaw: no finite gyro z rate")
    if not ok.all():
        r = np.interp(t, t[ok], r[ok])
    if (t.ndim != 1 or t.shape != r.shape or t.shape[0] < 2
            or not compiled(_trapezoid_kernel)):  # the twin: the same sums
        dt = np.diff(t)
        dt = np.where((dt > max_gap_s) | (dt < 0), 0.0, dt)
        inc = 0.5 * (r[1:] + r[:-1]) * dt
        return yaw0 + np.concatenate([[0.0], np.cumsum(inc)])
    return _trapezoid_kernel(kernel_array(t), kernel_array(r), float(yaw0),
                             float(max_gap_s))


def reanchor_after_gaps(
    stamp_s: np.ndarray,
    yaw_gyro: np.ndarray,
    yaw_mag: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    max_gap_s: float = 1.0,
    window_s: float = 5.0,
) -> tuple[np.ndarray, int]:
    """(yaw, gaps re-anchored): the gyro yaw with the heading change across each gap.

    :func:`gyro_yaw` integrates nothing across a gap longer than ``max_gap_s``; the car may
    have turned meanwhile. The step is taken from the magnetometer: the circular mean of
    ``psi_m - psi_g`` over the ``window_s`` after the gap minus the one before it (trusted
    samples, ``weights > 0``, when there are any). Gaps without magnetometer samples on
    both sides are left as they are.
    """
    t = np.asarray(stamp_s, float)
    y = np.asarray(yaw_gyro, float).copy()
    gaps = np.flatnonzero(np.diff(t) > max_gap_s)
    if gaps.size == 0:
        return y, 0
    d = wrap_rad(np.asarray(yaw_mag, float) - y)
    ok = np.isfinite(d)
    if weights is not None:
        trusted = ok & (np.asarray(weights) > 0)
    else:
        trusted = ok
    done = 0
    for g in gaps:  # one iteration per gap, not per sample
        before = (t > t[g] - window_s) & (t <= t[g])
        after = (t >= t[g + 1]) & (t < t[g + 1] + window_s)
        use_b = before & trusted if (before & trusted).any() else before & ok
        use_a = after & trusted if (after & trusted).any() else after & ok
        if not (use_b.any() and use_a.any()):
            continue
        step = _circ_mean(wrap_rad(d[use_a] - _circ_mean(d[use_b])))
        y[g + 1:] += step
        d[g + 1:] = wrap_rad(d[g + 1:] - step)
        done += 1
    return y, done


def gyro_bias_from_stationary(
    stamp_s: np.ndarray,
    gyro_b: np.ndarray,
    acc_b: np.ndarray | None = None,
    *,
    window_s: float = 1.0,
    max_std_rad_s: float = 0.005,
    max_mean_rad_s: float = 0.01,
    max_acc_std: float = 0.15,
    min_total_s: float = 2.0,
) -> tuple[float, float]:
    """(z bias rad/s, stationary seconds) from windows where the vehicle stands still.

    A ``window_s`` window is stationary when the std of each gyro axis is below
    ``max_std_rad_s``, each mean |rate| is below ``max_mean_rad_s`` (0.6 deg/s: far above a
    MEMS bias, far below a slow bend) and, with ``acc_b``, the std of each specific-force
    axis is below ``max_acc_std`` m/s^2 (a moving car shakes). The bias is the median z
    rate over those windows; (0.0, s) when fewer than ``min_total_s`` seconds qualify.
    """
    t = np.asarray(stamp_s, float)
    if t.shape[0] < 4:
        return 0.0, 0.0
    return _gyro_bias(t, nominal_rate(t), gyro_b, acc_b, window_s=window_s,
                      max_std_rad_s=max_std_rad_s, max_mean_rad_s=max_mean_rad_s,
                      max_acc_std=max_acc_std, min_total_s=min_total_s)


def _block_stats(x: np.ndarray, w: int, nwin: int, only: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) (nwin, 3) of the ``w``-sample blocks of ``x`` (nwin w, 3), NaN skipped;
    with ``only`` (bool (nwin,)) the other blocks NaN: :func:`_block_stats_kernel`, or its
    twin, numpy's ``nanmean`` / ``nanstd`` along the block axis (the same sequential sums,
    bit for bit)."""
    if compiled(_block_stats_kernel):
        return _block_stats_kernel(kernel_array(x), w, nwin, only)
    blocks = np.asarray(x, float).reshape(nwin, w, 3)
    if only.shape[0] == nwin:
        blocks = np.where(only[:, None, None], blocks, np.nan)
    with warnings.catch_warnings():  # an all-NaN block: NaN, as the kernel's
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(blocks, axis=1), np.nanstd(blocks, axis=1)


def _gyro_bias(t: np.ndarray, fs: float, gyro_b: np.ndarray, acc_b: np.ndarray | None, *,
               window_s: float = 1.0, max_std_rad_s: float = 0.005,
               max_mean_rad_s: float = 0.01, max_acc_std: float = 0.15,
               min_total_s: float = 2.0) -> tuple[float, float]:
    """:func:`gyro_bias_from_stationary` at the nominal rate ``fs`` (computed once by the
    caller); the block means and stds in one compiled pass per sensor."""
    if t.shape[0] < 4:
        return 0.0, 0.0
    g = np.asarray(gyro_b, float)
    w = max(4, int(round(window_s * fs)))
    nwin = g.shape[0] // w
    if nwin == 0:
        return 0.0, 0.0
    blocks = g[: nwin * w].reshape(nwin, w, 3)  # (N, 3) or a ValueError, as before
    mean, std = _block_stats(g[: nwin * w], w, nwin, np.empty(0, bool))
    with np.errstate(invalid="ignore"):
        quiet = np.all(std < max_std_rad_s, axis=1) & np.all(np.abs(mean) < max_mean_rad_s,
                                                              axis=1)
        if acc_b is not None:  # only where the gyro is quiet (NaN, not quiet, elsewhere)
            a = np.asarray(acc_b, float)[: nwin * w].reshape(nwin * w, 3)
            quiet &= np.all(_block_stats(a, w, nwin, quiet)[1] < max_acc_std, axis=1)
    total = float(quiet.sum() * w / fs)
    if total < min_total_s:
        return 0.0, total
    z = blocks[:, :, 2][quiet].ravel()  # the same samples as blocks[quiet][:, :, 2]
    if not np.isnan(z).any():
        return _median(z), total
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmedian(z)), total
