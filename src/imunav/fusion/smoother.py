"""The Rauch-Tung-Striebel smoother over the forward filter's epochs, and the smoothed
trajectory at the IMU rate (compiled).

Error-state form: at epoch ``k`` the forward filter's nominal state (after its update) has
zero error mean and covariance ``P_k``; the prediction to ``k+1`` is ``P-_{k+1} = Phi P_k
Phi^T + Q`` (recomputed from the stored pieces of ``int F dt``, not stored), and the update
at ``k+1`` moved the nominal by ``u_{k+1}``. The smoothed error relative to the forward
nominal is

    A_k = P_k Phi^T (P-_{k+1})^-1
    ds_k = A_k (ds_{k+1} + u_{k+1}),      ds_last = 0
    Ps_k = P_k + A_k (Ps_{k+1} - P-_{k+1}) A_k^T

(``ds_{k+1} + u_{k+1}`` is the smoothed error relative to the *predicted* nominal at
``k+1``). Between two epochs the correction is interpolated linearly from ``ds_k`` to
``ds_{k+1} + u_{k+1}``, so that the smoothed trajectory has no jumps at the updates.
"""

from __future__ import annotations

import numpy as np

from .._jit import F8_1D, F8_2D, I8, I8_1D, kernel
from ._compiled import F8_3D, OPTIONS, helper
from .ekf import N_PIECES_SCALE, build_transition, propagate
from .states import E_ATT, E_POS, E_VEL
from .strapdown import q_correct

__all__ = ["rts", "smoothed_trajectory"]


