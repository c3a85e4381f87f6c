"""The data's plane noise (plane_sigma_scale) and robust batch convergence (graduated, line search)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

import graphmocap.engine.batch.problem as batch
from graphmocap.core.crlb import frame_bounds
from graphmocap.core.metrics import crlb_ratios, summarize
from graphmocap.engine.batch import gauss_newton_run, graduates, track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import track_fixed_lag
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.init import init_pass
from graphmocap.engine.noise import plane_sigma_scale, variance_of_unit_weight
from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.sim import ring_rig, simulate, tool_4
from graphmocap.tools.compare import realtime_track


def _ring_take(noise_px: float, sigma_px: float | None, seed: int = 5, frames: int = 150):
    spec = {"name": "t", "rate_hz": 120.0, "frames": frames, "noise_px": noise_px, "sigma_px": sigma_px}
    return simulate(spec, np.random.default_rng(seed), rig=ring_rig(8), bodies=[tool_4()])


def _scale(take, cfg: SmootherConfig) -> tuple[float, float]:
    frames = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    ip = init_pass(frames, cfg)
    s2, _ = variance_of_unit_weight(frames, ip.inits, ip.ok)
    return float(np.sqrt(s2)), plane_sigma_scale(cfg, frames, ip.inits, ip.ok)


def test_variance_of_unit_weight_reads_the_noise_of_the_readings():
    cfg = SmootherConfig(q_rotation=1.0, q_translation=0.1)
    s, scale = _scale(_ring_take(0.1, None), cfg)  # declared = actual
    assert s == pytest.approx(1.0, abs=0.05) and scale == 1.0
    s, scale = _scale(_ring_take(0.1, 0.15), cfg)  # declared 1.5x: inside the band, left as declared
    assert s == pytest.approx(1 / 1.5, rel=0.05) and scale == 1.0
    s, scale = _scale(_ring_take(0.1, 0.4), cfg)  # declared 4x the actual noise
    assert s == pytest.approx(0.25, rel=0.05) and scale == s
    s, scale = _scale(_ring_take(0.0, 0.1), cfg)  # exact readings: the floor
    assert s < 1e-6 and scale == 1e-7
    assert plane_sigma_scale(SmootherConfig(plane_sigma_scale=0.5), *_frames_init(_ring_take(0.1, None))) == 0.5
    with pytest.raises(ValueError, match="plane_sigma_scale"):
        SmootherConfig(plane_sigma_scale="sometimes")
    with pytest.raises(ValueError, match="plane_sigma_scale"):
        SmootherConfig(plane_sigma_scale=0.0)


def _frames_init(take):
    cfg = SmootherConfig(q_rotation=1.0, q_translation=0.1)
    frames = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    ip = init_pass(frames, cfg)
    return frames, ip.inits, ip.ok


def test_exact_readings_make_the_zero_latency_pose_exact():
    """Readings exact but declared at 0.1 px: with the declared noise the motion prior pulls the newest state
    off the frame's own (exact) solve; with the noise the data show it no longer does."""
    take = _ring_take(0.0, 0.1, frames=120)
    truth = take.truth["tool"]
    rmse = {}
    for scale in ("auto", 1.0):
        res = track_fixed_lag(take, SmootherConfig(plane_sigma_scale=scale, covariance=False))
        rmse[scale] = summarize(realtime_track(res.tracks["tool"]), truth)["rmse_translation_mm"]
        assert res.info["plane_sigma_scale"]["tool"] == (1e-7 if scale == "auto" else 1.0)
    assert rmse["auto"] < 1e-9 < 1e-5 < rmse[1.0]  # mm


def test_graduated_auto_only_for_bounded_loss_kernels():
    assert [graduates(SmootherConfig(kernel=k)) for k in ("none", "huber", "cauchy", "tukey", "geman_mcclure")] == [
        False,
        False,
        False,
        True,
        True,
    ]
    assert graduates(SmootherConfig(kernel="cauchy", graduated=True))
    assert not graduates(SmootherConfig(kernel="tukey", graduated=False))
    with pytest.raises(ValueError, match="graduated"):
        SmootherConfig(graduated="sometimes")


