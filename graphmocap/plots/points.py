"""Comparison figure of single-marker tracking (``compare --points --plot``): error over time and status strips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from graphmocap.core.model import Take
from graphmocap.plots._data import runs
from graphmocap.plots._style import DPI, method_color
from graphmocap.points.result import POINT_STATUSES, PointsResult

__all__ = ["plot_points_comparison", "MAX_MARKERS"]

MAX_MARKERS = 12  # rows of the figure: the first markers (ascending ID) beyond this are left out, and said so
_STATUS_COLORS = ("tab:green", "tab:orange", "tab:red")


def _shade(ax, times: np.ndarray, mask: np.ndarray, dt: float, color: str) -> None:
    spans = [(times[a] - 0.5 * dt, (b - a) * dt) for a, b in runs(mask)]
    if spans:
        ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color=color, zorder=0, lw=0)


def plot_points_comparison(
    take: Take,
    results: dict[str, PointsResult],
    path: str | Path,
    *,
    truth: dict[int, np.ndarray] | None = None,
    bounds: dict[int, np.ndarray] | None = None,
    title: str = "",
    dpi: int = DPI,
) -> Path:
    """Write the figure of a points comparison (PNG).

    Per marker (rows; at most :data:`MAX_MARKERS`): the 3D error ``|p − p_true|`` (mm, log) over time per method
    with the per-frame CRLB ``sqrt(tr Λ⁻¹)`` dashed — grey bands over the frames with 1–2 planes of the marker,
    darker over those with none (as reported in ``take.observations``) — or, without truth, the x, y, z (m) of
    each method; below it the status strip of every method (solved green, predicted orange, failed red).

    Parameters
    ----------
    take : the take the methods ran on
    results : method → :class:`PointsResult` (every method with the same markers and frames)
    path : PNG file (parent folders are created)
    truth : marker ID → (F, 3) true positions (m), optional; bounds : marker ID → (F,) CRLB (m), optional
    title : the figure's title (default: the take's scenario)

    Returns
    -------
    Path of the file written.
    """
    if not results:
        raise ValueError("plot_points_comparison: no results")
    first = next(iter(results.values()))
    markers = first.markers
    shown = markers[:MAX_MARKERS]
    T = take.frame_times
    dt = 1.0 / take.rate_hz
    obs = take.observations
    n_methods = len(results)
    fig = Figure(figsize=(13.0, max(3.2, (2.6 + 0.18 * n_methods) * len(shown) + 0.8)), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2 * max(1, len(shown)), 1, height_ratios=[2.2, 0.18 * n_methods + 0.25] * max(1, len(shown)))
    cmap = ListedColormap(_STATUS_COLORS)
    code = {s: i for i, s in enumerate(POINT_STATUSES)}
    for r, m in enumerate(shown):
        ax = fig.add_subplot(gs[2 * r, 0])
        n_planes = np.bincount(obs.frame[obs.marker == m], minlength=take.n_frames)
        _shade(ax, T, (n_planes >= 1) & (n_planes <= 2), dt, "0.85")
        _shade(ax, T, n_planes == 0, dt, "0.65")
        have_truth = truth is not None and m in truth
        for meth, res in results.items():
            tr = res.tracks[m]
            if have_truth:
                e = np.linalg.norm(tr.position - truth[m], axis=1) * 1e3  # |p − p_true| (mm)
                e[~(e > 0)] = np.nan
                ax.plot(T, e, lw=0.7, color=method_color(meth), label=meth)
            else:
                for a, ls in zip(range(3), ("-", "--", ":"), strict=True):
                    ax.plot(T, tr.position[:, a], ls, lw=0.7, color=method_color(meth), label=meth if a == 0 else None)
        if have_truth:
            if bounds is not None and m in bounds:
                ax.plot(T, bounds[m] * 1e3, "k--", lw=0.6, label="CRLB sqrt(tr Λ⁻¹)")
            ax.set_yscale("log")
            ax.set_ylabel(f"marker {m}\n3D error (mm)")
        else:
            ax.set_ylabel(f"marker {m}\nx, y, z (m)")
        ax.set_xlim(T[0] - dt, T[-1] + dt) if T.size else None
        extra = [Patch(color="0.85", label="1–2 planes"), Patch(color="0.65", label="no plane")]
        h, _ = ax.get_legend_handles_labels()
        ax.legend(handles=h + extra, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0)
        st = fig.add_subplot(gs[2 * r + 1, 0], sharex=ax)
        img = np.array([[code.get(s, 2) for s in res.tracks[m].status] for res in results.values()], float)
        st.imshow(
            img,
            aspect="auto",
            interpolation="nearest",
            cmap=cmap,
            vmin=-0.5,
            vmax=2.5,
            extent=(T[0] - 0.5 * dt, T[-1] + 0.5 * dt, n_methods - 0.5, -0.5) if T.size else None,
        )
        st.set_yticks(range(n_methods), list(results), fontsize=7)
        if r == len(shown) - 1:
            st.set_xlabel("time (s)")
            st.legend(
                handles=[Patch(color=c, label=s) for s, c in zip(POINT_STATUSES, _STATUS_COLORS, strict=True)],
                loc="upper left",
                bbox_to_anchor=(1.01, 1.0),
                fontsize=7,
                borderaxespad=0,
            )
    name = title or take.meta.get("scenario") or "take"
    more = f" (first {len(shown)} of {len(markers)} markers)" if len(shown) < len(markers) else ""
    fig.suptitle(f"{name}: {take.n_frames} frames at {take.rate_hz:g} Hz — points, {', '.join(results)}{more}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    return out
