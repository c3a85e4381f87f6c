"""Speed benchmarks on a simulated take held in memory (``graphmocap bench``, ``benchmarks/``).

Every method runs on the same kind of take (:func:`graphmocap.sim.ring.ring_take`: a ring of ``cameras``
linear cameras, one body of ``markers`` markers, every camera sees every marker, so about
``cameras × markers`` planes per frame); the baseline through :func:`graphmocap.tools.track.run_method`,
as ``graphmocap track`` runs it, the batch smoother through the function it calls, with the time split. The figures are wall-clock
(and, for fixed-lag, process CPU time too, which a loaded machine inflates less), one process, one thread.

Fixed-lag runs :class:`~graphmocap.engine.fixed_lag.recorder.FixedLagRecorder` (what ``track`` and ``live`` push
frames through); ``bodies`` > 1: that many independent bodies (each its own simulated take: other marker
layout, other noise) tracked in ONE process, frame by frame in turn — what one core does for a lab that
tracks several bodies live. ``variant='old'`` runs the engine with ``compressed_factors`` and
``chain_window`` off (every frame a stacked ``CustomFactor``, ``IncrementalFixedLagSmoother``, the Python
Gauss–Newton batch: the path before the compressed factors), so old and new time side by side in one run.
"""

from __future__ import annotations

import time

import numpy as np

from graphmocap.core.metrics import summarize
from graphmocap.sim.ring import ring_take
from graphmocap.tools.track import run_method

__all__ = [
    "run_bench",
    "run_timed_bench",
    "timed_take",
    "TIMINGS",
    "DEFAULT_FRAMES",
    "BASELINE_RATE_HZ",
    "VARIANTS",
    "bench_config",
]

DEFAULT_FRAMES = {"baseline": 20000, "fixed-lag": 3000, "batch": 10000}
#: Frame rate of the baseline's benchmark take (its published frames/s figures were measured at 250 Hz).
BASELINE_RATE_HZ = 250.0
#: engine settings of each variant ("new": the defaults; "perframe": the defaults, with the batch smoother's
#: initialisation and output run frame by frame from Python — their references; the code before them is best
#: timed as a revision: ``benchmarks/bench_batch_versions.py --base REV``)
VARIANTS = {"new": {}, "perframe": {}, "old": {"compressed_factors": False, "chain_window": False}}
SPLIT_NAMES = ("newton", "factors", "gtsam_update", "covariance")


def bench_config(lag_s: float = 0.1, covariance: bool = False, variant: str = "new"):
    """The :class:`~graphmocap.engine.config.SmootherConfig` a benchmark variant runs with."""
    from graphmocap.engine.config import SmootherConfig

    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return SmootherConfig(lag_s=lag_s, covariance=covariance, **VARIANTS[variant])


def _latency_stats(lat_s: np.ndarray) -> dict:
    lat = lat_s * 1e3
    return {
        "latency_ms_mean": float(lat.mean()),
        "latency_ms_p50": float(np.percentile(lat, 50)),
        "latency_ms_p99": float(np.percentile(lat, 99)),
        "latency_ms_max": float(lat.max()),
    }


