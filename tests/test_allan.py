"""Allan deviation, noise terms, stationarity checks, navigation budget, `imunav allan`.

Oracles: a plain loop of the textbook definition (block averages, not the cumulative sum),
allantools (oadev, edf_simple, autocorr_noise_id), closed-form Allan variances of discrete
white / random-walk / white-phase / ramp data, a seeded simulator with known N, B, K
(white + FFT-shaped flicker + random walk, below), Monte-Carlo coverage of the confidence
intervals, Monte-Carlo propagation of gyro/accel noise for the navigation budget, and
round trips through allan.json.
"""

from __future__ import annotations

import json
import math

import allantools
import allantools.ci as atci
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import real_path
from imunav.allan import (
    BIAS_FACTOR,
    AllanAnalysis,
    allan_deviation,
    analyze_stationary,
    check_stationary,
    edf_greenhall,
    edf_simple,
    fit_noise,
    noise_id_lag1,
    plan_recording,
    plot_allan,
    tau_grid,
)
from imunav.cli import main
from imunav.errors import InsufficientDataError
from imunav.model import ImuData
from imunav.noise import (
    VN100_DATASHEET,
    ImuNoise,
    compare_with_datasheet,
    datasheet_noise,
    heading_error_rad,
    navigation_budget,
    position_error_m,
    quoted,
)

# ----------------------------------------------------------------------------- generators


def simulate_rate(n: int, fs: float, N: float, B: float, K: float, rng, k: int = 1) -> np.ndarray:
    """(n, k) stationary rate data with known IEEE-952 noise terms (the test's oracle).

    * white rate noise of density N: per-sample std N sqrt(fs), so adev = N / sqrt(tau);
    * bias instability B: flicker noise with two-sided PSD S(f) = B^2 / (2 pi f), made by
      shaping white noise in the FFT domain (unit-variance white noise has two-sided PSD
      1/fs, so the gain is sqrt(S(f) fs)); for this PSD the Allan variance is
      4 int S(f) sin^4(pi f tau) / (pi f tau)^2 df = (2 ln 2 / pi) B^2, i.e. adev = 0.664 B:
      the definition under which the 0.664 factor applies (IEEE Std 952 Annex C);
    * rate random walk K: cumulative sum of white steps K / sqrt(fs), adev = K sqrt(tau/3).
    The flicker is generated over 2n samples and cut to n, so it is not periodic.
    """
    white = rng.standard_normal((n, k)) * N * math.sqrt(fs)
    nfft = 2 * n
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    gain = np.zeros_like(f)
    gain[1:] = B * np.sqrt(fs / (2.0 * np.pi * f[1:]))
    z = rng.standard_normal((nfft, k))
    flicker = np.fft.irfft(np.fft.rfft(z, axis=0) * gain[:, None], n=nfft, axis=0)[:n]
    walk = np.cumsum(rng.standard_normal((n, k)), axis=0) * K / math.sqrt(fs)
    return white + flicker + walk


def reference_oadev(y: np.ndarray, m: int) -> float:
    """Textbook overlapping Allan deviation from block averages (NIST SP 1065 eq. 10), a
    plain loop: sigma^2 = 1/(2 (N - 2m + 1)) sum_i (ybar_{i+m} - ybar_i)^2."""
    n = len(y)
    count = n - 2 * m + 1
    acc = 0.0
    for i in range(count):
        a = sum(y[i : i + m]) / m
        b = sum(y[i + m : i + 2 * m]) / m
        acc += (b - a) ** 2
    return math.sqrt(acc / (2.0 * count))


def stationary_imu(n: int, fs: float, rng, *, ypr: bool = False, mag: bool = True) -> ImuData:
    """A level VN-100 at rest: white noise at the datasheet densities around gravity/field."""
    t = 1.7e9 + np.arange(n) / fs
    gyro = rng.standard_normal((n, 3)) * VN100_DATASHEET.gyro_N * math.sqrt(fs) + [
        1e-3,
        -2e-3,
        5e-4,
    ]
    acc = rng.standard_normal((n, 3)) * VN100_DATASHEET.accel_N * math.sqrt(fs) + [
        0.05,
        -0.1,
        -9.81,
    ]
    if mag:
        m = rng.standard_normal((n, 3)) * VN100_DATASHEET.mag_N * math.sqrt(fs) + [
            2e-5,
            -4e-6,
            4.5e-5,
        ]
    else:
        m = np.full((n, 3), np.nan)
    return ImuData(
        stamp_s=t,
        acc_b=acc,
        gyro_b=gyro,
        mag_b=m,
        ypr=np.zeros((n, 3)) if ypr else None,
    )


# ----------------------------------------------------------------------------- the curve


def test_matches_plain_loop_reference():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((700, 2)) * [0.01, 3.0] + [0.2, -9.8]
    r = allan_deviation(x, 40.0, np.array([1, 2, 3, 5, 8, 13, 50, 200, 349]) / 40.0)
    assert r.adev.shape == (9, 2)
    for j in range(2):
        ref = np.array([reference_oadev(list(x[:, j]), int(m)) for m in r.m])
        np.testing.assert_allclose(r.adev[:, j], ref, rtol=1e-9)


