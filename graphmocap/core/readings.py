"""Raw linear-camera readings → world planes and their sigmas (camera physics, pure numpy).

A reading noise of ``noise_px`` moves the plane by about ``noise_px · range / f`` metres at the
marker; the marker's range is unknown before tracking, so every reading of camera ``c`` gets
``sigma = noise_px / f · nominal_range_m``, with the camera's ``nominal_range_m`` (default
:data:`DEFAULT_NOMINAL_RANGE_M`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from graphmocap.core.model import Rig

__all__ = ["DEFAULT_NOMINAL_RANGE_M", "nominal_range_for", "planes_from_readings", "readings_from_planes"]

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
        sigma[rows] = cam.noise_px / cam.focal_length_px * nominal_range_for(nominal_range_m, cam.id)  # σ ≈ σ_u·r/f
        covered[rows] = True
    if not np.all(covered):
        raise ValueError(f"planes_from_readings: camera {int(camera[~covered][0])} is not in the rig")
    return normals, offsets, sigma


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
