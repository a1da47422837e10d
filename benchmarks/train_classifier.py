"""Train the shipped silhouette classifier (perception/models/silhouette_v1.npz).

Data (documented in the report and in the model's ``info``):

* Positives "person" and "people" and negatives "reject" come from the detector's own blobs on
  PETS 2009 S2.L1 (../shared/data/video), labelled by the ground-truth boxes: a blob that covers
  exactly one annotated person (IoU >= 0.5) is "person"; one that covers two or more (each at least
  60 % inside) and matches their union box (IoU >= 0.5) is "people"; one that touches no annotated
  box (< 10 % overlap either way) is "reject" (shadows, noise, the chain barrier, parked-car
  reflections); anything in between is left out.
* PETS has no vehicles: "vehicle" chips are synthetic car silhouettes (body, cabin, wheels; side
  and three-quarter views, random proportions, ragged edges), and extra "reject" chips are
  synthetic foliage-like blobs (thresholded smooth noise). Both are seeded.
* Split: video frames < 560 train, frames >= 560 validation (thresholds and the figures below);
  synthetic chips 70 % / 30 % by sequence.

Prints the validation figures as one JSON object on the last line; writes the model.

    /work/venv/bin/python benchmarks/train_classifier.py [--out perception/models/silhouette_v1.npz]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from benchmarks._data import data_dir  # noqa: E402
from perception.classifier import (REJECT, load_chips, normalise_silhouette,  # noqa: E402
                                   save_chips, train_models)
from perception.datasets import load_cvml, read_video  # noqa: E402
from perception.detector import MultimodalBackground, find_blobs  # noqa: E402

SPLIT_FRAME = 560
WINDOW = 15  # frames per training sequence


def _inter(a, b):
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy


def _iou(a, b):
    i = _inter(a, b)
    return i / (a[2] * a[3] + b[2] * b[3] - i)


def label_blob(bbox, gts):
    """(label, key) of a blob against ground-truth boxes, or (None, None) if ambiguous."""
    area = bbox[2] * bbox[3]
    cover = [(g, _inter(bbox, g.box) / (g.box[2] * g.box[3])) for g in gts]
    inside = [g for g, c in cover if c >= 0.6]
    if len(inside) == 1 and _iou(bbox, inside[0].box) >= 0.5:
        return "person", ("p", inside[0].id)
    if len(inside) >= 2:
        x0 = min(g.box[0] for g in inside)
        y0 = min(g.box[1] for g in inside)
        x1 = max(g.box[0] + g.box[2] for g in inside)
        y1 = max(g.box[1] + g.box[3] for g in inside)
        if _iou(bbox, (x0, y0, x1 - x0, y1 - y0)) >= 0.5:
            return "people", ("g", tuple(sorted(g.id for g in inside)))
    if all(c < 0.1 and _inter(bbox, g.box) / area < 0.1 for g, c in cover):
        cx, cy = bbox[0] + bbox[2] / 2, bbox[1] + bbox[3] / 2
        return REJECT, ("r", int(cx // 48), int(cy // 48))
    return None, None


def video_chips(video, gt_file, max_frames=None):
    gt = load_cvml(gt_file, scale=(480 / 768, 360 / 576))
    chips, labels, keys, frames = [], [], [], []
    bg = None
    for i, gray in enumerate(read_video(video, max_frames=max_frames)):
        if bg is None:
            bg = MultimodalBackground(gray.shape)
        fg = bg.apply(gray)
        if i < 20:
            continue
        for b in find_blobs(fg):
            lab, key = label_blob(b.bbox, gt.get(i, []))
            if lab is None:
                continue
            chips.append(normalise_silhouette(b.mask))
            labels.append(lab)
            keys.append((key, i // WINDOW))
            frames.append(i)
    return np.array(chips), np.array(labels), keys, np.array(frames)


def _car(rng, t):
    """A synthetic car silhouette (H, W) bool; ``t`` in [0, 1] animates it a little."""
    cv2 = __import__("cv2")
    W = int(rng.integers(50, 90))
    aspect = rng.uniform(1.6, 3.0)      # three-quarter views are less elongated than side views
    H = int(W / aspect)
    img = np.zeros((H + 12, W + 12), np.uint8)
    body_top = int(H * rng.uniform(0.35, 0.5))
    wheel_r = max(2, int(H * rng.uniform(0.12, 0.18)))
    cv2.rectangle(img, (6, 6 + body_top), (6 + W, 6 + H - wheel_r), 1, -1)
    c0, c1 = rng.uniform(0.15, 0.35), rng.uniform(0.65, 0.9)
    cabin = np.array([[6 + int(W * c0), 6 + body_top], [6 + int(W * (c0 + 0.08)), 6],
                      [6 + int(W * (c1 - 0.08)), 6], [6 + int(W * c1), 6 + body_top]], np.int32)
    cv2.fillPoly(img, [cabin], 1)
    for fx in (0.2, 0.8):
        cv2.circle(img, (6 + int(W * fx), 6 + H - wheel_r), wheel_r, 1, -1)
    noise = rng.random(img.shape) < 0.04 + 0.02 * t
    img = img.astype(bool) ^ (noise & (cv2.dilate(img, np.ones((3, 3))) > 0))
    if rng.random() < 0.5:
        img = img[:, ::-1]
    return img


def _foliage(rng, t):
    cv2 = __import__("cv2")
    h, w = int(rng.integers(15, 60)), int(rng.integers(15, 60))
    n = rng.normal(size=(h, w)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), rng.uniform(1.5, 4.0))
    m = n > np.quantile(n, rng.uniform(0.3, 0.7))
    return m if m.any() else np.ones((h, w), bool)


def synthetic(rng, kind, n_seq, length=WINDOW):
    gen = _car if kind == "vehicle" else _foliage
    chips, labels, seqs = [], [], []
    for s in range(n_seq):
        seed = int(rng.integers(2**31))
        for k in range(length):
            # foliage changes every frame; a car keeps its shape along its sequence
            r = np.random.default_rng(seed if kind == "vehicle" else [seed, k])
            chips.append(normalise_silhouette(gen(r, k / length)))
            labels.append(kind)
            seqs.append(s)
    return np.array(chips), np.array(labels), np.array(seqs)


def build_chips(seed: int = 0, max_frames: int | None = None):
    """The training chips described in the module docstring: chips, labels, sequence, split."""
    d = data_dir() / "video"
    rng = np.random.default_rng(seed)
    chips, labels, keys, frames = video_chips(d / "vtest_pets2009_480x360.mp4",
                                              d / "PETS2009-S2L1_groundtruth_OpenTraj.xml",
                                              max_frames)
    key_ids = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    vseq = np.array([key_ids[k] for k in keys])
    car_c, car_l, car_s = synthetic(rng, "vehicle", 60)
    fol_c, _, fol_s = synthetic(rng, REJECT, 40)
    off = vseq.max() + 1
    syn_s = np.concatenate([car_s + off, fol_s + off + car_s.max() + 1])
    return (np.concatenate([chips, car_c, fol_c]),
            np.concatenate([labels, car_l, [REJECT] * len(fol_c)]),
            np.concatenate([vseq, syn_s]),
            np.concatenate([frames >= SPLIT_FRAME, (syn_s - off) % 10 >= 7]).astype(np.int8))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parents[1]
                                         / "perception" / "models" / "silhouette_v1.npz"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--chips-out", help="also write the chips used (perception chips format)")
    ap.add_argument("--chips-in", help="train from this chips file instead of the video")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.chips_in:
        chips, labels, seq, split = load_chips(args.chips_in, with_split=True)
    else:
        chips, labels, seq, split = build_chips(args.seed, args.max_frames)
    if args.chips_out:
        save_chips(args.chips_out, chips, labels, seq, split)
    clf, seq_clf, figures = train_models(chips, labels, seq, split, detection_rate=0.95,
                                         max_shift=2)
    clf.info = {"format": 1, "trained_by": "benchmarks/train_classifier.py",
                "seed": args.seed, "split_frame": SPLIT_FRAME,
                "data": args.chips_in or (
                    "PETS 2009 S2.L1 detector blobs labelled by ground truth (person, people, "
                    "reject) + synthetic vehicles and foliage"),
                "sequence": seq_clf.to_dict(), "figures": figures}
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    clf.save(out)
    out.with_suffix(".json").write_text(json.dumps(figures, indent=2) + "\n")
    figures["seconds"] = round(time.perf_counter() - t0, 1)
    figures["model"] = str(out)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
