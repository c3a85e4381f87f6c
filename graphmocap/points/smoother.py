"""Marker smoothers: point-on-plane measurements on a white-noise-on-acceleration prior in R³.

Each marker is an independent linear Gaussian state-space model (for fixed robust weights): states
``x = [p, v]`` at *nodes* — the frame times plus the marker's own plane times where those differ
(strobed planes, measured at ``t_k + o``). A strobed plane is therefore a measurement of the state at its
own time, which is the exact Gaussian-process model of the WNOA prior (the WNOA is Markov, so inserting a
state at ``τ`` loses nothing; the cubic Hermite interpolation ``p(τ)`` from the states of ``t_k, t_{k+1}``
is the mean of that state given its neighbours, and drops the process noise between them).

The solution for fixed weights is the Kalman filter + Rauch–Tung–Striebel smoother
(:mod:`graphmocap.points._kernels`), which is the least-squares optimum of the factor graph
``Σ_planes w (n·p − d)²/σ² + Σ_steps ‖x_{j+1} − Φ x_j‖²_Q + prior`` — the graph GTSAM would solve, since every
factor is linear — in O(nodes) time. Robust kernels are iteratively re-weighted least squares:

* a plane whose weight falls below ``flag_weight`` is left out (counted in ``planes_rejected``): a truncated
  kernel, since the Cauchy weight never reaches zero;
* ``batch``: a causal robust pass gives the first weights, then re-weighting from the smoothed residuals
  ``u = (n·p − d)/σ`` until no weight moves by more than 1e-6 (at most ``irls_iterations``);
* ``fixed-lag``: causal weights (each node's planes re-weighted from their residual at the node's
  estimate, whitened by the predicted spread ``sqrt(σ² + n P⁻ nᵀ)``); the zero-latency output of frame
  ``k`` is the posterior of its state given the data of frames ``<= k``, the lagged output given the data
  of frames ``<= k + round(lag_s · rate)`` (an exact fixed-lag RTS pass from that frame back).
"""

from __future__ import annotations

import numpy as np

from graphmocap.points import _kernels as K
from graphmocap.points.baseline import solve_frames
from graphmocap.points.config import PointsConfig
from graphmocap.points.crlb import group_condition, group_information
from graphmocap.points.planes import MarkerPlanes
from graphmocap.points.result import PointTrack

__all__ = ["MarkerNodes", "build_nodes", "consistent_fixes", "estimate_q", "smooth_marker", "frame_status"]

_STROBE_GRID_S = 1e-7  # plane times are taken to this grid relative to their frame time (merges equal strobe slots)
_Q_FALLBACK = 0.05  # (m/s²)²/Hz when ``q: auto`` has too few fixes (the bodies' fallback for q_translation)


class MarkerNodes:
    """The node grid of one marker.

    Attributes
    ----------
    t : (J,) node times (s), increasing
    frame_node : (F,) node of each frame time
    end_node : (F,) last node holding data of frames ``<= k``
    node : (N,) node of each plane (take order); order : (N,) planes sorted by node; start : (J + 1,) offsets
    """

    def __init__(self, planes: MarkerPlanes, times: np.ndarray) -> None:
        T = np.asarray(times, float)
        tf = T[planes.frame]
        off = np.round((planes.time - tf) / _STROBE_GRID_S) * _STROBE_GRID_S  # o = τ − t_k on a 0.1 µs grid
        tau = np.where(off == 0.0, tf, tf + off)
        self.t = np.unique(np.concatenate([T, tau]))
        self.frame_node = np.searchsorted(self.t, T)
        self.node = np.searchsorted(self.t, tau)
        self.order = np.argsort(self.node, kind="stable")
        self.start = np.searchsorted(self.node[self.order], np.arange(len(self.t) + 1)).astype(np.int64)
        mx = self.frame_node.copy()
        if len(planes):
            np.maximum.at(mx, planes.frame, self.node)
        self.end_node = np.maximum.accumulate(mx)


def build_nodes(planes: MarkerPlanes, times: np.ndarray) -> MarkerNodes:
    """The :class:`MarkerNodes` of ``planes`` over the frame ``times`` (F,)."""
    return MarkerNodes(planes, times)


