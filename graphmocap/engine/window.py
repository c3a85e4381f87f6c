"""The fixed-lag window as a chronological chain in ``gtsam.ISAM2`` (no periodic whole-window re-elimination).

``gtsam.IncrementalFixedLagSmoother`` is ``ISAM2`` plus marginalisation of the states older than the
lag. To make those states leaves of the Bayes tree it passes, on every update that marginalises, the
ordering constraint "old keys first, *every other key in one group*"; COLAMD is then free to order the
re-eliminated part of the window as it likes, the newest states need not end up at the root, and the
next updates re-eliminate a path that grows frame by frame (measured: 8, 10, … 44 variables, then 64 =
the whole window, where ISAM2 switches to a batch step that re-linearises *every* factor — a Python
``CustomFactor`` callback each — every ~20 frames: the 2 ms p99 spikes).

:class:`ChainWindow` drives ``ISAM2`` directly: new states enter with ISAM2's default constraint (the
new factors' keys last, i.e. at the root), so the tree stays a chain ordered by time, every update
re-eliminates only the top few cliques (8 variables), and the states that leave the window are the
leaves ``ISAM2.marginalizeLeaves`` needs. It keeps the interface of ``IncrementalFixedLagSmoother``
that :class:`~graphmocap.engine.fixed_lag.FixedLagTracker` uses (``update(graph, values, timestamps)``,
``calculateEstimate*``, ``marginalCovariance``), so either can sit under the tracker.

The lagged covariance comes from :class:`~graphmocap.engine.information.InformationChain`, the same
linear system kept in information form beside ISAM2 (``track_information``).
"""

from __future__ import annotations

import time
from collections import deque

import gtsam
import numpy as np
from numba import njit

from graphmocap.engine.information import InformationChain, chain_marginal_covariances

__all__ = ["ChainWindow", "InformationChain", "chain_marginal_covariances"]

_X_CHR = ord("x")


@njit(cache=True)
def _relinearized_rows(d, M, thr_x, thr_v, out):
    """Rows (r < M: V of slot r, else X of slot r − M) with ``|δ| > threshold`` in some component.

    ``d`` = ISAM2's δ vector, keys sorted (all V, then all X).
    """
    n = 0
    for r in range(2 * M):
        thr = thr_v if r < M else thr_x
        big = False
        for i in range(6):
            if abs(d[6 * r + i]) > thr:
                big = True
        if big:
            out[n] = r  # r < M: V of slot r, else X of slot r − M
            n += 1
    return n


