"""Live, one frame at a time: a `FixedLagTracker` fed the planes of one body as they arrive.

Run from anywhere: ``python examples/live_push.py``. The planes come from a simulated half-second take
here; in a real system each frame's planes come from your driver (or `graphmocap live` does all of
this from a Lab Streaming Layer stream). ``auto`` motion-prior numbers need a whole take, so a live
tracker takes numbers: estimate ``q`` once on a calibration take (``result.info["q"]`` of an offline run).
"""

from pathlib import Path

import numpy as np

from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag import FixedLagTracker
from graphmocap.engine.frames import BodyFrames, FramePlanes
from graphmocap.io.scenario import simulate_scenario_file

take = simulate_scenario_file(Path(__file__).with_name("quick.yaml"))
frames = BodyFrames(take, take.body("plate"))  # per-frame views of the plate's planes
cfg = SmootherConfig(q_rotation=0.5, q_translation=0.05, lag_s=0.1)  # PSDs (rad/s²)²/Hz, (m/s²)²/Hz; lag s
tracker = FixedLagTracker(cfg, rate_hz=take.rate_hz)
lagged = {}
for k in range(len(frames)):
    p = frames[k]  # FramePlanes: normals (N, 3), offsets (N,) m, body points (N, 3) m, sigmas (N,) m, ...
    fp = FramePlanes(k, p.time, p.normals, p.offsets, p.points, p.sigmas, p.cameras, p.markers, p.times)
    est = tracker.push(fp)  # est.pose: zero-latency gtsam.Pose3 (body → world), est.status: solved/predicted
    if est.lagged_frame is not None:  # the frame leaving the 0.1 s window, smoothed, with its 6×6 covariance
        lagged[est.lagged_frame] = est.lagged_pose.translation()
for frame, pose, _cov in tracker.flush():  # end of take: the frames still in the window
    lagged[frame] = pose.translation()
error_m = [np.linalg.norm(lagged[k] - take.truth["plate"][k, :3]) for k in sorted(lagged)]  # |t̂ − t| (m)
print(f"{len(lagged)} frames smoothed, translation RMSE {np.sqrt(np.mean(np.square(error_m))) * 1e3:.4f} mm")
