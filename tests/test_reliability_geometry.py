"""Degenerate geometry for every tracking method: nothing raises, nothing is lost, and the tracker recovers.

Cases (each a short simulated take at 300 Hz on 12 linear cameras, the degenerate stretch in the middle):

* ``parallel``: every plane of the stretch has the same normal (each still passes through its marker);
* ``collinear``: only the planes of three collinear markers are seen during the stretch;
* ``collinear_body``: a body whose markers all lie on one line, for the whole take;
* ``single_camera``: only one camera's planes (all of them contain its focal line);
* ``one_marker``: only one marker's planes;
* ``gap_1s``: no planes at all for one second;
* ``teleport``: the body jumps 0.25 m and 60° between two frames.

For every method (baseline forward, baseline both directions, fixed-lag, batch) and every case:
no exception; one output row per frame, also in the written result files (nothing lost); every frame
has a status from :data:`STATUSES` and a finite pose exactly when it is not ``failed``; no frame the
method could not determine from its own planes is reported ``solved``; and once good data returns the
track is back within tolerance after a bounded number of frames, and stays there.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import gtsam
import numpy as np
import pytest

from graphmocap.core.geometry import quat_to_rotmat, rotation_angle, so3_exp
from graphmocap.core.model import Observations, RigidBody, Take
from graphmocap.core.result import STATUSES, TrackResult
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagTracker
from graphmocap.engine.frames import BodyFrames
from graphmocap.io.results import write_result
from graphmocap.sim import SyntheticMotion, document_rig, plate_6, rig_subset, rig_volume_center, simulate, tool_4
from graphmocap.tools.track import run_method

RATE_HZ = 300.0
N_CAMERAS = 12
#: method label → (run_method name, extra keyword arguments)
METHODS = {
    "baseline": ("baseline", {}),
    "baseline-both": ("baseline", {"direction": "both"}),
    "fixed-lag": ("fixed-lag", {}),
    "batch": ("batch", {}),
}
SETTINGS = {"smoother": {"covariance": False}}

#: Back within tolerance at most this many frames after good data returns (0.1 s at 300 Hz, the fixed lag).
RECOVERY_FRAMES = 30
#: Tolerance after recovery: several times the clean-take error of this rig (~0.1 mm, ~0.01°).
POS_TOL_M = 1e-3
ROT_TOL_RAD = np.radians(0.25)


# ----------------------------------------------------------------------------------------------
# takes
# ----------------------------------------------------------------------------------------------


@functools.cache
def rig():
    return rig_subset(document_rig(), N_CAMERAS)


def collinear_plate() -> RigidBody:
    """Six markers, three of them (IDs 1-3) on one line through the body origin."""
    pts = [
        [-0.10, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.08, 0.0, 0.0],
        [0.03, 0.09, 0.01],
        [-0.06, -0.08, 0.02],
        [0.05, -0.05, -0.04],
    ]
    return RigidBody("plate", np.arange(1, 7), np.array(pts))


def line_body() -> RigidBody:
    """Four markers on one line: the rotation about it is never observable."""
    return RigidBody("plate", np.arange(1, 5), np.array([[-0.1, 0, 0], [-0.02, 0, 0], [0.05, 0, 0], [0.12, 0, 0]]))


class Teleport:
    """A smooth motion that jumps at ``t_jump``: ``T(t) = J·T_base(t)`` for ``t >= t_jump`` (a world-frame jump)."""

    def __init__(self, base: SyntheticMotion, t_jump: float, shift_m: np.ndarray, rotvec: np.ndarray) -> None:
        self.base, self.t_jump = base, t_jump
        self.J_R, self.shift = so3_exp(np.asarray(rotvec, float)), np.asarray(shift_m, float)

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t, R = self.base.poses(times)
        t, R = t.copy(), R.copy()
        after = np.asarray(times) >= self.t_jump
        c = t[after].mean(axis=0) if after.any() else np.zeros(3)
        # rotate about the body's mean position after the jump, then shift: R' = J R, t' = J (t − c) + c + s
        t[after] = (t[after] - c) @ self.J_R.T + c + self.shift
        R[after] = self.J_R @ R[after]
        return t, R


def motion(seed: int) -> SyntheticMotion:
    """A moderate motion in the middle of the rig (0.15 m, a fifth of a turn per second)."""
    return SyntheticMotion.random(
        np.random.default_rng(seed),
        center=rig_volume_center(rig()),
        amplitude_m=(0.15, 0.15, 0.1),
        spin_turns_per_s=(0.2,),
        wobble_deg=20.0,
    )


def sim(frames: int, seed: int, body: RigidBody | None = None, mot=None) -> Take:
    spec = {"name": "degenerate", "rate_hz": RATE_HZ, "frames": frames, "noise_px": 0.1, "seed": seed}
    body = body or plate_6()
    return simulate(spec, np.random.default_rng(seed), rig=rig(), bodies=[body], motion=mot or motion(seed))


def true_points(take: Take) -> np.ndarray:
    """(N, 3) true world position of the marker each observation row names."""
    obs = take.observations
    p = np.full((len(obs), 3), np.nan)
    for body in take.bodies:
        rows = np.flatnonzero(np.isin(obs.marker, body.marker_ids))
        pose = take.truth[body.name][obs.frame[rows]]
        X = body.points[body.index_of(obs.marker[rows])]
        p[rows] = np.einsum("nij,nj->ni", quat_to_rotmat(pose[:, 3:]), X) + pose[:, :3]  # p = R X + t
    return p


def with_rows(take: Take, obs: Observations, **meta) -> Take:
    return Take(
        take.rate_hz, take.n_frames, take.start_time, take.bodies, obs, take.rig, take.truth, {**take.meta, **meta}
    )


def degrade(take: Take, name: str, a: int, b: int, body: str = "plate") -> Take:
    """The take with the rows of ``body`` in frames ``[a, b)`` made degenerate (other bodies untouched).

    ``parallel``: every plane gets one normal ``n0`` and passes through its true marker (same noise level);
    ``single_camera``: only the camera seeing the body most keeps its planes; ``one_marker``: only the
    body's first marker; ``collinear``: only its first three markers; ``gap``: no planes at all.
    """
    o = take.observations
    ids = take.body(body).marker_ids
    span = np.isin(o.marker, ids) & (o.frame >= a) & (o.frame < b)
    if name == "parallel":
        n0 = np.array([0.36, -0.48, 0.8])  # unit
        normal = np.where(span[:, None], n0, o.normal)
        # the plane n0·x = n0·p through the true marker, with the row's own noise level
        noise = np.random.default_rng(5).standard_normal(len(o)) * np.where(np.isfinite(o.sigma), o.sigma, 1e-4)
        with np.errstate(invalid="ignore"):
            offset = np.where(span, true_points(take) @ n0 + noise, o.offset)
        return with_rows(take, Observations(o.frame, o.time, o.camera, o.marker, normal, offset, o.sigma))
    if name == "single_camera":
        cams, counts = np.unique(o.camera[span], return_counts=True)
        keep = ~span | (o.camera == cams[np.argmax(counts)])  # the camera that sees the most
    elif name == "one_marker":
        keep = ~span | (o.marker == ids[0])
    elif name == "collinear":
        keep = ~span | np.isin(o.marker, ids[:3])
    elif name == "gap":
        keep = ~span
    else:
        raise KeyError(name)
    return with_rows(take, o.select(keep))


def teleport_motion(seed: int, t_jump: float) -> Teleport:
    """Jump 0.25 m and 60° at ``t_jump``."""
    return Teleport(motion(seed), t_jump, [0.25, -0.05, 0.05], np.radians(60.0) * np.array([0.0, 0.6, 0.8]))


@functools.cache
def case(name: str) -> tuple[Take, int, int]:
    """``(take, a, b)``: the degenerate stretch is frames ``[a, b)``; good data from ``b`` on."""
    if name == "gap_1s":
        a, b = 60, 60 + int(RATE_HZ)
        return degrade(sim(b + 90, seed=21), "gap", a, b), a, b
    if name == "teleport":
        a = 75
        return sim(165, seed=22, mot=teleport_motion(22, a / RATE_HZ)), a, a + 1
    if name == "collinear_body":
        return sim(120, seed=23, body=line_body()), 0, 120
    a, b, n = 45, 90, 165
    if name == "collinear":
        return degrade(sim(n, seed=24, body=collinear_plate()), "collinear", a, b), a, b
    take = sim(n, seed={"parallel": 25, "single_camera": 26, "one_marker": 27}[name])
    return degrade(take, name, a, b), a, b


CASES = ("parallel", "collinear", "collinear_body", "single_camera", "one_marker", "gap_1s", "teleport")
#: Cases whose stretch cannot be determined from a frame's own planes (so it must not be ``solved``).
UNDERDETERMINED = ("parallel", "collinear", "collinear_body", "single_camera", "one_marker", "gap_1s")


@functools.cache
def run(case_name: str, method: str) -> TrackResult:
    take, _, _ = case(case_name)
    name, kw = METHODS[method]
    return run_method(take, name, SETTINGS, **kw)


# ----------------------------------------------------------------------------------------------
# measures
# ----------------------------------------------------------------------------------------------


def pose_errors(track, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,) position error (m) and rotation error (rad); NaN where the track has no pose."""
    ep = np.linalg.norm(track.position - truth[:, :3], axis=1)
    ok = np.all(np.isfinite(track.quat), axis=1)
    er = np.full(len(ep), np.nan)
    R1, R2 = quat_to_rotmat(track.quat[ok]), quat_to_rotmat(truth[ok, 3:])
    er[ok] = rotation_angle(np.swapaxes(R1, 1, 2) @ R2)
    return ep, er


