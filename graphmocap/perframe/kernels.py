"""numba kernels of the per-frame solve (imported only when numba is installed).

This is the compiled twin of :mod:`graphmocap.perframe.solver` (the numpy implementation): the same
per-frame method, written as scalar loops so that the baseline tracker
(:mod:`graphmocap.baseline._tracker_kernels`) can run the whole sequential recursion over the frames of a
body in one compiled call, and :func:`solve_many` solves a batch of frames without Python overhead.

Per-frame plane sums are collected per marker (``Σ w n nᵀ``, ``Σ w n d'``, ``Σ w d'²``: ten numbers per
plane) and combined with the marker's point afterwards, so the cost per plane is tiny; the 12×12 normal
matrix over ``[vec(A), b]`` is then built from the M markers.

The settings travel as one named record (:data:`SOLVER_PARAMS`, built by :func:`solver_params`), shared
with the tracker kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graphmocap.core.geometry import quat_into

#: The solve's settings, one numba record instead of positional index vectors (kernels read ``params.tol``).
#: Build it with :func:`solver_params`; the baseline tracker's kernel
#: (:func:`graphmocap.baseline._tracker_kernels.track_body`) reads the same record.
#:
#: ===========================  =====  ==========================================================================
#: field                        type   meaning
#: ===========================  =====  ==========================================================================
#: ``max_iter``                 int    Newton iterations at most
#: ``filter_passes``            int    baseline: deviation-filter passes
#: ``min_planes``               int    planes a frame needs to be solved
#: ``bootstrap_min_planes``     int    baseline: planes needed to (re)start without a prediction
#: ``max_extrapolated_frames``  int    baseline: consecutive frames carried by extrapolation planes at most
#: ``predict_order``            int    baseline: order of the polynomial prediction (0 hold, 1 velocity, 2 accel.)
#: ``tol``                      float  Newton step tolerance on ``P`` (|ΔP|∞)
#: ``k``                        float  baseline: deviation filter drops ``|r| > k · mean |r|``
#: ``max_cond``                 float  largest condition number of ``S = Σ w n nᵀ`` accepted
#: ``p_max``                    float  ``|P| = sin φ`` clipped to this (the parameterisation's ball)
#: ``extrapolation_weight``     float  baseline: weight of an extrapolation plane
#: ``tau``                      float  baseline: eigenvalue of ``S`` under which a direction gets extrapolation planes
#: ``kalman_measurement_std_m`` float  baseline: Kalman measurement std (m)
#: ``kalman_p0``                float  baseline: Kalman initial std of position (m)
#: ``kalman_v0``                float  baseline: ... of velocity (m/s)
#: ``kalman_a0``                float  baseline: ... of acceleration (m/s²)
#: ``filter_floor_m``           float  baseline: the deviation filter's threshold never goes below this (m)
#: ``cost_rtol``                float  Newton stops when the cost drops by less than this, relatively
#: ===========================  =====  ==========================================================================
SOLVER_PARAMS = np.dtype(
    [
        ("max_iter", np.int64),
        ("filter_passes", np.int64),
        ("min_planes", np.int64),
        ("bootstrap_min_planes", np.int64),
        ("max_extrapolated_frames", np.int64),
        ("predict_order", np.int64),
        ("tol", np.float64),
        ("k", np.float64),
        ("max_cond", np.float64),
        ("p_max", np.float64),
        ("extrapolation_weight", np.float64),
        ("tau", np.float64),
        ("kalman_measurement_std_m", np.float64),
        ("kalman_p0", np.float64),
        ("kalman_v0", np.float64),
        ("kalman_a0", np.float64),
        ("filter_floor_m", np.float64),
        ("cost_rtol", np.float64),
    ]
)


def solver_params(**values: float) -> np.void:
    """One :data:`SOLVER_PARAMS` record (the kernels' ``params``): the named fields set, every other field 0.

    Raises
    ------
    ValueError
        For a name that is not a field of :data:`SOLVER_PARAMS`.
    """
    unknown = sorted(set(values) - set(SOLVER_PARAMS.names or ()))
    if unknown:
        raise ValueError(f"unknown solver parameter(s): {', '.join(unknown)}")
    rec = np.zeros(1, SOLVER_PARAMS)
    for name, value in values.items():
        rec[name] = value
    return rec[0]


MAX_HALVINGS = 30


# --------------------------------------------------------------------------------------------- rotation
@njit(cache=True)
def rot_p(P, A):
    """A(P) = cI + [P]× + PPᵀ/(1+c) into A (3, 3)."""
    s = P[0] * P[0] + P[1] * P[1] + P[2] * P[2]
    c = math.sqrt(max(1.0 - s, 0.0))
    h = 1.0 / (1.0 + c)
    for i in range(3):
        for j in range(3):
            A[i, j] = h * P[i] * P[j]
        A[i, i] += c
    A[0, 1] -= P[2]
    A[0, 2] += P[1]
    A[1, 0] += P[2]
    A[1, 2] -= P[0]
    A[2, 0] -= P[1]
    A[2, 1] += P[0]


@njit(cache=True)
def so3_exp(w, R):
    """Rodrigues: R = exp([w]×)."""
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if th < 1e-8:
        a = 1.0 - th * th / 6.0
        b = 0.5 - th * th / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / (th * th)
    for i in range(3):
        for j in range(3):
            R[i, j] = b * w[i] * w[j]
        R[i, i] += 1.0 - b * th * th
    R[0, 1] -= a * w[2]
    R[0, 2] += a * w[1]
    R[1, 0] += a * w[2]
    R[1, 2] -= a * w[0]
    R[2, 0] -= a * w[1]
    R[2, 1] += a * w[0]


@njit(cache=True)
def so3_log(R, w):
    """Rotation vector of R (via the quaternion, robust near 0 and π)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + tr, 1e-300))
        qw = 0.25 * s
        qx = (R[2, 1] - R[1, 2]) / s
        qy = (R[0, 2] - R[2, 0]) / s
        qz = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-300))
        qw = (R[2, 1] - R[1, 2]) / s
        qx = 0.25 * s
        qy = (R[0, 1] + R[1, 0]) / s
        qz = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 1e-300))
        qw = (R[0, 2] - R[2, 0]) / s
        qx = (R[0, 1] + R[1, 0]) / s
        qy = 0.25 * s
        qz = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 1e-300))
        qw = (R[1, 0] - R[0, 1]) / s
        qx = (R[0, 2] + R[2, 0]) / s
        qy = (R[1, 2] + R[2, 1]) / s
        qz = 0.25 * s
    if qw < 0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    n = math.sqrt(qx * qx + qy * qy + qz * qz)
    if n < 1e-12:
        sc = 2.0
    else:
        sc = 2.0 * math.atan2(n, qw) / n  # θ = 2 atan2(|v|, w)
    w[0] = qx * sc
    w[1] = qy * sc
    w[2] = qz * sc


