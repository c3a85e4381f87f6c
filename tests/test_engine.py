"""Factor-graph engine: fixed-lag and batch smoothers (simulate-then-recover, equivalence between modes)."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from graphmocap.core.geometry import quat_to_rotmat, rotation_angle
from graphmocap.core.model import Observations
from graphmocap.engine.batch import build_batch_problem, gauss_newton, track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagTracker, track_fixed_lag
from graphmocap.engine.frames import BodyFrames
from graphmocap.sim import document_rig, plate_6, simulate


class ConstantTwist:
    """``T(t) = T0·Exp(t·ξ)``: the motion under which the WNOA prior has zero residual."""

    def __init__(self, center: np.ndarray, twist: np.ndarray) -> None:
        self.T0 = gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.asarray(center, float))
        self.twist = np.asarray(twist, float)

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = [self.T0.compose(gtsam.Pose3.Expmap(t * self.twist)) for t in times]
        return np.array([p.translation() for p in T]), np.array([p.rotation().matrix() for p in T])


def errors(track, truth):
    v = track.status != "failed"
    dt = np.linalg.norm(track.position[v] - truth[v, :3], axis=1)
    R1, R2 = quat_to_rotmat(track.quat[v]), quat_to_rotmat(truth[v, 3:])
    return dt, rotation_angle(np.swapaxes(R1, 1, 2) @ R2)


def make_take(frames=120, noise_px=0.1, seed=0, motion=None, **spec):
    rig = document_rig()
    base = {"rate_hz": 300, "frames": frames, "noise_px": noise_px, "seed": seed}
    base.update(spec)
    return simulate(base, np.random.default_rng(seed), rig=rig, bodies=[plate_6()], motion=motion)


@pytest.fixture(scope="module")
def rig_center():
    from graphmocap.sim import rig_volume_center

    return rig_volume_center(document_rig())


def test_noise_free_constant_twist_recovered_to_1e9(rig_center):
    # spins through 2.2 rad over the take: the relative parameterisation of the init must cope
    motion = ConstantTwist(rig_center, [0.4, -0.3, 5.0, 0.2, -0.1, 0.05])
    take = make_take(frames=130, noise_px=0.0, sigma_px=0.1, motion=motion)
    cfg = SmootherConfig(lag_s=0.05, covariance=False)
    truth = take.truth["plate"]
    for result in (track_batch(take, cfg), track_fixed_lag(take, cfg)):
        dt, dr = errors(result.tracks["plate"], truth)
        assert (result.tracks["plate"].status != "failed").all()
        assert dt.max() < 1e-9, (result.method, dt.max())
        assert dr.max() < 1e-9, (result.method, dr.max())


def test_fixed_lag_with_lag_longer_than_take_equals_batch():
    take = make_take(frames=90, seed=3)
    # iSAM2 only relinearises variables that moved more than the threshold; with full relinearisation
    # and a few closing iterations it reaches the batch optimum (the default 0.01 leaves ~1e-6 m)
    cfg = SmootherConfig(
        lag_s=10.0, covariance=False, relinearize_threshold=1e-12, relinearize_threshold_velocity=1e-12, tolerance=1e-15
    )
    fl = track_fixed_lag(take, cfg, final_updates=10).tracks["plate"]
    # (the same cost function: the robust one, without batch's final least-squares stage, which fixed-lag lacks)
    bt = track_batch(take, dataclasses.replace(cfg, final_least_squares=False)).tracks["plate"]
    assert np.abs(fl.position - bt.position).max() < 1e-8
    dq = np.minimum(np.abs(fl.quat - bt.quat).max(axis=1), np.abs(fl.quat + bt.quat).max(axis=1))
    assert dq.max() < 1e-8


def test_batch_reaches_gtsam_levenberg_marquardt_optimum():
    take = make_take(frames=60, seed=5, wrong_id_rate=0.05)
    cfg = SmootherConfig(covariance=False, q_rotation=0.5, q_translation=0.05)
    problem = build_batch_problem(BodyFrames(take, take.bodies[0]), cfg)
    ours, _, err = gauss_newton(problem.graph, problem.initial, 50, 1e-12)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(200)
    lm = gtsam.LevenbergMarquardtOptimizer(problem.graph, problem.initial, params).optimize()
    assert err <= problem.graph.error(lm) * (1 + 1e-9)
    for k in range(problem.first, problem.last + 1):
        a, b = ours.atPose3(gtsam.symbol("x", k)), lm.atPose3(gtsam.symbol("x", k))
        assert np.abs(gtsam.Pose3.Logmap(a.between(b))).max() < 1e-7


def test_smoothers_beat_noise_and_flag_wrong_ids():
    take = make_take(frames=300, seed=7, wrong_id_rate=0.1)
    cfg = SmootherConfig(covariance=False)
    truth = take.truth["plate"]
    wrong = set(take.meta["wrong_id_rows"])
    obs = take.observations
    injected = {(int(obs.frame[i]), int(obs.camera[i]), int(obs.marker[i])) for i in wrong}
    for result in (track_batch(take, cfg), track_fixed_lag(take, cfg)):
        track = result.tracks["plate"]
        dt, _ = errors(track, truth)
        sig = np.median(obs.sigma)
        assert np.sqrt(np.mean(dt**2)) < 5 * sig, result.method  # far below one wrong-ID plane's pull
        flagged = set(track.flagged)
        # a wrong ID that lands close to its plane by chance cannot be told apart; most must be caught
        recall = len(flagged & injected) / len(injected)
        precision = len(flagged & injected) / max(len(flagged), 1)
        assert recall > 0.9, (result.method, recall)
        assert precision > 0.95, (result.method, precision)


def _drop_frames(take, frames_to_empty):
    keep = ~np.isin(take.observations.frame, frames_to_empty)
    return dataclasses.replace(take, observations=take.observations.select(keep))


def _thin_frames(take, frames_to_thin, n_keep):
    obs = take.observations
    mask = np.ones(len(obs), bool)
    for k in frames_to_thin:
        rows = np.flatnonzero(obs.frame == k)
        mask[rows[n_keep:]] = False
    return dataclasses.replace(take, observations=obs.select(mask))


def test_empty_frames_and_underdetermined_start_run_clean():
    take = make_take(frames=150, seed=11)
    take = _drop_frames(take, np.r_[60:75])  # 50 ms without any plane
    take = _thin_frames(take, range(0, 10), 3)  # first frames: 3 planes only
    cfg = SmootherConfig(covariance=True)
    truth = take.truth["plate"]
    for result in (track_batch(take, cfg), track_fixed_lag(take, cfg)):
        tr = result.tracks["plate"]
        assert tr.n_frames == take.n_frames
        assert set(tr.status[60:75]) == {"predicted"}
        assert (tr.status[10:] != "failed").all()
        dt, _ = errors(tr, truth)
        assert np.isfinite(dt).all()
        # the motion prior bridges 50 ms of nothing to within a few millimetres
        assert dt.max() < 5e-3, (result.method, dt.max())
    # the batch smoother also carries the thin first frames (backwards from the first fix)
    assert (track_batch(take, cfg).tracks["plate"].status != "failed").all()


def test_push_returns_filtered_and_lagged_with_covariance():
    take = make_take(frames=40, seed=2)
    cfg = SmootherConfig(lag_s=0.02, realtime_covariance=True, q_rotation=0.5, q_translation=0.05)
    tracker = FixedLagTracker(cfg, take.rate_hz)
    frames = BodyFrames(take, take.bodies[0])
    lagged = []
    for k in range(take.n_frames):
        est = tracker.push(frames[k])
        assert est.status == "solved"
        assert est.covariance is not None and est.covariance.shape == (6, 6)
        if est.lagged_frame is not None:
            lagged.append(est.lagged_frame)
            assert est.lagged_frame == k - tracker.lag_frames
            c = est.lagged_covariance
            assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0)
    assert lagged == list(range(0, take.n_frames - tracker.lag_frames))
    rest = [k for k, _, _ in tracker.flush()]
    assert rest == list(range(take.n_frames - tracker.lag_frames, take.n_frames))


def test_frames_must_arrive_in_order():
    take = make_take(frames=5, seed=2)
    tracker = FixedLagTracker(SmootherConfig(q_rotation=0.5, q_translation=0.05), take.rate_hz)
    frames = BodyFrames(take, take.bodies[0])
    tracker.push(frames[2])
    with pytest.raises(ValueError, match="in order"):
        tracker.push(frames[1])


def test_take_without_any_planes_fails_every_frame_cleanly():
    take = make_take(frames=20, seed=1)
    take = dataclasses.replace(take, observations=Observations.empty())
    for fn in (track_batch, track_fixed_lag):
        tr = fn(take, SmootherConfig()).tracks["plate"]
        assert tr.n_frames == 20 and (tr.status == "failed").all()


class WnoaMotion:
    """A motion that *is* white noise on acceleration: the body twist ``ξ`` (``[ω, v]``, body frame) is a
    random walk with PSD ``q``, ``Ṫ = T·ξ^``, integrated on a grid ``substeps`` times finer than the frames."""

    def __init__(self, rng, center, q_rot, q_trans, rate_hz, n_frames, substeps=20):
        h = 1.0 / (rate_hz * substeps)
        q = np.array([q_rot] * 3 + [q_trans] * 3)
        T = gtsam.Pose3(gtsam.Rot3.Rz(0.2), np.asarray(center, float))
        xi = np.array([0.0, 0.0, 2.0, 0.1, 0.0, 0.0])
        self.times = np.arange(n_frames * substeps + 1) * h
        ts, Rs = [], []
        for _ in self.times:
            ts.append(T.translation())
            Rs.append(T.rotation().matrix())
            T = T.compose(gtsam.Pose3.Expmap(xi * h))
            xi = xi + np.sqrt(q * h) * rng.standard_normal(6)  # dξ = dW, E[dW dWᵀ] = Q dt
        self._t, self._R = np.array(ts), np.array(Rs)

    def poses(self, times):
        idx = np.rint(np.asarray(times) / (self.times[1] - self.times[0])).astype(int)
        return self._t[idx], self._R[idx]


def test_batch_covariance_is_honest_when_the_motion_is_wnoa(rig_center):
    # NEES = ξᵀΣ⁻¹ξ averages 6 when the model is right: planes with their true sigmas, and a motion that
    # follows the WNOA prior with the configured q. (On a sum-of-sines motion, smoother than any WNOA
    # path, the reported covariance is conservative instead: NEES ≈ 4.)
    from graphmocap.core.metrics import nees

    q_rot, q_trans = 0.5, 0.05
    motion = WnoaMotion(np.random.default_rng(21), rig_center, q_rot, q_trans, 300, 900)
    take = make_take(frames=900, seed=21, motion=motion)
    cfg = SmootherConfig(q_rotation=q_rot, q_translation=q_trans, kernel="none", covariance=True)
    track = track_batch(take, cfg).tracks["plate"]
    e = nees(track, take.truth["plate"])
    assert np.isfinite(e).all()
    assert 5.0 < e.mean() < 7.0, e.mean()


def test_live_tracker_refuses_auto_q():
    with pytest.raises(ValueError, match="numeric q"):
        FixedLagTracker(SmootherConfig(), 300.0)


def test_auto_q_recovers_the_psd_of_a_wnoa_motion(rig_center):
    from graphmocap.engine.init import init_pass
    from graphmocap.engine.qestimate import resolve_q

    q_rot, q_trans = 2.0, 0.2
    motion = WnoaMotion(np.random.default_rng(4), rig_center, q_rot, q_trans, 300, 1500)
    take = make_take(frames=1500, seed=4, motion=motion)
    ip = init_pass(BodyFrames(take, take.bodies[0]), SmootherConfig())
    cfg = resolve_q(SmootherConfig(), take.frame_times, ip.poses(), ip.ok)
    # a random-walk twist sampled 1500 times: the estimate is good to a few tens of percent
    assert q_rot / 1.5 < cfg.q_rotation < q_rot * 1.5, cfg.q_rotation
    assert q_trans / 1.5 < cfg.q_translation < q_trans * 1.5, cfg.q_translation
