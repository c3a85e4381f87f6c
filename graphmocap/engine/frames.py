"""Per-body, per-frame plane sets (pure: numpy + numba).

Every tracking method needs, for one body and one frame, the planes whose reported marker belongs to
the body, with the body-frame coordinates of that marker. :class:`BodyFrames` cuts the take's columnar
observations once and hands out cheap per-frame views.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from numba import njit

from graphmocap.core.model import RigidBody, Take

__all__ = [
    "STROBE_TOL_S",
    "SIGMA_MIN_M",
    "SIGMA_MAX_M",
    "SCALED_SIGMA_MIN_M",
    "FramePlanes",
    "BodyFrames",
    "span_arrays",
    "plane_residual",
    "strobed_frames",
]

#: Plane times closer than this to their frame time (s) count as measured at the frame time.
STROBE_TOL_S = 1e-9
#: Plane sigmas are clipped to [SIGMA_MIN_M, SIGMA_MAX_M] (weights 1/σ² outside would underflow or overflow);
#: a rescaled sigma (:meth:`BodyFrames.with_sigma_scale`) may go down to SCALED_SIGMA_MIN_M.
SIGMA_MIN_M, SIGMA_MAX_M, SCALED_SIGMA_MIN_M = 1e-9, 1e3, 1e-15


@dataclass(frozen=True)
class FramePlanes:
    """The planes of one body in one frame.

    Attributes
    ----------
    frame : int, frame index
    time : float, nominal frame time (s)
    normals : (N, 3) unit plane normals (world)
    offsets : (N,) plane offsets ``d`` (m)
    points : (N, 3) body-frame coordinates of the reported marker (m)
    sigmas : (N,) plane-distance sigma (m), finite
    cameras : (N,) int camera IDs
    markers : (N,) int reported marker IDs
    times : (N,) measurement times (s); differ from ``time`` for strobed markers
    """

    frame: int
    time: float
    normals: np.ndarray
    offsets: np.ndarray
    points: np.ndarray
    sigmas: np.ndarray
    cameras: np.ndarray
    markers: np.ndarray
    times: np.ndarray

    @property
    def n(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def strobed(self) -> bool:
        """Some plane was measured after the frame time (sequential strobing; tolerance ``STROBE_TOL_S``).

        Cached: the per-frame start, the compression test and the strobe split all ask, once per frame each.
        (By hand, not ``functools.cached_property``: its lock costs more than the test.)
        """
        got = self.__dict__.get("_strobed")
        if got is None:
            got = self.offsets.shape[0] > 0 and bool(self.times.max() > self.time + STROBE_TOL_S)
            self.__dict__["_strobed"] = got  # (frozen dataclass: not through __setattr__)
        return got

    def subset(self, mask: np.ndarray) -> FramePlanes:
        """The planes where ``mask`` holds."""
        return FramePlanes(
            self.frame,
            self.time,
            self.normals[mask],
            self.offsets[mask],
            self.points[mask],
            self.sigmas[mask],
            self.cameras[mask],
            self.markers[mask],
            self.times[mask],
        )


class BodyFrames:
    """Index of one body's planes by frame.

    Parameters
    ----------
    take : Take
    body : RigidBody
    default_sigma_m : float
        Plane sigma (m) used where the take does not give one (NaN in ``observations.sigma``).
    """

    def __init__(self, take: Take, body: RigidBody, default_sigma_m: float = 1e-4) -> None:
        obs = take.observations
        idx = body.index_of(obs.marker)
        sel = np.flatnonzero(idx >= 0)
        if sel.size and sel[-1] - sel[0] + 1 == sel.size:
            sel = slice(int(sel[0]), int(sel[-1]) + 1)  # one body's rows in one block: views, not copies
        self.body = body
        self.n_frames = take.n_frames
        self.frame_times = take.frame_times
        self._normals = obs.normal[sel]
        self._offsets = obs.offset[sel]
        self._points = body.points[idx[sel]]
        sig = obs.sigma[sel]
        # a missing or non-positive sigma falls back to the configured default
        sig = np.where(np.isfinite(sig) & (sig > 0), sig, default_sigma_m)
        # clipped to [1 nm, 1 km]: weights 1/σ² outside would underflow or overflow
        self._sigmas = np.clip(sig, SIGMA_MIN_M, SIGMA_MAX_M)
        self._cameras = obs.camera[sel]
        self._markers = obs.marker[sel]
        self._times = obs.time[sel]
        self._bounds = np.searchsorted(obs.frame[sel], np.arange(take.n_frames + 1), side="left")

    def with_sigma_scale(self, scale: float) -> BodyFrames:
        """A copy whose plane sigmas are ``scale ×`` these (at least 1 fm: ``1/σ²`` stays far from overflow)."""
        out = copy.copy(self)
        out._sigmas = np.clip(self._sigmas * float(scale), SCALED_SIGMA_MIN_M, SIGMA_MAX_M)
        return out

    def with_planes(self, keep: np.ndarray) -> BodyFrames:
        """A copy holding only the planes where ``keep`` (P,) holds (rows of :meth:`all_planes`), frames unchanged."""
        keep = np.asarray(keep, bool)
        out = copy.copy(self)
        for name in ("_normals", "_offsets", "_points", "_sigmas", "_cameras", "_markers", "_times"):
            setattr(out, name, getattr(self, name)[keep])
        # bounds of the kept rows: frame k keeps Σ keep[bounds[k]:bounds[k + 1]] of its planes
        out._bounds = np.concatenate(([0], np.cumsum(keep)))[self._bounds]
        return out

    @property
    def bounds(self) -> np.ndarray:
        """(n_frames + 1,) row bounds: frame ``k``'s planes are rows ``bounds[k]:bounds[k + 1]`` of :meth:`all_planes`."""
        return self._bounds

    def all_planes(self) -> FramePlanes:
        """Every plane of the body, frame after frame, in one :class:`FramePlanes` (``frame`` −1, ``time`` NaN;
        the rows of frame ``k`` are ``bounds[k]:bounds[k + 1]``): the arrays the vectorised passes read."""
        return FramePlanes(
            -1,
            float("nan"),
            self._normals,
            self._offsets,
            self._points,
            self._sigmas,
            self._cameras,
            self._markers,
            self._times,
        )

    def count(self, k: int) -> int:
        """Number of planes of frame ``k``."""
        return int(self._bounds[k + 1] - self._bounds[k])

    def counts(self) -> np.ndarray:
        """(n_frames,) planes per frame."""
        return np.diff(self._bounds)

    def __getitem__(self, k: int) -> FramePlanes:
        a, b = self._bounds[k], self._bounds[k + 1]
        return FramePlanes(
            int(k),
            float(self.frame_times[k]),
            self._normals[a:b],
            self._offsets[a:b],
            self._points[a:b],
            self._sigmas[a:b],
            self._cameras[a:b],
            self._markers[a:b],
            self._times[a:b],
        )

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self):
        for k in range(self.n_frames):
            yield self[k]


