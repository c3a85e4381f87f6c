"""``graphmocap live --points``: track single markers (no rigid body) of a live LSL source frame by frame.

Per source sample (one frame): decode it and turn it into each marker's planes as a take's would be (the body
path's :class:`~graphmocap.live.decode.FrameDecoder`, every marker a one-marker "body"), push each marker's planes
through its :class:`~graphmocap.points.stream.MarkerStream` — the very kernel behind ``graphmocap track --points
--method fixed-lag`` — publish the frame's zero-latency positions on ``NAME`` and the lagged positions of the frame
leaving the window on ``NAME-smoothed``, and write the result folder of ``track --points --method fixed-lag``
(``points.csv`` lagged, ``points.realtime.csv``, ``points.c3d``, ``result.json``) at the end. Every sample is
processed in order, so the numbers do not depend on timing.

Pose stream layout (type ``MoCap``, double, one sample per frame, stamped with the frame's source stamp): channel 0
``frame`` (the result folder's row), then per marker ``m<id>_X, _Y, _Z`` (m), ``m<id>_status`` (1 solved,
0.5 predicted, 0 failed — position NaN) and ``m<id>_std_X, _std_Y, _std_Z`` (m). ``NAME-smoothed``: the same
channels, the lagged output, stamped with *its* frame's stamp; its description has ``smoothing/lag_s``.

Faults: a frame-counter gap up to ``max_gap_s`` becomes empty frames (rows ``predicted``, then ``failed``); a
counter going backwards, repeated or jumping further is skipped and counted (``malformed``); a source silent for
``end_after_s`` ends the session; SIGINT/SIGTERM finish the folder. The folder is written when the session ends.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphmocap.core.model import Observations, Rig, RigidBody, Take
from graphmocap.io.points_io import write_points_result
from graphmocap.live.decode import FrameDecoder
from graphmocap.live.layout import END_OF_TAKE
from graphmocap.live.lsl import SOURCE_TYPE, import_pylsl, layout_of, read_rig_text, resolve, rig_yaml_of
from graphmocap.live.writer import STATUS_CONFIDENCE, make_outlets
from graphmocap.points.config import PointsConfig
from graphmocap.points.result import PointsResult
from graphmocap.points.stream import MarkerStream, lag_frames_of, rows_to_track

__all__ = ["PointsLiveOptions", "PointsLiveSession", "PointsLiveError", "points_channels", "ROW_VALUES"]

ROW_VALUES = 7  # per marker in a pose sample: X, Y, Z, status, std_X, std_Y, std_Z


class PointsLiveError(Exception):
    """A problem to report as one line before tracking (exit status 2)."""


@dataclass
class PointsLiveOptions:
    """Settings of one ``live --points`` session.

    ``q``: WNOA PSD per marker ID (m²/s³) or one number for all (numbers: ``auto`` needs a whole take).
    ``markers``: the marker IDs to track (default: every marker of the stream).
    """

    source: str
    out: Path
    cfg: PointsConfig
    q: float | dict[int, float]
    markers: list[int] | None = None
    rig: Rig | None = None
    nominal_range_m: dict[int, float] = field(default_factory=dict)
    publish: str = "graphmocap-points"
    duration_s: float | None = None
    timeout_s: float = 10.0
    end_after_s: float = 10.0
    max_gap_s: float = 10.0
    inlet_buffer_s: float = 60.0
    outlet_buffer_s: float = 10.0
    wait_subscribers_s: float = 0.0


def points_channels(markers: list[int]) -> list[dict[str, str]]:
    """Channel metadata of the points streams (XDF MoCap style)."""
    out = [{"label": "frame", "type": "FrameIndex", "unit": "index"}]
    for m in markers:
        obj = f"m{m}"
        for ax in "XYZ":
            out.append({"label": f"{obj}_{ax}", "object": obj, "type": f"Position{ax}", "unit": "meters"})
        out.append({"label": f"{obj}_status", "object": obj, "type": "Confidence", "unit": "normalized"})
        for ax in "XYZ":
            out.append({"label": f"{obj}_std_{ax}", "object": obj, "type": f"PositionStd{ax}", "unit": "meters"})
    return out


_CONF = np.array([STATUS_CONFIDENCE["solved"], STATUS_CONFIDENCE["predicted"], 0.0, 0.0])


class PointsLiveSession:
    """One ``graphmocap live --points`` run: resolve, check, track until the end, write the folder.

    Parameters
    ----------
    options : PointsLiveOptions
    log : one-line messages (warnings, notes), default: stderr
    """

    def __init__(self, options: PointsLiveOptions, log: Callable[[str], None] | None = None) -> None:
        self.o = options
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.pylsl = import_pylsl()
        self.stop = threading.Event()
        self.stop_reason = ""
        self.frames_received = 0
        self.frames_missing = 0
        self.samples_malformed = 0
        self.malformed: dict[str, int] = {}
        self.inlet = None
        self.outlets: list = []
        self.latency: list[float] = []

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        o, pylsl = self.o, self.pylsl
        info = resolve(o.source, o.timeout_s, stream_type=SOURCE_TYPE)
        if info is None:
            raise PointsLiveError(
                f"no LSL stream named (or with source_id) {o.source!r} appeared within {o.timeout_s:g} s"
            )
        inlet = pylsl.StreamInlet(
            info,
            max_buflen=max(1, int(math.ceil(o.inlet_buffer_s))),
            recover=True,
            processing_flags=pylsl.proc_clocksync,
            as_numpy=True,
        )
        try:
            full = inlet.info(max(o.timeout_s, 2.0))
            inlet.time_correction(max(o.timeout_s, 2.0))
        except (pylsl.util.TimeoutError, pylsl.util.LostError, RuntimeError):
            raise PointsLiveError(f"the source {o.source!r} went away while connecting") from None
        self.inlet = inlet
        try:
            self.layout = layout_of(full)
        except ValueError as exc:
            raise PointsLiveError(str(exc)) from None
        rig, nominal = o.rig, o.nominal_range_m
        if rig is None and self.layout.form == "readings":
            text = rig_yaml_of(full)
            if text is not None:
                rig, nominal = read_rig_text(text)
        if self.layout.form == "readings" and rig is None:
            raise PointsLiveError("the stream sends raw readings: give --rig RIG.yaml (the stream carries none)")
        stream_markers = sorted({int(m) for m in self.layout.markers})
        if o.markers is None:
            markers = stream_markers
        else:
            markers = sorted({int(m) for m in o.markers})
            missing = [m for m in markers if m not in stream_markers]
            if missing:
                raise PointsLiveError(f"--markers: marker {missing[0]} is not in the stream")
        if not markers:
            raise PointsLiveError("the stream carries no marker")
        self.markers = markers
        qs = o.q if isinstance(o.q, dict) else {m: o.q for m in markers}
        no_q = [m for m in markers if m not in qs]
        if no_q:
            raise PointsLiveError(f"no q for marker {no_q[0]}")
        self.q = {m: float(qs[m]) for m in markers}
        self.source_meta = {
            "name": full.name(),
            "source_id": full.source_id(),
            "hostname": full.hostname(),
            "uid": full.uid(),
            "channels": full.channel_count(),
            "form": self.layout.form,
        }
        bodies = tuple(RigidBody(f"m{m}", np.array([m]), np.zeros((1, 3))) for m in markers)
        sig = np.full(len(markers), o.cfg.default_plane_sigma_m)
        try:
            self.decoder = FrameDecoder(self.layout, bodies, sig, rig, nominal)
        except ValueError as exc:
            raise PointsLiveError(str(exc)) from None
        self.decoder.warm_up()
        self.rig = rig
        rate = self.layout.rate_hz
        slots = {m: int(np.count_nonzero(self.layout.markers == m)) + int(self.layout.extra_slots) for m in markers}
        self.streams = {m: MarkerStream(m, rate, o.cfg, self.q[m], slots[m]) for m in markers}
        self.lag_frames = lag_frames_of(o.cfg, rate)
        self._warm_up()
        self.outlets = self._make_outlets()
        if o.wait_subscribers_s > 0:
            t_end = time.monotonic() + o.wait_subscribers_s
            for outlet in self.outlets:
                outlet.wait_for_consumers(max(0.0, t_end - time.monotonic()))
        try:
            self.inlet.open_stream(max(o.timeout_s, 2.0))
        except (pylsl.util.TimeoutError, pylsl.util.LostError, RuntimeError):
            raise PointsLiveError(f"the source {o.source!r} went away before its data could be opened") from None

    def _warm_up(self) -> None:
        """Load (first run: compile) the tracker's kernels on a throw-away stream, not on the first frame."""
        m = self.markers[0]
        s = MarkerStream(m, self.layout.rate_hz, self.o.cfg, self.q[m], 1)
        s.push(0.0, np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0))
        s.finish()

    def _make_outlets(self) -> list:
        return make_outlets(
            self.pylsl,
            (),
            self.o.publish,
            self.layout.rate_hz,
            self.lag_frames,
            self.source_meta,
            self.o.outlet_buffer_s,
            channels=points_channels(self.markers),
            model="points fixed-lag",
        )

    # ------------------------------------------------------------------ per frame
    def _malformed(self, kind: str, where) -> None:
        if kind not in self.malformed:
            self.log(
                f"graphmocap live: warning: {kind} (at frame {where}); "
                f"further ones are counted in result.json (malformed.{kind.replace(' ', '_')})"
            )
        self.malformed[kind] = self.malformed.get(kind, 0) + 1
        self.samples_malformed += 1

    def _sample(self, rows: dict[int, np.ndarray], row: int) -> np.ndarray:
        x = np.empty(1 + ROW_VALUES * len(self.markers))
        x[0] = row
        for j, m in enumerate(self.markers):
            r = rows[m]
            c = 1 + ROW_VALUES * j
            x[c : c + 3] = r[0:3]
            x[c + 3] = _CONF[int(r[6])]
            x[c + 4 : c + 7] = r[3:6]
        return x

    def _track(self, fs, row: int, stamp: float, taken: float) -> None:
        """Push frame ``row`` (``fs`` None: nothing arrived for it), publish its outputs."""
        rt: dict[int, np.ndarray] = {}
        lag: dict[int, np.ndarray] = {}
        t = self.layout.frame_time(self.first + row)
        for b, m in enumerate(self.markers):
            if fs is None:
                a = e = 0
                normal, offset, sigma, times = np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0)
            else:
                a, e = int(fs.bounds[b]), int(fs.bounds[b + 1])
                normal, offset, sigma, times = fs.normals[a:e], fs.offsets[a:e], fs.sigmas[a:e], fs.times[a:e]
            r, g, _ = self.streams[m].push(t, normal, offset, sigma, times - t)
            rt[m] = r
            if g is not None:
                lag[m] = g
        self.rows_rt.append(np.stack([rt[m] for m in self.markers]))
        self.stamps.append(stamp)
        self.outlets[0].push_sample(self._sample(rt, row), stamp)
        if not math.isnan(taken):
            self.latency.append(self.pylsl.local_clock() - taken)
        if lag:
            f = int(next(iter(lag.values()))[10])
            self._lagged(lag, f)

    def _lagged(self, lag: dict[int, np.ndarray], f: int) -> None:
        self.rows_lag.append(np.stack([lag[m] for m in self.markers]))
        self.outlets[1].push_sample(self._sample(lag, f), self.stamps[f])

    def _on_sample(self, x: np.ndarray, ts: float, taken: float) -> None:
        d = self.decoder.decode(x)
        if d.frame == END_OF_TAKE:
            self.stop_reason = "end of take"
            self.stop.set()
            self._close_inlet()  # before the source's outlet goes (liblsl logs a broken transmission otherwise)
            return
        self.frames_received += 1
        if d.frame < 0:
            self._malformed("bad frame number", "?")
            return
        k = int(d.frame)
        if self.first is None:
            self.first, self.last = k, k - 1
        if k <= self.last:
            self._malformed("frame number going backwards or repeated", k)
            return
        gap = k - self.last - 1
        if gap > self.max_gap:
            self._malformed("frame number jumping", k)
            return
        if d.problems:
            for kind in d.problems:
                self._malformed(kind, k)
        for g in range(gap):  # frames missing from the source: empty frames (predicted, then failed)
            self.frames_missing += 1
            stamp = self.last_ts + (ts - self.last_ts) * (g + 1) / (gap + 1)
            self._track(None, self.last + 1 + g - self.first, stamp, float("nan"))
        fs, bad = self.decoder.planes(d, self.layout.frame_time(k))
        if bad:
            self.malformed["non-finite reading"] = self.malformed.get("non-finite reading", 0) + bad
        self.last, self.last_ts = k, ts
        self._track(fs, k - self.first, ts, taken)

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        """Track until end of take, ``duration_s``, SIGINT/SIGTERM or the source silent for ``end_after_s``.

        Returns ``result.json``'s info. Raises :class:`PointsLiveError` before tracking starts.
        """
        try:
            self._setup()
        except BaseException:
            self._close()
            raise
        o = self.o
        self.max_gap = max(1, int(round(o.max_gap_s * self.layout.rate_hz)))
        self.first = None
        self.last = -1
        self.last_ts = 0.0
        self.rows_rt: list[np.ndarray] = []
        self.rows_lag: list[np.ndarray] = []
        self.stamps: list[float] = []
        old = self._install_signals()
        t_start = time.monotonic()
        last_sample = time.monotonic()
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if o.duration_s is not None and now - t_start >= o.duration_s:
                    self.stop_reason = "duration"
                    break
                if now - last_sample >= o.end_after_s:
                    self.stop_reason = "source gone"
                    self.log(f"graphmocap live: no sample from the source for {o.end_after_s:g} s: finishing")
                    break
                try:
                    x, ts = self.inlet.pull_sample(timeout=0.1)
                except (self.pylsl.util.LostError, self.pylsl.util.TimeoutError, RuntimeError):
                    time.sleep(0.1)  # recover=True: the inlet comes back with the source
                    continue
                if x is None:
                    continue
                last_sample = time.monotonic()
                self._on_sample(x, ts, self.pylsl.local_clock())
            if self.stop.is_set() and not self.stop_reason:
                self.stop_reason = "signal"
            return self._finish(time.monotonic() - t_start)
        finally:
            self._restore_signals(old)
            self._close()

    def _finish(self, seconds: float) -> dict:
        done = len(self.rows_lag)  # the frames still in the window leave now
        if self.rows_rt:
            rest = {m: s.finish() for m, s in self.streams.items()}
            for i in range(len(next(iter(rest.values())))):
                row = {m: rest[m][i] for m in self.markers}
                f = int(row[self.markers[0]][10])
                if f >= done:
                    self._lagged(row, f)
        F = len(self.rows_rt)
        start = self.layout.frame_time(self.first if self.first is not None else 0)
        times = np.array([self.layout.frame_time(self.first + k) for k in range(F)]) if F else np.zeros(0)
        tracks = {}
        rt = np.stack(self.rows_rt, 1) if F else np.zeros((len(self.markers), 0, 11))  # (M, F, ROW)
        lg = np.stack(self.rows_lag, 1) if F else rt
        for j, m in enumerate(self.markers):
            tracks[m] = rows_to_track(m, times, lg[j], rt[j], self.o.cfg)
        info = self.info()
        result = PointsResult("fixed-lag", tracks, seconds, info)
        head = Take(
            self.layout.rate_hz,
            F,
            float(start),
            (),
            Observations.empty(),
            self.rig,
            {},
            {"lsl_source": self.source_meta},
        )
        write_points_result(result, self.o.out, head)
        if any(outlet.have_consumers() for outlet in self.outlets):
            time.sleep(0.5)  # let the last samples leave before the outlets go
        return info

    def info(self) -> dict:
        """``result.json``'s info."""
        lat = np.array(self.latency) * 1e3
        stat = (lambda p: float(np.percentile(lat, p))) if lat.size else (lambda p: float("nan"))
        return {
            "settings": self.o.cfg.to_dict(),
            "markers": list(self.markers),
            "kind": "points",
            "q": {str(m): self.q[m] for m in self.markers},
            "lag_frames": self.lag_frames,
            "live": True,
            "source": self.source_meta,
            "publish": [self.o.publish, f"{self.o.publish}-smoothed"],
            "frames_received": self.frames_received,
            "frames_out": len(self.rows_rt),
            "frames_missing": self.frames_missing,
            "samples_malformed": self.samples_malformed,
            "malformed": {k.replace(" ", "_"): v for k, v in self.malformed.items()},
            "stopped_by": self.stop_reason or "running",
            "latency_ms_p50": stat(50),
            "latency_ms_p99": stat(99),
            "latency_ms_max": float(lat.max()) if lat.size else float("nan"),
        }

    def _close(self) -> None:
        self._close_inlet()
        self.outlets = []

    def _close_inlet(self) -> None:
        inlet, self.inlet = self.inlet, None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:  # noqa: BLE001 - a lost stream may refuse; the inlet goes anyway
                pass
            del inlet

    def _install_signals(self):
        if threading.current_thread() is not threading.main_thread():
            return None

        def handler(signum, frame):
            self.stop_reason = signal.Signals(signum).name
            self.stop.set()

        return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def _restore_signals(self, old) -> None:
        for s, h in (old or {}).items():
            signal.signal(s, h)
