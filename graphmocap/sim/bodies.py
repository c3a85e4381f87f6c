"""Shipped rigid-body geometries (marker positions in the body frame, metres)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphmocap.core.model import RigidBody

__all__ = ["tool_4", "plate_6", "offset_marker_ids", "ID_STRIDE"]

#: Body ``k`` of a scenario gets its marker IDs offset by ``ID_STRIDE·k`` (IDs unique across bodies).
ID_STRIDE = 100


def _centred(name: str, pts: list[list[float]]) -> RigidBody:
    p = np.asarray(pts, float)
    p = np.round(p - p.mean(axis=0), 6)  # body origin at the marker centroid, rounded to µm
    return RigidBody(name, np.arange(1, len(p) + 1), p)


def tool_4() -> RigidBody:
    """A four-marker tool ~10 cm across, non-coplanar, asymmetric (IDs 1-4)."""
    return _centred(
        "tool",
        [[0.000, 0.000, 0.000], [0.100, 0.000, 0.000], [0.030, 0.070, 0.000], [0.040, 0.020, 0.050]],
    )


def plate_6() -> RigidBody:
    """A six-marker plate ~20 cm across, slightly non-planar (±5 mm), asymmetric (IDs 1-6)."""
    return _centred(
        "plate",
        [
            [0.100, 0.000, 0.000],
            [0.040, 0.090, 0.004],
            [-0.060, 0.080, -0.003],
            [-0.100, -0.010, 0.005],
            [-0.030, -0.090, -0.004],
            [0.070, -0.070, 0.002],
        ],
    )


def offset_marker_ids(bodies: Sequence[RigidBody], stride: int = ID_STRIDE) -> tuple[RigidBody, ...]:
    """Make marker IDs unique across bodies: body ``k`` gets ``stride·k`` added to its IDs.

    Body 0 keeps its IDs. Raises ``ValueError`` if an ID is ``>= stride`` (offsets would collide).
    """
    out = []
    for k, b in enumerate(bodies):
        if len(bodies) > 1 and (np.any(b.marker_ids >= stride) or np.any(b.marker_ids < 0)):
            raise ValueError(f"body {b.name!r}: marker IDs must lie in [0, {stride}) to be offset per body")
        out.append(RigidBody(b.name, b.marker_ids + stride * k, b.points))
    return tuple(out)
