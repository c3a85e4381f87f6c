"""Helpers of the LSL loopback tests: short takes, graphmocap subprocesses, an independent pose listener.

Every process runs with the test session's ``LSLAPICFG`` (set in ``conftest.py``: machine scope,
loopback only). Stream names carry a random suffix so tests never see each other's streams.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from graphmocap.core.readings import readings_from_planes
from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.io.take_io import write_take

_LSL_LOG = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d")  # liblsl's own log lines
_ENTRY = "from graphmocap.cli.main import entry; entry()"


def unique(name: str) -> str:
    return f"{name}-{uuid.uuid4().hex[:8]}"


def scenario_take(scenario: str, frames: int, seed: int | None = None):
    """The scenario's take, shortened to ``frames`` frames."""
    sc = load_scenario(f"scenarios/{scenario}.yaml")
    sc["duration_s"] = None
    sc["frames"] = frames
    return simulate_scenario(sc, seed)


def plates_take(n_bodies: int, frames: int, seed: int = 1, rate_hz: float = 300.0):
    """``n_bodies`` six-marker plates in a 12-camera ring (the benchmark's take), ``frames`` frames."""
    from graphmocap.sim import offset_marker_ids, plate_6, ring_rig, simulate

    bodies = offset_marker_ids([plate_6() for _ in range(n_bodies)])
    bodies = tuple(type(b)(f"plate{k}", b.marker_ids, b.points) for k, b in enumerate(bodies))
    spec = {"rate_hz": rate_hz, "frames": frames, "noise_px": 0.1, "seed": seed}
    return simulate(spec, np.random.default_rng(seed), rig=ring_rig(3), bodies=bodies)


def readings_of(take) -> np.ndarray:
    """The raw readings ``u`` (px) behind the take's planes (inverse of ``LinearCamera.plane_of``)."""
    return readings_from_planes(take.rig, take.observations.camera, take.observations.normal)


def write(take, folder: Path, form: str) -> Path:
    write_take(take, folder, readings=readings_of(take) if form == "readings" else None)
    return folder


def config_file(folder: Path, text: str = "smoother:\n  q_rotation: 0.5\n  q_translation: 0.05\n") -> Path:
    path = folder / "solver.yaml"
    path.write_text(text)
    return path


class Procs:
    """graphmocap subprocesses of one test; :meth:`cleanup` kills the ones still running (by pid)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, log: str) -> subprocess.Popen:
        out = open(self.folder / f"{log}.out", "w")  # noqa: SIM115 - closed with the process
        err = open(self.folder / f"{log}.err", "w")  # noqa: SIM115
        p = subprocess.Popen([sys.executable, "-c", _ENTRY, *args], stdout=out, stderr=err, env=dict(os.environ))
        p.log = log  # type: ignore[attr-defined]
        p.files = (out, err)  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def wait(self, p: subprocess.Popen, timeout: float = 60.0) -> int:
        rc = p.wait(timeout=timeout)
        for f in p.files:  # type: ignore[attr-defined]
            f.close()
        return rc

    def stdout(self, log: str) -> str:
        return (self.folder / f"{log}.out").read_text()

    def stderr(self, log: str) -> str:
        """stderr without liblsl's own log lines."""
        lines = (self.folder / f"{log}.err").read_text().splitlines()
        return "\n".join(line for line in lines if not _LSL_LOG.match(line))

    def cleanup(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait(timeout=10)
            for f in p.files:  # type: ignore[attr-defined]
                f.close()


def wait_for(predicate, timeout: float, what: str) -> None:
    t_end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


class Listener:
    """An independent pylsl inlet on one stream, collecting samples and timestamps in a thread."""

    def __init__(self, name: str, *, read: bool = True, buflen: int = 60) -> None:
        import pylsl

        self.pylsl = pylsl
        self.name = name
        self.read = read
        self.buflen = buflen
        self.samples: list[np.ndarray] = []
        self.stamps: list[float] = []
        self.received_at: list[float] = []
        self.info = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        pylsl = self.pylsl
        try:
            found = pylsl.resolve_bypred(f"name='{self.name}'", 1, 120.0)  # a loaded machine starts slowly
            if not found:
                raise AssertionError(f"stream {self.name!r} did not appear")
            # recover: a lost stream keeps its buffered samples (the end is told by result())
            inlet = pylsl.StreamInlet(found[0], max_buflen=self.buflen, recover=True, as_numpy=True)
            self.info = inlet.info(10.0)
            inlet.time_correction(10.0)
            inlet.open_stream(10.0)
            self._ready.set()
            try:
                while not self._stop.is_set():
                    if not self.read:
                        time.sleep(0.05)
                        continue
                    x, ts = inlet.pull_sample(timeout=0.1)
                    if x is not None:
                        self.samples.append(x)
                        self.stamps.append(ts)
                        self.received_at.append(pylsl.local_clock())
            finally:
                inlet.close_stream()
                del inlet
        except BaseException as exc:  # noqa: BLE001 - reported by result()
            self.error = exc
            self._ready.set()

    def count(self) -> int:
        """Samples so far (raises what went wrong in the listener thread)."""
        if self.error is not None:
            raise AssertionError(f"listener on {self.name!r}: {self.error}")
        return len(self.samples)

    def ready(self, timeout: float = 30.0) -> None:
        if not self._ready.wait(timeout) or self.error is not None:
            raise AssertionError(f"listener on {self.name!r}: {self.error or 'not connected'}")

    def result(self, quiet_s: float = 1.0, timeout: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
        """Stop once no sample came for ``quiet_s`` (the publisher has finished); (samples (N, C), stamps (N,))."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and self.thread.is_alive():
            last = self.received_at[-1] if self.received_at else -np.inf
            if self.pylsl.local_clock() - last >= quiet_s:
                break
            time.sleep(0.05)
        self._stop.set()
        self.thread.join(5.0)
        if self.error is not None:
            raise self.error
        if not self.samples:
            return np.zeros((0, 0)), np.zeros(0)
        return np.array(self.samples), np.array(self.stamps)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5.0)
