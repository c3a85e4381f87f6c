"""Pose error metrics against ground truth (pure numpy).

Poses are (F, 7) rows ``[tx, ty, tz, qx, qy, qz, qw]`` (m, unit quaternion body → world).
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.result import BodyTrack

__all__ = ["pose_errors", "summarize"]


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
