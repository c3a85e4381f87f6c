"""A study on Dask: 16 takes tracked serially, on 1 worker and on N workers, side by side in one run.

Usage::

    python benchmarks/bench_study.py [--takes 16] [--frames 3000] [--workers 2] [--method batch] [--repeat 1] [--json]

Writes ``--takes`` simulated takes (the ``clean`` scenario on the 12-camera ring, one 6-marker body,
``--frames`` frames at 300 Hz, 72 planes per frame) to a temporary folder, then times, on the same
files:

* serial: ``read_take`` + ``run_method`` + ``write_result`` (what ``graphmocap track`` does) and
  ``evaluate_result`` (the summary's accuracy columns) per take in this process, after one warm-up take;
* ``run_study`` on an embedded ``LocalCluster`` of 1 worker, then of ``--workers`` workers. Each
  cluster's start and its workers' warm-up (imports, numba kernels from the disk cache: one small
  study) are timed separately; the timed study is a ``--force`` run over all takes.

Figures: wall time, speed-up (1 worker ÷ N workers), efficiency (speed-up ÷ N), overhead per task
(worker time not spent inside a task function — scheduling, moving data between processes, waiting
at the end — from Dask's task stream, ÷ takes; and the 1-worker study minus serial, ÷ takes), and the projected time of 1,000 takes × 5 bodies × 30,000 frames on a 64-core cluster at
the N-worker per-worker throughput. The load average of the machine is printed before and after:
timings on a machine shared with other jobs are noisy; the ratios are measured in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from distributed import get_task_stream

from graphmocap.io.results import write_result
from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.io.solver_config import load_solver_config
from graphmocap.io.take_io import read_take, write_take
from graphmocap.study import run_study
from graphmocap.study.cluster import study_client
from graphmocap.tools.evaluate import evaluate_result
from graphmocap.tools.track import run_method

PROJECT = {"takes": 1000, "bodies": 5, "frames": 30000, "cores": 64}


def write_takes(root: Path, n: int, frames: int) -> list[Path]:
    sc = load_scenario("scenarios/clean.yaml")
    sc.update(rig="rigs/ring_12.yaml", duration_s=frames / sc["rate_hz"])
    paths = []
    for i in range(n):
        paths.append(write_take(simulate_scenario(sc, seed=100 + i), root / f"subject{i // 4:02d}" / f"trial{i % 4}"))
    return paths


def serial(paths: list[Path], out: Path, method: str, settings: dict) -> float:
    def one(p: Path, dest: Path) -> None:  # what the study does per take, in one process
        take = read_take(p)
        result = run_method(take, method, settings)
        write_result(result, dest, take)
        evaluate_result(result, take.truth, take)  # the summary's accuracy columns

    one(paths[0], out / "warmup")  # numba kernels, imports
    t0 = time.perf_counter()
    for i, p in enumerate(paths):
        one(p, out / str(i))
    return time.perf_counter() - t0


def on_cluster(workers: int, study: Path, warm: Path, out: Path, method: str, settings: dict) -> dict:
    t0 = time.perf_counter()
    with study_client(workers=workers) as client:
        started = time.perf_counter() - t0
        t1 = time.perf_counter()
        run_study(warm, out / "warm", method=method, settings=settings, client=client, force=True)
        warmup = time.perf_counter() - t1
        with get_task_stream(client) as stream:
            t2 = time.perf_counter()
            rep = run_study(study, out / "study", method=method, settings=settings, client=client, force=True)
            wall = time.perf_counter() - t2
    assert rep.totals["takes_ok"] == rep.totals["takes"], rep.rows
    # busy = time the workers spent inside task functions (Dask's own record of each task's compute span)
    busy = sum(s["stop"] - s["start"] for t in stream.data for s in t["startstops"] if s["action"] == "compute")
    return {
        "workers": workers,
        "start_s": started,
        "warmup_s": warmup,
        "wall_s": wall,
        "track_s": rep.totals["seconds"],
        "busy_s": busy,
        "idle_s": workers * wall - busy,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--takes", type=int, default=16)
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", default="batch", choices=["batch", "fixed-lag", "baseline"])
    ap.add_argument("--repeat", type=int, default=1, help="alternate 1-worker and N-worker runs this many times")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    settings = load_solver_config(None)
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-study-") as tmp:
        root = Path(tmp)
        paths = write_takes(root / "study", args.takes, args.frames)
        write_takes(root / "warm", args.workers, 300)  # one small take per worker
        t_serial = serial(paths, root / "serial", args.method, settings)
        runs = []  # alternating, so a change of the machine's load between runs hits both sides
        for _ in range(max(1, args.repeat)):
            runs.append((on_cluster(1, root / "study", root / "warm", root / "one", args.method, settings),
                         on_cluster(args.workers, root / "study", root / "warm", root / "many", args.method, settings)))  # fmt: skip
    load1 = os.getloadavg()
    # the pair with the median speed-up
    one, many = sorted(runs, key=lambda r: r[0]["wall_s"] / r[1]["wall_s"])[len(runs) // 2]
    tasks = args.takes  # one body per take: one tracking task per take
    speedup = one["wall_s"] / many["wall_s"]
    frames_per_worker_s = args.takes * args.frames / (many["wall_s"] * args.workers)
    p = PROJECT
    projected_s = p["takes"] * p["bodies"] * p["frames"] / (frames_per_worker_s * p["cores"])
    rep = {
        "takes": args.takes,
        "frames_per_take": args.frames,
        "planes_per_frame": 72,
        "method": args.method,
        "serial_s": t_serial,
        "one_worker": one,
        "n_workers": many,
        "speedup": speedup,
        "efficiency": speedup / args.workers,
        "overhead_per_task_s": one["idle_s"] / tasks,
        "overhead_per_task_n_s": many["idle_s"] / tasks,
        "overhead_vs_serial_per_task_s": (one["wall_s"] - t_serial) / tasks,
        "frames_per_worker_s": frames_per_worker_s,
        "projected_hours": projected_s / 3600,
        "project": p,
        "speedups_all": [a["wall_s"] / b["wall_s"] for a, b in runs],
        "loadavg_before": load0,
        "loadavg_after": load1,
    }
    print(f"{args.takes} takes x {args.frames} frames ({args.method}, 12 cameras, 72 planes/frame, one body)")
    print(f"load average before {load0[0]:.2f} / after {load1[0]:.2f} (2-core machine; other jobs running)")
    print(f"  serial (in process)   {t_serial:8.2f} s   (read, track, write, evaluate per take)")
    for r in (one, many):
        print(
            f"  {r['workers']} worker(s)           {r['wall_s']:8.2f} s   (cluster start {r['start_s']:.2f} s, "
            f"warm-up {r['warmup_s']:.2f} s; workers busy {r['busy_s']:.2f} s, idle {r['idle_s']:.2f} s, "
            f"of which tracking {r['track_s']:.2f} s)"
        )
    print(f"  speed-up {args.workers} vs 1 worker   {speedup:.2f}x   efficiency {100 * rep['efficiency']:.0f} %")
    if len(runs) > 1:
        print(
            f"  speed-ups of the {len(runs)} alternating pairs: {', '.join(f'{x:.2f}x' for x in rep['speedups_all'])}"
        )
    print(
        f"  overhead per task     {rep['overhead_per_task_s']:.3f} s on 1 worker, {rep['overhead_per_task_n_s']:.3f} s on "
        f"{args.workers} (worker time outside task functions / {tasks} takes); 1-worker study - serial: "
        f"{rep['overhead_vs_serial_per_task_s']:+.3f} s per take"
    )
    print(
        f"  projected: {p['takes']:,} takes x {p['bodies']} bodies x {p['frames']:,} frames on {p['cores']} cores at "
        f"{frames_per_worker_s:,.0f} frames/s per worker: {rep['projected_hours']:.2f} h"
    )
    if args.json:
        print(json.dumps(rep))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
