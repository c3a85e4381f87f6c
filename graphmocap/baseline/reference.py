"""numpy implementation of the baseline tracker loop (used when numba is missing; the readable reference).

For each frame of a body, in processing order (forward or backward in time):

1. **Prediction** — the pose is extrapolated from the last (up to three) frames with an estimate by
   Lagrange polynomials in time: position directly, rotation through the rotation vectors of the earlier
   orientations relative to the latest one, ``R_pred = exp(Σ L_j θ_j) R_0`` (order 2 = constant
   acceleration, 1 = constant velocity). The Kalman filters of the markers are predicted one step.
2. **Solve** with the frame's own planes (>= ``min_planes``) by Newton from the prediction
   (:func:`graphmocap.perframe.solver.solve_frame`). Without a prediction (first frames, after a failure) or if
   Newton did not converge, the frame is *bootstrapped*: Newton from each of the 24 rotations of the cube
   group (every rotation is within 63° of one, inside the parameterisation's reach), the converged
   solution of least cost is kept; this needs ``bootstrap_min_planes`` planes.
3. **Noise filter** (wrong marker IDs): residuals of the used planes, drop ``|r| > k · mean|r|`` (and above a
   numerical floor), solve again from the first solution; repeated ``filter_passes`` times. A refit that is
   not well determined or does not converge is discarded (the planes are kept).
4. **Under-determined frames** (too few planes or ill-conditioned): for every marker, planes through its
   Kalman-predicted world point are added along the directions its own planes in this frame leave
   unconstrained — the eigenvectors of ``Σ n nᵀ`` (its plane normals) with eigenvalue below ``τ``: three
   planes for an unseen marker, two for a marker with one plane, one (⊥ both) for a marker with two. Every
   marker is then pinned in all three directions, so ``N + M >= 3·markers >= 6`` and the pose is fixed,
   while the real planes are never contradicted by extrapolated ones in the directions they measure. The
   extra planes carry a low weight (``extrapolation_weight`` relative to a real plane of typical sigma).
   Status ``extrapolated``; at most ``max_extrapolated_frames`` in a row, and only with a history.
5. Frames with an estimate update the history and the Kalman filters (with the world positions of all
   markers from the solved pose). A failed frame breaks the history: the next frame bootstraps. A frame
   solved right after extrapolated ones (re-acquisition) is also bootstrapped (the solution of least cost
   over the prediction and the 24 cube starts is kept) and restarts the history and the Kalman filters.
"""

from __future__ import annotations

import numpy as np

from graphmocap.baseline.kalman import MarkerKalmanBank
from graphmocap.core.geometry import so3_exp, so3_log
from graphmocap.perframe.solver import cube_rotations, solve_frame, solve_frames

__all__ = ["track_body_numpy", "SOLVED", "EXTRAPOLATED", "FAILED"]

SOLVED, EXTRAPOLATED, FAILED = 0, 1, 3


