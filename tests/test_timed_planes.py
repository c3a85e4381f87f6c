"""Timed planes on the compressed path (issue 21): graphmocap.engine.timed against the exact WNOA path."""

from __future__ import annotations

import dataclasses
import json

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X

from graphmocap.core.metrics import summarize
from graphmocap.engine.batch import track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import track_fixed_lag
from graphmocap.engine.frames import FramePlanes
from graphmocap.engine.timed import (
    _timed_system,
    compensate_points,
    compensated_frame,
    se3_exp,
    timed_factor,
)
from graphmocap.factors.kernels import curvature, kernel_split
from graphmocap.io.scenario import ScenarioError, load_scenario, simulate_scenario
from graphmocap.perframe.robust import KERNEL_IDS


def test_se3_exp_is_gtsams_expmap():
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-9, 1e-4, 0.3, 2.5):
        xi = rng.normal(size=6) * scale
        assert np.abs(se3_exp(xi) - gtsam.Pose3.Expmap(xi).matrix()).max() < 1e-13


def _random_frame(rng, n_markers=6, n_planes_per=8, dt=1 / 300, irregular=False):
    """A frame at t = 0.1 s: pose T, twist ϖ, planes through markers at T·Exp(δϖ)·X (noise-free)."""
    T = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    w = np.concatenate([rng.normal(size=3) * 3.0, rng.normal(size=3) * 0.8])  # rad/s, m/s
    pts, nrm, off, tms = [], [], [], []
    Xb = rng.uniform(-0.15, 0.15, (n_markers, 3))
    for j in range(n_markers):
        for _ in range(n_planes_per):
            d = rng.uniform(0, dt) if irregular else j * dt / n_markers
            p = (T.matrix() @ gtsam.Pose3.Expmap(d * w).matrix() @ np.append(Xb[j], 1.0))[:3]
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            pts.append(Xb[j])
            nrm.append(n)
            off.append(n @ p)
            tms.append(0.1 + d)
    N = len(off)
    fp = FramePlanes(
        3, 0.1, np.array(nrm), np.array(off), np.array(pts), np.full(N, 1e-4), np.zeros(N, int),
        np.repeat(np.arange(n_markers), n_planes_per), np.array(tms),
    )  # fmt: skip
    return fp, T, w


@pytest.mark.parametrize("irregular", [False, True])
def test_composed_planes_lie_on_the_frame_pose(irregular):
    # constant twist: moving every timed marker along ϖ puts every plane through the frame's own pose (1e-12 m)
    fp, T, w = _random_frame(np.random.default_rng(1), irregular=irregular)
    assert fp.strobed
    fc = compensated_frame(fp, w)
    assert not fc.strobed and np.all(fc.times == fp.time)
    r = np.einsum("ij,ij->i", fc.normals, fc.points @ T.rotation().matrix().T + T.translation()) - fc.offsets
    assert np.abs(r).max() < 1e-12
    # the whole-take kernel: a frame without a twist keeps its planes and their times; ϖ_{k+1} = ϖ_k is the same
    n = fp.n
    pts, tms = compensate_points(
        np.vstack([fp.points, fp.points]), np.concatenate([fp.times, fp.times + 1.0]), np.array([0, n, 2 * n]),
        np.array([0.1, 1.1]), np.vstack([w, w]), np.vstack([w, w]), np.array([True, False]),
    )  # fmt: skip
    assert np.array_equal(pts[:n], fc.points) and np.array_equal(tms[:n], fc.times)
    assert np.array_equal(pts[n:], fp.points) and np.array_equal(tms[n:], fp.times + 1.0)


def _u_model(fp, T, w0, w1, dt, use_next):
    """Whitened residuals on T(τ) = T·Exp(ξ(δ)), ξ(δ) = δ ϖ_k + δ²/(2Δt)(ϖ_{k+1} − ϖ_k), numpy + gtsam."""
    out = np.empty(fp.n)
    for i in range(fp.n):
        d = fp.times[i] - fp.time
        acc = d * d / (2 * dt) if use_next else 0.0
        M = T.matrix() @ gtsam.Pose3.Expmap(d * w0 + acc * (w1 - w0)).matrix()
        out[i] = (fp.normals[i] @ (M[:3, :3] @ fp.points[i] + M[:3, 3]) - fp.offsets[i]) / fp.sigmas[i]
    return out


