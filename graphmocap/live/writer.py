"""The output side of ``graphmocap live``: the two pose streams and the appending result folder.

:class:`LiveOutput` receives, in frame order, each frame's zero-latency poses (one block of 8 numbers
per body, see :data:`POSE_WIDTH`) and, every ~30 ms, the final rows that left the window (per body, one
:class:`~graphmocap.core.result.BodyTrack` chunk covering the same frames for every body). It publishes
the poses (stamped with the frame's measurement time), appends the rows to the result folder
(:class:`~graphmocap.io.results.ResultAppender`, the formatter of ``graphmocap track``) and publishes
them on the ``<name>-smoothed`` stream, and keeps the latency figures.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from graphmocap.core.model import RigidBody
from graphmocap.core.result import BodyTrack
from graphmocap.engine.graph import pose_to_row
from graphmocap.io.results import ResultAppender

__all__ = ["STATUS_CONFIDENCE", "POSE_WIDTH", "pose_channels", "pose_block", "Series", "LiveOutput", "make_outlets"]

#: Value of a body's status channel in the pose streams.
STATUS_CONFIDENCE = {"solved": 1.0, "weak": 0.9, "extrapolated": 0.75, "predicted": 0.5, "failed": 0.0}
#: Numbers per body in a pose sample: X, Y, Z, OrientationA–D (w, x, y, z), status.
POSE_WIDTH = 8


def pose_channels(bodies: tuple[RigidBody, ...]) -> list[dict[str, str]]:
    """Channels of the pose streams: ``frame``, then per body X, Y, Z, OrientationA–D, status."""
    out = [{"label": "frame", "type": "FrameIndex", "unit": "count"}]
    for b in bodies:
        for axis in "XYZ":
            out.append({"label": f"{b.name}_{axis}", "object": b.name, "type": f"Position{axis}", "unit": "meters"})
        for part, comp in zip("ABCD", "wxyz", strict=True):
            out.append(
                {
                    "label": f"{b.name}_Orientation{part}",
                    "object": b.name,
                    "type": f"Orientation{part}",
                    "unit": "normalized",
                    "component": comp,
                }
            )
        out.append({"label": f"{b.name}_status", "object": b.name, "type": "Confidence", "unit": "normalized"})
    return out


def pose_block(out: np.ndarray, pose, status: str) -> None:
    """Fill one body's :data:`POSE_WIDTH` numbers of a pose sample (``pose`` None: NaN pose)."""
    if pose is not None:
        r = pose_to_row(pose)  # x, y, z, qx, qy, qz, qw
        out[:3] = r[:3]
        out[3:7] = (r[6], r[3], r[4], r[5])  # w, x, y, z
    else:
        out[:7] = np.nan
    out[7] = STATUS_CONFIDENCE[status]


class Series:
    """A growing float array (latencies)."""

    def __init__(self) -> None:
        self.data = np.zeros(1024)
        self.n = 0

    def add(self, x: float) -> None:
        self.extend(np.array([x]))

    def extend(self, xs: np.ndarray) -> None:
        need = self.n + len(xs)
        if need > self.data.shape[0]:
            self.data = np.concatenate([self.data[: self.n], np.zeros(max(need, 2 * self.n) - self.n)])
        self.data[self.n : need] = xs
        self.n = need

    def last(self, count: int | None = None) -> np.ndarray:
        """The last ``count`` values (all when None)."""
        return self.data[max(0, self.n - count) if count else 0 : self.n]

    def stats_ms(self, prefix: str, last: int | None = None) -> dict[str, float]:
        """p50, p99, max in ms (of the ``last`` values only, when given)."""
        x = self.last(last) * 1e3
        if not x.size:
            return {f"{prefix}_p50": float("nan"), f"{prefix}_p99": float("nan"), f"{prefix}_max": float("nan")}
        p50, p99 = np.percentile(x, [50, 99])
        return {f"{prefix}_p50": float(p50), f"{prefix}_p99": float(p99), f"{prefix}_max": float(x.max())}


def make_outlets(
    pylsl,
    bodies,
    publish: str,
    rate_hz: float,
    lag_frames: int,
    source_meta: dict,
    buffer_s: float,
    *,
    channels: list[dict] | None = None,
    model: str = "fixed-lag smoother",
):
    """The pose outlet and the ``-smoothed`` outlet (XDF MoCap channel metadata, status codes, lag).

    ``channels`` (default: :func:`pose_channels` of ``bodies``) and ``model`` (the acquisition's model name)
    let ``live --points`` publish its marker channels through the same outlets.
    """
    channels = pose_channels(bodies) if channels is None else channels
    outlets = []
    for name, lagged in ((publish, False), (f"{publish}-smoothed", True)):
        info = pylsl.StreamInfo(name, "MoCap", len(channels), rate_hz, pylsl.cf_double64, name)
        desc = info.desc()
        chs = desc.append_child("channels")
        for ch in channels:
            node = chs.append_child("channel")
            for k, v in ch.items():
                node.append_child_value(k, v)
        codes = desc.append_child("status_codes")
        for st, val in STATUS_CONFIDENCE.items():
            codes.append_child_value(st, repr(val))
        acq = desc.append_child("acquisition")
        acq.append_child_value("manufacturer", "graphmocap")
        acq.append_child_value("model", f"{model}, smoothed output" if lagged else model)
        acq.append_child_value("source", source_meta["name"])
        acq.append_child_value("source_id", source_meta["source_id"])
        lag_s = lag_frames / rate_hz
        # stamps are the frames' measurement times: the processing lag is compensated in them
        acq.append_child_value("compensated_lag", repr(lag_s if lagged else 0.0))
        if lagged:
            sm = desc.append_child("smoothing")
            sm.append_child_value("lag_s", repr(lag_s))
            sm.append_child_value("lag_frames", str(lag_frames))
        # chunk_size 0: each push leaves as one chunk at once (push_sample/push_chunk push through)
        outlets.append(pylsl.StreamOutlet(info, 0, max(1, int(np.ceil(buffer_s)))))
    return outlets


