"""Low-pass filters for heading fusion: first-order and Butterworth, causal or zero-phase.

All filters run on sample index at a nominal rate ``fs_hz`` (the median rate of the
stream), over whole arrays: :mod:`scipy.signal`'s own steps (the direct form II
transposed recursion, its ``lfilter_zi`` steady state, ``filtfilt``'s odd padding) in
compiled kernels for the filters the analysis and the simulator run, so that a warm run
never imports ``scipy.signal`` (a second of start-up, it pulls in ``scipy.stats``), nor a
first run (each kernel's twin runs the kernel's steps on Python floats, the same bits;
the kernels are scipy's bit for bit: ``tests/test_jit_twins.py``,
``tests/test_filters_scipy.py``). They start in steady state at the first sample (no start-up transient): causal filters use ``lfilter_zi``/``sosfilt_zi``
scaled by the first value; zero-phase filters use ``filtfilt``/``sosfiltfilt`` with odd
padding. High-pass is defined as the complement ``x - lowpass(x)`` so that
``lowpass + highpass`` is exactly the identity (what a complementary filter needs).

First-order low-pass (causal): ``y[n] = y[n-1] + a (x[n] - y[n-1])`` with
``a = 1 - exp(-2 pi fc / fs)`` (the exact discretisation of ``tau dy/dt = x - y``,
``tau = 1 / (2 pi fc)``).
"""

from __future__ import annotations

from array import array
from typing import Literal

import numpy as np

from ._arrays import kernel_array
from ._jit import F8, F8_1D, F8_2D, I8, compiled, kernel, missing_from_cache
from .errors import ImunavError

__all__ = ["FilterKind", "lowpass", "highpass", "weighted_lowpass", "moving_average",
           "unwrap", "unwrap_correction"]

FilterKind = Literal["first", "butter"]

_PI = np.pi
_TWO_PI = 2.0 * np.pi
_PAD = 3
"""Odd padding of the zero-phase first-order filter (``filtfilt``'s ``padlen``)."""


@kernel(F8_1D, F8_1D, F8, F8, F8, F8, twin=True, nogil=True)
def _filtfilt1_kernel(x1, x2, b0, b1, a1, zi):  # pragma: no cover (compiled)
    """``signal.filtfilt([b0], [1, a1], x, padtype="odd", padlen=3)`` of ``x1`` and, if not
    empty, of ``x2`` (same length; the two recursions interleaved, so that the second
    runs in the first one's latency), the same steps in the same order as scipy: the
    odd extension, the direct form II transposed recursion (``y = z + b0 x``,
    ``z = x b1 - y a1``, ``b1 = 0`` the zero-padded numerator) started at ``zi`` times the
    first value, forwards then backwards. Needs ``len(x1) > 3``."""
    n = x1.shape[0]
    two = x2.shape[0] == n
    m = n + 2 * _PAD
    y1 = np.empty(m)
    y2 = np.empty(m if two else 0)
    for k in range(_PAD):
        y1[k] = 2 * x1[0] - x1[_PAD - k]
        y1[n + _PAD + k] = 2 * x1[n - 1] - x1[n - 2 - k]
        if two:
            y2[k] = 2 * x2[0] - x2[_PAD - k]
            y2[n + _PAD + k] = 2 * x2[n - 1] - x2[n - 2 - k]
    for i in range(n):
        y1[_PAD + i] = x1[i]
    if two:
        for i in range(n):
            y2[_PAD + i] = x2[i]
        z1 = zi * y1[0]
        z2 = zi * y2[0]
        for i in range(m):
            v1 = y1[i]
            v2 = y2[i]
            o1 = z1 + b0 * v1
            o2 = z2 + b0 * v2
            z1 = v1 * b1 - o1 * a1
            z2 = v2 * b1 - o2 * a1
            y1[i] = o1
            y2[i] = o2
        z1 = zi * y1[m - 1]
        z2 = zi * y2[m - 1]
        for i in range(m - 1, -1, -1):
            v1 = y1[i]
            v2 = y2[i]
            o1 = z1 + b0 * v1
            o2 = z2 + b0 * v2
            z1 = v1 * b1 - o1 * a1
            z2 = v2 * b1 - o2 * a1
            y1[i] = o1
            y2[i] = o2
        return y1[_PAD: _PAD + n], y2[_PAD: _PAD + n]
    z1 = zi * y1[0]
    for i in range(m):
        v1 = y1[i]
        o1 = z1 + b0 * v1
        z1 = v1 * b1 - o1 * a1
        y1[i] = o1
    z1 = zi * y1[m - 1]
    for i in range(m - 1, -1, -1):
        v1 = y1[i]
        o1 = z1 + b0 * v1
        z1 = v1 * b1 - o1 * a1
        y1[i] = o1
    return y1[_PAD: _PAD + n], y2


