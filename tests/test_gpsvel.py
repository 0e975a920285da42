import numpy as np
import pytest

from imunav.geo import latlon_to_utm, utm_to_latlon
from imunav.gpsvel import gps_velocity
from imunav.model import GpsData


def _gps_from_utm(t, e, n, zone=19):
    lat, lon = utm_to_latlon(e, n, zone)
    e2, n2, z, band = latlon_to_utm(lat, lon, zone=zone)
    m = t.shape[0]
    return GpsData(
        stamp_s=t, lat_deg=lat, lon_deg=lon, alt_m=np.zeros(m), utm_e_m=e2, utm_n_m=n2,
        utm_zone=z, utm_band=band, fix_quality=np.ones(m, np.int16), hdop=np.ones(m),
        num_sats=np.full(m, 8, np.int16), speed_mps=np.full(m, np.nan),
        course_rad=np.full(m, np.nan),
    )


def test_straight_line_speed_and_course():
    t = np.arange(0.0, 60.0)
    # 10 m/s towards grid north-east
    e = 327000 + 10 * np.sin(np.pi / 4) * t
    n = 4689000 + 10 * np.cos(np.pi / 4) * t
    v = gps_velocity(_gps_from_utm(t, e, n))
    np.testing.assert_allclose(v.speed_mps, 10.0, rtol=1e-6)
    # grid course 45 deg; true course = grid + convergence (about -1.3 deg at 71.09 W, zone 19)
    course_deg = np.degrees(v.course_rad)
    assert np.all(np.abs(course_deg - 45.0) < 2.0)
    assert np.all(course_deg < 45.0)  # west of the central meridian (69 W) grid north lies west of true north


def test_repeated_fixes_and_gap():
    t = np.arange(0.0, 20.0)
    e = 327000 + 5.0 * t
    n = 4689000 + 0 * t
    e[5] = e[4]  # a repeated fix
    t = np.concatenate([t[:10], t[10:] + 30.0])  # a 31 s gap
    v = gps_velocity(_gps_from_utm(t, e, n))
    assert v.repeated[5]
    ok = np.isfinite(v.speed_mps)
    assert np.nanmedian(v.speed_mps[ok]) == pytest.approx(5.0, rel=0.05)
    # no velocity across the gap
    assert not np.isfinite(v.speed_mps[9]) or abs(v.speed_mps[9] - 5.0) < 0.5
    assert not np.isfinite(v.speed_mps[10]) or abs(v.speed_mps[10] - 5.0) < 0.5


# --- the shared GPS latency estimate ------------------------------------------------------
def _turning_drive(lag, antenna_m, seed=0):
    """A car (reference at the rotation centre) weaving at varying speed; the antenna is
    ``antenna_m`` ahead of it; GPS fixes (1 Hz) stamped ``lag`` s after their validity."""
    from imunav.model import ImuData

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 600.0, 0.025)
    speed = 8.0 + 4.0 * np.sin(2 * np.pi * t / 47.0)  # speed changes for the speed signal
    rate = 0.25 * np.sin(2 * np.pi * t / 23.0) + 0.1 * np.sin(2 * np.pi * t / 61.0)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    ve, vn = speed * np.sin(yaw), speed * np.cos(yaw)
    from scipy.integrate import cumulative_trapezoid as ct

    e = 327000 + ct(ve, t, initial=0.0) + antenna_m * np.sin(yaw)
    n = 4689000 + ct(vn, t, initial=0.0) + antenna_m * np.cos(yaw)
    tg = np.arange(5.0, 595.0, 1.0)
    ge = np.interp(tg, t, e) + rng.normal(0, 0.05, tg.size)
    gn = np.interp(tg, t, n) + rng.normal(0, 0.05, tg.size)
    acc = np.zeros((t.size, 3))
    acc[:, 0] = np.gradient(speed, t) + 0.05  # a small bias
    acc[:, 2] = -9.8
    gyro = np.zeros((t.size, 3))
    gyro[:, 2] = rate + 0.002  # a small bias
    imu = ImuData(stamp_s=t, acc_b=acc, gyro_b=gyro, mag_b=np.full((t.size, 3), np.nan))
    return imu, _gps_from_utm(tg + lag, ge, gn)


