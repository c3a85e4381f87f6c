"""Stacked point-on-plane factor: every plane of one body in one frame inside a single ``CustomFactor``.

Plane ``i`` (world unit normal ``n_i``, offset ``d_i`` m, marker ``X_i`` in the body frame, sigma ``σ_i`` m)
on the pose ``T = (R, t)`` has the residual and whitened residual ::

    e_i = n_i·(R X_i + t) − d_i            [m]
    u_i = e_i / σ_i                        [-]

The factor's noise model is ``Unit(N)``; the robust kernel ``ρ`` (weight ``w``) is applied inside, so
that the factor behaves *exactly* like N scalar factors with
``noiseModel.Robust(mEstimator(k), Isotropic.Sigma(1, σ_i))``:

* without Jacobians (``error()``) it returns ``r_i = sign(u_i)·sqrt(2ρ(u_i))``, hence
  ``error = ½‖r‖² = Σ ρ(u_i)`` — GTSAM's robust error;
* with Jacobians (``linearize()``) it returns ``r_i = sqrt(w(u_i))·u_i`` and rows
  ``sqrt(w(u_i))/σ_i · de_i/dξ`` — what ``Robust::WhitenSystem`` makes of each scalar factor (whiten by
  σ, then scale the row and the residual by ``sqrt(w)`` of the whitened residual).

Jacobian convention: right perturbation ``T ← T·Exp(ξ)``, ``ξ = [ω, v]``::

    de_i/dξ = [(X_i × Rᵀn_i)ᵀ, (Rᵀn_i)ᵀ]

Speed: everything that does not depend on the pose is folded, at construction, into one constant
matrix ``A`` of shape (7·N, 16), so that ``[u; J_ω; J_v] = A · vec(T)`` with ``vec(T)`` the 16
entries of the 4×4 pose matrix (its last entry 1 carries ``−d/σ``). One call then costs one pybind
pose fetch, one matrix–vector product and the kernel's element-wise arithmetic.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from graphmocap.factors.kernels import kernel_functions, kernel_split, resolve_kernel
from graphmocap.factors.point_on_plane import check_plane_arrays

__all__ = [
    "StackedPlaneFactor",
    "MultiPoseStackedPlaneFactor",
    "plane_residuals",
    "plane_whitened_residuals",
    "plane_weights",
    "pose_matrix",
]


def pose_matrix(pose: gtsam.Pose3 | np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous matrix of a ``gtsam.Pose3`` (or a (4, 4) array, returned as float)."""
    if isinstance(pose, gtsam.Pose3):
        return pose.matrix()
    T = np.asarray(pose, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"pose must be a gtsam.Pose3 or a (4, 4) matrix, got shape {T.shape}")
    return T


def _check_sigmas(sigmas: np.ndarray | float, n_planes: int) -> np.ndarray:
    s = np.broadcast_to(np.asarray(sigmas, dtype=float), (n_planes,)).copy()
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise ValueError("plane sigmas must be finite and positive")
    return s


def plane_residuals(
    pose: gtsam.Pose3 | np.ndarray, normals: np.ndarray, offsets: np.ndarray, points_body: np.ndarray
) -> np.ndarray:
    """Plane residuals ``e_i = n_i·(T·X_i) − d_i`` (m).

    Parameters
    ----------
    pose : gtsam.Pose3 or (4, 4) array, body → world.
    normals : (N, 3) unit world normals.
    offsets : (N,) plane offsets ``d`` (m).
    points_body : (N, 3) marker positions in the body frame (m).

    Returns
    -------
    (N,) array, metres.
    """
    n, d, X = check_plane_arrays(normals, offsets, points_body)
    T = pose_matrix(pose)
    return np.einsum("ij,ij->i", n, X @ T[:3, :3].T + T[:3, 3]) - d  # e = n·(R X + t) − d


def plane_whitened_residuals(
    pose: gtsam.Pose3 | np.ndarray,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
) -> np.ndarray:
    """Whitened residuals ``u_i = e_i / σ_i`` (dimensionless), shapes as :func:`plane_residuals`."""
    e = plane_residuals(pose, normals, offsets, points_body)
    return e / _check_sigmas(sigmas, e.shape[0])  # u = e/σ