def test_matches_allantools_oadev():
    rng = np.random.default_rng(2)
    fs = 100.0
    y = np.cumsum(rng.standard_normal(3000)) * 1e-4 + rng.standard_normal(3000) * 1e-3 + 0.5
    taus = np.array([1, 2, 4, 7, 16, 33, 64, 128, 256, 512, 1000]) / fs
    r = allan_deviation(y, fs, taus)
    t_ref, ad_ref, _, n_ref = allantools.oadev(y, rate=fs, data_type="freq", taus=taus)
    np.testing.assert_allclose(r.tau_s, t_ref, rtol=1e-12)
    np.testing.assert_allclose(r.adev, ad_ref, rtol=1e-9)
    np.testing.assert_array_equal(r.n_terms, n_ref)


def test_white_noise_analytic_and_octave_grid():
    rng = np.random.default_rng(3)
    s, fs = 0.02, 50.0
    x = rng.standard_normal(200_000) * s
    r = allan_deviation(x, fs)  # octave default
    assert np.all(r.m == 2 ** np.arange(r.m.size))
    assert r.m[-1] <= 100_000 < 2 * r.m[-1]
    # discrete white noise: adev(m) = s / sqrt(m) exactly in expectation; check where
    # the estimate is precise (EDF > 1000 -> 2.2 % 1-sigma)
    good = r.edf > 1000
    np.testing.assert_allclose(r.adev[good], s / np.sqrt(r.m[good]), rtol=0.08)
    assert np.all(r.alpha[r.m <= 1024] == 0)  # identified as white rate noise
    assert np.all((r.adev_lo < r.adev) & (r.adev < r.adev_hi))


def test_random_walk_and_white_phase_analytic():
    rng = np.random.default_rng(4)
    q, n = 1e-3, 400_000
    rw = np.cumsum(rng.standard_normal(n)) * q
    r = allan_deviation(rw, 1.0, np.array([4.0, 16.0, 64.0]))
    # discrete random walk: avar(m) = q^2 (2 m^2 + 1) / (6 m)
    expect = q * np.sqrt((2 * r.m**2 + 1) / (6.0 * r.m))
    assert np.all(np.abs(r.adev / expect - 1) < 3 * (r.adev_hi / r.adev - 1) + 0.02)
    assert np.all(r.alpha == -2)
    # white phase (angle quantisation): rate = diff(e) fs, avar = 3 var(e) / tau^2
    e = rng.uniform(-0.5, 0.5, n + 1) * 1e-3
    fs = 100.0
    wp = np.diff(e) * fs
    r2 = allan_deviation(wp, fs, np.array([0.02, 0.08, 0.32]))
    np.testing.assert_allclose(r2.adev, np.sqrt(3.0 * (1e-3**2 / 12)) / r2.tau_s, rtol=0.03)
    assert np.all(r2.alpha == 2)


def test_gaps_pool_segments_without_straddling():
    """With breaks, the sums of squared differences of each segment are pooled; a bias
    step across the gap (the unit re-powered) must not leak into the curve."""
    rng = np.random.default_rng(13)
    a = rng.standard_normal(300) * 0.01
    b = rng.standard_normal(200) * 0.01 + 5.0  # a different bias after the gap
    x = np.concatenate([a, b])
    r = allan_deviation(x, 10.0, np.array([0.1, 0.4, 1.2, 12.0]), breaks=np.array([300]))
    for i, m in enumerate(r.m):
        num = den = 0.0
        for seg in (a, b):
            cnt = len(seg) - 2 * m + 1
            if cnt > 0:
                num += reference_oadev(list(seg), int(m)) ** 2 * 2 * cnt
                den += 2 * cnt
        assert r.adev[i] == pytest.approx(math.sqrt(num / den), rel=1e-9)
        assert r.n_terms[i] == max(301 - 2 * m, 0) + max(201 - 2 * m, 0)
    assert r.m[-1] == 120 and r.n_terms[-1] == 61  # only the first segment is long enough
    # bridged, the 5.0 step dominates every tau
    bridged = allan_deviation(x, 10.0, np.array([0.1, 0.4, 1.2, 12.0]))
    assert np.all(bridged.adev > 3 * r.adev)
    # EDFs of independent segments add
    one = allan_deviation(a, 10.0, np.array([0.1]), alpha=0).edf[0]
    two = allan_deviation(b, 10.0, np.array([0.1]), alpha=0).edf[0]
    both = allan_deviation(x, 10.0, np.array([0.1]), alpha=0, breaks=np.array([300])).edf[0]
    assert both == pytest.approx(one + two)
    # a recording with a dropped stretch of stamps: analyze_stationary splits there
    imu = stationary_imu(8000, 40.0, rng)
    keep = np.ones(8000, bool)
    keep[4000:4400] = False
    a2 = analyze_stationary(imu.select(keep))
    assert any("1 gap(s)" in w and "2 gap-free segments" in w for w in a2.warnings)


def test_edf_matches_allantools():
    for n_phase in (101, 1001, 72001):
        for alpha in (2, 1, 0, -1, -2):
            # flicker at m = 1: allantools drops the square of SP 1065 (see below)
            ms = [
                m
                for m in (1, 2, 3, 10, 33, 100, 1000)
                if 2 * m < n_phase - 5 and not (alpha == -1 and m == 1)
            ]
            ours = edf_simple(n_phase, np.array(ms), alpha)
            ref = np.array([atci.edf_simple(n_phase, m, alpha) for m in ms])
            ref = np.maximum(ref, 1.0)  # ours never goes below 1
            np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_edf_greenhall_matches_allantools():
    checked = 0
    for n_phase in (101, 1001, 10001, 720001):
        for alpha in (2, 1, 0, -1, -2):
            for m in (1, 2, 3, 5, 10, 33, 34, 50, 100, 300, 1000, 10000, 100000):
                if 2 * m >= n_phase - 3:
                    continue
                try:
                    ref = atci.edf_greenhall(alpha, 2, m, n_phase, overlapping=True)
                except NotImplementedError:  # white phase at the longest taus
                    ref = atci.edf_simple(n_phase, m, alpha)
                assert edf_greenhall(n_phase, m, alpha) == pytest.approx(max(ref, 1.0), rel=1e-9)
                checked += 1
    assert checked > 150


