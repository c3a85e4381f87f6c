"""Pose error metrics against ground truth (pure numpy).

Poses are (F, 7) rows ``[tx, ty, tz, qx, qy, qz, qw]`` (m, unit quaternion body → world).
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, relative_twist
from graphmocap.core.result import BodyTrack

__all__ = ["pose_errors", "summarize", "nees", "crlb_ratios", "crlb_ratio_stats", "EFFICIENCY_LIMITS", "jitter"]


def pose_errors(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame translation error (m) and rotation error angle (rad).

    Parameters
    ----------
    est, truth : (F, 7) poses; NaN rows (either side) give NaN errors

    Returns
    -------
    trans_err_m : (F,) ``|t_est − t_true|``
    rot_err_rad : (F,) angle of ``R_trueᵀ R_est`` in [0, π]
    """
    est = np.asarray(est, float).reshape(-1, 7)
    truth = np.asarray(truth, float).reshape(-1, 7)
    te = np.linalg.norm(est[:, :3] - truth[:, :3], axis=1)
    qe = est[:, 3:] / np.linalg.norm(est[:, 3:], axis=1, keepdims=True)
    qt = truth[:, 3:] / np.linalg.norm(truth[:, 3:], axis=1, keepdims=True)
    # q_rel = conj(q_t) ⊗ q_e; angle = 2 atan2(|v|, |w|) (sign-invariant, accurate for small angles)
    xt, yt, zt, wt = -qt[:, 0], -qt[:, 1], -qt[:, 2], qt[:, 3]
    xe, ye, ze, we = qe[:, 0], qe[:, 1], qe[:, 2], qe[:, 3]
    w = wt * we - xt * xe - yt * ye - zt * ze
    x = wt * xe + xt * we + yt * ze - zt * ye
    y = wt * ye - xt * ze + yt * we + zt * xe
    z = wt * ze + xt * ye - yt * xe + zt * we
    re = 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))
    return te, re


def summarize(track: BodyTrack, truth: np.ndarray) -> dict:
    """Error statistics of a track against (F, 7) truth.

    Frames evaluated: those with a finite truth row and an estimate (status != ``failed``).

    Returns
    -------
    dict with ``rmse_translation_mm``, ``median_translation_mm``, ``p95_translation_mm``,
    ``max_translation_mm``, ``rmse_rotation_deg``, ``median_rotation_deg``, ``p95_rotation_deg``,
    ``max_rotation_deg``, ``failed_frames`` (count of status ``failed`` over all frames) and ``frames``
    (frames evaluated). Statistics are NaN when no frame is evaluated.
    """
    truth = np.asarray(truth, float).reshape(-1, 7)
    if truth.shape[0] != track.n_frames:
        raise ValueError(f"truth has {truth.shape[0]} frames, track {track.n_frames}")
    est = np.concatenate([track.position, track.quat], axis=1)
    ok = np.all(np.isfinite(truth), axis=1) & np.all(np.isfinite(est), axis=1) & (track.status != "failed")
    te, re = pose_errors(est[ok], truth[ok])
    te_mm = te * 1e3
    re_deg = np.degrees(re)

    def stats(v: np.ndarray, name: str, unit: str) -> dict:
        if v.size == 0:
            nan = float("nan")
            return {f"rmse_{name}_{unit}": nan, f"median_{name}_{unit}": nan, f"p95_{name}_{unit}": nan,
                    f"max_{name}_{unit}": nan}  # fmt: skip
        return {
            f"rmse_{name}_{unit}": float(np.sqrt(np.mean(v**2))),
            f"median_{name}_{unit}": float(np.median(v)),
            f"p95_{name}_{unit}": float(np.percentile(v, 95)),
            f"max_{name}_{unit}": float(np.max(v)),
        }

    out = {}
    out.update(stats(te_mm, "translation", "mm"))
    out.update(stats(re_deg, "rotation", "deg"))
    out["failed_frames"] = int(np.sum(track.status == "failed"))
    out["frames"] = int(ok.sum())
    return out


