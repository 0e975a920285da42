"""Angle arithmetic on whole arrays: wrapped differences, circular references, gradients."""

from __future__ import annotations

import math

import numpy as np

from .._arrays import kernel_array
from .._jit import compiled
from ..errors import InsufficientDataError
from ..filters import unwrap
from ..units import wrap_rad
from ._kernels import _gradient_kernel, _wrap_diff_kernel


def _wrapped_difference(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(wrap_rad(a - b), sums): see :func:`_wrap_diff_kernel`."""
    a = kernel_array(a, dtype=float)
    b = kernel_array(b, dtype=float)
    w = np.empty(0) if weights is None else kernel_array(weights, dtype=float)
    if compiled(_wrap_diff_kernel):
        return _wrap_diff_kernel(a, b, 0.0, w, True, weights is not None)
    # the twin: numpy's wrap itself (the kernel's bits); the sums correctly rounded
    # (math.fsum) where the kernel's are Neumaier-compensated: equal or 1 ulp apart
    d = wrap_rad(a - b)
    ok = np.isfinite(d)
    sd, cd = np.sin(d[ok]), np.cos(d[ok])
    sums = np.zeros(6)
    sums[0:3] = math.fsum(sd), math.fsum(cd), sd.shape[0]
    if weights is not None:
        sel = w[ok] > 0
        sums[3:6] = math.fsum(sd[sel]), math.fsum(cd[sel]), int(sel.sum())
    return d, sums


def _circ_ref(sums: np.ndarray, trusted: bool) -> float:
    """The circular mean of :func:`_wrapped_difference`'s samples: the trusted ones when
    asked and there are any, else every finite one; 0 without any."""
    ss, cs, cnt = sums[3:6] if trusted and sums[5] > 0 else sums[0:3]
    return float(np.arctan2(ss / cnt, cs / cnt)) if cnt else 0.0


def _wrap_about(d: np.ndarray, ref: float) -> np.ndarray:
    """``wrap_rad(d - ref) + ref`` in one compiled pass (bit for bit)."""
    d = kernel_array(d, dtype=float)
    if not compiled(_wrap_diff_kernel):  # the twin: numpy itself, the same bits
        return wrap_rad(d - float(ref)) + float(ref)
    return _wrap_diff_kernel(d, d, float(ref), np.empty(0), False, False)[0]


def _gradient(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.gradient(f, x)`` for 1-D float arrays, in one compiled pass."""
    f = kernel_array(f, dtype=float)
    x = kernel_array(x, dtype=float)
    if f.shape[0] < 3 or x.shape != f.shape or not compiled(_gradient_kernel):
        return np.gradient(f, x)  # the twin: numpy itself, the same bits
    return _gradient_kernel(f, x)


def _circ_mean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))) if a.size else 0.0


def _unwrap(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, float)
    ok = np.isfinite(a)
    if ok.all():
        return unwrap(a)
    out = np.full(a.shape, np.nan)
    out[ok] = unwrap(a[ok])
    return out


def _fill(x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if ok.all():
        return x
    if not ok.any():
        raise InsufficientDataError("heading: no finite magnetometer yaw")
    i = np.arange(x.shape[0])
    return np.interp(i, i[ok], x[ok])