def test_edf_flicker_m1_monte_carlo():
    """EDF = 2 E[avar]^2 / Var[avar] measured over 2000 flicker runs, at m = 1 and 2."""
    rng = np.random.default_rng(12)
    n = 512
    x = simulate_rate(n, 1.0, 0.0, 1.0, 0.0, rng, k=2000)
    r = allan_deviation(x, 1.0, np.array([1.0, 2.0]), alpha=-1)
    avar = r.adev**2
    edf_mc = 2 * avar.mean(axis=1) ** 2 / avar.var(axis=1)
    # the Monte-Carlo EDF itself scatters by about sqrt(2 / 2000) = 3 % (more for flicker)
    np.testing.assert_allclose(r.edf[:, 0], edf_mc, rtol=0.12)
    assert atci.edf_simple(n + 1, 1, -1) < 1.0  # allantools' version, far off


def test_noise_id_matches_allantools():
    rng = np.random.default_rng(5)
    n = 4096
    series = {
        0: rng.standard_normal(n),
        -2: np.cumsum(rng.standard_normal(n)),
        2: np.diff(rng.standard_normal(n + 1)),
        -1: simulate_rate(n, 1.0, 0.0, 1.0, 0.0, rng)[:, 0],
    }
    for alpha, y in series.items():
        for m in (1, 4):
            ours = noise_id_lag1(y, m)
            ref = atci.autocorr_noise_id(y, m, data_type="freq")
            assert ours is not None
            assert ours[0] == ref[0]
            assert ours[1] == pytest.approx(ref[1], abs=1e-9)
            if m == 1:
                assert ours[0] == alpha
    assert noise_id_lag1(series[0], 200) is None  # fewer than 32 blocks


def test_confidence_interval_coverage_monte_carlo():
    """The 68.3 % intervals contain the true adev in about 68 % of independent runs."""
    rng = np.random.default_rng(6)
    runs, n = 600, 1024
    white = rng.standard_normal((n, runs))
    r = allan_deviation(white, 1.0, np.array([2.0, 8.0, 32.0, 128.0]))
    truth = 1.0 / np.sqrt(r.m)[:, None]
    cover = ((r.adev_lo <= truth) & (truth <= r.adev_hi)).mean(axis=1)
    # binomial sd with 600 runs: 1.9 %; the EDF formulas are approximations
    assert np.all(np.abs(cover - 0.683) < 0.08), cover
    q = 1.0
    rw = np.cumsum(rng.standard_normal((n, runs)), axis=0) * q
    r = allan_deviation(rw, 1.0, np.array([4.0, 16.0, 64.0]), alpha=-2)
    truth = np.sqrt((2 * r.m**2 + 1) / (6.0 * r.m))[:, None]
    cover = ((r.adev_lo <= truth) & (truth <= r.adev_hi)).mean(axis=1)
    assert np.all(np.abs(cover - 0.683) < 0.10), cover
    r = allan_deviation(rw, 1.0, np.array([4.0, 16.0, 64.0]), alpha=-2, edf="greenhall")
    cover = ((r.adev_lo <= truth) & (truth <= r.adev_hi)).mean(axis=1)
    assert np.all(np.abs(cover - 0.683) < 0.10), cover


@settings(max_examples=25, deadline=None)
@given(
    scale=st.floats(1e-6, 1e3),
    offset=st.floats(-1e3, 1e3),
    seed=st.integers(0, 2**31),
)
def test_scale_and_offset_property(scale, offset, seed):
    x = np.random.default_rng(seed).standard_normal(500)
    a = allan_deviation(x, 10.0).adev
    b = allan_deviation(scale * x + offset, 10.0).adev
    np.testing.assert_allclose(b, scale * a, rtol=1e-6)


def test_bad_input():
    with pytest.raises(InsufficientDataError):
        allan_deviation(np.zeros(2), 1.0)
    x = np.ones(100)
    x[5] = np.nan
    with pytest.raises(Exception, match="non-finite"):
        allan_deviation(x, 1.0)
    r = allan_deviation(
        np.random.default_rng(0).standard_normal(100), 1.0, np.array([1.0, 10.0, 500.0])
    )
    assert list(r.m) == [1, 10]
    assert "500 s dropped" in r.warnings[0]
    assert tau_grid(100, 1.0, "decade").tolist() == [1, 2, 5, 10, 20, 50]


# ----------------------------------------------------------------------------- noise terms

FS = 100.0
N_TRUE = VN100_DATASHEET.gyro_N  # 6.1e-5 rad/s/sqrt(Hz): 0.0035 deg/s/sqrt(Hz)
B_TRUE = VN100_DATASHEET.gyro_B  # 4.85e-5 rad/s: 10 deg/h
K_TRUE = 2.0e-5  # rad/s^2/sqrt(Hz): crosses 0.664 B at tau = 7.7 s