def plane_weights(
    pose: gtsam.Pose3 | np.ndarray,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> np.ndarray:
    """Robust IRLS weights ``w(u_i)`` in ``[0, 1]`` of every plane at ``pose``.

    These are the weights the stacked factor (and GTSAM's ``Robust`` model) apply when linearising at
    ``pose``; a plane with a small final weight was treated as an outlier.

    Parameters
    ----------
    sigmas : (N,) or scalar plane sigma (m).
    kernel, kernel_param : as :func:`StackedPlaneFactor`.

    Returns
    -------
    (N,) array.
    """
    fn = kernel_functions(kernel, kernel_param)
    return fn(plane_whitened_residuals(pose, normals, offsets, points_body, sigmas))[1]


def _design_matrix(n: np.ndarray, d: np.ndarray, X: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """(7, N, 16) constant map from ``vec(T)`` to ``[u; J_ω; J_v]`` (whitened by 1/σ).

    With ``ν = n/σ`` and ``T[a, b]`` at index ``4a + b``:

    * ``u   = Σ_ab ν_a X_b R_ab + Σ_a ν_a t_a − d/σ``
    * ``J_v,c = (Rᵀν)_c = Σ_a ν_a R_ac``
    * ``J_ω,e = (X × Rᵀν)_e = Σ_ac ν_a [X]×_ec R_ac``
    """
    N = n.shape[0]
    nu = n / sigmas[:, None]  # ν = n/σ
    A = np.zeros((7, N, 4, 4))
    A[0, :, :3, :3] = nu[:, :, None] * X[:, None, :]  # ν_a X_b
    A[0, :, :3, 3] = nu  # ν_a t_a
    A[0, :, 3, 3] = -d / sigmas  # −d/σ times T[3, 3] = 1
    # ν_a [X]×_ec at R_ac, with [X]× rows e=0: (0, −X₂, X₁), e=1: (X₂, 0, −X₀), e=2: (−X₁, X₀, 0)
    x0, x1, x2 = X[:, 0:1], X[:, 1:2], X[:, 2:3]
    A[1, :, :3, 1], A[1, :, :3, 2] = -nu * x2, nu * x1
    A[2, :, :3, 0], A[2, :, :3, 2] = nu * x2, -nu * x0
    A[3, :, :3, 0], A[3, :, :3, 1] = -nu * x1, nu * x0
    for c in range(3):
        A[4 + c, :, :3, c] = nu  # ν_a at R_ac
    return A.reshape(7, N, 16)


def _build(
    keys: list[int],
    pose_index: np.ndarray | None,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
    kernel: str,
    kernel_param: float | None,
) -> gtsam.CustomFactor:
    n, d, X = check_plane_arrays(normals, offsets, points_body)
    N = n.shape[0]
    if N == 0:
        raise ValueError("a stacked plane factor needs at least one plane")
    s = _check_sigmas(sigmas, N)
    name, k = resolve_kernel(kernel, kernel_param)
    rho_fn, weight_fn = kernel_split(name, k)
    robust = name != "none"
    M = len(keys)

    if M == 1:
        # one pose: evaluate directly from ν = n/σ, X and d/σ (3 numbers a plane kept, not a 7×16 map:
        # a batch graph holds thousands of these factors, and building the map cost more than using it)
        nu = np.ascontiguousarray(n / s[:, None])  # ν = n/σ
        Xc = np.ascontiguousarray(X)
        dw = d / s
        x0, x1, x2 = Xc[:, 0], Xc[:, 1], Xc[:, 2]

        def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: gtsam.JacobianVector | None):
            T = values.atPose3(this.keys()[0]).matrix()
            Rn = nu @ T[:3, :3]  # rows (Rᵀν)ᵀ
            u = np.einsum("ij,ij->i", Rn, Xc) + nu @ T[:3, 3] - dw  # u = (n·(R X + t) − d)/σ
            if jacobians is None:
                if not robust:
                    return u
                return np.copysign(np.sqrt(2.0 * rho_fn(u)), u)  # r = sign(u) sqrt(2ρ(u)) ⇒ ½r² = ρ
            J = np.empty((N, 6))
            r0, r1, r2 = Rn[:, 0], Rn[:, 1], Rn[:, 2]
            J[:, 0] = x1 * r2 - x2 * r1  # J_ω = X × (Rᵀν)
            J[:, 1] = x2 * r0 - x0 * r2
            J[:, 2] = x0 * r1 - x1 * r0
            J[:, 3:] = Rn  # J_v = Rᵀν
            if not robust:
                jacobians[0] = J  # rows de/dξ / σ
                return u
            sw = np.sqrt(weight_fn(u))  # sqrt(w(u)), Robust::WhitenSystem's row scale
            jacobians[0] = J * sw[:, None]  # rows sqrt(w)/σ · de/dξ
            return sw * u  # r = sqrt(w) u

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(N), keys, error_func)

    # Several poses (e.g. WNOA-interpolated strobe times): plane i sits on keys[pose_index[i]]. All planes
    # are evaluated on all M poses in one product, then each plane's own column is picked.
    assert pose_index is not None
    A = _design_matrix(n, d, X, s)
    sel = pose_index.copy()
    A_all = np.ascontiguousarray(A.reshape(7 * N, 16))
    A_u = np.ascontiguousarray(A[0])  # (N, 16)
    pick_u = np.arange(N) * M + sel  # flat index of (plane i, its pose) in an (N, M) product
    pick_all = np.arange(7 * N) * M + np.tile(sel, 7)  # the same in a (7N, M) product
    masks = (sel[None, :] == np.arange(M)[:, None]).astype(float)[:, None, :]  # (M, 1, N): rows of key j

    def error_func_multi(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: gtsam.JacobianVector | None):
        T_all = np.stack([values.atPose3(kk).matrix().ravel() for kk in this.keys()], axis=1)  # (16, M)
        if jacobians is None:
            u = (A_u @ T_all).take(pick_u)  # u = (n·(R X + t) − d)/σ on each plane's own pose
            if not robust:
                return u
            return np.copysign(np.sqrt(2.0 * rho_fn(u)), u)  # r = sign(u) sqrt(2ρ(u))
        out = (A_all @ T_all).take(pick_all).reshape(7, N)  # [u; J_ω; J_v]
        u = out[0]
        J = out[1:]
        if robust:
            sw = np.sqrt(weight_fn(u))  # sqrt(w(u))
            J = J * sw  # rows sqrt(w)/σ · de/dξ
            u = sw * u  # r = sqrt(w) u
        for j in range(M):
            jacobians[j] = (J * masks[j]).T  # planes on the other poses do not depend on keys[j]
        return u

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(N), keys, error_func_multi)


