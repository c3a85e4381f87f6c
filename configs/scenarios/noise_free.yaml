# Noise-free readings (noise_px 0): every true marker lies on its planes to rounding error.
# The reported plane sigma still assumes 0.1 px so that solvers get finite weights.
name: noise_free
rig: rigs/document_40.yaml
bodies: bodies/plate_6.yaml
rate_hz: 300
duration_s: 5
seed: 3
noise_px: 0.0
sigma_px: 0.1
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