def _numerical_jacobian(fp, T, w0, w1, dt, use_next, h=1e-6, h_w=1e-3):
    """(N, 18) central differences on the manifold: T·Exp(ε e_j), ϖ_k + ε e_j, ϖ_{k+1} + ε e_j (ε = h for the
    pose; h_w for the twists, which move the pose by only δ·h_w: a step that keeps the round-off small)."""
    J = np.zeros((fp.n, 18))
    for j in range(18 if use_next else 12):
        e = np.zeros(6)
        e[j % 6] = h if j < 6 else h_w
        if j < 6:
            up = _u_model(fp, T.compose(gtsam.Pose3.Expmap(e)), w0, w1, dt, use_next)
            dn = _u_model(fp, T.compose(gtsam.Pose3.Expmap(-e)), w0, w1, dt, use_next)
        elif j < 12:
            up = _u_model(fp, T, w0 + e, w1, dt, use_next)
            dn = _u_model(fp, T, w0 - e, w1, dt, use_next)
        else:
            up = _u_model(fp, T, w0, w1 + e, dt, use_next)
            dn = _u_model(fp, T, w0, w1 - e, dt, use_next)
        J[:, j] = (up - dn) / (2 * e[j % 6])
    return J


def _system(fp, T, w0, w1, dt, use_next, kernel="none", kp=3.0, irls=False):
    H, g = np.empty((18, 18)), np.empty(18)
    M = T.matrix()
    rho = _timed_system(
        fp.normals, fp.offsets, fp.points, fp.sigmas, fp.times - fp.time, np.ascontiguousarray(M[:3, :3]),
        np.ascontiguousarray(M[:3, 3]), w0, w1, dt, use_next, KERNEL_IDS[kernel], kp, irls, H, g,
    )  # fmt: skip
    return rho, H, g


@pytest.mark.parametrize("use_next", [False, True])
@pytest.mark.parametrize("point", ["generic", "at_rest"])
def test_timed_system_matches_numerical_jacobians(use_next, point):
    rng = np.random.default_rng(2)
    fp, T, w = _random_frame(rng)
    dt = 1 / 300
    if point == "at_rest":  # degenerate: no motion (ξ = 0, the exponential's series branch)
        w0 = w1 = np.zeros(6)
    else:
        w0, w1 = w, w + rng.normal(size=6) * 0.5
    T_off = T.compose(gtsam.Pose3.Expmap(rng.normal(size=6) * 1e-4))  # off the planes: nonzero residuals
    J = _numerical_jacobian(fp, T_off, w0, w1, dt, use_next)
    u = _u_model(fp, T_off, w0, w1, dt, use_next)
    rho, H, g = _system(fp, T_off, w0, w1, dt, use_next)
    assert rho == pytest.approx(0.5 * np.sum(u**2), rel=1e-9)
    # the pose block is exact; the twist blocks take the right Jacobian of ξ as I (|ξ| ≈ δ|ϖ| ≤ 0.04 here):
    # relative error ~|ξ|/2 — exact at rest
    tol_w = 1e-6 if point == "at_rest" else 3e-2
    Hn, gn = J.T @ J, J.T @ u
    scale = np.sqrt(np.outer(np.diag(Hn), np.diag(Hn))) + 1e-300
    assert np.abs(H[:6, :6] - Hn[:6, :6]).max() / np.abs(Hn[:6, :6]).max() < 1e-6
    m = 18 if use_next else 12
    assert np.abs((H[:m, :m] - Hn[:m, :m]) / scale[:m, :m]).max() < tol_w
    assert np.abs(g[:6] - gn[:6]).max() < 1e-6 * np.abs(J[:, :6]).sum(axis=0).max() * np.abs(u).max()
    assert np.abs(g[:m] - gn[:m]).max() / np.abs(gn[:m]).max() < tol_w
    if not use_next:
        assert not H[12:].any() and not g[12:].any()


