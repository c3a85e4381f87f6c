"""``graphmocap live --points``: the incremental marker tracker equals the offline fixed-lag, and over LSL.

The first tests push a take through :class:`~graphmocap.points.stream.PointsStream` one frame at a time (the
live path without LSL) and compare with ``track_points(..., "fixed-lag")``. The loopback tests replay a take
(``graphmocap replay``) into ``graphmocap live --points`` in other processes and compare the result folder and
both pose streams with the offline ``graphmocap track --points --method fixed-lag`` of the same take.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _live import Listener, Procs, config_file, scenario_take, unique, write
from _points_takes import marker_take, smooth_traj

from graphmocap.cli.main import main
from graphmocap.io.points_io import read_points_result
from graphmocap.live.writer import STATUS_CONFIDENCE
from graphmocap.points import PointsConfig, track_points
from graphmocap.points.planes import take_markers
from graphmocap.points.stream import PointsStream, StreamRows

Q = 0.05
SOLVER_YAML = f"smoother:\n  q_translation: {Q}\n"


def assert_same_points(live, offline, tol=1e-9):
    """Same markers, rows, statuses, planes used/rejected; positions and std (lagged and zero-latency) to tol m."""
    assert sorted(live.tracks) == sorted(offline.tracks)
    for m, a in offline.tracks.items():
        b = live.tracks[m]
        assert b.n_frames == a.n_frames, m
        np.testing.assert_array_equal(b.time, a.time)
        np.testing.assert_array_equal(b.status, a.status)
        np.testing.assert_array_equal(b.planes_used, a.planes_used)
        np.testing.assert_array_equal(b.planes_rejected, a.planes_rejected)
        pairs = [(b.position, a.position), (b.std, a.std)]
        pairs += [(b.extra["realtime_position"], a.extra["realtime_position"])]
        pairs += [(b.extra["realtime_std"], a.extra["realtime_std"])]
        for got, want in pairs:
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            assert np.nanmax(np.abs(got - want), initial=0.0) <= tol, m
        np.testing.assert_array_equal(b.extra["realtime_status"], a.extra["realtime_status"])


def _stream_take(take, cfg, q):
    """Every frame of ``take`` through a :class:`PointsStream` (as live does), as (lagged, zero-latency) rows."""
    ids = take_markers(take)
    obs = take.observations
    per = np.bincount(obs.frame * (max(ids) + 1) + obs.marker).max()
    ps = PointsStream(ids, take.rate_hz, cfg, q, int(per))
    T = take.frame_times
    sig = np.where(np.isfinite(obs.sigma) & (obs.sigma > 0), obs.sigma, cfg.default_plane_sigma_m)
    rt = {m: [] for m in ids}
    lag = {m: [] for m in ids}
    bounds = np.searchsorted(obs.frame, np.arange(take.n_frames + 1))
    for k in range(take.n_frames):
        s = slice(bounds[k], bounds[k + 1])
        r, g = ps.push(T[k], obs.marker[s], obs.normal[s], obs.offset[s], sig[s], obs.time[s] - T[k])
        for m in ids:
            rt[m].append(r[m])
            if m in g:
                lag[m].append(g[m])
    for m, rows in ps.finish().items():
        lag[m].extend(rows)
    return (
        ids,
        {m: StreamRows.of(np.array(v)) for m, v in lag.items()},
        {m: StreamRows.of(np.array(v)) for m, v in rt.items()},
    )


@pytest.mark.parametrize("scenario", ["wrong_ids", "optotrak_strobed"])
def test_frame_by_frame_stream_equals_offline_fixed_lag(scenario):
    take = scenario_take(scenario, 150)
    cfg = PointsConfig(q=Q)
    off = track_points(take, "fixed-lag", cfg)
    ids, lag, rt = _stream_take(take, cfg, Q)
    assert ids == off.markers
    for m in ids:
        a, lg, r = off.tracks[m], lag[m], rt[m]
        np.testing.assert_array_equal(lg.frame, np.arange(take.n_frames))  # every frame leaves once, in order
        np.testing.assert_array_equal(r.frame, np.arange(take.n_frames))
        np.testing.assert_array_equal(lg.status, a.status)
        np.testing.assert_array_equal(lg.planes_used, a.planes_used)
        np.testing.assert_array_equal(r.status, a.extra["realtime_status"])
        for got, want in ((lg.position, a.position), (r.position, a.extra["realtime_position"]), (lg.std, a.std)):
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            assert np.nanmax(np.abs(got - want), initial=0.0) <= 1e-12
    # and the tracker works on these takes: sub-millimetre against the marker truth
    from graphmocap.points.truth import marker_truth

    truth = marker_truth(take)
    for m in ids:
        if m not in truth:
            continue
        e = np.linalg.norm(off.tracks[m].position - truth[m], axis=1)
        ok = off.tracks[m].status != "failed"
        assert ok.mean() > 0.9 and np.median(e[ok]) < 1e-3


def test_stream_is_causal_the_zero_latency_output_ignores_later_frames():
    """Changing frames after k changes neither k's zero-latency output nor its lagged output beyond the lag."""
    traj = smooth_traj(200, 2)
    a = marker_take(traj, noise_px=0.05, rng=np.random.default_rng(3))
    b = marker_take(
        traj + np.where(np.arange(200)[:, None, None] >= 120, 0.003, 0.0), noise_px=0.05, rng=np.random.default_rng(3)
    )
    cfg = PointsConfig(q=Q)
    ra, rb = track_points(a, "fixed-lag", cfg), track_points(b, "fixed-lag", cfg)
    L = ra.info["lag_frames"]
    for m in ra.markers:
        pa, pb = ra.tracks[m], rb.tracks[m]
        np.testing.assert_array_equal(pa.extra["realtime_position"][:120], pb.extra["realtime_position"][:120])
        np.testing.assert_array_equal(pa.position[: 120 - L], pb.position[: 120 - L])
        assert np.nanmax(np.abs(pa.position[120 - L : 120] - pb.position[120 - L : 120])) > 0  # the lag sees it


