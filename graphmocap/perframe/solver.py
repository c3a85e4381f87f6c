"""Per-frame least squares over planes — the document's method (vectorised numpy reference).

Problem (one frame, N planes ``n_i·p = d_i``, each through the body-frame marker point ``X_i``)::

    Σ_i w_i (n_i·(A X_i + b) − d_i)²  →  min over A ∈ SO(3), b ∈ R³            (w_i = 1: the document)

Rotation parameterisation (the document): a vector ``P`` along the rotation axis with ``|P| = sin φ``,
``c = sqrt(1 − |P|²) = cos φ`` and ``A(P) = c·I + [P]× + P Pᵀ/(1 + c)``.

The translation enters linearly and is eliminated in closed form, ``b = S⁻¹ Σ n_i (d_i − n_i·A X_i)`` with
``S = Σ n_i n_iᵀ``; what is left is the reduced cost ``f(P)`` and the three equations ``F(P) = ∇f(P) = 0``,
solved by Newton's method ``P ← P − J_F⁻¹ F`` with the exact (analytic) Jacobian ``J_F`` of ``F``.

Implementation notes
--------------------
* Because ``n_i·(A Y_i) = kron(n_i, Y_i)·vec(A)`` is linear in the nine entries ``α = vec(A)`` (row-major),
  the plane sums are collected once per frame into a 12×12 normal matrix over ``[α, b]``; eliminating ``b``
  (a Schur complement) gives ``f(P) = αᵀKα − 2gᵀα + c₀``. Every Newton iteration then costs O(1), not O(N).
* **The one deliberate deviation from the document**: ``A(P)`` only covers rotations up to 90°, so the frame
  is solved for the rotation *relative to the predicted orientation*: ``R_world = A(P) @ R_pred``, re-anchored
  every frame. Full turns therefore work.
* For numerical conditioning the body points are taken about their (weighted) centroid ``X̄`` and the plane
  offsets about the predicted centroid; this is a re-parameterisation of ``b`` only: the reduced cost, hence
  every Newton iterate, is unchanged.
* Safeguards: a step that would leave ``|P| ≤ p_max`` (0.9) or increase the cost is halved (backtracking);
  where the exact Jacobian of ``F`` is not positive definite (far from a minimum) the Gauss–Newton matrix
  ``2 JαᵀKJα`` is used for that step. Convergence: ``|ΔP| < tol``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmocap.core.geometry import skew, so3_log

try:  # the compiled twin of solve_frames (optional)
    from graphmocap.perframe import kernels as _kernels
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _kernels = None  # type: ignore[assignment]  # the module is absent: callers check for None

__all__ = [
    "FrameSolution",
    "BatchSolution",
    "rotation_from_p",
    "rotation_from_p_derivatives",
    "p_from_rotation",
    "reduced_problem",
    "reduced_cost",
    "reduced_gradient",
    "reduced_jacobian",
    "newton_reduced",
    "solve_frame",
    "solve_frames",
    "sym3_eigvalsh",
    "cube_rotations",
    "P_MAX",
    "MAX_COND",
]

#: Newton keeps ``|P| <= P_MAX`` (sin 64°): the parameterisation degenerates as ``|P| → 1``.
P_MAX = 0.9
#: A frame is well determined only if ``cond(S)`` and ``cond(JαᵀKJα)`` stay below this.
MAX_COND = 1e8
#: Relative slack of the "cost did not increase" test (the quadratic form loses ~1e-15 relative).
COST_RTOL = 1e-12
#: Maximum step halvings per Newton iteration.
MAX_HALVINGS = 30

_EYE = np.eye(3)
_GEN = skew(np.eye(3))  # _GEN[k] = [e_k]×


# ----------------------------------------------------------------------------------------------- rotation
def rotation_from_p(P: np.ndarray) -> np.ndarray:
    """The document's rotation ``A(P) = c·I + [P]× + P Pᵀ/(1 + c)``, ``c = sqrt(1 − |P|²)``.

    Parameters
    ----------
    P : (..., 3) array, ``|P| = sin φ <= 1``

    Returns
    -------
    (..., 3, 3) rotation matrices (rotation by ``φ = asin|P|`` about ``P/|P|``)
    """
    P = np.asarray(P, float)
    c = np.sqrt(np.clip(1.0 - np.sum(P * P, axis=-1), 0.0, None))[..., None, None]
    PP = P[..., :, None] * P[..., None, :]
    return c * _EYE + skew(P) + PP / (1.0 + c)  # A = cI + [P]× + PPᵀ/(1+c)


def rotation_from_p_derivatives(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A(P)`` with its first and second derivatives (analytic).

    With ``c = sqrt(1 − PᵀP)`` and ``h = 1/(1 + c)``::

        ∂c/∂P_k = −P_k/c                    ∂²c/∂P_k∂P_l = −δ_kl/c − P_k P_l/c³
        ∂h/∂P_k = P_k u,  u = 1/(c(1+c)²)   ∂²h/∂P_k∂P_l = δ_kl u + P_k P_l (1+3c)/(c³(1+c)³)
        ∂A/∂P_k = c_k I + [e_k]× + h (e_k Pᵀ + P e_kᵀ) + h_k P Pᵀ
        ∂²A/∂P_k∂P_l = c_kl I + h (e_k e_lᵀ + e_l e_kᵀ) + h_l (e_k Pᵀ + P e_kᵀ) + h_k (e_l Pᵀ + P e_lᵀ) + h_kl P Pᵀ

    Parameters
    ----------
    P : (..., 3) array with ``|P| < 1``

    Returns
    -------
    A : (..., 3, 3)
    dA : (..., 3, 3, 3), ``dA[..., k, :, :] = ∂A/∂P_k``
    d2A : (..., 3, 3, 3, 3), ``d2A[..., k, l, :, :] = ∂²A/∂P_k∂P_l``
    """
    P = np.asarray(P, float)
    c = np.sqrt(1.0 - np.sum(P * P, axis=-1))
    h = 1.0 / (1.0 + c)
    u = h * h / c  # u = 1/(c(1+c)²)
    ck = -P / c[..., None]
    hk = P * u[..., None]
    PkPl = P[..., :, None] * P[..., None, :]
    ckl = -_EYE / c[..., None, None] - PkPl / (c**3)[..., None, None]
    hkl = _EYE * u[..., None, None] + PkPl * ((1.0 + 3.0 * c) * h**3 / c**3)[..., None, None]
    # sym[k] = e_k Pᵀ + P e_kᵀ, i.e. sym[k, i, j] = δ_ki P_j + P_i δ_kj
    sym = _EYE[:, :, None] * P[..., None, None, :] + P[..., None, :, None] * _EYE[:, None, :]
    A = c[..., None, None] * _EYE + skew(P) + h[..., None, None] * PkPl
    PPt = PkPl[..., None, :, :]
    dA = ck[..., None, None] * _EYE + _GEN + h[..., None, None, None] * sym + hk[..., None, None] * PPt
    ee = _EYE[:, None, :, None] * _EYE[None, :, None, :]  # ee[k, l, i, j] = δ_ki δ_lj
    d2A = (
        ckl[..., None, None] * _EYE
        + h[..., None, None, None, None] * (ee + np.swapaxes(ee, 0, 1))
        + hk[..., None, :, None, None] * sym[..., :, None, :, :]  # h_l sym[k]
        + hk[..., :, None, None, None] * sym[..., None, :, :, :]  # h_k sym[l]
        + hkl[..., None, None] * PkPl[..., None, None, :, :]
    )
    return A, dA, d2A


