"""Camera-count sweep: accuracy of each method and the CRLB against the number of linear cameras.

This reproduces the document's Fig. 4 (accuracy improves as more detectors contribute): for every count
``n`` the scenario is simulated with its rig replaced by :func:`graphmocap.sim.rig_subset` ``(rig, n)``
(nested, spread-out subsets), the methods are run through :func:`graphmocap.tools.compare.compare`, and
the per-method error statistics and the Cramér–Rao bound are collected per count.

Pure: the scenario dict comes in already loaded, and the rig and bodies come in as objects (a scenario
dict from :func:`graphmocap.io.scenario.load_scenario` names them by path; load them with
:func:`graphmocap.io.scenario.load_rig` / :func:`~graphmocap.io.scenario.load_bodies` and pass
``rig=`` / ``bodies=``, or put the objects into the dict's ``rig`` / ``bodies`` keys).
Only synthetic-motion scenarios can be swept here (``motion.type: c3d`` needs the recording, i.e. file I/O).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence

import numpy as np

from graphmocap.core.model import Rig, RigidBody, Take
from graphmocap.sim.bodies import offset_marker_ids
from graphmocap.sim.rigs import rig_subset, rig_volume_center
from graphmocap.sim.simulate import simulate
from graphmocap.tools.compare import DEFAULT_METHODS, compare

__all__ = ["SWEEP_KEYS", "CRLB_KEYS", "resolve_rig", "resolve_bodies", "scenario_take", "sweep_cameras"]

#: Per-method statistics collected for every camera count (lists aligned with ``camera_counts``).
SWEEP_KEYS = ("rmse_translation_mm", "rmse_rotation_deg", "p95_translation_mm", "failed_frames")
#: CRLB statistics collected for every camera count.
CRLB_KEYS = ("rmse_translation_mm", "rmse_rotation_deg")

# scenario keys that are not simulator spec keys (the rest is passed to graphmocap.sim.simulate as is)
_NOT_SPEC = ("rig", "bodies", "path", "description")


def resolve_rig(scenario: dict, rig: Rig | None = None) -> Rig:
    """The rig of a scenario as an object: ``rig`` if given, else ``scenario['rig']`` if it is a :class:`Rig`.

    Raises
    ------
    TypeError
        Neither is a :class:`Rig` (e.g. the dict still holds the rig file's path).
    """
    if rig is not None:
        return rig
    r = scenario.get("rig")
    if isinstance(r, Rig):
        return r
    raise TypeError(
        f"sweep: the scenario's rig is {r!r}, not a Rig object; load it first "
        "(graphmocap.io.scenario.load_rig(scenario['rig'])) and pass rig=..."
    )


def resolve_bodies(scenario: dict, bodies: Sequence[RigidBody] | RigidBody | None = None) -> tuple[RigidBody, ...]:
    """The scenario's bodies as objects (``bodies`` if given, else ``scenario['bodies']``), IDs made unique.

    Marker IDs are offset per body (:func:`graphmocap.sim.offset_marker_ids`) exactly as
    :func:`graphmocap.io.scenario.simulate_scenario` does for body files.

    Raises
    ------
    TypeError
        The bodies are not :class:`RigidBody` objects (e.g. still file paths).
    """
    b = scenario.get("bodies") if bodies is None else bodies
    if isinstance(b, RigidBody):
        b = [b]
    if isinstance(b, str) or not isinstance(b, Sequence) or not b or not all(isinstance(x, RigidBody) for x in b):
        raise TypeError(
            f"sweep: the scenario's bodies are {b!r}, not RigidBody objects; load them first "
            "(graphmocap.io.scenario.load_bodies(file) for each file) and pass bodies=..."
        )
    return offset_marker_ids(list(b))


def scenario_take(
    scenario: dict,
    rig: Rig,
    bodies: Sequence[RigidBody],
    *,
    seed: int | None = None,
    frames: int | None = None,
    motion_center: np.ndarray | None = None,
) -> Take:
    """Simulate a synthetic-motion scenario dict with a given rig and bodies (pure).

    Builds the simulator spec from the scenario the way :func:`graphmocap.io.scenario.simulate_scenario`
    does (every key except ``rig``, ``bodies``, ``path``, ``description``), with a fresh
    ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    scenario : dict from :func:`graphmocap.io.scenario.load_scenario` (``motion.type`` must be ``synthetic``)
    rig : the cameras to simulate
    bodies : rigid bodies, marker IDs unique across bodies
    seed : overrides the scenario's seed
    frames : overrides the scenario's frame count / duration (shorter takes for sweeps)
    motion_center : (3,) centre of the synthetic motion (m); used only when the scenario's motion params
        give no ``center``. Pinning it keeps the true trajectory the same for every camera subset
        (the simulator's default is the volume centre of the rig it is given, which moves with the subset).

    Returns
    -------
    Take, with ``meta['rig_cameras']`` the number of cameras.
    """
    motion = scenario.get("motion") or {}
    if motion.get("type", "synthetic") != "synthetic":
        raise ValueError(
            f"sweep: scenario {scenario.get('name')!r} has motion type {motion.get('type')!r}; "
            "only synthetic motion can be re-simulated without file I/O"
        )
    seed = int(scenario.get("seed") or 0) if seed is None else int(seed)
    spec = {k: copy.deepcopy(v) for k, v in scenario.items() if k not in _NOT_SPEC}
    spec["seed"] = seed
    if frames is not None:
        if int(frames) < 1:
            raise ValueError(f"sweep: frames must be >= 1, got {frames}")
        spec["frames"] = int(frames)
        spec["duration_s"] = None
    params = dict((spec.get("motion") or {}).get("params") or {})
    if motion_center is not None and params.get("center") is None:
        params["center"] = np.asarray(motion_center, float).reshape(3).tolist()
        spec["motion"] = {**(spec.get("motion") or {"type": "synthetic"}), "params": params}
    take = simulate(spec, np.random.default_rng(seed), rig=rig, bodies=bodies)
    take.meta["rig_cameras"] = len(rig)
    return take


def _finite_or_none(x: object) -> float | int | None:
    """JSON-safe number: non-finite floats and missing values become ``None``."""
    if x is None:
        return None
    if isinstance(x, int | np.integer) and not isinstance(x, bool):
        return int(x)
    x = float(x)  # type: ignore[arg-type]
    return x if math.isfinite(x) else None


def sweep_cameras(
    scenario: dict,
    camera_counts: Sequence[int],
    methods: Sequence[str] = DEFAULT_METHODS,
    settings: dict | None = None,
    seed: int | None = None,
    *,
    frames: int | None = None,
    rig: Rig | None = None,
    bodies: Sequence[RigidBody] | None = None,
    lag_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Accuracy of ``methods`` and the CRLB for each number of cameras (the document's Fig. 4).

    For every ``n`` in ``camera_counts`` the scenario is simulated with the rig
    ``rig_subset(rig, n)`` — same seed and same true trajectory for every ``n`` (the synthetic motion's
    centre is pinned to the full rig's volume centre unless the scenario sets one) — and
    :func:`graphmocap.tools.compare.compare` runs the methods on it.

    Parameters
    ----------
    scenario : loaded scenario dict (synthetic motion); see the module docstring for the rig / bodies
    camera_counts : numbers of cameras, each in ``[1, len(rig)]``
    methods : tracking methods (``baseline``, ``fixed-lag``, ``batch``); with ``fixed-lag`` the
        zero-latency output ``fixed-lag-realtime`` is reported too
    settings : solver settings (``configs/solvers/*.yaml`` layout), passed to ``compare``
    seed : overrides the scenario's seed
    frames : overrides the scenario's frame count (shorter takes)
    rig, bodies : the loaded rig and bodies, when the scenario dict holds file paths
    lag_s : fixed-lag window (s), passed to ``compare``
    progress : called as ``progress(i, n)`` before camera count number ``i`` (0-based) with ``n`` cameras

    Returns
    -------
    dict (JSON-safe; statistics that are undefined — NaN — are ``None``)::

        {"scenario": name, "seed": int, "frames": int, "body": first body's name,
         "camera_counts": [n, ...],
         "methods": {METHOD: {"rmse_translation_mm": [...], "rmse_rotation_deg": [...],
                              "p95_translation_mm": [...], "failed_frames": [...]}},
         "crlb": {"rmse_translation_mm": [...], "rmse_rotation_deg": [...]},
         "bodies": {NAME: {"methods": {...}, "crlb": {...}}}}

    The top-level ``methods`` and ``crlb`` are those of the first body (``body``); ``bodies`` holds the
    same lists for every body. Lists are aligned with ``camera_counts``. RMSEs are over the frames each
    method estimated (``failed_frames`` counts the rest).
    """
    full_rig = resolve_rig(scenario, rig)
    body_objs = resolve_bodies(scenario, bodies)
    counts = [int(n) for n in camera_counts]
    if not counts:
        raise ValueError("sweep: camera_counts is empty")
    for n in counts:
        if not 1 <= n <= len(full_rig):
            raise ValueError(f"sweep: camera count {n} outside [1, {len(full_rig)}] (the rig has {len(full_rig)})")
    seed = int(scenario.get("seed") or 0) if seed is None else int(seed)
    center = rig_volume_center(full_rig)

    per_body: dict[str, dict] = {}
    n_frames = None
    for i, n in enumerate(counts):
        if progress is not None:
            progress(i, n)
        take = scenario_take(
            scenario, rig_subset(full_rig, n), body_objs, seed=seed, frames=frames, motion_center=center
        )
        n_frames = take.n_frames
        report = compare(take, methods, settings, lag_s=lag_s, name=scenario.get("name")).report
        for name, entry in report["bodies"].items():
            acc = per_body.setdefault(name, {"methods": {}, "crlb": {k: [None] * i for k in CRLB_KEYS}})
            for m, row in entry.items():
                if m == "crlb":
                    continue
                lists = acc["methods"].setdefault(m, {k: [None] * i for k in SWEEP_KEYS})
                for k in SWEEP_KEYS:
                    lists[k].append(_finite_or_none(row.get(k)))
            crlb = entry.get("crlb") or {}
            for k in CRLB_KEYS:
                acc["crlb"][k].append(_finite_or_none(crlb.get(k)))
            # a method missing at this count (cannot happen with compare, but keep the lists aligned)
            for lists in acc["methods"].values():
                for k in SWEEP_KEYS:
                    lists[k] += [None] * (i + 1 - len(lists[k]))

    first = body_objs[0].name
    return {
        "scenario": scenario.get("name"),
        "seed": seed,
        "frames": n_frames,
        "body": first,
        "camera_counts": counts,
        "methods": per_body[first]["methods"],
        "crlb": per_body[first]["crlb"],
        "bodies": per_body,
    }
