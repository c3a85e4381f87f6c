"""Lighthouse station refinement: one pose per base station, estimated jointly with a body's poses over a take.

Graph (GTSAM)
-------------
* per frame ``k`` from the first to the last frame with hits: the body pose ``x_k`` and velocity ``v_k``,
  WNOA motion priors between consecutive frames (``gtsam.WnoaMotionFactorPose3``);
* per station ``s`` that is not fixed: its pose ``s_s`` (station → world). The sweeps of a station (the
  cameras with that ``station`` key in rig.yaml) share it: LH2's two planes, LH1's two rotors;
* per frame: :func:`graphmocap.factors.lighthouse_station.StationPlaneFrameFactor`, every hit at its own
  time (between the poses of its frame and the next), robust kernel on the plane sigma.

Factory terms held fixed
------------------------
The factory terms (phase, tilt, curve, gibbous, ogee) stay as they are. Phase and tilt make the plane exact;
curve, gibbous and ogee bend it, and that bending ``δ`` is evaluated at the current estimate of each photodiode
in the current station frame — as the tracker does (:mod:`graphmocap.tools.lighthouse_cal`). ``δ`` and the
plane sigmas are held fixed during one Levenberg–Marquardt solve and re-evaluated between solves (*rounds*).

Robust kernels
--------------
The initial station poses can be centimetres off, i.e. the angles 5–20 mrad (10–40 σ) off: a narrow kernel
would discard nearly every hit at the start. The rounds run a schedule from wide to narrow (default Cauchy
at 30 σ, 10 σ, then 2.3849 σ — GTSAM's default — until ``δ`` and the poses settle).

Gauge
-----
The stations in ``fix`` (default: the lowest station index) are constants and fix the frame; the scale comes
from the body's geometry. A station with fewer than ``min_hits`` hits is held fixed too (listed with the
reason). The free stations have no prior by default (``station_prior`` adds one at the initial pose: it keeps a
barely seen station from making the system singular, at the price of a pull towards the initial rig).

All quantities SI (m, rad).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import S, V, X

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.lighthouse import LighthouseCamera, base_normal, is_lighthouse, reproject_angle
from graphmocap.core.model import Rig, RigidBody, Take
from graphmocap.factors.lighthouse_station import StationPlaneFrameFactor

__all__ = [
    "DEFAULT_SCHEDULE",
    "StationCorrection",
    "StationRefinement",
    "station_poses",
    "rig_with_station_poses",
    "fill_poses",
    "refine_stations",
    "station_residuals",
    "rest_frames",
]

#: Robust kernels of the rounds, wide to narrow: ``(kernel, threshold in σ)``; the last one repeats.
DEFAULT_SCHEDULE: tuple[tuple[str, float], ...] = (("cauchy", 30.0), ("cauchy", 10.0), ("cauchy", 2.3849))


def station_poses(rig: Rig) -> dict[int, gtsam.Pose3]:
    """Station index → its pose (station → world) from the rig's Lighthouse cameras.

    Raises
    ------
    ValueError
        The sweeps of one station have different poses (they must share one), or the rig has no Lighthouse camera.
    """
    out: dict[int, gtsam.Pose3] = {}
    for cam in rig.cameras:
        if not is_lighthouse(cam):
            continue
        pose = gtsam.Pose3(gtsam.Rot3(cam.rotation), cam.position)
        if cam.station in out:
            if not out[cam.station].equals(pose, 1e-9):
                raise ValueError(f"station {cam.station}: its sweeps (camera {cam.id}, ...) have different poses")
        else:
            out[cam.station] = pose
    if not out:
        raise ValueError("station refinement: the rig has no Lighthouse cameras")
    return out


def rig_with_station_poses(rig: Rig, poses: dict[int, gtsam.Pose3]) -> Rig:
    """``rig`` with every Lighthouse camera of a station in ``poses`` moved to that pose (other cameras kept)."""
    cams = []
    for cam in rig.cameras:
        if is_lighthouse(cam) and cam.station in poses:
            p = poses[cam.station]
            cam = replace(cam, position=np.array(p.translation()), rotation=p.rotation().matrix())
        cams.append(cam)
    return Rig(tuple(cams))


def fill_poses(poses: np.ndarray) -> np.ndarray:
    """(F, 7) poses with every NaN row replaced by the nearest valid row (the tracker's failed frames).

    Raises
    ------
    ValueError
        No valid row.
    """
    poses = np.asarray(poses, float)
    ok = np.flatnonzero(np.all(np.isfinite(poses), axis=1))
    if ok.size == 0:
        raise ValueError("station refinement: the initial track has no pose")
    k = np.arange(poses.shape[0])
    i = np.clip(np.searchsorted(ok, k), 0, ok.size - 1)
    prev = ok[np.maximum(i - 1, 0)]
    near = np.where(np.abs(ok[i] - k) <= np.abs(prev - k), ok[i], prev)
    return poses[near]


@dataclass
class StationCorrection:
    """One station's outcome.

    Attributes
    ----------
    station : index; cameras : its sweeps' camera IDs; hits : hits of the take used
    refined : whether its pose was a variable; reason : why not
    d_position : (3,) m, correction of the station centre (world frame)
    d_rotation : (3,) rad, rotation vector of ``R₀ᵀR₁`` (station frame)
    std : (6,) std of the pose ``[ω (rad), v (m)]`` in the station frame (NaN: not refined / not computed)
    rms_before, rms_after : angle residual RMS (mrad), full factory model, every hit (outliers included)
    median_before, median_after : median |angle residual| (mrad)
    """

    station: int
    cameras: list[int]
    hits: int
    refined: bool
    reason: str = ""
    d_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    d_rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    std: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    rms_before: float = float("nan")
    rms_after: float = float("nan")
    median_before: float = float("nan")
    median_after: float = float("nan")

    def to_json(self) -> dict:
        return {
            "station": self.station,
            "cameras": self.cameras,
            "hits": self.hits,
            "refined": self.refined,
            "reason": self.reason,
            "d_position_m": self.d_position.tolist(),
            "d_rotation_rad": self.d_rotation.tolist(),
            "std": self.std.tolist(),
            "rms_before_mrad": self.rms_before,
            "rms_after_mrad": self.rms_after,
            "median_before_mrad": self.median_before,
            "median_after_mrad": self.median_after,
        }


@dataclass
class StationRefinement:
    """The refined rig, per-station corrections with std, residuals before/after, the refined track."""

    rig: Rig
    stations: list[StationCorrection]
    poses: np.ndarray  # (n_frames, 7) refined body poses [t, q]; NaN outside the refined frames
    frames_used: int
    rounds: list[dict]
    seconds: float
    gauge: str
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "stations": [s.to_json() for s in self.stations],
            "frames_used": self.frames_used,
            "rounds": self.rounds,
            "seconds": self.seconds,
            "gauge": self.gauge,
            "warnings": self.warnings,
        }

    def lines(self) -> list[str]:
        out = [f"gauge: {self.gauge}; {self.frames_used} frames, {len(self.rounds)} rounds, {self.seconds:.1f} s"]
        out.append("station  hits   |dc| mm  |dR| mrad  residual RMS / median mrad before -> after  std c mm / R mrad")
        for s in self.stations:
            head = f"{s.station:7d}  {s.hits:5d}  "
            res = (
                f"{s.rms_before:.3f} / {s.median_before:.3f} -> {s.rms_after:.3f} / {s.median_after:.3f}"
                if np.isfinite(s.rms_after)
                else "-"
            )
            if not s.refined:
                out.append(head + f"not refined: {s.reason}; residual {res}")
                continue
            out.append(
                head + f"{np.linalg.norm(s.d_position) * 1e3:7.2f}  {np.linalg.norm(s.d_rotation) * 1e3:8.3f}  "
                f"{res}  {np.max(s.std[3:]) * 1e3:.3g} / {np.max(s.std[:3]) * 1e3:.3g}"
            )
        out += [f"warning: {w}" for w in self.warnings]
        return out


def _positions(poses: np.ndarray, k: np.ndarray, w: np.ndarray, Xb: np.ndarray) -> np.ndarray:
    """(N, 3) world photodiode positions ``(1 − w) T_k X + w T_(k+1) X`` from (F, 7) poses."""
    R = quat_to_rotmat(poses[:, 3:])
    k1 = np.minimum(k + 1, poses.shape[0] - 1)
    p0 = np.einsum("nab,nb->na", R[k], Xb) + poses[k, :3]
    p1 = np.einsum("nab,nb->na", R[k1], Xb) + poses[k1, :3]
    return p0 + w[:, None] * (p1 - p0)


def _values_poses(values: gtsam.Values, frames: np.ndarray, n_frames: int) -> np.ndarray:
    out = np.full((n_frames, 7), np.nan)
    for k in frames.tolist():
        p = values.atPose3(X(k))
        q = p.rotation().toQuaternion()
        out[k] = [*p.translation(), q.x(), q.y(), q.z(), q.w()]
    return out


def _residuals(
    cams: list[LighthouseCamera], cam_j: np.ndarray, u: np.ndarray, p: np.ndarray, spose: dict[int, gtsam.Pose3]
) -> np.ndarray:
    """(N,) measured − predicted angle (rad, full factory model) at world positions ``p`` with station poses."""
    r = np.full(u.shape, np.nan)
    for j, cam in enumerate(cams):
        m = cam_j == j
        if not m.any():
            continue
        sp = spose[cam.station]
        q = (p[m] - sp.translation()) @ sp.rotation().matrix()  # q = Rᵀ(p − c)
        r[m] = u[m] - reproject_angle(q, cam.generation, cam.axis, cam.fcal)
    return (r + np.pi) % (2 * np.pi) - np.pi


def _station_stats(r: np.ndarray, st_row: np.ndarray, station: int) -> tuple[float, float]:
    x = r[(st_row == station) & np.isfinite(r)]
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(x * x)) * 1e3), float(np.median(np.abs(x)) * 1e3)  # √(Σr²/n), mrad


def refine_stations(
    take: Take,
    body: RigidBody,
    initial_poses: np.ndarray,
    *,
    fix: Sequence[int] | None = None,
    schedule: Sequence[tuple[str, float]] = DEFAULT_SCHEDULE,
    max_rounds: int = 8,
    tol_rad: float = 1e-6,
    tol_m: float = 1e-6,
    q_rotation: float = 1e2,
    q_translation: float = 1e1,
    min_hits: int = 50,
    max_iterations: int = 50,
    covariances: bool = True,
    station_prior: float | None = None,
) -> StationRefinement:
    """Refine the poses of a take's Lighthouse stations (see the module docstring).

    Parameters
    ----------
    take : a Lighthouse take with raw angles (``observations.reading``) and its (initial) rig
    body : the tracked body (its photodiodes)
    initial_poses : (n_frames, 7) initial body poses ``[tx, ty, tz, qx, qy, qz, qw]`` (NaN rows: filled from
        the nearest valid frame), e.g. a batch track with the initial rig
    fix : station indices held fixed (the gauge); default the lowest station of the rig
    schedule : ``(kernel, threshold σ)`` per round, wide to narrow; the last repeats
    max_rounds : rounds at most (at least ``len(schedule)``)
    tol_rad, tol_m : stop once a round under the last kernel changes ``δ`` by less than ``tol_rad`` and every
        station by less than ``tol_m`` (and its rotation by less than ``tol_rad``)
    q_rotation, q_translation : WNOA PSDs ((rad/s²)²/Hz, (m/s²)²/Hz) between frames
    min_hits : a station with fewer hits is not refined
    max_iterations : Levenberg–Marquardt iterations per round
    covariances : compute the stations' std (GTSAM marginals at the solution)
    station_prior : sigma (rad and m) of an optional prior on each free station at its initial pose (None: none)

    Raises
    ------
    ValueError
        No raw angles, no Lighthouse camera, an unknown fixed station, fewer than 2 frames with hits, every
        station fixed.
    """
    t_start = time.perf_counter()
    obs = take.observations
    if obs.reading is None or take.rig is None:
        raise ValueError("station refinement needs a Lighthouse take with raw angles (observations.csv column u)")
    spose0 = station_poses(take.rig)
    cams = [c for c in take.rig.cameras if is_lighthouse(c)]
    j_of = {c.id: j for j, c in enumerate(cams)}
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids) & np.isin(obs.camera, list(j_of)))
    if rows.size == 0:
        raise ValueError(f"station refinement: body {body.name!r} has no Lighthouse hits")
    fixed = {min(spose0)} if fix is None else {int(s) for s in fix}
    unknown = sorted(fixed - set(spose0))
    if unknown:
        raise ValueError(f"station refinement: fixed station(s) {unknown} not in the rig (stations {sorted(spose0)})")
    cam_j = np.array([j_of[int(c)] for c in obs.camera[rows]], np.int64)
    st_row = np.array([cams[j].station for j in cam_j], np.int64)
    hits = {s: int(np.sum(st_row == s)) for s in spose0}
    reason: dict[int, str] = {}
    for s in spose0:
        if s in fixed:
            reason[s] = "fixed (gauge)"
        elif hits[s] < min_hits:
            reason[s] = f"{hits[s]} hits (< {min_hits})"
    free = [s for s in sorted(spose0) if s not in reason]
    if not free:
        raise ValueError("station refinement: every station is fixed or unseen; nothing to refine")
    warnings: list[str] = []
    if not any(reason.get(s) == "fixed (gauge)" for s in spose0):
        warnings.append("no station is fixed: the gauge is held by the weak station priors only")

    frame = obs.frame[rows]
    f_first, f_last = int(frame.min()), int(frame.max())
    if f_last - f_first < 1:
        raise ValueError("station refinement: hits in fewer than 2 frames")
    # every frame from the first hit's to the one after the last hit's (the last frame's hits lie before it)
    frames = np.arange(f_first, f_last + 2)
    n_ext = max(take.n_frames, f_last + 2)
    poses0 = fill_poses(np.asarray(initial_poses, float))
    poses0 = np.vstack([poses0, np.repeat(poses0[-1:], n_ext - poses0.shape[0], axis=0)])
    Xb = body.points[body.index_of(obs.marker[rows])]
    u = obs.reading[rows]
    times = take.start_time + np.arange(n_ext) / take.rate_hz  # frame times, one beyond the take's last frame
    w = np.clip((obs.time[rows] - times[frame]) * take.rate_hz, 0.0, 1.0)  # the hit between frames k and k+1
    bounds = np.searchsorted(frame, frames)
    bounds = np.append(bounds, rows.size)

    skey = {s: S(s) for s in free}
    s_names = sorted(spose0)
    s_index = np.array([s_names.index(s) for s in st_row], np.int64)
    s_keys = [skey.get(s) for s in s_names]

    def build(values: gtsam.Values, normal: np.ndarray, sigma: np.ndarray, kernel: str, param: float):
        graph = gtsam.NonlinearFactorGraph()
        q_psd = np.array([q_rotation] * 3 + [q_translation] * 3, float)
        for k0, k1 in zip(frames[:-1], frames[1:], strict=True):
            graph.add(
                gtsam.WnoaMotionFactorPose3(
                    gtsam.StateData(X(int(k0)), V(int(k0)), float(times[k0])),
                    gtsam.StateData(X(int(k1)), V(int(k1)), float(times[k1])),
                    q_psd,
                )
            )
        if station_prior is not None:  # optional, off by default: it biases the stations towards the initial rig
            prior = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, float(station_prior)))
            for s in free:
                graph.add(gtsam.PriorFactorPose3(skey[s], spose0[s], prior))
        s_const = [values.atPose3(skey[s]) if s in skey else spose0[s] for s in s_names]
        for i, k in enumerate(frames.tolist()):
            sl = slice(bounds[i], bounds[i + 1])
            if sl.start == sl.stop:
                continue
            graph.add(
                StationPlaneFrameFactor(
                    X(k),
                    X(k + 1),
                    None,
                    Xb[sl],
                    w[sl],
                    normal[sl],
                    sigma[sl],
                    s_index[sl],
                    s_keys,
                    s_const,
                    kernel,
                    param,
                )
            )
        return graph

    def planes_at(poses: np.ndarray, spose: dict[int, gtsam.Pose3]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """δ, station-frame normals and plane sigmas at the current estimate."""
        p = _positions(poses, frame, w, Xb)
        moved = rig_with_station_poses(Rig(tuple(cams)), spose)
        delta = np.zeros(rows.size)
        normal = np.empty((rows.size, 3))
        sigma = np.empty(rows.size)
        for j, cam in enumerate(moved.cameras):
            m = cam_j == j
            if not m.any():
                continue
            delta[m] = cam.correction(p[m])
            normal[m] = base_normal(u[m] - delta[m], cam.generation, cam.axis, cam.fcal)  # n(θ − δ), station frame
            sigma[m] = np.maximum(cam.plane_sigma(p[m]), 1e-9)  # σ_θ |∂n/∂θ·q| / |n|
        return delta, normal, sigma

    values = gtsam.Values()
    for k in frames.tolist():
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(quat_to_rotmat(poses0[k, 3:])), poses0[k, :3]))
    for k in frames.tolist():  # velocities: Log(T_kᵀ T_k+1)/dt (body-frame twist)
        ka, kb = (k, k + 1) if k <= f_last else (k - 1, k)
        xi = gtsam.Pose3.Logmap(values.atPose3(X(ka)).between(values.atPose3(X(kb)))) / (times[kb] - times[ka])
        values.insert(V(k), xi)
    for s in free:
        values.insert(skey[s], spose0[s])

    r0 = _residuals(cams, cam_j, u, _positions(poses0, frame, w, Xb), spose0)
    spose = dict(spose0)
    poses = poses0.copy()
    delta_prev, normal, sigma = planes_at(poses, spose)
    rounds: list[dict] = []
    graph = None
    result = values
    n_rounds = max(int(max_rounds), len(schedule))
    for rnd in range(n_rounds):
        kernel, param = schedule[min(rnd, len(schedule) - 1)]
        graph = build(result, normal, sigma, kernel, param)
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(int(max_iterations))
        lm.setRelativeErrorTol(1e-10)
        lm.setAbsoluteErrorTol(1e-12)
        t_round = time.perf_counter()
        opt = gtsam.LevenbergMarquardtOptimizer(graph, result, lm)
        try:
            new = opt.optimize()
        except RuntimeError as exc:  # an indeterminate system: report, do not crash
            raise ValueError(f"station refinement: the problem is singular ({exc}); use a richer take") from None
        moved = {s: new.atPose3(skey[s]) for s in free}
        d_st = max(
            max(
                float(np.linalg.norm(moved[s].translation() - spose[s].translation())),
                float(np.linalg.norm(gtsam.Rot3.Logmap(spose[s].rotation().between(moved[s].rotation())))),
            )
            for s in free
        )
        spose.update(moved)
        result = new
        poses = _values_poses(result, frames, n_ext)
        poses_f = fill_poses(poses)
        delta, normal, sigma = planes_at(poses_f, spose)
        d_delta = float(np.max(np.abs(delta - delta_prev)))
        delta_prev = delta
        rounds.append(
            {
                "kernel": kernel,
                "threshold_sigma": float(param),
                "iterations": int(opt.iterations()),
                "error": float(graph.error(result)),
                "max_station_change": d_st,
                "max_delta_change_rad": d_delta,
                "seconds": time.perf_counter() - t_round,
            }
        )
        if rnd >= len(schedule) - 1 and d_delta < tol_rad and d_st < min(tol_m, tol_rad):
            break
    else:
        warnings.append(f"not settled after {n_rounds} rounds (last station change {d_st:.3g}, δ change {d_delta:.3g})")

    r1 = _residuals(cams, cam_j, u, _positions(fill_poses(poses), frame, w, Xb), spose)
    std: dict[int, np.ndarray] = {}
    if covariances and graph is not None:
        try:
            marg = gtsam.Marginals(graph, result)
            for s in free:
                std[s] = np.sqrt(np.maximum(np.diag(marg.marginalCovariance(skey[s])), 0.0))
        except RuntimeError as exc:
            warnings.append(f"no station covariances: {exc}")
    out_st = []
    for s in sorted(spose0):
        sc = StationCorrection(s, [c.id for c in cams if c.station == s], hits[s], s in skey, reason.get(s, ""))
        sc.d_position = np.array(spose[s].translation() - spose0[s].translation())
        sc.d_rotation = np.array(gtsam.Rot3.Logmap(spose0[s].rotation().between(spose[s].rotation())))
        if s in std:
            sc.std = std[s]
        sc.rms_before, sc.median_before = _station_stats(r0, st_row, s)
        sc.rms_after, sc.median_after = _station_stats(r1, st_row, s)
        out_st.append(sc)
    gauge = f"station(s) {sorted(fixed)} fixed"
    poses = poses[: take.n_frames]
    return StationRefinement(
        rig_with_station_poses(take.rig, spose),
        out_st,
        poses,
        int(np.sum(np.all(np.isfinite(poses), axis=1))),
        rounds,
        time.perf_counter() - t_start,
        gauge,
        warnings,
    )


def station_residuals(
    take: Take, body: RigidBody, poses: np.ndarray, frames: np.ndarray | None = None
) -> dict[int, dict[str, float]]:
    """Angle residuals (measured − the full factory model) per station at the body poses ``poses``.

    Parameters
    ----------
    take : a Lighthouse take (its rig's station poses are used)
    body : the body; poses : (n_frames, 7) its poses ``[t, q]`` (NaN rows: frames left out)
    frames : (n_frames,) bool, the frames to count (default all with a pose)

    Returns
    -------
    ``{station: {"rms_mrad", "median_mrad" (median of |r|), "hits"}}``; a hit is placed between the poses of its
    frame and the next at its own time (as in the refinement).
    """
    obs = take.observations
    if obs.reading is None or take.rig is None:
        raise ValueError("station residuals need a Lighthouse take with raw angles")
    cams = [c for c in take.rig.cameras if is_lighthouse(c)]
    j_of = {c.id: j for j, c in enumerate(cams)}
    poses = np.asarray(poses, float)
    ok = np.all(np.isfinite(poses), axis=1)
    if frames is not None:
        ok &= np.asarray(frames, bool)
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids) & np.isin(obs.camera, list(j_of)))
    rows = rows[ok[obs.frame[rows]]]
    k = obs.frame[rows]
    has_next = ok[np.minimum(k + 1, take.n_frames - 1)] & (k + 1 < take.n_frames)
    w = np.clip((obs.time[rows] - take.frame_times[k]) * take.rate_hz, 0.0, 1.0)
    w[~has_next] = 0.0
    filled = fill_poses(np.where(ok[:, None], poses, np.nan)) if ok.any() else poses
    cam_j = np.array([j_of[int(c)] for c in obs.camera[rows]], np.int64)
    p = _positions(filled, k, w, body.points[body.index_of(obs.marker[rows])])
    r = _residuals(cams, cam_j, obs.reading[rows], p, station_poses(take.rig))
    st_row = np.array([cams[j].station for j in cam_j], np.int64)
    out = {}
    for s in sorted({c.station for c in cams}):
        rms, med = _station_stats(r, st_row, s)
        out[s] = {"rms_mrad": rms, "median_mrad": med, "hits": int(np.sum(st_row == s))}
    return out


def rest_frames(poses: np.ndarray, rate_hz: float, speed_m_s: float = 0.05) -> np.ndarray:
    """(n_frames,) bool: frames where the speed of ``poses`` (central differences) is below ``speed_m_s``."""
    t = np.asarray(poses, float)[:, :3]
    v = np.full(t.shape[0], np.nan)
    v[1:-1] = np.linalg.norm(t[2:] - t[:-2], axis=1) * rate_hz / 2  # |p_(k+1) − p_(k−1)| / 2Δt
    return np.isfinite(v) & (v < speed_m_s)
