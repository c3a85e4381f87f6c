"""Camera-count sweep: accuracy of each method and the CRLB against the number of linear cameras.

This reproduces the document's Fig. 4 (accuracy improves as more detectors contribute): for every count
``n`` the scenario is simulated with its rig replaced by :func:`graphmocap.sim.rig_subset` ``(rig, n)``
(nested, spread-out subsets), the methods are run through :func:`graphmocap.tools.compare.compare`, and
the per-method error statistics and the Cramér–Rao bound are collected per count.

Pure: the scenario dict comes in already loaded, and the rig and bodies come in as objects (a scenario
dict from :func:`graphmocap.io.scenario.load_scenario` names them by path; load them with
:func:`graphmocap.io.scenario.scenario_rig` / :func:`~graphmocap.io.scenario.scenario_bodies` and pass
``rig=`` / ``bodies=``, or put the objects into the dict's ``rig`` / ``bodies`` keys). Each take is
built by :func:`graphmocap.sim.scenario.synthetic_take`, as ``graphmocap simulate`` builds it.
Only synthetic-motion scenarios can be swept here (``motion.type: c3d`` needs the recording, i.e. file I/O).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from graphmocap.core.model import Rig, RigidBody, Take
from graphmocap.sim.rigs import rig_subset, rig_volume_center
from graphmocap.sim.scenario import scenario_seed, synthetic_take
from graphmocap.tools.compare import DEFAULT_METHODS, compare

__all__ = ["SWEEP_KEYS", "CRLB_KEYS", "resolve_rig", "resolve_bodies", "scenario_take", "sweep_cameras"]

#: Per-method statistics collected for every camera count (lists aligned with ``camera_counts``).
SWEEP_KEYS = ("rmse_translation_mm", "rmse_rotation_deg", "p95_translation_mm", "failed_frames")
#: CRLB statistics collected for every camera count.
CRLB_KEYS = ("rmse_translation_mm", "rmse_rotation_deg")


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
        "(graphmocap.io.scenario.scenario_rig(scenario)) and pass rig=..."
    )


def resolve_bodies(scenario: dict, bodies: Sequence[RigidBody] | RigidBody | None = None) -> tuple[RigidBody, ...]:
    """The scenario's bodies as objects (``bodies`` if given, else ``scenario['bodies']``).

    Their marker IDs are made unique per body when the take is simulated
    (:func:`graphmocap.sim.scenario.synthetic_take`).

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
            "(graphmocap.io.scenario.scenario_bodies(scenario)) and pass bodies=..."
        )
    return tuple(b)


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

    :func:`graphmocap.sim.scenario.synthetic_take` (the builder ``graphmocap simulate`` uses), with
    ``meta['rig_cameras']`` the number of cameras.
    """
    take = synthetic_take(scenario, rig, bodies, seed=seed, frames=frames, motion_center=motion_center)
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
    seed = scenario_seed(scenario, seed)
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
