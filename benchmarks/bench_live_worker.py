"""A live worker's loop, offline: CPU per body-frame and the trackers' time split (a benchmark, not a test; no LSL).

The frames of the ``bench_live.py`` take (six-marker plates, 12-camera ring, 300 Hz) are decoded and
packed once, as the session does; then a :class:`~graphmocap.live.shards.ShardCore` of ``--bodies``
bodies unpacks and tracks them frame by frame, exactly the loop of a worker process
(``graphmocap live --workers N``) without the pipe. Run it on two checkouts one after the other
(``PYTHONPATH=<checkout>``), alternating, and compare the minima: the host's speed drifts between runs.

    python benchmarks/bench_live_worker.py --bodies 5 --seconds 2 --repeats 3 [--no-covariance]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_live import make_take, readings_of  # noqa: E402

from graphmocap.engine.config import SmootherConfig  # noqa: E402
from graphmocap.live.decode import FrameDecoder, pack, unpack  # noqa: E402
from graphmocap.live.layout import layout_for_take, take_samples  # noqa: E402
from graphmocap.live.shards import ShardCore  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bodies", type=int, default=5, help="bodies in the worker (default 5: ten over two workers)")
    ap.add_argument("--seconds", type=float, default=2.0, help="take length (s) at 300 Hz")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-covariance", action="store_true", help="without the lagged covariance")
    a = ap.parse_args(argv)
    cfg = SmootherConfig(q_rotation=0.5, q_translation=0.05, covariance=not a.no_covariance)
    take = make_take(a.bodies, a.seconds, 300.0, 0)
    u = readings_of(take)
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    decoder = FrameDecoder(layout, take.bodies, np.full(a.bodies, cfg.default_plane_sigma_m), take.rig)
    messages = []
    for k in range(take.n_frames):
        fs, _ = decoder.planes(decoder.decode(samples[k]), layout.frame_time(k))
        messages.append(pack(fs, k, 0, a.bodies))
    configs = {b.name: cfg for b in take.bodies}
    ShardCore(take.bodies, configs, 300.0, 9).frame(*unpack(messages[0]))  # (numba kernels loaded)
    n = take.n_frames * a.bodies
    print(f"{a.bodies} bodies x 12 cameras, {take.n_frames} frames, covariance {'off' if a.no_covariance else 'on'}")
    for r in range(a.repeats):
        core = ShardCore(take.bodies, configs, 300.0, 9)
        c0 = time.process_time()
        for m in messages:
            core.frame(*unpack(m))
        cpu = (time.process_time() - c0) / n * 1e3
        # start, factors, update, lagged covariance (wall time; summed per tracker, so older checkouts run it too)
        split = np.sum([rec.tracker.split for rec in core.recorders], axis=0) / n * 1e3
        print(f"run {r + 1}: {cpu:.3f} ms CPU per body-frame; split (ms) start {split[0]:.3f}, factors {split[1]:.3f}, "
              f"update {split[2]:.3f}, covariance {split[3]:.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