def test_timed_system_robust_weights():
    # Cauchy: H = Σ ρ″ JJᵀ (clipped at 0) or Σ w JJᵀ (irls), ∇ = Σ w u J, loss Σ ρ(u)
    rng = np.random.default_rng(3)
    fp, T, w = _random_frame(rng)
    fp = dataclasses.replace(fp, offsets=fp.offsets + rng.normal(size=fp.n) * 3e-4)  # residuals of ~3σ
    J = _numerical_jacobian(fp, T, w, w, 1 / 300, False)
    u = _u_model(fp, T, w, w, 1 / 300, False)
    rho_fn, w_fn = kernel_split("cauchy", 3.0)
    curv = np.clip(curvature(u, "cauchy", 3.0), 0.0, None)
    for irls, c in ((False, curv), (True, w_fn(u))):
        rho, H, g = _system(fp, T, w, w, 1 / 300, False, "cauchy", 3.0, irls)
        assert rho == pytest.approx(np.sum(rho_fn(u)), rel=1e-9)
        Hn = (J * c[:, None]).T @ J
        assert np.abs(H[:6, :6] - Hn[:6, :6]).max() / np.abs(Hn[:6, :6]).max() < 1e-6
        assert np.abs(H[:12, :12] - Hn[:12, :12]).max() / np.abs(Hn[:12, :12]).max() < 3e-2
        gn = J.T @ (w_fn(u) * u)
        assert np.abs(g[:12] - gn[:12]).max() / np.abs(gn[:12]).max() < 3e-2


def test_timed_factor_is_the_planes_cost_to_second_order():
    # the LinearContainerFactor's error at its linearisation point is Σρ; moved by (ξ, δϖ) it follows the planes'
    # cost to second order (kernel none: the planes' residuals are nearly linear over 0.1 mrad / 1 mm/s)
    rng = np.random.default_rng(4)
    fp, T, w = _random_frame(rng)
    fp = dataclasses.replace(fp, offsets=fp.offsets + rng.normal(size=fp.n) * 1e-4)
    cfg = SmootherConfig(kernel="none", q_rotation=1.0, q_translation=1.0)
    f = timed_factor(fp.frame, fp, T, w, cfg)
    assert sorted(f.keys()) == sorted([X(3), V(3)])
    at = gtsam.Values()
    at.insert(X(3), T)
    at.insert(V(3), w)
    assert f.error(at) == pytest.approx(0.5 * np.sum(_u_model(fp, T, w, w, 1.0, False) ** 2), rel=1e-9)
    for s in (1e-5, 1e-4):
        xi, dw = rng.normal(size=6) * s, rng.normal(size=6) * s * 10
        moved = gtsam.Values()
        moved.insert(X(3), T.compose(gtsam.Pose3.Expmap(xi)))
        moved.insert(V(3), w + dw)
        true = 0.5 * np.sum(_u_model(fp, T.compose(gtsam.Pose3.Expmap(xi)), w + dw, w, 1.0, False) ** 2)
        assert f.error(moved) == pytest.approx(true, rel=2e-2)


def test_config_and_scenario_switches(tmp_path):
    with pytest.raises(ValueError, match="timed_planes"):
        SmootherConfig(timed_planes="fast")
    assert SmootherConfig().timed_compressed and not SmootherConfig(timed_planes="exact").timed_compressed
    assert not SmootherConfig(compressed_factors=False).timed_compressed
    head = "rig: rigs/ring_24.yaml\nbodies: bodies/plate_6.yaml\nrate_hz: 300\nframes: 10\nmotion: {type: synthetic}\n"
    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(head + "strobe: irregular\n")
    bad.write_text(head + "strobe: sometimes\n")
    assert load_scenario(good)["strobe"] == "irregular"
    with pytest.raises(ScenarioError, match=r"bad\.yaml:6: strobe must be true, false or irregular"):
        load_scenario(bad)


@pytest.fixture(scope="module")
def takes():
    """120 frames of the shipped strobed_24 (24 cameras, 6-marker plate, 144 planes/frame at 300 Hz), its
    irregular and its simultaneous twin (the same motion, rig and noise model)."""
    out = {}
    for timing, value in (("strobed", True), ("irregular", "irregular"), ("simultaneous", False)):
        sc = load_scenario("scenarios/strobed_24.yaml")
        sc["duration_s"], sc["frames"], sc["strobe"] = None, 120, value
        out[timing] = simulate_scenario(sc)
    return out


