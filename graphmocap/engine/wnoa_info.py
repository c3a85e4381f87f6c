"""Information ``JᵀWJ`` of GTSAM's WNOA motion factor at a linearisation point, compiled.

The covariance mirror (:class:`~graphmocap.engine.fixed_lag.information.InformationChain`) re-linearises the motion factors
of every state ISAM2 re-linearises, several per frame (the newest velocities pass the threshold on most
frames). Through GTSAM that is ``factor.linearize(θ).information()`` plus the key bookkeeping, about 12 µs
a factor from Python; here it is one compiled call on the states' poses and velocities.

The factor (``gtsam/nonlinear/WnoaFactor.h``, keys ``x0, v0, x1, v1``, ``Δt = t1 − t0``)::

    ξ = Log(T0⁻¹ T1),  e = [ξ − Δt v0 ;  Jr⁻¹(ξ) v1 − v0]
    ∂e/∂x0 = [Jr⁻¹ Hb ; G Jr⁻¹ Hb],  Hb = −Ad((T0⁻¹T1)⁻¹)      ∂e/∂v0 = [−Δt I ; −I]
    ∂e/∂x1 = [Jr⁻¹ ; G Jr⁻¹]                                    ∂e/∂v1 = [0 ; Jr⁻¹]
    G = −ad(v1)/2 − (ad(ad(ξ) v1) + ad(ξ) ad(v1))/12            (GTSAM's approximation of ∂(Jr⁻¹ v1)/∂ξ)

with ``Jr⁻¹`` the inverse right Jacobian of SE(3) (``Pose3::LogmapDerivative``) and ``W`` the factor's noise
information (12, 12). Tangent order ``[ω, v]`` as everywhere in GTSAM. A test checks the result against
``linearize(θ).information()`` at generic and degenerate (at rest, fast spin) states.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["wnoa_information"]

#: Relative rotations beyond this angle (rad) are left to GTSAM (the log map's branch near π).
MAX_ANGLE = 3.0


@njit(cache=True)
def _hat(w, out, r0, c0):
    """``out[r0:r0+3, c0:c0+3] = ŵ`` (skew-symmetric, ``ŵ a = w × a``)."""
    out[r0, c0] = 0.0
    out[r0, c0 + 1] = -w[2]
    out[r0, c0 + 2] = w[1]
    out[r0 + 1, c0] = w[2]
    out[r0 + 1, c0 + 1] = 0.0
    out[r0 + 1, c0 + 2] = -w[0]
    out[r0 + 2, c0] = -w[1]
    out[r0 + 2, c0 + 1] = w[0]
    out[r0 + 2, c0 + 2] = 0.0


@njit(cache=True, fastmath=True)
def _mm(A, B, out):
    """``out = A B`` (small dense matrices)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _adjoint_map(xi, out):
    """``ad(ξ) = [[ŵ, 0], [v̂, ŵ]]`` (6, 6) of a twist ``ξ = [w, v]`` (``Pose3::adjointMap``)."""
    out[:, :] = 0.0
    _hat(xi[:3], out, 0, 0)
    _hat(xi[3:], out, 3, 0)
    _hat(xi[:3], out, 3, 3)


@njit(cache=True)
def _se3_log(R, t, xi):
    """``ξ = Log(R, t)`` (6,) ``[ω, u]``; returns the rotation angle θ (rad)."""
    vee0, vee1, vee2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s2 = np.sqrt(vee0 * vee0 + vee1 * vee1 + vee2 * vee2)  # = 2 sin θ
    theta = np.arctan2(s2, R[0, 0] + R[1, 1] + R[2, 2] - 1.0)  # atan2(2 sin θ, 2 cos θ): accurate at small θ
    k = 0.5 + theta * theta / 12.0 if theta < 1e-6 else theta / s2  # ω = θ/(2 sin θ) · vee
    w = np.array([k * vee0, k * vee1, k * vee2])
    xi[:3] = w
    # u = t − ½ ŵ t + c ŵ² t,  c = (1 − (θ/2) cot(θ/2))/θ²  (Agrawal06iros eq. 14; GTSAM's Pose3::Logmap)
    c = (
        1.0 / 12.0 + theta * theta / 720.0
        if theta < 1e-4
        else (1.0 - 0.5 * theta / np.tan(0.5 * theta)) / (theta * theta)
    )
    wt = np.cross(w, t)
    wwt = np.cross(w, wt)
    xi[3:] = t - 0.5 * wt + c * wwt
    return theta


