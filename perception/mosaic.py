"""Background mosaics for a panning / tilting camera (CyberScout §IV-B).

Consecutive frames are registered by tracking corner features (minimum-eigenvalue corners,
pyramidal Lucas–Kanade, forward–backward checked) and fitting an affine transform robustly;
every frame is warped into the first frame's coordinates and blended into the mosaic with a
triangular weight (1 at the image centre, 0 at the edges). Each frame's pan/tilt is stored with
its warp. To detect motion at a given pan/tilt the mosaic is *indexed*: the stored warps give
the view coarsely, then a translation search between the indexed view and the live frame —
masking moving objects and ignoring pixels with large errors — corrects the pan-tilt unit's
few-pixel hysteresis, and the corrected view is the background to subtract.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cpad._deps import require

__all__ = ["AffineFit", "estimate_affine", "triangular_weight", "MosaicEntry", "IndexedView",
           "Mosaic"]

log = logging.getLogger(__name__)


def _h(A: np.ndarray) -> np.ndarray:
    return np.vstack([A, [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True, eq=False)
class AffineFit:
    """``A`` (2x3) maps pixel coordinates of the first image to the second; ``inliers`` of
    ``tracked`` feature tracks agree with it; ``rms`` their residual [px]."""

    A: np.ndarray
    inliers: int
    tracked: int
    rms: float


def estimate_affine(src: np.ndarray, dst: np.ndarray, *, max_features: int = 100,
                    window: int = 15, quality: float = 0.01, mask: np.ndarray | None = None,
                    min_inliers: int = 6) -> AffineFit:
    """Affine motion from grayscale ``src`` to ``dst`` by KLT feature tracking.

    Features are chosen where the smaller eigenvalue of the gradient matrix is large
    (``goodFeaturesToTrack`` without Harris), ``mask`` (nonzero = usable) keeps them off moving
    objects. Tracks that do not come back within 0.5 px when tracked from ``dst`` to ``src`` are
    dropped; the affine is fitted with RANSAC (1 px) and refined on its inliers.

    Raises
    ------
    ValueError
        Images differ in shape or are not 2-D, or too few features could be tracked (a
        textureless view, or the images do not overlap).
    """
    cv2 = require("cv2", "vision")
    src = np.ascontiguousarray(src, np.uint8)
    dst = np.ascontiguousarray(dst, np.uint8)
    if src.ndim != 2 or src.shape != dst.shape:
        raise ValueError(f"estimate_affine needs two grayscale images of one shape, got "
                         f"{src.shape} and {dst.shape}")
    m = None if mask is None else np.ascontiguousarray(mask, np.uint8)
    p0 = cv2.goodFeaturesToTrack(src, maxCorners=max_features, qualityLevel=quality,
                                 minDistance=7, mask=m, useHarrisDetector=False)
    if p0 is None or len(p0) < min_inliers:
        raise ValueError(f"too few trackable features ({0 if p0 is None else len(p0)}): "
                         "textureless image?")
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    lk = dict(winSize=(window, window), maxLevel=3, criteria=crit)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0, None, **lk)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(dst, src, p1, None, **lk)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & \
        (np.linalg.norm((pb - p0).reshape(-1, 2), axis=1) < 0.5)
    a, b = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
    if len(a) < min_inliers:
        raise ValueError(f"only {len(a)} features tracked between the images (need "
                         f"{min_inliers}): too little overlap or texture")
    A, inl = cv2.estimateAffine2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=1.0,
                                  maxIters=2000, confidence=0.999, refineIters=20)
    if A is None:
        raise ValueError("affine fit failed: the tracked features do not agree on one motion")
    inl = inl.ravel().astype(bool)
    res = (a[inl] @ A[:, :2].T + A[:, 2]) - b[inl]
    return AffineFit(A.astype(float), int(inl.sum()), int(len(a)),
                     float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) if inl.any() else np.inf)


def triangular_weight(shape: tuple[int, int]) -> np.ndarray:
    """Blending weight (float32, ``shape``): 1 at the centre falling linearly to 0 at the edges
    (product of a horizontal and a vertical tent)."""
    h, w = shape
    ty = 1.0 - np.abs(np.linspace(-1.0, 1.0, h, dtype=np.float32))
    tx = 1.0 - np.abs(np.linspace(-1.0, 1.0, w, dtype=np.float32))
    return np.outer(ty, tx) + 1e-6


@dataclass(frozen=True, slots=True, eq=False)
class MosaicEntry:
    """A frame added to the mosaic: its pan, tilt [rad] and the affine (2x3) that maps its
    pixels into the reference (first) frame."""

    pan: float
    tilt: float
    A: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class IndexedView:
    """The mosaic seen from one pan/tilt: ``background`` (uint8, frame shape), ``valid`` (the
    mosaic covers the pixel), the warp ``A`` (frame → reference) after correction, and the
    ``correction`` (dx, dy) [px] the registration applied."""

    background: np.ndarray
    valid: np.ndarray
    A: np.ndarray
    correction: tuple[float, float]


class Mosaic:
    """A background mosaic in the first frame's coordinates.

    Parameters
    ----------
    frame_shape
        ``(height, width)`` of the camera frames [px].
    margin
        Room on each side of the reference frame in the canvas ``(mx, my)`` [px].
    """

    def __init__(self, frame_shape: tuple[int, int], margin: tuple[int, int] = (400, 200),
                 **fit_kw) -> None:
        self.frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
        self.margin = (int(margin[0]), int(margin[1]))
        h, w = self.frame_shape
        self.canvas_shape = (h + 2 * self.margin[1], w + 2 * self.margin[0])
        self._acc = np.zeros(self.canvas_shape, np.float64)
        self._wsum = np.zeros(self.canvas_shape, np.float64)
        self._weight = triangular_weight(self.frame_shape)
        self.entries: list[MosaicEntry] = []
        self._prev: np.ndarray | None = None
        self._fit_kw = fit_kw
        # canvas <- reference: a shift by the margin
        self._T = np.array([[1.0, 0, self.margin[0]], [0, 1.0, self.margin[1]], [0, 0, 1.0]])

    def _check(self, frame: np.ndarray) -> np.ndarray:
        f = np.asarray(frame)
        if f.shape != self.frame_shape:
            raise ValueError(f"frame shape {f.shape} != mosaic frame shape {self.frame_shape}")
        return f

    def add(self, frame: np.ndarray, pan: float, tilt: float,
            moving: np.ndarray | None = None) -> MosaicEntry:
        """Register ``frame`` (grayscale) to the previous one, blend it in, store its pan/tilt
        [rad] and warp. ``moving`` (bool mask) keeps features off moving objects and keeps
        those pixels out of the blend."""
        cv2 = require("cv2", "vision")
        f = self._check(frame)
        if self._prev is None:
            A = np.eye(3)[:2]
        else:
            keep = None if moving is None else (~np.asarray(moving, bool)).astype(np.uint8)
            fit = estimate_affine(f, self._prev, mask=keep, **self._fit_kw)  # this -> previous
            A = (_h(self.entries[-1].A) @ _h(fit.A))[:2]
        wt = self._weight if moving is None else self._weight * (~np.asarray(moving, bool))
        M = (self._T @ _h(A))[:2]
        size = (self.canvas_shape[1], self.canvas_shape[0])
        self._acc += cv2.warpAffine(f.astype(np.float32) * wt, M, size, flags=cv2.INTER_LINEAR)
        self._wsum += cv2.warpAffine(wt, M, size, flags=cv2.INTER_LINEAR)
        entry = MosaicEntry(float(pan), float(tilt), A)
        self.entries.append(entry)
        self._prev = f
        return entry

    def image(self) -> np.ndarray:
        """The blended mosaic (uint8, ``canvas_shape``); 0 where nothing was seen."""
        with np.errstate(invalid="ignore", divide="ignore"):
            img = np.where(self._wsum > 1e-3, self._acc / np.maximum(self._wsum, 1e-12), 0.0)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def warp_for(self, pan: float, tilt: float) -> np.ndarray:
        """Coarse frame → reference affine for a pan/tilt [rad]: the stored warps of the two
        nearest poses, interpolated linearly by distance (the nearest alone when it is exact)."""
        if not self.entries:
            raise ValueError("the mosaic is empty: add frames first")
        poses = np.array([(e.pan, e.tilt) for e in self.entries])
        d = np.linalg.norm(poses - (pan, tilt), axis=1)
        order = np.argsort(d, kind="stable")
        i = order[0]
        if d[i] < 1e-12 or len(order) == 1:
            return self.entries[i].A.copy()
        j = next((k for k in order[1:] if np.linalg.norm(poses[k] - poses[i]) > 1e-12), None)
        if j is None:
            return self.entries[i].A.copy()
        # project onto the segment between the two poses
        seg = poses[j] - poses[i]
        s = float(np.clip(np.dot(np.array((pan, tilt)) - poses[i], seg) / np.dot(seg, seg),
                          -1.0, 2.0))
        return (1 - s) * self.entries[i].A + s * self.entries[j].A

    def index(self, pan: float, tilt: float, frame: np.ndarray | None = None,
              moving: np.ndarray | None = None, *, search: int = 4,
              error_cap: float = 30.0) -> IndexedView:
        """The background seen at ``pan, tilt`` [rad]; with the live ``frame``, corrected by the
        translation that best registers the two, masking ``moving`` pixels and capping each
        pixel's error at ``error_cap`` grey levels (large errors are moving objects too)."""
        cv2 = require("cv2", "vision")
        A = self.warp_for(pan, tilt)
        view, valid = self._render(cv2, A)
        shift = (0.0, 0.0)
        if frame is not None:
            f = self._check(frame).astype(np.float32)
            use = valid.copy()
            if moving is not None:
                use &= ~cv2.dilate(np.asarray(moving, np.uint8), np.ones((5, 5), np.uint8)
                                   ).astype(bool)
            shift = self._register(f, view.astype(np.float32), use, search, error_cap)
            # the frame pixel x sees the view at x + shift: fold it into the warp
            S = np.array([[1.0, 0, shift[0]], [0, 1.0, shift[1]], [0, 0, 1]])
            A = (_h(A) @ S)[:2]
            view, valid = self._render(cv2, A)
        return IndexedView(view, valid, A, shift)

    def _render(self, cv2, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = (self._T @ _h(A))[:2]
        size = (self.frame_shape[1], self.frame_shape[0])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        acc = cv2.warpAffine(self._acc.astype(np.float32), M, size, flags=flags)
        ws = cv2.warpAffine(self._wsum.astype(np.float32), M, size, flags=flags)
        valid = ws > 1e-3
        view = np.where(valid, acc / np.maximum(ws, 1e-12), 0.0)
        return np.clip(np.rint(view), 0, 255).astype(np.uint8), valid

    @staticmethod
    def _register(f, v, use, search, cap) -> tuple[float, float]:
        """Translation (dx, dy) with f(x) ≈ v(x + d): truncated mean absolute difference over
        usable pixels, integer search then a parabola through the neighbours per axis."""
        h, w = f.shape
        r = search
        costs = np.full((2 * r + 1, 2 * r + 1), np.inf)
        core = (slice(r, h - r), slice(r, w - r))
        fc = f[core]
        for iy, dy in enumerate(range(-r, r + 1)):
            for ix, dx in enumerate(range(-r, r + 1)):
                vs = v[r + dy:h - r + dy, r + dx:w - r + dx]
                u = use[core] & use[r + dy:h - r + dy, r + dx:w - r + dx]
                n = u.sum()
                if n > 100:
                    costs[iy, ix] = np.minimum(np.abs(fc - vs), cap)[u].mean()
        iy, ix = np.unravel_index(np.argmin(costs), costs.shape)

        def vertex(c_m, c_0, c_p):
            den = c_m - 2 * c_0 + c_p
            if not np.all(np.isfinite([c_m, c_0, c_p])) or den <= 1e-12:
                return 0.0
            return float(np.clip(0.5 * (c_m - c_p) / den, -0.5, 0.5))

        sx = vertex(costs[iy, ix - 1], costs[iy, ix], costs[iy, ix + 1]) if 0 < ix < 2 * r else 0.0
        sy = vertex(costs[iy - 1, ix], costs[iy, ix], costs[iy + 1, ix]) if 0 < iy < 2 * r else 0.0
        return float(ix - r + sx), float(iy - r + sy)

    def foreground(self, frame: np.ndarray, pan: float, tilt: float,
                   moving: np.ndarray | None = None, *, threshold: float = 25.0
                   ) -> tuple[np.ndarray, IndexedView]:
        """Moving pixels of ``frame`` at ``pan, tilt``: |frame − indexed background| above
        ``threshold`` grey levels where the mosaic covers the view."""
        view = self.index(pan, tilt, frame, moving)
        diff = np.abs(self._check(frame).astype(np.int16) - view.background.astype(np.int16))
        return (diff > threshold) & view.valid, view
