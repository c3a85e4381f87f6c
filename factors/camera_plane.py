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

A distorting camera's ``u*`` also depends on the point through ``v = q_y/q_z``; when its ``undistort`` returns
``(u*, du*/dv)`` that dependence is in the Jacobians too (``de/dq += (de/du*)(du*/dv)·(0, 1/q_z, −q_y/q_z²)``);
when it returns ``u*`` alone it is left out (the error itself is exact either way). ``v`` is measured from the
focal line's point nearest the world origin, as :meth:`graphmocap.core.projective.ProjectiveCamera.along` does
(``q_y + c·ŷ``, ``c`` the camera centre, ``ŷ`` its focal line), so sliding the camera along its focal line — the
one thing its planes cannot see — leaves the distortion unchanged too.

Distortion terms as variables (``--refine distortion``): a projective camera's reading
``u = u* + s·(k1 t³ + k2 t⁵ + curve v²)``, ``t = (u* − c)/s``, ``v = q_y/q_z`` (the point's place along the focal
line, at the current estimate) is undistorted by fixed-point iteration with the current terms; implicitly::

    du*/d[k1, k2, curve] = −s·[t³, t⁵, v²] / (1 + 3 k1 t² + 5 k2 t⁴),    de/du* = (de/da)/f

:func:`CameraPlaneFrameFactor` holds every plane of one body in one frame: its keys are the body pose, the
group poses and the ``[f, u0]`` vectors that are variables (the others are constants); each plane is
whitened by its sigma and re-weighted by the robust kernel inside the factor (``√w(e/σ)·e/σ``, the
iteratively re-weighted form GTSAM's ``noiseModel.Robust`` uses), so per-plane kernels survive the stacking.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import gtsam
import numpy as np

from graphmocap.factors.kernels import weight

__all__ = ["camera_plane_errors", "undistort_variable", "CameraPlaneFrameFactor"]

#: fixed-point iterations of the undistortion (|∂Δ/∂u*| ≪ 1: each gains that factor)
_UNDISTORT_ITERATIONS = 12


def undistort_variable(
    u: np.ndarray, q: np.ndarray, base: dict, terms: Sequence[str], values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undistorted readings ``u*`` (N,), ``du*/d(values)`` (N, T) and ``du*/dv`` (N,) of a projective camera's
    distortion (``du*/dv = −2 s·curve·v / (1 + ∂Δ/∂u*)``).

    Parameters
    ----------
    u : (N,) readings; q : (N, 3) camera-frame points (``v = q_y/q_z``)
    base : the distortion dict (``center``, ``scale``, the terms held fixed)
    terms : names of the variable terms (``k1``, ``k2``, ``curve``); values : (T,) their current values
    """
    g = dict(base)
    g.update({k: float(x) for k, x in zip(terms, np.asarray(values, float).reshape(-1), strict=True)})
    c, s = g.get("center", 0.0), g.get("scale", 1.0)
    k1, k2, cv = g.get("k1", 0.0), g.get("k2", 0.0), g.get("curve", 0.0)
    v = q[:, 1] / q[:, 2]  # v = q_y/q_z along the focal line
    ui = np.asarray(u, float).copy()
    for _ in range(_UNDISTORT_ITERATIONS):  # u* ← u − s·(k1 t³ + k2 t⁵ + curve v²)
        t = (ui - c) / s
        ui = u - s * (k1 * t**3 + k2 * t**5 + cv * v * v)
    t = (ui - c) / s
    den = 1.0 + 3.0 * k1 * t**2 + 5.0 * k2 * t**4  # 1 + ∂Δ/∂u*
    basis = {"k1": t**3, "k2": t**5, "curve": v * v}
    du = np.zeros((ui.shape[0], 0))
    if terms:
        du = np.stack([-s * basis[k] / den for k in terms], axis=1)  # du*/dd = −s·∂(Δ/s)/∂d / (1 + ∂Δ/∂u*)
    return ui, du, -2.0 * s * cv * v / den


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
    undistort: Callable[[np.ndarray, np.ndarray], np.ndarray | tuple[np.ndarray, np.ndarray]] | None = None,
    want: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Residuals ``e`` (N,) m of N planes and, with ``want``, Jacobians (N, 6) body, (N, 6) group, (N, 2) ``[f, u0]``.

    Parameters
    ----------
    body : the body pose (body → world)
    Rg, tg : (N, 3, 3), (N, 3) group pose of each plane's camera; Ro, to : its offset in the group
    f, u0 : (N,) intrinsics; X : (N, 3) markers (body frame, m); u : (N,) readings
    undistort : ``(u, q) → u*`` or ``(u, q) → (u*, du*/dv)`` for all N planes (q the camera-frame points), or None
    """
    Rb, tb = body.rotation().matrix(), body.translation()
    p = X @ Rb.T + tb  # p = T_b X
    s = np.einsum("nji,nj->ni", Rg, p - tg)  # s = R_gᵀ (p − t_g)
    q = np.einsum("nji,nj->ni", Ro, s - to)  # q = R_Oᵀ (s − t_O)
    # v is measured from the focal line's point nearest the world origin (as ProjectiveCamera.along does), so a
    # slide of the camera along its focal line does not change it: q_v = q + (c·ŷ) ŷ_c, c the centre, ŷ the line
    hy = Ro[:, :, 1]  # the focal line ŷ in the group frame (R_O e_y)
    gt = np.einsum("nji,nj->ni", Rg, tg)  # R_gᵀ t_g
    cy = np.einsum("ni,ni->n", gt + to, hy)  # c·ŷ = (R_gᵀ t_g + t_O)·h_y
    qv = q.copy()
    qv[:, 1] += cy
    out = u if undistort is None else undistort(u, qv)
    ui, duv = out if isinstance(out, tuple) else (out, None)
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
    if duv is not None:  # u* moves with the point through v = q_y/q_z
        c = de_da / f * duv  # (de/du*)(du*/dv)
        gq = np.stack([np.zeros_like(c), c / q[:, 2], -c * qv[:, 1] / q[:, 2] ** 2], axis=1)  # de/dq via v
        hs = np.einsum("nij,nj->ni", Ro, gq)  # group frame
        ms = np.einsum("nij,nj->ni", Rg, hs) @ Rb  # body frame: R_bᵀ R_g R_O gq
        Jb = Jb + np.hstack([_cross(X, ms), ms])
        Jg = Jg + np.hstack([_cross(hs, s), -hs])
        cz = (c / q[:, 2])[:, None]  # and via c·ŷ: d(c·ŷ)/dξ_g = [(h_y × R_gᵀ t_g)ᵀ, h_yᵀ]
        Jg = Jg + cz * np.hstack([_cross(hy, gt), hy])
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
    distortion_keys: Sequence[int | None] | None = None,
    distortion_models: Sequence[tuple[dict, tuple[str, ...]] | None] | None = None,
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
    distortion_keys : per camera the key of a ``Vector`` of distortion terms (a variable) or None
    distortion_models : per camera with a distortion key ``(base, terms)``: ``base`` the distortion dict
        (``center``, ``scale`` and the terms held fixed), ``terms`` the names of the variable's entries (any of
        ``k1``, ``k2``, ``curve``, in that order); such a camera's ``undistort`` entry is ignored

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
    dslot: dict[int, int] = {}
    for j in used.tolist():
        dk = None if distortion_keys is None else distortion_keys[j]
        if dk is not None:
            if distortion_models is None or distortion_models[j] is None:
                raise ValueError(f"CameraPlaneFrameFactor: camera index {j} has a distortion key but no model")
            dslot[j] = len(keys)
            keys.append(int(dk))
    rows_d = {j: np.flatnonzero(cam == j) for j in dslot}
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
        fn = None if undistort is None or j in dslot else undistort[j]
        if fn is not None:
            dist.append((fn, np.flatnonzero(cam == j)))

    def undist(
        uu: np.ndarray, q: np.ndarray, dvals: dict | None = None, grads: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        out = uu.copy()
        duv = np.zeros_like(uu)
        for fn, rows in dist:
            r = fn(uu[rows], q[rows])
            if isinstance(r, tuple):
                out[rows], duv[rows] = r
            else:
                out[rows] = r
        for j, (terms, dvec) in (dvals or {}).items():
            r = rows_d[j]
            base = distortion_models[j][0]  # type: ignore[index]
            ui, du, dv = undistort_variable(uu[r], q[r], base, terms, dvec)
            out[r], duv[r] = ui, dv
            if grads is not None:
                grads[j] = du
        return out, duv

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
        dvals = {j: (distortion_models[j][1], values.atVector(ks[slot])) for j, slot in dslot.items()}  # type: ignore[index]
        grads: dict[int, np.ndarray] = {}
        und = partial(undist, dvals=dvals, grads=grads) if (dist or dvals) else None

        e, Jb, Jg, Jk = camera_plane_errors(body, Rg, tg, Ro, to, kin[:, 0], kin[:, 1], X, u, und, want)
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
            for j, slot in dslot.items():
                r = rows_d[j]
                J = np.zeros((n, grads[j].shape[1]))
                J[r] = (-Jk[r, 1] * sw[r])[:, None] * grads[j]  # de/dd = (de/du*)(du*/dd), de/du* = −de/du0
                jacobians[slot] = J
        return e * sw

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n), keys, error_func)
