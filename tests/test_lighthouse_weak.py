"""The ``weak`` status (core/weak.py): solved frames whose own planes bound the position only poorly, e.g.
one-station LH2 frames (every plane through one centre). A small simulated recording (sim/lighthouse.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmocap.cli.main import main
from graphmocap.core.crlb import pose_crlb
from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.result import STATUSES
from graphmocap.core.weak import DEFAULT_WEAK_STD_M, frame_position_std, mark_weak
from graphmocap.io.results import read_result, write_result
from graphmocap.io.survive import import_survive, write_imported, write_recording
from graphmocap.live.writer import STATUS_CONFIDENCE
from graphmocap.sim.lighthouse import lighthouse_stations, simulate_lighthouse, sphere_device, sway_motion
from graphmocap.tools.track import run_method, weak_threshold


@pytest.fixture(scope="module")
def lh2(tmp_path_factory):
    """A VIVE-tracker-sized device (22 sensors on a 4 cm sphere) swaying 2.5–3 m from two LH2 stations."""
    tmp = tmp_path_factory.mktemp("weak")
    rng = np.random.default_rng(3)
    devs = [sphere_device("WM0", 22, 0.04, rng, sway_motion([0.1, 0.2, 0.9], [0.15, 0.1, 0.05], 0.5, 0.2))]
    rec = simulate_lighthouse(2, lighthouse_stations(2), devs, 0.4, rng, noise_rad=5e-4)
    path, _ = write_recording(rec, tmp / "w.rec.gz")
    return path, tmp


def _stations_per_frame(take):
    st = {c.id: c.station for c in take.rig.cameras}
    obs = take.observations
    station = np.array([st[int(c)] for c in obs.camera])
    return np.array([np.unique(station[obs.frame == k]).size for k in range(take.n_frames)])


@pytest.mark.parametrize("method", ["baseline", "fixed-lag", "batch"])
def test_one_station_lh2_frames_are_weak_two_station_frames_are_not(lh2, method):
    path, _ = lh2
    both = import_survive(path).take
    res = run_method(both, method)
    tr = res.tracks["WM0"]
    n_st = _stations_per_frame(both)
    assert (n_st == 2).sum() >= 15
    assert np.all(tr.status[n_st == 2] == "solved")  # σ_max 2.6–4.0 mm with two stations (measured)
    assert np.all(tr.status[n_st == 1] == "weak")  # (the take's last, partial frame)
    assert res.info["weak_frames"] == {"WM0": int((n_st == 1).sum())}
    one = import_survive(path, stations=[1]).take
    tr1 = run_method(one, method).tracks["WM0"]
    # 39–57 mm with one station (measured): the planes all pass through its centre
    assert np.all(tr1.status == "weak")
    assert np.all(tr1.valid)  # a weak frame carries its pose


def test_frame_position_std_is_the_crlb_of_the_frame_and_null_switches_weak_off(lh2):
    path, _ = lh2
    take = import_survive(path).take
    body = take.bodies[0]
    res = run_method(take, "baseline", {"status": {"weak_std_m": None}})
    tr = res.tracks["WM0"]
    assert "weak" not in set(tr.status.tolist()) and "weak_frames" not in res.info
    obs = take.observations
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
    pts = body.points[body.index_of(obs.marker[rows])]
    std = frame_position_std(obs.normal[rows], pts, obs.sigma[rows], obs.frame[rows], tr.quat)
    for k in (0, 7, take.n_frames - 1):
        m = obs.frame[rows] == k
        R = quat_to_rotmat(tr.quat[k : k + 1])[0]
        cov = pose_crlb(obs.normal[rows][m], pts[m], obs.sigma[rows][m], R, tr.position[k])
        np.testing.assert_allclose(std[k], np.sqrt(np.linalg.eigvalsh(cov[3:, 3:])[-1]), rtol=1e-9)
    # fewer than 6 planes: singular, and a frame without a pose: NaN
    q = tr.quat.copy()
    q[3] = np.nan
    keep = obs.frame[rows] != 0
    keep[np.flatnonzero(~keep)[:5]] = True  # frame 0 with 5 planes only
    s2 = frame_position_std(obs.normal[rows][keep], pts[keep], obs.sigma[rows][keep], obs.frame[rows][keep], q)
    assert np.isinf(s2[0]) and np.isnan(s2[3])
    tr.status[1] = "extrapolated"
    flagged, tr.flagged = tr.flagged, []
    st = mark_weak(take, body, tr, 1e-6)  # every solved frame is weaker than 1 µm; other statuses stay
    assert tr.status[1] == "extrapolated" and np.all(np.delete(tr.status, 1) == "weak")
    np.testing.assert_allclose(st, std, rtol=1e-12)
    # the planes the method flagged as outliers do not count: fewer planes, a larger bound
    assert flagged
    tr.flagged = flagged
    st_f = mark_weak(take, body, tr, 1e-6)
    with_flags = np.unique([f for f, _, _ in flagged])
    assert np.all(st_f[with_flags] > st[with_flags])
    np.testing.assert_allclose(np.delete(st_f, with_flags), np.delete(st, with_flags), rtol=1e-12)


def test_weak_setting_errors_and_statuses_everywhere():
    assert weak_threshold(None) == DEFAULT_WEAK_STD_M == 0.005
    assert weak_threshold({"status": {"weak_std_m": 0.02}}) == 0.02
    assert weak_threshold({"status": {"weak_std_m": None}}) is None
    for bad in ({"weak_std_m": -1}, {"weak_std_m": "x"}, {"weak": 1}):
        with pytest.raises(ValueError, match="status setting"):
            weak_threshold({"status": bad})
    assert "weak" in STATUSES
    assert set(STATUS_CONFIDENCE) == set(STATUSES)  # the live streams' status channel codes
    assert len(set(STATUS_CONFIDENCE.values())) == len(STATUSES)  # (a bijection: shards decode it back)


def test_weak_frames_in_files_compare_and_evaluate(lh2, capsys):
    path, tmp = lh2
    imp = import_survive(path, stations=[0])
    folder = write_imported(imp, tmp / "one")
    res = run_method(imp.take, "baseline")
    back, *_ = read_result(write_result(res, tmp / "res", imp.take))
    np.testing.assert_array_equal(back.tracks["WM0"].status, res.tracks["WM0"].status)
    assert main(["compare", str(folder), "--methods", "baseline", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bodies"]["WM0"]["baseline"]["weak_frames"] == imp.take.n_frames
    assert main(["compare", str(folder), "--methods", "baseline"]) == 0
    assert f"weak frames (solved, position CRLB above status.weak_std_m): baseline {imp.take.n_frames}" in (
        capsys.readouterr().out
    )
    assert main(["evaluate", str(tmp / "res"), str(folder), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reference"]["WM0"]["weak_frames"] == imp.take.n_frames
