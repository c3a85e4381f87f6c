"""Lighthouse station refinement on tracker-bad-tracking, cross-validated (issue 23's headline figure).

For each direction (``AB``: refine on the first half, test on the second; ``BA``: the other way round):

1. import the training half with every station (``import_survive(--span)``), track it with the ``.json`` rig
   (``--init``, default batch), refine one pose per station (``calib.lighthouse.refine_stations``: station 0
   fixed, factory terms fixed, Cauchy kernels wide → narrow, WNOA between frames; ``--passes`` track → refine
   passes); time both;
2. angle residuals per station over the training half's resting frames (speed < 0.05 m/s) at the refined
   track, before (the initial track, .json rig) and after;
3. import the test half twice, ``--stations 0,1`` and ``--stations 2,3``, move their stations to the refined
   poses (``tools.calibrate.apply_station_poses``, what ``graphmocap calibrate TAKE --apply`` does), track both
   with each method and report the RMS difference of the two tracks, at rest and moving (speed of the mean
   track), and the angle residuals per station of the held-out tracks at rest.

``--before`` also tracks the test halves with the ``.json`` rig (the figure before the refinement).

Usage::

    python benchmarks/lighthouse_stations.py --out /tmp/lh_stations.json
    python benchmarks/lighthouse_stations.py --directions AB --methods batch --out /tmp/ab.json
    python benchmarks/lighthouse_stations.py --directions AB --init baseline --methods batch --test-window 17,19
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from lighthouse_figures import split_arrays  # a sibling script: benchmarks/ is sys.path[0]

from graphmocap.calib.lighthouse import rest_frames, station_residuals
from graphmocap.io.survive import import_survive
from graphmocap.tools.calibrate import apply_station_poses, refine_stations_take
from graphmocap.tools.track import run_method

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path | None:
    """The shared Lighthouse recordings: ``GRAPHMOCAP_LIGHTHOUSE_DIR``, ``<repo>/../shared/data/lighthouse`` or
    ``/work/shared/data/lighthouse``."""
    for d in (os.environ.get("GRAPHMOCAP_LIGHTHOUSE_DIR"), REPO.parent / "shared/data/lighthouse"):
        if d and (Path(d) / "tracker-bad-tracking.rec.gz").is_file():
            return Path(d)
    d = Path("/work/shared/data/lighthouse")
    return d if (d / "tracker-bad-tracking.rec.gz").is_file() else None


def _status(tr) -> dict:
    s, c = np.unique(tr.status, return_counts=True)
    return {str(k): int(v) for k, v in zip(s, c, strict=True)}


def _poses(tr) -> np.ndarray:
    p = np.hstack([tr.position, tr.quat])
    p[~tr.valid] = np.nan
    return p


def split_difference(a, ra, b, rb, body: str) -> dict:
    """RMS difference of the two tracks frame by frame, at rest and moving (speed of the mean track)."""
    sp = split_arrays(a, ra, b, rb, body)
    diff, ok, rest, moving, both, ta, tb = (sp[k] for k in ("diff", "ok", "rest", "moving", "both", "ta", "tb"))

    def rms(m):
        return float(np.sqrt(np.mean(diff[m] ** 2)) * 1e3) if m.any() else None

    # ``both``: frames both tracks solved from two stations, neither predicted (no plane) nor weak (one station:
    # depth bound above status.weak_std_m) — the frames a per-frame or window solver of two stations would output
    return {
        "rms_diff_all_mm": rms(ok),
        "rms_diff_rest_mm": rms(rest),
        "rms_diff_moving_mm": rms(moving),
        "rms_diff_both_solved_mm": rms(both),
        "rms_diff_both_solved_rest_mm": rms(both & rest),
        "rms_diff_both_solved_moving_mm": rms(both & moving),
        "p95_diff_both_solved_mm": float(np.percentile(diff[both], 95) * 1e3) if both.any() else None,
        "frames_both_solved": int(both.sum()),
        "median_diff_mm": float(np.median(diff[ok]) * 1e3) if ok.any() else None,
        "frames_rest": int(rest.sum()),
        "frames_moving": int(moving.sum()),
        "status_01": _status(ta),
        "status_23": _status(tb),
    }


def _test(rec: Path, span, rig, methods, body: str, label: str) -> dict:
    a = import_survive(rec, stations="0,1", span=span).take
    b = import_survive(rec, stations="2,3", span=span).take
    if rig is not None:
        a, b = apply_station_poses(a, rig), apply_station_poses(b, rig)
    out: dict = {"frames": [a.n_frames, b.n_frames], "methods": {}}
    for m in methods:
        t0 = time.perf_counter()
        ra = run_method(a, m)
        rb = run_method(b, m)
        row = split_difference(a, ra, b, rb, body)
        row["seconds"] = time.perf_counter() - t0
        pa, pb = _poses(ra.tracks[body]), _poses(rb.tracks[body])
        row["residual_rest_01"] = station_residuals(a, a.body(body), pa, rest_frames(pa, a.rate_hz))
        row["residual_rest_23"] = station_residuals(b, b.body(body), pb, rest_frames(pb, b.rate_hz))
        row["residual_all_01"] = station_residuals(a, a.body(body), pa)
        row["residual_all_23"] = station_residuals(b, b.body(body), pb)
        out["methods"][m] = row
        print(f"  {label} {m}: {json.dumps({k: v for k, v in row.items() if 'residual' not in k})}", flush=True)
    return out


def direction(rec: Path, train, test, methods, args) -> dict:
    t0 = time.perf_counter()
    take = import_survive(rec, span=train).take
    body = take.bodies[0].name
    t_imp = time.perf_counter() - t0
    res, t_track = refine_stations_take(take, init=args.init, passes=args.passes)
    t_ba = res.seconds
    print("\n".join(res.lines()), flush=True)
    from graphmocap.tools.calibrate import initial_track

    out: dict = {
        "train_span": train,
        "test_span": test,
        "train_frames": take.n_frames,
        "refinement": res.to_json(),
        "seconds_import": t_imp,
        "seconds_initial_tracking": t_track,
        "seconds_refinement": t_ba,
    }
    rest = rest_frames(res.poses, take.rate_hz)
    from dataclasses import replace

    refined_take = replace(take, rig=res.rig)
    out["train_rest_frames"] = int(rest.sum())
    out["train_residual_rest_after"] = station_residuals(refined_take, take.body(body), res.poses, rest)
    out["train_residual_all_after"] = station_residuals(refined_take, take.body(body), res.poses)
    if args.train_before:
        p0 = initial_track(take, body, args.init)
        r0 = rest_frames(p0, take.rate_hz)
        out["train_rest_frames_before"] = int(r0.sum())
        out["train_residual_rest_before"] = station_residuals(take, take.body(body), p0, r0)
    out["test"] = _test(rec, test, res.rig, methods, body, "refined")
    if args.before:
        out["test_before"] = _test(rec, test, None, methods, body, ".json")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", type=float, default=14.25, help="s from the recording's start between the halves")
    ap.add_argument("--end", type=float, default=28.0, help="end of the second half (s)")
    ap.add_argument("--directions", default="AB,BA")
    ap.add_argument("--methods", default="batch,fixed-lag,baseline")
    ap.add_argument("--init", default="batch")
    ap.add_argument("--passes", type=int, default=1)
    ap.add_argument("--before", action="store_true", help="also track the test halves with the .json rig")
    ap.add_argument("--train-before", action="store_true", help="re-track the training half for the residual before")
    ap.add_argument("--test-window", default=None, help="START,END s: test on this part of the other half only")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    d = data_dir()
    if d is None:
        print("tracker-bad-tracking.rec.gz not found (GRAPHMOCAP_LIGHTHOUSE_DIR, ../shared/data/lighthouse)")
        return 2
    rec = d / "tracker-bad-tracking.rec.gz"
    halves = {"A": (0.0, args.split), "B": (args.split, args.end)}
    methods = [m for m in args.methods.split(",") if m]
    out: dict = {"recording": str(rec), "init": args.init, "passes": args.passes, "directions": {}}
    for dname in [x for x in args.directions.split(",") if x]:
        test = halves[dname[1]]
        if args.test_window:
            lo, hi = (float(v) for v in args.test_window.split(","))
            test = (max(lo, test[0]), min(hi, test[1]))
        print(f"direction {dname}: refine on {halves[dname[0]]}, test on {test}", flush=True)
        out["directions"][dname] = direction(rec, halves[dname[0]], test, methods, args)
        if args.out:
            Path(args.out).write_text(json.dumps(out, indent=1), encoding="utf-8")
    if args.out:
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
