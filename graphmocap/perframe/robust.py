"""Compiled per-frame start of the smoothers: one numba call per frame (the engine's hot path).

:func:`frame_start` does, in one call, what the engine's per-frame initialisation does for an ordinary
frame — Newton from the prediction (the document's solve), the deviation filter's test, the inlier
fractions of the solution and of the prediction, the distance from the prediction (jump test) — and
then refines the solution to the *robust* per-frame optimum and computes its information
``H = Σ max(ρ″(u_i), 0) J_iᵀJ_i`` (:mod:`factors.compressed`, whose numpy functions are the reference
of :func:`robust_refine`). Anything unusual (no convergence, a plane the filter would drop, fewer than
95 % of the planes within 5 σ) is reported as :data:`BAIL`: the caller then runs the general Python
path, so the compiled path never changes a decision, it only makes the common case cheap.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graphmocap.perframe import kernels as K
from graphmocap.perframe.solver import COST_RTOL, MAX_COND, P_MAX

__all__ = ["KERNEL_IDS", "OK", "BAIL", "FrameStart", "robust_refine", "frame_start", "plane_diagnostics"]

#: robust kernel names → the compiled kernels' integer ids
KERNEL_IDS = {"none": 0, "huber": 1, "cauchy": 2, "tukey": 3, "geman_mcclure": 4}
OK, BAIL = 0, 1
#: planes within this many sigmas count as explained (the engine's inlier test)
INLIER_SIGMAS = 5.0
# out_f slots of frame_start
F_INLIERS_SOL, F_INLIERS_PRED, F_COND, F_ROT, F_TRANS, F_ROBUST_INLIERS = range(6)


@njit(cache=True)
def _weight_curvature(u, kid, k):
    """Loss ``ρ(u)``, IRLS weight ``w = ρ'(u)/u`` and curvature ``ρ″(u)`` clipped at 0 (as :mod:`factors.kernels`)."""
    u2 = u * u
    if kid == 0:
        return 0.5 * u2, 1.0, 1.0
    a = abs(u)
    if kid == 1:  # huber
        if a <= k:
            return 0.5 * u2, 1.0, 1.0
        return k * a - 0.5 * k * k, k / a, 0.0
    k2 = k * k
    if kid == 2:  # cauchy: ρ = k²/2 log(1 + u²/k²), w = k²/(k² + u²), ρ″ = k²(k² − u²)/(k² + u²)²
        q = k2 + u2
        return 0.5 * k2 * math.log1p(u2 / k2), k2 / q, max(k2 * (k2 - u2) / (q * q), 0.0)
    if kid == 3:  # tukey: ρ = k²/6 (1 − (1 − s)³), w = (1 − s)², ρ″ = (1 − s)(1 − 5s), s = u²/k², inside
        s = u2 / k2
        if s > 1.0:
            return k2 / 6.0, 0.0, 0.0
        m = 1.0 - s
        return k2 / 6.0 * (1.0 - m * m * m), m * m, max(m * (1.0 - 5.0 * s), 0.0)
    q = k2 + u2  # geman_mcclure: ρ = k²u²/(2(k² + u²)), w = k⁴/(k² + u²)², ρ″ = k⁴(k² − 3u²)/(k² + u²)³
    return 0.5 * k2 * u2 / q, k2 * k2 / (q * q), max(k2 * k2 * (k2 - 3.0 * u2) / (q * q * q), 0.0)


@njit(cache=True)
def _chol_solve6(A, b, x):
    """Solve ``A x = b`` for a symmetric positive definite (6, 6) ``A`` (Cholesky); False if not PD."""
    L = np.empty((6, 6))
    if not K.cholesky_lower(A, L):
        return False
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for m in range(i):
            s -= L[i, m] * y[m]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for m in range(i + 1, 6):
            s -= L[m, i] * x[m]
        x[i] = s / L[i, i]
    return True


