"""Read-only, strided or float32 inputs to the public functions compile no second
specialization of a numba kernel (numba types a read-only array apart from a writable
one: np.frombuffer, flags.writeable = False, a cached result) and give the same numbers."""

from __future__ import annotations

import numpy as np
from numba.core.registry import CPUDispatcher

from imunav import deadreckon, filters, gpsvel, heading, stationary
from imunav._arrays import kernel_array

MODULES = (filters, heading, gpsvel, stationary, deadreckon)


def _signatures() -> set[tuple[str, str]]:
    return {(f"{m.__name__}.{k}", str(s)) for m in MODULES for k, v in vars(m).items()
            if isinstance(v, CPUDispatcher) for s in v.signatures}


def _inputs():
    rng = np.random.default_rng(3)
    n = 2000
    t = 1.7e9 + np.arange(n) / 40.0
    gz = 0.2 * np.sin(np.arange(n) / 90.0) + 0.01 * rng.standard_normal(n)
    yaw_g = np.cumsum(gz) / 40.0
    mag = np.column_stack([np.cos(yaw_g), -np.sin(yaw_g), np.full(n, 0.3)]) * 2e-5
    mag += 2e-7 * rng.standard_normal((n, 3))
    yaw_m = np.arctan2(-mag[:, 1], mag[:, 0])
    w = np.clip(np.abs(np.sin(np.arange(n) / 50.0)), 0.0, 1.0)
    acc = 0.5 * np.sin(np.arange(n) / 120.0) + 0.05 * rng.standard_normal(n)
    tg = t[20::40].copy()
    sg = 8.0 + np.cumsum(acc)[20::40] / 40.0
    return t, gz, yaw_g, mag, yaw_m, w, acc, tg, sg


def _calls(t, gz, yaw_g, mag, yaw_m, w, acc, tg, sg):
    radius = float(np.median(np.hypot(mag[:, 0], mag[:, 1])))
    return [
        filters.lowpass(yaw_m, 40.0, 0.5, zero_phase=True),
        filters.weighted_lowpass(yaw_m, w, 40.0, 0.5, zero_phase=True),
        filters.moving_average(yaw_m, 41),
        filters.unwrap(np.mod(3 * yaw_g, 2 * np.pi)),
        heading.gyro_yaw(t, gz),
        heading.complementary(yaw_m, yaw_g, 40.0, 0.05, zero_phase=True)[0],
        heading.disturbance_weights(t, mag, yaw_m, gz, radius_t=radius),
        heading.interp_angle(t[::3] + 0.01, t, yaw_m),
        heading.gyro_bias_from_stationary(t, np.column_stack([gz, gz, gz])),
        stationary.moving_std(acc, 41),
        np.array([gpsvel.latency_from_speed(t, acc, tg, sg)]),
        deadreckon.dead_reckon(t, np.abs(acc) + 1.0, yaw_g)[0],
    ]


def _read_only(x: np.ndarray) -> np.ndarray:
    y = np.frombuffer(x.tobytes(), x.dtype).reshape(x.shape)
    assert not y.flags.writeable
    return y


def test_read_only_and_strided_inputs_compile_nothing_new_and_give_the_same_numbers():
    args = _inputs()
    ref = _calls(*args)
    before = _signatures()
    for convert in (_read_only, lambda x: np.stack([x, x], axis=-1)[..., 0]):
        out = _calls(*[convert(a) for a in args])
        for a, b in zip(ref, out, strict=True):
            np.testing.assert_array_equal(np.asarray(b, float), np.asarray(a, float))
    assert _signatures() - before == set()


def test_kernel_array_copies_only_when_it_must():
    x = np.arange(6.0)
    assert kernel_array(x) is x
    ro = x.copy()
    ro.flags.writeable = False
    y = kernel_array(ro)
    assert y.flags.writeable and y is not ro and np.array_equal(y, ro)
    s = np.arange(12.0)[::2]
    assert kernel_array(s).flags.c_contiguous and np.array_equal(kernel_array(s), s)
    assert kernel_array(np.arange(4, dtype=np.float32)).dtype == np.float64
