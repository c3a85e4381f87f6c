# Real walking (OptiTrack, 160 Hz, 3361 frames): the knee cluster and the foot cluster as two bodies.
# The recording's gaps are per-marker dropouts; the recorded Foot_Marker3 / Foot_Marker5 label swap
# in frame 1952 becomes wrong IDs (the truth is fitted with the swap undone).
name: real_walking_knee
rig: rigs/document_40.yaml
seed: 11
wrong_id_rate: 0.0
strobe: false
motion:
  type: c3d
  params:
    file: walkingOptiTrack.c3d
    clusters:
      - {name: knee, labels: "Knee_Marker*"}
      - {name: foot, labels: "Foot_Marker*"}
    gaps: true
    label_swaps:
      - {frame: 1952, a: Foot_Marker3, b: Foot_Marker5}
    placement: {center: [0.0, 0.0, 1.0], up_axis: z}   # this export is z-up (the walker moves in x-y)
    smooth_hz: 12          # low-pass the fitted motion: the recording's marker jitter is not motion
