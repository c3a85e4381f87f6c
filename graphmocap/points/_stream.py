"""numba kernels of the incremental (causal) marker tracker: one frame in, its zero-latency and lagged outputs out.

The same model as :mod:`graphmocap.points._kernels` — per marker a state ``x = [p, v]`` (m, m/s) at nodes (the
frame time and the marker's own plane times within the frame), a white-noise-on-acceleration prior between
nodes, each plane the scalar measurement ``n·p = d`` with variance ``σ²/w`` — but processed one frame at a time
with a bounded memory, so that ``graphmocap live --points`` and the offline ``track --points --method fixed-lag``
run the very same code (:func:`step_frame`; offline: :func:`run_frames` calls it for every frame of a take).

State of one marker (all arrays, updated in place):

* a ring of the last ``R`` nodes: times ``ring_t`` (R,), predicted/filtered means ``ring_xp``/``ring_xf`` (R, 6)
  and covariances ``ring_Pp``/``ring_Pf`` (R, 6, 6), the RTS gains ``ring_C`` (R, 6, 6), ``C_j = P_j Φᵀ (P⁻_{j+1})⁻¹``;
* a ring of the last ``L + 2`` frames (``L`` = lag in frames): their frame node, last node, solved flag, time,
  distance to the last solved frame, planes used and planes seen;
* ``ist`` (int64, :data:`IST_SIZE`) and ``fst`` (float64, :data:`FST_SIZE`) counters, and the filtered state at
  the last node with an accepted plane ``xl`` (6,), ``Pl`` (6, 6) (the gate's re-prediction starts there).

Outputs: one row of :data:`ROW_SIZE` floats per frame, ``x, y, z, std_x, std_y, std_z, status, planes_used,
planes_rejected, dist_s, frame`` (status 0 solved, 1 predicted, 2 failed, 3 failed before the marker's first
plane; NaN position/std where failed).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graphmocap.points._kernels import (
    _chol_solve,
    _mm,
    _mmt,
    _mv,
    consensus_weights,
    robust_update,
    transition,
)

# ist: integer state
I_NODES, I_LAST, I_STARTED, I_FRAMES, I_LAST_SOLVED, I_PREV_EMPTY = range(6)
IST_SIZE = 6
# fst: float state
F_T_SOLVED, F_T_LAST, F_QLOC = range(3)
FST_SIZE = 3
# prm: parameters
(
    P_Q, P_POS2, P_VEL2, P_KIND, P_C, P_ROBUST, P_GATE, P_GATE_AFTER, P_CUT, P_FLAG, P_MIN_PLANES, P_MAX_COND,
    P_MAX_PRED_S, P_MAX_PRED_STD, P_LAG, P_PERIOD, P_WEIGHTED, P_K, P_PASSES, P_FLOOR, P_GAPQ_WIN, P_GAPQ_H,
) = range(22)  # fmt: skip
PRM_SIZE = 22
ROW_SIZE = 11
S_SOLVED, S_PREDICTED, S_FAILED, S_NOT_STARTED = 0, 1, 2, 3
_GRID_S = 1e-7  # plane times are taken to this grid relative to their frame time (as the batch's node grid)


@njit(cache=True)
def sym3_condition(a00, a01, a02, a11, a12, a22):
    """``λ_max/λ_min`` of a symmetric 3×3 matrix (closed-form eigenvalues; ``inf`` when singular)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    if p1 == 0.0:
        e1 = max(a00, max(a11, a22))
        e3 = min(a00, min(a11, a22))
    else:
        q = (a00 + a11 + a22) / 3.0  # q = tr A / 3
        p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
        p = math.sqrt(p2 / 6.0)
        b00, b11, b22 = (a00 - q) / p, (a11 - q) / p, (a22 - q) / p
        b01, b02, b12 = a01 / p, a02 / p, a12 / p
        r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
        r = min(1.0, max(-1.0, r))  # r = det(B)/2, B = (A − qI)/p
        phi = math.acos(r) / 3.0
        e1 = q + 2.0 * p * math.cos(phi)  # λ = q + 2p cos(φ + 2πk/3)
        e3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    if not (e3 > 1e-12 * max(e1, 1e-300)):
        return np.inf
    return e1 / e3


