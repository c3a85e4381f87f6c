"""Fixed-lag on Lighthouse takes, where EVERY plane is timed (each sweep hit has its own time): the start of
a take. A small simulated recording (sim/lighthouse.py + io.survive.write_recording)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.metrics import pose_errors
from graphmocap.io.survive import import_survive, write_recording
from graphmocap.sim.lighthouse import lighthouse_stations, simulate_lighthouse, sphere_device, sway_motion
from graphmocap.tools.track import run_method


def test_fixed_lag_first_frames_of_an_all_timed_lh1_take(tmp_path):
    """No plane of a Lighthouse frame is at the frame time. The window's start used to carry them all to the
    next frame's interpolation, with nothing on the first pose itself: the first states came out off, with a
    wrong twist, which then composed the next frames wrongly (lh1_test_cal's HMD: 30–60 mm, 21 and 17 of 46
    planes rejected, angle residual 2.8–5.8 mrad against 0.19 later; this take: 17.8 mm, 8 planes rejected, a
    reset). Now the first frame enters as its composed Gaussian, as every later frame (measured 2.5 mm at frame
    0, from the start's twist of two uncompensated per-frame fixes, then 1.7, 1.3, 1.0, 0.5)."""
    rng = np.random.default_rng(11)
    devs = [sphere_device("T20", 24, 0.06, rng, sway_motion([0.1, 0.2, 0.9], [0.15, 0.1, 0.05], 0.5, 0.2))]
    rec = simulate_lighthouse(1, lighthouse_stations(1), devs, 0.5, rng, noise_rad=2e-4)
    path, _ = write_recording(rec, tmp_path / "sway1.rec.gz")
    take = import_survive(path).take
    obs = take.observations
    assert np.all(obs.time > take.frame_times[obs.frame])  # every plane timed
    truth = rec.truth_at("T20", take.frame_times)
    tr = run_method(take, "fixed-lag").tracks["T20"]
    e, _ = pose_errors(np.c_[tr.position, tr.quat], truth)
    assert np.all(tr.status[:5] == "solved")
    assert not tr.extra["reset"][:5].any()
    assert int(tr.planes_rejected[:5].sum()) == 0
    assert np.max(e[:5]) < 5e-3, e[:5]
