"""Timed planes on the compressed fast path (both smoothers; pure: gtsam + numpy + numba).

A plane measured ``δ = τ − t_k`` after its frame time ``t_k`` (a strobed marker, a Lighthouse hit) sees the
body at ``T(τ)``, between the states of frames ``k`` and ``k + 1``. The exact path
(``timed_planes: exact``) puts such planes on GTSAM's WNOA interpolation of the two states
(:func:`graphmocap.engine.graph.interpolated_plane_factor`: a Python ``CustomFactor`` inside
``gtsam.WnoaInterpFactorPose3``, called back for every linearisation). The compressed path
(``timed_planes: compressed``, this module) composes the interpolation instead and moves every timed marker
to the frame time: with the body twist ``ϖ(s)`` varying linearly over the frame interval ``Δt`` (the WNOA
prior's mean is constant velocity; its interpolation between two states with twists ``ϖ_k``, ``ϖ_{k+1}`` is
cubic in the pose, to second order this) ::

    T(t_k + δ) ≈ T_k · Exp(ξ(δ)),   ξ(δ) = δ ϖ_k + δ²/(2Δt) (ϖ_{k+1} − ϖ_k)
    n·(T(τ) X) − d = n·(T_k X') − d,   X' = Exp(ξ(δ)) · X

so the timed planes become planes of the frame's own pose ``T_k`` with the points ``X'`` — an ordinary
frame, which enters as ONE compressed prior on ``X(k)`` (:mod:`graphmocap.engine.compress`: its robust
optimum and information, a built-in ``PriorFactorPose3``), with no Python factor per plane or per frame.
The twists are those at the linearisation point: the fixed-lag smoother uses the filter's twist (the
motion prior's prediction, ``ϖ_{k+1} = ϖ_k``); the batch smoother starts from the twists of the per-frame
starts, solves, then re-forms every timed frame's compressed prior at the smoothed twists and solves again
from there, until the re-formed Gaussians stop moving the solution (:data:`TIMED_REFORM_MOVED`, at most
:data:`TIMED_REFORMS` times). What is left out is the dependence of
``Exp(ξ(δ))`` on the twists (the velocity information in the timing of the planes, second order in ``δ``):
measured accuracy in ``docs/timed-planes.md``.

Any plane times within ``[t_k, t_{k+1})`` work (strobed, irregular per plane); a frame without a twist
(no fixed neighbour) keeps its timed planes, and therefore the exact path.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X
from numba import njit

from graphmocap.engine.compress import compress_from, frame_start_for
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import STROBE_TOL_S, BodyFrames, FramePlanes
from graphmocap.engine.init import InitPass
from graphmocap.perframe.robust import KERNEL_IDS, _weight_curvature
from graphmocap.perframe.start_run import se3_log_between

__all__ = [
    "TIMED_PLANES",
    "TIMED_REFORMS",
    "TIMED_REFORM_MOVED",
    "compressed_timing",
    "se3_exp",
    "compensate_points",
    "compensated_frame",
    "compensated_frames",
    "start_twists",
    "solution_twists",
    "timed_start",
    "reform",
]

#: ``smoother.timed_planes``: ``exact`` (WNOA-interpolated stacked factors) or ``compressed`` (this module).
TIMED_PLANES = ("exact", "compressed")
#: Batch: most re-forms of the timed frames' Gaussians at the solution (each one more solve). The re-forms repeat
#: until the Gaussians stop moving (:data:`TIMED_REFORM_MOVED`); one suffices on the shipped strobed scenarios.
#: With one only, fast Lighthouse motion (``index-yank-up-down``, 4 m/s) ended on Gaussians formed where the
#: solve then left by far (the re-formed graph's first step predicted decreases of 42–458 in ½χ²): 29 of 126
#: frames predicted, 21.6 mm median off the exact path; a second re-form predicts 0.09–4.5 (docs/timed-planes.md).
TIMED_REFORMS = 4
#: Batch: the re-formed graph's first Gauss–Newton step predicting a decrease above this (½χ²; or one that did not
#: converge within ``TIMED_GN_STEPS`` tests) means the solution moved off the point the Gaussians were formed at by
#: more than the Gaussians' own uncertainty (a decrease of 1 is a step of one standard deviation along the graph's
#: information), so they are re-formed at the new solution. (Strobed 3000 / 10,000 frames: 0.024 / 0.051.)
TIMED_REFORM_MOVED = 1.0
#: Batch: the first solve already on the timed frames' Gaussians at the starts' twists (True), or on the
#: compiled start's pose priors of the composed planes (False: half the Gaussians to form, 4.4 s against 5.5 s
#: on 3000 frames of ``strobed_24``, the same RMSE to 5e-5 relative; but the robust stage alone, one re-form
#: later, sat 2.7e-5 m from the fixed-lag smoother with a lag longer than the take, against 4e-6 m with True).
START_GAUSSIANS = True


#: Largest body-twist component (rad/s, m/s) a timed frame is composed with. Beyond it (hostile takes: frame
#: rates of 1e157 Hz make finite-difference twists of 1e156) the frame keeps its planes' own times, the exact
#: path; no real body turns at 10⁴ rad/s or moves at 10⁴ m/s.
MAX_TWIST = 1e4


def sane_twists(w: np.ndarray) -> np.ndarray:
    """(…,) bool: the (…, 6) twists are finite and within :data:`MAX_TWIST`."""
    w = np.asarray(w, float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(w).all(axis=-1) & (np.abs(w).max(axis=-1) <= MAX_TWIST)


def compressed_timing(cfg: SmootherConfig) -> bool:
    """Timed planes take the compressed path under ``cfg`` (interpolation on, compressed factors on)."""
    return cfg.timed_compressed


@njit(cache=True)
def _exp_into(xi, R, t):
    """``(R, t) = Exp(ξ)``, ``ξ = [ω, v]`` — GTSAM's ``Pose3.Expmap``: ``R = exp([ω]×)``, ``t = V(ω) v``."""
    wx, wy, wz = xi[0], xi[1], xi[2]
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-6:  # series: A = 1 − θ²/6, B = 1/2 − θ²/24, C = 1/6 − θ²/120
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        a, b, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th)
    # W = [ω]×, W² = ωωᵀ − θ² I
    W = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))
    w = (wx, wy, wz)
    for i in range(3):
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            W2 = w[i] * w[j] - th2 * eye
            R[i, j] = eye + a * W[i][j] + b * W2  # R = I + A W + B W²
    for i in range(3):
        s = 0.0
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            W2 = w[i] * w[j] - th2 * eye
            s += (eye + b * W[i][j] + c * W2) * xi[3 + j]  # t = (I + B W + C W²) v
        t[i] = s


