"""Building blocks shared by the fixed-lag and batch smoothers (pure: gtsam + numpy).

State of frame ``k``: pose ``X(k)`` (``gtsam.Pose3``, body → world) and body-frame twist ``V(k)``
(``Vector6`` ``[ω, v]``, the velocity type of ``gtsam.WnoaMotionFactorPose3``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from factors import StackedPlaneFactor, plane_residuals
from factors.interp import InterpolatedPlaneFactor
from factors.kernels import weight as robust_weight
from graphmocap.baseline.reference import cube_rotations
from graphmocap.baseline.solver import solve_frame, solve_frames
from graphmocap.core.crlb import pose_crlb
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import FramePlanes

__all__ = [
    "X",
    "V",
    "FrameInit",
    "pose3",
    "pose_to_row",
    "predict",
    "plane_factor",
    "motion_factor",
    "first_state_priors",
    "newton_init",
    "frame_covariance",
    "inlier_fraction",
    "is_jump",
    "better_start",
    "strobe_split",
    "interpolated_plane_factor",
    "STROBE_TOL_S",
    "frame_diagnostics",
    "record_frame",
]


def pose3(R: np.ndarray, t: np.ndarray) -> gtsam.Pose3:
    """``gtsam.Pose3`` from a (3, 3) rotation and a (3,) translation (m)."""
    return gtsam.Pose3(gtsam.Rot3(np.asarray(R, float)), np.asarray(t, float))


def pose_to_row(pose: gtsam.Pose3) -> np.ndarray:
    """(7,) ``[tx, ty, tz, qx, qy, qz, qw]`` of a pose."""
    out = np.empty(7)
    out[:3] = pose.translation()
    q = pose.rotation().toQuaternion()
    out[3:] = (q.x(), q.y(), q.z(), q.w())
    if out[6] < 0:  # canonical sign, as rotmat_to_quat
        out[3:] *= -1.0
    return out


def predict(pose: gtsam.Pose3, twist: np.ndarray, dt: float) -> gtsam.Pose3:
    """Constant-velocity prediction ``T·Exp(dt·ξ)`` (the WNOA prior's mean)."""
    return pose.compose(gtsam.Pose3.Expmap(np.asarray(twist, float) * dt))


def plane_factor(key: int, fp: FramePlanes, cfg: SmootherConfig) -> gtsam.CustomFactor:
    """One stacked point-on-plane factor holding every plane of ``fp``."""
    return StackedPlaneFactor(key, fp.normals, fp.offsets, fp.points, fp.sigmas, cfg.kernel, cfg.kernel_param)


#: Plane times closer than this to their frame time (s) count as measured at the frame time.
STROBE_TOL_S = 1e-9


def strobe_split(fp: FramePlanes) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the planes measured at the frame time and of those measured later (strobed)."""
    later = fp.times > fp.time + STROBE_TOL_S
    return ~later, later


def interpolated_plane_factor(
    k0: int, t0: float, k1: int, t1: float, fp: FramePlanes, cfg: SmootherConfig
) -> gtsam.NonlinearFactor:
    """Planes of ``fp`` measured at times in ``(t0, t1)``, on the WNOA interpolation of states ``k0``, ``k1``."""
    return InterpolatedPlaneFactor(
        gtsam.StateData(X(k0), V(k0), t0),
        gtsam.StateData(X(k1), V(k1), t1),
        np.clip(fp.times, t0, t1),
        fp.normals,
        fp.offsets,
        fp.points,
        fp.sigmas,
        cfg.kernel,
        cfg.kernel_param,
        cfg.q_psd,
    )


def motion_factor(k0: int, t0: float, k1: int, t1: float, cfg: SmootherConfig) -> gtsam.NonlinearFactor:
    """WNOA motion prior between the states of frames ``k0`` and ``k1`` (times in s, ``t1 > t0``)."""
    return gtsam.WnoaMotionFactorPose3(gtsam.StateData(X(k0), V(k0), t0), gtsam.StateData(X(k1), V(k1), t1), cfg.q_psd)


def first_state_priors(
    k: int, pose: gtsam.Pose3, twist: np.ndarray, cfg: SmootherConfig
) -> list[gtsam.NonlinearFactor]:
    """Weak priors on the first pose and velocity: they fix the gauge while the first frames are thin."""
    pose_sig = np.array([cfg.prior_rotation_sigma] * 3 + [cfg.prior_translation_sigma] * 3)
    vel_sig = np.array([cfg.prior_angular_velocity_sigma] * 3 + [cfg.prior_linear_velocity_sigma] * 3)
    return [
        gtsam.PriorFactorPose3(X(k), pose, gtsam.noiseModel.Diagonal.Sigmas(pose_sig)),
        gtsam.PriorFactorVector(V(k), np.asarray(twist, float), gtsam.noiseModel.Diagonal.Sigmas(vel_sig)),
    ]


@dataclass
class FrameInit:
    """Result of the per-frame Newton initialisation.

    Attributes
    ----------
    ok : bool, the frame's own planes determine the pose
    pose : gtsam.Pose3 or None
    iterations : int, Newton iterations
    rejected : (N,) bool, planes left out by the init's deviation filter
    """

    ok: bool
    pose: gtsam.Pose3 | None
    iterations: int
    rejected: np.ndarray


_CUBE = cube_rotations()


def bootstrap_solve(fp: FramePlanes, weights: np.ndarray):
    """Newton from each of the 24 cube rotations (every rotation lies within 63° of one, inside the
    parameterisation's reach); the converged, well-determined solution of least cost, or ``None``."""
    n = fp.n
    A = len(_CUBE)
    bs = solve_frames(
        np.broadcast_to(fp.normals, (A, n, 3)),
        np.broadcast_to(fp.offsets, (A, n)),
        np.broadcast_to(fp.points, (A, n, 3)),
        _CUBE,
        np.zeros((A, 3)),
        np.broadcast_to(weights, (A, n)),
    )
    cost = np.where(bs.ok & bs.converged, np.sum(weights * bs.residuals**2, axis=1), np.inf)
    a = int(np.argmin(cost))
    return bs.frame(a) if np.isfinite(cost[a]) else None


def _residuals(R: np.ndarray, t: np.ndarray, fp: FramePlanes) -> np.ndarray:
    """(N,) plane residuals (m) of a pose; the frame's arrays are already validated."""
    return np.einsum("ij,ij->i", fp.normals, fp.points @ R.T + t) - fp.offsets  # e = n·(R X + t) − d


def _within(r: np.ndarray, fp: FramePlanes, threshold: float = 5.0) -> float:
    """Fraction of the residuals ``r`` within ``threshold`` plane sigmas."""
    return float(np.count_nonzero(np.abs(r) < threshold * fp.sigmas) / fp.n)


def _inliers(sol, fp: FramePlanes) -> float:
    """Fraction of planes within 5 sigmas of a solve's pose (0 for an unusable solve)."""
    r = np.asarray(sol.residuals, float)
    if r.shape[0] != fp.n or not np.all(np.isfinite(r)):
        return 0.0
    return _within(r, fp)


def newton_init(fp: FramePlanes, pred: gtsam.Pose3 | None, cfg: SmootherConfig) -> FrameInit:
    """Per-frame Newton solve started at the prediction, with the document's deviation filter.

    Without a prediction (the first fix of a take) Newton is started from the 24 cube rotations.
    The filter (drop planes deviating more than ``k ×`` the mean, solve again) keeps wrong IDs out
    of the *starting point*; the graph still sees every plane through its robust kernel.
    """
    none = np.zeros(fp.n, bool)
    if fp.n < cfg.min_planes or not cfg.newton_init:
        return FrameInit(False, None, 0, none)
    w = 1.0 / fp.sigmas**2
    if pred is None:
        sol = bootstrap_solve(fp, w)
        if sol is None:
            return FrameInit(False, None, 0, none)
    else:
        sol = solve_frame(fp.normals, fp.offsets, fp.points, pred.rotation().matrix(), pred.translation(), weights=w)
        if (not sol.ok or not sol.converged) and fp.n >= 9 and _inliers(sol, fp) < 0.5:
            # Newton from the prediction did not settle and explains few planes: the prediction may be
            # too far off (the body jumped). Start from the cube group; keep what explains more planes.
            boot = bootstrap_solve(fp, w)
            if boot is not None and _inliers(boot, fp) > max(_inliers(sol, fp), 0.7):
                sol = boot
    iters = int(sol.iterations)
    if not sol.ok:
        return FrameInit(False, None, iters, none)
    dev = np.abs(sol.residuals) / fp.sigmas  # whitened deviations
    # the document's rule (k × the mean deviation), but never below 6σ: with hundreds of Gaussian
    # planes a few always pass 3× the mean, and refitting for them would only cost time
    rejected = dev > max(cfg.init_reject_k * dev.mean(), 6.0)
    if rejected.any() and fp.n - rejected.sum() >= cfg.min_planes:
        keep = ~rejected
        sol2 = solve_frame(fp.normals[keep], fp.offsets[keep], fp.points[keep], sol.R, sol.t, weights=w[keep])
        iters += int(sol2.iterations)
        if sol2.ok:
            sol = sol2
    else:
        rejected = none
    if pred is not None and _inliers(sol, fp) < 0.8:
        # many planes disagree (an outlier storm): iteratively reweighted Newton from the prediction
        # with the graph's robust kernel keeps the planes that agree with each other near it
        rsol, rit = _irls_from(pred, fp, cfg)
        iters += rit
        if rsol is not None and _inliers(rsol, fp) > _inliers(sol, fp):
            sol = rsol
    return FrameInit(True, pose3(sol.R, sol.t), iters, rejected)


def _irls_from(pose: gtsam.Pose3, fp: FramePlanes, cfg: SmootherConfig, passes: int = 5):
    """Robust per-frame solve: Newton with weights ``w(u_i)/σ_i²`` recomputed from the residuals."""
    kernel = cfg.kernel if cfg.kernel != "none" else "cauchy"
    R, t = pose.rotation().matrix(), pose.translation()
    best, iters = None, 0
    for _ in range(passes):
        r = _residuals(R, t, fp)
        w = robust_weight(r / fp.sigmas, kernel, cfg.kernel_param) / fp.sigmas**2
        if np.count_nonzero(w > 1e-12 * w.max(initial=0.0)) < cfg.min_planes:
            break
        sol = solve_frame(fp.normals, fp.offsets, fp.points, R, t, weights=w)
        iters += int(sol.iterations)
        if not sol.ok:
            break
        step = np.linalg.norm(sol.t - t)
        R, t, best = sol.R, sol.t, sol
        if step < 1e-9:
            break
    if best is None:
        return None, iters
    # residuals of every plane at the robust pose (the solve reports them for all rows)
    return best, iters


def inlier_fraction(pose: gtsam.Pose3, fp: FramePlanes, threshold: float = 5.0) -> float:
    """Fraction of the frame's planes within ``threshold`` sigmas of ``pose`` (1.0 for no planes)."""
    if fp.n == 0:
        return 1.0
    M = pose.matrix()
    return _within(_residuals(M[:3, :3], M[:3, 3], fp), fp, threshold)


def better_start(pred: gtsam.Pose3 | None, init: FrameInit, fp: FramePlanes) -> FrameInit:
    """``init``, unless the prediction explains more of the frame's planes than the Newton solution.

    With many wrong IDs (an outlier storm) least squares settles between the right and the wrong
    planes and explains neither; the motion-prior prediction is then the better starting point, and
    the robust kernels in the graph decide. The frame then does not count as fixed by its own planes.
    """
    if pred is None or not init.ok:
        return init
    fi = inlier_fraction(init.pose, fp)
    if fi < 0.95 and inlier_fraction(pred, fp) > fi:  # (a solve that explains ~all planes stands)
        return FrameInit(False, None, init.iterations, init.rejected)
    return init


def is_jump(pred: gtsam.Pose3 | None, init: FrameInit, fp: FramePlanes, cfg: SmootherConfig) -> bool:
    """The body jumped (teleport, or lost and found elsewhere): the frame's own solution explains its
    planes and lies farther from the motion-prior prediction than any motion between two frames
    (``cfg.jump_m`` or ``cfg.jump_rad``) — a drifting prediction is corrected by the graph instead."""
    if pred is None or not init.ok:
        return False
    d = pred.between(init.pose)
    far = np.linalg.norm(d.translation()) > cfg.jump_m or np.linalg.norm(gtsam.Rot3.Logmap(d.rotation())) > cfg.jump_rad
    return bool(far and inlier_fraction(init.pose, fp) > 0.7)


def frame_covariance(pose: gtsam.Pose3, fp: FramePlanes) -> np.ndarray | None:
    """(6, 6) covariance ``(JᵀΣ⁻¹J)⁻¹`` of a pose fixed by one frame's planes alone (``[ω, v]``, body frame)."""
    if fp.n < 6:
        return None
    cov = pose_crlb(fp.normals, fp.points, fp.sigmas, pose.rotation().matrix(), pose.translation())
    return cov if np.all(np.isfinite(cov)) else None  # singular information: no covariance


def frame_diagnostics(
    pose: gtsam.Pose3, fp: FramePlanes, cfg: SmootherConfig, twist: np.ndarray | None = None
) -> tuple[int, int, float, np.ndarray]:
    """Planes used, planes flagged, residual RMS (m) of the used planes, and the flagged mask.

    A plane is flagged when its final robust weight is below ``cfg.flag_weight``. With ``twist``
    (the frame's body twist), strobed planes are evaluated at ``T·Exp((τ − t)·ξ)``, their own time.
    """
    if fp.n == 0:
        return 0, 0, float("nan"), np.zeros(0, bool)
    r = np.empty(fp.n)
    dts = fp.times - fp.time
    if twist is None or np.all(np.abs(dts) <= STROBE_TOL_S):
        r[:] = plane_residuals(pose, fp.normals, fp.offsets, fp.points)
    else:
        for dt in np.unique(dts):
            m = dts == dt
            p = pose.compose(gtsam.Pose3.Expmap(np.asarray(twist, float) * dt)) if dt != 0 else pose
            r[m] = plane_residuals(p, fp.normals[m], fp.offsets[m], fp.points[m])
    w = robust_weight(r / fp.sigmas, cfg.kernel, cfg.kernel_param)
    flagged = w < cfg.flag_weight
    used = ~flagged
    ru = r[used]
    rms = float(np.sqrt(np.mean(ru**2))) if ru.size else float("nan")
    return int(used.sum()), int(flagged.sum()), rms, flagged


def record_frame(
    track, k: int, pose: gtsam.Pose3, fp: FramePlanes, cfg: SmootherConfig, twist: np.ndarray | None = None
) -> None:
    """Write frame ``k``'s pose and plane diagnostics into a :class:`~graphmocap.core.result.BodyTrack`.

    A ``solved`` frame whose flagged planes outnumber its used ones becomes ``predicted``: its own
    planes disagree with the pose, so they did not fix it.
    """
    row = pose_to_row(pose)
    track.position[k] = row[:3]
    track.quat[k] = row[3:]
    used, flagged_n, rms, flagged = frame_diagnostics(pose, fp, cfg, twist)
    track.planes_used[k] = used
    track.planes_rejected[k] = flagged_n
    track.residual_rms_m[k] = rms
    if track.status[k] == "solved" and flagged_n > used:
        track.status[k] = "predicted"
    if flagged_n:
        track.flagged.extend((k, int(c), int(m)) for c, m in zip(fp.cameras[flagged], fp.markers[flagged], strict=True))
