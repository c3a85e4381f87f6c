"""Gaps and re-acquisition: bridging, zero-latency extrapolation, re-acquired planes, batch convergence flag,
and the accuracy targets of issue #11 on a short take of the hard (fast-spinning) scenario."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphmocap.core.crlb import frame_bounds
from graphmocap.core.metrics import crlb_ratios, pose_errors
from graphmocap.core.result import TrackResult
from graphmocap.engine.batch import gauss_newton_run, track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import track_fixed_lag
from graphmocap.engine.frames import FramePlanes
from graphmocap.engine.gaps import GapExtrapolator, bridge_gap, fix_rates
from graphmocap.engine.graph import reacquired_plane_factors
from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.sim import SampledMotion, ring_rig, simulate, tool_4
from graphmocap.tools.compare import realtime_track
from graphmocap.tools.track import convergence_warnings, run_method

W = np.array([0.3, -0.5, 18.0])  # rad/s: about 1030 deg/s, mostly about z
A = np.array([0.4, -1.0, 0.3])  # m/s², world


def _pose(t: float) -> gtsam.Pose3:
    """Constant world angular velocity W and constant world acceleration A."""
    R = gtsam.Rot3.Expmap(W * t)
    p = np.array([0.1, 0.2, 1.0]) + np.array([0.6, 0.3, -0.2]) * t + 0.5 * A * t * t
    return gtsam.Pose3(R, p)


def _angle(a: gtsam.Pose3, b: gtsam.Pose3) -> float:
    return float(np.linalg.norm(gtsam.Rot3.Logmap(a.rotation().between(b.rotation()))))


def test_bridge_gap_keeps_the_turns_the_geodesic_loses():
    dt = 1 / 120
    times = np.arange(60) * dt  # fixes at frames 0, 1 and 40, 41; the gap 2..39 spans > one full turn
    poses = [_pose(t) for t in times]
    ok = np.zeros(60, bool)
    ok[[0, 1, 40, 41]] = True
    known = [p if o else None for p, o in zip(poses, ok, strict=True)]
    ra, rb = fix_rates(known, ok, times, 1, -1), fix_rates(known, ok, times, 40, +1)
    assert ra is not None and fix_rates(known, ok, times, 40, -1) is None and fix_rates(known, ok, times, 2, -1) is None
    bridged = bridge_gap(times[2:40], known[1], known[40], ra, rb, times[1], times[40])
    xi = gtsam.Pose3.Logmap(known[1].between(known[40]))
    geodesic = [known[1].compose(gtsam.Pose3.Expmap(xi * (k - 1) / 39)) for k in range(2, 40)]
    rot_bridge = max(_angle(b, poses[k]) for b, k in zip(bridged, range(2, 40), strict=True))
    rot_geo = max(_angle(g, poses[k]) for g, k in zip(geodesic, range(2, 40), strict=True))
    assert np.degrees(rot_bridge) < 5.0 < 90.0 < np.degrees(rot_geo)
    tr = max(
        np.linalg.norm(b.translation() - poses[k].translation()) for b, k in zip(bridged, range(2, 40), strict=True)
    )
    assert tr < 1e-3  # cubic Hermite between the fixes with their velocities


def test_gap_extrapolator_is_exact_for_constant_acceleration_and_spin():
    gx = GapExtrapolator(window_s=0.1)
    assert gx.predict(0.0) is None
    dt = 1 / 300
    for k in range(40):
        t = k * dt
        gx.add_fix(t, _pose(t), np.zeros(6))  # the filter's twist is not needed with enough fixes
    t_end = 39 * dt
    for lead in (0.02, 0.1):
        p = gx.predict(t_end + lead)
        assert np.linalg.norm(p.translation() - _pose(t_end + lead).translation()) < 1e-9
        assert _angle(p, _pose(t_end + lead)) < 1e-9
    gx.clear()
    assert gx.predict(1.0) is None and gx.last_fix_time is None


def _frame(rng: np.random.Generator, pose: gtsam.Pose3, n: int = 30, sigma: float = 1e-4) -> FramePlanes:
    X = rng.uniform(-0.1, 0.1, (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    p = np.array([pose.transformFrom(x) for x in X])
    d = np.einsum("ij,ij->i", nrm, p) + sigma * rng.standard_normal(n)
    return FramePlanes(0, 0.0, nrm, d, X, np.full(n, sigma), np.arange(n), np.arange(n), np.zeros(n))


def test_reacquired_planes_are_gaussian_inliers_and_robust_outliers():
    rng = np.random.default_rng(3)
    pose = _pose(0.2)
    fp = _frame(rng, pose)
    fp.offsets[:3] += 0.01  # three wrong planes, 100 sigmas off
    cfg = SmootherConfig(q_rotation=1.0, q_translation=1.0)
    f_in, f_out = reacquired_plane_factors(1, fp, pose, cfg)
    values = gtsam.Values()
    values.insert(1, pose.compose(gtsam.Pose3.Expmap(np.r_[0, 0, 0, 5e-3, 0, 0])))  # 5 mm off
    # the inliers keep their full quadratic pull however far the pose moves; the outliers' pull saturates
    plain = reacquired_plane_factors(1, fp, pose, SmootherConfig(q_rotation=1.0, q_translation=1.0, kernel="none"))
    assert len(plain) == 2 and f_in.error(values) == pytest.approx(plain[0].error(values), rel=1e-12)
    assert f_out.error(values) < 0.05 * plain[1].error(values)
    # a consistent frame: one Gaussian factor
    assert len(reacquired_plane_factors(1, _frame(rng, pose), pose, cfg)) == 1


def test_gauss_newton_run_reports_the_cap():
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(1, _pose(0.0), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    values = gtsam.Values()
    values.insert(1, _pose(0.3))
    _, it, _, converged = gauss_newton_run(graph, values, max_iterations=1, tolerance=1e-12)
    assert it == 1 and not converged
    out, it, _, converged = gauss_newton_run(graph, values, max_iterations=20, tolerance=1e-12)
    assert converged and it < 20 and out.atPose3(1).equals(_pose(0.0), 1e-9)
    res = TrackResult("batch", {}, info={"iterations": {"a": 20, "b": 4}, "converged": {"a": False, "b": True}})
    (line,) = convergence_warnings(res)
    assert "'a'" in line and "20 iterations" in line


@pytest.fixture(scope="module")
def spin_take():
    """Four seconds of the shipped fast-spinning scenario (1080 deg/s, LED cones, 5-40 frame gaps)."""
    sc = load_scenario("scenarios/spin_fast.yaml")
    sc["duration_s"] = 4.0
    sc["dropouts"] = dict(sc["dropouts"], bursts=4)
    return simulate_scenario(sc)


def _ratios(take, track):
    bound = frame_bounds(take, "tool")["translation_m"]
    r = crlb_ratios(track, take.truth["tool"], bound)
    return r[np.isfinite(r)]


def test_smoothers_stay_near_the_bound_after_gaps(spin_take):
    take = spin_take
    under = (np.array(take.meta["planes_per_frame"]["tool"]) < 6) | (
        np.array(take.meta["markers_per_frame"]["tool"]) < 3
    )
    after = np.flatnonzero(under[:-1] & ~under[1:]) + 1
    assert len(after) >= 5  # the take has re-acquisitions
    cfg = SmootherConfig(covariance=False)
    for res in (track_batch(take, cfg), track_fixed_lag(take, cfg)):
        r = _ratios(take, res.tracks["tool"])
        assert r.size > 0.7 * take.n_frames
        assert r.max() <= 20.0, res.method  # every frame its own planes bound
        assert np.mean(r > 5.0) <= 0.001, res.method
    assert res.info.get("converged") is None or all(res.info["converged"].values())


def test_baseline_reacquires_and_realtime_output_beats_it_in_gaps(spin_take):
    take = spin_take
    base = run_method(take, "baseline").tracks["tool"]
    r = crlb_ratios(base, take.truth["tool"], frame_bounds(take, "tool")["translation_m"])
    assert np.nanmax(r[base.status == "solved"]) <= 20.0
    te_base, _ = pose_errors(np.hstack([base.position, base.quat]), take.truth["tool"])
    assert np.nanmax(te_base) < 0.5  # extrapolation through the gaps does not run away
    rt = realtime_track(run_method(take, "fixed-lag").tracks["tool"])
    te_rt, _ = pose_errors(np.hstack([rt.position, rt.quat]), take.truth["tool"])
    ok = rt.status != "failed"
    assert np.sqrt(np.mean(te_rt[ok] ** 2)) <= np.sqrt(np.nanmean(te_base[base.status != "failed"] ** 2))


def test_fixed_lag_lagged_output_is_no_worse_than_zero_latency_in_gaps(spin_take):
    """Gap frames that leave the window before two frames with planes reached them keep their zero-latency pose
    (the world-frame fit), not the motion prior's screw extrapolation, which curls the spinning tool's travel
    (on this take: gap-frame RMSE 7.6 mm lagged against 5.3 mm zero-latency before; 2.5 mm lagged now)."""
    take = spin_take
    fl = track_fixed_lag(take, SmootherConfig(covariance=False)).tracks["tool"]
    rt = realtime_track(fl)
    none = np.array(take.meta["planes_per_frame"]["tool"]) == 0
    assert none.sum() >= 20  # the take has gaps without any plane
    te_fl, _ = pose_errors(np.hstack([fl.position, fl.quat]), take.truth["tool"])
    te_rt, _ = pose_errors(np.hstack([rt.position, rt.quat]), take.truth["tool"])
    assert np.all(np.isfinite(te_fl[none])) and np.all(np.isfinite(te_rt[none]))
    assert np.sqrt(np.mean(te_fl[none] ** 2)) < np.sqrt(np.mean(te_rt[none] ** 2))
    assert np.sqrt(np.mean(te_fl**2)) < np.sqrt(np.mean(te_rt**2))
    # the frames that left on the zero-latency pose: the first frames of each gap, exactly that pose
    same = np.all(np.abs(fl.position - rt.position) < 1e-12, axis=1) & none
    assert same.sum() >= 5


def test_prior_conflicts_flags_a_frame_its_own_planes_contradict(spin_take):
    from graphmocap.engine.batch import build_batch_problem, prior_conflicts
    from graphmocap.engine.frames import BodyFrames
    from graphmocap.engine.graph import X
    from graphmocap.engine.init import init_pass

    cfg = SmootherConfig(q_rotation=1.0, q_translation=1.0)
    frames = BodyFrames(spin_take, spin_take.bodies[0])
    ip = init_pass(frames, cfg)
    problem = build_batch_problem(frames, cfg, ip)
    values = gtsam.Values(problem.initial)  # the per-frame solutions: no conflict anywhere
    assert not prior_conflicts(frames, values, problem, cfg, ip).any()
    k = int(np.flatnonzero(problem.status == "solved")[50])
    values.update(X(k), values.atPose3(X(k)).compose(gtsam.Pose3.Expmap(np.r_[0, 0, 0, 2e-3, 0, 0])))  # 2 mm off
    assert np.flatnonzero(prior_conflicts(frames, values, problem, cfg, ip)).tolist() == [k]


def test_strobe_compensated_points_put_each_marker_at_the_frame_time():
    from graphmocap.engine.graph import strobe_compensated

    rng = np.random.default_rng(4)
    twist = np.array([0.5, -2.0, 6.0, 0.3, 0.1, -0.4])  # body twist [ω, v]
    pose = _pose(0.1)
    fp = _frame(rng, pose, n=12, sigma=1e-9)
    times = np.repeat([0.0, 1e-3, 2e-3], 4)  # three strobe slots
    # the planes were measured at pose·Exp(τ ξ): rebuild their offsets at those poses
    later = [pose.compose(gtsam.Pose3.Expmap(twist * tau)) for tau in times]
    d = np.array([n @ p.transformFrom(x) for n, p, x in zip(fp.normals, later, fp.points, strict=True)])
    strobed = FramePlanes(0, 0.0, fp.normals, d, fp.points, fp.sigmas, fp.cameras, fp.markers, times)
    comp = strobe_compensated(strobed, twist)
    r = np.einsum("ij,ij->i", comp.normals, np.array([pose.transformFrom(x) for x in comp.points])) - comp.offsets
    assert np.max(np.abs(r)) < 1e-12  # every plane is a plane of the pose at the frame time
    np.testing.assert_array_equal(comp.points[:4], strobed.points[:4])


def test_fixed_lag_loosens_the_prior_where_the_newest_frame_contradicts_it():
    """A body that stops dead (a step in velocity the motion prior finds implausible): with the adaptive
    prior the frames right after the stop stay near their own bound; without it they are dragged."""
    rng = np.random.default_rng(8)
    take_frames, rate = 120, 120.0
    rig = ring_rig(6)
    t = np.arange(take_frames) / rate
    moving = t < 0.5
    pos = np.array([0.0, 0.0, 1.0]) + np.where(moving, t - 0.5, 0.0)[:, None] * np.array([1.5, 0.0, 0.0])
    R = np.array([gtsam.Rot3.Expmap(np.r_[0, 0, 12.0] * min(x, 0.5)).matrix() for x in t])
    take = simulate(
        {"rate_hz": rate, "frames": take_frames}, rng, rig=rig, bodies=[tool_4()], motion=SampledMotion(t, pos, R)
    )
    bound = frame_bounds(take, "tool")["translation_m"]
    out = {}
    for adaptive in (False, True):
        cfg = SmootherConfig(q_rotation=1.0, q_translation=0.05, adaptive_prior=adaptive, covariance=False)
        tr = track_fixed_lag(take, cfg).tracks["tool"]
        out[adaptive] = np.nanmax(crlb_ratios(tr, take.truth["tool"], bound))
    assert out[True] <= 5.0 < out[False]


def test_fixed_lag_judges_strobed_planes_where_the_graph_puts_them():
    """A strobed frame's planes are diagnosed on the WNOA interpolation to the next state (where the window's
    graph has them), not at the frame pose moved by the zero-latency twist: on a clean strobed take no plane is
    flagged and the residual RMS is that of the same take measured without strobing (1.4× with the twist)."""
    rms = {}
    for strobe in (True, False):
        sc = load_scenario("scenarios/optotrak_strobed.yaml")
        sc["duration_s"], sc["frames"], sc["strobe"] = None, 300, strobe
        take = simulate_scenario(sc, 3)
        track = track_fixed_lag(take, SmootherConfig(q_rotation=0.5, q_translation=0.05)).tracks[take.bodies[0].name]
        inner = slice(5, take.n_frames - 40)  # (frames that left the window with the next state in it)
        assert int(track.planes_rejected[inner].sum()) == 0
        rms[strobe] = np.nanmedian(track.residual_rms_m[inner])
    assert abs(rms[True] / rms[False] - 1.0) < 0.15
