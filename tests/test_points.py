"""Single-marker tracking (``track --points``): baseline intersection, files, CLI, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _points_takes import marker_take, rigid_traj, smooth_traj

from graphmocap.cli.main import main
from graphmocap.io.points_io import (
    POINT_COLUMNS,
    read_points_csv,
    read_points_result,
    read_points_take,
    write_points_result,
)
from graphmocap.io.take_io import write_take
from graphmocap.points import PointsConfig, track_points
from graphmocap.points.baseline import solve_frames
from graphmocap.points.truth import marker_truth
from graphmocap.tools.points import evaluate_points, parse_markers
from graphmocap.tools.track import run_method


def test_baseline_noise_free_recovers_every_marker():
    traj = smooth_traj(40, 3)
    take = marker_take(traj)
    res = track_points(take, "baseline")
    for m in (1, 2, 3):
        tr = res.tracks[m]
        assert np.all(tr.status == "solved")
        assert np.max(np.linalg.norm(tr.position - traj[:, m - 1], axis=1)) < 1e-9


def test_baseline_is_the_least_squares_intersection():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.normal(size=5)
    s = solve_frames(np.zeros(5, np.int64), n, d, np.full(5, 1e-3), 1, PointsConfig(k=1e9))
    p_ref = np.linalg.lstsq(n, d, rcond=None)[0]  # argmin Σ (n·p − d)²
    np.testing.assert_allclose(s["position"][0], p_ref, rtol=0, atol=1e-12)


def test_baseline_statuses_and_reasons():
    traj = smooth_traj(6, 1)
    vis = np.ones((6, 1, 8), bool)
    vis[1] = False  # no planes
    vis[2, 0, 2:] = False  # 2 planes
    take = marker_take(traj, visible=vis)
    tr = track_points(take, "baseline").tracks[1]
    assert list(tr.status[:3]) == ["solved", "failed", "failed"]
    assert tr.reason[1] == "no planes" and tr.reason[2] == "fewer than 3 planes"
    assert np.all(np.isnan(tr.position[1:3]))
    assert tr.planes_used[2] == 2


def test_ill_conditioned_planes_fail():
    # three planes whose normals lie in one plane: the point is free along their common perpendicular
    n = np.array([[1.0, 0, 0], [0, 1.0, 0], [np.sqrt(0.5), np.sqrt(0.5), 0]])
    s = solve_frames(np.zeros(3, np.int64), n, np.zeros(3), np.full(3, 1e-3), 1, PointsConfig())
    assert not s["solved"][0] and s["reason"][0].startswith("ill-conditioned")


def test_deviation_filter_rejects_a_wrong_id():
    traj = smooth_traj(5, 2)
    # camera 3 reports marker 2's plane as marker 1 in frame 2: a plane marker 1 is far from
    take = marker_take(traj, noise_px=0.02, rng=np.random.default_rng(3), wrong=[(2, 3, 2, 1)])
    tr = track_points(take, "baseline").tracks[1]
    assert tr.planes_rejected[2] >= 1
    assert np.linalg.norm(tr.position[2] - traj[2, 0]) < 1e-4


def test_points_csv_every_frame_a_row_and_round_trip(tmp_path):
    traj = smooth_traj(12, 2)
    vis = np.ones((12, 2, 8), bool)
    vis[4:7, 1] = False
    take = marker_take(traj, visible=vis, noise_px=0.05, rng=np.random.default_rng(2))
    for method in ("baseline", "fixed-lag", "batch"):
        res = track_points(take, method, PointsConfig(q=1.0))
        out = write_points_result(res, tmp_path / method, take)
        lines = (out / "points.csv").read_text().splitlines()
        assert lines[0] == ",".join(POINT_COLUMNS)
        assert len(lines) == 1 + 12 * 2  # every frame of every marker, also the failed ones
        back = read_points_result(out)
        for m, t in res.tracks.items():
            b = back.tracks[m]
            np.testing.assert_array_equal(b.position, t.position)  # repr-exact
            np.testing.assert_array_equal(b.std, t.std)
            np.testing.assert_array_equal(b.status, t.status)
            np.testing.assert_array_equal(b.planes_used, t.planes_used)
        doc = json.loads((out / "result.json").read_text())
        assert doc["format"] == "graphmocap-points" and doc["markers"] == [1, 2]
        assert (out / "points.realtime.csv").exists() == (method == "fixed-lag")
    base = read_points_result(tmp_path / "baseline")
    assert list(base.tracks[2].status[4:7]) == ["failed"] * 3


def test_c3d_is_in_mm_with_missing_points(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    traj = smooth_traj(8, 2)
    vis = np.ones((8, 2, 8), bool)
    vis[3, 0] = False
    take = marker_take(traj, visible=vis)
    res = track_points(take, "baseline")
    out = write_points_result(res, tmp_path / "r", take)
    c = ezc3d.c3d(str(out / "points.c3d"))
    assert list(c["parameters"]["POINT"]["LABELS"]["value"]) == ["M1", "M2"]
    pts = c["data"]["points"]  # (4, P, F) mm
    np.testing.assert_allclose(pts[:3, 1, :].T, traj[:, 1] * 1e3, atol=1e-3)  # float32 in the file
    assert np.all(np.isnan(pts[:3, 0, 3]))  # the failed frame is a missing point
    assert c["data"]["meta_points"]["residuals"][0, 0, 3] < 0


def test_read_points_take_needs_no_bodies_and_names_bad_lines(tmp_path):
    traj = rigid_traj(5, 3)
    take = marker_take(traj, body_truth=True)
    folder = write_take(take, tmp_path / "take")
    got = read_points_take(folder)
    assert len(got.observations) == len(take.observations)
    truth = marker_truth(got)
    np.testing.assert_allclose(truth[2], traj[:, 1], atol=1e-12)
    (folder / "bodies.yaml").unlink()
    got = read_points_take(folder)
    assert got.bodies == () and len(got.observations) == len(take.observations)
    lines = (folder / "observations.csv").read_text().splitlines()
    lines[4] = lines[4].replace(",", ",x", 1)
    (folder / "observations.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"observations\.csv:5:"):
        read_points_take(folder)


def test_cli_track_evaluate_compare(tmp_path, capsys):
    traj = rigid_traj(60, 3)
    take = marker_take(traj, noise_px=0.05, rng=np.random.default_rng(5), body_truth=True)
    folder = write_take(take, tmp_path / "take")
    (folder / "bodies.yaml").rename(folder / "bodies.keep")  # track --points needs no bodies.yaml
    (folder / "truth" / "pts.tum").rename(folder / "pts.keep")
    assert (
        main(["track", str(folder), "--points", "--method", "batch", "--markers", "1,3", "--out", str(tmp_path / "r")])
        == 0
    )
    back = read_points_csv(tmp_path / "r" / "points.csv")
    assert sorted(back) == [1, 3] and all(t.n_frames == 60 for t in back.values())
    (folder / "bodies.keep").rename(folder / "bodies.yaml")
    (folder / "pts.keep").rename(folder / "truth" / "pts.tum")
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "r"), str(folder), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["all"]["frames"] == 120 and rep["all"]["rmse_mm"] < 0.1
    assert main(["compare", str(folder), "--points", "--json"]) == 0
    comp = json.loads(capsys.readouterr().out)
    assert set(comp["methods"]) == {"baseline", "fixed-lag", "fixed-lag-realtime", "batch"}
    # bad input: exit 2 with one readable line
    assert main(["track", str(folder), "--points", "--markers", "1,x", "--out", str(tmp_path / "b")]) == 2
    assert "--markers" in capsys.readouterr().err
    assert main(["track", str(folder), "--points", "--markers", "99", "--out", str(tmp_path / "b")]) == 2
    assert "99" in capsys.readouterr().err
    (folder / "observations.csv").write_text("frame,time,camera,marker,nx,ny,nz,d,sigma\n0,0.0,0,1,1,0,0,zz,0.001\n")
    assert main(["track", str(folder), "--points", "--out", str(tmp_path / "b")]) == 2
    assert "observations.csv:2:" in capsys.readouterr().err


def test_run_method_points_and_evaluate():
    traj = rigid_traj(50, 3)
    take = marker_take(traj, noise_px=0.05, rng=np.random.default_rng(6), body_truth=True)
    res = run_method(take, "fixed-lag", {"smoother": {"lag_s": 0.05, "q_translation": 2.0}}, points=True)
    assert res.info["lag_frames"] == 10 and res.info["q"]["1"] == 2.0
    ev = evaluate_points(res, take)
    assert ev["all"]["frames"] == 150 and np.isfinite(ev["all"]["crlb_ratio_median"])
    assert parse_markers(" 4, 2 ") == [4, 2] and parse_markers(None) is None


def test_evaluate_result_dispatches_points():
    from graphmocap.tools.evaluate import evaluate_result

    traj = rigid_traj(20, 3)
    take = marker_take(traj, body_truth=True)
    res = track_points(take, "baseline")
    ev = evaluate_result(res, take.truth, take)
    assert ev["all"]["frames"] == 60 and ev["all"]["max_mm"] < 1e-6
    with pytest.raises(ValueError, match="needs the take"):
        evaluate_result(res, take.truth)


def test_cli_points_options_are_checked(tmp_path, capsys):
    take = marker_take(rigid_traj(10, 3), body_truth=True)
    folder = write_take(take, tmp_path / "take")
    out = str(tmp_path / "r")
    assert main(["track", str(folder), "--markers", "1", "--out", out]) == 2
    assert "--markers needs --points" in capsys.readouterr().err
    assert main(["track", str(folder), "--points", "--direction", "backward", "--out", out]) == 2
    assert "--direction" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "nothing"), str(folder)]) == 2


def test_compare_points_plot_writes_a_figure(tmp_path, capsys):
    """``compare --points --plot``: a PNG with a row per marker (error over time, status strip)."""
    traj = rigid_traj(40, 3)
    vis = np.ones((40, 3, 8), bool)
    vis[15:25, 0, 2:] = False  # marker 1: two planes for 10 frames (predicted by the smoothers)
    take = marker_take(traj, body_truth=True, visible=vis, noise_px=0.05)
    folder = write_take(take, tmp_path / "take")
    png = tmp_path / "fig" / "points.png"
    assert main(["compare", str(folder), "--points", "--plot", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().out
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    # without truth (positions drawn instead of errors) the figure is written too
    from graphmocap.plots.points import plot_points_comparison
    from graphmocap.points import track_points

    res = {m: track_points(take, m) for m in ("baseline", "batch")}
    out = plot_points_comparison(take, res, tmp_path / "nt.png")
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_points_section_of_the_solver_yaml(tmp_path, capsys):
    """``points:`` in ``--config``: honoured by ``track --points``; unknown keys and bad values name file:line."""
    from graphmocap.io.solver_config import load_solver_config

    take = marker_take(rigid_traj(30, 3), body_truth=True, noise_px=0.05)
    folder = write_take(take, tmp_path / "take")
    cfg = tmp_path / "s.yaml"
    cfg.write_text("smoother:\n  lag_s: 0.05\npoints:\n  q: 1e-3\n  min_planes: 9\n  kernel: huber\n")
    assert load_solver_config(cfg)["points"] == {"q": 1e-3, "min_planes": 9, "kernel": "huber"}
    out = tmp_path / "r"
    assert main(["track", str(folder), "--points", "--method", "batch", "--config", str(cfg), "--out", str(out)]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["info"]["settings"]["min_planes"] == 9 and doc["info"]["settings"]["kernel"] == "huber"
    assert doc["info"]["settings"]["lag_s"] == 0.05 and doc["info"]["q"] == {"1": 1e-3, "2": 1e-3, "3": 1e-3}
    # the ring has 8 cameras: at most 8 planes, so no frame has the 9 accepted planes `solved` needs
    assert set(read_points_result(out).tracks[1].status) <= {"predicted", "failed"}
    for text, line, what in [
        ("points:\n  q: auto\n  kernal: cauchy\n", 3, "unknown key 'kernal'"),
        ("baseline: {}\npoints:\n  q: -1\n", 3, "points.q (a number or auto) must be > 0"),
        ("points:\n  min_planes: 2\n", 2, "points.min_planes must be >= 3"),
        ("points:\n  kernel: gauss\n", 2, "points.kernel must be one of"),
        ("points:\n  weighted: 1\n", 2, "points.weighted must be true or false"),
        ("points:\n  lag_s: fast\n", 2, "points.lag_s must be a number"),
        ("points: 3\n", 1, "points must be a mapping"),
    ]:
        cfg.write_text(text)
        assert main(["track", str(folder), "--points", "--config", str(cfg), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"{cfg}:{line}:" in err and what in err, (text, err)
