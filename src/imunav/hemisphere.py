"""Is the GPS longitude's sign right? Evidence in, decision out.

A GPS driver that drops the sign of the longitude (``71.09`` for Boston's ``-71.09``) puts
the drive in Kazakhstan; when it computes its UTM fields from that wrong longitude (zone 42),
latitude/longitude and UTM still agree with each other. What can tell:

* the raw ``$GPGGA`` sentence's ``E``/``W`` letter where the file recorded it (the receiver's
  own word: strong);
* a stated UTM zone number computed from the true position (strong); a stated band letter
  tells the latitude's hemisphere;
* the IMU: a track whose longitude (or latitude) lost its sign is the mirror image of the
  drive, so it turns left where the gyro turns right (the *handedness*, strong when the car
  turned); the inclination of the field against gravity (no GPS course needed) and the
  declination that the GPS course shows against the magnetometer heading, each against the
  World Magnetic Model at both candidate positions (moderate: hard iron and disturbances
  bias both).

:func:`decide_lon_sign` weighs the evidence: clear (strong evidence one way, none the other)
-> the sign is fixed with a warning that says why; mixed or weak -> a warning and the
recorded sign kept; ``option`` 'keep' / 'east' / 'west' overrides (``--lon-sign``). Pure
functions on arrays; :mod:`imunav.io` gathers the evidence and applies the decision.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "Evidence",
    "SignDecision",
    "decide_lon_sign",
    "sentence_evidence",
    "zone_evidence",
    "imu_evidence",
    "STRONG",
    "MODERATE",
]

STRONG = 2
"""Weight of evidence that alone settles the sign (raw sentence, UTM zone, handedness)."""
MODERATE = 1
"""Weight of evidence that only supports (inclination, declination)."""

Says = Literal["as_recorded", "flipped", "neither"]


@dataclass(frozen=True)
class Evidence:
    """One piece of evidence about the longitude's sign."""

    source: str
    """What it comes from: 'raw sentence', 'UTM zone', 'handedness', 'inclination', ..."""
    says: Says
    """'as_recorded': the recorded sign is right; 'flipped': the opposite sign is;
    'neither': measured but not telling."""
    weight: int
    """:data:`STRONG` or :data:`MODERATE` (0 for 'neither')."""
    detail: str
    """The numbers, in a sentence."""


@dataclass(frozen=True)
class SignDecision:
    """What to do with the longitude's sign, and why."""

    flip: bool
    """True: negate every longitude."""
    status: Literal["consistent", "fixed", "doubtful", "forced", "kept", "no_evidence"]
    """'consistent': the evidence agrees with the recorded sign; 'fixed': it clearly says
    the opposite and the sign is flipped; 'doubtful': evidence is mixed or weak (kept as
    recorded, warned); 'forced': ``--lon-sign east|west``; 'kept': ``--lon-sign keep``;
    'no_evidence': nothing to check against."""
    reason: str
    """One sentence for the user (empty when consistent)."""
    evidence: tuple[Evidence, ...] = ()


def _say(ev: Sequence[Evidence]) -> str:
    return "; ".join(f"{e.source}: {e.detail}" for e in ev)


def decide_lon_sign(evidence: Sequence[Evidence], lon_deg: np.ndarray,
                    option: str = "auto") -> SignDecision:
    """The decision from the evidence (see the module docstring).

    Args:
        evidence: what :func:`sentence_evidence`, :func:`zone_evidence` and
            :func:`imu_evidence` found.
        lon_deg: (M,) the recorded longitudes, degrees east.
        option: 'auto', 'keep', 'east' or 'west' (``ImportOptions.lon_sign``).
    """
    ev = tuple(evidence)
    lon = np.asarray(lon_deg, float)
    med = float(np.nanmedian(lon)) if np.isfinite(lon).any() else 0.0
    if option in ("east", "west"):
        flip = (med < 0) if option == "east" else (med > 0)
        return SignDecision(flip, "forced", f"longitude forced {option} by --lon-sign {option}", ev)
    if option == "keep":
        return SignDecision(False, "kept", "", ev)
    pro = [e for e in ev if e.says == "flipped"]
    con = [e for e in ev if e.says == "as_recorded"]
    w_pro = sum(e.weight for e in pro)
    w_con = sum(e.weight for e in con)
    if not pro:
        return SignDecision(False, "consistent" if con else "no_evidence", "", ev)
    if w_pro >= STRONG and w_con == 0:
        return SignDecision(True, "fixed", (
            f"the longitude sign looks lost ({med:+.4f} recorded): {_say(pro)}; corrected to "
            f"{-med:+.4f} (override with --lon-sign keep|east|west)"), ev)
    return SignDecision(False, "doubtful", (
        f"the longitude sign ({med:+.4f}) is doubtful: against it {_say(pro)}"
        + (f"; for it {_say(con)}" if con else "")
        + "; kept as recorded (force with --lon-sign east|west)"), ev)


