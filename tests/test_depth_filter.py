import numpy as np
import pytest

from recon.config import DepthFilterConfig
from recon.depth_filter import color_guided_depth, correct_prior, recover_depth, render_prior
from recon.geometry import head_rotation

ATOL_M = 1e-5
"""float32 depth in metres after a few iterations."""


def _reference_eq16(Z, V, C, cfg):
    """Eq. 15-16 written out pixel by pixel (the test's independent implementation)."""
    h, w = Z.shape
    r = cfg.radius_px
    nb = [(a, b) for a in range(-r, r + 1) for b in range(-r, r + 1) if (a, b) != (0, 0)]
    X0 = np.where(Z > 0, Z, np.where(V > 0, V, 0.0))
    valid = X0 > 0
    alpha = {}
    for i in range(h):
        for j in range(w):
            if not valid[i, j]:
                continue
            ws = {}
            for a, b in nb:
                y, x = i + a, j + b
                if 0 <= y < h and 0 <= x < w and valid[y, x]:
                    dc = np.sum((C[i, j].astype(float) - C[y, x]) ** 2)
                    dd = X0[i, j] - X0[y, x]
                    ws[(y, x)] = np.exp(
                        -(a * a + b * b) / (2 * cfg.sigma_space_px**2)
                        - dc / (2 * cfg.sigma_color**2)
                        - dd * dd / (2 * cfg.sigma_depth_m**2)
                    )
            tot = sum(ws.values())
            alpha[(i, j)] = {k: v / tot for k, v in ws.items()} if tot > 0 else {}
    X = X0.copy()
    for _ in range(cfg.iterations):
        Xn = X.copy()
        for i in range(h):
            for j in range(w):
                if not valid[i, j]:
                    continue
                ld = cfg.lambda_d if Z[i, j] > 0 else 0.0
                lf = cfg.lambda_f if V[i, j] > 0 else 0.0
                num, den = ld * Z[i, j] + lf * V[i, j], ld + lf
                for (y, x), a_ij in alpha[(i, j)].items():
                    s = a_ij + alpha[(y, x)].get((i, j), 0.0)
                    num += s * X[y, x]
                    den += s
                Xn[i, j] = num / den
        X = Xn
    return X


def test_eq16_matches_a_direct_implementation(rng):
    h, w = 9, 11
    V = (1.5 + 0.01 * rng.standard_normal((h, w))).astype(np.float32)
    Z = (V + 0.004 * rng.standard_normal((h, w))).astype(np.float32)
    Z[2, 3] = Z[6, 8] = 0.0  # holes the prior fills
    V[0, :] = 0.0  # no prior on the top row
    C = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    cfg = DepthFilterConfig(
        lambda_d=0.7,
        lambda_f=1.3,
        iterations=4,
        sigma_color=40.0,
        prior_max_gap_m=1.0,
        prior_correction_sigma_px=0.0,
    )
    got = recover_depth(Z, C, V, (0, h, 0, w), cfg)
    want = _reference_eq16(Z.astype(np.float64), V.astype(np.float64), C, cfg)
    np.testing.assert_allclose(got, want, atol=ATOL_M)


def test_outside_the_box_is_untouched_and_inputs_are_checked(rng):
    Z = (2.0 + 0.005 * rng.standard_normal((40, 50))).astype(np.float32)
    C = np.zeros((40, 50, 3), np.uint8)
    out = recover_depth(Z, C, Z, (10, 30, 5, 45), DepthFilterConfig())
    np.testing.assert_array_equal(out[:10], Z[:10])
    np.testing.assert_array_equal(out[:, :5], Z[:, :5])
    assert not np.array_equal(out[10:30, 5:45], Z[10:30, 5:45])
    with pytest.raises(ValueError, match="registered"):
        recover_depth(Z, C[:20], Z, (0, 40, 0, 50), DepthFilterConfig())
    with pytest.raises(ValueError, match="differ"):
        recover_depth(Z, C, Z[:20], (0, 40, 0, 50), DepthFilterConfig())