# ---------------------------------------------------------------------------------------------- over LSL
pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is not usable on this machine")

CASES = [("default", 120, "planes"), ("wrong_ids", 120, "readings"), ("optotrak_strobed", 150, "readings")]


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("live_points")
    out = {}
    for scenario, frames, form in CASES:  # one after another (see tests/test_live.py)
        d = root / scenario
        d.mkdir()
        take = scenario_take(scenario, frames)
        folder = write(take, d / "take", form)
        if scenario == "default":  # a take of single markers: no bodies.yaml (replay carries every marker)
            (folder / "bodies.yaml").unlink()
            for f in (folder / "truth").glob("*"):
                f.unlink()
        cfg = config_file(d, SOLVER_YAML)
        procs = Procs(d)
        src, pub = unique("src"), unique("points")
        listeners = []
        try:
            live = procs.start(
                *("live", "--points", "--source", src, "--config", str(cfg), "--out", str(d / "live")),
                *("--publish", pub, "--wait-subscribers", "120", "--timeout", "120"),
                log="live",
            )
            poses, smoothed = Listener(pub), Listener(f"{pub}-smoothed")
            listeners = [poses, smoothed]
            replay = procs.start("replay", str(folder), "--name", src, "--speed", "10", "--wait", "120", log="replay")
            assert main(["track", str(folder), "--points", "--method", "fixed-lag", "--config", str(cfg),
                         "--out", str(d / "offline")]) == 0  # fmt: skip
            rc_live, rc_replay = procs.wait(live, 240), procs.wait(replay, 60)
            P, P_t = poses.result()
            S, S_t = smoothed.result()
            out[scenario] = dict(
                take=take, d=d, procs=procs, rc=(rc_live, rc_replay), P=P, P_t=P_t, S=S, S_t=S_t, info=poses.info
            )
        finally:
            for lst in listeners:
                lst.stop()
            procs.cleanup()
    return out


@pytest.mark.parametrize("scenario", [c[0] for c in CASES])
def test_live_points_equals_offline_fixed_lag(cases, scenario):
    c = cases[scenario]
    assert c["rc"] == (0, 0), c["procs"].stderr("live") + c["procs"].stderr("replay")
    take, d = c["take"], c["d"]
    live, offline = read_points_result(d / "live"), read_points_result(d / "offline")
    assert_same_points(live, offline)
    doc = json.loads((d / "live" / "result.json").read_text())
    info = doc["info"]
    F = take.n_frames
    assert (info["frames_received"], info["frames_out"], info["frames_missing"], info["samples_malformed"]) == (
        F,
        F,
        0,
        0,
    )
    assert info["stopped_by"] == "end of take"
    assert "warning" not in c["procs"].stderr("live")
    assert (d / "live" / "points.c3d").exists() and (d / "live" / "points.realtime.csv").exists()
    # the streams: one sample per frame, the folder's numbers, the lagged one stamped with its own frame's stamp
    markers = live.markers
    P, S = c["P"], c["S"]
    assert P.shape == (F, 1 + 7 * len(markers)) and S.shape == P.shape
    np.testing.assert_array_equal(P[:, 0], np.arange(F))
    np.testing.assert_array_equal(S[:, 0], np.arange(F))
    np.testing.assert_array_equal(c["S_t"], c["P_t"])
    for j, m in enumerate(markers):
        t = live.tracks[m]
        col = 1 + 7 * j
        np.testing.assert_array_equal(P[:, col : col + 3], t.extra["realtime_position"])
        np.testing.assert_array_equal(P[:, col + 4 : col + 7], t.extra["realtime_std"])
        np.testing.assert_array_equal(S[:, col : col + 3], t.position)
        np.testing.assert_array_equal(S[:, col + 3], [STATUS_CONFIDENCE[s] for s in t.status])
        np.testing.assert_array_equal(P[:, col + 3], [STATUS_CONFIDENCE[s] for s in t.extra["realtime_status"]])
    from graphmocap.live.lsl import description_children

    labels = [
        {e.name(): e.child_value() for e in description_children(ch)}["label"]
        for ch in description_children(c["info"].desc().child("channels"))
    ]
    assert labels[:9] == ["frame", f"m{markers[0]}_X", f"m{markers[0]}_Y", f"m{markers[0]}_Z", f"m{markers[0]}_status",
                          f"m{markers[0]}_std_X", f"m{markers[0]}_std_Y", f"m{markers[0]}_std_Z", f"m{markers[1]}_X"]  # fmt: skip


def test_live_points_cli_errors(tmp_path, capsys):
    assert main(["live", "--points", "--source", "x", "--bodies", "b.yaml", "--out", str(tmp_path / "o")]) == 2
    assert "no --bodies" in capsys.readouterr().err
    cfg = config_file(tmp_path, "smoother:\n  q_translation: auto\n")
    assert main(["live", "--points", "--source", "x", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "numeric q" in capsys.readouterr().err
    assert main(["live", "--source", "x", "--out", str(tmp_path / "o")]) == 2
    assert "--bodies is required" in capsys.readouterr().err
    assert main(["live", "--points", "--source", unique("none"), "--timeout", "0.5", "--out", str(tmp_path / "o")]) == 2
    assert "no LSL stream" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
