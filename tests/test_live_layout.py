"""Source layout, frame decoder, body split (pure numpy, no LSL): encode → decode → the offline planes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _live import readings_of, scenario_take
from _tolerance import EPS, assert_close

from graphmocap.core.readings import RigPlanes, planes_from_readings
from graphmocap.engine.frames import BodyFrames
from graphmocap.live.decode import FrameDecoder, pack, unpack
from graphmocap.live.layout import SourceLayout, layout_for_take, take_samples
from graphmocap.sim import ring_rig

# Planes of readings computed two ways (the compiled decoder's plain loop, BLAS gemm in plane_of, numpy's stacked
# matmul in RigPlanes) agree to rounding only. n_c = (1, 0, a)/‖·‖ carries ≤ 2u relative error (sqrt, divide) in
# each path, n = R n_c is a 3-term dot product of unit vectors (error ≤ γ₃ ≈ 3u each): |Δn| ≤ 2·(2u) + 2·3u = 5 eps.
NORMAL_ATOL = 5 * EPS
# d = n·c: Δn·c (≤ 5 eps·‖c‖₁ ≤ 5√3 eps·‖c‖) plus each path's own rounding of the sum (γ₃‖c‖ each): ≤ 12 eps·‖c‖ (m)
OFFSET_ATOL_PER_M = 12 * EPS


def _offset_atol(rig, cameras):
    """(N,) the offset tolerance (m) of planes of ``cameras``: 12 eps times the distance of the camera from the origin."""
    dist = {c.id: float(np.linalg.norm(c.position)) for c in rig.cameras}
    return OFFSET_ATOL_PER_M * np.array([dist[int(c)] for c in cameras])


def _rows(take, readings):
    obs = take.observations
    dt = obs.time - take.frame_times[obs.frame]
    vals = readings.reshape(-1, 1) if readings is not None else np.column_stack([obs.normal, obs.offset, obs.sigma])
    return obs, vals, dt


@pytest.mark.parametrize(
    ("scenario", "form", "mode"),
    [("wrong_ids", "readings", "none"), ("optotrak_strobed", "readings", "marker"), ("default", "planes", "none")],
)
def test_encode_decode_round_trip(scenario, form, mode):
    take = scenario_take(scenario, 40)
    u = readings_of(take) if form == "readings" else None
    layout = layout_for_take(take, u)
    assert layout.form == form and layout.time_mode == mode
    if scenario == "wrong_ids":
        assert layout.extra_slots > 0  # wrong IDs collide with real readings of the same camera
    samples = take_samples(take, u, layout, 0, take.n_frames)
    assert samples.shape == (take.n_frames, layout.n_channels) == (take.n_frames, len(layout.channels()))
    obs, vals, dt = _rows(take, u)
    for k in range(take.n_frames):
        d = layout.decode(samples[k])
        assert d.frame == k and not d.problems
        rows = np.flatnonzero(obs.frame == k)
        want = sorted(zip(obs.camera[rows], obs.marker[rows], *vals[rows].T, dt[rows], strict=True))
        got = sorted(zip(d.camera, d.marker, *d.values.T, d.dt, strict=True))
        assert got == want  # bit-exact, duplicates included
        # the frame time plus the offset gives back the take's measurement time exactly
        t = layout.frame_time(k) + d.dt
        np.testing.assert_array_equal(np.sort(t), np.sort(obs.time[rows]))
    # the description rebuilds the same layout; a wrong channel list is named
    again = SourceLayout.from_description(layout.to_dict(), layout.channels())
    assert again.channels() == layout.channels() and again.to_dict() == layout.to_dict()
    chans = layout.channels()
    chans[1] = dict(chans[1], label="bogus")
    with pytest.raises(ValueError, match="channel 1 is 'bogus'"):
        SourceLayout.from_description(layout.to_dict(), chans)


def test_decode_flags_non_finite_and_bad_frame():
    take = scenario_take("optotrak_strobed", 3)
    u = readings_of(take)
    layout = layout_for_take(take, u)
    x = take_samples(take, u, layout, 0, 1)[0]
    seen = np.flatnonzero(np.isfinite(x[1 : 1 + layout.n_slots]))
    x[1 + seen[0]] = -np.inf
    d = layout.decode(x)
    assert d.problems == {"non-finite reading": 1} and len(d.camera) == len(seen) - 1
    x[0] = 2.5
    assert layout.decode(x).frame < -1  # not a frame number


@pytest.mark.crossimpl
@pytest.mark.parametrize(
    ("scenario", "form"), [("wrong_ids", "readings"), ("optotrak_strobed", "readings"), ("default", "planes")]
)
def test_frame_decoder_gives_the_offline_planes(scenario, form):
    """Sample → FrameSet (vectorised, all bodies at once) equals the take reader + BodyFrames, body by body."""
    take = scenario_take(scenario, 30, seed=3)
    u = readings_of(take) if form == "readings" else None
    obs = take.observations
    if u is not None:
        # the offline path reads raw readings through planes_from_readings (take_io.read_take)
        normal, offset, sigma = planes_from_readings(take.rig, obs.camera, u)
        obs = dataclasses.replace(obs, normal=normal, offset=offset, sigma=sigma)
        take = dataclasses.replace(take, observations=obs)
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    sigmas = np.array([1e-4 * (j + 1) for j in range(len(take.bodies))])  # per body defaults
    dec = FrameDecoder(layout, take.bodies, sigmas, take.rig)
    offline = [BodyFrames(take, b, sigmas[j]) for j, b in enumerate(take.bodies)]
    n_planes = 0
    for k in range(take.n_frames):
        fs, bad = dec.planes(dec.decode(samples[k]), layout.frame_time(k))
        assert bad == 0
        row, again = unpack(pack(fs, k, 0, fs.n_bodies))  # what a shard worker receives
        assert row == k
        for j in range(len(take.bodies)):
            want, got, via_pipe = offline[j][k], fs.body(j, k), again.body(j, k)
            assert (got.frame, got.time) == (want.frame, want.time)
            key_w = np.lexsort((want.offsets, want.markers, want.cameras))
            key_g = np.lexsort((got.offsets, got.markers, got.cameras))
            # copies and the same IEEE operations in both paths: exact
            for name in ("points", "sigmas", "cameras", "markers", "times"):
                np.testing.assert_array_equal(getattr(got, name)[key_g], getattr(want, name)[key_w], err_msg=name)
            # the pipe is a copy of the float64 buffer: exact
            for name in ("normals", "offsets", "points", "sigmas", "cameras", "markers", "times"):
                np.testing.assert_array_equal(getattr(via_pipe, name), getattr(got, name), err_msg=name)
            if form == "planes":  # the planes form copies the source's (n, d): exact
                np.testing.assert_array_equal(got.normals[key_g], want.normals[key_w])
                np.testing.assert_array_equal(got.offsets[key_g], want.offsets[key_w])
            else:  # readings: the compiled pass against plane_of's BLAS products (also batch-dependent summation)
                assert_close(got.normals[key_g], want.normals[key_w], atol=NORMAL_ATOL, what="normals")
                atol = _offset_atol(take.rig, got.cameras[key_g])
                assert_close(got.offsets[key_g], want.offsets[key_w], atol=atol, what="offsets")
            n_planes += got.n
    assert n_planes > 5 * take.n_frames  # the comparison saw planes


@pytest.mark.crossimpl
def test_compiled_readings_pass_equals_the_numpy_path():
    """The readings form's compiled pass (the live default) gives the numpy path's FrameSet (the same planes,
    in the same order; normals and offsets to rounding), with readings of cameras not in the rig, markers on no
    body and non-finite readings mixed in."""
    from graphmocap.live.layout import DecodedFrame

    take = scenario_take("wrong_ids", 20, seed=5)
    u = readings_of(take)
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    sigmas = np.array([1e-4 * (j + 1) for j in range(len(take.bodies))])
    fast = FrameDecoder(layout, take.bodies, sigmas, take.rig)
    slow = FrameDecoder(layout, take.bodies, sigmas, take.rig)
    slow._compiled = None  # the numpy path
    rng = np.random.default_rng(11)
    for k in range(take.n_frames):
        d = fast.decode(samples[k])
        m = 6  # hostile extras: unknown camera, unknown marker, ±inf and NaN readings
        cam = np.r_[d.camera, 10**6, rng.choice(take.rig.ids, m - 1)]
        ids = np.concatenate([b.marker_ids for b in take.bodies])
        mark = np.r_[d.marker, rng.choice(ids, 1), 10**7, rng.choice(ids, m - 2)]
        vals = np.r_[d.values[:, 0], rng.uniform(0, 2048, 2), np.inf, -np.inf, np.nan, 1e300]
        dt = np.r_[d.dt, np.zeros(m)]
        d2 = DecodedFrame(d.frame, cam, mark, vals[:, None], dt)
        for dec in (d, d2):
            a, bad_a = fast.planes(dec, layout.frame_time(k))
            b, bad_b = slow.planes(dec, layout.frame_time(k))
            assert bad_a == bad_b
            # grouping, copies, min/max clips and one IEEE addition (times): exact
            for name in ("bounds", "points", "sigmas", "times", "cameras", "markers"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            assert_close(a.normals, b.normals, atol=NORMAL_ATOL, what=f"frame {k} normals")
            assert_close(a.offsets, b.offsets, atol=_offset_atol(take.rig, b.cameras), what=f"frame {k} offsets")
            assert a.time == b.time


def test_decoder_applies_the_plane_sigma_scale_as_offline():
    """A numeric ``plane_sigma_scale`` per body scales the decoded sigmas exactly as ``BodyFrames.with_sigma_scale``
    (compiled and numpy paths), and ``live_configs`` carries an offline run's estimate through ``--q-from``."""
    take = scenario_take("default", 20, seed=2)
    u = readings_of(take)
    normal, offset, sigma = planes_from_readings(take.rig, take.observations.camera, u)
    take = dataclasses.replace(
        take, observations=dataclasses.replace(take.observations, normal=normal, offset=offset, sigma=sigma)
    )
    layout = layout_for_take(take, u)
    samples = take_samples(take, u, layout, 0, take.n_frames)
    n_b = len(take.bodies)
    defaults, scale = np.full(n_b, 1e-4), np.linspace(1e-8, 3.0, n_b)  # down to the 1e-15 floor
    fast = FrameDecoder(layout, take.bodies, defaults, take.rig, sigma_scale=scale)
    slow = FrameDecoder(layout, take.bodies, defaults, take.rig, sigma_scale=scale)
    slow._compiled = None
    offline = [BodyFrames(take, b, 1e-4).with_sigma_scale(scale[j]) for j, b in enumerate(take.bodies)]
    for k in range(take.n_frames):
        a, _ = fast.planes(fast.decode(samples[k]), layout.frame_time(k))
        b, _ = slow.planes(slow.decode(samples[k]), layout.frame_time(k))
        np.testing.assert_array_equal(a.sigmas, b.sigmas)  # one multiply and min/max clips in both: exact
        for j in range(n_b):
            want, got = offline[j][k], a.body(j, k)
            np.testing.assert_array_equal(np.sort(got.sigmas), np.sort(want.sigmas))
    with pytest.raises(ValueError, match="plane_sigma_scale"):
        FrameDecoder(layout, take.bodies, defaults, take.rig, sigma_scale=np.zeros(n_b))


