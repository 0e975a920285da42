"""An exact median of large 1-D arrays, faster than ``np.median`` (one shared helper).

``np.median`` partitions a copy of the whole array; on the 1,000,000 sample intervals the
analysis takes medians of (rates, step sizes, biases) that is ~15 ms each. Here a strided
sample brackets the middle, the values below the bracket are counted and only those inside
it are partitioned: the same order statistics, so the same value, bit for bit (including
np.median's mean of the two middle values for an even size). NaN anywhere gives NaN, as
np.median does.
"""

from __future__ import annotations

import numpy as np

__all__ = ["median"]


def median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1-D array, exactly; faster from 20,000 values."""
    x = np.asarray(x)
    n = x.shape[0]
    if n < 20_000 or x.ndim != 1:
        return float(np.median(x))
    k_lo, k_hi = (n - 1) // 2, n // 2  # the middle rank(s)
    sample = np.sort(x[:: n // 2000])
    m = sample.shape[0]
    if np.isnan(sample[-1]):  # NaN sorts last: np.median's answer is NaN
        return float(np.median(x))
    for width in (0.02, 0.1):
        lo = sample[max(int(m * (0.5 - width)), 0)]
        hi = sample[min(int(m * (0.5 + width)), m - 1)]
        below = int(np.count_nonzero(x < lo))
        inside = x[(x >= lo) & (x <= hi)]
        above = int(np.count_nonzero(x > hi))
        if below + inside.shape[0] + above != n:  # NaN outside the sample
            return float(np.median(x))
        if below <= k_lo and below + inside.shape[0] > k_hi:
            part = np.partition(inside, [k_lo - below, k_hi - below])
            # np.median's own last step: the mean of the middle element(s)
            return float(np.mean(part[k_lo - below: k_hi - below + 1]))
    return float(np.median(x))