@kernel(F8_2D, F8, F8, F8, F8_1D, twin=True, nogil=True)
def _lfilter1_kernel(x, b0, b1, a1, z0):  # pragma: no cover (compiled)
    """``signal.lfilter([b0, b1], [1, a1], x, axis=0, zi=z0)[0]`` of an (N, K) array: each
    column's direct form II transposed recursion (``y = z + b0 x``, ``z = x b1 - y a1``),
    scipy's steps in scipy's order, started at ``z0`` (K,)."""
    n, k = x.shape
    y = np.empty((n, k))
    z = z0.copy()
    for i in range(n):
        for j in range(k):
            v = x[i, j]
            o = z[j] + b0 * v
            z[j] = v * b1 - o * a1
            y[i, j] = o
    return y


@kernel(F8_1D, F8, F8, F8, F8, F8, F8, F8, twin=True, nogil=True)
def _biquad_filtfilt_kernel(x, b0, b1, b2, a1, a2, zi0, zi1):  # pragma: no cover (compiled)
    """``signal.sosfiltfilt([[b0, b1, b2, 1, a1, a2]], x)`` of a 1-D array longer than the
    padding (9): the odd extension by 9 samples at each end, ``sosfilt``'s recursion
    (``y = b0 x + z0``, ``z0 = b1 x - a1 y + z1``, ``z1 = b2 x - a2 y``) started at
    ``(zi0, zi1)`` times the first value, forwards, then backwards from the last output,
    scipy's steps in scipy's order."""
    n = x.shape[0]
    pad = 9
    m = n + 2 * pad
    e = np.empty(m)
    for k in range(pad):
        e[k] = 2 * x[0] - x[pad - k]
        e[n + pad + k] = 2 * x[n - 1] - x[n - 2 - k]
    for i in range(n):
        e[pad + i] = x[i]
    z0 = zi0 * e[0]
    z1 = zi1 * e[0]
    for i in range(m):
        v = e[i]
        o = b0 * v + z0
        z0 = b1 * v - a1 * o + z1
        z1 = b2 * v - a2 * o
        e[i] = o
    z0 = zi0 * e[m - 1]
    z1 = zi1 * e[m - 1]
    for i in range(m - 1, -1, -1):
        v = e[i]
        o = b0 * v + z0
        z0 = b1 * v - a1 * o + z1
        z1 = b2 * v - a2 * o
        e[i] = o
    return e[pad: pad + n].copy()


