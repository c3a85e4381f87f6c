"""Scenario files: load, validate and simulate (rig + bodies + motion + faults → :class:`Take`).

A scenario YAML (paths relative to the configs root, see :func:`graphmocap.io.configs.config_path`)::

    name: default
    rig: rigs/document_40.yaml
    bodies: bodies/plate_6.yaml          # a file or a list of files (synthetic motion only)
    rate_hz: 300
    duration_s: 10                       # or frames: 3000
    seed: 1
    noise_px: null                       # override every camera's reading noise (px)
    sigma_px: null                       # noise used for the reported plane sigma (default: actual)
    wrong_id_rate: 0.0
    wrong_id_scope: any                  # any | same_body | other_body
    dropouts: {bursts: 4, length_s: [0.05, 0.2], max_planes: [0, 3, 5, 1]}
    strobe: false
    occlusion: {facing: {normals: z, max_angle_deg: 80}, spans: {per_marker_per_s: 0.1, length_s: [0.05, 0.3]}}
    motion:
      type: synthetic                    # or c3d
      params: {spin_turns_per_s: [0.25, 0.1], ...}

Real recorded motion (``type: c3d``) takes the rate and frame count from the file::

    motion:
      type: c3d
      params:
        file: walkingOptiTrack.c3d       # relative to $GRAPHMOCAP_REAL_MOTION_DIR or ../shared/data/real-motion
        clusters: [{name: knee, labels: "Knee_Marker*"}, {name: foot, labels: "Foot_Marker*"}]
        frames: [0, 3361]                # optional window [start, stop) of file frames
        gaps: true                       # the recording's gaps become per-marker dropouts
        label_swaps: [{frame: 1952, a: Foot_Marker3, b: Foot_Marker5}]
        placement: {center: [0, 0, 1.0], up_axis: y, yaw_deg: 0, detrend_s: null}
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from graphmocap.core.model import LinearCamera, ModelError, Rig, RigidBody, Take
from graphmocap.io.c3d_motion import load_cluster, placement_transform, read_c3d_points, resolve_real_motion_file
from graphmocap.io.configs import config_path
from graphmocap.sim.bodies import ID_STRIDE, offset_marker_ids
from graphmocap.sim.motion import SampledMotion, lowpass_poses
from graphmocap.sim.rigs import rig_volume_center
from graphmocap.sim.simulate import simulate

__all__ = [
    "ScenarioError",
    "load_scenario",
    "load_rig",
    "load_bodies",
    "simulate_scenario",
    "simulate_scenario_file",
]


class ScenarioError(ValueError):
    """An invalid scenario, rig or body file (the message names the file)."""


_TOP_KEYS = {
    "name",
    "description",
    "rig",
    "bodies",
    "rate_hz",
    "frames",
    "duration_s",
    "start_time",
    "seed",
    "noise_px",
    "sigma_px",
    "wrong_id_rate",
    "wrong_id_scope",
    "dropouts",
    "strobe",
    "occlusion",
    "motion",
}
_DROPOUT_KEYS = {"bursts", "length_s", "max_planes", "margin_s"}
_OCCLUSION_KEYS = {"facing", "spans"}
_C3D_KEYS = {"file", "clusters", "frames", "gaps", "label_swaps", "placement", "min_markers", "smooth_hz"}
_PLACEMENT_KEYS = {"center", "up_axis", "yaw_deg", "detrend_s"}
_CAMERA_KEYS = {
    "id",
    "position",
    "rotation",
    "focal_length_px",
    "principal_point_px",
    "pixels",
    "noise_px",
    "max_range_m",
}


def _read_yaml(path: Path) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: expected a mapping at the top level")
    return data


def _check_keys(where: str, d: dict, allowed: set[str]) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _num(where: str, v: object, *, lo: float | None = None, hi: float | None = None, integer: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(f"{where}: expected a number, got {v!r}")
    if integer and int(v) != v:
        raise ScenarioError(f"{where}: expected an integer, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ScenarioError(f"{where}: {v!r} outside [{lo}, {hi}]")
    return float(v)


def load_scenario(path: str | Path) -> dict:
    """Read and validate a scenario YAML.

    Returns
    -------
    dict with every top-level key present (``None`` / defaults filled in), plus ``path`` (the resolved
    file). Raises :class:`ScenarioError` (naming the file) on any problem; ``FileNotFoundError`` if
    the file does not exist.
    """
    p = config_path(path)
    sc = _read_yaml(p)
    w = str(p)
    _check_keys(w, sc, _TOP_KEYS)
    out = {
        "name": str(sc.get("name", p.stem)),
        "description": sc.get("description"),
        "rig": sc.get("rig"),
        "bodies": sc.get("bodies"),
        "rate_hz": sc.get("rate_hz"),
        "frames": sc.get("frames"),
        "duration_s": sc.get("duration_s"),
        "start_time": float(sc.get("start_time", 0.0)),
        "seed": sc.get("seed", 0),
        "noise_px": sc.get("noise_px"),
        "sigma_px": sc.get("sigma_px"),
        "wrong_id_rate": sc.get("wrong_id_rate", 0.0),
        "wrong_id_scope": sc.get("wrong_id_scope", "any"),
        "dropouts": sc.get("dropouts"),
        "strobe": sc.get("strobe", False),
        "occlusion": sc.get("occlusion"),
        "motion": sc.get("motion"),
        "path": w,
    }
    if not isinstance(out["rig"], str):
        raise ScenarioError(f"{w}: 'rig' must be a path to a rig file")
    _num(f"{w}: seed", out["seed"], lo=0, integer=True)
    for k in ("noise_px", "sigma_px"):
        if out[k] is not None:
            _num(f"{w}: {k}", out[k], lo=0)
    _num(f"{w}: wrong_id_rate", out["wrong_id_rate"], lo=0, hi=1)
    if out["wrong_id_scope"] not in ("any", "same_body", "other_body"):
        raise ScenarioError(f"{w}: wrong_id_scope must be any, same_body or other_body")
    if not isinstance(out["strobe"], bool):
        raise ScenarioError(f"{w}: strobe must be true or false")
    if out["dropouts"] is not None:
        if not isinstance(out["dropouts"], dict):
            raise ScenarioError(f"{w}: dropouts must be a mapping")
        _check_keys(f"{w}: dropouts", out["dropouts"], _DROPOUT_KEYS)
        _num(f"{w}: dropouts.bursts", out["dropouts"].get("bursts", 0), lo=0, integer=True)
    if out["occlusion"] is not None:
        if not isinstance(out["occlusion"], dict):
            raise ScenarioError(f"{w}: occlusion must be a mapping")
        _check_keys(f"{w}: occlusion", out["occlusion"], _OCCLUSION_KEYS)
    m = out["motion"]
    if not isinstance(m, dict) or m.get("type") not in ("synthetic", "c3d"):
        raise ScenarioError(f"{w}: motion must be a mapping with type synthetic or c3d")
    _check_keys(f"{w}: motion", m, {"type", "params"})
    params = m.get("params") or {}
    if not isinstance(params, dict):
        raise ScenarioError(f"{w}: motion.params must be a mapping")
    if m["type"] == "synthetic":
        if out["bodies"] is None:
            raise ScenarioError(f"{w}: synthetic motion needs 'bodies'")
        if out["rate_hz"] is None:
            raise ScenarioError(f"{w}: synthetic motion needs 'rate_hz'")
        _num(f"{w}: rate_hz", out["rate_hz"], lo=1e-9)
        if (out["frames"] is None) == (out["duration_s"] is None):
            raise ScenarioError(f"{w}: give exactly one of 'frames' and 'duration_s'")
        if out["frames"] is not None:
            _num(f"{w}: frames", out["frames"], lo=1, integer=True)
        else:
            _num(f"{w}: duration_s", out["duration_s"], lo=1e-9)
    else:
        _check_keys(f"{w}: motion.params", params, _C3D_KEYS)
        if not isinstance(params.get("file"), str):
            raise ScenarioError(f"{w}: c3d motion needs params.file")
        clusters = params.get("clusters")
        if not isinstance(clusters, list) or not clusters:
            raise ScenarioError(f"{w}: c3d motion needs params.clusters: [{{name, labels}}, ...]")
        for c in clusters:
            if not isinstance(c, dict) or "name" not in c or "labels" not in c:
                raise ScenarioError(f"{w}: every cluster needs 'name' and 'labels'")
        if out["bodies"] is not None:
            raise ScenarioError(f"{w}: c3d motion fits the bodies from the recording; remove 'bodies'")
        for k in ("rate_hz", "frames", "duration_s"):
            if out[k] is not None:
                raise ScenarioError(f"{w}: c3d motion takes {k} from the file (use params.frames for a window)")
        _check_keys(f"{w}: motion.params.placement", params.get("placement") or {}, _PLACEMENT_KEYS)
    return out


def load_rig(path: str | Path) -> Rig:
    """Read a rig YAML ``cameras: [{id, position, rotation: [qx, qy, qz, qw], focal_length_px,
    principal_point_px, pixels, noise_px, max_range_m?}]``."""
    p = config_path(path)
    data = _read_yaml(p)
    cams = data.get("cameras")
    if not isinstance(cams, list) or not cams:
        raise ScenarioError(f"{p}: expected 'cameras: [...]'")
    out = []
    for i, c in enumerate(cams):
        try:
            _check_keys(f"{p}: camera {i}", c, _CAMERA_KEYS)
            out.append(
                LinearCamera(
                    id=int(c["id"]),
                    position=np.asarray(c["position"], float),
                    rotation=np.asarray(c["rotation"], float),
                    focal_length_px=float(c["focal_length_px"]),
                    principal_point_px=float(c["principal_point_px"]),
                    pixels=int(c["pixels"]),
                    noise_px=float(c.get("noise_px", 0.0)),
                    max_range_m=float(c.get("max_range_m", np.inf)),
                )
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ScenarioError(f"{p}: camera {i}: {e!r}") from e
    try:
        return Rig(tuple(out))
    except ModelError as e:
        raise ScenarioError(f"{p}: {e}") from e


def load_bodies(path: str | Path) -> tuple[RigidBody, ...]:
    """Read a body YAML ``bodies: [{name, markers: {ID: [x, y, z]}}]`` (metres)."""
    p = config_path(path)
    data = _read_yaml(p)
    items = data.get("bodies")
    if not isinstance(items, list) or not items:
        raise ScenarioError(f"{p}: expected 'bodies: [...]'")
    out = []
    for i, b in enumerate(items):
        try:
            out.append(
                RigidBody.from_mapping(str(b["name"]), {int(k): np.asarray(v, float) for k, v in b["markers"].items()})
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ScenarioError(f"{p}: body {i}: {e!r}") from e
    return tuple(out)


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of (F, 3) samples over ``window`` frames, edges padded with the end values."""
    if window <= 1:
        return x.copy()
    h = window // 2
    xp = np.concatenate([np.repeat(x[:1], h, 0), x, np.repeat(x[-1:], window - 1 - h, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1, 3)), xp]), axis=0)
    return (c[window:] - c[:-window]) / window  # mean over [k − h, k − h + window)


