"""The fast engine paths: compiled robust start, ISAM2 chain window, lagged and batch covariances, switches."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _tolerance import EPS, assert_close

from graphmocap.engine.batch import batch_marginals, build_batch_problem, gtsam_optimize, track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagTracker
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import V, X
from graphmocap.factors.compressed import frame_information, robust_frame_optimum
from graphmocap.perframe.robust import FrameStart
from graphmocap.sim.ring import ring_take

Q = {"q_rotation": 0.5, "q_translation": 0.05}


@pytest.fixture(scope="module")
def ring():
    return ring_take(12, 6, 160, np.random.default_rng(4), rate_hz=300.0)


def _frames_with_gap(take, gap=range(70, 82)):
    """The take's frames, with the planes of ``gap`` removed (the motion prior carries those)."""
    frames = BodyFrames(take, take.bodies[0])
    out = []
    for k in range(take.n_frames):
        fp = frames[k]
        out.append(fp.subset(np.zeros(fp.n, bool)) if k in gap else fp)
    return out


def _covariance_tracker(threshold: float | None) -> FixedLagTracker:
    """A tracker with the lagged covariance; ``threshold``: both re-linearisation thresholds (None: defaults)."""
    thresholds = (
        {} if threshold is None else {"relinearize_threshold": threshold, "relinearize_threshold_velocity": threshold}
    )
    return FixedLagTracker(SmootherConfig(covariance=True, **thresholds, **Q), rate_hz=300.0)


def _assert_mirror_follows_isam(window) -> None:
    """Every state's linearisation point in the covariance mirror is ISAM2's (a missed re-linearisation breaks it)."""
    chain, theta = window.chain, window.getLinearizationPoint()
    for j, (x_key, v_key) in enumerate(chain.keys):
        s = (chain.start + j) % chain.cap
        assert np.array_equal(chain.pose[s], theta.atPose3(x_key).matrix())
        assert np.array_equal(chain.vel[s], theta.atVector(v_key))


