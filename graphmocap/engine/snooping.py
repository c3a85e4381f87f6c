"""Batch's final stage: data snooping, then least squares on the accepted planes (pure: gtsam + numpy).

A photogrammetrist's adjustment ends in least squares on the observations that pass an outlier test
(Baarda's data snooping), not in an M-estimate: on data without outliers that *is* the least-squares
(``kernel: none``) solution, the efficient one under Gaussian noise, and a redescending kernel merely
down-weights the tails of good planes. The robust stage still decides which planes are outliers — from
poses already consistent with the good planes, so a wrong ID cannot pull the test's reference towards it:

1. the robust batch solve converges (:func:`graphmocap.engine.batch.track_batch`);
2. every plane's whitened residual ``u = r/σ`` at that solution (a strobed plane on the graph's WNOA
   interpolation) is tested, two-sided, against the
   Bonferroni threshold over the take's planes ``k = Φ⁻¹(1 − α/(2N))`` (:func:`snooping_threshold`), at the
   sigmas the solve used (declared × the variance of unit weight where ``plane_sigma_scale`` rescaled
   them); ``|u| > k`` fails;
3. the take is solved once more by least squares on the planes that pass, started from the robust solution
   and stopped by the same rule.

``u = r/σ`` rather than Baarda's ``w = r/(σ·sqrt(redundancy))``: the redundancy numbers need every plane's
leverage; with ≥ 12 planes per well-determined frame they are ≥ 0.5 and mostly ≈ 1 − 6/n, so ``|u| ≤ |w|``
and the test is slightly conservative (it keeps a plane ``w`` would just reject).
"""

from __future__ import annotations

from statistics import NormalDist

import gtsam
import numpy as np

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.frames import BodyFrames
from graphmocap.engine.graph import X
from graphmocap.engine.output import whitened_residuals

__all__ = ["SNOOPING_ALPHA", "snooping_threshold", "failed_planes", "started_from", "add_rejected"]

#: Family-wise probability that the test rejects one or more good planes of a take (Gaussian noise at the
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
