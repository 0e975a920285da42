"""The prepared drive (imunav.prepare): each shared answer equals its own computation, the
stages give the same numbers with it as without it, it refuses records or settings it was
not made for, and no module keeps derived arrays of a drive alive (no hidden caches)."""

from __future__ import annotations

import gc
import importlib
import pkgutil
import weakref
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

import imunav
from imunav.gpsvel import estimate_gps_latency, gps_speed_at, gps_velocity
from imunav.prepare import PrepareSettings, gps_pitch_reference, prepare_drive
from imunav.stationary import StationarySettings, detect_stationary, stationary_periods
from imunav.velocity import (
    DynamicsSettings,
    VelocitySettings,
    dynamics_channels,
    dynamics_check,
    forward_velocity,
    forward_velocity_with_lever_arm,
)


@pytest.fixture(scope="module")
def run():
    from imunav.sim import simulate

    return simulate("driving", seed=5, duration_s=300.0)


def _shifted(gps, lag):
    return replace(gps, stamp_s=np.asarray(gps.stamp_s, float) - lag)


@pytest.mark.parametrize("given", [None, 0.4])
def test_each_answer_equals_its_own_computation(run, given):
    imu, gps = run.recording.imu, run.recording.gps
    d = prepare_drive(imu, gps, PrepareSettings(gps_latency_s=given))
    t = np.asarray(imu.stamp_s, float)
    if given is None:
        est = estimate_gps_latency(imu, gps)
        assert d.latency is not None and d.latency_s == est.latency_s
        assert "estimated once" in d.latency_source
    else:
        assert d.latency is None and d.latency_s == given and "given" in d.latency_source
    lat = d.latency_s
    np.testing.assert_array_equal(d.gps_on_imu_clock.stamp_s, gps.stamp_s - lat)
    g = _shifted(gps, lat)
    np.testing.assert_array_equal(d.stops, detect_stationary(imu, gps=g))
    np.testing.assert_array_equal(d.stops_imu, detect_stationary(imu))
    assert d.stops.sum() < d.stops_imu.sum()  # the GPS veto removes some (slow rolling)
    starts, ends = stationary_periods(d.stops)
    np.testing.assert_array_equal(d.stop_starts, starts)
    np.testing.assert_array_equal(d.stop_ends, ends)
    np.testing.assert_array_equal(d.gps_speed_imu_mps, gps_speed_at(t, g))
    np.testing.assert_array_equal(d.gps_speed_fix_mps, gps_speed_at(g.stamp_s, g))
    np.testing.assert_array_equal(d.gps_vel.course_rad, gps_velocity(gps).course_rad)
    ref = gps_pitch_reference(imu, g, d.dt_s)
    np.testing.assert_array_equal(d.pitch_reference.acc_mps2, ref.acc_mps2)
    # w^2 against scipy directly: 2nd-order Butterworth at 2 Hz, forwards and backwards
    dt = float(np.median(np.diff(t)))
    assert d.dt_s == pytest.approx(dt, rel=1e-12)
    sos = butter(2, 2.0 / (0.5 / dt), output="sos")
    np.testing.assert_allclose(d.w2_rps2, sosfiltfilt(sos, imu.gyro_b[:, 2]) ** 2,
                               rtol=1e-12, atol=1e-15)
    for a in (d.w2_rps2, d.stops, d.stops_imu, d.gps_speed_imu_mps):
        assert not a.flags.writeable  # shared by the stages: nobody changes them
    assert imu.stamp_s.flags.writeable  # the record's own arrays are left alone


def test_without_gps_there_is_no_gps_answer(run):
    imu = run.recording.imu
    d = prepare_drive(imu, None)
    assert not d.has_gps and d.gps is None and d.latency_s == 0.0
    assert d.gps_speed_imu_mps.size == 0 and d.pitch_reference is None
    np.testing.assert_array_equal(d.stops, d.stops_imu)
    assert not prepare_drive(imu, run.recording.gps.select(slice(0, 1))).has_gps


@pytest.mark.parametrize("lag", [None, 0.25])
def test_the_velocity_is_the_same_with_the_drive_as_without(run, lag):
    """forward_velocity_with_lever_arm on a prepared drive: every array and number equal
    to the stand-alone call (which computes the same answers itself)."""
    imu, gps = run.recording.imu, run.recording.gps
    vs = VelocitySettings(gps_lag_s=lag)
    drive = prepare_drive(imu, gps, PrepareSettings.from_velocity(vs))
    with _no_check():
        v0, d0 = forward_velocity_with_lever_arm(imu, gps, vs)
        v1, d1 = forward_velocity_with_lever_arm(imu, gps, vs, drive=drive)
    for name in ("v_mps", "v_raw_mps", "acc_forward_mps2", "pitch_rad", "stationary",
                 "bias_mps2", "gps_speed_mps"):
        np.testing.assert_array_equal(getattr(v1, name), getattr(v0, name), err_msg=name)
    assert (v1.method, v1.pitch_source, v1.gps_lag_s, v1.warnings) == (
        v0.method, v0.pitch_source, v0.gps_lag_s, v0.warnings)
    np.testing.assert_equal(v1.gps_lag_std_s, v0.gps_lag_std_s)
    assert d1.x_c_m == d0.x_c_m and d1.correlation == d0.correlation
    one = forward_velocity(imu, gps, vs, drive=drive)
    np.testing.assert_array_equal(one.v_mps, forward_velocity(imu, gps, vs).v_mps)


