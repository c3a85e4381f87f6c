"""Offline batch smoothing: the whole take in one factor graph.

Well-determined frames enter as compressed factors (:mod:`graphmocap.engine.compress`); when every
factor of the graph is then built in, GTSAM's own ``LevenbergMarquardtOptimizer`` solves it in C++
(:func:`gtsam_optimize`). Otherwise (thin, strobed, re-acquired or doubtful frames keep the stacked
``CustomFactor``, or ``compressed_factors`` is off) the Python-driven Gauss–Newton loop below runs it.

Why a Python-driven Gauss–Newton loop: ``gtsam.LevenbergMarquardtOptimizer`` (and a one-shot iSAM2)
over 10,000 frames of Python ``CustomFactor``s were measured to slow down quadratically (783 s and
99 s), whereas ``graph.linearize(values).optimize()`` + ``retract`` reaches the same optimum in a few
seconds. Each step is a full Gauss–Newton step with a backtracking line search, so the cost never
increases; the robust kernels make it iteratively reweighted least squares. A test checks that it
reaches the same optimum as GTSAM's LM on a small take.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from graphmocap.engine.batch.output import frame_conflicts
from graphmocap.engine.batch.strobe_start import strobe_corrected
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import (
    CONFLICT_Q_FACTOR,
    CONFLICT_ROUNDS,
    REACQUIRE_FRAMES,
    V,
    X,
    first_state_priors,
    interpolated_plane_factor,
    motion_factor,
    plane_factor,
    predict,
    reacquired_plane_factors,
    strobe_split,
)
from graphmocap.engine.init import InitPass, init_pass
from graphmocap.engine.noise import rescaled
from graphmocap.engine.qestimate import resolve_q
from graphmocap.engine.timed import TIMED_REFORM_MOVED, TIMED_REFORMS, compressed_timing, reform, timed_start

__all__ = [
    "solve_graduated",
    "gauss_newton_run",
    "gtsam_optimize",
    "BatchProblem",
    "build_batch_problem",
    "gauss_newton",
    "BodySolve",
    "solve_body",
    "started_from",
]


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
    tail: bool = False  # a state one frame period after ``last`` carries the last frame's strobed planes
    factor_at: np.ndarray | None = None  # (n_frames,) graph index of frame k's compressed factor, −1 where none


def build_batch_problem(
    frames: BodyFrames, cfg: SmootherConfig, init: InitPass | None = None, q_scale: np.ndarray | None = None
) -> BatchProblem | None:
    """Initialise every frame (:func:`init_pass`) and build the graph of one body.

    ``q_scale`` (F,), optional: the motion factor into frame ``k`` uses the PSD ``q_scale[k]·q`` (see
    :func:`loosen_where_the_prior_conflicts`).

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
    custom = 0  # Python CustomFactors added
    tail = False
    # re-acquired: fixed by its own planes, with a frame not fixed among the REACQUIRE_FRAMES before it
    fixed_before = np.ones(n, bool)
    for lag in range(1, REACQUIRE_FRAMES + 1):
        fixed_before[first + lag :] &= ok[first : n - lag]
    reacquired_at = ok & ~fixed_before
    reacquired_at[first] = False
    psd = cfg.q_psd  # (the motion factors' PSD; × q_scale[k] where the prior is loosened)
    states = [gtsam.StateData(X(k), V(k), times[k]) for k in range(first, last + 1)]
    factor_at = np.full(n, -1, np.int64)
    for k in range(first, last + 1):
        reacquired = bool(reacquired_at[k])
        comp = compressed[k] if not reacquired else None
        if comp is not None:
            # a well-determined frame: ONE built-in factor, its robust optimum and information
            factor_at[k] = graph.size()
            graph.add(comp.factor)
        else:
            fp = frames[k]
            at, later = strobe_split(fp)
            if not cfg.strobe_interpolation or not later.any() or (k == last and k == first):
                at, later = np.ones(fp.n, bool), np.zeros(fp.n, bool)  # timing ignored (or nothing after)
            if at.any() and reacquired:
                # re-acquisition after a gap: inliers decided by the frame's own solve, Gaussian (see graph.py)
                for f in reacquired_plane_factors(X(k), fp.subset(at), inits[k], cfg):
                    graph.add(f)
                    custom += 1
            elif at.any():
                graph.add(plane_factor(X(k), fp.subset(at), cfg))
                custom += 1
            if later.any():
                # strobed planes: on the WNOA interpolation between this frame's state and the next (after
                # the last frame: a tail state one frame period on, carried by the motion prior alone)
                t_next = times[k + 1] if k < last else times[k] + (times[k] - times[k - 1])
                graph.add(interpolated_plane_factor(k, times[k], k + 1, t_next, fp.subset(later), cfg))
                custom += 1
                tail = k == last
        if k > first and not jumps[k]:
            psd_k = psd
            if q_scale is not None and q_scale[k] != 1.0:
                psd_k = replace(
                    cfg, q_rotation=cfg.q_rotation * q_scale[k], q_translation=cfg.q_translation * q_scale[k]
                ).q_psd
            # = graph.motion_factor(k - 1, times[k - 1], k, times[k], cfg_k), on the states built once
            graph.add(gtsam.WnoaMotionFactorPose3(states[k - 1 - first], states[k - first], psd_k))
        elif k > first:
            # the body jumped: a new segment with its own weak priors, no motion prior across the jump
            for f in first_state_priors(k, inits[k], np.zeros(6), cfg):
                graph.add(f)
        values.insert(X(k), comp.pose if comp is not None else inits[k])  # (compressed: its robust optimum)
    # velocity initial values: finite differences of the initial poses
    for k in range(first, last + 1):
        a, b = (k, k + 1) if k < last else (k - 1, k)
        if b > last or a < first:
            twist = np.zeros(6)
        else:
            twist = gtsam.Pose3.Logmap(inits[a].between(inits[b])) / (times[b] - times[a])
        values.insert(V(k), twist)
    if tail:
        dt = times[last] - times[last - 1]
        graph.add(motion_factor(last, times[last], last + 1, times[last] + dt, cfg))
        values.insert(X(last + 1), predict(values.atPose3(X(last)), values.atVector(V(last)), dt))
        values.insert(V(last + 1), values.atVector(V(last)))
    return BatchProblem(graph, values, first, last, status, iterations, custom, tail, factor_at)


