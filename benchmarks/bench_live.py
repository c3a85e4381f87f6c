"""End-to-end latency of ``graphmocap replay`` → ``graphmocap live`` → an LSL inlet (a benchmark, not a test).

A simulated take (12-camera ring, N six-marker plates, 300 Hz, raw readings) is replayed in real time
by ``graphmocap replay``'s function (one process, the take simulated in memory) into ``graphmocap live``
(another, with ``--workers`` shard processes of its own); this script subscribes to the pose stream and
stamps every sample's arrival with ``pylsl.local_clock`` (one ``pull_sample`` per sample). The latency of
a frame is arrival − the sample's timestamp (the frame's measurement time, i.e. when replay sent it).

Reported per (bodies, workers): frames sent, pose samples received, frames lost (sent − received; 0
without faults; frames still queued when live stops ``--grace`` s after the take's end count as lost),
end-to-end latency p50/p99/max, where it goes (replay pushing late after the stamp; stamp → live took
the sample; live's sample → pose pushed), the tracker update per body, CPU use per process (process time
/ wall time; 100 % = one core): live's main process, each shard worker, the replay, this script's
inlets; and, when live does not keep up, how long after the last frame it finished (the backlog).

    python benchmarks/bench_live.py --seconds 60 --bodies 1 10                # live's default workers
    python benchmarks/bench_live.py --seconds 60 --bodies 10 --workers 1 2     # side by side
    python benchmarks/bench_live.py --seconds 10 --bodies 1 --pull-chunk-too   # the first version's inlet too
    python benchmarks/bench_live.py --seconds 10 --bodies 1 --json live.json
    python benchmarks/bench_live.py --seconds 30 --bodies 1 8 --strobe      # 24 cameras, strobed (issue 21)

Every process uses a copy of the repository's machine-scope LSL configuration (loopback only) on
ports of this run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from graphmocap.io.take_io import write_take
from graphmocap.live.lsl import private_config
from graphmocap.sim import offset_marker_ids, plate_6, ring_rig, simulate

if "--replay" not in sys.argv:
    # machine scope on ports of this run (set before pylsl is imported; the processes started inherit it)
    _cfg_dir = tempfile.mkdtemp(prefix="bench-live-lsl-")
    os.environ["LSLAPICFG"] = str(private_config(_cfg_dir, 30000 + 100 * (os.getpid() % 20)))

_ENTRY = "from graphmocap.cli.main import entry; entry()"


def make_take(n_bodies: int, seconds: float, rate_hz: float, seed: int, strobe: bool = False):
    """The benchmark's take: a 12-camera ring; with ``strobe`` a 24-camera ring (``strobed_24``'s rig size) with
    sequentially strobed markers (marker ``j`` of all ``M`` at ``t + jΔt/M``: timed planes, issue 21)."""
    rig = ring_rig(6 if strobe else 3)  # 24 / 12 cameras
    bodies = offset_marker_ids([plate_6() for _ in range(n_bodies)])
    bodies = tuple(type(b)(f"plate{k}", b.marker_ids, b.points) for k, b in enumerate(bodies))
    spec = {"rate_hz": rate_hz, "frames": int(round(seconds * rate_hz)), "noise_px": 0.1, "seed": seed}
    if strobe:
        spec["strobe"] = True
    return simulate(spec, np.random.default_rng(seed), rig=rig, bodies=bodies)


def readings_of(take) -> np.ndarray:
    obs = take.observations
    u = np.empty(len(obs))
    for cam in take.rig.cameras:
        rows = obs.camera == cam.id
        nc = obs.normal[rows] @ cam.rotation  # n_c = Rᵀ n ∝ (1, 0, −(u − u0)/f)
        u[rows] = cam.principal_point_px - cam.focal_length_px * nc[:, 2] / nc[:, 0]
    return u


def listen(
    name: str, got: list, ready: threading.Event, stop: threading.Event, chunk_timeout: float = 0.0, expect: int = 0
) -> None:
    """Receive ``name``'s samples into ``got`` until ``stop``, or until ``expect`` (> 0) arrived: an inlet closed
    before live closes its outlets (liblsl logs "transmission broke off" for an inlet left open)."""
    import pylsl

    from graphmocap.live.lsl import resolve

    found = resolve(name, 900.0)  # the replay simulates first
    inlet = pylsl.StreamInlet(found, max_buflen=120, recover=True)
    inlet.time_correction(10.0)
    inlet.open_stream(10.0)
    ready.set()
    while not stop.is_set() and not (expect and len(got) >= expect):
        if chunk_timeout > 0:  # the first version of this benchmark (--pull-chunk-too: side by side)
            chunk, stamps = inlet.pull_chunk(timeout=chunk_timeout, max_samples=4096)
            now = pylsl.local_clock()
            got.extend((x[0], ts, now) for x, ts in zip(chunk, stamps, strict=True))
            continue
        # one sample at a time, stamped as it arrives: pull_chunk(timeout=T) waits until max_samples came or T
        # passed, which alone added ~T/2 to every figure (the "27 ms" of the first measurement, T = 50 ms)
        x, ts = inlet.pull_sample(timeout=0.1)
        if x is not None:
            got.append((x[0], ts, pylsl.local_clock()))
    inlet.close_stream()
    del inlet


def run_one(
    n_bodies: int,
    seconds: float,
    rate_hz: float,
    work: Path,
    grace: float,
    workers: int | None,
    chunk_too: bool,
    covariance: bool = True,
    strobe: bool = False,
) -> dict:
    # the take's bodies (and rig) as files for live; the replay process simulates the take in memory (a
    # 10-body minute is 13 million readings: writing and parsing that CSV would dominate the run)
    work.mkdir(parents=True, exist_ok=True)
    take = make_take(n_bodies, 0.1, rate_hz, seed=n_bodies, strobe=strobe)
    folder = work / f"take{n_bodies}"
    write_take(take, folder, readings=readings_of(take))
    cfg = work / "solver.yaml"
    cfg.write_text(f"smoother:\n  q_rotation: 0.5\n  q_translation: 0.05\n  covariance: {str(covariance).lower()}\n")
    src, pub = f"bench-src-{uuid.uuid4().hex[:6]}", f"bench-poses-{uuid.uuid4().hex[:6]}"
    env = dict(os.environ)
    live = subprocess.Popen(
        [sys.executable, "-c", _ENTRY, "live", "--source", src, "--bodies", str(folder / "bodies.yaml")]
        + ["--config", str(cfg), "--out", str(work / f"live{n_bodies}"), "--publish", pub]
        + ["--wait-subscribers", "900", "--timeout", "900", "--end-after", "10", "--duration", str(seconds + grace)]
        + (["--workers", str(workers)] if workers is not None else []),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    got: list = []
    n = int(round(seconds * rate_hz))
    stop, ready, ready2 = threading.Event(), threading.Event(), threading.Event()
    threads = [
        threading.Thread(target=listen, args=(pub, got, ready, stop), kwargs={"expect": n}, daemon=True),
        threading.Thread(target=listen, args=(f"{pub}-smoothed", [], ready2, stop), kwargs={"expect": n}, daemon=True),
    ]
    got_chunk: list = []
    if chunk_too:
        args = (pub, got_chunk, threading.Event(), stop, 0.05)
        threads.append(threading.Thread(target=listen, args=args, daemon=True))
    for t in threads:
        t.start()
    replay = subprocess.Popen(
        [sys.executable, __file__, "--replay", str(n_bodies), str(seconds), str(rate_hz), src, str(int(strobe))],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    cpu_bench0 = time.process_time()
    replay_out, _ = replay.communicate(timeout=seconds * 3 + 900)
    import pylsl

    t_sent = pylsl.local_clock()
    live_out, live_err = live.communicate(timeout=seconds * 20 + 120)
    t_done = pylsl.local_clock()
    time.sleep(0.5)
    stop.set()
    for t in threads:
        t.join(10)
    cpu_bench = time.process_time() - cpu_bench0
    if live.returncode != 0:
        raise SystemExit(f"live failed ({live.returncode}): {live_err.strip()[-500:]}")
    doc = json.loads((work / f"live{n_bodies}" / "result.json").read_text())
    info = doc["info"]
    arr = np.array(got) if got else np.zeros((0, 3))
    lat_ms = (arr[:, 2] - arr[:, 1]) * 1e3
    chunk_ms = np.diff(np.array(got_chunk)[:, 1:], axis=1)[:, 0] * 1e3 if got_chunk else np.zeros(0)
    rep = json.loads(replay_out.strip().splitlines()[-1])
    wall = max(doc["seconds"], 1e-9)
    workers_cpu = [100.0 * w["cpu_s"] / wall for w in info.get("workers", [])]
    return {
        "bodies": n_bodies,
        "covariance": covariance,
        "strobe": strobe,
        "cameras": len(take.rig),
        "rate_hz": rate_hz,
        "seconds": seconds,
        "frames_sent": n,
        "poses_received": int(arr.shape[0]),
        "frames_lost": int(n - arr.shape[0]),
        "frames_missing_in_live": info["frames_missing"],
        "e2e_ms_p50": float(np.percentile(lat_ms, 50)) if lat_ms.size else float("nan"),
        "e2e_ms_p99": float(np.percentile(lat_ms, 99)) if lat_ms.size else float("nan"),
        "e2e_ms_max": float(lat_ms.max()) if lat_ms.size else float("nan"),
        "live_latency_ms_p50": info["latency_ms_p50"],
        "live_latency_ms_p99": info["latency_ms_p99"],
        "live_update_ms_p50_per_body": info["update_ms_p50"],
        "live_update_ms_p99_per_body": info["update_ms_p99"],
        "live_workers": len(info.get("workers", [])) or 1,
        "live_cpu_percent": 100.0 * info["cpu_s"] / wall,
        "live_workers_cpu_percent": workers_cpu,
        # per worker: CPU, waiting for frames and sending answers (s): a worker that keeps up mostly waits
        "live_workers_time_s": [
            {k: w.get(k) for k in ("cpu_s", "wait_s", "send_s", "track_split_s", "bodies")}
            for w in info.get("workers", [])
        ],
        "replay_cpu_percent": 100.0 * rep["cpu_s"] / max(rep["seconds"], 1e-9),
        "bench_inlets_cpu_percent": 100.0 * cpu_bench / max(seconds, 1e-9),
        "replay_push_late_ms_p50": rep["push_late_ms_p50"],
        "replay_push_late_ms_p99": rep["push_late_ms_p99"],
        "live_arrival_ms_p50": info["arrival_ms_p50"],
        "live_arrival_ms_p99": info["arrival_ms_p99"],
        "finished_after_last_frame_s": float(t_done - t_sent),
        "stopped_by": info["stopped_by"],
        "live_frames_per_s": info["frames_out"] / max(doc["seconds"], 1e-9),
        "replay_frames_sent": rep["frames_sent"],
        "e2e_ms_p50_pull_chunk_50ms": float(np.percentile(chunk_ms, 50)) if chunk_ms.size else float("nan"),
        "e2e_ms_p99_pull_chunk_50ms": float(np.percentile(chunk_ms, 99)) if chunk_ms.size else float("nan"),
    }


def replay_process(n_bodies: int, seconds: float, rate_hz: float, name: str, strobe: bool = False) -> int:
    """The replay side: ``graphmocap replay``'s function on the take simulated in memory."""
    from graphmocap.live.replay import replay

    take = make_take(n_bodies, seconds, rate_hz, seed=n_bodies, strobe=strobe)
    rep = replay(take, readings_of(take), name=name, wait_s=120.0)  # cpu_s: of the playback only
    print(json.dumps(rep), flush=True)
    return 0


