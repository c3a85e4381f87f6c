"""Visibility and corruption patterns: facing-away occlusion, occlusion spans, dropout bursts.

Camera field of view (pixel range), "behind the camera" and the range limit are the camera's own
:meth:`graphmocap.core.model.LinearCamera.reading_of`; this module adds what depends on the body
or on chance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphmocap.core.model import RigidBody

__all__ = ["marker_normals", "facing_visible", "occlusion_spans", "dropout_bursts"]


def marker_normals(body: RigidBody, normals: str | Sequence[Sequence[float]] = "radial") -> np.ndarray:
    """Body-frame unit emission normals ``(M, 3)`` of a body's markers.

    ``"radial"``: from the marker centroid out through the marker; ``"x"``, ``"y"``, ``"z"``,
    ``"-x"``, ...: the same body axis for every marker (a flat plate); or an explicit ``(M, 3)`` list.
    """
    if isinstance(normals, str):
        key = normals.strip().lower()
        if key == "radial":
            v = body.points - body.points.mean(axis=0)
            norm = np.linalg.norm(v, axis=1, keepdims=True)
            if np.any(norm < 1e-9):
                raise ValueError(f"body {body.name!r}: a marker sits at the centroid; radial normal undefined")
            return v / norm
        sign = -1.0 if key.startswith("-") else 1.0
        axis = {"x": 0, "y": 1, "z": 2}.get(key.lstrip("+-"))
        if axis is None:
            raise ValueError(f"unknown marker normals {normals!r} (radial, x, y, z, -x, -y, -z or a list)")
        out = np.zeros((body.n_markers, 3))
        out[:, axis] = sign
        return out
    v = np.asarray(normals, float).reshape(body.n_markers, 3)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def facing_visible(
    points: np.ndarray, normals_world: np.ndarray, camera_position: np.ndarray, max_angle_rad: float
) -> np.ndarray:
    """Markers facing the camera: angle between the emission normal and the direction to the camera ≤ max.

    Parameters
    ----------
    points : (N, 3) marker positions (world, m)
    normals_world : (N, 3) unit emission normals (world)
    camera_position : (3,) optical centre (m)
    max_angle_rad : emission half-angle (rad)

    Returns
    -------
    (N,) bool
    """
    to_cam = np.asarray(camera_position, float) - points
    cos = np.sum(normals_world * to_cam, axis=1) / np.linalg.norm(to_cam, axis=1)  # cos∠(n, c − p)
    return cos >= np.cos(max_angle_rad)


def occlusion_spans(
    rng: np.random.Generator,
    n_frames: int,
    n_markers: int,
    n_cameras: int,
    rate_hz: float,
    *,
    per_marker_per_s: float,
    length_s: Sequence[float],
    camera_fraction: float = 0.5,
) -> tuple[np.ndarray, list[list[int]]]:
    """Random occlusion spans: a marker hidden from a random share of the cameras for a while.

    The number of spans per marker is Poisson with mean ``per_marker_per_s · duration``; a span lasts
    ``U(length_s[0], length_s[1])`` seconds and hides the marker from ``camera_fraction`` of the
    cameras (at least one), picked at random.

    Returns
    -------
    hidden : (n_cameras, n_frames, n_markers) bool
    spans : list of ``[marker_column, first_frame, stop_frame, n_cameras_hidden]``
    """
    hidden = np.zeros((n_cameras, n_frames, n_markers), bool)
    spans: list[list[int]] = []
    duration = n_frames / rate_hz
    n_hide = max(1, int(round(camera_fraction * n_cameras)))
    for m in range(n_markers):
        for _ in range(int(rng.poisson(per_marker_per_s * duration))):
            length = max(1, int(round(rng.uniform(length_s[0], length_s[1]) * rate_hz)))
            start = int(rng.integers(0, max(1, n_frames - length + 1)))
            cams = rng.choice(n_cameras, size=n_hide, replace=False)
            hidden[cams, start : start + length, m] = True
            spans.append([m, start, min(n_frames, start + length), n_hide])
    return hidden, spans


def dropout_bursts(
    rng: np.random.Generator,
    n_frames: int,
    rate_hz: float,
    *,
    bursts: int,
    length_s: float | Sequence[float],
    max_planes: int | Sequence[int] = (0, 3, 5, 1, 4, 2),
    margin_s: float = 0.5,
) -> list[tuple[int, int, int]]:
    """Place ``bursts`` non-overlapping dropout bursts in a take.

    The frames after ``margin_s`` and before the last ``margin_s`` (at most a tenth of the take each) are split into ``bursts`` equal
    segments and one burst starts at a random place in each, so bursts never overlap. During burst
    ``i`` each body keeps at most ``max_planes[i mod len]`` planes per frame (so < 6: under-determined;
    0: nothing seen at all).

    Returns
    -------
    list of ``(first_frame, stop_frame, max_planes)``
    """
    if bursts <= 0:
        return []
    spans = np.atleast_1d(np.asarray(length_s, float))  # s: one length, or [lo, hi]
    lo, hi = float(spans[0]), float(spans[-1])
    caps = [int(k) for k in np.atleast_1d(np.asarray(max_planes, int))]
    margin = min(int(round(margin_s * rate_hz)), n_frames // 10)  # short takes: shrink the margins
    usable = n_frames - 2 * margin
    seg = usable // bursts
    out = []
    for i in range(bursts):
        length = max(1, int(round(rng.uniform(lo, hi) * rate_hz)))
        if seg < 1:
            raise ValueError(f"dropouts: {bursts} bursts do not fit in {n_frames} frames with {margin_s} s margins")
        length = min(length, seg)
        start = margin + i * seg + int(rng.integers(0, seg - length + 1))
        out.append((start, start + length, caps[i % len(caps)]))
    return out
