"""The study summary: one row per (take, body), written as ``summary.csv`` and ``summary.json``."""

from __future__ import annotations

import csv
import io
import math
import os
import uuid
from pathlib import Path

from graphmocap.core.result import STATUSES
from graphmocap.study.manifest import write_json_atomic
from graphmocap.study.tasks import METRICS

__all__ = ["COLUMNS", "body_rows", "failure_rows", "pending_rows", "totals", "write_summary"]

#: Columns of ``summary.csv`` (and the keys of each row in ``summary.json``). ``status``: ``ok``, ``failed``
#: or ``pending`` (not run: the study was interrupted). Frame counts per status; ``seconds``: tracking time
#: of the body (wall clock on its worker); accuracy only when the take has ``truth/<body>.tum``:
#: ``rmse_*`` over frames with an estimate, ``crlb_translation_mm`` the RMS of the per-frame Cramér–Rao
#: bound at the true poses, ``crlb_ratio_median`` / ``_p99`` the per-frame translation error ÷ that frame's
#: own-planes bound (:func:`graphmocap.core.metrics.crlb_ratio_stats`, as ``graphmocap evaluate``).
COLUMNS = (
    "take",
    "body",
    "status",
    "frames",
    *STATUSES,
    "seconds",
    "rmse_translation_mm",
    "rmse_rotation_deg",
    "crlb_translation_mm",
    "crlb_ratio_median",
    "crlb_ratio_p99",
    "computed_at",
    "error",
)
_NUMERIC = ("seconds", *METRICS)


def _row(take: str, body: str, status: str, computed_at: str, **values) -> dict:
    row = dict.fromkeys(COLUMNS)
    row.update(take=take, body=body, status=status, computed_at=computed_at, error="")
    row.update(values)
    for k in _NUMERIC:  # JSON has no NaN: unknown is null
        if isinstance(row[k], float) and not math.isfinite(row[k]):
            row[k] = None
    return row


def body_rows(take: str, bodies: list[str], written: dict, computed_at: str) -> list[dict]:
    """Rows of a take whose result folder was written (``written`` from ``write_take_result``)."""
    rows = []
    for name, b in zip(bodies, written["bodies"], strict=True):
        rows.append(
            _row(take, name, "ok", computed_at, frames=b["frames"], **b["counts"], seconds=b["seconds"], **b["metrics"])
        )
    return rows


def failure_rows(
    take: str, bodies: list[str] | None, error: str, computed_at: str, frames: int | None = None
) -> list[dict]:
    """Rows of a failed take: one per body when the bodies are known, else one with an empty body."""
    return [_row(take, name, "failed", computed_at, frames=frames, error=error) for name in (bodies or [""])]


def pending_rows(take: str) -> list[dict]:
    """The row of a take not run (the study was interrupted before it finished)."""
    return [_row(take, "", "pending", "")]


def totals(rows: list[dict], takes: dict[str, str]) -> dict:
    """Study totals: takes by state (``takes``: take → ``computed`` / ``up_to_date`` / ``pending``), and
    frames by status and tracking seconds summed over the rows of successful takes."""
    by_take: dict[str, set[str]] = {}
    for r in rows:
        by_take.setdefault(r["take"], set()).add(r["status"])
    ok = [r for r in rows if r["status"] == "ok"]
    out = {
        "takes": len(takes),
        "takes_ok": sum(1 for s in by_take.values() if s == {"ok"}),
        "takes_failed": sum(1 for s in by_take.values() if "failed" in s),
        "takes_pending": sum(1 for s in takes.values() if s == "pending"),
        "takes_computed": sum(1 for s in takes.values() if s == "computed"),
        "takes_up_to_date": sum(1 for s in takes.values() if s == "up_to_date"),
        "bodies": len(ok),
        "frames": sum(r["frames"] for r in ok),
    }
    for s in STATUSES:
        out[f"frames_{s}"] = sum(r[s] for r in ok)
    out["seconds"] = float(sum(r["seconds"] or 0.0 for r in ok))
    return out


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(["" if r[c] is None else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c]) for c in COLUMNS])
    return buf.getvalue()


def write_summary(out_dir: Path, rows: list[dict], head: dict) -> None:
    """Write ``summary.csv`` and ``summary.json`` (``head`` plus ``rows``) atomically."""
    write_json_atomic(out_dir / "summary.json", head | {"columns": list(COLUMNS), "rows": rows})
    tmp = out_dir / f".summary.csv.{uuid.uuid4().hex}.tmp"
    try:
        tmp.write_text(_csv_text(rows), encoding="utf-8")
        os.replace(tmp, out_dir / "summary.csv")
    finally:
        tmp.unlink(missing_ok=True)
