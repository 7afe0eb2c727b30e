# Synthetic recordings without sensor noise: for checking later stages against exact depth.
synth:
  noise:
    enabled: false
  color_noise_sigma: 0.0
