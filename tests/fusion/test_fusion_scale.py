"""The scale-factor states (``--scale-factors``) on a simulated drive with known 1 %
scale-factor errors: the observable factors (gyro z from the turns, accelerometer x from
speeding up and braking) are estimated within their 1-sigma band, the six together pass a
NEES test, and the heading improves over the filter without them; off, nothing changes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from imunav.fusion import FusionSettings, fuse
from imunav.fusion.states import X_SA, X_SG
from imunav.fusion.summary import fusion_summary, states_table
from imunav.sim import SimParams, simulate
from imunav.units import wrap_rad

LEVER_V = (-0.9, 0.0, -1.4)
CHI2_6_999 = 22.46  # chi-square, 6 degrees of freedom, p = 0.999


@pytest.fixture(scope="module")
def scaled():
    params = replace(SimParams(), gyro_scale_sigma=0.01, acc_scale_sigma=0.01)
    run = simulate("driving", seed=1, params=params)
    off = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V))
    on = fuse(run.recording, FusionSettings(lever_arm_v_m=LEVER_V,
                                            estimate_scale_factors=True))
    return run, off, on


def _heading_rms_deg(res, run):
    tr = run.truth
    dy = wrap_rad(res.car_ypr_rad[:, 0] - tr.vehicle_yaw_rad)
    return float(np.degrees(np.sqrt(np.mean(dy[tr.speed_mps > 1.0] ** 2))))


def test_scale_factors_estimated_within_their_sigma(scaled):
    run, _, res = scaled
    tr = run.truth
    i = res.layout.scale
    assert i >= 0 and res.layout.n == 19 + 6
    est = res.states[0, X_SG:X_SG + 6]  # smoothed: the same constant at every epoch
    sig = res.states_sigma[0, i:i + 6]
    truth = np.concatenate([tr.gyro_scale_b, tr.acc_scale_b])
    assert abs(truth[2]) > 0.005  # a large gyro z error to find
    z = (est - truth) / sig
    for k in (2, 3):  # gyro z, accelerometer x: observable on a drive
        assert abs(z[k]) < 3.0, (k, est[k], truth[k], sig[k])
    assert sig[2] < 0.5 * res.settings.init_sigma["gyro_scale"]  # learnt, not the prior
    assert float(np.sum(z ** 2)) < CHI2_6_999, z


def test_scale_factors_help_the_heading(scaled):
    run, off, on = scaled
    assert _heading_rms_deg(on, run) < 0.7 * _heading_rms_deg(off, run)


def test_scale_factors_reported(scaled):
    run, off, on = scaled
    s = fusion_summary(on, run.recording.require_gps())
    assert len(s["gyro_scale_ppm"]) == 3 and len(s["acc_scale_sigma_ppm"]) == 3
    assert s["gyro_scale_ppm"][2] == pytest.approx(on.states[0, X_SG + 2] * 1e6)
    cols, table = states_table(on)
    assert "gyro_scale_z" in cols and "acc_scale_x_sigma" in cols
    assert table[0, cols.index("acc_scale_x")] == pytest.approx(on.states[0, X_SA])
    assert "gyro_scale_ppm" not in fusion_summary(off, run.recording.require_gps())
    assert "gyro_scale_z" not in states_table(off)[0]
