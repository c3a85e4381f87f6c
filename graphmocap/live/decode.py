"""One source sample → the planes of every body, in one vectorised pass (the per-frame input side of ``live``).

:class:`FrameDecoder` turns a sample into a :class:`FrameSet`: the frame's planes, grouped by body, with
everything :class:`~graphmocap.engine.frames.FramePlanes` needs (body-frame marker points, sigmas with
the configured default, measurement times). The geometry (per camera, per marker) is gathered once at
start, so a frame costs a fixed handful of numpy calls however many bodies and cameras there are —
and no per-frame :class:`~graphmocap.core.model.Take`. The planes equal those of the offline path
(:func:`~graphmocap.core.readings.planes_from_readings` and :class:`~graphmocap.engine.frames.BodyFrames`
on a take), in the same order per body.

A :class:`FrameSet` (or the slice of it for a few bodies) packs into one flat ``float64`` buffer
(:func:`pack`/:func:`unpack`) to go to a shard worker (:mod:`graphmocap.live.shards`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmocap.core.model import Rig, RigidBody
from graphmocap.core.readings import RigPlanes
from graphmocap.engine.frames import FramePlanes
from graphmocap.live.layout import DecodedFrame, SourceLayout

__all__ = ["FrameSet", "FrameDecoder", "pack", "unpack"]

_NORMAL_MIN = 1e-9  # |n| below this is no plane (as the take reader)
_NORMAL_RENORM_TOL = 1e-12  # | |n| - 1 | above this: rescale (n, d), as the take reader
_SIGMA_MIN, _SIGMA_MAX = 1e-9, 1e3  # BodyFrames' clip: weights 1/σ² outside would underflow or overflow
_HEADER = 3  # packed: row, time, number of bodies; then the bodies' plane counts, then the columns


@dataclass
class FrameSet:
    """The planes of one frame, grouped by body.

    Attributes
    ----------
    time : float, the frame's tracker time (s)
    bounds : (B + 1,) int, body ``b``'s planes are rows ``bounds[b]:bounds[b + 1]``
    normals : (N, 3) unit world normals; offsets : (N,) ``d`` (m), the plane ``n·p = d``
    points : (N, 3) body-frame coordinates of the reported marker (m)
    sigmas : (N,) plane-distance sigma (m), finite, clipped as :class:`BodyFrames` does
    times : (N,) measurement times (s)
    cameras, markers : (N,) int IDs
    """

    time: float
    bounds: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    points: np.ndarray
    sigmas: np.ndarray
    times: np.ndarray
    cameras: np.ndarray
    markers: np.ndarray

    @classmethod
    def empty(cls, time: float, n_bodies: int) -> FrameSet:
        """A frame without planes (nothing arrived for it)."""
        z = np.zeros(0)
        return cls(time, np.zeros(n_bodies + 1, np.int64), np.zeros((0, 3)), z, np.zeros((0, 3)), z, z, z, z)

    @property
    def n_bodies(self) -> int:
        return int(self.bounds.shape[0]) - 1

    def body(self, b: int, row: int) -> FramePlanes:
        """Body ``b``'s planes as frame ``row``."""
        a, e = int(self.bounds[b]), int(self.bounds[b + 1])
        return FramePlanes(
            int(row),
            float(self.time),
            self.normals[a:e],
            self.offsets[a:e],
            self.points[a:e],
            self.sigmas[a:e],
            self.cameras[a:e],
            self.markers[a:e],
            self.times[a:e],
        )


def pack(fs: FrameSet, row: int, b0: int, b1: int) -> bytes:
    """Bodies ``b0 .. b1 − 1`` of ``fs`` as frame ``row``, one flat float64 buffer (see :func:`unpack`)."""
    a, e = int(fs.bounds[b0]), int(fs.bounds[b1])
    counts = np.diff(fs.bounds[b0 : b1 + 1])
    # every column block contiguous: the worker's arrays are views of one copy
    parts = [
        np.array([row, fs.time, b1 - b0], float),
        counts.astype(float),
        fs.normals[a:e].ravel(),
        fs.offsets[a:e],
        fs.points[a:e].ravel(),
        fs.sigmas[a:e],
        fs.times[a:e],
        fs.cameras[a:e].astype(float),
        fs.markers[a:e].astype(float),
    ]
    return np.concatenate(parts).tobytes()


def unpack(buf: bytes) -> tuple[int, FrameSet]:
    """(row, frame set) of a :func:`pack` buffer."""
    x = np.frombuffer(buf, float).copy()
    row, time, nb = int(x[0]), float(x[1]), int(x[2])
    counts = x[_HEADER : _HEADER + nb].astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    n = int(bounds[-1])
    at = _HEADER + nb
    cols = []
    for width in (3, 1, 3, 1, 1, 1, 1):
        cols.append(x[at : at + width * n])
        at += width * n
    normals, offsets, points, sigmas, times, cameras, markers = cols
    return row, FrameSet(
        time,
        bounds,
        normals.reshape(n, 3),
        offsets,
        points.reshape(n, 3),
        sigmas,
        times,
        cameras.astype(np.int64),
        markers.astype(np.int64),
    )


