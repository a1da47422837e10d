"""The Bayesian occupancy grid: log-odds updates from 2D range scans, static versus moving.

The models are in :mod:`occupancy.models`. Two per-cell layers, after Wolf & Sukhatme (2005, "Mobile robot simultaneous localization and
mapping in dynamic environments"):

* the **static layer** ``L_s``: log-odds that a static obstacle occupies the cell, updated with
  OctoMap's inverse sensor model (hit ``+logit(p_hit)``, miss ``+logit(p_miss)``, clamped);
* the **dynamic layer** ``L_d``: log-odds that a *moving* object occupies the cell now.

A hit is evidence of motion rather than of an obstacle when it falls where the static layer is
confidently free (``P_s <= free_confidence``, observed, no static-occupied or unknown cell within
``static_margin`` cells — the blur of walls under noise and grazing rays must not read as motion —
and confidently free cells just beyond the beam's end: the space was seen through before), or
where the dynamic layer already says "moving" and the static layer does not say "occupied".
Unknown neighbours count only where the scan's beams are at most a cell apart: farther out the
cells between beams stay unknown however long the sensor looks (360 beams and 0.1 m cells:
beyond 5.7 m), and there the cells beyond the beam's end are what tells a newly seen surface.
Such a hit raises ``L_d`` and leaves the static layer almost untouched (``absorb`` of a hit, so an
object that parks for long enough does join the static map); any other hit is a static hit and
lowers ``L_d``; a miss lowers both. A motion hit does not make its cell "observed" (it says
nothing about what is static there). Cells that are moving in the current scan are grouped
(:mod:`occupancy.moving_cells`) into connected components (far from the sensor, where one object's beams end cells apart, cells of
neighbouring beams are connected too), each one becoming a :class:`cpad.Observation`: ``size`` is
the spread of its cells across the line of sight (plus one cell, or one beam gap where that is
wider) and ``position`` the centre of that disc, behind the cells' centroid by pi/4 of its radius
(the lidar sees the near half of a round object; ``DynamicModel.centre_behind=False`` reports
the centroid). Components smaller than ``min_cells`` are noise, except far away, where an object
of ``min_size`` is sure to get fewer beams than that.

Each scan updates a cell at most once: the cells crossed by beams are misses, the cells of beam
endpoints are hits, and a cell that is both is a hit (occupied wins). Readings at or beyond
``max_range`` clear their beam up to ``max_range`` without marking a hit.

Bad readings follow REP 117 (ROS' rule for laser scans), and are dropped, counted in the update's
``dropped``: NaN (an invalid measurement), negative or ``-inf`` (too close / invalid) and readings
below ``min_range``. ``+inf`` means "no return within range" and clears to ``max_range``.
Malformed input (shapes, lengths, non-finite angles or pose, a pose outside the grid) raises a
``ValueError`` naming the field and value. Beams that leave the grid are cut at its edge (a cut
beam marks no hit).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cpad.types import Observation

from . import _kernels
from ._raycast import exit_parameter, mark_free_cells, sorted_unique
from .models import DynamicModel, SensorModel, check_probability, expit, logit
from .moving_cells import group_moving_cells
from .spec import GridSpec
from .static_map import StaticMap

__all__ = ["SensorModel", "DynamicModel", "Scan", "ScanUpdate", "OccupancyGrid", "logit",
           "expit"]

log = logging.getLogger(__name__)

_RAY_CHUNK = 2048  # beams per ray-casting batch (a 1080-beam scan in one)


@dataclass(frozen=True, slots=True)
class Scan:
    """One planar range scan, as sim2d's lidar gives it.

    ``pose = (x, y, yaw)`` of the sensor in the world [m, m, rad]; ``angles`` (N,) [rad] relative
    to the sensor's heading; ``ranges`` (N,) [m]; ``max_range`` [m]; ``t`` [s].
    """

    t: float
    pose: tuple[float, float, float]
    angles: np.ndarray
    ranges: np.ndarray
    max_range: float

    @classmethod
    def from_tuple(cls, scan) -> "Scan":
        """From ``(t, pose, angles, ranges, max_range)``, or any object with those attributes
        (e.g. ``sim2d.frames.LidarScan``)."""
        if isinstance(scan, Scan):
            return scan
        if all(hasattr(scan, a) for a in ("t", "pose", "angles", "ranges", "max_range")):
            return cls(float(scan.t), tuple(scan.pose), np.asarray(scan.angles),
                       np.asarray(scan.ranges), float(scan.max_range))
        try:
            t, pose, angles, ranges, max_range = scan
        except (TypeError, ValueError):
            raise ValueError("a scan must be a Scan or a (t, pose, angles, ranges, max_range) "
                             f"tuple, got {type(scan).__name__}") from None
        return cls(float(t), tuple(pose), np.asarray(angles), np.asarray(ranges), float(max_range))


class _WindowCells:
    """Row-major grid ids of the True cells of a scan-window mask, computed when first asked."""

    __slots__ = ("_mask", "_v0", "_u0", "_ww", "_width", "_ids")

    def __init__(self, mask: np.ndarray, v0: int, u0: int, ww: int, width: int) -> None:
        self._mask, self._v0, self._u0, self._ww, self._width = mask, v0, u0, ww, width
        self._ids = None

    def ids(self) -> np.ndarray:
        if self._ids is None:
            lid = np.flatnonzero(self._mask)
            self._ids = (lid // self._ww + self._v0) * self._width + (lid % self._ww + self._u0)
            self._mask = None
        return self._ids


@dataclass(frozen=True, eq=False)
class ScanUpdate:
    """What one :meth:`OccupancyGrid.insert_scan` did.

    ``hit_cells`` / ``free_cells``: row-major ids of the cells updated as hits / misses;
    ``moving_cells``: ids of the hit cells in reported moving objects; ``observations``: one
    :class:`cpad.Observation` per moving object; ``dropped``: beams dropped, by reason.
    """

    t: float
    n_beams: int
    hit_cells: np.ndarray
    _free: _WindowCells = field(repr=False)
    moving_cells: np.ndarray
    observations: list[Observation]
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def free_cells(self) -> np.ndarray:
        return self._free.ids()

    @property
    def n_dropped(self) -> int:
        return sum(self.dropped.values())


class OccupancyGrid:
    """A 2D Bayesian occupancy grid that maps static obstacles and reports moving ones.

    Parameters
    ----------
    spec : GridSpec
        Resolution, size and origin.
    sensor : SensorModel
        Static layer's inverse sensor model (OctoMap's defaults).
    dynamic : DynamicModel
        Static-versus-moving model.

    Examples
    --------
    >>> import numpy as np
    >>> from occupancy import GridSpec, OccupancyGrid
    >>> g = OccupancyGrid(GridSpec.from_bounds(-5, -5, 5, 5, 0.05))
    >>> angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    >>> up = g.insert_scan((0.0, 0.0, 0.0), angles, np.full(360, 2.0), 10.0, t=0.0)
    >>> bool(g.is_free([(1.0, 0.0)])[0]), bool(g.is_free([(2.0, 0.0)])[0])
    (True, False)
    """

    def __init__(self, spec: GridSpec, sensor: SensorModel | None = None,
                 dynamic: DynamicModel | None = None, *,
                 layers: tuple[Any, Any, Any] | None = None) -> None:
        """``layers``: optional starting (static log-odds, dynamic log-odds, observed) arrays
        of ``spec.shape`` (copied; None for a layer leaves it zero); default: all unknown."""
        if not isinstance(spec, GridSpec):
            raise TypeError(f"spec must be a GridSpec, got {type(spec).__name__}")
        self.spec = spec
        self.sensor = sensor or SensorModel()
        self.dynamic = dynamic or DynamicModel()
        self._ls = np.zeros(spec.shape, dtype=np.float32)
        self._ld = np.zeros(spec.shape, dtype=np.float32)
        self._observed = np.zeros(spec.shape, dtype=bool)
        if layers is not None:
            for dst, src in zip((self._ls, self._ld, self._observed), layers):
                if src is not None:
                    dst[...] = src
        self.n_scans = 0
        self._version = 0
        self._snapshot: tuple[int, StaticMap] | None = None
        self.last_update: ScanUpdate | None = None
        # near-disc fill of free cells: a speed-up with identical results (tests compare both ways)
        self.near_fill = True
        # the compiled kernels (numba, the ``fast`` extra) where installed, from the process's
        # ``_kernels.START_AFTER``-th scan on (short runs never import numba): identical results
        self.compiled = True
        self._fast = False   # this scan uses them (set by insert_scan)

    # --- constructors -------------------------------------------------------------------------
    @classmethod
    def from_map(cls, static_map: StaticMap, sensor: SensorModel | None = None,
                 dynamic: DynamicModel | None = None) -> "OccupancyGrid":
        """A grid that starts from a known static map (probabilities clamped to the model)."""
        s = sensor or SensorModel()
        p = np.clip(np.asarray(static_map.probability, dtype=float), s.p_min, s.p_max)
        ls = np.where(static_map.observed, np.log(p / (1 - p)), 0.0)
        return cls(static_map.spec, s, dynamic, layers=(ls, None, static_map.observed))

    def copy(self) -> "OccupancyGrid":
        g = OccupancyGrid(self.spec, self.sensor, self.dynamic,
                          layers=(self._ls, self._ld, self._observed))
        g.n_scans = self.n_scans
        return g

    # --- read access --------------------------------------------------------------------------
    @property
    def logodds(self) -> np.ndarray:
        """(H, W) float32 static log-odds (read-only view)."""
        return _view(self._ls)

    @property
    def dynamic_logodds(self) -> np.ndarray:
        """(H, W) float32 log-odds that a moving object is in the cell (read-only view)."""
        return _view(self._ld)

    @property
    def observed(self) -> np.ndarray:
        """(H, W) bool: cells with at least one measurement (read-only view)."""
        return _view(self._observed)

    def probability(self) -> np.ndarray:
        """(H, W) float32 static P(occupied)."""
        return (1.0 / (1.0 + np.exp(-self._ls))).astype(np.float32)

    def static_map(self) -> StaticMap:
        """A frozen copy of the static map now (cached until the next update)."""
        if self._snapshot is None or self._snapshot[0] != self._version:
            sm = StaticMap(self.spec, self.probability(), self._observed,
                           self.sensor.occupied_threshold)
            self._snapshot = (self._version, sm)
        return self._snapshot[1]

    # planner-facing shortcuts (on the current static snapshot)
    def world_to_cell(self, points) -> np.ndarray:
        return self.spec.world_to_cell(points)

    def cell_to_world(self, cells) -> np.ndarray:
        return self.spec.cell_to_world(cells)

    def is_free(self, points, radius: float = 0.0, *, unknown_is_free: bool = False) -> np.ndarray:
        """See :meth:`StaticMap.is_free`."""
        return self.static_map().is_free(points, radius, unknown_is_free=unknown_is_free)

    def clearance(self, points, *, unknown_is_free: bool = False) -> np.ndarray:
        """See :meth:`StaticMap.clearance`."""
        return self.static_map().clearance(points, unknown_is_free=unknown_is_free)

    def inflated_free(self, radius: float, unknown_is_free: bool = False) -> np.ndarray:
        """See :meth:`StaticMap.inflated_free`."""
        return self.static_map().inflated_free(radius, unknown_is_free)

    def cast_rays(self, origins, angles, max_range: float, *,
                  unknown_is_occupied: bool = False) -> np.ndarray:
        """See :meth:`StaticMap.cast_rays`."""
        return self.static_map().cast_rays(origins, angles, max_range,
                                           unknown_is_occupied=unknown_is_occupied)

    # --- updates ------------------------------------------------------------------------------
    def insert_scan(self, pose, angles=None, ranges=None, max_range: float | None = None, *,
                    t: float | None = None, min_range: float = 0.0) -> ScanUpdate:
        """Fuse one 2D range scan.

        Parameters
        ----------
        pose : (x, y, yaw) or Scan or (t, pose, angles, ranges, max_range)
            Sensor pose in the world [m, m, rad]; or a whole scan (then leave the rest out).
        angles : (N,) array [rad]
            Beam directions relative to the sensor heading.
        ranges : (N,) array [m]
            Measured ranges (bad values: see the module's drop rules).
        max_range : float
            The sensor's maximum range [m].
        t : float, optional
            Time of the scan [s], stamped on the observations (default: the scan count).
        min_range : float
            Readings below it are dropped [m].

        Returns
        -------
        ScanUpdate
        """
        if angles is None and ranges is None and max_range is None:
            scan = Scan.from_tuple(pose)
            pose, angles, ranges, max_range = scan.pose, scan.angles, scan.ranges, scan.max_range
            t = scan.t if t is None else t
        if angles is None or ranges is None or max_range is None:
            raise ValueError("insert_scan needs pose, angles, ranges and max_range (or one Scan)")
        x, y, yaw = _check_pose(pose)
        ang = np.asarray(angles, dtype=float)
        rng = np.asarray(ranges, dtype=float)
        if ang.ndim != 1 or rng.ndim != 1:
            raise ValueError(f"angles and ranges must be 1-D, got shapes {ang.shape} and {rng.shape}")
        if ang.shape != rng.shape:
            raise ValueError(f"angles ({ang.size}) and ranges ({rng.size}) differ in length")
        if not np.isfinite(ang).all():
            i = int(np.flatnonzero(~np.isfinite(ang))[0])
            raise ValueError(f"angles[{i}] is not finite: {ang[i]!r}")
        max_range = float(max_range)
        if not (math.isfinite(max_range) and max_range > 0):
            raise ValueError(f"max_range must be a positive finite number [m], got {max_range!r}")
        min_range = float(min_range)
        if not (math.isfinite(min_range) and 0 <= min_range < max_range):
            raise ValueError(f"min_range must be in [0, max_range), got {min_range!r}")
        if t is None:
            t = float(self.n_scans)
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        spec = self.spec
        self._fast = fast = _kernels.active(self.compiled)
        res = spec.resolution
        sensor_g = spec.to_grid_frame([(x, y)])[0] / res
        su, sv = float(sensor_g[0]), float(sensor_g[1])
        if not (0 <= su < spec.width and 0 <= sv < spec.height):
            raise ValueError(f"pose ({x:.3f}, {y:.3f}) lies outside the grid "
                             f"(origin {spec.origin[:2]}, {spec.width * res:.3f} x "
                             f"{spec.height * res:.3f} m)")

        # Drop rules (REP 117), then the clearing length of every kept beam.
        n_beams = int(rng.size)
        dropped: dict[str, int] = {}
        if not (rng >= min_range).all():  # some reading NaN, negative or short (else keep all)
            with np.errstate(invalid="ignore"):
                nan = np.isnan(rng)
                neg = ~nan & (rng < 0)
                short = ~nan & ~neg & (rng < min_range)
            keep = ~(nan | neg | short)
            dropped = {k: int(v.sum()) for k, v in
                       (("nan", nan), ("negative", neg), ("below_min_range", short)) if v.any()}
            ang, rng = ang[keep], rng[keep]
        is_hit = rng < max_range  # +inf and >= max_range: no return, clear only
        length = np.where(is_hit, rng, max_range) / res  # [cells]
        theta = ang + (yaw - spec.origin[2])
        cos_t, sin_t = np.cos(theta), np.sin(theta)
        du, dv = cos_t * length, sin_t * length
        ends = _kernels.beam_ends(su, sv, du, dv, spec.width, spec.height) if fast else None
        if ends is not None:
            t_exit, eu, ev = ends
        else:
            t_exit = exit_parameter(np.array([[su, sv]]), np.column_stack([du, dv]),
                                    spec.width, spec.height)
            scale = np.minimum(t_exit, 1.0)
            eu = su + du * scale
            ev = sv + dv * scale
        cut = t_exit < 1.0
        is_hit &= ~cut
        n_out = int(cut.sum())
        if n_out:
            log.debug("%d beams cut at the grid's edge", n_out)

        # Work in the scan's window so the cost does not grow with the map.
        u_lo = int(math.floor(min(su, eu.min(initial=su))))
        v_lo = int(math.floor(min(sv, ev.min(initial=sv))))
        u_hi = min(int(math.floor(max(su, eu.max(initial=su)))), spec.width - 1)
        v_hi = min(int(math.floor(max(sv, ev.max(initial=sv)))), spec.height - 1)
        u_lo, v_lo = max(u_lo, 0), max(v_lo, 0)
        ww, wh = u_hi - u_lo + 1, v_hi - v_lo + 1
        lu0, lv0 = su - u_lo, sv - v_lo
        leu = np.clip(eu - u_lo, 0.0, np.nextafter(ww, 0))
        lev = np.clip(ev - v_lo, 0.0, np.nextafter(wh, 0))
        end_local = lev.astype(np.int64) * ww + leu.astype(np.int64)
        hit_local = end_local[is_hit]
        free_mask = np.zeros(ww * wh, dtype=bool)
        # Near the sensor a dense scan crosses every cell: fill that disc at once and cast the
        # beams from its rim only (exactly the same cells, see _near_disc).
        su0, sv0 = np.full(leu.size, lu0), np.full(lev.size, lv0)
        widest, spacing = _angle_gaps(theta, fast)  # [rad]
        rho = _near_disc(theta, lu0, lv0, leu, lev, widest) if self.near_fill else 0.0
        if rho > 0:
            _kernels.fill_disc(free_mask.reshape(wh, ww), lu0, lv0, rho, fast)
            lens = np.hypot(leu - lu0, lev - lv0)
            su0 = lu0 + (leu - lu0) * (rho / lens)
            sv0 = lv0 + (lev - lv0) * (rho / lens)
        free_2d = free_mask.reshape(wh, ww)
        mark = _kernels.mark_free_cells if fast else mark_free_cells
        for c in range(0, leu.size, _RAY_CHUNK):
            sl = slice(c, c + _RAY_CHUNK)
            mark(free_2d, su0[sl], sv0[sl], leu[sl], lev[sl])
        if n_out:  # a beam cut at the edge goes on beyond it: its last cell in the grid is free
            free_mask[end_local[cut & ~is_hit]] = True
        free_mask[hit_local] = False  # occupied wins
        hit_l = sorted_unique(hit_local)   # the hit cells (a cell several beams end in once)
        hit_g = (hit_l // ww + v_lo) * spec.width + (hit_l % ww + u_lo)

        # "Seen through before": where the cells just beyond a beam's end are not confidently
        # free (unknown, or a solid's inside), the return is a surface newly seen, not motion.
        # A cell with any such beam is no motion candidate.
        not_through = np.zeros(0, dtype=np.int64)
        if self.dynamic.behind > 0 and is_hit.any():
            ch, sh = cos_t[is_hit], sin_t[is_hit]
            ls, obs = self._ls, self._observed
            l_free = logit(self.dynamic.free_confidence)
            bad = _kernels.not_seen_through(eu[is_hit], ev[is_hit], ch, sh, ls, obs,
                                            self.dynamic.behind, l_free) \
                if fast else None
            if bad is None:
                bad = np.zeros(int(is_hit.sum()), dtype=bool)
                for k in range(1, self.dynamic.behind + 1):
                    bu = np.clip((eu[is_hit] + k * ch).astype(np.int64), 0, spec.width - 1)
                    bv = np.clip((ev[is_hit] + k * sh).astype(np.int64), 0, spec.height - 1)
                    bad |= ~obs[bv, bu] | (ls[bv, bu] > l_free)
            not_through_mask = np.zeros(ww * wh, dtype=bool)
            not_through_mask[hit_local[bad]] = True
            not_through = not_through_mask[hit_l]
        # Where the beams are farther apart than a cell, the cells between them stay unknown
        # however long the sensor looks: there an unknown neighbour is no sign of an unseen
        # surface. ``spacing`` [rad] is the scan's typical angle between neighbouring beams.
        hit_range = np.hypot(hit_l % ww + 0.5 - lu0, hit_l // ww + 0.5 - lv0)  # [cells]
        moving_hit = self._classify_hits(hit_g, not_through, hit_range * spacing <= 1.0)
        window = (slice(v_lo, v_lo + wh), slice(u_lo, u_lo + ww))
        self._apply(window, free_mask.reshape(wh, ww), hit_l[~moving_hit], hit_l[moving_hit],
                    hit_g[moving_hit])
        moving_g = hit_g[moving_hit]
        observations, reported = group_moving_cells(self.spec, self.dynamic, moving_g, t, (x, y),
                                                    hit_range[moving_hit] * spacing,
                                                    fast, sensor_g)
        self.n_scans += 1
        self._version += 1
        n_cut_hits = int((rng < max_range)[cut].sum()) if n_out else 0
        if n_cut_hits:
            dropped["hit_beyond_grid_edge"] = n_cut_hits
        up = ScanUpdate(t, n_beams, hit_g, _WindowCells(free_mask, v_lo, u_lo, ww,
                                                                spec.width),
                        reported, observations, dropped)
        self.last_update = up
        return up

    def _classify_hits(self, hit_g: np.ndarray, not_through: np.ndarray,
                       dense: np.ndarray | None = None) -> np.ndarray:
        """Which hit cells are evidence of motion (see the module docstring).

        ``dense`` (bool per hit cell): the scan's beams are at most a cell apart there, so an
        unknown neighbour could have been seen (default: everywhere)."""
        if hit_g.size == 0:
            return np.zeros(0, dtype=bool)
        dm, sm = self.dynamic, self.sensor
        ls = self._ls.ravel()
        ld = self._ld.ravel()
        obs = self._observed.ravel()
        l_s = ls[hit_g]
        confident_free = obs[hit_g] & (l_s <= logit(dm.free_confidence))
        if not_through.size:
            confident_free &= ~not_through
        m = dm.static_margin
        fast = _kernels.neighbourhood(hit_g, self._ls, self._observed, m) \
            if m > 0 and self._fast else None
        if fast is not None:
            neigh, seen = fast
        elif m > 0:
            W, H = self.spec.width, self.spec.height
            iy, ix = hit_g // W, hit_g % W
            neigh = np.full(hit_g.size, -np.inf, dtype=np.float32)
            seen = np.ones(hit_g.size, dtype=bool)
            cols = [np.clip(ix + dx, 0, W - 1) for dx in range(-m, m + 1)]
            for dy in range(-m, m + 1):
                yy = np.clip(iy + dy, 0, H - 1) * W
                for col in cols:
                    nb = yy + col
                    neigh = np.maximum(neigh, ls[nb])
                    seen &= obs[nb]
        if m > 0:
            # No static obstacle next to it, and no unknown cell either: a surface at the edge of
            # the known region (first seen after grazing rays cleared its cells) is not motion.
            # Unknown cells count only where the beams are dense enough to have seen them.
            if dense is not None:
                seen |= ~dense
            confident_free &= (neigh <= logit(sm.occupied_threshold)) & seen
        still_moving = (ld[hit_g] > 0.0) & (l_s <= logit(sm.occupied_threshold))
        return confident_free | still_moving

    def _apply(self, window, free_w: np.ndarray, static_l: np.ndarray, moving_l: np.ndarray,
               moving_g: np.ndarray) -> None:
        """Update both layers inside the scan's window: dense arithmetic on the window (cheaper
        than scattering ~1e5 free cells), the values stay within their clamping bounds.

        A motion hit says nothing about what is static there: it does not make a cell observed,
        and its ``absorb`` share reaches the static layer only where the cell was observed."""
        sm, dm = self.sensor, self.dynamic
        f32 = np.float32
        ls = self._ls[window]
        ld = self._ld[window]
        if self._fast:
            consts = np.array([sm.l_miss, logit(dm.p_miss), sm.l_hit, logit(dm.p_static_hit),
                               logit(dm.p_moving_hit), sm.l_min, sm.l_max, logit(dm.p_min),
                               logit(dm.p_max), 0.0, dm.absorb * sm.l_hit], dtype=f32)
            if _kernels.apply_update(self._ls, self._ld, self._observed, window, free_w,
                                     static_l, moving_l, consts):
                return
        # bool times a float32 scalar: one pass, the same values as a cast then a multiply.
        delta_s = np.multiply(free_w, f32(sm.l_miss), dtype=f32)
        delta_d = np.multiply(free_w, f32(logit(dm.p_miss)), dtype=f32)
        ds, dd = delta_s.ravel(), delta_d.ravel()
        ds[static_l] = sm.l_hit
        dd[static_l] = logit(dm.p_static_hit)
        ds[moving_l] = dm.absorb * sm.l_hit * self._observed.ravel()[moving_g]
        dd[moving_l] = logit(dm.p_moving_hit)
        ls += delta_s
        np.clip(ls, f32(sm.l_min), f32(sm.l_max), out=ls)
        ld += delta_d
        np.clip(ld, f32(logit(dm.p_min)), f32(logit(dm.p_max)), out=ld)
        obs = self._observed[window]
        obs |= free_w
        ww = free_w.shape[1]
        obs[static_l // ww, static_l % ww] = True  # the hits that are not motion

    def mark_observations(self, observations, *, p_moving: float | None = None) -> np.ndarray:
        """Mark moving objects seen by another sensor (e.g. perception) in the dynamic layer.

        Every cell whose centre lies within ``size / 2`` of an observation's position gets the
        evidence of a motion hit, so the next scans treat hits there as motion even where the
        static layer is not yet confident. The static layer is not changed. Returns the ids of
        the cells marked.
        """
        dm = self.dynamic
        l_add = logit(check_probability("p_moving", p_moving) if p_moving is not None else dm.p_moving_hit)
        ids = []
        spec = self.spec
        for o in observations:
            if not isinstance(o, Observation):
                raise TypeError(f"expected cpad.Observation, got {type(o).__name__}")
            r = max(o.size / 2.0, spec.resolution / 2.0)
            n = int(math.ceil(r / spec.resolution)) + 1
            c = spec.world_to_cell([o.position])[0]
            gx, gy = np.meshgrid(np.arange(c[0] - n, c[0] + n + 1), np.arange(c[1] - n, c[1] + n + 1))
            cells = np.column_stack([gx.ravel(), gy.ravel()])
            cells = cells[spec.contains_cells(cells)]
            if cells.size == 0:
                continue
            centres = spec.cell_to_world(cells)
            near = np.hypot(*(centres - o.position).T) <= r
            ids.append(spec.flat_ids(cells[near]))
        if not ids:
            return np.zeros(0, dtype=np.int64)
        ids = np.unique(np.concatenate(ids))
        ld = self._ld.ravel()
        ld[ids] = np.clip(ld[ids] + l_add, logit(dm.p_min), logit(dm.p_max))
        self._version += 1
        return ids


def _near_disc(theta: np.ndarray, u0: float, v0: float, eu: np.ndarray, ev: np.ndarray,
               gap: float | None = None) -> float:
    """Radius [cells] of the disc around the sensor whose every cell the beams cross (0: none).

    A cell whose nearest point is closer than ``rho`` has its centre within ``rho + 1/sqrt(2)``
    and contains the disc of radius 1/2 around its centre, which subtends more than
    ``1 / d_centre`` radians; if that exceeds the widest gap between beam angles, some beam passes
    through the cell's inside, and it does so before its end when every beam is longer than
    ``rho + sqrt(2)``. So with ``rho = min(1 / gap - 1/sqrt(2), min_length - sqrt(2))`` the cells
    of the disc are exactly crossed, and casting each beam from distance ``rho`` on gives the same
    set as casting it from the sensor. Scans that leave gaps (a 270 degree field of view) get 0.
    ``gap``: the widest gap [rad] when already known (see :func:`_angle_gaps`).
    """
    if theta.size < 8:
        return 0.0
    if gap is None:
        gap = _angle_gaps(theta)[0]
    if gap <= 0:
        return 0.0
    lmin = float(np.min(np.hypot(eu - u0, ev - v0)))
    rho = min(1.0 / gap - 1.0 / math.sqrt(2.0), lmin - math.sqrt(2.0)) - 1e-6
    return rho if rho > 2.0 else 0.0


def _angle_gaps(theta: np.ndarray, compiled: bool = False) -> tuple[float, float]:
    """The widest gap between neighbouring beam directions and the typical one [rad].

    The typical gap is the angle the beams span (the full turn less the widest gap) over the
    number of gaps inside it: ``2 pi / N`` for N beams around a full circle, ``fov / (N - 1)``
    for a scanner of field of view ``fov``. (0, 0) for fewer than two beams.
    """
    if theta.size < 2:
        return 0.0, 0.0
    a = np.mod(theta, 2 * math.pi)
    widest = _kernels.widest_gap(a) if compiled else None
    if widest is None:
        a.sort()
        widest = max(float(np.max(np.diff(a))), 2 * math.pi - float(a[-1] - a[0]))
    return widest, (2 * math.pi - widest) / (theta.size - 1)


def _view(a: np.ndarray) -> np.ndarray:
    """A read-only view (the grid keeps writing to ``a``; callers only read)."""
    v = a.view()
    v.setflags(write=False)
    return v


def _check_pose(pose) -> tuple[float, float, float]:
    try:
        p = tuple(float(v) for v in pose)
    except (TypeError, ValueError):
        raise ValueError(f"pose must be (x, y, yaw), got {pose!r}") from None
    if len(p) != 3 or not all(math.isfinite(v) for v in p):
        raise ValueError(f"pose must be three finite numbers (x, y, yaw), got {pose!r}")
    return p
