"""Silhouette classifier: normalisation, translation choice, training, rejection, sequences."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cv2")

from perception.classifier import (CLASSES, REJECT, SequenceClassifier,  # noqa: E402
                                   SilhouetteClassifier, load_chips, normalise_silhouette,
                                   shifted)


def test_normalise_keeps_aspect_and_centres():
    chip = normalise_silhouette(np.ones((40, 10), bool))
    assert chip.shape == (20, 20) and chip.dtype == np.uint8
    cols = np.nonzero(chip.any(axis=0))[0]
    assert chip.any(axis=1).all()                      # tallest side fills the height
    assert len(cols) == 5 and cols[0] == 7             # 40x10 -> 20x5, centred
    wide = normalise_silhouette(np.ones((5, 50), bool))
    assert wide.any(axis=0).all() and wide.any(axis=1).sum() == 2
    with pytest.raises(ValueError, match="silhouette"):
        normalise_silhouette(np.zeros((0, 3), bool))


def test_shifted_translates_horizontally_with_zero_fill():
    c = np.zeros((1, 4, 4), np.uint8)
    c[0, :, 1] = 1
    s = shifted(c, 1).reshape(1, 3, 4, 4)
    assert s[0, 0, :, 0].all() and s[0, 1, :, 1].all() and s[0, 2, :, 2].all()
    assert s.sum() == 12


def synth(rng, kind, n):
    """Toy silhouettes: tall thin bars (person), wide bars (vehicle), two bars (people),
    speckle (reject), with random horizontal offsets."""
    out = []
    for _ in range(n):
        m = np.zeros((20, 20), np.uint8)
        off = int(rng.integers(-3, 4))
        if kind == "person":
            m[:, 8 + off:12 + off] = 1
        elif kind == "people":
            m[2:, 3 + off:7 + off] = 1
            m[:, 12 + off:16 + off] = 1
        elif kind == "vehicle":
            m[7:15, :] = 1
        else:
            m = (rng.random((20, 20)) < 0.3).astype(np.uint8)
        flip = rng.random((20, 20)) < 0.02
        out.append(m ^ flip)
    return np.array(out)


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(0)
    kinds = list(CLASSES) + [REJECT]
    X = np.concatenate([synth(rng, k, 60) for k in kinds])
    y = np.repeat(kinds, 60)
    Xv = np.concatenate([synth(rng, k, 40) for k in kinds])
    yv = np.repeat(kinds, 40)
    return SilhouetteClassifier.fit(X, y, Xv, yv, detection_rate=0.9), Xv, yv


def test_training_separates_classes_and_rejects_spurious(trained):
    clf, Xv, yv = trained
    figs = clf.evaluate(Xv, yv)
    for c in CLASSES:
        assert figs[c]["error_rate"] <= 0.15
    assert figs[REJECT]["rejection_rate"] >= 0.8


def test_thresholds_accept_about_the_chosen_fraction_on_validation(trained):
    clf, Xv, yv = trained
    pred = clf.predict_chips(Xv)
    for ci, c in enumerate(CLASSES):
        acc = np.mean(pred[yv == c] == ci)
        assert 0.8 <= acc <= 1.0


def test_translation_maximises_the_top_two_gap(trained):
    clf = trained[0]
    m = np.zeros((20, 20), np.uint8)
    m[:, 5:9] = 1  # a person bar off centre
    g, shift = clf.score_chips(m[None])
    X = shifted(m[None], clf.max_shift)[0]
    z = 1 / (1 + np.exp(-(X @ clf.weights.T + clf.bias)))
    gaps = np.sort(z, axis=1)[:, -1] - np.sort(z, axis=1)[:, -2]
    assert gaps[shift[0] + clf.max_shift] == pytest.approx(gaps.max(), abs=1e-6)
    assert clf.classify(np.ones((60, 12), bool)).label == "person"


def test_save_load_round_trip(tmp_path, trained):
    clf, Xv, _ = trained
    clf.info = {"note": "x"}
    clf.save(tmp_path / "m.npz")
    back = SilhouetteClassifier.load(tmp_path / "m.npz")
    assert np.array_equal(back.predict_chips(Xv), clf.predict_chips(Xv))
    assert back.info == {"note": "x"}
    with pytest.raises(ValueError, match="cannot load"):
        SilhouetteClassifier.load(tmp_path / "missing.npz")


def test_training_needs_every_class():
    X = np.zeros((4, 20, 20), np.uint8)
    with pytest.raises(ValueError, match="vehicle"):
        SilhouetteClassifier.fit(X, ["person", "people", REJECT, REJECT], X, ["person"] * 4)


def test_sequence_classifier_maps_label_distributions():
    rng = np.random.default_rng(1)
    rows, outs = [], []
    for _ in range(50):
        for o, p in (("person", [0.8, 0.1, 0.0, 0.1]), ("people", [0.2, 0.7, 0.0, 0.1]),
                     ("vehicle", [0.0, 0.05, 0.9, 0.05]), ("unknown", [0.2, 0.1, 0.1, 0.6])):
            rows.append(rng.multinomial(15, p))
            outs.append(o)
    seq = SequenceClassifier.fit(np.array(rows), np.array(outs))
    assert seq.predict([12, 1, 0, 2])[0] == "person"
    assert seq.predict([1, 1, 0, 13])[0] == "unknown"
    assert seq.predict([0, 0, 14, 1])[0] == "vehicle"
    assert seq.predict([1, 0, 0, 0]) == ("unknown", 0.0)        # too short to say
    back = SequenceClassifier.from_dict(seq.to_dict())
    assert back.predict([12, 1, 0, 2]) == seq.predict([12, 1, 0, 2])


def test_chips_file_format(tmp_path):
    p = tmp_path / "chips.npz"
    np.savez(p, chips=np.zeros((3, 20, 20), np.uint8), labels=np.array(["person", "people",
                                                                        REJECT]),
             sequence=np.array([0, 0, 1]))
    chips, labels, seq = load_chips(p)
    assert chips.shape == (3, 20, 20) and list(labels) == ["person", "people", REJECT]
    np.savez(tmp_path / "bad.npz", chips=np.zeros((3, 20, 21)), labels=np.array(["a"] * 3))
    with pytest.raises(ValueError, match="bad.npz"):
        load_chips(tmp_path / "bad.npz")


def test_shipped_model_loads_with_validation_figures():
    from perception.pipeline import load_default_models

    clf, seq = load_default_models()
    assert clf.classes == CLASSES and clf.size == 20
    figs = clf.info["figures"]["image_validation"]
    assert set(figs) >= {"person", "people", "vehicle", REJECT}
    assert seq is not None and "unknown" in seq.outcomes


def test_train_models_from_a_chips_file(tmp_path):
    from perception.classifier import save_chips, train_models

    rng = np.random.default_rng(2)
    kinds = list(CLASSES) + [REJECT]
    chips = np.concatenate([synth(rng, k, 50) for k in kinds])
    labels = np.repeat(kinds, 50)
    seq = np.arange(len(labels)) // 5                 # sequences of five chips
    split = (seq % 5 == 4).astype(np.int8)
    save_chips(tmp_path / "c.npz", chips, labels, seq, split)
    c, lab, s, sp = load_chips(tmp_path / "c.npz", with_split=True)
    assert np.array_equal(sp, split)
    clf, seq_clf, figs = train_models(c, lab, s, sp)
    assert figs["image_validation"]["person"]["error_rate"] < 0.2
    assert figs["sequence_validation"]["person"]["accuracy"] >= 0.5
    assert set(seq_clf.outcomes) == {"person", "people", "vehicle", "unknown"}
    with pytest.raises(ValueError, match="validation"):
        train_models(c, lab, s, np.zeros(len(lab)))
