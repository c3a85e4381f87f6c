"""The batch's compressed timed path on fast Lighthouse motion (issue 21 / 20: ``index-yank-up-down``).

A simulated LH2 take (ideal planes: no factory terms, so the batch runs without the calibration loop) of a
device swaying 0.4 m at 1.5 Hz (3.8 m/s, 5.7 rad/s at the peak; the yank reaches 4.2 m/s, 10 rad/s), every
hit with its own time. The batch's compressed path forms its timed Gaussians at the start's twists, then
re-forms them at the solution. On ``index-yank`` the start's twists were off by up to 2 m/s and 8.9 rad/s
and one re-form left the solve on Gaussians formed far from where it ended (the re-formed graph's first
step predicting a decrease of 143 in ½χ²): predicted frames and a different answer from the exact path. The
re-forms now repeat until the solution stops moving (``TIMED_REFORM_MOVED``), so the answer must not
depend on the start's twists: here they are reversed (``ϖ → −ϖ``, 7.5 m/s off at the peak) and the
compressed batch must still equal the exact path.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import graphmocap.engine.timed as timed
from graphmocap.core.lighthouse import FactoryCal
from graphmocap.engine.batch.solve import track_batch
from graphmocap.engine.config import SmootherConfig
from graphmocap.io.survive import import_survive, write_recording
from graphmocap.sim.lighthouse import lighthouse_stations, simulate_lighthouse, sphere_device, sway_motion


@pytest.fixture(scope="module")
def fast_take(tmp_path_factory):
    """(take, truth (F, 7)) of a 1 s, 50-frame LH2 take of fast motion, 0.2 mrad angle noise."""
    rng = np.random.default_rng(3)
    motion = sway_motion([0.1, 0.2, 0.9], [0.04, 0.4, 0.02], 1.5, 0.6)  # v = 2π·1.5·0.4 = 3.8 m/s at the peak
    stations = [replace(s, fcal=(FactoryCal(), FactoryCal())) for s in lighthouse_stations(2)]
    rec = simulate_lighthouse(2, stations, [sphere_device("T20", 24, 0.06, rng, motion)], 1.0, rng, noise_rad=2e-4)
    path, _ = write_recording(rec, tmp_path_factory.mktemp("fast") / "fast.rec.gz")
    take = import_survive(path).take
    return take, rec.truth_at("T20", take.frame_times)


def _track(take, timed_planes):
    return track_batch(take, SmootherConfig(timed_planes=timed_planes)).tracks["T20"]


def test_compressed_batch_equals_exact_from_a_far_off_start(fast_take, monkeypatch):
    take, truth = fast_take
    exact = _track(take, "exact")
    natural = _track(take, "compressed")
    start_twists = timed.start_twists

    def reversed_twists(init, times):
        w, have = start_twists(init, times)
        return -w, have  # a start whose twists are off by twice the motion's own

    monkeypatch.setattr(timed, "start_twists", reversed_twists)
    far = _track(take, "compressed")
    assert np.abs(far.position - natural.position).max() > 0  # (the start did change: the patch took effect)
    # the same statuses as the exact path (with one re-form only, as before the fix: one frame `predicted`)
    np.testing.assert_array_equal(far.status, exact.status)
    np.testing.assert_array_equal(natural.status, exact.status)
    # the same answer as the exact path, to the two models' difference at this speed (the composition
    # T_k·Exp(ξ(δ)) against GTSAM's WNOA interpolation; measured 1.27 mm max, 0.27 mm median, both
    # starts; with one re-form from the reversed start 10.48 mm max, 0.36 mm median)
    d_far = np.linalg.norm(far.position - exact.position, axis=1)
    d_nat = np.linalg.norm(natural.position - exact.position, axis=1)
    assert d_far.max() < 2e-3 and np.median(d_far) < 0.5e-3, (d_far.max(), np.median(d_far))
    assert d_nat.max() < 2e-3
    # and the same as from the natural start (measured 0.002 mm; with one re-form 8.7 mm)
    assert np.abs(far.position - natural.position).max() < 0.05e-3
    # both paths as far from the truth as each other (the motion prior's own error at 3.8 m/s dominates:
    # measured RMS 3.24 mm exact, 3.22 mm compressed from either start; with one re-form 3.86 mm)
    e_far = np.sqrt(np.mean(np.sum((far.position - truth[:, :3]) ** 2, axis=1)))
    e_exact = np.sqrt(np.mean(np.sum((exact.position - truth[:, :3]) ** 2, axis=1)))
    assert e_far < 1.1 * e_exact, (e_far, e_exact)