def with_reformed(problem: BatchProblem, before: InitPass, after: InitPass) -> BatchProblem | None:
    """``problem`` with the frames whose compressed factor ``after`` re-formed (:func:`graphmocap.engine.timed.reform`)
    holding the new factor, swapped in place in its graph (the graph :func:`build_batch_problem` would build from
    ``after``, without re-building the rest); None when a frame changed path (a factor gone or new: re-build)."""
    if problem.factor_at is None or before.compressed is None or after.compressed is None:
        return None
    graph = problem.graph
    swaps = []
    for k, (old, new) in enumerate(zip(before.compressed, after.compressed, strict=True)):
        if old is new:
            continue
        if old is None or new is None or problem.factor_at[k] < 0:
            return None
        swaps.append((int(problem.factor_at[k]), new.factor))
    for i, f in swaps:
        graph.replace(i, f)
    return problem


def first_step(
    problem: BatchProblem, values: gtsam.Values, cfg: SmootherConfig
) -> tuple[gtsam.Values, int, float, bool]:
    """One Gauss–Newton step of ``problem`` from ``values`` (GTSAM's linearisation and elimination), kept when it
    lowers the graph's error; else GTSAM's LM from ``values`` (:func:`solve_problem`). Returns (values,
    iterations, error, converged) — converged False after the single step (the caller's test decides)."""
    e0 = problem.graph.error(values)
    _, delta = newton_decrement(problem.graph, values)
    trial = values.retract(delta)
    e1 = problem.graph.error(trial)
    if np.isfinite(e1) and e1 <= e0:
        return trial, 1, float(e1), False
    return solve_problem(problem, values, cfg)


