"""Plain-text tables of comparison and sweep reports (what the CLI prints)."""

from __future__ import annotations

import math

__all__ = ["comparison_table", "sweep_table"]


def _f(v, fmt: str, width: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return f"{'-':>{width}}"
    return f"{v:>{width}{fmt}}"


def comparison_table(report: dict) -> str:
    """One table per body: accuracy (mm, deg), failed frames, speed and latency of every method."""
    lines = [f"take: {report.get('take')}  ({report.get('frames')} frames)"]
    head = (
        f"{'method':<20}{'RMSE mm':>10}{'p95 mm':>10}{'max mm':>10}{'RMSE deg':>10}{'failed':>8}"
        f"{'frames/s':>11}{'lat p50 ms':>11}{'lat p99 ms':>11}{'x baseline':>11}"
    )
    for body, entry in report["bodies"].items():
        lines += ["", f"body {body}", head, "-" * len(head)]
        for method, r in entry.items():
            if method == "crlb":
                continue
            lines.append(
                f"{method:<20}{_f(r.get('rmse_translation_mm'), '.4f', 10)}{_f(r.get('p95_translation_mm'), '.4f', 10)}"
                f"{_f(r.get('max_translation_mm'), '.3f', 10)}{_f(r.get('rmse_rotation_deg'), '.5f', 10)}"
                f"{_f(r.get('failed_frames'), 'd', 8)}{_f(r.get('frames_per_second'), ',.0f', 11)}"
                f"{_f(r.get('latency_ms_p50'), '.3f', 11)}{_f(r.get('latency_ms_p99'), '.3f', 11)}"
                f"{_f(r.get('ratio_to_baseline'), '.3f', 11)}"
            )
        if "crlb" in entry:
            c = entry["crlb"]
            lines.append(
                f"{'CRLB (per frame)':<20}{_f(c.get('rmse_translation_mm'), '.4f', 10)}{'':>20}"
                f"{_f(c.get('rmse_rotation_deg'), '.5f', 10)}"
            )
            lines += _efficiency_lines(entry)
    return "\n".join(lines)


def _efficiency_lines(entry: dict) -> list[str]:
    """Per-frame efficiency table: |translation error| / per-frame CRLB over the frames it bounds."""
    head = (
        f"{'efficiency':<20}{'median x':>10}{'p99 x':>10}{'max x':>10}{'> 5x':>8}{'> 20x':>8}{'frames':>8}"
        f"{'solved>20x':>11}"
    )
    out = ["", f"{'':<20}|translation error| / per-frame CRLB (frames whose own planes bound the pose)", head]
    for method, r in entry.items():
        if method == "crlb" or "crlb_ratio_median" not in r:
            continue
        out.append(
            f"{method:<20}{_f(r.get('crlb_ratio_median'), '.2f', 10)}{_f(r.get('crlb_ratio_p99'), '.2f', 10)}"
            f"{_f(r.get('crlb_ratio_max'), '.1f', 10)}{_f(r.get('frames_over_5x'), 'd', 8)}"
            f"{_f(r.get('frames_over_20x'), 'd', 8)}{_f(r.get('crlb_frames'), 'd', 8)}"
            f"{_f(r.get('solved_frames_over_20x'), 'd', 11)}"
        )
    return out


def sweep_table(res: dict) -> str:
    """Translation RMSE (mm) of every method and the CRLB per camera count."""
    counts = res["camera_counts"]
    names = list(res["methods"]) + ["CRLB"]
    w = max(14, max(len(n) for n in names) + 2)
    head = f"{'cameras':>8}" + "".join(f"{n:>{w}}" for n in names)
    lines = [f"scenario: {res.get('scenario')}  translation RMSE (mm)", head, "-" * len(head)]
    for i, n in enumerate(counts):
        row = f"{n:>8d}"
        for m in res["methods"].values():
            row += _f(m["rmse_translation_mm"][i], ".4f", w)
        row += _f(res["crlb"]["rmse_translation_mm"][i], ".4f", w)
        lines.append(row)
    return "\n".join(lines)
