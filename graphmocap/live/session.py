"""``graphmocap live``: track the bodies of a live LSL source frame by frame and publish their poses.

Per sample (one frame): decode the channels and turn them into every body's planes in one vectorised
step, as a take's would be (:mod:`graphmocap.live.decode`), push each body's planes through its
:class:`~graphmocap.engine.fixed_lag.recorder.FixedLagRecorder` (the code behind ``graphmocap track --method
fixed-lag``) — in this process or in shard worker processes (:mod:`graphmocap.live.shards`) — publish
the zero-latency poses, and append the rows that left the window to the result folder (and to the
``<name>-smoothed`` stream; :mod:`graphmocap.live.writer`). Every sample is processed, in order; the
numbers do not depend on timing or on the sharding.

Faults
------
* frame counter gap of at most ``max_gap_s``: the missing frames get rows (empty frames: ``predicted``,
  then ``failed`` after ``max_predicted_s``) — ``frames_missing``;
* source lost (its outlet went away): the missing frames come as a gap when it returns; no stream for
  ``end_after`` s ends the session;
* malformed samples are counted per kind (``malformed`` in ``result.json``, one warning line per kind):
  ``bad frame number`` (not an integer; skipped), ``frame number going backwards or repeated`` (skipped),
  ``frame number jumping`` (beyond ``max_gap_s``; skipped — three samples in a row that continue each
  other are taken as a restarted counter, and tracking goes on from the next row), ``timestamp going
  backwards`` (tracked; the poses carry the source's stamp), ``non-finite reading`` (the reading is
  dropped), ``unknown camera or marker in an extra slot`` (dropped), ``wrong channel count`` (a
  stream that came back under the source's name with another layout; its samples are skipped).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphmocap.core.model import Observations, Rig, RigidBody, Take
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import fixed_lag_info
from graphmocap.io.results import ResultAppender
from graphmocap.live.decode import FrameDecoder, FrameSet
from graphmocap.live.layout import END_OF_TAKE, check_against
from graphmocap.live.lsl import SOURCE_TYPE, import_pylsl, layout_of, read_rig_text, resolve, rig_yaml_of
from graphmocap.live.shards import LocalShards, ProcessShards, ShardCore, default_workers, warm_up
from graphmocap.live.writer import STATUS_CONFIDENCE, LiveOutput, make_outlets, pose_channels

__all__ = ["LiveOptions", "LiveSession", "LiveError", "STATUS_CONFIDENCE", "pose_channels"]

_RESTART_RUN = 3  # samples in a row that continue each other: a restarted frame counter


class LiveError(Exception):
    """A problem to report as one line before (or instead of) tracking (exit status 2)."""


@dataclass
class LiveOptions:
    """Settings of one live session (see ``graphmocap live --help``)."""

    source: str
    bodies: tuple[RigidBody, ...]
    out: Path
    configs: dict[str, SmootherConfig]  # per body, numeric q
    rig: Rig | None = None
    nominal_range_m: dict[int, float] = field(default_factory=dict)
    publish: str = "graphmocap-poses"
    duration_s: float | None = None
    timeout_s: float = 10.0
    end_after_s: float = 10.0
    max_gap_s: float = 10.0
    inlet_buffer_s: float = 60.0
    outlet_buffer_s: float = 10.0
    flush_s: float = 0.5
    final_updates: int = 0
    wait_subscribers_s: float = 0.0
    status_line: bool = False
    workers: int | None = None  # shard worker processes (1: every body in this process; None: by body count)


class LiveSession:
    """One ``graphmocap live`` run: resolve, check, track until the end, finish the folder.

    Parameters
    ----------
    options : LiveOptions
    log : one-line messages (warnings, notes), default: stderr
    """

    def __init__(self, options: LiveOptions, log: Callable[[str], None] | None = None) -> None:
        self.o = options
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.pylsl = import_pylsl()
        self.stop = threading.Event()
        self.stop_reason = ""
        # counters
        self.frames_received = 0
        self.frames_missing = 0
        self.samples_malformed = 0
        self.malformed: dict[str, int] = {}
        self.counter_restarts: list[list[int]] = []
        self.gaps_logged = 0
        self.output: LiveOutput | None = None
        self.shards: LocalShards | ProcessShards | None = None
        self._cpu0 = time.process_time()

    # ------------------------------------------------------------------ setup
    def _connect(self, timeout: float, open_stream: bool = True):
        info = resolve(self.o.source, timeout, stream_type=SOURCE_TYPE)
        if info is None:
            return None, None
        inlet = self.pylsl.StreamInlet(
            info,
            max_buflen=max(1, int(np.ceil(self.o.inlet_buffer_s))),
            recover=True,  # a lost inlet keeps its buffered samples; a restarted source is picked up again
            processing_flags=self.pylsl.proc_clocksync,
            as_numpy=True,
        )
        try:
            full = inlet.info(max(timeout, 2.0))
            # the first clock-offset estimate takes ~0.6 s: get it before the data flows, not on the first sample
            inlet.time_correction(max(timeout, 2.0))
            if open_stream:
                inlet.open_stream(max(timeout, 2.0))
        except (self.pylsl.util.TimeoutError, self.pylsl.util.LostError, RuntimeError):
            del inlet  # it went away while we connected: as if not found
            return None, None
        return inlet, full

    def _setup(self) -> None:
        o = self.o
        inlet, full = self._connect(o.timeout_s, open_stream=False)
        if inlet is None:
            raise LiveError(f"no LSL stream named (or with source_id) {o.source!r} appeared within {o.timeout_s:g} s")
        self.inlet = inlet
        try:
            self.layout = layout_of(full)
        except ValueError as exc:
            raise LiveError(str(exc)) from None
        rig, nominal = o.rig, o.nominal_range_m
        if rig is None and self.layout.form == "readings":
            text = rig_yaml_of(full)
            if text is not None:
                rig, nominal = read_rig_text(text)
        try:
            check_against(self.layout, o.bodies, rig)
        except ValueError as exc:
            raise LiveError(str(exc)) from None
        self.rig, self.nominal = rig, nominal
        self.source_meta = {
            "name": full.name(),
            "source_id": full.source_id(),
            "hostname": full.hostname(),
            "uid": full.uid(),
            "channels": full.channel_count(),
            "form": self.layout.form,
        }
        missing = [b.name for b in o.bodies if b.name not in o.configs]
        if missing:
            raise LiveError(f"no smoother settings for body {missing[0]!r}")
        sigmas = np.array([o.configs[b.name].default_plane_sigma_m for b in o.bodies], float)
        try:
            self.decoder = FrameDecoder(self.layout, o.bodies, sigmas, rig, nominal, self._sigma_scales())
        except ValueError as exc:
            raise LiveError(str(exc)) from None
        from graphmocap.engine.fixed_lag import FixedLagTracker

        first = o.configs[o.bodies[0].name] if o.bodies else SmootherConfig(q_rotation=0.5, q_translation=0.05)
        self.lag_frames = FixedLagTracker(first, self.layout.rate_hz).lag_frames if o.bodies else 0
        self.outlets = make_outlets(
            self.pylsl, o.bodies, o.publish, self.layout.rate_hz, self.lag_frames, self.source_meta, o.outlet_buffer_s
        )
        self.pose_outlet, self.smoothed_outlet = self.outlets
        self.output = LiveOutput(self.pylsl, o.bodies, self.pose_outlet, self.smoothed_outlet, self.info)
        self.output.flush_last = int(60 * self.layout.rate_hz)  # while running: the last minute (cheap to recompute)
        emit_every = max(1, int(round(0.03 * self.layout.rate_hz)))  # final rows leave in chunks of ~30 ms
        self.decoder.warm_up()  # (its compiled pass loads, or compiles, now: not on the first frame)
        n_workers = o.workers if o.workers is not None else default_workers(len(o.bodies))
        n_workers = max(1, min(int(n_workers), len(o.bodies)))
        if n_workers == 1:
            self.shards = LocalShards(ShardCore(o.bodies, o.configs, self.layout.rate_hz, emit_every), self.output)
            warm_up(first)
        else:
            try:
                self.shards = ProcessShards(
                    o.bodies,
                    o.configs,
                    self.layout.rate_hz,
                    emit_every,
                    n_workers,
                    self.output,
                    self._row_time,
                    self.log,
                )
            except RuntimeError as exc:
                raise LiveError(str(exc)) from None
        if o.wait_subscribers_s > 0:
            # a consumer that must not miss the first poses subscribes before the source's data flows
            t_end = time.monotonic() + o.wait_subscribers_s
            for outlet in self.outlets:
                outlet.wait_for_consumers(max(0.0, t_end - time.monotonic()))
        try:
            self.inlet.open_stream(max(o.timeout_s, 2.0))
        except (self.pylsl.util.TimeoutError, self.pylsl.util.LostError, RuntimeError):
            raise LiveError(f"the source {o.source!r} went away before its data could be opened") from None

    # ------------------------------------------------------------------ per frame
    def _shard_error(self) -> None:
        self.stop_reason = "error"
        self.stop.set()

    def _row_time(self, row: int) -> float:
        """Tracker time of result row ``row`` (rows count the frames from the first one received)."""
        return self.layout.frame_time(self.first_equiv + row)

    def _malformed(self, kind: str, where: int | str, n: int = 1, *, count_sample: bool = True) -> None:
        if kind not in self.malformed:
            self.log(
                f"graphmocap live: warning: {kind} (at frame {where}); "
                f"further ones are counted in result.json (malformed.{kind.replace(' ', '_')})"
            )
        self.malformed[kind] = self.malformed.get(kind, 0) + n
        if count_sample:
            self.samples_malformed += 1

    def _track(self, fs: FrameSet | None, row: int, stamp: float, equiv: int, taken: float = float("nan")) -> None:
        """Push frame ``row`` (``fs`` None: nothing arrived for it) to the trackers; its poses follow in order."""
        if fs is None:
            fs = FrameSet.empty(self.layout.frame_time(equiv), len(self.o.bodies))
        self.output.frame_sent(row, stamp, taken)
        self.next_row = row + 1
        self.shards.send(row, fs)

    def _counter(self, k: int) -> tuple[str, int]:
        """Classify frame counter ``k``: (``ok``|``gap``|``skip``, counter in tracker numbering)."""
        if self.last_equiv is None:
            return "ok", k
        equiv = k + self.shift
        if equiv == self.last_equiv + 1:
            self._run = None
            return "ok", equiv
        if self.last_equiv + 1 < equiv <= self.last_equiv + self.max_gap:
            self._run = None
            return "gap", equiv
        # backwards, repeated or a far jump: a restarted counter once a few samples continue each other
        if self._run is not None and k == self._run[0] + 1:
            self._run = (k, self._run[1] + 1)
        else:
            self._run = (k, 1)
        if self._run[1] >= _RESTART_RUN:
            self.shift = self.last_equiv + 1 - k
            self.counter_restarts.append([self.next_row, int(k)])
            self.log(
                f"graphmocap live: warning: the source's frame counter restarted (now {k}); "
                f"rows go on from frame {self.next_row}"
            )
            self._run = None
            return "ok", k + self.shift
        kind = "frame number jumping" if equiv > self.last_equiv else "frame number going backwards or repeated"
        self._malformed(kind, k)
        return "skip", equiv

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
        action, equiv = self._counter(d.frame)
        if action == "skip":
            return
        if self.first_equiv is None:
            self.first_equiv = equiv
            self._start_writer(equiv)
        if self.last_ts is not None and ts < self.last_ts:
            self._malformed("timestamp going backwards", d.frame)
        elif d.problems:
            for kind, n in d.problems.items():
                self._malformed(kind, d.frame, n, count_sample=False)
            self.samples_malformed += 1
        row = equiv - self.first_equiv  # a restarted counter is shifted to continue (self.shift)
        if action == "gap":
            gap = equiv - self.last_equiv - 1
            self.frames_missing += gap
            if self.gaps_logged < 20:
                self.log(
                    f"graphmocap live: frames {self.next_row}..{row - 1} missing from the source (rows predicted/failed)"
                )
                self.gaps_logged += 1
            for g in range(gap):
                # stamps of the missing frames: between the last sample's and this one's
                stamp = self.last_ts + (ts - self.last_ts) * (g + 1) / (gap + 1)
                self._track(None, self.next_row, stamp, self.last_equiv + 1 + g)
        fs, bad = self.decoder.planes(d, self.layout.frame_time(equiv))
        if bad:
            self._malformed("non-finite reading", row, bad, count_sample=False)
        self.last_equiv, self.last_ts = equiv, ts
        self._track(fs, row, ts, equiv, taken)

    def _start_writer(self, equiv: int) -> None:
        head = Take(
            self.layout.rate_hz,
            0,
            self.layout.frame_time(equiv),
            self.o.bodies,
            Observations.empty(),
            self.rig,
            {},
            {"lsl_source": self.source_meta, "source_first_frame": int(equiv)},
        )
        with_std = any(c.covariance for c in self.o.configs.values())
        with self.output.lock:
            self.output.writer = ResultAppender(
                self.o.out, head, "fixed-lag", with_std=with_std, flush_s=self.o.flush_s
            )

    # ------------------------------------------------------------------ info / status
    def _sigma_scales(self) -> np.ndarray:
        """(B,) numeric ``plane_sigma_scale`` per body; ``auto`` (it needs a whole take) is the declared noise, 1."""
        return np.array(
            [
                1.0 if isinstance(c.plane_sigma_scale, str) else float(c.plane_sigma_scale)
                for c in (self.o.configs[b.name] for b in self.o.bodies)
            ]
        )

    def info(self, last: int | None = None) -> dict:
        """``result.json``'s info; ``last``: latency figures of the last ``last`` frames only (while running)."""
        cfg = next(iter(self.o.configs.values())) if self.o.configs else SmootherConfig()
        out = self.output
        upd = out.update_s.last(last * len(self.o.bodies) if last else None)
        info = fixed_lag_info(cfg, [upd], self.shards.resets(), {})
        info["q"] = {n: [c.q_rotation, c.q_translation] for n, c in self.o.configs.items()}
        info["plane_sigma_scale"] = dict(
            zip((b.name for b in self.o.bodies), self._sigma_scales().tolist(), strict=True)
        )
        # offline's latency_ms_* is the update time; live reports arrival → pose pushed under those names
        info["update_ms_p50"] = info.pop("latency_ms_p50")
        info["update_ms_p99"] = info.pop("latency_ms_p99")
        info["update_ms_mean"] = info.pop("latency_ms_mean")
        info.update(out.latency.stats_ms("latency_ms", last))
        info.update(out.age.stats_ms("age_ms", last))
        info.update(out.arrival.stats_ms("arrival_ms", last))
        info.update(
            {
                "live": True,
                "source": self.source_meta,
                "publish": [self.o.publish, f"{self.o.publish}-smoothed"],
                "frames_received": self.frames_received,
                "frames_out": out.frames_out,
                "samples_malformed": self.samples_malformed,
                "frames_missing": self.frames_missing,
                # copies first: the collector thread may ask while the session thread counts
                "malformed": {k.replace(" ", "_"): v for k, v in dict(self.malformed).items()},
                "counter_restarts": list(self.counter_restarts),
                "stopped_by": self.stop_reason or "running",
                "final_updates": self.o.final_updates,
                "cpu_s": time.process_time() - self._cpu0,  # this process, all threads (liblsl's included)
                "workers": self.shards.workers_info(),  # [] when every body is tracked in this process
            }
        )
        return info

    def _status(self, force: bool = False) -> None:
        if not self.o.status_line:
            return
        now = time.monotonic()
        if not force and now - self._t_status < 0.5:
            return
        rate = (self.frames_received - self._n_status) / max(now - self._t_status, 1e-9)
        self._t_status, self._n_status = now, self.frames_received
        lat = self.output.latency.stats_ms("l", last=int(10 * self.layout.rate_hz))
        bodies = " ".join(f"{n}:{s}" for n, s in dict(self.output.status_now).items())
        line = (
            f"{rate:7.1f} frames/s  latency p50 {lat['l_p50']:.2f} ms p99 {lat['l_p99']:.2f} ms  "
            f"missing {self.frames_missing}  malformed {self.samples_malformed}  {bodies}"
        )
        sys.stdout.write("\r" + line[:200] + "\x1b[K")
        sys.stdout.flush()

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        """Track until end of take, ``duration_s``, SIGINT/SIGTERM or the source gone for ``end_after_s``.

        Returns ``result.json``'s info. Raises :class:`LiveError` before tracking starts.
        """
        try:
            self._setup()
        except BaseException:
            self._close_inlet()  # inlets go before the outlets they read
            self._close_shards()
            raise
        o = self.o
        self.max_gap = max(1, int(round(o.max_gap_s * self.layout.rate_hz)))
        self.last_equiv = self.first_equiv = self.last_ts = None
        self.shift, self._run, self.next_row = 0, None, 0
        self._t_status, self._n_status = time.monotonic(), 0
        self._lost_at: float | None = None  # when the source was found gone (None: present)
        self._last_sample = time.monotonic()
        self._last_probe = 0.0
        self._refused: set[str] = set()
        old = self._install_signals()
        t_start = time.monotonic()
        self.output.t_start = t_start
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if o.duration_s is not None and now - t_start >= o.duration_s:
                    self.stop_reason = "duration"
                    break
                if self._lost_at is not None and now - self._lost_at >= o.end_after_s:
                    self.stop_reason = "source gone"
                    self.log(f"graphmocap live: source gone for {o.end_after_s:g} s: finishing")
                    break
                if self.inlet is None:
                    self.shards.flush()  # the frames before the source went away
                    self._reconnect()
                    continue
                try:
                    x, ts = self.inlet.pull_sample(timeout=0.1)
                except (self.pylsl.util.LostError, self.pylsl.util.TimeoutError, RuntimeError):
                    self._gone("source lost")
                    self._close_inlet()
                    continue
                if x is None:
                    self.shards.flush()
                    if now - self._last_sample >= 1.0 and now - self._last_probe >= 1.0:
                        self._probe()
                    self._status()
                    continue
                if self._lost_at is not None:
                    self.log(f"graphmocap live: source back (frame counter {int(x[0]) if np.isfinite(x[0]) else x[0]})")
                self._lost_at = None
                self._last_sample = time.monotonic()
                self._on_sample(x, ts, self.pylsl.local_clock())
                self._send_if_caught_up()
                self._status()
            if self.stop.is_set() and not self.stop_reason:
                self.stop_reason = "signal"
            return self._finish(time.monotonic() - t_start)
        finally:
            self._restore_signals(old)
            self._close_inlet()
            self._close_shards()
            self.outlets = []
            self.pose_outlet = self.smoothed_outlet = None
            if self.output is not None:
                self.output.pose_outlet = self.output.smoothed_outlet = None

    def _close_shards(self) -> None:
        if self.shards is not None:
            self.shards.close()

    def _send_if_caught_up(self, most: int = 32) -> None:
        """Hand the frames to the shard workers once no sample waits in the inlet, a worker has run out of work,
        or ``most`` frames are held (while catching up, frames go in batches: fewer wake-ups per frame; but a
        worker never waits idle for the batch to fill)."""
        if self.shards.n_buffered == 0:
            return
        if self.shards.n_buffered >= most or self.shards.worker_idle:
            self.shards.flush()
            return
        try:
            waiting = self.inlet.samples_available() if self.inlet is not None else 0
        except Exception:  # noqa: BLE001 - a lost stream: send what we have
            waiting = 0
        if not waiting:
            self.shards.flush()

    def _gone(self, what: str) -> None:
        if self._lost_at is None:
            self._lost_at = time.monotonic()
            self.log(
                f"graphmocap live: {what} after frame {self.next_row - 1}; "
                f"waiting up to {self.o.end_after_s:g} s for it to come back"
            )

    def _probe(self) -> None:
        """No samples for a while: is the source still there (quiet), gone, or restarted under its name?"""
        self._last_probe = time.monotonic()
        info = resolve(self.o.source, 1.0, stream_type=SOURCE_TYPE)  # resolving can take ~1 s
        if info is None:
            self._gone("source gone")
        elif info.uid() != self.source_meta["uid"]:
            # a new outlet under the source's name: connect to it ourselves (checking its layout)
            self._gone("source restarted")
            self._close_inlet()

    def _reconnect(self) -> None:
        if self._lost_at is None:
            self._lost_at = time.monotonic()
        inlet, full = self._connect(0.5)
        if inlet is None:
            return
        try:
            layout = layout_of(full)
        except ValueError:
            layout = None
        if layout is None or (layout.to_dict(), layout.channels()) != (self.layout.to_dict(), self.layout.channels()):
            if full.uid() not in self._refused:
                self._refused.add(full.uid())
                self.malformed["wrong channel count"] = self.malformed.get("wrong channel count", 0) + 1
                self.log(
                    f"graphmocap live: warning: {self.o.source!r} came back with {full.channel_count()} channels "
                    f"(expected {self.layout.n_channels} in this layout): not tracked, waiting for the source"
                )
            inlet.close_stream()
            del inlet
            time.sleep(0.2)
            return
        self.inlet = inlet
        self.source_meta["uid"] = full.uid()
        self._last_sample = time.monotonic()

    def _close_inlet(self) -> None:
        inlet = getattr(self, "inlet", None)
        self.inlet = None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:  # noqa: BLE001 - a lost stream may refuse; the inlet goes anyway
                pass
            del inlet

    def _finish(self, seconds: float) -> dict:
        if self.output.writer is None:  # not one frame arrived: an empty but complete folder
            self._start_writer(0)
        self.shards.finish(self.o.final_updates)
        self._status(force=True)
        if self.o.status_line:
            sys.stdout.write("\n")
        info = self.info()
        with self.output.lock:
            self.output.writer.close(info, seconds)
        return info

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
