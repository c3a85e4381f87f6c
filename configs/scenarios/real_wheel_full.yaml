# Real wheelchair-wheel rotation over the whole basket-sprint recording (120 Hz, 3678 frames): the
# SWL:Marker1-4 wheel cluster, up to ~1100 deg/s, seen by a 24-camera lab. The recording's real gaps
# (the markers are seen only on part of every turn) become per-marker dropouts, so the frames right
# after a gap are often fixed by three markers. The chair's forward travel is removed with a 1 s moving
# average, as if the chair were on a roller; the wheel's real rotation is kept.
name: real_wheel_full
rig: rigs/ring_24.yaml
seed: 15
wrong_id_rate: 0.0
strobe: false
motion:
  type: c3d
  params:
    file: kinematics_basket_sprint.c3d
    clusters:
      - {name: wheel, labels: "SWL:*"}
    gaps: true
    placement: {center: [0.0, 0.0, 1.0], up_axis: z, detrend_s: 1.0}
    smooth_hz: 12          # low-pass the fitted motion: the recording's marker jitter is not motion
