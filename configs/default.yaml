# The built-in defaults (recon/config.py), spelled out for the keys people change most.
# Every key here mirrors a field of the config dataclasses; unknown keys are an error.
model:
  ict_dir: ""          # empty: $FACERECON_ICT_DIR; a git clone folder or GitHub's zip
  n_identity: 50       # identity modes the tracker uses (the paper: 50)
synth:
  frames: 100
  distance_m: 2.0
  seed: 0
tracker:
  landmarks: mediapipe # or regressor (the paper's, trained on renders of the model)
  evidence: mesh       # a frame is tracked only where the face mesh sees a face (none: off)
  min_presence: 0.5    # ... with at least this face presence (0-1)
  max_evidence_nme_pct: 15.0  # ... and its own landmarks within this NME (%) of the fit
  second_pass: true    # track twice, the second time with the first pass's final identity (false: once)
depth_filter:
  enabled: true        # face-prior depth recovery (eq. 14-16); false fuses the raw depth
  lambda_d: 1.0        # weight of the raw depth
  lambda_f: 10.0       # weight of the face prior V
  iterations: 10
  prior_correction_sigma_px: 4.0   # 0: the paper's plain V
fusion:
  enabled: true
  neutralise: true     # fuse expression-neutralised depth (false: rigid fusion)
  neutralise_max_mm: 2.0  # points the tracked expression moves farther are left out (0: none)
  prior_correction_sigma_px: 1.0   # the fused depth's prior correction (negative: as depth_filtered/)
  region: face         # face: the face area (forehead to chin, ear to ear); head: all of it
  voxel_size_m: 0.002
  trunc_voxels: 4.0
mesh:
  enabled: true
  taubin_steps: 10
  target_faces: 0      # quadric decimation target (0: keep all)
  max_hole_edges: 30
export:
  depth_png: true      # OUT/depth_filtered/*.png, uint16 mm
  rig: true            # OUT/rig.glb + OUT/animation.csv
  report: true         # OUT/report.html
