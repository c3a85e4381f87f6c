"""White-noise-on-acceleration prior and point-on-plane factors on R³ states (pure: gtsam + numpy).

A marker without a body is a point ``p`` (m) with velocity ``v`` (m/s); the state is the ``Vector6``
``x = [p, v]``. The WNOA prior between states ``Δ`` seconds apart is linear,

    e = x_j − Φ x_i,   Φ = [[I, Δ I], [0, I]],   e ~ N(0, Q),   Q = q [[Δ³/3 I, Δ²/2 I], [Δ²/2 I, Δ I]]

(``q`` the PSD per axis, (m/s²)²/Hz), and a plane ``n·p = d`` is the linear residual ``n·p − d``. GTSAM's
built-in WNOA factors are for ``Pose3``; these are the R³ ones:

* :func:`wnoa_r3_transition` — ``Φ`` and ``Q``;
* :func:`WnoaR3Factor`, :func:`PlaneR3Factor`, :func:`HermitePlaneR3Factor` — ``gtsam.CustomFactor`` s on
  ``Vector6`` keys (nonlinear-graph form, used with ``gtsam.Marginals`` and for the Jacobian tests); the Hermite
  one puts a plane measured at ``τ`` between two states on the cubic Hermite interpolation of the position,
  which is linear in the four states;
* :func:`wnoa_r3_jacobian_factor`, :func:`plane_r3_jacobian_factor` — the same as exact
  ``gtsam.JacobianFactor`` s for a ``gtsam.GaussianFactorGraph`` (the model is linear, so one elimination solves it).

:mod:`graphmocap.points` solves the same model with a Kalman filter + RTS smoother; its tests check that both
give the same optimum and marginals.
"""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = [
    "wnoa_r3_transition",
    "hermite_weights",
    "WnoaR3Factor",
    "PlaneR3Factor",
    "HermitePlaneR3Factor",
    "wnoa_r3_jacobian_factor",
    "plane_r3_jacobian_factor",
]