def test_recovers_known_noise_terms_from_two_hours():
    """2 h at 100 Hz of white + flicker + random walk: N, K within 10 %, B within 25 %.

    Seed 0 is the first one tried. Over 20 seeds (benchmarks/bench_allan.py --mc) the
    relative errors scatter by about 0.2 % (N), 3 % (B) and 7 % (K) 1-sigma: K from 2 h
    is at its statistical limit, which the reported K sigma says.
    """
    rng = np.random.default_rng(0)
    x = simulate_rate(int(2 * 3600 * FS), FS, N_TRUE, B_TRUE, K_TRUE, rng)[:, 0] + 3e-3
    p = fit_noise(allan_deviation(x, FS), sensor="gyro", axis="z")
    assert p.N.value == pytest.approx(N_TRUE, rel=0.10)
    assert p.B.value == pytest.approx(B_TRUE, rel=0.25)
    assert p.K.value == pytest.approx(K_TRUE, rel=0.10)
    for term, truth in ((p.N, N_TRUE), (p.B, B_TRUE), (p.K, K_TRUE)):
        assert term.resolved
        assert abs(term.value - truth) < 3 * term.sigma  # the uncertainty means something
        assert term.sigma < 0.3 * term.value
    assert not p.R.resolved
    assert p.N.dominates_s[0] == pytest.approx(0.01) and p.K.dominates_s[1] > 1000
    # the classic read-off of B from the minimum is biased high by N and K around it
    assert p.adev_min / BIAS_FACTOR > p.B.value
    # the SI -> quoted conversion: 0.0035 deg/s/sqrt(Hz) = 0.21 deg/sqrt(h)
    assert quoted("gyro", "N", p.N.value)[0] == pytest.approx(0.21, rel=0.1)
    assert quoted("gyro", "B", p.B.value)[0] == pytest.approx(10.0, rel=0.25)


def test_single_terms_and_upper_bounds():
    rng = np.random.default_rng(7)
    n = 200_000
    # pure white: only N resolved, B and K reported as upper bounds
    p = fit_noise(allan_deviation(rng.standard_normal(n) * 0.01 * math.sqrt(FS), FS))
    assert p.N.resolved and p.N.value == pytest.approx(0.01, rel=0.02)
    assert not p.B.resolved and not p.K.resolved
    assert p.B.value == 0.0 and 0 < p.B.upper < 0.01
    # quantisation: an angle random walk read through a quantiser of step q; the rate
    # output differentiates it: white rate noise N plus quantisation Q = q / sqrt(12)
    step = 1e-3
    angle = np.cumsum(rng.standard_normal(n + 1)) * step
    q_rate = np.diff(np.round(angle / step) * step) * FS
    p = fit_noise(allan_deviation(q_rate, FS))
    assert p.Q.resolved and p.Q.value == pytest.approx(step / math.sqrt(12.0), rel=0.15)
    assert p.N.value == pytest.approx(step * math.sqrt(FS), rel=0.05)
    # a rate ramp R (e.g. warm-up drift): adev = R tau / sqrt(2)
    t = np.arange(n) / FS
    ramp = 1e-6 * t + rng.standard_normal(n) * 1e-4
    p = fit_noise(allan_deviation(ramp, FS))
    assert p.R.resolved and p.R.value == pytest.approx(1e-6, rel=0.1)


@settings(max_examples=15, deadline=None)
@given(exponent=st.integers(-12, 3), seed=st.integers(0, 2**31))
def test_fit_is_scale_equivariant(exponent, seed):
    """Tesla-sized magnetometer noise and rad/s gyros fit alike: the fit scales with x."""
    x = simulate_rate(20_000, 10.0, 1.0, 0.3, 0.01, np.random.default_rng(seed))[:, 0]
    p1 = fit_noise(allan_deviation(x, 10.0))
    p2 = fit_noise(allan_deviation(x * 10.0**exponent, 10.0))
    for name in ("N", "B", "K"):
        t1, t2 = p1.terms()[name], p2.terms()[name]
        assert t1.resolved == t2.resolved
        assert t2.value == pytest.approx(t1.value * 10.0**exponent, rel=1e-6)
        assert t2.upper == pytest.approx(t1.upper * 10.0**exponent, rel=1e-6)


def test_flat_channel_reports_no_noise():
    p = fit_noise(allan_deviation(np.full(1000, 0.25), 10.0))
    assert not any(t.resolved for t in p.terms().values())
    assert p.N.upper == 0.0
    imu = stationary_imu(4000, 40.0, np.random.default_rng(0))
    acc = imu.acc_b.copy()
    acc[:, 1] = 0.0  # a channel the driver never fills
    a = analyze_stationary(ImuData(imu.stamp_s, acc, imu.gyro_b, imu.mag_b))
    assert any("accel: axis y never changes" in w for w in a.warnings)
    assert a.param("accel", "x").N.resolved and not a.param("accel", "y").N.resolved


