"""One routine each, shared across the layers, equal to a stated tolerance to the ones they replaced (kept
below as references) — never bit for bit across implementations:

* the Cholesky ``perframe.kernels.cholesky_lower`` (the per-frame start and the fixed-lag covariance mirror):
  against ``engine/information.py``'s former ``_cholesky12`` and LAPACK;
* the rotation → quaternion conversion ``core.geometry.quat_into`` (``rotmat_to_quat``, the smoothers' pose
  rows): against the former numpy ``rotmat_to_quat`` (Shepperd's method) and GTSAM's ``Rot3.toQuaternion``;
* the per-frame kernels' settings record ``perframe.kernels.SOLVER_PARAMS``."""

from __future__ import annotations

import numpy as np
import pytest

from graphmocap.perframe.kernels import cholesky_lower


def cholesky12_reference(A: np.ndarray) -> np.ndarray | None:
    """The fixed-lag mirror's former Cholesky (column by column, one reciprocal per column), in Python."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j] - sum(L[j, m] * L[j, m] for m in range(j))
        if s <= 0.0:
            return None
        L[j, j] = np.sqrt(s)
        inv = 1.0 / L[j, j]
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - sum(L[i, m] * L[j, m] for m in range(j))) * inv
    return L


def spd(rng: np.random.Generator, n: int, cond: float) -> np.ndarray:
    """A symmetric positive definite (n, n) matrix with condition number ``cond``."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ np.diag(np.geomspace(1.0, 1.0 / cond, n)) @ Q.T
    return (A + A.T) / 2


@pytest.mark.parametrize("n", [3, 6, 12])
@pytest.mark.parametrize("cond", [1.0, 1e4, 1e10])
def test_cholesky_lower_equals_the_former_routine_and_lapack(n: int, cond: float) -> None:
    rng = np.random.default_rng(19 + n)
    for _ in range(5):
        A = spd(rng, n, cond) * rng.uniform(0.1, 1e6)  # (information matrices span many scales)
        L = np.full((n, n), np.nan)
        assert cholesky_lower(A, L)
        assert np.all(np.triu(L, 1) == 0.0)  # the upper triangle is zeroed
        ref = cholesky12_reference(A)
        # both are backward stable: |ΔL| ≲ n·ε·cond(A)^½·|L| between two orderings of the same sums
        tol = 64 * n * np.finfo(float).eps * np.sqrt(cond) * np.abs(L).max()
        np.testing.assert_allclose(L, ref, rtol=0, atol=tol)
        np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=0, atol=tol)
        np.testing.assert_allclose(L @ L.T, A, rtol=0, atol=64 * n * np.finfo(float).eps * np.abs(A).max())


def test_cholesky_lower_rejects_what_is_not_positive_definite() -> None:
    rng = np.random.default_rng(7)
    A = spd(rng, 12, 10.0)
    A[5, 5] = -1.0  # indefinite
    assert not cholesky_lower(A, np.zeros((12, 12)))
    assert cholesky12_reference(A) is None
    assert not cholesky_lower(np.zeros((6, 6)), np.zeros((6, 6)))  # singular (a zero pivot)


def test_solver_params_is_one_named_record() -> None:
    from graphmocap.perframe.kernels import SOLVER_PARAMS, solver_params

    p = solver_params(max_iter=7, min_planes=6, tol=1e-12, kalman_p0=0.01)
    assert p.dtype == SOLVER_PARAMS
    assert (p["max_iter"], p["min_planes"], p["tol"], p["kalman_p0"], p["k"]) == (7, 6, 1e-12, 0.01, 0.0)
    assert isinstance(p["max_iter"], np.integer) and isinstance(p["tol"], np.floating)
    with pytest.raises(ValueError, match="unknown solver parameter"):
        solver_params(max_iters=7)


