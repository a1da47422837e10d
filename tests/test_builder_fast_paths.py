"""The builder's fast paths against the plain ways: the grid broad phase against every pair,
the topological sort against networkx's cycle search, the convoy lookup against a scan."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

import cpad
from cpad import Convoy, Path
from cpad import _conflicts as K
from cpad import _orders as O
from test_builder import brute_force_pairs  # the reference: every pair, the exact distance

MARGIN = 0.2


def walks(rng, n, side):
    """Random walks of metre steps and, for some robots, centimetre steps folding on
    themselves, a few long straight segments for others, all in a side x side square."""
    out = []
    for _ in range(n):
        kind = rng.integers(3)
        if kind == 0:
            pts = rng.uniform(0, side, (int(rng.integers(2, 5)), 2))
        else:
            step = 1.0 if kind == 1 else 0.05
            pts = rng.uniform(0, side, 2) + np.cumsum(rng.normal(0, step, (int(rng.integers(
                5, 60)), 2)), axis=0)
        out.append(Path(pts))
    return out


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(2, 9), st.floats(3.0, 30.0),
       st.floats(0.02, 1.5), st.integers(0, 9), st.sampled_from([3, 64, 1 << 21]))
def test_grid_broad_phase_finds_the_pairs_of_every_pair(seed, n, side, radius, obstacles,
                                                        chunk):
    rng = np.random.default_rng(seed)
    P = walks(rng, n, side)
    radii = rng.uniform(0.3, 1.0, n) * radius
    seg = K.SegmentTable([p.points for p in P], [p.s for p in P], radii)
    obstacles_from = None if obstacles >= n else obstacles
    saved = K.PAIR_CHUNK
    K.PAIR_CHUNK = chunk   # small chunks split the pairs of one piece's groups across chunks
    try:
        i, j = K.candidate_pairs(seg, MARGIN, obstacles_from=obstacles_from)
    finally:
        K.PAIR_CHUNK = saved
    got = list(zip(i.tolist(), j.tolist()))
    assert len(got) == len(set(got)), "each pair once"
    assert all(seg.owner[a] < seg.owner[b] for a, b in got)
    assert set(got) == brute_force_pairs(seg, MARGIN, obstacles_from=obstacles_from)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(2, 12), st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11)),
                                    max_size=30))
def test_topological_sort_finds_a_cycle_exactly_when_networkx_does(n, extra):
    import networkx as nx

    # events: robot -> arc lengths (a chain each), edges between events of any robots
    rng = np.random.default_rng(n * 1000 + len(extra))
    events = {r: set(rng.integers(0, 5, 3).tolist()) for r in range(n)}
    nodes = [(r, s) for r, ss in events.items() for s in ss]
    edges = [(nodes[a % len(nodes)], nodes[b % len(nodes)], None) for a, b in extra]
    g = O._graph(events, edges)
    assert O._acyclic(events, edges) == nx.is_directed_acyclic_graph(g)


def test_convoy_lookup_follows_the_list():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(-2, 0), (8, 0)], "c": [(5, -5), (5, 5)]},
                   0.5, convoys=[Convoy("a", "b")])
    first = c.convoys[0]
    assert c.convoy("b", "a") is first and c.convoy("a", "b") is first
    assert c.convoy("a", "c") is None
    c.convoys.append(Convoy("c", "a"))        # grown: seen
    assert c.convoy("a", "c") is c.convoys[1]
    c.convoys = [Convoy("b", "c")]            # rebound: seen
    assert c.convoy("a", "b") is None and c.convoy("c", "b").leader == "b"
    c.convoys[0] = Convoy("a", "b")           # edited in place: after forget_lookups
    c.forget_lookups()
    assert c.convoy("b", "a") is c.convoys[0] and c.convoy("b", "c") is None