def test_recording_plan_predicts_the_scatter_of_the_fit():
    """plan_recording's predicted sigma against the scatter of fit_noise over 24 seeds."""
    fs, T = 10.0, 1200.0
    N, B, K = 0.3, 0.3, 0.1
    est = []
    for seed in range(24):
        x = simulate_rate(int(T * fs), fs, N, B, K, np.random.default_rng(100 + seed))[:, 0]
        p = fit_noise(allan_deviation(x, fs))
        est.append([p.N.value / N, p.B.value / B, p.K.value / K])
    scatter = np.std(est, axis=0)
    plan = plan_recording(rate_hz=fs, N=N, B=B, K=K, durations_s=np.array([T / 4, T, 4 * T]))
    predicted = np.array([plan.rel_sigma[t][1] for t in "NBK"])
    # a standard deviation from 24 runs is itself uncertain by ~15 %; the fit's term
    # elimination near the resolution limit widens K's tails
    assert np.all(predicted / scatter > [0.6, 0.6, 0.4]), (predicted, scatter)
    assert np.all(predicted / scatter < [1.7, 1.7, 1.7]), (predicted, scatter)
    # longer recordings: every term better; K improves fastest
    for t in "NBK":
        assert plan.rel_sigma[t][0] > plan.rel_sigma[t][1] > plan.rel_sigma[t][2]
    gain = {t: plan.rel_sigma[t][1] / plan.rel_sigma[t][2] for t in "NBK"}
    assert gain["K"] > gain["N"]
    need = plan_recording(rate_hz=fs, N=N, B=B, K=K, target=0.1).needed_s
    assert need["N"] < need["B"] < need["K"]
    check = plan_recording(rate_hz=fs, N=N, B=B, K=K, durations_s=np.array([need["K"]]))
    assert check.rel_sigma["K"][0] == pytest.approx(0.1, rel=0.15)


# ----------------------------------------------------------------------------- stationarity


def test_check_stationary_finds_the_motion():
    rng = np.random.default_rng(8)
    fs, n = 40.0, 40 * 300
    imu = stationary_imu(n, fs, rng)
    gyro = imu.gyro_b.copy()
    acc = imu.acc_b.copy()
    assert check_stationary(gyro, acc, fs).n_moving == 0
    # a 5-s turn at 20 deg/s from 100 s, and a knock (vibration) at 250 s
    gyro[4000:4200, 2] += math.radians(20.0)
    acc[10000:10040] += rng.standard_normal((40, 3)) * 0.5
    c = check_stationary(gyro, acc, fs)
    moving_s = c.start_index[c.moving] / fs
    assert set(moving_s) == {100.0, 101.0, 102.0, 103.0, 104.0, 250.0}
    assert c.still == slice(4200, 10000)


def test_analyze_stationary_warnings_and_selection():
    rng = np.random.default_rng(9)
    fs, n = 40.0, 40 * 200
    imu = stationary_imu(n, fs, rng, ypr=True)
    gyro = imu.gyro_b.copy()
    gyro[2000:2400, 0] += 0.5  # a bump at 50-60 s
    gyro[7000, 1] = np.nan
    moved = ImuData(imu.stamp_s, imu.acc_b, gyro, imu.mag_b, imu.ypr)
    a = analyze_stationary(moved, source="sim.csv")
    text = " ".join(a.warnings)
    assert "moved in 10 of 200" in text and "--still" in text
    assert "bias-compensated" in text  # ypr present: VN-100 $VNYMR rates
    assert "1 samples with missing values interpolated" in text
    assert "200 s long" in text
    assert set(a.curves) == {"gyro", "accel", "mag"} and len(a.params) == 9
    s = analyze_stationary(moved, still_only=True, bias_compensated=False)
    assert s.segment_s == pytest.approx((60.0, 200.0), abs=1e-5)
    assert not any("bias-compensated" in w for w in s.warnings)
    gz = s.param("gyro", "x")
    assert gz.N.value == pytest.approx(VN100_DATASHEET.gyro_N, rel=0.1)
    # no magnetometer: skipped quietly; too few samples: a one-line error
    nomag = analyze_stationary(stationary_imu(2000, fs, rng, mag=False))
    assert set(nomag.curves) == {"gyro", "accel"}
    with pytest.raises(InsufficientDataError, match="at least"):
        analyze_stationary(stationary_imu(50, fs, rng), source="short.csv")


def test_json_round_trip_and_plot(artifacts_dir):
    rng = np.random.default_rng(10)
    a = analyze_stationary(stationary_imu(40 * 300, 40.0, rng), source="sim")
    d = json.loads(json.dumps(a.to_json(), allow_nan=False))
    gx = d["sensors"]["gyro"]["x"]
    for key in ("N", "B", "K", "tau_s", "adev", "adev_lo", "adev_hi"):
        assert key in gx
    assert gx["N"] == pytest.approx(a.param("gyro", "x").N.value)
    assert d["sensors"]["accel"]["z"]["N_unit"] == "m/s^2/sqrt(Hz)"
    # a term the 5-min curve does not resolve is null, with its upper bound, never 0
    assert gx["K"] is None and gx["K_upper"] > 0 and gx["K_quoted"]["upper"] > 0
    assert d["recording_plan"]["gyro"]["needed_s"]["N"] > 0
    b = AllanAnalysis.from_json(d)
    assert json.dumps(b.to_json(), sort_keys=True) == json.dumps(d, sort_keys=True)
    np.testing.assert_allclose(b.curves["accel"].adev, a.curves["accel"].adev)
    assert b.imu_noise() == a.imu_noise()
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    plot_allan(ax, a, "gyro")
    assert ax.get_xscale() == "log" and len(ax.get_lines()) >= 4
    fig.savefig(artifacts_dir / "allan_gyro_sim.png")


