# The built-in defaults (recon/config.py), spelled out for the keys people change most.
# Every key here mirrors a field of the config dataclasses; unknown keys are an error.
model:
  ict_dir: ""          # empty: $FACERECON_ICT_DIR; a git clone folder or GitHub's zip
  n_identity: 50       # identity modes the tracker uses (the paper: 50)
synth:
  frames: 100
  distance_m: 2.0
  seed: 0
