"""Camera-rig builders: the document's blocks of four linear cameras, an Optotrak-like bar, subsets.

World frame: ``z`` is up, metres. Every camera follows :class:`graphmocap.core.model.LinearCamera`
(optical axis +z, the sensor measures +x, the focal line is the camera's y axis).

A *block* is four linear cameras a few centimetres apart whose measuring directions are rotated by
0°, 45°, 90° and 135° about their optical axes, so that one block gives four differently oriented
planes per marker (the arrangement drawn in the document).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphmocap.core.model import LinearCamera, Rig

__all__ = [
    "BLOCK_ROLLS_DEG",
    "look_at_rotation",
    "focal_length_for_fov",
    "document_rig",
    "ring_rig",
    "optotrak_bar",
    "camera_blocks",
    "rig_subset",
    "rig_volume_center",
    "with_noise",
]

#: Rotation of the measuring direction about the optical axis for the four cameras of a block.
BLOCK_ROLLS_DEG = (0.0, 45.0, 90.0, 135.0)


def look_at_rotation(
    position: np.ndarray, target: np.ndarray, roll_rad: float = 0.0, up: Sequence[float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Camera → world rotation of a camera at ``position`` whose optical axis points at ``target``.

    With ``roll_rad = 0`` the measuring direction (camera +x) is horizontal (perpendicular to ``up``),
    so the focal line is as vertical as the viewing direction allows; ``roll_rad`` turns the
    measuring direction about the optical axis (π/2: measuring vertically).

    Parameters
    ----------
    position, target : (3,) world points (m)
    roll_rad : rotation of the measuring direction about the optical axis (rad)
    up : (3,) world up direction

    Returns
    -------
    (3, 3) rotation ``R`` with columns the camera x, y, z axes in world coordinates.
    """
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x0 = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x0) < 1e-9:  # looking straight up/down: any horizontal x will do
        x0 = np.cross(z, [1.0, 0.0, 0.0])
    x0 /= np.linalg.norm(x0)
    y0 = np.cross(z, x0)  # right-handed: x × y = z
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x = c * x0 + s * y0  # roll about the optical axis
    y = -s * x0 + c * y0
    return np.stack([x, y, z], axis=1)


def focal_length_for_fov(pixels: int, fov_deg: float) -> float:
    """Focal length (px) giving a full field of view ``fov_deg`` across ``pixels``: ``f = (P/2)/tan(fov/2)``."""
    return 0.5 * pixels / np.tan(0.5 * np.radians(fov_deg))


def _block(
    first_id: int,
    center: np.ndarray,
    target: np.ndarray,
    spacing: float,
    f: float,
    pixels: int,
    noise_px: float,
    max_range_m: float,
) -> list[LinearCamera]:
    """Four cameras on a 2×2 square of side ``spacing`` around ``center``, facing ``target``."""
    R_block = look_at_rotation(center, target)
    right, down = R_block[:, 0], R_block[:, 1]
    offsets = 0.5 * spacing * np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
    cams = []
    for k, (roll_deg, (a, b)) in enumerate(zip(BLOCK_ROLLS_DEG, offsets, strict=True)):
        pos = center + a * right + b * down
        cams.append(
            LinearCamera(
                id=first_id + k,
                position=pos,
                rotation=look_at_rotation(pos, target, np.radians(roll_deg)),
                focal_length_px=f,
                principal_point_px=0.5 * pixels,
                pixels=pixels,
                noise_px=noise_px,
                max_range_m=max_range_m,
            )
        )
    return cams


def document_rig(
    n_blocks: int = 10,
    radius: float = 2.5,
    *,
    center: Sequence[float] = (0.0, 0.0, 1.0),
    heights: Sequence[float] = (0.4, 2.2, 1.3),
    block_spacing: float = 0.15,
    pixels: int = 4096,
    fov_deg: float = 70.0,
    noise_px: float = 0.1,
    max_range_m: float = 6.0,
    azimuth_offset_deg: float = 0.0,
) -> Rig:
    """The document's arrangement: ``n_blocks`` blocks of four linear cameras around the volume.

    Blocks stand on a circle of horizontal ``radius`` around ``center``, evenly spread in azimuth,
    at heights cycling through ``heights`` (so that the planes are not all near-vertical or
    near-horizontal), every camera looking at ``center``. Camera IDs are ``4·block + k``.

    Parameters
    ----------
    n_blocks : number of blocks (10 blocks = 40 cameras, as in the document)
    radius : horizontal distance (m) of the blocks from ``center``
    center : (3,) volume centre (m), looked at by every camera
    heights : block heights above the floor (m), cycled
    block_spacing : side (m) of the 2×2 square holding a block's four cameras
    pixels, fov_deg : sensor length (px) and full field of view (deg); ``f = (P/2)/tan(fov/2)``
    noise_px : reading noise (px, 1σ)
    max_range_m : range limit along the optical axis (m)
    azimuth_offset_deg : azimuth of the first block (deg)
    """
    c = np.asarray(center, float)
    f = focal_length_for_fov(pixels, fov_deg)
    cams: list[LinearCamera] = []
    for b in range(n_blocks):
        az = np.radians(azimuth_offset_deg) + 2.0 * np.pi * b / n_blocks
        pos = np.array([c[0] + radius * np.cos(az), c[1] + radius * np.sin(az), heights[b % len(heights)]])
        cams += _block(4 * b, pos, c, block_spacing, f, pixels, noise_px, max_range_m)
    return Rig(tuple(cams))