def test_measured_noise_fallbacks_for_unresolved_terms():
    """A 10-min white-noise recording resolves N only; B and K fall back as asked."""
    a = analyze_stationary(stationary_imu(40 * 600, 40.0, np.random.default_rng(14)))
    gz = a.param("gyro", "z")
    assert gz.N.resolved and not gz.B.resolved and not gz.K.resolved
    sheet = datasheet_noise()
    d = a.imu_noise()  # default: the datasheet's value where the recording is silent
    assert d.gyro_N == gz.N.value and d.gyro_B == sheet.gyro_B and d.gyro_K == 0.0
    assert "gyro_B (datasheet)" in d.unknown and "gyro_K" in d.unknown
    u = a.imu_noise(fallback="upper")
    assert u.gyro_B == gz.B.upper and u.gyro_K == gz.K.upper
    z = a.imu_noise(fallback="zero")
    assert z.gyro_B == 0.0 and z.accel_B == 0.0
    rows = {r.quantity: r for r in a.datasheet_rows()}
    assert not rows["gyro noise density"].measured_is_upper
    assert rows["gyro noise density"].ratio == pytest.approx(1.0, rel=0.05)
    assert rows["gyro bias stability"].measured_is_upper
    assert rows["mag noise density"].ratio == pytest.approx(1.0, rel=0.05)
    text = a.table()
    assert "B<" in text and "at most" in text
    b = navigation_budget(d, speed_mps=5.0)
    assert "gyro_B (datasheet)" in b.table()


# ----------------------------------------------------------------------------- budget


def test_budget_matches_monte_carlo_propagation():
    """Integrate simulated gyro/accel noise; compare the spread with the formulas."""
    rng = np.random.default_rng(11)
    fs, t_end, runs = 50.0, 20.0, 2000
    n = int(fs * t_end)
    dt = 1.0 / fs
    noise = ImuNoise(gyro_N=1e-3, gyro_B=0.0, gyro_K=1e-4, accel_N=2e-3, accel_B=0.0, accel_K=1e-3)
    v = 8.0
    w_g = rng.standard_normal((n, runs)) * noise.gyro_N / math.sqrt(dt)
    k_g = np.cumsum(rng.standard_normal((n, runs)), axis=0) * noise.gyro_K * math.sqrt(dt)
    psi = np.cumsum(w_g + k_g, axis=0) * dt  # heading error
    cross = np.cumsum(v * psi, axis=0) * dt
    w_a = rng.standard_normal((n, runs)) * noise.accel_N / math.sqrt(dt)
    k_a = np.cumsum(rng.standard_normal((n, runs)), axis=0) * noise.accel_K * math.sqrt(dt)
    along = np.cumsum(np.cumsum(w_a + k_a, axis=0) * dt, axis=0) * dt
    for t in (5.0, 20.0):
        i = int(t * fs) - 1
        assert psi[i].std() == pytest.approx(float(heading_error_rad(noise, t)), rel=0.07)
        pos = np.hypot(along[i], cross[i])
        rms = math.sqrt(float(np.mean(pos**2)) / 1.0)
        # the budget's 1-sigma is the RSS of the per-direction sigmas = RMS of the 2-D error
        assert rms == pytest.approx(float(position_error_m(noise, t, speed_mps=v)), rel=0.07)


def test_budget_bias_terms_and_thresholds():
    noise = ImuNoise(gyro_N=0.0, gyro_B=1e-4, gyro_K=0.0, accel_N=0.0, accel_B=1e-2, accel_K=0.0)
    b = navigation_budget(noise, speed_mps=0.0, horizons_s=(10.0, 60.0), thresholds_m=(2.0, 10.0))
    np.testing.assert_allclose(b.heading_err_rad, [1e-3, 6e-3])
    np.testing.assert_allclose(b.position_err_m, [0.5e-2 * 100, 0.5e-2 * 3600])
    # 0.5 B t^2 = d  ->  t = sqrt(2 d / B)
    np.testing.assert_allclose(
        b.time_to_threshold_s, np.sqrt(2 * np.array([2.0, 10.0]) / 1e-2), rtol=1e-8
    )
    np.testing.assert_allclose(b.time_to_heading_s, np.radians([1.0, 5.0]) / 1e-4, rtol=1e-8)
    # cross track at 10 m/s: v B t^2 / 2 from the heading bias
    b2 = navigation_budget(noise, speed_mps=10.0, horizons_s=(60.0,))
    assert b2.position_terms_m["heading_bias"][0] == pytest.approx(10 * 1e-4 * 3600 / 2)
    assert b2.dominant_position_term() == ["accel_bias"]
    tilt = navigation_budget(noise, speed_mps=10.0, horizons_s=(60.0,), include_tilt=True)
    assert tilt.position_terms_m["tilt_bias"][0] == pytest.approx(9.80665 * 1e-4 * 60**3 / 6)
    with pytest.raises(ValueError):
        navigation_budget(noise, speed_mps=-1.0)


def test_datasheet_values_and_consequences():
    sheet = datasheet_noise()
    assert sheet.gyro_N == pytest.approx(0.0035 * math.pi / 180)
    assert sheet.gyro_B == pytest.approx(10 * math.pi / 180 / 3600)
    assert sheet.accel_N == pytest.approx(0.14e-3 * 9.80665)
    assert sheet.accel_B == pytest.approx(0.04e-3 * 9.80665)
    assert all(r.ratio == pytest.approx(1.0) for r in compare_with_datasheet(sheet))
    b = navigation_budget(sheet, speed_mps=10.0)
    # heading after 10 min: dominated by the 10 deg/h bias: 10/6 deg, plus ARW
    assert b.heading_err_deg[2] == pytest.approx(
        math.hypot(10 / 6, 0.0035 * math.sqrt(600)), rel=1e-9
    )
    assert 0 < b.time_to_threshold_s[0] < b.time_to_threshold_s[1]
    d = json.loads(json.dumps(b.to_json(), allow_nan=False))
    assert d["time_to_threshold_s"][0] == pytest.approx(b.time_to_threshold_s[0])
    assert "position error reaches 2 m after" in b.table()


