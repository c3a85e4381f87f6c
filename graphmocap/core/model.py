"""Domain model: rigid bodies, linear cameras, plane observations, takes (pure, no I/O).

Linear camera convention
------------------------
* pose: optical centre ``c`` and rotation ``R`` (camera → world); camera frame: optical axis +z,
  the sensor measures the +x direction, the focal line is the camera's y axis through ``c``;
* a world point ``p`` gives ``q = Rᵀ(p − c)``; it is seen iff ``q_z > 0`` and the reading
  ``u = f·q_x/q_z + u0`` lies in ``[0, pixels)``;
* the reading ``u`` defines the plane through the focal line with camera-frame normal
  ``(1, 0, −(u − u0)/f)`` normalised; in the world ``n = R·n_c``, ``d = n·c``, so ``n·p = d``;
* per-plane noise: a reading noise ``σ_u`` (px) maps to a distance error of about ``σ_u·q_z/f``
  perpendicular to the plane; that is the plane's sigma in metres (exactly
  ``σ_u·q_z/(f·sqrt(1 + a²))``, ``a = (u − u0)/f``, which :meth:`LinearCamera.plane_sigma` uses).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat

__all__ = [
    "RigidBody",
    "LinearCamera",
    "Rig",
    "Observations",
    "Take",
    "ModelError",
]


class ModelError(ValueError):
    """Inconsistent domain data (duplicate IDs, too few markers, ...)."""


@dataclass(frozen=True)
class RigidBody:
    """A rigid body carrying markers with unique integer IDs.

    Attributes
    ----------
    name : str
    marker_ids : (M,) int64 array, unique
    points : (M, 3) float array, marker positions in the body frame (metres)
    normals : (M, 3) float array or None, optional unit facing directions of the markers (body frame; e.g.
        Lighthouse photodiodes). Trackers ignore them; a simulator may use them for visibility.
    """

    name: str
    marker_ids: np.ndarray
    points: np.ndarray
    normals: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.normals is not None:
            nrm = np.asarray(self.normals, dtype=float).reshape(-1, 3)
            if nrm.shape[0] != np.asarray(self.points).reshape(-1, 3).shape[0] or not np.all(np.isfinite(nrm)):
                raise ModelError(f"body {self.name!r}: normals must be finite, one per marker")
            object.__setattr__(self, "normals", nrm)
        ids = np.asarray(self.marker_ids, dtype=np.int64).reshape(-1)
        pts = np.asarray(self.points, dtype=float).reshape(-1, 3)
        if ids.shape[0] != pts.shape[0]:
            raise ModelError(f"body {self.name!r}: {ids.shape[0]} IDs but {pts.shape[0]} points")
        if len(np.unique(ids)) != len(ids):
            raise ModelError(f"body {self.name!r}: duplicate marker IDs")
        if not np.all(np.isfinite(pts)):
            raise ModelError(f"body {self.name!r}: non-finite marker coordinates")
        object.__setattr__(self, "marker_ids", ids)
        object.__setattr__(self, "points", pts)

    @classmethod
    def from_mapping(cls, name: str, markers: dict[int, np.ndarray]) -> RigidBody:
        ids = sorted(int(k) for k in markers)
        return cls(name, np.array(ids, dtype=np.int64), np.array([markers[i] for i in ids], float))

    @property
    def n_markers(self) -> int:
        return int(self.marker_ids.shape[0])

    def index_of(self, marker_ids: np.ndarray) -> np.ndarray:
        """Row indices into :attr:`points` for ``marker_ids`` (−1 where the ID is not on this body)."""
        marker_ids = np.asarray(marker_ids, dtype=np.int64)
        order = np.argsort(self.marker_ids)
        sorted_ids = self.marker_ids[order]
        pos = np.searchsorted(sorted_ids, marker_ids)
        pos = np.clip(pos, 0, len(sorted_ids) - 1)
        hit = sorted_ids[pos] == marker_ids
        return np.where(hit, order[pos], -1)


@dataclass(frozen=True)
class LinearCamera:
    """A one-dimensional camera (see the module docstring for the convention).

    Attributes
    ----------
    id : int
    position : (3,) optical centre ``c`` in the world (metres)
    rotation : (3, 3) camera → world rotation ``R``
    focal_length_px : float, ``f``
    principal_point_px : float, ``u0``
    pixels : int, sensor length
    noise_px : float, reading noise ``σ_u`` (px, 1σ)
    max_range_m : float, markers farther than this (along the optical axis) are not seen
    """

    id: int
    position: np.ndarray
    rotation: np.ndarray
    focal_length_px: float
    principal_point_px: float
    pixels: int
    noise_px: float = 0.0
    max_range_m: float = np.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, float).reshape(3))
        R = np.asarray(self.rotation, float)
        if R.shape == (4,):
            R = quat_to_rotmat(R)
        object.__setattr__(self, "rotation", R.reshape(3, 3))

    @property
    def focal_line_direction(self) -> np.ndarray:
        """Unit direction (world) of the focal line: the camera's y axis."""
        return self.rotation[:, 1].copy()

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """``q = Rᵀ(p − c)`` for (N, 3) world points → (N, 3) camera-frame points."""
        return (np.asarray(points, float) - self.position) @ self.rotation

    def reading_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor readings and visibility of (N, 3) world points.

        Returns
        -------
        u : (N,) readings in px (NaN behind the camera)
        visible : (N,) bool, ``q_z > 0``, ``0 <= u < pixels`` and ``q_z <= max_range_m``
        """
        q = self.to_camera(points)
        qz = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(qz > 0, self.focal_length_px * q[:, 0] / qz + self.principal_point_px, np.nan)
        visible = (qz > 0) & (u >= 0) & (u < self.pixels) & (qz <= self.max_range_m)
        return u, visible

    def plane_of(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World planes ``n·p = d`` for (N,) readings ``u`` (px).

        Returns
        -------
        normals : (N, 3) unit normals in the world
        offsets : (N,) ``d`` in metres
        """
        u = np.asarray(u, float).reshape(-1)
        n_c = np.stack(
            [np.ones_like(u), np.zeros_like(u), -(u - self.principal_point_px) / self.focal_length_px], axis=1
        )
        n_c /= np.linalg.norm(n_c, axis=1, keepdims=True)  # n_c = (1, 0, −(u−u0)/f)/‖·‖
        n = n_c @ self.rotation.T  # n = R n_c
        return n, n @ self.position  # d = n·c

    def plane_sigma(self, points: np.ndarray, noise_px: float | None = None) -> np.ndarray:
        """Plane-distance sigma (m) of (N, 3) world points: ``σ_u·q_z/f`` on the axis.

        Exactly, to first order in ``σ_u``: ``σ_u·q_z / (f·sqrt(1 + a²))`` with ``a = (u − u0)/f``
        (the plane turns about the focal line; off-axis the same pixel step moves it less).
        """
        s = self.noise_px if noise_px is None else noise_px
        q = self.to_camera(points)
        a = q[:, 0] / q[:, 2]  # a = (u − u0)/f = q_x/q_z
        return s * q[:, 2] / (self.focal_length_px * np.sqrt(1.0 + a * a))  # σ = σ_u q_z / (f √(1+a²))


