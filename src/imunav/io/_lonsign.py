"""The longitude-sign check of an import: evidence gathered here, decided by
:func:`imunav.hemisphere.decide_lon_sign`.

Two steps. :func:`at_import` (in :func:`._streams.build_gps`) uses what the GPS file
itself says: the raw sentences' E/W, a stated UTM zone, recorded UTM coordinates.
:func:`with_imu` (in :func:`imunav.io.load`, once the IMU and GPS of a run are both
known) adds the IMU's evidence (handedness, declination, inclination) and decides again
on the data as it then is. Every piece of evidence is kept in the GPS stream's
``StreamInfo.inferences`` in words.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..geo import latlon_to_utm
from ..hemisphere import (
    STRONG,
    Evidence,
    SignDecision,
    decide_lon_sign,
    imu_evidence,
    sentence_evidence,
    zone_evidence,
)
from ..model import Recording

__all__ = ["at_import", "with_imu", "utm_fields_evidence", "relative", "inference_lines"]

_TAG = "longitude sign: "


def utm_fields_evidence(lat: np.ndarray, lon: np.ndarray, utm_e: np.ndarray | None,
                        utm_n: np.ndarray | None) -> tuple[list[Evidence], float | None]:
    """Recorded UTM coordinates against the recorded position and the one with the
    opposite longitude sign; and the median distance to the recorded position (m)."""
    if utm_e is None or utm_n is None or lat.size == 0:
        return [], None
    re_, rn = np.asarray(utm_e, float), np.asarray(utm_n, float)
    fin = np.isfinite(re_) & np.isfinite(rn) & (re_ != 0) & np.isfinite(lat) & np.isfinite(lon)
    if not fin.any():
        return [], None
    e, n, _, _ = latlon_to_utm(lat[fin], lon[fin])
    d = float(np.median(np.hypot(re_[fin] - e, rn[fin] - n)))
    if d <= 10.0:
        return [Evidence("UTM fields", "as_recorded", 0, f"agree with latitude/longitude ({d:.2g} m)")], d
    e2, n2, _, _ = latlon_to_utm(lat[fin], -lon[fin])
    d2 = float(np.median(np.hypot(re_[fin] - e2, rn[fin] - n2)))
    if d2 <= 10.0:
        return [Evidence("UTM fields", "flipped", STRONG,
                         f"the recorded UTM coordinates match the opposite longitude sign "
                         f"({d2:.2g} m; {d:.3g} m from the recorded one)")], d
    return [], d


def at_import(lat: np.ndarray, lon: np.ndarray, *, lon_hemisphere, utm_e, utm_n, zone, band,
              option: str) -> tuple[np.ndarray, SignDecision, float | None]:
    """(longitudes after the decision, the decision, median UTM-field distance m) from
    what the GPS file says."""
    ev = sentence_evidence(lon, lon_hemisphere)
    utm_ev, dist = utm_fields_evidence(lat, lon, utm_e, utm_n)
    ev += utm_ev + zone_evidence(lat, lon, zone, band)
    dec = decide_lon_sign(ev, lon, option)
    return (-lon if dec.flip else lon), dec, dist


def relative(dec: SignDecision) -> tuple[Evidence, ...]:
    """The decision's evidence about the data after it (when the sign was flipped,
    evidence against the recorded sign supports the new one)."""
    if not dec.flip:
        return dec.evidence
    swap = {"as_recorded": "flipped", "flipped": "as_recorded", "neither": "neither"}
    return tuple(replace(e, says=swap[e.says]) for e in dec.evidence)  # type: ignore[arg-type]


def inference_lines(evidence: tuple[Evidence, ...]) -> list[str]:
    """Evidence (about the data as it is) as inference sentences."""
    word = {"as_recorded": "supports the sign", "flipped": "against the sign",
            "neither": "not telling"}
    return [f"{_TAG}{e.source} {word[e.says]}: {e.detail}" for e in evidence]


def with_imu(rec: Recording, option: str) -> Recording:
    """``rec`` with the IMU's evidence on the longitude sign added and the decision made
    again on the data as it is (a lost sign that only the IMU can see is fixed here)."""
    gps, imu = rec.gps, rec.imu
    if gps is None or imu is None or len(gps) < 5 or len(imu) < 10 or option in ("keep",):
        return rec
    try:
        with np.errstate(all="ignore"):  # garbage samples make NaN / inf: not telling
            ev_imu = imu_evidence(imu.stamp_s, imu.acc_b, imu.gyro_b, imu.mag_b, gps.stamp_s,
                                  gps.lat_deg, gps.lon_deg)
    except (ValueError, FloatingPointError, IndexError):  # too little to tell
        return rec
    if not ev_imu:
        return rec
    gi = next((k for k, s in enumerate(rec.streams) if s.kind == "gps"), None)
    kept = list(rec.streams[gi].lon_evidence) if gi is not None else []
    dec = decide_lon_sign(kept + ev_imu, gps.lon_deg, option)
    lines = inference_lines(tuple(ev_imu))
    warnings = list(rec.warnings)
    if dec.flip:
        lon = -gps.lon_deg
        e, n, zone, band = latlon_to_utm(gps.lat_deg, lon)
        gps = replace(gps, lon_deg=lon, utm_e_m=e, utm_n_m=n, utm_zone=int(zone), utm_band=band)
        warnings.append(f"{', '.join(rec.sources)}: {dec.reason}")
        lines.append(f"{_TAG}corrected ({dec.status}) from the IMU's evidence")
    elif dec.status == "doubtful":
        warnings.append(f"{', '.join(rec.sources)}: {dec.reason}")
    streams = list(rec.streams)
    if gi is not None:
        streams[gi] = replace(streams[gi], inferences=streams[gi].inferences + tuple(lines),
                              lon_evidence=relative(dec))
    return replace(rec, gps=gps, streams=tuple(streams), warnings=tuple(warnings))
