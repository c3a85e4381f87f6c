"""Fixed-lag CPU per body-frame against the velocity relinearisation threshold, side by side (a benchmark).

The live benchmark's take (six-marker plates, 12-camera ring, 300 Hz), several bodies pushed frame by frame
in one process with the lagged covariance on, as a ``live`` worker does; each threshold runs ``--repeats``
times, interleaved, and the minimum CPU time per body-frame is reported (the host is shared: noise only
adds time).

    python benchmarks/bench_relinearise.py --bodies 5 --seconds 2 --repeats 5 --thresholds 0.01 0.05 0.1
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagRecorder
from graphmocap.engine.frames import BodyFrames
from graphmocap.sim import offset_marker_ids, plate_6, ring_rig, simulate


def _take(n_bodies: int, seconds: float, rate_hz: float, seed: int):
    bodies = offset_marker_ids([plate_6() for _ in range(n_bodies)])
    bodies = tuple(type(b)(f"plate{k}", b.marker_ids, b.points) for k, b in enumerate(bodies))
    spec = {"rate_hz": rate_hz, "frames": int(round(seconds * rate_hz)), "noise_px": 0.1, "seed": seed}
    return simulate(spec, np.random.default_rng(seed), rig=ring_rig(3), bodies=bodies)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.01, 0.05, 0.1])
    ap.add_argument("--no-covariance", action="store_true")
    args = ap.parse_args()
    take = _take(args.bodies, args.seconds, 300.0, 0)
    frames = []
    for b in take.bodies:
        bf = BodyFrames(take, b, 1e-4)
        frames.append([bf[k] for k in range(take.n_frames)])
    base = SmootherConfig(q_rotation=0.5, q_translation=0.05, covariance=not args.no_covariance)
    cfgs = {thr: dataclasses.replace(base, relinearize_threshold_velocity=thr) for thr in args.thresholds}
    cpu = {thr: [] for thr in cfgs}
    rmse = {}
    warm = FixedLagRecorder("warm-up", base, take.rate_hz)  # the compiled kernels load outside the timing
    for k in range(40):
        warm.push(frames[0][k])
    for _ in range(args.repeats):
        for thr, cfg in cfgs.items():
            recs = [FixedLagRecorder(b.name, cfg, take.rate_hz, capacity=take.n_frames) for b in take.bodies]
            c0 = time.process_time()
            for k in range(take.n_frames):
                for j, r in enumerate(recs):
                    r.push(frames[j][k])
            cpu[thr].append((time.process_time() - c0) / (take.n_frames * len(recs)) * 1e3)
            err = [r.finish().position - take.truth[r.body][:, :3] for r in recs]
            rmse[thr] = float(np.sqrt(np.nanmean(np.concatenate(err) ** 2)) * 1e3)
    ref = min(cpu[args.thresholds[0]])
    for thr in args.thresholds:
        best = min(cpu[thr])
        print(
            f"velocity threshold {thr:g}: {best:.3f} ms CPU per body-frame (min of {args.repeats}; "
            f"median {np.median(cpu[thr]):.3f}), {best / ref:.2f}x the first; lagged RMSE {rmse[thr]:.5f} mm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