class LiveOutput:
    """Publishes poses and final rows in frame order; owns the result folder once it is started.

    Parameters
    ----------
    pylsl : the module (its ``local_clock``)
    bodies : the tracked bodies (sample order)
    pose_outlet, smoothed_outlet : the pose streams
    info : ``info(last)`` → ``result.json``'s info (``last``: latency figures of the last frames only)

    Notes
    -----
    The session calls :meth:`frame_sent` with each frame's stamp before its poses can come back; a
    shard calls :meth:`poses` and :meth:`final` (from one thread at a time). :attr:`lock` serialises
    the result folder between them and the session's start/finish.
    """

    def __init__(
        self, pylsl, bodies: tuple[RigidBody, ...], pose_outlet, smoothed_outlet, info: Callable[[int | None], dict]
    ) -> None:
        self.pylsl = pylsl
        self.bodies = bodies
        self.pose_outlet, self.smoothed_outlet = pose_outlet, smoothed_outlet
        self.info = info
        self.lock = threading.Lock()
        self.writer: ResultAppender | None = None
        self.t_start = 0.0  # monotonic time the session started (for the folder's ``seconds``)
        self.flush_last = 0  # latency figures cover this many frames while running (0: all)
        self.pending: deque[tuple[int, float, float]] = deque()  # (row, stamp, taken) sent, poses not out yet
        self.stamps: deque[tuple[int, float]] = deque()  # (row, stamp) published, final rows not out yet
        self.next_row = 0  # rows [0, next_row) have their poses published
        self.frames_out = 0  # rows [0, frames_out) are in the folder
        self.status_now = {b.name: "-" for b in bodies}
        self.latency = Series()  # sample taken from the inlet → its pose pushed (s)
        self.age = Series()  # sample's timestamp → its pose pushed (s)
        self.arrival = Series()  # sample's timestamp → taken from the inlet (s): the source's side and LSL
        self.update_s = Series()  # tracker update per body and frame (s)
        self._sample = np.full(1 + POSE_WIDTH * len(bodies), np.nan)
        self._sample_row = self._sample.reshape(1, -1)  # (a view: the pose push's chunk of one sample)

    def frame_sent(self, row: int, stamp: float, taken: float) -> None:
        """Frame ``row`` (source stamp ``stamp``, taken from the inlet at ``taken``) goes to the trackers."""
        self.pending.append((row, stamp, taken))

    def poses(self, row: int, block: np.ndarray, statuses: list[str]) -> None:
        """Publish frame ``row``'s zero-latency poses: ``block`` (B · POSE_WIDTH,), per body its status."""
        r, stamp, taken = self.pending.popleft()
        if r != row:
            raise RuntimeError(f"live: poses of frame {row} arrived, expected {r}")
        sample = self._sample
        sample[0] = row
        sample[1:] = block
        # one sample as a (1, C) chunk: pylsl hands the array's buffer over (4 µs); push_sample builds a ctypes
        # array value by value (18 µs for 10 bodies). Same sample, same stamp
        self.pose_outlet.push_chunk(self._sample_row, stamp)
        self.stamps.append((row, stamp))
        self.next_row = row + 1
        for b, st in zip(self.bodies, statuses, strict=True):
            self.status_now[b.name] = st
        if taken == taken:  # NaN for rows of missing frames: no sample, no latency
            now = self.pylsl.local_clock()
            self.latency.add(now - taken)
            self.age.add(now - stamp)
            self.arrival.add(taken - stamp)

    def final(self, chunks: list[tuple[BodyTrack, int]]) -> None:
        """Final rows, per body in body order ``(rows, first frame)``, the same frames for every body."""
        rows0, first = chunks[0]
        n = rows0.n_frames
        if not n:
            return
        with self.lock:
            for b, (rows, f0) in zip(self.bodies, chunks, strict=True):
                self.writer.append(b.name, rows, f0)
                self.update_s.extend(rows.extra["latency_s"])
        out = np.full((n, self.smoothed_outlet.channel_count), np.nan)
        out[:, 0] = np.arange(first, first + n)
        for j, (rows, _) in enumerate(chunks):
            c = 1 + POSE_WIDTH * j
            out[:, c : c + 3] = rows.position
            out[:, c + 3] = rows.quat[:, 3]  # w
            out[:, c + 4 : c + 7] = rows.quat[:, :3]  # x, y, z
            out[:, c + 7] = [STATUS_CONFIDENCE[s] for s in rows.status.tolist()]
        stamps = []
        while self.stamps and self.stamps[0][0] < first + n:
            r, stamp = self.stamps.popleft()
            if r >= first:
                stamps.append(stamp)
        self.smoothed_outlet.push_chunk(out, stamps)
        self.frames_out = first + n
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Rewrite ``take.yaml``/``result.json`` when the last flush is ``flush_s`` old (the folder's promise)."""
        import time

        with self.lock:
            if self.writer is not None and self.writer.due():
                self.writer.flush(self.info(self.flush_last or None), time.monotonic() - self.t_start)
