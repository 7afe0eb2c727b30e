"""The tracker (paper sec. 2.2, Fig. 2): frame after frame, regress, refine, adapt identity.

For each frame:

1. the landmark source gives P* = (R, T, e, D): the shape regressor run from the previous
   frame's P (or, when there is no track, from a face detection: ``restart_passes`` passes of
   the cascade from a frontal and eight turned starts, the best-explained kept, see
   :func:`_restart`); the tracked landmarks are ``l = Pi_p(S(P*)) + D``;
2. the depth map is cut around the predicted head into a point cloud with Open3D normals, and
   (R, T, e) are refined against l and the cloud (eq. 8-11), with theta* = P* and the two
   previous frames for the smoothness term;
3. during the first frames the identity is updated (eq. 12-13, recon.identity) until it
   converges or ``identity.max_frames`` have passed;
4. the frame is declared lost when the refined model and the tracked landmarks disagree
   (landmark RMSE, scaled to 2 m), when too few ICP pairs are found, or when the point-to-plane
   residual is too large; and, since a fit can agree with itself and be wrong, when the
   evidence disagrees with it: the image's face presence on the fitted face's region (the face
   mesh network, :mod:`recon.face_mesh`) is below ``min_presence``, the face mesh's own
   landmarks there lie more than ``max_evidence_nme_pct`` from the fitted ones, or too few of
   the fitted face's visible vertices agree with the measured depth (:func:`depth_agreement`).
   The next frame then restarts from the detector. Each frame gets a ``confidence``, presence x
   depth agreement.

The state between frames is a frozen :class:`TrackState`; :func:`track_frame` is
``(state, frame, model, cfg) -> (state, result)``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import Config, IdentityConfig, RefineConfig
from recon.detect import detect_face, params_from_box
from recon.fitting import FaceParams, SubjectRig
from recon.geometry import head_rotation
from recon.identity import IdentityEnergy, update_identity
from recon.refine import (
    DepthCloud,
    Energies,
    IcpPairs,
    RefineResult,
    depth_noise_weight,
    depth_offset,
    prepare_cloud,
    refine,
)
from recon.regressor import ShapeRegressor

if TYPE_CHECKING:
    from recon.mediapipe_landmarks import MeshCheck, Sourced

TRACKED, LOST, NO_FACE = "tracked", "lost", "no_face"

LandmarkSource = Callable[..., "Sourced | None"]
"""An alternative landmark source, called as
``source(rgb, depth_m, rig, cam, last_p, last_l)`` (``last_l``: the last tracked frame's
landmarks l, or None) and
returning a :class:`recon.mediapipe_landmarks.Sourced` (P* with D, and the face presence) or
None when it finds no face."""

Evidence = Callable[[np.ndarray, np.ndarray], "MeshCheck"]
"""The image's view of the region of 68 landmarks, ``evidence(rgb, l68)``: a
:class:`recon.mediapipe_landmarks.MeshCheck` (face presence 0-1 and the face mesh's own 68
landmarks there)."""


@dataclass(frozen=True)
class TrackState:
    """What the tracker carries from frame to frame.

    Attributes:
        rig: the subject (current identity).
        history: refined params of the last frames, newest first (at most 2).
        last_p: the last frame's P (with D) to start the regressor from; None: no track.
        identity_frames: identity updates done so far.
        identity_done: identity fixed (converged or the frame budget spent).
        identity_energy: eq. 12 summed over the updates so far (None before the first).
        run_length: frames tracked since the track last (re)started, this one included.
        last_l: (68, 2) the last tracked frame's landmarks l (the landmark source's, pixels),
            where a source tracks its own region of interest from; None: no track.
        eye_history: the track's last frames' image readings (``FrameResult.eyes``: the
            eye readings first), oldest first.
    """

    rig: SubjectRig
    history: tuple[FaceParams, ...] = ()
    last_p: FaceParams | None = None
    identity_frames: int = 0
    identity_done: bool = False
    identity_energy: IdentityEnergy | None = None
    run_length: int = 0
    last_l: np.ndarray | None = None
    eye_history: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class FrameResult:
    """The tracker's output for one frame.

    Attributes:
        status: "tracked", "lost" or "no_face".
        params: refined (R, T, e) with D, or None when not tracked.
        landmarks_2d: (68, 2) output landmarks: the refined model's landmarks projected,
            pixels; or None. (Adding the regressor's D back measured worse: 1.12 vs 0.84 px at
            2 m, 2.23 vs 1.18 px at 1.5 m on the synthetic benchmark.)
        tracked_2d: (68, 2) the landmarks l that drove E2D (``Pi_p(S(P*)) + D``), or None.
        raw: the landmark source's P* (regressor output), or None.
        before, after: energies of the refinement.
        n_pairs: mean ICP pairs per alternation.
        fit_rmse_px: RMSE between the refined model landmarks and l.
        identity_delta: change of w_id this frame (0 when not updated).
        restarted: the track (re)started from a detection in this frame.
        timing_ms: time per stage.
        message: why a frame was not tracked.
        cloud: the cropped depth cloud the refinement used (None without depth).
        pairs: the last ICP pairs (rows into ``rig.fit`` and their cloud points), or None.
        presence: the image's face presence on the fitted face, 0-1 (nan: not checked).
        depth_agreement: share of the fitted face's visible vertices with a depth
            measurement that agree with it, 0-1 (nan: no depth).
        landmarks_by: what drove E2D: "mesh" (the face mesh's landmarks), "regressor" (the
            shape regressor's), or "" (no landmarks).
        evidence_nme_pct: how far the fitted face's landmarks lie from the face mesh's own
            there (:func:`recon.mediapipe_landmarks.landmark_disagreement_pct`), per cent
            (nan: not checked).
        confidence: presence x depth agreement (a factor not measured counts as 1; 0 when no
            face was found).
        eyes: this frame's image readings: its eye readings (:func:`recon.eyes.eye_readings`:
            right and left contrast, right and left texture), then, with
            ``tracker.read_brows``, its brow readings (:func:`recon.brows.brow_readings`);
            or None when the blinks were not read.
    """

    status: str
    params: FaceParams | None = None
    landmarks_2d: np.ndarray | None = None
    tracked_2d: np.ndarray | None = None
    raw: FaceParams | None = None
    before: Energies | None = None
    after: Energies | None = None
    n_pairs: float = 0.0
    fit_rmse_px: float = float("nan")
    identity_delta: float = 0.0
    restarted: bool = False
    timing_ms: dict = field(default_factory=dict)
    message: str = ""
    cloud: DepthCloud | None = None
    pairs: IcpPairs | None = None
    presence: float = float("nan")
    depth_agreement: float = float("nan")
    evidence_nme_pct: float = float("nan")
    landmarks_by: str = ""
    confidence: float = 0.0
    eyes: tuple[float, float, float, float] | None = None


def depth_agreement(
    rig: SubjectRig,
    p: FaceParams,
    depth_m: np.ndarray,
    cam: PinholeCamera,
    tol_m: float,
    n_points: int,
    rng: np.random.Generator,
) -> float:
    """Share of the fitted face's camera-facing vertices whose measured depth (on their own
    ray) lies within ``tol_m`` of them, among those with a measurement (nan: none has one)."""
    idx = rng.choice(len(rig.fit_idx), size=min(n_points, len(rig.fit_idx)), replace=False)
    S = rig.fit.blend_rows(p.e, idx) @ np.asarray(p.R).T + p.T  # (n, 3)
    nrm = rig.fit_normals[idx] @ np.asarray(p.R).T
    facing = np.einsum("ij,ij->i", nrm, -S / np.linalg.norm(S, axis=1, keepdims=True)) > 0.2
    S = S[facing & (S[:, 2] > 0.05)]
    if len(S) == 0:
        return float("nan")
    uv = np.rint(cam.project(S)).astype(np.int64)
    H, W = depth_m.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    z = np.zeros(len(S))
    z[inside] = depth_m[uv[inside, 1], uv[inside, 0]]
    measured = z > 0
    if measured.sum() < 10:
        return float("nan")
    return float(np.mean(np.abs(z[measured] - S[measured, 2]) < tol_m))


def turn_deg(R: np.ndarray, T: np.ndarray) -> float:
    """How far a face at pose (R, T) turns from the camera: the angle between its forward
    axis (the model's +z, out of the face) and its direction to the camera, degrees."""
    to_cam = -np.asarray(T, np.float64) / max(float(np.linalg.norm(T)), 1e-9)
    fwd = np.asarray(R, np.float64)[:, 2]
    return float(np.degrees(np.arccos(np.clip(fwd @ to_cam, -1.0, 1.0))))


def identity_due(ic: IdentityConfig, p: FaceParams, done: bool, run_length: int) -> bool:
    """Whether a tracked frame at pose ``p``, ``run_length`` frames into its track, updates
    the identity: adaptation on, not finished, the track settled, the face turned at most
    ``ic.max_turn_deg`` from the camera."""
    return (
        ic.enabled
        and not done
        and run_length > ic.settle_frames
        and turn_deg(p.R, p.T) <= ic.max_turn_deg
    )


def _gray(color: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)


def regress(
    rig: SubjectRig,
    gray: np.ndarray,
    depth_m: np.ndarray | None,
    cam: PinholeCamera,
    regressor: ShapeRegressor,
    last_p: FaceParams | None,
    tc,
) -> FaceParams | None:
    """P* from the regressor: one pass from the last frame's P, or ``tc.restart_passes`` passes
    from a face detection when there is no track; None when no face is found."""
    if last_p is not None:
        return regressor.predict(rig, gray, cam, last_p)
    box = detect_face(gray, depth_m, cam)
    if box is None or box.width < tc.min_face_px:
        return None
    p = params_from_box(rig, box, cam)
    for _ in range(tc.restart_passes):
        p = regressor.predict(rig, gray, cam, p)
    return p


Found = tuple[FaceParams, np.ndarray, DepthCloud | None, RefineResult]
"""P*, the landmarks l it gives, the cropped cloud and the refinement from it."""


@functools.lru_cache(maxsize=8)
def _regressor_refine_config(rc: RefineConfig) -> RefineConfig:
    """``rc`` for landmarks from the regressor: the jaw contour keeps its weight in the
    expression step (``RefineConfig.e_contour_weight`` is the face mesh's: its outline lags the
    cheeks; the regressor's landmarks are the model's own at P*)."""
    return dataclasses.replace(rc, e_contour_weight=1.0)


def _refine_from(
    p_star, rig, depth_m, cam, cfg, prev, use_3d, rng, timing, ahead=None, by="regressor"
) -> Found:
    """Refine from P*, whose landmarks come from ``by`` ("mesh" or "regressor");
    ``ahead(l_px)``, where given, is called with P*'s landmarks before the refinement starts
    (the next frame's face mesh is read from their region meanwhile)."""
    t0 = time.perf_counter()
    l_px = rig.landmarks_2d(p_star, cam, with_d=cfg.tracker.landmarks_with_d)
    if ahead is not None:
        ahead(l_px)
    rc = cfg.refine if by == "mesh" else _regressor_refine_config(cfg.refine)
    cloud = prepare_cloud(depth_m, cam, rig, p_star, rc) if use_3d else None
    res = refine(rig, cam, cloud, p_star, l_px, rc, star=p_star, prev=prev, use_3d=use_3d, rng=rng)
    if use_3d and res.n_pairs_mean < cfg.tracker.lost_min_pairs and not cloud.empty:
        # A start off in depth by more than max_pair_dist_m finds no ICP pairs, and its own
        # landmarks do not move it: start again where the depth says the face is, moved along
        # the camera rays (the face keeps its place in the image), and keep what pairs better.
        dz = depth_offset(rig, p_star, cloud, cam, rng)
        if np.isfinite(dz) and abs(dz) > 0.5 * rc.max_pair_dist_m:
            z = float(p_star.T[2])
            moved = FaceParams(p_star.R, p_star.T * ((z + dz) / z), p_star.e, p_star.D)
            cloud2 = prepare_cloud(depth_m, cam, rig, moved, rc)
            res2 = refine(
                rig, cam, cloud2, moved, l_px, rc, star=moved, prev=prev, use_3d=True, rng=rng
            )
            if res2.n_pairs_mean > res.n_pairs_mean:
                p_star, cloud, res = moved, cloud2, res2
    timing["refine"] += (time.perf_counter() - t0) * 1000
    return p_star, l_px, cloud, res


def _with_blinks(p, gray, rig, cam, state, tc):
    """The refined ``p`` with its ``eyeBlink_R/L`` set to the eyes' readings from the image
    (:mod:`recon.eyes`: where the fitted eyes lie when open, against the track's
    ``eye_history``), and this frame's image readings (``FrameResult.eyes``)."""
    from recon.eyes import blink_weights, eye_readings

    names = list(rig.model.expression_names)
    idx = [names.index(n) if n in names else -1 for n in ("eyeBlink_R", "eyeBlink_L")]
    e = np.array(p.e, np.float64)
    e_open = e.copy()
    e_open[[i for i in idx if i >= 0]] = 0.0
    now = eye_readings(gray, rig.landmarks_2d(FaceParams(p.R, p.T, e_open), cam, with_d=False))
    if tc.read_brows:
        now = (*now, *_brow_readings(e_open, p, gray, rig, cam, tc))
    ws = blink_weights(
        now, state.eye_history, tc.blink_min_frames, tc.blink_floor, tc.blink_ceiling
    )
    for i, w in zip(idx, ws, strict=True):
        if w is not None and i >= 0:
            e[i] = w
    return FaceParams(p.R, p.T, e.astype(np.asarray(p.e).dtype), p.D), now


def _brow_readings(e, p, gray, rig, cam, tc) -> tuple[float, ...]:
    """This frame's :func:`recon.brows.brow_readings`, from the fitted face at (p.R, p.T) with
    expression ``e``'s brows at rest, with both brows raised, with both frowning and (for the
    brows' inner ends, read only with ``tc.read_frown_ends``) with ``e`` as it is."""
    from recon.brows import brow_readings

    names = tuple(rig.model.expression_names)
    brows = fm.name_mask(names, fm.BROW_WEIGHTS)
    frown = fm.name_mask(names, fm.FROWN_WEIGHTS)
    rest = np.where(brows, 0.0, e)
    E = [rest, np.where(brows & ~frown, 1.0, rest), np.where(frown, 1.0, rest)]
    if tc.read_frown_ends:
        E.append(e)
    R = np.repeat(np.asarray(p.R, np.float64)[None], len(E), 0)
    T = np.repeat(np.asarray(p.T, np.float64)[None], len(E), 0)
    L = rig.landmarks_2d_batch(R, T, np.stack(E).astype(np.float32), None, cam)
    ends = tc.read_frown_ends
    fitted = L[3] if ends else None
    return brow_readings(gray, L[0], L[1], L[2], fitted, tc.brow_span, with_separation=ends)


def _regress_refine(
    start, passes, rig, gray, depth_m, cam, regressor, cfg, prev, use_3d, rng, timing
) -> Found:
    t0 = time.perf_counter()
    p_star = start
    for _ in range(passes):
        p_star = regressor.predict(rig, gray, cam, p_star)
    timing["regress"] += (time.perf_counter() - t0) * 1000
    return _refine_from(p_star, rig, depth_m, cam, cfg, prev, use_3d, rng, timing)


def _score(res: RefineResult, cfg: Config, use_3d: bool) -> float:
    """How well a refined start explains the frame: its E2D + w3D E3D, where E3D counts each
    of the N_d sampled vertices that found no pair as ``lost_e3d_mm2`` (else a pose that sees
    little of the cloud would look best)."""
    if not use_3d:
        return res.after.e2d
    n_d = cfg.refine.n_icp
    k = min(res.n_pairs_mean, n_d)
    e3d = (res.after.e3d * k + cfg.tracker.lost_e3d_mm2 * (n_d - k)) / n_d
    z = float(res.params.T[2]) if res.params is not None else 0.0
    w3d = cfg.refine.w3d_pose * depth_noise_weight(cfg.refine.noise_ref_m, z, cap=1.0)
    return res.after.e2d + w3d * e3d


def _restart(rig, gray, depth_m, cam, regressor, cfg, use_3d, rng, timing) -> Found | None:
    """Start a track from a face detection.

    The detection gives a frontal pose, and from a head turned 20 degrees away the cascade and
    the refinement can settle on a wrong pose that fits the landmarks about as well. So the
    search also starts from heads turned by ``restart_search_deg`` each way (yaw, pitch and
    both: 9 starts), keeps the start whose refinement explains the frame best
    (:func:`_score`), then regresses again from the refined pose and refines,
    ``restart_refine_rounds`` times. On the benchmark's first frames this took the rotation
    error of, e.g., one subject at 2.0 m from 6.1 to 3.8 degrees and another at 2.5 m from 10.8
    to 4.6. The search covers rotation only: a start placed a few centimetres off (as depth
    detections were before :func:`recon.detect.params_from_box` used the crown) stays ~30
    degrees off from every one of these starts.
    """
    tc = cfg.tracker
    t0 = time.perf_counter()
    box = detect_face(gray, depth_m, cam)
    timing["regress"] += (time.perf_counter() - t0) * 1000
    if box is None or box.width < tc.min_face_px:
        return None
    p0 = params_from_box(rig, box, cam)
    a = np.radians(tc.restart_search_deg)
    steps = (0.0, a, -a) if a > 0 else (0.0,)
    turns = [(yaw, pitch) for yaw in steps for pitch in steps]
    c_model = rig.lm.B0[rig.rows[rig.model.landmark_idx]].mean(axis=0).astype(np.float64)
    target = p0.R @ c_model + p0.T  # keep the landmark centroid where the detection put it

    def attempt(start: FaceParams, passes: int) -> Found:
        return _regress_refine(
            start, passes, rig, gray, depth_m, cam, regressor, cfg, None, use_3d, rng, timing
        )

    best, best_score = None, np.inf
    for yaw, pitch in turns:
        R = head_rotation(yaw, pitch, 0.0)
        found = attempt(FaceParams(R, target - R @ c_model, p0.e, p0.D), tc.restart_passes)
        score = _score(found[3], cfg, use_3d)
        if score < best_score:
            best, best_score = found, score
    for _ in range(tc.restart_refine_rounds):
        p = best[3].params
        best = attempt(FaceParams(p.R, p.T, p.e, best[0].D), 1)
    return best


def tracking_threads(tc) -> contextlib.AbstractContextManager:
    """A context in which to track a recording: numpy's BLAS limited to
    ``tc.blas_threads`` threads (``TrackerConfig.blas_threads``; 0 leaves it alone). Fusion and
    the other stages keep the library's own count."""
    if tc.blas_threads <= 0:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=tc.blas_threads, user_api="blas")


