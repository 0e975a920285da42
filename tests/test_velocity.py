"""Forward velocity, stop detection, GPS lag and the dynamics check.

Oracles: analytic drives built here with known truth (constant accelerations, known bias
and its random walk, known road grade, a known lever arm on a slalom and on a circle), a
second implementation of the moving standard deviation, the simulator with known truth
(when present) and the real Ruggles drive (skipped when absent).
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav.errors import InsufficientDataError
from imunav.geo import latlon_to_utm, utm_to_latlon
from imunav.model import GpsData, ImuData
from imunav.stationary import (
    StationarySettings,
    detect_stationary,
    moving_std,
    stationary_periods,
)
from imunav.units import STANDARD_GRAVITY
from imunav.velocity import (
    DynamicsSettings,
    VelocitySettings,
    dynamics_check,
    estimate_gps_lag,
    forward_velocity,
    score_vs_gps,
)

RATE = 40.0
T0 = 1.7e9


# ----------------------------------------------------------------------------- builders


def speed_profile(t: np.ndarray, legs: list[tuple[float, float]]) -> np.ndarray:
    """Speed from (duration s, acceleration m/s^2) legs, piecewise constant acceleration."""
    acc = np.zeros_like(t)
    t_start = 0.0
    for dur, a in legs:
        acc[(t >= t_start) & (t < t_start + dur)] = a
        t_start += dur
    dt = np.diff(t, prepend=t[0])
    return np.cumsum(acc * dt), acc


# a drive with four stops: stop 10 s, accelerate, cruise, brake, stop 8 s, ...
LEGS = [
    (10, 0.0), (8, 1.5), (30, 0.0), (6, -2.0),  # 12 m/s, then to 0
    (8, 0.0), (5, 1.6), (40, 0.0), (4, -2.0),  # 8 m/s, then to 0
    (10, 0.0), (10, 1.0), (50, 0.0), (5, -2.0),  # 10 m/s, then to 0
    (12, 0.0),
]


def make_drive(
    *,
    seed: int = 0,
    bias: float = 0.15,
    bias_walk: float = 0.0,
    grade: float = 0.0,
    legs=LEGS,
    vibration: float = 0.25,
    rest_noise: float = 0.02,
    gyro_vibration: float = 0.01,
    with_ypr: bool = True,
):
    """(ImuData, true speed, true pitch) of a straight drive with stops."""
    rng = np.random.default_rng(seed)
    dur = sum(d for d, _ in legs)
    t = np.arange(0.0, dur, 1.0 / RATE)
    v, a = speed_profile(t, legs)
    v = np.maximum(v, 0.0)
    moving = v > 0.05
    pitch = np.where((t > 72) & (t < 100), grade, 0.0)  # a hill mid-cruise
    # smooth the grade transitions over 2 s
    k = int(2 * RATE)
    pitch = np.convolve(np.pad(pitch, k, mode="edge"), np.ones(k) / k, mode="same")[k:-k]
    b = bias + np.cumsum(rng.normal(0.0, bias_walk / np.sqrt(RATE), t.size))
    noise = np.where(moving, vibration, rest_noise)
    acc_x = a + STANDARD_GRAVITY * np.sin(pitch) + b + rng.normal(0, 1, t.size) * noise
    acc_y = rng.normal(0, 1, t.size) * noise
    acc_z = -STANDARD_GRAVITY * np.cos(pitch) + rng.normal(0, 1, t.size) * noise
    gnoise = np.where(moving, gyro_vibration, 0.0005)
    gyro = rng.normal(0, 1, (t.size, 3)) * gnoise[:, None]
    gyro[:, 1] += np.gradient(pitch, t)
    ypr = np.column_stack([np.zeros_like(t), pitch, np.zeros_like(t)]) if with_ypr else None
    imu = ImuData(
        stamp_s=T0 + t,
        acc_b=np.column_stack([acc_x, acc_y, acc_z]),
        gyro_b=gyro,
        mag_b=np.full((t.size, 3), np.nan),
        ypr=ypr,
    )
    return imu, v, pitch


def gps_from_speed(t: np.ndarray, v: np.ndarray, *, lag: float = 0.0, noise: float = 0.0,
                   seed: int = 1, drop: slice | None = None) -> GpsData:
    """1 Hz GPS of a drive due north at speed v (positions integrated, UTM zone 19)."""
    rng = np.random.default_rng(seed)
    n_m = 4_689_000.0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    tg = np.arange(t[0] + 0.3, t[-1], 1.0)
    ng = np.interp(tg, t, n_m) + rng.normal(0, noise, tg.size)
    eg = np.full(tg.size, 327_000.0) + rng.normal(0, noise, tg.size)
    if drop is not None:
        keep = np.ones(tg.size, bool)
        keep[drop] = False
        tg, ng, eg = tg[keep], ng[keep], eg[keep]
    lat, lon = utm_to_latlon(eg, ng, 19)
    e2, n2, zone, band = latlon_to_utm(lat, lon, zone=19)
    m = tg.size
    return GpsData(
        stamp_s=tg + lag, lat_deg=lat, lon_deg=lon, alt_m=np.zeros(m), utm_e_m=e2,
        utm_n_m=n2, utm_zone=zone, utm_band=band, fix_quality=np.ones(m, np.int16),
        hdop=np.ones(m), num_sats=np.full(m, 8, np.int16), speed_mps=np.full(m, np.nan),
        course_rad=np.full(m, np.nan),
    )


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


# ------------------------------------------------------------------- stationary detection


def _moving_std_reference(x: np.ndarray, w: int) -> np.ndarray:
    half = w // 2
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        lo, hi = max(i - half, 0), min(i - half + w, x.shape[0])
        out[i] = np.std(x[lo:hi])
    return out


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=1, max_size=60),
    st.integers(1, 15),
    st.floats(-1e4, 1e4),
)
def test_moving_std_matches_a_direct_implementation(values, window, offset):
    x = np.asarray(values) + offset
    # cumulative sums lose about sqrt(eps) * spread where the window is constant
    spread = max(1.0, float(np.ptp(x)))
    np.testing.assert_allclose(moving_std(x, window), _moving_std_reference(x, window),
                               atol=1e-5 * spread)


def test_stationary_periods_of_a_mask():
    m = np.array([0, 1, 1, 0, 0, 1, 0, 1, 1, 1], bool)
    starts, stops = stationary_periods(m)
    np.testing.assert_array_equal(starts, [1, 5, 7])
    np.testing.assert_array_equal(stops, [3, 6, 10])


def test_detect_stationary_finds_the_stops():
    imu, v, _ = make_drive()
    still = detect_stationary(imu)
    truth = v < 0.01
    # agreement except within a window length of the transitions
    agree = still == truth
    assert agree.mean() > 0.95
    starts, _ = stationary_periods(still)
    assert starts.size == 4


def test_short_quiet_spells_are_not_stops():
    imu, v, _ = make_drive()
    acc = imu.acc_b.copy()
    # a 0.6 s quiet spell while cruising (t = 30 s) is not a stop
    i = int(30 * RATE)
    acc[i : i + int(0.6 * RATE), :] = acc[i, :] * 0 + [0.0, 0.0, -STANDARD_GRAVITY]
    quiet = ImuData(imu.stamp_s, acc, imu.gyro_b * 0.0, imu.mag_b)
    still = detect_stationary(quiet, settings=StationarySettings(min_duration_s=1.5))
    assert not still[i : i + int(0.6 * RATE)].any()


def test_gps_speed_vetoes_a_smooth_cruise():
    # the IMU alone cannot tell a perfectly smooth cruise from a stop; GPS can
    imu, v, _ = make_drive(vibration=0.01, gyro_vibration=0.0005)
    tt = imu.stamp_s - T0
    cruising = (v > 11.9) & (tt > 20) & (tt < 45)
    alone = detect_stationary(imu)
    assert alone[cruising].mean() > 0.5
    with_gps = detect_stationary(imu, gps=gps_from_speed(imu.stamp_s, v))
    assert with_gps[cruising].mean() < 0.05


# ------------------------------------------------------------------- forward velocity


@pytest.mark.parametrize("method", ["lab", "interp", "gps_ls"])
def test_constant_bias_removed_by_every_method(method):
    imu, v, _ = make_drive(bias=0.2)
    gps = gps_from_speed(imu.stamp_s, v)
    res = forward_velocity(imu, gps, VelocitySettings(method=method, gps_lag_s=0.0))
    assert res.method == method
    assert rms(res.v_mps - v) < 0.3
    # the plain integral drifts by bias * duration
    assert abs(res.v_raw_mps[-1] - v[-1]) > 0.5 * 0.2 * (imu.stamp_s[-1] - imu.stamp_s[0])
    # what was removed at the stops: the bias (plus, for the GPS-aided pitch, g sin(pitch),
    # since an accelerometer bias and a pitch are one observable)
    removed = res.bias_mps2 + STANDARD_GRAVITY * np.sin(res.pitch_rad)
    np.testing.assert_allclose(np.median(removed[res.stationary]), 0.2, atol=0.02)
    assert res.rms_vs_gps_mps < 0.35


_DRIVE = make_drive(bias=0.0, seed=21)
_GPS = gps_from_speed(_DRIVE[0].stamp_s, _DRIVE[1], noise=0.3)


@settings(max_examples=12, deadline=None)
@given(st.floats(-0.5, 0.5), st.sampled_from(["lab", "interp", "gps_ls"]))
def test_a_constant_accelerometer_offset_changes_nothing(offset, method):
    # every method models at least a constant bias, and stop detection looks at
    # variances only: the velocity must not depend on a constant offset of acc_x
    imu, _, _ = _DRIVE
    shifted = ImuData(imu.stamp_s, imu.acc_b + [offset, 0.0, 0.0], imu.gyro_b, imu.mag_b,
                      imu.ypr)
    s = VelocitySettings(method=method, pitch_source="none", gps_lag_s=0.0)
    a = forward_velocity(imu, _GPS, s)
    b = forward_velocity(shifted, _GPS, s)
    np.testing.assert_array_equal(a.stationary, b.stationary)
    np.testing.assert_allclose(b.v_mps, a.v_mps, atol=1e-6)
    np.testing.assert_allclose(b.bias_mps2 - a.bias_mps2, offset, atol=1e-6)


def test_bias_random_walk_interp_beats_lab():
    imu, v, _ = make_drive(bias=0.1, bias_walk=0.01, seed=3)
    lab = forward_velocity(imu, None, VelocitySettings(method="lab"))
    interp = forward_velocity(imu, None, VelocitySettings(method="interp"))
    e_lab, e_int = rms(lab.v_mps - v), rms(interp.v_mps - v)
    assert e_int < 0.3
    assert e_int <= e_lab + 1e-9


def test_gravity_leak_on_a_grade_removed_with_the_pitch():
    grade = np.radians(4.0)  # 0.68 m/s^2 of leak on the slope, between stops
    imu, v, pitch = make_drive(bias=0.0, grade=grade, gyro_vibration=0.002)
    none = forward_velocity(imu, None, VelocitySettings(method="lab", pitch_source="none"))
    ypr = forward_velocity(imu, None, VelocitySettings(method="lab", pitch_source="ypr"))
    assert ypr.pitch_source == "ypr"
    np.testing.assert_allclose(ypr.pitch_rad, pitch)
    assert rms(none.v_mps - v) > 1.0
    assert rms(ypr.v_mps - v) < 0.3
    # the IMU-only pitch (accelerometer at stops, gyro between them) sees the hill too
    acc = forward_velocity(imu, None, VelocitySettings(method="lab", pitch_source="acc"))
    assert acc.pitch_source == "acc"
    assert rms(acc.pitch_rad - pitch) < 0.1 * grade
    assert rms(acc.v_mps - v) < 0.3
    # and so does the GPS-aided complementary pitch
    gps = gps_from_speed(imu.stamp_s, v)
    gp = forward_velocity(imu, gps, VelocitySettings(method="lab", pitch_source="gps",
                                                     gps_lag_s=0.0))
    assert gp.pitch_source == "gps"
    assert rms(gp.v_mps - v) < 0.5 * rms(none.v_mps - v)


def test_gps_ls_fits_a_scale_factor():
    imu, v, _ = make_drive(bias=0.1)
    scaled = ImuData(imu.stamp_s, imu.acc_b * [1.08, 1, 1], imu.gyro_b, imu.mag_b, imu.ypr)
    gps = gps_from_speed(imu.stamp_s, v, noise=0.2)
    # a constant bias: one long piece, so that the pieces cannot soak up the scale
    res = forward_velocity(scaled, gps, VelocitySettings(method="gps_ls", gps_fit_scale=True,
                                                         gps_segment_s=400.0, gps_lag_s=0.0))
    # (GPS speed from noisy positions reads high at low speed: a slight pull downwards)
    assert res.scale == pytest.approx(1 / 1.08, abs=0.025)
    assert rms(res.v_mps - v) < 0.3


def _busy_legs(seed: int, n: int = 60) -> list[tuple[float, float]]:
    """A stop, then speed changes every few seconds between about 4 and 14 m/s."""
    rng = np.random.default_rng(seed)
    legs = [(10.0, 0.0), (6.0, 1.5)]  # stop, then up to 9 m/s
    speed = 9.0
    for _ in range(n):
        dur = float(rng.uniform(3, 7))
        a = float(rng.uniform(-1.2, 1.2))
        a = float(np.clip(a, (4.0 - speed) / dur, (14.0 - speed) / dur))
        speed += a * dur
        legs.append((dur, a))
    legs += [(speed / 2.0, -2.0), (10.0, 0.0)]
    return legs


@pytest.mark.parametrize("lag", [0.0, 0.45, -0.3])
def test_gps_lag_estimated_and_applied(lag):
    imu, v, _ = make_drive(bias=0.1, legs=_busy_legs(7))
    gps = gps_from_speed(imu.stamp_s, v, lag=lag, noise=0.2)
    res = forward_velocity(imu, gps, VelocitySettings(method="gps_ls"))
    assert res.gps_lag_s == pytest.approx(lag, abs=0.08)
    if lag:
        no_lag = forward_velocity(imu, gps, VelocitySettings(method="gps_ls", gps_lag_s=0.0))
        assert res.rms_vs_gps_mps < no_lag.rms_vs_gps_mps


def test_receiver_speed_is_used_when_recorded():
    imu, v, _ = make_drive(bias=0.1, bias_walk=0.003, seed=8)
    noisy = gps_from_speed(imu.stamp_s, v, noise=2.0)  # 2 m position noise
    with_rmc = replace(noisy, speed_mps=np.interp(noisy.stamp_s, imu.stamp_s, v))
    s = VelocitySettings(method="gps_ls", gps_lag_s=0.0)
    r_pos = forward_velocity(imu, noisy, s)
    r_rmc = forward_velocity(imu, with_rmc, s)
    assert rms(r_rmc.v_mps - v) < 0.2
    assert rms(r_rmc.v_mps - v) < rms(r_pos.v_mps - v)
    np.testing.assert_allclose(r_rmc.gps_speed_mps, with_rmc.speed_mps)


def test_estimate_gps_lag_needs_speed_changes():
    t = T0 + np.arange(0, 120, 1 / RATE)
    tg = T0 + np.arange(0, 120, 1.0)
    assert np.isnan(estimate_gps_lag(t, np.zeros(t.size), tg, np.full(tg.size, 10.0)))


def test_clamp_nonnegative():
    imu, v, _ = make_drive(bias=0.1, bias_walk=0.02, seed=5)
    res = forward_velocity(imu, None, VelocitySettings(method="lab", clamp_nonnegative=True))
    assert res.v_mps.min() >= 0.0


def test_score_vs_gps_is_the_rms_of_the_difference():
    t = T0 + np.arange(0, 100, 0.025)
    v = np.full(t.size, 5.0)
    tg = T0 + np.arange(0.5, 99, 1.0)
    sg = np.full(tg.size, 4.0)
    sg[::2] = 6.0
    sc = score_vs_gps(t, v, tg, sg)
    assert sc.rms_mps == pytest.approx(1.0)
    assert sc.mean_mps == pytest.approx(5.0 - sg.mean())
    assert sc.n == tg.size


# ------------------------------------------------------------------- bad inputs


def test_no_stop_and_no_gps_warns_and_keeps_the_integral():
    legs = [(5, 1.0), (60, 0.0), (5, -0.5)]
    imu, v, _ = make_drive(legs=legs, bias=0.0)
    with pytest.warns(RuntimeWarning, match="no stationary period"):
        res = forward_velocity(imu, None, VelocitySettings(method="interp"))
    assert res.method == "none"
    assert res.n_stops == 0
    assert np.all(np.isfinite(res.v_mps))


def test_no_stop_with_gps_falls_back_to_gps_ls():
    legs = [(5, 1.0), (60, 0.0), (5, -0.5)]
    imu, v, _ = make_drive(legs=legs, bias=0.2)
    gps = gps_from_speed(imu.stamp_s, v + 5.0)  # the car was already moving at 5 m/s
    with pytest.warns(RuntimeWarning, match="fell back to 'gps_ls'"):
        res = forward_velocity(imu, gps, VelocitySettings(method="lab", gps_lag_s=0.0))
    assert res.method == "gps_ls"
    assert rms(res.v_mps - (v + 5.0)) < 0.3


def test_gps_ls_without_gps_falls_back_to_interp():
    imu, v, _ = make_drive()
    with pytest.warns(RuntimeWarning, match="fell back to 'interp'"):
        res = forward_velocity(imu, None, VelocitySettings(method="gps_ls"))
    assert res.method == "interp"
    assert np.isnan(res.rms_vs_gps_mps)


def test_gps_with_a_long_gap_is_bridged():
    imu, v, _ = make_drive(bias=0.15, bias_walk=0.003, seed=2)
    gps = gps_from_speed(imu.stamp_s, v, noise=0.3, drop=slice(40, 110))  # 70 s without GPS
    with pytest.warns(RuntimeWarning, match="covers only"):
        res = forward_velocity(imu, gps, VelocitySettings(method="gps_ls", gps_lag_s=0.0))
    assert res.method == "gps_ls"
    assert rms(res.v_mps - v) < 0.4


def test_short_recording_warns_but_computes():
    imu, v, _ = make_drive(legs=[(5, 0.0), (10, 1.0), (5, 0.0)], bias=0.1)
    with pytest.warns(RuntimeWarning, match="too short"):
        res = forward_velocity(imu, None, VelocitySettings(method="lab"))
    assert any("too short" in w for w in res.warnings)
    assert abs(res.v_mps[int(14.9 * RATE)] - 10.0) < 0.5


def test_imu_gap_warns_and_is_bridged():
    imu, v, _ = make_drive(bias=0.1)
    keep = np.ones(len(imu), bool)
    keep[int(30 * RATE) : int(33 * RATE)] = False  # 3 s lost while cruising at 12 m/s
    with pytest.warns(RuntimeWarning, match="1 IMU gaps longer than 1 s"):
        res = forward_velocity(imu.select(keep), None, VelocitySettings(method="interp"))
    assert rms(res.v_mps - v[keep]) < 0.3
    js = res.to_json()
    assert js["method"] == "interp" and js["rms_vs_gps_mps"] is None
    assert any("IMU gaps" in w for w in js["warnings"])


def test_too_few_samples_raise():
    imu, _, _ = make_drive()
    with pytest.raises(InsufficientDataError, match="at least 10"):
        forward_velocity(imu.select(slice(0, 5)))


def test_nan_samples_are_interpolated_and_counted():
    imu, v, _ = make_drive(bias=0.1)
    acc = imu.acc_b.copy()
    acc[1000:1010, 0] = np.nan
    holed = ImuData(imu.stamp_s, acc, imu.gyro_b, imu.mag_b, imu.ypr)
    with pytest.warns(RuntimeWarning, match="10 IMU samples without acc_x"):
        res = forward_velocity(holed, None, VelocitySettings(method="interp"))
    assert np.all(np.isfinite(res.v_mps))
    assert rms(res.v_mps - v) < 0.3


# ------------------------------------------------------------------- dynamics check


def _planar(t, v, w, x_c, seed=0, noise=0.02, bias_y=0.05):
    """IMU at x_c ahead of the rotation centre of a car with forward speed v, yaw rate w."""
    rng = np.random.default_rng(seed)
    wdot = np.gradient(w, t)
    vdot = np.gradient(v, t)
    acc_x = vdot - w**2 * x_c + rng.normal(0, noise, t.size)
    acc_y = w * v + wdot * x_c + bias_y + rng.normal(0, noise, t.size)
    acc_z = np.full(t.size, -STANDARD_GRAVITY)
    gyro = np.column_stack([np.zeros(t.size), np.zeros(t.size), w + rng.normal(0, 1e-3, t.size)])
    return ImuData(T0 + t, np.column_stack([acc_x, acc_y, acc_z]), gyro,
                   np.full((t.size, 3), np.nan))


def test_dynamics_check_recovers_the_lever_arm_on_a_slalom():
    t = np.arange(0, 120, 1 / RATE)
    v = 8.0 + 2.0 * np.sin(2 * np.pi * t / 40)
    w = 0.3 * np.sin(2 * np.pi * t / 6.0)  # right-left slalom
    imu = _planar(t, v, w, x_c=0.8)
    res = dynamics_check(imu, v)
    assert res.correlation > 0.98
    assert res.x_c_m == pytest.approx(0.8, abs=0.05)
    assert 0 < res.x_c_std_m < 0.05
    assert res.ay_offset_mps2 == pytest.approx(0.05, abs=0.01)
    # the sign convention: turning right (w > 0) at speed gives +y specific force
    right = res.used & (res.yaw_rate_rps > 0.2)
    assert np.all(res.ay_obs_mps2[right] > 0)


def test_dynamics_check_on_circles_of_changing_radius_with_the_x_equation():
    # left circles whose radius breathes between 10 and 30 m at 6 m/s: w' is tiny, the
    # lever arm shows mostly in x'' = X'' - w^2 x_c. (On a circle of constant radius
    # w^2 x_c is a constant, which cannot be told from an accelerometer x bias.)
    t = np.arange(0, 180, 1 / RATE)
    v = np.full(t.size, 6.0)
    radius = 20.0 + 10.0 * np.sin(2 * np.pi * t / 90.0)
    w = -v / radius
    imu = _planar(t, v, w, x_c=-0.6, seed=4)
    res = dynamics_check(imu, v, DynamicsSettings(use_x_equation=True))
    assert res.x_c_m == pytest.approx(-0.6, abs=0.1)
    assert res.x_c_std_m < 0.1
    assert res.rms_diff_mps2 < 0.1


def test_dynamics_check_with_the_estimated_velocity_on_a_drive():
    imu, v, _ = make_drive(bias=0.1)
    # add a slalom to the drive: yaw rate while moving, lateral acceleration to match
    t = imu.stamp_s - T0
    w = np.where(v > 1, 0.2 * np.sin(2 * np.pi * t / 7.0), 0.0)
    x_c = 0.5
    acc = imu.acc_b.copy()
    acc[:, 1] += w * v + np.gradient(w, t) * x_c
    gyro = imu.gyro_b.copy()
    gyro[:, 2] += w
    imu2 = ImuData(imu.stamp_s, acc, gyro, imu.mag_b, imu.ypr)
    vel = forward_velocity(imu2, gps_from_speed(imu.stamp_s, v),
                           VelocitySettings(gps_lag_s=0.0))
    res = dynamics_check(imu2, vel.v_mps)
    assert res.correlation > 0.9
    assert res.x_c_m == pytest.approx(x_c, abs=0.1)


def test_dynamics_check_bad_shapes():
    imu, v, _ = make_drive()
    with pytest.raises(ValueError, match="shape"):
        dynamics_check(imu, v[:-1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = dynamics_check(imu, np.zeros(v.size))  # never moving: nothing to compare
    assert res.n_used == 0 and np.isnan(res.x_c_m)


# ------------------------------------------------------------------- simulator truth


@pytest.fixture(scope="module")
def sim_run():
    sim = pytest.importorskip("imunav.sim")
    return sim.simulate("driving", seed=11, rate_hz=40)


@pytest.mark.parametrize(("method", "limit"), [("interp", 0.5), ("gps_ls", 0.3)])
def test_sim_forward_velocity_against_truth(sim_run, method, limit):
    rec, tr = sim_run.recording, sim_run.truth
    assert tr.t_s[-1] > 500  # a ten-minute drive with stops, grades and a lever arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = forward_velocity(rec.imu, rec.gps, VelocitySettings(method=method))
    err = res.v_mps - tr.speed_mps
    assert rms(err) < limit
    # stops found where the car stood
    truth_still = tr.speed_mps < 0.01
    assert (res.stationary == truth_still).mean() > 0.95
    # the naive integral is much further off (the simulated bias is small: ~0.04 m/s^2)
    assert rms(res.v_raw_mps - tr.speed_mps) > 3.0 * rms(err)


# ------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def ruggles_drive():
    from conftest import real_path
    from imunav.io import load

    imu_csv = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps_csv = real_path("ruggles-2024-ros1", "driving", "town_gps.csv")
    return load([imu_csv, gps_csv])


@pytest.mark.realdata
def test_real_drive_velocity_against_gps(ruggles_drive):
    from imunav.velocity import forward_velocity_with_lever_arm

    rec = ruggles_drive
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        lab = forward_velocity(rec.imu, rec.gps, VelocitySettings(method="lab"))
        interp = forward_velocity(rec.imu, rec.gps, VelocitySettings(method="interp"))
        vel, dyn = forward_velocity_with_lever_arm(rec.imu, rec.gps)
    # measured: raw 59 m/s, lab 5.5, interp 1.5, gps_ls 0.38 (in-sample), lag 0.66 s
    assert lab.rms_raw_vs_gps_mps > 20.0
    assert lab.n_stops >= 6
    assert lab.rms_vs_gps_mps < 8.0
    assert interp.rms_vs_gps_mps < 2.0
    assert vel.method == "gps_ls"
    assert vel.rms_vs_gps_mps < 0.6
    assert 0.3 < vel.gps_lag_s < 1.0
    # the lab's dynamics check: w X' follows y''_obs (corr 0.90)
    assert dyn.correlation > 0.8
    assert np.isfinite(dyn.x_c_m) and dyn.x_c_std_m > 0


def test_gps_ls_past_the_last_fix_does_not_reverse():
    # the GPS ends 25 s before the IMU: the 10 m/s cruise end, the braking to a stop and
    # the stop after it are not covered (as on the Ruggles drive, where the velocity went
    # to -2.4 m/s after the last fix); a bias step there makes the fitted bias wrong
    legs = [(10, 0.0), (10, 1.0), (60, 0.0), (5, -2.0), (15, 0.0), (5, 1.0), (5, -1.0),
            (15, 0.0)]
    imu, v, _ = make_drive(bias=0.1, legs=legs, seed=3)
    t = imu.stamp_s
    acc = imu.acc_b.copy()
    acc[t - t[0] > 75.0, 0] += 0.25  # the bias steps after the GPS coverage ends
    imu = replace(imu, acc_b=acc)
    gps = gps_from_speed(t, v, noise=0.1)
    gps = replace(gps, **{f: getattr(gps, f)[gps.stamp_s - t[0] < 75.0] for f in (
        "stamp_s", "lat_deg", "lon_deg", "alt_m", "utm_e_m", "utm_n_m", "fix_quality",
        "hdop", "num_sats", "speed_mps", "course_rad")})
    with pytest.warns(RuntimeWarning, match="after the last GPS speed fix"):
        res = forward_velocity(imu, gps, VelocitySettings(method="gps_ls", gps_lag_s=0.0))
    after = t - t[0] > 75.0
    assert res.v_mps[after].min() > -0.5  # a car does not reverse
    assert np.all(res.v_mps[res.stationary] == 0.0)
    # the 5 s hop between the two stops is integrated from the stop before it
    hop = (t - t[0] > 106.0) & (t - t[0] < 114.0)
    assert rms(res.v_mps[hop] - v[hop]) < 0.2  # measured 0.03 (0.46 with the fitted bias)


def test_tall_least_squares_equals_svd_lstsq():
    """The normal-equation solver of the dynamics check equals numpy's SVD least squares
    on random tall systems (and falls back to it on a rank-deficient one)."""
    from imunav.velocity._dynamics import _lstsq_tall

    rng = np.random.default_rng(3)
    for ncol in (2, 3):
        a = rng.normal(size=(20000, ncol)) * np.array([0.3, 1.0, 1.0])[:ncol]
        a[:, 1] = 1.0
        b = a @ rng.normal(size=ncol) + rng.normal(size=20000)
        np.testing.assert_allclose(_lstsq_tall(a, b),
                                   np.linalg.lstsq(a, b, rcond=None)[0], rtol=1e-9, atol=1e-12)
    a = np.column_stack([np.ones(100), np.ones(100), np.zeros(100)])
    b = rng.normal(size=100)
    np.testing.assert_allclose(_lstsq_tall(a, b), np.linalg.lstsq(a, b, rcond=None)[0])


def test_moving_std_kernel_equals_the_cumulative_sum_version():
    """The compiled moving standard deviation equals the array (cumulative-sum) version on
    random data with NaN samples and gaps, for odd, even and long windows."""
    from imunav.stationary import _moving_std_reference, moving_std

    rng = np.random.default_rng(9)
    x = rng.normal(0.0, 0.2, (20000, 3)) + np.array([0.1, 0.0, -9.8])
    x[::97, 1] = np.nan
    x[500:700, 2] = np.nan
    for w in (1, 2, 40, 41, 30000):
        assert np.array_equal(moving_std(x, w), _moving_std_reference(x, w), equal_nan=True)
    assert np.array_equal(moving_std(x[:, 0], 41), _moving_std_reference(x[:, 0], 41))
    allnan = np.full(50, np.nan)
    assert np.all(np.isnan(moving_std(allnan, 5)))


def _dynamics_fit_reference(imu, v, s=None):
    """The dynamics check's fit as first written: a design matrix of [w', 1 (, 0)] rows
    (and [-w^2, 0, 1] with the x equation), two passes weighted by each equation's residual
    std, numpy's SVD least squares, covariance inv(A'A) * sigma^2 * lag-1 inflation."""
    from scipy.signal import butter, sosfiltfilt

    s = s or DynamicsSettings()
    t = imu.stamp_s
    dt = float(np.median(np.diff(t)))
    sos = butter(2, s.lowpass_hz / (0.5 / dt), output="sos")
    lp = lambda x: sosfiltfilt(sos, x)  # noqa: E731
    w, ay, ax, vl = lp(imu.gyro_b[:, 2]), lp(imu.acc_b[:, 1]), lp(imu.acc_b[:, 0]), lp(v)
    wdot, vdot = np.gradient(w, t), np.gradient(vl, t)
    u = vl > s.min_speed_mps
    nu = int(u.sum())
    d = ay[u] - w[u] * vl[u]
    blocks = [(np.column_stack([wdot[u], np.ones(nu), np.zeros(nu)]), d)]
    if s.use_x_equation:
        blocks.append((np.column_stack([-(w[u] ** 2), np.zeros(nu), np.ones(nu)]),
                       ax[u] - vdot[u]))
    ncol = 3 if s.use_x_equation else 2
    wts = [1.0] * len(blocks)
    for _ in range(2):
        a = np.vstack([b[0][:, :ncol] * k for b, k in zip(blocks, wts, strict=True)])
        r = np.concatenate([b[1] * k for b, k in zip(blocks, wts, strict=True)])
        sol = np.linalg.lstsq(a, r, rcond=None)[0]
        res = [b[1] - b[0][:, :ncol] @ sol for b in blocks]
        wts = [1.0 / np.std(x) for x in res]
    a = np.vstack([b[0][:, :ncol] * k for b, k in zip(blocks, wts, strict=True)])
    r_all = np.concatenate([x * k for x, k in zip(res, wts, strict=True)])
    sigma2 = float(r_all @ r_all) / (r_all.size - ncol)

    def lag1(x):
        x = x - x.mean()
        return float(x[1:] @ x[:-1]) / float(x @ x)

    rho = float(np.mean([lag1(x) for x in res]))
    infl = (1 + rho) / (1 - rho) if rho > 0 else 1.0
    cov = np.linalg.inv(a.T @ a) * sigma2 * infl
    corr = float(np.corrcoef(w[u] * vl[u], ay[u])[0, 1])
    return sol, np.sqrt(cov[0, 0]), corr


@pytest.mark.parametrize("use_x", [False, True])
def test_dynamics_fit_equals_the_design_matrix_least_squares(sim_run, use_x):
    """The sums-based 2x2 normal equations (one equation) and the weighted two-equation
    fit give what SVD least squares on the full design matrix gives."""
    rec, tr = sim_run.recording, sim_run.truth
    s = DynamicsSettings(use_x_equation=use_x)
    res = dynamics_check(rec.imu, np.asarray(tr.speed_mps, float), s)
    sol, std, corr = _dynamics_fit_reference(rec.imu, np.asarray(tr.speed_mps, float), s)
    np.testing.assert_allclose([res.x_c_m, res.ay_offset_mps2], sol[:2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.x_c_std_m, std, rtol=1e-9)
    np.testing.assert_allclose(res.correlation, corr, rtol=1e-12)
    assert abs(res.x_c_m - 1.2) < 3 * res.x_c_std_m + 0.05  # the simulator's lever arm


def test_lever_arm_iteration_reaches_the_fixed_point(sim_run):
    """forward_velocity_with_lever_arm ends where x_c fitted from the velocity equals the
    x_c removed from it: against plain substitution run to 1e-9 m (written here), and the
    velocity equals forward_velocity with that lever arm given."""
    from imunav.velocity import forward_velocity_with_lever_arm

    rec = sim_run.recording
    s = VelocitySettings(gps_lag_s=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        vel, dyn = forward_velocity_with_lever_arm(rec.imu, rec.gps, s)
        x = 0.0
        for _ in range(40):  # plain substitution: contracts by ~0.1 per pass here
            x_new = dynamics_check(
                rec.imu, forward_velocity(rec.imu, rec.gps, replace(s, lever_arm_m=x)).v_mps
            ).x_c_m
            if abs(x_new - x) < 1e-9:
                break
            x = x_new
        assert abs(x_new - x) < 1e-9
        given = forward_velocity(rec.imu, rec.gps, replace(s, lever_arm_m=dyn.x_c_m))
    # the stopping tolerance is 5 mm; plain substitution stops ~0.5 mm short of the
    # fixed point here, the secant step lands within 1e-7 m of it
    assert abs(dyn.x_c_m - x) < 1e-5
    assert np.max(np.abs(given.v_mps - vel.v_mps)) < 0.01
    assert abs(given.rms_vs_gps_mps - vel.rms_vs_gps_mps) < 1e-3


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=300), st.integers(0, 60))
def test_gap_dilation_equals_the_convolution(mask, half):
    """The O(N) dilation of the GPS-gap mask equals the convolution it replaced."""
    from imunav.prepare import _dilate

    m = np.array(mask)
    width = 2 * half + 1
    ref = np.convolve(m.astype(float), np.ones(width), "same") > 0
    if width > m.size:  # np.convolve "same" keeps the longer input's length
        ref = (np.convolve(m.astype(float), np.ones(width), "full") > 0)[half: half + m.size]
    assert np.array_equal(_dilate(m, width), ref)


def test_normal_equation_solver_equals_svd_least_squares():
    """The Cholesky solve of the gps_ls normal equations equals numpy's SVD least squares
    on well-posed systems, and gives the SVD's minimum-norm answer on a singular one (a
    knot with no observation and no penalty row)."""
    from imunav.velocity._bias import _solve_normal

    rng = np.random.default_rng(5)
    for k in (3, 40, 400):
        a = rng.normal(size=(3 * k, k))
        a /= np.linalg.norm(a, axis=0)
        ata, atb = a.T @ a, a.T @ rng.normal(size=3 * k)
        np.testing.assert_allclose(_solve_normal(ata, atb),
                                   np.linalg.lstsq(ata, atb, rcond=None)[0], rtol=1e-8)
    a = rng.normal(size=(60, 6))
    a[:, 3] = 0.0  # a column without data
    ata, atb = a.T @ a, a.T @ rng.normal(size=60)
    ref = np.linalg.lstsq(ata, atb, rcond=None)[0]
    np.testing.assert_allclose(_solve_normal(ata, atb), ref, atol=1e-12)
    assert ref[3] == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=1, max_size=200),
       st.lists(st.floats(-60, 60), min_size=1, max_size=20), st.booleans())
def test_count_of_edges_equals_searchsorted(ts, edges, sort_t):
    """The cumulative-count binning equals np.searchsorted(edges, t, 'right'), sorted
    stamps or not, with ties on the edges."""
    from imunav.velocity._bias import _count_le

    e = np.sort(np.array(edges + ts[:2]))  # some edges exactly on samples
    t = np.sort(np.array(ts)) if sort_t else np.array(ts)
    assert np.array_equal(_count_le(e, t), np.searchsorted(e, t, side="right"))


def test_a_few_gps_fixes_in_a_long_drive_fall_back_to_no_pitch():
    """Three GPS fixes (2 s) in a 3-minute IMU run: gps_ls still runs on them, the GPS-aided
    pitch (which needs GPS speed over much of the run) is not chosen, and says why, instead
    of the 'auto' choice raising (found as: 3 fixes failed where 2 ran)."""
    imu, v, _ = make_drive(bias=0.05, seed=2)
    t = imu.stamp_s
    gps = gps_from_speed(t, v, noise=0.0)
    mid = np.flatnonzero(gps.stamp_s > t[0] + 60.0)[:3]
    from dataclasses import fields

    m = gps.stamp_s.shape[0]
    few = replace(gps, **{f.name: getattr(gps, f.name)[mid] for f in fields(gps)
                          if isinstance(getattr(gps, f.name), np.ndarray)
                          and getattr(gps, f.name).shape[:1] == (m,)})
    assert len(few) == 3
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = forward_velocity(imu, few)
    assert res.pitch_source == "none"
    assert any("covers only" in str(w.message) for w in caught)
    assert np.all(np.isfinite(res.v_mps))


# ------------------------------------------------- shared preparation (forward_velocities)


def _same_result(a, b) -> bool:
    """Every field of two VelocityResults equal (arrays bit for bit, NaN where NaN)."""
    from dataclasses import fields, is_dataclass

    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if is_dataclass(x):  # the scores (NaN without GPS)
            if type(x) is not type(y) or not _same_result(x, y):
                return False
        elif isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
        elif isinstance(x, float) and np.isnan(x):
            if not (isinstance(y, float) and np.isnan(y)):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("with_drive", [False, True])
def test_forward_velocities_equal_one_forward_velocity_each(sim_run, with_drive):
    # oracle: forward_velocity of each setting on its own (its own preparation)
    from imunav.prepare import PrepareSettings, prepare_drive
    from imunav.selection import velocity_candidates
    from imunav.velocity import forward_velocities

    rec = sim_run.recording
    base = VelocitySettings(gps_lag_s=0.0)
    todo = [replace(base, method=m, pitch_source=p) for m, p in velocity_candidates(rec.imu)]
    todo += [replace(base, gps_fit_scale=True), replace(base, method="gps_ls", pitch_tau_s=30.0)]
    drive = (prepare_drive(rec.imu, rec.gps, PrepareSettings.from_velocity(base))
             if with_drive else None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        got = forward_velocities(rec.imu, rec.gps, todo, drive=drive)
        want = [forward_velocity(rec.imu, rec.gps, s, drive=drive) for s in todo]
    assert len(got) == len(todo)
    for s, g, w in zip(todo, got, want, strict=True):
        assert _same_result(g, w), s
    # the comparison itself can fail: two different candidates differ
    assert not _same_result(got[0], got[-3])


def test_forward_velocities_refuse_settings_that_differ_elsewhere(sim_run):
    from imunav.velocity import forward_velocities

    rec = sim_run.recording
    assert forward_velocities(rec.imu, rec.gps, []) == []
    with pytest.raises(ValueError, match="may differ only in"):
        forward_velocities(rec.imu, rec.gps, [VelocitySettings(),
                                              VelocitySettings(gps_max_gap_s=5.0)])


def test_forward_velocities_return_the_error_of_an_entry_that_cannot_run(monkeypatch):
    # deliberate failure of one entry's own part (its pitch model): the batch hands back
    # that error in its place and the other entries are what forward_velocity gives
    import imunav.velocity._forward as F
    from imunav.velocity import forward_velocities

    imu, _, _ = make_drive()
    good = VelocitySettings(method="lab", pitch_source="none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = forward_velocity(imu, None, good)
        build = F._PitchModel.build

        def failing(imu_, psource, *args):
            if psource == "acc":
                raise np.linalg.LinAlgError("deliberate")
            return build(imu_, psource, *args)

        monkeypatch.setattr(F._PitchModel, "build", staticmethod(failing))
        out = forward_velocities(imu, None, [replace(good, pitch_source="acc"), good])
    assert isinstance(out[0], np.linalg.LinAlgError)
    assert _same_result(out[1], want)
