"""LaCAM with PIBT: a fast, complete multi-agent path-finding solver on 4-connected grids.

LaCAM (Okumura, AAAI 2023, "LaCAM: Search-Based Algorithm for Quick Multi-Agent
Pathfinding") searches over *configurations* (one cell per agent). A high-level node holds a
configuration and a lazily grown tree of *constraints* ("agent i goes to cell u next", the
first d agents of the node's order at depth d); the other agents' next cells come from one step
of PIBT (Okumura et al. 2022, "Priority inheritance with backtracking for iterative multi-agent
path finding"). As the constraint tree can fix every agent's move, the search is complete: it
finds a solution when one exists, reports "no solution" when the configurations are exhausted.
The first solution is returned (nodes keep their parent: room for LaCAM*'s costs, rewiring).

Choices within the papers' freedom: PIBT ranks cells by distance to the goal, then free before
occupied now (5-12 % lower sum of costs at k = 100 on the MovingAI 32x32 maps), then at random;
PIBT's dynamic priorities (+1 per step off the goal, back to initial distance / cells on
arrival) give each node's order; a configuration reached again is searched on from its node.
PIBT has a swap move after Okumura (IJCAI 2023, "Improving LaCAM for Scalable Eventually
Optimal Multi-Agent Pathfinding"): an agent whose best cell holds one coming the other way in a
corridor with no branch ahead but one behind backs off and pulls the other into its cell (k =
100, 32x32: up to 4.5x fewer nodes, lower sums of costs; random-32-32-20 at k = 400 solved).
Priority inheritance runs on an explicit stack (a chain of pushes may be k long). Distances:
breadth-first from all goals at once by numpy frontier shifts on small problems (no scipy
import: ~25 ms at k = 100 on 32x32), scipy.sparse.csgraph on large ones.

Model: time steps of one move; each agent moves to a free 4-neighbour or waits; two agents may
not share a cell at a time step (vertex conflict) nor swap cells along one edge (swap conflict).
Cells are ``(x, y)`` = (column, row); ``free[y, x]`` is True where passable.

* :func:`solve` -- the solver, returning a :class:`MapfSolution` (an outcome, not an exception:
  ``solved=False`` with a ``reason`` on a time-out, an exhausted search or an unreachable goal);
* :func:`check` -- a vectorised plan checker (first conflict or illegal move, or None).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import limits
from ..errors import InputError
from .mapf_check import as_free as _as_free, check

__all__ = ["MapfSolution", "check", "solve"]

Cell = tuple[int, int]  # (x, y) = (column, row)

# Neighbour order east, south, west, north (x right, y down), as cpad.planning.movingai.
_MOVES: tuple[Cell, ...] = ((1, 0), (0, 1), (-1, 0), (0, -1))


@dataclass(frozen=True)
class MapfSolution:
    """The outcome of :func:`solve`.

    Attributes
    ----------
    paths
        One list of ``(x, y)`` cells per agent, all of length ``makespan + 1`` (index = time
        step [steps]); each agent ends on its goal. None when not solved.
    solved
        True when ``paths`` is a conflict-free plan to every goal.
    sum_of_costs
        Sum over agents of the time step [steps] from which the agent stays at its goal (0 when
        not solved).
    makespan
        Number of time steps of the plan [steps] (0 when not solved).
    cpu_s
        CPU time of the call (``time.process_time``) [s], distance fields included.
    expanded
        High-level search nodes created (distinct configurations reached).
    reason
        Empty when solved, else why not: "time limit", "no solution (...)",
        "unreachable goal for agent i ...".
    """

    paths: list[list[Cell]] | None
    solved: bool
    sum_of_costs: int
    makespan: int
    cpu_s: float
    expanded: int
    reason: str

    def __bool__(self) -> bool:  # truthy only for a solution (as OMPL's PlannerStatus)
        return self.solved


# ----------------------------------------------------------------------------------------------
# Input checking and the grid graph


def _as_cell(c: object, who: str) -> Cell:
    try:
        x, y = c  # type: ignore[misc]
    except (TypeError, ValueError):
        raise InputError(f"{who} must be an (x, y) pair of integers, got {c!r}") from None
    for v in (x, y):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise InputError(f"{who} must be an (x, y) pair of integers, got {c!r}")
    return int(x), int(y)


def _cells(free: np.ndarray, starts: Sequence, goals: Sequence) -> tuple[list[Cell], list[Cell]]:
    try:
        ns, ng = len(starts), len(goals)
    except TypeError:
        raise InputError("solve: starts and goals must be sequences of (x, y) cells") from None
    if ns != ng:
        raise InputError(f"solve: {ns} starts but {ng} goals (one of each per agent)")
    h, w = free.shape
    out: list[list[Cell]] = [[], []]
    for what, seq, cells in (("start", starts, out[0]), ("goal", goals, out[1])):
        seen: dict[Cell, int] = {}
        for i, c in enumerate(seq):
            cell = _as_cell(c, f"solve: agent {i}'s {what}")
            x, y = cell
            if not (0 <= x < w and 0 <= y < h):
                raise InputError(f"solve: agent {i}'s {what} {cell} is off the {w}x{h} map")
            if not free[y, x]:
                raise InputError(f"solve: agent {i}'s {what} {cell} is on a blocked cell")
            if cell in seen:
                raise InputError(f"solve: agent {i}'s {what} {cell} is also the {what} of "
                                 f"agent {seen[cell]}")
            seen[cell] = i
            cells.append(cell)
    return out[0], out[1]


def _graph(free: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    """Free cells numbered 0..V-1 in row-major order: (index of each grid cell or -1, flat grid
    index of each vertex, neighbour lists in the order east, south, west, north)."""
    h, w = free.shape
    flat = free.ravel()
    cell_of = np.full(h * w, -1, dtype=np.int64)
    where = np.flatnonzero(flat)
    cell_of[where] = np.arange(where.size)
    pad = np.full((h + 2, w + 2), -1, dtype=np.int64)
    pad[1:-1, 1:-1] = cell_of.reshape(h, w)
    ys, xs = where // w + 1, where % w + 1
    nb = np.stack([pad[ys + dy, xs + dx] for dx, dy in _MOVES], axis=1)  # (V, 4)
    nbrs = [[u for u in row if u >= 0] for row in nb.tolist()]
    return cell_of, where, nbrs


# The layered BFS costs ~ agents x cells x layers (a few ns each), scipy's ~ agents x cells
# (~0.1 us each) after a one-off import of ~0.4 s: layered up to this agents x cells x (h + w).
_LAYERED_MAX = 40_000_000
#: up to this many distances (agents x free cells) the table is kept as Python lists (8 bytes
#: and a faster lookup each); above, as the compact numpy table (2 bytes each)
_LIST_DISTANCES = 10_000_000


#: goals per call of the C breadth-first search (its float64 output is goals x V)
_CSGRAPH_CHUNK = 64


def _distances(free: np.ndarray, where: np.ndarray, nbrs: list[list[int]],
               goals: list[int]) -> tuple[np.ndarray, int]:
    """BFS distance [steps] from every vertex to each goal, shape (k, V), and the value that
    stands for "unreachable" (larger than any real distance: V, or 65535 when V is larger and
    every real distance is below it). Stored in 16 bits where they fit (2 bytes a distance:
    a 2,500-agent solve on a 500 x 140 grid needs 350 MB, not 1.4 GB), else 32. Small
    problems: :func:`_distances_layered` (numpy only, no import cost); larger:
    :func:`_distances_csgraph` (scipy, linear time, goals in chunks). Same values."""
    h, w = free.shape
    if len(goals) * h * w * (h + w) <= _LAYERED_MAX:
        d = _distances_layered(free, where, goals)
        return _compact(d, where.size)
    return _distances_csgraph(nbrs, goals)


def _compact(d: np.ndarray, v: int) -> tuple[np.ndarray, int]:
    """``d`` (V where unreachable) in the smallest unsigned type that keeps every value's
    order (see :func:`_distances`)."""
    real = d[d < v]
    top = int(real.max()) if real.size else 0
    if v <= 0xFFFF:
        return d.astype(np.uint16), v
    if top < 0xFFFF:
        return np.where(d < v, d, 0xFFFF).astype(np.uint16), 0xFFFF
    return d.astype(np.uint32), v


def _distances_layered(free: np.ndarray, where: np.ndarray, goals: list[int]) -> np.ndarray:
    """All goals at once, one BFS layer per numpy step: the frontier (k, H, W) grows by boolean
    shifts into free, unvisited cells."""
    h, w = free.shape
    k, v = len(goals), where.size
    dist = np.full((k, h * w), v, dtype=np.int64)
    front = np.zeros((k, h * w), dtype=bool)
    front[np.arange(k), where[np.asarray(goals, dtype=np.int64)]] = True
    dist[front] = 0
    front = front.reshape(k, h, w)
    seen = front.copy()
    blocked = ~free[None, :, :]
    d = 0
    while True:
        d += 1
        grow = np.zeros_like(front)
        grow[:, 1:, :] |= front[:, :-1, :]
        grow[:, :-1, :] |= front[:, 1:, :]
        grow[:, :, 1:] |= front[:, :, :-1]
        grow[:, :, :-1] |= front[:, :, 1:]
        grow &= ~(seen | blocked)
        if not grow.any():
            break
        dist.reshape(k, h, w)[grow] = d
        seen |= grow
        front = grow
    return dist[:, where]


def _distances_csgraph(nbrs: list[list[int]], goals: list[int]) -> tuple[np.ndarray, int]:
    """Breadth-first search in C (scipy.sparse.csgraph), :data:`_CSGRAPH_CHUNK` goals at a
    time into the compact table (so the float64 rows never exceed a chunk)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    v = len(nbrs)
    indptr = np.zeros(v + 1, dtype=np.int64)
    indptr[1:] = np.cumsum([len(n) for n in nbrs])
    indices = np.fromiter((u for n in nbrs for u in n), dtype=np.int64, count=int(indptr[-1]))
    adj = csr_matrix((np.ones(indices.size), indices, indptr), shape=(v, v))
    unreachable = v if v <= 0xFFFF else 0xFFFF
    out = np.empty((len(goals), v), dtype=np.uint16)
    for a in range(0, len(goals), _CSGRAPH_CHUNK):
        d = np.atleast_2d(shortest_path(adj, method="D", directed=False, unweighted=True,
                                        indices=goals[a:a + _CSGRAPH_CHUNK]))
        finite = np.isfinite(d)
        if unreachable == 0xFFFF and finite.any() and d[finite].max() >= 0xFFFF:
            # a real distance that 16 bits cannot keep apart from "unreachable": 32 bits
            full = np.empty((len(goals), v), dtype=np.uint32)
            full[:a] = np.where(out[:a] == 0xFFFF, v, out[:a])
            for b in range(a, len(goals), _CSGRAPH_CHUNK):
                db = np.atleast_2d(shortest_path(adj, method="D", directed=False,
                                                 unweighted=True,
                                                 indices=goals[b:b + _CSGRAPH_CHUNK]))
                full[b:b + db.shape[0]] = np.where(np.isfinite(db), db, v)
            return full, v
        out[a:a + d.shape[0]] = np.where(finite, d, unreachable)
    return out, unreachable