@njit(cache=True)
def _compensate(points, times, bounds, frame_times, w0, w1, have, tol, out_points, out_times):
    """Every timed plane of the frames with a twist moved to its frame time (module docstring)."""
    R = np.empty((3, 3))
    tr = np.empty(3)
    xi = np.empty(6)
    n_frames = bounds.shape[0] - 1
    for k in range(n_frames):
        tk = frame_times[k]
        dt_frame = frame_times[k + 1] - tk if k + 1 < n_frames else 1.0
        for i in range(bounds[k], bounds[k + 1]):
            d = times[i] - tk
            if not have[k] or d <= tol:
                out_times[i] = times[i]
                for a in range(3):
                    out_points[i, a] = points[i, a]
                continue
            out_times[i] = tk
            if (
                i > bounds[k]
                and times[i] == times[i - 1]
                and out_times[i - 1] == tk
                and points[i, 0] == points[i - 1, 0]
                and points[i, 1] == points[i - 1, 1]
                and points[i, 2] == points[i - 1, 2]
            ):
                for a in range(3):  # (the marker's plane of the row before, same time: the same X')
                    out_points[i, a] = out_points[i - 1, a]
                continue
            acc = 0.0 if k + 1 >= n_frames else d * d / (2.0 * dt_frame)
            for a in range(6):
                xi[a] = d * w0[k, a] + acc * (w1[k, a] - w0[k, a])  # ξ(δ) = δ ϖ_k + δ²/(2Δt)(ϖ_{k+1} − ϖ_k)
            _exp_into(xi, R, tr)
            for a in range(3):  # X' = Exp(ξ)·X
                out_points[i, a] = R[a, 0] * points[i, 0] + R[a, 1] * points[i, 1] + R[a, 2] * points[i, 2] + tr[a]
        # a twist the exponential cannot take (non-finite, or overflowing: a hostile take's frame times) leaves
        # the frame as it was, timed: the exact path's factors
        finite = True
        for i in range(bounds[k], bounds[k + 1]):
            for a in range(3):
                if not math.isfinite(out_points[i, a]):
                    finite = False
        if not finite:
            for i in range(bounds[k], bounds[k + 1]):
                out_times[i] = times[i]
                for a in range(3):
                    out_points[i, a] = points[i, a]