def _bench_fixed_lag(takes: list, cfg, rate_hz: float) -> dict:
    """B bodies (one per take) through :class:`~graphmocap.engine.fixed_lag.recorder.FixedLagRecorder`, frame by frame."""
    from graphmocap.engine.fixed_lag import FixedLagRecorder
    from graphmocap.engine.frames import BodyFrames
    from graphmocap.engine.init import init_pass
    from graphmocap.engine.qestimate import resolve_q

    recorders, frame_sets = [], []
    for take in takes:
        body = take.bodies[0]
        frames = BodyFrames(take, body, cfg.default_plane_sigma_m)
        cfg_b = cfg
        if cfg.q_is_auto:  # as track_fixed_lag: q from the take's per-frame track (not timed)
            ip = init_pass(frames, cfg)
            cfg_b = resolve_q(cfg, take.frame_times, ip.poses(), ip.ok)
        recorders.append(FixedLagRecorder(body.name, cfg_b, rate_hz, capacity=take.n_frames))
        frame_sets.append([frames[k] for k in range(take.n_frames)])
    n = takes[0].n_frames
    # warm up (the compiled kernels load from numba's cache on first call): a throwaway tracker, untimed
    warm = FixedLagRecorder("warm-up", recorders[0].cfg, rate_hz, capacity=64)
    for fp in frame_sets[0][: min(40, n)]:
        warm.push(fp)
    splits = np.zeros((n * len(takes), 4))
    i = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(n):
        for rec, fr in zip(recorders, frame_sets, strict=True):
            rec.push(fr[k])
            splits[i] = rec.tracker.last_split
            i += 1
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    tracks = [rec.finish() for rec in recorders]
    body_frames = n * len(takes)
    lat = np.concatenate([t.extra["latency_s"] for t in tracks])
    split = splits.mean(axis=0) * 1e3
    split_p50 = np.median(splits, axis=0) * 1e3  # (robust to the spikes a loaded machine adds)
    rmse = [
        summarize(t, take.truth[take.bodies[0].name])["rmse_translation_mm"]
        for t, take in zip(tracks, takes, strict=True)
    ]
    rep = {
        "seconds": wall,
        "cpu_seconds": cpu,
        "body_frames_per_second": body_frames / wall,
        "cpu_body_frames_per_second": body_frames / cpu,
        "frames_per_second": body_frames / wall,
        "split_ms": {name: float(v) for name, v in zip(SPLIT_NAMES, split, strict=True)},
        "split_ms_p50": {name: float(v) for name, v in zip(SPLIT_NAMES, split_p50, strict=True)},
        "rmse_translation_mm": float(np.mean(rmse)),
        "resets": int(sum(rec.tracker.resets for rec in recorders)),
    }
    rep.update(_latency_stats(lat))
    return rep


