"""When and how a frame enters a smoother as ONE compressed factor (both smoothers; pure: gtsam + numpy + numba).

A frame becomes :func:`~graphmocap.factors.compressed.CompressedFrameFactor` (its robust per-frame optimum
``T̂`` and information ``H``) only when all of these hold; otherwise it keeps the stacked point-on-plane
``CustomFactor`` (the reference):

* ``config.compressed_factors`` is on;
* the per-frame start found the frame well determined (status ``solved``);
* no plane of the frame is strobed (measured after the frame time: those sit on the WNOA interpolation);
* at the robust optimum at least ``compress_min_planes`` planes, and a fraction ``compress_min_inliers``
  of them, lie within 5 σ — redundancy to tell a wrong ID from a right one, so a frame captured by wrong
  IDs does not become a confident wrong prior;
* ``H`` has rank 6 and ``cond(H) < MAX_INFORMATION_COND``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import FramePlanes
from graphmocap.engine.graph import pose3
from graphmocap.factors.compressed import MAX_INFORMATION_COND
from graphmocap.perframe.robust import F_COND, F_INLIERS_SOL, F_ROBUST_INLIERS, F_ROT, F_TRANS, OK, FrameStart

__all__ = ["Compressed", "FastStart", "frame_start_for", "is_strobed", "fast_start", "compress_from"]


@dataclass
class Compressed:
    """A frame's compressed factor and the robust optimum it is centred on (the state's initial value)."""

    factor: gtsam.PriorFactorPose3
    pose: gtsam.Pose3
    information: np.ndarray  # (6, 6) H of the factor's noise model (its information at ``pose``)


@dataclass
class FastStart:
    """Outcome of the compiled per-frame start of an ordinary frame (every general-path check passed).

    Attributes
    ----------
    pose : the frame's start: its robust optimum when compressed, else the least-squares Newton solution
        (what :func:`~graphmocap.engine.init.newton_init` returns)
    iterations : Newton iterations
    inliers : fraction of the planes within 5 σ of ``pose``
    rotation_from_prediction, translation_from_prediction : rad, m (the jump test)
    compressed : the compressed factor, or None when the frame keeps its stacked factor
    """

    pose: gtsam.Pose3
    iterations: int
    inliers: float
    rotation_from_prediction: float
    translation_from_prediction: float
    compressed: Compressed | None


def frame_start_for(cfg: SmootherConfig) -> FrameStart | None:
    """The compiled start's buffers for ``cfg`` (None when compression is off: the general path only)."""
    if not cfg.compressed_factors:
        return None
    return FrameStart(cfg.kernel, cfg.kernel_param, cfg.min_planes, cfg.init_reject_k)


def is_strobed(fp: FramePlanes) -> bool:
    """Some plane was measured after the frame time (sequential strobing)."""
    return fp.strobed


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def _compressed(key: int, fs: FrameStart, fp: FramePlanes, cfg: SmootherConfig, n_in: int, cond: float):
    if n_in < cfg.compress_min_planes or n_in < cfg.compress_min_inliers * fp.n or not cond < MAX_INFORMATION_COND:
        return None
    pose = pose3(fs.R, fs.t)
    # = factors.compressed.CompressedFrameFactor(key, pose, H), whose eigen-check the kernel's cond(H) did
    H = fs.H.copy()  # (the kernel's buffer is reused by the next frame)
    return Compressed(gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Gaussian.Information(H)), pose, H)


def fast_start(key: int, fs: FrameStart, fp: FramePlanes, pred: gtsam.Pose3, cfg: SmootherConfig) -> FastStart | None:
    """The compiled start (:func:`graphmocap.perframe.robust.frame_start`) of frame ``fp`` at ``pred``.

    None when the frame needs the general path (thin, strobed, not converged, a plane the deviation
    filter would drop, fewer than 95 % of the planes within 5 σ); else the start, with the compressed
    factor on ``key`` when the frame qualifies (module docstring). ``H`` was checked by the kernel
    (``cond(H)``), so the factor is built without another eigen-decomposition.
    """
    if fs is None or fp.n < cfg.min_planes or not cfg.newton_init or is_strobed(fp):
        return None
    M = pred.matrix()
    code, iters = fs.start(_c(fp.normals), _c(fp.offsets), _c(fp.points), _c(fp.sigmas), _c(M[:3, :3]), _c(M[:3, 3]))
    if code != OK:
        return None
    f = fs.f
    comp = _compressed(key, fs, fp, cfg, int(f[F_ROBUST_INLIERS]), float(f[F_COND]))
    # the frame's start pose: its robust optimum when compressed (as good a start, one Pose3 less), else LS
    pose = comp.pose if comp is not None else pose3(fs.R_ls, fs.t_ls)
    return FastStart(pose, iters, float(f[F_INLIERS_SOL]), float(f[F_ROT]), float(f[F_TRANS]), comp)


def compress_from(key: int, fs: FrameStart | None, fp: FramePlanes, pose0: gtsam.Pose3, cfg: SmootherConfig):
    """Refine a well-determined frame from ``pose0`` (the general path's start) and compress it if it qualifies."""
    if fs is None or fp.n < cfg.min_planes or is_strobed(fp):
        return None
    M = pose0.matrix()
    conv, n_in, cond = fs.refine(_c(fp.normals), _c(fp.offsets), _c(fp.points), _c(fp.sigmas), M[:3, :3], M[:3, 3])
    if not conv:
        return None
    return _compressed(key, fs, fp, cfg, n_in, cond)