# ------------------------------------------------------------------------------------------ 3x3 algebra
@njit(cache=True)
def inv3(M, out):
    """Adjugate inverse of a 3×3 matrix into out; returns the determinant."""
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]
    c02 = M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]
    c10 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c11 = M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
    c12 = M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]
    c20 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    c21 = M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]
    c22 = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = M[0, 0] * c00 + M[0, 1] * c10 + M[0, 2] * c20
    if det == 0.0 or not math.isfinite(det):
        return 0.0
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[0, 1] = c01 * inv
    out[0, 2] = c02 * inv
    out[1, 0] = c10 * inv
    out[1, 1] = c11 * inv
    out[1, 2] = c12 * inv
    out[2, 0] = c20 * inv
    out[2, 1] = c21 * inv
    out[2, 2] = c22 * inv
    return det


@njit(cache=True)
def cond3(M):
    """λmax/λmin of a symmetric 3×3 matrix (closed-form eigenvalues; inf if singular)."""
    a, b, c = M[0, 0], M[1, 1], M[2, 2]
    d, e, f = M[0, 1], M[1, 2], M[0, 2]
    q = (a + b + c) / 3.0
    p1 = d * d + e * e + f * f
    p2 = (a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if p == 0.0:
        return 1.0 if q > 0 else math.inf
    aq, bq, cq = (a - q) / p, (b - q) / p, (c - q) / p
    dd, ee, ff = d / p, e / p, f / p
    detB = aq * (bq * cq - ee * ee) - dd * (dd * cq - ee * ff) + ff * (dd * ee - bq * ff)
    r = min(max(detB / 2.0, -1.0), 1.0)
    phi = math.acos(r) / 3.0
    l3 = q + 2.0 * p * math.cos(phi)
    l1 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    if not (l1 > 0.0):
        return math.inf
    return l3 / l1


# ------------------------------------------------------------------------------------------------ Newton
@njit(cache=True)
def reduced_cost(P, K, g, c, A):
    """f(P) = αᵀKα − 2gᵀα + c."""
    rot_p(P, A)
    f = c
    for i in range(9):
        ai = A[i // 3, i % 3]
        acc = 0.0
        for j in range(9):
            acc += K[i, j] * A[j // 3, j % 3]
        f += ai * acc - 2.0 * g[i] * ai
    return f


@njit(cache=True)
def rot_p_jac(P, A, dA):
    """A(P) and ∂A/∂P_k (dA[k]); returns (c, h, u, v) for the second-derivative contractions."""
    rot_p(P, A)
    s = P[0] * P[0] + P[1] * P[1] + P[2] * P[2]
    c = math.sqrt(1.0 - s)
    h = 1.0 / (1.0 + c)
    u = h * h / c  # 1/(c(1+c)²)
    v = (1.0 + 3.0 * c) * h * h * h / (c * c * c)
    for k in range(3):
        ck = -P[k] / c
        hk = P[k] * u
        for i in range(3):
            for j in range(3):
                dA[k, i, j] = hk * P[i] * P[j]
        for i in range(3):
            dA[k, i, i] += ck
            dA[k, k, i] += h * P[i]  # h (e_k Pᵀ + P e_kᵀ)
            dA[k, i, k] += h * P[i]
    dA[0, 1, 2] -= 1.0  # [e_k]×
    dA[0, 2, 1] += 1.0
    dA[1, 0, 2] += 1.0
    dA[1, 2, 0] -= 1.0
    dA[2, 0, 1] -= 1.0
    dA[2, 1, 0] += 1.0
    return c, h, u, v


@njit(cache=True)
def newton(K, g, c, scale, max_iter, tol, p_max, rtol, P, W):
    """Newton on F(P) = ∇f(P) = 0 from P (in/out). Returns (iters, converged); W[6] holds 2JαᵀKJα.

    With E = mat(Kα − g) the contractions with ∂A and ∂²A (solver.rotation_from_p_derivatives) are
    closed form: ⟨E, ∂²A/∂P_k∂P_l⟩ = c_kl trE + h(E_kl + E_lk) + h_l w_k + h_k w_l + h_kl PᵀEP with
    w = (E + Eᵀ)P, so the exact Jacobian of F costs little more than the Gauss–Newton matrix.
    """
    A, dA, e, J, KJ, H, Hgn, Hinv, step, cand = W
    slack = rtol * abs(scale)
    f_cur = reduced_cost(P, K, g, c, A)
    iters = 0
    for _ in range(max_iter):
        cc, h, u, v = rot_p_jac(P, A, dA)
        for q in range(9):
            acc = -g[q]
            for j in range(9):
                acc += K[q, j] * A[j // 3, j % 3]
            e[q] = acc  # e = Kα − g
        for k in range(3):
            for q in range(9):
                J[k, q] = dA[k, q // 3, q % 3]
        for q in range(9):
            for l in range(3):
                acc = 0.0
                for j in range(9):
                    acc += K[q, j] * J[l, j]
                KJ[q, l] = acc
        trE = e[0] + e[4] + e[8]
        w0 = (e[0] + e[0]) * P[0] + (e[1] + e[3]) * P[1] + (e[2] + e[6]) * P[2]  # w = (E + Eᵀ)P
        w1 = (e[3] + e[1]) * P[0] + (e[4] + e[4]) * P[1] + (e[5] + e[7]) * P[2]
        w2 = (e[6] + e[2]) * P[0] + (e[7] + e[5]) * P[1] + (e[8] + e[8]) * P[2]
        mu = 0.5 * (w0 * P[0] + w1 * P[1] + w2 * P[2])  # PᵀEP
        wv = (w0, w1, w2)
        grad0 = grad1 = grad2 = 0.0
        for q in range(9):
            grad0 += 2.0 * J[0, q] * e[q]  # F = 2 Jαᵀ e
            grad1 += 2.0 * J[1, q] * e[q]
            grad2 += 2.0 * J[2, q] * e[q]
        for k in range(3):
            for l in range(k, 3):
                acc = 0.0
                for q in range(9):
                    acc += J[k, q] * KJ[q, l]
                ckl = -(1.0 if k == l else 0.0) / cc - P[k] * P[l] / (cc * cc * cc)
                hkl = (u if k == l else 0.0) + P[k] * P[l] * v
                sec = ckl * trE + h * (e[3 * k + l] + e[3 * l + k]) + P[l] * u * wv[k] + P[k] * u * wv[l] + hkl * mu
                Hgn[k, l] = 2.0 * acc
                Hgn[l, k] = 2.0 * acc
                H[k, l] = 2.0 * (acc + sec)  # exact J_F = 2(JαᵀKJα + Σ_q e_q ∂²α_q)
                H[l, k] = H[k, l]
        m2 = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
        det = inv3(H, Hinv)
        if not (H[0, 0] > 0 and m2 > 0 and det > 0):  # not positive definite: Gauss–Newton step
            det = inv3(Hgn, Hinv)
        iters += 1
        if det == 0.0:
            return iters, False
        for k in range(3):
            step[k] = -(Hinv[k, 0] * grad0 + Hinv[k, 1] * grad1 + Hinv[k, 2] * grad2)  # ΔP = −J_F⁻¹F
        if not (math.isfinite(step[0]) and math.isfinite(step[1]) and math.isfinite(step[2])):
            return iters, False
        lam = 1.0
        accepted = False
        f_new = f_cur
        for _h in range(MAX_HALVINGS + 1):
            for k in range(3):
                cand[k] = P[k] + lam * step[k]
            if math.sqrt(cand[0] ** 2 + cand[1] ** 2 + cand[2] ** 2) <= p_max:
                f_new = reduced_cost(cand, K, g, c, A)
                if f_new <= f_cur + slack:
                    accepted = True
                    break
            lam *= 0.5
        if not accepted:
            return iters, False
        for k in range(3):
            P[k] = cand[k]
        f_cur = f_new
        if lam * math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2) < tol:
            return iters, True
    return iters, False


# ------------------------------------------------------------------------------------ one frame's solve
@njit(cache=True)
def solve_planes(
    pts, Xc, rows, n_rows, midx, nrm, off, w, syn_m, syn_n, syn_d, n_syn, ext_w, R_ref, t_pred, params, S, R_out, t_out
):
    """Least squares over the given real rows (+ n_syn synthetic planes) relative to (R_ref, t_pred).

    S: workspace tuple. Writes R_out, t_out. Returns (ok, cond, iterations, converged).
    """
    (Sm, sm, dm, Y, K, g, Kab, gb, Ssum, Sinv, KS, P, W, t_ref, wtmp) = S
    M = pts.shape[0]
    # reference point: the predicted centroid; Y_m = R_ref (X_m − X̄)
    for i in range(3):
        t_ref[i] = t_pred[i] + R_ref[i, 0] * Xc[0] + R_ref[i, 1] * Xc[1] + R_ref[i, 2] * Xc[2]
    for m in range(M):
        for i in range(3):
            Y[m, i] = (
                R_ref[i, 0] * (pts[m, 0] - Xc[0])
                + R_ref[i, 1] * (pts[m, 1] - Xc[1])
                + R_ref[i, 2] * (pts[m, 2] - Xc[2])
            )
    Sm[:] = 0.0
    sm[:] = 0.0
    dm[:] = 0.0
    n_tot = n_rows + n_syn
    m_first = -1
    distinct = False  # planes through two different points at least
    for kk in range(n_tot):
        if kk < n_rows:
            r = rows[kk]
            m = midx[r]
            n0, n1, n2 = nrm[r, 0], nrm[r, 1], nrm[r, 2]
            dd = off[r]
            ww = w[r]
        else:
            j = kk - n_rows
            m = syn_m[j]
            n0, n1, n2 = syn_n[j, 0], syn_n[j, 1], syn_n[j, 2]
            dd = syn_d[j]
            ww = ext_w
        if m_first < 0:
            m_first = m
        elif pts[m, 0] != pts[m_first, 0] or pts[m, 1] != pts[m_first, 1] or pts[m, 2] != pts[m_first, 2]:
            distinct = True
        dd = dd - (n0 * t_ref[0] + n1 * t_ref[1] + n2 * t_ref[2])  # d' = d − n·t_ref
        w0, w1, w2 = ww * n0, ww * n1, ww * n2
        Sm[m, 0, 0] += w0 * n0  # Σ w n nᵀ
        Sm[m, 0, 1] += w0 * n1
        Sm[m, 0, 2] += w0 * n2
        Sm[m, 1, 1] += w1 * n1
        Sm[m, 1, 2] += w1 * n2
        Sm[m, 2, 2] += w2 * n2
        sm[m, 0] += w0 * dd  # Σ w n d'
        sm[m, 1] += w1 * dd
        sm[m, 2] += w2 * dd
        dm[m] += ww * dd * dd  # Σ w d'²
    K[:] = 0.0
    g[:] = 0.0
    Kab[:] = 0.0
    gb[:] = 0.0
    Ssum[:] = 0.0
    c0 = 0.0
    for m in range(M):
        Sm[m, 1, 0] = Sm[m, 0, 1]
        Sm[m, 2, 0] = Sm[m, 0, 2]
        Sm[m, 2, 1] = Sm[m, 1, 2]
        c0 += dm[m]
        for a in range(3):
            gb[a] += sm[m, a]
            for cc in range(3):
                Ssum[a, cc] += Sm[m, a, cc]
            for b in range(3):
                ab = 3 * a + b
                g[ab] += sm[m, a] * Y[m, b]  # ga = Σ kron(s_m, Y_m)
                for cc in range(3):
                    sy = Sm[m, a, cc] * Y[m, b]
                    Kab[ab, cc] += sy  # Kab = Σ S_m[a,c] Y_m[b]
                    for e in range(3):
                        if 3 * cc + e >= ab:
                            K[ab, 3 * cc + e] += sy * Y[m, e]  # Kaa = Σ kron(S_m, Y_m Y_mᵀ) (upper triangle)
    cS = cond3(Ssum)
    if not (cS < params.max_cond) or inv3(Ssum, Sinv) == 0.0:
        # translation not determined: no pose
        R_out[:, :] = math.nan
        t_out[:] = math.nan
        return False, cS if cS < params.max_cond else math.inf, 0, False
    for q in range(9):
        for j in range(3):
            KS[q, j] = Kab[q, 0] * Sinv[0, j] + Kab[q, 1] * Sinv[1, j] + Kab[q, 2] * Sinv[2, j]
    c = c0
    for a in range(3):
        for b in range(3):
            c -= gb[a] * Sinv[a, b] * gb[b]  # c = c0 − gbᵀS⁻¹gb
    for q in range(9):
        g[q] -= KS[q, 0] * gb[0] + KS[q, 1] * gb[1] + KS[q, 2] * gb[2]  # g = ga − Kab S⁻¹ gb
        for j in range(q, 9):
            v = K[q, j] - (KS[q, 0] * Kab[j, 0] + KS[q, 1] * Kab[j, 1] + KS[q, 2] * Kab[j, 2])  # Kaa − KabS⁻¹Kba
            K[q, j] = v
            K[j, q] = v
    P[:] = 0.0
    iters, conv = newton(K, g, c, c0, params.max_iter, params.tol, params.p_max, params.cost_rtol, P, W)
    A = W[0]
    Hgn = W[6]
    if iters == 0:
        Hgn[:] = math.inf
    rot_p(P, A)
    # b = S⁻¹(gb − Kbaα)
    for j in range(3):
        acc = gb[j]
        for q in range(9):
            acc -= Kab[q, j] * A[q // 3, q % 3]
        wtmp[j] = acc
    for i in range(3):
        b_i = Sinv[i, 0] * wtmp[0] + Sinv[i, 1] * wtmp[1] + Sinv[i, 2] * wtmp[2]
        for j in range(3):
            R_out[i, j] = A[i, 0] * R_ref[0, j] + A[i, 1] * R_ref[1, j] + A[i, 2] * R_ref[2, j]  # R = A(P) R_ref
        wtmp[3 + i] = t_ref[i] + b_i
    for i in range(3):
        t_out[i] = wtmp[3 + i] - (R_out[i, 0] * Xc[0] + R_out[i, 1] * Xc[1] + R_out[i, 2] * Xc[2])
    # conditioning of the rotation block: the Gauss–Newton matrix 2JαᵀKJα of the last Newton iteration
    cH = cond3(Hgn)
    cond = max(cS, cH)
    # planes through a single point fix no rotation; the reduced K is then rounding noise, whose
    # (scale-free) condition number can be anything, so test it directly
    ok = (n_tot >= params.min_planes) and (cond < params.max_cond) and distinct
    for i in range(3):
        ok = ok and math.isfinite(t_out[i])
        for j in range(3):
            ok = ok and math.isfinite(R_out[i, j])
    return ok, cond, iters, conv


@njit(cache=True)
def residuals(pts, rows, n_rows, midx, nrm, off, R, t, out, Pw):
    """Signed residuals n·(R X + t) − d of the given rows into out[:n_rows]; Pw (M, 3) workspace."""
    for m in range(pts.shape[0]):
        for i in range(3):
            Pw[m, i] = R[i, 0] * pts[m, 0] + R[i, 1] * pts[m, 1] + R[i, 2] * pts[m, 2] + t[i]
    for kk in range(n_rows):
        r = rows[kk]
        m = midx[r]
        out[kk] = nrm[r, 0] * Pw[m, 0] + nrm[r, 1] * Pw[m, 1] + nrm[r, 2] * Pw[m, 2] - off[r]


@njit(cache=True)
def weighted_ss(res, rows, n_rows, w):
    s = 0.0
    for kk in range(n_rows):
        s += w[rows[kk]] * res[kk] * res[kk]
    return s


@njit(cache=True)
def solve_many(nrm, off, X, w, R_pred, t_pred, params, out_R, out_t, out_it, out_conv, out_res, out_ok, out_cond):
    """solver.solve_frames compiled: frame f has the planes of positive weight among nrm[f], off[f], X[f]."""
    Fn, N = off.shape
    Sw = (
        np.empty((N, 3, 3)),
        np.empty((N, 3)),
        np.empty(N),
        np.empty((N, 3)),
        np.empty((9, 9)),
        np.empty(9),
        np.empty((9, 3)),
        np.empty(3),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty((9, 3)),
        np.empty(3),
        (
            np.empty((3, 3)),
            np.empty((3, 3, 3)),
            np.empty(9),
            np.empty((3, 9)),
            np.empty((9, 3)),
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty((3, 3)),
            np.empty(3),
            np.empty(3),
        ),
        np.empty(3),
        np.empty(6),
    )
    rows = np.empty(N, np.int64)
    midx = np.arange(N)
    allrows = np.arange(N)
    Xc = np.empty(3)
    Pw = np.empty((N, 3))
    syn_m = np.empty(0, np.int64)
    syn_n = np.empty((0, 3))
    syn_d = np.empty(0)
    for f in range(Fn):
        n_rows = 0
        wsum = 0.0
        Xc[:] = 0.0
        for i in range(N):
            if w[f, i] > 0:
                rows[n_rows] = i
                n_rows += 1
                wsum += w[f, i]
                for a in range(3):
                    Xc[a] += w[f, i] * X[f, i, a]
        if wsum > 0:
            for a in range(3):
                Xc[a] /= wsum  # weighted centroid X̄
        ok, cond, it, conv = solve_planes(
            X[f], Xc, rows, n_rows, midx, nrm[f], off[f], w[f], syn_m, syn_n, syn_d, 0, 0.0, R_pred[f], t_pred[f],
            params, Sw, out_R[f], out_t[f],
        )  # fmt: skip
        residuals(X[f], allrows, N, midx, nrm[f], off[f], out_R[f], out_t[f], out_res[f], Pw)
        out_it[f] = it
        out_conv[f] = conv
        out_ok[f] = ok
        out_cond[f] = cond


@njit(cache=True)
def cholesky_lower(A, L):
    """Cholesky ``A = L Lᵀ`` of a symmetric (n, n) ``A`` into ``L`` (upper triangle zeroed); False if not PD."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for m in range(j):
                s -= L[i, m] * L[j, m]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def pose_row(M, out):
    """``out`` (7,) = ``[tx, ty, tz, qx, qy, qz, qw]`` (``qw >= 0``) of a (4, 4) pose matrix (m)."""
    out[0], out[1], out[2] = M[0, 3], M[1, 3], M[2, 3]
    quat_into(M, out, 3)
