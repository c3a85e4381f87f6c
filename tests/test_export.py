"""Export of result folders: C3D (ezc3d), TUM, merged CSV; evo interoperability when evo is installed."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.export import export_result, marker_trajectories
from graphmocap.io.results import write_result
from graphmocap.io.tum import read_tum, write_tum
from graphmocap.sim import document_rig, plate_6, rig_subset, simulate, tool_4

RATE = 120.0
FRAMES = 60


@pytest.fixture(scope="module")
def take():
    spec = {
        "name": "export-test",
        "rate_hz": RATE,
        "frames": FRAMES,
        "start_time": 2.5,
        "motion": {"type": "synthetic", "params": {"amplitude_m": [0.3, 0.3, 0.2]}},
    }
    return simulate(spec, np.random.default_rng(7), rig=rig_subset(document_rig(), 8), bodies=[plate_6(), tool_4()])


def _track_from_truth(name: str, truth: np.ndarray, times: np.ndarray, failed: list[int], offset_m: float, std: bool):
    """A track equal to the truth shifted by ``offset_m`` along x, with ``failed`` frames and a flagged plane."""
    tr = BodyTrack.empty(name, times)
    tr.position = truth[:, :3] + np.array([offset_m, 0.0, 0.0])
    tr.quat = truth[:, 3:].copy()
    tr.status[:] = "solved"
    tr.status[3] = "predicted"
    tr.status[failed] = "failed"
    tr.position[failed] = np.nan
    tr.quat[failed] = np.nan
    tr.planes_used[:] = 12
    tr.residual_rms_m[:] = 1e-4
    tr.residual_rms_m[failed] = np.nan
    tr.iterations[:] = 2
    if std:
        tr.std = np.full((len(times), 6), 1e-4)
    tr.flagged = [(5, 3, 7)]
    return tr


@pytest.fixture(scope="module")
def result_dir(take, tmp_path_factory):
    times = take.frame_times
    tracks = {
        "plate": _track_from_truth("plate", take.truth["plate"], times, [10, 11, 12], 0.001, std=True),
        "tool": _track_from_truth("tool", take.truth["tool"], times, [40], 0.0, std=False),
    }
    d = tmp_path_factory.mktemp("result")
    write_result(TrackResult("batch", tracks, seconds=0.5), d, take)
    return d, tracks


def _expected_markers(take, name: str, failed: list[int], offset_m: float) -> np.ndarray:
    """(F, M, 3) world markers R X + t from the truth, independent of the exporter."""
    b = take.body(name)
    tr = take.truth[name]
    order = np.argsort(b.marker_ids)
    out = np.empty((FRAMES, b.n_markers, 3))
    for f in range(FRAMES):
        R = quat_to_rotmat(tr[f, 3:])
        out[f] = b.points[order] @ R.T + tr[f, :3] + np.array([offset_m, 0.0, 0.0])
    out[failed] = np.nan
    return out


def test_c3d_round_trip(take, result_dir, tmp_path):
    d, _ = result_dir
    out = tmp_path / "markers.c3d"
    assert export_result(d, "c3d", out) == [out]
    c = ezc3d.c3d(str(out))
    par = c["parameters"]["POINT"]
    labels = [s.strip() for s in par["LABELS"]["value"]]
    plate, tool = take.body("plate"), take.body("tool")
    assert labels == [f"plate:{i}" for i in sorted(plate.marker_ids)] + [f"tool:{i}" for i in sorted(tool.marker_ids)]
    assert float(par["RATE"]["value"][0]) == RATE
    assert par["UNITS"]["value"][0].strip() == "mm"
    pts_m = np.asarray(c["data"]["points"][:3], float).transpose(2, 1, 0) / 1e3  # (F, P, 3), mm → m
    assert pts_m.shape == (FRAMES, plate.n_markers + tool.n_markers, 3)
    expected = np.concatenate(
        [_expected_markers(take, "plate", [10, 11, 12], 0.001), _expected_markers(take, "tool", [40], 0.0)], axis=1
    )
    missing = np.isnan(expected[..., 0])
    # failed frames stay missing: NaN on reading, residual −1 in the file
    assert np.array_equal(np.isnan(pts_m[..., 0]), missing)
    res = np.asarray(c["data"]["meta_points"]["residuals"])[0].T  # (F, P)
    assert np.all(res[missing] == -1.0)
    assert np.all(res[~missing] >= 0.0)
    assert missing[10, 0] and missing[40, plate.n_markers] and not missing[40, 0]
    np.testing.assert_allclose(pts_m[~missing], expected[~missing], rtol=0, atol=1e-6)


def test_marker_trajectories_match_pose(take):
    tr = BodyTrack.empty("tool", take.frame_times)
    tr.position = take.truth["tool"][:, :3]
    tr.quat = take.truth["tool"][:, 3:]
    tr.status[:] = "solved"
    labels, pts = marker_trajectories({"tool": tr}, take.bodies)
    assert labels == [f"tool:{i}" for i in sorted(take.body("tool").marker_ids)]
    np.testing.assert_allclose(pts, _expected_markers(take, "tool", [], 0.0), rtol=0, atol=1e-12)


def test_tum_round_trip(take, result_dir, tmp_path):
    d, tracks = result_dir
    files = export_result(d, "tum", tmp_path / "tum")
    assert sorted(p.name for p in files) == ["plate.tum", "tool.tum"]
    for p in files:
        tr = tracks[p.stem]
        times, poses = read_tum(p)
        ok = tr.status != "failed"
        np.testing.assert_allclose(times, tr.time[ok], rtol=0, atol=1e-9)  # written %.9f
        np.testing.assert_array_equal(poses, np.hstack([tr.position, tr.quat])[ok])  # repr-exact
    assert len(read_tum(tmp_path / "tum" / "plate.tum")[0]) == FRAMES - 3


def test_tum_single_file_needs_one_body(take, result_dir, tmp_path):
    d, _ = result_dir
    with pytest.raises(ValueError, match="2 bodies"):
        export_result(d, "tum", tmp_path / "one.tum")
    # a one-body result goes to a file
    one = tmp_path / "one-body"
    tr = _track_from_truth("tool", take.truth["tool"], take.frame_times, [1], 0.0, std=False)
    write_result(TrackResult("baseline", {"tool": tr}), one, take)
    assert export_result(one, "tum", tmp_path / "tool_only.tum") == [tmp_path / "tool_only.tum"]
    assert read_tum(tmp_path / "tool_only.tum")[1].shape == (FRAMES - 1, 7)


def test_csv_merges_bodies(result_dir, tmp_path):
    d, tracks = result_dir
    out = tmp_path / "all.csv"
    export_result(d, "csv", out)
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * FRAMES
    assert list(rows[0])[:3] == ["body", "frame", "time"]
    assert "std_tx" in rows[0] and list(rows[0])[-1] == "flagged"
    for r in rows:
        tr = tracks[r["body"]]
        f = int(r["frame"])
        assert float(r["time"]) == tr.time[f]
        assert r["status"] == tr.status[f]
        if tr.status[f] == "failed":
            assert r["tx"] == "" and r["qw"] == ""
        else:
            assert float(r["tx"]) == tr.position[f, 0] and float(r["qw"]) == tr.quat[f, 3]
        assert (r["std_tx"] == "") == (tr.std is None)
        assert r["flagged"] == ("3:7" if f == 5 else "")
    assert [r["body"] for r in rows] == ["plate"] * FRAMES + ["tool"] * FRAMES


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        export_result(tmp_path / "nowhere", "csv", tmp_path / "x.csv")
    (tmp_path / "plain").mkdir()
    with pytest.raises(TakeFormatError, match=r"plain.*result\.json"):
        export_result(tmp_path / "plain", "c3d", tmp_path / "x.c3d")
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="file.txt"):
        export_result(f, "tum", tmp_path / "t")


def test_broken_result_file_named_in_full(result_dir, tmp_path):
    d, _ = result_dir
    broken = tmp_path / "broken"
    shutil.copytree(d, broken)
    (broken / "tool.csv").write_text("nonsense\n")
    with pytest.raises(TakeFormatError, match=str(broken / "tool.csv")):
        export_result(broken, "csv", tmp_path / "x.csv")


def test_unknown_format_and_bad_c3d_name(result_dir, tmp_path):
    d, _ = result_dir
    with pytest.raises(ValueError, match="unknown format"):
        export_result(d, "bvh", tmp_path / "x.bvh")
    with pytest.raises(ValueError, match=r"\.c3d"):
        export_result(d, "c3d", tmp_path / "x.dat")


def test_evo_reads_the_exported_tum(take, result_dir, tmp_path):
    """evo (not a project dependency) reads our TUM files; its APE equals our translation error."""
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    d, tracks = result_dir
    export_result(d, "tum", tmp_path / "est")
    truth = take.truth["plate"]
    write_tum(tmp_path / "truth.tum", take.frame_times, truth)
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "truth.tum"))
    est = file_interface.read_tum_trajectory_file(str(tmp_path / "est" / "plate.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-4)
    assert est.num_poses == FRAMES - 3
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    # the plate estimate is the truth shifted by exactly 1 mm in x
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(1e-3, abs=1e-9)
    exe = Path(sys.executable).with_name("evo_ape")
    exe = str(exe) if exe.exists() else shutil.which("evo_ape")
    if exe:
        run = subprocess.run(
            [exe, "tum", str(tmp_path / "truth.tum"), str(tmp_path / "est" / "plate.tum")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 0, run.stderr
        assert "rmse" in run.stdout
