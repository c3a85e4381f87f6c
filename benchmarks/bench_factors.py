"""Timing of the point-on-plane factors (error + linearize per call) and of one iSAM2 frame update.

Run: ``python benchmarks/bench_factors.py [--planes 240] [--repeat 2000] [--frames 200]``

Reports, per robust kernel, microseconds per call of

* ``error()`` and ``linearize()`` of one :func:`graphmocap.factors.StackedPlaneFactor` holding every plane;
* the same through ``gtsam.WnoaInterpFactorPose3`` (planes at 4 strobe times between two states);
* a graph of per-plane :func:`graphmocap.factors.PointOnPlaneFactor` with ``noiseModel.Robust`` (the reference);

and the mean wall time of one iSAM2 update adding a frame (WNOA motion prior + one stacked factor),
for the stacked factor and for per-plane factors.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from graphmocap.factors import KERNELS, PointOnPlaneFactor, StackedPlaneFactor, plane_residuals, robust_noise_model
from graphmocap.factors.interp import InterpolatedPlaneFactor

Q_PSD = np.array([50.0, 50.0, 50.0, 5.0, 5.0, 5.0])
DT = 1.0 / 240.0


def _planes(rng: np.random.Generator, pose: gtsam.Pose3, n: int):
    markers = rng.normal(size=(12, 3)) * 0.06
    pts = markers[rng.integers(0, 12, n)]
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sig = rng.uniform(1e-4, 2e-4, n)
    d = plane_residuals(pose, normals, np.zeros(n), pts) + sig * rng.normal(size=n)
    d[: n // 20] += 0.03  # 5 % wrong IDs
    return normals, d, pts, sig


def _per_call_us(fn, repeat: int, rounds: int = 5) -> float:
    """Best of ``rounds`` rounds of ``repeat // rounds`` calls, µs per call (the best round is the least disturbed)."""
    fn()
    per_round = max(repeat // rounds, 1)
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            fn()
        best = min(best, (time.perf_counter() - t0) / per_round)
    return best * 1e6


def bench_calls(n_planes: int, repeat: int, rng: np.random.Generator) -> None:
    truth = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), np.array([0.5, 1.0, 1.5]))
    n, d, pts, s = _planes(rng, truth, n_planes)
    vals = gtsam.Values()
    vals.insert(X(0), truth.retract(rng.normal(size=6) * 1e-3))
    # interpolated variant: two states one frame apart, planes at 4 strobe times
    sa, sb = gtsam.StateData(X(0), V(0), 0.0), gtsam.StateData(X(1), V(1), DT)
    twist = np.array([1.0, -0.5, 0.3, 0.2, 0.1, -0.1])
    ivals = gtsam.Values()
    ivals.insert(X(0), truth)
    ivals.insert(X(1), truth.compose(gtsam.Pose3.Expmap(twist * DT)))
    ivals.insert(V(0), twist)
    ivals.insert(V(1), twist)
    times = (np.arange(n_planes) % 4) * DT / 4

    print(f"per call at {n_planes} planes (µs); per-plane graph = {n_planes} PointOnPlaneFactor + noiseModel.Robust")
    print(
        f"{'kernel':>14} {'stk err':>8} {'stk lin':>8} {'interp err':>10} {'interp lin':>10} {'pp err':>8} {'pp lin':>8}"
    )
    for kernel in KERNELS:
        f = StackedPlaneFactor(X(0), n, d, pts, s, kernel, 3.0)
        fi = InterpolatedPlaneFactor(sa, sb, times, n, d, pts, s, kernel, 3.0, Q_PSD)
        g = gtsam.NonlinearFactorGraph()
        for i in range(n_planes):
            g.add(PointOnPlaneFactor(X(0), n[i], d[i], pts[i], robust_noise_model(s[i], kernel, 3.0)))
        r = max(repeat // 20, 20)
        print(
            f"{kernel:>14} {_per_call_us(lambda f=f: f.error(vals), repeat):8.1f} "
            f"{_per_call_us(lambda f=f: f.linearize(vals), repeat):8.1f} "
            f"{_per_call_us(lambda fi=fi: fi.error(ivals), repeat):10.1f} "
            f"{_per_call_us(lambda fi=fi: fi.linearize(ivals), repeat):10.1f} "
            f"{_per_call_us(lambda g=g: g.error(vals), r):8.0f} {_per_call_us(lambda g=g: g.linearize(vals), r):8.0f}"
        )


def bench_isam2(n_planes: int, n_frames: int, rng: np.random.Generator, stacked: bool) -> float:
    """Mean ms per iSAM2 update adding one frame: new state, WNOA motion prior, the frame's planes."""
    twist = np.array([1.0, -0.5, 0.3, 0.2, 0.1, -0.1])
    T0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), np.array([0.5, 1.0, 1.5]))
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.01)
    isam = gtsam.ISAM2(params)
    times = []
    for k in range(n_frames):
        Tk = T0.compose(gtsam.Pose3.Expmap(twist * k * DT))
        n, d, pts, s = _planes(rng, Tk, n_planes)
        g = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        v.insert(X(k), Tk.retract(rng.normal(size=6) * 1e-4))
        v.insert(V(k), twist)
        if k == 0:
            g.add(gtsam.PriorFactorPose3(X(0), Tk, gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
            g.add(gtsam.PriorFactorVector(V(0), twist, gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
        else:
            g.add(
                gtsam.WnoaMotionFactorPose3(
                    gtsam.StateData(X(k - 1), V(k - 1), (k - 1) * DT), gtsam.StateData(X(k), V(k), k * DT), Q_PSD
                )
            )
        if stacked:
            g.add(StackedPlaneFactor(X(k), n, d, pts, s, "cauchy", 3.0))
        else:
            for i in range(n_planes):
                g.add(PointOnPlaneFactor(X(k), n[i], d[i], pts[i], robust_noise_model(s[i], "cauchy", 3.0)))
        t0 = time.perf_counter()
        isam.update(g, v)
        times.append(time.perf_counter() - t0)
    return float(np.mean(times[5:]) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=240)
    ap.add_argument("--repeat", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=200, help="iSAM2 frames (0: skip)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    bench_calls(args.planes, args.repeat, rng)
    if args.frames:
        ms_s = bench_isam2(args.planes, args.frames, rng, stacked=True)
        ms_p = bench_isam2(args.planes, max(args.frames // 4, 20), rng, stacked=False)
        print(f"iSAM2 update per frame ({args.planes} planes, Cauchy): stacked {ms_s:.2f} ms, per-plane {ms_p:.2f} ms")


if __name__ == "__main__":
    main()
