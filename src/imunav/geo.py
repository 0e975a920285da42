"""Geodesy edges: UTM from latitude/longitude and back, with pyproj.

One zone is used for a whole track (the zone of its first fix) so that it is continuous.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import Proj, Transformer

__all__ = [
    "utm_zone_of",
    "utm_band_of",
    "latlon_to_utm",
    "utm_to_latlon",
    "meridian_convergence_rad",
    "latlon_to_local_ned",
    "local_ned_to_latlon",
]

_BANDS = "CDEFGHJKLMNPQRSTUVWXX"


def utm_zone_of(lat_deg: float, lon_deg: float) -> int:
    """The standard UTM zone number of a point (Norway/Svalbard exceptions included)."""
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:
        zone = 32
    if 72.0 <= lat_deg < 84.0 and lon_deg >= 0.0:
        if lon_deg < 9.0:
            zone = 31
        elif lon_deg < 21.0:
            zone = 33
        elif lon_deg < 33.0:
            zone = 35
        elif lon_deg < 42.0:
            zone = 37
    return zone


def utm_band_of(lat_deg: float) -> str:
    """The UTM latitude band letter (C..X)."""
    i = int((min(max(lat_deg, -80.0), 84.0) + 80.0) // 8.0)
    return _BANDS[min(i, len(_BANDS) - 1)]


@lru_cache(maxsize=128)
def _transformer(zone: int, south: bool) -> Transformer:
    epsg = (32700 if south else 32600) + zone
    return Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)


def latlon_to_utm(
    lat_deg: np.ndarray, lon_deg: np.ndarray, zone: int | None = None, south: bool | None = None
) -> tuple[np.ndarray, np.ndarray, int, str]:
    """(easting m, northing m, zone, band) of WGS-84 points, all in one zone.

    ``zone``/``south`` default to those of the first finite point.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        nan = np.full(lat.shape, np.nan)
        return nan, nan.copy(), zone or 0, ""
    i0 = int(np.flatnonzero(ok)[0])
    if zone is None:
        zone = utm_zone_of(float(lat.flat[i0]), float(lon.flat[i0]))
    if south is None:
        south = bool(lat.flat[i0] < 0)
    e, n = _transformer(zone, south).transform(lon, lat)
    e = np.where(ok, e, np.nan)
    n = np.where(ok, n, np.nan)
    return np.asarray(e, float), np.asarray(n, float), zone, utm_band_of(float(lat.flat[i0]))


def utm_to_latlon(
    e_m: np.ndarray, n_m: np.ndarray, zone: int, south: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(latitude deg, longitude deg) of UTM points in ``zone``."""
    lon, lat = _transformer(zone, south).transform(
        np.asarray(e_m, float), np.asarray(n_m, float), direction="INVERSE"
    )
    return np.asarray(lat, float), np.asarray(lon, float)


@lru_cache(maxsize=128)
def _utm_proj(zone: int, south: bool) -> Proj:
    return Proj(proj="utm", zone=zone, south=south, ellps="WGS84")


def meridian_convergence_rad(
    lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, zone: int, south: bool = False
) -> np.ndarray:
    """Meridian convergence of UTM ``zone`` at WGS-84 points, radians: the angle from true
    north to grid north, so that true course = grid course + convergence (about -1.4 deg at
    71.09 W in zone 19). NaN where a point is not finite."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    out = np.full(np.broadcast(lat, lon).shape, np.nan)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if ok.any():
        lat_b, lon_b = np.broadcast_arrays(lat, lon)
        f = _utm_proj(int(zone), bool(south)).get_factors(lon_b[ok], lat_b[ok])
        out[ok] = np.radians(f.meridian_convergence)
    return out


@lru_cache(maxsize=32)
def _aeqd(lat0_deg: float, lon0_deg: float) -> Transformer:
    # azimuthal equidistant on the origin: x east, y north (true north at the origin), as
    # the simulator's tangent plane
    return Transformer.from_crs(
        "EPSG:4326", f"+proj=aeqd +lat_0={lat0_deg} +lon_0={lon0_deg} +datum=WGS84 +units=m",
        always_xy=True,
    )


def latlon_to_local_ned(
    lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
    origin: tuple[float, float, float],
) -> np.ndarray:
    """(N, 3) north, east, down metres of WGS-84 points on the tangent plane of
    ``origin`` = (lat deg, lon deg, alt m) (azimuthal equidistant; a NaN altitude gives a
    NaN down)."""
    lat0, lon0, alt0 = origin
    x, y = _aeqd(float(lat0), float(lon0)).transform(np.asarray(lon_deg, float),
                                                      np.asarray(lat_deg, float))
    d = -(np.asarray(alt_m, float) - alt0)
    return np.stack([np.asarray(y, float), np.asarray(x, float), d], axis=-1)


def local_ned_to_latlon(
    pos_ned_m: np.ndarray, origin: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(latitude deg, longitude deg, altitude m) of tangent-plane NED points (the inverse
    of :func:`latlon_to_local_ned`)."""
    lat0, lon0, alt0 = origin
    p = np.asarray(pos_ned_m, float)
    lon, lat = _aeqd(float(lat0), float(lon0)).transform(p[..., 1], p[..., 0],
                                                          direction="INVERSE")
    return np.asarray(lat, float), np.asarray(lon, float), alt0 - p[..., 2]
