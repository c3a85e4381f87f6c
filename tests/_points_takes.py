"""Small marker takes for the points tests (built in memory: ring cameras, chosen visibility)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.model import Observations, RigidBody, Take
from graphmocap.sim.ring import ring_cameras


def marker_take(
    traj: np.ndarray,
    *,
    rate_hz: float = 200.0,
    noise_px: float = 0.0,
    sigma_m: float | None = None,
    visible: np.ndarray | None = None,
    strobe_offsets_s: np.ndarray | None = None,
    traj_fn=None,
    rng: np.random.Generator | None = None,
    n_cameras: int = 8,
    wrong: list[tuple[int, int, int, int]] = (),
    body_truth: bool = False,
) -> Take:
    """A take of M markers following ``traj`` (F, M, 3) seen by a ring of ``n_cameras`` cameras.

    ``visible`` (F, M, C) bool picks the planes; ``strobe_offsets_s`` (M,) measures marker ``m`` at
    ``t_k + o_m`` (``traj_fn(t) -> (M, 3)`` gives the positions at those times); ``wrong`` lists
    ``(frame, camera, true_marker, reported_marker)`` planes relabelled. With ``body_truth`` the markers are one
    body "pts" with translation-only truth (only valid when the markers move rigidly together).
    """
    F, M, _ = traj.shape
    rig = ring_cameras(n_cameras, noise_px=max(noise_px, 1e-12))
    rng = rng or np.random.default_rng(0)
    T = np.arange(F) / rate_hz
    rows = {k: [] for k in ("frame", "time", "camera", "marker", "normal", "offset", "sigma")}
    wrong_map = {(f, c, m): r for f, c, m, r in wrong}
    wrong_rows = []
    for f in range(F):
        for m in range(M):
            tau = T[f] + (0.0 if strobe_offsets_s is None else strobe_offsets_s[m])
            p = traj[f, m] if strobe_offsets_s is None else traj_fn(tau)[m]
            for cam in rig.cameras:
                if visible is not None and not visible[f, m, cam.id]:
                    continue
                u, vis = cam.reading_of(p[None])
                if not vis[0]:
                    continue
                u = u + (noise_px * rng.standard_normal(1) if noise_px > 0 else 0.0)
                n, d = cam.plane_of(u)
                sig = float(cam.plane_sigma(p[None], noise_px)[0]) if sigma_m is None else sigma_m
                rep = wrong_map.get((f, cam.id, m + 1), m + 1)
                if rep != m + 1:
                    wrong_rows.append(len(rows["frame"]))
                rows["frame"].append(f)
                rows["time"].append(tau)
                rows["camera"].append(cam.id)
                rows["marker"].append(rep)
                rows["normal"].append(n[0])
                rows["offset"].append(d[0])
                rows["sigma"].append(sig if sig > 0 else 1e-4)
    obs = Observations(
        np.array(rows["frame"]),
        np.array(rows["time"]),
        np.array(rows["camera"]),
        np.array(rows["marker"]),
        np.array(rows["normal"]).reshape(-1, 3),
        np.array(rows["offset"]),
        np.array(rows["sigma"]),
    )
    bodies: tuple = ()
    truth: dict = {}
    if body_truth:
        X = traj[0] - traj[0].mean(0)
        bodies = (RigidBody("pts", np.arange(1, M + 1), X),)
        t = traj[:, 0] - X[0]
        truth = {"pts": np.concatenate([t, np.tile([0.0, 0.0, 0.0, 1.0], (F, 1))], 1)}
    return Take(rate_hz, F, 0.0, bodies, obs, rig, truth, {"wrong_id_rows": wrong_rows})


def smooth_traj(F: int, M: int, rate_hz: float = 200.0, seed: int = 0) -> np.ndarray:
    """(F, M, 3) smooth independent marker paths near the ring centre (0, 0, 1.2) m."""
    rng = np.random.default_rng(seed)
    t = np.arange(F) / rate_hz
    out = np.empty((F, M, 3))
    for m in range(M):
        c = np.array([0.0, 0.0, 1.2]) + rng.uniform(-0.2, 0.2, 3)
        a = rng.uniform(0.05, 0.15, 3)
        w = rng.uniform(0.5, 2.0, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        out[:, m] = c + a * np.sin(2 * np.pi * w * t[:, None] + ph)
    return out


def rigid_traj(F: int, M: int = 3, rate_hz: float = 200.0, seed: int = 0) -> np.ndarray:
    """(F, M, 3) markers translating together (fixed offsets of 3–5 cm): valid for ``body_truth``."""
    base = smooth_traj(F, 1, rate_hz, seed)
    offs = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.04, 0.01], [0.03, 0.03, -0.02]])[:M]
    return base + offs[None]
