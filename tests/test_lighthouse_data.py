"""The shared libsurvive recordings (``../shared/data/lighthouse``): short spans of each, when present.

Skipped with a reason when the folder is absent. Set ``GRAPHMOCAP_LIGHTHOUSE_DIR`` to use another copy.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from graphmocap.cli.main import main
from graphmocap.core.result import STATUSES
from graphmocap.io.survive import import_survive
from graphmocap.io.take_io import read_reference, read_take
from graphmocap.tools.lighthouse_cal import angle_residuals
from graphmocap.tools.reference import reference_agreement
from graphmocap.tools.track import run_method

ROOT = Path(__file__).resolve().parents[1]


def _data_dir() -> Path | None:
    env = os.environ.get("GRAPHMOCAP_LIGHTHOUSE_DIR")
    for cand in (env, ROOT.parent / "shared" / "data" / "lighthouse", Path("/work/shared/data/lighthouse")):
        if cand and (Path(cand) / "lh2_test_cal.rec.gz").is_file():
            return Path(cand)
    return None


DATA = _data_dir()
pytestmark = pytest.mark.skipif(
    DATA is None,
    reason="shared Lighthouse recordings not found (GRAPHMOCAP_LIGHTHOUSE_DIR, ../shared/data/lighthouse, "
    "/work/shared/data/lighthouse)",
)


def test_lh2_cut_off_file_imports_with_one_warning_and_fits_to_sub_mrad(tmp_path, capsys):
    out = tmp_path / "lh2"
    rec = DATA / "lh2_test_cal.rec.gz"
    assert main(["import", "survive", str(rec), "--out", str(out), "--span", "13,15"]) == 0
    err = capsys.readouterr().err
    assert err.count("cut off") == 1 and "lines" in err
    take = read_take(out)
    assert take.rig.ids.tolist() == [0, 1, 2, 3] and [b.name for b in take.bodies] == ["T20"]
    res = run_method(take, "batch")
    assert np.all(res.tracks["T20"].status != "failed")
    r = angle_residuals(take, res)
    assert sorted(r) == [0, 1]
    # at rest with the factory model every station fits to well under 0.5 mrad RMS (an independent solver: 0.04–0.39)
    assert all(v["rms_mrad"] < 0.5 for v in r.values()), r
    r0 = angle_residuals(take, run_method(take, "batch", {"lighthouse": {"calibration": "ideal"}}), calibrated=False)
    assert max(v["rms_mrad"] for v in r0.values()) > 2.0  # without it the planes are mrad off
    ref = read_reference(out)["T20"]
    agree = reference_agreement(res.tracks["T20"], *ref)
    assert agree["reference_frames"] > 50 and agree["reference_rms_mm"] < 20.0


def test_lh1_two_devices_head_frames_fit_the_recordings_poses():
    imp = import_survive(DATA / "lh1_test_cal.rec.gz", span=(8.0, 9.5))
    take = imp.take
    assert take.meta["generation"] == 1 and [b.name for b in take.bodies] == ["HMD", "T20"]
    assert {b.name for b in take.bodies} == set(imp.reference)
    res = run_method(take, "baseline")
    for b in take.bodies:
        agree = reference_agreement(res.tracks[b.name], *imp.reference[b.name])
        # the head frame is libsurvive's pose frame: tracks land within ~1 cm of its POSE lines
        assert agree["reference_frames"] > 30 and agree["reference_rms_mm"] < 15.0, (b.name, agree)
    r = angle_residuals(take, res)
    assert all(v["rms_mrad"] < 1.0 for v in r.values()), r


def test_haagh_three_bodies_every_frame_has_a_status():
    take = import_survive(DATA / "haagh-tracking.rec.gz", span=(6.0, 7.0)).take
    assert [b.name for b in take.bodies] == ["KN0", "KN1", "T20"]
    ids = np.concatenate([b.marker_ids for b in take.bodies])
    assert np.unique(ids).size == ids.size
    res = run_method(take, "baseline")
    for tr in res.tracks.values():
        assert tr.status.size == take.n_frames
        assert set(np.unique(tr.status)) <= set(STATUSES)


def test_tracker_file_device_and_station_errors(tmp_path, capsys):
    rec = DATA / "tracker-bad-tracking.rec.gz"
    out = tmp_path / "x"
    assert main(["import", "survive", str(rec), "--out", str(out), "--devices", "T20"]) == 2
    assert "unknown device 'T20'" in capsys.readouterr().err
    assert main(["import", "survive", str(rec), "--out", str(out), "--stations", "4"]) == 2
    assert not out.exists()
    take = import_survive(rec, stations="2,3", span=(3.0, 3.5)).take
    assert take.rig.ids.tolist() == [4, 5, 6, 7]


def test_fixed_lag_survives_the_hand_held_tracker_take(tmp_path):
    """tracker-bad-tracking, stations 0,1, 8–14 s: ISAM2 once raised IndexError ("a VectorValues with keys not
    present") from calculateEstimate mid-take; the tracker now resets its window there and marks the frame, and
    every frame is a row with a status."""
    out = tmp_path / "tbt"
    rec = DATA / "tracker-bad-tracking.rec.gz"
    assert main(["import", "survive", str(rec), "--out", str(out), "--stations", "0,1", "--span", "8,14"]) == 0
    take = read_take(out)
    res = run_method(take, "fixed-lag")
    track = res.tracks["WM0"]
    assert len(track.status) == take.n_frames
    assert np.isin(track.status, ["solved", "weak"]).mean() > 0.8


def test_one_station_frames_of_the_tracker_are_weak():
    """tracker-bad-tracking, stations 0,1, 8–10 s: the frames whose planes all come from one station have a
    position CRLB of a median 51 mm (baseline, whole take) against 1.1 mm with both: status ``weak``."""
    take = import_survive(DATA / "tracker-bad-tracking.rec.gz", stations="0,1", span=(8.0, 10.0)).take
    tr = run_method(take, "baseline").tracks["WM0"]
    obs = take.observations
    n_st = np.array([np.unique(obs.camera[obs.frame == k] // 2).size for k in range(take.n_frames)])
    one = (n_st == 1) & np.isin(tr.status, ["solved", "weak"])
    assert one.sum() >= 3
    assert np.all(tr.status[one] == "weak")
    two = (n_st == 2) & np.isin(tr.status, ["solved", "weak"])
    # (measured 0.84: two-station frames whose second station gives one or two planes are weak too)
    assert (tr.status[two] == "solved").mean() > 0.75
