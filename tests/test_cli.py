"""The command line, through ``main(argv)``: every subcommand on a small simulated take."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmocap.cli.main import main
from graphmocap.io.results import read_result
from graphmocap.io.take_io import read_take, read_take_with_readings

SCENARIO = """\
name: cli-small
rig: rigs/ring_12.yaml
bodies: bodies/plate_6.yaml
rate_hz: 200
frames: 160
seed: 3
wrong_id_rate: 0.02
dropouts: {bursts: 1, length_s: [0.04, 0.05], max_planes: [2]}
motion:
  type: synthetic
  params: {amplitude_m: [0.1, 0.1, 0.05], freq_hz: [0.2, 0.5], spin_turns_per_s: [0.3, 0.1]}
"""


@pytest.fixture(scope="module")
def take_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    sc = root / "small.yaml"
    sc.write_text(SCENARIO)
    out = root / "take"
    assert main(["simulate", str(out), "--scenario", str(sc), "--seed", "5"]) == 0
    return out


def test_simulate_writes_a_take_that_reloads(take_dir):
    take = read_take(take_dir)
    assert take.n_frames == 160 and take.rate_hz == 200
    assert "plate" in take.truth


def test_simulate_readings_writes_the_raw_readings_behind_the_planes(take_dir, tmp_path):
    # same scenario and seed as take_dir, written as raw readings u (px) instead of world planes
    raw_dir = tmp_path / "raw"
    assert (
        main(["simulate", str(raw_dir), "--scenario", str(take_dir.parent / "small.yaml"), "--seed", "5", "--readings"])
        == 0
    )
    assert (raw_dir / "observations.csv").read_text().splitlines()[0] == "frame,time,camera,marker,u"
    raw, u = read_take_with_readings(raw_dir)
    planes = read_take(take_dir)
    a, b = raw.observations, planes.observations
    assert u is not None and len(a) == len(b) > 0
    for name in ("frame", "time", "camera", "marker"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # the planes re-derived from the readings are the simulator's planes (reading → plane round trip)
    np.testing.assert_allclose(a.normal, b.normal, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.offset, b.offset, rtol=0, atol=1e-12)
    # a raw reading's sigma is the nominal-range approximation noise_px / f · 3 m, not the simulator's exact one
    f = {c.id: c.focal_length_px for c in raw.rig.cameras}
    noise = {c.id: c.noise_px for c in raw.rig.cameras}
    expect = np.array([noise[c] / f[c] * 3.0 for c in a.camera])
    np.testing.assert_allclose(a.sigma, expect, rtol=1e-15)
    np.testing.assert_array_equal(raw.truth["plate"], planes.truth["plate"])


def test_info_json(take_dir, capsys):
    assert main(["info", str(take_dir), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 160 and info["cameras"] == 12
    assert info["bodies"][0]["name"] == "plate"


@pytest.mark.parametrize("method", ["baseline", "fixed-lag", "batch"])
def test_track_then_evaluate(take_dir, tmp_path, capsys, method):
    out = tmp_path / method
    assert main(["track", str(take_dir), "--method", method, "--out", str(out)]) == 0
    result = read_result(out)[0]
    track = result.tracks["plate"]
    assert track.n_frames == 160  # every frame has a row, whatever its status
    lines = (out / "plate.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 160
    if method == "fixed-lag":
        assert (out / "plate.realtime.tum").exists()
        assert "std_tx" in lines[0] and "flagged" in lines[0]
    capsys.readouterr()
    assert main(["evaluate", str(out), str(take_dir), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["bodies"]["plate"]
    for key in ("rmse_translation_mm", "rmse_rotation_deg", "p95_translation_mm", "max_translation_mm"):
        assert np.isfinite(rep[key]) and rep[key] >= 0
    assert rep["frames"] + rep["failed_frames"] <= 160
    # per-frame efficiency against the CRLB from the rig's reading noise, over the frames it bounds
    assert 0 < rep["crlb_frames"] <= rep["frames"]
    assert 0 < rep["crlb_ratio_median"] <= rep["crlb_ratio_p99"] <= rep["crlb_ratio_max"]
    assert 0 <= rep["frames_over_20x"] <= rep["frames_over_5x"] <= rep["crlb_frames"]
    if method != "baseline":
        # the smoothers stay sub-millimetre through the burst; the baseline extrapolates through it
        # from two planes a frame and drifts by millimetres there (reported, not hidden)
        assert rep["rmse_translation_mm"] < 1.0


def test_compare_json_and_plot(take_dir, tmp_path, capsys):
    png = tmp_path / "cmp.png"
    assert main(["compare", str(take_dir), "--json", "--plot", str(png)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 160
    body = rep["bodies"]["plate"]
    assert set(body) >= {"baseline", "fixed-lag", "batch", "fixed-lag-realtime", "crlb"}
    assert {"latency_ms_p50", "latency_ms_p99"} <= set(body["fixed-lag"])
    assert png.stat().st_size > 10_000


def test_export_formats(take_dir, tmp_path):
    res = tmp_path / "res"
    assert main(["track", str(take_dir), "--method", "batch", "--out", str(res)]) == 0
    for fmt, name in (("c3d", "x.c3d"), ("tum", "x.tum"), ("csv", "x.csv")):
        assert main(["export", str(res), "--format", fmt, "--out", str(tmp_path / name)]) == 0
        assert (tmp_path / name).stat().st_size > 0


def test_bench_json_last_line(capsys):
    assert main(["bench", "--method", "baseline", "--cameras", "6", "--markers", "4", "--frames", "300", "--json"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    rep = json.loads(last)
    assert {"method", "planes_per_frame", "frames", "frames_per_second"} <= set(rep)
    assert rep["method"] == "baseline" and rep["frames"] == 300


def test_bench_fixed_lag_bodies_json(capsys):
    args = ["bench", "--method", "fixed-lag", "--cameras", "6", "--markers", "4", "--frames", "80", "--bodies", "2"]
    assert main([*args, "--covariance", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["bodies"] == 2 and rep["variant"] == "new" and rep["covariance"]
    assert {"latency_ms_mean", "latency_ms_p50", "latency_ms_p99", "latency_ms_max"} <= set(rep)
    assert set(rep["split_ms"]) == {"newton", "factors", "gtsam_update", "covariance"}
    assert rep["body_frames_per_second"] > 0 and rep["rmse_translation_mm"] < 1.0
    assert main([*args[:-1], "0"]) == 2  # --bodies 0: a one-line error


def test_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "take.yaml").write_text("rate_hz: 100\n")
    (bad / "bodies.yaml").write_text("bodies:\n- name: b\n  markers: {1: [0, 0, 0], 2: [0.1, 0, 0], 3: [0, 0.1, 0]}\n")
    (bad / "observations.csv").write_text(
        "frame,time,camera,marker,nx,ny,nz,d\n0,0.0,1,1,1,0,0,0.5\n0,0.0,1,7,1,0,0,0.5\n"
    )
    assert main(["track", str(bad), "--method", "baseline", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "observations.csv:3" in err[0] and "marker" in err[0]