@helper
def _cholesky_solve(a, load, b, l_mat):  # pragma: no cover - compiled
    """Solve ``(a + load I) x = b`` in place of ``b`` (n, m) for symmetric positive
    definite ``a + load I``; ``l_mat`` (n, n) scratch for the factor. Returns False if it
    is not positive definite (``b`` is then left partly solved)."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j] + load
        for k in range(j):
            s -= l_mat[j, k] * l_mat[j, k]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        l_mat[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= l_mat[i, k] * l_mat[j, k]
            l_mat[i, j] = s / d
    m = b.shape[1]
    for i in range(n):  # L Y = B, row by row (contiguous rows)
        for k in range(i):
            c = l_mat[i, k]
            for j in range(m):
                b[i, j] -= c * b[k, j]
        d = 1.0 / l_mat[i, i]
        for j in range(m):
            b[i, j] *= d
    for i in range(n - 1, -1, -1):  # L^T X = Y
        for k in range(i + 1, n):
            c = l_mat[k, i]
            for j in range(m):
                b[i, j] -= c * b[k, j]
        d = 1.0 / l_mat[i, i]
        for j in range(m):
            b[i, j] *= d
    return True


_LOADS = 4
"""Attempts of the gain's solve: the predicted covariance as it is, then with a diagonal
load of 1e-12, 1e-9 and 1e-6 of its mean variance (one Cholesky routine for all: a
general LU fallback cost about 0.5 s of compile for a case the drives never reach)."""


@kernel(F8_3D, F8_2D, F8_2D, F8_1D, I8, I8, I8, I8, I8, F8_2D, F8_2D, **OPTIONS)
def rts(ep_p, ep_m, ep_u, prm, n, i_mount, i_lever, e0, e1, ds_out,
        sig_out):  # pragma: no cover - compiled
    """Backward pass from epoch ``e1`` to ``e0``: smoothed corrections ``ds_out`` (E, n)
    and 1-sigma ``sig_out`` (E, n)."""
    phi = np.empty((n, n))
    qd = np.empty((n, n))
    pieces = np.zeros(N_PIECES_SCALE)
    phi_pf = np.empty((n, n))
    pp = np.empty((n, n))
    at = np.empty((n, n))
    l_mat = np.zeros((n, n))
    ad = np.empty((n, n))
    ps = ep_p[e1].copy()
    ds = np.zeros(n)
    nxt = np.empty(n)
    for j in range(n):
        ds_out[e1, j] = 0.0
        sig_out[e1, j] = np.sqrt(max(ps[j, j], 0.0))
    for e in range(e1 - 1, e0 - 1, -1):
        for j in range(ep_m.shape[1]):
            pieces[j] = ep_m[e + 1, j]
        build_transition(pieces, prm, n, i_mount, i_lever, phi, qd)
        pf = ep_p[e]
        # Phi Pf (sparse Phi) into phi_pf, then Pp = (Phi Pf) Phi^T + Qd: the filter's own
        # covariance propagation, the same arithmetic as the forward pass
        propagate(pf, phi, qd, phi_pf, pp)
        # A^T = Pp^-1 (Phi Pf); a Pp that is not numerically positive definite is
        # solved with a small diagonal load (:data:`_LOADS`), else A = 0 (no smoothing of
        # this epoch) if even that fails
        tr = 0.0
        for i in range(n):
            tr += pp[i, i]
        for attempt in range(_LOADS + 1):
            none = attempt == _LOADS
            for i in range(n):
                for j in range(n):
                    at[i, j] = 0.0 if none else phi_pf[i, j]
            load = 0.0 if attempt == 0 else 10.0 ** (3 * attempt - 15) * tr / n
            if none or _cholesky_solve(pp, load, at, l_mat):
                break
        # ds = A (ds + u)
        for j in range(n):
            nxt[j] = ds[j] + ep_u[e + 1, j]
        for i in range(n):
            acc = 0.0
            for k in range(n):
                acc += at[k, i] * nxt[k]
            ds[i] = acc
        # Ps = Pf + A (Ps - Pp) A^T, with A = at^T (row-wise loops)
        for k in range(n):
            for j in range(n):
                ps[k, j] -= pp[k, j]
        for i in range(n):
            for j in range(n):
                ad[i, j] = 0.0
        for k in range(n):
            for i in range(n):
                c = at[k, i]
                for j in range(n):
                    ad[i, j] += c * ps[k, j]
        for i in range(n):
            for j in range(n):
                ps[i, j] = pf[i, j]
            for k in range(n):
                c = ad[i, k]
                for j in range(n):
                    ps[i, j] += c * at[k, j]
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (ps[i, j] + ps[j, i])
                ps[i, j] = v
                ps[j, i] = v
        for j in range(n):
            ds_out[e, j] = ds[j]
            sig_out[e, j] = np.sqrt(max(ps[j, j], 0.0))


@kernel(F8_1D, F8_2D, I8_1D, F8_2D, F8_2D, I8, I8, F8_2D, **OPTIONS)
def smoothed_trajectory(t, nav, ep_idx, ep_u, ds, e0, e1, out):  # pragma: no cover
    """The forward nominal ``nav`` (N, 10) corrected by the smoothed errors, interpolated
    between epochs, into ``out`` (N, 10)."""
    n_err = ds.shape[1]
    corr = np.empty(n_err)
    for e in range(e0, e1):
        ia = ep_idx[e]
        ib = ep_idx[e + 1]
        ta = t[ia]
        span = t[ib] - ta
        last = ib + 1 if e == e1 - 1 else ib
        for k in range(ia, last):
            if k == ib:
                wgt = -1.0  # the epoch itself (after its update): its own correction
            else:
                wgt = (t[k] - ta) / span if span > 0 else 0.0
            for j in range(n_err):
                if wgt < 0.0:
                    corr[j] = ds[e + 1, j]
                else:
                    corr[j] = (1.0 - wgt) * ds[e, j] + wgt * (ds[e + 1, j] + ep_u[e + 1, j])
            for j in range(3):
                out[k, j] = nav[k, j] + corr[E_POS + j]
                out[k, 3 + j] = nav[k, 3 + j] + corr[E_VEL + j]
            q_correct(nav[k], 6, corr[E_ATT], corr[E_ATT + 1], corr[E_ATT + 2], out[k], 6)
