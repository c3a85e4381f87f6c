"""Rotation and rigid-transform helpers (pure: numpy, one numba kernel).

Conventions used across graphmocap
----------------------------------
* Quaternions are stored ``[qx, qy, qz, qw]`` (TUM / scipy order), unit norm, ``qw >= 0``
  after :func:`canonical_quat`.
* A pose maps body to world: ``x_world = R @ x_body + t``.
* All lengths are metres, all angles radians.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "skew",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_into",
    "canonical_quat",
    "rotation_angle",
    "so3_exp",
    "so3_log",
    "kabsch",
    "relative_twist",
]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` such that ``[v]x @ w == cross(v, w)``.

    Parameters
    ----------
    v : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions ``[qx, qy, qz, qw]``.

    Parameters
    ----------
    q : (..., 4) array, normalised internally.

    Returns
    -------
    (..., 3, 3) array
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternions ``[qx, qy, qz, qw]`` (``qw >= 0``) from rotation matrices (:func:`quat_into`, compiled).

    Parameters
    ----------
    R : (..., 3, 3) array

    Returns
    -------
    (..., 4) array
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    m = np.ascontiguousarray(R.reshape(-1, 3, 3))
    q = np.empty((m.shape[0], 4))
    _quats_into(m, q)
    return q.reshape(shape + (4,))


@njit(cache=True)
def quat_into(M, out, o):
    """``out[o:o+4]`` = ``[qx, qy, qz, qw]`` (``qw >= 0``) of the rotation block of ``M`` ((3, 3) or (4, 4)).

    The one rotation → quaternion conversion of graphmocap (:func:`rotmat_to_quat`, and the smoothers' compiled
    pose rows ``perframe.kernels.pose_row``): Eigen's, as GTSAM's ``Rot3.toQuaternion`` — the ``w`` branch when
    the trace is positive, else the branch of the largest diagonal term (numerically stable either way).
    Not normalised: for a rotation matrix ``|q| = 1`` to rounding."""
    tr = M[0, 0] + (M[1, 1] + M[2, 2])  # (Eigen's summation order)
    if tr > 0.0:
        s = math.sqrt(tr + 1.0)
        qw = 0.5 * s
        s = 0.5 / s
        qx, qy, qz = (M[2, 1] - M[1, 2]) * s, (M[0, 2] - M[2, 0]) * s, (M[1, 0] - M[0, 1]) * s
    else:
        i = 1 if M[1, 1] > M[0, 0] else 0
        if M[2, 2] > M[i, i]:
            i = 2
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(M[i, i] - M[j, j] - M[k, k] + 1.0)
        q = np.empty(3)
        q[i] = 0.5 * s
        s = 0.5 / s
        qw = (M[k, j] - M[j, k]) * s
        q[j] = (M[j, i] + M[i, j]) * s
        q[k] = (M[k, i] + M[i, k]) * s
        qx, qy, qz = q[0], q[1], q[2]
    if qw < 0.0:  # canonical sign, as rotmat_to_quat
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    out[o], out[o + 1], out[o + 2], out[o + 3] = qx, qy, qz, qw


@njit(cache=True)
def _quats_into(R, out):
    """``out`` (K, 4) = the quaternions of (K, 3, 3) rotations (:func:`quat_into` each)."""
    for f in range(R.shape[0]):
        quat_into(R[f], out[f], 0)


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Normalise quaternions ``[qx, qy, qz, qw]`` and flip them to ``qw >= 0``."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    sign = np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q * sign


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix ``exp([w]x)`` (Rodrigues), for (..., 3) rotation vectors in radians."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a * K + b * (K @ K)  # R = I + sinθ/θ K + (1-cosθ)/θ² K²


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of (..., 3, 3) rotation matrices; robust near 0 and π."""
    R = np.asarray(R, dtype=float)
    q = rotmat_to_quat(R)  # qw >= 0 so the angle lies in [0, π]
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])  # θ = 2 atan2(|v|, w)
    scale = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return v * scale[..., None]


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (radians, in [0, π]) of (..., 3, 3) rotation matrices."""
    return np.linalg.norm(so3_log(R), axis=-1)


def kabsch(body_points: np.ndarray, world_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid fit ``world ≈ R @ body + t`` (Kabsch / Umeyama without scale).

    Parameters
    ----------
    body_points, world_points : (N, 3) arrays, N >= 3, not collinear.

    Returns
    -------
    R : (3, 3) rotation matrix
    t : (3,) translation in metres
    """
    P = np.asarray(body_points, dtype=float)
    Q = np.asarray(world_points, dtype=float)
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    H = (P - pc).T @ (Q - qc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, qc - R @ pc


def relative_twist(Ra: np.ndarray, ta: np.ndarray, Rb: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """``[ω, v]`` of ``T_a⁻¹ T_b`` in the frame of ``T_a``, to first order: ``ω = Log(R_aᵀ R_b)``,
    ``v = R_aᵀ (t_b − t_a)`` (GTSAM's right-perturbation tangent order).

    Parameters
    ----------
    Ra, Rb : (K, 3, 3) rotations; ta, tb : (K, 3) translations (m)

    Returns
    -------
    (K, 6) array (rad, m)
    """
    w = so3_log(np.swapaxes(Ra, -1, -2) @ Rb)
    v = np.einsum("kji,kj->ki", Ra, tb - ta)
    return np.concatenate([w, v], axis=-1)
