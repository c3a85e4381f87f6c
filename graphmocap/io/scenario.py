"""Scenario files: load and validate a scenario YAML, read the files it names, simulate it.

The take itself is built by :mod:`graphmocap.sim.scenario` (pure); this module only reads files.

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
    strobe: false                        # true (marker j at t + j·Δt/M) | irregular (every plane its own time)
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

from pathlib import Path

from graphmocap.core.model import Rig, RigidBody, Take
from graphmocap.io.c3d_motion import load_cluster, read_c3d_points, resolve_real_motion_file
from graphmocap.io.configs import config_path
from graphmocap.io.schema import read_bodies, read_rig
from graphmocap.io.yaml_doc import YamlDoc, YMap, plain_yaml
from graphmocap.sim.recorded import ClusterFit
from graphmocap.sim.scenario import ScenarioError, recorded_take, synthetic_take

__all__ = [
    "ScenarioError",
    "load_scenario",
    "scenario_rig",
    "scenario_bodies",
    "scenario_clusters",
    "simulate_scenario",
    "simulate_scenario_file",
]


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


def _at(w: str, m: object, key: str | None = None) -> str:
    """``file:line`` of ``m[key]`` (or of the mapping ``m``) when the YAML recorded it, else ``file``."""
    if isinstance(m, YMap):
        return f"{w}:{m.lines[key] if key in m.lines else m.line}"
    return w


def _check_keys(w: str, d: dict, allowed: set[str], what: str = "") -> None:
    unknown = [k for k in d if k not in allowed]
    if unknown:
        raise ScenarioError(
            f"{_at(w, d, unknown[0])}: {what}unknown key(s) {sorted(map(str, unknown))}; allowed: {sorted(allowed)}"
        )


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
    file). Raises :class:`ScenarioError` (``file:line: message``) on any problem, a
    :class:`~graphmocap.io.errors.TakeFormatError` for a file that is no YAML mapping, and
    ``FileNotFoundError`` if the file does not exist.
    """
    p = config_path(path)
    w = str(p)
    sc = YamlDoc(p, w).load()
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
        raise ScenarioError(f"{_at(w, sc, 'rig')}: 'rig' must be a path to a rig file")
    _num(f"{_at(w, sc, 'seed')}: seed", out["seed"], lo=0, integer=True)
    for k in ("noise_px", "sigma_px"):
        if out[k] is not None:
            _num(f"{_at(w, sc, k)}: {k}", out[k], lo=0)
    _num(f"{_at(w, sc, 'wrong_id_rate')}: wrong_id_rate", out["wrong_id_rate"], lo=0, hi=1)
    if out["wrong_id_scope"] not in ("any", "same_body", "other_body"):
        raise ScenarioError(f"{_at(w, sc, 'wrong_id_scope')}: wrong_id_scope must be any, same_body or other_body")
    if not isinstance(out["strobe"], bool) and out["strobe"] != "irregular":
        raise ScenarioError(f"{_at(w, sc, 'strobe')}: strobe must be true, false or irregular")
    if out["dropouts"] is not None:
        if not isinstance(out["dropouts"], dict):
            raise ScenarioError(f"{_at(w, sc, 'dropouts')}: dropouts must be a mapping")
        _check_keys(w, out["dropouts"], _DROPOUT_KEYS, "dropouts: ")
        _num(
            f"{_at(w, out['dropouts'], 'bursts')}: dropouts.bursts",
            out["dropouts"].get("bursts", 0),
            lo=0,
            integer=True,
        )
    if out["occlusion"] is not None:
        if not isinstance(out["occlusion"], dict):
            raise ScenarioError(f"{_at(w, sc, 'occlusion')}: occlusion must be a mapping")
        _check_keys(w, out["occlusion"], _OCCLUSION_KEYS, "occlusion: ")
    m = out["motion"]
    if not isinstance(m, dict) or m.get("type") not in ("synthetic", "c3d"):
        raise ScenarioError(f"{_at(w, sc, 'motion')}: motion must be a mapping with type synthetic or c3d")
    _check_keys(w, m, {"type", "params"}, "motion: ")
    params = m.get("params") or {}
    if not isinstance(params, dict):
        raise ScenarioError(f"{_at(w, m, 'params')}: motion.params must be a mapping")
    if m["type"] == "synthetic":
        if out["bodies"] is None:
            raise ScenarioError(f"{_at(w, m)}: synthetic motion needs 'bodies'")
        if out["rate_hz"] is None:
            raise ScenarioError(f"{_at(w, m)}: synthetic motion needs 'rate_hz'")
        _num(f"{_at(w, sc, 'rate_hz')}: rate_hz", out["rate_hz"], lo=1e-9)
        if (out["frames"] is None) == (out["duration_s"] is None):
            raise ScenarioError(f"{_at(w, sc)}: give exactly one of 'frames' and 'duration_s'")
        if out["frames"] is not None:
            _num(f"{_at(w, sc, 'frames')}: frames", out["frames"], lo=1, integer=True)
        else:
            _num(f"{_at(w, sc, 'duration_s')}: duration_s", out["duration_s"], lo=1e-9)
    else:
        _check_keys(w, params, _C3D_KEYS, "motion.params: ")
        if not isinstance(params.get("file"), str):
            raise ScenarioError(f"{_at(w, params, 'file')}: c3d motion needs params.file")
        clusters = params.get("clusters")
        if not isinstance(clusters, list) or not clusters:
            raise ScenarioError(
                f"{_at(w, params, 'clusters')}: c3d motion needs params.clusters: [{{name, labels}}, ...]"
            )
        for c in clusters:
            if not isinstance(c, dict) or "name" not in c or "labels" not in c:
                raise ScenarioError(f"{_at(w, c)}: every cluster needs 'name' and 'labels'")
        if out["bodies"] is not None:
            raise ScenarioError(
                f"{_at(w, sc, 'bodies')}: c3d motion fits the bodies from the recording; remove 'bodies'"
            )
        for k in ("rate_hz", "frames", "duration_s"):
            if out[k] is not None:
                raise ScenarioError(
                    f"{_at(w, sc, k)}: c3d motion takes {k} from the file (use params.frames for a window)"
                )
        _check_keys(w, params.get("placement") or {}, _PLACEMENT_KEYS, "motion.params.placement: ")
        if params.get("smooth_hz"):
            _num(f"{_at(w, params, 'smooth_hz')}: motion.params.smooth_hz", params["smooth_hz"], lo=0.1)
    return {k: plain_yaml(v) for k, v in out.items()}  # plain dicts and lists, as yaml.safe_load gives


