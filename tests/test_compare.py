"""The compare report's JSON schema, and the error metrics on hand-made trajectories with known offsets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmocap.core.crlb import crlb_rms
from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat, so3_exp
from graphmocap.core.metrics import pose_errors, summarize
from graphmocap.core.result import BodyTrack
from graphmocap.sim import document_rig, plate_6, rig_subset, simulate
from graphmocap.tools.compare import compare

ROW_KEYS = {
    "rmse_translation_mm",
    "rmse_rotation_deg",
    "p95_translation_mm",
    "max_translation_mm",
    "failed_frames",
    "frames_per_second",
    "ratio_to_baseline",
    "crlb_ratio_median",
    "crlb_ratio_p99",
    "crlb_ratio_max",
    "frames_over_5x",
    "frames_over_20x",
}


def _truth(n: int = 100) -> np.ndarray:
    """(n, 7) smooth poses with large rotations (so errors are measured away from the identity)."""
    t = np.linspace(0.0, 1.0, n)
    pos = np.stack([np.sin(3 * t), np.cos(2 * t), 1.0 + 0.2 * t], axis=1)
    R = so3_exp(np.stack([2.0 * t, -1.0 * t, 3.0 * t + 0.3], axis=1))
    return np.hstack([pos, rotmat_to_quat(R)])


def _track(est: np.ndarray) -> BodyTrack:
    tr = BodyTrack.empty("b", np.arange(len(est)) / 100.0)
    tr.position = est[:, :3].copy()
    tr.quat = est[:, 3:].copy()
    tr.status[:] = "solved"
    return tr


def test_constant_offset_gives_exact_rmse():
    truth = _truth()
    est = truth.copy()
    d = np.array([0.6, -0.8, 0.0]) * 1e-3  # |d| = 1 mm exactly
    est[:, :3] += d
    s = summarize(_track(est), truth)
    for k in ("rmse_translation_mm", "median_translation_mm", "p95_translation_mm", "max_translation_mm"):
        assert s[k] == pytest.approx(1.0, abs=1e-9), k
    assert s["rmse_rotation_deg"] == pytest.approx(0.0, abs=1e-9)
    assert s["failed_frames"] == 0 and s["frames"] == len(truth)


def test_rotation_offset_gives_exact_angle():
    truth = _truth()
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    dR = so3_exp(np.radians(0.5) * axis)
    est = truth.copy()
    # body-frame offset for half the frames, world-frame for the rest: the angle is 0.5° either way
    R = quat_to_rotmat(truth[:, 3:])
    Re = np.concatenate([R[:50] @ dR, dR @ R[50:]])
    est[:, 3:] = rotmat_to_quat(Re)
    est[::3, 3:] *= -1.0  # q and −q are the same rotation
    s = summarize(_track(est), truth)
    assert s["rmse_rotation_deg"] == pytest.approx(0.5, abs=1e-9)
    assert s["max_rotation_deg"] == pytest.approx(0.5, abs=1e-9)
    assert s["rmse_translation_mm"] == pytest.approx(0.0, abs=1e-9)


def test_mixed_errors_and_failed_frames():
    truth = _truth(10)
    est = truth.copy()
    est[:5, 0] += 1e-3  # 1 mm on five frames
    est[5:, 0] += 3e-3  # 3 mm on the other five
    tr = _track(est)
    tr.status[9] = "failed"  # failed frames are counted, not evaluated
    tr.position[9] = np.nan
    tr.quat[9] = np.nan
    s = summarize(tr, truth)
    assert s["frames"] == 9 and s["failed_frames"] == 1
    assert s["rmse_translation_mm"] == pytest.approx(np.sqrt((5 * 1.0 + 4 * 9.0) / 9), abs=1e-9)  # √(Σe²/N)
    assert s["max_translation_mm"] == pytest.approx(3.0, abs=1e-9)
    te, re = pose_errors(est, truth)
    np.testing.assert_allclose(te, np.r_[[1e-3] * 5, [3e-3] * 5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(re, 0.0, atol=1e-12)


@pytest.fixture(scope="module")
def comparison():
    spec = {
        "name": "compare-test",
        "rate_hz": 200.0,
        "frames": 80,
        "wrong_id_rate": 0.01,
        "motion": {"type": "synthetic", "params": {"amplitude_m": [0.3, 0.3, 0.2]}},
    }
    take = simulate(spec, np.random.default_rng(11), rig=rig_subset(document_rig(), 12), bodies=[plate_6()])
    return take, compare(take, ("baseline", "fixed-lag", "batch"), name="compare-test")


def test_report_schema(comparison):
    take, c = comparison
    rep = c.to_json()
    assert rep["take"] == "compare-test" and rep["frames"] == take.n_frames
    assert set(rep["bodies"]) == {"plate"}
    entry = rep["bodies"]["plate"]
    assert set(entry) == {"baseline", "fixed-lag", "batch", "fixed-lag-realtime", "crlb"}
    for m in ("baseline", "fixed-lag", "batch", "fixed-lag-realtime"):
        assert ROW_KEYS <= set(entry[m]), m
        assert entry[m]["frames_per_second"] > 0
    for m in ("fixed-lag", "fixed-lag-realtime"):
        assert entry[m]["latency_ms_p50"] <= entry[m]["latency_ms_p99"]
    assert "latency_ms_p50" not in entry["batch"]
    assert entry["baseline"]["ratio_to_baseline"] == 1.0
    assert set(entry["crlb"]) == {"rmse_translation_mm", "rmse_rotation_deg", "frames"}
    assert entry["crlb"]["frames"] == take.n_frames  # every frame of this clean take is bounded by its own planes
    assert entry["batch"]["iterations"] >= 1
    assert set(c.results) == {"baseline", "fixed-lag", "batch", "fixed-lag-realtime"}
    json.dumps(rep)


def test_report_numbers_match_the_tracks(comparison):
    """The report's RMSE is the RMS of |t_est − t_true| over the estimated frames (recomputed here)."""
    take, c = comparison
    truth = take.truth["plate"]
    entry = c.report["bodies"]["plate"]
    base = entry["baseline"]["rmse_translation_mm"]
    for m, res in c.results.items():
        tr = res.tracks["plate"]
        ok = tr.status != "failed"
        e_mm = np.linalg.norm(tr.position[ok] - truth[ok, :3], axis=1) * 1e3
        assert entry[m]["rmse_translation_mm"] == pytest.approx(np.sqrt(np.mean(e_mm**2)), rel=1e-12)
        assert entry[m]["max_translation_mm"] == pytest.approx(e_mm.max(), rel=1e-12)
        assert entry[m]["failed_frames"] == int((~ok).sum())
        assert entry[m]["ratio_to_baseline"] == pytest.approx(entry[m]["rmse_translation_mm"] / base, rel=1e-12)
        # efficiency: |t error| over each frame's own CRLB, recomputed from the per-frame bound
        bound = crlb_rms(take, "plate")["per_frame_translation_m"]
        ratio = np.linalg.norm(tr.position - truth[:, :3], axis=1) / bound
        ratio = ratio[ok & np.isfinite(bound)]
        assert entry[m]["crlb_ratio_median"] == pytest.approx(np.median(ratio), rel=1e-12)
        assert entry[m]["crlb_ratio_max"] == pytest.approx(ratio.max(), rel=1e-12)
        assert entry[m]["frames_over_5x"] == int(np.sum(ratio > 5))