def estimate_q(
    times: np.ndarray, position: np.ndarray, valid: np.ndarray, floor: float, max_window_s: float = 0.1
) -> float:
    """``q`` (m/s²)²/Hz of a per-frame marker track (``q: auto``), the bodies' estimator in R³
    (:mod:`graphmocap.engine.qestimate`, restated for R³).

    The difference of the mean velocities over two adjacent windows of ``τ = h·Δt``,
    ``D = (p_{k+h} − 2 p_k + p_{k−h})/τ``, has per axis ``E[D²] = (2/3) q τ + 6 σ²/τ²``; trimmed second moments at
    several strides are fitted with ``A τ + B/τ²`` and ``q = 1.5 A``. Too few fixes: the bodies' fallback 0.05.

    Parameters
    ----------
    times : (F,) frame times (s), uniform; position : (F, 3) (m); valid : (F,) bool frames fixed by their planes
    floor : smallest returned value
    """
    F = len(times)
    ok = valid & np.all(np.isfinite(position), axis=1)
    if F < 8 or ok.sum() < 8:
        return _Q_FALLBACK
    dt = float(np.median(np.diff(times)))
    h_max = int(max(2, min(max_window_s / dt, F // 4)))
    taus, ms = [], []
    for h in sorted({int(round(h)) for h in np.geomspace(1, h_max, 6)}):
        k = np.arange(h, F - h)
        k = k[ok[k - h] & ok[k] & ok[k + h]]
        if k.size < 20:
            continue
        tau = h * dt
        D = (position[k + h] - 2.0 * position[k] + position[k - h]) / tau  # D = (p₊ − 2p + p₋)/τ
        taus.append(tau)
        ms.append(_trimmed_mean(D**2))
    if len(taus) < 2:
        return _Q_FALLBACK
    tau, m = np.array(taus), np.array(ms)
    if not np.all(m > 0):
        return float(floor)
    M = np.stack([tau, 1.0 / tau**2], axis=1) / m[:, None]  # relative least squares of m ≈ A τ + B/τ²
    coef, *_ = np.linalg.lstsq(M, np.ones_like(m), rcond=None)
    A = coef[0]
    if not np.isfinite(A) or A <= 0:
        A = m[-1] / tau[-1]
    return max(1.5 * float(A), float(floor))  # q = (3/2) A since E[D²] = (2/3) q τ


def consistent_fixes(chi2: np.ndarray, used: np.ndarray, z: float = 3.72) -> np.ndarray:
    """(F,) bool: per-frame fixes whose planes agree with their sigmas (chi-square test, one-sided ``z``).

    ``q: auto`` is fitted to the second differences of the per-frame fixes; a fix that kept a wrong ID (the
    deviation filter leaves many in frames of ~15 planes) is displaced by millimetres and inflates them: on
    ``wrong_ids`` 3–5× the ``q`` of the same motion without wrong IDs. Such a fix has a large
    ``χ² = Σ ((n·p − d)/σ)²`` for its ``used − 3`` degrees of freedom: kept when ``χ² <=`` the Wilson–Hilferty
    quantile ``ν (1 − 2/(9ν) + z sqrt(2/(9ν)))³`` (``z = 3.72``: 99.99 %); fixes from exactly 3 planes (``ν = 0``)
    cannot be tested and are kept.

    Parameters
    ----------
    chi2 : (F,) sum of squared whitened residuals of the kept planes; used : (F,) planes kept
    """
    nu = np.asarray(used, float) - 3.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lim = nu * (1.0 - 2.0 / (9.0 * nu) + z * np.sqrt(2.0 / (9.0 * nu))) ** 3  # χ²_ν quantile (Wilson–Hilferty)
    return (nu <= 0) | (np.asarray(chi2, float) <= lim)


def _trimmed_mean(x: np.ndarray, trim: float = 0.005) -> float:
    """Mean without the largest ``trim`` fraction (as the bodies' estimator: drops isolated bad fixes)."""
    v = np.sort(np.asarray(x, float).ravel())
    return float(v[: max(1, int(np.ceil(v.size * (1.0 - trim))))].mean())


def frame_status(
    solved: np.ndarray, times: np.ndarray, horizon: np.ndarray, max_predicted_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame status of a smoother output and the distance (s) to the nearest usable fix.

    Parameters
    ----------
    solved : (F,) bool, the frame's accepted planes fix the point
    times : (F,) frame times (s)
    horizon : (F,) int, last frame whose data the output of frame ``k`` may use
    max_predicted_s : a frame farther than this from every usable solved frame is ``failed``
    """
    F = len(times)
    idx = np.arange(F)
    prev = np.maximum.accumulate(np.where(solved, idx, -1))
    nxt = np.minimum.accumulate(np.where(solved, idx, F)[::-1])[::-1]
    d_prev = np.where(prev >= 0, times - times[np.clip(prev, 0, F - 1)], np.inf)
    usable = (nxt < F) & (nxt <= horizon)
    d_next = np.where(usable, times[np.clip(nxt, 0, F - 1)] - times, np.inf)
    dist = np.minimum(d_prev, d_next)
    status = np.where(solved, "solved", np.where(dist <= max_predicted_s, "predicted", "failed")).astype("<U9")
    return status, dist


def _too_uncertain(status: np.ndarray, std: np.ndarray, cfg: PointsConfig) -> np.ndarray:
    """``predicted`` frames whose largest std exceeds ``max_predicted_std_m`` become ``failed``."""
    out = status.copy()
    out[(status == "predicted") & ~(np.max(std, axis=1) <= cfg.max_predicted_std_m)] = "failed"
    return out


def _reasons(status: np.ndarray, count: np.ndarray, inl: np.ndarray, cfg: PointsConfig) -> np.ndarray:
    reason = np.full(len(status), "", dtype="<U64")
    pred = status == "predicted"
    reason[pred & (count == 0)] = "no planes: motion prior"
    reason[pred & (count > 0) & (inl < cfg.min_planes)] = f"fewer than {cfg.min_planes} planes: motion prior"
    reason[pred & (inl >= cfg.min_planes)] = "ill-conditioned planes: motion prior"
    reason[status == "failed"] = (
        f"more than {cfg.max_predicted_s:g} s from a solved frame or std above {cfg.max_predicted_std_m:g} m"
    )
    return reason


def _gap_steps(nodes: MarkerNodes, planes: MarkerPlanes, T: np.ndarray, base: dict, q: float, cfg: PointsConfig):
    """(J,) PSD of the step into each node: ``max(q, q_local)`` after a frame without planes, else ``q``.

    ``q_local``: :func:`graphmocap.points._kernels.local_q_series` of the chi-square-consistent per-frame fixes
    (stride ≈ 20 ms, time constant ``gap_q_window_s``), as the fixed-lag's gap steps (there from its filtered
    positions). ``gap_q_window_s = 0``: ``q`` everywhere.
    """
    J = len(nodes.t)
    out = np.full(J, q)
    F = len(T)
    if cfg.gap_q_window_s <= 0 or F < 3 or J < 2:
        return out
    ok = base["solved"] & consistent_fixes(base["chi2"], base["used"])
    h = max(1, int(round(0.02 / float(np.median(np.diff(T))))))
    pos = np.where(ok[:, None], base["position"], 0.0)
    ql = K.local_q_series(np.asarray(T, float), np.ascontiguousarray(pos), ok, h, float(cfg.gap_q_window_s))
    empty = np.bincount(planes.frame, minlength=F) == 0
    node_frame = np.full(J, -1)
    node_frame[nodes.frame_node] = np.arange(F)
    prev = node_frame[:-1]  # the frame of node j − 1 (−1: a strobe node)
    after_gap = (prev >= 0) & empty[np.clip(prev, 0, F - 1)] & np.isfinite(ql[np.clip(prev, 0, F - 1)])
    out[1:][after_gap] = np.maximum(q, ql[prev[after_gap]])
    return out


def smooth_marker(
    planes: MarkerPlanes,
    times: np.ndarray,
    cfg: PointsConfig,
    method: str,
    *,
    q: float | None = None,
) -> tuple[PointTrack, dict]:
    """Track one marker with ``batch`` or ``fixed-lag``.

    Parameters
    ----------
    planes : the marker's planes; times : (F,) frame times (s, uniform)
    cfg : settings (``q`` numeric or ``auto``)
    method : ``batch`` or ``fixed-lag``
    q : PSD override (m²/s³), else ``cfg.q`` (``auto``: estimated from the baseline's positions)

    Returns
    -------
    track, info (``q``, ``iterations``, ``converged``)
    """
    if method not in ("batch", "fixed-lag"):
        raise ValueError(f"unknown smoother {method!r}")
    T = np.asarray(times, float)
    F = len(T)
    base = solve_frames(planes.frame, planes.normal, planes.offset, planes.sigma, F, cfg)
    if q is None:
        fixes = base["solved"] & consistent_fixes(base["chi2"], base["used"])
        q = estimate_q(T, base["position"], fixes, cfg.q_floor) if cfg.q_is_auto else float(cfg.q)
    if method == "fixed-lag":
        # the incremental tracker of ``live --points``, run over the take (:mod:`graphmocap.points.stream`)
        from graphmocap.points.stream import fixed_lag_marker, lag_frames_of, rows_to_track

        rate = 1.0 / float(np.median(np.diff(T))) if F > 1 else 1.0
        lag_rows, rt_rows, _ = fixed_lag_marker(planes, T, cfg, float(q), rate)
        track = rows_to_track(planes.marker, T, lag_rows, rt_rows, cfg)
        return track, {"q": float(q), "lag_frames": lag_frames_of(cfg, rate), "iterations": 1, "converged": True}
    nodes = build_nodes(planes, T)
    o = nodes.order
    pn = np.ascontiguousarray(planes.normal[o])
    pd = np.ascontiguousarray(planes.offset[o])
    ps = np.ascontiguousarray(planes.sigma[o])
    pnode = nodes.node[o]
    w = base["keep"][o].astype(float)  # the deviation filter's verdict starts the robust weights
    if base["solved"].any():
        mu = base["position"][int(np.flatnonzero(base["solved"])[0])]
    elif len(planes):
        A = group_information(np.zeros(len(planes), np.int64), planes.normal, np.ones(len(planes)), 1)[0]
        mu = np.linalg.pinv(A) @ (planes.normal.T @ planes.offset)  # min-norm least-squares point
    else:
        mu = np.zeros(3)
    x0 = np.concatenate([mu, np.zeros(3)])
    P0 = np.diag([cfg.prior_position_sigma_m**2] * 3 + [cfg.prior_velocity_sigma**2] * 3)
    kind = K.KERNEL_IDS[cfg.kernel]
    c = float(cfg.kernel_param)
    robust = 0 if cfg.kernel == "none" else int(cfg.update_iterations)
    gate = float(cfg.prior_gate)
    cut = 0.0 if cfg.kernel == "none" else float(cfg.flag_weight)  # planes counted as rejected are left out
    gate_after = 1.5 * float(np.median(np.diff(T))) if F > 1 else 0.0  # at least one frame without an accepted plane
    filt = (nodes.t, nodes.start, pn, pd, ps)
    q_step = _gap_steps(nodes, planes, T, base, float(q), cfg)
    xp, Pp, xf, Pf = K.forward_filter(*filt, w, q, x0, P0, kind, c, robust, gate, gate_after, cut, q_step)
    iterations = 1
    converged = True
    info: dict = {"q": float(q)}
    if method == "batch":
        converged = cfg.kernel == "none"
        for it in range(max(1, int(cfg.irls_iterations))):
            if it > 0:
                xp, Pp, xf, Pf = K.forward_filter(*filt, w, q, x0, P0, kind, c, 0, gate, gate_after, cut, q_step)
            C = K.rts_gains(nodes.t, q, Pp, Pf)
            xs, Ps = K.rts(xp, Pp, xf, Pf, C)
            iterations = it + 1
            if cfg.kernel == "none":
                break
            w_new = K.weights_of(K.node_residuals(xs, pnode, pn, pd) / ps, c, kind)  # u = (n·p − d)/σ
            if np.max(np.abs(w_new - w), initial=0.0) < 1e-6:
                converged = True
                break
            w = w_new
        X, Pm = xs[nodes.frame_node], Ps[nodes.frame_node]
        horizon = np.full(F, F - 1)
    else:
        C = K.rts_gains(nodes.t, q, Pp, Pf)
        lag = int(round(cfg.lag_s * (1.0 / np.median(np.diff(T)) if F > 1 else 1.0)))
        info["lag_frames"] = lag
        hz = np.minimum(np.arange(F) + lag, F - 1)
        X, Pm = K.lagged(xp, Pp, xf, Pf, C, nodes.end_node[hz], nodes.frame_node)
        Xr, Pr = K.lagged(xp, Pp, xf, Pf, C, nodes.end_node, nodes.frame_node)
        horizon = hz
    # per-frame acceptance: planes with weight >= flag_weight
    inlier = np.empty(len(planes), bool)
    inlier[o] = w >= cfg.flag_weight
    count = np.bincount(planes.frame, minlength=F)
    inl = np.bincount(planes.frame, weights=inlier.astype(float), minlength=F).astype(np.int64)
    geom = group_information(planes.frame, planes.normal, inlier.astype(float), F)
    solved = (inl >= cfg.min_planes) & (group_condition(geom) <= cfg.max_cond)
    status, _ = frame_status(solved, T, horizon, cfg.max_predicted_s)
    pos = X[:, :3].copy()
    std = np.sqrt(np.clip(np.diagonal(Pm[:, :3, :3], axis1=1, axis2=2), 0, None))
    status = _too_uncertain(status, std, cfg)
    bad = status == "failed"
    pos[bad] = np.nan
    std[bad] = np.nan
    track = PointTrack(
        marker=planes.marker,
        time=T.copy(),
        position=pos,
        status=status,
        planes_used=inl,
        planes_rejected=count - inl,
        std=std,
        reason=_reasons(status, count, inl, cfg),
    )
    if method == "fixed-lag":
        st_r, _ = frame_status(solved, T, np.arange(F), cfg.max_predicted_s)
        pr = Xr[:, :3].copy()
        sr = np.sqrt(np.clip(np.diagonal(Pr[:, :3, :3], axis1=1, axis2=2), 0, None))
        st_r = _too_uncertain(st_r, sr, cfg)
        pr[st_r == "failed"] = np.nan
        sr[st_r == "failed"] = np.nan
        track.extra = {"realtime_position": pr, "realtime_std": sr, "realtime_status": st_r}
    info["iterations"] = iterations
    info["converged"] = bool(converged)
    return track, info
