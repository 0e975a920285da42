"""The error-state Kalman filter engine (compiled): mechanisation at the IMU rate,
covariance and measurements at the filter epochs.

Standard practice for low-cost GPS/INS (e.g. Groves, *Principles of GNSS, Inertial and
Multisensor Integrated Navigation*, 2nd ed., sec. 14.2.4): the nominal state is propagated
at every IMU sample (:func:`imunav.fusion.strapdown.mech_step`), while the error-state
covariance is propagated only from one filter epoch to the next with the transition
matrix of the accumulated system matrix ``M = int F dt`` over the interval,
``Phi = I + M`` with the blocks that carry the attitude, the gyro bias and the
accelerometer bias into velocity and position from time-ordered sums over the samples. An epoch is placed at every GPS fix and between fixes every
``epoch_s`` (0.5 s by default); the non-holonomic and stop updates run at every epoch.
That makes the cost of a drive ``O(N * 30 + E * n^3)`` instead of ``O(N * n^3)``: a
per-sample 19-state covariance propagation would cost ~14,000 multiply-adds per IMU
sample.

The error-state dynamics (``phi`` the NED attitude error, see :mod:`.states`):

    dp' = dv
    dv' = -[f_n x] phi - (2 w_ie + w_en) x dv - C_nb d_ba + w_a
    phi' = -(w_ie + w_en) x phi - C_nb d_bg + w_g
    d_bg' = w_bg,  d_ba' = w_ba  (random walks)
    d_gb' = -d_gb / tau_gps + w_gb  (first-order Gauss-Markov GPS error)

Measurements are applied as sequential scalar updates (their noises are independent),
GPS position and velocity gated by their normalised innovation squared, then the error
state is injected into the nominal state and reset to zero. What the smoother needs is
stored per epoch: the nominal state, the covariance, the pieces of ``M`` and the applied
correction.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import B1, B1_1D, F8, F8_1D, F8_2D, I1_1D, I8, I8_1D, kernel
from ._compiled import F8_3D, OPTIONS, helper
from .measurements import (
    gps_position,
    gps_velocity,
    magnetic_heading,
    nonholonomic,
    scalar_update,
    zero_rotation,
    zero_velocity,
)
from .states import (
    E_ATT,
    E_BA,
    E_BG,
    E_GB,
    E_POS,
    E_VEL,
    NX,
    X_BA,
    X_BG,
    X_GB,
    X_LEVER,
    X_MOUNT,
    X_POS,
    X_QUAT,
    X_SA,
    X_SG,
    X_VEL,
)
from .strapdown import _rotvec_q, end_rates, gauss_rates, mech_step, q_correct, q_to_dcm

__all__ = [
    "PRM", "N_PRM", "N_PIECES", "AIDING_NONE", "AIDING_CAR", "AIDING_ALL",
    "FIX_UNUSED", "FIX_USED", "FIX_REJECTED", "FIX_WITHHELD", "FIX_STALE", "FIX_INVALID",
    "build_epochs", "filter_run", "build_transition", "propagate", "mount_matrix",
    "N_PIECES_SCALE",
]

PRM = {name: i for i, name in enumerate((
    "q_acc", "q_gyro", "q_bg", "q_ba", "gb_sigma", "gb_tau", "nhc_lat", "nhc_lat_per_rate",
    "nhc_vert", "zupt_sig", "zaru_sig", "gate_pos", "gate_vel", "vel_min_speed",
    "gps_vel_sig", "max_reject_run", "q_mount", "q_lever", "use_nhc", "use_zupt",
    "use_gps_vel", "nhc_min_speed", "zupt_max_speed", "nhc_lever_x",
    "use_mag", "mag_sig", "gate_mag", "mag_decl", "mag_vert", "q_sg", "q_sa", "i_scale",
))}
"""Index of each filter parameter in the ``prm`` array the kernels take."""
N_PRM = len(PRM)
N_PIECES = 61
"""Per epoch: T, sum C_nb dt (9), sum [f_n x] dt (9), w_in (3), 2 w_ie + w_en (3), and
the time-ordered double and triple sums K1 = sum [f x] (sum C dt) dt, K2 = sum K1 dt,
K3 = sum (sum [f x] dt) dt, K4 = sum (sum C dt) dt (9 each): in a turn ``C_nb`` and ``f_n``
rotate within the epoch, and the products of the plain sums would miss that."""
N_PIECES_SCALE = N_PIECES + 45
"""With the scale-factor states, also Gw = sum C diag(w_b) dt, Gf = sum C diag(f_b) dt and
their time-ordered sums Kw = sum [f x] Gw dt, K2w = sum Kw dt, Kf = sum Gf dt (9 each): a
scale-factor error is a bias error of ``diag(w_b) d_sg`` (``diag(f_b) d_sa``)."""

AIDING_NONE, AIDING_CAR, AIDING_ALL = 0, 1, 2
"""Free inertial; car constraints only (NHC, stops: a GPS outage); everything."""
FIX_UNUSED, FIX_USED, FIX_REJECTED, FIX_WITHHELD, FIX_STALE, FIX_INVALID = 0, 1, 2, 3, 4, 5
"""What happened to each GPS fix."""

_Q_ACC, _Q_GYRO, _Q_BG, _Q_BA = 0, 1, 2, 3
_GB_SIGMA, _GB_TAU, _NHC_LAT, _NHC_LAT_RATE, _NHC_VERT = 4, 5, 6, 7, 8
_ZUPT, _ZARU, _GATE_POS, _GATE_VEL, _VEL_MIN = 9, 10, 11, 12, 13
_GPS_VEL_SIG, _MAX_REJECT, _Q_MOUNT, _Q_LEVER = 14, 15, 16, 17
_USE_NHC, _USE_ZUPT, _USE_GPS_VEL, _NHC_MIN_SPEED, _ZUPT_MAX_SPEED = 18, 19, 20, 21, 22
_NHC_LEVER_X = 23
_USE_MAG, _MAG_SIG, _GATE_MAG, _MAG_DECL, _MAG_VERT = 24, 25, 26, 27, 28
_Q_SG, _Q_SA, _I_SCALE = 29, 30, 31


def build_epochs(t_s: np.ndarray, fix_valid_s: np.ndarray, epoch_s: float, i_start: int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(epoch sample indices (E,), GPS fix per epoch (E,) or -1): an epoch at the first
    IMU sample at or after each fix's time of validity, and between them one every
    ``epoch_s`` seconds. Sorted, unique, the first is ``i_start``."""
    t = np.asarray(t_s, float)
    n = t.shape[0]
    tv = np.asarray(fix_valid_s, float)
    fi = np.searchsorted(t, tv, side="left")
    ok = (fi < n) & (fi > i_start) & np.isfinite(tv)
    grid_t = np.arange(t[i_start], t[-1] + 1e-9, epoch_s)
    gi = np.searchsorted(t, grid_t, side="left")
    gi = gi[(gi < n) & (gi >= i_start)]
    # drop grid epochs within epoch_s / 2 of a fix epoch (the fix epoch serves)
    fix_idx = fi[ok]
    if fix_idx.size and gi.size:
        near = np.searchsorted(fix_idx, gi)
        lo = np.abs(t[gi] - t[fix_idx[np.clip(near - 1, 0, fix_idx.size - 1)]])
        hi = np.abs(t[gi] - t[fix_idx[np.clip(near, 0, fix_idx.size - 1)]])
        gi = gi[np.minimum(lo, hi) >= 0.5 * epoch_s]
    idx = np.unique(np.concatenate([[i_start], gi, fix_idx, [n - 1]]).astype(np.int64))
    fix_of = np.full(idx.shape[0], -1, np.int64)
    # the last fix that maps to an epoch wins (two fixes in one IMU period: rare)
    pos = np.searchsorted(idx, fix_idx)
    fix_of[pos] = np.flatnonzero(ok)
    return idx, fix_of


