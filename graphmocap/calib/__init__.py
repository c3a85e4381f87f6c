"""Calibration of linear cameras: DLT and paired fits of projective sensors (:mod:`.dlt`, :mod:`.paired`) and
self-calibration by bundle adjustment over a take (:mod:`.bundle`). Pure: no file I/O."""