def _real_motion(sc: dict, rig: Rig) -> tuple[dict, list[RigidBody], list[SampledMotion], list[np.ndarray], dict]:
    """Fit the clusters of a c3d scenario; returns spec additions, bodies, motions, gaps and meta."""
    params = sc["motion"]["params"]
    path = resolve_real_motion_file(params["file"])
    data = read_c3d_points(path)
    swaps = params.get("label_swaps") or []
    fits = []
    for c in params["clusters"]:
        fits.append(
            load_cluster(
                path,
                c["labels"],
                frames=params.get("frames"),
                label_swaps=swaps,
                min_markers=int(params.get("min_markers", 3)),
                data=data,
            )
        )
    pl = params.get("placement") or {}
    center = pl.get("center")
    center = rig_volume_center(rig) if center is None else np.asarray(center, float)
    A, shift = placement_transform(
        [f.translations for f in fits],
        center,
        up_axis=pl.get("up_axis", "z"),
        yaw_deg=float(pl.get("yaw_deg", 0.0)),
        weights=[f.fitted for f in fits],
    )
    rate = fits[0].rate_hz
    n_frames = fits[0].n_frames
    trans = [f.translations @ A.T + shift for f in fits]  # t' = A t + s
    detrend_s = pl.get("detrend_s")
    if detrend_s:
        # remove the common slow drift (e.g. a wheelchair's travel, as if on a roller), keep the rest
        mean_t = np.mean(trans, axis=0)
        drift = _moving_average(mean_t, int(round(float(detrend_s) * rate))) - center
        trans = [t - drift for t in trans]
    rots = [np.einsum("ab,fbc->fac", A, f.rotations) for f in fits]  # R' = A R
    smooth_hz = params.get("smooth_hz")
    if smooth_hz:
        # the recording's own marker noise (0.3-2 mm cluster jitter) is not motion: low-pass the fitted
        # trajectory, as a biomechanics lab filters its marker data, before using it as the truth
        _num(f"{sc['path']}: motion.params.smooth_hz", smooth_hz, lo=0.1)
        sm = [lowpass_poses(rate, t, Rr, float(smooth_hz)) for t, Rr in zip(trans, rots, strict=True)]
        trans, rots = [s[0] for s in sm], [s[1] for s in sm]
    times = np.arange(n_frames) / rate
    bodies, motions, gaps = [], [], []
    labels_of_id: dict[int, str] = {}
    for k, (c, f, t) in enumerate(zip(params["clusters"], fits, trans, strict=True)):
        ids = ID_STRIDE * k + np.arange(1, len(f.labels) + 1)
        bodies.append(RigidBody(str(c["name"]), ids, f.body_points))
        motions.append(SampledMotion(times, t, rots[k]))
        gaps.append(f.visible if params.get("gaps", True) else np.ones_like(f.visible))
        labels_of_id.update({int(i): lab for i, lab in zip(ids, f.labels, strict=True)})
    id_of_label = {lab: i for i, lab in labels_of_id.items()}
    start = int((params.get("frames") or [0])[0])
    spec_swaps = []
    for s in swaps:
        if s["a"] not in id_of_label or s["b"] not in id_of_label:
            raise ScenarioError(f"{sc['path']}: label swap {s} names a marker outside the clusters")
        if 0 <= int(s["frame"]) - start < n_frames:
            spec_swaps.append({"frame": int(s["frame"]) - start, "a": id_of_label[s["a"]], "b": id_of_label[s["b"]]})
    meta = {
        "file": path.name,
        "frames": [start, start + n_frames],
        "placement": {"rotation": A.tolist(), "shift_m": shift.tolist(), "detrend_s": detrend_s},
        "smooth_hz": smooth_hz,
        "marker_labels": {str(i): lab for i, lab in labels_of_id.items()},
        "clusters": {
            b.name: {
                "labels": f.labels,
                "rigidity_rms_m": f.rms_m,
                "fitted_frames": int(f.fitted.sum()),
                "truth_interpolated_frames": np.flatnonzero(~f.fitted).tolist(),
                "gap_samples": int((~f.visible).sum()),
            }
            for b, f in zip(bodies, fits, strict=True)
        },
    }
    return {"rate_hz": rate, "frames": n_frames, "label_swaps": spec_swaps}, bodies, motions, gaps, meta