@kernel(F8_1D, I8, twin=True, nogil=True)
def _moving_average_kernel(x, window):  # pragma: no cover (compiled)
    """:func:`moving_average` in one pass: numpy's sequential running sum ``c`` (kept in a
    ring of the last ``window + 1`` values, not as a second N-array) and the same
    ``(c[hi] - c[lo]) / (hi - lo)`` for every sample."""
    n = x.shape[0]
    h = window // 2
    r = window - h
    out = np.empty(n)
    if n < window + 2:  # short input: the whole running sum
        c = np.empty(n + 1)
        c[0] = 0.0
        acc = x[0]
        c[1] = acc
        for i in range(1, n):
            acc += x[i]
            c[i + 1] = acc
        for i in range(n):
            lo = max(i - h, 0)
            hi = min(i + r, n)
            out[i] = (c[hi] - c[lo]) / (hi - lo)
        return out
    size = window + 1
    ring = np.empty(size)  # c[k] at ring[k % size]
    ring[0] = 0.0
    acc = x[0]
    ring[1] = acc
    for k in range(2, r + 1):
        acc += x[k - 1]
        ring[k] = acc
    pos = r  # where c[hi] is, hi = min(i + r, n)
    for i in range(n):
        hi = i + r
        if i > 0 and hi <= n:
            acc += x[hi - 1]
            pos += 1
            if pos == size:
                pos = 0
            ring[pos] = acc
        if hi > n:
            hi = n
        lo = i - h
        if lo < 0:
            lo = 0
        j = pos - (hi - lo)  # c[lo]: still in the ring, hi - lo <= window
        if j < 0:
            j += size
        out[i] = (ring[pos] - ring[j]) / (hi - lo)
    return out


@kernel(F8_1D, twin=True, nogil=True, error_model="numpy")
def _unwrap_kernel(a):  # pragma: no cover (compiled)
    """``np.unwrap(a)`` of a 1-D float64 array bit for bit: numpy's correction of each step
    of at least pi (or NaN), then ``a + cumsum(correction)`` (a sequential sum over exact
    zeros elsewhere, so added one stretch at a time). The steps are found branch-free and
    the remainder is taken in a separate loop over them (no slow fmod in the main loop)."""
    n = a.shape[0]
    jumps = np.empty(n, np.int64)
    nj = 0
    for k in range(n - 1):
        jumps[nj] = k
        nj += not (abs(a[k + 1] - a[k]) < _PI)
    out = np.empty(n)
    out[0] = a[0]
    cum = 0.0
    pos = 1
    for j in range(nj):
        k = jumps[j]
        for i in range(pos, k + 1):
            out[i] = a[i] + cum
        dd = a[k + 1] - a[k]
        m = (dd - (-_PI)) % _TWO_PI + (-_PI)
        if m == -_PI and dd > 0:
            m = _PI
        cum += m - dd
        pos = k + 1
    for i in range(pos, n):
        out[i] = a[i] + cum
    return out


# --- the twins of the three recursions: a first run's, while the kernels are not compiled.
# Each runs its kernel's steps in the same order on Python floats (IEEE doubles, as the
# kernel's, compiled without fast-math: the same bits), about 0.2 us a step: 10 ms for the
# 24,000 samples of the demo's drive, where importing scipy.signal to run its own took
# 0.9 s of a first run. The values are read through a memoryview and written into an
# array('d'): 8 bytes a value, as the kernel's arrays (a list of Python floats is 32).
# tests/test_jit_twins.py compares them with the kernels.


def _recursion(values, b0: float, b1: float, a1: float, z: float) -> array:
    """The direct form II transposed first-order steps of ``values`` from state ``z``."""
    out = array("d")
    put = out.append
    for v in values:
        o = z + b0 * v
        z = v * b1 - o * a1
        put(o)
    return out


def _odd_extension(x: np.ndarray, pad: int) -> np.ndarray:
    """``x`` with ``pad`` samples of its odd extension at each end, the kernels' steps
    (``2 * x[0] - x[pad - k]``, ``2 * x[n - 1] - x[n - 2 - k]``)."""
    n = x.shape[0]
    k = np.arange(pad)
    return np.concatenate((2 * x[0] - x[pad - k], x, 2 * x[n - 1] - x[n - 2 - k]))


def _lfilter1_twin(x, b0: float, b1: float, a1: float, z0) -> np.ndarray:
    """:func:`_lfilter1_kernel` of (N, K) ``x``, a column at a time."""
    y = np.empty(x.shape)
    for j in range(x.shape[1]):
        col = memoryview(np.ascontiguousarray(x[:, j], dtype=float))
        y[:, j] = np.frombuffer(_recursion(col, b0, b1, a1, float(z0[j])))
    return y


