"""Silhouette classifier with rejection, and a sequence classifier (CyberScout §V).

Image classifier
    A detection's binary silhouette is size-normalised to ``N x N`` (N = 20): resized so its
    largest side is N, zero-padded to a square with the object in the centre. One
    logistic-linear discriminant per class (person, people, vehicle) scores it; the chip is
    translated horizontally by up to ``max_shift`` px and the translation that maximises the gap
    between the two largest discriminants is kept. The winning class is *rejected* when its
    discriminant is below that class's threshold, set on validation data so that a chosen
    fraction (default 95 %) of that class's validation chips is accepted.
Sequence classifier
    The image labels along a track form a label distribution (relative frequencies of each class
    and of "rejected"); a logistic-linear (softmax) model over that distribution gives the
    track's class, or ``"unknown"`` when the track is mostly rejections, with a confidence.

Training data ("chips") format
    An ``.npz`` file with ``chips`` (M, N, N) uint8 0/1 silhouettes already normalised by
    :func:`normalise_silhouette`, ``labels`` (M,) str — one of :data:`CLASSES` or ``"reject"``
    (a spurious detection: noise, foliage, shadows), and ``sequence`` (M,) int — chips that
    belong to one object's track share a sequence id (used by the sequence classifier), and
    optionally ``split`` (M,) int — 0 for training, 1 for validation (default: every fifth
    sequence is validation). :func:`save_chips` writes one, :func:`train_models` trains from
    the arrays; ``benchmarks/train_classifier.py`` builds one from video plus ground truth
    (``--chips-out``) or trains from one (``--chips-in``).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass

import numpy as np

from cpad._deps import require
from cpad._files import check_readable

__all__ = ["CLASSES", "REJECT", "normalise_silhouette", "shifted", "ImageLabel",
           "SilhouetteClassifier", "SequenceClassifier", "load_chips", "save_chips",
           "fit_logistic", "train_models"]

log = logging.getLogger(__name__)

CLASSES: tuple[str, ...] = ("person", "people", "vehicle")
REJECT = "reject"


def normalise_silhouette(mask: np.ndarray, size: int = 20) -> np.ndarray:
    """Size-normalise a binary silhouette to ``(size, size)`` uint8 0/1 (largest side = size,
    zero-padded, centred).

    >>> normalise_silhouette(np.ones((40, 10), bool)).sum(axis=0).tolist()[6:13]
    [0, 20, 20, 20, 20, 20, 0]
    """
    cv2 = require("cv2", "vision")
    m = np.asarray(mask)
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"silhouette must be a non-empty 2-D mask, got shape {m.shape}")
    h, w = m.shape
    s = size / max(h, w)
    nh, nw = max(1, round(h * s)), max(1, round(w * s))
    small = cv2.resize(m.astype(np.float32), (nw, nh), interpolation=cv2.INTER_AREA) >= 0.5
    out = np.zeros((size, size), np.uint8)
    y0, x0 = (size - nh) // 2, (size - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = small
    return out


def shifted(chips: np.ndarray, max_shift: int) -> np.ndarray:
    """Horizontal translations of ``chips`` (M, N, N) by -max_shift..max_shift px, zero-filled:
    (M, 2*max_shift + 1, N*N) float32."""
    chips = np.asarray(chips, np.float32)
    m, n, _ = chips.shape
    out = np.zeros((m, 2 * max_shift + 1, n, n), np.float32)
    for i, s in enumerate(range(-max_shift, max_shift + 1)):
        if s >= 0:
            out[:, i, :, s:] = chips[:, :, :n - s]
        else:
            out[:, i, :, :s] = chips[:, :, -s:]
    return out.reshape(m, 2 * max_shift + 1, n * n)


def _best_shift(weights: np.ndarray, bias: np.ndarray, max_shift: int,
                X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """X (M, S, D) -> chosen scores (M, C) and shift index (M,): the shift where the two best
    classes' scores are furthest apart."""
    g = _sigmoid(X @ weights.T + bias)            # (M, S, C)
    top2 = np.sort(g, axis=2)[:, :, -2:]
    gap = top2[:, :, 1] - top2[:, :, 0]
    # ties (e.g. symmetric chips) go to the smallest |shift|: order the search from centre
    order = np.argsort(np.abs(np.arange(X.shape[1]) - max_shift), kind="stable")
    k = order[np.argmax(gap[:, order], axis=1)]
    return g[np.arange(len(g)), k], k


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def fit_logistic(X: np.ndarray, y: np.ndarray, *, l2: float = 1e-3,
                 sample_weight: np.ndarray | None = None, maxiter: int = 300
                 ) -> tuple[np.ndarray, float]:
    """Binary logistic regression (L2-regularised, L-BFGS): weights (D,) and bias."""
    from scipy.optimize import minimize

    X = np.asarray(X, np.float64)
    y = np.asarray(y, np.float64)
    sw = np.ones(len(y)) if sample_weight is None else np.asarray(sample_weight, float)
    sw = sw / sw.sum()

    def f(theta):
        w, b = theta[:-1], theta[-1]
        z = X @ w + b
        # log(1 + e^z) - y z, computed stably
        loss = np.sum(sw * (np.logaddexp(0.0, z) - y * z)) + 0.5 * l2 * w @ w
        g = sw * (_sigmoid(z) - y)
        return loss, np.r_[X.T @ g + l2 * w, g.sum()]

    res = minimize(f, np.zeros(X.shape[1] + 1), jac=True, method="L-BFGS-B",
                   options={"maxiter": maxiter})
    return res.x[:-1], float(res.x[-1])


