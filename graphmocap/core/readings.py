"""Raw linear-camera readings → world planes and their sigmas (camera physics, pure numpy).

A reading noise of ``noise_px`` moves the plane by about ``noise_px · range / f`` metres at the
marker; the marker's range is unknown before tracking, so every reading of camera ``c`` gets
``sigma = noise_px / f · nominal_range_m``, with the camera's ``nominal_range_m`` (default
:data:`DEFAULT_NOMINAL_RANGE_M`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from graphmocap.core.model import LinearCamera, Rig

__all__ = [
    "DEFAULT_NOMINAL_RANGE_M",
    "RigPlanes",
    "nominal_range_for",
    "planes_from_readings",
    "readings_from_planes",
    "reading_sigma",
]

#: Range (m) used for the sigma of raw readings when a camera gives no ``nominal_range_m``.
DEFAULT_NOMINAL_RANGE_M = 3.0


def nominal_range_for(nominal_range_m: float | Mapping[int, float] | None, cam_id: int) -> float:
    """The nominal range (m) of camera ``cam_id``: one value for all cameras, a mapping camera ID → value,
    or ``None`` (:data:`DEFAULT_NOMINAL_RANGE_M`; also for cameras a mapping does not name)."""
    if nominal_range_m is None:
        return DEFAULT_NOMINAL_RANGE_M
    if isinstance(nominal_range_m, Mapping):
        return float(nominal_range_m.get(cam_id, DEFAULT_NOMINAL_RANGE_M))
    return float(nominal_range_m)


def reading_sigma(cam, nominal_range_m: float) -> float:
    """Plane sigma (m) of a raw reading of ``cam`` at the nominal range: ``noise_px / f · r`` for the pixel
    :class:`LinearCamera`; other camera kinds answer through their own ``reading_sigma(r)`` (lighthouse) or
    ``nominal_plane_sigma(r)`` (projective)."""
    own = getattr(cam, "reading_sigma", None) or getattr(cam, "nominal_plane_sigma", None)
    if own is not None:
        return float(own(nominal_range_m))
    return cam.noise_px / cam.focal_length_px * nominal_range_m  # σ ≈ σ_u·r/f


def planes_from_readings(
    rig: Rig,
    camera: np.ndarray,
    u: np.ndarray,
    nominal_range_m: float | Mapping[int, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World planes and sigmas of raw readings, exactly as :func:`graphmocap.io.take_io.read_take` computes them.

    Parameters
    ----------
    rig : the cameras.
    camera : (N,) camera ID of each reading (every ID must be in ``rig``).
    u : (N,) readings (px).
    nominal_range_m : see :func:`nominal_range_for` (default 3.0 m for every camera).

    Returns
    -------
    normals : (N, 3) unit world normals
    offsets : (N,) ``d`` (m), the plane being ``n·p = d``
    sigma : (N,) ``noise_px / f · nominal_range_m`` (m), constant per camera (an approximation:
        the true ``σ_u·q_z/f`` needs the marker's unknown range ``q_z``)
    """
    camera = np.asarray(camera, dtype=np.int64).reshape(-1)
    u = np.asarray(u, dtype=float).reshape(-1)
    if camera.shape != u.shape:
        raise ValueError(f"planes_from_readings: camera {camera.shape} and u {u.shape} differ")
    normals = np.full((u.shape[0], 3), np.nan)
    offsets = np.full(u.shape[0], np.nan)
    sigma = np.full(u.shape[0], np.nan)
    covered = np.zeros(u.shape[0], dtype=bool)
    for cam in rig.cameras:
        rows = np.flatnonzero(camera == cam.id)
        if rows.size == 0:
            continue
        n, d = cam.plane_of(u[rows])
        normals[rows] = n
        offsets[rows] = d
        sigma[rows] = reading_sigma(cam, nominal_range_for(nominal_range_m, cam.id))
        covered[rows] = True
    if not np.all(covered):
        raise ValueError(f"planes_from_readings: camera {int(camera[~covered][0])} is not in the rig")
    return normals, offsets, sigma


