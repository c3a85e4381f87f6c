"""Building blocks shared by the fixed-lag and batch smoothers (pure: gtsam + numpy).

State of frame ``k``: pose ``X(k)`` (``gtsam.Pose3``, body → world) and body-frame twist ``V(k)``
(``Vector6`` ``[ω, v]``, the velocity type of ``gtsam.WnoaMotionFactorPose3``).
"""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X
from numba import njit

from graphmocap.core.crlb import pose_crlb
from graphmocap.core.geometry import rotmat_to_quat
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import STROBE_TOL_S, FramePlanes
from graphmocap.factors import StackedPlaneFactor, plane_residuals
from graphmocap.factors.interp import InterpolatedPlaneFactor
from graphmocap.factors.kernels import weight as robust_weight
from graphmocap.perframe.kernels import pose_row
from graphmocap.perframe.robust import KERNEL_IDS, plane_diagnostics

__all__ = [
    "X",
    "V",
    "pose3",
    "pose_to_row",
    "pose_rows",
    "predict",
    "plane_factor",
    "motion_factor",
    "first_state_priors",
    "frame_covariance",
    "strobe_split",
    "strobe_compensated",
    "interpolated_plane_factor",
    "strobed_whitened_residuals",
    "STROBE_TOL_S",
    "CONFLICT_DELTA_CHI2",
    "CONFLICT_Q_FACTOR",
    "CONFLICT_ROUNDS",
    "prior_conflict",
    "REACQUIRE_FRAMES",
    "REACQUIRE_INLIER_SIGMAS",
    "reacquired_plane_factors",
    "frame_diagnostics",
    "record_frame",
]


def pose3(R: np.ndarray, t: np.ndarray) -> gtsam.Pose3:
    """``gtsam.Pose3`` from a (3, 3) rotation and a (3,) translation (m)."""
    return gtsam.Pose3(gtsam.Rot3(np.asarray(R, float)), np.asarray(t, float))


def pose_to_row(pose: gtsam.Pose3) -> np.ndarray:
    """(7,) ``[tx, ty, tz, qx, qy, qz, qw]`` of a pose (``qw >= 0``, as ``rotmat_to_quat``)."""
    out = np.empty(7)
    pose_row(pose.matrix(), out)  # (one compiled call: this runs two or three times per body-frame)
    return out


def pose_rows(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K, 7) ``[tx, ty, tz, qx, qy, qz, qw]`` of (K, 3, 3) rotations and (K, 3) translations (m)."""
    out = np.empty((len(t), 7))
    out[:, :3] = t
    out[:, 3:] = rotmat_to_quat(R)  # (the quaternion of pose_to_row, every frame at once)
    return out


@njit(cache=True)
def _pose_into(M, position, quat, i):
    """``position[i]``, ``quat[i]`` = the :func:`pose_to_row` of the (4, 4) pose matrix ``M``."""
    row = np.empty(7)
    pose_row(M, row)
    for j in range(3):
        position[i, j] = row[j]
    for j in range(4):
        quat[i, j] = row[3 + j]


def pose_into(pose: gtsam.Pose3, position: np.ndarray, quat: np.ndarray, i: int) -> None:
    """Row ``i`` of a track's ``position`` (F, 3) and ``quat`` (F, 4) from ``pose`` (one compiled call)."""
    _pose_into(pose.matrix(), position, quat, i)


@njit(cache=True)
def _std_into(cov, std, i):
    """``std[i] = √max(diag Σ, 0)`` of a (6, 6) covariance."""
    for j in range(6):
        std[i, j] = np.sqrt(max(cov[j, j], 0.0))


def std_into(cov: np.ndarray | None, std: np.ndarray, i: int) -> None:
    """Row ``i`` of a track's (F, 6) standard deviations from the (6, 6) covariance ``cov`` (NaN without one)."""
    if cov is None:
        std[i] = np.nan
    else:
        _std_into(np.ascontiguousarray(cov, float), std, i)


def predict(pose: gtsam.Pose3, twist: np.ndarray, dt: float) -> gtsam.Pose3:
    """Constant-velocity prediction ``T·Exp(dt·ξ)`` (the WNOA prior's mean)."""
    return pose.compose(gtsam.Pose3.Expmap(np.asarray(twist, float) * dt))


def plane_factor(key: int, fp: FramePlanes, cfg: SmootherConfig) -> gtsam.CustomFactor:
    """One stacked point-on-plane factor holding every plane of ``fp``."""
    return StackedPlaneFactor(key, fp.normals, fp.offsets, fp.points, fp.sigmas, cfg.kernel, cfg.kernel_param)


#: Frames fixed by their own planes within this many frames after a gap count as re-acquisition.
REACQUIRE_FRAMES = 3

#: A re-acquired frame's planes within this many sigmas of its own per-frame solution are its inliers.
REACQUIRE_INLIER_SIGMAS = 5.0