def ring_rig(n_blocks: int = 3, radius: float = 2.5, **kwargs: object) -> Rig:
    """A smaller ring: ``n_blocks`` blocks of four (3 blocks = 12 cameras); see :func:`document_rig`."""
    kwargs.setdefault("heights", (1.8, 0.6, 1.2))
    kwargs.setdefault("azimuth_offset_deg", 90.0)
    return document_rig(n_blocks, radius, **kwargs)  # type: ignore[arg-type]


def optotrak_bar(
    *,
    beam_length: float = 1.0,
    height: float = 1.6,
    distance: float = 2.5,
    target_height: float = 1.0,
    pixels: int = 2048,
    fov_deg: float = 40.0,
    noise_px: float = 0.05,
    max_range_m: float = 6.0,
) -> Rig:
    """An Optotrak-like bar: three linear cameras on a horizontal beam along world x.

    The two end cameras (IDs 0 and 2) are toed in towards the volume centre and measure
    horizontally; the centre camera (ID 1) measures vertically. The volume centre is
    ``(0, distance, target_height)``; the beam sits at ``(0, 0, height)``.

    Parameters
    ----------
    beam_length : distance (m) between the end cameras
    height : beam height (m)
    distance : horizontal distance (m) from the beam to the volume centre
    target_height : height (m) of the volume centre
    pixels, fov_deg, noise_px, max_range_m : as in :func:`document_rig`
    """
    target = np.array([0.0, distance, target_height])
    f = focal_length_for_fov(pixels, fov_deg)
    specs = [(-0.5 * beam_length, 0.0), (0.0, np.pi / 2), (0.5 * beam_length, 0.0)]
    cams = []
    for i, (x, roll) in enumerate(specs):
        pos = np.array([x, 0.0, height])
        cams.append(
            LinearCamera(
                id=i,
                position=pos,
                rotation=look_at_rotation(pos, target, roll),
                focal_length_px=f,
                principal_point_px=0.5 * pixels,
                pixels=pixels,
                noise_px=noise_px,
                max_range_m=max_range_m,
            )
        )
    return Rig(tuple(cams))


def camera_blocks(rig: Rig, max_gap_m: float = 0.5) -> list[list[int]]:
    """Group cameras into blocks: cameras closer than ``max_gap_m`` (chained) share a block.

    Returns
    -------
    list of blocks, each a list of indices into ``rig.cameras`` in rig order; blocks ordered by
    their first camera.
    """
    pos = np.array([c.position for c in rig.cameras])
    n = len(pos)
    label = -np.ones(n, int)
    nb = 0
    for i in range(n):
        if label[i] >= 0:
            continue
        stack, label[i] = [i], nb
        while stack:  # flood fill over the "closer than max_gap_m" graph
            j = stack.pop()
            near = np.flatnonzero((np.linalg.norm(pos - pos[j], axis=1) < max_gap_m) & (label < 0))
            label[near] = nb
            stack += near.tolist()
        nb += 1
    return [np.flatnonzero(label == b).tolist() for b in range(nb)]


def rig_subset(rig: Rig, n: int, max_gap_m: float = 0.5) -> Rig:
    """The first ``n`` cameras of a spread-out ordering (for camera-count sweeps: 4, 8, 12, 20, 40).

    Blocks are visited in farthest-point order (each next block is the one farthest from the blocks
    already chosen), one camera per block per round; in round ``r`` block number ``b`` (in that
    order) contributes its camera ``(b + r) mod size``, so a small subset mixes measuring
    orientations as well as places. Subsets are nested: ``rig_subset(rig, 4)`` ⊂ ``rig_subset(rig, 8)``.
    """
    if not 1 <= n <= len(rig):
        raise ValueError(f"rig_subset: n must be in [1, {len(rig)}], got {n}")
    blocks = camera_blocks(rig, max_gap_m)
    centers = np.array([np.mean([rig.cameras[i].position for i in b], axis=0) for b in blocks])
    order = [0]
    dist = np.linalg.norm(centers - centers[0], axis=1)
    while len(order) < len(blocks):
        nxt = int(np.argmax(dist))
        order.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(centers - centers[nxt], axis=1))
    picked: list[int] = []
    rnd = 0
    while len(picked) < n:
        for pos_in_order, b in enumerate(order):
            members = blocks[b]
            if rnd < len(members):
                picked.append(members[(pos_in_order + rnd) % len(members)])
                if len(picked) == n:
                    break
        rnd += 1
    return Rig(tuple(rig.cameras[i] for i in picked))


def rig_volume_center(rig: Rig) -> np.ndarray:
    """(3,) least-squares point nearest to every camera's optical axis (m): the volume the rig watches.

    Minimises ``Σ_i ‖(I − z_i z_iᵀ)(x − c_i)‖²`` over ``x`` (``z_i`` optical axis, ``c_i`` centre).
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig.cameras:
        z = cam.rotation[:, 2]
        P = np.eye(3) - np.outer(z, z)  # projector onto the plane perpendicular to the axis
        A += P
        b += P @ cam.position
    return np.linalg.lstsq(A, b, rcond=None)[0]


def with_noise(rig: Rig, noise_px: float) -> Rig:
    """A copy of ``rig`` with every camera's reading noise set to ``noise_px``."""
    return Rig(
        tuple(
            LinearCamera(
                id=c.id,
                position=c.position,
                rotation=c.rotation,
                focal_length_px=c.focal_length_px,
                principal_point_px=c.principal_point_px,
                pixels=c.pixels,
                noise_px=float(noise_px),
                max_range_m=c.max_range_m,
            )
            for c in rig.cameras
        )
    )