def newton_decrement(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> tuple[float, gtsam.VectorValues]:
    """The decrease of ``graph``'s error that a Gauss–Newton step from ``values`` predicts, and the step.

    ``½χ²(0) − ½χ²(δ)`` of the graph linearised at ``values`` with ``δ`` its minimiser (``= ½ δᵀHδ`` with ``H`` the
    Gauss–Newton Hessian): the squared Newton decrement over 2, GTSAM's own linearisation and elimination (C++).
    """
    lin = graph.linearize(values)
    delta = lin.optimize()
    return float(lin.error(gtsam.VectorValues.Zero(delta)) - lin.error(delta)), delta


def gauss_newton(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    max_iterations: int = 20,
    tolerance: float = 1e-9,
    step_tolerance: float = 1e-9,
) -> tuple[gtsam.Values, int, float]:
    """Gauss–Newton with backtracking, driven from Python (:func:`gauss_newton_run` without the flag).

    Returns
    -------
    values : the optimum
    iterations : int
    error : float, final graph error (½ Σ whitened residual², robust loss for the stacked factors)
    """
    values, it, err, _ = gauss_newton_run(graph, values, max_iterations, tolerance, step_tolerance)
    return values, it, err


def gauss_newton_run(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    max_iterations: int = 20,
    tolerance: float = 1e-9,
    step_tolerance: float = 1e-9,
    chi2_tolerance: float = 0.0,
) -> tuple[gtsam.Values, int, float, bool]:
    """Gauss–Newton with a line search, driven from Python.

    Stops when the decrease of the error is below ``tolerance`` relative to it or below ``chi2_tolerance``
    (absolute, in the error's ½χ² units; :data:`CONVERGED_CHI2` from :func:`solve_problem`), when the largest update of
    any variable is below ``step_tolerance`` (m, rad, m/s, rad/s: the estimate no longer moves), when no
    step along the Gauss–Newton direction decreases the error (at the optimum to numerical precision) —
    these three are convergence — or after ``max_iterations`` (not converged).

    The line search backtracks (halving) when the full step increases the error. When the full step
    decreases it and the previous iteration's decrease shows *linear* convergence (this decrease more than
    :data:`LINEAR_CONVERGENCE_RATIO` of the last one — with a robust kernel the steps are iteratively
    reweighted least squares, whose weights ``w = ρ'(u)/u`` exceed the curvature ``ρ″(u)`` of the loss, so
    every step falls short along the slow directions), it also tries doubled steps (up to
    :data:`MAX_STEP_EXPANSION` ×) while the error keeps falling. Gauss–Newton proper (quadratic convergence)
    never triggers that.

    Returns
    -------
    values : the optimum
    iterations : int
    error : float, final graph error (½ Σ whitened residual², robust loss for the stacked factors)
    converged : bool, stopped by the convergence rule rather than the iteration cap
    """
    err = graph.error(values)
    it = 0
    last_decrease = None
    while it < max_iterations:
        it += 1
        delta = graph.linearize(values).optimize()
        if np.max(np.abs(delta.vector()), initial=0.0) < step_tolerance:
            # converged: the step is below numerical relevance; take it without another error pass
            values = values.retract(delta)
            return values, it, graph.error(values), True
        step = 1.0
        while True:
            trial = values.retract(delta if step == 1.0 else delta.scale(step))
            trial_err = graph.error(trial)
            if trial_err <= err or step < 1e-3:
                break
            step *= 0.5
        if trial_err > err:
            return values, it, err, True  # no descent along the Gauss–Newton direction: at the optimum
        if step == 1.0 and last_decrease is not None and err - trial_err > LINEAR_CONVERGENCE_RATIO * last_decrease:
            while step < MAX_STEP_EXPANSION:
                longer = values.retract(delta.scale(2.0 * step))
                longer_err = graph.error(longer)
                if longer_err >= trial_err:
                    break
                trial, trial_err, step = longer, longer_err, 2.0 * step
        decrease = err - trial_err
        values, err = trial, trial_err
        if decrease <= max(tolerance * err, chi2_tolerance, 1e-300):
            return values, it, err, True
        last_decrease = decrease
    return values, it, err, False


#: Error decrease (½χ² units) below which the estimate no longer moves against its own uncertainty: a step
#: that lowers ½χ² by Δ moved the state by at most sqrt(2Δ) standard deviations (Mahalanobis, in the joint
#: posterior) — every pose by less than 0.045 of its own σ at 1e-3. Independent of the take's size, unlike
#: ``tolerance`` (relative): reweighted least squares with a bounded-loss kernel creeps on at 1e-6 relative
#: per iteration after the estimate has settled (Tukey on ``optotrak_strobed``: RMSE changes in the fifth
#: digit over the last ten iterations before the 1e-7 rule stops it).
CONVERGED_CHI2 = 1e-3
#: Successive error decreases in this ratio or more (linear convergence, reweighted least squares) make
#: :func:`gauss_newton_run` try longer steps; Gauss–Newton near its optimum shrinks them far faster.
LINEAR_CONVERGENCE_RATIO = 0.25
#: Longest step :func:`gauss_newton_run` tries, in multiples of the Gauss–Newton step.
MAX_STEP_EXPANSION = 16.0


def gtsam_optimize(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int = 20, tolerance: float = 1e-9
) -> tuple[gtsam.Values, int, float, bool]:
    """``gtsam.LevenbergMarquardtOptimizer`` (for graphs without Python factors: then it is all C++).

    Stops at a relative error decrease below ``tolerance`` or after ``max_iterations``; returns
    (optimum, iterations, final error, converged) like :func:`gauss_newton_run`.
    """
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(tolerance))
    params.setAbsoluteErrorTol(0.0)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    out = opt.optimize()
    return out, int(opt.iterations()), float(opt.error()), int(opt.iterations()) < int(max_iterations)


