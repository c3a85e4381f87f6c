"""What makes a take's result "complete and up to date", and atomic writes of files and folders.

A manifest is written for each take once its result folder (or its failure) is final, at
``RESULTS/.study/manifests/<take>.json``::

    {"format": "graphmocap-study-manifest", "version": 1, "graphmocap": "0.1.0",
     "job": {...}, "job_hash": "<sha256 of the job>", "status": "ok" | "failed",
     "inputs": {"observations.csv": {"size": 123, "mtime_ns": 1700000000000000000, "sha256": "..."}, ...},
     "rows": [<summary rows>], "computed_at": "2026-12-16T08:00:00Z"}

A take is up to date when its manifest exists, names the same graphmocap version and job hash, its
input files are the same set with the same sizes and (same modification time, or else the same
SHA-256), and, for ``ok``, the result folder holds its ``result.json``. The result folder itself is
written to a temporary folder and renamed into place; the manifest is written after the rename, so a
folder without a manifest (a crash in between) is simply recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path

import graphmocap
from graphmocap.io.results import RESULT_JSON
from graphmocap.io.schema import BODIES_FILE, RIG_FILE
from graphmocap.io.take_io import OBS_FILE, TAKE_FILE, TRUTH_DIR

__all__ = [
    "STATE_DIR",
    "MANIFEST_FORMAT",
    "input_files",
    "input_record",
    "job_hash",
    "manifest_path",
    "read_manifest",
    "write_manifest",
    "up_to_date",
    "write_json_atomic",
    "replace_folder",
]

#: Folder inside RESULTS holding the study's bookkeeping (manifests, temporary and discarded folders, lock).
STATE_DIR = ".study"
MANIFEST_FORMAT = "graphmocap-study-manifest"
_MANIFEST_VERSION = 1


def input_files(take_dir: Path) -> list[str]:
    """Names (relative, ``/``-separated) of the files :func:`graphmocap.io.take_io.read_take` reads."""
    names = [n for n in (TAKE_FILE, BODIES_FILE, RIG_FILE, OBS_FILE) if (take_dir / n).is_file()]
    tdir = take_dir / TRUTH_DIR
    if tdir.is_dir():
        names += [f"{TRUTH_DIR}/{f.name}" for f in sorted(tdir.glob("*.tum")) if f.is_file()]
    return names


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def input_record(take_dir: Path, *, with_hash: bool = True) -> dict[str, dict]:
    """``{name: {"size", "mtime_ns", "sha256"}}`` of the take's input files (stat taken before hashing)."""
    rec = {}
    for name in input_files(take_dir):
        st = (take_dir / name).stat()
        rec[name] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
        if with_hash:
            rec[name]["sha256"] = _sha256(take_dir / name)
    return rec


def job_hash(job: dict) -> str:
    """SHA-256 of the job (method, direction, lag, solver settings) in canonical JSON."""
    return hashlib.sha256(json.dumps(job, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def manifest_path(out_dir: Path, rel: str) -> Path:
    return out_dir / STATE_DIR / "manifests" / f"{rel}.json"


def read_manifest(path: Path) -> dict | None:
    """The manifest at ``path``, or None when missing or unreadable (then the take is recomputed)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or doc.get("version") != _MANIFEST_VERSION:
        return None
    return doc


def write_manifest(path: Path, *, job: dict, status: str, inputs: dict, rows: list[dict], computed_at: str) -> None:
    doc = {
        "format": MANIFEST_FORMAT,
        "version": _MANIFEST_VERSION,
        "graphmocap": graphmocap.__version__,
        "job": job,
        "job_hash": job_hash(job),
        "status": status,
        "inputs": inputs,
        "rows": rows,
        "computed_at": computed_at,
    }
    write_json_atomic(path, doc)


def up_to_date(manifest: dict | None, take_dir: Path, result_dir: Path, job: dict) -> bool:
    """Whether ``manifest`` still describes the take's result (see the module docstring).

    A file whose modification time changed but whose content (SHA-256) did not keeps the take up to
    date; the manifest's recorded time is then refreshed in place (in the dict).
    """
    if manifest is None or manifest.get("graphmocap") != graphmocap.__version__:
        return False
    if manifest.get("job_hash") != job_hash(job) or manifest.get("status") not in ("ok", "failed"):
        return False
    if manifest["status"] == "ok" and not (result_dir / RESULT_JSON).is_file():
        return False
    recorded = manifest.get("inputs") or {}
    try:
        now = input_record(take_dir, with_hash=False)
    except OSError:
        return False
    if set(now) != set(recorded):
        return False
    for name, st in now.items():
        old = recorded[name]
        if st["size"] != old.get("size"):
            return False
        if st["mtime_ns"] != old.get("mtime_ns"):
            try:
                if _sha256(take_dir / name) != old.get("sha256"):
                    return False
            except OSError:
                return False
            old["mtime_ns"] = st["mtime_ns"]
    return True


def write_json_atomic(path: Path, doc: dict) -> None:
    """Write ``doc`` as JSON to ``path`` through a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def replace_folder(new: Path, final: Path, trash_root: Path) -> None:
    """Move the complete folder ``new`` to ``final``, replacing an earlier result folder there.

    The earlier folder is first renamed into ``trash_root`` and deleted afterwards, so ``final`` is at
    every moment absent, the old result or the new one — never a mixture.

    Raises
    ------
    FileExistsError
        ``final`` exists and is not a result folder (no ``result.json``): it is left alone.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    for attempt in range(3):  # another writer of the same take (a cancelled task of an earlier run) may race
        old = None
        if final.exists():
            if not (final / RESULT_JSON).is_file():
                raise FileExistsError(f"{final} exists and is not a result folder (no {RESULT_JSON}); not replacing it")
            trash_root.mkdir(parents=True, exist_ok=True)
            old = trash_root / uuid.uuid4().hex
            try:
                os.rename(final, old)
            except FileNotFoundError:  # the other writer moved it first
                old = None
        try:
            os.rename(new, final)
        except OSError:  # ENOTEMPTY / EEXIST: a folder appeared at final in between
            if attempt == 2:
                raise
            continue
        finally:
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        return
