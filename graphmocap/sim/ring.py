"""A ring of linear cameras and direct plane generators on it: the takes of the benchmarks and unit tests.

Half of the cameras measure horizontal angles and half vertical ones (rotated 90° about the optical axis),
at alternating heights, so the planes are well spread. Planes are made exactly as a real system would:
``LinearCamera.reading_of`` → reading noise → ``LinearCamera.plane_of``. Unlike :func:`graphmocap.sim.simulate`
(scenarios: visibility models, dropouts, strobing, ...), these generators are small and direct:

* :func:`ring_take` — the speed benchmark's take (``graphmocap bench``): one body, every camera sees every
  marker (``cameras × markers`` planes per frame);
* :func:`observe_bodies` / :func:`simple_ring_take` — bodies along given poses with optional wrong IDs,
  dropouts, blackouts and equal-noise planes (the baseline and CRLB tests).
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat, so3_exp
from graphmocap.core.model import LinearCamera, Observations, Rig, RigidBody, Take

__all__ = ["ring_cameras", "random_body", "ring_motion", "observe_bodies", "simple_ring_take", "ring_take"]


def ring_cameras(n_cameras: int = 12, radius: float = 3.0, noise_px: float = 0.1, pixels: int = 4096) -> Rig:
    """``n_cameras`` linear cameras on a ring of ``radius`` (m) around ``(0, 0, 1.2)`` m, alternating height
    (1.0 / 2.2 m) and sensor orientation; 70° field of view."""
    f = pixels / (2.0 * np.tan(np.radians(35.0)))
    cams = []
    up = np.array([0.0, 0.0, 1.0])
    for k in range(n_cameras):
        a = 2 * np.pi * k / n_cameras
        c = np.array([radius * np.cos(a), radius * np.sin(a), 1.0 + 1.2 * (k % 2)])
        z = np.array([0.0, 0.0, 1.2]) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        if (k // 2) % 2 == 1:  # measure the other direction: rotate 90° about the optical axis
            x, y = y, -x
        R = np.stack([x, y, z], axis=1)
        cams.append(LinearCamera(k, c, R, f, pixels / 2.0, pixels, noise_px))
    return Rig(tuple(cams))


def random_body(
    rng: np.random.Generator, n_markers: int = 6, size: float = 0.15, name: str = "body", first_id: int = 0
) -> RigidBody:
    """A body of ``n_markers`` random, well spread markers (not coplanar) within ``±size`` (m)."""
    while True:
        pts = rng.uniform(-size, size, (n_markers, 3))
        s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
        if s[-1] > 0.3 * s[0]:
            break
    return RigidBody(name, np.arange(first_id, first_id + n_markers), pts)


def ring_motion(
    n_frames: int, rate_hz: float, turns: float = 1.5, center=(0.0, 0.0, 1.2), phase: float = 0.0
) -> np.ndarray:
    """(F, 7) smooth poses ``[t, q]``: a Lissajous translation and ``turns`` full turns plus wobble."""
    t = np.arange(n_frames) / rate_hz
    T = max(t[-1], 1e-9)
    pos = np.stack(
        [
            center[0] + 0.4 * np.sin(2 * np.pi * 0.3 * t + phase),
            center[1] + 0.3 * np.sin(2 * np.pi * 0.2 * t + 1.0 + phase),
            center[2] + 0.15 * np.sin(2 * np.pi * 0.5 * t + phase),
        ],
        axis=1,
    )
    yaw = 2 * np.pi * turns * t / T + phase
    wob = 0.4 * np.sin(2 * np.pi * 0.4 * t + phase)
    R = np.einsum(
        "fij,fjk->fik",
        so3_exp(np.stack([np.zeros_like(t), np.zeros_like(t), yaw], 1)),
        so3_exp(np.stack([wob, 0.5 * wob, np.zeros_like(t)], 1)),
    )
    return np.concatenate([pos, rotmat_to_quat(R)], axis=1)


def _observe_points(
    rig: Rig,
    flat: np.ndarray,
    fr: np.ndarray,
    mk: np.ndarray,
    rng: np.random.Generator,
    rows: dict[str, list],
    *,
    hidden: np.ndarray | None = None,
    noise_px: float | None = None,
    dropout: float = 0.0,
    offset_noise_m: float | None = None,
    every_camera_sees_all: bool = False,
) -> None:
    """Append every camera's planes of the world points ``flat`` (frames ``fr``, marker IDs ``mk``) to ``rows``."""
    for cam in rig.cameras:
        u, vis = cam.reading_of(flat)
        if every_camera_sees_all:
            vis = np.ones_like(vis)
        if hidden is not None:
            vis &= ~hidden
        if dropout > 0:
            vis &= rng.random(vis.shape[0]) >= dropout
        s_px = cam.noise_px if noise_px is None else noise_px
        nv = int(vis.sum())
        if offset_noise_m is None:
            nrm, off = cam.plane_of(u[vis] + s_px * rng.standard_normal(nv))
            sig = cam.plane_sigma(flat[vis], s_px)
        else:
            nrm, off = cam.plane_of(u[vis])
            off = off + offset_noise_m * rng.standard_normal(nv)
            sig = np.full(nv, offset_noise_m)
        rows["frame"].append(fr[vis])
        rows["camera"].append(np.full(nv, cam.id))
        rows["marker"].append(mk[vis])
        rows["normal"].append(nrm)
        rows["offset"].append(off)
        rows["sigma"].append(sig)
        rows["true"].append(mk[vis])


def _by_frame(rows: dict[str, list]) -> dict[str, np.ndarray]:
    """The rows concatenated and ordered by frame (stable: camera order kept within a frame)."""
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    order = np.argsort(cat["frame"], kind="stable")
    return {k: v[order] for k, v in cat.items()}


