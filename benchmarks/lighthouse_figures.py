"""Figures of docs/lighthouse.md on the five shared libsurvive recordings, all three methods.

Usage::

    python benchmarks/lighthouse_figures.py [--data DIR] [--out FILE.json] [--only NAME,...] [--methods M,...]

Sections (each a key of the JSON written to ``--out``, each printed as a table):

``rest``      lh1_test_cal, lh2_test_cal: angle residual RMS / median per station (mrad) with the factory model
              (the calibration loop) and without it (ideal planes); stationary jitter of each track and of the
              recording's own POSE stream over the last 60 % of its time span; agreement with the POSE stream.
``yank``      index-yank-up-down: agreement with libsurvive's poses and residuals (no target).
``split``     tracker-bad-tracking imported twice, stations {0,1} and {2,3}: RMS difference of the two tracks per
              method, at rest (speed < 0.05 m/s) and moving.
``haagh``     haagh-tracking: three bodies; the status count of every frame of each.
              In ``split`` and ``haagh`` the batch row also has ``one_station``: frames whose planes all come from
              one station — their status and the CRLB at the batch solution (largest translation std: the depth
              direction) beside the two-station frames'.
``speed``     frames/s per method (take frames ÷ wall-clock seconds of the whole calibrated run).

Reads the recordings from ``--data`` (default ``$GRAPHMOCAP_LIGHTHOUSE_DIR``, else ``<repo>/../shared/data/lighthouse``,
else ``/work/shared/data/lighthouse``). Nothing is written into the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from graphmocap.core.crlb import pose_crlb
from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.metrics import jitter
from graphmocap.io.survive import import_survive
from graphmocap.tools.lighthouse_cal import angle_residuals, lighthouse_planes, marker_positions
from graphmocap.tools.reference import reference_agreement
from graphmocap.tools.track import run_method

METHODS = ("baseline", "fixed-lag", "batch")
ROOT = Path(__file__).resolve().parents[1]


def data_dir(arg: str | None) -> Path:
    for cand in (
        arg,
        os.environ.get("GRAPHMOCAP_LIGHTHOUSE_DIR"),
        ROOT.parent / "shared/data/lighthouse",
        "/work/shared/data/lighthouse",
    ):
        if cand and Path(cand, "lh1_test_cal.rec.gz").exists():
            return Path(cand)
    raise SystemExit("no Lighthouse recordings found (give --data or GRAPHMOCAP_LIGHTHOUSE_DIR)")


class TrackError(Exception):
    """A method raised on a take: recorded in the figures (``error``) instead of ending the run."""


def _track(take, method: str, calibration: str = "full"):
    t0 = time.perf_counter()
    try:
        res = run_method(take, method, {"lighthouse": {"calibration": calibration}})
    except Exception as exc:  # an engine failure is a figure too: say which, go on with the next method
        raise TrackError(f"{type(exc).__name__}: {exc}") from exc
    return res, time.perf_counter() - t0


def _guard(fn, *args) -> dict:
    try:
        return fn(*args)
    except TrackError as exc:
        return {"error": str(exc)}


def rest_section(d: Path, name: str, methods) -> dict:
    imp = import_survive(d / f"{name}.rec.gz")
    take = imp.take
    out: dict = {"frames": take.n_frames, "warnings": imp.warnings, "methods": {}, "reference_jitter": {}}
    for b, (tt, pp) in imp.reference.items():
        out["reference_jitter"][b] = jitter(tt, pp[:, :3], pp[:, 3:])
    for m in methods:
        out["methods"][m] = _guard(_rest_row, take, imp, m)
    return out


def _rest_row(take, imp, m) -> dict:
    res, sec = _track(take, m, "full")
    ideal, _ = _track(take, m, "ideal")
    row = {
        "residual_with_model": angle_residuals(take, res),
        "residual_without_model": angle_residuals(take, ideal, calibrated=False),
        "passes": res.info["lighthouse_calibration"]["passes"],
        "frames_per_second": take.n_frames / sec,
        "bodies": {},
    }
    for b, tr in res.tracks.items():
        row["bodies"][b] = {"jitter": jitter(tr.time, tr.position, tr.quat), "status": _status(tr)}
        if b in imp.reference:
            row["bodies"][b].update(reference_agreement(tr, *imp.reference[b]))
    return row


def _status(tr) -> dict:
    s, c = np.unique(tr.status, return_counts=True)
    return {str(k): int(v) for k, v in zip(s, c, strict=True)}


def yank_section(d: Path, methods) -> dict:
    imp = import_survive(d / "index-yank-up-down.rec.gz")
    take = imp.take
    out: dict = {"frames": take.n_frames, "methods": {}}
    for m in methods:
        out["methods"][m] = _guard(_yank_row, take, imp, m)
    return out


def _yank_row(take, imp, m) -> dict:
    res, sec = _track(take, m)
    tr = res.tracks["T20"]
    return {
        **reference_agreement(tr, *imp.reference["T20"]),
        "residual_with_model": angle_residuals(take, res),
        "status": _status(tr),
        "frames_per_second": take.n_frames / sec,
    }


def split_section(d: Path, methods, span=None) -> dict:
    rec = d / "tracker-bad-tracking.rec.gz"
    a = import_survive(rec, stations="0,1", span=span).take
    b = import_survive(rec, stations="2,3", span=span).take
    out: dict = {"frames": [a.n_frames, b.n_frames], "span": span, "methods": {}}
    for m in methods:
        out["methods"][m] = _guard(_split_row, a, b, m)
    return out


def split_arrays(a, ra, b, rb, body: str) -> dict:
    """Two tracks of one body (results ``ra``, ``rb`` of takes ``a``, ``b``) frame by frame: ``diff`` (N,) m,
    ``ok`` (both have a pose), ``rest`` / ``moving`` (speed of the mean track by central differences below /
    above 0.05 m/s), ``both`` (both report ``solved``: not weak, predicted, extrapolated), the tracks ``ta``, ``tb``.
    Shared with ``lighthouse_stations.py``."""
    ta, tb = ra.tracks[body], rb.tracks[body]
    ka = np.rint(ta.time * a.rate_hz).astype(np.int64)
    kb = np.rint(tb.time * b.rate_hz).astype(np.int64)
    _, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    pa, pb = ta.position[ia], tb.position[ib]
    ok = np.all(np.isfinite(pa), axis=1) & np.all(np.isfinite(pb), axis=1) & ta.valid[ia] & tb.valid[ib]
    diff = np.linalg.norm(pa - pb, axis=1)
    mid = 0.5 * (pa + pb)
    speed = np.full(mid.shape[0], np.nan)
    speed[1:-1] = np.linalg.norm(mid[2:] - mid[:-2], axis=1) * a.rate_hz / 2  # central difference
    both = ok & (ta.status[ia] == "solved") & (tb.status[ib] == "solved")
    return {"diff": diff, "ok": ok, "rest": ok & (speed < 0.05), "moving": ok & (speed >= 0.05), "both": both,
            "ta": ta, "tb": tb}  # fmt: skip


def _split_row(a, b, m) -> dict:
    ra, _ = _track(a, m)
    rb, _ = _track(b, m)
    sp = split_arrays(a, ra, b, rb, "WM0")
    diff, ok, rest, moving, both, ta, tb = (sp[k] for k in ("diff", "ok", "rest", "moving", "both", "ta", "tb"))
    # the same over the frames both halves report ``solved`` (not weak, predicted, extrapolated)
    solved_only = {
        f"rms_diff_{name}_solved_mm": float(np.sqrt(np.mean(diff[sel & both] ** 2)) * 1e3)
        if (sel & both).any()
        else None
        for name, sel in (("rest", rest), ("moving", moving))
    } | {"frames_rest_solved": int((rest & both).sum()), "frames_moving_solved": int((moving & both).sum())}
    extra = {}
    if m == "batch":
        extra = {"one_station_01": _one_station(a, ra), "one_station_23": _one_station(b, rb)}
    return {
        **extra,
        "rms_diff_rest_mm": float(np.sqrt(np.mean(diff[rest] ** 2)) * 1e3) if rest.any() else None,
        "rms_diff_moving_mm": float(np.sqrt(np.mean(diff[moving] ** 2)) * 1e3) if moving.any() else None,
        "frames_rest": int(rest.sum()),
        "frames_moving": int(moving.sum()),
        "status_01": _status(ta),
        "status_23": _status(tb),
        **solved_only,
        "median_diff_mm": float(np.median(diff[ok]) * 1e3) if ok.any() else None,
        "frames_per_second": (a.n_frames + b.n_frames) / (ra.seconds + rb.seconds),
    }


def haagh_section(d: Path, methods, span=None) -> dict:
    take = import_survive(d / "haagh-tracking.rec.gz", span=span).take
    out: dict = {"frames": take.n_frames, "span": span, "bodies": [b.name for b in take.bodies], "methods": {}}
    for m in methods:
        out["methods"][m] = _guard(_haagh_row, take, m)
    return out


def _haagh_row(take, m) -> dict:
    res, sec = _track(take, m)
    extra = {"one_station": _one_station(take, res)} if m == "batch" else {}
    return {
        **extra,
        "status": {n: _status(tr) for n, tr in res.tracks.items()},
        "frames_with_a_status": {n: int(tr.status.size) for n, tr in res.tracks.items()},
        "frames_per_second": take.n_frames / sec,
    }


def _one_station(take, res) -> dict:
    """Frames whose planes all come from one station, at ``res`` (the batch solution): their status, and the
    CRLB there (largest translation std, the depth direction) beside the two-station frames'."""
    fin, _ = lighthouse_planes(take, marker_positions(take, res), "full")
    obs = fin.observations
    st_of = {c.id: c.station for c in take.rig.cameras}
    out = {}
    for body in take.bodies:
        tr = res.tracks[body.name]
        rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
        bounds = np.searchsorted(obs.frame[rows], np.arange(take.n_frames + 1))
        one, two = [], []
        stat_one: dict[str, int] = {}
        for k in range(take.n_frames):
            r = rows[bounds[k] : bounds[k + 1]]
            if r.size < 6 or not tr.valid[k]:
                continue
            stations = {st_of[int(c)] for c in obs.camera[r]}
            R = quat_to_rotmat(tr.quat[k])
            pts = body.points[body.index_of(obs.marker[r])]
            cov = pose_crlb(obs.normal[r], pts, obs.sigma[r], R, tr.position[k])
            ok = np.all(np.isfinite(cov))
            depth = float(np.sqrt(np.max(np.linalg.eigvalsh(cov[3:, 3:])))) if ok else float("inf")
            if len(stations) == 1:
                one.append(depth)
                stat_one[str(tr.status[k])] = stat_one.get(str(tr.status[k]), 0) + 1
            else:
                two.append(depth)
        out[body.name] = {
            "one_station_frames": len(one),
            "one_station_status": stat_one,
            "one_station_crlb_depth_mm_median": float(np.median(one) * 1e3) if one else None,
            "two_station_frames": len(two),
            "two_station_crlb_depth_mm_median": float(np.median(two) * 1e3) if two else None,
        }
    return out