def track_frame(
    state: TrackState,
    color: np.ndarray,
    depth_m: np.ndarray | None,
    cam: PinholeCamera,
    regressor: ShapeRegressor | None,
    cfg: Config,
    frame_index: int = 0,
    landmark_source: LandmarkSource | None = None,
    evidence: Evidence | None = None,
    next_color: np.ndarray | None = None,
) -> tuple[TrackState, FrameResult]:
    """Track one frame. ``depth_m`` may be None (then the frame is tracked from colour only).

    ``evidence`` gives the image's face presence on the fitted face when the landmark source
    does not (the regressor); None with no source's presence: the image is not checked.
    ``next_color``: the next frame's colour image, where the caller has it. A landmark source
    that reads ahead (``prefetch``, :class:`recon.mediapipe_landmarks.MediapipeSource`; with
    ``tracker.mesh_read_ahead``) starts its face mesh on it while this frame is refined; pass
    the same array object as the next call's ``color`` for the read to be used.
    """
    tc = cfg.tracker
    timing: dict[str, float] = {}
    rig = state.rig
    rng = np.random.default_rng([frame_index, 7])
    gray = _gray(color)

    # 1.-2. P* from the landmark source, and the refinement against the landmarks and the cloud.
    restarted = state.last_p is None
    use_3d = tc.use_3d and depth_m is not None
    prev = (state.history[0], state.history[1]) if len(state.history) >= 2 else None
    timing["regress"] = timing["refine"] = 0.0
    found = None
    eyes_now = None
    presence = float("nan")
    mesh_l68 = None  # the face mesh's own 68 landmarks, where the image was looked at
    by = "regressor" if landmark_source is None else "mesh"
    if landmark_source is not None:
        t0 = time.perf_counter()
        sourced = landmark_source(color, depth_m, rig, cam, state.last_p, state.last_l)
        timing["regress"] = (time.perf_counter() - t0) * 1000
        if sourced is not None:
            presence, mesh_l68, by = sourced.presence, sourced.landmarks_68, sourced.by
            ahead = None
            if (
                next_color is not None
                and tc.mesh_read_ahead
                and hasattr(landmark_source, "prefetch")
            ):
                # The next frame's mesh region is this frame's l_px (TrackState.last_l) if it
                # ends tracked; a frame that does not leaves the read unused.
                def ahead(l_px):
                    landmark_source.prefetch(next_color, l_px)

            found = _refine_from(
                sourced.params, rig, depth_m, cam, cfg, prev, use_3d, rng, timing, ahead, by
            )
    elif regressor is not None and not restarted:
        found = _regress_refine(
            state.last_p, 1, rig, gray, depth_m, cam, regressor, cfg, prev, use_3d, rng, timing
        )
    elif regressor is not None:
        found = _restart(rig, gray, depth_m, cam, regressor, cfg, use_3d, rng, timing)
    if found is None:
        return (
            dataclasses.replace(
                state, last_p=None, history=(), run_length=0, last_l=None, eye_history=()
            ),
            FrameResult(NO_FACE, restarted=restarted, timing_ms=timing, message="no face found"),
        )
    p_star, l_px, cloud, res = found
    p = res.params

    # 4. Loss detection.
    fit = rig.landmarks_2d(FaceParams(p.R, p.T, p.e), cam, with_d=False)
    fit_rmse = float(np.sqrt(np.mean(np.sum((fit - l_px) ** 2, axis=1))))
    scale = max(float(p.T[2]), 0.3) / 2.0
    inside = (
        (l_px[:, 0] >= 0).all()
        and (l_px[:, 0] < cam.width).all()
        and (l_px[:, 1] >= 0).all()
        and (l_px[:, 1] < cam.height).all()
    )
    reasons = []
    if fit_rmse * scale > tc.lost_rmse_px:
        reasons.append(f"landmark fit RMSE {fit_rmse:.1f} px")
    if use_3d and cloud is not None:
        if res.n_pairs_mean < tc.lost_min_pairs:
            reasons.append(f"{res.n_pairs_mean:.0f} ICP pairs")
        elif res.after.e3d > tc.lost_e3d_mm2:
            reasons.append(f"ICP residual {res.after.e3d:.0f} mm^2")
    if not inside:
        reasons.append("landmarks leave the image")
    if not np.all(np.isfinite(p.T)) or p.T[2] <= 0.1:
        reasons.append("pose diverged")
    t0 = time.perf_counter()
    self_consistent = not reasons
    if mesh_l68 is None and evidence is not None and not reasons:
        check = evidence(color, fit)
        presence, mesh_l68 = float(check.presence), check.landmarks_68
    disagree = float("nan")
    if mesh_l68 is not None and not reasons:
        from recon.mediapipe_landmarks import landmark_disagreement_pct

        # A turned head is judged at its frontal scale where the mesh drives the fit; the
        # regressor's check keeps the plain NME it was bounded with (it lies 8-19 % from the
        # mesh's points even where right, so any leniency keeps wrong fits).
        shortening = 1.0
        if landmark_source is not None and by == "mesh":
            seen = max(float(np.linalg.norm(fit[45] - fit[36])), 1e-6)
            shortening = rig.frontal_iod_px(p.T, cam) / seen
        disagree = landmark_disagreement_pct(fit, mesh_l68, shortening)
    agree = float("nan")
    if depth_m is not None and not reasons:
        agree = depth_agreement(
            rig, p, depth_m, cam, tc.evidence_depth_tol_m, tc.evidence_points, rng
        )
    timing["evidence"] = (time.perf_counter() - t0) * 1000
    if presence < tc.min_presence:
        reasons.append(f"face presence {presence:.2f} in the image")
    elif restarted and presence < tc.restart_min_presence:
        reasons.append(f"face presence {presence:.2f} in the image, too little to start a track")
    if agree < tc.min_depth_agreement:
        reasons.append(f"{100 * agree:.0f} % of the face agrees with the depth")
    if disagree > tc.max_evidence_nme_pct:
        reasons.append(f"the face mesh's landmarks lie {disagree:.0f} % (NME) from the fit")
    confidence = (
        float(np.nan_to_num(presence, nan=1.0) * np.nan_to_num(agree, nan=1.0))
        if self_consistent
        else 0.0
    )
    if reasons:
        return (
            dataclasses.replace(
                state, last_p=None, history=(), run_length=0, last_l=None, eye_history=()
            ),
            FrameResult(
                LOST,
                raw=p_star,
                landmarks_2d=l_px,
                before=res.before,
                after=res.after,
                n_pairs=res.n_pairs_mean,
                fit_rmse_px=fit_rmse,
                restarted=restarted,
                timing_ms=timing,
                message="; ".join(reasons),
                cloud=cloud,
                presence=presence,
                depth_agreement=agree,
                evidence_nme_pct=disagree,
                landmarks_by=by,
                confidence=confidence,
            ),
        )

    if tc.read_blinks and landmark_source is not None:
        p, eyes_now = _with_blinks(p, gray, rig, cam, state, tc)

    # 3. Identity adaptation.
    t0 = time.perf_counter()
    delta = 0.0
    id_frames, id_done = state.identity_frames, state.identity_done
    id_energy = state.identity_energy
    ic = cfg.identity
    run_length = state.run_length + 1
    if identity_due(ic, p, id_done, run_length):
        upd = update_identity(rig, p, l_px, cloud, cam, ic, cfg.refine, rng, id_energy)
        rig, delta, id_energy = upd.rig, upd.delta, upd.energy
        id_frames += 1
        id_done = id_frames >= ic.max_frames or (id_frames >= ic.min_frames and delta < ic.tol)
    timing["identity"] = (time.perf_counter() - t0) * 1000

    # Next frame starts from the refined pose with the regressor's displacements.
    nxt = FaceParams(p.R, p.T, p.e, p_star.D)
    state = TrackState(
        rig,
        (FaceParams(p.R, p.T, p.e), *state.history[:1]),
        nxt,
        id_frames,
        id_done,
        None if id_done else id_energy,
        run_length,
        l_px,
        () if eyes_now is None else (*state.eye_history, eyes_now)[-tc.blink_window :],
    )
    out = fit  # the refined model's landmarks (the paper's Fig. 1a); D only steers the regressor
    return state, FrameResult(
        TRACKED,
        params=FaceParams(p.R, p.T, p.e, p_star.D),
        landmarks_2d=out,
        tracked_2d=l_px,
        raw=p_star,
        before=res.before,
        after=res.after,
        n_pairs=res.n_pairs_mean,
        fit_rmse_px=fit_rmse,
        identity_delta=delta,
        restarted=restarted,
        timing_ms=timing,
        cloud=cloud,
        pairs=res.pairs,
        presence=presence,
        depth_agreement=agree,
        evidence_nme_pct=disagree,
        landmarks_by=by,
        confidence=confidence,
        eyes=eyes_now,
    )
