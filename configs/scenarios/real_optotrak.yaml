# Real Optotrak recording (wheelchair racing, 70 Hz, 700 frames): the 3-marker head cluster seen by
# the Optotrak-like bar with sequential strobing, as the real system measures.
name: real_optotrak
rig: rigs/optotrak_bar.yaml
seed: 13
wrong_id_rate: 0.0
strobe: true
motion:
  type: c3d
  params:
    file: kinematics_racing_full.c3d
    clusters:
      - {name: head, labels: "Head*"}
    gaps: true
    placement: {center: [0.0, 2.5, 1.0], up_axis: y}
    smooth_hz: 12          # low-pass the fitted motion: the recording's marker jitter is not motion