@njit(cache=True)
def _timed_system(nrm, off, X, sig, dts, R, t, w0, w1, dt_frame, use_next, kid, kp, irls, H, g):
    """Robust cost of one frame's planes on ``T(τ) = T_k·Exp(ξ(δ))`` to second order at ``(T_k, ϖ_k[, ϖ_{k+1}])``.

    Fills ``H`` (18, 18) ``= Σ ρ″(u) J Jᵀ`` and ``g`` (18,) ``= Σ ρ'(u) J`` (the gradient), ``J`` the plane's row
    ``du/d[ξ_T, δϖ_k, δϖ_{k+1}]`` (right perturbations); returns ``Σ ρ(u)``. ``use_next`` False: the twist is
    constant over the frame (``ϖ_{k+1} = ϖ_k``, the last 6 entries stay 0).
    """
    N = off.shape[0]
    Rd = np.empty((3, 3))
    td = np.empty(3)
    xi = np.empty(6)
    J = np.zeros(18)
    Xp = np.empty(3)
    rn = np.empty(3)
    tn = np.empty(3)
    m = 18 if use_next else 12
    rho_sum = 0.0
    for a in range(18):
        g[a] = 0.0
        for b in range(18):
            H[a, b] = 0.0
    for i in range(N):
        d = dts[i]
        acc = d * d / (2.0 * dt_frame) if use_next else 0.0
        # (a marker's planes of one time follow each other, one per camera: Exp(ξ) and X' of the row before)
        if i == 0 or d != dts[i - 1] or X[i, 0] != X[i - 1, 0] or X[i, 1] != X[i - 1, 1] or X[i, 2] != X[i - 1, 2]:
            for a in range(6):
                xi[a] = d * w0[a] + acc * (w1[a] - w0[a])  # ξ(δ) = δ ϖ_k + δ²/(2Δt)(ϖ_{k+1} − ϖ_k)
            _exp_into(xi, Rd, td)
            for a in range(3):  # X' = Exp(ξ)·X
                Xp[a] = Rd[a, 0] * X[i, 0] + Rd[a, 1] * X[i, 1] + Rd[a, 2] * X[i, 2] + td[a]
        e = -off[i]
        for a in range(3):  # e = n·(R X' + t) − d
            e += nrm[i, a] * (R[a, 0] * Xp[0] + R[a, 1] * Xp[1] + R[a, 2] * Xp[2] + t[a])
        u = e / sig[i]
        rho, w, c = _weight_curvature(u, kid, kp)
        if irls:
            c = w  # Gauss–Newton on the reweighted planes (Robust::WhitenSystem's linearisation)
        rho_sum += rho
        for a in range(3):  # Rᵀn/σ
            rn[a] = (R[0, a] * nrm[i, 0] + R[1, a] * nrm[i, 1] + R[2, a] * nrm[i, 2]) / sig[i]
        J[0] = Xp[1] * rn[2] - Xp[2] * rn[1]  # J_ξ = [X' × Rᵀn, Rᵀn]/σ
        J[1] = Xp[2] * rn[0] - Xp[0] * rn[2]
        J[2] = Xp[0] * rn[1] - Xp[1] * rn[0]
        J[3], J[4], J[5] = rn[0], rn[1], rn[2]
        if d > 0.0:
            for a in range(3):  # R_τᵀn/σ = R_δᵀ Rᵀn/σ
                tn[a] = Rd[0, a] * rn[0] + Rd[1, a] * rn[1] + Rd[2, a] * rn[2]
            # J_τ = [X × R_τᵀn, R_τᵀn]/σ at the pose of time τ; du/dϖ_k = (δ − acc) J_τ, du/dϖ_{k+1} = acc J_τ
            # (dExp(ξ) ≈ Exp(ξ)·Exp(dξ): the right Jacobian of ξ, |ξ| ≈ δ|ϖ| ≪ 1, taken as I)
            jt0 = X[i, 1] * tn[2] - X[i, 2] * tn[1]
            jt1 = X[i, 2] * tn[0] - X[i, 0] * tn[2]
            jt2 = X[i, 0] * tn[1] - X[i, 1] * tn[0]
            c0, c1 = d - acc, acc
            J[6], J[7], J[8], J[9], J[10], J[11] = c0 * jt0, c0 * jt1, c0 * jt2, c0 * tn[0], c0 * tn[1], c0 * tn[2]
            J[12], J[13], J[14], J[15], J[16], J[17] = c1 * jt0, c1 * jt1, c1 * jt2, c1 * tn[0], c1 * tn[1], c1 * tn[2]
        else:
            for a in range(6, 18):
                J[a] = 0.0
        wu = w * u  # ρ'(u) = w u
        for a in range(m):
            g[a] += wu * J[a]  # ∇ = Σ ρ'(u) J
            ca = c * J[a]
            for b in range(a, m):
                H[a, b] += ca * J[b]  # H = Σ ρ″(u) J Jᵀ (upper triangle)
    for a in range(18):
        for b in range(a):
            H[a, b] = H[b, a]
    return rho_sum


