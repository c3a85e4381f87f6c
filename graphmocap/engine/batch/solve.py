"""Offline batch smoothing of a whole take: every body through the batch's stages (pure: gtsam + numpy).

Per body: the robust solve (:func:`graphmocap.engine.batch.problem.solve_body`), with ``final_least_squares``
the data snooping test and least squares on the accepted planes (:mod:`graphmocap.engine.batch.snooping`),
then the marginal covariances and the whole-take output (:mod:`graphmocap.engine.batch.output`).
"""

from __future__ import annotations

import time as _time

import numpy as np

from graphmocap.core.model import Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.engine.batch.output import batch_marginals, record_frames
from graphmocap.engine.batch.problem import solve_body
from graphmocap.engine.batch.snooping import add_rejected, snooping_threshold, solve_snooped
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import V, X, record_frame

__all__ = ["track_batch"]


def track_batch(
    take: Take,
    config: SmootherConfig | None = None,
    progress=None,
    timings: dict | None = None,
    whole_take_passes: bool = True,
) -> TrackResult:
    """Smooth every body of ``take`` over the whole take (offline, highest accuracy).

    Stages per body: the robust solve (:func:`solve_body`: graduated where configured, the prior loosened
    where the frames contradict it), then — with ``final_least_squares`` and a robust kernel — the data
    snooping test and least squares on the planes that pass (:mod:`graphmocap.engine.batch.snooping`).

    ``whole_take_passes`` off: the initialisation and the output run frame by frame from Python (the
    reference of the compiled run and the one-pass output, equal to rounding; benchmarks time both).

    Returns
    -------
    TrackResult with method ``batch``; ``std``/``covariance`` hold the marginal covariances when
    ``config.covariance`` is set. ``info`` (written to result.json) holds per body the iterations (all
    stages), converged (every stage), ``final_stage`` (``least_squares_on_inliers`` or ``robust``), the
    robust stage's own iterations/convergence and the planes the test rejected.
    """
    cfg = config or SmootherConfig()
    t_start = _time.perf_counter()
    tracks: dict[str, BodyTrack] = {}
    info: dict = {"iterations": {}, "converged": {}, "final_error": {}, "config": cfg.to_dict(), "solver": {}}
    # seconds in each stage, summed over bodies, into ``timings`` (benchmarks' time split; not in ``info``,
    # which is written to result.json and must not change from run to run)
    secs = timings if timings is not None else {}
    for stage in ("init", "graph", "solve", "marginals", "output"):
        secs[stage] = 0.0
    snooping = cfg.final_least_squares and cfg.kernel != "none"
    for body in take.bodies:
        raw = BodyFrames(take, body, cfg.default_plane_sigma_m)
        track = BodyTrack.empty(body.name, take.frame_times)
        if snooping:
            # Bonferroni over the body's planes of the take (each body is its own adjustment: a body's result
            # does not depend on which other bodies the take holds, and a study shards the take by body)
            threshold = snooping_threshold(raw.bounds[-1])
            info.setdefault("snooping_threshold_sigma", {})[body.name] = threshold
            solve, rejected, stages = solve_snooped(raw, cfg, threshold, whole_take_passes, secs)
            for key, value in stages.items():
                info.setdefault(key, {})[body.name] = value
        else:
            solve, rejected = solve_body(raw, cfg, whole_take_passes, secs=secs), None
            info.setdefault("final_stage", {})[body.name] = "robust" if cfg.kernel != "none" else "least_squares"
        if solve is None:
            tracks[body.name] = track
            continue
        problem, values = solve.problem, solve.values
        info["solver"][body.name] = "gtsam-lm" if problem.custom_factors == 0 else "python-gn"
        info.setdefault("plane_sigma_scale", {})[body.name] = solve.sigma_scale
        info.setdefault("q", {})[body.name] = [solve.cfg.q_rotation, solve.cfg.q_translation]
        if solve.loosened is not None:
            info.setdefault("prior_loosened_frames", {})[body.name] = solve.loosened
        info["iterations"][body.name] = solve.iterations
        info["converged"][body.name] = bool(solve.converged)
        info["final_error"][body.name] = solve.error
        track.status = problem.status
        track.iterations = problem.iterations
        t3 = _time.perf_counter()
        cov = batch_marginals(problem, values, take.n_frames) if cfg.covariance else None
        t4 = _time.perf_counter()
        secs["marginals"] += t4 - t3
        frames, cfg_b = solve.frames, solve.cfg
        if whole_take_passes:
            # every frame's pose and plane diagnostics in one pass (= graph.record_frame frame by frame)
            record_frames(track, frames, values, problem.first, problem.last, cfg_b)
        else:
            for k in range(problem.first, problem.last + 1):
                record_frame(track, k, values.atPose3(X(k)), frames[k], cfg_b, values.atVector(V(k)))
        if rejected is not None:
            add_rejected(track, raw, rejected, problem.first, problem.last)
        if progress is not None:
            progress(problem.last - problem.first + 1)
        if cov is not None:
            track.covariance = cov
            track.std = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
        tracks[body.name] = track
        secs["output"] += _time.perf_counter() - t4
    return TrackResult("batch", tracks, seconds=_time.perf_counter() - t_start, info=info)
