"""The safety certificate: the trusted kernel of cpad (:func:`certify`).

Everything that calls a coordination feasible has passed this check: :func:`cpad.build` (and so
``replace_path``, ``add_obstacles``, :func:`cpad.plan_fleet`), :func:`cpad.from_timed_paths`,
:meth:`cpad.Coordination.from_dict` / ``from_json`` and the layouts the fleet distributes. It
reads only the coordination's paths, footprints, margin and stopping distances; its regions,
sections, hold points, convoys, trails and precedences are *claims*, each checked here against
the geometry; it imports nothing of the builder (:mod:`cpad.builder`, ``_conflicts``,
``_trails``, ``_orders``, ``_document``), and its geometry (:mod:`cpad._certify_geometry`) is its
own. A reviewer who trusts the arbiter to keep the claims (a section is granted only when no
other robot is inside its exclusive regions; a robot never passes an ungranted hold point, a
trail's bound or a follower's gap) needs to read this module and that one, nothing else.

The rules, each with its name (the ``skip`` switch names them; only the tests use it):

``conflicts`` — the conflict set. For every two robots (and a robot and a moving obstacle's
    band), every pair of path segments closer than ``r_i + r_j + margin`` (a grid broad phase,
    then the exact segment distance) is a *piece*: the exact arc-length intervals on both paths
    where the footprints come too close. Each piece must lie inside one claimed region of the
    pair (both intervals). A piece outside every region is uncovered (kind ``"uncovered"``).
    Starts and goals are no exception: a robot parked at s = 0 or s = L is on its path.
``sections`` — an exclusive region (neither trailed nor shared) is kept by the arbiter: on each
    robot's path its interval lies in the span of a section of that robot that lists it, and
    the section's hold point lies at least the stopping distance before the span (or at s = 0,
    where the robot has not moved). So a robot is inside the region only with the section
    granted, and the arbiter grants it only while the other is outside. ``"section"``.
``holds`` — a hold point lies in no exclusive region of its robot that the robot does not own
    while it waits there (a region of an earlier section still owned). ``"hold"``.
``starts`` — a robot whose start lies in an exclusive region's interval owns that region from
    the start (``initial_owner``, or ``initial_convoy`` for a convoy lined up); two robots
    starting in one exclusive region cannot both. ``"start"``.
``trails`` — a piece in a trailed region is covered by a trail of the pair when, for every row
    ``k`` of its table, the leader anywhere in ``(leader_s[k-1], leader_s[k]]`` and the robot
    anywhere at or below ``bound[k]`` (and the leader past the last row with the robot
    anywhere) keep the footprints ``r_i + r_j + margin`` apart: the exact distance between the
    two sub-segments, for every row that meets the piece. The table is never trusted. ``"trail"``.
``follow`` — a piece in a shared same-direction region (a convoy, or ``follow`` on) is covered
    when the follower, kept at most ``proj(leader) - r_l - r_f - gap`` along its path (the
    arbiter's rule, with the runtime's own projection), never touches the leader (``r_l + r_f``
    apart: inside a shared region the claimed gap stands for the margin), either robot
    leading where the claims let it: the rule is turned into a trail table sampled every 1 cm
    of the leader's progress, with 1 cm slack on the bound, and checked as trails are.
    ``"follow"``.
``map`` — with a ``map``, every path's footprint clears its obstacles. ``"map"``.
``liveness`` — the claims' waits recomputed as gates "robot r goes no further than p until
    robot o has passed q" (hard and forced precedences at the hold point of the section that
    waits; every row of every trail; a start owned until its owner leaves it), and their least
    fixed point from the starts: every robot must reach its goal (kind ``"stuck"``; this is the
    event graph's cycle check with exact positions). A goal parked inside an exclusive region
    needs the other robot ordered before it there (``"goal"``); a plan-ordered step, whose robot
    waits owning regions, needs every region it owns while waiting ordered (``"step"``).

A coordination that fails is, for :func:`cpad.build` and :func:`cpad.plan_fleet`, reported
infeasible with one blocking :class:`~cpad.types.Problem` (kind ``uncertified``) per uncovered
conflict, naming the robots and the place: the user sees it where every other reason a plan
cannot run is (``coordination.problems``), and replanning can act on it. A document or a
fleet layout that claims to be feasible and fails is refused with an error naming the conflict.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from . import _certify_geometry as G
from ._certify_liveness import check_liveness
from .errors import InputError
from .types import Problem, ProblemKind, RegionKind

__all__ = ["certify", "Certificate", "Conflict", "RULES", "CertificateError", "check_on_map"]

RULES = frozenset({"conflicts", "sections", "holds", "starts", "trails", "follow", "map",
                   "liveness"})
TOL = 1e-6          # [m] slack on arc lengths and distances (float noise, not geometry)
FOLLOW_STEP = 0.01  # [m] the follow rule's sampling of the leader's progress (and slack)


_FIELD = {"uncovered": "regions", "trail": "trails", "follow": "convoys", "section": "sections",
          "hold": "sections", "start": "initial_owner", "map": "robots", "goal": "forced",
          "stuck": "hard/forced/trails", "step": "sections", "claim": "hard"}


class CertificateError(InputError):
    """A coordination that claims to be feasible and that :func:`certify` cannot prove safe."""


@dataclass(frozen=True)
class Conflict:
    """One thing the certificate could not prove: ``kind`` (the rule's word, module doc),
    the robots, their arc-length intervals [m] (None where not a stretch), the point (x, y)
    [m] and a sentence."""

    kind: str
    robots: tuple
    intervals: tuple
    where: tuple[float, float] | None
    message: str

    @property
    def field(self) -> str:
        """The part of a coordination (document) whose claim fails."""
        return _FIELD.get(self.kind, "regions")

    def to_problem(self) -> Problem:
        return Problem(ProblemKind.UNCERTIFIED, self.robots, None, self.where,
                       f"uncertified ({self.kind}): {self.message}", blocking=True)


@dataclass
class Certificate:
    """What :func:`certify` found: ``ok`` when nothing is left uncovered."""

    conflicts: list[Conflict] = field(default_factory=list)
    pieces: int = 0
    cpu_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.conflicts

    def __bool__(self) -> bool:
        return self.ok

    def problems(self) -> list[Problem]:
        return [c.to_problem() for c in self.conflicts]

    def why(self) -> str:
        return "; ".join(f"{c.field}: {c.message}" for c in self.conflicts[:5]) + (
            f" (and {len(self.conflicts) - 5} more)" if len(self.conflicts) > 5 else "")


def certify(coordination: Any, *, map: Any = None, robots: Iterable | None = None,
            skip: frozenset = frozenset()) -> Certificate:
    """Prove ``coordination`` safe and live from its geometry (module docstring), or name
    what is not. ``robots``: only conflicts involving these robots (a run-time change of their
    paths; the liveness rule always looks at every robot). ``skip``: rule names not checked
    (for the tests that show each rule is necessary)."""
    t0 = time.process_time()
    bad = set(skip) - RULES
    if bad:
        raise InputError(f"certify: unknown rules {sorted(bad)}")
    paused = gc.isenabled()
    gc.disable()  # it allocates many small rows at once: no cycle collections among them
    try:
        k = _Kernel(coordination, frozenset(skip))
        if "conflicts" not in skip:
            k.check_pieces(None if robots is None else set(robots))
        k.check_regions()
        if map is not None and "map" not in skip:
            k.check_map(map)
        if "liveness" not in skip:
            check_liveness(k)
    finally:
        if paused:
            gc.enable()
    return Certificate(k.out, k.n_pieces, time.process_time() - t0)


def check_on_map(map: Any, paths: dict, radii: dict, what: str = "paths") -> None:
    """Raise :class:`CertificateError` naming the first robot whose path's footprint (radius
    ``radii[r]``) touches an obstacle of ``map`` (the ``map`` rule alone, for paths given by a
    user before anything is built)."""
    seg = G.segment_table([np.asarray(paths[r], dtype=float) for r in paths],
                          [float(radii[r]) for r in paths])
    bad = np.flatnonzero(G.map_faults(map, seg.p0, seg.p1, seg.radius))
    if bad.size:
        k = int(bad[0])
        r = list(paths)[int(seg.owner[k])]
        at = (seg.p0[k] + seg.p1[k]) / 2
        raise CertificateError(
            f"{what}[{r!r}]: the footprint (radius {seg.radius[k]:g} m) on [{seg.s0[k]:.3f}, "
            f"{seg.s0[k] + seg.length[k]:.3f}] m of the path touches an obstacle of the map near "
            f"({at[0]:.3f}, {at[1]:.3f})")


class _Kernel:
    def __init__(self, c: Any, skip: frozenset) -> None:
        self.c, self.skip, self.out, self.n_pieces = c, skip, [], 0
        self.robots = list(c.paths)
        self.owners = self.robots + list(c.obstacles)
        self.index = {o: i for i, o in enumerate(self.owners)}
        self.pts = [c.paths[r].points for r in self.robots] + [op.path.points
                                                              for op in c.obstacles.values()]
        self.arc = [c.paths[r].s for r in self.robots] + [op.path.s for op in c.obstacles.values()]
        self.radius = [c.footprints[r].radius for r in self.robots] + [
            op.radius for op in c.obstacles.values()]
        self.length = {o: float(a[-1]) for o, a in zip(self.owners, self.arc)}
        self.regions = {g.id: g for g in c.regions}
        self.trailed = {t.region for t in c.trails}
        self.sections = {r: list(c.sections.get(r, [])) for r in self.robots}
        self.sec_of: dict = {}   # (region, robot) -> its section (the first that lists it)
        srows = []               # region, robot, span lo, hi, hold, place on the robot's list
        for ri, r in enumerate(self.robots):
            for k, sec in enumerate(self.sections[r]):
                for rid in sec.regions:
                    self.sec_of.setdefault((rid, r), sec)
                    srows.append((rid, ri, sec.span.lo, sec.span.hi, sec.hold_s, k))
        self.precs = [*c.hard, *c.forced]
        self._tables(np.array(srows, dtype=float).reshape(-1, 6))

    def _tables(self, S: np.ndarray) -> None:
        """Every region once, as rows (vectorised): ``pair_rows`` of its pair (pair key, lo,
        hi on the lower-index owner, lo, hi on the other, id, exclusive?) and ``side_rows`` of
        each robot side that is not trailed (robot, lo, hi, stopping distance, its section's
        span lo, hi, hold, the section's place on the robot's list, id)."""
        c, n, nr = self.c, len(self.owners), len(self.robots)
        regs = [g for g in c.regions if g.a in self.index and g.b in self.index]
        ia = np.array([self.index[g.a] for g in regs], dtype=np.int64)
        ib = np.array([self.index[g.b] for g in regs], dtype=np.int64)
        iv = np.array([(g.on_a.lo, g.on_a.hi, g.on_b.lo, g.on_b.hi) for g in regs],
                      dtype=float).reshape(-1, 4)
        rid = np.array([g.id for g in regs], dtype=np.int64)
        trailed = np.isin(rid, list(self.trailed))
        shared = np.array([self.shared(g) for g in regs] if (c.follow or c.convoys) else
                          np.zeros(len(regs), bool), dtype=bool)
        swap = ia > ib
        A = np.where(swap[:, None], iv[:, 2:], iv[:, :2])
        B = np.where(swap[:, None], iv[:, :2], iv[:, 2:])
        self.pair_rows = np.column_stack([np.minimum(ia, ib) * n + np.maximum(ia, ib), A, B,
                                          rid, ~(trailed | shared)]).astype(float)
        # robot sides, each joined to its section (the first of its robot that lists it)
        side_g = np.concatenate([np.arange(len(regs)), np.arange(len(regs))])
        side_r = np.concatenate([ia, ib])
        side_iv = np.concatenate([iv[:, :2], iv[:, 2:]])
        keep = (side_r < nr) & ~trailed[side_g]
        side_g, side_r, side_iv = side_g[keep], side_r[keep], side_iv[keep]
        key = rid[side_g] * (nr + 1) + side_r
        sec = np.full((len(key), 4), np.nan)
        sec[:, 3] = np.inf
        if len(S):
            skey = S[:, 0].astype(np.int64) * (nr + 1) + S[:, 1].astype(np.int64)
            order = np.lexsort((S[:, 5], skey))                 # first place first
            skey, S = skey[order], S[order]
            at = np.searchsorted(skey, key, "left")
            found = (at < len(skey)) & (skey[np.minimum(at, len(skey) - 1)] == key)
            sec[found] = S[at[found]][:, 2:6]
        sd = np.array([c.stopping_distance[r] for r in self.robots] + [0.0])[side_r]
        self.side_rows = np.column_stack([side_r, side_iv, sd, sec, rid[side_g]])
        self.side_of = [(regs[g], self.robots[r]) for g, r in zip(side_g.tolist(),
                                                                   side_r.tolist())]
        self.starts: dict = {}
        obstacle = np.array([g.obstacle for g in regs], dtype=bool)
        for k in np.flatnonzero((side_iv[:, 0] <= TOL) & ~obstacle[side_g]).tolist():
            g, r = self.side_of[k]
            self.starts.setdefault(g.id, []).append(r)

    def flag(self, kind: str, robots: tuple, intervals: tuple, where, message: str) -> None:
        self.out.append(Conflict(kind, tuple(robots), tuple(intervals), where, message))

    def where(self, owner, s: float) -> tuple[float, float]:
        i = self.index[owner]
        return G.point_at(self.pts[i], self.arc[i], s)

    def shared(self, g) -> bool:
        """A region both may be inside at once, one following the other (a convoy's, or any
        same-direction region with ``follow`` on)."""
        if g.kind is not RegionKind.SAME_DIRECTION or g.obstacle or g.id in self.trailed:
            return False
        return self.c.follow or any({v.leader, v.follower} == {g.a, g.b} for v in self.c.convoys)

    # -- the conflict set ------------------------------------------------------------------
    def check_pieces(self, only: set | None) -> None:
        seg = G.segment_table(self.pts, self.radius)
        pad = seg.radius + self.c.margin / 2 + TOL
        lo = np.minimum(seg.p0, seg.p1) - pad[:, None]
        hi = np.maximum(seg.p0, seg.p1) + pad[:, None]
        i, j = G.candidate_pairs(seg.owner, lo, hi)
        oi, oj = seg.owner[i], seg.owner[j]
        n_rob = len(self.robots)
        keep = (oi != oj) & ((oi < n_rob) | (oj < n_rob))
        if only is not None:
            mine = np.isin(np.arange(len(self.owners)), [self.index[r] for r in only])
            keep &= mine[oi] | mine[oj]
        i, j = i[keep], j[keep]
        flip = seg.owner[i] > seg.owner[j]           # region.a is the lower index
        i, j = np.where(flip, j, i), np.where(flip, i, j)
        # the exact stretch of each segment closer than R to the other (empty: no piece; the
        # segments are closer than R exactly when it is not)
        R = seg.radius[i] + seg.radius[j] + self.c.margin - TOL
        ulo, uhi = G.near_span(seg.p0[i], seg.unit[i], seg.length[i], seg.p0[j], seg.p1[j], R)
        real = ~np.isnan(ulo)
        i, j, R, ulo, uhi = i[real], j[real], R[real], ulo[real], uhi[real]
        vlo, vhi = G.near_span(seg.p0[j], seg.unit[j], seg.length[j], seg.p0[i], seg.p1[i], R)
        real = ~np.isnan(vlo)
        i, j, R = i[real], j[real], R[real] + TOL
        box = np.stack([ulo[real] + seg.s0[i], uhi[real] + seg.s0[i],
                        vlo[real] + seg.s0[j], vhi[real] + seg.s0[j]], axis=1)
        self.n_pieces = len(i)
        self.seg = seg
        pair = seg.owner[i] * len(self.owners) + seg.owner[j]
        p, _ = self._match(pair, box, self._region_rows(exclusive=True))
        covered = np.zeros(len(i), dtype=bool)
        covered[p] = True
        todo = np.flatnonzero(~covered)
        # the rest: pieces in trailed or shared regions, each checked against the tables
        p, rid = self._match(pair[todo], box[todo], self._region_rows(exclusive=False))
        p = todo[p]
        loose = set(todo.tolist()) - set(p.tolist())
        order = np.argsort(rid, kind="stable")
        p, rid = p[order], rid[order]
        tables = []
        for t in self.c.trails if "trails" not in self.skip else ():
            tables.append((t.leader, t.robot, t.leader_s, t.bound, None, t.region))
        met = set(rid.tolist())
        for g in self.c.regions:
            if "follow" not in self.skip and g.id in met and self.shared(g):
                tables += [(*x, g.id) for x in self._follow_tables(g)]
        skipped = [g.id for g in self.c.regions if (g.id in self.trailed and "trails" in
                                                    self.skip) or (self.shared(g) and
                                                                   "follow" in self.skip)]
        cleared = set(p[np.isin(rid, skipped)].tolist())
        cleared |= self._clear_of(p, rid, tables, i, j, box, R)
        left = sorted(set(todo.tolist()) - cleared)
        self._report(left, i, j, box, loose)

    def _region_rows(self, exclusive: bool) -> np.ndarray:
        """The pair rows of the exclusive regions, or of the others (trailed, shared)."""
        rows = self.pair_rows
        return rows[(rows[:, 6] == 1) == exclusive, :6]

    @staticmethod
    def _match(pair: np.ndarray, box: np.ndarray, reg: np.ndarray):
        """(piece, region id) for every piece inside a region of its pair (vectorised)."""
        if not len(reg) or not len(pair):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        reg = reg[np.argsort(reg[:, 0], kind="stable")]
        key = reg[:, 0].astype(np.int64)
        first, last = np.searchsorted(key, pair, "left"), np.searchsorted(key, pair, "right")
        n = last - first
        p = np.repeat(np.arange(len(pair)), n)
        r = np.repeat(first, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
        b, q = box[p], reg[r]
        inside = ((q[:, 1] <= b[:, 0] + TOL) & (b[:, 1] <= q[:, 2] + TOL)
                  & (q[:, 3] <= b[:, 2] + TOL) & (b[:, 3] <= q[:, 4] + TOL))
        return p[inside], q[inside, 5].astype(np.int64)

    def _clear_of(self, p, rid, tables, i, j, box, R) -> set:
        """The pieces some table keeps clear: ``p`` (with their regions ``rid``) against every
        table of their region (leader, bounded robot, leader_s, bound, clearance or None,
        region). For each table row that meets a piece (the leader in ``(leader_s[k-1],
        leader_s[k]]``, the robot at most ``bound[k]``; a last free row), the exact distance
        of the two sub-segments must be at least the clearance. Vectorised over every
        (piece, table, row) at once."""
        seg, nt = self.seg, len(tables)
        ok_t = [k for k, x in enumerate(tables) if x[0] in self.index and x[1] in self.index]
        if not ok_t or not len(p):
            return set()
        T = np.array(ok_t)
        t_reg = np.array([tables[k][5] for k in ok_t])
        srt = np.argsort(t_reg, kind="stable")
        T, t_reg = T[srt], t_reg[srt]
        lo, hi = np.searchsorted(t_reg, rid, "left"), np.searchsorted(t_reg, rid, "right")
        n = hi - lo
        ps = np.repeat(p, n)
        t = T[np.repeat(lo, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))]
        lead = np.array([self.index[x[0]] for x in tables] + [-1])[t]
        fol = np.array([self.index[x[1]] for x in tables] + [-1])[t]
        oi, oj = seg.owner[i[ps]], seg.owner[j[ps]]
        a_lead = oi == lead
        mine = np.where(a_lead, oj == fol, (oj == lead) & (oi == fol))
        ps, t, a_lead = ps[mine], t[mine], a_lead[mine]
        tried = ps * (nt + 1) + t
        ulo = np.where(a_lead, box[ps, 0], box[ps, 2])
        uhi = np.where(a_lead, box[ps, 1], box[ps, 3])
        vlo = np.where(a_lead, box[ps, 2], box[ps, 0])
        vhi = np.where(a_lead, box[ps, 3], box[ps, 1])
        # every table's rows, flat: leader_s (with -inf before and +inf after), bound (>= 0,
        # +inf for the free row past the last)
        ls_of = [np.asarray(x[2], dtype=float) for x in tables]
        m = np.array([len(x) for x in ls_of])
        edges = np.concatenate([np.concatenate([[-np.inf], x, [np.inf]]) for x in ls_of])
        e_off = np.concatenate([[0], np.cumsum(m + 2)])[:-1]
        bnd = np.concatenate([np.concatenate([np.maximum(np.asarray(x[3], dtype=float), 0.0),
                                              [np.inf]]) for x in tables])
        b_off = np.concatenate([[0], np.cumsum(m + 1)])[:-1]
        t_of_row = np.repeat(np.arange(nt), m)
        ls_flat = np.concatenate(ls_of)
        # the rows that meet the piece: the leader's (prev, cur] meets its stretch (the
        # runtime reads a row up to 1e-9 past its leader_s) and the bound reaches the robot's
        # stretch (bounds do not decrease; a bound is kept exactly, and footprints exactly R
        # apart do not conflict: safe tables may be tight)
        k01 = _grouped_searchsorted(t_of_row, ls_flat, np.concatenate([t, t]),
                                    np.concatenate([ulo - 2e-9, uhi + 2e-9]))
        k0 = np.maximum(k01[:len(t)],
                        _grouped_searchsorted(np.repeat(np.arange(nt), m + 1), bnd, t, vlo))
        k1 = k01[len(t):]
        n = np.maximum(k1 - k0 + 1, 0)
        q = np.repeat(np.arange(len(ps)), n)
        k = np.repeat(k0, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
        ps, a_lead, t = ps[q], a_lead[q], t[q]
        e0, e1, bk = edges[e_off[t] + k], edges[e_off[t] + k + 1], bnd[b_off[t] + k]
        clear = np.array([np.nan if x[4] is None else x[4] for x in tables])[t]
        li, fi = np.where(a_lead, i[ps], j[ps]), np.where(a_lead, j[ps], i[ps])
        u0, u1 = np.maximum(ulo[q], e0 - 2e-9), np.minimum(uhi[q], e1 + 2e-9)
        v0, v1 = vlo[q], np.minimum(vhi[q], bk)

        def at(s_idx, s):
            x = np.clip(s - seg.s0[s_idx], 0.0, seg.length[s_idx])
            return seg.p0[s_idx] + seg.unit[s_idx] * x[:, None]

        dist = G.segment_distance(at(li, u0), at(li, u1), at(fi, v0), at(fi, v1))
        need = np.where(np.isnan(clear), R[ps], clear)
        hit = (u0 <= u1) & (v0 <= v1) & (dist < need - TOL)
        bad = set((ps * (nt + 1) + t)[hit].tolist())
        # a piece is cleared by a table none of whose rows it hits
        return {int(x) // (nt + 1) for x in np.unique(tried).tolist() if x not in bad}

    def _follow_tables(self, g) -> list:
        """The follow rule of a shared region as trail tables, one per (leader, follower)
        the claims allow (a convoy's own order; with ``follow``, either)."""
        c, out = self.c, []
        cv = [v for v in c.convoys if {v.leader, v.follower} == {g.a, g.b}]
        orders = [(v.leader, v.follower, v.gap) for v in cv] or (
            [(g.a, g.b, c.follow_gap + c.stopping_distance[g.b]),
             (g.b, g.a, c.follow_gap + c.stopping_distance[g.a])] if c.follow else [])
        for lead, fol, gap in orders:
            lo, hi = g.interval(lead).lo, g.interval(lead).hi
            lo_f, hi_f = g.interval(fol).lo, g.interval(fol).hi
            rr = c.footprints[lead].radius + c.footprints[fol].radius
            R = rr + c.margin
            n = max(2, int(math.ceil((hi - lo) / FOLLOW_STEP)) + 1)
            us = np.linspace(lo, hi, n)
            pl, pf = c.paths[lead], c.paths[fol]
            smin, smax = max(0.0, lo_f - R), min(pf.length, hi_f + R)
            v = np.array([pf.project(pl.point_at(float(u)), s_min=smin, s_max=smax) for u in us])
            run = np.maximum.accumulate(v - rr - gap) + FOLLOW_STEP
            bound = np.maximum(run, np.concatenate([[run[0]], run[:-1]]))
            # before the leader is inside, the follower is not let in: at its hold point
            hold = self.sec_of.get((g.id, fol))
            h = hold.hold_s if hold is not None else 0.0
            ls = np.concatenate([[lo - TOL], us[1:]])
            bd = np.concatenate([[h], bound[1:]])
            if hi >= pl.length - TOL:  # a leader parked at its goal still counts
                ls, bd = np.append(ls, pl.length + 1.0), np.append(bd, bd[-1])
            out.append((lead, fol, ls, np.maximum.accumulate(bd), rr))
        return out

    def _report(self, left, i, j, box, loose) -> None:
        seg, groups = self.seg, {}
        for p in left:
            a, b = self.owners[seg.owner[i[p]]], self.owners[seg.owner[j[p]]]
            groups.setdefault((a, b), []).append(p)
        for (a, b), ps in groups.items():
            ps.sort(key=lambda p: box[p, 0])
            runs, cur = [], [ps[0]]
            for p in ps[1:]:  # pieces that overlap in both intervals go together
                hi_u = max(box[q, 1] for q in cur)
                lo_v, hi_v = min(box[q, 2] for q in cur), max(box[q, 3] for q in cur)
                if box[p, 0] <= hi_u + TOL and box[p, 2] <= hi_v + TOL and box[p, 3] >= lo_v - TOL:
                    cur.append(p)
                else:
                    runs.append(cur)
                    cur = [p]
            runs.append(cur)
            for run in runs:
                u = (min(box[q, 0] for q in run), max(box[q, 1] for q in run))
                v = (min(box[q, 2] for q in run), max(box[q, 3] for q in run))
                in_region = not any(q in loose for q in run)
                kind = "uncovered" if not in_region else (
                    "trail" if any(g.id in self.trailed for g in self.c.regions
                                   if {g.a, g.b} == {a, b}) else "follow")
                at = self.where(a, (u[0] + u[1]) / 2)
                what = {"uncovered": "in no region", "trail": "not kept apart by the trail "
                        "table of their region", "follow": "not kept apart by the following "
                        "gap of their shared region"}[kind]
                self.flag(kind, (a, b), (u, v), at,
                          f"{a!r} on [{u[0]:.3f}, {u[1]:.3f}] m and {b!r} on [{v[0]:.3f}, "
                          f"{v[1]:.3f}] m come closer than their footprints and margin near "
                          f"({at[0]:.3f}, {at[1]:.3f}): {what}")

    # -- the claims of each region ---------------------------------------------------------
    def check_regions(self) -> None:
        c, sk = self.c, self.skip
        starts = self.starts
        if "sections" not in sk and len(self.side_rows):
            _, lo, hi, d, slo, shi, hold, _, _ = self.side_rows.T
            with np.errstate(invalid="ignore"):
                missing = np.isnan(slo)
                outside = ~missing & ~((slo <= lo + TOL) & (hi <= shi + TOL))
                short = ~missing & (hold > TOL) & (hold > slo - d + TOL)
            for k in np.flatnonzero(missing | outside | short).tolist():
                (g, r), iv = self.side_of[k], (lo[k], hi[k])
                sec = self.sec_of.get((g.id, r))
                if missing[k]:
                    self.flag("section", (r, g.other(r)), (iv,), self.where(r, iv[0]),
                              f"region {g.id} ({r!r} on [{iv[0]:.3f}, {iv[1]:.3f}] m) is in "
                              f"no critical section of {r!r}")
                    continue
                if outside[k]:
                    self.flag("section", (r,), (iv,), self.where(r, iv[0]),
                              f"region {g.id} on [{iv[0]:.3f}, {iv[1]:.3f}] m is not inside "
                              f"{r!r}'s section {sec.id} [{sec.span.lo:.3f}, "
                              f"{sec.span.hi:.3f}] m")
                if short[k]:
                    self.flag("section", (r,), (iv,), self.where(r, sec.hold_s),
                              f"{r!r}'s hold point at s={sec.hold_s:.3f} m is less than its "
                              f"stopping distance {d[k]:.3f} m before section {sec.id} "
                              f"(from s={sec.span.lo:.3f} m)")
        if "starts" not in sk:
            for rid, who in starts.items():
                g = self.regions[rid]
                own = [r for r in who if c.initial_owner.get(rid) == r
                       or c.initial_convoy.get(rid) == r]
                if len(own) < len(who) or (len(who) > 1 and not self.shared(g)):
                    r = who[0]
                    self.flag("start", (g.a, g.b), (g.interval(r),), self.where(r, 0.0),
                              f"{' and '.join(map(repr, who))} start{'' if len(who) > 1 else 's'}"
                              f" inside region {rid} without owning it from the start"
                              if len(who) == 1 or own else
                              f"{who[0]!r} and {who[1]!r} both start inside region {rid}")
        if "holds" not in sk:
            self._check_holds()

    def _check_holds(self) -> None:
        """Vectorised over (hold point, region of the same robot) rows."""
        rix = {r: k for k, r in enumerate(self.robots)}
        holds = [(rix[r], sec.hold_s, k, sec.id) for r, secs in self.sections.items()
                 for k, sec in enumerate(secs)]
        if not len(self.side_rows) or not holds:
            return
        R = self.side_rows[:, [0, 1, 2, 7, 8]]  # robot, lo, hi, owner's place, region id
        R = R[np.argsort(R[:, 0], kind="stable")]
        H = np.array(holds, dtype=float)
        first = np.searchsorted(R[:, 0], H[:, 0], "left")
        n = np.searchsorted(R[:, 0], H[:, 0], "right") - first
        h = np.repeat(np.arange(len(H)), n)
        q = np.repeat(first, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
        inside = (R[q, 1] + TOL < H[h, 1]) & (H[h, 1] < R[q, 2] - TOL)
        owned = R[q, 3] < H[h, 2]   # a region of an earlier section, still owned there
        for x, y in zip(h[inside & ~owned].tolist(), q[inside & ~owned].tolist()):
            r, g = self.robots[int(H[x, 0])], self.regions[int(R[y, 4])]
            hs, lo, hi = H[x, 1], R[y, 1], R[y, 2]
            self.flag("hold", (r, g.other(r)), ((lo, hi),), self.where(r, hs),
                      f"{r!r}'s hold point for section {int(H[x, 3])} at s={hs:.3f} m lies "
                      f"inside region {g.id} [{lo:.3f}, {hi:.3f}] m, which it does not own there")

    # -- the map ---------------------------------------------------------------------------
    def check_map(self, m: Any) -> None:
        seg = G.segment_table([self.c.paths[r].points for r in self.robots],
                              [self.c.footprints[r].radius for r in self.robots])
        bad = G.map_faults(m, seg.p0, seg.p1, seg.radius)
        seen = set()
        for k in np.flatnonzero(bad).tolist():
            r = self.robots[seg.owner[k]]
            if r in seen:
                continue
            seen.add(r)
            s = (float(seg.s0[k]), float(seg.s0[k] + seg.length[k]))
            at = tuple(float(x) for x in (seg.p0[k] + seg.p1[k]) / 2)
            self.flag("map", (r,), (s,), at,
                      f"{r!r}'s footprint (radius {seg.radius[k]:g} m) on [{s[0]:.3f}, "
                      f"{s[1]:.3f}] m of its path touches an obstacle of the map near "
                      f"({at[0]:.3f}, {at[1]:.3f})")


def _grouped_searchsorted(g_rows, v_rows, g_q, v_q) -> np.ndarray:
    """``np.searchsorted(rows of group g, v, "left")`` for every query (group ``g_q``, value
    ``v_q``) at once; the rows are grouped by ascending ``g_rows`` and sorted within a group."""
    keys_v = np.concatenate([v_rows, v_q])
    _, rank = np.unique(keys_v, return_inverse=True)   # values as exact integer ranks
    is_row = np.concatenate([np.ones(len(v_rows), bool), np.zeros(len(v_q), bool)])
    key = (np.concatenate([g_rows, g_q]).astype(np.int64) * (len(keys_v) + 1)
           + rank.reshape(-1)) * 2 + is_row            # a query before rows of equal value
    order = np.argsort(key, kind="stable")
    before = np.cumsum(is_row[order]) - is_row[order]  # rows before each position
    out = np.empty(len(v_q), dtype=np.int64)
    qpos = ~is_row[order]
    start = np.searchsorted(g_rows, g_q, "left")       # rows of the groups before
    out[order[qpos] - len(v_rows)] = before[qpos]
    return out - start
