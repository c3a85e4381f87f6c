"""Kernels shared across the layers.

* The one Cholesky routine (``perframe.kernels.cholesky_lower``) that the per-frame start and the fixed-lag
  covariance mirror share: equal, to a stated tolerance, to the routine the mirror had before
  (``engine/information.py``'s ``_cholesky12``, kept below as the reference) and to LAPACK's — never bit for
  bit across implementations.
* The per-frame kernels' settings: one named record (``perframe.kernels.SOLVER_PARAMS``)."""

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
