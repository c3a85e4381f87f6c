"""Single-marker tracking without a rigid body (pure): per-frame intersection, fixed-lag and batch smoothers."""

from graphmocap.points.config import PointsConfig
from graphmocap.points.result import POINT_STATUSES, PointsResult, PointTrack
from graphmocap.points.track import POINT_METHODS, track_points

__all__ = ["PointsConfig", "PointTrack", "PointsResult", "POINT_STATUSES", "POINT_METHODS", "track_points"]
