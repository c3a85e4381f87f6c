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

__all__ = ["pose_crlb", "pose_bounds", "frame_crlb", "crlb_summary", "crlb_rms", "frame_bounds"]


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


def frame_crlb(take: Take, body: RigidBody | str, min_planes: int = 6, *, rig_noise: bool = True) -> dict:
    """Per-frame CRLB of ``body`` in ``take`` at the true poses, from each frame's own planes.

    Uses the planes whose reported marker is on the body, excluding rows listed in
    ``take.meta['wrong_id_rows']`` (corrupted IDs). With ``rig_noise`` and a rig in the take, a plane's
    sigma is its camera's reading noise mapped to a distance at the *true* marker position,
    ``σ = σ_u q_z / (f √(1 + a²))`` (:meth:`~graphmocap.core.model.LinearCamera.plane_sigma`), so the bound
    does not depend on what the take file reports; where a camera's reading noise is zero or the take
    has no rig, the reported ``take.observations.sigma`` is used (rows with a non-finite sigma are skipped).

    A frame counts as bounded by its own planes when it has at least ``min_planes`` such planes, truth,
    and a rank-6 (well-conditioned) information matrix at the true pose.

    Returns
    -------
    dict with ``translation_m`` and ``rotation_rad``: (F,) arrays ``sqrt(tr Σ_tt)`` (m) and
    ``sqrt(tr Σ_ωω)`` (rad), NaN where the frame is not bounded.
    """
    b = take.body(body) if isinstance(body, str) else body
    truth = take.truth.get(b.name)
    if truth is None:
        raise KeyError(f"no truth for body {b.name!r}")
    obs = take.observations
    keep = np.isin(obs.marker, b.marker_ids)
    wrong = take.meta.get("wrong_id_rows")
    if wrong is not None and len(wrong):
        keep[np.asarray(wrong, np.int64)] = False
    good_truth = np.all(np.isfinite(truth), axis=1)
    keep &= good_truth[np.clip(obs.frame, 0, take.n_frames - 1)] & (obs.frame < take.n_frames)
    rows = np.flatnonzero(keep)
    frame = obs.frame[rows]
    pts = b.points[b.index_of(obs.marker[rows])]
    Rs = np.full((take.n_frames, 3, 3), np.nan)
    Rs[good_truth] = quat_to_rotmat(truth[good_truth, 3:])
    sig = np.array(obs.sigma[rows], float)
    if rig_noise and take.rig is not None:
        p_true = np.einsum("nab,nb->na", Rs[frame], pts) + truth[frame, :3]  # p = R X + t at the true pose
        cam_of = obs.camera[rows]
        for cam in take.rig.cameras:
            m = cam_of == cam.id
            if cam.noise_px > 0 and m.any():
                sig[m] = cam.plane_sigma(p_true[m])
    ok_sig = np.isfinite(sig) & (sig > 0)
    rows, frame, pts, sig = rows[ok_sig], frame[ok_sig], pts[ok_sig], sig[ok_sig]
    bounds = np.searchsorted(frame, np.arange(take.n_frames + 1))
    trans = np.full(take.n_frames, np.nan)
    rot = np.full(take.n_frames, np.nan)
    for f in np.flatnonzero(np.diff(bounds) >= min_planes):
        lo, hi = bounds[f], bounds[f + 1]
        cov = pose_crlb(obs.normal[rows[lo:hi]], pts[lo:hi], sig[lo:hi], Rs[f], truth[f, :3])
        if np.all(np.isfinite(cov)):
            trans[f], rot[f] = pose_bounds(cov)
    return {"translation_m": trans, "rotation_rad": rot}


def crlb_summary(per_frame: dict) -> dict:
    """RMS over the bounded frames of a :func:`frame_crlb` result.

    Returns
    -------
    dict with ``translation_mm`` (RMS of ``sqrt(tr Σ_tt)``), ``rotation_deg`` (RMS of ``sqrt(tr Σ_ωω)``),
    ``frames`` (frames bounded) and ``per_frame_translation_m``, ``per_frame_rotation_rad`` ((F,) arrays, NaN
    where the frame is not bounded by its own planes).
    """
    trans, rot = per_frame["translation_m"], per_frame["rotation_rad"]
    ok = np.isfinite(trans)
    return {
        "translation_mm": float(np.sqrt(np.mean(trans[ok] ** 2)) * 1e3) if ok.any() else float("nan"),
        "rotation_deg": float(np.degrees(np.sqrt(np.mean(rot[ok] ** 2)))) if ok.any() else float("nan"),
        "frames": int(ok.sum()),
        "per_frame_translation_m": trans,
        "per_frame_rotation_rad": rot,
    }


def crlb_rms(take: Take, body: RigidBody | str, min_planes: int = 6) -> dict:
    """RMS over frames of the per-frame CRLB of ``body`` in ``take`` at the true poses (:func:`frame_crlb`,
    :func:`crlb_summary`)."""
    return crlb_summary(frame_crlb(take, body, min_planes))


def frame_bounds(take: Take, body: str) -> dict | None:
    """Per-frame CRLB of ``body`` at the true poses, from the rig's reading noise
    (:func:`graphmocap.core.crlb.frame_crlb`: ``translation_m``, ``rotation_rad``, (F,) arrays, NaN where the
    frame's own planes do not bound the pose); ``None`` when the take has no truth or no plane sigma at all."""
    if body not in take.truth:
        return None
    if take.rig is None and not np.isfinite(take.observations.sigma).any():
        return None
    return frame_crlb(take, body)