@njit(cache=True)
def _timed_systems(
    nrm, off, X, sig, ptimes, bounds, frame_times, ks, R, t, w0, w1, dt, use_next, kid, kp, irls, H, g, rho
):
    """:func:`_timed_system` of frames ``ks`` (m,) in one call: frame ``ks[j]`` at ``R[j], t[j], w0[j], w1[j]``."""
    for j in range(ks.shape[0]):
        k = ks[j]
        a, b = bounds[k], bounds[k + 1]
        dts = ptimes[a:b] - frame_times[k]
        rho[j] = _timed_system(
            nrm[a:b], off[a:b], X[a:b], sig[a:b], dts, R[j], t[j], w0[j], w1[j], dt[j], use_next[j], kid, kp, irls,
            H[j], g[j],
        )  # fmt: skip


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(4, 4) ``Exp(ξ)`` of ``ξ = [ω, v]`` (rad, m), as ``gtsam.Pose3.Expmap`` (compiled; for tests)."""
    R, t = np.empty((3, 3)), np.empty(3)
    _exp_into(np.ascontiguousarray(xi, dtype=float), R, t)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, t
    return M


def compensate_points(
    points: np.ndarray,
    times: np.ndarray,
    bounds: np.ndarray,
    frame_times: np.ndarray,
    w0: np.ndarray,
    w1: np.ndarray,
    have: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Body points of timed planes moved to their frame time along the twist (module docstring).

    Parameters
    ----------
    points : (P, 3) body-frame marker points (m), frame after frame
    times : (P,) plane times (s), ``t_k ≤ τ < t_{k+1}``
    bounds : (F + 1,) frame ``k``'s planes are rows ``bounds[k]:bounds[k + 1]``
    frame_times : (F,) s
    w0, w1 : (F, 6) body twists ``[ω, v]`` (rad/s, m/s) at frame ``k`` and at frame ``k + 1``
    have : (F,) bool, frame ``k`` has a twist (else its planes are returned unchanged)

    Returns
    -------
    points : (P, 3) ``X' = Exp(ξ(δ))·X`` for the timed planes of frames with a twist, else ``X``
    times : (P,) the frame time for those planes, else the plane's own time
    """
    out_p = np.empty((points.shape[0], 3))
    out_t = np.empty(points.shape[0])
    _compensate(
        np.ascontiguousarray(points, float), np.ascontiguousarray(times, float), np.ascontiguousarray(bounds, np.int64),
        np.ascontiguousarray(frame_times, float), np.ascontiguousarray(w0, float), np.ascontiguousarray(w1, float),
        np.ascontiguousarray(have, np.bool_), STROBE_TOL_S, out_p, out_t,
    )  # fmt: skip
    return out_p, out_t


_ONE_FRAME = np.ones(1, np.bool_)