def _print(results: dict) -> None:
    for key in ("rest", "yank"):
        for name, sec in (
            results.get(key, {}).items() if key == "rest" else [("index-yank-up-down", results.get("yank"))]
        ):
            if not sec:
                continue
            print(f"\n== {name} ({sec['frames']} frames)")
            for m, row in sec["methods"].items():
                if "error" in row:
                    print(f"  {m:10s} ERROR {row['error']}")
                    continue
                if "residual_with_model" in row:
                    for st, r in row["residual_with_model"].items():
                        wo = row.get("residual_without_model", {}).get(st, {})
                        print(
                            f"  {m:10s} station {st}: with model RMS {r['rms_mrad']:.3f} median {r['median_mrad']:.3f} mrad"
                            + (f" | without RMS {wo['rms_mrad']:.2f} median {wo['median_mrad']:.2f} mrad" if wo else "")
                        )
                for b, br in row.get("bodies", {}).items():
                    j = br["jitter"]
                    ref = sec.get("reference_jitter", {}).get(b)
                    print(
                        f"  {m:10s} {b}: jitter {j['position_rms_mm']:.3f} mm {j['rotation_rms_deg']:.4f} deg"
                        + (
                            f" (POSE stream {ref['position_rms_mm']:.3f} mm {ref['rotation_rms_deg']:.4f} deg)"
                            if ref
                            else ""
                        )
                        + (
                            f"; vs POSE RMS {br['reference_rms_mm']:.2f} mm p95 {br['reference_p95_mm']:.2f} rot {br['reference_rot_rms_deg']:.3f} deg"
                            if "reference_rms_mm" in br
                            else ""
                        )
                    )
                if "reference_rms_mm" in row:
                    print(
                        f"  {m:10s} vs POSE RMS {row['reference_rms_mm']:.2f} mm p95 {row['reference_p95_mm']:.2f} rot {row['reference_rot_rms_deg']:.3f} deg, {row['reference_frames']} frames"
                    )
                print(f"  {m:10s} {row['frames_per_second']:.1f} frames/s")
    for key in ("split", "haagh"):
        if key in results:
            print(f"\n== {key}\n" + json.dumps(results[key], indent=1))


