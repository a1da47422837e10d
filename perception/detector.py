"""Multimodal grayscale background subtraction with classifier feedback (CyberScout §IV-A).

Each pixel keeps at most ``K = 3`` intensity modes, each a centre ``mu``, a half-width
``width`` and a probability ``rho``. A pixel value inside ``[mu - width, mu + width]`` of a mode
whose ``rho`` exceeds ``background_threshold`` is background; a value no mode explains replaces
the least probable mode with a new one (centre = value, default width, low probability).
Every parameter adapts as ``theta <- theta + lam * (v - theta)`` with a per-pixel learning rate
``lam`` that the classifier steers: ``lam_confident << lam_default`` inside confidently classified
objects (they stay foreground), ``lam_rejected >> lam_default`` inside rejected detections (foliage,
jitter: absorbed at once).

Everything is vectorised over the image (numpy, plus OpenCV for morphology and connected
components); there is no Python loop over pixels.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from cpad._deps import require

__all__ = ["DetectorParams", "MultimodalBackground", "Blob", "find_blobs", "BlobParams",
           "Verdict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """Knobs of :class:`MultimodalBackground` (intensities in grey levels 0..255)."""

    modes: int = 3                      # at most this many modes per pixel (1..3)
    background_threshold: float = 0.35  # a matched mode is background when rho > this
    initial_width: float = 25.0         # half-width of a new mode [grey levels]
    min_width: float = 20.0
    max_width: float = 50.0
    width_gain: float = 3.0             # target half-width = width_gain * |v - mu| (mean abs dev)
    initial_probability: float = 0.05   # rho of a new mode
    lam_default: float = 0.01           # learning rate where no detection is (per frame)
    lam_confident: float = 0.002        # inside confidently classified objects (<< default)
    lam_rejected: float = 0.1           # inside rejected detections (>> default)
    bootstrap_frames: int = 100         # frames of frequency-count start-up (see adapt)

    def __post_init__(self) -> None:
        if not 1 <= int(self.modes) <= 3:
            raise ValueError(f"DetectorParams.modes must be 1, 2 or 3, got {self.modes!r}")
        for name in ("lam_default", "lam_confident", "lam_rejected", "background_threshold",
                     "initial_probability"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"DetectorParams.{name} must lie in [0, 1], got {v!r}")
        if not 0 < self.min_width <= self.initial_width <= self.max_width:
            raise ValueError("DetectorParams widths must satisfy 0 < min_width <= initial_width "
                             f"<= max_width, got {self.min_width}, {self.initial_width}, "
                             f"{self.max_width}")


class Verdict:
    """What the classifier said about a detection, for the detector's learning rate."""

    DEFAULT = 0     # not classified (or unsure): default rate
    CONFIDENT = 1   # confidently classified as a known class: low rate
    REJECTED = 2    # rejected as spurious: high rate