def _filtfilt1_twin(x, b0: float, b1: float, a1: float, zi: float) -> np.ndarray:
    """:func:`_filtfilt1_kernel` of one series: the odd extension by 3, forwards from ``zi``
    times the first value, backwards from ``zi`` times the last output."""
    n = x.shape[0]
    ext = _odd_extension(np.asarray(x, float), _PAD)
    fwd = _recursion(memoryview(ext), b0, b1, a1, zi * float(ext[0]))
    del ext
    back = np.frombuffer(_recursion(reversed(fwd), b0, b1, a1, zi * fwd[-1]))
    return back[::-1][_PAD: _PAD + n].copy()


def _biquad_filtfilt_twin(x, b0: float, b1: float, b2: float, a1: float, a2: float,
                          zi0: float, zi1: float) -> np.ndarray:
    """:func:`_biquad_filtfilt_kernel`: the odd extension by 9, ``sosfilt``'s steps
    forwards from ``(zi0, zi1)`` times the first value, backwards from them times the
    last output."""
    n = x.shape[0]
    pad = 9
    e = memoryview(_odd_extension(np.asarray(x, float), pad))
    first = e[0]
    for _ in range(2):
        z0 = zi0 * first
        z1 = zi1 * first
        out = array("d")
        put = out.append
        for u in e:
            o = b0 * u + z0
            z0 = b1 * u - a1 * o + z1
            z1 = b2 * u - a2 * o
            put(o)
        first = out[-1]
        e = reversed(out)  # the backward pass runs over the forward output, last first
    return np.frombuffer(out)[::-1][pad: pad + n].copy()


def _ready(dispatcher) -> bool:
    """Whether to call a kernel whose twin is scipy: it is compiled here or in numba's disk
    cache. Otherwise (a first run) the twin runs, and the compile-ahead helper of the
    analysis compiles the kernel for the next run (``imunav.filters`` is in its plan), so
    that no caller waits for the compiler; a process that only simulates keeps the twin."""
    if not compiled(dispatcher):
        return False
    if dispatcher.overloads:
        return True
    spec = getattr(dispatcher, "_imunav_kernel", None)
    return spec is None or not missing_from_cache([spec])