def _bowl(h=60, w=80):
    """A bowl with a nose: a 2 cm bump 2 px wide that smoothing flattens."""
    yy, xx = np.mgrid[:h, :w]
    r2 = (xx - w / 2) ** 2 + (yy - h / 2) ** 2
    return (1.8 + 0.00002 * r2 - 0.02 * np.exp(-r2 / 8.0)).astype(np.float32)


def test_face_prior_beats_the_colour_guided_filter_on_noisy_depth(rng):
    true = _bowl()
    Z = (true + 0.006 * rng.standard_normal(true.shape)).astype(np.float32)
    C = np.full(true.shape + (3,), 120, np.uint8)
    box = (0, true.shape[0], 0, true.shape[1])
    cfg = DepthFilterConfig()
    yy, xx = np.mgrid[: true.shape[0], : true.shape[1]]
    nose = (xx - 40) ** 2 + (yy - 30) ** 2 <= 9

    def err(x):
        return np.abs(x - true).mean(), np.abs(x - true)[nose].mean()

    raw, raw_nose = err(Z)
    cg, cg_nose = err(color_guided_depth(Z, C, box, cfg))
    # The prior is off by a smooth 4 mm (a pose error); the correction takes that out.
    V = true + 0.004
    drwfp, drwfp_nose = err(recover_depth(Z, C, V, box, cfg))
    assert cg < 0.5 * raw and drwfp < cg
    assert cg_nose > 0.003 and drwfp_nose < 0.4 * cg_nose  # smoothing flattens the nose
    plain = DepthFilterConfig(prior_correction_sigma_px=0.0)
    biased = recover_depth(Z, C, V, box, plain) - true
    assert np.median(biased) > 0.003  # without the correction the offset stays


def test_correct_prior_removes_a_smooth_offset_and_keeps_the_relief(rng):
    true = _bowl()
    Z = (true + 0.005 * rng.standard_normal(true.shape)).astype(np.float32)
    V = (true + 0.01).astype(np.float32)
    Vc = correct_prior(Z, V, 3.0, 0.03)
    inner = (slice(10, -10), slice(10, -10))
    assert np.abs(Vc - true)[inner].mean() < 0.001 < np.abs(V - true)[inner].mean()


def test_occluders_keep_their_depth_and_mixed_pixels_behind_take_the_prior():
    V = np.full((20, 20), 2.0, np.float32)
    Z = V.copy()
    Z[5:9, 5:9] = 1.6  # a hand 40 cm in front of the face
    Z[14, 14] = 3.5  # a mixed pixel far behind it
    C = np.full((20, 20, 3), 100, np.uint8)
    out = recover_depth(Z, C, V, (0, 20, 0, 20), DepthFilterConfig(lambda_f=10.0))
    assert np.all(np.abs(out[6:8, 6:8] - 1.6) < 0.01)
    assert abs(out[14, 14] - 2.0) < 0.002
    # Without a prior the filter has nothing to replace the mixed pixel with.
    cg = color_guided_depth(Z, C, (0, 20, 0, 20), DepthFilterConfig())
    assert cg[14, 14] > 2.5


def test_render_prior_face_box(proc_model, cam_asym):
    bs = proc_model.blendshapes()
    R = head_rotation(0.2, 0.0, 0.0)
    pr = render_prior(
        proc_model, bs, R, np.array([0.0, 0.0, 1.2]), np.zeros(proc_model.n_exp), cam_asym
    )
    r0, r1, c0, c1 = pr.roi
    assert pr.depth_m.shape == (cam_asym.height, cam_asym.width)
    assert np.all(pr.depth_m[pr.render.mask] > 1.0)
    inside = pr.render.mask[r0:r1, c0:c1].mean()
    assert inside > 0.5 and pr.render.mask.sum() > pr.render.mask[r0:r1, c0:c1].sum() * 0.9