def compensated_frame(fp: FramePlanes, twist: np.ndarray) -> FramePlanes:
    """Frame ``fp`` with its timed planes moved to the frame time at the constant body twist ``twist`` (6,)
    (the fixed-lag smoother's prediction); ``fp`` itself when none is timed."""
    if not fp.strobed:
        return fp
    w = np.ascontiguousarray(twist, float).reshape(1, 6)
    pts, tms = np.empty((fp.n, 3)), np.empty(fp.n)
    # (the kernel directly: this runs once or twice per pushed frame, the wrapper's conversions cost as much)
    _compensate(
        np.ascontiguousarray(fp.points), np.ascontiguousarray(fp.times), np.array([0, fp.n]), np.array([fp.time]),
        w, w, _ONE_FRAME, STROBE_TOL_S, pts, tms,
    )  # fmt: skip
    return FramePlanes(fp.frame, fp.time, fp.normals, fp.offsets, pts, fp.sigmas, fp.cameras, fp.markers, tms)


def compensated_frames(frames: BodyFrames, w0: np.ndarray, w1: np.ndarray, have: np.ndarray) -> BodyFrames:
    """A copy of ``frames`` whose timed planes are moved to their frame times (:func:`compensate_points`)."""
    planes = frames.all_planes()
    pts, tms = compensate_points(planes.points, planes.times, frames.bounds, frames.frame_times, w0, w1, have)
    out = copy.copy(frames)
    out._points, out._times = pts, tms  # (BodyFrames.with_planes edits its copies the same way)
    return out


@njit(cache=True)
def _start_twists(R, t, ok, jumps, times, w, have):
    """:func:`start_twists` compiled: ``R`` (F, 3, 3), ``t`` (F, 3) of the starts (unused where not ``ok``)."""
    n = ok.shape[0]
    fd = np.empty((n, 6))
    good = np.zeros(n, np.bool_)
    xi = np.empty(6)
    for k in range(n - 1):
        if ok[k] and ok[k + 1] and not jumps[k + 1]:
            se3_log_between(R[k], t[k], R[k + 1], t[k + 1], xi)  # Log(T_k⁻¹ T_{k+1})
            dt = times[k + 1] - times[k]
            fin = True
            for a in range(6):
                fd[k, a] = xi[a] / dt  # finite-difference twist
                if not math.isfinite(fd[k, a]):
                    fin = False
            good[k] = fin
    for k in range(n):
        m = 0
        for a in range(6):
            w[k, a] = 0.0
        if k > 0 and good[k - 1]:
            m += 1
            for a in range(6):
                w[k, a] += fd[k - 1, a]
        if good[k]:
            m += 1
            for a in range(6):
                w[k, a] += fd[k, a]
        have[k] = m > 0
        if m == 2:
            for a in range(6):
                w[k, a] *= 0.5  # mean of the two one-sided differences


def start_twists(init: InitPass, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 6) twists of the per-frame starts (mean of the one-sided finite differences ``Log(T_k⁻¹T_{k+1})/Δt``
    between fixed, unjumped neighbours, as :mod:`graphmocap.engine.batch.strobe_start`; compiled) and (F,) bool
    where there is one."""
    n = len(init.inits)
    R, t = np.zeros((n, 3, 3)), np.zeros((n, 3))
    ok = np.asarray(init.ok, np.bool_).copy()
    for k, pose in enumerate(init.inits):
        if ok[k]:
            if pose is None:
                ok[k] = False
                continue
            M = pose.matrix()
            R[k], t[k] = M[:3, :3], M[:3, 3]
    w, have = np.zeros((n, 6)), np.zeros(n, np.bool_)
    _start_twists(
        R, t, ok, np.ascontiguousarray(init.jumps, np.bool_), np.ascontiguousarray(times, float), w, have
    )  # fmt: skip
    return w, have


def solution_twists(values: gtsam.Values, first: int, last: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, 6) ``w0`` = ``V(k)``, (F, 6) ``w1`` = ``V(k + 1)`` (``V(k)`` at ``last``) of a solution, and (F,) have."""
    w0 = np.zeros((n, 6))
    have = np.zeros(n, bool)
    for k in range(first, last + 1):
        w0[k] = values.atVector(V(k))
        have[k] = True
    w1 = w0.copy()
    w1[first:last] = w0[first + 1 : last + 1]
    return w0, w1, have