def _line(r: dict) -> str:
    wcpu = "+".join(f"{c:.0f}" for c in r["live_workers_cpu_percent"])
    return (
        f"{r['bodies']:>2} bodies x {r['cameras']} cameras @ {r['rate_hz']:g} Hz{' strobed' if r['strobe'] else ''}, "
        f"{r['seconds']:g} s, "
        f"covariance {'on' if r['covariance'] else 'off'}, "
        f"{r['live_workers']} worker(s): sent {r['frames_sent']}, received {r['poses_received']}, "
        f"lost {r['frames_lost']}; end-to-end p50 {r['e2e_ms_p50']:.2f} ms, p99 {r['e2e_ms_p99']:.2f} ms, "
        f"max {r['e2e_ms_max']:.1f} ms; replay push late p50 {r['replay_push_late_ms_p50']:.2f} ms "
        f"p99 {r['replay_push_late_ms_p99']:.2f}; stamp->live p50 {r['live_arrival_ms_p50']:.2f} ms "
        f"p99 {r['live_arrival_ms_p99']:.2f}; live: sample->pose p50 {r['live_latency_ms_p50']:.2f} ms "
        f"p99 {r['live_latency_ms_p99']:.2f}, update p50 {r['live_update_ms_p50_per_body']:.2f} ms/body, "
        f"{r['live_frames_per_s']:.0f} frames/s; CPU: live {r['live_cpu_percent']:.0f} %"
        f"{' + workers ' + wcpu + ' %' if wcpu else ''}, replay {r['replay_cpu_percent']:.0f} %, "
        f"inlets {r['bench_inlets_cpu_percent']:.0f} %; stopped by {r['stopped_by']} "
        f"{r['finished_after_last_frame_s']:.1f} s after the last frame"
        + (
            f"; measured with pull_chunk(timeout=50 ms) instead: p50 {r['e2e_ms_p50_pull_chunk_50ms']:.2f} ms, "
            f"p99 {r['e2e_ms_p99_pull_chunk_50ms']:.2f} ms"
            if r["e2e_ms_p50_pull_chunk_50ms"] == r["e2e_ms_p50_pull_chunk_50ms"]
            else ""
        )
    )


