"""Locate shipped configuration files (works from a source tree and from an installed wheel)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["configs_root", "config_path"]


def configs_root() -> Path:
    """Folder holding ``rigs/``, ``bodies/``, ``scenarios/`` and ``solvers/``.

    Installed, that is the package ``graphmocap.configs`` (the repository's ``configs/`` shipped in the
    wheel); run from a source tree (``python -m pytest`` in a checkout), it is ``configs/`` beside
    the ``graphmocap`` package.
    """
    try:
        return Path(str(resources.files("graphmocap.configs")))
    except ModuleNotFoundError:
        import graphmocap

        return Path(graphmocap.__file__).resolve().parent.parent / "configs"


def config_path(name: str | Path) -> Path:
    """Resolve ``name``: an existing path as given, else relative to :func:`configs_root`.

    ``config_path("scenarios/default.yaml")`` and ``config_path("configs/scenarios/default.yaml")``
    both work from any working directory.
    """
    p = Path(name)
    if p.exists():
        return p
    parts = p.parts[1:] if p.parts and p.parts[0] == "configs" else p.parts
    q = configs_root().joinpath(*parts)
    if q.exists():
        return q
    raise FileNotFoundError(f"config file not found: {name}")
