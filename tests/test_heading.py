"""Heading estimates against analytic truth, the simulator and the real Ruggles drive."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import signal

from imunav.calibration import fit_calibration, identity_calibration
from imunav.filters import highpass, lowpass, moving_average, weighted_lowpass
from imunav.geo import latlon_to_utm, utm_to_latlon
from imunav.heading import (
    GpsCourse,
    HeadingSettings,
    adaptive_complementary,
    complementary,
    complementary_two_cutoff,
    estimate_headings,
    gyro_bias_from_stationary,
    gyro_yaw,
    interp_angle,
    mag_yaw,
    mounting_offset,
    score_heading,
)
from imunav.model import GpsData, ImuData
from imunav.units import TESLA_PER_GAUSS, wrap_rad

G = TESLA_PER_GAUSS
H, V = 0.20 * G, 0.47 * G


def rms_deg(a, b):
    e = np.degrees(wrap_rad(np.asarray(a) - np.asarray(b)))
    return float(np.sqrt(np.mean(e**2)))


# --- conventions ------------------------------------------------------------------------------
@pytest.mark.parametrize("psi_deg", [0.0, 30.0, 90.0, 179.0, -90.0, -135.0])
def test_mag_yaw_frd_convention(psi_deg):
    psi = np.radians(psi_deg)
    # NED field (H, 0, V) seen by a level FRD body at heading psi: m_b = R_z(psi)^T f_n
    m_b = np.array([[H * np.cos(psi), -H * np.sin(psi), V]])
    assert np.degrees(mag_yaw(m_b))[0] == pytest.approx(psi_deg, abs=1e-9)
    # levelling with zero tilt changes nothing; with a real tilt it undoes it
    roll, pitch = np.radians(8.0), np.radians(-5.0)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, sr], [0, -sr, cr]])
    ry = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])
    m_tilted = (rx @ ry @ np.array([H * np.cos(psi), -H * np.sin(psi), V]))[None, :]
    got = mag_yaw(m_tilted, roll=np.array([roll]), pitch=np.array([pitch]))
    assert np.degrees(wrap_rad(got - psi))[0] == pytest.approx(0.0, abs=1e-9)
    assert abs(np.degrees(wrap_rad(mag_yaw(m_tilted) - psi))[0]) > 1.0  # tilt matters


def test_gyro_yaw_trapezoid_nonuniform_and_gaps():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.01, 0.04, 2000))
    rate = 0.3 + 0.1 * t  # linear rate: the trapezoid rule is exact
    yaw = gyro_yaw(t, rate, yaw0=0.5)
    exact = 0.5 + 0.3 * (t - t[0]) + 0.05 * (t**2 - t[0] ** 2)
    np.testing.assert_allclose(yaw, exact, rtol=1e-10, atol=1e-10)
    # a 5 s gap: nothing integrated across it
    t2 = t.copy()
    t2[1000:] += 5.0
    yaw2 = gyro_yaw(t2, rate, yaw0=0.5, max_gap_s=1.0)
    assert yaw2[1000] == pytest.approx(yaw2[999])
    # a bias is removed; NaN rates are bridged
    r3 = np.full(t.shape, 0.2 + 0.01)
    r3[100:110] = np.nan
    y3 = gyro_yaw(t, r3, bias_rad_s=0.01)
    np.testing.assert_allclose(y3, 0.2 * (t - t[0]), atol=1e-9)


def test_gyro_bias_from_stationary():
    rng = np.random.default_rng(1)
    n = 4000
    t = np.arange(n) / 40.0
    g = rng.normal(0, 1e-3, (n, 3)) + [0.0, 0.0, 2e-3]
    g[2000:, 2] += 0.3 * np.sin(t[2000:])  # moving afterwards
    bias, still = gyro_bias_from_stationary(t, g)
    assert bias == pytest.approx(2e-3, abs=2e-4)
    assert 40 <= still <= 60
    # a long gentle bend (0.006 rad/s) while the car shakes is not "stationary"
    g2 = rng.normal(0, 1e-3, (n, 3)) + [0.0, 0.0, 2e-3]
    g2[2000:, 2] += 0.006
    acc = rng.normal(0, 0.02, (n, 3)) + [0.0, 0.0, -9.81]
    acc[2000:] += rng.normal(0, 0.4, (n - 2000, 3))
    b_acc, s_acc = gyro_bias_from_stationary(t, g2, acc)
    b_no, s_no = gyro_bias_from_stationary(t, g2)
    assert b_acc == pytest.approx(2e-3, abs=2e-4) and s_acc <= 51
    assert s_no > 90  # without the accelerometer the bend passes as standing still


# --- filters ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["first", "butter"])
def test_lowpass_gain_matches_design(kind):
    fs, fc = 40.0, 0.5
    t = np.arange(0, 200, 1 / fs)
    for f in (0.05, 0.5, 2.0):
        x = np.sin(2 * np.pi * f * t)
        y = lowpass(x, fs, fc, kind=kind, order=2)
        amp = np.std(y[len(y) // 2:]) * np.sqrt(2)
        if kind == "first":
            a = 1 - np.exp(-2 * np.pi * fc / fs)
            _, h = signal.freqz([a], [1, a - 1], worN=[f], fs=fs)
        else:
            _, h = signal.sosfreqz(signal.butter(2, fc, fs=fs, output="sos"), worN=[f], fs=fs)
        assert amp == pytest.approx(abs(h[0]), rel=0.02)
    # DC passes unchanged from the first sample (steady-state start), zero-phase too
    c = np.full(500, 3.0)
    for zp in (False, True):
        np.testing.assert_allclose(lowpass(c, fs, fc, kind=kind, zero_phase=zp), 3.0, atol=1e-9)
        np.testing.assert_allclose(highpass(c, fs, fc, kind=kind, zero_phase=zp), 0.0, atol=1e-9)


def test_zero_phase_has_no_lag():
    fs, fc = 40.0, 0.2
    t = np.arange(0, 100, 1 / fs)
    x = np.sin(2 * np.pi * 0.02 * t)
    causal = lowpass(x, fs, fc)
    zp = lowpass(x, fs, fc, zero_phase=True)
    lag = np.argmax(np.correlate(causal - causal.mean(), x - x.mean(), "full")) - (len(x) - 1)
    lag0 = np.argmax(np.correlate(zp - zp.mean(), x - x.mean(), "full")) - (len(x) - 1)
    assert lag > 10 and abs(lag0) <= 1


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["first", "butter"]), st.booleans())
def test_complementary_is_unit_gain_and_adaptive_reduces_to_it(seed, kind, zp):
    rng = np.random.default_rng(seed)
    n = 2000
    psi = np.cumsum(rng.normal(0, 0.02, n))  # a random walk heading, unwrapped
    gyro = psi + 0.3 + np.linspace(0, 0.5, n)  # offset and drift
    mag = wrap_rad(psi + rng.normal(0, 0.05, n))
    cf, lp, hp = complementary(mag, gyro, 40.0, 0.05, kind=kind, zero_phase=zp)
    np.testing.assert_allclose(cf, lp + hp, atol=1e-12)
    acf = adaptive_complementary(mag, gyro, np.ones(n), 40.0, 0.05, kind=kind, zero_phase=zp)
    np.testing.assert_allclose(np.unwrap(acf) - np.unwrap(cf),
                               (np.unwrap(acf) - np.unwrap(cf))[0], atol=1e-6)
    assert abs(wrap_rad(acf[0] - cf[0])) < 1e-6
    # equal cut-offs: the two-cut-off form is the one-cut-off filter
    two = complementary_two_cutoff(mag, gyro, 40.0, 0.05, 0.05, weight=0.3, kind=kind,
                                   zero_phase=zp)
    np.testing.assert_allclose(two, cf, atol=1e-9)


@pytest.mark.parametrize("kind", ["first", "butter"])
def test_weighted_lowpass_ignores_zero_weights(kind):
    x = np.ones(4000)
    x[1000:1500] = 50.0  # a disturbance
    w = np.ones(4000)
    w[1000:1500] = 0.0
    for zp in (False, True):
        y = weighted_lowpass(x, w, 40.0, 0.01, zero_phase=zp, kind=kind, order=4)
        np.testing.assert_allclose(y, 1.0, atol=1e-9)
    # long gated stretches with a fast cut-off: never an explosion (a normalised
    # Butterworth would divide by its ringing denominator here)
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.01, 20000))
    w = (rng.uniform(size=200) > 0.7).repeat(100).astype(float)
    for zp in (False, True):
        y = weighted_lowpass(x, w, 40.0, 0.05, zero_phase=zp, kind=kind, order=4)
        assert np.all(np.isfinite(y))
        assert y.min() > x.min() - 0.5 and y.max() < x.max() + 0.5


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 50), st.integers(0, 2**31 - 1))
def test_moving_average_matches_convolution(w, seed):
    x = np.random.default_rng(seed).normal(size=300)
    got = moving_average(x, w)
    ref = np.convolve(x, np.ones(w) / w, mode="valid")  # windows fully inside
    lo = w // 2
    np.testing.assert_allclose(got[lo:lo + ref.size], ref, atol=1e-10)


def test_interp_angle_across_the_wrap():
    t = np.array([0.0, 1.0, 2.0])
    yaw = np.radians([170.0, 179.0, -172.0])  # crosses +/-180
    got = np.degrees(interp_angle(np.array([1.5]), t, yaw))[0]
    assert got == pytest.approx(-176.5)  # 183.5 wrapped; a naive interpolation gives 3.5
    assert np.isnan(interp_angle(np.array([5.0]), t, yaw))[0]


# --- a simulated drive with known truth (analytic oracle) -------------------------------------
def _drive(seed=0, dur=600.0, fs=40.0, disturb=False):
    rng = np.random.default_rng(seed)
    t = 1.7e9 + np.arange(0.0, dur, 1 / fs)
    rate = np.zeros_like(t)
    k = int(20 * fs)
    while k < t.shape[0]:
        n = int(rng.uniform(5, 9) * fs)
        rate[k:k + n] = rng.choice([-1, 1]) * np.radians(90) / (n / fs)
        k += n + int(rng.uniform(15, 40) * fs)
    psi = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) / fs)])
    hard = np.array([0.12, -0.08]) * G
    c, s = np.cos(0.5), np.sin(0.5)
    r = np.array([[c, -s], [s, c]])
    soft = r @ np.diag([1.3, 1.0]) @ r.T
    m_true = np.column_stack([H * np.cos(psi), -H * np.sin(psi), np.full(t.shape, V)])
    if disturb:  # parked cars, bridges: a local field added on stretches of the route
        for a in rng.uniform(30, dur - 30, 8):
            sel = (t - t[0] > a) & (t - t[0] < a + 8)
            m_true[sel, :2] += rng.normal(0, 0.06 * G, 2)
    meas = m_true.copy()
    meas[:, :2] = m_true[:, :2] @ soft.T + hard
    meas += rng.normal(0, 1.5e-3 * G, meas.shape)
    bias = np.radians(0.02)  # 72 deg/h: a bad gyro
    gz = rate + bias + rng.normal(0, np.radians(0.02), t.shape)
    gz[: int(15 * fs)] = bias + rng.normal(0, np.radians(0.02), int(15 * fs))
    n = t.shape[0]
    imu = ImuData(stamp_s=t, acc_b=np.tile([0.0, 0.0, -9.81], (n, 1)),
                  gyro_b=np.column_stack([np.zeros(n), np.zeros(n), gz]), mag_b=meas)
    # the circles run with the same distortion
    tc = 1.7e9 + np.arange(0, 90, 1 / fs)
    pc = 2 * np.pi * (tc - tc[0]) / 30.0
    mc = np.column_stack([H * np.cos(pc), -H * np.sin(pc), np.full(tc.shape, V)])
    mc[:, :2] = mc[:, :2] @ soft.T + hard
    mc += rng.normal(0, 1.5e-3 * G, mc.shape)
    circ = ImuData(stamp_s=tc, acc_b=np.tile([0.0, 0.0, -9.81], (tc.size, 1)),
                   gyro_b=np.column_stack([0 * tc, 0 * tc, np.gradient(pc, tc)]), mag_b=mc)
    return imu, circ, psi


def _gps_for(t_imu, psi, speed=10.0, decl=0.0):
    t = t_imu[0] + np.arange(0.0, t_imu[-1] - t_imu[0], 1.0)
    # integrate the track finely; the course is true north, the UTM grid is rotated from
    # it by the meridian convergence (about -1.3 deg here), which gps_velocity undoes
    from pyproj import Proj

    lat0, lon0 = utm_to_latlon(np.array([327000.0]), np.array([4689000.0]), 19)
    conv = np.radians(Proj(proj="utm", zone=19, ellps="WGS84").get_factors(
        lon0, lat0).meridian_convergence[0])
    grid = psi + decl - conv
    dt_i = np.diff(t_imu, prepend=t_imu[0])
    e_i = 327000 + np.cumsum(speed * np.sin(grid) * dt_i)
    n_i = 4689000 + np.cumsum(speed * np.cos(grid) * dt_i)
    e, n = np.interp(t, t_imu, e_i), np.interp(t, t_imu, n_i)
    lat, lon = utm_to_latlon(e, n, 19)
    e2, n2, z, band = latlon_to_utm(lat, lon, zone=19)
    m = t.shape[0]
    return GpsData(stamp_s=t, lat_deg=lat, lon_deg=lon, alt_m=np.zeros(m), utm_e_m=e2,
                   utm_n_m=n2, utm_zone=z, utm_band=band, fix_quality=np.ones(m, np.int16),
                   hdop=np.ones(m), num_sats=np.full(m, 8, np.int16),
                   speed_mps=np.full(m, np.nan), course_rad=np.full(m, np.nan))


def test_simulated_drive_headings_within_tolerance():
    imu, circ, psi = _drive(seed=3)
    cal = fit_calibration(circ)
    res = estimate_headings(imu, None, cal, HeadingSettings(declination_deg=0.0))
    assert rms_deg(res.yaw_mag, psi) < 1.0
    assert rms_deg(res.yaw_cf, psi) < 1.5
    assert rms_deg(res.yaw_acf, psi) < 1.5
    # the raw magnetometer is far off (the calibration does something)
    assert rms_deg(res.yaw_mag_raw, psi) > 10.0
    # the gyro bias was found on the stationary start and removed
    assert res.gyro_bias_rad_s == pytest.approx(np.radians(0.02), abs=np.radians(0.005))
    assert res.scores == {}


def test_adaptive_filter_rides_through_disturbances():
    imu, circ, psi = _drive(seed=4, disturb=True)
    cal = fit_calibration(circ)
    st_ = HeadingSettings(declination_deg=0.0, cutoff_hz=0.01)
    res = estimate_headings(imu, None, cal, st_)
    e_cf, e_acf = rms_deg(res.yaw_cf, psi), rms_deg(res.yaw_acf, psi)
    assert e_acf < 1.5
    assert e_acf < 0.7 * e_cf  # the gating helps, measurably
    assert 0.02 < 1 - res.mag_weight.mean() < 0.4
    for zp in (False, True):  # Butterworth, live and offline, at a fast cut-off too
        for fc, tol in ((0.01, 1.5), (0.05, 3.0)):  # measured 0.5-0.6 and 1.7-2.1
            r2 = estimate_headings(imu, None, cal, HeadingSettings(
                declination_deg=0.0, cutoff_hz=fc, filter_kind="butter", filter_order=3,
                zero_phase=zp))
            assert rms_deg(r2.yaw_acf, psi) < tol
            assert rms_deg(r2.yaw_acf, psi) < 0.75 * rms_deg(r2.yaw_cf, psi)


def test_scores_against_gps_course_and_mounting_offset():
    imu, circ, psi = _drive(seed=5)
    cal = fit_calibration(circ)
    decl = np.radians(-14.0)
    # the IMU is mounted 3 deg off: vehicle course = IMU heading + 3 deg
    gps = _gps_for(imu.stamp_s, psi + np.radians(3.0), decl=decl)
    res = estimate_headings(imu, gps, cal, HeadingSettings(declination_deg=-14.0))
    assert res.declination_rad == pytest.approx(decl)
    sc = res.scores
    assert {"mag_raw", "mag", "gyro", "cf", "acf"} <= set(sc)
    assert sc["acf"].mean_deg == pytest.approx(-3.0, abs=0.7)
    assert np.degrees(res.mounting_offset_rad) == pytest.approx(3.0, abs=0.7)
    assert abs(sc["acf+offset_test"].mean_deg) < 0.7
    assert sc["acf+offset_test"].rms_deg < sc["acf_test"].rms_deg
    assert sc["mag_raw"].rms_deg > 5 * sc["mag"].rms_deg
    assert abs(res.gps_latency_s) < 0.15  # the synthetic GPS is on time


def test_score_and_offset_functions_directly():
    t = np.arange(0.0, 100.0, 0.025)
    psi = np.radians(170.0) + 0.02 * t  # crosses the wrap
    ts = np.arange(1.0, 99.0)
    truth = GpsCourse(ts, wrap_rad(np.interp(ts, t, psi) + np.radians(2.0)), np.full(ts.size, 8.0),
                      3.0)
    sc = score_heading(t, wrap_rad(psi), truth)
    assert sc.mean_deg == pytest.approx(-2.0, abs=1e-6) and sc.rms_deg == pytest.approx(2.0, abs=1e-6)
    off, n = mounting_offset(t, psi, np.full(t.size, 0.02), truth)
    assert np.degrees(off) == pytest.approx(2.0, abs=1e-6) and n == ts.size
    off, n = mounting_offset(t, psi, np.full(t.size, 0.5), truth)  # always turning: none
    assert off == 0.0 and n == 0


def test_estimate_headings_on_simulator():
    sim = pytest.importorskip("imunav.sim")
    if not hasattr(sim, "simulate"):
        pytest.skip("imunav.sim.simulate is not there yet")
    circ = sim.simulate("circles", seed=1)
    drv = sim.simulate("driving", seed=2)
    cal = fit_calibration(circ.recording.imu, model="2d")
    res = estimate_headings(drv.recording.imu, drv.recording.gps, cal)
    truth = drv.truth.yaw_mag_rad
    assert rms_deg(res.yaw_mag, truth) < 1.0
    assert rms_deg(res.yaw_cf, truth) < 1.5
    assert rms_deg(res.yaw_acf, truth) < 1.5
    assert res.scores["acf"].n > 100


def test_gps_latency_recovered_on_simulator():
    sim = pytest.importorskip("imunav.sim")
    if not hasattr(sim, "SimParams"):
        pytest.skip("imunav.sim.SimParams is not there yet")
    circ = sim.simulate("circles", seed=1)
    cal = fit_calibration(circ.recording.imu, model="2d")
    got = []
    for lat in (0.0, 0.8):
        drv = sim.simulate("driving", seed=2, params=sim.SimParams(gps_latency_s=lat))
        res = estimate_headings(drv.recording.imu, drv.recording.gps, cal)
        got.append(res.gps_latency_s)
        assert res.gps_latency_s == pytest.approx(lat, abs=0.2)
    assert got[1] - got[0] == pytest.approx(0.8, abs=0.1)
    # scoring with the recorded stamps is worse when the puck is late
    assert res.scores["acf_no_latency"].rms_deg > res.scores["acf"].rms_deg + 1.0


def test_cli_on_simulator_files(tmp_path, capsys):
    sim = pytest.importorskip("imunav.sim")
    if not hasattr(sim, "write_run"):
        pytest.skip("imunav.sim.write_run is not there yet")
    from imunav.cli import main

    circ = sim.simulate("circles", seed=4, duration_s=60.0)
    drv = sim.simulate("driving", seed=5, duration_s=200.0)
    sim.write_run(circ, tmp_path / "c", formats=("csv",))
    sim.write_run(drv, tmp_path / "d", formats=("csv",))
    cal = tmp_path / "calibration.json"
    assert main(["calibrate", str(tmp_path / "c" / "csv" / "imu.csv"), "-o", str(cal)]) == 0
    out = tmp_path / "heading.csv"
    assert main(["heading", str(tmp_path / "d" / "csv" / "imu.csv"),
                 str(tmp_path / "d" / "csv" / "gps.csv"), "--calibration", str(cal),
                 "-o", str(out), "--causal", "--filter", "butter"]) == 0
    data = np.genfromtxt(out, delimiter=",", names=True)
    t_truth = drv.truth.stamp_s
    yaw_cf = np.interp(t_truth, data["stamp"], np.unwrap(np.radians(data["yaw_cf_deg"])))
    yaw_acf = np.interp(t_truth, data["stamp"], np.unwrap(np.radians(data["yaw_acf_deg"])))
    assert rms_deg(yaw_cf, drv.truth.yaw_mag_rad) < 1.5
    assert rms_deg(yaw_acf, drv.truth.yaw_mag_rad) < 1.5
    assert "acf_test" in capsys.readouterr().out
    # the circles CSV is not a drive without GPS: heading still works, unscored, with a warning
    assert main(["heading", str(tmp_path / "c" / "csv" / "imu.csv"), "--calibration", str(cal),
                 "-o", str(out), "--declination", "-14"]) == 0
    assert "no GPS stream" in capsys.readouterr().err
    # a broken calibration file: one-line error, exit 2
    cal.write_text("{}")
    assert main(["heading", str(tmp_path / "d" / "csv" / "imu.csv"), "--calibration", str(cal),
                 "-o", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_missing_magnetometer_samples_and_a_gap():
    imu, circ, psi = _drive(seed=8, dur=300.0)
    cal = fit_calibration(circ)
    mag = imu.mag_b.copy()
    mag[1::2] = np.nan  # magnetometer at half the rate
    keep = np.ones(len(imu), bool)
    keep[4000:4400] = False  # a 10 s hole in the recording
    holed = ImuData(stamp_s=imu.stamp_s[keep], acc_b=imu.acc_b[keep], gyro_b=imu.gyro_b[keep],
                    mag_b=mag[keep])
    res = estimate_headings(holed, None, cal, HeadingSettings(declination_deg=0.0))
    assert np.all(np.isfinite(res.yaw_acf)) and np.all(np.isfinite(res.yaw_cf))
    assert rms_deg(res.yaw_acf, psi[keep]) < 1.5
    nan = ~np.isfinite(holed.mag_b[:, 0])
    assert res.mag_weight[nan].max() == 0.0  # no reading, no trust
    assert res.mag_weight[~nan].mean() > 0.9  # ...but the neighbours are not condemned
    assert any("re-anchored" in n for n in res.notes)


def test_3d_calibration_tilted_drive_with_vertical_disturbances():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(21)
    f_n = np.array([H, 0.0, V])
    a = np.array([[1.15, 0.05, 0.03], [0.05, 0.9, -0.04], [0.03, -0.04, 1.05]])
    h = np.array([0.12, -0.2, -0.5]) * G
    # calibration: the unit turned through every orientation (a "figure eight" run)
    n = 6000
    tc = 1.7e9 + np.arange(n) / 40.0
    rot = Rotation.random(n, random_state=3)
    mc = rot.inv().apply(f_n) @ a.T + h + rng.normal(0, 1.5e-3 * G, (n, 3))
    gz = np.full(n, 0.3)
    circ = ImuData(stamp_s=tc, acc_b=np.zeros((n, 3)),
                   gyro_b=np.column_stack([0 * gz, 0 * gz, gz]), mag_b=mc)
    cal = fit_calibration(circ)
    assert cal.model == "3d"
    # the drive: pitch and roll of a few degrees, and fields added by the route that are
    # mostly vertical (steel under the road): invisible to the horizontal magnitude
    imu0, _, psi = _drive(seed=9, dur=400.0)
    t = imu0.stamp_s
    pitch = np.radians(4.0) * np.sin(2 * np.pi * (t - t[0]) / 47.0)
    roll = np.radians(3.0) * np.sin(2 * np.pi * (t - t[0]) / 31.0)
    r = Rotation.from_euler("ZYX", np.column_stack([psi, pitch, roll]))
    field = np.tile(f_n, (t.size, 1))
    vertical = np.zeros(t.size, bool)
    for k, s0 in enumerate(np.linspace(30, 360, 8)):
        sel = (t - t[0] > s0) & (t - t[0] < s0 + 6)
        if k % 2:
            field[sel] += [0.0, 0.0, 0.12 * G]  # vertical only: the horizontal field is intact
            vertical |= sel
        else:
            field[sel] += [0.0, 0.06 * G, 0.0]  # horizontal: turns the magnetometer yaw
    mag = r.inv().apply(field) @ a.T + h + rng.normal(0, 1.5e-3 * G, (t.size, 3))
    acc = r.inv().apply(np.array([0.0, 0.0, -9.81]))
    imu = ImuData(stamp_s=t, acc_b=acc, gyro_b=imu0.gyro_b, mag_b=mag)
    st_ = HeadingSettings(declination_deg=0.0, cutoff_hz=0.02)
    flat = estimate_headings(imu, None, cal, replace(st_, tilt_compensate=False))
    res = estimate_headings(imu, None, cal, replace(st_, tilt_compensate=True))
    # the default ('auto') sees the tilt from the data (gyro consistency), without GPS
    auto = estimate_headings(imu, None, cal, st_)
    assert any(n.startswith("tilt compensation: acc (auto") for n in auto.notes)
    np.testing.assert_allclose(auto.yaw_mag, res.yaw_mag, atol=1e-9)
    # levelling matters with tilt and a 66-degree dip
    clean = np.ones(t.size, bool)
    for s0 in np.linspace(30, 360, 8):
        clean &= ~((t - t[0] > s0 - 2) & (t - t[0] < s0 + 8))
    assert rms_deg(res.yaw_mag[clean], psi[clean]) < 0.3 * rms_deg(flat.yaw_mag[clean],
                                                                    psi[clean])
    assert rms_deg(res.yaw_acf, psi) < 1.5
    assert rms_deg(res.yaw_acf, psi) < 0.75 * rms_deg(res.yaw_cf, psi)  # measured 0.66
    # the 3-D gate (total field, dip) catches the vertical disturbances too
    assert res.mag_weight[vertical].mean() < 0.1
    assert res.mag_weight[clean].mean() > 0.9


def test_identity_calibration_is_raw():
    imu, _, _ = _drive(seed=6, dur=60.0)
    res = estimate_headings(imu, None, identity_calibration(), HeadingSettings(declination_deg=0))
    np.testing.assert_allclose(wrap_rad(res.yaw_mag - res.yaw_mag_raw), 0.0, atol=1e-12)
    none = estimate_headings(imu, None, None, HeadingSettings(declination_deg=0))
    np.testing.assert_allclose(none.yaw_acf, res.yaw_acf, atol=1e-12)
    assert any("no magnetometer calibration" in n for n in none.notes)


# --- real data --------------------------------------------------------------------------------
@pytest.mark.realdata
def test_real_ruggles_drive_beats_the_reference(tmp_path, capsys):
    from conftest import real_path
    from imunav.cli import main
    from imunav.io import load

    circles = real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")
    drive = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    cal = fit_calibration(load(circles).require_imu())
    rec = load([drive, gps])
    res = estimate_headings(rec.require_imu(), rec.require_gps(), cal)
    sc = {k: v.rms_deg for k, v in res.scores.items()}
    assert np.degrees(res.declination_rad) == pytest.approx(-14.2, abs=0.3)
    # reference (shared/data/README.md): raw 33.5, plain conic fit 11.4, VN-100 yaw 8.3,
    # gyro 4.9, first-order CF 7.2 (0.002 Hz) .. 10.4 (0.05 Hz)
    # the GPS puck stamps its fixes late. The course alone said 0.39 s, biased low by the
    # antenna's lever arm (x_a w / v looks like an early GPS); the shared estimate (speed
    # 0.66 +/- 0.09 s, course with the lever arm fitted 0.62 +/- 0.03 s) is 0.62 s, the
    # value the velocity module uses too
    assert 0.5 < res.gps_latency_s < 0.75
    assert res.gps_latency_std_s < 0.1
    assert sc["mag_raw"] > 30.0
    # our fit is at the level of the plain fit: measured 10.8 with the course-only latency
    # 0.39 s, 12.1 with the shared 0.62 s (the only score that prefers the shorter lag;
    # every fused score improves: acf 3.59 -> 3.53, acf_test 2.59 -> 2.56)
    assert sc["mag"] < 12.5
    assert sc["cf"] < 6.5  # zero-phase CF with bias removal at 0.002 Hz (measured 5.8)
    assert sc["acf"] < 4.0  # adaptive CF beats every reference figure (measured 3.5)
    assert sc["acf_no_latency"] < 4.9  # even with the GPS stamps as recorded (measured 4.5)
    assert sc["acf_test"] < 3.2  # on the held-out second half (measured 2.6)
    assert sc["acf"] < sc["cf"] < sc["mag"] < sc["mag_raw"]
    # the CLI writes the CSV with the documented columns and prints the scores
    cal_path = tmp_path / "calibration.json"
    assert main(["calibrate", str(circles), "-o", str(cal_path)]) == 0
    out = tmp_path / "heading.csv"
    assert main(["heading", str(drive), str(gps), "--calibration", str(cal_path),
                 "-o", str(out)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "stamp", "yaw_mag_raw_deg", "yaw_mag_deg", "yaw_gyro_deg",
                          "yaw_cf_deg", "yaw_imu_deg"]
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data[0, 0] == 0.0 and data.shape[0] == len(rec.imu)
    assert np.all(np.abs(data[:, 2:8]) <= 180.0)
    # (-180, 180] as written: rounded before wrapping (the gyro yaw once read -180.000)
    assert np.all(data[:, [2, 3, 4, 5, 6, 7, 9]] > -180.0)
    assert "acf" in capsys.readouterr().out
    # a bad cut-off: one-line error, exit 2
    assert main(["heading", str(drive), "--calibration", str(cal_path), "-o", str(out),
                 "--cutoff", "fast"]) == 2


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False), st.integers(0, 4))
@example(0.0005, 3)
def test_wrap_deg_for_output_stays_in_range_as_written(a, decimals):
    from imunav.units import wrap_deg_for_output

    w = float(wrap_deg_for_output(a, decimals))
    text = float(f"{w:.{decimals}f}")
    assert -180.0 < text <= 180.0
    # the same angle as the rounded input (numpy's rounding of the scaled value, which the
    # function documents; Python's round() may differ from it by one unit at binary ties
    # such as 0.0005)
    r = float(np.round(a, decimals))
    assert abs(((text - r + 180.0) % 360.0) - 180.0) < 10.0 ** -decimals


def test_wrap_deg_for_output_edge_cases():
    from imunav.units import wrap_deg_for_output

    got = wrap_deg_for_output(np.array([-179.9996, -180.0, 179.9996, -540.0, np.nan]), 3)
    assert [f"{x:.3f}" for x in got[:4]] == ["180.000"] * 4 and np.isnan(got[4])


def test_fast_unwrap_equals_numpy_bit_for_bit():
    """imunav.filters.unwrap is np.unwrap, bit for bit: smooth and wrapped series, NaN,
    steps of exactly pi, signed zeros, 2-D along either axis."""
    from imunav.filters import unwrap

    rng = np.random.default_rng(5)
    wrapped = np.angle(np.exp(1j * np.cumsum(rng.normal(0.0, 0.3, 20000))))
    holes = wrapped.copy()
    holes[::97] = np.nan
    steps = rng.uniform(-10.0, 10.0, 5000)
    steps[5:9] = [np.pi, 0.0, -np.pi, 0.0]
    cases = [np.cumsum(rng.normal(0.0, 0.01, 20000)), wrapped, holes, steps,
             np.array([-0.0, -0.0, 1.0]), np.array([1.0])]
    for c in cases:
        got, ref = unwrap(c), np.unwrap(c)
        assert np.array_equal(got, ref, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(ref))
    m = np.angle(np.exp(1j * rng.normal(0.0, 2.0, (40, 300))))
    for ax in (0, 1, -1):
        assert np.array_equal(unwrap(m, axis=ax), np.unwrap(m, axis=ax))
