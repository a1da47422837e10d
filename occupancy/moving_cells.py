"""Moving cells of one scan grouped into moving objects: connected components (close pairs of
the cells, joined within a gap or within neighbouring beams' spacing far from the sensor), each
reported as a :class:`cpad.Observation` whose size is its spread across the line of sight and
whose position is the centre of the disc behind the visible cells (the model is
:class:`occupancy.models.DynamicModel`; the grid calls this after each scan update)."""

from __future__ import annotations

import math

import numpy as np

from cpad.types import Observation

from ._kernels import close_pairs, components as compiled_components
from .models import DynamicModel
from .spec import GridSpec

__all__ = ["group_moving_cells", "connected_components"]


def group_moving_cells(spec: GridSpec, dm: DynamicModel, moving_g: np.ndarray, t: float,
                       sensor: tuple[float, float], beam_gap: np.ndarray | None = None,
                       compiled: bool = True, sensor_cell: tuple[float, float] | None = None
                       ) -> tuple[list[Observation], np.ndarray]:
    """Connected components of moving cells -> observations (and the cells reported).

    Cells whose centres are within ``cluster_gap`` plus one cell diagonal of each other are
    connected (8-connectivity when the gap is 0), and so are cells within ``cluster_beams``
    times the gap between neighbouring beams at their range across the line of sight
    (``beam_gap`` per cell [cells]; far away the beams on one person end cells apart) and
    within that or ``min_size / 2`` along it. Pairs come from testing every pair (compiled,
    up to ``occupancy._kernels.PAIR_ALL_MAX`` cells) or a KD-tree: either way proportional
    to the moving cells, not to the area they spread over. ``compiled=False``: numpy and
    scipy only (the same result). ``sensor_cell``: the sensor in grid-frame cells, when the
    caller has it (``spec.to_grid_frame([sensor])[0] / spec.resolution``).
    """
    if moving_g.size == 0:
        return [], moving_g
    W = spec.width
    cells = np.column_stack([moving_g % W, moving_g // W])
    if sensor_cell is None:
        sensor_cell = spec.to_grid_frame(np.array([sensor], dtype=float))[0] / spec.resolution
    sensor_cell = np.asarray(sensor_cell, dtype=float)
    reach = dm.cluster_gap / spec.resolution + math.sqrt(2.0) + 1e-6  # [cells]
    far = None
    if beam_gap is not None and dm.cluster_beams > 0:
        far = dm.cluster_beams * beam_gap + 1e-6  # [cells]
        if not (far > reach).any():
            far = None
    if far is None:
        pairs = close_pairs(cells, reach, compiled)
    else:
        # Neighbouring beams on one object: across the line of sight within the beam reach,
        # along it within that or half of min_size (the edge beams of a round object end
        # deeper than the middle ones).
        depth = np.maximum(far, 0.5 * dm.min_size / spec.resolution)  # [cells]
        query = float(np.hypot(far.max(), depth.max()))
        pairs = close_pairs(cells, max(query, reach), compiled)
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            d = (cells[i] - cells[j]).astype(float)
            los = (cells[i] + cells[j]) / 2.0 + 0.5 - sensor_cell
            los /= np.maximum(np.hypot(los[:, 0], los[:, 1]), 1e-9)[:, None]
            along = np.abs(d[:, 0] * los[:, 0] + d[:, 1] * los[:, 1])
            across = np.abs(d[:, 0] * los[:, 1] - d[:, 1] * los[:, 0])
            f = np.maximum(far[i], far[j])
            near = np.hypot(d[:, 0], d[:, 1]) <= reach
            pairs = pairs[near | ((across <= f) & (along <= np.maximum(depth[i], depth[j])))]
    lab = connected_components(len(cells), pairs, compiled)
    n_comp = int(lab.max()) + 1
    counts = np.bincount(lab, minlength=n_comp)
    k = np.maximum(counts, 1)
    # Gap between neighbouring beams at each component's range [cells] (0: not known).
    comp_gap = (np.bincount(lab, beam_gap, minlength=n_comp) / k if beam_gap is not None
                else np.zeros(n_comp))
    # Far away an object of min_size is sure to get only floor(min_size / gap) beams: need
    # no more cells than that (down to one).
    with np.errstate(divide="ignore"):
        sure = np.floor(dm.min_size / (comp_gap * spec.resolution))
    need = np.clip(sure, 1, dm.min_cells)
    good = counts[lab] >= need[lab]
    if not good.any():
        return [], moving_g[:0]
    lab, cells = lab[good], cells[good]
    centres = spec.cell_to_world(cells)
    cx = np.bincount(lab, centres[:, 0], minlength=n_comp) / k
    cy = np.bincount(lab, centres[:, 1], minlength=n_comp) / k
    # The lidar sees the near side of an object: take the disc through the visible cells.
    # Its diameter is their spread across the line of sight plus one cell, or plus the gap
    # between beams where that is wider (the object reaches about half a gap beyond its
    # outermost returns on either side); its centre lies behind their centroid by pi/4 of
    # the radius (the mean depth of a half circle sampled evenly across).
    ux, uy = cx - sensor[0], cy - sensor[1]
    norm = np.maximum(np.hypot(ux, uy), 1e-12)
    ux, uy = ux / norm, uy / norm
    across = (centres[:, 0] - cx[lab]) * -uy[lab] + (centres[:, 1] - cy[lab]) * ux[lab]
    lo = np.full(n_comp, np.inf)
    hi = np.full(n_comp, -np.inf)
    np.minimum.at(lo, lab, across)
    np.maximum.at(hi, lab, across)
    radius = (hi - lo) / 2 + np.maximum(comp_gap, 1.0) * (spec.resolution / 2)
    depth = (math.pi / 4) * radius if dm.centre_behind else 0.0 * radius
    px, py = (cx + depth * ux).tolist(), (cy + depth * uy).tolist()
    size = (2 * radius).tolist()
    obs = [Observation(t, (px[i], py[i]), size[i])
           for i in np.flatnonzero(counts >= need).tolist()]   # the components kept by good
    return obs, moving_g[good]


def connected_components(n: int, pairs: np.ndarray, compiled: bool = True) -> np.ndarray:
    """Connected-component labels 0..k-1 of ``n`` nodes joined by ``pairs`` (M, 2), numbered
    in the order of each component's smallest node (a compiled union-find, or scipy's graph
    search from node 0 up)."""
    if not len(pairs):
        return np.arange(n)
    fast = compiled_components(n, pairs) if compiled else None
    if fast is not None:
        return fast
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as components

    g = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
                   shape=(n, n))
    return components(g, directed=False)[1].astype(np.int64)
