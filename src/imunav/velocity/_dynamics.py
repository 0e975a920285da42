"""The lab's dynamics check: w X' vs y''_obs, and the IMU's offset from the rotation centre."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._signals import _fill_nan, _lowpass, _median_dt
from ..errors import InsufficientDataError
from ..model import ImuData

__all__ = ["DynamicsSettings", "DynamicsResult", "DynamicsChannels", "dynamics_channels",
           "dynamics_check"]


# --------------------------------------------------------------------------------------
# The lab's dynamics check: w X' vs y''_obs, and the IMU's offset from the rotation centre


@dataclass(frozen=True)
class DynamicsSettings:
    """How the dynamics check is computed."""

    lowpass_hz: float = 1.0
    """Zero-phase low-pass applied to gyro z, acc x/y and the velocity before comparing, Hz."""
    min_speed_mps: float = 1.0
    """Only samples faster than this are used, m/s."""
    use_x_equation: bool = False
    """Also fit x''_obs = X'' - w^2 x_c (X'' from the derivative of ``v_forward``). Only
    useful when ``v_forward`` does not come from integrating acc_x itself (e.g. GPS
    speed), and the only way to see x_c on a constant-radius circle."""


@dataclass(frozen=True, eq=False)
class DynamicsResult:
    """w X' against the measured lateral acceleration, and the fitted lever arm."""

    stamp_s: np.ndarray
    """(N,) UNIX seconds."""
    yaw_rate_rps: np.ndarray
    """(N,) low-passed yaw rate w (gyro z, FRD: positive turning right), rad/s."""
    wx_mps2: np.ndarray
    """(N,) w * X' (yaw rate times forward speed), m/s^2."""
    ay_obs_mps2: np.ndarray
    """(N,) low-passed measured lateral specific force (FRD y, right positive), m/s^2."""
    used: np.ndarray
    """(N,) bool: samples used for the scores and the fit."""
    correlation: float
    """Pearson correlation of w X' and y''_obs over the used samples."""
    rms_diff_mps2: float
    """RMS of (y''_obs - w X') over the used samples, m/s^2."""
    x_c_m: float
    """Forward offset of the IMU from the rotation centre, m (positive: IMU ahead)."""
    x_c_std_m: float
    """Standard uncertainty of ``x_c_m`` (residual autocorrelation accounted for), m."""
    ay_offset_mps2: float
    """Fitted constant lateral offset (roll leak + bias), m/s^2."""
    n_used: int
    """Number of samples used."""

    def to_json(self) -> dict:
        """The scalars, for a report or ``--json``."""
        def f(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {"correlation": f(self.correlation), "rms_diff_mps2": f(self.rms_diff_mps2),
                "x_c_m": f(self.x_c_m), "x_c_std_m": f(self.x_c_std_m),
                "ay_offset_mps2": f(self.ay_offset_mps2), "n_used": self.n_used}


def dynamics_check(
    imu: ImuData,
    v_forward: np.ndarray,
    settings: DynamicsSettings | None = None,
    *,
    channels: DynamicsChannels | None = None,
) -> DynamicsResult:
    """The lab's check of y''_obs = w X' + w' x_c, with x_c fitted by least squares.

    ``v_forward`` (N,) is the forward speed at the IMU samples, m/s. The fit solves
    ``y''_obs - w X' = w' x_c + c_y`` (and, with ``use_x_equation``,
    ``x''_obs - X'' = -w^2 x_c + c_x``); the uncertainty is the least-squares one scaled
    by the residual variance and inflated for the lag-1 autocorrelation of the residuals
    (effective sample size ``n (1 - rho) / (1 + rho)``). ``channels``: the IMU's
    :func:`dynamics_channels` at ``settings.lowpass_hz`` when already computed.
    """
    s = settings or DynamicsSettings()
    t = np.asarray(imu.stamp_s, float)
    n = t.shape[0]
    v = np.asarray(v_forward, float)
    if v.shape != (n,):
        raise ValueError(f"v_forward must have shape ({n},), got {v.shape}")
    if n < 20:
        raise InsufficientDataError(
            f"the dynamics check needs at least 20 IMU samples, got {n}; record longer"
        )
    if channels is None:
        channels = dynamics_channels(imu, s.lowpass_hz)
    elif channels.lowpass_hz != s.lowpass_hz or channels.yaw_rate_rps.shape != (n,):
        raise ValueError(f"the dynamics channels were low-passed at {channels.lowpass_hz} Hz "
                         f"for {channels.yaw_rate_rps.shape[0]} samples; this check asks for "
                         f"{s.lowpass_hz} Hz and {n} samples")
    ch = channels
    dt, w, ay, ax, wdot = ch.dt_s, ch.yaw_rate_rps, ch.acc_y_mps2, ch.acc_x_mps2, ch.yaw_accel_rps2
    vl = _lowpass(_fill_nan(t, v)[0], s.lowpass_hz, dt)
    wx = w * vl
    used = vl > s.min_speed_mps
    nu = int(used.sum())
    nan = float("nan")
    if nu < 20:
        return DynamicsResult(t, w.copy(), wx, ay.copy(), used, nan, nan, nan, nan, nan, nu)
    wx_u, ay_u = wx[used], ay[used]
    d = ay_u - wx_u
    corr = _pearson(wx_u, ay_u)
    rms = float(np.sqrt(np.mean(d * d)))
    wd = wdot[used]
    if not s.use_x_equation:
        sol, cov, rho = _fit_y_equation(wd, d)
    else:
        sol, cov, rho = _fit_xy_equations(wd, d, w[used], ax[used] - np.gradient(vl, t)[used])
    return DynamicsResult(
        stamp_s=t,
        yaw_rate_rps=w.copy(),  # the channels stay read-only (shared by the passes)
        wx_mps2=wx,
        ay_obs_mps2=ay.copy(),
        used=used,
        correlation=corr,
        rms_diff_mps2=rms,
        x_c_m=float(sol[0]),
        x_c_std_m=float(np.sqrt(cov[0, 0])) if np.isfinite(cov[0, 0]) else nan,
        ay_offset_mps2=float(sol[1]),
        n_used=nu,
    )


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of x and y (NaN when either is constant)."""
    xc = x - x.mean()
    yc = y - y.mean()
    sxx, syy = float(xc @ xc), float(yc @ yc)
    if sxx <= 0 or syy <= 0:
        return float("nan")
    return float(xc @ yc) / np.sqrt(sxx * syy)


def _ls_cov(ata: np.ndarray, sigma2: float, rho: float) -> np.ndarray:
    """Least-squares covariance, scaled by the residual variance and inflated for the
    lag-1 autocorrelation ``rho`` of the residuals."""
    inflate = (1.0 + rho) / max(1.0 - rho, 1e-6) if rho > 0 else 1.0
    try:
        return np.linalg.inv(ata) * sigma2 * inflate
    except np.linalg.LinAlgError:
        return np.full(ata.shape, np.nan)


def _fit_y_equation(wdot: np.ndarray, d: np.ndarray):
    """(solution [x_c, c_y], covariance, lag-1 rho) of ``d = wdot x_c + c_y`` from its 2x2
    normal equations, built from sums (no design matrix). A single equation needs no
    weighting (a common weight cancels from the solution and the scaled covariance)."""
    nu = d.size
    sw, sd = float(wdot.sum()), float(d.sum())
    ata = np.array([[float(wdot @ wdot), sw], [sw, float(nu)]])
    atb = np.array([float(wdot @ d), sd])
    if np.all(np.isfinite(ata)) and np.linalg.cond(ata) < 1e8:
        sol = np.linalg.solve(ata, atb)
    else:
        sol = np.linalg.lstsq(np.column_stack([wdot, np.ones(nu)]), d, rcond=None)[0]
    res = d - (sol[0] * wdot + sol[1])
    sigma2 = float(res @ res) / max(nu - 2, 1)
    rho = _lag1(res)
    return sol, _ls_cov(ata, sigma2, rho), rho


def _fit_xy_equations(wdot: np.ndarray, d: np.ndarray, w: np.ndarray, dx: np.ndarray):
    """(solution [x_c, c_y, c_x], covariance, rho) of ``d = wdot x_c + c_y`` and
    ``dx = -w^2 x_c + c_x`` together, each equation weighted by its residual std (two
    passes, the first unweighted)."""
    nu = d.size
    blocks = [(np.column_stack([wdot, np.ones(nu), np.zeros(nu)]), d),
              (np.column_stack([-(w ** 2), np.zeros(nu), np.ones(nu)]), dx)]
    weights = [1.0, 1.0]
    sol = np.zeros(3)
    for _ in range(2):
        a_mat = np.vstack([b[0] * wt for b, wt in zip(blocks, weights, strict=True)])
        rhs = np.concatenate([b[1] * wt for b, wt in zip(blocks, weights, strict=True)])
        sol = _lstsq_tall(a_mat, rhs)
        res = [b[1] - b[0] @ sol for b in blocks]
        weights = [1.0 / max(float(np.std(r)), 1e-9) for r in res]
    a_mat = np.vstack([b[0] * wt for b, wt in zip(blocks, weights, strict=True)])
    r_all = np.concatenate([r * wt for r, wt in zip(res, weights, strict=True)])
    sigma2 = float(r_all @ r_all) / max(r_all.size - 3, 1)
    rho = float(np.mean([_lag1(r) for r in res]))
    return sol, _ls_cov(a_mat.T @ a_mat, sigma2, rho), rho


@dataclass(frozen=True, eq=False)
class DynamicsChannels:
    """The IMU channels of :func:`dynamics_check`, low-passed once: the lever-arm iteration
    checks the same IMU with a new velocity each pass (:func:`dynamics_channels`)."""

    lowpass_hz: float
    """Cut-off of the zero-phase low-pass, Hz (``DynamicsSettings.lowpass_hz``)."""
    dt_s: float
    """Median sample interval, s."""
    yaw_rate_rps: np.ndarray
    """(N,) low-passed gyro z, rad/s."""
    acc_y_mps2: np.ndarray
    """(N,) low-passed lateral specific force, m/s^2 (body y)."""
    acc_x_mps2: np.ndarray
    """(N,) low-passed forward specific force, m/s^2 (body x)."""
    yaw_accel_rps2: np.ndarray
    """(N,) derivative of ``yaw_rate_rps``, rad/s^2."""


def dynamics_channels(imu: ImuData, lowpass_hz: float = 1.0) -> DynamicsChannels:
    """The low-passed channels :func:`dynamics_check` compares (see
    :class:`DynamicsChannels`)."""
    t = np.asarray(imu.stamp_s, float)
    dt = _median_dt(t)
    w = _lowpass(_fill_nan(t, np.asarray(imu.gyro_b[:, 2], float))[0], lowpass_hz, dt)
    ay = _lowpass(_fill_nan(t, np.asarray(imu.acc_b[:, 1], float))[0], lowpass_hz, dt)
    ax = _lowpass(_fill_nan(t, np.asarray(imu.acc_b[:, 0], float))[0], lowpass_hz, dt)
    wdot = np.gradient(w, t)
    for a in (w, ay, ax, wdot):
        a.flags.writeable = False
    return DynamicsChannels(float(lowpass_hz), dt, w, ay, ax, wdot)


def _lstsq_tall(a_mat: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Least squares of a tall, thin system (millions of rows, 2-3 columns) by the normal
    equations (one BLAS pass instead of an SVD of the whole matrix); the SVD solver when
    the normal matrix is ill-conditioned."""
    ata = a_mat.T @ a_mat
    if np.all(np.isfinite(ata)) and np.linalg.cond(ata) < 1e8:
        return np.linalg.solve(ata, a_mat.T @ rhs)
    return np.linalg.lstsq(a_mat, rhs, rcond=None)[0]


def _lag1(r: np.ndarray) -> float:
    r = r - r.mean()
    den = float(r @ r)
    if den <= 0 or r.size < 3:
        return 0.0
    return float(r[1:] @ r[:-1]) / den
