"""Numbers behind the plots (pure numpy, no matplotlib): plane counts, wrong-ID frames, residuals per camera."""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.model import RigidBody, Take
from graphmocap.core.result import BodyTrack, TrackResult

__all__ = [
    "MIN_PLANES",
    "planes_per_frame",
    "runs",
    "wrong_id_rows",
    "wrong_id_frames",
    "wrong_planes_per_frame",
    "camera_residuals",
    "best_result",
]

#: Planes needed to fix a pose (six in general position): frames with fewer are under-determined.
MIN_PLANES = 6

#: Order of preference for "the best available poses" (residual panel).
_PREFERENCE = ("batch", "fixed-lag", "baseline", "fixed-lag-realtime")


def planes_per_frame(take: Take, body: RigidBody) -> np.ndarray:
    """(F,) int: planes per frame whose *reported* marker ID is on ``body`` (what a tracker is given)."""
    obs = take.observations
    frames = obs.frame[np.isin(obs.marker, body.marker_ids)]
    return np.bincount(frames, minlength=take.n_frames)[: take.n_frames]


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of true values in a (F,) bool array as ``[(start, stop), ...]`` (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))  # +1 at a run's start, −1 after its end
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def wrong_id_rows(take: Take, body: RigidBody | None = None) -> np.ndarray:
    """Observation rows with an injected wrong ID (``take.meta['wrong_id_rows']``), sorted.

    With ``body``: only the rows whose reported or true marker is on the body (a wrong ID either adds a
    false plane to the body or takes one of its planes away).
    """
    rows = np.asarray(take.meta.get("wrong_id_rows") or [], np.int64)
    if rows.size and body is not None:
        on_body = np.isin(take.observations.marker[rows], body.marker_ids)
        true_ids = take.meta.get("wrong_id_true_marker")  # aligned with wrong_id_rows
        if true_ids is not None and len(true_ids) == rows.size:
            on_body |= np.isin(np.asarray(true_ids, np.int64), body.marker_ids)
        rows = rows[on_body]
    return np.sort(rows)


def wrong_id_frames(take: Take, body: RigidBody | None = None) -> np.ndarray:
    """Sorted unique frames holding a row from :func:`wrong_id_rows` (injected wrong IDs)."""
    return np.unique(take.observations.frame[wrong_id_rows(take, body)])


def wrong_planes_per_frame(take: Take, body: RigidBody | None = None) -> np.ndarray:
    """(F,) int: rows from :func:`wrong_id_rows` per frame."""
    frames = take.observations.frame[wrong_id_rows(take, body)]
    return np.bincount(frames, minlength=take.n_frames)[: take.n_frames]


def camera_residuals(take: Take, body: RigidBody, track: BodyTrack) -> dict[int, np.ndarray]:
    """Plane residuals of ``body``'s planes at the poses of ``track``, grouped by camera ID.

    ``r = n·(R X + t) − d`` (m) for every row whose reported marker is on the body, in frames where the
    track has a pose. Rows with wrong IDs are included (they are what the trackers had to cope with).

    Returns
    -------
    dict camera ID → (K,) residuals (m); cameras without a row are absent.
    """
    obs = take.observations
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
    f = obs.frame[rows]
    ok = track.valid[f] & np.all(np.isfinite(track.position[f]), axis=1) & np.all(np.isfinite(track.quat[f]), axis=1)
    rows, f = rows[ok], f[ok]
    if rows.size == 0:
        return {}
    good = np.flatnonzero(track.valid & np.all(np.isfinite(track.quat), axis=1))
    R = np.full((track.n_frames, 3, 3), np.nan)
    R[good] = quat_to_rotmat(track.quat[good])
    X = body.points[body.index_of(obs.marker[rows])]
    p = np.einsum("kab,kb->ka", R[f], X) + track.position[f]  # p = R X + t
    r = np.einsum("ka,ka->k", obs.normal[rows], p) - obs.offset[rows]  # r = n·p − d
    cams = obs.camera[rows]
    order = np.argsort(cams, kind="stable")
    ids, starts = np.unique(cams[order], return_index=True)
    return {int(c): v for c, v in zip(ids, np.split(r[order], starts[1:]), strict=True)}


def best_result(results: dict[str, TrackResult]) -> str | None:
    """Name of the result whose poses the residual panel uses: batch, else fixed-lag, baseline, any."""
    for m in _PREFERENCE:
        if m in results:
            return m
    return next(iter(results), None)
