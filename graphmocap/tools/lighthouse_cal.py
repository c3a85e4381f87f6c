"""Lighthouse factory calibration as an outer loop around any tracking method, and angle residuals.

The curve, gibbous and ogee terms bend a sweep's surface of constant angle away from a plane
(:mod:`graphmocap.core.lighthouse`). Every tracker here takes planes, so the bending enters as a correction
``δ(q̂)`` of the measured angle, evaluated at the current estimate ``q̂`` of the photodiode's position:

1. pass 0 tracks on the base planes (phase and tilt, exact; no estimate needed);
2. pass ``i`` puts every photodiode where pass ``i − 1``'s track has it at the hit's own time (the pose
   of its frame and of the next, interpolated linearly in time), computes ``δ`` there, re-derives the
   planes from ``θ − δ`` (and their sigmas from the range), and tracks again with the same method;
3. until the largest change of ``δ`` is below ``tol_rad`` or ``max_passes`` passes ran.

Each method is corrected from its own previous solution (the baseline from the baseline's, ...). The
recording's reference poses are never used. The loop makes every method an offline one (a pass sees the
previous pass's whole track); the fixed-lag numbers it reports are those of the lagged output of the
last pass.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.lighthouse import FactoryCal, LighthouseCamera, is_lighthouse, reproject_angle
from graphmocap.core.model import Observations, Take
from graphmocap.core.readings import nominal_range_for
from graphmocap.core.result import TrackResult

__all__ = [
    "CALIBRATION_MODES",
    "has_lighthouse",
    "needs_correction",
    "marker_positions",
    "lighthouse_planes",
    "track_calibrated",
    "angle_residuals",
    "one_station_frames",
]

#: ``full``: the outer loop; ``base``: phase and tilt only (one pass); ``ideal``: no calibration term at all.
CALIBRATION_MODES = ("full", "base", "ideal")


def has_lighthouse(take: Take) -> bool:
    """The take's rig has Lighthouse cameras and its observations carry the raw angles."""
    return take.rig is not None and take.observations.reading is not None and any(map(is_lighthouse, take.rig.cameras))


def needs_correction(take: Take) -> bool:
    """Some Lighthouse camera of the take has a non-planar calibration term (curve, gibbous, ogee)."""
    if not has_lighthouse(take):
        return False
    return any(
        is_lighthouse(c) and not FactoryCal(**{**c.fcal.as_dict(), "phase": 0.0, "tilt": 0.0}).is_zero
        for c in take.rig.cameras
    )


def marker_positions(take: Take, result: TrackResult) -> np.ndarray:
    """(N, 3) world position of each observation row's reported marker at the row's time, from ``result``.

    The marker is placed with the poses of the row's frame ``k`` and of ``k + 1`` and interpolated linearly
    by ``w = (t − t_k)·rate`` (clipped to [0, 1]); a failed frame borrows the nearest frame with a pose.
    Rows of a body without any pose get NaN.
    """
    obs = take.observations
    out = np.full((len(obs), 3), np.nan)
    for body in take.bodies:
        tr = result.tracks.get(body.name)
        if tr is None:
            continue
        rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
        good = np.flatnonzero(
            tr.valid & np.all(np.isfinite(tr.position), axis=1) & np.all(np.isfinite(tr.quat), axis=1)
        )
        if rows.size == 0 or good.size == 0:
            continue
        # nearest frame with a pose, for every frame
        pos_in = np.clip(np.searchsorted(good, np.arange(take.n_frames)), 0, good.size - 1)
        prev = good[np.maximum(pos_in - 1, 0)]
        near = np.where(
            np.abs(good[pos_in] - np.arange(take.n_frames)) <= np.abs(prev - np.arange(take.n_frames)),
            good[pos_in],
            prev,
        )
        Rs = quat_to_rotmat(tr.quat[near])  # (F, 3, 3) per frame, from its nearest posed frame
        ts = tr.position[near]
        k = obs.frame[rows]
        k1 = np.minimum(k + 1, take.n_frames - 1)
        pts = body.points[body.index_of(obs.marker[rows])]
        p0 = np.einsum("nab,nb->na", Rs[k], pts) + ts[k]  # p = R X + t at frame k
        p1 = np.einsum("nab,nb->na", Rs[k1], pts) + ts[k1]
        w = np.clip((obs.time[rows] - take.frame_times[k]) * take.rate_hz, 0.0, 1.0)
        out[rows] = p0 + w[:, None] * (p1 - p0)  # linear in time between the two frames
    return out