def _reacquired(ok: np.ndarray) -> np.ndarray:
    """(F,) the frames the batch graph treats as re-acquired (fixed, with a frame not fixed among the
    ``REACQUIRE_FRAMES`` before it: :func:`graphmocap.engine.batch.build_batch_problem`): they keep the exact path."""
    from graphmocap.engine.graph import REACQUIRE_FRAMES

    n = ok.shape[0]
    fixed_before = np.ones(n, bool)
    for lag in range(1, REACQUIRE_FRAMES + 1):
        fixed_before[lag:] &= ok[: n - lag]
    out = ok & ~fixed_before
    out[:1] = False
    return out


def timed_start(frames: BodyFrames, init: InitPass, cfg: SmootherConfig) -> tuple[BodyFrames, InitPass]:
    """The batch's start with the timed planes composed: ``(frames', init')``, the timed planes of ``frames``
    moved along the twists of ``init``'s starts (:func:`start_twists`) and every timed frame's compressed
    factor replaced by the Gaussian of its timed planes on ``X(k), V(k)`` there (:func:`timed_factor`; a
    timed frame the compiled start left to the general path is compressed from its start if it qualifies).
    A timed frame that does not qualify keeps its planes' own times (the exact path's factors).
    ``(frames, init)`` unchanged when no frame has a timed plane or compression is off."""
    from graphmocap.engine.frames import strobed_frames

    timed = strobed_frames(frames)
    if not timed.any() or init.compressed is None:
        return frames, init
    w, twisted = start_twists(init, frames.frame_times)
    have = twisted & timed & init.ok & ~_reacquired(init.ok) & sane_twists(w)
    n = frames.n_frames
    # the twist at k + 1 (the start's own where it has one): the Gaussians on X(k), V(k), V(k + 1), the model the
    # re-form at the solution has too (:func:`reform`), so that a solution it barely moves needs no second solve
    w1 = w.copy()
    w1[:-1] = np.where((twisted[1:] & sane_twists(w[1:]))[:, None], w[1:], w[:-1])
    use_next = np.zeros(n, np.bool_)
    use_next[:-1] = True
    fc = compensated_frames(frames, w, w1, have)
    had = have.copy()
    fs = frame_start_for(cfg)
    compressed = list(init.compressed)
    inits = list(init.inits)
    for k in np.flatnonzero(have):
        k = int(k)
        comp = compressed[k]
        if comp is None:
            comp = compress_from(X(k), fs, fc[k], inits[k], cfg)
            if comp is None:
                have[k] = False  # (keeps its timed planes: the exact path's factors)
                continue
            inits[k] = comp.pose
            compressed[k] = comp
    if START_GAUSSIANS:
        ks = np.flatnonzero(have)
        poses = [compressed[int(k)].pose for k in ks]
        lin = gtsam.Values()
        for k, pose in zip(ks, poses, strict=True):
            lin.insert(X(int(k)), pose)
            lin.insert(V(int(k)), w[k])
        for k in ks[use_next[ks]]:
            if not lin.exists(V(int(k) + 1)):  # (else it holds w[k + 1] = w1[k] already)
                lin.insert(V(int(k) + 1), w1[k])
        try:
            factors = timed_factors(frames, ks, poses, w[ks], w1[ks], use_next[ks], lin, cfg)
        except (ZeroDivisionError, ValueError):  # (hostile numbers the compiled system cannot take: exact path)
            have[ks] = False
            factors = []
        for k, f in zip(ks, factors, strict=True):
            compressed[int(k)] = replace(compressed[int(k)], factor=f)
    for k in np.flatnonzero(timed & ~have):
        compressed[int(k)] = None  # (the compiled start's prior on composed planes: not for an exact-path frame)
    if not np.array_equal(have, had):
        fc = compensated_frames(frames, w, w1, have)  # (frames that fell back keep their planes' own times)
    return fc, replace(init, inits=inits, compressed=compressed)


