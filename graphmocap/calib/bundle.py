"""Self-calibration: the rig's camera parameters estimated jointly with a known body's poses over a take.

Graph (GTSAM)
-------------
* per used frame ``k``: the body pose ``x_k`` and velocity ``v_k``, WNOA motion priors between consecutive
  used frames (``gtsam.WnoaMotionFactorPose3``);
* per camera *group* ``g`` (a camera on its own, or a ``station`` whose cameras share one pose with fixed
  offsets): the pose ``c_g`` (``refine`` has ``pose``), per camera ``[f, u0]`` (``refine`` has
  ``intrinsics``); the rest are constants;
* per plane: :func:`graphmocap.factors.camera_plane.CameraPlaneFactor` (Huber kernel on the plane sigma).

Gauge and what a linear camera cannot see
-----------------------------------------
* Cameras named in ``fix`` are constants: they fix the frame. Without any, every group pose has a weak
  prior at its initial value (``prior_rotation_rad``, ``prior_translation_m``) which keeps the initial
  rig's frame (the estimate is then pulled towards the initial rig by that much).
* The scale comes from the body's known geometry.
* A single camera's shift along its focal line (camera-frame ``y``) moves none of its planes: a tight prior
  (``focal_line_sigma_m``) holds it at the initial value, so the normal equations are never singular. Its
  reported correction and std along that line are therefore those of the prior (see ``unobservable``).
* A camera that sees fewer than ``min_planes`` planes is not refined (listed with the reason); a take whose
  body hardly rotates is reported in ``warnings`` (its rotation spread in degrees).

All quantities SI (m, rad); readings in the camera's units.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, D, K, V, X

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.model import LinearCamera, Rig, RigidBody, Take
from graphmocap.core.projective import DISTORTION_KEYS, ProjectiveCamera, linear_camera_matrix
from graphmocap.factors.camera_plane import CameraPlaneFrameFactor, camera_plane_errors, undistort_variable

__all__ = [
    "REFINE_OPTIONS",
    "CameraParams",
    "camera_params",
    "camera_from_params",
    "BundleCamera",
    "BundleResult",
    "self_calibrate",
]

REFINE_OPTIONS = ("pose", "intrinsics", "distortion")


@dataclass(frozen=True)
class CameraParams:
    """A camera as pose (camera → world), focal length and principal point (reading units), distortion."""

    pose: gtsam.Pose3
    f: float
    u0: float
    distortion: dict = field(default_factory=dict)


def camera_params(cam) -> CameraParams:
    """The parameter block of a pixel or projective camera.

    A 2×4 projective matrix is a pixel camera up to the shift along its focal line: with ``s = ‖a₂‖``,
    ``ẑ = a₂/s``, ``u0 = a₁·ẑ/s``, ``f x̂ = a₁/s − u0 ẑ``, ``ŷ = ẑ × x̂``; the centre is the point of the focal
    line with camera-frame ``y = 0`` (1D sensors have no skew, so nothing else is lost).
    """
    if isinstance(cam, LinearCamera):
        return CameraParams(
            gtsam.Pose3(gtsam.Rot3(cam.rotation), cam.position), cam.focal_length_px, cam.principal_point_px
        )
    P = np.asarray(cam.matrix, float)
    s = np.linalg.norm(P[1, :3])
    P = P / s
    z = P[1, :3]
    u0 = float(P[0, :3] @ z)
    fx = P[0, :3] - u0 * z
    f = float(np.linalg.norm(fx))
    x = fx / f
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    qz = -P[1, 3]  # p₂·X̃ = q_z at the centre is 0 → Rᵀc has z = −b₂
    qx = (-P[0, 3] - u0 * qz) / f  # f q_x + u0 q_z = −b₁
    c = R @ np.array([qx, 0.0, qz])
    return CameraParams(gtsam.Pose3(gtsam.Rot3(R), c), f, u0, dict(cam.distortion))


def camera_from_params(cam, p: CameraParams):
    """A camera of the same kind as ``cam`` with the parameters ``p``."""
    R, c = p.pose.rotation().matrix(), p.pose.translation()
    if isinstance(cam, LinearCamera):
        return LinearCamera(cam.id, c, R, p.f, p.u0, cam.pixels, cam.noise_px, cam.max_range_m)
    P = linear_camera_matrix(c, R, p.f, p.u0)
    return ProjectiveCamera(
        cam.id,
        P / np.linalg.norm(P),
        dict(p.distortion),
        cam.noise_px,
        cam.reading_min,
        cam.reading_max,
        cam.max_range_m,
    )


@dataclass
class BundleCamera:
    """One camera's outcome.

    Attributes
    ----------
    id : camera ID; group : its pose group
    planes : planes of the take it contributed
    refined : whether its parameters were variables; reason : why not
    d_position : (3,) m, correction of the optical centre (world frame)
    d_rotation : (3,) rad, rotation vector of ``R₀ᵀR₁`` (camera frame)
    d_f, d_u0 : corrections of focal length and principal point (reading units)
    std_pose : (6,) std of the group pose ``[ω (rad), v (m)]`` in the camera frame (NaN: not refined)
    std_intrinsics : (2,) std of ``[f, u0]``
    d_distortion, std_distortion : per refined distortion term its correction and std (``--refine distortion``)
    rms_before, rms_after : plane residual RMS (m) at the initial and the final values
    """

    id: int
    group: str
    planes: int
    refined: bool
    reason: str = ""
    d_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    d_rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    d_f: float = 0.0
    d_u0: float = 0.0
    std_pose: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    std_intrinsics: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    d_distortion: dict = field(default_factory=dict)
    std_distortion: dict = field(default_factory=dict)
    rms_before: float = float("nan")
    rms_after: float = float("nan")

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "group": self.group,
            "planes": self.planes,
            "refined": self.refined,
            "reason": self.reason,
            "d_position_m": self.d_position.tolist(),
            "d_rotation_rad": self.d_rotation.tolist(),
            "d_f": self.d_f,
            "d_u0": self.d_u0,
            "std_pose": self.std_pose.tolist(),
            "std_intrinsics": self.std_intrinsics.tolist(),
            "d_distortion": self.d_distortion,
            "std_distortion": self.std_distortion,
            "rms_before_m": self.rms_before,
            "rms_after_m": self.rms_after,
        }


@dataclass
class BundleResult:
    """The calibrated rig, per-camera corrections with std, residuals before/after, warnings."""

    rig: Rig
    cameras: list[BundleCamera]
    poses: np.ndarray  # (n_frames, 7) refined body poses [t, q], NaN rows for frames not used
    frames_used: int
    iterations: int
    error_before: float
    error_after: float
    seconds: float
    gauge: str
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "cameras": [c.to_json() for c in self.cameras],
            "frames_used": self.frames_used,
            "iterations": self.iterations,
            "error_before": self.error_before,
            "error_after": self.error_after,
            "seconds": self.seconds,
            "gauge": self.gauge,
            "warnings": self.warnings,
        }

    def lines(self) -> list[str]:
        out = [f"gauge: {self.gauge}; {self.frames_used} frames, {self.iterations} iterations, {self.seconds:.1f} s"]
        out.append("camera  planes  |dc| mm  |dR| mrad  df      du0     rms before -> after (mm)  std c mm / R mrad")
        for c in self.cameras:
            if not c.refined:
                out.append(f"{c.id:6d}  {c.planes:6d}  not refined: {c.reason}")
                continue
            out.append(
                f"{c.id:6d}  {c.planes:6d}  {np.linalg.norm(c.d_position) * 1e3:7.3f}  "
                f"{np.linalg.norm(c.d_rotation) * 1e3:8.3f}  {c.d_f:+7.3f}  {c.d_u0:+7.3f}  "
                f"{c.rms_before * 1e3:.4f} -> {c.rms_after * 1e3:.4f}  "
                f"{np.max(c.std_pose[3:]) * 1e3:.3g} / {np.max(c.std_pose[:3]) * 1e3:.3g}"
            )
        out += [f"warning: {w}" for w in self.warnings]
        return out


def _undistorter(cam):
    """``(u, q) → (u*, du*/dv)`` for a projective camera with distortion (``v = q_y/q_z``), else None."""
    if not isinstance(cam, ProjectiveCamera) or not cam.has_distortion:
        return None
    base = dict(cam.distortion)

    def undistort(u: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ui, _, duv = undistort_variable(u, q, base, (), np.zeros(0))  # the fixed terms
        return ui, duv

    return undistort


def _covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, warnings: list[str]):
    """Marginal covariances from the dense information ``H = JᵀJ`` at ``values`` (``cov(key)`` → block).

    Dense on purpose: GTSAM's multifrontal Cholesky refuses the system's spread of scales (rotations at
    ~1e11, the focal length–depth direction at ~1e2 in whitened units) as indeterminate although ``H`` is
    positive definite; numpy's Cholesky of the same matrix is fine. A singular ``H`` is reported.
    """
    keys = sorted(values.keys())
    ordering = gtsam.Ordering()
    offs, col = {}, 0
    for k in keys:
        ordering.push_back(k)
        d = _dim(values, k)
        offs[k] = (col, col + d)
        col += d
    H, _ = graph.linearize(values).hessian(ordering)
    try:
        L = np.linalg.cholesky(H)
        Li = np.linalg.inv(L)
        cov = Li.T @ Li  # H⁻¹ = L⁻ᵀ L⁻¹
    except np.linalg.LinAlgError:
        warnings.append("the information matrix is singular: no covariances (a parameter the take does not determine)")
        return None

    def cov_of(key: int) -> np.ndarray:
        a, b = offs[key]
        return cov[a:b, a:b]

    return cov_of


def _camera_covariances(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, warnings: list[str], dense_limit: int = 3000
):
    """Camera-parameter covariances (``cov(key)`` → block): exact and dense for a small system, else with
    each frame's pose eliminated from its planes (Schur complement ``S = Σ_k A_cᵀA_c − A_cᵀA_x (A_xᵀA_x)⁻¹ A_xᵀA_c``
    plus the camera priors) and the loose motion prior left out, which makes them slightly conservative."""
    total = sum(_dim(values, k) for k in values.keys())
    if total <= dense_limit:
        return _covariances(graph, values, warnings)
    cam_keys = sorted(k for k in values.keys() if gtsam.Symbol(k).chr() in (ord("c"), ord("k"), ord("d")))
    offs, col = {}, 0
    for k in cam_keys:
        offs[k] = (col, col + _dim(values, k))
        col += _dim(values, k)
    S = np.zeros((col, col))
    for i in range(graph.size()):
        fac = graph.at(i)
        keys = list(fac.keys())
        chars = [gtsam.Symbol(k).chr() for k in keys]
        if ord("v") in chars:
            continue  # the motion prior: left out
        A, _ = fac.linearize(values).jacobian()
        idx, c = [], 0
        xcols = None
        for k, ch in zip(keys, chars, strict=True):
            d = _dim(values, k)
            if ch == ord("x"):
                xcols = slice(c, c + d)
            else:
                idx += list(range(*offs[k]))
            c += d
        cols = [j for j in range(A.shape[1]) if xcols is None or not (xcols.start <= j < xcols.stop)]
        Ac = A[:, cols]
        Hcc = Ac.T @ Ac
        if xcols is not None:
            Ax = A[:, xcols]
            Hxc = Ax.T @ Ac
            Hcc = Hcc - Hxc.T @ np.linalg.solve(Ax.T @ Ax, Hxc)  # eliminate the frame's pose
        S[np.ix_(idx, idx)] += Hcc
    try:
        L = np.linalg.cholesky(S)
        Li = np.linalg.inv(L)
        cov = Li.T @ Li
    except np.linalg.LinAlgError:
        warnings.append("the information matrix is singular: no covariances (a parameter the take does not determine)")
        return None

    def cov_of(key: int) -> np.ndarray:
        a, b = offs[key]
        return cov[a:b, a:b]

    return cov_of


def _dim(values: gtsam.Values, key: int) -> int:
    if gtsam.Symbol(key).chr() in (ord("x"), ord("c")):
        return 6
    return int(values.atVector(key).shape[0])


def _rotation_spread_deg(quats: np.ndarray) -> float:
    R = quat_to_rotmat(quats)
    R0 = R[0]
    ang = [np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(R0.T @ r)))) for r in R]
    return float(np.max(ang)) if ang else 0.0


def self_calibrate(
    take: Take,
    rig: Rig,
    body: RigidBody,
    initial_poses: np.ndarray,
    *,
    refine: Sequence[str] = ("pose", "intrinsics"),
    fix: Sequence[int] = (),
    groups: Mapping[int, str] | None = None,
    frame_step: int = 1,
    kernel: str = "huber",
    kernel_param: float | None = None,
    q_rotation: float | None = 1e4,
    q_translation: float | None = 1e3,
    prior_rotation_rad: float = 0.01,
    prior_translation_m: float = 0.01,
    prior_focal_rel: float | None = None,
    prior_u0: float = 50.0,
    focal_line_sigma_m: float = 1e-4,
    min_planes: int = 20,
    min_rotation_deg: float = 5.0,
    max_iterations: int = 100,
    dense_limit: int = 3000,
    diagonal_damping: bool = False,
) -> BundleResult:
    """Bundle-adjust ``rig`` over ``take`` (see the module docstring).

    Parameters
    ----------
    take : a take with raw readings (``observations.reading``) of ``body``
    rig : the initial rig (pixel or projective cameras)
    body : the known body
    initial_poses : (n_frames, 7) initial body poses ``[tx, ty, tz, qx, qy, qz, qw]`` (NaN rows: not used)
    refine : any of ``pose``, ``intrinsics``, ``distortion`` (the terms ``k1``, ``k2``, ``curve`` a projective
        camera's distortion names, with its ``center`` and ``scale`` fixed; ``k1`` and ``curve`` when it names
        none; cameras without a distortion model (pixel cameras, projective ones without ``center``/``scale``)
        are listed in ``warnings``)
    fix : camera IDs held constant (the gauge); groups : camera ID → group name (shared pose)
    frame_step : use every ``frame_step``-th frame
    q_rotation, q_translation : WNOA PSDs ((rad/s²)²/Hz, (m/s²)²/Hz); None: no motion prior (every frame's
        planes alone fix its pose; the velocities are then not estimated). The defaults are loose on purpose:
        the prior only carries thin frames, and a tight one biases the cameras on a fast take
    prior_focal_rel, prior_u0 : weak prior on ``[f, u0]`` at the initial values (relative, reading units);
        ``prior_focal_rel=None`` (default): none — a prior at the initial values pulls a weakly determined
        focal length towards them (measured: 1.6 mm of centre error left on a 20-frame take with 5 %)
    focal_line_sigma_m : prior sigma holding the unobservable shift along a lone camera's focal line
    min_planes : a camera with fewer planes is not refined
    min_rotation_deg : below this rotation spread of the body the take is reported as translation-only
    diagonal_damping : Levenberg–Marquardt damping ``λ·diag(H)`` (scale-invariant) instead of GTSAM's default
        ``λ·I`` (off by default: the figures were measured with ``λ·I``; it did not speed up the joint distortion
        refinement either)
    dense_limit : up to this many variables' dimensions the covariances are the exact dense inverse; above,
        the frames' poses are eliminated from their planes and the motion prior is left out

    Raises
    ------
    ValueError
        No readings, unknown refine options, fewer than 2 usable frames.
    """
    t_start = time.perf_counter()
    refine = tuple(refine)
    bad = sorted(set(refine) - set(REFINE_OPTIONS))
    if bad:
        raise ValueError(f"self-calibration: unknown --refine option(s) {bad}; choose from {', '.join(REFINE_OPTIONS)}")
    obs = take.observations
    if obs.reading is None:
        raise ValueError("self-calibration needs raw readings (a readings take)")
    rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
    poses0 = np.asarray(initial_poses, float)
    ok_frame = np.all(np.isfinite(poses0), axis=1)
    frames = np.arange(0, take.n_frames, max(int(frame_step), 1))
    has_planes = np.zeros(take.n_frames, bool)
    has_planes[obs.frame[rows]] = True
    frames = frames[ok_frame[frames] & has_planes[frames]]
    if frames.size < 2:
        raise ValueError(f"self-calibration: {frames.size} usable frames (need an initial pose and planes in >= 2)")
    used = np.zeros(take.n_frames, bool)
    used[frames] = True
    rows = rows[used[obs.frame[rows]]]
    warnings: list[str] = []
    spread = _rotation_spread_deg(poses0[frames, 3:])
    if spread < min_rotation_deg:
        warnings.append(
            f"the body rotates by at most {spread:.2f} deg over the used frames (translation only): "
            "camera rotations and focal lengths are weakly determined; check the reported std"
        )

    groups = dict(groups or {})
    cams = {c.id: c for c in rig.cameras}
    params = {cid: camera_params(c) for cid, c in cams.items()}
    group_of = {cid: str(groups.get(cid, f"camera {cid}")) for cid in cams}
    members: dict[str, list[int]] = {}
    for cid, g in group_of.items():
        members.setdefault(g, []).append(cid)
    # the group pose is its first camera's pose; the offsets are fixed
    group_pose = {g: params[m[0]].pose for g, m in members.items()}
    offset = {cid: group_pose[group_of[cid]].between(params[cid].pose) for cid in cams}
    n_planes = {cid: int(np.sum(obs.camera[rows] == cid)) for cid in cams}
    fixed = {int(c) for c in fix}
    unknown_fix = sorted(fixed - set(cams))
    if unknown_fix:
        raise ValueError(f"self-calibration: --fix names camera(s) {unknown_fix} not in the rig")
    reason: dict[int, str] = {}
    for cid in cams:
        if cid in fixed:
            reason[cid] = "fixed (gauge)"
        elif n_planes[cid] < min_planes:
            reason[cid] = f"saw {n_planes[cid]} planes (< {min_planes})"
    free_group = {g for g, m in members.items() if "pose" in refine and all(c not in reason for c in m)}
    for g, m in members.items():
        if "pose" in refine and g not in free_group:
            for c in m:
                reason.setdefault(c, f"its group {g!r} has a fixed or unseen camera")
    free_k = {cid for cid in cams if "intrinsics" in refine and cid not in reason}
    free_d: dict[int, tuple[str, ...]] = {}  # camera → the distortion terms that are variables
    if "distortion" in refine:
        no_model = []
        for cid, cam in cams.items():
            if cid in reason:
                continue
            dd = cam.distortion if isinstance(cam, ProjectiveCamera) else {}
            if "center" not in dd or "scale" not in dd:
                no_model.append(cid)
                continue
            free_d[cid] = tuple(k for k in DISTORTION_KEYS if k in dd) or ("k1", "curve")
        if no_model:
            warnings.append(
                f"camera(s) {no_model}: no distortion model (a projective camera's center and scale): "
                "distortion not refined"
            )
    if not fixed:
        gauge = f"weak priors on every camera pose ({prior_rotation_rad:g} rad, {prior_translation_m:g} m)"
    else:
        gauge = f"cameras {sorted(fixed)} fixed"

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    body_idx = body.index_of(obs.marker)
    for k in frames:
        t, q = poses0[k, :3], poses0[k, 3:]
        values.insert(X(int(k)), gtsam.Pose3(gtsam.Rot3(quat_to_rotmat(q)), t))
    times = take.frame_times
    motion = q_rotation is not None and q_translation is not None
    for i, k in enumerate(frames if motion else []):  # velocities: Log(T_kᵀ T_k+1)/dt (body-frame twist)
        k1 = frames[min(i + 1, frames.size - 1)]
        k0 = frames[max(i - 1, 0)] if i == frames.size - 1 else k
        dt = times[k1] - times[k0]
        xi = gtsam.Pose3.Logmap(values.atPose3(X(int(k0))).between(values.atPose3(X(int(k1))))) / dt
        values.insert(V(int(k)), xi)
    q_psd = np.array([q_rotation] * 3 + [q_translation] * 3, float) if motion else None
    for k0, k1 in zip(frames[:-1], frames[1:], strict=True) if motion else ():
        graph.add(
            gtsam.WnoaMotionFactorPose3(
                gtsam.StateData(X(int(k0)), V(int(k0)), float(times[k0])),
                gtsam.StateData(X(int(k1)), V(int(k1)), float(times[k1])),
                q_psd,
            )
        )
    gkey = {g: C(i) for i, g in enumerate(members)}
    for g in free_group:
        values.insert(gkey[g], group_pose[g])
        if not fixed:
            sig = np.array([prior_rotation_rad] * 3 + [prior_translation_m] * 3)
        else:
            sig = np.full(6, 1e2)  # fixed cameras hold the gauge: only the focal-line shift needs this prior
        if len(members[g]) == 1:
            sig[4] = focal_line_sigma_m  # camera-frame y: the shift along the focal line is unobservable
        graph.add(gtsam.PriorFactorPose3(gkey[g], group_pose[g], gtsam.noiseModel.Diagonal.Sigmas(sig)))
    for cid, terms in free_d.items():
        values.insert(D(cid), np.array([params[cid].distortion.get(t, 0.0) for t in terms], float))
    k_scale = {cid: params[cid].f for cid in cams}  # the variable is [f, u0]/f₀: dimensionless, well scaled
    for cid in free_k:
        k0 = np.array([params[cid].f, params[cid].u0]) / k_scale[cid]
        values.insert(K(cid), k0)
        if prior_focal_rel is not None:
            sig = np.array([prior_focal_rel * params[cid].f, prior_u0]) / k_scale[cid]
            graph.add(gtsam.PriorFactorVector(K(cid), k0, gtsam.noiseModel.Diagonal.Sigmas(sig)))

    # plane sigmas at the initial point estimates: σ_u q_z / (f √(1+a²))
    Xb = body.points[body_idx[rows]]
    R0 = quat_to_rotmat(poses0[obs.frame[rows], 3:])
    P0 = np.einsum("nab,nb->na", R0, Xb) + poses0[obs.frame[rows], :3]
    sigma = np.empty(rows.size)
    for cid, cam in cams.items():
        m = obs.camera[rows] == cid
        if m.any():
            s = cam.plane_sigma(P0[m])
            sigma[m] = np.where(np.isfinite(s) & (s > 0), s, 1e-4)
    cam_ids = list(cams)
    j_of = {cid: j for j, cid in enumerate(cam_ids)}
    g_names = list(members)
    g_index = np.array([g_names.index(group_of[cid]) for cid in cam_ids], np.int64)
    g_keys = [gkey[g] if g in free_group else None for g in g_names]
    g_poses = [group_pose[g] for g in g_names]
    k_keys = [K(cid) if cid in free_k else None for cid in cam_ids]
    k_const = np.array([[params[cid].f, params[cid].u0] for cid in cam_ids])
    k_sc = np.array([k_scale[cid] for cid in cam_ids])
    offs = [offset[cid] for cid in cam_ids]
    undist = [_undistorter(cams[cid]) for cid in cam_ids]
    d_keys = [D(cid) if cid in free_d else None for cid in cam_ids]
    d_models = [(params[cid].distortion, free_d[cid]) if cid in free_d else None for cid in cam_ids]
    cam_j = np.array([j_of[int(c)] for c in obs.camera[rows]], np.int64)
    u_rows = obs.reading[rows]
    bounds = np.searchsorted(obs.frame[rows], frames)
    bounds = np.append(bounds, rows.size)
    for i, k in enumerate(frames):
        sl = slice(bounds[i], bounds[i + 1])
        graph.add(
            CameraPlaneFrameFactor(
                X(int(k)),
                Xb[sl],
                u_rows[sl],
                sigma[sl],
                cam_j[sl],
                offs,
                g_index,
                g_keys,
                g_poses,
                k_keys,
                k_const,
                undist,
                kernel,
                kernel_param,
                k_sc,
                d_keys,
                d_models,
            )
        )

    def plane_rms(vals: gtsam.Values) -> dict[int, float]:
        e = np.empty(rows.size)
        for i, k in enumerate(frames):
            sl = slice(bounds[i], bounds[i + 1])
            cj = cam_j[sl]
            gi = g_index[cj]
            gps = [vals.atPose3(g_keys[g]) if g_keys[g] is not None else g_poses[g] for g in gi]
            kin = np.array([k_sc[j] * vals.atVector(k_keys[j]) if k_keys[j] is not None else k_const[j] for j in cj])
            dist = [
                (j, np.flatnonzero(cj == j)) for j in np.unique(cj) if undist[j] is not None or d_keys[j] is not None
            ]

            def und(uu, q, dist=dist, vals=vals):
                out = uu.copy()
                for j, r in dist:
                    if d_keys[j] is not None:  # the current distortion terms
                        base, terms = d_models[j]
                        out[r] = undistort_variable(uu[r], q[r], base, terms, vals.atVector(d_keys[j]))[0]
                    else:
                        out[r] = undist[j](uu[r], q[r])[0]
                return out

            e[sl] = camera_plane_errors(
                vals.atPose3(X(int(k))),
                np.stack([p.rotation().matrix() for p in gps]),
                np.stack([p.translation() for p in gps]),
                np.stack([offs[j].rotation().matrix() for j in cj]),
                np.stack([offs[j].translation() for j in cj]),
                kin[:, 0],
                kin[:, 1],
                Xb[sl],
                u_rows[sl],
                und if dist else None,
            )[0]
        return {cid: float(np.sqrt(np.mean(e[cam_j == j] ** 2))) for j, cid in enumerate(cam_ids) if np.any(cam_j == j)}

    rms0 = plane_rms(values)
    err0 = float(graph.error(values))
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(int(max_iterations))
    lm.setRelativeErrorTol(1e-12)
    lm.setAbsoluteErrorTol(1e-15)
    lm.setDiagonalDamping(bool(diagonal_damping))
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    try:
        result = opt.optimize()
    except RuntimeError as exc:  # an indeterminant system: report, do not crash
        raise ValueError(
            f"self-calibration: the problem is singular ({exc}); fix more cameras or use a richer take"
        ) from None
    err1 = float(graph.error(result))
    rms1 = plane_rms(result)
    cov_of = _camera_covariances(graph, result, warnings, dense_limit)
    new_cams = []
    out_cams: list[BundleCamera] = []
    for cid, cam in cams.items():
        g = group_of[cid]
        gp = result.atPose3(gkey[g]) if g in free_group else group_pose[g]
        kin = k_scale[cid] * result.atVector(K(cid)) if cid in free_k else np.array([params[cid].f, params[cid].u0])
        pose = gp.compose(offset[cid])
        dist1 = dict(params[cid].distortion)
        if cid in free_d:
            dist1.update({t: float(x) for t, x in zip(free_d[cid], result.atVector(D(cid)), strict=True)})
        p1 = CameraParams(pose, float(kin[0]), float(kin[1]), dist1)
        changed = g in free_group or cid in free_k or cid in free_d
        new_cams.append(camera_from_params(cam, p1) if changed else cam)
        bc = BundleCamera(cid, g, n_planes[cid], changed, reason.get(cid, ""))
        if cid in free_d:
            bc.d_distortion = {t: dist1[t] - params[cid].distortion.get(t, 0.0) for t in free_d[cid]}
        p0 = params[cid]
        bc.d_position = pose.translation() - p0.pose.translation()
        bc.d_rotation = gtsam.Rot3.Logmap(p0.pose.rotation().between(pose.rotation()))
        bc.d_f, bc.d_u0 = float(kin[0] - p0.f), float(kin[1] - p0.u0)
        if cov_of is not None:
            if g in free_group:
                Ad = offset[cid].inverse().AdjointMap()  # group tangent → camera tangent
                bc.std_pose = np.sqrt(np.maximum(np.diag(Ad @ cov_of(gkey[g]) @ Ad.T), 0.0))
            if cid in free_k:
                cov_k = cov_of(K(cid)) * k_scale[cid] ** 2  # back from [f, u0]/f₀
                bc.std_intrinsics = np.sqrt(np.maximum(np.diag(cov_k), 0.0))
            if cid in free_d:
                sd = np.sqrt(np.maximum(np.diag(cov_of(D(cid))), 0.0))
                bc.std_distortion = {t: float(x) for t, x in zip(free_d[cid], sd, strict=True)}
        bc.rms_before, bc.rms_after = rms0.get(cid, float("nan")), rms1.get(cid, float("nan"))
        out_cams.append(bc)
    poses = np.full((take.n_frames, 7), np.nan)
    for k in frames:
        p = result.atPose3(X(int(k)))
        poses[k, :3] = p.translation()
        qq = p.rotation().toQuaternion()
        poses[k, 3:] = [qq.x(), qq.y(), qq.z(), qq.w()]
    return BundleResult(
        Rig(tuple(new_cams)),
        out_cams,
        poses,
        int(frames.size),
        int(opt.iterations()),
        err0,
        err1,
        time.perf_counter() - t_start,
        gauge,
        warnings,
    )
