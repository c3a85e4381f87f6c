"""Figures of single-marker tracking (``track --points``) for docs/points.md, all methods in one run per take.

    python benchmarks/points_figures.py [--takes clean wrong_ids ...] [--duration S] [--json OUT.json]

For each scenario (``configs/scenarios/<name>.yaml``; the ``real_*`` ones need the real-motion C3D files in
``../shared/data/real-motion`` or ``$GRAPHMOCAP_REAL_MOTION_DIR`` and are skipped without them) the take is
simulated with its own seed, every marker is tracked with baseline, fixed-lag (lagged and zero-latency) and
batch, and the estimates are compared with the marker truth (body truth + geometry, ``R X + t``):

* RMSE / p95 / max (mm) over each method's frames with an estimate, and the per-frame CRLB ratio
  (error / ``sqrt(tr Λ⁻¹)`` on frames whose own planes bound the point);
* on the frames with >= 3 planes that the baseline solves (the common set): RMSE per method
  (target: batch <= baseline on every take);
* frames with an estimate: the smoothers against the >= 3-plane rule;
* frames with 1–2 planes (only the smoothers cover them), split by the distance to the nearest baseline fix
  (<= 30 ms, 30–100 ms, > 100 ms): median / p95 error per smoother (target: fixed-lag lagged median error
  <= 3 × the median error of its solved frames, within 30 ms of a fix);
* predicted frames: median error, median reported std and the fraction of coordinates within 3 std (99.7 % for
  an honest Gaussian std), by distance to the nearest fix;
* speed: marker-frames per second per method (wall clock, numba kernels warmed up first).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.points import PointsConfig, track_points
from graphmocap.points.planes import take_markers
from graphmocap.points.truth import marker_truth
from graphmocap.tools.points import point_bounds, realtime_points_result

DEFAULT_TAKES = (
    "clean",
    "default",
    "wrong_ids",
    "optotrak_strobed",
    "strobed_24",
    "real_optotrak",
    "real_box",
    "real_wheel",
    "real_walking_knee",
)
GAP_BINS = ((0.0, 0.030), (0.030, 0.100), (0.100, np.inf))


def warm_up() -> None:
    """Load the numba kernels (compiled on first install) before anything is timed."""
    rng = np.random.default_rng(0)
    from graphmocap.core.model import Observations, Take

    F, n = 20, 6
    fr = np.repeat(np.arange(F), n)
    nn = rng.normal(size=(F * n, 3))
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    obs = Observations(
        fr, fr / 100.0, np.tile(np.arange(n), F), np.ones(F * n), nn, rng.normal(size=F * n), np.full(F * n, 1e-3)
    )
    take = Take(100.0, F, 0.0, (), obs)
    for m in ("baseline", "fixed-lag", "batch"):
        track_points(take, m, PointsConfig(q=1.0))


def _stats(e: np.ndarray) -> dict:
    e = np.asarray(e) * 1e3
    if e.size == 0:
        return {"n": 0, "rmse_mm": None, "median_mm": None, "p95_mm": None, "max_mm": None}
    return {
        "n": int(e.size),
        "rmse_mm": float(np.sqrt(np.mean(e**2))),
        "median_mm": float(np.median(e)),
        "p95_mm": float(np.percentile(e, 95)),
        "max_mm": float(e.max()),
    }


def take_figures(name: str, duration: float | None, overrides: dict | None = None) -> dict | None:
    sc = load_scenario(f"configs/scenarios/{name}.yaml")
    if duration is not None:
        sc["duration_s"] = duration
        sc.pop("frames", None)
    try:
        take = simulate_scenario(sc)
    except FileNotFoundError as exc:
        print(f"# {name}: skipped ({exc})")
        return None
    truth = marker_truth(take)
    ids = [m for m in take_markers(take) if m in truth]
    T = take.frame_times
    F = take.n_frames
    results = {}
    for meth in ("baseline", "fixed-lag", "batch"):
        t0 = time.perf_counter()
        results[meth] = track_points(take, meth, PointsConfig(**(overrides or {})), markers=ids)
        results[meth].seconds = time.perf_counter() - t0
        if meth == "fixed-lag":
            results["fixed-lag-realtime"] = realtime_points_result(results[meth])
    bounds = point_bounds(take, ids)
    out = {"take": name, "frames": F, "rate_hz": take.rate_hz, "markers": len(ids), "methods": {}}
    # per-marker frame classes from the reported planes (all IDs as reported) and the baseline's fixes
    base = results["baseline"]
    n_planes = {m: np.bincount(take.observations.frame[take.observations.marker == m], minlength=F) for m in ids}
    fix = {m: base.tracks[m].status == "solved" for m in ids}
    dist = {}
    for m in ids:
        idx = np.flatnonzero(fix[m])
        if idx.size == 0:
            dist[m] = np.full(F, np.inf)
            continue
        pos = np.searchsorted(idx, np.arange(F))
        prev = idx[np.clip(pos - 1, 0, idx.size - 1)]
        nxt = idx[np.clip(pos, 0, idx.size - 1)]
        dist[m] = np.minimum(np.abs(T - T[prev]), np.abs(T[nxt] - T))
    for meth, res in results.items():
        errs, ratio, common, few, solved_err = [], [], [], {b: [] for b in GAP_BINS}, []
        none = {b: [] for b in GAP_BINS}
        cover = {b: [] for b in GAP_BINS}  # predicted frames: (|e_a|, std_a) per axis
        n_est = 0
        for m in ids:
            tr = res.tracks[m]
            e = np.linalg.norm(tr.position - truth[m], axis=1)
            ok = np.isfinite(e) & (tr.status != "failed")
            n_est += int(ok.sum())
            errs.append(e[ok])
            b = bounds[m]
            rb = ok & np.isfinite(b) & (b > 0)
            ratio.append(e[rb] / b[rb])
            common.append(e[ok & fix[m]])
            solved_err.append(e[ok & (tr.status == "solved")])
            one_two = ok & (n_planes[m] >= 1) & (n_planes[m] <= 2)
            zero = ok & (n_planes[m] == 0)
            for lo, hi in GAP_BINS:
                inbin = ((dist[m] > lo) if lo > 0 else (dist[m] >= 0)) & (dist[m] <= hi)
                few[(lo, hi)].append(e[one_two & inbin])
                none[(lo, hi)].append(e[zero & inbin])
                pr = ok & inbin & (tr.status == "predicted")
                cover[(lo, hi)].append((np.abs(tr.position[pr] - truth[m][pr]), tr.std[pr]))
        r = np.concatenate(ratio) if ratio else np.zeros(0)
        solved_med = float(np.median(np.concatenate(solved_err))) if np.concatenate(solved_err).size else float("nan")
        out["methods"][meth] = {
            "all": _stats(np.concatenate(errs)),
            "frames_with_estimate": n_est,
            "crlb_ratio_median": float(np.median(r)) if r.size else None,
            "crlb_ratio_p95": float(np.percentile(r, 95)) if r.size else None,
            "on_baseline_fixes": _stats(np.concatenate(common)),
            "solved_median_mm": solved_med * 1e3,
            "one_two_planes": {
                f"{lo * 1e3:g}-{hi * 1e3:g} ms": _stats(np.concatenate(v)) for (lo, hi), v in few.items()
            },
            "no_planes": {f"{lo * 1e3:g}-{hi * 1e3:g} ms": _stats(np.concatenate(v)) for (lo, hi), v in none.items()},
            "std_coverage": {f"{lo * 1e3:g}-{hi * 1e3:g} ms": _coverage(v) for (lo, hi), v in cover.items()},
            "seconds": res.seconds,
            "marker_frames_per_s": F * len(ids) / res.seconds if res.seconds > 0 else None,
        }
    out["frames_total"] = F * len(ids)
    out["frames_one_two_planes"] = int(sum(int(((n_planes[m] >= 1) & (n_planes[m] <= 2)).sum()) for m in ids))
    out["frames_no_planes"] = int(sum(int((n_planes[m] == 0).sum()) for m in ids))
    return out


def _coverage(pairs: list) -> dict:
    """Predicted frames: how well the reported std covers the error (per axis |e_a| <= 3 std_a; 99.7 % if honest)."""
    if not pairs:
        return {"n": 0}
    e = np.concatenate([p[0] for p in pairs])
    sd = np.concatenate([p[1] for p in pairs])
    if e.size == 0:
        return {"n": 0}
    e3, s3 = np.linalg.norm(e, axis=1), np.linalg.norm(sd, axis=1)
    return {
        "n": int(e.shape[0]),
        "median_error_mm": float(np.median(e3) * 1e3),
        "median_std_mm": float(np.median(s3) * 1e3),  # sqrt(std_x² + std_y² + std_z²)
        "within_3_std": float(np.mean(e <= 3 * sd)),  # per axis
    }


def _f(x, fmt=".4f") -> str:
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def print_tables(rows: list[dict]) -> None:
    print("\n### Accuracy per method (all frames with an estimate) and per-frame CRLB ratio\n")
    print("| take | method | RMSE mm | p95 mm | max mm | frames with estimate | CRLB ratio median | p95 |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        for m, s in r["methods"].items():
            a = s["all"]
            print(
                f"| {r['take']} | {m} | {_f(a['rmse_mm'])} | {_f(a['p95_mm'])} | {_f(a['max_mm'])} | "
                f"{s['frames_with_estimate']} / {r['frames_total']} | {_f(s['crlb_ratio_median'], '.3f')} | {_f(s['crlb_ratio_p95'], '.3f')} |"
            )
    print("\n### On the frames the baseline solves (>= 3 planes): RMSE mm (target batch <= baseline)\n")
    print("| take | frames | baseline | fixed-lag | fixed-lag-realtime | batch | batch <= baseline |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        s = {m: r["methods"][m]["on_baseline_fixes"] for m in r["methods"]}
        ok = s["batch"]["rmse_mm"] is not None and s["batch"]["rmse_mm"] <= s["baseline"]["rmse_mm"]
        print(
            f"| {r['take']} | {s['baseline']['n']} | {_f(s['baseline']['rmse_mm'])} | {_f(s['fixed-lag']['rmse_mm'])} | "
            f"{_f(s['fixed-lag-realtime']['rmse_mm'])} | {_f(s['batch']['rmse_mm'])} | {'yes' if ok else 'NO'} |"
        )
    print("\n### Frames with 1–2 planes (only the smoothers estimate them), by distance to the nearest fix\n")
    print(
        "| take | 1–2-plane frames | method | <= 30 ms: n, median / p95 mm | 30–100 ms | > 100 ms | solved median mm | target (<= 30 ms median <= 3 × solved median) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        for m in ("fixed-lag", "fixed-lag-realtime", "batch"):
            s = r["methods"][m]
            cells = []
            for v in s["one_two_planes"].values():
                cells.append(f"{v['n']}: {_f(v['median_mm'])} / {_f(v['p95_mm'])}" if v["n"] else "0")
            near = list(s["one_two_planes"].values())[0]
            tgt = "—"
            if m == "fixed-lag" and near["n"]:
                tgt = "yes" if near["median_mm"] <= 3 * s["solved_median_mm"] else "NO"
                tgt += f" ({near['median_mm'] / s['solved_median_mm']:.2f}×; p95 {near['p95_mm'] / s['solved_median_mm']:.2f}×)"
            print(
                f"| {r['take']} | {r['frames_one_two_planes']} | {m} | {' | '.join(cells)} | {_f(s['solved_median_mm'])} | {tgt} |"
            )
    print("\n### Frames with no plane (the smoothers' prediction), by distance to the nearest fix\n")
    print("| take | 0-plane frames | method | <= 30 ms: n, median / p95 mm | 30–100 ms | > 100 ms |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if not r["frames_no_planes"]:
            continue
        for m in ("fixed-lag", "fixed-lag-realtime", "batch"):
            s = r["methods"][m]
            cells = [
                f"{v['n']}: {_f(v['median_mm'])} / {_f(v['p95_mm'])}" if v["n"] else "0"
                for v in s["no_planes"].values()
            ]
            print(f"| {r['take']} | {r['frames_no_planes']} | {m} | {' | '.join(cells)} |")
    print("\n### Predicted frames: does the reported std cover the error? (by distance to the nearest fix)\n")
    print("| take | method | <= 30 ms: n, median error / median std mm, within 3 std | 30–100 ms | > 100 ms |")
    print("|---|---|---|---|---|")
    for r in rows:
        for m in ("fixed-lag", "fixed-lag-realtime", "batch"):
            cov = r["methods"][m]["std_coverage"]
            if not any(v["n"] for v in cov.values()):
                continue
            cells = [
                f"{v['n']}: {_f(v['median_error_mm'], '.3f')} / {_f(v['median_std_mm'], '.3f')}, "
                f"{100 * v['within_3_std']:.1f} %"
                if v["n"]
                else "0"
                for v in cov.values()
            ]
            print(f"| {r['take']} | {m} | {' | '.join(cells)} |")
    print("\n### Speed: marker-frames per second (wall clock, one process)\n")
    print("| take | markers × frames | baseline | fixed-lag | batch |")
    print("|---|---|---|---|---|")
    for r in rows:
        s = r["methods"]
        print(
            f"| {r['take']} | {r['markers']} × {r['frames']} | {_f(s['baseline']['marker_frames_per_s'], ',.0f')} | "
            f"{_f(s['fixed-lag']['marker_frames_per_s'], ',.0f')} | {_f(s['batch']['marker_frames_per_s'], ',.0f')} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--takes", nargs="*", default=list(DEFAULT_TAKES))
    ap.add_argument("--duration", type=float, default=None, help="override each synthetic take's duration (s)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=NUMBER", help="a PointsConfig setting (numbers only)"
    )
    args = ap.parse_args()
    warm_up()
    rows = []
    for name in args.takes:
        t0 = time.perf_counter()
        r = take_figures(name, args.duration, {k: float(v) for k, v in (kv.split("=", 1) for kv in args.set)})
        if r is not None:
            rows.append(r)
            print(f"# {name}: {r['markers']} markers × {r['frames']} frames in {time.perf_counter() - t0:.1f} s")
    print_tables(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