class RigPlanes:
    """A rig's camera geometry gathered once: readings of any cameras → world planes in one vectorised step.

    The per-frame form of :func:`planes_from_readings` (``graphmocap live`` converts hundreds of readings per
    frame at hundreds of frames per second): the same arithmetic, with each reading's camera looked up
    in arrays built once instead of a loop over the cameras. Sigmas are identical to :func:`planes_from_readings`;
    normals ``n = R n_c`` and offsets ``d = n·c`` agree to rounding (a few ulps: a stacked matmul here, BLAS
    there, whose summation order and fused multiply-adds depend on the CPU and on the batch, so even
    :func:`planes_from_readings` of a subset may differ from the whole at that level).

    Parameters
    ----------
    rig : the cameras
    nominal_range_m : see :func:`nominal_range_for`
    """

    def __init__(self, rig: Rig, nominal_range_m: float | Mapping[int, float] | None = None) -> None:
        ids = np.asarray(rig.ids, np.int64)
        self._order = np.argsort(ids, kind="stable")
        self._sorted_ids = ids[self._order]
        cams = rig.cameras
        # cameras of another kind (no focal length): planes through their own plane_of, camera by camera
        self._rig, self._nominal = rig, nominal_range_m
        self._generic = any(not isinstance(c, LinearCamera) for c in cams)
        if self._generic:
            cams = ()
        self._rotation = np.stack([c.rotation for c in cams]) if cams else np.zeros((0, 3, 3))  # (C, 3, 3)
        self._position = np.stack([c.position for c in cams]) if cams else np.zeros((0, 3))  # (C, 3) world
        self._u0 = np.array([c.principal_point_px for c in cams], float)
        self._f = np.array([c.focal_length_px for c in cams], float)
        # σ ≈ σ_u·r/f per camera, the expression of planes_from_readings
        self._sigma = np.array([reading_sigma(c, nominal_range_for(nominal_range_m, c.id)) for c in cams], float)

    @property
    def generic(self) -> bool:
        """The rig has cameras of another kind than the pixel :class:`LinearCamera` (no vectorised arrays:
        :meth:`planes` goes camera by camera and :meth:`arrays` is empty)."""
        return self._generic

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The gathered geometry: sorted camera IDs, their position in ``rig.cameras``, rotations (C, 3, 3),
        positions (C, 3) m, principal points and focal lengths (C,) px, plane sigmas (C,) m."""
        return self._sorted_ids, self._order, self._rotation, self._position, self._u0, self._f, self._sigma

    def index(self, camera: np.ndarray) -> np.ndarray:
        """(N,) position in ``rig.cameras`` of each camera ID (−1: not in the rig)."""
        camera = np.asarray(camera, np.int64).reshape(-1)
        if not self._sorted_ids.size:
            return np.full(camera.shape, -1, np.int64)
        pos = np.clip(np.searchsorted(self._sorted_ids, camera), 0, self._sorted_ids.size - 1)
        return np.where(self._sorted_ids[pos] == camera, self._order[pos], -1)

    def planes(self, index: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World planes of readings ``u`` (N,) px of the cameras at ``index`` (N,) (from :meth:`index`, all ≥ 0).

        Returns ``normals`` (N, 3), ``offsets`` (N,) m, ``sigma`` (N,) m as :func:`planes_from_readings`.
        """
        u = np.asarray(u, float).reshape(-1)
        if self._generic:
            ids = self._rig.ids[np.asarray(index, np.int64).reshape(-1)]
            return planes_from_readings(self._rig, ids, u, self._nominal)
        n_c = np.stack([np.ones_like(u), np.zeros_like(u), -(u - self._u0[index]) / self._f[index]], axis=1)
        n_c /= np.linalg.norm(n_c, axis=1, keepdims=True)  # n_c = (1, 0, −(u−u0)/f)/‖·‖
        n = (self._rotation[index] @ n_c[:, :, None])[:, :, 0]  # n = R n_c
        d = (n[:, None, :] @ self._position[index][:, :, None])[:, 0, 0]  # d = n·c
        return n, d, self._sigma[index].copy()


def readings_from_planes(rig: Rig, camera: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The readings ``u`` (px) whose planes have the world normals ``normal``.

    Inverts :meth:`LinearCamera.plane_of` (what :func:`planes_from_readings` computes from readings): the camera-frame normal ``n_c = Rᵀn`` is parallel to
    ``(1, 0, −(u − u0)/f)``, so ``u = u0 − f·n_c,z / n_c,x`` (either sign of ``n``).

    Parameters
    ----------
    rig : the cameras
    camera : (N,) camera ID of each plane
    normal : (N, 3) unit plane normals (world)

    Returns
    -------
    (N,) readings in px

    Raises
    ------
    KeyError
        A camera ID not in the rig.
    """
    camera = np.asarray(camera, np.int64).reshape(-1)
    normal = np.asarray(normal, float).reshape(-1, 3)
    u = np.full(camera.shape[0], np.nan)
    for cam_id in np.unique(camera):
        cam = rig.camera(int(cam_id))
        rows = camera == cam_id
        n_c = normal[rows] @ cam.rotation  # row-wise Rᵀn
        u[rows] = cam.principal_point_px - cam.focal_length_px * n_c[:, 2] / n_c[:, 0]  # u = u0 − f·n_z/n_x
    return u