class ChainWindow:
    """Sliding window of ``(pose, velocity)`` states in ``gtsam.ISAM2``, ordered by time.

    Parameters
    ----------
    lag_s : float
        States whose timestamp is older than the newest timestamp minus ``lag_s`` are marginalised
        after each update (the rule of ``IncrementalFixedLagSmoother``).
    params : gtsam.ISAM2Params
    relinearize_threshold, relinearize_threshold_velocity, relinearize_skip : as set in ``params``
    track_information : keep the :class:`InformationChain` mirror (the lagged covariance)
    states_hint : states the window holds at most (the mirror's initial capacity; it grows if needed)
    """

    def __init__(
        self,
        lag_s: float,
        params: gtsam.ISAM2Params,
        relinearize_threshold: float = 0.1,
        relinearize_threshold_velocity: float = 0.1,
        relinearize_skip: int = 1,
        track_information: bool = False,
        states_hint: int = 64,
    ) -> None:
        self.lag_s = float(lag_s)
        self.isam = gtsam.ISAM2(params)
        self._states: deque[tuple[float, tuple[int, ...]]] = deque()  # (timestamp, keys), oldest first
        # as set in params (ISAM2Params does not read it back): poses, velocities
        self._thr = (float(relinearize_threshold), float(relinearize_threshold_velocity))
        self._rows = np.empty(256, np.int64)
        self._skip = max(1, int(relinearize_skip))
        self._updates = 0
        self.last_result: gtsam.ISAM2Result | None = None  # of the last update (variables re-eliminated, ...)
        self.information_seconds = 0.0  # time spent keeping the information-form mirror (benchmarks)
        # the same linear system in information form, for a cheap lagged covariance (module docstring)
        # sized to the window (it grows if ever needed): the covariance recursion walks every slot each frame,
        # and a ring twice the window's size only spreads that walk over twice the cache lines
        self.chain = InformationChain(max(4, int(states_hint))) if track_information else None

    # ----------------------------------------------------------------------------- IFLS interface
    def update(
        self,
        graph: gtsam.NonlinearFactorGraph | None = None,
        values: gtsam.Values | None = None,
        timestamps: dict[int, float] | None = None,
        factors_to_remove: list[int] | None = None,
        known_information: dict[int, np.ndarray] | None = None,
    ) -> None:
        """Add factors and new states (``timestamps``: key → time, s), update, marginalise the old states.

        ``known_information``: see :meth:`InformationChain.add_factors` (the mirror skips linearising those).

        ``factors_to_remove``: ISAM2 indices of factors to drop in this update (a motion factor swapped for a
        looser one); the information-form mirror cannot drop a factor, so it is switched off (the lagged
        covariance then comes from ISAM2) until the window restarts.
        """
        if factors_to_remove and self.chain is not None:
            self.chain.valid = False
        chain = self.chain if self.chain is not None and self.chain.valid else None
        relin: set[int] = set()
        relin_poses: set[int] = set()
        self._updates += 1
        t0 = time.perf_counter()
        if chain is not None and self._updates % self._skip == 0:
            # the states ISAM2 will re-linearise in this update: |δ| > threshold now (ISAM2's own test)
            relin, relin_poses = self._relinearized_slots(chain)
        self.information_seconds += time.perf_counter() - t0
        if graph is None:
            self.last_result = self.isam.update()
            if chain is not None:
                chain.relinearize(set(range(chain.base, chain.base + chain.M)), self.isam.getLinearizationPoint())
            return
        self.last_result = self.isam.update(graph, values, list(factors_to_remove or []))
        t0 = time.perf_counter()
        if chain is not None:
            new = [key for key in (timestamps or {}) if key not in chain.slot_of]
            if len(new) == 2:
                xk, vk = new if new[0] >> 56 == _X_CHR else new[::-1]  # (a Symbol's character: its top byte)
                # a new variable's linearisation point is the value it was inserted with
                chain.add_state(xk, vk, values.atPose3(xk).matrix(), values.atVector(vk), timestamps[xk])
            elif new:
                chain.valid = False
            theta = self.isam.getLinearizationPoint()
            if relin:
                chain.relinearize(relin, theta, relin_poses)
            if chain.valid:
                chain.add_factors(graph, theta, known_information)
        self.information_seconds += time.perf_counter() - t0
        if timestamps:
            t = max(timestamps.values())
            if self._states and self._states[-1][0] == t:  # more keys of the newest state
                t0, keys = self._states.pop()
                self._states.append((t0, keys + tuple(timestamps)))
            else:
                self._states.append((t, tuple(timestamps)))
            self._marginalise_before(t - self.lag_s)

    def _marginalise_before(self, t_min: float) -> None:
        old: list[int] = []
        while len(self._states) > 1 and self._states[0][0] < t_min:
            old.extend(self._states.popleft()[1])
        if not old:
            return
        leaves = gtsam.KeyList()
        for key in old:
            leaves.push_back(key)
        try:
            self.isam.marginalizeLeaves(leaves)
        except RuntimeError:
            # a batch step (many variables re-linearised at once) may have reordered the tree: force a
            # re-elimination in time order, then the old states are leaves again
            self._reorder_by_time(old)
            self.isam.marginalizeLeaves(leaves)
        chain = self.chain
        if chain is not None and chain.valid:
            t0 = time.perf_counter()
            for _ in range(len(old) // 2):
                chain.marginalise_oldest()
            self.information_seconds += time.perf_counter() - t0

    def _relinearized_slots(self, chain: InformationChain) -> tuple[set[int], set[int]]:
        """Slots with a state whose ``|δ|`` passes the threshold, and those among them whose pose does.

        ISAM2's δ vector has the keys sorted: all V, then all X (symbol characters 'v' < 'x').
        """
        if chain.M == 0:
            return set(), set()
        d = self.isam.getDelta().vector()
        if d.shape[0] != 12 * chain.M:
            chain.valid = False
            return set(), set()
        if self._rows.shape[0] < 2 * chain.M:
            self._rows = np.empty(2 * chain.M, np.int64)
        n = _relinearized_rows(d, chain.M, self._thr[0], self._thr[1], self._rows)
        rows = self._rows[:n]
        slots = {chain.base + int(r % chain.M) for r in rows}
        poses = {chain.base + int(r - chain.M) for r in rows if r >= chain.M}
        return slots, poses

    def _reorder_by_time(self, old: list[int]) -> None:
        groups = gtsam.KeyGroupMap()
        keys = gtsam.KeyList()
        for key in old:
            groups.insert2(key, 0)
            keys.push_back(key)
        for i, (_, ks) in enumerate(self._states):
            for key in ks:
                groups.insert2(key, i + 1)
                keys.push_back(key)
        params = gtsam.ISAM2UpdateParams()
        params.constrainedKeys = groups
        params.extraReelimKeys = keys
        self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), params)

    def calculateEstimate(self) -> gtsam.Values:  # noqa: N802 - GTSAM's name
        return self.isam.calculateEstimate()

    def calculateEstimatePose3(self, key: int) -> gtsam.Pose3:  # noqa: N802
        return self.isam.calculateEstimatePose3(key)

    def calculateEstimateVector(self, key: int) -> np.ndarray:  # noqa: N802
        return self.isam.calculateEstimateVector(key)

    def marginalCovariance(self, key: int) -> np.ndarray:  # noqa: N802
        """Marginal covariance of ``key``; the oldest pose from :class:`InformationChain` when it is kept."""
        chain = self.chain
        if chain is not None and chain.valid and chain.M and key == chain.keys[0][0]:
            cov = chain.oldest_covariance()
            if cov is not None:
                return cov
        return self.isam.marginalCovariance(key)

    def getFactors(self) -> gtsam.NonlinearFactorGraph:  # noqa: N802
        return self.isam.getFactorsUnsafe()

    def getLinearizationPoint(self) -> gtsam.Values:  # noqa: N802
        return self.isam.getLinearizationPoint()

    def getISAM2Result(self):  # noqa: N802 - not kept; the window never needs it
        raise NotImplementedError("ChainWindow does not keep the ISAM2Result")

    @property
    def window_keys(self) -> list[int]:
        """Keys of the states in the window, oldest first."""
        return [key for _, ks in self._states for key in ks]
