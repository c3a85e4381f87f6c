"""Batch starting poses of strobed frames, consistent with the strobe timing (pure: gtsam + numpy).

The initialisation (:func:`graphmocap.engine.init.init_pass`) solves every frame as if all its planes were
measured at the frame time. With sequential strobing a marker measured ``δ`` later sits ``v·δ`` further on
(10 mm at 1 m/s and 10 ms), so that start is a compromise between the markers' poses, millimetres from the
frame's pose. A kernel of bounded loss judges the planes against the start: Tukey's weight of a plane 3σ
off is exactly 0, and on ``real_optotrak`` it discarded the late markers and diverged (71 mm RMSE). Here
each strobed frame is solved again with its late markers moved to the frame time along the twist of its
neighbours' starts (:func:`graphmocap.engine.graph.strobe_compensated`, as the fixed-lag start does with
the filter's twist), twice, so the twist comes from corrected poses the second time.
"""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np

from graphmocap.engine.frames import BodyFrames, strobed_frames
from graphmocap.engine.graph import pose3, strobe_compensated
from graphmocap.engine.init import InitPass
from graphmocap.perframe.solver import solve_frame

__all__ = ["strobe_corrected", "strobed_frames", "STROBE_START_PASSES"]  # (strobed_frames: engine.frames')

#: Re-solves of every strobed frame (the second uses the twist of corrected neighbours).
STROBE_START_PASSES = 2


def _twist(inits: list, ok: np.ndarray, jumps: np.ndarray, times: np.ndarray, k: int) -> np.ndarray | None:
    """(6,) body twist ``[ω, v]`` at frame ``k`` from the starts of its fixed neighbours (mean of the two
    one-sided finite differences, or the one there is); None without a fixed neighbour."""
    rates = []
    n = len(inits)
    if k > 0 and ok[k - 1] and not jumps[k]:
        rates.append(gtsam.Pose3.Logmap(inits[k - 1].between(inits[k])) / (times[k] - times[k - 1]))
    if k + 1 < n and ok[k + 1] and not jumps[k + 1]:
        rates.append(gtsam.Pose3.Logmap(inits[k].between(inits[k + 1])) / (times[k + 1] - times[k]))
    return np.mean(rates, axis=0) if rates else None


def strobed_frame_start(fp, pose: gtsam.Pose3, twist: np.ndarray, reject_k: float) -> gtsam.Pose3 | None:
    """Per-frame Newton solve of a strobed frame with its late markers moved to the frame time, started at
    ``pose``; planes deviating more than ``max(reject_k × mean, 6)`` σ at the start are left out (the
    document's deviation filter, as the initialisation's). None when that solve is not well determined."""
    fc = strobe_compensated(fp, twist)
    M = pose.matrix()
    dev = np.abs(np.einsum("ij,ij->i", fc.normals, fc.points @ M[:3, :3].T + M[:3, 3]) - fc.offsets) / fc.sigmas
    keep = dev <= max(reject_k * dev.mean(), 6.0)
    if keep.sum() < 6:
        return None
    sol = solve_frame(
        fc.normals[keep], fc.offsets[keep], fc.points[keep], M[:3, :3], M[:3, 3], weights=1.0 / fc.sigmas[keep] ** 2
    )
    return pose3(sol.R, sol.t) if sol.ok and sol.converged else None


def strobe_corrected(frames: BodyFrames, init: InitPass, reject_k: float = 3.0) -> InitPass:
    """``init`` with the starts of its strobed fixed frames re-solved with the strobe timing (module doc);
    the same object when no frame is strobed."""
    strobed = [int(k) for k in np.flatnonzero(init.ok & strobed_frames(frames))]  # (= is_strobed of each)
    if not strobed:
        return init
    inits = list(init.inits)
    times = frames.frame_times
    for _ in range(STROBE_START_PASSES):
        new = list(inits)
        for k in strobed:
            twist = _twist(inits, init.ok, init.jumps, times, k)
            if twist is not None:
                pose = strobed_frame_start(frames[k], inits[k], twist, reject_k)
                new[k] = pose if pose is not None else inits[k]
        inits = new
    return replace(init, inits=inits)