@dataclass(frozen=True)
class Rig:
    """A set of linear cameras keyed by ID."""

    cameras: tuple[LinearCamera, ...]

    def __post_init__(self) -> None:
        ids = [c.id for c in self.cameras]
        if len(set(ids)) != len(ids):
            raise ModelError("rig: duplicate camera IDs")

    @property
    def ids(self) -> np.ndarray:
        return np.array([c.id for c in self.cameras], dtype=np.int64)

    def camera(self, cam_id: int) -> LinearCamera:
        for c in self.cameras:
            if c.id == cam_id:
                return c
        raise KeyError(cam_id)

    def __len__(self) -> int:
        return len(self.cameras)


@dataclass(frozen=True)
class Observations:
    """Plane observations of a take, columnar, sorted by frame (then time).

    Attributes
    ----------
    frame : (N,) int64 frame index, non-decreasing
    time : (N,) float64 measurement time (s), non-decreasing
    camera : (N,) int64 camera ID
    marker : (N,) int64 marker ID (as reported: may be wrong)
    normal : (N, 3) float64 unit plane normals (world)
    offset : (N,) float64 plane offsets ``d`` (m): the plane is ``normal·p = offset``
    sigma : (N,) float64 plane-distance sigma (m); NaN where unknown
    reading : (N,) float64 raw reading ``u`` (px) each plane was made from, or None when the planes
        came without readings (a planes-format file); kept by :meth:`rows` and :meth:`select`
    """

    frame: np.ndarray
    time: np.ndarray
    camera: np.ndarray
    marker: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    sigma: np.ndarray
    reading: np.ndarray | None = field(default=None, repr=False, compare=False)
    _starts: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.frame)
        object.__setattr__(self, "frame", np.asarray(self.frame, np.int64).reshape(n))
        object.__setattr__(self, "time", np.asarray(self.time, float).reshape(n))
        object.__setattr__(self, "camera", np.asarray(self.camera, np.int64).reshape(n))
        object.__setattr__(self, "marker", np.asarray(self.marker, np.int64).reshape(n))
        object.__setattr__(self, "normal", np.asarray(self.normal, float).reshape(n, 3))
        object.__setattr__(self, "offset", np.asarray(self.offset, float).reshape(n))
        object.__setattr__(self, "sigma", np.asarray(self.sigma, float).reshape(n))
        if self.reading is not None:
            object.__setattr__(self, "reading", np.asarray(self.reading, float).reshape(n))
        if n and np.any(np.diff(self.frame) < 0):
            raise ModelError("observations: frame index decreases")
        object.__setattr__(self, "_starts", np.zeros(0, np.int64))

    @classmethod
    def empty(cls) -> Observations:
        z = np.zeros(0)
        return cls(z, z, z, z, np.zeros((0, 3)), z, z)

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def frame_bounds(self, n_frames: int) -> np.ndarray:
        """(n_frames + 1,) row offsets: rows of frame ``k`` are ``[b[k], b[k+1])``."""
        return np.searchsorted(self.frame, np.arange(n_frames + 1), side="left")

    def rows(self, start: int, stop: int) -> Observations:
        """The contiguous rows ``[start, stop)`` as a new :class:`Observations`."""
        s = slice(start, stop)
        return Observations(
            self.frame[s],
            self.time[s],
            self.camera[s],
            self.marker[s],
            self.normal[s],
            self.offset[s],
            self.sigma[s],
            None if self.reading is None else self.reading[s],
        )

    def select(self, mask: np.ndarray) -> Observations:
        """Rows where ``mask`` is true (or an index array)."""
        return Observations(
            self.frame[mask],
            self.time[mask],
            self.camera[mask],
            self.marker[mask],
            self.normal[mask],
            self.offset[mask],
            self.sigma[mask],
            None if self.reading is None else self.reading[mask],
        )


