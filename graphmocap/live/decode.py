"""One source sample → the planes of every body, in one vectorised pass (the per-frame input side of ``live``).

:class:`FrameDecoder` turns a sample into a :class:`FrameSet`: the frame's planes, grouped by body, with
everything :class:`~graphmocap.engine.frames.FramePlanes` needs (body-frame marker points, sigmas with
the configured default, measurement times). The geometry (per camera, per marker) is gathered once at
start, so a frame costs a fixed handful of numpy calls however many bodies and cameras there are —
and no per-frame :class:`~graphmocap.core.model.Take`. The planes are those of the offline path
(:func:`~graphmocap.core.readings.planes_from_readings` and :class:`~graphmocap.engine.frames.BodyFrames`
on a take), in the same order per body: the same points, sigmas, times and IDs; normals and offsets of the
readings form to rounding (a few ulps, computed in another order than BLAS computes them).

A :class:`FrameSet` (or the slice of it for a few bodies) packs into one flat ``float64`` buffer
(:func:`pack`/:func:`unpack`) to go to a shard worker (:mod:`graphmocap.live.shards`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from graphmocap.core.model import Rig, RigidBody
from graphmocap.core.readings import RigPlanes
from graphmocap.engine.frames import SCALED_SIGMA_MIN_M, SIGMA_MAX_M, SIGMA_MIN_M, FramePlanes
from graphmocap.live.layout import DecodedFrame, SourceLayout

__all__ = ["FrameSet", "FrameDecoder", "pack", "unpack"]

_NORMAL_MIN = 1e-9  # |n| below this is no plane (as the take reader)
_NORMAL_RENORM_TOL = 1e-12  # | |n| - 1 | above this: rescale (n, d), as the take reader
# BodyFrames' clip (and with_sigma_scale's floor), as compile-time constants of the compiled pass
_SIGMA_MIN, _SIGMA_MAX, _SCALED_SIGMA_MIN = SIGMA_MIN_M, SIGMA_MAX_M, SCALED_SIGMA_MIN_M
_HEADER = 3  # packed: row, time, number of bodies; then the bodies' plane counts, then the columns


@njit(cache=True)
def _readings_frame(
    camera, marker, u, dt, time, cam_sorted, cam_order, rotation, position, u0, f, cam_sigma,
    ids, owner, points, default_sigma, sigma_scale, n_bodies,
):  # fmt: skip
    """The readings form of :meth:`FrameDecoder.planes` in one compiled pass (the same formulas and order of
    planes; the floating-point results equal the numpy path's to rounding, a few ulps, not bit for bit).

    Per reading of a rig camera: ``n_c = (1, 0, −(u−u0)/f)/‖·‖``, ``n = R n_c``, ``d = n·c``, ``σ`` of the
    camera; kept when finite and its marker is on a tracked body; then grouped by body (stable: decode
    order within a body). Returns the plane count per body, the columns and the number of non-finite planes.
    """
    N = camera.shape[0]
    cidx = np.full(N, -1, np.int64)
    body = np.full(N, -1, np.int64)
    bpos = np.zeros(N, np.int64)
    nrm = np.empty((N, 3))
    off = np.empty(N)
    counts = np.zeros(n_bodies, np.int64)
    bad = 0
    C, K = cam_sorted.shape[0], ids.shape[0]
    for i in range(N):
        j = np.searchsorted(cam_sorted, camera[i]) if C else 0
        if C == 0 or j >= C or cam_sorted[j] != camera[i]:
            continue  # a camera not in the rig: no plane, not counted
        c = cam_order[j]
        cidx[i] = c
        a = -(u[i] - u0[c]) / f[c]
        norm = np.sqrt(1.0 + 0.0 + a * a)  # = np.linalg.norm of (1, 0, a)
        n0, n1, n2 = 1.0 / norm, 0.0 / norm, a / norm
        # n = R n_c in plain arithmetic: equal to plane_of's BLAS product to rounding (a 3-term dot product
        # differs by at most 2·γ₃ ≈ 3 eps between two summation/FMA orders), not bit for bit
        nx = n0 * rotation[c, 0, 0] + n1 * rotation[c, 0, 1] + n2 * rotation[c, 0, 2]
        ny = n0 * rotation[c, 1, 0] + n1 * rotation[c, 1, 1] + n2 * rotation[c, 1, 2]
        nz = n0 * rotation[c, 2, 0] + n1 * rotation[c, 2, 1] + n2 * rotation[c, 2, 2]
        d = nx * position[c, 0] + ny * position[c, 1] + nz * position[c, 2]  # d = n·c
        nrm[i, 0], nrm[i, 1], nrm[i, 2], off[i] = nx, ny, nz, d
        if not (np.isfinite(nx) and np.isfinite(ny) and np.isfinite(nz) and np.isfinite(d)):
            bad += 1
            continue
        k = np.searchsorted(ids, marker[i]) if K else 0
        if K and k < K and ids[k] == marker[i]:
            body[i] = owner[k]
            bpos[i] = k
            counts[owner[k]] += 1
    start = np.zeros(n_bodies + 1, np.int64)
    for b in range(n_bodies):
        start[b + 1] = start[b] + counts[b]
    n = start[n_bodies]
    o_n, o_d, o_p = np.empty((n, 3)), np.empty(n), np.empty((n, 3))
    o_s, o_t = np.empty(n), np.empty(n)
    o_c, o_m = np.empty(n, np.int64), np.empty(n, np.int64)
    at = start[:n_bodies].copy()
    for i in range(N):
        b = body[i]
        if b < 0:
            continue
        r = at[b]
        at[b] += 1
        o_n[r, 0], o_n[r, 1], o_n[r, 2], o_d[r] = nrm[i, 0], nrm[i, 1], nrm[i, 2], off[i]
        o_p[r, 0], o_p[r, 1], o_p[r, 2] = points[bpos[i], 0], points[bpos[i], 1], points[bpos[i], 2]
        sig = cam_sigma[cidx[i]]
        if not (np.isfinite(sig) and sig > 0):  # a missing or non-positive sigma: the body's default
            sig = default_sigma[b]
        sig = min(max(sig, _SIGMA_MIN), _SIGMA_MAX)
        if sigma_scale[b] != 1.0:  # BodyFrames.with_sigma_scale
            sig = min(max(sig * sigma_scale[b], _SCALED_SIGMA_MIN), _SIGMA_MAX)
        o_s[r] = sig
        o_t[r] = time + dt[i]
        o_c[r], o_m[r] = camera[i], marker[i]
    return start, o_n, o_d, o_p, o_s, o_t, o_c, o_m, bad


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
    """Bodies ``b0 .. b1 − 1`` of ``fs`` as frame ``row``, one flat float64 buffer (see :func:`unpack`).

    Layout: ``row, time, B``, the B plane counts, then each column block contiguous (normals, offsets,
    points, sigmas, times, cameras, markers), so that the worker's arrays are views of one copy.
    """
    return _pack(
        float(row), float(fs.time), fs.bounds, int(b0), int(b1), _f64(fs.normals), _f64(fs.offsets),
        _f64(fs.points), _f64(fs.sigmas), _f64(fs.times), fs.cameras, fs.markers,
    ).tobytes()  # fmt: skip


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


@njit(cache=True)
def _pack(row, time, bounds, b0, b1, normals, offsets, points, sigmas, times, cameras, markers):
    """The buffer of :func:`pack` in one compiled pass (the session packs every frame for every worker)."""
    a, e = bounds[b0], bounds[b1]
    n, nb = e - a, b1 - b0
    out = np.empty(_HEADER + nb + 11 * n)
    out[0], out[1], out[2] = row, time, nb
    for b in range(nb):
        out[_HEADER + b] = bounds[b0 + b + 1] - bounds[b0 + b]
    at = _HEADER + nb
    for i in range(n):
        for j in range(3):
            out[at + 3 * i + j] = normals[a + i, j]
            out[at + 4 * n + 3 * i + j] = points[a + i, j]
        out[at + 3 * n + i] = offsets[a + i]
        out[at + 7 * n + i] = sigmas[a + i]
        out[at + 8 * n + i] = times[a + i]
        out[at + 9 * n + i] = cameras[a + i]
        out[at + 10 * n + i] = markers[a + i]
    return out


def _pack_numpy(fs: FrameSet, row: int, b0: int, b1: int) -> bytes:
    """:func:`pack` with numpy (the reference of its test)."""
    a, e = int(fs.bounds[b0]), int(fs.bounds[b1])
    counts = np.diff(fs.bounds[b0 : b1 + 1])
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
    sigma_scale : (B,) per body, the factor on every plane sigma (``SmootherConfig.plane_sigma_scale``, numeric;
        as :meth:`~graphmocap.engine.frames.BodyFrames.with_sigma_scale` offline); None: 1
    """

    def __init__(
        self,
        layout: SourceLayout,
        bodies: tuple[RigidBody, ...],
        default_sigma_m: np.ndarray,
        rig: Rig | None = None,
        nominal_range_m: dict[int, float] | None = None,
        sigma_scale: np.ndarray | None = None,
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
        scale = np.ones(len(bodies)) if sigma_scale is None else np.asarray(sigma_scale, float).reshape(len(bodies))
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"plane_sigma_scale must be positive numbers, got {scale.tolist()}")
        self._sigma_scale = scale
        # the readings form's arrays for the compiled pass (:func:`_readings_frame`)
        self._compiled = None
        if self.geometry is not None and not self.geometry.generic:  # other camera kinds: the numpy pass
            self._compiled = (
                *self.geometry.arrays(),
                self._ids,
                self._owner,
                self._points,
                self._default_sigma,
                self._sigma_scale,
                len(bodies),
            )

    def warm_up(self) -> None:
        """Load (first run: compile) the compiled pass, on a frame without readings."""
        if self._compiled is not None:
            z = np.zeros(0)
            self.planes(DecodedFrame(0, z.astype(np.int64), z.astype(np.int64), np.zeros((0, 1)), z), 0.0)

    def decode(self, sample: np.ndarray) -> DecodedFrame:
        """The readings of one sample (:meth:`SourceLayout.decode`)."""
        return self.layout.decode(sample, self.known_cameras)

    def planes(self, d: DecodedFrame, time: float) -> tuple[FrameSet, int]:
        """The planes of decoded frame ``d`` at tracker time ``time``, and how many readings gave no plane.

        Readings of cameras not in the rig are left out (not counted); a reading whose plane is not
        finite is left out and counted (``non-finite reading``).
        """
        if self.layout.form == "readings" and self._compiled is not None:
            start, *cols, bad = _readings_frame(
                np.ascontiguousarray(d.camera, np.int64),
                np.ascontiguousarray(d.marker, np.int64),
                np.ascontiguousarray(d.values[:, 0], float),
                np.ascontiguousarray(d.dt, float),
                float(time),
                *self._compiled,
            )
            normal, offset, points, sigma, times, camera, marker = cols
            return FrameSet(float(time), start, normal, offset, points, sigma, times, camera, marker), int(bad)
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
        if np.any(self._sigma_scale != 1.0):  # BodyFrames.with_sigma_scale
            scale = self._sigma_scale[owner]
            sig = np.where(scale != 1.0, np.clip(sig * scale, _SCALED_SIGMA_MIN, _SIGMA_MAX), sig)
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