def test_live_configs_take_the_offline_noise_scale(tmp_path):
    import json

    from graphmocap.cli.live import live_configs
    from graphmocap.sim import offset_marker_ids, plate_6

    bodies = tuple(
        type(b)(f"plate{k}", b.marker_ids, b.points) for k, b in enumerate(offset_marker_ids([plate_6()] * 3))
    )
    info = {"q": {b.name: [0.3, 0.02] for b in bodies}, "plane_sigma_scale": {bodies[0].name: 1e-7}}
    (tmp_path / "result.json").write_text(json.dumps({"info": info}))
    cfgs, _ = live_configs({}, bodies, None, str(tmp_path), config_given=False)
    assert cfgs[bodies[0].name].plane_sigma_scale == 1e-7  # the default settings say auto: the estimate
    assert all(cfgs[b.name].plane_sigma_scale == "auto" for b in bodies[1:])  # none recorded: declared noise
    assert cfgs[bodies[0].name].q_rotation == 0.3
    fixed, _ = live_configs({"smoother": {"plane_sigma_scale": 2.0}}, bodies, None, str(tmp_path), config_given=True)
    assert fixed[bodies[0].name].plane_sigma_scale == 2.0  # a number in the settings wins


@pytest.mark.crossimpl
def test_rig_planes_match_planes_from_readings():
    rig = ring_rig(3)
    rng = np.random.default_rng(7)
    camera = rng.choice(rig.ids, 5000)
    u = rng.uniform(0, 2048, 5000)
    nominal = {int(rig.ids[0]): 2.0}
    want = planes_from_readings(rig, camera, u, nominal)
    geo = RigPlanes(rig, nominal)
    index = geo.index(camera)
    got = geo.planes(index, u)
    # stacked matmul (RigPlanes) against BLAS gemm (plane_of): to rounding
    assert_close(got[0], want[0], atol=NORMAL_ATOL, what="normals")
    assert_close(got[1], want[1], atol=_offset_atol(rig, camera), what="offsets")
    np.testing.assert_array_equal(got[2], want[2])  # sigmas: the same expression per camera
    assert geo.index(np.array([10**6, int(rig.ids[-1])])).tolist() == [-1, len(rig) - 1]