def frames_to_recover(track, truth: np.ndarray, b: int, pos_tol: float = POS_TOL_M, rot_tol: float = ROT_TOL_RAD):
    """Frames after ``b`` until the track is ``solved`` and within tolerance for the rest of the take (None: never)."""
    ep, er = pose_errors(track, truth)
    good = (track.status == "solved") & (ep < pos_tol) & (er < rot_tol)
    bad_after = np.flatnonzero(~good[b:])
    if bad_after.size == 0:
        return 0
    r = int(bad_after[-1]) + 1
    return None if b + r >= len(good) else r


def _max_mm(e: np.ndarray) -> float:
    return float(np.nanmax(e) * 1e3) if np.isfinite(e).any() else float("nan")


def summary(track, truth: np.ndarray, a: int, b: int) -> dict:
    """Worst position error (mm) in the 0.1 s before the event, during it (for a one-frame event: the 0.1 s
    after), after recovery; frames to recover; statuses during the event."""
    ep, _ = pose_errors(track, truth)
    during = slice(a, max(b, a + RECOVERY_FRAMES))
    return {
        "before_mm": _max_mm(ep[max(0, a - RECOVERY_FRAMES) : a]),
        "during_mm": _max_mm(ep[during]),
        "after_mm": _max_mm(ep[b + RECOVERY_FRAMES :]),
        "recover_frames": frames_to_recover(track, truth, b),
        "status_during": {
            str(k): int(v) for k, v in zip(*np.unique(track.status[a:b], return_counts=True), strict=True)
        },
    }