# ----------------------------------------------------------------------------------------------
# Search


class _Node:
    """A high-level node: a configuration, its parent, its constraint tree and agent order."""

    __slots__ = ("config", "parent", "tree", "order", "prio")

    def __init__(self, config: tuple[int, ...], parent: _Node | None, order: list[int],
                 prio: np.ndarray):
        self.config = config
        self.parent = parent
        # Low-level nodes: (parent constraint, agent, cell, depth); the root constrains nobody.
        self.tree: deque = deque([(None, -1, -1, 0)])
        self.order = order
        self.prio = prio


def _step(q_from: tuple[int, ...], constraint: tuple, order: list[int], goals: tuple[int, ...],
          dist: list[list[int]], cands: list[list[int]], nbrs: list[list[int]],
          ties: list[float], rotations: bool = False) -> tuple[int, ...] | None:
    """One PIBT step from ``q_from`` obeying the constraint chain: the next configuration, or
    None when the constrained moves collide, close a rotation (unless ``rotations``) or PIBT
    cannot place an agent."""
    k = len(q_from)
    q_to = [-1] * k
    occ_now = dict(zip(q_from, range(k)))
    occ_next: dict[int, int] = {}
    c = constraint
    fixed = []
    while c is not None and c[1] >= 0:
        _, i, u, _ = c
        if u in occ_next:
            return None  # two constrained agents on one cell
        occ_next[u] = i
        q_to[i] = u
        fixed.append(i)
        c = c[0]
    for i in fixed:  # swaps among constrained agents
        j = occ_now.get(q_to[i])
        if j is not None and j != i and q_to[j] == q_from[i]:
            return None

    def closes(x: int, y: int) -> bool:
        # x entering y's cell: does the chain of moves on from y lead back into x's cell?
        a = y
        for _ in range(k):
            nxt = q_to[a]
            b = occ_now.get(nxt) if nxt not in (-1, q_from[a]) else None
            if b is None:
                return False
            if b == x:
                return True
            a = b
        return False

    def ranked(i: int) -> list[tuple[int, float, int]]:
        # i's candidate cells (moves and wait) as (distance, tie, cell), nearest to its goal
        # first, ties at random
        c = cands[q_from[i]]
        d = dist[i]
        return sorted(zip([d[u] + (0.5 if u in occ_now else 0.0) for u in c],
                          ties[5 * i:5 * i + 5], c))

    def exits(vp: int, vq: int) -> tuple[int, int]:
        # ways on from vq other than back to vp or into a dead end parked on by its agent:
        # (how many, the last one)
        n, last = 0, -1
        for u in nbrs[vq]:
            if u == vp:
                continue
            a = occ_now.get(u)
            if a is not None and goals[a] == u and len(nbrs[u]) == 1:
                continue
            n += 1
            last = u
        return n, last

    def swap_needed(i: int, j: int) -> bool:
        # i's best cell is j's; they face each other in a corridor (pushing j on ahead of i
        # reaches no branch before i is through, and j wants to get past i), and i can back
        # off to a branch: then i retreats and pulls j into its cell (LaCAM*'s swap in PIBT).
        di, dj = dist[i], dist[j]
        vp, vq = q_from[i], q_from[j]
        while di[vq] < di[vp]:
            n, nxt = exits(vp, vq)
            if n >= 2:
                return False  # j can step aside
            if n == 0:
                break
            vp, vq = vq, nxt
        if not (dj[vp] < dj[vq] and (di[vp] == 0 or di[vq] < di[vp])):
            return False
        vp, vq = q_from[j], q_from[i]  # can i back off (j following) to a branch?
        for _ in range(len(nbrs)):
            n, nxt = exits(vp, vq)
            if n >= 2:
                return True
            if n == 0:
                return False
            vp, vq = vq, nxt
            if vq == q_from[i]:
                return False
        return False

    def ranked_swap(i: int) -> tuple[list, int]:
        cs = ranked(i)
        j = occ_now.get(cs[0][2], -1)
        if j >= 0 and j != i and q_to[j] == -1 and swap_needed(i, j):
            return cs[::-1], j  # i backs off and pulls j
        return cs, -1

    def pulled(frames: list) -> bool:
        # a success: every agent of the chain keeps its cell; the ones that retreat pull their
        # swap partner into the cell they leave (innermost first)
        for i, _, _, j in reversed(frames):
            v = q_from[i]
            if j >= 0 and q_to[j] == -1 and v not in occ_next and q_to[i] != q_from[j] \
                    and (rotations or not closes(j, i)):
                occ_next[v] = j
                q_to[j] = v
        return True

    def pibt(i: int) -> bool:
        # PIBT's depth-first priority inheritance, with an explicit stack (a chain of pushed
        # agents may be k long). A success anywhere in the chain is a success of the whole
        # chain (each pusher keeps the cell it took); a failure resumes the pusher's next cell.
        stack: list[tuple[int, list, int, int]] = []
        cs, sw = ranked_swap(i)
        n = 0
        while True:
            v = q_from[i]
            push = -1
            while n < len(cs):
                u = cs[n][2]
                n += 1
                if u in occ_next:
                    continue
                j = occ_now.get(u)
                if j is None or j == i:
                    occ_next[u] = i
                    q_to[i] = u
                    return pulled(stack + [(i, cs, n, sw)])
                if q_to[j] == v:
                    continue  # would swap with j
                if q_to[j] != -1 and not rotations and closes(i, j):
                    continue  # would close a rotation
                occ_next[u] = i
                q_to[i] = u
                if q_to[j] != -1:  # j is already leaving u
                    return pulled(stack + [(i, cs, n, sw)])
                push = j  # j must leave u first (priority inheritance)
                break
            if push >= 0:
                stack.append((i, cs, n, sw))
                i = push
                cs, sw = ranked_swap(push)
                n = 0
                continue
            occ_next[v] = i  # nowhere to go: stay (a pusher's reservation of v is overwritten)
            q_to[i] = v
            if not stack:
                return False
            i, cs, n, sw = stack.pop()

    for i in order:
        if q_to[i] != -1:
            continue
        v = q_from[i]
        if v == goals[i] and v not in occ_next:  # PIBT's first choice, without the sort
            occ_next[v] = i
            q_to[i] = v
        elif not pibt(i):
            return None  # i stays, possibly where a constrained agent goes
    if not rotations:  # constrained moves may still close one
        seen = [0] * k   # 1: on the chain being walked, 2: done
        for a0 in range(k):
            chain, a = [], a0
            while a is not None and seen[a] == 0:
                seen[a] = 1
                chain.append(a)
                a = occ_now.get(q_to[a]) if q_to[a] != q_from[a] else None
            if a is not None and seen[a] == 1:
                return None
            for x in chain:
                seen[x] = 2
    return tuple(q_to)