class MultimodalBackground:
    """Per-pixel multimodal background model of a grayscale camera at a fixed pan/tilt.

    Parameters
    ----------
    shape
        ``(height, width)`` of the frames [px].
    params
        :class:`DetectorParams`.

    Notes
    -----
    A frame is processed in two steps so that the classifier can speak in between:
    :meth:`segment` gives the foreground mask (the model is unchanged), then :meth:`adapt`
    updates the model with a per-pixel learning-rate map (see :meth:`learning_rates`).
    :meth:`apply` does both with the default rate.

    >>> import numpy as np
    >>> bg = MultimodalBackground((4, 4))
    >>> _ = [bg.apply(np.full((4, 4), 100, np.uint8)) for _ in range(60)]
    >>> bool(bg.apply(np.full((4, 4), 100, np.uint8)).any())
    False
    """

    def __init__(self, shape: tuple[int, int], params: DetectorParams | None = None) -> None:
        if len(shape) != 2 or min(shape) <= 0:
            raise ValueError(f"background shape must be (height, width) > 0, got {shape!r}")
        self.params = params or DetectorParams()
        self.shape = (int(shape[0]), int(shape[1]))
        k = self.params.modes
        self.mu = np.zeros((k, *self.shape), np.float32)
        self.width = np.full((k, *self.shape), self.params.initial_width, np.float32)
        self.rho = np.zeros((k, *self.shape), np.float32)
        self.frames = 0
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # -- detection -----------------------------------------------------------------------
    def _check(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.shape != self.shape:
            raise ValueError(f"frame shape {frame.shape} does not match the background model "
                             f"{self.shape} (give grayscale (height, width) frames)")
        return frame.astype(np.float32, copy=False)

    def segment(self, frame: np.ndarray) -> np.ndarray:
        """Foreground mask (bool, ``shape``) of a grayscale ``frame``; the model is not changed.

        The first frame initialises the model (one mode per pixel at its value, probability 1)
        and is all background.
        """
        v = self._check(frame)
        if self.frames == 0:
            self.mu[0] = v
            self.rho[0] = 1.0
            self.rho[1:] = 0.0
        # a loop over the (at most three) modes, each step vectorised over the image
        best = np.zeros(self.shape, np.int8)
        best_d = np.full(self.shape, np.inf, np.float32)
        best_rho = np.zeros(self.shape, np.float32)
        diffs = []
        for k in range(self.params.modes):
            d = v - self.mu[k]
            diffs.append(d)
            ad = np.abs(d)
            # among the modes that explain the value, the nearest one claims it
            better = (ad <= self.width[k]) & (self.rho[k] > 0) & (ad < best_d)
            np.copyto(best_d, ad, where=better)
            np.copyto(best_rho, self.rho[k], where=better)
            best[better] = k
        matched = np.isfinite(best_d)
        fg = ~(matched & (best_rho > self.params.background_threshold))
        self._pending = (v, best, matched, diffs)
        return fg

    def learning_rates(self, blobs: Iterable["Blob"], verdicts: Sequence[int]) -> np.ndarray:
        """Per-pixel learning-rate map from the classifier's verdicts on this frame's blobs.

        Pixels of a blob with :attr:`Verdict.CONFIDENT` get ``lam_confident``, of one with
        :attr:`Verdict.REJECTED` ``lam_rejected``; everything else ``lam_default``.
        """
        p = self.params
        lam = np.full(self.shape, p.lam_default, np.float32)
        for blob, verdict in zip(blobs, verdicts, strict=True):
            if verdict == Verdict.DEFAULT:
                continue
            rate = p.lam_confident if verdict == Verdict.CONFIDENT else p.lam_rejected
            x, y, w, h = blob.bbox
            sub = lam[y:y + h, x:x + w]
            sub[blob.mask] = rate
        return lam

    def adapt(self, rates: np.ndarray | float | None = None) -> None:
        """Update the model with the frame last given to :meth:`segment`.

        ``rates`` is a per-pixel learning-rate map (``shape``), a scalar, or ``None`` for
        ``lam_default`` everywhere.
        """
        if self._pending is None:
            raise RuntimeError("adapt() needs a frame: call segment(frame) first")
        v, best, matched, diffs = self._pending
        self._pending = None
        p = self.params
        if rates is None:
            lam = np.float32(p.lam_default)
        else:
            lam = np.asarray(rates, np.float32)
            if lam.ndim and lam.shape != self.shape:
                raise ValueError(f"learning-rate map shape {lam.shape} != {self.shape}")
            if lam.size and (lam.min() < 0 or lam.max() > 1):
                raise ValueError("learning rates must lie in [0, 1]")
        if self.frames < p.bootstrap_frames:
            # bootstrap: while the model is young every rate is at least 1/(n+1), so rho
            # tracks each mode's frequency so far and objects present in the first frame
            # do not linger as ghosts
            lam = np.maximum(lam, np.float32(1.0 / (self.frames + 1)))
        lam = np.broadcast_to(lam, self.shape)
        weakest = np.zeros(self.shape, np.int8)
        weakest_rho = np.full(self.shape, np.inf, np.float32)
        for k in range(p.modes):
            owner = matched & (best == k)
            # probabilities: the mode that explained v rises, the others decay (same rule)
            self.rho[k] += lam * (owner - self.rho[k])
            # centre and width of the owning mode follow the value
            d = diffs[k]
            np.add(self.mu[k], lam * d, out=self.mu[k], where=owner)
            target_w = np.clip(p.width_gain * np.abs(d), p.min_width, p.max_width)
            np.add(self.width[k], lam * (target_w - self.width[k]), out=self.width[k],
                   where=owner)
            lower = self.rho[k] < weakest_rho
            weakest[lower] = k
            np.copyto(weakest_rho, self.rho[k], where=lower)
        # a value that no mode explains replaces the least probable mode
        new = ~matched
        if new.any():
            fresh = np.zeros_like(self.rho, dtype=bool)
            for k in range(p.modes):
                repl = new & (weakest == k)
                fresh[k] = repl
                np.copyto(self.mu[k], v, where=repl)
                self.width[k][repl] = p.initial_width
                self.rho[k][repl] = p.initial_probability
            # the newcomer's probability comes out of the others' share: keep the sum <= 1
            others = np.where(fresh, 0.0, self.rho).sum(axis=0)
            over = new & (others + p.initial_probability > 1.0)
            if over.any():
                scale = np.where(over, (1.0 - p.initial_probability) / np.maximum(others, 1e-12),
                                 1.0).astype(np.float32)
                self.rho = np.where(fresh, self.rho, self.rho * scale)
        self.frames += 1

    def apply(self, frame: np.ndarray, rates: np.ndarray | float | None = None) -> np.ndarray:
        """:meth:`segment` then :meth:`adapt`; returns the foreground mask."""
        fg = self.segment(frame)
        self.adapt(rates)
        return fg

    def background_image(self) -> np.ndarray:
        """The most probable mode's centre per pixel (uint8 image)."""
        top = np.argmax(self.rho, axis=0)
        return np.clip(np.take_along_axis(self.mu, top[None], 0)[0], 0, 255).astype(np.uint8)


# -- blobs ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, eq=False)
class Blob:
    """A connected foreground region: ``bbox = (x, y, w, h)`` [px], ``mask`` (h, w) bool."""

    bbox: tuple[int, int, int, int]
    area: int                      # [px]
    mask: np.ndarray = field(repr=False)

    @property
    def centroid(self) -> tuple[float, float]:
        ys, xs = np.nonzero(self.mask)
        return float(xs.mean() + self.bbox[0]), float(ys.mean() + self.bbox[1])

    @property
    def foot(self) -> tuple[float, float]:
        """Bottom-centre of the box [px]: where the object touches the ground."""
        x, y, w, h = self.bbox
        return x + w / 2.0, float(y + h)


@dataclass(frozen=True, slots=True)
class BlobParams:
    """How foreground pixels become blobs."""

    open_size: int = 3        # opening kernel (removes speckle) [px]; 0 disables
    close_size: tuple[int, int] = (5, 11)   # closing kernel (w, h) joins a body's pieces [px]
    min_area: int = 120       # drop components smaller than this [px]
    merge_gap: int = 4        # [px] merge boxes overlapping horizontally with a vertical gap <= this


def find_blobs(fg: np.ndarray, params: BlobParams | None = None) -> list[Blob]:
    """Group a foreground mask into blobs (morphology, then 8-connected components).

    Components whose boxes overlap horizontally by most of the narrower width and lie within
    ``merge_gap`` px vertically are merged (a head split from a body by a dark belt).
    """
    cv2 = require("cv2", "vision")
    p = params or BlobParams()
    m = np.ascontiguousarray(fg, dtype=np.uint8)
    if p.open_size > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((p.open_size, p.open_size), np.uint8))
    if p.close_size[0] > 0 and p.close_size[1] > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, tuple(p.close_size)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    comps = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= max(1, p.min_area // 4)]
    boxes = {i: [int(v) for v in stats[i, :4]] for i in comps}
    groups = {i: [i] for i in comps}
    changed = True
    while changed:  # few components per frame: pairwise merging is cheap
        changed = False
        keys = sorted(boxes)
        for a_i, a in enumerate(keys):
            for b in keys[a_i + 1:]:
                xa, ya, wa, ha = boxes[a]
                xb, yb, wb, hb = boxes[b]
                ox = min(xa + wa, xb + wb) - max(xa, xb)
                gap = max(ya, yb) - min(ya + ha, yb + hb)
                if ox >= 0.6 * min(wa, wb) and gap <= p.merge_gap:
                    x0, y0 = min(xa, xb), min(ya, yb)
                    boxes[a] = [x0, y0, max(xa + wa, xb + wb) - x0, max(ya + ha, yb + hb) - y0]
                    groups[a] += groups.pop(b)
                    del boxes[b]
                    changed = True
                    break
            if changed:
                break
    blobs = []
    for i, (x, y, w, h) in sorted(boxes.items()):
        sub = labels[y:y + h, x:x + w]
        mask = np.isin(sub, groups[i])
        area = int(mask.sum())
        if area >= p.min_area:
            blobs.append(Blob((x, y, w, h), area, mask))
    return blobs


def split_group(blob: Blob, *, valley: float = 0.45, min_width: float = 0.2,
                max_parts: int = 4) -> list[Blob]:
    """Split a blob of people walking side by side at the valleys of its column profile.

    The silhouette's per-column pixel count is smoothed; the deepest column whose count is at
    most ``valley`` times the smaller of the two peaks either side splits the blob, when both
    parts are at least ``min_width`` times the blob's height wide; parts are split again (at
    most ``max_parts`` in all) and each is cropped to its own pixels. A blob with no such
    valley comes back unchanged, as ``[blob]``.
    """
    x, y, w, h = blob.bbox
    cols = np.convolve(blob.mask.sum(axis=0).astype(float), np.ones(3) / 3.0, mode="same")
    mw = max(2, int(round(min_width * h)))
    best, best_depth = None, 1.0
    for c in range(mw, w - mw):
        left, right = cols[:c].max(), cols[c:].max()
        depth = cols[c] / max(min(left, right), 1e-9)
        if depth <= valley and depth < best_depth:
            best, best_depth = c, depth
    if best is None or max_parts < 2:
        return [blob]
    parts = []
    for a, b in ((0, best), (best, w)):
        sub = blob.mask[:, a:b]
        rows = np.nonzero(sub.any(axis=1))[0]
        cs = np.nonzero(sub.any(axis=0))[0]
        if len(rows) == 0:
            continue
        m = sub[rows[0]:rows[-1] + 1, cs[0]:cs[-1] + 1]
        part = Blob((x + a + int(cs[0]), y + int(rows[0]), m.shape[1], m.shape[0]),
                    int(m.sum()), m)
        parts.extend(split_group(part, valley=valley, min_width=min_width,
                                 max_parts=max_parts - 1))
    return parts[:max_parts] if parts else [blob]
