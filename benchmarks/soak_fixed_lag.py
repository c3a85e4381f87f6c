"""Soak test of the fixed-lag tracker: an hour of 300 Hz capture (1,080,000 frames), streamed.

Usage::

    python benchmarks/soak_fixed_lag.py                       # the full hour (~20-60 min wall clock)
    python benchmarks/soak_fixed_lag.py --frames 60000        # a shortened run (200 s of capture)
    python benchmarks/soak_fixed_lag.py --minutes 5 --json soak.json --out rows.csv

Frames are produced on the fly, one simulated second at a time, and never held beyond that: a smooth
synthetic motion (sums of sines, a slow spin and a wobble; bounded over any duration) is evaluated per
chunk, every camera's :meth:`LinearCamera.reading_of` gives the readings and visibility, reading noise is
added and :meth:`LinearCamera.plane_of` turns readings into planes; :class:`FramePlanes` are built directly
and pushed into one :class:`FixedLagTracker`. Optional faults keep the unusual code paths running all hour:
a fraction of wrong marker IDs and, once per simulated minute (at the same second of every minute, so the
minutes stay comparable), a short stretch without planes.

Each frame's output row is emitted exactly once: when its smoothed pose leaves the window, when the
window is flushed at the end, or — for frames a smoother reset dropped from the window — with its
zero-latency pose. Rows are counted and checked to be contiguous (and written with ``--out``); nothing
else is kept, so memory can only grow if the tracker leaks.

Per simulated minute the script reports the push latency (mean, p50, p99, max), the resident set size
(``VmRSS`` from ``/proc/self/status``, sampled at the end of the minute), the pose error of the emitted
rows against the true motion, statuses and resets. The verdicts at the end:

* memory growth after warm-up (RSS at the end vs. the end of the first minute, and the peak) < 50 MB;
* no slowdown: mean (and median) push latency of the last full minute within 20 % of the first; and,
  with the machine's load divided out, within 5 %: after every minute the first simulated second is pushed
  through fresh trackers (the reference), and the ratio last/first of (median latency ÷ the reference's
  median) is reported;
* every frame accounted for: frames pushed == rows emitted, frame indices contiguous.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

from graphmocap.core.geometry import rotmat_to_quat
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagTracker
from graphmocap.engine.frames import FramePlanes
from graphmocap.engine.graph import pose_to_row
from graphmocap.sim import SyntheticMotion, document_rig, plate_6, rig_subset, rig_volume_center

FRAMES_PER_HOUR_300HZ = 1_080_000


def rss_mb() -> float:
    """Resident set size of this process (MB), from ``/proc/self/status``."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # peak, Linux kB


