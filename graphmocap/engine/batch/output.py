"""Whole-take passes over a body's frames (pure: gtsam + numpy + numba): output, prior conflicts, unit weight.

:func:`record_frames` is the vectorised twin of calling :func:`graphmocap.engine.graph.record_frame` frame
by frame, :func:`frame_conflicts` of calling :func:`graphmocap.engine.graph.prior_conflict` frame by frame,
:func:`frame_inlier_chi2` of the per-frame sums of :func:`graphmocap.engine.noise.variance_of_unit_weight`
(the references, equal to rounding; tested). Every pose is read from the optimised ``gtsam.Values`` at
once (``gtsam.utilities.extractPose3``), the quaternions are computed the way GTSAM's ``Rot3.toQuaternion``
does (Eigen's), and every frame's planes are visited in one compiled loop over the stacked planes (the
output's through :func:`graphmocap.perframe.robust.plane_diagnostics`, the function ``record_frame`` calls).
Frames with strobed planes (evaluated at their own times on the body twist) keep the per-frame function
in the output.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from graphmocap.engine.chain import chain_marginal_covariances
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames, plane_residual, span_arrays, strobed_frames
from graphmocap.engine.graph import (
    CONFLICT_DELTA_CHI2,
    STROBE_TOL_S,
    V,
    frame_diagnostics,
    pose_rows,
    strobe_split,
    strobed_whitened_residuals,
)
from graphmocap.engine.graph import X as X_KEY
from graphmocap.perframe.robust import KERNEL_IDS, plane_diagnostics

__all__ = [
    "span_poses",
    "record_frames",
    "frame_conflicts",
    "whitened_residuals",
    "batch_marginals",
]


@njit(cache=True)
def _diagnostics(
    nrm, off, X, sig, times, bounds, frame_times, R, t, kid, k, flag_weight, tol, flagged, used, n_flag, rms
):
    """:func:`~graphmocap.perframe.robust.plane_diagnostics` of every frame ``f`` (rows ``bounds[f]:bounds[f + 1]``)
    at its pose; a strobed frame gets ``used = -1`` (the caller's general path)."""
    for f in range(bounds.shape[0] - 1):
        a, b = bounds[f], bounds[f + 1]
        used[f], n_flag[f], rms[f] = plane_diagnostics(
            nrm[a:b], off[a:b], X[a:b], sig[a:b], R[f], t[f], kid, k, flag_weight, flagged[a:b], times[a:b],
            frame_times[f], tol,
        )  # fmt: skip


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
            u_own = plane_residual(nrm, off, X, p, R_own, t_own, f) / sig[p]
            if abs(u_own) < 5.0:
                u = plane_residual(nrm, off, X, p, R, t, f) / sig[p]
                c += u * u
                c_own += u_own * u_own
        n_at[f] = n
        chi2[f] = c
        chi2_own[f] = c_own


@njit(cache=True)
def _whitened(nrm, off, X, sig, bounds, R, t, u):
    """``u = r/σ`` of every plane of every frame ``f`` (rows ``bounds[f]:bounds[f + 1]``) at the frame's pose."""
    for f in range(bounds.shape[0] - 1):
        for p in range(bounds[f], bounds[f + 1]):
            u[p] = plane_residual(nrm, off, X, p, R, t, f) / sig[p]


def whitened_residuals(
    frames: BodyFrames, values: gtsam.Values, first: int, last: int, cfg: SmootherConfig
) -> np.ndarray:
    """(P,) whitened residuals ``u = r/σ`` of every plane (rows of ``frames.all_planes()``) at the solution ``values``.

    Planes of frames outside ``first..last`` get NaN. A strobed plane (with ``cfg.strobe_interpolation``) is
    evaluated where the batch graph puts it: on the WNOA interpolation between its frame's state and the next
    (after the last frame: the tail state ``X(last + 1)``), through the graph's own factor
    (:func:`graphmocap.engine.graph.interpolated_plane_factor`, unweighted).
    """
    R, t = span_poses(values, first, last)
    nrm, off, X, sig, _, rows_of = span_arrays(frames, first, last)
    u_span = np.empty(off.shape[0])
    _whitened(nrm, off, X, sig, rows_of, np.ascontiguousarray(R), np.ascontiguousarray(t), u_span)
    bounds, times = frames.bounds, frames.frame_times
    strobed = first + np.flatnonzero(strobed_frames(frames)[first : last + 1]) if cfg.strobe_interpolation else []
    for k in strobed:
        fp = frames[k]
        _, later = strobe_split(fp)
        if k == last and (k == first or not values.exists(X_KEY(k + 1))):
            continue  # timing ignored by the graph (a one-frame span), or no tail state: on the frame's pose
        t_next = times[k + 1] if k < last else times[k] + (times[k] - times[k - 1])
        u_span[bounds[k] - bounds[first] + np.flatnonzero(later)] = strobed_whitened_residuals(
            k, k + 1, t_next, fp, values, cfg
        )
    u = np.full(bounds[-1], np.nan)
    u[bounds[first] : bounds[last + 1]] = u_span
    return u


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
    a = bounds[first]
    nrm, off, X, sig, times, rows_of = span_arrays(frames, first, last)
    flagged = np.zeros(off.shape[0], np.bool_)
    n_used, n_flag, rms = np.empty(K, np.int64), np.empty(K, np.int64), np.empty(K)
    # every frame through perframe.robust.plane_diagnostics, the compiled function record_frame calls
    _diagnostics(
        nrm, off, X, sig, times, rows_of, np.ascontiguousarray(frames.frame_times[span], float),
        np.ascontiguousarray(R), np.ascontiguousarray(t), KERNEL_IDS[cfg.kernel], float(cfg.kernel_param),
        float(cfg.flag_weight), STROBE_TOL_S, flagged, n_used, n_flag, rms,
    )  # fmt: skip
    # strobed frames (used = -1): their planes are evaluated at their own times on the twist (the per-frame function)
    for i in np.flatnonzero(n_used < 0):
        k = first + int(i)
        pose = gtsam.Pose3(gtsam.Rot3(R[i]), t[i])
        n_used[i], n_flag[i], rms[i], fl = frame_diagnostics(pose, frames[k], cfg, values.atVector(V(k)))
        flagged[bounds[k] - a : bounds[k + 1] - a] = fl
    track.planes_used[span] = n_used
    track.planes_rejected[span] = n_flag
    track.residual_rms_m[span] = rms
    st = track.status[span]
    st[(st == "solved") & (n_flag > n_used)] = "predicted"
    sel = np.flatnonzero(flagged)
    if sel.size:
        frame_of = first + np.searchsorted(rows_of, sel, side="right") - 1  # the frame of each flagged plane
        cams, marks = planes.cameras[a + sel], planes.markers[a + sel]
        track.flagged.extend(zip(frame_of.tolist(), cams.tolist(), marks.tolist(), strict=True))


def frame_conflicts(
    frames: BodyFrames, values: gtsam.Values, first: int, last: int, status: np.ndarray, own: list, min_planes: int
) -> np.ndarray:
    """(F,) bool: :func:`graphmocap.engine.graph.prior_conflict` of every ``solved`` frame of the span, at once.

    Frame ``k`` is tested (as :func:`graphmocap.engine.batch.problem.prior_conflicts` does) when it is ``solved``, has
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
    nrm, off, X, sig, times, bounds = span_arrays(frames, first, last)
    n_at, chi2, chi2_own = np.empty(K, np.int64), np.empty(K), np.empty(K)
    _conflict_sums(
        nrm, off, X, sig, times, bounds, np.ascontiguousarray(frames.frame_times[first : last + 1], float),
        STROBE_TOL_S, np.ascontiguousarray(R), np.ascontiguousarray(t), np.ascontiguousarray(M_own[:, :3, :3]),
        np.ascontiguousarray(M_own[:, :3, 3]), n_at, chi2, chi2_own,
    )  # fmt: skip
    tested = (status[first : last + 1] == "solved") & has_own & (n_at >= min_planes)
    out[first : last + 1] = tested & (chi2 - chi2_own > CONFLICT_DELTA_CHI2)  # Δχ² over the own inliers
    return out


def batch_marginals(problem, values: gtsam.Values, n_frames: int) -> np.ndarray | None:
    """(n_frames, 6, 6) marginal pose covariances of a batch solution (NaN outside the span), None if not computable.

    ``problem``: the :class:`~graphmocap.engine.batch.problem.BatchProblem` solved (its graph, span and tail state).

    The batch graph is a chain of states, so the marginals come from one forward and one backward
    recursion over its linearisation (:func:`~graphmocap.engine.chain.chain_marginal_covariances`,
    O(frames)); ``gtsam.Marginals`` (per-key Bayes-tree queries, 3× slower) where that does not apply.
    """
    cov = np.full((n_frames, 6, 6), np.nan)
    span = range(problem.first, problem.last + 1 + int(problem.tail))  # (the tail state: a chain link too)
    try:
        chain = chain_marginal_covariances(problem.graph.linearize(values), [(X_KEY(k), V(k)) for k in span])
        if chain is not None:
            cov[problem.first : problem.last + 1] = chain[: problem.last + 1 - problem.first]
            return cov
        marginals = gtsam.Marginals(problem.graph, values)
        for k in range(problem.first, problem.last + 1):
            cov[k] = marginals.marginalCovariance(X_KEY(k))
    except RuntimeError:
        return None
    return cov
