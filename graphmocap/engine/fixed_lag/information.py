"""The fixed-lag window's linear system in information form: the lagged covariance without ISAM2's marginal.

``ISAM2.marginalCovariance`` of the oldest state costs 0.3–0.45 ms (the path from the root down to that leaf
is recomputed after every update). :class:`InformationChain` keeps, beside ISAM2, the *same* linear system
in information form: each factor is linearised once, at ISAM2's own linearisation point θ, again only when
ISAM2 re-linearises one of its states (a state whose ``|δ|∞`` reached the threshold before the update), and
a state leaving the window is eliminated (Schur complement) exactly as ``marginalizeLeaves`` does. The WNOA
motion factors — most of the re-linearisations — are linearised by a compiled kernel
(:func:`~graphmocap.engine.wnoa_info.wnoa_information`, tested against GTSAM's ``linearize``); every other
factor through GTSAM (``factor.linearize(θ).information()``). The system is block-tridiagonal in the
12-dimensional states ``[X_j, V_j]``.

The marginal covariance of the oldest state (:meth:`InformationChain.oldest_covariance`) comes from the chain
eliminated oldest first, as ISAM2's own tree is: per state a Gaussian conditional ``p(x_j | x_j+1)`` with
covariance ``P_j = A_j⁻¹`` and gain ``G_j = −A_j⁻¹ Λ_j,j+1`` (``A_j``: its information once the older states
are eliminated). A new state changes only the previous newest state's conditional, so each frame computes
one or two; the oldest marginal is the composition of the affine maps ``f_j(Σ) = P_j + G_j Σ G_jᵀ`` applied
to the newest state's marginal, kept as a sliding window with two stacks (suffix compositions in front,
prefix compositions behind): a few 12×12 products per frame instead of one Schur step per state. A
re-linearised state recomputes the conditionals from it on (and rebuilds the stacks when one in front
changed). Tests check it against ``gtsam.Marginals`` on ISAM2's factors and, on every frame, against the
backward recursion ``Q_j = Λ_jj − Λ_j,j+1 Q_{j+1}⁻¹ Λ_j+1,j`` over the whole window
(:meth:`InformationChain.oldest_covariance_by_recursion`).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from graphmocap.engine.chain import chain_marginal_covariances, pose_block_of_inverse, scatter_add
from graphmocap.engine.wnoa_info import _mm, wnoa_information
from graphmocap.perframe.kernels import cholesky_lower

__all__ = ["InformationChain", "chain_marginal_covariances"]  # (chain_marginal_covariances: engine.chain's)

_S = 12  # state dimension: X (Pose3, 6) then V (Vector6, 6)


@njit(cache=True, fastmath=True)
def _oldest_marginal(D, E, start, M, cap, out):
    """(6, 6) pose block of ``[Λ⁻¹]_00`` of the block-tridiagonal window; False if not positive definite.

    ``D[(start + j) % cap]`` (12, 12): unary information of state j (its marginal prior included);
    ``E[(start + j) % cap]`` (24, 24): information of the factors between states j−1 and j (j ≥ 1).
    Backward Schur recursion from the newest state: ``Q_j = Λ_jj − C_j Q_{j+1}⁻¹ C_jᵀ``, ``C_j = Λ_j,j+1``.
    Every inner loop runs along a contiguous row (row updates, rank-1 updates), so that it vectorises:
    this runs once per body-frame.
    """
    Q = np.empty((_S, _S))  # only its lower triangle is kept up to date (all that the Cholesky reads)
    L = np.zeros((_S, _S))
    W = np.empty((_S, _S))  # W = L⁻¹ Cᵀ, so C Q⁻¹ Cᵀ = Wᵀ W
    j = M - 1
    s = (start + j) % cap
    for a in range(_S):
        for b in range(a + 1):
            Q[a, b] = D[s, a, b] + (E[s, _S + a, _S + b] if j > 0 else 0.0)
    while j > 0:
        if not cholesky_lower(Q, L):
            return False
        s = (start + j) % cap
        for i in range(_S):  # forward substitution by rows: W[i] = (Cᵀ[i] − Σ_{m<i} L[i, m] W[m]) / L[i, i]
            for c in range(_S):
                W[i, c] = E[s, c, _S + i]  # Cᵀ[i, c] = C[c, i], C = E_j[:12, 12:]
            for m in range(i):
                lim = L[i, m]
                for c in range(_S):
                    W[i, c] -= lim * W[m, c]
            inv = 1.0 / L[i, i]
            for c in range(_S):
                W[i, c] *= inv
        j -= 1
        s0 = (start + j) % cap
        if j > 0:
            for a in range(_S):
                for b in range(a + 1):
                    Q[a, b] = D[s0, a, b] + E[s, a, b] + E[s0, _S + a, _S + b]
        else:
            for a in range(_S):
                for b in range(a + 1):
                    Q[a, b] = D[s0, a, b] + E[s, a, b]
        for i in range(_S):  # Q −= Wᵀ W (lower triangle), one rank-1 update per row of W
            for a in range(_S):
                w = W[i, a]
                for b in range(a + 1):
                    Q[a, b] -= w * W[i, b]
    for a in range(_S):  # the whole matrix for the final inverse
        for b in range(a):
            Q[b, a] = Q[a, b]
    return pose_block_of_inverse(Q, L, out)


# ---------------------------------------------------------------- the oldest marginal by forward elimination
# Eliminating the chain oldest first gives per state j a Gaussian conditional p(x_j | x_j+1): covariance
# P_j = A_j⁻¹ and gain G_j = −A_j⁻¹ C_j+1, with A_j the state's information once the older states are
# eliminated. They do not change when newer states arrive (only the previous newest state's does, once its
# edge to the new one is in). The oldest state's marginal is then the composition of the affine maps
# f_j(Σ) = P_j + G_j Σ G_jᵀ applied to the newest state's marginal — a sliding window of maps, composed
# with two stacks (front: suffix compositions; back: prefix compositions) at a few 12×12 products per frame
# instead of one Schur step per state of the window.
# The kernels below use short names for the chain arrays (the table of _oldest_by_stacks has each one's shape
# and meaning): D = unary, E = edge, Msg = message, P, G = cond_cov, cond_gain (the conditionals), SP, SG =
# front_cov, front_gain (front stack), BP, BG = back_cov, back_gain (back stack), root = newest_cov,
# M = n_states, cap = capacity, fwd = n_current, fe = front_end, be = back_end; slot of state j: (start + j) % cap.


@njit(cache=True, fastmath=True)
def _inverse12(A, L, Linv, out):
    """``out = A⁻¹`` of a symmetric positive definite (12, 12) ``A``; False if not PD."""
    if not cholesky_lower(A, L):
        return False
    for c in range(_S):
        for i in range(_S):
            Linv[i, c] = 0.0
        for i in range(c, _S):
            acc = 1.0 if i == c else 0.0
            for m in range(c, i):
                acc -= L[i, m] * Linv[m, c]
            Linv[i, c] = acc / L[i, i]
    for a in range(_S):  # A⁻¹ = L⁻ᵀ L⁻¹
        for b in range(a + 1):
            acc = 0.0
            for m in range(a, _S):
                acc += Linv[m, a] * Linv[m, b]
            out[a, b] = acc
            out[b, a] = acc
    return True


@njit(cache=True, fastmath=True)
def _apply(P, G, X, out, T):
    """``out = P + G X Gᵀ`` (``T`` (12, 12) workspace)."""
    _mm(G, X, T)
    for i in range(_S):
        for j in range(i + 1):
            acc = P[i, j]
            for m in range(_S):
                acc += T[i, m] * G[j, m]
            out[i, j] = acc
            out[j, i] = acc


@njit(cache=True, fastmath=True)
def _compose(Pa, Ga, Pb, Gb, Po, Go, T):
    """``(Po, Go) = (Pa + Ga Pb Gaᵀ, Ga Gb)``: the map f_a ∘ f_b (``T`` (12, 12) workspace)."""
    _apply(Pa, Ga, Pb, Po, T)
    _mm(Ga, Gb, Go)


@njit(cache=True, fastmath=True)
def _forward_maps(D, E, Msg, P, G, start, M, cap, r):
    """Conditionals (P_j, G_j) of states ``r .. M−2`` (relative to the oldest) and the messages they send on;
    False if some A_j is not positive definite."""
    A = np.empty((_S, _S))
    L = np.zeros((_S, _S))
    Linv = np.empty((_S, _S))
    for j in range(r, M - 1):
        s = (start + j) % cap
        s1 = (start + j + 1) % cap
        for a in range(_S):
            for b in range(_S):
                acc = D[s, a, b] + E[s1, a, b]
                if j > 0:
                    acc += E[s, _S + a, _S + b] + Msg[s, a, b]
                A[a, b] = acc
        if not _inverse12(A, L, Linv, P[s]):
            return False
        for a in range(_S):  # G = −A⁻¹ C, C = E_{j+1}[:12, 12:]
            for b in range(_S):
                acc = 0.0
                for m in range(_S):
                    acc -= P[s, a, m] * E[s1, m, _S + b]
                G[s, a, b] = acc
        for a in range(_S):  # message to state j+1: −Cᵀ A⁻¹ C = Cᵀ G
            for b in range(a + 1):
                acc = 0.0
                for m in range(_S):
                    acc += E[s1, m, _S + a] * G[s, m, b]
                Msg[s1, a, b] = acc
                Msg[s1, b, a] = acc
    return True


@njit(cache=True, fastmath=True)
def _root_marginal(D, E, Msg, start, M, cap, out):
    """(12, 12) marginal covariance of the newest state (its information after the forward elimination)."""
    A = np.empty((_S, _S))
    L = np.zeros((_S, _S))
    Linv = np.empty((_S, _S))
    j = M - 1
    s = (start + j) % cap
    for a in range(_S):
        for b in range(_S):
            acc = D[s, a, b]
            if j > 0:
                acc += E[s, _S + a, _S + b] + Msg[s, a, b]
            A[a, b] = acc
    return _inverse12(A, L, Linv, out)


@njit(cache=True)
def _flip(P, G, SP, SG, start, be, cap):
    """Front stack from the maps ``0 .. be−1``: suffix compositions ``S_a = f_a ∘ … ∘ f_be−1``."""
    T = np.empty((_S, _S))
    for a in range(be - 1, -1, -1):
        s = (start + a) % cap
        if a == be - 1:
            SP[s] = P[s]
            SG[s] = G[s]
        else:
            s1 = (start + a + 1) % cap
            _compose(P[s], G[s], SP[s1], SG[s1], SP[s], SG[s], T)


@njit(cache=True)
def _append_back(P, G, BP, BG, start, fe, be, end, cap):
    """Back stack extended with the maps ``be .. end−1``: prefix compositions ``B_a = f_fe ∘ … ∘ f_a``."""
    T = np.empty((_S, _S))
    for a in range(be, end):
        s = (start + a) % cap
        if a == fe:
            BP[s] = P[s]
            BG[s] = G[s]
        else:
            s0 = (start + a - 1) % cap
            _compose(BP[s0], BG[s0], P[s], G[s], BP[s], BG[s], T)


@njit(cache=True)
def _oldest_from_stacks(SP, SG, BP, BG, root, start, fe, be, cap, out):
    """``out`` (6, 6) = pose block of ``S_0(B_be−1(Σ_root))`` (either stack may be empty)."""
    X = root.copy()
    Y = np.empty((_S, _S))
    T = np.empty((_S, _S))
    if be > fe:
        s = (start + be - 1) % cap
        _apply(BP[s], BG[s], X, Y, T)
        X[:, :] = Y
    if fe > 0:
        _apply(SP[start], SG[start], X, Y, T)
        X[:, :] = Y
    for a in range(6):
        for b in range(6):
            out[a, b] = X[a, b]


@njit(cache=True)
def _oldest_by_stacks(
    unary, edge, message, cond_cov, cond_gain, front_cov, front_gain, back_cov, back_gain, newest_cov,
    start, n_states, capacity, n_current, front_end, back_end, out,
):  # fmt: skip
    """:meth:`InformationChain.oldest_covariance` in one compiled call: the conditionals of the states whose
    information changed (from ``n_current``; usually the previous newest only), the back stack extended to every
    map, the newest state's marginal, then ``out = S_0(B(Σ_newest))`` (pose block).

    The chain lives in ring buffers of ``capacity`` slots: state ``j`` (0 = the oldest in the window) is slot
    ``s = (start + j) % capacity``; every (12, 12) block is over the state ``[X_j (Pose3, 6), V_j (Vector6, 6)]``.

    ==============  ==========================  ====================================================================
    argument        shape                       meaning (state ``j`` in slot ``s``)
    ==============  ==========================  ====================================================================
    ``unary``       (capacity, 12, 12)          ``D_j``: information of the factors on state j alone (in)
    ``edge``        (capacity, 24, 24)          ``E_j``: information of the factors between states j−1 and j (in)
    ``message``     (capacity, 12, 12)          ``−Cᵀ A_{j−1}⁻¹ C``: what eliminating state j−1 adds to state j
    ``cond_cov``    (capacity, 12, 12)          ``P_j = A_j⁻¹``: covariance of the conditional ``p(x_j | x_j+1)``
    ``cond_gain``   (capacity, 12, 12)          ``G_j = −A_j⁻¹ C_j+1``: its gain; map ``f_j(Σ) = P_j + G_j Σ G_jᵀ``
    ``front_cov``   (capacity, 12, 12)          front stack, ``P`` of the suffix composition ``S_j = f_j ∘ … ∘ f_fe−1``
    ``front_gain``  (capacity, 12, 12)          front stack, ``G`` of ``S_j`` (``j < fe``, ``fe = front_end``)
    ``back_cov``    (capacity, 12, 12)          back stack, ``P`` of the prefix composition ``B_j = f_fe ∘ … ∘ f_j``
    ``back_gain``   (capacity, 12, 12)          back stack, ``G`` of ``B_j`` (``fe ≤ j < back_end``)
    ``newest_cov``  (12, 12)                    marginal covariance of the newest state (out)
    ``start``       int                         slot of the oldest state
    ``n_states``    int                         states in the window (M)
    ``capacity``    int                         slots of the ring buffers
    ``n_current``   int                         states ``0 .. n_current−1`` have a current conditional (in/out)
    ``front_end``   int                         front stack holds maps ``0 .. front_end−1`` (in/out)
    ``back_end``    int                         back stack holds maps ``front_end .. back_end−1`` (in/out)
    ``out``         (6, 6)                      pose block of the oldest state's marginal covariance (out)
    ==============  ==========================  ====================================================================

    Returns ``(ok, n_current, front_end, back_end)``, the stacks' new bounds (``ok`` False: some ``A_j`` is not
    positive definite)."""
    r = n_current
    if r < n_states - 1:
        if not _forward_maps(unary, edge, message, cond_cov, cond_gain, start, n_states, capacity, r):
            return False, 0, front_end, back_end
        n_current = n_states - 1
        if r < front_end:  # a map in the front stack changed (a re-linearised old state): rebuild both stacks
            front_end = 0
            back_end = 0
        else:
            back_end = min(back_end, r)
    if back_end < n_states - 1:
        _append_back(cond_cov, cond_gain, back_cov, back_gain, start, front_end, back_end, n_states - 1, capacity)
        back_end = n_states - 1
    if not _root_marginal(unary, edge, message, start, n_states, capacity, newest_cov):
        return False, n_current, front_end, back_end
    _oldest_from_stacks(
        front_cov, front_gain, back_cov, back_gain, newest_cov, start, front_end, back_end, capacity, out
    )
    return True, n_current, front_end, back_end


@njit(cache=True)
def _eliminate_oldest(D, E, s0, s1, prior):
    """Schur complement of the oldest state onto the next: ``prior = E₁₁ − C ᵀ (D₀ + E₀₀)⁻¹ C``; D[s1] += prior."""
    A = np.empty((_S, _S))
    for a in range(_S):
        for b in range(_S):
            A[a, b] = D[s0, a, b] + E[s1, a, b]
    L = np.empty((_S, _S))
    if not cholesky_lower(A, L):
        return False
    W = np.empty((_S, _S))
    for c in range(_S):  # W = L⁻¹ C, C = E[s1][:12, 12:]
        for i in range(_S):
            acc = E[s1, i, _S + c]
            for m in range(i):
                acc -= L[i, m] * W[m, c]
            W[i, c] = acc / L[i, i]
    for a in range(_S):
        for b in range(a + 1):
            acc = E[s1, _S + a, _S + b]
            for m in range(_S):
                acc -= W[m, a] * W[m, b]
            prior[a, b] = acc
            prior[b, a] = acc
    for a in range(_S):
        for b in range(_S):
            D[s1, a, b] += prior[a, b]
    for a in range(2 * _S):
        for b in range(2 * _S):
            E[s1, a, b] = 0.0
    return True


@njit(cache=True)
def _init_slot(D, E, P, Vel, T, s, pose, vel, t):
    """Slot ``s`` empty (no information), at linearisation point ``pose`` (4, 4), ``vel`` (6,), time ``t``
    (one compiled call: five numpy slice writes cost more, once per body-frame)."""
    D[s] = 0.0
    E[s] = 0.0
    P[s] = pose
    Vel[s] = vel
    T[s] = t


@njit(cache=True)
def _add_block(D, s, o, H):
    """``D[s, o:o+6, o:o+6] += H`` (6, 6)."""
    for a in range(6):
        for b in range(6):
            D[s, o + a, o + b] += H[a, b]


@njit(cache=True)
def _add_state_block(D, s, H):
    """``D[s, :12, :12] += H`` (12, 12): a unary factor on a state's pose and velocity."""
    for a in range(12):
        for b in range(12):
            D[s, a, b] += H[a, b]


