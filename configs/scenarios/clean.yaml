# Clean take for accuracy / CRLB checks: no dropouts, no occlusion, no wrong IDs; the plate stays
# inside every camera's field of view, so every frame carries 6 markers x 40 cameras = 240 planes.
name: clean
rig: rigs/document_40.yaml
bodies: bodies/plate_6.yaml
rate_hz: 300
duration_s: 10
seed: 2
wrong_id_rate: 0.0
strobe: false
motion:
  type: synthetic
  params:
    amplitude_m: [0.4, 0.4, 0.25]
    freq_hz: [0.08, 0.35]
    spin_turns_per_s: [0.25, 0.1]
    wobble_deg: 30
    wobble_hz: 0.3