def test_kernels_read_the_record_by_name() -> None:
    """A frame solved by the compiled kernel with ``max_iter`` 0 does not move from its start; with 10 it does."""
    from graphmocap.perframe.kernels import solve_many, solver_params

    rng = np.random.default_rng(3)
    N = 12
    nrm = rng.normal(size=(1, N, 3))
    nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
    X = rng.normal(size=(1, N, 3)) * 0.1
    t_true = np.array([0.1, -0.2, 0.3])
    off = np.einsum("fni,fni->fn", nrm, X) + nrm[0] @ t_true  # planes through the points at R = I, t = t_true
    R0 = np.eye(3)[None].copy()
    t0 = np.zeros((1, 3))
    moved = []
    for iters in (0, 10):
        outs = np.empty((1, 3, 3)), np.empty((1, 3)), np.empty(1, np.int64), np.empty(1, np.bool_)
        res, ok, cond = np.empty((1, N)), np.empty(1, np.bool_), np.empty(1)
        params = solver_params(max_iter=iters, min_planes=6, tol=1e-12, max_cond=1e12, p_max=0.99, cost_rtol=1e-15)
        solve_many(nrm, off, X, np.ones((1, N)), R0, t0, params, *outs, res, ok, cond)
        moved.append((outs[0][0], outs[1][0], outs[2][0]))
    assert moved[0][2] == 0
    np.testing.assert_allclose(moved[1][0], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(moved[1][1], t_true, atol=1e-9)


def shepperd_reference(R: np.ndarray) -> np.ndarray:
    """The former ``core.geometry.rotmat_to_quat`` (Shepperd's method, normalised), kept as the reference.

    Parameters
    ----------
    R : (..., 3, 3) array

    Returns
    -------
    (..., 4) array
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    k = np.argmax(np.stack([m00, m11, m22, tr], axis=1), axis=1)
    q = np.empty((m.shape[0], 4))
    # every branch evaluated with a guarded sqrt; the largest-diagonal one is kept
    s3 = 2.0 * np.sqrt(np.maximum(1.0 + tr, 1e-300))
    s0 = 2.0 * np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300))
    s1 = 2.0 * np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 1e-300))
    s2 = 2.0 * np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 1e-300))
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    a01, a02, a12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cands = np.stack(
        [
            np.stack([0.25 * s0, a01 / s0, a02 / s0, d21 / s0], axis=1),
            np.stack([a01 / s1, 0.25 * s1, a12 / s1, d02 / s1], axis=1),
            np.stack([a02 / s2, a12 / s2, 0.25 * s2, d10 / s2], axis=1),
            np.stack([d21 / s3, d02 / s3, d10 / s3, 0.25 * s3], axis=1),
        ],
        axis=0,
    )
    q = cands[k, np.arange(m.shape[0])]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(shape + (4,))


@pytest.mark.crossimpl
def test_one_quaternion_conversion_equals_the_former_and_gtsams() -> None:
    import gtsam

    from graphmocap.core.geometry import rotmat_to_quat
    from graphmocap.engine.graph import pose_rows, pose_to_row

    rng = np.random.default_rng(23)
    half = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    R = np.array(
        [np.eye(3), *half]
        + [gtsam.Rot3.Expmap(rng.normal(size=3) * s).matrix() for s in np.geomspace(1e-9, 3.14, 400)]
        + [gtsam.Rot3.Expmap(a / np.linalg.norm(a) * (np.pi - 1e-9)).matrix() for a in rng.normal(size=(50, 3))]
    )  # the identity, the half-turns of every branch, random rotations of all sizes, nearly half-turns
    q = rotmat_to_quat(R)
    assert q.shape == (len(R), 4) and np.all(q[:, 3] >= 0.0)
    eps = np.finfo(float).eps
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=4 * eps)
    ref = shepperd_reference(R)
    # equal up to the sign of a quaternion whose qw rounds to 0 (a half-turn: q and −q are the same rotation)
    diff = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))
    assert diff.max() <= 8 * eps
    for Ri, qi in zip(R, q, strict=True):
        g = gtsam.Rot3(Ri).toQuaternion()
        gq = np.array([g.x(), g.y(), g.z(), g.w()])
        assert min(np.abs(qi - gq).max(), np.abs(qi + gq).max()) <= 8 * eps
    # the smoothers' pose rows hold the same conversion (one kernel: exact by definition)
    t = rng.normal(size=(len(R), 3))
    rows = pose_rows(R, t)
    np.testing.assert_array_equal(rows[:, 3:], q)
    np.testing.assert_array_equal(pose_to_row(gtsam.Pose3(gtsam.Rot3(R[7]), t[7])), rows[7])
    # (..., 3, 3) shapes
    assert rotmat_to_quat(R[:6].reshape(2, 3, 3, 3)).shape == (2, 3, 4)