@njit(cache=True)
def _se3_log_derivative(xi, theta, J):
    """``J = Jr⁻¹(ξ)`` (6, 6): ``[[Jw⁻¹, 0], [−Jw⁻¹ Q Jw⁻¹, Jw⁻¹]]`` (``Pose3::LogmapDerivative``).

    ``Jw⁻¹ = I + ½ŵ + (1/θ² − (1 + cos θ)/(2θ sin θ)) ŵ²`` and ``Q`` of Barfoot & Furgale (2014) eq. 102 with
    the odd terms' sign inverted (right Jacobian), as ``Pose3::ComputeQforExpmapDerivative``.
    """
    W = np.zeros((3, 3))
    Vh = np.zeros((3, 3))
    _hat(xi[:3], W, 0, 0)
    _hat(xi[3:], Vh, 0, 0)
    WW = np.empty((3, 3))
    WV = np.empty((3, 3))
    VW = np.empty((3, 3))
    WVW = np.empty((3, 3))
    _mm(W, W, WW)
    _mm(W, Vh, WV)
    _mm(Vh, W, VW)
    _mm(WV, W, WVW)
    if theta < 1e-4:  # series of the coefficient (the closed form cancels badly here)
        cw = 1.0 / 12.0 + theta * theta / 720.0
    else:
        cw = 1.0 / (theta * theta) - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    if theta > 1e-5:  # (GTSAM's nearZeroThreshold)
        s, c = np.sin(theta), np.cos(theta)
        p2 = theta * theta
        p3, p4, p5 = p2 * theta, p2 * p2, p2 * p2 * theta
        a = (theta - s) / p3
        b = (1.0 - p2 / 2.0 - c) / p4
        d = 0.5 * (b - 3.0 * (theta - s - p3 / 6.0) / p5)
    else:
        a, b, d = 1.0 / 6.0, -1.0 / 24.0, -1.0 / 120.0
    Jw = np.empty((3, 3))
    Q = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Jw[i, j] = (1.0 if i == j else 0.0) + 0.5 * W[i, j] + cw * WW[i, j]
            wwv = vww = wvww = wwvw = 0.0
            for m in range(3):
                wwv += WW[i, m] * Vh[m, j]
                vww += Vh[i, m] * WW[m, j]
                wvww += WVW[i, m] * W[m, j]
                wwvw += W[i, m] * WVW[m, j]
            Q[i, j] = (
                -0.5 * Vh[i, j]
                + a * (WV[i, j] + VW[i, j] - WVW[i, j])
                + b * (wwv + vww - 3.0 * WVW[i, j])
                - d * (wvww + wwvw)
            )
    JQ = np.empty((3, 3))
    JQJ = np.empty((3, 3))
    _mm(Jw, Q, JQ)
    _mm(JQ, Jw, JQJ)
    for i in range(3):
        for j in range(3):
            J[i, j] = Jw[i, j]
            J[i, 3 + j] = 0.0
            J[3 + i, 3 + j] = Jw[i, j]
            J[3 + i, j] = -JQJ[i, j]


@njit(cache=True, fastmath=True)
def wnoa_information(T0, v0, T1, v1, dt, W, out):
    """``out += JᵀWJ`` (24, 24) of the WNOA factor between states ``(T0, v0)`` and ``(T1, v1)``.

    Parameters
    ----------
    T0, T1 : (4, 4) poses (body → world) at the linearisation point
    v0, v1 : (6,) body twists ``[ω, v]`` (rad/s, m/s) at the linearisation point
    dt : float, ``t1 − t0`` (s)
    W : (12, 12) information of the factor's noise model
    out : (24, 24) added to, blocks in key order ``x0, v0, x1, v1``

    Returns False (``out`` untouched) when the relative rotation is beyond :data:`MAX_ANGLE`.
    """
    R = np.empty((3, 3))  # T0⁻¹T1 = (R0ᵀR1, R0ᵀ(t1 − t0))
    t = np.empty(3)
    for i in range(3):
        acc = 0.0
        for m in range(3):
            acc += T0[m, i] * (T1[m, 3] - T0[m, 3])
        t[i] = acc
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += T0[m, i] * T1[m, j]
            R[i, j] = acc
    xi = np.empty(6)
    theta = _se3_log(R, t, xi)
    if theta > MAX_ANGLE:
        return False
    Jinv = np.empty((6, 6))
    _se3_log_derivative(xi, theta, Jinv)
    # Hb = −Ad((T0⁻¹T1)⁻¹),  (R, t)⁻¹ = (Rᵀ, −Rᵀt),  Ad(R', t') = [[R', 0], [t̂'R', R']]
    ti = np.empty(3)
    for i in range(3):
        ti[i] = -(R[0, i] * t[0] + R[1, i] * t[1] + R[2, i] * t[2])
    th = np.zeros((3, 3))
    _hat(ti, th, 0, 0)
    Ad = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            Ad[i, j] = R[j, i]
            Ad[3 + i, 3 + j] = R[j, i]
            Ad[3 + i, j] = th[i, 0] * R[j, 0] + th[i, 1] * R[j, 1] + th[i, 2] * R[j, 2]  # (t̂' Rᵀ)_ij
    dx0 = np.empty((6, 6))
    _mm(Jinv, Ad, dx0)
    dx0 *= -1.0  # ∂ξ/∂x0 = Jr⁻¹ Hb
    # G = −ad(v1)/2 − (ad(ad(ξ) v1) + ad(ξ) ad(v1))/12
    ad_v = np.empty((6, 6))
    ad_x = np.empty((6, 6))
    _adjoint_map(v1, ad_v)
    _adjoint_map(xi, ad_x)
    axv = np.zeros(6)
    for i in range(6):
        for m in range(6):
            axv[i] += ad_x[i, m] * v1[m]
    ad_xv = np.empty((6, 6))
    _adjoint_map(axv, ad_xv)
    G = np.empty((6, 6))
    _mm(ad_x, ad_v, G)
    for i in range(6):
        for j in range(6):
            G[i, j] = -0.5 * ad_v[i, j] - (ad_xv[i, j] + G[i, j]) / 12.0
    J = np.zeros((12, 24))
    Gd = np.empty((6, 6))
    GJ = np.empty((6, 6))
    _mm(G, dx0, Gd)
    _mm(G, Jinv, GJ)
    for i in range(6):
        for j in range(6):
            J[i, j] = dx0[i, j]
            J[6 + i, j] = Gd[i, j]
            J[i, 12 + j] = Jinv[i, j]
            J[6 + i, 12 + j] = GJ[i, j]
            J[6 + i, 18 + j] = Jinv[i, j]
        J[i, 6 + i] = -dt
        J[6 + i, 6 + i] = -1.0
    WJ = np.empty((12, 24))
    _mm(W, J, WJ)
    for a in range(24):  # out += Jᵀ (W J), symmetric
        for b in range(a + 1):
            acc = 0.0
            for m in range(12):
                acc += J[m, a] * WJ[m, b]
            out[a, b] += acc
            if b != a:
                out[b, a] += acc
    return True
