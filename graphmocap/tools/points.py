"""Library jobs of marker tracking without a rigid body: run, evaluate, compare (``track --points``)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import numpy as np

from graphmocap.core.model import Take
from graphmocap.points import POINT_METHODS, PointsConfig, PointsResult, PointTrack, track_points
from graphmocap.points.crlb import marker_frame_crlb
from graphmocap.points.planes import marker_planes
from graphmocap.points.truth import marker_truth

__all__ = [
    "run_points",
    "point_bounds",
    "evaluate_points",
    "compare_points",
    "realtime_point_track",
    "realtime_points_result",
    "points_table",
    "parse_markers",
    "live_points_q",
]


def parse_markers(text: str | None) -> list[int] | None:
    """``"3,5,7"`` → ``[3, 5, 7]`` (``None``/empty: every marker)."""
    if text is None or not text.strip():
        return None
    out = []
    for tok in text.split(","):
        tok = tok.strip()
        if not tok:
            continue
        try:
            out.append(int(tok))
        except ValueError:
            raise ValueError(f"--markers: {tok!r} is not an integer marker ID") from None
    return out


def run_points(
    take: Take,
    method: str,
    settings: dict | None = None,
    *,
    markers: Sequence[int] | None = None,
    lag_s: float | None = None,
    progress: Callable[[int], None] | None = None,
) -> PointsResult:
    """Track single markers of ``take`` with ``method`` (``baseline``, ``fixed-lag`` or ``batch``).

    ``settings`` has the layout of ``configs/solvers/*.yaml`` (see :meth:`PointsConfig.from_settings`);
    ``lag_s`` overrides the fixed-lag window.
    """
    cfg = PointsConfig.from_settings(settings, lag_s=lag_s)
    return track_points(take, method, cfg, markers=markers, progress=progress)


def point_bounds(take: Take, markers: Sequence[int], *, rig_noise: bool = True) -> dict[int, np.ndarray]:
    """Per-frame CRLB ``sqrt(tr Λ⁻¹)`` (m) of each marker at its true position, ``Λ = Σ n nᵀ/σ²`` over the
    frame's planes of that marker (rows in ``take.meta['wrong_id_rows']`` excluded). With ``rig_noise`` and a
    rig, ``σ`` is the camera's reading noise mapped to a distance at the true position (as for bodies,
    :func:`graphmocap.core.crlb.frame_crlb`); else the take's sigma. NaN where the frame is not bounded."""
    truth = marker_truth(take)
    planes = marker_planes(take, markers, float("nan"))
    wrong = np.zeros(len(take.observations), bool)
    w = take.meta.get("wrong_id_rows")
    if w is not None and len(w):
        wrong[np.asarray(w, np.int64)] = True
    out = {}
    cams = {} if take.rig is None else {c.id: c for c in take.rig.cameras}
    for m in markers:
        mp = planes[m]
        keep = ~wrong[mp.rows]
        sig = take.observations.sigma[mp.rows].copy()
        if m in truth and rig_noise and cams:
            p_true = truth[m][mp.frame]
            for cid, cam in cams.items():
                sel = mp.camera == cid
                if cam.noise_px > 0 and sel.any():
                    sig[sel] = cam.plane_sigma(p_true[sel])
        keep &= np.isfinite(sig) & (sig > 0)
        out[m] = marker_frame_crlb(mp.frame[keep], mp.normal[keep], sig[keep], take.n_frames)
    return out


def _stats(e_m: np.ndarray) -> dict:
    e = e_m * 1e3
    nan = float("nan")
    if e.size == 0:
        return {"rmse_mm": nan, "median_mm": nan, "p95_mm": nan, "max_mm": nan, "frames": 0}
    return {
        "rmse_mm": float(np.sqrt(np.mean(e**2))),
        "median_mm": float(np.median(e)),
        "p95_mm": float(np.percentile(e, 95)),
        "max_mm": float(np.max(e)),
        "frames": int(e.size),
    }


def evaluate_points(result: PointsResult, take: Take, *, bounds: dict[int, np.ndarray] | None = None) -> dict:
    """Accuracy of a marker-tracking result against the take's marker truth.

    Returns
    -------
    ``{"method", "markers": {id: summary}, "all": summary}`` where a summary has ``rmse_mm``, ``median_mm``,
    ``p95_mm``, ``max_mm`` and ``frames`` over the frames with an estimate and truth, ``failed_frames``,
    ``solved``/``predicted`` (the same statistics by status), and the per-frame efficiency against the CRLB
    (``crlb_ratio_median``, ``crlb_ratio_p99``, ``crlb_ratio_max``, ``crlb_frames``: error / bound on the
    frames the bound covers). Markers without truth are skipped.
    """
    truth = marker_truth(take)
    ids = [m for m in result.markers if m in truth]
    if bounds is None:
        bounds = point_bounds(take, ids)
    per: dict[str, dict] = {}
    pooled: dict[str, list] = {"all": [], "solved": [], "predicted": [], "ratio": []}
    failed_total = 0
    for m in ids:
        tr = result.tracks[m]
        err = np.linalg.norm(tr.position - truth[m], axis=1)
        ok = np.isfinite(err) & (tr.status != "failed")
        s = _stats(err[ok])
        s["failed_frames"] = int(np.sum(tr.status == "failed"))
        failed_total += s["failed_frames"]
        for st in ("solved", "predicted"):
            s[st] = _stats(err[ok & (tr.status == st)])
            pooled[st].append(err[ok & (tr.status == st)])
        b = bounds.get(m)
        ratio = np.zeros(0)
        if b is not None:
            rb = ok & np.isfinite(b) & (b > 0)
            ratio = err[rb] / b[rb]
        s.update(_ratio_stats(ratio))
        pooled["all"].append(err[ok])
        pooled["ratio"].append(ratio)
        per[str(m)] = s
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in pooled.items()}
    overall = _stats(cat["all"])
    overall["failed_frames"] = failed_total
    overall["solved"] = _stats(cat["solved"])
    overall["predicted"] = _stats(cat["predicted"])
    overall.update(_ratio_stats(cat["ratio"]))
    return {"method": result.method, "markers": per, "all": overall}


def _ratio_stats(r: np.ndarray) -> dict:
    nan = float("nan")
    return {
        "crlb_ratio_median": float(np.median(r)) if r.size else nan,
        "crlb_ratio_p99": float(np.percentile(r, 99)) if r.size else nan,
        "crlb_ratio_max": float(np.max(r)) if r.size else nan,
        "crlb_frames": int(r.size),
    }


def realtime_point_track(track: PointTrack) -> PointTrack:
    """The zero-latency output of a fixed-lag marker track as a track of its own."""
    rt = copy.copy(track)
    rt.position = track.extra["realtime_position"]
    rt.std = track.extra["realtime_std"]
    rt.status = track.extra["realtime_status"]
    rt.extra = {}
    return rt


def realtime_points_result(result: PointsResult) -> PointsResult:
    """The ``fixed-lag-realtime`` result of a fixed-lag run."""
    return PointsResult(
        "fixed-lag-realtime",
        {m: realtime_point_track(t) for m, t in result.tracks.items()},
        result.seconds,
        result.info,
    )


def compare_points(
    take: Take,
    methods: Sequence[str] = POINT_METHODS,
    settings: dict | None = None,
    *,
    markers: Sequence[int] | None = None,
    lag_s: float | None = None,
    name: str = "",
) -> tuple[dict, dict[str, PointsResult]]:
    """Run ``methods`` on ``take`` and evaluate each (``fixed-lag-realtime`` added after ``fixed-lag``).

    Returns
    -------
    report ``{"take", "frames", "markers", "methods": {method: evaluate_points(...)["all"] | {"seconds",
    "marker_frames_per_s"}}}`` and the results by method.
    """
    results: dict[str, PointsResult] = {}
    for m in methods:
        if m not in POINT_METHODS:
            raise ValueError(f"unknown method {m!r}; choose from {', '.join(POINT_METHODS)}")
        results[m] = run_points(take, m, settings, markers=markers, lag_s=lag_s)
        if m == "fixed-lag":
            results["fixed-lag-realtime"] = realtime_points_result(results[m])
    ids = next(iter(results.values())).markers if results else []
    truth = marker_truth(take)
    bounds = point_bounds(take, [m for m in ids if m in truth])
    report = {"take": name, "frames": int(take.n_frames), "markers": ids, "methods": {}}
    for meth, res in results.items():
        ev = evaluate_points(res, take, bounds=bounds)["all"] if truth else {}
        mf = take.n_frames * len(ids)
        ev["seconds"] = res.seconds
        ev["marker_frames_per_s"] = mf / res.seconds if res.seconds > 0 else float("nan")
        ev["frames_with_estimate"] = int(sum(int(t.valid.sum()) for t in res.tracks.values()))
        report["methods"][meth] = ev
    return report, results


def points_table(report: dict) -> str:
    """A text table of a :func:`compare_points` report."""
    head = f"{'method':<20} {'RMSE mm':>9} {'p95 mm':>9} {'max mm':>9} {'est. frames':>11} {'failed':>7} {'CRLB med':>9} {'mf/s':>10}"
    lines = [f"take {report.get('take', '')}: {report['frames']} frames, markers {report['markers']}", head]
    for meth, s in report["methods"].items():
        lines.append(
            f"{meth:<20} {s.get('rmse_mm', float('nan')):>9.4f} {s.get('p95_mm', float('nan')):>9.4f} "
            f"{s.get('max_mm', float('nan')):>9.4f} {s['frames_with_estimate']:>11d} {s.get('failed_frames', 0):>7d} "
            f"{s.get('crlb_ratio_median', float('nan')):>9.3f} {s['marker_frames_per_s']:>10,.0f}"
        )
    return "\n".join(lines)


def live_points_q(
    cfg: PointsConfig, q_from: str | None, config_given: bool
) -> tuple[float | dict[int, float], str | None]:
    """The numeric ``q`` of ``live --points`` (``auto`` needs a whole take) and a note line (or None).

    ``q_from``: the per-marker ``q`` of an offline ``graphmocap track --points`` result folder (``info.q`` of its
    ``result.json``). Otherwise ``cfg.q`` must be a number; without ``--config`` the default ``auto`` becomes 0.05
    (m²/s³, the bodies' fallback) with a note. Raises ValueError with one line.
    """
    import json
    from pathlib import Path

    if q_from is not None:
        path = Path(q_from) / "result.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"{path}: file not found (--q-from needs a result folder of `track --points`)") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{exc.lineno}: invalid JSON ({exc.msg})") from None
        q = (doc.get("info") or {}).get("q") if isinstance(doc, dict) else None
        if doc.get("format") != "graphmocap-points" or not isinstance(q, dict) or not q:
            raise ValueError(f"{path}: no info.q per marker (not a `track --points --method fixed-lag|batch` result)")
        return {int(m): float(v) for m, v in q.items()}, f"q per marker from {path}"
    if cfg.q_is_auto:
        if config_given:
            raise ValueError(
                "live --points needs a numeric q (points: q or smoother: q_translation): 'auto' estimates it from "
                "a whole take. Give a number in --config, or --q-from RESULT_DIR of an offline `track --points` run"
            )
        return 0.05, "q: the default settings say 'auto' (needs a whole take); using q 0.05 (give --config or --q-from)"
    return float(cfg.q), None