class FrameSource:
    """Simulated frames of one body, generated one chunk (``chunk`` frames) at a time.

    Parameters
    ----------
    rate_hz : frame rate
    n_cameras : cameras of the document rig used (spread-out subset)
    rng : the only source of randomness
    wrong_id_rate : fraction of planes relabelled with another marker's ID
    gap_s : length (s) of the plane-free stretch once per simulated minute (0: none)
    gap_at_s : its start within each minute (s)
    """

    def __init__(
        self,
        rate_hz: float,
        n_cameras: int,
        rng: np.random.Generator,
        wrong_id_rate: float = 0.01,
        gap_s: float = 0.2,
        gap_at_s: float = 30.0,
    ) -> None:
        self.rate = rate_hz
        self.rig = rig_subset(document_rig(), n_cameras)
        self.body = plate_6()
        self.rng = rng
        self.wrong_id_rate = wrong_id_rate
        self.gap = (gap_at_s, gap_at_s + gap_s) if gap_s > 0 else None
        self.motion = SyntheticMotion.random(
            rng,
            center=rig_volume_center(self.rig),
            amplitude_m=(0.3, 0.3, 0.2),
            freq_hz=(0.05, 0.3),
            spin_turns_per_s=(0.15,),
            wobble_deg=25.0,
        )

    def chunk(self, k0: int, n: int) -> tuple[list[FramePlanes], np.ndarray]:
        """Frames ``k0 .. k0+n-1`` and their true poses ``(n, 7)`` ``[t, q]``."""
        body = self.body
        M = body.n_markers
        times = (k0 + np.arange(n)) / self.rate
        trans, R = self.motion.poses(times)
        P = np.einsum("fij,mj->fmi", R, body.points) + trans[:, None, :]  # p = R X + t, (n, M, 3)
        flat = P.reshape(-1, 3)
        parts = []
        for cam in self.rig.cameras:
            u, vis = cam.reading_of(flat)
            idx = np.flatnonzero(vis)
            u_noisy = u[idx] + cam.noise_px * self.rng.standard_normal(idx.size)  # u' = u + N(0, σ_u²)
            normals, offsets = cam.plane_of(u_noisy)
            parts.append((idx, normals, offsets, cam.plane_sigma(flat[idx]), np.full(idx.size, cam.id)))
        idx = np.concatenate([p[0] for p in parts])
        order = np.argsort(idx // M, kind="stable")  # by frame
        idx = idx[order]
        normals = np.concatenate([p[1] for p in parts])[order]
        offsets = np.concatenate([p[2] for p in parts])[order]
        sigmas = np.concatenate([p[3] for p in parts])[order]
        cams = np.concatenate([p[4] for p in parts])[order]
        frame_of = idx // M
        midx = idx % M
        if self.wrong_id_rate > 0:  # a wrong ID: another marker of the body
            wrong = np.flatnonzero(self.rng.random(idx.size) < self.wrong_id_rate)
            midx[wrong] = (midx[wrong] + self.rng.integers(1, M, wrong.size)) % M
        keep = np.ones(idx.size, bool)
        if self.gap is not None:
            sec = np.mod(times, 60.0)
            in_gap = (sec >= self.gap[0]) & (sec < self.gap[1])
            keep &= ~in_gap[frame_of]
        bounds = np.searchsorted(frame_of[keep], np.arange(n + 1))
        normals, offsets, sigmas, cams, midx = normals[keep], offsets[keep], sigmas[keep], cams[keep], midx[keep]
        frames = []
        for j in range(n):
            s = slice(bounds[j], bounds[j + 1])
            frames.append(
                FramePlanes(
                    frame=k0 + j,
                    time=float(times[j]),
                    normals=normals[s],
                    offsets=offsets[s],
                    points=body.points[midx[s]],
                    sigmas=sigmas[s],
                    cameras=cams[s],
                    markers=body.marker_ids[midx[s]],
                    times=np.full(bounds[j + 1] - bounds[j], times[j]),
                )
            )
        truth = np.concatenate([trans, rotmat_to_quat(R)], axis=1)
        return frames, truth


class Sink:
    """Receives each frame's output row exactly once, in frame order; counts, checks and optionally writes."""

    def __init__(self, out: Path | None) -> None:
        self.next_frame = 0
        self.rows = 0
        self.out_of_order = 0
        self.by_source = {"lagged": 0, "flush": 0, "realtime": 0, "none": 0}
        self.fh = open(out, "w") if out is not None else None  # noqa: SIM115 - closed in close()
        if self.fh is not None:
            self.fh.write("frame,time,status,source,tx,ty,tz,qx,qy,qz,qw,err_m\n")
        self.err: list[float] = []  # position errors of the rows of the current minute

    def emit(self, k: int, t: float, status: str, source: str, row: np.ndarray | None, truth: np.ndarray) -> None:
        if k != self.next_frame:
            self.out_of_order += 1
        self.next_frame = k + 1
        self.rows += 1
        self.by_source[source] += 1
        err = float("nan")
        if row is not None:
            err = float(np.linalg.norm(row[:3] - truth[:3]))
            self.err.append(err)
        if self.fh is not None:
            vals = ",".join(repr(float(v)) for v in row) if row is not None else ",,,,,,"
            self.fh.write(f"{k},{t!r},{status},{source},{vals},{err!r}\n")

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()


def percentiles(x: np.ndarray) -> dict:
    return {
        "mean_ms": float(x.mean() * 1e3),
        "p50_ms": float(np.percentile(x, 50) * 1e3),
        "p99_ms": float(np.percentile(x, 99) * 1e3),
        "max_ms": float(x.max() * 1e3),
    }


def reference_latency(frames: list, cfg: SmootherConfig, rate: float, repeats: int = 2) -> dict:
    """Push latencies of ``frames`` through fresh :class:`FixedLagTracker` s (the machine-load reference).

    ``repeats`` fresh trackers; the frames that fill the first window are left out (they are cheaper).
    """
    lat = []
    for _ in range(repeats):
        tracker = FixedLagTracker(cfg, rate)
        for i, fp in enumerate(frames):
            t0 = time.perf_counter()
            tracker.push(fp)
            if i > tracker.lag_frames:
                lat.append(time.perf_counter() - t0)
    return percentiles(np.asarray(lat))


def run(args: argparse.Namespace) -> dict:
    rate = args.rate
    n_total = args.frames if args.frames is not None else int(round(args.minutes * 60.0 * rate))
    per_minute = int(round(60.0 * rate))
    chunk = int(round(rate))  # one simulated second
    rng = np.random.default_rng(args.seed)
    source = FrameSource(rate, args.cameras, rng, args.wrong_id_rate, args.gap_s)
    cfg = SmootherConfig(
        lag_s=args.lag, q_rotation=args.q_rotation, q_translation=args.q_translation, covariance=not args.no_covariance
    )
    tracker = FixedLagTracker(cfg, rate)
    sink = Sink(args.out)
    pending: dict[int, tuple[float, str, np.ndarray | None, np.ndarray]] = {}  # frame → (t, status, rt row, truth)

    def emit_through(k_last: int) -> None:
        """Frames older than ``k_last`` still pending were dropped by a reset: emit their zero-latency pose."""
        for k in sorted(f for f in pending if f < k_last):
            t, st, rt, tr = pending.pop(k)
            sink.emit(k, t, st, "realtime" if rt is not None else "none", rt, tr)

    minutes: list[dict] = []
    lat = np.zeros(per_minute)
    n_lat = 0
    statuses: dict[str, int] = {}
    resets_at_start = 0
    pushed = 0
    t_wall = time.perf_counter()
    print(f"soak: {n_total} frames at {rate:g} Hz ({n_total / rate / 60:.2f} simulated min), "
          f"{args.cameras} cameras, lag {args.lag} s, covariance {cfg.covariance}", flush=True)  # fmt: skip
    rss_start = rss_mb()
    # the load reference: the first simulated second, pushed through a FRESH tracker after every minute.
    # Its latency moves only with the machine (other processes, CPU frequency), so the long-running
    # tracker's latency divided by it compares minute 60 with minute 1 whatever else the machine did
    calibration: list = []
    k0 = 0
    while k0 < n_total:
        n = min(chunk, n_total - k0)
        frames, truth = source.chunk(k0, n)
        if not calibration:
            calibration = list(frames)
        for j, fp in enumerate(frames):
            t0 = time.perf_counter()
            est = tracker.push(fp)
            lat[n_lat] = time.perf_counter() - t0
            n_lat += 1
            pushed += 1
            statuses[est.status] = statuses.get(est.status, 0) + 1
            pending[fp.frame] = (fp.time, est.status, pose_to_row(est.pose) if est.pose is not None else None, truth[j])
            if est.lagged_frame is not None:
                emit_through(est.lagged_frame)
                t, st, _, tr = pending.pop(est.lagged_frame)
                sink.emit(est.lagged_frame, t, st, "lagged", pose_to_row(est.lagged_pose), tr)
            if n_lat == per_minute or pushed == n_total:
                gc.collect()
                err = np.asarray(sink.err)
                m = {
                    "minute": len(minutes) + 1,
                    "frames": n_lat,
                    "latency": percentiles(lat[:n_lat]),
                    "rss_mb": rss_mb(),
                    "err_mean_mm": float(np.mean(err) * 1e3) if err.size else float("nan"),
                    "err_p99_mm": float(np.percentile(err, 99) * 1e3) if err.size else float("nan"),
                    "statuses": statuses,
                    "resets": tracker.resets - resets_at_start,
                    "wall_s": time.perf_counter() - t_wall,
                }
                m["reference_latency"] = reference_latency(calibration, cfg, rate)
                # medians (robust to the odd burst of other work): the same frames, a fresh window, this minute
                m["latency_normalised"] = m["latency"]["p50_ms"] / m["reference_latency"]["p50_ms"]
                minutes.append(m)
                L = m["latency"]
                print(
                    f"  min {m['minute']:3d}: {n_lat:6d} frames  latency mean {L['mean_ms']:.3f} p50 {L['p50_ms']:.3f} "
                    f"p99 {L['p99_ms']:.3f} max {L['max_ms']:.1f} ms  RSS {m['rss_mb']:.1f} MB  "
                    f"err mean {m['err_mean_mm']:.3f} p99 {m['err_p99_mm']:.3f} mm  resets {m['resets']}  "
                    f"{statuses}  reference p50 {m['reference_latency']['p50_ms']:.3f} ms (x{m['latency_normalised']:.3f})  "
                    f"wall {m['wall_s']:.0f} s",
                    flush=True,
                )
                n_lat, statuses, resets_at_start, sink.err = 0, {}, tracker.resets, []
        k0 += n
    for k, pose, _ in tracker.flush():
        emit_through(k)
        t, st, _, tr = pending.pop(k)
        sink.emit(k, t, st, "flush", pose_to_row(pose), tr)
    emit_through(n_total)
    sink.close()

    full = [m for m in minutes if m["frames"] == per_minute]
    first, last = (full[0], full[-1]) if full else (minutes[0], minutes[-1])
    warm = first["rss_mb"]
    after = [m["rss_mb"] for m in minutes[1:]] or [warm]
    report = {
        "frames": n_total,
        "rate_hz": rate,
        "simulated_minutes": n_total / rate / 60.0,
        "cameras": args.cameras,
        "config": cfg.to_dict(),
        "wall_s": time.perf_counter() - t_wall,
        "rss_start_mb": rss_start,
        "rss_after_warmup_mb": warm,
        "rss_end_mb": minutes[-1]["rss_mb"],
        "memory_growth_mb": minutes[-1]["rss_mb"] - warm,
        "memory_peak_growth_mb": max(after) - warm,
        "latency_first_minute": first["latency"],
        "latency_last_minute": last["latency"],
        "latency_ratio_mean": last["latency"]["mean_ms"] / first["latency"]["mean_ms"],
        "latency_ratio_p50": last["latency"]["p50_ms"] / first["latency"]["p50_ms"],
        # last/first minute of (latency / the same minute's fresh-tracker reference): the slowdown of the
        # tracker itself, with the machine's own load divided out
        "latency_ratio_normalised": last["latency_normalised"] / first["latency_normalised"],
        "frames_pushed": pushed,
        "rows_emitted": sink.rows,
        "rows_out_of_order": sink.out_of_order,
        "rows_by_source": sink.by_source,
        "resets": tracker.resets,
        "minutes": minutes,
    }
    report["verdict"] = {
        "memory_growth_below_50MB": report["memory_peak_growth_mb"] < 50.0,
        "no_slowdown_within_20pct": report["latency_ratio_mean"] <= 1.2 and report["latency_ratio_p50"] <= 1.2,
        "no_slowdown_normalised_within_5pct": report["latency_ratio_normalised"] <= 1.05,
        "every_frame_accounted_for": pushed == n_total == sink.rows and sink.out_of_order == 0,
        "minutes_compared": [first["minute"], last["minute"]],
    }
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--frames", type=int, default=None, help="frames to stream (default: --minutes)")
    g.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (default 60: 1,080,000 frames)")
    ap.add_argument("--rate", type=float, default=300.0, help="frame rate (Hz)")
    ap.add_argument("--cameras", type=int, default=12, help="cameras of the document rig (4..40)")
    ap.add_argument("--lag", type=float, default=0.1, help="fixed-lag window (s)")
    ap.add_argument("--no-covariance", action="store_true", help="skip the lagged marginal covariance")
    # a live tracker needs numeric WNOA densities (``auto`` estimates them from a whole take)
    ap.add_argument("--q-rotation", type=float, default=0.5, help="WNOA PSD, (rad/s²)²/Hz")
    ap.add_argument("--q-translation", type=float, default=0.05, help="WNOA PSD, (m/s²)²/Hz")
    ap.add_argument("--wrong-id-rate", type=float, default=0.01, help="fraction of planes with a wrong marker ID")
    ap.add_argument("--gap-s", type=float, default=0.2, help="plane-free stretch once per simulated minute (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write every output row to this CSV")
    ap.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    args = ap.parse_args(argv)
    report = run(args)
    v = report["verdict"]
    print(
        f"\n{report['frames']} frames ({report['simulated_minutes']:.2f} simulated min) in {report['wall_s']:.0f} s\n"
        f"memory: RSS {report['rss_start_mb']:.1f} MB at start, {report['rss_after_warmup_mb']:.1f} MB after minute 1, "
        f"{report['rss_end_mb']:.1f} MB at the end: growth {report['memory_growth_mb']:+.1f} MB "
        f"(peak {report['memory_peak_growth_mb']:+.1f} MB) -> {'PASS' if v['memory_growth_below_50MB'] else 'FAIL'}\n"
        f"latency: minute {v['minutes_compared'][0]} mean {report['latency_first_minute']['mean_ms']:.3f} ms "
        f"(p99 {report['latency_first_minute']['p99_ms']:.3f}), minute {v['minutes_compared'][1]} mean "
        f"{report['latency_last_minute']['mean_ms']:.3f} ms (p99 {report['latency_last_minute']['p99_ms']:.3f}): "
        f"ratio {report['latency_ratio_mean']:.3f} (p50 {report['latency_ratio_p50']:.3f}) -> "
        f"{'PASS' if v['no_slowdown_within_20pct'] else 'FAIL'}; normalised by the fresh-tracker reference "
        f"{report['latency_ratio_normalised']:.3f} -> {'PASS' if v['no_slowdown_normalised_within_5pct'] else 'FAIL'}\n"
        f"frames: pushed {report['frames_pushed']}, rows {report['rows_emitted']} {report['rows_by_source']}, "
        f"out of order {report['rows_out_of_order']}, resets {report['resets']} -> "
        f"{'PASS' if v['every_frame_accounted_for'] else 'FAIL'}"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0 if all(val for key, val in v.items() if key != "minutes_compared") else 1


if __name__ == "__main__":
    sys.exit(main())