def test_irregular_takes_time_every_plane_within_its_frame(takes):
    take = takes["irregular"]
    obs = take.observations
    d = obs.time - take.frame_times[obs.frame]
    assert d.min() >= 0.0 and d.max() < 1.0 / take.rate_hz
    assert np.unique(np.round(d, 12)).size > 0.9 * len(obs)  # every plane its own time
    assert take.meta["strobe"] == "irregular"
    strobed = takes["strobed"].observations
    assert np.unique(np.round(strobed.time - take.frame_times[strobed.frame], 12)).size == 6


FIXED_Q = {"q_rotation": 0.3, "q_translation": 0.03}


def test_compressed_path_matches_the_exact_one_on_a_strobed_take(takes):
    """Same answers: the two paths' positions differ by far less than their error (fixed q: the same prior), the
    compressed batch runs in GTSAM's C++ optimiser, and its marginal std agrees with the exact path's."""
    take = takes["strobed"]
    truth = take.truth["plate"]
    for method in ("fixed-lag", "batch"):
        out = {}
        for path in ("exact", "compressed"):
            cfg = SmootherConfig(timed_planes=path, **FIXED_Q)
            res = track_fixed_lag(take, cfg) if method == "fixed-lag" else track_batch(take, cfg)
            out[path] = res
        a, b = out["exact"].tracks["plate"], out["compressed"].tracks["plate"]
        rmse = summarize(a, truth)["rmse_translation_mm"] * 1e-3
        diff = np.sqrt(np.mean((a.position - b.position) ** 2))
        assert diff < 0.25 * rmse, (method, diff, rmse)
        assert summarize(b, truth)["rmse_translation_mm"] < 1.1 * summarize(a, truth)["rmse_translation_mm"]
        inner = slice(10, -10)
        ratio = b.std[inner] / a.std[inner]
        assert np.all(np.abs(np.median(ratio, axis=0) - 1.0) < 0.1), (method, np.median(ratio, axis=0))
        if method == "batch":
            assert out["compressed"].info["solver"]["plate"] == "gtsam-lm"
            assert out["exact"].info["solver"]["plate"] == "python-gn"


def test_fixed_lag_longer_than_the_take_equals_batch_on_timed_planes(takes):
    # the compressed path in both smoothers (fixed-lag: Gaussians formed once at the filter's twist; batch: formed
    # at the starts, re-formed at the solution): measured 4e-6 m apart (the exact path: 9e-6 m)
    take = takes["strobed"]
    cfg = SmootherConfig(
        lag_s=10.0, covariance=False, relinearize_threshold=1e-12, relinearize_threshold_velocity=1e-12,
        tolerance=1e-15, **FIXED_Q,
    )  # fmt: skip
    fl = track_fixed_lag(take, cfg, final_updates=10).tracks["plate"]
    bt = track_batch(take, dataclasses.replace(cfg, final_least_squares=False)).tracks["plate"]
    assert np.abs(fl.position - bt.position).max() < 1e-5


def test_irregular_planes_cost_what_strobed_ones_do_in_accuracy(takes):
    # every plane at its own time: the compressed path tracks it as well as the simultaneous take (same planes)
    for method in ("fixed-lag", "batch"):
        rmse = {}
        for timing in ("irregular", "simultaneous"):
            take = takes[timing]
            cfg = SmootherConfig(**FIXED_Q)
            res = track_fixed_lag(take, cfg) if method == "fixed-lag" else track_batch(take, cfg)
            rmse[timing] = summarize(res.tracks["plate"], take.truth["plate"])["rmse_translation_mm"]
            if method == "batch":
                assert res.info["solver"]["plate"] == "gtsam-lm"
            assert (res.tracks["plate"].status == "solved").all()
        assert rmse["irregular"] < 1.25 * rmse["simultaneous"], (method, rmse)


