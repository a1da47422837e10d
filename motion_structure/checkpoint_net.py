"""The linear checkpoint network: does a stretch of a planned path need a checkpoint?

The paper's reading: the network sees the values of the Cauchy mixture sampled along a
stretch of the path and computes a weighted sum of that uncertainty; when the sum exceeds the
network's bias, a checkpoint is placed. Here the sum is passed through a logistic function so
the weights can be trained with the logistic loss from labelled stretches, and the decision
threshold (on the probability) is chosen on validation data only, never on training data.

Features, per stretch: ``samples`` points spaced evenly from its start to its end, and at each
point one value per channel —

- ``"uncertainty"``: :meth:`VirtualPathModel.uncertainty` [1/m^2];
- ``"crossing"``: the mixture weighted by each kernel's speed across the path,
  ``sum_k (w_k / T) p_k(x) |v_k . n(x)|`` [1/(m s)] (its integral along the stretch is the
  expected crossing rate);
- ``"live"`` (beyond the paper, which reads the learned map only): the objects the model saw
  in its last batch (:attr:`VirtualPathModel.last_seen`), each moved on at its velocity for
  ``horizon`` seconds, ``sum_j exp(-dist(x, seg_j)^2 / (2 live_sigma^2))`` with ``seg_j`` the
  segment it sweeps [objects]: who is about to come by, beside where people usually go.

With ``transform="log"`` each value becomes ``log10(floor + value)`` (the mixture spans
orders of magnitude); the features are then standardised with the training set's mean and
spread. :attr:`CheckpointNetwork.weights` and :attr:`CheckpointNetwork.bias` are given back
in the units of the (transformed, unstandardised) features.
"""

from __future__ import annotations

import logging
import math
import pathlib
from typing import Any, Sequence

import numpy as np

from ._geometry import segment_sq_distances
from ._io import read_json, write_json

__all__ = ["CheckpointNetwork", "stretch_samples", "crossing_labels", "roc_auc", "live_values",
           "crossing_probability"]

log = logging.getLogger(__name__)

FORMAT = "cpad.motion_structure.checkpoint_network/1"
CHANNELS = ("uncertainty", "crossing", "live")
MAP_CHANNELS = ("uncertainty", "crossing")


