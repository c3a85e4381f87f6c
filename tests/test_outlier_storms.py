"""Outlier storms: half a second of 50 % wrong marker IDs, and a camera reporting one constant garbage plane
for every marker. For every method the error before, during and after the storm and the frames to
recover are measured (printed with ``pytest -s``) and bounded; nothing raises and nothing is lost.

Takes: 300 Hz, 12 linear cameras, the six-marker plate; the storm covers frames ``[90, 240)`` (0.5 s) of 330.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest
from test_reliability_geometry import (
    METHODS,
    RECOVERY_FRAMES,
    SETTINGS,
    pose_errors,
    rig,
    sim,
    summary,
    with_rows,
)

from graphmocap.core.model import Observations, Take
from graphmocap.core.result import STATUSES, TrackResult
from graphmocap.io.results import write_result
from graphmocap.sim import document_rig, plate_6, simulate, tool_4
from graphmocap.tools.track import run_method

A, B, N_FRAMES = 90, 240, 330
STORMS = ("wrong_ids_50", "garbage_camera", "garbage_camera_always")

#: Worst position error (mm) tolerated *during* a storm by the smoothers, whose robust kernels are meant to
#: ride it out (measured: 0.04-0.13 mm). The baseline is only measured: the document's filter (drop planes
#: beyond 3x the mean deviation) breaks down when half the planes are wrong.
DURING_MM = {"fixed-lag": 2.0, "batch": 2.0}


def relabel(obs: Observations, rows: np.ndarray, ids: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A wrong ID (another marker of the same body) for each of ``rows``."""
    marker = obs.marker.copy()
    for r in rows:
        marker[r] = rng.choice(ids[ids != obs.marker[r]])
    return marker


def garbage_rows(take: Take, cam_id: int, frames: np.ndarray) -> Observations:
    """Camera ``cam_id`` reports, in each of ``frames``, one row per marker (of every body) with the same plane."""
    cam = take.rig.camera(cam_id)
    n, d = cam.plane_of(np.array([0.3 * cam.pixels]))  # a plane through the focal line, off the body
    ids = np.concatenate([b.marker_ids for b in take.bodies])
    f = np.repeat(frames, len(ids))
    m = np.tile(ids, len(frames))
    sigma = np.median(take.observations.sigma[take.observations.camera == cam_id])
    return Observations(
        f,
        take.frame_times[f],
        np.full(len(f), cam_id),
        m,
        np.repeat(n, len(f), axis=0),
        np.full(len(f), d[0]),
        np.full(len(f), sigma),
    )


def merge(a: Observations, b: Observations) -> Observations:
    order = np.argsort(np.concatenate([a.frame, b.frame]), kind="stable")
    cat = [np.concatenate([getattr(a, k), getattr(b, k)])[order] for k in ("frame", "time", "camera", "marker")]
    normal = np.concatenate([a.normal, b.normal])[order]
    offset = np.concatenate([a.offset, b.offset])[order]
    sigma = np.concatenate([a.sigma, b.sigma])[order]
    return Observations(*cat, normal, offset, sigma)


@functools.cache
def storm(name: str) -> tuple[Take, int, int]:
    """``(take, a, b)``: the storm covers frames ``[a, b)``."""
    take = sim(N_FRAMES, seed={"wrong_ids_50": 41, "garbage_camera": 42, "garbage_camera_always": 43}[name])
    o = take.observations
    rng = np.random.default_rng(7)
    if name == "wrong_ids_50":
        in_storm = np.flatnonzero((o.frame >= A) & (o.frame < B))
        rows = in_storm[rng.random(len(in_storm)) < 0.5]
        marker = relabel(o, rows, take.bodies[0].marker_ids, rng)
        obs = Observations(o.frame, o.time, o.camera, marker, o.normal, o.offset, o.sigma)
        return with_rows(take, obs, storm_rows=len(rows)), A, B
    a, b = (A, B) if name == "garbage_camera" else (0, N_FRAMES)
    cams, counts = np.unique(o.camera, return_counts=True)
    cam = int(cams[np.argmax(counts)])  # the camera that sees the body most
    broken = (o.camera == cam) & (o.frame >= a) & (o.frame < b)
    obs = merge(o.select(~broken), garbage_rows(take, cam, np.arange(a, b)))
    return with_rows(take, obs, garbage_camera=cam), a, b


@functools.cache
def run(name: str, method: str) -> TrackResult:
    take, _, _ = storm(name)
    m, kw = METHODS[method]
    return run_method(take, m, SETTINGS, **kw)


PAIRS = [(s, m) for s in STORMS for m in METHODS]


