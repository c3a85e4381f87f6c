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