@pytest.fixture(scope="module")
def strobed_take():
    """Two seconds of the shipped strobed Optotrak-bar scenario (3 cameras, 4 markers one after another), at
    70 Hz and with faster motion (about 1 m/s): a marker measured last sits 10 mm further on."""
    sc = load_scenario("scenarios/optotrak_strobed.yaml")
    sc["duration_s"], sc["rate_hz"] = 2.0, 70.0
    sc["motion"]["params"]["freq_hz"] = [0.6, 1.5]
    return simulate_scenario(sc)


def test_bounded_kernels_converge_on_a_strobed_take(strobed_take):
    """Tukey judged against a start that its planes contradict discards good planes (weight exactly 0) and
    stalls at the cap in a poor minimum; from the Huber optimum (``graduated: auto``) the bounded-loss kernels
    converge by the rule, within 20 % of the Gaussian optimum on this clean take (at 3σ their Gaussian
    efficiency is 77 % (Tukey) and 91 % (Geman-McClure): 1.14x and 1.05x the RMSE per plane)."""
    take = strobed_take
    rmse = {}
    for kernel, graduated in (("none", "auto"), ("tukey", "auto"), ("geman_mcclure", "auto"), ("tukey", False)):
        # (the robust stage itself: without data snooping's least squares, which makes every kernel's output the
        # kernel-none one on this clean take)
        cfg = SmootherConfig(kernel=kernel, graduated=graduated, covariance=False, final_least_squares=False)
        res = track_batch(take, cfg)
        rmse[kernel, graduated] = summarize(res.tracks["tool"], take.truth["tool"])["rmse_translation_mm"]
        if graduated == "auto":
            assert res.info["converged"]["tool"], (kernel, res.info["iterations"])
    base = rmse["none", "auto"]
    assert rmse["tukey", "auto"] < 1.2 * base and rmse["geman_mcclure", "auto"] < 1.2 * base
    assert rmse["tukey", False] > 1.3 * rmse["tukey", "auto"]


def test_line_search_lengthens_the_steps_of_linear_convergence():
    """A Geman-McClure location fit whose residuals reach the kernel's threshold: the reweighted steps fall
    short by a near-constant factor (linear convergence); the doubled steps reach the same optimum in well
    under half the iterations."""
    rng = np.random.default_rng(3)
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.GemanMcClure.Create(1.0), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    )
    for p in rng.normal(0.0, 1.0, (30, 3)):
        graph.add(gtsam.PriorFactorPoint3(1, p, noise))
    values = gtsam.Values()
    values.insert(1, np.array([0.5, -0.5, 0.3]))
    out, it, _, converged = gauss_newton_run(graph, values, max_iterations=200, tolerance=1e-12)
    keep = batch.MAX_STEP_EXPANSION
    try:
        batch.MAX_STEP_EXPANSION = 1.0  # no expansion: plain reweighted least squares
        out_plain, it_plain, _, conv_plain = gauss_newton_run(graph, values, max_iterations=200, tolerance=1e-12)
    finally:
        batch.MAX_STEP_EXPANSION = keep
    assert converged and conv_plain and 2 * it < it_plain
    np.testing.assert_allclose(out.atPoint3(1), out_plain.atPoint3(1), atol=1e-5)


def test_strobed_planes_of_the_last_frame_keep_their_timing():
    """The last frame's late markers sit on the WNOA interpolation towards a tail state (the motion prior
    alone carries it): put on the frame's own pose they dragged it to 7x its bound on ``optotrak_strobed``
    with the Gaussian loss. The tail state has no row of its own; the last frame keeps its covariance."""
    sc = load_scenario("scenarios/optotrak_strobed.yaml")
    sc["duration_s"] = 1.0
    take = simulate_scenario(sc)
    res = track_batch(take, SmootherConfig(kernel="none"))
    track = res.tracks["tool"]
    bound = frame_bounds(take, "tool")["translation_m"]
    r = crlb_ratios(track, take.truth["tool"], bound)
    assert track.n_frames == take.n_frames and np.isfinite(r[-1]) and r[-1] < 3.0
    assert np.all(np.isfinite(track.std[-1])) and np.all(track.std[-1] > 0)