def solve_problem(problem: BatchProblem, values: gtsam.Values, cfg: SmootherConfig):
    """Optimise ``problem`` from ``values``: GTSAM's LM when every factor is built in, else :func:`gauss_newton_run`."""
    if problem.custom_factors == 0:
        return gtsam_optimize(problem.graph, values, cfg.max_iterations, cfg.tolerance)
    return gauss_newton_run(problem.graph, values, cfg.max_iterations, cfg.tolerance, chi2_tolerance=CONVERGED_CHI2)


#: Gauss–Newton steps on the re-formed timed Gaussians, each after a convergence test that failed, before GTSAM's
#: LM takes over (:func:`solve_body`). (A plain step: LM's damped system holds one prior per variable, an LM
#: iteration measured ~3× a Gauss–Newton step's linearisation and elimination on these chains.)
TIMED_GN_STEPS = 2


#: Kernels whose loss is convex: a single Gauss–Newton stage converges to the one optimum.
CONVEX_KERNELS = ("none", "huber")
#: Kernels whose loss is bounded (ρ → const): a plane far off at the start has no pull left, so it can never
#: be drawn back (``graduated: auto`` starts these from the convex Huber optimum).
BOUNDED_LOSS_KERNELS = ("tukey", "geman_mcclure")


def graduates(cfg: SmootherConfig) -> bool:
    """Whether :func:`solve_graduated` runs the convex Huber stage first for ``cfg``: ``graduated`` true and
    a non-convex kernel, or ``graduated: auto`` and a kernel of bounded loss."""
    if cfg.graduated == "auto":
        return cfg.kernel in BOUNDED_LOSS_KERNELS
    return bool(cfg.graduated) and cfg.kernel not in CONVEX_KERNELS


def solve_graduated(
    frames: BodyFrames, cfg: SmootherConfig, init: InitPass, problem: BatchProblem, start: gtsam.Values | None = None
) -> tuple[gtsam.Values, int, float, bool]:
    """Optimise ``problem`` with graduated non-convexity: first the convex Huber loss, then ``cfg.kernel``.

    A redescending kernel started far from the optimum may discount good planes that merely disagree with
    a poor start (strobed frames start from per-frame solves that ignore the strobe timing: their late
    markers sit millimetres off, where Tukey's weight is exactly 0 — measured: 71 mm RMSE, diverging, on
    ``real_optotrak``), and converges slowly. The Huber stage (same threshold) is convex: it reaches its
    single optimum from the initialisation, close to the robust one; the final kernel then starts there
    and decides the outliers from poses that are already consistent with the good planes. One stage when
    :func:`graduates` says no. ``start``: the values to start from (default ``problem.initial``).

    Returns
    -------
    values, iterations (all stages), final error, converged (every stage stopped by the convergence rule)
    """
    values, iters, converged = (problem.initial if start is None else start), 0, True
    # (a graph of compressed frames only has no robust kernel left to graduate: each frame is its
    # robust optimum's quadratic already)
    if graduates(cfg) and problem.custom_factors:
        convex = build_batch_problem(frames, replace(cfg, kernel="huber"), init)
        values, it, _, conv = solve_problem(convex, values, cfg)
        iters, converged = iters + it, converged and conv
    values, it, err, conv = solve_problem(problem, values, cfg)
    return values, iters + it, err, converged and conv


#: Frames on each side of a conflicting frame whose motion factors are loosened.
CONFLICT_SPAN = 3