def lighthouse_planes(
    take: Take, positions: np.ndarray | None, mode: str = "full", nominal_range_m: float | None = None
) -> tuple[Take, np.ndarray]:
    """The take with the planes of its Lighthouse rows re-derived from the angles.

    Parameters
    ----------
    take : a take with Lighthouse cameras and raw angles
    positions : (N, 3) estimated world positions of each row's photodiode (NaN: unknown), or None
    mode : ``full`` (``θ − δ(q̂)`` where a position is known, the base plane elsewhere), ``base`` or ``ideal``
    nominal_range_m : range for the sigma of rows without a position (default: the rig's 3 m)

    Returns
    -------
    take : the same take with new normals, offsets and sigmas (other cameras' rows unchanged)
    correction : (N,) the ``δ`` applied (rad; 0 where none)
    """
    if mode not in CALIBRATION_MODES:
        raise ValueError(f"lighthouse calibration must be one of {', '.join(CALIBRATION_MODES)}, got {mode!r}")
    obs = take.observations
    normal, offset, sigma = obs.normal.copy(), obs.offset.copy(), obs.sigma.copy()
    corr = np.zeros(len(obs))
    for cam in take.rig.cameras:
        if not is_lighthouse(cam):
            continue
        rows = np.flatnonzero(obs.camera == cam.id)
        if rows.size == 0:
            continue
        use = cam if mode != "ideal" else _ideal(cam)
        p = None if positions is None else positions[rows]
        known = np.zeros(rows.size, bool) if p is None else np.all(np.isfinite(p), axis=1)
        if mode == "full" and known.any():
            corr[rows[known]] = cam.correction(p[known])
        n, d = use.plane_of(obs.reading[rows], corr[rows])
        normal[rows], offset[rows] = n, d
        sig = np.full(rows.size, cam.reading_sigma(nominal_range_for(nominal_range_m, cam.id)))
        if known.any():
            sig[known] = np.maximum(cam.plane_sigma(p[known]), 1e-12)
        sigma[rows] = sig
    new_obs = Observations(obs.frame, obs.time, obs.camera, obs.marker, normal, offset, sigma, obs.reading)
    return Take(
        take.rate_hz, take.n_frames, take.start_time, take.bodies, new_obs, take.rig, take.truth, take.meta
    ), corr


def _ideal(cam: LighthouseCamera) -> LighthouseCamera:
    return LighthouseCamera(
        cam.id,
        cam.position,
        cam.rotation,
        cam.generation,
        cam.axis,
        cam.station,
        FactoryCal(),
        cam.noise_rad,
        cam.max_range_m,
        cam.fov_rad,
    )


def track_calibrated(
    take: Take,
    run: Callable[[Take], TrackResult],
    *,
    mode: str = "full",
    max_passes: int = 4,
    tol_rad: float = 1e-6,
) -> TrackResult:
    """Track ``take`` with ``run`` (a take → result callable) inside the calibration loop (module docstring).

    Returns
    -------
    TrackResult of the last pass; ``seconds`` is the wall-clock time of all passes, and
    ``info["lighthouse_calibration"]`` holds ``mode``, ``passes`` and the largest change of ``δ`` per pass
    (``max_change_rad``; pass 1's is its largest ``δ``).
    """
    t0 = _time.perf_counter()
    if mode == "ideal":
        cur, _ = lighthouse_planes(take, None, "ideal")
    else:
        cur, _ = lighthouse_planes(take, None, "base")
    res = run(cur)
    changes: list[float] = []
    passes = 1
    if mode == "full":
        prev = np.zeros(len(take.observations))
        while passes < max_passes + 1:
            pos = marker_positions(take, res)
            cur, corr = lighthouse_planes(take, pos, "full")
            change = float(np.max(np.abs(corr - prev))) if corr.size else 0.0
            changes.append(change)
            prev = corr
            res = run(cur)
            passes += 1
            if change < tol_rad:
                break
    res.seconds = _time.perf_counter() - t0
    res.info = dict(res.info)
    res.info["lighthouse_calibration"] = {"mode": mode, "passes": passes, "max_change_rad": changes}
    res.info["lighthouse_one_station_frames"] = one_station_frames(take)
    return res


def one_station_frames(take: Take) -> dict[str, int]:
    """Per body, the frames whose planes (6 or more) all come from one station: nearly degenerate in depth for
    LH2 (all planes pass through one centre; only the body's own size fixes the range)."""
    obs = take.observations
    st_of = {c.id: getattr(c, "station", c.id) for c in take.rig.cameras}
    station = np.array([st_of.get(int(c), -1) for c in obs.camera], np.int64)
    out = {}
    for body in take.bodies:
        rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
        fr, st = obs.frame[rows], station[rows]
        n = np.bincount(fr, minlength=take.n_frames)
        lo = np.full(take.n_frames, np.iinfo(np.int64).max)
        hi = np.full(take.n_frames, -1)
        np.minimum.at(lo, fr, st)
        np.maximum.at(hi, fr, st)
        out[body.name] = int(np.sum((n >= 6) & (lo == hi)))
    return out


def angle_residuals(take: Take, result: TrackResult, *, calibrated: bool = True) -> dict[int, dict]:
    """Measured − predicted angle per station at ``result``'s photodiode positions (at each hit's time).

    ``calibrated``: predict with the full factory model (else the ideal planes: the bias the model removes).

    Returns
    -------
    ``{station: {"rms_mrad", "median_mrad" (median of |r|), "hits"}}`` over the rows with a position.
    """
    obs = take.observations
    pos = marker_positions(take, result)
    per: dict[int, list[np.ndarray]] = {}
    for cam in take.rig.cameras:
        if not is_lighthouse(cam):
            continue
        rows = np.flatnonzero((obs.camera == cam.id) & np.all(np.isfinite(pos), axis=1))
        if rows.size == 0:
            continue
        q = cam.to_camera(pos[rows])
        cal = cam.fcal if calibrated else FactoryCal()
        r = obs.reading[rows] - reproject_angle(q, cam.generation, cam.axis, cal)
        per.setdefault(cam.station, []).append((r + np.pi) % (2 * np.pi) - np.pi)
    out = {}
    for st, parts in sorted(per.items()):
        r = np.concatenate(parts)
        out[st] = {
            "rms_mrad": float(np.sqrt(np.mean(r * r)) * 1e3),  # √(Σr²/n)
            "median_mrad": float(np.median(np.abs(r)) * 1e3),
            "hits": int(r.size),
        }
    return out
