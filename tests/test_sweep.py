"""Camera-count sweep (the document's Fig. 4): schema, accuracy improving with cameras, CRLB falling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmocap.sim import document_rig, plate_6, rig_subset, tool_4
from graphmocap.tools.sweep import CRLB_KEYS, SWEEP_KEYS, scenario_take, sweep_cameras

METHODS = ("baseline", "fixed-lag", "batch")


def _scenario(**kw) -> dict:
    """A clean synthetic scenario dict as load_scenario returns it, with the rig and bodies as objects."""
    sc = {
        "name": "sweep-test",
        "description": None,
        "rig": document_rig(),
        "bodies": [plate_6()],
        "rate_hz": 300,
        "frames": None,
        "duration_s": 10,
        "start_time": 0.0,
        "seed": 2,
        "noise_px": None,
        "sigma_px": None,
        "wrong_id_rate": 0.0,
        "wrong_id_scope": "any",
        "dropouts": None,
        "strobe": False,
        "occlusion": None,
        "motion": {
            "type": "synthetic",
            "params": {"amplitude_m": [0.4, 0.4, 0.25], "freq_hz": [0.08, 0.35], "spin_turns_per_s": [0.25, 0.1]},
        },
        "path": "in-memory",
    }
    sc.update(kw)
    return sc


@pytest.fixture(scope="module")
def sweep():
    return sweep_cameras(_scenario(), [4, 8], METHODS, frames=120)


def test_schema(sweep):
    assert sweep["scenario"] == "sweep-test"
    assert sweep["camera_counts"] == [4, 8]
    assert sweep["frames"] == 120 and sweep["seed"] == 2 and sweep["body"] == "plate"
    assert set(sweep["methods"]) == {*METHODS, "fixed-lag-realtime"}
    for stats in sweep["methods"].values():
        assert set(stats) == set(SWEEP_KEYS)
        assert all(len(v) == 2 for v in stats.values())
        assert stats["failed_frames"] == [0, 0]
        assert all(isinstance(x, float) and x > 0 for x in stats["rmse_translation_mm"])
    assert set(sweep["crlb"]) == set(CRLB_KEYS) and all(len(v) == 2 for v in sweep["crlb"].values())
    assert sweep["bodies"]["plate"]["methods"] == sweep["methods"]
    json.dumps(sweep, allow_nan=False)  # JSON-safe


def test_more_cameras_more_accuracy(sweep):
    # nested subsets, same trajectory and seed: 8 cameras give every marker twice the planes of 4
    for m, stats in sweep["methods"].items():
        t4, t8 = stats["rmse_translation_mm"]
        assert t8 < t4, m
    c4, c8 = sweep["crlb"]["rmse_translation_mm"]
    assert c8 < c4
    r4, r8 = sweep["crlb"]["rmse_rotation_deg"]
    assert r8 < r4
    # the bound is per frame: a per-frame method cannot beat it (beyond sampling noise), while the
    # smoother, which adds the motion prior, must not do worse than it
    for n in range(2):
        c = sweep["crlb"]["rmse_translation_mm"][n]
        assert sweep["methods"]["baseline"]["rmse_translation_mm"][n] > c / 1.15
        assert sweep["methods"]["batch"]["rmse_translation_mm"][n] < 1.15 * c


def test_same_truth_for_every_subset():
    sc = _scenario()
    rig = sc["rig"]
    from graphmocap.sim.rigs import rig_volume_center

    c = rig_volume_center(rig)
    a = scenario_take(sc, rig_subset(rig, 4), sc["bodies"], frames=50, motion_center=c)
    b = scenario_take(sc, rig_subset(rig, 12), sc["bodies"], frames=50, motion_center=c)
    assert a.n_frames == b.n_frames == 50
    np.testing.assert_array_equal(a.truth["plate"], b.truth["plate"])
    assert set(np.unique(a.observations.camera)) <= set(rig_subset(rig, 4).ids.tolist())
    assert a.meta["rig_cameras"] == 4 and b.meta["rig_cameras"] == 12
    assert len(b.observations) > len(a.observations)


def test_two_bodies_reported_per_body():
    out = sweep_cameras(_scenario(bodies=[plate_6(), tool_4()]), [8], ("baseline",), frames=30)
    assert set(out["bodies"]) == {"plate", "tool"}
    assert out["body"] == "plate"
    assert out["methods"] == out["bodies"]["plate"]["methods"]


def test_bad_inputs():
    with pytest.raises(TypeError, match="scenario_rig"):
        sweep_cameras(_scenario(rig="rigs/document_40.yaml"), [4], ("baseline",), frames=10)
    with pytest.raises(TypeError, match="scenario_bodies"):
        sweep_cameras(_scenario(bodies="bodies/plate_6.yaml"), [4], ("baseline",), frames=10)
    with pytest.raises(ValueError, match="outside"):
        sweep_cameras(_scenario(), [4, 41], ("baseline",), frames=10)
    with pytest.raises(ValueError, match="synthetic"):
        sweep_cameras(_scenario(motion={"type": "c3d", "params": {}}), [4], ("baseline",), frames=10)
    # rig and bodies may also come as arguments
    sc = _scenario(rig="rigs/document_40.yaml", bodies="bodies/plate_6.yaml")
    out = sweep_cameras(sc, [4], ("baseline",), frames=10, rig=document_rig(), bodies=[plate_6()])
    assert out["camera_counts"] == [4]
