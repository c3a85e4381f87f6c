# A half-second take for the documentation's examples (and its tests): the 12-camera ring, the
# 6-marker plate, smooth synthetic motion, no faults. Names resolve against the shipped configs/.
name: quick
rig: rigs/ring_12.yaml
bodies: bodies/plate_6.yaml
rate_hz: 300
duration_s: 0.5
seed: 1
wrong_id_rate: 0.0
strobe: false
motion:
  type: synthetic