def simulate_scenario(sc: dict, seed: int | None = None) -> Take:
    """Simulate a scenario dict from :func:`load_scenario` (``seed`` overrides the scenario's seed)."""
    seed = int(sc.get("seed") or 0) if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    rig = load_rig(sc["rig"])
    spec = {k: v for k, v in sc.items() if k not in ("rig", "bodies", "path", "description")}
    spec["seed"] = seed
    real_meta = None
    if sc["motion"]["type"] == "synthetic":
        files = [sc["bodies"]] if isinstance(sc["bodies"], str) else list(sc["bodies"])
        bodies: Sequence[RigidBody] = offset_marker_ids([b for f in files for b in load_bodies(f)])
        take = simulate(spec, rng, rig=rig, bodies=bodies)
    else:
        extra, bodies, motions, gaps, real_meta = _real_motion(sc, rig)
        spec.update(extra)
        take = simulate(spec, rng, rig=rig, bodies=bodies, motion=motions, marker_visible=gaps)
    take.meta["scenario_file"] = sc.get("path")
    take.meta["rig_file"] = sc["rig"]
    if real_meta is not None:
        take.meta["real_motion"] = real_meta
    return take


def simulate_scenario_file(path: str | Path, seed: int | None = None) -> Take:
    """Load a scenario YAML and simulate it; ``seed`` (if given) overrides the scenario's seed."""
    return simulate_scenario(load_scenario(path), seed)
