"""Result objects shared by every tracking method (pure, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["STATUSES", "BodyTrack", "TrackResult"]

#: Per-frame status values. ``solved``: the frame's own planes fix the pose. ``weak``: planes present and
#: solved, but the pose is poorly determined by them (the frame's position CRLB exceeds the solver setting
#: ``status.weak_std_m``, :mod:`graphmocap.core.weak`; e.g. a one-station Lighthouse LH2 frame). ``extrapolated``
#: (baseline): planes through predicted marker positions completed an under-determined frame.
#: ``predicted`` (smoothers): the motion prior carried the frame. ``failed``: no estimate.
STATUSES = ("solved", "weak", "extrapolated", "predicted", "failed")


@dataclass
class BodyTrack:
    """Per-frame track of one body. Every frame of the take has one entry.

    Attributes
    ----------
    body : str
    time : (F,) frame times (s)
    position : (F, 3) translation ``t`` (m), NaN where failed
    quat : (F, 4) ``[qx, qy, qz, qw]`` of ``R`` (body → world), NaN where failed
    status : (F,) array of str from :data:`STATUSES`
    planes_used : (F,) int
    planes_rejected : (F,) int
    residual_rms_m : (F,) float, RMS plane residual of the used planes (m), NaN if none
    iterations : (F,) int, solver iterations for the frame
    std : (F, 6) or None, standard deviations ``[rx, ry, rz (rad), tx, ty, tz (m)]`` in the body frame
        (GTSAM's right-perturbation tangent order ``ξ = [ω, v]``)
    covariance : (F, 6, 6) or None, same frame and order as ``std``
    flagged : list of (frame, camera, marker) of planes flagged as outliers
    extra : dict of further per-frame arrays (e.g. the fixed-lag zero-latency output)
    """

    body: str
    time: np.ndarray
    position: np.ndarray
    quat: np.ndarray
    status: np.ndarray
    planes_used: np.ndarray
    planes_rejected: np.ndarray
    residual_rms_m: np.ndarray
    iterations: np.ndarray
    std: np.ndarray | None = None
    covariance: np.ndarray | None = None
    flagged: list[tuple[int, int, int]] = field(default_factory=list)
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def empty(cls, body: str, times: np.ndarray) -> BodyTrack:
        """A track of ``len(times)`` frames, all ``failed``."""
        n = len(times)
        return cls(
            body=body,
            time=np.asarray(times, float).copy(),
            position=np.full((n, 3), np.nan),
            quat=np.full((n, 4), np.nan),
            status=np.full(n, "failed", dtype="<U12"),
            planes_used=np.zeros(n, np.int64),
            planes_rejected=np.zeros(n, np.int64),
            residual_rms_m=np.full(n, np.nan),
            iterations=np.zeros(n, np.int64),
        )

    @property
    def n_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """(F,) bool: frames that carry a pose estimate."""
        return self.status != "failed"


@dataclass
class TrackResult:
    """Output of one tracking run over a take.

    Attributes
    ----------
    method : str, e.g. ``baseline``, ``fixed-lag``, ``batch``
    tracks : dict body name → :class:`BodyTrack`
    seconds : float, wall-clock processing time of the run (s)
    info : dict, method-specific figures (latency percentiles, settings, ...)
    """

    method: str
    tracks: dict[str, BodyTrack]
    seconds: float = float("nan")
    info: dict = field(default_factory=dict)
