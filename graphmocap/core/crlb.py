"""Cramér–Rao lower bound of a pose from plane observations (pure numpy).

A plane ``n·p = d`` through the marker ``X`` (body frame) measures ``r = n·(R X + t) − d`` with Gaussian
noise of std ``σ`` (m). With the right perturbation ``T·exp(ξ)``, ``ξ = [ω, v]`` (GTSAM's tangent order),

    d(T·X)/dξ = [R(−[X]×), R]   ⇒   J_i = n_iᵀ [R(−[X_i]×), R]  (1×6),

and the bound on the covariance of any unbiased estimator of ``ξ`` is ``(Σ J_iᵀ J_i / σ_i²)⁻¹``.

In the world frame the translation error of ``T·exp(ξ)`` is ``R·v`` (to first order) and the rotation error
angle is ``|ω|``; both traces are invariant under ``R``, so the per-frame bounds are
``sqrt(tr Σ_vv)`` (m) and ``sqrt(tr Σ_ωω)`` (rad).
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, skew
from graphmocap.core.model import RigidBody, Take

__all__ = ["pose_crlb", "pose_bounds", "crlb_rms"]


def pose_crlb(
    normals: np.ndarray, points_body: np.ndarray, sigmas: np.ndarray, R: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Covariance bound ``(JᵀWJ)⁻¹`` of the pose, tangent order ``ξ = [ω, v]``, right perturbation.

    Parameters
    ----------
    normals : (N, 3) unit plane normals (world)
    points_body : (N, 3) body-frame point of each plane's marker (m)
    sigmas : (N,) plane-distance std (m), or a scalar
    R : (3, 3) rotation body → world; t : (3,) translation (m) (``t`` does not enter the bound)

    Returns
    -------
    (6, 6) covariance, rad² / m² blocks; ``inf`` everywhere when the information matrix is singular
    """
    n = np.asarray(normals, float).reshape(-1, 3)
    X = np.asarray(points_body, float).reshape(-1, 3)
    s = np.broadcast_to(np.asarray(sigmas, float), (n.shape[0],))
    R = np.asarray(R, float)
    nR = n @ R  # rows n_iᵀ R
    J = np.concatenate([-np.einsum("ni,nij->nj", nR, skew(X)), nR], axis=1)  # J_i = n_iᵀ[R(−[X_i]×), R]
    W = 1.0 / s**2
    info = np.einsum("n,ni,nj->ij", W, J, J)  # JᵀWJ
    try:
        if np.linalg.cond(info) > 1e14:
            raise np.linalg.LinAlgError
        return np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)


def pose_bounds(cov: np.ndarray) -> tuple[float, float]:
    """``(sqrt(tr Σ_vv) [m], sqrt(tr Σ_ωω) [rad])`` of a (6, 6) ``[ω, v]`` covariance."""
    return float(np.sqrt(np.trace(cov[3:, 3:]))), float(np.sqrt(np.trace(cov[:3, :3])))


def crlb_rms(take: Take, body: RigidBody | str, min_planes: int = 6) -> dict:
    """RMS over frames of the per-frame CRLB of ``body`` in ``take``, at the true poses.

    Uses the planes whose reported marker is on the body, excluding rows listed in
    ``take.meta['wrong_id_rows']`` (corrupted IDs); frames with fewer than ``min_planes`` such planes, with
    no truth, or with a singular information matrix are skipped. Plane sigmas come from
    ``take.observations.sigma`` (rows with a non-finite sigma are skipped).

    Returns
    -------
    dict with ``translation_mm`` (RMS of ``sqrt(tr Σ_tt)``), ``rotation_deg`` (RMS of ``sqrt(tr Σ_ωω)``),
    ``frames`` (frames used) and ``per_frame_translation_m``, ``per_frame_rotation_rad`` ((F,) arrays, NaN
    where skipped).
    """
    b = take.body(body) if isinstance(body, str) else body
    truth = take.truth.get(b.name)
    if truth is None:
        raise KeyError(f"no truth for body {b.name!r}")
    obs = take.observations
    keep = np.isin(obs.marker, b.marker_ids) & np.isfinite(obs.sigma) & (obs.sigma > 0)
    wrong = take.meta.get("wrong_id_rows")
    if wrong is not None and len(wrong):
        keep[np.asarray(wrong, np.int64)] = False
    rows = np.flatnonzero(keep)
    frame = obs.frame[rows]
    bounds = np.searchsorted(frame, np.arange(take.n_frames + 1))
    pts = b.points[b.index_of(obs.marker[rows])]
    trans = np.full(take.n_frames, np.nan)
    rot = np.full(take.n_frames, np.nan)
    good_truth = np.all(np.isfinite(truth), axis=1)
    Rs = np.full((take.n_frames, 3, 3), np.nan)
    Rs[good_truth] = quat_to_rotmat(truth[good_truth, 3:])
    for f in range(take.n_frames):
        lo, hi = bounds[f], bounds[f + 1]
        if hi - lo < min_planes or not good_truth[f]:
            continue
        r = rows[lo:hi]
        cov = pose_crlb(obs.normal[r], pts[lo:hi], obs.sigma[r], Rs[f], truth[f, :3])
        if np.all(np.isfinite(cov)):
            trans[f], rot[f] = pose_bounds(cov)
    ok = np.isfinite(trans)
    return {
        "translation_mm": float(np.sqrt(np.mean(trans[ok] ** 2)) * 1e3) if ok.any() else float("nan"),
        "rotation_deg": float(np.degrees(np.sqrt(np.mean(rot[ok] ** 2)))) if ok.any() else float("nan"),
        "frames": int(ok.sum()),
        "per_frame_translation_m": trans,
        "per_frame_rotation_rad": rot,
    }
