"""Speed of the marker fixed-lag: the whole-take kernels of round 3, the incremental tracker over a take, and
the incremental tracker one frame at a time from Python (what ``live --points`` does), side by side in one run.

    python benchmarks/points_stream_speed.py [--scenario default] [--repeat 3]

Same take, same markers, same numeric ``q``; best of ``--repeat`` runs each; numba kernels warmed up first.
The whole-take path is rebuilt here from ``graphmocap.points._kernels`` (forward filter over the node grid, RTS
gains, the lagged pass); it is no longer what ``track --points --method fixed-lag`` runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.points import PointsConfig
from graphmocap.points import _kernels as K
from graphmocap.points.baseline import solve_frames
from graphmocap.points.planes import marker_planes, take_markers
from graphmocap.points.smoother import build_nodes
from graphmocap.points.stream import MarkerStream, fixed_lag_marker


def whole_take(mp, T, cfg, q, rate):
    """Round 3's fixed-lag: the forward filter over the take's node grid, then every frame's lagged RTS pass."""
    F = len(T)
    base = solve_frames(mp.frame, mp.normal, mp.offset, mp.sigma, F, cfg)
    nodes = build_nodes(mp, T)
    o = nodes.order
    w = base["keep"][o].astype(float)
    mu = base["position"][int(np.flatnonzero(base["solved"])[0])]
    x0 = np.r_[mu, np.zeros(3)]
    P0 = np.diag([cfg.prior_position_sigma_m**2] * 3 + [cfg.prior_velocity_sigma**2] * 3)
    xp, Pp, xf, Pf = K.forward_filter(
        nodes.t, nodes.start, np.ascontiguousarray(mp.normal[o]), np.ascontiguousarray(mp.offset[o]),
        np.ascontiguousarray(mp.sigma[o]), w, q, x0, P0, K.KERNEL_IDS[cfg.kernel], cfg.kernel_param,
        cfg.update_iterations, cfg.prior_gate, 1.5 / rate, cfg.flag_weight,
    )  # fmt: skip
    C = K.rts_gains(nodes.t, q, Pp, Pf)
    lag = int(round(cfg.lag_s * rate))
    hz = np.minimum(np.arange(F) + lag, F - 1)
    K.lagged(xp, Pp, xf, Pf, C, nodes.end_node[hz], nodes.frame_node)
    K.lagged(xp, Pp, xf, Pf, C, nodes.end_node, nodes.frame_node)


def per_frame(mp, T, cfg, q, rate):
    """The live path: one Python call per marker-frame."""
    start = np.searchsorted(mp.frame, np.arange(len(T) + 1))
    ms = MarkerStream(mp.marker, rate, cfg, q, int(np.diff(start).max()))
    dt = mp.time - T[mp.frame]
    for k in range(len(T)):
        a, b = start[k], start[k + 1]
        ms.push(T[k], mp.normal[a:b], mp.offset[a:b], mp.sigma[a:b], dt[a:b])
    ms.finish()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    take = simulate_scenario(load_scenario(f"configs/scenarios/{args.scenario}.yaml"))
    ids = take_markers(take)
    cfg = PointsConfig(q=0.05)
    planes = marker_planes(take, ids, cfg.default_plane_sigma_m)
    T, rate = take.frame_times, take.rate_hz
    runs = {
        "whole-take kernels (round 3)": lambda: [whole_take(planes[m], T, cfg, 0.05, rate) for m in ids],
        "incremental, compiled loop (track)": lambda: [fixed_lag_marker(planes[m], T, cfg, 0.05, rate) for m in ids],
        "incremental, per frame from Python (live)": lambda: [per_frame(planes[m], T, cfg, 0.05, rate) for m in ids],
    }
    for f in runs.values():  # warm up (numba loads or compiles)
        f()
    n = len(ids) * take.n_frames
    planes_per = len(take.observations) / n
    print(f"{args.scenario}: {len(ids)} markers x {take.n_frames} frames, {planes_per:.1f} planes per marker-frame")
    for name, f in runs.items():
        best = np.inf
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            f()
            best = min(best, time.perf_counter() - t0)
        print(f"  {name:<44} {best:8.3f} s  {n / best:>10,.0f} marker-frames/s  {1e6 * best / n:7.1f} us each")


if __name__ == "__main__":
    main()