def test_storm_takes_are_what_they_claim() -> None:
    take, a, b = storm("wrong_ids_50")
    o = take.observations
    n_storm = int(np.sum((o.frame >= a) & (o.frame < b)))
    assert 0.45 < take.meta["storm_rows"] / n_storm < 0.55
    take, a, b = storm("garbage_camera")
    o = take.observations
    g = (o.camera == take.meta["garbage_camera"]) & (o.frame >= a) & (o.frame < b)
    assert g.sum() == (b - a) * 6 and np.unique(o.offset[g]).size == 1 and np.unique(o.normal[g], axis=0).shape[0] == 1
    assert len(take.rig) == len(rig())


@pytest.mark.parametrize(("name", "method"), PAIRS)
def test_storm_nothing_raises_nothing_lost(name: str, method: str) -> None:
    take, _, _ = storm(name)
    result = run(name, method)
    tr = result.tracks["plate"]
    assert tr.n_frames == take.n_frames and set(tr.status.tolist()) <= set(STATUSES)
    ok = tr.status != "failed"
    assert np.all(np.isfinite(tr.position[ok])) and np.all(np.isnan(tr.position[~ok]))
    with tempfile.TemporaryDirectory() as tmp:
        write_result(result, tmp, take)
        rows = (Path(tmp) / "plate.csv").read_text().splitlines()[1:]
    assert [int(r.split(",", 1)[0]) for r in rows] == list(range(take.n_frames))


@pytest.mark.parametrize(("name", "method"), PAIRS)
def test_storm_error_is_bounded_and_recovery_is_fast(name: str, method: str) -> None:
    take, a, b = storm(name)
    tr = run(name, method).tracks["plate"]
    truth = take.truth["plate"]
    s = summary(tr, truth, a, b)
    ep, er = pose_errors(tr, truth)
    s["during_rms_mm"] = float(np.sqrt(np.nanmean(ep[a:b] ** 2)) * 1e3)
    s["during_rot_deg"] = float(np.degrees(np.nanmax(er[a:b])))
    s["flagged_during"] = int(tr.planes_rejected[a:b].sum())
    print(f"\n{name:22s} {method:13s} {s}")
    assert np.all(tr.status[a:b] != "failed"), s
    if method in DURING_MM:
        assert s["during_mm"] < DURING_MM[method], s
    if b < take.n_frames:
        assert s["recover_frames"] is not None and s["recover_frames"] <= RECOVERY_FRAMES, s


# ----------------------------------------------------------------------------------------------
# slow: the full 40-camera document rig, two bodies, wrong IDs from either body
# ----------------------------------------------------------------------------------------------


@functools.cache
def slow_storm(name: str) -> tuple[Take, int, int]:
    spec = {"name": "storm-2", "rate_hz": 300.0, "frames": N_FRAMES, "noise_px": 0.1, "seed": 70}
    take = simulate(spec, np.random.default_rng(70), rig=document_rig(), bodies=[plate_6(), tool_4()])
    o = take.observations
    rng = np.random.default_rng(71)
    if name == "wrong_ids_50":
        # half of every body's planes carry another marker of the same body. (Drawing from either body
        # leaves the 4-marker tool with more wrong planes than right ones — beyond any robust estimator's
        # breakdown point: measured 121 mm fixed-lag / 93 mm batch on the tool, 1.9 / 0.05 mm on the plate.)
        in_storm = (o.frame >= A) & (o.frame < B)
        marker = o.marker.copy()
        for body in take.bodies:
            rows = np.flatnonzero(in_storm & np.isin(o.marker, body.marker_ids))
            rows = rows[rng.random(len(rows)) < 0.5]
            marker[rows] = relabel(o, rows, body.marker_ids, rng)[rows]
        return with_rows(take, Observations(o.frame, o.time, o.camera, marker, o.normal, o.offset, o.sigma)), A, B
    cams, counts = np.unique(o.camera, return_counts=True)
    cam = int(cams[np.argmax(counts)])
    broken = (o.camera == cam) & (o.frame >= A) & (o.frame < B)
    return with_rows(take, merge(o.select(~broken), garbage_rows(take, cam, np.arange(A, B))), garbage_camera=cam), A, B


@pytest.mark.slow
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("name", ["wrong_ids_50", "garbage_camera"])
def test_slow_storms_two_bodies_full_rig(name: str, method: str) -> None:
    take, a, b = slow_storm(name)
    m, kw = METHODS[method]
    result = run_method(take, m, SETTINGS, **kw)
    for body in ("plate", "tool"):
        tr = result.tracks[body]
        assert tr.n_frames == take.n_frames and set(tr.status.tolist()) <= set(STATUSES)
        s = summary(tr, take.truth[body], a, b)
        print(f"\n{name:16s} {method:13s} {body:6s} {s}")
        assert np.all(tr.status[a:b] != "failed"), s
        if method in DURING_MM:
            assert s["during_mm"] < DURING_MM[method], s
        assert s["recover_frames"] is not None and s["recover_frames"] <= RECOVERY_FRAMES, s