def prior_conflicts(
    frames: BodyFrames, values: gtsam.Values, problem: BatchProblem, cfg: SmootherConfig, init: InitPass
) -> np.ndarray:
    """(F,) bool: frames fixed by their own planes whose planes disagree with the smoothed pose.

    The test compares the planes' whitened squared residuals ``u = r/σ`` at the smoothed pose with those at
    the frame's own per-frame optimum (``init``), over the planes measured at the frame time that are
    inliers of the own optimum (:func:`graphmocap.engine.graph.prior_conflict`).
    The motion prior is then too stiff there for the real motion (a single PSD over a take whose motion
    has bursts), not the planes.
    """
    # every frame at once (= prior_conflict frame by frame over the solved frames with ≥ min_planes planes at
    # the frame time and an own optimum; a test checks)
    return frame_conflicts(frames, values, problem.first, problem.last, problem.status, init.inits, cfg.min_planes)


def loosen_where_the_prior_conflicts(
    frames: BodyFrames, cfg: SmootherConfig, init: InitPass, problem: BatchProblem, values: gtsam.Values
) -> tuple[BatchProblem, gtsam.Values, int, bool, int]:
    """Re-solve with the motion prior loosened around frames whose own planes contradict it.

    Up to ``CONFLICT_ROUNDS`` rounds: the PSD of the motion factors within ``CONFLICT_SPAN`` frames of each
    conflicting frame is multiplied by ``CONFLICT_Q_FACTOR``, the graph rebuilt and Gauss–Newton continued
    from ``values``. A take without conflicts is returned unchanged.

    Returns
    -------
    problem, values, extra iterations, converged (of the last re-solve; True without one), frames loosened
    """
    q_scale = np.ones(frames.n_frames)
    iters, converged = 0, True
    for _ in range(CONFLICT_ROUNDS):
        bad = np.flatnonzero(prior_conflicts(frames, values, problem, cfg, init))
        if bad.size == 0:
            break
        near = np.zeros(frames.n_frames, bool)
        for k in bad:
            near[max(0, k - CONFLICT_SPAN) : k + CONFLICT_SPAN + 1] = True
        q_scale[near] *= CONFLICT_Q_FACTOR
        problem = build_batch_problem(frames, cfg, init, q_scale)
        values, it, _, converged = solve_problem(problem, values, cfg)
        iters += it
    return problem, values, iters, converged, int(np.count_nonzero(q_scale > 1.0))


def started_from(initial: gtsam.Values, start: gtsam.Values) -> gtsam.Values:
    """``initial`` with every key that ``start`` holds too taken from ``start`` (a pose or a twist)."""
    out = gtsam.Values()
    pose_chr = gtsam.Symbol(X(0)).chr()
    for key in initial.keys():
        src = start if start.exists(key) else initial
        if gtsam.Symbol(key).chr() == pose_chr:
            out.insert(key, src.atPose3(key))
        else:
            out.insert(key, src.atVector(key))
    return out


@dataclass
class BodySolve:
    """One stage of a body's batch solve (:func:`solve_body`): its frames (sigmas as solved), start, graph, optimum."""

    frames: BodyFrames
    init: InitPass
    cfg: SmootherConfig  # with the body's numeric PSDs
    problem: BatchProblem
    values: gtsam.Values
    iterations: int
    error: float
    converged: bool
    sigma_scale: float
    loosened: int | None  # frames whose motion prior was loosened (None: adaptive_prior off or no solve)


