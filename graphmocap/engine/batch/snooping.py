"""Batch's final stage: data snooping, then least squares on the accepted planes (pure: gtsam + numpy).

A photogrammetrist's adjustment ends in least squares on the observations that pass an outlier test
(Baarda's data snooping), not in an M-estimate: on data without outliers that *is* the least-squares
(``kernel: none``) solution, the efficient one under Gaussian noise, and a redescending kernel merely
down-weights the tails of good planes. The robust stage still decides which planes are outliers — from
poses already consistent with the good planes, so a wrong ID cannot pull the test's reference towards it:

0. least squares on every plane (the ``kernel: none`` pipeline); when no plane fails the test of step 2 at
   that solution it is the output (:func:`solve_snooped`) — otherwise it has been pulled by the outliers:
1. the robust batch solve converges (:func:`graphmocap.engine.batch.problem.solve_body` with the configured kernel);
2. every plane's whitened residual ``u = r/σ`` at that solution (a strobed plane on the graph's WNOA
   interpolation) is tested, two-sided, against the
   Bonferroni threshold over the body's N planes in the take ``k = Φ⁻¹(1 − α/(2N))`` (:func:`snooping_threshold`), at the
   sigmas the solve used (declared × the variance of unit weight where ``plane_sigma_scale`` rescaled
   them); ``|u| > k`` fails;
3. the take is solved once more by least squares on the planes that pass, started from the robust solution
   and stopped by the same rule, and re-tested until the accepted set is stable (:func:`final_least_squares`).

``u = r/σ`` rather than Baarda's ``w = r/(σ·sqrt(redundancy))``: the redundancy numbers need every plane's
leverage; with ≥ 12 planes per well-determined frame they are ≥ 0.5 and mostly ≈ 1 − 6/n, so ``|u| ≤ |w|``
and the test is slightly conservative (it keeps a plane ``w`` would just reject).
"""

from __future__ import annotations

from dataclasses import replace
from statistics import NormalDist

import gtsam
import numpy as np

from graphmocap.engine.batch.output import whitened_residuals
from graphmocap.engine.batch.problem import BodySolve, solve_body, started_from
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames

__all__ = [
    "SNOOPING_ALPHA",
    "SNOOPING_ROUNDS",
    "snooping_threshold",
    "failed_planes",
    "started_from",  # (graphmocap.engine.batch.problem's)
    "add_rejected",
    "final_least_squares",
    "solve_snooped",
]

#: Family-wise probability that the test rejects one or more good planes of a body in a take (Gaussian noise at the
#: sigmas the solve used): 1 % — at 10⁶ planes the threshold is 5.6 σ, at 10⁴ 4.9 σ.
SNOOPING_ALPHA = 0.01


def snooping_threshold(n_tests: int, alpha: float = SNOOPING_ALPHA) -> float:
    """``k = Φ⁻¹(1 − α/(2N))``: the two-sided Bonferroni threshold (σ) over ``n_tests`` planes."""
    # (from the lower tail: 1 − α/(2N) rounds to 1 in double precision long before Φ⁻¹ loses accuracy there)
    return -NormalDist().inv_cdf(alpha / (2.0 * max(int(n_tests), 1)))


