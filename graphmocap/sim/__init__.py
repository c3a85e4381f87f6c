"""Everything that makes a take (pure numpy): rigs, bodies, true motions, visibility and faults → simulated takes.

Modules: :mod:`~graphmocap.sim.simulate` (the simulator), :mod:`~graphmocap.sim.scenario` (scenario dict →
take, the one builder behind ``simulate``, ``sweep`` and studies), :mod:`~graphmocap.sim.recorded` (rigid
cluster fits of recorded motion), :mod:`~graphmocap.sim.ring` (the benchmark and unit-test ring), rigs,
bodies, motion, visibility.
"""

from graphmocap.sim.bodies import ID_STRIDE, offset_marker_ids, plate_6, tool_4
from graphmocap.sim.motion import Motion, SampledMotion, SyntheticMotion, pose7, slerp
from graphmocap.sim.rigs import (
    camera_blocks,
    document_rig,
    look_at_rotation,
    optotrak_bar,
    rig_subset,
    rig_volume_center,
    ring_rig,
    with_noise,
)
from graphmocap.sim.simulate import simulate

__all__ = [
    "ID_STRIDE",
    "Motion",
    "SampledMotion",
    "SyntheticMotion",
    "camera_blocks",
    "document_rig",
    "look_at_rotation",
    "offset_marker_ids",
    "optotrak_bar",
    "plate_6",
    "pose7",
    "rig_subset",
    "rig_volume_center",
    "ring_rig",
    "simulate",
    "slerp",
    "tool_4",
    "with_noise",
]