def run_bench(
    method: str,
    cameras: int = 12,
    markers: int = 6,
    frames: int | None = None,
    lag_s: float = 0.1,
    seed: int = 0,
    rate_hz: float = 300.0,
    covariance: bool = False,
    bodies: int = 1,
    variant: str = "new",
) -> dict:
    """Time one method on a ring take of ``frames`` frames drawn with ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    method : ``baseline``, ``fixed-lag`` or ``batch``
    cameras, markers, frames : the take (``frames`` default: :data:`DEFAULT_FRAMES`)
    lag_s, covariance : smoother settings (fixed-lag window in s; marginal covariances on/off)
    seed : random seed of the take (fixed-lag body ``b``: ``seed + b``)
    rate_hz : frame rate of the smoothers' take (the baseline's is :data:`BASELINE_RATE_HZ`)
    bodies : fixed-lag: independent bodies tracked in one process
    variant : ``new`` (the defaults), ``perframe`` (batch: per-frame initialisation and output) or ``old`` (:data:`VARIANTS`)

    Returns
    -------
    dict with ``method``, ``planes_per_frame``, ``frames``, ``frames_per_second``, ``seconds``,
    ``ratio_to_10k`` (frames/s ÷ 10,000, the document's figure) and ``rmse_translation_mm`` (against the
    simulated truth); the baseline adds ``backend`` (``numba`` or ``numpy``), ``mean_iterations``
    (Newton iterations of the first solve) and ``solved_fraction``; the smoothers add ``covariance`` and
    ``variant``; fixed-lag also ``bodies``, ``body_frames_per_second`` (and ``cpu_body_frames_per_second``),
    ``latency_ms_mean/p50/p99/max`` (per body-frame update), ``split_ms`` / ``split_ms_p50`` (mean / median
    ms per body-frame in the Newton start, factor building, the GTSAM update, the lagged covariance) and
    ``lag_s``; batch ``split_s`` (init, graph, solve, marginals, output; s), ``cpu_seconds`` (process CPU time)
    and ``solver``.
    """
    n = int(frames or DEFAULT_FRAMES.get(method, 3000))
    rng = np.random.default_rng(seed)
    if method == "baseline":
        take = ring_take(cameras, markers, n, rng, rate_hz=BASELINE_RATE_HZ)
        # load (or compile) the numba kernels on a small take first: the timing must not include them
        run_method(ring_take(cameras, markers, 50, np.random.default_rng(1)), method)
        res = run_method(take, method)
        track = res.tracks["body"]
        return {
            "method": method,
            "planes_per_frame": len(take.observations) / n,
            "frames": n,
            "frames_per_second": n / res.seconds,
            "seconds": res.seconds,
            "ratio_to_10k": n / res.seconds / 10000.0,
            "rmse_translation_mm": float(summarize(track, take.truth["body"])["rmse_translation_mm"]),
            "backend": res.info["backend"],
            "mean_iterations": float(np.mean(track.extra["iterations_first_solve"])),
            "solved_fraction": float(np.mean(track.status == "solved")),
        }
    if method not in ("fixed-lag", "batch"):
        raise ValueError(f"unknown method {method!r}")
    cfg = bench_config(lag_s, covariance, variant)
    base = {"method": method, "variant": variant, "frames": n, "covariance": covariance}
    if method == "fixed-lag":
        takes = [
            ring_take(cameras, markers, n, np.random.default_rng(seed + b), rate_hz=rate_hz) for b in range(bodies)
        ]
        rep = _bench_fixed_lag(takes, cfg, rate_hz)
        rep.update(base, bodies=int(bodies), lag_s=lag_s, planes_per_frame=len(takes[0].observations) / n)
        rep["ratio_to_10k"] = rep["frames_per_second"] / 10000.0
        return rep
    from graphmocap.engine.batch import track_batch

    take = ring_take(cameras, markers, n, rng, rate_hz=rate_hz)
    # load the compiled kernels (numba's disk cache) on a small take first: the timing must not include them
    track_batch(ring_take(6, 4, 60, np.random.default_rng(1), rate_hz=rate_hz), cfg)
    split: dict = {}
    # (what run_method runs, plus the time split)
    cpu0 = time.process_time()
    res = track_batch(take, cfg, timings=split, whole_take_passes=variant != "perframe")
    cpu = time.process_time() - cpu0
    track = res.tracks["body"]
    return {
        **base,
        "planes_per_frame": len(take.observations) / n,
        "frames_per_second": n / res.seconds,
        "seconds": res.seconds,
        "cpu_seconds": cpu,
        "ratio_to_10k": n / res.seconds / 10000.0,
        "rmse_translation_mm": float(summarize(track, take.truth["body"])["rmse_translation_mm"]),
        "split_s": split,
        "solver": res.info.get("solver", {}).get("body"),
    }


#: ``graphmocap bench --strobe``: the shipped scenario whose takes it times (24 cameras, 6-marker plate, 300 Hz)
TIMED_SCENARIO = "scenarios/strobed_24.yaml"
#: the plane timings it compares: all at the frame time, strobed marker by marker, every plane its own time
TIMINGS = ("simultaneous", "strobed", "irregular")


def timed_take(timing: str, frames: int, scenario: str = TIMED_SCENARIO):
    """The benchmark take of ``scenario`` (``frames`` frames, its own seed) with the planes timed as ``timing``
    (:data:`TIMINGS`): the same rig, body, motion and noise model, so the same planes per frame."""
    from graphmocap.io.scenario import load_scenario, simulate_scenario

    if timing not in TIMINGS:
        raise ValueError(f"unknown timing {timing!r}; choose one of {', '.join(TIMINGS)}")
    sc = load_scenario(scenario)
    sc["duration_s"], sc["frames"] = None, int(frames)
    sc["strobe"] = {"simultaneous": False, "strobed": True, "irregular": "irregular"}[timing]
    return simulate_scenario(sc)


