"""Time writing and reading a large take (default 1,000,000 observation rows).

Usage::

    python benchmarks/bench_load.py [--rows N] [--engine auto|numba|numpy|python] [--readings]

A synthetic take (no simulator needed: random planes on a 40-camera rig, 30 markers on 3 bodies,
~50 planes per frame at 200 Hz) is written to a temporary folder with :func:`write_take` and read
back with :func:`read_take`; the script prints seconds and rows/s for both and checks that the
round trip is bit-identical. Reading is timed twice: the first read may include numba's one-off
compilation (or loading it from numba's cache), the second is the steady state.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from graphmocap.core.model import LinearCamera, Observations, Rig, RigidBody, Take
from graphmocap.core.readings import planes_from_readings
from graphmocap.io.take_io import read_take_with_readings, write_take


def make_take(rows: int, rng: np.random.Generator) -> tuple[Take, np.ndarray]:
    """A synthetic take with ``rows`` planes and the raw readings they come from."""
    cams = []
    for i in range(40):
        q = rng.normal(size=4)
        cams.append(LinearCamera(i, rng.normal(size=3) * 3.0, q / np.linalg.norm(q), 1200.0, 512.0, 1024, 0.2))
    rig = Rig(tuple(cams))
    bodies = tuple(
        RigidBody(f"body{b}", np.arange(10 * b, 10 * b + 10), rng.normal(size=(10, 3)) * 0.1) for b in range(3)
    )
    per_frame = 50
    n_frames = -(-rows // per_frame)
    frame = np.sort(rng.integers(0, n_frames, rows))
    time_s = frame / 200.0  # every plane measured at its frame time
    camera = rng.integers(0, 40, rows)
    marker = rng.integers(0, 30, rows)
    u = rng.uniform(0.0, 1024.0, rows)
    normal, offset, sigma = planes_from_readings(rig, camera, u)
    obs = Observations(frame, time_s, camera, marker, normal, offset, sigma)
    return Take(200.0, n_frames, 0.0, bodies, obs, rig, {}, {"generator": "bench_load"}), u


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--engine", default="auto", choices=["auto", "numba", "numpy", "python"])
    ap.add_argument("--readings", action="store_true", help="write/read the raw-readings format")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    take, u = make_take(args.rows, np.random.default_rng(args.seed))
    fmt = "raw readings (frame,time,camera,marker,u)" if args.readings else "planes + sigma (9 columns)"
    print(f"{args.rows:,} rows, {take.n_frames:,} frames, format: {fmt}, engine: {args.engine}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "take"
        t0 = time.perf_counter()
        write_take(take, folder, readings=u if args.readings else None)
        t_write = time.perf_counter() - t0
        size = (folder / "observations.csv").stat().st_size
        print(f"write: {t_write:6.2f} s  {args.rows / t_write:12,.0f} rows/s  ({size / 1e6:.1f} MB)")
        for label in ("read (first)", "read (again)"):
            t0 = time.perf_counter()
            back, u_back = read_take_with_readings(folder, engine=args.engine)
            t_read = time.perf_counter() - t0
            print(f"{label}: {t_read:6.2f} s  {args.rows / t_read:12,.0f} rows/s")
        a, b = take.observations, back.observations
        same = all(
            np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True)
            for k in ("frame", "time", "camera", "marker", "normal", "offset", "sigma")
        )
        if args.readings:
            same = same and np.array_equal(u, u_back)
        print(f"round trip bit-identical: {same}")


if __name__ == "__main__":
    main()
