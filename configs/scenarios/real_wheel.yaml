# Real wheelchair-wheel rotation (120 Hz): SWL:Marker1-4 on the wheel, from rest into a sprint
# (file frames 1500-2170: about six full turns). The chair's forward travel (~10 m) is removed with a
# 1 s moving average, as if the chair were on a roller; the wheel's real rotation is kept.
name: real_wheel
rig: rigs/document_40.yaml
seed: 12
wrong_id_rate: 0.0
strobe: false
motion:
  type: c3d
  params:
    file: kinematics_basket_sprint.c3d
    clusters:
      - {name: wheel, labels: "SWL:*"}
    frames: [1500, 2170]
    gaps: true
    placement: {center: [0.0, 0.0, 1.0], up_axis: z, detrend_s: 1.0}
    smooth_hz: 12          # low-pass the fitted motion: the recording's marker jitter is not motion
