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
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ImunavError
from .ekf import AIDING_CAR, AIDING_NONE, FIX_INVALID, FIX_STALE, filter_run
from .states import X_BA, X_BG, X_LEVER, X_POS, X_QUAT, X_VEL
from .strapdown import _strapdown_kernel, quat_to_mat

if TYPE_CHECKING:  # core runs the windows for the magnetometer's score (no cycle)
    from .core import FilterProblem, ForwardRun, FusionResult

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


def _windows(pb: FilterProblem, fw: ForwardRun, durations_s: tuple[float, ...],
             offsets: int, converge_s: float, min_speed_mps: float
             ) -> list[list[tuple[int, int, int]]]:
    """For each duration, its windows as (start epoch, end epoch, withheld fix), in order
    of their starts (see the module doc), from the forward run ``fw`` of ``pb``."""
    t = pb.t_s
    ep_t = t[pb.epoch_idx]
    usable = (fw.fix_status != FIX_INVALID) & (fw.fix_status != FIX_STALE)
    fix_epoch = np.full(pb.fix_t_s.shape[0], -1, np.int64)
    has = pb.epoch_fix >= 0
    fix_epoch[pb.epoch_fix[has]] = np.flatnonzero(has)
    cand = np.flatnonzero(usable & (fix_epoch >= 0))
    cand_t = pb.fix_t_s[cand]
    speed = np.linalg.norm(fw.ep_x[:, X_VEL:X_VEL + 3], axis=1)
    out = []
    for dur in durations_s:
        starts = []
        for k in range(offsets):
            a0 = t[0] + converge_s + k * dur / 2.0
            starts.extend(np.arange(a0, t[-1] - dur, 2.0 * dur))
        wins = []
        for a in np.sort(np.asarray(starts, float)):
            ea = int(np.searchsorted(ep_t, a, side="right")) - 1
            if ea < 0 or speed[ea] < min_speed_mps:
                continue
            j = int(np.searchsorted(cand_t, ep_t[ea] + dur, side="left"))
            if j >= cand.size or cand_t[j] > ep_t[ea] + dur + 1.5:
                continue
            fx = int(cand[j])
            wins.append((ea, int(fix_epoch[fx]), fx))
        out.append(wins)
    return out


def _outage_states(pb: FilterProblem, fw: ForwardRun, ends_by_start: dict[int, list[int]],
                   free_inertial: bool = True
                   ) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], np.ndarray]]:
    """The state at every (start epoch, end epoch) asked for: with the car constraints and
    (``free_inertial``) free inertial.

    Windows of several durations share their start (every 30 s and 60 s start is a 10 s
    start): from each start the filter runs once, to the earliest end first, and goes on
    from there with the state and covariance it reached (``filter_run`` from epoch ``e0``
    only reads ``x0``, ``p0`` and the inputs after ``e0``: the same numbers as a run from
    the start). Free inertial needs no covariance: one mechanisation
    (``_strapdown_kernel``, the filter's own ``mech_step``) from each start to its last
    end, read at each end's IMU sample."""
    t, n = pb.t_s, pb.layout.n
    gyro, acc = pb.gyro_b, pb.acc_b
    dummy2 = np.zeros((1, 1))
    dummy3 = np.zeros((1, 1, 1))
    dummy1 = np.zeros(1)
    status = np.zeros(pb.fix_t_s.shape[0], np.int8)
    nis = np.zeros(pb.fix_t_s.shape[0])
    car: dict[tuple[int, int], np.ndarray] = {}
    free: dict[tuple[int, int], np.ndarray] = {}
    for ea, ends in ends_by_start.items():
        x, p_mat, e_from = fw.ep_x[ea], fw.ep_p[ea], ea
        for eb in ends:
            x, p_mat = filter_run(
                t, gyro, acc, pb.epoch_idx, pb.epoch_fix, pb.epoch_stop_imu, pb.fix_t_s,
                pb.fix_pos_n_m, pb.fix_sig_h_m, pb.fix_sig_v_m, pb.fix_vel_ne_mps, pb.fix_ok,
                pb.earth.array, pb.prm, n, pb.layout.mount, pb.layout.lever, pb.mat_vb0, x,
                p_mat, e_from, eb, AIDING_CAR, False, dummy2, dummy2, dummy3, dummy2,
                dummy2, status, nis, pb.epoch_mag_b, dummy1)
            car[(ea, eb)] = x
            e_from = eb
        if not free_inertial:
            continue
        x0 = fw.ep_x[ea]
        if pb.layout.scale >= 0:
            # scale-factor states: the mechanisation of ``_strapdown_kernel`` has biases
            # only, so free inertial runs the filter's own (unaided) mechanisation
            x, p_mat, e_from = x0, fw.ep_p[ea], ea
            for eb in ends:
                x, p_mat = filter_run(
                    t, gyro, acc, pb.epoch_idx, pb.epoch_fix, pb.epoch_stop_imu, pb.fix_t_s,
                    pb.fix_pos_n_m, pb.fix_sig_h_m, pb.fix_sig_v_m, pb.fix_vel_ne_mps,
                    pb.fix_ok, pb.earth.array, pb.prm, n, pb.layout.mount, pb.layout.lever,
                    pb.mat_vb0, x, p_mat, e_from, eb, AIDING_NONE, False, dummy2, dummy2,
                    dummy3, dummy2, dummy2, status, nis, pb.epoch_mag_b, dummy1)
                free[(ea, eb)] = x
                e_from = eb
            continue
        i0, i1 = int(pb.epoch_idx[ea]), int(pb.epoch_idx[ends[-1]]) + 1
        m = i1 - i0
        pos, vel, q = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 4))
        _strapdown_kernel(t, gyro, acc, x0[X_POS:X_POS + 3].copy(), x0[X_VEL:X_VEL + 3].copy(),
                          x0[X_QUAT:X_QUAT + 4].copy(), x0[X_BG:X_BG + 3].copy(),
                          x0[X_BA:X_BA + 3].copy(), pb.earth.array, i0, i1, pos, vel, q)
        for eb in ends:
            r = int(pb.epoch_idx[eb]) - i0
            xf = x0.copy()
            xf[X_POS:X_POS + 3], xf[X_VEL:X_VEL + 3], xf[X_QUAT:X_QUAT + 4] = pos[r], vel[r], q[r]
            free[(ea, eb)] = xf
    return car, free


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
    if pb is None or fw is None:
        raise ImunavError("the outage test needs the filter's inputs and epochs: run it on "
                          "the result of fuse(), not on FusionResult.slim()")
    ep_t = pb.t_s[pb.epoch_idx]
    windows = _windows(pb, fw, durations_s, offsets, converge_s, min_speed_mps)
    car, free = _outage_states(pb, fw, _ends_by_start(windows))
    stats = []
    for dur, wins in zip(durations_s, windows, strict=True):
        stats.append(OutageStats(
            float(dur), len(wins), np.asarray([ep_t[ea] for ea, _, _ in wins], float),
            _window_errors_m(pb, car, wins, truth_pos_n_m),
            _window_errors_m(pb, free, wins, truth_pos_n_m)))
    return OutageResult("truth" if truth_pos_n_m is not None else "gps", tuple(stats))