@dataclass(frozen=True, slots=True)
class ImageLabel:
    """One chip's verdict: ``label`` (a class, or ``None`` when rejected), the discriminant
    ``scores`` (one per class, in [0, 1]), ``gap`` between the top two, the chosen ``shift``."""

    label: str | None
    best: str
    scores: tuple[float, ...]
    gap: float
    shift: int

    @property
    def rejected(self) -> bool:
        return self.label is None


class SilhouetteClassifier:
    """Logistic-linear discriminants over 20x20 silhouettes, translation-normalised, with
    per-class rejection thresholds. See the module docstring."""

    def __init__(self, weights: np.ndarray, bias: np.ndarray, thresholds: np.ndarray, *,
                 size: int = 20, max_shift: int = 3, classes: tuple[str, ...] = CLASSES,
                 info: dict | None = None) -> None:
        self.weights = np.asarray(weights, np.float32)
        self.bias = np.asarray(bias, np.float32)
        self.thresholds = np.asarray(thresholds, np.float32)
        self.size, self.max_shift, self.classes = int(size), int(max_shift), tuple(classes)
        c = len(self.classes)
        if self.weights.shape != (c, self.size * self.size) or self.bias.shape != (c,) \
                or self.thresholds.shape != (c,):
            raise ValueError(f"classifier arrays do not fit {c} classes of {self.size}x{self.size} "
                             f"chips: weights {self.weights.shape}, bias {self.bias.shape}, "
                             f"thresholds {self.thresholds.shape}")
        self.info = dict(info or {})

    # -- scoring -------------------------------------------------------------------------
    def score_chips(self, chips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Discriminants (M, C) at the chosen shift, and the shift [px] (M,) of normalised chips."""
        chips = np.asarray(chips)
        if chips.ndim != 3 or chips.shape[1:] != (self.size, self.size):
            raise ValueError(f"chips must be (M, {self.size}, {self.size}), got {chips.shape}")
        g, k = _best_shift(self.weights, self.bias, self.max_shift,
                           shifted(chips, self.max_shift))
        return g, k - self.max_shift

    def predict_chips(self, chips: np.ndarray) -> np.ndarray:
        """Class index per chip, or -1 when rejected."""
        g, _ = self.score_chips(chips)
        best = np.argmax(g, axis=1)
        ok = g[np.arange(len(g)), best] >= self.thresholds[best]
        return np.where(ok, best, -1)

    def classify(self, mask: np.ndarray) -> ImageLabel:
        """Classify one blob's binary silhouette (any size)."""
        chip = normalise_silhouette(mask, self.size)[None]
        g, shift = self.score_chips(chip)
        g = g[0]
        best = int(np.argmax(g))
        srt = np.sort(g)
        accepted = g[best] >= self.thresholds[best]
        return ImageLabel(self.classes[best] if accepted else None, self.classes[best],
                          tuple(float(v) for v in g), float(srt[-1] - srt[-2]), int(shift[0]))

    # -- training ------------------------------------------------------------------------
    @classmethod
    def fit(cls, chips: np.ndarray, labels: np.ndarray, val_chips: np.ndarray,
            val_labels: np.ndarray, *, detection_rate: float = 0.95, max_shift: int = 3,
            rounds: int = 3, l2: float = 1e-3, classes: tuple[str, ...] = CLASSES
            ) -> "SilhouetteClassifier":
        """Train one-vs-rest discriminants, alternating with re-choosing each training chip's
        translation (the shift that maximises its top-two gap), then set each class's threshold
        so that ``detection_rate`` of its validation chips is accepted.

        ``labels`` hold class names or ``"reject"``; reject chips are negatives for every class.
        A class without training chips raises ``ValueError``.
        """
        chips = np.asarray(chips)
        labels = np.asarray(labels).astype(str)
        n = chips.shape[1]
        for c in classes:
            if not np.any(labels == c):
                raise ValueError(f"no training chips of class {c!r}")
        bad = set(labels) - set(classes) - {REJECT}
        if bad:
            raise ValueError(f"unknown chip labels {sorted(bad)}; expected {classes} or {REJECT!r}")
        Xs = shifted(chips, max_shift)                              # (M, S, D)
        k = np.full(len(chips), max_shift)                          # start centred
        W = np.zeros((len(classes), n * n))
        b = np.zeros(len(classes))
        # balance classes: each label gets the same total weight
        counts = {u: np.sum(labels == u) for u in set(labels)}
        sw = np.array([1.0 / counts[u] for u in labels])
        for r in range(rounds):
            X = Xs[np.arange(len(Xs)), k]
            for ci, c in enumerate(classes):
                W[ci], b[ci] = fit_logistic(X, labels == c, l2=l2, sample_weight=sw)
            _, k_new = _best_shift(W, b, max_shift, Xs)
            moved = int(np.sum(k_new != k))
            log.info("round %d: %d chips changed translation", r, moved)
            k = k_new
            if moved == 0:
                break
        model = cls(W, b, np.zeros(len(classes)), size=n, max_shift=max_shift, classes=classes)
        g, _ = model.score_chips(val_chips)
        vl = np.asarray(val_labels).astype(str)
        th = np.zeros(len(classes))
        for ci, c in enumerate(classes):
            sel = (vl == c) & (np.argmax(g, axis=1) == ci)
            if np.any(vl == c) and np.any(sel):
                # a quantile over all of the class's validation chips (misclassified ones count
                # as lost detections already)
                frac = min(1.0, (1.0 - detection_rate) * np.sum(vl == c) / np.sum(sel))
                th[ci] = float(np.quantile(g[sel, ci], min(frac, 1.0)))
            else:
                th[ci] = 0.5
                log.warning("no validation chips of class %r: threshold left at 0.5", c)
        model.thresholds = th.astype(np.float32)
        return model

    def evaluate(self, chips: np.ndarray, labels: np.ndarray) -> dict:
        """Per-class error rate (wrong class or rejected) and the rejection rate of reject chips."""
        labels = np.asarray(labels).astype(str)
        pred = self.predict_chips(chips)
        out: dict = {}
        for ci, c in enumerate(self.classes):
            sel = labels == c
            if sel.any():
                out[c] = {"n": int(sel.sum()), "error_rate": float(np.mean(pred[sel] != ci)),
                          "rejected": float(np.mean(pred[sel] == -1))}
        sel = labels == REJECT
        if sel.any():
            out[REJECT] = {"n": int(sel.sum()), "rejection_rate": float(np.mean(pred[sel] == -1))}
        return out

    # -- persistence ---------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        np.savez_compressed(path, weights=self.weights, bias=self.bias,
                            thresholds=self.thresholds, size=self.size, max_shift=self.max_shift,
                            classes=np.array(self.classes), info=json.dumps(self.info))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SilhouetteClassifier":
        p = os.fspath(path)
        try:
            check_readable(p, "classifier file", error=ValueError)
            z = np.load(p, allow_pickle=False)
            return cls(z["weights"], z["bias"], z["thresholds"], size=int(z["size"]),
                       max_shift=int(z["max_shift"]),
                       classes=tuple(str(c) for c in z["classes"]),
                       info=json.loads(str(z["info"])) if "info" in z else None)
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"cannot load silhouette classifier from {p}: {e}") from e


