"""Estimate the WNOA power spectral densities from a per-frame track (``q: auto``).

Under the white-noise-on-acceleration prior the body twist ``ξ = [ω, v]`` is a random walk with PSD
``q``. The difference of the mean twists over two adjacent windows of length ``τ``,

    D = (Log(T_k⁻¹ T_{k+h}) − Log(T_{k−h}⁻¹ T_k)) / τ,   τ = h·Δt,

then has, per component, ``E[D²] = (2/3)·q·τ + 6·σ²/τ²`` (``σ`` the per-frame pose noise). Trimmed
second moments of ``D`` at several strides ``h`` are fitted with ``A·τ + B/τ²`` and ``q = 1.5·A``.
A motion that is smoother than a random walk (``E[D²] ∝ τ²``) gets the ``q`` that matches it at the
fitted time scales (up to ``max_window_s``), which is where the smoother averages.
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, relative_twist

__all__ = ["estimate_wnoa_psd", "resolve_q"]


def _trimmed_mean(x: np.ndarray, trim: float = 0.005) -> float:
    """Mean without the largest ``trim`` fraction: keeps bursts of real motion (a median would read a
    mostly still body as no motion at all), drops isolated spikes of a bad per-frame solve."""
    v = np.sort(np.asarray(x, float).ravel())
    n = max(1, int(np.ceil(v.size * (1.0 - trim))))
    return float(v[:n].mean())


def _relative_twists(R: np.ndarray, t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, 6) ``[ω, ρ]`` of ``T_a⁻¹ T_b`` for frame index arrays ``a``, ``b``."""
    return relative_twist(R[a], t[a], R[b], t[b])


def estimate_wnoa_psd(
    times: np.ndarray,
    poses: np.ndarray,
    valid: np.ndarray,
    *,
    max_window_s: float = 0.1,
    floor: tuple[float, float] = (1e-4, 1e-5),
) -> tuple[float, float]:
    """``(q_rotation, q_translation)`` that fit a per-frame track.

    Parameters
    ----------
    times : (F,) frame times (s), uniformly spaced
    poses : (F, 7) ``[tx, ty, tz, qx, qy, qz, qw]``
    valid : (F,) bool, frames whose pose came from their own planes
    max_window_s : longest window ``τ`` used (s)
    floor : smallest returned ``(q_rotation, q_translation)``

    Returns
    -------
    q_rotation ((rad/s²)²/Hz), q_translation ((m/s²)²/Hz); ``(nan, nan)`` if the track is too short.
    """
    F = len(times)
    if F < 8 or valid.sum() < 8:
        return float("nan"), float("nan")
    dt = float(np.median(np.diff(times)))
    ok = valid & np.all(np.isfinite(poses), axis=1)
    R = np.full((F, 3, 3), np.nan)
    R[ok] = quat_to_rotmat(poses[ok, 3:])
    t = poses[:, :3]
    if not (np.isfinite(dt) and dt > 0):
        return float("nan"), float("nan")
    # strides up to max_window_s, but never beyond a quarter of the take (and finite for any rate)
    h_max = int(max(2, min(max_window_s / dt, F // 4)))
    strides = sorted({int(round(h)) for h in np.geomspace(1, h_max, 6)})
    taus, m_rot, m_tr = [], [], []
    for h in strides:
        k = np.arange(h, F - h)
        k = k[ok[k - h] & ok[k] & ok[k + h]]
        if k.size < 20:
            continue
        tau = h * dt
        D = (_relative_twists(R, t, k, k + h) - _relative_twists(R, t, k - h, k)) / tau
        taus.append(tau)
        m_rot.append(_trimmed_mean(D[:, :3] ** 2))
        m_tr.append(_trimmed_mean(D[:, 3:] ** 2))
    if len(taus) < 2:
        return float("nan"), float("nan")
    tau = np.array(taus)
    out = []
    for m, lo in ((np.array(m_rot), floor[0]), (np.array(m_tr), floor[1])):
        # relative least squares of m(τ) ≈ A τ + B / τ² (each stride weighted by 1/m)
        M = np.stack([tau, 1.0 / tau**2], axis=1) / m[:, None]
        coef, *_ = np.linalg.lstsq(M, np.ones_like(m), rcond=None)
        A = coef[0]
        if not np.isfinite(A) or A <= 0:
            A = m[-1] / tau[-1]  # noise-free or degenerate fit: the longest window alone
        out.append(max(1.5 * float(A), lo))  # q = (3/2) A since E[D²] = (2/3) q τ
    return out[0], out[1]


def resolve_q(cfg, times: np.ndarray, poses: np.ndarray, valid: np.ndarray):
    """``cfg`` with numeric PSDs: ``auto`` ones estimated from a per-frame track.

    Parameters
    ----------
    cfg : SmootherConfig
    times : (F,) frame times (s); poses : (F, 7); valid : (F,) bool frames fixed by their own planes

    Estimates that fail (too short a take) fall back to ``q_rotation = 0.5``, ``q_translation = 0.05``.
    """
    import dataclasses

    if not cfg.q_is_auto:
        return cfg
    q_rot, q_tr = estimate_wnoa_psd(times, poses, valid)
    q_rot = 0.5 if not np.isfinite(q_rot) else q_rot
    q_tr = 0.05 if not np.isfinite(q_tr) else q_tr
    return dataclasses.replace(
        cfg,
        q_rotation=q_rot if isinstance(cfg.q_rotation, str) else cfg.q_rotation,
        q_translation=q_tr if isinstance(cfg.q_translation, str) else cfg.q_translation,
    )
