"""Find the take folders of a study: every folder below the study folder that holds a ``take.yaml``."""

from __future__ import annotations

import os
from pathlib import Path

from graphmocap.io.take_io import TAKE_FILE

__all__ = ["discover_takes"]


def discover_takes(study_dir: str | Path, exclude: tuple[str | Path, ...] = ()) -> list[tuple[str, Path]]:
    """Take folders below ``study_dir``, sorted by relative path.

    A folder holding ``take.yaml`` is a take; its own subfolders (``truth/``, ...) are not searched
    further. Hidden folders (name starting with ``.``) and the folders in ``exclude`` (e.g. the results
    folder when it lies inside the study) are skipped. Symbolic links to folders are followed once
    (a link cycle is visited once).

    Parameters
    ----------
    study_dir : the study folder (itself not a take).
    exclude : folders to skip with everything below them.

    Returns
    -------
    list of ``(relative path with "/" separators, absolute Path)``.
    """
    root = Path(study_dir).resolve()
    skip = {Path(e).resolve() for e in exclude}
    seen: set[Path] = set()
    found: list[tuple[str, Path]] = []
    for here, dirs, files in os.walk(root, followlinks=True):
        real = Path(here).resolve()
        if real in seen or real in skip:
            dirs[:] = []
            continue
        seen.add(real)
        if TAKE_FILE in files and Path(here) != root:
            found.append((Path(here).relative_to(root).as_posix(), Path(here)))
            dirs[:] = []  # a take is a leaf: its truth/ folder is not a take
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
    return sorted(found)
