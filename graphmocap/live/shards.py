"""The trackers of ``graphmocap live``: every body in this process, or the bodies sharded over worker processes.

Bodies are independent, so ``live --workers N`` splits them into N contiguous groups, each tracked by a
worker process (start method ``spawn``: liblsl and ``fork`` do not mix). Per frame the session decodes
the sample once and sends each worker the planes of its bodies (one flat float64 buffer,
:func:`~graphmocap.live.decode.pack`); each worker pushes them through its bodies'
:class:`~graphmocap.engine.fixed_lag.recorder.FixedLagRecorder` (the code behind ``graphmocap track``) and sends
back the frame's poses and, every ``emit_every`` frames, the final rows that left the window. A
collector thread of the session puts the workers' answers back together in frame order and hands them
to :class:`~graphmocap.live.writer.LiveOutput`. The numbers do not depend on the sharding.

A worker that dies (or raises) is reported with one error line; its bodies get ``failed`` rows from
the first frame whose final row it had not delivered (the rest of the session keeps tracking).

Messages (``send_bytes``; first byte the kind): to a worker ``F`` + packed frames (one, or several
when the session catches up), ``X`` + final
updates (flush the window and stop); from a worker ``R`` ready, ``P`` + float64 ``[row, poses]`` per frame,
``C`` + pickled final rows, ``D`` + pickled ``{resets, cpu_s}`` (done), ``E`` + an error line.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import pickle
import select
import signal
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from graphmocap.core.model import RigidBody
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagRecorder
from graphmocap.live.decode import FrameSet, pack, unpack
from graphmocap.live.writer import POSE_WIDTH, STATUS_CONFIDENCE, LiveOutput, pose_block

__all__ = ["ShardCore", "LocalShards", "ProcessShards", "default_workers", "split_bodies", "warm_up"]

#: Thread counts of the numeric libraries in a worker (one core each: N workers on N cores).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
_STATUS_OF = {v: k for k, v in STATUS_CONFIDENCE.items()}
#: Bodies one core keeps at 300 Hz with room to spare (fixed-lag, 12 cameras, lagged covariance on).
BODIES_PER_CORE = 4


def default_workers(n_bodies: int, cores: int | None = None) -> int:
    """Worker processes for ``n_bodies``: 1 (in this process) up to :data:`BODIES_PER_CORE` bodies, else one per
    :data:`BODIES_PER_CORE` bodies, at most one per core."""
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
    if n_bodies <= BODIES_PER_CORE:
        return 1
    return max(1, min(cores, -(-n_bodies // BODIES_PER_CORE), n_bodies))


def split_bodies(n_bodies: int, n_workers: int) -> list[tuple[int, int]]:
    """``n_workers`` contiguous ranges ``[b0, b1)`` of bodies, sizes differing by at most one."""
    edges = np.linspace(0, n_bodies, n_workers + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def warm_up(cfg: SmootherConfig) -> None:
    """Load (first install: compile) the numba kernels before the data flows: ~3 s on the first frame otherwise."""
    from graphmocap.engine.fixed_lag import track_fixed_lag
    from graphmocap.sim.ring import ring_take

    # the settings of the session (covariance on or off takes other kernels), on a small take
    track_fixed_lag(ring_take(6, 4, 30, np.random.default_rng(0)), cfg)


class ShardCore:
    """The recorders of a group of bodies: a frame's planes in, its poses out, final rows every ``emit_every`` frames.

    Parameters
    ----------
    bodies, configs, rate_hz : the bodies, their settings (numeric q), the nominal frame rate
    emit_every : final rows are handed out after frames ``row`` with ``(row + 1) % emit_every == 0``
    first_row : the first frame pushed (a stand-in for a dead worker starts mid-take)
    """

    def __init__(
        self,
        bodies: tuple[RigidBody, ...],
        configs: dict[str, SmootherConfig],
        rate_hz: float,
        emit_every: int,
        first_row: int = 0,
    ) -> None:
        self.bodies = bodies
        self.recorders = [FixedLagRecorder(b.name, configs[b.name], rate_hz) for b in bodies]
        for rec in self.recorders:
            rec.first_frame = rec.n_pushed = rec.n_final = first_row
        self.emit_every = max(1, int(emit_every))
        self.next_row = first_row

    def frame(self, row: int, fs: FrameSet) -> tuple[np.ndarray, list[str], list | None]:
        """Push frame ``row`` (``fs``: these bodies' planes): (poses (B · POSE_WIDTH,), statuses, final rows or None)."""
        block = np.empty(POSE_WIDTH * len(self.recorders))
        statuses = []
        for j, rec in enumerate(self.recorders):
            est = rec.push(fs.body(j, row))
            pose_block(block[POSE_WIDTH * j : POSE_WIDTH * (j + 1)], est.pose, est.status)
            statuses.append(est.status)
        self.next_row = row + 1
        chunks = self.pop_final() if (row + 1) % self.emit_every == 0 else None
        return block, statuses, chunks

    def pop_final(self) -> list:
        """Per body ``(rows, first frame)``: the rows that left the window since the last call."""
        out = []
        for rec in self.recorders:
            f0 = rec.first_frame
            out.append((rec.pop_final(), f0))
        return out

    def finish(self, final_updates: int = 0) -> list:
        """Flush every window: per body ``(rows, first frame)`` of the rows not handed out yet."""
        out = []
        for rec in self.recorders:
            f0 = rec.first_frame
            out.append((rec.finish(final_updates), f0))
        return out

    def resets(self) -> dict[str, int]:
        return {rec.body: int(rec.tracker.resets) for rec in self.recorders}

    def split(self) -> np.ndarray:
        """(4,) seconds these bodies' trackers spent so far: start, factors, update, lagged covariance."""
        return np.sum([rec.tracker.split for rec in self.recorders], axis=0)


class LocalShards:
    """Every body in this process (``--workers 1``): each frame is tracked and published at once."""

    def __init__(self, core: ShardCore, output: LiveOutput) -> None:
        self.core, self.output = core, output

    def send(self, row: int, fs: FrameSet) -> None:
        block, statuses, chunks = self.core.frame(row, fs)
        self.output.poses(row, block, statuses)
        if chunks is not None:
            self.output.final(chunks)

    n_buffered = 0  # every frame is tracked as it is sent
    worker_idle = False

    def flush(self) -> None:
        pass

    def finish(self, final_updates: int) -> None:
        self.output.final(self.core.finish(final_updates))

    def resets(self) -> dict[str, int]:
        return self.core.resets()

    def workers_info(self) -> list[dict]:
        return []

    def close(self) -> None:
        pass


def _batch(parts: list[bytes]) -> bytes:
    """Packed frames as one message body: count, byte lengths (int64), the frames."""
    head = np.array([len(parts), *map(len, parts)], np.int64).tobytes()
    return head + b"".join(parts)


def _split_batch(body: bytes) -> list[bytes]:
    n = int(np.frombuffer(body, np.int64, 1)[0])
    lengths = np.frombuffer(body, np.int64, n, 8)
    at, out = 8 * (n + 1), []
    for m in lengths.tolist():
        out.append(body[at : at + m])
        at += m
    return out


class _SessionGone(Exception):
    """The session's end of the pipe is closed (or broken): the worker just ends."""


def _worker_main(conn, bodies, configs, rate_hz: float, emit_every: int) -> None:
    """A shard worker: track the frames that come in until ``X`` (or the session's end of the pipe closes)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the session stops us

    def send(data: bytes) -> None:
        try:
            conn.send_bytes(data)
        except OSError:
            raise _SessionGone from None

    try:
        core = ShardCore(bodies, configs, rate_hz, emit_every)
        t0 = time.perf_counter()
        warm_up(configs[bodies[0].name])  # the numba kernels load from the disk cache (compiled: ~10 s more)
        send(b"R" + pickle.dumps({"warm_up_s": time.perf_counter() - t0}))
        wait_s = send_s = 0.0  # waiting for frames, sending answers (a worker that keeps up mostly waits)
        while True:
            t0 = time.perf_counter()
            try:
                msg = conn.recv_bytes()
            except (EOFError, OSError):
                raise _SessionGone from None
            t1 = time.perf_counter()
            wait_s += t1 - t0
            if msg[:1] == b"F":
                # one or more frames: their poses go back in one message, then their final rows
                poses, finals = [], []
                for part in _split_batch(msg[1:]):
                    row, fs = unpack(part)
                    block, _, chunks = core.frame(row, fs)
                    poses += [[float(row)], block]
                    if chunks is not None:
                        finals.append(chunks)
                t2 = time.perf_counter()
                send(b"P" + np.concatenate(poses).tobytes())
                for chunks in finals:
                    send(b"C" + pickle.dumps(chunks, protocol=pickle.HIGHEST_PROTOCOL))
                send_s += time.perf_counter() - t2
            elif msg[:1] == b"X":
                send(b"C" + pickle.dumps(core.finish(int(msg[1:])), protocol=pickle.HIGHEST_PROTOCOL))
                done = {"resets": core.resets(), "cpu_s": time.process_time(), "wait_s": wait_s, "send_s": send_s}
                done["track_split_s"] = core.split().tolist()
                send(b"D" + pickle.dumps(done))
                return
    except _SessionGone:
        return
    except BaseException as exc:  # noqa: BLE001 - reported by the session as one line (OSError of the work too)
        try:
            conn.send_bytes(b"E" + f"{type(exc).__name__}: {' '.join(str(exc).split())}".encode())
        except OSError:
            pass


@dataclasses.dataclass
class _Worker:
    index: int
    b0: int
    b1: int
    process: mp.process.BaseProcess
    conn: mpc.Connection
    poses: deque = dataclasses.field(default_factory=deque)  # float64 [row, poses] not published yet
    outbox: list = dataclasses.field(default_factory=list)  # packed frames not sent yet
    chunks: deque = dataclasses.field(default_factory=deque)  # final rows not written yet
    chunk_end: int = 0  # end of the final rows received so far
    chunk_count: int = 0  # final-row messages received so far (the one of frame row r is ((r + 1) // emit_every))
    frames_sent: int = 0  # frames sent to it (session thread) ...
    frames_back: int = 0  # ... and whose poses came back (collector thread): the difference is its work in hand
    alive: bool = True  # messages may still come
    done: bool = False
    error: str = ""
    stand_in: ShardCore | None = None  # after a death: failed rows from stand_in_from on
    stand_in_from: int = 0
    resets: dict = dataclasses.field(default_factory=dict)
    cpu_s: float = float("nan")
    track_split_s: list = dataclasses.field(default_factory=list)  # trackers' time: start, factors, update, cov
    start_s: float = float("nan")  # spawn → ready (imports, warm-up)
    wait_s: float = float("nan")  # waiting for frames (s)
    send_s: float = float("nan")  # sending answers (s)
    warm_up_s: float = float("nan")


class ProcessShards:
    """Bodies sharded over ``n_workers`` worker processes (see the module docstring).

    Parameters
    ----------
    bodies, configs, rate_hz, emit_every : as :class:`ShardCore`
    n_workers : worker processes (at most one per body)
    output : where the poses and final rows go (from the collector thread)
    time_of : tracker time of a row (for the stand-in of a dead worker)
    log : one-line messages
    start_timeout_s : how long a worker may take to start (imports, numba cache) before the session gives up
    on_error : called (collector thread) when the results cannot be put together: the session should stop
    """

    def __init__(
        self,
        bodies: tuple[RigidBody, ...],
        configs: dict[str, SmootherConfig],
        rate_hz: float,
        emit_every: int,
        n_workers: int,
        output: LiveOutput,
        time_of: Callable[[int], float],
        log: Callable[[str], None],
        start_timeout_s: float = 300.0,
        on_error: Callable[[], None] | None = None,
    ) -> None:
        self.bodies, self.configs, self.rate_hz, self.emit_every = bodies, configs, rate_hz, emit_every
        self.output, self.time_of, self.log = output, time_of, log
        self.finishing = False
        self.final_updates = 0
        self._kick = threading.Event()  # a frame was sent (wakes the collector when no worker is left)
        self.broken = False  # the collector failed: answers are drained, nothing more is published
        self.n_buffered = 0  # frames sent to the outboxes since the last flush
        self.on_error = on_error
        self.workers: list[_Worker] = []
        ctx = mp.get_context("spawn")
        old = {k: os.environ.get(k) for k in WORKER_ENV}
        os.environ.update(WORKER_ENV)  # the spawned interpreters start with one thread per numeric library
        try:
            for i, (b0, b1) in enumerate(split_bodies(len(bodies), n_workers)):
                parent, child = ctx.Pipe(duplex=True)
                sub = {b.name: configs[b.name] for b in bodies[b0:b1]}
                p = ctx.Process(
                    target=_worker_main,
                    args=(child, bodies[b0:b1], sub, rate_hz, emit_every),
                    name=f"graphmocap-live-worker{i}",
                    daemon=True,
                )
                p.start()
                child.close()
                self.workers.append(_Worker(i, b0, b1, p, parent))
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        t_spawn = time.monotonic()
        t_end = t_spawn + start_timeout_s
        for w in self.workers:
            msg = b""
            try:
                if w.conn.poll(max(0.0, t_end - time.monotonic())):
                    msg = w.conn.recv_bytes()
            except (EOFError, OSError):
                pass
            if msg[:1] == b"R":
                w.start_s, w.warm_up_s = time.monotonic() - t_spawn, pickle.loads(msg[1:])["warm_up_s"]
            else:
                self.close()
                if msg[:1] == b"E":
                    why = msg[1:].decode(errors="replace")
                elif w.process.exitcode is not None:
                    why = f"exit code {w.process.exitcode}"
                else:
                    why = f"not ready within {start_timeout_s:g} s"
                raise RuntimeError(f"live worker {w.index} ({self._names(w)}) did not start: {why}")
        self.thread = threading.Thread(target=self._collect, name="graphmocap-live-collector", daemon=True)
        self.thread.start()

    def _names(self, w: _Worker) -> str:
        return ", ".join(b.name for b in self.bodies[w.b0 : w.b1])

    # ------------------------------------------------------------------ session side
    def send(self, row: int, fs: FrameSet) -> None:
        """Frame ``row`` to every worker (its bodies' planes only), sent at the next :meth:`flush`."""
        for w in self.workers:
            if w.stand_in is None and w.alive:
                w.outbox.append(pack(fs, row, w.b0, w.b1))
        self.n_buffered += 1

    @property
    def worker_idle(self) -> bool:
        """Some live worker has no frame in hand: buffered frames should go now, not wait for the batch."""
        return any(w.frames_sent == w.frames_back for w in self.workers if w.alive and w.stand_in is None)

    def flush(self) -> None:
        """Send the frames buffered by :meth:`send`: one message per worker (several frames when the session
        is catching up: fewer wake-ups per frame exactly when the CPU is short)."""
        for w in self.workers:
            parts, w.outbox = w.outbox, []
            if not parts or w.stand_in is not None or not w.alive:
                continue
            if not select.select([], [w.conn.fileno()], [], 0)[1] and not self._writable(w):
                continue
            try:
                w.conn.send_bytes(b"F" + _batch(parts))
                w.frames_sent += len(parts)
            except OSError:
                pass  # the collector reports the death
        self.n_buffered = 0
        self._kick.set()

    def _writable(self, w: _Worker, hung_s: float = 10.0) -> bool:
        """Wait up to ``hung_s`` for room in ``w``'s pipe; a worker that reads nothing that long is killed."""
        if select.select([], [w.conn.fileno()], [], hung_s)[1]:
            return True
        w.error = f"hung (read no frame for {hung_s:g} s)"
        w.process.kill()  # the collector sees the end of its pipe and reports it
        return False

    def finish(self, final_updates: int, timeout_s: float = 120.0) -> None:
        """Flush every window and wait for the last rows (a worker that does not answer counts as dead)."""
        self.flush()
        self.final_updates = int(final_updates)
        self.finishing = True
        for w in self.workers:
            if w.stand_in is None:
                try:
                    w.conn.send_bytes(b"X" + str(self.final_updates).encode())
                except OSError:
                    pass
        self._kick.set()
        self.thread.join(timeout_s)
        if self.thread.is_alive():
            for w in self.workers:
                if w.alive:
                    w.error = w.error or f"no answer within {timeout_s:g} s at the end"
                    w.process.kill()
            self.thread.join(30.0)

    def resets(self) -> dict[str, int]:
        out = {}
        for w in self.workers:
            out.update(w.resets)
        return out

    def workers_info(self) -> list[dict]:
        return [
            {
                "pid": w.process.pid,
                "bodies": [b.name for b in self.bodies[w.b0 : w.b1]],
                "alive": w.stand_in is None,
                "error": w.error,
                "cpu_s": w.cpu_s,
                "start_s": w.start_s,
                "wait_s": w.wait_s,
                "send_s": w.send_s,
                "track_split_s": w.track_split_s,
                "warm_up_s": w.warm_up_s,
            }
            for w in self.workers
        ]

    def close(self) -> None:
        for w in self.workers:
            try:
                w.conn.close()
            except OSError:
                pass
        for w in self.workers:
            w.process.join(5.0)
            if w.process.is_alive():
                w.process.kill()
                w.process.join(5.0)

    # ------------------------------------------------------------------ collector thread
    def _collect(self) -> None:
        while True:
            live = {w.conn: w for w in self.workers if w.alive}
            if not live:
                if self.finishing:
                    break
                # every worker gone: the stand-ins answer each frame as it is sent
                self._kick.wait(0.5)
                self._kick.clear()
            for conn in mpc.wait(list(live), timeout=0.5) if live else ():
                self._receive(live[conn])
            self._guarded(self._publish)
        self._guarded(self._publish)
        for w in self.workers:
            if w.stand_in is not None and not self.broken:
                w.chunks.append(w.stand_in.finish(self.final_updates))
        self._guarded(self._emit)

    def _guarded(self, step: Callable[[], None]) -> None:
        """Run ``step``; a failure is one error line, and from then on the answers are only drained (the
        workers never block on a full pipe) while the session stops."""
        if self.broken:
            for w in self.workers:
                w.poses.clear()
                w.chunks.clear()
            return
        try:
            step()
        except Exception as exc:  # noqa: BLE001 - one line, the session finishes what it has
            self.broken = True
            self.log(
                f"graphmocap live: error: putting the workers' results together failed: {type(exc).__name__}: {exc}"
            )
            if self.on_error is not None:
                self.on_error()

    def _receive(self, w: _Worker) -> None:
        try:
            msg = w.conn.recv_bytes()
        except (EOFError, OSError):
            self._died(w)
            return
        kind = msg[:1]
        if kind == b"P":  # [row, poses] of one or more frames
            poses = np.frombuffer(msg[1:], float).reshape(-1, 1 + POSE_WIDTH * (w.b1 - w.b0))
            w.poses.extend(poses)
            w.frames_back += poses.shape[0]
        elif kind == b"C":
            chunks = pickle.loads(msg[1:])
            w.chunks.append(chunks)
            w.chunk_end = chunks[0][1] + chunks[0][0].n_frames
            w.chunk_count += 1
        elif kind == b"D":
            done = pickle.loads(msg[1:])
            w.resets, w.cpu_s, w.wait_s, w.send_s = done["resets"], done["cpu_s"], done["wait_s"], done["send_s"]
            w.track_split_s = done.get("track_split_s", [])
            w.alive, w.done = False, True
        elif kind == b"E":
            w.error = msg[1:].decode(errors="replace")
            self._died(w)

    def _died(self, w: _Worker) -> None:
        """``w`` is gone: its bodies get failed rows from the first frame whose final row it did not deliver."""
        w.alive = False
        w.process.join(2.0)
        code = w.process.exitcode
        if code is None:  # its pipe ended while it runs: make sure it is gone, so that a send to it fails at once
            w.process.kill()
            w.process.join(5.0)
        w.error = w.error or (f"exit code {code}" if code is not None else "its pipe closed while it ran; killed")
        why = w.error
        s = w.chunk_end
        bodies = self.bodies[w.b0 : w.b1]
        w.stand_in = ShardCore(bodies, self.configs, self.rate_hz, self.emit_every, first_row=s)
        w.stand_in_from = s
        self.log(
            f"graphmocap live: error: worker {w.index} (pid {w.process.pid}, bodies {self._names(w)}) died ({why}); "
            f"those bodies are failed from frame {s} on"
        )
        for r in range(s, self.output.next_row):  # rows already published: their final rows are lost
            self._stand_in_frame(w, r)

    def _stand_in_frame(self, w: _Worker, row: int) -> np.ndarray:
        block, _, chunks = w.stand_in.frame(row, FrameSet.empty(self.time_of(row), w.b1 - w.b0))
        # the stand-in starts at the end of the worker's last final rows, before the frame that sent them:
        # the (empty) final rows of the frames up to that one were the worker's
        if chunks is not None and (row + 1) // self.emit_every > w.chunk_count:
            w.chunks.append(chunks)
            w.chunk_count += 1
        return block

    def _publish(self) -> None:
        """Publish every frame whose poses are all in (frame order), then the final rows that are complete."""
        out = self.output
        while out.pending:
            row = out.pending[0][0]
            blocks = []
            for w in self.workers:
                while w.poses and int(w.poses[0][0]) < row:
                    w.poses.popleft()  # a dead worker's poses of frames its stand-in covers
                if w.stand_in is not None and row >= w.stand_in_from:
                    blocks.append(None)
                elif w.poses:
                    blocks.append(w.poses[0])
                else:
                    break  # wait for this worker
            if len(blocks) < len(self.workers):
                break
            parts = []
            for w, x in zip(self.workers, blocks, strict=True):
                if x is None:
                    parts.append(self._stand_in_frame(w, row))
                else:
                    w.poses.popleft()
                    parts.append(x[1:])
            block = np.concatenate(parts)
            statuses = [_STATUS_OF[float(c)] for c in block[POSE_WIDTH - 1 :: POSE_WIDTH]]
            out.poses(row, block, statuses)
        self._emit()

    def _emit(self) -> None:
        while self.workers and all(w.chunks for w in self.workers):
            chunks = []
            for w in self.workers:
                chunks += w.chunks.popleft()
            self.output.final(chunks)