def reform(
    frames: BodyFrames, init: InitPass, values: gtsam.Values, first: int, last: int, cfg: SmootherConfig
) -> tuple[BodyFrames, InitPass]:
    """Re-form the timed frames' Gaussians at a solution ``values``: the timed planes of ``frames`` moved along
    the solution's twists, and each timed frame's factor formed at its solved state, on ``X(k), V(k),
    V(k + 1)`` (the twist's change over the frame as the graph has it; ``X(k), V(k)`` at ``last``). A timed
    frame on the exact path stays on it."""
    from graphmocap.engine.frames import strobed_frames

    n = frames.n_frames
    w0, w1, have = solution_twists(values, first, last, n)
    have &= strobed_frames(frames) & init.ok
    inits = list(init.inits)
    compressed = list(init.compressed) if init.compressed is not None else [None] * n
    insane = have & ~(sane_twists(w0) & sane_twists(w1))
    for k in np.flatnonzero(insane):
        compressed[int(k)] = None  # (a twist the composition cannot take: the frame goes to the exact path)
    have &= ~insane
    for k in np.flatnonzero(have):
        if compressed[int(k)] is None:
            have[k] = False  # (a frame on the exact path stays there: its start did not qualify)
    ks = np.flatnonzero(have)
    poses = [values.atPose3(X(int(k))) for k in ks]
    # on X(k), V(k), V(k + 1) but at the last frame; linearised at the solution itself
    try:
        factors = timed_factors(frames, ks, poses, w0[ks], w1[ks], ks < last, values, cfg)
    except (ZeroDivisionError, ValueError):  # (hostile numbers the compiled system cannot take: exact path)
        for k in ks:
            compressed[int(k)] = None
        have[ks] = False
        factors = []
    for k, pose, f in zip(ks, poses, factors, strict=True):
        compressed[int(k)] = replace(compressed[int(k)], factor=f, pose=pose)
        inits[int(k)] = pose
    return compensated_frames(frames, w0, w1, have), replace(init, inits=inits, compressed=compressed)


def timed_factor(
    k: int,
    fp: FramePlanes,
    pose: gtsam.Pose3,
    w0: np.ndarray,
    cfg: SmootherConfig,
    w1: np.ndarray | None = None,
    dt_frame: float = 1.0,
    irls: bool = False,
    information: np.ndarray | None = None,
) -> gtsam.LinearContainerFactor:
    """Frame ``k``'s planes ``fp`` (with their own times) as ONE Gaussian factor on ``X(k), V(k)`` (and
    ``V(k + 1)`` with ``w1``), formed at the linearisation point ``X(k) = pose``, ``V(k) = w0`` (``V(k + 1) = w1``).

    The second-order model of the robust cost (:func:`_timed_system`) as a ``gtsam.HessianFactor``
    (``½ δᵀHδ + ∇ᵀδ + Σρ``) inside ``gtsam.LinearContainerFactor``, which shifts it to first order when the
    states move from that point (GTSAM's own code: nothing calls back into Python). ``pose`` should be the
    frame's robust optimum on its composed planes, where ``H``'s pose block is the compressed prior's ``H``.

    Parameters
    ----------
    k : frame index
    fp : the frame's planes, times ``t_k ≤ τ < t_{k+1}``
    pose : body → world at ``t_k``
    w0, w1 : (6,) body twists ``[ω, v]`` (rad/s, m/s) at frames ``k`` and ``k + 1``
    cfg : the smoother's kernel
    dt_frame : ``t_{k+1} − t_k`` (s), with ``w1``
    irls : the information from the IRLS weights ``w = ρ'/u`` (Gauss–Newton on the reweighted planes, what
        GTSAM's robust linearisation and the exact path use: the batch, whose states start away from the
        optimum) instead of the curvature ``ρ″`` clipped at 0 (the second-order model at the frame's robust
        optimum, as :mod:`factors.compressed`). Both smoothers pass True for timed frames (the fixed-lag smoother
        too, which forms it at the optimum: with ``ρ″`` its planes weighed less than in the exact path's
        linearisation, and its translation RMSE sat 1.0–1.1 % below the exact path's, docs/timed-planes.md). With
        ``ρ″`` the batch's Cauchy stage moved AWAY from a 0.05 mm start (0.06, then 0.17 mm on 120 frames of
        ``strobed_24``): at a state off the optimum the clipped curvature under-weights the planes the
        gradient pulls with, and LM trusts the Gaussian's model.
    information : (12, 12) or (18, 18) array, optional: filled with the factor's information ``H`` (its Hessian,
        the same at every state: the linear factor's)
    """
    use_next = w1 is not None
    M = pose.matrix()
    H = np.empty((18, 18))
    g = np.empty(18)
    w0 = np.ascontiguousarray(w0, float)
    w1c = np.ascontiguousarray(w1 if use_next else w0, float)
    rho = _timed_system(
        fp.normals, fp.offsets, fp.points, fp.sigmas, fp.times - fp.time, np.ascontiguousarray(M[:3, :3]),
        np.ascontiguousarray(M[:3, 3]), w0, w1c, float(dt_frame), use_next, KERNEL_IDS[cfg.kernel],
        float(cfg.kernel_param), bool(irls), H, g,
    )  # fmt: skip
    if information is not None:
        m = information.shape[0]
        information[:, :] = H[:m, :m]
    lin = gtsam.Values()
    lin.insert(X(k), pose)
    lin.insert(V(k), w0)
    if use_next:
        lin.insert(V(k + 1), w1c)
    return _gaussian(k, H, g, rho, use_next, lin)


