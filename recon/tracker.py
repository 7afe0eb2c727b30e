"""The tracker (paper sec. 2.2, Fig. 2): frame after frame, regress, refine, adapt identity.

For each frame:

1. the landmark source gives P* = (R, T, e, D): the shape regressor run from the previous
   frame's P (or, when there is no track, from a face detection, with ``restart_passes``
   passes of the cascade); the tracked landmarks are ``l = Pi_p(S(P*)) + D``;
2. the depth map is cut around the predicted head into a point cloud with Open3D normals, and
   (R, T, e) are refined against l and the cloud (eq. 8-11), with theta* = P* and the two
   previous frames for the smoothness term;
3. during the first frames the identity is updated by one coordinate-descent sweep (eq. 12-13)
   until it converges or ``identity.max_frames`` have passed;
4. the frame is declared lost when the refined model and the tracked landmarks disagree
   (landmark RMSE, scaled to 2 m), when too few ICP pairs are found, or when the point-to-plane
   residual is too large; the next frame then restarts from the detector.

The state between frames is a frozen :class:`TrackState`; :func:`track_frame` is
``(state, frame, model, cfg) -> (state, result)``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from recon.camera import PinholeCamera
from recon.config import Config
from recon.detect import detect_face, params_from_box
from recon.fitting import FaceParams, SubjectRig
from recon.identity import IdentityEnergy, update_identity
from recon.refine import DepthCloud, Energies, IcpPairs, prepare_cloud, refine
from recon.regressor import ShapeRegressor

TRACKED, LOST, NO_FACE = "tracked", "lost", "no_face"

LandmarkSource = Callable[..., FaceParams | None]
"""An alternative landmark source, called as ``source(rgb, depth_m, rig, cam, last_p)`` and
returning P* (with D) or None when it finds no face (see recon.mediapipe_landmarks)."""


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
    """

    rig: SubjectRig
    history: tuple[FaceParams, ...] = ()
    last_p: FaceParams | None = None
    identity_frames: int = 0
    identity_done: bool = False
    identity_energy: IdentityEnergy | None = None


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


def track_frame(
    state: TrackState,
    color: np.ndarray,
    depth_m: np.ndarray | None,
    cam: PinholeCamera,
    regressor: ShapeRegressor | None,
    cfg: Config,
    frame_index: int = 0,
    landmark_source: LandmarkSource | None = None,
) -> tuple[TrackState, FrameResult]:
    """Track one frame. ``depth_m`` may be None (then the frame is tracked from colour only)."""
    tc = cfg.tracker
    timing: dict[str, float] = {}
    rig = state.rig
    rng = np.random.default_rng([frame_index, 7])
    gray = _gray(color)

    # 1. P* from the landmark source.
    t0 = time.perf_counter()
    restarted = state.last_p is None
    p_star = None
    if landmark_source is not None:
        p_star = landmark_source(color, depth_m, rig, cam, state.last_p)
    elif regressor is not None:
        p_star = regress(rig, gray, depth_m, cam, regressor, state.last_p, tc)
    timing["regress"] = (time.perf_counter() - t0) * 1000
    if p_star is None:
        return (
            dataclasses.replace(state, last_p=None, history=()),
            FrameResult(NO_FACE, restarted=restarted, timing_ms=timing, message="no face found"),
        )
    l_px = rig.landmarks_2d(p_star, cam, with_d=tc.landmarks_with_d)

    # 2. Refinement against the landmarks and the depth cloud.
    t0 = time.perf_counter()
    use_3d = tc.use_3d and depth_m is not None
    cloud = prepare_cloud(depth_m, cam, rig, p_star, cfg.refine) if use_3d else None
    prev = (state.history[0], state.history[1]) if len(state.history) >= 2 else None
    res = refine(
        rig, cam, cloud, p_star, l_px, cfg.refine, star=p_star, prev=prev, use_3d=use_3d, rng=rng
    )
    timing["refine"] = (time.perf_counter() - t0) * 1000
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
    if reasons:
        return (
            dataclasses.replace(state, last_p=None, history=()),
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
            ),
        )

    # 3. Identity adaptation.
    t0 = time.perf_counter()
    delta = 0.0
    id_frames, id_done = state.identity_frames, state.identity_done
    id_energy = state.identity_energy
    ic = cfg.identity
    if ic.enabled and not id_done:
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
    )
