"""``run_study``: track every take of a study folder on Dask, resumably (the library call behind
``graphmocap study``)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import shutil
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import graphmocap
from graphmocap.io.take_io import TAKE_FILE
from graphmocap.study import summary as _summary
from graphmocap.study.discover import discover_takes
from graphmocap.study.manifest import (
    STATE_DIR,
    job_hash,
    manifest_path,
    read_manifest,
    up_to_date,
    write_manifest,
)

__all__ = ["run_study", "StudyProgress", "StudyReport", "study_job"]

SUMMARY_FORMAT = "graphmocap-study-summary"


@dataclass
class StudyProgress:
    """What is done so far (handed to the ``progress`` callback after every finished task).

    ``takes_done`` includes the takes already up to date; ``frames_*`` count frames × bodies of the takes
    run now, ``frames_total`` over the ``takes_loaded`` takes read so far (of ``takes_to_run``);
    ``takes_failed`` the takes failed so far.
    """

    takes_total: int
    takes_to_run: int
    takes_done: int = 0
    takes_failed: int = 0
    takes_loaded: int = 0
    frames_total: int = 0
    frames_done: int = 0
    started: float = field(default_factory=time.perf_counter)

    def eta_s(self) -> float:
        """Seconds left at the frame rate so far (NaN before the first body finished)."""
        elapsed = time.perf_counter() - self.started
        if self.frames_done <= 0 or self.takes_loaded <= 0:
            return float("nan")
        expected = self.frames_total * self.takes_to_run / self.takes_loaded  # unread takes: sized like the read
        return max(expected - self.frames_done, 0.0) * elapsed / self.frames_done


@dataclass
class StudyReport:
    """Outcome of :func:`run_study`.

    Attributes
    ----------
    rows : summary rows (see :data:`graphmocap.study.summary.COLUMNS`), by take then body
    totals : the totals written to ``summary.json`` (also ``wall_s`` and ``workers``)
    takes : take → ``computed`` (this run), ``up_to_date`` (skipped) or ``pending`` (not run)
    """

    rows: list[dict]
    totals: dict
    takes: dict[str, str]


def study_job(method: str, settings: dict, direction: str = "forward", lag_s: float | None = None) -> dict:
    """The job every take of a study runs (what a manifest's job hash covers)."""
    from graphmocap.tools.track import METHODS

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if direction not in ("forward", "backward", "both"):
        raise ValueError(f"direction must be forward, backward or both, got {direction!r}")
    return {
        "method": method,
        "direction": direction,
        "lag_s": None if lag_s is None else float(lag_s),
        "settings": settings,
    }


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@contextlib.contextmanager
def _locked(state: Path) -> Iterator[None]:
    """Hold ``state/lock`` so two studies never write the same results folder at once."""
    import fcntl

    state.mkdir(parents=True, exist_ok=True)
    with open(state / "lock", "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            who = f.read().strip() or "another process"
            raise RuntimeError(f"{state.parent}: another graphmocap study is writing here ({who})") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def run_study(
    study_dir: str | Path,
    out_dir: str | Path,
    *,
    method: str = "batch",
    settings: dict | None = None,
    direction: str = "forward",
    lag_s: float | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    dashboard: str | None = None,
    force: bool = False,
    progress: Callable[[StudyProgress], None] | None = None,
    timeout_s: float = 60.0,
) -> StudyReport:
    """Track every take under ``study_dir`` into ``out_dir/<relative path>/`` (as ``graphmocap track``).

    Parameters
    ----------
    study_dir : folder searched recursively for take folders (:func:`discover_takes`).
    out_dir : results folder: one result folder per take, ``summary.csv``, ``summary.json`` and the
        bookkeeping folder ``.study/`` (manifests, lock).
    method, settings, direction, lag_s : as for :func:`graphmocap.tools.track.run_method`
        (``settings`` None: the shipped default solver settings).
    workers : processes of the embedded ``LocalCluster`` (default: the CPU cores).
    scheduler : ``tcp://HOST:PORT`` of an existing Dask scheduler instead of the embedded cluster.
    client : an existing ``distributed.Client`` to use (left open).
    dashboard : ``HOST:PORT`` for the embedded cluster's dashboard (default: none).
    force : recompute takes that are up to date.
    progress : called with a :class:`StudyProgress` after each finished task.
    timeout_s : bound on connecting to a scheduler, waiting for its first worker and shutting down.

    Returns
    -------
    StudyReport. A take that fails is a ``failed`` row with its error; it never stops the others.
    No cluster is started when every take is up to date.

    Raises
    ------
    FileNotFoundError, ValueError, RuntimeError
        A missing study folder, a study folder that is itself a take, a results folder in use by
        another study, workers that cannot see the folders. ``KeyboardInterrupt`` propagates after
        the summary is written (finished takes are kept; a rerun resumes).
    """
    t_wall = time.perf_counter()
    study = Path(study_dir).resolve()
    out = Path(out_dir).resolve()
    if not study.is_dir():
        raise FileNotFoundError(f"{study_dir}: study folder not found")
    if (study / TAKE_FILE).is_file():
        raise ValueError(
            f"{study_dir} is a take folder: a study is a folder of takes (use `graphmocap track` for one take)"
        )
    if out == study:
        raise ValueError(f"{out_dir}: the results folder must not be the study folder")
    if settings is None:
        from graphmocap.io.solver_config import load_solver_config

        settings = load_solver_config(None)
    job = study_job(method, settings, direction, lag_s)
    out.mkdir(parents=True, exist_ok=True)
    state = out / STATE_DIR
    with _locked(state):
        takes = discover_takes(study, exclude=(out,))
        rows: dict[str, list[dict]] = {}
        status: dict[str, str] = {}
        todo: list[tuple[str, Path]] = []
        for rel, path in takes:
            mpath = manifest_path(out, rel)
            man = None if force else read_manifest(mpath)
            before = repr(man)
            if up_to_date(man, path, out / rel, job):
                rows[rel] = man["rows"]
                status[rel] = "up_to_date"
                if repr(man) != before:  # only modification times changed: record them
                    write_manifest(mpath, **{k: man[k] for k in ("job", "status", "inputs", "rows", "computed_at")})
            else:
                todo.append((rel, path))
                status[rel] = "pending"
        n_workers = 0
        try:
            if todo:
                for leftover in ("tmp", "trash"):  # from an interrupted run: never final, safe to drop
                    shutil.rmtree(state / leftover, ignore_errors=True)
                with _client(client, workers, scheduler, dashboard, timeout_s) as cl:
                    from graphmocap.study.cluster import check_workers

                    check_workers(cl, [str(study), str(out)])
                    n_workers = len(cl.scheduler_info(n_workers=-1)["workers"])
                    _run(cl, todo, job, out, state, rows, status, progress, len(takes))
        finally:
            ordered = [r for rel, _ in takes for r in rows.get(rel) or _summary.pending_rows(rel)]
            tot = _summary.totals(ordered, status) | {"wall_s": time.perf_counter() - t_wall, "workers": n_workers}
            head = {
                "format": SUMMARY_FORMAT,
                "graphmocap": graphmocap.__version__,
                "study": str(study),
                "results": str(out),
                "method": method,
                "job_hash": job_hash(job),
                "totals": tot,
            }
            _summary.write_summary(out, ordered, head)
    return StudyReport(ordered, tot, status)


@contextlib.contextmanager
def _client(client, workers, scheduler, dashboard, timeout_s) -> Iterator:
    if client is not None:
        yield client
        return
    from graphmocap.study.cluster import study_client

    with study_client(workers, scheduler, dashboard, timeout_s) as cl:
        yield cl


def _run(client, todo, job, out: Path, state: Path, rows: dict, status: dict, progress, n_takes: int) -> None:
    """Submit every take of ``todo`` and collect the outcomes as they finish."""
    _Run(client, job, out, state, rows, status, StudyProgress(n_takes, len(todo), n_takes - len(todo))).go(
        todo, progress
    )


class _Run:
    """One pass over the takes to do: submits each take's graph (see :mod:`graphmocap.study.tasks`) and
    turns finished futures into summary rows and manifests."""

    def __init__(self, client, job: dict, out: Path, state: Path, rows: dict, status: dict, prog: StudyProgress):
        from distributed import as_completed

        self.client, self.job, self.out, self.state = client, job, out, state
        self.rows, self.status, self.prog = rows, status, prog
        self.token = uuid.uuid4().hex[:8]
        # future key -> (stage, take, extra, future) of the futures awaited. No other future is held, so
        # the cluster frees a take's data as soon as its result folder is written.
        self.pending: dict[str, tuple] = {}
        self.ac = as_completed()

    def submit(self, stage: str, prio: int, fn, *args, key: str):
        return self.client.submit(fn, *args, key=f"{stage}-{key}-{self.token}", priority=prio, retries=1, pure=False)

    def wait_for(self, fut, stage: str, rel: str, extra) -> None:
        self.pending[fut.key] = (stage, rel, extra, fut)
        self.ac.add(fut)

    def go(self, todo: list[tuple[str, Path]], progress) -> None:
        from graphmocap.study import tasks

        for i, (rel, path) in enumerate(todo):
            manifest_path(self.out, rel).unlink(missing_ok=True)  # the old result no longer counts as done
            prio = 10 * (len(todo) - i)  # earlier takes first, and a take's later stages before new loads
            load = self.submit("load", prio, tasks.load_take, str(path), key=rel)
            self.wait_for(self.submit("info", prio + 1, tasks.take_info, load, key=rel), "info", rel, (load, prio))
        del load
        try:
            for fut in self.ac:
                stage, rel, extra, _ = self.pending.pop(fut.key)
                if fut.status != "finished":  # a Dask-side failure (e.g. a task whose worker died twice)
                    if stage != "track":  # a failed track also fails its take's write, which reports it
                        exc = fut.exception()
                        bodies = extra[1] if stage == "write" else None
                        self.finish(rel, _summary.failure_rows(rel, bodies, f"{type(exc).__name__}: {exc}", _now()))
                elif stage == "info":
                    self.on_info(rel, fut.result(), *extra)
                elif stage == "track":
                    self.prog.frames_done += extra
                else:
                    self.on_write(rel, fut.result(), *extra)
                fut.release()
                del fut, extra
                if progress is not None:
                    progress(self.prog)
        except BaseException:
            self.client.cancel([f for *_, f in self.pending.values() if not f.done()])
            raise

    def on_info(self, rel: str, info: dict, load, prio: int) -> None:
        from graphmocap.study import tasks

        self.prog.takes_loaded += 1
        if not info["ok"]:
            self.finish(rel, _summary.failure_rows(rel, None, info["error"], _now()), info)
            return
        bodies, frames = info["bodies"], info["frames"]
        self.prog.frames_total += frames * len(bodies)
        header = self.submit("header", prio + 2, tasks.take_header, load, key=rel)
        outcomes = []
        for b in bodies:
            piece = self.submit("piece", prio + 2, tasks.take_piece, load, b, key=f"{rel}-{b}")
            outcomes.append(self.submit("track", prio + 3, tasks.track_body, piece, self.job, key=f"{rel}-{b}"))
            self.wait_for(outcomes[-1], "track", rel, frames)
        args = (header, outcomes, self.job, str(self.out / rel), str(self.state))
        self.wait_for(
            self.submit("write", prio + 4, tasks.write_take_result, *args, key=rel), "write", rel, (info, bodies)
        )

    def on_write(self, rel: str, res: dict, info: dict, bodies: list[str]) -> None:
        when = _now()
        if res["ok"]:
            self.finish(rel, _summary.body_rows(rel, bodies, res, when), {"cacheable": True, "inputs": info["inputs"]})
        else:
            err = f"body {res['body']}: {res['error']}" if res.get("body") else res["error"]
            rows = _summary.failure_rows(rel, bodies, err, when, info["frames"])
            self.finish(rel, rows, {"cacheable": res["cacheable"], "inputs": info["inputs"]})

    def finish(self, rel: str, rows: list[dict], record: dict | None = None) -> None:
        """Take ``rel`` is done: keep its rows; write its manifest unless its outcome may not repeat
        (``record`` None or not ``cacheable``: a rerun tries the take again)."""
        self.rows[rel] = rows
        self.status[rel] = "computed"
        self.prog.takes_done += 1
        failed = any(r["status"] == "failed" for r in rows)
        self.prog.takes_failed += failed
        if record is not None and record.get("cacheable") and record.get("inputs") is not None:
            write_manifest(
                manifest_path(self.out, rel),
                job=self.job,
                status="failed" if failed else "ok",
                inputs=record["inputs"],
                rows=rows,
                computed_at=rows[0]["computed_at"],
            )
