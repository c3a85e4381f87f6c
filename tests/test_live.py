"""``graphmocap replay`` + ``graphmocap live`` in a real LSL loopback: live equals offline.

Replay runs in one process, live in another, and an independent pylsl inlet in the test subscribes to
the pose streams. Takes are short and replayed fast; the live loop processes every sample in order, so
the comparisons do not depend on timing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _live import Listener, Procs, config_file, plates_take, scenario_take, unique, write

from graphmocap.cli.main import main
from graphmocap.io.results import read_result
from graphmocap.live.session import STATUS_CONFIDENCE

pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is not usable on this machine")

CASES = [
    ("default", 120, "planes"),
    ("wrong_ids", 120, "readings"),
    ("optotrak_strobed", 250, "readings"),
    ("plates_sharded", 150, "readings"),  # 3 bodies over 2 worker processes
]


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


class Case:
    """One scenario replayed into live (processes started by :meth:`start`, collected by :meth:`finish`)."""

    def __init__(self, root, scenario: str, frames: int, form: str) -> None:
        self.root = root / scenario
        self.root.mkdir()
        self.scenario = scenario
        self.sharded = scenario == "plates_sharded"
        self.take = plates_take(3, frames) if self.sharded else scenario_take(scenario, frames)
        self.folder = write(self.take, self.root / "take", form)
        self.offline_dir, self.live_dir = self.root / "offline", self.root / "live"
        self.procs = Procs(self.root)
        self.listeners: list[Listener] = []
        if scenario == "default":
            # the shipped settings ('auto' q, estimated from the whole take offline); live takes the numbers
            self.settings = ["--q-from", str(self.offline_dir)]
            self.track_offline([])
        else:
            cfg = config_file(self.root)
            self.settings = ["--config", str(cfg)]
        self.workers = ["--workers", "2"] if self.sharded else ["--workers", "1"]

    def track_offline(self, settings) -> None:
        argv = ["track", str(self.folder), "--method", "fixed-lag", *settings, "--out", str(self.offline_dir)]
        assert main(argv) == 0

    def start(self) -> None:
        src, pub = unique("src"), unique("poses")
        self.live = self.procs.start(
            *("live", "--source", src, "--bodies", str(self.folder / "bodies.yaml"), *self.settings),
            *("--out", str(self.live_dir), "--publish", pub, "--wait-subscribers", "120", "--timeout", "120"),
            *self.workers,
            log="live",
        )
        self.poses, self.smoothed = Listener(pub), Listener(f"{pub}-smoothed")
        self.listeners += [self.poses, self.smoothed]
        if self.scenario == "optotrak_strobed":
            # a consumer that subscribes and never reads (one-second buffer) must not change anything
            self.listeners.append(Listener(pub, read=False, buflen=1))
        self.replay = self.procs.start(
            *("replay", str(self.folder), "--name", src, "--speed", "10", "--wait", "120"), log="replay"
        )

    def finish(self) -> None:
        try:
            if self.scenario != "default":
                self.track_offline(self.settings)  # while live runs
            self.rc_live = self.procs.wait(self.live, 240)
            self.rc_replay = self.procs.wait(self.replay, 60)
            self.P, self.P_t = self.poses.result()
            self.S, self.S_t = self.smoothed.result()
        finally:
            for lst in self.listeners:
                lst.stop()
            self.procs.cleanup()


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """The scenarios run one after another. (Run all at once — four live and four replay processes and nine
    listeners resolving together — the test's listener now and then did not discover a live pose outlet, and
    live waited in ``wait_for_consumers`` for its full 120 s: seen in 1 of 3 runs on the 2-core VM.)"""
    root = tmp_path_factory.mktemp("live")
    runs = {sc: Case(root, sc, frames, form) for sc, frames, form in CASES}
    try:
        for case in runs.values():
            case.start()
            case.finish()
    finally:
        # one case failing must not leave the others' replay/live processes running
        for case in runs.values():
            for lst in case.listeners:
                lst.stop()
            case.procs.cleanup()
    return runs


@pytest.mark.parametrize("scenario", [c[0] for c in CASES])
def test_live_equals_offline(cases, scenario):
    case = cases[scenario]
    assert case.rc_live == 0, case.procs.stderr("live")
    assert case.rc_replay == 0, case.procs.stderr("replay")
    take, procs, frames = case.take, case.procs, case.take.n_frames
    live_dir, offline_dir = case.live_dir, case.offline_dir
    P, P_t, S, S_t = case.P, case.P_t, case.S, case.S_t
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
    assert info["q"] == offline_res.info["q"]
    if case.sharded:  # the bodies were tracked in two other processes, split 1 + 2 (or 2 + 1)
        assert sorted(len(w["bodies"]) for w in info["workers"]) == [1, 2]
        assert all(w["alive"] and not w["error"] and w["cpu_s"] > 0 for w in info["workers"])
        assert sum((w["bodies"] for w in info["workers"]), []) == list(offline_res.tracks)
    else:
        assert info["workers"] == []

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

    channels = poses_channels(case.poses.info)
    assert channels[1] == {"label": f"{bodies[0]}_X", "object": bodies[0], "type": "PositionX", "unit": "meters"}
    assert float(case.smoothed.info.desc().child("smoothing").child_value("lag_s")) == pytest.approx(0.1)


def poses_channels(info) -> list[dict[str, str]]:
    from graphmocap.live.lsl import description_children

    out = []
    for ch in description_children(info.desc().child("channels")):
        out.append({c.name(): c.child_value() for c in description_children(ch) if c.name() != "component"})
    return out