def p_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_from_p` for rotations of at most 90°: ``P = sin φ · k``."""
    w = so3_log(R)
    phi = np.linalg.norm(w, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(phi < 1e-12, 1.0 - phi**2 / 6.0, np.sin(phi) / np.where(phi < 1e-12, 1.0, phi))
    return w * scale


def cube_rotations() -> np.ndarray:
    """(24, 3, 3) the rotation group of the cube (signed permutation matrices with det +1)."""
    out = []
    for perm in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
        for signs in np.ndindex(2, 2, 2):
            M = np.zeros((3, 3))
            for i, j in enumerate(perm):
                M[i, j] = 1.0 if signs[i] == 0 else -1.0
            if np.linalg.det(M) > 0:
                out.append(M)
    return np.array(out)


# ----------------------------------------------------------------------------------------- 3x3 helpers
def sym3_eigvalsh(M: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues of symmetric (..., 3, 3) matrices (closed form, trigonometric)."""
    M = np.asarray(M, float)
    a, b, c = M[..., 0, 0], M[..., 1, 1], M[..., 2, 2]
    d, e, f = M[..., 0, 1], M[..., 1, 2], M[..., 0, 2]
    q = (a + b + c) / 3.0
    p1 = d * d + e * e + f * f
    p2 = (a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    ps = np.where(p > 0, p, 1.0)
    aq, bq, cq = (a - q) / ps, (b - q) / ps, (c - q) / ps
    dd, ee, ff = d / ps, e / ps, f / ps
    detB = aq * (bq * cq - ee * ee) - dd * (dd * cq - ee * ff) + ff * (dd * ee - bq * ff)
    r = np.clip(detB / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    l3 = q + 2.0 * p * np.cos(phi)  # largest
    l1 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)  # smallest
    l2 = 3.0 * q - l1 - l3
    return np.stack([l1, l2, l3], axis=-1)


def _cond3(M: np.ndarray) -> np.ndarray:
    """Condition number ``λmax/λmin`` of symmetric PSD (..., 3, 3) matrices (inf when singular)."""
    lam = sym3_eigvalsh(M)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(lam[..., 0] > 0, lam[..., 2] / np.where(lam[..., 0] > 0, lam[..., 0], 1.0), np.inf)


def _inv3(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse (adjugate / determinant) of (..., 3, 3) matrices and their determinants."""
    a = M
    cof = np.empty_like(a)
    cof[..., 0, 0] = a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1]
    cof[..., 0, 1] = a[..., 0, 2] * a[..., 2, 1] - a[..., 0, 1] * a[..., 2, 2]
    cof[..., 0, 2] = a[..., 0, 1] * a[..., 1, 2] - a[..., 0, 2] * a[..., 1, 1]
    cof[..., 1, 0] = a[..., 1, 2] * a[..., 2, 0] - a[..., 1, 0] * a[..., 2, 2]
    cof[..., 1, 1] = a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
    cof[..., 1, 2] = a[..., 0, 2] * a[..., 1, 0] - a[..., 0, 0] * a[..., 1, 2]
    cof[..., 2, 0] = a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]
    cof[..., 2, 1] = a[..., 0, 1] * a[..., 2, 0] - a[..., 0, 0] * a[..., 2, 1]
    cof[..., 2, 2] = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    det = a[..., 0, 0] * cof[..., 0, 0] + a[..., 0, 1] * cof[..., 1, 0] + a[..., 0, 2] * cof[..., 2, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = cof / det[..., None, None]
    return inv, det


# ------------------------------------------------------------------------------------ reduced problem
@dataclass
class ReducedProblem:
    """Per-frame reduced quadratic ``f(P) = αᵀKα − 2gᵀα + c`` (``α = vec(A(P))``, row-major).

    Attributes
    ----------
    K : (F, 9, 9), g : (F, 9), c : (F,)
    Kab : (F, 9, 3), gb : (F, 3), S_inv : (F, 3, 3): to recover ``b = S⁻¹(gb − Kabᵀα)``
    S : (F, 3, 3), ``Σ w n nᵀ``
    scale : (F,), ``Σ w d'²`` (magnitude of the sums, for the relative cost test)
    """

    K: np.ndarray
    g: np.ndarray
    c: np.ndarray
    Kab: np.ndarray
    gb: np.ndarray
    S: np.ndarray
    S_inv: np.ndarray
    scale: np.ndarray


def reduced_problem(normals: np.ndarray, offsets: np.ndarray, Y: np.ndarray, weights: np.ndarray) -> ReducedProblem:
    """Collect the plane sums of a batch of frames and eliminate the translation.

    Parameters
    ----------
    normals : (F, N, 3) unit normals (world)
    offsets : (F, N) plane offsets ``d'`` (m), already taken about the reference point
    Y : (F, N, 3) marker points in the reference orientation, ``Y_i = R_ref (X_i − X̄)`` (m)
    weights : (F, N) plane weights (0 for padding)
    """
    Fn, N = offsets.shape
    z = np.empty((Fn, N, 12))
    z[..., :9] = (normals[..., :, None] * Y[..., None, :]).reshape(Fn, N, 9)  # kron(n, Y): n·(A Y) = z·vec(A)
    z[..., 9:] = normals
    wz = z * weights[..., None]
    M = np.matmul(np.swapaxes(wz, 1, 2), z)  # Σ w z zᵀ
    m = np.einsum("fni,fn->fi", wz, offsets)  # Σ w z d'
    c0 = np.einsum("fn,fn->f", weights * offsets, offsets)  # Σ w d'²
    Kaa, Kab, S = M[:, :9, :9], M[:, :9, 9:], M[:, 9:, 9:]
    ga, gb = m[:, :9], m[:, 9:]
    S_inv, _ = _inv3(S)
    KS = np.matmul(Kab, S_inv)
    K = Kaa - np.matmul(KS, np.swapaxes(Kab, 1, 2))  # K = Kaa − Kab S⁻¹ Kba
    g = ga - np.einsum("fij,fj->fi", KS, gb)  # g = ga − Kab S⁻¹ gb
    c = c0 - np.einsum("fi,fij,fj->f", gb, S_inv, gb)  # c = c0 − gbᵀ S⁻¹ gb
    K = 0.5 * (K + np.swapaxes(K, 1, 2))
    return ReducedProblem(K, g, c, Kab, gb, S, S_inv, c0)


def reduced_cost(P: np.ndarray, K: np.ndarray, g: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``f(P) = αᵀKα − 2gᵀα + c`` for (F, 3) ``P`` → (F,)."""
    a = rotation_from_p(P).reshape(-1, 9)
    return np.einsum("fi,fij,fj->f", a, K, a) - 2.0 * np.einsum("fi,fi->f", g, a) + c


def reduced_gradient(P: np.ndarray, K: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``F(P) = ∇f = 2 Jαᵀ (Kα − g)`` for (F, 3) ``P`` → (F, 3)."""
    A, dA, _ = rotation_from_p_derivatives(P)
    a = A.reshape(-1, 9)
    J = dA.reshape(-1, 3, 9)  # J[f, k] = vec(∂A/∂P_k)
    e = np.einsum("fij,fj->fi", K, a) - g
    return 2.0 * np.einsum("fki,fi->fk", J, e)


def reduced_jacobian(P: np.ndarray, K: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact Jacobian of ``F`` and its Gauss–Newton part, (F, 3, 3) each.

    ``J_F = 2 (JαᵀKJα + Σ_q e_q ∂²α_q/∂P∂P)`` with ``e = Kα − g``; the Gauss–Newton part is ``2 JαᵀKJα``.
    """
    A, dA, d2A = rotation_from_p_derivatives(P)
    a = A.reshape(-1, 9)
    J = dA.reshape(-1, 3, 9)
    e = np.einsum("fij,fj->fi", K, a) - g
    H_gn = 2.0 * np.einsum("fki,fij,flj->fkl", J, K, J)
    H = H_gn + 2.0 * np.einsum("fq,fklq->fkl", e, d2A.reshape(-1, 3, 3, 9))
    return H, H_gn


def _pos_def3(H: np.ndarray) -> np.ndarray:
    """Sylvester's criterion for symmetric (..., 3, 3) matrices."""
    m1 = H[..., 0, 0]
    m2 = H[..., 0, 0] * H[..., 1, 1] - H[..., 0, 1] * H[..., 1, 0]
    return (m1 > 0) & (m2 > 0) & (np.linalg.det(H) > 0)


def newton_reduced(
    K: np.ndarray,
    g: np.ndarray,
    c: np.ndarray,
    scale: np.ndarray,
    max_iter: int = 10,
    tol: float = 1e-12,
    p_max: float = P_MAX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton's method on ``F(P) = 0`` from ``P = 0`` (the prediction), batched over frames.

    Parameters
    ----------
    K, g, c : the reduced quadratic, (F, 9, 9), (F, 9), (F,)
    scale : (F,) cost magnitude for the relative "cost did not increase" test
    max_iter, tol : iteration cap and convergence threshold on ``|ΔP|``
    p_max : bound on ``|P|``

    Returns
    -------
    P : (F, 3), iterations : (F,) int, converged : (F,) bool
    """
    Fn = K.shape[0]
    P = np.zeros((Fn, 3))
    iters = np.zeros(Fn, np.int64)
    conv = np.zeros(Fn, bool)
    active = np.all(np.isfinite(K.reshape(Fn, -1)), axis=1) & np.isfinite(c)
    f_cur = np.where(active, c - 0.0, np.nan)
    f_cur[active] = reduced_cost(P[active], K[active], g[active], c[active])
    slack = COST_RTOL * np.abs(scale)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ki, gi, ci, Pi = K[idx], g[idx], c[idx], P[idx]
        A, dA, d2A = rotation_from_p_derivatives(Pi)
        a = A.reshape(-1, 9)
        J = dA.reshape(-1, 3, 9)
        e = np.einsum("fij,fj->fi", Ki, a) - gi
        grad = 2.0 * np.einsum("fki,fi->fk", J, e)  # F(P) = 2 Jαᵀ(Kα − g)
        H_gn = 2.0 * np.einsum("fki,fij,flj->fkl", J, Ki, J)
        H = H_gn + 2.0 * np.einsum("fq,fklq->fkl", e, d2A.reshape(-1, 3, 3, 9))  # exact J_F
        H = np.where(_pos_def3(H)[:, None, None], H, H_gn)  # GN fallback far from a minimum
        Hinv, det = _inv3(H)
        step = -np.einsum("fkl,fl->fk", Hinv, grad)  # ΔP = −J_F⁻¹ F
        bad = ~np.all(np.isfinite(step), axis=1) | (det == 0)
        iters[idx] += 1
        lam = np.ones(idx.size)
        accepted = np.zeros(idx.size, bool)
        trial = Pi.copy()
        f_new = f_cur[idx].copy()
        for _h in range(MAX_HALVINGS + 1):
            todo = ~accepted & ~bad
            if not np.any(todo):
                break
            t_idx = np.flatnonzero(todo)
            cand = Pi[t_idx] + lam[t_idx, None] * step[t_idx]
            inside = np.linalg.norm(cand, axis=1) <= p_max
            fc = np.full(t_idx.size, np.inf)
            if np.any(inside):
                ii = t_idx[inside]
                fc[inside] = reduced_cost(cand[inside], Ki[ii], gi[ii], ci[ii])
            ok = inside & (fc <= f_cur[idx][t_idx] + slack[idx][t_idx])
            acc = t_idx[ok]
            accepted[acc] = True
            trial[acc] = cand[ok]
            f_new[acc] = fc[ok]
            lam[t_idx[~ok]] *= 0.5
        stepnorm = np.where(accepted, lam * np.linalg.norm(step, axis=1), np.inf)
        P[idx] = np.where(accepted[:, None], trial, Pi)
        f_cur[idx] = np.where(accepted, f_new, f_cur[idx])
        done = accepted & (stepnorm < tol)
        conv[idx[done]] = True
        stop = done | ~accepted
        active[idx[stop]] = False
    return P, iters, conv


# ------------------------------------------------------------------------------------------ solutions
@dataclass
class FrameSolution:
    """Pose of one frame from :func:`solve_frame`.

    Attributes
    ----------
    R : (3, 3) rotation body → world
    t : (3,) translation (m), ``x_world = R x_body + t``
    iterations : int, Newton iterations
    converged : bool, ``|ΔP| < tol`` reached within ``max_iter``
    residuals : (N,) signed plane residuals ``n_i·(R X_i + t) − d_i`` (m)
    ok : bool, well determined: >= ``min_planes`` planes of non-zero weight, ``cond < max_cond``, finite
    cond : float, ``max(cond(S), cond(JαᵀKJα))`` at the solution
    """

    R: np.ndarray
    t: np.ndarray
    iterations: int
    converged: bool
    residuals: np.ndarray
    ok: bool
    cond: float


@dataclass
class BatchSolution:
    """Poses of F frames from :func:`solve_frames` (fields as :class:`FrameSolution`, stacked)."""

    R: np.ndarray
    t: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    residuals: np.ndarray
    ok: np.ndarray
    cond: np.ndarray

    def frame(self, k: int) -> FrameSolution:
        """Frame ``k`` as a :class:`FrameSolution`."""
        return FrameSolution(
            self.R[k],
            self.t[k],
            int(self.iterations[k]),
            bool(self.converged[k]),
            self.residuals[k],
            bool(self.ok[k]),
            float(self.cond[k]),
        )


def solve_frames(
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    R_pred: np.ndarray,
    t_pred: np.ndarray,
    weights: np.ndarray | None = None,
    max_iter: int = 10,
    tol: float = 1e-12,
    min_planes: int = 6,
    max_cond: float = MAX_COND,
    p_max: float = P_MAX,
    backend: str = "auto",
) -> BatchSolution:
    """Solve many frames at once (vectorised); pad frames with zero-weight planes to a common N.

    Parameters
    ----------
    normals : (F, N, 3) unit plane normals (world)
    offsets : (F, N) plane offsets ``d`` (m): plane ``n·p = d``
    points_body : (F, N, 3) body-frame point ``X_i`` of each plane's marker (m)
    R_pred : (F, 3, 3) predicted orientation (the anchor of ``P``); (3, 3) broadcasts
    t_pred : (F, 3) predicted translation (m); (3,) broadcasts
    weights : (F, N) plane weights (e.g. ``1/σ²``), ``None`` = all ones (the document)
    max_iter, tol : Newton iteration cap and ``|ΔP|`` convergence threshold
    min_planes, max_cond : the "well determined" test
    p_max : bound on ``|P|`` during the iteration
    backend : ``auto`` (the compiled kernel when numba is installed), ``numba`` or ``numpy``; same results

    Returns
    -------
    BatchSolution (``R``, ``t`` NaN where the plane normals leave the translation undetermined)
    """
    n = np.asarray(normals, float)
    if n.ndim == 2:
        n = n[None]
    Fn, N = n.shape[:2]
    d = np.asarray(offsets, float).reshape(Fn, N)
    X = np.asarray(points_body, float).reshape(Fn, N, 3)
    w = np.ones((Fn, N)) if weights is None else np.asarray(weights, float).reshape(Fn, N)
    Rp = np.broadcast_to(np.asarray(R_pred, float), (Fn, 3, 3))
    tp = np.broadcast_to(np.asarray(t_pred, float), (Fn, 3))
    if backend == "numba" and _kernels is None:
        raise RuntimeError("backend='numba' requested but numba is not installed")
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be auto|numba|numpy, got {backend!r}")
    if backend != "numpy" and _kernels is not None:
        return _solve_frames_numba(n, d, X, w, Rp, tp, max_iter, tol, min_planes, max_cond, p_max)
    return _solve_frames_numpy(n, d, X, w, Rp, tp, max_iter, tol, min_planes, max_cond, p_max)


def _solve_frames_numba(n, d, X, w, Rp, tp, max_iter, tol, min_planes, max_cond, p_max) -> BatchSolution:
    K = _kernels
    Fn, N = d.shape
    params = K.solver_params(
        max_iter=max_iter, min_planes=min_planes, tol=tol, max_cond=max_cond, p_max=p_max, cost_rtol=COST_RTOL
    )
    R = np.empty((Fn, 3, 3))
    t = np.empty((Fn, 3))
    it = np.empty(Fn, np.int64)
    conv = np.empty(Fn, np.bool_)
    res = np.empty((Fn, N))
    ok = np.empty(Fn, np.bool_)
    cond = np.empty(Fn)
    c = np.ascontiguousarray
    K.solve_many(c(n), c(d), c(X), c(w), c(Rp), c(tp), params, R, t, it, conv, res, ok, cond)
    return BatchSolution(R, t, it, conv, res, ok, cond)


def _solve_frames_numpy(n, d, X, w, Rp, tp, max_iter, tol, min_planes, max_cond, p_max) -> BatchSolution:
    Fn, N = d.shape
    wsum = w.sum(axis=1)
    Xc = np.einsum("fn,fni->fi", w, X) / np.where(wsum > 0, wsum, 1.0)[:, None]  # weighted centroid X̄
    t_ref = tp + np.einsum("fij,fj->fi", Rp, Xc)  # predicted centroid in the world
    Y = np.einsum("fij,fnj->fni", Rp, X - Xc[:, None, :])  # Y_i = R_pred (X_i − X̄)
    dref = d - np.einsum("fni,fi->fn", n, t_ref)  # d' = d − n·t_ref
    rp = reduced_problem(n, dref, Y, w)
    P, iters, conv = newton_reduced(rp.K, rp.g, rp.c, rp.scale, max_iter, tol, p_max)
    A = rotation_from_p(P)
    a = A.reshape(Fn, 9)
    b = np.einsum("fij,fj->fi", rp.S_inv, rp.gb - np.einsum("fij,fi->fj", rp.Kab, a))  # b = S⁻¹(gb − Kbaα)
    R = np.matmul(A, Rp)  # R_world = A(P) R_pred
    t = t_ref + b - np.einsum("fij,fj->fi", R, Xc)
    resid = np.einsum("fni,fni->fn", n, np.einsum("fij,fnj->fni", R, X) + t[:, None, :]) - d
    _, H_gn = reduced_jacobian(P, rp.K, rp.g)
    cond = np.maximum(_cond3(rp.S), _cond3(H_gn))
    finite = np.all(np.isfinite(R.reshape(Fn, 9)), axis=1) & np.all(np.isfinite(t), axis=1)
    # planes through a single point fix no rotation; the reduced K is then rounding noise, whose
    # (scale-free) condition number can be anything, so test it directly
    ref = X[np.arange(Fn), np.argmax(w > 0, axis=1)]  # the first plane's point
    distinct = np.any((w > 0) & np.any(X != ref[:, None, :], axis=2), axis=1)
    ok = (np.sum(w > 0, axis=1) >= min_planes) & (cond < max_cond) & finite & distinct
    undetermined = ~(_cond3(rp.S) < max_cond)  # translation not determined: no pose
    R[undetermined] = np.nan
    t[undetermined] = np.nan
    resid[undetermined] = np.nan
    iters[undetermined] = 0
    conv[undetermined] = False
    return BatchSolution(R, t, iters, conv, resid, ok, cond)


def solve_frame(
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    R_pred: np.ndarray,
    t_pred: np.ndarray,
    weights: np.ndarray | None = None,
    max_iter: int = 10,
    tol: float = 1e-12,
    min_planes: int = 6,
    max_cond: float = MAX_COND,
    p_max: float = P_MAX,
    backend: str = "auto",
) -> FrameSolution:
    """Solve one frame: least squares over its planes, Newton on ``F(P) = 0`` from the prediction.

    Parameters
    ----------
    normals : (N, 3) unit plane normals (world)
    offsets : (N,) plane offsets ``d`` (m)
    points_body : (N, 3) body-frame point ``X_i`` of each plane's marker (m)
    R_pred : (3, 3) predicted orientation; ``P`` is solved relative to it (``R = A(P) R_pred``)
    t_pred : (3,) predicted translation (m)
    weights : (N,) plane weights or ``None`` (unweighted: the document)
    max_iter, tol, min_planes, max_cond, p_max, backend : see :func:`solve_frames`

    Returns
    -------
    FrameSolution
    """
    n = np.asarray(normals, float).reshape(1, -1, 3)
    w = None if weights is None else np.asarray(weights, float).reshape(1, -1)
    sol = solve_frames(
        n,
        np.asarray(offsets, float).reshape(1, -1),
        np.asarray(points_body, float).reshape(1, -1, 3),
        np.asarray(R_pred, float).reshape(1, 3, 3),
        np.asarray(t_pred, float).reshape(1, 3),
        w,
        max_iter,
        tol,
        min_planes,
        max_cond,
        p_max,
        backend,
    )
    return sol.frame(0)
