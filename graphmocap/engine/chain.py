"""Marginal covariances of a chain of states from its information (pure: gtsam + numpy + numba).

A smoother's states ``[X_j, V_j]`` (pose, twist: 12 numbers) form a chain when every factor touches one state
or two consecutive ones (frame factors, WNOA motion priors, strobe interpolation): the information matrix is
block-tridiagonal, and the marginals of every state come from one forward and one backward Schur recursion
in O(states) (:func:`chain_marginal_covariances`). The batch's output
(:func:`graphmocap.engine.batch.output.batch_marginals`) and the fixed-lag window's covariance mirror
(:mod:`graphmocap.engine.fixed_lag.information`) both use it.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from graphmocap.perframe.kernels import cholesky_lower

__all__ = ["chain_marginal_covariances", "pose_block_of_inverse", "scatter_add"]

_S = 12  # state dimension: X (Pose3, 6) then V (Vector6, 6)


@njit(cache=True)
def pose_block_of_inverse(A, L, out):
    """``out = [A⁻¹][:6, :6]`` of a symmetric positive definite (12, 12) ``A`` (Cholesky; False if not PD)."""
    if not cholesky_lower(A, L):
        return False
    Linv = np.zeros((_S, _S))
    for c in range(_S):
        for i in range(c, _S):
            acc = 1.0 if i == c else 0.0
            for m in range(c, i):
                acc -= L[i, m] * Linv[m, c]
            Linv[i, c] = acc / L[i, i]
    for a in range(6):  # A⁻¹ = L⁻ᵀ L⁻¹
        for b in range(6):
            acc = 0.0
            for m in range(max(a, b), _S):
                acc += Linv[m, a] * Linv[m, b]
            out[a, b] = acc
    return True


@njit(cache=True)
def _schur_step(Pprev, C, transpose, base, L, W, out):
    """``out = base − Cᵀ Pprev⁻¹ C`` (``transpose``: ``base − C Pprev⁻¹ Cᵀ``); False if Pprev is not PD."""
    if not cholesky_lower(Pprev, L):
        return False
    for c in range(_S):  # W = L⁻¹ C (or L⁻¹ Cᵀ)
        for i in range(_S):
            acc = C[c, i] if transpose else C[i, c]
            for m in range(i):
                acc -= L[i, m] * W[m, c]
            W[i, c] = acc / L[i, i]
    for a in range(_S):
        for b in range(a + 1):
            acc = base[a, b]
            for m in range(_S):
                acc -= W[m, a] * W[m, b]
            out[a, b] = acc
            out[b, a] = acc
    return True


@njit(cache=True)
def _chain_marginals(D, E, out):
    """Pose blocks of the diagonal of ``Λ⁻¹`` for a block-tridiagonal chain of F states.

    ``D[j]`` unary information of state j, ``E[j]`` (j ≥ 1) information between states j−1 and j.
    Forward ``P_j = Λ_jj − C_{j−1}ᵀ P_{j−1}⁻¹ C_{j−1}``, backward ``Q_j = Λ_jj − C_j Q_{j+1}⁻¹ C_jᵀ``
    (``C_j = Λ_j,j+1``); the marginal information of state j is ``P_j + Q_j − Λ_jj``.
    """
    F = D.shape[0]
    Lam = np.empty((F, _S, _S))
    for j in range(F):
        Lam[j] = D[j]
        if j > 0:
            Lam[j] += E[j][_S:, _S:]
        if j + 1 < F:
            Lam[j] += E[j + 1][:_S, :_S]
    P = np.empty((F, _S, _S))
    Q = np.empty((F, _S, _S))
    L = np.empty((_S, _S))
    W = np.empty((_S, _S))
    P[0] = Lam[0]
    for j in range(1, F):
        if not _schur_step(P[j - 1], E[j][:_S, _S:], False, Lam[j], L, W, P[j]):
            return False
    Q[F - 1] = Lam[F - 1]
    for j in range(F - 2, -1, -1):
        if not _schur_step(Q[j + 1], E[j + 1][:_S, _S:], True, Lam[j], L, W, Q[j]):
            return False
    for j in range(F):
        if not pose_block_of_inverse(P[j] + Q[j] - Lam[j], L, out[j]):
            return False
    return True


def chain_marginal_covariances(
    linear_graph: gtsam.GaussianFactorGraph, states: list[tuple[int, int]]
) -> np.ndarray | None:
    """(F, 6, 6) marginal covariances of the poses of a chain of states from its linearised graph.

    ``states``: (X key, V key) of each state in time order. Every factor must touch one state or two
    consecutive ones (the batch graph: frame factors, WNOA priors, strobe interpolation); else None.
    Equal to ``gtsam.Marginals(graph, values).marginalCovariance(X(k))`` (a test checks), in O(F).
    """
    F = len(states)
    slot = {}
    offset = {}
    for j, (xk, vk) in enumerate(states):
        slot[xk], slot[vk] = j, j
        offset[xk], offset[vk] = 0, 6
    D = np.zeros((F, _S, _S))
    E = np.zeros((F, 2 * _S, 2 * _S))
    for i in range(linear_graph.size()):
        f = linear_graph.at(i)
        if f is None:
            continue
        keys = list(f.keys())
        try:
            js = [slot[key] for key in keys]
        except KeyError:
            return None
        lo, hi = min(js), max(js)
        if hi - lo > 1:
            return None
        offs = np.array([offset[key] + (_S if j > lo else 0) for key, j in zip(keys, js, strict=True)], np.int64)
        scatter_add(D[lo] if hi == lo else E[hi], f.information(), offs)
    out = np.empty((F, 6, 6))
    return out if _chain_marginals(D, E, out) else None


@njit(cache=True)
def scatter_add(dst, info, offs):
    """``dst[o_a:o_a+6, o_b:o_b+6] += info[6a:6a+6, 6b:6b+6]`` for the factor's keys' offsets ``offs``."""
    n = offs.shape[0]
    for a in range(n):
        for b in range(n):
            oa, ob = offs[a], offs[b]
            for i in range(6):
                for j in range(6):
                    dst[oa + i, ob + j] += info[6 * a + i, 6 * b + j]