def strobed_frames(frames: BodyFrames) -> np.ndarray:
    """(F,) bool: the frame has a plane measured after its frame time (= ``engine.compress.is_strobed`` of each)."""
    planes, bounds = frames.all_planes(), frames.bounds
    out = np.zeros(frames.n_frames, bool)
    nonempty = np.flatnonzero(np.diff(bounds) > 0)
    if nonempty.size:
        # (reduceat over the non-empty frames' starts: the empty frames between them have no rows)
        latest = np.maximum.reduceat(planes.times, bounds[nonempty])
        out[nonempty] = latest > np.asarray(frames.frame_times, float)[nonempty] + STROBE_TOL_S
    return out


def span_arrays(frames: BodyFrames, first: int, last: int):
    """The planes of frames ``first..last`` as contiguous arrays, and their row bounds from 0."""
    planes, bounds = frames.all_planes(), frames.bounds
    a, b = bounds[first], bounds[last + 1]
    c = np.ascontiguousarray
    return (
        c(planes.normals[a:b], float), c(planes.offsets[a:b], float), c(planes.points[a:b], float),
        c(planes.sigmas[a:b], float), c(planes.times[a:b], float), c(bounds[first : last + 2] - a, np.int64),
    )  # fmt: skip


@njit(cache=True)
def plane_residual(nrm, off, X, p, R, t, f):
    """``r = n·(R_f X + t_f) − d`` (m) of plane ``p`` at the pose of frame ``f``."""
    e = 0.0
    for a in range(3):
        e += nrm[p, a] * (R[f, a, 0] * X[p, 0] + R[f, a, 1] * X[p, 1] + R[f, a, 2] * X[p, 2] + t[f, a])
    return e - off[p]
