"""Marker smoothers (fixed-lag, batch): the R³ WNOA factors, agreement with GTSAM, recovery, gaps, wrong IDs."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from _points_takes import marker_take, smooth_traj

from graphmocap.factors.wnoa_r3 import (
    HermitePlaneR3Factor,
    PlaneR3Factor,
    WnoaR3Factor,
    hermite_weights,
    plane_r3_jacobian_factor,
    wnoa_r3_jacobian_factor,
    wnoa_r3_transition,
)
from graphmocap.points import PointsConfig, track_points
from graphmocap.points import _kernels as K
from graphmocap.points.smoother import estimate_q


def _values(xs: list[np.ndarray]) -> gtsam.Values:
    v = gtsam.Values()
    for k, x in enumerate(xs):
        v.insert(k, np.asarray(x, float))
    return v


def _check_jacobians(factor, xs: list[np.ndarray], h: float = 1e-6) -> None:
    """Whitened Jacobians of ``factor`` against central differences of its whitened error."""
    lin = factor.linearize(_values(xs))
    A = lin.jacobian()[0]
    cols = []
    for k in range(len(xs)):
        for i in range(6):
            xp = [x.copy() for x in xs]
            xm = [x.copy() for x in xs]
            xp[k][i] += h
            xm[k][i] -= h
            cols.append((factor.whitenedError(_values(xp)) - factor.whitenedError(_values(xm))) / (2 * h))
    num = np.stack(cols, axis=1)
    np.testing.assert_allclose(A, num, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(num).max()))


@pytest.mark.parametrize("case", ["generic", "degenerate"])
def test_wnoa_r3_factor_numerical_jacobian(case):
    rng = np.random.default_rng(0)
    if case == "generic":
        xs, dt, q = [rng.normal(size=6), rng.normal(size=6)], 0.01, 0.7
    else:  # zero states, a very short step (Q nearly singular in position), a tiny PSD
        xs, dt, q = [np.zeros(6), np.zeros(6)], 1e-4, 1e-6
    f = WnoaR3Factor(0, 1, dt, q)
    _check_jacobians(f, xs, h=1e-3 if case == "generic" else 1e-9)
    Phi, Q = wnoa_r3_transition(dt, q)
    e = xs[1] - Phi @ xs[0]
    assert f.error(_values(xs)) == pytest.approx(0.5 * e @ np.linalg.solve(Q, e), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("s", [0.0, 0.37, 1.0])
def test_plane_factors_numerical_jacobian(s):
    rng = np.random.default_rng(1)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 1e-3)
    xi, xj = rng.normal(size=6), rng.normal(size=6)
    _check_jacobians(PlaneR3Factor(0, n, 0.3, noise), [xi])
    _check_jacobians(HermitePlaneR3Factor(0, 1, n, 0.3, s, 0.01, noise), [xi, xj])
    # the Hermite interpolation reproduces its end states and a constant-velocity path exactly
    a = hermite_weights(s, 0.01)
    p0, v = rng.normal(size=3), rng.normal(size=3)
    p_tau = a[0] * p0 + a[1] * v + a[2] * (p0 + 0.01 * v) + a[3] * v
    np.testing.assert_allclose(p_tau, p0 + s * 0.01 * v, atol=1e-14)


def _no_fix(J: int) -> tuple:
    return (0.0, 0.0, 0.0)


def _random_chain(rng, J=25, strobe=True):
    t = np.cumsum(np.r_[0.0, rng.uniform(0.002, 0.006, J - 1)]) if strobe else np.arange(J) * 0.005
    counts = rng.integers(0, 4, J)
    counts[0] = 3
    node = np.repeat(np.arange(J), counts)
    n = rng.normal(size=(len(node), 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.normal(size=len(node)) * 0.1
    s = rng.uniform(1e-4, 5e-4, len(node))
    start = np.searchsorted(node, np.arange(J + 1)).astype(np.int64)
    return t, node, start, n, d, s


def test_kalman_rts_equals_the_gtsam_linear_graph():
    """The filter + RTS smoother is the exact optimum (and marginals) of the linear factor graph."""
    rng = np.random.default_rng(2)
    t, node, start, n, d, s = _random_chain(rng)
    q = 0.8
    x0 = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0])
    P0 = np.diag([1.0] * 3 + [25.0] * 3)
    w = np.ones(len(d))
    xp, Pp, xf, Pf = K.forward_filter(t, start, n, d, s, w, q, x0, P0, K.K_NONE, 3.0, 0, *_no_fix(len(t)))
    C = K.rts_gains(t, q, Pp, Pf)
    xs, Ps = K.rts(xp, Pp, xf, Pf, C)
    # the same model in GTSAM: nonlinear-graph form (for Marginals) and linear form (one elimination)
    graph = gtsam.NonlinearFactorGraph()
    lin = gtsam.GaussianFactorGraph()
    graph.add(gtsam.PriorFactorVector(0, x0, gtsam.noiseModel.Gaussian.Covariance(P0)))
    W0 = np.linalg.cholesky(np.linalg.inv(P0)).T
    lin.add(gtsam.JacobianFactor(0, W0, W0 @ x0, gtsam.noiseModel.Unit.Create(6)))
    for j in range(len(t) - 1):
        graph.add(WnoaR3Factor(j, j + 1, t[j + 1] - t[j], q))
        lin.add(wnoa_r3_jacobian_factor(j, j + 1, t[j + 1] - t[j], q))
    for i in range(len(d)):
        graph.add(PlaneR3Factor(int(node[i]), n[i], d[i], gtsam.noiseModel.Isotropic.Sigma(1, s[i])))
        lin.add(plane_r3_jacobian_factor(int(node[i]), n[i], d[i], s[i]))
    init = _values([np.zeros(6)] * len(t))
    opt = gtsam.GaussNewtonOptimizer(graph, init).optimize()
    sol = lin.optimize()
    marg = gtsam.Marginals(graph, opt)
    for j in range(len(t)):
        ref = opt.atVector(j)
        np.testing.assert_allclose(xs[j], ref, rtol=0, atol=1e-9 * max(1.0, np.abs(ref).max()))
        np.testing.assert_allclose(sol.at(j), ref, rtol=0, atol=1e-9 * max(1.0, np.abs(ref).max()))
        Pr = marg.marginalCovariance(j)
        np.testing.assert_allclose(Ps[j], Pr, rtol=1e-6, atol=1e-9 * np.abs(Pr).max())


def test_fixed_lag_pass_is_the_posterior_given_the_data_so_far():
    rng = np.random.default_rng(3)
    t, node, start, n, d, s = _random_chain(rng, J=15)
    q = 0.5
    x0 = np.zeros(6)
    P0 = np.diag([1.0] * 3 + [25.0] * 3)
    w = np.ones(len(d))
    xp, Pp, xf, Pf = K.forward_filter(t, start, n, d, s, w, q, x0, P0, K.K_NONE, 3.0, 0, *_no_fix(len(t)))
    C = K.rts_gains(t, q, Pp, Pf)
    e = 9
    xo, Po = K.lagged(xp, Pp, xf, Pf, C, np.array([e, e]), np.array([4, e]))
    # the batch smoother over nodes <= e alone
    xp2, Pp2, xf2, Pf2 = K.forward_filter(
        t[: e + 1], start[: e + 2], n, d, s, w, q, x0, P0, K.K_NONE, 3.0, 0, *_no_fix(e + 1)
    )
    xs2, Ps2 = K.rts(xp2, Pp2, xf2, Pf2, K.rts_gains(t[: e + 1], q, Pp2, Pf2))
    np.testing.assert_allclose(xo[0], xs2[4], atol=1e-12)
    np.testing.assert_allclose(Po[0], Ps2[4], atol=1e-12 * np.abs(Ps2[4]).max() + 1e-18)
    np.testing.assert_allclose(xo[1], xf[e], atol=0)


def test_noise_free_constant_velocity_recovers_to_1e_9():
    F = 60
    t = np.arange(F) / 200.0
    p0 = np.array([[0.1, -0.05, 1.1], [-0.1, 0.1, 1.3]])
    v = np.array([[0.3, -0.2, 0.1], [-0.1, 0.25, -0.15]])
    traj = p0[None] + t[:, None, None] * v[None]
    vis = np.ones((F, 2, 8), bool)
    vis[20:30, 0, 2:] = False  # marker 1: two planes only for 10 frames
    take = marker_take(traj, visible=vis, sigma_m=1e-4)
    for method in ("batch", "fixed-lag"):
        res = track_points(take, method, PointsConfig(q=1.0, prior_velocity_sigma=1e3))
        for m in (1, 2):
            tr = res.tracks[m]
            assert np.all(tr.status != "failed")
            err = np.linalg.norm(tr.position - traj[:, m - 1], axis=1)
            assert err.max() < 1e-9, (method, m, err.max())
            if method == "fixed-lag":
                err_rt = np.linalg.norm(tr.extra["realtime_position"] - traj[:, m - 1], axis=1)
                assert err_rt.max() < 1e-9
        assert list(np.unique(res.tracks[1].status[20:30])) == ["predicted"]


def test_two_sensors_for_20_frames_stay_within_the_bound():
    F = 100
    traj = smooth_traj(F, 1, seed=4)
    vis = np.ones((F, 1, 8), bool)
    vis[40:60, 0] = False
    vis[40:60, 0, [0, 3]] = True  # only cameras 0 and 3 see the marker for 20 frames
    take = marker_take(traj, visible=vis, noise_px=0.1, rng=np.random.default_rng(7))
    for method in ("batch", "fixed-lag"):
        tr = track_points(take, method).tracks[1]
        gap = slice(40, 60)
        assert np.all(tr.status[gap] == "predicted") and np.all(tr.planes_used[gap] == 2)
        err = np.linalg.norm(tr.position[gap] - traj[gap, 0], axis=1)
        bound = np.linalg.norm(tr.std[gap], axis=1)  # sqrt(tr Σ) of the reported covariance
        assert np.all(err <= 3.0 * bound), (method, (err / bound).max())  # measured: <= 0.49 bound
        assert err.max() < 1e-3  # measured 0.29 mm (q auto 0.87 (m/s²)²/Hz; bound up to 2.5 mm mid-gap)
        solved = tr.status == "solved"
        assert np.all(solved[:40]) and np.all(solved[60:])


def test_wrong_ids_rejected_by_the_smoothers():
    F = 80
    traj = smooth_traj(F, 2, seed=5)
    vis = np.ones((F, 2, 8), bool)
    vis[30:40, 0, 2:] = False  # marker 1 has 2 planes in frames 30-39 ...
    # ... and in frame 35 camera 5 reports marker 2's plane as marker 1 (a third, wrong plane); more
    # wrong planes in well-seen frames
    wrong = [(35, 5, 2, 1), (10, 2, 2, 1), (50, 4, 2, 1), (60, 1, 1, 2)]
    take = marker_take(traj, visible=vis, noise_px=0.05, rng=np.random.default_rng(8), wrong=wrong)
    for method in ("batch", "fixed-lag"):
        res = track_points(take, method)
        for m in (1, 2):
            tr = res.tracks[m]
            err = np.linalg.norm(tr.position - traj[:, m - 1], axis=1)
            assert err.max() < 5e-4, (method, m, err.max(), int(err.argmax()))
        t1 = res.tracks[1]
        for f in (35, 10, 50):
            assert t1.planes_rejected[f] >= 1, (method, f)
        assert res.tracks[2].planes_rejected[60] >= 1
        assert t1.status[35] == "predicted"


def test_strobed_planes_are_measured_at_their_own_time():
    F, M = 80, 3
    rate = 100.0
    rng = np.random.default_rng(9)
    c = np.array([0.0, 0.0, 1.2])
    a = rng.uniform(0.1, 0.2, (M, 3))
    w = rng.uniform(0.8, 1.5, (M, 3))

    def path(tt):
        return c + a * np.sin(2 * np.pi * w * tt)  # (M, 3)

    traj = np.stack([path(k / rate) for k in range(F)])
    offsets = np.arange(M) / (M * rate)  # marker j measured at t + j Δt / M
    take = marker_take(traj, rate_hz=rate, strobe_offsets_s=offsets, traj_fn=path, sigma_m=1e-5)
    base = track_points(take, "baseline")
    batch = track_points(take, "batch")
    for m in (2, 3):  # markers measured after their frame time
        e_base = np.linalg.norm(base.tracks[m].position - traj[:, m - 1], axis=1)[5:-5]
        e_batch = np.linalg.norm(batch.tracks[m].position - traj[:, m - 1], axis=1)[5:-5]
        assert np.median(e_base) > 1e-3  # the intersection is where the marker was at t + o
        assert e_batch.max() < 1e-4  # the smoother carries it back to the frame time


def test_failed_beyond_max_predicted_s_and_realtime_status():
    F = 200
    traj = smooth_traj(F, 1, seed=6)
    vis = np.zeros((F, 1, 8), bool)
    vis[:20] = True  # seen for 0.1 s, then never again
    take = marker_take(traj, visible=vis, noise_px=0.05, rng=np.random.default_rng(10))
    cfg = PointsConfig(max_predicted_s=0.25, max_predicted_std_m=1.0)
    for method in ("batch", "fixed-lag"):
        tr = track_points(take, method, cfg).tracks[1]
        lost = take.frame_times - take.frame_times[19] > 0.25
        assert np.all(tr.status[lost] == "failed") and np.all(np.isnan(tr.position[lost]))
        assert np.all(tr.status[20:][~lost[20:]] == "predicted")
        assert tr.reason[-1].startswith("more than 0.25 s")
    rt = tr.extra["realtime_status"]
    assert rt[0] == "solved" and np.all(rt[lost] == "failed")
    # the std rule: a prediction more uncertain than max_predicted_std_m is no estimate either
    tr = track_points(take, "batch", PointsConfig(max_predicted_s=0.25, max_predicted_std_m=1e-3)).tracks[1]
    pred = tr.status == "predicted"
    assert pred.any() and np.all(np.max(tr.std[pred], axis=1) <= 1e-3)
    assert (tr.status == "failed").sum() > lost.sum()


def test_q_auto_recovers_the_psd_of_a_wnoa_walk():
    rng = np.random.default_rng(11)
    q, dt, F = 2.0, 1 / 200, 4000
    Phi, Q = wnoa_r3_transition(dt, q)
    L = np.linalg.cholesky(Q)
    x = np.zeros((F, 6))
    for k in range(1, F):
        x[k] = Phi @ x[k - 1] + L @ rng.standard_normal(6)
    pos = x[:, :3] + 1e-6 * rng.standard_normal((F, 3))
    est = estimate_q(np.arange(F) * dt, pos, np.ones(F, bool), 1e-5)
    assert 0.5 * q < est < 2.0 * q


def test_a_one_frame_label_swap_is_rejected():
    """All planes of two markers exchanged in one frame (they agree with each other, not with the motion)."""
    F = 60
    traj = smooth_traj(F, 2, seed=12)
    swap = [(30, c, 1, 2) for c in range(8)] + [(30, c, 2, 1) for c in range(8)]
    take = marker_take(traj, noise_px=0.05, rng=np.random.default_rng(13), wrong=swap)
    base = track_points(take, "baseline")
    assert np.linalg.norm(base.tracks[1].position[30] - traj[30, 0]) > 0.01  # the per-frame rule follows the swap
    for method in ("batch", "fixed-lag"):
        res = track_points(take, method)
        for m in (1, 2):
            tr = res.tracks[m]
            assert tr.status[30] == "predicted" and tr.planes_used[30] == 0, (method, m)
            assert np.linalg.norm(tr.position[30] - traj[30, m - 1]) < 5e-4, method
            if method == "fixed-lag":
                assert np.linalg.norm(tr.extra["realtime_position"][30] - traj[30, m - 1]) < 5e-4


def test_gap_steps_use_the_local_motions_q():
    """A marker at rest for 2.2 s, then swinging (3 Hz, 5 cm), out of view for 150 ms mid-swing: the take-wide
    ``q: auto`` (mostly rest) makes the fixed-lag's gap std too small; the local motion's q covers the error."""
    F, rate = 600, 200.0
    t = np.arange(F) / rate
    p = np.zeros((F, 1, 3))
    p[:, 0] = [0.0, 0.0, 1.2]
    sw = t >= 2.2
    p[sw, 0, 0] += 0.05 * np.sin(2 * np.pi * 3 * (t[sw] - 2.2))
    p[sw, 0, 2] += 0.03 * (1 - np.cos(2 * np.pi * 3 * (t[sw] - 2.2)))
    vis = np.ones((F, 1, 8), bool)
    vis[500:530] = False
    take = marker_take(p, visible=vis, noise_px=0.05, rng=np.random.default_rng(1))
    gap = slice(500, 530)
    for method in ("fixed-lag", "batch"):
        out = {}
        for w in (0.0, 0.05):
            tr = track_points(take, method, PointsConfig(gap_q_window_s=w)).tracks[1]
            assert np.all(tr.status[gap] == "predicted")
            e = np.abs(tr.position[gap] - p[gap, 0])
            out[w] = (np.mean(e <= 3 * tr.std[gap]), np.max(tr.std[gap]))
        assert out[0.05][0] == 1.0 and out[0.05][1] > 1.5 * out[0.0][1], (method, out)
        if method == "fixed-lag":
            assert out[0.0][0] < 1.0  # take-wide q: some gap coordinates off by more than 3 std


def test_wrong_ids_in_the_second_frame_do_not_derail_the_start():
    """Frame 1, when the velocity is still unknown (the prediction is loose), carries three wrong IDs: the
    largest agreeing set starts the robust weights there, as at the first frame, and the zero-latency track holds."""
    F = 40
    traj = smooth_traj(F, 2, seed=5)
    wrong = [(1, 1, 2, 1), (1, 4, 2, 1), (1, 6, 2, 1)]  # marker 2's planes of cameras 1, 4, 6 reported as marker 1
    take = marker_take(traj, noise_px=0.05, rng=np.random.default_rng(8), wrong=wrong)
    tr = track_points(take, "fixed-lag", PointsConfig(q=0.05)).tracks[1]
    err = np.linalg.norm(tr.extra["realtime_position"] - traj[:, 0], axis=1)
    assert err.max() < 5e-4, (err.max(), int(err.argmax()))
    assert tr.planes_rejected[1] == 3


def test_incremental_fixed_lag_is_the_gtsam_posterior_given_the_data_so_far():
    """The stream's lagged output of frame k (no robust kernel, no gate, single q) is the optimum of GTSAM's linear
    graph over the frames <= k + L (the marker's start prior, WNOA steps, every kept plane); its zero-latency
    output that of the frames <= k."""
    from graphmocap.points.baseline import solve_frames
    from graphmocap.points.planes import marker_planes

    F = 30
    take = marker_take(smooth_traj(F, 1, seed=4), noise_px=0.05, rng=np.random.default_rng(4))
    cfg = PointsConfig(q=0.3, kernel="none", prior_gate=0.0, gap_q_window_s=0.0, lag_s=0.02)
    res = track_points(take, "fixed-lag", cfg)
    L = res.info["lag_frames"]
    assert L == 4
    tr = res.tracks[1]
    mp = marker_planes(take, [1], cfg.default_plane_sigma_m)[1]
    base = solve_frames(mp.frame, mp.normal, mp.offset, mp.sigma, F, cfg)
    T = take.frame_times
    x0 = np.r_[base["position"][0], np.zeros(3)]
    W0 = np.diag(1.0 / np.array([cfg.prior_position_sigma_m] * 3 + [cfg.prior_velocity_sigma] * 3))

    def optimum(h: int) -> gtsam.VectorValues:
        lin = gtsam.GaussianFactorGraph()
        lin.add(gtsam.JacobianFactor(0, W0, W0 @ x0, gtsam.noiseModel.Unit.Create(6)))
        for j in range(h):
            lin.add(wnoa_r3_jacobian_factor(j, j + 1, T[j + 1] - T[j], cfg.q))
        for i in np.flatnonzero(base["keep"] & (mp.frame <= h)):
            lin.add(plane_r3_jacobian_factor(int(mp.frame[i]), mp.normal[i], mp.offset[i], mp.sigma[i]))
        return lin.optimize()

    for k in (0, 7, 18, F - 1):
        h = min(k + L, F - 1)
        np.testing.assert_allclose(tr.position[k], optimum(h).at(k)[:3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.extra["realtime_position"][k], optimum(k).at(k)[:3], rtol=0, atol=1e-9)
