# `make demo` when ICT-FaceKit could not be fetched (offline): the same short recording at 2 m of
# the PROCEDURAL stand-in head. MediaPipe's face mesh sees no face in it, so it is tracked by the
# paper's regressor, trained on the stand-in in about a minute (a small training set: the
# figures are not meaningful; the demo shows that every stage runs).
synth:
  frames: 30
  distance_m: 2.0
  seed: 7
tracker:
  landmarks: regressor
  evidence: none
regressor:
  n_subjects: 12
  images_per_subject: 10
  stages: 4
  n_features: 150
  n_trees: 4
recording:
  check_depth_scale: false  # the stand-in is no face to the depth-unit check either
