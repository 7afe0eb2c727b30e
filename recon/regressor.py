"""3D shape regressor (paper sec. 3, Algorithm 1): P = (R, T, e, D) from the colour image.

A cascade of ``N_t`` stages. In stage t, for every landmark i:

1. pixel-difference features [8]: intensity differences of pixel pairs sampled in a disc of
   radius r_t around the landmark's current position (the disc lives on the face plane, in
   metres, so its pixel radius is ``f r_t / T_z``: the paper's "radius rescaled by 1/T_z"; it also
   turns with the face's in-plane rotation);
2. a random forest per landmark, trained to regress the landmark's own 2D offset (in the face
   frame, metres) from those features; the leaves each sample reaches form its local binary
   feature F_(k,i) [24];

then the concatenated binary features Phi^t of all landmarks drive one global ridge regression
``Delta P = W^t Phi^t`` of the whole parameter update (line 11 of Algorithm 1), and
``P^t = P^(t-1) + W^t Phi^t`` (line 13).

The parameters are regressed in a normalised form, so one regressor serves every distance:
the rotation as a right-perturbation ``R <- R exp([delta]_x)``, the translation as
``(T_x / T_z, T_y / T_z, log T_z)``, the expression weights as they are (clipped to [0, 1]), and
the displacements D divided by the pixel scale ``f / T_z`` (metres on the face plane).

Choices where the paper is silent: radii per stage are fixed by config (the paper learns them;
``learn_radius`` picks the first stage's radius from a few candidates on held-out samples), the
forests are scikit-learn random forests, and at run time the trees are walked with vectorised
numpy over all landmarks and trees of a stage at once.

Measured limit: at the benchmark's face sizes (30-55 px wide) the trained cascade does not read
expression weights from the image. Run from the true pose, it returns ~0.87x the weights it is
given (0 from a neutral start); neither a weaker ridge on the expression columns (10-300) nor
extra stages trained from far-off weights (their forests fitted to the expression's landmark
offsets) lifted the slope from a neutral start above 0.15.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import numba
import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import RegressorConfig
from recon.fitting import FaceParams, SubjectRig
from recon.geometry import so3_exp, so3_log

log = logging.getLogger(__name__)

FORMAT_VERSION = 1


# --------------------------------------------------------------------------------------------
# Normalised parameters


def face_scale_px(T: np.ndarray, cam: PinholeCamera) -> float:
    """Pixels per metre on the face plane at depth T_z."""
    return float(0.5 * (cam.fx + cam.fy) / T[2])


def face_roll_2d(R: np.ndarray) -> np.ndarray:
    """2x2 rotation from the face frame (x: subject's left, y: down in the image) to image axes.

    Convention: the head's x axis projected into the image gives the in-plane rotation.
    """
    ax = np.asarray(R)[:2, 0]
    n = np.linalg.norm(ax)
    c, s = (1.0, 0.0) if n < 1e-9 else (ax[0] / n, ax[1] / n)
    return np.array([[c, -s], [s, c]])


def params_delta(p_from: FaceParams, p_to: FaceParams, cam: PinholeCamera) -> np.ndarray:
    """Normalised update (delta(3), dtx, dty, dlogz, de(N_e), dD(136)) taking p_from to p_to."""
    delta = so3_log(np.asarray(p_from.R).T @ np.asarray(p_to.R))
    tf, tt = np.asarray(p_from.T), np.asarray(p_to.T)
    dt = [tt[0] / tt[2] - tf[0] / tf[2], tt[1] / tt[2] - tf[1] / tf[2], np.log(tt[2] / tf[2])]
    Df = np.zeros((68, 2)) if p_from.D is None else p_from.D
    Dt = np.zeros((68, 2)) if p_to.D is None else p_to.D
    dD = (Dt / face_scale_px(tt, cam) - Df / face_scale_px(tf, cam)).reshape(-1)
    return np.concatenate([delta, dt, np.asarray(p_to.e) - np.asarray(p_from.e), dD])


def params_apply(p: FaceParams, dq: np.ndarray, cam: PinholeCamera) -> FaceParams:
    """Apply a normalised update to ``p`` (inverse of :func:`params_delta`)."""
    n_e = len(p.e)
    R = np.asarray(p.R) @ so3_exp(dq[:3])
    T0 = np.asarray(p.T, np.float64)
    z = T0[2] * np.exp(dq[5])
    T = np.array([(T0[0] / T0[2] + dq[3]) * z, (T0[1] / T0[2] + dq[4]) * z, z])
    e = np.clip(np.asarray(p.e) + dq[6 : 6 + n_e], 0.0, 1.0)
    D0 = np.zeros((68, 2)) if p.D is None else p.D
    Dn = D0 / face_scale_px(T0, cam) + dq[6 + n_e :].reshape(68, 2)
    return FaceParams(R, T, e, Dn * face_scale_px(T, cam))


# --------------------------------------------------------------------------------------------
# Features


@dataclass(frozen=True)
class Stage:
    """One trained cascade stage.

    Attributes:
        radius_m: feature disc radius on the face plane, metres.
        offsets: (68, F, 2, 2) float32 pixel-pair offsets per landmark and feature, face frame,
            metres: ``[:, :, 0]`` is point a, ``[:, :, 1]`` point b.
        feature: (68, n_trees, n_nodes) int32 node feature index (-1 at leaves / padding).
        threshold: (68, n_trees, n_nodes) float32 split thresholds (go left if value <= t).
        left, right: (68, n_trees, n_nodes) int32 child node ids (the node itself at leaves).
        leaf: (68, n_trees, n_nodes) int32 global leaf column of a leaf node (-1 elsewhere).
        W: (n_leaves, dim_q) float32 global regression matrix.
        bias: (dim_q,) float32 intercept of the regression.
    """

    radius_m: float
    offsets: np.ndarray
    feature: np.ndarray
    threshold: np.ndarray
    left: np.ndarray
    right: np.ndarray
    leaf: np.ndarray
    W: np.ndarray
    bias: np.ndarray

    @property
    def depth(self) -> int:
        return int(np.ceil(np.log2(self.feature.shape[2] + 1)))


def landmark_frames(
    rig: SubjectRig, ps: list[FaceParams], cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Current landmark pixels (K, 68, 2), pixel scales (K,) and roll matrices (K, 2, 2)."""
    lm = np.stack([rig.landmarks_2d(p, cam) for p in ps])
    scale = np.array([face_scale_px(p.T, cam) for p in ps])
    roll = np.stack([face_roll_2d(p.R) for p in ps])
    return lm, scale, roll


def sample_pixels(
    stack: np.ndarray,
    img_idx: np.ndarray,
    origins: np.ndarray,
    centers: np.ndarray,
    scale: np.ndarray,
    roll: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """Intensities at ``centers + scale * roll @ offsets`` for each sample, nearest pixel.

    Args:
        stack: (M, h, w) uint8 grayscale images (crops of their frames, zero-padded).
        img_idx: (K,) image of each sample.
        origins: (K, 2) frame pixel (column, row) of each sample's crop top-left.
        centers: (K, P, 2) sample centres, frame pixels.
        scale: (K,) pixels per metre; roll: (K, 2, 2).
        offsets: (K, P, Q, 2) or (P, Q, 2) offsets in the face frame, metres.

    Returns:
        (K, P, Q) float32 intensities (pixels outside a crop take its nearest edge pixel).
    """
    off = offsets if offsets.ndim == 4 else offsets[None]
    ox, oy = off[..., 0], off[..., 1]
    rs = roll * scale[:, None, None]  # (K, 2, 2) pixels per metre, rotated
    c = np.rint(
        centers[:, :, None, 0]
        - origins[:, None, None, 0]
        + rs[:, 0, 0, None, None] * ox
        + rs[:, 0, 1, None, None] * oy
    ).astype(np.int64)
    r = np.rint(
        centers[:, :, None, 1]
        - origins[:, None, None, 1]
        + rs[:, 1, 0, None, None] * ox
        + rs[:, 1, 1, None, None] * oy
    ).astype(np.int64)
    np.clip(c, 0, stack.shape[2] - 1, out=c)
    np.clip(r, 0, stack.shape[1] - 1, out=r)
    return stack[img_idx[:, None, None], r, c].astype(np.float32)


# --------------------------------------------------------------------------------------------
# The regressor


@dataclass(frozen=True)
class ShapeRegressor:
    """A trained cascade plus what it was trained for.

    Attributes:
        stages: the cascade.
        model_name: face model it regresses parameters of; n_exp and expression_names with it.
        meta: training settings and statistics (JSON-serialisable).
    """

    stages: tuple[Stage, ...]
    model_name: str
    expression_names: tuple[str, ...]
    meta: dict

    def predict(
        self,
        rig: SubjectRig,
        gray: np.ndarray,
        cam: PinholeCamera,
        init: FaceParams,
        n_stages: int | None = None,
    ) -> FaceParams:
        """P_out = f_r(I, P_in): run the cascade on one grayscale frame from ``init``."""
        if tuple(rig.model.expression_names) != self.expression_names:
            raise ValueError("the regressor was trained for another face model's expressions")
        p = FaceParams(init.R, init.T, init.e, np.zeros((68, 2)) if init.D is None else init.D)
        img = np.ascontiguousarray(gray, np.uint8)
        for st in self.stages[: n_stages or len(self.stages)]:
            lm, scale, roll = landmark_frames(rig, [p], cam)
            phi = _walk_one(
                img,
                lm[0],
                roll[0] * scale[0],
                st.offsets,
                st.feature,
                st.threshold,
                st.left,
                st.right,
                st.leaf,
                st.depth,
            )
            dq = st.bias + st.W[phi].sum(axis=0)
            p = params_apply(p, dq.astype(np.float64), cam)
        return p

    def save_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (the pipeline writes the file)."""
        out = {
            "meta": np.array(
                json.dumps(
                    {
                        "version": FORMAT_VERSION,
                        "model": self.model_name,
                        "expressions": list(self.expression_names),
                        **self.meta,
                    }
                )
            )
        }
        for t, st in enumerate(self.stages):
            for k, v in asdict(st).items():
                out[f"s{t}_{k}"] = np.asarray(v)
        return out

    @classmethod
    def from_arrays(cls, z: dict) -> ShapeRegressor:
        meta = json.loads(str(z["meta"]))
        if meta.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"regressor file version {meta.get('version')} is not "
                f"{FORMAT_VERSION}; train it again with `facerecon train`"
            )
        n = 0
        while f"s{n}_W" in z:
            n += 1
        fields = [f for f in Stage.__dataclass_fields__]
        stages = []
        for t in range(n):
            kw = {k: z[f"s{t}_{k}"] for k in fields}
            kw["radius_m"] = float(kw["radius_m"])
            stages.append(Stage(**kw))
        model, names = meta.pop("model"), tuple(meta.pop("expressions"))
        meta.pop("version")
        return cls(tuple(stages), model, names, meta)


@numba.njit(cache=True, nogil=True)
def _walk_one(img, lm, rs, offsets, feature, threshold, left, right, leaf, depth):
    """:func:`_stage_leaves` for one image (the tracker's case), compiled: (68 * n_trees,)
    leaf columns. ``rs`` is ``scale * roll``; the crop origin is the frame's (0, 0)."""
    L, n_trees, _ = feature.shape
    h, w = img.shape
    out = np.empty(L * n_trees, np.int64)
    for li in range(L):
        cx, cy = lm[li, 0], lm[li, 1]
        for ti in range(n_trees):
            node = 0
            for _ in range(depth):
                f = feature[li, ti, node]
                if f < 0:
                    break
                v = np.zeros(2)
                for k in range(2):
                    ox, oy = offsets[li, f, k, 0], offsets[li, f, k, 1]
                    c = int(np.rint(cx + rs[0, 0] * ox + rs[0, 1] * oy))
                    r = int(np.rint(cy + rs[1, 0] * ox + rs[1, 1] * oy))
                    c = min(max(c, 0), w - 1)
                    r = min(max(r, 0), h - 1)
                    v[k] = img[r, c]
                if v[0] - v[1] <= threshold[li, ti, node]:
                    node = left[li, ti, node]
                else:
                    node = right[li, ti, node]
            out[li * n_trees + ti] = leaf[li, ti, node]
    return out


def _stage_leaves(st: Stage, stack, img_idx, origins, lm, scale, roll) -> np.ndarray:
    """Walk all trees of a stage for K samples: (K, 68 * n_trees) global leaf columns."""
    K = len(img_idx)
    L, n_trees, _ = st.feature.shape
    node = np.zeros((K, L, n_trees), np.int64)
    li = np.arange(L)[None, :, None]
    ti = np.arange(n_trees)[None, None, :]
    for _ in range(st.depth):
        f = st.feature[li, ti, node]  # (K, L, n_trees)
        is_split = f >= 0
        fs = np.where(is_split, f, 0)
        pair = st.offsets[li, fs]  # (K, L, n_trees, 2, 2)
        a = sample_pixels(stack, img_idx, origins, lm, scale, roll, pair[..., 0, :])
        b = sample_pixels(stack, img_idx, origins, lm, scale, roll, pair[..., 1, :])
        go_left = (a - b) <= st.threshold[li, ti, node]
        nxt = np.where(go_left, st.left[li, ti, node], st.right[li, ti, node])
        node = np.where(is_split, nxt, node)
    leaf = st.leaf[li, ti, node]
    return leaf.reshape(K, -1)


# --------------------------------------------------------------------------------------------
# Training (Algorithm 1)


@dataclass(frozen=True)
class TrainingSample:
    """One training image and its truth.

    Attributes:
        gray: (h, w) uint8 grayscale crop around the face.
        origin: (2,) frame pixel (column, row) of the crop's top-left.
        truth: true (R, T, e, D) for the tracker's model (D = true landmarks - projection).
        rig_index: which training subject rig (identity) the sample belongs to.
    """

    gray: np.ndarray
    origin: np.ndarray
    truth: FaceParams
    rig_index: int


def perturb(
    p: FaceParams, rng: np.random.Generator, cfg: RegressorConfig, large: bool
) -> FaceParams:
    """A guess P^0 near the truth: small (tracking from the last frame) or large (a restart)."""
    k = 1.0 if not large else cfg.large_factor
    rot = rng.normal(size=3) * np.radians(cfg.guess_rot_deg) * k
    R = np.asarray(p.R) @ so3_exp(rot)
    T = np.asarray(p.T, np.float64)
    z = T[2] * np.exp(rng.normal() * cfg.guess_logz * k)
    shift = rng.normal(size=2) * cfg.guess_shift * k
    T = np.array([(T[0] / T[2] + shift[0]) * z, (T[1] / T[2] + shift[1]) * z, z])
    e = np.asarray(p.e, np.float64).copy()
    if large:
        e = np.zeros_like(e)
    else:
        e = np.clip(e + rng.normal(size=e.shape) * cfg.guess_e * (rng.random(e.shape) < 0.3), 0, 1)
    D = None if p.D is None else (p.D * rng.uniform(0.0, 1.0) if not large else np.zeros((68, 2)))
    return FaceParams(R, T, e, D)


def train_regressor(
    model: fm.FaceModel,
    rigs: list[SubjectRig],
    samples: list[TrainingSample],
    cam: PinholeCamera,
    cfg: RegressorConfig,
    progress: bool = True,
    workers: int = 1,
) -> ShapeRegressor:
    """Algorithm 1 on guess-truth pairs made by perturbing each sample ``cfg.augment`` times.

    A stage's 68 forests are fitted ``workers`` at a time (threads: scikit-learn grows trees
    without the GIL). Each forest's seed is drawn before any is fitted, in landmark order, so
    the regressor is the same bit for bit for any number of workers.
    """
    from tqdm import tqdm

    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")

    rng = np.random.default_rng(cfg.seed)
    pairs = []  # (sample index, guess)
    for k, s in enumerate(samples):
        for a in range(cfg.augment):
            large = a < round(cfg.augment * cfg.large_fraction)
            pairs.append((k, perturb(s.truth, rng, cfg, large)))
    N = len(pairs)
    h = max(s.gray.shape[0] for s in samples)
    w = max(s.gray.shape[1] for s in samples)
    stack = np.zeros((len(samples), h, w), np.uint8)
    for k, s in enumerate(samples):
        stack[k, : s.gray.shape[0], : s.gray.shape[1]] = s.gray
    img_idx = np.array([k for k, _ in pairs], np.int64)
    origins = np.stack([samples[k].origin for k, _ in pairs]).astype(np.float64)
    cur = [g for _, g in pairs]
    truth = [samples[k].truth for k, _ in pairs]
    groups = {}
    for j, (k, _) in enumerate(pairs):
        groups.setdefault(samples[k].rig_index, []).append(j)
    groups = {g: np.array(v) for g, v in groups.items()}
    truth_lm = _batch_landmarks(rigs, groups, truth, cam)
    stages = []
    stats = []
    for t in range(cfg.stages):
        radius = cfg.radii_m[min(t, len(cfg.radii_m) - 1)]
        lm = _batch_landmarks(rigs, groups, cur, cam)
        tgt_lm = truth_lm
        scale = np.array([face_scale_px(p.T, cam) for p in cur])
        roll = np.stack([face_roll_2d(p.R) for p in cur])
        # Local targets: each landmark's offset in its face frame, metres.
        local = np.einsum("kba,kpb->kpa", roll, tgt_lm - lm) / scale[:, None, None]
        offsets = _sample_offsets(rng, cfg.n_features, radius)
        n_leaves_tree = 2**cfg.tree_depth
        n_nodes = 2 ** (cfg.tree_depth + 1) - 1
        feat = np.full((68, cfg.n_trees, n_nodes), -1, np.int32)
        thr = np.zeros((68, cfg.n_trees, n_nodes), np.float32)
        left = np.tile(np.arange(n_nodes, dtype=np.int32), (68, cfg.n_trees, 1))
        right = left.copy()
        leaf = np.full((68, cfg.n_trees, n_nodes), -1, np.int32)
        phi = np.empty((N, 68 * cfg.n_trees), np.int64)
        # One seed per landmark, drawn in landmark order before any forest is fitted.
        seeds = [int(rng.integers(1 << 31)) for _ in range(68)]
        fit = functools.partial(
            _fit_landmark, stack, img_idx, origins, lm, scale, roll, offsets, local, cfg
        )
        with ordered_map(fit, range(68), seeds, workers=workers) as fitted:
            it = tqdm(
                fitted,
                total=68,
                desc=f"stage {t + 1}/{cfg.stages} forests",
                disable=not progress,
                leave=False,
            )
            for i, (trees, applied) in enumerate(it):
                for tr, tree in enumerate(trees):
                    nn = tree.node_count
                    base = (i * cfg.n_trees + tr) * n_leaves_tree
                    is_leaf = tree.children_left[:nn] < 0
                    leaf_ids = np.full(nn, -1, np.int32)
                    leaf_ids[is_leaf] = base + np.arange(is_leaf.sum())
                    feat[i, tr, :nn] = np.where(is_leaf, -1, tree.feature[:nn])
                    thr[i, tr, :nn] = tree.threshold[:nn]
                    left[i, tr, :nn] = np.where(is_leaf, np.arange(nn), tree.children_left[:nn])
                    right[i, tr, :nn] = np.where(is_leaf, np.arange(nn), tree.children_right[:nn])
                    leaf[i, tr, :nn] = leaf_ids
                    phi[:, i * cfg.n_trees + tr] = leaf_ids[applied[:, tr]]
        n_cols = 68 * cfg.n_trees * n_leaves_tree
        dq = np.stack([params_delta(p, g, cam) for p, g in zip(cur, truth, strict=True)])
        W, bias = _ridge_sparse(phi, n_cols, dq, cfg.ridge)
        stage = Stage(
            radius,
            offsets.astype(np.float32),
            feat,
            thr,
            left,
            right,
            leaf,
            W.astype(np.float32),
            bias.astype(np.float32),
        )
        stages.append(stage)
        upd = bias + W[phi].sum(axis=1)
        cur = [params_apply(p, u, cam) for p, u in zip(cur, upd, strict=True)]
        err = np.sqrt(
            np.mean(
                np.sum((_batch_landmarks(rigs, groups, cur, cam) - truth_lm) ** 2, axis=2), axis=1
            )
        )
        stats.append({"stage": t + 1, "radius_m": radius, "train_rmse_px": float(np.mean(err))})
        log.info(
            "stage %d/%d: training landmark RMSE %.2f px", t + 1, cfg.stages, float(np.mean(err))
        )
    meta = {"config": asdict(cfg), "n_samples": N, "stages": stats}
    return ShapeRegressor(tuple(stages), model.name, tuple(model.expression_names), meta)


@contextlib.contextmanager
def ordered_map(fn, *iterables, workers: int) -> Iterator[Iterator]:
    """``map(fn, *iterables)`` on ``workers`` threads (1: in this thread), results in input
    order. Leaving the block early (an error, Ctrl-C) cancels the calls not yet started."""
    if workers == 1:
        yield map(fn, *iterables)
        return
    ex = ThreadPoolExecutor(workers)
    try:
        yield ex.map(fn, *iterables)
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _fit_landmark(
    stack, img_idx, origins, lm, scale, roll, offsets, local, cfg: RegressorConfig, i, seed
) -> tuple[list, np.ndarray]:
    """Landmark ``i``'s forest of the stage, fitted to its local offsets: its trees
    (scikit-learn ``Tree``) and the node each sample reaches in each, (N, n_trees)."""
    from sklearn.ensemble import RandomForestRegressor

    X = _features(stack, img_idx, origins, lm[:, i], scale, roll, offsets[i])
    rf = RandomForestRegressor(
        n_estimators=cfg.n_trees,
        max_depth=cfg.tree_depth,
        max_features=cfg.max_features,
        min_samples_leaf=5,
        bootstrap=True,
        max_samples=0.7,
        random_state=seed,
        n_jobs=1,
    )
    rf.fit(X, local[:, i])
    return [est.tree_ for est in rf.estimators_], rf.apply(X)


def _batch_landmarks(
    rigs: list[SubjectRig], groups: dict, ps: list[FaceParams], cam: PinholeCamera
) -> np.ndarray:
    """(N, 68, 2) landmarks of parameter sets ``ps``, computed per subject in batches."""
    out = np.empty((len(ps), 68, 2))
    for g, js in groups.items():
        sel = [ps[j] for j in js]
        D = np.stack([np.zeros((68, 2)) if p.D is None else p.D for p in sel])
        out[js] = rigs[g].landmarks_2d_batch(
            np.stack([p.R for p in sel]),
            np.stack([p.T for p in sel]),
            np.stack([p.e for p in sel]),
            D,
            cam,
        )
    return out


def _sample_offsets(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    """(68, n, 2, 2) random pixel-pair offsets, uniform in a disc of ``radius`` metres."""
    r = radius * np.sqrt(rng.random((68, n, 2)))
    a = rng.uniform(0, 2 * np.pi, (68, n, 2))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def _features(stack, img_idx, origins, centers, scale, roll, offsets) -> np.ndarray:
    """(N, F) pixel-difference features of one landmark for all samples."""
    args = (stack, img_idx, origins, centers[:, None, :], scale, roll)
    pa = sample_pixels(*args, offsets[None, :, 0, :])
    pb = sample_pixels(*args, offsets[None, :, 1, :])
    return (pa - pb)[:, 0, :]


def _ridge_sparse(
    phi: np.ndarray, n_cols: int, Y: np.ndarray, lam: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ridge regression ``Y ~ bias + Phi W`` with binary Phi given by active columns per row."""
    import scipy.linalg
    import scipy.sparse as sp

    N, A = phi.shape
    rows = np.repeat(np.arange(N), A)
    X = sp.csr_matrix((np.ones(N * A), (rows, phi.reshape(-1))), shape=(N, n_cols))
    mean_y = Y.mean(axis=0)
    mean_x = np.asarray(X.mean(axis=0)).ravel()
    G = (X.T @ X).toarray() - N * np.outer(mean_x, mean_x)
    G[np.diag_indices_from(G)] += lam * N / max(A, 1)
    rhs = np.asarray(X.T @ (Y - mean_y))
    W = scipy.linalg.solve(G, rhs, assume_a="pos")
    return W, mean_y - mean_x @ W