def test_bench_strobe_reports_both_paths(capsys):
    from graphmocap.cli.main import main

    assert main(["bench", "--method", "batch", "--strobe", "--irregular", "--frames", "40", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    got = [(r["timing"], r["timed_planes"]) for r in rep["runs"]]
    assert got == [
        ("simultaneous", "compressed"),
        ("strobed", "exact"),
        ("strobed", "compressed"),
        ("irregular", "compressed"),
    ]
    assert all(r["rmse_translation_mm"] < 0.1 for r in rep["runs"]) and rep["planes_per_frame"] == 144
    assert [r["solver"] for r in rep["runs"]] == ["gtsam-lm", "python-gn", "gtsam-lm", "gtsam-lm"]
    assert main(["bench", "--method", "fixed-lag", "--irregular"]) == 2
    assert main(["bench", "--method", "baseline", "--strobe"]) == 2


def test_lagged_covariance_of_composed_frames_is_gtsams_marginal(takes):
    # the covariance mirror takes a composed frame's Gaussian with its known (12, 12) information: the lagged
    # covariance stays gtsam.Marginals of the window's graph (1e-9), and the mirror stays on
    from graphmocap.engine.fixed_lag import FixedLagTracker
    from graphmocap.engine.frames import BodyFrames

    take = takes["strobed"]
    frames = BodyFrames(take, take.bodies[0])
    tracker = FixedLagTracker(SmootherConfig(covariance=True, **FIXED_Q), rate_hz=300.0)
    checked = 0
    for k in range(70):
        est = tracker.push(frames[k])
        if est.lagged_frame is not None and k % 5 == 0:
            window = tracker.smoother
            ref = gtsam.Marginals(window.getFactors(), window.getLinearizationPoint()).marginalCovariance(
                X(est.lagged_frame)
            )
            assert window.chain.valid
            np.testing.assert_allclose(est.lagged_covariance, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
            checked += 1
    assert checked >= 5 and len(tracker._timed_frames) > 0  # (composed frames were pushed)


def _start_twists_reference(inits, ok, jumps, times):
    """The former Python loop of ``start_twists`` (GTSAM's ``Pose3.Logmap``), the reference of the compiled one."""
    n = len(inits)
    fd = [None] * n
    for k in range(n - 1):
        if ok[k] and ok[k + 1] and not jumps[k + 1]:
            fd[k] = gtsam.Pose3.Logmap(inits[k].between(inits[k + 1])) / (times[k + 1] - times[k])
    w, have = np.zeros((n, 6)), np.zeros(n, bool)
    for k in range(n):
        rates = [r for r in (fd[k - 1] if k > 0 else None, fd[k]) if r is not None]
        if rates:
            w[k], have[k] = np.mean(rates, axis=0), True
    return w, have


@pytest.mark.crossimpl
def test_compiled_start_twists_equal_gtsams_logmap():
    from graphmocap.engine.init import InitPass
    from graphmocap.engine.timed import start_twists

    rng = np.random.default_rng(21)
    n = 40
    times = np.cumsum(rng.uniform(2e-3, 4e-3, n))
    inits, pose = [], gtsam.Pose3()
    for k in range(n):
        # generic rotation steps, one of them near π (the log's branch), one exactly zero (at rest)
        step = rng.normal(0, 0.3, 6) if k not in (7, 8) else (np.r_[3.1, 0.2, 0.1, 0, 0, 0] if k == 7 else np.zeros(6))
        pose = pose.compose(gtsam.Pose3.Expmap(step))
        inits.append(pose)
    ok = rng.uniform(size=n) > 0.2
    ok[6:10] = True
    jumps = np.zeros(n, bool)
    jumps[25] = True
    init = InitPass(inits, ok, np.zeros(n, int), jumps)
    w, have = start_twists(init, times)
    w_ref, have_ref = _start_twists_reference(inits, ok, jumps, times)
    np.testing.assert_array_equal(have, have_ref)
    assert not have[~ok].any() and (w[~have] == 0).all()
    # two implementations of SE(3)'s log: equal to rounding (scaled by the twist's size)
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-9 * np.abs(w_ref).max())


@pytest.mark.crossimpl
def test_newton_decrement_is_the_gauss_newton_steps_decrease():
    from graphmocap.engine.batch.problem import newton_decrement

    # a linear graph (vector priors): the Gauss–Newton step reaches the optimum, ½χ²(0) − ½χ²(δ) = ½ Σ ‖x − μ‖²_Σ⁻¹
    rng = np.random.default_rng(3)
    graph, values, expected = gtsam.NonlinearFactorGraph(), gtsam.Values(), 0.0
    for k in range(5):
        mu, x, s = rng.normal(size=6), rng.normal(size=6), rng.uniform(0.5, 2.0, 6)
        graph.add(gtsam.PriorFactorVector(V(k), mu, gtsam.noiseModel.Diagonal.Sigmas(s)))
        values.insert(V(k), x)
        expected += 0.5 * np.sum(((x - mu) / s) ** 2)
    decrease, delta = newton_decrement(graph, values)
    assert decrease == pytest.approx(expected, rel=1e-12)
    assert graph.error(values.retract(delta)) == pytest.approx(0.0, abs=1e-20)
    assert newton_decrement(graph, values.retract(delta))[0] == pytest.approx(0.0, abs=1e-20)


def test_batch_reform_test_skips_the_second_solve_only_at_the_optimum(takes, monkeypatch):
    """The batch on timed Gaussians: one Gauss–Newton step at the start's Gaussians, re-formed at that solution, and
    more steps (then LM) only while the re-formed graph's Gauss–Newton step predicts a decrease above the solvers'
    convergence rules (CONVERGED_CHI2, or ``tolerance`` × the error). Where the test passes, the answer is the one
    LM reaches when the test is forced to fail. One re-form where its first step is within TIMED_REFORM_MOVED."""
    import graphmocap.engine.batch.problem as problem

    take = takes["strobed"]
    for tol in (1e-7, 1e-5):  # (the default, and one under which 120 frames' re-form passes the first test)
        cfg = SmootherConfig(tolerance=tol, **FIXED_Q)
        split: dict = {}
        fast = track_batch(take, cfg, timings=split)
        rule = max(problem.CONVERGED_CHI2, tol * fast.info["final_error"]["plate"])
        first_passed = split["timed_reform_decrease"] <= rule
        assert (split.get("timed_reform_converged") == 1) != ("timed_reform_solved_again" in split)
        assert not first_passed or (split["timed_reform_gn_steps"] == 1 and split["timed_reform_converged"] == 1)
        assert fast.info["converged"]["plate"]
        assert split["timed_reforms"] == 1 and split["timed_reform_decrease"] <= problem.TIMED_REFORM_MOVED
    assert first_passed, split  # (tolerance 1e-5: converged at the first test)
    real = problem.newton_decrement
    monkeypatch.setattr(problem, "newton_decrement", lambda g, v: (np.inf, real(g, v)[1]))
    forced_split: dict = {}
    forced = track_batch(take, cfg, timings=forced_split)
    # (every test fails: LM after each re-form, and the re-forms repeat up to TIMED_REFORMS, the solution never
    # counting as settled)
    assert forced_split.get("timed_reform_solved_again") == problem.TIMED_REFORMS
    assert forced_split["timed_reforms"] == problem.TIMED_REFORMS
    a, b = fast.tracks["plate"], forced.tracks["plate"]
    rmse = summarize(b, take.truth["plate"])["rmse_translation_mm"] * 1e-3
    # (measured 4e-12 m; the old graph kept instead of the swap: 6.7e-7 m, 4.6 % of the RMSE)
    assert np.abs(a.position - b.position).max() < 1e-3 * rmse, (np.abs(a.position - b.position).max(), rmse)


def test_reformed_factors_swapped_in_place_equal_a_rebuilt_graph(takes):
    from graphmocap.engine.batch.problem import build_batch_problem, with_reformed
    from graphmocap.engine.frames import BodyFrames
    from graphmocap.engine.init import init_pass
    from graphmocap.engine.timed import reform, timed_start

    take = takes["strobed"]
    cfg = SmootherConfig(**FIXED_Q)
    raw = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    frames, ip = timed_start(raw, init_pass(raw, cfg), cfg)
    prob = build_batch_problem(frames, cfg, ip)
    values = prob.initial
    frames2, ip2 = reform(raw, ip, values, prob.first, prob.last, cfg)
    rebuilt = build_batch_problem(frames2, cfg, ip2)
    swapped = with_reformed(prob, ip, ip2)
    assert swapped is not None and swapped.graph.size() == rebuilt.graph.size()
    # the same factor objects in the same places: the same error (one summation, the same order)
    assert swapped.graph.error(values) == pytest.approx(rebuilt.graph.error(values), rel=1e-12)
    # a frame that changed path (here: one factor gone) cannot be swapped in place
    gone = dataclasses.replace(ip2, compressed=[None if k == 5 else c for k, c in enumerate(ip2.compressed)])
    assert with_reformed(prob, ip, gone) is None
