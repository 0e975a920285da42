"""The fusion's numpy quaternion helpers against scipy's ``Rotation`` (a second
implementation): the matrix-to-quaternion conversion of the alignment and the smoother's
attitude correction, including the near-identity and 180-degree cases."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from imunav.fusion.strapdown import mat_to_quat, q_correct_rows, quat_to_mat


def _scipy_q(r: Rotation) -> np.ndarray:
    q = np.atleast_2d(r.as_quat())[:, [3, 0, 1, 2]]
    return np.where(q[:, :1] < 0, -1.0, 1.0) * q


def test_mat_to_quat_matches_scipy_and_round_trips():
    rng = np.random.default_rng(11)
    rots = list(Rotation.random(500, random_state=rng))
    # the branches of Shepperd's method: trace largest, and each diagonal entry largest
    rots += [Rotation.from_rotvec(np.pi * np.eye(3)[i]) for i in range(3)]
    rots += [Rotation.from_rotvec([1e-9, -2e-9, 3e-9]), Rotation.identity()]
    for r in rots:
        q = mat_to_quat(r.as_matrix())
        assert q[0] >= 0 and abs(q @ q - 1.0) < 1e-15
        ref = _scipy_q(r)[0]
        # q and -q are one rotation; with w = 0 both signs are allowed
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-14
        np.testing.assert_allclose(quat_to_mat(q), r.as_matrix(), atol=1e-14)


def test_q_correct_rows_matches_scipy_composition():
    rng = np.random.default_rng(12)
    n = 400
    q = _scipy_q(Rotation.random(n, random_state=rng))
    r = rng.normal(size=(n, 3)) * np.logspace(-12, 0.3, n)[:, None]
    r[0] = 0.0
    got = q_correct_rows(q, r)
    ref = _scipy_q(Rotation.from_rotvec(r) * Rotation.from_quat(q[:, [1, 2, 3, 0]]))
    np.testing.assert_allclose(got, ref, atol=1e-14)
    np.testing.assert_array_equal(got[0], q[0] / np.linalg.norm(q[0]))
    assert (got[:, 0] >= 0).all()