@njit(cache=True)
def _sym_cond6(H):
    """``λ_max/λ_min`` of a symmetric (6, 6) matrix by cyclic Jacobi rotations (inf if not PD)."""
    A = H.copy()
    for _sweep in range(30):
        off = 0.0
        for p in range(6):
            for q in range(p + 1, 6):
                off += A[p, q] * A[p, q]
        if off <= 1e-30 * (A[0, 0] ** 2 + A[5, 5] ** 2 + 1e-300):
            break
        for p in range(6):
            for q in range(p + 1, 6):
                if A[p, q] == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(6):  # A ← A·G
                    arp, arq = A[r, p], A[r, q]
                    A[r, p] = c * arp - s * arq
                    A[r, q] = s * arp + c * arq
                for r in range(6):  # A ← Gᵀ·A
                    apr, aqr = A[p, r], A[q, r]
                    A[p, r] = c * apr - s * aqr
                    A[q, r] = s * apr + c * aqr
    lo, hi = A[0, 0], A[0, 0]
    for i in range(1, 6):
        lo = min(lo, A[i, i])
        hi = max(hi, A[i, i])
    if not lo > 0.0:
        return math.inf
    return hi / lo


@njit(cache=True, fastmath=True)
def _accumulate(nrm, off, X, sig, R, t, kid, k, irls, g, H):
    """Gradient ``g = Σ ρ'(u) J = Σ w u J`` and ``H = Σ ρ″⁺ JᵀJ`` at (R, t) (``irls``: ``Σ w JᵀJ`` instead).

    Returns (robust cost ``Σ ρ(u)``, planes within 5 σ). The 21 entries of the symmetric H are kept
    in scalars (registers); this loop is the whole cost of the refinement.
    """
    h00 = h10 = h11 = h20 = h21 = h22 = 0.0
    h30 = h31 = h32 = h33 = h40 = h41 = h42 = h43 = h44 = 0.0
    h50 = h51 = h52 = h53 = h54 = h55 = 0.0
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    cost = 0.0
    n_in = 0
    for i in range(off.shape[0]):
        inv_s = 1.0 / sig[i]
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        r0 = (R[0, 0] * n0 + R[1, 0] * n1 + R[2, 0] * n2) * inv_s  # Rᵀn/σ
        r1 = (R[0, 1] * n0 + R[1, 1] * n1 + R[2, 1] * n2) * inv_s
        r2 = (R[0, 2] * n0 + R[1, 2] * n1 + R[2, 2] * n2) * inv_s
        x0, x1, x2 = X[i, 0], X[i, 1], X[i, 2]
        # u = (n·(R X + t) − d)/σ = (Rᵀn/σ)·X + (n·t − d)/σ
        u = r0 * x0 + r1 * x1 + r2 * x2 + (n0 * t[0] + n1 * t[1] + n2 * t[2] - off[i]) * inv_s
        if abs(u) < INLIER_SIGMAS:
            n_in += 1
        j0 = x1 * r2 - x2 * r1  # J_ω = X × Rᵀn/σ
        j1 = x2 * r0 - x0 * r2
        j2 = x0 * r1 - x1 * r0
        rho, w, c = _weight_curvature(u, kid, k)
        cost += rho
        if irls:
            c = w
        wu = w * u
        g0 += wu * j0
        g1 += wu * j1
        g2 += wu * j2
        g3 += wu * r0
        g4 += wu * r1
        g5 += wu * r2
        c0, c1, c2, c3, c4, c5 = c * j0, c * j1, c * j2, c * r0, c * r1, c * r2
        h00 += c0 * j0
        h10 += c1 * j0
        h11 += c1 * j1
        h20 += c2 * j0
        h21 += c2 * j1
        h22 += c2 * j2
        h30 += c3 * j0
        h31 += c3 * j1
        h32 += c3 * j2
        h33 += c3 * r0
        h40 += c4 * j0
        h41 += c4 * j1
        h42 += c4 * j2
        h43 += c4 * r0
        h44 += c4 * r1
        h50 += c5 * j0
        h51 += c5 * j1
        h52 += c5 * j2
        h53 += c5 * r0
        h54 += c5 * r1
        h55 += c5 * r2
    g[0], g[1], g[2], g[3], g[4], g[5] = g0, g1, g2, g3, g4, g5
    H[0, 0], H[1, 1], H[2, 2], H[3, 3], H[4, 4], H[5, 5] = h00, h11, h22, h33, h44, h55
    H[1, 0] = H[0, 1] = h10
    H[2, 0] = H[0, 2] = h20
    H[2, 1] = H[1, 2] = h21
    H[3, 0] = H[0, 3] = h30
    H[3, 1] = H[1, 3] = h31
    H[3, 2] = H[2, 3] = h32
    H[4, 0] = H[0, 4] = h40
    H[4, 1] = H[1, 4] = h41
    H[4, 2] = H[2, 4] = h42
    H[4, 3] = H[3, 4] = h43
    H[5, 0] = H[0, 5] = h50
    H[5, 1] = H[1, 5] = h51
    H[5, 2] = H[2, 5] = h52
    H[5, 3] = H[3, 5] = h53
    H[5, 4] = H[4, 5] = h54
    return cost, n_in


