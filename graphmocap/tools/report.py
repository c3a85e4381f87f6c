"""Plain-text tables of takes, evaluations, comparisons and sweeps (what the CLI prints).

Every table goes through :func:`text_table`: fixed-width columns, right-aligned numbers, ``-`` for a
missing or non-finite value, a blank for a cell the row does not have.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "Column",
    "text_table",
    "info_table",
    "evaluate_table",
    "comparison_table",
    "sweep_table",
    "REFERENCE_KEYS",
    "reference_lines",
]


@dataclass(frozen=True)
class Column:
    """One column of :func:`text_table`: ``header`` over values ``row[key]`` formatted with ``fmt``.

    ``width`` is the column's width in characters; ``left`` aligns it left (labels) instead of right.
    """

    key: str
    header: str
    width: int
    fmt: str = ""
    left: bool = False


def _cell(row: Mapping, col: Column) -> str:
    if col.key not in row:
        return " " * col.width  # the row has no such value: a blank cell
    v = row[col.key]
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return f"{'-':>{col.width}}"
    return f"{v:<{col.width}{col.fmt}}" if col.left else f"{v:>{col.width}{col.fmt}}"


def text_table(
    columns: Sequence[Column], rows: Sequence[Mapping], *, header: bool = True, rule: bool = True
) -> list[str]:
    """Lines of a fixed-width table: the header (and a ``-`` rule under it), then one line per row.

    Lines carry no trailing blanks (rows that stop early end at their last value).
    """
    lines = []
    if header:
        head = "".join(f"{c.header:<{c.width}}" if c.left else f"{c.header:>{c.width}}" for c in columns)
        lines += [head] + (["-" * len(head)] if rule else [])
    lines += ["".join(_cell(r, c) for c in columns).rstrip() for r in rows]
    return lines


def info_table(info: dict) -> str:
    """``graphmocap info``: what :func:`graphmocap.tools.info.take_info` found, one labelled line each."""
    rows = [
        ("take", info["path"] or "(in memory)"),
        ("rate", f"{info['rate_hz']:g} Hz, {info['frames']} frames, {info['duration_s']:.3f} s"),
        ("cameras", info["cameras"]),
        (
            "planes",
            f"{info['planes']} ({info['planes_per_frame_mean']:.1f}/frame mean, "
            f"min {info['planes_per_frame_min']}, max {info['planes_per_frame_max']})",
        ),
        ("empty", f"{info['empty_frames']} frames without planes"),
    ]
    for b in info["bodies"]:
        rows.append(
            (
                "body",
                f"{b['name']}: {b['markers']} markers, {b['planes_per_frame_mean']:.1f} planes/frame, "
                f"{b['underdetermined_frames']} frames with < 6 planes",
            )
        )
    cols = (Column("label", "", 11, left=True), Column("value", "", 0, left=True))
    return "\n".join(text_table(cols, [{"label": k, "value": v} for k, v in rows], header=False))


_EVALUATE = (
    Column("body", "body", 16, left=True),
    Column("rmse_translation_mm", "RMSE mm", 10, ".4f"),
    Column("median_translation_mm", "median", 10, ".4f"),
    Column("p95_translation_mm", "p95 mm", 10, ".4f"),
    Column("max_translation_mm", "max mm", 10, ".4f"),
    Column("rmse_rotation_deg", "RMSE deg", 10, ".5f"),
    Column("failed_frames", "failed", 8, "d"),
    Column("frames", "frames", 8, "d"),
    Column("crlb_ratio_median", "med xCRLB", 10, ".2f"),
    Column("crlb_ratio_max", "max xCRLB", 10, ".1f"),
    Column("frames_over_5x", "> 5x", 7, "d"),
    Column("frames_over_20x", "> 20x", 7, "d"),
)


def evaluate_table(report: dict) -> str:
    """``graphmocap evaluate``: error statistics per body of :func:`graphmocap.tools.evaluate.evaluate_result`."""
    rows = [{"body": name, **s} for name, s in report["bodies"].items()]
    lines = text_table(_EVALUATE, rows, rule=False)
    lines += weak_lines({name: s.get("weak_frames") for name, s in report["bodies"].items()})

    for name, s in report.get("reference", {}).items():
        lines += ["", f"body {name}"] + reference_lines({report.get("method", "?"): s})
        if name not in report["bodies"]:
            lines += weak_lines({name: s.get("weak_frames")})
    return "\n".join(lines)


_COMPARISON = (
    Column("method", "method", 20, left=True),
    Column("rmse_translation_mm", "RMSE mm", 10, ".4f"),
    Column("p95_translation_mm", "p95 mm", 10, ".4f"),
    Column("max_translation_mm", "max mm", 10, ".3f"),
    Column("rmse_rotation_deg", "RMSE deg", 10, ".5f"),
    Column("failed_frames", "failed", 8, "d"),
    Column("frames_per_second", "frames/s", 11, ",.0f"),
    Column("latency_ms_p50", "lat p50 ms", 11, ".3f"),
    Column("latency_ms_p99", "lat p99 ms", 11, ".3f"),
    Column("ratio_to_baseline", "x baseline", 11, ".3f"),
)
_EFFICIENCY = (
    Column("method", "efficiency", 20, left=True),
    Column("crlb_ratio_median", "median x", 10, ".2f"),
    Column("crlb_ratio_p99", "p99 x", 10, ".2f"),
    Column("crlb_ratio_max", "max x", 10, ".1f"),
    Column("frames_over_5x", "> 5x", 8, "d"),
    Column("frames_over_20x", "> 20x", 8, "d"),
    Column("crlb_frames", "frames", 8, "d"),
    Column("solved_frames_over_20x", "solved>20x", 11, "d"),
)
#: the per-method statistics of a comparison row (a missing one prints as ``-``)
_STAT_KEYS = tuple(c.key for c in _COMPARISON[1:])
_EFFICIENCY_KEYS = tuple(c.key for c in _EFFICIENCY[1:])


def comparison_table(report: dict) -> str:
    """One table per body: accuracy (mm, deg), failed frames, speed and latency of every method."""
    lines = [f"take: {report.get('take')}  ({report.get('frames')} frames)"]
    for body, entry in report["bodies"].items():
        rows = [{"method": m, **{k: r.get(k) for k in _STAT_KEYS}} for m, r in entry.items() if m != "crlb"]
        if "crlb" in entry:
            c = entry["crlb"]
            rows.append(
                {
                    "method": "CRLB (per frame)",
                    "rmse_translation_mm": c.get("rmse_translation_mm"),
                    "rmse_rotation_deg": c.get("rmse_rotation_deg"),
                }
            )
        lines += ["", f"body {body}"] + text_table(_COMPARISON, rows)
        lines += weak_lines({m: r.get("weak_frames") for m, r in entry.items() if m != "crlb"})
        if "crlb" in entry:
            lines += _efficiency_lines(entry)

        lines += reference_lines(entry)
    return "\n".join(lines)


def _efficiency_lines(entry: dict) -> list[str]:
    """Per-frame efficiency table: |translation error| / per-frame CRLB over the frames it bounds."""
    rows = [
        {"method": m, **{k: r.get(k) for k in _EFFICIENCY_KEYS}}
        for m, r in entry.items()
        if m != "crlb" and "crlb_ratio_median" in r
    ]
    title = f"{'':<20}|translation error| / per-frame CRLB (frames whose own planes bound the pose)"
    return ["", title] + text_table(_EFFICIENCY, rows, rule=False)


def weak_lines(counts: dict) -> list[str]:
    """One line with the ``weak`` frames per row name (planes present, pose poorly determined:
    :mod:`graphmocap.core.weak`), or nothing when no row has one."""
    if not any(counts.values()):
        return []
    parts = ", ".join(f"{k} {v}" for k, v in counts.items() if v is not None)
    return [f"weak frames (solved, position CRLB above status.weak_std_m): {parts}"]


def sweep_table(res: dict) -> str:
    """Translation RMSE (mm) of every method and the CRLB per camera count."""
    names = list(res["methods"]) + ["CRLB"]
    w = max(14, max(len(n) for n in names) + 2)
    cols = [Column("cameras", "cameras", 8, "d")] + [Column(n, n, w, ".4f") for n in names]
    series = {n: m["rmse_translation_mm"] for n, m in res["methods"].items()} | {
        "CRLB": res["crlb"]["rmse_translation_mm"]
    }
    rows = [{"cameras": n, **{k: v[i] for k, v in series.items()}} for i, n in enumerate(res["camera_counts"])]
    lines = [f"scenario: {res.get('scenario')}  translation RMSE (mm)"] + text_table(cols, rows)
    return "\n".join(lines)


# ------------------------------------------------------------------ agreement with the recording's own poses
#: The JSON keys of the agreement with a take's reference/ poses (:mod:`graphmocap.tools.reference`).
REFERENCE_KEYS = ("reference_rms_mm", "reference_p95_mm", "reference_rot_rms_deg", "reference_frames")

_REFERENCE_COLUMNS = (
    Column("method", "method", 20, left=True),
    Column("reference_rms_mm", "RMS mm", 10, ".2f"),
    Column("reference_p95_mm", "p95 mm", 10, ".2f"),
    Column("reference_rot_rms_deg", "rot RMS deg", 12, ".3f"),
    Column("reference_frames", "frames", 8, "d"),
)


def reference_lines(entry: dict) -> list[str]:
    """Text lines of the table "agreement with the recording's own poses" of one body's ``{method: row}``
    (empty when no row has reference figures)."""
    rows = [
        {"method": m, **{k: r.get(k) for k in REFERENCE_KEYS}}
        for m, r in entry.items()
        if isinstance(r, dict) and "reference_frames" in r
    ]
    if not rows:
        return []
    return ["agreement with the recording's own poses (reference/, interpolated at the frame times)"] + text_table(
        _REFERENCE_COLUMNS, rows
    )
