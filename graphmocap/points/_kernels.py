"""numba kernels of the marker smoothers: Kalman filter, Rauch–Tung–Striebel and fixed-lag passes.

State of a marker at node ``j`` (time ``t_j``): ``x = [p, v]`` (m, m/s). White noise on acceleration
with PSD ``q`` per axis between nodes ``Δ = t_{j+1} − t_j`` apart:

    x_{j+1} = Φ x_j + w,   Φ = [[I, Δ I], [0, I]],   w ~ N(0, Q),   Q = q [[Δ³/3 I, Δ²/2 I], [Δ²/2 I, Δ I]].

A plane ``n·p = d`` with sigma ``σ`` and robust weight ``w`` is the scalar measurement ``h x = d`` with
``h = [nᵀ, 0]`` and variance ``σ²/w``. The model is linear and Gaussian for fixed weights, so the filter +
RTS smoother is its exact least-squares solution (the same optimum as a GTSAM linear factor graph of the
same factors; ``tests/test_points_smoother.py`` checks both agree).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

K_NONE, K_HUBER, K_CAUCHY, K_TUKEY, K_GM = range(5)
KERNEL_IDS = {"none": K_NONE, "huber": K_HUBER, "cauchy": K_CAUCHY, "tukey": K_TUKEY, "geman_mcclure": K_GM}


@njit(cache=True)
def kernel_weight(u, c, kind):
    """IRLS weight ``w(u)`` of a whitened residual ``u`` for threshold ``c``."""
    a = abs(u)
    if kind == K_HUBER:
        return 1.0 if a <= c else c / a  # w = min(1, c/|u|)
    if kind == K_CAUCHY:
        return 1.0 / (1.0 + (u / c) ** 2)  # w = 1/(1 + (u/c)²)
    if kind == K_TUKEY:
        return (1.0 - (u / c) ** 2) ** 2 if a < c else 0.0  # w = (1 − (u/c)²)² inside c
    if kind == K_GM:
        return (c * c / (c * c + u * u)) ** 2  # w = (c²/(c² + u²))²
    return 1.0


@njit(cache=True)
def _mm(A, B):
    """A B for (6, 6) matrices (scalar loops: no BLAS needed by numba)."""
    out = np.zeros((6, 6))
    for i in range(6):
        for k in range(6):
            a = A[i, k]
            if a != 0.0:
                for j in range(6):
                    out[i, j] += a * B[k, j]
    return out


@njit(cache=True)
def _mmt(A, B):
    """A Bᵀ for (6, 6) matrices."""
    out = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += A[i, k] * B[j, k]
            out[i, j] = s
    return out


@njit(cache=True)
def _mv(A, x):
    """A x for a (6, 6) matrix and a (6,) vector."""
    out = np.empty(6)
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += A[i, k] * x[k]
        out[i] = s
    return out


@njit(cache=True)
def _chol_solve(S, B):
    """X with S X = B for symmetric positive definite (6, 6) S (Cholesky S = L Lᵀ), B (6, 6)."""
    L = np.zeros((6, 6))
    for j in range(6):
        s = S[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s) if s > 0.0 else 1e-300
        for i in range(j + 1, 6):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    X = B.copy()
    for c in range(6):
        for i in range(6):  # L y = b
            s = X[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(5, -1, -1):  # Lᵀ x = y
            s = X[i, c]
            for k in range(i + 1, 6):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]
    return X


@njit(cache=True)
def transition(dt, q, Phi, Q):
    """Fill the WNOA ``Φ`` and ``Q`` (6, 6) of a step ``dt`` (s) with PSD ``q``."""
    for i in range(6):
        for j in range(6):
            Phi[i, j] = 0.0
            Q[i, j] = 0.0
        Phi[i, i] = 1.0
    for a in range(3):
        Phi[a, 3 + a] = dt  # p' = p + Δ v
        Q[a, a] = q * dt**3 / 3.0  # q Δ³/3
        Q[a, 3 + a] = q * dt**2 / 2.0  # q Δ²/2
        Q[3 + a, a] = q * dt**2 / 2.0
        Q[3 + a, 3 + a] = q * dt  # q Δ


@njit(cache=True)
def _scalar_update(x, P, n0, n1, n2, d, var):
    """Kalman update of (x, P) in place with ``nᵀp = d``, variance ``var`` (Joseph form)."""
    # Ph = P hᵀ, S = h P hᵀ + var
    Ph = np.empty(6)
    for i in range(6):
        Ph[i] = P[i, 0] * n0 + P[i, 1] * n1 + P[i, 2] * n2
    S = Ph[0] * n0 + Ph[1] * n1 + Ph[2] * n2 + var
    if not (S > 0.0):
        return
    r = d - (x[0] * n0 + x[1] * n1 + x[2] * n2)
    K = Ph / S  # K = P hᵀ / S
    for i in range(6):
        x[i] += K[i] * r
    # Joseph: P ← (I − K h) P (I − K h)ᵀ + K var Kᵀ = P − K Phᵀ − Ph Kᵀ + K (hPhᵀ + var) Kᵀ
    for i in range(6):
        for j in range(6):
            P[i, j] = P[i, j] - K[i] * Ph[j] - Ph[i] * K[j] + K[i] * K[j] * S
    for i in range(6):
        for j in range(i + 1, 6):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@njit(cache=True)
def consensus_weights(pn, pd, ps, lo, hi, c, w, min_count):
    """The largest set of planes of ``lo:hi`` that agree on one point; when it has at least ``min_count`` planes,
    ``w[lo:hi]`` is set to it (1 inside, 0 outside). Returns its size.

    Every well-conditioned triple among the first 20 planes gives a point (Cramer's rule); a plane agrees when
    ``|n·p − d| <= c σ``. The triple with the most agreeing planes wins (ties: the smaller sum of squared
    whitened residuals). Used where the prediction cannot be trusted (first fix, prior conflict), so that a
    few wrong IDs cannot pull the start of the robust re-weighting.
    """
    m = min(hi - lo, 20)
    best_n = -1
    best_cost = 0.0
    bp0, bp1, bp2 = 0.0, 0.0, 0.0
    for a in range(lo, lo + m):
        for b in range(a + 1, lo + m):
            for e in range(b + 1, lo + m):
                # det [n_a; n_b; n_e]
                c0 = pn[b, 1] * pn[e, 2] - pn[b, 2] * pn[e, 1]
                c1 = pn[b, 2] * pn[e, 0] - pn[b, 0] * pn[e, 2]
                c2 = pn[b, 0] * pn[e, 1] - pn[b, 1] * pn[e, 0]
                det = pn[a, 0] * c0 + pn[a, 1] * c1 + pn[a, 2] * c2
                if abs(det) < 0.05:
                    continue
                # p = (d_a (n_b × n_e) + d_b (n_e × n_a) + d_e (n_a × n_b)) / det
                q0 = pn[e, 1] * pn[a, 2] - pn[e, 2] * pn[a, 1]
                q1 = pn[e, 2] * pn[a, 0] - pn[e, 0] * pn[a, 2]
                q2 = pn[e, 0] * pn[a, 1] - pn[e, 1] * pn[a, 0]
                r0 = pn[a, 1] * pn[b, 2] - pn[a, 2] * pn[b, 1]
                r1 = pn[a, 2] * pn[b, 0] - pn[a, 0] * pn[b, 2]
                r2 = pn[a, 0] * pn[b, 1] - pn[a, 1] * pn[b, 0]
                p0 = (pd[a] * c0 + pd[b] * q0 + pd[e] * r0) / det
                p1 = (pd[a] * c1 + pd[b] * q1 + pd[e] * r1) / det
                p2 = (pd[a] * c2 + pd[b] * q2 + pd[e] * r2) / det
                n_in = 0
                cost = 0.0
                for i in range(lo, hi):
                    u = (pn[i, 0] * p0 + pn[i, 1] * p1 + pn[i, 2] * p2 - pd[i]) / ps[i]
                    if abs(u) <= c:
                        n_in += 1
                        cost += u * u
                if n_in > best_n or (n_in == best_n and cost < best_cost):
                    best_n, best_cost = n_in, cost
                    bp0, bp1, bp2 = p0, p1, p2
    if best_n < min_count:
        return best_n
    for i in range(lo, hi):
        u = (pn[i, 0] * bp0 + pn[i, 1] * bp1 + pn[i, 2] * bp2 - pd[i]) / ps[i]
        w[i] = 1.0 if abs(u) <= c else 0.0
    return best_n


@njit(cache=True)
def robust_update(x, P, pn, pd, ps, w, lo, hi, c, kind, w_cut, robust_iters):
    """Robust Kalman update of the prediction (x (3,) or (6,) m, m/s; P) with planes ``lo:hi`` (normals ``pn``,
    offsets ``pd`` m, sigmas ``ps`` m): IRLS with leave-one-out residuals, the weights ``w`` updated in place;
    planes below ``w_cut`` are left out. Returns (x⁺, P⁺). Shared by :func:`forward_filter` and the
    incremental tracker (``points._stream``)."""
    xu = x.copy()
    Pu = P.copy()
    n_iter = robust_iters
    for it in range(n_iter + 1):
        xu = x.copy()
        Pu = P.copy()
        for i in range(lo, hi):
            if w[i] > 1e-12 and w[i] >= w_cut:
                _scalar_update(xu, Pu, pn[i, 0], pn[i, 1], pn[i, 2], pd[i], ps[i] ** 2 / w[i])
        if it == n_iter or hi == lo:
            break
        moved = 0.0
        for i in range(lo, hi):
            n0, n1, n2 = pn[i, 0], pn[i, 1], pn[i, 2]
            r = n0 * xu[0] + n1 * xu[1] + n2 * xu[2] - pd[i]
            s = 0.0  # s = n P⁺ nᵀ
            for a in range(3):
                s += pn[i, a] * (Pu[a, 0] * n0 + Pu[a, 1] * n1 + Pu[a, 2] * n2)
            sig2 = ps[i] ** 2
            if w[i] > 1e-12 and w[i] >= w_cut:  # leave this plane out: r₋ = r v/(v − s), s₋ = s v/(v − s), v = σ²/w
                v = sig2 / w[i]
                den = max(v - s, 1e-12 * v)
                r = r * v / den
                s = s * v / den
            wn = kernel_weight(r / math.sqrt(sig2 + s), c, kind)  # u = r₋ / sqrt(σ² + n P₋ nᵀ)
            moved = max(moved, abs(wn - w[i]))
            w[i] = wn
        if moved < 1e-4:
            n_iter = it + 1  # one more update with the settled weights, then stop
    return xu, Pu


@njit(cache=True)
def forward_filter(t, start, pn, pd, ps, w, q, x0, P0, kind, c, robust_iters, gate, gate_after_s, w_cut, q_step=None):
    """Kalman filter over the nodes of one marker.

    Parameters
    ----------
    t : (J,) node times (s), increasing
    start : (J + 1,) plane offsets: node ``j`` holds planes ``start[j]:start[j+1]``
    pn : (P, 3) normals; pd : (P,) offsets (m); ps : (P,) sigmas (m)
    w : (P,) robust weights, updated in place when ``robust_iters > 0``: each node's planes are re-weighted
        (at most ``robust_iters`` rounds, until no weight moves by 1e-4) from their leave-one-out residual
        at the node — the plane against the prediction and the node's other planes, ``u = r₋/sqrt(σ² + n P₋ nᵀ)``;
        kept fixed when 0
    q : PSD (m²/s³); x0 : (6,) and P0 : (6, 6) the prior at node 0
    kind, c : kernel id and threshold
    gate : prior-conflict gate (with ``robust_iters > 0``): where a node has at least 4 planes, more than half
        of them are farther than ``gate`` predicted spreads from the prediction (``|r| > gate·sqrt(σ² + n P⁻ nᵀ)``)
        and a majority (at least 4) agree on one point (:func:`consensus_weights`, which then starts the weights),
        the prediction, not the planes, is wrong (the single ``q`` was too stiff for this stretch of motion):
        the steps since the last node with planes are predicted again with ``α q``,
        ``α = 4·median((r² − σ²)/(n P⁻ nᵀ))`` (so that a majority of wrong IDs is needed to move it; the RTS gains
        ``C = P Φᵀ P⁻⁻¹`` stay consistent since ``Φ`` does not depend on ``q``); ``0`` disables
    w_cut : planes whose weight is below this are left out entirely (a rejected plane: the Cauchy weight never
        reaches zero, and eight planes of weight 1e-4 five centimetres off still pull a millimetre); 0 keeps all
    q_step : optional (J,) PSD of the step into each node (default: ``q`` everywhere); the RTS gains need only ``Φ``
    gate_after_s : the gate applies only after this long without an accepted plane (s): a prior that was just
        confirmed is not loosened, so that a label swap in one frame (all its planes agreeing on the other
        marker) is rejected rather than followed

    Returns
    -------
    xp, Pp, xf, Pf : predicted and filtered means (J, 6) and covariances (J, 6, 6)
    """
    J = t.shape[0]
    xp = np.empty((J, 6))
    Pp = np.empty((J, 6, 6))
    xf = np.empty((J, 6))
    Pf = np.empty((J, 6, 6))
    Phi = np.empty((6, 6))
    Q = np.empty((6, 6))
    x = x0.copy()
    P = P0.copy()
    last = -1  # last node with an accepted plane
    for j in range(J):
        lo, hi = start[j], start[j + 1]
        if j > 0:
            qj = q
            if q_step is not None:
                qj = q_step[j]  # the step into node j with its own PSD (the gap steps' local q)
            transition(t[j] - t[j - 1], qj, Phi, Q)
            x = _mv(Phi, xf[j - 1])  # x⁻ = Φ x
            P = _mmt(_mm(Phi, Pf[j - 1]), Phi) + Q  # P⁻ = Φ P Φᵀ + Q
        if robust_iters > 0 and hi - lo >= 4:
            if last < 0:  # no measured node yet: the prediction is only the weak prior
                consensus_weights(pn, pd, ps, lo, hi, 3.0 * c, w, 4)
            elif gate > 0.0 and t[j] - t[last] > gate_after_s:
                ratios = np.empty(hi - lo)
                n_far = 0
                for i in range(lo, hi):
                    n0, n1, n2 = pn[i, 0], pn[i, 1], pn[i, 2]
                    r = n0 * x[0] + n1 * x[1] + n2 * x[2] - pd[i]
                    s = 0.0
                    for a in range(3):
                        s += pn[i, a] * (P[a, 0] * n0 + P[a, 1] * n1 + P[a, 2] * n2)
                    if r * r > gate * gate * (ps[i] ** 2 + s):
                        n_far += 1
                    ratios[i - lo] = (r * r - ps[i] ** 2) / max(s, 1e-300)  # (r² − σ²)/(n P⁻ nᵀ)
                alpha = 4.0 * np.median(ratios)
                # a prior conflict needs a majority of the planes far from the prediction AND agreeing among
                # themselves (at least 4 on one point): a few wrong IDs cannot loosen the prior
                need = max(4, (hi - lo) // 2 + 1)
                if (
                    2 * n_far > hi - lo
                    and alpha > 1.0
                    and consensus_weights(pn, pd, ps, lo, hi, 3.0 * c, w, need) >= need
                ):
                    xk = xf[last].copy()  # predict again from the last measured node with α q on every step since
                    Pk = Pf[last].copy()
                    for k in range(last + 1, j + 1):
                        transition(t[k] - t[k - 1], q * alpha, Phi, Q)
                        xk = _mv(Phi, xk)
                        Pk = _mmt(_mm(Phi, Pk), Phi) + Q  # P⁻ = Φ P Φᵀ + α Q
                        if k < j:
                            xp[k] = xk
                            Pp[k] = Pk
                            xf[k] = xk
                            Pf[k] = Pk
                    x = xk
                    P = Pk
        xp[j] = x
        Pp[j] = P
        xu, Pu = robust_update(x, P, pn, pd, ps, w, lo, hi, c, kind, w_cut, robust_iters)
        xf[j] = xu
        Pf[j] = Pu
        for i in range(lo, hi):
            if w[i] >= 0.1:  # a node whose planes were all rejected does not anchor the re-prediction
                last = j
                break
    return xp, Pp, xf, Pf


@njit(cache=True)
def rts_gains(t, q, Pp, Pf):
    """(J, 6, 6) RTS gains ``C_j = P_j Φᵀ (P⁻_{j+1})⁻¹`` (the last one unused, zero)."""
    J = t.shape[0]
    C = np.zeros((J, 6, 6))
    Phi = np.empty((6, 6))
    Q = np.empty((6, 6))
    for j in range(J - 1):
        transition(t[j + 1] - t[j], q, Phi, Q)
        # C = Pf Φᵀ Pp⁻¹  ⇔  Pp Cᵀ = Φ Pf (Pp, Pf symmetric)
        C[j] = _chol_solve(Pp[j + 1], _mm(Phi, Pf[j])).T
    return C


@njit(cache=True)
def rts(xp, Pp, xf, Pf, C):
    """Smoothed means (J, 6) and covariances (J, 6, 6):
    ``x_j = x_j|j + C_j (x_{j+1} − x⁻_{j+1})``, ``P_j = P_j|j + C_j (P_{j+1} − P⁻_{j+1}) C_jᵀ``."""
    J = xf.shape[0]
    xs = np.empty_like(xf)
    Ps = np.empty_like(Pf)
    xs[J - 1] = xf[J - 1]
    Ps[J - 1] = Pf[J - 1]
    for j in range(J - 2, -1, -1):
        xs[j] = xf[j] + _mv(C[j], xs[j + 1] - xp[j + 1])
        Ps[j] = Pf[j] + _mmt(_mm(C[j], Ps[j + 1] - Pp[j + 1]), C[j])
    return xs, Ps


@njit(cache=True)
def lagged(xp, Pp, xf, Pf, C, end, target):
    """Posterior of node ``target[k]`` given the data of nodes ``<= end[k]`` (RTS from ``end[k]`` back).

    Returns (K, 6) means and (K, 6, 6) covariances.
    """
    K = end.shape[0]
    xo = np.empty((K, 6))
    Po = np.empty((K, 6, 6))
    for k in range(K):
        e, f = end[k], target[k]
        x = xf[e].copy()
        P = Pf[e].copy()
        for j in range(e - 1, f - 1, -1):
            x = xf[j] + _mv(C[j], x - xp[j + 1])
            P = Pf[j] + _mmt(_mm(C[j], P - Pp[j + 1]), C[j])
        xo[k] = x
        Po[k] = P
    return xo, Po


@njit(cache=True)
def node_residuals(xs, node, pn, pd):
    """(P,) residuals ``n·p_node − d`` of every plane at its node's position."""
    P = pd.shape[0]
    r = np.empty(P)
    for i in range(P):
        j = node[i]
        r[i] = pn[i, 0] * xs[j, 0] + pn[i, 1] * xs[j, 1] + pn[i, 2] * xs[j, 2] - pd[i]
    return r


@njit(cache=True)
def weights_of(u, c, kind):
    """(P,) kernel weights of whitened residuals ``u``."""
    out = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        out[i] = kernel_weight(u[i], c, kind)
    return out


@njit(cache=True)
def local_q_series(times, position, ok, h, window_s):
    """(F,) the local motion's PSD after each frame (causal): an exponential moving mean (time constant
    ``window_s``) of ``q = 1.5 |D|²/(3 τ)``, ``D = v₂ − v₁`` of the mean velocities between the fixes of frames
    ``k − 2h, k − h, k`` (all ``ok``); NaN before the first such triple. The batch's counterpart of
    :func:`graphmocap.points._stream._local_q_update` (there from the filtered positions)."""
    F = times.shape[0]
    out = np.full(F, np.nan)
    m = np.nan
    for k in range(F):
        if k >= 2 * h and ok[k] and ok[k - h] and ok[k - 2 * h]:
            t1 = times[k - h] - times[k - 2 * h]
            t2 = times[k] - times[k - h]
            if t1 > 0.0 and t2 > 0.0:
                s = 0.0
                for a in range(3):
                    d = (position[k, a] - position[k - h, a]) / t2 - (position[k - h, a] - position[k - 2 * h, a]) / t1
                    s += d * d / 3.0
                qs = 1.5 * s / (0.5 * (t1 + t2))  # q = (3/2) E[D²] / τ
                beta = min(1.0, (t2 if k > 0 else 0.0) / window_s)
                m = qs if m != m else m + beta * (qs - m)
        out[k] = m
    return out