def sentence_evidence(lon_deg: np.ndarray, lon_hemisphere: np.ndarray | None) -> list[Evidence]:
    """The raw sentences' E/W letters (``lon_hemisphere`` +1 E, -1 W, 0 unknown) against the
    recorded signs, on the fixes that have both."""
    if lon_hemisphere is None:
        return []
    lon = np.asarray(lon_deg, float)
    h = np.asarray(lon_hemisphere)
    both = (h != 0) & np.isfinite(lon) & (lon != 0)
    n = int(np.count_nonzero(both))
    if n == 0:
        return []
    agree = int(np.count_nonzero(np.sign(lon[both]) == h[both]))
    letter = "E" if np.median(h[both]) > 0 else "W"
    if agree == n:
        return [Evidence("raw sentence", "as_recorded", STRONG, f"all {n} GGA sentences say {letter}")]
    if agree == 0:
        return [Evidence("raw sentence", "flipped", STRONG, f"all {n} GGA sentences say {letter}")]
    return [Evidence("raw sentence", "neither", 0, f"{n - agree} of {n} GGA sentences disagree")]


def _band_is_north(band: str) -> bool | None:
    b = band.strip().upper()[:1]
    if not b or not ("C" <= b <= "X") or b in "IO":
        return None
    return b >= "N"