def _assert_lagged_is_gtsam_marginal(est, window) -> None:
    """The lagged covariance equals ``gtsam.Marginals`` of the window's graph, to 1e-9."""
    ref = gtsam.Marginals(window.getFactors(), window.getLinearizationPoint()).marginalCovariance(X(est.lagged_frame))
    assert window.chain.valid
    np.testing.assert_allclose(est.lagged_covariance, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


@pytest.mark.crossimpl
@pytest.mark.parametrize("kernel", ["cauchy", "huber", "tukey", "geman_mcclure", "none"])
def test_compiled_refine_matches_numpy_reference(kernel):
    rng = np.random.default_rng(2)
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    pts = rng.normal(size=(6, 3))[np.arange(90) % 6] * 0.06
    n = rng.normal(size=(90, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    s = np.full(90, 1e-4)
    M = pose.matrix()
    d = np.einsum("ij,ij->i", n, pts @ M[:3, :3].T + M[:3, 3]) + s * rng.normal(size=90)
    d[:5] += 40 * s[:5]  # wrong IDs
    start = pose.compose(gtsam.Pose3.Expmap(rng.normal(size=6) * 2e-5))
    fs = FrameStart(kernel, 3.0)
    S = start.matrix()
    conv, n_in, cond = fs.refine(n, d, pts, s, S[:3, :3].copy(), S[:3, 3].copy())
    ref, _, ref_conv = robust_frame_optimum(start, n, d, pts, s, kernel, 3.0, tolerance=1e-13)
    assert conv and ref_conv
    assert np.abs(fs.t - ref.translation()).max() < 1e-9
    assert np.abs(fs.R - ref.rotation().matrix()).max() < 1e-9
    H = frame_information(ref, n, d, pts, s, kernel, 3.0)
    np.testing.assert_allclose(fs.H, H, rtol=1e-6, atol=1e-6 * np.abs(H).max())
    assert cond == pytest.approx(np.linalg.cond(H), rel=1e-6)
    assert n_in == 85 or kernel == "none"


@pytest.mark.crossimpl
@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy", "tukey", "geman_mcclure"])
def test_compiled_plane_diagnostics_match_numpy(kernel):
    """The recorder's per-frame diagnostics (used, flagged, residual RMS, mask) from the compiled pass equal
    the numpy definition, with wrong IDs that every robust kernel flags (and ``none`` flags nothing)."""
    from graphmocap.factors.kernels import weight
    from graphmocap.perframe.robust import KERNEL_IDS, plane_diagnostics

    rng = np.random.default_rng(5)
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    pts = rng.normal(size=(6, 3))[np.arange(72) % 6] * 0.06
    n = rng.normal(size=(72, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    s = rng.uniform(0.5e-4, 2e-4, 72)
    M = pose.matrix()
    d = np.einsum("ij,ij->i", n, pts @ M[:3, :3].T + M[:3, 3]) + s * rng.normal(size=72)
    d[:7] += 40 * s[:7]  # wrong IDs
    r = np.einsum("ij,ij->i", n, pts @ M[:3, :3].T + M[:3, 3]) - d
    flagged_ref = weight(r / s, kernel, 3.0) < 0.1
    flagged = np.empty(72, np.bool_)
    used, n_flagged, rms = plane_diagnostics(n, d, pts, s, M[:3, :3], M[:3, 3], KERNEL_IDS[kernel], 3.0, 0.1, flagged)
    assert np.array_equal(flagged, flagged_ref)
    assert (used, n_flagged) == (int((~flagged_ref).sum()), int(flagged_ref.sum()))
    if kernel == "none":
        assert n_flagged == 0
    else:  # the wrong IDs are flagged (tukey at k = 3 also flags a few noisy planes beyond 3 σ)
        assert flagged[:7].all() and n_flagged >= 7
    assert rms == pytest.approx(np.sqrt(np.mean(r[~flagged_ref] ** 2)), rel=1e-12)


@pytest.mark.crossimpl
@pytest.mark.parametrize("threshold", [None, 1e-2, 1e-4], ids=["default", "newest-relinearising", "relinearising"])
def test_lagged_covariance_matches_gtsam_marginals(ring, threshold, monkeypatch):
    """The information-form mirror gives ISAM2's own marginal of the lagged pose, also across a gap.

    With small re-linearisation thresholds ISAM2 re-linearises states all along the window on most
    updates (1e-2: now and then the newest alone, which ISAM2's count of marked keys does not reveal):
    the mirror must find every one of them (:meth:`ChainWindow._relinearized_slots`).
    """
    from graphmocap.engine.fixed_lag import InformationChain

    relinearized = []
    original = InformationChain.relinearize

    def counting(self, slots, theta, poses=None):
        relinearized.append((len(slots), min(slots) - self.base < self.M - 3))  # (how many, one deep inside)
        return original(self, slots, theta, poses)

    monkeypatch.setattr(InformationChain, "relinearize", counting)
    tracker = _covariance_tracker(threshold)
    checked = 0
    for fp in _frames_with_gap(ring):
        est = tracker.push(fp)
        _assert_mirror_follows_isam(tracker.smoother)
        if est.lagged_frame is None or est.lagged_frame % 7:
            continue
        _assert_lagged_is_gtsam_marginal(est, tracker.smoother)
        checked += 1
    assert checked >= 15
    if threshold is not None:
        assert len(relinearized) > 100 and any(deep for _, deep in relinearized)


class _RefusingLeaves:
    """An ISAM2 whose ``marginalizeLeaves`` refuses every ``every``-th call once (as after a batch step that
    reordered the tree), so that :class:`ChainWindow` takes its re-elimination fallback."""

    def __init__(self, isam, every: int) -> None:
        self._isam, self._every, self._calls, self.refused = isam, every, 0, 0

    def __getattr__(self, name):
        return getattr(self._isam, name)

    def marginalizeLeaves(self, leaves):  # noqa: N802 - GTSAM's name
        self._calls += 1
        if self._calls % self._every == 0:
            self.refused += 1
            raise RuntimeError("refused (test)")
        return self._isam.marginalizeLeaves(leaves)


def test_lagged_covariance_after_the_reelimination_fallback(ring):
    """When ``marginalizeLeaves`` refuses and the window re-eliminates in time order first (an ISAM2 update that
    may re-linearise states), the mirror follows: same linearisation points as ISAM2, same marginal."""
    tracker = _covariance_tracker(1e-4)
    checked = 0
    for fp in _frames_with_gap(ring):
        window = tracker.smoother
        if not isinstance(window.isam, _RefusingLeaves):
            window.isam = _RefusingLeaves(window.isam, every=5)
        est = tracker.push(fp)
        _assert_mirror_follows_isam(window)
        if est.lagged_frame is None or est.lagged_frame % 7:
            continue
        _assert_lagged_is_gtsam_marginal(est, window)
        checked += 1
    assert checked >= 15 and tracker.smoother.isam.refused >= 20


def test_chain_window_reeliminates_only_the_top(ring):
    """The time-ordered chain re-eliminates the top of the window; IFLS grows to ISAM2's whole-window batch step."""
    frames = BodyFrames(ring, ring.bodies[0])
    counts = {}
    for chain in (True, False):
        tracker = FixedLagTracker(SmootherConfig(covariance=False, chain_window=chain, **Q), rate_hz=300.0)
        counts[chain] = []
        for k in range(ring.n_frames):
            tracker.push(frames[k])
            result = tracker.smoother.last_result if chain else tracker.smoother.getISAM2Result()
            if k > 40:
                counts[chain].append(result.getVariablesReeliminated())
    window_variables = 2 * (tracker.lag_frames + 1)
    # (a velocity re-linearised a few frames back re-eliminates the path from it to the root: still a
    # fraction of the window, never ISAM2's batch step)
    assert max(counts[True]) < 0.65 * window_variables and np.mean(counts[True]) < 16
    assert max(counts[False]) >= 0.65 * window_variables  # ISAM2's batch step: every factor re-linearised


@pytest.mark.crossimpl
def test_batch_chain_marginals_match_gtsam(ring):
    for compressed in (True, False):
        cfg = SmootherConfig(compressed_factors=compressed, **Q)
        problem = build_batch_problem(BodyFrames(ring, ring.bodies[0]), cfg)
        values, _, _, _ = gtsam_optimize(problem.graph, problem.initial)
        cov = batch_marginals(problem, values, ring.n_frames)
        m = gtsam.Marginals(problem.graph, values)
        for k in (0, 1, 57, ring.n_frames - 1):
            ref = m.marginalCovariance(X(k))
            np.testing.assert_allclose(cov[k], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_compression_switch(ring):
    frames = BodyFrames(ring, ring.bodies[0])
    on = build_batch_problem(frames, SmootherConfig(**Q))
    off = build_batch_problem(frames, SmootherConfig(compressed_factors=False, **Q))
    assert on.custom_factors == 0  # every frame of this take is well determined: all built-in factors
    assert off.custom_factors == ring.n_frames  # the old path: a stacked CustomFactor per frame
    res_on = track_batch(ring, SmootherConfig(covariance=False, **Q))
    res_off = track_batch(ring, SmootherConfig(covariance=False, compressed_factors=False, **Q))
    assert res_on.info["solver"]["body"] == "gtsam-lm" and res_off.info["solver"]["body"] == "python-gn"
    gap = np.abs(res_on.tracks["body"].position - res_off.tracks["body"].position).max()
    assert gap < 2e-6  # first-order equal: far below the 15 µm error of either
    _ = V  # (keys of the velocity states are part of the chain above)


@pytest.mark.crossimpl
def test_compiled_pose_row_matches_rotmat_to_quat():
    """``pose_to_row``'s compiled quaternion is ``rotmat_to_quat``'s (the same kernel, ``core.geometry.quat_into``:
    exact) and GTSAM's ``toQuaternion`` (sign rule qw >= 0) to rounding (4 eps), on random rotations and on the
    half-turns of every branch."""
    from graphmocap.core.geometry import rotmat_to_quat
    from graphmocap.engine.graph import pose_to_row

    rng = np.random.default_rng(11)
    rots = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    rots += [gtsam.Rot3.Expmap(rng.normal(size=3) * rng.uniform(0.0, 3.14)).matrix() for _ in range(500)]
    for R in rots:
        t = rng.normal(size=3)
        row = pose_to_row(gtsam.Pose3(gtsam.Rot3(R), t))
        np.testing.assert_array_equal(row[:3], t)
        np.testing.assert_array_equal(row[3:], rotmat_to_quat(R))  # one kernel behind both: exact
        q = gtsam.Rot3(R).toQuaternion()
        ref = np.array([q.x(), q.y(), q.z(), q.w()])
        # Eigen's conversion, re-implemented: ≤ 4 roundings of O(1) values per component in each, 2·4u = 4 eps
        assert_close(row[3:], -ref if ref[3] < 0 else ref, atol=4 * EPS, what="quaternion vs Rot3.toQuaternion")
        assert row[6] >= 0.0


@pytest.mark.parametrize("threshold", [None, 1e-2], ids=["default", "relinearising"])
def test_stacked_oldest_marginal_equals_the_backward_recursion(ring, threshold, monkeypatch):
    """The oldest marginal from the forward conditionals and the two stacks of their maps equals one backward
    Schur recursion over the whole window, on every frame: across the stacks' refills, a gap, and (small
    thresholds) re-linearised states deep in the window, which rebuild both stacks."""
    from graphmocap.engine.fixed_lag import InformationChain

    events = {"refill": 0, "rebuild": 0}
    marginalise, query = InformationChain.marginalise_oldest, InformationChain.oldest_covariance

    def counting_marginalise(self):
        events["refill"] += self.fe == 0 and self.be > 0
        return marginalise(self)

    def counting_query(self):
        events["rebuild"] += self.fwd < self.fe
        return query(self)

    monkeypatch.setattr(InformationChain, "marginalise_oldest", counting_marginalise)
    monkeypatch.setattr(InformationChain, "oldest_covariance", counting_query)
    tracker = _covariance_tracker(threshold)
    compared = 0
    for fp in _frames_with_gap(ring):
        est = tracker.push(fp)
        chain = tracker.smoother.chain
        if est.lagged_covariance is None or not chain.valid:
            continue
        ref = chain.oldest_covariance_by_recursion()
        np.testing.assert_allclose(est.lagged_covariance, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
        compared += 1
    assert compared > 100 and events["refill"] >= 3
    if threshold is not None:
        assert events["rebuild"] >= 1
