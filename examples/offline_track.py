"""Offline: simulate a short take, write and read it back, track it with every method, evaluate.

Run from anywhere: ``python examples/offline_track.py`` (writes ``quick-take/`` and ``quick-batch/``
in the current directory). Everything is SI: metres, seconds, radians.
"""

from pathlib import Path

from graphmocap.io.results import write_result
from graphmocap.io.scenario import simulate_scenario_file
from graphmocap.io.take_io import read_take, write_take
from graphmocap.tools.evaluate import evaluate_result
from graphmocap.tools.track import run_method

scenario = Path(__file__).with_name("quick.yaml")  # 0.5 s at 300 Hz, 12 linear cameras, one 6-marker plate
write_take(simulate_scenario_file(scenario), "quick-take")  # a take folder, as `graphmocap simulate` writes
take = read_take("quick-take")  # validated; a bad file raises with `file:line: message`
for method in ("baseline", "fixed-lag", "batch"):
    result = run_method(take, method)  # TrackResult: one BodyTrack per body
    track = result.tracks["plate"]  # position (F, 3) m, quat (F, 4) [x, y, z, w], status (F,), ...
    stats = evaluate_result(result, take.truth, take)["bodies"]["plate"]
    print(f"{method:10s} {len(track.status)} frames, translation RMSE {stats['rmse_translation_mm']:.4f} mm")
write_result(result, "quick-batch", take)  # the result folder `graphmocap track --out` writes
