"""The outage test against its first implementation: one filter run per window and
aiding, each from the window's start (kept here as the oracle of the shared runs of
:func:`imunav.fusion.evaluate_outages`)."""

from __future__ import annotations

import numpy as np
import pytest

from imunav.fusion import FusionSettings, evaluate_outages, fuse
from imunav.fusion.ekf import AIDING_CAR, AIDING_NONE, FIX_INVALID, FIX_STALE, filter_run
from imunav.fusion.states import X_LEVER, X_POS, X_QUAT, X_VEL
from imunav.fusion.strapdown import quat_to_mat
from imunav.sim import simulate


def _per_window(res, durations_s, offsets=4, converge_s=60.0, min_speed_mps=2.0):
    """(durations) x (starts, car errors, free-inertial errors): every window and aiding
    run on its own from the forward filter's saved state (no sharing)."""
    pb, fw = res.problem, res.forward
    t = pb.t_s
    ep_t = t[pb.epoch_idx]
    usable = (fw.fix_status != FIX_INVALID) & (fw.fix_status != FIX_STALE)
    fix_epoch = np.full(pb.fix_t_s.shape[0], -1, np.int64)
    has = pb.epoch_fix >= 0
    fix_epoch[pb.epoch_fix[has]] = np.flatnonzero(has)
    cand = np.flatnonzero(usable & (fix_epoch >= 0))
    cand_t = pb.fix_t_s[cand]
    speed = np.linalg.norm(fw.ep_x[:, X_VEL:X_VEL + 3], axis=1)
    d2, d3 = np.zeros((1, 1)), np.zeros((1, 1, 1))
    status = np.zeros(pb.fix_t_s.shape[0], np.int8)
    nis = np.zeros(pb.fix_t_s.shape[0])
    out = []
    for dur in durations_s:
        starts = []
        for k in range(offsets):
            starts.extend(np.arange(t[0] + converge_s + k * dur / 2.0, t[-1] - dur, 2.0 * dur))
        rows = []
        for a in np.sort(np.asarray(starts, float)):
            ea = int(np.searchsorted(ep_t, a, side="right")) - 1
            if ea < 0 or speed[ea] < min_speed_mps:
                continue
            j = int(np.searchsorted(cand_t, ep_t[ea] + dur, side="left"))
            if j >= cand.size or cand_t[j] > ep_t[ea] + dur + 1.5:
                continue
            fx = int(cand[j])
            eb = int(fix_epoch[fx])
            errs = []
            for aiding in (AIDING_CAR, AIDING_NONE):
                x, _ = filter_run(
                    t, pb.gyro_b, pb.acc_b, pb.epoch_idx, pb.epoch_fix, pb.epoch_stop_imu,
                    pb.fix_t_s, pb.fix_pos_n_m, pb.fix_sig_h_m, pb.fix_sig_v_m,
                    pb.fix_vel_ne_mps, pb.fix_ok, pb.earth.array, pb.prm, pb.layout.n,
                    pb.layout.mount, pb.layout.lever, pb.mat_vb0, fw.ep_x[ea], fw.ep_p[ea],
                    ea, eb, aiding, False, d2, d2, d3, d2, d2, status, nis)
                i_b = pb.epoch_idx[eb]
                c = quat_to_mat(x[X_QUAT:X_QUAT + 4])
                ant = (x[X_POS:X_POS + 3] - x[X_VEL:X_VEL + 3] * (t[i_b] - pb.fix_t_s[fx])
                       + c @ x[X_LEVER:X_LEVER + 3])
                d = ant[:2] - pb.fix_pos_n_m[fx, :2]
                errs.append(float(np.hypot(d[0], d[1])))
            rows.append((ep_t[ea], *errs))
        out.append(np.asarray(rows).reshape(-1, 3))
    return out


@pytest.fixture(scope="module")
def fused():
    return fuse(simulate("driving", seed=4).recording, FusionSettings())


def test_shared_runs_give_the_per_window_numbers(fused):
    durations = (10.0, 30.0, 60.0)
    got = evaluate_outages(fused, durations)
    ref = _per_window(fused, durations)
    assert got.reference == "gps"
    for s, r in zip(got.stats, ref, strict=True):
        assert s.windows == r.shape[0] > 0
        np.testing.assert_array_equal(s.start_t_s, r[:, 0])
        # the aided runs are the same compiled steps in the same order (the errors of
        # all windows at once: the antenna's lever-arm product in another order)
        np.testing.assert_allclose(s.error_m, r[:, 1], rtol=1e-12, atol=1e-12)
        # free inertial: the same mechanisation without the filter's per-epoch
        # renormalisation of an unchanged quaternion (a last-bit difference)
        np.testing.assert_allclose(s.imu_only_error_m, r[:, 2], rtol=1e-9, atol=1e-9)
    # and a single duration alone gives the same windows as inside the three
    alone = evaluate_outages(fused, (30.0,))
    np.testing.assert_array_equal(alone.stats[0].error_m, got.stats[1].error_m)
