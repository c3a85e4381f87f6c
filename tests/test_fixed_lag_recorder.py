"""FixedLagRecorder: the per-frame bookkeeping shared by track_fixed_lag and ``graphmocap live``."""

from __future__ import annotations

import numpy as np
import pytest

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagRecorder, track_fixed_lag
from graphmocap.engine.frames import BodyFrames
from graphmocap.sim import document_rig, plate_6, simulate


def _take(frames: int, seed: int):
    # dropout bursts (frames down to no planes) and wrong IDs exercise predicted frames and resets
    spec = {
        "rate_hz": 300,
        "frames": frames,
        "noise_px": 0.1,
        "seed": seed,
        "wrong_id_rate": 0.05,
        "dropouts": {"bursts": 2, "length_s": [0.05, 0.08], "max_planes": [0, 2], "margin_s": 0.1},
    }
    return simulate(spec, np.random.default_rng(seed), rig=document_rig(), bodies=[plate_6()])


@pytest.mark.parametrize("pop_every", [1, 7])
def test_rows_popped_while_tracking_equal_the_whole_take(pop_every):
    take = _take(150, seed=2)
    # a short max_predicted_s loses the body in the empty bursts: its window is dropped (rows keep
    # the zero-latency pose) and the track restarts
    cfg = SmootherConfig(lag_s=0.03, q_rotation=0.5, q_translation=0.05, covariance=True, max_predicted_s=0.02)
    offline = track_fixed_lag(take, cfg).tracks["plate"]
    rec = FixedLagRecorder("plate", cfg, take.rate_hz, capacity=4)
    frames = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    chunks, flagged = [], []
    for k in range(take.n_frames):
        rec.push(frames[k])
        if k % pop_every == 0:
            first = rec.first_frame
            chunk = rec.pop_final()
            assert rec.first_frame == first + chunk.n_frames
            # only frames that left the window are handed out
            assert rec.first_frame <= k + 1 - rec.tracker.lag_frames or rec.first_frame == 0
            flagged += [(f + first, c, m) for f, c, m in chunk.flagged]
            chunks.append(chunk)
    first = rec.first_frame
    last = rec.finish()
    flagged += [(f + first, c, m) for f, c, m in last.flagged]
    chunks.append(last)
    assert sum(c.n_frames for c in chunks) == take.n_frames
    assert {"solved", "predicted", "failed"} <= set(offline.status) and offline.extra["reset"].any()
    for name in (
        "time",
        "position",
        "quat",
        "status",
        "planes_used",
        "planes_rejected",
        "residual_rms_m",
        "iterations",
    ):
        got = np.concatenate([getattr(c, name) for c in chunks])
        np.testing.assert_array_equal(got, getattr(offline, name), err_msg=name)
    np.testing.assert_array_equal(np.concatenate([c.std for c in chunks]), offline.std)
    for name in ("realtime_position", "realtime_quat", "realtime_std", "reset"):
        np.testing.assert_array_equal(np.concatenate([c.extra[name] for c in chunks]), offline.extra[name])
    assert sorted(flagged) == sorted(offline.flagged) and flagged


def test_frames_must_come_in_order():
    take = _take(5, seed=1)
    rec = FixedLagRecorder("plate", SmootherConfig(q_rotation=0.5, q_translation=0.05), take.rate_hz)
    frames = BodyFrames(take, take.bodies[0])
    rec.push(frames[0])
    with pytest.raises(ValueError, match="expected frame 1, got 2"):
        rec.push(frames[2])


def test_appended_folder_is_byte_identical_to_write_result(tmp_path):
    from graphmocap.io.results import ResultAppender, read_result, write_result

    take = _take(120, seed=4)
    cfg = SmootherConfig(lag_s=0.03, q_rotation=0.5, q_translation=0.05, covariance=True, max_predicted_s=0.02)
    result = track_fixed_lag(take, cfg)
    write_result(result, tmp_path / "whole", take)
    writer = ResultAppender(tmp_path / "appended", take, "fixed-lag", with_std=True, flush_s=0.0)
    rec = FixedLagRecorder("plate", cfg, take.rate_hz)
    frames = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    for k in range(take.n_frames):
        rec.push(frames[k])
        if k % 5 == 0:
            first = rec.first_frame
            writer.append("plate", rec.pop_final(), first)
            writer.flush({}, float("nan"))
            assert read_result(tmp_path / "appended")[0].tracks["plate"].n_frames == rec.first_frame
    first = rec.first_frame
    writer.append("plate", rec.finish(), first)
    writer.close(result.info, result.seconds)
    for name in ("plate.csv", "plate.tum", "plate.realtime.tum", "bodies.yaml", "rig.yaml", "take.yaml", "result.json"):
        assert (tmp_path / "appended" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    with pytest.raises(ValueError, match="expected 120"):
        writer.append("plate", rec.pop_final(), 7)


def test_rows_appended_one_frame_at_a_time_are_written_in_blocks_at_each_flush(tmp_path):
    """The appender formats the rows of several appends as one block (at its flush, or once BLOCK_ROWS wait):
    the same bytes as ``write_result``, flagged planes renumbered across the blocks, every row on disk at
    each flush."""
    from graphmocap.io.results import ResultAppender, read_result, write_result

    take = _take(150, seed=6)
    cfg = SmootherConfig(lag_s=0.03, q_rotation=0.5, q_translation=0.05, covariance=True, max_predicted_s=0.02)
    result = track_fixed_lag(take, cfg)
    assert len(result.tracks["plate"].flagged) > 0  # the wrong IDs flag planes in several blocks
    write_result(result, tmp_path / "whole", take)
    writer = ResultAppender(tmp_path / "appended", take, "fixed-lag", with_std=True, flush_s=3600.0)
    rec = FixedLagRecorder("plate", cfg, take.rate_hz)
    frames = BodyFrames(take, take.bodies[0], cfg.default_plane_sigma_m)
    flushed = 0
    for k in range(take.n_frames):
        rec.push(frames[k])
        first = rec.first_frame
        writer.append("plate", rec.pop_final(), first)  # one row (or none) per append
        if k % 37 == 36:
            assert read_result(tmp_path / "appended")[0].tracks["plate"].n_frames >= flushed
            writer.flush({}, float("nan"))
            flushed = rec.first_frame
            assert read_result(tmp_path / "appended")[0].tracks["plate"].n_frames == flushed > 0
    first = rec.first_frame
    writer.append("plate", rec.finish(), first)
    writer.close(result.info, result.seconds)
    for name in ("plate.csv", "plate.tum", "plate.realtime.tum", "take.yaml", "result.json"):
        assert (tmp_path / "appended" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
