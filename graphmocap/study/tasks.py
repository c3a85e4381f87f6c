"""The functions the Dask workers run. Arguments are paths, plain settings and numpy data; results
are numpy data and plain dicts (no GTSAM objects cross a process boundary).

Per take the graph is::

    load_take(take_dir) ─┬─ take_info        (small: frames, bodies, input files; to the client)
                         ├─ take_header      (the take without observations, for the result files)
                         └─ take_piece(i) ── track_body(i) ─┐   one per body
                                                            └─ write_take_result (all bodies)

An error in the data (a malformed file, a solver exception) is returned as ``{"ok": False, "error":
..., "cacheable": ...}`` rather than raised, so it becomes a row of the summary; ``cacheable`` is false
for errors that may not repeat (operating-system and memory errors), which a rerun retries.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from pathlib import Path

import numpy as np

__all__ = ["load_take", "take_info", "take_header", "take_piece", "track_body", "write_take_result", "failure"]

#: Accuracy figures of a body with truth (summary columns): RMSE over the frames with an estimate, the RMS of
#: the per-frame CRLB, and the per-frame efficiency |t error| / CRLB (median, 99th percentile).
METRICS = ("rmse_translation_mm", "rmse_rotation_deg", "crlb_translation_mm", "crlb_ratio_median", "crlb_ratio_p99")
#: ``BodyTrack.extra`` entries worth shipping back: the written real-time output and the update times.
_EXTRA_KEPT = ("realtime_position", "realtime_quat", "latency_s")


def failure(exc: BaseException) -> dict:
    """The error record of ``exc``: one line, the exception type named unless it is a file-format error."""
    from graphmocap.io.errors import TakeFormatError

    text = str(exc) if isinstance(exc, TakeFormatError) else f"{type(exc).__name__}: {exc}"
    return {"ok": False, "error": " ".join(text.split()), "cacheable": not isinstance(exc, OSError | MemoryError)}


def load_take(take_dir: str) -> dict:
    """Read a take; returns ``{"ok", "take", "inputs", "load_s"}`` or an error record (with ``inputs``).

    ``inputs`` (see :func:`graphmocap.study.manifest.input_record`) is taken before the files are read,
    so a file changed during the run makes the manifest stale rather than wrongly up to date.
    """
    from graphmocap.io.take_io import read_take
    from graphmocap.study.manifest import input_record

    inputs = None
    try:
        inputs = input_record(Path(take_dir))
        t0 = time.perf_counter()
        take = read_take(take_dir)
        return {"ok": True, "take": take, "inputs": inputs, "load_s": time.perf_counter() - t0}
    except Exception as exc:  # any failure of one take is that take's row, not the study's end
        return failure(exc) | {"inputs": inputs}


def take_info(loaded: dict) -> dict:
    """What the client needs to plan the take: ``ok``, ``frames``, ``bodies``, ``inputs``, ``load_s``."""
    if not loaded["ok"]:
        return loaded
    take = loaded["take"]
    bodies = [b.name for b in take.bodies]
    return {
        "ok": True,
        "frames": take.n_frames,
        "bodies": bodies,
        "inputs": loaded["inputs"],
        "load_s": loaded["load_s"],
    }


def take_header(loaded: dict):
    """The take without observations or truth (what :func:`write_result` writes next to the tracks)."""
    from graphmocap.core.model import Observations

    return dataclasses.replace(loaded["take"], observations=Observations.empty(), truth={})


def take_piece(loaded: dict, body: str):
    """The take restricted to one body (:meth:`Take.with_bodies`)."""
    return loaded["take"].with_bodies([body])


def track_body(piece, job: dict) -> dict:
    """Track the one body of ``piece`` with ``job`` (``method``, ``settings``, ``direction``, ``lag_s``).

    Returns
    -------
    ``{"ok": True, "track": BodyTrack, "info": dict, "seconds": float, "metrics": dict}`` or an error
    record. ``metrics`` holds :data:`METRICS` (NaN without truth for the body).
    """
    from graphmocap.tools.track import run_method

    name = piece.bodies[0].name
    try:
        res = run_method(piece, job["method"], job["settings"], direction=job["direction"], lag_s=job["lag_s"])
        track = res.tracks[name]
        metrics = _metrics(piece, track)
    except Exception as exc:  # a degenerate body fails its take, never the study
        return failure(exc)
    slim = dataclasses.replace(
        track, covariance=None, extra={k: track.extra[k] for k in _EXTRA_KEPT if k in track.extra}
    )
    return {"ok": True, "track": slim, "info": res.info, "seconds": float(res.seconds), "metrics": metrics}


def _metrics(piece, track) -> dict:
    """Accuracy against the take's truth (``graphmocap evaluate``'s figures), NaN without truth."""
    from graphmocap.core.crlb import crlb_summary, frame_bounds
    from graphmocap.tools.evaluate import evaluate_track

    out = dict.fromkeys(METRICS, float("nan"))
    truth = piece.truth.get(track.body)
    if truth is None:
        return out
    bounds = frame_bounds(piece, track.body)  # per-frame CRLB from each frame's own planes (None: no sigma)
    ev = evaluate_track(track, truth, None if bounds is None else bounds["translation_m"])
    out.update({k: ev[k] for k in METRICS if k in ev})
    if bounds is not None:
        out["crlb_translation_mm"] = crlb_summary(bounds)["translation_mm"]
    return out


def write_take_result(header, outcomes: list[dict], job: dict, final_dir: str, state_dir: str) -> dict:
    """Assemble the bodies' outcomes and write the take's result folder atomically.

    The folder is written to ``state_dir/tmp/<random>`` and renamed to ``final_dir``
    (:func:`graphmocap.study.manifest.replace_folder`). Nothing is written when a body failed.

    Returns
    -------
    ``{"ok": True, "bodies": [per body {"frames", "counts", "seconds", "metrics"}]}`` or an error record
    (with ``"body"`` naming the body that failed, when one did).
    """
    import shutil

    from graphmocap.core.result import STATUSES
    from graphmocap.io.results import write_result
    from graphmocap.study.assemble import assemble_result
    from graphmocap.study.manifest import replace_folder

    for name, out in zip([b.name for b in header.bodies], outcomes, strict=True):
        if not out["ok"]:
            return out | {"body": name}
    tmp = Path(state_dir) / "tmp" / uuid.uuid4().hex
    try:
        if outcomes:
            result = assemble_result(job["method"], [(o["track"], o["info"], o["seconds"]) for o in outcomes])
        else:  # a take without bodies: nothing to split
            from graphmocap.tools.track import run_method

            result = run_method(header, job["method"], job["settings"], direction=job["direction"], lag_s=job["lag_s"])
        write_result(result, tmp, header)
        replace_folder(tmp, Path(final_dir), Path(state_dir) / "trash")
    except Exception as exc:  # a write error fails this take only
        shutil.rmtree(tmp, ignore_errors=True)
        return failure(exc)
    bodies = []
    for o in outcomes:
        st = np.asarray(o["track"].status)
        counts = {s: int(np.sum(st == s)) for s in STATUSES}
        bodies.append({"frames": int(st.size), "counts": counts, "seconds": o["seconds"], "metrics": o["metrics"]})
    return {"ok": True, "bodies": bodies}
