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
that :class:`~graphmocap.engine.fixed_lag.tracker.FixedLagTracker` uses (``update(graph, values, timestamps)``,
``calculateEstimate*``, ``marginalCovariance``), so either can sit under the tracker.

The lagged covariance comes from :class:`~graphmocap.engine.fixed_lag.information.InformationChain`, the same
linear system kept in information form beside ISAM2 (``track_information``).
"""

from __future__ import annotations

import time
from collections import deque

import gtsam
import numpy as np

from graphmocap.engine.chain import chain_marginal_covariances
from graphmocap.engine.fixed_lag.information import InformationChain

__all__ = ["ChainWindow", "InformationChain", "chain_marginal_covariances"]

_X_CHR = ord("x")
#: keys of the two newest states (X, V each): the most that new factors of the chain touch
_NEWEST_TWO_STATES_KEYS = 4


class ChainWindow:
    """Sliding window of ``(pose, velocity)`` states in ``gtsam.ISAM2``, ordered by time.

    Parameters
    ----------
    lag_s : float
        States whose timestamp is older than the newest timestamp minus ``lag_s`` are marginalised
        after each update (the rule of ``IncrementalFixedLagSmoother``).
    params : gtsam.ISAM2Params
    track_information : keep the :class:`InformationChain` mirror (the lagged covariance)
    states_hint : states the window holds at most (the mirror's initial capacity; it grows if needed)
    """

    def __init__(
        self,
        lag_s: float,
        params: gtsam.ISAM2Params,
        track_information: bool = False,
        states_hint: int = 64,
    ) -> None:
        self.lag_s = float(lag_s)
        self.isam = gtsam.ISAM2(params)
        self._states: deque[tuple[float, tuple[int, ...]]] = deque()  # (timestamp, keys), oldest first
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
        if graph is None:
            self.last_result = self.isam.update()
            if chain is not None:
                self._relinearize_all(chain)
            return
        self.last_result = self.isam.update(graph, values, list(factors_to_remove or []))
        t0 = time.perf_counter()
        if chain is not None:
            theta = self.isam.getLinearizationPoint()
            # the states ISAM2 re-linearised in this update (before the new state enters the mirror)
            relin, relin_poses = self._relinearized_slots(chain, theta)
            new = [key for key in (timestamps or {}) if key not in chain.slot_of]
            if len(new) == 2:
                xk, vk = new if new[0] >> 56 == _X_CHR else new[::-1]  # (a Symbol's character: its top byte)
                # a new variable's linearisation point is the value it was inserted with
                chain.add_state(xk, vk, values.atPose3(xk).matrix(), values.atVector(vk), timestamps[xk])
            elif new:
                chain.valid = False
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
            if self.chain is not None and self.chain.valid:
                # that re-elimination is an ISAM2 update: the states it re-linearised must move in the mirror too
                self._relinearize_all(self.chain)
            self.isam.marginalizeLeaves(leaves)
        chain = self.chain
        if chain is not None and chain.valid:
            t0 = time.perf_counter()
            for _ in range(len(old) // 2):
                chain.marginalise_oldest()
            self.information_seconds += time.perf_counter() - t0

    def _relinearize_all(self, chain: InformationChain) -> None:
        """Re-linearise every slot of the mirror at ISAM2's θ (after an update without new states)."""
        t0 = time.perf_counter()
        chain.relinearize(set(range(chain.base, chain.base + chain.M)), self.isam.getLinearizationPoint())
        self.information_seconds += time.perf_counter() - t0

    def _relinearized_slots(self, chain: InformationChain, theta: gtsam.Values) -> tuple[set[int], set[int]]:
        """Slots whose linearisation point ISAM2 moved in the last update, and those among them whose pose moved.

        Called after the update, before the new state enters the mirror. ISAM2 reports ``|markedKeys|``: the
        new factors' keys — the new state's and at most the previous newest state's (the chain's rule) —
        plus every re-linearised key with the keys of its clique and of the cliques above it, up to the root
        (which holds the previous newest state). More than those 4 keys means a state below the newest was
        re-linearised: every slot's point is compared with θ. Otherwise only the newest slot can have been,
        and its point alone is compared (a few µs instead of the whole window).
        """
        marked = self.last_result.getVariablesRelinearized()  # |markedKeys|; 0 when ISAM2 skipped the check
        if chain.M == 0 or marked == 0:
            return set(), set()
        slots: set[int] = set()
        poses: set[int] = set()
        for j in range(0 if marked > _NEWEST_TWO_STATES_KEYS else chain.M - 1, chain.M):
            s = (chain.start + j) % chain.cap
            x_key, v_key = chain.keys[j]
            # (bytes equality: exact, and far cheaper than np.array_equal on a 4×4)
            pose_moved = theta.atPose3(x_key).matrix().tobytes() != chain.pose[s].tobytes()
            if pose_moved or theta.atVector(v_key).tobytes() != chain.vel[s].tobytes():
                slots.add(chain.base + j)
                if pose_moved:
                    poses.add(chain.base + j)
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
