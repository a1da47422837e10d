"""Mosaic: affine recovery on a synthetic pan, blending, indexing with registration."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from perception.mosaic import Mosaic, estimate_affine, triangular_weight  # noqa: E402

H, W = 120, 160
PX_PER_RAD = 400.0  # pan of 1 rad moves the view 400 px


def textured_scene(seed: int = 0, shape=(260, 700)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = rng.normal(size=shape).astype(np.float32)
    img = cv2.GaussianBlur(n, (0, 0), 2.0) * 0.6 + cv2.GaussianBlur(n, (0, 0), 6.0) * 3.0
    img = (img - img.min()) / (img.max() - img.min()) * 220 + 15
    return img.astype(np.uint8)


def view(scene: np.ndarray, A_scene_from_frame: np.ndarray) -> np.ndarray:
    """Render the frame whose pixel x shows scene point A x."""
    return cv2.warpAffine(scene, A_scene_from_frame, (W, H),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


def pose(pan: float, tilt: float, rot: float = 0.0) -> np.ndarray:
    c, s = np.cos(rot), np.sin(rot)
    return np.array([[c, -s, 100 + PX_PER_RAD * pan], [s, c, 60 + PX_PER_RAD * tilt]])


def corners_error(A: np.ndarray, B: np.ndarray) -> float:
    pts = np.array([[0, 0], [W, 0], [0, H], [W, H], [W / 2, H / 2]], float)
    return float(np.max(np.linalg.norm(pts @ A[:, :2].T + A[:, 2] - (pts @ B[:, :2].T + B[:, 2]),
                                       axis=1)))


def test_synthetic_pan_recovers_the_applied_affine_within_half_a_pixel():
    scene = textured_scene()
    a = pose(0.0, 0.0)
    # pan 7.5 px, tilt 2.25 px and a small roll between the frames
    b = pose(0.01875, 0.005625, rot=0.01)
    f0, f1 = view(scene, a), view(scene, b)
    fit = estimate_affine(f0, f1)
    # true map frame0 -> frame1: x1 = B^-1 A x0
    Ah = np.vstack([a, [0, 0, 1]])
    Bh = np.vstack([b, [0, 0, 1]])
    true = (np.linalg.inv(Bh) @ Ah)[:2]
    assert fit.inliers >= 20
    assert corners_error(fit.A, true) < 0.5


def test_textureless_frames_raise_a_clear_error():
    flat = np.full((H, W), 128, np.uint8)
    with pytest.raises(ValueError, match="feature"):
        estimate_affine(flat, flat)


def test_triangular_weight_peaks_at_centre_and_vanishes_at_edges():
    w = triangular_weight((11, 21))
    assert w[5, 10] == pytest.approx(1.0, abs=1e-5)
    assert w[0, :].max() < 1e-5 and w[:, 0].max() < 1e-5
    assert np.all(np.diff(w[5, :11]) > 0)


def build_sweep(scene, pans):
    m = Mosaic((H, W), margin=(300, 80))
    for p in pans:
        m.add(view(scene, pose(p, 0.0)), pan=p, tilt=0.0)
    return m


def test_mosaic_stores_pan_tilt_with_each_warp_and_chains_them():
    scene = textured_scene(1)
    pans = [0.0, 0.02, 0.04, 0.06, 0.08]
    m = build_sweep(scene, pans)
    assert [e.pan for e in m.entries] == pans
    # the frame at pan p maps into the reference frame by a shift of 400 p px
    for e in m.entries:
        expect = np.array([[1.0, 0, PX_PER_RAD * e.pan], [0, 1.0, 0]])
        assert corners_error(e.A, expect) < 1.0
    # the blended mosaic reproduces the scene where covered
    img = m.image()
    ref = scene[60:60 + H, 100:100 + W + 32]
    got = img[80:80 + H, 300:300 + W + 32]
    assert np.median(np.abs(got.astype(int) - ref.astype(int))) <= 3


def test_indexing_corrects_pan_tilt_hysteresis_and_masks_moving_objects():
    scene = textured_scene(2)
    m = build_sweep(scene, [0.0, 0.02, 0.04, 0.06])
    # the unit reports pan 0.03 but is really 2.5 px further and 1.5 px lower
    true = pose(0.03, 0.0)
    true[0, 2] += 2.5
    true[1, 2] += 1.5
    live = view(scene, true)
    live[40:90, 60:80] = 250  # a bright moving object
    moving = np.zeros((H, W), bool)
    moving[40:90, 60:80] = True
    iv = m.index(0.03, 0.0, live, moving)
    assert iv.correction[0] == pytest.approx(2.5, abs=0.5)
    assert iv.correction[1] == pytest.approx(1.5, abs=0.5)
    fg, _ = m.foreground(live, 0.03, 0.0, moving)
    inner = fg[10:-10, 10:-10]
    obj = moving[10:-10, 10:-10]
    assert inner[obj].mean() > 0.9          # the object is found
    assert inner[~obj].mean() < 0.02        # the registered background is not


def test_empty_mosaic_cannot_be_indexed():
    with pytest.raises(ValueError, match="empty"):
        Mosaic((H, W)).index(0.0, 0.0)


def test_pipeline_in_mosaic_mode_finds_the_moving_object_while_panning():
    from perception.pipeline import CameraPipeline, PipelineParams

    scene = textured_scene(4)
    pans = [0.0, 0.02, 0.04, 0.06, 0.08]
    m = build_sweep(scene, pans)
    pipe = CameraPipeline((H, W), mosaic=m,
                          params=PipelineParams(background="mosaic", warmup=0))
    found = []
    for k, p in enumerate(np.linspace(0.01, 0.07, 8)):
        f = view(scene, pose(p, 0.0))
        x = 30 + 8 * k
        f[30:90, x:x + 18] = 250
        res = pipe.process(f, 0.1 * k, pan=p, tilt=0.0)
        assert len(res.blobs) == 1
        bx, by, bw, bh = res.blobs[0].bbox
        found.append(bx)
        assert abs(bx - x) <= 2 and abs(bw - 18) <= 3 and abs(bh - 60) <= 3
    assert len(set(res.track_ids)) == 1
    with pytest.raises(ValueError, match="pan and tilt"):
        pipe.process(view(scene, pose(0.02, 0.0)), 1.0)
