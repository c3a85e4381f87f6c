# Solver settings used by `graphmocap track/compare/demo` unless --config names another file.
# Units: SI (m, s, rad). Every key is optional; omitted keys take the documented defaults.
baseline: {}
smoother:
  lag_s: 0.1              # fixed-lag window (s)
  q_rotation: auto        # WNOA PSD of angular acceleration, (rad/s^2)^2/Hz, or auto (estimated per body)
  q_translation: auto     # WNOA PSD of linear acceleration, (m/s^2)^2/Hz, or auto
  kernel: cauchy          # robust kernel on each plane: none|huber|cauchy|tukey|geman_mcclure
  kernel_param: 3.0       # kernel threshold in plane sigmas
  covariance: true        # 6x6 marginal covariances of the output poses
points:                   # single markers (`track --points`, `live --points`; docs/points.md); overrides the keys above
  q: auto                 # WNOA PSD of the marker's acceleration, (m/s^2)^2/Hz, or auto (per marker; live needs a number)
  kernel: cauchy          # robust kernel on each plane: none|huber|cauchy|tukey|geman_mcclure
  kernel_param: 3.0       # kernel threshold in plane sigmas
  min_planes: 3           # accepted planes (that fix the point) for `solved`
  max_predicted_s: 0.5    # farther than this from a solved frame: `failed`
  max_predicted_std_m: 0.01  # a predicted frame with a larger std: `failed`