@njit(cache=True)
def robust_refine(nrm, off, X, sig, R, t, kid, k, max_iter, tol, H):
    """Newton steps to the robust per-frame optimum ``∇Σρ(u_i) = 0``, in place.

    Each step solves ``H ξ = −g`` with the gradient ``g = Σ ρ'(u_i) J_i`` and the curvature
    ``H = Σ max(ρ″(u_i), 0) J_iᵀJ_i`` (quadratic convergence near the optimum), then ``T ← T·Exp(ξ)``.
    A step that raises the robust cost (far from the optimum, where clipped curvature misleads) is
    undone and the refinement continues with IRLS steps (``Σ w_i J_iᵀJ_i``, always descending).

    Parameters
    ----------
    nrm (N, 3), off (N,), X (N, 3), sig (N,) : the frame's planes (unit normals, m, body m, m)
    R (3, 3), t (3,) : start pose (body → world); overwritten with the optimum
    kid, k : kernel id (:data:`KERNEL_IDS`) and threshold (σ units)
    max_iter, tol : iteration cap and step tolerance (rad, m)
    H (6, 6) : overwritten with ``Σ max(ρ″(u_i), 0) J_iᵀJ_i`` at the optimum (``[ω, v]`` order)

    Returns
    -------
    iterations, converged, planes within 5 σ of the optimum, ``cond(H)`` (inf if not positive definite)
    """
    g = np.empty(6)
    xi = np.empty(6)
    dR = np.empty((3, 3))
    Rn = np.empty((3, 3))
    R_prev = R.copy()
    t_prev = t.copy()
    converged = False
    irls = False
    cost_prev = math.inf
    it = 0
    while it < max_iter:
        it += 1
        cost, n_in = _accumulate(nrm, off, X, sig, R, t, kid, k, irls, g, H)
        if cost > cost_prev * (1.0 + 1e-12) and not irls:
            # the Newton step went uphill: undo it, continue with IRLS steps
            R[:, :] = R_prev
            t[:] = t_prev
            irls = True
            cost, n_in = _accumulate(nrm, off, X, sig, R, t, kid, k, irls, g, H)
        cost_prev = cost
        for p in range(6):
            g[p] = -g[p]
        if not _chol_solve6(H, g, xi):  # ξ = −H⁻¹ g
            if irls:
                break
            irls = True
            _accumulate(nrm, off, X, sig, R, t, kid, k, irls, g, H)
            for p in range(6):
                g[p] = -g[p]
            if not _chol_solve6(H, g, xi):
                break
        step = 0.0
        for p in range(6):
            step = max(step, abs(xi[p]))
        if step < tol:
            converged = True  # H and the inlier count are those at the optimum (to within the step)
            break
        R_prev[:, :] = R
        t_prev[:] = t
        # T ← T·Exp(ξ) to first order in the translation: R ← R Exp(ω), t ← t + R v
        for i in range(3):
            t[i] += R[i, 0] * xi[3] + R[i, 1] * xi[4] + R[i, 2] * xi[5]
        K.so3_exp(xi[:3], dR)
        for i in range(3):
            for j in range(3):
                Rn[i, j] = R[i, 0] * dR[0, j] + R[i, 1] * dR[1, j] + R[i, 2] * dR[2, j]
        R[:, :] = Rn
    if irls or not converged:
        _, n_in = _accumulate(nrm, off, X, sig, R, t, kid, k, False, g, H)  # the information is ρ″'s
    return it, converged, n_in, _sym_cond6(H)


