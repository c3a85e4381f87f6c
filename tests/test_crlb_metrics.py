"""Tests of graphmocap.core.crlb and graphmocap.core.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from graphmocap.core.crlb import crlb_rms, frame_crlb, pose_bounds, pose_crlb
from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat, so3_exp
from graphmocap.core.metrics import crlb_ratio_stats, crlb_ratios, pose_errors, summarize
from graphmocap.core.result import BodyTrack
from graphmocap.sim.ring import simple_ring_take


def _planes(rng, n=30):
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    X = rng.uniform(-0.1, 0.1, (n, 3))
    return normals, X


def test_pose_crlb_is_inverse_fisher_of_right_perturbation():
    rng = np.random.default_rng(0)
    n, X = _planes(rng)
    sig = rng.uniform(5e-5, 2e-4, len(n))
    R, t = so3_exp(rng.normal(size=3)), rng.normal(size=3)

    def resid(xi):  # n·(T·exp(ξ) X) with the first-order right perturbation: R exp(ω), t + R v
        Rp = R @ so3_exp(xi[:3])
        return np.einsum("ni,ni->n", n, X @ Rp.T + t + R @ xi[3:])

    h = 1e-7
    J = np.stack([(resid(h * e) - resid(-h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    expected = np.linalg.inv(J.T @ (J / sig[:, None] ** 2))
    cov = pose_crlb(n, X, sig, R, t)
    np.testing.assert_allclose(cov, expected, rtol=1e-6)
    np.testing.assert_allclose(pose_crlb(n, X, 2 * sig, R, t), 4 * cov, rtol=1e-12)
    tr_m, rot_rad = pose_bounds(cov)
    assert tr_m == pytest.approx(np.sqrt(np.trace(cov[3:, 3:]))) and rot_rad == pytest.approx(
        np.sqrt(np.trace(cov[:3, :3]))
    )


def test_pose_crlb_singular_configuration_is_infinite():
    rng = np.random.default_rng(1)
    n, X = _planes(rng, 12)
    X[:] = X[0]  # every plane on one point: rotation about it unobservable
    assert np.all(np.isinf(pose_crlb(n, X, 1e-4, np.eye(3), np.zeros(3))))


def test_crlb_rms_excludes_wrong_ids_and_matches_a_direct_computation():
    rng = np.random.default_rng(2)
    take = simple_ring_take(rng, n_frames=20, noise_px=0.1, wrong_id_fraction=0.1)
    body = take.bodies[0]
    out = crlb_rms(take, "body")
    assert out["frames"] == 20
    obs = take.observations
    wrong = np.zeros(len(obs), bool)
    wrong[take.meta["wrong_id_rows"]] = True
    per = []
    for f in range(20):
        r = np.flatnonzero((obs.frame == f) & ~wrong)
        T = take.truth["body"][f]
        cov = pose_crlb(
            obs.normal[r], body.points[body.index_of(obs.marker[r])], obs.sigma[r], quat_to_rotmat(T[3:]), T[:3]
        )
        per.append(pose_bounds(cov))
    per = np.array(per)
    np.testing.assert_allclose(out["per_frame_translation_m"], per[:, 0], rtol=1e-10)
    assert out["translation_mm"] == pytest.approx(np.sqrt(np.mean(per[:, 0] ** 2)) * 1e3, rel=1e-10)
    assert out["rotation_deg"] == pytest.approx(np.degrees(np.sqrt(np.mean(per[:, 1] ** 2))), rel=1e-10)
    # including the corrupted rows would change the bound (they are excluded on purpose)
    meta_free = type(take)(take.rate_hz, take.n_frames, 0.0, take.bodies, obs, take.rig, take.truth, {})
    assert crlb_rms(meta_free, body)["translation_mm"] != pytest.approx(out["translation_mm"], rel=1e-6)


def test_pose_errors_known_offsets_nan_and_sign():
    rng = np.random.default_rng(3)
    F = 10
    R = so3_exp(rng.normal(size=(F, 3)))
    truth = np.concatenate([rng.normal(size=(F, 3)), rotmat_to_quat(R)], axis=1)
    axis = rng.normal(size=(F, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.linspace(1e-9, 3.0, F)
    shift = rng.normal(size=(F, 3))
    shift *= (np.arange(1, F + 1) * 1e-3 / np.linalg.norm(shift, axis=1))[:, None]
    est = np.concatenate([truth[:, :3] + shift, -rotmat_to_quat(R @ so3_exp(axis * ang[:, None]))], axis=1)
    est[4] = np.nan
    te, re = pose_errors(est, truth)
    ok = np.arange(F) != 4
    np.testing.assert_allclose(te[ok], (np.arange(1, F + 1) * 1e-3)[ok], rtol=1e-12)
    np.testing.assert_allclose(re[ok], ang[ok], rtol=1e-7, atol=1e-15)
    assert np.isnan(te[4]) and np.isnan(re[4])


def test_summarize_counts_and_statistics():
    F = 8
    truth = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (F, 1))
    truth[7] = np.nan  # no truth there
    track = BodyTrack.empty("b", np.arange(F) / 100.0)
    track.status[:6] = "solved"
    track.status[6] = "failed"
    track.status[7] = "extrapolated"
    track.position[:6] = np.array([[d * 1e-3, 0, 0] for d in (1, 2, 3, 4, 5, 6)])
    track.position[7] = 0.0
    track.quat[:6] = rotmat_to_quat(so3_exp(np.array([[0, 0, np.radians(a)] for a in (1, 1, 1, 1, 1, 2)])))
    track.quat[7] = [0, 0, 0, 1]
    s = summarize(track, truth)
    assert set(s) == {
        "rmse_translation_mm", "median_translation_mm", "p95_translation_mm", "max_translation_mm",
        "rmse_rotation_deg", "median_rotation_deg", "p95_rotation_deg", "max_rotation_deg", "failed_frames", "frames",
    }  # fmt: skip
    assert s["frames"] == 6 and s["failed_frames"] == 1
    v = np.arange(1, 7.0)
    assert s["rmse_translation_mm"] == pytest.approx(np.sqrt(np.mean(v**2)))
    assert s["median_translation_mm"] == pytest.approx(3.5)
    assert s["p95_translation_mm"] == pytest.approx(np.percentile(v, 95))
    assert s["max_translation_mm"] == pytest.approx(6.0)
    assert s["max_rotation_deg"] == pytest.approx(2.0) and s["median_rotation_deg"] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        summarize(track, truth[:5])


def test_frame_crlb_uses_the_rigs_reading_noise_at_the_true_pose():
    rng = np.random.default_rng(5)
    take = simple_ring_take(rng, n_frames=6, noise_px=0.1)
    body = take.bodies[0]
    obs = take.observations
    # a take file may report any sigma (e.g. a nominal range for raw readings): the bound must not follow it
    lying = type(obs)(obs.frame, obs.time, obs.camera, obs.marker, obs.normal, obs.offset, 10 * obs.sigma)
    lied = type(take)(take.rate_hz, take.n_frames, 0.0, take.bodies, lying, take.rig, take.truth, take.meta)
    out = frame_crlb(lied, body)["translation_m"]
    f = 3
    r = np.flatnonzero(obs.frame == f)
    T = take.truth["body"][f]
    R = quat_to_rotmat(T[3:])
    X = body.points[body.index_of(obs.marker[r])]
    p = X @ R.T + T[:3]
    sig = np.array([take.rig.camera(c).plane_sigma(p[i : i + 1])[0] for i, c in enumerate(obs.camera[r])])
    assert pose_bounds(pose_crlb(obs.normal[r], X, sig, R, T[:3]))[0] == pytest.approx(out[f], rel=1e-10)
    # without a rig the reported sigma is all there is
    no_rig = type(take)(take.rate_hz, take.n_frames, 0.0, take.bodies, lying, None, take.truth, take.meta)
    assert frame_crlb(no_rig, body)["translation_m"][f] == pytest.approx(
        pose_bounds(pose_crlb(obs.normal[r], X, 10 * obs.sigma[r], R, T[:3]))[0], rel=1e-10
    )


def test_crlb_ratio_stats_counts_frames_over_the_limits():
    F = 10
    truth = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (F, 1))
    track = BodyTrack.empty("b", np.arange(F) / 100.0)
    track.status[:] = "solved"
    track.status[8] = "predicted"
    track.status[9] = "failed"
    track.quat[:] = [0, 0, 0, 1]
    track.position[:] = 0.0
    errors_mm = np.array([1, 2, 3, 4, 6, 30, 0.5, 1, 25, 1.0])
    track.position[:, 0] = errors_mm * 1e-3
    bound = np.full(F, 1e-3)
    bound[6] = np.nan  # not bounded by its own planes: not counted
    s = crlb_ratio_stats(track, truth, bound)
    used = errors_mm[[0, 1, 2, 3, 4, 5, 7, 8]]  # bounded and with an estimate
    assert s["crlb_frames"] == 8
    assert s["crlb_ratio_median"] == pytest.approx(np.median(used))
    assert s["crlb_ratio_p99"] == pytest.approx(np.percentile(used, 99))
    assert s["crlb_ratio_max"] == pytest.approx(30.0)
    assert s["frames_over_5x"] == 3 and s["frames_over_20x"] == 2
    assert s["solved_frames_over_20x"] == 1 and s["solved_crlb_ratio_max"] == pytest.approx(30.0)
    np.testing.assert_allclose(crlb_ratios(track, truth, bound)[[0, 5]], [1.0, 30.0])
