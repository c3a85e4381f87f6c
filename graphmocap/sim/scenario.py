"""Scenario → take (pure): the one builder behind ``graphmocap simulate``, ``sweep`` and studies.

A scenario is the dict :func:`graphmocap.io.scenario.load_scenario` returns (the YAML's keys with
defaults filled in). Every key except :data:`NOT_SPEC_KEYS` is passed to
:func:`graphmocap.sim.simulate.simulate` as its spec; the rig, the bodies and (for recorded motion)
the fitted clusters come in as objects, so nothing here reads a file.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from graphmocap.core.model import Rig, RigidBody, Take
from graphmocap.sim.bodies import ID_STRIDE, offset_marker_ids
from graphmocap.sim.motion import SampledMotion, lowpass_poses
from graphmocap.sim.recorded import ClusterFit, placement_transform
from graphmocap.sim.rigs import rig_volume_center
from graphmocap.sim.simulate import simulate

__all__ = [
    "NOT_SPEC_KEYS",
    "ScenarioError",
    "scenario_seed",
    "scenario_spec",
    "synthetic_take",
    "recorded_motion",
    "recorded_take",
]

#: Scenario keys that are not simulator spec keys (the rest is passed to ``simulate`` as is).
NOT_SPEC_KEYS = ("rig", "bodies", "path", "description")


class ScenarioError(ValueError):
    """An invalid scenario, rig or body file (the message names the file)."""


def scenario_seed(scenario: dict, seed: int | None = None) -> int:
    """``seed`` if given, else the scenario's ``seed`` (0 when absent)."""
    return int(scenario.get("seed") or 0) if seed is None else int(seed)


def scenario_spec(
    scenario: dict, seed: int | None = None, *, frames: int | None = None, motion_center: np.ndarray | None = None
) -> dict:
    """The simulator spec of a scenario: every key except :data:`NOT_SPEC_KEYS` (copied), ``seed`` resolved.

    Parameters
    ----------
    scenario : dict from :func:`graphmocap.io.scenario.load_scenario` (or built in code)
    seed : overrides the scenario's seed
    frames : overrides the scenario's frame count / duration (shorter takes for sweeps)
    motion_center : (3,) centre of the synthetic motion (m); used only when the scenario's motion params
        give no ``center``
    """
    spec = {k: copy.deepcopy(v) for k, v in scenario.items() if k not in NOT_SPEC_KEYS}
    spec["seed"] = scenario_seed(scenario, seed)
    if frames is not None:
        if int(frames) < 1:
            raise ValueError(f"scenario {scenario.get('name')!r}: frames must be >= 1, got {frames}")
        spec["frames"] = int(frames)
        spec["duration_s"] = None
    params = dict((spec.get("motion") or {}).get("params") or {})
    if motion_center is not None and params.get("center") is None:
        params["center"] = np.asarray(motion_center, float).reshape(3).tolist()
        spec["motion"] = {**(spec.get("motion") or {"type": "synthetic"}), "params": params}
    return spec


def synthetic_take(
    scenario: dict,
    rig: Rig,
    bodies: Sequence[RigidBody],
    *,
    seed: int | None = None,
    frames: int | None = None,
    motion_center: np.ndarray | None = None,
) -> Take:
    """Simulate a synthetic-motion scenario with a given rig and bodies, ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    scenario : scenario dict (``motion.type`` must be ``synthetic``)
    rig : the cameras to simulate
    bodies : rigid bodies as read from the scenario's body files; body ``k``'s marker IDs are offset by
        ``100·k`` (:func:`graphmocap.sim.bodies.offset_marker_ids`) so they are unique across files
    seed, frames, motion_center : see :func:`scenario_spec`; pinning ``motion_center`` keeps the true
        trajectory the same for every camera subset (the simulator's default is the volume centre of
        the rig it is given, which moves with the subset)
    """
    motion = scenario.get("motion") or {}
    if motion.get("type", "synthetic") != "synthetic":
        raise ValueError(
            f"scenario {scenario.get('name')!r} has motion type {motion.get('type')!r}; "
            "only synthetic motion can be simulated from objects alone (recorded motion: recorded_take)"
        )
    spec = scenario_spec(scenario, seed, frames=frames, motion_center=motion_center)
    return simulate(spec, np.random.default_rng(spec["seed"]), rig=rig, bodies=offset_marker_ids(list(bodies)))


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of (F, 3) samples over ``window`` frames, edges padded with the end values."""
    if window <= 1:
        return x.copy()
    h = window // 2
    xp = np.concatenate([np.repeat(x[:1], h, 0), x, np.repeat(x[-1:], window - 1 - h, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1, 3)), xp]), axis=0)
    return (c[window:] - c[:-window]) / window  # mean over [k − h, k − h + window)


def recorded_motion(
    params: dict, rig: Rig, fits: Sequence[ClusterFit], *, file_name: str, source: str = "scenario"
) -> tuple[dict, list[RigidBody], list[SampledMotion], list[np.ndarray], dict]:
    """Place fitted clusters of a recording in front of ``rig`` and turn them into simulator inputs.

    The clusters are moved by one rigid map (:func:`~graphmocap.sim.recorded.placement_transform`), optionally detrended
    (``placement.detrend_s``: the common slow drift is removed) and low-passed (``smooth_hz``).

    Parameters
    ----------
    params : the scenario's ``motion.params`` (``clusters``, ``placement``, ``frames``, ``gaps``,
        ``label_swaps``, ``smooth_hz``)
    rig : the cameras (the default placement centre is their volume centre)
    fits : one :class:`ClusterFit` per entry of ``params['clusters']``
    file_name : the recording's file name (for ``meta``)
    source : how errors name the scenario

    Returns
    -------
    spec additions (``rate_hz``, ``frames``, ``label_swaps`` as marker IDs), bodies, motions,
    per-body recorded visibility, and the ``real_motion`` meta entry.
    """
    swaps = params.get("label_swaps") or []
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
            raise ScenarioError(f"{source}: label swap {s} names a marker outside the clusters")
        if 0 <= int(s["frame"]) - start < n_frames:
            spec_swaps.append({"frame": int(s["frame"]) - start, "a": id_of_label[s["a"]], "b": id_of_label[s["b"]]})
    meta = {
        "file": file_name,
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


def recorded_take(
    scenario: dict, rig: Rig, fits: Sequence[ClusterFit], *, file_name: str, seed: int | None = None
) -> Take:
    """Simulate a recorded-motion scenario (``motion.type: c3d``) from its fitted clusters.

    The true motion, the recording's gaps and its label swaps come from :func:`recorded_motion`;
    ``take.meta['real_motion']`` describes the placement and the fits.
    """
    spec = scenario_spec(scenario, seed)
    rng = np.random.default_rng(spec["seed"])
    extra, bodies, motions, gaps, meta = recorded_motion(
        scenario["motion"]["params"], rig, fits, file_name=file_name, source=str(scenario.get("path"))
    )
    spec.update(extra)
    take = simulate(spec, rng, rig=rig, bodies=bodies, motion=motions, marker_visible=gaps)
    take.meta["real_motion"] = meta
    return take