def solve(free: np.ndarray, starts: Sequence[Cell], goals: Sequence[Cell], *,
          seed: int = 0, time_limit: float = 10.0, rotations: bool = False) -> MapfSolution:
    """Plan conflict-free paths on a 4-connected grid with LaCAM (first solution) and PIBT.

    Parameters
    ----------
    free
        Boolean array (height, width) indexed ``[y, x]``; True = free cell.
    starts, goals
        One ``(x, y)`` integer cell per agent; all starts distinct, all goals distinct.
    seed
        Seed of the numpy Generator that breaks ties (same seed, same plan).
    time_limit
        CPU time budget [s] (``time.process_time``), checked once per search iteration.
    rotations
        Allow a cycle of agents each entering the cell the next leaves in one step (standard
        MAPF allows it). Off by default: no action dependency graph can execute a rotation,
        and robots more than 0.71 cells wide cannot drive one.

    Returns
    -------
    MapfSolution
        ``solved=False`` with a ``reason`` on "time limit", "no solution" (the search space is
        exhausted) or an unreachable goal (returned before any search).

    Raises
    ------
    InputError
        On a malformed ``free``, mismatched lengths, a non-integer cell, a start or goal off
        the map or blocked, or two agents sharing a start or a goal (naming agent and cell).

    Examples
    --------
    >>> free = np.array([[True, True, True], [False, True, False]])  # a T: one side pocket
    >>> sol = solve(free, [(0, 0), (2, 0)], [(2, 0), (0, 0)])
    >>> sol.solved, check(free, sol.paths)
    (True, None)
    """
    t0 = time.process_time()
    free = _as_free(free, "solve")
    try:
        time_limit = float(time_limit)
    except (TypeError, ValueError):
        raise InputError(f"solve: time_limit must be a number [s], got {time_limit!r}") from None
    if not time_limit >= 0.0:
        raise InputError(f"solve: time_limit must be >= 0 [s], got {time_limit!r}")
    s_cells, g_cells = _cells(free, starts, goals)
    k = len(s_cells)
    w = free.shape[1]
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise InputError(f"solve: seed must be a non-negative integer, got {seed!r}") from None
    cell_of, where, nbrs = _graph(free)
    starts_v = tuple(int(cell_of[y * w + x]) for x, y in s_cells)
    goals_v = tuple(int(cell_of[y * w + x]) for x, y in g_cells)
    n_v = len(nbrs)
    if k * n_v > limits.MAX_MAPF_DISTANCES:
        raise InputError(f"solve: {k} agents on {n_v} free cells need {k * n_v} distances, "
                         f"more than cpad.limits.MAX_MAPF_DISTANCES = "
                         f"{limits.MAX_MAPF_DISTANCES}")
    dist_arr, unreachable = _distances(free, where, nbrs, list(goals_v))

    def out(configs: list[tuple[int, ...]] | None, expanded: int, reason: str) -> MapfSolution:
        cpu = time.process_time() - t0
        if configs is None:
            return MapfSolution(None, False, 0, 0, cpu, expanded, reason)
        arr = np.asarray(configs, dtype=np.int64).reshape(len(configs), k)  # (T, k)
        flat = where[arr]
        xy = np.stack([flat % w, flat // w], axis=-1).transpose(1, 0, 2)  # (k, T, 2)
        paths = [list(map(tuple, p)) for p in xy.tolist()]
        off = arr != np.asarray(goals_v, dtype=np.int64)[None, :]
        t_idx = np.arange(1, len(configs) + 1)[:, None]
        soc = int(np.max(np.where(off, t_idx, 0), axis=0).sum()) if k else 0
        return MapfSolution(paths, True, soc, len(configs) - 1, cpu, expanded, "")

    if k:
        d_start = dist_arr[np.arange(k), np.asarray(starts_v)]
        bad = np.flatnonzero(d_start >= unreachable)
        if bad.size:
            i = int(bad[0])
            return out(None, 0, f"unreachable goal for agent {i}: goal {g_cells[i]} is not "
                                f"connected to start {s_cells[i]}")
    if starts_v == goals_v:
        return out([starts_v], 1, "")
    # rows as Python lists where they are few (faster to index); else the compact rows
    dist = dist_arr.tolist() if k * n_v <= _LIST_DISTANCES else list(dist_arr)
    cands = [n + [v] for v, n in enumerate(nbrs)]

    goal_arr = np.asarray(goals_v, dtype=np.int64)

    def child_order(config: tuple[int, ...], prio: np.ndarray) -> tuple[list[int], np.ndarray]:
        # PIBT's dynamic priorities: +1 per step away from the goal, reset to the fraction
        # (initial distance / V) on arrival; highest priority first (ties: lower index first).
        at = np.fromiter(config, dtype=np.int64, count=k) == goal_arr
        p = np.where(at, prio - np.floor(prio), prio + 1.0)
        return np.argsort(-p, kind="stable").tolist(), p

    prio0 = dist_arr[np.arange(k), np.asarray(starts_v, dtype=np.int64)].astype(np.float64) / n_v
    root = _Node(starts_v, None, np.argsort(-prio0, kind="stable").tolist(), prio0)
    explored: dict[tuple[int, ...], _Node] = {starts_v: root}
    stack = [root]
    clock = time.process_time
    deadline = t0 + time_limit
    while stack:
        if clock() > deadline:
            return out(None, len(explored), "time limit")
        node = stack[-1]
        if not node.tree:
            stack.pop()
            continue
        con = node.tree.popleft()
        depth = con[3]
        if depth < k:  # grow the constraint tree by the next agent's moves, in random order
            i = node.order[depth]
            cs = cands[node.config[i]]
            for t in rng.permutation(len(cs)).tolist():
                node.tree.append((con, i, cs[t], depth + 1))
        q = _step(node.config, con, node.order, goals_v, dist, cands, nbrs,
                  rng.random(5 * k).tolist(), bool(rotations))
        if q is None:
            continue
        known = explored.get(q)
        if known is not None:
            stack.append(known)  # LaCAM: search on from the known node (no rewiring)
            continue
        order, prio = child_order(q, node.prio)
        new = _Node(q, node, order, prio)
        explored[q] = new
        if q == goals_v:
            configs = []
            n: _Node | None = new
            while n is not None:
                configs.append(n.config)
                n = n.parent
            return out(configs[::-1], len(explored), "")
        stack.append(new)
    return out(None, len(explored), "no solution (the search space is exhausted)")
