"""Speed benchmark of the baseline (called by ``graphmocap bench`` and benchmarks/bench_baseline.py).

The take is simulated in memory: a ring of linear cameras around a rigid body of ``markers`` markers that
translates and spins (several full turns); every camera sees every marker (``cameras × markers`` planes per
frame), 0.1 px reading noise.
"""

from __future__ import annotations

import numpy as np

from graphmocap.baseline.tracker import BaselineConfig, numba_available, track_baseline
from graphmocap.core.geometry import rotmat_to_quat, so3_exp
from graphmocap.core.metrics import summarize
from graphmocap.core.model import LinearCamera, Observations, Rig, RigidBody, Take

__all__ = ["bench_baseline", "ring_take"]


def ring_take(
    cameras: int = 12, markers: int = 6, frames: int = 20000, rng: np.random.Generator | None = None, rate_hz=250.0
) -> Take:
    """A simulated take: ``cameras`` linear cameras on a 3 m ring, one body of ``markers`` markers.

    Half of the cameras measure horizontal angles and half vertical ones (rotated 90° about the optical axis),
    at alternating heights, so the planes are well spread. Every camera sees every marker.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    pixels = 4096
    f = pixels / (2.0 * np.tan(np.radians(35.0)))
    cams = []
    for k in range(cameras):
        a = 2 * np.pi * k / cameras
        c = np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 1.0 + 1.2 * (k % 2)])
        z = np.array([0.0, 0.0, 1.2]) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        if (k // 2) % 2 == 1:
            x, y = y, -x
        cams.append(LinearCamera(k, c, np.stack([x, y, z], axis=1), f, pixels / 2.0, pixels, 0.1))
    pts = rng.uniform(-0.12, 0.12, (markers, 3))
    body = RigidBody("body", np.arange(markers), pts)
    t = np.arange(frames) / rate_hz
    pos = np.stack([0.4 * np.sin(0.9 * t), 0.3 * np.sin(0.6 * t + 1.0), 1.2 + 0.15 * np.sin(1.7 * t)], axis=1)
    rv = np.stack([0.4 * np.sin(1.3 * t), 0.2 * np.sin(0.7 * t), 2.0 * t], axis=1)  # 2 rad/s spin + wobble
    R = so3_exp(rv)
    world = np.einsum("fij,mj->fmi", R, pts) + pos[:, None, :]
    flat = world.reshape(-1, 3)
    cols = {k: [] for k in ("frame", "camera", "marker", "normal", "offset", "sigma")}
    fr = np.repeat(np.arange(frames), markers)
    mk = np.tile(np.arange(markers), frames)
    for cam in cams:
        u, _ = cam.reading_of(flat)
        n, d = cam.plane_of(u + cam.noise_px * rng.standard_normal(u.shape[0]))
        cols["frame"].append(fr)
        cols["camera"].append(np.full(fr.shape[0], cam.id))
        cols["marker"].append(mk)
        cols["normal"].append(n)
        cols["offset"].append(d)
        cols["sigma"].append(cam.plane_sigma(flat))
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.argsort(cat["frame"], kind="stable")
    cat = {k: v[order] for k, v in cat.items()}
    obs = Observations(
        cat["frame"], cat["frame"] / rate_hz, cat["camera"], cat["marker"], cat["normal"], cat["offset"], cat["sigma"]
    )
    truth = np.concatenate([pos, rotmat_to_quat(R)], axis=1)
    return Take(rate_hz, frames, 0.0, (body,), obs, Rig(tuple(cams)), {"body": truth}, {"scenario": "bench-ring"})


def bench_baseline(
    cameras: int = 12,
    markers: int = 6,
    frames: int = 20000,
    rng: np.random.Generator | None = None,
    config: BaselineConfig | None = None,
) -> dict:
    """Time :func:`track_baseline` (forward, default settings incl. the noise filter) on a simulated take.

    Returns
    -------
    dict with ``method`` (backend: ``numba`` or ``numpy``), ``planes_per_frame``, ``frames``,
    ``frames_per_second``, ``seconds``, ``ratio_to_10k`` (frames/s ÷ 10,000, the document's figure),
    ``mean_iterations`` (Newton iterations of the first solve), ``solved_fraction`` and
    ``rmse_translation_mm`` (against the simulated truth).
    """
    cfg = config or BaselineConfig()
    take = ring_take(cameras, markers, frames, rng)
    if numba_available() and cfg.backend != "numpy":
        track_baseline(ring_take(cameras, markers, 50, np.random.default_rng(1)), cfg)  # load / compile kernels
    res = track_baseline(take, cfg)
    tr = res.tracks["body"]
    fps = frames / res.seconds
    return {
        "method": res.info["backend"],
        "planes_per_frame": len(take.observations) / frames,
        "frames": frames,
        "frames_per_second": fps,
        "seconds": res.seconds,
        "ratio_to_10k": fps / 10000.0,
        "mean_iterations": float(np.mean(tr.extra["iterations_first_solve"])),
        "solved_fraction": float(np.mean(tr.status == "solved")),
        "rmse_translation_mm": float(summarize(tr, take.truth["body"])["rmse_translation_mm"]),
    }