def _gaussian(k: int, H: np.ndarray, g: np.ndarray, rho: float, use_next: bool, lin: gtsam.Values):
    """``LinearContainerFactor(HessianFactor)`` of ``½ δᵀHδ + gᵀδ + ρ`` on ``X(k), V(k)[, V(k + 1)]`` at ``lin``
    (which may hold other keys too: the factor keeps its own)."""
    # HessianFactor error: ½ δᵀGδ − δᵀg_hf + ½f, so g_hf = −∇ and f = 2Σρ
    if use_next:
        hf = gtsam.HessianFactor(
            X(k), V(k), V(k + 1), H[:6, :6], H[:6, 6:12], H[:6, 12:], -g[:6], H[6:12, 6:12], H[6:12, 12:],
            -g[6:12], H[12:, 12:], -g[12:], 2.0 * rho,
        )  # fmt: skip
    else:
        hf = gtsam.HessianFactor(X(k), V(k), H[:6, :6], H[:6, 6:12], -g[:6], H[6:12, 6:12], -g[6:12], 2.0 * rho)
    return gtsam.LinearContainerFactor(hf, lin)


def timed_factors(
    frames: BodyFrames,
    ks: np.ndarray,
    poses: list,
    w0: np.ndarray,
    w1: np.ndarray,
    use_next: np.ndarray,
    lin: gtsam.Values,
    cfg: SmootherConfig,
    irls: bool = True,
) -> list:
    """:func:`timed_factor` of frames ``ks`` (m,) of ``frames`` in one compiled call: frame ``ks[j]`` at
    ``poses[j]`` (gtsam.Pose3), twists ``w0[j]`` (and ``w1[j]`` where ``use_next[j]``), linearised at ``lin``
    (holding ``X(k), V(k)[, V(k + 1)]`` at those values; the batch passes its solution or its start)."""
    m = len(ks)
    ks = np.ascontiguousarray(ks, np.int64)
    R, t = np.empty((m, 3, 3)), np.empty((m, 3))
    for j, pose in enumerate(poses):
        M = pose.matrix()
        R[j], t[j] = M[:3, :3], M[:3, 3]
    times = frames.frame_times
    nxt = np.ascontiguousarray(use_next, np.bool_)
    dt = np.ones(m)
    dt[nxt] = times[ks[nxt] + 1] - times[ks[nxt]]
    H, g, rho = np.empty((m, 18, 18)), np.empty((m, 18)), np.empty(m)
    pl = frames.all_planes()
    c = np.ascontiguousarray
    _timed_systems(
        c(pl.normals, float), c(pl.offsets, float), c(pl.points, float), c(pl.sigmas, float), c(pl.times, float),
        c(frames.bounds, np.int64), c(times, float), ks, R, t, c(w0, float), c(w1, float), dt, nxt,
        KERNEL_IDS[cfg.kernel], float(cfg.kernel_param), bool(irls), H, g, rho,
    )  # fmt: skip
    return [_gaussian(int(k), H[j], g[j], float(rho[j]), bool(nxt[j]), lin) for j, k in enumerate(ks)]
