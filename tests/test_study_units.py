"""The study's building blocks without a cluster: body subsets, discovery, assembly, lock, progress line."""

from __future__ import annotations

import io

import numpy as np
import pytest
from _study_takes import simulated_take

from graphmocap.cli.study import _Bar
from graphmocap.core.crlb import frame_crlb
from graphmocap.core.result import BodyTrack
from graphmocap.io.take_io import write_take
from graphmocap.study import discover_takes, run_study
from graphmocap.study.assemble import assemble_result
from graphmocap.study.manifest import STATE_DIR
from graphmocap.study.runner import StudyProgress, _locked

TWO = ("bodies/plate_6.yaml", "bodies/tool_4.yaml")


def test_with_bodies_keeps_one_bodys_rows_truth_and_reindexed_wrong_ids():
    take = simulated_take(120, 7, bodies=TWO, wrong_id_rate=0.05)
    wrong = np.asarray(take.meta["wrong_id_rows"])
    assert wrong.size > 0
    for body in take.bodies:
        piece = take.with_bodies([body.name])
        rows = np.flatnonzero(np.isin(take.observations.marker, body.marker_ids))
        assert [b.name for b in piece.bodies] == [body.name] and list(piece.truth) == [body.name]
        np.testing.assert_array_equal(piece.observations.normal, take.observations.normal[rows])
        np.testing.assert_array_equal(piece.observations.frame, take.observations.frame[rows])
        # the same rows are flagged as wrong IDs, now by their index in the piece
        np.testing.assert_array_equal(rows[piece.meta["wrong_id_rows"]], wrong[np.isin(wrong, rows)])
        full = frame_crlb(take, body.name)["translation_m"]
        np.testing.assert_array_equal(frame_crlb(piece, body.name)["translation_m"], full)


def test_discovery_skips_hidden_nested_and_results_folders(tmp_path):
    take = simulated_take(30, 1)
    for rel in ("b/t2", "a/t1", "a/t1/inner", ".hidden/t3", "results/x"):
        write_take(take, tmp_path / rel)
    found = discover_takes(tmp_path, exclude=(tmp_path / "results",))
    assert [rel for rel, _ in found] == ["a/t1", "b/t2"]  # a take's subfolders are not searched
    assert found[0][1] == tmp_path / "a" / "t1"


def test_assembly_refuses_info_that_differs_between_bodies():
    t = BodyTrack.empty("a", np.arange(3.0))
    u = BodyTrack.empty("b", np.arange(3.0))
    merged = assemble_result("batch", [(t, {"q": {"a": 1}, "k": 2}, 1.0), (u, {"q": {"b": 3}, "k": 2}, 2.0)])
    assert (
        merged.info == {"q": {"a": 1, "b": 3}, "k": 2} and merged.seconds == 3.0 and list(merged.tracks) == ["a", "b"]
    )
    with pytest.raises(ValueError, match="'k' differs"):
        assemble_result("batch", [(t, {"k": 2}, 1.0), (u, {"k": 3}, 1.0)])


def test_a_results_folder_in_use_is_refused(tmp_path):
    write_take(simulated_take(30, 1), tmp_path / "study" / "t")
    with _locked(tmp_path / "out" / STATE_DIR):
        with pytest.raises(RuntimeError, match="another graphmocap study is writing here"):
            run_study(tmp_path / "study", tmp_path / "out", scheduler="tcp://127.0.0.1:9", timeout_s=5)


def test_study_folder_must_be_a_folder_of_takes(tmp_path):
    write_take(simulated_take(30, 1), tmp_path / "t")
    with pytest.raises(ValueError, match="is a take folder"):
        run_study(tmp_path / "t", tmp_path / "out")
    with pytest.raises(FileNotFoundError):
        run_study(tmp_path / "nope", tmp_path / "out")


def test_progress_line_shows_takes_frames_failures_and_eta():
    out = io.StringIO()
    prog = StudyProgress(takes_total=10, takes_to_run=8, takes_done=4, takes_failed=1, takes_loaded=4)
    prog.frames_total, prog.frames_done = 4000, 2000
    _Bar(out)(prog)
    line = out.getvalue()
    assert "4/10 takes" in line and "2,000/4,000 frames" in line and "1 failed" in line and "eta" in line
