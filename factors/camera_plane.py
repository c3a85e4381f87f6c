"""Point-on-plane factors with the cameras' parameters as variables (self-calibration, bundle adjustment).

A linear camera of pose ``T_c = T_g · O`` (``T_g`` the pose of its *group* — a station whose cameras share
one pose — and ``O`` the camera's fixed offset in it; ``O = I`` for a camera on its own), focal length ``f``
and principal point ``u0`` turns a reading ``u`` into the plane with camera-frame normal
``n_c = (1, 0, −a)/√(1 + a²)``, ``a = (u* − u0)/f``, through its optical centre (``u*``: the reading with a
fixed distortion removed at the current point). A marker at body coordinates ``X`` on the body pose ``T_b``
has camera-frame coordinates ``q = O⁻¹·T_g⁻¹·(T_b·X)``; the residual is its distance from the plane::

    e = n_c · q                                                         [m]

Jacobians (GTSAM's right perturbations ``T ← T·Exp(ξ)``, ``ξ = [ω, v]``), with ``s = T_g⁻¹ p`` the point in
the group frame, ``h = R_O n_c`` the normal there and ``g = R_g h`` in the world::

    de/dξ_b = [(X × R_bᵀg)ᵀ, (R_bᵀg)ᵀ]
    de/dξ_g = [(h × s)ᵀ, −hᵀ]
    de/da   = −(q_z + a·q_x)/(1 + a²)^{3/2},   de/df = de/da·(−a/f),   de/du0 = de/da·(−1/f)

(a fixed distortion's own dependence on the point is left out of the Jacobian — it is second order — while
the error itself is exact).

:func:`CameraPlaneFrameFactor` holds every plane of one body in one frame: its keys are the body pose, the
group poses and the ``[f, u0]`` vectors that are variables (the others are constants); each plane is
whitened by its sigma and re-weighted by the robust kernel inside the factor (``√w(e/σ)·e/σ``, the
iteratively re-weighted form GTSAM's ``noiseModel.Robust`` uses), so per-plane kernels survive the stacking.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gtsam
import numpy as np

from graphmocap.factors.kernels import weight

__all__ = ["camera_plane_errors", "CameraPlaneFrameFactor"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a × b`` of (N, 3) arrays (cheaper than numpy.cross for small N)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def camera_plane_errors(
    body: gtsam.Pose3,
    Rg: np.ndarray,
    tg: np.ndarray,
    Ro: np.ndarray,
    to: np.ndarray,
    f: np.ndarray,
    u0: np.ndarray,
    X: np.ndarray,
    u: np.ndarray,
    undistort: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    want: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Residuals ``e`` (N,) m of N planes and, with ``want``, Jacobians (N, 6) body, (N, 6) group, (N, 2) ``[f, u0]``.

    Parameters
    ----------
    body : the body pose (body → world)
    Rg, tg : (N, 3, 3), (N, 3) group pose of each plane's camera; Ro, to : its offset in the group
    f, u0 : (N,) intrinsics; X : (N, 3) markers (body frame, m); u : (N,) readings
    undistort : ``(u, q) → u*`` for all N planes (q the camera-frame points), or None
    """
    Rb, tb = body.rotation().matrix(), body.translation()
    p = X @ Rb.T + tb  # p = T_b X
    s = np.einsum("nji,nj->ni", Rg, p - tg)  # s = R_gᵀ (p − t_g)
    q = np.einsum("nji,nj->ni", Ro, s - to)  # q = R_Oᵀ (s − t_O)
    ui = u if undistort is None else undistort(u, q)
    a = (ui - u0) / f  # a = (u* − u0)/f
    w = np.sqrt(1.0 + a * a)
    e = (q[:, 0] - a * q[:, 2]) / w  # e = n_c·q, n_c = (1, 0, −a)/√(1+a²)
    if not want:
        return e, None, None, None
    n_c = np.stack([1.0 / w, np.zeros_like(w), -a / w], axis=1)
    h = np.einsum("nij,nj->ni", Ro, n_c)  # h = R_O n_c
    g = np.einsum("nij,nj->ni", Rg, h)  # g = R_g h
    m = g @ Rb  # m = R_bᵀ g
    Jb = np.hstack([_cross(X, m), m])  # [(X × R_bᵀg)ᵀ, (R_bᵀg)ᵀ]
    Jg = np.hstack([_cross(h, s), -h])  # [(h × s)ᵀ, −hᵀ]
    de_da = -(q[:, 2] + a * q[:, 0]) / w**3  # de/da = −(q_z + a q_x)/(1+a²)^{3/2}
    Jk = np.stack([de_da * (-a / f), de_da * (-1.0 / f)], axis=1)
    return e, Jb, Jg, Jk


