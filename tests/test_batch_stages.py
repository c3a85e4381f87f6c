"""Batch stages: the robust solve, the data-snooping test, least squares on the accepted planes (simulate-then-recover)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphmocap.engine.batch import CONVERGED_CHI2, solve_body, track_batch
from graphmocap.engine.batch.snooping import failed_planes, snooping_threshold, solve_snooped
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames, strobed_frames
from graphmocap.sim import document_rig, plate_6, simulate


def _take(frames: int, seed: int, **spec):
    base = {"rate_hz": 300, "frames": frames, "noise_px": 0.1, "seed": seed}
    base.update(spec)
    return simulate(base, np.random.default_rng(seed), rig=document_rig(), bodies=[plate_6()])


@pytest.fixture(scope="module")
def clean_take():
    return _take(200, seed=21)


def _whitened_offsets(a, b, std) -> np.ndarray:
    """(F,) largest per-axis translation difference of two tracks in units of the marginal std."""
    return np.max(np.abs(a.position - b.position) / std[:, 3:], axis=1)


def test_final_stage_is_the_kernel_none_solution_on_a_clean_take(clean_take) -> None:
    cfg = SmootherConfig(kernel="cauchy", covariance=True)
    final = track_batch(clean_take, cfg)
    none = track_batch(clean_take, SmootherConfig(kernel="none", covariance=True))
    robust = track_batch(clean_take, SmootherConfig(kernel="cauchy", covariance=True, final_least_squares=False))
    assert final.info["final_stage"]["plate"] == "least_squares_on_inliers"
    assert final.info["planes_rejected_by_test"]["plate"] == 0  # Gaussian noise: no plane fails at 1 % per take
    assert final.info["converged"]["plate"]
    assert "robust_stage" not in final.info  # nothing failed at the least-squares solution: one solve
    a, b, r = final.tracks["plate"], none.tracks["plate"], robust.tracks["plate"]
    # the kernel-none pipeline itself (the same calls): bit-identical
    assert np.array_equal(a.position, b.position) and np.array_equal(a.quat, b.quat)
    # ... while the pure M-estimate is a different estimate (the test could fail): farther than the stopping
    # rule allows (it leaves each solution within sqrt(2·CONVERGED_CHI2) joint standard deviations of the optimum)
    assert _whitened_offsets(r, b, b.std).max() > 4.0 * np.sqrt(2.0 * CONVERGED_CHI2)
    assert (a.planes_rejected == 0).all() and a.flagged == []
    assert (a.status == b.status).all()


def test_final_stage_rejects_injected_wrong_ids_and_refits_without_them() -> None:
    take = _take(300, seed=23, wrong_id_rate=0.1)
    result = track_batch(take, SmootherConfig(covariance=False))
    track = result.tracks["plate"]
    assert result.info["robust_stage"]["plate"]["converged"]  # least squares on every plane failed the test
    obs = take.observations
    wrong_rows = np.asarray(take.meta["wrong_id_rows"], int)
    injected = {(int(obs.frame[i]), int(obs.camera[i]), int(obs.marker[i])) for i in wrong_rows}
    rejected = set(track.flagged)
    assert result.info["final_stage"]["plate"] == "least_squares_on_inliers"
    assert result.info["planes_rejected_by_test"]["plate"] == len(track.flagged) == int(track.planes_rejected.sum())
    frames = BodyFrames(take, take.bodies[0])
    k = snooping_threshold(frames.bounds[-1])
    assert result.info["snooping_threshold_sigma"]["plate"] == pytest.approx(k)
    # every wrong ID far off its plane at the truth is rejected (one that lands near its plane by chance
    # cannot be told apart); a good plane is rejected rarely (α = 1 % per take, at the robust solution)
    far = _far_wrong_ids(take, frames, wrong_rows, 2.0 * k)
    assert far and far <= rejected
    assert len(rejected - injected) <= 0.001 * obs.offset.shape[0]
    # the planes used + rejected are every plane of the frame
    assert (track.planes_used + track.planes_rejected == frames.counts()).all()
    # the refit on the accepted planes stays at the noise level (kernel none on every plane does not)
    err = np.linalg.norm(track.position - take.truth["plate"][:, :3], axis=1)
    sig = np.median(obs.sigma)
    assert np.sqrt(np.mean(err**2)) < 0.5 * sig
    none = track_batch(take, SmootherConfig(kernel="none", covariance=False)).tracks["plate"]
    assert np.sqrt(np.mean(np.linalg.norm(none.position - take.truth["plate"][:, :3], axis=1) ** 2)) > 5 * sig


def _far_wrong_ids(take, frames: BodyFrames, wrong_rows: np.ndarray, threshold: float) -> set:
    """(frame, camera, marker) of the injected wrong IDs whose plane misses the true marker by > ``threshold`` σ."""
    from graphmocap.core.geometry import quat_to_rotmat

    obs = take.observations
    truth = take.truth["plate"]
    body = take.bodies[0]
    out = set()
    for i in wrong_rows:
        f, j = int(obs.frame[i]), body.index_of(obs.marker[i : i + 1])[0]
        if j < 0:
            continue
        R, t = quat_to_rotmat(truth[f, 3:]), truth[f, :3]
        r = obs.normal[i] @ (R @ body.points[j] + t) - obs.offset[i]  # r = n·(R X + t) − d at the truth
        if abs(r) > threshold * obs.sigma[i]:
            out.add((f, int(obs.camera[i]), int(obs.marker[i])))
    return out


def test_final_least_squares_off_keeps_the_m_estimate(clean_take) -> None:
    result = track_batch(clean_take, SmootherConfig(covariance=False, final_least_squares=False))
    assert result.info["final_stage"]["plate"] == "robust"
    assert "planes_rejected_by_test" not in result.info


def test_with_planes_keeps_the_frames_and_drops_the_rows(clean_take) -> None:
    frames = BodyFrames(clean_take, clean_take.bodies[0])
    keep = np.random.default_rng(3).random(frames.bounds[-1]) > 0.3
    sub = frames.with_planes(keep)
    assert sub.n_frames == frames.n_frames
    for k in (0, 17, frames.n_frames - 1):
        a, b = frames[k], sub[k]
        m = keep[frames.bounds[k] : frames.bounds[k + 1]]
        assert np.array_equal(a.offsets[m], b.offsets) and np.array_equal(a.cameras[m], b.cameras)


def test_strobed_planes_are_tested_where_the_graph_puts_them() -> None:
    # sequential strobing: at the batch solution the test's residuals (the graph's WNOA interpolation) look like
    # the reading noise; the same planes evaluated on their frame's pose alone would fail by the hundred
    take = _take(150, seed=25, strobe=True)
    frames = BodyFrames(take, take.bodies[0])
    assert strobed_frames(frames).mean() > 0.9  # (the take is what it claims)
    # (the exact path; the composed one: tests/test_timed_planes.py)
    solve = solve_body(frames, SmootherConfig(covariance=False, timed_planes="exact"))
    k = snooping_threshold(frames.bounds[-1])
    last = take.n_frames - 1
    rejected, u = failed_planes(solve.frames, solve.values, 0, last, k, solve.cfg)
    assert not rejected.any() and np.sqrt(np.mean(u**2)) < 1.2
    on_frame_pose, _ = failed_planes(
        solve.frames, solve.values, 0, last, k, dataclasses.replace(solve.cfg, strobe_interpolation=False)
    )
    assert on_frame_pose.sum() > 100
    assert track_batch(take, SmootherConfig(covariance=False)).info["planes_rejected_by_test"]["plate"] == 0


def test_after_rejections_the_output_is_kernel_none_on_the_accepted_planes() -> None:
    # the robust → least-squares path: its output is the kernel-none solution of the take without the rejected
    # planes, to the stopping rule (each solution within sqrt(2·CONVERGED_CHI2) joint σ of the optimum)
    take = _take(200, seed=27, wrong_id_rate=0.05)
    cfg = SmootherConfig(covariance=True)
    frames = BodyFrames(take, take.bodies[0])
    threshold = snooping_threshold(frames.bounds[-1])
    solve, rejected, stages = solve_snooped(frames, cfg, threshold, True, {})
    assert stages["final_stage"] == "least_squares_on_inliers" and rejected.sum() > 100
    body_rows = np.flatnonzero(take.bodies[0].index_of(take.observations.marker) >= 0)  # = the rows of frames
    keep = np.ones(take.observations.offset.shape[0], bool)
    keep[body_rows[rejected]] = False
    accepted = dataclasses.replace(take, observations=take.observations.select(keep))
    out = track_batch(take, cfg).tracks["plate"]
    none = track_batch(accepted, dataclasses.replace(cfg, kernel="none")).tracks["plate"]
    assert _whitened_offsets(out, none, none.std).max() < 2.0 * np.sqrt(2.0 * CONVERGED_CHI2)
