"""The plane noise the data show: variance of unit weight of the per-frame solves (pure: numpy).

A take declares each plane's sigma ``σ`` (from the cameras' reading noise). The per-frame least-squares
solves of the initialisation (:func:`graphmocap.engine.init.init_pass`) leave whitened residuals
``u = r/σ``; with the declared sigmas right, the pooled a-posteriori variance factor

    s² = Σ_k Σ_i u_ki² / Σ_k (n_k − 6)

(over each frame's inliers, ``|u| < 5``) is a ``χ²_ν/ν`` variable, 1 ± sqrt(2/ν). Where it is far from 1 the
declared noise is wrong, and so is the balance the smoothers strike between the planes and the motion
prior: planes that are (much) more precise than declared get pulled towards the prior's prediction — on
exact readings declared at 0.1 px the zero-latency pose sat 0.0033 mm off where every frame's own solve is
exact. ``plane_sigma_scale: auto`` then multiplies every plane sigma by ``s`` (a geodesist's variance
component estimate). Strobed frames are left out of the estimate: their per-frame solve ignores the strobe
timing, so their residuals measure the motion within the frame, not the noise.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames, plane_residual, span_arrays, strobed_frames
from graphmocap.engine.init import InitPass, init_pass

__all__ = [
    "variance_of_unit_weight",
    "frame_inlier_chi2",
    "plane_sigma_scale",
    "rescaled",
    "NOISE_SCALE_BAND",
    "MIN_SIGMA_SCALE",
    "MIN_NOISE_DOF",
]

#: ``auto`` rescales only when the data's sigma is off the declared one by more than this factor (either
#: way): a declared noise right to within a factor of two is left as the user gave it.
NOISE_SCALE_BAND = 2.0
#: Smallest scale applied: readings exact to rounding give ``s ~ 1e-11``; at 1e-7 the motion prior weighs
#: 1e-14 of what the declared noise gave it (the zero-latency pose then rounds like the per-frame solve:
#: 1e-16 m on ``noise_free``), and the weights ``1/σ²`` (~1e23 /m²) stay far from overflow.
MIN_SIGMA_SCALE = 1e-7
#: Degrees of freedom (Σ (n_k − 6)) below which ``auto`` keeps the declared noise (``s²`` too uncertain).
MIN_NOISE_DOF = 200


@njit(cache=True)
def _inlier_chi2(nrm, off, X, sig, bounds, use, R, t, chi2, n_in):
    """Per frame ``f`` with ``use[f]``: ``Σ u²`` over its planes with ``|u| < 5`` (``u = r/σ`` at the frame's
    pose), and their number."""
    for f in range(bounds.shape[0] - 1):
        c = 0.0
        n = 0
        if use[f]:
            for p in range(bounds[f], bounds[f + 1]):
                u = plane_residual(nrm, off, X, p, R, t, f) / sig[p]
                if abs(u) < 5.0:
                    c += u * u
                    n += 1
        chi2[f] = c
        n_in[f] = n


def frame_inlier_chi2(frames: BodyFrames, poses: list, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame ``k`` with ``use[k]`` (and a pose ``poses[k]``): ``Σ u²`` over its planes within 5 σ of the pose
    (``u = r/σ``) and their number, every frame in one compiled loop (0 elsewhere).

    Returns
    -------
    chi2 : (F,) float; n_inliers : (F,) int
    """
    F = frames.n_frames
    use = np.asarray(use, bool) & np.array([p is not None for p in poses], dtype=bool)
    if not use.any():
        return np.zeros(F), np.zeros(F, np.int64)
    M = np.tile(np.eye(4), (F, 1, 1))
    M[use] = np.array([poses[k].matrix() for k in np.flatnonzero(use)])
    nrm, off, X, sig, _, bounds = span_arrays(frames, 0, F - 1)
    chi2, n_in = np.zeros(F), np.zeros(F, np.int64)
    _inlier_chi2(
        nrm, off, X, sig, bounds, use, np.ascontiguousarray(M[:, :3, :3]), np.ascontiguousarray(M[:, :3, 3]), chi2, n_in
    )
    return chi2, n_in


def variance_of_unit_weight(frames: BodyFrames, inits: list, ok: np.ndarray) -> tuple[float, int]:
    """Pooled variance factor ``s²`` of the per-frame solves and its degrees of freedom.

    Parameters
    ----------
    frames : BodyFrames
    inits : per frame, the per-frame solve (``gtsam.Pose3``) or None
    ok : (F,) bool, the frame's own planes fixed the pose

    Returns
    -------
    s2 : float, ``Σ u² / Σ (n − 6)`` over the inliers (``|u| < 5``) of the unstrobed frames fixed by their own
        planes with more than six inliers; NaN without any
    dof : int, ``Σ (n − 6)``
    """
    # every frame at once (compiled): Σ u², u = r/σ, over the |u| < 5 planes of each unstrobed fixed frame
    use = np.asarray(ok, bool) & (frames.counts() > 6) & ~strobed_frames(frames)
    chi2, n_in = frame_inlier_chi2(frames, inits, use)
    counted = n_in > 6
    num, dof = float(np.sum(chi2[counted])), int(np.sum(n_in[counted] - 6))
    return (num / dof if dof else float("nan")), dof


def plane_sigma_scale(cfg: SmootherConfig, frames: BodyFrames, inits: list, ok: np.ndarray) -> float:
    """Factor on every plane sigma: ``cfg.plane_sigma_scale``, or for ``auto`` the data's ``s`` where it lies
    outside ``[1/NOISE_SCALE_BAND, NOISE_SCALE_BAND]`` (else 1, the declared noise), at least
    :data:`MIN_SIGMA_SCALE`."""
    if cfg.plane_sigma_scale != "auto":
        return float(cfg.plane_sigma_scale)
    s2, dof = variance_of_unit_weight(frames, inits, ok)
    if dof < MIN_NOISE_DOF or not np.isfinite(s2):
        return 1.0
    s = float(np.sqrt(s2))
    if 1.0 / NOISE_SCALE_BAND <= s <= NOISE_SCALE_BAND:
        return 1.0
    return max(s, MIN_SIGMA_SCALE)


def rescaled(frames: BodyFrames, cfg: SmootherConfig, init: InitPass) -> tuple[BodyFrames, InitPass, float]:
    """The body's frames with every plane sigma times :func:`plane_sigma_scale`, and their initialisation.

    Unchanged (the same objects) when the scale is 1; else the initialisation is run again on the rescaled
    planes (the compressed frame factors carry the planes' information).
    """
    scale = plane_sigma_scale(cfg, frames, init.inits, init.ok)
    if scale == 1.0:
        return frames, init, scale
    scaled = frames.with_sigma_scale(scale)
    return scaled, init_pass(scaled, cfg), scale
