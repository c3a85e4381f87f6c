"""The compiled per-frame start of a whole take: ONE numba call for a run of ordinary frames.

The smoothers' initialisation (:func:`graphmocap.engine.init.init_pass`) is a sequential recursion: the
start of frame ``k`` is Newton from the constant-velocity prediction ``T_{k−1}·Exp(Δt·ξ)``, and ``ξ`` is
the finite-difference twist ``Log(T_{k−2}⁻¹T_{k−1})/Δt`` of the previous two fixes. :func:`start_run`
runs that recursion in compiled code for consecutive ordinary frames — each one exactly
:func:`graphmocap.perframe.robust.frame_start`, the per-frame compiled start — and stops at the first
frame that needs the general Python path (thin, strobed, or a frame the compiled start bails on), so that
the caller decides that frame as before and then resumes the run. The prediction and the twist are the
SE(3) exponential and logarithm (:func:`se3_compose_exp`, :func:`se3_log_between`), equal to GTSAM's
``Pose3.compose(Pose3.Expmap(·))`` and ``Pose3.Logmap(between)`` to rounding (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from graphmocap.perframe import kernels as K
from graphmocap.perframe.robust import F_COND, F_ROBUST_INLIERS, F_ROT, F_TRANS, OK, FrameStart, frame_start

__all__ = ["se3_compose_exp", "se3_log_between", "start_run", "RunState", "S_TIME", "S_OK", "S_COUNT"]

#: float slots of the run's state vector (besides the pose and the twist)
S_TIME, S_OK, S_COUNT = range(3)
#: Timed planes: the twist they are moved along is the finite-difference twist smoothed as
#: ``c ← β c + (1 − β) ξ``. Unsmoothed, the recursion is unstable: an error in the twist moves the composed
#: frame's pose by ~−0.7 Δt times it, which the next finite difference turns into a larger, opposite twist
#: error (measured on ``strobed_24``: rotation errors growing 1.3× per frame, alternating in sign).
TIMED_TWIST_SMOOTHING = 0.75


@njit(cache=True)
def _skew_apply(w, x, out):
    """out = w × x."""
    out[0] = w[1] * x[2] - w[2] * x[1]
    out[1] = w[2] * x[0] - w[0] * x[2]
    out[2] = w[0] * x[1] - w[1] * x[0]


@njit(cache=True)
def se3_compose_exp(R0, t0, xi, R_out, t_out):
    """``T_out = T_0·Exp(ξ)``, ``ξ = [ω, v]`` (GTSAM's Pose3 exponential, right perturbation).

    ``Exp(ξ) = (exp([ω]×), J_l(ω) v)`` with the left Jacobian
    ``J_l(ω) = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×²``, ``θ = |ω|``.
    """
    w = xi[:3]
    v = xi[3:]
    dR = np.empty((3, 3))
    K.so3_exp(w, dR)
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if th2 < 1e-10:
        b = 0.5 - th2 / 24.0  # (1 − cos θ)/θ², Taylor
        c = 1.0 / 6.0 - th2 / 120.0  # (θ − sin θ)/θ³
    else:
        th = math.sqrt(th2)
        b = (1.0 - math.cos(th)) / th2
        c = (th - math.sin(th)) / (th2 * th)
    wv = np.empty(3)
    wwv = np.empty(3)
    _skew_apply(w, v, wv)
    _skew_apply(w, wv, wwv)
    te = np.empty(3)
    for i in range(3):
        te[i] = v[i] + b * wv[i] + c * wwv[i]  # t = J_l(ω) v
    for i in range(3):
        t_out[i] = t0[i] + R0[i, 0] * te[0] + R0[i, 1] * te[1] + R0[i, 2] * te[2]  # t = t₀ + R₀ t_e
        for j in range(3):
            R_out[i, j] = R0[i, 0] * dR[0, j] + R0[i, 1] * dR[1, j] + R0[i, 2] * dR[2, j]  # R = R₀ dR


@njit(cache=True)
def se3_log_between(R0, t0, R1, t1, xi):
    """``ξ = Log(T_0⁻¹T_1)`` (GTSAM's ``Pose3.Logmap(T0.between(T1))``), ``[ω, v]`` order.

    ``ω = log(R_0ᵀR_1)``, ``v = J_l(ω)⁻¹ R_0ᵀ(t_1 − t_0)`` with
    ``J_l⁻¹ = I − ½[ω]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [ω]×²``.
    """
    Rr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rr[i, j] = R0[0, i] * R1[0, j] + R0[1, i] * R1[1, j] + R0[2, i] * R1[2, j]  # R_0ᵀR_1
    tr = np.empty(3)
    for i in range(3):
        tr[i] = R0[0, i] * (t1[0] - t0[0]) + R0[1, i] * (t1[1] - t0[1]) + R0[2, i] * (t1[2] - t0[2])
    w = np.empty(3)
    K.so3_log(Rr, w)
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if th2 < 1e-10:
        c = 1.0 / 12.0 + th2 / 720.0  # Taylor of 1/θ² − (1 + cos θ)/(2θ sin θ)
    else:
        th = math.sqrt(th2)
        c = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    wt = np.empty(3)
    wwt = np.empty(3)
    _skew_apply(w, tr, wt)
    _skew_apply(w, wt, wwt)
    for i in range(3):
        xi[i] = w[i]
        xi[3 + i] = tr[i] - 0.5 * wt[i] + c * wwt[i]


@njit(cache=True)
def start_run(
    nrm, off, X, sig, bounds, times, eligible, k_begin, R_prev, t_prev, twist, state, params, kid, k, reject_k,
    jump_m, jump_rad, min_inl_planes, min_inl_frac, max_cond,
    out_R, out_t, out_H, out_iter, out_jump, out_comp, ptimes, timed, tol, Xc, out_tw,
):  # fmt: skip
    """Compiled starts of frames ``k_begin, k_begin + 1, …`` until one needs the general path.

    Parameters
    ----------
    nrm (P, 3), off (P,), X (P, 3), sig (P,) : every plane of the body, frame by frame (unit normals, m,
        body m, m); frame ``f`` holds rows ``bounds[f]:bounds[f + 1]``
    bounds (F + 1,) : row bounds; times (F,) : frame times (s)
    eligible (F,) bool : the frame may take the compiled start (enough planes, none strobed)
    R_prev (3, 3), t_prev (3,), twist (6,), state (3,) : the recursion's state — the last pose, the
        twist of the prediction, ``state[S_TIME]`` the last pose's time, ``state[S_OK]`` 1 if the previous
        frame was fixed by its own planes; updated in place
    params, kid, k, reject_k : the per-frame start's parameters (:class:`~graphmocap.perframe.robust.FrameStart`)
    jump_m, jump_rad : the jump test's distances from the prediction (m, rad)
    min_inl_planes, min_inl_frac, max_cond : the compression test (planes within 5 σ of the robust optimum,
        their fraction, largest ``cond(H)``)

    Outputs per frame: ``out_R``/``out_t`` the start (the robust optimum when compressed, else the
    least-squares solution), ``out_H`` the robust information, ``out_iter`` Newton iterations,
    ``out_jump`` the body jumped, ``out_comp`` the frame qualifies for its compressed factor.

    ``timed`` (with ``ptimes`` (P,) the planes' own times, s): a plane measured ``δ = τ − t > tol`` after its
    frame time is moved to the frame time along the smoothed twist first (:data:`TIMED_TWIST_SMOOTHING`),
    ``X' = Exp(δ c)·X`` into ``Xc`` (P, 3), and ``out_tw`` (F, 6) keeps ``c`` (``graphmocap.engine.timed``).

    Returns
    -------
    The first frame not handled (``F`` when the run reached the end); frames before it are fixed.
    """
    F = times.shape[0]
    R_pred = np.empty((3, 3))
    t_pred = np.empty(3)
    xi = np.empty(6)
    R_ls = np.empty((3, 3))
    t_ls = np.empty(3)
    f = np.zeros(6)
    eye = np.eye(3)
    zero = np.zeros(3)
    Rd = np.empty((3, 3))
    td = np.empty(3)
    ctw = twist.copy()  # (timed: the twist the timed planes are moved along)
    beta = TIMED_TWIST_SMOOTHING
    for kf in range(k_begin, F):
        if not eligible[kf]:
            return kf
        dt = times[kf] - state[S_TIME]
        for p in range(6):
            xi[p] = twist[p] * dt
        se3_compose_exp(R_prev, t_prev, xi, R_pred, t_pred)  # prediction T·Exp(Δt ξ)
        a, b = bounds[kf], bounds[kf + 1]
        Xf = X[a:b]
        if timed:
            for p in range(6):
                out_tw[kf, p] = ctw[p]
            for i in range(a, b):
                d = ptimes[i] - times[kf]
                if d > tol:
                    for p in range(6):
                        xi[p] = ctw[p] * d
                    se3_compose_exp(eye, zero, xi, Rd, td)  # Exp(δ ξ)
                    for c in range(3):  # X' = Exp(δ ξ)·X
                        Xc[i, c] = Rd[c, 0] * X[i, 0] + Rd[c, 1] * X[i, 1] + Rd[c, 2] * X[i, 2] + td[c]
                else:
                    for c in range(3):
                        Xc[i, c] = X[i, c]
            Xf = Xc[a:b]
        code, iters = frame_start(
            nrm[a:b], off[a:b], Xf, sig[a:b], R_pred, t_pred, params, kid, k, reject_k,
            R_ls, t_ls, out_R[kf], out_t[kf], out_H[kf], f,
        )  # fmt: skip
        if code != OK:
            return kf
        n_in = f[F_ROBUST_INLIERS]
        comp = n_in >= min_inl_planes and n_in >= min_inl_frac * (b - a) and f[F_COND] < max_cond
        if not comp:
            out_R[kf, :, :] = R_ls
            out_t[kf, :] = t_ls
        jump = state[S_OK] > 0.5 and (f[F_TRANS] > jump_m or f[F_ROT] > jump_rad)
        if kf > 0 and state[S_OK] > 0.5 and not jump:
            # finite-difference body twist between consecutive well-determined frames
            se3_log_between(R_prev, t_prev, out_R[kf], out_t[kf], xi)
            for p in range(6):
                twist[p] = xi[p] / (times[kf] - state[S_TIME])
        elif jump:
            twist[:] = 0.0
        if timed:
            for p in range(6):
                ctw[p] = twist[p] if jump else beta * ctw[p] + (1.0 - beta) * twist[p]  # c ← β c + (1 − β) ξ
        R_prev[:, :] = out_R[kf]
        t_prev[:] = out_t[kf]
        state[S_TIME] = times[kf]
        state[S_OK] = 1.0
        state[S_COUNT] += 1.0
        out_iter[kf] = iters
        out_jump[kf] = jump
        out_comp[kf] = comp
    return F


class RunState:
    """Buffers of :func:`start_run` for one body's take (stacked planes in, per-frame results out).

    Parameters
    ----------
    normals (P, 3), offsets (P,), points (P, 3), sigmas (P,) : the body's planes, frame by frame
    bounds (F + 1,) : row bounds of each frame; times (F,) : frame times (s)
    eligible (F,) bool : frames that may take the compiled start
    fs : the per-frame start's parameters
    jump_m, jump_rad, min_inl_planes, min_inl_frac, max_cond : as :func:`start_run`
    """

    def __init__(self, normals, offsets, points, sigmas, bounds, times, eligible, fs: FrameStart,
                 jump_m, jump_rad, min_inl_planes, min_inl_frac, max_cond, plane_times=None,
                 tol: float = 1e-9) -> None:  # fmt: skip
        c = np.ascontiguousarray
        self.planes = (c(normals, float), c(offsets, float), c(points, float), c(sigmas, float))
        self.bounds = c(bounds, np.int64)
        self.times = c(times, float)
        self.eligible = c(eligible, np.bool_)
        self.fs = fs
        self.params = (float(jump_m), float(jump_rad), float(min_inl_planes), float(min_inl_frac), float(max_cond))
        F = self.times.shape[0]
        self.R = np.zeros((F, 3, 3))
        self.t = np.zeros((F, 3))
        self.H = np.zeros((F, 6, 6))
        self.iterations = np.zeros(F, np.int64)
        self.jump = np.zeros(F, np.bool_)
        self.compressed = np.zeros(F, np.bool_)
        self.R_prev = np.empty((3, 3))
        self.t_prev = np.empty(3)
        self.twist = np.zeros(6)
        self.state = np.zeros(3)
        # timed planes (``plane_times`` given): composed onto the frame time, points in ``Xc``, twists in ``tw``
        self.timed = plane_times is not None
        P = self.planes[1].shape[0]
        self.ptimes = c(plane_times, float) if self.timed else np.zeros(0)
        self.tol = float(tol)
        self.Xc = np.zeros((P, 3)) if self.timed else np.zeros((0, 3))
        self.tw = np.zeros((F, 6)) if self.timed else np.zeros((0, 6))

    def run(self, k_begin: int, R_prev, t_prev, twist, t_time: float, ok_prev: bool) -> int:
        """:func:`start_run` from frame ``k_begin`` with the recursion's state; returns the first frame not handled.

        After the call ``R_prev``, ``t_prev``, ``twist`` and ``state`` hold the state after the last handled frame.
        """
        self.R_prev[:, :] = R_prev
        self.t_prev[:] = t_prev
        self.twist[:] = twist
        self.state[S_TIME], self.state[S_OK], self.state[S_COUNT] = t_time, 1.0 if ok_prev else 0.0, 0.0
        fs = self.fs
        return int(
            start_run(
                *self.planes, self.bounds, self.times, self.eligible, int(k_begin), self.R_prev, self.t_prev,
                self.twist, self.state, fs.params, fs.kid, fs.k, fs.reject_k, *self.params,
                self.R, self.t, self.H, self.iterations, self.jump, self.compressed, self.ptimes, self.timed,
                self.tol, self.Xc, self.tw,
            )
        )  # fmt: skip