def _observations(cat: dict[str, np.ndarray], rate_hz: float) -> Observations:
    return Observations(
        cat["frame"], cat["frame"] / rate_hz, cat["camera"], cat["marker"], cat["normal"], cat["offset"], cat["sigma"]
    )


def _new_rows() -> dict[str, list]:
    return {k: [] for k in ("frame", "camera", "marker", "normal", "offset", "sigma", "true")}


def observe_bodies(
    rig: Rig,
    bodies: list[RigidBody],
    truths: list[np.ndarray],
    rate_hz: float,
    rng: np.random.Generator,
    noise_px: float | None = None,
    wrong_id_fraction: float = 0.0,
    dropout: float = 0.0,
    blackout: list[tuple[int, int, int]] | None = None,
    offset_noise_m: float | None = None,
) -> Take:
    """Plane observations of ``bodies`` moving along ``truths`` ((F, 7) each), planes measured at frame times.

    Parameters
    ----------
    noise_px : reading noise (px); default: each camera's ``noise_px``
    wrong_id_fraction : fraction of rows whose reported marker ID is replaced by another marker of the same body
    dropout : probability of losing each (camera, marker) observation
    blackout : list of (body index, first frame, stop frame): the body's markers unseen there
    offset_noise_m : if given, readings are exact and every plane offset gets Gaussian noise of this std
        (equal-noise planes: ``d ← d + σ·N(0, 1)``, i.e. the plane is shifted along its normal)

    Returns
    -------
    Take with ``meta['wrong_id_rows']`` (rows relabelled) and ``meta['true_marker']`` (true ID per row).
    """
    n_frames = truths[0].shape[0]
    rows = _new_rows()
    for bi, (body, truth) in enumerate(zip(bodies, truths, strict=True)):
        R = quat_to_rotmat(truth[:, 3:])
        world = np.einsum("fij,mj->fmi", R, body.points) + truth[:, None, :3]  # (F, M, 3)
        flat = world.reshape(-1, 3)
        fr = np.repeat(np.arange(n_frames), body.n_markers)
        mk = np.tile(body.marker_ids, n_frames)
        hidden = np.zeros(flat.shape[0], bool)
        for b_i, a, b in blackout or []:
            if b_i == bi:
                hidden |= (fr >= a) & (fr < b)
        _observe_points(
            rig,
            flat,
            fr,
            mk,
            rng,
            rows,
            hidden=hidden,
            noise_px=noise_px,
            dropout=dropout,
            offset_noise_m=offset_noise_m,
        )
    cat = _by_frame(rows)
    wrong = np.zeros(len(cat["frame"]), bool)
    if wrong_id_fraction > 0:
        by_marker = {int(m): b for b in bodies for m in b.marker_ids}
        wrong = rng.random(len(cat["frame"])) < wrong_id_fraction
        for i in np.flatnonzero(wrong):
            ids = by_marker[int(cat["marker"][i])].marker_ids
            others = ids[ids != cat["marker"][i]]
            cat["marker"][i] = rng.choice(others)
    meta = {"wrong_id_rows": np.flatnonzero(wrong), "true_marker": cat["true"]}
    truth_of = {b.name: t for b, t in zip(bodies, truths, strict=True)}
    return Take(rate_hz, n_frames, 0.0, tuple(bodies), _observations(cat, rate_hz), rig, truth_of, meta)


def simple_ring_take(
    rng: np.random.Generator,
    n_frames: int = 200,
    n_cameras: int = 12,
    n_markers: int = 6,
    noise_px: float = 0.0,
    rate_hz: float = 250.0,
    turns: float = 1.5,
    **kw,
) -> Take:
    """One random body on :func:`ring_cameras`, smooth motion with ``turns`` full turns (``kw``: see
    :func:`observe_bodies`)."""
    rig = ring_cameras(n_cameras, noise_px=noise_px)
    body = random_body(rng, n_markers)
    truth = ring_motion(n_frames, rate_hz, turns)
    return observe_bodies(rig, [body], [truth], rate_hz, rng, noise_px=noise_px, **kw)


def ring_take(
    cameras: int = 12, markers: int = 6, frames: int = 20000, rng: np.random.Generator | None = None, rate_hz=250.0
) -> Take:
    """The speed benchmark's take: ``cameras`` linear cameras on a 3 m ring, one body of ``markers`` markers.

    The body (markers uniform in ±0.12 m) translates and spins at 2 rad/s with a wobble (several full
    turns); every camera sees every marker, 0.1 px reading noise.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    rig = ring_cameras(cameras)
    pts = rng.uniform(-0.12, 0.12, (markers, 3))
    body = RigidBody("body", np.arange(markers), pts)
    t = np.arange(frames) / rate_hz
    pos = np.stack([0.4 * np.sin(0.9 * t), 0.3 * np.sin(0.6 * t + 1.0), 1.2 + 0.15 * np.sin(1.7 * t)], axis=1)
    rv = np.stack([0.4 * np.sin(1.3 * t), 0.2 * np.sin(0.7 * t), 2.0 * t], axis=1)  # 2 rad/s spin + wobble
    R = so3_exp(rv)
    world = np.einsum("fij,mj->fmi", R, pts) + pos[:, None, :]
    rows = _new_rows()
    fr = np.repeat(np.arange(frames), markers)
    mk = np.tile(np.arange(markers), frames)
    _observe_points(rig, world.reshape(-1, 3), fr, mk, rng, rows, every_camera_sees_all=True)
    truth = np.concatenate([pos, rotmat_to_quat(R)], axis=1)
    obs = _observations(_by_frame(rows), rate_hz)
    return Take(rate_hz, frames, 0.0, (body,), obs, rig, {"body": truth}, {"scenario": "bench-ring"})
