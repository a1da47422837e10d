"""Multimodal background: mode update rule, new modes, feedback learning rates, blobs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from perception.detector import (Blob, BlobParams, DetectorParams,  # noqa: E402
                                 MultimodalBackground, Verdict, find_blobs)

SHAPE = (24, 32)


def settled(value=100, n=150, **kw) -> MultimodalBackground:
    bg = MultimodalBackground(SHAPE, DetectorParams(**kw))
    for _ in range(n):
        bg.apply(np.full(SHAPE, value, np.uint8))
    return bg


def test_constant_scene_is_background():
    bg = settled()
    assert not bg.segment(np.full(SHAPE, 100, np.uint8)).any()


def test_mode_update_follows_theta_plus_lambda_times_error():
    bg = settled(bootstrap_frames=0)
    lam = bg.params.lam_default
    mu0, rho0 = bg.mu[0].copy(), bg.rho[0].copy()
    f = np.full(SHAPE, 110, np.uint8)  # inside the mode (width >= 20)
    assert not bg.segment(f).any()
    bg.adapt()
    np.testing.assert_allclose(bg.mu[0], mu0 + lam * (110 - mu0), rtol=1e-5)
    np.testing.assert_allclose(bg.rho[0], rho0 + lam * (1 - rho0), rtol=1e-5)


def test_unmatched_value_starts_a_new_low_probability_mode_and_is_foreground():
    bg = settled()
    f = np.full(SHAPE, 100, np.uint8)
    f[5:10, 5:10] = 220
    fg = bg.segment(f)
    assert fg[5:10, 5:10].all() and fg.sum() == 25
    bg.adapt()
    new = np.isclose(bg.mu[:, 7, 7], 220)
    assert new.sum() == 1
    k = int(np.argmax(new))
    assert bg.rho[k, 7, 7] == pytest.approx(bg.params.initial_probability)
    assert bg.width[k, 7, 7] == pytest.approx(bg.params.initial_width)
    assert bg.params.modes == 3 and bg.mu.shape[0] == 3


def test_at_most_three_modes_weakest_is_replaced():
    bg = settled()
    for v in (30, 160, 230):  # three new values in turn
        f = np.full(SHAPE, v, np.uint8)
        bg.apply(f)
    centres = sorted(bg.mu[:, 0, 0].round().tolist())
    # the settled mode (100, high rho) survives; 30 was the weakest when 230 came
    assert 100 in [round(c) for c in centres]
    assert 230 in [round(c) for c in centres]
    assert len(centres) == 3


def test_object_becomes_background_after_enough_frames_at_default_rate():
    bg = settled()
    f = np.full(SHAPE, 100, np.uint8)
    f[:, :8] = 200
    frames = 0
    while bg.apply(f)[:, :8].any():
        frames += 1
        assert frames < 200
    # rho climbs from 0.05 past 0.35 at rate 0.01: about 38 frames
    assert 25 <= frames <= 60


def blob_of(bg, sl):
    x0, x1 = sl[1].start, sl[1].stop
    y0, y1 = sl[0].start, sl[0].stop
    return Blob((x0, y0, x1 - x0, y1 - y0), (x1 - x0) * (y1 - y0),
                np.ones((y1 - y0, x1 - x0), bool))


@pytest.mark.parametrize("verdict,faster", [(Verdict.REJECTED, True), (Verdict.CONFIDENT, False)])
def test_feedback_rejected_is_absorbed_fast_confident_stays(verdict, faster):
    frames_needed = {}
    for mode in (Verdict.DEFAULT, verdict):
        bg = settled()
        f = np.full(SHAPE, 100, np.uint8)
        sl = (slice(4, 14), slice(4, 12))
        f[sl] = 200
        n = 0
        while n < 400:
            fg = bg.segment(f)
            if not fg[sl].any():
                break
            bg.adapt(bg.learning_rates([blob_of(bg, sl)], [mode]))
            n += 1
        frames_needed[mode] = n
    if faster:
        assert frames_needed[verdict] * 4 < frames_needed[Verdict.DEFAULT]
    else:
        assert frames_needed[verdict] > 4 * frames_needed[Verdict.DEFAULT]


def test_learning_rate_map_values():
    bg = settled()
    sl1, sl2 = (slice(0, 4), slice(0, 4)), (slice(10, 14), slice(10, 14))
    lam = bg.learning_rates([blob_of(bg, sl1), blob_of(bg, sl2)],
                            [Verdict.CONFIDENT, Verdict.REJECTED])
    p = bg.params
    assert p.lam_confident < p.lam_default < p.lam_rejected
    assert np.all(lam[sl1] == np.float32(p.lam_confident))
    assert np.all(lam[sl2] == np.float32(p.lam_rejected))
    assert lam[20, 20] == np.float32(p.lam_default)


def test_bad_inputs_are_named():
    bg = MultimodalBackground(SHAPE)
    with pytest.raises(ValueError, match="frame shape"):
        bg.segment(np.zeros((5, 5), np.uint8))
    with pytest.raises(RuntimeError, match="segment"):
        bg.adapt()
    with pytest.raises(ValueError, match="modes"):
        DetectorParams(modes=4)
    with pytest.raises(ValueError, match="lam_default"):
        DetectorParams(lam_default=1.5)


def test_find_blobs_groups_components_and_drops_specks():
    fg = np.zeros((60, 80), bool)
    fg[10:40, 10:22] = True      # a person-sized block
    fg[10:30, 50:70] = True      # another
    fg[55, 5] = True             # a speck
    blobs = find_blobs(fg, BlobParams(min_area=50))
    boxes = sorted(b.bbox for b in blobs)
    assert len(boxes) == 2
    assert boxes[0][0] == 10 and boxes[0][2] == 12 and boxes[0][3] == 30
    for b in blobs:
        assert b.mask.shape == (b.bbox[3], b.bbox[2]) and b.mask.sum() == b.area


def test_same_input_same_output():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 255, size=(20, *SHAPE), dtype=np.uint8)
    outs = []
    for _ in range(2):
        bg = MultimodalBackground(SHAPE)
        outs.append(np.stack([bg.apply(f) for f in frames]))
    assert np.array_equal(outs[0], outs[1])


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 30),
       rate=st.sampled_from([None, 0.0, 0.05, 1.0]), bootstrap=st.sampled_from([0, 100]))
def test_model_parameters_stay_in_range(seed, n, rate, bootstrap):
    """Whatever the frames and rates: 0 <= rho <= 1, widths within their bounds, centres are
    grey levels, and the probabilities of a pixel's modes never sum above 1."""
    rng = np.random.default_rng(seed)
    bg = MultimodalBackground((6, 7), DetectorParams(bootstrap_frames=bootstrap))
    p = bg.params
    for _ in range(n):
        bg.apply(rng.integers(0, 256, (6, 7)).astype(np.uint8), rate)
    assert np.all((bg.rho >= 0) & (bg.rho <= 1 + 1e-6))
    assert np.all(bg.rho.sum(axis=0) <= 1 + 1e-5)
    assert np.all((bg.width >= p.min_width - 1e-4) & (bg.width <= p.max_width + 1e-4))
    assert np.all((bg.mu >= 0) & (bg.mu <= 255))