class SequenceClassifier:
    """Softmax-linear model over a track's label distribution (classes + reject) → one of the
    classes or ``"unknown"``.

    ``predict(counts)`` returns ``(label, confidence)``; ``confidence`` is the winning
    probability, and sequences shorter than ``min_length`` are ``("unknown", 0.0)``.
    """

    def __init__(self, weights: np.ndarray, bias: np.ndarray, outcomes: tuple[str, ...],
                 *, min_length: int = 3) -> None:
        self.weights = np.asarray(weights, float)   # (O, C+1)
        self.bias = np.asarray(bias, float)         # (O,)
        self.outcomes = tuple(outcomes)
        self.min_length = int(min_length)

    @staticmethod
    def distribution(counts: np.ndarray) -> np.ndarray:
        c = np.asarray(counts, float)
        s = c.sum(axis=-1, keepdims=True)
        return np.divide(c, s, out=np.zeros_like(c), where=s > 0)

    def probabilities(self, counts: np.ndarray) -> np.ndarray:
        z = self.distribution(counts) @ self.weights.T + self.bias
        z -= z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def predict(self, counts: np.ndarray) -> tuple[str, float]:
        counts = np.asarray(counts, float)
        if counts.sum() < self.min_length:
            return "unknown", 0.0
        p = self.probabilities(counts)
        i = int(np.argmax(p))
        return self.outcomes[i], float(p[i])

    @classmethod
    def fit(cls, counts: np.ndarray, outcomes: np.ndarray, *, l2: float = 1e-3,
            steps: int = 2000, lr: float = 2.0) -> "SequenceClassifier":
        """Fit on label-count rows (K, C+1) with outcomes (K,) in classes + ``"unknown"``
        (full-batch gradient descent on the softmax cross-entropy; deterministic)."""
        X = cls.distribution(np.asarray(counts, float))
        y = np.asarray(outcomes).astype(str)
        names = tuple(sorted(set(y), key=lambda s: (s == "unknown", s)))
        Y = (y[:, None] == np.array(names)[None]).astype(float)
        W = np.zeros((len(names), X.shape[1]))
        b = np.zeros(len(names))
        wts = 1.0 / Y.sum(axis=0)[np.argmax(Y, axis=1)]
        wts /= wts.sum()
        for _ in range(steps):
            z = X @ W.T + b
            z -= z.max(axis=1, keepdims=True)
            P = np.exp(z)
            P /= P.sum(axis=1, keepdims=True)
            G = (P - Y) * wts[:, None]
            W -= lr * (G.T @ X + l2 * W)
            b -= lr * G.sum(axis=0)
        return cls(W, b, names)

    def to_dict(self) -> dict:
        return {"weights": self.weights.tolist(), "bias": self.bias.tolist(),
                "outcomes": list(self.outcomes), "min_length": self.min_length}

    @classmethod
    def from_dict(cls, d: dict) -> "SequenceClassifier":
        return cls(np.array(d["weights"]), np.array(d["bias"]), tuple(d["outcomes"]),
                   min_length=int(d.get("min_length", 3)))


