"""Information and Cramér–Rao bound of a point from its planes (pure numpy).

A plane ``n·p = d`` with distance noise ``σ`` measures the point ``p`` with Jacobian ``nᵀ``; the
per-frame information is ``Λ = Σ n nᵀ / σ²`` (3×3) and any unbiased estimate from that frame's planes
has covariance at least ``Λ⁻¹``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["group_information", "group_condition", "bound_std", "marker_frame_crlb"]


def group_information(group: np.ndarray, normals: np.ndarray, weights: np.ndarray, n_groups: int) -> np.ndarray:
    """(G, 3, 3) ``Σ w n nᵀ`` per group.

    Parameters
    ----------
    group : (N,) int group index of each plane, in ``[0, n_groups)``
    normals : (N, 3) unit normals
    weights : (N,) weights (``1/σ²`` for the information, 1 for the geometry)
    """
    out = np.empty((n_groups, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            s = np.bincount(group, weights=weights * normals[:, a] * normals[:, b], minlength=n_groups)  # Σ w n_a n_b
            out[:, a, b] = s
            out[:, b, a] = s
    return out


def group_condition(nnt: np.ndarray) -> np.ndarray:
    """(G,) ``cond = λ_max/λ_min`` of (G, 3, 3) symmetric ``Σ n nᵀ`` (``inf`` when singular)."""
    ev = np.linalg.eigvalsh(nnt)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = ev[:, 2] / ev[:, 0]
    c[~(ev[:, 0] > 1e-12 * np.maximum(ev[:, 2], 1e-300))] = np.inf
    return c


def bound_std(info: np.ndarray, ok: np.ndarray | None = None) -> np.ndarray:
    """(G, 3) ``sqrt(diag Λ⁻¹)`` of (G, 3, 3) information matrices (NaN where not ``ok`` / singular)."""
    G = info.shape[0]
    out = np.full((G, 3), np.nan)
    sel = np.arange(G) if ok is None else np.flatnonzero(ok)
    if sel.size:
        cov = np.linalg.inv(info[sel])
        out[sel] = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
    return out


def marker_frame_crlb(
    frame: np.ndarray,
    normals: np.ndarray,
    sigmas: np.ndarray,
    n_frames: int,
    *,
    max_cond: float = 1e6,
    min_planes: int = 3,
) -> np.ndarray:
    """Per-frame bound ``sqrt(tr Λ⁻¹)`` (m) of one marker from its planes (NaN where unbounded).

    Parameters
    ----------
    frame : (N,) frame index of each plane; normals : (N, 3); sigmas : (N,) (m, > 0)
    n_frames : F
    max_cond, min_planes : a frame is bounded with at least ``min_planes`` planes and ``cond(Σ n nᵀ) <= max_cond``

    Returns
    -------
    (F,) bound on the RMS 3D position error (m), ``sqrt(tr Λ⁻¹)``
    """
    out = np.full(n_frames, np.nan)
    if len(frame) == 0:
        return out
    info = group_information(frame, normals, 1.0 / sigmas**2, n_frames)  # Λ = Σ n nᵀ / σ²
    geom = group_information(frame, normals, np.ones(len(frame)), n_frames)
    count = np.bincount(frame, minlength=n_frames)
    ok = (count >= min_planes) & (group_condition(geom) <= max_cond)
    std = bound_std(info, ok)
    out[ok] = np.sqrt(np.sum(std[ok] ** 2, axis=1))  # sqrt(tr Λ⁻¹)
    return out
