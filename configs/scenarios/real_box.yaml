# Real hand-held box (100 Hz, 580 frames): the 8 boite:* markers, the most rigid cluster recorded
# (sub-millimetre). Short real gaps become per-marker dropouts.
name: real_box
rig: rigs/document_40.yaml
seed: 14
wrong_id_rate: 0.0
strobe: false
motion:
  type: c3d
  params:
    file: markers_analogs.c3d
    clusters:
      - {name: box, labels: "boite:*"}
    gaps: true
    placement: {center: [0.0, 0.0, 1.0], up_axis: z}
    smooth_hz: 12          # low-pass the fitted motion: the recording's marker jitter is not motion
