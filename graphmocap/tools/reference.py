"""Agreement of a track with a recording's own poses (``reference/<body>.tum``, e.g. libsurvive's POSE stream).

The reference is a peer's answer, not the truth, and no tracker ever reads it. It is matched by time:
each frame of the track with a pose, at its frame time ``t``, is compared with the reference interpolated
at ``t`` between the two reference samples around it (position linearly, rotation by slerp) when both
exist and are at most ``max_gap_s`` (default 0.1 s) apart; other frames are not compared.

Figures (JSON keys): ``reference_rms_mm`` and ``reference_p95_mm`` (translation difference),
``reference_rot_rms_deg`` (rotation angle of ``R_refᵀ R``), ``reference_frames`` (frames compared).
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.metrics import pose_errors
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.sim.motion import slerp
from graphmocap.tools.report import REFERENCE_KEYS, reference_lines

__all__ = [
    "REFERENCE_KEYS",
    "MAX_GAP_S",
    "interpolate_reference",
    "reference_agreement",
    "result_agreement",
    "reference_lines",
]

#: Largest gap (s) between the two reference samples a frame is interpolated between.
MAX_GAP_S = 0.1


def interpolate_reference(
    times: np.ndarray, poses: np.ndarray, t: np.ndarray, max_gap_s: float = MAX_GAP_S
) -> np.ndarray:
    """(N, 7) reference poses ``[tx, ty, tz, qx, qy, qz, qw]`` at times ``t`` (N,); NaN rows where not bracketed.

    Parameters
    ----------
    times : (P,) strictly increasing reference times (s)
    poses : (P, 7) reference poses
    t : (N,) query times (s)
    max_gap_s : the two samples around ``t`` must be at most this far apart
    """
    times = np.asarray(times, float).reshape(-1)
    poses = np.asarray(poses, float).reshape(-1, 7)
    t = np.asarray(t, float).reshape(-1)
    out = np.full((t.size, 7), np.nan)
    if times.size == 0:
        return out
    j = np.searchsorted(times, t, side="right")  # times[j-1] <= t < times[j]
    exact = (j >= 1) & (times[np.clip(j - 1, 0, None)] == t)
    ok = (j >= 1) & (j < times.size)
    jj = np.clip(j, 1, max(times.size - 1, 1))
    gap = times[jj] - times[jj - 1] if times.size > 1 else np.zeros_like(t)
    ok &= gap <= max_gap_s
    rows = np.flatnonzero(ok)
    if rows.size:
        a, b = jj[rows] - 1, jj[rows]
        w = (t[rows] - times[a]) / (times[b] - times[a])  # w = (t − t_a)/(t_b − t_a)
        out[rows, :3] = poses[a, :3] + w[:, None] * (poses[b, :3] - poses[a, :3])
        out[rows, 3:] = slerp(poses[a, 3:], poses[b, 3:], w)
    ex = np.flatnonzero(exact & ~ok)
    out[ex] = poses[j[ex] - 1]
    return out


def reference_agreement(
    track: BodyTrack, times: np.ndarray, poses: np.ndarray, max_gap_s: float = MAX_GAP_S
) -> dict[str, float | int]:
    """The :data:`REFERENCE_KEYS` figures of one body's track against its reference (module docstring)."""
    ref = interpolate_reference(times, poses, track.time, max_gap_s)
    est = np.concatenate([track.position, track.quat], axis=1)
    ok = np.all(np.isfinite(ref), axis=1) & np.all(np.isfinite(est), axis=1) & (track.status != "failed")
    if not ok.any():
        return {
            "reference_rms_mm": float("nan"),
            "reference_p95_mm": float("nan"),
            "reference_rot_rms_deg": float("nan"),
            "reference_frames": 0,
        }
    te, re = pose_errors(est[ok], ref[ok])
    return {
        "reference_rms_mm": float(np.sqrt(np.mean(te**2)) * 1e3),  # √(Σ|Δt|²/n)
        "reference_p95_mm": float(np.percentile(te, 95) * 1e3),
        "reference_rot_rms_deg": float(np.rad2deg(np.sqrt(np.mean(re**2)))),
        "reference_frames": int(ok.sum()),
    }


def result_agreement(result: TrackResult, reference: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, dict]:
    """``{body: figures}`` for the bodies of ``result`` that have a reference."""
    return {n: reference_agreement(tr, *reference[n]) for n, tr in result.tracks.items() if n in reference}
