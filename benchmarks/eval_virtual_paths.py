"""Virtual paths on real people: held-out likelihood, checkpoint decisions and timings.

Protocols, per held-out scene:

- ``loso`` (leave one scene out): learn on the other scenes of the same site (zara01/02/03;
  students001/003 and uni_examples; Edinburgh 01Jul/01Aug), test on the whole held-out scene;
- ``temporal``: learn on the first 60 % of the scene's time span, test on the last 40 %.

The map of a site is the bounding box of all its scenes, padded by 0.5 m (the map is known a
priori); every density is normalised over it.

Figures per held-out part:

- ``nll``: mean negative log-likelihood per observation [nats] of the virtual-path density
  (``VirtualPathModel.density``) against a uniform density over the map, a 1 m histogram
  (pseudo-count chosen on training data) and a binned Gaussian KDE (bandwidth chosen on
  training data). Hyper-parameters of every method (the model's kernel ``scale`` and
  ``max_extent`` too, with ``merge_threshold=0.8``) are chosen on an inner split of the
  training data: fit on its first 70 %, score on the rest.
- ``checkpoint``: ROC-AUC of the checkpoint network for "at least one person crosses this
  2 m stretch within the next 10 s", on 2 m stretches of random straight paths through the
  map at random start times in the held-out part (more paths for sparse scenes, until 100
  positives or 4000 paths); the network is trained on labelled
  stretches of the training data (mixture fitted on the first 70 % of it, labels from the
  rest; threshold on a held-apart 30 % of those stretches), and tested with the mixture
  fitted on all the training data. The baseline is the same linear network fed with the 1 m
  histogram's values along the stretch.
- ``timing``: learning the whole of students001 and evaluating the mixture at 10^6 points
  (medians of several runs), beside the KDE's fit and evaluation.

Prints progress lines, then one JSON object on the last line.

    python benchmarks/eval_virtual_paths.py [--quick] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _data import data_dir  # noqa: E402

from motion_structure import (CheckpointNetwork, Trajectories, VirtualPathModel,  # noqa: E402
                              crossing_labels, load_edinburgh, load_ucy, roc_auc)
from motion_structure.baselines import GaussianKDE, HistogramDensity  # noqa: E402
from motion_structure.checkpoint_net import stretch_samples  # noqa: E402

HORIZON = 10.0     # [s]
STRETCH = 2.0      # [m]
EDINBURGH_PERIOD = 0.4  # [s] Edinburgh is subsampled to the UCY rate for learning


def load_sites(root: pathlib.Path) -> dict[str, dict[str, Trajectories]]:
    ped = root / "pedestrians"
    ucy = {n: load_ucy(ped / f"{n}.txt") for n in
           ("crowds_zara01", "crowds_zara02", "crowds_zara03", "students001", "students003",
            "uni_examples")}
    edi = {n: load_edinburgh(ped / "edinburgh" / f"tracks.{n}.txt") for n in ("01Jul", "01Aug")}
    edi = {n: t.subsample(EDINBURGH_PERIOD) for n, t in edi.items()}
    return {"zara": {k[7:]: v for k, v in ucy.items() if k.startswith("crowds")},
            "students": {k: v for k, v in ucy.items() if not k.startswith("crowds")},
            "edinburgh": edi}


def concat(parts: list[Trajectories]) -> Trajectories:
    """Scenes one after the other in time (a gap breaks the chain of matches)."""
    ts, ids, xys, off, idoff = [], [], [], 0.0, 0
    for p in parts:
        ts.append(p.t - p.t[0] + off)
        ids.append(p.track + idoff)
        xys.append(p.xy)
        off = ts[-1][-1] + 100.0
        idoff = int(ids[-1].max()) + 1
    frames = np.concatenate([p.frame_times() - p.t[0] + (t[0]) for p, t in zip(parts, ts)])
    return Trajectories(np.concatenate(ts), np.concatenate(ids), np.vstack(xys), parts[0].size,
                        "+".join(p.source for p in parts), {"frame_times": frames})


def nll(density: np.ndarray) -> float:
    return float(-np.mean(np.log(np.maximum(density, 1e-300))))


MODEL_GRID = [{"scale": s, "max_extent": e, "merge_threshold": 0.8}
              for s in (0.5, 0.75, 1.0) for e in (1.0, 2.0)]


def fit_model(tr: Trajectories, bounds, params: dict) -> VirtualPathModel:
    """Fit on ``tr``; frames without anybody count as observed time (each scene's own clock,
    never the gaps between concatenated scenes)."""
    frames = tr.notes.get("frame_times")
    if frames is None:
        frames = tr.frame_times()
    frames = frames[(frames >= tr.t[0]) & (frames <= tr.t[-1])]
    return VirtualPathModel(bounds=bounds, **params).fit_arrays(tr.t, tr.xy, tr.size,
                                                                frame_times=frames)


def choose(train: Trajectories, bounds) -> dict:
    """Hyper-parameters of every method from an inner 70/30 split of the training data."""
    a, b = train.split(0.7)
    s_nll = [nll(fit_model(a, bounds, p).density(b.xy)) for p in MODEL_GRID]
    alphas = [0.01, 0.1, 0.5, 1.0, 2.0, 5.0]
    h_nll = [nll(HistogramDensity(bounds, alpha=al).fit(a.xy).density(b.xy)) for al in alphas]
    bws = [0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.8, 1.2, 1.6]
    k_nll = [nll(GaussianKDE(bounds, bandwidth=h).fit(a.xy).density(b.xy)) for h in bws]
    return {"model": MODEL_GRID[int(np.argmin(s_nll))], "alpha": alphas[int(np.argmin(h_nll))],
            "bandwidth": bws[int(np.argmin(k_nll))]}


def random_stretches(bounds, n_paths: int, rng: np.random.Generator):
    """2 m stretches of random straight lines through the map: (p0, p1, path index)."""
    x0, y0, x1, y1 = bounds
    p0s, p1s, idx = [], [], []
    for i in range(n_paths):
        c = rng.uniform([x0, y0], [x1, y1])
        th = rng.uniform(0, math.pi)
        u = np.array([math.cos(th), math.sin(th)])
        # Clip the line c + s u to the map.
        ts = []
        for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
            if abs(u[k]) > 1e-12:
                ts += [(lo - c[k]) / u[k], (hi - c[k]) / u[k]]
        ts = np.sort(ts)
        s0, s1 = ts[1], ts[2]
        n = int((s1 - s0) // STRETCH)
        for j in range(n):
            p0s.append(c + (s0 + j * STRETCH) * u)
            p1s.append(c + (s0 + (j + 1) * STRETCH) * u)
            idx.append(i)
    return np.array(p0s), np.array(p1s), np.array(idx)


def labelled(tr: Trajectories, bounds, n_paths: int, rng, min_positives: int = 100,
             max_paths: int = 4000):
    """Labelled stretches of random paths at random start times; sparse scenes (Edinburgh)
    draw more paths, in rounds of ``n_paths``, until ``min_positives`` or ``max_paths``."""
    seg = tr.segments(max_dt=2.0)
    t_lo, t_hi = float(tr.t[0]), float(tr.t[-1]) - HORIZON
    parts, drawn = [], 0
    while drawn < max_paths:
        p0, p1, idx = random_stretches(bounds, n_paths, rng)
        start = rng.uniform(t_lo, max(t_lo, t_hi), n_paths)[idx]
        parts.append((p0, p1, crossing_labels(*seg, p0, p1, start, HORIZON)))
        drawn += n_paths
        if sum(int(p[2].sum()) for p in parts) >= min_positives:
            break
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def hist_features(hist: HistogramDensity, p0, p1, samples: int, floor: float) -> np.ndarray:
    pts, _ = stretch_samples(p0, p1, samples)
    return np.log10(floor + hist.density(pts.reshape(-1, 2)).reshape(len(p0), samples))


def checkpoint_eval(train: Trajectories, test: Trajectories, bounds, hp: dict, rng, n_paths: int):
    inner_a, inner_b = train.split(0.7)
    m_inner = fit_model(inner_a, bounds, hp["model"])
    h_inner = HistogramDensity(bounds, alpha=hp["alpha"]).fit(inner_a.xy)
    p0, p1, y = labelled(inner_b, bounds, n_paths, rng)
    n_fit = int(0.7 * len(y))
    perm = rng.permutation(len(y))
    fi, vi = perm[:n_fit], perm[n_fit:]
    net = CheckpointNetwork()
    X = net.stretch_features(m_inner, p0, p1)
    net.fit(X[fi], y[fi])
    net.choose_threshold(X[vi], y[vi])
    hnet = CheckpointNetwork(samples=net.samples, channels=("uncertainty",))
    Xh = hist_features(h_inner, p0, p1, net.samples, net.floor)
    hnet.fit(Xh[fi], y[fi])
    hnet.choose_threshold(Xh[vi], y[vi])
    # Test: mixture and histogram on all the training data, stretches in the held-out part.
    m = fit_model(train, bounds, hp["model"])
    h = HistogramDensity(bounds, alpha=hp["alpha"]).fit(train.xy)
    q0, q1, yt = labelled(test, bounds, n_paths, rng)
    Xt = net.stretch_features(m, q0, q1)
    pred = net.predict(Xt)
    Xht = hist_features(h, q0, q1, net.samples, net.floor)
    tp = int((pred & yt).sum())
    return {"stretches": int(len(yt)), "positive_rate": round(float(yt.mean()), 4),
            "auc": round(roc_auc(net.decision_function(Xt), yt), 4),
            "auc_histogram_1m": round(roc_auc(hnet.decision_function(Xht), yt), 4),
            "recall_at_threshold": round(tp / max(int(yt.sum()), 1), 4),
            "precision_at_threshold": round(tp / max(int(pred.sum()), 1), 4),
            "checkpoint_rate": round(float(pred.mean()), 4)}, m


def evaluate(train: Trajectories, test: Trajectories, bounds, rng, n_paths: int) -> dict:
    hp = choose(train, bounds)
    t = time.perf_counter()
    m = fit_model(train, bounds, hp["model"])
    fit_s = time.perf_counter() - t
    x0, y0, x1, y1 = bounds
    res = {
        "train": train.source, "test": test.source, "test_observations": len(test),
        "kernels": len(m), "fit_s": round(fit_s, 3), "chosen": hp,
        "nll": {
            "virtual_paths": round(nll(m.density(test.xy)), 4),
            "uniform": round(math.log((x1 - x0) * (y1 - y0)), 4),
            "histogram_1m": round(nll(HistogramDensity(bounds, alpha=hp["alpha"]).fit(train.xy).density(test.xy)), 4),
            "gaussian_kde": round(nll(GaussianKDE(bounds, bandwidth=hp["bandwidth"]).fit(train.xy).density(test.xy)), 4),
        },
    }
    others = [v for k, v in res["nll"].items() if k != "virtual_paths"]
    res["nll"]["beats_all_baselines"] = bool(res["nll"]["virtual_paths"] < min(others))
    res["checkpoint"], _ = checkpoint_eval(train, test, bounds, hp, rng, n_paths)
    return res


def timings(students001: Trajectories, bounds, repeats: int) -> dict:
    fit_t, eval_t, kde_fit, kde_eval = [], [], [], []
    rng = np.random.default_rng(0)
    pts = rng.uniform(bounds[:2], bounds[2:], (1_000_000, 2))
    for _ in range(repeats):
        t = time.perf_counter()
        m = fit_model(students001, bounds, {})
        fit_t.append(time.perf_counter() - t)
        t = time.perf_counter()
        m.uncertainty(pts)
        eval_t.append(time.perf_counter() - t)
        t = time.perf_counter()
        kde = GaussianKDE(bounds, bandwidth=0.3).fit(students001.xy)
        kde_fit.append(time.perf_counter() - t)
        t = time.perf_counter()
        kde.density(pts)
        kde_eval.append(time.perf_counter() - t)
    exact = m.uncertainty(pts[:20000], exact=True)
    fast = m.uncertainty(pts)[:20000]
    return {"learn_students001_s": round(float(np.median(fit_t)), 3),
            "learn_target_s": 2.0,
            "eval_1e6_points_s": round(float(np.median(eval_t)), 3),
            "eval_target_s": 0.5,
            "eval_max_rel_error_vs_exact": float(f"{np.abs(fast - exact).max() / exact.max():.2e}"),
            "kernels": len(m), "observations": len(students001),
            "baseline_kde_fit_s": round(float(np.median(kde_fit)), 3),
            "baseline_kde_eval_1e6_s": round(float(np.median(kde_eval)), 3),
            "repeats": repeats}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer paths and repeats")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--protocols", default="loso,temporal")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n_paths = 150 if args.quick else 400
    sites = load_sites(data_dir())
    out: dict = {"benchmark": "eval_virtual_paths", "seed": args.seed, "horizon_s": HORIZON,
                 "stretch_m": STRETCH, "scenes": {}}
    for site, scenes in sites.items():
        allxy = np.vstack([s.xy for s in scenes.values()])
        lo, hi = allxy.min(axis=0) - 0.5, allxy.max(axis=0) + 0.5
        bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        for name, scene in scenes.items():
            key = f"{site}/{name}"
            out["scenes"][key] = {}
            if "loso" in args.protocols:
                train = concat([s for n, s in scenes.items() if n != name])
                r = evaluate(train, scene, bounds, rng, n_paths)
                out["scenes"][key]["loso"] = r
                print(f"{key} loso: nll {r['nll']} auc {r['checkpoint']['auc']} "
                      f"(hist {r['checkpoint']['auc_histogram_1m']})", flush=True)
            if "temporal" in args.protocols:
                a, b = scene.split(0.6)
                r = evaluate(a, b, bounds, rng, n_paths)
                out["scenes"][key]["temporal_60_40"] = r
                print(f"{key} temporal: nll {r['nll']} auc {r['checkpoint']['auc']} "
                      f"(hist {r['checkpoint']['auc_histogram_1m']})", flush=True)
    st = sites["students"]["students001"]
    sb = st.bounds(0.5)
    out["timing"] = timings(st, sb, 3 if args.quick else 5)
    print(f"timing: {out['timing']}", flush=True)
    rows = [r for sc in out["scenes"].values() for r in sc.values()]
    out["summary"] = {
        "parts": len(rows),
        "nll_beats_all_baselines": sum(r["nll"]["beats_all_baselines"] for r in rows),
        "auc_min": min(r["checkpoint"]["auc"] for r in rows),
        "auc_median": float(np.median([r["checkpoint"]["auc"] for r in rows])),
        "auc_histogram_median": float(np.median([r["checkpoint"]["auc_histogram_1m"] for r in rows])),
        "auc_at_least_0.85": sum(r["checkpoint"]["auc"] >= 0.85 for r in rows),
        "learn_under_2s": out["timing"]["learn_students001_s"] < 2.0,
        "eval_under_0.5s": out["timing"]["eval_1e6_points_s"] < 0.5,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
