"""Offline batch smoothing: the whole take in one factor graph.

Well-determined frames enter as compressed factors (:mod:`graphmocap.engine.compress`); when every
factor of the graph is then built in, GTSAM's own ``LevenbergMarquardtOptimizer`` solves it in C++
(:func:`gtsam_optimize`). Otherwise (thin, strobed or doubtful frames keep the stacked ``CustomFactor``,
or ``compressed_factors`` is off) the Python-driven Gauss–Newton loop below runs it.

Why a Python-driven Gauss–Newton loop: ``gtsam.LevenbergMarquardtOptimizer`` (and a one-shot iSAM2)
over 10,000 frames of Python ``CustomFactor``s were measured to slow down quadratically (783 s and
99 s), whereas ``graph.linearize(values).optimize()`` + ``retract`` reaches the same optimum in a few
seconds. Each step is a full Gauss–Newton step with a backtracking line search, so the cost never
increases; the robust kernels make it iteratively reweighted least squares. A test checks that it
reaches the same optimum as GTSAM's LM on a small take.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import gtsam
import numpy as np

from graphmocap.core.model import Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import (
    V,
    X,
    first_state_priors,
    interpolated_plane_factor,
    motion_factor,
    plane_factor,
    record_frame,
    strobe_split,
)
from graphmocap.engine.init import InitPass, init_pass
from graphmocap.engine.qestimate import resolve_q
from graphmocap.engine.window import chain_marginal_covariances

__all__ = ["BatchProblem", "build_batch_problem", "gauss_newton", "gtsam_optimize", "track_batch"]


@dataclass
class BatchProblem:
    """Graph and initial values of one body over a take.

    Attributes
    ----------
    graph : gtsam.NonlinearFactorGraph
    initial : gtsam.Values
    first, last : int, the frame span in the graph (inclusive); frames outside have no estimate
    status : (n_frames,) str, ``solved`` where the Newton initialisation was well determined,
        ``predicted`` where the motion prior carries the frame, ``failed`` outside the span
    iterations : (n_frames,) int, Newton iterations of the initialisation
    """

    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    first: int
    last: int
    status: np.ndarray
    iterations: np.ndarray
    custom_factors: int = 0  # Python CustomFactors in the graph (0: GTSAM's own optimiser can run it)


def build_batch_problem(frames: BodyFrames, cfg: SmootherConfig, init: InitPass | None = None) -> BatchProblem | None:
    """Initialise every frame (:func:`init_pass`) and build the graph of one body.

    Returns ``None`` when no frame of the take is well determined (nothing can fix the pose).
    """
    n = frames.n_frames
    times = frames.frame_times
    status = np.full(n, "failed", dtype="<U12")
    init = init if init is not None else init_pass(frames, cfg)
    inits, ok, iterations, jumps = list(init.inits), init.ok, init.iterations, init.jumps
    good = np.flatnonzero(ok)
    if good.size == 0:
        return None
    first, last = 0, n - 1
    # frames before the first fix: carried backwards from it by the motion prior
    for k in range(good[0] - 1, -1, -1):
        inits[k] = inits[k + 1]
    status[first : last + 1] = np.where(ok[first : last + 1], "solved", "predicted")

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    k0 = int(good[0])
    # the weak velocity prior is centred on the finite-difference twist of the first two fixes, so it
    # does not bias a body that is already moving when the take starts
    v0 = np.zeros(6)
    if good.size > 1 and good[1] == k0 + 1:
        v0 = gtsam.Pose3.Logmap(inits[k0].between(inits[k0 + 1])) / (times[k0 + 1] - times[k0])
    for f in first_state_priors(k0, inits[k0], v0, cfg):
        graph.add(f)
    compressed = init.compressed or [None] * n
    custom = 0
    for k in range(first, last + 1):
        fp = frames[k]
        comp = compressed[k]
        if comp is not None:
            # a well-determined frame: ONE built-in factor, its robust optimum and information
            graph.add(comp.factor)
            values.insert(X(k), comp.pose)
        else:
            at, later = strobe_split(fp)
            if not cfg.strobe_interpolation or k == last or not later.any():
                at, later = np.ones(fp.n, bool), np.zeros(fp.n, bool)  # timing ignored (or nothing after)
            if at.any():
                graph.add(plane_factor(X(k), fp.subset(at), cfg))
                custom += 1
            if later.any():
                # strobed planes: on the WNOA interpolation between this frame's state and the next
                graph.add(interpolated_plane_factor(k, times[k], k + 1, times[k + 1], fp.subset(later), cfg))
                custom += 1
            values.insert(X(k), inits[k])
        if k > first and not jumps[k]:
            graph.add(motion_factor(k - 1, times[k - 1], k, times[k], cfg))
        elif k > first:
            # the body jumped: a new segment with its own weak priors, no motion prior across the jump
            for f in first_state_priors(k, inits[k], np.zeros(6), cfg):
                graph.add(f)
    # velocity initial values: finite differences of the initial poses
    for k in range(first, last + 1):
        a, b = (k, k + 1) if k < last else (k - 1, k)
        if b > last or a < first:
            twist = np.zeros(6)
        else:
            twist = gtsam.Pose3.Logmap(inits[a].between(inits[b])) / (times[b] - times[a])
        values.insert(V(k), twist)
    return BatchProblem(graph, values, first, last, status, iterations, custom)


def gauss_newton(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    max_iterations: int = 20,
    tolerance: float = 1e-9,
    step_tolerance: float = 1e-9,
) -> tuple[gtsam.Values, int, float]:
    """Gauss–Newton with backtracking, driven from Python.

    Stops when the relative decrease of the error is below ``tolerance``, when the largest update of
    any variable is below ``step_tolerance`` (m, rad, m/s, rad/s: the estimate no longer moves), or
    after ``max_iterations``.

    Returns
    -------
    values : the optimum
    iterations : int
    error : float, final graph error (½ Σ whitened residual², robust loss for the stacked factors)
    """
    err = graph.error(values)
    it = 0
    while it < max_iterations:
        it += 1
        delta = graph.linearize(values).optimize()
        if np.max(np.abs(delta.vector()), initial=0.0) < step_tolerance:
            # converged: the step is below numerical relevance; take it without another error pass
            values = values.retract(delta)
            err = graph.error(values)
            break
        step = 1.0
        while True:
            trial = values.retract(delta if step == 1.0 else delta.scale(step))
            trial_err = graph.error(trial)
            if trial_err <= err or step < 1e-3:
                break
            step *= 0.5
        if trial_err > err:
            break  # no descent along the Gauss–Newton direction: at the optimum (to numerical precision)
        decrease = err - trial_err
        values, err = trial, trial_err
        if decrease <= tolerance * max(err, 1e-300):
            break
    return values, it, err


def gtsam_optimize(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int = 20, tolerance: float = 1e-9
) -> tuple[gtsam.Values, int, float]:
    """``gtsam.LevenbergMarquardtOptimizer`` (for graphs without Python factors: then it is all C++).

    Stops at a relative error decrease below ``tolerance`` or after ``max_iterations``; returns
    (optimum, iterations, final error) like :func:`gauss_newton`.
    """
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(tolerance))
    params.setAbsoluteErrorTol(0.0)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    out = opt.optimize()
    return out, int(opt.iterations()), float(opt.error())


def _marginals(problem: BatchProblem, values: gtsam.Values, n_frames: int) -> np.ndarray | None:
    """(n_frames, 6, 6) marginal pose covariances (NaN outside the span), None if not computable.

    The batch graph is a chain of states, so the marginals come from one forward and one backward
    recursion over its linearisation (:func:`~graphmocap.engine.window.chain_marginal_covariances`,
    O(frames)); ``gtsam.Marginals`` (per-key Bayes-tree queries, 3× slower) where that does not apply.
    """
    cov = np.full((n_frames, 6, 6), np.nan)
    span = range(problem.first, problem.last + 1)
    try:
        chain = chain_marginal_covariances(problem.graph.linearize(values), [(X(k), V(k)) for k in span])
        if chain is not None:
            cov[problem.first : problem.last + 1] = chain
            return cov
        marginals = gtsam.Marginals(problem.graph, values)
        for k in span:
            cov[k] = marginals.marginalCovariance(X(k))
    except RuntimeError:
        return None
    return cov


def track_batch(take: Take, config: SmootherConfig | None = None, progress=None) -> TrackResult:
    """Smooth every body of ``take`` over the whole take (offline, highest accuracy).

    Returns
    -------
    TrackResult with method ``batch``; ``std``/``covariance`` hold the marginal covariances when
    ``config.covariance`` is set.
    """
    cfg = config or SmootherConfig()
    t_start = _time.perf_counter()
    tracks: dict[str, BodyTrack] = {}
    info: dict = {"iterations": {}, "final_error": {}, "config": cfg.to_dict(), "solver": {}}
    # seconds in each stage, summed over bodies (benchmarks' time split)
    secs = info["seconds"] = {"init": 0.0, "graph": 0.0, "solve": 0.0, "marginals": 0.0, "output": 0.0}
    for body in take.bodies:
        t0 = _time.perf_counter()
        frames = BodyFrames(take, body, cfg.default_plane_sigma_m)
        track = BodyTrack.empty(body.name, take.frame_times)
        ip = init_pass(frames, cfg)
        cfg_b = resolve_q(cfg, take.frame_times, ip.poses(), ip.ok)
        info.setdefault("q", {})[body.name] = [cfg_b.q_rotation, cfg_b.q_translation]
        t1 = _time.perf_counter()
        problem = build_batch_problem(frames, cfg_b, ip)
        t2 = _time.perf_counter()
        secs["init"] += t1 - t0
        secs["graph"] += t2 - t1
        if problem is None:
            tracks[body.name] = track
            continue
        info["solver"][body.name] = "gtsam-lm" if problem.custom_factors == 0 else "python-gn"
        try:
            if problem.custom_factors == 0:
                # every factor is built in: GTSAM's own optimiser, all in C++
                values, iters, err = gtsam_optimize(
                    problem.graph, problem.initial, cfg_b.max_iterations, cfg_b.tolerance
                )
            else:
                values, iters, err = gauss_newton(problem.graph, problem.initial, cfg_b.max_iterations, cfg_b.tolerance)
        except RuntimeError:
            # an indeterminate system (e.g. a long gap with a too-weak prior): keep the initialisation
            values, iters, err = problem.initial, 0, float("nan")
        info["iterations"][body.name] = iters
        info["final_error"][body.name] = err
        track.status = problem.status
        track.iterations = problem.iterations
        t3 = _time.perf_counter()
        secs["solve"] += t3 - t2
        cov = None
        if cfg.covariance:
            cov = _marginals(problem, values, take.n_frames)
        t4 = _time.perf_counter()
        secs["marginals"] += t4 - t3
        for k in range(problem.first, problem.last + 1):
            pose = values.atPose3(X(k))
            record_frame(track, k, pose, frames[k], cfg_b, values.atVector(V(k)))
            if progress is not None:
                progress(1)
        if cov is not None:
            track.covariance = cov
            track.std = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))
        tracks[body.name] = track
        secs["output"] += _time.perf_counter() - t4
    return TrackResult("batch", tracks, seconds=_time.perf_counter() - t_start, info=info)
