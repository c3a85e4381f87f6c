"""``graphmocap live`` under faults, in a real LSL loopback: every fault gives the rows it must, no crash.

* the source killed mid-take, a stream with another layout under its name, the source back: the missing
  frames are rows (``predicted``, then ``failed``), tracking resumes — equal to offline on the take
  with those frames emptied;
* malformed samples of each kind: counted, one warning line per kind, the rest tracked as offline;
* SIGTERM / SIGINT / --duration finish the folder; SIGKILL leaves a readable folder missing at most ~1 s;
* a shard worker killed mid-take: one error line, its bodies ``failed`` from then on, the others tracked,
  every row written and published, the session ends normally;
* bodies/rig that do not match the stream, no stream, ``auto`` q: one error line, exit status 2.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import time

import numpy as np
import pytest
from _live import Listener, Procs, config_file, plates_take, readings_of, scenario_take, unique, wait_for, write

from graphmocap.cli.main import main
from graphmocap.core.model import Take
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import track_fixed_lag
from graphmocap.io.results import read_result
from graphmocap.io.take_io import read_take, read_take_with_readings

pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is not usable on this machine")

CFG = SmootherConfig(q_rotation=0.5, q_translation=0.05)


def without(take: Take, keep: np.ndarray) -> Take:
    """``take`` with only the observation rows where ``keep`` holds."""
    return dataclasses.replace(take, observations=take.observations.select(keep))


def assert_rows_equal(folder, expected, tol=1e-9):
    got = read_result(folder)[0]
    for name, want in expected.tracks.items():
        have = got.tracks[name]
        assert have.n_frames == want.n_frames
        np.testing.assert_array_equal(have.status, want.status)
        np.testing.assert_array_equal(np.isnan(have.position), np.isnan(want.position))
        assert np.nanmax(np.abs(have.position - want.position), initial=0.0) <= tol
        rt_have, rt_want = have.extra["realtime_position"], want.extra["realtime_position"]
        assert np.nanmax(np.abs(rt_have - rt_want), initial=0.0) <= tol
    return got


def info_of(folder) -> dict:
    return json.loads((folder / "result.json").read_text())["info"]


def test_source_killed_other_layout_then_back(tmp_path):
    take = scenario_take("optotrak_strobed", 400)  # 100 Hz: frames 150..249 missing = 1 s > max_predicted_s
    folder = write(take, tmp_path / "take", "readings")
    other = write(scenario_take("default", 30), tmp_path / "other", "planes")
    cfg = config_file(tmp_path)
    src, pub = unique("src"), unique("poses")
    procs = Procs(tmp_path)
    poses = smoothed = None
    try:
        live = procs.start(
            *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
            *("--out", str(tmp_path / "live"), "--publish", pub, "--wait-subscribers", "120", "--timeout", "120"),
            *("--end-after", "30"),
            log="live",
        )
        poses = Listener(pub)
        smoothed = Listener(f"{pub}-smoothed", read=False)  # --wait-subscribers waits for both streams
        first = procs.start(
            *("replay", str(folder), "--name", src, "--speed", "4", "--wait", "120", "--stop-frame", "150", "--hold"),
            log="replay1",
        )
        wait_for(lambda: poses.count() >= 150, 180, "150 poses before the kill")
        first.send_signal(signal.SIGKILL)
        procs.wait(first)
        intruder = procs.start("replay", str(other), "--name", src, "--hold", log="intruder")
        wait_for(lambda: "came back with" in procs.stderr("live"), 60, "live to refuse the other layout")
        intruder.send_signal(signal.SIGKILL)
        procs.wait(intruder)
        back = procs.start(
            *("replay", str(folder), "--name", src, "--speed", "4", "--wait", "120", "--start-frame", "250"),
            log="replay2",
        )
        assert procs.wait(back, 90) == 0, procs.stderr("replay2")
        assert procs.wait(live, 90) == 0, procs.stderr("live")
        P, _ = poses.result()
    finally:
        for lst in (poses, smoothed):
            if lst is not None:
                lst.stop()
        procs.cleanup()

    frames = read_take(folder)
    keep = (frames.observations.frame < 150) | (frames.observations.frame >= 250)
    expected = track_fixed_lag(without(frames, keep), CFG)
    got = assert_rows_equal(tmp_path / "live", expected)
    status = got.tracks["tool"].status
    # the gap: carried by the motion prior, then lost after max_predicted_s (0.5 s), then found again
    gap = status[150:250]
    n_pred = int(np.argmax(gap == "failed"))
    assert n_pred > 0 and (gap[:n_pred] == "predicted").all() and (gap[n_pred:] == "failed").all()
    assert (status[260:] == "solved").mean() > 0.9
    info = info_of(tmp_path / "live")
    assert info["frames_missing"] == 100 and info["frames_out"] == 400 and info["frames_received"] == 300
    assert info["malformed"] == {"wrong_channel_count": 1}
    # the pose outlet kept running through the outage: every row, the gap included, was published
    np.testing.assert_array_equal(P[:, 0], np.arange(400))
    err = procs.stderr("live")
    assert "frames 150..249 missing" in err and err.count("warning:") == 1


def test_malformed_samples_counted_and_skipped(tmp_path):
    from graphmocap.live.layout import END_OF_TAKE, layout_for_take, take_samples
    from graphmocap.live.lsl import rig_text, source_info

    base = scenario_take("wrong_ids", 90, seed=3)
    folder = write(base, tmp_path / "take", "readings")
    take, u = read_take_with_readings(folder)
    layout = layout_for_take(take, u)
    assert layout.extra_slots >= 1
    samples = take_samples(take, u, layout, 0, take.n_frames)
    stamps0 = 100.0 + np.arange(take.n_frames) / take.rate_hz
    obs = take.observations
    keep = np.ones(len(obs), bool)
    # a frame from 10 on with readings: one of +inf (outside the NaN convention) is dropped
    seen = np.isfinite(samples[:, 1 : 1 + layout.n_slots])
    k_inf = 10 + int(np.flatnonzero(seen[10:].any(axis=1))[0])
    slot = int(np.flatnonzero(seen[k_inf])[0])
    samples[k_inf, 1 + slot] = np.inf
    row = np.flatnonzero(
        (obs.frame == k_inf) & (obs.camera == layout.cameras[slot]) & (obs.marker == layout.markers[slot])
    )
    keep[row[0]] = False
    # a frame from 20 on whose last extra slot is unused: it names camera 999
    x0 = 1 + layout.n_slots + layout.n_time_channels + (layout.extra_slots - 1) * layout.extra_width
    k_cam = 20 + int(np.flatnonzero(np.isnan(samples[20:29, x0 + 2]))[0])
    samples[k_cam, x0 : x0 + 4] = (999, take.bodies[0].marker_ids[0], 100.0, 0.0)
    order: list[tuple[np.ndarray, float]] = []
    for k in range(take.n_frames):
        stamp = stamps0[k] - (0.01 if k == 50 else 0.0)  # frame 50 stamped before frame 49
        order.append((samples[k], stamp))
        bad = samples[k].copy()
        if k == 30:
            order.append((samples[k], stamp))  # repeated
        if k == 40:
            bad[0] = 40 + 10**6  # far jump (beyond --max-gap)
            order.append((bad, stamp))
        if k == 60:
            bad[0] = 60.5  # not a frame number
            order.append((bad, stamp))
        if k == 70:
            bad[0] = 3  # backwards
            order.append((bad, stamp))
    end = np.full(layout.n_channels, np.nan)
    end[0] = END_OF_TAKE
    order.append((end, stamps0[-1] + 0.01))

    src = unique("src")
    outlet = pylsl.StreamOutlet(source_info(layout, src, src, rig_text(take.rig, None)), 0, 30)
    procs = Procs(tmp_path)
    cfg = config_file(tmp_path)
    try:
        live = procs.start(
            *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
            *("--out", str(tmp_path / "live"), "--timeout", "120", "--max-gap", "1"),
            log="live",
        )
        assert outlet.wait_for_consumers(60)
        outlet.push_chunk(np.array([s for s, _ in order]), [t for _, t in order])
        assert procs.wait(live, 90) == 0, procs.stderr("live")
    finally:
        procs.cleanup()
        del outlet

    expected = track_fixed_lag(without(take, keep), CFG)
    assert_rows_equal(tmp_path / "live", expected)
    info = info_of(tmp_path / "live")
    assert info["malformed"] == {
        "non-finite_reading": 1,
        "unknown_camera_or_marker_in_an_extra_slot": 1,
        "frame_number_going_backwards_or_repeated": 2,
        "frame_number_jumping": 1,
        "timestamp_going_backwards": 1,
        "bad_frame_number": 1,
    }
    assert info["samples_malformed"] == 7 and info["frames_missing"] == 0
    assert info["frames_received"] == take.n_frames + 4 and info["frames_out"] == take.n_frames
    warnings = [line for line in procs.stderr("live").splitlines() if "warning:" in line]
    assert len(warnings) == 6, warnings
    assert "Traceback" not in procs.stderr("live")


def test_sigterm_duration_and_sigkill(tmp_path):
    take = scenario_take("optotrak_strobed", 300)
    folder = write(take, tmp_path / "take", "readings")
    cfg = config_file(tmp_path)
    src = unique("src")
    pubs = {k: unique(k) for k in ("term", "int", "kill", "dur")}
    procs = Procs(tmp_path)
    listeners = {}
    try:
        lives = {
            k: procs.start(
                *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
                *("--out", str(tmp_path / k), "--publish", pub, "--timeout", "120", "--wait-subscribers", "120"),
                *(("--duration", "2") if k == "dur" else ()),
                log=k,
            )
            for k, pub in pubs.items()
        }
        listeners = {k: Listener(pubs[k]) for k in pubs}
        smoothed = [Listener(f"{pub}-smoothed", read=False) for pub in pubs.values()]
        replay = procs.start("replay", str(folder), "--name", src, "--loop", "--wait", "120", log="replay")  # 100 Hz
        wait_for(lambda: min(listeners[k].count() for k in ("term", "int", "kill")) >= 150, 180, "150 poses")
        lives["kill"].send_signal(signal.SIGKILL)
        n_kill = listeners["kill"].count()
        lives["term"].send_signal(signal.SIGTERM)
        lives["int"].send_signal(signal.SIGINT)  # Ctrl-C
        assert procs.wait(lives["term"], 60) == 0, procs.stderr("term")
        assert procs.wait(lives["int"], 60) == 0, procs.stderr("int")
        assert procs.wait(lives["dur"], 60) == 0, procs.stderr("dur")
        assert procs.wait(lives["kill"], 10) == -signal.SIGKILL
        replay.send_signal(signal.SIGTERM)
        assert procs.wait(replay, 30) == 0
        P, _ = listeners["term"].result()
    finally:
        for lst in [*listeners.values(), *smoothed]:
            lst.stop()
        procs.cleanup()

    term = read_result(tmp_path / "term")[0].tracks["tool"]
    info = info_of(tmp_path / "term")
    assert info["stopped_by"] == "SIGTERM"
    # the window was flushed: every frame tracked is a row, and every row was published
    assert term.n_frames == info["frames_out"] == info["frames_received"] == P.shape[0]
    assert info_of(tmp_path / "dur")["stopped_by"] == "duration"
    stopped = read_result(tmp_path / "int")[0].tracks["tool"]
    assert (
        info_of(tmp_path / "int")["stopped_by"] == "SIGINT"
        and stopped.n_frames == info_of(tmp_path / "int")["frames_out"]
    )
    # SIGKILL: a readable folder that lost at most the window and one second (100 Hz) of frames
    killed = read_result(tmp_path / "kill")[0].tracks["tool"]
    assert killed.n_frames >= n_kill - 10 - 100 - 5
    assert info_of(tmp_path / "kill")["stopped_by"] == "running"
    # same source, same numbers where both tracked the same frames from the same first frame on
    assert killed.n_frames > 50
    common, i, j = np.intersect1d(killed.time, term.time, return_indices=True)
    if killed.time[0] == term.time[0]:
        np.testing.assert_array_equal(killed.position[i], term.position[j])


def test_dead_worker_reported_its_bodies_failed_rest_tracked(tmp_path):
    take = plates_take(2, 900, seed=5)  # 3 s at 300 Hz, played in real time
    folder = write(take, tmp_path / "take", "readings")
    cfg = config_file(tmp_path)
    src, pub = unique("src"), unique("poses")
    out = tmp_path / "live"
    procs = Procs(tmp_path)
    listener = None
    try:
        live = procs.start(
            *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
            *("--out", str(out), "--publish", pub, "--timeout", "120", "--wait-subscribers", "120", "--workers", "2"),
            log="live",
        )
        listener = Listener(pub)
        smoothed = Listener(f"{pub}-smoothed", read=False)
        replay = procs.start("replay", str(folder), "--name", src, "--wait", "120", log="replay")
        wait_for(lambda: listener.count() >= 300, 180, "300 poses")
        wait_for(lambda: (out / "result.json").exists() and info_of(out)["workers"], 30, "the workers in result.json")
        victim = info_of(out)["workers"][1]
        import os

        os.kill(victim["pid"], signal.SIGKILL)
        n_at_kill = listener.count()
        assert procs.wait(live, 120) == 0, procs.stderr("live")
        assert procs.wait(replay, 60) == 0
        P, _ = listener.result()
    finally:
        for lst in (listener, smoothed):
            if lst is not None:
                lst.stop()
        procs.cleanup()
    err = [line for line in procs.stderr("live").splitlines() if "error" in line]
    assert len(err) == 1 and "worker 1" in err[0] and "plate1" in err[0] and "died" in err[0], err
    info = info_of(out)
    assert info["stopped_by"] == "end of take" and info["frames_out"] == take.n_frames
    w = info["workers"][1]
    assert w["bodies"] == ["plate1"] and not w["alive"] and "-9" in w["error"]
    res = read_result(out)[0]
    alive, dead = res.tracks["plate0"], res.tracks["plate1"]
    assert alive.n_frames == dead.n_frames == take.n_frames == P.shape[0]
    np.testing.assert_array_equal(P[:, 0], np.arange(take.n_frames))
    # the dead worker's body: solved up to some frame before the kill, failed from there on
    s = int(np.flatnonzero(dead.status != "failed").max()) + 1
    assert 100 < s <= n_at_kill + 30 and np.all(dead.status[s:] == "failed")
    # its status channel: the poses published before the death were its own, every later one is failed
    assert np.all(P[n_at_kill + 100 :, 1 + 8 + 7] == 0.0) and (P[: s - 40, 1 + 8 + 7] > 0).mean() > 0.9
    # the other body is tracked to the end
    assert (alive.status[s:] == "solved").mean() > 0.9
    assert np.all(P[-100:, 1 + 7] > 0)


def test_mismatched_bodies_or_rig_one_line_before_anything(tmp_path, capsys):
    from graphmocap.live.layout import layout_for_take
    from graphmocap.live.lsl import rig_text, source_info

    take = scenario_take("optotrak_strobed", 20)
    u = readings_of(take)
    layout = layout_for_take(take, u)
    src = unique("src")
    outlet = pylsl.StreamOutlet(source_info(layout, src, src, rig_text(take.rig, None)), 0, 10)
    plate = write(scenario_take("default", 5), tmp_path / "plate", "planes")
    tool = write(take, tmp_path / "tool", "readings")
    cfg = config_file(tmp_path)
    # a rig without the stream's last camera
    rig_text_short = (tool / "rig.yaml").read_text()
    cut = rig_text_short.rfind("- id:")
    (tmp_path / "rig2.yaml").write_text(rig_text_short[:cut])
    try:
        cases = [
            (["--bodies", str(plate / "bodies.yaml")], "of body 'plate' is not in the stream"),
            (
                ["--bodies", str(tool / "bodies.yaml"), "--rig", str(tmp_path / "rig2.yaml")],
                "of the stream is not in the rig",
            ),
        ]
        for extra, message in cases:
            out = tmp_path / unique("out")
            rc = main(["live", "--source", src, "--config", str(cfg), "--out", str(out), "--timeout", "30", *extra])
            err = capsys.readouterr().err.strip().splitlines()
            assert rc == 2
            assert len(err) == 1 and message in err[0], err
            assert not out.exists()  # nothing started
    finally:
        del outlet


def test_no_stream_exits_2_within_timeout(tmp_path, capsys):
    tool = write(scenario_take("optotrak_strobed", 5), tmp_path / "tool", "readings")
    cfg = config_file(tmp_path)
    t0 = time.monotonic()
    name = unique("nobody")
    rc = main(
        ["live", "--source", name, "--bodies", str(tool / "bodies.yaml"), "--config", str(cfg)]
        + ["--out", str(tmp_path / "o"), "--timeout", "1"]
    )
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"no LSL stream named (or with source_id) '{name}'" in err[0]
    assert elapsed < 5.0
    # 'auto' q needs a whole take: live says so (before looking for any stream)
    auto = config_file(tmp_path, "smoother:\n  q_rotation: auto\n  q_translation: 0.05\n")
    rc = main(
        [
            "live",
            "--source",
            name,
            "--bodies",
            str(tool / "bodies.yaml"),
            "--config",
            str(auto),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--q-from" in err[0]
