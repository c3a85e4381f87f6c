"""Put per-body runs of one take back together into the :class:`TrackResult` a whole-take run gives."""

from __future__ import annotations

import json

import numpy as np

from graphmocap.core.result import BodyTrack, TrackResult

__all__ = ["assemble_result", "LATENCY_KEYS", "SUMMED_KEYS", "TIMING_KEYS"]

#: Wall-clock info entries of the fixed-lag smoother: statistics over the per-frame update times of all
#: bodies (``extra['latency_s']``), recomputed over the bodies together.
LATENCY_KEYS = {
    "latency_ms_p50": lambda s: float(np.percentile(s, 50) * 1e3),
    "latency_ms_p99": lambda s: float(np.percentile(s, 99) * 1e3),
    "latency_ms_mean": lambda s: float(s.mean() * 1e3),
}
#: Wall-clock info entries that a whole-take run adds up over its bodies (the batch smoother's per-phase
#: ``seconds``: ``{"init": s, "graph": s, ...}``): summed per phase.
SUMMED_KEYS = ("seconds",)
#: Every wall-clock info entry (what differs between two runs of the same take).
TIMING_KEYS = (*LATENCY_KEYS, *SUMMED_KEYS)


def _per_body(values: list, bodies: list[str]) -> bool:
    """Whether each part's value is a mapping keyed by that part's own body (or empty)."""
    return all(isinstance(v, dict) and set(v) <= {b} for v, b in zip(values, bodies, strict=True))


def assemble_result(method: str, parts: list[tuple[BodyTrack, dict, float]]) -> TrackResult:
    """One result from one-body runs, in the take's body order.

    Parameters
    ----------
    method : the method name of every part.
    parts : per body ``(track, info, seconds)`` of a run over the take restricted to that body.

    Returns
    -------
    TrackResult equal to the run over the whole take except for wall-clock figures: ``seconds`` (and the
    per-phase :data:`SUMMED_KEYS` of ``info``) are the sums of the parts' (the bodies run one after
    another in a whole-take run), ``latency_ms_*`` are taken over every body's update times. Per-body info mappings (``q``, ``iterations``, ``resets``,
    ...) are merged in body order; every other info entry must be the same in all parts.

    Raises
    ------
    ValueError
        An info entry differs between bodies and is neither per-body nor a latency figure.
    """
    tracks = {t.body: t for t, _, _ in parts}
    bodies = [t.body for t, _, _ in parts]
    infos = [info for _, info, _ in parts]
    info: dict = {}
    for key in dict.fromkeys(k for i in infos for k in i):  # every key, in first-seen order
        values = [i.get(key) for i in infos]
        if key in LATENCY_KEYS:
            lat = [np.asarray(t.extra["latency_s"], float) for t, _, _ in parts if "latency_s" in t.extra]
            lat_all = np.concatenate(lat) if lat else np.zeros(0)
            info[key] = LATENCY_KEYS[key](lat_all) if lat_all.size else float("nan")
        elif key in SUMMED_KEYS and all(isinstance(v, dict) for v in values):
            info[key] = {
                k: float(sum(v.get(k, 0.0) for v in values)) for k in dict.fromkeys(k for v in values for k in v)
            }
        elif _per_body(values, bodies):
            info[key] = {b: v[b] for v, b in zip(values, bodies, strict=True) if b in v}
        elif len({json.dumps(v, sort_keys=True, default=repr) for v in values}) == 1:
            info[key] = values[0]
        else:
            raise ValueError(f"cannot assemble {method} result: info entry {key!r} differs between bodies")
    seconds = float(sum(s for _, _, s in parts))
    return TrackResult(method, tracks, seconds=seconds, info=info)
