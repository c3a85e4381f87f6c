"""Live's per-frame input step, old vs new side by side (a benchmark, not a test; no LSL).

One 721-channel sample of the benchmark take (10 six-marker plates, 12-camera ring, raw readings)
→ every body's planes. ``old``: what ``live`` did before (``planes_from_readings``, a one-frame ``Take``
and a ``BodyFrames`` per body); ``new``: :class:`graphmocap.live.decode.FrameDecoder` (one vectorised
pass) plus the per-body ``FramePlanes``; ``new + pack``: the sharded session's main-process step (the
planes packed for two workers).

    python benchmarks/bench_live_decode.py --bodies 10 --frames 300
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from graphmocap.core.model import Observations, Take
from graphmocap.core.readings import planes_from_readings, readings_from_planes
from graphmocap.engine.frames import BodyFrames
from graphmocap.live.decode import FrameDecoder, pack
from graphmocap.live.layout import layout_for_take, take_samples
from graphmocap.sim import offset_marker_ids, plate_6, ring_rig, simulate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=10)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    bodies = offset_marker_ids([plate_6() for _ in range(args.bodies)])
    bodies = tuple(type(b)(f"plate{k}", b.marker_ids, b.points) for k, b in enumerate(bodies))
    spec = {"rate_hz": 300.0, "frames": args.frames, "noise_px": 0.1, "seed": 2}
    take = simulate(spec, np.random.default_rng(2), rig=ring_rig(3), bodies=bodies)
    rig, obs = take.rig, take.observations
    u = readings_from_planes(rig, obs.camera, obs.normal)
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    dec = FrameDecoder(layout, take.bodies, np.full(len(bodies), 1e-4), rig)
    half = len(bodies) // 2

    def old(x, k):
        d = layout.decode(x, rig.ids)
        t = layout.frame_time(k)
        keep = np.isin(d.camera, rig.ids)
        camera, marker, dt = d.camera[keep], d.marker[keep], d.dt[keep]
        with np.errstate(all="ignore"):
            normal, offset, sigma = planes_from_readings(rig, camera, d.values[keep, 0], {})
        one = Observations(np.zeros(len(camera), np.int64), t + dt, camera, marker, normal, offset, sigma)
        tk = Take(layout.rate_hz, 1, t, take.bodies, one, rig)
        return [dataclasses.replace(BodyFrames(tk, b, 1e-4)[0], frame=k) for b in take.bodies]

    def new(x, k):
        fs, _ = dec.planes(dec.decode(x), layout.frame_time(k))
        return [fs.body(j, k) for j in range(fs.n_bodies)]

    def new_pack(x, k):
        fs, _ = dec.planes(dec.decode(x), layout.frame_time(k))
        return pack(fs, k, 0, half), pack(fs, k, half, fs.n_bodies)

    print(f"{len(bodies)} bodies, {layout.n_channels} channels, {sum(p.n for p in new(samples[0], 0))} planes/frame")
    for rep in range(args.repeats):
        line = []
        for name, step in (("old", old), ("new", new), ("new + pack", new_pack)):
            t0 = time.perf_counter()
            for k in range(take.n_frames):
                step(samples[k], k)
            line.append(f"{name} {(time.perf_counter() - t0) / take.n_frames * 1e3:.3f} ms/frame")
        print(f"run {rep + 1}: " + ", ".join(line), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