def solve_body(
    raw: BodyFrames,
    cfg: SmootherConfig,
    whole_take_passes: bool = True,
    start: gtsam.Values | None = None,
    secs: dict | None = None,
) -> BodySolve | None:
    """Initialise, build and solve one body's graph over the take (``start``: values to start the solve from,
    where they hold the key; default the initialisation). None when no frame fixes the pose."""
    secs = secs if secs is not None else {}
    t0 = _time.perf_counter()
    ip = init_pass(raw, cfg, compiled_run=whole_take_passes)
    cfg_b = resolve_q(cfg, raw.frame_times, ip.poses(), ip.ok)
    frames, ip, scale = rescaled(raw, cfg, ip)
    if cfg.strobe_interpolation and not compressed_timing(cfg):
        ip = strobe_corrected(frames, ip, cfg.init_reject_k)  # strobed frames start on their own timing
    timed = frames  # (the planes with their own times; ``frames`` below: as the graph holds them)
    if compressed_timing(cfg):
        # timed planes moved to their frame times along the starts' twists: compressed frames (engine/timed.py)
        frames, ip = timed_start(timed, ip, cfg)
        if frames is not timed:
            ip = strobe_corrected(frames, ip, cfg.init_reject_k)  # (the frames left on the exact path, if any)
    t1 = _time.perf_counter()
    problem = build_batch_problem(frames, cfg_b, ip)
    t2 = _time.perf_counter()
    secs["init"] = secs.get("init", 0.0) + t1 - t0
    secs["graph"] = secs.get("graph", 0.0) + t2 - t1
    if problem is None:
        return None
    values0 = problem.initial if start is None else started_from(problem.initial, start)
    # timed frames on Gaussians formed at the start, GTSAM's own factors alone: ONE Gauss–Newton step there (the
    # Gaussians of the start are not the answer; those re-formed at the solution are, and the test after the
    # re-form below is the convergence test of the whole solve). LM from the start when that step does not
    # lower the error.
    one_step = TIMED_REFORMS > 0 and frames is not timed and problem.custom_factors == 0
    try:
        if one_step:
            values, iters, err, converged = first_step(problem, values0, cfg_b)
        else:
            values, iters, err, converged = solve_graduated(frames, cfg_b, ip, problem, values0)
    except RuntimeError:
        # an indeterminate system (e.g. a long gap with a too-weak prior): keep the initialisation
        values, iters, err, converged = values0, 0, float("nan"), False
    for n_reform in range(TIMED_REFORMS if frames is not timed and np.isfinite(err) else 0):
        # the timed frames' Gaussians re-formed at the solution (at its states and smoothed twists), then the test:
        # the re-formed graph's Gauss–Newton step predicts a decrease that the solvers' own rules call converged
        # (below CONVERGED_CHI2, or below ``tolerance`` relative to the error, LM's rule) — the point is then the
        # re-formed graph's optimum, that step is taken and the solve ends. Otherwise the step is taken and the
        # test repeated, up to TIMED_GN_STEPS tests; then GTSAM's LM from there. Re-formed again while the solution
        # moves off the point they were formed at (TIMED_REFORM_MOVED; fast motion, docs/timed-planes.md).
        t_reform = _time.perf_counter()
        frames2, ip2 = reform(timed, ip, values, problem.first, problem.last, cfg)
        swapped = with_reformed(problem, ip, ip2)
        frames, ip = frames2, ip2
        if swapped is None:
            problem = build_batch_problem(frames, cfg_b, ip)
            start_values = started_from(problem.initial, values)
        else:
            problem, start_values = swapped, values
        try:
            rule = max(CONVERGED_CHI2, cfg_b.tolerance * abs(err))
            vals, it, conv, first_decrease = start_values, 0, False, None
            while it < TIMED_GN_STEPS:
                decrease, delta = newton_decrement(problem.graph, vals)
                first_decrease = decrease if first_decrease is None else first_decrease
                vals, it = vals.retract(delta), it + 1
                if decrease <= rule:
                    conv = True
                    break
            if conv:
                values, err = vals, problem.graph.error(vals)
                stage = "timed_reform_converged"
            else:
                values, it2, err, conv = solve_problem(problem, vals, cfg_b)
                it += it2
                stage = "timed_reform_solved_again"
        except RuntimeError:
            break
        # (counts, the first test's decrease and the Gauss–Newton steps for the benchmarks' split, not result.json)
        secs[stage] = secs.get(stage, 0) + 1
        if n_reform == 0:
            secs["timed_reform_decrease"] = first_decrease
        secs["timed_reform_gn_steps"] = secs.get("timed_reform_gn_steps", 0) + min(it, TIMED_GN_STEPS)
        secs["timed_reform_s"] = secs.get("timed_reform_s", 0.0) + _time.perf_counter() - t_reform
        secs["timed_reforms"] = secs.get("timed_reforms", 0) + 1
        iters, converged = iters + it, (converged or one_step) and conv
        if stage == "timed_reform_converged" and first_decrease <= TIMED_REFORM_MOVED:
            break  # (the Gaussians re-formed at the solution moved it by less than their uncertainty)
        # else the solution left the point the Gaussians were formed at: re-form there again
    loosened = None
    if cfg.adaptive_prior and np.isfinite(err):
        problem, values, extra, conv2, loosened = loosen_where_the_prior_conflicts(frames, cfg_b, ip, problem, values)
        iters, converged = iters + extra, converged and conv2
    secs["solve"] = secs.get("solve", 0.0) + _time.perf_counter() - t2
    return BodySolve(frames, ip, cfg_b, problem, values, iters, err, converged, scale, loosened)
