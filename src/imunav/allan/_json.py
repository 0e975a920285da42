"""NaN-safe JSON numbers of the Allan results (NaN <-> null)."""

from __future__ import annotations

import math


def _json_float(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _from_json_float(x) -> float:
    return float("nan") if x is None else float(x)
