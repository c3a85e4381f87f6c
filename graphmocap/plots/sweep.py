"""The document's Fig. 4: accuracy against the number of linear cameras, per method, with the CRLB."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from graphmocap.plots._style import DPI, method_color

__all__ = ["plot_sweep"]


def _values(v: list | None) -> np.ndarray:
    """A sweep list as floats: ``None`` (undefined) → NaN, non-positive → NaN (log axis)."""
    a = np.array([np.nan if x is None else float(x) for x in (v or [])], float)
    a[~(a > 0)] = np.nan
    return a


def plot_sweep(sweep_result: dict, path: str | Path, *, dpi: int = DPI) -> Path:
    """Write the camera-count sweep figure (PNG): RMSE (log) of each method and the CRLB against cameras.

    Left: translation RMSE (mm), the reproduction of the document's Fig. 4; right: rotation RMSE (deg).
    Counts where a method failed frames are annotated with the number of failed frames.

    Parameters
    ----------
    sweep_result : dict from :func:`graphmocap.tools.sweep.sweep_cameras`
    path : PNG file to write (parent folders are created)
    dpi : resolution

    Returns
    -------
    Path of the file written.
    """
    n = np.asarray(sweep_result["camera_counts"], float)
    methods: dict = sweep_result.get("methods") or {}
    crlb: dict = sweep_result.get("crlb") or {}
    fig = Figure(figsize=(12.0, 5.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    panels = (("rmse_translation_mm", "translation RMSE (mm)"), ("rmse_rotation_deg", "rotation RMSE (deg)"))
    for ax, (key, ylabel) in zip(axes, panels, strict=True):
        for m, stats in methods.items():
            y = _values(stats.get(key))
            if y.size != n.size:
                raise ValueError(f"plot_sweep: {m}.{key} has {y.size} values for {n.size} camera counts")
            ax.plot(n, y, "o-", color=method_color(m), lw=1.5, ms=5, label=m)
            failed = stats.get("failed_frames") or []
            for x, yy, nf in zip(n, y, failed, strict=False):
                if nf and np.isfinite(yy):
                    ax.annotate(f"{nf} failed", (x, yy), textcoords="offset points", xytext=(4, 4), fontsize=7,
                                color=method_color(m))  # fmt: skip
        yc = _values(crlb.get(key))
        if yc.size == n.size and np.isfinite(yc).any():
            ax.plot(n, yc, "s--", color="black", lw=1.2, ms=4, label="CRLB (per-frame bound, RMS)")
        ax.set_yscale("log")
        ax.set_xticks(n, [str(int(c)) for c in n])
        ax.set_xlabel("number of linear cameras")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].set_title("translation accuracy vs cameras (cf. the document's Fig. 4)")
    axes[1].set_title("rotation accuracy vs cameras")
    frames = sweep_result.get("frames")
    fig.suptitle(
        f"{sweep_result.get('scenario') or 'scenario'}: body {sweep_result.get('body')}, "
        f"{frames} frames per count, seed {sweep_result.get('seed')}",
        fontsize=11,
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    return out
