"""Frames whose planes are present but fix the pose only poorly: the ``weak`` status (pure numpy).

A frame is ``solved`` when its own planes fix the pose. Some such frames fix it only weakly: every plane of a
one-station Lighthouse LH2 frame passes through the one station centre, so only the body's own size fixes the
range (measured on ``tracker-bad-tracking``: a depth std of 38–58 mm against 1.4 mm with two stations). The
measure is the Cramér–Rao bound of the frame's position from its own planes at the estimated pose
(:func:`graphmocap.core.crlb.pose_crlb`, the declared plane sigmas, the planes the method did not flag as
outliers): the std along the worst direction, ``σ_max = sqrt(λ_max(Σ_vv))`` (m), with ``Σ_vv`` the position
block of ``(JᵀWJ)⁻¹`` (body frame; its eigenvalues are those of the world-frame position covariance
``R Σ_vv Rᵀ``). A ``solved`` frame with ``σ_max > weak_std_m`` (or a singular information matrix) becomes
``weak``; other statuses are left as they are.
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, skew
from graphmocap.core.model import RigidBody, Take
from graphmocap.core.result import BodyTrack, TrackResult

__all__ = ["DEFAULT_WEAK_STD_M", "frame_position_std", "mark_weak", "mark_weak_result"]

#: Default ``status.weak_std_m`` (m). On the shared Lighthouse recordings (baseline, plane sigmas of the
#: calibration loop's last pass) one-station LH2 frames of the VIVE tracker have 34–830 mm (median 45–56), of
#: the Knuckles of lh2_test_cal 6.3–89 mm, of the Index headset 5.4–5.8 mm, against two-station frames of
#: median 0.6–2.2 mm; the solved frames of the twelve shipped scenarios at most 0.45 mm (docs/lighthouse.md,
#: "the weak status").
DEFAULT_WEAK_STD_M = 0.005

#: Rows per chunk of the (rows, 6, 6) outer products (memory: 288 B per row).
_CHUNK = 200_000


def frame_position_std(
    normals: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray,
    frame: np.ndarray,
    quat: np.ndarray,
) -> np.ndarray:
    """Per frame, the position std along its worst direction from the frame's own planes (CRLB).

    Parameters
    ----------
    normals : (N, 3) unit plane normals (world)
    points_body : (N, 3) body-frame point of each plane's marker (m)
    sigmas : (N,) plane-distance std (m)
    frame : (N,) int frame index of each plane, in ``[0, F)``
    quat : (F, 4) ``[qx, qy, qz, qw]`` of each frame's estimated rotation (body → world); NaN: no pose

    Returns
    -------
    (F,) ``sqrt(λ_max(Σ_vv))`` (m); ``inf`` where the frame's information matrix is singular (fewer than 6
    planes, or a degenerate geometry), NaN where the frame has no pose or a non-finite information (hostile
    sigmas such as 5e-324 m): not judged.
    """
    n_frames = quat.shape[0]
    info = np.zeros((n_frames, 6, 6))
    have = np.all(np.isfinite(quat), axis=1)
    R_all = np.full((n_frames, 3, 3), np.nan)
    if have.any():
        R_all[have] = quat_to_rotmat(quat[have])
    frame = np.asarray(frame, np.int64)
    keep = have[frame] & np.isfinite(sigmas) & (sigmas > 0)
    n, X, s, fr = normals[keep], points_body[keep], sigmas[keep], frame[keep]
    with np.errstate(all="ignore"):  # (hostile sigmas, e.g. 5e-324: such a frame's information is not finite)
        for a in range(0, fr.size, _CHUNK):
            b = slice(a, a + _CHUNK)
            nR = np.einsum("ni,nij->nj", n[b], R_all[fr[b]])  # rows n_iᵀ R
            J = np.concatenate([-np.einsum("ni,nij->nj", nR, skew(X[b])), nR], axis=1)  # J_i = n_iᵀ[R(−[X_i]×), R]
            Jw = J / s[b, None] ** 2
            np.add.at(info, fr[b], Jw[:, :, None] * J[:, None, :])  # Σ J_iᵀ J_i / σ_i²
    out = np.full(n_frames, np.nan)
    idx = np.flatnonzero(have & np.isfinite(info).all(axis=(1, 2)))
    if idx.size == 0:
        return out
    A = info[idx]
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(A)
        good = np.isfinite(cond) & (cond < 1e14)
        out[idx[~good]] = np.inf
        if good.any():
            cov = np.linalg.inv(A[good])
            lam = np.linalg.eigvalsh(cov[:, 3:, 3:])[:, -1]  # largest eigenvalue of Σ_vv
            out[idx[good]] = np.sqrt(np.maximum(lam, 0.0))  # σ_max = √λ_max
    return out


def _body_rows(take: Take, body: RigidBody, track: BodyTrack) -> np.ndarray:
    """Observation rows of ``body``'s markers, without the planes ``track`` flagged as outliers."""
    obs = take.observations
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids) & (obs.frame >= 0) & (obs.frame < track.n_frames))
    if track.flagged and rows.size:
        flagged = np.array(track.flagged, np.int64).reshape(-1, 3)
        key = lambda f, c, m: (f * (1 << 20) + c) * (1 << 20) + m  # noqa: E731  (frame, camera, marker) → one int
        bad = np.isin(key(obs.frame[rows], obs.camera[rows], obs.marker[rows]), key(*flagged.T))
        rows = rows[~bad]
    return rows


def mark_weak(take: Take, body: RigidBody, track: BodyTrack, weak_std_m: float = DEFAULT_WEAK_STD_M) -> np.ndarray:
    """Turn ``track``'s ``solved`` frames whose position std (module docstring) exceeds ``weak_std_m`` into
    ``weak``, in place.

    Returns
    -------
    (F,) the measure ``σ_max`` (m) of every frame (NaN without a pose, inf where singular)
    """
    obs = take.observations
    rows = _body_rows(take, body, track)
    std = frame_position_std(
        obs.normal[rows],
        body.points[body.index_of(obs.marker[rows])],
        obs.sigma[rows],
        obs.frame[rows],
        np.where(track.valid[:, None], track.quat, np.nan),
    )
    with np.errstate(invalid="ignore"):
        weak = (track.status == "solved") & (std > weak_std_m)  # (inf: singular, weak; NaN: not judged)
    track.status[weak] = "weak"
    return std


def mark_weak_result(take: Take, result: TrackResult, weak_std_m: float = DEFAULT_WEAK_STD_M) -> TrackResult:
    """:func:`mark_weak` on every body track of ``result`` (in place); ``info["weak_frames"]``: per body count."""
    if not (np.isfinite(weak_std_m) and weak_std_m > 0):
        raise ValueError(f"status setting weak_std_m must be a positive length (m), got {weak_std_m}")
    counts = {}
    for body in take.bodies:
        tr = result.tracks.get(body.name)
        if tr is not None:
            mark_weak(take, body, tr, weak_std_m)
            counts[body.name] = int(np.sum(tr.status == "weak"))
    result.info = dict(result.info)
    result.info["weak_frames"] = counts
    result.info["weak_std_m"] = float(weak_std_m)
    return result
