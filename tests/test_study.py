"""``graphmocap study`` on a real Dask cluster: same result folders as serial ``graphmocap track``, resumable,
failures as rows, the ``--scheduler`` path, a worker killed mid-task.

One 2-worker ``LocalCluster`` (processes, 127.0.0.1) serves the module; it is closed by the fixture.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from _study_takes import simulated_take, write_study

from graphmocap.cli.main import main
from graphmocap.core.result import STATUSES
from graphmocap.io.take_io import write_take
from graphmocap.study import run_study
from graphmocap.study.assemble import TIMING_KEYS
from graphmocap.study.cluster import study_client
from graphmocap.study.manifest import STATE_DIR, manifest_path
from graphmocap.study.summary import COLUMNS

pytest.importorskip("distributed")

FRAMES = 120
GOOD = ["empty", "lab_a/s01/walk", "lab_a/s02/raw", "lab_b/deep/er/ids", "lab_b/raw2"]
UNREACHABLE = "tcp://127.0.0.1:9"  # nothing listens there: a run that tried to use a cluster would fail


@pytest.fixture(scope="module")
def client():
    with study_client(workers=2, timeout_s=60) as c:
        yield c


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    write_study(root / "study", frames=FRAMES)
    return root / "study"


def serial_track(take: Path, out: Path, method: str = "batch") -> Path:
    assert main(["track", str(take), "--method", method, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def serial(study, tmp_path_factory):
    root = tmp_path_factory.mktemp("serial")
    return {rel: serial_track(study / rel, root / rel) for rel in GOOD}


def _fields_equal(a: str, b: str) -> bool:
    if a == b:
        return True
    try:
        return abs(float(a) - float(b)) <= 1e-12
    except ValueError:
        return False


def assert_same_result(got: Path, want: Path) -> None:
    """Same files; byte for byte except wall-clock timing in result.json and numbers within 1e-12."""
    files = sorted(p.relative_to(want).as_posix() for p in want.rglob("*") if p.is_file())
    assert sorted(p.relative_to(got).as_posix() for p in got.rglob("*") if p.is_file()) == files
    for name in files:
        a, b = (got / name).read_text(), (want / name).read_text()
        if name == "result.json":
            ja, jb = json.loads(a), json.loads(b)
            for j in (ja, jb):
                j.pop("seconds")
                for k in TIMING_KEYS:
                    j["info"].pop(k, None)
            assert ja == jb, name
        elif a != b:
            la, lb = a.splitlines(), b.splitlines()
            assert len(la) == len(lb), name
            for x, y in zip(la, lb, strict=True):
                fx, fy = x.replace(" ", ",").split(","), y.replace(" ", ",").split(",")
                assert len(fx) == len(fy) and all(map(_fields_equal, fx, fy)), f"{name}: {x!r} != {y!r}"


def test_study_gives_serial_track_folders_and_a_summary(study, serial, client, tmp_path, capsys):
    out = tmp_path / "results"
    rep = run_study(study, out, client=client)
    assert set(rep.takes) == set(GOOD) | {"lab_b/corrupt"}
    assert all(s == "computed" for s in rep.takes.values())
    for rel in GOOD:
        assert_same_result(out / rel, serial[rel])
    assert not (out / "lab_b" / "corrupt").exists()  # a failed take writes nothing
    by = {(r["take"], r["body"]): r for r in rep.rows}
    bad = by[("lab_b/corrupt", "")]
    assert bad["status"] == "failed" and bad["error"].startswith("observations.csv:8: ")
    assert by[("empty", "plate")]["failed"] == FRAMES and by[("empty", "plate")]["solved"] == 0
    walk = by[("lab_a/s01/walk", "tool")]
    assert walk["status"] == "ok" and walk["frames"] == FRAMES
    assert sum(walk[s] for s in STATUSES) == FRAMES  # (every frame has one status: weak counted too)
    assert walk["rmse_translation_mm"] > 0 and walk["crlb_ratio_median"] > 0  # the take has truth
    capsys.readouterr()
    assert main(["evaluate", str(serial["lab_a/s01/walk"]), str(study / "lab_a/s01/walk"), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)["bodies"]["tool"]  # the summary's accuracy is `evaluate`'s
    for k in ("rmse_translation_mm", "rmse_rotation_deg", "crlb_ratio_median", "crlb_ratio_p99"):
        assert walk[k] == pytest.approx(ev[k], rel=1e-12)
    assert rep.totals["takes_failed"] == 1 and rep.totals["takes_ok"] == 5 and rep.totals["bodies"] == 7
    header = (out / "summary.csv").read_text().splitlines()
    assert header[0] == ",".join(COLUMNS) and len(header) == 1 + len(rep.rows)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["totals"]["frames"] == 7 * FRAMES and doc["rows"] == rep.rows
    # everything is up to date now: a rerun uses no cluster at all (this scheduler address is dead)
    again = run_study(study, out, scheduler=UNREACHABLE, timeout_s=5)
    assert set(again.takes.values()) == {"up_to_date"} and again.rows == rep.rows


@pytest.mark.parametrize("method", ["fixed-lag", "baseline"])
def test_other_methods_assemble_per_body_runs_like_serial(study, client, tmp_path, method):
    sub = tmp_path / "study"
    rel = "lab_b/raw2"  # two bodies: the per-body runs are put back together
    shutil.copytree(study / rel, sub / rel)
    rep = run_study(sub, tmp_path / "out", method=method, client=client)
    assert [r["status"] for r in rep.rows] == ["ok", "ok"]
    assert_same_result(tmp_path / "out" / rel, serial_track(sub / rel, tmp_path / "serial" / rel, method))


def test_rerun_recomputes_only_what_changed(study, serial, client, tmp_path):
    sub = tmp_path / "study"
    for rel in ("lab_a/s02/raw", "lab_b/deep/er/ids", "empty"):
        shutil.copytree(study / rel, sub / rel)
    out = tmp_path / "out"
    run_study(sub, out, client=client)
    # a touched file with the same content keeps its take up to date (content hash), without a cluster
    os.utime(sub / "empty" / "observations.csv", ns=(1, 1))
    assert set(run_study(sub, out, scheduler=UNREACHABLE, timeout_s=5).takes.values()) == {"up_to_date"}
    # changed input, a lost manifest (crash after the rename), a leftover temporary folder
    take_yaml = sub / "lab_a" / "s02" / "raw" / "take.yaml"
    take_yaml.write_text(take_yaml.read_text().replace("meta:\n", "meta:\n  note: recalibrated\n", 1))
    manifest_path(out, "empty").unlink()
    (out / STATE_DIR / "tmp" / "deadbeef").mkdir(parents=True)
    (out / STATE_DIR / "tmp" / "deadbeef" / "plate.csv").write_text("half written")
    rep = run_study(sub, out, client=client)
    assert rep.takes == {"empty": "computed", "lab_a/s02/raw": "computed", "lab_b/deep/er/ids": "up_to_date"}
    assert not (out / STATE_DIR / "tmp" / "deadbeef").exists()
    assert "note: recalibrated" in (out / "lab_a" / "s02" / "raw" / "take.yaml").read_text()
    assert_same_result(out / "empty", serial["empty"])
    # other settings: every take again
    rep = run_study(sub, out, client=client, lag_s=0.2)
    assert set(rep.takes.values()) == {"computed"}


def test_interrupted_study_resumes_and_loses_nothing(study, serial, client, tmp_path):
    out = tmp_path / "out"

    def stop_after_first_written_take(prog):
        if prog.takes_done - prog.takes_failed >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, out, client=client, progress=stop_after_first_written_take)
    pending = json.loads((out / "summary.json").read_text())["totals"]["takes_pending"]
    assert 1 <= pending <= 5
    deadline = time.monotonic() + 30  # a cancelled task still running on a worker may finish its (atomic) rename
    while any(client.processing().values()) and time.monotonic() < deadline:
        time.sleep(0.05)
    done = [rel for rel in GOOD if (out / rel).exists()]
    assert done
    for rel in done:  # whatever is in place is complete
        assert_same_result(out / rel, serial[rel])
    rep = run_study(study, out, client=client)
    assert "pending" not in rep.takes.values() and list(rep.takes.values()).count("up_to_date") >= 1
    for rel in GOOD:
        assert_same_result(out / rel, serial[rel])


def test_foreign_folder_in_results_is_a_failed_row_not_overwritten(study, client, tmp_path):
    sub = tmp_path / "study"
    shutil.copytree(study / "empty", sub / "a")
    shutil.copytree(study / "empty", sub / "b")
    (tmp_path / "out" / "a").mkdir(parents=True)
    (tmp_path / "out" / "a" / "notes.txt").write_text("mine")
    rep = run_study(sub, tmp_path / "out", client=client)
    by = {r["take"]: r for r in rep.rows}
    assert by["a"]["status"] == "failed" and "not a result folder" in by["a"]["error"]
    assert by["b"]["status"] == "ok"
    assert (tmp_path / "out" / "a" / "notes.txt").read_text() == "mine"


def _study_killing_workers(client, study: Path, out: Path, kills: dict[str, int], method: str) -> tuple:
    """Run a study in a thread; kill the worker of take T's track task ``kills[T]`` times.

    Only a worker busy with that one take alone is killed, so each death involves that take's tasks
    only, and only while both workers are up (losing every worker at once makes the cluster drop one
    of its nannies). Returns the report, the killed worker pids per take and a killed track key per take.
    """
    result: dict = {}
    runner = threading.Thread(target=lambda: result.update(rep=run_study(study, out, method=method, client=client)))
    runner.start()
    killed: dict[str, set] = {t: set() for t in kills}
    keys: dict[str, str] = {}
    pids: dict[str, int] = {}  # worker address -> pid, asked once while the worker is known to be up
    dead: set[str] = set()  # the scheduler may list a killed worker for a while: never ask it (a 30 s timeout)
    deadline = time.monotonic() + 90
    while runner.is_alive() and time.monotonic() < deadline:
        processing = {a: r for a, r in client.processing().items() if a not in dead}
        for addr, running in processing.items() if len(processing) == 2 else ():
            takes = {str(k).split("-")[1] for k in running}  # keys are STAGE-TAKE-...
            track = [str(k) for k in running if str(k).startswith("track-")]
            if len(takes) == 1 and track and len(killed.get(take := takes.pop(), ())) < kills.get(take, 0):
                if addr not in pids:
                    pid = client.run(os.getpid, workers=[addr], on_error="return").get(addr)
                    if not isinstance(pid, int):
                        continue
                    pids[addr] = pid
                os.kill(pids[addr], signal.SIGKILL)  # the task is on that worker and runs for a second or more
                dead.add(addr)
                killed[take].add(pids[addr])
                keys[take] = track[0]
        time.sleep(0.02)
    runner.join(timeout=60)
    assert not runner.is_alive()
    client.wait_for_workers(2, timeout=60)  # the nannies restart the killed workers
    return result["rep"], {t: len(p) for t, p in killed.items()}, keys


def test_a_worker_killed_mid_task_is_retried_once(client, study, tmp_path):
    write_take(simulated_take(700, 11), tmp_path / "long" / "long")
    rep, n_killed, keys = _study_killing_workers(client, tmp_path / "long", tmp_path / "out", {"long": 1}, "batch")
    assert n_killed == {"long": 1} and rep.rows[0]["status"] == "ok"
    assert sum(1 for s in client.story(keys["long"]) if s[2] == "processing") >= 2  # it ran again
    assert_same_result(tmp_path / "out" / "long", serial_track(tmp_path / "long" / "long", tmp_path / "ser"))


def test_a_task_whose_workers_die_twice_is_a_failed_row(client, study, tmp_path):
    write_take(simulated_take(6000, 12), tmp_path / "study" / "crash")  # its track task outlasts a worker restart
    shutil.copytree(study / "empty", tmp_path / "study" / "other")
    rep, n_killed, _ = _study_killing_workers(client, tmp_path / "study", tmp_path / "out", {"crash": 2}, "fixed-lag")
    rows = {r["take"]: r for r in rep.rows}
    assert n_killed == {"crash": 2}
    assert rows["crash"]["status"] == "failed" and rows["crash"]["error"].startswith("KilledWorker")
    assert rows["other"]["status"] == "ok"  # the study went on
    assert not manifest_path(tmp_path / "out", "crash").exists()  # a crash may not repeat: a rerun retries it


@pytest.fixture
def external_cluster(tmp_path):
    """``dask scheduler`` and ``dask worker`` as separate processes on 127.0.0.1; stopped at the end."""
    sfile = tmp_path / "scheduler.json"
    common = {"start_new_session": True, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sfile)],
            **common,
        )
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not sfile.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sfile.read_text())["address"]
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1", "--nworkers", "1",
                 "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"],
                **common,
            )
        )  # fmt: skip
        yield address
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


def test_scheduler_path_cli(study, serial, external_cluster, tmp_path, capsys):
    sub = tmp_path / "study"
    for rel in ("lab_a/s01/walk", "lab_b/corrupt"):
        shutil.copytree(study / rel, sub / rel)
    code = main(["study", str(sub), "--out", str(tmp_path / "out"), "--scheduler", external_cluster, "--json"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 1  # one take failed
    totals = json.loads(lines[-1])
    assert totals["takes"] == 2 and totals["takes_failed"] == 1 and totals["workers"] == 1
    assert any("failed lab_b/corrupt: observations.csv:8" in line for line in lines)
    assert_same_result(tmp_path / "out" / "lab_a" / "s01" / "walk", serial["lab_a/s01/walk"])