def _predict(hist: list, s: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange extrapolation of (R, t) to step ``s`` from ``hist`` = [(s_j, R_j, t_j)], latest first."""
    k = min(order, len(hist) - 1)
    pts = hist[: k + 1]
    t = np.zeros(3)
    th = np.zeros(3)
    R0 = pts[0][1]
    for j, (sj, Rj, tj) in enumerate(pts):
        L = 1.0
        for i, (si, _, _) in enumerate(pts):
            if i != j:
                L *= (s - si) / (sj - si)  # Lagrange weight L_j(s)
        t += L * tj
        if j > 0:
            th += L * so3_log(Rj @ R0.T)  # θ_j = log(R_j R_0ᵀ)
    return so3_exp(th) @ R0, t


def track_body_numpy(
    pts: np.ndarray,
    bounds: np.ndarray,
    seq: np.ndarray,
    midx: np.ndarray,
    nrm: np.ndarray,
    off: np.ndarray,
    w: np.ndarray,
    cfg,
    dt: float,
) -> dict[str, np.ndarray]:
    """Run the baseline over the frames ``seq`` (in that order) of one body.

    Parameters
    ----------
    pts : (M, 3) body-frame marker points (m)
    bounds : (F + 1,) row offsets per frame (rows of frame ``f``: ``bounds[f]:bounds[f+1]``)
    seq : (F,) frame indices in processing order
    midx : (R,) marker index (row into ``pts``) of each plane
    nrm, off, w : (R, 3), (R,), (R,) plane normals, offsets (m) and weights
    cfg : :class:`graphmocap.baseline.tracker.BaselineConfig`
    dt : frame period (s)

    Returns
    -------
    dict of per-frame arrays (indexed by frame): R (F,3,3), t (F,3), status, used, rejected, rms, iterations,
    iterations_first, synthetic, cond, converged, and per-row ``dropped`` (R,) bool.
    """
    M = pts.shape[0]
    F = bounds.shape[0] - 1
    out = {
        "R": np.full((F, 3, 3), np.nan),
        "t": np.full((F, 3), np.nan),
        "status": np.full(F, FAILED, np.int64),
        "used": np.zeros(F, np.int64),
        "rejected": np.zeros(F, np.int64),
        "rms": np.full(F, np.nan),
        "iterations": np.zeros(F, np.int64),
        "iterations_first": np.zeros(F, np.int64),
        "synthetic": np.zeros(F, np.int64),
        "cond": np.full(F, np.inf),
        "converged": np.zeros(F, bool),
        "dropped": np.zeros(len(off), bool),
    }
    anchors = cube_rotations()
    kw = dict(
        max_iter=cfg.max_iter,
        tol=cfg.tol,
        min_planes=cfg.min_planes,
        max_cond=cfg.max_cond,
        p_max=cfg.p_max,
        backend="numpy",
    )
    kf = MarkerKalmanBank(dt, cfg.kalman_process_var, cfg.kalman_measurement_std_m, cfg.kalman_initial_std, M)
    hist: list = []
    n_extrap = 0
    for s, f in enumerate(seq):
        lo, hi = int(bounds[f]), int(bounds[f + 1])
        N = hi - lo
        rows = np.arange(lo, hi)
        kf.predict()
        status, it_tot, it_first, cond, conv, n_syn = FAILED, 0, 0, np.inf, False, 0
        R_sol: np.ndarray | None = None
        t_sol: np.ndarray | None = None
        solved, best, conv_pred = False, np.inf, False
        if hist:
            R_pred, t_pred = _predict(hist, s, cfg.predict_order)
        if hist and N >= cfg.min_planes:
            sol = solve_frame(nrm[rows], off[rows], pts[midx[rows]], R_pred, t_pred, w[rows], **kw)
            it_tot += sol.iterations
            it_first = sol.iterations
            cond, conv_pred, conv = sol.cond, sol.converged, sol.converged
            if sol.ok:
                solved, R_sol, t_sol = True, sol.R, sol.t
                best = float(np.sum(w[rows] * sol.residuals**2))
        # bootstrap without a history, when Newton did not settle, and on re-acquisition after extrapolated
        # frames: the prediction through a gap may be far off, and Newton from it may settle in a wrong minimum
        reacquired = solved and n_extrap > 0
        if (
            N >= cfg.bootstrap_min_planes
            and N >= cfg.min_planes
            and (not hist or (solved and not conv_pred) or reacquired)
        ):
            wr, nr = w[rows], nrm[rows]
            Ssum = np.einsum("n,ni,nj->ij", wr, nr, nr)
            if np.linalg.det(Ssum) != 0.0:
                p0 = np.linalg.solve(Ssum, np.einsum("n,ni,n->i", wr, nr, off[rows]))  # LS point of the planes
                Xc = pts.mean(axis=0)
                A = len(anchors)
                bs = solve_frames(
                    np.broadcast_to(nr, (A, N, 3)),
                    np.broadcast_to(off[rows], (A, N)),
                    np.broadcast_to(pts[midx[rows]], (A, N, 3)),
                    anchors,
                    p0 - anchors @ Xc,
                    np.broadcast_to(wr, (A, N)),
                    **kw,
                )
                it_tot += int(bs.iterations.sum())
                ss = np.where(bs.ok & bs.converged, np.sum(wr * bs.residuals**2, axis=1), np.inf)
                a = int(np.argmin(ss))
                if ss[a] < best:
                    solved, R_sol, t_sol = True, bs.R[a], bs.t[a]
                    cond, conv, it_first = float(bs.cond[a]), True, int(bs.iterations[a])
        used = rows
        if solved:
            assert R_sol is not None and t_sol is not None  # set with solved
            status = SOLVED
            for _ in range(cfg.filter_passes):
                r = np.einsum("ni,ni->n", nrm[used], pts[midx[used]] @ R_sol.T + t_sol) - off[used]
                thr = max(cfg.k * np.mean(np.abs(r)), cfg.filter_floor_m)  # drop |r| > k · mean |r|
                keep = np.abs(r) <= thr
                if keep.all() or keep.sum() < cfg.min_planes:
                    break
                cand = used[keep]
                sol = solve_frame(nrm[cand], off[cand], pts[midx[cand]], R_sol, t_sol, w[cand], **kw)
                it_tot += sol.iterations
                if not (sol.ok and sol.converged):
                    break
                R_sol, t_sol, cond, used = sol.R, sol.t, sol.cond, cand
        elif hist and kf.initialised and n_extrap < cfg.max_extrapolated_frames:
            p_hat = kf.positions
            sn, sd, sm = [], [], []
            for m in range(M):
                nm = nrm[rows][midx[rows] == m]
                lam, vec = np.linalg.eigh(nm.T @ nm)  # Σ n nᵀ of the marker's own planes
                for j in np.flatnonzero(lam < cfg.tau):
                    sn.append(vec[:, j])
                    sd.append(vec[:, j] @ p_hat[m])  # plane through the predicted point
                    sm.append(m)
            n_syn = len(sd)
            allm = np.concatenate([midx[rows], np.array(sm, np.int64)])
            sol = solve_frame(
                np.concatenate([nrm[rows], np.array(sn).reshape(-1, 3)]),
                np.concatenate([off[rows], np.array(sd)]),
                pts[allm],
                R_pred,
                t_pred,
                np.concatenate([w[rows], np.full(n_syn, cfg.extrapolation_weight)]),
                **kw,
            )
            it_tot += sol.iterations
            it_first = sol.iterations
            cond, conv = sol.cond, sol.converged
            if sol.ok:
                status, R_sol, t_sol = EXTRAPOLATED, sol.R, sol.t
        if status != FAILED:
            assert R_sol is not None and t_sol is not None  # every status but failed has a pose
            out["dropped"][lo:hi] = True
            out["dropped"][used] = False
            r = np.einsum("ni,ni->n", nrm[used], pts[midx[used]] @ R_sol.T + t_sol) - off[used]
            out["rms"][f] = np.sqrt(np.mean(r**2)) if len(used) else np.nan
            out["R"][f], out["t"][f] = R_sol, t_sol
            out["used"][f], out["rejected"][f] = len(used), N - len(used)
            if status == SOLVED and n_extrap > 0:
                # re-acquired after a gap: the history and the Kalman filters hold the extrapolation's own
                # output, not data; restart them here (else each gap extrapolates from the last one's drift)
                hist = []
                kf.reset()
            hist = [(s, R_sol, t_sol)] + hist[:2]
            kf.update(pts @ R_sol.T + t_sol)
            n_extrap = n_extrap + 1 if status == EXTRAPOLATED else 0
        else:
            hist, n_extrap = [], 0
            kf.reset()
        out["status"][f] = status
        out["iterations"][f] = it_tot
        out["iterations_first"][f] = it_first
        out["synthetic"][f] = n_syn
        out["cond"][f] = cond
        out["converged"][f] = conv
    return out
