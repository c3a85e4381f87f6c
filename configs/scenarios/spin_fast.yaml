# The hard case of real motion, with known truth everywhere: a 4-marker tool spinning at 3 turns/s
# (1080 deg/s) in a 24-camera lab at 120 Hz. Each LED emits in a 70 deg cone facing out from the tool's
# centre, so each marker is seen only on part of every turn; dropout bursts of 5-40 frames leave frames
# with at most a few planes (down to none), and spans hiding one marker from every camera make frames
# (often the first after a gap) that only three markers fix.
name: spin_fast
rig: rigs/ring_24.yaml
bodies: bodies/tool_4.yaml
rate_hz: 120
duration_s: 20            # 2400 frames
seed: 21
wrong_id_rate: 0.0
strobe: false
dropouts:
  bursts: 16
  length_s: [0.042, 0.333]  # 5-40 frames
  max_planes: [0, 3, 5, 2]  # planes kept per frame in burst i (cycled)
occlusion:
  facing: {normals: radial, max_angle_deg: 70}
  spans: {per_marker_per_s: 0.3, length_s: [0.05, 0.3], camera_fraction: 1.0}
motion:
  type: synthetic
  params:
    amplitude_m: [0.3, 0.3, 0.2]
    freq_hz: [0.1, 0.4]
    spin_turns_per_s: [3.0]   # 1080 deg/s about one axis
    wobble_deg: 20
    wobble_hz: 0.5