# ----------------------------------------------------------------------------------------------
# tests
# ----------------------------------------------------------------------------------------------

PAIRS = [(c, m) for c in CASES for m in METHODS]


@pytest.mark.parametrize(("case_name", "method"), PAIRS)
def test_every_frame_has_a_status_and_a_pose_exactly_when_not_failed(case_name: str, method: str) -> None:
    take, _, _ = case(case_name)
    result = run(case_name, method)
    assert set(result.tracks) == {"plate"}
    tr = result.tracks["plate"]
    assert tr.n_frames == take.n_frames
    for a in (tr.position, tr.quat, tr.status, tr.planes_used, tr.residual_rms_m, tr.iterations):
        assert a.shape[0] == take.n_frames
    assert set(tr.status.tolist()) <= set(STATUSES)
    ok = tr.status != "failed"
    assert np.all(np.isfinite(tr.position[ok])) and np.all(np.isfinite(tr.quat[ok]))
    assert np.allclose(np.linalg.norm(tr.quat[ok], axis=1), 1.0)
    assert np.all(np.isnan(tr.position[~ok])) and np.all(np.isnan(tr.quat[~ok]))


@pytest.mark.parametrize(("case_name", "method"), PAIRS)
def test_nothing_lost_input_frames_equal_output_rows(case_name: str, method: str) -> None:
    """Count input frames and the rows of the written result: they match, frame by frame."""
    take, _, _ = case(case_name)
    result = run(case_name, method)
    with tempfile.TemporaryDirectory() as tmp:
        write_result(result, tmp, take)
        lines = (Path(tmp) / "plate.csv").read_text().splitlines()
    header, rows = lines[0].split(","), lines[1:]
    assert len(rows) == take.n_frames
    frames = [int(r.split(",")[header.index("frame")]) for r in rows]
    assert frames == list(range(take.n_frames))
    statuses = [r.split(",")[header.index("status")] for r in rows]
    assert statuses == result.tracks["plate"].status.tolist()