def save_chips(path: str | os.PathLike, chips: np.ndarray, labels, sequence,
               split=None) -> None:
    """Write a chips file (see the module docstring)."""
    chips = np.asarray(chips, np.uint8)
    labels = np.asarray(labels).astype(str)
    sequence = np.asarray(sequence, int)
    if chips.ndim != 3 or not (len(chips) == len(labels) == len(sequence)):
        raise ValueError(f"chips (M, N, N), labels (M,) and sequence (M,) must agree: got "
                         f"{chips.shape}, {labels.shape}, {sequence.shape}")
    extra = {} if split is None else {"split": np.asarray(split, np.int8)}
    np.savez_compressed(path, chips=chips, labels=labels, sequence=sequence, **extra)


def load_chips(path: str | os.PathLike, *, with_split: bool = False):
    """Read a chips file (see the module docstring): ``chips, labels, sequence`` (and
    ``split``, when ``with_split``; every fifth sequence is validation if the file has none)."""
    p = os.fspath(path)
    try:
        check_readable(p, "chips file", error=ValueError)
        z = np.load(p, allow_pickle=False)
        chips, labels = z["chips"], z["labels"].astype(str)
        seq = z["sequence"] if "sequence" in z else np.arange(len(labels))
        split = z["split"] if "split" in z else None
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"cannot read chips file {p}: {e}") from e
    if chips.ndim != 3 or chips.shape[1] != chips.shape[2] or len(chips) != len(labels) \
            or len(seq) != len(labels):
        raise ValueError(f"{p}: chips must be (M, N, N) with M labels and sequence ids, got "
                         f"{chips.shape}, {labels.shape} and {np.shape(seq)}")
    seq = np.asarray(seq, int)
    if not with_split:
        return chips.astype(np.uint8), labels, seq
    if split is None:
        split = (np.unique(seq, return_inverse=True)[1] % 5 == 4).astype(np.int8)
    return chips.astype(np.uint8), labels, seq, np.asarray(split, np.int8)