@pytest.mark.parametrize("lag", [0.0, 0.6])
def test_shared_latency_known_delay_and_antenna(lag):
    from imunav.gpsvel import estimate_gps_latency

    imu, gps = _turning_drive(lag, antenna_m=2.0)
    est = estimate_gps_latency(imu, gps)
    assert est.from_speed_s == pytest.approx(lag, abs=0.05)
    # the course signal with the antenna's lever arm fitted is unbiased
    assert est.from_course_s == pytest.approx(lag, abs=0.05)
    assert est.antenna_ahead_m == pytest.approx(2.0, abs=0.3)
    assert est.latency_s == pytest.approx(lag, abs=0.04)
    assert 0 < est.std_s < 0.05


def test_course_alone_is_biased_by_the_antenna():
    from imunav.gpsvel import gps_velocity, latency_from_course

    imu, gps = _turning_drive(0.6, antenna_m=2.0)
    gv = gps_velocity(gps)
    ok = gv.speed_mps > 3.0
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (imu.gyro_b[1:, 2] + imu.gyro_b[:-1, 2])
                                           * np.diff(imu.stamp_s))])
    args = (imu.stamp_s, yaw, gv.stamp_s[ok], gv.course_rad[ok], gv.speed_mps[ok])
    biased, _ = latency_from_course(*args, fit_antenna=False)
    fitted, _ = latency_from_course(*args)
    # x_a / v ~ 2 m / 8 m/s: the course alone calls the GPS ~0.25 s early
    assert biased < 0.6 - 0.1
    assert fitted == pytest.approx(0.6, abs=0.05)


def test_latency_not_observable_gives_zero_and_says_so():
    from imunav.gpsvel import estimate_gps_latency
    from imunav.model import ImuData

    t = np.arange(0.0, 300.0, 0.025)
    acc = np.zeros((t.size, 3))
    acc[:, 2] = -9.8
    imu = ImuData(stamp_s=t, acc_b=acc, gyro_b=np.zeros((t.size, 3)),
                  mag_b=np.full((t.size, 3), np.nan))
    tg = np.arange(5.0, 295.0)
    gps = _gps_from_utm(tg, 327000 + 10.0 * tg, 4689000 + 0 * tg)  # straight, constant speed
    est = estimate_gps_latency(imu, gps)
    assert est.latency_s == 0.0 and not est.estimated
    assert any("could not be estimated" in n for n in est.notes)


def test_banded_course_solver_equals_dense_lstsq():
    """The banded (Frisch-Waugh) course solver equals the reference dense least squares per
    lag on random data, with and without the antenna term, also with gaps in the fixes
    (knots without fixes, as the jackknife leaves them)."""
    from imunav.gpsvel import _latency as g

    rng = np.random.default_rng(7)
    lags = np.arange(-1.5, 1.51, 0.02)
    for gap in (None, (400.0, 700.0), (1000.0, 1400.0)):
        ts = np.sort(rng.uniform(0.0, 2000.0, 1500))
        if gap is not None:
            ts = ts[(ts < gap[0]) | (ts > gap[1])]
        d = rng.normal(size=(lags.size, ts.size)) * 0.1 + np.sin(ts / 300.0)[None, :]
        u = rng.normal(size=(lags.size, ts.size)) / rng.uniform(1.0, 20.0, ts.size)
        for uu in (u, None):
            fast = g._course_solve_banded(d, uu, ts, 120.0)
            ref = g._course_solve_lstsq(d, uu, ts, lags, 120.0)
            assert fast is not None
            np.testing.assert_allclose(fast[0], ref[0], rtol=1e-10, atol=1e-13)
            if uu is not None:
                np.testing.assert_allclose(fast[1], ref[1], rtol=1e-9, atol=1e-12)
