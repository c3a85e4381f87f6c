"""The per-frame initialisation both smoothers share (pure: gtsam + numpy).

Each frame's starting pose comes from the per-frame Newton solve (:mod:`graphmocap.perframe`) started at
the motion-prior prediction, with the document's deviation filter, a restart from the cube rotations
when the body jumped and a robust re-solve in outlier storms (:func:`newton_init`); a prediction that
explains more planes wins (:func:`better_start`). :func:`init_pass` runs this over a whole take (the
batch smoother's initial values and the fixed-lag tracker's ``auto`` motion-prior estimate).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from graphmocap.engine.compress import Compressed, compress_from, fast_start, frame_start_for
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import STROBE_TOL_S, BodyFrames, FramePlanes, strobed_frames
from graphmocap.engine.gaps import bridge_gap, fix_rates
from graphmocap.engine.graph import X, pose3, pose_rows, predict
from graphmocap.factors.compressed import MAX_INFORMATION_COND
from graphmocap.factors.kernels import weight as robust_weight
from graphmocap.perframe.solver import cube_rotations, solve_frame, solve_frames
from graphmocap.perframe.start_run import RunState

__all__ = [
    "FrameInit",
    "InitPass",
    "newton_init",
    "better_start",
    "is_jump",
    "inlier_fraction",
    "bootstrap_solve",
    "init_pass",
]


@dataclass
class FrameInit:
    """Result of the per-frame Newton initialisation.

    Attributes
    ----------
    ok : bool, the frame's own planes determine the pose
    pose : gtsam.Pose3 or None
    iterations : int, Newton iterations
    rejected : (N,) bool, planes left out by the init's deviation filter
    """

    ok: bool
    pose: gtsam.Pose3 | None
    iterations: int
    rejected: np.ndarray


_CUBE = cube_rotations()


def bootstrap_solve(fp: FramePlanes, weights: np.ndarray):
    """Newton from each of the 24 cube rotations (every rotation lies within 63° of one, inside the
    parameterisation's reach); the converged, well-determined solution of least cost, or ``None``."""
    n = fp.n
    A = len(_CUBE)
    bs = solve_frames(
        np.broadcast_to(fp.normals, (A, n, 3)),
        np.broadcast_to(fp.offsets, (A, n)),
        np.broadcast_to(fp.points, (A, n, 3)),
        _CUBE,
        np.zeros((A, 3)),
        np.broadcast_to(weights, (A, n)),
    )
    cost = np.where(bs.ok & bs.converged, np.sum(weights * bs.residuals**2, axis=1), np.inf)
    a = int(np.argmin(cost))
    return bs.frame(a) if np.isfinite(cost[a]) else None


def _residuals(R: np.ndarray, t: np.ndarray, fp: FramePlanes) -> np.ndarray:
    """(N,) plane residuals (m) of a pose; the frame's arrays are already validated."""
    return np.einsum("ij,ij->i", fp.normals, fp.points @ R.T + t) - fp.offsets  # e = n·(R X + t) − d


def _within(r: np.ndarray, fp: FramePlanes, threshold: float = 5.0) -> float:
    """Fraction of the residuals ``r`` within ``threshold`` plane sigmas."""
    return float(np.count_nonzero(np.abs(r) < threshold * fp.sigmas) / fp.n)


def _inliers(sol, fp: FramePlanes) -> float:
    """Fraction of planes within 5 sigmas of a solve's pose (0 for an unusable solve or one on a subset)."""
    r = np.asarray(sol.residuals, float)
    if r.shape[0] != fp.n or not np.all(np.isfinite(r)):
        return 0.0
    return _within(r, fp)


def newton_init(fp: FramePlanes, pred: gtsam.Pose3 | None, cfg: SmootherConfig) -> FrameInit:
    """Per-frame Newton solve started at the prediction, with the document's deviation filter.

    Without a prediction (the first fix of a take) Newton is started from the 24 cube rotations.
    The filter (drop planes deviating more than ``k ×`` the mean, solve again) keeps wrong IDs out
    of the *starting point*; the graph still sees every plane through its robust kernel.
    """
    none = np.zeros(fp.n, bool)
    if fp.n < cfg.min_planes or not cfg.newton_init:
        return FrameInit(False, None, 0, none)
    w = 1.0 / fp.sigmas**2
    if pred is None:
        sol = bootstrap_solve(fp, w)
        if sol is None:
            return FrameInit(False, None, 0, none)
    else:
        sol = solve_frame(fp.normals, fp.offsets, fp.points, pred.rotation().matrix(), pred.translation(), weights=w)
        if (not sol.ok or not sol.converged) and fp.n >= 9 and _inliers(sol, fp) < 0.5:
            # Newton from the prediction did not settle and explains few planes: the prediction may be
            # too far off (the body jumped). Start from the cube group; keep what explains more planes.
            boot = bootstrap_solve(fp, w)
            if boot is not None and _inliers(boot, fp) > max(_inliers(sol, fp), 0.7):
                sol = boot
    iters = int(sol.iterations)
    if not sol.ok:
        return FrameInit(False, None, iters, none)
    dev = np.abs(sol.residuals) / fp.sigmas  # whitened deviations
    # the document's rule (k × the mean deviation), but never below 6σ: with hundreds of Gaussian
    # planes a few always pass 3× the mean, and refitting for them would only cost time
    rejected = dev > max(cfg.init_reject_k * dev.mean(), 6.0)
    filtered = False  # the filter dropped planes and the re-solve on the rest succeeded
    if rejected.any() and fp.n - rejected.sum() >= cfg.min_planes:
        keep = ~rejected
        sol2 = solve_frame(fp.normals[keep], fp.offsets[keep], fp.points[keep], sol.R, sol.t, weights=w[keep])
        iters += int(sol2.iterations)
        if sol2.ok:
            sol, filtered = sol2, True
    else:
        rejected = none
    if pred is not None and (filtered or _inliers(sol, fp) < 0.8):
        # wrong IDs found by the filter, or many planes disagree (an outlier storm): iteratively reweighted
        # Newton from the prediction with the graph's robust kernel keeps the planes that agree with each
        # other near it. After the filter it is taken whenever it explains planes at all: measured a better
        # start than the filtered least-squares solve (wrong_ids: 2.6 % lower RMSE for both smoothers)
        rsol, rit = _irls_from(pred, fp, cfg)
        iters += rit
        if rsol is not None and _inliers(rsol, fp) > (0.0 if filtered else _inliers(sol, fp)):
            sol = rsol
    return FrameInit(True, pose3(sol.R, sol.t), iters, rejected)


def _irls_from(pose: gtsam.Pose3, fp: FramePlanes, cfg: SmootherConfig, passes: int = 5):
    """Robust per-frame solve: Newton with weights ``w(u_i)/σ_i²`` recomputed from the residuals."""
    kernel = cfg.kernel if cfg.kernel != "none" else "cauchy"
    R, t = pose.rotation().matrix(), pose.translation()
    best, iters = None, 0
    for _ in range(passes):
        r = _residuals(R, t, fp)
        w = robust_weight(r / fp.sigmas, kernel, cfg.kernel_param) / fp.sigmas**2
        if np.count_nonzero(w > 1e-12 * w.max(initial=0.0)) < cfg.min_planes:
            break
        sol = solve_frame(fp.normals, fp.offsets, fp.points, R, t, weights=w)
        iters += int(sol.iterations)
        if not sol.ok:
            break
        step = np.linalg.norm(sol.t - t)
        R, t, best = sol.R, sol.t, sol
        if step < 1e-9:
            break
    if best is None:
        return None, iters
    # residuals of every plane at the robust pose (the solve reports them for all rows)
    return best, iters


def inlier_fraction(pose: gtsam.Pose3, fp: FramePlanes, threshold: float = 5.0) -> float:
    """Fraction of the frame's planes within ``threshold`` sigmas of ``pose`` (1.0 for no planes)."""
    if fp.n == 0:
        return 1.0
    M = pose.matrix()
    return _within(_residuals(M[:3, :3], M[:3, 3], fp), fp, threshold)


def better_start(pred: gtsam.Pose3 | None, init: FrameInit, fp: FramePlanes) -> FrameInit:
    """``init``, unless the prediction explains more of the frame's planes than the Newton solution.

    With many wrong IDs (an outlier storm) least squares settles between the right and the wrong
    planes and explains neither; the motion-prior prediction is then the better starting point, and
    the robust kernels in the graph decide. The frame then does not count as fixed by its own planes.
    """
    if pred is None or not init.ok:
        return init
    fi = inlier_fraction(init.pose, fp)
    if fi < 0.95 and inlier_fraction(pred, fp) > fi:  # (a solve that explains ~all planes stands)
        return FrameInit(False, None, init.iterations, init.rejected)
    return init


def is_jump(pred: gtsam.Pose3 | None, init: FrameInit, fp: FramePlanes, cfg: SmootherConfig) -> bool:
    """The body jumped (teleport, or lost and found elsewhere): the frame's own solution explains its
    planes and lies farther from the motion-prior prediction than any motion between two frames
    (``cfg.jump_m`` or ``cfg.jump_rad``) — a drifting prediction is corrected by the graph instead."""
    if pred is None or not init.ok:
        return False
    d = pred.between(init.pose)
    far = np.linalg.norm(d.translation()) > cfg.jump_m or np.linalg.norm(gtsam.Rot3.Logmap(d.rotation())) > cfg.jump_rad
    return bool(far and inlier_fraction(init.pose, fp) > 0.7)


@dataclass
class InitPass:
    """Forward pass of the per-frame Newton initialisation over one body's frames.

    Attributes
    ----------
    inits : list of gtsam.Pose3 or None (frames before the first fix)
    ok : (F,) bool, the frame's own planes fixed the pose
    iterations : (F,) int, Newton iterations
    jumps : (F,) bool, the body jumped at this frame (no motion prior across it)
    """

    inits: list
    ok: np.ndarray
    iterations: np.ndarray
    jumps: np.ndarray
    compressed: list | None = None  # per frame: engine.compress.Compressed or None (stacked factor)
    compiled_frames: int = 0  # frames started by the compiled run (:func:`graphmocap.perframe.start_run.start_run`)

    def poses(self) -> np.ndarray:
        """(F, 7) rows of the initial poses (NaN where none)."""
        out = np.full((len(self.inits), 7), np.nan)
        have = [k for k, p in enumerate(self.inits) if p is not None]
        if have:
            M = np.array([self.inits[k].matrix() for k in have])
            out[have] = pose_rows(M[:, :3, :3], M[:, :3, 3])  # (= graph.pose_to_row of each)
        return out


def init_pass(frames: BodyFrames, cfg: SmootherConfig, compiled_run: bool = True) -> InitPass:
    """Per-frame Newton solves from the constant-velocity prediction (the engine's initialisation).

    Frames that are not fixed by their own planes start between the fixes around them, bridged from
    both sides (:func:`graphmocap.engine.gaps.bridge_gap`: the forward and backward extrapolations with
    the rates at each fix, blended; after the last fix: held), never on an extrapolation that a few
    wrong planes could drag away.

    ``compiled_run`` (with ``compressed_factors``): runs of consecutive ordinary frames go through ONE
    compiled call (:func:`graphmocap.perframe.start_run.start_run`: the same per-frame compiled start, with
    the prediction and the twist in compiled code); off: one compiled start per frame from Python (the
    reference; equal to rounding, tested).
    """
    n = frames.n_frames
    times = frames.frame_times
    iterations = np.zeros(n, np.int64)
    inits: list[gtsam.Pose3 | None] = [None] * n
    ok = np.zeros(n, bool)
    jumps = np.zeros(n, bool)
    pose_prev, vel_prev, t_prev = None, np.zeros(6), None
    fs = frame_start_for(cfg)  # compressed factors: the compiled start + each frame's compressed factor
    compressed: list = [None] * n
    run = _start_run_for(frames, cfg, fs) if compiled_run and fs is not None else None
    k = n_compiled = 0
    while k < n:
        if run is not None and pose_prev is not None:
            # ordinary frames from here on: one compiled call until a frame needs the general path
            M = pose_prev.matrix()
            stop = run.run(k, M[:3, :3], M[:3, 3], vel_prev, t_prev, k > 0 and bool(ok[k - 1]))
            if stop > k:
                _take_run(run, k, stop, inits, ok, jumps, iterations, compressed)
                n_compiled += stop - k
                pose_prev, vel_prev, t_prev = inits[stop - 1], run.twist.copy(), times[stop - 1]
                k = stop
                if k == n:
                    break
        fp = frames[k]
        pred = predict(pose_prev, vel_prev, times[k] - t_prev) if pose_prev is not None else None
        # compiled start of an ordinary frame (None: the general path decides, as without compression;
        # with the compiled run, frame k is one it stopped at: the compiled start would bail too)
        fast = fast_start(X(k), fs, fp, pred, cfg) if pred is not None and run is None else None
        if fast is not None:
            init = FrameInit(True, fast.pose, fast.iterations, np.zeros(fp.n, bool))
            jump = bool(ok[k - 1]) and (
                fast.translation_from_prediction > cfg.jump_m or fast.rotation_from_prediction > cfg.jump_rad
            )
        else:
            init = newton_init(fp, pred, cfg)
            jump = k > 0 and bool(ok[k - 1]) and is_jump(pred, init, fp, cfg)  # drift after a gap is no jump
            if not jump:
                init = better_start(pred, init, fp)
        iterations[k] = init.iterations
        if init.ok and fs is not None:
            compressed[k] = fast.compressed if fast is not None else compress_from(X(k), fs, fp, init.pose, cfg)
        if init.ok:
            ok[k] = True
            jumps[k] = jump
            if k > 0 and ok[k - 1] and not jumps[k]:
                # finite-difference body twist, only between consecutive well-determined frames
                vel_prev = gtsam.Pose3.Logmap(pose_prev.between(init.pose)) / (times[k] - t_prev)
            elif jumps[k]:
                vel_prev = np.zeros(6)
            inits[k] = init.pose
            pose_prev, t_prev = init.pose, times[k]
        elif pose_prev is not None:
            pose_prev, t_prev = pred, times[k]
        k += 1
    good = np.flatnonzero(ok)
    for a, b in zip(good[:-1], good[1:], strict=True):
        if b - a > 1 and not jumps[b]:
            # from both sides: a fast-spinning body may turn a full turn or more in the gap, which the
            # geodesic between the two fixes would lose (see graphmocap.engine.gaps)
            rates_a = None if jumps[a] else fix_rates(inits, ok, times, a, -1)
            rates_b = None if b + 1 < n and jumps[b + 1] else fix_rates(inits, ok, times, b, +1)
            inits[a + 1 : b] = bridge_gap(times[a + 1 : b], inits[a], inits[b], rates_a, rates_b, times[a], times[b])
        elif b - a > 1:
            for k in range(a + 1, b):
                inits[k] = inits[a]
    if good.size:
        for k in range(good[-1] + 1, n):
            inits[k] = inits[good[-1]]
    return InitPass(inits, ok, iterations, jumps, compressed if fs is not None else None, n_compiled)


def _start_run_for(frames: BodyFrames, cfg: SmootherConfig, fs) -> RunState | None:
    """The compiled run's buffers over ``frames`` (None when the per-frame start is off)."""
    if not cfg.newton_init:
        return None
    planes, bounds = frames.all_planes(), frames.bounds
    times = np.asarray(frames.frame_times, float)
    # frames the compiled start takes (as fast_start: enough planes, none measured after the frame time;
    # timed planes composed onto the frame time: those too, engine/timed.py)
    timed = cfg.timed_compressed and bool(strobed_frames(frames).any())
    eligible = np.diff(bounds) >= cfg.min_planes
    if not timed:
        eligible &= ~strobed_frames(frames)
    return RunState(
        planes.normals, planes.offsets, planes.points, planes.sigmas, bounds, times, eligible, fs,
        cfg.jump_m, cfg.jump_rad, cfg.compress_min_planes, cfg.compress_min_inliers, MAX_INFORMATION_COND,
        planes.times if timed else None, STROBE_TOL_S,
    )  # fmt: skip


def _take_run(run: RunState, a: int, b: int, inits: list, ok, jumps, iterations, compressed: list) -> None:
    """Frames ``a:b`` of a compiled run into the pass's lists and arrays (a Pose3, and the compressed factor)."""
    ok[a:b] = True
    jumps[a:b] = run.jump[a:b]
    iterations[a:b] = run.iterations[a:b]
    Rs, ts, Hs, comp = run.R, run.t, run.H, run.compressed
    for j in range(a, b):
        pose = gtsam.Pose3(gtsam.Rot3(Rs[j]), ts[j])
        inits[j] = pose
        if comp[j]:
            # = factors.compressed.CompressedFrameFactor(X(j), pose, H), whose eigen-check the kernel's cond(H) did
            compressed[j] = Compressed(
                gtsam.PriorFactorPose3(X(j), pose, gtsam.noiseModel.Gaussian.Information(Hs[j])), pose, Hs[j]
            )
