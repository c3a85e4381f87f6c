"""``graphmocap replay`` + ``graphmocap live`` on a Lighthouse stream in a real LSL loopback.

A small simulated LH2 recording (sim/lighthouse.py → io.survive.write_recording → ``import survive``) is
replayed as raw angles with every hit's own time; live turns them into planes and tracks. Live cannot run the
whole-take calibration loop (pass i needs pass i − 1's whole track): it applies the factory terms that keep a
sweep's surface a plane — phase and tilt, exactly — and leaves curve, gibbous and ogee out. The offline
fixed-lag of the same configuration is ``lighthouse: {calibration: base}``: live must equal it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _live import Listener, Procs, unique

from graphmocap.cli.main import main
from graphmocap.core.metrics import pose_errors
from graphmocap.io.results import read_result
from graphmocap.io.survive import import_survive, write_imported, write_recording
from graphmocap.sim.lighthouse import lighthouse_stations, simulate_lighthouse, sphere_device, sway_motion

pylsl = pytest.importorskip("pylsl", reason="pylsl (liblsl) is not usable on this machine")

SETTINGS = """\
smoother:
  q_rotation: 0.5
  q_translation: 0.05
  plane_sigma_scale: 1.0
lighthouse:
  calibration: base
status:
  weak_std_m: null
"""

#: Live decodes the angles into planes in its own code (``core.readings.RigPlanes``, camera by camera) and the
#: offline path in ``tools.lighthouse_cal.lighthouse_planes``: the same formulas, not the same operations, so
#: the planes agree to rounding, not bit for bit (measured: 1.3e-15 m lagged, 2.7e-15 m zero-latency, 1.6e-14
#: in the std on this take). (Live does not mark ``weak`` frames — core/weak.py runs on whole offline results —
#: so the offline run here has ``status.weak_std_m: null``.)
TOL = 1e-9


def test_live_on_a_lighthouse_stream_equals_offline_fixed_lag_with_base_planes(tmp_path):
    rng = np.random.default_rng(21)
    devs = [sphere_device("T20", 24, 0.06, rng, sway_motion([0.1, 0.2, 0.9], [0.15, 0.1, 0.05], 0.5, 0.2))]
    rec = simulate_lighthouse(2, lighthouse_stations(2), devs, 1.0, rng, noise_rad=2e-4)
    path, _ = write_recording(rec, tmp_path / "sway.rec.gz")
    folder = write_imported(import_survive(path), tmp_path / "take")
    cfg = tmp_path / "solver.yaml"
    cfg.write_text(SETTINGS)
    offline_dir, live_dir = tmp_path / "offline", tmp_path / "live"
    assert main(["track", str(folder), "--method", "fixed-lag", "--config", str(cfg), "--out", str(offline_dir)]) == 0

    procs = Procs(tmp_path)
    src, pub = unique("lh-src"), unique("lh-poses")
    try:
        live = procs.start(
            *("live", "--source", src, "--bodies", str(folder / "bodies.yaml"), "--config", str(cfg)),
            *("--out", str(live_dir), "--publish", pub, "--wait-subscribers", "120", "--timeout", "120"),
            log="live",
        )
        poses, smoothed = Listener(pub), Listener(f"{pub}-smoothed")  # (live waits for both to have a consumer)
        replay = procs.start("replay", str(folder), "--name", src, "--speed", "5", "--wait", "120", log="replay")
        rc_live = procs.wait(live, 240)
        rc_replay = procs.wait(replay, 60)
        P, _ = poses.result()
        S, _ = smoothed.result()
    finally:
        poses.stop()
        smoothed.stop()
        procs.cleanup()
    assert rc_live == 0, procs.stderr("live")
    assert rc_replay == 0, procs.stderr("replay")
    a, b = read_result(offline_dir)[0].tracks["T20"], read_result(live_dir)[0].tracks["T20"]
    n = a.n_frames
    info = json.loads((live_dir / "result.json").read_text())["info"]
    assert (info["frames_received"], info["frames_out"], info["frames_missing"]) == (n, n, 0)
    assert P.shape[0] == n and S.shape[0] == n
    # exact where exact by definition: the streams carry the folder's own float64 numbers (one process, copied
    # through LSL's double64 channels); statuses and plane counts are labels and integers. The poses of the two
    # processes (live vs offline) are compared to TOL below.
    np.testing.assert_array_equal(P[:, 1:4], b.extra["realtime_position"])
    np.testing.assert_array_equal(S[:, 1:4], b.position)
    np.testing.assert_array_equal(b.status, a.status)
    assert np.all(a.status == "solved")
    np.testing.assert_array_equal(b.planes_used, a.planes_used)
    for got, want in ((b.position, a.position), (b.extra["realtime_position"], a.extra["realtime_position"])):
        assert np.max(np.abs(got - want)) <= TOL
    for got, want in ((b.quat, a.quat), (b.extra["realtime_quat"], a.extra["realtime_quat"])):
        assert np.max(np.abs(got - want)) <= TOL
    assert np.max(np.abs(b.std - a.std)) <= TOL
    # what the base planes leave out: the curve/gibbous/ogee bias (measured 7.2 mm median here; the offline
    # calibration loop on the same take and settings: 0.34 mm)
    truth = rec.truth_at("T20", a.time)
    e_live, _ = pose_errors(np.c_[b.position, b.quat], truth)
    assert 3e-3 < np.median(e_live) < 1.5e-2