def run_timed_bench(
    method: str,
    frames: int | None = None,
    irregular: bool = False,
    lag_s: float = 0.1,
    covariance: bool = False,
    paths: tuple[str, ...] = ("exact", "compressed"),
    exact_irregular: bool = False,
) -> dict:
    """Timed planes side by side (issue 21): ``method`` on the simultaneous, strobed (and with ``irregular``
    the irregular) take of :data:`TIMED_SCENARIO`, each with ``timed_planes`` = every entry of ``paths`` (the
    irregular take: the compressed path only, unless ``exact_irregular``).

    Returns
    -------
    dict with ``method``, ``frames``, ``planes_per_frame`` and ``runs``: one dict per (timing, path) with
    ``timing``, ``timed_planes``, ``seconds``, ``rmse_translation_mm``, ``ratio_to_simultaneous`` (seconds, and
    for fixed-lag the mean and p99 latency ratios ``latency_mean_ratio`` / ``latency_p99_ratio``) and the
    method's own figures (fixed-lag: latency ms mean/p50/p99/max; batch: ``split_s``, ``solver``).
    """
    from dataclasses import replace

    if method not in ("fixed-lag", "batch"):
        raise ValueError(f"bench --strobe times the smoothers (fixed-lag, batch), not {method!r}")
    n = int(frames or DEFAULT_FRAMES.get(method, 3000))
    timings = TIMINGS if irregular else TIMINGS[:2]
    takes = {t: timed_take(t, n) for t in timings}
    base_cfg = bench_config(lag_s, covariance)
    runs = []
    if method == "batch":
        from graphmocap.engine.batch import track_batch

        # load the compiled kernels (numba's disk cache) on a small take first: the timing must not include them
        for path in paths:
            track_batch(timed_take("strobed", 30), replace(base_cfg, timed_planes=path))
    for timing, take in takes.items():
        body = take.bodies[0].name
        # (the simultaneous take has no timed plane: one path; the irregular one only the compressed path unless
        # ``exact_irregular``: the exact path puts every plane on its own interpolated pose, minutes per 1000 frames)
        own = paths[-1:] if timing == "simultaneous" else paths
        if timing == "irregular" and not exact_irregular:
            own = tuple(p for p in paths if p != "exact")
        for path in own:
            cfg = replace(base_cfg, timed_planes=path)
            if method == "fixed-lag":
                rep = _bench_fixed_lag([take], cfg, float(take.rate_hz))
            else:
                split: dict = {}
                cpu0 = time.process_time()
                res = track_batch(take, cfg, timings=split)
                rep = {
                    "seconds": res.seconds,
                    "cpu_seconds": time.process_time() - cpu0,
                    "rmse_translation_mm": float(summarize(res.tracks[body], take.truth[body])["rmse_translation_mm"]),
                    "split_s": split,
                    "solver": res.info.get("solver", {}).get(body),
                }
            runs.append({"timing": timing, "timed_planes": path, **rep})
    simultaneous = runs[0]
    for r in runs:
        r["ratio_to_simultaneous"] = r["seconds"] / simultaneous["seconds"]
        r["cpu_ratio_to_simultaneous"] = r["cpu_seconds"] / simultaneous["cpu_seconds"]
        if method == "fixed-lag":
            r["latency_mean_ratio"] = r["latency_ms_mean"] / simultaneous["latency_ms_mean"]
            r["latency_p99_ratio"] = r["latency_ms_p99"] / simultaneous["latency_ms_p99"]
    first = next(iter(takes.values()))
    return {
        "method": method,
        "frames": n,
        "planes_per_frame": len(first.observations) / n,
        "scenario": TIMED_SCENARIO,
        "lag_s": lag_s,
        "covariance": covariance,
        "runs": runs,
    }
