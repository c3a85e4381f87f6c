"""Solver settings files (``configs/solvers/*.yaml``)."""

from __future__ import annotations

from pathlib import Path

import yaml

from graphmocap.io.configs import config_path

__all__ = ["load_solver_config", "DEFAULT_SOLVER_CONFIG"]

DEFAULT_SOLVER_CONFIG = "solvers/default.yaml"
_SECTIONS = ("baseline", "smoother", "lighthouse", "points", "status")


def load_solver_config(path: str | Path | None = None) -> dict:
    """Read a solver settings YAML: a mapping with optional sections ``baseline``, ``smoother``, ``lighthouse`` and
    ``points`` (single markers, checked by :func:`graphmocap.io.points_io.read_points_settings`: ``file:line`` errors)
    and ``status`` (``weak_std_m``: :mod:`graphmocap.core.weak`).

    ``None`` loads the shipped default. Errors name the file.
    """
    p = config_path(path or DEFAULT_SOLVER_CONFIG)
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise ValueError(f"{p}{where}: invalid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping with sections {', '.join(_SECTIONS)}")
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ValueError(f"{p}: unknown section(s) {', '.join(unknown)}; expected {', '.join(_SECTIONS)}")
    points = {}
    if data.get("points") is not None:
        from graphmocap.io.points_io import read_points_settings

        points = read_points_settings(p)  # checked with file:line errors
    for s in _SECTIONS:
        if data.get(s) is not None and not isinstance(data[s], dict):
            raise ValueError(f"{p}: section {s!r} must be a mapping")
    out = {s: dict(data.get(s) or {}) for s in _SECTIONS}
    out["points"] = points
    return out