@njit(cache=True)
def _solve3(A, b):
    """x with A x = b for a (3, 3) A (explicit inverse by cofactors); NaN when singular."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    x = np.full(3, np.nan)
    if det == 0.0 or not np.isfinite(det):
        return x
    c10 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c20 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c21 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    x[0] = (c00 * b[0] + c10 * b[1] + c20 * b[2]) / det  # x = adj(A) b / det A
    x[1] = (c01 * b[0] + c11 * b[1] + c21 * b[2]) / det
    x[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det
    return x


@njit(cache=True)
def _ls_point(pn, pd, ps, mask, weighted, ridge):
    """Least-squares point ``(Σ w n nᵀ + ε I)⁻¹ Σ w n d`` of the planes in ``mask`` (``ε = ridge · tr``), the
    geometry ``Σ n nᵀ`` (3, 3) and the plane count."""
    A = np.zeros((3, 3))
    G = np.zeros((3, 3))
    b = np.zeros(3)
    n_used = 0
    for i in range(pd.shape[0]):
        if not mask[i]:
            continue
        n_used += 1
        wi = 1.0 / ps[i] ** 2 if weighted else 1.0
        for a in range(3):
            b[a] += wi * pn[i, a] * pd[i]  # Σ w n d
            for c in range(3):
                A[a, c] += wi * pn[i, a] * pn[i, c]  # Σ w n nᵀ
                G[a, c] += pn[i, a] * pn[i, c]
    if ridge > 0.0:
        eps = ridge * (A[0, 0] + A[1, 1] + A[2, 2])
        for a in range(3):
            A[a, a] += eps
    return _solve3(A, b), G, n_used


@njit(cache=True)
def deviation_filter(pn, pd, ps, prm, keep):
    """The baseline's per-frame rule on one frame's planes (the document's deviation filter), in place on ``keep``.

    Least-squares point of the kept planes; drop planes with ``|n·p − d| > k × mean`` (and above the floor), solve
    again (``filter_passes`` times). Returns (solved, position (3,)).
    """
    n = pd.shape[0]
    for i in range(n):
        keep[i] = True
    weighted = prm[P_WEIGHTED] > 0.5
    p, G, n_used = _ls_point(pn, pd, ps, keep, weighted, 0.0)
    ok = (
        n_used >= prm[P_MIN_PLANES]
        and sym3_condition(G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2], G[2, 2]) <= prm[P_MAX_COND]
    )
    for _ in range(int(prm[P_PASSES])):
        if not ok:
            break
        mean = 0.0
        dev = np.empty(n)
        for i in range(n):
            dev[i] = abs(pn[i, 0] * p[0] + pn[i, 1] * p[1] + pn[i, 2] * p[2] - pd[i])  # |n·p − d|
            mean += dev[i]
        mean /= n  # the mean over all of the frame's planes (as the baseline)
        dropped = False
        for i in range(n):
            if keep[i] and dev[i] > prm[P_K] * mean and dev[i] > prm[P_FLOOR]:
                keep[i] = False
                dropped = True
        if not dropped:
            break
        p, G, n_used = _ls_point(pn, pd, ps, keep, weighted, 0.0)
        ok = (
            n_used >= prm[P_MIN_PLANES]
            and sym3_condition(G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2], G[2, 2]) <= prm[P_MAX_COND]
        )
    return ok, p


@njit(cache=True)
def _node_update(x, P, pn, pd, ps, w, lo, hi, prm, first):
    """Robust Kalman update of the prediction (x, P) with planes ``lo:hi`` (weights ``w`` updated in place):
    leave-one-out re-weighting as :func:`graphmocap.points._kernels.forward_filter`. Returns (x⁺, P⁺)."""
    return robust_update(x, P, pn, pd, ps, w, lo, hi, prm[P_C], int(prm[P_KIND]), prm[P_CUT], int(prm[P_ROBUST]))


@njit(cache=True)
def _wide(P, pn, ps, lo, hi, c):
    """True when the predicted spread along the planes' normals, ``median sqrt(n P⁻ nᵀ)/σ``, exceeds ``c`` (called
    with the consensus' own agreement width, ``3 × kernel_param``: the prediction is looser than the consensus)."""
    r = np.empty(hi - lo)
    for i in range(lo, hi):
        s = 0.0
        for a in range(3):
            s += pn[i, a] * (P[a, 0] * pn[i, 0] + P[a, 1] * pn[i, 1] + P[a, 2] * pn[i, 2])  # n P⁻ nᵀ
        r[i - lo] = math.sqrt(max(s, 0.0)) / ps[i]
    return np.median(r) > c


@njit(cache=True)
def _gain(ring_t, ring_Pp, ring_Pf, ring_C, j, R, q):
    """RTS gain of node ``j`` (to ``j + 1``): ``C_j = P_j Φᵀ (P⁻_{j+1})⁻¹``."""
    a, b = j % R, (j + 1) % R
    Phi = np.empty((6, 6))
    Q = np.empty((6, 6))
    transition(ring_t[b] - ring_t[a], q, Phi, Q)
    ring_C[a] = _chol_solve(ring_Pp[b], _mm(Phi, ring_Pf[a])).T  # Pp Cᵀ = Φ Pf


@njit(cache=True)
def _smooth_back(ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, e, f, R):
    """Posterior of node ``f`` given the data of nodes ``<= e`` (RTS from ``e`` back)."""
    x = ring_xf[e % R].copy()
    P = ring_Pf[e % R].copy()
    for j in range(e - 1, f - 1, -1):
        a, b = j % R, (j + 1) % R
        x = ring_xf[a] + _mv(ring_C[a], x - ring_xp[b])  # x_j = x_j|j + C_j (x_{j+1} − x⁻_{j+1})
        P = ring_Pf[a] + _mmt(_mm(ring_C[a], P - ring_Pp[b]), ring_C[a])
    return x, P


@njit(cache=True)
def _fill_row(out, x, P, status, used, seen, dist, frame, prm):
    ok = status == S_SOLVED or status == S_PREDICTED
    big = 0.0
    for a in range(3):
        s = math.sqrt(max(P[a, a], 0.0))
        out[3 + a] = s
        out[a] = x[a]
        big = max(big, s) if s == s else np.inf
    if status == S_PREDICTED and not (big <= prm[P_MAX_PRED_STD]):
        status = S_FAILED  # the prior alone no longer places the marker usefully
        ok = False
    if not ok:
        for a in range(6):
            out[a] = np.nan
    out[6] = status
    out[7] = used
    out[8] = seen - used
    out[9] = dist
    out[10] = frame


@njit(cache=True)
def emit_lagged(f, kh, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, fr_node, fr_end, fr_solved, fr_t, fr_dprev,
                fr_used, fr_seen, prm, out):  # fmt: skip
    """The output of frame ``f`` given the data of frames ``<= kh`` into ``out`` (:data:`ROW_SIZE`)."""
    R = ring_t_len = ring_xf.shape[0]
    FR = fr_node.shape[0]
    a = f % FR
    target, e = fr_node[a], fr_end[kh % FR]
    d_next = np.inf
    for g in range(f + 1, kh + 1):
        if fr_solved[g % FR]:
            d_next = fr_t[g % FR] - fr_t[a]
            break
    dist = min(fr_dprev[a], d_next)
    if target < 0:
        status = S_NOT_STARTED
        x = np.zeros(6)
        P = np.zeros((6, 6))
    else:
        if e - target >= ring_t_len:
            raise ValueError("points stream: the node ring is too small for the lag")
        x, P = _smooth_back(ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, e, target, R)
        status = S_SOLVED if fr_solved[a] else (S_PREDICTED if dist <= prm[P_MAX_PRED_S] else S_FAILED)
    _fill_row(out, x, P, status, fr_used[a], fr_seen[a], dist, f, prm)


@njit(cache=True)
def _local_q_update(k, ok, x, t, qh_p, qh_ok, fst, prm):
    """Update the local motion's PSD estimate with frame ``k`` (causal), for the steps across gaps.

    From the *filtered* positions ``x`` (robust to wrong IDs, unlike the raw per-frame fixes) at the last node
    (time ``t``) of solved frames ``k, k − h, k − 2h``: ``D = v₂ − v₁`` of the mean velocities over the two intervals
    (``= (p_k − 2 p_{k−h} + p_{k−2h})/τ`` on a uniform grid) has ``E[D_a²] = (2/3) q τ`` per axis for a WNOA (plus a
    noise term, negligible at ``τ ≈ 20 ms`` for sub-millimetre positions); an exponential moving mean of ``|D|²/3``
    with time constant ``P_GAPQ_WIN`` seconds is kept in ``fst[F_QLOC]`` as ``q_local = 1.5 · mean / τ``.
    """
    if prm[P_GAPQ_WIN] <= 0.0:
        return
    h = int(prm[P_GAPQ_H])
    H = qh_ok.shape[0]
    a = k % H
    qh_ok[a] = ok
    qh_p[a, 0], qh_p[a, 1], qh_p[a, 2], qh_p[a, 3] = x[0], x[1], x[2], t
    if k < 2 * h or not (ok and qh_ok[(k - h) % H] and qh_ok[(k - 2 * h) % H]):
        return
    b, c = (k - h) % H, (k - 2 * h) % H
    t1, t2 = qh_p[b, 3] - qh_p[c, 3], qh_p[a, 3] - qh_p[b, 3]
    if not (t1 > 0.0 and t2 > 0.0):
        return
    tau = 0.5 * (t1 + t2)
    s = 0.0
    for ax in range(3):
        d = (qh_p[a, ax] - qh_p[b, ax]) / t2 - (qh_p[b, ax] - qh_p[c, ax]) / t1  # D = v₂ − v₁
        s += d * d / 3.0
    q_s = 1.5 * s / tau  # q = (3/2) E[D²] / τ
    m = fst[F_QLOC]
    beta = min(1.0, prm[P_PERIOD] / prm[P_GAPQ_WIN])
    fst[F_QLOC] = q_s if m != m else m + beta * (q_s - m)  # exponential moving mean


@njit(cache=True)
def step_frame(k, tk, pn, pd, ps, po, w, ring_t, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, ist, fst, xl, Pl,
               qh_p, qh_ok, fr_node, fr_end, fr_solved, fr_t, fr_dprev, fr_used, fr_seen, prm, out_rt, out_lag):  # fmt: skip
    """Push frame ``k`` (time ``tk``, s) of one marker: its planes ``pn`` (n, 3), ``pd`` (n,) (m), ``ps`` (n,) sigmas
    (m), ``po`` (n,) measurement time after ``tk`` (s); ``w`` (n,) receives the final robust weights.

    Nodes of the frame: ``tk`` and ``tk + o`` for each distinct offset (on a 0.1 µs grid, clamped into
    ``[0, period)``). The first node with a plane starts the marker: mean the frame's least-squares point (its
    deviation-filtered fix when it has one), covariance the weak prior. Each node: predict (WNOA), the prior-conflict
    gate (:func:`graphmocap.points._kernels.forward_filter`), the robust update. ``out_rt`` receives frame ``k``'s
    zero-latency output; when ``k >= lag``, ``out_lag`` receives frame ``k − lag``'s lagged output (the posterior
    given frames ``<= k``) and 1 is returned, else 0.
    """
    R = ring_t.shape[0]
    FR = fr_node.shape[0]
    n = pd.shape[0]
    q = prm[P_Q]
    period = prm[P_PERIOD]
    if ist[I_FRAMES] != k:
        raise ValueError("points stream: frames must be pushed in order, one each")
    # the deviation filter's verdict starts the robust weights (as offline)
    keep = np.empty(n, np.bool_)
    base_ok, base_p = deviation_filter(pn, pd, ps, prm, keep) if n > 0 else (False, np.zeros(3))
    for i in range(n):
        w[i] = 1.0 if keep[i] else 0.0
    q_gap = fst[F_QLOC] if fst[F_QLOC] == fst[F_QLOC] else 0.0  # the local motion's q up to frame k − 1
    # offsets on the grid, clamped into [0, period)
    omax = max(0.0, period - _GRID_S)
    o = np.empty(n)
    for i in range(n):
        v = po[i] if po[i] == po[i] else 0.0
        v = round(v / _GRID_S) * _GRID_S
        o[i] = min(max(v, 0.0), omax)
    order = np.argsort(o, kind="mergesort")
    spn = np.empty((n, 3))
    spd = np.empty(n)
    sps = np.empty(n)
    sw = np.empty(n)
    so = np.empty(n)
    for r in range(n):
        i = order[r]
        spn[r, 0], spn[r, 1], spn[r, 2] = pn[i, 0], pn[i, 1], pn[i, 2]
        spd[r], sps[r], sw[r], so[r] = pd[i], ps[i], w[i], o[i]
    a_fr = k % FR
    fr_t[a_fr] = tk
    fr_node[a_fr] = -1
    if ist[I_STARTED] == 0 and n > 0:
        ist[I_STARTED] = 1
        if base_ok:
            x0p = base_p
        else:
            msk = np.ones(n, np.bool_)
            x0p, _, _ = _ls_point(pn, pd, ps, msk, False, 1e-9)  # ≈ the min-norm point of 1–2 planes
            if not np.all(np.isfinite(x0p)):
                x0p = np.zeros(3)
        x0 = np.zeros(6)
        x0[0], x0[1], x0[2] = x0p[0], x0p[1], x0p[2]
    else:
        x0 = np.zeros(6)
    if ist[I_STARTED] == 1:
        Phi = np.empty((6, 6))
        Q = np.empty((6, 6))
        gate = prm[P_GATE]
        c = prm[P_C]
        lo = 0
        first_node = True
        while first_node or lo < n:
            tau = tk
            hi = lo
            if first_node:
                while hi < n and so[hi] == 0.0:
                    hi += 1
            else:
                tau = tk + so[lo]
                while hi < n and so[hi] == so[lo]:
                    hi += 1
            j = ist[I_NODES]
            rj = j % R
            ring_t[rj] = tau
            if first_node:
                fr_node[a_fr] = j
            if j == 0:
                x = x0
                P = np.zeros((6, 6))
                for a in range(3):
                    P[a, a] = prm[P_POS2]
                    P[3 + a, 3 + a] = prm[P_VEL2]
            else:
                rp = (j - 1) % R
                # the step into a frame after one without planes: the local motion's q (if larger)
                q_step = max(q, q_gap) if (first_node and ist[I_PREV_EMPTY] == 1) else q
                transition(tau - ring_t[rp], q_step, Phi, Q)
                x = _mv(Phi, ring_xf[rp])  # x⁻ = Φ x
                P = _mmt(_mm(Phi, ring_Pf[rp]), Phi) + Q  # P⁻ = Φ P Φᵀ + Q
            last = ist[I_LAST]
            if prm[P_ROBUST] > 0 and hi - lo >= 4:
                if last < 0 or _wide(P, spn, sps, lo, hi, 3.0 * c):
                    # no measured node yet, or a prediction looser than the consensus' agreement width (the frame
                    # after the first: the velocity is still unknown): the largest agreeing set starts the
                    # weights, so that a few wrong IDs cannot pull the start of the re-weighting
                    consensus_weights(spn, spd, sps, lo, hi, 3.0 * c, sw, 4)
                elif gate > 0.0 and tau - fst[F_T_LAST] > prm[P_GATE_AFTER]:
                    ratios = np.empty(hi - lo)
                    n_far = 0
                    for i in range(lo, hi):
                        n0, n1, n2 = spn[i, 0], spn[i, 1], spn[i, 2]
                        r = n0 * x[0] + n1 * x[1] + n2 * x[2] - spd[i]
                        s = 0.0
                        for a in range(3):
                            s += spn[i, a] * (P[a, 0] * n0 + P[a, 1] * n1 + P[a, 2] * n2)
                        if r * r > gate * gate * (sps[i] ** 2 + s):
                            n_far += 1
                        ratios[i - lo] = (r * r - sps[i] ** 2) / max(s, 1e-300)  # (r² − σ²)/(n P⁻ nᵀ)
                    alpha = 4.0 * np.median(ratios)
                    need = max(4, (hi - lo) // 2 + 1)
                    if (
                        2 * n_far > hi - lo
                        and alpha > 1.0
                        and consensus_weights(spn, spd, sps, lo, hi, 3.0 * c, sw, need) >= need
                    ):
                        # predict again from the last measured node with α q (one WNOA step from there equals
                        # the chain of steps); the nodes since, still in the ring, get that prediction
                        for kk in range(max(last + 1, j - R + 1), j + 1):
                            tk2 = ring_t[kk % R]
                            transition(tk2 - fst[F_T_LAST], q * alpha, Phi, Q)
                            xk = _mv(Phi, xl)
                            Pk = _mmt(_mm(Phi, Pl), Phi) + Q  # P⁻ = Φ P Φᵀ + α Q
                            if kk < j:
                                ring_xp[kk % R] = xk
                                ring_Pp[kk % R] = Pk
                                ring_xf[kk % R] = xk
                                ring_Pf[kk % R] = Pk
                            else:
                                x, P = xk, Pk
                        ring_xp[rj] = x
                        ring_Pp[rj] = P
                        for kk in range(max(last, j - R + 1), j - 1):
                            _gain(ring_t, ring_Pp, ring_Pf, ring_C, kk, R, q)
            ring_xp[rj] = x
            ring_Pp[rj] = P
            xu, Pu = _node_update(x, P, spn, spd, sps, sw, lo, hi, prm, first_node)
            ring_xf[rj] = xu
            ring_Pf[rj] = Pu
            if j > 0:
                _gain(ring_t, ring_Pp, ring_Pf, ring_C, j - 1, R, q)
            for i in range(lo, hi):
                if sw[i] >= 0.1:  # a node whose planes were all rejected does not anchor the re-prediction
                    ist[I_LAST] = j
                    fst[F_T_LAST] = tau
                    xl[:] = xu
                    Pl[:, :] = Pu
                    break
            ist[I_NODES] = j + 1
            first_node = False
            lo = hi
    # the frame's weights back in take order; accepted planes and whether they fix the point
    used = 0
    G = np.zeros((3, 3))
    for r in range(n):
        i = order[r]
        w[i] = sw[r]
        if sw[r] >= prm[P_FLAG]:
            used += 1
            for a in range(3):
                for b in range(3):
                    G[a, b] += spn[r, a] * spn[r, b]
    solved = (
        used >= prm[P_MIN_PLANES]
        and sym3_condition(G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2], G[2, 2]) <= prm[P_MAX_COND]
    )
    fr_end[a_fr] = ist[I_NODES] - 1
    fr_solved[a_fr] = solved
    fr_used[a_fr] = used
    fr_seen[a_fr] = n
    if solved:
        ist[I_LAST_SOLVED] = k
        fst[F_T_SOLVED] = tk
    fr_dprev[a_fr] = 0.0 if solved else (tk - fst[F_T_SOLVED] if ist[I_LAST_SOLVED] >= 0 else np.inf)
    ist[I_FRAMES] = k + 1
    ist[I_PREV_EMPTY] = 1 if n == 0 else 0
    if fr_node[a_fr] >= 0:
        e = fr_end[a_fr] % R
        _local_q_update(k, solved, ring_xf[e], ring_t[e], qh_p, qh_ok, fst, prm)
    emit_lagged(k, k, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, fr_node, fr_end, fr_solved, fr_t, fr_dprev,
                fr_used, fr_seen, prm, out_rt)  # fmt: skip
    L = int(prm[P_LAG])
    if k >= L:
        emit_lagged(k - L, k, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, fr_node, fr_end, fr_solved, fr_t,
                    fr_dprev, fr_used, fr_seen, prm, out_lag)  # fmt: skip
        return 1
    return 0


@njit(cache=True)
def run_frames(times, start, pn, pd, ps, po, w, ring_t, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, ist, fst, xl, Pl,
               qh_p, qh_ok, fr_node, fr_end, fr_solved, fr_t, fr_dprev, fr_used, fr_seen, prm, rt, lag):  # fmt: skip
    """Every frame of a take through :func:`step_frame`, then the last ``lag`` frames' lagged outputs.

    ``start`` (F + 1,): frame ``k``'s planes are rows ``start[k]:start[k+1]`` of ``pn, pd, ps, po, w``. Fills
    ``rt`` and ``lag`` (F, :data:`ROW_SIZE`).
    """
    F = times.shape[0]
    L = int(prm[P_LAG])
    out_rt = np.empty(ROW_SIZE)
    out_lag = np.empty(ROW_SIZE)
    for k in range(F):
        a, b = start[k], start[k + 1]
        wk = w[a:b].copy()
        got = step_frame(k, times[k], pn[a:b], pd[a:b], ps[a:b], po[a:b], wk, ring_t, ring_xp, ring_Pp, ring_xf,
                         ring_Pf, ring_C, ist, fst, xl, Pl, qh_p, qh_ok, fr_node, fr_end, fr_solved, fr_t, fr_dprev, fr_used,
                         fr_seen, prm, out_rt, out_lag)  # fmt: skip
        w[a:b] = wk
        rt[k] = out_rt
        if got:
            lag[k - L] = out_lag
    for f in range(max(0, F - L), F):
        emit_lagged(f, F - 1, ring_xp, ring_Pp, ring_xf, ring_Pf, ring_C, fr_node, fr_end, fr_solved, fr_t,
                    fr_dprev, fr_used, fr_seen, prm, out_lag)  # fmt: skip
        lag[f] = out_lag