def train_models(chips: np.ndarray, labels, sequence, split, *, detection_rate: float = 0.95,
                 max_shift: int = 2, l2: float = 1e-3, min_sequence: int = 3
                 ) -> tuple[SilhouetteClassifier, SequenceClassifier, dict]:
    """Train the image classifier (thresholds on the validation part) and the sequence
    classifier (on the label distributions the image classifier gives each training sequence);
    returns both and the validation figures. ``split`` is 0 (train) / 1 (validation) per chip.
    Reject sequences train the sequence classifier's ``"unknown"`` outcome.
    """
    chips = np.asarray(chips)
    labels = np.asarray(labels).astype(str)
    sequence = np.asarray(sequence, int)
    va = np.asarray(split).astype(bool)
    if not va.any() or va.all():
        raise ValueError("train_models needs both training (split 0) and validation (split 1) "
                         "chips")
    clf = SilhouetteClassifier.fit(chips[~va], labels[~va], chips[va], labels[va],
                                   detection_rate=detection_rate, max_shift=max_shift, l2=l2)
    n = len(clf.classes)

    def rows(sel):
        pred = clf.predict_chips(chips[sel])
        lab, seq = labels[sel], sequence[sel]
        out_r, out_o = [], []
        for sid in np.unique(seq):
            m = seq == sid
            if m.sum() < min_sequence:
                continue
            out_r.append(np.bincount(np.where(pred[m] < 0, n, pred[m]), minlength=n + 1))
            out_o.append("unknown" if lab[m][0] == REJECT else lab[m][0])
        return np.array(out_r).reshape(-1, n + 1), np.array(out_o)

    rtr, otr = rows(~va)
    rva, ova = rows(va)
    seq_clf = SequenceClassifier.fit(rtr, otr)
    pred = np.array([seq_clf.predict(r)[0] for r in rva])
    figures = {
        "image_validation": clf.evaluate(chips[va], labels[va]),
        "image_train": clf.evaluate(chips[~va], labels[~va]),
        "sequence_validation": {o: {"n": int(np.sum(ova == o)),
                                    "accuracy": float(np.mean(pred[ova == o] == o))}
                                for o in sorted(set(ova))},
        "thresholds": dict(zip(clf.classes, map(float, clf.thresholds))),
        "counts": {"train": {u: int(np.sum(labels[~va] == u)) for u in sorted(set(labels))},
                   "validation": {u: int(np.sum(labels[va] == u)) for u in sorted(set(labels))}},
        "detection_rate": detection_rate,
    }
    return clf, seq_clf, figures