def nees(track: BodyTrack, truth: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``ξᵀ Σ⁻¹ ξ`` per frame (NaN where not evaluable).

    ``ξ = [ω, v]`` is the error of the estimate in its own body frame, the tangent order and frame of
    ``track.covariance`` (GTSAM's right perturbation ``T_true ≈ T_est·Exp(ξ)``):
    ``ω = Log(R_estᵀ R_true)``, ``v = R_estᵀ (t_true − t_est)`` (first order in ξ). For an honest
    covariance the mean over frames is 6 (the pose has six degrees of freedom).

    Parameters
    ----------
    track : BodyTrack with ``covariance`` (F, 6, 6)
    truth : (F, 7) ``[tx, ty, tz, qx, qy, qz, qw]``

    Returns
    -------
    (F,) array
    """
    if track.covariance is None:
        raise ValueError(f"track of {track.body!r} has no covariance")
    truth = np.asarray(truth, float).reshape(-1, 7)
    out = np.full(track.n_frames, np.nan)
    est = np.concatenate([track.position, track.quat], axis=1)
    cov = track.covariance
    ok = (
        np.all(np.isfinite(truth), axis=1)
        & np.all(np.isfinite(est), axis=1)
        & np.all(np.isfinite(cov.reshape(track.n_frames, -1)), axis=1)
        & (track.status != "failed")
    )
    if not ok.any():
        return out
    Re = quat_to_rotmat(est[ok, 3:])
    Rt = quat_to_rotmat(truth[ok, 3:])
    xi = relative_twist(Re, est[ok, :3], Rt, truth[ok, :3])  # ξ = [Log(R_estᵀ R_true), R_estᵀ (t_true − t_est)]
    out[ok] = np.einsum("fi,fi->f", xi, np.linalg.solve(cov[ok], xi[..., None])[..., 0])  # ξᵀ Σ⁻¹ ξ
    return out


#: Ratio limits counted by :func:`crlb_ratio_stats` (``frames_over_5x``, ``frames_over_20x``).
EFFICIENCY_LIMITS = (5.0, 20.0)


def crlb_ratios(track: BodyTrack, truth: np.ndarray, bound_m: np.ndarray) -> np.ndarray:
    """Per-frame efficiency ``|t_est − t_true| / sqrt(tr Σ_tt)`` against the frame's own CRLB.

    Parameters
    ----------
    track : BodyTrack
    truth : (F, 7) true poses
    bound_m : (F,) per-frame translation bound ``sqrt(tr Σ_tt)`` (m) from the frame's own planes at the
        true pose (:func:`graphmocap.core.crlb.frame_crlb`), NaN where they do not bound the pose

    Returns
    -------
    (F,) ratio; NaN where the frame is not bounded, has no truth or no estimate (status ``failed``)
    """
    te, _ = pose_errors(np.concatenate([track.position, track.quat], axis=1), truth)
    ok = np.isfinite(te) & np.isfinite(bound_m) & (bound_m > 0) & (track.status != "failed")
    out = np.full(track.n_frames, np.nan)
    out[ok] = te[ok] / bound_m[ok]
    return out


def crlb_ratio_stats(track: BodyTrack, truth: np.ndarray, bound_m: np.ndarray) -> dict:
    """Efficiency statistics over the frames whose own planes bound the pose (see :func:`crlb_ratios`).

    Returns
    -------
    dict with ``crlb_ratio_median``, ``crlb_ratio_p99``, ``crlb_ratio_max`` (NaN without a bounded frame),
    ``frames_over_5x``, ``frames_over_20x``, ``crlb_frames`` (bounded frames evaluated) and, over the frames the
    method reports ``solved``, ``solved_crlb_ratio_max`` and ``solved_frames_over_20x``.
    """
    r = crlb_ratios(track, truth, bound_m)
    ok = np.isfinite(r)
    v = r[ok]
    nan = float("nan")
    out = {
        "crlb_ratio_median": float(np.median(v)) if v.size else nan,
        "crlb_ratio_p99": float(np.percentile(v, 99)) if v.size else nan,
        "crlb_ratio_max": float(v.max()) if v.size else nan,
    }
    for lim in EFFICIENCY_LIMITS:
        out[f"frames_over_{lim:g}x"] = int(np.count_nonzero(v > lim))
    out["crlb_frames"] = int(v.size)
    solved = r[ok & (track.status == "solved")]
    out["solved_crlb_ratio_max"] = float(solved.max()) if solved.size else nan
    out["solved_frames_over_20x"] = int(np.count_nonzero(solved > EFFICIENCY_LIMITS[1]))
    return out


def jitter(times: np.ndarray, position: np.ndarray, quat: np.ndarray, fraction: float = 0.6) -> dict:
    """Stationary jitter of a pose series over the last ``fraction`` of its own time span.

    Parameters
    ----------
    times : (F,) s
    position : (F, 3) m (NaN rows: no pose, skipped)
    quat : (F, 4) ``[qx, qy, qz, qw]``
    fraction : the window is ``t ≥ t_end − fraction·(t_end − t_start)`` over the rows with a pose

    Returns
    -------
    ``position_rms_mm`` (RMS distance from the mean position), ``rotation_rms_deg`` (RMS angle from the
    mean orientation: the normalised sign-aligned quaternion mean), ``frames``; NaN with no frame.
    """
    times = np.asarray(times, float).reshape(-1)
    position = np.asarray(position, float).reshape(-1, 3)
    quat = np.asarray(quat, float).reshape(-1, 4)
    ok = np.isfinite(times) & np.all(np.isfinite(position), axis=1) & np.all(np.isfinite(quat), axis=1)
    if not ok.any():
        return {"position_rms_mm": float("nan"), "rotation_rms_deg": float("nan"), "frames": 0}
    t0, t1 = times[ok].min(), times[ok].max()
    ok &= times >= t1 - fraction * (t1 - t0)
    p, q = position[ok], quat[ok] / np.linalg.norm(quat[ok], axis=1, keepdims=True)
    d = np.linalg.norm(p - p.mean(axis=0), axis=1)
    q = q * np.where(q @ q[0] < 0, -1.0, 1.0)[:, None]  # one hemisphere
    qm = q.mean(axis=0)
    qm /= np.linalg.norm(qm)
    _, ang = pose_errors(np.c_[p, q], np.c_[p, np.broadcast_to(qm, q.shape)])
    return {
        "position_rms_mm": float(np.sqrt(np.mean(d * d)) * 1e3),  # √(Σ|p − p̄|²/n)
        "rotation_rms_deg": float(np.rad2deg(np.sqrt(np.mean(ang * ang)))),
        "frames": int(ok.sum()),
    }