def scenario_rig(sc: dict) -> Rig:
    """The scenario's rig, read from the file it names (:func:`graphmocap.io.schema.read_rig`)."""
    p = config_path(sc["rig"])
    return read_rig(p, display=str(p))[0]


def scenario_bodies(sc: dict) -> list[RigidBody]:
    """The bodies of a synthetic-motion scenario, read from its body file(s) in order
    (:func:`graphmocap.io.schema.read_bodies`; the simulation makes their marker IDs unique)."""
    files = [sc["bodies"]] if isinstance(sc["bodies"], str) else list(sc["bodies"])
    paths = [config_path(f) for f in files]
    return [b for p in paths for b in read_bodies(p, display=str(p))]


def scenario_clusters(sc: dict) -> tuple[list[ClusterFit], Path]:
    """The fitted clusters of a recorded-motion scenario (``motion.type: c3d``) and the recording's path."""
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
    return fits, path


def simulate_scenario(sc: dict, seed: int | None = None) -> Take:
    """Simulate a scenario dict from :func:`load_scenario` (``seed`` overrides the scenario's seed)."""
    rig = scenario_rig(sc)
    if sc["motion"]["type"] == "synthetic":
        take = synthetic_take(sc, rig, scenario_bodies(sc), seed=seed)
    else:
        fits, path = scenario_clusters(sc)
        take = recorded_take(sc, rig, fits, file_name=path.name, seed=seed)
    take.meta["scenario_file"] = sc.get("path")
    take.meta["rig_file"] = sc["rig"]
    return take


def simulate_scenario_file(path: str | Path, seed: int | None = None) -> Take:
    """Load a scenario YAML and simulate it; ``seed`` (if given) overrides the scenario's seed."""
    return simulate_scenario(load_scenario(path), seed)