def failed_planes(
    frames: BodyFrames, values: gtsam.Values, first: int, last: int, threshold: float, cfg: SmootherConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(P,) bool: the planes (rows of ``frames.all_planes()``) whose ``|u| = |r|/σ`` at ``values`` (strobed planes
    where the graph of ``cfg`` puts them) exceeds ``threshold``, and (P,) float ``u`` (NaN outside ``first..last``:
    not tested, not failed)."""
    u = whitened_residuals(frames, values, first, last, cfg)
    return np.abs(u) > threshold, u  # (NaN compares False)


def add_rejected(track, frames: BodyFrames, rejected: np.ndarray, first: int, last: int) -> None:
    """Count the planes ``rejected`` (P,) by the test in ``track``'s ``planes_rejected`` and ``flagged`` (frame
    order), after the final stage's output recorded the planes it used; a ``solved`` frame whose rejected
    planes outnumber the used ones becomes ``predicted`` (as the robust output's flags do)."""
    bounds = frames.bounds
    c = np.concatenate(([0], np.cumsum(rejected, dtype=np.int64)))
    per_frame = c[bounds[1:]] - c[bounds[:-1]]  # rejected planes of each frame
    span = slice(first, last + 1)
    track.planes_rejected[span] += per_frame[span]
    st = track.status[span]
    st[(st == "solved") & (track.planes_rejected[span] > track.planes_used[span])] = "predicted"
    sel = np.flatnonzero(rejected)
    if sel.size:
        planes = frames.all_planes()
        frame_of = np.searchsorted(bounds, sel, side="right") - 1
        track.flagged.extend(
            zip(frame_of.tolist(), planes.cameras[sel].tolist(), planes.markers[sel].tolist(), strict=True)
        )
        track.flagged.sort()


def final_least_squares(
    raw: BodyFrames, cfg: SmootherConfig, robust: BodySolve, threshold: float, whole_take_passes: bool, secs: dict
) -> tuple[BodySolve | None, np.ndarray, int]:
    """The final stage (:mod:`graphmocap.engine.batch.snooping`): the planes of ``robust``'s solution over ``threshold``
    fail; least squares on the others from ``robust.values``: the ``kernel: none`` pipeline of ``cfg`` (its PSD
    and sigma scale estimated the same way) on the accepted planes, so that where no plane fails it is the
    ``kernel: none`` solution.

    Every plane is then tested again at the least-squares solution and the stage repeated (from its last
    solution) while the set that passes changes, up to :data:`SNOOPING_ROUNDS` solves: a good plane that a
    poor robust solution put over the threshold (Tukey's on ``real_optotrak``) passes at the least-squares one
    and is restored. On exit the output is least squares on exactly the planes that pass at it (unless the
    round cap stopped it).

    Returns
    -------
    solve : BodySolve of the last least-squares solve, or None when it has no solution (then ``robust`` stands)
    rejected : (P,) bool, the planes it left out (rows of ``raw.all_planes()``)
    rounds : int, least-squares solves run
    """
    plain = replace(cfg, kernel="none")
    prev, ls, rounds = robust, None, 0  # (``used``: the planes the last least-squares solve left out)
    rejected, _ = failed_planes(prev.frames, prev.values, prev.problem.first, prev.problem.last, threshold, prev.cfg)
    while rounds < SNOOPING_ROUNDS:
        solve = solve_body(raw.with_planes(~rejected), plain, whole_take_passes, prev.values, secs)
        rounds += 1
        if solve is None or not np.isfinite(solve.error):
            break
        if ls is not None:
            solve.iterations += ls.iterations
            solve.converged = solve.converged and ls.converged
        ls, prev, used = solve, solve, rejected
        # every plane (the rejected too) at the least-squares solution, at its sigmas
        every = raw if solve.sigma_scale == 1.0 else raw.with_sigma_scale(solve.sigma_scale)
        again, _ = failed_planes(every, solve.values, solve.problem.first, solve.problem.last, threshold, solve.cfg)
        if np.array_equal(again, rejected):
            break
        rejected = again
    return ls, (used if ls is not None else rejected), rounds


#: Least-squares solves of the final stage at most (the first, and re-solves while the accepted set changes).
SNOOPING_ROUNDS = 3


def solve_snooped(
    raw: BodyFrames, cfg: SmootherConfig, threshold: float, whole_take_passes: bool, secs: dict
) -> tuple[BodySolve | None, np.ndarray | None, dict]:
    """One body's solve with data snooping (:mod:`graphmocap.engine.batch.snooping`).

    Baarda's order: least squares on every plane first (the ``kernel: none`` pipeline); when no plane fails the
    test at that solution, it is the output (a clean take costs one solve). Otherwise least squares has been
    pulled by the outliers (it would reject good planes too), so the robust stage decides instead: the
    ``cfg.kernel`` solve from the initialisation, then :func:`final_least_squares` on the planes that pass.

    Returns
    -------
    solve : the output stage (None: no frame fixes the pose); rejected : (P,) bool planes left out, or None
    when the output is the robust stage's; stages : per-body ``result.json`` entries (``final_stage``,
    ``planes_rejected_by_test``, ``least_squares_rounds``, ``robust_stage``)
    """
    plain = replace(cfg, kernel="none")
    ls = solve_body(raw, plain, whole_take_passes, secs=secs)
    if ls is not None and np.isfinite(ls.error):
        failed, _ = failed_planes(ls.frames, ls.values, ls.problem.first, ls.problem.last, threshold, ls.cfg)
        if not failed.any():
            return (
                ls,
                failed,
                {"final_stage": "least_squares_on_inliers", "planes_rejected_by_test": 0, "least_squares_rounds": 1},
            )
    robust = solve_body(raw, cfg, whole_take_passes, secs=secs)
    if robust is None or not np.isfinite(robust.error):
        return robust, None, {"final_stage": "robust"}
    stages = {
        "robust_stage": {
            "iterations": robust.iterations,
            "converged": bool(robust.converged),
            "final_error": robust.error,
        }
    }
    final, rejected, rounds = final_least_squares(raw, cfg, robust, threshold, whole_take_passes, secs)
    if final is None:
        return robust, None, {**stages, "final_stage": "robust"}
    final.iterations += robust.iterations + (ls.iterations if ls is not None else 0)
    final.converged = final.converged and robust.converged
    stages.update(
        final_stage="least_squares_on_inliers",
        planes_rejected_by_test=int(np.count_nonzero(rejected)),
        least_squares_rounds=rounds,
    )
    return final, rejected, stages
