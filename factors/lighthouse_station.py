"""Lighthouse sweep planes with the base stations' poses as variables (station refinement, bundle adjustment).

A sweep hit gives an angle ``θ``; with the factory terms held fixed (the bending ``δ`` evaluated at the current
estimate of the photodiode, :meth:`graphmocap.core.lighthouse.LighthouseCamera.correction`) it is the plane
through the station's centre with the *station-frame* unit normal ``n = base_normal(θ − δ)``
(:func:`graphmocap.core.lighthouse.base_normal`). That normal does not depend on the station's pose, so the
residual of a photodiode at body coordinates ``X`` is linear in its station-frame position::

    p = (1 − w)·T_k X + w·T_(k+1) X        (the hit at its own time, between the poses of frames k and k+1)
    q = R_sᵀ (p − c_s)                      (station pose T_s = (R_s, c_s), station → world)
    e = n · q                                                                         [m]

Jacobians (GTSAM's right perturbations ``T ← T·Exp(ξ)``, ``ξ = [ω, v]``), with ``g = R_s n`` the world normal
and ``m_i = R_iᵀ g``::

    de/dξ_k     = (1 − w)·[(X × m_k)ᵀ, m_kᵀ]
    de/dξ_(k+1) = w·[(X × m_(k+1))ᵀ, m_(k+1)ᵀ]
    de/dξ_s     = [(n × q)ᵀ, −nᵀ]

:func:`StationPlaneFrameFactor` holds every hit of one body in one frame: keys the body poses (``k``, and
``k + 1`` when a hit lies after frame ``k``'s time and that frame is a variable) and the poses of the stations
that are variables (the others are constants). Each plane is whitened by its sigma and re-weighted by the
robust kernel inside the factor (``√w(e/σ)·e/σ``, the iteratively re-weighted form, as
:mod:`graphmocap.factors.camera_plane`).
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from graphmocap.factors.camera_plane import _cross
from graphmocap.factors.kernels import weight

__all__ = ["station_plane_errors", "StationPlaneFrameFactor"]


def station_plane_errors(
    pose0: gtsam.Pose3,
    pose1: gtsam.Pose3,
    w: np.ndarray,
    X: np.ndarray,
    Rs: np.ndarray,
    cs: np.ndarray,
    n: np.ndarray,
    want: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Residuals ``e`` (N,) m and, with ``want``, Jacobians (N, 6) on ``pose0``, ``pose1`` and the station.

    Parameters
    ----------
    pose0, pose1 : body poses (body → world) of frames ``k`` and ``k + 1``
    w : (N,) interpolation weights in [0, 1] (the hit's time between the two frames)
    X : (N, 3) photodiodes (body frame, m)
    Rs, cs : (N, 3, 3), (N, 3) the pose (station → world) of each hit's station
    n : (N, 3) station-frame unit normals of the hits' planes
    """
    R0, t0 = pose0.rotation().matrix(), pose0.translation()
    R1, t1 = pose1.rotation().matrix(), pose1.translation()
    p0 = X @ R0.T + t0  # T_k X
    p1 = X @ R1.T + t1  # T_(k+1) X
    p = p0 + w[:, None] * (p1 - p0)  # p = (1 − w) T_k X + w T_(k+1) X
    q = np.einsum("nji,nj->ni", Rs, p - cs)  # q = R_sᵀ (p − c_s)
    e = np.einsum("ni,ni->n", n, q)  # e = n·q
    if not want:
        return e, None, None, None
    g = np.einsum("nij,nj->ni", Rs, n)  # g = R_s n
    m0 = g @ R0  # R_kᵀ g
    m1 = g @ R1
    J0 = (1.0 - w)[:, None] * np.hstack([_cross(X, m0), m0])
    J1 = w[:, None] * np.hstack([_cross(X, m1), m1])
    Js = np.hstack([_cross(n, q), -n])  # [(n × q)ᵀ, −nᵀ]
    return e, J0, J1, Js


