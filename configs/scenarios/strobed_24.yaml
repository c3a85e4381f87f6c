# Sequentially strobed markers in a 24-camera lab at 300 Hz: marker j of the 6-marker plate is measured
# at t + j*dt/6, so every frame's planes come from six different poses (the LEDs flash one at a time, as
# in active-marker systems). No dropouts, no wrong IDs: the strobe timing is the only difficulty.
name: strobed_24
rig: rigs/ring_24.yaml
bodies: bodies/plate_6.yaml
rate_hz: 300
duration_s: 10            # 3000 frames
seed: 22
wrong_id_rate: 0.0
strobe: true
motion:
  type: synthetic
  params:
    amplitude_m: [0.4, 0.4, 0.25]
    freq_hz: [0.08, 0.35]
    spin_turns_per_s: [0.5, 0.2]
    wobble_deg: 30
    wobble_hz: 0.3