def _lfilter_zi(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``signal.lfilter_zi(b, a)`` of a normalised filter (``a[0] == 1``, ``len(b) ==
    len(a)``) with its own steps: the steady state ``(I - C^T) zi = b[1:] - a[1:] b[0]``
    of the companion matrix ``C``, solved by numpy (the same call scipy makes)."""
    n = a.shape[0]
    comp = np.zeros((n - 1, n - 1))
    comp[0] = -a[1:] / a[0]
    comp[1:, :-1] = np.eye(n - 2)
    return np.linalg.solve(np.eye(n - 1) - comp.T, b[1:] - a[1:] * b[0])


def lfilter1(x: np.ndarray, b0: float, a1: float, *, steady: bool = False) -> np.ndarray:
    """``signal.lfilter([b0], [1, a1], x, axis=0)`` of (N,) or (N, K) ``x``: the first-order
    recursion ``y[n] = b0 x[n] - a1 y[n-1]`` (from rest; ``steady=True``: from the steady
    state of the first value, ``zi = lfilter_zi * x[0]``), bit for bit scipy's."""
    x = np.asarray(x, float)
    if x.shape[0] == 0:
        return x.copy()
    x2 = x.reshape(x.shape[0], -1)
    b_coef, a_coef = np.array([b0, 0.0]), np.array([1.0, a1])
    z0 = (float(_lfilter_zi(b_coef, a_coef)[0]) * x2[0] if steady
          else np.zeros(x2.shape[1]))
    if not _ready(_lfilter1_kernel):  # the twin: the kernel's steps in Python floats
        return _lfilter1_twin(x2, float(b0), 0.0, float(a1), z0).reshape(x.shape)
    return _lfilter1_kernel(kernel_array(x2, dtype=float), float(b0), 0.0, float(a1),
                            kernel_array(z0, dtype=float)).reshape(x.shape)


def butter2_sos(wn: float) -> np.ndarray:
    """(1, 6) second-order section of the 2nd-order Butterworth low-pass with cut-off
    ``wn`` (a fraction of Nyquist, 0 < wn < 1): ``signal.butter(2, wn, output="sos")``
    bit for bit, by scipy's own steps for this case (the prototype's poles, the prewarped
    frequency scaling, the bilinear transform, the conjugate pair's polynomial with the
    double zero at -1, the gain on the numerator), in numpy: the same numbers matter, a
    last-bit change of a coefficient moved a score the analysis chooses by."""
    m = np.arange(-1, 2, 2, dtype=np.float64)  # buttap(2)
    p = -np.exp(1j * np.pi * m / (2 * 2))
    wo = float(2 * 2.0 * np.tan(np.pi * np.asarray(wn, dtype=np.float64) / 2.0))  # fs = 2
    p = wo * p  # lp2lp_zpk
    k = 1.0 * wo**2
    fs2 = 2.0 * 2.0  # bilinear_zpk: the gain from the analog poles, then the poles mapped
    k = k * np.real(np.prod(fs2 - np.zeros(0)) / np.prod(fs2 - p))
    p = (fs2 + p) / (fs2 - p)
    p = p[np.lexsort((abs(p.imag), p.real))]  # zpk2sos: the conjugate pair, as _cplxreal
    p1 = ((p[p.imag > 0] + p[p.imag < 0].conj()) / 2)[0]
    a = np.ones((1,), dtype=complex)
    for root in (p1, p1.conj()):
        a = np.convolve(a, np.stack((np.ones_like(p1), -root)), mode="full")
    b = np.ones((1,))
    for root in (np.float64(-1.0), np.float64(-1.0)):
        b = np.convolve(b, np.stack((np.ones_like(root), -root)), mode="full")
    sos = np.zeros((1, 6))
    sos[0, :3] = np.multiply(np.ones(1), b)
    sos[0, 3:] = np.real(a)
    sos[0][:3] *= np.asarray(k).real
    return sos


def sosfiltfilt2(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``signal.sosfiltfilt(sos, x)`` of one second-order section ``sos`` (1, 6) with
    ``a0 == 1`` and a 1-D ``x`` longer than 9 samples (odd padding by 9), bit for bit
    scipy's."""
    x = np.asarray(x, float)
    b, a = sos[0, :3], sos[0, 3:]
    zi = _lfilter_zi(b, a)
    coef = (*(float(v) for v in b), float(a[1]), float(a[2]), float(zi[0]), float(zi[1]))
    if not _ready(_biquad_filtfilt_kernel):  # the twin: the kernel's steps in Python floats
        return _biquad_filtfilt_twin(x, *coef)
    return _biquad_filtfilt_kernel(kernel_array(x, dtype=float), *coef)


def _check(cutoff_hz: float, fs_hz: float) -> None:
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ImunavError(f"filter: the sample rate must be positive, got {fs_hz}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < fs_hz / 2):
        raise ImunavError(
            f"filter: cut-off {cutoff_hz} Hz must be in (0, {fs_hz / 2:g}) Hz (half the rate)"
        )


def lowpass(
    x: np.ndarray,
    fs_hz: float,
    cutoff_hz: float,
    *,
    kind: FilterKind = "first",
    order: int = 2,
    zero_phase: bool = False,
) -> np.ndarray:
    """Low-pass ``x`` (N,) sampled at ``fs_hz``; returns (N,). ``order`` is for Butterworth.

    Zero-phase filtering runs the filter forwards and backwards: the magnitude response
    is squared (a first-order filter's -3 dB point moves to about 0.64 fc) and it is not
    causal (offline analysis only).
    """
    _check(cutoff_hz, fs_hz)
    x = np.asarray(x, float)
    n = x.shape[0]
    if n == 0:
        return x.copy()
    if kind == "first":
        a = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz / fs_hz)
        b_coef, a_coef = np.array([a]), np.array([1.0, a - 1.0])
        if zero_phase and n > 6:
            # filtfilt(b, a, x, padtype="odd", padlen=3) in one compiled pass
            return _filtfilt1(x, None, a)[0]
        return lfilter1(x, float(b_coef[0]), float(a_coef[1]), steady=True)
    if kind == "butter":
        if order < 1:
            raise ImunavError(f"filter: Butterworth order must be >= 1, got {order}")
        from scipy import signal

        sos = signal.butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
        if zero_phase and n > 3 * (2 * sos.shape[0] + 1):
            return signal.sosfiltfilt(sos, x, padtype="odd")
        zi = signal.sosfilt_zi(sos) * x[0]
        return signal.sosfilt(sos, x, zi=zi)[0]
    raise ImunavError(f"filter: unknown kind {kind!r}; use 'first' or 'butter'")


def highpass(x: np.ndarray, fs_hz: float, cutoff_hz: float, **kw) -> np.ndarray:
    """The complement ``x - lowpass(x)`` (same keywords as :func:`lowpass`)."""
    x = np.asarray(x, float)
    return x - lowpass(x, fs_hz, cutoff_hz, **kw)


def weighted_lowpass(
    x: np.ndarray, w: np.ndarray, fs_hz: float, cutoff_hz: float, **kw
) -> np.ndarray:
    """Low-pass of ``x`` that ignores the samples with weight 0.

    First-order filter: the normalised form ``lowpass(w x) / lowpass(w)`` (its impulse
    response is positive, so the denominator never rings): through a run of zero weights
    the output holds (causal) or bridges (zero-phase) the estimate from the trusted
    samples around. Butterworth (whose impulse response has negative lobes, so that a
    normalised form can divide by a ringing denominator): the zero-weight samples are
    replaced by that first-order estimate (same cut-off and phase mode), then the
    Butterworth filter runs over the bridged series. ``w`` (N,)
    must be >= 0 (fractional weights are used by the first-order form only; the
    Butterworth form trusts every sample with w > 0). Same keywords as :func:`lowpass`.
    """
    x = np.asarray(x, float)
    w = np.clip(np.asarray(w, float), 0.0, None)
    ok = (w > 0) & np.isfinite(x)
    if not ok.any():
        raise ImunavError("weighted low-pass: every sample has zero weight")
    if kw.get("kind", "first") == "butter":
        if ok.all():
            return lowpass(x, fs_hz, cutoff_hz, **kw)
        # bridge the gaps with the (positive-kernel) first-order estimate, then filter
        first = {k: v for k, v in kw.items() if k not in ("kind", "order")}
        bridge = weighted_lowpass(x, w, fs_hz, cutoff_hz, kind="first", **first)
        return lowpass(np.where(ok, x, bridge), fs_hz, cutoff_hz, **kw)
    if not ok.all():
        w = np.where(ok, w, 0.0)
        x = np.where(ok, x, 0.0)
    num, den = _lowpass2(w * x, w, fs_hz, cutoff_hz, **kw)
    good = den > 1e-3 * float(np.max(den))
    if good.all():
        return num / den
    out = np.full(x.shape[0], np.nan)
    out[good] = num[good] / den[good]
    if not good.all():
        i = np.arange(x.shape[0])
        out[~good] = np.interp(i[~good], i[good], out[good])
    return out


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """(N,) centred moving average over ``window`` samples (shrinking at the ends).

    Cumulative-sum form: O(N) for any window. ``x`` must be finite. One compiled pass
    (the same running sum and divisions as the array form, so the same bits).
    """
    x = np.asarray(x, float)
    if window <= 1 or x.shape[0] == 0:
        return x.copy()
    if x.ndim != 1 or not compiled(_moving_average_kernel):  # the twin: the same bits
        return _moving_average_array(x, window)
    return _moving_average_kernel(kernel_array(x), int(window))


def _moving_average_array(x: np.ndarray, window: int) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(x)])
    n = x.shape[0]
    i = np.arange(n)
    lo = np.clip(i - window // 2, 0, n)
    hi = np.clip(i + window - window // 2, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


def _filtfilt1(x1: np.ndarray, x2: np.ndarray | None, a: float
               ) -> tuple[np.ndarray, np.ndarray | None]:
    """The zero-phase first-order low-pass (``a`` = 1 - exp(-2 pi fc / fs)) of ``x1`` and
    ``x2`` (or None), exactly as ``signal.filtfilt`` runs it (``len > 6``)."""
    b_coef, a_coef = np.array([a]), np.array([1.0, a - 1.0])
    zi = float(_lfilter_zi(np.array([a, 0.0]), a_coef)[0])
    x1 = kernel_array(x1, dtype=float)
    if not compiled(_filtfilt1_kernel):  # the twin: the kernel's steps in Python floats
        def ff(x):
            return _filtfilt1_twin(x, float(b_coef[0]), 0.0, float(a_coef[1]), zi)
        return ff(x1), (None if x2 is None else ff(kernel_array(x2, dtype=float)))
    x2c = np.empty(0) if x2 is None else kernel_array(x2, dtype=float)
    y1, y2 = _filtfilt1_kernel(x1, x2c, float(b_coef[0]), 0.0, float(a_coef[1]), zi)
    return y1, (None if x2 is None else y2)


def _lowpass2(x1: np.ndarray, x2: np.ndarray, fs_hz: float, cutoff_hz: float, *,
              kind: FilterKind = "first", order: int = 2, zero_phase: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(lowpass(x1), lowpass(x2))`` (same keywords), the two zero-phase first-order
    filters in one interleaved pass."""
    kw = dict(kind=kind, order=order, zero_phase=zero_phase)
    x1 = np.asarray(x1, float)
    x2 = np.asarray(x2, float)
    n = x1.shape[0]
    if kind == "first" and zero_phase and n > 6 and x2.shape == x1.shape and x1.ndim == 1:
        _check(cutoff_hz, fs_hz)
        a = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz / fs_hz)
        y1, y2 = _filtfilt1(x1, x2, a)
        return y1, y2
    return lowpass(x1, fs_hz, cutoff_hz, **kw), lowpass(x2, fs_hz, cutoff_hz, **kw)


def unwrap(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """``np.unwrap(p, axis=axis)`` (period 2 pi), bit for bit, in fewer passes.

    The correction ``mod(dd + pi, 2 pi) - pi - dd`` of a step ``dd`` is computed only at
    the steps of at least pi (and NaN ones): everywhere else numpy's correction is zero,
    and a running sum over exact zeros is the running sum of the rest. Float64 only
    (anything else goes to numpy).
    """
    a = np.asarray(p)
    if a.dtype != np.float64 or a.ndim == 0 or a.shape[axis] < 2:
        return np.unwrap(a, axis=axis)
    if a.ndim == 1:
        if not compiled(_unwrap_kernel):  # the twin: numpy itself
            return np.unwrap(a)
        return _unwrap_kernel(kernel_array(a))
    dd = np.diff(a, axis=axis)
    ad = np.abs(dd)
    sl = [slice(None)] * a.ndim
    sl[axis] = slice(1, None)
    sl = tuple(sl)
    if ad.size and ad.max() < np.pi:  # no step to correct (and no NaN, whose max is NaN): a + 0
        up = a.copy()
        up[sl] += 0.0
        return up
    ph = unwrap_correction(dd, ad)
    up = a.copy()
    up[sl] = a[sl] + ph.cumsum(axis)
    return up


def unwrap_correction(dd: np.ndarray, ad: np.ndarray | None = None) -> np.ndarray:
    """np.unwrap's correction of the steps ``dd`` (period 2 pi; 0 where ``|dd| < pi``),
    bit for bit; ``ad`` = ``abs(dd)`` when the caller has it."""
    jump = ~((np.abs(dd) if ad is None else ad) < np.pi)
    out = np.zeros_like(dd)
    if jump.any():
        dj = dd[jump]
        m = np.mod(dj - (-np.pi), 2 * np.pi) + (-np.pi)
        np.copyto(m, np.pi, where=(m == -np.pi) & (dj > 0))
        out[jump] = m - dj
    return out