def StationPlaneFrameFactor(  # noqa: N802 - named like a GTSAM factor
    key0: int,
    key1: int | None,
    pose1: gtsam.Pose3 | None,
    X: np.ndarray,
    w: np.ndarray,
    normal: np.ndarray,
    sigma: np.ndarray,
    station: np.ndarray,
    station_keys: Sequence[int | None],
    station_poses: Sequence[gtsam.Pose3],
    kernel: str = "none",
    kernel_param: float | None = None,
) -> gtsam.CustomFactor:
    """Every sweep hit of one body in one frame, on its body poses and the stations' poses.

    Parameters
    ----------
    key0 : ``Pose3`` key of the frame's body pose
    key1 : ``Pose3`` key of the next frame's body pose, or None (then ``pose1`` is a constant; with
        ``pose1`` None too, every ``w`` must be 0)
    X : (N, 3) photodiodes (body frame, m); w : (N,) interpolation weights in [0, 1]
    normal : (N, 3) station-frame unit normals; sigma : (N,) plane sigmas (m)
    station : (N,) station index ``s`` of each hit (into the per-station sequences)
    station_keys : per station its ``Pose3`` key (a variable) or None (the constant ``station_poses[s]``)
    kernel, kernel_param : robust kernel on ``e/σ`` (:mod:`graphmocap.factors.kernels`)

    Returns
    -------
    gtsam.CustomFactor of dimension N with a unit noise model: error ``√w(e/σ)·e/σ``.
    """
    X = np.asarray(X, float).reshape(-1, 3).copy()
    w = np.asarray(w, float).reshape(-1).copy()
    nrm = np.asarray(normal, float).reshape(-1, 3).copy()
    sig = np.asarray(sigma, float).reshape(-1).copy()
    st = np.asarray(station, np.int64).reshape(-1).copy()
    n = w.shape[0]
    if not (X.shape[0] == nrm.shape[0] == sig.shape[0] == st.shape[0] == n) or n == 0:
        raise ValueError("StationPlaneFrameFactor: X, w, normal, sigma and station must have the same non-zero length")
    if not np.all(np.isfinite(sig) & (sig > 0)):
        raise ValueError("StationPlaneFrameFactor: sigmas must be positive")
    if np.any((w < 0) | (w > 1)):
        raise ValueError("StationPlaneFrameFactor: interpolation weights must lie in [0, 1]")
    if key1 is None and pose1 is None and np.any(w > 0):
        raise ValueError("StationPlaneFrameFactor: weights > 0 need the next frame's pose (key1 or pose1)")
    keys = [int(key0)]
    slot1 = None
    if key1 is not None and np.any(w > 0):
        slot1 = 1
        keys.append(int(key1))
    sslot: dict[int, int] = {}
    for s in np.unique(st).tolist():
        sk = station_keys[s]
        if sk is not None:
            sslot[s] = len(keys)
            keys.append(int(sk))
    rows_s = {s: np.flatnonzero(st == s) for s in sslot}
    Rs_c = np.stack([station_poses[s].rotation().matrix() for s in st.tolist()])
    cs_c = np.stack([station_poses[s].translation() for s in st.tolist()])
    pose1_c = pose1 if pose1 is not None else gtsam.Pose3()

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        ks = this.keys()
        p0 = values.atPose3(ks[0])
        p1 = values.atPose3(ks[slot1]) if slot1 is not None else (pose1_c if pose1 is not None else p0)
        Rs, cs = Rs_c.copy(), cs_c.copy()
        for s, slot in sslot.items():
            pose = values.atPose3(ks[slot])
            Rs[rows_s[s]] = pose.rotation().matrix()
            cs[rows_s[s]] = pose.translation()
        want = jacobians is not None
        e, J0, J1, Js = station_plane_errors(p0, p1, w, X, Rs, cs, nrm, want)
        z = e / sig  # whitened residual
        sw = np.sqrt(weight(z, kernel, kernel_param)) / sig  # √w(z)/σ: the re-weighted whitening
        if want:
            assert J0 is not None and J1 is not None and Js is not None  # computed when want is set
            jacobians[0] = J0 * sw[:, None]
            if slot1 is not None:
                jacobians[slot1] = J1 * sw[:, None]
            for s, slot in sslot.items():
                J = np.zeros((n, 6))
                r = rows_s[s]
                J[r] = Js[r] * sw[r, None]
                jacobians[slot] = J
        return e * sw

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n), keys, error_func)