# ----------------------------------------------------------------------------- CLI, real data


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory):
    """The simulator's stationary VN-100 (datasheet noise), 300 s at 40 Hz, as lab CSV."""
    from imunav.sim import simulate, write_run

    root = tmp_path_factory.mktemp("allan_sim")
    run = simulate("stationary", seed=3, rate_hz=40.0, duration_s=300.0)
    paths = write_run(run, root / "sim", formats=("csv",))
    imu_csv = root / "sim" / "csv" / "imu.csv"
    assert imu_csv in paths or imu_csv.parent in paths
    return imu_csv


def test_cli_on_simulated_stationary_recording(sim_csv, tmp_path, capsys):
    imu_csv = sim_csv
    out = tmp_path / "out"
    assert main(["allan", str(imu_csv), "-o", str(out), "--speed", "5"]) == 0
    d = json.loads((out / "allan.json").read_text())
    for sensor in ("gyro", "accel"):
        for axis in "xyz":
            assert {"N", "B", "K", "tau_s", "adev", "adev_lo", "adev_hi"} <= set(
                d["sensors"][sensor][axis]
            )
    # the simulator's gyro/accel white noise is the VN-100 datasheet density
    ratio = {r["quantity"]: r["ratio"] for r in d["datasheet_comparison"]}
    assert ratio["gyro noise density"] == pytest.approx(1.0, rel=0.1)
    assert ratio["accel noise density"] == pytest.approx(1.0, rel=0.1)
    # the magnetometer: white noise of mag_noise_rms_t per sample -> density rms / sqrt(rate)
    from imunav.sim import SimParams

    mag_density = SimParams().mag_noise_rms_t / math.sqrt(40.0)
    for axis in "xyz":
        assert d["sensors"]["mag"][axis]["N"] == pytest.approx(mag_density, rel=0.1)
    assert d["navigation_budget"]["measured"]["speed_mps"] == 5.0
    for name in ("allan_gyro.png", "allan_accel.png", "allan_budget.png", "allan.txt"):
        assert (out / name).stat().st_size > 0
    assert "Allan deviation of" in capsys.readouterr().out


def test_cli_options(sim_csv, tmp_path, capsys):
    out = tmp_path / "o"
    argv = [
        "allan",
        str(sim_csv),
        "-o",
        str(out),
        "--no-plots",
        "--sensors",
        "gyro",
        "--taus",
        "0.1,1,10,400",
        "--start",
        "100",
        "--end",
        "250",
        "--bias-compensated",
        "no",
        "--confidence",
        "0.95",
    ]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "400 s dropped" in err and "bias-compensated" not in err
    d = json.loads((out / "allan.json").read_text())
    assert set(d["sensors"]) == {"gyro"} and d["confidence"] == 0.95
    assert d["duration_s"] == pytest.approx(150.0, abs=0.1)
    assert d["sensors"]["gyro"]["z"]["tau_s"] == pytest.approx([0.1, 1.0, 10.0], rel=1e-3)
    assert "navigation_budget" not in d  # needs gyro and accel
    assert not list(out.glob("*.png"))
    assert main(["allan", str(sim_csv), "-o", str(out), "--start", "299.5"]) == 2
    assert "only" in capsys.readouterr().err
    assert main(["allan", str(sim_csv), "-o", str(out), "--sensors", "gps"]) == 2


