"""Tests of the document's baseline method (graphmocap.baseline)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from graphmocap.baseline import (
    BaselineConfig,
    MarkerKalmanBank,
    make_filterpy_filter,
    numba_available,
    track_baseline,
)
from graphmocap.core.crlb import crlb_rms
from graphmocap.core.geometry import quat_to_rotmat, rotation_angle, so3_exp, so3_log
from graphmocap.core.metrics import pose_errors, summarize
from graphmocap.core.model import Observations, RigidBody, Take
from graphmocap.perframe import (
    p_from_rotation,
    rotation_from_p,
    rotation_from_p_derivatives,
    solve_frame,
    solve_frames,
)
from graphmocap.perframe.solver import (
    newton_reduced,
    reduced_cost,
    reduced_gradient,
    reduced_jacobian,
    reduced_problem,
)
from graphmocap.sim.ring import observe_bodies, random_body, ring_cameras, ring_motion, simple_ring_take

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba not installed")


def _frame(take: Take, f: int):
    """Planes of frame f of the first body: normals, offsets, body points, true R, t."""
    obs, body = take.observations, take.bodies[0]
    b = obs.frame_bounds(take.n_frames)
    s = slice(b[f], b[f + 1])
    T = take.truth[body.name][f]
    return obs.normal[s], obs.offset[s], body.points[body.index_of(obs.marker[s])], quat_to_rotmat(T[3:]), T[:3]


def _errors(track, truth):
    est = np.concatenate([track.position, track.quat], axis=1)
    return pose_errors(est, truth)


# ------------------------------------------------------------------------------------------ parameterisation
def test_rotation_from_p_is_rodrigues_with_sin_phi():
    rng = np.random.default_rng(0)
    for _ in range(20):
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        phi = rng.uniform(0, np.pi / 2 - 1e-3)
        A = rotation_from_p(np.sin(phi) * k)
        np.testing.assert_allclose(A, so3_exp(phi * k), atol=1e-14)
        np.testing.assert_allclose(p_from_rotation(A), np.sin(phi) * k, atol=1e-12)


def test_rotation_derivatives_match_central_differences():
    rng = np.random.default_rng(1)
    h = 1e-6
    for radius in (0.0, 0.3, 0.85):
        P = rng.normal(size=3)
        P *= radius / max(np.linalg.norm(P), 1e-300)
        _, dA, d2A = rotation_from_p_derivatives(P)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            Ap, dAp, _ = rotation_from_p_derivatives(P + e)
            Am, dAm, _ = rotation_from_p_derivatives(P - e)
            np.testing.assert_allclose(dA[k], (Ap - Am) / (2 * h), atol=1e-8)
            np.testing.assert_allclose(d2A[:, k], (dAp - dAm) / (2 * h), atol=1e-7)


def test_F_is_the_gradient_and_its_analytic_jacobian_matches_differences():
    rng = np.random.default_rng(2)
    take = simple_ring_take(rng, n_frames=3, noise_px=0.0, wrong_id_fraction=0.1)  # wrong IDs: a large residual
    n, d, X, R, t = _frame(take, 1)
    Xc = X.mean(0)
    Y = (X - Xc) @ R.T
    rp = reduced_problem(n[None], (d - n @ (t + R @ Xc))[None], Y[None], np.ones((1, len(d))))
    h = 1e-6
    for _ in range(5):
        P = rng.normal(size=3) * 0.2
        F = reduced_gradient(P[None], rp.K, rp.g)[0]
        H, _ = reduced_jacobian(P[None], rp.K, rp.g)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            fp, fm = reduced_cost(
                np.stack([P + e, P - e]), np.repeat(rp.K, 2, 0), np.repeat(rp.g, 2, 0), np.repeat(rp.c, 2)
            )
            assert F[k] == pytest.approx((fp - fm) / (2 * h), rel=1e-6, abs=1e-10)
            Fp = reduced_gradient((P + e)[None], rp.K, rp.g)[0]
            Fm = reduced_gradient((P - e)[None], rp.K, rp.g)[0]
            np.testing.assert_allclose(H[0][:, k], (Fp - Fm) / (2 * h), rtol=1e-6, atol=1e-9)
        # the reduced cost is the full least-squares cost minimised over the translation
        A = rotation_from_p(P) @ R
        Xw = X @ A.T
        b = np.linalg.lstsq(n, d - np.einsum("ni,ni->n", n, Xw), rcond=None)[0]
        full = np.sum((np.einsum("ni,ni->n", n, Xw + b) - d) ** 2)
        f = reduced_cost(P[None], rp.K, rp.g, rp.c)[0]
        assert f == pytest.approx(full, rel=1e-9, abs=1e-15)


@pytest.mark.crossimpl
@needs_numba
def test_numba_newton_and_exact_jacobian_match_numpy():
    from graphmocap.perframe import kernels as K

    rng = np.random.default_rng(3)
    for _ in range(5):
        G = rng.normal(size=(9, 9))
        Km = G @ G.T
        g = rng.normal(size=9)
        P0 = rng.normal(size=3) * 0.2
        W = (np.empty((3, 3)), np.empty((3, 3, 3)), np.empty(9), np.empty((3, 9)), np.empty((9, 3)),
             np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3))  # fmt: skip
        P = P0.copy()
        K.newton(Km, g, 5.0, 5.0, 1, 1e-12, 0.9, 1e-12, P, W)
        H, Hgn = reduced_jacobian(P0[None], Km[None], g[None])
        np.testing.assert_allclose(W[5], H[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(W[6], Hgn[0], rtol=1e-12, atol=1e-12)
    # a full solve: same minimiser
    take = simple_ring_take(rng, n_frames=2, noise_px=0.2)
    n, d, X, R, t = _frame(take, 0)
    rp = reduced_problem(n[None], (d - n @ t)[None], (X @ R.T)[None], np.ones((1, len(d))))
    rp.K[0] = np.ascontiguousarray(rp.K[0])
    Pn, it, conv = newton_reduced(rp.K, rp.g, rp.c, rp.scale)
    P = np.zeros(3)
    it2, conv2 = K.newton(
        np.ascontiguousarray(rp.K[0]), rp.g[0].copy(), rp.c[0], rp.scale[0], 10, 1e-12, 0.9, 1e-12, P, W
    )
    assert conv[0] and conv2
    np.testing.assert_allclose(P, Pn[0], atol=1e-13)


# ------------------------------------------------------------------------------------------ single frame
def test_solve_frame_noise_free_exact_from_a_poor_guess():
    rng = np.random.default_rng(4)
    take = simple_ring_take(rng, n_frames=40, noise_px=0.0)
    for f in (0, 13, 39):
        n, d, X, R, t = _frame(take, f)
        Rp = so3_exp(rng.normal(size=3) * 0.35) @ R  # ~35° off
        sol = solve_frame(n, d, X, Rp, t + rng.normal(size=3) * 0.05)
        assert sol.ok and sol.converged
        assert np.linalg.norm(sol.t - t) < 1e-9
        assert rotation_angle(sol.R.T @ R) < 1e-9
        assert np.max(np.abs(sol.residuals)) < 1e-9
        assert sol.cond < 100


def test_solve_frame_flags_under_determined_frames():
    rng = np.random.default_rng(5)
    take = simple_ring_take(rng, n_frames=2, noise_px=0.0)
    n, d, X, R, t = _frame(take, 0)
    body = take.bodies[0]
    sol = solve_frame(n[:5], d[:5], X[:5], R, t)
    assert not sol.ok  # five planes
    on_two = np.isin(take.observations.marker[: len(d)], body.marker_ids[:2])  # many planes, two markers only
    assert on_two.sum() >= 6
    sol = solve_frame(n[on_two], d[on_two], X[on_two], R, t)
    assert not sol.ok and sol.cond > 1e8  # rotation about the line through the two markers is free


def test_solve_frames_batch_matches_single_and_padding():
    rng = np.random.default_rng(6)
    take = simple_ring_take(rng, n_frames=6, noise_px=0.2)
    frames = [_frame(take, f) for f in range(6)]
    N = max(len(fr[1]) for fr in frames) + 3
    nn = np.zeros((6, N, 3))
    nn[..., 0] = 1.0
    dd, XX, ww = np.zeros((6, N)), np.zeros((6, N, 3)), np.zeros((6, N))
    for k, (n, d, X, _, _) in enumerate(frames):
        nn[k, : len(d)], dd[k, : len(d)], XX[k, : len(d)], ww[k, : len(d)] = n, d, X, 1.0
    Rp = np.stack([so3_exp(rng.normal(size=3) * 0.1) @ fr[3] for fr in frames])
    tp = np.stack([fr[4] for fr in frames])
    batch = solve_frames(nn, dd, XX, Rp, tp, ww)
    for k, (n, d, X, _, _) in enumerate(frames):
        single = solve_frame(n, d, X, Rp[k], tp[k])
        assert batch.ok[k] and single.ok
        np.testing.assert_allclose(batch.R[k], single.R, atol=1e-12)
        np.testing.assert_allclose(batch.t[k], single.t, atol=1e-12)
        np.testing.assert_allclose(batch.residuals[k, : len(d)], single.residuals, atol=1e-12)


@pytest.mark.crossimpl
@needs_numba
def test_solve_frames_numba_and_numpy_agree():
    rng = np.random.default_rng(18)
    take = simple_ring_take(rng, n_frames=8, noise_px=0.3, wrong_id_fraction=0.05)
    frames = [_frame(take, f) for f in range(8)]
    N = max(len(fr[1]) for fr in frames)
    nn, dd, XX, ww = np.zeros((8, N, 3)), np.zeros((8, N)), np.zeros((8, N, 3)), np.zeros((8, N))
    nn[..., 2] = 1.0
    for k, (n, d, X, _, _) in enumerate(frames):
        m = len(d) if k != 3 else 5  # frame 3: five planes only
        nn[k, :m], dd[k, :m], XX[k, :m], ww[k, :m] = n[:m], d[:m], X[:m], rng.uniform(0.5, 2.0, m)
    nn[5, :, :2] = 0.0  # frame 5: every normal along z, translation undetermined
    nn[5, :, 2] = 1.0
    Rp = np.stack([so3_exp(rng.normal(size=3) * 0.3) @ fr[3] for fr in frames])
    tp = np.stack([fr[4] + rng.normal(size=3) * 0.02 for fr in frames])
    a = solve_frames(nn, dd, XX, Rp, tp, ww, backend="numba")
    b = solve_frames(nn, dd, XX, Rp, tp, ww, backend="numpy")
    np.testing.assert_array_equal(a.ok, b.ok)
    assert not a.ok[3] and not a.ok[5] and a.ok[[0, 1, 2, 4, 6, 7]].all()
    assert np.all(np.isnan(a.t[5])) and np.all(np.isnan(b.t[5]))
    good = a.ok
    np.testing.assert_allclose(a.R[good], b.R[good], atol=1e-12)
    np.testing.assert_allclose(a.t[good], b.t[good], atol=1e-12)
    np.testing.assert_allclose(a.residuals[good], b.residuals[good], atol=1e-12)
    np.testing.assert_allclose(a.cond[good], b.cond[good], rtol=1e-6)
    assert np.all(a.converged[good]) and np.all(b.converged[good])
    assert np.abs(a.iterations[good] - b.iterations[good]).max() <= 1


# ------------------------------------------------------------------------------------------ Kalman filters
def test_kalman_bank_is_numerically_filterpy():
    rng = np.random.default_rng(7)
    dt, q, r, init = 1 / 250, 2.0, 3e-4, (1e-3, 1.0, 10.0)
    M = 4
    z0 = rng.normal(size=(M, 3))
    bank = MarkerKalmanBank(dt, q, r, init, M)
    bank.update(z0)
    kfs = [make_filterpy_filter(z0[m], dt, q, r, init) for m in range(M)]
    assert isinstance(kfs[0], KalmanFilter)
    kern = None
    if numba_available():
        from graphmocap.baseline import _tracker_kernels as K

        kern = (bank.x.copy(), bank.P.copy(), np.empty((3, 3)), np.empty((3, 3)))
    for step in range(60):
        bank.predict()
        for kf in kfs:
            kf.predict()
        if kern is not None:
            K.kf_predict(kern[0], kern[1], bank.F, bank.Q, kern[2])
        if step % 7 != 3:  # some frames without an update
            z = z0 + 0.01 * step + rng.normal(size=(M, 3)) * 1e-3
            bank.update(z)
            for m, kf in enumerate(kfs):
                kf.update(z[m])
            if kern is not None:
                K.kf_update(kern[0], kern[1], z, r**2, kern[2], kern[3])
        # compare in position units (p, v·dt, a·dt²/2): rounding in ä is amplified by 1/dt²
        D = np.array([1.0, dt, dt * dt / 2])
        D9 = np.tile(D, 3)
        for m, kf in enumerate(kfs):
            np.testing.assert_allclose(bank.x[m].reshape(9) * D9, kf.x.reshape(9) * D9, rtol=0, atol=1e-14)
            np.testing.assert_allclose(np.kron(np.eye(3), bank.P) * np.outer(D9, D9), kf.P * np.outer(D9, D9),
                                       rtol=1e-10, atol=1e-22)  # fmt: skip
        if kern is not None:
            np.testing.assert_allclose(kern[0] * D, bank.x * D, rtol=0, atol=1e-14)
            np.testing.assert_allclose(kern[1], bank.P, rtol=1e-12, atol=0)


# ------------------------------------------------------------------------------------------ whole takes
def test_noise_free_take_exact_and_full_turns():
    rng = np.random.default_rng(8)
    take = simple_ring_take(rng, n_frames=400, noise_px=0.0, turns=1.6)
    truth = take.truth["body"]
    R = quat_to_rotmat(truth[:, 3:])
    turned = np.sum(np.linalg.norm(so3_log(np.swapaxes(R[:-1], 1, 2) @ R[1:]), axis=1))
    assert turned > 2 * np.pi * 1.5  # more than a full turn over the take
    res = track_baseline(take)
    tr = res.tracks["body"]
    assert res.method == "baseline" and res.seconds > 0
    assert np.all(tr.status == "solved")
    te, re = _errors(tr, truth)
    assert np.max(te) < 1e-9 and np.max(re) < 1e-9
    assert np.all(tr.planes_rejected == 0) and tr.flagged == []
    assert np.all(tr.planes_used == 72)
    assert np.nanmax(tr.residual_rms_m) < 1e-9
    # the extrapolated initial guess is good: two or three Newton iterations per frame
    assert np.median(tr.extra["iterations_first_solve"][3:]) <= 3


def test_noisy_translation_rmse_within_10_percent_of_crlb():
    # 2000 frames x 72 equal-noise planes (offset noise 0.1 mm): the estimator should be efficient
    rng = np.random.default_rng(9)
    take = simple_ring_take(rng, n_frames=2000, offset_noise_m=1e-4, turns=3.0)
    bound = crlb_rms(take, "body")
    assert bound["frames"] == 2000
    for cfg in ({"filter_passes": 0}, {}):  # the plain least squares, and with the document's noise filter
        s = summarize(track_baseline(take, cfg).tracks["body"], take.truth["body"])
        assert s["frames"] == 2000 and s["failed_frames"] == 0
        assert abs(s["rmse_translation_mm"] / bound["translation_mm"] - 1.0) < 0.10
        assert abs(s["rmse_rotation_deg"] / bound["rotation_deg"] - 1.0) < 0.10


def test_weighted_mode_with_reading_noise_reaches_the_crlb():
    rng = np.random.default_rng(10)
    take = simple_ring_take(rng, n_frames=1000, noise_px=0.1, turns=2.0)  # sigma grows with depth
    bound = crlb_rms(take, "body")
    s = summarize(track_baseline(take, {"weighted": True, "filter_passes": 0}).tracks["body"], take.truth["body"])
    assert abs(s["rmse_translation_mm"] / bound["translation_mm"] - 1.0) < 0.10


def _kabsch_track(take: Take) -> np.ndarray:
    """Independent method: triangulate markers with >= 3 planes (least squares point), fit by Kabsch."""
    from scipy.spatial.transform import Rotation

    body, obs = take.bodies[0], take.observations
    b = obs.frame_bounds(take.n_frames)
    out = np.full((take.n_frames, 7), np.nan)
    for f in range(take.n_frames):
        s = slice(b[f], b[f + 1])
        world, local = [], []
        for j, m in enumerate(body.marker_ids):
            sel = obs.marker[s] == m
            if sel.sum() >= 3:
                world.append(np.linalg.lstsq(obs.normal[s][sel], obs.offset[s][sel], rcond=None)[0])
                local.append(body.points[j])
        if len(world) >= 3:
            P, X = np.array(world), np.array(local)
            rot, _ = Rotation.align_vectors(P - P.mean(0), X - X.mean(0))
            out[f] = np.r_[P.mean(0) - rot.apply(X.mean(0)), rot.as_quat()]
    return out


def test_cross_check_against_triangulation_and_kabsch():
    rng = np.random.default_rng(11)
    clean = simple_ring_take(rng, n_frames=60, noise_px=0.0)
    est = track_baseline(clean).tracks["body"]
    te, re = pose_errors(np.c_[est.position, est.quat], _kabsch_track(clean))
    assert np.max(te) < 1e-9 and np.max(re) < 1e-9
    noisy = simple_ring_take(rng, n_frames=300, offset_noise_m=1e-4)
    bound = crlb_rms(noisy, "body")
    est = track_baseline(noisy, {"filter_passes": 0}).tracks["body"]
    te, re = pose_errors(np.c_[est.position, est.quat], _kabsch_track(noisy))
    # both estimate the same pose: they differ by well under the noise-limited accuracy
    assert np.sqrt(np.mean(te**2)) * 1e3 < 0.5 * bound["translation_mm"]
    assert np.degrees(np.sqrt(np.mean(re**2))) < 0.5 * bound["rotation_deg"]


def test_wrong_ids_noise_filter():
    rng = np.random.default_rng(12)
    rig, body, truth = ring_cameras(12), random_body(rng), ring_motion(600, 250.0, 2.0)
    clean = observe_bodies(rig, [body], [truth], 250.0, np.random.default_rng(1), offset_noise_m=1e-4)
    bad = observe_bodies(
        rig, [body], [truth], 250.0, np.random.default_rng(1), offset_noise_m=1e-4, wrong_id_fraction=0.10
    )
    rmse = {}
    rmse["clean"] = summarize(track_baseline(clean).tracks["body"], truth)["rmse_translation_mm"]
    for name, passes in (("none", 0), ("document", 1), ("three", 3)):
        tr = track_baseline(bad, {"filter_passes": passes}).tracks["body"]
        rmse[name] = summarize(tr, truth)["rmse_translation_mm"]
        if passes == 3:
            obs = bad.observations
            wrong_keys = {
                (int(obs.frame[i]), int(obs.camera[i]), int(obs.marker[i])) for i in bad.meta["wrong_id_rows"]
            }
            flagged = set(tr.flagged)
            assert len(flagged & wrong_keys) / len(wrong_keys) > 0.9  # nearly every wrong ID is dropped
            assert np.all(
                tr.planes_rejected == [np.sum(np.array([f for f, _, _ in tr.flagged]) == k) for k in range(600)]
            )
    # the document's single pass helps a lot; iterating it reaches the clean accuracy
    assert rmse["document"] < 0.5 * rmse["none"]
    assert rmse["three"] < 1.5 * rmse["clean"]


def test_under_determined_frames_extrapolated_with_kalman_planes():
    rng = np.random.default_rng(13)
    rig, body, truth = ring_cameras(12), random_body(rng), ring_motion(300, 250.0, 1.0)
    take = observe_bodies(rig, [body], [truth], 250.0, rng, offset_noise_m=5e-5, blackout=[(0, 0, 5), (0, 150, 165)])
    # keep a few planes of one marker in the mid gap: fewer than six
    obs = take.observations
    extra = observe_bodies(rig, [body], [truth], 250.0, rng, offset_noise_m=5e-5).observations
    pick = (extra.frame >= 150) & (extra.frame < 165) & (extra.marker == body.marker_ids[0]) & (extra.camera < 4)
    sel = extra.select(pick)
    cat = [np.concatenate([getattr(obs, k), getattr(sel, k)]) for k in ("frame", "time", "camera", "marker")]
    order = np.argsort(cat[0], kind="stable")
    merged = Observations(
        *(c[order] for c in cat),
        np.concatenate([obs.normal, sel.normal])[order],
        np.concatenate([obs.offset, sel.offset])[order],
        np.concatenate([obs.sigma, sel.sigma])[order],
    )
    take = Take(250.0, 300, 0.0, (body,), merged, rig, {"body": truth}, {})
    tr = track_baseline(take).tracks["body"]
    # no history at the start: failed with NaN pose
    assert np.all(tr.status[:5] == "failed") and np.all(np.isnan(tr.position[:5]))
    assert np.all(tr.status[150:165] == "extrapolated")
    assert np.all(tr.planes_used[150:165] == 4)
    # 5 unseen markers x 3 planes, plus one per weak direction of the seen marker's 4 plane normals
    cfg = BaselineConfig()
    for f in range(150, 165):
        n = take.observations.normal[take.observations.frame == f]
        weak = int(np.sum(np.linalg.eigvalsh(n.T @ n) < cfg.tau))
        assert tr.extra["synthetic_planes"][f] == 15 + weak
    te, re = _errors(tr, truth)
    assert np.all(tr.status[165:] == "solved") and np.max(te[170:]) < 1e-3
    assert np.max(te[150:165]) < 5e-3  # 60 ms of constant-acceleration extrapolation
    # the real planes dominate: the seen marker's position along its plane normals matches its planes
    k = 157
    R = quat_to_rotmat(tr.quat[k])
    sel_k = np.flatnonzero(take.observations.frame == k)
    r = take.observations.normal[sel_k] @ (R @ body.points[0] + tr.position[k])
    assert np.max(np.abs(r - take.observations.offset[sel_k])) < 3e-4


def test_backward_and_both_fill_the_start_and_blend_gaps():
    rng = np.random.default_rng(14)
    rig, body, truth = ring_cameras(12), random_body(rng), ring_motion(300, 250.0, 1.0)
    take = observe_bodies(rig, [body], [truth], 250.0, rng, offset_noise_m=5e-5, blackout=[(0, 0, 8), (0, 140, 170)])
    fw = track_baseline(take, direction="forward").tracks["body"]
    bw = track_baseline(take, direction="backward").tracks["body"]
    both = track_baseline(take, direction="both").tracks["body"]
    assert np.all(fw.status[:8] == "failed")
    assert np.all(bw.status[:8] == "extrapolated") and np.all(bw.status[8:140] == "solved")
    assert np.all(both.status[:8] == "extrapolated") and np.all(both.extra["source"][:8] == "backward")
    assert np.all(both.status[140:170] == "extrapolated") and np.all(both.extra["source"][140:170] == "blend")
    tf, _ = _errors(fw, truth)
    tb, _ = _errors(bw, truth)
    t2, _ = _errors(both, truth)
    gap = slice(140, 170)
    # the blend is better than either run over the gap (each is good near its own side)
    assert np.sqrt(np.mean(t2[gap] ** 2)) < min(np.sqrt(np.mean(tf[gap] ** 2)), np.sqrt(np.mean(tb[gap] ** 2)))
    # forward weight d_b/(d_f + d_b): the triangle inequality bounds the blended error frame by frame
    k = np.arange(140, 170)
    d_f, d_b = k - 139, 170 - k
    w_f = d_b / (d_f + d_b)
    assert np.all(t2[gap] <= w_f * tf[gap] + (1 - w_f) * tb[gap] + 1e-12)
    assert t2[140] < 0.2 * tb[140] and t2[169] < 0.2 * tf[169]  # each end follows the run that just saw data
    np.testing.assert_array_equal(both.position[8:140], fw.position[8:140])


def test_multiple_bodies_independent_and_unknown_ids_ignored():
    rng = np.random.default_rng(15)
    rig = ring_cameras(12)
    b1 = random_body(rng, 5, name="a", first_id=0)
    b2 = random_body(rng, 6, name="b", first_id=100)
    t1, t2 = ring_motion(80, 250.0, 1.0), ring_motion(80, 250.0, -0.7, center=(0.3, -0.2, 1.0), phase=1.0)
    take = observe_bodies(rig, [b1, b2], [t1, t2], 250.0, rng, noise_px=0.0)
    obs = take.observations
    junk = obs.select(np.arange(len(obs)) % 5 == 0)
    junk_obs = Observations(junk.frame, junk.time, junk.camera, junk.marker + 5000, junk.normal,
                            junk.offset + 0.3, junk.sigma)  # fmt: skip
    cat = [np.concatenate([getattr(obs, k), getattr(junk_obs, k)]) for k in list(Observations.__dataclass_fields__)[:7]]
    order = np.argsort(cat[0], kind="stable")
    take = Take(250.0, 80, 0.0, (b1, b2), Observations(*(c[order] for c in cat)), rig, take.truth, {})
    res = track_baseline(take)
    for b, t in ((b1, t1), (b2, t2)):
        tr = res.tracks[b.name]
        assert np.all(tr.status == "solved")
        te, re = _errors(tr, t)
        assert np.max(te) < 1e-9 and np.max(re) < 1e-9
        assert np.all(tr.planes_used == 12 * b.n_markers)


@pytest.mark.crossimpl
@needs_numba
def test_numba_and_numpy_backends_agree():
    rng = np.random.default_rng(16)
    rig, body, truth = ring_cameras(12), random_body(rng), ring_motion(160, 250.0, 1.0)
    take = observe_bodies(rig, [body], [truth], 250.0, rng, offset_noise_m=1e-4, wrong_id_fraction=0.05,
                    blackout=[(0, 0, 3), (0, 60, 70)], dropout=0.3)  # fmt: skip
    for direction in ("forward", "both"):
        a = track_baseline(take, {"backend": "numba", "filter_passes": 2}, direction).tracks["body"]
        b = track_baseline(take, {"backend": "numpy", "filter_passes": 2}, direction).tracks["body"]
        np.testing.assert_array_equal(a.status, b.status)
        np.testing.assert_array_equal(a.planes_used, b.planes_used)
        np.testing.assert_array_equal(a.extra["synthetic_planes"], b.extra["synthetic_planes"])
        assert sorted(a.flagged) == sorted(b.flagged)
        te, re = pose_errors(np.c_[a.position, a.quat], np.c_[b.position, b.quat])
        ok = a.status != "failed"
        assert np.max(te[ok]) < 1e-9 and np.max(re[ok]) < 1e-9
        assert np.abs(a.iterations - b.iterations).max() <= 2


def test_config_from_dict_and_validation():
    assert BaselineConfig.from_dict({}) == BaselineConfig()
    assert BaselineConfig.from_dict(None) == BaselineConfig()
    c = BaselineConfig.from_dict({"k": 2.5, "kalman_initial_std": [1e-3, 2.0, 20.0], "weighted": True})
    assert c.k == 2.5 and c.kalman_initial_std == (1e-3, 2.0, 20.0) and c.weighted
    with pytest.raises(ValueError, match="unknown"):
        BaselineConfig.from_dict({"kk": 1})
    with pytest.raises(ValueError):
        BaselineConfig(min_planes=5)
    with pytest.raises(ValueError):
        track_baseline(simple_ring_take(np.random.default_rng(0), n_frames=3), direction="sideways")


def test_body_without_observations_fails_cleanly():
    rng = np.random.default_rng(17)
    take = simple_ring_take(rng, n_frames=5)
    lonely = RigidBody("lonely", np.array([900, 901, 902]), rng.normal(size=(3, 3)) * 0.1)
    take = Take(take.rate_hz, take.n_frames, 0.0, take.bodies + (lonely,), take.observations, take.rig, take.truth)
    tr = track_baseline(take).tracks["lonely"]
    assert np.all(tr.status == "failed") and np.all(np.isnan(tr.quat))
