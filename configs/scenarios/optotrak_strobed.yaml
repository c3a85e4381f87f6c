# Optotrak-like bar (3 linear cameras) watching a 4-marker tool with sequential strobing:
# marker j of M is measured at t + j*dt/M, so the planes of one frame come from M different poses.
name: optotrak_strobed
rig: rigs/optotrak_bar.yaml
bodies: bodies/tool_4.yaml
rate_hz: 100
duration_s: 10
seed: 4
wrong_id_rate: 0.0
strobe: true
motion:
  type: synthetic
  params:
    # center: the bar's volume centre (0, 2.5, 1) m when omitted
    amplitude_m: [0.3, 0.2, 0.2]
    freq_hz: [0.08, 0.35]
    spin_turns_per_s: [0.2, 0.08]
    wobble_deg: 30
    wobble_hz: 0.3