def _span(text: str | None):
    return None if not text else tuple(float(v) for v in text.split(","))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    ap.add_argument("--only", default="rest,yank,split,haagh")
    ap.add_argument("--split-span", default=None, help="START,END s of tracker-bad-tracking (default: all)")
    ap.add_argument("--haagh-span", default=None, help="START,END s of haagh-tracking (default: all)")
    ap.add_argument("--methods", default=",".join(METHODS))
    args = ap.parse_args()
    d = data_dir(args.data)
    methods = [m for m in args.methods.split(",") if m]
    only = set(args.only.split(","))
    results: dict = {}
    t0 = time.perf_counter()
    sections = {
        "rest": lambda: {n: rest_section(d, n, methods) for n in ("lh1_test_cal", "lh2_test_cal")},
        "yank": lambda: yank_section(d, methods),
        "split": lambda: split_section(d, methods, _span(args.split_span)),
        "haagh": lambda: haagh_section(d, methods, _span(args.haagh_span)),
    }
    results["load_average"] = {}
    for key, run in sections.items():
        if key in only:
            load0 = os.getloadavg()
            t_sec = time.perf_counter()
            results[key] = run()
            # the machine's 1-min load average before and after the section (frames/s depend on it)
            results["load_average"][key] = {
                "before": load0[0],
                "after": os.getloadavg()[0],
                "seconds": time.perf_counter() - t_sec,
            }
            if args.out:  # partial results survive a later failure
                Path(args.out).write_text(json.dumps(results, indent=1, default=float))
    results["seconds"] = time.perf_counter() - t0
    _print(results)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1, default=float))
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