def CameraPlaneFrameFactor(  # noqa: N802 - named like a GTSAM factor
    body_key: int,
    X: np.ndarray,
    u: np.ndarray,
    sigma: np.ndarray,
    camera: np.ndarray,
    offsets: Sequence[gtsam.Pose3],
    group_of: np.ndarray,
    group_keys: Sequence[int | None],
    group_poses: Sequence[gtsam.Pose3],
    intrinsics_keys: Sequence[int | None],
    intrinsics: np.ndarray,
    undistort: Sequence[Callable[[np.ndarray, np.ndarray], np.ndarray] | None] | None = None,
    kernel: str = "none",
    kernel_param: float | None = None,
    intrinsics_scale: np.ndarray | None = None,
) -> gtsam.CustomFactor:
    """Every plane of one body in one frame, on the body pose and the cameras' parameters.

    Parameters
    ----------
    body_key : ``Pose3`` key of the body pose
    X : (N, 3) markers (body frame, m); u : (N,) readings; sigma : (N,) plane sigmas (m)
    camera : (N,) camera index ``j`` of each plane (into the per-camera sequences below)
    offsets : per camera its pose in its group; group_of : per camera its group index ``g``
    group_keys : per group its ``Pose3`` key (a variable) or None (a constant ``group_poses[g]``)
    intrinsics_keys : per camera its ``Vector2 [f, u0]`` key or None (the constant ``intrinsics[j]``)
    intrinsics : (J, 2) constant ``[f, u0]`` of every camera (used where the key is None)
    undistort : per camera ``(u, q) → u*`` or None
    kernel, kernel_param : robust kernel on ``e/σ`` (:mod:`graphmocap.factors.kernels`)
    intrinsics_scale : (J,) per camera ``s``: an intrinsics variable holds ``[f, u0]/s`` (e.g. ``s = f₀`` makes
        it dimensionless, which keeps the normal equations well scaled); default 1

    Returns
    -------
    gtsam.CustomFactor of dimension N with a unit noise model: error ``√w(e/σ)·e/σ``.
    """
    X = np.asarray(X, float).reshape(-1, 3).copy()
    u = np.asarray(u, float).reshape(-1).copy()
    sig = np.asarray(sigma, float).reshape(-1).copy()
    cam = np.asarray(camera, np.int64).reshape(-1).copy()
    n = u.shape[0]
    if not (X.shape[0] == sig.shape[0] == cam.shape[0] == n) or n == 0:
        raise ValueError("CameraPlaneFrameFactor: X, u, sigma and camera must have the same non-zero length")
    if not np.all(np.isfinite(sig) & (sig > 0)):
        raise ValueError("CameraPlaneFrameFactor: sigmas must be positive")
    group_of = np.asarray(group_of, np.int64)
    used = np.unique(cam)
    used_groups = np.unique(group_of[used])
    keys = [int(body_key)]
    gslot: dict[int, int] = {}
    for g in used_groups.tolist():
        gk = group_keys[g]
        if gk is not None:
            gslot[g] = len(keys)
            keys.append(int(gk))
    kslot: dict[int, int] = {}
    for j in used.tolist():
        ik = intrinsics_keys[j]
        if ik is not None:
            kslot[j] = len(keys)
            keys.append(int(ik))
    gp = group_of[cam]
    Ro = np.stack([offsets[j].rotation().matrix() for j in cam.tolist()])
    to = np.stack([offsets[j].translation() for j in cam.tolist()])
    rows_g = {g: np.flatnonzero(gp == g) for g in gslot}
    rows_k = {j: np.flatnonzero(cam == j) for j in kslot}
    Rg_c = np.stack([group_poses[g].rotation().matrix() for g in gp])
    tg_c = np.stack([group_poses[g].translation() for g in gp])
    k_c = np.asarray(intrinsics, float)[cam].copy()
    k_s = np.ones(len(intrinsics_keys)) if intrinsics_scale is None else np.asarray(intrinsics_scale, float)
    # (undistortion function, its planes' rows) per camera that distorts
    dist: list[tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], np.ndarray]] = []
    for j in used.tolist():
        fn = None if undistort is None else undistort[j]
        if fn is not None:
            dist.append((fn, np.flatnonzero(cam == j)))

    def undist(uu: np.ndarray, q: np.ndarray) -> np.ndarray:
        out = uu.copy()
        for fn, rows in dist:
            out[rows] = fn(uu[rows], q[rows])
        return out

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        ks = this.keys()
        body = values.atPose3(ks[0])
        Rg, tg, kin = Rg_c.copy(), tg_c.copy(), k_c.copy()
        for g, slot in gslot.items():
            pose = values.atPose3(ks[slot])
            Rg[rows_g[g]] = pose.rotation().matrix()
            tg[rows_g[g]] = pose.translation()
        for j, slot in kslot.items():
            kin[rows_k[j]] = k_s[j] * values.atVector(ks[slot])  # [f, u0] = s·k
        want = jacobians is not None
        e, Jb, Jg, Jk = camera_plane_errors(
            body, Rg, tg, Ro, to, kin[:, 0], kin[:, 1], X, u, undist if dist else None, want
        )
        z = e / sig  # whitened residual
        sw = np.sqrt(weight(z, kernel, kernel_param)) / sig  # √w(z)/σ: the re-weighted whitening
        if want:
            assert Jb is not None and Jg is not None and Jk is not None  # computed when want is set
            jacobians[0] = Jb * sw[:, None]
            for g, slot in gslot.items():
                J = np.zeros((n, 6))
                r = rows_g[g]
                J[r] = Jg[r] * sw[r, None]
                jacobians[slot] = J
            for j, slot in kslot.items():
                J = np.zeros((n, 2))
                r = rows_k[j]
                J[r] = Jk[r] * (sw[r, None] * k_s[j])  # d/dk = s·d/d[f, u0]
                jacobians[slot] = J
        return e * sw

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n), keys, error_func)
