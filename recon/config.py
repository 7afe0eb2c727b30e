"""Configuration dataclasses, one per stage.

Defaults live here and only here. YAML presets in ``configs/`` and command-line overrides are
applied on top by :mod:`pipeline.config`; unknown keys there are an error. Every field documents
its unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ModelConfig:
    """Which face model to load and how."""

    ict_dir: str = ""
    """ICT-FaceKit location: a ``git clone`` folder, GitHub's "Download ZIP" archive, or the
    ``FaceXModel`` folder itself. Empty: use the environment variable ``FACERECON_ICT_DIR``."""
    n_identity: int = 50
    """Identity PCA modes kept in the tracked model (the paper keeps 50)."""
    allow_procedural: bool = True
    """Fall back to the small procedural face model when no ICT-FaceKit is configured (the logs
    and outputs say so). False: a missing model is an error."""
    cache_dir: str = ""
    """Where the parsed model is cached as ``.npz``. Empty: ``FACERECON_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/facerecon``, else ``~/.cache/facerecon``."""


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera of the synthetic recordings (the paper's Kinect-class set-up)."""

    width: int = 640
    """Image width, pixels."""
    height: int = 480
    """Image height, pixels."""
    focal_px: float = 525.0
    """Focal length fx = fy, pixels."""


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Kinect v1 class depth noise (DESIGN.md "Synthetic benchmark")."""

    enabled: bool = True
    """False: write the noiseless rendered depth (for tests of later stages)."""
    baseline_m: float = 0.075
    """Projector-camera baseline of the structured-light sensor, metres."""
    disparity_step_px: float = 0.125
    """Disparity quantisation step, pixels (Kinect v1: 1/8 px)."""
    sigma_z0_m: float = 0.0012
    """Axial noise sigma_z(z) = sigma_z0 + sigma_z2 (z - z_offset)^2: constant term, metres."""
    sigma_z2_per_m: float = 0.0019
    """Axial noise quadratic coefficient, metres per square metre."""
    z_offset_m: float = 0.4
    """Axial noise model offset, metres (Nguyen et al. 2012)."""
    lateral_sigma_px: float = 0.5
    """Lateral jitter: standard deviation of the per-pixel sampling offset, pixels."""
    edge_jump_m: float = 0.03
    """A pixel next to a depth jump larger than this is an edge pixel, metres."""
    edge_dropout: float = 0.7
    """Probability that an edge pixel has no depth."""
    grazing_deg: float = 72.0
    """Surfaces seen more obliquely than this (angle between normal and view ray) lose depth,
    degrees; the drop-out probability ramps up over the last 10 degrees."""
    hole_fraction: float = 0.02
    """Fraction of the image covered by random round holes."""
    hole_radius_px: float = 3.0
    """Mean radius of a random hole, pixels."""
    min_depth_m: float = 0.4
    """Nearest measurable depth, metres."""
    max_depth_m: float = 4.5
    """Farthest measurable depth, metres."""


@dataclass(frozen=True)
class SynthConfig:
    """Synthetic RGBD recordings with ground truth (DESIGN.md "Synthetic benchmark")."""

    frames: int = 100
    """Number of frames."""
    fps: float = 30.0
    """Frame rate of the timestamps, frames per second."""
    distance_m: float = 2.0
    """Mean distance of the head centre from the camera, metres."""
    seed: int = 0
    """Random seed: the same seed gives the same recording."""
    n_identity: int = 100
    """Identity modes the subjects are drawn from (all 100 ICT modes; the tracker uses fewer)."""
    identity_sigma: float = 1.0
    """Standard deviation of the subject's identity weights (ICT modes are N(0, 1))."""
    max_yaw_deg: float = 45.0
    """Largest head yaw, degrees."""
    max_pitch_deg: float = 25.0
    """Largest head pitch, degrees."""
    max_roll_deg: float = 20.0
    """Largest head roll, degrees."""
    lateral_motion_m: float = 0.08
    """Largest sideways / vertical head excursion from the optical axis, metres."""
    depth_motion_m: float = 0.10
    """Largest excursion along the optical axis around distance_m, metres."""
    motion_period_s: float = 4.0
    """Typical period of the head and expression motion, seconds."""
    expressions_active: int = 6
    """Expression shapes that move in a recording (drawn per recording; ``expression_motion``
    "random")."""
    expression_motion: str = "random"
    """How the expression moves: "random" (``expressions_active`` shapes on smooth random
    curves, with blinks) or "performance" (what a person does: talking, held smiles, blinks of
    100-300 ms, brow raises and frowns; :func:`recon.synth.performance_expressions`)."""
    background_distance_m: float = 1.0
    """Distance of the background wall behind the head centre, metres."""
    color_noise_sigma: float = 3.0
    """Colour sensor noise standard deviation, 8-bit levels."""
    ambient: float = 0.35
    """Ambient light fraction of the Lambertian shading."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)


@dataclass(frozen=True)
class RecordingConfig:
    """How recordings are read."""

    tum_max_dt_s: float = 0.02
    """TUM RGB-D: largest colour-depth timestamp difference that still associates, seconds."""
    tum_depth_scale: float = 5000.0
    """TUM RGB-D depth PNG units per metre."""
    depth_scale: float = 1000.0
    """Project folder format: depth PNG units per metre (millimetres)."""
    check_depth_scale: bool = True
    """Before tracking, check the depth's unit against the face (``pipeline.checks``): a face
    whose eyes the depth puts far from 54-74 mm apart stops the run with a message naming the
    depth-scale setting."""
    frame_cache_mb: float = 512.0
    """Decoded frames ``facerecon run`` keeps in memory, megabytes (a 640 x 480 frame takes
    2.1 MB), so that the track, the reconstruction and the viewer page decode each of the
    first frames once instead of three times (decoding is ~17 ms a frame: as long as tracking
    it); the frames beyond it are read again by each stage. 0: off. A speed setting only: no
    output and no fingerprint depends on it."""


@dataclass(frozen=True)
class RefineConfig:
    """Joint 2D + 3D refinement (paper sec. 4.1, eq. 8-11).

    Units chosen where the paper is silent: E2D in pixels^2, E3D in millimetres^2, and inside
    E_reg R as the head's rotation vector in radians and T in millimetres. Defaults that differ
    from the paper's numbers were measured on the synthetic benchmark (see each field): the
    paper's units are not known, and its alpha_T / beta_T of 0.1 / 10 per mm^2 (read as per
    cm^2 here: 0.001 / 0.1 per mm^2) and beta_R of 10000 pull the track behind the head.
    """

    w3d_pose: float = 2.0
    """omega_3D in the (R, T) step."""
    w3d_expr: float = 2.0
    """omega_3D in the e step (the paper: 0.5). The depth reads what the face mesh's landmarks on
    renders hardly do (the jaw, a smile's cheeks, the brows' bulk), but on faces that are not
    the model's it can also take the shape the identity has not matched into the expression.
    **2** was chosen with ``alpha_e_performance`` 0.1, ``alpha_e_brow`` 0.3 and
    ``e_l1_mouth_scale`` 5 (all four together; see ``alpha_e_performance`` for the figures):
    alone, against 1, on the validation performances (9 a distance, seeds 250-258, tracked
    twice) at 1.5 / 2.0 m, median channel correlation 0.806 / 0.836 -> 0.807 / 0.820, largest
    |bias| (the smile's) 0.183 / 0.202 -> 0.150 / 0.181, largest false activity 0.043 / 0.042
    -> 0.053 / 0.059 (``mouthRight``'s, which ``e_l1_mouth_scale`` 5 takes back to 0.034),
    moved-weight MAE 0.0937 / 0.0990 -> 0.0889 / 0.0977; 3: 0.805 / 0.812, 0.121 / 0.165, 0.070
    / 0.078, 0.0873 / 0.0977 (``jawOpen`` 0.92 -> 0.91 at 1.5 m). The frown (``browDown``) and
    the rounded mouth gain most: at 1.5 m their correlation 0.40 -> 0.56 and 0.48 -> 0.62.
    Until then it was 1, chosen as follows.
    Chosen on the validation split's performance recordings (9 x 150 frames a distance, seeds
    250-258, expressions smoothed), with the identity prior at 2 and the chin out of the e step:
    median channel correlation at 1.5 / 2.0 / 2.5 m **0.5: 0.499 / 0.393 / 0.285; 1: 0.536 /
    0.432 / 0.321** (``jawOpen`` 0.85 / 0.82 / 0.76 -> 0.89 / 0.83 / 0.77, smiles 0.72 / 0.72 /
    0.62 -> 0.77 / 0.77 / 0.66, ``mouthClose`` 0.69 -> 0.79 at 1.5 m; largest false activity
    0.072 / 0.060 / 0.064 -> 0.065 / 0.069 / 0.087). On the first 3 of them (seeds 250-252):
    0.5: 0.577 / 0.585 / 0.387; 1: 0.622 / 0.618 / 0.405; 1.5: 0.646 / 0.625 / 0.411; 2: 0.665 /
    0.632 / 0.394 (false activity 0.074 / 0.081 / 0.093); with 1, ``e_l1`` 0.2 / 0.45: 0.640 /
    0.624 / 0.398 and 0.601 / 0.531 / 0.413 (0.3 kept then; with renderer 2's irises 0.2 was
    chosen, see ``e_l1``; every figure here is renderer 1's). The Surrey Face Model validation
    renders (8 subjects x 60 frames) at 2.0 / 2.5 m, 0.5 -> 1: ``happiness`` -> smiles 0.73 /
    0.67 -> 0.74 / 0.68, ``surprise`` -> ``jawOpen`` 0.80 / 0.75 -> 0.80 / 0.71, ``surprise`` ->
    brows up 0.29 / 0.14 -> 0.42 / 0.45. Pose, validation tracking recordings (5 x 100 frames)
    at 1.5 / 2.0 / 2.5 m: RMSE 1.238 / 1.244 / 1.188 -> 1.224 / 1.233 / 1.184 px, median
    rotation 1.23 / 1.17 / 1.39 -> 1.22 / 1.14 / 1.42 deg, translation 1.6 / 2.5 / 3.5 -> 1.6 /
    2.4 / 3.7 mm; at 0.5 / 3.0 m (2 x 60 frames) 2.879 / 0.988 -> 2.671 / 0.985 px, 1.01 / 1.83
    -> 0.78 / 1.81 deg, and on 8 subjects at 0.5 / 0.6 m 3.607 / 2.760 -> 3.620 / 2.661 px, 1.51
    / 1.31 -> 1.28 / 1.22 deg (lost 67 / 66 of 480 at 0.5 m either way: the Kinect protocol's
    blind range under 0.4 m); SFM RMSE 1.769 / 1.479 -> 1.769 / 1.486 px, rotation 2.20 / 2.20
    -> 2.23 / 2.28 deg. Before the identity prior and the chin weight changed, 2 read the SFM
    renders' jaw far worse at 2.5 m (0.32 -> 0.11)."""
    alpha_R: float = 100.0
    """Data-fidelity weight on R (rotation vector, rad^-2)."""
    beta_R: float = 100.0
    """Laplacian smoothness weight on R (rad^-2; the paper: 10000, which lags by several
    degrees on the benchmark's head motion)."""
    alpha_T: float = 0.001
    """Data-fidelity weight on T (mm^-2; the paper's 0.1 read per cm^2: per mm^2 it pulls T
    to the regressor's depth, which colour cannot pin)."""
    beta_T: float = 0.1
    """Laplacian smoothness weight on T (mm^-2; the paper's 10 read per cm^2)."""
    alpha_e: float = 10.0
    """Data-fidelity weight on e towards the regressor's e* (the paper: 0; with 0 the 53
    weights over-fit the landmarks and the noisy cloud: expression MAE 0.35 instead of 0.02)."""
    alpha_e_performance: float = 0.1
    """``alpha_e`` of the weights that carry a performance (``recon.face_model.
    PERFORMANCE_WEIGHTS``; below 0: ``alpha_e``), with ``e_l1`` in its place. Validation
    performance recordings at 2 m, median channel correlation / largest false activity: 10
    (= ``alpha_e``) 0.23 / 0.05; 1: 0.39 / 0.14; **0.3 with** ``e_l1`` **0.3: 0.44 / 0.13**;
    0.3 with ``e_l1`` 0.1: 0.44 / 0.16. The pull towards neutral was the limit less than the
    landmarks are: the smiles' bias is -0.23 to -0.28 with any of these.

    **0.1** since the priors around it changed (the sparse prior, the brows' coupling, the depth's
    weight). What shrinks a read, measured on the validation performances at 1.5 m (9 recordings,
    seeds 250-258) with the true 68 landmarks in place of the face mesh's: the tracker then reads a
    median channel correlation of 0.940, moved-weight MAE 0.0652 and the smile at 0.70 of its size
    (slope of tracked on true; 0.39 from the face mesh's points); with this pull off as well, MAE
    0.0495 and the smile at 0.85; with ``e_l1`` off instead, the brows at 0.53 of their size instead
    of 0.34. So the landmarks are a little over half of the smile's shrinking, and this pull a part
    of the rest. Chosen with ``alpha_e_brow`` 0.3, ``w3d_expr`` 2 and ``e_l1_mouth_scale`` 5,
    tracked twice, at 1.5 / 2.0 m, median channel correlation / largest |bias| / largest false
    activity / moved-weight MAE: before (0.3, 1, 3) 0.806 / 0.836, 0.183 / 0.202, 0.043 / 0.042,
    0.0937 / 0.0990; 0.1 alone 0.811 / 0.838, 0.160 / 0.177, 0.054 / 0.044, 0.0876 / 0.0919 (the
    false activity the brows'); 0.03 alone 0.812 / 0.824, 0.149 / 0.178, 0.064 / 0.045, 0.0860 /
    0.0931; 0.1 with ``w3d_expr`` 2 and ``e_l1_mouth_scale`` 5: 0.807 / 0.829, 0.134 / 0.158, 0.061
    / 0.043 (the brows'), 0.0835 / 0.0902; **and the brows at 0.3** (``alpha_e_brow``): **0.810 /
    0.825, 0.135 / 0.161, 0.043 / 0.039, 0.0853 / 0.0937**; ``w3d_expr`` 2 and ``e_l1_mouth_scale``
    5 with this at 0.3: 0.803 / 0.819, 0.156 / 0.182, 0.044 / 0.038, 0.0879 / 0.0963. On colour
    photographs (faces-68 training split, 30 / 40 / 55 / 80 px) 0.1 alone moved the NME from 5.51 /
    5.15 / 4.94 / 5.10 to 5.57 / 5.19 / 4.95 / 5.10 % and the smile's size against the annotation's
    from 1.09 / 1.19 / 1.12 / 1.05 to 1.13 / 1.24 / 1.14 / 1.05."""
    alpha_e_brow: float = 0.3
    """``alpha_e`` of the brow weights (``recon.face_model.BROW_WEIGHTS``), in place of
    ``alpha_e_performance``: under 0.1 the brows, read from the faintest landmark motion,
    rose at rest (false activity 0.054-0.061 at 1.5 m against 0.037-0.043 at 0.3, validation
    performances; see ``alpha_e_performance``)."""
    e_l1: float = 0.2
    """A sparse prior ``e_l1 * sum_j e_j`` on the expression (the weights are >= 0, so this is
    their L1 norm): a weight that the data do not ask for stays at 0, and one they do is
    lowered by a constant instead of in proportion to its size as ``alpha_e`` does. Chosen on
    the validation performances (9 a distance, renderer 2's eyes with an iris, expressions
    smoothed), median channel correlation / largest false activity / moved-weight MAE at 1.5 /
    2.0 / 2.5 m: 0.3: 0.686 / 0.618 / 0.503, 0.071 / 0.079 / 0.092, 0.086 / 0.094 / 0.101;
    **0.2: 0.688 / 0.677 / 0.612, 0.084 / 0.094 / 0.113, 0.088 / 0.093 / 0.101** (brow raises
    0.50 / 0.74 -> 0.61 / 0.79 at 2 m, the false activity ``mouthRight``'s); 0.1 at 2.0 / 2.5
    m: 0.685 / 0.663, 0.113 / 0.139, 0.095 / 0.103. Pose (validation tracking recordings, 5 a
    distance) 0.3 -> 0.2: RMSE 0.978 / 0.904 / 0.821 / 0.774 -> 0.990 / 0.913 / 0.831 / 0.788 px
    at 1.5 / 1.75 / 2.0 / 2.5 m, median rotation 1.26 / 1.30 / 1.23 / 1.37 -> 1.25 / 1.30 / 1.21
    / 1.31 deg; SFM validation renders at 2.0 / 2.5 m: smiles 0.74 / 0.68 -> 0.74 / 0.65,
    ``jawOpen`` 0.80 / 0.71 -> 0.79 / 0.70, brows up 0.42 / 0.44 -> 0.43 / 0.45. With
    renderer 1's white eyes (3 recordings a distance) 0.2 had read 0.640 / 0.624 / 0.398
    against 0.3's 0.622 / 0.618 / 0.405."""
    e_l1_mouth_scale: float = 5.0
    """Factor on ``e_l1`` for the mouth's shapes, ``mouthFunnel``, ``mouthPucker``, ``mouthLeft``
    and ``mouthRight`` (``recon.face_model.MOUTH_SHAPE_WEIGHTS``: their landmark motion is small
    beside the face mesh's jitter of the mouth, which they read as false activity; 1: ``e_l1``
    as every other weight). Only where the frame has depth: from the landmarks alone a rounded
    mouth of 0.8 is not read under it (0.54 with 1), and on colour photographs (faces-68) it
    raised the NME by 0.1-0.2 %. Chosen on the validation performances (9 a distance,
    expressions smoothed), median channel correlation / largest false activity / moved-weight
    MAE at 1.5 / 2.0 / 2.5 m: 1: 0.699 / 0.713 / 0.719, 0.084 / 0.095 / 0.113, 0.1043 / 0.1127 /
    0.1211; x3 on ``mouthLeft/Right`` alone: 0.701 / 0.710 / 0.719, 0.069 / 0.046 / 0.045,
    0.1041 / 0.1122 / 0.1197 (x5: 2.0 / 2.5 m 0.707 / 0.715, 0.048 / 0.045), then
    ``mouthFunnel``'s false activity (0.07 at 1.5 m) was the largest, and with the funnel's
    raised alone the pucker's; **x3 on all four: 0.702 / 0.715 / 0.703, 0.048 / 0.046 / 0.045,
    0.1013 / 0.1089 / 0.1174** (the pucker at x2: 0.702 / 0.715 / 0.710, 0.047 / 0.046 / 0.044,
    0.1014 / 0.1097 / 0.1177). At 2 m ``mouthLeft`` 0.41 -> 0.45, ``mouthRight`` 0.05 -> 0.07,
    ``mouthFunnel`` 0.41 -> 0.45 (at 1.5 m 0.54 -> 0.58, its false activity 0.06 -> 0.03), and
    ``mouthPucker`` 0.25 -> 0.18 (0.16 -> 0.09 at 2.5 m): noise they had read is gone, and with
    it part of their faint true motion. What it costs: a held shape reads smaller (on still
    renders at 2 m, 3 subjects, a pucker of 0.6 reads 0.28-0.41 against 0.39-0.48, the mouth
    drawn aside by 0.6 0.15-0.31 against 0.25-0.41, a funnel of 0.6 0.23-0.35 against
    0.33-0.47). The 8 SFM validation subjects' expression reads, 1 -> 3: smile 0.80 / 0.76 /
    0.69 -> 0.80 / 0.76 / 0.73, brows up 0.54 / 0.61 / 0.65 -> 0.56 / 0.64 / 0.67, ``jawOpen``
    0.77 / 0.78 / 0.70 -> 0.76 / 0.79 / 0.72. **5** since the expression step's depth weight
    rose to 2 (``w3d_expr``): with it and ``alpha_e_performance`` 0.1, 3 -> 5 took the false
    activity at 1.5 m of ``mouthRight`` from 0.055 to 0.034 and of ``mouthLeft`` from 0.034 to
    0.019 (the largest left was the brows', which ``alpha_e_brow`` answers) and the
    moved-weight MAE from 0.0840 to 0.0835 (validation performances, 9 recordings)."""
    e_l1_jaw_scale: float = 4.0
    """Factor on ``e_l1`` for ``jawOpen`` where the frame has depth (1: ``e_l1``): the face mesh's
    jitter of the chin and the lower lip reads as the jaw's false activity between syllables,
    the largest of any weight once the mouth's shapes had their own scale. Re-chosen once the
    expression step's depth weight rose to 2 (``w3d_expr``), on the validation performances (9
    a distance, tracked twice), 2 -> 3 -> **4**: ``jawOpen`` correlation / bias / false
    activity 0.921 / +0.015 / 0.032 -> 0.926 / +0.010 / 0.028 -> **0.931 / +0.003 / 0.022** at
    1.5 m, 0.892 / +0.015 / 0.039 -> 0.902 / +0.007 / 0.032 -> **0.900 / -0.001 / 0.026** at
    2.0 m, 0.832 / +0.026 / 0.059 -> **0.843 / +0.003 / 0.041** at 2.5 m (3 not run there);
    median channel correlation 0.810 / 0.825 / 0.808 -> 0.808 / 0.823 / 0.801, moved-weight MAE
    0.0853 / 0.0937 / 0.1046 -> 0.0847 / 0.0930 / 0.1038 (6 at 1.5 m: 0.936 / -0.007 / 0.014,
    MAE 0.0847; not run farther). Before, with the depth weight at 1, on the
    validation performances (9 a distance, tracked twice), 1 -> 2, median channel correlation
    0.714 / 0.760 / 0.751 -> 0.716 / 0.759 / 0.748 at 1.5 / 2.0 / 2.5 m, largest false activity
    0.042 / 0.040 / 0.044 -> 0.042 / 0.041 / 0.037, moved-weight MAE 0.1006 / 0.1078 / 0.1158 ->
    0.1004 / 0.1072 / 0.1152; ``jawOpen`` correlation / bias / false activity 0.92 / +0.01 /
    0.03, 0.90 / +0.01 / 0.03, 0.86 / +0.01 / 0.04 -> 0.92 / +0.00 / 0.03, 0.91 / -0.00 / 0.02,
    0.87 / -0.01 / 0.03 (tracked once: median 0.702 / 0.723 / 0.726 -> 0.704 / 0.728 / 0.723).
    Depth-only as ``e_l1_mouth_scale``, so colour photographs read as before."""
    e_l1_brow_down_scale: float = 0.0
    """Factor on the brows' ``e_l1`` for ``browDown_L/R`` (a frown) where the frame has depth
    (1: as the other brows; 0: no sparse prior on it). The face mesh hardly follows a frown,
    and under the brows' prior a frown of 0.3-0.8 read as nothing at 1.5 m; unlike the
    mouth's shapes and the jaw, little reads it falsely. Chosen on the validation performances
    (9 a distance, tracked twice), 1 / 0.3 / **0**: ``browDown_L`` correlation -0.03 / 0.21 /
    **0.40** at 1.5 m, 0.27 / 0.45 / **0.49** at 2.0 m, 0.43 / 0.50 / **0.55** at 2.5 m, its
    false activity 0.001 / 0.001 / 0.001-0.004; median channel correlation 0.716 / 0.759 /
    0.748, 0.715 / 0.760 / 0.754, **0.715 / 0.760 / 0.756** at 1.5 / 2.0 / 2.5 m; moved-weight
    MAE 0.1004 / 0.1072 / 0.1152, 0.1003 / 0.1069 / 0.1152, **0.1001 / 0.1067 / 0.1151**. It
    still reads small (bias -0.11, against a mean true frown of 0.11). Colour photographs read
    as before."""
    e_l1_smile_scale: float = 0.0
    """Factor on ``e_l1`` for the smile, ``mouthSmile_L/R`` (``recon.face_model.SMILE_WEIGHTS``),
    with or without depth (1: as every other weight; 0: no sparse prior on it). Little reads
    a smile falsely, and under the prior a held smile read small on real photographs as on
    renders. Real photographs (faces-68 through ``bench real``'s read-out against the smile of
    the face model fitted to each face's 68 annotated points; training split, 17 faces found at
    30 / 40 / 55 / 80 px): the tracked smile's mean over the annotation's, 1: 0.55 / 0.71 / 0.78
    / 0.73; **0: 1.08 / 1.19 / 1.12 / 1.05**, its correlation across faces 0.52 / 0.33 / 0.18 /
    0.27 -> 0.55 / 0.38 / 0.27 / 0.31, NME 5.57 / 5.18 / 4.96 / 5.13 -> 5.52 / 5.17 / 4.95 / 5.11
    %. Validation performances (9 a distance, tracked twice) at 1.5 / 2.0 m, 1 / 0.5 / **0**:
    smile correlation 0.86 / 0.87, 0.88 / 0.89, **0.90 / 0.91**, bias -0.216 / -0.245, -0.199 /
    -0.225, **-0.182 / -0.202**, false activity 0.005, 0.008, **0.012**; moved-weight MAE
    0.0994 / 0.1059, 0.0966 / 0.1029, **0.0942 / 0.0996**. On renders the smile keeps most of its
    bias: the face mesh follows a rendered smile at a third of its size (the face model fitted
    to the mesh's 68 points against fitted to the true ones: mean smile 0.115 against 0.338,
    validation performances at 2 m; ``bench tracking``'s line under its expression tables, on
    the test split: 0.18-0.22), a real one at nine tenths (faces-68: 0.34 / 0.27 against 0.36 /
    0.30 at 40 px, 0.34 / 0.25 against 0.35 / 0.27 at 55 and 80 px; ``bench real``'s read-out row
    of the face mesh's points: 0.90-0.97). That fitted read-out overstates the contrast: the
    face mesh's mouth points move at 0.74-0.82 of a rendered smile's pixel motion (still
    renders, 6 validation subjects at 1.5 m), and tracked from the true 68 points the smile
    still reads at 0.70 of its size (0.39 from the face mesh's; see ``alpha_e_performance``):
    the landmarks are a little over half of what remains, the priors the rest. What it costs:
    the Surrey Face Model validation renders (8 subjects, seeds 320-327, 60 frames) read
    ``happiness`` -> smile at 0.78 / 0.79 / 0.77 at 1.5 / 2.0 / 2.5 m against 0.80 / 0.82 /
    0.81 under the prior (their other expressions draw the mouth's corners too, and read more as
    a smile)."""
    e_l1_brow_ref_m: float = 1.5
    """For heads farther than this (metres), ``e_l1`` on the brow weights
    (``recon.face_model.BROW_WEIGHTS``) is scaled by ``(e_l1_brow_ref_m / z)^2``, as a brow's
    pull on E2D (pixels squared) falls with the distance z; the other weights keep ``e_l1`` (0:
    the brows keep it too). Chosen on the validation performances (9 a distance, expressions
    smoothed), median channel correlation / moved-weight MAE at 1.5 / 2.0 / 2.5 m: constant
    (0): 0.695 / 0.696 / 0.651, 0.1044 / 0.1142 / 0.1225; the brows' L1 halved at every
    distance: 0.688 / 0.710 / 0.711, 0.1061 / 0.1129 / 0.1213 (brow false activity 0.07-0.09
    at 1.5 m), at 0.3x (2.0 / 2.5 m): 0.705 / 0.711, at 0.1x: 0.694 / 0.703; **1.5** (the
    brows' L1 x 0.56 at 2 m, x 0.36 at 2.5 m): **0.699 / 0.713 / 0.719, 0.1043 / 0.1127 /
    0.1211**, the brows' false activity <= 0.04. At 2.5 m the brow raises went 0.62 / 0.73 ->
    0.72 / 0.77 (inner / outer) and ``browDown`` 0.13 -> 0.30. A smaller L1 for every weight
    at distance (``e_l1`` 0.1 at 2.0 / 2.5 m, above) raised the largest false activity to
    0.113 / 0.139."""
    e_chin_weight: float = 0.0
    """Weight of the chin's five landmarks (iBUG 7-11) in the expression step's E2D where the
    frame has depth (1: as every other landmark, the paper; the pose step keeps them at 1, and
    so does the expression step of a frame without depth, where the chin is the jaw's best
    evidence: on faces-68's real photographs, training split, the tracked ``jawOpen`` against
    the face model's fitted to the annotated points (``e_l1_smile_scale`` 0), mean ratio 0.47
    / 0.43 / 0.55 / 0.54 -> 0.62 / 0.62 / 0.81 / 0.85 at 30 / 40 / 55 / 80 px and correlation
    across faces 0.73 / 0.63 / 0.64 / 0.63 -> 0.80 / 0.68 / 0.70 / 0.71, NME 5.52 / 5.17 / 4.95 /
    5.11 -> 5.51 / 5.15 / 4.94 / 5.10 %, with the chin at 1 there). On a shut mouth the face
    mesh's
    chin points lie ~1 px (at 2 m) below the renders' true chin, and the expression step read
    that as an open jaw; the jaw's opening is also seen by the lips and the depth. Validation
    split's performance recordings (expressions smoothed) at 1.5 / 2.0 / 2.5 m, ``jawOpen``
    false activity / correlation and the median channel correlation: 1: 0.14 / 0.12 / 0.13, 0.85
    / 0.90 / 0.86, 0.579 / 0.589 / 0.401; 0.5: 0.09 / 0.08 / 0.09; 0.25: 0.07 / 0.06 / 0.07,
    0.90 / 0.92 / 0.87, 0.575 / 0.582 / 0.394; **0: 0.05 / 0.05 / 0.05, 0.90 / 0.92 / 0.86,
    0.577 / 0.585 / 0.387** (``mouthClose`` 0.59 / 0.65 / 0.44 -> 0.82 / 0.88 / 0.41); the
    Surrey Face Model validation renders (8 subjects x 60 frames), ``surprise`` -> ``jawOpen``
    0.71 / 0.70 -> 0.80 / 0.75 at 2.0 / 2.5 m, ``happiness`` -> smiles 0.75 / 0.66 -> 0.73 /
    0.67. With 0 the jaw's bias / MAE at 1.5 m +0.110 / 0.118 -> +0.027 / 0.054 (a jaw open by
    more than 0.3, 0.38 on average, reads 0.41 with 1 and 0.33 with 0), and the pose too is
    better: validation tracking recordings' RMSE 1.285 / 1.261 / 1.196 -> 1.238 / 1.244 / 1.188
    px, median rotation 1.31 / 1.22 / 1.43 -> 1.23 / 1.17 / 1.39 deg at 1.5 / 2.0 / 2.5 m (SFM:
    1.756 / 1.470 -> 1.769 / 1.479 px, 2.31 / 2.35 -> 2.20 / 2.20 deg)."""
    e_contour_weight: float = 0.0
    """Weight of the rest of the jaw contour (iBUG 1-6 and 12-17) in the expression step's E2D where
    the frame has depth and the landmarks are the face mesh's, as :attr:`e_chin_weight` for the chin
    (the pose step, a frame without depth and the regressor's landmarks, the face model's own at P*,
    keep them at 1: at 0 the test suite's procedural-model track from its small regressor lost a
    frame). The face mesh draws the face's outline where its prior puts it more than where the
    cheeks are: on frontal renders of a smile (validation subjects, seeds 250-255) its contour
    points beside the mouth move 0.45-0.77 of the true contour's move (iBUG 5 alone 0.9-1.0), its
    mouth corners 0.84-0.95, and the expression step, made to meet both, read the smile short.
    Validation performances (36, renderer 3, the default's tracks captured and their expressions
    finished as ``facerecon run`` does, smile rest off), at 1.5 / 1.75 / 2.0 / 2.5 m, smile bias
    (``mouthSmile_L``) / largest false activity / moved-weight MAE: 1: -0.052 / -0.081 / -0.096 /
    -0.094, 0.041 / 0.028 / 0.035 / 0.062, 0.0572 / 0.0590 / 0.0645 / 0.0749; 0.3: -0.022 / -0.056 /
    -0.080 / -0.080, 0.057 / 0.040 / 0.037 / 0.067, 0.0562 / 0.0570 / 0.0624 / 0.0722; **0: -0.006 /
    -0.043 / -0.070 / -0.074, 0.066 / 0.048 / 0.039 / 0.070, 0.0561 / 0.0567 / 0.0614 / 0.0723**;
    the false activity that comes with it is the smile's, a face's mouth at rest read as a little
    smile, which :attr:`TrackerConfig.rest_smiles` takes away. The Surrey Face Model validation
    renders (20 subjects x 60 frames, seeds 320-339), 1 -> 0 at 2.0 / 2.5 m: ``happiness`` -> smile
    0.741 / 0.759 -> 0.730 / 0.749, ``surprise`` -> ``jawOpen`` 0.826 / 0.686 -> 0.809 / 0.662, ->
    brows up 0.785 / 0.742 -> 0.779 / 0.731 (their jaw is seen by the contour too); landmark NME
    3.72 / 4.13 % either way."""
    beta_e: float = 0.0
    """Laplacian smoothness weight on e (the paper: 0)."""
    e_ridge: float = 0.0
    """Extra ridge on the e step (0: the paper's setting), per unit weight^2."""
    e_symmetry: float = 10.0
    """Weight on ``(e_L - e_R)^2`` for every left/right pair of weights (``*_L`` / ``*_R``):
    faces mostly move both halves together (0: the halves are free). Validation performance
    recordings at 2 m (with the blink reading), median channel correlation 0.21 -> 0.23, brow
    and smile halves closer to each other; with ``alpha_e`` 1: 0.40, but ``jawOpen`` then sits
    at 0.16 when the mouth is shut."""
    e_brow_coupling: float = 3.0
    """Weight on ``(browInnerUp_X - browOuterUp_X)^2`` for each side X (0: the inner and outer
    brow are free): a prior that the brow rises as a whole, as in a raise of surprise or
    emphasis (the inner and the outer frontalis together), which lends the inner brow, the
    faintest weight in the landmarks (a third of a pixel a unit at 2 m), the outer brow's
    evidence. Its cost: an inner brow raised alone (worry, sadness) is hardly read (a still
    render at 2 m, 0.6: 0.03 with it, 0.17 without). The benchmark's performances always raise
    both together, so they show the gain and not the cost. Validation performances (9 a
    distance, tracked twice) at 1.5 / 2.0 m, 0 / **3** / 10: median channel correlation 0.742 /
    0.769, **0.802 / 0.827**, 0.803 / 0.827; ``browInnerUp_L`` 0.66 / 0.73, **0.79 / 0.82**, 0.80
    / 0.83, ``browOuterUp_L`` 0.84 / 0.86, **0.80 / 0.83**, 0.80 / 0.83; largest false activity
    0.042 / 0.041, **0.042 / 0.040**, 0.042 / 0.040; moved-weight MAE 0.0994 / 0.1059, **0.0988
    / 0.1054**, 0.0988 / 0.1054. With ``e_l1_smile_scale`` 0 as well, **3**: **0.806 / 0.836**,
    false activity 0.043 / 0.042, MAE 0.0937 / 0.0990; 1: 0.804 / 0.826, 0.043 / 0.042, 0.0938 /
    0.0993 (on the still render 1 and 3 read alike). The Surrey Face Model validation renders (8
    subjects, seeds 320-327), ``surprise`` -> brows up at 1.5 / 2.0 / 2.5 m: 0.65 / 0.72 / 0.74
    without it, 0.65 / 0.72 / 0.72 with it (0.66 / 0.71 / 0.72 with the smile's prior off too);
    on ``bench real``'s 3 SFM test subjects it read 0.60 / 0.71 / 0.79 without it and 0.14 /
    0.66 / 0.80 with it: at 1.5 m their brows were read worse, seen on the test set and not
    on the validation one (the cost above, a brow that does not rise as a whole)."""
    noise_ref_m: float = 1.5
    """Both w3D hold up to this head distance and are scaled by ``(noise_ref_m / T_z)^4``
    beyond, 1 / sigma^2 for depth noise growing as z^2, as the identity's depth term is (0:
    the same w3D at every distance, the paper, whose tests end at 2 m). Chosen on the
    validation split (``facerecon bench tracking --split validation``; 5 subjects x 100 frames
    per distance), median rotation (deg) / translation (mm) error at 1.5 / 1.75 / 2.0 / 2.5 m:
    constant 1.19 / 1.23 / 1.53 / 2.59 and 2.7 / 3.5 / 5.3 / 7.8; 2.25 m 1.14 / 1.30 / 1.60 /
    2.39; 2.0 m 1.16 / 1.32 / 1.47 / 2.18; 1.75 m 1.11 / 1.25 / 1.39 / 1.96 and 2.5 / 3.6 / 5.1
    / 6.2; 1.5 m 1.19 / 1.15 / 1.28 / 1.95 and 2.6 / 3.5 / 5.0 / 5.9; 1.25 m 1.19 / 1.23 / 1.52
    / 2.25. The depth at 2.5 m (noise ~10 mm a pixel, Open3D normals ~30 deg off) is worth less
    than the paper's w3D gives it."""
    e2d_ref_m: float = 1.5
    """For heads nearer than this, E2D's weight is scaled by ``(T_z / e2d_ref_m)^2``: a
    landmark error of a given share of the face is (e2d_ref_m / T_z) times more pixels there,
    and without the scaling the landmarks outweigh a depth that is more precise nearer, not
    less (0: constant, as the paper, whose tests start at 1.5 m). Nothing changes from
    e2d_ref_m on. Measured on close-range validation renders (seeds 200-201, 60 frames),
    RMSE (px) / median rotation (deg) / translation (mm) at 0.6 / 0.9 / 1.2 m: 0: 3.92 / 2.28 /
    1.61, 1.58 / 1.31 / 0.84, 5.8 / 2.5 / 2.2; 1.0: 3.63 / 2.23, 1.42 / 1.36, 3.7 / 2.0;
    **1.5: 3.26 / 2.08 / 1.53, 1.13 / 1.79 / 0.85, 2.8 / 1.8 / 1.9**; sven-truedepth (0.3-0.5
    m), measured with the mesh source's expression still carried over from frame to frame: 0:
    97.8 % tracked, fused face 3.37 mm from each frame's depth and 2.48 mm from
    ``Expected.ply``; 1.0: 92.2 %, 3.63, 1.95; 1.5: 92.2 %, 2.69, 1.36 (its first, profile
    frames are lost by ``tracker.max_evidence_nme_pct``); 1.5 with the neutral expression of
    ``mesh_fit_iters_tracking``: 91.1 %, 2.86, 2.51 (``bench real``)."""
    projective_iters: int = 1
    """The last this many alternations pair each vertex with the depth on its own camera ray
    (the mean over ``projective_radius_px``) and the model's normal, instead of its nearest
    neighbour in the cloud with the cloud's normal (0: nearest neighbours throughout, the
    paper). A nearest neighbour in a noisy cloud is picked for being near the model, and the
    cloud's normals are ~30 deg off at 2.5 m: both bias the pose; the earlier alternations keep
    the nearest neighbours' wide basin. With noiseless depth the tracker already met the pose
    targets at 2.5 m (1.1 deg / 2.1 mm), so the depth's use was the limit. Chosen on the
    validation split, median rotation (deg) / translation (mm) at 1.5 / 1.75 / 2.0 / 2.5 m: 0:
    1.21 / 1.15 / 1.28 / 1.95 and 2.8 / 3.5 / 5.0 / 5.9; **1: 0.89 / 0.79 / 1.14 / 1.43 and 1.3 /
    1.3 / 1.9 / 2.0** (1 frame lost of 2000); 2: 0.92 / 0.79 / 1.08 / 1.46 and 1.4 / 1.4 / 1.9
    / 2.2 (20 lost); all 3: 0.87 / 0.84 / 1.22 / 1.62 (126 lost, one subject diverged)."""
    projective_radius_px: int = 1
    """Window half-size of the projective pairs, pixels."""
    projective_noise_ref_m: float = 2.25
    """``noise_ref_m`` of the projective alternations (0 or less: ``noise_ref_m``). Their pairs
    are a 3 x 3 window's mean on the vertex's own ray, not a nearest neighbour, so they carry
    the full w3D further out; the nearest-neighbour alternations keep the weaker weight (giving
    them more, ``noise_ref_m`` 2.0 / 2.5, sent one 2.5 m validation recording to 3.9 / 4.5
    deg). Validation split, median rotation (deg) / translation (mm) at 1.5 / 1.75 / 2.0 /
    2.5 m: 0 (1.5 m): 0.89 / 0.79 / 1.14 / 1.43 and 1.3 / 1.3 / 1.9 / 2.0; **2.25: 0.86 / 0.77
    / 1.13 / 1.34 and 1.3 / 1.3 / 2.0 / 2.1** (1 frame lost of 2000); at 2.5 m only: 2.0 1.38,
    2.5 1.37, 3.0 1.38 deg."""
    n_icp: int = 400
    """N_d: model vertices sampled for ICP pairs per iteration."""
    outer_iters: int = 3
    """Alternations of (R, T) and e, each with fresh ICP pairs."""
    pose_iters: int = 2
    """Gauss-Newton steps on (R, T) per alternation."""
    expr_iters: int = 1
    """Bounded Gauss-Newton steps on e per alternation."""
    max_pair_dist_m: float = 0.02
    """ICP pairs farther apart than this are rejected, metres."""
    max_normal_angle_deg: float = 60.0
    """ICP pairs whose normals differ by more than this are rejected, degrees."""
    crop_margin_px: int = 12
    """The depth cloud is cropped to the predicted head's image box plus this margin, pixels."""
    crop_depth_margin_m: float = 0.06
    """... and to the predicted head's depth range plus this margin, metres."""
    max_cloud_points: int = 6000
    """Larger head crops (faces nearer than ~1.2 m) are subsampled on a regular pixel grid to
    about this many points (3000 halves the refine time at 1.5 m but costs 0.08 px there)."""
    normal_radius_m: float = 0.0
    """Radius of the neighbourhood for Open3D normal estimation, metres; 0: the
    ``normal_max_nn`` nearest neighbours only (Open3D's radius search is ~3x slower: 30 vs
    15 ms on a 5k-point cloud here, and measured no more accurate)."""
    normal_max_nn: int = 24
    """Neighbours for Open3D normal estimation (k-NN 24 measured 0.81 px at 2.5 m on two subjects,
    k-NN 16 0.86, the radius search with 40 at most 1.38)."""
    normal_max_points: int = 1200
    """Clouds larger than this get their normals estimated on every k-th point (about this
    many), each point taking its nearest such point's normal (0: on every point). The
    estimate is most of the cloud's cost: 1200 against 2500 took the cloud's preparation from
    11.2 / 7.8 / 7.7 to 7.1 / 6.0 / 4.4 ms a frame at 1.5 / 2.0 / 2.5 m (clouds of ~5600 /
    3100 / 1900 points), and on the validation split (5 x 100 frames per distance) RMSE 1.331 /
    1.442 / 1.316 / 1.266 -> 1.343 / 1.454 / 1.326 / 1.262 px, median rotation 1.66 / 1.56 /
    1.54 / 1.53 -> 1.66 / 1.60 / 1.56 / 1.48 deg, translation 2.10 / 2.10 / 2.39 / 3.68 ->
    2.05 / 2.05 / 2.41 / 3.75 mm at 1.5 / 1.75 / 2.0 / 2.5 m, none lost more (800: 1.350 /
    1.466 / 1.330 / 1.258 px, 1.70 / 1.58 / 1.54 / 1.47 deg); at 0.5 m (2 x 60 frames, seeds
    200-201) 3.116 -> 3.159 px, 0.98 -> 0.87 deg, 1.83 -> 1.79 mm, the refinement 24.9 -> 15.7 ms
    a frame. The test split's figures moved the other way at 0.5 m (2.89 -> 3.48 px, ``bench
    real``) and by 0.05-0.07 deg at 2.0-2.5 m (``bench tracking``): chosen on validation, kept."""
    damping: float = 1e-6
    """Levenberg-Marquardt damping added to the normal equations (relative to their scale)."""


@dataclass(frozen=True)
class IdentityConfig:
    """On-the-fly identity adaptation (paper sec. 4.2, eq. 12-13)."""

    enabled: bool = True
    """False: keep the mean identity."""
    w3d: float = 0.5
    """omega_3D of the depth term (the paper's 0.5), at ``noise_ref_m``."""
    prior: float = 2.0
    """Ridge on w_id towards 0 (the identity modes are N(0, 1)), added once to the energy
    summed over frames; the paper is silent. Chosen on the validation split with the mediapipe
    source (an earlier choice of 0.5 was measured with the regressor's landmarks). 0.5 / 1 /
    **2** / 4 / 8: RMSE (px) at 1.5 / 2.0 / 2.5 m (5 subjects x 100 frames) 1.343 / 1.326 /
    1.262, 1.318 / 1.292 / 1.225, **1.285 / 1.261 / 1.196**, 1.258 / 1.236 / 1.168, 1.245 /
    1.217 / 1.154; median rotation (deg) 1.66 / 1.56 / 1.48, 1.47 / 1.37 / 1.42, **1.31 / 1.22 /
    1.43**, 1.18 / 1.21 / 1.51, 1.10 / 1.25 / 1.55 (frames lost at 2.5 m 1, 1, 1, 2, 3);
    translation (mm) 2.05 / 2.41 / 3.75 with 0.5, **1.69 / 2.49 / 3.55** with 2. With 2 against
    0.5: the adapted face's shape error (RMS over the fitting vertices, mean offset removed) 3.60
    -> 3.22 mm (mean of 10 recordings at 1.5 and 2.5 m, lower on 8; the mean face 6.98); the
    performance recordings' median channel correlation (expressions smoothed) at 1.5 / 1.75 /
    2.0 / 2.5 m 0.557 / 0.578 / 0.560 / 0.369 -> 0.579 / 0.577 / 0.589 / 0.401; 0.5 and 3.0 m
    renders (2 x 60 frames each) 3.159 -> 3.144 and 1.029 -> 1.007 px; the Surrey Face Model
    validation renders (8 subjects x 60 frames at 2.0 / 2.5 m) RMSE 1.722 / 1.442 -> 1.756 /
    1.470 px, median rotation 2.96 / 2.61 -> 2.31 / 2.35 deg."""
    max_frames: int = 100
    """Identity updates stop after this many frames (the energy is summed over them, so more
    views give a better-determined face). Validation split, median rotation error (deg) at 1.5
    / 1.75 / 2.0 / 2.5 m: 30 frames (with ``tol`` 0.02) 0.86 / 0.77 / 1.13 / 1.34; **100 (tol
    0) 0.92 / 0.82 / 1.04 / 1.25**, translation 1.4 / 1.3 / 1.9 / 2.0 mm; at 2.5 m only, 60
    (tol 0.02) 1.29..."""
    min_frames: int = 10
    """... but not before this many,"""
    tol: float = 0.0
    """... or once a frame changes w_id by less than this (L2; 0: no early stop)."""
    settle_frames: int = 0
    """Identity updates wait until the track has run this many frames since its (re)start.
    Measured on the benchmark (20 recordings): 5 helped one subject whose first pose at 2.5 m
    is 33 degrees off and cost the others 0.1-0.5 degree; left at 0."""
    max_turn_deg: float = 45.0
    """Identity updates only from frames whose face turns at most this far from the camera
    (the angle between the face's forward axis and its direction to the camera, degrees): a
    face seen near profile shows one side, and its landmarks there are the least reliable."""
    n_points: int = 600
    """Model vertices sampled for the depth pairs."""
    sweeps: int = 0
    """Gauss-Seidel sweeps per frame on the accumulated energy (the paper: one sweep of
    coordinate descent on the frame's own energy); 0 solves the accumulated N_id x N_id system
    exactly (0.1 ms)."""
    marginalise_pose: bool = True
    """Project each frame's rigid-pose directions out of its identity terms."""
    plane: bool = True
    """Point-to-plane depth term (False: the paper's point-to-point). Depth says little about
    where along the surface a point is, and the point-to-point residual's tangential part is
    mostly pairing noise."""
    pairs: str = "projective"
    """Depth pairs: "projective" (each sampled vertex with the mean depth of a pixel window
    on its camera ray) or "nearest" (nearest cloud neighbours, as the refinement). A nearest
    neighbour in a noisy cloud is chosen for being close to the model, so it under-reads how
    far the model is off and the identity summed over frames stays near its start."""
    window_radius_px: int = 0
    """Half size of the projective pairs' depth window, pixels (0: the pixel itself). A window
    mean is less noisy but biased where the face is curved (at 2 m a 5 x 5 window spans ~2 cm:
    the nose tip reads deeper than it is), and the identity learns a flatter face: the radius 2
    gave a face shape error (RMS over the front of the face) of 2.71 / 2.27 / 3.25 / 2.54 /
    4.87 mm on the five 2.0 m benchmark subjects, radius 1 2.47 / 1.83 / 2.40 / 2.02 / 3.36,
    radius 0 2.34 / 1.64 / 2.15 / 1.71 / 3.14, lower on all 20 recordings, and the median
    rotation error of the two worst 2.0 m subjects went 2.51 -> 1.67 and 2.55 -> 1.01 deg."""
    noise_ref_m: float = 2.5
    """The depth term's weight is ``w3d (noise_ref_m / z)^4`` at head distance z, 1 / sigma^2
    for depth noise growing as z^2 (0: constant). The benchmark's median rotation error at
    1.5 / 2.0 / 2.5 m: 1.00 / 1.32 / 2.31 deg with 2.5, 1.12 / 1.42 / 2.42 with 2.0, 1.29 /
    1.43 / 2.62 with constant weight (per-recording medians, before the restart search)."""
    w3d_min: float = 2.0
    """... but never less than this (0: no floor). Far off, the ``z^-4`` weight leaves the
    identity to the prior and the landmarks, and the identity's shape error tilts the pose: on
    the 2.5 m test split the two worst recordings' median pitch errors (1.3 and 1.7 deg) went to
    0.2 and 0.1 with the true identity given. Validation split, median rotation error (deg) at
    2.0 / 2.5 m: no floor 1.04 / 1.25, **2.0: 1.03 / 1.13** (1.5 and 1.75 m weigh more than 2
    already: 3.9 and 2.1). Raising ``w3d`` instead (the weight at every distance): at 2.5 m
    1.5: 1.15, 2: 1.05, 4: 1.25, 8: 1.39; but 2 costs the nearer heads (1.5 / 1.75 / 2.0 m:
    1.05 / 0.93 / 1.14 against 0.92 / 0.82 / 1.04)."""


@dataclass(frozen=True)
class TrackerConfig:
    """Frame-to-frame tracking: regress, refine, adapt identity, detect losses."""

    landmarks: str = "mediapipe"
    """Landmark source for E2D: "mediapipe" (mediapipe's face-mesh network on the face's region,
    trained on real faces; recon/mediapipe_landmarks.py), "regressor" (the paper's 3D shape
    regressor, trained on renders of the face model) or "hybrid" (the mesh detects, restarts
    and checks; with a track the regressor's landmarks drive E2D where they agree with the
    mesh's, ``hybrid_max_nme_pct``). Chosen by ``facerecon bench real`` and ``bench tracking``:
    on real photographs (faces-68, 43 faces at 30-80 px) mediapipe finds 98 % at NME 4.5-4.9 %,
    the regressor 70-88 % at NME 29-37 %. On renders of the model itself the regressor is the
    more precise; validation split (5 subjects x 100 frames), RMSE (px) / lost (%) / median
    rotation (deg) at 1.5 / 1.75 / 2.0 / 2.5 m: mediapipe 1.23 / 1.36 / 1.27 / 1.19, 1.2 / 1.0 /
    2.4 / 5.8, 1.81 / 1.75 / 1.54 / 1.64; hybrid (measured with the expression carried over,
    which cost the mesh source 0.3-0.4 px) 2.09 / 1.49 / 1.19 / 1.07, 1.4 / 0.8 / 3.2 / 8.0,
    1.87 / 1.80 / 1.56 / 1.89. On the out-of-model renders of ``bench real`` (james, sfm) the
    hybrid is the less precise and lets wrong frames through; a user's recording is never a
    render."""
    evidence: str = "mesh"
    """How a frame's fit is checked against the image: "mesh" (the face-mesh network's face
    presence on the tracked face's region; the mediapipe source's own) or "none" (the fit is
    checked against itself and the depth only, as the paper does)."""
    min_presence: float = 0.5
    """A frame whose face presence (0-1) is below this is lost: the image shows no face where
    the track is (a head seen from behind, a hand, noise)."""
    restart_min_presence: float = 0.7
    """... and a track starts (or restarts after a lost frame) only where the presence is at
    least this: a face seen for the first time needs surer evidence than one already followed
    (hysteresis). On the sfm renders at 2.5 m (a dark-skinned subject turned ~35 deg, presence
    flickering round 0.5) 0.5 let one restarted frame be tracked at 10.2 % NME; 0.7 loses it
    and one more (lost 5.0 -> 6.1 % there), and changes nothing on faces-68 or sven-truedepth
    (0.8: 7.2 % lost). That presence was the region's fault: with ``mesh_roi_retry_scales``
    none of those frames is lost."""
    evidence_depth_tol_m: float = 0.025
    """A visible model vertex agrees with the depth when the measured depth on its ray lies
    within this of it, metres."""
    min_depth_agreement: float = 0.5
    """With depth, a frame is lost when fewer of its visible face vertices (with a depth
    measurement) than this share agree with the depth (a face on a screen or a photo, a fit
    beside the head). The frame's ``confidence`` is presence x agreement."""
    max_evidence_nme_pct: float = 15.0
    """A frame is lost when the fitted face's landmarks lie farther than this from the face
    mesh's own 68 landmarks on the same region
    (``recon.mediapipe_landmarks.landmark_disagreement_pct``: inner-51 NME against the mesh's
    points, per cent): the image shows a face there, but not where the fit put its features.
    With the mesh as the source the fit lies 5-11 % from it on validation renders at
    1.5-2.5 m; there, on a turned head, the eye-corner distance is lengthened by the fit's own
    foreshortening (1-3x; a ratio of two lengths of the fit, so a fit of the wrong size gains
    nothing). On sven-truedepth's first, profile frames the plain NME read 15-21 % and lost 10
    of 90 frames, with the lengthening 1 (98.9 % tracked, the fused face 1.72 mm from the depth,
    1.45 mm from ``Expected.ply``, with ``identity.max_turn_deg`` keeping those frames out of
    the identity). The regressor's check keeps the plain NME: lengthened, its james renders
    kept 21 / 26 / 20 frames tracked over 10 % NME against 7 / 7 / 8.
    Before that: profile frames 19-21 %, lost; measured with the expression still carried over
    from frame to frame, the fused face then lay 1.36 mm from ``Expected.ply``, and 4.72 mm with
    the mesh source's frames not checked and the disagreement taken over the face's box size
    instead of the eye corners). For the regressor it
    is a blunt check: the mesh's own 68 points lie 7-10 % from the model's landmark definitions
    on renders, so the regressor, right there, is 8-19 % from them, as far as it is on real
    faces where it is wrong. Measured with the regressor source (faces-68, all widths: 135
    frames it would report tracked, 132 of them over 10 % NME; one validation render per
    distance at 1.5 / 2.0 / 2.5 m): bound 12 %: 8 wrong kept, renders lose 20 / 43 / 36 %;
    **15 %: 17 wrong kept, renders lose 2 / 20 / 5 %**; 20 %: 36 kept, renders lose none.
    Eyes, nose and mouth alone separate no better."""
    evidence_points: int = 300
    """Visible face vertices sampled for the depth agreement."""
    mesh_offsets: bool = True
    """Move the face mesh's 68 points by ``MP_68_OFFSET`` (recon/mediapipe_landmarks.py), where
    people annotate them on real photographs (measured on the training split of faces-68 by
    scripts/derive_mediapipe_offsets.py; False: the mesh points as mapped on renders)."""
    second_pass: bool = True
    """``facerecon run`` tracks the recording twice: first with the identity adapting (into
    ``OUT/pass1/``, resumable on its own), then from the first frame again with the first
    pass's final identity fixed; ``OUT/track.json`` is the second (False: one pass, twice as
    fast). The frames tracked while the identity was still adapting (the first 100) carry its
    error into their pose and expressions, and are otherwise fused with a face shape they were
    not tracked with. The benchmark's tracker methods run the same way
    (``pipeline.bench._track_method``). Validation, one pass -> two: the performance
    recordings (9 x 150 frames a distance) median channel correlation 0.702 / 0.723 / 0.726 ->
    0.714 / 0.760 / 0.751 at 1.5 / 2.0 / 2.5 m, largest false activity 0.048 / 0.047 / 0.045 ->
    0.042 / 0.040 / 0.044, moved-weight MAE 0.1009 / 0.1078 / 0.1160 -> 0.1006 / 0.1078 /
    0.1158, largest |bias| 0.205 / 0.234 / 0.247 -> 0.216 / 0.245 / 0.259 (the smiles read a
    little less), median rotation (median of the recordings') 1.205 -> 1.155 deg at 1.5 m and
    1.281 -> 1.160 at 2.5 m, landmark RMSE 0.841 -> 0.822 and 0.610 -> 0.585 px; the Surrey
    Face Model subjects (seeds 320-327) RMSE 2.219 / 1.742 / 1.471 -> 2.206 / 1.716 / 1.436 px,
    smile read 0.80 / 0.77 / 0.78 -> 0.80 / 0.81 / 0.81, ``surprise`` -> ``jawOpen`` 0.81 /
    0.82 / 0.74 -> 0.87 / 0.88 / 0.80, brows up 0.64 / 0.71 / 0.74 -> 0.66 / 0.71 / 0.72; close
    range (seeds 200-201) at 0.5 / 0.6 / 0.9 m 2.437 / 1.769 / 1.138 -> 2.210 / 1.707 / 1.113
    px, none lost either way; with the true identity given instead (2.0 m) the median was 0.778.
    Earlier (before the mediapipe source and the identity's prior of 2) it cost the synthetic
    validation split 0.0-0.4 deg and was off; on sven-truedepth it then took the posed fused
    face 2.86 -> 1.41 mm from each frame's depth."""
    read_blinks: bool = True
    """With the mediapipe source, read each eye's closure from the image (:mod:`recon.eyes`,
    where the refined face's eyes lie when open): its reading replaces the refined
    ``eyeBlink_L/R``. The landmarks do not see blinks at these distances."""
    expression_smoothing_s: float = 0.033
    """Once every frame is tracked, each expression weight's curve is averaged over time with
    a Gaussian of this standard deviation (seconds), centred on each frame, within each run of
    consecutive tracked frames (:mod:`recon.smoothing`; 0: the per-frame weights).
    ``track.json``'s ``e`` is the smoothed reading, ``e_raw`` the frame's own fit (which its
    ``landmarks_2d`` were drawn with). Chosen on the validation split's performance recordings
    (3 x 150 frames a distance at 30 frames/s), median channel correlation at 1.5 / 2.0 / 2.5 m:
    0: 0.49 / 0.45 / 0.28; 0.023 s: 0.54 / 0.54 / 0.35; **0.033 s (one frame): 0.56 / 0.56 /
    0.37**; 0.05 s: 0.54 / 0.55 / 0.38; 0.067 s: 0.51 / 0.52 / 0.38 (``jawOpen`` 0.89 / 0.91 /
    0.86 -> 0.87 / 0.90 / 0.88, ``eyeBlink_L`` 0.64 / 0.63 / 0.53 -> 0.64 / 0.65 / 0.58 at
    0.033 s; wider, the jaw and the blinks are averaged away)."""
    expression_smoothing_held_s: float = 0.133
    """... and the width for the weights a face holds (smiles, brow raises and frowns, the
    mouth drawn aside: :data:`recon.face_model.HELD_WEIGHTS`), which move over tenths of a
    second to seconds where a syllable or a blink takes 0.1-0.3 s. Chosen on the validation
    performances with renderer 2 (9 x 150 frames a distance; the other weights at 0.033 s),
    median channel correlation at 1.5 / 2.0 / 2.5 m: 0.033 s: 0.690 / 0.678 / 0.614; 0.1 s:
    0.695 / 0.694 / 0.646; **0.133 s (4 frames): 0.695 / 0.696 / 0.651**; 0.167 s: 0.695 /
    0.696 / 0.653 (moved-weight MAE 0.1032 / 0.1136 / 0.1221 -> 0.1044 / 0.1142 / 0.1225 at
    0.133 s: a held smile's edges soften). The smiles went 0.69 -> 0.74 and the inner brows
    0.55 -> 0.63 at 2.5 m. Wider for the fast weights as well cost the jaw and the blinks
    (0.05 s for them: 0.683 / 0.689 / 0.650). The cost: a raised-cosine raise of 1 s keeps 0.85
    of its height, of 0.5 s 0.61, a quick brow flash of 0.3 s 0.42 (the benchmark's brow
    events last 1-2 s, its smiles 1.6-3.6 s)."""
    blink_window: int = 45
    """Frames of the track whose median eye readings are the open eye's."""
    blink_min_frames: int = 8
    """No blink reading before the track has this many frames."""
    blink_floor: float = 0.4
    """Drops of an eye reading (share of the open eye's) up to this read as 0: the open eye's
    wobble. Chosen on the validation performances (9 a distance at 1.5 / 2.0 / 2.5 m; the
    readings of their tracks replayed, eyes smoothed as the bench does): the two eyes' mean
    correlation with the true blinks, each cue alone / both averaged, 0.3: 0.750 / -, 0.35:
    0.762 / 0.801, **0.4: 0.767 / 0.805**, 0.45: 0.769 / 0.804, 0.5: 0.759 / -; 0.25 (the
    earlier default, for the contrast alone): 0.730 / -."""
    blink_ceiling: float = 0.2
    """Drops within this of 1 read as 1 (a closed eye keeps some contrast)."""
    blink_reread: bool = True
    """Once the recording is tracked, read each frame's blinks again from its eye readings
    against the median of those of the ``blink_window`` frames centred on it (past and future,
    within its run of tracked frames; :func:`recon.smoothing.reread_blinks`) instead of the
    frames before it, with ``blink_reread_floor``: an open eye's readings change with the head's
    turn and the light (the median of the 45 around a frame, left eye's contrast, moved within
    one validation recording by up to a factor 1.9: 0.17-0.32), and a reference from both
    sides of the frame is nearer the eye's look at that moment. Validation performances (9 at
    1.5 and 9 at 2.0 m, seeds 250-258; the readings of their tracks replayed, expressions
    smoothed as ``facerecon run`` writes them), ``eyeBlink_L`` / ``_R`` correlation with the
    truth at 1.5 / 2.0 m: the track's own reading 0.772 / 0.876 and 0.792 / 0.841; centred, floor
    0.4: 0.794 / 0.899 and 0.829 / 0.942; **0.3: 0.824 / 0.923 and 0.861 / 0.947** (false
    activity 0.002 / 0.003; median channel correlation 0.715 -> 0.742 at 1.5 m and 0.760 ->
    0.769 at 2.0 m); 0.35: 0.808 / 0.911 and 0.846 / 0.945; the frames before it with
    floor 0.3: 0.758 / 0.818 and 0.782 / 0.796 (false activity 0.010-0.011). ``e_raw`` in
    ``track.json`` keeps the reading made while tracking."""
    blink_reread_floor: float = 0.3
    """``blink_floor`` of :attr:`blink_reread`."""
    read_brows: bool = True
    """On by default since the reader finds the brow's band as the samples darker than the skin on
    both sides (:func:`recon.brows.brow_height`; the darkest sample had been the eye or the
    forehead's shading coming into the span on some faces) and keeps a raise only where the
    refinement sees one too (:attr:`brow_fit_gate`). Before both, on ``bench real``'s three Surrey
    Face Model test subjects, it took ``surprise`` -> brows up from 0.67 / 0.71 / 0.67 to 0.56 /
    0.48 / 0.08 at 1.5 / 2.0 / 2.5 m; 20 more SFM validation subjects (seeds 328-347) showed it at
    2.5 m (seeds 338-347: 0.65 -> 0.31), and why (:mod:`recon.brows`). With both (chosen on
    validation, :attr:`brow_fit_gate`), those three test subjects read 0.40 / 0.64 / 0.56 (0.49 /
    0.71 / 0.69 against their brow landmarks' true rise), and the nine ``bench real`` scores since
    (``pipeline.bench_scans.SFM_SEEDS``) 0.65 / 0.68 / 0.57 (0.67 / 0.68 / 0.60): under 0.6 at
    2.5 m, where 14-28 validation subjects read 0.723 / 0.745 / 0.633 against 0.639 / 0.631 /
    0.569 off.

    With :attr:`read_blinks`, read each brow's height from the image as well
    (:mod:`recon.brows`: where the brow's dark band lies against the fitted face's brow
    landmarks at rest), and, once the track is finished, each brow's raise from it: it replaces
    the refined ``browInnerUp_X`` and ``browOuterUp_X`` (both set to it; the frown,
    ``browDown_X``, stays as refined: a unit frown moves the brow's landmarks down by a
    quarter of a unit raise's move, within the height's wobble). Chosen on the validation
    performances (9 a distance, seeds 250-258) and the Surrey Face Model validation subjects (8
    x 60 frames, seeds 320-327). Performances at 1.5 / 2.0 / 2.5 m, median channel correlation
    / largest |bias| / largest false activity / moved-weight MAE: off 0.820 / 0.108 / 0.048 /
    0.0796, 0.838 / 0.113 / 0.038 / 0.0873, 0.806 / 0.110 / 0.065 / 0.0987; on, against the
    median height of the window and a floor of 0.15: 0.887 / 0.108 / 0.040 / 0.0672, 0.882 /
    0.113 / 0.038 / 0.0741, 0.834 / 0.110 / 0.065 / 0.0837 (``browInnerUp_L`` correlation 0.81 /
    0.84 / 0.81 -> 0.96 / 0.95 / 0.92, its false activity 0.048 / 0.028 / 0.037 -> 0.013 /
    0.013 / 0.025; the largest |bias| is the frown's and the smile's, the largest false
    activity the smile's); **against the window's lower quartile and a floor of 0.25**
    (:attr:`brow_rest_quantile`, :attr:`brow_floor`): MAE 0.0655 / 0.0728 at 1.5 / 2.0 m, the
    brows' false activity 0.011-0.017. The SFM subjects hold their expression for most of a
    60-frame recording, where the median is a raised brow's: ``surprise`` -> brows up 0.692 /
    0.692 at 2.0 / 2.5 m off, 0.640 / 0.640 against the median, **0.691 / 0.729** against the
    window's lower quartile. The frown read from the height as well (median, 0.15): 0.887 /
    0.082 / 0.124 / 0.0615, 0.882 / 0.113 / 0.155 / 0.0708 at 1.5 / 2.0 m (its false activity
    0.12 / 0.15)."""
    brow_span: float = 0.25
    """How far up and down from the brow's rest landmarks :mod:`recon.brows` looks for its dark
    band, eye distances."""
    brow_window: int = 151
    """Frames around a frame (centred, within its run of tracked frames) whose heights give the
    brow's at rest (:attr:`brow_rest_quantile`). Validation performances (150 frames each,
    the median as the rest), moved-weight MAE at 1.5 / 2.0 m: 91: 0.0709 / 0.0778; **151:
    0.0672 / 0.0741**; 301 (the whole recording): 0.0673 / 0.0748."""
    brow_min_frames: int = 30
    """No brow reading for a frame with fewer heights around it."""
    brow_rest_quantile: float = 0.25
    """The quantile of the window's heights taken as the brow at rest (see :attr:`read_brows`).
    Validation performances with a floor of 0.25, moved-weight MAE / ``browInnerUp_L`` false
    activity at 1.5 / 2.0 m: 0.2: 0.0655 / 0.0730, 0.017 / 0.021; **0.25: 0.0655 / 0.0728,
    0.014 / 0.016**; 0.3: 0.0657 / 0.0726, 0.011 / 0.012 (SFM ``surprise`` -> brows up 0.645 /
    0.701 at 2.0 / 2.5 m, against 0.691 / 0.729 at 0.25). The cost: brows held raised for more
    than three quarters of the window are taken for the rest, and read 0."""
    brow_fit_gate: float = 0.005
    """A brow's raise read from the image stands only where the refinement (the fit to the
    landmarks and the depth) sees a raise of at least this too (the mean of the brow's
    ``browInnerUp_X`` and ``browOuterUp_X``); elsewhere the raise is 0. The image and the fit
    err in different ways (a dark band that is not the brow, a lowered brow taken for the rest;
    the face mesh's face-dependent brow offset), and agree where a brow really rises.
    The refinement's sparse prior leaves a brow it sees no raise in at 0, so a small gate is
    "the fit sees any raise". Validation, the Surrey Face Model subjects' ``surprise`` -> brows
    up at 1.5 / 2.0 m (14 subjects, seeds 320-333) and 2.5 m (28, seeds 320-347), the lowest
    of their groups of three in brackets: without the reader 0.639 (0.64) / 0.631 (0.62) /
    0.569 (0.16); the reader without a gate 0.751 (0.33) / 0.745 (0.51) / 0.517 (0.35);
    **0.005: 0.723 (0.61) / 0.745 (0.66) / 0.633 (0.49)**; 0.01: 0.701 / 0.727 / 0.636; 0.02:
    0.681 / 0.709 / 0.639; 0.05: 0.661 (0.44) / 0.701 (0.56) / 0.637 (0.38); the reader
    capped at twice the refined raise instead: 0.648 / 0.658 / 0.639. The performances'
    moved-weight MAE at 1.5 / 2.0 m: without the reader 0.0796 / 0.0873, without a gate 0.0655
    / 0.0728, **0.005: 0.0659 / 0.0735**, 0.05: 0.0658 / 0.0738, capped: 0.0677 / 0.0777."""
    read_frowns: bool = True
    """With :attr:`read_brows`, read each brow's frown (``browDown_X``) from the image too
    (:func:`recon.brows.frown_weights`): with :attr:`read_frown_ends`, from the brows' inner
    ends where the height agrees (:attr:`frown_height_gate`), and from its height: the
    window's :attr:`frown_rest_quantile` of the heights less the frame's, over the unit frown's
    move, under :attr:`brow_floor` 0, kept only where the refined ``browDown_X`` is at least
    :attr:`brow_fit_gate`; the larger of the two (where neither reads, it stays as refined).
    The figures below are the height's alone, before the inner ends.
    The face mesh hardly follows a frown: refined alone it read at half its size
    (bias -0.11 / -0.10 at 1.5 / 2.0 m). Chosen on the validation performances (9 a distance,
    seeds 250-258; the captured readings of the default's tracks re-read), moved-weight MAE /
    ``browDown_L`` correlation / bias / largest false activity of either frown at 1.5 / 2.0 m:
    off: 0.0659 / 0.0735, 0.56 / 0.66, -0.108 / -0.096, 0.001 / 0.008; read without the gate
    (median, floor 0.25): 0.0592 / 0.0693, but false activity 0.107 / 0.147; **gated, median,
    floor 0.25: 0.0636 / 0.0705, 0.64 / 0.69, -0.082 / -0.062, 0.009 / 0.038**; the gate at
    0.01: 0.0639 / 0.0711; the rest at the 0.4 quantile: 0.0644 / 0.0716, at 0.6: 0.0632 /
    0.0700 with false activity 0.018 / 0.065, at 0.75: 0.0626 / 0.0692 with 0.026 / 0.085;
    floor 0.15: 0.0635 / 0.0704, 0.35: 0.0639 / 0.0710; at 2.5 m (gated, median, 0.25) 0.0829 ->
    0.0807, the frowns' false activity 0.016 -> 0.048 / 0.058 (the smile's 0.065 the largest
    either way). Tracked so (each frame's own unit frown): MAE **0.0636 / 0.0707**, largest
    |bias| 0.108 -> 0.082 at 1.5 m (now the smile's), ``browDown_L`` 0.56 / 0.66 -> 0.60 / 0.65,
    bias -0.079 / -0.061; ``browDown_R`` 0.55 / 0.64 -> 0.49 / 0.47, bias -0.080 / -0.051, false
    activity 0.010 / 0.039; pose and every other weight as off. The test split (``bench
    tracking``, README's "Known limits") read the frown at its size too, but noisier from 2.0 m
    (its correlation 0.54 -> 0.39-0.45, false activity up to 0.049, 0.075 at 2.5 m)."""
    frown_rest_quantile: float = 0.5
    """The quantile of the window's heights taken as the brow at rest for the frown (see
    :attr:`read_frowns`): a frown lowers the brow from its rest, so the rest is taken higher
    than the raise's (:attr:`brow_rest_quantile`)."""
    read_frown_ends: bool = False
    """With :attr:`read_frowns`, read the frown from the brows' inner ends too (see
    :attr:`frown_height_gate`). Off by default: chosen on the validation split, where it helped
    at every distance (figures under :attr:`frown_height_gate`), the test split's ``bench
    tracking`` then read the frown's false activity at 0.022 / 0.045 / 0.064 / 0.090 at 1.5 /
    1.75 / 2.0 / 2.5 m (the largest false activity 0.0494 -> 0.064 at 2.0 m, over the 0.05
    target that was met), for a frown bias of -0.035 / -0.013 / +0.003 / +0.013 (was -0.056 /
    -0.039 / -0.028 / ...) and a moved-weight MAE 0.054 / 0.057 / 0.061 / 0.072 (was 0.0560 /
    0.0575 / 0.0618 / 0.0720); and on the Surrey Face Model validation subjects at rest it read
    more frown too (0.057 / 0.132 -> 0.081 / 0.173 at 2.0 / 2.5 m). A gate that keeps it from
    reading noise as a frown beyond 1.75 m is the next step."""
    frown_height_gate: float = 0.05
    """The frown read from the brows' inner ends (:func:`recon.brows.frown_weights`: a frown
    draws them together) is kept for a brow only where its height too reads at least this much
    of a unit frown under the window's :attr:`frown_rest_quantile` of its heights (below 0: no
    gate); each frame's frown is the larger of that reading and the height's own (which keeps
    :attr:`brow_fit_gate`). The face mesh hardly moves with a rendered frown, so the fit's gate
    let the height's reading through on a third of the frames frowning over 0.5 at 1.5 m and on
    a tenth of those at 0.3-0.5. Chosen on the validation performances (9 a distance, seeds
    250-258, tracked twice) and the Surrey Face Model validation subjects (seeds 320-327, 60
    frames at 1.5 / 2.0 / 2.5 m: the correlation of the frown weights with how far each
    frame's true expressions draw the inner brow landmarks together, ``bench real``'s
    ``brows drawn together -> frown``). Moved-weight MAE at 1.5 / 1.75 / 2.0 / 2.5 m, height
    only (before): 0.0530 / 0.0549 / 0.0610 / 0.0714, ``browDown_L`` correlation 0.47 / 0.59 /
    0.63 / 0.53, bias -0.086 / -0.069 / -0.069 / -0.041, false activity 0.006 / 0.015 / 0.017
    / 0.045; SFM 0.448 / 0.371 / 0.366. **0.05, the larger of both: 0.0482 / 0.0525 / 0.0586 /
    0.0705, 0.83 / 0.78 / 0.79 / 0.59, -0.054 / -0.046 / -0.045 / -0.015, 0.008 / 0.021 / 0.025
    / 0.062; SFM 0.462 / 0.381 / 0.317** (``anger`` over 0.5 read at 0.41 / 0.37 / 0.37, the
    SFM at rest 0.004 / 0.081 / 0.173); 0.1: 0.0484 / 0.0525 / 0.0587 / 0.0706. The inner ends
    alone (no height reading): 0.05: 0.0500 / 0.0549 / 0.0609 / 0.0731, 0.86 / 0.84 / 0.81 /
    0.54, but SFM 0.474 / 0.439 / 0.252 with ``anger`` read at 0.03-0.05 (the painted SFM
    brows' inner ends lie 0.15 eye distances apart, which its ``anger`` narrows hardly at all
    in the image, where the height reader sees it at 0.35-0.39); no gate: 0.29 / 0.19 / 0.16 /
    0.03 correlation (a raised brow read as drawn together) and SFM 0.19 / 0.18 / 0.17. Without
    any image reading (:attr:`read_frowns` off) the SFM read is 0.653 / 0.645 / 0.558 but the
    ICT renders' frown 0.56 / 0.58 correlation and -0.109 / -0.104 bias at 1.5 / 1.75 m."""
    rest_smiles: bool = True
    """Take each frame's smile from the face's own mouth at rest
    (:func:`recon.smoothing.rest_weights`: less the :attr:`smile_rest_quantile` quantile of the
    smile over the :attr:`smile_window` frames around it). Some faces' mouths at rest read as a
    little smile, the same amount all through a recording (validation performances at 1.5 m,
    ``e_contour_weight`` 0: 0.01-0.17 of smile where there is none, by subject), and that was
    the smile's false activity. Validation performances (as ``e_contour_weight``, which is 0),
    at 1.5 / 1.75 / 2.0 / 2.5 m, largest |bias| / largest false activity / moved-weight MAE: off:
    0.086 / 0.069 / 0.070 / 0.074, 0.066 / 0.048 / 0.039 / 0.070, 0.0561 / 0.0567 / 0.0614 /
    0.0723; **on (0.05): 0.086 / 0.069 / 0.086 / 0.110, 0.037 / 0.033 / 0.039 / 0.045, 0.0530
    / 0.0550 / 0.0610 / 0.0714** (the |bias| at 1.5 / 1.75 m the frown's; the smile's -0.006 /
    -0.043 / -0.070 / -0.074 off, on down to -0.110 at 2.5 m, where the face mesh's smile is
    short and its rest noisier); the quantile 0.1: MAE 0.0531 / 0.0553 / 0.0611 / 0.0716; on
    with the contour at 1: 0.0556 / 0.0585 / 0.0642 / 0.0743. The Surrey Face Model validation
    renders (20 subjects, 60 frames each, holding an expression for most of it): ``happiness``
    -> smile 0.730 / 0.749 -> **0.831 / 0.777** at 2.0 / 2.5 m (what other expressions' mouth
    corners read as a smile is taken away too). The cost: a smile held for more than 19 in 20
    frames of the window is taken for the mouth at rest and reads 0, as a brow held raised
    does (:attr:`brow_rest_quantile`); a photograph or a run of fewer than
    :attr:`smile_min_frames` frames keeps its smile as tracked."""
    rest_mouth: bool = True
    """Take each frame's ``jawOpen``, ``mouthLeft`` and ``mouthRight`` from the face's own rest
    as the smile (:func:`recon.smoothing.rest_weights`; the smile's window and quantile): some
    faces' shut mouths read a little open (the face mesh's chin points sit ~1 px low on a shut
    mouth, see ``refine.e_chin_weight``) or drawn a little to one side, all through a recording.
    Chosen on the validation performances (36, seeds 250-258 at 1.5 / 1.75 / 2.0 / 2.5 m, the
    default's captured tracks finished as ``facerecon run`` does), off -> **on**: moved-weight
    MAE 0.0530 / 0.0549 / 0.0610 / 0.0714 -> **0.0515 / 0.0539 / 0.0598 / 0.0702**; median
    channel correlation 0.915 / 0.904 / 0.867 / 0.826 -> 0.921 / 0.910 / 0.887 / 0.833;
    ``jawOpen`` correlation 0.93 / 0.92 / 0.89 / 0.85 -> 0.96 / 0.94 / 0.93 / 0.89, bias +0.012
    / +0.003 / +0.009 / +0.013 -> -0.004 / -0.008 / -0.009 / -0.006, false activity 0.029 /
    0.024 / 0.033 / 0.045 -> 0.011 / 0.012 / 0.015 / 0.024; ``mouthRight``'s 0.035 / 0.033 /
    0.039 / 0.045 -> 0.025 / 0.024 / 0.027 / 0.028 (``mouthLeft``'s alike). The jaw alone: MAE
    0.0520 / 0.0543 / 0.0600 / 0.0705; the quantile 0.1 / 0.2 instead of the smile's 0.05:
    within 0.0002 of it, the jaw's bias -0.011 / -0.020 at 2.5 m; a window of 301 frames: the
    same; the pucker, funnel and ``mouthClose`` too: no change (their rest reads 0). The Surrey
    Face Model validation renders (8 subjects, seeds 320-327, 60 frames holding an expression
    for most of them) at 1.5 / 2.0 / 2.5 m: ``surprise`` -> ``jawOpen`` 0.861 / 0.884 / 0.779 ->
    0.932 / 0.938 / 0.785, their other reads unchanged. The cost is the smile's: a jaw held open
    through more than 19 in 20 frames of the window reads shut."""
    smile_rest_quantile: float = 0.05
    """The quantile of the smile's weights around a frame taken as the mouth at rest (see
    :attr:`rest_smiles`)."""
    smile_window: int = 151
    """Frames around a frame (centred, within its run of tracked frames) whose smile weights
    give the rest (:attr:`smile_rest_quantile`)."""
    smile_min_frames: int = 30
    """No smile rest for a frame with fewer frames around it: its smile stays as tracked."""
    read_smiles: bool = False
    """Read the smile from the image too (:mod:`recon.smiles`: the mouth as its own rest
    appearance would look with the face model's smile, against the frame) and, where the
    finished smile reads at least :attr:`smile_photo_gate`, take the larger of the two
    (:func:`recon.smoothing.read_smiles`; the image's reading less its own rest, as
    :attr:`rest_smiles`). The face mesh follows a rendered smile's corners at 0.5-0.9 of their
    move, face by face, and the smile reads short there; the image reading does not share
    that. Off by default: on faces whose smile is not the face model's it costs a little of the
    smile's read, and it is not yet measured on the test split's real-faces suite. Validation
    performances (9 a distance, seeds 250-258, tracked twice and finished as ``facerecon run``
    finishes them), at 1.5 / 1.75 / 2.0 / 2.5 m: ``mouthSmile_L`` bias -0.038 / -0.067 /
    -0.086 / -0.110 -> +0.032 / +0.014 / +0.010 / -0.006 (``_R`` +0.043 / +0.025 / +0.022 /
    +0.007), correlation 0.955 / 0.951 / 0.950 / 0.920 -> 0.967 / 0.956 / 0.951 / 0.901, false
    activity 0.030 / 0.021 / 0.024 / 0.032 -> 0.032 / 0.023 / 0.026 / 0.039, moved-weight MAE
    0.0515 / 0.0539 / 0.0598 / 0.0702 -> 0.0503 / 0.0505 / 0.0541 / 0.0636 (half of always
    neutral: 0.0676; the largest |bias| left is the frown's, -0.086 at 1.5 m). The image's
    reading alone (no gate) read talking and turned heads as a little smile: false activity
    0.050-0.091. The Surrey Face Model validation subjects (seeds 320-327, 60 frames), whose
    ``happiness`` is not the face model's smile and which the image alone reads at 0.24-0.49
    where it is over 0.5: ``happiness -> smile`` 0.886 / 0.864 / 0.849 -> 0.837 / 0.826 /
    0.750 at 1.5 / 2.0 / 2.5 m (their other reads as without it at 1.5 and 2.0 m). ~60 ms a
    frame after the track on this machine (measured with each frame read twice; now once)."""
    smile_photo_gate: float = 0.1
    """With :attr:`read_smiles`: the finished smile (each side) from which the image's reading
    may raise it (the image alone reads talking and a turned head as a little smile: false
    activity 0.05-0.09 on the validation performances)."""
    smile_photo_rest_frames: int = 20
    """With :attr:`read_smiles`: how many frames of the :attr:`smile_window` round a frame (the
    least smile plus ``jawOpen``) make the mouth's rest appearance."""
    brow_floor: float = 0.25
    """A raise read under this is 0 (the height's frame-to-frame wobble). Validation
    performances, against the window's lower quartile, moved-weight MAE / ``browInnerUp_L``
    false activity at 1.5 / 2.0 m: 0.2: 0.0668 / 0.0741, 0.027 / 0.027; **0.25: 0.0655 /
    0.0728, 0.014 / 0.016**; 0.3: 0.0652 / 0.0723, 0.007 / 0.010 (the raise's bias -0.016 /
    -0.014 against -0.007 / -0.007; SFM as 0.25)."""
    mesh_fit_iters_tracking: int = 0
    """With a track, the mediapipe source's P* is the last frame's refined (R, T) with a neutral
    expression, moved by this many Gauss-Newton steps of eq. 7 towards the mesh's landmarks (its
    D then makes ``Pi_p(S(P*)) + D`` the mesh's landmarks either way). A fresh fit to 68
    landmarks each frame is ~10 degrees off (pose and expression trade against each other in
    2D), and the refinement's data-fidelity term and 3 alternations of ICP pairs do not undo it.
    Measured on validation renders (seed 200, 60 frames; the expression then carried over), RMSE
    (px) / median rotation (deg) / translation (mm) at 1.5 / 2.0 / 2.5 m: 5 steps 1.40 / 1.22 /
    1.25, 2.7 / 3.2 / 3.7, 4.3 / 5.6 / 8.0; 1 step 1.50 / 1.18 / 1.29, 2.5 / 2.6 / 3.0; **0:
    1.14 / 0.97 / 1.02, 0.8 / 1.3 / 1.4, 2.1 / 2.6 / 4.0**. The expression is not carried over:
    started from (and pulled towards, ``alpha_e``) the last frame's, it drifted to explain the
    mesh's landmark biases (expression MAE 0.21-0.34 on 7 validation recordings against 0.03 for
    always neutral); from neutral, 0.03-0.07, with RMSE 0.78-1.02 against 0.96-1.49 px.
    Validation split (5 x 100 frames), RMSE / median rotation / translation at 1.5 / 1.75 / 2.0
    / 2.5 m: carried over 1.64 / 1.67 / 1.54 / 1.40, 1.44 / 1.24 / 1.59 / 2.05, 2.3 / 2.4 / 2.8
    / 4.6; **neutral 1.23 / 1.36 / 1.27 / 1.19, 1.81 / 1.75 / 1.54 / 1.64, 1.9 / 2.1 / 2.2 /
    4.0**. A restart (no track) fits 5 steps from the detection."""
    mesh_carry_smile: float = 0.8
    """With a track, the mediapipe source's P* keeps this fraction of the last frame's smile
    (``mouthSmile_L/R``, ``recon.face_model.SMILE_WEIGHTS``) instead of starting it neutral
    (0: neutral, as every other weight; see ``mesh_fit_iters_tracking`` for why the others are
    not carried). The refinement's pull towards P* (``refine.alpha_e_performance``) then holds a
    held smile where it was instead of drawing it towards neutral every frame: a smile is held
    for seconds, is the largest weight a performance moves, and little else reads as one (its
    false activity was 0.02). Chosen on the validation performances (9 a distance, tracked
    twice, with ``refine.e_l1_jaw_scale`` 4), median channel correlation / largest |bias| /
    largest false activity / moved-weight MAE at 1.5 m; 2.0 m: 0: 0.808 / 0.133 / 0.044 /
    0.0847; 0.823 / 0.159 / 0.035 / 0.0930; **0.8: 0.820 / 0.108 / 0.048 / 0.0796; 0.838 /
    0.113 / 0.038 / 0.0873**; 1: 0.820 / 0.109 / 0.050 / 0.0787; 0.842 / 0.097 / 0.039 /
    0.0854 (2.5 m, 0 -> 1: 0.801 / 0.153 / 0.051 / 0.1038 -> 0.809 / 0.096 / 0.069 / 0.0974).
    The smile's bias at 1.5 m -0.133 -> -0.082 -> -0.069, its false activity 0.023 -> 0.040 ->
    0.045; the brows' false activity rose with it, 0.043 -> 0.047 -> 0.050, and the pose at 2.0
    m moved, RMSE / median rotation / translation 0.598 px / 1.39 deg / 1.96 mm -> 0.586 / 1.45
    / 2.09 -> 0.582 / 1.50 / 2.21: 0.8 for the false activity's margin under 0.05 (a small one:
    on the test split the brows' read 0.053 at 1.5 m with it, see the README's known limits).
    Every weight carried (0.9, 1.5 m: the jaw's false activity 0.063, the brows' 0.065) drifts
    as ``mesh_fit_iters_tracking`` found."""
    hybrid_max_nme_pct: float = 12.0
    """``landmarks`` "hybrid": with a track, the shape regressor's landmarks (one pass from the
    last frame's pose) drive E2D when they lie within this of the face mesh's (inner-51 NME
    against the mesh's points, per cent); else the mesh's do. A restart is always the mesh's."""
    mesh_attention: bool = True
    """Read the face mesh's final region again with mediapipe's attention model
    (:class:`recon.face_mesh.AttentionMesh`: the lips' and eyes' contours re-read at a finer
    scale) and take its landmarks for ``mesh_attention_parts`` (with their own offsets,
    :data:`recon.mediapipe_landmarks.MP_68_OFFSET_ATTENTION`) where they lie within
    ``mesh_attention_max_nme_pct`` of the plain model's; the plain pass keeps the presence, and
    the other landmarks are mixed from both (``mesh_attention_blend``). Faces whose region is
    wider than ``mesh_attention_max_roi_px`` are not read again. ~5 ms a frame. Validation
    performances (seeds 250-258) at 1.5 / 2.0 / 2.5 m, off -> on (lips and eyes, bound 6 %, the
    other landmarks the plain model's): moved-weight MAE 0.0636 / 0.0707 / 0.0810 ->
    0.0592 / 0.0673 / 0.0759; every landmark from it (the test split's `bench real` then
    reported frames `tracked` more than 10 % NME off, and the SFM's `surprise -> brows up`
    fell): 0.0568 / 0.0664 at 1.5 / 2.0 m. faces-68's training split NME 5.56 / 5.18 / 4.95 /
    5.11 -> 5.48 / 4.95 / 4.81 / 4.91 % at 30 / 40 / 55 / 80 px; close range (validation seeds
    250-253) RMSE 2.20 / 1.69 -> 2.56 / 1.79 px at 0.5 / 0.6 m (``DEVELOPERS.md``)."""
    mesh_attention_parts: str = "lips_eyes"
    """With ``mesh_attention``: which of the 68 landmarks the attention model gives ("all",
    "lips_eyes": 36-67, "lips": 48-67); the others stay the plain model's."""
    mesh_attention_max_nme_pct: float = 6.0
    """With ``mesh_attention``: the attention model's 68 are used only where they lie within
    this of the plain model's on the same region (inner-51 NME, per cent); else the frame keeps
    the plain model's. The two lie 3.0-3.4 % apart (median), 6.2-8.4 % at the 99th percentile
    (validation renders at 2.0 / 2.5 m, ICT-FaceKit and SFM); the bound changed no validation
    figure (every landmark from it: MAE 0.0567 / 0.0664 -> 0.0568 / 0.0664 at 1.5 / 2.0 m)."""
    mesh_attention_max_roi_px: float = 200.0
    """With ``mesh_attention``: the attention model reads only faces whose face mesh region
    (``mesh_roi_scale`` x the face's extent) is at most this wide, pixels (0: any size); larger
    faces keep the plain model's landmarks. The region is ~140 px / distance (m) for an adult
    face at f = 525 px. Close range, validation seeds 250-253, RMSE at 0.5 / 0.6 m: plain 2.20
    / 1.69 px, with the attention model 2.99 / 1.91 (blend 0.5), at 0.9 / 1.2 m 1.058 / 0.782
    against plain 1.052 / 0.800: 200 px (~0.7 m) lies between (``DEVELOPERS.md``)."""
    mesh_attention_blend: float = 0.5
    """With ``mesh_attention``: the attention model's share in the landmarks outside
    ``mesh_attention_parts``, and in every landmark where the two models lie further apart than
    ``mesh_attention_max_nme_pct`` (0: the plain model's; 0.5: the mean of the two). Validation
    performances MAE at 1.5 / 2.0 / 2.5 m 0 -> 0.5: 0.0592 / 0.0673 / 0.0759 -> 0.0583 / 0.0664
    / 0.0752; SFM validation subjects at 2.5 m (seeds 320-346) frames tracked over 10 % NME 5
    -> 3, the mean's 68 nearer their truth than either model's (``DEVELOPERS.md``)."""
    mesh_read_ahead: bool = True
    """Read the next frame's face mesh on a worker thread while this frame is refined (where
    the caller hands :func:`recon.tracker.track_frame` the next image, as ``facerecon run`` and
    the benchmarks do): the landmark step of a tracked frame runs beside the refinement on the
    second core. The read is the one the next frame would make (the region of this frame's
    landmarks, which a tracked frame hands on); where the frame is not tracked it goes unused.
    The track is the same with it off. On this project's 2-core machine two validation
    performance recordings (1.5 / 2.5 m, seeds 250 / 251, both passes) tracked at 21.4 ms a
    frame (mean of three paired runs; 20.3 / 21.5, 22.6 / 18.4, 26.0 / 19.7) against 27.6 with
    neither it nor ``blas_threads`` (28.6 with ``blas_threads`` 1 alone); with the BLAS threads
    left at the library's own count the read-ahead gained nothing (31.6 against 31.5 ms in an
    earlier, slower hour): numpy's BLAS threads took the second core from the face mesh's."""
    blas_threads: int = 1
    """numpy's BLAS threads while a recording is tracked (:func:`recon.tracker.tracking_threads`;
    0: the library's own count, one per core). The threads contend with the face mesh's
    read-ahead thread for the cores (``mesh_read_ahead``); without the read-ahead, one thread
    tracked as fast as the library's count here (28.6 against 27.6 ms, within this machine's
    swing)."""
    mesh_roi_scale: float = 1.5
    """The face mesh's square region is this many times the face's extent (mediapipe's 1.5)."""
    mesh_roi_retry_scales: tuple[float, ...] = (1.25, 1.5)
    """Where the face mesh's presence is below ``restart_min_presence``, it runs again on its
    region grown by each of these factors (each followed by a pass on the region of its own
    points), keeping the highest presence (empty: never). The network's points shrink as its
    confidence falls, and a region drawn round them cuts the face further: a track's region
    set from a fit a few pixels low or a turned head's jaw line settles on a cut face read as
    absent (presence 0.01-0.6 where the region of the true landmarks reads 0.86-1.0 on all but
    one of the frames checked, 0.48 there). Validation renders,
    frames lost (no retry -> one pass on the mesh's own points while the presence rises, up to
    3 -> these scales): 16 Surrey Face Model subjects x 60 frames at 2.0 / 2.5 m (seeds
    320-327) 18 -> 0 -> 0; ICT-FaceKit validation recordings (2.0 / 2.5 m seeds 200-204 and
    2.5 m performances 250-252, 1,300 frames) 58 -> 15 -> 1."""
    detect_min_score: float = 0.5
    """Face detections below this confidence are ignored (0-1)."""
    detect_window_px: int = 240
    """The face detector also searches overlapping square windows of this side, pixels (0: the
    whole frame only), to find faces narrower than ~50 px in a 640 x 480 frame."""
    detect_fine_window_px: int = 160
    """Where neither the whole frame nor the ``detect_window_px`` windows hold a face, the
    detector searches the frame again in windows of this side, pixels (0: not), for faces of
    ~30 px (2.5 m and beyond). SFM validation subjects at 2.5 m (seeds 320-346, 1,620
    frames): frames with no face found 50 -> 6 with 160 px windows."""
    detect_max_candidates: int = 3
    """The face mesh checks at most this many detections when a track starts, keeping the one
    with the highest face presence."""
    use_3d: bool = True
    """Use E3D (False: the RGB-only baseline)."""
    landmarks_with_d: bool = True
    """E2D targets l = Pi_p(S(P*)) + D, as the paper; False drops the regressor's D."""
    restart_passes: int = 2
    """Cascade passes from a detection when (re)starting a track."""
    restart_search_deg: float = 20.0
    """A (re)start also tries heads turned this much (yaw, pitch, each way) from frontal and
    keeps the best-explained (0: frontal only)."""
    restart_refine_rounds: int = 1
    """On a (re)start, regress again from the refined pose and refine, this many more rounds."""
    lost_rmse_px: float = 6.0
    """A frame is lost when the refined model's landmarks sit farther than this (RMSE) from
    the tracked landmarks, in pixels at 2 m (scaled by 2 m / T_z)."""
    lost_min_pairs: int = 30
    """... or when fewer ICP pairs than this were found (with E3D on)."""
    lost_e3d_mm2: float = 60.0
    """... or when the mean squared point-to-plane residual exceeds this, mm^2."""
    min_face_px: int = 20
    """Faces narrower than this are not tracked, pixels."""


@dataclass(frozen=True)
class RegressorConfig:
    """3D shape regressor training (paper sec. 3, Algorithm 1)."""

    stages: int = 5
    """N_t: cascade stages."""
    radii_m: tuple[float, ...] = (0.030, 0.020, 0.014, 0.010, 0.007)
    """Feature disc radius per stage on the face plane, metres (the last repeats)."""
    n_features: int = 300
    """Candidate pixel-difference features per landmark and stage."""
    n_trees: int = 5
    """Trees per landmark forest."""
    tree_depth: int = 4
    """Depth of each tree (2^depth leaves)."""
    max_features: float = 0.3
    """Fraction of the candidate features tried at each split."""
    ridge: float = 1000.0
    """lambda of the global linear regression (scaled by samples per active leaf); measured on
    held-out renders: 1 over-fits (val 5.4 px after 2 stages), 1000 is best, 3000 under-fits."""
    augment: int = 8
    """Guess-truth pairs made from each training image."""
    large_fraction: float = 0.15
    """Share of guesses with large perturbations (restarts from a detection)."""
    large_factor: float = 3.0
    """How much larger the large perturbations are."""
    guess_rot_deg: float = 2.5
    """Standard deviation of the guess's rotation error per axis, degrees."""
    guess_logz: float = 0.015
    """Standard deviation of the guess's log-distance error."""
    guess_shift: float = 0.005
    """Standard deviation of the guess's lateral error, as a fraction of the distance."""
    guess_e: float = 0.15
    """Standard deviation of the guess's expression error (on 30 % of the weights)."""
    seed: int = 1000
    """Seed of the training subjects and guesses; benchmark recordings use seeds below 1000."""
    n_subjects: int = 80
    """Training subjects rendered (80 x 25 images: 12 minutes on 2 cores; 40 gave 2.69 instead
    of 2.23 px for the raw regressor on a 1.5 m benchmark recording)."""
    images_per_subject: int = 25
    """Training images per subject."""
    min_distance_m: float = 1.2
    """Nearest training distance, metres."""
    max_distance_m: float = 2.7
    """Farthest training distance, metres."""


@dataclass(frozen=True)
class DepthFilterConfig:
    """Face-prior depth recovery (paper sec. 5, eq. 14-16)."""

    enabled: bool = True
    """False: fuse the raw depth."""
    lambda_d: float = 1.0
    """lambda_d: weight of the raw depth Z (the neighbour weights sum to about 2)."""
    lambda_f: float = 10.0
    """lambda_f: weight of the face prior V. With the corrected prior a strong weight is best
    (measured MAE at 1.75 / 2.0 m: 1.16 / 1.48 mm with 3, 1.00 / 1.26 with 10, the same with
    30); with the plain V (no correction) 1 is better than 10 (2.52 / 2.82 against 3.95 / 4.23)."""
    iterations: int = 10
    """Iterations of eq. 16 (5 already measured as good as 20 with the defaults)."""
    baseline_lambda_d: float = 0.3
    """lambda_d of the colour-guided baseline (lambda_f = 0), tuned for it on the benchmark:
    3.71 / 4.10 mm at 1.75 / 2.0 m against 3.98 / 4.53 with 1.0."""
    radius_px: int = 1
    """Omega_i: the (2r + 1)^2 - 1 pixels around i."""
    sigma_space_px: float = 1.0
    """Pixel-distance scale of the trilateral weight, pixels."""
    sigma_color: float = 20.0
    """Colour-difference scale (RGB Euclidean, 0-255 units)."""
    sigma_depth_m: float = 0.02
    """Depth-difference scale, metres (face relief stays, the step to the background does not)."""
    prior_max_gap_m: float = 0.03
    """The prior acts only where |Z - V| is at most this, metres (occluders keep their depth)."""
    prior_correction_sigma_px: float = 4.0
    """V is corrected by the Gaussian low-pass (this sigma, pixels) of Z - V before eq. 16, which
    removes the tracked model's smooth pose / identity error (0: the paper's plain V). The wider
    the low-pass, the less of the raw depth's noise it passes and the less of the model's error
    it removes. Validation split (every 4th frame, tracks of this tracker), depth MAE (mm) at 1.5
    / 1.75 / 2.0 / 2.5 m: 2 px 0.672 / 0.832 / 1.045 / 1.578, 3 px 0.630 / 0.753 / 0.921 / 1.360,
    **4 px 0.648 / 0.753 / 0.900 / 1.301**, 6 px 0.710 / 0.798 / 0.924 / 1.300 (the blendshape's
    own depth: 1.378 / 1.411 / 1.430 / 1.621). With the earlier, less accurate tracker 2 px was
    best (1.5 / 2 / 4 px: 1.06 / 1.00 / 1.26 mm at 1.75 m)."""
    margin_px: int = 8
    """The filter runs on the rendered face's box plus this margin, pixels."""


@dataclass(frozen=True)
class FusionConfig:
    """TSDF fusion of the (filtered) depth in the head frame (Open3D VoxelBlockGrid)."""

    enabled: bool = True
    """False: no fused mesh."""
    neutralise: bool = True
    """Move each depth point by the inverse of the tracked expression displacement before
    fusing (False: plain rigid fusion)."""
    neutralise_max_mm: float = 2.0
    """Points the tracked expression moves by more than this (mm) are left out of the
    neutralised depth of that frame (0 or less: none). The tracked weights are not always right
    (a wrong jawOpen moves the chin by millimetres) and the linear blendshapes are least like the
    real motion where it is largest; those surfaces are fused from the frames where they are
    nearer rest. Validation split (``bench recon`` on its tracks, made before
    ``identity.w3d_min``), fused mean error (mm) at 1.5 / 1.75 / 2.0 / 2.5 m: none left out
    0.435 / 0.429 / 0.472 / 0.630 (rigid 0.413 / 0.428 / 0.470 / 0.629); 4 mm 0.428 at 1.5 m;
    3 mm 0.427 / 0.626 at 1.75 / 2.5 m; **2 mm 0.399 / 0.421 / 0.462 / 0.623**; 1.5 mm 0.456 at
    2.0 m; 1 mm 0.416 / 0.625 at 1.75 / 2.5 m (completeness 87.7 % against 89.3 % at 1.75 m).
    Rigid fusion with the same points left out (2 mm): 0.394 / 0.416 / - / 0.627."""
    voxel_size_m: float = 0.002
    """TSDF voxel edge, metres."""
    trunc_voxels: float = 4.0
    """Truncation distance, in voxels."""
    depth_max_m: float = 3.5
    """Depth beyond this is not fused, metres."""
    block_resolution: int = 8
    """Voxels per block edge."""
    block_count: int = 20000
    """Blocks the hash map is sized for (a head at 2 mm needs a few thousand)."""
    region: str = "face"
    """What is fused: "face", the rendered head inside the face area's image box (forehead to
    chin, ear to ear, grown by ``head_margin_px``; the surface the benchmark measures), or
    "head", all of the rendered head as far as it is seen (ears, neck). Measured on three
    benchmark recordings (tracked poses): "face" allocates 10-15 % fewer blocks, integrates
    4.75 -> 3.79, 3.26 -> 3.03 and 3.18 -> 2.70 ms at 1.5 / 2.0 / 2.5 m, with completeness
    -0.8 / +0.3 / -1.0 % and mean error within 0.01 mm."""
    prior_correction_sigma_px: float = 1.0
    """The fused depth is the face-prior filter's output with this ``prior_correction_sigma_px``
    (negative: the ``depth_filter`` output as written to ``depth_filtered/``). A single frame
    needs the wider correction's denoising; the fusion averages ~100 frames, so what counts there
    is the bias, and a wider low-pass lends the frame more of the tracked model's own detail.
    Validation split (``bench recon`` on its tracks), fused mean error (mm) at 1.5 / 1.75 / 2.0 /
    2.5 m, neutralised (rigid; earlier tracks): 2 px 0.454 / 0.473 / 0.527 / 0.756 (0.437 /
    0.470 / 0.525 / 0.737); **1 px 0.417 / 0.435 / 0.500 / 0.731** (0.399 / 0.431 / 0.496 /
    0.716); 0.75 px 0.415 / 0.438 / 0.509 / 0.798; raw depth 0.414 / - / 0.830 / 1.940. The
    single-frame depth MAE with 1 px is worse than with 2 px (2.0 m: 1.63 against 1.07 mm,
    above the blendshape's own 1.54), so the filter's output keeps its own, wider one
    (``depth_filter.prior_correction_sigma_px``)."""
    head_margin_px: int = 2
    """Only pixels on the rendered head (dilated by this, pixels) are fused..."""
    max_gap_m: float = 0.02
    """... and only where the depth lies within this of the rendered head, metres."""
    min_weight: float = 3.0
    """Surfaces seen in fewer frames than this (TSDF weight) are left out of the mesh."""
    use_color: bool = True
    """Vertex colours on the mesh."""
    color_frames: int = 16
    """Colour the mesh from at most this many frames spread over the recording: each vertex
    takes the view-weighted mean colour of the frames that see it (0: fuse colour in the TSDF,
    which costs ~1.2 ms more per frame's integration)."""


@dataclass(frozen=True)
class MeshConfig:
    """Clean-up of the fused mesh with pymeshlab."""

    enabled: bool = True
    """False: export the mesh as extracted."""
    taubin_steps: int = 10
    """Taubin smoothing iterations (0: none)."""
    taubin_lambda: float = 0.5
    """Taubin lambda."""
    taubin_mu: float = -0.53
    """Taubin mu."""
    target_faces: int = 0
    """Quadric edge-collapse decimation to this many faces (0: keep all)."""
    max_hole_edges: int = 30
    """Holes with at most this many boundary edges are closed (0: none)."""


@dataclass(frozen=True)
class ExportConfig:
    """What ``facerecon run`` writes besides the track."""

    depth_png: bool = True
    """Write the filtered depth maps as uint16 millimetre PNGs under OUT/depth_filtered/."""
    rig: bool = True
    """Write the personalised rig with its animation (OUT/rig.glb), OUT/animation.csv and
    OUT/animation_livelink.csv."""
    blendshapes: str = "arkit52"
    """The rig's morph targets: ``arkit52`` (exactly ARKit's 52 names) or ``model`` (the face
    model's own expressions, ICT-FaceKit's 53, in ARKit spelling)."""
    fps: float = 30.0
    """Frame rate for the animation when the recording has no timestamps."""
    report: bool = True
    """Write OUT/report.html (pose, expression, energy and timing curves; depth before/after)."""
    rrd_image_every: int = 5
    """Log the images (colour, depth, prior, filtered) and 2D landmarks to OUT/run.rrd every this
    many frames (1: all); scalar curves, head poses and events go in at every frame."""
    rrd_image_scale: float = 0.5
    """Size of the images in OUT/run.rrd, a fraction (0-1] of the recording's (pinhole scaled)."""
    rrd_jpeg_quality: int = 85
    """JPEG quality (1-100) of the colour images in OUT/run.rrd."""
    rrd_3d_every: int = 15
    """Log the fitted mesh, the depth cloud and the ICP pairs to OUT/run.rrd every this many
    frames (and on the first tracked frame after a loss)."""
    viewer: bool = True
    """Write OUT/viewer.html (the rig's animation beside the colour frames, one timeline)."""
    viewer_max_images: int = 600
    """Most colour frames OUT/viewer.html embeds (beyond that every k-th frame), images."""
    viewer_image_px: int = 240
    """Width of the colour frames OUT/viewer.html embeds, pixels."""


@dataclass(frozen=True)
class Config:
    """The whole resolved configuration."""

    model: ModelConfig = field(default_factory=ModelConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    identity: IdentityConfig = field(default_factory=IdentityConfig)
    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    depth_filter: DepthFilterConfig = field(default_factory=DepthFilterConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
