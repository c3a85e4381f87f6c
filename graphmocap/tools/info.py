"""Summary of a take (``graphmocap info``)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.model import Take

__all__ = ["take_info"]


def take_info(take: Take, path: str | None = None) -> dict:
    """Counts that describe a take: frames, rate, cameras, planes per frame, per-body coverage.

    Returns
    -------
    dict, JSON-serialisable.
    """
    obs = take.observations
    per_frame = (
        np.bincount(obs.frame, minlength=take.n_frames)[: take.n_frames] if len(obs) else np.zeros(take.n_frames)
    )
    cams = sorted({int(c) for c in np.unique(obs.camera)}) if len(obs) else []
    n_cams = len(take.rig) if take.rig is not None else len(cams)
    bodies = []
    for b in take.bodies:
        sel = np.isin(obs.marker, b.marker_ids)
        pb = np.bincount(obs.frame[sel], minlength=take.n_frames)[: take.n_frames]
        bodies.append(
            {
                "name": b.name,
                "markers": b.n_markers,
                "planes_per_frame_mean": float(pb.mean()) if take.n_frames else 0.0,
                "underdetermined_frames": int(np.sum(pb < 6)),
                "has_truth": b.name in take.truth,
            }
        )
    return {
        "path": path or take.meta.get("path"),
        "rate_hz": float(take.rate_hz),
        "frames": int(take.n_frames),
        "start_time": float(take.start_time),
        "duration_s": float(take.n_frames / take.rate_hz),
        "cameras": int(n_cams),
        "cameras_seen": len(cams),
        "planes": len(obs),
        "planes_per_frame_mean": float(per_frame.mean()) if take.n_frames else 0.0,
        "planes_per_frame_min": int(per_frame.min()) if take.n_frames else 0,
        "planes_per_frame_max": int(per_frame.max()) if take.n_frames else 0,
        "empty_frames": int(np.sum(per_frame == 0)),
        "bodies": bodies,
    }
