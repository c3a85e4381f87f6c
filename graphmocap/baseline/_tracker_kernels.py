"""numba kernel of the baseline tracker (imported only when numba is installed).

This is the compiled twin of :mod:`graphmocap.baseline.reference` (the numpy implementation): the same
per-frame method, written as scalar loops so the whole sequential recursion over the frames of a body
(prediction → Newton → noise filter → extrapolation planes → Kalman update) runs in one compiled call.
numpy alone cannot reach the speed target here: every frame depends on the previous ones (the initial
guess and the Kalman filters), so the frames cannot be vectorised and the per-frame Python/numpy call
overhead (~100 µs) is a hundred times the budget (10 µs at 100,000 frames/s). The per-frame solve itself
is :mod:`graphmocap.perframe.kernels`.

Status codes: 0 solved, 1 extrapolated, 3 failed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graphmocap.perframe.kernels import (
    inv3,
    residuals,
    so3_exp,
    so3_log,
    solve_planes,
    weighted_ss,
)

SOLVED, EXTRAPOLATED, FAILED = 0, 1, 3


# ----------------------------------------------------------------------------------------------- Kalman
@njit(cache=True)
def kf_predict(x, P, F, Q, tmp):
    """filterpy predict on every marker/axis state x (M, 3, 3) and the shared block P."""
    M = x.shape[0]
    for m in range(M):
        for a in range(3):
            p0 = x[m, a, 0]
            p1 = x[m, a, 1]
            p2 = x[m, a, 2]
            for i in range(3):
                x[m, a, i] = F[i, 0] * p0 + F[i, 1] * p1 + F[i, 2] * p2  # x = F x
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += F[i, k] * P[k, j]
            tmp[i, j] = acc
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += tmp[i, k] * F[j, k]
            P[i, j] = acc + Q[i, j]  # P = FPFᵀ + Q


@njit(cache=True)
def kf_update(x, P, z, r2, tmp, tmp2):
    """filterpy update (Joseph form) with marker positions z (M, 3), shared covariance block P."""
    M = x.shape[0]
    s = P[0, 0] + r2  # S = HPHᵀ + R
    K0 = P[0, 0] / s  # K = PHᵀS⁻¹
    K1 = P[1, 0] / s
    K2 = P[2, 0] / s
    for m in range(M):
        for a in range(3):
            y = z[m, a] - x[m, a, 0]  # y = z − Hx
            x[m, a, 0] += K0 * y
            x[m, a, 1] += K1 * y
            x[m, a, 2] += K2 * y
    # I_KH = I − K H (H = e_0ᵀ)
    for i in range(3):
        for j in range(3):
            tmp[i, j] = 1.0 if i == j else 0.0
    tmp[0, 0] -= K0
    tmp[1, 0] -= K1
    tmp[2, 0] -= K2
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += tmp[i, k] * P[k, j]
            tmp2[i, j] = acc
    Kv = (K0, K1, K2)
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += tmp2[i, k] * tmp[j, k]
            P[i, j] = acc + r2 * Kv[i] * Kv[j]  # P = (I−KH)P(I−KH)ᵀ + KRKᵀ


# ------------------------------------------------------------------------------------------- the tracker
@njit(cache=True)
def track_body(
    pts,
    bounds,
    seq,
    midx,
    nrm,
    off,
    w,
    anchors,
    params,
    kfF,
    kfQ,
    out_R,
    out_t,
    out_status,
    out_used,
    out_rej,
    out_rms,
    out_iters,
    out_iters_first,
    out_synth,
    out_cond,
    out_conv,
    dropped,
):
    """Run the baseline over the frames ``seq`` (processing order) of one body; see reference.track_body_numpy.

    ``params``: the settings, a :data:`graphmocap.perframe.kernels.SOLVER_PARAMS` record."""
    M = pts.shape[0]
    n_steps = seq.shape[0]
    max_rows = 0
    for f in range(bounds.shape[0] - 1):
        max_rows = max(max_rows, bounds[f + 1] - bounds[f])
    Xc = np.zeros(3)
    for m in range(M):
        for i in range(3):
            Xc[i] += pts[m, i] / M
    # workspaces
    W = (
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
    )
    S = (
        np.empty((M, 3, 3)),
        np.empty((M, 3)),
        np.empty(M),
        np.empty((M, 3)),
        np.empty((9, 9)),
        np.empty(9),
        np.empty((9, 3)),
        np.empty(3),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty((9, 3)),
        np.empty(3),
        W,
        np.empty(3),
        np.empty(6),
    )
    rows = np.empty(max_rows, np.int64)
    rows2 = np.empty(max_rows, np.int64)
    res = np.empty(max_rows)
    syn_m = np.empty(3 * M, np.int64)
    syn_n = np.empty((3 * M, 3))
    syn_d = np.empty(3 * M)
    R_pred = np.empty((3, 3))
    t_pred = np.empty(3)
    R_sol = np.empty((3, 3))
    t_sol = np.empty(3)
    R_try = np.empty((3, 3))
    t_try = np.empty(3)
    t_boot = np.empty(3)
    R_tmp = np.empty((3, 3))
    th = np.empty(3)
    wv = np.empty(3)
    hist_s = np.zeros(3)
    hist_R = np.zeros((3, 3, 3))
    hist_t = np.zeros((3, 3))
    n_hist = 0
    kf_x = np.zeros((M, 3, 3))
    kf_P = np.zeros((3, 3))
    kf_init = False
    tmp = np.empty((3, 3))
    tmp2 = np.empty((3, 3))
    zpos = np.empty((M, 3))
    C = np.empty((3, 3))
    n_extrap = 0
    min_planes = params.min_planes
    for s_i in range(n_steps):
        f = seq[s_i]
        lo = bounds[f]
        hi = bounds[f + 1]
        N = hi - lo
        for kk in range(N):
            rows[kk] = lo + kk
        if kf_init:
            kf_predict(kf_x, kf_P, kfF, kfQ, tmp)
        status = FAILED
        iters_tot = 0
        iters_first = 0
        cond = math.inf
        conv = False
        n_syn = 0
        n_used = N
        # ---------------------------------------------------------------- prediction (Lagrange extrapolation)
        if n_hist > 0:
            order = min(params.predict_order, n_hist - 1)
            th[:] = 0.0
            for i in range(3):
                t_pred[i] = 0.0
            for j in range(order + 1):
                L = 1.0
                for i2 in range(order + 1):
                    if i2 != j:
                        L *= (s_i - hist_s[i2]) / (hist_s[j] - hist_s[i2])  # Lagrange weight L_j(s)
                for i in range(3):
                    t_pred[i] += L * hist_t[j, i]
                if j > 0:
                    # θ_j = log(R_j R_0ᵀ): rotation of frame j relative to the latest one (world frame)
                    for a in range(3):
                        for b in range(3):
                            R_tmp[a, b] = (
                                hist_R[j, a, 0] * hist_R[0, b, 0]
                                + hist_R[j, a, 1] * hist_R[0, b, 1]
                                + hist_R[j, a, 2] * hist_R[0, b, 2]
                            )
                    so3_log(R_tmp, wv)
                    for i in range(3):
                        th[i] += L * wv[i]
            so3_exp(th, R_tmp)
            for a in range(3):
                for b in range(3):
                    R_pred[a, b] = (
                        R_tmp[a, 0] * hist_R[0, 0, b] + R_tmp[a, 1] * hist_R[0, 1, b] + R_tmp[a, 2] * hist_R[0, 2, b]
                    )
        # ---------------------------------------------------------------- solve with the frame's own planes
        solved = False
        best = math.inf
        conv_pred = False
        if n_hist > 0 and N >= min_planes:
            ok, cond, it, conv_pred = solve_planes(
                pts,
                Xc,
                rows,
                N,
                midx,
                nrm,
                off,
                w,
                syn_m,
                syn_n,
                syn_d,
                0,
                0.0,
                R_pred,
                t_pred,
                params,
                S,
                R_sol,
                t_sol,
            )
            iters_tot += it
            iters_first = it
            conv = conv_pred
            if ok:
                solved = True
                residuals(pts, rows, N, midx, nrm, off, R_sol, t_sol, res, zpos)
                best = weighted_ss(res, rows, N, w)
        # bootstrap also on re-acquisition after extrapolated frames (see reference.py)
        reacquired = solved and n_extrap > 0
        if (
            N >= params.bootstrap_min_planes
            and N >= min_planes
            and (n_hist == 0 or (solved and not conv_pred) or reacquired)
        ):
            # bootstrap (no usable prediction): Newton from each of the 24 cube rotations (every rotation is
            # within 63° of one of them), keep the converged solution of least cost
            Ssum = S[8]
            Ssum[:] = 0.0
            for a in range(3):
                wv[a] = 0.0
            for kk in range(N):
                r = rows[kk]
                for a in range(3):
                    wv[a] += w[r] * nrm[r, a] * off[r]
                    for b in range(3):
                        Ssum[a, b] += w[r] * nrm[r, a] * nrm[r, b]
            if inv3(Ssum, tmp2) != 0.0:
                for a in range(3):
                    t_pred[a] = tmp2[a, 0] * wv[0] + tmp2[a, 1] * wv[1] + tmp2[a, 2] * wv[2]  # LS point of the planes
                for an in range(anchors.shape[0]):
                    for a in range(3):
                        t_boot[a] = t_pred[a] - (
                            anchors[an, a, 0] * Xc[0] + anchors[an, a, 1] * Xc[1] + anchors[an, a, 2] * Xc[2]
                        )
                    ok2, cond2, it2, conv2 = solve_planes(
                        pts,
                        Xc,
                        rows,
                        N,
                        midx,
                        nrm,
                        off,
                        w,
                        syn_m,
                        syn_n,
                        syn_d,
                        0,
                        0.0,
                        anchors[an],
                        t_boot,
                        params,
                        S,
                        R_try,
                        t_try,
                    )
                    iters_tot += it2
                    if ok2 and conv2:
                        residuals(pts, rows, N, midx, nrm, off, R_try, t_try, res, zpos)
                        ss = weighted_ss(res, rows, N, w)
                        if ss < best:
                            best = ss
                            R_sol[:, :] = R_try
                            t_sol[:] = t_try
                            cond = cond2
                            conv = conv2
                            iters_first = it2
                            solved = True
        if solved:
            status = SOLVED
            # ---------------------------------------------------------------- noise filter (wrong IDs)
            for _p in range(params.filter_passes):
                residuals(pts, rows, n_used, midx, nrm, off, R_sol, t_sol, res, zpos)
                mean_dev = 0.0
                for kk in range(n_used):
                    mean_dev += abs(res[kk])
                mean_dev /= n_used
                thr = max(params.k * mean_dev, params.filter_floor_m)  # drop |r| > k · mean |r|
                n_keep = 0
                for kk in range(n_used):
                    if abs(res[kk]) <= thr:
                        rows2[n_keep] = rows[kk]
                        n_keep += 1
                if n_keep == n_used or n_keep < min_planes:
                    break
                ok2, cond2, it2, conv2 = solve_planes(
                    pts,
                    Xc,
                    rows2,
                    n_keep,
                    midx,
                    nrm,
                    off,
                    w,
                    syn_m,
                    syn_n,
                    syn_d,
                    0,
                    0.0,
                    R_sol,
                    t_sol,
                    params,
                    S,
                    R_try,
                    t_try,
                )
                iters_tot += it2
                if not (ok2 and conv2):
                    break
                R_sol[:, :] = R_try
                t_sol[:] = t_try
                cond = cond2
                for kk in range(n_keep):
                    rows[kk] = rows2[kk]
                n_used = n_keep
        elif n_hist > 0 and kf_init and n_extrap < params.max_extrapolated_frames:
            # ---------------------------------------------------------------- extrapolation planes
            # for each marker, planes through its Kalman-predicted point along the directions its own
            # planes leave unconstrained (eigenvectors of Σ n nᵀ with eigenvalue < τ)
            for m in range(M):
                C[:] = 0.0
                for kk in range(N):
                    r = rows[kk]
                    if midx[r] == m:
                        for a in range(3):
                            for b in range(3):
                                C[a, b] += nrm[r, a] * nrm[r, b]
                lam, vec = np.linalg.eigh(C)
                for j in range(3):
                    if lam[j] < params.tau:
                        syn_m[n_syn] = m
                        dd = 0.0
                        for a in range(3):
                            syn_n[n_syn, a] = vec[a, j]
                            dd += vec[a, j] * kf_x[m, a, 0]
                        syn_d[n_syn] = dd  # plane through the predicted point: n·p̂ = d
                        n_syn += 1
            ok, cond, it, conv = solve_planes(
                pts,
                Xc,
                rows,
                N,
                midx,
                nrm,
                off,
                w,
                syn_m,
                syn_n,
                syn_d,
                n_syn,
                params.extrapolation_weight,
                R_pred,
                t_pred,
                params,
                S,
                R_sol,
                t_sol,
            )
            iters_tot += it
            iters_first = it
            if ok:
                status = EXTRAPOLATED
        # ---------------------------------------------------------------- bookkeeping
        if status != FAILED:
            for kk in range(N):
                dropped[lo + kk] = True
            for kk in range(n_used):
                dropped[rows[kk]] = False
            residuals(pts, rows, n_used, midx, nrm, off, R_sol, t_sol, res, zpos)
            ss = 0.0
            for kk in range(n_used):
                ss += res[kk] * res[kk]
            out_rms[f] = math.sqrt(ss / n_used) if n_used > 0 else math.nan
            out_R[f, :, :] = R_sol
            out_t[f, :] = t_sol
            out_used[f] = n_used
            out_rej[f] = N - n_used
            if status == SOLVED and n_extrap > 0:
                # re-acquired after a gap: restart the history and the Kalman filters (see reference.py)
                n_hist = 0
                kf_init = False
            # history (most recent first)
            for j in range(2, 0, -1):
                hist_s[j] = hist_s[j - 1]
                hist_R[j, :, :] = hist_R[j - 1]
                hist_t[j, :] = hist_t[j - 1]
            hist_s[0] = s_i
            hist_R[0, :, :] = R_sol
            hist_t[0, :] = t_sol
            n_hist = min(n_hist + 1, 3)
            # Kalman update with the solved world positions of all markers
            for m in range(M):
                for a in range(3):
                    zpos[m, a] = R_sol[a, 0] * pts[m, 0] + R_sol[a, 1] * pts[m, 1] + R_sol[a, 2] * pts[m, 2] + t_sol[a]
            if kf_init:
                kf_update(kf_x, kf_P, zpos, params.kalman_measurement_std_m**2, tmp, tmp2)
            else:
                kf_x[:] = 0.0
                for m in range(M):
                    for a in range(3):
                        kf_x[m, a, 0] = zpos[m, a]
                kf_P[:] = 0.0
                kf_P[0, 0] = params.kalman_p0**2
                kf_P[1, 1] = params.kalman_v0**2
                kf_P[2, 2] = params.kalman_a0**2
                kf_init = True
            n_extrap = n_extrap + 1 if status == EXTRAPOLATED else 0
        else:
            out_R[f, :, :] = math.nan
            out_t[f, :] = math.nan
            out_rms[f] = math.nan
            out_used[f] = 0
            out_rej[f] = 0
            # no estimate: the motion history is broken, start again from a bootstrap
            n_hist = 0
            kf_init = False
            n_extrap = 0
        out_status[f] = status
        out_iters[f] = iters_tot
        out_iters_first[f] = iters_first
        out_synth[f] = n_syn
        out_cond[f] = cond
        out_conv[f] = conv