class _no_check:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def test_a_drive_of_other_records_or_settings_is_refused(run):
    imu, gps = run.recording.imu, run.recording.gps
    drive = prepare_drive(imu, gps)
    with pytest.raises(ValueError, match="another IMU record"):
        forward_velocity(replace(imu, acc_b=imu.acc_b.copy()), gps, drive=drive)
    tight = VelocitySettings(stationary=StationarySettings(gyro_abs_max_rps=0.01))
    with pytest.raises(ValueError, match="stop or GPS-gap"):
        forward_velocity(imu, gps, tight, drive=drive)
    with pytest.raises(ValueError, match="latency"):
        forward_velocity(imu, gps, VelocitySettings(gps_lag_s=drive.latency_s + 0.1),
                         drive=drive)


@pytest.mark.parametrize("fixes", ["subset", "none"])
def test_other_gps_fixes_use_only_the_drives_imu_answers(run, fixes):
    """A velocity with other GPS fixes than the drive's (a held-out fold, none): the
    drive's IMU answers, its own GPS answers: the same numbers as without the drive."""
    imu, gps = run.recording.imu, run.recording.gps
    vs = VelocitySettings(gps_lag_s=0.2)
    drive = prepare_drive(imu, gps, PrepareSettings.from_velocity(vs))
    other = gps.select(np.arange(0, len(gps), 2)) if fixes == "subset" else None
    with _no_check():
        a = forward_velocity(imu, other, vs, drive=drive)
        b = forward_velocity(imu, other, vs)
    np.testing.assert_array_equal(a.v_mps, b.v_mps)
    np.testing.assert_array_equal(a.stationary, b.stationary)
    assert a.method == b.method and a.pitch_source == b.pitch_source


def test_dynamics_channels_computed_once_give_the_same_check(run):
    imu = run.recording.imu
    v = np.asarray(run.truth.speed_mps, float)
    ch = dynamics_channels(imu, 1.0)
    a, b = dynamics_check(imu, v), dynamics_check(imu, v, channels=ch)
    assert a.x_c_m == b.x_c_m and np.array_equal(a.ay_obs_mps2, b.ay_obs_mps2)
    b.yaw_rate_rps[:] = 0.0  # results own their arrays; the channels are not touched
    assert np.any(ch.yaw_rate_rps != 0.0)
    with pytest.raises(ValueError, match="low-passed at 1.0 Hz"):
        dynamics_check(imu, v, DynamicsSettings(lowpass_hz=2.0), channels=ch)


def test_detect_stationary_with_the_imu_test_given_is_the_same(run):
    from imunav.stationary import imu_stop_test

    imu, gps = run.recording.imu, run.recording.gps
    test = imu_stop_test(imu)
    np.testing.assert_array_equal(detect_stationary(imu, gps=gps, imu_test=test),
                                  detect_stationary(imu, gps=gps))
    assert test.dtype == bool and test.sum() >= detect_stationary(imu).sum()
    with pytest.raises(ValueError, match="imu_test must have shape"):
        detect_stationary(imu, imu_test=test[:-1])


def _all_modules():
    for info in pkgutil.walk_packages(imunav.__path__, "imunav."):
        try:
            yield importlib.import_module(info.name)
        except ImportError:  # an optional dependency of a driver (e.g. no serial port)
            continue


def test_no_module_keeps_records_or_derived_arrays(run):
    """After the velocity and the analysis' preparation, nothing holds the GPS record, its
    lag-shifted copy or N-sized arrays: the caches of derived arrays are gone."""
    mods = list(_all_modules())
    assert not any(m.__name__ == "imunav._memo" for m in mods)
    for m in mods:
        for name, val in vars(m).items():
            assert not isinstance(val, (weakref.WeakKeyDictionary, weakref.WeakValueDictionary)), (
                f"{m.__name__}.{name}: a module-level cache")
    imu = run.recording.imu
    gps = _shifted(run.recording.gps, 0.0)
    drive = prepare_drive(imu, gps)
    refs = [weakref.ref(gps), weakref.ref(drive), weakref.ref(drive.gps_on_imu_clock),
            weakref.ref(drive.w2_rps2)]
    with _no_check():
        vel, _ = forward_velocity_with_lever_arm(imu, gps, VelocitySettings(
            gps_lag_s=drive.latency_s), drive=drive)
    del gps, drive, vel
    gc.collect()
    assert [r() is None for r in refs] == [True] * len(refs)
