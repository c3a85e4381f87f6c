"""The batch smoother's whole-take passes equal their per-frame references: the compiled run of frame starts
(:func:`graphmocap.engine.init.init_pass`) and the one-pass output (:func:`graphmocap.engine.batch.output.record_frames`),
on a take with thin frames, gaps, wrong IDs, strobed frames and a jump of the body."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _tolerance import EPS, assert_close

from graphmocap.core.geometry import rotmat_to_quat
from graphmocap.core.result import BodyTrack
from graphmocap.engine.batch import build_batch_problem, prior_conflicts, solve_problem, track_batch
from graphmocap.engine.batch.output import record_frames
from graphmocap.engine.compress import is_strobed
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames, strobed_frames
from graphmocap.engine.graph import (
    REACQUIRE_FRAMES,
    V,
    X,
    pose_to_row,
    prior_conflict,
    reacquired_plane_factors,
    record_frame,
    strobe_split,
)
from graphmocap.engine.init import init_pass
from graphmocap.engine.noise import variance_of_unit_weight
from graphmocap.factors import plane_residuals
from graphmocap.perframe.start_run import se3_compose_exp, se3_log_between
from graphmocap.sim.bodies import plate_6
from graphmocap.sim.rigs import document_rig
from graphmocap.sim.simulate import simulate

pytestmark = pytest.mark.crossimpl  # every test here compares a compiled whole-take pass with its per-frame reference

Q = {"q_rotation": 0.5, "q_translation": 0.05}
JUMP_AT = 150


@pytest.fixture(scope="module")
def hard_take():
    """240 frames, 40 cameras: ~100 wrong IDs (a frame with one takes the general path), dropout bursts (thin frames and gaps), six strobed frames
    (half their planes measured 1 ms late) and a 0.2 m jump of the body at frame 150."""
    spec = {
        "rate_hz": 300,
        "frames": 240,
        "seed": 3,
        "wrong_id_rate": 0.002,
        "dropouts": {"bursts": 3, "length_s": [0.02, 0.06], "max_planes": [0, 3, 5]},
    }
    take = simulate(spec, np.random.default_rng(3), rig=document_rig(), bodies=[plate_6()])
    obs = take.observations
    counts = np.bincount(obs.frame, minlength=take.n_frames)
    strobed = [k for k in range(20, 140) if counts[k] >= 100][::8][:6]
    for k in strobed:
        rows = np.flatnonzero(obs.frame == k)
        obs.time[rows[rows.size // 2 :]] += 1e-3
    take.meta["strobed_frames"] = strobed
    late = obs.frame >= JUMP_AT
    obs.offset[late] += obs.normal[late] @ np.array([0.2, 0.0, 0.0])  # n·(p + Δ) = d + n·Δ
    return take


@pytest.fixture(scope="module")
def frames(hard_take):
    return BodyFrames(hard_take, hard_take.bodies[0])


def test_take_has_every_kind_of_frame(hard_take, frames):
    counts = frames.counts()
    assert len(hard_take.meta["strobed_frames"]) == 6
    assert (counts < 6).sum() >= 5 and (counts == 0).sum() >= 1  # thin frames and gaps
    assert init_pass(frames, SmootherConfig(**Q)).jumps[JUMP_AT]


@pytest.mark.parametrize("kernel", ["cauchy", "huber"])
def test_compiled_run_equals_per_frame_starts(frames, kernel):
    # (timed_planes exact: the strobed frames take the general path in both; composed by the compiled run
    # (timed_planes compressed) they have no per-frame twin — tests/test_timed_planes.py tests that path)
    cfg = SmootherConfig(kernel=kernel, timed_planes="exact", **Q)
    ref = init_pass(frames, cfg, compiled_run=False)
    new = init_pass(frames, cfg)
    np.testing.assert_array_equal(new.ok, ref.ok)
    np.testing.assert_array_equal(new.jumps, ref.jumps)
    np.testing.assert_array_equal(new.iterations, ref.iterations)
    assert not ref.ok.all() and ref.ok.sum() > 200
    assert ref.compiled_frames == 0 and 100 < new.compiled_frames < ref.ok.sum() - 50  # (the run stops and resumes)
    for p, q in zip(new.inits, ref.inits, strict=True):
        np.testing.assert_allclose(p.matrix(), q.matrix(), rtol=0, atol=1e-12)
    n_comp = 0
    for c, d in zip(new.compressed, ref.compressed, strict=True):
        assert (c is None) == (d is None)
        if c is None:
            continue
        n_comp += 1
        np.testing.assert_allclose(c.pose.matrix(), d.pose.matrix(), rtol=0, atol=1e-12)
        Hc, Hd = c.factor.noiseModel().information(), d.factor.noiseModel().information()
        np.testing.assert_allclose(Hc, Hd, rtol=0, atol=1e-9 * np.abs(Hd).max())
    assert 150 < n_comp <= ref.ok.sum() - 6  # most frames compressed; not the strobed ones
    np.testing.assert_allclose(new.poses(), ref.poses(), rtol=0, atol=1e-12)


def test_one_pass_output_equals_record_frame(hard_take, frames):
    cfg = SmootherConfig(**Q)
    problem = build_batch_problem(frames, cfg)
    values, _, _, _ = solve_problem(problem, problem.initial, cfg)
    ref = BodyTrack.empty("plate", hard_take.frame_times)
    new = BodyTrack.empty("plate", hard_take.frame_times)
    ref.status, new.status = problem.status.copy(), problem.status.copy()
    for k in range(problem.first, problem.last + 1):
        record_frame(ref, k, values.atPose3(X(k)), frames[k], cfg, values.atVector(V(k)))
    record_frames(new, frames, values, problem.first, problem.last, cfg)
    np.testing.assert_array_equal(new.position, ref.position)
    np.testing.assert_array_equal(new.quat, ref.quat)
    np.testing.assert_array_equal(new.planes_used, ref.planes_used)
    np.testing.assert_array_equal(new.planes_rejected, ref.planes_rejected)
    np.testing.assert_array_equal(new.status, ref.status)
    np.testing.assert_array_equal(new.residual_rms_m, ref.residual_rms_m)  # (the same compiled function per frame)
    assert len(ref.flagged) > 50 and new.flagged == ref.flagged  # the wrong IDs, in frame order


# A unit quaternion from Eigen's conversion (Shepperd's branches keep s = √(·) ≥ 1, so no cancellation is amplified):
# each component takes ≤ 4 roundings of O(1) values in each implementation, |Δq| ≤ 2·4u = 4 eps.
QUAT_ATOL = 4 * EPS


def test_quaternions_are_gtsams():
    rng = np.random.default_rng(5)
    poses = [gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3) * s), np.zeros(3)) for s in (0.1, 1.0, 3.0) * 200]
    poses += [gtsam.Pose3(gtsam.Rot3.Rx(np.pi), np.zeros(3)), gtsam.Pose3(gtsam.Rot3.Rz(np.pi - 1e-9), np.zeros(3))]
    R = np.array([p.rotation().matrix() for p in poses])
    ref = np.array([pose_to_row(p)[3:] for p in poses])
    # rotmat_to_quat (the whole-take pass) and pose_to_row run the same compiled kernel (quat_into): exact
    np.testing.assert_array_equal(rotmat_to_quat(R), ref)
    # against GTSAM's own Rot3.toQuaternion (Eigen, compiled elsewhere), sign rule qw >= 0: to rounding
    eig = np.array([[q.x(), q.y(), q.z(), q.w()] for q in (p.rotation().toQuaternion() for p in poses)])
    eig[eig[:, 3] < 0] *= -1.0
    assert_close(rotmat_to_quat(R), eig, atol=QUAT_ATOL, what="quaternions vs Rot3.toQuaternion")
    assert (np.trace(R, axis1=1, axis2=2) <= 0).sum() > 100  # both of Eigen's branches


@pytest.mark.parametrize("scale", [1e-7, 1e-3, 0.3, 2.5])
def test_se3_kernels_match_gtsam(scale):
    rng = np.random.default_rng(6)
    for _ in range(50):
        T0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        xi = rng.normal(size=6) * scale
        M = T0.matrix()
        R, t = np.empty((3, 3)), np.empty(3)
        se3_compose_exp(M[:3, :3].copy(), M[:3, 3].copy(), xi, R, t)
        ref = T0.compose(gtsam.Pose3.Expmap(xi)).matrix()
        np.testing.assert_allclose(R, ref[:3, :3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(t, ref[:3, 3], rtol=0, atol=1e-14)
        out = np.empty(6)
        se3_log_between(M[:3, :3].copy(), M[:3, 3].copy(), ref[:3, :3].copy(), ref[:3, 3].copy(), out)
        np.testing.assert_allclose(out, gtsam.Pose3.Logmap(T0.between(gtsam.Pose3(ref))), rtol=0, atol=1e-13)


@pytest.mark.parametrize("q", [Q, {"q_rotation": 1e-4, "q_translation": 1e-6}])
def test_prior_conflicts_at_once_equal_per_frame(frames, q):
    """batch.prior_conflicts (all frames at once) against graph.prior_conflict frame by frame."""
    cfg = SmootherConfig(**q)
    ip = init_pass(frames, cfg)
    problem = build_batch_problem(frames, cfg, ip)
    values, _, _, _ = solve_problem(problem, problem.initial, cfg)
    ref = np.zeros(frames.n_frames, bool)
    for k in np.flatnonzero(problem.status == "solved"):
        fp = frames[k]
        at, _ = strobe_split(fp)
        if at.sum() >= cfg.min_planes and ip.inits[k] is not None:
            ref[k] = prior_conflict(values.atPose3(X(int(k))), fp.subset(at), ip.inits[k])
    np.testing.assert_array_equal(prior_conflicts(frames, values, problem, cfg, ip), ref)
    assert ref.sum() > (20 if q is not Q else -1)  # the stiff prior: many frames contradict it


def test_batch_whole_take_passes_equal_per_frame_passes(hard_take):
    """track_batch end to end: the compiled run + one-pass output against the per-frame init and output."""
    cfg = SmootherConfig(timed_planes="exact", **Q)  # (see test_compiled_run_equals_per_frame_starts)
    new = track_batch(hard_take, cfg).tracks["plate"]
    ref = track_batch(hard_take, cfg, whole_take_passes=False).tracks["plate"]
    np.testing.assert_array_equal(new.status, ref.status)
    np.testing.assert_array_equal(new.iterations, ref.iterations)
    np.testing.assert_allclose(new.position, ref.position, rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.quat, ref.quat, rtol=0, atol=1e-10)
    np.testing.assert_allclose(new.covariance, ref.covariance, rtol=1e-6, atol=0)
    assert new.flagged == ref.flagged


def test_graph_keeps_stacked_factors_where_the_old_rule_did(frames):
    """Re-acquired frames (fixed, after a frame not fixed among the 3 before) and uncompressed ones keep
    their stacked CustomFactors (the strobed frames two: at the frame time and interpolated)."""
    cfg = SmootherConfig(**Q)
    ip = init_pass(frames, cfg)
    ok, n = ip.ok, frames.n_frames
    reacquired = [bool(ok[k]) and k > 0 and not ok[max(0, k - REACQUIRE_FRAMES) : k].all() for k in range(n)]
    stacked = [k for k in range(n) if reacquired[k] or ip.compressed[k] is None]
    assert sum(reacquired) >= 2
    problem = build_batch_problem(frames, cfg, ip)
    expected = 0
    for k in stacked:
        fp = frames[k]
        at, later = strobe_split(fp)
        if k == n - 1 or not later.any():
            at, later = np.ones(fp.n, bool), np.zeros(fp.n, bool)
        if at.any() and reacquired[k]:
            expected += len(reacquired_plane_factors(X(k), fp.subset(at), ip.inits[k], cfg))
        elif at.any():
            expected += 1
        expected += int(later.any())
    assert problem.custom_factors == expected


def test_strobed_frames_and_unit_weight_at_once_equal_per_frame(hard_take, frames):
    """output.strobed_frames against compress.is_strobed, noise.variance_of_unit_weight against its per-frame sum."""
    strobed = strobed_frames(frames)
    np.testing.assert_array_equal(strobed, [is_strobed(frames[k]) for k in range(frames.n_frames)])
    assert sorted(np.flatnonzero(strobed)) == hard_take.meta["strobed_frames"]
    ip = init_pass(frames, SmootherConfig(**Q))
    num, dof = 0.0, 0
    for k in np.flatnonzero(ip.ok):
        fp = frames[k]
        if ip.inits[k] is None or fp.n <= 6 or not strobe_split(fp)[0].all():
            continue
        u = plane_residuals(ip.inits[k], fp.normals, fp.offsets, fp.points) / fp.sigmas
        inl = np.abs(u) < 5.0
        if inl.sum() > 6:
            num += float(np.sum(u[inl] ** 2))
            dof += int(inl.sum()) - 6
    s2, dof_new = variance_of_unit_weight(frames, ip.inits, ip.ok)
    assert dof_new == dof > 20000
    assert s2 == pytest.approx(num / dof, rel=1e-12)
