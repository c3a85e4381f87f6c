"""Raw sensor readings of simulated planes (for takes written in the raw-readings form)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.model import Rig

__all__ = ["readings_from_planes"]


def readings_from_planes(rig: Rig, camera: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The readings ``u`` (px) whose planes have the world normals ``normal``.

    Inverts :meth:`LinearCamera.plane_of`: the camera-frame normal ``n_c = Rᵀn`` is parallel to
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
