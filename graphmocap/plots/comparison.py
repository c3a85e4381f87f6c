"""Comparison figure: trajectory, pose errors over time and plane residuals per camera, per body."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from graphmocap.core.crlb import frame_bounds
from graphmocap.core.metrics import EFFICIENCY_LIMITS, crlb_ratios, pose_errors
from graphmocap.core.model import RigidBody, Take
from graphmocap.core.result import TrackResult
from graphmocap.plots._data import (
    MIN_PLANES,
    best_result,
    camera_residuals,
    planes_per_frame,
    runs,
    wrong_id_frames,
    wrong_planes_per_frame,
)
from graphmocap.plots._style import DPI, method_color

__all__ = ["plot_comparison"]

_AXES = ("x", "y", "z")


def _results_of(comparison: object) -> tuple[dict[str, TrackResult], dict]:
    """``(results, report)`` of a :class:`~graphmocap.tools.compare.Comparison` or a dict method → TrackResult."""
    if hasattr(comparison, "results"):
        return dict(comparison.results), dict(getattr(comparison, "report", {}) or {})
    if isinstance(comparison, dict) and all(isinstance(v, TrackResult) for v in comparison.values()):
        return dict(comparison), {}
    raise TypeError(f"plot_comparison: expected a Comparison or a dict of TrackResult, got {type(comparison).__name__}")


def _shade(ax, times: np.ndarray, mask: np.ndarray, dt: float) -> None:
    """Grey bands over the frames where ``mask`` holds (one collection, however many runs)."""
    spans = [(times[a] - 0.5 * dt, (b - a) * dt) for a, b in runs(mask)]
    if spans:
        ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color="0.85", zorder=0, lw=0)


def _mark(ax, times: np.ndarray) -> None:
    """Red ticks along the top edge at ``times`` (frames with injected wrong IDs); dense marks merge into a strip."""
    if times.size:
        ax.plot(times, np.full(times.size, 0.98), "|", color="red", ms=5, mew=0.6, alpha=0.6,
                transform=ax.get_xaxis_transform())  # fmt: skip


def _positive(v: np.ndarray) -> np.ndarray:
    """Values for a log axis: non-positive → NaN (a gap rather than an axis stretched to 1e-300)."""
    v = np.asarray(v, float).copy()
    v[~(v > 0)] = np.nan
    return v


def _legend(ax, extra: list | None = None) -> None:
    """Legend outside the axes, on the right, so that it never hides data."""
    h, _ = ax.get_legend_handles_labels()
    ax.legend(handles=h + (extra or []), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0)


def _label(method: str, stats: dict | None) -> str:
    if stats and stats.get("rmse_translation_mm") is not None and np.isfinite(stats["rmse_translation_mm"]):
        return f"{method} (RMSE {stats['rmse_translation_mm']:.3g} mm, {stats['rmse_rotation_deg']:.3g}°)"
    return method


def _body_column(fig: Figure, gs, take: Take, body: RigidBody, results: dict[str, TrackResult], report: dict) -> None:
    t = take.frame_times
    dt = 1.0 / take.rate_hz
    truth = take.truth.get(body.name)
    stats = (report.get("bodies") or {}).get(body.name, {})
    under = planes_per_frame(take, body) < MIN_PLANES
    wrong_t = t[wrong_id_frames(take, body)]

    # --- trajectory: x, y, z against time
    ax_xyz = [fig.add_subplot(gs[k]) for k in range(3)]
    for k, ax in enumerate(ax_xyz):
        if truth is not None:
            ax.plot(t, truth[:, k], color="black", lw=2.0, alpha=0.35, label="truth")
        for m, res in results.items():
            tr = res.tracks.get(body.name)
            if tr is not None:
                ax.plot(t, tr.position[:, k], color=method_color(m), lw=0.8, label=m)
        ax.set_ylabel(f"{_AXES[k]} (m)")
        ax.tick_params(labelbottom=False)
        ax.grid(alpha=0.3)
    ax_xyz[0].set_title(f"{body.name}: trajectory (truth and estimates)")
    _legend(ax_xyz[0])

    # --- planes per frame: what the trackers were given
    ax_n = fig.add_subplot(gs[3], sharex=ax_xyz[0])
    n_planes = planes_per_frame(take, body)
    _shade(ax_n, t, under, dt)
    ax_n.step(t, n_planes, where="mid", color="black", lw=0.7, label="planes (reported IDs on the body)")
    if wrong_t.size:
        n_wrong = wrong_planes_per_frame(take, body)
        ax_n.step(t, n_wrong, where="mid", color="red", lw=0.7, label="planes with injected wrong IDs")
    ax_n.axhline(MIN_PLANES, color="0.4", ls=":", lw=0.8, label=f"{MIN_PLANES} planes")
    ax_n.set_yscale("symlog", linthresh=MIN_PLANES)  # linear up to 6, logarithmic above: both ends readable
    ax_n.set_ylim(bottom=0)
    ax_n.set_ylabel("planes / frame")
    ax_n.set_title(f"{body.name}: planes per frame")
    ax_n.tick_params(labelbottom=False)
    ax_n.grid(alpha=0.3)
    _legend(ax_n, [Patch(color="0.85", label=f"< {MIN_PLANES} planes")])

    # --- errors over time
    ax_te = fig.add_subplot(gs[4], sharex=ax_xyz[0])
    ax_re = fig.add_subplot(gs[5], sharex=ax_xyz[0])
    for ax in (ax_te, ax_re):
        _shade(ax, t, under, dt)
        _mark(ax, wrong_t)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    if truth is not None:
        fc = frame_bounds(take, body.name)
        bound = None if fc is None else fc["translation_m"]
        for m, res in results.items():
            tr = res.tracks.get(body.name)
            if tr is None:
                continue
            te, re = pose_errors(np.hstack([tr.position, tr.quat]), truth)
            te[~tr.valid] = np.nan
            re[~tr.valid] = np.nan
            ax_te.plot(t, _positive(te * 1e3), color=method_color(m), lw=0.7, label=_label(m, stats.get(m)))
            if bound is not None:
                over = crlb_ratios(tr, truth, bound) > EFFICIENCY_LIMITS[0]  # frames more than 5x their own bound
                if over.any():
                    ax_te.plot(t[over], te[over] * 1e3, "x", color=method_color(m), ms=4, mew=0.8)
            ax_re.plot(t, _positive(np.degrees(re)), color=method_color(m), lw=0.7, label=m)
        crlb = stats.get("crlb")
        if crlb and crlb.get("rmse_translation_mm") and np.isfinite(crlb["rmse_translation_mm"]):
            ax_te.axhline(crlb["rmse_translation_mm"], color="black", ls="--", lw=0.8, label="CRLB (RMS)")
            ax_re.axhline(crlb["rmse_rotation_deg"], color="black", ls="--", lw=0.8, label="CRLB (RMS)")
    else:
        for ax in (ax_te, ax_re):
            ax.text(0.5, 0.5, "no ground truth", transform=ax.transAxes, ha="center", va="center")
    extra = [Patch(color="0.85", label=f"< {MIN_PLANES} planes")]
    if truth is not None:
        extra.append(Line2D([], [], color="0.3", marker="x", ls="", label="> 5x the frame's own CRLB"))
    if wrong_t.size:
        extra.append(Line2D([], [], color="red", marker="|", ls="", label="frames with wrong IDs"))
    _legend(ax_te, extra)
    _legend(ax_re, extra)
    ax_te.set_ylabel("translation error (mm)")
    ax_te.set_title(f"{body.name}: translation error |t − t_true|")
    ax_te.tick_params(labelbottom=False)
    ax_re.set_ylabel("rotation error (deg)")
    ax_re.set_xlabel("time (s)")
    ax_re.set_title(f"{body.name}: rotation error angle")

    # --- plane residuals per camera at the best available poses
    ax_r = fig.add_subplot(gs[6])
    best = best_result(results)
    best_track = results[best].tracks.get(body.name) if best else None
    res_by_cam = camera_residuals(take, body, best_track) if best_track is not None else {}
    if res_by_cam:
        obs = take.observations
        rows = np.isin(obs.marker, body.marker_ids)
        cams = np.array(sorted(res_by_cam))
        x = np.arange(cams.size)
        rms = np.array([np.sqrt(np.mean(res_by_cam[c] ** 2)) for c in cams]) * 1e6  # µm
        # robust spread: 1.4826 · median |r| estimates σ for Gaussian residuals, blind to outliers
        robust = np.array([1.4826 * np.median(np.abs(res_by_cam[c])) for c in cams]) * 1e6
        sig = np.array([np.sqrt(np.nanmean(obs.sigma[rows & (obs.camera == c)] ** 2)) for c in cams]) * 1e6
        ax_r.bar(x, _positive(rms), color=method_color(best), alpha=0.7, label="RMS residual")
        ax_r.plot(x, _positive(robust), "o", color="black", ms=3, label="1.4826·median |r|")
        if np.isfinite(sig).any():
            ax_r.plot(x, _positive(sig), "_", color="red", ms=9, mew=1.5, label="plane σ (RMS)")
        ax_r.set_yscale("log")
        step = max(1, int(np.ceil(cams.size / 40)))
        ax_r.set_xticks(x[::step], [str(c) for c in cams[::step]], fontsize=6, rotation=90)
        _legend(ax_r)
    else:
        ax_r.text(0.5, 0.5, "no planes with a pose", transform=ax_r.transAxes, ha="center", va="center")
    ax_r.set_xlabel("camera ID")
    ax_r.set_ylabel("plane residual (µm)")
    ax_r.set_title(f"{body.name}: residual n·(R X + t) − d per camera at {best} poses")
    ax_r.grid(alpha=0.3, axis="y", which="both")


def plot_comparison(take: Take, comparison: object, path: str | Path, *, dpi: int = DPI) -> Path:
    """Write the comparison figure of a take (PNG).

    One column per body, top to bottom: the trajectory (x, y, z in m against time: truth and every
    method), the translation error (mm, log) and the rotation error (deg, log) over time per method —
    grey bands over the under-determined frames (fewer than six planes for the body in
    ``take.observations``), red ticks at the frames holding injected wrong IDs
    (``take.meta['wrong_id_rows']``), the CRLB's RMS dashed — and the plane residuals
    ``r = n·(R X + t) − d`` per camera (µm, log: RMS, robust spread, expected σ) at the batch poses
    (else fixed-lag, baseline, whatever ran).

    Parameters
    ----------
    take : the take the methods ran on (observations, truth, meta)
    comparison : :class:`graphmocap.tools.compare.Comparison` (or a dict method → TrackResult)
    path : PNG file to write (parent folders are created)
    dpi : resolution

    Returns
    -------
    Path of the file written.
    """
    results, report = _results_of(comparison)
    if not results:
        raise ValueError("plot_comparison: the comparison holds no results")
    bodies = list(take.bodies)
    fig = Figure(figsize=(14.0 * len(bodies), 17.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    outer = fig.add_gridspec(1, len(bodies))
    for j, body in enumerate(bodies):
        gs = outer[0, j].subgridspec(7, 1, height_ratios=[1, 1, 1, 1.2, 2.2, 2.2, 2.2])
        _body_column(fig, gs, take, body, results, report)
    name = report.get("take") or take.meta.get("scenario") or "take"
    fig.suptitle(f"{name}: {take.n_frames} frames at {take.rate_hz:g} Hz — {', '.join(results)}", fontsize=12)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    return out
