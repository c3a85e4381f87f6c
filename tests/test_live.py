"""``graphmocap replay`` + ``graphmocap live`` in a real LSL loopback: live equals offline.

Replay runs in one process, live in another, and an independent pylsl inlet in the test subscribes to
the pose streams. Takes are short and replayed fast; the live loop processes every sample in order, so
the comparisons do not depend on timing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _live import Listener, Procs, config_file, scenario_take, unique, write

from graphmocap.cli.main import main
from graphmocap.io.results import read_result
from graphmocap.live.session import STATUS_CONFIDENCE

pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is not usable on this machine")

CASES = [("default", 150, "planes"), ("wrong_ids", 150, "readings"), ("optotrak_strobed", 300, "readings")]


def assert_same_tracks(live, offline, tol=1e-9):
    """Same rows, statuses, lagged and zero-latency poses (≤ tol m), flagged planes and std."""
    assert list(live.tracks) == list(offline.tracks)
    for name, a in offline.tracks.items():
        b = live.tracks[name]
        assert b.n_frames == a.n_frames, name
        np.testing.assert_array_equal(b.time, a.time)
        np.testing.assert_array_equal(b.status, a.status)
        for got, want in ((b.position, a.position), (b.extra["realtime_position"], a.extra["realtime_position"])):
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            assert np.nanmax(np.abs(got - want), initial=0.0) <= tol
        for got, want in ((b.quat, a.quat), (b.extra["realtime_quat"], a.extra["realtime_quat"])):
            assert np.nanmax(np.abs(got - want), initial=0.0) <= tol
        assert sorted(b.flagged) == sorted(a.flagged)
        np.testing.assert_array_equal(b.planes_used, a.planes_used)
        assert np.nanmax(np.abs(b.std - a.std), initial=0.0) <= tol


@pytest.mark.parametrize(("scenario", "frames", "form"), CASES)
def test_live_equals_offline(tmp_path, scenario, frames, form):
    take = scenario_take(scenario, frames)
    folder = write(take, tmp_path / "take", form)
    cfg = config_file(tmp_path)
    offline_dir, live_dir = tmp_path / "offline", tmp_path / "live"
    assert main(["track", str(folder), "--method", "fixed-lag", "--config", str(cfg), "--out", str(offline_dir)]) == 0
    src, pub = unique("src"), unique("poses")
    procs = Procs(tmp_path)
    listeners = []
    try:
        live = procs.start(
            *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
            *("--out", str(live_dir), "--publish", pub, "--wait-subscribers", "60", "--timeout", "60"),
            log="live",
        )
        poses, smoothed = Listener(pub), Listener(f"{pub}-smoothed")
        listeners += [poses, smoothed]
        if scenario == "optotrak_strobed":
            # a consumer that subscribes and never reads (one-second buffer) must not change anything
            listeners.append(Listener(pub, read=False, buflen=1))
        replay = procs.start("replay", str(folder), "--name", src, "--speed", "10", "--wait", "60", log="replay")
        assert procs.wait(live, 180) == 0, procs.stderr("live")
        assert procs.wait(replay, 30) == 0, procs.stderr("replay")
        P, P_t = poses.result()
        S, S_t = smoothed.result()
    finally:
        for lst in listeners:
            lst.stop()
        procs.cleanup()

    live_res, offline_res = read_result(live_dir)[0], read_result(offline_dir)[0]
    assert_same_tracks(live_res, offline_res)
    info = json.loads((live_dir / "result.json").read_text())["info"]
    assert (info["frames_received"], info["frames_out"], info["frames_missing"], info["samples_malformed"]) == (
        frames,
        frames,
        0,
        0,
    )
    assert info["stopped_by"] == "end of take"
    assert all(np.isfinite(info[k]) for k in ("latency_ms_p50", "latency_ms_p99", "latency_ms_max"))
    assert "warning" not in procs.stderr("live")

    # the pose streams: one sample per frame, the folder's numbers, stamped with the frame's time
    bodies = list(offline_res.tracks)
    assert P.shape == (frames, 1 + 8 * len(bodies)) and S.shape == P.shape
    np.testing.assert_array_equal(P[:, 0], np.arange(frames))
    np.testing.assert_array_equal(S[:, 0], np.arange(frames))
    np.testing.assert_array_equal(S_t, P_t)  # the smoothed pose carries its own frame's stamp
    assert np.all(np.diff(P_t) > 0)
    period = np.median(np.diff(P_t))
    assert abs(period - 1.0 / (take.rate_hz * 10)) < 0.2 / (take.rate_hz * 10)
    for j, name in enumerate(bodies):
        t = live_res.tracks[name]
        c = 1 + 8 * j
        np.testing.assert_array_equal(P[:, c : c + 3], t.extra["realtime_position"])
        np.testing.assert_array_equal(P[:, c + 3], t.extra["realtime_quat"][:, 3])  # OrientationA = w
        np.testing.assert_array_equal(P[:, c + 4 : c + 7], t.extra["realtime_quat"][:, :3])
        np.testing.assert_array_equal(P[:, c + 7] == 0, np.isnan(t.extra["realtime_position"][:, 0]))
        np.testing.assert_array_equal(S[:, c : c + 3], t.position)
        np.testing.assert_array_equal(S[:, c + 3], t.quat[:, 3])
        np.testing.assert_array_equal(S[:, c + 7], [STATUS_CONFIDENCE[s] for s in t.status])
        # and against truth: the tracker works (sub-millimetre on these noise levels)
        truth = take.truth[name]
        ok = t.status != "failed"
        assert ok.mean() > 0.9
        assert np.median(np.linalg.norm(t.position[ok] - truth[ok, :3], axis=1)) < 1e-3

    channels = poses_channels(poses.info)
    assert channels[1] == {"label": f"{bodies[0]}_X", "object": bodies[0], "type": "PositionX", "unit": "meters"}
    assert float(smoothed.info.desc().child("smoothing").child_value("lag_s")) == pytest.approx(0.1)


def poses_channels(info) -> list[dict[str, str]]:
    from graphmocap.live.lsl import description_children

    out = []
    for ch in description_children(info.desc().child("channels")):
        out.append({c.name(): c.child_value() for c in description_children(ch) if c.name() != "component"})
    return out
