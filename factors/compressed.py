"""Compressed frame factor: a well-determined frame's planes summarised by ONE built-in GTSAM factor.

A frame whose own planes fix the pose contributes to any graph the robust cost
``f(T) = Σ_i ρ(u_i(T))`` with ``u_i = (n_i·(R X_i + t) − d_i)/σ_i`` (the stacked factor,
:func:`factors.stacked.StackedPlaneFactor`). Around its minimiser ``T̂`` (the frame's robust per-frame
optimum) and with the right perturbation ``T = T̂·Exp(ξ)``, ``ξ = [ω, v]`` (the factors' convention)::

    f(T̂·Exp(ξ)) = f(T̂) + ½ ξᵀ H ξ + O(|ξ|³),   H = Σ_i ρ″(u_i) J_iᵀ J_i          (∇f(T̂) = 0)
    J_i = du_i/dξ = [(X_i × Rᵀn_i)ᵀ, (Rᵀn_i)ᵀ] / σ_i

(Gauss–Newton: the term ``Σ ρ'(u_i) ∇²u_i`` is dropped; it vanishes with the residuals.) So, to first
order in the gradient and second order in the error, the frame is the prior
``gtsam.PriorFactorPose3(key, T̂, noiseModel.Gaussian.Information(H))``, whose error is
``½ Log(T̂⁻¹T)ᵀ H Log(T̂⁻¹T)`` — one C++ factor of dimension 6 instead of a Python ``CustomFactor`` with
N rows: nothing to call back into Python when the graph is re-linearised.

Why ``ρ″`` and not the IRLS weight ``w = ρ'/u``: ``Σ w_i J_iᵀJ_i`` is the Hessian of the *reweighted*
quadratic, not of the robust cost; for Cauchy it overstates the information of planes at 1–3 σ
(measured: +2 % batch RMSE). ``ρ″`` is negative beyond the kernel's inflection point (a far outlier
*lowers* the curvature); it is clipped at 0 so that ``H`` stays a sum of positive semi-definite terms.

When NOT to compress (the caller keeps the stacked factor): fewer than six planes or rank-deficient
``H`` (``Gaussian.Information`` does *not* reject a singular ``H``: it silently builds a wrong square
root — :func:`CompressedFrameFactor` checks the condition number itself), a frame whose solution fails
the inlier checks (a frame captured by wrong IDs must not become a confident wrong prior), and strobed
markers (each strobe time has only a few planes; they sit on the WNOA interpolation instead).
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphmocap.factors.kernels import curvature, resolve_kernel
from graphmocap.factors.kernels import weight as robust_weight
from graphmocap.factors.point_on_plane import check_plane_arrays

__all__ = [
    "MAX_INFORMATION_COND",
    "frame_jacobian",
    "frame_information",
    "robust_frame_optimum",
    "information_is_usable",
    "CompressedFrameFactor",
]

#: A frame's information must have ``cond(H) = λ_max/λ_min`` below this to be compressed (the per-frame
#: solver's ``MAX_COND``): beyond it the pose is not fixed by the frame in some direction.
MAX_INFORMATION_COND = 1e8


def frame_jacobian(
    pose: gtsam.Pose3, normals: np.ndarray, points_body: np.ndarray, sigmas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened Jacobian rows of a frame's plane residuals, and ``ν = Rᵀn/σ``.

    Parameters
    ----------
    pose : body → world
    normals : (N, 3) unit world normals
    points_body : (N, 3) body-frame marker points (m)
    sigmas : (N,) plane sigmas (m)

    Returns
    -------
    J : (N, 6), rows ``du_i/dξ = [(X_i × Rᵀn_i), Rᵀn_i]/σ_i`` (right perturbation, ``ξ = [ω, v]``)
    """
    M = pose.matrix()
    Rn = (normals / sigmas[:, None]) @ M[:3, :3]  # rows (Rᵀn/σ)ᵀ
    J = np.empty((normals.shape[0], 6))
    J[:, :3] = np.cross(points_body, Rn)  # J_ω = X × Rᵀn/σ
    J[:, 3:] = Rn  # J_v = Rᵀn/σ
    return J, Rn


def _whitened(pose: gtsam.Pose3, n: np.ndarray, d: np.ndarray, X: np.ndarray, s: np.ndarray) -> np.ndarray:
    M = pose.matrix()
    return (np.einsum("ij,ij->i", n, X @ M[:3, :3].T + M[:3, 3]) - d) / s  # u = (n·(R X + t) − d)/σ