def live_values(points: Any, positions: Any, velocities: Any, horizon: float,
                sigma: float) -> np.ndarray:
    """The ``"live"`` channel at each point, (N,) [objects]: objects at ``positions`` (J, 2)
    [m] moving at ``velocities`` (J, 2) [m/s] sweep ``p -> p + v * horizon``; each adds a
    Gaussian of its segment's distance to the point, of spread ``sigma`` [m]."""
    x = np.asarray(points, dtype=float).reshape(-1, 2)
    a = np.asarray(positions, dtype=float).reshape(-1, 2)
    d = np.asarray(velocities, dtype=float).reshape(-1, 2) * float(horizon)
    out = np.zeros(len(x))
    if len(a) == 0 or len(x) == 0:
        return out
    rows = max(1, 2_000_000 // len(a))
    for i in range(0, len(x), rows):
        d2 = segment_sq_distances(x[i:i + rows], a, d)
        out[i:i + rows] = np.exp(-0.5 * d2 / sigma ** 2).sum(axis=1)
    return out


def stretch_samples(p0: Any, p1: Any, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample points (M, samples, 2) [m] and unit normals (M, samples, 2) of the straight
    stretches ``p0[i] -> p1[i]``."""
    a, b = np.asarray(p0, dtype=float).reshape(-1, 2), np.asarray(p1, dtype=float).reshape(-1, 2)
    if a.shape != b.shape:
        raise ValueError(f"p0 and p1 differ in shape: {a.shape} vs {b.shape}")
    d = b - a
    L = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / L[:, None]
    u = np.linspace(0.0, 1.0, samples)
    pts = a[:, None, :] + u[None, :, None] * d[:, None, :]
    return pts, np.broadcast_to(n[:, None, :], pts.shape).copy()


def crossing_labels(t0: np.ndarray, t1: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                    p0: np.ndarray, p1: np.ndarray, start: float | np.ndarray,
                    horizon: float) -> np.ndarray:
    """Whether any moving object crosses each stretch ``p0[i] -> p1[i]`` during
    ``[start, start + horizon]`` [s].

    ``(t0, t1, q0, q1)`` are the objects' observed motions, one straight move from ``q0`` at
    ``t0`` to ``q1`` at ``t1`` per row (e.g. :meth:`Trajectories.segments`); a move counts
    when it overlaps the time window and its segment properly intersects the stretch.
    ``start`` may be one time or one per stretch. Returns (M,) bool.
    """
    p0, p1 = np.asarray(p0, float).reshape(-1, 2), np.asarray(p1, float).reshape(-1, 2)
    start = np.broadcast_to(np.asarray(start, dtype=float), (len(p0),))
    out = np.zeros(len(p0), bool)
    if len(t0) == 0 or len(p0) == 0:
        return out
    lo, hi = float(start.min()), float(start.max()) + horizon
    keep = (t1 >= lo) & (t0 <= hi)
    t0, t1, q0, q1 = t0[keep], t1[keep], q0[keep], q1[keep]
    if len(t0) == 0:
        return out
    rows = max(1, 4_000_000 // len(t0))
    for i in range(0, len(p0), rows):
        inter = _proper_intersections(p0[i:i + rows], p1[i:i + rows], q0, q1)
        s = start[i:i + rows, None]
        live = (t1[None] >= s) & (t0[None] <= s + horizon)
        out[i:i + rows] = (inter & live).any(axis=1)
    return out


def _proper_intersections(p0, p1, q0, q1) -> np.ndarray:
    """(M, S) bool: stretch ``p0[i] -> p1[i]`` properly intersects move ``q0[j] -> q1[j]``."""
    def orient(a, b, c):
        return ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))

    A, B, C, D = p0[:, None, :], p1[:, None, :], q0[None], q1[None]
    return (orient(A, B, C) * orient(A, B, D) < 0) & (orient(C, D, A) * orient(C, D, B) < 0)


def crossing_probability(t0: np.ndarray, t1: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                         p0: np.ndarray, p1: np.ndarray, t_lo: float, t_hi: float,
                         horizon: float) -> np.ndarray:
    """Exact probability that :func:`crossing_labels` is true for each stretch at a start
    time drawn uniformly from ``[t_lo, t_hi]``: the measure of the start times ``s`` with a
    crossing move in ``[s, s + horizon]`` (the union of ``[t0 - horizon, t1]`` over the moves
    that cross the stretch) over ``t_hi - t_lo``, (M,). The best score any static map of these
    very motions could give a stretch.
    """
    p0, p1 = np.asarray(p0, float).reshape(-1, 2), np.asarray(p1, float).reshape(-1, 2)
    out = np.zeros(len(p0))
    span = float(t_hi) - float(t_lo)
    if len(t0) == 0 or len(p0) == 0 or not span > 0:
        return out
    rows = max(1, 4_000_000 // len(t0))
    for i in range(0, len(p0), rows):
        inter = _proper_intersections(p0[i:i + rows], p1[i:i + rows], q0, q1)
        for r, row in enumerate(inter):
            js = np.flatnonzero(row)
            if len(js) == 0:
                continue
            lo = np.clip(t0[js] - horizon, t_lo, t_hi)
            hi = np.clip(t1[js], t_lo, t_hi)
            o = np.argsort(lo, kind="stable")
            lo, hi = lo[o], hi[o]
            reach = np.maximum.accumulate(hi)
            prev = np.r_[t_lo, reach[:-1]]
            out[i + r] = float(np.maximum(0.0, hi - np.maximum(lo, prev)).sum()) / span
    return out


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve (ties count one half); NaN when one class is absent."""
    score, label = np.asarray(score, float), np.asarray(label, bool)
    npos, nneg = int(label.sum()), int((~label).sum())
    if npos == 0 or nneg == 0:
        return float("nan")
    # Average ranks (1-based), ties sharing the mean of their ranks.
    _, inv, counts = np.unique(score, return_inverse=True, return_counts=True)
    r = (np.cumsum(counts) - (counts - 1) / 2.0)[inv]
    return float((r[label].sum() - npos * (npos + 1) / 2) / (npos * nneg))


class CheckpointNetwork:
    """A single-output logistic linear network over mixture values along a stretch.

    Parameters
    ----------
    samples : int
        Points per stretch (both ends included).
    stretch : float
        Length of the stretches it is trained on and applied to [m].
    channels : sequence of str
        Mixture values read at each point: ``"uncertainty"`` and/or ``"crossing"``.
    transform : {"log", "linear"}
        ``log10(floor + value)`` or the raw values.
    floor : float
        Added before the logarithm [same units as the channel].
    l2 : float
        Ridge penalty on the standardised weights.
    nonnegative : bool
        Keep every weight >= 0: more uncertainty never argues against a checkpoint (the
        paper's "weighted sum of uncertainty"; it also keeps the many strongly correlated
        features from trading signs when the training stretches are few).
    horizon : float
        Look-ahead of the ``"live"`` channel [s] (the decision's "within the next ...").
    live_sigma : float
        Spread of the ``"live"`` channel around each object's swept segment [m].

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(200, 3)); y = X.sum(axis=1) > 0
    >>> net = CheckpointNetwork(samples=3, channels=("uncertainty",)).fit(X[:100], y[:100])
    >>> net.choose_threshold(X[100:], y[100:]) > 0
    True
    >>> bool((net.predict(X[100:]) == y[100:]).mean() > 0.9)
    True
    """

    def __init__(self, samples: int = 9, channels: Sequence[str] = MAP_CHANNELS, *,
                 stretch: float = 2.0, transform: str = "log", floor: float = 1e-4,
                 l2: float = 1e-2, nonnegative: bool = True, horizon: float = 10.0,
                 live_sigma: float = 1.0):
        if not (isinstance(samples, int) and samples >= 2):
            raise ValueError(f"samples must be an int >= 2, got {samples!r}")
        channels = tuple(channels)
        bad = [c for c in channels if c not in CHANNELS]
        if not channels or bad:
            raise ValueError(f"channels must be a non-empty subset of {CHANNELS}, got {channels}")
        if transform not in ("log", "linear"):
            raise ValueError(f"transform must be 'log' or 'linear', got {transform!r}")
        if not (floor > 0 and math.isfinite(floor)):
            raise ValueError(f"floor must be positive, got {floor!r}")
        if not (l2 >= 0 and math.isfinite(l2)):
            raise ValueError(f"l2 must be non-negative, got {l2!r}")
        if not (stretch > 0 and math.isfinite(stretch)):
            raise ValueError(f"stretch must be a positive length [m], got {stretch!r}")
        for name, v in (("horizon", horizon), ("live_sigma", live_sigma)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        self.horizon, self.live_sigma = float(horizon), float(live_sigma)
        self.stretch = float(stretch)
        self.nonnegative = bool(nonnegative)
        self.samples, self.channels, self.transform = samples, channels, transform
        self.floor, self.l2 = float(floor), float(l2)
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None
        self.w: np.ndarray | None = None     # on standardised features
        self.b = 0.0
        self.threshold = 0.5                 # on the probability

    @property
    def n_features(self) -> int:
        return self.samples * len(self.channels)

    # -- features -------------------------------------------------------------------------
    def features(self, model: Any, points: np.ndarray, normals: np.ndarray, *,
                 live: tuple[Any, Any] | None = None) -> np.ndarray:
        """(M, n_features) transformed features of stretches sampled at ``points``
        (M, samples, 2) with path normals ``normals`` (M, samples, 2). The ``"live"``
        channel reads ``live = (positions, velocities)``, by default the model's
        :attr:`~VirtualPathModel.last_seen`."""
        pts = np.asarray(points, dtype=float)
        nrm = np.asarray(normals, dtype=float)
        if pts.ndim != 3 or pts.shape[1:] != (self.samples, 2) or nrm.shape != pts.shape:
            raise ValueError(f"points and normals must have shape (M, {self.samples}, 2), "
                             f"got {pts.shape} and {nrm.shape}")
        m = len(pts)
        flat = pts.reshape(-1, 2)
        cols = []
        if "uncertainty" in self.channels:
            cols.append(model.uncertainty(flat).reshape(m, self.samples))
        if "crossing" in self.channels:
            cols.append(model.crossing_density(flat, nrm.reshape(-1, 2)).reshape(m, self.samples))
        if "live" in self.channels:
            pos, vel = model.last_seen[1:] if live is None else live
            cols.append(live_values(flat, pos, vel, self.horizon, self.live_sigma)
                        .reshape(m, self.samples))
        raw = np.concatenate(cols, axis=1)
        return np.log10(self.floor + raw) if self.transform == "log" else raw

    def stretch_features(self, model: Any, p0: Any, p1: Any, *,
                         live: tuple[Any, Any] | None = None) -> np.ndarray:
        """Features of straight stretches ``p0[i] -> p1[i]``."""
        pts, nrm = stretch_samples(p0, p1, self.samples)
        return self.features(model, pts, nrm, live=live)

    # -- training -------------------------------------------------------------------------
    def _check_xy(self, X: Any, y: Any = None) -> tuple[np.ndarray, np.ndarray | None]:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"X must have shape (M, {self.n_features}), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("X holds non-finite values")
        if y is None:
            return X, None
        y = np.asarray(y).astype(bool).reshape(-1)
        if len(y) != len(X):
            raise ValueError(f"X has {len(X)} rows but y has {len(y)}")
        return X, y

    def fit(self, X: Any, y: Any, *, balanced: bool = True) -> "CheckpointNetwork":
        """Train weights and bias by minimising the (class-balanced) logistic loss plus
        ``l2 * |w|^2 / 2`` (L-BFGS-B, weights >= 0 when ``nonnegative``); returns self."""
        from scipy.optimize import minimize

        X, y = self._check_xy(X, y)
        if y.all() or not y.any():
            raise ValueError("training labels hold one class only; need both")
        self.mean = X.mean(axis=0)
        self.std = np.where(X.std(axis=0) > 1e-12, X.std(axis=0), 1.0)
        Z = (X - self.mean) / self.std
        yy = y.astype(float)
        if balanced:
            sw = np.where(y, 0.5 / y.mean(), 0.5 / (1 - y.mean()))
        else:
            sw = np.ones(len(y))
        sw = sw / sw.sum()

        def loss(theta: np.ndarray) -> tuple[float, np.ndarray]:
            w, b = theta[:-1], theta[-1]
            z = Z @ w + b
            # log(1 + exp(z)) - y z, stably.
            lz = np.logaddexp(0.0, z) - yy * z
            p = 0.5 * (1.0 + np.tanh(0.5 * z))
            g = sw * (p - yy)
            f = float(sw @ lz) + 0.5 * self.l2 * float(w @ w)
            return f, np.concatenate([Z.T @ g + self.l2 * w, [g.sum()]])

        bounds = [(0.0, None) if self.nonnegative else (None, None)] * Z.shape[1] + [(None, None)]
        res = minimize(loss, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B", bounds=bounds)
        self.w, self.b = res.x[:-1], float(res.x[-1])
        if self.nonnegative and not (self.w > 1e-9).any():
            log.warning("checkpoint network: every weight is 0 -- more uncertainty never made a "
                        "crossing more likely in these %d stretches, so it decides the same "
                        "everywhere (the map does not describe these data)", len(y))
        self.threshold = 0.5
        return self

    def _need_fit(self) -> None:
        if self.w is None:
            raise RuntimeError("the checkpoint network is not trained yet (call fit)")

    def decision_function(self, X: Any) -> np.ndarray:
        """The weighted sum of the features plus the bias (the logit), (M,)."""
        self._need_fit()
        X, _ = self._check_xy(X)
        return ((X - self.mean) / self.std) @ self.w + self.b

    def predict_proba(self, X: Any) -> np.ndarray:
        z = self.decision_function(X)
        return 0.5 * (1.0 + np.tanh(0.5 * z))

    def predict(self, X: Any) -> np.ndarray:
        """True where a checkpoint is needed (probability >= :attr:`threshold`)."""
        return self.predict_proba(X) >= self.threshold

    def choose_threshold(self, X_val: Any, y_val: Any, *, criterion: str = "youden",
                         min_recall: float | None = None) -> float:
        """Set :attr:`threshold` from validation data only and return it.

        ``criterion="youden"`` maximises recall + specificity - 1, ``"f1"`` the F1 score;
        with ``min_recall`` the highest threshold whose recall reaches it is taken instead.
        """
        X, y = self._check_xy(X_val, y_val)
        if y.all() or not y.any():
            raise ValueError("validation labels hold one class only; need both")
        p = self.predict_proba(X)
        P, N = y.sum(), (~y).sum()
        order = np.argsort(-p, kind="stable")
        ps, ys = p[order], y[order]
        tp = np.cumsum(ys)
        fp = np.cumsum(~ys)
        last = np.r_[np.flatnonzero(np.diff(ps)), len(ps) - 1]   # threshold = ps[last]
        tp, fp, thr = tp[last], fp[last], ps[last]
        recall, spec = tp / P, 1 - fp / N
        if min_recall is not None:
            ok = np.flatnonzero(recall >= min_recall)
            k = int(ok[0]) if len(ok) else len(thr) - 1
        elif criterion == "youden":
            k = int(np.argmax(recall + spec - 1))
        elif criterion == "f1":
            prec = tp / np.maximum(tp + fp, 1)
            k = int(np.argmax(2 * prec * recall / np.maximum(prec + recall, 1e-12)))
        else:
            raise ValueError(f"criterion must be 'youden' or 'f1', got {criterion!r}")
        self.threshold = float(thr[k])
        return self.threshold

    @property
    def weights(self) -> np.ndarray:
        """Weights on the transformed features, (samples * channels,): the paper's
        weighted sum of uncertainty along the stretch."""
        self._need_fit()
        return self.w / self.std

    @property
    def bias(self) -> float:
        """Bias in the units of :attr:`weights`: a checkpoint when
        ``weights @ f + bias >= logit(threshold)``."""
        self._need_fit()
        return float(self.b - (self.mean / self.std) @ self.w)

    # -- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        self._need_fit()
        return {"format": FORMAT, "samples": self.samples, "channels": list(self.channels),
                "stretch": self.stretch,
                "transform": self.transform, "floor": self.floor, "l2": self.l2,
                "nonnegative": self.nonnegative, "horizon": self.horizon,
                "live_sigma": self.live_sigma,
                "mean": self.mean.tolist(), "std": self.std.tolist(), "w": self.w.tolist(),
                "b": self.b, "threshold": self.threshold}

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "network") -> "CheckpointNetwork":
        if d.get("format") != FORMAT:
            raise ValueError(f"{source}: not a checkpoint network (format {d.get('format')!r})")
        try:
            net = cls(int(d["samples"]), tuple(d["channels"]), stretch=float(d["stretch"]),
                      transform=d["transform"],
                      floor=float(d["floor"]), l2=float(d["l2"]),
                      nonnegative=bool(d.get("nonnegative", True)),
                      horizon=float(d.get("horizon", 10.0)),
                      live_sigma=float(d.get("live_sigma", 1.0)))
            n = net.n_features
            net.mean = np.array(d["mean"], float).reshape(n)
            net.std = np.array(d["std"], float).reshape(n)
            net.w = np.array(d["w"], float).reshape(n)
            net.b, net.threshold = float(d["b"]), float(d["threshold"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{source}: malformed checkpoint network: {e}") from None
        return net

    def save(self, path: str | pathlib.Path) -> None:
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | pathlib.Path) -> "CheckpointNetwork":
        return cls.from_dict(read_json(path), source=str(path))
