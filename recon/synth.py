"""Synthetic Kinect-class RGBD recordings of a face with ground truth (paper sec. 6.1.1, 6.2.1).

BU-4DFE is not available, so the benchmark renders face-model subjects (DESIGN.md "Synthetic
benchmark"):

- subject: identity weights drawn for every identity mode of the model given (all 100 for
  ICT-FaceKit), N(0, identity_sigma); per-subject albedo for skin, lips, brows, sclera, iris,
  teeth, mouth and pupil (the iris and pupil painted on the eyeball's front), with
  low-frequency skin variation;
- motion: smooth yaw / pitch / roll up to the configured bounds, lateral and depth motion, and
  smooth expression trajectories over a few ARKit shapes, with blinks;
- camera: pinhole, 640x480 at f = 525 px by default, depth registered to colour;
- depth: the mesh ray-cast along jittered pixel rays (lateral noise), Kinect v1 axial noise
  sigma_z(z) = 1.2 mm + 1.9 mm (z - 0.4 m)^2 / m^2 (Nguyen et al. 2012) including the disparity
  quantisation (baseline 7.5 cm, 1/8 px): Gaussian noise of variance sigma_z^2 - q^2/12 is added
  before quantising to the disparity step q(z), so the total residual has std sigma_z; drop-outs at
  depth edges and grazing angles, random round holes, and the sensor's depth range;
- colour: Lambertian shading with a random light direction and ambient term, the surface's
  hollows shaded from each frame's own shape (a cavity map, :data:`CAVITY_SHADE`) and the line
  where the lips meet darkened (:data:`LIP_LINE_SHADE`), a background wall with procedural
  clutter, slight optical blur and sensor noise.

Everything is deterministic by seed: the subject, scene and trajectory come from the seed alone,
and frame i draws its noise from ``(seed, i)``, so frames can be made in any order.

Convention: as :mod:`recon.geometry` (``S = R V + T``, OpenCV camera frame, metres).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import DepthNoiseConfig, SynthConfig
from recon.geometry import (
    cavity_occlusion,
    head_rotation,
    neighbour_mean_operator,
    polyline_distance,
    vertex_normals,
)
from recon.render import RenderResult, render_mesh

RENDER_VERSION = 3
"""What the renderer draws, for the caches of renders (recordings' ``gt/meta.json``, the
regressor's training key): 1 drew ICT-FaceKit's eyes all sclera (its iris lies hidden inside the
eyeball), 2 paints the iris and pupil on the eyeball's front, 3 shades the surface's hollows
(:data:`CAVITY_SHADE`) and the line where the lips meet (:data:`LIP_LINE_SHADE`)."""

CAVITY_SHADE = 0.5
"""The light a full hollow of the face takes away (:func:`recon.geometry.cavity_occlusion`,
full at :data:`CAVITY_DEPTH_M`), from each frame's own shape: creases, the nasolabial folds and
the mouth's corners darken as an expression deepens them, as on a real face. Chosen on the
validation split's frontal renders (seeds 250-255) by how far the face mesh follows a rendered
smile: its mouth corners at 0.85 / 0.77 of the true corners' move at 1.5 / 2.0 m without it,
0.88 / 0.82 with it, and 0.90 / 0.88 with the lip line too (real photographs: the face mesh's
smile reads 0.92-1.03 of the annotation's)."""
CAVITY_DEPTH_M = 0.0005
"""How far the mean of a vertex's neighbours lies in front of it for a full hollow, metres."""
LIP_LINE_SHADE = 0.5
"""The albedo left to the lips within :data:`LIP_LINE_HALFWIDTH_M` of the line where they meet
(the inner lip contour, iBUG 60-67): on a real face that line is a dark crease in shadow, and it
is what shows where the mouth's corners are."""
LIP_LINE_HALFWIDTH_M = 0.0025

# Shapes a recording animates, in order of preference; the ones a model has are used.
EXPRESSION_POOL = (
    "jawOpen",
    "mouthSmile_L",
    "mouthSmile_R",
    "browInnerUp_L",
    "browInnerUp_R",
    "browOuterUp_L",
    "browOuterUp_R",
    "mouthPucker",
    "mouthFunnel",
    "cheekPuff_L",
    "cheekPuff_R",
    "browDown_L",
    "browDown_R",
    "mouthFrown_L",
    "mouthFrown_R",
    "eyeSquint_L",
    "eyeSquint_R",
    "mouthStretch_L",
    "mouthStretch_R",
    "jawLeft",
    "jawRight",
    "mouthLeft",
    "mouthRight",
    "noseSneer_L",
    "noseSneer_R",
    "eyeWide_L",
    "eyeWide_R",
)
BLINKS = ("eyeBlink_L", "eyeBlink_R")
EXPRESSION_MOTIONS = ("random", "performance")
"""The choices of ``synth.expression_motion``."""

# Mask values of the ground-truth label images.
MASK_BACKGROUND, MASK_FACE, MASK_HEAD = 0, 1, 2


@dataclass(frozen=True)
class Subject:
    """A synthetic person.

    Attributes:
        w_id: (N_id,) float32 identity weights (eq. 2).
        albedo: (N_v, 3) float32 per-vertex albedo in [0, 1], RGB.
    """

    w_id: np.ndarray
    albedo: np.ndarray


@dataclass(frozen=True)
class Scene:
    """What stays fixed over a recording.

    Attributes:
        camera: the colour (and registered depth) camera.
        subject: the person; None for a face that brings its own colours (recon.scans).
        light_dir_cam: (3,) unit vector the light travels along, camera frame.
        light_gain: diffuse light intensity factor.
        background_rgb: (H, W, 3) float32 background clutter image in [0, 1].
        background_depth_m: (H, W) float32 z-depth of the background wall, metres.
        background_cos: (H, W) float32 |cos| of the wall's incidence angle per pixel.
        rays_unit: (H, W, 3) float32 unit view rays of the camera's pixels.
    """

    camera: PinholeCamera
    subject: Subject | None
    light_dir_cam: np.ndarray
    light_gain: float
    background_rgb: np.ndarray
    background_depth_m: np.ndarray
    background_cos: np.ndarray
    rays_unit: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """Ground-truth motion of a recording.

    Attributes:
        timestamps_s: (N,) float64 seconds.
        R: (N, 3, 3) head rotations (camera from model).
        T: (N, 3) head translations, metres, camera frame.
        e: (N, N_e) float32 expression weights in [0, 1].
        ypr_deg: (N, 3) yaw, pitch, roll from frontal, degrees (see ``head_rotation``).
    """

    timestamps_s: np.ndarray
    R: np.ndarray
    T: np.ndarray
    e: np.ndarray
    ypr_deg: np.ndarray


@dataclass(frozen=True)
class SynthFrame:
    """One rendered frame with its ground truth.

    Attributes:
        index: frame number.
        timestamp_s: seconds from the start.
        color: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float32 sensor depth with noise, metres; 0 = no measurement.
        depth_true_m: (H, W) float32 noiseless depth (head and wall) at the pixel centres.
        mask: (H, W) uint8: MASK_FACE on face-area pixels, MASK_HEAD on the rest of the model,
            MASK_BACKGROUND elsewhere.
        R, T, e: ground-truth pose and expression.
        landmarks_2d: (68, 2) float64 true landmark pixels (jaw on the silhouette).
        landmark_visible: (68,) bool, landmark not occluded and inside the image.
        landmark_vertex: (68,) int64 model vertices the landmarks are.
    """

    index: int
    timestamp_s: float
    color: np.ndarray
    depth_m: np.ndarray
    depth_true_m: np.ndarray
    mask: np.ndarray
    R: np.ndarray
    T: np.ndarray
    e: np.ndarray
    landmarks_2d: np.ndarray
    landmark_visible: np.ndarray
    landmark_vertex: np.ndarray


def sigma_z(z_m: np.ndarray, cfg: DepthNoiseConfig) -> np.ndarray:
    """Kinect v1 axial noise standard deviation at z-depth ``z_m``, metres (Nguyen et al.)."""
    return cfg.sigma_z0_m + cfg.sigma_z2_per_m * (np.asarray(z_m) - cfg.z_offset_m) ** 2


def disparity_step_m(z_m: np.ndarray, focal_px: float, cfg: DepthNoiseConfig) -> np.ndarray:
    """Depth step of one disparity quantum at ``z_m``: q = z^2 step / (f b), metres."""
    return np.asarray(z_m) ** 2 * cfg.disparity_step_px / (focal_px * cfg.baseline_m)


def kinect_depth_noise(
    depth_m: np.ndarray,
    cos_incidence: np.ndarray | None,
    focal_px: float,
    cfg: DepthNoiseConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Apply Kinect v1 axial noise, disparity quantisation and drop-outs to a depth map.

    Lateral jitter is not applied here: it is modelled by rendering along jittered rays.

    Args:
        depth_m: (H, W) noiseless z-depth, metres, 0 = nothing there.
        cos_incidence: (H, W) |cos| of the angle between surface normal and view ray, or None
            for no grazing-angle drop-outs.
        focal_px: focal length of the (registered) depth camera, pixels.
        cfg: noise settings.
        rng: random generator.

    Returns:
        (H, W) float32 noisy depth, 0 where the sensor gives none.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    valid = z > 0
    s_total = sigma_z(z, cfg)
    q = disparity_step_m(z, focal_px, cfg)
    s_pre = np.sqrt(np.maximum(s_total**2 - q**2 / 12.0, 0.0))
    zn = z + rng.standard_normal(z.shape, dtype=np.float32) * s_pre
    fb = focal_px * cfg.baseline_m
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = np.where(valid & (zn > 0), fb / zn, 0.0)
        disp_q = np.round(disp / cfg.disparity_step_px) * cfg.disparity_step_px
        out = np.where(disp_q > 0, fb / disp_q, 0.0)

    drop = ~valid
    # Edges: any neighbour more than edge_jump away in depth.
    zk = np.where(valid, z, 0.0).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    far = np.where(valid, zk, 1e3).astype(np.float32)
    jump = (cv2.dilate(zk, kernel) - cv2.erode(far, kernel)) > cfg.edge_jump_m
    drop |= jump & (rng.random(z.shape) < cfg.edge_dropout)
    if cos_incidence is not None:
        ang = np.degrees(np.arccos(np.clip(cos_incidence, 0.0, 1.0)))
        p_graze = np.clip((ang - (cfg.grazing_deg - 10.0)) / 10.0, 0.0, 1.0)
        drop |= rng.random(z.shape) < p_graze
    if cfg.hole_fraction > 0:
        H, W = z.shape
        holes = np.zeros((H, W), np.uint8)
        r_mean = max(cfg.hole_radius_px, 0.5)
        n = rng.poisson(cfg.hole_fraction * H * W / (np.pi * r_mean**2))
        radii = r_mean * rng.uniform(0.5, 1.4, n)  # mean area close to pi r_mean^2
        for cx, cy, r in zip(rng.uniform(0, W, n), rng.uniform(0, H, n), radii, strict=True):
            cv2.circle(holes, (int(cx), int(cy)), round(r), 1, -1)
        drop |= holes.astype(bool)
    drop |= (out < cfg.min_depth_m) | (out > cfg.max_depth_m)
    return np.where(drop, 0.0, out).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Scene and motion


def smooth_signal(rng: np.random.Generator, t: np.ndarray, period_s: float) -> np.ndarray:
    """A smooth signal in [-1, 1]: three sinusoids of random frequency and phase, normalised."""
    f = rng.uniform(0.5, 1.6, 3) / period_s
    a = rng.uniform(0.4, 1.0, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    s = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(0)
    return s / a.sum()


def draw_palette(rng: np.random.Generator) -> np.ndarray:
    """A person's material colours: (8, 3) RGB in [0, 1], rows in ``face_model`` label order
    (skin, lips, brows, sclera, iris, teeth, mouth, pupil)."""
    skin_tones = np.array(
        [
            [0.93, 0.76, 0.64],
            [0.85, 0.64, 0.50],
            [0.72, 0.52, 0.38],
            [0.55, 0.38, 0.26],
            [0.38, 0.26, 0.18],
        ]
    )
    t = rng.uniform(0, len(skin_tones) - 1)
    k = int(t)
    skin = skin_tones[k] * (1 - (t - k)) + skin_tones[min(k + 1, len(skin_tones) - 1)] * (t - k)
    hair = rng.choice(
        np.array([[0.10, 0.07, 0.05], [0.25, 0.16, 0.09], [0.45, 0.33, 0.20], [0.20, 0.20, 0.20]])
    )
    iris = rng.choice(np.array([[0.25, 0.15, 0.08], [0.20, 0.35, 0.55], [0.25, 0.40, 0.25]]))
    return np.array(
        [
            skin,  # SKIN
            skin * np.array([0.85, 0.55, 0.55]) + [0.08, 0, 0],  # LIPS
            hair,  # BROWS
            [0.88, 0.86, 0.84],  # SCLERA
            iris,  # IRIS
            [0.86, 0.84, 0.76],  # TEETH
            [0.35, 0.12, 0.12],  # MOUTH
            [0.03, 0.03, 0.03],  # PUPIL
        ]
    )


def skin_variation(
    points: np.ndarray, candidates: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Low-frequency skin variation at ``points`` (n, d), metres: 12 soft blobs (sigma 2 cm) of
    random sign centred on points drawn from the indices ``candidates``; (n,) float64, mostly
    within [-1.5, 1.5]. Pixel differences then carry texture, as on real skin."""
    var = np.zeros(len(points))
    for c in points[rng.choice(candidates, 12)]:
        var += rng.uniform(-1, 1) * np.exp(-np.sum((points - c) ** 2, 1) / (2 * 0.02**2))
    return var


def lip_line_vertices(model: fm.FaceModel) -> np.ndarray:
    """Indices of the lip vertices within :data:`LIP_LINE_HALFWIDTH_M` of the inner lip contour
    (iBUG 60-67, a closed line) in the neutral shape's frontal (x, y) projection."""
    lips = np.flatnonzero(model.labels == fm.LIPS)
    if len(lips) == 0 or len(model.landmark_idx) < 68:
        return lips
    V = model.basis.neutral.astype(np.float64)
    d = polyline_distance(V[lips, :2], V[model.landmark_idx[np.r_[60:68, 60]], :2])
    return lips[d < LIP_LINE_HALFWIDTH_M]


def make_subject(model: fm.FaceModel, rng: np.random.Generator, cfg: SynthConfig) -> Subject:
    """Draw identity weights and an albedo for a person."""
    w_id = (rng.standard_normal(model.n_id) * cfg.identity_sigma).astype(np.float32)
    albedo = draw_palette(rng)[model.labels].copy()
    V = model.basis.neutral
    skin_mask = model.labels == fm.SKIN
    var = skin_variation(V, np.flatnonzero(skin_mask), rng)
    albedo[skin_mask] *= (1.0 + 0.08 * np.clip(var[skin_mask], -1.5, 1.5))[:, None]
    albedo[lip_line_vertices(model)] *= LIP_LINE_SHADE
    return Subject(w_id, np.clip(albedo, 0.0, 1.0).astype(np.float32))


_mean_operator_of: tuple = (None, None)
"""(model, :func:`recon.geometry.neighbour_mean_operator` of its rendered triangles): the last
model rendered, so that a recording builds the operator once."""


def _mean_operator(model: fm.FaceModel):
    """The rendered triangles' neighbour-mean operator of ``model`` (see ``_mean_operator_of``)."""
    global _mean_operator_of
    held, op = _mean_operator_of  # one read: a pair from one model, whatever other threads do
    if held is not model:
        op = neighbour_mean_operator(model.n_vertices, model.render_triangles)
        _mean_operator_of = (model, op)
    return op


def _background(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    """Procedural clutter: smooth colour noise, rectangles, discs and stripes; (H, W, 3) float32."""
    low = rng.uniform(0.2, 0.8, (6, 8, 3)).astype(np.float32)
    img = cv2.resize(low, (W, H), interpolation=cv2.INTER_CUBIC)
    for _ in range(rng.integers(8, 16)):
        col = tuple(float(x) for x in rng.uniform(0.05, 0.95, 3))
        x0, y0 = int(rng.uniform(0, W)), int(rng.uniform(0, H))
        if rng.random() < 0.5:
            cv2.rectangle(
                img,
                (x0, y0),
                (x0 + int(rng.uniform(10, 160)), y0 + int(rng.uniform(10, 160))),
                col,
                -1,
            )
        else:
            cv2.circle(img, (x0, y0), int(rng.uniform(5, 60)), col, -1)
    for _ in range(rng.integers(2, 5)):
        x = int(rng.uniform(0, W))
        cv2.line(
            img,
            (x, 0),
            (x + int(rng.uniform(-80, 80)), H - 1),
            tuple(float(v) for v in rng.uniform(0, 1, 3)),
            int(rng.integers(1, 5)),
        )
    return np.clip(img, 0.0, 1.0)


def make_scene(model: fm.FaceModel, cfg: SynthConfig) -> Scene:
    """The fixed part of a recording, from the seed."""
    rng = np.random.default_rng([cfg.seed, 1])
    subject = make_subject(model, rng, cfg)
    return scene_around(subject, rng, cfg)


def scene_around(subject: Subject | None, rng: np.random.Generator, cfg: SynthConfig) -> Scene:
    """Camera, light, background clutter and wall for a recording of ``subject`` (None: a face
    that brings its own colours, :mod:`recon.scans`), drawn from ``rng``."""
    cam = PinholeCamera.from_fov(cfg.camera.width, cfg.camera.height, cfg.camera.focal_px)
    # Light from the camera's side of the head, up to ~60 degrees off the optical axis.
    d = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.5), 1.0])
    light = d / np.linalg.norm(d)
    bg = _background(rng, cam.height, cam.width)
    # A wall behind the head, slightly tilted: n . X = dist with n near the optical axis.
    n = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 1.0])
    n /= np.linalg.norm(n)
    dist = cfg.distance_m + cfg.background_distance_m
    rays = cam.pixel_rays()
    wall = (dist / (rays @ n)).astype(np.float32)
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    cos_wall = np.abs(unit @ n).astype(np.float32)
    return Scene(cam, subject, light, float(rng.uniform(0.8, 1.15)), bg, wall, cos_wall, unit)


def head_motion(
    rng: np.random.Generator, t: np.ndarray, cfg: SynthConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth head motion at times ``t`` (N,), seconds: (yaw/pitch/roll (N, 3) degrees,
    R (N, 3, 3), T (N, 3) metres), within the bounds of ``cfg``."""
    P = cfg.motion_period_s
    ypr = np.stack(
        [
            cfg.max_yaw_deg * smooth_signal(rng, t, P),
            cfg.max_pitch_deg * smooth_signal(rng, t, P),
            cfg.max_roll_deg * smooth_signal(rng, t, P),
        ],
        axis=1,
    )
    R = np.stack([head_rotation(*np.radians(a)) for a in ypr])
    T = np.stack(
        [
            cfg.lateral_motion_m * smooth_signal(rng, t, P),
            0.6 * cfg.lateral_motion_m * smooth_signal(rng, t, P),
            cfg.distance_m + cfg.depth_motion_m * smooth_signal(rng, t, P),
        ],
        axis=1,
    )
    return ypr, R, T


def random_expressions(
    rng: np.random.Generator, t: np.ndarray, names: list[str], cfg: SynthConfig
) -> np.ndarray:
    """(N, N_e) weights: ``cfg.expressions_active`` shapes of the pool on smooth random
    curves (left/right partners mostly together), and blinks every 2-5 s."""
    n, P = len(t), cfg.motion_period_s
    e = np.zeros((n, len(names)), np.float32)
    pool = [x for x in EXPRESSION_POOL if x in names]
    chosen = list(rng.choice(pool, size=min(cfg.expressions_active, len(pool)), replace=False))
    for name in chosen:
        side = name[-2:] if name[-2:] in ("_L", "_R") else ""
        partner = name[:-2] + ("_R" if side == "_L" else "_L") if side else ""
        base = smooth_signal(rng, t, P)
        e[:, names.index(name)] = np.clip(1.3 * base - 0.2, 0, 1)
        if partner in names and partner not in chosen:  # move pairs mostly together
            e[:, names.index(partner)] = np.clip(
                1.3 * base - 0.2 + 0.2 * smooth_signal(rng, t, P), 0, 1
            )
    blinks = [names.index(b) for b in BLINKS if b in names]
    if blinks:
        t_blink = rng.uniform(0, 3.0)
        while t_blink < t[-1] + 1:
            pulse = np.exp(-0.5 * ((t - t_blink) / 0.06) ** 2)
            for b in blinks:
                e[:, b] = np.maximum(e[:, b], pulse)
            t_blink += rng.uniform(2.0, 5.0)
    return e


def _bump(t: np.ndarray, start: float, rise: float, hold: float, fall: float) -> np.ndarray:
    """0 -> 1 -> 0 over [start, start + rise + hold + fall] with raised-cosine ramps."""
    u = np.zeros_like(t)
    a, b, c, d = start, start + rise, start + rise + hold, start + rise + hold + fall
    up = (t >= a) & (t < b)
    u[up] = 0.5 - 0.5 * np.cos(np.pi * (t[up] - a) / max(rise, 1e-6))
    u[(t >= b) & (t <= c)] = 1.0
    dn = (t > c) & (t <= d)
    u[dn] = 0.5 + 0.5 * np.cos(np.pi * (t[dn] - c) / max(fall, 1e-6))
    return u


def performance_expressions(
    rng: np.random.Generator, t: np.ndarray, names: list[str]
) -> np.ndarray:
    """(N, N_e) weights of a performance a person gives, at times ``t`` (seconds):

    - talking: bursts of 1.5-4 s (pauses of 0.5-2 s) in which each syllable (2-5 Hz) opens the
      jaw by 0.15-0.5; about one syllable in four is rounded (``mouthFunnel`` or
      ``mouthPucker`` 0.3-0.7) and one in six closes the lips (``mouthClose``); the mouth
      drifts sideways (``mouthLeft`` / ``mouthRight`` up to 0.3) now and then;
    - smiles held for 1-3 s (0.3 s ramps), 0.4-1.0, both sides within 15 % of each other;
    - blinks of 100-300 ms every 2-6 s, both eyes, to 1.0;
    - brow raises (``browInnerUp`` and ``browOuterUp``, 0.4-0.9, held 0.5-1.5 s) and frowns
      (``browDown`` 0.3-0.8), one every 2-4 s on average, never both at once.
    """
    n = len(t)
    e = np.zeros((n, len(names)), np.float64)
    end = float(t[-1]) + 1.0 if n else 0.0

    def add(name: str, curve: np.ndarray) -> None:
        if name in names:
            k = names.index(name)
            e[:, k] = np.maximum(e[:, k], curve)

    # Talking.
    s = rng.uniform(-1.0, 0.5)
    while s < end:
        burst = rng.uniform(1.5, 4.0)
        f = rng.uniform(2.0, 5.0)
        k = 0
        while k / f < burst:
            t0 = s + k / f
            open_ = rng.uniform(0.15, 0.5)
            period = 1.0 / f
            add("jawOpen", open_ * _bump(t, t0, 0.4 * period, 0.1 * period, 0.5 * period))
            r = rng.uniform()
            if r < 0.25:
                shape = "mouthFunnel" if rng.uniform() < 0.5 else "mouthPucker"
                add(
                    shape,
                    rng.uniform(0.3, 0.7) * _bump(t, t0, 0.4 * period, 0.2 * period, 0.4 * period),
                )
            elif r < 0.42:
                add(
                    "mouthClose",
                    rng.uniform(0.2, 0.5) * _bump(t, t0, 0.3 * period, 0.2 * period, 0.5 * period),
                )
            k += 1
            f = float(np.clip(f + rng.normal(0.0, 0.3), 2.0, 5.0))
        if rng.uniform() < 0.4:
            side = "mouthLeft" if rng.uniform() < 0.5 else "mouthRight"
            add(side, rng.uniform(0.1, 0.3) * _bump(t, s, 0.3, burst - 0.6, 0.3))
        s += burst + rng.uniform(0.5, 2.0)
    # Smiles.
    s = rng.uniform(-1.0, 2.0)
    while s < end:
        hold, amp = rng.uniform(1.0, 3.0), rng.uniform(0.4, 1.0)
        u = _bump(t, s, 0.3, hold, 0.3)
        add("mouthSmile_L", amp * rng.uniform(0.85, 1.0) * u)
        add("mouthSmile_R", amp * rng.uniform(0.85, 1.0) * u)
        s += hold + 0.6 + rng.uniform(1.0, 4.0)
    # Blinks.
    s = rng.uniform(0.0, 2.0)
    while s < end:
        dur = rng.uniform(0.1, 0.3)
        u = _bump(t, s, 0.4 * dur, 0.1 * dur, 0.5 * dur)
        add("eyeBlink_L", u)
        add("eyeBlink_R", u)
        s += rng.uniform(2.0, 6.0)
    # Brows.
    s = rng.uniform(0.0, 2.0)
    while s < end:
        hold = rng.uniform(0.5, 1.5)
        u = _bump(t, s, 0.2, hold, 0.3)
        if rng.uniform() < 0.6:
            amp = rng.uniform(0.4, 0.9)
            for name in ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R"):
                add(name, amp * rng.uniform(0.85, 1.0) * u)
        else:
            amp = rng.uniform(0.3, 0.8)
            add("browDown_L", amp * u)
            add("browDown_R", amp * u)
        s += hold + 0.5 + rng.uniform(1.0, 3.0)
    return np.clip(e, 0.0, 1.0).astype(np.float32)


def make_trajectory(model: fm.FaceModel, cfg: SynthConfig) -> Trajectory:
    """Smooth head and expression motion over ``cfg.frames`` frames, from the seed."""
    rng = np.random.default_rng([cfg.seed, 2])
    t = np.arange(cfg.frames) / cfg.fps
    ypr, R, T = head_motion(rng, t, cfg)

    names = list(model.expression_names)
    if cfg.expression_motion == "performance":
        e = performance_expressions(np.random.default_rng([cfg.seed, 3]), t, names)
    else:
        e = random_expressions(rng, t, names, cfg)
    return Trajectory(t, R, T, np.clip(e, 0, 1), ypr)


# --------------------------------------------------------------------------------------------
# Rendering


def shade_frame(
    clean: RenderResult,
    albedo: np.ndarray,
    S: np.ndarray,
    triangles: np.ndarray,
    scene: Scene,
    cfg: SynthConfig,
    rng: np.random.Generator,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """The colour image: Lambertian shading of ``albedo`` with smooth vertex normals over the
    background clutter, slight optical blur and sensor noise.

    Args:
        clean: the mesh rendered along the pixel centres.
        albedo: (H, W, 3) float32 albedo in [0, 1] of the hit pixels (others are ignored).
        S: (N, 3) vertices, camera frame, metres; triangles: (F, 3) the rendered triangles.
        scene, cfg: the recording's light, background and noise settings.
        rng: the frame's random generator (draws the sensor noise).
        normals: ``vertex_normals(S, triangles)``, where the caller has them.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    n_cam = (vertex_normals(S, triangles) if normals is None else normals).astype(np.float32)
    normal = clean.interpolate(n_cam)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-6)
    lambert = np.clip(-(normal @ scene.light_dir_cam.astype(np.float32)), 0.0, 1.0)
    shade = np.float32(cfg.ambient) + np.float32((1.0 - cfg.ambient) * scene.light_gain) * lambert
    rgb = np.where(clean.mask[..., None], albedo * shade[..., None], scene.background_rgb)
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.6) * np.float32(255.0)
    rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(cfg.color_noise_sigma)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def sensor_depth(
    S: np.ndarray,
    triangles: np.ndarray,
    clean: RenderResult,
    scene: Scene,
    cfg: SynthConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Noiseless and sensor depth of the mesh in front of the wall.

    The sensor depth ray-casts again along jittered pixel rays (lateral noise) and applies
    :func:`kinect_depth_noise` (or equals the noiseless depth when ``cfg.noise`` is disabled).

    Returns:
        (depth_true_m, depth_m): (H, W) float32 metres; the sensor's 0 where it gives none.
    """
    cam = scene.camera
    depth_true = np.where(clean.mask, clean.depth_m, scene.background_depth_m).astype(np.float32)
    if not cfg.noise.enabled:
        return depth_true, depth_true.copy()
    offsets = rng.standard_normal((cam.height, cam.width, 2), dtype=np.float32)
    jit = render_mesh(S, triangles, cam, pixel_offsets=offsets * cfg.noise.lateral_sigma_px)
    z = np.where(jit.mask, jit.depth_m, scene.background_depth_m)
    cos_head = np.abs(np.sum(jit.normal_cam * scene.rays_unit, axis=-1))
    cos_inc = np.where(jit.mask, cos_head, scene.background_cos)
    return depth_true, kinect_depth_noise(z, cos_inc, cam.fx, cfg.noise, rng)


LANDMARK_TOL_M = 0.01
"""A landmark is occluded when the surface seen at its pixel is nearer than it by more than this."""
SILHOUETTE_TOL_M = 0.03
"""The same for silhouette (jaw) points, which graze the surface."""


def landmark_visibility(
    lm_cam: np.ndarray, uv: np.ndarray, clean: RenderResult, tol_m: np.ndarray
) -> np.ndarray:
    """(L,) bool: landmark inside the image and not occluded.

    Args:
        lm_cam: (L, 3) landmark points, camera frame, metres.
        uv: (L, 2) their pixels.
        clean: the mesh rendered along the pixel centres.
        tol_m: (L,) occlusion tolerance per landmark, metres.
    """
    H, W = clean.depth_m.shape
    px = np.round(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    pc = np.clip(px, 0, [W - 1, H - 1])
    d_at = clean.depth_m[pc[:, 1], pc[:, 0]]
    return inside & ((d_at <= 0) | (d_at > lm_cam[:, 2] - tol_m))


def render_frame(
    model: fm.FaceModel,
    scene: Scene,
    traj: Trajectory,
    index: int,
    cfg: SynthConfig,
    blendshapes: fm.Blendshapes | None = None,
) -> SynthFrame:
    """Render frame ``index`` of a recording (deterministic by ``(cfg.seed, index)``)."""
    rng = np.random.default_rng([cfg.seed, 3, index])
    cam = scene.camera
    B = blendshapes if blendshapes is not None else model.blendshapes(scene.subject.w_id)
    R, T, e = traj.R[index], traj.T[index], traj.e[index]
    V = B.blend(e)
    S = fm.transform(V, R, T)
    tris = model.render_triangles

    clean = render_mesh(S, tris, cam)
    hit = clean.mask
    normals = vertex_normals(S, tris)
    occlusion = cavity_occlusion(S, tris, CAVITY_DEPTH_M, _mean_operator(model), normals)
    albedo = scene.subject.albedo * (1.0 - CAVITY_SHADE * occlusion.astype(np.float32))[:, None]
    color = shade_frame(clean, clean.interpolate(albedo), S, tris, scene, cfg, rng, normals)
    mask = np.zeros(cam.shape, np.uint8)
    near = clean.nearest_vertex()
    is_face = np.zeros(model.n_vertices, bool)
    is_face[model.sets.face] = True
    mask[hit] = np.where(is_face[near[hit]], MASK_FACE, MASK_HEAD)
    depth_true, depth = sensor_depth(S, tris, clean, scene, cfg, rng)

    lm_idx = fm.contour_landmark_indices(model, V, R, T, cam.project)
    lm_cam = S[lm_idx].astype(np.float64)
    uv = cam.project(lm_cam)
    tol = np.full(len(lm_idx), LANDMARK_TOL_M)
    tol[fm.JAW] = SILHOUETTE_TOL_M
    return SynthFrame(
        index=index,
        timestamp_s=float(traj.timestamps_s[index]),
        color=color,
        depth_m=depth,
        depth_true_m=depth_true,
        mask=mask,
        R=R,
        T=T,
        e=e,
        landmarks_2d=uv,
        landmark_visible=landmark_visibility(lm_cam, uv, clean, tol),
        landmark_vertex=lm_idx,
    )


def check_synth_config(cfg: SynthConfig) -> None:
    """Reject settings that cannot make a recording, saying which and why."""
    if cfg.frames < 1:
        raise ValueError(f"synth.frames must be at least 1, got {cfg.frames}")
    if cfg.fps <= 0:
        raise ValueError(f"synth.fps must be positive, got {cfg.fps}")
    if not cfg.noise.min_depth_m < cfg.distance_m < cfg.noise.max_depth_m:
        raise ValueError(
            f"synth.distance_m {cfg.distance_m} m is outside the sensor's range "
            f"{cfg.noise.min_depth_m}..{cfg.noise.max_depth_m} m"
        )
    if cfg.n_identity < 1:
        raise ValueError(f"synth.n_identity must be at least 1, got {cfg.n_identity}")
    if cfg.expression_motion not in EXPRESSION_MOTIONS:
        raise ValueError(
            f"synth.expression_motion must be one of {list(EXPRESSION_MOTIONS)}, "
            f"got {cfg.expression_motion!r}"
        )


def synthesize(
    model: fm.FaceModel, cfg: SynthConfig, indices: list[int] | None = None
) -> tuple[Scene, Trajectory, Iterator[SynthFrame]]:
    """A synthetic recording: its scene, its ground-truth trajectory and a lazy frame iterator.

    Args:
        model: the face model to render subjects of (for the benchmark: all identity modes).
        cfg: synthesis settings.
        indices: frames to render (default: all), e.g. the ones missing after an interruption.
    """
    check_synth_config(cfg)
    scene = make_scene(model, cfg)
    traj = make_trajectory(model, cfg)
    B = model.blendshapes(scene.subject.w_id)
    todo = list(range(cfg.frames)) if indices is None else list(indices)
    return scene, traj, (render_frame(model, scene, traj, i, cfg, B) for i in todo)