def zone_evidence(lat_deg: np.ndarray, lon_deg: np.ndarray, zone: np.ndarray | None,
                  band: Sequence[str] | None = None) -> list[Evidence]:
    """A stated UTM zone number (and band letter) against the zone of the recorded position
    and of the position with the opposite longitude sign."""
    from .geo import utm_zone_of

    out: list[Evidence] = []
    lat = np.asarray(lat_deg, float)
    lon = np.asarray(lon_deg, float)
    ok = np.isfinite(lat) & np.isfinite(lon) & (lon != 0)
    if not ok.any():
        return out
    la, lo = float(np.median(lat[ok])), float(np.median(lon[ok]))
    if zone is not None:
        z = np.asarray(zone, float)
        z = z[np.isfinite(z) & (z >= 1) & (z <= 60)]
        if z.size:
            zs = int(np.median(z))
            z_rec, z_flip = utm_zone_of(la, lo), utm_zone_of(la, -lo)
            if abs(lo) < 3.0:
                pass  # both signs in the same or neighbouring zones: not telling
            elif zs == z_rec and zs != z_flip:
                # no weight: a driver that lost the sign computes its zone from the same
                # wrong longitude, so agreement is not independent evidence
                out.append(Evidence("UTM zone", "as_recorded", 0,
                                    f"the file's zone {zs} is the recorded position's (it may "
                                    "be computed from it)"))
            elif zs == z_flip and zs != z_rec:
                out.append(Evidence("UTM zone", "flipped", STRONG,
                                    f"the file's zone {zs} is that of longitude {-lo:+.4f}, not "
                                    f"{lo:+.4f} (zone {z_rec})"))
    if band is not None:
        north = [b for b in (_band_is_north(str(x)) for x in band[:50]) if b is not None]
        if north and abs(la) > 1.0:
            says_north = sum(north) * 2 > len(north)
            if says_north != (la > 0):
                out.append(Evidence("UTM band", "neither", 0,
                                    f"the file's band letters put the drive in the "
                                    f"{'northern' if says_north else 'southern'} hemisphere, "
                                    f"the latitude {la:+.4f} does not (a latitude sign lost?)"))
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def imu_evidence(
    imu_stamp_s: np.ndarray,
    acc_b: np.ndarray,
    gyro_b: np.ndarray,
    mag_b: np.ndarray,
    gps_stamp_s: np.ndarray,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    *,
    min_speed_mps: float = 3.0,
) -> list[Evidence]:
    """Handedness (gyro turns vs GPS track turns), inclination (field against gravity) and
    declination (GPS course minus magnetometer heading) against the WMM at the recorded
    position and at the opposite longitude.

    Args:
        imu_stamp_s: (N,) s; ``acc_b`` / ``gyro_b`` / ``mag_b``: (N, 3) FRD m/s^2, rad/s,
            tesla (NaN where absent).
        gps_stamp_s: (M,) s on the IMU's clock; ``lat_deg`` / ``lon_deg``: (M,) as recorded.
    """
    from .magmodel import earth_field

    out: list[Evidence] = []
    t = np.asarray(imu_stamp_s, float)
    tg = np.asarray(gps_stamp_s, float)
    lat = np.asarray(lat_deg, float)
    lon = np.asarray(lon_deg, float)
    okg = np.isfinite(tg) & np.isfinite(lat) & np.isfinite(lon)
    tg, lat, lon = tg[okg], lat[okg], lon[okg]
    if t.size < 10 or tg.size < 5:
        return out
    # a car turns and tilts slowly: 50 Hz carries all of it (a 400 Hz run is cut 8-fold)
    dt0 = float(np.median(np.diff(t[:1000])))
    stride = max(1, int((1.0 / dt0) // 50.0)) if dt0 > 0 else 1
    t, acc_b, gyro_b, mag_b = t[::stride], acc_b[::stride], gyro_b[::stride], mag_b[::stride]
    inside = (tg >= t[0]) & (tg <= t[-1])
    tg, lat, lon = tg[inside], lat[inside], lon[inside]
    la0, lo0 = float(np.median(lat)) if lat.size else 0.0, float(np.median(lon)) if lon.size else 0.0
    # gravity direction (down) per sample: a 1 s running mean of the specific force
    acc = np.asarray(acc_b, float)
    k = max(1, int(round(1.0 / max(float(np.median(np.diff(t))), 1e-3))))
    fin_a = np.all(np.isfinite(acc), axis=1)
    if fin_a.sum() < 10:
        return out
    a = np.where(fin_a[:, None], acc, 0.0)
    c = np.cumsum(np.vstack([np.zeros((1, 3)), a]), axis=0)
    cn = np.cumsum(np.concatenate([[0], fin_a.astype(float)]))
    i0 = np.clip(np.arange(t.size) - k // 2, 0, t.size)
    i1 = np.clip(np.arange(t.size) + k // 2 + 1, 0, t.size)
    mean_a = (c[i1] - c[i0]) / np.maximum(cn[i1] - cn[i0], 1)[:, None]
    down = -mean_a / np.maximum(np.linalg.norm(mean_a, axis=1), 1e-9)[:, None]
    # --- handedness: heading change from the gyro vs from the GPS track, per fix interval
    if tg.size >= 6:
        e = np.radians(lon - lo0) * 6371e3 * np.cos(np.radians(la0))
        n = np.radians(lat - la0) * 6371e3
        de, dn, dt = np.diff(e), np.diff(n), np.diff(tg)
        v = np.hypot(de, dn) / np.maximum(dt, 1e-6)
        course = np.arctan2(de, dn)
        moving = (v[1:] > min_speed_mps) & (v[:-1] > min_speed_mps) & (dt[1:] < 3) & (dt[:-1] < 3)
        d_gps = _wrap(np.diff(course))
        yaw_rate = np.einsum("ij,ij->i", np.nan_to_num(np.asarray(gyro_b, float)), down)
        psi = np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * np.diff(t))])
        mid = 0.5 * (tg[1:] + tg[:-1])
        d_gyro = np.diff(np.interp(mid, t, psi))
        m = moving & np.isfinite(d_gyro)
        turned = float(np.sum(np.abs(d_gps[m]))) if m.any() else 0.0
        if m.sum() >= 8 and turned > np.radians(90.0):
            r = float(np.sum(d_gps[m] * d_gyro[m]) / np.sqrt(np.sum(d_gps[m] ** 2) * np.sum(d_gyro[m] ** 2)))
            txt = (f"over {int(m.sum())} moving fix intervals turning {np.degrees(turned):.0f} deg "
                   f"in all, the GPS track's turns and the gyro's correlate at {r:+.2f}")
            if r > 0.5:
                out.append(Evidence("handedness", "as_recorded", STRONG, txt))
            elif r < -0.5:
                out.append(Evidence("handedness", "flipped", STRONG, txt + " (a mirrored track)"))
            else:
                out.append(Evidence("handedness", "neither", 0, txt))
    # --- inclination: the field's angle below the horizontal, from the field and gravity
    mag = np.asarray(mag_b, float)
    fin_m = np.all(np.isfinite(mag), axis=1) & fin_a
    if fin_m.sum() >= 10 and lat.size:
        mn = np.linalg.norm(mag[fin_m], axis=1)
        dip = np.degrees(np.arcsin(np.clip(np.einsum("ij,ij->i", mag[fin_m], down[fin_m]) / np.maximum(mn, 1e-12), -1, 1)))
        dip_m = float(np.median(dip))
        f_rec = earth_field(la0, lo0, float(tg[0]))
        f_flp = earth_field(la0, -lo0, float(tg[0]))
        i_rec, i_flp = np.degrees(f_rec.inclination_rad), np.degrees(f_flp.inclination_rad)
        gap = abs(i_rec - i_flp)
        txt = (f"field {dip_m:.1f} deg below the horizontal; WMM {i_rec:.1f} deg at the recorded "
               f"position, {i_flp:.1f} deg at longitude {-lo0:+.2f}")
        tol = 4.0  # hard iron and the car body tilt the measured field by a few degrees
        d_rec, d_flp = abs(dip_m - i_rec), abs(dip_m - i_flp)
        if gap > 2 * tol and d_flp < tol < d_rec:
            out.append(Evidence("inclination", "flipped", MODERATE, txt))
        elif gap > 2 * tol and d_rec < tol < d_flp:
            out.append(Evidence("inclination", "as_recorded", MODERATE, txt))
        else:
            out.append(Evidence("inclination", "neither", 0, txt))
        # --- declination: GPS course minus the levelled magnetometer heading, fitted with
        # a constant plus the first harmonic of the heading (what hard iron adds)
        if tg.size >= 10:
            out.extend(_declination(t, mag, down, fin_m, tg, lat, lon, la0, lo0,
                                    np.degrees(f_rec.declination_rad), np.degrees(f_flp.declination_rad),
                                    min_speed_mps))
    return out


def _declination(t, mag, down, fin_m, tg, lat, lon, la0, lo0, dec_rec, dec_flp, vmin) -> list[Evidence]:
    e = np.radians(lon - lo0) * 6371e3 * np.cos(np.radians(la0))
    n = np.radians(lat - la0) * 6371e3
    dt = np.diff(tg)
    v = np.hypot(np.diff(e), np.diff(n)) / np.maximum(dt, 1e-6)
    course = np.arctan2(np.diff(e), np.diff(n))
    mid = 0.5 * (tg[1:] + tg[:-1])
    use = (v > vmin) & (dt < 3)
    if use.sum() < 10:
        return []
    # levelled field: horizontal components in a frame with x along the body x projected
    idx = np.clip(np.searchsorted(t, mid[use]), 0, t.size - 1)
    ok = fin_m[idx]
    idx = idx[ok]
    if idx.size < 10:
        return []
    d = down[idx]
    m = mag[idx]
    x = np.array([1.0, 0.0, 0.0]) - d[:, :1] * d  # body x, levelled
    x /= np.maximum(np.linalg.norm(x, axis=1), 1e-9)[:, None]
    y = np.cross(d, x)  # right, levelled
    heading = np.arctan2(-np.einsum("ij,ij->i", m, y), np.einsum("ij,ij->i", m, x))
    c = course[use][ok]
    out = []
    fits = {}
    for name, cc, dec in (("recorded", c, dec_rec), ("flipped", -c, dec_flp)):
        r = _wrap(cc - heading)
        A = np.column_stack([np.ones_like(cc), np.cos(cc), np.sin(cc)])
        z = np.exp(1j * r)  # fit on the unit circle: no wrap trouble
        coef, *_ = np.linalg.lstsq(A, np.column_stack([z.real, z.imag]), rcond=None)
        c0 = np.degrees(np.arctan2(coef[0, 1], coef[0, 0]))
        resid = np.degrees(_wrap(r - np.arctan2(A @ coef[:, 1], A @ coef[:, 0])))
        fits[name] = (c0, float(np.sqrt(np.mean(resid ** 2))), dec)
    (c_r, s_r, d_r), (c_f, s_f, d_f) = fits["recorded"], fits["flipped"]
    err_r = abs(float(np.degrees(_wrap(np.radians(c_r - d_r)))))
    err_f = abs(float(np.degrees(_wrap(np.radians(c_f - d_f)))))
    txt = (f"GPS course minus magnetometer heading {c_r:+.1f} deg (WMM declination {d_r:+.1f} "
           f"deg at the recorded position); with the opposite sign {c_f:+.1f} deg (WMM "
           f"{d_f:+.1f} deg)")
    tol = 8.0
    if abs(d_r - d_f) > 2 * tol and err_f < tol < err_r and s_f <= s_r:
        out.append(Evidence("declination", "flipped", MODERATE, txt))
    elif abs(d_r - d_f) > 2 * tol and err_r < tol < err_f and s_r <= s_f:
        out.append(Evidence("declination", "as_recorded", MODERATE, txt))
    else:
        out.append(Evidence("declination", "neither", 0, txt))
    return out
