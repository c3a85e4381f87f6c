"""Play a take out as an LSL source stream at its real timing (the stand-in for the capture hardware)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from graphmocap.core.model import Take
from graphmocap.live.layout import END_OF_TAKE, layout_for_take, take_samples
from graphmocap.live.lsl import import_pylsl, rig_text, source_info

__all__ = ["replay"]


def replay(
    take: Take,
    readings: np.ndarray | None,
    *,
    name: str = "graphmocap-source",
    source_id: str | None = None,
    speed: float = 1.0,
    loop: bool = False,
    start_frame: int = 0,
    stop_frame: int | None = None,
    hold: bool = False,
    wait_s: float = 0.0,
    nominal_range_m: dict[int, float] | None = None,
    buffer_s: float = 30.0,
    stop: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
) -> dict:
    """Stream ``take`` one sample per frame: frame ``k`` at ``t0 + (k − start_frame) / (rate_hz · speed)``.

    Parameters
    ----------
    take, readings : the take and (raw-readings takes) its readings ``u`` (px), else None (planes form)
    name, source_id : LSL stream name and source_id (default ``source_id`` = ``name``)
    speed : playback speed factor (2 = twice as fast; the frame counter and tracker times are unchanged)
    loop : start over after the last frame, the frame counter continuing (``k + n·n_frames``)
    start_frame : first frame to send (a source that comes back mid-take)
    stop_frame : send frames before this one only (default: the whole take)
    hold : after the last frame keep the stream open, sending nothing, until ``stop`` (a source that goes
        quiet); no end-of-take sample
    wait_s : wait up to this long for a consumer before the first frame
    nominal_range_m : per-camera range behind raw-reading sigmas (from ``rig.yaml``), for the description
    buffer_s : the outlet keeps at most this many seconds for a slow consumer
    stop : set it to end the stream early (an end-of-take sample is still sent)
    on_ready : called with a one-line description once the outlet exists

    Returns
    -------
    dict with ``frames_sent``, ``seconds`` (wall time of the playback), ``cpu_s`` (this process's CPU time
    during it) and ``push_late_ms_p50/p99/max`` (how long after its stamp each sample was pushed: the
    scheduling delay of this process).

    Notes
    -----
    Each sample is stamped with its scheduled time (``pylsl.local_clock`` base): the measurement time
    of the frame. After the last frame (without ``loop``) one sample with frame ``-1`` ends the take.
    """
    pylsl = import_pylsl()
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"--speed must be positive, got {speed}")
    n = take.n_frames if stop_frame is None else min(int(stop_frame), take.n_frames)
    if not 0 <= start_frame < max(n, 1):
        raise ValueError(f"--start-frame {start_frame} is outside the frames to send (0 .. {n - 1})")
    layout = layout_for_take(take, readings)
    rig_yaml = rig_text(take.rig, nominal_range_m) if take.rig is not None else None
    info = source_info(layout, name, source_id or name, rig_yaml)
    outlet = pylsl.StreamOutlet(info, 0, max(1, int(np.ceil(buffer_s))))
    if on_ready is not None:
        on_ready(
            f"replay: {name!r} ({layout.form}, {layout.n_channels} channels, {take.rate_hz:g} Hz x {speed:g}, "
            f"frames {start_frame}..{n - 1}{', looping' if loop else ''})"
        )
    stop = stop or threading.Event()
    if wait_s > 0:
        outlet.wait_for_consumers(wait_s)
    period = 1.0 / (take.rate_hz * speed)
    # frames encoded at a time: ~0.1 s, so that encoding the next block (a few ms) delays no sample much
    block = max(1, int(round(take.rate_hz / 10)))
    t0 = pylsl.local_clock()
    wall0, cpu0 = time.monotonic(), time.process_time()
    sent = 0
    k = start_frame
    offset = 0  # frame counter of take frame k is k + offset (looping continues the counter)
    cache = (None, None)
    late = np.zeros(max(n, 1))  # push time − stamp of each sample (s), the first lap
    try:
        while not stop.is_set() and n:
            if k >= n:
                if not loop:
                    break
                k, offset = 0, offset + n
            a = (k // block) * block
            if cache[0] != (a, offset):
                cache = ((a, offset), take_samples(take, readings, layout, a, min(a + block, n), offset))
            due_end = k + int(np.floor((pylsl.local_clock() - t0) / period)) - sent + 1
            stop_at = min(due_end, a + block, n)
            if stop_at <= k:
                next_due = t0 + sent * period
                stop.wait(min(max(next_due - pylsl.local_clock(), 0.0), 0.05))
                continue
            stamps = [t0 + (sent + j) * period for j in range(stop_at - k)]
            outlet.push_chunk(cache[1][k - a : stop_at - a], stamps)
            if sent + stop_at - k <= late.size:
                late[sent : sent + stop_at - k] = pylsl.local_clock() - np.array(stamps)
            sent += stop_at - k
            k = stop_at
        if hold:
            stop.wait()
            return _summary(sent, time.monotonic() - wall0, time.process_time() - cpu0, late)
        end = np.full(layout.n_channels, np.nan)
        end[0] = END_OF_TAKE
        outlet.push_sample(end, t0 + sent * period)
        time.sleep(1.0)  # let the last samples leave before the outlet goes (a lost inlet drops its buffer)
    finally:
        del outlet
    return _summary(sent, time.monotonic() - wall0, time.process_time() - cpu0, late)


def _summary(sent: int, seconds: float, cpu_s: float, late: np.ndarray) -> dict:
    x = late[: min(sent, late.size)] * 1e3
    p50, p99, mx = (np.percentile(x, 50), np.percentile(x, 99), x.max()) if x.size else (np.nan,) * 3
    return {
        "frames_sent": sent,
        "seconds": seconds,
        "cpu_s": cpu_s,
        "push_late_ms_p50": float(p50),
        "push_late_ms_p99": float(p99),
        "push_late_ms_max": float(mx),
    }
