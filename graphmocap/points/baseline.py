"""Per-frame marker positions: least-squares intersection of the marker's planes (the ``>= 3`` rule).

Per marker and frame with planes ``n_i·p = d_i``:

    p = argmin Σ w_i (n_i·p − d_i)²  =  (Σ w n nᵀ)⁻¹ Σ w n d

with ``w = 1`` (the document) or ``w = 1/σ²`` (``weighted``). The document's deviation filter then drops
the planes whose ``|n_i·p − d_i|`` exceeds ``k`` × the mean deviation of the frame and solves again. A frame
is ``solved`` with at least ``min_planes`` remaining planes and ``cond(Σ n nᵀ) <= max_cond``; otherwise it
is ``failed`` with its reason. The reported std is the sandwich covariance of the estimate,
``A⁻¹ (Σ w² σ² n nᵀ) A⁻¹`` with ``A = Σ w n nᵀ`` (``A⁻¹`` for ``w = 1/σ²``).
"""

from __future__ import annotations

import numpy as np

from graphmocap.points.config import PointsConfig
from graphmocap.points.crlb import group_condition, group_information
from graphmocap.points.planes import MarkerPlanes
from graphmocap.points.result import PointTrack

__all__ = ["solve_frames", "track_marker_baseline"]


def solve_frames(
    frame: np.ndarray,
    normal: np.ndarray,
    offset: np.ndarray,
    sigma: np.ndarray,
    n_frames: int,
    cfg: PointsConfig,
) -> dict[str, np.ndarray]:
    """Per-frame least-squares points with the deviation filter, for one marker's planes.

    Parameters
    ----------
    frame : (N,) frame index of each plane (non-decreasing); normal : (N, 3); offset : (N,) (m)
    sigma : (N,) plane sigma (m, > 0)
    n_frames : F
    cfg : the ``min_planes``, ``max_cond``, ``k``, ``filter_passes``, ``filter_floor_m``, ``weighted`` settings

    Returns
    -------
    dict with ``position`` (F, 3) (NaN where failed), ``std`` (F, 3), ``solved`` (F,) bool, ``used``,
    ``rejected`` (F,) int, ``keep`` (N,) bool (planes kept), ``reason`` (F,) str, ``chi2`` (F,) the sum of
    squared whitened residuals of the kept planes (``used − 3`` degrees of freedom).
    """
    F = n_frames
    N = len(frame)
    w = 1.0 / sigma**2 if cfg.weighted else np.ones(N)
    keep = np.ones(N, bool)
    count = np.bincount(frame, minlength=F)
    pos = np.full((F, 3), np.nan)

    def solve(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        wm = np.where(mask, w, 0.0)
        A = group_information(frame, normal, wm, F)  # A = Σ w n nᵀ
        b = np.stack(
            [np.bincount(frame, weights=wm * offset * normal[:, a], minlength=F) for a in range(3)], 1
        )  # Σ w n d
        geom = group_information(frame, normal, mask.astype(float), F)
        n_used = np.bincount(frame, weights=mask.astype(float), minlength=F).astype(np.int64)
        ok = (n_used >= cfg.min_planes) & (group_condition(geom) <= cfg.max_cond)
        p = np.full((F, 3), np.nan)
        if ok.any():
            p[ok] = np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]  # p = A⁻¹ b
        return p, ok, n_used

    pos, ok, n_used = solve(keep)
    for _ in range(max(0, int(cfg.filter_passes))):
        dev = np.abs(np.einsum("ij,ij->i", normal, pos[frame]) - offset)  # |n·p − d|
        have = ok[frame]
        mean = np.bincount(frame, weights=np.where(have, dev, 0.0), minlength=F) / np.maximum(count, 1)
        drop = have & (dev > cfg.k * mean[frame]) & (dev > cfg.filter_floor_m)
        if not drop.any():
            break
        keep &= ~drop
        pos, ok, n_used = solve(keep)
    # std: sandwich A⁻¹ (Σ w² σ² n nᵀ) A⁻¹
    wk = np.where(keep, w, 0.0)
    A = group_information(frame, normal, wk, F)
    M = group_information(frame, normal, wk**2 * sigma**2, F)
    std = np.full((F, 3), np.nan)
    if ok.any():
        Ai = np.linalg.inv(A[ok])
        cov = Ai @ M[ok] @ Ai
        std[ok] = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
    reason = np.full(F, "", dtype="<U64")
    cnt_all = count
    geom_all = group_information(frame, normal, keep.astype(float), F)
    cond = group_condition(geom_all)
    reason[cnt_all == 0] = "no planes"
    few = (cnt_all > 0) & (cnt_all < cfg.min_planes)
    reason[few] = f"fewer than {cfg.min_planes} planes"
    filt = (~ok) & (cnt_all >= cfg.min_planes) & (n_used < cfg.min_planes)
    reason[filt] = f"fewer than {cfg.min_planes} planes after the deviation filter"
    ill = (~ok) & (n_used >= cfg.min_planes) & (cond > cfg.max_cond)
    reason[ill] = f"ill-conditioned planes (cond > {cfg.max_cond:g})"
    pos[~ok] = np.nan
    rejected = np.bincount(frame, weights=(~keep).astype(float), minlength=F).astype(np.int64)
    with np.errstate(invalid="ignore"):
        z = np.where(keep, (np.einsum("ij,ij->i", normal, pos[frame]) - offset) / sigma, 0.0)
    chi2 = np.bincount(frame, weights=np.nan_to_num(z) ** 2, minlength=F)  # Σ ((n·p − d)/σ)² of the kept planes
    return {
        "chi2": chi2,
        "position": pos,
        "std": std,
        "solved": ok,
        "used": n_used,
        "rejected": rejected,
        "keep": keep,
        "reason": reason,
    }


def track_marker_baseline(planes: MarkerPlanes, times: np.ndarray, cfg: PointsConfig) -> PointTrack:
    """The baseline track of one marker over the frames ``times`` (F,)."""
    F = len(times)
    s = solve_frames(planes.frame, planes.normal, planes.offset, planes.sigma, F, cfg)
    status = np.where(s["solved"], "solved", "failed").astype("<U9")
    return PointTrack(
        marker=planes.marker,
        time=np.asarray(times, float).copy(),
        position=s["position"],
        status=status,
        planes_used=s["used"],
        planes_rejected=s["rejected"],
        std=s["std"],
        reason=s["reason"],
    )