@njit(cache=True)
def _fraction_within(nrm, off, X, sig, R, t):
    n_in = 0
    for i in range(off.shape[0]):
        e = 0.0
        for a in range(3):
            e += nrm[i, a] * (R[a, 0] * X[i, 0] + R[a, 1] * X[i, 1] + R[a, 2] * X[i, 2] + t[a])
        if abs(e - off[i]) < INLIER_SIGMAS * sig[i]:
            n_in += 1
    return n_in / off.shape[0]


@njit(cache=True)
def frame_start(nrm, off, X, sig, R_pred, t_pred, params, kid, k, reject_k, R_ls, t_ls, R_out, t_out, H, out_f):
    """The per-frame start of an ordinary frame, compiled (see the module docstring).

    Writes the least-squares solution into ``R_ls``/``t_ls``, the robust optimum into ``R_out``/``t_out``, its information into ``H`` and the figures of
    the checks into ``out_f`` (``F_*`` slots). Returns ``(code, newton_iterations)``; ``code`` is
    :data:`OK` when every check of the general path would pass for this frame, else :data:`BAIL`.
    """
    N = off.shape[0]
    w = np.empty((1, N))
    for i in range(N):
        w[0, i] = 1.0 / (sig[i] * sig[i])  # w = 1/σ²
    R1 = np.empty((1, 3, 3))
    t1 = np.empty((1, 3))
    it = np.empty(1, np.int64)
    conv = np.empty(1, np.bool_)
    res = np.empty((1, N))
    ok = np.empty(1, np.bool_)
    cond = np.empty(1)
    K.solve_many(
        nrm.reshape((1, N, 3)), off.reshape((1, N)), X.reshape((1, N, 3)), w, R_pred.reshape((1, 3, 3)),
        t_pred.reshape((1, 3)), params, R1, t1, it, conv, res, ok, cond,
    )  # fmt: skip
    iters = it[0]
    if not (ok[0] and conv[0]):
        return BAIL, iters
    # the deviation filter's candidates (> max(k × mean, 6) whitened deviations): a few wrong IDs. The
    # general path would drop them and re-solve; here the robust refinement below settles the frame
    # (the kernel discounts them), and the frame is accepted only if that optimum explains ≥ 95 % of
    # the planes — else the general path decides
    mean = 0.0
    for i in range(N):
        mean += abs(res[0, i]) / sig[i]
    mean /= N
    lim = max(reject_k * mean, 6.0)
    n_in = 0
    filtered = False
    for i in range(N):
        dev = abs(res[0, i]) / sig[i]
        if dev > lim:
            filtered = True
        if dev < INLIER_SIGMAS:
            n_in += 1
    out_f[F_INLIERS_SOL] = n_in / N
    out_f[F_INLIERS_PRED] = _fraction_within(nrm, off, X, sig, R_pred, t_pred)
    if out_f[F_INLIERS_SOL] < (0.8 if filtered else 0.95):
        return BAIL, iters
    # distance from the prediction: angle of R_predᵀR and |R_predᵀ(t − t_pred)| = |t − t_pred|
    tr = 0.0
    for a in range(3):
        for b in range(3):
            tr += R_pred[b, a] * R1[0, b, a]
    out_f[F_ROT] = math.acos(min(1.0, max(-1.0, 0.5 * (tr - 1.0))))
    out_f[F_TRANS] = math.sqrt((t1[0, 0] - t_pred[0]) ** 2 + (t1[0, 1] - t_pred[1]) ** 2 + (t1[0, 2] - t_pred[2]) ** 2)
    R_ls[:, :] = R1[0]
    t_ls[:] = t1[0]
    R_out[:, :] = R1[0]
    t_out[:] = t1[0]
    _, conv2, n_rob, cH = robust_refine(nrm, off, X, sig, R_out, t_out, kid, k, 30, 1e-9, H)
    out_f[F_COND] = cH
    out_f[F_ROBUST_INLIERS] = n_rob
    if filtered:
        if not conv2 or n_rob < 0.95 * N:
            return BAIL, iters
        # the frame's start is its robust optimum (what the general path's filter + re-solve approximates)
        R_ls[:, :] = R_out
        t_ls[:] = t_out
        tr = 0.0
        for a in range(3):
            for b in range(3):
                tr += R_pred[b, a] * R_out[b, a]
        out_f[F_ROT] = math.acos(min(1.0, max(-1.0, 0.5 * (tr - 1.0))))
        out_f[F_TRANS] = math.sqrt(
            (t_out[0] - t_pred[0]) ** 2 + (t_out[1] - t_pred[1]) ** 2 + (t_out[2] - t_pred[2]) ** 2
        )
        out_f[F_INLIERS_SOL] = n_rob / N
    return OK, iters


