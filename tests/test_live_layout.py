"""The source stream layout (pure numpy, no LSL): every reading of a take survives encode → decode."""

from __future__ import annotations

import numpy as np
import pytest
from _live import readings_of, scenario_take

from graphmocap.live.layout import SourceLayout, layout_for_take, take_samples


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
