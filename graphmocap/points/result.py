"""Per-marker tracks (pure, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["POINT_STATUSES", "PointTrack", "PointsResult"]

#: ``solved``: at least ``min_planes`` accepted planes that fix the point (``cond(Σ n nᵀ)`` bounded);
#: ``predicted`` (smoothers): fewer or ill-conditioned planes, the motion prior carries the frame;
#: ``failed``: no estimate (the baseline without a fix; a smoother farther than ``max_predicted_s`` from a fix).
POINT_STATUSES = ("solved", "predicted", "failed")


@dataclass
class PointTrack:
    """Per-frame track of one marker; every frame of the take has one entry.

    Attributes
    ----------
    marker : int, the marker ID
    time : (F,) frame times (s)
    position : (F, 3) world position (m), NaN where failed
    status : (F,) str from :data:`POINT_STATUSES`
    planes_used : (F,) int, planes with the marker's ID kept in the frame
    planes_rejected : (F,) int, planes dropped (deviation filter, or robust weight below ``flag_weight``)
    std : (F, 3) standard deviations of ``x, y, z`` (m), world frame; NaN where failed
    reason : (F,) str, why a frame is not ``solved`` (empty where solved)
    extra : dict of further per-frame arrays (fixed-lag: ``realtime_position`` (F, 3), ``realtime_std``
        (F, 3), ``realtime_status`` (F,))
    """

    marker: int
    time: np.ndarray
    position: np.ndarray
    status: np.ndarray
    planes_used: np.ndarray
    planes_rejected: np.ndarray
    std: np.ndarray
    reason: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def empty(cls, marker: int, times: np.ndarray) -> PointTrack:
        """A track of ``len(times)`` frames, all ``failed``."""
        n = len(times)
        return cls(
            marker=int(marker),
            time=np.asarray(times, float).copy(),
            position=np.full((n, 3), np.nan),
            status=np.full(n, "failed", dtype="<U9"),
            planes_used=np.zeros(n, np.int64),
            planes_rejected=np.zeros(n, np.int64),
            std=np.full((n, 3), np.nan),
            reason=np.full(n, "no planes", dtype="<U64"),
        )

    @property
    def n_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """(F,) bool: frames with an estimate."""
        return self.status != "failed"


@dataclass
class PointsResult:
    """Output of one marker-tracking run.

    Attributes
    ----------
    method : ``baseline``, ``fixed-lag`` or ``batch``
    tracks : dict marker ID → :class:`PointTrack`
    seconds : wall-clock processing time (s)
    info : dict of method figures (settings, ``q`` per marker, iterations, ...)
    """

    method: str
    tracks: dict[int, PointTrack]
    seconds: float = float("nan")
    info: dict = field(default_factory=dict)

    @property
    def markers(self) -> list[int]:
        return sorted(self.tracks)
