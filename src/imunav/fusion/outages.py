"""The outage test, as the literature runs it: GPS withheld in windows along the drive,
the horizontal error at each window's end.

For each duration ``D`` windows start every ``2 D`` seconds, at ``offsets`` start offsets
(``k D / 2``), once the filter has converged (``converge_s`` after the start) and where the
car is moving (``min_speed_mps``). The filter is not rerun per window: each window starts
from the forward filter's saved state and covariance at the last epoch before it and runs
with the car constraints only (non-holonomic, stops seen by the IMU alone, and the
magnetic heading when the fusion uses it: what the car still knows without GPS)
to the first GPS fix at or after ``D``; next to it, free-inertial navigation (the IMU
alone, biases as estimated at the start) from the same state. The error is the horizontal
distance of the antenna position from the withheld fix (against the truth on simulated
runs, ``truth_pos_n_m``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core import FusionResult
from .ekf import AIDING_CAR, AIDING_NONE, FIX_INVALID, FIX_STALE, filter_run
from .states import X_LEVER, X_POS, X_QUAT, X_VEL
from .strapdown import quat_to_mat

__all__ = ["OutageStats", "OutageResult", "evaluate_outages"]


@dataclass(frozen=True)
class OutageStats:
    """Errors at the end of every window of one duration."""

    duration_s: float
    windows: int
    start_t_s: np.ndarray
    """(W,) window starts, s since the first IMU sample."""
    error_m: np.ndarray
    """(W,) horizontal error at the end, GPS/INS with the car constraints, m."""
    imu_only_error_m: np.ndarray
    """(W,) the same for free-inertial navigation from the same starts, m."""

    def summary(self) -> dict:
        def st(x: np.ndarray) -> dict:
            if x.size == 0:
                return {"median_m": None, "p90_m": None, "max_m": None}
            return {"median_m": float(np.median(x)), "p90_m": float(np.percentile(x, 90)),
                    "max_m": float(np.max(x))}

        return {"duration_s": self.duration_s, "windows": self.windows,
                "fusion": st(self.error_m), "imu_only": st(self.imu_only_error_m)}


@dataclass(frozen=True)
class OutageResult:
    """The outage test of one drive."""

    reference: str
    """'gps' (the withheld fixes) or 'truth' (simulated runs)."""
    stats: tuple[OutageStats, ...]

    def to_json(self) -> dict:
        return {"reference": self.reference, "durations": [s.summary() for s in self.stats]}

    def median_m(self, duration_s: float) -> float:
        for s in self.stats:
            if s.duration_s == duration_s and s.windows:
                return float(np.median(s.error_m))
        return float("nan")


def evaluate_outages(
    res: FusionResult,
    durations_s: tuple[float, ...] = (10.0, 30.0, 60.0),
    *,
    offsets: int = 4,
    converge_s: float = 60.0,
    min_speed_mps: float = 2.0,
    truth_pos_n_m: np.ndarray | None = None,
) -> OutageResult:
    """The outage test (see the module doc). ``truth_pos_n_m`` (N, 3): the true IMU
    position on the fusion's tangent plane at every IMU sample (simulated runs)."""
    pb, fw = res.problem, res.forward
    t = pb.t_s
    ep_t = t[pb.epoch_idx]
    n = pb.layout.n
    usable = (fw.fix_status != FIX_INVALID) & (fw.fix_status != FIX_STALE)
    fix_epoch = np.full(pb.fix_t_s.shape[0], -1, np.int64)
    has = pb.epoch_fix >= 0
    fix_epoch[pb.epoch_fix[has]] = np.flatnonzero(has)
    cand = np.flatnonzero(usable & (fix_epoch >= 0))
    cand_t = pb.fix_t_s[cand]
    speed = np.linalg.norm(fw.ep_x[:, X_VEL:X_VEL + 3], axis=1)
    dummy2 = np.zeros((1, 1))
    dummy3 = np.zeros((1, 1, 1))
    dummy1 = np.zeros(1)
    status = np.zeros(pb.fix_t_s.shape[0], np.int8)
    nis = np.zeros(pb.fix_t_s.shape[0])
    stats = []
    for dur in durations_s:
        starts = []
        for k in range(offsets):
            a0 = t[0] + converge_s + k * dur / 2.0
            starts.extend(np.arange(a0, t[-1] - dur, 2.0 * dur))
        starts = np.sort(np.asarray(starts, float))
        out_s, err, err_free = [], [], []
        for a in starts:
            ea = int(np.searchsorted(ep_t, a, side="right")) - 1
            if ea < 0 or speed[ea] < min_speed_mps:
                continue
            j = int(np.searchsorted(cand_t, ep_t[ea] + dur, side="left"))
            if j >= cand.size or cand_t[j] > ep_t[ea] + dur + 1.5:
                continue
            fx = int(cand[j])
            eb = int(fix_epoch[fx])
            pair = []
            for aiding in (AIDING_CAR, AIDING_NONE):
                x, _ = filter_run(
                    t, pb.gyro_b, pb.acc_b, pb.epoch_idx, pb.epoch_fix, pb.epoch_stop_imu,
                    pb.fix_t_s, pb.fix_pos_n_m, pb.fix_sig_h_m, pb.fix_sig_v_m,
                    pb.fix_vel_ne_mps, pb.fix_ok, pb.earth.array, pb.prm, n,
                    pb.layout.mount, pb.layout.lever, pb.mat_vb0, fw.ep_x[ea], fw.ep_p[ea],
                    ea, eb, aiding, False, dummy2, dummy2, dummy3, dummy2, dummy2, status,
                    nis, pb.epoch_mag_b, dummy1)
                i_b = pb.epoch_idx[eb]
                if truth_pos_n_m is not None:
                    d = x[X_POS:X_POS + 2] - truth_pos_n_m[i_b, :2]
                else:
                    c = quat_to_mat(x[X_QUAT:X_QUAT + 4])
                    ant = (x[X_POS:X_POS + 3] - x[X_VEL:X_VEL + 3] * (t[i_b] - pb.fix_t_s[fx])
                           + c @ x[X_LEVER:X_LEVER + 3])
                    d = ant[:2] - pb.fix_pos_n_m[fx, :2]
                pair.append(float(np.hypot(d[0], d[1])))
            out_s.append(ep_t[ea])
            err.append(pair[0])
            err_free.append(pair[1])
        stats.append(OutageStats(float(dur), len(err), np.asarray(out_s), np.asarray(err),
                                 np.asarray(err_free)))
    return OutageResult("truth" if truth_pos_n_m is not None else "gps", tuple(stats))
