"""Figures: the comparison and sweep PNGs, and the numbers the panels show."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.plots import camera_residuals, planes_per_frame, plot_comparison, plot_sweep, wrong_id_frames
from graphmocap.plots._data import runs, wrong_planes_per_frame
from graphmocap.sim import document_rig, plate_6, rig_subset, simulate
from graphmocap.tools.compare import compare

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _spec(**kw) -> dict:
    spec = {
        "name": "plots-test",
        "rate_hz": 200.0,
        "frames": 200,
        "motion": {"type": "synthetic", "params": {"amplitude_m": [0.3, 0.3, 0.2], "spin_turns_per_s": [0.2, 0.1]}},
    }
    spec.update(kw)
    return spec


@pytest.fixture(scope="module")
def take():
    # wrong IDs and a dropout burst down to 2 planes, so every panel has something to show
    spec = _spec(wrong_id_rate=0.02, dropouts={"bursts": 1, "length_s": 0.1, "max_planes": 2})
    return simulate(spec, np.random.default_rng(3), rig=rig_subset(document_rig(), 12), bodies=[plate_6()])


@pytest.fixture(scope="module")
def comparison(take):
    return compare(take, ("baseline", "fixed-lag", "batch"), name="plots-test")


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")  # IHDR width, height


def test_plot_comparison_writes_png(take, comparison, tmp_path):
    out = plot_comparison(take, comparison, tmp_path / "sub" / "cmp.png")
    assert out == tmp_path / "sub" / "cmp.png"
    assert out.stat().st_size > 50_000  # seven panels of lines, not a blank canvas
    w, h = _png_size(out)
    assert w > 1000 and h > 1500


def test_plot_comparison_accepts_results_dict_and_no_truth(take, comparison, tmp_path):
    # a take without truth: trajectories and residuals still drawn, errors say so
    from dataclasses import replace

    bare = replace(take, truth={})
    out = plot_comparison(bare, {"batch": comparison.results["batch"]}, tmp_path / "bare.png")
    assert out.stat().st_size > 20_000
    with pytest.raises(TypeError):
        plot_comparison(take, [1, 2], tmp_path / "bad.png")


def test_plot_sweep_writes_png(tmp_path):
    sweep = {
        "scenario": "hand-made",
        "seed": 0,
        "frames": 100,
        "body": "plate",
        "camera_counts": [4, 8, 12],
        "methods": {
            "baseline": {
                "rmse_translation_mm": [0.5, 0.3, 0.2],
                "rmse_rotation_deg": [0.2, 0.1, 0.05],
                "failed_frames": [3, 0, 0],
            },  # fmt: skip
            "batch": {
                "rmse_translation_mm": [None, 0.2, 0.1],
                "rmse_rotation_deg": [None, 0.08, 0.04],
                "failed_frames": [100, 0, 0],
            },  # fmt: skip
        },
        "crlb": {"rmse_translation_mm": [0.3, 0.15, 0.1], "rmse_rotation_deg": [0.1, 0.05, 0.03]},
    }
    out = plot_sweep(sweep, tmp_path / "sweep.png")
    assert out.stat().st_size > 20_000
    w, h = _png_size(out)
    assert w > 1000 and h > 400
    sweep["methods"]["batch"]["rmse_translation_mm"] = [0.1]
    with pytest.raises(ValueError, match="camera counts"):
        plot_sweep(sweep, tmp_path / "bad.png")


def test_runs():
    assert runs(np.array([0, 1, 1, 0, 1, 0, 0, 1], bool)) == [(1, 3), (4, 5), (7, 8)]
    assert runs(np.zeros(4, bool)) == []
    assert runs(np.ones(3, bool)) == [(0, 3)]


def test_planes_and_wrong_id_frames(take):
    body = take.bodies[0]
    n = planes_per_frame(take, body)
    assert n.shape == (take.n_frames,)
    # one body: every row is the body's, wrong IDs only relabel within it
    assert n.sum() == len(take.observations)
    assert np.array_equal(n, np.bincount(take.observations.frame, minlength=take.n_frames))
    assert (n < 6).sum() > 0  # the dropout burst
    wrong_rows = np.asarray(take.meta["wrong_id_rows"])
    assert wrong_rows.size > 0
    assert np.array_equal(wrong_id_frames(take, body), np.unique(take.observations.frame[wrong_rows]))
    assert wrong_planes_per_frame(take, body).sum() == wrong_rows.size


def test_camera_residuals_zero_at_truth_without_noise():
    """Noise-free planes through the true markers: residual 0 at the true poses, except wrong-ID rows."""
    take = simulate(
        _spec(frames=40, noise_px=0.0, sigma_px=0.1, wrong_id_rate=0.05),
        np.random.default_rng(5),
        rig=rig_subset(document_rig(), 8),
        bodies=[plate_6()],
    )
    body = take.bodies[0]
    tr = BodyTrack.empty(body.name, take.frame_times)
    tr.position = take.truth[body.name][:, :3]
    tr.quat = take.truth[body.name][:, 3:]
    tr.status[:] = "solved"
    tr.status[7] = "failed"  # failed frames contribute no residual
    res = camera_residuals(take, body, tr)
    obs = take.observations
    assert sorted(res) == sorted(np.unique(obs.camera).tolist())
    assert sum(v.size for v in res.values()) == len(obs) - np.sum(obs.frame == 7)
    wrong = np.zeros(len(obs), bool)
    wrong[np.asarray(take.meta["wrong_id_rows"], int)] = True
    for cam, r in res.items():
        rows = (obs.camera == cam) & (obs.frame != 7)
        clean = ~wrong[rows]
        assert np.max(np.abs(r[clean])) < 1e-9
        if (~clean).any():
            assert np.max(np.abs(r[~clean])) > 1e-3  # a plane through another marker misses by cm


def test_plots_accept_track_result_with_failed_frames(take, tmp_path):
    tr = BodyTrack.empty(take.bodies[0].name, take.frame_times)  # every frame failed
    out = plot_comparison(take, {"baseline": TrackResult("baseline", {tr.body: tr})}, tmp_path / "failed.png")
    assert out.stat().st_size > 20_000


def test_pure_layers_do_not_import_matplotlib():
    code = (
        "import sys, graphmocap.core, graphmocap.sim, graphmocap.tools.sweep, graphmocap.tools.compare; "
        "print('matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "False"