def reacquired_plane_factors(key: int, fp: FramePlanes, pose: gtsam.Pose3, cfg: SmootherConfig) -> list:
    """Plane factors of a frame that its own planes fix right after a gap (re-acquisition).

    Through the gap the motion prior's prediction drifts; a redescending kernel evaluated against that
    prediction would throw away exactly the good planes that contradict it. So the inliers are decided
    by the frame's own converged solve ``pose`` (within ``REACQUIRE_INLIER_SIGMAS`` sigmas of it) and enter
    as plain Gaussian planes, which the prior cannot discount; the rest keep the robust kernel (wrong IDs).
    """
    r = plane_residuals(pose, fp.normals, fp.offsets, fp.points)
    inlier = np.abs(r) < REACQUIRE_INLIER_SIGMAS * fp.sigmas
    out = []
    if inlier.any():
        out.append(plane_factor(key, fp.subset(inlier), replace(cfg, kernel="none")))
    if not inlier.all():
        out.append(plane_factor(key, fp.subset(~inlier), cfg))
    return out


#: A frame fixed by its own planes whose estimate costs its planes this much more than their own optimum
#: (Δχ² = Σ u² − Σ u²_own over the own optimum's inliers, ``u = r/σ``; a χ²₆ variable if the motion prior
#: were right, 25 = a 5σ offset along the frame's weakest direction) contradicts the motion prior there.
CONFLICT_DELTA_CHI2 = 25.0
#: Each loosening round multiplies the motion prior's PSD by this; at most this many rounds.
CONFLICT_Q_FACTOR, CONFLICT_ROUNDS = 10.0, 2


def prior_conflict(pose: gtsam.Pose3, fp: FramePlanes, own: gtsam.Pose3) -> bool:
    """The frame's planes ``fp`` (measured at the frame time) are farther from ``pose`` than the noise
    allows, compared with their own optimum ``own`` (:data:`CONFLICT_DELTA_CHI2`; the own optimum's
    outliers, ``|u| ≥ 5``, wrong IDs among them, are left out)."""
    u_own = plane_residuals(own, fp.normals, fp.offsets, fp.points) / fp.sigmas
    u = plane_residuals(pose, fp.normals, fp.offsets, fp.points) / fp.sigmas
    inl = np.abs(u_own) < 5.0
    return float(np.sum(u[inl] ** 2) - np.sum(u_own[inl] ** 2)) > CONFLICT_DELTA_CHI2


def strobe_split(fp: FramePlanes) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the planes measured at the frame time and of those measured later (strobed)."""
    later = fp.times > fp.time + STROBE_TOL_S
    return ~later, later


def strobe_compensated(fp: FramePlanes, twist: np.ndarray) -> FramePlanes:
    """The frame's planes with every strobed marker moved to the frame time, for the per-frame start.

    A plane measured ``δ = τ − t`` after the frame time sees the marker at ``T(t)·Exp(δ ξ)·X`` (constant
    body twist ``ξ`` over the strobe interval), so with the point ``X' = Exp(δ ξ)·X`` it is a plane of the
    pose at the frame time. The per-frame Newton solve then starts the fixed-lag window's state at the
    strobe-corrected optimum instead of the compromise between the markers' poses (which iSAM2, relinearising
    only beyond its threshold, keeps as the linearisation point and against which the kernel judges).
    """
    dts = fp.times - fp.time
    later = dts > STROBE_TOL_S
    if not later.any():
        return fp
    pts = fp.points.copy()
    xi = np.asarray(twist, float)
    for dt in np.unique(dts[later]):
        m = dts == dt
        M = gtsam.Pose3.Expmap(xi * dt).matrix()
        pts[m] = pts[m] @ M[:3, :3].T + M[:3, 3]  # X' = Exp(δ ξ)·X
    return FramePlanes(fp.frame, fp.time, fp.normals, fp.offsets, pts, fp.sigmas, fp.cameras, fp.markers, fp.times)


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


def strobed_whitened_residuals(
    k0: int, k1: int, t1: float, fp: FramePlanes, values: gtsam.Values, cfg: SmootherConfig
) -> np.ndarray:
    """Whitened residuals ``u = r/σ`` of frame ``k0``'s strobed planes (in plane order) where the graph puts them:
    on the WNOA interpolation between its state and state ``k1`` (time ``t1``), at ``values`` (no kernel)."""
    _, later = strobe_split(fp)
    factor = interpolated_plane_factor(k0, fp.time, k1, t1, fp.subset(later), replace(cfg, kernel="none"))
    return np.asarray(factor.unwhitenedError(values), float)  # (kernel none: the stacked factor's u, in order)


def motion_factor(
    k0: int, t0: float, k1: int, t1: float, cfg: SmootherConfig, q_psd: np.ndarray | None = None
) -> gtsam.NonlinearFactor:
    """WNOA motion prior between the states of frames ``k0`` and ``k1`` (times in s, ``t1 > t0``).

    ``q_psd``: ``cfg.q_psd``, when the caller keeps it (it is built anew on every access).
    """
    q = cfg.q_psd if q_psd is None else q_psd
    return gtsam.WnoaMotionFactorPose3(gtsam.StateData(X(k0), V(k0), t0), gtsam.StateData(X(k1), V(k1), t1), q)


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


def frame_covariance(pose: gtsam.Pose3, fp: FramePlanes) -> np.ndarray | None:
    """(6, 6) covariance ``(JᵀΣ⁻¹J)⁻¹`` of a pose fixed by one frame's planes alone (``[ω, v]``, body frame)."""
    if fp.n < 6:
        return None
    cov = pose_crlb(fp.normals, fp.points, fp.sigmas, pose.rotation().matrix(), pose.translation())
    return cov if np.all(np.isfinite(cov)) else None  # singular information: no covariance