class FrameDecoder:
    """Samples of a source with ``layout`` → :class:`FrameSet` of ``bodies``.

    Parameters
    ----------
    layout : the source's channel layout
    bodies : the tracked bodies (marker IDs unique across them, as ``bodies.yaml`` guarantees)
    default_sigma_m : (B,) per body, the plane sigma where the source gives none (``SmootherConfig``)
    rig, nominal_range_m : the cameras (readings form only) and their nominal ranges
    """

    def __init__(
        self,
        layout: SourceLayout,
        bodies: tuple[RigidBody, ...],
        default_sigma_m: np.ndarray,
        rig: Rig | None = None,
        nominal_range_m: dict[int, float] | None = None,
    ) -> None:
        self.layout = layout
        self.n_bodies = len(bodies)
        self.known_cameras = np.unique(layout.cameras) if rig is None else rig.ids
        self.geometry = RigPlanes(rig, nominal_range_m) if layout.form == "readings" and rig is not None else None
        ids = np.concatenate([b.marker_ids for b in bodies]) if bodies else np.zeros(0, np.int64)
        if np.unique(ids).size != ids.size:
            raise ValueError("bodies: a marker ID belongs to two bodies")
        owner = np.repeat(np.arange(len(bodies)), [b.n_markers for b in bodies])
        order = np.argsort(ids, kind="stable")
        self._ids = ids[order]  # sorted marker IDs of all bodies
        self._owner = owner[order]  # their body
        self._points = (np.concatenate([b.points for b in bodies]) if bodies else np.zeros((0, 3)))[order]
        self._default_sigma = np.asarray(default_sigma_m, float).reshape(len(bodies))

    def decode(self, sample: np.ndarray) -> DecodedFrame:
        """The readings of one sample (:meth:`SourceLayout.decode`)."""
        return self.layout.decode(sample, self.known_cameras)

    def planes(self, d: DecodedFrame, time: float) -> tuple[FrameSet, int]:
        """The planes of decoded frame ``d`` at tracker time ``time``, and how many readings gave no plane.

        Readings of cameras not in the rig are left out (not counted); a reading whose plane is not
        finite is left out and counted (``non-finite reading``).
        """
        if self.layout.form == "readings":
            cam_index = self.geometry.index(d.camera)
            keep = np.flatnonzero(cam_index >= 0)
            camera, marker, dt = d.camera[keep], d.marker[keep], d.dt[keep]
            with np.errstate(all="ignore"):
                normal, offset, sigma = self.geometry.planes(cam_index[keep], d.values[keep, 0])
        else:
            camera, marker, dt = d.camera, d.marker, d.dt
            normal, offset, sigma = d.values[:, :3].copy(), d.values[:, 3].copy(), d.values[:, 4].copy()
            norm = np.linalg.norm(normal, axis=1)
            fix = np.abs(norm - 1.0) > _NORMAL_RENORM_TOL  # (n, d) ← (n, d)/|n|, the take reader's rule
            with np.errstate(all="ignore"):
                normal[fix] /= norm[fix, None]
                offset[fix] /= norm[fix]
            offset[norm < _NORMAL_MIN] = np.nan
        ok = np.isfinite(normal).all(axis=1) & np.isfinite(offset)
        bad = int(ok.size - np.count_nonzero(ok))
        # the body of each reading (marker IDs not on a tracked body: no plane of anyone)
        if self._ids.size:
            pos = np.clip(np.searchsorted(self._ids, marker), 0, self._ids.size - 1)
            ok &= self._ids[pos] == marker
        else:
            pos = np.zeros(marker.shape, np.int64)
        sel = np.flatnonzero(ok)
        owner = self._owner[pos[sel]]
        sel = sel[np.argsort(owner, kind="stable")]  # grouped by body, each body's in decode order
        owner = self._owner[pos[sel]]
        bounds = np.searchsorted(owner, np.arange(self.n_bodies + 1), side="left")
        sig = sigma[sel]
        # a missing or non-positive sigma falls back to the body's default (as BodyFrames)
        sig = np.clip(np.where(np.isfinite(sig) & (sig > 0), sig, self._default_sigma[owner]), _SIGMA_MIN, _SIGMA_MAX)
        fs = FrameSet(
            float(time),
            bounds,
            normal[sel],
            offset[sel],
            self._points[pos[sel]],
            sig,
            time + dt[sel],
            camera[sel],
            marker[sel],
        )
        return fs, bad