def frame_information(
    pose: gtsam.Pose3,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> np.ndarray:
    """(6, 6) information ``H = Σ max(ρ″(u_i), 0) J_iᵀJ_i`` of a frame's planes at ``pose`` (``[ω, v]`` order).

    Parameters as :func:`factors.stacked.StackedPlaneFactor`; ``pose`` should be the frame's robust
    optimum (:func:`robust_frame_optimum`), where ``H`` is the robust cost's Gauss–Newton Hessian.
    """
    n, d, X = check_plane_arrays(normals, offsets, points_body)
    s = np.broadcast_to(np.asarray(sigmas, float), d.shape)
    J, _ = frame_jacobian(pose, n, X, s)
    c = np.clip(curvature(_whitened(pose, n, d, X, s), kernel, kernel_param), 0.0, None)  # ρ″ clipped at 0
    return (J * c[:, None]).T @ J  # H = Σ ρ″ JᵀJ


def robust_frame_optimum(
    pose0: gtsam.Pose3,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray,
    kernel: str = "none",
    kernel_param: float | None = None,
    max_iterations: int = 50,
    tolerance: float = 1e-11,
) -> tuple[gtsam.Pose3, int, bool]:
    """Minimiser of ``Σ ρ(u_i)`` near ``pose0``: iteratively reweighted Gauss–Newton on the pose.

    Each step solves ``(Σ w_i J_iᵀJ_i) ξ = −Σ w_i u_i J_i`` (``w = ρ'/u``) and sets ``T ← T·Exp(ξ)``;
    its fixed point has ``Σ ρ'(u_i) J_i = 0``, the optimum of the stacked factor. Numpy reference of
    the compiled :func:`graphmocap.perframe.robust.robust_refine`.

    Returns
    -------
    pose : gtsam.Pose3, the optimum
    iterations : int
    converged : bool, the last step was below ``tolerance`` (rad, m)
    """
    n, d, X = check_plane_arrays(normals, offsets, points_body)
    s = np.broadcast_to(np.asarray(sigmas, float), d.shape)
    resolve_kernel(kernel, kernel_param)
    pose = pose0
    for it in range(1, max_iterations + 1):
        u = _whitened(pose, n, d, X, s)
        w = robust_weight(u, kernel, kernel_param)
        J, _ = frame_jacobian(pose, n, X, s)
        Jw = J * w[:, None]
        try:
            xi = -np.linalg.solve(Jw.T @ J, Jw.T @ u)  # ξ = −(ΣwJᵀJ)⁻¹ Σ w u J
        except np.linalg.LinAlgError:
            return pose, it, False
        pose = pose.compose(gtsam.Pose3.Expmap(xi))
        if np.max(np.abs(xi)) < tolerance:
            return pose, it, True
    return pose, max_iterations, False


def information_is_usable(information: np.ndarray, max_cond: float = MAX_INFORMATION_COND) -> bool:
    """``H`` is finite, symmetric and positive definite with ``cond(H) < max_cond`` (rank 6, well determined)."""
    H = np.asarray(information, float)
    if H.shape != (6, 6) or not np.isfinite(H).all():
        return False
    if not np.allclose(H, H.T, rtol=1e-9, atol=0.0):
        return False
    ev = np.linalg.eigvalsh(H)
    return bool(ev[0] > 0.0 and ev[-1] < max_cond * ev[0])


def CompressedFrameFactor(  # noqa: N802 - named like a GTSAM factor
    key: int, pose_hat: gtsam.Pose3, information: np.ndarray, max_cond: float = MAX_INFORMATION_COND
) -> gtsam.PriorFactorPose3:
    """A frame summarised by its robust optimum ``T̂`` and information ``H``: ``PriorFactorPose3(key, T̂, Information(H))``.

    Parameters
    ----------
    key : Pose3 key of the frame
    pose_hat : the frame's robust per-frame optimum (:func:`robust_frame_optimum`)
    information : (6, 6) ``H`` (:func:`frame_information`), tangent order ``[ω, v]``, units 1/rad², 1/m²
    max_cond : largest accepted ``cond(H)``

    Raises
    ------
    ValueError
        ``H`` is not symmetric positive definite with ``cond(H) < max_cond``: such a frame does not
        fix the pose and must keep its stacked factor.
    """
    H = np.asarray(information, float)
    if not information_is_usable(H, max_cond):
        raise ValueError("frame information is singular or ill-conditioned: keep the stacked factor for this frame")
    return gtsam.PriorFactorPose3(int(key), pose_hat, gtsam.noiseModel.Gaussian.Information(0.5 * (H + H.T)))
