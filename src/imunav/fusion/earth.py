"""The Earth model of the navigation filter (and of the simulator): WGS-84 gravity,
Earth rate and transport rate in a local-level NED frame.

Frames: ``_n`` is the local-level north-east-down frame (true north) of a tangent plane
at the drive's origin. SI units, radians. The simulator (:mod:`imunav.sim.sensors`) uses
these same functions, so that the filter's mechanisation and the simulated sensors agree
on every constant.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "EARTH_RATE_RADPS",
    "WGS84_A_M",
    "WGS84_E2",
    "normal_gravity",
    "earth_rate_ned",
    "transport_rate_ned",
    "radii_of_curvature_m",
]

EARTH_RATE_RADPS = 7.2921150e-5
"""WGS-84 rotation rate of the Earth, rad/s."""
WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis, m."""
WGS84_E2 = 6.69437999014e-3
"""WGS-84 first eccentricity squared."""
_A = WGS84_A_M
_E2 = WGS84_E2


def normal_gravity(lat_deg: float, alt_m: float = 0.0) -> float:
    """Somigliana normal gravity with the free-air correction, m/s^2 (down)."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / np.sqrt(1.0 - _E2 * s2)
    return float(g0 - 3.086e-6 * alt_m)


def earth_rate_ned(lat_deg: float) -> np.ndarray:
    """(3,) the Earth's rotation in NED at a latitude, rad/s."""
    lat = np.radians(lat_deg)
    return EARTH_RATE_RADPS * np.array([np.cos(lat), 0.0, -np.sin(lat)])


def radii_of_curvature_m(lat_deg: float) -> tuple[float, float]:
    """(meridian radius R_M, prime-vertical radius R_N) of WGS-84 at a latitude, m."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    rn = _A / np.sqrt(1.0 - _E2 * s2)
    rm = _A * (1.0 - _E2) / (1.0 - _E2 * s2) ** 1.5
    return float(rm), float(rn)


def transport_rate_ned(vel_n: np.ndarray, lat_deg: float, alt_m: float = 0.0) -> np.ndarray:
    """(N, 3) rotation of the local-level frame as it moves over the ellipsoid, rad/s."""
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    rn = _A / np.sqrt(1.0 - _E2 * s2)  # prime vertical
    rm = _A * (1.0 - _E2) / (1.0 - _E2 * s2) ** 1.5  # meridian
    ve, vn = vel_n[:, 1], vel_n[:, 0]
    return np.stack(
        [ve / (rn + alt_m), -vn / (rm + alt_m), -ve * np.tan(lat) / (rn + alt_m)], axis=1
    )