@dataclass(frozen=True)
class Take:
    """A recorded (or simulated) take.

    Attributes
    ----------
    rate_hz : float, frame rate
    n_frames : int, frame count (frame ``k`` is at ``start_time + k / rate_hz``)
    start_time : float, seconds
    bodies : tuple of RigidBody (marker IDs unique across bodies)
    observations : Observations
    rig : Rig or None (needed for raw readings; optional for planes)
    truth : dict body name → (n_frames, 7) array ``[tx, ty, tz, qx, qy, qz, qw]`` (NaN rows where
        unknown) or empty
    meta : dict, free-form provenance (scenario name, seed, injected wrong IDs, ...)
    """

    rate_hz: float
    n_frames: int
    start_time: float
    bodies: tuple[RigidBody, ...]
    observations: Observations
    rig: Rig | None = None
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ModelError(f"take: rate_hz must be positive, got {self.rate_hz}")
        names = [b.name for b in self.bodies]
        if len(set(names)) != len(names):
            raise ModelError("take: duplicate body names")
        all_ids = np.concatenate([b.marker_ids for b in self.bodies]) if self.bodies else np.zeros(0, np.int64)
        if len(np.unique(all_ids)) != len(all_ids):
            raise ModelError("take: marker IDs must be unique across all bodies")
        if len(self.observations) and self.observations.frame[-1] >= self.n_frames:
            raise ModelError("take: observation frame index beyond the frame count")
        if len(self.observations) and self.observations.frame[0] < 0:
            raise ModelError("take: negative frame index")

    @property
    def frame_times(self) -> np.ndarray:
        """(n_frames,) nominal frame times in seconds."""
        return self.start_time + np.arange(self.n_frames) / self.rate_hz

    def body(self, name: str) -> RigidBody:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    def with_bodies(self, names: Sequence[str]) -> Take:
        """This take restricted to the bodies ``names`` (in that order).

        Keeps the observation rows whose reported marker ID is on one of those bodies (in their order),
        the bodies' truth, and the rig. ``meta`` is copied, with ``wrong_id_rows`` (row indices, read by
        :func:`graphmocap.core.crlb.crlb_rms`) and the aligned ``wrong_id_true_marker`` re-indexed to
        the kept rows; other row indices in ``meta`` still refer to the full take. Every method tracks
        each body from its own rows only, so tracking the restricted take gives the same tracks.
        """
        bodies = tuple(self.body(n) for n in names)
        ids = np.concatenate([b.marker_ids for b in bodies]) if bodies else np.zeros(0, np.int64)
        rows = np.flatnonzero(np.isin(self.observations.marker, ids))
        meta = dict(self.meta)
        wrong = meta.get("wrong_id_rows")
        if wrong is not None:
            wrong = np.asarray(wrong, np.int64).reshape(-1)
            kept = np.isin(wrong, rows)
            meta["wrong_id_rows"] = np.searchsorted(rows, wrong[kept]).tolist()  # new index of each kept row
            true_ids = meta.get("wrong_id_true_marker")
            if true_ids is not None and len(true_ids) == len(wrong):
                meta["wrong_id_true_marker"] = np.asarray(true_ids)[kept].tolist()
        return Take(
            self.rate_hz,
            self.n_frames,
            self.start_time,
            bodies,
            self.observations.select(rows),
            self.rig,
            {n: self.truth[n] for n in names if n in self.truth},
            meta,
        )
