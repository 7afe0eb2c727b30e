# `make demo`: a short synthetic recording at 2 m, the hard long-range case.
synth:
  frames: 30
  distance_m: 2.0
  seed: 7