class InformationChain:
    """The window's linear system in information form, beside ISAM2 (module docstring).

    Slots hold consecutive states ``[X_j, V_j]``; each factor is *unary* (keys of one state) or an
    *edge* (keys of two consecutive states). Anything else (a factor across non-adjacent states) makes
    the chain invalid, and :meth:`ChainWindow.marginalCovariance` falls back to ISAM2.
    """

    def __init__(self, capacity: int = 64) -> None:
        self.cap = int(capacity)
        self.D = np.zeros((self.cap, _S, _S))
        self.E = np.zeros((self.cap, 2 * _S, 2 * _S))
        self.start = 0
        self.M = 0
        self.valid = True
        self.slot_of: dict[int, int] = {}  # key → absolute slot number
        self.part_of: dict[int, int] = {}  # key → offset of its block within the state (X: 0, V: 6)
        self.base = 0  # absolute slot number of the oldest slot
        self.keys: list[tuple[int, int]] = []  # (X key, V key) per slot, oldest first
        self.unary: list[list] = []  # factors per slot
        self.edge: list[list] = []  # factors between slot j−1 and j, per slot j
        self.prior = np.zeros((_S, _S))  # marginal prior on the oldest slot (from eliminated states)
        self._out = np.empty((6, 6))
        # each slot's linearisation point and time (the compiled WNOA linearisation reads them)
        self.pose = np.zeros((self.cap, 4, 4))
        self.vel = np.zeros((self.cap, 6))
        self.time = np.zeros(self.cap)
        self._new_stacks()

    def _new_stacks(self) -> None:
        """The forward elimination's conditionals and the two stacks of their maps (see :meth:`oldest_covariance`)."""
        shape = (self.cap, _S, _S)
        self._P, self._G, self._msg = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self._SP, self._SG, self._BP, self._BG = np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self._root = np.empty((_S, _S))
        self.fwd = 0  # states 0 .. fwd−1 (from the oldest) have a current conditional
        self.fe = 0  # front stack: maps 0 .. fe−1; back stack: maps fe .. be−1
        self.be = 0

    def _stale_from(self, j: int) -> None:
        """State ``j``'s conditional (and every newer one's) must be recomputed: its information changed."""
        self.fwd = min(self.fwd, max(j, 0))

    def _grow(self) -> None:
        idx = [(self.start + j) % self.cap for j in range(self.M)]
        old = [a[idx] for a in (self.D, self.E, self.pose, self.vel, self.time)]
        self.cap *= 2
        self.D = np.zeros((self.cap, _S, _S))
        self.E = np.zeros((self.cap, 2 * _S, 2 * _S))
        self.pose = np.zeros((self.cap, 4, 4))
        self.vel = np.zeros((self.cap, 6))
        self.time = np.zeros(self.cap)
        for dst, src in zip((self.D, self.E, self.pose, self.vel, self.time), old, strict=True):
            dst[: self.M] = src
        self.start = 0
        self._new_stacks()

    def add_state(self, x_key: int, v_key: int, pose: np.ndarray, velocity: np.ndarray, t: float) -> None:
        """A new newest state: its keys, linearisation point (``pose`` (4, 4), ``velocity`` (6,)) and time (s)."""
        if self.M == self.cap:
            self._grow()
        a = self.base + self.M
        self.slot_of[x_key] = a
        self.slot_of[v_key] = a
        self.part_of[x_key] = 0
        self.part_of[v_key] = 6
        self.keys.append((x_key, v_key))
        self.unary.append([])
        self.edge.append([])
        _init_slot(self.D, self.E, self.pose, self.vel, self.time, (self.start + self.M) % self.cap, pose, velocity, t)
        self._stale_from(self.M - 1)  # (the previous newest state's conditional waits for its edge to this one)
        self.M += 1

    def _add_edge_info(self, s: int, entry: tuple, theta: gtsam.Values, first: int) -> None:
        """``E[s] +=`` the information of edge factor ``entry`` = (factor, its noise information if WNOA)."""
        factor, W = entry
        if W is not None:
            s0 = (s - 1) % self.cap  # the edge's older state
            dt = self.time[s] - self.time[s0]
            if wnoa_information(self.pose[s0], self.vel[s0], self.pose[s], self.vel[s], dt, W, self.E[s]):
                return
        self._add_info(self.E[s], factor, theta, first)

    def update_points(self, slots: set[int], theta: gtsam.Values, poses: set[int]) -> None:
        """Read ISAM2's new linearisation point of the (absolute) ``slots`` (velocities; poses of ``poses``)."""
        for a in slots:
            j = a - self.base
            if 0 <= j < self.M:
                s = (self.start + j) % self.cap
                x_key, v_key = self.keys[j]
                self.vel[s] = theta.atVector(v_key)
                if a in poses:
                    self.pose[s] = theta.atPose3(x_key).matrix()

    def _add_info(self, dst: np.ndarray, factor, theta: gtsam.Values, first: int) -> None:
        """``dst += `` the factor's information at θ, its keys' blocks placed at their state offsets."""
        lin = factor.linearize(theta)
        slot_of, part_of = self.slot_of, self.part_of
        # offset of a key's block: 12 per state after slot ``first``, then 0 (X) or 6 (V) within the state
        offs = np.array([_S * (slot_of[key] - first) + part_of[key] for key in lin.keys()], np.int64)
        scatter_add(dst, lin.information(), offs)

    def add_factors(
        self, graph: gtsam.NonlinearFactorGraph, theta: gtsam.Values, known: dict[int, np.ndarray] | None = None
    ) -> None:
        """Linearise the new factors at θ and add them to their slot (unary) or edge.

        ``known``: graph index → the (6, 6) information of a unary pose factor at θ (a compressed frame prior
        whose state was inserted at the prior itself: its information there is its noise model's ``H``), or the
        (12, 12) information of a unary factor on the state's ``[X, V]`` in that order (a timed frame's Gaussian,
        formed at the values its state was inserted with).
        """
        if known is not None and graph.size() == 2 and self.M >= 2 and self._add_frame(graph, theta, known):
            return
        for i in range(graph.size()):
            f = graph.at(i)
            if f is None:
                continue
            try:
                slots = [self.slot_of[key] for key in f.keys()]
            except KeyError:
                self.valid = False
                return
            lo, hi = min(slots), max(slots)
            if hi - lo > 1 or lo < self.base:
                self.valid = False
                return
            j = hi - self.base
            s = (self.start + j) % self.cap
            self._stale_from(lo - self.base)  # (a unary factor changes state j's conditional, an edge j−1's)
            if known is not None and i in known and hi == lo:
                self.unary[j].append(f)
                if known[i].shape[0] == 12:  # (a timed frame's Gaussian on X, V: engine/timed.py)
                    _add_state_block(self.D, s, known[i])
                else:
                    _add_block(self.D, s, self.part_of[f.keys()[0]], known[i])
                continue
            if hi == lo:
                self.unary[j].append(f)
                self._add_info(self.D[s], f, theta, hi)
            else:
                # a WNOA factor between the two states: compiled linearisation from its noise information
                W = f.noiseModel().information() if isinstance(f, gtsam.WnoaMotionFactorPose3) else None
                entry = (f, W)
                self.edge[j].append(entry)
                self._add_edge_info(s, entry, theta, lo)

    def _add_frame(self, graph: gtsam.NonlinearFactorGraph, theta: gtsam.Values, known: dict[int, np.ndarray]) -> bool:
        """The tracker's ordinary frame — its compressed prior on the newest pose (index 0, information known) and
        the WNOA factor from the state before (index 1) — added without the general loop; False (nothing
        added) for any other graph. The same arithmetic as :meth:`add_factors`' loop."""
        prior, motion = graph.at(0), graph.at(1)
        if 0 not in known or not isinstance(motion, gtsam.WnoaMotionFactorPose3):
            return False
        j = self.M - 1
        (x0, v0), (x1, v1) = self.keys[j - 1], self.keys[j]
        if list(prior.keys()) != [x1] or list(motion.keys()) != [x0, v0, x1, v1]:
            return False
        s = (self.start + j) % self.cap
        self._stale_from(j - 1)
        self.unary[j].append(prior)
        _add_block(self.D, s, 0, known[0])
        entry = (motion, motion.noiseModel().information())
        self.edge[j].append(entry)
        self._add_edge_info(s, entry, theta, self.base + j - 1)
        return True

    def relinearize(self, slots: set[int], theta: gtsam.Values, poses: set[int] | None = None) -> None:
        """Re-linearise the factors touching the given (absolute) slots at ISAM2's new θ.

        ``poses``: the slots whose *pose* moved (their unary factors too); ``None``: all of ``slots``.
        A slot whose velocity alone moved only needs its edges (no unary factor depends on a velocity
        but the first-state prior, which is linear).
        """
        poses = slots if poses is None else poses
        self.update_points(slots, theta, poses)
        redo_u, redo_e = set(), set()
        for a in slots:
            j = a - self.base
            if 0 <= j < self.M:
                if a in poses:
                    redo_u.add(j)
                redo_e.add(j)
                if j + 1 < self.M:
                    redo_e.add(j + 1)
        for j in redo_u:
            self._stale_from(j)
        for j in redo_e:
            self._stale_from(j - 1)
        for j in redo_u:
            s = (self.start + j) % self.cap
            self.D[s] = self.prior if j == 0 else 0.0
            for f in self.unary[j]:
                self._add_info(self.D[s], f, theta, self.base + j)
        for j in redo_e:
            if j == 0:
                continue  # (the oldest slot has no edge: its past is in the prior)
            s = (self.start + j) % self.cap
            self.E[s] = 0.0
            for entry in self.edge[j]:
                self._add_edge_info(s, entry, theta, self.base + j - 1)

    def marginalise_oldest(self) -> None:
        """Eliminate the oldest state (Schur complement onto the next): what ``marginalizeLeaves`` keeps.

        The newer states' conditionals stay as they are (the next state's information after eliminating the
        oldest is what its conditional was computed from); the oldest map leaves the front stack, which is
        first refilled from the back stack when it is empty.
        """
        if self.fe == 0 and self.be > 0:
            _flip(self._P, self._G, self._SP, self._SG, self.start, self.be, self.cap)
            self.fe = self.be
        self.fe, self.be, self.fwd = max(self.fe - 1, 0), max(self.be - 1, 0), max(self.fwd - 1, 0)
        if self.M > 1:
            # the edge's information now lives in the prior (D of the new oldest = its unary + prior)
            s1 = (self.start + 1) % self.cap
            if not _eliminate_oldest(self.D, self.E, self.start, s1, self.prior):
                self.valid = False
            self.edge[1] = []
        for key in self.keys[0]:
            self.slot_of.pop(key, None)
            self.part_of.pop(key, None)
        self.keys.pop(0)
        self.unary.pop(0)
        self.edge.pop(0)
        self.start = (self.start + 1) % self.cap
        self.base += 1
        self.M -= 1

    def oldest_covariance(self) -> np.ndarray | None:
        """(6, 6) marginal covariance of the oldest state's pose (``[ω, v]``), None if not available."""
        if not self.valid or self.M == 0:
            return None
        ok, self.fwd, self.fe, self.be = _oldest_by_stacks(
            self.D, self.E, self._msg, self._P, self._G, self._SP, self._SG, self._BP, self._BG, self._root,
            self.start, self.M, self.cap, self.fwd, self.fe, self.be, self._out,
        )  # fmt: skip
        if not ok:
            return None
        return self._out.copy()

    def oldest_covariance_by_recursion(self) -> np.ndarray | None:
        """:meth:`oldest_covariance` by one backward Schur recursion over the whole window (the reference)."""
        if not self.valid or self.M == 0:
            return None
        if not _oldest_marginal(self.D, self.E, self.start, self.M, self.cap, self._out):
            return None
        return self._out.copy()