@kernel(F8_2D, F8, F8, **OPTIONS)
def mount_matrix(c_vb0, dm0, dm1):  # pragma: no cover - compiled
    """``C_vb = exp(-[dm x]) C_vb0`` with ``dm = (0, dm0, dm1)`` (pitch, yaw)."""
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = _rotvec_q(0.0, -dm0, -dm1)
    r = np.empty((3, 3))
    q_to_dcm(q, r)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = r[i, 0] * c_vb0[0, j] + r[i, 1] * c_vb0[1, j] + r[i, 2] * c_vb0[2, j]
    return out


@helper
def _copy_2d(src, dst):  # pragma: no cover - compiled
    """``dst[:, :] = src`` as a loop: numba's slice assignment compiles its shape-mismatch
    error path (string formatting), about 5 CPU s per call site."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


_PHI_BLOCKS = np.array([
    # row, column (relative to the first scale-factor state from _N_CORE_BLOCKS on),
    # first piece, sign
    (E_VEL, E_ATT, 10, -1), (E_VEL, E_BA, 1, -1), (E_ATT, E_BG, 1, -1),
    (E_VEL, E_BG, 25, 1), (E_POS, E_BG, 34, 1), (E_POS, E_ATT, 43, -1),
    (E_POS, E_BA, 52, -1),
    # a scale-factor error acts as the bias error diag(w_b) d_sg (diag(f_b) d_sa)
    (E_ATT, 0, N_PIECES, -1), (E_VEL, 0, N_PIECES + 18, 1), (E_POS, 0, N_PIECES + 27, 1),
    (E_VEL, 3, N_PIECES + 9, -1), (E_POS, 3, N_PIECES + 36, -1),
], np.int64)
"""The 3x3 blocks of ``Phi`` that are a piece of ``int F dt`` (:data:`N_PIECES`) or its
negative; the last five only with the scale-factor states."""
_N_CORE_BLOCKS = 7


@helper(F8_1D, F8_1D, I8, I8, I8, F8_2D, F8_2D)
def build_transition(pieces, prm, n, i_mount, i_lever, phi, qd):  # pragma: no cover
    """Fill ``phi`` (n, n) and ``qd`` (n, n) for one epoch interval from its ``pieces``.

    First order in the epoch from the plain sums, and the blocks that carry attitude and
    biases into velocity and position from the time-ordered sums (the products of two
    small first-order terms, e.g. Coriolis times the epoch, are left out: < 1e-4)."""
    tt = pieces[0]
    for i in range(n):
        for j in range(n):
            phi[i, j] = 0.0
            qd[i, j] = 0.0
        phi[i, i] = 1.0
    for i in range(3):
        phi[E_POS + i, E_VEL + i] = tt
    # - [w x] T blocks: [a x][i, j] = -a_k for (i, j, k) a cyclic order, +a_k otherwise
    for i in range(3):
        for j in range(3):
            if i != j:
                k = 3 - i - j
                sgn = tt if (j - i) % 3 == 1 else -tt
                phi[E_VEL + i, E_VEL + j] += sgn * pieces[22 + k]
                phi[E_ATT + i, E_ATT + j] += sgn * pieces[19 + k]
    # the 3x3 blocks that are (minus) a piece: one loop over a table (_PHI_BLOCKS) rather
    # than a statement each, as numba compiles every statement on its own
    i_scale = int(prm[_I_SCALE])
    nb = _PHI_BLOCKS.shape[0] if i_scale >= 0 else _N_CORE_BLOCKS
    for b in range(nb):
        r0 = _PHI_BLOCKS[b, 0]
        c0 = _PHI_BLOCKS[b, 1] + (i_scale if b >= _N_CORE_BLOCKS else 0)
        p0 = _PHI_BLOCKS[b, 2]
        neg = _PHI_BLOCKS[b, 3] < 0
        for i in range(3):
            for j in range(3):
                v = pieces[p0 + 3 * i + j]
                phi[r0 + i, c0 + j] = -v if neg else v
    tau = prm[_GB_TAU]
    for i in range(2):
        phi[E_GB + i, E_GB + i] = math.exp(-tt / tau)
    qa = prm[_Q_ACC]
    for i in range(3):
        qd[E_VEL + i, E_VEL + i] = qa * tt
        qd[E_POS + i, E_POS + i] = qa * tt * tt * tt / 3.0
        qd[E_POS + i, E_VEL + i] = qa * tt * tt / 2.0
        qd[E_VEL + i, E_POS + i] = qa * tt * tt / 2.0
        qd[E_ATT + i, E_ATT + i] = prm[_Q_GYRO] * tt
        qd[E_BG + i, E_BG + i] = prm[_Q_BG] * tt
        qd[E_BA + i, E_BA + i] = prm[_Q_BA] * tt
    s = prm[_GB_SIGMA]
    for i in range(2):
        qd[E_GB + i, E_GB + i] = s * s * (1.0 - math.exp(-2.0 * tt / tau))
    if i_mount >= 0:
        for i in range(2):
            qd[i_mount + i, i_mount + i] = prm[_Q_MOUNT] * tt
    if i_lever >= 0:
        for i in range(3):
            qd[i_lever + i, i_lever + i] = prm[_Q_LEVER] * tt
    if i_scale >= 0:
        for i in range(3):
            qd[i_scale + i, i_scale + i] = prm[_Q_SG] * tt
            qd[i_scale + 3 + i, i_scale + 3 + i] = prm[_Q_SA] * tt


@helper(F8_1D, F8_2D, F8_2D, F8_1D, F8)
def _accumulate(pieces, fcross, c1, f1, dt):  # pragma: no cover - compiled
    """Add one IMU step to the pieces of ``int F dt`` (:data:`N_PIECES`), with the
    end-of-step attitude ``c1`` = ``C_nb(k+1)`` and bias-corrected force ``f1`` (body);
    ``fcross`` (3, 3) scratch for ``[f_n x]``."""
    pieces[0] += dt
    fn0 = c1[0, 0] * f1[0] + c1[0, 1] * f1[1] + c1[0, 2] * f1[2]
    fn1 = c1[1, 0] * f1[0] + c1[1, 1] * f1[1] + c1[1, 2] * f1[2]
    fn2 = c1[2, 0] * f1[0] + c1[2, 1] * f1[1] + c1[2, 2] * f1[2]
    fcross[0, 1] = -fn2
    fcross[0, 2] = fn1
    fcross[1, 0] = fn2
    fcross[1, 2] = -fn0
    fcross[2, 0] = -fn1
    fcross[2, 1] = fn0
    for a in range(3):
        for b in range(3):
            pieces[1 + 3 * a + b] += c1[a, b] * dt
    pieces[10 + 1] += -fn2 * dt
    pieces[10 + 2] += fn1 * dt
    pieces[10 + 3] += fn2 * dt
    pieces[10 + 5] += -fn0 * dt
    pieces[10 + 6] += -fn1 * dt
    pieces[10 + 7] += fn0 * dt
    # K1 += [f x] (sum C dt) dt, then K2 += K1 dt, K3 += (sum [f x] dt) dt,
    # K4 += (sum C dt) dt
    # (midpoint rule: each running sum less half of this step's increment)
    hdt = 0.5 * dt
    for a in range(3):
        for b in range(3):
            k1 = (fcross[a, 0] * (pieces[1 + b] - c1[0, b] * hdt)
                  + fcross[a, 1] * (pieces[4 + b] - c1[1, b] * hdt)
                  + fcross[a, 2] * (pieces[7 + b] - c1[2, b] * hdt)) * dt
            pieces[25 + 3 * a + b] += k1
            pieces[34 + 3 * a + b] += (pieces[25 + 3 * a + b] - 0.5 * k1) * dt
            pieces[43 + 3 * a + b] += (pieces[10 + 3 * a + b]
                                       - fcross[a, b] * hdt) * dt
            pieces[52 + 3 * a + b] += (pieces[1 + 3 * a + b] - c1[a, b] * hdt) * dt


@helper(F8_2D, F8_2D, F8_2D, F8_2D, F8_2D)
def propagate(p_mat, phi, qd, tmp, out):  # pragma: no cover - compiled
    """``out = Phi P Phi^T + Qd`` skipping the zeros of ``Phi`` (about a quarter of it is
    non-zero); ``tmp`` (n, n) scratch; symmetric by construction. ``out`` may be
    ``p_mat``."""
    n = p_mat.shape[0]
    for i in range(n):
        for j in range(n):
            tmp[i, j] = 0.0
        for k in range(n):
            a = phi[i, k]
            if a != 0.0:
                for j in range(n):
                    tmp[i, j] += a * p_mat[k, j]
    for i in range(n):
        for j in range(i, n):
            acc = qd[i, j]
            for k in range(n):
                b = phi[j, k]
                if b != 0.0:
                    acc += tmp[i, k] * b
            out[i, j] = acc
            out[j, i] = acc


@helper(F8_1D, F8_1D, I8, I8, I8)
def _inject(x, dx, i_mount, i_lever, i_scale):  # pragma: no cover - compiled
    for i in range(3):
        x[X_POS + i] += dx[E_POS + i]
        x[X_VEL + i] += dx[E_VEL + i]
        x[X_BG + i] += dx[E_BG + i]
        x[X_BA + i] += dx[E_BA + i]
    for i in range(2):
        x[X_GB + i] += dx[E_GB + i]
    q_correct(x, X_QUAT, dx[E_ATT], dx[E_ATT + 1], dx[E_ATT + 2], x, X_QUAT)
    if i_mount >= 0:
        x[X_MOUNT] += dx[i_mount]
        x[X_MOUNT + 1] += dx[i_mount + 1]
    if i_lever >= 0:
        for i in range(3):
            x[X_LEVER + i] += dx[i_lever + i]
    if i_scale >= 0:
        for i in range(3):
            x[X_SG + i] += dx[i_scale + i]
            x[X_SA + i] += dx[i_scale + 3 + i]


@helper(F8_1D, F8_2D, F8_1D, F8_1D, F8_2D, F8)
def _scale_pieces(pieces, c1, w1, f1, fcross, dt):  # pragma: no cover - compiled
    """Accumulate the scale-factor pieces of one IMU step (see N_PIECES_SCALE), with the
    end-of-step attitude, rate and force (midpoint rule for the time-ordered sums)."""
    b = N_PIECES
    hdt = 0.5 * dt
    for a in range(3):
        for j in range(3):
            pieces[b + 3 * a + j] += c1[a, j] * w1[j] * dt
            pieces[b + 9 + 3 * a + j] += c1[a, j] * f1[j] * dt
    for a in range(3):
        for j in range(3):
            kw = (fcross[a, 0] * (pieces[b + j] - c1[0, j] * w1[j] * hdt)
                  + fcross[a, 1] * (pieces[b + 3 + j] - c1[1, j] * w1[j] * hdt)
                  + fcross[a, 2] * (pieces[b + 6 + j] - c1[2, j] * w1[j] * hdt)) * dt
            pieces[b + 18 + 3 * a + j] += kw
            pieces[b + 27 + 3 * a + j] += (pieces[b + 18 + 3 * a + j] - 0.5 * kw) * dt
            pieces[b + 36 + 3 * a + j] += (pieces[b + 9 + 3 * a + j]
                                           - c1[a, j] * f1[j] * hdt) * dt


@helper(F8_2D, F8_1D, F8_2D, F8_1D, F8_1D, I8, F8_1D)
def _apply_rows(p_mat, dx, h, z, r, rows, ph):  # pragma: no cover - compiled
    for k in range(rows):
        scalar_update(p_mat, dx, h[k], z[k], r[k], ph)


@helper(F8_2D, F8_2D, F8_1D, F8_1D, I8, F8_1D)
def _nis(p_mat, h, z, r, rows, ph):  # pragma: no cover - compiled
    """Normalised innovation squared of ``rows`` rows together (at most 2, zero dx)."""
    n = p_mat.shape[0]
    s = np.zeros((2, 2))
    for a in range(rows):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += p_mat[i, j] * h[a, j]
            ph[i] = acc
        for b in range(rows):
            acc = 0.0
            for i in range(n):
                acc += h[b, i] * ph[i]
            s[a, b] = acc
        s[a, a] += r[a]
    if rows == 1:
        return z[0] * z[0] / s[0, 0]
    det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
    if det <= 0.0:
        return 0.0
    return (s[1, 1] * z[0] * z[0] - 2.0 * s[0, 1] * z[0] * z[1] + s[0, 0] * z[1] * z[1]) / det


@kernel(F8_1D, F8_2D, F8_2D, I8_1D, I8_1D, B1_1D, F8_1D, F8_2D, F8_1D, F8_1D, F8_2D, B1_1D,
        F8_1D, F8_1D, I8, I8, I8, F8_2D, F8_1D, F8_2D, I8, I8, I8, B1, F8_2D, F8_2D, F8_3D,
        F8_2D, F8_2D, I1_1D, F8_1D, F8_2D, F8_1D, **OPTIONS)
def filter_run(t, gyro, acc, ep_idx, ep_fix, ep_stop, fix_tv, fix_pos, fix_sig_h, fix_sig_v,
               fix_vel, fix_ok, earth, prm, n, i_mount, i_lever, c_vb0, x0, p0, e0, e1,
               aiding, store, nav_out, ep_x, ep_p, ep_m, ep_u, fix_status,
               fix_nis, ep_mag, mag_nis):  # pragma: no cover - compiled
    """Run the filter from epoch ``e0`` (state ``x0``, covariance ``p0`` there, after its
    update) to epoch ``e1``. ``aiding``: AIDING_NONE (free inertial), AIDING_CAR (NHC,
    stops and the magnetometer only) or AIDING_ALL. ``ep_mag`` (E, 3): the calibrated
    field at each epoch, body, tesla (NaN: none or disturbed), used when
    ``prm[use_mag]``. With ``store`` the IMU-rate nominal ``nav_out`` (N, 10: pos, vel,
    quat), the per-epoch arrays and the magnetometer's normalised innovation squared
    ``mag_nis`` (E,: NaN not tested, negative: rejected by the gate) are written; the
    covariances only when ``ep_p`` has a row per epoch (a (1, n, n) ``ep_p``: not kept,
    as the mounting's first pass needs none). Returns (x, P) at ``e1``."""
    x = x0.copy()
    p_mat = p0.copy()
    c0 = np.empty((3, 3))
    c1 = np.empty((3, 3))
    w0 = np.empty(3)
    w1 = np.empty(3)
    f0 = np.empty(3)
    f1 = np.empty(3)
    wg = np.empty(6)
    df = np.empty(6)
    i_scale = int(prm[_I_SCALE])
    n_pieces = N_PIECES_SCALE if i_scale >= 0 else N_PIECES
    pieces = np.zeros(N_PIECES_SCALE)
    isg = np.ones(3)  # 1 / (1 + s): exactly 1 without the scale-factor states
    isa = np.ones(3)
    fcross = np.zeros((3, 3))
    phi = np.empty((n, n))
    qd = np.empty((n, n))
    tmp = np.empty((n, n))
    h = np.zeros((3, n))
    z = np.zeros(3)
    r = np.zeros(3)
    ph = np.empty(n)
    dx = np.zeros(n)
    gsum = np.zeros(3)
    c_vb = mount_matrix(c_vb0, x[X_MOUNT], x[X_MOUNT + 1])
    w_ie = earth[1:4].copy()
    reject_run = 0
    # row counts as plain int64, not literals: _nis compiles once (a literal 1 and a
    # literal 2 were two specialisations)
    one = np.int64(1)
    two = np.int64(2)
    store_p = store and ep_p.shape[0] == ep_idx.shape[0]
    i = ep_idx[e0]
    q_to_dcm(x[X_QUAT:X_QUAT + 4], c0)
    if store:
        for j in range(10):
            nav_out[i, j] = x[j]
        for j in range(NX):
            ep_x[e0, j] = x[j]
        if store_p:
            _copy_2d(p_mat, ep_p[e0])
    for e in range(e0 + 1, e1 + 1):
        i_next = ep_idx[e]
        for j in range(n_pieces):
            pieces[j] = 0.0
        for j in range(3):
            gsum[j] = 0.0
        if i_scale >= 0:
            for j in range(3):
                isg[j] = 1.0 / (1.0 + x[X_SG + j])
                isa[j] = 1.0 / (1.0 + x[X_SA + j])
        for j in range(3):
            w0[j] = (gyro[i, j] - x[X_BG + j]) * isg[j]
            f0[j] = (acc[i, j] - x[X_BA + j]) * isa[j]
        pos = x[X_POS:X_POS + 3]
        vel = x[X_VEL:X_VEL + 3]
        q = x[X_QUAT:X_QUAT + 4]
        bg = x[X_BG:X_BG + 3]
        for k in range(i, i_next):
            dt = t[k + 1] - t[k]
            for j in range(3):
                w1[j] = (gyro[k + 1, j] - x[X_BG + j]) * isg[j]
                f1[j] = (acc[k + 1, j] - x[X_BA + j]) * isa[j]
                gsum[j] += gyro[k + 1, j]
            even = gauss_rates(t, gyro, k, bg, wg)
            ec = end_rates(acc, k, dt, df, even)
            if i_scale >= 0:
                for j in range(3):
                    wg[j] *= isg[j]
                    wg[3 + j] *= isg[j]
                    df[j] *= isa[j]
                    df[3 + j] *= isa[j]
            mech_step(pos, vel, q, w0, w1, f0, f1, wg, df, ec, dt, earth, c0, c1)
            _accumulate(pieces, fcross, c1, f1, dt)
            if i_scale >= 0:
                _scale_pieces(pieces, c1, w1, f1, fcross, dt)
            if store:
                for j in range(10):
                    nav_out[k + 1, j] = x[j]
            for j in range(3):
                w0[j] = w1[j]
                f0[j] = f1[j]
            c0, c1 = c1, c0  # C_nb(k+1) is the next step's start
        wen0 = vel[1] / earth[5]
        wen1 = -vel[0] / earth[4]
        wen2 = -vel[1] * earth[6] / earth[5]
        pieces[19] = earth[1] + wen0
        pieces[20] = earth[2] + wen1
        pieces[21] = earth[3] + wen2
        pieces[22] = 2.0 * earth[1] + wen0
        pieces[23] = 2.0 * earth[2] + wen1
        pieces[24] = 2.0 * earth[3] + wen2
        build_transition(pieces, prm, n, i_mount, i_lever, phi, qd)
        propagate(p_mat, phi, qd, tmp, p_mat)
        i = i_next
        if store:
            for j in range(ep_m.shape[1]):
                ep_m[e, j] = pieces[j]
        # ------------------------------------------------------------- updates
        for j in range(n):
            dx[j] = 0.0
        speed = math.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
        fx = ep_fix[e]
        if aiding == AIDING_ALL and fx >= 0:
            if not fix_ok[fx]:
                pass
            else:
                gb = x[X_GB:X_GB + 2]
                lever = x[X_LEVER:X_LEVER + 3]
                rows = gps_position(pos, vel, c0, gb, lever, t[i] - fix_tv[fx], fix_pos[fx],
                                    fix_sig_h[fx], fix_sig_v[fx], i_lever, h, z, r)
                nis = _nis(p_mat, h, z, r, two, ph)
                if store:
                    fix_nis[fx] = nis
                if nis > prm[_GATE_POS] and reject_run < prm[_MAX_REJECT]:
                    reject_run += 1
                    if store:
                        fix_status[fx] = FIX_REJECTED
                else:
                    reject_run = 0
                    _apply_rows(p_mat, dx, h, z, r, rows, ph)
                    if store:
                        fix_status[fx] = FIX_USED
                    gspeed = math.hypot(fix_vel[fx, 0], fix_vel[fx, 1])
                    if prm[_USE_GPS_VEL] > 0 and gspeed > prm[_VEL_MIN]:
                        for j in range(3):
                            w1[j] = (gyro[i, j] - x[X_BG + j]) * isg[j]
                        rows = gps_velocity(vel, c0, w1, lever, fix_vel[fx],
                                            prm[_GPS_VEL_SIG], h, z, r)
                        if _nis(p_mat, h, z, r, two, ph) <= prm[_GATE_VEL]:
                            _apply_rows(p_mat, dx, h, z, r, rows, ph)
        if aiding >= AIDING_CAR:
            stop = ep_stop[e] and prm[_USE_ZUPT] > 0
            if stop:
                # a stop seen by the IMU alone can be a smooth deceleration: the zero
                # velocity must agree with the filter's own velocity and its covariance
                rows = zero_velocity(vel, prm[_ZUPT], h, z, r)
                stop = (_nis(p_mat, h, z, r, two, ph) <= prm[_GATE_POS]
                        and speed <= prm[_ZUPT_MAX_SPEED])
            if stop:
                _apply_rows(p_mat, dx, h, z, r, rows, ph)
                nk = i - ep_idx[e - 1]
                if nk > 0:
                    for j in range(3):
                        gsum[j] /= nk
                    rows = zero_rotation(x[X_BG:X_BG + 3], c0, w_ie, gsum, prm[_ZARU], h, z, r)
                    _apply_rows(p_mat, dx, h, z, r, rows, ph)
            elif prm[_USE_NHC] > 0 and speed > prm[_NHC_MIN_SPEED]:
                # the car's yaw rate widens the lateral noise (the IMU is not on the axle)
                wz = 0.0
                for j in range(3):
                    wz += c_vb[2, j] * (gyro[i, j] - x[X_BG + j]) * isg[j]
                sig_lat = prm[_NHC_LAT] + prm[_NHC_LAT_RATE] * abs(wz)
                rows = nonholonomic(vel, c0, c_vb, i_mount, sig_lat, prm[_NHC_VERT], h, z, r)
                # the IMU, l ahead of the rear axle, moves sideways at w_z l in a turn
                z[0] += wz * prm[_NHC_LEVER_X]
                _apply_rows(p_mat, dx, h, z, r, rows, ph)
            if prm[_USE_MAG] > 0 and math.isfinite(ep_mag[e, 0]):
                rows = magnetic_heading(c0, ep_mag[e], prm[_MAG_DECL], prm[_MAG_VERT],
                                        prm[_MAG_SIG], h, z, r)
                if rows > 0:
                    # gated against the state as corrected by this epoch's other updates
                    z0 = z[0]
                    for j in range(n):
                        z[0] -= h[0, j] * dx[j]
                    nis = _nis(p_mat, h, z, r, one, ph)
                    z[0] = z0
                    if nis <= prm[_GATE_MAG]:
                        _apply_rows(p_mat, dx, h, z, r, rows, ph)
                    if store:
                        mag_nis[e] = nis if nis <= prm[_GATE_MAG] else -nis
        _inject(x, dx, i_mount, i_lever, i_scale)
        for a in range(n):
            for b in range(a + 1, n):
                v = 0.5 * (p_mat[a, b] + p_mat[b, a])
                p_mat[a, b] = v
                p_mat[b, a] = v
        if i_mount >= 0:
            c_vb = mount_matrix(c_vb0, x[X_MOUNT], x[X_MOUNT + 1])
        q_to_dcm(x[X_QUAT:X_QUAT + 4], c0)
        if store:
            for j in range(10):
                nav_out[i, j] = x[j]
            for j in range(NX):
                ep_x[e, j] = x[j]
            if store_p:
                _copy_2d(p_mat, ep_p[e])
            for j in range(n):
                ep_u[e, j] = dx[j]
    return x, p_mat