def main() -> int:
    if len(sys.argv) == 7 and sys.argv[1] == "--replay":
        a = sys.argv
        return replay_process(int(a[2]), float(a[3]), float(a[4]), a[5], bool(int(a[6])))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="take length (s), replayed in real time")
    ap.add_argument("--bodies", type=int, nargs="+", default=[10, 1])
    ap.add_argument("--rate", type=float, default=300.0)
    ap.add_argument(
        "--grace", type=float, default=10.0, help="live stops this long after the take's length (a backlog is lost)"
    )
    ap.add_argument(
        "--workers", type=int, nargs="+", default=[None], help="live --workers values to run (default: live's own)"
    )
    ap.add_argument(
        "--no-covariance",
        action="store_true",
        help="smoother setting covariance: false (no lagged 6x6 covariance, no std columns; ~35 %% less per body)",
    )
    ap.add_argument(
        "--pull-chunk-too",
        action="store_true",
        help="a third inlet measures as the first version did (pull_chunk, 50 ms timeout), side by side",
    )
    ap.add_argument(
        "--strobe",
        action="store_true",
        help="a 24-camera ring with sequentially strobed markers (timed planes on the compressed path, issue 21)",
    )
    ap.add_argument("--json", default=None, help="write the figures to this file")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        for nb in args.bodies:
            for nw in args.workers:
                work = Path(tmp) / f"b{nb}w{nw}"
                r = run_one(
                    nb,
                    args.seconds,
                    args.rate,
                    work,
                    args.grace,
                    nw,
                    args.pull_chunk_too,
                    not args.no_covariance,
                    args.strobe,
                )
                rows.append(r)
                print(_line(r), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