def frame_diagnostics(
    pose: gtsam.Pose3,
    fp: FramePlanes,
    cfg: SmootherConfig,
    twist: np.ndarray | None = None,
    strobed_u: np.ndarray | None = None,
) -> tuple[int, int, float, np.ndarray]:
    """Planes used, planes flagged, residual RMS (m) of the used planes, and the flagged mask.

    A plane is flagged when its final robust weight is below ``cfg.flag_weight``. With ``twist``
    (the frame's body twist), strobed planes are evaluated at ``T·Exp((τ − t)·ξ)``, their own time.
    ``strobed_u``: the whitened residuals of the strobed planes (in plane order) where the graph puts them
    (the WNOA interpolation to the next state, :func:`interpolated_plane_factor`); they replace the twist's.
    """
    if fp.n == 0:
        return 0, 0, float("nan"), np.zeros(0, bool)
    if strobed_u is not None:
        _, later = strobe_split(fp)
        r = plane_residuals(pose, fp.normals, fp.offsets, fp.points)
        r[later] = np.asarray(strobed_u, float) * fp.sigmas[later]  # r = u·σ
        return _diagnostics_of(r, fp, cfg)
    # one compiled pass (residuals, weights, flags, RMS): this runs for every frame of every body. With a
    # twist, a strobed frame (a plane off the frame time) comes back as used = -1 for the path below
    M = pose.matrix()  # (the frame's arrays are validated already: no plane_residuals re-check)
    flagged = np.empty(fp.n, np.bool_)
    used, n_flagged, rms = plane_diagnostics(
        fp.normals, fp.offsets, fp.points, fp.sigmas, M[:3, :3], M[:3, 3], KERNEL_IDS[cfg.kernel],
        float(cfg.kernel_param), float(cfg.flag_weight), flagged, None if twist is None else fp.times,
        float(fp.time), STROBE_TOL_S,
    )  # fmt: skip
    if used >= 0:
        return int(used), int(n_flagged), float(rms), flagged
    dts = fp.times - fp.time
    r = np.empty(fp.n)
    for dt in np.unique(dts):
        m = dts == dt
        p = pose.compose(gtsam.Pose3.Expmap(np.asarray(twist, float) * dt)) if dt != 0 else pose
        r[m] = plane_residuals(p, fp.normals[m], fp.offsets[m], fp.points[m])
    return _diagnostics_of(r, fp, cfg)


def _diagnostics_of(r: np.ndarray, fp: FramePlanes, cfg: SmootherConfig) -> tuple[int, int, float, np.ndarray]:
    """:func:`frame_diagnostics` from the planes' residuals ``r`` (N,) m."""
    w = robust_weight(r / fp.sigmas, cfg.kernel, cfg.kernel_param)
    flagged = w < cfg.flag_weight
    used = ~flagged
    ru = r[used]
    rms = float(np.sqrt(np.mean(ru**2))) if ru.size else float("nan")
    return int(used.sum()), int(flagged.sum()), rms, flagged


def record_frame(
    track,
    k: int,
    pose: gtsam.Pose3,
    fp: FramePlanes,
    cfg: SmootherConfig,
    twist: np.ndarray | None = None,
    strobed_u: np.ndarray | None = None,
) -> None:
    """Write frame ``k``'s pose and plane diagnostics into a :class:`~graphmocap.core.result.BodyTrack`.

    A ``solved`` frame whose flagged planes outnumber its used ones becomes ``predicted``: its own
    planes disagree with the pose, so they did not fix it.
    """
    pose_into(pose, track.position, track.quat, k)
    used, flagged_n, rms, flagged = frame_diagnostics(pose, fp, cfg, twist, strobed_u)
    track.planes_used[k] = used
    track.planes_rejected[k] = flagged_n
    track.residual_rms_m[k] = rms
    if track.status[k] == "solved" and flagged_n > used:
        track.status[k] = "predicted"
    if flagged_n:
        track.flagged.extend((k, int(c), int(m)) for c, m in zip(fp.cameras[flagged], fp.markers[flagged], strict=True))
