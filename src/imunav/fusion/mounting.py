"""The IMU's rotation relative to the car, from the data or given.

The car frame ``v`` is forward-right-down. ``C_vb`` (body -> car) is built from two axes
seen in the body frame:

* forward: the mean direction of the IMU velocity in the body frame, ``C_nb^T v_n``, while
  the car drives straight faster than 4 m/s (a car moves along its own x axis: this is
  the non-holonomic condition itself, so it fixes the mounting's yaw and pitch);
* down: the mean of ``-f_b / |f_b|`` at the stops (roads are level on average), made
  orthogonal to forward: it fixes the mounting's roll.

Any mounting works, upside down or turned on the roof. The filter then refines pitch and
yaw as states and reports their 1-sigma. Angles follow the simulator's convention:
``C_vb = R_z(yaw) R_y(pitch) R_x(roll)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ImunavError
from .strapdown import euler_to_mat, mat_to_euler, rotate_to_body

__all__ = ["Mounting", "mounting_from_angles", "estimate_mounting", "parse_mount"]


@dataclass(frozen=True)
class Mounting:
    """An IMU-to-car rotation and where it came from."""

    mat_vb: np.ndarray
    """(3, 3) rotation body -> car (forward, right, down)."""
    source: str
    """'given', 'estimated' or 'assumed' (body = car, when nothing else was possible)."""
    samples: int = 0
    """IMU samples the forward axis was averaged over (estimated only)."""
    axle_ahead_m: float = 0.0
    """How far the IMU sits ahead of the rear axle (the point that never slides sideways),
    from the lateral velocity in turns: ``v_lat = w_z l``, m (0 when not estimated)."""

    @property
    def ypr_rad(self) -> np.ndarray:
        """(3,) yaw, pitch, roll of the mounting, rad."""
        return mat_to_euler(self.mat_vb)


def mounting_from_angles(roll_rad: float, pitch_rad: float, yaw_rad: float,
                         source: str = "given") -> Mounting:
    """The mounting of given angles (radians)."""
    return Mounting(euler_to_mat(yaw_rad, pitch_rad, roll_rad), source)


def parse_mount(text: str) -> Mounting | None:
    """``'auto'`` -> None; ``'R,P,Y'`` (degrees) -> the given :class:`Mounting`."""
    if text.strip().lower() == "auto":
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ImunavError(f"--mount {text!r}: give 'auto' or ROLL,PITCH,YAW in degrees, "
                          "e.g. --mount 180,0,0 for a unit mounted upside down")
    r, p, y = np.radians(vals)
    return mounting_from_angles(float(r), float(p), float(y))


def estimate_mounting(
    t_s: np.ndarray,
    nav: np.ndarray,
    gyro_b: np.ndarray,
    acc_b: np.ndarray,
    still: np.ndarray,
    *,
    min_speed_mps: float = 4.0,
    max_rate_radps: float = 0.05,
    skip_s: float = 60.0,
) -> Mounting:
    """The mounting from a first filter pass ``nav`` (N, 10: pos, vel, quat)."""
    t = np.asarray(t_s, float)
    vel = nav[:, 3:6]
    base = (np.linalg.norm(vel, axis=1) > min_speed_mps) & ~still
    base &= np.linalg.norm(gyro_b, axis=1) < max_rate_radps
    sel = base & (t > t[0] + skip_s)
    if sel.sum() < 100:
        sel = base
    del base
    # down axis from gravity at the stops
    f = acc_b[still] if still.sum() >= 20 else acc_b
    fu = f / np.linalg.norm(f, axis=1, keepdims=True)
    down = -np.nanmean(fu, axis=0)
    down /= np.linalg.norm(down)
    if sel.sum() < 20:
        # no straight driving: forward assumed the body x axis levelled
        fwd = np.array([1.0, 0.0, 0.0])
        source, count = "assumed", 0
    else:
        v_b = rotate_to_body(nav[sel, 6:10], vel[sel])
        u = v_b / np.linalg.norm(v_b, axis=1, keepdims=True)
        fwd = u.mean(axis=0)
        fwd /= np.linalg.norm(fwd)
        source, count = "estimated", int(sel.sum())
    down = down - (down @ fwd) * fwd
    down /= np.linalg.norm(down)
    right = np.cross(down, fwd)
    mat_bv = np.stack([fwd, right, down], axis=1)  # car axes in body coordinates
    mat_vb = mat_bv.T.copy()
    return Mounting(mat_vb, source, count, _axle_ahead(nav, gyro_b, still, mat_vb, t, skip_s))


def _axle_ahead(nav, gyro_b, still, mat_vb, t, skip_s: float) -> float:
    """Least-squares ``l`` in ``v_lat = w_z l`` over the turns of the drive (car frame),
    clipped to [-3, 3] m; 0 with too few turns."""
    w_z = gyro_b @ mat_vb[2]
    turns = np.flatnonzero((~still) & (np.abs(w_z) > 0.05) & (t > t[0] + skip_s))
    w_z = w_z[turns]
    # the car-frame velocity of the turning samples only (a long drive's IMU-rate array
    # of it would be the first pass's largest temporary)
    v_v = rotate_to_body(nav[turns, 6:10], nav[turns, 3:6]) @ mat_vb.T
    sel = v_v[:, 0] > 2.0
    if sel.sum() < 200:
        return 0.0
    l_m = float(np.sum(v_v[sel, 1] * w_z[sel]) / np.sum(w_z[sel] ** 2))
    return float(np.clip(l_m, -3.0, 3.0))
