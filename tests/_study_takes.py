"""Small simulated takes for the study tests and benchmark, written as take folders."""

from __future__ import annotations

from pathlib import Path

from graphmocap.core.model import Take
from graphmocap.io.scenario import load_scenario, simulate_scenario
from graphmocap.io.take_io import write_take

__all__ = ["simulated_take", "write_study"]


def simulated_take(frames: int, seed: int, bodies=("bodies/plate_6.yaml",), rig="rigs/ring_12.yaml", **over) -> Take:
    """A take of the default scenario shortened to ``frames`` frames on the 12-camera ring."""
    sc = load_scenario("scenarios/default.yaml")
    sc.update(rig=rig, bodies=list(bodies), duration_s=frames / sc["rate_hz"], **over)
    return simulate_scenario(sc, seed=seed)


def write_study(root: Path, frames: int = 200) -> dict[str, str]:
    """Six takes in nested folders (planes and readings forms, a corrupt one, an empty one).

    Returns take (relative path) → what it is.
    """
    kinds = {}
    two = ("bodies/plate_6.yaml", "bodies/tool_4.yaml")
    write_take(simulated_take(frames, 1, bodies=two), root / "lab_a" / "s01" / "walk")
    kinds["lab_a/s01/walk"] = "planes, two bodies"
    t = simulated_take(frames, 2)
    write_take(t, root / "lab_a" / "s02" / "raw", readings=t.observations.reading)  # as the simulator recorded them
    kinds["lab_a/s02/raw"] = "readings, one body"
    write_take(simulated_take(frames, 3, wrong_id_rate=0.02), root / "lab_b" / "deep" / "er" / "ids")
    kinds["lab_b/deep/er/ids"] = "planes, wrong IDs"
    t = simulated_take(frames, 4, bodies=two)
    write_take(t, root / "lab_b" / "raw2", readings=t.observations.reading)  # the readings the simulator recorded
    kinds["lab_b/raw2"] = "readings, two bodies"
    bad = root / "lab_b" / "corrupt"
    write_take(simulated_take(frames, 5), bad)
    lines = (bad / "observations.csv").read_text().splitlines()
    lines[7] = lines[7].replace(",", ";", 2)  # a malformed line: the reader must name it
    (bad / "observations.csv").write_text("\n".join(lines) + "\n")
    kinds["lab_b/corrupt"] = "corrupt observations.csv"
    empty = root / "empty"
    write_take(simulated_take(frames, 6), empty)
    header = (empty / "observations.csv").read_text().splitlines()[0]
    (empty / "observations.csv").write_text(header + "\n")
    kinds["empty"] = "no observations"
    return kinds
