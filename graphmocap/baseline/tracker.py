"""The baseline tracker: the document's per-frame method over a whole take.

Every body of the take is tracked independently (markers belong to exactly one body; planes whose
reported marker ID is on no body are ignored). The per-frame method — prediction, Newton on ``F(P) = 0``
relative to the predicted orientation, the noise filter, extrapolation planes for under-determined
frames — is described in :mod:`graphmocap.baseline.reference`; it runs compiled by numba when numba is
installed (:mod:`graphmocap.baseline._tracker_kernels`) and in numpy otherwise; both give the same result.

Directions
----------
``forward``: first frame to last. ``backward``: the same method from the last frame to the first.
``both``: both runs, combined per frame: a frame the forward run solved keeps the forward pose; else a
frame the backward run solved takes the backward pose; where both runs extrapolated, the poses are
blended with weights by distance in time to the nearest solved frame of each run (the forward run is
weighted ``d_b/(d_f + d_b)``, ``d_f`` frames since the last solved frame, ``d_b`` frames to the next one:
each run is trusted most near the real data it extrapolates from; rotation blended on the geodesic); where
only one run has an estimate (e.g. the failed first frames of the forward run) that one is used.
"""

from __future__ import annotations

import gc
import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from graphmocap.baseline.kalman import kalman_model
from graphmocap.baseline.reference import EXTRAPOLATED, FAILED, SOLVED, track_body_numpy
from graphmocap.core.geometry import rotmat_to_quat, so3_exp, so3_log
from graphmocap.core.model import RigidBody, Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.perframe.solver import COST_RTOL, cube_rotations

try:  # numba is optional: without it the numpy implementation runs
    from graphmocap.baseline import _tracker_kernels
    from graphmocap.perframe import kernels as _kernels
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _kernels = _tracker_kernels = None  # type: ignore[assignment]  # absent: callers check for None

__all__ = ["BaselineConfig", "track_baseline", "numba_available", "DIRECTIONS"]

DIRECTIONS = ("forward", "backward", "both")
_STATUS_NAMES = {SOLVED: "solved", EXTRAPOLATED: "extrapolated", FAILED: "failed"}