def test_default_workers_and_body_split():
    from graphmocap.live.shards import default_workers, split_bodies

    # one process up to 4 bodies; then one worker per 4 bodies, never more than the cores or the bodies
    assert [default_workers(n, cores=2) for n in (1, 4, 5, 10, 40)] == [1, 1, 2, 2, 2]
    assert [default_workers(n, cores=16) for n in (4, 5, 9, 10, 40)] == [1, 2, 3, 3, 10]
    assert default_workers(10, cores=1) == 1
    for n, w in ((10, 3), (3, 2), (7, 7), (5, 2)):
        parts = split_bodies(n, w)
        sizes = [b - a for a, b in parts]
        assert len(parts) == w and parts[0][0] == 0 and parts[-1][1] == n
        assert all(p[1] == q[0] for p, q in zip(parts, parts[1:], strict=False)) and max(sizes) - min(sizes) <= 1


@pytest.mark.crossimpl
@pytest.mark.parametrize(
    ("scenario", "mode"), [("default", "none"), ("optotrak_strobed", "marker"), ("default", "slot")]
)
def test_compiled_decode_equals_the_numpy_path(scenario, mode):
    """The compiled decode of the readings form (no extra slots) gives the numpy path's readings and problems,
    also with non-finite values and time offsets in the sample; the compiled pack gives numpy's bytes."""
    from graphmocap.live.decode import _pack_numpy

    take = scenario_take(scenario, 30)
    u = readings_of(take)
    layout = layout_for_take(take, u)
    rng = np.random.default_rng(7)
    if mode == "slot":  # one time channel per slot: random offsets
        layout = dataclasses.replace(layout, time_mode="slot")
    assert layout.time_mode == mode and layout.extra_slots == 0 and layout.values_per_slot == 1
    decoder = FrameDecoder(layout, take.bodies, np.full(len(take.bodies), 1e-4), take.rig)
    samples = take_samples(take, u, layout, 0, take.n_frames) if mode != "slot" else None
    problems = 0
    for k in range(take.n_frames):
        if samples is not None:
            x = samples[k].copy()
        else:
            x = np.full(layout.n_channels, np.nan)
            x[0] = k
            x[1 : 1 + layout.n_slots] = np.where(
                rng.random(layout.n_slots) < 0.5, rng.normal(0, 500, layout.n_slots), np.nan
            )
            x[1 + layout.n_slots :] = rng.uniform(0, 1e-3, layout.n_slots)
        seen = np.flatnonzero(~np.isnan(x[1 : 1 + layout.n_slots])) + 1
        if k % 3 == 0 and seen.size >= 2:  # non-finite readings (and, with time channels, a NaN offset)
            x[rng.choice(seen, 2, replace=False)] = [np.inf, -np.inf]
            if mode != "none":
                x[1 + layout.n_slots + rng.integers(layout.n_channels - 1 - layout.n_slots)] = np.nan
        fast = layout.decode(x)
        ref = layout._decode_numpy(x, fast.frame, decoder.known_cameras)
        for name in ("camera", "marker", "values", "dt"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
        assert fast.frame == ref.frame == k and fast.problems == ref.problems
        problems += sum(fast.problems.values())
        fs, _ = decoder.planes(fast, layout.frame_time(k))
        for b0, b1 in ((0, len(take.bodies)), (0, 1)):
            assert pack(fs, k, b0, b1) == _pack_numpy(fs, k, b0, b1)
    assert problems >= 10  # the injected values were seen as problems (the comparison covered them)
    # a wrong channel count never reaches the compiled pass (it would read past the sample): numpy's outcome
    short = np.full(layout.n_channels - 3, np.nan)
    short[0] = 5.0

    def outcome(decode):
        try:
            d = decode()
        except (ValueError, IndexError) as exc:
            return type(exc)
        return d.frame, d.camera.tolist(), d.problems

    assert outcome(lambda: layout.decode(short)) == outcome(
        lambda: layout._decode_numpy(short, 5, decoder.known_cameras)
    )
