"""Shard workers without LSL: frames in, poses and final rows out in order, also while frames are in flight."""

from __future__ import annotations

import time

import numpy as np
from _live import plates_take, readings_of, wait_for

from graphmocap.engine.config import SmootherConfig
from graphmocap.live.decode import FrameDecoder
from graphmocap.live.layout import layout_for_take, take_samples
from graphmocap.live.shards import LocalShards, ProcessShards, ShardCore
from graphmocap.live.writer import LiveOutput


class _Clock:
    @staticmethod
    def local_clock() -> float:
        return time.monotonic()


class _Outlet:
    def __init__(self, channels: int) -> None:
        self.channel_count = channels
        self.samples: list[np.ndarray] = []

    def push_sample(self, x, stamp) -> None:
        self.samples.append(np.array(x))

    def push_chunk(self, x, stamps) -> None:
        self.samples += [np.array(r) for r in x]


class _Rows:
    """Stands in for the result folder: the final rows per body, in order."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {}

    def append(self, name, rows, first) -> None:
        self.rows.setdefault(name, []).append((first, rows))

    def due(self) -> bool:
        return False


def _session(take, shards_of):
    u = readings_of(take)
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    dec = FrameDecoder(layout, take.bodies, np.full(len(take.bodies), 1e-4), take.rig)
    width = 1 + 8 * len(take.bodies)
    out = LiveOutput(_Clock, take.bodies, _Outlet(width), _Outlet(width), lambda last: {})
    out.writer = _Rows()
    cfgs = {b.name: SmootherConfig(q_rotation=0.5, q_translation=0.05, covariance=False) for b in take.bodies}
    return (
        out,
        shards_of(take.bodies, cfgs, layout, out),
        [dec.planes(dec.decode(x), layout.frame_time(k))[0] for k, x in enumerate(samples)],
    )


def test_sharded_equals_in_process_and_rows_leave_while_frames_are_in_flight():
    take = plates_take(3, 120, seed=4)
    local_out, local, frames = _session(take, lambda b, c, lay, out: LocalShards(ShardCore(b, c, 300.0, 9), out))
    for k, fs in enumerate(frames):
        local_out.frame_sent(k, float(k), float("nan"))
        local.send(k, fs)
    local.finish(0)

    out, shards, _ = _session(take, lambda b, c, lay, out: ProcessShards(b, c, 300.0, 9, 2, out, lay.frame_time, print))
    try:
        for k, fs in enumerate(frames[:-1]):
            out.frame_sent(k, float(k), float("nan"))
            shards.send(k, fs)
        shards.flush()
        # one more frame is "sent" (its poses are awaited) but not flushed: the rows of the frames
        # already answered must still reach the folder (a session that is behind always has frames in flight)
        out.frame_sent(len(frames) - 1, float(len(frames) - 1), float("nan"))
        shards.send(len(frames) - 1, frames[-1])
        wait_for(lambda: out.frames_out >= len(frames) - 1 - 30 - 9, 120, "final rows while a frame is in flight")
        assert out.next_row == len(frames) - 1
        shards.finish(0)
    finally:
        shards.close()
    assert out.next_row == out.frames_out == len(frames)
    np.testing.assert_array_equal(np.array(out.pose_outlet.samples), np.array(local_out.pose_outlet.samples))
    np.testing.assert_array_equal(np.array(out.smoothed_outlet.samples), np.array(local_out.smoothed_outlet.samples))
    for name, chunks in local_out.writer.rows.items():
        got = np.concatenate([r.position for _, r in out.writer.rows[name]])
        np.testing.assert_array_equal(got, np.concatenate([r.position for _, r in chunks]))
    assert all(w["alive"] and w["cpu_s"] > 0 for w in shards.workers_info())
