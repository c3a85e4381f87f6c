"""One point-on-plane factor: the reference implementation (one plane, scalar residual, GTSAM noise model).

Residual of a world plane ``{p : n·p = d}`` (unit normal ``n``, offset ``d`` in metres) and a marker at
body coordinates ``X`` on the pose ``T = (R, t)`` (body → world)::

    e = n·(T·X) − d = n·(R X + t) − d                               [m]

Jacobian, with GTSAM's right perturbation ``T ← T·Exp(ξ)``, ``ξ = [ω, v]``::

    d(T·X)/dξ = [R(−[X]×), R]   ⇒   de/dξ = [(X × Rᵀn)ᵀ, (Rᵀn)ᵀ]      (1, 6)
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

__all__ = ["PointOnPlaneFactor", "check_plane_arrays"]

_UNIT_TOL = 1e-6


def check_plane_arrays(
    normals: ArrayLike, offsets: ArrayLike, points_body: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate and convert plane data to float arrays ``(N, 3), (N,), (N, 3)``.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, or normals that are not unit length (within 1e-6): the
        residual is a distance in metres only for unit normals.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=float))
    d = np.atleast_1d(np.asarray(offsets, dtype=float)).reshape(-1)
    X = np.atleast_2d(np.asarray(points_body, dtype=float))
    if n.ndim != 2 or n.shape[1] != 3 or X.shape != n.shape or d.shape != (n.shape[0],):
        raise ValueError(
            f"plane arrays disagree: normals {np.shape(normals)}, offsets {np.shape(offsets)}, "
            f"points_body {np.shape(points_body)} (want (N,3), (N,), (N,3))"
        )
    if not (np.isfinite(n).all() and np.isfinite(d).all() and np.isfinite(X).all()):
        raise ValueError("plane arrays contain non-finite values")
    if n.shape[0] and np.max(np.abs(np.linalg.norm(n, axis=1) - 1.0)) > _UNIT_TOL:
        raise ValueError("plane normals must be unit vectors")
    return n, d, X


def PointOnPlaneFactor(  # noqa: N802 - named like the GTSAM factor it builds
    key: int,
    normal: np.ndarray,
    offset: float,
    point_body: np.ndarray,
    noise_model: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """Scalar point-on-plane factor on a ``Pose3`` key.

    Parameters
    ----------
    key : int
        Key of the body pose (``gtsam.Pose3``, body → world).
    normal : (3,) unit plane normal in the world frame.
    offset : float
        Plane offset ``d`` (m): the plane is ``n·p = d``.
    point_body : (3,) marker position in the body frame (m).
    noise_model : gtsam.noiseModel.Base
        Of dimension 1, e.g. ``gtsam.noiseModel.Isotropic.Sigma(1, σ)`` or
        ``gtsam.noiseModel.Robust.Create(mEstimator.Huber.Create(k), base)``.

    Returns
    -------
    gtsam.CustomFactor
        Unwhitened error ``[n·(T·X) − d]`` (m); GTSAM applies the noise model.
    """
    n2, d1, X2 = check_plane_arrays(normal, offset, point_body)
    if n2.shape[0] != 1:
        raise ValueError("PointOnPlaneFactor takes exactly one plane")
    if noise_model.dim() != 1:
        raise ValueError(f"noise model must have dimension 1, got {noise_model.dim()}")
    n, d, X = n2[0].copy(), float(d1[0]), X2[0].copy()

    def error_func(
        this: gtsam.CustomFactor, values: gtsam.Values, jacobians: gtsam.JacobianVector | None
    ) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])  # the factor's own key, so rekey() stays valid
        R = pose.rotation().matrix()
        t = pose.translation()
        m = R.T @ n  # m = Rᵀn, the normal in the body frame
        e = m @ X + n @ t - d  # e = n·(R X + t) − d
        if jacobians is not None:
            jacobians[0] = np.concatenate([np.cross(X, m), m]).reshape(1, 6)  # de/dξ = [(X × Rᵀn)ᵀ, (Rᵀn)ᵀ]
        return np.array([e])

    return gtsam.CustomFactor(noise_model, [int(key)], error_func)
