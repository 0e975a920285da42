"""The named layout of the filter's nominal state and error state (as KF-GINS names its
``P_ID, V_ID, PHI_ID, BG_ID, BA_ID``): every index in the filter, the smoother and the
measurements comes from here, never a bare number.

Nominal state ``x`` (float64, length :data:`NX`), frames in the names:

* ``X_POS`` (3): IMU position in the local-level NED frame of the drive's origin, m;
* ``X_VEL`` (3): IMU velocity, NED, m/s;
* ``X_QUAT`` (4): attitude quaternion ``q_nb`` (scalar first), body (FRD) -> NED;
* ``X_BG`` (3): gyro bias, body frame, rad/s;
* ``X_BA`` (3): accelerometer bias, body frame, m/s^2;
* ``X_GB`` (2): slowly varying GPS position error (north, east), m: a first-order
  Gauss-Markov state, so that the filter's position 1-sigma includes the consumer
  receiver's metre-level error that no IMU can remove;
* ``X_MOUNT`` (2): correction of the IMU-to-car rotation, pitch and yaw about the car's
  y and z axes, rad (``C_vb = (I - [dm x]) C_vb0``);
* ``X_LEVER`` (3): GPS antenna position relative to the IMU, body frame, m;
* ``X_SG`` (3), ``X_SA`` (3): gyro and accelerometer scale-factor errors, body axes,
  dimensionless (``meas = (1 + s) true + b``; the mechanisation uses
  ``(meas - b) / (1 + s)``).

Error state ``dx`` (length :func:`n_states`): ``E_POS`` (3, m), ``E_VEL`` (3, m/s),
``E_ATT`` (3, rad: the attitude error ``phi`` in NED, true ``C_nb = (I + [phi x]) C_nb_hat``),
``E_BG`` (3), ``E_BA`` (3), ``E_GB`` (2), then the optional ``E_MOUNT`` (2), ``E_LEVER``
(3) and ``E_SCALE`` (6: gyro then accelerometer scale factors): an optional block that is
off is left out of the matrices (the filter's cost grows with the cube of the state
count).
"""

from __future__ import annotations

__all__ = [
    "NX", "X_POS", "X_VEL", "X_QUAT", "X_BG", "X_BA", "X_GB", "X_MOUNT", "X_LEVER", "X_SG",
    "X_SA",
    "E_POS", "E_VEL", "E_ATT", "E_BG", "E_BA", "E_GB", "N_CORE",
    "StateLayout", "state_layout", "STATE_NAMES",
]

X_POS, X_VEL, X_QUAT, X_BG, X_BA, X_GB, X_MOUNT, X_LEVER = 0, 3, 6, 10, 13, 16, 18, 20
X_SG, X_SA = 23, 26
NX = 29
"""Length of the nominal state."""

E_POS, E_VEL, E_ATT, E_BG, E_BA, E_GB = 0, 3, 6, 9, 12, 15
N_CORE = 17
"""Error states that are always on: position, velocity, attitude, biases, GPS error."""


class StateLayout(tuple):
    """(n, i_mount, i_lever, i_scale): the error-state count and where the optional blocks
    start (-1 when off). A plain tuple so that compiled kernels take it as ints."""

    __slots__ = ()

    @property
    def n(self) -> int:
        return self[0]

    @property
    def mount(self) -> int:
        return self[1]

    @property
    def lever(self) -> int:
        return self[2]

    @property
    def scale(self) -> int:
        """First of the six scale-factor states (gyro x, y, z, accelerometer x, y, z)."""
        return self[3]


def state_layout(mount: bool, lever: bool, scale: bool = False) -> StateLayout:
    """The layout with the mounting, lever-arm and/or scale-factor blocks on."""
    n = N_CORE
    im = il = isc = -1
    if mount:
        im, n = n, n + 2
    if lever:
        il, n = n, n + 3
    if scale:
        isc, n = n, n + 6
    return StateLayout((n, im, il, isc))


STATE_NAMES = {
    "pos": ("pos_n_m", "pos_e_m", "pos_d_m"),
    "vel": ("vel_n_mps", "vel_e_mps", "vel_d_mps"),
    "att": ("att_n_rad", "att_e_rad", "att_d_rad"),
    "bg": ("gyro_bias_x_radps", "gyro_bias_y_radps", "gyro_bias_z_radps"),
    "ba": ("acc_bias_x_mps2", "acc_bias_y_mps2", "acc_bias_z_mps2"),
    "gb": ("gps_error_n_m", "gps_error_e_m"),
    "mount": ("mount_pitch_rad", "mount_yaw_rad"),
    "lever": ("lever_x_m", "lever_y_m", "lever_z_m"),
    "sg": ("gyro_scale_x", "gyro_scale_y", "gyro_scale_z"),
    "sa": ("acc_scale_x", "acc_scale_y", "acc_scale_z"),
}
"""Column names of each block (``states.csv``)."""