def wnoa_r3_transition(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Φ, Q)``, both (6, 6), of a WNOA step of ``dt`` seconds with PSD ``q`` (m²/s³)."""
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(q) and q > 0):
        raise ValueError(f"WNOA step needs dt > 0 and q > 0, got dt={dt}, q={q}")
    I3 = np.eye(3)
    Phi = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])  # Φ = [[I, Δ I], [0, I]]
    Q = q * np.block([[dt**3 / 3 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3]])  # Q = q [[Δ³/3, Δ²/2], [Δ²/2, Δ]]
    return Phi, Q


def hermite_weights(s: float, dt: float) -> np.ndarray:
    """(4,) coefficients ``[a_p, a_v, b_p, b_v]`` of ``p(τ) = a_p p_i + a_v v_i + b_p p_j + b_v v_j`` for
    ``τ = t_i + s·dt``, ``s ∈ [0, 1]`` (the cubic Hermite basis; velocities scaled by ``dt``)."""
    h00 = 2 * s**3 - 3 * s**2 + 1  # h00 = 2s³ − 3s² + 1
    h10 = s**3 - 2 * s**2 + s  # h10 = s³ − 2s² + s
    h01 = -2 * s**3 + 3 * s**2  # h01 = −2s³ + 3s²
    h11 = s**3 - s**2  # h11 = s³ − s²
    return np.array([h00, h10 * dt, h01, h11 * dt])


def _gaussian(Q: np.ndarray) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Gaussian.Covariance(Q)


def WnoaR3Factor(key_i: int, key_j: int, dt: float, q: float) -> gtsam.CustomFactor:  # noqa: N802
    """WNOA prior between ``Vector6`` states ``x_i = [p, v]`` and ``x_j``, ``dt`` (s) apart, PSD ``q``.

    Error ``x_j − Φ x_i`` (6,), noise ``N(0, Q)``; Jacobians ``−Φ`` and ``I``.
    """
    Phi, Q = wnoa_r3_transition(dt, q)

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        ki, kj = this.keys()
        xi, xj = values.atVector(ki), values.atVector(kj)
        if jacobians is not None:
            jacobians[0] = -Phi  # ∂e/∂x_i = −Φ
            jacobians[1] = np.eye(6)  # ∂e/∂x_j = I
        return xj - Phi @ xi  # e = x_j − Φ x_i

    return gtsam.CustomFactor(_gaussian(Q), [int(key_i), int(key_j)], error_func)


def PlaneR3Factor(key: int, normal: np.ndarray, offset: float, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:  # noqa: N802
    """Plane ``n·p = d`` on a ``Vector6`` state: error ``[n·p − d]``, Jacobian ``[nᵀ, 0]``."""
    n = np.asarray(normal, float).reshape(3).copy()
    d = float(offset)
    H = np.concatenate([n, np.zeros(3)]).reshape(1, 6)

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        x = values.atVector(this.keys()[0])
        if jacobians is not None:
            jacobians[0] = H  # ∂e/∂x = [nᵀ, 0]
        return np.array([n @ x[:3] - d])  # e = n·p − d

    return gtsam.CustomFactor(noise, [int(key)], error_func)


def HermitePlaneR3Factor(  # noqa: N802
    key_i: int, key_j: int, normal: np.ndarray, offset: float, s: float, dt: float, noise: gtsam.noiseModel.Base
) -> gtsam.CustomFactor:
    """Plane ``n·p(τ) = d`` measured at ``τ = t_i + s·dt`` between states ``x_i``, ``x_j``: ``p(τ)`` the cubic
    Hermite interpolation (:func:`hermite_weights`), linear in ``p_i, v_i, p_j, v_j``."""
    n = np.asarray(normal, float).reshape(3).copy()
    d = float(offset)
    a_p, a_v, b_p, b_v = hermite_weights(float(s), float(dt))
    Hi = np.concatenate([a_p * n, a_v * n]).reshape(1, 6)
    Hj = np.concatenate([b_p * n, b_v * n]).reshape(1, 6)

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        ki, kj = this.keys()
        xi, xj = values.atVector(ki), values.atVector(kj)
        if jacobians is not None:
            jacobians[0] = Hi  # ∂e/∂x_i = nᵀ[a_p I, a_v I]
            jacobians[1] = Hj  # ∂e/∂x_j = nᵀ[b_p I, b_v I]
        p = a_p * xi[:3] + a_v * xi[3:] + b_p * xj[:3] + b_v * xj[3:]  # p(τ) = a_p p_i + a_v v_i + b_p p_j + b_v v_j
        return np.array([n @ p - d])

    return gtsam.CustomFactor(noise, [int(key_i), int(key_j)], error_func)


def wnoa_r3_jacobian_factor(key_i: int, key_j: int, dt: float, q: float) -> gtsam.JacobianFactor:
    """The WNOA prior as an exact linear factor ``‖x_j − Φ x_i‖²_Q`` (whitened by ``Q^{-1/2}``)."""
    Phi, Q = wnoa_r3_transition(dt, q)
    W = np.linalg.cholesky(np.linalg.inv(Q)).T  # WᵀW = Q⁻¹: whitened rows W(x_j − Φ x_i)
    return gtsam.JacobianFactor(int(key_i), -W @ Phi, int(key_j), W, np.zeros(6), gtsam.noiseModel.Unit.Create(6))


def plane_r3_jacobian_factor(key: int, normal: np.ndarray, offset: float, sigma: float) -> gtsam.JacobianFactor:
    """A plane as an exact linear factor ``((n·p − d)/σ)²`` on a ``Vector6`` state."""
    n = np.asarray(normal, float).reshape(3)
    A = np.concatenate([n, np.zeros(3)]).reshape(1, 6)
    return gtsam.JacobianFactor(
        int(key), A, np.array([float(offset)]), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    )
