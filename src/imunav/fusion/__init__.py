"""GPS-aided inertial navigation: a strapdown mechanisation, an error-state Kalman filter
over it with GPS, car constraints and stops, an RTS smoother, and the outage test.

Laid out by concept as the navigation field does (KF-GINS, pyins): :mod:`.earth` (gravity,
Earth rate), :mod:`.strapdown` (mechanisation), :mod:`.states` (the named error-state
index), :mod:`.measurements` (each returns innovation, Jacobian, variance), :mod:`.alignment`,
:mod:`.mounting`, :mod:`.ekf` (the compiled filter engine), :mod:`.smoother` (RTS),
:mod:`.outages` (the outage test) and :mod:`.core` (``fuse``). See ``docs/fusion.md``.
"""

from __future__ import annotations

from .alignment import Alignment, align, static_tilt
from .core import FilterProblem, ForwardRun, FusionResult, FusionSettings, MagAiding, fuse
from .earth import EARTH_RATE_RADPS, earth_rate_ned, normal_gravity, transport_rate_ned
from .mounting import Mounting, estimate_mounting, mounting_from_angles, parse_mount
from .outages import OutageResult, OutageStats, evaluate_outages
from .strapdown import EarthModel, earth_model, strapdown

__all__ = [
    "fuse",
    "FusionSettings",
    "FusionResult",
    "FilterProblem",
    "ForwardRun",
    "MagAiding",
    "evaluate_outages",
    "OutageResult",
    "OutageStats",
    "Alignment",
    "align",
    "static_tilt",
    "Mounting",
    "estimate_mounting",
    "mounting_from_angles",
    "parse_mount",
    "strapdown",
    "EarthModel",
    "earth_model",
    "EARTH_RATE_RADPS",
    "earth_rate_ned",
    "normal_gravity",
    "transport_rate_ned",
]