@pytest.mark.parametrize(("case_name", "method"), [(c, m) for c in UNDERDETERMINED for m in METHODS])
def test_underdetermined_frames_are_not_reported_solved(case_name: str, method: str) -> None:
    _, a, b = case(case_name)
    status = run(case_name, method).tracks["plate"].status[a:b]
    solved = np.flatnonzero(status == "solved")
    assert solved.size == 0, (
        f"{solved.size} of {b - a} under-determined frames reported solved (first: {a + solved[0]})"
    )


@pytest.mark.parametrize(("case_name", "method"), [(c, m) for c in CASES if c != "collinear_body" for m in METHODS])
def test_recovers_within_bounded_frames_once_good_data_returns(case_name: str, method: str) -> None:
    take, a, b = case(case_name)
    tr = run(case_name, method).tracks["plate"]
    s = summary(tr, take.truth["plate"], a, b)
    print(f"\n{case_name:14s} {method:13s} {s}")
    assert s["recover_frames"] is not None, f"never recovers: {s}"
    assert s["recover_frames"] <= RECOVERY_FRAMES, s


def test_fixed_lag_survives_pushed_frames_that_skip_more_than_the_lag() -> None:
    """Streaming with dropped frames: pushing frame k+n (n frames later than the lag) must not raise."""
    take, _, _ = case("parallel")
    frames = BodyFrames(take, take.bodies[0])
    # a live tracker needs numeric WNOA densities
    tracker = FixedLagTracker(SmootherConfig(covariance=True, q_rotation=0.5, q_translation=0.05), take.rate_hz)
    pushed = list(range(0, 40)) + list(range(100, 140))
    lagged = []
    for k in pushed:
        est = tracker.push(frames[k])
        assert est.status in STATUSES
        if est.lagged_frame is not None:
            lagged.append(est.lagged_frame)
    lagged += [k for k, _, _ in tracker.flush()]
    assert lagged == sorted(lagged) and set(lagged) <= set(pushed)
    assert set(pushed[-tracker.lag_frames :]) <= set(lagged)  # the last window comes out of flush


@pytest.mark.parametrize(("case_name", "method"), [(c, m) for c in CASES for m in METHODS])
def test_solved_frames_agree_with_their_own_planes(case_name: str, method: str) -> None:
    """A frame called ``solved`` keeps most of its planes: fewer flagged as outliers than used."""
    tr = run(case_name, method).tracks["plate"]
    solved = tr.status == "solved"
    bad = np.flatnonzero(solved & (tr.planes_rejected > tr.planes_used))
    assert bad.size == 0, f"{bad.size} solved frames flag most of their planes (first: {bad[0]})"