def numba_available() -> bool:
    """True when the compiled kernels can be used."""
    return _kernels is not None


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of the baseline method (SI units). Every field has a documented default.

    Attributes
    ----------
    k : float, default 3.0
        Noise filter: drop planes whose ``|residual|`` exceeds ``k`` × the mean ``|residual|`` (the document: 3).
    filter_passes : int, default 1
        Solve → drop → solve repetitions (the document: one).
    filter_floor_m : float, default 1e-9
        Residuals below this (m) are never dropped (numerical noise of an exact fit).
    max_iter : int, default 10
        Newton iteration cap per solve.
    tol : float, default 1e-12
        Newton convergence: ``|ΔP| < tol``.
    weighted : bool, default False
        Weight planes by ``(σ_ref/σ_i)²`` (``σ_ref`` the median plane sigma of the body); False = the document.
    min_planes : int, default 6
        Fewest planes for a frame to be solved from its own data.
    bootstrap_min_planes : int, default 9
        Fewest planes to initialise without a prediction (first frame, after a failure): with the minimum of
        six the system has several exact solutions.
    max_cond : float, default 1e8
        A solve is well determined if ``cond(Σ n nᵀ)`` and ``cond`` of the rotation Hessian stay below this.
    p_max : float, default 0.9
        Bound on ``|P| = sin φ`` during Newton (steps beyond are halved).
    predict_order : int, default 2
        Polynomial order of the pose extrapolation (2: constant acceleration, 1: velocity, 0: hold).
    extrapolation_weight : float, default 0.01
        Weight of an extrapolation plane relative to a real plane of typical sigma.
    tau : float, default 0.05
        A marker direction whose ``Σ n nᵀ`` eigenvalue (unit normals) is below ``tau`` gets an extrapolation plane.
    max_extrapolated_frames : int, default 100
        Consecutive extrapolated frames allowed before the body is declared lost (status ``failed``).
    kalman_process_var : float, default 1.0
        ``var`` of ``filterpy.common.Q_discrete_white_noise`` ((m/s²)² per frame) of the marker filters.
    kalman_measurement_std_m : float, default 5e-4
        Std (m) of the marker positions fed to the filters.
    kalman_initial_std : (float, float, float), default (1e-3, 1.0, 10.0)
        Initial std of position (m), velocity (m/s) and acceleration (m/s²).
    backend : str, default "auto"
        ``auto`` (numba if installed), ``numba`` or ``numpy``.
    """

    k: float = 3.0
    filter_passes: int = 1
    filter_floor_m: float = 1e-9
    max_iter: int = 10
    tol: float = 1e-12
    weighted: bool = False
    min_planes: int = 6
    bootstrap_min_planes: int = 9
    max_cond: float = 1e8
    p_max: float = 0.9
    predict_order: int = 2
    extrapolation_weight: float = 0.01
    tau: float = 0.05
    max_extrapolated_frames: int = 100
    kalman_process_var: float = 1.0
    kalman_measurement_std_m: float = 5e-4
    kalman_initial_std: tuple[float, float, float] = (1e-3, 1.0, 10.0)
    backend: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "kalman_initial_std", tuple(float(v) for v in self.kalman_initial_std))
        if len(self.kalman_initial_std) != 3:
            raise ValueError("kalman_initial_std needs three values (position, velocity, acceleration)")
        if self.min_planes < 6:
            raise ValueError("min_planes must be >= 6 (six unknowns)")
        if not (0.0 < self.p_max < 1.0):
            raise ValueError("p_max must lie in (0, 1)")
        if self.extrapolation_weight <= 0 or self.k <= 0 or self.tol <= 0:
            raise ValueError("extrapolation_weight, k and tol must be positive")
        if self.max_iter < 1 or self.filter_passes < 0 or self.predict_order not in (0, 1, 2):
            raise ValueError("max_iter >= 1, filter_passes >= 0, predict_order in {0, 1, 2}")
        if self.backend not in ("auto", "numba", "numpy"):
            raise ValueError(f"backend must be auto|numba|numpy, got {self.backend!r}")

    @classmethod
    def from_dict(cls, d: dict | None) -> BaselineConfig:
        """Build from a mapping (e.g. the ``baseline:`` section of a solver YAML); unknown keys are an error."""
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown baseline setting(s) {unknown}; known: {sorted(names)}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


def _resolve_backend(cfg: BaselineConfig) -> str:
    if cfg.backend == "numba" and _kernels is None:
        raise RuntimeError("backend='numba' requested but numba is not installed")
    if cfg.backend == "numpy" or _kernels is None:
        return "numpy"
    return "numba"


def _run_body(pts, bounds, seq, midx, nrm, off, w, cfg: BaselineConfig, dt: float, backend: str) -> dict:
    """One direction over one body: dict of per-frame arrays (see reference.track_body_numpy)."""
    if backend == "numpy":
        return track_body_numpy(pts, bounds, seq, midx, nrm, off, w, cfg, dt)
    F = bounds.shape[0] - 1
    out = {
        "R": np.empty((F, 3, 3)),
        "t": np.empty((F, 3)),
        "status": np.empty(F, np.int64),
        "used": np.empty(F, np.int64),
        "rejected": np.empty(F, np.int64),
        "rms": np.empty(F),
        "iterations": np.empty(F, np.int64),
        "iterations_first": np.empty(F, np.int64),
        "synthetic": np.empty(F, np.int64),
        "cond": np.empty(F),
        "converged": np.empty(F, np.bool_),
        "dropped": np.zeros(len(off), np.bool_),
    }
    K = _kernels
    p0, v0, a0 = cfg.kalman_initial_std
    params = K.solver_params(
        max_iter=cfg.max_iter,
        filter_passes=cfg.filter_passes,
        min_planes=cfg.min_planes,
        bootstrap_min_planes=cfg.bootstrap_min_planes,
        max_extrapolated_frames=cfg.max_extrapolated_frames,
        predict_order=cfg.predict_order,
        tol=cfg.tol,
        k=cfg.k,
        max_cond=cfg.max_cond,
        p_max=cfg.p_max,
        extrapolation_weight=cfg.extrapolation_weight,
        tau=cfg.tau,
        kalman_measurement_std_m=cfg.kalman_measurement_std_m,
        kalman_p0=p0,
        kalman_v0=v0,
        kalman_a0=a0,
        filter_floor_m=cfg.filter_floor_m,
        cost_rtol=COST_RTOL,
    )
    kfF, kfQ = kalman_model(dt, cfg.kalman_process_var)
    _tracker_kernels.track_body(
        pts, bounds, seq, midx, nrm, off, w, _ANCHORS, params, kfF, kfQ,
        out["R"], out["t"], out["status"], out["used"], out["rejected"], out["rms"], out["iterations"],
        out["iterations_first"], out["synthetic"], out["cond"], out["converged"], out["dropped"],
    )  # fmt: skip
    return out


_ANCHORS = np.ascontiguousarray(cube_rotations())


def _combine(fw: dict, bw: dict) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """The ``both`` mode: per-frame choice / blend of the forward and backward runs (see the module doc)."""
    F = fw["status"].shape[0]
    sf, sb = fw["status"], bw["status"]
    idx = np.arange(F)
    solved_f = np.where(sf == SOLVED, idx, -1)
    last_f = np.maximum.accumulate(solved_f)  # last forward-solved frame at or before f
    solved_b = np.where(sb == SOLVED, idx, F)
    next_b = np.minimum.accumulate(solved_b[::-1])[::-1]  # next backward-solved frame at or after f
    out = {k: v.copy() for k, v in fw.items() if k != "dropped"}
    src = np.zeros(F, np.int64)  # 0 forward, 1 backward, 2 blend, 3 none
    take_b = (sf != SOLVED) & ((sb == SOLVED) | ((sf == FAILED) & (sb == EXTRAPOLATED)))
    blend = (sf == EXTRAPOLATED) & (sb == EXTRAPOLATED)
    src[take_b] = 1
    src[blend] = 2
    src[(sf == FAILED) & (sb == FAILED)] = 3
    for k in out:
        out[k][take_b] = bw[k][take_b]
    if np.any(blend):
        d_f = np.where(last_f >= 0, idx - last_f, np.inf)[blend]
        d_b = np.where(next_b < F, next_b - idx, np.inf)[blend]
        with np.errstate(invalid="ignore"):
            wf = np.where(np.isinf(d_f), 0.0, np.where(np.isinf(d_b), 1.0, d_b / (d_f + d_b)))  # w_f = d_b/(d_f+d_b)
        Rf, Rb = fw["R"][blend], bw["R"][blend]
        out["t"][blend] = wf[:, None] * fw["t"][blend] + (1 - wf[:, None]) * bw["t"][blend]
        dR = so3_log(np.swapaxes(Rf, 1, 2) @ Rb)  # geodesic from R_f to R_b (body frame)
        out["R"][blend] = Rf @ so3_exp((1 - wf)[:, None] * dR)
        out["iterations"][blend] = fw["iterations"][blend] + bw["iterations"][blend]
    dropped_f, dropped_b = fw["dropped"], bw["dropped"]
    return out, src, dropped_f, dropped_b


def _plane_weights(sigma: np.ndarray, weighted: bool) -> np.ndarray:
    """Per-plane weights: 1 (the document) or ``(σ_ref/σ)²`` with σ_ref the median finite sigma."""
    if not weighted:
        return np.ones(sigma.shape[0])
    good = np.isfinite(sigma) & (sigma > 0)
    if not np.any(good):
        return np.ones(sigma.shape[0])
    ref = float(np.median(sigma[good]))
    return np.where(good, (ref / np.where(good, sigma, 1.0)) ** 2, 1.0)  # w = (σ_ref/σ)²


def _track(body: RigidBody, take: Take, cfg: BaselineConfig, direction: str, backend: str) -> BodyTrack:
    obs = take.observations
    F = take.n_frames
    midx_all = body.index_of(obs.marker)  # −1: the reported ID is not on this body (ignored)
    on_body = midx_all >= 0
    sel: slice | np.ndarray
    if np.all(on_body):  # one-body take: no copies
        sel = slice(None)
        midx = midx_all
    else:
        sel = np.flatnonzero(on_body)
        midx = midx_all[sel]
    frame = obs.frame[sel]
    camera = obs.camera[sel]
    marker = obs.marker[sel]
    nrm = np.ascontiguousarray(obs.normal[sel])
    off = np.ascontiguousarray(obs.offset[sel])
    w = np.ascontiguousarray(_plane_weights(obs.sigma[sel], cfg.weighted))
    bounds = np.searchsorted(frame, np.arange(F + 1), side="left").astype(np.int64)
    pts = np.ascontiguousarray(body.points)
    dt = 1.0 / take.rate_hz
    runs = {}
    if direction in ("forward", "both"):
        runs["f"] = _run_body(pts, bounds, np.arange(F, dtype=np.int64), midx, nrm, off, w, cfg, dt, backend)
    if direction in ("backward", "both"):
        runs["b"] = _run_body(
            pts, bounds, np.arange(F - 1, -1, -1, dtype=np.int64), midx, nrm, off, w, cfg, dt, backend
        )
    if direction == "both":
        out, src, dr_f, dr_b = _combine(runs["f"], runs["b"])
        row_src = src[frame]
        dropped = np.where(row_src == 1, dr_b, dr_f) & (row_src != 3)
        source = np.array(["forward", "backward", "blend", "none"])[src]
    else:
        out = runs["f"] if direction == "forward" else runs["b"]
        dropped = out["dropped"]
        source = None
    status = out["status"]
    valid = status != FAILED
    track = BodyTrack.empty(body.name, take.frame_times)
    track.position[valid] = out["t"][valid]
    if np.any(valid):
        track.quat[valid] = rotmat_to_quat(out["R"][valid])
    names = np.array([_STATUS_NAMES.get(i, "failed") for i in range(FAILED + 1)])
    track.status[:] = names[status]
    track.planes_used[:] = out["used"]
    track.planes_rejected[:] = out["rejected"]
    track.residual_rms_m[:] = np.where(valid, out["rms"], np.nan)
    track.iterations[:] = out["iterations"]
    d = np.flatnonzero(dropped)
    gc_was_on = gc.isenabled()
    gc.disable()  # tens of thousands of small tuples: keep the cyclic collector out of it
    try:
        track.flagged = list(zip(frame[d].tolist(), camera[d].tolist(), marker[d].tolist(), strict=True))
    finally:
        if gc_was_on:
            gc.enable()
    track.extra["iterations_first_solve"] = out["iterations_first"]
    track.extra["synthetic_planes"] = out["synthetic"]
    track.extra["cond"] = out["cond"]
    track.extra["converged"] = out["converged"]
    if source is not None:
        track.extra["source"] = source
    return track


def track_baseline(take: Take, config: BaselineConfig | dict | None = None, direction: str = "forward") -> TrackResult:
    """Track every body of ``take`` with the document's per-frame method.

    Parameters
    ----------
    take : Take
    config : BaselineConfig, a dict for :meth:`BaselineConfig.from_dict`, or None (defaults)
    direction : ``forward`` | ``backward`` | ``both`` (see the module docstring)

    Returns
    -------
    TrackResult
        ``method="baseline"``; per body a :class:`BodyTrack` with per-frame pose, status
        (``solved``/``extrapolated``/``failed``), planes used / rejected, residual RMS (m) and Newton
        iterations (all solves of the frame); ``flagged`` lists the dropped planes as (frame, camera, marker);
        ``extra`` holds ``iterations_first_solve``, ``synthetic_planes``, ``cond``, ``converged`` (and
        ``source`` for ``both``). ``seconds`` is the processing time.
    """
    t0 = time.perf_counter()
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    cfg = config if isinstance(config, BaselineConfig) else BaselineConfig.from_dict(config)
    backend = _resolve_backend(cfg)
    tracks = {b.name: _track(b, take, cfg, direction, backend) for b in take.bodies}
    seconds = time.perf_counter() - t0
    return TrackResult(
        method="baseline",
        tracks=tracks,
        seconds=seconds,
        info={"direction": direction, "backend": backend, "config": cfg.to_dict()},
    )