def StackedPlaneFactor(  # noqa: N802 - named like a GTSAM factor
    key: int,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> gtsam.CustomFactor:
    """All planes of one body in one frame as a single robust ``CustomFactor`` on a ``Pose3`` key.

    Equal — error, linearisation and therefore every optimiser step — to N
    :func:`~graphmocap.factors.point_on_plane.PointOnPlaneFactor` with
    ``noiseModel.Robust(mEstimator(kernel_param), Isotropic.Sigma(1, σ_i))`` (or plain
    ``Isotropic.Sigma(1, σ_i)`` for ``kernel='none'``).

    Parameters
    ----------
    key : int
        Key of the body pose (``gtsam.Pose3``, body → world).
    normals : (N, 3) unit plane normals, world frame.
    offsets : (N,) plane offsets ``d`` (m), planes ``n·p = d``.
    points_body : (N, 3) marker positions in the body frame (m), one per plane.
    sigmas : (N,) or scalar, standard deviation of each plane residual (m).
    kernel : {'none', 'huber', 'cauchy', 'tukey', 'geman_mcclure'}
    kernel_param : float or None
        Kernel threshold in units of σ (``None``: :data:`graphmocap.factors.kernels.DEFAULT_KERNEL_PARAMS`).

    Returns
    -------
    gtsam.CustomFactor
        Noise model ``Unit(N)``, dimension N; ``error(values) = Σ ρ(u_i)``.
    """
    return _build([int(key)], None, normals, offsets, points_body, sigmas, kernel, kernel_param)


def MultiPoseStackedPlaneFactor(  # noqa: N802 - named like a GTSAM factor
    keys: Sequence[int],
    pose_index: np.ndarray,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> gtsam.CustomFactor:
    """Stacked plane factor whose planes sit on several ``Pose3`` keys (plane ``i`` on ``keys[pose_index[i]]``).

    Meant as the inner factor of ``gtsam.WnoaInterpFactorPose3`` when the markers of one frame are lit
    at different times: each distinct time gets its own (interpolated) pose key. Residuals, kernel and
    sigmas as :func:`StackedPlaneFactor`; the Jacobian block of ``keys[j]`` is zero on the rows of
    planes that sit on another key.

    Parameters
    ----------
    keys : sequence of M distinct pose keys.
    pose_index : (N,) int in ``[0, M)``; every key must carry at least one plane.
    """
    keys = [int(kk) for kk in keys]
    if len(keys) == 0 or len(set(keys)) != len(keys):
        raise ValueError("keys must be a non-empty sequence of distinct keys")
    idx = np.asarray(pose_index).reshape(-1)
    if not np.issubdtype(idx.dtype, np.integer):
        raise ValueError("pose_index must be integers")
    if idx.size and (idx.min() < 0 or idx.max() >= len(keys)):
        raise ValueError("pose_index out of range of keys")
    if np.bincount(idx, minlength=len(keys)).min() == 0:
        raise ValueError("every key must carry at least one plane")
    n, _, _ = check_plane_arrays(normals, offsets, points_body)
    if idx.shape != (n.shape[0],):
        raise ValueError(f"pose_index has shape {idx.shape}, want ({n.shape[0]},)")
    return _build(keys, idx, normals, offsets, points_body, sigmas, kernel, kernel_param)
