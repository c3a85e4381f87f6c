"""Whole-take passes over a smoothed take's values (pure: gtsam + numpy + numba): output and prior conflicts.

:func:`record_frames` is the vectorised twin of calling :func:`graphmocap.engine.graph.record_frame` frame
by frame, :func:`frame_conflicts` of calling :func:`graphmocap.engine.graph.prior_conflict` frame by frame
(the references, equal to rounding; tested). Every pose is read from the optimised ``gtsam.Values`` at
once (``gtsam.utilities.extractPose3``), the quaternions are computed the way GTSAM's ``Rot3.toQuaternion``
does (Eigen's), and the plane residuals of all frames are computed over the stacked planes in one compiled
loop. Frames with strobed planes (evaluated at their own times on the body twist) keep the per-frame function
in the output.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import CONFLICT_DELTA_CHI2, STROBE_TOL_S, V, frame_diagnostics
from graphmocap.factors.kernels import kernel_split
from graphmocap.perframe._kernels import quaternion_rows

__all__ = [
    "rotation_quaternions",
    "pose_rows",
    "plane_residuals_by_frame",
    "span_poses",
    "record_frames",
    "frame_conflicts",
]


def rotation_quaternions(R: np.ndarray) -> np.ndarray:
    """(K, 4) ``[qx, qy, qz, qw]`` (``qw ≥ 0``) of (K, 3, 3) rotation matrices, as GTSAM's ``Rot3.toQuaternion``.

    The kernel of :func:`graphmocap.engine.graph.pose_to_row` (Eigen's conversion), over every frame at once.
    """
    m = np.ascontiguousarray(np.asarray(R, float).reshape(-1, 3, 3))
    q = np.empty((m.shape[0], 4))
    quaternion_rows(m, q)
    return q


def pose_rows(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K, 7) ``[tx, ty, tz, qx, qy, qz, qw]`` of (K, 3, 3) rotations and (K, 3) translations (m)."""
    out = np.empty((len(t), 7))
    out[:, :3] = t
    out[:, 3:] = rotation_quaternions(R)
    return out


@njit(cache=True)
def _residual(nrm, off, X, p, R, t, f):
    """``r = n·(R_f X + t_f) − d`` (m) of plane ``p`` at the pose of frame ``f``."""
    e = 0.0
    for a in range(3):
        e += nrm[p, a] * (R[f, a, 0] * X[p, 0] + R[f, a, 1] * X[p, 1] + R[f, a, 2] * X[p, 2] + t[f, a])
    return e - off[p]


@njit(cache=True)
def _residuals(nrm, off, X, bounds, R, t, out):
    """Residuals (m) of every plane, with the pose of its frame ``f`` (rows ``bounds[f]:bounds[f + 1]``)."""
    for f in range(bounds.shape[0] - 1):
        for p in range(bounds[f], bounds[f + 1]):
            out[p] = _residual(nrm, off, X, p, R, t, f)


@njit(cache=True)
def _used_sums(r, flagged, bounds, n_flag, ss):
    """Per frame: flagged planes, and ``Σ r²`` over the others."""
    for f in range(bounds.shape[0] - 1):
        nf = 0
        acc = 0.0
        for p in range(bounds[f], bounds[f + 1]):
            if flagged[p]:
                nf += 1
            else:
                acc += r[p] * r[p]
        n_flag[f] = nf
        ss[f] = acc


@njit(cache=True)
def _conflict_sums(nrm, off, X, sig, times, bounds, frame_times, tol, R, t, R_own, t_own, n_at, chi2, chi2_own):
    """Per frame, over the planes measured at the frame time: their number, and ``Σ u²``, ``Σ u_own²`` over those
    that are inliers of the own optimum (``|u_own| < 5``), ``u = r/σ`` at the pose and at the own optimum."""
    for f in range(bounds.shape[0] - 1):
        n = 0
        c = 0.0
        c_own = 0.0
        for p in range(bounds[f], bounds[f + 1]):
            if times[p] > frame_times[f] + tol:
                continue  # strobed: measured after the frame time
            n += 1
            u_own = _residual(nrm, off, X, p, R_own, t_own, f) / sig[p]
            if abs(u_own) < 5.0:
                u = _residual(nrm, off, X, p, R, t, f) / sig[p]
                c += u * u
                c_own += u_own * u_own
        n_at[f] = n
        chi2[f] = c
        chi2_own[f] = c_own


def _span_arrays(frames: BodyFrames, first: int, last: int):
    """The planes of frames ``first..last`` as contiguous arrays, and their row bounds from 0."""
    planes, bounds = frames.all_planes(), frames.bounds
    a, b = bounds[first], bounds[last + 1]
    c = np.ascontiguousarray
    return (
        c(planes.normals[a:b], float), c(planes.offsets[a:b], float), c(planes.points[a:b], float),
        c(planes.sigmas[a:b], float), c(planes.times[a:b], float), c(bounds[first : last + 2] - a, np.int64),
    )  # fmt: skip


def plane_residuals_by_frame(frames: BodyFrames, R: np.ndarray, t: np.ndarray, first: int, last: int) -> np.ndarray:
    """Residuals (m) of the planes of frames ``first..last`` (rows ``bounds[first]:bounds[last + 1]``) at poses
    ``R`` (K, 3, 3), ``t`` (K, 3), one per frame of the span."""
    nrm, off, X, _, _, bounds = _span_arrays(frames, first, last)
    out = np.empty(off.shape[0])
    _residuals(nrm, off, X, bounds, np.ascontiguousarray(R, float), np.ascontiguousarray(t, float), out)
    return out


def span_poses(values: gtsam.Values, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3, 3) rotations and (K, 3) translations (m) of the poses ``X(first..last)``, the only poses in ``values``
    (but for the batch's tail state ``X(last + 1)``, which carries the last frame's strobed planes)."""
    M = gtsam.utilities.extractPose3(values)  # (K, 12): R row by row, then t; keys in order = frames
    K = last - first + 1
    if M.shape[0] not in (K, K + 1):
        raise ValueError(f"values hold {M.shape[0]} poses, the span {first}..{last} has {K} frames")
    return M[:K, :9].reshape(K, 3, 3), M[:K, 9:]


def record_frames(track, frames: BodyFrames, values: gtsam.Values, first: int, last: int, cfg: SmootherConfig) -> None:
    """Write the poses of ``values`` (keys ``X(first..last)``, ``V(·)``) and the plane diagnostics into ``track``.

    The same as :func:`graphmocap.engine.graph.record_frame` for every frame ``k`` of the span, in frame
    order (poses, ``planes_used``/``planes_rejected``/``residual_rms_m``, ``solved`` → ``predicted`` where
    the flagged planes outnumber the used ones, the ``flagged`` list).
    """
    R, t = span_poses(values, first, last)
    K = last - first + 1
    span = slice(first, last + 1)
    rows = pose_rows(R, t)
    track.position[span] = rows[:, :3]
    track.quat[span] = rows[:, 3:]
    planes, bounds = frames.all_planes(), frames.bounds
    a, b = bounds[first], bounds[last + 1]
    counts = np.diff(bounds[first : last + 2])
    r = plane_residuals_by_frame(frames, R, t, first, last)
    sig = planes.sigmas[a:b]
    weight = kernel_split(cfg.kernel, cfg.kernel_param)[1]  # (the weight alone: no loss evaluated)
    flagged = weight(r / sig) < cfg.flag_weight
    n_flag, ss = np.empty(K, np.int64), np.empty(K)
    _used_sums(r, flagged, np.ascontiguousarray(bounds[first : last + 2] - a, np.int64), n_flag, ss)
    n_used = counts - n_flag
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(n_used > 0, np.sqrt(ss / np.maximum(n_used, 1)), np.nan)  # RMS of the used planes
    # strobed frames: their planes are evaluated at their own times on the twist (the per-frame function)
    off_time = np.abs(planes.times[a:b] - np.repeat(frames.frame_times[span], counts)) > STROBE_TOL_S
    strobed = np.unique(np.searchsorted(bounds[first : last + 2] - a, np.flatnonzero(off_time), side="right") - 1)
    for i in strobed:
        k = first + int(i)
        fp = frames[k]
        pose = gtsam.Pose3(gtsam.Rot3(R[i]), t[i])
        n_used[i], n_flag[i], rms[i], fl = frame_diagnostics(pose, fp, cfg, values.atVector(V(k)))
        flagged[bounds[k] - a : bounds[k + 1] - a] = fl
    track.planes_used[span] = n_used
    track.planes_rejected[span] = n_flag
    track.residual_rms_m[span] = rms
    st = track.status[span]
    st[(st == "solved") & (n_flag > n_used)] = "predicted"
    sel = np.flatnonzero(flagged)
    if sel.size:
        frame_of = first + np.searchsorted(bounds[first : last + 2] - a, sel, side="right") - 1  # frame of each
        cams, marks = planes.cameras[a:b][sel], planes.markers[a:b][sel]
        track.flagged.extend(zip(frame_of.tolist(), cams.tolist(), marks.tolist(), strict=True))


def frame_conflicts(
    frames: BodyFrames, values: gtsam.Values, first: int, last: int, status: np.ndarray, own: list, min_planes: int
) -> np.ndarray:
    """(F,) bool: :func:`graphmocap.engine.graph.prior_conflict` of every ``solved`` frame of the span, at once.

    Frame ``k`` is tested (as :func:`graphmocap.engine.batch.prior_conflicts` does) when it is ``solved``, has
    an own optimum ``own[k]`` and at least ``min_planes`` planes measured at the frame time; over those planes
    that are inliers of the own optimum (``|u_own| < 5``), ``Σ u² − Σ u_own² > CONFLICT_DELTA_CHI2`` with the
    whitened residuals ``u = r/σ`` at the smoothed pose of ``values`` and at the own optimum.
    """
    out = np.zeros(frames.n_frames, bool)
    R, t = span_poses(values, first, last)
    K = last - first + 1
    has_own = np.array([own[k] is not None for k in range(first, last + 1)])
    M_own = np.tile(np.eye(4), (K, 1, 1))
    if has_own.any():
        M_own[has_own] = np.array([own[k].matrix() for k in range(first, last + 1) if own[k] is not None])
    nrm, off, X, sig, times, bounds = _span_arrays(frames, first, last)
    n_at, chi2, chi2_own = np.empty(K, np.int64), np.empty(K), np.empty(K)
    _conflict_sums(
        nrm, off, X, sig, times, bounds, np.ascontiguousarray(frames.frame_times[first : last + 1], float),
        STROBE_TOL_S, np.ascontiguousarray(R), np.ascontiguousarray(t), np.ascontiguousarray(M_own[:, :3, :3]),
        np.ascontiguousarray(M_own[:, :3, 3]), n_at, chi2, chi2_own,
    )  # fmt: skip
    tested = (status[first : last + 1] == "solved") & has_own & (n_at >= min_planes)
    out[first : last + 1] = tested & (chi2 - chi2_own > CONFLICT_DELTA_CHI2)  # Δχ² over the own inliers
    return out
