# Default demo: the document's 40-camera rig, a 6-marker plate turning through full turns,
# LED emission cone (markers facing away are hidden), no wrong IDs, a few short dropout bursts
# during which frames carry fewer than six planes (down to none).
name: default
rig: rigs/document_40.yaml
bodies: bodies/plate_6.yaml
rate_hz: 300
duration_s: 10            # 3000 frames
seed: 1
wrong_id_rate: 0.0
dropouts:
  bursts: 4
  length_s: [0.03, 0.15]
  max_planes: [0, 3, 5, 2]  # planes kept per frame in burst i (cycled)
strobe: false
occlusion:
  facing: {normals: z, max_angle_deg: 80}   # plate LEDs face the body +z side
motion:
  type: synthetic
  params:
    # center: rig volume centre when omitted
    amplitude_m: [0.4, 0.4, 0.25]
    freq_hz: [0.08, 0.35]
    spin_turns_per_s: [0.25, 0.1]   # 2.5 + 1 turns over 10 s
    wobble_deg: 30
    wobble_hz: 0.3
