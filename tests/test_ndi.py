"""NDI floating-point files: bit-exact round trips, missing values, truncation errors, import and export."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from graphmocap.cli.import_ndi import main as import_main
from graphmocap.cli.main import main as cli_main
from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.ndi import (
    MISSING_VALUE,
    NdiFile,
    make_ndi_3d,
    make_ndi_6d,
    ndi_3d_positions_m,
    ndi_6d_poses,
    ndi_missing,
    read_ndi,
    write_ndi,
)
from graphmocap.io.results import write_result
from graphmocap.io.schema import read_bodies, read_rig
from graphmocap.io.take_io import read_take

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
#: Folder (or file) of the public sample raw file ``R#001.S05`` (github egaffincahn/Optotrak-Toolbox, MIT):
#: not in the repository; set this variable to a folder holding it to run the real-file test.
NDI_SAMPLE_ENV = "GRAPHMOCAP_NDI_SAMPLE_DIR"


def _sample_raw() -> Path | None:
    env = os.environ.get(NDI_SAMPLE_ENV)
    places = [Path(env)] if env else []
    places += [REPO.parent / "shared" / "data" / "ndi", Path("/work/shared/data/ndi")]
    for p in places:
        f = p if p.is_file() else p / "R#001.S05"
        if f.is_file():
            return f
    return None


def _random_file(rng: np.random.Generator, frames=7, items=4, subitems=3) -> NdiFile:
    data = rng.normal(0, 500, (frames, items, subitems)).astype(np.float32)
    data[rng.random(data.shape) < 0.2] = MISSING_VALUE
    data[0, 0, 0] = np.float32(-2e28)  # another missing value, below the threshold: kept as written
    return NdiFile(
        data,
        100.0,
        user_comment=b"trial 3",
        description=b"raw",
        cutoff_hz=12,
        time=b"16:10:21",
        date=b"03/15/19",
        extended=bytes(rng.integers(0, 256, 73, dtype=np.uint8)),
    )


def test_round_trip_bit_for_bit(tmp_path):
    rng = np.random.default_rng(1)
    f = _random_file(rng)
    a = write_ndi(tmp_path / "a.S05", f)
    g = read_ndi(a)
    assert g.data.dtype == np.float32 and g.data.shape == (7, 4, 3)
    assert g.data.tobytes() == f.data.tobytes()  # every bit, missing values too
    assert (g.frequency_hz, g.cutoff_hz, g.comment(), g.extended) == (100.0, 12, "trial 3", f.extended)
    b = write_ndi(tmp_path / "b.S05", g)
    assert a.read_bytes() == b.read_bytes()
    raw = a.read_bytes()
    assert raw[0] == 0x20 and len(raw) == 256 + 7 * 4 * 3 * 4
    assert struct.unpack_from("<hhif", raw, 1) == (4, 3, 7, 100.0)  # items, subitems, frames, frequency
    assert raw[165:173] == b"16:10:21" and raw[175:183] == b"03/15/19"
    assert np.array_equal(ndi_missing(g.data), (f.data < -1e28))


def test_3d_and_6d_helpers_keep_missing_values(tmp_path):
    rng = np.random.default_rng(2)
    pts = rng.normal(0, 1, (5, 3, 3))
    pts[1, 2] = np.nan
    f = read_ndi(write_ndi(tmp_path / "p.n3d", make_ndi_3d(pts, 50.0)))
    back = ndi_3d_positions_m(f)
    assert np.array_equal(np.isnan(back), np.isnan(pts))
    np.testing.assert_allclose(back[~np.isnan(pts)], pts[~np.isnan(pts)], rtol=1e-6, atol=1e-9)  # float32 mm
    q = rng.normal(size=(5, 2, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    poses = np.concatenate([rng.normal(size=(5, 2, 3)), q], axis=2)
    poses[3, 1] = np.nan
    g = read_ndi(write_ndi(tmp_path / "p.6d", make_ndi_6d(poses, 50.0)))
    assert g.n_subitems == 7
    back6 = ndi_6d_poses(g)
    assert np.array_equal(np.isnan(back6), np.isnan(poses))
    np.testing.assert_allclose(back6[0, 0], poses[0, 0], rtol=1e-6, atol=1e-7)


def test_truncated_file_names_the_frame(tmp_path):
    f = _random_file(np.random.default_rng(3), frames=5)
    p = write_ndi(tmp_path / "t.S05", f)
    raw = p.read_bytes()
    p.write_bytes(raw[: 256 + 3 * 4 * 3 * 4 + 10])  # frames 0-2 whole, 10 bytes of frame 3
    with pytest.raises(TakeFormatError, match=r"t\.S05: frame 3: file ends after 10 of the frame's 48 bytes"):
        read_ndi(p)
    p.write_bytes(raw + b"\x00" * 4)
    with pytest.raises(TakeFormatError, match=r"frame 5: 4 bytes after the last frame"):
        read_ndi(p)
    p.write_bytes(raw[:100])
    with pytest.raises(TakeFormatError, match=r"header: file has 100 bytes"):
        read_ndi(p)
    p.write_bytes(b"\x21" + raw[1:])
    with pytest.raises(TakeFormatError, match=r"header: file type byte is 0x21"):
        read_ndi(p)


def _write_raw_from_rig(path: Path, frames: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A raw file of the 3-camera bar rig seeing the 4-marker tool (item i = marker i + 1, subitem = camera)."""
    rig, _ = read_rig(CONFIGS / "rigs" / "optotrak_bar.yaml")
    (tool,) = read_bodies(CONFIGS / "bodies" / "tool_4.yaml")
    t = np.arange(frames) / 100.0
    centre = np.array([0.0, 2.5, 1.0])
    data = np.full((frames, 5, len(rig)), MISSING_VALUE, np.float32)  # item 4 (marker 5) is on no body
    world = np.empty((frames, 4, 3))
    for k in range(frames):
        R = quat_to_rotmat(np.array([0.1 * np.sin(t[k]), 0.0, 0.0, 1.0]) / np.hypot(1.0, 0.1 * np.sin(t[k])))
        world[k] = tool.points @ R.T + centre + [0.1 * t[k], 0.0, 0.0]
        for s, cam in enumerate(rig.cameras):
            u, vis = cam.reading_of(world[k])
            order = np.argsort(tool.marker_ids)
            data[k, : len(order), s] = np.where(vis, u, MISSING_VALUE)[order]
    data[min(4, frames - 1), 1, 2] = MISSING_VALUE  # one occlusion
    data[:, 4, 0] = 1000.0  # the body-less marker
    write_ndi(path, NdiFile(data, 100.0, user_comment=b"sim"))
    return data, world