def _ends_by_start(windows: list[list[tuple[int, int, int]]]) -> dict[int, list[int]]:
    """{start epoch: its windows' end epochs, sorted}, starts in order."""
    ends: dict[int, set[int]] = {}
    for wins in windows:
        for ea, eb, _ in wins:
            ends.setdefault(ea, set()).add(eb)
    return {ea: sorted(e) for ea, e in sorted(ends.items())}


def _window_errors_m(pb: FilterProblem, states: dict[tuple[int, int], np.ndarray],
                     wins: list[tuple[int, int, int]],
                     truth_pos_n_m: np.ndarray | None = None) -> np.ndarray:
    """(W,) horizontal error at each window's end, m (all windows at once): the predicted
    antenna position against the window's GPS fix, or the IMU position against the truth."""
    if not wins:
        return np.zeros(0)
    t = pb.t_s
    ea, eb, fx = (np.asarray(v, np.int64) for v in zip(*wins, strict=True))
    x = np.stack([states[(a, b)] for a, b, _ in wins])
    i_b = pb.epoch_idx[eb]
    if truth_pos_n_m is not None:
        d = x[:, X_POS:X_POS + 2] - truth_pos_n_m[i_b, :2]
    else:
        c = quat_to_mat(x[:, X_QUAT:X_QUAT + 4])
        ant = (x[:, X_POS:X_POS + 3]
               - x[:, X_VEL:X_VEL + 3] * (t[i_b] - pb.fix_t_s[fx])[:, None]
               + np.einsum("wij,wj->wi", c, x[:, X_LEVER:X_LEVER + 3]))
        d = ant[:, :2] - pb.fix_pos_n_m[fx, :2]
    return np.hypot(d[:, 0], d[:, 1])


def outage_windows(pb: FilterProblem, fw: ForwardRun, durations_s: tuple[float, ...], *,
                   offsets: int = 4, converge_s: float = 60.0, min_speed_mps: float = 2.0
                   ) -> list[list[tuple[int, int, int]]]:
    """The outage test's windows (start epoch, end epoch, GPS fix at the end) of each of
    ``durations_s`` from a forward run, as :func:`evaluate_outages` places them (the
    magnetometer's benefit score compares two runs on the same windows)."""
    return _windows(pb, fw, durations_s, offsets, converge_s, min_speed_mps)


def window_errors_m(pb: FilterProblem, fw: ForwardRun, wins: list[tuple[int, int, int]]
                    ) -> np.ndarray:
    """(W,) the GPS/INS error (car constraints, no GPS) at the end of each window of
    ``wins`` against its GPS fix, m, from the forward run ``fw`` of ``pb``."""
    car, _ = _outage_states(pb, fw, _ends_by_start([wins]), free_inertial=False)
    return _window_errors_m(pb, car, wins)
