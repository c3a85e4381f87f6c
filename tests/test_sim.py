"""Simulator: determinism, noise model, wrong IDs, dropouts, strobing, rigs and shipped scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graphmocap.core.geometry import quat_to_rotmat, so3_log
from graphmocap.core.model import RigidBody, Take
from graphmocap.io.configs import config_path, configs_root
from graphmocap.io.scenario import ScenarioError, load_scenario, simulate_scenario, simulate_scenario_file
from graphmocap.io.schema import read_rig
from graphmocap.sim import (
    SampledMotion,
    SyntheticMotion,
    camera_blocks,
    document_rig,
    optotrak_bar,
    plate_6,
    rig_subset,
    rig_volume_center,
    ring_rig,
    simulate,
    tool_4,
)

RIG = document_rig()
REAL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-motion"
SCENARIOS = sorted((configs_root() / "scenarios").glob("*.yaml"))


def _sim(spec: dict, seed: int, bodies=None, rig=RIG, **kw) -> Take:
    spec = {"name": "test", "rate_hz": 300.0, "frames": 600, **spec}
    return simulate(spec, np.random.default_rng(seed), rig=rig, bodies=bodies or [plate_6()], **kw)


def _true_ids(take: Take) -> np.ndarray:
    ids = take.observations.marker.copy()
    ids[take.meta["wrong_id_rows"]] = take.meta["wrong_id_true_marker"]
    return ids


def _points_from_truth(take: Take, ids: np.ndarray) -> np.ndarray:
    """(N, 3) positions of markers ``ids`` at each row's frame, from the take's truth."""
    out = np.full((len(ids), 3), np.nan)
    frame = take.observations.frame
    for b in take.bodies:
        j = b.index_of(ids)
        rows = np.flatnonzero(j >= 0)
        tr = take.truth[b.name][frame[rows]]
        out[rows] = np.einsum("nab,nb->na", quat_to_rotmat(tr[:, 3:]), b.points[j[rows]]) + tr[:, :3]
    return out


def _plane_dist(take: Take, p: np.ndarray) -> np.ndarray:
    o = take.observations
    return np.abs(np.sum(o.normal * p, axis=1) - o.offset)


FULL = {
    "wrong_id_rate": 0.05,
    "dropouts": {"bursts": 3, "length_s": [0.05, 0.1]},
    "occlusion": {"facing": {"normals": "z", "max_angle_deg": 80}, "spans": {"per_marker_per_s": 1.0}},
}


def test_same_seed_same_take_bit_for_bit() -> None:
    a, b = _sim(FULL, 3), _sim(FULL, 3)
    for name in ("frame", "time", "camera", "marker", "normal", "offset", "sigma"):
        assert np.array_equal(getattr(a.observations, name), getattr(b.observations, name)), name
    assert np.array_equal(a.truth["plate"], b.truth["plate"])
    assert a.meta == b.meta


def test_different_seeds_differ() -> None:
    a, b = _sim(FULL, 3), _sim(FULL, 4)
    assert not np.allclose(a.truth["plate"], b.truth["plate"])
    assert a.meta["dropout_frames"] != b.meta["dropout_frames"]


def test_noise_free_true_markers_on_their_planes() -> None:
    take = _sim({"noise_px": 0.0, "sigma_px": 0.1}, 5)
    o = take.observations
    p = _points_from_truth(take, o.marker)
    assert len(o) == 600 * 6 * 40
    assert np.max(_plane_dist(take, p)) < 1e-12
    # reported sigma: σ_u q_z / f at the true point, with the requested sigma_px
    for cam in take.rig.cameras[::7]:
        rows = o.camera == cam.id
        np.testing.assert_allclose(o.sigma[rows], cam.plane_sigma(p[rows], 0.1), rtol=1e-12)


def test_reading_noise_level() -> None:
    """Plane residuals of the true points follow σ_u q_z / (f √(1 + a²)), the exact first-order law."""
    take = _sim({"frames": 300}, 6)
    o = take.observations
    p = _points_from_truth(take, o.marker)
    signed = np.sum(o.normal * p, axis=1) - o.offset
    z = np.empty(len(o))
    for cam in take.rig.cameras:
        rows = np.flatnonzero(o.camera == cam.id)
        u, _ = cam.reading_of(p[rows])
        a = (u - cam.principal_point_px) / cam.focal_length_px
        z[rows] = signed[rows] / (cam.plane_sigma(p[rows]) / np.sqrt(1.0 + a**2))
    assert len(z) > 50_000
    assert abs(np.std(z) - 1.0) < 0.01
    assert abs(np.mean(z)) < 0.02


def test_wrong_id_rate_and_flags() -> None:
    take = _sim({"noise_px": 0.0, "sigma_px": 0.1, "wrong_id_rate": 0.1}, 7)
    o = take.observations
    rows = np.array(take.meta["wrong_id_rows"])
    n = len(o)
    frac = len(rows) / n
    assert abs(frac - 0.1) < 4 * np.sqrt(0.1 * 0.9 / n)
    true_ids = _true_ids(take)
    assert np.all(o.marker[rows] != true_ids[rows])
    assert set(np.unique(o.marker)) <= set(take.bodies[0].marker_ids.tolist())
    # geometry confirms the flags: the true marker is on every plane, the reported one only on clean rows
    assert np.max(_plane_dist(take, _points_from_truth(take, true_ids))) < 1e-12
    clean = np.setdiff1d(np.arange(n), rows)
    assert np.max(_plane_dist(take, _points_from_truth(take, o.marker))[clean]) < 1e-12
    assert np.median(_plane_dist(take, _points_from_truth(take, o.marker))[rows]) > 1e-3


@pytest.mark.parametrize("scope", ["same_body", "other_body"])
def test_wrong_id_scope_two_bodies(scope: str) -> None:
    second = RigidBody("plate2", plate_6().marker_ids, plate_6().points * 1.2)
    take = _sim({"frames": 300, "wrong_id_rate": 0.2, "wrong_id_scope": scope}, 8, bodies=[plate_6(), second])
    assert [b.marker_ids.tolist() for b in take.bodies] == [[1, 2, 3, 4, 5, 6], [101, 102, 103, 104, 105, 106]]
    rows = np.array(take.meta["wrong_id_rows"])
    body_true = np.array(take.meta["wrong_id_true_marker"]) // 100
    body_rep = take.observations.marker[rows] // 100
    assert len(rows) > 1000
    assert np.all(body_true == body_rep) if scope == "same_body" else np.all(body_true != body_rep)


def test_dropout_frames_are_under_determined() -> None:
    take = _sim({"frames": 1500, "dropouts": {"bursts": 6, "length_s": [0.05, 0.2]}}, 9)
    counts = np.bincount(take.observations.frame, minlength=take.n_frames)
    drop = np.array(take.meta["dropout_frames"])
    assert len(drop) > 50
    assert np.all(counts[drop] < 6)
    assert np.any(counts[drop] == 0)
    others = np.setdiff1d(np.arange(take.n_frames), drop)
    assert np.all(counts[others] == 240)
    np.testing.assert_array_equal(counts, take.meta["planes_per_frame"]["plate"])
    bursts = take.meta["dropout_bursts"]
    assert all(b0[1] <= b1[0] for b0, b1 in zip(bursts[:-1], bursts[1:], strict=True))  # no overlap


def test_strobe_times_and_poses() -> None:
    rig = optotrak_bar()
    motion = SyntheticMotion.random(np.random.default_rng(0), center=rig_volume_center(rig), spin_turns_per_s=[0.5])
    rate = 100.0
    take = _sim({"rate_hz": rate, "frames": 200, "strobe": True, "noise_px": 0.0}, 10, [tool_4()], rig, motion=motion)
    o = take.observations
    m = take.bodies[0].n_markers
    j = take.bodies[0].index_of(o.marker)
    np.testing.assert_allclose(o.time, o.frame / rate + j / (m * rate), rtol=0, atol=1e-12)  # t + jΔt/M
    assert np.all(np.diff(o.time) >= 0)
    assert dict(take.meta["strobe_offsets_s"]) == {i + 1: i / (m * rate) for i in range(m)}
    # the plane holds the marker at the row's own time, not at the frame time
    t, R = motion.poses(o.time)
    p = np.einsum("nab,nb->na", R, take.bodies[0].points[j]) + t
    assert np.max(_plane_dist(take, p)) < 1e-12
    assert np.max(_plane_dist(take, _points_from_truth(take, o.marker))[j > 0]) > 1e-4
    assert len(o) == 200 * 4 * 3  # every marker seen by the three cameras


def test_recorded_gaps_and_label_swaps() -> None:
    rng = np.random.default_rng(11)
    visible = rng.random((300, 6)) > 0.3
    visible[100, [1, 4]] = True  # markers 2 and 5 recorded in the swap frame
    spec = {"frames": 300, "label_swaps": [{"frame": 100, "a": 2, "b": 5}]}
    take = _sim(spec, 12, marker_visible=[visible])
    o = take.observations
    true_ids = _true_ids(take)
    seen = np.zeros((300, 6), bool)
    seen[o.frame, true_ids - 1] = True
    np.testing.assert_array_equal(seen, visible)  # every camera sees the plate: seen == recorded
    swap = np.array(take.meta["label_swap_rows"])
    assert np.all(o.frame[swap] == 100)
    assert sorted(set(zip(true_ids[swap].tolist(), o.marker[swap].tolist(), strict=True))) == [(2, 5), (5, 2)]
    assert set(swap.tolist()) <= set(take.meta["wrong_id_rows"])


def test_meta_is_json_serialisable() -> None:
    take = _sim(FULL, 13)
    json.dumps(take.meta)
    assert take.meta["scenario"] == "test"


def test_document_rig_blocks() -> None:
    assert len(RIG) == 40
    blocks = camera_blocks(RIG)
    assert [len(b) for b in blocks] == [4] * 10
    center = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(rig_volume_center(RIG), center, atol=1e-9)
    for blk in blocks:
        cams = [RIG.cameras[i] for i in blk]
        pos = np.array([c.position for c in cams])
        assert np.max(np.linalg.norm(pos - pos.mean(axis=0), axis=1)) < 0.2
        rolls = []
        for c in cams:  # measuring direction relative to the horizontal one, about the camera's own axis
            z = c.rotation[:, 2]
            h = np.cross(z, [0.0, 0.0, 1.0])
            h /= np.linalg.norm(h)
            rolls.append(np.degrees(np.arctan2(c.rotation[:, 0] @ np.cross(z, h), c.rotation[:, 0] @ h)))
        np.testing.assert_allclose(rolls, [0, 45, 90, 135], atol=1e-9)
        for c in cams:  # every optical axis passes through the volume centre
            v = center - c.position
            assert np.linalg.norm(v - (v @ c.rotation[:, 2]) * c.rotation[:, 2]) < 1e-9


def test_rig_subset_spread_and_nested() -> None:
    blocks = camera_blocks(RIG)
    block_of = {RIG.cameras[i].id: b for b, blk in enumerate(blocks) for i in blk}
    prev: list[int] = []
    for n in (4, 8, 12, 20, 40):
        ids = rig_subset(RIG, n).ids.tolist()
        assert len(ids) == n == len(set(ids))
        assert ids[: len(prev)] == prev
        prev = ids
    assert len({block_of[i] for i in rig_subset(RIG, 4).ids}) == 4
    assert len({block_of[i] for i in rig_subset(RIG, 8).ids}) == 8
    with pytest.raises(ValueError):
        rig_subset(RIG, 41)


def test_optotrak_bar_measuring_directions() -> None:
    bar = optotrak_bar()
    assert len(bar) == 3
    ends, mid = [bar.camera(0), bar.camera(2)], bar.camera(1)
    for c in ends:
        assert abs(c.rotation[2, 0]) < 1e-12  # sensor direction horizontal: measures horizontally
    assert abs(mid.rotation[0, 0]) < 1e-12 and abs(mid.rotation[2, 0]) > 0.9  # measures vertically
    np.testing.assert_allclose(rig_volume_center(bar), [0.0, 2.5, 1.0], atol=1e-9)


@pytest.mark.parametrize("name", ["document_40", "ring_12", "ring_24", "optotrak_bar"])
def test_shipped_rig_files_match_builders(name: str) -> None:
    built = {
        "document_40": document_rig(),
        "ring_12": ring_rig(),
        "ring_24": document_rig(6),
        "optotrak_bar": optotrak_bar(),
    }[name]
    rig = read_rig(config_path(f"rigs/{name}.yaml"))[0]
    assert rig.ids.tolist() == built.ids.tolist()
    for a, b in zip(rig.cameras, built.cameras, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-10)
        assert (a.focal_length_px, a.pixels, a.noise_px) == pytest.approx((b.focal_length_px, b.pixels, b.noise_px))


def test_config_generator_reproduces_the_shipped_files(tmp_path: Path) -> None:
    from graphmocap.tools.make_configs import main

    assert main([str(tmp_path)]) == 0
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.yaml"))
    assert written == [
        "bodies/plate_6.yaml",
        "bodies/tool_4.yaml",
        "rigs/document_40.yaml",
        "rigs/optotrak_bar.yaml",
        "rigs/ring_12.yaml",
        "rigs/ring_24.yaml",
    ]
    for rel in written:
        assert (tmp_path / rel).read_text() == (configs_root() / rel).read_text(), rel


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_shipped_scenario_loads_and_simulates(path: Path) -> None:
    sc = load_scenario(path)
    if sc["motion"]["type"] == "c3d" and not REAL_DIR.exists():
        pytest.skip(f"real-motion data absent ({REAL_DIR})")
    take = simulate_scenario_file(path)
    assert take.n_frames > 0 and len(take.observations) > 0
    assert take.meta["scenario"] == sc["name"] == path.stem
    for b in take.bodies:
        assert np.all(np.isfinite(take.truth[b.name]))
        assert np.any(np.isin(take.observations.marker, b.marker_ids))
    json.dumps(take.meta)


def test_clean_scenario_every_frame_determined() -> None:
    take = simulate_scenario_file("scenarios/clean.yaml")
    assert take.n_frames == 3000
    counts = np.bincount(take.observations.frame, minlength=take.n_frames)
    assert counts.min() >= 6 and counts.min() == 240
    assert min(take.meta["markers_per_frame"]["plate"]) == 6
    assert take.meta["wrong_id_rows"] == [] and take.meta["dropout_frames"] == []


def test_default_scenario_has_short_under_determined_bursts() -> None:
    take = simulate_scenario_file("scenarios/default.yaml")
    counts = np.array(take.meta["planes_per_frame"]["plate"])
    drop = take.meta["dropout_frames"]
    assert take.n_frames == 3000 and take.meta["wrong_id_rows"] == []
    assert 0 < len(drop) < 0.1 * take.n_frames
    assert np.all(counts[drop] < 6) and np.any(counts[drop] == 0)


def _gaps_and_reacquisition(take, body: str) -> tuple[np.ndarray, np.ndarray]:
    """Lengths of the runs of frames its own planes cannot fix, and the markers seen on the frame after each."""
    planes = np.array(take.meta["planes_per_frame"][body])
    markers = np.array(take.meta["markers_per_frame"][body])
    under = np.concatenate([[False], (planes < 6) | (markers < 3), [False]])
    edges = np.flatnonzero(np.diff(under.astype(np.int8)))
    starts, stops = edges[::2], edges[1::2]
    inside = stops < take.n_frames
    return stops - starts, markers[stops[inside]]


def test_spin_fast_scenario_is_the_hard_case() -> None:
    take = simulate_scenario_file("scenarios/spin_fast.yaml")
    R = quat_to_rotmat(take.truth["tool"][:, 3:])
    rate_deg = np.degrees(np.linalg.norm(so3_log(np.einsum("fba,fbc->fac", R[:-1], R[1:])), axis=1)) * take.rate_hz
    assert np.median(rate_deg) >= 1000  # full turns at >= 1000 deg/s
    lengths, markers_after = _gaps_and_reacquisition(take, "tool")
    assert len(lengths) >= 10 and np.sum((lengths >= 5) & (lengths <= 40)) >= 10  # gaps of 5-40 frames
    assert np.sum(markers_after == 3) >= 5  # re-acquired with three markers
    # the LED cones: a marker is seen by part of the rig only
    per_marker_cams = np.bincount(take.observations.frame * 10 + take.observations.marker % 10)
    assert np.median(per_marker_cams[per_marker_cams > 0]) < len(take.rig.cameras)


def test_seed_override() -> None:
    a = simulate_scenario_file("scenarios/optotrak_strobed.yaml", seed=5)
    b = simulate_scenario_file("scenarios/optotrak_strobed.yaml", seed=5)
    c = simulate_scenario_file("scenarios/optotrak_strobed.yaml")
    assert a.meta["seed"] == 5 and c.meta["seed"] == 4
    assert np.array_equal(a.observations.offset, b.observations.offset)
    assert not np.array_equal(a.truth["tool"], c.truth["tool"])


def test_scenario_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "rig: rigs/document_40.yaml\nbodies: bodies/plate_6.yaml\nrate_hz: 300\nframes: 10\n"
        "motion: {type: synthetic}\nwrong_id_rat: 0.1\n"
    )
    with pytest.raises(ScenarioError, match="bad.yaml.*wrong_id_rat"):
        load_scenario(bad)
    bad.write_text("rig: rigs/document_40.yaml\nbodies: bodies/plate_6.yaml\nrate_hz: 300\nmotion: {type: synthetic}\n")
    with pytest.raises(ScenarioError, match="bad.yaml.*frames"):
        load_scenario(bad)
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.yaml")


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("motion: {type: synthetic}\nwrong_id_rat: 0.1\n", 5, "unknown key"),
        ("motion: {type: synthetic}\nframes: 10\nseed: -1\n", 6, "seed"),
        ("motion: {type: synthetic}\nframes: 10\ndropouts:\n  bursts: 1\n  length: 0.1\n", 8, "dropouts: unknown key"),
        ("motion:\n  type: synthetic\n  param: {}\nframes: 10\n", 6, "motion: unknown key"),
        ("motion: {type: synthetic}\nframes: 10\nframes: 20\n", 6, "duplicate key"),
        ("motion: {type: synthetic, params: [1, 2}\nframes: 10\n", 4, "invalid YAML"),
    ],
)
def test_scenario_errors_name_file_and_line(tmp_path: Path, text: str, line: int, message: str) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: rigs/document_40.yaml\nbodies: bodies/plate_6.yaml\nrate_hz: 300\n" + text)  # lines 1-3
    with pytest.raises(ValueError, match=rf"bad\.yaml:{line}: .*{message}"):
        load_scenario(bad)


def test_scenario_dict_round_trip() -> None:
    sc = load_scenario("scenarios/default.yaml")
    sc["frames"], sc["duration_s"] = 90, None
    take = simulate_scenario(sc, seed=1)
    assert take.n_frames == 90


def test_sampled_motion_is_smooth_between_samples() -> None:
    """The cubic interpolant of 70 Hz samples of a smooth motion stays within a few hundredths of a
    millimetre of it (linear + slerp: over a millimetre) and keeps the velocity continuous at the samples."""
    motion = SyntheticMotion(
        np.zeros(3), np.array([[0.4, 0.3, 0.2]]), np.array([[1.5, 2.0, 1.1]]), np.zeros((1, 3)), np.eye(3),
        np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), np.array([6.0, 2.0]), np.array([0.0, 1.0, 0.0]), 0.5, 2.0, 0.0,
    )  # fmt: skip
    ts = np.arange(0.0, 2.0, 1 / 70.0)
    t_s, R_s = motion.poses(ts)
    tq = np.sort(np.random.default_rng(4).uniform(0.05, 1.95, 500))
    t_q, R_q = motion.poses(tq)
    err = {}
    for interp in ("linear", "cubic"):
        sm = SampledMotion(ts, t_s, R_s, interpolation=interp)
        t_i, R_i = sm.poses(tq)
        err[interp] = (
            np.max(np.linalg.norm(t_i - t_q, axis=1)),
            np.max(np.linalg.norm(so3_log(np.einsum("nba,nbc->nac", R_q, R_i)), axis=1)),
        )
        t_at, R_at = sm.poses(ts)
        np.testing.assert_allclose(t_at, t_s, atol=1e-12)  # through the samples
        np.testing.assert_allclose(R_at, R_s, atol=1e-12)
    assert err["cubic"][0] < 5e-5 < 1e-3 < err["linear"][0]  # m
    assert err["cubic"][1] < 1e-4 < 1e-3 < err["linear"][1]  # rad
    # one-sided rates at a sample agree (C¹): linear translation and body angular rate
    sm, h = SampledMotion(ts, t_s, R_s), 1e-6
    for k in (10, 70, 120):
        t_a, R_a = sm.poses(np.array([ts[k] - h, ts[k], ts[k] + h]))
        np.testing.assert_allclose((t_a[1] - t_a[0]) / h, (t_a[2] - t_a[1]) / h, atol=1e-4)
        np.testing.assert_allclose(so3_log(R_a[0].T @ R_a[1]) / h, so3_log(R_a[1].T @ R_a[2]) / h, atol=1e-4)
    # after the last sample (a strobed last frame's late markers) it goes on at the end rates
    t_after, R_after = sm.poses(np.array([ts[-1] + 0.004]))
    t_last, R_last = sm.poses(ts[-2:])
    v_end = (t_last[1] - t_last[0]) * 70.0
    np.testing.assert_allclose(t_after[0], t_last[1] + 0.004 * v_end, atol=1e-12)
    assert np.linalg.norm(so3_log(R_last[1].T @ R_after[0])) > 0
    with pytest.raises(ValueError, match="interpolation"):
        SampledMotion(ts, t_s, R_s, interpolation="spline")