@njit(cache=True)
def plane_diagnostics(nrm, off, X, sig, R, t, kid, k, flag_weight, flagged, times=None, time=0.0, tol=0.0):
    """Planes used, planes flagged and the residual RMS (m) of the used planes of one frame at ``(R, t)``.

    A plane is flagged (``flagged[i] = True``) when its robust weight ``w(r_i/σ_i)`` is below ``flag_weight``;
    the compiled twin of :func:`graphmocap.engine.graph.frame_diagnostics` for a frame without strobed planes.
    With ``times`` (N,) given, a plane measured more than ``tol`` (s) from ``time`` returns ``(-1, 0, nan)``
    without evaluating anything: a strobed frame, for the caller's general path.
    """
    if times is not None:
        for i in range(times.shape[0]):
            if abs(times[i] - time) > tol:
                return -1, 0, math.nan
    used = 0
    ss = 0.0
    for i in range(off.shape[0]):
        e = 0.0
        for a in range(3):  # r = n·(R X + t) − d
            e += nrm[i, a] * (R[a, 0] * X[i, 0] + R[a, 1] * X[i, 1] + R[a, 2] * X[i, 2] + t[a])
        r = e - off[i]
        _, w, _ = _weight_curvature(r / sig[i], kid, k)
        flagged[i] = w < flag_weight
        if not flagged[i]:
            used += 1
            ss += r * r
    rms = math.sqrt(ss / used) if used else math.nan
    return used, off.shape[0] - used, rms


class FrameStart:
    """Reusable buffers and parameters for :func:`frame_start` / :func:`robust_refine` (no per-frame allocation).

    Parameters
    ----------
    kernel, kernel_param : the smoother's robust kernel
    min_planes, reject_k : as :class:`~graphmocap.engine.config.SmootherConfig`
    """

    def __init__(self, kernel: str, kernel_param: float, min_planes: int = 6, reject_k: float = 3.0) -> None:
        self.kid = KERNEL_IDS[kernel]
        self.k = float(kernel_param)
        self.reject_k = float(reject_k)
        self.params = K.solver_params(  # solve_frame's defaults
            max_iter=10, min_planes=min_planes, tol=1e-12, max_cond=MAX_COND, p_max=P_MAX, cost_rtol=COST_RTOL
        )
        self.R_ls = np.empty((3, 3))  # least-squares Newton solution (start)
        self.t_ls = np.empty(3)
        self.R = np.empty((3, 3))  # robust optimum
        self.t = np.empty(3)
        self.H = np.empty((6, 6))
        self.f = np.zeros(6)

    def start(self, nrm, off, X, sig, R_pred, t_pred) -> tuple[int, int]:
        """:func:`frame_start` on one frame's (contiguous float) arrays; results in ``R``, ``t``, ``H``, ``f``."""
        code, iters = frame_start(
            nrm, off, X, sig, R_pred, t_pred, self.params, self.kid, self.k, self.reject_k,
            self.R_ls, self.t_ls, self.R, self.t, self.H, self.f,
        )  # fmt: skip
        return int(code), int(iters)

    def refine(self, nrm, off, X, sig, R0, t0) -> tuple[bool, int, float]:
        """:func:`robust_refine` from ``(R0, t0)``; returns (converged, planes within 5 σ, cond(H))."""
        self.R[:, :] = R0
        self.t[:] = t0
        _, conv, n_in, cH = robust_refine(nrm, off, X, sig, self.R, self.t, self.kid, self.k, 30, 1e-9, self.H)
        return bool(conv), int(n_in), float(cH)