def test_teleport_target_is_far() -> None:
    """Sanity of the teleport case: the jump is large compared with one frame of motion."""
    take, a, _ = case("teleport")
    truth = take.truth["plate"]
    jump = np.linalg.norm(truth[a, :3] - truth[a - 1, :3])
    step = np.linalg.norm(truth[a - 1, :3] - truth[a - 2, :3])
    assert jump > 0.2 and step < 0.005
    T0 = gtsam.Rot3(quat_to_rotmat(truth[a - 1, 3:]))
    T1 = gtsam.Rot3(quat_to_rotmat(truth[a, 3:]))
    assert np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(T0.between(T1)))) > 55


# ----------------------------------------------------------------------------------------------
# slow: the full 40-camera document rig, two bodies, the degenerate case on one of them only
# ----------------------------------------------------------------------------------------------

SLOW_CASES = {  # name → (degeneracy, first frame, stop frame, frames)
    "parallel": ("parallel", 90, 180, 300),
    "single_camera": ("single_camera", 90, 180, 300),
    "one_marker": ("one_marker", 90, 180, 300),
    "collinear": ("collinear", 90, 180, 300),
    "gap_1s": ("gap", 90, 390, 480),
    "gap_3s": ("gap", 90, 990, 1080),
    "teleport": ("teleport", 150, 151, 300),
}


@functools.cache
def slow_case(name: str) -> tuple[Take, int, int]:
    kind, a, b, n = SLOW_CASES[name]
    big = document_rig()
    center = rig_volume_center(big)
    rng = np.random.default_rng(60)
    mot = [
        SyntheticMotion.random(
            rng, center=center + [0.25, 0, 0], amplitude_m=(0.15, 0.15, 0.1), spin_turns_per_s=(0.2,)
        )
        for _ in range(2)
    ]
    mot[1] = SyntheticMotion.random(rng, center=center - [0.25, 0, 0], amplitude_m=(0.1, 0.1, 0.1))
    if kind == "teleport":
        mot[0] = Teleport(mot[0], a / RATE_HZ, [0.25, -0.05, 0.05], np.radians(60.0) * np.array([0.0, 0.6, 0.8]))
    plate = collinear_plate() if kind == "collinear" else plate_6()
    spec = {"name": "degenerate-2", "rate_hz": RATE_HZ, "frames": n, "noise_px": 0.1, "seed": 60}
    take = simulate(spec, np.random.default_rng(61), rig=big, bodies=[plate, tool_4()], motion=mot)
    return (take if kind == "teleport" else degrade(take, kind, a, b, "plate")), a, b


@pytest.mark.slow
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("name", list(SLOW_CASES))
def test_slow_two_bodies_full_rig(name: str, method: str) -> None:
    """The degenerate body recovers in bounded frames; the other body is not disturbed; nothing is lost."""
    take, a, b = slow_case(name)
    m, kw = METHODS[method]
    result = run_method(take, m, SETTINGS, **kw)
    with tempfile.TemporaryDirectory() as tmp:
        write_result(result, tmp, take)
        for body in ("plate", "tool"):
            rows = (Path(tmp) / f"{body}.csv").read_text().splitlines()[1:]
            assert [int(r.split(",", 1)[0]) for r in rows] == list(range(take.n_frames))
    plate, tool = result.tracks["plate"], result.tracks["tool"]
    for tr in (plate, tool):
        assert set(tr.status.tolist()) <= set(STATUSES)
        ok = tr.status != "failed"
        assert np.all(np.isfinite(tr.position[ok])) and np.all(np.isnan(tr.position[~ok]))
    s = summary(plate, take.truth["plate"], a, b)
    print(f"\n{name:14s} {method:13s} {s}")
    if name != "teleport":
        assert not np.any(plate.status[a:b] == "solved"), s
    assert s["recover_frames"] is not None and s["recover_frames"] <= RECOVERY_FRAMES, s
    ep, er = pose_errors(tool, take.truth["tool"])
    assert np.all(tool.status == "solved")
    assert ep.max() < POS_TOL_M and er.max() < ROT_TOL_RAD, (ep.max(), er.max())