def test_cli_joins_pieces_of_one_session(sim_csv, tmp_path, capsys):
    """Split recordings (e.g. ROS 1 bags cut every N minutes) are joined; the time between
    them is a break; overlapping pieces are refused."""
    lines = sim_csv.read_text().splitlines(keepends=True)
    header, rows = lines[0], lines[1:]
    first, second = tmp_path / "part_0.csv", tmp_path / "part_1.csv"
    first.write_text(header + "".join(rows[:6000]))
    second.write_text(header + "".join(rows[6400:]))  # 10 s missing between the pieces
    out = tmp_path / "o"
    assert main(["allan", str(second), str(first), "-o", str(out), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "2 IMU recordings joined in time order" in err and "part_0.csv, " in err
    assert "2 gap-free segments" in err
    d = json.loads((out / "allan.json").read_text())
    assert d["n_samples"] == len(rows) - 400
    assert main(["allan", str(first), str(sim_csv), "-o", str(out), "--no-plots"]) == 2
    assert "overlap in time" in capsys.readouterr().err


@settings(max_examples=30, deadline=None)
@given(
    t1=st.floats(0.1, 1e4),
    t2=st.floats(0.1, 1e4),
    v1=st.floats(0, 40),
    v2=st.floats(0, 40),
)
def test_budget_grows_with_time_and_speed(t1, t2, v1, v2):
    noise = datasheet_noise()
    lo_t, hi_t = sorted((t1, t2))
    lo_v, hi_v = sorted((v1, v2))
    assert position_error_m(noise, lo_t, speed_mps=lo_v) <= position_error_m(
        noise, hi_t, speed_mps=lo_v
    )
    assert position_error_m(noise, lo_t, speed_mps=lo_v) <= position_error_m(
        noise, lo_t, speed_mps=hi_v
    )
    assert heading_error_rad(noise, lo_t) <= heading_error_rad(noise, hi_t)


def test_cli_errors(tmp_path, capsys):
    assert main(["allan", str(tmp_path / "missing.csv"), "-o", str(tmp_path)]) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert main(["allan", str(tmp_path / "x.csv"), "--taus", "1,abc"]) == 2
    assert "--taus" in capsys.readouterr().err


@pytest.mark.realdata
@pytest.mark.parametrize(
    "parts",
    [
        ("ruggles-2024-ros1", "circles", "circle_imu.csv"),
        ("ros2-mcap-2025-circles", "going_in_circles1"),
    ],
    ids=["ruggles-csv", "ros2-mcap"],
)
def test_real_stationary_start_short_tau_only(parts, capsys):
    """Circles runs: their first seconds are stationary (engine on). Short-tau values
    only: a 9-s segment says nothing about B or K, which the analysis must admit."""
    from imunav.io import load

    path = real_path(*parts)
    imu = load(path).require_imu()
    a = analyze_stationary(imu, still_only=True, source=str(path))
    assert a.segment_s[1] < 20.0  # the still part is at the start; then it drives circles
    assert a.bias_compensated  # $VNYMR output
    assert any("moved in" in w for w in a.warnings)
    gz = a.param("gyro", "z")
    ax = a.param("accel", "x")
    nd_g = quoted("gyro", "ND", gz.N.value)[0]
    nd_a = quoted("accel", "ND", ax.N.value)[0]
    with capsys.disabled():
        print(
            f"\n[real data, longest still segment {a.segment_s[0]:.0f}-{a.segment_s[1]:.0f} s of "
            f"{path.name}, short tau only] "
            f"gyro z noise density {nd_g:.4f} deg/s/sqrt(Hz) (datasheet 0.0035), "
            f"accel x {nd_a:.3f} mg/sqrt(Hz) (datasheet 0.14)"
        )
    assert gz.N.resolved and 0.5 < nd_g / 0.0035 < 4.0
    assert ax.N.resolved and 0.5 < nd_a / 0.14 < 4.0
    assert not gz.K.resolved and not ax.K.resolved
    mag_row = [r for r in a.datasheet_rows() if r.quantity == "mag noise density"]
    assert mag_row and 0.5 < mag_row[0].ratio < 10.0


# ---------------------------------------------------------- scipy replaced (import cost)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5), st.integers(5, 40), st.booleans())
def test_own_nnls_matches_scipy(seed, n, m, positive):
    """The fit's Lawson-Hanson NNLS against scipy.optimize.nnls (a second implementation
    of the same algorithm) on random problems, and on the Allan basis itself."""
    from scipy.optimize import nnls

    from imunav.allan._fit import _basis, _nnls

    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n))
    if positive:
        A = np.abs(A)
    b = rng.normal(size=m)
    x_ref, r_ref = nnls(A, b)
    x, r = _nnls(A, b)
    assert np.all(x >= 0)
    np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(x_ref).max()))
    assert r == pytest.approx(r_ref, rel=1e-9, abs=1e-14)
    tau = np.logspace(-1.5, 3.5, 25)
    Ab = _basis(tau)
    Ab = Ab / np.linalg.norm(Ab, axis=0)
    yb = Ab @ (np.abs(rng.normal(size=5)) * rng.integers(0, 2, 5)) * (1 + 0.1 * rng.normal(size=25))
    np.testing.assert_allclose(_nnls(Ab, yb)[0], nnls(Ab, yb)[0], rtol=1e-9, atol=1e-12)


def test_chi2_quantile_is_scipy_stats():
    from scipy.stats import chi2

    from imunav.allan._deviation import _chi2_ppf

    dof = np.array([0.0, -1.0, 0.3, 1.0, 2.5, 17.0, 1e3, 1e6, np.nan])
    for q in (0.0005, 0.1585, 0.5, 0.8415, 0.9995):
        np.testing.assert_array_equal(_chi2_ppf(q, dof), chi2.ppf(q, dof))


def test_time_to_level_matches_brentq():
    """The budget's crossing times (grid refinement) against scipy's brentq to far better
    than brentq's own tolerance."""
    from scipy.optimize import brentq

    from imunav.noise import _time_to

    for p in (1.5, 2.0, 3.0):
        def fun(t, p=p):
            return 0.01 * np.asarray(t, float) ** p + 1e-3 * np.sqrt(np.asarray(t, float))

        for level in (0.5, 2.0, 10.0, 1e4):
            ref = brentq(lambda t, level=level: float(fun(t)) - level, 1e-3, 1e7, xtol=1e-14,
                         rtol=1e-15)
            assert _time_to(fun, level) == pytest.approx(ref, rel=1e-12)
    assert math.isnan(_time_to(fun, 1e30))


def test_cli_leaves_the_gps_longitude_sign_alone_unless_asked(tmp_path, monkeypatch):
    """``imunav allan`` reads the IMU only: the GPS longitude sign is not checked against
    the IMU's evidence (a tenth of a second of a 2-h recording) unless ``--lon-sign`` says
    so; asked, the check runs."""
    from imunav.io import _lonsign
    from imunav.sim import simulate, write_run

    run = simulate("stationary", seed=4, rate_hz=40.0, duration_s=120.0)
    assert run.recording.gps is not None and len(run.recording.gps) > 10
    write_run(run, tmp_path / "sim", formats=("mcap",))  # one bag: IMU and GPS
    files = [str(next((tmp_path / "sim").glob("*_mcap")))]
    calls = []
    real = _lonsign.imu_evidence

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(_lonsign, "imu_evidence", spy)
    assert main(["allan", *files, "-o", str(tmp_path / "a"), "--no-plots", "--quiet"]) == 0
    assert calls == []
    assert main(["allan", *files, "-o", str(tmp_path / "b"), "--no-plots", "--quiet",
                 "--lon-sign", "west"]) == 0
    assert calls