def test_import_ndi_raw_as_readings_take(tmp_path):
    raw = tmp_path / "R#001.S05"
    data, _ = _write_raw_from_rig(raw)
    out = tmp_path / "take"
    rc = import_main(
        [
            "ndi",
            str(raw),
            "--rig",
            str(CONFIGS / "rigs" / "optotrak_bar.yaml"),
            "--bodies",
            str(CONFIGS / "bodies" / "tool_4.yaml"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    take = read_take(out)
    obs = take.observations
    assert take.n_frames == 30 and take.rate_hz == 100.0
    present = ~ndi_missing(data[:, :4, :])
    assert len(obs) == int(present.sum())
    assert take.meta["ndi"]["unknown_marker"] == 30 and take.meta["ndi"]["comment"] == "sim"
    # every row is the file's reading of (frame, marker − 1, camera), exactly (float32 → float64 → repr)
    assert np.array_equal(obs.reading, data[obs.frame, obs.marker - 1, obs.camera].astype(float))
    assert not np.any((obs.frame == 4) & (obs.marker == 2) & (obs.camera == 2))


def test_import_ndi_errors_exit_2(tmp_path, capsys):
    raw = tmp_path / "R#002.S05"
    _write_raw_from_rig(raw, frames=4)
    raw.write_bytes(raw.read_bytes()[:-7])
    args = ["ndi", str(raw), "--rig", str(CONFIGS / "rigs" / "optotrak_bar.yaml")]
    rc = import_main([*args, "--bodies", str(CONFIGS / "bodies" / "tool_4.yaml"), "--out", str(tmp_path / "t")])
    assert rc == 2
    assert "R#002.S05: frame 3: file ends after" in capsys.readouterr().err
    assert import_main([*args, "--out", str(tmp_path / "t2")]) == 2
    assert "--bodies" in capsys.readouterr().err


def test_export_ndi3d_ndi6d(tmp_path):
    raw = tmp_path / "R#001.S05"
    _, world = _write_raw_from_rig(raw, frames=6)
    import_main(
        [
            "ndi",
            str(raw),
            "--rig",
            str(CONFIGS / "rigs" / "optotrak_bar.yaml"),
            "--bodies",
            str(CONFIGS / "bodies" / "tool_4.yaml"),
            "--out",
            str(tmp_path / "take"),
        ]
    )
    take = read_take(tmp_path / "take")
    times = take.frame_times
    tr = BodyTrack.empty("tool", times)
    tr.position[:] = [0.0, 2.5, 1.0]
    tr.quat[:] = [0.0, 0.0, 0.0, 1.0]
    tr.status[:] = "solved"
    tr.status[2] = "failed"
    tr.position[2] = np.nan
    tr.quat[2] = np.nan
    write_result(TrackResult("batch", {"tool": tr}), tmp_path / "res", take)
    assert cli_main(["export", str(tmp_path / "res"), "--format", "ndi3d", "--out", str(tmp_path / "o.n3d")]) == 0
    assert cli_main(["export", str(tmp_path / "res"), "--format", "ndi6d", "--out", str(tmp_path / "o.6d")]) == 0
    f3 = read_ndi(tmp_path / "o.n3d")
    assert (f3.n_frames, f3.n_items, f3.n_subitems, f3.frequency_hz) == (6, 4, 3, 100.0)
    p = ndi_3d_positions_m(f3)
    assert np.all(np.isnan(p[2])) and not np.any(np.isnan(p[[0, 1, 3, 4, 5]]))
    (tool,) = take.bodies
    expect = tool.points[np.argsort(tool.marker_ids)] + [0.0, 2.5, 1.0]
    np.testing.assert_allclose(p[0], expect, atol=1e-6)  # float32 mm
    f6 = read_ndi(tmp_path / "o.6d")
    q = ndi_6d_poses(f6)
    assert np.all(np.isnan(q[2])) and np.allclose(q[0, 0], [0, 2.5, 1.0, 0, 0, 0, 1])


def test_real_raw_file_when_fetched(tmp_path):
    f = _sample_raw()
    if f is None:
        pytest.skip(f"R#001.S05 not found (set {NDI_SAMPLE_ENV} to its folder; it is not in the repository)")
    g = read_ndi(f)
    assert (g.n_frames, g.n_items, g.n_subitems, g.frequency_hz) == (400, 1, 3, 200.0)
    assert g.system_comment.rstrip(b"\x00") == b"OPTOTRAK Data File"
    miss = ndi_missing(g.data)
    assert miss[:, 0, 0].all() and not miss[:, 0, 1:].any()  # sensor 0 never saw the marker
    ok = g.data[~miss]
    assert np.all((ok > 1000) & (ok < 1200))
    assert write_ndi(tmp_path / "copy.S05", g).read_bytes() == f.read_bytes()
