"""Arrays as the compiled kernels take them (one numba specialization per kernel)."""

from __future__ import annotations

import numpy as np

__all__ = ["kernel_array"]


def kernel_array(x, dtype=float) -> np.ndarray:
    """``x`` as a C-contiguous, writable array of ``dtype``, copied only when it is not one.

    numba types a read-only array (``np.frombuffer``, ``flags.writeable = False``, a
    cached result) apart from a writable one, so passing one as it is would compile a
    second specialization of the kernel at run time; a strided or other-dtype array is
    copied as ``np.ascontiguousarray`` would."""
    return np.require(x, dtype, ("C", "W"))
